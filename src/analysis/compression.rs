//! The compression curve of an oedometer test (SCIENCE.md §6): yield stress (maximum curvature
//! and Casagrande's construction), compression and swelling indices, the slope of the normal
//! compression line in `log e – log σ_v`, and `K₀` averages.
//!
//! Runs record few states (two per decade by default), so curvature is taken on a smoothed
//! curve: `e(log₁₀ σ_v)` interpolated linearly between the loading points, extended linearly
//! beyond them, and convolved with a Gaussian in `log₁₀ σ_v` (width: the median spacing of the
//! points, at least [`MIN_SMOOTHING_DECADES`]). That curve and its derivatives have closed
//! forms, so nothing depends on a grid. docs/analysis.md gives the rules and their reasons.

use super::statistics::fit_line;

/// Smallest Gaussian width of the smoothed curve, decades of `σ_v`: densely recorded DEM
/// curves are noisy, and the curvature of noise is large.
pub const MIN_SMOOTHING_DECADES: f64 = 0.1;

/// One recorded state of an oedometer test.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CompressionState {
    /// Vertical stress, Pa.
    pub sigma_v_pa: f64,
    /// Void ratio.
    pub void_ratio: f64,
    /// Lateral stress ratio `σ_h/σ_v`.
    pub k0: f64,
    /// Whether the state was recorded on unloading (after the maximum stress).
    pub unloading: bool,
}

/// What [`analyze_compression`] finds; each field `None` when the data cannot give it. Field
/// names are those of `summary.json`.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct CompressionAnalysis {
    /// Stress at the maximum of `−d²e/d(log₁₀ σ_v)²` on the smoothed loading curve, Pa.
    pub yield_stress_pa: Option<f64>,
    /// Casagrande's yield (preconsolidation) stress, Pa.
    pub yield_stress_casagrande_pa: Option<f64>,
    /// `C_c = −Δe/Δlog₁₀ σ_v` fitted on the normal compression line.
    pub compression_index: Option<f64>,
    /// `C_s = Δe/Δlog₁₀ σ_v` magnitude fitted on unloading, the maximum-stress state included.
    pub swelling_index: Option<f64>,
    /// `−d log e / d log σ_v` fitted on the normal compression line.
    pub ncl_log_slope: Option<f64>,
    /// Lowest stress of the normal compression line fit, Pa.
    pub ncl_fit_low_pa: Option<f64>,
    /// Highest stress of the normal compression line fit (the maximum stress), Pa.
    pub ncl_fit_high_pa: Option<f64>,
    /// Mean `K₀` of the loading states below the yield stress.
    pub k0_before_yield: Option<f64>,
    /// Mean `K₀` of the loading states at or above the yield stress (the NCL fit's states).
    pub k0_after_yield: Option<f64>,
    /// Mean `K₀` of the unloading states (the maximum-stress state not included).
    pub k0_unloading: Option<f64>,
}

