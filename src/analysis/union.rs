//! The volume of a set of overlapping spheres inside the oedometer cell: the solid that the
//! void ratio counts (SCIENCE.md §5, "volume is conserved, not hidden").
//!
//! Inclusion–exclusion, exact where it can be and numerical only where three or more bodies
//! meet. With `n(x)` the number of spheres covering a point `x` of the cell,
//! `1[n ≥ 1] = n − C(n, 2) + g(n)`, `g(n) = (n − 1)(n − 2)/2` (0 for `n ≤ 2`), so
//!
//! `V(∪B ∩ cell) = Σᵢ V(Bᵢ ∩ cell) − Σᵢ<ⱼ V(Bᵢ ∩ Bⱼ ∩ cell) + ∫_cell g(n)`.
//!
//! - `V(Bᵢ ∩ cell)`: the sphere less its caps beyond the platens (closed form) and beyond the
//!   ring (a one-dimensional Gauss–Legendre integral of circle–circle intersection areas).
//! - `V(Bᵢ ∩ Bⱼ)`: the lens, closed form; where the lens reaches past a wall, its part outside
//!   the cell is integrated by columns (below).
//! - `∫ g(n)`: zero unless three spheres share a point, which the exact test of
//!   [`three_balls_meet`] finds; there each sphere integrates `g(n)/n` over itself by columns.
//!
//! Columns: a square grid of vertical lines over a box; along each line the coverage is exact
//! (sorted chord ends), across lines the midpoint rule. Its error on the four fragments of a
//! `four-spheres` parent, the worst case (every point of them covered two to four times), is
//! measured by the tests against an independent quadrature.

use crate::math::DVec3;
use std::collections::HashMap;
use std::f64::consts::PI;

/// The oedometer cell as a region: inside a vertical cylinder about the z axis and between two
/// horizontal planes, m.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CellRegion {
    /// Ring radius, m.
    pub radius_m: f64,
    /// Height of the bottom platen, m.
    pub bottom_m: f64,
    /// Height of the top platen, m.
    pub top_m: f64,
}

impl CellRegion {
    /// Volume of the cell, m³.
    pub fn volume(&self) -> f64 {
        PI * self.radius_m * self.radius_m * (self.top_m - self.bottom_m)
    }

    /// A region no sphere reaches the boundary of (for fragment sets on their own).
    pub fn unbounded() -> Self {
        CellRegion {
            radius_m: f64::INFINITY,
            bottom_m: f64::NEG_INFINITY,
            top_m: f64::INFINITY,
        }
    }

    fn column_inside(&self, x: f64, y: f64) -> bool {
        x * x + y * y <= self.radius_m * self.radius_m
    }
}

/// The solid of a set of spheres inside a cell, by parts, m³.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct UnionVolume {
    /// `Σ 4/3 π r³`: the nominal solid of the spheres, m³.
    pub spheres_m3: f64,
    /// The parts of the spheres beyond the platens and the ring (wall caps), m³.
    pub outside_m3: f64,
    /// Overlaps (lenses, inside the cell) of pairs of fragments of one parent, m³.
    pub lens_sibling_m3: f64,
    /// Overlaps of every other pair, m³.
    pub lens_ordinary_m3: f64,
    /// `∫ g(n)`, the inclusion–exclusion term where three or more spheres meet, m³ (≥ 0).
    pub multiple_m3: f64,
    /// The union of the spheres inside the cell, m³.
    pub union_m3: f64,
}

impl UnionVolume {
    /// Solid that takes no space: `Σ V − V(∪B ∩ cell)`, m³ (wall caps included).
    pub fn hidden_m3(&self) -> f64 {
        self.spheres_m3 - self.union_m3
    }
}

/// Columns per box side of the numerical parts. Measured against an independent quadrature
/// (tests below): 160 leaves 2.3e-7 of the four-fragment set's volume and 2.4e-6 of a triple's
/// (80: 8.0e-6 and 1.4e-5; the error falls about as `COLUMNS^-2.5`).
const COLUMNS: usize = 160;
/// Gauss–Legendre nodes of the ring caps.
const RING_NODES: usize = 48;

