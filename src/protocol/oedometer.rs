//! The oedometer test: a rigid ring between a fixed bottom platen and a servo-controlled top
//! platen, loaded in stress-controlled stages, each run to equilibrium and recorded.

use crate::analysis::stress::{boundary_stress, ring_radial_force};
use crate::analysis::union::{CellRegion, UnionVolume, union_volume};
use crate::dem::materials::{ContactModel, Material, PairParameters};
use crate::dem::{DemFault, ParticleSet, SolverParameters, Wall, WallShape, World};
use crate::math::DVec3;
use std::f64::consts::PI;

/// Wall index of the bottom platen.
pub const BOTTOM: usize = 0;
/// Wall index of the top platen.
pub const TOP: usize = 1;
/// Wall index of the ring.
pub const RING: usize = 2;

/// Geometry and contact parameters of the cell.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct Cell {
    /// Inner radius of the ring, m.
    pub radius_m: f64,
    /// Grain–ring contact parameters.
    pub ring: PairParameters,
    /// Grain–platen contact parameters.
    pub platen: PairParameters,
}

impl Cell {
    /// Cross-section area, m².
    pub fn area(&self) -> f64 {
        PI * self.radius_m * self.radius_m
    }

    /// The three walls with the top platen at height `top_z` (m).
    pub fn walls(&self, top_z: f64) -> Vec<Wall> {
        vec![
            Wall::plane("bottom", DVec3::ZERO, DVec3::Z, self.platen),
            Wall::plane("top", DVec3::new(0.0, 0.0, top_z), -DVec3::Z, self.platen),
            Wall {
                name: "ring".into(),
                shape: WallShape::CylinderInside {
                    center_x: 0.0,
                    center_y: 0.0,
                    radius: self.radius_m,
                },
                velocity: DVec3::ZERO,
                params: self.ring,
            },
        ]
    }
}

/// Height of the top platen, m.
pub fn top_height(w: &World) -> f64 {
    match w.walls[TOP].shape {
        WallShape::Plane { point, .. } => point.z,
        _ => unreachable!("the top wall is a plane"),
    }
}

/// Everything measured on the sample at one instant (SI, compression positive).
#[derive(Clone, Copy, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct SampleState {
    /// Sample height, m.
    pub height_m: f64,
    /// Nominal void ratio `V/ΣV_s − 1`, `ΣV_s` the sum of the sphere volumes plus any lost
    /// volume: cheap, so it is what a stage's progress shows; it counts overlaps twice, and a
    /// recorded state reports the geometric one ([`VolumeState::void_ratio`]).
    pub void_ratio_nominal: f64,
    /// Mean vertical stress (boundary average, `zz`), Pa.
    pub sigma_v_pa: f64,
    /// Top platen force over the area, Pa.
    pub sigma_top_pa: f64,
    /// Bottom platen force over the area, Pa.
    pub sigma_bottom_pa: f64,
    /// Ring radial force over its contact area, Pa.
    pub sigma_h_pa: f64,
    /// `σ_h / σ_v`.
    pub k0: f64,
    /// `2 × particle–particle contacts / N`.
    pub coordination_number: f64,
    /// Unbalanced-force ratio of the last step.
    pub unbalanced_force_ratio: f64,
}

/// Measures the sample. `solid_volume` in m³ (grains plus any mass lost as fines), for the
/// nominal void ratio.
pub fn measure(w: &World, cell: &Cell, solid_volume: f64) -> SampleState {
    let h = top_height(w);
    let area = cell.area();
    let volume = area * h;
    let sigma = boundary_stress(w, DVec3::new(0.0, 0.0, 0.5 * h), volume);
    let sigma_v = sigma.0[2];
    let sigma_h = ring_radial_force(w, RING) / (2.0 * PI * cell.radius_m * h);
    SampleState {
        height_m: h,
        void_ratio_nominal: volume / solid_volume - 1.0,
        sigma_v_pa: sigma_v,
        sigma_top_pa: -w.last.wall_force[TOP].z / area,
        sigma_bottom_pa: w.last.wall_force[BOTTOM].z / area,
        sigma_h_pa: sigma_h,
        k0: if sigma_v > 0.0 {
            sigma_h / sigma_v
        } else {
            0.0
        },
        coordination_number: 2.0 * w.last.pairs.touching as f64 / w.particles.len().max(1) as f64,
        unbalanced_force_ratio: w.last.unbalanced_ratio,
    }
}

