//! Small linear algebra the engine needs beyond `glam`: symmetric 3×3 tensors, their
//! invariants and eigen-decomposition, and the largest eigenvalue of a small symmetric
//! matrix. Pure functions, no allocation.

pub use glam::DVec3;

/// A symmetric 3×3 tensor stored as its six independent components
/// `[xx, yy, zz, xy, yz, xz]` (units of whatever it holds, usually Pa).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Sym3(pub [f64; 6]);

impl Sym3 {
    /// The zero tensor.
    pub const ZERO: Sym3 = Sym3([0.0; 6]);

    /// Symmetrised outer product `(a ⊗ b + b ⊗ a) / 2`.
    #[inline]
    pub fn sym_outer(a: DVec3, b: DVec3) -> Sym3 {
        Sym3([
            a.x * b.x,
            a.y * b.y,
            a.z * b.z,
            0.5 * (a.x * b.y + a.y * b.x),
            0.5 * (a.y * b.z + a.z * b.y),
            0.5 * (a.x * b.z + a.z * b.x),
        ])
    }

    /// Diagonal tensor.
    pub fn diag(x: f64, y: f64, z: f64) -> Sym3 {
        Sym3([x, y, z, 0.0, 0.0, 0.0])
    }

    /// Component `(i, j)`, indices 0..3.
    pub fn get(&self, i: usize, j: usize) -> f64 {
        const MAP: [[usize; 3]; 3] = [[0, 3, 5], [3, 1, 4], [5, 4, 2]];
        self.0[MAP[i][j]]
    }

    /// `self * s`.
    pub fn scale(self, s: f64) -> Sym3 {
        let mut out = self.0;
        out.iter_mut().for_each(|c| *c *= s);
        Sym3(out)
    }

    /// Trace / 3 (mean stress when it holds a stress).
    pub fn mean(&self) -> f64 {
        (self.0[0] + self.0[1] + self.0[2]) / 3.0
    }

    /// Principal values in descending order `σ₁ ≥ σ₂ ≥ σ₃` and the matching unit eigenvectors.
    pub fn eigen(&self) -> ([f64; 3], [DVec3; 3]) {
        jacobi_eigen(self)
    }
}

impl std::ops::Add for Sym3 {
    type Output = Sym3;
    fn add(self, o: Sym3) -> Sym3 {
        let mut out = self.0;
        out.iter_mut().zip(o.0).for_each(|(a, b)| *a += b);
        Sym3(out)
    }
}

impl std::ops::AddAssign for Sym3 {
    fn add_assign(&mut self, o: Sym3) {
        self.0.iter_mut().zip(o.0).for_each(|(a, b)| *a += b);
    }
}

/// Octahedral shear stress `q = (1/3)√((σ₁−σ₂)²+(σ₂−σ₃)²+(σ₃−σ₁)²)` from principal values.
pub fn octahedral_shear(p: [f64; 3]) -> f64 {
    ((p[0] - p[1]).powi(2) + (p[1] - p[2]).powi(2) + (p[2] - p[0]).powi(2)).sqrt() / 3.0
}

/// Cyclic Jacobi rotations on a symmetric 3×3 matrix. Converges to round-off in a handful of
/// sweeps; hand-written because it runs per particle at every crushing check and must not allocate.
fn jacobi_eigen(t: &Sym3) -> ([f64; 3], [DVec3; 3]) {
    let mut a = [[0.0f64; 3]; 3];
    for (i, row) in a.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = t.get(i, j);
        }
    }
    let v = jacobi(&mut a);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| a[j][j].total_cmp(&a[i][i]));
    let vals = [a[idx[0]][idx[0]], a[idx[1]][idx[1]], a[idx[2]][idx[2]]];
    let vecs = idx.map(|k| DVec3::new(v[0][k], v[1][k], v[2][k]));
    (vals, vecs)
}

