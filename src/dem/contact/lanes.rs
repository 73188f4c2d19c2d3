//! The force law of Hertz–Mindlin pair contacts without rolling resistance, evaluated
//! [`LANES`] pairs at a time: plain contacts (nearly every contact of a run), and in a build of
//! its own the contacts of fragments still in a reference overlap (a third of the contacts of
//! a crushing run can be), whose decay it runs first.
//!
//! It performs the same floating-point operations, in the same order, as
//! [`ContactLaw::force`] after [`super::pair_geometry`]-style kinematics, so its results are
//! bit-identical to the scalar law (tested). Written as a loop over lanes without branches
//! (both sides of every choice are computed and one is selected), two lanes a turn, the
//! compiler turns it into SIMD code. On x86-64 one of three builds is chosen at run time
//! ([`Isa`]): an AVX2 one that loads and stores the inputs two components at a time and
//! rearranges them by shuffles, the same code built for AVX-512 (whose 32 vector registers
//! keep more of the law's values off the stack), or the portable one.
//! Neither Rust nor LLVM fuses or reorders floating-point operations without being asked, so
//! every build of the law gives the same bits on every CPU.
//!
//! Also here: the sort of a chunk's pairs into those the kernel takes, those the scalar law
//! takes and those apart, with an AVX2 version of it.

use super::effective_radius_and_mass;
use super::law::{ContactHistory, ContactLaw, decay_reference_overlap};
use super::{PAIR_CHUNK, PairTotals, Reference, Spring, Sums, prefetch};
use crate::dem::materials::PairParameters;
use crate::dem::particles::ParticleSet;
use crate::math::DVec3;

/// Pairs evaluated together.
pub const LANES: usize = 8;

// The AVX2 code takes a block as two halves of four lanes and packs the indices of eight pairs
// with one shuffle.
const _: () = assert!(
    LANES == 8,
    "the AVX2 staging, write-back and sort take 8 lanes"
);

/// A build of the pair stage's vector code: the pair stage uses the first of [`ranking`]. All
/// give the same bits (tested).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Isa {
    /// Plain Rust, vectorised as the target allows.
    Portable,
    /// AVX2: loads of two components at once, rearranged into lanes by shuffles.
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// The AVX2 code built for AVX-512 (F, VL): the same instructions, 32 registers.
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Isa {
    /// Every build.
    const ALL: [Isa; 1 + 2 * cfg!(target_arch = "x86_64") as usize] = [
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512,
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2,
        Isa::Portable,
    ];

    /// The builds this CPU runs, in the order of [`Isa::ALL`].
    fn here() -> Vec<Isa> {
        Isa::ALL.into_iter().filter(|isa| isa.runs()).collect()
    }

    /// Whether this CPU runs this build.
    fn runs(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            match self {
                Isa::Portable => true,
                Isa::Avx2 => has!("avx2"),
                Isa::Avx512 => has!("avx2") && has!("avx512f") && has!("avx512vl"),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        true
    }

    /// The name `GRAINBREAK_KERNEL` takes.
    fn name(self) -> &'static str {
        match self {
            Isa::Portable => "portable",
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => "avx2",
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => "avx512",
        }
    }

    /// The build the pair stage uses: the first of [`ranking`].
    fn best() -> Isa {
        match ranking() {
            Ok(r) => r[0],
            Err(e) => panic!("{e}"),
        }
    }
}

/// The builds this CPU runs, in the order the pair stage prefers them; fixed once per process.
/// `GRAINBREAK_KERNEL` (`avx512`, `avx2`, `portable`) puts the one it names first; otherwise
/// (or with `auto`) they are ranked by timing each on a small bed of overlapping pairs (about
/// 15 ms). Which build is fastest depends on the core, not only on its features (on a Zen 5
/// core an earlier AVX-512 build, which loaded its inputs with gathers, took 1.5 times the AVX2
/// one's time). Every build gives the same bits, so the choice changes the speed only.
fn ranking() -> Result<&'static [Isa], String> {
    static RANKING: std::sync::OnceLock<Result<Vec<Isa>, String>> = std::sync::OnceLock::new();
    RANKING
        .get_or_init(|| rank(std::env::var("GRAINBREAK_KERNEL").ok().as_deref()))
        .as_ref()
        .map(Vec::as_slice)
        .map_err(Clone::clone)
}

/// [`ranking`] for the value `named` of `GRAINBREAK_KERNEL`.
fn rank(named: Option<&str>) -> Result<Vec<Isa>, String> {
    let mut here = Isa::here();
    match named.map(str::trim) {
        None | Some("" | "auto") => Ok(timed_ranking(&here)),
        Some(name) => match here.iter().position(|isa| isa.name() == name) {
            Some(at) => {
                here[..=at].rotate_right(1);
                Ok(here)
            }
            None => {
                let names: Vec<&str> = here.iter().map(|isa| isa.name()).collect();
                Err(format!(
                    "GRAINBREAK_KERNEL = {name:?}: expected auto or a build this CPU runs ({})",
                    names.join(", ")
                ))
            }
        },
    }
}

/// `builds` ordered by the least time each took, in fifteen interleaved rounds, to sort and
/// evaluate one chunk of pairs of a lattice of overlapping spheres four times (about 15 ms in
/// all on a Zen 5 core).
fn timed_ranking(builds: &[Isa]) -> Vec<Isa> {
    // 13³ spheres of radius 0.5 mm at 0.99 mm spacing, with their +x, +y, +z neighbours: about
    // 6,000 pairs, of which one chunk is timed; mixed velocities so that some pairs slide.
    let (side, r) = (13usize, 5e-4);
    let mut p = ParticleSet::default();
    let (mut i, mut j) = (vec![], vec![]);
    for c in 0..side * side * side {
        let at = |d: usize| (d as f64) * 0.99e-3;
        let (x, y, z) = (c % side, c / side % side, c / (side * side));
        let k = c as f64;
        p.push(DVec3::new(at(x), at(y), at(z)), r, 2650.0);
        p.vel[c] = DVec3::new((0.7 * k).sin(), (1.3 * k).cos(), (0.3 * k).sin()) * 1e-2;
        p.omega[c] = DVec3::new((1.1 * k).cos(), (0.5 * k).sin(), (0.9 * k).cos()) * 10.0;
        for (ok, step) in [
            (x + 1 < side, 1),
            (y + 1 < side, side),
            (z + 1 < side, side * side),
        ] {
            if ok && i.len() < PAIR_CHUNK {
                i.push(c as u32);
                j.push((c + step) as u32);
            }
        }
    }
    let law = quartz_law();
    let mut pairs = OwnedPairs::new(vec![Spring::default(); i.len()]);
    let decaying = [false; PAIR_CHUNK];
    let mut least = vec![f64::INFINITY; builds.len()];
    let mut sorted = Sorted::default();
    // A chunk takes about 40 µs. Round 0 warms the caches and is not counted; each round
    // times four chunks, so that the least of many rounds is not one lucky chunk.
    for round in 0..16 {
        for (b, &isa) in builds.iter().enumerate() {
            let mut ch = pairs.chunk(&p, &i, &j);
            let start = std::time::Instant::now();
            for _ in 0..4 {
                sort_pairs_with(isa, &ch, true, &decaying, &mut sorted);
                let plain = sorted.plain();
                pairs_with::<false>(isa, &mut ch, plain, &law, 1e-6, &mut PairTotals::default());
            }
            if round > 0 {
                least[b] = least[b].min(start.elapsed().as_secs_f64());
            }
        }
    }
    let mut order: Vec<usize> = (0..builds.len()).collect();
    order.sort_by(|&a, &b| least[a].total_cmp(&least[b]));
    order.into_iter().map(|b| builds[b]).collect()
}

/// The quartz-like Hertz–Mindlin law of [`timed_ranking`] and the tests: E = 70 GPa, ν = 0.3,
/// friction 0.5, damping ratio 0.5, no rolling resistance.
fn quartz_law() -> ContactLaw {
    use crate::dem::materials::{ContactModel, Material};
    let m = Material {
        youngs_modulus_pa: 7e10,
        poisson_ratio: 0.3,
    };
    ContactLaw::new(&PairParameters::new(
        ContactModel::HertzMindlin,
        &m,
        &m,
        0.5,
        0.5,
        0.0,
    ))
}

