//! The analytic prediction of crushing (SCIENCE.md §4): a population balance over size classes
//! driven by a measured `p(f | I_d)`, the Weibull strength and a fragment pattern, with no DEM.
//!
//! Owns the stress and size grids, the quadrature of `p(f | I_d)` and the cascade. Pure: the
//! caller builds [`RecordedState`]s from `f_histograms.csv` and `particle_stats.csv` (see
//! [`recorded_states`]) and writes the [`Prediction`]; nothing here reads or writes files. The
//! method and its conventions are in docs/prediction.md.

use crate::analysis::grading::GradingCurve;
use crate::analysis::statistics::Fit;
use crate::analysis::tables::{HistogramRow, StatsRow};
use crate::crushing::fragments::FragmentPattern;
use crate::crushing::strength::WeibullStrength;
use crate::math::DVec3;

/// One bin of a recorded `f` histogram.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HistogramBin {
    /// Lower edge of `f = σ_t/σ_v` (dimensionless, ≥ 0).
    pub f_low: f64,
    /// Upper edge; `f64::INFINITY` for the open last bin, equal to `f_low` for a point mass.
    pub f_high: f64,
    /// Grains in the bin (a weight, ≥ 0).
    pub count: f64,
}

/// `p(f | I_d ∈ [i_d_low, i_d_high))` at one recorded state, as a histogram and as a fit.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedBin {
    /// Lower edge in `I_d = d/d₅₀`.
    pub i_d_low: f64,
    /// Upper edge in `I_d`.
    pub i_d_high: f64,
    /// Histogram of `f`; empty (or all counts 0) when the bin held no grains.
    pub histogram: Vec<HistogramBin>,
    /// Fitted distribution of `f`, `None` when the DEM could not fit one.
    pub fit: Option<Fit>,
}

/// The measured statistics of one recorded state.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedState {
    /// Vertical stress of the state, Pa.
    pub sigma_v_pa: f64,
    /// Diameter-index bins; empty bins may be listed (they count for the measured range).
    pub bins: Vec<RecordedBin>,
}

/// The fit `particle_stats.csv` names by `fit, fit_param1, fit_param2` (the inverse of
/// [`Fit::columns`]); `None` for an empty name or non-finite parameters.
pub fn fit_from_columns(name: &str, p1: Option<f64>, p2: Option<f64>) -> Option<Fit> {
    let (p1, p2) = (p1?, p2?);
    if !(p1.is_finite() && p2.is_finite()) {
        return None;
    }
    match name {
        "gamma" => Some(Fit::Gamma {
            shape: p1,
            scale: p2,
        }),
        "lognormal" => Some(Fit::LogNormal { mu: p1, sigma: p2 }),
        _ => None,
    }
}

/// Groups the rows of the two tables into states, one per `(stage, step)`, ordered by `step`;
/// bins keyed by their `I_d` edges and sorted by them. Either slice may be empty: stats rows
/// give every bin (empty ones included) and the fits, histogram rows the histograms.
pub fn recorded_states(histograms: &[HistogramRow], stats: &[StatsRow]) -> Vec<RecordedState> {
    let mut states: Vec<(StateKey, RecordedState)> = Vec::new();
    for r in stats {
        bin_of(
            &mut states,
            (r.step, r.stage),
            r.sigma_v_pa,
            r.i_d_low,
            r.i_d_high,
        )
        .fit = fit_from_columns(&r.fit, r.fit_param1, r.fit_param2);
    }
    for r in histograms {
        bin_of(
            &mut states,
            (r.step, r.stage),
            r.sigma_v_pa,
            r.i_d_low,
            r.i_d_high,
        )
        .histogram
        .push(HistogramBin {
            f_low: r.f_low,
            f_high: r.f_high,
            count: r.count as f64,
        });
    }
    states.sort_by_key(|(k, _)| *k);
    states
        .into_iter()
        .map(|(_, mut s)| {
            s.bins.sort_by(|a, b| {
                a.i_d_low
                    .total_cmp(&b.i_d_low)
                    .then(a.i_d_high.total_cmp(&b.i_d_high))
            });
            s
        })
        .collect()
}

/// Record key of a state: `(step, stage)`.
type StateKey = (u64, usize);

/// The bin with edges `lo, hi` of the state `key`, both created when new.
fn bin_of(
    states: &mut Vec<(StateKey, RecordedState)>,
    key: StateKey,
    sigma: f64,
    lo: f64,
    hi: f64,
) -> &mut RecordedBin {
    let s = match states.iter().position(|(k, _)| *k == key) {
        Some(i) => i,
        None => {
            states.push((
                key,
                RecordedState {
                    sigma_v_pa: sigma,
                    bins: Vec::new(),
                },
            ));
            states.len() - 1
        }
    };
    let bins = &mut states[s].1.bins;
    let b = match bins
        .iter()
        .position(|b| b.i_d_low == lo && b.i_d_high == hi)
    {
        Some(b) => b,
        None => {
            bins.push(RecordedBin {
                i_d_low: lo,
                i_d_high: hi,
                histogram: Vec::new(),
                fit: None,
            });
            bins.len() - 1
        }
    };
    &mut bins[b]
}

/// The initial grading of the sample.
#[derive(Clone, Debug, PartialEq)]
pub enum InitialGrading {
    /// The DEM's initial grain diameters, m (mass ∝ d³).
    Diameters(Vec<f64>),
    /// A mass grading curve.
    Curve(GradingCurve),
}

/// Which description of `p(f | I_d)` the hazard integrates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StatisticsSource {
    /// The empirical histograms (`f_histograms.csv`).
    #[default]
    Histogram,
    /// The gamma or log-normal fits (`particle_stats.csv`).
    Fit,
}

/// Options of the prediction.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PredictionOptions {
    /// Stress steps per decade of `σ_v` (> 0); the grid spacing is at most this fine.
    pub steps_per_decade: f64,
    /// First and last `σ_v` of the grid, Pa; `None`: the first and last recorded stress.
    pub sigma_range_pa: Option<[f64; 2]>,
    /// Generations of newborn fragments re-checked within a step; `None`: until no newborn
    /// mass is left in a breakable class (exact, at most one generation per breakable class).
    pub cascade_depth: Option<usize>,
    /// Histogram or fit.
    pub source: StatisticsSource,
}

impl Default for PredictionOptions {
    fn default() -> Self {
        PredictionOptions {
            steps_per_decade: 50.0,
            sigma_range_pa: None,
            cascade_depth: None,
            source: StatisticsSource::Histogram,
        }
    }
}

/// The options and grids a prediction actually used (for `prediction.json`).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct UsedOptions {
    /// Histogram or fit.
    pub statistics_source: StatisticsSource,
    /// Fragment pattern name.
    pub pattern: &'static str,
    /// Steps per decade asked for.
    pub steps_per_decade: f64,
    /// The stress grid, Pa.
    pub sigma_v_pa: Vec<f64>,
    /// Stresses of the recorded states used (the loading branch), Pa.
    pub recorded_sigma_v_pa: Vec<f64>,
    /// How `p(f | I_d)` follows `σ_v`.
    pub stress_interpolation: &'static str,
    /// Size-class diameters, m, largest first.
    pub size_classes_m: Vec<f64>,
    /// Ratio of consecutive class diameters.
    pub size_ratio: f64,
    /// Classes that can break (`d > d_min`): the first ones.
    pub breakable_classes: usize,
    /// Comminution limit, m.
    pub d_min_m: f64,
    /// Cascade depth asked for (`None`: complete).
    pub cascade_depth: Option<usize>,
}

/// What the prediction had to make up, and how far the cascade was left unfinished.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Diagnostics {
    /// (step, class) pairs whose `I_d` lay beyond the measured bins of a state used, so the
    /// nearest bin's distribution was taken (classes holding mass in the step only).
    pub out_of_range_uses: usize,
    /// (step, class) pairs whose own bin was empty or missing, so the nearest non-empty bin's
    /// distribution was borrowed (in range only).
    pub borrowed_bin_uses: usize,
    /// Recorded states left out because their `σ_v` was not above every earlier one.
    pub states_skipped: usize,
    /// Most re-check generations any step needed.
    pub max_generations: usize,
    /// Largest newborn mass left unchecked at the depth limit after any step (fraction of the
    /// initial mass).
    pub uncascaded_mass_max: f64,
    /// Newborn mass still unchecked after the last step (fraction of the initial mass).
    pub uncascaded_mass_final: f64,
}

