//! The shared benchmark problem of `../shared/peers/` (the same in LIGGGHTS, LAMMPS and YADE):
//! 10,000 spheres in a 22.8 mm box with frictional walls, Hertz–Mindlin with history
//! (E = 1e8 Pa, ν = 0.25, μ = 0.5, e = 0.5), gravity, a top platen moving down at 0.02 m/s,
//! fixed time step 1e-6 s, skin 0.1 mm, no numerical damping.

use crate::dem::materials::{ContactModel, Material, PairParameters};
use crate::dem::{ParticleSet, SolverParameters, Wall, World};
use crate::math::DVec3;
use crate::protocol::oedometer::{Cell, TOP};
use std::time::Instant;

/// The benchmark's packing, `x,y,z,radius` (copied from `../shared/peers/common/packing.csv`).
pub const PEER_PACKING_CSV: &str = include_str!("../../data/peer_packing.csv");
/// Side of the box, m (`xhi` of `packing.data`).
pub const BOX_SIDE_M: f64 = 2.28e-2;
/// Initial platen height, m (`ztop=` of `packing.data`).
pub const PLATEN_Z_M: f64 = 1.796289201e-2;
/// Platen speed, m/s (downwards).
pub const PLATEN_SPEED_M_S: f64 = 0.02;

/// Result of a benchmark run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BenchResult {
    /// Particles.
    pub particles: usize,
    /// Timed steps.
    pub steps: usize,
    /// Untimed warm-up steps.
    pub warmup_steps: usize,
    /// Worker threads.
    pub threads: usize,
    /// Wall-clock seconds of the timed steps.
    pub wall_seconds: f64,
    /// `particles × steps / wall_seconds`.
    pub particle_steps_per_second: f64,
    /// `2 × touching particle pairs / N`, averaged over samples every 2,000 timed steps and both ends.
    pub contacts_per_particle: f64,
    /// Touching particle pairs (the average behind `contacts_per_particle`) × steps / wall seconds.
    pub contact_steps_per_second: f64,
    /// Smallest and largest grain diameter, m.
    pub diameter_range_m: [f64; 2],
    /// Time step, s.
    pub dt_s: f64,
    /// Force on the top platen at the end, N.
    pub platen_force_n: f64,
    /// Verlet-list rebuilds during the timed steps.
    pub rebuilds: u64,
    /// Seconds per stage: integrate, neighbours, pair forces, walls+gather.
    pub stage_seconds: [f64; 4],
    /// Build of the pair kernel that ran (`avx512`, `avx2` or `portable`).
    pub kernel: String,
}

/// Builds the benchmark world from `x,y,z,radius` rows, tiled `tiles × tiles` times in x–y
/// inside one box with walls on its outside.
///
/// Neighbouring tiles are mirror images (tile `(tx, ty)` is the bed reflected in x where `tx`
/// is odd and in y where `ty` is odd), so across every inner seam a grain that leaned on a wall
/// of the bed meets its own image at the same height: the seams hold the bed as its walls did,
/// and the grains, their contacts and the contacts per grain stay those of the bed. Copies
/// side by side without reflection meet at seams where nothing fits, and the beds relax into
/// them (3.5 contacts per grain instead of 4.5, and most of the Verlet rebuilds).
pub fn bench_world(rows: &[[f64; 4]], tiles: usize) -> World {
    let mut p = ParticleSet::default();
    let side = |t: usize, u: f64| {
        let base = t as f64 * BOX_SIDE_M;
        if t % 2 == 1 {
            base + (BOX_SIDE_M - u)
        } else {
            base + u
        }
    };
    for tx in 0..tiles {
        for ty in 0..tiles {
            for r in rows {
                let x = DVec3::new(side(tx, r[0]), side(ty, r[1]), r[2]);
                p.push(x, r[3], PEER_DENSITY_KG_M3);
            }
        }
    }
    let params = peer_contact_law();
    let l = BOX_SIDE_M * tiles as f64;
    let plane = |name: &str, point: DVec3, normal: DVec3, v: f64| Wall {
        velocity: DVec3::new(0.0, 0.0, v),
        ..Wall::plane(name, point, normal, params)
    };
    let walls = vec![
        plane("x0", DVec3::ZERO, DVec3::X, 0.0),
        plane("x1", DVec3::new(l, 0.0, 0.0), -DVec3::X, 0.0),
        plane("y0", DVec3::ZERO, DVec3::Y, 0.0),
        plane("y1", DVec3::new(0.0, l, 0.0), -DVec3::Y, 0.0),
        plane("bottom", DVec3::ZERO, DVec3::Z, 0.0),
        plane(
            "top",
            DVec3::new(0.0, 0.0, PLATEN_Z_M),
            -DVec3::Z,
            -PLATEN_SPEED_M_S,
        ),
    ];
    let solver = SolverParameters {
        dt: 1e-6,
        gravity: DVec3::new(0.0, 0.0, -9.81),
        local_damping: 0.0,
        skin: 1e-4,
    };
    World::new(p, walls, params, solver)
}

