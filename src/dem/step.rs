//! The simulation world and its time step, a visible pipeline of stages.

use crate::dem::contact::law::{ContactHistory, ContactLaw};
use crate::dem::contact::{ContactSet, PairTotals, effective_radius_and_mass};
use crate::dem::integrator::{
    ContactLink, Finish, FinishChunk, TwoStep, finish, kick_drift, stability_factor,
};
use crate::dem::materials::PairParameters;
use crate::dem::parallel::{for_each_affine, second_half};
use crate::dem::particles::{ParticleHandle, ParticleSet};
use crate::dem::walls::{Wall, WallCandidates, WallContact, WallContacts, wall_contact};
use crate::math::{DVec3, Sym3};
use rayon::prelude::*;
use std::time::{Duration, Instant};

/// Particles per parallel work unit of the per-particle stages; fixed so every sum is
/// taken in the same order on any number of threads.
pub const PARTICLE_CHUNK: usize = 512;
/// Worlds of at least one chunk of particles are sorted in space
/// ([`ParticleSet::spatial_order`]) at each Verlet-list rebuild. Small worlds would fit the
/// caches unsorted, but their pairs then reach across the whole list: on 2 threads most of
/// their particles had pairs in both threads' shares, whose sums are made again after the pair
/// stage.
pub const SORT_MIN_PARTICLES: usize = PARTICLE_CHUNK;
/// Most walls a world may have.
pub const MAX_WALLS: usize = 8;

/// Runs `f` on a worker of rayon's pool while the pool's other workers wait for work busily:
/// each polls for jobs (yielding the core to any other runnable thread between polls) instead
/// of going to sleep, as MPI ranks do. A step splits four stages
/// over the threads; a worker that slept between them (rayon's workers sleep after a few
/// microseconds without work) must be woken by the kernel, which on a virtual machine took
/// about 100 µs per step in the gather alone, a third of the stage. After 2 ms without work
/// (output, analysis) a waiting worker polls only every 100 µs, so a long serial stretch costs
/// no more than a mostly idle core. `f` runs on the calling thread when it is a worker already.
pub fn with_busy_workers<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    /// Tells the waiting workers to stop, also when `f` panics.
    struct Done<'a>(&'a AtomicBool);
    impl Drop for Done<'_> {
        fn drop(&mut self) {
            self.0.store(true, Ordering::Release);
        }
    }
    let done = AtomicBool::new(false);
    let started = AtomicUsize::new(0);
    rayon::scope(|s| {
        let _done = Done(&done);
        let others = rayon::current_num_threads().saturating_sub(1);
        for _ in 0..others {
            s.spawn(|_| {
                started.fetch_add(1, Ordering::AcqRel);
                let mut idle_since = None;
                while !done.load(Ordering::Acquire) {
                    if rayon::yield_now() == Some(rayon::Yield::Executed) {
                        idle_since = None;
                        continue;
                    }
                    let since = *idle_since.get_or_insert_with(Instant::now);
                    if since.elapsed() > Duration::from_millis(2) {
                        std::thread::sleep(Duration::from_micros(100));
                    } else {
                        // Gives the core to any other runnable thread, and returns at once
                        // when there is none.
                        std::thread::yield_now();
                    }
                }
            });
        }
        // Every waiting worker must have started before `f` runs: this thread would otherwise
        // take one of them from its own queue while `f` waits for a stage, and never return.
        while started.load(Ordering::Acquire) < others {
            std::thread::yield_now();
        }
        f()
    })
}

/// Tuning of the time integration.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SolverParameters {
    /// Time step, s.
    pub dt: f64,
    /// Gravitational acceleration, m/s².
    pub gravity: DVec3,
    /// Cundall local damping coefficient α in [0, 1).
    pub local_damping: f64,
    /// Verlet skin, m.
    pub skin: f64,
}

/// Cumulative energy terms, J. Stored elastic and kinetic energy are states, computed on demand.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnergyLedger {
    /// Work done by the walls on the grains, J.
    pub boundary_work_j: f64,
    /// Work done by gravity, J.
    pub gravity_work_j: f64,
    /// Sliding and rolling friction, J.
    pub friction_j: f64,
    /// Viscous dashpots, J.
    pub viscous_j: f64,
    /// Local (Cundall) damping, J.
    pub local_damping_j: f64,
    /// Energy added (positive) by particle replacements at the instant of each, J.
    pub replacement_j: f64,
    /// Elastic energy released by the fall of fragments' reference overlaps, J.
    pub release_j: f64,
    /// Work of the tangential stiffness change (the Mindlin spring's non-conservative part), J.
    pub stiffening_j: f64,
}

