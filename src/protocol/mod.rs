//! Test protocols built on the engine: the run configuration, sample preparation, the
//! servo-controlled oedometer test and the benchmark problem. Observers receive every recorded
//! state; this module writes no files.

pub mod bench;
pub mod config;
pub mod oedometer;
pub mod preparation;
pub mod single_particle;

use crate::analysis::grading::{GradingCurve, d50_of_spheres};
use crate::crushing::criterion::Criterion;
use crate::crushing::{BinStatistics, Crusher, CrushingParameters, DiameterBins, ReleaseLedger};
use crate::dem::materials::{ContactModel, Material, PairParameters};
use crate::dem::{ParticleSet, World};
use config::{Config, ContactModelName, D50Reference};
use oedometer::{
    Cell, NoCrushing, Servo, ServoState, StageControl, StageError, StageProgress, StageResume,
    VolumeState, max_platen_speed, measure, run_stage, top_height,
};
use std::time::Instant;

/// Energy budget at a recorded state, cumulative since the end of preparation, J.
#[derive(Clone, Copy, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct EnergyRow {
    /// Work of the walls on the grains.
    pub boundary_work_j: f64,
    /// Work of gravity.
    pub gravity_work_j: f64,
    /// Change of elastic energy stored in contacts.
    pub elastic_j: f64,
    /// Change of kinetic energy (inertial masses).
    pub kinetic_j: f64,
    /// Friction dissipation.
    pub friction_j: f64,
    /// Viscous dissipation.
    pub viscous_j: f64,
    /// Local damping dissipation.
    pub local_damping_j: f64,
    /// Energy added by particle replacements, at the instant of each.
    pub replacement_j: f64,
    /// Energy released by the fall of fragments' reference overlaps (their release).
    pub release_j: f64,
    /// Work of the tangential stiffness change (Mindlin spring, not conservative).
    pub stiffening_j: f64,
    /// Work in − (stored + dissipated).
    pub residual_j: f64,
}

/// One recorded equilibrium state.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct Record {
    /// Stage number (0 = seating).
    pub stage: usize,
    /// Target stress of the stage, Pa.
    pub target_pa: f64,
    /// Step count at the record.
    pub step: u64,
    /// Measurements.
    pub state: oedometer::SampleState,
    /// Axial strain since seating, fraction, compression positive.
    pub axial_strain: f64,
    /// Particles in the DEM.
    pub n_particles: usize,
    /// Crushing events so far.
    pub n_crushed: usize,
    /// Inertial number of the stage, from its mean platen strain rate: `ε̇ d₅₀ √(ρ_inertial/σ_v)`.
    pub inertial_number: f64,
    /// Energy budget.
    pub energy: EnergyRow,
    /// The solid as geometry: the void ratio the record reports.
    pub volume: VolumeState,
    /// What the fragments' releases did since the last record.
    pub release: ReleaseLedger,
    /// The geometric void ratio when the stage first reached its target stress (the seating
    /// record has none).
    pub void_ratio_at_target: Option<f64>,
}

impl Record {
    /// The void ratio of the geometric solid (SCIENCE.md §5).
    pub fn void_ratio(&self) -> f64 {
        self.volume.void_ratio()
    }
}

/// Receives the progress and the records of a test.
pub trait Observer {
    /// Called at every equilibrium check; an error stops the run.
    fn progress(&mut self, _p: &StageProgress) -> Result<(), String> {
        Ok(())
    }
    /// Called at every recorded state.
    fn record(&mut self, test: &OedometerTest, rec: &Record) -> anyhow::Result<()>;
    /// Asked at every equilibrium check that did not end a stage: `true` pauses the stage so
    /// that [`Observer::checkpoint`] can save it.
    fn pause(&mut self, _w: &World) -> bool {
        false
    }
    /// Called after every recorded state and every pause with the point the run can continue
    /// from.
    fn checkpoint(&mut self, _test: &OedometerTest, _cursor: &Cursor) -> anyhow::Result<()> {
        Ok(())
    }
    /// Asked after a pause's checkpoint: `true` stops the run there.
    fn stop_requested(&mut self) -> bool {
        false
    }
}

