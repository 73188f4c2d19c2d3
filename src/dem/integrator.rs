//! Velocity Verlet (its first half kick and drift; the second half kick is done by the gather
//! stage of `World::step`, and on steps that look ahead the next step's first half kick and
//! drift too), Cundall's local damping and the critical time step.

use crate::dem::contact::law::LinearContact;
use crate::dem::contact::prefetch;
use crate::dem::materials::{ContactModel, Material, rayleigh_time_step};
use crate::dem::parallel::for_each_affine;
use crate::dem::particles::ParticleSet;
use crate::dem::step::PARTICLE_CHUNK;
use crate::math::DVec3;
use rayon::prelude::*;

/// First half of velocity Verlet: `v += a dt/2`, `ω += α dt/2`, `x += v dt`. Then clears
/// `force` and `torque` to `+0`, the start of the pair stage's sums
/// ([`crate::dem::contact::ContactSet::compute_forces_zeroed`]): the lines are at hand here.
///
/// In chunks of [`PARTICLE_CHUNK`] particles, shared out over the threads as the gather's are.
pub fn kick_drift(p: &mut ParticleSet, force: &mut [DVec3], torque: &mut [DVec3], dt: f64) {
    let h = 0.5 * dt;
    let c = PARTICLE_CHUNK;
    let chunks: Vec<_> = p
        .pos
        .chunks_mut(c)
        .zip(p.vel.chunks_mut(c))
        .zip(p.omega.chunks_mut(c))
        .zip(force.chunks_mut(c).zip(torque.chunks_mut(c)))
        .zip(p.inertial_mass.chunks(c).zip(p.inertia.chunks(c)))
        .collect();
    for_each_affine(chunks, |_, ((((x, v), w), (f, t)), (m, i))| {
        for k in 0..x.len() {
            v[k] += f[k] * (h / m[k]);
            w[k] += t[k] * (h / i[k]);
            x[k] += v[k] * dt;
        }
        f.fill(DVec3::ZERO);
        t.fill(DVec3::ZERO);
    });
}

/// What [`finish`] applies to every particle of a chunk.
#[derive(Clone, Copy, Debug)]
pub struct Finish {
    /// Gravity, m/s².
    pub gravity: DVec3,
    /// Local damping coefficient ([`local_damping`]).
    pub alpha: f64,
    /// Time step, s (0: the forces are only evaluated, nothing moves).
    pub dt: f64,
    /// Also the next step's first half kick and drift, and the sums cleared (see
    /// `World::look_ahead`).
    pub look_ahead: bool,
    /// Store each particle's |net force|², N², for the unbalanced force ratio.
    pub measure_unbalance: bool,
}

/// The particles of a chunk, as [`finish`] reads and writes them (one entry per particle in
/// each slice, SI units).
pub struct FinishChunk<'a> {
    /// Positions, m.
    pub pos: &'a mut [DVec3],
    /// Pair and wall forces in, net forces out (or `+0` looking ahead), N.
    pub force: &'a mut [DVec3],
    /// Pair and wall torques in, net torques out (or `+0` looking ahead), N m.
    pub torque: &'a mut [DVec3],
    /// Velocities, m/s.
    pub vel: &'a mut [DVec3],
    /// Angular velocities, rad/s.
    pub omega: &'a mut [DVec3],
    /// Masses (gravity), kg.
    pub mass: &'a [f64],
    /// Inertial masses (the kicks), kg.
    pub inertial_mass: &'a [f64],
    /// Moments of inertia, kg m².
    pub inertia: &'a [f64],
    /// |net force|² of each particle, N² (written where [`Finish::measure_unbalance`]).
    pub net2: &'a mut [f64],
}

/// The sums of [`finish`] over a chunk.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FinishSums {
    /// Power of gravity, W, summed in particle order.
    pub gravity_power: f64,
    /// Power removed by local damping, W, summed in particle order (forces, then torques).
    pub local_damping: f64,
    /// The first particle whose force or position is not finite.
    pub bad: Option<usize>,
}

