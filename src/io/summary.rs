//! `summary.json`: one typed record of a run (docs/outputs.md lists every key). Written by
//! `run` and `resume`; `analyze` adds the compression analysis to it.

use crate::analysis::union::CellRegion;
use crate::crushing::criterion::Criterion;
use crate::crushing::fragments::FragmentPattern;
use crate::crushing::tensile::TensileMeasure;
use crate::protocol::config::ContactModelName;
use crate::protocol::{EnergyRow, OedometerTest, PreparationReport, Record};
use serde::Serialize;

/// The layout of `summary.json`; raised whenever a key changes meaning or goes.
/// 2: geometric void ratios, the cell at every record, the releases of fragments.
pub const SCHEMA_VERSION: u32 = 2;

/// `summary.json` as `run` writes it (SI units).
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    /// [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// grainbreak's version.
    pub version: &'static str,
    /// Run seed.
    pub seed: u64,
    /// Worker threads (results do not depend on them).
    pub threads: usize,
    /// Whether every stage ran.
    pub completed: bool,
    /// Why not, if not.
    pub error: Option<String>,
    /// Grains at the start.
    pub n_particles_initial: usize,
    /// Particles at the end.
    pub n_particles_final: usize,
    /// Geometric void ratio of the first record (seating).
    pub initial_void_ratio: Option<f64>,
    /// Geometric void ratio of the last record.
    pub final_void_ratio: Option<f64>,
    /// The void ratio the preparation aimed at.
    pub target_initial_void_ratio: f64,
    /// Largest top platen stress recorded, Pa.
    pub max_stress_pa: f64,
    /// Recorded states.
    pub n_records: usize,
    /// Steps in all.
    pub steps: u64,
    /// Steps after the preparation.
    pub steps_loading: u64,
    /// Steps of the preparation.
    pub steps_preparation: u64,
    /// Wall-clock time of the run (all sessions), s.
    pub wall_seconds: f64,
    /// Particle-steps in all.
    pub particle_steps: u64,
    /// Particle-steps per second of wall time.
    pub particle_steps_per_second: f64,
    /// Ring diameter, m.
    pub cell_diameter_m: f64,
    /// Sample height after seating, m.
    pub initial_height_m: f64,
    /// Initial mass-median diameter, m.
    pub d50_initial_m: f64,
    /// Mass-median diameter at the end, m.
    pub d50_final_m: f64,
    /// The cell at every recorded state, so that anyone can measure the packings.
    pub cell: CellSummary,
    /// The solid as geometry over the records (SCIENCE.md §5).
    pub volume: VolumeSummary,
    /// How the sample was made.
    pub preparation: PreparationReport,
    /// Solver settings and what they did.
    pub solver: SolverSummary,
    /// Wall time per stage of the step and of the protocol, s.
    pub stage_seconds: StageSeconds,
    /// Energy budget of the last record, J.
    pub energy_final: Option<EnergyRow>,
    /// Crushing settings and counts.
    pub crushing: CrushingSummary,
    /// Crushing events.
    pub n_crush_events: usize,
    /// Original grains that crushed.
    pub n_original_grains_crushed: usize,
    /// Mass at the start, kg.
    pub mass_initial_kg: f64,
    /// Mass in the DEM at the end, kg.
    pub mass_final_kg: f64,
    /// Mass declared lost as fines, kg.
    pub mass_lost_kg: f64,
    /// Largest energy change of one check's replacements, J.
    pub max_replacement_energy_j: f64,
    /// Energy the replacements added at their instants, J.
    pub total_replacement_energy_j: f64,
    /// Energy the releases of fragments' overlaps put in, J.
    pub total_release_energy_j: f64,
    /// Time step at the end, s.
    pub time_step_final_s: f64,
}

/// The cell of every recorded state.
#[derive(Clone, Debug, Serialize)]
pub struct CellSummary {
    /// Ring radius, m.
    pub radius_m: f64,
    /// One entry per record, in order (`vtk/particles_NNNN.vtu` is record `NNNN`).
    pub states: Vec<CellState>,
}

