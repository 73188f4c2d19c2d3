//! The contact force laws: pure functions of the contact's kinematics and history.
//! One law serves particle–particle and particle–wall contacts (a wall is a body of infinite
//! radius and mass, handled through `R*` and `m*`).

use crate::dem::materials::{ContactModel, PairParameters};
use crate::math::DVec3;

/// What a contact remembers from step to step.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ContactHistory {
    /// Tangential spring displacement, m (in the current contact plane).
    pub shear: DVec3,
    /// Rolling-resistance spring torque on body 1, N m.
    pub rolling: DVec3,
    /// Reference overlap, m: the normal law acts on `δ − δ_ref` (used for fragments born
    /// overlapping; 0 for every ordinary contact).
    pub delta_ref: f64,
    /// Decrease of `delta_ref` per step, m: the reference overlap falls linearly to zero, at
    /// the pace of the release (docs/crushing.md, "Fragments that make room").
    pub delta_ref_step: f64,
    /// Largest elastic force the release may build now, N (0 = none): `delta_ref` waits while
    /// falling would push harder. The crushing raises it with the release's age, so that every
    /// release ends.
    pub force_cap_n: f64,
    /// Tangential stiffness of the previous step, N/m (for the energy budget).
    pub tangential_stiffness: f64,
}

/// Geometry and relative motion of one contact at the current step.
#[derive(Clone, Copy, Debug)]
pub struct ContactKinematics {
    /// Unit normal pointing from body 2 to body 1.
    pub normal: DVec3,
    /// Geometric overlap `δ` (> 0 in contact), m.
    pub overlap: f64,
    /// Velocity of body 1 relative to body 2 at the contact point, m/s.
    pub rel_vel: DVec3,
    /// Angular velocity of body 1 minus that of body 2, rad/s.
    pub rel_omega: DVec3,
    /// Effective radius `R*`, m.
    pub r_eff: f64,
    /// Effective (inertial) mass `m*`, kg.
    pub m_eff: f64,
}

/// The result of the force law for one contact in one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ContactForce {
    /// Total contact force on body 1, N (body 2 gets the opposite).
    pub force: DVec3,
    /// Rolling-resistance torque on body 1, N m (body 2 gets the opposite).
    pub rolling_torque: DVec3,
    /// Normal force magnitude, N (≥ 0).
    pub normal_force: f64,
    /// Tangential force magnitude, N.
    pub tangential_force: f64,
    /// Current normal stiffness `dF_n/dδ`, N/m (for the servo gain).
    pub normal_stiffness: f64,
    /// Elastic energy stored in the contact after this step, J.
    pub elastic_energy: f64,
    /// Energy dissipated by sliding and rolling plasticity during this step, J.
    pub friction_dissipation: f64,
    /// Energy dissipated by the viscous dashpots during this step, J.
    pub viscous_dissipation: f64,
    /// Energy the tangential spring gains in this step because its stiffness changed with the
    /// overlap, `½ (S_t − S_t,prev) |s|²`, J: the total-displacement Mindlin spring (as in
    /// LIGGGHTS) is not conservative, and the budget counts this as work done on the contact.
    pub stiffening_work: f64,
    /// Elastic energy released in this step by the decay of the reference overlap, J.
    pub reference_work: f64,
}

/// Effective overlap (m) at which the elastic normal force is `force` (N).
#[inline]
pub fn overlap_at_force(p: &PairParameters, r_eff: f64, force: f64) -> f64 {
    match p.model {
        ContactModel::HertzMindlin => {
            (force / (4.0 / 3.0 * p.e_star * r_eff.sqrt())).powf(2.0 / 3.0)
        }
        ContactModel::Linear { kn, .. } => force / kn,
    }
}

