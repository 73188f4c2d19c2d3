//! Weibull strength of single grains crushed between two platens (SCIENCE.md §3, §7 item 7).
//!
//! A grain of diameter `d` (m) survives the characteristic tensile stress `σ = F/d²` (Pa, Jaeger;
//! `F` the platen force at failure, N) with probability `S(σ; d) = exp[−(σ/σ₀(d))^m]`, and the
//! 37 % survival stress follows the size effect `σ₀(d) = σ_ref (d/d_ref)^(−b)`. These functions
//! calibrate `m`, `b` and `σ_ref` from measured failure stresses of grains of several sizes:
//! each size class is fitted on its own, then `b` and `σ_ref` from the classes' `σ₀`.

/// Fewest samples a size class may have: any two points lie on a Weibull line, so a fit to two
/// would say nothing about the scatter.
pub const MIN_SAMPLES: usize = 3;

/// Weibull fit of one size class.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SizeFit {
    /// Mean (geometric) diameter of the class, m.
    pub diameter_m: f64,
    /// Number of grains in the class.
    pub count: usize,
    /// Weibull modulus `m`, dimensionless.
    pub modulus_m: f64,
    /// Stress at 37 % survival (`1/e`), `σ₀` of the class, Pa.
    pub sigma0_pa: f64,
    /// Coefficient of determination of the Weibull plot points (median ranks, see
    /// [`weibull_plot_points`]) about the fitted line `ln(−ln S) = m (ln σ − ln σ₀)`,
    /// dimensionless. For the regression fit it is the usual `r²`; for the maximum-likelihood
    /// fit it is measured about the ML line, so it is a little lower (and may in principle be
    /// negative).
    pub r_squared: f64,
}

/// Whole fit over several sizes.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct WeibullFit {
    /// Fits of the size classes, by increasing diameter.
    pub sizes: Vec<SizeFit>,
    /// Pooled Weibull modulus: the count-weighted mean of the classes' moduli, dimensionless.
    pub modulus_m: f64,
    /// Size exponent `b` of `σ₀ ∝ d^(−b)`, dimensionless, positive when strength falls with
    /// size (weakest-link volume scaling gives `3/m`). `NaN` when there is a single size class.
    pub size_exponent_b: f64,
    /// `σ₀` at `d_ref_m`, from the least-squares line of `ln σ₀` on `ln d`, Pa.
    pub sigma_ref_pa: f64,
    /// Diameter at which `sigma_ref_pa` applies, m: the requested reference diameter, or the
    /// class diameter when there is a single class (no size law to move `σ₀` along).
    pub d_ref_m: f64,
}

/// How each size class is fitted by [`fit_weibull_with`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FitMethod {
    /// Maximum likelihood, [`fit_size_class_mle`].
    MaximumLikelihood,
    /// Linear regression on the Weibull plot with median ranks, [`fit_size_class`].
    MedianRankRegression,
}

/// Characteristic tensile stress `σ = F/d²`, Pa, of a grain of diameter `diameter_m` (m)
/// squeezed between platens by force `force_n` (N): the stress these fits take.
pub fn characteristic_stress(force_n: f64, diameter_m: f64) -> f64 {
    force_n / (diameter_m * diameter_m)
}

/// Median-rank survival probability of the `i`-th smallest of `n` (`i = 1..=n`), Bernard's
/// approximation `S_i = 1 − (i − 0.3)/(n + 0.4)`, dimensionless.
fn median_rank_survival(i: usize, n: usize) -> f64 {
    1.0 - (i as f64 - 0.3) / (n as f64 + 0.4)
}

/// Points of the Weibull plot of one class: `(ln σ, ln(−ln S))` with `σ` in Pa and `S` the
/// median-rank survival `S_i = 1 − (i − 0.3)/(n + 0.4)` of the `i`-th smallest stress, sorted by
/// stress, for plotting. Non-positive and non-finite stresses have no place on the plot and are
/// left out (the fits reject them instead); `n` counts the stresses kept.
pub fn weibull_plot_points(stresses_pa: &[f64]) -> Vec<(f64, f64)> {
    let mut sorted: Vec<f64> = stresses_pa
        .iter()
        .copied()
        .filter(|s| s.is_finite() && *s > 0.0)
        .collect();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    sorted
        .iter()
        .enumerate()
        .map(|(k, s)| (s.ln(), (-median_rank_survival(k + 1, n).ln()).ln()))
        .collect()
}

