//! Gradings of a crushed sample and their breakage indices (SCIENCE.md §6): the sieve series,
//! mass percent passing with lost fines, `d₁₀ … d₆₀`, `C_u`, `C_z`, Hardin's `B_r`, Einav's
//! `B_r*`, the fitted fractal dimension and the crushed mass fraction.
//!
//! A curve is a list of (sieve, percent passing) points read as piecewise linear in `log d`,
//! constant beyond its first and last sieve; areas are integrals in `log₁₀ d` (decades) computed
//! exactly on that reading, so two curves need not share sieves. docs/analysis.md gives the
//! definitions, conventions and references. Pure functions: no I/O, no simulation state.

use super::grading::{GradingCurve, passing_of_spheres};
use super::statistics::fit_line;

/// Standard sieve apertures, m: the ASTM E11 series, whose sizes are those of ISO 3310-1
/// (ISO 565 R20/3 principal sizes with the R40/3 supplementary ones), from 20 µm to 125 mm.
/// 75 µm is ASTM No. 200.
pub const STANDARD_SIEVES_M: [f64; 56] = [
    20e-6, 25e-6, 32e-6, 38e-6, 45e-6, 53e-6, 63e-6, 75e-6, 90e-6, 106e-6, 125e-6, 150e-6, 180e-6,
    212e-6, 250e-6, 300e-6, 355e-6, 425e-6, 500e-6, 600e-6, 710e-6, 850e-6, 1.00e-3, 1.18e-3,
    1.40e-3, 1.70e-3, 2.00e-3, 2.36e-3, 2.80e-3, 3.35e-3, 4.00e-3, 4.75e-3, 5.60e-3, 6.30e-3,
    6.70e-3, 8.00e-3, 9.50e-3, 11.2e-3, 12.5e-3, 13.2e-3, 16.0e-3, 19.0e-3, 22.4e-3, 25.0e-3,
    26.5e-3, 31.5e-3, 37.5e-3, 45.0e-3, 50.0e-3, 53.0e-3, 63.0e-3, 75.0e-3, 90.0e-3, 100e-3,
    106e-3, 125e-3,
];

/// Sieves per decade of the fine log-spaced series merged with the standard ones.
pub const FINE_SIEVES_PER_DECADE: u32 = 20;

/// Two sieves closer than this ratio are one sieve (the standard aperture is kept).
const MERGE_RATIO: f64 = 1.005;

/// Hardin's cut-off size, m: 0.074 mm (US No. 200 sieve as Hardin 1985 quotes it).
pub const HARDIN_CUTOFF_M: f64 = 0.074e-3;

/// Default fractal dimension of Einav's ultimate grading.
pub const ULTIMATE_FRACTAL_DIMENSION: f64 = 2.5;

/// Upper end of the default fractal fit range: the size at which the initial grading passes
/// this percentage (below it, what passes is crushing product).
pub const FRACTAL_INITIAL_PERCENT: f64 = 1.0;

/// A fractal fit below this coefficient of determination (or with `D < 0`) does not describe
/// the grading: it is "not fractal yet".
pub const FRACTAL_MIN_R_SQUARED: f64 = 0.95;

/// Whether a fitted dimension `d` with coefficient of determination `r_squared` describes a
/// fractal grading ([`FRACTAL_MIN_R_SQUARED`], `D ≥ 0`).
pub fn is_fractal(d: Option<f64>, r_squared: Option<f64>) -> bool {
    matches!((d, r_squared), (Some(d), Some(r2)) if d >= 0.0 && r2 >= FRACTAL_MIN_R_SQUARED)
}

/// Sieves passing less than this percentage are left out of the fractal fit: a few fragments
/// there make the curve a staircase.
pub const FRACTAL_MIN_PERCENT: f64 = 0.1;