/// The cell as a region at the platens' current heights.
pub fn cell_region(w: &World, cell: &Cell) -> CellRegion {
    CellRegion {
        radius_m: cell.radius_m,
        bottom_m: match w.walls[BOTTOM].shape {
            WallShape::Plane { point, .. } => point.z,
            _ => unreachable!("the bottom wall is a plane"),
        },
        top_m: top_height(w),
    }
}

/// The solid of the sample measured as geometry (SCIENCE.md §5): the union of the spheres
/// inside the cell, plus the volume declared lost as fines.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VolumeState {
    /// The cell, m.
    pub cell: CellRegion,
    /// The spheres' volume by parts, m³.
    pub union: UnionVolume,
    /// Volume declared lost as fines (counted as solid), m³.
    pub lost_m3: f64,
}

impl VolumeState {
    /// Measures the spheres of `w` in `cell`; `families` as [`union_volume`]'s, `lost_m3` the
    /// declared lost volume, m³.
    pub fn measure(w: &World, cell: &Cell, families: &[u64], lost_m3: f64) -> Self {
        let region = cell_region(w, cell);
        let p = &w.particles;
        VolumeState {
            cell: region,
            union: union_volume(&p.pos, &p.radius, families, &region),
            lost_m3,
        }
    }

    /// The void ratio of the geometric solid, `V_cell/(V(∪B ∩ cell) + V_lost) − 1`.
    pub fn void_ratio(&self) -> f64 {
        self.cell.volume() / (self.union.union_m3 + self.lost_m3) - 1.0
    }

    /// The void ratio of the spheres alone, `V_cell/V(∪B ∩ cell) − 1` (differs from
    /// [`VolumeState::void_ratio`] where volume is declared lost).
    pub fn void_ratio_spheres(&self) -> f64 {
        self.cell.volume() / self.union.union_m3 - 1.0
    }

    /// The nominal void ratio, `V_cell/(ΣV + V_lost) − 1`.
    pub fn void_ratio_nominal(&self) -> f64 {
        self.cell.volume() / (self.union.spheres_m3 + self.lost_m3) - 1.0
    }

    /// The nominal solid `ΣV + V_lost`, m³.
    pub fn solid_m3(&self) -> f64 {
        self.union.spheres_m3 + self.lost_m3
    }

    /// Solid that takes no space, `ΣV − V(∪B ∩ cell)`, as a fraction of the solid.
    pub fn hidden_fraction(&self) -> f64 {
        self.union.hidden_m3() / self.solid_m3()
    }
}

/// The servo on the top platen: `v = g (σ_target − σ_top)`, with `g` from the current platen
/// contact stiffness (as PFC's servo) times an adaptive boost ([`ServoState`]), clamped to a
/// speed limit that keeps the inertial number at its maximum at the target stress (in the
/// preparation, at the larger of the target and the current stress).
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct Servo {
    /// Fraction of the stiffness-based gain, (0, 1].
    pub gain: f64,
    /// Speed limit at the stage's target stress, m/s.
    pub max_speed: f64,
    /// Largest boost of the gain ([`ServoState`]), ≥ 1; 1 keeps the gain fixed.
    pub max_boost: f64,
    /// Whether the limit rises as `√(σ_top/σ_target)` above the target (the sample may relax
    /// faster at the same inertial number); on in the preparation only, so that a stage's
    /// reported inertial number (its mean strain rate at its final stress) stays within the
    /// limit when unloading.
    pub relax_above_target: bool,
}

