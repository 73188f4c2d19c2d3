//! Particle–particle contacts: the Verlet pair list, its per-pair history and results, and the
//! pair force stage. History is keyed by the particles' stable ids, so it survives list
//! rebuilds, reordering, and the removal and insertion of particles.

pub mod detection;
mod lanes;
pub mod law;

use crate::dem::materials::ContactModel;
use crate::dem::materials::PairParameters;
use crate::dem::parallel::{for_each_affine, for_each_owned_in, share_bounds};
use crate::dem::particles::{ParticleHandle, ParticleSet};
use crate::dem::step::PARTICLE_CHUNK;
use crate::math::DVec3;
use lanes::Chunk;
pub use lanes::{check_kernel_choice, kernel, kernel_is_avx512};
use law::{ContactForce, ContactHistory, ContactKinematics, ContactLaw};
use rayon::prelude::*;

/// Most pairs in a parallel work unit of the force stage (the list is also cut at its middle
/// pair); fixed so sums never depend on threads.
pub const PAIR_CHUNK: usize = 2048;

/// The results of the chunk of pairs a thread evaluates and sums at once that need not be
/// kept: torques (two per pair), and forces and normal forces when the stage keeps only sums;
/// and the chunk's index of its reference overlaps ([`lanes::index_references`]).
struct Scratch {
    torque: Vec<DVec3>,
    force: Vec<DVec3>,
    normal_force: Vec<f64>,
    slots: Vec<u16>,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch {
        torque: vec![DVec3::ZERO; 2 * PAIR_CHUNK],
        force: vec![DVec3::ZERO; PAIR_CHUNK],
        normal_force: vec![0.0; PAIR_CHUNK],
        slots: vec![0; PAIR_CHUNK],
    });
}

/// Bytes the pair stage reads and writes per candidate pair, step after step: its two particle
/// indices, spring, force and normal force (72 bytes).
const PAIR_BYTES: usize =
    2 * size_of::<u32>() + size_of::<Spring>() + size_of::<DVec3>() + size_of::<f64>();
/// Pair lists larger than this are taken as out of the cache: the pair stage prefetches the
/// data and sums of each pair's second particle. Smaller lists stay in the cache from step to
/// step, and there the prefetches only cost instructions (docs/performance.md).
const PREFETCH_MIN_BYTES: usize = 8 << 20;

/// Asks the core to fetch `v[k]`'s cache line into the first-level cache (a hint: never
/// faults, does nothing where there is no such instruction or `k` is past the end).
#[inline(always)]
pub(crate) fn prefetch<T>(v: &[T], k: usize) {
    prefetch_at(v.as_ptr(), k);
}

/// [`prefetch`] of the `k`-th element after `at`.
#[inline(always)]
fn prefetch_at<T>(at: *const T, k: usize) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch reads nothing the program sees and never faults, whatever the address.
    unsafe {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_T0>(at.wrapping_add(k).cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (at, k);
}

/// The per-particle sums of pair forces (N) and torques (N m) that the pair stage's threads add
/// to as they go, each particle's by one thread only: that of the share of the pair chunks
/// holding all its pairs ([`ContactSet::boundary`] marks the particles with pairs in two
/// shares, which no thread adds to).
pub(super) struct Sums {
    force: *mut DVec3,
    torque: *mut DVec3,
    len: usize,
}

// SAFETY: the threads write through `Sums` only to distinct particles (see `Sums::add`).
unsafe impl Sync for Sums {}

impl Sums {
    /// Sums over `force` and `torque` (one entry per particle each).
    fn new(force: &mut [DVec3], torque: &mut [DVec3]) -> Self {
        assert_eq!(
            force.len(),
            torque.len(),
            "one force and torque per particle"
        );
        Sums {
            force: force.as_mut_ptr(),
            torque: torque.as_mut_ptr(),
            len: force.len(),
        }
    }

    /// Adds `f` and `t` to particle `k`'s sums.
    ///
    /// # Safety
    /// `k` must be below the particle count, and no other thread may read or write particle
    /// `k`'s sums while this runs.
    #[inline(always)]
    unsafe fn add(&self, k: usize, f: DVec3, t: DVec3) {
        debug_assert!(k < self.len, "particle {k} of {}", self.len);
        // SAFETY: the caller's contract.
        unsafe {
            *self.force.add(k) += f;
            *self.torque.add(k) += t;
        }
    }

    /// Fetches particle `k`'s sums into the cache (a hint).
    #[inline(always)]
    pub(super) fn prefetch(&self, k: usize) {
        prefetch_at(self.force, k);
        prefetch_at(self.torque, k);
    }
}

/// How the pair stage runs its chunks: [`for_each_owned_in`]'s contract, over the shares of
/// `threads()` threads.
trait Runner: Sync {
    /// The number of shares.
    fn threads(&self) -> usize;
    /// Runs `f(k, item, owned)` for every item, in the shares `bounds`, as
    /// [`for_each_owned_in`] does.
    fn run<T: Send>(&self, items: Vec<T>, bounds: &[usize], f: impl Fn(usize, T, bool) + Sync);
}

/// The threads of the current rayon pool.
struct Pool;

impl Runner for Pool {
    fn threads(&self) -> usize {
        rayon::current_num_threads()
    }
    fn run<T: Send>(&self, items: Vec<T>, bounds: &[usize], f: impl Fn(usize, T, bool) + Sync) {
        for_each_owned_in(items, bounds, f);
    }
}

/// Bit `k` of a bit set held as 64-bit words.
#[inline(always)]
fn is_set(bits: &[u64], k: usize) -> bool {
    bits[k / 64] >> (k % 64) & 1 == 1
}

/// Adds the results of the overlapping pairs of a chunk (`near`: one bit per pair, as
/// [`lanes::Chunk::held`]; the chunk's first pair is pair `base` of the list) to the sums of
/// their particles, in pair order: `f` to `i`'s, `−f` to `j`'s, and the torques at `2k` and
/// `2k + 1`. A side whose particle is a `boundary` one is not summed but put in `out`, the
/// outbox of the chunk's share. The pairs apart add nothing: their force and torques are `+0`,
/// and a sum started at `+0` never becomes `−0`, so adding them would leave every sum's bits as
/// they are.
///
/// # Safety
/// Every particle of these pairs must have an entry in `sums`, and every one that is not a
/// `boundary` one must be this thread's alone; no other thread may write to `out` meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn scatter(
    base: usize,
    i: &[u32],
    j: &[u32],
    near: &[u8],
    force: &[DVec3],
    torque: &[DVec3],
    boundary: &[u64],
    sums: &Sums,
    out: &Outbox,
) {
    // SAFETY: the caller's contract. With one thread there are no boundary particles, and
    // then a build without their tests runs.
    unsafe {
        if boundary.is_empty() {
            scatter_with::<false>(base, i, j, near, force, torque, boundary, sums, out)
        } else {
            scatter_with::<true>(base, i, j, near, force, torque, boundary, sums, out)
        }
    }
}

/// [`scatter`], testing for boundary particles where `BOUNDARY`.
///
/// # Safety
/// As [`scatter`]; without `BOUNDARY`, `boundary` must be empty (no particle is one).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn scatter_with<const BOUNDARY: bool>(
    base: usize,
    i: &[u32],
    j: &[u32],
    near: &[u8],
    force: &[DVec3],
    torque: &[DVec3],
    boundary: &[u64],
    sums: &Sums,
    out: &Outbox,
) {
    let n = i.len();
    assert!(
        j.len() == n && force.len() == n && torque.len() == 2 * n && near.len() == n.div_ceil(8),
        "one entry per pair of the chunk"
    );
    for (q, bytes) in near.chunks(8).enumerate() {
        let mut word = bytes
            .iter()
            .enumerate()
            .fold(0u64, |w, (b, &v)| w | (v as u64) << (8 * b));
        while word != 0 {
            let k = 64 * q + word.trailing_zeros() as usize;
            word &= word - 1;
            if k >= n {
                break;
            }
            let (a, b) = (i[k] as usize, j[k] as usize);
            let f = force[k];
            for (side, particle, fs) in [(2 * k, a, f), (2 * k + 1, b, -f)] {
                if BOUNDARY && is_set(boundary, particle) {
                    // SAFETY: the caller's contract.
                    unsafe { out.put(base + k, particle, side % 2 == 1, fs, torque[side]) };
                } else {
                    // SAFETY: a particle of the list, so it has sums, and not a boundary one,
                    // so this thread's alone (the caller's contract).
                    unsafe { sums.add(particle, fs, torque[side]) };
                }
            }
        }
    }
}

/// Where the pair stage puts the results of the pairs of the boundary particles that lie in
/// one share of the pair chunks, for the gather to sum: one entry per side of such a pair
/// (the force on the particle, N, and its torque, N m), grouped by particle and in pair order
/// within it, so that the gather reads a particle's entries in one run and the other core's
/// in a few cache lines, where reading them among all the pairs' results took a line or more
/// per pair. Apart pairs' entries stay `+0`.
struct Outbox<'a> {
    entries: *mut [DVec3; 2],
    len: usize,
    /// Per boundary particle (by rank in [`ContactSet::boundary_list`]): where its entries
    /// start, less the number of its pairs in the shares before (wrapping), so that adding a
    /// pair's place in the particle's pair-order list gives the pair's entry.
    slot_base: &'a [u32],
    rank: &'a [u32],
    first_start: &'a [u32],
    second_start: &'a [u32],
    second: &'a [u32],
}

// SAFETY: an outbox is written by one thread at a time (the contract of `put`).
unsafe impl Sync for Outbox<'_> {}

