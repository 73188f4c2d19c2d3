//! Weibull's distribution of single-grain crushing strength with its size effect
//! (SCIENCE.md §3): `S(σ; d) = exp[−(σ/σ₀(d))^m]`, `σ₀(d) = σ_ref (d/d_ref)^(−b)`.

/// Weibull strength parameters.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WeibullStrength {
    /// Weibull modulus `m` (> 0).
    pub modulus: f64,
    /// Characteristic (37 % survival) stress at `d_ref`, Pa, on the `F/d²` scale.
    pub sigma_ref_pa: f64,
    /// Reference diameter, m.
    pub d_ref_m: f64,
    /// Size exponent `b` of `σ₀ ∝ d^(−b)` (`3/m` for weakest-link volume scaling).
    pub size_exponent: f64,
    /// Comminution limit, m: grains at or below it no longer break.
    pub d_min_m: f64,
}

impl WeibullStrength {
    /// Characteristic strength `σ₀(d)`, Pa, of a grain of diameter `d` (m).
    #[inline]
    pub fn sigma0(&self, d: f64) -> f64 {
        self.sigma_ref_pa * (d / self.d_ref_m).powf(-self.size_exponent)
    }

    /// Survival probability under characteristic stress `sigma` (Pa).
    #[inline]
    pub fn survival(&self, sigma: f64, d: f64) -> f64 {
        if sigma <= 0.0 {
            return 1.0;
        }
        (-(sigma / self.sigma0(d)).powf(self.modulus)).exp()
    }

    /// Probability of failing between having survived `sigma_prev` and reaching `sigma`
    /// (Pa), `1 − S(σ)/S(σ_prev)`; 0 when `sigma <= sigma_prev`.
    #[inline]
    pub fn conditional_failure(&self, sigma: f64, sigma_prev: f64, d: f64) -> f64 {
        if sigma <= sigma_prev {
            return 0.0;
        }
        let s0 = self.sigma0(d);
        let m = self.modulus;
        let x = ((sigma / s0).powf(m) - (sigma_prev.max(0.0) / s0).powf(m)).max(0.0);
        -(-x).exp_m1()
    }

    /// Strength drawn by inverse transform from a uniform `u` in (0, 1]: `σ₀(d) (−ln u)^{1/m}`, Pa.
    #[inline]
    pub fn draw(&self, d: f64, u: f64) -> f64 {
        self.sigma0(d) * (-(u.max(f64::MIN_POSITIVE)).ln()).powf(1.0 / self.modulus)
    }

    /// Whether a grain of diameter `d` (m) can still break.
    #[inline]
    pub fn breakable(&self, d: f64) -> bool {
        d > self.d_min_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn silica() -> WeibullStrength {
        WeibullStrength {
            modulus: 3.3,
            sigma_ref_pa: 37.5e6,
            d_ref_m: 2e-3,
            size_exponent: 3.0 / 3.3,
            d_min_m: 1e-4,
        }
    }

    #[test]
    fn size_effect_and_survival() {
        let w = silica();
        assert!((w.sigma0(2e-3) - 37.5e6).abs() < 1e-6);
        assert!((w.sigma0(1e-3) / w.sigma0(2e-3) - 2f64.powf(3.0 / 3.3)).abs() < 1e-12);
        assert!((w.survival(37.5e6, 2e-3) - (-1.0f64).exp()).abs() < 1e-15);
        // Conditional failure chains: 1 − S(b)/S(0) = 1 − (1 − P(a→b))(1 − P(0→a)).
        let (a, b) = (20e6, 40e6);
        let p0b = w.conditional_failure(b, 0.0, 1e-3);
        let chain = 1.0
            - (1.0 - w.conditional_failure(a, 0.0, 1e-3))
                * (1.0 - w.conditional_failure(b, a, 1e-3));
        assert!((p0b - chain).abs() < 1e-14);
        assert_eq!(w.conditional_failure(a, b, 1e-3), 0.0);
    }

    #[test]
    fn draws_invert_the_survival() {
        let w = silica();
        let s = w.draw(1.5e-3, 0.3);
        assert!((w.survival(s, 1.5e-3) - 0.3).abs() < 1e-12);
    }
}