impl EnergyLedger {
    /// External work − (stored + dissipated), J, for stored elastic and kinetic energies (J)
    /// measured from the same origin as the ledger.
    pub fn residual(&self, elastic_j: f64, kinetic_j: f64) -> f64 {
        self.boundary_work_j
            + self.gravity_work_j
            + self.replacement_j
            + self.release_j
            + self.stiffening_j
            - (elastic_j + kinetic_j + self.friction_j + self.viscous_j + self.local_damping_j)
    }
}

/// What [`World::stabilise_inertia`] has done so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StabilityLedger {
    /// Times a particle's inertia was raised.
    pub raised: u64,
    /// Largest single factor applied.
    pub largest_factor: f64,
    /// Largest two-step index of a particle it raised (0 while none was).
    pub largest_index: f64,
}

/// Measurements of the last step.
#[derive(Clone, Copy, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct StepReport {
    /// Total force each wall exerts on the grains, N.
    pub wall_force: [DVec3; MAX_WALLS],
    /// Sum of normal stiffnesses of each wall's contacts, N/m.
    pub wall_stiffness: [f64; MAX_WALLS],
    /// Number of contacts of each wall.
    pub wall_contacts: [usize; MAX_WALLS],
    /// `Σ x_c ⊗ f` over wall contacts, about the origin, N m (`x_c` the contact point).
    pub wall_moment: Sym3,
    /// Particle–particle totals.
    pub pairs: PairTotals,
    /// Elastic energy stored in wall contacts, J.
    pub wall_elastic_j: f64,
    /// Mean |net force| over mean |contact force|; NaN after a step that did not measure it
    /// ([`World::skip_unbalance`]).
    pub unbalanced_ratio: f64,
}

/// Wall-clock time spent in each stage of the step.
#[derive(Clone, Copy, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct StageTimers {
    /// First half kick and drift (where no step looked ahead), wall motion.
    pub integrate: Duration,
    /// Verlet-list checks and rebuilds.
    pub neighbours: Duration,
    /// Particle–particle force law, and the pair sums of most particles.
    pub pair_forces: Duration,
    /// Wall forces, the pair sums of the particles left out by the pair stage, gravity, local
    /// damping, second half kick (and, looking ahead, the next step's first and its drift).
    pub walls_gather: Duration,
}

/// A numerical fault detected during a step.
#[derive(Debug, thiserror::Error)]
pub enum DemFault {
    /// A force or position became NaN or infinite.
    #[error(
        "non-finite force or position on particle id {id} at step {step}: the time step is probably too large"
    )]
    NonFinite {
        /// Particle id.
        id: ParticleHandle,
        /// Step number.
        step: u64,
    },
}

#[derive(Clone, Copy, Debug, Default)]
struct ChunkSums {
    wall_force: [DVec3; MAX_WALLS],
    wall_stiffness: [f64; MAX_WALLS],
    wall_contacts: [usize; MAX_WALLS],
    wall_moment: Sym3,
    wall_elastic: f64,
    wall_friction: f64,
    wall_viscous: f64,
    wall_stiffening: f64,
    wall_force_sum: f64,
    local_damping: f64,
    gravity_power: f64,
    net_force_sum: f64,
    bad: Option<usize>,
}

/// Read-only inputs of the gather stage.
struct GatherContext<'a> {
    p: &'a ParticleSet,
    walls: &'a [Wall],
    laws: &'a [Option<ContactLaw>; MAX_WALLS],
    contacts: &'a ContactSet,
    candidates: &'a WallCandidates,
    /// Gravity, damping, the time step (0 when the forces are only evaluated: no kick), the
    /// look-ahead ([`World::look_ahead`]) and whether the net force magnitudes are summed (for
    /// [`StepReport::unbalanced_ratio`]).
    finish: Finish,
}