impl Outbox<'_> {
    /// Clears every entry to `+0`.
    ///
    /// # Safety
    /// As [`Outbox::put`].
    unsafe fn clear(&self) {
        // SAFETY: `entries` holds `len` entries; the caller's contract for exclusive access.
        unsafe { std::slice::from_raw_parts_mut(self.entries, self.len) }.fill([DVec3::ZERO; 2]);
    }

    /// Puts the result of pair `pair`'s side on `particle` (a boundary one; the pair's second
    /// particle where `is_j`): the force on it, N, and its torque, N m.
    ///
    /// # Safety
    /// No other thread may read or write this outbox meanwhile.
    #[inline(always)]
    unsafe fn put(&self, pair: usize, particle: usize, is_j: bool, f: DVec3, t: DVec3) {
        let (a, b) = (
            self.second_start[particle] as usize,
            self.second_start[particle + 1] as usize,
        );
        // Its place among its pairs: those where it is `j` come first.
        let place = if is_j {
            self.second[a..b]
                .iter()
                .position(|&q| q as usize == pair)
                .expect("a pair of the particle")
        } else {
            (b - a) + pair - self.first_start[particle] as usize
        };
        let slot = self.slot_base[self.rank[particle] as usize].wrapping_add(place as u32) as usize;
        assert!(slot < self.len, "entry {slot} of an outbox of {}", self.len);
        // SAFETY: in bounds (checked above); the caller's contract for exclusive access.
        unsafe { *self.entries.add(slot) = [f, t] };
    }
}

/// Sums over the pairs of one step (elastic energy is a state, dissipations are increments).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PairTotals {
    /// Elastic energy stored in particle–particle contacts, J.
    pub elastic_j: f64,
    /// Friction (sliding and rolling) dissipation in this step, J.
    pub friction_j: f64,
    /// Viscous dissipation in this step, J.
    pub viscous_j: f64,
    /// Work of the tangential stiffness change in this step, J (see `ContactForce::stiffening_work`).
    pub stiffening_j: f64,
    /// Energy released by decaying reference overlaps in this step, J.
    pub reference_j: f64,
    /// Sum of contact force magnitudes, N.
    pub force_sum_n: f64,
    /// Force-carrying pairs, not counting those whose reference overlap is still decaying.
    pub touching: usize,
}

impl PairTotals {
    fn add(&mut self, o: &PairTotals) {
        self.elastic_j += o.elastic_j;
        self.friction_j += o.friction_j;
        self.viscous_j += o.viscous_j;
        self.stiffening_j += o.stiffening_j;
        self.reference_j += o.reference_j;
        self.force_sum_n += o.force_sum_n;
        self.touching += o.touching;
    }
}

/// The tangential spring of a pair contact: what every contact remembers (32 bytes, read and
/// written by every pair every step; the rarer parts of [`ContactHistory`] live elsewhere).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[repr(C)] // the vector loads of the pair stage read it as four `f64` in this order
pub struct Spring {
    /// Tangential spring displacement, m.
    pub shear: DVec3,
    /// Tangential stiffness of the previous step, N/m.
    pub tangential_stiffness: f64,
}

/// The decaying reference overlap of one pair (see [`ContactHistory::delta_ref`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Reference {
    /// Pair index.
    pub pair: u32,
    /// Reference overlap, m.
    pub delta_ref: f64,
    /// Decrease of `delta_ref` per step, m.
    pub delta_ref_step: f64,
    /// Largest elastic force the release may build, N (0 = none).
    pub force_cap_n: f64,
}

impl Reference {
    /// True while it still holds an overlap (or a pending decay).
    fn active(&self) -> bool {
        self.delta_ref != 0.0 || self.delta_ref_step != 0.0
    }
}

/// The particles' indices by their stable ids.
enum IdIndex {
    /// Indexed by id (`u32::MAX` where no particle has it): ids are handed out in sequence,
    /// so they fill a compact range.
    Dense(Vec<u32>),
    /// `(id, index)` sorted by id, for ids too sparse to index.
    Sorted(Vec<(ParticleHandle, u32)>),
}

impl IdIndex {
    fn new(ids: &[ParticleHandle]) -> Self {
        let max = ids.iter().copied().max().unwrap_or(0);
        if max < 4 * ids.len() as u64 + 65_536 {
            let mut index = vec![u32::MAX; max as usize + 1];
            for (k, &id) in ids.iter().enumerate() {
                index[id as usize] = k as u32;
            }
            IdIndex::Dense(index)
        } else {
            let mut index: Vec<_> = ids.iter().zip(0..).map(|(&id, k)| (id, k)).collect();
            index.par_sort_unstable();
            IdIndex::Sorted(index)
        }
    }

    /// The index of the particle with this id, if any.
    fn get(&self, id: ParticleHandle) -> Option<u32> {
        match self {
            IdIndex::Dense(index) => index.get(id as usize).copied().filter(|&k| k != u32::MAX),
            IdIndex::Sorted(index) => index
                .binary_search_by_key(&id, |e| e.0)
                .ok()
                .map(|k| index[k].1),
        }
    }
}

/// The full history of a pair from its parts (`rolling` empty when off, `reference` if any).
#[inline]
fn assemble(
    spring: &Spring,
    rolling: Option<&DVec3>,
    reference: Option<&Reference>,
) -> ContactHistory {
    let r = reference.copied().unwrap_or_default();
    ContactHistory {
        shear: spring.shear,
        rolling: rolling.copied().unwrap_or(DVec3::ZERO),
        delta_ref: r.delta_ref,
        delta_ref_step: r.delta_ref_step,
        force_cap_n: r.force_cap_n,
        tangential_stiffness: spring.tangential_stiffness,
    }
}

/// A pair's tangential spring and rolling spring for its two particles in the order given
/// (`swap`: the other way round). Both are the first particle's relative to the second (its
/// slip, its relative rotation), so a pair whose particles change places in the order, as a
/// spatial sort may make them, turns them around.
fn turned(spring: Spring, rolling: DVec3, swap: bool) -> (Spring, DVec3) {
    if swap {
        let shear = -spring.shear;
        (Spring { shear, ..spring }, -rolling)
    } else {
        (spring, rolling)
    }
}

/// The Verlet list of candidate pairs and everything stored per pair (struct of arrays).
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct ContactSet {
    /// First particle index of each pair (`i < j`).
    pub i: Vec<u32>,
    /// Second particle index of each pair.
    pub j: Vec<u32>,
    /// Tangential spring of each pair: the history every contact has.
    pub spring: Vec<Spring>,
    /// Rolling-resistance spring torque of each pair, N m; empty while rolling resistance is
    /// off (it is allocated at the first step with it on).
    pub rolling: Vec<DVec3>,
    /// Decaying reference overlaps (fragments born overlapping), by pair: few pairs have one.
    pub references: Vec<Reference>,
    /// Force on particle `i` from `j` in the last step, N.
    pub force: Vec<DVec3>,
    /// Torques of each pair, N m, on `i` at `2p` and on `j` at `2p + 1`, for the chunks that a
    /// thread took from another's share, which are summed after the stage. The other torques
    /// go straight into the particles' sums or the outboxes, and their entries here are stale.
    #[serde(skip)]
    torque: Vec<DVec3>,
    /// Normal force magnitude in the last step, N (0 when not touching).
    pub normal_force: Vec<f64>,
    /// Per particle `k`: the pairs `first_start[k]..first_start[k + 1]` are those with
    /// `i == k` (the list is sorted by `(i, j)`; length N+1).
    first_start: Vec<u32>,
    /// Per particle: start of its entries in `second` (CSR, length N+1).
    second_start: Vec<u32>,
    /// Per particle, the pairs where it is `j`, in pair order. As `i < j`, they all come before
    /// its pairs as `i` in pair order.
    second: Vec<u32>,
    /// The pair count, once the index (`first_start`, `second_start`, `second`) is known to
    /// match `i` and `j`: set by a rebuild, or by a check at the first pair stage of a list read
    /// from a checkpoint (`None` until then). The gather reads the pair results of `second`'s
    /// entries without bounds checks.
    #[serde(skip)]
    index_checked: Option<usize>,
    /// Positions at the last rebuild, m.
    pub reference_pos: Vec<DVec3>,
    /// Verlet skin, m.
    pub skin: f64,
    /// Number of rebuilds so far.
    pub rebuilds: u64,
    /// Histories to give to pairs (keyed by the two ids, smaller first; their springs are the
    /// smaller id's relative to the larger's) at the next rebuild: the reference overlaps of
    /// newborn fragments.
    pub seeded: Vec<((ParticleHandle, ParticleHandle), ContactHistory)>,
    /// Part of the skin reserved for radius growth (m): the displacement criterion uses the
    /// rest, so a caller that grows radii by at most `growth_allowance / 2` between forced
    /// rebuilds misses no pair.
    pub growth_allowance: f64,
    /// When set, the pair stages keep only the per-particle sums: [`ContactSet::force`] and
    /// [`ContactSet::normal_force`] are left stale (past them the readers of per-pair
    /// results, such as stress and contact output, must run a stage with it unset first).
    /// Out of the cache their stores cost a tenth of the stage. Off by default; the bench sets
    /// it, and an oedometer stage sets it on every step but those of its checks.
    #[serde(skip)]
    pub sums_only: bool,
    /// A stage ran with [`ContactSet::sums_only`] since the per-pair results were last all
    /// stored: the next stage that stores them clears them first (the pairs that parted
    /// meanwhile must read zero).
    #[serde(skip)]
    results_stale: bool,
    totals: Vec<PairTotals>,
    /// Where each chunk of pairs of the pair stage begins, and one past the last pair
    /// ([`chunk_starts`], which depends on the pair count alone; made again with the list, so
    /// not saved).
    #[serde(skip)]
    chunk_start: Vec<u32>,
    /// [`lanes::Chunk::held`]'s bits, all pairs: set at a rebuild, then the overlapping pairs
    /// of the last stage (derived, so not saved: a list read from a checkpoint starts all set).
    #[serde(skip)]
    held: Vec<u8>,
    /// One bit per particle: its pairs lie in the shares of two threads (see
    /// [`crate::dem::parallel::share_bounds`] over the pair chunks), so the pair stage does not
    /// add them up as it goes; the gather sums them from the stored results instead. None with
    /// one thread.
    #[serde(skip)]
    boundary: Vec<u64>,
    /// The boundary particles, in order.
    #[serde(skip)]
    boundary_list: Vec<u32>,
    /// Per particle, its rank in `boundary_list` (0 for the others).
    #[serde(skip)]
    boundary_rank: Vec<u32>,
    /// Per share of the pair chunks, the [`Outbox`] entries of the pairs of its boundary
    /// particles that lie in the share.
    #[serde(skip)]
    outbox: Vec<Vec<[DVec3; 2]>>,
    /// Per share, where each boundary particle's entries start in its outbox, by rank, and
    /// one past the last.
    #[serde(skip)]
    outbox_start: Vec<Vec<u32>>,
    /// Per share, [`Outbox::slot_base`].
    #[serde(skip)]
    slot_base: Vec<Vec<u32>>,
    /// The thread count, rebuild and particle count that `boundary` was made for.
    #[serde(skip)]
    boundary_for: Option<(usize, u64, usize)>,
    /// The particles that had moved more than [`ContactSet::displacement_limit`] since the
    /// last rebuild at the last [`ContactSet::needs_rebuild`], in order.
    #[serde(skip)]
    moved_far: Vec<u32>,
    /// Per chunk of [`PARTICLE_CHUNK`] particles, how many of `moved_far` it holds (scratch).
    #[serde(skip)]
    moved_count: Vec<u32>,
    /// Tests of particles past the displacement limit since the last rebuild (see
    /// [`far_tests_limit`]).
    far_tests: u64,
    /// The grid of the positions of the last rebuild (derived, so not saved: made again at
    /// the first test after a checkpoint is read).
    #[serde(skip)]
    near_grid: Option<detection::Grid>,
}