/// The per-pair arrays of a chunk made outside a contact set ([`timed_ranking`], the tests):
/// no rolling springs, no reference overlaps.
struct OwnedPairs {
    spring: Vec<Spring>,
    force: Vec<DVec3>,
    torque: Vec<DVec3>,
    normal_force: Vec<f64>,
    held: Vec<u8>,
}

impl OwnedPairs {
    /// Pairs with tangential springs `spring`, no results yet, each of which may hold one.
    fn new(spring: Vec<Spring>) -> Self {
        let n = spring.len();
        OwnedPairs {
            spring,
            force: vec![DVec3::ZERO; n],
            torque: vec![DVec3::ZERO; 2 * n],
            normal_force: vec![0.0; n],
            held: vec![u8::MAX; n.div_ceil(8)],
        }
    }

    /// The chunk of pairs `i`–`j` of the particles `p`, over these arrays.
    fn chunk<'a>(&'a mut self, p: &'a ParticleSet, i: &'a [u32], j: &'a [u32]) -> Chunk<'a> {
        Chunk {
            p,
            base: 0,
            i,
            j,
            spring: &mut self.spring,
            rolling: &mut [],
            references: &mut [],
            slots: &[],
            force: &mut self.force,
            torque: &mut self.torque,
            normal_force: &mut self.normal_force,
            held: &mut self.held,
            prefetch: false,
            sums: None,
        }
    }
}

/// Fixes the builds' order for this process; the error says why `GRAINBREAK_KERNEL` is refused
/// (the pair stage would panic with it).
pub fn check_kernel_choice() -> Result<(), String> {
    ranking().map(|_| ())
}

/// The name of the build the pair stage uses: `avx512`, `avx2` or `portable`.
pub fn kernel() -> &'static str {
    Isa::best().name()
}

/// Whether the pair stage uses its AVX-512 build (so the CPU runs AVX-512 F and VL), for the
/// per-particle passes that follow its choice.
pub fn kernel_is_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    return Isa::best() == Isa::Avx512;
    #[cfg(not(target_arch = "x86_64"))]
    false
}

type L = [f64; LANES];

/// Inputs and outputs of one block of pairs, one array per scalar (SI units).
#[derive(Clone, Copy, Default)]
struct Block {
    // Inputs: centre offset `x_a − x_b`, radii, velocities, angular velocities, inertial masses,
    // tangential spring and its stiffness of the previous step.
    d: [L; 3],
    ra: L,
    rb: L,
    va: [L; 3],
    vb: [L; 3],
    oa: [L; 3],
    ob: [L; 3],
    ma: L,
    mb: L,
    shear: [L; 3],
    st_prev: L,
    /// Reference overlap after this step's decay (pairs of fragments being separated; 0 for
    /// plain pairs), m: the law acts on `δ − δ_ref`.
    dref: L,
    // Outputs.
    valid: [bool; LANES],
    force: [L; 3],
    torque_a: [L; 3],
    torque_b: [L; 3],
    normal_force: L,
    st: L,
    elastic: L,
    friction: L,
    viscous: L,
    stiffening: L,
    force_len: L,
    /// Energy released by the decay of the reference overlap, J.
    work: L,
}

/// Constants of the law for one stage.
#[derive(Clone, Copy)]
struct Constants {
    two_e_star: f64,
    eight_g_star: f64,
    damping: f64,
    tangential_damping_ratio: f64,
    friction: f64,
    dt: f64,
}

/// Half the lanes of a block, as many as there are [`W`] in a turn of [`evaluate`]'s loop.
const HALF: usize = LANES / 2;

/// One scalar of the law on two lanes, `l` and `l + HALF`: every operation applies one IEEE
/// operation to each. [`evaluate`] runs the law on `W` over `HALF` turns, which the compiler
/// vectorises four lanes wide on AVX2 with the two lanes' instructions side by side. A loop
/// over single lanes became a loop over the two halves of a block, one after the other: two
/// chains of roots and divisions each waiting on its own previous step, run in turn.
#[derive(Clone, Copy)]
struct W([f64; 2]);

type W3 = [W; 3];

/// A condition on the two lanes of a [`W`].
#[derive(Clone, Copy)]
struct Mask([bool; 2]);

impl W {
    #[inline(always)]
    fn splat(x: f64) -> W {
        W([x; 2])
    }
    #[inline(always)]
    fn map(self, f: impl Fn(f64) -> f64) -> W {
        W([f(self.0[0]), f(self.0[1])])
    }
    #[inline(always)]
    fn zip(self, o: W, f: impl Fn(f64, f64) -> f64) -> W {
        W([f(self.0[0], o.0[0]), f(self.0[1], o.0[1])])
    }
    #[inline(always)]
    fn sqrt(self) -> W {
        self.map(f64::sqrt)
    }
    #[inline(always)]
    fn max0(self) -> W {
        self.map(|x| x.max(0.0))
    }
    #[inline(always)]
    fn gt(self, o: W) -> Mask {
        Mask([self.0[0] > o.0[0], self.0[1] > o.0[1]])
    }
    /// Lanes `l` and `l + HALF` of `v`.
    #[inline(always)]
    fn get(v: &L, l: usize) -> W {
        W([v[l], v[l + HALF]])
    }
    #[inline(always)]
    fn put(self, v: &mut L, l: usize) {
        (v[l], v[l + HALF]) = (self.0[0], self.0[1]);
    }
}

impl Mask {
    /// `a` where the condition holds, else `b`.
    #[inline(always)]
    fn pick(self, a: W, b: W) -> W {
        W([
            if self.0[0] { a.0[0] } else { b.0[0] },
            if self.0[1] { a.0[1] } else { b.0[1] },
        ])
    }
    #[inline(always)]
    fn pick3(self, a: W3, b: W3) -> W3 {
        [0, 1, 2].map(|c| self.pick(a[c], b[c]))
    }
}