/// The gather's pass over each particle once its pair and wall forces are summed: gravity,
/// local damping, the second half kick of velocity Verlet, and with [`Finish::look_ahead`] the
/// next step's first half kick (the same increment, as [`kick_drift`] makes it) and drift, for
/// every particle whose force and position are finite (the others keep them, for a fault's
/// snapshot). Where the CPU has AVX-512 and the pair stage uses it, eight particles at a time,
/// with the same bits (a NaN, where one arises, in the same place, though not always with the
/// same sign: Rust fixes no NaN's bits).
///
/// # Panics
/// If the slices of `p` do not all have one entry per particle.
pub fn finish(c: &Finish, p: FinishChunk) -> FinishSums {
    let n = p.force.len();
    assert!(
        [p.pos.len(), p.torque.len(), p.vel.len(), p.omega.len()]
            .into_iter()
            .chain([
                p.mass.len(),
                p.inertial_mass.len(),
                p.inertia.len(),
                p.net2.len()
            ])
            .all(|len| len == n),
        "one entry per particle in every slice of the chunk"
    );
    #[cfg(target_arch = "x86_64")]
    if crate::dem::contact::kernel_is_avx512() {
        // SAFETY: the pair stage takes its AVX-512 build only where the CPU runs it (F, VL).
        return unsafe { finish_avx512(c, p) };
    }
    let mut sums = FinishSums::default();
    finish_from(c, p, 0, &mut sums);
    sums
}

/// [`finish`] one particle at a time, from particle `from` on, adding to `sums`.
#[inline(always)]
fn finish_from(c: &Finish, p: FinishChunk, from: usize, sums: &mut FinishSums) {
    let n = p.force.len();
    let (dt, h) = (c.dt, 0.5 * c.dt);
    let mut bad = n;
    for k in from..n {
        let (mut f, mut t) = (p.force[k], p.torque[k]);
        let (v, om) = (p.vel[k], p.omega[k]);
        let fg = c.gravity * p.mass[k];
        f += fg;
        sums.gravity_power += fg.dot(v);
        if c.measure_unbalance {
            p.net2[k] = f.length_squared();
        }
        let ok = f.is_finite() && p.pos[k].is_finite();
        bad = bad.min(if ok { n } else { k });
        sums.local_damping += local_damping(&mut f, v, c.alpha);
        sums.local_damping += local_damping(&mut t, om, c.alpha);
        if dt > 0.0 {
            let (dv, dw) = (f * (h / p.inertial_mass[k]), t * (h / p.inertia[k]));
            p.vel[k] += dv;
            p.omega[k] += dw;
            if c.look_ahead && ok {
                p.vel[k] += dv;
                p.omega[k] += dw;
                p.pos[k] += p.vel[k] * dt;
                (f, t) = (DVec3::ZERO, DVec3::ZERO);
            }
        }
        p.force[k] = f;
        p.torque[k] = t;
    }
    if bad < n && sums.bad.is_none() {
        sums.bad = Some(bad);
    }
}

/// Eight `DVec3`s from `v[k0..k0 + 8]` as their x, y and z lanes.
///
/// # Safety
/// AVX-512 F; `k0 + 8 <= v.len()`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn load8(v: &[DVec3], k0: usize) -> [std::arch::x86_64::__m512d; 3] {
    use std::arch::x86_64::*;
    debug_assert!(k0 + 8 <= v.len());
    // SAFETY: `DVec3` is three `f64`s in a row (`repr(C)`); the 24 values lie in `v`.
    unsafe {
        let at = v.as_ptr().add(k0).cast::<f64>();
        let (a0, a1, a2) = (
            _mm512_loadu_pd(at),
            _mm512_loadu_pd(at.add(8)),
            _mm512_loadu_pd(at.add(16)),
        );
        let pick = |first: [i64; 8], second: [i64; 8]| {
            let i = _mm512_loadu_epi64(first.as_ptr());
            let j = _mm512_loadu_epi64(second.as_ptr());
            _mm512_permutex2var_pd(_mm512_permutex2var_pd(a0, i, a1), j, a2)
        };
        [
            pick([0, 3, 6, 9, 12, 15, 0, 0], [0, 1, 2, 3, 4, 5, 10, 13]),
            pick([1, 4, 7, 10, 13, 0, 0, 0], [0, 1, 2, 3, 4, 8, 11, 14]),
            pick([2, 5, 8, 11, 14, 0, 0, 0], [0, 1, 2, 3, 4, 9, 12, 15]),
        ]
    }
}

/// Stores the x, y and z lanes `c` as the eight `DVec3`s `v[k0..k0 + 8]`.
///
/// # Safety
/// AVX-512 F; `k0 + 8 <= v.len()`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn store8(v: &mut [DVec3], k0: usize, c: [std::arch::x86_64::__m512d; 3]) {
    use std::arch::x86_64::*;
    debug_assert!(k0 + 8 <= v.len());
    // SAFETY: as in `load8`.
    unsafe {
        let at = v.as_mut_ptr().add(k0).cast::<f64>();
        let pick = |first: [i64; 8], second: [i64; 8]| {
            let i = _mm512_loadu_epi64(first.as_ptr());
            let j = _mm512_loadu_epi64(second.as_ptr());
            _mm512_permutex2var_pd(_mm512_permutex2var_pd(c[0], i, c[1]), j, c[2])
        };
        _mm512_storeu_pd(
            at,
            pick([0, 8, 0, 1, 9, 0, 2, 10], [0, 1, 8, 3, 4, 9, 6, 7]),
        );
        _mm512_storeu_pd(
            at.add(8),
            pick([0, 3, 11, 0, 4, 12, 0, 5], [10, 1, 2, 11, 4, 5, 12, 7]),
        );
        _mm512_storeu_pd(
            at.add(16),
            pick([13, 0, 6, 14, 0, 7, 15, 0], [0, 13, 2, 3, 14, 5, 6, 15]),
        );
    }
}