impl ContactSet {
    /// An empty list with the given skin (m).
    pub fn new(skin: f64) -> Self {
        ContactSet {
            skin,
            ..Default::default()
        }
    }

    /// True when the list may miss a pair, and must be rebuilt: the particle count changed,
    /// or a particle that has moved more than [`ContactSet::displacement_limit`] since the
    /// last rebuild is within [`ContactSet::growth_allowance`] of one it has no pair with,
    /// or testing such particles one by one has cost about as much as a rebuild
    /// ([`far_tests_limit`]).
    ///
    /// Every pair that the list lacks was at least `r_i + r_j + skin` apart at the rebuild,
    /// so while both particles stay within the limit it is still `growth_allowance` apart.
    /// The few that move further, such as grains flying off a free surface, are tested
    /// against their neighbours where they are now instead ([`detection::Grid::visit_near`]
    /// over the positions of the rebuild), so that a few fast grains no longer rebuild the
    /// list of a million. Their pairs with walls are the caller's to test
    /// ([`ContactSet::moved_far`]). The answer depends on the state alone, not on threads.
    pub fn needs_rebuild(&mut self, particles: &ParticleSet) -> bool {
        let pos = &particles.pos;
        self.moved_far.clear();
        if self.reference_pos.len() != pos.len() {
            return true;
        }
        let lim = self.displacement_limit().powi(2);
        // Counted in the chunks of the integration, on the threads that just moved them.
        self.moved_count
            .resize(pos.len().div_ceil(PARTICLE_CHUNK), 0);
        let chunks: Vec<_> = pos
            .chunks(PARTICLE_CHUNK)
            .zip(self.reference_pos.chunks(PARTICLE_CHUNK))
            .zip(&mut self.moved_count)
            .collect();
        for_each_affine(chunks, |_, ((now, then), count)| {
            *count = now
                .iter()
                .zip(then)
                .filter(|(a, b)| (**a - **b).length_squared() > lim)
                .count() as u32;
        });
        let moved: u64 = self.moved_count.iter().map(|&c| c as u64).sum();
        if moved == 0 {
            return false;
        }
        self.far_tests += moved;
        if self.far_tests > far_tests_limit(pos.len()) {
            return true;
        }
        for (c, _) in self.moved_count.iter().enumerate().filter(|e| *e.1 > 0) {
            let first = c * PARTICLE_CHUNK;
            let end = (first + PARTICLE_CHUNK).min(pos.len());
            self.moved_far.extend(
                (first..end)
                    .filter(|&k| (pos[k] - self.reference_pos[k]).length_squared() > lim)
                    .map(|k| k as u32),
            );
        }
        if self.misses_a_pair(particles) {
            self.moved_far.clear();
            return true;
        }
        false
    }

    /// The particles past the displacement limit at the last [`ContactSet::needs_rebuild`],
    /// in order, when it kept the list (empty after a rebuild).
    pub fn moved_far(&self) -> &[u32] {
        &self.moved_far
    }

    /// True when a particle of `moved_far` is within the growth allowance of another one
    /// that it has no pair with.
    fn misses_a_pair(&mut self, particles: &ParticleSet) -> bool {
        let (pos, radius) = (&particles.pos, &particles.radius);
        let margin = self.growth_allowance;
        let close = |a: usize, b: usize| {
            let cut = radius[a] + radius[b] + margin;
            (pos[a] - pos[b]).length_squared() < cut * cut
        };
        let (first_start, j) = (&self.first_start, &self.j);
        let listed = |a: u32, b: u32| {
            let (a, b) = (a.min(b) as usize, a.max(b));
            let run = first_start
                .get(a..a + 2)
                .map_or(0..0, |r| r[0] as usize..r[1] as usize);
            j.get(run).is_some_and(|run| run.binary_search(&b).is_ok())
        };
        // A partner within the limit is within it of where it was at the rebuild, and has
        // grown by at most half the allowance since.
        let reach = self.displacement_limit() + 2.0 * margin;
        let reference = &self.reference_pos;
        let grid = self
            .near_grid
            .get_or_insert_with(|| detection::Grid::new(reference, radius, self.skin).into_index());
        for &f in &self.moved_far {
            let (x, r) = (pos[f as usize], radius[f as usize]);
            let mut missed = false;
            grid.visit_near(x, r, reach, reference, radius, |b| {
                missed |= b != f && close(f as usize, b as usize) && !listed(f, b);
            });
            if missed {
                return true;
            }
        }
        // Two that both moved far, found along x.
        let mut by_x = std::mem::take(&mut self.moved_far);
        by_x.sort_by(|&a, &b| pos[a as usize].x.total_cmp(&pos[b as usize].x));
        let r_max = by_x.iter().map(|&k| radius[k as usize]).fold(0.0, f64::max);
        let missed = by_x.iter().enumerate().any(|(e, &a)| {
            let x = pos[a as usize].x;
            let reach = radius[a as usize] + r_max + margin;
            by_x[e + 1..]
                .iter()
                .take_while(|&&b| pos[b as usize].x - x < reach)
                .any(|&b| close(a as usize, b as usize) && !listed(a, b))
        });
        by_x.sort_unstable();
        self.moved_far = by_x;
        missed
    }

    /// How far a particle may move from its position at the last rebuild before the list must
    /// be rebuilt, m: half the skin left after the growth allowance.
    pub fn displacement_limit(&self) -> f64 {
        0.5 * (self.skin - self.growth_allowance)
    }