impl GatherContext<'_> {
    /// Net force and torque on the particles of chunk `c` (pairs, walls, gravity, local
    /// damping), written to `force` and `torque`, and the second half kick of `vel` and
    /// `omega`. With [`Finish::look_ahead`], then the next step's first half kick and
    /// the drift of `pos`, and `force` and `torque` cleared to `+0` for the next pair stage
    /// instead. The chunk's wall contacts of the last step are `old`; this step's are pushed
    /// to `new`, in the same order (particle, then wall). Returns the chunk's sums.
    #[allow(clippy::too_many_arguments)]
    fn gather_chunk(
        &self,
        c: usize,
        pos: &mut [DVec3],
        force: &mut [DVec3],
        torque: &mut [DVec3],
        vel: &mut [DVec3],
        omega: &mut [DVec3],
        old: &[WallContact],
        new: &mut Vec<WallContact>,
    ) -> ChunkSums {
        let p = self.p;
        let mut s = ChunkSums::default();
        let candidates = self.candidates.chunk(c);
        let mut cur = 0;
        // |net force|² of each particle: their roots are taken after the loop, where they are
        // independent (in the loop each waited for its particle's whole sum).
        let mut net2 = [0.0; PARTICLE_CHUNK];
        let (first, n) = (c * PARTICLE_CHUNK, force.len());
        // First the pair sums the pair stage left out (those of the boundary particles), in a
        // loop of their own, then everything else per particle.
        self.contacts.gather_boundary(first, force, torque);
        let radius = &p.radius[first..first + n];
        let (mass, inertial_mass) = (
            &p.mass[first..first + n],
            &p.inertial_mass[first..first + n],
        );
        let inertia = &p.inertia[first..first + n];
        let (pos, vel, omega, torque) = (
            &mut pos[..n],
            &mut vel[..n],
            &mut omega[..n],
            &mut torque[..n],
        );
        // The walls first, over the few particles that may touch one (in particle, then wall
        // order, as the sums were always made): their forces join the pair sums, before
        // gravity. Then a pass over every particle without branches.
        for &(pi, wi) in candidates {
            let (i, wi) = (pi as usize, wi as usize);
            let k = i - first;
            let key = (i, wi);
            let (x, r, v, om, mi) = (pos[k], radius[k], vel[k], omega[k], inertial_mass[k]);
            // The contact's entry of the last step, if it touched this wall.
            while old
                .get(cur)
                .is_some_and(|o| (o.particle as usize, o.wall as usize) < key)
            {
                cur += 1;
            }
            let had = old
                .get(cur)
                .is_some_and(|o| (o.particle as usize, o.wall as usize) == key);
            cur += had as usize;
            let w = &self.walls[wi];
            let Some((normal, overlap)) = w.touching(x, r) else {
                // Apart: the contact and its history are forgotten.
                continue;
            };
            let mut h = if had {
                old[cur - 1].history
            } else {
                ContactHistory::default()
            };
            let law = self.laws[wi].as_ref().expect("one law per wall");
            let (cf, branch) = wall_contact(
                w,
                law,
                normal,
                overlap,
                r,
                v,
                om,
                mi,
                &mut h,
                self.finish.dt,
            );
            force[k] += cf.force;
            torque[k] += branch.cross(cf.force) + cf.rolling_torque;
            new.push(WallContact {
                particle: i as u32,
                wall: wi as u8,
                history: h,
                force: cf.force,
            });
            s.wall_force[wi] += cf.force;
            s.wall_stiffness[wi] += cf.normal_stiffness;
            s.wall_contacts[wi] += 1;
            s.wall_moment += Sym3::sym_outer(x + branch, cf.force);
            s.wall_elastic += cf.elastic_energy;
            s.wall_friction += cf.friction_dissipation;
            s.wall_viscous += cf.viscous_dissipation;
            s.wall_stiffening += cf.stiffening_work;
            s.wall_force_sum += cf.force.length();
        }
        // Then gravity, damping, the second half kick (here rather than in a pass of its own:
        // nothing else reads the particle's velocity in this step) and, looking ahead, the next
        // step's first half kick and drift.
        let done = finish(
            &self.finish,
            FinishChunk {
                pos,
                force,
                torque,
                vel,
                omega,
                mass,
                inertial_mass,
                inertia,
                net2: &mut net2[..n],
            },
        );
        s.gravity_power = done.gravity_power;
        s.local_damping = done.local_damping;
        s.bad = done.bad.map(|k| first + k);
        s.net_force_sum = if self.finish.measure_unbalance {
            let net = &mut net2[..n];
            // Vectorised roots, then the sum in particle order.
            net.iter_mut().for_each(|f2| *f2 = f2.sqrt());
            net.iter().fold(0.0, |sum, f| sum + f)
        } else {
            f64::NAN
        };
        s
    }
}