/// Grain density of the peer problem, kg/m³.
pub const PEER_DENSITY_KG_M3: f64 = 2650.0;
/// Grain material of the peer problem (soft, so the benchmark stays short).
pub const PEER_MATERIAL: Material = Material {
    youngs_modulus_pa: 1e8,
    poisson_ratio: 0.25,
};

/// The peer problem's contact law, for grains and walls alike: Hertz–Mindlin, μ = 0.5,
/// restitution 0.5, no rolling resistance.
pub fn peer_contact_law() -> PairParameters {
    PairParameters::new(
        ContactModel::HertzMindlin,
        &PEER_MATERIAL,
        &PEER_MATERIAL,
        0.5,
        0.5,
        0.0,
    )
}

/// Builds a benchmark world from an oedometer packing made by `grainbreak run`
/// (`packing_initial.csv`: cell axis on x = y = 0, bottom at z = 0), with the peer problem's
/// material and contact law, in the oedometer cell with its ring through the outermost grain
/// and its top platen on the highest. The skin is 0.1 of the smallest diameter (the run's
/// default). The time step is the same fraction of the smallest grain's Rayleigh time as the
/// peer problem's (1e-6 s against 1.25e-5 s for its smallest grains, of 0.45 mm radius: 0.08),
/// and the platen moves 2e-5 smallest diameters per step, as in the peer problem. Errors name
/// the problem with the packing.
pub fn packing_world(pos: &[DVec3], radius: &[f64]) -> Result<World, String> {
    if pos.len() < 2 {
        return Err(format!("{} grains: at least 2 are needed", pos.len()));
    }
    let mut p = ParticleSet::default();
    for (&x, &r) in pos.iter().zip(radius) {
        p.push(x, r, PEER_DENSITY_KG_M3);
    }
    let (r_min, _) = p.radius_range();
    let ring = pos
        .iter()
        .zip(radius)
        .map(|(x, r)| x.truncate().length() + r)
        .fold(0.0, f64::max);
    let top = pos
        .iter()
        .zip(radius)
        .map(|(x, r)| x.z + r)
        .fold(0.0, f64::max);
    let low = pos
        .iter()
        .zip(radius)
        .map(|(x, r)| x.z - r)
        .fold(f64::INFINITY, f64::min);
    if low < -0.5 * r_min {
        return Err(format!(
            "the lowest grain reaches z = {low:e} m: an oedometer packing has its bottom at z = 0"
        ));
    }
    let params = peer_contact_law();
    let dt =
        0.08 * crate::dem::materials::rayleigh_time_step(r_min, PEER_DENSITY_KG_M3, &PEER_MATERIAL);
    let cell = Cell {
        radius_m: ring,
        ring: params,
        platen: params,
    };
    let mut walls = cell.walls(top);
    walls[TOP].velocity = DVec3::new(0.0, 0.0, -2e-5 * 2.0 * r_min / dt);
    let solver = SolverParameters {
        dt,
        gravity: DVec3::new(0.0, 0.0, -9.81),
        local_damping: 0.0,
        skin: 0.2 * r_min,
    };
    Ok(World::new(p, walls, params, solver))
}