    /// Rebuilds the pair list from the current positions, carrying over the history of every
    /// pair that survives (matched by the particles' stable ids).
    pub fn rebuild(&mut self, particles: &ParticleSet, old_ids: &[ParticleHandle]) {
        // Old histories worth keeping, keyed by the two particles' new indices, smaller first:
        // the tangential springs of every live contact, compacted in place into the old list's
        // first entries (`self.i`, `self.j`, `self.spring`: a rebuild allocates no list of
        // them), and, apart, the full histories of the few with a rolling spring or a
        // reference overlap.
        self.near_grid = None;
        let index = IdIndex::new(&particles.id);
        let new_of: Vec<u32> = old_ids
            .par_iter()
            .map(|&id| index.get(id).unwrap_or(u32::MAX))
            .collect();
        let with_rolling = !self.rolling.is_empty();
        let mut extras: Vec<((u32, u32), ContactHistory)> = Vec::new();
        let (mut kept, mut r) = (0, 0);
        for k in 0..self.len() {
            while r < self.references.len() && (self.references[r].pair as usize) < k {
                r += 1;
            }
            let reference = self.references.get(r).filter(|e| e.pair as usize == k);
            let rolling = self.rolling.get(k).copied().unwrap_or(DVec3::ZERO);
            let special = rolling != DVec3::ZERO || reference.is_some_and(Reference::active);
            let (a, b) = (new_of[self.i[k] as usize], new_of[self.j[k] as usize]);
            // At rest (a default history), or one of the two particles is gone.
            if (!special && self.spring[k] == Spring::default()) || a == u32::MAX || b == u32::MAX {
                continue;
            }
            let key = (a.min(b), a.max(b));
            let (spring, rolling) = turned(self.spring[k], rolling, a > b);
            if special {
                extras.push((key, assemble(&spring, Some(&rolling), reference)));
            }
            (self.i[kept], self.j[kept], self.spring[kept]) = (key.0, key.1, spring);
            kept += 1;
        }
        drop(new_of);
        let (mut kept_i, mut kept_j, mut kept_spring) = (
            std::mem::take(&mut self.i),
            std::mem::take(&mut self.j),
            std::mem::take(&mut self.spring),
        );
        for v in [&mut kept_i, &mut kept_j] {
            v.truncate(kept);
        }
        kept_spring.truncate(kept);
        for ((ia, ib), mut h) in std::mem::take(&mut self.seeded) {
            let (Some(a), Some(b)) = (index.get(ia), index.get(ib)) else {
                continue;
            };
            let key = (a.min(b), a.max(b));
            let spring = Spring {
                shear: h.shear,
                tangential_stiffness: h.tangential_stiffness,
            };
            let (spring, rolling) = turned(spring, h.rolling, a > b);
            (h.shear, h.rolling) = (spring.shear, rolling);
            kept_i.push(key.0);
            kept_j.push(key.1);
            kept_spring.push(spring);
            extras.push((key, h));
        }
        drop(index);
        // Shrunk in place: the system remaps large blocks rather than copying them.
        kept_i.shrink_to_fit();
        kept_j.shrink_to_fit();
        kept_spring.shrink_to_fit();
        // Free the old list before the new one is built: it would double the peak memory.
        for v in [
            &mut self.first_start,
            &mut self.second_start,
            &mut self.second,
        ] {
            *v = Vec::new();
        }
        self.rolling = Vec::new();
        self.references = Vec::new();
        self.force = Vec::new();
        self.torque = Vec::new();
        self.normal_force = Vec::new();

        let grid = detection::Grid::new(&particles.pos, &particles.radius, self.skin);
        let pairs = grid.pairs();
        let grid = grid.into_index();
        debug_assert!(pairs.is_sorted(), "the index needs pairs sorted by (i, j)");
        self.i = pairs.par_iter().map(|p| p.0).collect();
        self.j = pairs.par_iter().map(|p| p.1).collect();
        let np = pairs.len();
        drop(pairs);
        (self.first_start, self.second_start, self.second) =
            pair_index(&self.i, &self.j, particles.len());
        // The position of pair `(a, b)`, `a < b`, in the new list: in `a`'s run of pairs as
        // first particle, whose second particles are sorted.
        let (first_start, j) = (&self.first_start, &self.j);
        let position = |(a, b): (u32, u32)| -> Option<usize> {
            let run = first_start[a as usize] as usize..first_start[a as usize + 1] as usize;
            let at = j[run.clone()].binary_search(&b).ok()?;
            Some(run.start + at)
        };
        // Each surviving pair takes its old spring (a new contact starts at rest). The first
        // entry of a pair wins, so the entries are written last to first; they come in the old
        // list's order, which the spatial sort keeps nearly as it was, so the writes run
        // through the new list nearly in order.
        // The searches in parallel (the two index lists then go, so the peak memory does not
        // grow), the writes in order.
        let at: Vec<u32> = kept_i
            .par_iter()
            .zip(&kept_j)
            .map(|(&a, &b)| position((a, b)).map_or(u32::MAX, |p| p as u32))
            .collect();
        drop((kept_i, kept_j));
        self.spring = vec![Spring::default(); np];
        for (&p, &spring) in at.iter().zip(&kept_spring).rev() {
            if p != u32::MAX {
                self.spring[p as usize] = spring;
            }
        }
        drop((at, kept_spring));
        // The stable sort keeps the first entry of each pair first.
        let mut found: Vec<(usize, ContactHistory)> = extras
            .iter()
            .filter_map(|&(key, h)| Some((position(key)?, h)))
            .collect();
        drop(extras);
        found.sort_by_key(|e| e.0);
        found.dedup_by_key(|e| e.0);
        if with_rolling {
            self.rolling = vec![DVec3::ZERO; np];
            for &(p, h) in &found {
                self.rolling[p] = h.rolling;
            }
        }
        self.references = found
            .iter()
            .filter_map(|&(p, h)| {
                let r = Reference {
                    pair: p as u32,
                    delta_ref: h.delta_ref,
                    delta_ref_step: h.delta_ref_step,
                    force_cap_n: h.force_cap_n,
                };
                r.active().then_some(r)
            })
            .collect();
        self.force = vec![DVec3::ZERO; np];
        // Zeroed by the system, page by page as they are first written: with one thread
        // none are, with more only those of boundary particles and taken chunks.
        self.torque = bytemuck::zeroed_vec(2 * np);
        self.normal_force = vec![0.0; np];
        self.results_stale = false;

        self.index_checked = Some(np);
        self.reference_pos = particles.pos.clone();
        self.near_grid = Some(grid);
        self.far_tests = 0;
        self.moved_far.clear();
        self.make_chunks();
        self.held = vec![u8::MAX; np.div_ceil(8)];
        self.rebuilds += 1;
    }

    /// Makes the next [`ContactSet::needs_rebuild`] answer yes.
    pub fn invalidate(&mut self) {
        self.reference_pos.clear();
        self.near_grid = None;
    }

    /// Marks the particles whose pairs lie in more than one thread's share of the pair chunks,
    /// for `threads` threads (see [`ContactSet::boundary`]).
    fn mark_boundary(&mut self, n: usize, threads: usize) {
        self.boundary_list.clear();
        let bounds = self.pair_shares(threads);
        let share = |pair: u32| bounds[1..].partition_point(|&e| e <= pair as usize);
        if threads > 1 && !self.is_empty() {
            for k in 0..n {
                let (s0, s1) = (
                    self.second_start[k] as usize,
                    self.second_start[k + 1] as usize,
                );
                let (f0, f1) = (self.first_start[k], self.first_start[k + 1]);
                // Its first and last pair: the pairs where it is `j` come first.
                let first = if s0 < s1 {
                    Some(self.second[s0])
                } else {
                    (f0 < f1).then_some(f0)
                };
                let last = if f0 < f1 {
                    Some(f1 - 1)
                } else {
                    (s0 < s1).then(|| self.second[s1 - 1])
                };
                if let (Some(a), Some(b)) = (first, last)
                    && share(a) != share(b)
                {
                    self.boundary_list.push(k as u32);
                }
            }
        }
        // Empty where no particle is one: the pair stage then takes a build without the tests.
        self.boundary = Vec::new();
        self.boundary_rank = Vec::new();
        if !self.boundary_list.is_empty() {
            self.boundary = vec![0; n.div_ceil(64)];
            self.boundary_rank = vec![0; n];
            for (r, &k) in self.boundary_list.iter().enumerate() {
                self.boundary[k as usize / 64] |= 1 << (k % 64);
                self.boundary_rank[k as usize] = r as u32;
            }
        }
        // Each boundary particle's entries in each share's outbox: its pairs in pair order
        // (those as `j`, then those as `i`) fall into the shares in share order.
        let shares = threads.max(1);
        self.outbox_start = vec![vec![0u32]; shares];
        self.slot_base = vec![Vec::with_capacity(self.boundary_list.len()); shares];
        let mut count = vec![0u32; shares];
        for &k in &self.boundary_list {
            let k = k as usize;
            count.fill(0);
            let (s0, s1) = (
                self.second_start[k] as usize,
                self.second_start[k + 1] as usize,
            );
            let as_i = self.first_start[k]..self.first_start[k + 1];
            for pair in self.second[s0..s1].iter().copied().chain(as_i) {
                count[share(pair)] += 1;
            }
            let mut before = 0u32;
            for ((starts, bases), c) in self
                .outbox_start
                .iter_mut()
                .zip(&mut self.slot_base)
                .zip(&count)
            {
                let start = *starts.last().expect("starts at 0");
                bases.push(start.wrapping_sub(before));
                starts.push(start + *c);
                before += *c;
            }
        }
        self.outbox = self
            .outbox_start
            .iter()
            .map(|st| vec![[DVec3::ZERO; 2]; *st.last().expect("starts at 0") as usize])
            .collect();
        self.boundary_for = Some((threads, self.rebuilds, n));
    }

    /// Cuts the list into the pair stage's chunks ([`chunk_starts`]), with a slot of totals
    /// each.
    fn make_chunks(&mut self) {
        self.chunk_start = chunk_starts(self.len());
        let chunks = self.chunk_start.len() - 1;
        self.totals = vec![PairTotals::default(); chunks];
    }

    /// The first chunk of each of `threads` threads' shares of the pair chunks, and the chunk
    /// count: the chunk that holds the share's first pair when the pairs are shared out
    /// equally ([`share_bounds`]), so that on two threads each has half the pairs
    /// ([`chunk_starts`]).
    fn chunk_shares(&self, threads: usize) -> Vec<usize> {
        let chunks = self.chunk_start.len().saturating_sub(1);
        share_bounds(self.len(), threads)
            .into_iter()
            .map(|first| {
                let at = self.chunk_start.partition_point(|&s| s as usize <= first);
                at.saturating_sub(1).min(chunks)
            })
            .collect()
    }

    /// [`ContactSet::chunk_shares`] as the first pair of each share, and the pair count.
    fn pair_shares(&self, threads: usize) -> Vec<usize> {
        let bounds = self.chunk_shares(threads);
        bounds
            .iter()
            .map(|&c| self.chunk_start.get(c).map_or(0, |&s| s as usize))
            .collect()
    }

