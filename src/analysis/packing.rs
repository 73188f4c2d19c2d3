//! Geometry of packings: solid fraction of a region.

use crate::math::DVec3;
use std::collections::HashMap;

/// Solid fraction inside the vertical cylinder of radius `region_r` about the z axis between
/// `z_lo` and `z_hi` (m), estimated from `points` quasi-random sample points in the region's
/// bounding box (deterministic; error well below `1/√points`).
pub fn solid_fraction_in_cylinder(
    pos: &[DVec3],
    radius: &[f64],
    region_r: f64,
    z_lo: f64,
    z_hi: f64,
    points: usize,
) -> f64 {
    let r_max = radius.iter().cloned().fold(0.0, f64::max);
    let cell = 2.0 * r_max;
    let key = |x: DVec3| crate::math::grid_cell(x, cell);
    let mut grid: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
    for (k, &x) in pos.iter().enumerate() {
        grid.entry(key(x)).or_default().push(k);
    }
    // Quasi-random (R3 sequence) sample points: no aliasing with lattice-like packings.
    let g = 1.220_744_084_605_759_5_f64;
    let alpha = [1.0 / g, 1.0 / (g * g), 1.0 / (g * g * g)];
    let (mut inside, mut solid) = (0usize, 0usize);
    for n in 0..points {
        let u: Vec<f64> = alpha.iter().map(|a| (0.5 + a * n as f64).fract()).collect();
        let p = DVec3::new(
            region_r * (2.0 * u[0] - 1.0),
            region_r * (2.0 * u[1] - 1.0),
            z_lo + (z_hi - z_lo) * u[2],
        );
        if p.x * p.x + p.y * p.y > region_r * region_r {
            continue;
        }
        inside += 1;
        let c = key(p);
        let hit = (-1..=1).any(|dx| {
            (-1..=1).any(|dy| {
                (-1..=1).any(|dz| {
                    grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz])
                        .is_some_and(|l| {
                            l.iter()
                                .any(|&q| (pos[q] - p).length_squared() < radius[q] * radius[q])
                        })
                })
            })
        });
        solid += hit as usize;
    }
    solid as f64 / inside.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simple_cubic_lattice_fraction() {
        // Simple cubic packing of touching spheres: π/6.
        let (mut pos, mut rad) = (Vec::new(), Vec::new());
        for i in -10..10 {
            for j in -10..10 {
                for k in 0..20 {
                    pos.push(DVec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5));
                    rad.push(0.5);
                }
            }
        }
        let phi = solid_fraction_in_cylinder(&pos, &rad, 6.0, 4.0, 16.0, 200_000);
        assert!((phi - std::f64::consts::PI / 6.0).abs() < 0.005, "{phi}");
    }
}