/// Elastic energy of the normal spring at effective overlap `delta` (m), J (0 when `delta ≤ 0`).
#[inline]
pub fn normal_energy(p: &PairParameters, r_eff: f64, delta: f64) -> f64 {
    if delta <= 0.0 {
        return 0.0;
    }
    match p.model {
        // δ^{5/2} as δ² √δ: within a few ulp of `powf(2.5)` at a fraction of its cost (the
        // decay of a fragment's reference overlap takes two of these per step).
        ContactModel::HertzMindlin => {
            8.0 / 15.0 * p.e_star * r_eff.sqrt() * (delta * delta * delta.sqrt())
        }
        ContactModel::Linear { kn, .. } => 0.5 * kn * delta * delta,
    }
}

/// Computes the force of one contact and advances its history by `dt` (s).
///
/// Normal: Hertz `F = (4/3)E*√R* δ^{3/2}` or linear `k_n δ`, on `δ − δ_ref`, plus the dashpot
/// `γ_n = −2√(5/6) β √(S_n m*)` (linear: `−2β√(k_n m*)`), never attractive. Tangential: spring
/// `S_t = 8G*√(R*δ)` (linear: `k_s`) on the accumulated displacement, rotated into the current
/// contact plane, with dashpot while sticking and the Coulomb cap `|F_t| ≤ μF_n`.
/// Rolling (when `μ_r > 0`): elastic–plastic spring `k_r = 2.25 S_n μ_r² R*²`, capped at `μ_r R* F_n`.
#[inline]
pub fn contact_force(
    p: &PairParameters,
    k: &ContactKinematics,
    h: &mut ContactHistory,
    dt: f64,
) -> ContactForce {
    ContactLaw::new(p).force(k, h, dt)
}

/// One touching contact, linearised: the stiffnesses and dashpots of [`ContactLaw::force`] at
/// its current overlap.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinearContact {
    /// `S_n = dF_n/dδ`, N/m.
    pub normal_stiffness: f64,
    /// `S_t`, N/m.
    pub tangential_stiffness: f64,
    /// `γ_n`, N s/m.
    pub normal_damping: f64,
    /// `γ_t`, N s/m.
    pub tangential_damping: f64,
    /// `k_r`, N m/rad (0 without rolling resistance).
    pub rolling_stiffness: f64,
}

/// [`contact_force`] with the constants of one [`PairParameters`] worked out once, for the
/// stages that evaluate thousands of contacts of the same kind per step.
#[derive(Clone, Copy, Debug)]
pub struct ContactLaw {
    /// The parameters the constants come from.
    pub params: PairParameters,
    /// `−c β` with `c = 2√(5/6)` (Hertz) or 2 (linear): `γ_n = damping · √(S_n m*)`.
    pub(super) damping: f64,
    /// `√(S_t/S_n)`, constant for both models: `γ_t = γ_n · √(S_t/S_n)`, which saves a root.
    pub(super) tangential_damping_ratio: f64,
}

impl ContactLaw {
    /// Works out the constants of `p`.
    pub fn new(p: &PairParameters) -> Self {
        let (c, ratio) = match p.model {
            ContactModel::HertzMindlin => (2.0 * (5.0f64 / 6.0).sqrt(), 4.0 * p.g_star / p.e_star),
            ContactModel::Linear { kn, ks } => (2.0, if kn > 0.0 { ks / kn } else { 0.0 }),
        };
        ContactLaw {
            params: *p,
            damping: -c * p.beta,
            tangential_damping_ratio: ratio.sqrt(),
        }
    }

    /// The stiffnesses and dashpots of a touching contact whose tangential spring had the
    /// stiffness `st` (N/m) at its last step ([`ContactHistory::tangential_stiffness`], which
    /// is 0 once apart), for the effective (inertial) mass `m_eff` (kg) and radius `r_eff` (m):
    /// the contact as the linearised equations of motion see it. `None` when not touching.
    pub fn linearised(&self, st: f64, m_eff: f64, r_eff: f64) -> Option<LinearContact> {
        if st <= 0.0 {
            return None;
        }
        let p = &self.params;
        let sn = match p.model {
            // S_t = 8G*a and S_n = 2E*a for the same contact radius a.
            ContactModel::HertzMindlin => st * p.e_star / (4.0 * p.g_star),
            ContactModel::Linear { kn, .. } => kn,
        };
        let gamma_n = self.damping * (sn * m_eff).sqrt();
        Some(LinearContact {
            normal_stiffness: sn,
            tangential_stiffness: st,
            normal_damping: gamma_n,
            tangential_damping: gamma_n * self.tangential_damping_ratio,
            rolling_stiffness: 2.25 * sn * p.rolling_friction.powi(2) * r_eff * r_eff,
        })
    }

