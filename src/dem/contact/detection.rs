//! Broad phase: a hierarchical spatial-hash grid that finds every pair closer than
//! `r_i + r_j + skin`. Each particle lives on the level whose cell fits its diameter plus the
//! skin, and looks for partners on its own level and every coarser one, so radii spanning a
//! factor of 10 or more cost no more than a monodisperse packing of the same count.

use crate::math::{DVec3, grid_cell};
use rayon::prelude::*;

/// Particles per parallel work unit; fixed so the output never depends on the thread count.
const CHUNK: usize = 1024;

struct Level {
    cell: f64,
    mask: u64,
    start: Vec<u32>,
    items: Vec<u32>,
    /// Per item, in item order: its cell, position (m) and radius (m), so the search reads
    /// them in sequence and never works out a cell again.
    cells: Vec<[i64; 3]>,
    pos: Vec<DVec3>,
    radius: Vec<f64>,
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
    let n = pos.len();
    if n < 2 {
        return Vec::new();
    }
    let r_min = radius.iter().cloned().fold(f64::INFINITY, f64::min);
    let base = 2.0 * r_min + skin;
    let level_of = |r: f64| -> usize {
        let mut l = 0;
        let mut c = base;
        while c < 2.0 * r + skin {
            c *= 2.0;
            l += 1;
        }
        l
    };
    let lvl: Vec<u8> = radius.par_iter().map(|&r| level_of(r) as u8).collect();
    let n_levels = lvl.iter().map(|&l| l as usize + 1).max().unwrap_or(1);
    let mut counts = vec![0usize; n_levels];
    for &l in &lvl {
        counts[l as usize] += 1;
    }
    let levels: Vec<Level> = (0..n_levels)
        .map(|l| {
            let cell = base * (1u64 << l) as f64;
            let size = (2 * counts[l].max(1)).next_power_of_two();
            let mask = (size - 1) as u64;
            let mut start = vec![0u32; size + 1];
            let members: Vec<u32> = (0..n as u32)
                .filter(|&i| lvl[i as usize] as usize == l)
                .collect();
            let keys: Vec<usize> = members
                .iter()
                .map(|&i| hash(grid_cell(pos[i as usize], cell), mask))
                .collect();
            for &k in &keys {
                start[k + 1] += 1;
            }
            for k in 0..size {
                start[k + 1] += start[k];
            }
            let mut fill = start.clone();
            let mut items = vec![0u32; members.len()];
            for (&i, &k) in members.iter().zip(&keys) {
                items[fill[k] as usize] = i;
                fill[k] += 1;
            }
            let cells = items
                .iter()
                .map(|&i| grid_cell(pos[i as usize], cell))
                .collect();
            Level {
                cell,
                mask,
                start,
                cells,
                pos: items.iter().map(|&i| pos[i as usize]).collect(),
                radius: items.iter().map(|&i| radius[i as usize]).collect(),
                items,
            }
        })
        .collect();

    let chunks: Vec<Vec<(u32, u32)>> = (0..n)
        .collect::<Vec<_>>()
        .par_chunks(CHUNK)
        .map(|idx| {
            let mut out = Vec::new();
            for &i in idx {
                let (xi, ri, li) = (pos[i], radius[i], lvl[i] as usize);
                for (l, level) in levels.iter().enumerate().skip(li) {
                    let c = grid_cell(xi, level.cell);
                    for dx in -1..=1 {
                        for dy in -1..=1 {
                            for dz in -1..=1 {
                                // Wrapping: a blown-up position saturates its cell at
                                // i64::MAX; the step's fault check reports it, this must not.
                                let q = [
                                    c[0].wrapping_add(dx),
                                    c[1].wrapping_add(dy),
                                    c[2].wrapping_add(dz),
                                ];
                                let h = hash(q, level.mask);
                                let (a, b) = (level.start[h] as usize, level.start[h + 1] as usize);
                                for e in a..b {
                                    let j = level.items[e] as usize;
                                    if (l == li && j <= i) || level.cells[e] != q {
                                        continue;
                                    }
                                    let cut = ri + level.radius[e] + skin;
                                    if (xi - level.pos[e]).length_squared() < cut * cut {
                                        out.push(if i < j {
                                            (i as u32, j as u32)
                                        } else {
                                            (j as u32, i as u32)
                                        });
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
    let mut pairs: Vec<(u32, u32)> = chunks.concat();
    pairs.par_sort_unstable();
    pairs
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
    }
}
