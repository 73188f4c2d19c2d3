//! Struct-of-arrays particle state with stable ids that survive insertion and removal.

use crate::math::DVec3;
use rayon::prelude::*;

/// Stable identity of a particle: never reused within a run, survives reordering,
/// insertion and removal (contact history and random streams are keyed by it).
pub type ParticleHandle = u64;

/// All spheres of a simulation, one array per quantity (SI units).
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct ParticleSet {
    /// Stable ids.
    pub id: Vec<ParticleHandle>,
    /// Centre positions, m.
    pub pos: Vec<DVec3>,
    /// Translational velocities, m/s.
    pub vel: Vec<DVec3>,
    /// Angular velocities, rad/s.
    pub omega: Vec<DVec3>,
    /// Radii, m.
    pub radius: Vec<f64>,
    /// True mass, kg (gravity and every reported result).
    pub mass: Vec<f64>,
    /// Inertial (density-scaled) mass, kg: what the equations of motion divide by.
    pub inertial_mass: Vec<f64>,
    /// Inertial (density-scaled) moment of inertia, kg m².
    pub inertia: Vec<f64>,
    /// Generation: 0 for an original grain, parent's + 1 for a fragment.
    pub generation: Vec<u32>,
    /// Next id to hand out.
    pub next_id: ParticleHandle,
}

impl ParticleSet {
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.id.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Appends a sphere at rest of radius `r` (m) and solid density `rho` (kg/m³); returns its handle.
    /// The inertial mass starts equal to the true mass (see [`ParticleSet::apply_density_scaling`]).
    pub fn push(&mut self, pos: DVec3, r: f64, rho: f64) -> ParticleHandle {
        let id = self.next_id;
        self.next_id += 1;
        let m = rho * sphere_volume(r);
        self.id.push(id);
        self.pos.push(pos);
        self.vel.push(DVec3::ZERO);
        self.omega.push(DVec3::ZERO);
        self.radius.push(r);
        self.mass.push(m);
        self.inertial_mass.push(m);
        self.inertia.push(0.4 * m * r * r);
        self.generation.push(0);
        id
    }

    /// Keeps the particles for which `keep[i]` is true, preserving order.
    pub fn retain(&mut self, keep: &[bool]) {
        let kept: Vec<usize> = (0..self.len())
            .filter(|&i| keep.get(i) == Some(&true))
            .collect();
        self.select(&kept);
    }

    /// Reorders the particles: new particle `k` is old particle `order[k]` (a permutation).
    pub fn permute(&mut self, order: &[usize]) {
        assert_eq!(order.len(), self.len(), "a permutation of every particle");
        self.select(order);
    }

    /// New particle `k` is old particle `order[k]`, in every array.
    fn select(&mut self, order: &[usize]) {
        fn apply<T: Copy + Send + Sync>(v: &mut Vec<T>, order: &[usize]) {
            *v = order.par_iter().map(|&k| v[k]).collect();
        }
        apply(&mut self.id, order);
        apply(&mut self.pos, order);
        apply(&mut self.vel, order);
        apply(&mut self.omega, order);
        apply(&mut self.radius, order);
        apply(&mut self.mass, order);
        apply(&mut self.inertial_mass, order);
        apply(&mut self.inertia, order);
        apply(&mut self.generation, order);
    }

    /// The order that sorts the particles by cells of about one mean diameter, in rows: slices
    /// across the sample's longest side in turn, each slice row by row along its longer side
    /// (lexicographic in (longest, shortest, middle) cell index). Particles close in space end
    /// up close in memory, and every neighbour of a particle lies within a slice or two of it
    /// (as far as a pair reaches), so the pair stage, which runs through the particles in
    /// order, reads its neighbours' data from a window that moves along with it and reads each
    /// line from memory about once a step. (A Morton curve, used before, keeps most
    /// neighbours nearer but puts a few percent of them far away, at the jumps of the curve,
    /// where each is a miss; docs/performance.md.) The rows run along the middle side, not the
    /// shortest, so that the particles on the walls at the ends of the shortest side (a bed's
    /// bottom and platen) come in a few runs of each slice instead of in every row. Ties keep
    /// index order.
    pub fn spatial_order(&self) -> Vec<usize> {
        self.spatial_order_split(0, 0.0)
    }

