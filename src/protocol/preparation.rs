//! Sample preparation by radius growth and seating, with the preparation friction adjusted by
//! bisection until the void ratio after seating matches the target.
//!
//! 1. Diameters are drawn from the grading (mass-weighted, seeded).
//! 2. The cell is sized so that the grains at the target void ratio fill it to the chosen height.
//! 3. The grains are placed at random without overlap at the size that fills a quarter of the cell (random
//!    sequential insertion, at most 80 % of their size), then grown to full size in the fixed cell with friction `μ_prep`.
//! 4. The top platen is servo-controlled to the seating stress (the first stage), still with
//!    `μ_prep`; then the true friction is restored and the sample re-equilibrated.
//!
//! Lower `μ_prep` gives a denser sample (frictionless spheres jam near e = 0.56); `μ_prep = μ`
//! gives the loosest this protocol makes. The friction is bisected on [0, μ] until
//! `|e − e_target| < tolerance` or the attempts run out (the closest attempt is kept).

use super::oedometer::{
    Cell, NoCrushing, StageControl, StageError, StageProgress, StageResume, TOP, run_stage,
};
use crate::dem::{ParticleSet, SolverParameters, World};
use crate::math::DVec3;
use rand::{Rng, RngExt};
use std::f64::consts::PI;

/// Lowest preparation friction. Frictionless packings are marginally stable and take very long
/// to settle; this floor keeps the densest attempt quick at a void ratio within about 0.01 of
/// the frictionless one.
pub const MIN_PREPARATION_FRICTION: f64 = 0.02;

/// Solid fraction at which grains are placed before they grow.
pub const PLACEMENT_SOLID_FRACTION: f64 = 0.25;

/// Grain placement: random sequential insertion in a cylinder of radius `cell_r` and height
/// `height` (m) of spheres with radii `radii` (m), largest first. Returns centres, m.
pub fn random_placement<R: Rng + ?Sized>(
    radii: &[f64],
    cell_r: f64,
    height: f64,
    rng: &mut R,
) -> Result<Vec<DVec3>, String> {
    let r_max = radii.iter().cloned().fold(0.0, f64::max);
    let cell = 2.0 * r_max;
    let key = |x: DVec3| crate::math::grid_cell(x, cell);
    let mut grid: std::collections::HashMap<[i64; 3], Vec<usize>> =
        std::collections::HashMap::new();
    let mut pos: Vec<DVec3> = Vec::with_capacity(radii.len());
    for (k, &r) in radii.iter().enumerate() {
        let mut placed = false;
        for _ in 0..20_000 {
            let (a, b): (f64, f64) = (rng.random(), rng.random());
            let rho = (cell_r - r) * a.sqrt();
            let th = 2.0 * PI * b;
            let z = r + (height - 2.0 * r) * rng.random::<f64>();
            let x = DVec3::new(rho * th.cos(), rho * th.sin(), z);
            let c = key(x);
            let mut free = true;
            'search: for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if let Some(list) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                            for &j in list {
                                let d = radii[j] + r;
                                if (pos[j] - x).length_squared() < d * d {
                                    free = false;
                                    break 'search;
                                }
                            }
                        }
                    }
                }
            }
            if free {
                grid.entry(c).or_default().push(k);
                pos.push(x);
                placed = true;
                break;
            }
        }
        if !placed {
            return Err(format!(
                "could not place grain {k} of {} without overlap: the cell is too small",
                radii.len()
            ));
        }
    }
    Ok(pos)
}

