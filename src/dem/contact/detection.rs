//! Broad phase: a hierarchical grid that finds every pair closer than `r_i + r_j + skin`. Each
//! level indexes its cells densely when they fill a compact box, by hash otherwise. Each
//! particle lives on the level whose cell fits its diameter plus the skin, and looks for
//! partners on its own level and every coarser one, so radii spanning a factor of 10 or more
//! cost no more than a monodisperse packing of the same count.

use crate::math::{DVec3, grid_cell};
use rayon::prelude::*;

/// Particles per parallel work unit; fixed so the output never depends on the thread count.
const CHUNK: usize = 1024;

/// The finest level of the grid (cells 2^-MAX_DEPTH of the coarsest).
const MAX_DEPTH: u8 = 40;

/// How a grid level finds the bucket of a cell.
#[derive(Clone, Debug)]
enum Slots {
    /// Row by row (x fastest) over the box of occupied cells from `lo`, `dims` cells wide:
    /// the three cells of a row of neighbours are one run of items, and neighbouring rows are
    /// near in memory. Used when the box holds at most a few cells per particle. `hi` is the
    /// last cell of the box (inclusive: a blown-up position's cell is `i64::MAX`).
    Dense {
        lo: [i64; 3],
        hi: [i64; 3],
        dims: [i64; 3],
    },
    /// A hash of the cell (a sparse or blown-up set of particles).
    Hashed { mask: u64 },
}

impl Slots {
    /// Dense over the box of `cells` when it holds at most `4 × count + 4096` cells, else
    /// hashed (also when there are no cells: the empty box overflows).
    fn for_cells(cells: &[[i64; 3]]) -> Slots {
        let size = (2 * cells.len().max(1)).next_power_of_two();
        let hashed = Slots::Hashed {
            mask: (size - 1) as u64,
        };
        let (mut lo, mut hi) = ([i64::MAX; 3], [i64::MIN; 3]);
        for c in cells {
            for k in 0..3 {
                lo[k] = lo[k].min(c[k]);
                hi[k] = hi[k].max(c[k]);
            }
        }
        let limit = 4 * cells.len() as i64 + 4096;
        let mut dims = [0i64; 3];
        let mut volume = 1i64;
        for k in 0..3 {
            let Some(d) = hi[k].checked_sub(lo[k]).and_then(|d| d.checked_add(1)) else {
                return hashed;
            };
            dims[k] = d;
            match volume.checked_mul(d) {
                Some(v) if v <= limit => volume = v,
                _ => return hashed,
            }
        }
        Slots::Dense { lo, hi, dims }
    }

    /// Number of buckets.
    fn len(&self) -> usize {
        match *self {
            Slots::Dense { dims, .. } => (dims[0] * dims[1] * dims[2]) as usize,
            Slots::Hashed { mask } => mask as usize + 1,
        }
    }

    /// Bucket of an occupied cell.
    fn of(&self, c: [i64; 3]) -> usize {
        match *self {
            Slots::Dense { lo, dims, .. } => {
                (((c[2] - lo[2]) * dims[1] + (c[1] - lo[1])) * dims[0] + (c[0] - lo[0])) as usize
            }
            Slots::Hashed { mask } => hash(c, mask),
        }
    }
}

#[derive(Clone, Debug)]
struct Level {
    cell: f64,
    slots: Slots,
    start: Vec<u32>,
    items: Vec<u32>,
    /// Per item, in item order: its cell, position (m) and radius (m), so the search reads
    /// them in sequence and never works out a cell again.
    cells: Vec<[i64; 3]>,
    pos: Vec<DVec3>,
    radius: Vec<f64>,
    /// The largest radius on the level, m.
    r_max: f64,
}

impl Level {
    /// On a dense level, calls `run(a, b)` with the buckets `a..b` of each row (along x) of the
    /// cells `lo..=hi`, clipped to the level's box: one run of items a row, rows in order.
    fn dense_rows(&self, lo: [i64; 3], hi: [i64; 3], mut run: impl FnMut(usize, usize)) {
        let Slots::Dense {
            lo: box_lo,
            hi: box_hi,
            ..
        } = &self.slots
        else {
            return;
        };
        let clip = |k: usize| (lo[k].max(box_lo[k]), hi[k].min(box_hi[k]));
        let ((xa, xb), (ya, yb), (za, zb)) = (clip(0), clip(1), clip(2));
        if xa > xb {
            return;
        }
        for z in za..=zb {
            for y in ya..=yb {
                let a = self.slots.of([xa, y, z]);
                let b = self.slots.of([xb, y, z]) + 1;
                run(self.start[a] as usize, self.start[b] as usize);
            }
        }
    }
}