impl Servo {
    /// Platen velocity along z (negative = compressing), m/s, with the gain times `boost`.
    pub fn velocity(
        &self,
        target_pa: f64,
        sigma_top_pa: f64,
        stiffness_n_m: f64,
        area: f64,
        dt: f64,
        boost: f64,
    ) -> f64 {
        let err = target_pa - sigma_top_pa;
        let limit = if self.relax_above_target {
            // I ∝ ε̇ / √σ.
            self.max_speed * (sigma_top_pa / target_pa).max(1.0).sqrt()
        } else {
            self.max_speed
        };
        let v = if stiffness_n_m > 0.0 {
            self.gain * boost * err * area / (stiffness_n_m * dt)
        } else {
            limit * err.signum()
        };
        -v.clamp(-limit, limit)
    }
}

/// The servo's adaptive boost of its gain, updated at every equilibrium check of a stage.
///
/// The gain is scaled by the stiffness of the platen's contacts, which answer a platen step at
/// once; the sample as a whole is far softer (its grains in series), so near the target a fixed
/// gain closes the stress error at a fraction of its nominal pace (about 5e-5 of the error per
/// step in the paper-scale run's last unloading, for a gain of 0.01). The boost grows while the
/// error keeps its sign and falls slowly, and is cut back when the error changes sign outside
/// the stress tolerance (an overshoot) or when the platen turned round between two checks: it
/// then chatters on the top layer, as a fixed gain of 0.05 did at seating, and a sampled error
/// need not show it (without this test, at a largest boost of 16, the platen held a mean
/// stress 7.6 % over the target for 400,000 steps). The speed limit of the inertial number
/// holds throughout.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ServoState {
    /// Factor on the servo's gain, in [1, `Servo::max_boost`].
    pub boost: f64,
    /// Relative stress error `(σ_target − σ_top)/σ_target` at the last check (0 before one).
    pub last_error: f64,
}

impl Default for ServoState {
    fn default() -> Self {
        ServoState {
            boost: 1.0,
            last_error: 0.0,
        }
    }
}

impl ServoState {
    /// Factor on the boost while the error shrinks by less than [`Self::SLOW`] per check.
    pub const GROW: f64 = 1.5;
    /// Divisor of the boost after an overshoot.
    pub const CUT: f64 = 4.0;
    /// An error that keeps more than this fraction of itself from one check to the next is
    /// closing too slowly.
    pub const SLOW: f64 = 0.5;

    /// Updates the boost from the relative stress `error` at a check and whether the platen
    /// `turned` (its velocity changed sign) since the last one; errors within `band` (the
    /// stress tolerance) leave it as it is.
    pub fn adapt(&mut self, error: f64, turned: bool, band: f64, max_boost: f64) {
        let last = self.last_error;
        self.last_error = error;
        if error.abs() <= band {
            return;
        }
        if turned || (last != 0.0 && error.signum() != last.signum()) {
            self.boost = (self.boost / Self::CUT).max(1.0);
        } else if error.abs() > Self::SLOW * last.abs() {
            self.boost = (self.boost * Self::GROW).min(max_boost.max(1.0));
        }
    }
}