/// Particles ahead of [`finish_avx512`] whose data it asks the core to fetch: out of the cache
/// the hardware's own prefetches did not keep up with its eight streams (a million grains'
/// gather took 1.88 and 2.04 s per 200 steps against 2.32 and 2.36 s without; 10,000 grains
/// in the cache, 0.34–0.38 s per 4,000 steps against 0.36–0.39).
const FINISH_AHEAD: usize = 128;

/// [`finish`] eight particles at a time with AVX-512, the rest one at a time: the operations of
/// [`finish_from`] lane by lane, and its sums in particle order.
///
/// # Safety
/// The CPU must support AVX-512 F, and every slice of `p` must have `p.force.len()` entries.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn finish_avx512(c: &Finish, p: FinishChunk) -> FinishSums {
    use std::arch::x86_64::*;
    let n = p.force.len();
    let full = n - n % 8;
    let (dt, h) = (c.dt, 0.5 * c.dt);
    let mut sums = FinishSums::default();
    let zero = _mm512_setzero_pd();
    let inf = _mm512_set1_pd(f64::INFINITY);
    let abs = |a: __m512d| _mm512_abs_pd(a);
    // |a| < ∞ is false for ±∞ and NaN.
    let finite = |a: [__m512d; 3]| {
        _mm512_cmp_pd_mask::<_CMP_LT_OQ>(abs(a[0]), inf)
            & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(abs(a[1]), inf)
            & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(abs(a[2]), inf)
    };
    let alpha = _mm512_set1_pd(c.alpha);
    // `local_damping`, lane by lane: `signum(v)` (NaN for NaN) where `v != 0` (true for NaN),
    // else 0; returns the power `((0 + d|v|) + d|v|) + d|v|`.
    let damp = |f: &mut [__m512d; 3], v: [__m512d; 3]| {
        let mut power = zero;
        for k in 0..3 {
            let d = _mm512_mul_pd(alpha, abs(f[k]));
            let one = _mm512_set1_pd(1.0);
            // copysign(1, v): the sign bit of `v` on 1.
            let sign = _mm512_castsi512_pd(_mm512_or_si512(
                _mm512_castpd_si512(one),
                _mm512_and_si512(_mm512_castpd_si512(v[k]), _mm512_set1_epi64(i64::MIN)),
            ));
            let nan = _mm512_cmp_pd_mask::<_CMP_UNORD_Q>(v[k], v[k]);
            let sign = _mm512_mask_mov_pd(sign, nan, _mm512_set1_pd(f64::NAN));
            let moving = _mm512_cmp_pd_mask::<_CMP_NEQ_UQ>(v[k], zero);
            let s = _mm512_maskz_mov_pd(moving, sign);
            f[k] = _mm512_sub_pd(f[k], _mm512_mul_pd(d, s));
            power = _mm512_add_pd(power, _mm512_mul_pd(d, abs(v[k])));
        }
        power
    };
    let g = c.gravity.to_array().map(|x| _mm512_set1_pd(x));
    let (hv, dtv) = (_mm512_set1_pd(h), _mm512_set1_pd(dt));
    let mut bad = n;
    // SAFETY: `k0 + 8 <= full <= n`, the length of every slice of `p`.
    unsafe {
        for k0 in (0..full).step_by(8) {
            // The streams `FINISH_AHEAD` particles ahead (past the chunk's end, the next
            // chunk's, which follow in memory): the lines of the eight particles of each.
            let a = k0 + FINISH_AHEAD;
            for o in [0, 3, 6] {
                prefetch(p.force, a + o);
                prefetch(p.torque, a + o);
                prefetch(p.vel, a + o);
                prefetch(p.omega, a + o);
                if c.look_ahead {
                    prefetch(p.pos, a + o);
                }
            }
            prefetch(p.mass, a);
            prefetch(p.inertial_mass, a);
            prefetch(p.inertia, a);
            let (mut f, mut t) = (load8(p.force, k0), load8(p.torque, k0));
            let (mut v, mut om) = (load8(p.vel, k0), load8(p.omega, k0));
            let m = _mm512_loadu_pd(p.mass.as_ptr().add(k0));
            let fg = g.map(|gc| _mm512_mul_pd(gc, m));
            for k in 0..3 {
                f[k] = _mm512_add_pd(f[k], fg[k]);
            }
            // `fg.dot(v)`: (x x + y y) + z z.
            let dot = _mm512_add_pd(
                _mm512_add_pd(_mm512_mul_pd(fg[0], v[0]), _mm512_mul_pd(fg[1], v[1])),
                _mm512_mul_pd(fg[2], v[2]),
            );
            let mut lanes = [0.0; 8];
            _mm512_storeu_pd(lanes.as_mut_ptr(), dot);
            for x in lanes {
                sums.gravity_power += x;
            }
            if c.measure_unbalance {
                let f2 = _mm512_add_pd(
                    _mm512_add_pd(_mm512_mul_pd(f[0], f[0]), _mm512_mul_pd(f[1], f[1])),
                    _mm512_mul_pd(f[2], f[2]),
                );
                _mm512_storeu_pd(p.net2.as_mut_ptr().add(k0), f2);
            }
            let mut x = load8(p.pos, k0);
            let ok = finite(f) & finite(x);
            if ok != 0xff {
                bad = bad.min(k0 + (!ok).trailing_zeros() as usize);
            }
            // `local_damping` returns 0 at once for α = 0, leaving `f`: adding that 0 to a sum
            // that starts at +0 and never falls below it changes no bit, so it is left out.
            if c.alpha != 0.0 {
                let (pf, pt) = (damp(&mut f, v), damp(&mut t, om));
                let (mut a, mut b) = ([0.0; 8], [0.0; 8]);
                _mm512_storeu_pd(a.as_mut_ptr(), pf);
                _mm512_storeu_pd(b.as_mut_ptr(), pt);
                for (pf, pt) in a.into_iter().zip(b) {
                    sums.local_damping += pf;
                    sums.local_damping += pt;
                }
            }
            if dt > 0.0 {
                let hm = _mm512_div_pd(hv, _mm512_loadu_pd(p.inertial_mass.as_ptr().add(k0)));
                let hi = _mm512_div_pd(hv, _mm512_loadu_pd(p.inertia.as_ptr().add(k0)));
                let dv = f.map(|fc| _mm512_mul_pd(fc, hm));
                let dw = t.map(|tc| _mm512_mul_pd(tc, hi));
                for k in 0..3 {
                    v[k] = _mm512_add_pd(v[k], dv[k]);
                    om[k] = _mm512_add_pd(om[k], dw[k]);
                }
                if c.look_ahead {
                    for k in 0..3 {
                        v[k] = _mm512_mask_add_pd(v[k], ok, v[k], dv[k]);
                        om[k] = _mm512_mask_add_pd(om[k], ok, om[k], dw[k]);
                        x[k] = _mm512_mask_add_pd(x[k], ok, x[k], _mm512_mul_pd(v[k], dtv));
                        f[k] = _mm512_mask_mov_pd(f[k], ok, zero);
                        t[k] = _mm512_mask_mov_pd(t[k], ok, zero);
                    }
                    store8(p.pos, k0, x);
                }
                store8(p.vel, k0, v);
                store8(p.omega, k0, om);
            }
            store8(p.force, k0, f);
            store8(p.torque, k0, t);
        }
    }
    if bad < n {
        sums.bad = Some(bad);
    }
    finish_from(c, p, full, &mut sums);
    sums
}