fn normal_pdf(z: f64) -> f64 {
    (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt()
}

fn normal_cdf(z: f64) -> f64 {
    0.5 * (1.0 + libm::erf(z / std::f64::consts::SQRT_2))
}

/// `e(x)`, `x = log₁₀ σ_v`: the linear interpolant of the points, extended linearly, convolved
/// with a Gaussian of width `h` decades. With `L(y) = e₀ + s₀(y − x₀) + Σᵢ Δsᵢ (y − xᵢ)⁺`
/// (`Δsᵢ` the change of slope at interior point `i`) the smoothed curve is
/// `e₀ + s₀(x − x₀) + Σᵢ Δsᵢ h ψ((x − xᵢ)/h)`, `ψ(z) = zΦ(z) + φ(z)`, and
/// `−e'' = −Σᵢ Δsᵢ φ((x − xᵢ)/h)/h`.
#[derive(Clone, Debug, PartialEq)]
pub struct SmoothedCurve {
    /// First point, (`log₁₀ σ_v`, `e`).
    start: (f64, f64),
    /// Slope of the first segment, per decade.
    first_slope: f64,
    /// Interior points' `log₁₀ σ_v` and slope changes there.
    kinks: Vec<(f64, f64)>,
    /// Gaussian width, decades.
    h: f64,
    /// Range of the points in `log₁₀ σ_v`.
    range: (f64, f64),
}

impl SmoothedCurve {
    /// Builds the curve through points (`log₁₀ σ_v`, `e`) with strictly increasing abscissae,
    /// smoothed over `h` decades; `None` with fewer than 3 points (no curvature) or `h ≤ 0`.
    pub fn new(x: &[f64], e: &[f64], h: f64) -> Option<Self> {
        if x.len() < 3 || x.len() != e.len() || h.is_nan() || h <= 0.0 {
            return None;
        }
        let slopes: Vec<f64> = (1..x.len())
            .map(|i| (e[i] - e[i - 1]) / (x[i] - x[i - 1]))
            .collect();
        // Slope changes at round-off level are not curvature: a straight line has none.
        let round_off = 1e-9 * slopes.iter().fold(0.0f64, |m, s| m.max(s.abs()));
        Some(SmoothedCurve {
            start: (x[0], e[0]),
            first_slope: slopes[0],
            kinks: (1..slopes.len())
                .map(|i| (x[i], slopes[i] - slopes[i - 1]))
                .filter(|&(_, ds)| ds.abs() > round_off)
                .collect(),
            h,
            range: (x[0], x[x.len() - 1]),
        })
    }

    /// Smoothed void ratio at `x = log₁₀ σ_v`.
    pub fn void_ratio(&self, x: f64) -> f64 {
        let psi = |z: f64| z * normal_cdf(z) + normal_pdf(z);
        self.start.1
            + self.first_slope * (x - self.start.0)
            + self
                .kinks
                .iter()
                .map(|&(xi, ds)| ds * self.h * psi((x - xi) / self.h))
                .sum::<f64>()
    }

    /// `de/d(log₁₀ σ_v)` at `x`.
    pub fn slope(&self, x: f64) -> f64 {
        self.first_slope
            + self
                .kinks
                .iter()
                .map(|&(xi, ds)| ds * normal_cdf((x - xi) / self.h))
                .sum::<f64>()
    }

    /// `−d²e/d(log₁₀ σ_v)²` at `x`: positive where the curve bends down.
    pub fn curvature(&self, x: f64) -> f64 {
        -self
            .kinks
            .iter()
            .map(|&(xi, ds)| ds * normal_pdf((x - xi) / self.h) / self.h)
            .sum::<f64>()
    }

    /// `d/dx` of [`Self::curvature`].
    fn curvature_derivative(&self, x: f64) -> f64 {
        self.kinks
            .iter()
            .map(|&(xi, ds)| {
                let z = (x - xi) / self.h;
                ds * z * normal_pdf(z) / (self.h * self.h)
            })
            .sum()
    }

    /// The two grid nodes either side of the largest `g` on a scan of 2000 cells over the
    /// points' range. `None` when the largest value is at an end of the range (the maximum is
    /// not bracketed by the data) or not positive.
    fn bracket_max(&self, g: impl Fn(f64) -> f64) -> Option<(f64, f64)> {
        const CELLS: usize = 2000;
        let (lo, hi) = self.range;
        let dx = (hi - lo) / CELLS as f64;
        let at = |k: usize| lo + dx * k as f64;
        let best = (0..=CELLS).max_by(|&a, &b| g(at(a)).total_cmp(&g(at(b))))?;
        if best == 0 || best == CELLS || g(at(best)) <= 0.0 {
            return None;
        }
        Some((at(best - 1), at(best + 1)))
    }

    /// `log₁₀ σ_v` of the maximum of `−d²e/d(log₁₀ σ_v)²`, located to round-off by bisecting
    /// on its derivative (a search on the flat top of the maximum could only resolve
    /// `h √(2ε)`).
    pub fn max_curvature(&self) -> Option<f64> {
        let (mut a, mut b) = self.bracket_max(|x| self.curvature(x))?;
        // The derivative is positive at a and negative at b.
        for _ in 0..200 {
            let m = 0.5 * (a + b);
            if m <= a || m >= b {
                break;
            }
            if self.curvature_derivative(m) > 0.0 {
                a = m;
            } else {
                b = m;
            }
        }
        Some(0.5 * (a + b))
    }

    /// `log₁₀ σ_v` of the maximum geometric curvature `−e''/(1 + e'²)^{3/2}` of the curve drawn
    /// with one decade as long as one unit of `e` (Casagrande's point), by golden section
    /// (to about `h √(2ε)`, far finer than the construction needs).
    pub fn max_geometric_curvature(&self) -> Option<f64> {
        let g = |x: f64| self.curvature(x) / (1.0 + self.slope(x).powi(2)).powf(1.5);
        let (mut a, mut b) = self.bracket_max(g)?;
        let r = 0.5 * (5f64.sqrt() - 1.0);
        while b - a > 1e-12 {
            let (c, d) = (b - r * (b - a), a + r * (b - a));
            if g(c) >= g(d) {
                b = d;
            } else {
                a = c;
            }
        }
        Some(0.5 * (a + b))
    }
}

/// Gaussian width (decades) for points at `x = log₁₀ σ_v`: the median spacing, at least
/// [`MIN_SMOOTHING_DECADES`]. With the width at least the spacing, the curvatures of two
/// neighbouring points merge into one peak.
pub fn smoothing_width(x: &[f64]) -> f64 {
    let mut gaps: Vec<f64> = x.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_by(f64::total_cmp);
    let median = match gaps.len() {
        0 => 0.0,
        n if n % 2 == 1 => gaps[n / 2],
        n => 0.5 * (gaps[n / 2 - 1] + gaps[n / 2]),
    };
    median.max(MIN_SMOOTHING_DECADES)
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (s, n) = v
        .filter(|x| x.is_finite())
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| s / n as f64)
}