/// The state after one stress step.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PredictionStep {
    /// Vertical stress, Pa.
    pub sigma_v_pa: f64,
    /// Mass fraction of the sample that has been part of a crushed grain (lost fines count).
    pub crushed_fraction: f64,
    /// Mass median of the modelled classes (fines excluded), m.
    pub d50_m: f64,
    /// Mass of each size class as a fraction of the initial total (same order as the grid).
    pub class_mass: Vec<f64>,
    /// Mass lost as fines by the pattern, fraction of the initial total.
    pub fines: f64,
    /// Newborn mass left unchecked at the depth limit (included in `class_mass`).
    pub uncascaded_mass: f64,
    /// Re-check generations this step needed.
    pub generations: usize,
}

/// A prediction: the grading at every stress of the grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    /// Options and grids used.
    pub options: UsedOptions,
    /// Initial mass of each class (fractions summing to 1).
    pub initial_class_mass: Vec<f64>,
    /// Initial mass median, m.
    pub initial_d50_m: f64,
    /// One entry per stress of the grid.
    pub steps: Vec<PredictionStep>,
    /// Diagnostics.
    pub diagnostics: Diagnostics,
}

impl Prediction {
    /// Mass percent passing at each sieve (m) after step `k`. Each class's mass sits at its
    /// class diameter and passes a sieve strictly larger than it; fines pass every sieve.
    pub fn percent_passing(&self, k: usize, sieves_m: &[f64]) -> Vec<f64> {
        let s = &self.steps[k];
        passing(
            &self.options.size_classes_m,
            &s.class_mass,
            s.fines,
            sieves_m,
        )
    }

    /// Mass percent passing of the initial grading on the class grid, as [`Self::percent_passing`].
    pub fn initial_percent_passing(&self, sieves_m: &[f64]) -> Vec<f64> {
        passing(
            &self.options.size_classes_m,
            &self.initial_class_mass,
            0.0,
            sieves_m,
        )
    }
}

fn passing(d: &[f64], mass: &[f64], fines: f64, sieves_m: &[f64]) -> Vec<f64> {
    let total = fines + mass.iter().sum::<f64>();
    sieves_m
        .iter()
        .map(|&s| {
            let below: f64 = d
                .iter()
                .zip(mass)
                .filter(|&(&dj, _)| dj < s)
                .map(|(_, m)| m)
                .sum();
            100.0 * (fines + below) / total
        })
        .collect()
}

/// Why a prediction cannot be made.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PredictionError {
    /// No state with `σ_v > 0`.
    #[error("no recorded state with σ_v > 0 to take p(f | I_d) from")]
    NoStates,
    /// A state has no bin with a distribution of the chosen source.
    #[error("the recorded state at σ_v = {0} Pa has no bin with a {1} of f")]
    NoDistribution(f64, &'static str),
    /// Malformed recorded statistics.
    #[error("recorded state at σ_v = {sigma_v_pa} Pa: {what}")]
    BadStatistics {
        /// Stress of the state, Pa.
        sigma_v_pa: f64,
        /// What is wrong.
        what: String,
    },
    /// Empty grading or a non-positive diameter.
    #[error("the initial grading is empty or has a diameter that is not > 0")]
    BadGrading,
    /// The size grid would not end.
    #[error("the prediction needs a comminution limit d_min > 0 (got {0} m)")]
    NoComminutionLimit(f64),
    /// An option out of range.
    #[error("{0}")]
    BadOption(String),
}

/// Log-spacing (in `ln f`) of the quadrature nodes of a fit: the hazard's step in `ln f` is
/// about `1/m` wide, and the trapezoid rule's error falls like `exp(−π²/(m h))`.
const FIT_LOG_STEP: f64 = 0.05;

/// A distribution of `f` as quadrature nodes: weights summing to 1 and `f^m` at each node.
#[derive(Clone, Debug, PartialEq)]
struct Nodes {
    f_pow_m: Vec<f64>,
    weight: Vec<f64>,
}

impl Nodes {
    fn new(points: Vec<(f64, f64)>, m: f64) -> Option<Nodes> {
        let total: f64 = points.iter().map(|p| p.1).sum();
        if total <= 0.0 || !total.is_finite() {
            return None;
        }
        Some(Nodes {
            f_pow_m: points.iter().map(|p| p.0.powf(m)).collect(),
            weight: points.iter().map(|p| p.1 / total).collect(),
        })
    }

    /// `∫ p(f) [1 − exp(−f^m x)] df` with `x = (σ^m − σ_prev^m)/σ₀(d)^m`: the hazard of
    /// crushing/criterion.rs, `f^m` taken out of the power so each node costs one `exp`.
    fn hazard(&self, x: f64) -> f64 {
        if x <= 0.0 {
            return 0.0;
        }
        self.f_pow_m
            .iter()
            .zip(&self.weight)
            .map(|(a, w)| -w * (-a * x).exp_m1())
            .sum()
    }
}

/// Histogram nodes: a closed bin is uniform over its width (5-point Gauss–Legendre: at the
/// DEM's 0.1-wide bins its error is at round-off), a zero-width bin is a point, the open last
/// bin `[f_low, ∞)` a point at `f_low`.
fn histogram_nodes(h: &[HistogramBin], m: f64) -> Result<Option<Nodes>, String> {
    let (a, b) = (2.0 * (10.0f64 / 7.0).sqrt(), 13.0 * 70f64.sqrt());
    let (x1, x2) = ((5.0 - a).sqrt() / 3.0, (5.0 + a).sqrt() / 3.0);
    let (w0, w1, w2) = (64.0 / 225.0, (322.0 + b) / 1800.0, (322.0 - b) / 1800.0);
    let mut pts = Vec::with_capacity(5 * h.len());
    for bin in h {
        if !(bin.f_low >= 0.0 && bin.f_low.is_finite() && bin.f_high >= bin.f_low) {
            return Err(format!(
                "f bin [{}, {}) is not ordered and ≥ 0",
                bin.f_low, bin.f_high
            ));
        }
        if !(bin.count >= 0.0 && bin.count.is_finite()) {
            return Err(format!(
                "f bin [{}, {}) has count {}",
                bin.f_low, bin.f_high, bin.count
            ));
        }
        if bin.count == 0.0 {
            continue;
        }
        if bin.f_high.is_infinite() || bin.f_high == bin.f_low {
            pts.push((bin.f_low, bin.count));
        } else {
            let (mid, half) = (
                0.5 * (bin.f_low + bin.f_high),
                0.5 * (bin.f_high - bin.f_low),
            );
            for (x, w) in [(-x2, w2), (-x1, w1), (0.0, w0), (x1, w1), (x2, w2)] {
                pts.push((mid + x * half, bin.count * w));
            }
        }
    }
    Ok(Nodes::new(pts, m))
}

/// Fit nodes: the trapezoid rule in `ln f` over the body of the density. For a gamma, the
/// lower tail cut off (slowly decaying in `ln f` for small shapes) is one node at the cut,
/// where its hazard is negligible anyway.
fn fit_nodes(fit: &Fit, m: f64) -> Option<Nodes> {
    let mut pts = Vec::new();
    match *fit {
        Fit::LogNormal { mu, sigma } => {
            if !(mu.is_finite() && sigma.is_finite() && sigma >= 0.0) {
                return None;
            }
            if sigma == 0.0 {
                return Nodes::new(vec![(mu.exp(), 1.0)], m);
            }
            // Ten deviations each side, and m σ more above, where f^m p(f) (the hazard at
            // small x) peaks.
            let z_hi = 10.0 + m * sigma;
            let n = ((10.0 + z_hi) * sigma / (sigma / 8.0).min(FIT_LOG_STEP)).ceil() as usize;
            for i in 0..=n {
                let z = -10.0 + (10.0 + z_hi) * i as f64 / n as f64;
                pts.push(((mu + sigma * z).exp(), (-0.5 * z * z).exp()));
            }
        }
        Fit::Gamma { shape: k, scale } => {
            if !(k > 0.0 && scale > 0.0 && k.is_finite() && scale.is_finite()) {
                return None;
            }
            let t_lo = (k * scale).ln() - (10.0 / k.sqrt() + 40.0 / k).min(25.0);
            // Far enough above for f^m p(f), a gamma of shape k + m (the hazard at small x).
            let t_hi = (scale * (k + m + 10.0 * (k + m).sqrt() + 40.0)).ln();
            let n = ((t_hi - t_lo) / (1.0 / (8.0 * k.sqrt())).min(FIT_LOG_STEP)).ceil() as usize;
            let h = (t_hi - t_lo) / n as f64;
            let norm = k * scale.ln() + libm::lgamma(k);
            let mut sum = 0.0;
            for i in 0..=n {
                let t = t_lo + h * i as f64;
                let end = if i == 0 || i == n { 0.5 } else { 1.0 };
                let w = end * h * (k * t - t.exp() / scale - norm).exp();
                sum += w;
                pts.push((t.exp(), w));
            }
            if sum < 1.0 {
                pts.push((t_lo.exp(), 1.0 - sum));
            }
        }
    }
    Nodes::new(pts, m)
}