/// The sieve series for grains between `d_lo_m` and `d_hi_m` (m): the standard apertures
/// ([`STANDARD_SIEVES_M`]) within its span, merged with sieves at `10^(k/20)` m, sorted, with
/// sieves less than 0.5 % apart merged (keeping the standard one). Its first sieve is below
/// `d_lo_m` and its last above `d_hi_m`, strictly, so a sample of grains in that range starts
/// at 0 % and ends at 100 % passing. Empty when the range is not positive and finite.
pub fn sieve_series(d_lo_m: f64, d_hi_m: f64) -> Vec<f64> {
    if !(d_lo_m > 0.0 && d_hi_m >= d_lo_m && d_hi_m.is_finite()) {
        return Vec::new();
    }
    let n = f64::from(FINE_SIEVES_PER_DECADE);
    // The end sieves sit more than a merge ratio outside the range, so whichever sieve survives
    // a merge at an end is still strictly outside it.
    let k_lo = ((d_lo_m / MERGE_RATIO).log10() * n).ceil() as i64 - 1;
    let k_hi = ((d_hi_m * MERGE_RATIO).log10() * n).floor() as i64 + 1;
    let fine: Vec<f64> = (k_lo..=k_hi).map(|k| 10f64.powf(k as f64 / n)).collect();
    let (lo, hi) = (fine[0], fine[fine.len() - 1]);
    let mut all: Vec<(f64, bool)> = fine.into_iter().map(|s| (s, false)).collect();
    all.extend(
        STANDARD_SIEVES_M
            .iter()
            .filter(|&&s| s >= lo && s <= hi)
            .map(|&s| (s, true)),
    );
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out: Vec<(f64, bool)> = Vec::with_capacity(all.len());
    for (s, standard) in all {
        match out.last_mut() {
            Some(last) if s < last.0 * MERGE_RATIO => {
                if standard && !last.1 {
                    *last = (s, true);
                }
            }
            _ => out.push((s, standard)),
        }
    }
    out.into_iter().map(|(s, _)| s).collect()
}

/// Mass percent passing each sieve in `sieves_m` (m) of a sample of spheres of one density
/// (`diameters_m`, m) plus fines of solid volume `lost_volume_m3` (m³; the mass lost by the
/// `apollonian` pattern over the grain density, SCIENCE.md §5), which pass every sieve.
pub fn percent_passing(diameters_m: &[f64], lost_volume_m3: f64, sieves_m: &[f64]) -> Vec<f64> {
    let grains: f64 =
        std::f64::consts::PI / 6.0 * diameters_m.iter().map(|d| d * d * d).sum::<f64>();
    let lost = lost_volume_m3.max(0.0);
    let total = grains + lost;
    if total <= 0.0 {
        return vec![0.0; sieves_m.len()];
    }
    let passing = passing_of_spheres(diameters_m, sieves_m);
    if lost == 0.0 {
        return passing;
    }
    // Clamped: the mass sums round, and 100.00000000000001 % is not a grading.
    passing
        .into_iter()
        .map(|p| ((p * grains + 100.0 * lost) / total).clamp(0.0, 100.0))
        .collect()
}

/// Mass fraction (0..1) of the sample that has been part of a crushed grain (SCIENCE.md §4):
/// grains of generation above 0 and the lost fines, over all grains and the lost fines. Masses
/// in kg; `generation[i]` is grain `i`'s (0 for an original grain).
pub fn crushed_fraction(mass_kg: &[f64], generation: &[u32], lost_mass_kg: f64) -> f64 {
    let lost = lost_mass_kg.max(0.0);
    let total: f64 = mass_kg.iter().sum::<f64>() + lost;
    let crushed: f64 = mass_kg
        .iter()
        .zip(generation)
        .filter(|(_, g)| **g > 0)
        .map(|(m, _)| m)
        .sum::<f64>()
        + lost;
    if total > 0.0 { crushed / total } else { 0.0 }
}

/// A grading read as piecewise linear in `log d` between its sieves, constant beyond them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PassingCurve<'a> {
    /// Sieve sizes, m, strictly increasing.
    pub sieve_m: &'a [f64],
    /// Mass percent passing at each sieve, non-decreasing, 0..100 (the first may exceed 0 when
    /// there are fines; breakage indices need the last to be 100).
    pub percent_passing: &'a [f64],
}

impl<'a> From<&'a GradingCurve> for PassingCurve<'a> {
    fn from(g: &'a GradingCurve) -> Self {
        PassingCurve::new(&g.sieve_m, &g.percent_passing)
    }
}