/// Volume of `n` spheres (`pos`, `radius`, m) inside `cell`; pairs with the same `family` key
/// (not `u64::MAX`) are siblings (fragments of one parent). Deterministic: the same inputs
/// give the same bits, in any thread count (it runs on one).
pub fn union_volume(
    pos: &[DVec3],
    radius: &[f64],
    family: &[u64],
    cell: &CellRegion,
) -> UnionVolume {
    let n = pos.len();
    let mut v = UnionVolume::default();
    for k in 0..n {
        v.spheres_m3 += sphere_volume(radius[k]);
        v.outside_m3 += outside_volume(pos[k], radius[k], cell);
    }
    let pairs = overlapping_pairs(pos, radius);
    let mut neighbours: Vec<Vec<usize>> = vec![Vec::new(); n];
    for &(a, b) in &pairs {
        neighbours[a].push(b);
        neighbours[b].push(a);
        let mut lens = lens_volume(pos[a], radius[a], pos[b], radius[b]);
        let (centre, reach) = lens_bound(pos[a], radius[a], pos[b], radius[b]);
        if reaches_outside(centre, reach, cell) {
            let balls = [(pos[a], radius[a]), (pos[b], radius[b])];
            lens -= columns(&balls, None, bound_box(centre, reach), cell, |c, inside| {
                if c == 2 && !inside { 1.0 } else { 0.0 }
            });
        }
        if family[a] != u64::MAX && family[a] == family[b] {
            v.lens_sibling_m3 += lens;
        } else {
            v.lens_ordinary_m3 += lens;
        }
    }
    v.multiple_m3 = multiple_overlaps(pos, radius, &neighbours, cell);
    v.union_m3 =
        v.spheres_m3 - v.outside_m3 - v.lens_sibling_m3 - v.lens_ordinary_m3 + v.multiple_m3;
    v
}

/// `4/3 π r³`, m³.
pub fn sphere_volume(r: f64) -> f64 {
    4.0 / 3.0 * PI * r * r * r
}

/// Volume of the cap of height `h` (clamped to `[0, 2r]`) of a sphere of radius `r`, m³.
pub fn cap_volume(r: f64, h: f64) -> f64 {
    let h = h.clamp(0.0, 2.0 * r);
    PI * h * h * (3.0 * r - h) / 3.0
}

/// Volume of the intersection of two balls, m³ (closed form).
pub fn lens_volume(xa: DVec3, ra: f64, xb: DVec3, rb: f64) -> f64 {
    let d = (xa - xb).length();
    if d >= ra + rb {
        return 0.0;
    }
    if d <= (ra - rb).abs() {
        return sphere_volume(ra.min(rb));
    }
    let s = ra + rb - d;
    PI * s * s * (d * d + 2.0 * d * (ra + rb) - 3.0 * (ra - rb) * (ra - rb)) / (12.0 * d)
}

/// Area of the intersection of two discs of radii `a` and `b` whose centres are `d` apart, m².
fn disc_intersection(a: f64, b: f64, d: f64) -> f64 {
    if d >= a + b {
        return 0.0;
    }
    if d <= (a - b).abs() {
        return PI * a.min(b).powi(2);
    }
    let ca = ((d * d + a * a - b * b) / (2.0 * d * a)).clamp(-1.0, 1.0);
    let cb = ((d * d + b * b - a * a) / (2.0 * d * b)).clamp(-1.0, 1.0);
    let k = ((-d + a + b) * (d + a - b) * (d - a + b) * (d + a + b)).max(0.0);
    a * a * ca.acos() + b * b * cb.acos() - 0.5 * k.sqrt()
}