/// Largest eigenvalue of the symmetric `N × N` matrix `a` (its upper triangle is read).
#[allow(clippy::needless_range_loop)] // (i, j) and (j, i) of one matrix
pub fn largest_eigenvalue<const N: usize>(mut a: [[f64; N]; N]) -> f64 {
    for i in 0..N {
        for j in 0..i {
            a[i][j] = a[j][i];
        }
    }
    jacobi(&mut a);
    (0..N).map(|k| a[k][k]).fold(f64::NEG_INFINITY, f64::max)
}

/// Cyclic Jacobi rotations: diagonalises the symmetric `a` in place (its eigenvalues on the
/// diagonal) and returns the eigenvectors as columns. Converges to round-off in a handful of
/// sweeps, with no allocation (it runs per particle at the checks).
#[allow(clippy::needless_range_loop)] // rotations in the (p, q) plane of one matrix
fn jacobi<const N: usize>(a: &mut [[f64; N]; N]) -> [[f64; N]; N] {
    let mut v = [[0.0f64; N]; N];
    for (k, row) in v.iter_mut().enumerate() {
        row[k] = 1.0;
    }
    let scale: f64 = a.iter().flatten().map(|c| c.abs()).fold(0.0, f64::max);
    if scale > 0.0 {
        for _sweep in 0..50 {
            let mut off = 0.0;
            for p in 0..N {
                for q in p + 1..N {
                    off += a[p][q].powi(2);
                }
            }
            if off <= (1e-30 * scale * scale) {
                break;
            }
            for p in 0..N {
                for q in p + 1..N {
                    if a[p][q].abs() <= f64::MIN_POSITIVE {
                        continue;
                    }
                    let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                    let tt = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                    let tt = if theta == 0.0 { 1.0 } else { tt };
                    let c = 1.0 / (tt * tt + 1.0).sqrt();
                    let s = tt * c;
                    for row in a.iter_mut() {
                        let (akp, akq) = (row[p], row[q]);
                        row[p] = c * akp - s * akq;
                        row[q] = s * akp + c * akq;
                    }
                    let (rp, rq) = (a[p], a[q]);
                    for (k, (&apk, &aqk)) in rp.iter().zip(&rq).enumerate() {
                        a[p][k] = c * apk - s * aqk;
                        a[q][k] = s * apk + c * aqk;
                    }
                    for row in v.iter_mut() {
                        let vkp = row[p];
                        let vkq = row[q];
                        row[p] = c * vkp - s * vkq;
                        row[q] = s * vkp + c * vkq;
                    }
                }
            }
        }
    }
    v
}

/// A vector perpendicular to unit vector `n` (any one, deterministic).
pub fn any_perpendicular(n: DVec3) -> DVec3 {
    let helper = if n.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    n.cross(helper).normalize()
}

/// `⌊q⌋` as an integer, saturating at the ends of `i64` (NaN gives 0): the same as
/// `q.floor() as i64` for every `q`, without the call to a software `floor` that x86-64's base
/// instruction set (no SSE4.1 rounding) otherwise makes.
#[inline]
pub fn floor_i64(q: f64) -> i64 {
    let t = q as i64;
    t.saturating_sub(((t as f64) > q) as i64)
}

/// The integer cell `⌊x / cell⌋` of a cubic grid of side `cell` (m) that holds point `x` (m).
#[inline]
pub fn grid_cell(x: DVec3, cell: f64) -> [i64; 3] {
    [
        floor_i64(x.x / cell),
        floor_i64(x.y / cell),
        floor_i64(x.z / cell),
    ]
}

