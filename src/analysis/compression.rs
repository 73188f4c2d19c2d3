//! The compression curve of an oedometer test (SCIENCE.md §6): yield stress (maximum curvature
//! and Casagrande's construction), compression and swelling indices, the slope of the normal
//! compression line in `log e – log σ_v`, and `K₀` averages.
//!
//! Runs record few states (two per decade by default), so curvature is taken on a smoothed
//! curve: `e(log₁₀ σ_v)` interpolated linearly between the loading points, extended linearly
//! beyond them, and convolved with a Gaussian in `log₁₀ σ_v` (width: the median spacing of the
//! points, at least [`MIN_SMOOTHING_DECADES`]). That curve and its derivatives have closed
//! forms, so nothing depends on a grid. docs/analysis.md gives the rules and their reasons.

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

/// A least-squares straight line `y = slope x + intercept`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LineFit {
    /// Slope.
    pub slope: f64,
    /// Intercept.
    pub intercept: f64,
    /// Coefficient of determination (1 when `y` is constant).
    pub r_squared: f64,
}

/// Ordinary least squares of `y` on `x`; `None` with fewer than 2 points or all `x` equal.
pub fn fit_line(x: &[f64], y: &[f64]) -> Option<LineFit> {
    let n = x.len().min(y.len());
    if n < 2 {
        return None;
    }
    let (mx, my) = (
        x[..n].iter().sum::<f64>() / n as f64,
        y[..n].iter().sum::<f64>() / n as f64,
    );
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x[..n].iter().zip(&y[..n]) {
        sxx += (a - mx) * (a - mx);
        sxy += (a - mx) * (b - my);
        syy += (b - my) * (b - my);
    }
    if sxx <= 0.0 {
        return None;
    }
    let slope = sxy / sxx;
    let ss_res = (syy - slope * sxy).max(0.0);
    Some(LineFit {
        slope,
        intercept: my - slope * mx,
        r_squared: if syy > 0.0 { 1.0 - ss_res / syy } else { 1.0 },
    })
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
        if x.len() < 3 || x.len() != e.len() || !(h > 0.0) {
            return None;
        }
        let slopes: Vec<f64> = (1..x.len())
            .map(|i| (e[i] - e[i - 1]) / (x[i] - x[i - 1]))
            .collect();
        Some(SmoothedCurve {
            start: (x[0], e[0]),
            first_slope: slopes[0],
            kinks: (1..slopes.len())
                .map(|i| (x[i], slopes[i] - slopes[i - 1]))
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

    /// Where `g` is largest within the points' range: a scan of 2000 cells, then golden-section
    /// refinement. `None` when the largest value is at an end of the range (the maximum is not
    /// bracketed by the data) or not positive.
    fn argmax(&self, g: impl Fn(f64) -> f64) -> Option<f64> {
        const CELLS: usize = 2000;
        let (lo, hi) = self.range;
        let dx = (hi - lo) / CELLS as f64;
        let at = |k: usize| lo + dx * k as f64;
        let best = (0..=CELLS).max_by(|&a, &b| g(at(a)).total_cmp(&g(at(b))))?;
        if best == 0 || best == CELLS || g(at(best)) <= 0.0 {
            return None;
        }
        let (mut a, mut b) = (at(best - 1), at(best + 1));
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

    /// `log₁₀ σ_v` of the maximum of `−d²e/d(log₁₀ σ_v)²`.
    pub fn max_curvature(&self) -> Option<f64> {
        self.argmax(|x| self.curvature(x))
    }

    /// `log₁₀ σ_v` of the maximum geometric curvature `−e''/(1 + e'²)^{3/2}` of the curve drawn
    /// with one decade as long as one unit of `e` (Casagrande's point).
    pub fn max_geometric_curvature(&self) -> Option<f64> {
        self.argmax(|x| self.curvature(x) / (1.0 + self.slope(x).powi(2)).powf(1.5))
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