/// The message of a run stopped at a pause by its observer.
pub const STOPPED: &str = "stopped at a checkpoint";

/// Where a test is: the stage running (or next), the steps taken in it, and the height and time
/// at its start (for the stage's strain rate).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Cursor {
    /// Stage (0 = seating not yet recorded; `targets.len()` = finished).
    pub stage: usize,
    /// Steps already taken in that stage.
    pub steps: usize,
    /// Sample height when the stage started, m.
    pub stage_height: f64,
    /// Simulated time when the stage started, s.
    pub stage_time: f64,
    /// The servo's adaptive state at `steps`.
    pub servo: ServoState,
    /// The geometric void ratio when the stage first reached its target stress, if it has.
    pub void_ratio_at_target: Option<f64>,
}

impl Cursor {
    /// The start of `stage` in the world's current state.
    pub fn stage_start(stage: usize, w: &World) -> Self {
        Cursor {
            stage,
            steps: 0,
            stage_height: top_height(w),
            stage_time: w.time,
            servo: ServoState::default(),
            void_ratio_at_target: None,
        }
    }

    /// Whether the test has run every stage.
    pub fn finished(&self, test: &OedometerTest) -> bool {
        self.stage >= test.targets.len()
    }
}

/// How the test started.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct PreparationReport {
    /// `radius-growth` or `packing-file`.
    pub method: String,
    /// Preparation friction kept.
    pub friction_used: f64,
    /// (friction, void ratio) of every attempt.
    pub attempts: Vec<(f64, f64)>,
    /// Steps spent preparing.
    pub steps: u64,
}

/// A running oedometer test.
#[derive(serde::Serialize, serde::Deserialize)]
pub struct OedometerTest {
    /// The DEM state.
    pub world: World,
    /// The cell.
    pub cell: Cell,
    /// Solid volume, m³ (grains plus lost fines).
    pub solid_volume: f64,
    /// Equilibrium settings.
    pub control: StageControl,
    /// Stage targets, Pa (the first is the seating stress).
    pub targets: Vec<f64>,
    /// Sample height after seating, m.
    pub initial_height: f64,
    /// Initial mass-median diameter, m.
    pub d50: f64,
    /// The resolved config.
    pub config: Config,
    /// Preparation.
    pub preparation: PreparationReport,
    /// Records so far.
    pub records: Vec<Record>,
    /// Particles at the start.
    pub n_particles_initial: usize,
    /// Inertial density (density × scaling), kg/m³.
    inertial_density: f64,
    baseline_elastic: f64,
    baseline_kinetic: f64,
    /// Crushing state.
    pub crusher: Crusher,
    /// Per-bin statistics of the last recorded state.
    pub last_statistics: Vec<BinStatistics>,
    /// True mass of the grains at the start, kg.
    pub mass_initial_kg: f64,
    /// Step count when loading started (after preparation).
    pub loading_start_step: u64,
    /// Wall-clock time outside the DEM step (the step's own stages are in `world.timers`).
    pub timers: ProtocolTimers,
}

/// Wall-clock time of the parts of a test outside the DEM step.
#[derive(Clone, Copy, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct ProtocolTimers {
    /// Crushing checks and replacements, and the statistics of each recorded state.
    pub crushing: std::time::Duration,
    /// Records, checkpoints and output files (the observer).
    pub output: std::time::Duration,
}

/// The crusher as a stage sees it, its time counted as crushing.
struct TimedCrushing<'a> {
    crusher: &'a mut Crusher,
    time: &'a mut std::time::Duration,
    stage: usize,
}

impl oedometer::StageCrushing for TimedCrushing<'_> {
    fn check(&mut self, w: &mut World, sigma_v: f64) -> usize {
        let t0 = Instant::now();
        let n = self.crusher.check(w, sigma_v, self.stage);
        *self.time += t0.elapsed();
        n
    }

    fn unfinished_releases(&mut self, w: &mut World, sigma_v: f64) -> Vec<u64> {
        let t0 = Instant::now();
        let ids = self.crusher.pace_releases(w, sigma_v);
        *self.time += t0.elapsed();
        ids
    }
}