/// Why a stage failed.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// A numerical fault in the engine.
    #[error(transparent)]
    Fault(#[from] DemFault),
    /// The stage did not reach equilibrium.
    #[error(
        "stage {stage} (target {target_pa:.4e} Pa) did not reach equilibrium in {steps} steps: top stress {sigma_top_pa:.4e} Pa, unbalanced ratio {unbalanced:.2e}{releases} (raise solver.max_steps_per_stage or solver.equilibrium_tolerance)",
        releases = unfinished_releases(unfinished)
    )]
    NotConverged {
        /// Stage number.
        stage: usize,
        /// Target, Pa.
        target_pa: f64,
        /// Steps taken.
        steps: usize,
        /// Last top stress, Pa.
        sigma_top_pa: f64,
        /// Last unbalanced ratio.
        unbalanced: f64,
        /// Ids of the grains whose fragment release had not ended.
        unfinished: Vec<u64>,
    },
    /// A particle left the cell.
    #[error(
        "particle id {id} left the cell at step {step} (position {pos:?} m): the time step or the servo speed is probably too large"
    )]
    Escaped {
        /// Particle id.
        id: u64,
        /// Step.
        step: u64,
        /// Where, m.
        pos: [f64; 3],
    },
    /// Two grains overlap by more than the allowed fraction of the smaller radius.
    #[error(
        "particles id {id_a} and id {id_b} overlap by {ratio:.3} of the smaller radius at step {step} (limit {limit}): the time step is probably too large for the stiffness, or the platen moves too fast"
    )]
    Overlap {
        /// First particle id.
        id_a: u64,
        /// Second particle id.
        id_b: u64,
        /// Overlap over the smaller radius.
        ratio: f64,
        /// The limit.
        limit: f64,
        /// Step.
        step: u64,
    },
    /// Kinetic energy far above everything the boundaries put in.
    #[error(
        "kinetic energy exploded at step {step}: {kinetic_j:.3e} J against {reference_j:.3e} J stored and worked in (fastest particle id {id}): the time step is probably too large"
    )]
    KineticBlowUp {
        /// Step.
        step: u64,
        /// Kinetic energy, J.
        kinetic_j: f64,
        /// Elastic energy plus boundary work so far, J.
        reference_j: f64,
        /// Fastest particle.
        id: u64,
    },
    /// The volume declared lost as fines would no longer fit in the voids of the skeleton.
    #[error(
        "the volume declared lost as fines ({lost_m3:.3e} m³), packed at a solid fraction of {FINES_SOLID_FRACTION}, is {ratio:.2} times the voids of the spheres' skeleton at step {step}: the sample's void ratio would count solid that cannot fit (a pattern that loses mass, crushing.pattern = \"apollonian\", cannot reach this stress; docs/crushing.md)"
    )]
    LostFinesOverfill {
        /// Lost volume, m³.
        lost_m3: f64,
        /// [`fines_to_voids`].
        ratio: f64,
        /// Step.
        step: u64,
    },
    /// Stopped by the observer (or a signal).
    #[error("stopped: {0}")]
    Stopped(String),
}

/// Solid fraction at which the volume declared lost as fines is taken to pack: the fines must
/// fit in the voids of the spheres' skeleton at it (SCIENCE.md §5).
pub const FINES_SOLID_FRACTION: f64 = 0.6;

/// The lost volume `lost_m3` packed as fines at [`FINES_SOLID_FRACTION`], over the void volume
/// `voids_m3` (infinite when there are no voids).
pub fn fines_to_voids(lost_m3: f64, voids_m3: f64) -> f64 {
    if voids_m3 > 0.0 {
        lost_m3 / FINES_SOLID_FRACTION / voids_m3
    } else if lost_m3 > 0.0 {
        f64::INFINITY
    } else {
        0.0
    }
}

/// The grains of unfinished releases, for a message: empty when there are none.
fn unfinished_releases(ids: &[u64]) -> String {
    if ids.is_empty() {
        return String::new();
    }
    let shown: Vec<String> = ids.iter().take(12).map(|id| id.to_string()).collect();
    format!(
        ", and the releases of {} fragments' overlaps had not ended (ids {}{}; a release takes its birth overlap over I_sep √(σ_v/ρ) Δt steps, I_sep = crushing.release_inertial_number)",
        ids.len(),
        shown.join(", "),
        if ids.len() > shown.len() { ", ..." } else { "" }
    )
}

/// Kinetic energy above this many times the stored elastic energy plus the boundary work is a
/// blow-up: a quasi-static test never comes near it.
pub const KINETIC_BLOWUP_FACTOR: f64 = 10.0;