/// Grows every radius from `start_scale` to 1 over `steps` time steps (masses are those of the
/// full size throughout), rebuilding the contact list whenever the growth could use up the
/// part of the skin reserved for it. `full_radius_by_id[id]` (m) is the full radius of the
/// grain with id `id`: the world orders its particles in space already when it is built and
/// again at its rebuilds ([`World::spatial_sort_min`]), so no order of the particles is a safe
/// key. `before_step` runs before every step (the servo).
pub fn grow_radii(
    w: &mut World,
    full_radius_by_id: &[f64],
    start_scale: f64,
    steps: usize,
    before_step: &mut dyn FnMut(&mut World),
) -> Result<(), crate::dem::DemFault> {
    assert_eq!(
        full_radius_by_id.len(),
        w.particles.len(),
        "one full radius per particle id (a fresh set: ids 0..n)"
    );
    let r_max = full_radius_by_id.iter().cloned().fold(0.0, f64::max);
    let allowance = 0.5 * w.solver.skin;
    w.contacts.growth_allowance = allowance;
    let mut scale_at_rebuild = start_scale;
    for s in 1..=steps {
        let scale = start_scale + (1.0 - start_scale) * s as f64 / steps as f64;
        // By id, in whatever order the last rebuild left the particles.
        for (r, &id) in w.particles.radius.iter_mut().zip(&w.particles.id) {
            *r = full_radius_by_id[id as usize] * scale;
        }
        if (scale - scale_at_rebuild) * r_max > 0.5 * allowance {
            w.contacts.invalidate();
            scale_at_rebuild = scale;
        }
        before_step(w);
        w.step()?;
    }
    w.contacts.growth_allowance = 0.0;
    Ok(())
}

/// Inputs of the preparation.
pub struct PreparationPlan<'a> {
    /// Grain diameters, m.
    pub diameters: &'a [f64],
    /// Solid density, kg/m³.
    pub density: f64,
    /// Density scaling factor and the diameter below which inertia is raised, m.
    pub scaling: (f64, f64),
    /// The cell.
    pub cell: Cell,
    /// Target void ratio.
    pub target_void_ratio: f64,
    /// Accepted |e − target|.
    pub tolerance: f64,
    /// Attempts.
    pub attempts: usize,
    /// Preparation friction of the first attempt (0 = the lowest, [`MIN_PREPARATION_FRICTION`]).
    pub first_friction: f64,
    /// Seating stress, Pa.
    pub seating_pa: f64,
    /// True interparticle friction.
    pub friction: f64,
    /// Solver parameters of the run (the time step among them).
    pub solver: SolverParameters,
    /// Pair parameters with the true friction.
    pub pair: crate::dem::PairParameters,
    /// Stage control.
    pub control: StageControl,
    /// Growth steps.
    pub growth_steps: usize,
    /// Seed.
    pub seed: u64,
}

/// Result of the preparation.
pub struct Prepared {
    /// The seated sample.
    pub world: World,
    /// Preparation friction of the kept attempt.
    pub friction_used: f64,
    /// Void ratio of each attempt (friction, e).
    pub attempts: Vec<(f64, f64)>,
    /// Steps spent, all attempts.
    pub steps: u64,
}

/// Height (m) of the sample of solid volume `vs` (m³) at void ratio `e` in a cell of radius `r` (m).
pub fn height_at_void_ratio(vs: f64, e: f64, r: f64) -> f64 {
    vs * (1.0 + e) / (PI * r * r)
}