    /// [`ParticleSet::spatial_order`] in two halves: the first `split` particles are those
    /// lowest along the sample's longest side, the others follow, each half in its own rows.
    /// The particles of each half within `reach` (m) of the other half along that side come
    /// next to the split, so that the two threads of a step, each with a half, read and write
    /// each other's particles in one run of cache lines either side of it instead of in lines
    /// spread over the other's whole share. Ties keep index order; a `split` of 0 or past the
    /// last particle gives the plain order.
    pub fn spatial_order_split(&self, split: usize, reach: f64) -> Vec<usize> {
        let n = self.len();
        if n == 0 {
            return Vec::new();
        }
        let lo = self
            .pos
            .iter()
            .fold(DVec3::splat(f64::INFINITY), |a, &x| a.min(x));
        let hi = self
            .pos
            .iter()
            .fold(DVec3::splat(f64::NEG_INFINITY), |a, &x| a.max(x));
        let cell = 2.0 * self.radius.iter().sum::<f64>() / n as f64;
        // The axes from the longest side to the shortest (ties in axis order).
        let extent = hi - lo;
        let mut axes = [0usize, 1, 2];
        axes.sort_by(|&a, &b| extent[b].total_cmp(&extent[a]));
        let [longest, middle, shortest] = axes;
        // The cell's place in the rows in the low 60 bits, 20 bits an axis, below the
        // particle's group (far side of the first half, near side, near side of the second
        // half, far side): 16 bytes a particle with its index.
        let key = |x: DVec3, group: u8| {
            let c = ((x - lo) / cell)
                .max(DVec3::ZERO)
                .min(DVec3::splat(1_048_575.0));
            let place = (c[longest] as u64) << 40 | (c[shortest] as u64) << 20 | c[middle] as u64;
            (group as u64) << 60 | place
        };
        let mut group = vec![0u8; n];
        if split > 0 && split < n {
            let along = |k: u32| self.pos[k as usize][longest];
            let by_side = |a: &u32, b: &u32| along(*a).total_cmp(&along(*b)).then(a.cmp(b));
            let mut side: Vec<u32> = (0..n as u32).collect();
            side.select_nth_unstable_by(split, by_side);
            let top_of_first = side[..split]
                .iter()
                .map(|&k| along(k))
                .fold(f64::NEG_INFINITY, f64::max);
            let bottom_of_second = along(side[split]);
            for (rank, &k) in side.iter().enumerate() {
                group[k as usize] = if rank < split {
                    (along(k) > bottom_of_second - reach) as u8
                } else {
                    3 - (along(k) < top_of_first + reach) as u8
                };
            }
        }
        let mut order: Vec<(u64, u32)> = (0..n)
            .into_par_iter()
            .map(|k| (key(self.pos[k], group[k]), k as u32))
            .collect();
        drop(group);
        // No two entries are equal (each holds its index): the same order on any threads.
        order.par_sort_unstable();
        order.into_par_iter().map(|(_, k)| k as usize).collect()
    }

    /// Sets each particle's inertial mass to `max(m, m_min)` where `m_min` is the mass a sphere
    /// of radius `r_min` (m) and density `rho` (kg/m³) would have scaled by `factor` in volume terms:
    /// small grains are made heavier so that one global time step stays stable, while `mass` stays true.
    /// `factor = 1` and `r_min = 0` switch scaling off.
    pub fn apply_density_scaling(&mut self, factor: f64, r_min: f64, rho: f64) {
        let m_floor = rho * sphere_volume(r_min);
        for i in 0..self.len() {
            let m = self.mass[i] * factor;
            let mi = m.max(m_floor * factor);
            self.inertial_mass[i] = mi;
            self.inertia[i] = 0.4 * mi * self.radius[i] * self.radius[i];
        }
    }

    /// Total solid volume, m³.
    pub fn solid_volume(&self) -> f64 {
        self.radius.iter().map(|&r| sphere_volume(r)).sum()
    }

    /// Total true mass, kg.
    pub fn total_mass(&self) -> f64 {
        self.mass.iter().sum()
    }

    /// Smallest and largest radius, m (`(inf, 0)` when empty).
    pub fn radius_range(&self) -> (f64, f64) {
        self.radius
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(lo, hi), &r| {
                (lo.min(r), hi.max(r))
            })
    }
}

