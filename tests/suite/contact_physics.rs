//! Contact physics against analytic solutions (SCIENCE.md §1 and §7 items 1–3).
//!
//! 1. Hertz head-on impacts (sphere–sphere, sphere–plane): peak force and contact duration
//!    against Hertz theory, kinetic energy conserved by an elastic impact.
//! 2. Restitution sweep for Hertz–Mindlin and linear contacts: measured `e` against the input,
//!    against an independent integration of the same force law and, for the linear law, against
//!    its closed-form solution (with the no-attraction clamp).
//! 3. A sphere on an incline: stick/slide with rotation locked, roll/slip when free, and energy
//!    conservation of an elastic bouncing sphere under gravity.
//!
//! Run with `cargo test --test suite contact_physics:: -- --nocapture` to print the measured tables
//! (copied into docs/verification_contact.md).

use grainbreak::dem::materials::rayleigh_time_step;
use grainbreak::dem::particles::sphere_volume;
use grainbreak::dem::{
    ContactModel, Material, PairParameters, ParticleSet, SolverParameters, Wall, WallShape, World,
};
use grainbreak::math::DVec3;

/// Glass-like grains (the Hertz impact tests).
const GLASS: Material = Material {
    youngs_modulus_pa: 70e9,
    poisson_ratio: 0.25,
};
/// A soft solid: long contacts compared with the flight time, so the gravity tests stay short.
const SOFT: Material = Material {
    youngs_modulus_pa: 1e7,
    poisson_ratio: 0.25,
};
const RHO: f64 = 2650.0;
const RADIUS: f64 = 1e-3;
const G: f64 = 9.81;
/// `∫₀¹ (1 − x^{5/2})^{−1/2} dx = (2/5) Γ(2/5) Γ(1/2) / Γ(9/10)`: half the Hertz contact time
/// in units of `δ_max / v`, so `t_c = 2 · 1.47164 δ_max / v = 2.8683 (m*²/(R* E*² v))^{1/5}`.
const HERTZ_HALF_TIME: f64 = 1.471_637_592_162_352_3;

fn solver(dt: f64, gravity: DVec3) -> SolverParameters {
    SolverParameters {
        dt,
        gravity,
        local_damping: 0.0,
        skin: 0.1 * RADIUS,
    }
}

fn params(model: ContactModel, m: &Material, friction: f64, restitution: f64) -> PairParameters {
    PairParameters::new(model, m, m, friction, restitution, 0.0)
}

fn plane(point: DVec3, normal: DVec3, params: PairParameters) -> Wall {
    Wall {
        name: "plane".into(),
        shape: WallShape::Plane { point, normal },
        velocity: DVec3::ZERO,
        params,
    }
}

fn grain_mass() -> f64 {
    RHO * sphere_volume(RADIUS)
}

/// Hertz theory of an elastic head-on impact at closing speed `v`.
struct HertzTheory {
    e_star: f64,
    r_eff: f64,
    m_eff: f64,
    v: f64,
}