#[inline]
fn hash(c: [i64; 3], mask: u64) -> usize {
    let h = (c[0] as u64).wrapping_mul(0x9E37_79B1_85EB_CA87)
        ^ (c[1] as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (c[2] as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
    ((h ^ (h >> 29)) & mask) as usize
}

/// All pairs `(i, j)`, `i < j`, with `|x_i − x_j| < r_i + r_j + skin`, sorted.
/// `skin` in m; positions and radii in m.
pub fn find_pairs(pos: &[DVec3], radius: &[f64], skin: f64) -> Vec<(u32, u32)> {
    if pos.len() < 2 {
        return Vec::new();
    }
    Grid::new(pos, radius, skin).pairs()
}

/// The hierarchical grid of a set of spheres (the module's comment), kept to be searched.
#[derive(Clone, Debug)]
pub struct Grid {
    levels: Vec<Level>,
    skin: f64,
    /// Number of spheres indexed.
    count: usize,
}

impl Grid {
    /// Indexes the spheres of centres `pos` and radii `radius` (m) for searches that reach
    /// `skin` (m) beyond their surfaces.
    pub fn new(pos: &[DVec3], radius: &[f64], skin: f64) -> Grid {
        let n = pos.len();
        // Level 0's cells hold the largest diameter plus the skin; each finer level halves
        // them, and each particle lives on the finest whose cells still hold its own diameter
        // plus the skin (so a near-monodisperse packing has one level whose cells fit its
        // largest grain).
        let r_max = radius.iter().cloned().fold(0.0, f64::max);
        let top = 2.0 * r_max + skin;
        let depth_of = |r: f64| -> u8 {
            let (mut d, mut c) = (0, top);
            while d < MAX_DEPTH && 0.5 * c >= 2.0 * r + skin {
                c *= 0.5;
                d += 1;
            }
            d
        };
        let depth: Vec<u8> = radius.par_iter().map(|&r| depth_of(r)).collect();
        let n_levels = depth.iter().map(|&d| d as usize + 1).max().unwrap_or(1);
        let levels: Vec<Level> = (0..n_levels)
            .map(|l| {
                let cell = top * 0.5f64.powi(l as i32);
                let members: Vec<u32> = (0..n as u32)
                    .into_par_iter()
                    .filter(|&i| depth[i as usize] as usize == l)
                    .collect();
                let member_cells: Vec<[i64; 3]> = members
                    .par_iter()
                    .map(|&i| grid_cell(pos[i as usize], cell))
                    .collect();
                let slots = Slots::for_cells(&member_cells);
                let size = slots.len();
                let mut start = vec![0u32; size + 1];
                let keys: Vec<usize> = member_cells.par_iter().map(|&c| slots.of(c)).collect();
                for &k in &keys {
                    start[k + 1] += 1;
                }
                for k in 0..size {
                    start[k + 1] += start[k];
                }
                let mut fill = start.clone();
                let mut items = vec![0u32; members.len()];
                let mut cells = vec![[0i64; 3]; members.len()];
                for ((&i, &k), &c) in members.iter().zip(&keys).zip(&member_cells) {
                    items[fill[k] as usize] = i;
                    cells[fill[k] as usize] = c;
                    fill[k] += 1;
                }
                Level {
                    cell,
                    slots,
                    start,
                    cells,
                    pos: items.par_iter().map(|&i| pos[i as usize]).collect(),
                    radius: items.par_iter().map(|&i| radius[i as usize]).collect(),
                    r_max: members
                        .iter()
                        .map(|&i| radius[i as usize])
                        .fold(0.0, f64::max),
                    items,
                }
            })
            .collect();
        Grid {
            levels,
            skin,
            count: n,
        }
    }

    /// Drops the copies of the centres and radii that the pair search reads in sequence (and
    /// the cells of the dense levels), keeping what [`Grid::visit_near`] needs: about 10 bytes
    /// a sphere instead of 60.
    pub fn into_index(mut self) -> Grid {
        for level in &mut self.levels {
            level.pos = Vec::new();
            level.radius = Vec::new();
            if matches!(level.slots, Slots::Dense { .. }) {
                level.cells = Vec::new();
            }
        }
        self
    }

    /// Calls `visit(b)` for every sphere `b` indexed whose surface is closer than `reach` (m)
    /// to that of a sphere of centre `x` and radius `r` (m): `|x − pos[b]| < r + radius[b] +
    /// reach`, with `pos` the centres the grid was made from and `radius` radii no larger
    /// than those it was made from plus `reach` (m); each once, by level, in cell order.
    pub fn visit_near(
        &self,
        x: DVec3,
        r: f64,
        reach: f64,
        pos: &[DVec3],
        radius: &[f64],
        mut visit: impl FnMut(u32),
    ) {
        for level in self.levels.iter().filter(|l| !l.items.is_empty()) {
            let far = r + level.r_max + 2.0 * reach;
            // The items of buckets `a..b` that lie in cell `q` (any cell when `None`).
            let mut scan = |a: usize, b: usize, q: Option<[i64; 3]>| {
                for f in a..b {
                    if q.is_some_and(|q| level.cells[f] != q) {
                        continue;
                    }
                    let k = level.items[f] as usize;
                    let cut = r + radius[k] + reach;
                    if (x - pos[k]).length_squared() < cut * cut {
                        visit(k as u32);
                    }
                }
            };
            // The cells the ball of radius `far` about `x` meets (saturating, as a blown-up
            // position's cell does).
            let (lo, hi) = (
                grid_cell(x - DVec3::splat(far), level.cell),
                grid_cell(x + DVec3::splat(far), level.cell),
            );
            let span = |k: usize| hi[k].saturating_sub(lo[k]).saturating_add(1).max(0) as u128;
            let cells = span(0) * span(1) * span(2);
            if cells > level.items.len() as u128 {
                // A sphere far larger than the level's cells: every item is nearer to test.
                scan(0, level.items.len(), None);
                continue;
            }
            match level.slots {
                Slots::Dense { .. } => level.dense_rows(lo, hi, |a, b| scan(a, b, None)),
                Slots::Hashed { mask } => {
                    for cz in lo[2]..=hi[2] {
                        for cy in lo[1]..=hi[1] {
                            for cx in lo[0]..=hi[0] {
                                let q = [cx, cy, cz];
                                let h = hash(q, mask);
                                let (a, b) = (level.start[h], level.start[h + 1]);
                                scan(a as usize, b as usize, Some(q));
                            }
                        }
                    }
                }
            }
        }
    }

    /// Every pair `(i, j)`, `i < j`, of the spheres indexed, closer than `r_i + r_j + skin`,
    /// sorted (before [`Grid::into_index`]).
    pub fn pairs(&self) -> Vec<(u32, u32)> {
        let n = self.count;
        let (levels, skin) = (&self.levels, self.skin);

        // Work units: runs of CHUNK items of one level, in the levels' item (cell) order, so that
        // an item's own data and its neighbours' rows are read in sequence.
        let units: Vec<(usize, usize)> = levels
            .iter()
            .enumerate()
            .flat_map(|(l, level)| (0..level.items.len()).step_by(CHUNK).map(move |a| (l, a)))
            .collect();
        let chunks: Vec<Vec<(u32, u32)>> = units
            .par_iter()
            .map(|&(li, first)| {
                let own = &levels[li];
                let mut out = Vec::new();
                for e in first..(first + CHUNK).min(own.items.len()) {
                    let (i, xi, ri) = (own.items[e], own.pos[e], own.radius[e]);
                    // Its own level and the coarser ones (lower depths) that hold particles.
                    let searched = levels[..=li].iter().enumerate();
                    for (l, level) in searched.filter(|(_, level)| !level.items.is_empty()) {
                        // On its own level an item pairs only with the items after it, so that each
                        // pair is found once and no index is compared; coarser levels are all
                        // searched (their pairs with this item are found from this side only).
                        let (from, c) = if l == li {
                            (e + 1, own.cells[e])
                        } else {
                            (0, grid_cell(xi, level.cell))
                        };
                        // The items of buckets `a..b` from `from` that lie in cell `q` (any cell
                        // when `None`).
                        let mut scan = |a: usize, b: usize, q: Option<[i64; 3]>| {
                            for f in a.max(from)..b {
                                if q.is_some_and(|q| level.cells[f] != q) {
                                    continue;
                                }
                                let cut = ri + level.radius[f] + skin;
                                if (xi - level.pos[f]).length_squared() < cut * cut {
                                    let j = level.items[f];
                                    out.push((i.min(j), i.max(j)));
                                }
                            }
                        };
                        match level.slots {
                            // Each row of three neighbouring cells, clipped to the box, is
                            // one run of items.
                            Slots::Dense { .. } => level.dense_rows(
                                c.map(|v| v.saturating_sub(1)),
                                c.map(|v| v.saturating_add(1)),
                                |a, b| scan(a, b, None),
                            ),
                            Slots::Hashed { mask } => {
                                for dz in -1..=1 {
                                    for dy in -1..=1 {
                                        for dx in -1..=1 {
                                            // Wrapping: a blown-up position saturates its cell at
                                            // i64::MAX; the step's fault check reports it, this
                                            // must not.
                                            let q = [
                                                c[0].wrapping_add(dx),
                                                c[1].wrapping_add(dy),
                                                c[2].wrapping_add(dz),
                                            ];
                                            let h = hash(q, mask);
                                            let (a, b) = (level.start[h], level.start[h + 1]);
                                            scan(a as usize, b as usize, Some(q));
                                        }
                                    }
                                }
                            }
                        }
                    }
                }
                out
            })
            .collect();
        // Sorted by counting them into runs by first index, then sorting each run (a few pairs).
        let mut start = vec![0u32; n + 1];
        for &(a, _) in chunks.iter().flatten() {
            start[a as usize + 1] += 1;
        }
        for k in 0..n {
            start[k + 1] += start[k];
        }
        let mut pairs = vec![(0u32, 0u32); start[n] as usize];
        let mut fill = start.clone();
        for &(a, b) in chunks.iter().flatten() {
            pairs[fill[a as usize] as usize] = (a, b);
            fill[a as usize] += 1;
        }
        drop(chunks);
        for run in start.windows(2) {
            pairs[run[0] as usize..run[1] as usize].sort_unstable();
        }
        pairs
    }
}

/// Reference implementation for tests: every pair checked.
pub fn find_pairs_brute_force(pos: &[DVec3], radius: &[f64], skin: f64) -> Vec<(u32, u32)> {
    let mut out = Vec::new();
    for i in 0..pos.len() {
        for j in i + 1..pos.len() {
            let cut = radius[i] + radius[j] + skin;
            if (pos[i] - pos[j]).length_squared() < cut * cut {
                out.push((i as u32, j as u32));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// Random polydisperse clouds (radii over a factor of up to 20, negative coordinates
        /// included): the grid finds exactly the brute-force pairs.
        #[test]
        fn grid_equals_brute_force(
            pts in prop::collection::vec((-5.0f64..5.0, -5.0f64..5.0, -2.0f64..8.0, 0.0f64..1.0), 2..400),
            spread in 1.0f64..20.0,
            skin in 0.0f64..0.3,
        ) {
            let pos: Vec<DVec3> = pts.iter().map(|p| DVec3::new(p.0, p.1, p.2)).collect();
            let radius: Vec<f64> = pts.iter().map(|p| 0.05 * spread.powf(p.3)).collect();
            prop_assert_eq!(find_pairs(&pos, &radius, skin), find_pairs_brute_force(&pos, &radius, skin));
        }

        /// The same with clusters far apart, whose box of cells is too large to index densely:
        /// the hashed buckets find the same pairs.
        #[test]
        fn sparse_clusters_equal_brute_force(
            pts in prop::collection::vec((-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, 0.0f64..1.0, 0usize..3), 2..200),
            skin in 0.0f64..0.3,
        ) {
            let far = [DVec3::ZERO, DVec3::new(300.0, 0.0, 0.0), DVec3::new(-40.0, 250.0, 900.0)];
            let pos: Vec<DVec3> = pts.iter().map(|p| DVec3::new(p.0, p.1, p.2) + far[p.4]).collect();
            let radius: Vec<f64> = pts.iter().map(|p| 0.05 * 10f64.powf(p.3)).collect();
            let cells: Vec<[i64; 3]> = pos.iter().map(|&x| grid_cell(x, 0.1 + skin)).collect();
            prop_assume!(matches!(Slots::for_cells(&cells), Slots::Hashed { .. }) || pts.iter().all(|p| p.4 == pts[0].4));
            prop_assert_eq!(find_pairs(&pos, &radius, skin), find_pairs_brute_force(&pos, &radius, skin));
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// The kept index finds exactly the spheres within reach of a query sphere, wherever
        /// it is (inside, outside or far larger than the cells), in dense and hashed levels,
        /// with radii grown by up to the reach since the grid was made.
        #[test]
        fn the_index_visits_exactly_the_spheres_within_reach(
            pts in prop::collection::vec((-3.0f64..3.0, -3.0f64..3.0, -3.0f64..3.0, 0.0f64..1.0, 0usize..2), 1..300),
            queries in prop::collection::vec((-6.0f64..6.0, -6.0f64..6.0, -6.0f64..6.0, 0.0f64..1.0), 1..20),
            spread in 1.0f64..20.0,
            reach in 0.0f64..0.3,
            grown in 0.0f64..1.0,
        ) {
            let far = [DVec3::ZERO, DVec3::new(500.0, -200.0, 50.0)];
            let pos: Vec<DVec3> = pts.iter().map(|p| DVec3::new(p.0, p.1, p.2) + far[p.4]).collect();
            let made: Vec<f64> = pts.iter().map(|p| 0.02 * spread.powf(p.3)).collect();
            let index = Grid::new(&pos, &made, 0.1).into_index();
            let radius: Vec<f64> = made.iter().map(|r| r + grown * reach).collect();
            for q in &queries {
                let (x, r) = (DVec3::new(q.0, q.1, q.2), 0.01 * 100f64.powf(q.3));
                let mut seen = Vec::new();
                index.visit_near(x, r, reach, &pos, &radius, |b| seen.push(b));
                seen.sort_unstable();
                let expected: Vec<u32> = (0..pos.len() as u32)
                    .filter(|&b| {
                        let cut = r + radius[b as usize] + reach;
                        (x - pos[b as usize]).length_squared() < cut * cut
                    })
                    .collect();
                prop_assert_eq!(seen, expected);
            }
        }
    }

    #[test]
    fn blown_up_positions_neither_panic_nor_pair() {
        let (inf, nan, big) = (f64::INFINITY, f64::NAN, 1e300);
        let cases = [
            // A level whose only cells are at the end of i64: a dense box at i64::MAX.
            (vec![DVec3::splat(inf), DVec3::splat(inf)], vec![0.1, 0.1]),
            (vec![DVec3::splat(-inf), DVec3::splat(inf)], vec![0.1, 0.1]),
            // A NaN grain alone on a coarser level, looked for from the finer one.
            (
                vec![DVec3::ZERO, DVec3::new(0.15, 0.0, 0.0), DVec3::splat(nan)],
                vec![0.1, 0.1, 1.0],
            ),
            (
                vec![DVec3::ZERO, DVec3::splat(big), DVec3::splat(-big)],
                vec![0.1, 1.0, 1.0],
            ),
        ];
        for (pos, radius) in cases {
            assert_eq!(
                find_pairs(&pos, &radius, 0.01),
                find_pairs_brute_force(&pos, &radius, 0.01)
            );
        }
    }

    #[test]
    fn a_compact_packing_is_indexed_densely_and_a_sparse_one_by_hash() {
        let block: Vec<[i64; 3]> = (0..1000).map(|k| [k % 10, k / 10 % 10, k / 100]).collect();
        assert!(matches!(
            Slots::for_cells(&block),
            Slots::Dense {
                dims: [10, 10, 10],
                ..
            }
        ));
        let sparse = [[0, 0, 0], [100_000, 0, 0], [0, 0, i64::MAX]];
        assert!(matches!(Slots::for_cells(&sparse), Slots::Hashed { .. }));
    }
}