/// Checks the contacts for an overlap beyond `limit` × the smaller radius (contacts whose
/// reference overlap is still decaying after a replacement are left out, SCIENCE.md §5) and the
/// kinetic energy for a blow-up.
pub fn check_faults(w: &World, limit: f64) -> Result<(), StageError> {
    let p = &w.particles;
    let c = &w.contacts;
    let mut worst: Option<(f64, usize)> = None;
    for k in 0..c.len() {
        if c.reference_overlap(k) > 0.0 {
            continue;
        }
        let (a, b) = (c.i[k] as usize, c.j[k] as usize);
        let gap = (p.pos[a] - p.pos[b]).length() - p.radius[a] - p.radius[b];
        let ratio = -gap / p.radius[a].min(p.radius[b]);
        if ratio > limit && worst.is_none_or(|(r, _)| ratio > r) {
            worst = Some((ratio, k));
        }
    }
    if let Some((ratio, k)) = worst {
        return Err(StageError::Overlap {
            id_a: p.id[c.i[k] as usize],
            id_b: p.id[c.j[k] as usize],
            ratio,
            limit,
            step: w.step,
        });
    }
    let kinetic = w.kinetic_energy();
    let reference = w.elastic_energy() + w.energy.boundary_work_j.abs() + w.energy.release_j.abs();
    if kinetic > KINETIC_BLOWUP_FACTOR * reference && kinetic > 0.0 {
        let fastest = (0..p.len())
            .max_by(|&x, &y| p.vel[x].length().total_cmp(&p.vel[y].length()))
            .unwrap_or(0);
        return Err(StageError::KineticBlowUp {
            step: w.step,
            kinetic_j: kinetic,
            reference_j: reference,
            id: p.id.get(fastest).copied().unwrap_or(0),
        });
    }
    Ok(())
}

/// Equilibrium and speed settings of a stage run.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct StageControl {
    /// Servo.
    pub servo: Servo,
    /// Unbalanced-force ratio below which the stage is in equilibrium.
    pub equilibrium_tolerance: f64,
    /// Relative tolerance on the top stress.
    pub stress_tolerance: f64,
    /// Steps between checks.
    pub check_interval: usize,
    /// Steps after which the stage fails.
    pub max_steps: usize,
    /// Steps between crushing checks (0 = none).
    pub crush_interval: usize,
    /// Largest overlap allowed, as a fraction of the smaller radius.
    pub max_overlap_ratio: f64,
    /// Largest two-step index a particle may keep ([`World::stabilise_inertia`], at every
    /// step that evaluates per-pair results); 0 = never raised.
    pub stability_limit: f64,
}

/// Where a stage run starts and when it pauses.
pub struct StageResume<'a> {
    /// Steps of the stage already taken (0 for a new stage).
    pub steps: usize,
    /// The servo's state at that step.
    pub servo: ServoState,
    /// The geometric void ratio when the stage first reached its target stress, if it has.
    pub void_ratio_at_target: Option<f64>,
    /// Asked after every equilibrium check that did not end the stage; `true` returns from
    /// the stage with `paused` set, in a state from which calling again with the returned
    /// `steps` continues exactly as if it had not stopped.
    pub pause: &'a mut dyn FnMut(&World) -> bool,
}

impl StageResume<'_> {
    /// A stage from its start that never pauses.
    pub fn new_stage(pause: &mut dyn FnMut(&World) -> bool) -> StageResume<'_> {
        StageResume {
            steps: 0,
            servo: ServoState::default(),
            void_ratio_at_target: None,
            pause,
        }
    }
}

/// How a stage run ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StageEnd {
    /// Steps of the stage taken so far.
    pub steps: usize,
    /// The servo's state then.
    pub servo: ServoState,
    /// The geometric void ratio when the stage first reached its target stress (the change
    /// from there to its end is what crushing did at constant stress).
    pub void_ratio_at_target: Option<f64>,
    /// Paused (not finished).
    pub paused: bool,
}

/// What a stage asks of the crushing.
pub trait StageCrushing {
    /// A crushing check under the sample's vertical stress `sigma_v` (Pa): the grains
    /// replaced.
    fn check(&mut self, w: &mut World, sigma_v: f64) -> usize;
    /// At every equilibrium check: the ids of the grains whose fragment releases have not
    /// ended (a stage is not in equilibrium while there is one), after pacing them to the
    /// vertical stress `sigma_v` (Pa) and noting their speeds.
    fn unfinished_releases(&mut self, w: &mut World, sigma_v: f64) -> Vec<u64>;
}

/// No crushing (preparation, uncrushable tests).
pub struct NoCrushing;

impl StageCrushing for NoCrushing {
    fn check(&mut self, _: &mut World, _: f64) -> usize {
        0
    }
    fn unfinished_releases(&mut self, _: &mut World, _: f64) -> Vec<u64> {
        Vec::new()
    }
}