/// One recorded state, ready to integrate.
struct PreparedState {
    ln_sigma: f64,
    edges: Vec<(f64, f64)>,
    nodes: Vec<Option<Nodes>>,
    non_empty: Vec<bool>,
    range: (f64, f64),
}

/// Which bin's distribution a class of index `i_d` takes at one state.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Lookup {
    bin: usize,
    out_of_range: bool,
    borrowed: bool,
}

/// The bin containing `i_d` if it is non-empty; otherwise the non-empty bin nearest in
/// `ln I_d` (distance to its nearer edge), the smaller-`I_d` one on a tie. `i_d` beyond the
/// listed bins is out of range (it then takes the nearest bin, as the DEM clamps its index).
fn lookup(edges: &[(f64, f64)], non_empty: &[bool], range: (f64, f64), i_d: f64) -> Lookup {
    let out_of_range = i_d < range.0 || i_d >= range.1;
    if let Some(k) = edges.iter().position(|&(lo, hi)| lo <= i_d && i_d < hi)
        && non_empty[k]
    {
        return Lookup {
            bin: k,
            out_of_range: false,
            borrowed: false,
        };
    }
    let mut best = (f64::INFINITY, 0);
    for (k, &(lo, hi)) in edges.iter().enumerate() {
        if !non_empty[k] {
            continue;
        }
        let dist = (lo / i_d).ln().max((i_d / hi).ln()).max(0.0);
        if dist < best.0 {
            best = (dist, k);
        }
    }
    Lookup {
        bin: best.1,
        out_of_range,
        borrowed: !out_of_range,
    }
}

/// The recorded states `p(f | I_d)` is taken from at `sigma` (Pa), with their mixture
/// weights: linear in `ln σ_v` between the two that bracket it, the end state beyond.
fn state_weights(ln_sigma: &[f64], sigma: f64) -> Vec<(usize, f64)> {
    let x = sigma.ln();
    let last = ln_sigma.len() - 1;
    if x <= ln_sigma[0] {
        return vec![(0, 1.0)];
    }
    if x >= ln_sigma[last] {
        return vec![(last, 1.0)];
    }
    let a = ln_sigma.partition_point(|&s| s <= x) - 1;
    let t = (x - ln_sigma[a]) / (ln_sigma[a + 1] - ln_sigma[a]);
    if t == 0.0 {
        vec![(a, 1.0)]
    } else {
        vec![(a, 1.0 - t), (a + 1, t)]
    }
}

/// Grid ratio of a pattern: its own for the equal-fragment patterns, `2^{-1/3}` for apollonian.
fn grid_ratio(pattern: FragmentPattern) -> f64 {
    match pattern {
        FragmentPattern::Apollonian => 0.5f64.cbrt(),
        p => p.size_ratio(),
    }
}

/// Position of diameter ratio `rel` (≤ 1) on the grid, in classes below the anchor, split by
/// mass between its two neighbouring classes linearly in `ln d`: `(j, share of j + 1)`.
fn split(rel: f64, ratio: f64) -> (usize, f64) {
    let q = (rel.ln() / ratio.ln()).max(0.0);
    // Fragment sizes that are exact grid multiples (d/2 on the 2^{-1/3} grid) stay whole.
    let r = q.round();
    if (q - r).abs() < 1e-9 {
        return (r as usize, 0.0);
    }
    (q.floor() as usize, q - q.floor())
}

/// Where a crushed grain's mass goes: `(classes down, fraction of the parent's mass)`, and the
/// fraction lost as fines. Taken from the pattern's own geometry.
fn fragment_targets(pattern: FragmentPattern, ratio: f64) -> (Vec<(usize, f64)>, f64) {
    let frags = pattern.fragments(1.0, [DVec3::X, DVec3::Y, DVec3::Z], 0.0);
    let placed = pattern.placed_volume_fraction();
    let vol: f64 = frags.iter().map(|f| f.radius.powi(3)).sum();
    let mut targets: Vec<(usize, f64)> = Vec::new();
    let mut add = |j: usize, m: f64| {
        if m <= 0.0 {
            return;
        }
        match targets.iter_mut().find(|t| t.0 == j) {
            Some(t) => t.1 += m,
            None => targets.push((j, m)),
        }
    };
    for f in &frags {
        let share = placed * f.radius.powi(3) / vol;
        let (j, t) = split(f.radius, ratio);
        add(j, share * (1.0 - t));
        add(j + 1, share * t);
    }
    targets.sort_by_key(|t| t.0);
    (targets, 1.0 - placed)
}

/// The initial grading's mass on the grid `d_max · ratio^j`, normalised to 1.
fn initial_masses(g: &InitialGrading, d_max: f64, ratio: f64) -> Vec<f64> {
    let mut mass: Vec<f64> = Vec::new();
    let mut add = |j: usize, m: f64| {
        if mass.len() <= j {
            mass.resize(j + 1, 0.0);
        }
        mass[j] += m;
    };
    match g {
        InitialGrading::Diameters(d) => {
            for &x in d {
                let (j, t) = split(x / d_max, ratio);
                let m = x * x * x;
                add(j, m * (1.0 - t));
                add(j + 1, m * t);
            }
        }
        InitialGrading::Curve(c) => {
            // Mass uniform in ln d on each segment of the curve; each grid interval [j, j + 1]
            // it covers gives j + 1 the mean of the linear share over the overlap.
            let step = -ratio.ln();
            for k in 0..c.sieve_m.len() - 1 {
                let dm = (c.percent_passing[k + 1] - c.percent_passing[k]) / 100.0;
                if dm <= 0.0 {
                    continue;
                }
                let qa = ((d_max / c.sieve_m[k + 1]).ln() / step).max(0.0);
                let qb = ((d_max / c.sieve_m[k]).ln() / step).max(0.0);
                let mut lo = qa;
                while lo < qb {
                    let j = lo.floor();
                    let hi = (j + 1.0).min(qb);
                    let m = dm * (hi - lo) / (qb - qa);
                    let t = 0.5 * ((lo - j) + (hi - j));
                    add(j as usize, m * (1.0 - t));
                    add(j as usize + 1, m * t);
                    lo = hi;
                }
            }
        }
    }
    let total: f64 = mass.iter().sum();
    mass.iter().map(|m| m / total).collect()
}

/// Mass median of classes ordered largest first: the diameter of the class at which the mass
/// accumulated from the finest first reaches half (the convention of `d50_of_spheres`).
fn mass_median(d: &[f64], mass: &[f64]) -> f64 {
    let total: f64 = mass.iter().sum();
    let mut acc = 0.0;
    for j in (0..d.len()).rev() {
        acc += mass[j];
        if mass[j] > 0.0 && acc >= 0.5 * total {
            return d[j];
        }
    }
    d[0]
}

/// Stress grid from `lo` to `hi` (Pa), evenly spaced in `ln σ`, at least `per_decade` steps
/// per decade, both ends exact.
fn stress_grid(lo: f64, hi: f64, per_decade: f64) -> Vec<f64> {
    if hi <= lo {
        return vec![lo];
    }
    let n = ((per_decade * (hi / lo).log10() - 1e-9).ceil() as usize).max(1);
    let mut g: Vec<f64> = (0..=n)
        .map(|k| (lo.ln() + (hi / lo).ln() * k as f64 / n as f64).exp())
        .collect();
    g[0] = lo;
    g[n] = hi;
    g
}

fn prepare(
    states: &[RecordedState],
    m: f64,
    source: StatisticsSource,
) -> Result<(Vec<PreparedState>, Vec<f64>, usize), PredictionError> {
    let mut out = Vec::new();
    let mut sigmas = Vec::new();
    let mut skipped = 0;
    for s in states {
        if !(s.sigma_v_pa > 0.0 && s.sigma_v_pa.is_finite())
            || sigmas.last().is_some_and(|&p| s.sigma_v_pa <= p)
        {
            skipped += 1;
            continue;
        }
        let bad = |what: String| PredictionError::BadStatistics {
            sigma_v_pa: s.sigma_v_pa,
            what,
        };
        let mut bins: Vec<&RecordedBin> = s.bins.iter().collect();
        bins.sort_by(|a, b| a.i_d_low.total_cmp(&b.i_d_low));
        let mut nodes = Vec::with_capacity(bins.len());
        for b in &bins {
            if !(b.i_d_low > 0.0 && b.i_d_high > b.i_d_low) {
                return Err(bad(format!(
                    "I_d bin [{}, {}) is not ordered and > 0",
                    b.i_d_low, b.i_d_high
                )));
            }
            nodes.push(match source {
                StatisticsSource::Histogram => histogram_nodes(&b.histogram, m).map_err(bad)?,
                StatisticsSource::Fit => b.fit.as_ref().and_then(|f| fit_nodes(f, m)),
            });
        }
        if nodes.iter().all(Option::is_none) {
            let name = match source {
                StatisticsSource::Histogram => "histogram",
                StatisticsSource::Fit => "fit",
            };
            return Err(PredictionError::NoDistribution(s.sigma_v_pa, name));
        }
        let edges: Vec<(f64, f64)> = bins.iter().map(|b| (b.i_d_low, b.i_d_high)).collect();
        let range = (
            edges[0].0,
            edges.iter().map(|e| e.1).fold(f64::NEG_INFINITY, f64::max),
        );
        sigmas.push(s.sigma_v_pa);
        out.push(PreparedState {
            ln_sigma: s.sigma_v_pa.ln(),
            edges,
            non_empty: nodes.iter().map(Option::is_some).collect(),
            nodes,
            range,
        });
    }
    if out.is_empty() {
        return Err(PredictionError::NoStates);
    }
    Ok((out, sigmas, skipped))
}