/// Volume of a sphere of radius `r` (m), m³.
#[inline]
pub fn sphere_volume(r: f64) -> f64 {
    4.0 / 3.0 * std::f64::consts::PI * r * r * r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_stable_across_removal() {
        let mut p = ParticleSet::default();
        for k in 0..4 {
            p.push(DVec3::splat(k as f64), 1.0, 1.0);
        }
        p.retain(&[true, false, true, true]);
        assert_eq!(p.id, vec![0, 2, 3]);
        assert_eq!(p.push(DVec3::ZERO, 1.0, 1.0), 4);
        assert!((p.mass[0] - sphere_volume(1.0)).abs() < 1e-15);
    }

    #[test]
    fn density_scaling_keeps_true_mass() {
        let mut p = ParticleSet::default();
        p.push(DVec3::ZERO, 1.0, 1.0);
        p.push(DVec3::ZERO, 0.1, 1.0);
        p.apply_density_scaling(1.0, 0.5, 1.0);
        assert_eq!(p.inertial_mass[0], p.mass[0]);
        assert!((p.inertial_mass[1] - sphere_volume(0.5)).abs() < 1e-15);
        assert!((p.mass[1] - sphere_volume(0.1)).abs() < 1e-15);
    }

    #[test]
    fn split_order_puts_the_halves_apart_and_their_facing_layers_next_to_the_split() {
        // A 12 × 3 × 2 block of unit cells, longest along x, pushed in a scrambled order.
        let mut p = ParticleSet::default();
        for k in 0..72 {
            let k = (k * 29) % 72;
            let c = DVec3::new((k % 12) as f64, (k / 12 % 3) as f64, (k / 36) as f64);
            p.push(c, 0.5, 1.0);
        }
        let split = 30;
        let order = p.spatial_order_split(split, 2.5);
        let mut seen = order.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..72).collect::<Vec<_>>(), "a permutation");
        let x: Vec<f64> = order.iter().map(|&k| p.pos[k].x).collect();
        // The first 30 are the lowest in x: columns 0–4 whole (30 cells).
        assert!(x[..split].iter().all(|&v| v <= 4.0));
        assert!(x[split..].iter().all(|&v| v >= 5.0));
        // Within 2.5 of the other half: columns 3 and 4 below, 5 and 6 above, next to the
        // split; the far columns on the outside.
        assert!(x[..18].iter().all(|&v| v <= 2.0), "{x:?}");
        assert!(x[18..split].iter().all(|&v| v >= 3.0), "{x:?}");
        assert!(x[split..split + 12].iter().all(|&v| v <= 6.0), "{x:?}");
        assert!(x[split + 12..].iter().all(|&v| v >= 7.0), "{x:?}");
        // No split: the plain curve.
        assert_eq!(p.spatial_order_split(0, 1.5), p.spatial_order());
        assert_eq!(p.spatial_order_split(72, 1.5), p.spatial_order());
    }

    #[test]
    fn spatial_order_runs_in_rows_across_the_longest_side() {
        let mut p = ParticleSet::default();
        // A block of 4 × 3 × 2 unit cells (x longest, then y, then z), pushed in a scrambled
        // order: one particle at the centre of each cell.
        let cells: Vec<[usize; 3]> = (0..24).map(|k| [k % 4, k / 4 % 3, k / 12]).collect();
        let pushed: Vec<usize> = (0..24).map(|k| (k * 7 + 5) % 24).collect();
        for &k in &pushed {
            let [x, y, z] = cells[k];
            p.push(
                DVec3::new(x as f64, y as f64, z as f64) + DVec3::splat(0.5),
                0.5,
                1.0,
            );
        }
        let order = p.spatial_order();
        // Slices across x in turn; in each, the rows along y, one z after the other.
        let place: Vec<[usize; 3]> = order.iter().map(|&k| cells[pushed[k]]).collect();
        let mut expected = cells.clone();
        expected.sort_by_key(|&[x, y, z]| (x, z, y));
        assert_eq!(place, expected);
        let ids = p.id.clone();
        p.permute(&order);
        assert_eq!(p.id, order.iter().map(|&k| ids[k]).collect::<Vec<_>>());
        assert_eq!(p.pos[0], DVec3::splat(0.5));
    }
}