/// Progress of a running stage, passed to the callback at each check.
#[derive(Clone, Copy, Debug)]
pub struct StageProgress {
    /// Stage number.
    pub stage: usize,
    /// Target, Pa.
    pub target_pa: f64,
    /// Steps taken in this stage.
    pub steps: usize,
    /// Particles now (grains and fragments).
    pub particles: usize,
    /// Grains in fragment releases that have not ended.
    pub releasing: usize,
    /// Current measurements.
    pub state: SampleState,
}

/// Runs the servo towards `target_pa` until equilibrium. `progress` is called at every check and
/// may stop the run by returning an error message; `crush` checks every `ctl.crush_interval`
/// steps and at equilibrium, where a check that replaces grains sends the stage on, and the
/// stage is not in equilibrium while a fragment release is unfinished. Returns the steps taken.
#[allow(clippy::too_many_arguments)]
pub fn run_stage(
    w: &mut World,
    cell: &Cell,
    solid_volume: f64,
    stage: usize,
    target_pa: f64,
    ctl: &StageControl,
    progress: &mut dyn FnMut(&StageProgress) -> Result<(), String>,
    crush: &mut dyn StageCrushing,
    resume: StageResume,
) -> Result<StageEnd, StageError> {
    let area = cell.area();
    let dt = w.solver.dt;
    let mut steps = resume.steps;
    let mut servo = resume.servo;
    let mut at_target = resume.void_ratio_at_target;
    // Whether the platen's velocity changed sign since the last check; a pause comes right
    // after a check, so it need not be kept.
    let mut turned = false;
    loop {
        let sigma_top = -w.last.wall_force[TOP].z / area;
        let vz = ctl.servo.velocity(
            target_pa,
            sigma_top,
            w.last.wall_stiffness[TOP],
            area,
            dt,
            servo.boost,
        );
        turned |= vz * w.walls[TOP].velocity.z < 0.0;
        w.walls[TOP].velocity = DVec3::new(0.0, 0.0, vz);
        // Only the checks read per-pair results (particle stress for crushing, records,
        // checkpoints): the other steps' pair stages keep only the per-particle sums, which are
        // the same bits. A fault between checks refreshes them for its snapshot.
        let next = steps + 1;
        w.contacts.sums_only = !(next.is_multiple_of(ctl.check_interval)
            || (ctl.crush_interval > 0 && next.is_multiple_of(ctl.crush_interval)));
        // Nor does any other step read the unbalanced force ratio, nor the particles before the
        // next step (which only sets the platen's velocity): the gather looks ahead.
        w.skip_unbalance = w.contacts.sums_only;
        w.look_ahead = w.contacts.sums_only;
        w.step()?;
        steps += 1;
        // The steps that keep per-pair results are those of the checks: where the contacts
        // are seen whole, crowded particles get the inertia that keeps the step stable.
        if !w.contacts.sums_only && ctl.stability_limit > 0.0 {
            w.stabilise_inertia(ctl.stability_limit);
        }
        // Grains replaced at this step have no contacts until the next force evaluation:
        // no equilibrium check (nor record) may see that state.
        let mut replaced_now = false;
        if ctl.crush_interval > 0 && steps.is_multiple_of(ctl.crush_interval) {
            let sigma_v = measure(w, cell, solid_volume).sigma_v_pa;
            replaced_now = crush.check(w, sigma_v) > 0;
        }
        if steps.is_multiple_of(ctl.check_interval) && !replaced_now {
            let state = measure(w, cell, solid_volume);
            check_inside(w, cell)?;
            check_faults(w, ctl.max_overlap_ratio)?;
            check_lost_fines(w, cell, solid_volume)?;
            let unfinished = crush.unfinished_releases(w, state.sigma_v_pa);
            progress(&StageProgress {
                stage,
                target_pa,
                steps,
                particles: w.particles.len(),
                releasing: unfinished.len(),
                state,
            })
            .map_err(StageError::Stopped)?;
            let error = (target_pa - state.sigma_top_pa) / target_pa;
            let ok_stress = error.abs() < ctl.stress_tolerance;
            if ok_stress && at_target.is_none() {
                // Lost fines are the solid the spheres no longer hold.
                let lost = (solid_volume - w.particles.solid_volume()).max(0.0);
                let none = vec![u64::MAX; w.particles.len()];
                at_target = Some(VolumeState::measure(w, cell, &none, lost).void_ratio());
            }
            if ok_stress
                && state.unbalanced_force_ratio < ctl.equilibrium_tolerance
                && unfinished.is_empty()
                && crush.check(w, state.sigma_v_pa) == 0
            {
                w.walls[TOP].velocity = DVec3::ZERO;
                return Ok(StageEnd {
                    steps,
                    servo,
                    void_ratio_at_target: at_target,
                    paused: false,
                });
            }
            servo.adapt(error, turned, ctl.stress_tolerance, ctl.servo.max_boost);
            turned = false;
            if (resume.pause)(w) {
                return Ok(StageEnd {
                    steps,
                    servo,
                    void_ratio_at_target: at_target,
                    paused: true,
                });
            }
            if steps >= ctl.max_steps {
                return Err(StageError::NotConverged {
                    stage,
                    target_pa,
                    steps,
                    sigma_top_pa: state.sigma_top_pa,
                    unbalanced: state.unbalanced_force_ratio,
                    unfinished,
                });
            }
        }
    }
}