macro_rules! lane_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl std::ops::$tr for W {
            type Output = W;
            #[inline(always)]
            fn $f(self, o: W) -> W {
                self.zip(o, |a, b| a $op b)
            }
        }
        impl std::ops::$tr<W> for f64 {
            type Output = W;
            #[inline(always)]
            fn $f(self, o: W) -> W {
                W::splat(self) $op o
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

impl std::ops::Neg for W {
    type Output = W;
    #[inline(always)]
    fn neg(self) -> W {
        self.map(|x| -x)
    }
}

#[inline(always)]
fn dot(a: W3, b: W3) -> W {
    (a[0] * b[0]) + (a[1] * b[1]) + (a[2] * b[2])
}

#[inline(always)]
fn cross(a: W3, b: W3) -> W3 {
    [
        a[1] * b[2] - b[1] * a[2],
        a[2] * b[0] - b[2] * a[0],
        a[0] * b[1] - b[0] * a[1],
    ]
}

/// `v[k] * x` for each component.
#[inline(always)]
fn scale3(v: W3, x: W) -> W3 {
    v.map(|c| c * x)
}

#[inline(always)]
fn get3(v: &[L; 3], l: usize) -> W3 {
    [W::get(&v[0], l), W::get(&v[1], l), W::get(&v[2], l)]
}

#[inline(always)]
fn put3(v: &mut [L; 3], l: usize, x: W3) {
    for (c, x) in v.iter_mut().zip(x) {
        x.put(c, l);
    }
}

#[inline(always)]
fn lane3(v: &[L; 3], l: usize) -> [f64; 3] {
    [v[0][l], v[1][l], v[2][l]]
}

#[inline(always)]
fn set3(v: &mut [L; 3], l: usize, x: [f64; 3]) {
    v[0][l] = x[0];
    v[1][l] = x[1];
    v[2][l] = x[2];
}

/// The law on every lane of `b`; each line mirrors one of `pair_force` and `ContactLaw::force`.
/// `REF`: the pairs have reference overlaps (`b.dref`), else `δ_ref = 0` and the lanes of
/// `b.dref` are not read.
#[inline(always)]
fn evaluate<const REF: bool>(b: &mut Block, c: &Constants) {
    let zero = W::splat(0.0);
    for l in 0..HALF {
        let d = get3(&b.d, l);
        let (ra, rb) = (W::get(&b.ra, l), W::get(&b.rb, l));
        let reach = ra + rb;
        let dist = dot(d, d).sqrt();
        let overlap = reach - dist;
        let inv = 1.0 / dist;
        let n = dist
            .gt(zero)
            .pick3(scale3(d, inv), [zero, zero, W::splat(1.0)]);
        let (la, lb) = (ra - 0.5 * overlap, rb - 0.5 * overlap);
        let ca = [-n[0] * la, -n[1] * la, -n[2] * la];
        let cb = scale3(n, lb);
        let (oa, ob) = (get3(&b.oa, l), get3(&b.ob, l));
        let (wa, wb) = (cross(oa, ca), cross(ob, cb));
        let (va, vb) = (get3(&b.va, l), get3(&b.vb, l));
        let rv: W3 = std::array::from_fn(|k| (va[k] + wa[k]) - (vb[k] + wb[k]));
        let eff = [0, HALF]
            .map(|h| effective_radius_and_mass(b.ra[l + h], b.rb[l + h], b.ma[l + h], b.mb[l + h]));
        let (r_eff, m_eff) = (W(eff.map(|e| e.0)), W(eff.map(|e| e.1)));

        // ContactLaw::force, on δ − δ_ref.
        let delta = if REF {
            overlap - W::get(&b.dref, l)
        } else {
            overlap
        };
        let a = (r_eff * delta).sqrt();
        let sn = c.two_e_star * a;
        let fn_el = (2.0 / 3.0) * sn * delta;
        let st = c.eight_g_star * a;
        let e_n = 0.4 * fn_el * delta;
        let gamma_n = c.damping * (sn * m_eff).sqrt();
        let gamma_t = gamma_n * W::splat(c.tangential_damping_ratio);
        let vn = dot(rv, n);
        let fn_total = (fn_el - gamma_n * vn).max0();
        let dt = W::splat(c.dt);
        let visc = -(fn_total - fn_el) * vn * dt;
        let vt: W3 = std::array::from_fn(|k| rv[k] - n[k] * vn);

        let old = get3(&b.shear, l);
        let odn = dot(old, n);
        let s1: W3 = std::array::from_fn(|k| old[k] - n[k] * odn);
        let (l_old2, l_new2) = (dot(old, old), dot(s1, s1));
        let scale = (l_old2 / l_new2).sqrt();
        let s2 = l_new2.gt(zero).pick3(scale3(s1, scale), s1);
        let s_rot2 = dot(s2, s2);
        let stiffening = 0.5 * (st - W::get(&b.st_prev, l)) * s_rot2;
        let s3: W3 = std::array::from_fn(|k| s2[k] + vt[k] * dt);
        let trial: W3 = std::array::from_fn(|k| -st * s3[k] - gamma_t * vt[k]);
        let ft_max = c.friction * fn_total;
        let trial2 = dot(trial, trial);
        let sliding = trial2.gt(ft_max * ft_max);

        // Sliding: the force is capped, the spring keeps what the cap leaves after the dashpot.
        let trial_len = trial2.sqrt();
        let cap = ft_max / trial_len;
        let f_slide = trial_len.gt(zero).pick3(scale3(trial, cap), [zero; 3]);
        let minus_inv_st = -1.0 / st;
        let s_slide = st.gt(zero).pick3(
            std::array::from_fn(|k| (f_slide[k] + gamma_t * vt[k]) * minus_inv_st),
            [zero; 3],
        );
        let fric_slide =
            0.0 + (-dot(f_slide, vt) * dt - 0.5 * st * (dot(s_slide, s_slide) - s_rot2));
        let visc_stick = visc + gamma_t * dot(vt, vt) * dt;

        let ft = sliding.pick3(f_slide, trial);
        let mut s = sliding.pick3(s_slide, s3);
        let mut force: W3 = std::array::from_fn(|k| n[k] * fn_total + ft[k]);
        let (mut st, mut fn_total, mut elastic) = (st, fn_total, e_n + 0.5 * st * dot(s, s));
        let (mut friction, mut viscous) = (
            sliding.pick(fric_slide, zero),
            sliding.pick(visc, visc_stick),
        );
        let mut stiffening = stiffening;
        if REF {
            // Inside the reference overlap (`δ − δ_ref ≤ 0`): no force, the spring forgotten.
            // Not inside: the scalar law's `!(δ ≤ 0)`, NaN included.
            let pressed = Mask(delta.0.map(|d| d > 0.0 || d.is_nan()));
            s = pressed.pick3(s, [zero; 3]);
            force = pressed.pick3(force, [zero; 3]);
            [st, fn_total, elastic, friction, viscous, stiffening] =
                [st, fn_total, elastic, friction, viscous, stiffening]
                    .map(|x| pressed.pick(x, zero));
        }
        let minus = force.map(|f| -f);
        let ta = cross(ca, force);
        let tb = cross(cb, minus);

        let valid = overlap.gt(zero);
        (b.valid[l], b.valid[l + HALF]) = (valid.0[0], valid.0[1]);
        put3(&mut b.shear, l, s);
        st.put(&mut b.st, l);
        put3(&mut b.force, l, force);
        put3(&mut b.torque_a, l, ta.map(|x| x + zero));
        put3(&mut b.torque_b, l, tb.map(|x| x - zero));
        fn_total.put(&mut b.normal_force, l);
        elastic.put(&mut b.elastic, l);
        friction.put(&mut b.friction, l);
        viscous.put(&mut b.viscous, l);
        stiffening.put(&mut b.stiffening, l);
        dot(force, force).sqrt().put(&mut b.force_len, l);
    }
}

/// [`Chunk::slots`] of a pair without a reference overlap.
pub(super) const NO_REFERENCE: u16 = u16::MAX;

/// Fills `slots` (one per pair of the chunk whose first pair is `base`) with the index into
/// `references` (sorted by pair) of each pair's reference overlap, [`NO_REFERENCE`] where it
/// has none: one load per decaying pair instead of a binary search (docs/performance.md,
/// section 5).
pub(super) fn index_references(references: &[Reference], base: usize, slots: &mut [u16]) {
    slots.fill(NO_REFERENCE);
    for (r, e) in references.iter().enumerate() {
        slots[e.pair as usize - base] = r as u16;
    }
}

/// Where one chunk of pairs reads its particles and writes its results.
pub(super) struct Chunk<'a> {
    /// The particles.
    pub p: &'a ParticleSet,
    /// Index of the chunk's first pair in the whole list.
    pub base: usize,
    /// First particle of each pair of the chunk.
    pub i: &'a [u32],
    /// Second particle of each pair of the chunk.
    pub j: &'a [u32],
    /// Tangential spring of each pair of the chunk.
    pub spring: &'a mut [Spring],
    /// Rolling spring of each pair of the chunk (empty when rolling resistance is off).
    pub rolling: &'a mut [DVec3],
    /// The chunk's reference overlaps, by pair (global pair indices).
    pub references: &'a mut [Reference],
    /// Index into `references` of each pair's reference overlap ([`NO_REFERENCE`] where it has
    /// none; see [`index_references`]); empty when `references` is.
    pub slots: &'a [u16],
    /// Force on `i`, N.
    pub force: &'a mut [DVec3],
    /// Torques on `i` (`2k`) and `j` (`2k + 1`), N m.
    pub torque: &'a mut [DVec3],
    /// Normal force magnitude, N.
    pub normal_force: &'a mut [f64],
    /// Bit `k % 8` of byte `k / 8`: pair `k` may hold a force or a history. Zero only where
    /// the pair is clear, so the pairs apart whose bit is zero need not be cleared again.
    pub held: &'a mut [u8],
    /// The sort prefetches the data of each pair's second particle (the list is out of the
    /// cache). Changes the speed only.
    pub prefetch: bool,
    /// The particles' sums the chunk's results go to, whose entries of each pair's second
    /// particle the sort prefetches with its data.
    pub sums: Option<&'a Sums>,
}

impl Chunk<'_> {
    /// Index into `references` of chunk pair `k`'s reference overlap, if it has one.
    #[inline]
    pub fn reference_of(&self, k: usize) -> Option<usize> {
        match self.slots.get(k) {
            Some(&r) if r != NO_REFERENCE => Some(r as usize),
            _ => None,
        }
    }

    /// Forgets pair `k`: no force, no history.
    #[inline(always)]
    pub fn clear(&mut self, k: usize) {
        self.spring[k] = Spring::default();
        if let Some(m) = self.rolling.get_mut(k) {
            *m = DVec3::ZERO;
        }
        if let Some(r) = self.reference_of(k) {
            self.references[r] = Reference {
                pair: self.references[r].pair,
                ..Default::default()
            };
        }
        self.force[k] = DVec3::ZERO;
        self.torque[2 * k] = DVec3::ZERO;
        self.torque[2 * k + 1] = DVec3::ZERO;
        self.normal_force[k] = 0.0;
    }
}