/// Analyses the states of one oedometer test, in recorded order.
///
/// Loading states with finite, positive `σ_v` and `e` are kept when their `σ_v` exceeds every
/// earlier kept one (a repeated stress keeps its first state); the last of them is the
/// maximum-stress state. The yield stress is the maximum curvature of their smoothed curve
/// ([`SmoothedCurve`], width [`smoothing_width`]). The normal compression line is the loading
/// states from the first at or above the yield stress to the maximum stress (at least 2, else
/// the NCL results are `None`); `C_c` fits `e`, the log slope fits `log₁₀ e`, both against
/// `log₁₀ σ_v`. Casagrande's estimate intersects the bisector of the horizontal and the tangent
/// at the point of maximum geometric curvature with the NCL. The swelling index fits the
/// maximum-stress state and the unloading states (at least 2 in all).
pub fn analyze_compression(states: &[CompressionState]) -> CompressionAnalysis {
    let valid = |s: &&CompressionState| {
        s.sigma_v_pa > 0.0 && s.sigma_v_pa.is_finite() && s.void_ratio > 0.0
    };
    let mut loading: Vec<CompressionState> = Vec::new();
    for s in states.iter().filter(|s| !s.unloading).filter(valid) {
        if loading.last().is_none_or(|l| s.sigma_v_pa > l.sigma_v_pa) {
            loading.push(*s);
        }
    }
    let unloading: Vec<CompressionState> = states
        .iter()
        .filter(|s| s.unloading)
        .filter(valid)
        .copied()
        .collect();
    let mut out = CompressionAnalysis {
        k0_unloading: mean(unloading.iter().map(|s| s.k0)),
        ..CompressionAnalysis::default()
    };

    if let Some(peak) = loading.last() {
        let branch: Vec<&CompressionState> = std::iter::once(peak).chain(&unloading).collect();
        let x: Vec<f64> = branch.iter().map(|s| s.sigma_v_pa.log10()).collect();
        let e: Vec<f64> = branch.iter().map(|s| s.void_ratio).collect();
        out.swelling_index = fit_line(&x, &e).map(|l| -l.slope);
    }

    let x: Vec<f64> = loading.iter().map(|s| s.sigma_v_pa.log10()).collect();
    let e: Vec<f64> = loading.iter().map(|s| s.void_ratio).collect();
    let Some(curve) = SmoothedCurve::new(&x, &e, smoothing_width(&x)) else {
        return out;
    };
    let Some(x_yield) = curve.max_curvature() else {
        return out;
    };
    out.yield_stress_pa = Some(10f64.powf(x_yield));
    let first_ncl = x.partition_point(|&xi| xi < x_yield);
    out.k0_before_yield = mean(loading[..first_ncl].iter().map(|s| s.k0));
    out.k0_after_yield = mean(loading[first_ncl..].iter().map(|s| s.k0));
    if loading.len() - first_ncl < 2 {
        return out;
    }
    let (xn, en) = (&x[first_ncl..], &e[first_ncl..]);
    let Some(ncl) = fit_line(xn, en) else {
        return out;
    };
    out.compression_index = Some(-ncl.slope);
    out.ncl_fit_low_pa = Some(loading[first_ncl].sigma_v_pa);
    out.ncl_fit_high_pa = loading.last().map(|s| s.sigma_v_pa);
    let log_e: Vec<f64> = en.iter().map(|v| v.log10()).collect();
    out.ncl_log_slope = fit_line(xn, &log_e).map(|l| -l.slope);

    out.yield_stress_casagrande_pa = curve.max_geometric_curvature().and_then(|xp| {
        let ep = curve.void_ratio(xp);
        let bisector = (curve.slope(xp).atan() / 2.0).tan();
        let x_c = (ncl.intercept - ep + bisector * xp) / (bisector - ncl.slope);
        let sigma = 10f64.powf(x_c);
        (sigma.is_finite() && sigma > 0.0).then_some(sigma)
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bilinear in `e – log₁₀ σ_v`: slope `−cs` below `sy` (Pa), `−cc` above, `e = ey` at `sy`.
    fn bilinear(sigma: f64, sy: f64, ey: f64, cs: f64, cc: f64) -> f64 {
        let dx = (sigma / sy).log10();
        ey - if dx < 0.0 { cs } else { cc } * dx
    }

    fn loading(
        stresses: &[f64],
        e: impl Fn(f64) -> f64,
        k0: impl Fn(f64) -> f64,
    ) -> Vec<CompressionState> {
        stresses
            .iter()
            .map(|&s| CompressionState {
                sigma_v_pa: s,
                void_ratio: e(s),
                k0: k0(s),
                unloading: false,
            })
            .collect()
    }

    /// The default run's stresses: 0.1 … 31.6 MPa at two per decade, then 40 MPa.
    fn default_loading() -> Vec<f64> {
        let mut s: Vec<f64> = (0..6).map(|k| 1e5 * 10f64.powf(0.5 * k as f64)).collect();
        s.push(40e6);
        s
    }

    /// 20 per decade from 0.1 MPa to 10^7.6 Pa (≈ 40 MPa).
    fn dense_loading() -> Vec<f64> {
        (100..=152).map(|k| 10f64.powf(k as f64 / 20.0)).collect()
    }

    const EY: f64 = 0.7;
    const CS: f64 = 0.01;
    const CC: f64 = 0.25;

    #[test]
    fn sparse_bilinear_curve_gives_yield_slopes_and_k0() {
        // Yield at 5 MPa, between the recorded 3.16 and 10 MPa; Gaussian width = median spacing
        // = 0.5 decade = Δ. The interpolant has two kinks, at 6.5 and 7 in log σ, with weights
        // in the ratio (7 − x_y) : (x_y − 6.5), whose mean is exactly x_y; the maximum of two
        // Gaussians of width Δ a distance Δ apart lies within 0.0524 Δ of that mean for any
        // weights (worked numerically over all ratios), so |Δ log σ_y| ≤ 0.0262.
        let sy = 5e6;
        let mut states = loading(
            &default_loading(),
            |s| bilinear(s, sy, EY, CS, CC),
            |s| {
                if s < sy {
                    0.45
                } else {
                    0.5 + 0.05 * (s / 10e6).log10().round()
                }
            },
        );
        // Unloading to 10 and 1 MPa with C_s = 0.005; K₀ 0.8 and 1.0.
        let e_peak = bilinear(40e6, sy, EY, CS, CC);
        for (s, k0) in [(10e6, 0.8), (1e6, 1.0)] {
            states.push(CompressionState {
                sigma_v_pa: s,
                void_ratio: e_peak + 0.005 * (40e6 / s).log10(),
                k0,
                unloading: true,
            });
        }
        let a = analyze_compression(&states);
        let y = a.yield_stress_pa.unwrap();
        assert!((y / sy).log10().abs() <= 0.0262, "{y}");
        // The NCL is the recorded 10, 31.6 and 40 MPa, exactly on the line of slope C_c.
        assert_eq!(
            (a.ncl_fit_low_pa, a.ncl_fit_high_pa),
            (Some(10e6), Some(40e6))
        );
        assert!((a.compression_index.unwrap() - CC).abs() < 1e-12);
        assert!((a.swelling_index.unwrap() - 0.005).abs() < 1e-12);
        // K₀: 0.45 at the four states below yield; 0.5, 0.55, 0.55 (10, 31.6 and 40 MPa
        // rounded to 0, 0.5→1 and 0.6→1 decades above 10 MPa) on the NCL; unloading 0.9.
        assert!((a.k0_before_yield.unwrap() - 0.45).abs() < 1e-12);
        assert!((a.k0_after_yield.unwrap() - 1.6 / 3.0).abs() < 1e-12);
        assert!((a.k0_unloading.unwrap() - 0.9).abs() < 1e-12);
        // Casagrande's construction on a rounded corner falls below the corner (see the dense
        // test), and within the data.
        // Casagrande's construction on a rounded corner: the point of maximum curvature P lies
        // below the NCL (the smoothed concave curve is below its chords), and the bisector is
        // flatter than the NCL, so they meet to the right of P: c > y. Its value is close to
        // that on one Gaussian-rounded corner (see the dense test) of the same variance as the
        // two kinks' curvature, h² + pqΔ² (p, q their weights); that is an approximation (a
        // mixture is not a Gaussian), to 0.02 decade.
        let c = a.yield_stress_casagrande_pa.unwrap();
        let (p, q) = ((7.0 - sy.log10()) / 0.5, (sy.log10() - 6.5) / 0.5);
        let h_eff = (0.25f64 + p * q * 0.25).sqrt();
        let approx = casagrande_on_a_smoothed_corner(h_eff);
        assert!(((c / sy).log10() - approx).abs() < 0.02, "{c} {approx}");
        assert!(c > y, "{c} {y}");
    }

    /// Casagrande's construction on the bilinear corner at `x = 0` smoothed with width `h`:
    /// `e(z) = −CS h z − (CC − CS) h ψ(z)`, `z = x/h`. Its maximum geometric curvature is found
    /// by scanning z in steps of 1e-6; returns the construction's `x`.
    fn casagrande_on_a_smoothed_corner(h: f64) -> f64 {
        let cdf = |z: f64| 0.5 * (1.0 + libm::erf(z / std::f64::consts::SQRT_2));
        let pdf = |z: f64| (-0.5 * z * z).exp();
        let slope = |z: f64| -CS - (CC - CS) * cdf(z);
        let kappa = |z: f64| pdf(z) / (1.0 + slope(z).powi(2)).powf(1.5);
        let z = (0..2_000_000)
            .map(|k| -1.0 + 1e-6 * k as f64)
            .max_by(|a, b| kappa(*a).total_cmp(&kappa(*b)))
            .unwrap();
        let (xp, ep) = (
            h * z,
            -CS * h * z
                - (CC - CS) * h * (z * cdf(z) + pdf(z) / (2.0 * std::f64::consts::PI).sqrt()),
        );
        let m = (slope(z).atan() / 2.0).tan();
        // ep + m (x − xp) = −CC x.
        (m * xp - ep) / (m + CC)
    }

    #[test]
    fn dense_bilinear_with_the_corner_at_a_state_is_exact() {
        // Corner at the recorded 10^6.75 Pa: the interpolant is the bilinear curve itself, its
        // smoothed curvature one Gaussian centred on the corner (width 0.1 decade, the
        // minimum), so the yield stress is the corner, to round-off.
        let sy = 10f64.powf(6.75);
        let states = loading(&dense_loading(), |s| bilinear(s, sy, EY, CS, CC), |_| 0.5);
        let a = analyze_compression(&states);
        assert!((a.yield_stress_pa.unwrap() / sy).log10().abs() < 1e-12);
        assert!((a.compression_index.unwrap() - CC).abs() < 1e-12);
        assert!(a.ncl_fit_low_pa.unwrap() >= sy * (1.0 - 1e-12));
        // Casagrande against the same construction done by brute force on the analytic
        // smoothed corner. To first order it is 0.4 (C_c − C_s) h / (C_c + m) ≈ 0.52 h above the
        // corner (m the bisector's slope): the bisector starts from a point the rounding puts
        // 0.4 (C_c − C_s) h below the corner and meets the steeper NCL to its right. The
        // scan's step, 1e-6 h, bounds the difference.
        let expected = casagrande_on_a_smoothed_corner(0.1);
        assert!((expected - 0.052).abs() < 0.003, "{expected}");
        let c = a.yield_stress_casagrande_pa.unwrap();
        assert!(((c / sy).log10() - expected).abs() < 1e-6, "{c} {expected}");
        assert_eq!((a.swelling_index, a.k0_unloading), (None, None));
        assert!((a.k0_before_yield.unwrap() - 0.5).abs() < 1e-15);
    }

    #[test]
    fn dense_bilinear_with_the_corner_between_states() {
        // Corner at 6 MPa between the states at 10^6.75 and 10^6.80 Pa: two kinks Δ = 0.05
        // apart under a Gaussian of 0.1 = 2Δ; the maximum lies within 0.0123 Δ = 0.0006 decade
        // of their weighted mean, the corner (worked numerically over all weight ratios).
        let sy = 6e6;
        let states = loading(&dense_loading(), |s| bilinear(s, sy, EY, CS, CC), |_| 0.5);
        let a = analyze_compression(&states);
        assert!((a.yield_stress_pa.unwrap() / sy).log10().abs() <= 0.0006);
        // The first state at or above yield is 10^6.8 Pa, on the NCL.
        assert_eq!(a.ncl_fit_low_pa, Some(10f64.powf(6.8)));
        assert!((a.compression_index.unwrap() - CC).abs() < 1e-12);
    }

    #[test]
    fn log_log_linear_ncl_gives_its_slope() {
        // e = EY (σ/σ_y)^{−0.15} above the corner at a recorded state, C_s below: the NCL states
        // lie on a line of slope −0.15 in log e – log σ_v, recovered to round-off.
        let sy = 10f64.powf(6.75);
        let e = |s: f64| {
            if s < sy {
                bilinear(s, sy, EY, CS, CC)
            } else {
                EY * (s / sy).powf(-0.15)
            }
        };
        let a = analyze_compression(&loading(&dense_loading(), e, |_| 0.5));
        assert!(a.ncl_fit_low_pa.unwrap() >= sy * (1.0 - 1e-12));
        assert!((a.ncl_log_slope.unwrap() - 0.15).abs() < 1e-12);
    }

    #[test]
    fn too_few_or_bad_states_give_none() {
        assert_eq!(analyze_compression(&[]), CompressionAnalysis::default());
        // Two loading states: no curvature, so nothing that needs the yield stress.
        let two = loading(&[1e6, 1e7], |s| bilinear(s, 3e6, EY, CS, CC), |_| 0.5);
        let a = analyze_compression(&two);
        assert_eq!(
            (a.yield_stress_pa, a.compression_index, a.k0_before_yield),
            (None, None, None)
        );
        // A straight line has no curvature maximum; a non-finite state is skipped.
        let mut line = loading(&[1e6, 2e6, 4e6, 8e6], |s| 0.8 - 0.1 * s.log10(), |_| 0.5);
        line.push(CompressionState {
            sigma_v_pa: f64::NAN,
            void_ratio: 0.5,
            k0: 0.5,
            unloading: false,
        });
        assert_eq!(analyze_compression(&line).yield_stress_pa, None);
        // One state: a swelling branch needs the peak and one unloading state.
        let one = loading(&[1e6], |_| 0.7, |_| 0.5);
        assert_eq!(analyze_compression(&one).swelling_index, None);
        // Three states, the corner at the middle one: the smallest curve with a yield stress;
        // its NCL is the two states from the corner up.
        let three = loading(&[1e6, 3e6, 9e6], |s| bilinear(s, 3e6, EY, CS, CC), |_| 0.5);
        let a = analyze_compression(&three);
        assert!((a.yield_stress_pa.unwrap() / 3e6).log10().abs() < 1e-12);
        assert!((a.compression_index.unwrap() - CC).abs() < 1e-12);
    }

    #[test]
    fn line_fit_is_exact_on_a_line() {
        let l = fit_line(&[1.0, 2.0, 4.0], &[3.0, 5.0, 9.0]).unwrap();
        assert!((l.slope - 2.0).abs() < 1e-15 && (l.intercept - 1.0).abs() < 1e-15);
        assert!((l.r_squared - 1.0).abs() < 1e-15);
        assert_eq!(fit_line(&[1.0, 1.0], &[0.0, 1.0]), None);
    }
}
