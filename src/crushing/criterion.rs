//! Crushing criteria (SCIENCE.md §4): who crushes at a check. Pure functions of the grains'
//! stresses, their memory and the random streams keyed by (seed, grain id, check number).

use super::strength::WeibullStrength;
use crate::math::stream;
use rand::RngExt;
use rayon::prelude::*;

/// Which criterion decides.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Criterion {
    /// The live `p(f | I_d)` per diameter-index bin combined with Weibull survival.
    JointProbability,
    /// A strength drawn at birth; crush when `σ_t ≥ σ_s`.
    WeibullStrength,
    /// Uncrushable.
    None,
}

/// One eligible grain (at least one force-carrying contact, breakable) at a check.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CheckedGrain {
    /// Stable id.
    pub id: u64,
    /// Diameter, m.
    pub diameter: f64,
    /// Characteristic tensile stress now, Pa.
    pub sigma_t: f64,
    /// `σ_t / σ_v`.
    pub f: f64,
    /// Diameter-index bin.
    pub bin: usize,
    /// Largest `σ_v` at which it was checked before, Pa (0 for a newborn).
    pub sigma_prev: f64,
    /// Largest `σ_t` it had at earlier checks, Pa (0 for a newborn).
    pub sigma_t_max: f64,
    /// Strength drawn at birth, Pa (`weibull-strength`).
    pub strength: f64,
}

/// Per-bin bookkeeping of one check.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BinOutcome {
    /// Eligible grains.
    pub count: usize,
    /// `Σ h_i`.
    pub hazard_sum: f64,
    /// `Σ w_i`.
    pub weight_sum: f64,
    /// Expected count carried in from earlier checks.
    pub carried_in: f64,
    /// `Σ π_i`: the expected count drawn now.
    pub drawn: f64,
    /// Carried to the next check: `H_k − Σ π_i`.
    pub carried_out: f64,
}

/// The decision of one check.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CheckOutcome {
    /// Whether each grain (same order as the input) crushes.
    pub crush: Vec<bool>,
    /// Each grain's hazard `h_i` (joint-probability; also computed as a diagnostic otherwise).
    pub hazard: Vec<f64>,
    /// Each grain's own conditional failure probability `w_i`.
    pub weight: Vec<f64>,
    /// Each grain's crushing probability `π_i` (1 or 0 for `weibull-strength`).
    pub probability: Vec<f64>,
    /// Order in which crushing grains are taken when a cap applies (smaller first).
    pub priority: Vec<f64>,
    /// Per bin.
    pub bins: Vec<BinOutcome>,
}

/// At most this many points stand for a bin's `p(f)` in the hazard integral (its quantiles):
/// the integral then costs O(N) per check instead of O(N²), with an error far below the
/// sampling noise of the distribution itself.
pub const MAX_DISTRIBUTION_POINTS: usize = 256;

/// Stream purpose of the crushing draws; the check number is added.
const DRAW_PURPOSE: u64 = 0xC0_0000_0000;

/// The `f` values that stand for `p(f | k)` of every bin: the bin's own grains, or when it has
/// fewer than `min_count`, its own pooled with the nearest bins (alternately the next smaller and
/// the next larger, nearest first) until the pool holds `min_count`; at most
/// [`MAX_DISTRIBUTION_POINTS`] quantiles of it.
pub fn bin_distributions(
    grains: &[CheckedGrain],
    n_bins: usize,
    min_count: usize,
) -> Vec<Vec<f64>> {
    let mut by_bin: Vec<Vec<f64>> = vec![Vec::new(); n_bins];
    for g in grains {
        by_bin[g.bin].push(g.f);
    }
    (0..n_bins)
        .map(|k| {
            let mut pool = by_bin[k].clone();
            let mut step = 1;
            while pool.len() < min_count && step < n_bins {
                if k >= step {
                    pool.extend_from_slice(&by_bin[k - step]);
                }
                if k + step < n_bins {
                    pool.extend_from_slice(&by_bin[k + step]);
                }
                step += 1;
            }
            pool.sort_by(f64::total_cmp);
            if pool.len() > MAX_DISTRIBUTION_POINTS {
                let n = pool.len();
                pool = (0..MAX_DISTRIBUTION_POINTS)
                    .map(|q| {
                        pool[((q as f64 + 0.5) * n as f64 / MAX_DISTRIBUTION_POINTS as f64)
                            as usize]
                    })
                    .collect();
            }
            pool
        })
        .collect()
}

