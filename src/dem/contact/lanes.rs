//! The force law of plain Hertz–Mindlin pair contacts (no reference overlap, no rolling
//! resistance: nearly every contact of a run), evaluated [`LANES`] pairs at a time.
//!
//! It performs the same floating-point operations, in the same order, as
//! [`ContactLaw::force`] after [`super::pair_geometry`]-style kinematics, so its results are
//! bit-identical to the scalar law (tested). Written as loops over lanes without branches
//! (both sides of every choice are computed and one is selected), the compiler turns it into
//! SIMD code; on x86-64 a copy compiled for AVX2 is chosen at run time. Neither Rust nor LLVM
//! fuses or reorders floating-point operations without being asked, so every build and every
//! CPU gives the same bits.

use super::effective_radius_and_mass;
use super::law::ContactLaw;
use super::{PairTotals, Reference, Spring};
use crate::dem::particles::ParticleSet;
use crate::math::DVec3;

/// Pairs evaluated together.
pub const LANES: usize = 8;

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

#[inline(always)]
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] * b[0]) + (a[1] * b[1]) + (a[2] * b[2])
}

#[inline(always)]
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - b[1] * a[2],
        a[2] * b[0] - b[2] * a[0],
        a[0] * b[1] - b[0] * a[1],
    ]
}