/// The cell at one recorded state.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct CellState {
    /// Record index.
    pub record: usize,
    /// Stage.
    pub stage: usize,
    /// Step.
    pub step: u64,
    /// Height of the bottom platen, m.
    pub bottom_m: f64,
    /// Height of the top platen, m.
    pub top_m: f64,
}

/// The solid of the records, measured as geometry.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct VolumeSummary {
    /// Largest hidden volume (`ΣV − V(∪B ∩ cell)`, over the solid) of any record.
    pub max_hidden_volume_fraction: f64,
    /// Hidden volume of the last record, over the solid.
    pub final_hidden_volume_fraction: f64,
    /// Nominal void ratio (the sum of sphere volumes as the solid) of the last record.
    pub final_void_ratio_nominal: Option<f64>,
    /// Void ratio of the spheres alone (no lost fines) of the last record.
    pub final_void_ratio_spheres: Option<f64>,
    /// Volume declared lost as fines at the end, m³.
    pub lost_volume_m3: f64,
    /// The lost volume packed as fines at a solid fraction of 0.6, over the void volume of
    /// the skeleton at the last record: above 1 the fines could not fit (flagged).
    pub lost_fines_to_voids: f64,
    /// Whether the lost fines would overfill the voids (`lost_fines_to_voids > 1`).
    pub lost_fines_overfill: bool,
    /// How the union is computed.
    pub method: &'static str,
}

/// Solver settings and what they did.
#[derive(Clone, Debug, Serialize)]
pub struct SolverSummary {
    /// Time step at the end, s.
    pub time_step_s: f64,
    /// Safety factor on the critical step.
    pub time_step_safety: f64,
    /// Global density scaling factor.
    pub density_scaling: f64,
    /// Diameter below which inertia is raised, m.
    pub scaling_min_diameter_m: f64,
    /// Local damping coefficient.
    pub local_damping: f64,
    /// Unbalanced-force ratio of equilibrium.
    pub equilibrium_tolerance: f64,
    /// Relative tolerance on the top stress.
    pub stress_tolerance: f64,
    /// Largest inertial number allowed.
    pub max_inertial_number: f64,
    /// Largest inertial number of a stage.
    pub max_inertial_number_measured: f64,
    /// Servo gain.
    pub servo_gain: f64,
    /// Largest servo boost.
    pub servo_max_boost: f64,
    /// Verlet skin, m.
    pub skin_m: f64,
    /// Contact law, as the config names it.
    pub contact_model: ContactModelName,
    /// Verlet list rebuilds.
    pub neighbour_rebuilds: u64,
    /// The pair kernel's instruction set.
    pub pair_kernel: &'static str,
    /// Largest two-step index before inertia is raised.
    pub stability_limit: f64,
    /// Times inertia was raised for stability.
    pub stability_inertia_raised: u64,
    /// Largest factor applied.
    pub stability_largest_factor: f64,
    /// Largest index of a particle raised.
    pub stability_largest_index: f64,
}

/// Wall time per stage, s.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct StageSeconds {
    /// Half kicks, drift, walls.
    pub integrate: f64,
    /// Verlet list.
    pub neighbours: f64,
    /// Pair force law.
    pub pair_forces: f64,
    /// Wall contacts, gravity, damping, second half kick.
    pub walls_gather: f64,
    /// Crushing checks, replacements, release checks and statistics.
    pub crushing: f64,
    /// Records, checkpoints, files.
    pub output: f64,
}