/// Everything that evolves: particles, walls, contacts and the bookkeeping of the step.
#[derive(serde::Serialize, serde::Deserialize)]
pub struct World {
    /// The spheres.
    pub particles: ParticleSet,
    /// The walls (at most [`MAX_WALLS`]).
    pub walls: Vec<Wall>,
    /// Particle–particle contacts.
    pub contacts: ContactSet,
    /// Grain–grain contact parameters.
    pub pair_params: PairParameters,
    /// Integration parameters.
    pub solver: SolverParameters,
    /// Particle–wall contacts (sparse: only touching pairs are stored).
    pub wall_contacts: WallContacts,
    /// Net force on each particle (after local damping), N; within a step, from the kick to
    /// the gather, the sums of its pair forces; `+0` after a step that looked ahead
    /// ([`World::look_ahead`]).
    pub force: Vec<DVec3>,
    /// Net torque on each particle, N m (within a step, as `force`).
    pub torque: Vec<DVec3>,
    /// Steps taken.
    pub step: u64,
    /// Particles summed over the steps taken: the work done, in particle-steps (with crushing
    /// the particle count grows, so it is not the final count times the steps).
    pub particle_steps: u64,
    /// Simulated time, s.
    pub time: f64,
    /// Cumulative energy terms.
    pub energy: EnergyLedger,
    /// Inertia raised for the stability of the two-step mode ([`World::stabilise_inertia`]).
    pub stability: StabilityLedger,
    /// Measurements of the last step.
    pub last: StepReport,
    /// Time spent per stage.
    pub timers: StageTimers,
    list_ids: Vec<ParticleHandle>,
    /// When set, the steps skip the unbalanced force ratio (the roots and the sum of every
    /// particle's net force, a tenth of the gather), and [`StepReport::unbalanced_ratio`] is
    /// NaN after them. The oedometer sets it on the steps that no check reads; the bench sets
    /// it. Off by default.
    #[serde(skip)]
    pub skip_unbalance: bool,
    /// When set, a step's gather also does the next step's first half kick and drift, in the
    /// same pass over the particles, and the next step skips them: the same operations in the
    /// same order, so the same bits, for one pass over the particles less per step. Between
    /// the two steps the particles are then half a kick and a drift ahead (positions of the
    /// next step's forces, velocities of its half step) and [`World::force`] and
    /// [`World::torque`] hold `+0`: set it only on steps after which nothing reads or changes
    /// the particles before the next step (walls may be given new velocities). A step that
    /// fails is left ahead, but for the particles whose force or position is not finite,
    /// which keep them (and their place) for the fault's snapshot. The oedometer sets it with [`ContactSet::sums_only`], the bench on
    /// all its steps but the last. Off by default.
    #[serde(skip)]
    pub look_ahead: bool,
    /// The last step looked ahead ([`World::look_ahead`]): the next one skips its kick and
    /// drift.
    #[serde(skip)]
    ahead: bool,
    /// Particles are sorted in space ([`ParticleSet::spatial_order`]) at each Verlet rebuild
    /// when there are at least this many ([`SORT_MIN_PARTICLES`] by default; `usize::MAX`
    /// never sorts).
    pub spatial_sort_min: usize,
    /// Scratch of the gather, rewritten every step.
    #[serde(skip)]
    chunk_sums: Vec<ChunkSums>,
    /// The particle–wall pairs the gather tests.
    #[serde(skip)]
    wall_candidates: WallCandidates,
}

impl World {
    /// Creates a world; forces are evaluated once so that the first step starts consistent.
    pub fn new(
        particles: ParticleSet,
        walls: Vec<Wall>,
        pair_params: PairParameters,
        solver: SolverParameters,
    ) -> Self {
        assert!(walls.len() <= MAX_WALLS, "at most {MAX_WALLS} walls");
        let n = particles.len();
        let mut w = World {
            particles,
            walls,
            contacts: ContactSet::new(solver.skin),
            pair_params,
            solver,
            wall_contacts: WallContacts::new(PARTICLE_CHUNK),
            force: vec![DVec3::ZERO; n],
            torque: vec![DVec3::ZERO; n],
            step: 0,
            particle_steps: 0,
            time: 0.0,
            energy: EnergyLedger::default(),
            stability: StabilityLedger::default(),
            last: StepReport::default(),
            timers: StageTimers::default(),
            skip_unbalance: false,
            look_ahead: false,
            ahead: false,
            list_ids: Vec::new(),
            spatial_sort_min: SORT_MIN_PARTICLES,
            chunk_sums: Vec::new(),
            wall_candidates: WallCandidates::default(),
        };
        w.update_neighbours();
        w.compute_pair_forces(0.0);
        let _ = w.gather_forces(0.0);
        w
    }