impl<'a> PassingCurve<'a> {
    /// Pairs sieves (m) with percentages; they must have the same length, at least 1.
    pub fn new(sieve_m: &'a [f64], percent_passing: &'a [f64]) -> Self {
        assert!(
            sieve_m.len() == percent_passing.len() && !sieve_m.is_empty(),
            "{} sieves and {} percentages",
            sieve_m.len(),
            percent_passing.len()
        );
        PassingCurve {
            sieve_m,
            percent_passing,
        }
    }

    /// Percent passing at size `d_m` (m).
    pub fn passing_at(&self, d_m: f64) -> f64 {
        let (s, p) = (self.sieve_m, self.percent_passing);
        let n = s.len();
        if d_m <= s[0] {
            return p[0];
        }
        if d_m >= s[n - 1] {
            return p[n - 1];
        }
        let k = s.partition_point(|&x| x <= d_m);
        let t = (d_m / s[k - 1]).ln() / (s[k] / s[k - 1]).ln();
        p[k - 1] + t * (p[k] - p[k - 1])
    }

    /// Smallest size (m) at which `percent` passes, interpolated linearly in `log d`; `None`
    /// when the finest sieve already passes that much (the size is finer than the sieves can
    /// tell) or the curve never reaches it.
    pub fn size_at(&self, percent: f64) -> Option<f64> {
        let (s, p) = (self.sieve_m, self.percent_passing);
        if p[0] >= percent {
            return None;
        }
        let k = p.iter().position(|&x| x >= percent)?;
        let t = (percent - p[k - 1]) / (p[k] - p[k - 1]);
        Some((s[k - 1].ln() + t * (s[k] / s[k - 1]).ln()).exp())
    }

    /// `∫ F du` over `u = log₁₀ d` from `u_a` to `u_b` (`u_a ≤ u_b`), percent × decades, exact
    /// for the piecewise-linear reading.
    fn integral(&self, u_a: f64, u_b: f64) -> f64 {
        let (s, p) = (self.sieve_m, self.percent_passing);
        let n = s.len();
        let u0 = s[0].log10();
        let un = s[n - 1].log10();
        let mut area = 0.0;
        if u_a < u0 {
            area += p[0] * (u_b.min(u0) - u_a);
        }
        if u_b > un {
            area += p[n - 1] * (u_b - u_a.max(un));
        }
        for k in 1..n {
            let (l, r) = (s[k - 1].log10(), s[k].log10());
            let (a, b) = (u_a.max(l), u_b.min(r));
            if b > a {
                let f = |u: f64| p[k - 1] + (u - l) / (r - l) * (p[k] - p[k - 1]);
                area += 0.5 * (f(a) + f(b)) * (b - a);
            }
        }
        area
    }
}

/// Characteristic sizes of a grading, as `compression.csv` names them; each `None` when its
/// percentile lies below the finest sieve (or above the curve).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct CharacteristicSizes {
    /// Size at 10 % passing, m.
    pub d10_m: Option<f64>,
    /// Size at 30 % passing, m.
    pub d30_m: Option<f64>,
    /// Size at 50 % passing, m.
    pub d50_m: Option<f64>,
    /// Size at 60 % passing, m.
    pub d60_m: Option<f64>,
    /// Uniformity coefficient `C_u = d₆₀/d₁₀`.
    pub cu: Option<f64>,
    /// Coefficient of curvature `C_z = d₃₀²/(d₁₀ d₆₀)`.
    pub cz: Option<f64>,
}

/// `d₁₀, d₃₀, d₅₀, d₆₀`, `C_u` and `C_z` of a curve (sizes interpolated linearly in `log d`).
pub fn characteristic_sizes(curve: PassingCurve) -> CharacteristicSizes {
    let [d10, d30, d50, d60] = [10.0, 30.0, 50.0, 60.0].map(|p| curve.size_at(p));
    CharacteristicSizes {
        d10_m: d10,
        d30_m: d30,
        d50_m: d50,
        d60_m: d60,
        cu: d10.zip(d60).map(|(a, b)| b / a),
        cz: d10.zip(d30).zip(d60).map(|((a, c), b)| c * c / (a * b)),
    }
}