/// How the hazard between two checks is integrated over `σ_v` (Pa).
///
/// SCIENCE.md §4's `h = ∫ p(f) [1 − S(f σ_v)/S(f σ_prev)] df` treats each grain's `f` as
/// persistent from `σ_prev` to `σ_v`. It is not in an oedometer (ΣH/ΣW ≈ 0.3 in
/// `docs/check_interval_study.md`), and because `1 − e^{−x}` is concave the sum of the hazards
/// over several short intervals is larger than the hazard over their union: the expected count
/// then depends on how often crushing is checked. With a grid, `f` persists within one level of a
/// fixed logarithmic stress grid (levels `10^{j/n}` Pa) and is redrawn from `p(f)` at each level,
/// so the survival `G(σ)` is one function and `h = 1 − G(σ_v)/G(σ_prev)` composes exactly over
/// any sequence of checks. Between two consecutive levels it is the formula of SCIENCE.md §4.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HazardGrid {
    /// Levels per decade of `σ_v`; 0 = no grid (the single-interval formula).
    pub levels_per_decade: f64,
}

/// Below this `max f^m (σ/σ₀)^m` the exponentials are linear to 1e-12 and `ln G` is summed in
/// closed form, which spares the levels far below the grains' strength.
const LINEAR_BELOW: f64 = 1e-6;

/// A bin's `p(f)` as the values of `f^m` that stand for it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PowerDistribution {
    /// `f^m` of each point.
    pub fm: Vec<f64>,
    /// Their mean.
    pub mean: f64,
    /// Their largest.
    pub max: f64,
}

impl PowerDistribution {
    /// From the `f` values of a bin and the Weibull modulus `m`.
    pub fn new(f: &[f64], m: f64) -> Self {
        let fm: Vec<f64> = f.iter().map(|x| x.max(0.0).powf(m)).collect();
        let mean = fm.iter().sum::<f64>() / fm.len().max(1) as f64;
        let max = fm.iter().copied().fold(0.0, f64::max);
        PowerDistribution { fm, mean, max }
    }

    /// `ln mean_f exp(−f^m x)`, without underflow (log-sum-exp about the smallest term).
    fn ln_mean_exp(&self, x: f64) -> f64 {
        let lo = self.fm.iter().copied().fold(f64::INFINITY, f64::min);
        let s: f64 = self.fm.iter().map(|&a| (-(a - lo) * x).exp()).sum();
        -lo * x + (s / self.fm.len() as f64).ln()
    }
}

impl HazardGrid {
    /// Hazard of a grain of diameter `d` (m) that survived `sigma_prev` and now sees `sigma_v`
    /// (Pa): 0 when `sigma_v <= sigma_prev`.
    pub fn hazard(
        &self,
        dist: &PowerDistribution,
        strength: &WeibullStrength,
        d: f64,
        sigma_v: f64,
        sigma_prev: f64,
    ) -> f64 {
        if sigma_v <= sigma_prev || dist.fm.is_empty() {
            return 0.0;
        }
        let (s0, m) = (strength.sigma0(d), strength.modulus);
        let u = |s: f64| (s.max(0.0) / s0).powf(m);
        if self.levels_per_decade <= 0.0 {
            let (a, b) = (u(sigma_prev), u(sigma_v));
            return dist
                .fm
                .iter()
                .map(|&fm| -(-(fm * (b - a))).exp_m1())
                .sum::<f64>()
                / dist.fm.len() as f64;
        }
        let n = self.levels_per_decade;
        let mut ln_g = 0.0;
        let mut lo = sigma_prev.max(0.0);
        if dist.max > 0.0 {
            let s_lin = s0 * (LINEAR_BELOW / dist.max).powf(1.0 / m);
            if lo < s_lin {
                let top = s_lin.min(sigma_v);
                ln_g -= dist.mean * (u(top) - u(lo));
                lo = top;
            }
        } else {
            return 0.0;
        }
        while lo < sigma_v {
            // The level [g_j, g_{j+1}) that holds `lo`, robust to round-off at a level.
            let mut j = (n * lo.log10()).floor();
            if 10f64.powf((j + 1.0) / n) <= lo {
                j += 1.0;
            }
            let g = 10f64.powf(j / n);
            let hi = 10f64.powf((j + 1.0) / n).min(sigma_v);
            let ug = u(g);
            ln_g += dist.ln_mean_exp(u(hi) - ug) - dist.ln_mean_exp(u(lo) - ug);
            lo = hi;
        }
        -ln_g.min(0.0).exp_m1()
    }
}

