//! Struct-of-arrays particle state with stable ids that survive insertion and removal.

use crate::math::DVec3;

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
        fn filter<T: Copy>(v: &mut Vec<T>, keep: &[bool]) {
            let mut k = keep.iter();
            v.retain(|_| *k.next().unwrap_or(&false));
        }
        filter(&mut self.id, keep);
        filter(&mut self.pos, keep);
        filter(&mut self.vel, keep);
        filter(&mut self.omega, keep);
        filter(&mut self.radius, keep);
        filter(&mut self.mass, keep);
        filter(&mut self.inertial_mass, keep);
        filter(&mut self.inertia, keep);
        filter(&mut self.generation, keep);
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
}