/// The crushing parameters of a config; `d50` (m) is the initial mass-median diameter.
pub fn crushing_parameters(
    c: &Config,
    d50: f64,
    grain: Material,
    model: ContactModel,
) -> CrushingParameters {
    let k = &c.crushing;
    CrushingParameters {
        criterion: k.criterion,
        measure: k.tensile_measure,
        pattern: k.pattern,
        placement: k.placement,
        strength: k.strength(),
        max_per_check: k.max_per_check,
        max_fraction_per_check: k.max_fraction_per_check,
        release_inertial_number: k.release_inertial_number,
        release_force_ratio: k.release_force_ratio,
        release_cap_doubling_steps: k.release_cap_doubling_steps,
        bins: DiameterBins {
            lowest: k.lowest_diameter_index,
            per_octave: k.bins_per_octave,
            count: k.n_bins,
        },
        min_bin_count: k.min_bin_count,
        hazard_grid: crate::crushing::criterion::HazardGrid {
            levels_per_decade: k.hazard_levels_per_decade,
        },
        d50_fixed: (k.d50_reference == D50Reference::Initial).then_some(d50),
        seed: c.solver.seed,
        density: c.material.density_kg_m3,
        scaling: (c.solver.density_scaling, c.solver.scaling_min_diameter_m),
        time_step: (grain, model, c.solver.time_step_safety),
    }
}

/// Grain material and pair parameters of a config.
pub fn contact_parameters(c: &Config) -> (Material, ContactModel, PairParameters, Cell) {
    let grain = Material {
        youngs_modulus_pa: c.material.youngs_modulus_pa,
        poisson_ratio: c.material.poisson_ratio,
    };
    let wall = Material {
        youngs_modulus_pa: c.cell.wall_youngs_modulus_pa,
        poisson_ratio: c.cell.wall_poisson_ratio,
    };
    let model = match c.contact.model {
        ContactModelName::HertzMindlin => ContactModel::HertzMindlin,
        ContactModelName::Linear => ContactModel::Linear {
            kn: c.contact.normal_stiffness_n_m,
            ks: c.contact.shear_stiffness_n_m,
        },
    };
    let m = &c.material;
    let pair = PairParameters::new(
        model,
        &grain,
        &grain,
        m.friction,
        m.restitution,
        m.rolling_friction,
    );
    let ring = PairParameters::new(
        model,
        &grain,
        &wall,
        c.cell.wall_friction,
        m.restitution,
        m.rolling_friction,
    );
    let platen = PairParameters::new(
        model,
        &grain,
        &wall,
        c.cell.platen_friction,
        m.restitution,
        m.rolling_friction,
    );
    (
        grain,
        model,
        pair,
        Cell {
            radius_m: 0.0,
            ring,
            platen,
        },
    )
}

/// Cell radius (m) for grains of solid volume `vs` (m³) at void ratio `e` and the config's
/// height-to-diameter ratio, unless the config fixes the diameter.
pub fn cell_radius(c: &Config, vs: f64, e: f64) -> f64 {
    if c.cell.diameter_m > 0.0 {
        return 0.5 * c.cell.diameter_m;
    }
    let d = (4.0 * vs * (1.0 + e) / (std::f64::consts::PI * c.cell.height_to_diameter)).cbrt();
    0.5 * d
}

/// Estimated time step (s) and cell radius (m) of a config before anything is built, from the
/// smallest and the mean diameter of the grading.
pub fn estimate(c: &Config, grading: &GradingCurve) -> (f64, f64) {
    let (grain, model, _, _) = contact_parameters(c);
    let d_min = grading.sieve_m[0].max(grading.size_at(0.5));
    let mut p = ParticleSet::default();
    p.push(
        crate::math::DVec3::ZERO,
        0.5 * d_min,
        c.material.density_kg_m3,
    );
    p.apply_density_scaling(
        c.solver.density_scaling,
        0.5 * c.solver.scaling_min_diameter_m,
        c.material.density_kg_m3,
    );
    let dt = oedometer::time_step(&p, &grain, &model, c.solver.time_step_safety);
    let d50 = grading.size_at(50.0);
    let vs = c.sample.n_particles as f64 * std::f64::consts::PI / 6.0 * d50.powi(3);
    (dt, cell_radius(c, vs, c.sample.initial_void_ratio))
}