    /// True when the pair list is too large to stay in the cache between the stages of a step
    /// ([`PREFETCH_MIN_BYTES`]).
    fn out_of_cache(&self) -> bool {
        self.len() * PAIR_BYTES > PREFETCH_MIN_BYTES
    }

    /// Number of candidate pairs.
    pub fn len(&self) -> usize {
        self.i.len()
    }

    /// True when there are no candidate pairs.
    pub fn is_empty(&self) -> bool {
        self.i.is_empty()
    }

    /// Index into `references` of pair `k`'s reference overlap, if it has one.
    fn reference_index(&self, k: usize) -> Option<usize> {
        self.references
            .binary_search_by_key(&(k as u32), |r| r.pair)
            .ok()
    }

    /// Reference overlap of pair `k`, m (0 for an ordinary contact).
    pub fn reference_overlap(&self, k: usize) -> f64 {
        self.reference_index(k)
            .map_or(0.0, |r| self.references[r].delta_ref)
    }

    /// The pairs whose reference overlap is still being released (fragments making room), in
    /// pair order.
    pub fn releasing(&self) -> impl Iterator<Item = usize> + '_ {
        self.references
            .iter()
            .filter(|r| r.delta_ref > 0.0)
            .map(|r| r.pair as usize)
    }

    /// Sets the fall per step (m) and the force cap (N) of the reference overlaps of
    /// `paces`' pairs, `(pair, step, cap)` in pair order (as [`ContactSet::releasing`] gives
    /// them).
    pub fn set_release_paces(&mut self, paces: &[(usize, f64, f64)]) {
        let mut r = 0;
        for &(pair, step, cap) in paces {
            while self.references[r].pair as usize != pair {
                r += 1;
            }
            self.references[r].delta_ref_step = step;
            self.references[r].force_cap_n = cap;
        }
    }

    /// Per particle of `n`: whether it is in a release ([`ContactSet::releasing`]).
    pub fn particles_in_release(&self, n: usize) -> Vec<bool> {
        let mut in_release = vec![false; n];
        for pair in self.releasing() {
            in_release[self.i[pair] as usize] = true;
            in_release[self.j[pair] as usize] = true;
        }
        in_release
    }

    /// The full history of pair `k`.
    pub fn history(&self, k: usize) -> ContactHistory {
        assemble(
            &self.spring[k],
            self.rolling.get(k),
            self.reference_index(k).map(|r| &self.references[r]),
        )
    }

    /// The pair force stage: evaluates every candidate pair, stores its force (unless
    /// [`ContactSet::sums_only`]), and returns the
    /// step's totals (summed in a fixed order).
    ///
    /// The pairs' forces and torques are summed per particle into `force_sums` (N) and
    /// `torque_sums` (N m), one entry per particle, in pair order: for each particle its pairs
    /// as `j`, then its pairs as `i`, whatever the thread count. The sums of the boundary
    /// particles (those with pairs in two threads' shares of the pair chunks) are left at zero:
    /// [`ContactSet::gather_boundary`] makes them, in the same order.
    pub fn compute_forces(
        &mut self,
        p: &ParticleSet,
        params: &PairParameters,
        dt: f64,
        force_sums: &mut [DVec3],
        torque_sums: &mut [DVec3],
    ) -> PairTotals {
        // Cleared on the threads that wrote them last (in the gather), as each will add to
        // about the same particles: from a single thread, half the lines would change cores.
        let cleared: Vec<_> = force_sums
            .chunks_mut(PARTICLE_CHUNK)
            .zip(torque_sums.chunks_mut(PARTICLE_CHUNK))
            .collect();
        for_each_affine(cleared, |_, (f, t)| {
            f.fill(DVec3::ZERO);
            t.fill(DVec3::ZERO);
        });
        self.compute_forces_zeroed(p, params, dt, force_sums, torque_sums)
    }

    /// [`ContactSet::compute_forces`] into sums that hold `+0` already: a step's first half
    /// kick clears them as it reads the last step's net forces, which saves the stage a pass
    /// over them (and the threads a start and a wait).
    pub fn compute_forces_zeroed(
        &mut self,
        p: &ParticleSet,
        params: &PairParameters,
        dt: f64,
        force_sums: &mut [DVec3],
        torque_sums: &mut [DVec3],
    ) -> PairTotals {
        debug_assert!(
            force_sums
                .iter()
                .chain(&*torque_sums)
                .all(|f| *f == DVec3::ZERO),
            "sums cleared before the pair stage"
        );
        self.compute_forces_by(&Pool, p, params, dt, force_sums, torque_sums)
    }

    /// [`ContactSet::compute_forces_zeroed`] with the chunks run by `runner`.
    #[allow(clippy::too_many_arguments)]
    fn compute_forces_by(
        &mut self,
        runner: &impl Runner,
        p: &ParticleSet,
        params: &PairParameters,
        dt: f64,
        force_sums: &mut [DVec3],
        torque_sums: &mut [DVec3],
    ) -> PairTotals {
        let law = ContactLaw::new(params);
        let np = self.len();
        if params.rolling_friction > 0.0 && self.rolling.len() != np {
            self.rolling = vec![DVec3::ZERO; np];
        }
        let with_rolling = !self.rolling.is_empty();
        if self.index_checked.is_none() {
            // A list read from a checkpoint: its pairs must be sorted, name particles that
            // exist, and match its index (which the gather trusts).
            let n = p.len();
            let pairs_ok = self.i.len() == self.j.len()
                && self.i.is_sorted()
                && self
                    .i
                    .iter()
                    .zip(&self.j)
                    .all(|(&a, &b)| a < b && (b as usize) < n);
            let index_ok = pairs_ok && {
                let (first_start, second_start, second) = pair_index(&self.i, &self.j, n);
                first_start == self.first_start
                    && second_start == self.second_start
                    && second == self.second
            };
            assert!(
                index_ok,
                "corrupt contact list: its pair index does not match its pairs"
            );
            self.index_checked = Some(np);
        }
        if self.held.len() != np.div_ceil(8) {
            self.held = vec![u8::MAX; np.div_ceil(8)];
        }
        if self.torque.len() != 2 * np {
            // A list read from a checkpoint, which does not keep them.
            self.torque = bytemuck::zeroed_vec(2 * np);
        }
        let threads = runner.threads();
        if self.chunk_start.last() != Some(&(np as u32)) {
            // A list read from a checkpoint, which does not keep them.
            self.make_chunks();
        }
        if self.boundary_for != Some((threads, self.rebuilds, p.len())) {
            self.mark_boundary(p.len(), threads);
        }
        assert_eq!(force_sums.len(), p.len(), "one force sum per particle");
        assert!(
            self.is_empty() || self.first_start.len() == p.len() + 1,
            "a pair list made for another particle set"
        );
        let sums = Sums::new(force_sums, torque_sums);
        let prefetch = self.out_of_cache();
        let sums_only = self.sums_only;
        if !sums_only && std::mem::take(&mut self.results_stale) {
            let stale: Vec<_> = self
                .force
                .chunks_mut(PAIR_CHUNK)
                .zip(self.normal_force.chunks_mut(PAIR_CHUNK))
                .collect();
            for_each_affine(stale, |_, (f, fnm)| {
                f.fill(DVec3::ZERO);
                fnm.fill(0.0);
            });
        }
        self.results_stale |= sums_only;
        let bounds = self.chunk_shares(threads);
        let starts = &self.chunk_start;
        // Each chunk's reference overlaps, as disjoint mutable slices.
        let mut refs: Vec<&mut [Reference]> = Vec::with_capacity(self.totals.len());
        let mut rest = self.references.as_mut_slice();
        for c in 0..self.totals.len() {
            let end = starts[c + 1];
            let at = rest.partition_point(|r| r.pair < end);
            let (head, tail) = std::mem::take(&mut rest).split_at_mut(at);
            refs.push(head);
            rest = tail;
        }
        let rolling: Vec<&mut [DVec3]> = if with_rolling {
            chunked(&mut self.rolling, starts, |p| p)
        } else {
            (0..self.totals.len()).map(|_| Default::default()).collect()
        };
        let (pi, pj, boundary) = (&self.i, &self.j, &self.boundary);
        let share_of = |c: usize| bounds[1..].partition_point(|&e| e <= c);
        let outboxes: Vec<Outbox> = self
            .outbox
            .iter_mut()
            .zip(&self.slot_base)
            .map(|(entries, slot_base)| Outbox {
                entries: entries.as_mut_ptr(),
                len: entries.len(),
                slot_base,
                rank: &self.boundary_rank,
                first_start: &self.first_start,
                second_start: &self.second_start,
                second: &self.second,
            })
            .collect();
        let mut taken = vec![false; self.totals.len()];
        // Pairs are in the order of their first particle, so the threads' shares of the pair
        // chunks nearly follow their shares of the particles in the other stages.
        let chunks: Vec<_> = chunked(&mut self.spring, starts, |p| p)
            .into_iter()
            .zip(chunked(&mut self.force, starts, |p| p))
            .zip(chunked(&mut self.torque, starts, |p| 2 * p))
            .zip(chunked(&mut self.normal_force, starts, |p| p))
            .zip(self.totals.iter_mut())
            .zip(refs)
            .zip(rolling)
            .zip(chunked(&mut self.held, starts, |p| p / 8))
            .zip(taken.iter_mut())
            .collect();
        runner.run(
            chunks,
            &bounds,
            |c,
             ((((((((spring, force), stored), fnm), tot), refs), rolling), held), taken),
             owned| {
                let base = starts[c] as usize;
                let n = spring.len();
                // The chunk's own thread sums its results as it goes, so their torques need
                // only a scratch row (and their forces too, when only sums are kept); another
                // thread stores them all, to be summed after the stage (they come last in
                // their share, see `for_each_owned`).
                SCRATCH.with_borrow_mut(|scratch| {
                    let Scratch {
                        torque,
                        force: scratch_force,
                        normal_force: scratch_fnm,
                        slots,
                    } = scratch;
                    let slots: &[u16] = if refs.is_empty() {
                        &[]
                    } else {
                        lanes::index_references(refs, base, &mut slots[..n]);
                        &slots[..n]
                    };
                    let (torque, force, fnm) = if owned {
                        let (force, fnm) = if sums_only {
                            (&mut scratch_force[..n], &mut scratch_fnm[..n])
                        } else {
                            (force, fnm)
                        };
                        (&mut torque[..2 * n], force, fnm)
                    } else {
                        (stored, force, fnm)
                    };
                    let mut ch = Chunk {
                        p,
                        base,
                        i: &pi[base..base + n],
                        j: &pj[base..base + n],
                        spring,
                        rolling,
                        references: refs,
                        slots,
                        force,
                        torque,
                        normal_force: fnm,
                        held,
                        prefetch,
                        sums: Some(&sums),
                    };
                    *tot = force_chunk(&mut ch, &law, dt);
                    if owned {
                        let s = share_of(c);
                        let out = &outboxes[s];
                        // SAFETY: the particles that are not boundary ones have all their pairs
                        // in this share, whose owned chunks run on this thread alone, one at a
                        // time, from the share's first (which clears its outbox).
                        unsafe {
                            if c == bounds[s] {
                                out.clear();
                            }
                            scatter(
                                base, ch.i, ch.j, ch.held, ch.force, ch.torque, boundary, &sums,
                                out,
                            )
                        };
                    }
                });
                // Written only when taken (they start false): the flags of all chunks share a
                // cache line.
                if !owned {
                    *taken = true;
                }
            },
        );
        // The chunks other threads took, in order: the last of their shares (all of it where
        // its first was taken, and then its outbox is cleared first).
        for c in (0..taken.len()).filter(|&c| taken[c]) {
            let (a, b) = (starts[c] as usize, starts[c + 1] as usize);
            let s = share_of(c);
            let out = &outboxes[s];
            // SAFETY: the stage is over; this thread alone adds to the sums and outboxes.
            unsafe {
                if c == bounds[s] {
                    out.clear();
                }
                scatter(
                    a,
                    &pi[a..b],
                    &pj[a..b],
                    &self.held[a / 8..b.div_ceil(8)],
                    &self.force[a..b],
                    &self.torque[2 * a..2 * b],
                    boundary,
                    &sums,
                    out,
                )
            };
        }
        drop(outboxes);
        let mut sum = PairTotals::default();
        self.totals.iter().for_each(|t| sum.add(t));
        sum
    }

    /// True while [`ContactSet::force`] and [`ContactSet::normal_force`] are stale: a pair
    /// stage ran with [`ContactSet::sums_only`] since they were last all stored.
    pub fn results_stale(&self) -> bool {
        self.results_stale
    }

    /// Sum of the pair forces acting on particle `k` in the last pair stage, N, in pair order.
    ///
    /// # Panics
    /// If the list was not checked by a pair stage since it was read from a checkpoint, or
    /// the per-pair results are stale ([`ContactSet::results_stale`]).
    pub fn pair_force_sum(&self, k: usize) -> DVec3 {
        let np = self.index_checked.expect("a pair stage must run first");
        assert!(!self.results_stale, "the last pair stage kept only sums");
        let force = &self.force[..np];
        let near = |p: usize| lanes::bit(&self.held, p);
        let mut f = DVec3::ZERO;
        // First the pairs where `k` is `j`: they come first in pair order. The force on `j` is
        // the opposite of the pair's; `f − F` is `f + (−F)` to the bit. Pairs apart are left
        // out, as the pair stage leaves them (their entries may be stale).
        let (a, b) = (
            self.second_start[k] as usize,
            self.second_start[k + 1] as usize,
        );
        for &p in &self.second[a..b] {
            let p = p as usize;
            if near(p) {
                f -= force[p];
            }
        }
        // Then its pairs as `i`: one run of the list.
        let run = self.first_start[k] as usize..self.first_start[k + 1] as usize;
        for (p, &fp) in run.clone().zip(&force[run]) {
            if near(p) {
                f += fp;
            }
        }
        f
    }

    /// The pair sums of the boundary particles (those with pairs in two threads' shares of the
    /// pair chunks) among `first..first + force.len()` (which the last pair stage left out,
    /// and put in its outboxes), written to their entries
    /// of `force` (N) and `torque` (N m), in pair order; the others are left as they are.
    ///
    /// # Panics
    /// If `torque` is shorter than `force`.
    pub fn gather_boundary(&self, first: usize, force: &mut [DVec3], torque: &mut [DVec3]) {
        assert!(torque.len() >= force.len(), "a torque per force");
        let list = &self.boundary_list;
        let from = list.partition_point(|&k| (k as usize) < first);
        let end = first + force.len();
        for (r, &k) in list.iter().enumerate().skip(from) {
            let k = k as usize;
            if k >= end {
                break;
            }
            let (mut f, mut t) = (DVec3::ZERO, DVec3::ZERO);
            // The shares' entries in share order: the particle's pairs in pair order.
            for (entries, start) in self.outbox.iter().zip(&self.outbox_start) {
                for [ef, et] in &entries[start[r] as usize..start[r + 1] as usize] {
                    f += *ef;
                    t += *et;
                }
            }
            (force[k - first], torque[k - first]) = (f, t);
        }
    }

    /// Pair indices touching particle `k` in pair order, with `true` where `k` is the pair's
    /// second particle.
    pub fn pairs_of(&self, k: usize) -> impl Iterator<Item = (usize, bool)> + '_ {
        let (a, b) = (
            self.second_start[k] as usize,
            self.second_start[k + 1] as usize,
        );
        let (c, d) = (
            self.first_start[k] as usize,
            self.first_start[k + 1] as usize,
        );
        self.second[a..b]
            .iter()
            .map(|&p| (p as usize, true))
            .chain((c..d).map(|p| (p, false)))
    }
}