/// Crushing settings and counts.
#[derive(Clone, Debug, Serialize)]
pub struct CrushingSummary {
    /// Criterion.
    pub criterion: Criterion,
    /// Tensile-stress measure.
    pub tensile_measure: TensileMeasure,
    /// Fragment pattern.
    pub pattern: FragmentPattern,
    /// Checks done.
    pub checks: u64,
    /// The releases' pace, as the separation's inertial number.
    pub release_inertial_number: f64,
    /// Largest separation inertial number measured in a release.
    pub release_max_inertial_number: f64,
    /// Median separation inertial number of the releases at the checks (upper edge of its
    /// half-decade bin).
    pub release_inertial_number_p50: Option<f64>,
    /// Its 99th percentile.
    pub release_inertial_number_p99: Option<f64>,
    /// Fraction of the releases' checks above 1e-3, the quasi-static goal.
    pub release_fraction_above_goal: f64,
    /// Fastest particle measured in a release, m/s.
    pub release_peak_speed_m_s: f64,
    /// Median length of a release, steps (upper edge of its half-decade bin).
    pub release_steps_p50: Option<f64>,
    /// Its 90th percentile.
    pub release_steps_p90: Option<f64>,
    /// The longest release, steps.
    pub release_steps_max: u64,
    /// Crushes of grains that touched (or were) a fragment in an unfinished release.
    pub crushes_near_release: usize,
}

pub use crate::protocol::oedometer::FINES_SOLID_FRACTION;

impl RunSummary {
    /// The summary of test `t` with its records `recs`, `threads` workers and `wall` seconds;
    /// `error` if it stopped early.
    pub fn new(
        t: &OedometerTest,
        recs: &[Record],
        threads: usize,
        wall: f64,
        error: Option<&anyhow::Error>,
    ) -> Self {
        let w = &t.world;
        let c = &t.config;
        let tm = w.timers;
        let last = recs.last();
        let d: Vec<f64> = w.particles.radius.iter().map(|r| 2.0 * r).collect();
        let mut releases = crate::crushing::ReleaseLedger::default();
        for r in recs {
            releases.add(&r.release);
        }
        let counts = releases.inertial_number_counts;
        let total: u64 = counts.iter().sum();
        // Bins 0..6 are below 1e-3 (half-decades from 1e-6).
        let above: u64 = counts[6..].iter().sum();
        RunSummary {
            schema_version: SCHEMA_VERSION,
            version: env!("CARGO_PKG_VERSION"),
            seed: c.solver.seed,
            threads,
            completed: error.is_none(),
            error: error.map(|e| format!("{e:#}")),
            n_particles_initial: t.n_particles_initial,
            n_particles_final: w.particles.len(),
            initial_void_ratio: recs.first().map(Record::void_ratio),
            final_void_ratio: last.map(Record::void_ratio),
            target_initial_void_ratio: c.sample.initial_void_ratio,
            max_stress_pa: recs
                .iter()
                .map(|r| r.state.sigma_top_pa)
                .fold(0.0, f64::max),
            n_records: recs.len(),
            steps: w.step,
            steps_loading: w.step - t.loading_start_step,
            steps_preparation: t.preparation.steps,
            wall_seconds: wall,
            particle_steps: w.particle_steps,
            particle_steps_per_second: w.particle_steps as f64 / wall.max(1e-9),
            cell_diameter_m: 2.0 * t.cell.radius_m,
            initial_height_m: t.initial_height,
            d50_initial_m: t.d50,
            d50_final_m: crate::analysis::grading::d50_of_spheres(&d),
            cell: CellSummary {
                radius_m: t.cell.radius_m,
                states: recs
                    .iter()
                    .enumerate()
                    .map(|(k, r)| CellState {
                        record: k,
                        stage: r.stage,
                        step: r.step,
                        bottom_m: r.volume.cell.bottom_m,
                        top_m: r.volume.cell.top_m,
                    })
                    .collect(),
            },
            volume: VolumeSummary::new(recs),
            preparation: t.preparation.clone(),
            solver: SolverSummary {
                time_step_s: w.solver.dt,
                time_step_safety: c.solver.time_step_safety,
                density_scaling: c.solver.density_scaling,
                scaling_min_diameter_m: c.solver.scaling_min_diameter_m,
                local_damping: c.solver.local_damping,
                equilibrium_tolerance: c.solver.equilibrium_tolerance,
                stress_tolerance: c.solver.stress_tolerance,
                max_inertial_number: c.solver.max_inertial_number,
                max_inertial_number_measured: recs
                    .iter()
                    .map(|r| r.inertial_number)
                    .fold(0.0, f64::max),
                servo_gain: c.solver.servo_gain,
                servo_max_boost: c.solver.servo_max_boost,
                skin_m: w.solver.skin,
                contact_model: c.contact.model,
                neighbour_rebuilds: w.contacts.rebuilds,
                pair_kernel: crate::dem::contact::kernel(),
                stability_limit: c.solver.stability_limit,
                stability_inertia_raised: w.stability.raised,
                stability_largest_factor: w.stability.largest_factor,
                stability_largest_index: w.stability.largest_index,
            },
            stage_seconds: StageSeconds {
                integrate: tm.integrate.as_secs_f64(),
                neighbours: tm.neighbours.as_secs_f64(),
                pair_forces: tm.pair_forces.as_secs_f64(),
                walls_gather: tm.walls_gather.as_secs_f64(),
                crushing: t.timers.crushing.as_secs_f64(),
                output: t.timers.output.as_secs_f64(),
            },
            energy_final: last.map(|r| r.energy),
            crushing: CrushingSummary {
                criterion: c.crushing.criterion,
                tensile_measure: c.crushing.tensile_measure,
                pattern: c.crushing.pattern,
                checks: t.crusher.checks,
                release_inertial_number: c.crushing.release_inertial_number,
                release_max_inertial_number: releases.max_inertial_number,
                release_inertial_number_p50: releases.inertial_number_quantile(0.5),
                release_inertial_number_p99: releases.inertial_number_quantile(0.99),
                release_fraction_above_goal: above as f64 / total.max(1) as f64,
                release_peak_speed_m_s: releases.peak_speed_m_s,
                release_steps_p50: releases.duration_quantile(0.5),
                release_steps_p90: releases.duration_quantile(0.9),
                release_steps_max: releases.longest_steps,
                crushes_near_release: releases.events_near_release,
            },
            n_crush_events: t.crusher.events.len(),
            n_original_grains_crushed: t
                .crusher
                .events
                .iter()
                .filter(|e| e.generation == 0)
                .count(),
            mass_initial_kg: t.mass_initial_kg,
            mass_final_kg: w.particles.total_mass(),
            mass_lost_kg: t.crusher.mass_lost_kg,
            max_replacement_energy_j: t.crusher.max_check_energy_j,
            total_replacement_energy_j: w.energy.replacement_j,
            total_release_energy_j: w.energy.release_j,
            time_step_final_s: w.solver.dt,
        }
    }
}