    /// Advances one time step of velocity Verlet. The stages, in order:
    /// 1. `integrate`: half kick, drift (unless the last step's gather did them, looking
    ///    ahead: [`World::look_ahead`]), move the walls;
    /// 2. `update_neighbours`: rebuild the Verlet list if the skin is used up;
    /// 3. `compute_pair_forces`: particle–particle force law, per pair, each pair's force and
    ///    torques added to its particles' sums in pair order;
    /// 4. `gather_forces`: the pair sums of the particles the pair stage left out (their
    ///    pairs lie in two threads' shares), in the same order, then wall contacts, gravity,
    ///    local damping, and the second half kick of each particle once its force is known
    ///    (looking ahead, the next step's first half kick and drift too).
    pub fn step(&mut self) -> Result<(), DemFault> {
        let dt = self.solver.dt;
        let t0 = Instant::now();
        let old_wall_force = self.last.wall_force;
        // The last step's gather did this step's kick and drift when it looked ahead.
        if !std::mem::take(&mut self.ahead) {
            kick_drift(&mut self.particles, &mut self.force, &mut self.torque, dt);
        }
        for w in &mut self.walls {
            w.advance(dt);
        }
        let t1 = Instant::now();
        self.update_neighbours();
        let t2 = Instant::now();
        self.compute_pair_forces(dt);
        let t3 = Instant::now();
        let res = self.gather_forces(dt);
        let t4 = Instant::now();
        // Boundary work, trapezoidal in the wall force.
        for (k, w) in self.walls.iter().enumerate() {
            self.energy.boundary_work_j +=
                0.5 * (old_wall_force[k] + self.last.wall_force[k]).dot(w.velocity) * dt;
        }
        self.step += 1;
        self.particle_steps += self.particles.len() as u64;
        self.time += dt;
        let t5 = Instant::now();
        self.timers.integrate += (t1 - t0) + (t5 - t4);
        self.timers.neighbours += t2 - t1;
        self.timers.pair_forces += t3 - t2;
        self.timers.walls_gather += t4 - t3;
        res
    }

    /// Rebuilds the Verlet list when it may miss a pair ([`ContactSet::needs_rebuild`]: a
    /// particle that has used up half the skin nears one it has no pair with, or a wall it is
    /// no candidate of; or the set changed), sorting the particles in space first
    /// ([`ParticleSet::spatial_order`]) when there are at least `spatial_sort_min` (fragments
    /// are appended at the end, and would otherwise scatter the memory accesses of every
    /// stage).
    ///
    /// The wall candidates follow each rebuild, and are made again when a wall has moved half
    /// the skin (they are made from the positions of the last rebuild: which pairs they list
    /// never changes the result, only how many the gather tests).
    pub fn update_neighbours(&mut self) {
        let n = self.particles.len();
        let half = self.contacts.displacement_limit();
        let mut stale = self
            .wall_candidates
            .stale(&self.walls, n, PARTICLE_CHUNK, half);
        let mut rebuild = self.contacts.needs_rebuild(&self.particles);
        if !rebuild && !self.contacts.moved_far().is_empty() {
            // The far-moved particles are tested against candidates of the walls as they are.
            if std::mem::take(&mut stale) {
                self.make_wall_candidates();
            }
            rebuild = self.wall_candidates.misses(
                self.contacts.moved_far(),
                &self.particles,
                &self.walls,
                self.contacts.growth_allowance,
                PARTICLE_CHUNK,
            );
        }
        if rebuild {
            if n >= self.spatial_sort_min {
                self.sort_spatially();
            }
            self.contacts.rebuild(&self.particles, &self.list_ids);
            self.list_ids = self.particles.id.clone();
        }
        if rebuild || stale {
            self.make_wall_candidates();
        }
    }

    /// The wall candidates of the positions of the last rebuild.
    fn make_wall_candidates(&mut self) {
        let c = &self.contacts;
        self.wall_candidates.build(
            &c.reference_pos,
            &self.particles.radius,
            &self.walls,
            c.skin,
            PARTICLE_CHUNK,
        );
    }

    /// Reorders the particles along [`ParticleSet::spatial_order`]; the per-particle arrays and
    /// wall contacts follow. The pair list must be rebuilt next (it still holds old indices).
    fn sort_spatially(&mut self) {
        // Where two threads' shares of the particles meet.
        let n = self.particles.len();
        let split = second_half(n, PARTICLE_CHUNK);
        let reach = 2.0 * self.particles.radius_range().1 + self.contacts.skin;
        let order = self.particles.spatial_order_split(split, reach);
        self.particles.permute(&order);
        self.force = order.par_iter().map(|&k| self.force[k]).collect();
        self.torque = order.par_iter().map(|&k| self.torque[k]).collect();
        let mut new_index = vec![None; order.len()];
        for (new, &old) in order.iter().enumerate() {
            new_index[old] = Some(new as u32);
        }
        self.wall_contacts.renumber(&new_index, order.len());
    }