/// Copies the inputs of pairs `block` (chunk indices, at most [`LANES`]) into the lanes of `b`,
/// one load per scalar.
#[inline(always)]
fn stage_scalar(b: &mut Block, ch: &Chunk, block: &[u16]) {
    let p = ch.p;
    let put = |v: &mut [L; 3], l: usize, x: DVec3| set3(v, l, x.to_array());
    for (l, &k) in block.iter().enumerate() {
        let k = k as usize;
        let (a, bb) = (ch.i[k] as usize, ch.j[k] as usize);
        put(&mut b.d, l, p.pos[a] - p.pos[bb]);
        b.ra[l] = p.radius[a];
        b.rb[l] = p.radius[bb];
        put(&mut b.va, l, p.vel[a]);
        put(&mut b.vb, l, p.vel[bb]);
        put(&mut b.oa, l, p.omega[a]);
        put(&mut b.ob, l, p.omega[bb]);
        b.ma[l] = p.inertial_mass[a];
        b.mb[l] = p.inertial_mass[bb];
        put(&mut b.shear, l, ch.spring[k].shear);
        b.st_prev[l] = ch.spring[k].tangential_stiffness;
    }
}

/// Components x, y, z of the four `DVec3` at `v[idx]`, one register each (lane `l` from
/// `idx[l]`): x and y of each element in one 16-byte load, then two unpacks.
///
/// # Safety
/// The CPU must support AVX2; every index must lie inside the array at `v`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn columns4(v: *const DVec3, idx: [usize; 4]) -> [std::arch::x86_64::__m256d; 3] {
    use std::arch::x86_64::*;
    // SAFETY: the caller's contract; `DVec3` is three `f64` in order (`repr(C)`).
    unsafe {
        let e = |l: usize| v.add(idx[l]).cast::<f64>();
        let halves =
            |lo: __m128d, hi: __m128d| _mm256_insertf128_pd::<1>(_mm256_castpd128_pd256(lo), hi);
        // [x0 y0 | x2 y2] and [x1 y1 | x3 y3].
        let even = halves(_mm_loadu_pd(e(0)), _mm_loadu_pd(e(2)));
        let odd = halves(_mm_loadu_pd(e(1)), _mm_loadu_pd(e(3)));
        let z = |a: usize, b: usize| _mm_loadh_pd(_mm_load_sd(e(a).add(2)), e(b).add(2));
        [
            _mm256_unpacklo_pd(even, odd),
            _mm256_unpackhi_pd(even, odd),
            halves(z(0, 1), z(2, 3)),
        ]
    }
}

/// The four `f64` at `v[idx]` in one register.
///
/// # Safety
/// The CPU must support AVX2; every index must lie inside the array at `v`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn scalars4(v: *const f64, idx: [usize; 4]) -> std::arch::x86_64::__m256d {
    use std::arch::x86_64::*;
    // SAFETY: the caller's contract.
    unsafe {
        let two = |a: usize, b: usize| _mm_loadh_pd(_mm_load_sd(v.add(idx[a])), v.add(idx[b]));
        _mm256_insertf128_pd::<1>(_mm256_castpd128_pd256(two(0, 1)), two(2, 3))
    }
}

/// The transpose of a 4 × 4 matrix of `f64` held as four rows (its own inverse): lanes of
/// records to records of lanes and back.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn transpose4(r: [std::arch::x86_64::__m256d; 4]) -> [std::arch::x86_64::__m256d; 4] {
    use std::arch::x86_64::*;
    // [r0₀ r1₀ | r0₂ r1₂], [r0₁ r1₁ | r0₃ r1₃], and the same of rows 2 and 3.
    let (lo01, hi01) = (
        _mm256_unpacklo_pd(r[0], r[1]),
        _mm256_unpackhi_pd(r[0], r[1]),
    );
    let (lo23, hi23) = (
        _mm256_unpacklo_pd(r[2], r[3]),
        _mm256_unpackhi_pd(r[2], r[3]),
    );
    [
        _mm256_permute2f128_pd::<0x20>(lo01, lo23),
        _mm256_permute2f128_pd::<0x20>(hi01, hi23),
        _mm256_permute2f128_pd::<0x31>(lo01, lo23),
        _mm256_permute2f128_pd::<0x31>(hi01, hi23),
    ]
}

/// [`stage_scalar`] for a full block with AVX2, four lanes at a time: each particle vector is
/// read two components per load and rearranged by shuffles, each spring (32 bytes) in one
/// load and a 4 × 4 transpose.
///
/// # Safety
/// The CPU must support AVX2, `block` must hold [`LANES`] indices of pairs of `ch`, and the
/// pairs' particles must be in `ch.p` (as every pair of the list is).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn stage_avx2(b: &mut Block, ch: &Chunk, block: &[u16]) {
    use std::arch::x86_64::*;
    let p = ch.p;
    debug_assert_eq!(block.len(), LANES);
    debug_assert!(block.iter().all(|&k| (k as usize) < ch.i.len()));
    // SAFETY: the pair indices are below the chunk's length and its particle indices below the
    // particle count (the caller's contract), so every load lies inside its array; `b`'s
    // arrays hold LANES f64 each and `h + 4 <= LANES`.
    unsafe {
        for h in (0..LANES).step_by(4) {
            let k: [usize; 4] = std::array::from_fn(|l| block[h + l] as usize);
            let ia = k.map(|k| ch.i[k] as usize);
            let ib = k.map(|k| ch.j[k] as usize);
            let put = |dst: &mut L, v: __m256d| _mm256_storeu_pd(dst.as_mut_ptr().add(h), v);
            let (xa, xb) = (columns4(p.pos.as_ptr(), ia), columns4(p.pos.as_ptr(), ib));
            let (va, vb) = (columns4(p.vel.as_ptr(), ia), columns4(p.vel.as_ptr(), ib));
            let (oa, ob) = (
                columns4(p.omega.as_ptr(), ia),
                columns4(p.omega.as_ptr(), ib),
            );
            for c in 0..3 {
                put(&mut b.d[c], _mm256_sub_pd(xa[c], xb[c]));
                put(&mut b.va[c], va[c]);
                put(&mut b.vb[c], vb[c]);
                put(&mut b.oa[c], oa[c]);
                put(&mut b.ob[c], ob[c]);
            }
            put(&mut b.ra, scalars4(p.radius.as_ptr(), ia));
            put(&mut b.rb, scalars4(p.radius.as_ptr(), ib));
            put(&mut b.ma, scalars4(p.inertial_mass.as_ptr(), ia));
            put(&mut b.mb, scalars4(p.inertial_mass.as_ptr(), ib));
            // Springs [sx sy sz st], one row each: transposed to one register per scalar.
            let rows = k.map(|k| _mm256_loadu_pd(ch.spring.as_ptr().add(k).cast()));
            let [x, y, z, st] = transpose4(rows);
            put(&mut b.shear[0], x);
            put(&mut b.shear[1], y);
            put(&mut b.shear[2], z);
            put(&mut b.st_prev, st);
        }
    }
}

/// Stores the x, y, z registers `c` (lane `l` for `v[idx[l]]`) to the four `DVec3` at
/// `v[idx]`: the inverse of [`columns4`].
///
/// # Safety
/// The CPU must support AVX2; every index must lie inside the array at `v`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn put_columns4(v: *mut DVec3, idx: [usize; 4], c: [std::arch::x86_64::__m256d; 3]) {
    use std::arch::x86_64::*;
    // SAFETY: the caller's contract; `DVec3` is three `f64` in order (`repr(C)`).
    unsafe {
        let e = |l: usize| v.add(idx[l]).cast::<f64>();
        // [x0 y0 | x2 y2] and [x1 y1 | x3 y3].
        let (even, odd) = (
            _mm256_unpacklo_pd(c[0], c[1]),
            _mm256_unpackhi_pd(c[0], c[1]),
        );
        _mm_storeu_pd(e(0), _mm256_castpd256_pd128(even));
        _mm_storeu_pd(e(2), _mm256_extractf128_pd::<1>(even));
        _mm_storeu_pd(e(1), _mm256_castpd256_pd128(odd));
        _mm_storeu_pd(e(3), _mm256_extractf128_pd::<1>(odd));
        let (z01, z23) = (
            _mm256_castpd256_pd128(c[2]),
            _mm256_extractf128_pd::<1>(c[2]),
        );
        _mm_storel_pd(e(0).add(2), z01);
        _mm_storeh_pd(e(1).add(2), z01);
        _mm_storel_pd(e(2).add(2), z23);
        _mm_storeh_pd(e(3).add(2), z23);
    }
}