/// Decides who crushes at check number `check_no` under `sigma_v` (Pa). `carried[k]` is the
/// expected count bin `k` carries in.
#[allow(clippy::too_many_arguments)]
pub fn decide(
    criterion: Criterion,
    grains: &[CheckedGrain],
    n_bins: usize,
    strength: &WeibullStrength,
    grid: HazardGrid,
    sigma_v: f64,
    carried: &[f64],
    min_count: usize,
    seed: u64,
    check_no: u64,
) -> CheckOutcome {
    let n = grains.len();
    let dists: Vec<PowerDistribution> = bin_distributions(grains, n_bins, min_count)
        .iter()
        .map(|f| PowerDistribution::new(f, strength.modulus))
        .collect();
    // A newborn's hazard walks the grid from far below its strength: worth the threads.
    let hazard_of: Vec<f64> = grains
        .par_iter()
        .map(|g| grid.hazard(&dists[g.bin], strength, g.diameter, sigma_v, g.sigma_prev))
        .collect();
    let weight: Vec<f64> = grains
        .iter()
        .map(|g| strength.conditional_failure(g.sigma_t, g.sigma_t_max, g.diameter))
        .collect();
    let mut bins = vec![BinOutcome::default(); n_bins];
    for (k, g) in grains.iter().enumerate() {
        let b = &mut bins[g.bin];
        b.count += 1;
        b.hazard_sum += hazard_of[k];
        b.weight_sum += weight[k];
    }
    for (b, &c) in bins.iter_mut().zip(carried) {
        b.carried_in = c;
    }
    let mut out = CheckOutcome {
        crush: vec![false; n],
        hazard: hazard_of,
        weight,
        probability: vec![0.0; n],
        priority: vec![f64::INFINITY; n],
        bins,
    };
    match criterion {
        Criterion::None => {
            for b in &mut out.bins {
                b.carried_out = b.carried_in;
            }
        }
        Criterion::WeibullStrength => {
            for (k, g) in grains.iter().enumerate() {
                if g.sigma_t >= g.strength {
                    out.crush[k] = true;
                    out.probability[k] = 1.0;
                    out.priority[k] = g.strength / g.sigma_t;
                    out.bins[g.bin].drawn += 1.0;
                }
            }
        }
        Criterion::JointProbability => {
            let expected: Vec<f64> = out
                .bins
                .iter()
                .map(|b| b.hazard_sum + b.carried_in)
                .collect();
            for (k, g) in grains.iter().enumerate() {
                let b = &out.bins[g.bin];
                if b.weight_sum <= 0.0 {
                    continue;
                }
                let p = (out.weight[k] * expected[g.bin] / b.weight_sum).min(1.0);
                out.probability[k] = p;
                if p > 0.0 {
                    let u: f64 = stream(seed, g.id, DRAW_PURPOSE + check_no).random();
                    if u < p {
                        out.crush[k] = true;
                        out.priority[k] = u / p;
                    }
                }
            }
            for (k, g) in grains.iter().enumerate() {
                out.bins[g.bin].drawn += out.probability[k];
            }
            for (b, h) in out.bins.iter_mut().zip(&expected) {
                b.carried_out = (h - b.drawn).max(0.0);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The single-interval formula of SCIENCE.md §4, for the tests of the sharing.
    const SINGLE: HazardGrid = HazardGrid {
        levels_per_decade: 0.0,
    };

    fn strength() -> WeibullStrength {
        WeibullStrength {
            modulus: 3.0,
            sigma_ref_pa: 10e6,
            d_ref_m: 1e-3,
            size_exponent: 1.0,
            d_min_m: 0.0,
        }
    }

    fn grain(id: u64, f: f64, sigma_v: f64, prev: f64, tmax: f64) -> CheckedGrain {
        CheckedGrain {
            id,
            diameter: 1e-3,
            sigma_t: f * sigma_v,
            f,
            bin: 0,
            sigma_prev: prev,
            sigma_t_max: tmax,
            strength: 0.0,
        }
    }

    /// A bin whose f values and σ_prev are known: Σ h by hand, to round-off.
    #[test]
    fn hazard_sum_by_hand() {
        let w = strength();
        let (sv, sp) = (5e6, 3e6);
        let fs = [0.5, 1.0, 2.0];
        let grains: Vec<_> = fs
            .iter()
            .enumerate()
            .map(|(k, &f)| grain(k as u64, f, sv, sp, f * sp))
            .collect();
        let out = decide(
            Criterion::JointProbability,
            &grains,
            1,
            &w,
            SINGLE,
            sv,
            &[0.0],
            1,
            7,
            0,
        );
        // h = mean over f of 1 − exp(−f³ (σv³ − σp³)/σ0³), σ0 = 10 MPa at d = d_ref.
        let h: f64 = fs
            .iter()
            .map(|f: &f64| 1.0 - (-(f.powi(3)) * (sv.powi(3) - sp.powi(3)) / 1e21).exp())
            .sum::<f64>()
            / 3.0;
        assert!((out.bins[0].hazard_sum - 3.0 * h).abs() < 1e-14);
    }

    /// Over many seeds the mean crushed count equals H_k and each grain's frequency its π_i.
    #[test]
    fn draws_match_expected_counts_and_probabilities() {
        let w = strength();
        let sv = 6e6;
        let fs: Vec<f64> = (0..40).map(|k| 0.3 + 0.05 * k as f64).collect();
        let grains: Vec<_> = fs
            .iter()
            .enumerate()
            .map(|(k, &f)| grain(k as u64, f, sv, 4e6, f * 4.5e6))
            .collect();
        let trials = 4000;
        let mut counts = vec![0usize; grains.len()];
        let mut total = 0.0;
        let mut first = None;
        for t in 0..trials {
            let out = decide(
                Criterion::JointProbability,
                &grains,
                1,
                &w,
                SINGLE,
                sv,
                &[0.0],
                1,
                11,
                t,
            );
            for (k, &c) in out.crush.iter().enumerate() {
                counts[k] += c as usize;
            }
            total += out.crush.iter().filter(|&&c| c).count() as f64;
            first.get_or_insert(out);
        }
        let out = first.unwrap();
        let h = out.bins[0].hazard_sum;
        let var: f64 = out.probability.iter().map(|p| p * (1.0 - p)).sum();
        let mean = total / trials as f64;
        assert!(
            out.probability.iter().all(|&p| p < 1.0),
            "no cap in this case"
        );
        assert!(
            (mean - h).abs() < 4.0 * (var / trials as f64).sqrt(),
            "mean {mean}, H {h}"
        );
        for (k, &c) in counts.iter().enumerate() {
            let p = out.probability[k];
            let freq = c as f64 / trials as f64;
            assert!(
                (freq - p).abs() < 4.0 * (p * (1.0 - p) / trials as f64).sqrt() + 1e-12,
                "grain {k}: {freq} vs {p}"
            );
        }
    }

    /// When the cap at 1 (or W = 0) leaves part of H undrawn, it is carried.
    #[test]
    fn capped_remainder_is_carried() {
        let w = strength();
        let sv = 20e6;
        // One grain at a new record, one that has seen more: H is shared by the first only.
        let grains = vec![grain(1, 1.0, sv, 10e6, 10e6), grain(2, 1.0, sv, 10e6, 30e6)];
        let out = decide(
            Criterion::JointProbability,
            &grains,
            1,
            &w,
            SINGLE,
            sv,
            &[0.5],
            1,
            3,
            0,
        );
        let b = out.bins[0];
        assert_eq!(out.probability[1], 0.0);
        assert_eq!(out.probability[0], 1.0);
        assert!((b.carried_out - (b.hazard_sum + 0.5 - 1.0)).abs() < 1e-12);
        // Nobody at a record (W = 0): everything is carried.
        let grains = vec![grain(1, 1.0, sv, 10e6, 30e6)];
        let out = decide(
            Criterion::JointProbability,
            &grains,
            1,
            &w,
            SINGLE,
            sv,
            &[0.2],
            1,
            3,
            0,
        );
        assert!((out.bins[0].carried_out - out.bins[0].hazard_sum - 0.2).abs() < 1e-12);
        assert!(!out.crush[0]);
    }

    /// When H_k = W_k, π_i = w_i: the weibull-strength draw.
    #[test]
    fn equal_h_and_w_gives_w() {
        let w = strength();
        let sv = 8e6;
        let grains = vec![grain(1, 1.0, sv, 0.0, 0.0)];
        let out = decide(
            Criterion::JointProbability,
            &grains,
            1,
            &w,
            SINGLE,
            sv,
            &[0.0],
            1,
            3,
            0,
        );
        assert!((out.probability[0] - out.weight[0]).abs() < 1e-15);
        assert!((out.weight[0] - (1.0 - w.survival(sv, 1e-3))).abs() < 1e-15);
    }

    #[test]
    fn small_bins_borrow_from_neighbours() {
        let grains: Vec<_> = (0..10)
            .map(|k| CheckedGrain {
                bin: if k < 2 { 0 } else { 1 },
                ..grain(k, k as f64, 1.0, 0.0, 0.0)
            })
            .collect();
        let d = bin_distributions(&grains, 3, 5);
        assert_eq!(d[0].len(), 10);
        assert_eq!(d[1].len(), 8);
        assert_eq!(d[2].len(), 8);
    }

    /// Between two consecutive grid levels the grid's hazard is SCIENCE.md §4's formula.
    #[test]
    fn grid_hazard_within_one_level_is_the_formula() {
        let w = strength();
        let grid = HazardGrid {
            levels_per_decade: 50.0,
        };
        let f = [0.4, 0.9, 1.7, 2.5, 4.0];
        let dist = PowerDistribution::new(&f, w.modulus);
        let (a, b) = (10f64.powf(331.0 / 50.0), 10f64.powf(332.0 / 50.0));
        let by_hand = f
            .iter()
            .map(|f: &f64| 1.0 - (-(f.powi(3)) * (b.powi(3) - a.powi(3)) / 1e21).exp())
            .sum::<f64>()
            / 5.0;
        let h = grid.hazard(&dist, &w, 1e-3, b, a);
        assert!((h - by_hand).abs() < 1e-12 * by_hand, "{h} vs {by_hand}");
    }

    /// The survival composes: checking at σ_b on the way from σ_a to σ_c changes nothing,
    /// `(1 − h_ac) = (1 − h_ab)(1 − h_bc)`, for any σ_b, newborns (σ_a = 0) included. Without the
    /// grid the two-step hazard is larger (concavity of `1 − e^{−x}`).
    #[test]
    fn grid_hazard_does_not_depend_on_where_checks_fall() {
        let w = strength();
        let grid = HazardGrid {
            levels_per_decade: 50.0,
        };
        let f: Vec<f64> = (0..60).map(|k| 0.1 + 0.07 * k as f64).collect();
        let dist = PowerDistribution::new(&f, w.modulus);
        for &(a, c) in &[(0.0, 8e6), (2e6, 9e6), (3.3e6, 3.4e6)] {
            let whole = grid.hazard(&dist, &w, 1e-3, c, a);
            assert!(whole > 0.0 && whole < 1.0);
            for t in [0.013, 0.25, 0.5, 0.77, 0.999] {
                let b = a + t * (c - a);
                let two = 1.0
                    - (1.0 - grid.hazard(&dist, &w, 1e-3, b, a))
                        * (1.0 - grid.hazard(&dist, &w, 1e-3, c, b));
                assert!((two - whole).abs() < 1e-12, "{a} {b} {c}: {two} vs {whole}");
            }
        }
        let (a, b, c) = (2e6, 5e6, 9e6);
        let single = |hi, lo| SINGLE.hazard(&dist, &w, 1e-3, hi, lo);
        let two = 1.0 - (1.0 - single(b, a)) * (1.0 - single(c, b));
        assert!(two > single(c, a) * 1.01, "{two} vs {}", single(c, a));
    }

    /// Far below the grains' strength the hazard is `⟨f^m⟩ (σ_v^m − σ_prev^m)/σ₀^m`, and it
    /// is 0 on unloading.
    #[test]
    fn grid_hazard_limits() {
        let w = strength();
        let grid = HazardGrid {
            levels_per_decade: 50.0,
        };
        let f = [0.5, 1.0, 2.0];
        let dist = PowerDistribution::new(&f, w.modulus);
        let mean_fm: f64 = (0.125 + 1.0 + 8.0) / 3.0;
        let h = grid.hazard(&dist, &w, 1e-3, 1e4, 0.0);
        let lin = -(-mean_fm * 1e12 / 1e21).exp_m1();
        assert!((h - lin).abs() < 1e-14 * lin, "{h} vs {lin}");
        assert_eq!(grid.hazard(&dist, &w, 1e-3, 4e6, 5e6), 0.0);
    }
}