    /// Makes the per-pair results ([`ContactSet::force`], [`ContactSet::normal_force`]) those of
    /// the present state again after pair stages that kept only sums
    /// ([`ContactSet::sums_only`]), for a snapshot of a state that is not stepped on after it
    /// (a fault). They are evaluated anew with no time increment: the springs are not advanced
    /// but are turned into the present contact planes, reference overlaps decay one step more,
    /// and the dashpots see the velocities after the step's second half kick (after a step that
    /// looked ahead, the positions and velocities of the next step's first half kick and drift),
    /// so they differ a little from the forces of the step itself. The per-particle sums, the totals and the
    /// energy ledger are left as they are.
    pub fn refresh_pair_results(&mut self) {
        if !self.contacts.results_stale() {
            return;
        }
        let n = self.particles.len();
        let (mut f, mut t) = (vec![DVec3::ZERO; n], vec![DVec3::ZERO; n]);
        let keep = std::mem::replace(&mut self.contacts.sums_only, false);
        self.contacts.compute_forces_zeroed(
            &self.particles,
            &self.pair_params,
            0.0,
            &mut f,
            &mut t,
        );
        self.contacts.sums_only = keep;
    }

    fn compute_pair_forces(&mut self, dt: f64) {
        // The kick cleared the sums.
        self.last.pairs = self.contacts.compute_forces_zeroed(
            &self.particles,
            &self.pair_params,
            dt,
            &mut self.force,
            &mut self.torque,
        );
        self.energy.friction_j += self.last.pairs.friction_j;
        self.energy.viscous_j += self.last.pairs.viscous_j;
        self.energy.stiffening_j += self.last.pairs.stiffening_j;
        self.energy.release_j += self.last.pairs.reference_j;
    }

    fn gather_forces(&mut self, dt: f64) -> Result<(), DemFault> {
        let n = self.particles.len();
        self.chunk_sums
            .resize(n.div_ceil(PARTICLE_CHUNK), ChunkSums::default());
        let mut laws = [None; MAX_WALLS];
        for (l, w) in laws.iter_mut().zip(&self.walls) {
            *l = Some(ContactLaw::new(&w.params));
        }
        // Velocities (and positions, with the look-ahead's drift) are taken out of the particle
        // set while the stage writes them.
        let mut pos = std::mem::take(&mut self.particles.pos);
        let mut vel = std::mem::take(&mut self.particles.vel);
        let mut omega = std::mem::take(&mut self.particles.omega);
        let look_ahead = self.look_ahead && dt > 0.0;
        let ctx = GatherContext {
            p: &self.particles,
            walls: &self.walls,
            laws: &laws,
            contacts: &self.contacts,
            candidates: &self.wall_candidates,
            finish: Finish {
                gravity: self.solver.gravity,
                alpha: self.solver.local_damping,
                dt,
                look_ahead,
                measure_unbalance: !self.skip_unbalance,
            },
        };
        let chunks: Vec<_> = pos
            .chunks_mut(PARTICLE_CHUNK)
            .zip(self.force.chunks_mut(PARTICLE_CHUNK))
            .zip(self.torque.chunks_mut(PARTICLE_CHUNK))
            .zip(vel.chunks_mut(PARTICLE_CHUNK))
            .zip(omega.chunks_mut(PARTICLE_CHUNK))
            .zip(self.chunk_sums.iter_mut())
            .zip(self.wall_contacts.buffers(n))
            .collect();
        for_each_affine(chunks, |c, ((((((x, f), t), v), om), s), (old, new))| {
            *s = ctx.gather_chunk(c, x, f, t, v, om, old, new);
        });
        self.ahead = look_ahead;
        self.particles.pos = pos;
        self.particles.vel = vel;
        self.particles.omega = omega;
        self.wall_contacts.swap();
        let mut tot = ChunkSums::default();
        for s in &self.chunk_sums {
            for w in 0..MAX_WALLS {
                tot.wall_force[w] += s.wall_force[w];
                tot.wall_stiffness[w] += s.wall_stiffness[w];
                tot.wall_contacts[w] += s.wall_contacts[w];
            }
            tot.wall_moment += s.wall_moment;
            tot.wall_elastic += s.wall_elastic;
            tot.wall_friction += s.wall_friction;
            tot.wall_viscous += s.wall_viscous;
            tot.wall_stiffening += s.wall_stiffening;
            tot.wall_force_sum += s.wall_force_sum;
            tot.local_damping += s.local_damping;
            tot.gravity_power += s.gravity_power;
            tot.net_force_sum += s.net_force_sum;
            tot.bad = tot.bad.or(s.bad);
        }
        self.energy.friction_j += tot.wall_friction;
        self.energy.viscous_j += tot.wall_viscous;
        self.energy.stiffening_j += tot.wall_stiffening;
        self.energy.local_damping_j += tot.local_damping * dt;
        self.energy.gravity_work_j += tot.gravity_power * dt;
        let n_contacts = self.last.pairs.touching + tot.wall_contacts.iter().sum::<usize>();
        let mean_contact =
            (self.last.pairs.force_sum_n + tot.wall_force_sum) / n_contacts.max(1) as f64;
        self.last.wall_force = tot.wall_force;
        self.last.wall_stiffness = tot.wall_stiffness;
        self.last.wall_contacts = tot.wall_contacts;
        self.last.wall_moment = tot.wall_moment;
        self.last.wall_elastic_j = tot.wall_elastic;
        self.last.unbalanced_ratio = if self.skip_unbalance {
            f64::NAN
        } else if mean_contact > 0.0 {
            tot.net_force_sum / n.max(1) as f64 / mean_contact
        } else {
            f64::INFINITY
        };
        match tot.bad {
            Some(i) => Err(DemFault::NonFinite {
                id: self.particles.id[i],
                step: self.step,
            }),
            None => Ok(()),
        }
    }