/// Hardin's breakage potential, decades: the area between the curve and 100 % passing above
/// `cutoff_m` (m), `∫ (1 − F/100) d(log₁₀ d)` from the cut-off up (to the curve's last sieve,
/// beyond which it passes 100 %).
pub fn breakage_potential(curve: PassingCurve, cutoff_m: f64) -> f64 {
    let u_c = cutoff_m.log10();
    let u_top = curve.sieve_m[curve.sieve_m.len() - 1].log10();
    if u_top <= u_c {
        return 0.0;
    }
    (u_top - u_c) - curve.integral(u_c, u_top) / 100.0
}

/// Hardin's relative breakage `B_r = B_t/B_p` (Hardin 1985): `B_p` the initial breakage
/// potential above `cutoff_m` (m), `B_t` the initial minus the current one. `None` when the
/// initial grading has no potential (all of it finer than the cut-off).
pub fn hardin_relative_breakage(
    initial: PassingCurve,
    current: PassingCurve,
    cutoff_m: f64,
) -> Option<f64> {
    // Both potentials run to the same top so that their difference is the area between curves.
    let top =
        initial.sieve_m[initial.sieve_m.len() - 1].max(current.sieve_m[current.sieve_m.len() - 1]);
    let (u_c, u_top) = (cutoff_m.log10(), top.log10());
    if u_top <= u_c {
        return None;
    }
    let potential = |c: PassingCurve| (u_top - u_c) - c.integral(u_c, u_top) / 100.0;
    let b_p = potential(initial);
    (b_p > 0.0).then(|| (b_p - potential(current)) / b_p)
}

/// Einav's relative breakage `B_r* = ∫(F − F₀) / ∫(F_u − F₀)` (Einav 2007), both integrals in
/// `log₁₀ d` from `d_lower_m` to `d_max_m` (m), with the ultimate fractal grading
/// `F_u(d) = 100 (d/d_max)^{3−D}`, `D = ultimate_dimension` (< 3). `d_max_m` is the largest
/// initial grain. `None` when the denominator is not positive or the input is out of range.
pub fn einav_relative_breakage(
    initial: PassingCurve,
    current: PassingCurve,
    d_lower_m: f64,
    d_max_m: f64,
    ultimate_dimension: f64,
) -> Option<f64> {
    if !(d_lower_m > 0.0 && d_max_m > d_lower_m && ultimate_dimension < 3.0) {
        return None;
    }
    let (u_m, u_max) = (d_lower_m.log10(), d_max_m.log10());
    // ∫ 100·10^{a(u − u_max)} du over [u_m, u_max], a = 3 − D.
    let a = 3.0 - ultimate_dimension;
    let ultimate = 100.0 * (1.0 - 10f64.powf(a * (u_m - u_max))) / (a * std::f64::consts::LN_10);
    let f0 = initial.integral(u_m, u_max);
    let denominator = ultimate - f0;
    (denominator > 0.0).then(|| (current.integral(u_m, u_max) - f0) / denominator)
}

/// A power law `F ∝ d^{3−D}` fitted to a grading.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct FractalFit {
    /// Fractal dimension `D = 3 − slope` of `log F` against `log d`.
    pub dimension: f64,
    /// Smallest sieve used in the fit, m.
    pub fit_low_m: f64,
    /// Largest sieve used in the fit, m.
    pub fit_high_m: f64,
    /// Coefficient of determination of the fit in `log F – log d`.
    pub r_squared: f64,
    /// Number of sieves used.
    pub points: usize,
}

/// Fits `log₁₀ F` against `log₁₀ d` by least squares over the sieves within `[low_m, high_m]`
/// (m) that pass at least [`FRACTAL_MIN_PERCENT`] and less than 100 %; `None` with fewer than
/// 3 such sieves.
pub fn fractal_dimension(curve: PassingCurve, low_m: f64, high_m: f64) -> Option<FractalFit> {
    let (x, y): (Vec<f64>, Vec<f64>) = curve
        .sieve_m
        .iter()
        .zip(curve.percent_passing)
        .filter(|&(&s, &p)| {
            (low_m..=high_m).contains(&s) && (FRACTAL_MIN_PERCENT..100.0).contains(&p)
        })
        .map(|(&s, &p)| (s.log10(), p.log10()))
        .unzip();
    if x.len() < 3 {
        return None;
    }
    let line = fit_line(&x, &y)?;
    Some(FractalFit {
        dimension: 3.0 - line.slope,
        fit_low_m: 10f64.powf(x[0]),
        fit_high_m: 10f64.powf(x[x.len() - 1]),
        r_squared: line.r_squared,
        points: x.len(),
    })
}

