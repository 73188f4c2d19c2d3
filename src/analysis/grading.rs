//! Grading curves: mass percent passing against sieve size, and drawing grain diameters from one.

use rand::{Rng, RngExt};

/// A grading curve, interpolated linearly in `log d`.
#[derive(Clone, Debug, PartialEq)]
pub struct GradingCurve {
    /// Sieve sizes, m, strictly increasing.
    pub sieve_m: Vec<f64>,
    /// Mass percent passing, non-decreasing, 0 at the first sieve and 100 at the last.
    pub percent_passing: Vec<f64>,
}

impl GradingCurve {
    /// Checks and builds a curve. Leading zeros and trailing hundreds are allowed.
    pub fn new(sieve_m: Vec<f64>, percent_passing: Vec<f64>) -> Result<Self, String> {
        if sieve_m.len() != percent_passing.len() || sieve_m.len() < 2 {
            return Err(format!(
                "{} sieves and {} percentages: need the same number, at least 2",
                sieve_m.len(),
                percent_passing.len()
            ));
        }
        for k in 0..sieve_m.len() {
            if !(sieve_m[k] > 0.0 && sieve_m[k].is_finite()) {
                return Err(format!("sieve {k} is {}: sizes must be > 0", sieve_m[k]));
            }
            if !(0.0..=100.0).contains(&percent_passing[k]) {
                return Err(format!(
                    "percent passing {k} is {}: must be in 0..100",
                    percent_passing[k]
                ));
            }
            if k > 0 && sieve_m[k] <= sieve_m[k - 1] {
                return Err(format!(
                    "sieve {k} ({}) is not larger than sieve {} ({})",
                    sieve_m[k],
                    k - 1,
                    sieve_m[k - 1]
                ));
            }
            if k > 0 && percent_passing[k] < percent_passing[k - 1] {
                return Err(format!(
                    "percent passing falls from {} to {} at sieve {k}",
                    percent_passing[k - 1],
                    percent_passing[k]
                ));
            }
        }
        if percent_passing[0] > 0.0 || *percent_passing.last().unwrap_or(&0.0) < 100.0 {
            return Err("the curve must start at 0 % and end at 100 % passing".into());
        }
        Ok(GradingCurve {
            sieve_m,
            percent_passing,
        })
    }

    /// A uniform-by-mass grading between `d_min` and `d_max` (m); a single size when equal.
    pub fn uniform(d_min: f64, d_max: f64) -> Self {
        let hi = if d_max > d_min {
            d_max
        } else {
            d_min * (1.0 + 1e-9)
        };
        GradingCurve {
            sieve_m: vec![d_min, hi],
            percent_passing: vec![0.0, 100.0],
        }
    }

    /// Percent passing at size `d` (m).
    pub fn passing(&self, d: f64) -> f64 {
        let s = &self.sieve_m;
        if d <= s[0] {
            return 0.0;
        }
        if d >= s[s.len() - 1] {
            return 100.0;
        }
        let k = s.partition_point(|&x| x <= d);
        let t = (d / s[k - 1]).ln() / (s[k] / s[k - 1]).ln();
        self.percent_passing[k - 1] + t * (self.percent_passing[k] - self.percent_passing[k - 1])
    }