impl OedometerTest {
    /// Builds and seats a sample: from `packing` (centres and radii, m) when given, else by
    /// radius growth from the grading. `progress` sees the seating.
    pub fn prepare(
        config: &Config,
        grading: &GradingCurve,
        packing: Option<(Vec<crate::math::DVec3>, Vec<f64>)>,
        progress: &mut dyn FnMut(&StageProgress) -> Result<(), String>,
    ) -> Result<Self, StageError> {
        let c = config;
        let (grain, model, pair, mut cell) = contact_parameters(c);
        let rho = c.material.density_kg_m3;
        let targets = c.loading.stage_targets();
        let seating = targets[0];
        let skin_of = |d_min: f64| c.solver.skin_fraction * d_min;
        let control_for = |h: f64, d50: f64| StageControl {
            servo: Servo {
                gain: c.solver.servo_gain,
                max_boost: c.solver.servo_max_boost,
                relax_above_target: true,
                max_speed: max_platen_speed(
                    c.solver.max_inertial_number,
                    h,
                    d50,
                    rho * c.solver.density_scaling,
                    seating,
                ),
            },
            equilibrium_tolerance: c.solver.equilibrium_tolerance,
            stress_tolerance: c.solver.stress_tolerance,
            check_interval: c.solver.check_interval,
            max_steps: c.solver.max_steps_per_stage,
            crush_interval: 0,
            max_overlap_ratio: c.solver.max_overlap_ratio,
            stability_limit: c.solver.stability_limit,
        };
        let scaling = (c.solver.density_scaling, c.solver.scaling_min_diameter_m);
        let (world, preparation) = match packing {
            Some((pos, radius)) => {
                let mut p = ParticleSet::default();
                for (x, &r) in pos.iter().zip(&radius) {
                    p.push(*x, r, rho);
                }
                p.apply_density_scaling(scaling.0, 0.5 * scaling.1, rho);
                let r_cell = if c.cell.diameter_m > 0.0 {
                    0.5 * c.cell.diameter_m
                } else {
                    pos.iter()
                        .zip(&radius)
                        .map(|(x, r)| (x.x * x.x + x.y * x.y).sqrt() + r)
                        .fold(0.0, f64::max)
                };
                cell.radius_m = r_cell;
                let top = pos
                    .iter()
                    .zip(&radius)
                    .map(|(x, r)| x.z + r)
                    .fold(0.0, f64::max);
                let dt = oedometer::time_step(&p, &grain, &model, c.solver.time_step_safety);
                let skin = skin_of(2.0 * p.radius_range().0);
                let solver = oedometer::solver_parameters(
                    dt,
                    c.solver.gravity_m_s2,
                    c.solver.local_damping,
                    skin,
                );
                let diam: Vec<f64> = radius.iter().map(|r| 2.0 * r).collect();
                let mut w = World::new(p, cell.walls(top), pair, solver);
                let vs = w.particles.solid_volume();
                let steps = run_stage(
                    &mut w,
                    &cell,
                    vs,
                    0,
                    seating,
                    &control_for(top, d50_of_spheres(&diam)),
                    progress,
                    &mut NoCrushing,
                    StageResume::new_stage(&mut |_| false),
                )?
                .steps;
                w.energy = Default::default();
                (
                    w,
                    PreparationReport {
                        method: "packing-file".into(),
                        friction_used: c.material.friction,
                        attempts: vec![],
                        steps: steps as u64,
                    },
                )
            }
            None => {
                let mut rng = crate::math::stream(c.solver.seed, 0, 0x6ad);
                let diameters = grading.sample_diameters(c.sample.n_particles, &mut rng);
                let vs: f64 = diameters
                    .iter()
                    .map(|d| std::f64::consts::PI / 6.0 * d * d * d)
                    .sum();
                cell.radius_m = cell_radius(c, vs, c.sample.initial_void_ratio);
                let h = preparation::height_at_void_ratio(
                    vs,
                    c.sample.initial_void_ratio,
                    cell.radius_m,
                );
                let d_min = diameters.iter().cloned().fold(f64::INFINITY, f64::min);
                let mut probe = ParticleSet::default();
                probe.push(crate::math::DVec3::ZERO, 0.5 * d_min, rho);
                probe.apply_density_scaling(scaling.0, 0.5 * scaling.1, rho);
                let dt = oedometer::time_step(&probe, &grain, &model, c.solver.time_step_safety);
                let solver = oedometer::solver_parameters(
                    dt,
                    c.solver.gravity_m_s2,
                    c.solver.local_damping,
                    skin_of(d_min),
                );
                let plan = preparation::PreparationPlan {
                    diameters: &diameters,
                    density: rho,
                    scaling,
                    cell,
                    target_void_ratio: c.sample.initial_void_ratio,
                    tolerance: c.sample.void_ratio_tolerance,
                    attempts: c.sample.preparation_attempts,
                    first_friction: c.sample.preparation_friction,
                    seating_pa: seating,
                    friction: c.material.friction,
                    solver,
                    pair,
                    control: control_for(h, d50_of_spheres(&diameters)),
                    growth_steps: 10_000,
                    seed: c.solver.seed,
                };
                let prep = preparation::prepare(&plan, progress)?;
                (
                    prep.world,
                    PreparationReport {
                        method: "radius-growth".into(),
                        friction_used: prep.friction_used,
                        attempts: prep.attempts,
                        steps: prep.steps,
                    },
                )
            }
        };
        let diam: Vec<f64> = world.particles.radius.iter().map(|r| 2.0 * r).collect();
        let d50 = d50_of_spheres(&diam);
        let solid_volume = world.particles.solid_volume();
        let initial_height = top_height(&world);
        let mut control = control_for(initial_height, d50);
        control.crush_interval = if c.crushing.criterion == Criterion::None {
            0
        } else {
            c.crushing.check_interval
        };
        let crusher = Crusher::new(crushing_parameters(c, d50, grain, model), &world.particles);
        let mass_initial_kg = world.particles.total_mass();
        let baseline_elastic = world.elastic_energy();
        let baseline_kinetic = world.kinetic_energy();
        let n = world.particles.len();
        let world_step = world.step;
        Ok(OedometerTest {
            world,
            cell,
            solid_volume,
            control,
            targets,
            initial_height,
            d50,
            config: config.clone(),
            preparation,
            records: Vec::new(),
            n_particles_initial: n,
            inertial_density: rho * c.solver.density_scaling,
            baseline_elastic,
            baseline_kinetic,
            crusher,
            last_statistics: Vec::new(),
            mass_initial_kg,
            loading_start_step: world_step,
            timers: ProtocolTimers::default(),
        })
    }