/// Default fractal fit range (m): from `d_lower_m` (the cut-off or comminution limit) to the
/// size at which the initial grading passes [`FRACTAL_INITIAL_PERCENT`]; `None` when the
/// initial grading passes that much at its finest sieve or the range is empty.
pub fn default_fractal_range(initial: PassingCurve, d_lower_m: f64) -> Option<(f64, f64)> {
    let high = initial.size_at(FRACTAL_INITIAL_PERCENT)?;
    (high > d_lower_m).then_some((d_lower_m, high))
}

/// The breakage columns of `compression.csv` for one state.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct BreakageIndices {
    /// Hardin's `B_r`, see [`hardin_relative_breakage`].
    pub br_hardin: Option<f64>,
    /// Einav's `B_r*`, see [`einav_relative_breakage`].
    pub br_einav: Option<f64>,
    /// Fitted fractal dimension over the default range, see [`default_fractal_range`].
    pub fractal_dimension: Option<f64>,
    /// Smallest sieve of the fractal fit, m.
    pub fractal_fit_low_m: Option<f64>,
    /// Largest sieve of the fractal fit, m.
    pub fractal_fit_high_m: Option<f64>,
    /// Coefficient of determination of the fractal fit.
    pub fractal_fit_r_squared: Option<f64>,
}