impl VolumeSummary {
    /// Over the records `recs`.
    pub fn new(recs: &[Record]) -> Self {
        let last = recs.last();
        let lost = last.map_or(0.0, |r| r.volume.lost_m3);
        let fines_to_voids = last.map_or(0.0, |r| lost_fines_to_voids(&r.volume.cell, &r.volume));
        VolumeSummary {
            max_hidden_volume_fraction: recs
                .iter()
                .map(|r| r.volume.hidden_fraction())
                .fold(0.0, f64::max),
            final_hidden_volume_fraction: last.map_or(0.0, |r| r.volume.hidden_fraction()),
            final_void_ratio_nominal: last.map(|r| r.volume.void_ratio_nominal()),
            final_void_ratio_spheres: last.map(|r| r.volume.void_ratio_spheres()),
            lost_volume_m3: lost,
            lost_fines_to_voids: fines_to_voids,
            lost_fines_overfill: fines_to_voids > 1.0,
            method: "inclusion-exclusion: closed-form lenses and platen caps, Gauss-Legendre ring caps, columns exact in z where three spheres meet (docs/crushing.md)",
        }
    }
}

/// The lost volume packed as fines at [`FINES_SOLID_FRACTION`], over the void volume of the
/// spheres' skeleton in `cell`.
pub fn lost_fines_to_voids(cell: &CellRegion, v: &crate::protocol::oedometer::VolumeState) -> f64 {
    crate::protocol::oedometer::fines_to_voids(v.lost_m3, cell.volume() - v.union.union_m3)
}