/// Cundall's non-viscous local damping: each component of `f` is reduced by
/// `alpha |f| sign(v)`. Returns the power it removes, W (≥ 0).
#[inline]
pub fn local_damping(f: &mut DVec3, v: DVec3, alpha: f64) -> f64 {
    if alpha == 0.0 {
        return 0.0;
    }
    let mut power = 0.0;
    for k in 0..3 {
        let d = alpha * f[k].abs();
        // No damping where `v` is 0: then `d · 0` takes and adds `+0`, which leaves `f` and
        // the power as they were, to the bit (for finite forces), without a branch.
        let s = if v[k] != 0.0 { v[k].signum() } else { 0.0 };
        f[k] -= d * s;
        power += d * v[k].abs();
    }
    power
}

/// Critical time step of the assembly, s: Rayleigh's over the particle with the smallest
/// `r √(ρ_inertial)` for Hertz–Mindlin, `√(m/k_n)` for linear springs. Uses inertial (scaled) masses.
pub fn critical_time_step(p: &ParticleSet, grain: &Material, model: &ContactModel) -> f64 {
    (0..p.len())
        .into_par_iter()
        .map(|i| {
            let r = p.radius[i];
            match model {
                ContactModel::HertzMindlin => {
                    let rho = p.inertial_mass[i] / crate::dem::particles::sphere_volume(r);
                    rayleigh_time_step(r, rho, grain)
                }
                ContactModel::Linear { kn, .. } => (p.inertial_mass[i] / kn).sqrt(),
            }
        })
        .reduce(|| f64::INFINITY, f64::min)
}

