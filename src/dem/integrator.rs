//! Velocity Verlet (its first half kick and drift; the second half kick is done by the gather
//! stage of `World::step`, and on steps that look ahead the next step's first half kick and
//! drift too), Cundall's local damping and the critical time step.

use crate::dem::materials::{ContactModel, Material, rayleigh_time_step};
use crate::dem::parallel::for_each_affine;
use crate::dem::particles::ParticleSet;
use crate::dem::step::PARTICLE_CHUNK;
use crate::math::DVec3;
use rayon::prelude::*;

/// First half of velocity Verlet: `v += a dt/2`, `ω += α dt/2`, `x += v dt`. Then clears
/// `force` and `torque` to `+0`, the start of the pair stage's sums
/// ([`crate::dem::contact::ContactSet::compute_forces_zeroed`]): the lines are at hand here.
///
/// In chunks of [`PARTICLE_CHUNK`] particles, shared out over the threads as the gather's are.
pub fn kick_drift(p: &mut ParticleSet, force: &mut [DVec3], torque: &mut [DVec3], dt: f64) {
    let h = 0.5 * dt;
    let c = PARTICLE_CHUNK;
    let chunks: Vec<_> = p
        .pos
        .chunks_mut(c)
        .zip(p.vel.chunks_mut(c))
        .zip(p.omega.chunks_mut(c))
        .zip(force.chunks_mut(c).zip(torque.chunks_mut(c)))
        .zip(p.inertial_mass.chunks(c).zip(p.inertia.chunks(c)))
        .collect();
    for_each_affine(chunks, |_, ((((x, v), w), (f, t)), (m, i))| {
        for k in 0..x.len() {
            v[k] += f[k] * (h / m[k]);
            w[k] += t[k] * (h / i[k]);
            x[k] += v[k] * dt;
        }
        f.fill(DVec3::ZERO);
        t.fill(DVec3::ZERO);
    });
}

/// Cundall's non-viscous local damping: each component of `f` is reduced by
/// `alpha |f| sign(v)`. Returns the power it removes, W (≥ 0).
#[inline]
pub fn local_damping(f: &mut DVec3, v: DVec3, alpha: f64) -> f64 {
    if alpha == 0.0 {
        return 0.0;
    }
    let mut power = 0.0;
    for k in 0..3 {
        let d = alpha * f[k].abs();
        // No damping where `v` is 0: then `d · 0` takes and adds `+0`, which leaves `f` and
        // the power as they were, to the bit (for finite forces), without a branch.
        let s = if v[k] != 0.0 { v[k].signum() } else { 0.0 };
        f[k] -= d * s;
        power += d * v[k].abs();
    }
    power
}

/// Critical time step of the assembly, s: Rayleigh's over the particle with the smallest
/// `r √(ρ_inertial)` for Hertz–Mindlin, `√(m/k_n)` for linear springs. Uses inertial (scaled) masses.
pub fn critical_time_step(p: &ParticleSet, grain: &Material, model: &ContactModel) -> f64 {
    (0..p.len())
        .into_par_iter()
        .map(|i| {
            let r = p.radius[i];
            match model {
                ContactModel::HertzMindlin => {
                    let rho = p.inertial_mass[i] / crate::dem::particles::sphere_volume(r);
                    rayleigh_time_step(r, rho, grain)
                }
                ContactModel::Linear { kn, .. } => (p.inertial_mass[i] / kn).sqrt(),
            }
        })
        .reduce(|| f64::INFINITY, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_damping_opposes_velocity() {
        let mut f = DVec3::new(1.0, -2.0, 0.5);
        let p = local_damping(&mut f, DVec3::new(1.0, 1.0, 0.0), 0.5);
        assert_eq!(f, DVec3::new(0.5, -3.0, 0.5));
        assert!((p - (0.5 + 1.0)).abs() < 1e-15);
    }
}