/// All breakage indices of `current` against `initial`, with the same lower size `d_lower_m`
/// (m; `max(HARDIN_CUTOFF_M, comminution limit)` by default) for Hardin's cut-off, Einav's
/// `d_m` and the fractal fit, `d_max_m` the largest initial grain (m) and `ultimate_dimension`
/// Einav's `D` ([`ULTIMATE_FRACTAL_DIMENSION`] by default).
pub fn breakage_indices(
    initial: PassingCurve,
    current: PassingCurve,
    d_lower_m: f64,
    d_max_m: f64,
    ultimate_dimension: f64,
) -> BreakageIndices {
    let fit = default_fractal_range(initial, d_lower_m)
        .and_then(|(lo, hi)| fractal_dimension(current, lo, hi));
    BreakageIndices {
        br_hardin: hardin_relative_breakage(initial, current, d_lower_m),
        br_einav: einav_relative_breakage(initial, current, d_lower_m, d_max_m, ultimate_dimension),
        fractal_dimension: fit.map(|f| f.dimension),
        fractal_fit_low_m: fit.map(|f| f.fit_low_m),
        fractal_fit_high_m: fit.map(|f| f.fit_high_m),
        fractal_fit_r_squared: fit.map(|f| f.r_squared),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LOG2: f64 = std::f64::consts::LOG10_2;

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    #[test]
    fn sieve_series_brackets_the_grains_and_holds_the_standard_sizes() {
        let (lo, hi) = (0.05e-3, 2.0e-3);
        let s = sieve_series(lo, hi);
        assert!(s[0] < lo && *s.last().unwrap() > hi, "{s:?}");
        for w in s.windows(2) {
            // Merged (≥ 0.5 % apart) and never coarser than the fine series.
            assert!(w[1] >= w[0] * MERGE_RATIO, "{w:?}");
            assert!(w[1] <= w[0] * 10f64.powf(1.0 / 20.0) * MERGE_RATIO, "{w:?}");
        }
        for std in STANDARD_SIEVES_M.iter().filter(|&&d| d >= lo && d <= hi) {
            assert!(s.contains(std), "{std} missing");
        }
        assert!(s.contains(&75e-6) && s.contains(&2.00e-3));
        // A sample spanning the range, its extremes included, goes from 0 % to 100 %.
        let p = percent_passing(&[lo, 1e-3, hi], 0.0, &s);
        assert_eq!((p[0], *p.last().unwrap()), (0.0, 100.0));
        // Ends that fall on a fine sieve or a standard one are still strictly inside.
        for (a, b) in [(1e-3, 1e-3), (2.0e-3, 2.0e-3), (0.9952e-3, 1.9960e-3)] {
            let s = sieve_series(a, b);
            assert!(s[0] < a && *s.last().unwrap() > b, "{a} {b} {s:?}");
        }
        assert!(sieve_series(0.0, 1e-3).is_empty() && sieve_series(2e-3, 1e-3).is_empty());
    }

    #[test]
    fn lost_fines_pass_every_sieve() {
        // Grains of 1 and 2 mm hold volumes ∝ 1 and 8; the lost fines as much as the small
        // grain: 1 of 10 parts passes 0.5 mm, 2 of 10 pass 1.5 mm, all pass 3 mm.
        let lost = std::f64::consts::PI / 6.0 * 1e-9;
        let p = percent_passing(&[1e-3, 2e-3], lost, &[0.5e-3, 1.5e-3, 3e-3]);
        for (a, b) in p.iter().zip([10.0, 20.0, 100.0]) {
            assert!((a - b).abs() < 1e-12, "{p:?}");
        }
        // Only lost fines left: everything passes.
        assert_eq!(percent_passing(&[], 1e-9, &[1e-3]), vec![100.0]);
    }

    #[test]
    fn characteristic_sizes_of_a_curve_linear_in_log_size() {
        // F = 100 (log₁₀ d + 4) between 0.1 and 1 mm, on the sieve series: d_p = 10^(p/100 − 4),
        // so d₁₀ = 10^−3.9, d₆₀ = 10^−3.4, C_u = 10^0.5, C_z = 10^(−7.4 + 7.3) = 10^−0.1.
        let s = sieve_series(1e-4, 1e-3);
        let p: Vec<f64> = s
            .iter()
            .map(|d| (100.0 * (d.log10() + 4.0)).clamp(0.0, 100.0))
            .collect();
        let c = characteristic_sizes(PassingCurve::new(&s, &p));
        assert!(rel(c.d10_m.unwrap(), 10f64.powf(-3.9)) < 1e-12);
        assert!(rel(c.d30_m.unwrap(), 10f64.powf(-3.7)) < 1e-12);
        assert!(rel(c.d50_m.unwrap(), 10f64.powf(-3.5)) < 1e-12);
        assert!(rel(c.d60_m.unwrap(), 10f64.powf(-3.4)) < 1e-12);
        assert!(rel(c.cu.unwrap(), 10f64.powf(0.5)) < 1e-12);
        assert!(rel(c.cz.unwrap(), 10f64.powf(-0.1)) < 1e-12);
    }

    #[test]
    fn percentiles_finer_than_the_finest_sieve_are_none() {
        // 15 % fines at the finest sieve: d₁₀ is not measured, so neither C_u nor C_z.
        let c = characteristic_sizes(PassingCurve::new(&[1e-4, 1e-3], &[15.0, 100.0]));
        assert_eq!((c.d10_m, c.cu, c.cz), (None, None, None));
        // 30 % lies 15/85 of the way from 0.1 to 1 mm in log d.
        assert!(rel(c.d30_m.unwrap(), 10f64.powf(-4.0 + 15.0 / 85.0)) < 1e-12);
        // The same with lost fines from a sample: 1 part lost, 8 parts in a 2 mm grain, so
        // 100/9 % passes the finest sieve: no d₁₀, but d₃₀ lies within the sieves.
        let lost = std::f64::consts::PI / 6.0 * 1e-9;
        let s = sieve_series(2e-3, 2e-3);
        let p = percent_passing(&[2e-3], lost, &s);
        assert!((p[0] - 100.0 / 9.0).abs() < 1e-12);
        let c = characteristic_sizes(PassingCurve::new(&s, &p));
        assert_eq!(c.d10_m, None);
        assert!(c.d30_m.unwrap() > s[0]);
        // A curve that never reaches 60 % has no d₆₀.
        let c = characteristic_sizes(PassingCurve::new(&[1e-4, 1e-3], &[0.0, 55.0]));
        assert_eq!((c.d60_m, c.cu), (None, None));
    }

    /// Uniform 1–2 mm, linear in log d; crushed: 0 % at 0.5 mm, 50 % at 1 mm, 100 % at 2 mm.
    fn initial_and_crushed() -> ([f64; 2], [f64; 2], [f64; 3], [f64; 3]) {
        (
            [1e-3, 2e-3],
            [0.0, 100.0],
            [0.5e-3, 1e-3, 2e-3],
            [0.0, 50.0, 100.0],
        )
    }

    #[test]
    fn hardin_on_areas_known_by_hand() {
        let (s0, p0, s1, p1) = initial_and_crushed();
        let (a, b) = (PassingCurve::new(&s0, &p0), PassingCurve::new(&s1, &p1));
        // B_p: the area above the initial curve from 0.074 mm: all of it up to 1 mm,
        // log₁₀(1/0.074), and half of the 1–2 mm decade fraction, ½ log₁₀ 2.
        let b_p = (1.0 / 0.074f64).log10() + 0.5 * LOG2;
        assert!(rel(breakage_potential(a, HARDIN_CUTOFF_M), b_p) < 1e-13);
        // Between the curves: 0.5–1 mm the crushed curve averages 25 % over 0 %, 1–2 mm 75 %
        // over 50 %: B_t = (0.25 + 0.25) log₁₀ 2.
        let br = hardin_relative_breakage(a, b, HARDIN_CUTOFF_M).unwrap();
        assert!(rel(br, 0.5 * LOG2 / b_p) < 1e-13, "{br}");
        // Everything ground finer than the cut-off: no potential left, B_r = 1.
        let fine = PassingCurve::new(&[1e-5, 5e-5], &[0.0, 100.0]);
        assert!((hardin_relative_breakage(a, fine, HARDIN_CUTOFF_M).unwrap() - 1.0).abs() < 1e-14);
        // An initial grading all finer than the cut-off has no potential.
        assert_eq!(hardin_relative_breakage(fine, fine, HARDIN_CUTOFF_M), None);
    }

    #[test]
    fn einav_on_areas_known_by_hand() {
        let (s0, p0, s1, p1) = initial_and_crushed();
        let (a, b) = (PassingCurve::new(&s0, &p0), PassingCurve::new(&s1, &p1));
        // Over 0.02–2 mm (two decades), F_u = 100 (d/2 mm)^0.5 has the area
        // 100 (1 − 10^−1)/(0.5 ln 10); the initial curve 50 log₁₀ 2, the crushed one
        // 25 log₁₀ 2 + 75 log₁₀ 2 = 100 log₁₀ 2.
        let ultimate = 100.0 * 0.9 / (0.5 * std::f64::consts::LN_10);
        let expected = (100.0 * LOG2 - 50.0 * LOG2) / (ultimate - 50.0 * LOG2);
        let br = einav_relative_breakage(a, b, 0.02e-3, 2e-3, 2.5).unwrap();
        assert!(rel(br, expected) < 1e-13, "{br} {expected}");
        assert!((br - 0.238_45).abs() < 1e-5);
        assert_eq!(einav_relative_breakage(a, b, 0.02e-3, 2e-3, 3.0), None);
    }

    #[test]
    fn unchanged_grading_has_no_breakage() {
        let (s0, p0, _, _) = initial_and_crushed();
        let a = PassingCurve::new(&s0, &p0);
        assert_eq!(hardin_relative_breakage(a, a, HARDIN_CUTOFF_M), Some(0.0));
        assert_eq!(
            einav_relative_breakage(a, a, HARDIN_CUTOFF_M, 2e-3, 2.5),
            Some(0.0)
        );
        // The same curve read at more sieves (one at its log-midpoint) and a wider span.
        let s = [0.5e-3, 1e-3, 2f64.sqrt() * 1e-3, 2e-3, 4e-3];
        let p = [0.0, 0.0, 50.0, 100.0, 100.0];
        let b = PassingCurve::new(&s, &p);
        assert!(
            hardin_relative_breakage(a, b, HARDIN_CUTOFF_M)
                .unwrap()
                .abs()
                < 1e-14
        );
        assert!(
            einav_relative_breakage(a, b, HARDIN_CUTOFF_M, 2e-3, 2.5)
                .unwrap()
                .abs()
                < 1e-14
        );
    }

    #[test]
    fn a_poor_fit_or_a_negative_dimension_is_not_fractal_yet() {
        assert!(is_fractal(Some(2.5), Some(0.99)));
        assert!(is_fractal(Some(0.0), Some(FRACTAL_MIN_R_SQUARED)));
        assert!(!is_fractal(Some(2.5), Some(0.9)));
        assert!(!is_fractal(Some(-0.3), Some(0.99)));
        assert!(!is_fractal(None, Some(0.99)) && !is_fractal(Some(2.5), None));
    }

    #[test]
    fn fractal_curve_gives_its_dimension() {
        // F = 100 (d/2 mm)^{3−2.5} exactly at the sieves: a straight line in log–log.
        let s = sieve_series(0.01e-3, 2e-3);
        let p: Vec<f64> = s
            .iter()
            .map(|d| (100.0 * (d / 2e-3).sqrt()).min(100.0))
            .collect();
        let fit = fractal_dimension(PassingCurve::new(&s, &p), 0.02e-3, 1e-3).unwrap();
        assert!((fit.dimension - 2.5).abs() < 1e-12 && (fit.r_squared - 1.0).abs() < 1e-12);
        assert!(fit.fit_low_m >= 0.02e-3 && fit.fit_high_m <= 1e-3 && fit.points > 20);
        assert_eq!(
            fractal_dimension(PassingCurve::new(&s, &p), 0.1e-3, 0.11e-3),
            None
        );
    }

    #[test]
    fn fractal_sample_of_spheres_gives_its_dimension_within_two_percent() {
        // A sample like a crushed one: size classes d_i = d_max r^{−i}, r = 2^{1/3} (the
        // two-spheres fragments), i = 0..15, holding round(10 r^{iD}) spheres, so each class
        // has q = r^{−(3−D)} times the mass of the one above. The power law's mass below the
        // smallest class, V_15 q/(1 − q), is added as lost fines. Then at a sieve s the
        // percent passing is ∝ d_j^{3−D}, d_j the largest class below s: a staircase of step r
        // about the line. Its least-squares slope over 1.2–20 d_15 at these sieves gives D within
        // 0.3 % (0.04 % on a pure 20-per-decade series); rounding the counts, ≥ 10, and ≥ 10⁴ in the
        // fit range, moves it by less. Asserted within the 2 %.
        let (dim, d_max) = (2.5f64, 2e-3);
        let r = 2f64.powf(1.0 / 3.0);
        let q = r.powf(dim - 3.0);
        let mut d = Vec::new();
        for i in 0..=15 {
            let count = (10.0 * r.powf(i as f64 * dim)).round() as usize;
            d.extend(std::iter::repeat_n(d_max * r.powi(-i), count));
        }
        let d_min = d_max * r.powi(-15);
        let smallest_class =
            d.iter().filter(|&&x| x == d_min).count() as f64 * std::f64::consts::PI / 6.0
                * d_min.powi(3);
        let s = sieve_series(d_min, d_max);
        let p = percent_passing(&d, smallest_class * q / (1.0 - q), &s);
        let fit = fractal_dimension(PassingCurve::new(&s, &p), 1.2 * d_min, 20.0 * d_min).unwrap();
        assert!(rel(fit.dimension, dim) < 0.02, "{fit:?}");
        assert!(fit.points >= 20, "{fit:?}");
    }

    #[test]
    fn default_fractal_range_runs_from_the_lower_size_to_the_initial_one_percent() {
        let (s0, p0, _, _) = initial_and_crushed();
        let a = PassingCurve::new(&s0, &p0);
        let (lo, hi) = default_fractal_range(a, HARDIN_CUTOFF_M).unwrap();
        // 1 % of the 1–2 mm decade fraction above 1 mm.
        assert_eq!(lo, HARDIN_CUTOFF_M);
        assert!(rel(hi, 1e-3 * 2f64.powf(0.01)) < 1e-13);
        assert_eq!(default_fractal_range(a, 1.5e-3), None);
    }

    #[test]
    fn crushed_fraction_counts_fragments_and_lost_fines() {
        let f = crushed_fraction(&[1.0, 2.0, 3.0], &[0, 1, 2], 4.0);
        assert!((f - 0.9).abs() < 1e-15);
        assert_eq!(crushed_fraction(&[], &[], 0.0), 0.0);
    }
}