    /// Raises the inertial mass and moment of inertia of every particle whose two-step index
    /// ([`TwoStep::index`], on its contacts of the last step) exceeds `limit` (in (0, 1]), by
    /// [`stability_factor`], and slows it by the factor's root so that its kinetic energy
    /// stays the same: density scaling per particle, so that one global time step stays
    /// stable where the contacts crowd (a large grain among fragments). Raising a particle
    /// raises its neighbours' dashpots a little, so it repeats (at most 4 passes) until no
    /// particle is above. The true masses, and so gravity and every result, are unchanged.
    /// Call it between steps, not while the particles are ahead ([`World::look_ahead`]).
    /// Returns the particles raised.
    pub fn stabilise_inertia(&mut self, limit: f64) -> usize {
        let laws = self.laws();
        let mut raised = 0;
        for _pass in 0..4 {
            // Each particle on its own: the same factors on any number of threads.
            let found: Vec<(usize, f64, f64)> = (0..self.particles.len())
                .into_par_iter()
                .filter_map(|k| {
                    let two = self.two_step(k);
                    if two.bound(self.contact_links(k, &laws)) <= limit {
                        return None;
                    }
                    let index = two.index(self.contact_links(k, &laws));
                    (index > limit).then(|| (k, index, stability_factor(index, limit)))
                })
                .collect();
            if found.is_empty() {
                break;
            }
            let p = &mut self.particles;
            for &(k, index, factor) in &found {
                p.inertial_mass[k] *= factor;
                p.inertia[k] *= factor;
                let slow = 1.0 / factor.sqrt();
                p.vel[k] *= slow;
                p.omega[k] *= slow;
                let s = &mut self.stability;
                s.raised += 1;
                s.largest_factor = s.largest_factor.max(factor);
                s.largest_index = s.largest_index.max(index);
            }
            raised += found.len();
        }
        raised
    }

    /// The two-step index ([`TwoStep::index`]) of particle `k` on its contacts of the last
    /// step, with the world's time step and local damping.
    pub fn two_step_index(&self, k: usize) -> f64 {
        self.two_step(k).index(self.contact_links(k, &self.laws()))
    }

    /// Particle `k`'s inertia with the world's time step and local damping.
    fn two_step(&self, k: usize) -> TwoStep {
        TwoStep {
            mass: self.particles.inertial_mass[k],
            inertia: self.particles.inertia[k],
            dt: self.solver.dt,
            alpha: self.solver.local_damping,
        }
    }

    /// The force laws of the grain pairs and of each wall, in the walls' order.
    fn laws(&self) -> (ContactLaw, Vec<ContactLaw>) {
        let walls = self.walls.iter().map(|w| ContactLaw::new(&w.params));
        (ContactLaw::new(&self.pair_params), walls.collect())
    }