/// One touching contact of a particle, as the two-step stability test reads it: the unit
/// vector from the particle's centre towards the contact point, the arm (m) from the centre to
/// that point, and the linearised contact (the body on the other side held still).
#[derive(Clone, Copy, Debug)]
pub struct ContactLink {
    /// Unit vector from the centre towards the contact point.
    pub normal: DVec3,
    /// Distance from the centre to the contact point, m.
    pub arm: f64,
    /// Stiffnesses and dashpots.
    pub contact: LinearContact,
}

/// A particle's inertia and the step, as the two-step stability test reads them (SI).
#[derive(Clone, Copy, Debug)]
pub struct TwoStep {
    /// Inertial mass, kg.
    pub mass: f64,
    /// Moment of inertia, kg m².
    pub inertia: f64,
    /// Time step, s.
    pub dt: f64,
    /// Local damping coefficient.
    pub alpha: f64,
}

impl TwoStep {
    /// The two-step stability index of the particle on its contacts `links`: the largest
    /// eigenvalue `λ` of `(1+α)/4 · M^{-1/2} (2Δt C + Δt² K) M^{-1/2}` over its six degrees of
    /// freedom, with `K` and `C` the contacts' stiffness and dashpot matrices.
    ///
    /// The leapfrog step with dashpots read at the half-step velocity repeats itself with the
    /// opposite sign every step (a period-2 mode, `z = −1`) once `2Δt C + Δt² K` reaches `4M`
    /// (`ωΔt = 2` without dashpots); the local damping, which adds `α|F|` to a force opposed
    /// to that velocity, moves the limit to `4M/(1+α)`. So `λ ≥ 1` is unstable. The Rayleigh
    /// step does not see it: the dashpots of a particle add up with its contacts while its
    /// frequency grows with their square root, and a large grain among fragments has dozens
    /// of contacts (63 in the paper-scale run at 50 MPa, at `λ = 1.15`, which held the
    /// unbalanced-force ratio at 1.5e-4 on its own).
    pub fn index(&self, links: impl Iterator<Item = ContactLink>) -> f64 {
        let mut a = [[0.0f64; 6]; 6];
        for l in links {
            let [kn, kt, kr] = self.weights(&l.contact);
            let (n, ell) = (l.normal, l.arm);
            // The normal spring acts along n on the translation; the tangential one on the
            // slip P v − ℓ [n]× ω (P = I − n nᵀ), whose Gram matrix is
            // [[P, −ℓ[n]×], [ℓ[n]×, ℓ² P]]; rolling on the spin's tangential part.
            let nn = n.to_array();
            let cross = [[0.0, -n.z, n.y], [n.z, 0.0, -n.x], [-n.y, n.x, 0.0]];
            for i in 0..3 {
                for j in i..3 {
                    let p = f64::from(u8::from(i == j)) - nn[i] * nn[j];
                    a[i][j] += kn * nn[i] * nn[j] + kt * p;
                    a[i + 3][j + 3] += (kt * ell * ell + kr) * p;
                }
                for j in 0..3 {
                    a[i][j + 3] -= kt * ell * cross[i][j];
                }
            }
        }
        let (sm, si) = (1.0 / self.mass.sqrt(), 1.0 / self.inertia.sqrt());
        let scale = |i: usize| if i < 3 { sm } else { si };
        for (i, row) in a.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate().skip(i) {
                *v *= scale(i) * scale(j) * self.factor();
            }
        }
        crate::math::largest_eigenvalue(a)
    }

    /// An upper bound of [`TwoStep::index`], cheap enough for every particle: the sum over the
    /// contacts of each contact's own largest eigenvalue.
    pub fn bound(&self, links: impl Iterator<Item = ContactLink>) -> f64 {
        let sum: f64 = links
            .map(|l| {
                let [kn, kt, kr] = self.weights(&l.contact);
                // The slip's Gram matrix has the eigenvalue 1/m + ℓ²/I (twice) once normalised.
                kn / self.mass
                    + kt * (1.0 / self.mass + l.arm * l.arm / self.inertia)
                    + kr / self.inertia
            })
            .sum();
        self.factor() * sum
    }

    /// `2Δt γ + Δt² S` of a contact's normal and tangential parts, and `Δt² k_r` of its
    /// rolling spring (which has no dashpot).
    fn weights(&self, c: &LinearContact) -> [f64; 3] {
        let dt = self.dt;
        [
            2.0 * dt * c.normal_damping + dt * dt * c.normal_stiffness,
            2.0 * dt * c.tangential_damping + dt * dt * c.tangential_stiffness,
            dt * dt * c.rolling_stiffness,
        ]
    }

    /// `(1+α)/4`, the factor of the local damping and of the limit's `4M`.
    fn factor(&self) -> f64 {
        0.25 * (1.0 + self.alpha)
    }
}