/// A random stream keyed by (run seed, key, purpose): the same triple always gives the same
/// numbers, whatever the thread count or the order in which streams are made.
pub fn stream(seed: u64, key: u64, purpose: u64) -> rand_chacha::ChaCha8Rng {
    use rand::SeedableRng;
    let mut s = [0u8; 32];
    s[..8].copy_from_slice(&seed.to_le_bytes());
    s[8..16].copy_from_slice(&key.to_le_bytes());
    s[16..24].copy_from_slice(&purpose.to_le_bytes());
    s[24..].copy_from_slice(b"grnbreak");
    rand_chacha::ChaCha8Rng::from_seed(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eigen_of_diagonal_is_sorted() {
        let (vals, vecs) = Sym3::diag(1.0, 3.0, 2.0).eigen();
        assert_eq!(vals, [3.0, 2.0, 1.0]);
        assert!((vecs[0].dot(DVec3::Y)).abs() > 1.0 - 1e-12);
        assert!((vecs[2].dot(DVec3::X)).abs() > 1.0 - 1e-12);
    }

    #[test]
    fn eigen_reconstructs_a_general_tensor() {
        let t = Sym3([4.0, -1.0, 2.5, 1.2, -0.7, 0.3]);
        let (vals, vecs) = t.eigen();
        for (l, v) in vals.iter().zip(vecs) {
            // T v = λ v
            let tv = DVec3::new(
                t.get(0, 0) * v.x + t.get(0, 1) * v.y + t.get(0, 2) * v.z,
                t.get(1, 0) * v.x + t.get(1, 1) * v.y + t.get(1, 2) * v.z,
                t.get(2, 0) * v.x + t.get(2, 1) * v.y + t.get(2, 2) * v.z,
            );
            assert!((tv - v * *l).length() < 1e-12);
        }
        assert!((vals.iter().sum::<f64>() - 5.5).abs() < 1e-12);
    }

    #[test]
    fn largest_eigenvalue_of_a_6x6_matches_its_characteristic_roots() {
        // Block diagonal: diag(2, 7) ⊕ [[3, 1], [1, 3]] (roots 2 and 4) ⊕ [[1, 2], [2, 1]]
        // (roots 3 and −1), shuffled by a permutation of the rows and columns.
        let mut b = [[0.0; 6]; 6];
        b[0][0] = 2.0;
        b[1][1] = 7.0;
        (b[2][2], b[2][3], b[3][3]) = (3.0, 1.0, 3.0);
        (b[4][4], b[4][5], b[5][5]) = (1.0, 2.0, 1.0);
        let perm = [3, 5, 0, 4, 1, 2];
        let mut a = [[0.0; 6]; 6];
        for i in 0..6 {
            for j in i..6 {
                let (x, y) = (perm[i].min(perm[j]), perm[i].max(perm[j]));
                a[i][j] = b[x][y];
            }
        }
        assert!((largest_eigenvalue(a) - 7.0).abs() < 1e-13);
        b[1][1] = -7.0;
        assert!((largest_eigenvalue(b) - 4.0).abs() < 1e-13);
        // A full matrix: 1 1ᵀ has the root 6 (and 0 five times).
        assert!((largest_eigenvalue([[1.0; 6]; 6]) - 6.0).abs() < 1e-13);
    }

    #[test]
    fn floor_i64_is_floor_everywhere() {
        let mut qs = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.999_999_999_999_999_6,
            -2.999_999_999_999_999_6,
            4503599627370495.5,
            -4503599627370495.5,
            9.3e18,
            -9.3e18,
            9.223_372_036_854_775e18,
            -9.223_372_036_854_775e18,
            f64::MAX,
            f64::MIN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
        ];
        let mut rng = stream(1, 2, 3);
        use rand::RngExt;
        qs.extend((0..10_000).map(|_| rng.random_range(-1e6..1e6)));
        for q in qs {
            assert_eq!(floor_i64(q), q.floor() as i64, "q = {q:e}");
        }
    }

    #[test]
    fn octahedral_of_uniaxial() {
        // σ = diag(0,0,s): q = √2 s / 3
        assert!((octahedral_shear([3.0, 0.0, 0.0]) - 2f64.sqrt()).abs() < 1e-14);
    }
}