/// How many tests of particles past the displacement limit, summed over the checks since the
/// last rebuild, [`ContactSet::needs_rebuild`] makes for `n` particles before it rebuilds
/// instead: one test costs about what a rebuild costs per particle (0.1–0.4 µs against
/// 0.3–0.4 µs on the Zen 5 host, in and out of the cache), and a rebuild costs a few hundred
/// µs more whatever its size, so the tests of a list cost at most about one more rebuild
/// (the rule of renting skis until their price is spent), whatever the particles do.
pub fn far_tests_limit(n: usize) -> u64 {
    n as u64 + 1024
}

/// Where the pair stage's chunks of a list of `np` pairs begin, and `np` last: every
/// [`PAIR_CHUNK`] pairs from the first, and again from the middle pair (rounded down to a
/// multiple of 8, a whole byte of [`lanes::Chunk::held`]), so that two threads' shares of the
/// chunks hold the same number of pairs, to 8. A share holding half a chunk more than the
/// other left one thread waiting for the other, or taking the other's last chunk, whose
/// results are then summed after the stage. The chunks are the same on any number of threads.
fn chunk_starts(np: usize) -> Vec<u32> {
    let cut = (np / 2) & !7;
    (0..cut)
        .step_by(PAIR_CHUNK)
        .chain((cut..np).step_by(PAIR_CHUNK))
        .chain([np])
        .map(|p| p as u32)
        .collect()
}

/// `v`, whose entry `at(p)` is that of pair `p` (`at(p) = 2p` for two per pair, `p / 8` for a
/// bit), cut into the chunks that begin at `starts` ([`chunk_starts`]): the last takes the rest.
fn chunked<'a, T>(
    mut v: &'a mut [T],
    starts: &[u32],
    at: impl Fn(usize) -> usize,
) -> Vec<&'a mut [T]> {
    let chunks = starts.len().saturating_sub(1);
    let mut out = Vec::with_capacity(chunks);
    for c in 0..chunks {
        let len = if c + 1 == chunks {
            v.len()
        } else {
            at(starts[c + 1] as usize) - at(starts[c] as usize)
        };
        let (head, tail) = std::mem::take(&mut v).split_at_mut(len);
        out.push(head);
        v = tail;
    }
    out
}

/// The index of a pair list sorted by `(i, j)`, `i < j < n`: per particle the start of its
/// pairs as `i` (length `n + 1`), the start of its entries as `j` (length `n + 1`), and those
/// entries (pair indices, in pair order).
fn pair_index(i: &[u32], j: &[u32], n: usize) -> (Vec<u32>, Vec<u32>, Vec<u32>) {
    assert!(
        i.len() < u32::MAX as usize,
        "too many pairs for a u32 index"
    );
    let mut first_start = vec![0u32; n + 1];
    let mut second_start = vec![0u32; n + 1];
    for (&a, &b) in i.iter().zip(j) {
        first_start[a as usize + 1] += 1;
        second_start[b as usize + 1] += 1;
    }
    for k in 0..n {
        first_start[k + 1] += first_start[k];
        second_start[k + 1] += second_start[k];
    }
    let mut fill = second_start.clone();
    let mut second = vec![0u32; j.len()];
    for (p, &b) in j.iter().enumerate() {
        second[fill[b as usize] as usize] = p as u32;
        fill[b as usize] += 1;
    }
    (first_start, second_start, second)
}