    /// Size (m) at which `p` percent passes (`d₅₀` for 50).
    pub fn size_at(&self, p: f64) -> f64 {
        let pp = &self.percent_passing;
        let k = pp.partition_point(|&x| x < p).clamp(1, pp.len() - 1);
        let (p0, p1) = (pp[k - 1], pp[k]);
        let t = if p1 > p0 {
            ((p - p0) / (p1 - p0)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (self.sieve_m[k - 1].ln() + t * (self.sieve_m[k] / self.sieve_m[k - 1]).ln()).exp()
    }

    /// Draws `n` diameters (m) whose mass distribution follows the curve: within each size
    /// interval the number density is the mass fraction over `d³`, so the drawn sample has the
    /// curve's grading by mass (up to sampling noise). Deterministic for a given `rng`.
    pub fn sample_diameters<R: Rng + ?Sized>(&self, n: usize, rng: &mut R) -> Vec<f64> {
        // Fine log grid: number weight of each cell = mass fraction / d_mid³.
        const CELLS: usize = 400;
        let (lo, hi) = (
            self.sieve_m[0].ln(),
            self.sieve_m[self.sieve_m.len() - 1].ln(),
        );
        let edges: Vec<f64> = (0..=CELLS)
            .map(|k| (lo + (hi - lo) * k as f64 / CELLS as f64).exp())
            .collect();
        let mut cdf = vec![0.0; CELLS + 1];
        for k in 0..CELLS {
            let dm = (edges[k] * edges[k + 1]).sqrt();
            let w = (self.passing(edges[k + 1]) - self.passing(edges[k])).max(0.0) / dm.powi(3);
            cdf[k + 1] = cdf[k] + w;
        }
        let total = cdf[CELLS];
        (0..n)
            .map(|_| {
                let u: f64 = rng.random::<f64>() * total;
                let k = cdf.partition_point(|&c| c <= u).clamp(1, CELLS) - 1;
                let span = cdf[k + 1] - cdf[k];
                let t = if span > 0.0 { (u - cdf[k]) / span } else { 0.5 };
                (edges[k].ln() + t * (edges[k + 1] / edges[k]).ln()).exp()
            })
            .collect()
    }
}

/// Mass percent passing of a set of spheres at each sieve in `sieves` (m).
pub fn passing_of_spheres(diameters: &[f64], sieves: &[f64]) -> Vec<f64> {
    let mut d: Vec<f64> = diameters.to_vec();
    d.sort_by(f64::total_cmp);
    let m: Vec<f64> = d.iter().map(|x| x * x * x).collect();
    let mut cum = vec![0.0; d.len() + 1];
    for k in 0..d.len() {
        cum[k + 1] = cum[k] + m[k];
    }
    let total = cum[d.len()];
    // Exactly 0 and 100 at the ends (the ratio of a sum to itself is 1 to the bit).
    sieves
        .iter()
        .map(|&s| 100.0 * (cum[d.partition_point(|&x| x < s)] / total.max(f64::MIN_POSITIVE)))
        .collect()
}

/// Mass-median diameter of a set of spheres, m.
pub fn d50_of_spheres(diameters: &[f64]) -> f64 {
    let mut d: Vec<f64> = diameters.to_vec();
    d.sort_by(f64::total_cmp);
    let total: f64 = d.iter().map(|x| x * x * x).sum();
    let mut acc = 0.0;
    for &x in &d {
        acc += x * x * x;
        if acc >= 0.5 * total {
            return x;
        }
    }
    d.last().copied().unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn interpolation_in_log_size() {
        let g = GradingCurve::new(vec![1e-4, 1e-3], vec![0.0, 100.0]).unwrap();
        assert!((g.passing(10f64.powf(-3.5)) - 50.0).abs() < 1e-9);
        assert!((g.size_at(50.0) - 10f64.powf(-3.5)).abs() < 1e-15);
    }

    #[test]
    fn sampled_diameters_reproduce_the_mass_grading() {
        let g = GradingCurve::new(vec![1e-4, 3e-4, 1e-3], vec![0.0, 30.0, 100.0]).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let d = g.sample_diameters(40_000, &mut rng);
        let p = passing_of_spheres(&d, &[3e-4, 5e-4]);
        assert!((p[0] - 30.0).abs() < 1.5, "{p:?}");
        assert!((p[1] - g.passing(5e-4)).abs() < 1.5, "{p:?}");
    }

    #[test]
    fn rejects_bad_curves() {
        assert!(GradingCurve::new(vec![1e-3, 1e-4], vec![0.0, 100.0]).is_err());
        assert!(GradingCurve::new(vec![1e-4, 1e-3], vec![0.0, 90.0]).is_err());
        assert!(GradingCurve::new(vec![1e-4, 2e-4, 1e-3], vec![0.0, 60.0, 50.0]).is_err());
    }
}