/// Prepares a sample. `progress` sees the seating stages (stage number 0).
pub fn prepare(
    plan: &PreparationPlan,
    progress: &mut dyn FnMut(&StageProgress) -> Result<(), String>,
) -> Result<Prepared, StageError> {
    // Grains are placed at the size that fills a quarter of the cell (random insertion jams
    // near 0.38 and slows down well before), at most 80 % of their true size.
    let start_scale = (PLACEMENT_SOLID_FRACTION * (1.0 + plan.target_void_ratio))
        .cbrt()
        .min(0.8);
    const PREPARATION_SPEEDUP: f64 = 50.0;
    let radii: Vec<f64> = plan.diameters.iter().map(|d| 0.5 * d).collect();
    let mut order: Vec<usize> = (0..radii.len()).collect();
    order.sort_by(|&a, &b| radii[b].total_cmp(&radii[a]));
    let sorted: Vec<f64> = order.iter().map(|&k| radii[k]).collect();
    let vs: f64 = sorted
        .iter()
        .map(|&r| crate::dem::particles::sphere_volume(r))
        .sum();
    let h = height_at_void_ratio(vs, plan.target_void_ratio, plan.cell.radius_m);
    let small: Vec<f64> = sorted.iter().map(|r| r * start_scale).collect();
    let mut rng = crate::math::stream(plan.seed, 0, 0x9ac);
    let pos =
        random_placement(&small, plan.cell.radius_m, h, &mut rng).map_err(StageError::Stopped)?;

    let attempt = |mu: f64,
                   progress: &mut dyn FnMut(&StageProgress) -> Result<(), String>|
     -> Result<(World, f64, u64), StageError> {
        let mut p = ParticleSet::default();
        for (x, &r) in pos.iter().zip(&sorted) {
            p.push(*x, r, plan.density);
        }
        p.apply_density_scaling(plan.scaling.0, 0.5 * plan.scaling.1, plan.density);
        for (r, &rs) in p.radius.iter_mut().zip(&small) {
            *r = rs;
        }
        let mut pair = plan.pair;
        pair.friction = mu;
        let mut solver = plan.solver;
        let g = solver.gravity;
        solver.gravity = DVec3::ZERO;
        // Frictionless walls while growing: wall friction would spin the grains up.
        let mut walls = plan.cell.walls(h);
        for wall in &mut walls {
            wall.params.friction = 0.0;
        }
        let mut w = World::new(p, walls, pair, solver);
        // The platen follows the growth under the seating stress, so no attempt is ever
        // compressed far beyond it; preparation is not a measurement, so it may go faster.
        let mut servo = plan.control.servo;
        servo.max_speed *= PREPARATION_SPEEDUP;
        let area = plan.cell.area();
        // The grains were pushed in `sorted`'s order, so their ids index it.
        grow_radii(
            &mut w,
            &sorted,
            start_scale,
            plan.growth_steps,
            &mut |w: &mut World| {
                let sigma_top = -w.last.wall_force[TOP].z / area;
                let vz = servo.velocity(
                    plan.seating_pa,
                    sigma_top,
                    w.last.wall_stiffness[TOP],
                    area,
                    w.solver.dt,
                    1.0,
                );
                w.walls[TOP].velocity = DVec3::new(0.0, 0.0, vz);
            },
        )?;
        w.solver.gravity = g;
        // The growth is fast and not a measurement: its kinetic energy (spin above all, which
        // frictionless grains could not lose again) is removed before seating.
        w.particles.vel.iter_mut().for_each(|v| *v = DVec3::ZERO);
        w.particles.omega.iter_mut().for_each(|v| *v = DVec3::ZERO);
        for (wall, real) in w.walls.iter_mut().zip(plan.cell.walls(0.0)) {
            wall.params = real.params;
        }
        let mut steps = plan.growth_steps as u64;
        // Low-friction packings settle slowly: settle loosely first, then restore the friction
        // and settle to the full tolerance.
        let mut rough = plan.control;
        rough.equilibrium_tolerance *= 10.0;
        steps += run_stage(
            &mut w,
            &plan.cell,
            vs,
            0,
            plan.seating_pa,
            &rough,
            progress,
            &mut NoCrushing,
            StageResume::new_stage(&mut |_| false),
        )?
        .steps as u64;
        w.pair_params.friction = plan.friction;
        // Restoring the friction: springs of sliding contacts stay within the larger cap.
        steps += run_stage(
            &mut w,
            &plan.cell,
            vs,
            0,
            plan.seating_pa,
            &plan.control,
            progress,
            &mut NoCrushing,
            StageResume::new_stage(&mut |_| false),
        )?
        .steps as u64;
        let families = vec![u64::MAX; w.particles.len()];
        let e = super::oedometer::VolumeState::measure(&w, &plan.cell, &families, 0.0).void_ratio();
        Ok((w, e, steps))
    };

    // Nearly frictionless first (the densest this protocol makes) unless the plan names a first
    // friction. Then bisection on [MIN_PREPARATION_FRICTION, μ]. An attempt that cannot settle
    // (a loose packing that keeps collapsing) counts as too loose.
    let (mut lo, mut hi) = (MIN_PREPARATION_FRICTION.min(plan.friction), plan.friction);
    let mut mu = if plan.first_friction > 0.0 {
        plan.first_friction.clamp(lo, hi)
    } else {
        lo
    };
    let mut best: Option<(World, f64, f64)> = None;
    let mut tried = Vec::new();
    let mut steps = 0;
    for _ in 0..plan.attempts {
        let e = match attempt(mu, progress) {
            Ok((w, e, s)) => {
                steps += s;
                let err = (e - plan.target_void_ratio).abs();
                if best
                    .as_ref()
                    .is_none_or(|b| err < (b.2 - plan.target_void_ratio).abs())
                {
                    best = Some((w, mu, e));
                }
                e
            }
            Err(StageError::NotConverged { steps: s, .. }) => {
                steps += s as u64;
                f64::INFINITY
            }
            Err(other) => return Err(other),
        };
        tried.push((mu, e));
        let err = (e - plan.target_void_ratio).abs();
        if err < plan.tolerance || (mu == lo && e > plan.target_void_ratio && tried.len() == 1) {
            break;
        }
        // Too loose: less friction. Too dense: more.
        if e > plan.target_void_ratio {
            hi = mu;
        } else {
            lo = mu;
        }
        mu = 0.5 * (lo + hi);
    }
    let Some((mut world, friction_used, _)) = best else {
        return Err(StageError::Stopped(format!(
            "no preparation attempt settled at the seating stress (tried friction {:?}); raise solver.max_steps_per_stage",
            tried.iter().map(|t| t.0).collect::<Vec<_>>()
        )));
    };
    world.energy = Default::default();
    Ok(Prepared {
        world,
        friction_used,
        attempts: tried,
        steps,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::bench::{PEER_DENSITY_KG_M3, peer_contact_law};

    /// The world sorts its particles when it is built and at its rebuilds; the growth must keep
    /// giving each grain its own size (a growth by index gave sorted grains the sizes of others,
    /// their masses and inertias staying those of their own sizes).
    #[test]
    fn growth_keeps_each_radius_with_its_grain_when_the_world_reorders() {
        // Two chunks: the world sorts already when it is built.
        let n = 2 * crate::dem::step::PARTICLE_CHUNK;
        let full: Vec<f64> = (0..n).map(|k| [0.6e-3, 0.4e-3, 0.5e-3][k % 3]).collect();
        let scale = 0.6;
        let small: Vec<f64> = full.iter().map(|r| r * scale).collect();
        let (cell_r, h) = (7e-3, 12e-3);
        let pos = random_placement(&small, cell_r, h, &mut crate::math::stream(1, 0, 1))
            .expect("room for the grains");
        let mut p = ParticleSet::default();
        for (x, &r) in pos.iter().zip(&full) {
            p.push(*x, r, PEER_DENSITY_KG_M3);
        }
        p.radius.clone_from(&small);
        let law = peer_contact_law();
        let cell = Cell {
            radius_m: cell_r,
            ring: law,
            platen: law,
        };
        let solver = SolverParameters {
            dt: 2e-7,
            gravity: DVec3::ZERO,
            local_damping: 0.7,
            skin: 0.1 * 0.4e-3,
        };
        let mut w = World::new(p, cell.walls(h), law, solver);
        let ids_at_build = w.particles.id.clone();
        assert!(
            ids_at_build.windows(2).any(|e| e[0] > e[1]),
            "the world reordered its grains when it was built"
        );
        // And at every rebuild.
        w.spatial_sort_min = 0;
        grow_radii(&mut w, &full, scale, 200, &mut |_| {}).expect("finite");
        assert_ne!(
            w.particles.id, ids_at_build,
            "the world reordered its grains during the growth"
        );
        for (k, &id) in w.particles.id.iter().enumerate() {
            let r = full[id as usize];
            assert_eq!(w.particles.radius[k], r, "grain id {id}");
            let m = PEER_DENSITY_KG_M3 * crate::dem::particles::sphere_volume(r);
            assert_eq!(
                w.particles.mass[k], m,
                "grain id {id}: mass of its own size"
            );
            assert_eq!(
                w.particles.inertia[k],
                0.4 * m * r * r,
                "grain id {id}: moment of inertia of its own size"
            );
        }
    }
}
