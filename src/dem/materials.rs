//! Material constants and their mixing into the parameters of one kind of contact pair.

/// Elastic and frictional constants of a solid (grains or a wall).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Material {
    /// Young's modulus, Pa.
    pub youngs_modulus_pa: f64,
    /// Poisson's ratio, dimensionless.
    pub poisson_ratio: f64,
}

impl Material {
    /// Shear modulus `G = E / (2(1+ν))`, Pa.
    pub fn shear_modulus_pa(&self) -> f64 {
        self.youngs_modulus_pa / (2.0 * (1.0 + self.poisson_ratio))
    }
}

/// How contact forces are computed.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum ContactModel {
    /// Hertz normal, Mindlin no-slip tangential with history (stiffnesses from `E*`, `G*`).
    HertzMindlin,
    /// Linear springs of constant normal stiffness `kn` and shear stiffness `ks`, N/m.
    Linear {
        /// Normal stiffness, N/m.
        kn: f64,
        /// Shear stiffness, N/m.
        ks: f64,
    },
}

/// Everything the force law needs about one kind of pair (grain–grain or grain–wall),
/// computed once from the two materials.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PairParameters {
    /// Contact model.
    pub model: ContactModel,
    /// Effective Young's modulus `E*`, Pa: `1/E* = (1−ν₁²)/E₁ + (1−ν₂²)/E₂`.
    pub e_star: f64,
    /// Effective shear modulus `G*`, Pa: `1/G* = 2(2−ν₁)(1+ν₁)/E₁ + 2(2−ν₂)(1+ν₂)/E₂`.
    pub g_star: f64,
    /// Coulomb friction coefficient.
    pub friction: f64,
    /// Damping constant `β = ln e / √(ln²e + π²)` (≤ 0) from the restitution coefficient `e`.
    pub beta: f64,
    /// Rolling friction coefficient `μ_r` (0 switches rolling resistance off).
    pub rolling_friction: f64,
}

impl PairParameters {
    /// Mixes two materials. `restitution` in (0, 1]; `friction`, `rolling_friction` ≥ 0.
    pub fn new(
        model: ContactModel,
        a: &Material,
        b: &Material,
        friction: f64,
        restitution: f64,
        rolling_friction: f64,
    ) -> Self {
        let inv_e = (1.0 - a.poisson_ratio.powi(2)) / a.youngs_modulus_pa
            + (1.0 - b.poisson_ratio.powi(2)) / b.youngs_modulus_pa;
        let inv_g = 2.0 * (2.0 - a.poisson_ratio) * (1.0 + a.poisson_ratio) / a.youngs_modulus_pa
            + 2.0 * (2.0 - b.poisson_ratio) * (1.0 + b.poisson_ratio) / b.youngs_modulus_pa;
        PairParameters {
            model,
            e_star: 1.0 / inv_e,
            g_star: 1.0 / inv_g,
            friction,
            beta: damping_beta(restitution),
            rolling_friction,
        }
    }
}

/// `β = ln e / √(ln²e + π²)` for restitution `e` in (0, 1]; 0 for `e = 1`.
pub fn damping_beta(restitution: f64) -> f64 {
    let l = restitution.ln();
    l / (l * l + std::f64::consts::PI.powi(2)).sqrt()
}

/// Effective radius `R* = r₁r₂/(r₁+r₂)`, m. A wall is `r₂ = ∞`: pass `f64::INFINITY`.
#[inline]
pub fn effective_radius(r1: f64, r2: f64) -> f64 {
    if r2.is_infinite() {
        r1
    } else {
        r1 * r2 / (r1 + r2)
    }
}

/// Effective mass `m* = m₁m₂/(m₁+m₂)`, kg. A wall is `m₂ = ∞`.
#[inline]
pub fn effective_mass(m1: f64, m2: f64) -> f64 {
    if m2.is_infinite() {
        m1
    } else {
        m1 * m2 / (m1 + m2)
    }
}

/// Rayleigh critical time step of a sphere of radius `r` (m), density `rho` (kg/m³):
/// `Δt_R = π r √(ρ/G) / (0.1631ν + 0.8766)`, s.
pub fn rayleigh_time_step(r: f64, rho: f64, m: &Material) -> f64 {
    std::f64::consts::PI * r * (rho / m.shear_modulus_pa()).sqrt()
        / (0.1631 * m.poisson_ratio + 0.8766)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mixing_of_identical_materials() {
        let m = Material {
            youngs_modulus_pa: 1e8,
            poisson_ratio: 0.25,
        };
        let p = PairParameters::new(ContactModel::HertzMindlin, &m, &m, 0.5, 0.5, 0.0);
        assert!((p.e_star - 1e8 / (2.0 * (1.0 - 0.0625))).abs() < 1e-6);
        assert!((p.g_star - 1e8 / (4.0 * 1.75 * 1.25)).abs() < 1e-6);
        assert!(p.beta < 0.0);
        assert_eq!(damping_beta(1.0), 0.0);
    }

    #[test]
    fn rayleigh_matches_peer_readme() {
        // ../shared/peers/README.md: E = 70 GPa, ν = 0.25, 0.9 mm grain → 4.7e-7 s.
        let m = Material {
            youngs_modulus_pa: 70e9,
            poisson_ratio: 0.25,
        };
        let dt = rayleigh_time_step(0.45e-3, 2650.0, &m);
        assert!((dt - 4.7e-7).abs() < 0.05e-7, "{dt}");
    }
}