/// Checks a class before fitting: enough samples, valid diameter and stresses, some scatter.
fn check_class(diameter_m: f64, stresses_pa: &[f64]) -> Result<(), String> {
    if !(diameter_m.is_finite() && diameter_m > 0.0) {
        return Err(format!("diameter {diameter_m} m: must be finite and > 0"));
    }
    if stresses_pa.len() < MIN_SAMPLES {
        return Err(format!(
            "size class d = {diameter_m} m has {} samples: need at least {MIN_SAMPLES}",
            stresses_pa.len()
        ));
    }
    if let Some((k, s)) = stresses_pa
        .iter()
        .enumerate()
        .find(|(_, s)| !(s.is_finite() && **s > 0.0))
    {
        return Err(format!(
            "size class d = {diameter_m} m: stress {k} is {s} Pa, must be finite and > 0"
        ));
    }
    // Identical strengths mean no scatter: the modulus is infinite.
    if stresses_pa.iter().all(|s| *s == stresses_pa[0]) {
        return Err(format!(
            "size class d = {diameter_m} m: all {} stresses equal {} Pa, the modulus is undefined",
            stresses_pa.len(),
            stresses_pa[0]
        ));
    }
    Ok(())
}

/// `r²` of the plot points about the line `y = m (x − ln σ₀)`.
fn plot_r_squared(points: &[(f64, f64)], modulus: f64, ln_sigma0: f64) -> f64 {
    let mean_y = points.iter().map(|p| p.1).sum::<f64>() / points.len() as f64;
    let ss_tot: f64 = points.iter().map(|p| (p.1 - mean_y).powi(2)).sum();
    let ss_res: f64 = points
        .iter()
        .map(|p| (p.1 - modulus * (p.0 - ln_sigma0)).powi(2))
        .sum();
    1.0 - ss_res / ss_tot
}

/// Fits the modulus `m` and `σ₀` (Pa) of one sample of failure stresses `stresses_pa` (Pa, any
/// order) of grains of diameter `diameter_m` (m) by linear least-squares regression of
/// `ln(−ln S)` on `ln σ`, with median-rank survival `S_i = 1 − (i − 0.3)/(n + 0.4)` (Bernard's
/// approximation) of the `i`-th smallest stress: the slope is `m`, and the line crosses
/// `ln(−ln S) = 0` at `ln σ₀`. The classical Weibull-plot fit of the crushing literature; at
/// equal `n` it scatters a little more than [`fit_size_class_mle`].
///
/// Errors: fewer than [`MIN_SAMPLES`] stresses, a stress that is not finite and positive, a
/// bad diameter, or all stresses equal.
pub fn fit_size_class(diameter_m: f64, stresses_pa: &[f64]) -> Result<SizeFit, String> {
    check_class(diameter_m, stresses_pa)?;
    let points = weibull_plot_points(stresses_pa);
    let n = points.len() as f64;
    let mean_x = points.iter().map(|p| p.0).sum::<f64>() / n;
    let mean_y = points.iter().map(|p| p.1).sum::<f64>() / n;
    let (sxx, sxy) = points.iter().fold((0.0, 0.0), |(sxx, sxy), p| {
        let dx = p.0 - mean_x;
        (sxx + dx * dx, sxy + dx * (p.1 - mean_y))
    });
    // Ranks rise with stress, so the slope is positive whenever the stresses differ.
    let modulus = sxy / sxx;
    let ln_sigma0 = mean_x - mean_y / modulus;
    Ok(SizeFit {
        diameter_m,
        count: stresses_pa.len(),
        modulus_m: modulus,
        sigma0_pa: ln_sigma0.exp(),
        r_squared: plot_r_squared(&points, modulus, ln_sigma0),
    })
}