    /// The energy budget now, since the end of preparation.
    pub fn energy_row(&self) -> EnergyRow {
        let w = &self.world;
        let e = &w.energy;
        let elastic = w.elastic_energy() - self.baseline_elastic;
        let kinetic = w.kinetic_energy() - self.baseline_kinetic;
        let residual = e.residual(elastic, kinetic);
        EnergyRow {
            boundary_work_j: e.boundary_work_j,
            gravity_work_j: e.gravity_work_j,
            elastic_j: elastic,
            kinetic_j: kinetic,
            friction_j: e.friction_j,
            viscous_j: e.viscous_j,
            local_damping_j: e.local_damping_j,
            replacement_j: e.replacement_j,
            release_j: e.release_j,
            stiffening_j: e.stiffening_j,
            residual_j: residual,
        }
    }

    /// The record of the present state; takes the releases' ledger since the last one.
    fn make_record(&mut self, stage: usize, strain_rate: f64) -> Record {
        let state = measure(&self.world, &self.cell, self.solid_volume);
        let sigma = state.sigma_v_pa.max(f64::MIN_POSITIVE);
        let families = self.crusher.families(&self.world.particles);
        let lost_m3 = self.crusher.mass_lost_kg / self.config.material.density_kg_m3;
        Record {
            volume: VolumeState::measure(&self.world, &self.cell, &families, lost_m3),
            release: self.crusher.take_release_ledger(),
            void_ratio_at_target: None,
            stage,
            target_pa: self.targets[stage],
            step: self.world.step,
            state,
            axial_strain: 1.0 - state.height_m / self.initial_height,
            n_particles: self.world.particles.len(),
            n_crushed: self.crusher.events.len(),
            inertial_number: strain_rate * self.d50 * (self.inertial_density / sigma).sqrt(),
            energy: self.energy_row(),
        }
    }