/// The part of the ball (`x`, `r`) outside `cell`, m³: caps beyond the platens in closed form,
/// the rest of it outside the ring by Gauss–Legendre over horizontal slices.
pub fn outside_volume(x: DVec3, r: f64, cell: &CellRegion) -> f64 {
    let below = cap_volume(r, cell.bottom_m - (x.z - r));
    let above = cap_volume(r, (x.z + r) - cell.top_m);
    let rho = (x.x * x.x + x.y * x.y).sqrt();
    let big = cell.radius_m;
    if rho + r <= big {
        return below + above;
    }
    // Slices between the platens reach past the ring where their disc radius `s` exceeds
    // `R − ρ`: within `|ζ − z| < w`.
    let w = if rho <= big {
        (r * r - (big - rho).powi(2)).max(0.0).sqrt()
    } else {
        r
    };
    let lo = (x.z - w).max(cell.bottom_m);
    let hi = (x.z + w).min(cell.top_m);
    let ring = if hi > lo {
        gauss_legendre(lo, hi, |z| {
            let s2 = (r * r - (z - x.z).powi(2)).max(0.0);
            PI * s2 - disc_intersection(s2.sqrt(), big, rho)
        })
    } else {
        0.0
    };
    below + above + ring
}

/// `∫_lo^hi f` with [`RING_NODES`] Gauss–Legendre nodes.
fn gauss_legendre(lo: f64, hi: f64, f: impl Fn(f64) -> f64) -> f64 {
    static NODES: std::sync::OnceLock<Vec<(f64, f64)>> = std::sync::OnceLock::new();
    let nodes = NODES.get_or_init(|| legendre_nodes(RING_NODES));
    let (m, h) = (0.5 * (hi + lo), 0.5 * (hi - lo));
    nodes.iter().map(|&(t, w)| w * f(m + h * t)).sum::<f64>() * h
}

/// Nodes and weights of `n`-point Gauss–Legendre quadrature on `[−1, 1]` (Newton on `P_n`).
fn legendre_nodes(n: usize) -> Vec<(f64, f64)> {
    (0..n)
        .map(|i| {
            let mut x = (PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
            let mut dp = 1.0;
            for _ in 0..100 {
                let (mut p0, mut p1) = (1.0, x);
                for k in 2..=n {
                    let k = k as f64;
                    (p0, p1) = (p1, ((2.0 * k - 1.0) * x * p1 - (k - 1.0) * p0) / k);
                }
                dp = n as f64 * (x * p1 - p0) / (x * x - 1.0);
                let dx = p1 / dp;
                x -= dx;
                if dx.abs() < 1e-16 {
                    break;
                }
            }
            (x, 2.0 / ((1.0 - x * x) * dp * dp))
        })
        .collect()
}

/// Every pair of overlapping spheres `(a, b)`, `a < b`, in index order.
fn overlapping_pairs(pos: &[DVec3], radius: &[f64]) -> Vec<(usize, usize)> {
    let r_max = radius.iter().cloned().fold(0.0, f64::max);
    if pos.is_empty() || r_max <= 0.0 {
        return Vec::new();
    }
    let size = 2.0 * r_max;
    let mut grid: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
    for (k, &x) in pos.iter().enumerate() {
        grid.entry(crate::math::grid_cell(x, size))
            .or_default()
            .push(k);
    }
    let mut pairs = Vec::new();
    for (a, &x) in pos.iter().enumerate() {
        let c = crate::math::grid_cell(x, size);
        let mut near = Vec::new();
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(list) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                        near.extend(
                            list.iter().copied().filter(|&b| {
                                b > a && (pos[b] - x).length() < radius[a] + radius[b]
                            }),
                        );
                    }
                }
            }
        }
        near.sort_unstable();
        pairs.extend(near.into_iter().map(|b| (a, b)));
    }
    pairs
}

/// A ball that holds the lens of two overlapping balls: centre and radius, m. The lens is two
/// caps on the radical plane; a cap no higher than its sphere's radius lies within its base
/// radius of the base's centre.
fn lens_bound(xa: DVec3, ra: f64, xb: DVec3, rb: f64) -> (DVec3, f64) {
    let e = xb - xa;
    let d = e.length();
    if d <= (ra - rb).abs() || d == 0.0 {
        return if ra < rb { (xa, ra) } else { (xb, rb) };
    }
    let t = (d * d + ra * ra - rb * rb) / (2.0 * d * d);
    if (0.0..=1.0).contains(&t) {
        let base = (ra * ra - t * t * d * d).max(0.0).sqrt();
        (xa + e * t, base)
    } else if ra < rb {
        (xa, ra)
    } else {
        (xb, rb)
    }
}

