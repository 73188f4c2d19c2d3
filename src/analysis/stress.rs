//! Love–Weber particle stresses and the boundary-average stress of a sample
//! (SCIENCE.md §1–2). Compression is positive.

use crate::dem::World;
use crate::dem::contact::pair_geometry;
use crate::dem::particles::sphere_volume;
use crate::math::{DVec3, Sym3};
use rayon::prelude::*;

/// Average stress of every particle, Pa: `σ̄ = −(1/V_p) Σ_c x^c ⊗ f^c` (symmetrised) over its
/// particle and wall contacts, and its number of force-carrying contacts. Contacts whose
/// reference overlap is still decaying (fragments being separated) are left out.
pub fn particle_stresses(w: &World) -> (Vec<Sym3>, Vec<u32>) {
    let all = particle_stress_states(w);
    (
        all.iter().map(|s| s.stress).collect(),
        all.iter().map(|s| s.contacts).collect(),
    )
}

/// What the crushing criteria need of a particle.
#[derive(Clone, Copy, Debug, Default)]
pub struct ParticleStressState {
    /// Love–Weber stress, Pa.
    pub stress: Sym3,
    /// Force-carrying contacts (walls included, decaying fragment contacts not).
    pub contacts: u32,
    /// Largest normal contact force, N.
    pub max_normal_force: f64,
    /// Sum of normal contact force magnitudes, N.
    pub normal_force_sum: f64,
}

/// Stress, contact count and largest normal force of every particle (see [`particle_stresses`]).
pub fn particle_stress_states(w: &World) -> Vec<ParticleStressState> {
    let p = &w.particles;
    let c = &w.contacts;
    debug_assert!(
        !c.results_stale(),
        "per-pair results read after a sums-only stage"
    );
    (0..p.len())
        .into_par_iter()
        .map(|k| {
            let mut s = Sym3::ZERO;
            let mut n = 0u32;
            let (mut fmax, mut fsum) = (0.0f64, 0.0);
            for (pair, is_j) in c.pairs_of(k) {
                if c.normal_force[pair] <= 0.0 || c.reference_overlap(pair) > 0.0 {
                    continue;
                }
                let (a, b) = (c.i[pair] as usize, c.j[pair] as usize);
                let (_, _, ca, cb) = pair_geometry(p.pos[a], p.radius[a], p.pos[b], p.radius[b]);
                let (branch, f) = if is_j {
                    (cb, -c.force[pair])
                } else {
                    (ca, c.force[pair])
                };
                s += Sym3::sym_outer(branch, f);
                n += 1;
                fmax = fmax.max(c.normal_force[pair]);
                fsum += c.normal_force[pair];
            }
            for c in w.wall_contacts.of(k) {
                let f = c.force;
                if f == DVec3::ZERO {
                    continue;
                }
                let (normal, dist) = w.walls[c.wall as usize].normal_and_distance(p.pos[k]);
                let overlap = p.radius[k] - dist;
                s += Sym3::sym_outer(-normal * (p.radius[k] - 0.5 * overlap), f);
                n += 1;
                let fn_wall = f.dot(normal).max(0.0);
                fmax = fmax.max(fn_wall);
                fsum += fn_wall;
            }
            ParticleStressState {
                stress: s.scale(-1.0 / sphere_volume(p.radius[k])),
                contacts: n,
                max_normal_force: fmax,
                normal_force_sum: fsum,
            }
        })
        .collect()
}

/// Boundary-average stress of the sample, Pa: `−(1/V) Σ_wall contacts (x − x₀) ⊗ f`, with `f`
/// the force a wall exerts on a grain and `x₀` the reference point (mid-height on the axis).
pub fn boundary_stress(w: &World, x0: DVec3, volume: f64) -> Sym3 {
    let total: DVec3 = w.last.wall_force.iter().copied().sum();
    let m = w.last.wall_moment + Sym3::sym_outer(x0, total).scale(-1.0);
    m.scale(-1.0 / volume)
}

/// Volume average of the particle stresses, `Σ V_p σ̄_p / V`, Pa.
pub fn volume_averaged_stress(w: &World, stresses: &[Sym3], volume: f64) -> Sym3 {
    let mut s = Sym3::ZERO;
    for (k, t) in stresses.iter().enumerate() {
        s += t.scale(sphere_volume(w.particles.radius[k]));
    }
    s.scale(1.0 / volume)
}

/// Sum of the inward radial force magnitudes that wall `wall` (a ring) exerts on the grains, N.
pub fn ring_radial_force(w: &World, wall: usize) -> f64 {
    w.wall_contacts
        .iter()
        .filter(|c| c.wall as usize == wall && c.force != DVec3::ZERO)
        .map(|c| {
            let x = w.particles.pos[c.particle as usize];
            c.force.dot(w.walls[wall].normal_and_distance(x).0)
        })
        .sum()
}