    /// Records the seated state and runs every stage, handing each record to `obs`.
    pub fn run(&mut self, obs: &mut dyn Observer) -> Result<(), anyhow::Error> {
        self.run_from(Cursor::default(), obs)
    }

    /// Runs the test on from `cursor` (the start, or where a checkpoint stopped). At every
    /// recorded state, and whenever the observer asks for a pause at an equilibrium check, the
    /// observer gets a [`Cursor`] from which the same run continues bit for bit.
    pub fn run_from(&mut self, mut cursor: Cursor, obs: &mut dyn Observer) -> anyhow::Result<()> {
        if cursor.stage == 0 {
            let first = self.make_record(0, 0.0);
            let t0 = Instant::now();
            self.last_statistics = self
                .crusher
                .record_statistics(&self.world, first.state.sigma_v_pa);
            self.timers.crushing += t0.elapsed();
            self.records.push(first);
            cursor = Cursor::stage_start(1, &self.world);
            self.observe(obs, Some(&first), &cursor)?;
        }
        let rho = self.inertial_density;
        while cursor.stage < self.targets.len() {
            let stage = cursor.stage;
            let target = self.targets[stage];
            let mut ctl = self.control;
            ctl.servo.relax_above_target = false;
            ctl.servo.max_speed = max_platen_speed(
                self.config.solver.max_inertial_number,
                cursor.stage_height,
                self.d50,
                rho,
                target,
            );
            let end = {
                // Both callbacks reach the observer; run_stage never calls them at once.
                let shared = std::cell::RefCell::new(&mut *obs);
                let mut prog = |p: &StageProgress| shared.borrow_mut().progress(p);
                let mut crush = TimedCrushing {
                    crusher: &mut self.crusher,
                    time: &mut self.timers.crushing,
                    stage,
                };
                let mut pause = |w: &World| shared.borrow_mut().pause(w);
                run_stage(
                    &mut self.world,
                    &self.cell,
                    self.solid_volume,
                    stage,
                    target,
                    &ctl,
                    &mut prog,
                    &mut crush,
                    StageResume {
                        steps: cursor.steps,
                        servo: cursor.servo,
                        void_ratio_at_target: cursor.void_ratio_at_target,
                        pause: &mut pause,
                    },
                )?
            };
            if end.paused {
                cursor.steps = end.steps;
                cursor.servo = end.servo;
                cursor.void_ratio_at_target = end.void_ratio_at_target;
                self.observe(obs, None, &cursor)?;
                if obs.stop_requested() {
                    return Err(StageError::Stopped(STOPPED.into()).into());
                }
                continue;
            }
            let h0 = cursor.stage_height;
            let rate = (top_height(&self.world) - h0).abs()
                / h0
                / (self.world.time - cursor.stage_time).max(f64::MIN_POSITIVE);
            let mut rec = self.make_record(stage, rate);
            rec.void_ratio_at_target = end.void_ratio_at_target;
            let t0 = Instant::now();
            self.last_statistics = self
                .crusher
                .record_statistics(&self.world, rec.state.sigma_v_pa);
            self.timers.crushing += t0.elapsed();
            self.records.push(rec);
            cursor = Cursor::stage_start(stage + 1, &self.world);
            self.observe(obs, Some(&rec), &cursor)?;
        }
        Ok(())
    }

    /// Hands a new record (if any) and a checkpoint to the observer, timing both as output.
    fn observe(
        &mut self,
        obs: &mut dyn Observer,
        rec: Option<&Record>,
        cursor: &Cursor,
    ) -> anyhow::Result<()> {
        let t0 = Instant::now();
        if let Some(rec) = rec {
            obs.record(self, rec)?;
        }
        obs.checkpoint(self, cursor)?;
        self.timers.output += t0.elapsed();
        Ok(())
    }
}