/// Fits the modulus `m` and `σ₀` (Pa) of one sample of failure stresses `stresses_pa` (Pa, any
/// order) of grains of diameter `diameter_m` (m) by maximum likelihood. `m` solves
/// `Σ σ_i^m ln σ_i / Σ σ_i^m − 1/m − (1/n) Σ ln σ_i = 0`, whose left side increases strictly
/// with `m` (so the root is unique), by Newton's method kept inside a bisection bracket; then
/// `σ₀ = (Σ σ_i^m / n)^{1/m}`. The estimate of `m` is biased high, by roughly `1.3/n` relative
/// for large `n` (the tests measure +1.2 ± 0.6 % at `n = 300`); no correction is applied.
///
/// Errors: as [`fit_size_class`], and if the iteration fails to converge.
pub fn fit_size_class_mle(diameter_m: f64, stresses_pa: &[f64]) -> Result<SizeFit, String> {
    check_class(diameter_m, stresses_pa)?;
    let n = stresses_pa.len() as f64;
    let ln_s: Vec<f64> = stresses_pa.iter().map(|s| s.ln()).collect();
    let mean_ln = ln_s.iter().sum::<f64>() / n;
    // Centred logs, shifted by their maximum inside the exponentials: σ^m over- or underflows
    // for MPa stresses and moduli of tens, the centred weights never do.
    let u: Vec<f64> = ln_s.iter().map(|l| l - mean_ln).collect();
    let u_max = u.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    // ML equation g(m) = E_w[u] − 1/m with weights w ∝ e^{m u}, and g' = Var_w[u] + 1/m² > 0.
    let eval = |m: f64| -> (f64, f64, f64) {
        let (mut sw, mut swu, mut swuu) = (0.0, 0.0, 0.0);
        for &ui in &u {
            let w = (m * (ui - u_max)).exp();
            sw += w;
            swu += w * ui;
            swuu += w * ui * ui;
        }
        let mean = swu / sw;
        (mean - 1.0 / m, swuu / sw - mean * mean + 1.0 / (m * m), sw)
    };
    // Start from the moment estimate: the log-strength of a Weibull variable has standard
    // deviation π/(m √6).
    let var_ln = u.iter().map(|x| x * x).sum::<f64>() / n;
    let mut m = std::f64::consts::PI / (6.0 * var_ln).sqrt();
    let (mut lo, mut hi) = (m, m);
    // g → −∞ as m → 0 and → u_max > 0 as m → ∞, so the bracket exists; 2^±200 is ample.
    for _ in 0..200 {
        if eval(lo).0 <= 0.0 {
            break;
        }
        lo *= 0.5;
    }
    for _ in 0..200 {
        if eval(hi).0 >= 0.0 {
            break;
        }
        hi *= 2.0;
    }
    if !(eval(lo).0 <= 0.0 && eval(hi).0 >= 0.0) {
        return Err(format!(
            "size class d = {diameter_m} m: no bracket for the maximum-likelihood modulus"
        ));
    }
    let mut converged = false;
    for _ in 0..200 {
        let (g, dg, _) = eval(m);
        if g == 0.0 {
            converged = true;
            break;
        }
        if g < 0.0 {
            lo = m;
        } else {
            hi = m;
        }
        let newton = m - g / dg;
        // Newton converges quadratically near the root; bisect whenever it would leave the
        // bracket, so every step shrinks it.
        let next = if newton > lo && newton < hi {
            newton
        } else {
            0.5 * (lo + hi)
        };
        let step = (next - m).abs();
        m = next;
        if step <= 4.0 * f64::EPSILON * m || hi - lo <= 4.0 * f64::EPSILON * hi {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(format!(
            "size class d = {diameter_m} m: maximum-likelihood modulus did not converge"
        ));
    }
    let sum_w = eval(m).2;
    let ln_sigma0 = mean_ln + u_max + (sum_w / n).ln() / m;
    let points = weibull_plot_points(stresses_pa);
    Ok(SizeFit {
        diameter_m,
        count: stresses_pa.len(),
        modulus_m: m,
        sigma0_pa: ln_sigma0.exp(),
        r_squared: plot_r_squared(&points, m, ln_sigma0),
    })
}

/// Groups `(diameter m, stress Pa)` samples into size classes, by increasing diameter: sorted
/// by diameter, a class starts at its smallest diameter `d₁` and takes every following diameter
/// up to `d₁ (1 + rel_tol)` (so all diameters of a class are within `rel_tol` of each other,
/// and a smooth spread of sizes is not chained into one class). Returns each class's geometric
/// mean diameter (m) and its stresses (Pa, in input order).
///
/// Errors: a diameter that is not finite and positive, or `rel_tol` negative or not finite.
pub fn group_size_classes(
    samples: &[(f64, f64)],
    rel_tol: f64,
) -> Result<Vec<(f64, Vec<f64>)>, String> {
    if !(rel_tol.is_finite() && rel_tol >= 0.0) {
        return Err(format!(
            "relative tolerance {rel_tol}: must be finite and >= 0"
        ));
    }
    if let Some((k, (d, _))) = samples
        .iter()
        .enumerate()
        .find(|(_, (d, _))| !(d.is_finite() && *d > 0.0))
    {
        return Err(format!(
            "sample {k}: diameter {d} m, must be finite and > 0"
        ));
    }
    let mut order: Vec<usize> = (0..samples.len()).collect();
    // Stable sort keeps input order within equal diameters.
    order.sort_by(|&a, &b| samples[a].0.total_cmp(&samples[b].0));
    // Each class keeps (anchor diameter, Σ ln(d/anchor), stresses): logs relative to the anchor
    // make a class of equal diameters report that diameter exactly.
    let mut classes: Vec<(f64, f64, Vec<f64>)> = Vec::new();
    for &k in &order {
        let (d, s) = samples[k];
        match classes.last_mut() {
            Some((anchor, sum_ln, stresses)) if d <= *anchor * (1.0 + rel_tol) => {
                *sum_ln += (d / *anchor).ln();
                stresses.push(s);
            }
            _ => classes.push((d, 0.0, vec![s])),
        }
    }
    let classes = classes
        .into_iter()
        .map(|(anchor, sum_ln, stresses)| {
            (anchor * (sum_ln / stresses.len() as f64).exp(), stresses)
        })
        .collect();
    Ok(classes)
}

/// Fits Weibull strength with size effect to `(diameter m, stress Pa)` samples, fitting each
/// size class by maximum likelihood ([`fit_size_class_mle`]): it uses the stresses themselves
/// rather than plotting positions, scatters less than the regression at equal `n` and has a
/// small, known bias. Classes are formed by [`group_size_classes`] with `rel_tol` (e.g. 0.02);
/// see [`fit_weibull_with`] for the rest.
pub fn fit_weibull(
    samples: &[(f64, f64)],
    d_ref_m: f64,
    rel_tol: f64,
) -> Result<WeibullFit, String> {
    fit_weibull_with(samples, d_ref_m, rel_tol, FitMethod::MaximumLikelihood)
}

/// Fits Weibull strength with size effect to `(diameter m, stress Pa)` samples, each size class
/// (grouped by [`group_size_classes`] with relative tolerance `rel_tol`) by `method`. Then:
/// - the size exponent `b` is minus the slope of the unweighted least-squares line of `ln σ₀`
///   on `ln d` over the classes, and `σ_ref` is that line at `d_ref_m` (m);
/// - the pooled modulus is the count-weighted mean of the class moduli: the variance of a
///   class's estimate goes as `m²/n`, so weighting by `n` is close to inverse-variance
///   weighting, and unlike a joint fit it needs no assumption on how `σ₀` varies with size.
///
/// With a single class there is no size law: the fit is returned with `size_exponent_b = NaN`,
/// `σ_ref` the class's `σ₀` and `d_ref_m` the class diameter (where that `σ₀` applies).
///
/// Errors: no samples, `d_ref_m` not finite and positive, a bad `rel_tol` or diameter, or any
/// class the class fit rejects (fewer than [`MIN_SAMPLES`] grains, bad or all-equal stresses).
pub fn fit_weibull_with(
    samples: &[(f64, f64)],
    d_ref_m: f64,
    rel_tol: f64,
    method: FitMethod,
) -> Result<WeibullFit, String> {
    if samples.is_empty() {
        return Err("no samples to fit".into());
    }
    if !(d_ref_m.is_finite() && d_ref_m > 0.0) {
        return Err(format!(
            "reference diameter {d_ref_m} m: must be finite and > 0"
        ));
    }
    let sizes = group_size_classes(samples, rel_tol)?
        .iter()
        .map(|(d, stresses)| match method {
            FitMethod::MaximumLikelihood => fit_size_class_mle(*d, stresses),
            FitMethod::MedianRankRegression => fit_size_class(*d, stresses),
        })
        .collect::<Result<Vec<_>, _>>()?;
    let total: usize = sizes.iter().map(|s| s.count).sum();
    let modulus_m = sizes
        .iter()
        .map(|s| s.count as f64 * s.modulus_m)
        .sum::<f64>()
        / total as f64;
    if let [only] = sizes.as_slice() {
        let (sigma_ref_pa, d_ref_m) = (only.sigma0_pa, only.diameter_m);
        return Ok(WeibullFit {
            sizes,
            modulus_m,
            size_exponent_b: f64::NAN,
            sigma_ref_pa,
            d_ref_m,
        });
    }
    let k = sizes.len() as f64;
    let mean_x = sizes.iter().map(|s| s.diameter_m.ln()).sum::<f64>() / k;
    let mean_y = sizes.iter().map(|s| s.sigma0_pa.ln()).sum::<f64>() / k;
    let (sxx, sxy) = sizes.iter().fold((0.0, 0.0), |(sxx, sxy), s| {
        let dx = s.diameter_m.ln() - mean_x;
        (sxx + dx * dx, sxy + dx * (s.sigma0_pa.ln() - mean_y))
    });
    let slope = sxy / sxx;
    Ok(WeibullFit {
        sizes,
        modulus_m,
        size_exponent_b: -slope,
        sigma_ref_pa: (mean_y + slope * (d_ref_m.ln() - mean_x)).exp(),
        d_ref_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::distr::Open01;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    // SCIENCE.md §3 typical silica sand, and the sizes of §7 item 7.
    const M: f64 = 3.3;
    const SIGMA_REF: f64 = 37.5e6;
    const D_REF: f64 = 2e-3;
    const SIZES: [f64; 3] = [1e-3, 2e-3, 4e-3];
    const PER_SIZE: usize = 300;

    fn b_input() -> f64 {
        3.0 / M
    }

    fn sigma0(d: f64) -> f64 {
        SIGMA_REF * (d / D_REF).powf(-b_input())
    }

    /// Inverse transform `σ = σ₀ (−ln U)^{1/m}`, `U` in (0, 1) so no stress is 0 or infinite.
    fn draw(rng: &mut ChaCha8Rng, d: f64) -> f64 {
        let u: f64 = rng.sample(Open01);
        sigma0(d) * (-u.ln()).powf(1.0 / M)
    }

    fn samples(seed: u64) -> Vec<(f64, f64)> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        SIZES
            .iter()
            .flat_map(|&d| (0..PER_SIZE).map(move |_| d))
            .map(|d| (d, draw(&mut rng, d)))
            .collect()
    }

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    /// Stresses at exactly the median-rank quantiles, in scrambled order: they lie on the line.
    fn on_line(m: f64, s0: f64, n: usize) -> Vec<f64> {
        let mut v: Vec<f64> = (1..=n)
            .map(|i| s0 * (-median_rank_survival(i, n).ln()).powf(1.0 / m))
            .collect();
        v.reverse();
        v.swap(0, n / 2);
        v
    }

    #[test]
    fn regression_is_exact_on_a_weibull_line() {
        // n = 3: S = 2.7/3.4, 1.7/3.4, 0.7/3.4, so ln(−ln S) and hence σ_i are known by hand.
        let fit = fit_size_class(1e-3, &on_line(2.0, 1e6, 3)).unwrap();
        assert!(rel(fit.modulus_m, 2.0) < 1e-12, "{fit:?}");
        assert!(rel(fit.sigma0_pa, 1e6) < 1e-12, "{fit:?}");
        assert!((fit.r_squared - 1.0).abs() < 1e-12);
        assert_eq!(fit.count, 3);
        let fit = fit_size_class(1e-3, &on_line(7.5, 3e8, 20)).unwrap();
        assert!(rel(fit.modulus_m, 7.5) < 1e-12, "{fit:?}");
        assert!(rel(fit.sigma0_pa, 3e8) < 1e-12, "{fit:?}");
    }

    #[test]
    fn plot_points_follow_median_ranks() {
        let p = weibull_plot_points(&[3.0, 1.0, f64::NAN, 2.0, -1.0]);
        assert_eq!(p.len(), 3);
        let n = 3.0;
        for (k, (x, y)) in p.iter().enumerate() {
            let i = k as f64 + 1.0;
            assert_eq!(*x, (i).ln());
            let s: f64 = 1.0 - (i - 0.3) / (n + 0.4);
            assert!((y - (-s.ln()).ln()).abs() < 1e-15);
        }
        assert!(weibull_plot_points(&[]).is_empty());
    }

    #[test]
    fn mle_solves_the_likelihood_equation_and_scales() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let s: Vec<f64> = (0..50).map(|_| draw(&mut rng, 2e-3)).collect();
        let fit = fit_size_class_mle(2e-3, &s).unwrap();
        let (m, n) = (fit.modulus_m, s.len() as f64);
        let sm: f64 = s.iter().map(|x| x.powf(m)).sum();
        let sml: f64 = s.iter().map(|x| x.powf(m) * x.ln()).sum();
        let ml: f64 = s.iter().map(|x| x.ln()).sum::<f64>() / n;
        assert!((sml / sm - 1.0 / m - ml).abs() < 1e-12, "{fit:?}");
        assert!(rel(fit.sigma0_pa, (sm / n).powf(1.0 / m)) < 1e-12);
        // Log-likelihood of the two-parameter Weibull is lower on either side of the optimum.
        let loglik = |m: f64, s0: f64| -> f64 {
            s.iter()
                .map(|x| (m / s0).ln() + (m - 1.0) * (x / s0).ln() - (x / s0).powf(m))
                .sum()
        };
        let best = loglik(m, fit.sigma0_pa);
        for (dm, ds) in [(1.01, 1.0), (0.99, 1.0), (1.0, 1.01), (1.0, 0.99)] {
            assert!(loglik(m * dm, fit.sigma0_pa * ds) < best);
        }
        // Units do not matter: MPa and Pa give the same modulus and proportional σ₀.
        let mpa: Vec<f64> = s.iter().map(|x| x * 1e-6).collect();
        let fit_mpa = fit_size_class_mle(2e-3, &mpa).unwrap();
        assert!(rel(fit_mpa.modulus_m, m) < 1e-10);
        assert!(rel(fit_mpa.sigma0_pa * 1e6, fit.sigma0_pa) < 1e-10);
        // A large modulus would overflow σ^m in Pa; the centred form copes.
        let stiff = fit_size_class_mle(2e-3, &on_line(80.0, 5e8, 30)).unwrap();
        assert!(rel(stiff.modulus_m, 80.0) < 0.1, "{stiff:?}");
    }

    #[test]
    fn exact_size_law_is_recovered_by_both_methods() {
        // Each class is the same standardized sample times σ₀(d), so either fit scales σ₀ by a
        // common factor and b comes out exact; the regression also gets σ_ref and m exactly.
        let samples: Vec<(f64, f64)> = SIZES
            .iter()
            .flat_map(|&d| on_line(M, sigma0(d), 10).into_iter().map(move |s| (d, s)))
            .collect();
        let reg = fit_weibull_with(&samples, D_REF, 0.02, FitMethod::MedianRankRegression).unwrap();
        assert!(rel(reg.modulus_m, M) < 1e-12, "{reg:?}");
        assert!(rel(reg.size_exponent_b, b_input()) < 1e-12, "{reg:?}");
        assert!(rel(reg.sigma_ref_pa, SIGMA_REF) < 1e-12, "{reg:?}");
        assert_eq!(reg.d_ref_m, D_REF);
        let mle = fit_weibull(&samples, D_REF, 0.02).unwrap();
        assert!(rel(mle.size_exponent_b, b_input()) < 1e-10, "{mle:?}");
        assert_eq!(mle.sizes.len(), 3);
        for (fit, d) in mle.sizes.iter().zip(SIZES) {
            assert!(rel(fit.diameter_m, d) < 1e-15);
            assert!(rel(fit.modulus_m, mle.modulus_m) < 1e-10);
        }
    }

    #[test]
    fn recovers_m_and_b_from_three_sizes() {
        // §7 item 7: m within 10 %, b within 15 %. Measured at seed 1: MLE m 3.423 (+3.7 %),
        // b 0.898 (−1.2 %), σ_ref +0.5 %; regression m 3.275 (−0.8 %), b 0.897 (−1.4 %),
        // σ_ref +1.0 %. Class moduli of the two methods differ by 4 to 6 %.
        let samples = samples(1);
        let mle = fit_weibull(&samples, D_REF, 0.02).unwrap();
        let reg = fit_weibull_with(&samples, D_REF, 0.02, FitMethod::MedianRankRegression).unwrap();
        for fit in [&mle, &reg] {
            assert_eq!(fit.sizes.len(), 3);
            assert!(fit.sizes.iter().all(|s| s.count == PER_SIZE));
            assert!(rel(fit.modulus_m, M) < 0.10, "{fit:?}");
            assert!(rel(fit.size_exponent_b, b_input()) < 0.15, "{fit:?}");
            assert!(rel(fit.sigma_ref_pa, SIGMA_REF) < 0.05, "{fit:?}");
            assert!(fit.sizes.iter().all(|s| s.r_squared > 0.95), "{fit:?}");
        }
        // Same data, so the methods agree to about their own scatter (≈ 4.5 % per class).
        assert!(rel(reg.modulus_m, mle.modulus_m) < 0.10);
        assert!(rel(reg.size_exponent_b, mle.size_exponent_b) < 0.05);
        for (a, b) in mle.sizes.iter().zip(&reg.sizes) {
            assert!(rel(a.modulus_m, b.modulus_m) < 0.10, "{a:?} {b:?}");
            assert!(rel(a.sigma0_pa, b.sigma0_pa) < 0.02, "{a:?} {b:?}");
            // The regression minimizes the plot residuals, so its r² is the larger.
            assert!(b.r_squared >= a.r_squared);
        }
    }

    #[test]
    fn mle_bias_is_small_at_n_300() {
        // 20 seeds × 3 sizes = 60 class fits of n = 300. Measured: mean MLE m 3.338 (+1.2 %,
        // standard error 0.6 %; asymptotic theory ≈ +0.5 %), scatter of one fit 0.140 (4.2 %,
        // theory √(0.608/n) = 4.5 %); regression mean m 3.261 (−1.2 %), scatter 0.204 (6.2 %).
        // Mean b (MLE) 0.905 against 0.909 (−0.5 %). Worst seed: pooled m off by 6.8 %, b by
        // 4.0 %, so the §7 tolerances hold at every seed, not only at one.
        let seeds = 20;
        let (mut mle_m, mut reg_m, mut b_sum) = (Vec::new(), Vec::new(), 0.0);
        for seed in 100..100 + seeds {
            let samples = samples(seed);
            let mle = fit_weibull(&samples, D_REF, 0.02).unwrap();
            let reg =
                fit_weibull_with(&samples, D_REF, 0.02, FitMethod::MedianRankRegression).unwrap();
            assert!(rel(mle.modulus_m, M) < 0.10, "seed {seed}: {mle:?}");
            assert!(
                rel(mle.size_exponent_b, b_input()) < 0.15,
                "seed {seed}: {mle:?}"
            );
            mle_m.extend(mle.sizes.iter().map(|s| s.modulus_m));
            reg_m.extend(reg.sizes.iter().map(|s| s.modulus_m));
            b_sum += mle.size_exponent_b;
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let sd = |v: &[f64]| {
            let m = mean(v);
            (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
        };
        assert!(rel(mean(&mle_m), M) < 0.05, "mean MLE m {}", mean(&mle_m));
        assert!(
            rel(mean(&reg_m), M) < 0.05,
            "mean regression m {}",
            mean(&reg_m)
        );
        assert!(
            rel(b_sum / seeds as f64, b_input()) < 0.05,
            "mean b {b_sum}"
        );
        // Why MLE is the default: it scatters less.
        assert!(sd(&mle_m) < sd(&reg_m), "{} {}", sd(&mle_m), sd(&reg_m));
    }

    #[test]
    fn forces_convert_to_characteristic_stress() {
        // A 2 mm grain failing at 150 N carries σ = F/d² = 37.5 MPa.
        assert!(rel(characteristic_stress(150.0, 2e-3), 37.5e6) < 1e-15);
    }

    #[test]
    fn classes_group_within_the_tolerance() {
        let s = [1e6, 2e6, 3e6];
        let mut samples: Vec<(f64, f64)> = Vec::new();
        // 1.00, 1.01, 1.015 mm join (all within 2 % of 1 mm); 1.03 mm starts a new class, and
        // 1.045 mm joins it although a chain 1.00 → 1.015 → 1.03 → 1.045 would have merged all.
        for (d, sig) in [(1.0e-3, s[0]), (1.01e-3, s[1]), (1.015e-3, s[2])] {
            samples.push((d, sig));
        }
        for (d, sig) in [(1.03e-3, s[0]), (1.045e-3, s[1]), (1.04e-3, s[2])] {
            samples.push((d, sig));
        }
        let classes = group_size_classes(&samples, 0.02).unwrap();
        assert_eq!(classes.len(), 2);
        let geo = (1.0e-3f64 * 1.01e-3 * 1.015e-3).powf(1.0 / 3.0);
        assert!(rel(classes[0].0, geo) < 1e-14);
        assert_eq!(classes[0].1, s.to_vec());
        assert_eq!(classes[1].1, vec![s[0], s[2], s[1]]);
        assert_eq!(group_size_classes(&samples, 0.0).unwrap().len(), 6);
        assert!(group_size_classes(&[], 0.02).unwrap().is_empty());
    }

    #[test]
    fn single_size_gives_nan_exponent() {
        let samples: Vec<(f64, f64)> = on_line(M, 5e7, 10)
            .into_iter()
            .map(|s| (1.5e-3, s))
            .collect();
        for method in [
            FitMethod::MaximumLikelihood,
            FitMethod::MedianRankRegression,
        ] {
            let fit = fit_weibull_with(&samples, D_REF, 0.02, method).unwrap();
            assert!(fit.size_exponent_b.is_nan());
            assert_eq!(fit.d_ref_m, 1.5e-3);
            assert_eq!(fit.sigma_ref_pa, fit.sizes[0].sigma0_pa);
            assert!(rel(fit.modulus_m, fit.sizes[0].modulus_m) < 1e-14);
        }
    }

    #[test]
    fn bad_input_is_rejected() {
        let ok = [1e6, 2e6, 3e6];
        for fit in [fit_size_class, fit_size_class_mle] {
            assert!(fit(1e-3, &ok).is_ok());
            assert!(fit(1e-3, &ok[..2]).unwrap_err().contains("at least 3"));
            assert!(fit(1e-3, &[1e6, 0.0, 3e6]).is_err());
            assert!(fit(1e-3, &[1e6, -2e6, 3e6]).is_err());
            assert!(fit(1e-3, &[1e6, f64::NAN, 3e6]).is_err());
            assert!(fit(1e-3, &[1e6, f64::INFINITY, 3e6]).is_err());
            assert!(fit(1e-3, &[2e6; 4]).unwrap_err().contains("undefined"));
            assert!(fit(0.0, &ok).is_err());
            assert!(fit(f64::NAN, &ok).is_err());
        }
        let samples: Vec<(f64, f64)> = ok.iter().map(|&s| (1e-3, s)).collect();
        assert!(fit_weibull(&[], D_REF, 0.02).is_err());
        assert!(fit_weibull(&samples, 0.0, 0.02).is_err());
        assert!(fit_weibull(&samples, D_REF, -0.1).is_err());
        assert!(fit_weibull(&samples, D_REF, f64::NAN).is_err());
        assert!(fit_weibull(&[(-1e-3, 1e6), (1e-3, 1e6)], D_REF, 0.02).is_err());
        // A second size with only two grains is an error, not silently dropped.
        let mut short = samples.clone();
        short.extend([(2e-3, 1e6), (2e-3, 2e6)]);
        assert!(
            fit_weibull(&short, D_REF, 0.02)
                .unwrap_err()
                .contains("at least 3")
        );
    }
}