    /// The touching contacts of particle `k` in the last step, linearised: its pairs in pair
    /// order, then its walls. The arm is the radius: the contact point lies half the overlap
    /// nearer, which the index, a little higher for it, leaves on the safe side.
    fn contact_links<'a>(
        &'a self,
        k: usize,
        (pair_law, wall_laws): &'a (ContactLaw, Vec<ContactLaw>),
    ) -> impl Iterator<Item = ContactLink> + 'a {
        let (p, c) = (&self.particles, &self.contacts);
        let (x, r, m) = (p.pos[k], p.radius[k], p.inertial_mass[k]);
        let pairs = c.pairs_of(k).filter_map(move |(pair, second)| {
            let o = if second { c.i[pair] } else { c.j[pair] } as usize;
            let (r_eff, m_eff) = effective_radius_and_mass(r, p.radius[o], m, p.inertial_mass[o]);
            let st = c.spring[pair].tangential_stiffness;
            Some(ContactLink {
                normal: (p.pos[o] - x).normalize(),
                arm: r,
                contact: pair_law.linearised(st, m_eff, r_eff)?,
            })
        });
        let walls = self.wall_contacts.of(k).iter().filter_map(move |wc| {
            let wall = wc.wall as usize;
            let st = wc.history.tangential_stiffness;
            Some(ContactLink {
                normal: -self.walls[wall].normal_and_distance(x).0,
                arm: r,
                contact: wall_laws[wall].linearised(st, m, r)?,
            })
        });
        pairs.chain(walls)
    }

    /// Kinetic energy (translational and rotational, inertial masses), J.
    pub fn kinetic_energy(&self) -> f64 {
        let p = &self.particles;
        let parts: Vec<f64> = (0..p.len())
            .collect::<Vec<_>>()
            .par_chunks(PARTICLE_CHUNK)
            .map(|idx| {
                idx.iter()
                    .map(|&i| {
                        0.5 * p.inertial_mass[i] * p.vel[i].length_squared()
                            + 0.5 * p.inertia[i] * p.omega[i].length_squared()
                    })
                    .sum::<f64>()
            })
            .collect();
        parts.iter().sum()
    }

    /// Elastic energy stored in all contacts after the last step, J.
    pub fn elastic_energy(&self) -> f64 {
        self.last.pairs.elastic_j + self.last.wall_elastic_j
    }

    /// Energy balance residual: external work − (stored + dissipated), J.
    pub fn energy_residual(&self) -> f64 {
        self.energy
            .residual(self.elastic_energy(), self.kinetic_energy())
    }

    /// Removes the particles with `keep[i] == false` and appends `added` (already sized and
    /// moving); per-particle arrays follow, contact history of surviving pairs is kept by id.
    pub fn replace_particles(&mut self, keep: &[bool], added: &ParticleSet) {
        debug_assert!(
            !self.ahead,
            "particles replaced after a step that looked ahead"
        );
        let (mut f, mut t) = (Vec::new(), Vec::new());
        let mut new_index = Vec::with_capacity(keep.len());
        let mut kept = 0u32;
        for (i, &k) in keep.iter().enumerate() {
            new_index.push(k.then_some(kept));
            if k {
                kept += 1;
                f.push(self.force[i]);
                t.push(self.torque[i]);
            }
        }
        self.particles.retain(keep);
        let p = &mut self.particles;
        for a in 0..added.len() {
            p.id.push(added.id[a]);
            p.pos.push(added.pos[a]);
            p.vel.push(added.vel[a]);
            p.omega.push(added.omega[a]);
            p.radius.push(added.radius[a]);
            p.mass.push(added.mass[a]);
            p.inertial_mass.push(added.inertial_mass[a]);
            p.inertia.push(added.inertia[a]);
            p.generation.push(added.generation[a]);
            f.push(DVec3::ZERO);
            t.push(DVec3::ZERO);
        }
        p.next_id = p.next_id.max(added.next_id);
        self.wall_contacts.renumber(&new_index, p.len());
        self.force = f;
        self.torque = t;
        // Force a rebuild: indices changed.
        self.contacts.invalidate();
        self.update_neighbours();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn busy_workers_run_the_job_and_stop_after_it_even_when_it_panics() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("pool");
        let sum = pool.install(|| {
            with_busy_workers(|| {
                // Many parallel passes, as steps make: each one's halves are taken up.
                (0..200)
                    .map(|_| (0..10_000u64).into_par_iter().sum::<u64>())
                    .sum::<u64>()
            })
        });
        assert_eq!(sum, 200 * (10_000 * 9_999 / 2));
        // Outside any pool, on the global one.
        assert_eq!(with_busy_workers(|| 7), 7);
        let panicked = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            pool.install(|| with_busy_workers(|| -> u32 { panic!("job failed") }))
        }));
        assert!(panicked.is_err(), "the panic reaches the caller");
        // The pool is free again: its waiting worker stopped.
        assert_eq!(
            pool.install(|| (0..100u32).into_par_iter().sum::<u32>()),
            4950
        );
    }
}