/// The pair stage on one chunk: sorts its pairs into apart, plain and special (reference
/// overlap, rolling resistance or the linear law), evaluates the plain ones with the lane
/// kernel and the special ones with the lane kernel's reference-overlap build where it applies
/// (Hertz–Mindlin without rolling resistance: then every special pair is in a reference
/// overlap), else with the scalar law, and returns the chunk's totals (plain pairs first, then
/// special ones, each in pair order).
fn force_chunk(ch: &mut Chunk, law: &ContactLaw, dt: f64) -> PairTotals {
    let lanes_apply = matches!(law.params.model, ContactModel::HertzMindlin)
        && law.params.rolling_friction == 0.0;
    // Pairs still inside a reference overlap are special.
    let mut decaying = [false; PAIR_CHUNK];
    for r in ch.references.iter().filter(|r| r.delta_ref != 0.0) {
        decaying[r.pair as usize - ch.base] = true;
    }
    let mut sorted = lanes::Sorted::default();
    lanes::sort_pairs(ch, lanes_apply, &decaying, &mut sorted);
    let (plain, special, apart) = (sorted.plain(), sorted.special(), sorted.apart());
    let mut t = PairTotals::default();
    lanes::plain_pairs(ch, plain, law, dt, &mut t);
    if lanes_apply {
        // Here every special pair is one in a reference overlap.
        lanes::reference_pairs(ch, special, law, dt, &mut t);
    } else {
        special_pairs(ch, special, law, dt, &mut t);
    }
    // Apart: no force, and the contact forgets its history.
    for &k in apart {
        ch.clear(k as usize);
    }
    let n = ch.held.len();
    ch.held.copy_from_slice(&sorted.near[..n]);
    t
}

/// The scalar law on pairs `special` of the chunk (overlapping; a reference overlap, rolling
/// resistance or a model the lane kernel does not take), in order: writes their results and
/// adds to `t`.
fn special_pairs(ch: &mut Chunk, special: &[u16], law: &ContactLaw, dt: f64, t: &mut PairTotals) {
    let p = ch.p;
    for &k in special {
        let k = k as usize;
        let (a, b) = (ch.i[k] as usize, ch.j[k] as usize);
        let r = ch.reference_of(k);
        let mut h = assemble(
            &ch.spring[k],
            ch.rolling.get(k),
            r.map(|r| &ch.references[r]),
        );
        let Some((f, ca, cb)) = pair_force(p, a, b, law, &mut h, dt) else {
            ch.clear(k);
            continue;
        };
        ch.spring[k] = Spring {
            shear: h.shear,
            tangential_stiffness: h.tangential_stiffness,
        };
        if let Some(m) = ch.rolling.get_mut(k) {
            *m = h.rolling;
        }
        if let Some(r) = r {
            let e = &mut ch.references[r];
            (e.delta_ref, e.delta_ref_step, e.force_cap_n) =
                (h.delta_ref, h.delta_ref_step, h.force_cap_n);
        }
        ch.force[k] = f.force;
        ch.torque[2 * k] = ca.cross(f.force) + f.rolling_torque;
        ch.torque[2 * k + 1] = cb.cross(-f.force) - f.rolling_torque;
        ch.normal_force[k] = f.normal_force;
        t.reference_j += f.reference_work;
        if f.normal_force > 0.0 || f.force != DVec3::ZERO {
            // Contacts of fragments still being separated are not contacts yet.
            t.touching += (h.delta_ref == 0.0) as usize;
            t.elastic_j += f.elastic_energy;
            t.friction_j += f.friction_dissipation;
            t.viscous_j += f.viscous_dissipation;
            t.stiffening_j += f.stiffening_work;
            t.force_sum_n += f.force.length();
        }
    }
}

/// Geometry of a sphere pair: unit normal from `b` to `a`, overlap, and the branch vectors from
/// each centre to the contact point (the middle of the overlap), m.
#[inline]
pub fn pair_geometry(xa: DVec3, ra: f64, xb: DVec3, rb: f64) -> (DVec3, f64, DVec3, DVec3) {
    let d = xa - xb;
    let dist = d.length();
    let n = if dist > 0.0 { d / dist } else { DVec3::Z };
    let overlap = ra + rb - dist;
    (
        n,
        overlap,
        -n * (ra - 0.5 * overlap),
        n * (rb - 0.5 * overlap),
    )
}

/// Effective radius `r_a r_b / (r_a + r_b)` (m) and mass `m_a m_b / (m_a + m_b)` (kg) of two
/// grains (finite radii and masses), with one division for the two: every pair takes both
/// every step, and the divider is the pair kernel's bottleneck.
#[inline(always)]
pub(crate) fn effective_radius_and_mass(ra: f64, rb: f64, ma: f64, mb: f64) -> (f64, f64) {
    let (rs, ms) = (ra + rb, ma + mb);
    let q = 1.0 / (rs * ms);
    ((ra * rb) * ms * q, (ma * mb) * rs * q)
}

