//! Distribution summaries: quantiles and the parametric fits of `p(f | I_d)` (SCIENCE.md §2).

/// The `q`-quantile (0..1) of sorted data, linear between order statistics; NaN when empty.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let x = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (i, t) = (x.floor() as usize, x.fract());
    if i + 1 < sorted.len() {
        sorted[i] * (1.0 - t) + sorted[i + 1] * t
    } else {
        sorted[i]
    }
}

/// A fitted distribution of positive values.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Fit {
    /// Gamma with shape and scale (method of moments).
    Gamma {
        /// Shape `k`.
        shape: f64,
        /// Scale `θ`.
        scale: f64,
    },
    /// Log-normal with the mean and standard deviation of `ln x`.
    LogNormal {
        /// Mean of `ln x`.
        mu: f64,
        /// Standard deviation of `ln x`.
        sigma: f64,
    },
}

impl Fit {
    /// Name and the two parameters, as `particle_stats.csv` writes them.
    pub fn columns(&self) -> (&'static str, f64, f64) {
        match *self {
            Fit::Gamma { shape, scale } => ("gamma", shape, scale),
            Fit::LogNormal { mu, sigma } => ("lognormal", mu, sigma),
        }
    }

    /// Log-likelihood of positive data.
    pub fn log_likelihood(&self, x: &[f64]) -> f64 {
        match *self {
            Fit::Gamma { shape, scale } => x
                .iter()
                .map(|&v| {
                    (shape - 1.0) * v.ln() - v / scale - shape * scale.ln() - libm::lgamma(shape)
                })
                .sum(),
            Fit::LogNormal { mu, sigma } => x
                .iter()
                .map(|&v| {
                    let z = (v.ln() - mu) / sigma;
                    -0.5 * z * z - v.ln() - sigma.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()
                })
                .sum(),
        }
    }
}

/// Fits a gamma (moments) and a log-normal (moments of `ln x`) to the positive values of `x`
/// and returns the one with the larger likelihood; `None` with fewer than 2 distinct positive values.
pub fn best_fit(x: &[f64]) -> Option<Fit> {
    let v: Vec<f64> = x
        .iter()
        .copied()
        .filter(|&a| a > 0.0 && a.is_finite())
        .collect();
    if v.len() < 2 {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (n - 1.0);
    let lm = v.iter().map(|a| a.ln()).sum::<f64>() / n;
    let ls = (v.iter().map(|a| (a.ln() - lm).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    if var <= 0.0 || ls <= 0.0 {
        return None;
    }
    let gamma = Fit::Gamma {
        shape: mean * mean / var,
        scale: var / mean,
    };
    let logn = Fit::LogNormal { mu: lm, sigma: ls };
    Some(if gamma.log_likelihood(&v) >= logn.log_likelihood(&v) {
        gamma
    } else {
        logn
    })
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Gamma, LogNormal};

    #[test]
    fn quantiles() {
        let x = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(quantile(&x, 0.5), 3.0);
        assert_eq!(quantile(&x, 0.25), 2.0);
        assert!((quantile(&x, 0.1) - 1.4).abs() < 1e-12);
    }

    #[test]
    fn picks_the_generating_family() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let g: Vec<f64> = (0..3000)
            .map(|_| Gamma::new(3.0, 0.5).unwrap().sample(&mut rng))
            .collect();
        match best_fit(&g).unwrap() {
            Fit::Gamma { shape, scale } => {
                assert!((shape - 3.0).abs() < 0.3 && (scale - 0.5).abs() < 0.05)
            }
            other => panic!("{other:?}"),
        }
        let l: Vec<f64> = (0..3000)
            .map(|_| LogNormal::new(0.2, 0.8).unwrap().sample(&mut rng))
            .collect();
        match best_fit(&l).unwrap() {
            Fit::LogNormal { mu, sigma } => {
                assert!((mu - 0.2).abs() < 0.05 && (sigma - 0.8).abs() < 0.05)
            }
            other => panic!("{other:?}"),
        }
    }
}