    /// The force law of [`contact_force`]; advances `h` by `dt` (s).
    #[inline(always)]
    pub fn force(&self, k: &ContactKinematics, h: &mut ContactHistory, dt: f64) -> ContactForce {
        let p = &self.params;
        let n = k.normal;
        let reference_work = if h.delta_ref > 0.0 {
            decay_reference_overlap(p, k.overlap, k.r_eff, h)
        } else {
            0.0
        };
        let delta = k.overlap - h.delta_ref;
        if delta <= 0.0 {
            // Touching but inside the reference overlap (or not touching): no force, forget the spring.
            h.shear = DVec3::ZERO;
            h.rolling = DVec3::ZERO;
            h.tangential_stiffness = 0.0;
            return ContactForce {
                reference_work,
                ..Default::default()
            };
        }
        let (fn_el, sn, st, e_n) = match p.model {
            ContactModel::HertzMindlin => {
                let a = (k.r_eff * delta).sqrt();
                let sn = 2.0 * p.e_star * a;
                let fn_el = (2.0 / 3.0) * sn * delta;
                (fn_el, sn, 8.0 * p.g_star * a, 0.4 * fn_el * delta)
            }
            ContactModel::Linear { kn, ks } => (kn * delta, kn, ks, 0.5 * kn * delta * delta),
        };
        let gamma_n = self.damping * (sn * k.m_eff).sqrt();
        let gamma_t = gamma_n * self.tangential_damping_ratio;

        let vn = k.rel_vel.dot(n);
        let fn_total = (fn_el - gamma_n * vn).max(0.0);
        let mut visc = -(fn_total - fn_el) * vn * dt;
        let mut fric = 0.0;

        // Tangential spring: keep it in the contact plane, same magnitude, then add this step's slip.
        let vt = k.rel_vel - n * vn;
        let old = h.shear;
        let mut s = old - n * old.dot(n);
        let (l_old2, l_new2) = (old.length_squared(), s.length_squared());
        if l_new2 > 0.0 {
            s *= (l_old2 / l_new2).sqrt();
        }
        let s_rot = s;
        let s_rot2 = s_rot.length_squared();
        let stiffening = 0.5 * (st - h.tangential_stiffness) * s_rot2;
        h.tangential_stiffness = st;
        s += vt * dt;
        // Coulomb on the whole trial force (spring and dashpot), as LIGGGHTS does.
        let ft_trial = -st * s - gamma_t * vt;
        let ft_max = p.friction * fn_total;
        let trial2 = ft_trial.length_squared();
        let ft = if trial2 > ft_max * ft_max {
            let trial_len = trial2.sqrt();
            let ft = if trial_len > 0.0 {
                ft_trial * (ft_max / trial_len)
            } else {
                DVec3::ZERO
            };
            // The spring keeps what the capped force leaves after the dashpot.
            // One division for the three components (the divider is the kernel's bottleneck).
            s = if st > 0.0 {
                (ft + gamma_t * vt) * (-1.0 / st)
            } else {
                DVec3::ZERO
            };
            // Energy: work of the contact on the slip minus the change of the stored spring energy.
            fric += -ft.dot(vt) * dt - 0.5 * st * (s.length_squared() - s_rot2);
            ft
        } else {
            visc += gamma_t * vt.length_squared() * dt;
            ft_trial
        };
        h.shear = s;
        let mut e_el = e_n + 0.5 * st * s.length_squared();

        let mut rolling_torque = DVec3::ZERO;
        if p.rolling_friction > 0.0 {
            let (m, f, e) = rolling_resistance(p, k, h, sn, fn_total, dt);
            rolling_torque = m;
            fric += f;
            e_el += e;
        }

        ContactForce {
            force: n * fn_total + ft,
            rolling_torque,
            normal_force: fn_total,
            tangential_force: ft.length(),
            normal_stiffness: sn,
            elastic_energy: e_el,
            friction_dissipation: fric,
            viscous_dissipation: visc,
            stiffening_work: stiffening,
            reference_work,
        }
    }
}