/// Fails when the volume lost as fines (the solid the spheres no longer hold, `solid_volume`
/// the whole solid, m³) would not fit in the voids between the spheres (their nominal volume
/// taken as the skeleton's: cheap, and above the geometric one by the small hidden volume).
pub fn check_lost_fines(w: &World, cell: &Cell, solid_volume: f64) -> Result<(), StageError> {
    let spheres = w.particles.solid_volume();
    let lost = solid_volume - spheres;
    if lost <= 1e-9 * solid_volume {
        return Ok(());
    }
    let ratio = fines_to_voids(lost, cell.area() * top_height(w) - spheres);
    if ratio > 1.0 {
        return Err(StageError::LostFinesOverfill {
            lost_m3: lost,
            ratio,
            step: w.step,
        });
    }
    Ok(())
}

/// Fails when a grain has left the cell (through a platen or the ring by more than its radius).
pub fn check_inside(w: &World, cell: &Cell) -> Result<(), StageError> {
    let top = top_height(w);
    let p = &w.particles;
    for k in 0..p.len() {
        let x = p.pos[k];
        let r = p.radius[k];
        let out = x.z < -r
            || x.z > top + r
            || (x.x * x.x + x.y * x.y).sqrt() > cell.radius_m + r
            || !x.is_finite();
        if out {
            return Err(StageError::Escaped {
                id: p.id[k],
                step: w.step,
                pos: x.to_array(),
            });
        }
    }
    Ok(())
}

/// Time step for an assembly: `safety` × the critical step (inertial masses).
pub fn time_step(p: &ParticleSet, grain: &Material, model: &ContactModel, safety: f64) -> f64 {
    safety * crate::dem::integrator::critical_time_step(p, grain, model)
}

/// Largest platen speed (m/s) that keeps the inertial number `I = ε̇ d √(ρ/σ)` at `i_max` for a
/// sample of height `h` (m), grain size `d` (m) and inertial density `rho` (kg/m³) under `sigma` (Pa).
pub fn max_platen_speed(i_max: f64, h: f64, d: f64, rho: f64, sigma: f64) -> f64 {
    i_max / (d * (rho / sigma).sqrt()) * h
}