/// Whether the ball (`c`, `reach`) reaches past a wall of `cell`.
fn reaches_outside(c: DVec3, reach: f64, cell: &CellRegion) -> bool {
    c.z - reach < cell.bottom_m
        || c.z + reach > cell.top_m
        || (c.x * c.x + c.y * c.y).sqrt() + reach > cell.radius_m
}

/// The horizontal box `[x0, x1] × [y0, y1]` of a ball.
fn bound_box(c: DVec3, reach: f64) -> [f64; 4] {
    [c.x - reach, c.x + reach, c.y - reach, c.y + reach]
}

/// Whether three balls share a point of positive volume, exactly. The minimum over `x` of
/// `max_k pow_k(x)` (`pow_k = |x − c_k|² − r_k²`, convex) lies where its active set's powers
/// are equal and least: at a centre, on the line of centres of a pair (its radical plane's
/// nearest point), or on the radical line of the three; the balls meet where that minimum is
/// negative, and it is the least of `max_k pow_k` over those seven points.
pub fn three_balls_meet(c: [DVec3; 3], r: [f64; 3]) -> bool {
    let worst = |x: DVec3| {
        (0..3)
            .map(|k| (x - c[k]).length_squared() - r[k] * r[k])
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let mut candidates = vec![c[0], c[1], c[2]];
    for (a, b) in [(0, 1), (0, 2), (1, 2)] {
        let e = c[b] - c[a];
        let d2 = e.length_squared();
        if d2 > 0.0 {
            candidates.push(c[a] + e * ((d2 + r[a] * r[a] - r[b] * r[b]) / (2.0 * d2)));
        }
    }
    let (e1, e2) = (c[1] - c[0], c[2] - c[0]);
    let (a11, a12, a22) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
    let det = a11 * a22 - a12 * a12;
    if det > 1e-12 * a11 * a22 {
        let b1 = 0.5 * (a11 + r[0] * r[0] - r[1] * r[1]);
        let b2 = 0.5 * (a22 + r[0] * r[0] - r[2] * r[2]);
        let al = (b1 * a22 - b2 * a12) / det;
        let be = (a11 * b2 - a12 * b1) / det;
        candidates.push(c[0] + e1 * al + e2 * be);
    }
    candidates
        .into_iter()
        .map(worst)
        .fold(f64::INFINITY, f64::min)
        < 0.0
}

/// `∫_cell g(n)` over the points covered three or more times: each sphere in a meeting triple
/// integrates `g(n)/n` over itself (so every point is counted once in all), by columns over the
/// box of its triples' lenses, with its partners in those triples as the only other spheres
/// (any sphere covering a point covered three times is in a meeting triple there).
fn multiple_overlaps(
    pos: &[DVec3],
    radius: &[f64],
    neighbours: &[Vec<usize>],
    cell: &CellRegion,
) -> f64 {
    let n = pos.len();
    // Per sphere: its partners and the box that holds its triples' meeting points.
    let mut partners: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut boxes: Vec<Option<[f64; 4]>> = vec![None; n];
    for a in 0..n {
        for (x, &b) in neighbours[a].iter().enumerate() {
            for &c in &neighbours[a][x + 1..] {
                if !(b > a && c > a && neighbours[b].contains(&c)) {
                    continue;
                }
                let t = [a, b, c];
                if !three_balls_meet(t.map(|k| pos[k]), t.map(|k| radius[k])) {
                    continue;
                }
                // The triple's common part lies in each pair's lens bound.
                let mut bx = [
                    f64::NEG_INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::INFINITY,
                ];
                for (p, q) in [(a, b), (a, c), (b, c)] {
                    let (cen, reach) = lens_bound(pos[p], radius[p], pos[q], radius[q]);
                    let lb = bound_box(cen, reach);
                    bx = [
                        bx[0].max(lb[0]),
                        bx[1].min(lb[1]),
                        bx[2].max(lb[2]),
                        bx[3].min(lb[3]),
                    ];
                }
                for &k in &t {
                    partners[k].extend(t.iter().filter(|&&q| q != k));
                    boxes[k] = Some(match boxes[k] {
                        None => bx,
                        Some(o) => [
                            o[0].min(bx[0]),
                            o[1].max(bx[1]),
                            o[2].min(bx[2]),
                            o[3].max(bx[3]),
                        ],
                    });
                }
            }
        }
    }
    let mut total = 0.0;
    for k in 0..n {
        let Some(bx) = boxes[k] else { continue };
        let own = bound_box(pos[k], radius[k]);
        let bx = [
            bx[0].max(own[0]),
            bx[1].min(own[1]),
            bx[2].max(own[2]),
            bx[3].min(own[3]),
        ];
        partners[k].sort_unstable();
        partners[k].dedup();
        let mut balls = vec![(pos[k], radius[k])];
        balls.extend(partners[k].iter().map(|&q| (pos[q], radius[q])));
        total += columns(&balls, Some(0), bx, cell, |c, inside| {
            if inside && c >= 3 {
                let c = c as f64;
                0.5 * (c - 1.0) * (c - 2.0) / c
            } else {
                0.0
            }
        });
    }
    total
}

/// `∫∫ dx dy ∫ weight(n, inside) dz` over the box `[x0, x1] × [y0, y1]`, m³: [`COLUMNS`] × [`COLUMNS`]
/// midpoint columns, each exact along z. `n` counts the balls covering a point, `inside`
/// whether it is in the cell. With `own = Some(k)` only the chord of ball `k` counts.
fn columns(
    balls: &[(DVec3, f64)],
    own: Option<usize>,
    bx: [f64; 4],
    cell: &CellRegion,
    weight: impl Fn(usize, bool) -> f64,
) -> f64 {
    let (w, h) = (bx[1] - bx[0], bx[3] - bx[2]);
    if !(w > 0.0 && h > 0.0) {
        return 0.0;
    }
    let (dx, dy) = (w / COLUMNS as f64, h / COLUMNS as f64);
    let mut ends: Vec<(f64, i32)> = Vec::new();
    let mut total = 0.0;
    for i in 0..COLUMNS {
        let x = bx[0] + (i as f64 + 0.5) * dx;
        for j in 0..COLUMNS {
            let y = bx[2] + (j as f64 + 0.5) * dy;
            ends.clear();
            let mut span = (f64::NEG_INFINITY, f64::INFINITY);
            for (k, &(c, r)) in balls.iter().enumerate() {
                let q = r * r - (x - c.x).powi(2) - (y - c.y).powi(2);
                if q <= 0.0 {
                    if own == Some(k) {
                        span = (0.0, 0.0);
                    }
                    continue;
                }
                let s = q.sqrt();
                ends.push((c.z - s, 1));
                ends.push((c.z + s, -1));
                if own == Some(k) {
                    span = (c.z - s, c.z + s);
                }
            }
            if span.1 <= span.0 || ends.len() < 2 {
                continue;
            }
            ends.sort_by(|a, b| a.0.total_cmp(&b.0).then(b.1.cmp(&a.1)));
            let in_ring = cell.column_inside(x, y);
            let mut count = 0i32;
            let mut line = 0.0;
            for e in 0..ends.len() - 1 {
                count += ends[e].1;
                let (z0, z1) = (ends[e].0.max(span.0), ends[e + 1].0.min(span.1));
                if z1 <= z0 || count <= 0 {
                    continue;
                }
                // Split at the platens: the parts inside and outside the cell.
                let (lo, hi) = (z0.max(cell.bottom_m), z1.min(cell.top_m));
                let inside_len = if in_ring { (hi - lo).max(0.0) } else { 0.0 };
                let n = count as usize;
                line += weight(n, true) * inside_len + weight(n, false) * (z1 - z0 - inside_len);
            }
            total += line;
        }
    }
    total * dx * dy
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::crushing::fragments::FragmentPattern;

    const NONE: u64 = u64::MAX;

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    /// Volume of a union of balls that all contain the origin (star-shaped about it):
    /// `∫ ρ(u)³/3 dΩ`, `ρ(u)` the farthest exit of a ray along `u`; Gauss–Legendre in `cos θ`
    /// and the trapezoid rule in `φ` (shares nothing with the column routine).
    fn star_volume(balls: &[(DVec3, f64)], n_theta: usize, n_phi: usize) -> f64 {
        let nodes = legendre_nodes(n_theta);
        let mut v = 0.0;
        for &(ct, wt) in &nodes {
            let st = (1.0 - ct * ct).sqrt();
            for k in 0..n_phi {
                let ph = 2.0 * PI * k as f64 / n_phi as f64;
                let u = DVec3::new(st * ph.cos(), st * ph.sin(), ct);
                let rho = balls
                    .iter()
                    .map(|&(c, r)| {
                        let b = c.dot(u);
                        b + (b * b - c.length_squared() + r * r).sqrt()
                    })
                    .fold(0.0, f64::max);
                v += wt * rho.powi(3) / 3.0 * (2.0 * PI / n_phi as f64);
            }
        }
        v
    }

    #[test]
    fn gauss_legendre_integrates_polynomials_exactly() {
        let v = gauss_legendre(-1.0, 2.0, |x| x.powi(9) - 3.0 * x * x);
        let exact = (2f64.powi(10) - 1.0) / 10.0 - (8.0 + 1.0);
        assert!(rel(v, exact) < 1e-13, "{v} {exact}");
    }

    #[test]
    fn a_pair_is_two_spheres_less_its_lens() {
        let (ra, rb, d) = (1.0, 0.7, 1.2);
        let pos = [DVec3::ZERO, DVec3::new(d, 0.0, 0.0)];
        let v = union_volume(&pos, &[ra, rb], &[7, 7], &CellRegion::unbounded());
        // The lens as the sum of its two caps, on the radical plane at `t` from the first centre.
        let t = (d * d + ra * ra - rb * rb) / (2.0 * d);
        let lens = cap_volume(ra, ra - t) + cap_volume(rb, rb - (d - t));
        assert!(rel(v.lens_sibling_m3, lens) < 1e-13);
        assert_eq!(v.lens_ordinary_m3, 0.0);
        assert_eq!(v.multiple_m3, 0.0);
        let exact = sphere_volume(ra) + sphere_volume(rb) - lens;
        assert!(rel(v.union_m3, exact) < 1e-13, "{} {exact}", v.union_m3);
        // Not of one family: the same lens, counted as ordinary.
        let o = union_volume(&pos, &[ra, rb], &[1, NONE], &CellRegion::unbounded());
        assert_eq!(o.lens_ordinary_m3, v.lens_sibling_m3);
        // A sphere inside another adds nothing.
        let inner = union_volume(
            &[DVec3::ZERO, DVec3::new(0.1, 0.0, 0.0)],
            &[1.0, 0.3],
            &[NONE, NONE],
            &CellRegion::unbounded(),
        );
        assert!(rel(inner.union_m3, sphere_volume(1.0)) < 1e-13);
    }

    #[test]
    fn triples_meet_only_where_they_share_a_point() {
        let r = [1.0; 3];
        // Three on a line, the outer two apart: pairs meet, the three do not.
        let line = [
            DVec3::ZERO,
            DVec3::new(1.5, 0.0, 0.0),
            DVec3::new(3.0, 0.0, 0.0),
        ];
        assert!(!three_balls_meet(line, r));
        // Closer: the outer two overlap, all three share the middle.
        let close = [
            DVec3::ZERO,
            DVec3::new(0.9, 0.0, 0.0),
            DVec3::new(1.8, 0.0, 0.0),
        ];
        assert!(three_balls_meet(close, r));
        // An equilateral triangle of side s: the three meet iff s/√3 < r.
        let tri = |s: f64| {
            [
                DVec3::ZERO,
                DVec3::new(s, 0.0, 0.0),
                DVec3::new(0.5 * s, 0.5 * 3f64.sqrt() * s, 0.0),
            ]
        };
        assert!(three_balls_meet(tri(1.70), r));
        assert!(!three_balls_meet(tri(1.74), r));
    }

    #[test]
    fn triples_match_an_independent_quadrature() {
        // A line of three whose outer two do not meet: exact by inclusion–exclusion in closed
        // form; and a star-shaped quadrature of a triangle whose three balls all share a
        // region (each contains the origin).
        let line = [
            (DVec3::new(-1.1, 0.0, 0.0), 1.0),
            (DVec3::new(0.0, 0.0, 0.1), 0.8),
            (DVec3::new(1.1, 0.0, 0.0), 1.0),
        ];
        let (pos, rad): (Vec<_>, Vec<_>) = line.iter().copied().unzip();
        let v = union_volume(&pos, &rad, &[NONE; 3], &CellRegion::unbounded());
        let lens = |a: usize, b: usize| lens_volume(pos[a], rad[a], pos[b], rad[b]);
        let exact = rad.iter().map(|&r| sphere_volume(r)).sum::<f64>() - lens(0, 1) - lens(1, 2);
        assert_eq!(lens(0, 2), 0.0);
        assert!(v.multiple_m3 == 0.0 && rel(v.union_m3, exact) < 1e-13);

        let tri = [
            (DVec3::new(0.5, 0.0, 0.0), 0.8),
            (DVec3::new(-0.25, 0.433, 0.05), 0.7),
            (DVec3::new(-0.25, -0.433, -0.1), 0.9),
        ];
        let (pos, rad): (Vec<_>, Vec<_>) = tri.iter().copied().unzip();
        let v = union_volume(&pos, &rad, &[NONE; 3], &CellRegion::unbounded());
        let reference = star_volume(&tri, 400, 800);
        assert!(v.multiple_m3 > 0.0);
        assert!(
            rel(v.union_m3, reference) < 2e-5,
            "{} {reference}",
            v.union_m3
        );
    }

    #[test]
    fn four_fragments_match_an_independent_quadrature() {
        let r = 1e-3;
        let frags = FragmentPattern::FourSpheres.fragments(r, [DVec3::X, DVec3::Y, DVec3::Z], 0.3);
        let balls: Vec<(DVec3, f64)> = frags.iter().map(|f| (f.offset, f.radius)).collect();
        let (pos, rad): (Vec<_>, Vec<_>) = balls.iter().copied().unzip();
        let v = union_volume(&pos, &rad, &[1; 4], &CellRegion::unbounded());
        let reference = star_volume(&balls, 400, 800);
        // SCIENCE.md §5: four spheres of d/4^{1/3} in the envelope keep 65 % of it.
        assert!((reference / sphere_volume(r) - 0.65).abs() < 0.01);
        assert!(
            rel(v.union_m3, reference) < 2e-5,
            "{} {reference}",
            v.union_m3
        );
        assert!(v.multiple_m3 > 0.0 && v.lens_ordinary_m3 == 0.0);
        // Two halves: 69 % of the parent, and only a lens.
        let halves = FragmentPattern::TwoSpheres.fragments(r, [DVec3::X, DVec3::Y, DVec3::Z], 0.0);
        let (pos, rad): (Vec<_>, Vec<_>) = halves.iter().map(|f| (f.offset, f.radius)).unzip();
        let v = union_volume(&pos, &rad, &[1; 2], &CellRegion::unbounded());
        assert!((v.union_m3 / sphere_volume(r) - 0.69).abs() < 0.01);
        assert_eq!(v.multiple_m3, 0.0);
    }

    #[test]
    fn wall_caps_are_outside_the_cell() {
        let cell = CellRegion {
            radius_m: 10.0,
            bottom_m: 0.0,
            top_m: 5.0,
        };
        // Cut by the bottom platen: the cap below is outside.
        let x = DVec3::new(1.0, 2.0, 0.7);
        assert!(rel(outside_volume(x, 1.0, &cell), cap_volume(1.0, 0.3)) < 1e-14);
        // Cut by the ring: near a plane cap for a large ring, and by an independent
        // quadrature (the sphere's volume less its slices inside the ring, trapezoids in z).
        let y = DVec3::new(9.2, 0.0, 2.5);
        let out = outside_volume(y, 1.0, &cell);
        let m = 20_000;
        let inside: f64 = (0..m)
            .map(|k| {
                let z = -1.0 + (k as f64 + 0.5) * 2.0 / m as f64;
                let s = (1.0 - z * z).sqrt();
                disc_intersection(s, 10.0, 9.2) * 2.0 / m as f64
            })
            .sum();
        assert!(rel(out, sphere_volume(1.0) - inside) < 1e-6, "{out}");
        assert!(rel(out, cap_volume(1.0, 0.2)) < 0.05);
        // A ring cap and a platen cap together (a corner).
        // (The ring cap reaches from z − 0.6 to z + 0.6: at z = 0.4 a third of it is below.)
        let corner = DVec3::new(9.2, 0.0, 0.4);
        let both = outside_volume(corner, 1.0, &cell);
        assert!(both > cap_volume(1.0, 0.6) && both < cap_volume(1.0, 0.6) + out);
        // A lens crossing the bottom platen: its part below is integrated by columns.
        let pos = [DVec3::new(0.0, 0.0, 0.2), DVec3::new(1.5, 0.0, 0.2)];
        let v = union_volume(&pos, &[1.0, 1.0], &[NONE; 2], &cell);
        let free = union_volume(&pos, &[1.0, 1.0], &[NONE; 2], &CellRegion::unbounded());
        // The lens is symmetric about the plane z = 0.2 and reaches 0.66 either side of it
        // (its base radius): its part below z = 0 is within the cap of that height.
        let base = (1.0f64 - 0.75 * 0.75).sqrt();
        let below = free.lens_ordinary_m3 - v.lens_ordinary_m3;
        assert!(
            below > 0.0 && below < 0.5 * free.lens_ordinary_m3,
            "{below}"
        );
        // ... the part of a lens-shaped body below a plane 0.2 under its mid-plane: bounded by
        // the slab of the lens's footprint, 2 base × (base − 0.2) × the lens thickness 0.5.
        assert!(below < 2.0 * base * (base - 0.2) * 0.5);
    }

    #[test]
    fn a_small_packing_agrees_with_monte_carlo() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let cell = CellRegion {
            radius_m: 3.0,
            bottom_m: 0.0,
            top_m: 4.0,
        };
        let (mut pos, mut rad) = (Vec::new(), Vec::new());
        for _ in 0..120 {
            let r = rng.random_range(0.4..0.8);
            pos.push(DVec3::new(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-0.3..4.3),
            ));
            rad.push(r);
        }
        let v = union_volume(&pos, &rad, &vec![NONE; 120], &cell);
        assert!(v.multiple_m3 > 0.0, "the test wants triple overlaps");
        let m = 400_000;
        let mut hit = 0;
        for _ in 0..m {
            let p = loop {
                let p = DVec3::new(
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                    rng.random_range(0.0..4.0),
                );
                if p.x * p.x + p.y * p.y <= 9.0 {
                    break p;
                }
            };
            hit += pos.iter().zip(&rad).any(|(c, r)| (p - *c).length() < *r) as usize;
        }
        let phi = hit as f64 / m as f64;
        let se = (phi * (1.0 - phi) / m as f64).sqrt();
        let est = phi * cell.volume();
        assert!(
            (v.union_m3 - est).abs() < 4.0 * se * cell.volume(),
            "{} {est} ± {}",
            v.union_m3,
            se * cell.volume()
        );
    }
}