/// Factor (≥ 1) by which a particle's inertial mass and moment of inertia must grow to bring
/// its [`TwoStep::index`] `index` down to `limit`: `(index/limit)²`, since the index falls at
/// least as `1/√factor` (the stiffnesses over the mass as `1/factor`, the dashpots, whose
/// `√(S m*)` grows by at most `√factor`, as `1/√factor`).
pub fn stability_factor(index: f64, limit: f64) -> f64 {
    if index > limit {
        (index / limit).powi(2)
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// A link of normal `n` and arm `arm` (m) with the given stiffnesses (N/m, N m/rad) and
    /// dashpots (N s/m).
    fn link(n: DVec3, arm: f64, k: [f64; 3], g: [f64; 2]) -> ContactLink {
        ContactLink {
            normal: n,
            arm,
            contact: LinearContact {
                normal_stiffness: k[0],
                tangential_stiffness: k[1],
                rolling_stiffness: k[2],
                normal_damping: g[0],
                tangential_damping: g[1],
            },
        }
    }

    #[test]
    fn two_step_index_of_one_contact_is_its_largest_mode() {
        let (m, r, dt, alpha) = (2e-6, 5e-4, 1e-7, 0.7);
        let i = 0.4 * m * r * r;
        // Undamped normal spring, no local damping: (ωΔt)²/4, 1 where the leapfrog fails.
        let n = DVec3::new(0.6, 0.0, 0.8);
        let two = |alpha| TwoStep {
            mass: m,
            inertia: i,
            dt,
            alpha,
        };
        let undamped = two(0.0).index([link(n, r, [4e7, 0.0, 0.0], [0.0; 2])].into_iter());
        assert!((undamped / (dt * dt * 4e7 / (4.0 * m)) - 1.0).abs() < 1e-12);
        // Normal and tangential act on orthogonal modes: the larger of
        // (1+α)(2Δtγ_n + Δt²S_n)/(4m) and (1+α)(2Δtγ_t + Δt²S_t)(1/m + ℓ²/I)/4, for the arm ℓ.
        let (k, g) = ([4e7, 3e7, 0.0], [6.0, 2.0]);
        let ln = (1.0 + alpha) * (2.0 * dt * g[0] + dt * dt * k[0]) / (4.0 * m);
        let lt = (1.0 + alpha) * (2.0 * dt * g[1] + dt * dt * k[1]) * (1.0 / m + r * r / i) / 4.0;
        let one = [link(n, r, k, g)];
        let index = two(alpha).index(one.into_iter());
        assert!(
            (index / ln.max(lt) - 1.0).abs() < 1e-12,
            "{index} vs {ln}, {lt}"
        );
        let bound = two(alpha).bound(one.into_iter());
        assert!((bound / (ln + lt) - 1.0).abs() < 1e-12);
        // Rolling stiffness acts on the spin alone: (1+α)Δt²k_r/(4I) without other springs.
        let rolling = two(alpha).index([link(n, r, [0.0, 0.0, 2.0], [0.0; 2])].into_iter());
        assert!((rolling / ((1.0 + alpha) * dt * dt * 2.0 / (4.0 * i)) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn two_step_bound_bounds_the_index_and_the_factor_brings_it_to_the_limit() {
        use crate::dem::contact::law::ContactLaw;
        use crate::dem::materials::{ContactModel, Material, PairParameters};
        let grain = Material {
            youngs_modulus_pa: 70e9,
            poisson_ratio: 0.25,
        };
        let law = ContactLaw::new(&PairParameters::new(
            ContactModel::HertzMindlin,
            &grain,
            &grain,
            0.5,
            0.5,
            0.1,
        ));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (r, dt, alpha, limit) = (7e-4, 6.4e-8, 0.7, 0.8);
        for trial in 0..200 {
            let m0 = 3.6e-6;
            // A large grain among up to 80 fragments of inertial masses 0.3–2 times its own.
            let contacts: Vec<(DVec3, f64, f64)> = (0..rng.random_range(1..80))
                .map(|_| {
                    let n = DVec3::from_array(std::array::from_fn(|_| rng.random_range(-1.0..1.0)));
                    (
                        n.normalize(),
                        rng.random_range(2e5..8e6),
                        m0 * rng.random_range(0.3..2.0),
                    )
                })
                .collect();
            let links = |m: f64| {
                contacts.iter().map(move |&(n, st, mo)| {
                    let m_eff = m * mo / (m + mo);
                    let contact = law.linearised(st, m_eff, 0.5 * r).expect("touching");
                    ContactLink {
                        normal: n,
                        arm: r,
                        contact,
                    }
                })
            };
            let two = |mass: f64| TwoStep {
                mass,
                inertia: 0.4 * mass * r * r,
                dt,
                alpha,
            };
            let index = two(m0).index(links(m0));
            let bound = two(m0).bound(links(m0));
            assert!(
                index <= bound * (1.0 + 1e-12),
                "trial {trial}: {index} > {bound}"
            );
            let f = stability_factor(index, limit);
            assert!(f >= 1.0);
            let m1 = m0 * f;
            let after = two(m1).index(links(m1));
            assert!(
                after <= limit * (1.0 + 1e-12),
                "trial {trial}: {index} → {after}"
            );
            if index <= limit {
                assert_eq!(f, 1.0);
            }
        }
    }

    /// A chunk of `n` particles with random state, and some special values: velocity
    /// components at `±0` and NaN, a force of `±0`, a NaN force, an infinite position, an
    /// infinite velocity and a spin of −∞.
    fn chunk(n: usize, seed: u64) -> [Vec<DVec3>; 5] {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut v3 = |scale: f64| {
            (0..n)
                .map(|_| {
                    DVec3::from_array(std::array::from_fn(|_| rng.random_range(-scale..scale)))
                })
                .collect::<Vec<_>>()
        };
        let (pos, mut force, torque, mut vel, mut omega) =
            (v3(1e-2), v3(1.0), v3(1e-3), v3(1e-2), v3(10.0));
        omega[20].y = f64::NEG_INFINITY;
        vel[3].x = 0.0;
        vel[4].y = -0.0;
        vel[11] = DVec3::ZERO;
        vel[5].x = f64::NAN;
        force[9] = DVec3::new(-0.0, 0.0, -0.0);
        force[n - 2].y = f64::NAN;
        vel[n - 9].z = f64::INFINITY;
        let mut pos = pos;
        pos[17].x = f64::INFINITY;
        [pos, force, torque, vel, omega]
    }

    /// The same value to the bit, or both NaN (whose sign x86 takes from whichever operand the
    /// compiler put first).
    fn same(a: f64, b: f64) -> bool {
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    fn same_all(a: &[DVec3], b: &[DVec3]) -> bool {
        a.len() == b.len()
            && a.iter()
                .zip(b)
                .all(|(x, y)| (0..3).all(|c| same(x[c], y[c])))
    }

    /// Both passes over the chunk `s` (and `net2`), the one-at-a-time one or the AVX-512 one.
    #[cfg(target_arch = "x86_64")]
    fn run_pass(
        c: &Finish,
        s: &mut [Vec<DVec3>; 5],
        masses: &[Vec<f64>; 3],
        net2: &mut [f64],
        simd: bool,
    ) -> FinishSums {
        let [pos, force, torque, vel, omega] = s;
        let p = FinishChunk {
            pos,
            force,
            torque,
            vel,
            omega,
            mass: &masses[0],
            inertial_mass: &masses[1],
            inertia: &masses[2],
            net2,
        };
        if simd {
            // SAFETY: the callers check for AVX-512 F; the slices have one entry per particle.
            unsafe { finish_avx512(c, p) }
        } else {
            let mut sums = FinishSums::default();
            finish_from(c, p, 0, &mut sums);
            sums
        }
    }

    /// Runs both passes on the chunk `s` and asserts that they agree on every value (NaN as
    /// NaN) and on the first bad particle, which it returns.
    #[cfg(target_arch = "x86_64")]
    fn both_passes_agree(
        c: &Finish,
        s: [Vec<DVec3>; 5],
        masses: &[Vec<f64>; 3],
        case: usize,
    ) -> Option<usize> {
        let n = s[0].len();
        let (mut a, mut b) = (s.clone(), s);
        let (mut na, mut nb) = (vec![0.0; n], vec![0.0; n]);
        let sa = run_pass(c, &mut a, masses, &mut na, false);
        let sb = run_pass(c, &mut b, masses, &mut nb, true);
        assert_eq!(sa.bad, sb.bad, "case {case}");
        assert!(same(sa.gravity_power, sb.gravity_power), "case {case}");
        assert!(same(sa.local_damping, sb.local_damping), "case {case}");
        for (k, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!(same_all(x, y), "case {case}, array {k}");
        }
        assert!(na.iter().zip(&nb).all(|(x, y)| same(*x, *y)), "case {case}");
        sa.bad
    }

    /// Random chunks of 7 to 64 particles with special values (±0, ±∞, NaN, subnormals, huge)
    /// anywhere, in random modes: the AVX-512 pass gives what the one-at-a-time pass gives.
    #[test]
    fn finish_eight_at_a_time_agrees_on_random_chunks_with_special_values() {
        #[cfg(target_arch = "x86_64")]
        {
            if !std::arch::is_x86_feature_detected!("avx512f") {
                eprintln!("no AVX-512 here: nothing to compare");
                return;
            }
            let specials = [
                0.0,
                -0.0,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NAN,
                5e-324,
                1e308,
            ];
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
            for case in 0..2000 {
                let n = [7, 8, 13, 16, 24, 45, 64][case % 7];
                let rare = [0.0, 0.02, 0.1, 0.5][case / 7 % 4];
                let mut v3 = |scale: f64| -> Vec<DVec3> {
                    (0..n)
                        .map(|_| {
                            DVec3::from_array(std::array::from_fn(|_| {
                                if rng.random_bool(rare) {
                                    specials[rng.random_range(0..specials.len())]
                                } else {
                                    rng.random_range(-scale..scale)
                                }
                            }))
                        })
                        .collect()
                };
                let s = [v3(1e-2), v3(1.0), v3(1e-3), v3(1e-2), v3(10.0)];
                let mass: Vec<f64> = (0..n).map(|_| rng.random_range(1e-6..1e-5)).collect();
                let masses = [
                    mass.clone(),
                    mass.iter().map(|m| m * 100.0).collect(),
                    mass.iter().map(|m| m * 1e-7).collect(),
                ];
                let c = Finish {
                    gravity: [
                        DVec3::new(0.0, 0.0, -9.81),
                        DVec3::new(0.3, -0.2, -9.81),
                        DVec3::ZERO,
                    ][rng.random_range(0..3)],
                    alpha: [0.0, -0.0, 0.7, f64::NAN][rng.random_range(0..4)],
                    dt: [1e-6, 0.0, f64::NAN][rng.random_range(0..3)],
                    look_ahead: rng.random_bool(0.5),
                    measure_unbalance: rng.random_bool(0.5),
                };
                both_passes_agree(&c, s, &masses, case);
            }
        }
    }

    /// The AVX-512 pass gives the bits of the one-at-a-time pass, in every mode, with a tail of
    /// particles past the last eight and special values among them.
    #[test]
    fn finish_eight_at_a_time_gives_the_bits_of_one_at_a_time() {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if !has!("avx512f") {
                eprintln!("no AVX-512 here: nothing to compare");
                return;
            }
            let n = 45;
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let mass: Vec<f64> = (0..n).map(|_| rng.random_range(1e-6..1e-5)).collect();
            let inertial: Vec<f64> = mass.iter().map(|m| m * 100.0).collect();
            let inertia: Vec<f64> = mass.iter().map(|m| m * 1e-7).collect();
            for (case, (alpha, dt, look_ahead, measure)) in [
                (0.0, 1e-6, false, true),
                (0.7, 1e-6, false, false),
                (0.0, 1e-6, true, false),
                (0.7, 1e-6, true, true),
                (0.7, 0.0, true, true),
            ]
            .into_iter()
            .enumerate()
            {
                let c = Finish {
                    gravity: DVec3::new(0.3, -0.2, -9.81),
                    alpha,
                    dt,
                    look_ahead,
                    measure_unbalance: measure,
                };
                let masses = [mass.clone(), inertial.clone(), inertia.clone()];
                let bad = both_passes_agree(&c, chunk(n, case as u64), &masses, case);
                assert_eq!(bad, Some(17), "case {case}");
            }
        }
    }

    #[test]
    fn local_damping_opposes_velocity() {
        let mut f = DVec3::new(1.0, -2.0, 0.5);
        let p = local_damping(&mut f, DVec3::new(1.0, 1.0, 0.0), 0.5);
        assert_eq!(f, DVec3::new(0.5, -3.0, 0.5));
        assert!((p - (0.5 + 1.0)).abs() < 1e-15);
    }
}