impl HertzTheory {
    /// `δ_max = (15 m* v² / (16 E* √R*))^{2/5}`, m.
    fn delta_max(&self) -> f64 {
        (15.0 * self.m_eff * self.v * self.v / (16.0 * self.e_star * self.r_eff.sqrt())).powf(0.4)
    }
    /// `F_max = (4/3) E* √R* δ_max^{3/2}`, N.
    fn peak_force(&self) -> f64 {
        4.0 / 3.0 * self.e_star * self.r_eff.sqrt() * self.delta_max().powf(1.5)
    }
    /// Exact contact duration `2 · 1.47164 δ_max / v`, s.
    fn duration(&self) -> f64 {
        2.0 * HERTZ_HALF_TIME * self.delta_max() / self.v
    }
    /// The rounded textbook form `2.87 (m*² / (R* E*² v))^{1/5}`, s.
    fn duration_287(&self) -> f64 {
        2.87 * (self.m_eff.powi(2) / (self.r_eff * self.e_star.powi(2) * self.v)).powf(0.2)
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Target {
    /// An identical sphere coming the other way (each at `v/2`).
    Sphere,
    /// A fixed plane wall.
    Plane,
}

/// What one head-on impact measured.
#[derive(Debug)]
struct Impact {
    peak_force: f64,
    duration: f64,
    restitution: f64,
    ke_before: f64,
    ke_after: f64,
}

/// Parabolic refinement of the largest of a sampled series (uniform spacing).
fn sampled_peak(f: &[f64]) -> f64 {
    let k = (0..f.len()).max_by(|&a, &b| f[a].total_cmp(&f[b])).unwrap();
    if k == 0 || k + 1 == f.len() {
        return f[k];
    }
    let (a, b, c) = (f[k - 1], f[k], f[k + 1]);
    let curv = a - 2.0 * b + c;
    if curv >= 0.0 {
        b
    } else {
        b - (a - c).powi(2) / (8.0 * curv)
    }
}

/// A head-on impact at closing speed `v` (m/s), time step `dt` (s), no gravity.
/// Contact start and end are interpolated linearly between the steps where the overlap
/// changes sign; the restitution is the ratio of closing speeds after and before.
fn impact(target: Target, p: PairParameters, v: f64, dt: f64) -> Impact {
    let mut ps = ParticleSet::default();
    let gap = 5.5 * v * dt;
    let walls = match target {
        Target::Sphere => {
            ps.push(DVec3::new(-(RADIUS + 0.5 * gap), 0.0, 0.0), RADIUS, RHO);
            ps.push(DVec3::new(RADIUS + 0.5 * gap, 0.0, 0.0), RADIUS, RHO);
            ps.vel[0] = DVec3::X * (0.5 * v);
            ps.vel[1] = -DVec3::X * (0.5 * v);
            Vec::new()
        }
        Target::Plane => {
            ps.push(DVec3::new(0.0, 0.0, RADIUS + gap), RADIUS, RHO);
            ps.vel[0] = -DVec3::Z * v;
            vec![plane(DVec3::ZERO, DVec3::Z, p)]
        }
    };
    let mut w = World::new(ps, walls, p, solver(dt, DVec3::ZERO));
    if target == Target::Sphere {
        assert_eq!(w.contacts.len(), 1, "the pair must be in the Verlet list");
    }
    let closing = |w: &World| match target {
        Target::Sphere => (w.particles.vel[0] - w.particles.vel[1]).x,
        Target::Plane => -w.particles.vel[0].z,
    };
    let overlap = |w: &World| match target {
        Target::Sphere => 2.0 * RADIUS - (w.particles.pos[1] - w.particles.pos[0]).length(),
        Target::Plane => RADIUS - w.particles.pos[0].z,
    };
    let force = |w: &World| match target {
        Target::Sphere => w.contacts.normal_force[0],
        Target::Plane => w.last.wall_force[0].z,
    };
    let v_in = closing(&w);
    let ke_before = w.kinetic_energy();
    let (mut t_start, mut t_end) = (None, None);
    let mut forces = Vec::new();
    let (mut o_prev, mut t_prev) = (overlap(&w), w.time);
    for _ in 0..1_000_000 {
        w.step().expect("finite");
        let (o, t) = (overlap(&w), w.time);
        if o_prev <= 0.0 && o > 0.0 && t_start.is_none() {
            t_start = Some(t_prev + (t - t_prev) * (-o_prev) / (o - o_prev));
        }
        if t_start.is_some() {
            forces.push(force(&w));
        }
        if o_prev > 0.0 && o <= 0.0 {
            t_end = Some(t_prev + (t - t_prev) * o_prev / (o_prev - o));
            break;
        }
        (o_prev, t_prev) = (o, t);
    }
    let (t_start, t_end) = (
        t_start.expect("contact began"),
        t_end.expect("contact ended"),
    );
    assert_eq!(force(&w), 0.0, "separated");
    Impact {
        peak_force: sampled_peak(&forces),
        duration: t_end - t_start,
        restitution: -closing(&w) / v_in,
        ke_before,
        ke_after: w.kinetic_energy(),
    }
}

#[test]
fn hertz_head_on_impact_matches_theory() {
    let p = params(ContactModel::HertzMindlin, &GLASS, 0.0, 1.0);
    let m = grain_mass();
    println!("\nHertz head-on impact, E = 70 GPa, nu = 0.25, r = 1 mm, rho = 2650, dt = t_c/100");
    println!(
        "| target | v (m/s) | F_max theory (N) | F_max error | t_c theory (s) | t_c error | t_c error vs 2.87 form | KE after/before − 1 |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for target in [Target::Sphere, Target::Plane] {
        let (r_eff, m_eff) = match target {
            Target::Sphere => (0.5 * RADIUS, 0.5 * m),
            Target::Plane => (RADIUS, m),
        };
        for v in [0.1, 1.0] {
            let th = HertzTheory {
                e_star: p.e_star,
                r_eff,
                m_eff,
                v,
            };
            let dt = th.duration() / 100.0;
            assert!(dt < rayleigh_time_step(RADIUS, RHO, &GLASS));
            let out = impact(target, p, v, dt);
            let f_err = out.peak_force / th.peak_force() - 1.0;
            let t_err = out.duration / th.duration() - 1.0;
            let t287_err = out.duration / th.duration_287() - 1.0;
            let ke_err = out.ke_after / out.ke_before - 1.0;
            println!(
                "| {target:?} | {v} | {:.5e} | {f_err:+.2e} | {:.5e} | {t_err:+.2e} | {t287_err:+.2e} | {ke_err:+.1e} |",
                th.peak_force(),
                th.duration()
            );
            assert!(
                f_err.abs() < 0.02,
                "{target:?} v={v}: peak force error {f_err}"
            );
            assert!(
                t_err.abs() < 0.02,
                "{target:?} v={v}: duration error {t_err}"
            );
            assert!(
                t287_err.abs() < 0.02,
                "{target:?} v={v}: duration error (2.87 form) {t287_err}"
            );
            assert!(
                ke_err.abs() < 1e-4,
                "{target:?} v={v}: kinetic energy error {ke_err}"
            );
            assert!(
                (out.restitution - 1.0).abs() < 1e-4,
                "{target:?} v={v}: e = {}",
                out.restitution
            );
        }
    }
}

/// Restitution of a clamped (never attractive) normal law `F = max(0, f(δ, δ̇))` by an
/// independent RK4 integration of `m* δ̈ = −F` from `δ = 0`, `δ̇ = v0` until `δ < 0`.
fn reference_restitution(force: impl Fn(f64, f64) -> f64, m_eff: f64, v0: f64, h: f64) -> f64 {
    let acc = |d: f64, u: f64| {
        if d > 0.0 {
            -force(d, u).max(0.0) / m_eff
        } else {
            0.0
        }
    };
    let (mut d, mut u) = (0.0f64, v0);
    for _ in 0..100_000_000u64 {
        let (k1d, k1u) = (u, acc(d, u));
        let (k2d, k2u) = (u + 0.5 * h * k1u, acc(d + 0.5 * h * k1d, u + 0.5 * h * k1u));
        let (k3d, k3u) = (u + 0.5 * h * k2u, acc(d + 0.5 * h * k2d, u + 0.5 * h * k2u));
        let (k4d, k4u) = (u + h * k3u, acc(d + h * k3d, u + h * k3u));
        d += h / 6.0 * (k1d + 2.0 * k2d + 2.0 * k3d + k4d);
        u += h / 6.0 * (k1u + 2.0 * k2u + 2.0 * k3u + k4u);
        if d < 0.0 {
            return -u / v0;
        }
    }
    panic!("reference integration did not separate");
}

/// Closed-form restitution of the linear spring–dashpot with damping ratio `ζ = −β` when the
/// normal force is clamped at zero: the bodies separate when `k δ + γ δ̇ = 0`, i.e. where the
/// receding speed peaks, giving `e = exp(−2ζ arccos ζ / √(1−ζ²))` (`ζ < 1`; the unclamped law
/// gives `exp(−πζ/√(1−ζ²))`, the input `e`). Schwager & Pöschel (2007).
/// For `ζ > 1` (overdamped) the same expression continues as `exp(−2ζ arccosh ζ / √(ζ²−1))`,
/// and `ζ = 1` gives `e⁻²`: with the clamp no underdamped dashpot reaches `e < e⁻² ≈ 0.135`.
/// Measured here: the Hertz law with its `δ^{1/4}` dashpot (`2√(5/6)` factor) follows the same
/// curve, as an RK4 integration of that law shows to 1e-6.
fn clamped_restitution(beta: f64) -> f64 {
    let z = -beta;
    let c = if (z - 1.0).abs() < 1e-9 {
        1.0
    } else if z < 1.0 {
        z.acos() / (1.0 - z * z).sqrt()
    } else {
        z.acosh() / (z * z - 1.0).sqrt()
    };
    (-2.0 * z * c).exp()
}

const SWEEP: [f64; 5] = [0.1, 0.3, 0.5, 0.7, 0.9];
const LINEAR_KN: f64 = 1e4;

struct SweepRow {
    e_in: f64,
    hertz: [f64; 2],
    hertz_ref: f64,
    hertz_exact: f64,
    linear: f64,
    linear_exact: f64,
    linear_ref: f64,
}

/// The sweep, sphere–sphere head-on: Hertz at 0.1 and 1 m/s, linear at 0.1 m/s, each with
/// dt = contact time / 1000. `beta_of` replaces the engine's `β(e)` when given.
fn restitution_sweep(beta_of: Option<fn(f64) -> f64>) -> Vec<SweepRow> {
    let m_eff = 0.5 * grain_mass();
    let r_eff = 0.5 * RADIUS;
    let with_beta = |mut p: PairParameters, e: f64| {
        if let Some(f) = beta_of {
            p.beta = f(e);
        }
        p
    };
    SWEEP
        .iter()
        .map(|&e_in| {
            let ph = with_beta(params(ContactModel::HertzMindlin, &GLASS, 0.0, e_in), e_in);
            let mut hertz = [0.0; 2];
            for (k, v) in [0.1, 1.0].into_iter().enumerate() {
                let th = HertzTheory {
                    e_star: ph.e_star,
                    r_eff,
                    m_eff,
                    v,
                };
                hertz[k] = impact(Target::Sphere, ph, v, th.duration() / 1000.0).restitution;
            }
            let th = HertzTheory {
                e_star: ph.e_star,
                r_eff,
                m_eff,
                v: 0.1,
            };
            let (es, beta) = (ph.e_star, ph.beta);
            let hertz_ref = reference_restitution(
                |d, u| {
                    let sn = 2.0 * es * (r_eff * d).sqrt();
                    let gamma = -2.0 * (5.0f64 / 6.0).sqrt() * beta * (sn * m_eff).sqrt();
                    2.0 / 3.0 * sn * d + gamma * u
                },
                m_eff,
                0.1,
                th.duration() / 200_000.0,
            );
            let kn = LINEAR_KN;
            let pl = with_beta(
                params(ContactModel::Linear { kn, ks: kn }, &GLASS, 0.0, e_in),
                e_in,
            );
            let t_lin = std::f64::consts::PI * (m_eff / kn).sqrt();
            let linear = impact(Target::Sphere, pl, 0.1, t_lin / 1000.0).restitution;
            let gamma = -2.0 * pl.beta * (kn * m_eff).sqrt();
            let linear_ref =
                reference_restitution(|d, u| kn * d + gamma * u, m_eff, 0.1, t_lin / 200_000.0);
            SweepRow {
                e_in,
                hertz,
                hertz_ref,
                hertz_exact: clamped_restitution(ph.beta),
                linear,
                linear_exact: clamped_restitution(pl.beta),
                linear_ref,
            }
        })
        .collect()
}

fn print_sweep(title: &str, rows: &[SweepRow]) {
    println!("\n{title}");
    println!(
        "| e_in | Hertz e (0.1 m/s) | Hertz e (1 m/s) | Hertz law, RK4 | Hertz e/e_in − 1 | Hertz engine/RK4 − 1 | linear e | clamped closed form | linear e/e_in − 1 | linear engine/closed form − 1 |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        println!(
            "| {} | {:.4} | {:.4} | {:.4} | {:+.4} | {:+.1e} | {:.4} | {:.4} | {:+.4} | {:+.1e} |",
            r.e_in,
            r.hertz[0],
            r.hertz[1],
            r.hertz_ref,
            r.hertz[0] / r.e_in - 1.0,
            r.hertz[0] / r.hertz_ref - 1.0,
            r.linear,
            r.linear_exact,
            r.linear / r.e_in - 1.0,
            r.linear / r.linear_exact - 1.0,
        );
    }
}

/// The engine integrates both damped laws as written (clamp included): within 1% of an
/// independent RK4 integration and of the closed form, the time-step error being first order
/// (the dashpot sees the half-step velocity) and about 0.1% at dt = t/1000 for e = 0.1.
/// Against the input `e` both laws read high, by the no-attraction clamp alone (see
/// `clamped_restitution`): the table is what docs/verification_contact.md records.
#[test]
fn restitution_sweep_matches_the_force_laws() {
    let rows = restitution_sweep(None);
    print_sweep(
        "Restitution sweep (engine β = ln e/√(ln²e+π²)), sphere–sphere head-on, dt = t/1000",
        &rows,
    );
    for r in &rows {
        let e = r.e_in;
        // The references agree with each other (checks the RK4 reference and the closed form).
        assert!(
            (r.linear_ref / r.linear_exact - 1.0).abs() < 1e-4,
            "linear RK4 vs closed form, e_in={e}"
        );
        assert!(
            (r.hertz_ref / r.hertz_exact - 1.0).abs() < 1e-4,
            "Hertz RK4 vs closed form, e_in={e}"
        );
        // The engine integrates its laws.
        assert!(
            (r.linear / r.linear_exact - 1.0).abs() < 0.01,
            "linear e_in={e}: {}",
            r.linear
        );
        for h in r.hertz {
            assert!((h / r.hertz_ref - 1.0).abs() < 0.01, "Hertz e_in={e}: {h}");
        }
        // Hertz with a δ^{1/4} dashpot: e does not depend on the impact speed.
        assert!(
            (r.hertz[1] / r.hertz[0] - 1.0).abs() < 0.005,
            "Hertz e_in={e}: speed dependence"
        );
    }
}

/// The damping ratio `ζ` whose clamped restitution is `e` (bisection on the monotone
/// `clamped_restitution`), returned as `β = −ζ`: the correction proposed for `damping_beta`.
fn clamp_corrected_beta(e: f64) -> f64 {
    if e >= 1.0 {
        return 0.0;
    }
    let (mut lo, mut hi) = (0.0f64, 1e3f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if clamped_restitution(-mid) > e {
            lo = mid
        } else {
            hi = mid
        }
    }
    -0.5 * (lo + hi)
}

/// With `β` from the clamped relation both laws return the input `e` within 1%.
#[test]
fn clamp_corrected_damping_recovers_the_input_restitution() {
    let rows = restitution_sweep(Some(clamp_corrected_beta));
    print_sweep(
        "Restitution sweep with the proposed clamp-corrected β",
        &rows,
    );
    for r in &rows {
        assert!(
            (r.linear / r.e_in - 1.0).abs() < 0.01,
            "linear e_in={}: {}",
            r.e_in,
            r.linear
        );
        for h in r.hertz {
            assert!(
                (h / r.e_in - 1.0).abs() < 0.01,
                "Hertz e_in={}: {h}",
                r.e_in
            );
        }
    }
}

/// Least-squares fit of `y = c0 + c1 τ + c2 τ²` (`τ = t − mean t`); returns `(c1, 2 c2)`, the
/// velocity at the window's mean time and the acceleration.
fn quadratic_fit(t: &[f64], y: &[f64]) -> (f64, f64) {
    let tm = t.iter().sum::<f64>() / t.len() as f64;
    let mut s = [0.0f64; 5];
    let mut b = [0.0f64; 3];
    for (&ti, &yi) in t.iter().zip(y) {
        let tau = ti - tm;
        let mut p = 1.0;
        for (k, sk) in s.iter_mut().enumerate() {
            *sk += p;
            if k < 3 {
                b[k] += p * yi;
            }
            p *= tau;
        }
    }
    let a = [[s[0], s[1], s[2]], [s[1], s[2], s[3]], [s[2], s[3], s[4]]];
    let det3 = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det3(a);
    let col = |k: usize| {
        let mut m = a;
        for r in 0..3 {
            m[r][k] = b[r];
        }
        det3(m) / d
    };
    (col(1), 2.0 * col(2))
}

/// Least-squares slope of `y(t)`.
fn linear_slope(t: &[f64], y: &[f64]) -> f64 {
    let n = t.len() as f64;
    let (tm, ym) = (t.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (&ti, &yi) in t.iter().zip(y) {
        sxy += (ti - tm) * (yi - ym);
        sxx += (ti - tm) * (ti - tm);
    }
    sxy / sxx
}

/// What a run on the incline measured (along the downslope direction `s`).
#[derive(Debug)]
struct InclineRun {
    /// Fitted acceleration of the centre over the last three quarters of the run, m/s².
    accel: f64,
    /// Fitted rate of change of the contact-point slip velocity, m/s².
    slip_rate: f64,
    /// Centre speed and contact-point slip velocity at the end, m/s.
    final_speed: f64,
    final_slip: f64,
    /// Largest |displacement| over the run, and displacement over its second half, m.
    max_disp: f64,
    late_disp: f64,
    /// Largest elastic tangential displacement the contact holds, `μ F_n / k_t`, m.
    spring_cap: f64,
    /// Largest `|F_t| / (μ F_n)` seen.
    coulomb_ratio: f64,
    duration: f64,
    /// Lever arm of the contact force, `r − δ/2` (the engine's contact point), m.
    arm: f64,
}

/// A sphere released at rest on a plane at its static overlap under `g cos θ`, with the slope
/// made either by tilting gravity (plane normal z) or by tilting the plane (gravity −z).
/// Restitution 1: no dashpots. Time step 0.05 / ω of the stiffest contact mode.
fn incline(theta: f64, mu: f64, locked: bool, tilted_plane: bool) -> InclineRun {
    let duration = 0.05;
    let (n, gravity) = if tilted_plane {
        (DVec3::new(-theta.sin(), 0.0, theta.cos()), -DVec3::Z * G)
    } else {
        (DVec3::Z, DVec3::new(theta.sin(), 0.0, -theta.cos()) * G)
    };
    let s = (gravity - n * gravity.dot(n)).normalize();
    let wp = params(ContactModel::HertzMindlin, &SOFT, mu, 1.0);
    let m = grain_mass();
    let f_n = m * G * theta.cos();
    let d0 = (f_n / (4.0 / 3.0 * wp.e_star * RADIUS.sqrt())).powf(2.0 / 3.0);
    let k_n = 2.0 * wp.e_star * (RADIUS * d0).sqrt();
    let k_t = 8.0 * wp.g_star * (RADIUS * d0).sqrt();
    let dt = 0.05 / (k_n.max(3.5 * k_t) / m).sqrt();
    assert!(dt < 0.2 * rayleigh_time_step(RADIUS, RHO, &SOFT));
    let mut ps = ParticleSet::default();
    let x0 = n * (RADIUS - d0);
    ps.push(x0, RADIUS, RHO);
    if locked {
        ps.inertia[0] = 1e30;
    }
    let mut w = World::new(ps, vec![plane(DVec3::ZERO, n, wp)], wp, solver(dt, gravity));
    let arm = RADIUS - 0.5 * d0;
    let steps = (duration / dt).ceil() as usize;
    let (mut t, mut x, mut slip) = (Vec::new(), Vec::new(), Vec::new());
    let mut coulomb_ratio = 0.0f64;
    for _ in 0..steps {
        w.step().expect("finite");
        let p = &w.particles;
        t.push(w.time);
        x.push((p.pos[0] - x0).dot(s));
        slip.push((p.vel[0] + p.omega[0].cross(-n * arm)).dot(s));
        let f = w.wall_contacts.force(0, 0);
        let fnorm = f.dot(n);
        assert!(fnorm > 0.0, "the sphere stays on the plane");
        coulomb_ratio = coulomb_ratio.max((f - n * fnorm).length() / (mu * fnorm));
    }
    let from = steps / 4;
    let (_, accel) = quadratic_fit(&t[from..], &x[from..]);
    InclineRun {
        accel,
        slip_rate: linear_slope(&t[from..], &slip[from..]),
        final_speed: w.particles.vel[0].dot(s),
        final_slip: *slip.last().unwrap(),
        max_disp: x.iter().fold(0.0f64, |a, &b| a.max(b.abs())),
        late_disp: (x[steps - 1] - x[steps / 2]).abs(),
        spring_cap: mu * f_n / k_t,
        coulomb_ratio,
        duration,
        arm,
    }
}

const MU: f64 = 0.5;

/// §7 item 3 (a): rotation locked, a block-like sphere sticks below tan θ = μ and slides above
/// with a = g (sin θ − μ cos θ).
#[test]
fn locked_sphere_sticks_below_and_slides_above_the_friction_angle() {
    println!("\nIncline, rotation locked, mu = {MU}");
    println!(
        "| tan θ | regime | a theory (m/s²) | a measured (m/s²) | error | max |x| (m) | max |x| theory (m) | |Δx| second half (m) | μF_n/k_t (m) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (tan, tilted_plane) in [
        (0.2, false),
        (0.45, false),
        (0.55, false),
        (1.0, false),
        (1.0, true),
    ] {
        let theta = f64::atan(tan);
        let r = incline(theta, MU, true, tilted_plane);
        let slides = tan > MU;
        let a_th = if slides {
            G * (theta.sin() - MU * theta.cos())
        } else {
            0.0
        };
        let err = if slides {
            r.accel / a_th - 1.0
        } else {
            f64::NAN
        };
        // Sticking, released at rest with an unloaded spring, the undamped contact overshoots:
        // with ρ = tan θ / μ and c = μF_n/k_t the centre travels 2ρc (ρ ≤ ½, no slip) or
        // c + c(ρ − ½)/(1 − ρ) = c/(2(1 − ρ)) (ρ > ½: it slips at the cap until its kinetic
        // energy is spent), then oscillates in place, peak to peak 2ρc or 2(1 − ρ)c.
        let rho = tan / MU;
        let (reach, swing) = if rho <= 0.5 {
            (2.0 * rho, 2.0 * rho)
        } else {
            (0.5 / (1.0 - rho), 2.0 * (1.0 - rho))
        };
        let (reach, swing) = (reach * r.spring_cap, swing * r.spring_cap);
        println!(
            "| {tan}{} | {} | {a_th:.5} | {:.5} | {err:+.1e} | {:.3e} | {} | {:.2e} | {:.3e} |",
            if tilted_plane { " (tilted plane)" } else { "" },
            if slides { "slides" } else { "sticks" },
            r.accel,
            r.max_disp,
            if slides {
                "–".to_string()
            } else {
                format!("{reach:.3e}")
            },
            r.late_disp,
            r.spring_cap
        );
        assert!(
            r.coulomb_ratio <= 1.0 + 1e-9,
            "Coulomb cap exceeded: {}",
            r.coulomb_ratio
        );
        if slides {
            assert!(err.abs() < 0.01, "tan θ = {tan}: a = {} vs {a_th}", r.accel);
        } else {
            assert!(
                (r.max_disp / reach - 1.0).abs() < 0.01,
                "tan θ = {tan}: moved {} vs {reach}",
                r.max_disp
            );
            assert!(
                r.late_disp <= 1.01 * swing,
                "tan θ = {tan}: drifted {} (swing {swing})",
                r.late_disp
            );
            // Sliding at even 1% of g sin θ would have covered ten times more over that half.
            assert!(0.125 * 0.01 * G * theta.sin() * r.duration.powi(2) > 10.0 * r.late_disp);
        }
    }
}

/// §7 item 3 (b): a free sphere rolls without slip at a = (5/7) g sin θ below tan θ = 3.5 μ
/// and slips above, at a = g (sin θ − μ cos θ) with the slip speed growing at
/// g (sin θ − 3.5 μ cos θ).
#[test]
fn free_sphere_rolls_below_and_slips_above_three_and_a_half_mu() {
    println!("\nIncline, free sphere, mu = {MU}");
    println!(
        "| tan θ | regime | a theory (m/s²) | a measured (m/s²) | error | slip rate theory (m/s²) | slip rate measured (m/s²) | final slip / speed |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (tan, tilted_plane) in [
        (0.5, false),
        (1.0, true),
        (1.5, false),
        (1.9, false),
        (2.5, false),
        (2.5, true),
    ] {
        let theta = f64::atan(tan);
        let r = incline(theta, MU, false, tilted_plane);
        let slips = tan > 3.5 * MU;
        // Slip speed grows at a − α·arm, α = μF_n·arm/I: g(sin θ − μ cos θ (1 + m arm²/I)),
        // the textbook g(sin θ − 3.5 μ cos θ) with the lever arm r − δ/2 instead of r.
        let m_arm2_over_i = (r.arm / RADIUS).powi(2) / 0.4;
        let (a_th, slip_th) = if slips {
            (
                G * (theta.sin() - MU * theta.cos()),
                G * (theta.sin() - MU * theta.cos() * (1.0 + m_arm2_over_i)),
            )
        } else {
            (5.0 / 7.0 * G * theta.sin(), 0.0)
        };
        let err = r.accel / a_th - 1.0;
        println!(
            "| {tan}{} | {} | {a_th:.5} | {:.5} | {err:+.1e} | {slip_th:.4} | {:.4} | {:+.1e} |",
            if tilted_plane { " (tilted plane)" } else { "" },
            if slips { "slips" } else { "rolls" },
            r.accel,
            r.slip_rate,
            r.final_slip / r.final_speed
        );
        assert!(
            r.coulomb_ratio <= 1.0 + 1e-9,
            "Coulomb cap exceeded: {}",
            r.coulomb_ratio
        );
        assert!(err.abs() < 0.01, "tan θ = {tan}: a = {} vs {a_th}", r.accel);
        if slips {
            assert!(
                (r.slip_rate / slip_th - 1.0).abs() < 0.01,
                "tan θ = {tan}: slip rate {}",
                r.slip_rate
            );
        } else {
            assert!(
                r.final_slip.abs() < 0.01 * r.final_speed,
                "tan θ = {tan}: slip {}",
                r.final_slip
            );
        }
    }
}

/// §7 item 3 (c): an elastic sphere bouncing on a plane under gravity, no damping, no friction:
/// kinetic + gravitational potential + elastic energy stays constant to 1e-4 of the impact
/// kinetic energy at every step, through three bounces.
#[test]
fn bouncing_sphere_conserves_energy() {
    let p = params(ContactModel::HertzMindlin, &SOFT, 0.0, 1.0);
    let (m, v0) = (grain_mass(), 0.05);
    let th = HertzTheory {
        e_star: p.e_star,
        r_eff: RADIUS,
        m_eff: m,
        v: v0,
    };
    println!("\nBouncing sphere, E = 10 MPa, v = {v0} m/s, 3 bounces");
    println!(
        "| dt | max |ΔE| / KE₀, all steps | max |ΔE| / KE₀, out of contact | first apex / theory − 1 |"
    );
    println!("|---|---|---|---|");
    let mut max_devs = Vec::new();
    for div in [100.0, 200.0] {
        let dt = th.duration() / div;
        let mut ps = ParticleSet::default();
        ps.push(DVec3::new(0.0, 0.0, RADIUS + 1e-6), RADIUS, RHO);
        ps.vel[0] = -DVec3::Z * v0;
        let mut w = World::new(
            ps,
            vec![plane(DVec3::ZERO, DVec3::Z, p)],
            p,
            solver(dt, -DVec3::Z * G),
        );
        let ke0 = w.kinetic_energy();
        let r0 = w.energy_residual();
        let apex_theory = RADIUS + 1e-6 + v0 * v0 / (2.0 * G);
        let steps = (3.0 * (2.0 * v0 / G + th.duration()) / dt) as usize;
        let (mut max_dev, mut max_dev_flight) = (0.0f64, 0.0f64);
        let (mut bounces, mut touching, mut apex) = (0, false, 0.0f64);
        for _ in 0..steps {
            w.step().expect("finite");
            let dev = (w.energy_residual() - r0).abs() / ke0;
            max_dev = max_dev.max(dev);
            let now = w.last.wall_contacts[0] > 0;
            if now && !touching {
                bounces += 1;
            }
            touching = now;
            if !touching {
                max_dev_flight = max_dev_flight.max(dev);
            }
            if bounces == 1 && !touching {
                apex = apex.max(w.particles.pos[0].z);
            }
        }
        println!(
            "| t_c/{div} | {max_dev:.2e} | {max_dev_flight:.2e} | {:+.1e} |",
            apex / apex_theory - 1.0
        );
        assert_eq!(w.energy.friction_j, 0.0);
        assert_eq!(w.energy.viscous_j, 0.0);
        assert!(bounces >= 3, "{bounces} bounces");
        // Out of contact (between and after the impacts) the total is conserved.
        assert!(
            max_dev_flight < 1e-4,
            "dt = t_c/{div}: energy drift {max_dev_flight}"
        );
        assert!(
            (apex / apex_theory - 1.0).abs() < 1e-4,
            "apex {apex} vs {apex_theory}"
        );
        max_devs.push(max_dev);
    }
    // During a contact velocity Verlet conserves a shadow energy only, off by O(dt²): the
    // fluctuation falls fourfold when dt halves (no bookkeeping leak), and is below 1e-4 of
    // the impact energy at dt = t_c/200.
    let order = (max_devs[0] / max_devs[1]).log2();
    assert!(
        (order - 2.0).abs() < 0.15,
        "in-contact energy error of order {order}, not 2"
    );
    assert!(
        max_devs[1] < 1e-4,
        "dt = t_c/200: in-contact energy error {}",
        max_devs[1]
    );
}

/// SCIENCE.md §1: `|F_t| ≤ μ F_n`, spring and dashpot together, during a damped oblique impact.
#[test]
fn damped_oblique_impact_respects_coulomb() {
    let mu = 0.3;
    let p = params(ContactModel::HertzMindlin, &GLASS, mu, 0.5);
    let th = HertzTheory {
        e_star: p.e_star,
        r_eff: RADIUS,
        m_eff: grain_mass(),
        v: 0.1,
    };
    let dt = th.duration() / 100.0;
    let mut ps = ParticleSet::default();
    ps.push(DVec3::new(0.0, 0.0, RADIUS + 0.5 * 0.1 * dt), RADIUS, RHO);
    ps.vel[0] = DVec3::new(0.1, 0.0, -0.1);
    let mut w = World::new(
        ps,
        vec![plane(DVec3::ZERO, DVec3::Z, p)],
        p,
        solver(dt, DVec3::ZERO),
    );
    let mut worst = 0.0f64;
    for _ in 0..300 {
        w.step().expect("finite");
        let f = w.wall_contacts.force(0, 0);
        if f.z > 0.0 {
            worst = worst.max(DVec3::new(f.x, f.y, 0.0).length() / (mu * f.z));
        }
    }
    println!(
        "\nDamped oblique impact (e = 0.5, μ = 0.3, v_t/v_n = 1): max |F_t|/(μF_n) = {worst:.3}"
    );
    assert!(worst <= 1.0 + 1e-9, "|F_t| reached {worst} μF_n");
}

/// Sorting the particles along the Morton curve (done at each rebuild of a large world)
/// renumbers them and reorders every sum: the trajectories may differ by rounding only, and
/// contact histories must follow their particles.
#[test]
fn spatial_sorting_changes_only_the_rounding() {
    use grainbreak::io::packing::parse_packing_text;
    use grainbreak::protocol::bench::{PEER_PACKING_CSV, bench_world};
    let rows = parse_packing_text(PEER_PACKING_CSV);
    let mut sorted = bench_world(&rows, 1);
    let mut plain = bench_world(&rows, 1);
    plain.spatial_sort_min = usize::MAX;
    // A shuffled start, so the sort has work to do (the packing file is in layer order).
    let n = plain.particles.len();
    let order: Vec<usize> = (0..n).map(|k| (k * 7919) % n).collect();
    let mut new_index = vec![None; n];
    for (new, &old) in order.iter().enumerate() {
        new_index[old] = Some(new as u32);
    }
    let shuffle = |w: &mut grainbreak::dem::World| {
        w.particles.permute(&order);
        w.force = order.iter().map(|&k| w.force[k]).collect();
        w.torque = order.iter().map(|&k| w.torque[k]).collect();
        w.wall_contacts.renumber(&new_index, n);
        w.contacts.invalidate();
        w.update_neighbours();
    };
    shuffle(&mut sorted);
    shuffle(&mut plain);
    assert_ne!(
        sorted.particles.id, plain.particles.id,
        "the sort renumbered the particles"
    );
    for _ in 0..400 {
        sorted.step().expect("finite");
        plain.step().expect("finite");
    }
    // Shuffled again once the tangential springs are loaded: the pairs whose two particles
    // change places in the order (in both worlds, differently) must turn their springs round.
    shuffle(&mut sorted);
    shuffle(&mut plain);
    for _ in 0..400 {
        sorted.step().expect("finite");
        plain.step().expect("finite");
    }
    let by_id = |w: &grainbreak::dem::World| {
        let mut v: Vec<(u64, DVec3, DVec3)> = (0..w.particles.len())
            .map(|k| {
                (
                    w.particles.id[k],
                    w.particles.pos[k],
                    w.contacts.pair_force_sum(k),
                )
            })
            .collect();
        v.sort_by_key(|e| e.0);
        v
    };
    let (a, b) = (by_id(&sorted), by_id(&plain));
    let r = 4.5e-4;
    let mut worst = (0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.0, y.0);
        worst.0 = worst.0.max((x.1 - y.1).length() / r);
        worst.1 = worst.1.max((x.2 - y.2).length() / x.2.length().max(1e-3));
    }
    println!(
        "largest position difference {:.1e} radii, force difference {:.1e}",
        worst.0, worst.1
    );
    assert!(worst.0 < 1e-9, "positions differ by {:.1e} radii", worst.0);
    assert!(worst.1 < 1e-6, "contact forces differ by {:.1e}", worst.1);
    let (fa, fb) = (sorted.last.wall_force[5].z, plain.last.wall_force[5].z);
    assert!(
        (fa - fb).abs() < 1e-9 * fb.abs(),
        "platen force {fa} against {fb}"
    );
}

/// A wall that moves through the Verlet skin while the grains stand still (so the pair list is
/// never rebuilt) still meets them: the gather's wall candidates are made again whenever a wall
/// has moved half the skin. The force at first touch is Hertz's for the overlap.
#[test]
fn a_platen_driven_through_the_skin_meets_a_grain_at_rest() {
    let p = params(ContactModel::HertzMindlin, &GLASS, 0.5, 1.0);
    let mut ps = ParticleSet::default();
    ps.push(DVec3::ZERO, RADIUS, RHO);
    let skin = 0.1 * RADIUS;
    let gap = 3.0 * skin;
    let mut top = plane(DVec3::Z * (RADIUS + gap), -DVec3::Z, p);
    let dt = 1e-7;
    // 2.5 % of the skin per step: the candidates are made again every 20 steps or so.
    top.velocity = -DVec3::Z * (0.025 * skin / dt);
    let mut w = World::new(ps, vec![top], p, solver(dt, DVec3::ZERO));
    let rebuilds = w.contacts.rebuilds;
    let overlap = |w: &World| match w.walls[0].shape {
        WallShape::Plane { point, .. } => RADIUS - (point.z - w.particles.pos[0].z),
        _ => unreachable!(),
    };
    let mut steps = 0;
    while overlap(&w) <= 0.0 {
        assert_eq!(w.last.wall_contacts[0], 0, "no contact before touching");
        w.step().expect("finite");
        steps += 1;
        assert!(steps < 1000, "the platen never reached the grain");
    }
    let delta = overlap(&w);
    let hertz = 4.0 / 3.0 * p.e_star * RADIUS.sqrt() * delta.powf(1.5);
    let f = -w.last.wall_force[0].z;
    assert_eq!(w.last.wall_contacts[0], 1, "the contact is found");
    assert!(
        (f - hertz).abs() <= 1e-9 * hertz,
        "force {f} N against Hertz {hertz} N"
    );
    assert_eq!(
        w.contacts.rebuilds, rebuilds,
        "the pair list was not rebuilt"
    );
    println!(
        "touched after {steps} steps, {:.1} skins of travel",
        0.025 * steps as f64
    );
}

/// A grain that flies many skins towards another at rest, and one that flies towards a wall:
/// neither rebuilds the pair list while in free flight past half the skin, and each contact is
/// found at the step it begins, with Hertz's force for its overlap.
#[test]
fn grains_in_flight_rebuild_the_list_only_as_they_reach_a_grain_or_a_wall() {
    let p = params(ContactModel::HertzMindlin, &GLASS, 0.5, 1.0);
    let skin = 0.1 * RADIUS;
    let (gap, dt) = (20.0 * skin, 1e-7);
    // A quarter of the skin (as `solver`'s) a step: past half the skin by the fourth step.
    let v = 0.25 * skin / dt;
    let floor = -(RADIUS + 60.0 * skin);
    let mut ps = ParticleSet::default();
    ps.push(DVec3::ZERO, RADIUS, RHO);
    ps.push(DVec3::new(2.0 * RADIUS + gap, 0.0, 0.0), RADIUS, RHO);
    ps.push(
        DVec3::new(-10.0 * RADIUS, 0.0, floor + RADIUS + 1.5 * gap),
        RADIUS,
        RHO,
    );
    ps.vel[1] = -DVec3::X * v;
    ps.vel[2] = -DVec3::Z * v;
    let wall = plane(DVec3::Z * floor, DVec3::Z, p);
    let mut w = World::new(ps, vec![wall], p, solver(dt, DVec3::ZERO));
    let start = w.contacts.rebuilds;
    let (mut pair_at, mut wall_at) = (None, None);
    for step in 1..=200 {
        w.step().expect("finite");
        let x = &w.particles.pos;
        let pair_overlap = 2.0 * RADIUS - (x[1] - x[0]).length();
        let wall_overlap = RADIUS - (x[2].z - floor);
        if pair_at.is_none() && pair_overlap > 0.0 {
            let hertz = 4.0 / 3.0 * p.e_star * (0.5 * RADIUS).sqrt() * pair_overlap.powf(1.5);
            let f = w.contacts.pair_force_sum(0).x;
            assert!(
                (f + hertz).abs() <= 1e-9 * hertz,
                "pair force {f} N against Hertz {hertz} N"
            );
            pair_at = Some(step);
        }
        if wall_at.is_none() && wall_overlap > 0.0 {
            let hertz = 4.0 / 3.0 * p.e_star * RADIUS.sqrt() * wall_overlap.powf(1.5);
            let f = w.last.wall_force[0].z;
            assert!(
                (f - hertz).abs() <= 1e-9 * hertz,
                "wall force {f} N against Hertz {hertz} N"
            );
            wall_at = Some(step);
        }
        // A rebuild at each first touch, none in flight (past half the skin from the fourth
        // step on: the old rule rebuilt there).
        let met = pair_at.is_some() as u64 + wall_at.is_some() as u64;
        assert_eq!(w.contacts.rebuilds, start + met, "rebuilds at step {step}");
        if step > 3 && met == 0 {
            assert_eq!(
                w.contacts.moved_far(),
                &[1, 2],
                "both are past half the skin"
            );
        }
    }
    let (pair_at, wall_at) = (
        pair_at.expect("the grains met"),
        wall_at.expect("the wall was hit"),
    );
    println!("touched at steps {pair_at} and {wall_at}, the only rebuilds in 200 steps");
    assert!(pair_at < wall_at, "the two contacts begin apart");
}

/// Grains shot through the peer bed at 1–3 m/s (one to three half-skins every 25 steps): the
/// pair list is tested around the grains that moved past half the skin, and rebuilt only when
/// one nears a grain or a wall it has no pair with, or the tests have cost a rebuild. The
/// trajectories are those of a list rebuilt at every step, to the bit: no contact is missed.
#[test]
fn grains_shot_through_the_bed_move_as_with_a_list_rebuilt_every_step() {
    use grainbreak::io::packing::parse_packing_text;
    use grainbreak::protocol::bench::{PEER_PACKING_CSV, bench_world};
    let rows = parse_packing_text(PEER_PACKING_CSV);
    let shot = || {
        let mut w = bench_world(&rows, 1);
        // Neither world renumbers its particles, so the two compare index by index.
        w.spatial_sort_min = usize::MAX;
        let n = w.particles.len();
        for k in 0..40 {
            // Directions spread over the sphere (a golden-angle spiral).
            let (a, z) = (2.399_963 * k as f64, 1.0 - (2 * k + 1) as f64 / 40.0);
            let s = (1.0 - z * z).sqrt();
            let speed = 1.0 + (k % 3) as f64;
            w.particles.vel[(k * 2477 + 13) % n] = DVec3::new(s * a.cos(), s * a.sin(), z) * speed;
        }
        w
    };
    let (mut kept, mut fresh) = (shot(), shot());
    let start = kept.contacts.rebuilds;
    let mut tested = 0;
    for _ in 0..400 {
        kept.step().expect("finite");
        tested += !kept.contacts.moved_far().is_empty() as usize;
        fresh.contacts.invalidate();
        fresh.step().expect("finite");
        assert_eq!(
            kept.particles.pos, fresh.particles.pos,
            "step {}",
            kept.step
        );
    }
    assert_eq!(kept.particles.vel, fresh.particles.vel);
    assert_eq!(kept.particles.omega, fresh.particles.omega);
    assert_eq!(kept.last.wall_force, fresh.last.wall_force);
    let rebuilds = kept.contacts.rebuilds - start;
    println!(
        "{rebuilds} rebuilds in 400 steps, {tested} steps kept the list with grains past half the skin"
    );
    assert!(
        tested > 100,
        "the grains past half the skin were tested on {tested} steps"
    );
    assert!(
        (1..40).contains(&rebuilds),
        "{rebuilds} rebuilds, against one a step for the fresh list"
    );
}

/// A sphere squeezed by `delta0` (m) between two fixed planes with linear springs (`k_s =
/// k_n/20`, so its sliding and rolling modes stay below its normal one), restitution 0.5,
/// local damping 0.7, no gravity, and the step `dt` (s); it starts at rest, `dz` (m) above
/// the middle.
fn squeezed(kn: f64, delta0: f64, dt: f64, dz: f64) -> World {
    let p = params(ContactModel::Linear { kn, ks: kn / 20.0 }, &SOFT, 0.5, 0.5);
    let mut ps = ParticleSet::default();
    ps.push(DVec3::new(0.0, 0.0, RADIUS - delta0 + dz), RADIUS, RHO);
    let top = 2.0 * (RADIUS - delta0);
    let walls = vec![
        plane(DVec3::ZERO, DVec3::Z, p),
        plane(DVec3::Z * top, -DVec3::Z, p),
    ];
    let mut s = solver(dt, DVec3::ZERO);
    s.local_damping = 0.7;
    World::new(ps, walls, p, s)
}

/// Largest distance of the sphere from the middle over `steps` steps, m.
fn swing(w: &mut World, mid: f64, steps: usize) -> f64 {
    (0..steps)
        .map(|_| {
            w.step().expect("finite");
            (w.particles.pos[0].z - mid).abs()
        })
        .fold(0.0, f64::max)
}

/// The two-step index (`World::two_step_index`) is the stability limit of the step for the
/// period-2 mode, dashpots and local damping included. For one degree of freedom of mass `m`
/// on springs `K` and dashpots `C` it is `(1+α)(2ΔtC + Δt²K)/(4m)`; a sphere between two
/// planes whose index is 1.1 swings ever wider at twice the step, one at 0.9 comes to rest,
/// although both steps are a fraction of `2/ω` (where the undamped leapfrog fails), and
/// raising the inertia (`World::stabilise_inertia`) brings the first to rest as well.
#[test]
fn the_two_step_index_is_the_stability_limit_of_the_period_two_mode() {
    let (kn, delta0, alpha) = (1e5, 1e-5, 0.7);
    let m = grain_mass();
    // Linear dashpot γ = −2β√(k m) per plane; both planes act on z.
    let beta = grainbreak::dem::materials::damping_beta(0.5);
    let (k, c) = (2.0 * kn, 2.0 * (-2.0 * beta * (kn * m).sqrt()));
    // The step at which (1+α)(2ΔtC + Δt²K)/(4m) = λ.
    let dt_at = |lambda: f64| {
        let (a, b, cc) = (k, 2.0 * c, -4.0 * m * lambda / (1.0 + alpha));
        (-b + (b * b - 4.0 * a * cc).sqrt()) / (2.0 * a)
    };
    let omega = (k / m).sqrt();
    let dz = 1e-6 * delta0;
    for lambda in [1.1, 0.9] {
        let dt = dt_at(lambda);
        assert!(
            omega * dt < 1.2,
            "ω Δt = {} (the undamped limit is 2)",
            omega * dt
        );
        let mut w = squeezed(kn, delta0, dt, dz);
        let index = w.two_step_index(0);
        assert!(
            (index / lambda - 1.0).abs() < 1e-12,
            "index {index} at the step of λ = {lambda}"
        );
        let mid = RADIUS - delta0;
        // Over 5 steps, and again 20 steps later.
        let first = swing(&mut w, mid, 5);
        swing(&mut w, mid, 20);
        let last = swing(&mut w, mid, 5);
        println!(
            "λ = {lambda}: ωΔt = {:.3}, swing {first:.3e} m in steps 1–5, {last:.3e} m in 26–30",
            omega * dt
        );
        if lambda > 1.0 {
            assert!(last > 100.0 * first, "λ = {lambda}: {first:e} → {last:e}");
            assert!(last < 0.1 * delta0, "still linear: {last:e}");
            // Raised, it comes to rest; its true mass and kinetic energy stay as they were.
            let ke = w.kinetic_energy();
            assert_eq!(w.stabilise_inertia(0.8), 1);
            assert!(w.two_step_index(0) <= 0.8 * (1.0 + 1e-12));
            assert!(w.particles.inertial_mass[0] > m && w.particles.mass[0] == m);
            assert!((w.kinetic_energy() / ke - 1.0).abs() < 1e-12);
            assert_eq!(w.stability.raised, 1);
            let before = swing(&mut w, mid, 5);
            swing(&mut w, mid, 20);
            let after = swing(&mut w, mid, 5);
            println!("raised: swing {before:.3e} m, then {after:.3e} m 25 steps later");
            assert!(after < 1e-2 * before, "raised: {before:e} → {after:e}");
            // Nothing left to raise.
            assert_eq!(w.stabilise_inertia(0.8), 0);
        } else {
            assert!(last < 1e-2 * first, "λ = {lambda}: {first:e} → {last:e}");
        }
    }
}