/// Runs `warmup` untimed and `steps` timed steps on the benchmark world.
///
/// The loop runs on a worker of rayon's pool while the others wait for work busily
/// ([`crate::dem::step::with_busy_workers`]): each parallel stage then starts without waking a
/// thread (from outside the pool, that hand-over cost 8 % of the step on one thread).
pub fn run_bench(
    w: &mut World,
    warmup: usize,
    steps: usize,
    threads: usize,
) -> Result<BenchResult, crate::dem::DemFault> {
    // As the peers, the bench reads no per-pair result: the pair stage keeps only the sums.
    // Nor the unbalanced force ratio, nor the particles between steps (it looks ahead).
    let sums_only = std::mem::replace(&mut w.contacts.sums_only, true);
    let skip_unbalance = std::mem::replace(&mut w.skip_unbalance, true);
    let look_ahead = std::mem::replace(&mut w.look_ahead, true);
    let ran = crate::dem::step::with_busy_workers(|| run_bench_here(w, warmup, steps, threads));
    w.contacts.sums_only = sums_only;
    w.skip_unbalance = skip_unbalance;
    w.look_ahead = look_ahead;
    ran
}

fn run_bench_here(
    w: &mut World,
    warmup: usize,
    steps: usize,
    threads: usize,
) -> Result<BenchResult, crate::dem::DemFault> {
    let cpp = |w: &World| 2.0 * w.last.pairs.touching as f64 / w.particles.len() as f64;
    // The last step of each phase does not look ahead: the timed steps do all their kicks and
    // drifts, and the world is left at a whole step.
    let look_ahead = w.look_ahead;
    for s in 1..=warmup {
        w.look_ahead = look_ahead && s < warmup;
        w.step()?;
    }
    let mut samples = vec![cpp(w)];
    let rebuilds0 = w.contacts.rebuilds;
    w.timers = Default::default();
    let t0 = Instant::now();
    for s in 1..=steps {
        w.look_ahead = look_ahead && s < steps;
        w.step()?;
        if s % 2000 == 0 || s == steps {
            samples.push(cpp(w));
        }
    }
    let secs = t0.elapsed().as_secs_f64();
    let t = w.timers;
    let cpp_mean = samples.iter().sum::<f64>() / samples.len() as f64;
    let top = w
        .walls
        .iter()
        .position(|wall| wall.name == "top")
        .unwrap_or(0);
    let (r_min, r_max) = w.particles.radius_range();
    Ok(BenchResult {
        particles: w.particles.len(),
        steps,
        warmup_steps: warmup,
        threads,
        wall_seconds: secs,
        particle_steps_per_second: w.particles.len() as f64 * steps as f64 / secs,
        contacts_per_particle: cpp_mean,
        contact_steps_per_second: 0.5 * cpp_mean * w.particles.len() as f64 * steps as f64 / secs,
        diameter_range_m: [2.0 * r_min, 2.0 * r_max],
        dt_s: w.solver.dt,
        platen_force_n: w.last.wall_force[top].z.abs(),
        rebuilds: w.contacts.rebuilds - rebuilds0,
        stage_seconds: [t.integrate, t.neighbours, t.pair_forces, t.walls_gather]
            .map(|d| d.as_secs_f64()),
        kernel: crate::dem::contact::kernel().to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::packing::parse_packing_text;

    /// Skipping the unbalanced force ratio changes no bit of the motion and leaves the ratio
    /// NaN; measured again, it is the ratio of the run that measured every step.
    #[test]
    fn steps_that_skip_the_unbalanced_ratio_move_the_same_bits() {
        let rows = parse_packing_text(PEER_PACKING_CSV);
        let (mut a, mut b) = (bench_world(&rows, 1), bench_world(&rows, 1));
        for step in 0..30 {
            b.skip_unbalance = step % 10 != 9;
            a.step().expect("finite");
            b.step().expect("finite");
            assert_eq!(a.particles.pos, b.particles.pos, "step {step}");
            assert_eq!(a.particles.vel, b.particles.vel, "step {step}");
            assert_eq!(a.force, b.force, "step {step}");
            let (ra, rb) = (a.last.unbalanced_ratio, b.last.unbalanced_ratio);
            assert!(ra.is_finite() && ra > 0.0, "step {step}: {ra}");
            if b.skip_unbalance {
                assert!(rb.is_nan(), "step {step}: {rb}");
            } else {
                assert_eq!(ra.to_bits(), rb.to_bits(), "step {step}");
            }
        }
    }

    /// Steps that look ahead leave the same bits as steps that do not, at every step that does
    /// not look ahead (two in ten), without and with local damping; in between, the particles
    /// are a half kick and a drift ahead and the sums are cleared.
    #[test]
    fn steps_that_look_ahead_move_the_same_bits() {
        let rows = parse_packing_text(PEER_PACKING_CSV);
        for alpha in [0.0, 0.7] {
            let (mut a, mut b) = (bench_world(&rows, 1), bench_world(&rows, 1));
            a.solver.local_damping = alpha;
            b.solver.local_damping = alpha;
            for step in 0..40 {
                b.look_ahead = step % 10 < 8;
                a.step().expect("finite");
                b.step().expect("finite");
                let at = format!("step {step}, damping {alpha}");
                assert_eq!(a.last.wall_force, b.last.wall_force, "{at}");
                if b.look_ahead {
                    assert_ne!(a.particles.pos, b.particles.pos, "{at}");
                    assert!(b.force.iter().all(|f| *f == DVec3::ZERO), "{at}");
                    assert!(b.torque.iter().all(|t| *t == DVec3::ZERO), "{at}");
                } else {
                    assert_eq!(a.particles.pos, b.particles.pos, "{at}");
                    assert_eq!(a.particles.vel, b.particles.vel, "{at}");
                    assert_eq!(a.particles.omega, b.particles.omega, "{at}");
                    assert_eq!(a.force, b.force, "{at}");
                    assert_eq!(a.torque, b.torque, "{at}");
                }
            }
        }
    }

    /// A step that fails while looking ahead leaves the particle it names where it was, with
    /// its non-finite force, for the fault's snapshot.
    #[test]
    fn a_fault_while_looking_ahead_keeps_the_failed_particle_in_place() {
        let rows = parse_packing_text(PEER_PACKING_CSV);
        let mut w = bench_world(&rows, 1);
        w.solver.dt *= 40.0;
        w.look_ahead = true;
        let fault = (0..200)
            .find_map(|_| w.step().err())
            .expect("dt x 40 fails");
        let crate::dem::DemFault::NonFinite { id, .. } = fault;
        let k = w.particles.id.iter().position(|&i| i == id).expect("id");
        assert!(w.particles.pos[k].is_finite(), "{:?}", w.particles.pos[k]);
        assert!(!w.force[k].is_finite(), "{:?}", w.force[k]);
    }

    #[test]
    fn mirrored_tiles_keep_every_contact_of_the_bed_and_hold_at_the_seams() {
        let rows = parse_packing_text(PEER_PACKING_CSV);
        let one = bench_world(&rows, 1);
        let four = bench_world(&rows, 2);
        assert_eq!(four.particles.len(), 4 * one.particles.len());
        let l = 2.0 * BOX_SIDE_M;
        assert!(
            four.particles.pos.iter().all(|x| {
                (0.0..=l).contains(&x.x) && (0.0..=l).contains(&x.y) && x.z < PLATEN_Z_M
            })
        );
        // Walls in the order x0, x1, y0, y1, bottom, top.
        let (w1, w4) = (one.last.wall_contacts, four.last.wall_contacts);
        // Each copy keeps the bed's contacts, and each grain that leaned on an inner wall
        // (x1 of the copies at even x, y1 of those at even y) now touches its image.
        let seam = 2 * (w1[1] + w1[3]);
        assert!(
            w1[1] > 50 && w1[3] > 50,
            "the bed leans on its walls: {w1:?}"
        );
        assert!(
            four.last.pairs.touching >= 4 * one.last.pairs.touching + seam,
            "{} pairs in four copies, {} in one, {seam} across the seams",
            four.last.pairs.touching,
            one.last.pairs.touching
        );
        // The outer walls see the faces of the bed they saw before: x0 on both sides in x.
        assert_eq!([w4[0], w4[1]], [2 * w1[0]; 2]);
        assert_eq!([w4[2], w4[3]], [2 * w1[2]; 2]);
        assert_eq!([w4[4], w4[5]], [4 * w1[4], 4 * w1[5]]);
    }
}