/// Per breakable class at one step: the survivors' and a newborn's hazard, and whether its
/// `p(f | I_d)` came from out of range or from a borrowed bin at any state used.
struct Hazards {
    survivor: Vec<f64>,
    newborn: Vec<f64>,
    out_of_range: Vec<bool>,
    borrowed: Vec<bool>,
}

/// Stage 1 of a step: the hazards of the breakable classes `d` (m) from `σ_prev` to `σ` (Pa),
/// `p(f | I_d)` mixed over the states in `weights`, `I_d = d/d50`.
fn class_hazards(
    prepared: &[PreparedState],
    weights: &[(usize, f64)],
    strength: &WeibullStrength,
    d: &[f64],
    d50: f64,
    sigma: f64,
    sigma_prev: f64,
) -> Hazards {
    let m = strength.modulus;
    let (sm, spm) = (sigma.powf(m), sigma_prev.powf(m));
    let mut hz = Hazards {
        survivor: vec![0.0; d.len()],
        newborn: vec![0.0; d.len()],
        out_of_range: vec![false; d.len()],
        borrowed: vec![false; d.len()],
    };
    for (j, &dj) in d.iter().enumerate() {
        let s0m = strength.sigma0(dj).powf(m);
        for &(s, w) in weights {
            let st = &prepared[s];
            let lk = lookup(&st.edges, &st.non_empty, st.range, dj / d50);
            let nodes = st.nodes[lk.bin]
                .as_ref()
                .expect("lookup picks a non-empty bin");
            hz.survivor[j] += w * nodes.hazard((sm - spm) / s0m);
            hz.newborn[j] += w * nodes.hazard(sm / s0m);
            hz.out_of_range[j] |= lk.out_of_range;
            hz.borrowed[j] |= lk.borrowed;
        }
    }
    hz
}

/// The mass in each size class (fractions of the initial total).
struct Population {
    /// Checked up to the previous stress.
    survivors: Vec<f64>,
    /// Newborns never checked (left by a depth limit).
    pending: Vec<f64>,
    /// Initial mass never crushed.
    original: Vec<f64>,
    /// Lost by the pattern.
    fines: f64,
    /// Fragment classes `(classes down, share of the parent's mass)`.
    targets: Vec<(usize, f64)>,
    /// Share of a crushed grain lost as fines.
    lost: f64,
    /// The first `n_break` classes can break.
    n_break: usize,
}

impl Population {
    /// Sends `c` crushed from class `j` to the fragment classes of `into` and to fines.
    fn scatter(&mut self, c: f64, j: usize, into: &mut [f64]) {
        for &(off, share) in &self.targets {
            into[j + off] += c * share;
        }
        self.fines += c * self.lost;
    }

    /// Stages 2 and 3 of a step: generation 0, then the cascade of newborns to `depth`.
    /// Returns which breakable classes held or received mass, and the generations used.
    // The classes' masses are parallel arrays updated together: indexing reads plainest.
    #[allow(clippy::needless_range_loop)]
    fn crush(&mut self, hz: &Hazards, depth: Option<usize>) -> (Vec<bool>, usize) {
        let (n, nb) = (self.survivors.len(), self.n_break);
        let mut exposed = vec![false; nb];
        let mut newborn = vec![0.0; n];
        for j in 0..nb {
            exposed[j] = self.survivors[j] > 0.0 || self.pending[j] > 0.0;
            let from_survivors = self.survivors[j] * hz.survivor[j];
            let from_pending = self.pending[j] * hz.newborn[j];
            self.survivors[j] += (self.pending[j] - from_pending) - from_survivors;
            self.pending[j] = 0.0;
            self.original[j] -= self.original[j] * hz.survivor[j];
            self.scatter(from_survivors + from_pending, j, &mut newborn);
        }
        // Newborns are checked again at σ with σ_prev = 0; each generation moves mass at
        // least one class down, so this ends within `nb` generations.
        let mut generations = 0;
        loop {
            // Classes that do not break take their newborns as they are.
            for (s, b) in self.survivors[nb..].iter_mut().zip(&mut newborn[nb..]) {
                *s += *b;
                *b = 0.0;
            }
            if newborn[..nb].iter().all(|&x| x == 0.0) {
                break;
            }
            if depth.is_some_and(|depth| generations >= depth) {
                for (p, b) in self.pending.iter_mut().zip(&newborn[..nb]) {
                    *p += b;
                }
                break;
            }
            generations += 1;
            let mut next = vec![0.0; n];
            for j in 0..nb {
                if newborn[j] == 0.0 {
                    continue;
                }
                exposed[j] = true;
                let crushed = newborn[j] * hz.newborn[j];
                self.survivors[j] += newborn[j] - crushed;
                self.scatter(crushed, j, &mut next);
            }
            newborn = next;
        }
        (exposed, generations)
    }
}