/// [`unstage_scalar`] with AVX2, four lanes at a time, for a full block whose pairs all
/// overlap (a block with a pair apart takes the scalar path).
///
/// # Safety
/// The CPU must support AVX2 and `block` must hold [`LANES`] indices of pairs of `ch`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn unstage_avx2(b: &Block, ch: &mut Chunk, block: &[u16]) {
    use std::arch::x86_64::*;
    debug_assert_eq!(block.len(), LANES);
    if !b.valid.iter().all(|&v| v) {
        return unstage_scalar(b, ch, block);
    }
    debug_assert!(block.iter().all(|&k| (k as usize) < ch.i.len()));
    // SAFETY: the pair indices are below the chunk's length (the caller's contract) and the
    // chunk's arrays hold one entry per pair (two torques), so every store lies inside its
    // array; `b`'s arrays hold LANES f64 each and `h + 4 <= LANES`.
    unsafe {
        for h in (0..LANES).step_by(4) {
            let k: [usize; 4] = std::array::from_fn(|l| block[h + l] as usize);
            let get = |v: &L| _mm256_loadu_pd(v.as_ptr().add(h));
            let get3 = |v: &[L; 3]| [get(&v[0]), get(&v[1]), get(&v[2])];
            put_columns4(ch.force.as_mut_ptr(), k, get3(&b.force));
            put_columns4(ch.torque.as_mut_ptr(), k.map(|k| 2 * k), get3(&b.torque_a));
            put_columns4(
                ch.torque.as_mut_ptr(),
                k.map(|k| 2 * k + 1),
                get3(&b.torque_b),
            );
            // Springs [sx sy sz st], one row each: the transpose of the lanes.
            let [x, y, z] = get3(&b.shear);
            let rows = transpose4([x, y, z, get(&b.st)]);
            for (&k, row) in k.iter().zip(rows) {
                _mm256_storeu_pd(ch.spring.as_mut_ptr().add(k).cast(), row);
            }
            for (l, &k) in k.iter().enumerate() {
                ch.normal_force[k] = b.normal_force[h + l];
            }
        }
    }
}