/// Force law for pair (a, b): the force result and the two branch vectors (m), or `None` when
/// the spheres do not overlap. Tests the squared distance first: a third of the candidate
/// pairs are apart and then cost no root.
#[inline(always)]
fn pair_force(
    p: &ParticleSet,
    a: usize,
    b: usize,
    law: &ContactLaw,
    h: &mut ContactHistory,
    dt: f64,
) -> Option<(ContactForce, DVec3, DVec3)> {
    let (ra, rb) = (p.radius[a], p.radius[b]);
    let d = p.pos[a] - p.pos[b];
    let reach = ra + rb;
    let d2 = d.length_squared();
    if d2 >= reach * reach {
        return None;
    }
    let dist = d2.sqrt();
    let overlap = reach - dist;
    if overlap <= 0.0 {
        return None;
    }
    let n = if dist > 0.0 {
        d * (1.0 / dist)
    } else {
        DVec3::Z
    };
    let ca = -n * (ra - 0.5 * overlap);
    let cb = n * (rb - 0.5 * overlap);
    let (r_eff, m_eff) = effective_radius_and_mass(ra, rb, p.inertial_mass[a], p.inertial_mass[b]);
    let (oa, ob) = (p.omega[a], p.omega[b]);
    let rel_vel = (p.vel[a] + oa.cross(ca)) - (p.vel[b] + ob.cross(cb));
    let kin = ContactKinematics {
        normal: n,
        overlap,
        rel_vel,
        rel_omega: oa - ob,
        r_eff,
        m_eff,
    };
    Some((law.force(&kin, h, dt), ca, cb))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::materials::{ContactModel, Material, effective_mass, effective_radius};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Shares of `threads` threads whose last `taken` items are run by another thread (not
    /// owned), all on this thread: the owned items of each share first, in order, then the
    /// taken ones from the back, as a thread done early takes them.
    struct Taken {
        threads: usize,
        taken: usize,
    }

    impl Runner for Taken {
        fn threads(&self) -> usize {
            self.threads
        }
        fn run<T: Send>(&self, items: Vec<T>, bounds: &[usize], f: impl Fn(usize, T, bool) + Sync) {
            assert_eq!(bounds.len(), self.threads + 1, "one share per thread");
            let mut items: Vec<Option<T>> = items.into_iter().map(Some).collect();
            let cut = |w: &[usize]| w[1].saturating_sub(self.taken).max(w[0]);
            for w in bounds.windows(2) {
                for (k, item) in items.iter_mut().enumerate().take(cut(w)).skip(w[0]) {
                    f(k, item.take().expect("once"), true);
                }
            }
            for w in bounds.windows(2) {
                let taken = items.iter_mut().enumerate().take(w[1]).skip(cut(w));
                for (k, item) in taken.rev() {
                    f(k, item.take().expect("once"), false);
                }
            }
        }
    }

    /// The pair chunks are at most [`PAIR_CHUNK`] long and begin on whole bytes of the `held`
    /// bits; two threads' shares of them hold half the pairs each, to 8, and the other
    /// thread counts' shares are whole chunks from the same cut.
    #[test]
    fn two_threads_share_the_pairs_equally_in_whole_chunks() {
        // A 12 × 12 × 12 block of overlapping grains.
        let mut p = ParticleSet::default();
        for k in 0..1728 {
            let c = DVec3::new((k % 12) as f64, (k / 12 % 12) as f64, (k / 144) as f64);
            p.push(c * 1.9e-3, 1e-3, 2650.0);
        }
        let mut c = ContactSet::new(2e-4);
        c.rebuild(&p, &p.id);
        let np = c.len();
        assert!(np > 2 * PAIR_CHUNK, "{np} pairs");
        let starts = &c.chunk_start;
        assert_eq!((starts[0], *starts.last().unwrap()), (0, np as u32));
        assert!(
            starts
                .windows(2)
                .all(|w| w[0] < w[1] && w[1] - w[0] <= PAIR_CHUNK as u32)
        );
        assert!(starts[..starts.len() - 1].iter().all(|&s| s % 8 == 0));
        assert_eq!(c.totals.len(), starts.len() - 1);
        let chunks = starts.len() - 1;
        let bounds = c.pair_shares(2);
        assert_eq!((bounds[0], bounds[2]), (0, np));
        assert!(
            bounds[1] <= np / 2 && np / 2 < bounds[1] + 8,
            "{bounds:?} of {np}"
        );
        let chunk_bounds = c.chunk_shares(2);
        assert_eq!(starts[chunk_bounds[1]] as usize, bounds[1]);
        assert_eq!(chunk_bounds[2], chunks);
        assert_eq!(c.chunk_shares(1), vec![0, chunks]);
        for threads in [3, 4, 7] {
            let b = c.chunk_shares(threads);
            assert_eq!((b[0], b[threads]), (0, chunks), "{threads} threads");
            assert!(b.is_sorted(), "{threads} threads: {b:?}");
        }
    }

    /// A rebuild hands every surviving pair the history it had, found by the two particles'
    /// ids: through a renumbering and the loss of a particle, with ids that fill a compact range
    /// and ids too sparse to index; a seeded history loses to the pair's own, and seeds a pair
    /// that had none.
    #[test]
    fn a_rebuild_carries_each_history_to_the_same_two_particles() {
        for sparse in [false, true] {
            // A 4 × 4 × 4 block of overlapping grains: every neighbour is a candidate pair.
            let mut p = ParticleSet::default();
            for k in 0..64 {
                let c = DVec3::new((k % 4) as f64, (k / 4 % 4) as f64, (k / 16) as f64);
                p.push(c * 1.9e-3, 1e-3, 2650.0);
            }
            if sparse {
                for id in &mut p.id {
                    *id = *id * 1_000_003 + 7;
                }
            }
            let mut c = ContactSet::new(2e-4);
            c.rebuild(&p, &p.id);
            // Histories on every third pair; rolling springs and reference overlaps on some.
            c.rolling = vec![DVec3::ZERO; c.len()];
            let mut old = std::collections::BTreeMap::new();
            for k in (0..c.len()).step_by(3) {
                let x = k as f64;
                c.spring[k] = Spring {
                    shear: DVec3::new(x, -x, 0.5) * 1e-6,
                    tangential_stiffness: 1e3 + x,
                };
                if k % 2 == 0 {
                    c.rolling[k] = DVec3::new(0.0, 0.0, x + 1.0);
                }
                if k % 5 == 0 {
                    c.references.push(Reference {
                        pair: k as u32,
                        delta_ref: 1e-6 * (x + 1.0),
                        delta_ref_step: 1e-8,
                        force_cap_n: if k % 10 == 0 { 0.5 } else { 0.0 },
                    });
                }
            }
            // Each history with the id of the particle it is relative to the other of.
            for k in (0..c.len()).step_by(3) {
                let (a, b) = (p.id[c.i[k] as usize], p.id[c.j[k] as usize]);
                old.insert((a.min(b), a.max(b)), (a, c.history(k)));
            }
            // Seeds: one on a pair with its own history (which wins), one on a pair without.
            let key = |k: usize| {
                let (a, b) = (p.id[c.i[k] as usize], p.id[c.j[k] as usize]);
                (a.min(b), a.max(b))
            };
            let seed = ContactHistory {
                delta_ref: 3e-6,
                delta_ref_step: 1e-7,
                ..Default::default()
            };
            let (with, without) = (key(0), key(1));
            c.seeded = vec![(with, seed), (without, seed)];
            old.insert(without, (without.0, seed));
            // Renumbered (reversed) and one particle gone.
            let old_ids = p.id.clone();
            let gone = p.id[21];
            p.permute(&(0..64).rev().collect::<Vec<_>>());
            p.retain(&p.id.iter().map(|&id| id != gone).collect::<Vec<_>>());
            c.rebuild(&p, &old_ids);
            let mut carried = 0;
            for k in 0..c.len() {
                let (a, b) = (p.id[c.i[k] as usize], p.id[c.j[k] as usize]);
                assert!(a != gone && b != gone);
                let (first, mut want) = old.get(&(a.min(b), a.max(b))).copied().unwrap_or_default();
                if want != ContactHistory::default() && first != a {
                    // The reversal put the pair's particles the other way round: its springs,
                    // relative displacement and rotation of the first, turn around.
                    (want.shear, want.rolling) = (-want.shear, -want.rolling);
                }
                assert_eq!(c.history(k), want, "pair {k} of ids {a} and {b}");
                carried += usize::from(want != ContactHistory::default());
            }
            let lost = old.keys().filter(|&&(a, b)| a == gone || b == gone).count();
            assert!(lost > 0, "the lost particle had histories");
            assert_eq!(carried, old.len() - lost, "every other history survived");
        }
    }

    #[test]
    fn the_sums_per_particle_are_the_same_bits_however_the_chunks_are_shared_and_taken() {
        // A random cloud (unsorted, so many particles have pairs in several shares) with some
        // 30,000 candidate pairs: 14 chunks and more.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut p = ParticleSet::default();
        let side = 4.66e-3;
        for _ in 0..12_000 {
            let x = DVec3::new(
                rng.random_range(0.0..side),
                rng.random_range(0.0..side),
                rng.random_range(0.0..side),
            );
            let k = p.push(x, 1e-4 * rng.random_range(0.8..1.2), 2650.0) as usize;
            p.vel[k] = DVec3::new(rng.random_range(-1.0..1.0), 0.3, -0.2);
            p.omega[k] = DVec3::new(0.0, rng.random_range(-50.0..50.0), 20.0);
        }
        let m = Material {
            youngs_modulus_pa: 7e10,
            poisson_ratio: 0.3,
        };
        let params = PairParameters::new(ContactModel::HertzMindlin, &m, &m, 0.5, 0.5, 0.0);
        let mut base = ContactSet::new(2e-5);
        base.rebuild(&p, &p.id.clone());
        assert!(base.len() > 13 * PAIR_CHUNK, "{} pairs", base.len());
        let runners = [
            Taken {
                threads: 1,
                taken: 0,
            },
            Taken {
                threads: 2,
                taken: 0,
            },
            Taken {
                threads: 2,
                taken: 2,
            },
            Taken {
                threads: 3,
                taken: 1,
            },
            Taken {
                threads: 4,
                taken: 4,
            },
        ];
        // Each runner twice: storing every pair's results, and keeping only the sums but at
        // the last step (which must then store the same results).
        let runs: Vec<(&Taken, bool)> = runners
            .iter()
            .flat_map(|r| [(r, false), (r, true)])
            .collect();
        let mut sets: Vec<ContactSet> = runs.iter().map(|_| base.clone()).collect();
        let n = p.len();
        let steps = 4;
        for step in 0..steps {
            let mut results = Vec::new();
            for (&(r, sums_only), c) in runs.iter().zip(&mut sets) {
                c.sums_only = sums_only && step + 1 < steps;
                // The sums start at +0, as the kick leaves them.
                let (mut f, mut t) = (vec![DVec3::ZERO; n], vec![DVec3::ZERO; n]);
                c.compute_forces_by(r, &p, &params, 1e-7, &mut f, &mut t);
                let chunks = f
                    .chunks_mut(PARTICLE_CHUNK)
                    .zip(t.chunks_mut(PARTICLE_CHUNK));
                for (k, (f, t)) in chunks.enumerate() {
                    c.gather_boundary(k * PARTICLE_CHUNK, f, t);
                }
                results.push((f, t, c.boundary_list.len()));
            }
            let (f0, t0, _) = &results[0];
            for (((f, t, boundary), (r, sums_only)), c) in results.iter().zip(&runs).zip(&sets) {
                let what = format!(
                    "step {step}: {} threads, {} taken, sums only {sums_only}",
                    r.threads, r.taken
                );
                assert!(f == f0 && t == t0, "{what}");
                // With several shares the gather sums the boundary particles.
                assert_eq!(*boundary > 0, r.threads > 1, "{what}");
                assert_eq!(c.results_stale(), c.sums_only, "{what}");
                if step + 1 == steps {
                    // Pairs that parted while only sums were kept read zero again.
                    assert!(c.force == sets[0].force, "{what}");
                    assert!(c.normal_force == sets[0].normal_force, "{what}");
                }
            }
            // The sums are those of the stored pair forces, in pair order.
            for k in (0..n).step_by(97) {
                assert_eq!(f0[k], sets[0].pair_force_sum(k), "particle {k}");
            }
            assert!(f0.iter().filter(|f| **f != DVec3::ZERO).count() > n / 2);
            // Some pairs come together and others part, leaving stale torques behind.
            for (k, x) in p.pos.iter_mut().enumerate() {
                x.z += if k % 2 == 0 { 1e-6 } else { -1e-6 } * (step + 1) as f64;
            }
        }
        // `compute_forces` clears the sums first: what they held does not matter.
        let (mut a, mut b) = (sets[0].clone(), sets[0].clone());
        let (mut fa, mut ta) = (vec![DVec3::X; n], vec![DVec3::Y; n]);
        let (mut fb, mut tb) = (vec![DVec3::ZERO; n], vec![DVec3::ZERO; n]);
        a.compute_forces(&p, &params, 1e-7, &mut fa, &mut ta);
        b.compute_forces_zeroed(&p, &params, 1e-7, &mut fb, &mut tb);
        assert!(fa == fb && ta == tb);
        assert!(
            fa.iter().any(|f| *f != DVec3::ZERO),
            "some pairs still touch"
        );
    }

    #[test]
    fn one_division_gives_the_effective_radius_and_mass_to_rounding() {
        for (ra, rb, ma, mb) in [
            (1e-4, 1e-4, 1e-8, 1e-8),
            (5e-6, 1e-3, 1e-12, 1e-5),
            (0.5, 0.25, 2.0, 7.0),
        ] {
            let (r, m) = effective_radius_and_mass(ra, rb, ma, mb);
            let (r0, m0) = (effective_radius(ra, rb), effective_mass(ma, mb));
            assert!(
                (r - r0).abs() <= 4.0 * f64::EPSILON * r0,
                "{r} against {r0}"
            );
            assert!(
                (m - m0).abs() <= 4.0 * f64::EPSILON * m0,
                "{m} against {m0}"
            );
        }
    }
}