/// Predicts the grading under oedometer loading from the recorded `p(f | I_d)` (SCIENCE.md §4).
///
/// Stages, per stress `σ` of the grid (the previous one `σ_prev`, 0 before the first):
/// 1. each breakable class's hazards from its `I_d = d/d₅₀` (the `d₅₀` after the previous
///    step): the survivors' `∫ p(f) [1 − S(fσ)/S(fσ_prev)] df` and a newborn's `P_c(σ; d)`,
///    with `p(f | I_d)` mixed between the recorded states that bracket `σ`;
/// 2. survivors (and newborns left unchecked by an earlier depth limit) lose their hazard's
///    mass fraction to the pattern's fragment classes and to fines;
/// 3. the fragments born are checked again at `σ` as newborns, generation after generation,
///    to the cascade depth; what is left goes unchecked to the next step;
/// 4. `d₅₀` of the modelled classes is updated and the step recorded.
///
/// `states` may be in record order with unloading among them: only states whose `σ_v` is
/// above every earlier one are used. Runs in milliseconds for the default grids.
pub fn predict(
    states: &[RecordedState],
    strength: &WeibullStrength,
    pattern: FragmentPattern,
    initial: &InitialGrading,
    options: &PredictionOptions,
) -> Result<Prediction, PredictionError> {
    let m = strength.modulus;
    if !(m > 0.0 && strength.sigma_ref_pa > 0.0 && strength.d_ref_m > 0.0) {
        return Err(PredictionError::BadOption(format!(
            "Weibull parameters must be > 0 (m = {m}, σ_ref = {} Pa, d_ref = {} m)",
            strength.sigma_ref_pa, strength.d_ref_m
        )));
    }
    if strength.d_min_m.is_nan() || strength.d_min_m <= 0.0 {
        return Err(PredictionError::NoComminutionLimit(strength.d_min_m));
    }
    if !(options.steps_per_decade > 0.0 && options.steps_per_decade.is_finite()) {
        return Err(PredictionError::BadOption(format!(
            "steps per decade must be > 0, got {}",
            options.steps_per_decade
        )));
    }
    let (prepared, recorded, skipped) = prepare(states, m, options.source)?;
    let [sigma_lo, sigma_hi] = options
        .sigma_range_pa
        .unwrap_or([recorded[0], recorded[recorded.len() - 1]]);
    if !(sigma_lo > 0.0 && sigma_hi >= sigma_lo && sigma_hi.is_finite()) {
        return Err(PredictionError::BadOption(format!(
            "stress range [{sigma_lo}, {sigma_hi}] Pa must be > 0 and increasing"
        )));
    }
    let grid = stress_grid(sigma_lo, sigma_hi, options.steps_per_decade);

    // Size grid anchored at the largest initial diameter.
    let d_max = match initial {
        InitialGrading::Diameters(d) => {
            if d.is_empty() || d.iter().any(|&x| !(x > 0.0 && x.is_finite())) {
                return Err(PredictionError::BadGrading);
            }
            d.iter().copied().fold(0.0, f64::max)
        }
        InitialGrading::Curve(c) => {
            let top = c.percent_passing.partition_point(|&p| p < 100.0);
            c.sieve_m[top.min(c.sieve_m.len() - 1)]
        }
    };
    let ratio = grid_ratio(pattern);
    let mut n_break = 0;
    while strength.breakable(d_max * ratio.powi(n_break as i32)) {
        n_break += 1;
    }
    let (targets, lost) = fragment_targets(pattern, ratio);
    let mut mass = initial_masses(initial, d_max, ratio);
    let reach = targets.iter().map(|t| t.0).max().unwrap_or(0);
    let n = mass.len().max(n_break + reach);
    mass.resize(n, 0.0);
    let d: Vec<f64> = (0..n).map(|j| d_max * ratio.powi(j as i32)).collect();
    let initial_class_mass = mass.clone();
    let initial_d50 = mass_median(&d, &mass);

    let ln_sigma: Vec<f64> = prepared.iter().map(|s| s.ln_sigma).collect();
    let mut pop = Population {
        survivors: mass.clone(),
        pending: vec![0.0; n],
        original: mass,
        fines: 0.0,
        targets,
        lost,
        n_break,
    };
    let mut d50 = initial_d50;
    let mut diag = Diagnostics {
        states_skipped: skipped,
        ..Diagnostics::default()
    };
    let mut steps = Vec::with_capacity(grid.len());
    for (k, &sigma) in grid.iter().enumerate() {
        let sigma_prev = if k == 0 { 0.0 } else { grid[k - 1] };
        let weights = state_weights(&ln_sigma, sigma);
        let hz = class_hazards(
            &prepared,
            &weights,
            strength,
            &d[..n_break],
            d50,
            sigma,
            sigma_prev,
        );
        let (exposed, generations) = pop.crush(&hz, options.cascade_depth);
        for ((&e, &o), &b) in exposed.iter().zip(&hz.out_of_range).zip(&hz.borrowed) {
            diag.out_of_range_uses += (e && o) as usize;
            diag.borrowed_bin_uses += (e && b) as usize;
        }
        let class_mass: Vec<f64> = pop
            .survivors
            .iter()
            .zip(&pop.pending)
            .map(|(s, p)| s + p)
            .collect();
        d50 = mass_median(&d, &class_mass);
        let uncascaded: f64 = pop.pending.iter().sum();
        diag.max_generations = diag.max_generations.max(generations);
        diag.uncascaded_mass_max = diag.uncascaded_mass_max.max(uncascaded);
        diag.uncascaded_mass_final = uncascaded;
        steps.push(PredictionStep {
            sigma_v_pa: sigma,
            crushed_fraction: 1.0 - pop.original.iter().sum::<f64>(),
            d50_m: d50,
            class_mass,
            fines: pop.fines,
            uncascaded_mass: uncascaded,
            generations,
        });
    }
    Ok(Prediction {
        options: UsedOptions {
            statistics_source: options.source,
            pattern: pattern.name(),
            steps_per_decade: options.steps_per_decade,
            sigma_v_pa: grid,
            recorded_sigma_v_pa: recorded,
            stress_interpolation: "linear in ln σ_v between recorded states, held beyond",
            size_classes_m: d,
            size_ratio: ratio,
            breakable_classes: n_break,
            d_min_m: strength.d_min_m,
            cascade_depth: options.cascade_depth,
        },
        initial_class_mass,
        initial_d50_m: initial_d50,
        steps,
        diagnostics: diag,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn weibull(m: f64, sigma_ref_pa: f64, d_ref_m: f64, b: f64, d_min_m: f64) -> WeibullStrength {
        WeibullStrength {
            modulus: m,
            sigma_ref_pa,
            d_ref_m,
            size_exponent: b,
            d_min_m,
        }
    }

    /// A state whose bins hold point masses of `f` (zero-width histogram bins); `None`: empty.
    fn point_state(sigma_v_pa: f64, bins: &[(f64, f64, Option<f64>)]) -> RecordedState {
        RecordedState {
            sigma_v_pa,
            bins: bins
                .iter()
                .map(|&(lo, hi, f)| RecordedBin {
                    i_d_low: lo,
                    i_d_high: hi,
                    histogram: f
                        .map(|f| {
                            vec![HistogramBin {
                                f_low: f,
                                f_high: f,
                                count: 1.0,
                            }]
                        })
                        .unwrap_or_default(),
                    fit: None,
                })
                .collect(),
        }
    }

    fn options(lo: f64, hi: f64, per_decade: f64) -> PredictionOptions {
        PredictionOptions {
            steps_per_decade: per_decade,
            sigma_range_pa: Some([lo, hi]),
            ..PredictionOptions::default()
        }
    }

    /// A recorded run: `n_states` states from 1e5 to 1e8 Pa, 12 I_d bins (3 per octave from
    /// 0.125), 100-bin histograms of f (0.1 wide, then [10, ∞)) shaped like a gamma whose mean
    /// falls with I_d and rises with σ_v; every fifth bin empty.
    fn recorded_run(n_states: usize) -> Vec<RecordedState> {
        (0..n_states)
            .map(|s| {
                let sigma = 1e5 * 1000f64.powf(s as f64 / (n_states - 1) as f64);
                let bins = (0..12)
                    .map(|b| {
                        let lo = 0.125 * 2f64.powf(b as f64 / 3.0);
                        let mean = 1.6 - 0.08 * b as f64 + 0.05 * s as f64;
                        let histogram = if b % 5 == 4 {
                            Vec::new()
                        } else {
                            (0..100)
                                .map(|k| {
                                    let f = 0.1 * k as f64;
                                    let high = if k == 99 { f64::INFINITY } else { f + 0.1 };
                                    let x = (f + 0.05) / (mean / 3.0);
                                    HistogramBin {
                                        f_low: f,
                                        f_high: high,
                                        count: (1000.0 * x * x * (-x).exp()).round(),
                                    }
                                })
                                .collect()
                        };
                        RecordedBin {
                            i_d_low: lo,
                            i_d_high: lo * 2f64.cbrt(),
                            histogram,
                            fit: Some(Fit::Gamma {
                                shape: 3.0,
                                scale: mean / 3.0,
                            }),
                        }
                    })
                    .collect();
                RecordedState {
                    sigma_v_pa: sigma,
                    bins,
                }
            })
            .collect()
    }

    fn silica(d_min_m: f64) -> WeibullStrength {
        weibull(3.3, 37.5e6, 2e-3, 3.0 / 3.3, d_min_m)
    }

    /// With `p(f | I_d)` a single value `f₀` (a point, or a histogram bin 2e-12 wide around
    /// it), the never-crushed mass of a single-size sample after each step is
    /// `Π (1 − h_k) = Π S(f₀σ_k)/S(f₀σ_{k−1}) = S(f₀σ_k)`: the crushed fraction is the Weibull
    /// CDF `1 − S(f₀ σ_v; d)` at every step, for every pattern (fragments are not original).
    #[test]
    fn a_single_f_gives_the_weibull_cdf() {
        let w = silica(1e-4);
        let (d0, f0) = (1.2e-3, 2.0);
        let narrow = RecordedState {
            sigma_v_pa: 1e5,
            bins: vec![RecordedBin {
                i_d_low: 0.25,
                i_d_high: 4.0,
                histogram: vec![HistogramBin {
                    f_low: f0 - 1e-12,
                    f_high: f0 + 1e-12,
                    count: 7.0,
                }],
                fit: None,
            }],
        };
        let point = point_state(5e7, &[(0.25, 4.0, Some(f0))]);
        for pattern in [
            FragmentPattern::TwoSpheres,
            FragmentPattern::FourSpheres,
            FragmentPattern::Apollonian,
        ] {
            for states in [vec![narrow.clone()], vec![point.clone()]] {
                let p = predict(
                    &states,
                    &w,
                    pattern,
                    &InitialGrading::Diameters(vec![d0; 10]),
                    &options(1e5, 5e7, 50.0),
                )
                .unwrap();
                assert_eq!(p.steps.len(), 136);
                for s in &p.steps {
                    let cdf = 1.0 - w.survival(f0 * s.sigma_v_pa, d0);
                    assert!(
                        (s.crushed_fraction - cdf).abs() < 1e-13,
                        "{pattern:?} at {} Pa: {} vs {cdf}",
                        s.sigma_v_pa,
                        s.crushed_fraction
                    );
                }
                assert!(p.steps.last().unwrap().crushed_fraction > 0.99);
            }
        }
    }

    /// Two breakable classes by hand: m = 3, σ_ref = 10 MPa at d_ref = d₀ = 1 mm, b = 1, so
    /// σ₀(d_j)³ = 2^j σ_ref³ on the two-spheres grid d_j = d₀ 2^{−j/3}; d_min = 0.7 mm leaves
    /// d₀, d₁ breakable and d₂ not. Initial mass 0.6 in d₀, 0.4 in d₁ (3 grains of d₀, 4 of
    /// d₁). Point distributions: f³ = 4 for I_d ∈ [0.7, 0.9), f = 2 in [0.9, 1.1), f = 1 in
    /// [1.1, 1.5). Steps σ = 5 then 10 MPa (σ³/σ_ref³ = 1/8, then 1).
    ///
    /// Step 1 (σ_prev = 0, d₅₀ = d₀): class 0 (I_d = 1, f³ = 8): x = 8 · 1/8 = 1, h = 1 − e^{−1};
    /// class 1 (I_d = 2^{−1/3} ≈ 0.79, f³ = 4): x = 4 · (1/8)/2 = 1/4. Generation 0 leaves
    /// 0.6e^{−1} in class 0, 0.4e^{−1/4} in class 1 and sends 0.6(1 − e^{−1}) to class 1 as
    /// newborns; those are checked again at 5 MPa (generation 1, hazard 1 − e^{−1/4}):
    /// m₀ = 0.6e^{−1} = 0.2207, m₁ = (1 − 0.6e^{−1}) e^{−1/4} = 0.6069, m₂ = 1 − m₀ − m₁ = 0.1724.
    /// Crushed: 1 − 0.6e^{−1} − 0.4e^{−1/4}. d₅₀: m₂ < ½ ≤ m₂ + m₁, so d₅₀ = d₁.
    ///
    /// Step 2 (σ_prev = 5 MPa, d₅₀ = d₁): class 0 now has I_d = 2^{1/3} ≈ 1.26, f = 1:
    /// x = 1 · (1 − 1/8) = 7/8; class 1 has I_d = 1, f³ = 8: survivors x = 8 · (7/8)/2 = 7/2,
    /// newborns x = 8 · 1/2 = 4. M₀ = m₀e^{−7/8}, M₁ = m₁e^{−7/2} + m₀(1 − e^{−7/8}) e^{−4}
    /// = 0.0207, M₂ = 0.8873, so d₅₀ = d₂. Crushed: 1 − 0.6e^{−15/8} − 0.4e^{−15/4}.
    #[test]
    fn two_classes_by_hand() {
        let w = weibull(3.0, 10e6, 1e-3, 1.0, 0.7e-3);
        let d0 = 1e-3;
        let d1 = d0 * 0.5f64.cbrt();
        let mut diameters = vec![d0; 3];
        diameters.extend([d1; 4]);
        let state = point_state(
            1e6,
            &[
                (0.7, 0.9, Some(4f64.cbrt())),
                (0.9, 1.1, Some(2.0)),
                (1.1, 1.5, Some(1.0)),
            ],
        );
        let e = f64::exp;
        let (m0, m1) = (0.6 * e(-1.0), (1.0 - 0.6 * e(-1.0)) * e(-0.25));
        let big_m0 = m0 * e(-7.0 / 8.0);
        let big_m1 = m1 * e(-3.5) + m0 * (1.0 - e(-7.0 / 8.0)) * e(-4.0);
        let expected = [
            (
                [m0, m1, 1.0 - m0 - m1],
                1.0 - 0.6 * e(-1.0) - 0.4 * e(-0.25),
                1,
            ),
            (
                [big_m0, big_m1, 1.0 - big_m0 - big_m1],
                1.0 - 0.6 * e(-15.0 / 8.0) - 0.4 * e(-15.0 / 4.0),
                2,
            ),
        ];
        let p = predict(
            std::slice::from_ref(&state),
            &w,
            FragmentPattern::TwoSpheres,
            &InitialGrading::Diameters(diameters.clone()),
            &options(5e6, 10e6, 1.0),
        )
        .unwrap();
        assert_eq!(p.options.sigma_v_pa, vec![5e6, 10e6]);
        assert_eq!(p.options.breakable_classes, 2);
        assert_eq!(p.options.size_classes_m.len(), 3);
        assert!((p.initial_class_mass[0] - 0.6).abs() < 1e-15);
        assert_eq!(p.initial_d50_m, d0);
        for (s, (mass, crushed, d50_class)) in p.steps.iter().zip(expected) {
            for j in 0..3 {
                assert!(
                    (s.class_mass[j] - mass[j]).abs() < 1e-15,
                    "{j}: {:?} vs {mass:?}",
                    s.class_mass
                );
            }
            assert!((s.crushed_fraction - crushed).abs() < 1e-15);
            assert_eq!(s.d50_m, p.options.size_classes_m[d50_class]);
            assert_eq!(s.fines, 0.0);
            assert_eq!(s.generations, 1);
            assert_eq!(s.uncascaded_mass, 0.0);
        }
        assert_eq!(p.diagnostics.out_of_range_uses, 0);
        assert_eq!(p.diagnostics.borrowed_bin_uses, 0);

        // Depth 0: newborns wait, unchecked, for the next step, where their hazard is
        // P_c(10 MPa; d₁) = 1 − e^{−4}. Step 1 leaves 0.6(1 − e^{−1}) pending in class 1;
        // step 2 leaves 0.6e^{−1}(1 − e^{−7/8}) pending. The crushed fraction is unchanged.
        let p0 = predict(
            &[state],
            &w,
            FragmentPattern::TwoSpheres,
            &InitialGrading::Diameters(diameters),
            &PredictionOptions {
                cascade_depth: Some(0),
                ..options(5e6, 10e6, 1.0)
            },
        )
        .unwrap();
        let pend1 = 0.6 * (1.0 - e(-1.0));
        let pend2 = 0.6 * e(-1.0) * (1.0 - e(-7.0 / 8.0));
        let s1 = &p0.steps[0];
        assert!((s1.uncascaded_mass - pend1).abs() < 1e-15);
        assert!((s1.class_mass[1] - (0.4 * e(-0.25) + pend1)).abs() < 1e-15);
        assert!((s1.class_mass[2] - 0.4 * (1.0 - e(-0.25))).abs() < 1e-15);
        let s2 = &p0.steps[1];
        let c1 = 0.4 * e(-15.0 / 4.0) + pend1 * e(-4.0) + pend2;
        assert!((s2.class_mass[1] - c1).abs() < 1e-15);
        assert!((s2.uncascaded_mass - pend2).abs() < 1e-15);
        assert!((s2.crushed_fraction - expected[1].1).abs() < 1e-15);
        assert_eq!(p0.diagnostics.uncascaded_mass_final, s2.uncascaded_mass);
        assert_eq!(p0.diagnostics.max_generations, 0);
    }

    /// Classes plus fines hold the initial mass after every step, for every pattern, in a
    /// run with a graded sample, 8 recorded states and empty bins; the mass-conserving
    /// patterns make no fines at all, apollonian loses 52.8 % of each crushed grain.
    #[test]
    fn mass_is_conserved_for_every_pattern() {
        let states = recorded_run(8);
        let curve = GradingCurve::new(vec![0.5e-3, 1e-3, 2e-3], vec![0.0, 40.0, 100.0]).unwrap();
        for pattern in [
            FragmentPattern::TwoSpheres,
            FragmentPattern::FourSpheres,
            FragmentPattern::Apollonian,
        ] {
            let p = predict(
                &states,
                &silica(0.1e-3),
                pattern,
                &InitialGrading::Curve(curve.clone()),
                &PredictionOptions::default(),
            )
            .unwrap();
            let mut previous = 0.0;
            for s in &p.steps {
                let total = s.fines + s.class_mass.iter().sum::<f64>();
                assert!((total - 1.0).abs() < 1e-14, "{pattern:?}: {total}");
                assert!(s.class_mass.iter().all(|&m| m >= 0.0));
                assert!(s.crushed_fraction >= previous);
                previous = s.crushed_fraction;
            }
            let last = p.steps.last().unwrap();
            assert!(last.crushed_fraction > 0.3, "{pattern:?}: little crushing");
            if pattern == FragmentPattern::Apollonian {
                assert!(last.fines > 0.1);
            } else {
                assert_eq!(last.fines, 0.0);
            }
        }
    }

    /// Two states, f = 2 at 1 MPa and f = 1 at 4 MPa; grid 1, 2, 4, 8 MPa; one breakable
    /// class (m = 3, σ₀ = σ_ref = 10 MPa). At 2 MPa, the geometric middle, the mixture weight
    /// is ½ (linear in ln σ_v; linear in σ_v would give ⅓); at 1 MPa only the first state
    /// counts, at 4 and beyond (held) only the second. Never-crushed mass: Π (1 − h_k) with
    /// h_k the mixture of 1 − exp(−f³ (σ_k³ − σ_{k−1}³)/σ_ref³).
    #[test]
    fn distributions_interpolate_linearly_in_log_stress() {
        let w = weibull(3.0, 10e6, 1e-3, 1.0, 0.9e-3);
        let states = [
            point_state(1e6, &[(0.25, 4.0, Some(2.0))]),
            point_state(4e6, &[(0.25, 4.0, Some(1.0))]),
        ];
        let p = predict(
            &states,
            &w,
            FragmentPattern::TwoSpheres,
            &InitialGrading::Diameters(vec![1e-3]),
            &options(1e6, 8e6, 3.0 / 8f64.log10()),
        )
        .unwrap();
        let grid = [1e6, 2e6, 4e6, 8e6];
        for (g, s) in grid.iter().zip(&p.steps) {
            assert!((s.sigma_v_pa / g - 1.0).abs() < 1e-14);
        }
        let h = |f: f64, k: usize| {
            let prev = if k == 0 { 0.0 } else { grid[k - 1] };
            1.0 - (-(f.powi(3)) * (grid[k].powi(3) - prev.powi(3)) / 1e21).exp()
        };
        let weights_of_f2 = [1.0, 0.5, 0.0, 0.0];
        let mut never = 1.0;
        for (k, s) in p.steps.iter().enumerate() {
            let t = weights_of_f2[k];
            never *= 1.0 - (t * h(2.0, k) + (1.0 - t) * h(1.0, k));
            assert!(
                (s.crushed_fraction - (1.0 - never)).abs() < 1e-14,
                "step {k}: {} vs {}",
                s.crushed_fraction,
                1.0 - never
            );
        }
        assert_eq!(p.options.recorded_sigma_v_pa, vec![1e6, 4e6]);
    }

    /// The bin rules: the containing bin when it holds grains; else the non-empty bin nearest
    /// in ln I_d (smaller I_d on a tie), flagged as borrowed; beyond the listed bins the
    /// nearest non-empty one, flagged as out of range.
    #[test]
    fn bin_lookup_rules() {
        let edges = [(0.25, 0.5), (0.5, 2.0), (2.0, 4.0)];
        let full = [true, false, true];
        let at = |i_d: f64| lookup(&edges, &full, (0.25, 4.0), i_d);
        let l = |bin, out_of_range, borrowed| Lookup {
            bin,
            out_of_range,
            borrowed,
        };
        assert_eq!(at(0.3), l(0, false, false));
        assert_eq!(at(2.0), l(2, false, false));
        assert_eq!(at(0.1), l(0, true, false));
        assert_eq!(at(5.0), l(2, true, false));
        assert_eq!(at(0.6), l(0, false, true));
        assert_eq!(at(1.9), l(2, false, true));
        // ln(1/0.5) = ln(2/1): a tie goes to the smaller I_d.
        assert_eq!(at(1.0), l(0, false, true));
        // An empty end bin passes its out-of-range classes on to the nearest non-empty one.
        let first_empty = lookup(&edges, &[false, true, true], (0.25, 4.0), 0.1);
        assert_eq!(first_empty, l(1, true, false));
        // A gap between listed bins borrows like an empty bin.
        let gap = lookup(&[(0.25, 0.5), (1.0, 2.0)], &[true, true], (0.25, 2.0), 0.6);
        assert_eq!(gap, l(0, false, true));
    }

    /// In a prediction: a single-size sample whose own bin [0.9, 1.1) is empty borrows from
    /// [1.1, 1.2) (ln(1.1/1) < ln(1/0.9)), f = 1, not from [0.5, 0.9), f = 3; once d₅₀ has
    /// dropped to the fragments its I_d = 2^{1/3} ≈ 1.26 lies beyond the bins and takes the
    /// nearest, [1.1, 1.2) again. So the crushed fraction is the Weibull CDF at f = 1 all
    /// along, each step counts once as borrowed before the d₅₀ drop and once out of range after.
    #[test]
    fn nearest_bin_rules_in_a_prediction() {
        let w = weibull(3.0, 10e6, 1e-3, 1.0, 0.9e-3);
        let state = point_state(
            1e6,
            &[
                (0.5, 0.9, Some(3.0)),
                (0.9, 1.1, None),
                (1.1, 1.2, Some(1.0)),
            ],
        );
        let p = predict(
            &[state],
            &w,
            FragmentPattern::TwoSpheres,
            &InitialGrading::Diameters(vec![1e-3]),
            &options(1e6, 3e7, 10.0),
        )
        .unwrap();
        let mut d50_before = p.initial_d50_m;
        let (mut borrowed, mut out) = (0, 0);
        for s in &p.steps {
            let cdf = 1.0 - w.survival(s.sigma_v_pa, 1e-3);
            assert!((s.crushed_fraction - cdf).abs() < 1e-14);
            if d50_before == 1e-3 {
                borrowed += 1;
            } else {
                out += 1;
            }
            d50_before = s.d50_m;
        }
        assert!(borrowed > 0 && out > 0);
        assert_eq!(p.diagnostics.borrowed_bin_uses, borrowed);
        assert_eq!(p.diagnostics.out_of_range_uses, out);
    }

    /// Only the loading branch counts: a state at or below an earlier stress is skipped.
    #[test]
    fn unloading_states_are_skipped() {
        let s = |sigma| point_state(sigma, &[(0.25, 4.0, Some(1.0))]);
        let (prepared, sigmas, skipped) = prepare(
            &[s(1e6), s(4e6), s(2e6), s(4e6), s(8e6)],
            3.0,
            StatisticsSource::Histogram,
        )
        .unwrap();
        assert_eq!(sigmas, vec![1e6, 4e6, 8e6]);
        assert_eq!((prepared.len(), skipped), (3, 2));
    }

    /// Fit quadrature: the moments E[f^m] of a gamma (θ^m Γ(k+m)/Γ(k)) and a log-normal
    /// (exp(mμ + m²s²/2)), and with m = 1 the gamma hazard 1 − (1 + θx)^{−k}, also through a
    /// whole prediction's first step (x = σ/σ₀).
    #[test]
    fn fits_are_integrated_accurately() {
        let m = 3.3;
        for (k, theta) in [(0.3, 2.0), (4.0, 0.3), (150.0, 0.01)] {
            let n = fit_nodes(
                &Fit::Gamma {
                    shape: k,
                    scale: theta,
                },
                m,
            )
            .unwrap();
            let moment: f64 = n.f_pow_m.iter().zip(&n.weight).map(|(a, w)| a * w).sum();
            let exact = theta.powf(m) * (libm::lgamma(k + m) - libm::lgamma(k)).exp();
            assert!(
                (moment / exact - 1.0).abs() < 1e-10,
                "gamma {k}: {moment} vs {exact}"
            );
            let n1 = fit_nodes(
                &Fit::Gamma {
                    shape: k,
                    scale: theta,
                },
                1.0,
            )
            .unwrap();
            for x in [0.1, 1.0, 10.0] {
                let exact = 1.0 - (1.0 + theta * x).powf(-k);
                assert!((n1.hazard(x) - exact).abs() < 1e-12, "gamma {k}, x = {x}");
            }
        }
        for (mu, s) in [(0.1, 0.4), (-0.3, 1.2)] {
            let n = fit_nodes(&Fit::LogNormal { mu, sigma: s }, m).unwrap();
            let moment: f64 = n.f_pow_m.iter().zip(&n.weight).map(|(a, w)| a * w).sum();
            let exact = (m * mu + 0.5 * m * m * s * s).exp();
            assert!(
                (moment / exact - 1.0).abs() < 1e-10,
                "lognormal {s}: {moment} vs {exact}"
            );
        }
        let (k, theta) = (2.5, 0.4);
        let state = RecordedState {
            sigma_v_pa: 1e6,
            bins: vec![RecordedBin {
                i_d_low: 0.5,
                i_d_high: 2.0,
                histogram: Vec::new(),
                fit: Some(Fit::Gamma {
                    shape: k,
                    scale: theta,
                }),
            }],
        };
        let w = weibull(1.0, 10e6, 1e-3, 1.0, 0.5e-3);
        let p = predict(
            &[state],
            &w,
            FragmentPattern::TwoSpheres,
            &InitialGrading::Diameters(vec![1e-3]),
            &PredictionOptions {
                source: StatisticsSource::Fit,
                ..options(3e6, 3e6, 50.0)
            },
        )
        .unwrap();
        let exact = 1.0 - (1.0 + theta * 0.3).powf(-k);
        assert!((p.steps[0].crushed_fraction - exact).abs() < 1e-12);
        assert_eq!(p.options.statistics_source, StatisticsSource::Fit);
    }

    /// Histogram quadrature: a 0.1-wide bin is uniform over its width (m = 1:
    /// 1 − (e^{−f₁x} − e^{−f₂x})/((f₂ − f₁)x)), the open bin [10, ∞) is a point at 10, and
    /// counts weight the bins.
    #[test]
    fn histograms_are_integrated_as_uniform_bins() {
        let bin = |f_low, f_high, count| HistogramBin {
            f_low,
            f_high,
            count,
        };
        let n = histogram_nodes(&[bin(1.0, 1.1, 3.0), bin(10.0, f64::INFINITY, 1.0)], 1.0)
            .unwrap()
            .unwrap();
        for x in [0.3f64, 1.0, 3.0] {
            let uniform = 1.0 - ((-x).exp() - (-1.1 * x).exp()) / (0.1 * x);
            let exact = 0.75 * uniform + 0.25 * (1.0 - (-10.0 * x).exp());
            assert!((n.hazard(x) - exact).abs() < 1e-13, "x = {x}");
        }
        assert_eq!(histogram_nodes(&[bin(1.0, 1.1, 0.0)], 1.0), Ok(None));
        assert!(histogram_nodes(&[bin(1.0, 0.9, 1.0)], 1.0).is_err());
    }

    /// One step of a single-size sample with only d₀ breakable: the fragments land where the
    /// pattern puts them. Apollonian: two of d/2 (¼ of the mass) exactly 3 classes down on the
    /// 2^{−1/3} grid; six of d/3 (6/27) at q = 3 ln 3/ln 2 ≈ 4.755 classes, split 5 − q to
    /// class 4 and q − 4 to class 5; the rest, 1 − ¼ − 6/27, to fines (it passes every sieve).
    /// two-spheres and four-spheres move everything one class down their own grids.
    #[test]
    fn fragments_land_on_the_grid() {
        let w = weibull(3.0, 10e6, 1e-3, 1.0, 0.9e-3);
        let state = point_state(1e6, &[(0.25, 4.0, Some(1.0))]);
        let h = 1.0 - (-(0.5f64.powi(3))).exp();
        let run = |pattern| {
            predict(
                std::slice::from_ref(&state),
                &w,
                pattern,
                &InitialGrading::Diameters(vec![1e-3]),
                &options(5e6, 5e6, 50.0),
            )
            .unwrap()
        };
        let p = run(FragmentPattern::Apollonian);
        let s = &p.steps[0];
        let q = 3.0 * 3f64.ln() / 2f64.ln();
        let expected = [
            1.0 - h,
            0.0,
            0.0,
            0.25 * h,
            6.0 / 27.0 * (5.0 - q) * h,
            6.0 / 27.0 * (q - 4.0) * h,
        ];
        assert_eq!(s.class_mass.len(), 6);
        for (j, e) in expected.iter().enumerate() {
            assert!((s.class_mass[j] - e).abs() < 1e-15, "class {j}");
        }
        assert!((s.fines - (1.0 - 0.25 - 6.0 / 27.0) * h).abs() < 1e-15);
        assert!((p.percent_passing(0, &[1e-5])[0] - 100.0 * s.fines).abs() < 1e-12);
        for (pattern, ratio) in [
            (FragmentPattern::TwoSpheres, 0.5f64.cbrt()),
            (FragmentPattern::FourSpheres, 0.25f64.cbrt()),
        ] {
            let p = run(pattern);
            assert_eq!(p.options.size_classes_m, vec![1e-3, 1e-3 * ratio]);
            assert!((p.steps[0].class_mass[1] - h).abs() < 1e-15);
        }
    }

    /// The initial grading on the grid: a curve uniform in ln d over two class intervals gives
    /// ¼, ½, ¼ (each bit of mass split between its neighbouring classes linearly in ln d);
    /// two diameters d₀ and d₀ r^{1/4} give d₀³ to class 0 and (d₀r^{1/4})³ split ¾ : ¼.
    /// Passing counts a class at a sieve strictly above its diameter.
    #[test]
    fn initial_grading_maps_by_mass() {
        let r = 0.5f64.cbrt();
        let d0 = 2e-3;
        let curve = GradingCurve::new(vec![d0 * r * r, d0], vec![0.0, 100.0]).unwrap();
        let m = initial_masses(&InitialGrading::Curve(curve.clone()), d0, r);
        for (j, e) in [0.25, 0.5, 0.25].iter().enumerate() {
            assert!((m[j] - e).abs() < 1e-14, "{m:?}");
        }
        let d = [d0, d0 * r.powf(0.25)];
        let m = initial_masses(&InitialGrading::Diameters(d.to_vec()), d0, r);
        let total = d0.powi(3) + d[1].powi(3);
        assert!((m[0] - (d0.powi(3) + 0.75 * d[1].powi(3)) / total).abs() < 1e-15);
        assert!((m[1] - 0.25 * d[1].powi(3) / total).abs() < 1e-15);

        let state = point_state(1e6, &[(0.25, 4.0, Some(1.0))]);
        let p = predict(
            &[state],
            &silica(1e-4),
            FragmentPattern::TwoSpheres,
            &InitialGrading::Curve(curve),
            &options(1e3, 1e3, 50.0),
        )
        .unwrap();
        let pass = p.initial_percent_passing(&[d0 * r * 0.99, d0 * 0.99, d0, d0 * 1.01]);
        for (a, e) in pass.iter().zip([25.0, 75.0, 75.0, 100.0]) {
            assert!((a - e).abs() < 1e-10, "{pass:?}");
        }
        assert_eq!(p.initial_d50_m, d0 * r);
    }

    /// The row structs read the tables as the run writes them (header constants of io), and
    /// group into states by (stage, step) with bins sorted and fits parsed.
    #[test]
    fn states_from_the_two_tables() {
        let hist = format!(
            "{}\n0,100,1.0e6,1.0e0,1.26e0,0.1000,0.2000,3\n0,100,1.0e6,5.0e-1,6.3e-1,10.0000,inf,2\n\
             1,900,2.0e6,1.0e0,1.26e0,1.0000,1.1000,5\n",
            crate::io::output::HISTOGRAM_COLUMNS
        );
        let stats_row = |sigma: &str, lo: &str, hi: &str, step: u64, fit: &str| {
            format!("0,{step},{sigma},{lo},{hi},5,0,4.0,1.0,1.0,0.5,1.0,1.5,{fit},0,0,0,0\n")
        };
        let stats = format!(
            "{}\n{}{}",
            crate::io::output::STATS_COLUMNS,
            stats_row("1.0e6", "1.0e0", "1.26e0", 100, "gamma,3.0,0.5"),
            stats_row("1.0e6", "2.0e0", "2.52e0", 100, ",NaN,NaN"),
        );
        let h: Vec<HistogramRow> = csv::Reader::from_reader(hist.as_bytes())
            .deserialize()
            .collect::<Result<_, _>>()
            .unwrap();
        let s: Vec<StatsRow> = csv::Reader::from_reader(stats.as_bytes())
            .deserialize()
            .collect::<Result<_, _>>()
            .unwrap();
        let states = recorded_states(&h, &s);
        assert_eq!(states.len(), 2);
        assert_eq!(states[0].sigma_v_pa, 1e6);
        let lows: Vec<f64> = states[0].bins.iter().map(|b| b.i_d_low).collect();
        assert_eq!(lows, vec![0.5, 1.0, 2.0]);
        assert_eq!(states[0].bins[0].histogram[0].f_high, f64::INFINITY);
        assert_eq!(
            states[0].bins[1].fit,
            Some(Fit::Gamma {
                shape: 3.0,
                scale: 0.5
            })
        );
        assert_eq!(states[0].bins[2].fit, None);
        assert!(states[0].bins[2].histogram.is_empty());
        assert_eq!(states[1].bins[0].histogram[0].count, 5.0);
    }

    /// A typical prediction (50 steps per decade over 3 decades, 20 breakable classes, 8
    /// states of 12 bins with 100-bin histograms) has the grid it promises. Its speed is
    /// measured by `grainbreak predict` (docs/prediction.md), not asserted here.
    #[test]
    fn a_typical_prediction_has_its_grids() {
        let states = recorded_run(8);
        let curve = GradingCurve::new(vec![0.5e-3, 1e-3, 2e-3], vec![0.0, 40.0, 100.0]).unwrap();
        let d_min = 2e-3 * 0.5f64.cbrt().powi(20) * 1.01;
        for source in [StatisticsSource::Histogram, StatisticsSource::Fit] {
            let p = predict(
                &states,
                &silica(d_min),
                FragmentPattern::TwoSpheres,
                &InitialGrading::Curve(curve.clone()),
                &PredictionOptions {
                    source,
                    ..PredictionOptions::default()
                },
            )
            .unwrap();
            assert_eq!(p.steps.len(), 151);
            assert_eq!(p.options.breakable_classes, 20);
        }
    }
}