/// Writes the results of the lanes of `b` to pairs `block` of the chunk (the inverse of
/// [`stage_scalar`]); a lane whose pair does not overlap clears the pair instead.
#[inline(always)]
fn unstage_scalar(b: &Block, ch: &mut Chunk, block: &[u16]) {
    for (l, &k) in block.iter().enumerate() {
        let k = k as usize;
        if !b.valid[l] {
            ch.clear(k);
            continue;
        }
        let v3 = |v: &[L; 3]| DVec3::from_array(lane3(v, l));
        ch.spring[k] = Spring {
            shear: v3(&b.shear),
            tangential_stiffness: b.st[l],
        };
        ch.force[k] = v3(&b.force);
        ch.torque[2 * k] = v3(&b.torque_a);
        ch.torque[2 * k + 1] = v3(&b.torque_b);
        ch.normal_force[k] = b.normal_force[l];
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn pairs_body<const REF: bool>(
    ch: &mut Chunk,
    idx: &[u16],
    law: &ContactLaw,
    dt: f64,
    t: &mut PairTotals,
    stage_full: impl Fn(&mut Block, &Chunk, &[u16]),
    unstage_full: impl Fn(&Block, &mut Chunk, &[u16]),
) {
    let c = Constants {
        two_e_star: 2.0 * law.params.e_star,
        eight_g_star: 8.0 * law.params.g_star,
        damping: law.damping,
        tangential_damping_ratio: law.tangential_damping_ratio,
        friction: law.params.friction,
        dt,
    };
    let mut b = Block::default();
    // The decayed reference overlaps of the block's pairs (REF), written back after the law.
    let mut decayed = [(0, ContactHistory::default()); LANES];
    // The sums in locals, kept in registers. Stored to `t` at every pair, as they were, they
    // made some builds of this same code take 15–20 % longer in the pair stage, with the
    // samples on the add after the store: likely a load of the block's lanes 4 KiB from `t`
    // waiting on those stores, depending on where the stack frames fell.
    let mut sum = *t;
    for block in idx.chunks(LANES) {
        // A last partial block takes the scalar copies.
        let full = block.len() == LANES;
        if full {
            stage_full(&mut b, ch, block);
        } else {
            stage_scalar(&mut b, ch, block);
        }
        if REF {
            decay_references(&mut b, ch, block, &law.params, &mut decayed);
        }
        evaluate::<REF>(&mut b, &c);
        if REF {
            for (l, (r, h)) in decayed.iter().enumerate().take(block.len()) {
                if b.valid[l] {
                    let e = &mut ch.references[*r];
                    (e.delta_ref, e.delta_ref_step, e.force_cap_n) =
                        (h.delta_ref, h.delta_ref_step, h.force_cap_n);
                }
            }
        }
        if full {
            unstage_full(&b, ch, block);
        } else {
            unstage_scalar(&b, ch, block);
        }
        for l in 0..block.len() {
            if REF && b.valid[l] {
                sum.reference_j += b.work[l];
            }
            let touching = b.normal_force[l] > 0.0 || lane3(&b.force, l) != [0.0; 3];
            if b.valid[l] && touching {
                // Contacts of fragments still being separated are not contacts yet.
                sum.touching += if REF { (b.dref[l] == 0.0) as usize } else { 1 };
                sum.elastic_j += b.elastic[l];
                sum.friction_j += b.friction[l];
                sum.viscous_j += b.viscous[l];
                sum.stiffening_j += b.stiffening[l];
                sum.force_sum_n += b.force_len[l];
            }
        }
    }
    *t = sum;
}

/// This step's decay of the reference overlaps of pairs `block` (staged in `b`), as
/// `ContactLaw::force` does it before the law: into `b.dref` and `b.work`, and into `decayed`
/// (index into the chunk's references, decayed history) for the write-back. A pair apart is
/// left as it was (the law does not run on it; it is cleared).
#[inline(always)]
fn decay_references(
    b: &mut Block,
    ch: &Chunk,
    block: &[u16],
    params: &PairParameters,
    decayed: &mut [(usize, ContactHistory); LANES],
) {
    for (l, &k) in block.iter().enumerate() {
        let r = ch
            .reference_of(k as usize)
            .expect("a pair in a reference overlap has one");
        let e = &ch.references[r];
        let mut h = ContactHistory {
            delta_ref: e.delta_ref,
            delta_ref_step: e.delta_ref_step,
            force_cap_n: e.force_cap_n,
            ..Default::default()
        };
        // The overlap and effective radius as `pair_force` and `evaluate` compute them.
        let d = DVec3::from_array(lane3(&b.d, l));
        let overlap = (b.ra[l] + b.rb[l]) - d.length_squared().sqrt();
        let (r_eff, _) = effective_radius_and_mass(b.ra[l], b.rb[l], b.ma[l], b.mb[l]);
        b.work[l] = if overlap > 0.0 && h.delta_ref > 0.0 {
            decay_reference_overlap(params, overlap, r_eff, &mut h)
        } else {
            0.0
        };
        b.dref[l] = h.delta_ref;
        decayed[l] = (r, h);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn pairs_avx2<const REF: bool>(
    ch: &mut Chunk,
    idx: &[u16],
    law: &ContactLaw,
    dt: f64,
    t: &mut PairTotals,
) {
    // SAFETY: this function runs only where the CPU has AVX2; the body passes full blocks of
    // pairs of `ch`.
    let stage = |b: &mut Block, ch: &Chunk, block: &[u16]| unsafe { stage_avx2(b, ch, block) };
    // SAFETY: as above.
    let unstage = |b: &Block, ch: &mut Chunk, block: &[u16]| unsafe { unstage_avx2(b, ch, block) };
    pairs_body::<REF>(ch, idx, law, dt, t, stage, unstage)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx2")]
fn pairs_avx512<const REF: bool>(
    ch: &mut Chunk,
    idx: &[u16],
    law: &ContactLaw,
    dt: f64,
    t: &mut PairTotals,
) {
    // SAFETY: this function runs only where the CPU has AVX-512F and VL (and so AVX2); the body
    // passes full blocks of pairs of `ch`.
    let stage = |b: &mut Block, ch: &Chunk, block: &[u16]| unsafe { stage_avx2(b, ch, block) };
    // SAFETY: as above.
    let unstage = |b: &Block, ch: &mut Chunk, block: &[u16]| unsafe { unstage_avx2(b, ch, block) };
    pairs_body::<REF>(ch, idx, law, dt, t, stage, unstage)
}

/// Evaluates the plain Hertz–Mindlin pairs `idx` (indices into the chunk, all overlapping,
/// `δ_ref = 0`, no rolling resistance), writes their results and adds to `t` in the order of
/// `idx`.
pub(super) fn plain_pairs(
    ch: &mut Chunk,
    idx: &[u16],
    law: &ContactLaw,
    dt: f64,
    t: &mut PairTotals,
) {
    pairs_with::<false>(Isa::best(), ch, idx, law, dt, t)
}

/// [`plain_pairs`] for pairs in a reference overlap (fragments being separated; each has an
/// entry in the chunk's references): decays it first, as `ContactLaw::force` does, and writes
/// it back.
pub(super) fn reference_pairs(
    ch: &mut Chunk,
    idx: &[u16],
    law: &ContactLaw,
    dt: f64,
    t: &mut PairTotals,
) {
    pairs_with::<true>(Isa::best(), ch, idx, law, dt, t)
}

/// [`plain_pairs`] (`REF` false) or [`reference_pairs`] with the build `isa`, which must be
/// one this CPU runs.
fn pairs_with<const REF: bool>(
    isa: Isa,
    ch: &mut Chunk,
    idx: &[u16],
    law: &ContactLaw,
    dt: f64,
    t: &mut PairTotals,
) {
    assert!(isa.runs(), "{isa:?} does not run here");
    match isa {
        Isa::Portable => pairs_body::<REF>(ch, idx, law, dt, t, stage_scalar, unstage_scalar),
        // SAFETY: the CPU supports AVX2, checked just above.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { pairs_avx2::<REF>(ch, idx, law, dt, t) },
        // SAFETY: the CPU supports AVX-512F and VL (and so AVX2), checked just above.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { pairs_avx512::<REF>(ch, idx, law, dt, t) },
    }
}

/// The pairs of one chunk sorted by what the force stage does with them: chunk indices, each
/// list in pair order.
pub(super) struct Sorted {
    lists: [[u16; PAIR_CHUNK]; 3],
    len: [usize; 3],
    /// The overlapping pairs, as [`Chunk::held`]'s bits: what those bits are after the stage.
    pub near: [u8; PAIR_CHUNK / 8],
}

impl Default for Sorted {
    fn default() -> Self {
        Sorted {
            lists: [[0; PAIR_CHUNK]; 3],
            len: [0; 3],
            near: [0; PAIR_CHUNK / 8],
        }
    }
}

impl Sorted {
    /// Overlapping pairs for the lane kernel.
    pub fn plain(&self) -> &[u16] {
        &self.lists[0][..self.len[0]]
    }
    /// Overlapping pairs for the scalar law (reference overlap, rolling resistance, linear law).
    pub fn special(&self) -> &[u16] {
        &self.lists[1][..self.len[1]]
    }
    /// Pairs apart that may hold a force or a history ([`Chunk::held`]).
    pub fn apart(&self) -> &[u16] {
        &self.lists[2][..self.len[2]]
    }
}

/// Bit `k % 8` of byte `k / 8`: how [`Chunk::held`] and [`Sorted::near`] hold one flag per pair.
#[inline(always)]
pub(super) fn bit(bits: &[u8], k: usize) -> bool {
    bits[k / 8] >> (k % 8) & 1 == 1
}

/// Sorts pairs `from..` of the chunk, one at a time and without branches (so neither law
/// mispredicts a branch per pair), and sets their bits of `s.near`. `simple`: the lane kernel
/// applies to the model; `decaying[k]`: pair `k` is inside a reference overlap.
#[inline(always)]
fn sort_pairs_from(ch: &Chunk, simple: bool, decaying: &[bool], from: usize, s: &mut Sorted) {
    let p = ch.p;
    for (k, &dec) in decaying.iter().enumerate().take(ch.i.len()).skip(from) {
        let (a, b) = (ch.i[k] as usize, ch.j[k] as usize);
        let reach = p.radius[a] + p.radius[b];
        let near = (p.pos[a] - p.pos[b]).length_squared() < reach * reach;
        let held = bit(ch.held, k);
        let simple = simple && !dec;
        for (list, go) in [near && simple, near && !simple, !near && held]
            .into_iter()
            .enumerate()
        {
            s.lists[list][s.len[list]] = k as u16;
            s.len[list] += go as usize;
        }
        let bit = 1 << (k % 8);
        s.near[k / 8] = (s.near[k / 8] & !bit) | if near { bit } else { 0 };
    }
}

/// Shuffle controls that pack the 16-bit lanes of an 8-lane vector picked by a mask (bit `l`
/// for lane `l`) to the front, in order: what AVX-512's compressed store does, for AVX2.
#[cfg(target_arch = "x86_64")]
const COMPRESS_U16: [[u8; 16]; 256] = {
    let mut t = [[0x80u8; 16]; 256];
    let mut m = 0;
    while m < 256 {
        let (mut out, mut l) = (0, 0);
        while l < 8 {
            if (m >> l) & 1 == 1 {
                t[m][2 * out] = 2 * l as u8;
                t[m][2 * out + 1] = 2 * l as u8 + 1;
                out += 1;
            }
            l += 1;
        }
        m += 1;
    }
    t
};

/// Pairs ahead of the AVX2 sort whose second particle's data it fetches into the cache where
/// [`Chunk::prefetch`] says so. On 1,000,000 grains this took the pair stage from 30.3 to 23.0 s
/// per 200 steps on the Zen 5 host (docs/performance.md).
const SORT_AHEAD: usize = 128;

/// [`sort_pairs_from`] eight pairs at a time with AVX2: positions and radii loaded four lanes
/// at a time ([`columns4`], [`scalars4`]), one comparison per four, and the indices packed
/// into the three lists by a shuffle from [`COMPRESS_U16`].
///
/// # Safety
/// The CPU must support AVX2; the pairs' particles must be in `ch.p`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sort_pairs_avx2<const PREFETCH: bool>(
    ch: &Chunk,
    simple: bool,
    decaying: &[bool],
    s: &mut Sorted,
) {
    use std::arch::x86_64::*;
    let p = ch.p;
    let n = ch.i.len();
    let full = n - n % LANES;
    debug_assert!(decaying.len() >= n && n <= PAIR_CHUNK);
    // What the sort and the staging read of particle `k`.
    let fetch = |k: u32| {
        let k = k as usize;
        prefetch(&p.pos, k);
        prefetch(&p.radius, k);
        prefetch(&p.vel, k);
        prefetch(&p.omega, k);
        prefetch(&p.inertial_mass, k);
        if let Some(sums) = ch.sums {
            sums.prefetch(k);
        }
    };
    // SAFETY: `k0 + LANES <= n` for the reads of `i`, `j` and `decaying`; the particle indices
    // of the pair list are below the particle count, so every load lies in its array. Before
    // the block at `k0` each list holds at most `k0` indices, so its 16-byte store ends at
    // most at `k0 + LANES <= n <= PAIR_CHUNK`.
    unsafe {
        let lane = _mm_setr_epi16(0, 1, 2, 3, 4, 5, 6, 7);
        for k0 in (0..full).step_by(LANES) {
            let mut near = 0u32;
            if PREFETCH {
                // The second particles of the pairs ahead, scattered in memory where the first
                // ones are in order: their data are fetched for this sort and for the staging.
                let ahead = ch.j.get(k0 + SORT_AHEAD..k0 + SORT_AHEAD + LANES);
                ahead.unwrap_or_default().iter().copied().for_each(fetch);
                // The first particle ahead, and this block's springs (two to a line), for the
                // staging after the sort: streams the hardware did not fetch in time (on a
                // million grains the pair stage took 11.0 s per 200 steps against 12.0).
                if let Some(&a) = ch.i.get(k0 + SORT_AHEAD) {
                    fetch(a);
                }
                for q in (0..LANES).step_by(2) {
                    prefetch(&ch.spring[..], k0 + q);
                }
            }
            for h in (0..LANES).step_by(4) {
                let ia: [usize; 4] = std::array::from_fn(|l| ch.i[k0 + h + l] as usize);
                let ib: [usize; 4] = std::array::from_fn(|l| ch.j[k0 + h + l] as usize);
                let (xa, xb) = (columns4(p.pos.as_ptr(), ia), columns4(p.pos.as_ptr(), ib));
                // (x² + y²) + z², as `DVec3::length_squared`, so the lists are those of the
                // scalar sort.
                let mut d2 = _mm256_setzero_pd();
                for c in 0..3 {
                    let d = _mm256_sub_pd(xa[c], xb[c]);
                    let dd = _mm256_mul_pd(d, d);
                    d2 = if c == 0 { dd } else { _mm256_add_pd(d2, dd) };
                }
                let reach = _mm256_add_pd(
                    scalars4(p.radius.as_ptr(), ia),
                    scalars4(p.radius.as_ptr(), ib),
                );
                let lt = _mm256_cmp_pd::<_CMP_LT_OQ>(d2, _mm256_mul_pd(reach, reach));
                near |= (_mm256_movemask_pd(lt) as u32) << h;
            }
            let dec = _mm_loadl_epi64(decaying.as_ptr().add(k0).cast());
            // A `bool` is 0 or 1: lanes equal to zero are not decaying.
            let calm = _mm_movemask_epi8(_mm_cmpeq_epi8(dec, _mm_setzero_si128())) as u32 & 0xff;
            let easy = if simple { calm } else { 0 };
            let ks = _mm_add_epi16(_mm_set1_epi16(k0 as i16), lane);
            let held = ch.held[k0 / 8] as u32;
            s.near[k0 / 8] = near as u8;
            for (list, mask) in [near & easy, near & !easy & 0xff, !near & held]
                .into_iter()
                .enumerate()
            {
                let control = _mm_loadu_si128(COMPRESS_U16[mask as usize].as_ptr().cast());
                let at = s.lists[list].as_mut_ptr().add(s.len[list]);
                _mm_storeu_si128(at.cast(), _mm_shuffle_epi8(ks, control));
                s.len[list] += mask.count_ones() as usize;
            }
        }
    }
    sort_pairs_from(ch, simple, decaying, full, s);
}

/// Sorts the pairs of a chunk into `s` (emptied first): overlapping ones for the lane kernel
/// where `simple` (the model is plain Hertz–Mindlin) and the pair is not `decaying` (inside a
/// reference overlap, by chunk index), other overlapping ones for the scalar law, and the rest.
pub(super) fn sort_pairs(ch: &Chunk, simple: bool, decaying: &[bool], s: &mut Sorted) {
    sort_pairs_with(Isa::best(), ch, simple, decaying, s)
}

/// [`sort_pairs`] with the build `isa`, which must be one this CPU runs.
fn sort_pairs_with(isa: Isa, ch: &Chunk, simple: bool, decaying: &[bool], s: &mut Sorted) {
    assert!(isa.runs(), "{isa:?} does not run here");
    s.len = [0; 3];
    match isa {
        Isa::Portable => sort_pairs_from(ch, simple, decaying, 0, s),
        // SAFETY: the CPU supports AVX2 (both builds need it), checked just above; the chunk's
        // pairs are pairs of its particle set. The prefetching sort is a build of its own, so
        // that the other keeps its code.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 | Isa::Avx512 => unsafe {
            if ch.prefetch {
                sort_pairs_avx2::<true>(ch, simple, decaying, s)
            } else {
                sort_pairs_avx2::<false>(ch, simple, decaying, s)
            }
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::contact::pair_force;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Random overlapping pairs in every regime (new, sticking, sliding, separating fast).
    fn pairs(n: usize, seed: u64) -> (ParticleSet, Vec<u32>, Vec<u32>, Vec<Spring>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut p = ParticleSet::default();
        let (mut i, mut j, mut h) = (vec![], vec![], vec![]);
        let mut v3 = |s: f64| {
            DVec3::new(
                rng.random_range(-s..s),
                rng.random_range(-s..s),
                rng.random_range(-s..s),
            )
        };
        for k in 0..n {
            let ra = 1e-4 * (1.0 + 9.0 * v3(1.0).x.abs());
            let rb = 1e-4 * (1.0 + 9.0 * v3(1.0).x.abs());
            let dir = v3(1.0).normalize_or(DVec3::Z);
            let overlap = (ra + rb) * 0.02 * v3(1.0).x.abs();
            let xa = v3(1e-2);
            let a = p.push(xa, ra, 2650.0) as u32;
            let b = p.push(xa - dir * (ra + rb - overlap), rb, 2650.0) as u32;
            for q in [a as usize, b as usize] {
                p.vel[q] = v3(if k % 3 == 0 { 1.0 } else { 1e-3 });
                p.omega[q] = v3(10.0);
            }
            i.push(a);
            j.push(b);
            h.push(Spring {
                shear: if k % 4 == 0 { DVec3::ZERO } else { v3(overlap) },
                tangential_stiffness: if k % 4 == 0 { 0.0 } else { v3(1e5).x.abs() },
            });
        }
        (p, i, j, h)
    }

    /// [`pairs`] with pair `gone` moved apart.
    fn pairs_one_apart(
        n: usize,
        seed: u64,
        gone: usize,
    ) -> (ParticleSet, Vec<u32>, Vec<u32>, Vec<Spring>) {
        let (mut p, i, j, h) = pairs(n, seed);
        p.pos[j[gone] as usize] += DVec3::new(0.0, 0.0, 1.0);
        (p, i, j, h)
    }

    #[test]
    fn lanes_equal_the_scalar_law_to_the_bit() {
        let law = quartz_law();
        let n = 3 * LANES + 5;
        // One pair of a full block apart (the kernel must clear it, and the vector
        // write-back must give that block to the scalar one).
        let gone = LANES + 3;
        let (p, i, j, h0) = pairs_one_apart(n, 7, gone);
        let idx: Vec<u16> = (0..n as u16).collect();
        type Kernel<'k> = &'k dyn Fn(&mut Chunk, &[u16], &ContactLaw, f64, &mut PairTotals);
        // Every pair of the set through `kernel`: springs, forces, torques, normal forces, totals.
        let run = |kernel: Kernel| {
            let mut o = OwnedPairs::new(h0.clone());
            let mut t = PairTotals::default();
            kernel(&mut o.chunk(&p, &i, &j), &idx, &law, 1e-7, &mut t);
            (o.spring, o.force, o.torque, o.normal_force, t)
        };
        let dispatched = run(&plain_pairs);
        // Every build this CPU runs gives the same bits as the dispatched one.
        for isa in Isa::here() {
            let with = |ch: &mut Chunk, idx: &[u16], law: &ContactLaw, dt, t: &mut PairTotals| {
                pairs_with::<false>(isa, ch, idx, law, dt, t)
            };
            assert_eq!(dispatched, run(&with), "{isa:?}");
        }
        let (hist, force, torque, fnm, t) = dispatched;

        let mut expect = PairTotals::default();
        let (mut sliding, mut stuck) = (0, 0);
        assert_eq!(hist[gone], Spring::default());
        assert_eq!((force[gone], fnm[gone]), (DVec3::ZERO, 0.0));
        assert_eq!([torque[2 * gone], torque[2 * gone + 1]], [DVec3::ZERO; 2]);
        for k in (0..n).filter(|&k| k != gone) {
            let mut h = crate::dem::contact::assemble(&h0[k], None, None);
            let (f, ca, cb) = pair_force(&p, i[k] as usize, j[k] as usize, &law, &mut h, 1e-7)
                .expect("overlapping");
            let spring = Spring {
                shear: h.shear,
                tangential_stiffness: h.tangential_stiffness,
            };
            assert_eq!(hist[k], spring, "history of pair {k}");
            assert_eq!(force[k], f.force, "force of pair {k}");
            assert_eq!(torque[2 * k], ca.cross(f.force) + f.rolling_torque);
            assert_eq!(torque[2 * k + 1], cb.cross(-f.force) - f.rolling_torque);
            assert_eq!(fnm[k], f.normal_force);
            if f.friction_dissipation != 0.0 {
                sliding += 1;
            } else if f.normal_force > 0.0 {
                stuck += 1;
            }
            if f.normal_force > 0.0 || f.force != DVec3::ZERO {
                expect.touching += 1;
                expect.elastic_j += f.elastic_energy;
                expect.friction_j += f.friction_dissipation;
                expect.viscous_j += f.viscous_dissipation;
                expect.stiffening_j += f.stiffening_work;
                expect.force_sum_n += f.force.length();
            }
        }
        assert_eq!(t, expect);
        assert!(
            sliding > 0 && stuck > 0,
            "both regimes covered: {sliding} sliding, {stuck} sticking"
        );
    }

    #[test]
    fn reference_lanes_equal_the_scalar_law_to_the_bit() {
        let law = quartz_law();
        let n = 4 * LANES + 3;
        // One pair of a full block apart: cleared, its reference overlap with it.
        let gone = LANES + 2;
        let (p, i, j, h0) = pairs_one_apart(n, 13, gone);
        let overlap = |k: usize| {
            let (a, b) = (i[k] as usize, j[k] as usize);
            p.radius[a] + p.radius[b] - (p.pos[a] - p.pos[b]).length()
        };
        // Reference overlaps past the overlap (no force), below it, nearly at it, decaying
        // to zero in this step or slowly.
        let refs0: Vec<Reference> = (0..n)
            .map(|k| {
                let ov = overlap(k).abs();
                let delta_ref = ov * [1.3, 0.5, 0.9, 0.999, 0.02][k % 5];
                Reference {
                    pair: k as u32,
                    delta_ref,
                    delta_ref_step: delta_ref * [1e-3, 0.3, 1.0, 1e-6][k % 4],
                    force_cap_n: [0.0, 1e-3, 30.0][k % 3],
                }
            })
            .collect();
        let idx: Vec<u16> = (0..n as u16).collect();
        type Kernel<'k> = &'k dyn Fn(&mut Chunk, &[u16], &ContactLaw, f64, &mut PairTotals);
        // Every pair through `kernel`: springs, forces, torques, normal forces, reference
        // overlaps and totals, as text (which tells -0 from 0).
        let run = |kernel: Kernel| {
            let mut o = OwnedPairs::new(h0.clone());
            let mut refs = refs0.clone();
            let mut t = PairTotals::default();
            let mut slots = vec![0; i.len()];
            index_references(&refs, 0, &mut slots);
            let mut ch = Chunk {
                references: &mut refs,
                slots: &slots,
                ..o.chunk(&p, &i, &j)
            };
            kernel(&mut ch, &idx, &law, 1e-7, &mut t);
            let out = format!("{:?}", (&o.spring, &o.force, &o.torque, &o.normal_force));
            (out, format!("{t:?}"), refs)
        };
        let scalar = run(&super::super::special_pairs);
        let dispatched = run(&reference_pairs);
        assert_eq!(scalar, dispatched);
        for isa in Isa::here() {
            let with = |ch: &mut Chunk, idx: &[u16], law: &ContactLaw, dt, t: &mut _| {
                pairs_with::<true>(isa, ch, idx, law, dt, t)
            };
            assert_eq!(scalar, run(&with), "{isa:?}");
        }
        let refs = &scalar.2;
        assert_eq!(
            refs[gone],
            Reference {
                pair: gone as u32,
                ..Default::default()
            }
        );
        let (mut ended, mut ran, mut waited, mut held, mut inside) = (0, 0, 0, 0, 0);
        for (k, (a, b)) in refs0
            .iter()
            .zip(refs)
            .enumerate()
            .filter(|&(k, _)| k != gone)
        {
            let free = (a.delta_ref - a.delta_ref_step).max(0.0);
            ended += (b.delta_ref == 0.0) as usize;
            ran += (b.delta_ref == free && free > 0.0) as usize;
            waited += (b.delta_ref == a.delta_ref) as usize;
            held += (b.delta_ref != a.delta_ref && b.delta_ref != free) as usize;
            inside += (overlap(k) <= b.delta_ref) as usize;
        }
        // Every branch of the decay and of the law was taken.
        assert!(
            ended > 0 && ran > 0 && waited > 0 && held > 0 && inside > 0,
            "{ended} ended, {ran} ran, {waited} waited, {held} held at the cap, {inside} inside"
        );
    }

    #[test]
    fn the_kernel_named_comes_first_and_a_bad_name_is_refused() {
        let here = Isa::here();
        for isa in &here {
            let r = rank(Some(isa.name())).expect("a build this CPU runs");
            assert_eq!(r[0], *isa);
            assert_eq!(r.len(), here.len());
            assert!(here.iter().all(|h| r.contains(h)));
        }
        // Timed: every build this CPU runs, once each.
        for auto in [None, Some("auto"), Some("")] {
            let r = rank(auto).expect("auto");
            assert_eq!(r.len(), here.len());
            assert!(here.iter().all(|h| r.contains(h)));
        }
        let e = rank(Some("avx1024")).unwrap_err();
        assert!(
            e.contains("GRAINBREAK_KERNEL") && e.contains("portable"),
            "{e}"
        );
    }

    #[test]
    fn every_vector_sort_of_pairs_is_the_scalar_one() {
        // Pairs overlapping, touching nowhere, exactly at contact, and with a NaN position.
        let (mut p, i, j, mut spring) = pairs(3 * LANES + 5, 11);
        let n = i.len();
        for k in (0..n).step_by(3) {
            let b = j[k] as usize;
            p.pos[b] += DVec3::new(0.0, 0.0, 5e-3);
        }
        let exact = j[1] as usize;
        p.pos[exact] =
            p.pos[i[1] as usize] - DVec3::new(p.radius[i[1] as usize] + p.radius[exact], 0.0, 0.0);
        p.pos[j[2] as usize].x = f64::NAN;
        let decaying: Vec<bool> = (0..n).map(|k| k % 5 == 0).collect();
        // Every pair may hold a result (as after a rebuild), or only some.
        for pattern in [u8::MAX, 0b1010_0110] {
            for simple in [true, false] {
                for len in [n, n - 5, LANES, 3] {
                    let mut held = vec![pattern; len.div_ceil(8)];
                    let ch = Chunk {
                        p: &p,
                        base: 0,
                        i: &i[..len],
                        j: &j[..len],
                        spring: &mut spring[..len],
                        rolling: &mut [],
                        references: &mut [],
                        slots: &[],
                        force: &mut [],
                        torque: &mut [],
                        normal_force: &mut [],
                        held: &mut held,
                        prefetch: pattern == u8::MAX,
                        sums: None,
                    };
                    let (mut fast, mut slow) = (Sorted::default(), Sorted::default());
                    sort_pairs_from(&ch, simple, &decaying, 0, &mut slow);
                    // Every build this CPU runs, the dispatched one last.
                    for isa in Isa::here() {
                        sort_pairs_with(isa, &ch, simple, &decaying, &mut fast);
                        assert_eq!(fast.plain(), slow.plain(), "{isa:?}");
                        assert_eq!(fast.special(), slow.special(), "{isa:?}");
                        assert_eq!(fast.apart(), slow.apart(), "{isa:?}");
                        assert!(
                            (0..len).all(|k| bit(&fast.near, k) == bit(&slow.near, k)),
                            "{isa:?}"
                        );
                    }
                    sort_pairs(&ch, simple, &decaying, &mut fast);
                    assert_eq!(fast.plain(), slow.plain());
                    // The near bits are the overlapping pairs, those the laws take.
                    for k in 0..len {
                        let listed = fast.plain().contains(&(k as u16))
                            || fast.special().contains(&(k as u16));
                        assert_eq!(bit(&fast.near, k), listed, "pair {k}");
                    }
                    // A pair apart is listed, to be cleared, only if it may hold a result.
                    assert!(fast.apart().iter().all(|&k| bit(ch.held, k as usize)));
                    let apart_held = (0..len)
                        .filter(|&k| !bit(&fast.near, k) && bit(ch.held, k))
                        .count();
                    assert_eq!(fast.apart().len(), apart_held);
                    // The lane kernel takes no pair where it does not apply, nor a decaying one.
                    assert_eq!(fast.plain().is_empty(), !simple || len < LANES);
                    assert!(fast.plain().iter().all(|&k| !decaying[k as usize]));
                    if len == n {
                        assert!(fast.special().contains(&5), "overlapping and decaying");
                        if pattern == u8::MAX {
                            assert!(fast.apart().contains(&1) && fast.apart().contains(&2));
                        }
                    }
                }
            }
        }
    }
}