/// Builds solver parameters.
pub fn solver_parameters(dt: f64, gravity: f64, local_damping: f64, skin: f64) -> SolverParameters {
    SolverParameters {
        dt,
        gravity: DVec3::new(0.0, 0.0, -gravity),
        local_damping,
        skin,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SERVO: Servo = Servo {
        gain: 0.01,
        max_speed: 0.05,
        max_boost: 16.0,
        relax_above_target: false,
    };

    /// `v` for a stress error of `err_pa` on a 1e-4 m² platen, stiffness 1e8 N/m, dt 1e-7 s.
    fn v(err_pa: f64, sigma_top_pa: f64, boost: f64) -> f64 {
        SERVO.velocity(sigma_top_pa + err_pa, sigma_top_pa, 1e8, 1e-4, 1e-7, boost)
    }

    #[test]
    fn lost_fines_fill_the_voids_at_their_packing_fraction() {
        // 0.3 m³ of fines at a solid fraction of 0.6 take 0.5 m³ of voids.
        assert!((fines_to_voids(0.3, 0.5) - 1.0).abs() < 1e-15);
        assert!((fines_to_voids(0.3, 1.0) - 0.5).abs() < 1e-15);
        assert_eq!(fines_to_voids(0.0, 0.0), 0.0);
        assert_eq!(fines_to_voids(0.1, 0.0), f64::INFINITY);
    }

    #[test]
    fn servo_is_proportional_to_the_error_over_the_contact_stiffness() {
        // g e A / (k dt) = 0.01 · 1e5 · 1e-4 / (1e8 · 1e-7) = 0.01 m/s, downwards.
        assert!((v(1e5, 1e6, 1.0) + 0.01).abs() < 1e-15);
        assert!((v(-1e5, 1e6, 1.0) - 0.01).abs() < 1e-15);
        // A boost of 3 gives three times the speed while under the limit.
        assert!((v(1e5, 1e6, 3.0) + 0.03).abs() < 1e-15);
    }

    #[test]
    fn the_limit_holds_at_the_target_stress_and_rises_above_it_in_the_preparation() {
        // A large error: clamped to the limit whatever the boost.
        assert_eq!(v(1e7, 1e6, 1.0), -SERVO.max_speed);
        assert_eq!(v(1e7, 1e6, 16.0), -SERVO.max_speed);
        // Unloading from 4x the target: the limit at the target stress...
        let target = 1e6;
        let at = |servo: Servo| servo.velocity(target, 4.0 * target, 1e8, 1e-4, 1e-7, 16.0);
        assert_eq!(at(SERVO), SERVO.max_speed);
        // ... or, in the preparation, √4 = 2 times higher.
        let relaxed = Servo {
            relax_above_target: true,
            ..SERVO
        };
        assert_eq!(at(relaxed), 2.0 * SERVO.max_speed);
    }

    #[test]
    fn boost_grows_on_a_slow_approach_and_falls_on_overshoot_or_chatter() {
        let mut s = ServoState::default();
        // Errors that keep their sign and shrink by less than half grow the boost by 1.5 each.
        for (k, e) in [0.3, 0.28, 0.26].into_iter().enumerate() {
            s.adapt(e, false, 0.01, 16.0);
            assert!(
                (s.boost - 1.5f64.powi(k as i32 + 1)).abs() < 1e-12,
                "check {k}"
            );
        }
        // A fast approach (more than halved) holds it.
        let held = s.boost;
        s.adapt(0.1, false, 0.01, 16.0);
        assert_eq!(s.boost, held);
        // It stops at the largest boost.
        for _ in 0..20 {
            s.adapt(0.1, false, 0.01, 16.0);
        }
        assert_eq!(s.boost, 16.0);
        // An overshoot past the target (the error changes sign) cuts it by 4.
        s.adapt(-0.05, false, 0.01, 16.0);
        assert_eq!(s.boost, 4.0);
        // So does a platen that turned round between checks, though the error kept its sign.
        s.adapt(-0.05, true, 0.01, 16.0);
        assert_eq!(s.boost, 1.0);
        // Never below 1.
        s.adapt(0.05, true, 0.01, 16.0);
        assert_eq!(s.boost, 1.0);
        // Within the stress tolerance nothing changes, turned or not.
        s.boost = 2.0;
        s.adapt(0.005, true, 0.01, 16.0);
        s.adapt(-0.005, false, 0.01, 16.0);
        assert_eq!(s.boost, 2.0);
        // A largest boost of 1 is a fixed gain.
        let mut fixed = ServoState::default();
        for e in [0.3, 0.29, 0.28] {
            fixed.adapt(e, false, 0.01, 1.0);
        }
        assert_eq!(fixed.boost, 1.0);
    }
}