/// Decays the reference overlap of `h` by one step, for a contact of geometric overlap
/// `overlap` (m) and effective radius `r_eff` (m); returns the elastic energy released, J:
/// `U(δ − δ_ref,new) − U(δ − δ_ref,old)`. The fall is linear, at the release's pace, but
/// waits where it would build more than the release's force cap (its fragments are held by
/// their neighbours). Fragments only, so kept out of line.
#[inline(never)]
pub(super) fn decay_reference_overlap(
    p: &PairParameters,
    overlap: f64,
    r_eff: f64,
    h: &mut ContactHistory,
) -> f64 {
    let mut new_ref = (h.delta_ref - h.delta_ref_step).max(0.0);
    if h.force_cap_n > 0.0 {
        new_ref = new_ref
            .max(overlap - overlap_at_force(p, r_eff, h.force_cap_n))
            .min(h.delta_ref);
    }
    if new_ref == h.delta_ref {
        return 0.0;
    }
    let work =
        normal_energy(p, r_eff, overlap - new_ref) - normal_energy(p, r_eff, overlap - h.delta_ref);
    h.delta_ref = new_ref;
    if new_ref == 0.0 {
        h.delta_ref_step = 0.0;
        h.force_cap_n = 0.0;
    }
    work
}

/// Rolling resistance (Ai et al. 2011, model C without its dashpot): advances the spring torque
/// in `h` and returns it (N m, on body 1), the energy it dissipated and the energy it stores, J.
/// Out of line: off in
/// the benchmark and most runs.
#[inline(never)]
fn rolling_resistance(
    p: &PairParameters,
    k: &ContactKinematics,
    h: &mut ContactHistory,
    sn: f64,
    fn_total: f64,
    dt: f64,
) -> (DVec3, f64, f64) {
    let n = k.normal;
    let kr = 2.25 * sn * p.rolling_friction.powi(2) * k.r_eff * k.r_eff;
    let om = k.rel_omega - n * k.rel_omega.dot(n);
    let old = h.rolling;
    let mut m = old - n * old.dot(n);
    let (l_old, l_new) = (old.length(), m.length());
    if l_new > 0.0 {
        m *= l_old / l_new;
    }
    m -= kr * om * dt;
    let m_max = p.rolling_friction * k.r_eff * fn_total;
    let m_len = m.length();
    let mut fric = 0.0;
    if m_len > m_max {
        fric = m_max * (m_len - m_max) / kr;
        m *= if m_len > 0.0 { m_max / m_len } else { 0.0 };
    }
    h.rolling = m;
    (m, fric, 0.5 * m.length_squared() / kr)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::materials::Material;

    fn params(model: ContactModel, mu: f64, e: f64) -> PairParameters {
        let m = Material {
            youngs_modulus_pa: 1e8,
            poisson_ratio: 0.25,
        };
        PairParameters::new(model, &m, &m, mu, e, 0.0)
    }

    fn kin(overlap: f64, rel_vel: DVec3) -> ContactKinematics {
        ContactKinematics {
            normal: DVec3::Z,
            overlap,
            rel_vel,
            rel_omega: DVec3::ZERO,
            r_eff: 0.25e-3,
            m_eff: 1e-6,
        }
    }

    #[test]
    fn static_hertz_force_matches_formula() {
        let p = params(ContactModel::HertzMindlin, 0.5, 0.5);
        let mut h = ContactHistory::default();
        let f = contact_force(&p, &kin(1e-6, DVec3::ZERO), &mut h, 1e-6);
        let expect = 4.0 / 3.0 * p.e_star * (0.25e-3f64).sqrt() * (1e-6f64).powf(1.5);
        assert!((f.normal_force - expect).abs() < 1e-12 * expect);
        assert!(
            (f.elastic_energy - 8.0 / 15.0 * p.e_star * (0.25e-3f64).sqrt() * (1e-6f64).powf(2.5))
                .abs()
                < 1e-20
        );
    }

    #[test]
    fn tangential_force_is_capped_by_coulomb() {
        let p = params(ContactModel::HertzMindlin, 0.3, 0.9);
        let mut h = ContactHistory::default();
        let mut f = ContactForce::default();
        for _ in 0..1000 {
            f = contact_force(&p, &kin(1e-6, DVec3::new(0.1, 0.0, 0.0)), &mut h, 1e-6);
        }
        assert!((f.tangential_force - 0.3 * f.normal_force).abs() < 1e-9 * f.normal_force);
        assert!(f.force.x < 0.0, "friction opposes sliding");
        assert!(f.friction_dissipation > 0.0);
    }

    #[test]
    fn reference_overlap_removes_the_force() {
        let p = params(ContactModel::Linear { kn: 1e5, ks: 1e5 }, 0.5, 0.5);
        let mut h = ContactHistory {
            delta_ref: 2e-6,
            ..Default::default()
        };
        assert_eq!(
            contact_force(&p, &kin(1e-6, DVec3::ZERO), &mut h, 1e-6).normal_force,
            0.0
        );
        h.delta_ref = 0.5e-6;
        let f = contact_force(&p, &kin(1e-6, DVec3::ZERO), &mut h, 1e-6);
        assert!((f.normal_force - 1e5 * 0.5e-6).abs() < 1e-12);
    }

    #[test]
    fn reference_overlap_falls_linearly_to_zero_and_releases_its_energy() {
        let p = params(ContactModel::HertzMindlin, 0.5, 0.5);
        let (overlap, r_eff) = (3e-6, 0.25e-3);
        let mut h = ContactHistory {
            delta_ref: 2.5e-6,
            delta_ref_step: 1e-6,
            ..Default::default()
        };
        let mut released = 0.0;
        let mut steps = 0;
        while h.delta_ref > 0.0 {
            released += decay_reference_overlap(&p, overlap, r_eff, &mut h);
            steps += 1;
        }
        // 2.5 steps' worth: three steps, the last one short, and the pace then forgotten.
        assert_eq!((steps, h.delta_ref, h.delta_ref_step), (3, 0.0, 0.0));
        let u = |x: f64| normal_energy(&p, r_eff, x);
        assert!((released - (u(overlap) - u(overlap - 2.5e-6))).abs() < 1e-12 * u(overlap));
        // Under a force cap it falls until the elastic force reaches the cap, then waits.
        let cap = 1e-3;
        let mut h = ContactHistory {
            delta_ref: 2.5e-6,
            delta_ref_step: 1e-7,
            force_cap_n: cap,
            ..Default::default()
        };
        for _ in 0..100 {
            decay_reference_overlap(&p, overlap, r_eff, &mut h);
        }
        let held = overlap - overlap_at_force(&p, r_eff, cap);
        assert!(held > 0.0 && (h.delta_ref - held).abs() < 1e-15, "{h:?}");
        let f = contact_force(&p, &kin(overlap, DVec3::ZERO), &mut h.clone(), 0.0);
        assert!((f.normal_force - cap).abs() < 1e-9 * cap, "{f:?}");
        assert_eq!(decay_reference_overlap(&p, overlap, r_eff, &mut h), 0.0);
        // Raised, it goes on.
        h.force_cap_n = 1.0;
        assert!(decay_reference_overlap(&p, overlap, r_eff, &mut h) > 0.0);
    }

    #[test]
    fn no_attraction_while_separating_fast() {
        let p = params(ContactModel::HertzMindlin, 0.5, 0.1);
        let mut h = ContactHistory::default();
        let f = contact_force(&p, &kin(1e-9, DVec3::new(0.0, 0.0, 10.0)), &mut h, 1e-6);
        assert_eq!(f.normal_force, 0.0);
        assert!(f.force.z >= 0.0);
    }
}