#[inline(always)]
fn pick(c: bool, a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        if c { a[0] } else { b[0] },
        if c { a[1] } else { b[1] },
        if c { a[2] } else { b[2] },
    ]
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
#[inline(always)]
fn evaluate(b: &mut Block, c: &Constants) {
    for l in 0..LANES {
        let d = lane3(&b.d, l);
        let (ra, rb) = (b.ra[l], b.rb[l]);
        let reach = ra + rb;
        let dist = dot(d, d).sqrt();
        let overlap = reach - dist;
        let inv = 1.0 / dist;
        let n = if dist > 0.0 {
            [d[0] * inv, d[1] * inv, d[2] * inv]
        } else {
            [0.0, 0.0, 1.0]
        };
        let (la, lb) = (ra - 0.5 * overlap, rb - 0.5 * overlap);
        let ca = [-n[0] * la, -n[1] * la, -n[2] * la];
        let cb = [n[0] * lb, n[1] * lb, n[2] * lb];
        let (oa, ob) = (lane3(&b.oa, l), lane3(&b.ob, l));
        let (wa, wb) = (cross(oa, ca), cross(ob, cb));
        let (va, vb) = (lane3(&b.va, l), lane3(&b.vb, l));
        let rv = [
            (va[0] + wa[0]) - (vb[0] + wb[0]),
            (va[1] + wa[1]) - (vb[1] + wb[1]),
            (va[2] + wa[2]) - (vb[2] + wb[2]),
        ];
        let (r_eff, m_eff) = effective_radius_and_mass(ra, rb, b.ma[l], b.mb[l]);

        // ContactLaw::force with δ_ref = 0.
        let delta = overlap;
        let a = (r_eff * delta).sqrt();
        let sn = c.two_e_star * a;
        let fn_el = (2.0 / 3.0) * sn * delta;
        let st = c.eight_g_star * a;
        let e_n = 0.4 * fn_el * delta;
        let gamma_n = c.damping * (sn * m_eff).sqrt();
        let gamma_t = gamma_n * c.tangential_damping_ratio;
        let vn = dot(rv, n);
        let fn_total = (fn_el - gamma_n * vn).max(0.0);
        let visc = -(fn_total - fn_el) * vn * c.dt;
        let vt = [rv[0] - n[0] * vn, rv[1] - n[1] * vn, rv[2] - n[2] * vn];

        let old = lane3(&b.shear, l);
        let odn = dot(old, n);
        let s1 = [
            old[0] - n[0] * odn,
            old[1] - n[1] * odn,
            old[2] - n[2] * odn,
        ];
        let (l_old2, l_new2) = (dot(old, old), dot(s1, s1));
        let scale = (l_old2 / l_new2).sqrt();
        let s2 = pick(
            l_new2 > 0.0,
            [s1[0] * scale, s1[1] * scale, s1[2] * scale],
            s1,
        );
        let s_rot2 = dot(s2, s2);
        let stiffening = 0.5 * (st - b.st_prev[l]) * s_rot2;
        let s3 = [
            s2[0] + vt[0] * c.dt,
            s2[1] + vt[1] * c.dt,
            s2[2] + vt[2] * c.dt,
        ];
        let trial = [
            -st * s3[0] - gamma_t * vt[0],
            -st * s3[1] - gamma_t * vt[1],
            -st * s3[2] - gamma_t * vt[2],
        ];
        let ft_max = c.friction * fn_total;
        let trial2 = dot(trial, trial);
        let sliding = trial2 > ft_max * ft_max;

        // Sliding: the force is capped, the spring keeps what the cap leaves after the dashpot.
        let trial_len = trial2.sqrt();
        let cap = ft_max / trial_len;
        let f_slide = pick(
            trial_len > 0.0,
            [trial[0] * cap, trial[1] * cap, trial[2] * cap],
            [0.0; 3],
        );
        let minus_inv_st = -1.0 / st;
        let s_slide = pick(
            st > 0.0,
            [
                (f_slide[0] + gamma_t * vt[0]) * minus_inv_st,
                (f_slide[1] + gamma_t * vt[1]) * minus_inv_st,
                (f_slide[2] + gamma_t * vt[2]) * minus_inv_st,
            ],
            [0.0; 3],
        );
        let fric_slide =
            0.0 + (-dot(f_slide, vt) * c.dt - 0.5 * st * (dot(s_slide, s_slide) - s_rot2));
        let visc_stick = visc + gamma_t * dot(vt, vt) * c.dt;

        let ft = pick(sliding, f_slide, trial);
        let s = pick(sliding, s_slide, s3);
        let force = [
            n[0] * fn_total + ft[0],
            n[1] * fn_total + ft[1],
            n[2] * fn_total + ft[2],
        ];
        let minus = [-force[0], -force[1], -force[2]];
        let ta = cross(ca, force);
        let tb = cross(cb, minus);

        b.valid[l] = overlap > 0.0;
        set3(&mut b.shear, l, s);
        b.st[l] = st;
        set3(&mut b.force, l, force);
        set3(&mut b.torque_a, l, [ta[0] + 0.0, ta[1] + 0.0, ta[2] + 0.0]);
        set3(&mut b.torque_b, l, [tb[0] - 0.0, tb[1] - 0.0, tb[2] - 0.0]);
        b.normal_force[l] = fn_total;
        b.elastic[l] = e_n + 0.5 * st * dot(s, s);
        b.friction[l] = if sliding { fric_slide } else { 0.0 };
        b.viscous[l] = if sliding { visc } else { visc_stick };
        b.stiffening[l] = stiffening;
        b.force_len[l] = dot(force, force).sqrt();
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
    /// Force on `i`, N.
    pub force: &'a mut [DVec3],
    /// Torques on `i` (`2k`) and `j` (`2k + 1`), N m.
    pub torque: &'a mut [DVec3],
    /// Normal force magnitude, N.
    pub normal_force: &'a mut [f64],
}

impl Chunk<'_> {
    /// Index into `references` of chunk pair `k`'s reference overlap, if it has one.
    #[inline]
    pub fn reference_of(&self, k: usize) -> Option<usize> {
        if self.references.is_empty() {
            return None;
        }
        let pair = (self.base + k) as u32;
        self.references.binary_search_by_key(&pair, |r| r.pair).ok()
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

#[inline(always)]
fn plain_pairs_body(ch: &mut Chunk, idx: &[u16], law: &ContactLaw, dt: f64, t: &mut PairTotals) {
    let p = ch.p;
    let c = Constants {
        two_e_star: 2.0 * law.params.e_star,
        eight_g_star: 8.0 * law.params.g_star,
        damping: law.damping,
        tangential_damping_ratio: law.tangential_damping_ratio,
        friction: law.params.friction,
        dt,
    };
    let put = |v: &mut [L; 3], l: usize, x: DVec3| set3(v, l, x.to_array());
    let mut b = Block::default();
    for block in idx.chunks(LANES) {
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
        evaluate(&mut b, &c);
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
            let f = v3(&b.force);
            ch.force[k] = f;
            ch.torque[2 * k] = v3(&b.torque_a);
            ch.torque[2 * k + 1] = v3(&b.torque_b);
            ch.normal_force[k] = b.normal_force[l];
            if b.normal_force[l] > 0.0 || f != DVec3::ZERO {
                t.touching += 1;
                t.elastic_j += b.elastic[l];
                t.friction_j += b.friction[l];
                t.viscous_j += b.viscous[l];
                t.stiffening_j += b.stiffening[l];
                t.force_sum_n += b.force_len[l];
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn plain_pairs_avx2(ch: &mut Chunk, idx: &[u16], law: &ContactLaw, dt: f64, t: &mut PairTotals) {
    plain_pairs_body(ch, idx, law, dt, t)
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
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { plain_pairs_avx2(ch, idx, law, dt, t) };
    }
    plain_pairs_body(ch, idx, law, dt, t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::contact::pair_force;
    use crate::dem::materials::{ContactModel, Material, PairParameters};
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

    #[test]
    fn lanes_equal_the_scalar_law_to_the_bit() {
        let m = Material {
            youngs_modulus_pa: 7e10,
            poisson_ratio: 0.3,
        };
        let law = ContactLaw::new(&PairParameters::new(
            ContactModel::HertzMindlin,
            &m,
            &m,
            0.5,
            0.5,
            0.0,
        ));
        let n = 3 * LANES + 5;
        let (p, i, j, h0) = pairs(n, 7);
        let idx: Vec<u16> = (0..n as u16).collect();
        type Kernel = fn(&mut Chunk, &[u16], &ContactLaw, f64, &mut PairTotals);
        // Every pair of the set through `kernel`: springs, forces, torques, normal forces, totals.
        let run = |kernel: Kernel| {
            let (mut spring, mut force, mut torque, mut fnm) = (
                h0.clone(),
                vec![DVec3::ZERO; n],
                vec![DVec3::ZERO; 2 * n],
                vec![0.0; n],
            );
            let mut t = PairTotals::default();
            let mut ch = Chunk {
                p: &p,
                base: 0,
                i: &i,
                j: &j,
                spring: &mut spring,
                rolling: &mut [],
                references: &mut [],
                force: &mut force,
                torque: &mut torque,
                normal_force: &mut fnm,
            };
            kernel(&mut ch, &idx, &law, 1e-7, &mut t);
            (spring, force, torque, fnm, t)
        };
        let dispatched = run(plain_pairs);
        // The portable build of the kernel gives the same bits as the dispatched one.
        assert_eq!(dispatched, run(plain_pairs_body));
        let (hist, force, torque, fnm, t) = dispatched;

        let mut expect = PairTotals::default();
        let (mut sliding, mut stuck) = (0, 0);
        for k in 0..n {
            let mut h = crate::dem::contact::assemble(&h0[k], None, None);
            let (f, ca, cb) = pair_force(&p, i[k] as usize, j[k] as usize, &law, &mut h, 1e-7, 0.0)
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
}
