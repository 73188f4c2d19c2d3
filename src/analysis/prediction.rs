//! The analytic prediction of crushing (SCIENCE.md §4): a population balance over size classes
//! driven by a measured `p(f | I_d)`, the Weibull strength and a fragment pattern, with no DEM.
//!
//! Owns the stress and size grids, the quadrature of `p(f | I_d)` and the cascade. Pure: the
//! caller builds [`RecordedState`]s from `f_histograms.csv` and `particle_stats.csv` (see
//! [`recorded_states`]) and writes the [`Prediction`]; nothing here reads or writes files. The
//! method and its conventions are in docs/prediction.md.

use crate::analysis::grading::GradingCurve;
use crate::analysis::statistics::Fit;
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

/// A row of `f_histograms.csv` (deserialises by column name).
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
pub struct HistogramRow {
    /// Stage number.
    pub stage: usize,
    /// Time step of the record.
    pub step: u64,
    /// Vertical stress, Pa.
    pub sigma_v_pa: f64,
    /// Lower `I_d` edge.
    pub i_d_low: f64,
    /// Upper `I_d` edge.
    pub i_d_high: f64,
    /// Lower `f` edge.
    pub f_low: f64,
    /// Upper `f` edge (`inf` for the last bin).
    pub f_high: f64,
    /// Grains in the bin.
    pub count: f64,
}

/// The columns of a `particle_stats.csv` row the prediction uses (others are ignored).
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
pub struct StatsRow {
    /// Stage number.
    pub stage: usize,
    /// Time step of the record.
    pub step: u64,
    /// Vertical stress, Pa.
    pub sigma_v_pa: f64,
    /// Lower `I_d` edge.
    pub i_d_low: f64,
    /// Upper `I_d` edge.
    pub i_d_high: f64,
    /// `gamma`, `lognormal` or empty.
    pub fit: String,
    /// Shape (gamma) or mean of `ln f` (lognormal).
    pub fit_param1: f64,
    /// Scale (gamma) or standard deviation of `ln f` (lognormal).
    pub fit_param2: f64,
}

/// The fit `particle_stats.csv` names by `fit, fit_param1, fit_param2` (the inverse of
/// [`Fit::columns`]); `None` for an empty name or non-finite parameters.
pub fn fit_from_columns(name: &str, p1: f64, p2: f64) -> Option<Fit> {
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
            count: r.count,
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

/// Histogram nodes: a closed bin is uniform over its width (3-point Gauss–Legendre), a
/// zero-width bin is a point, the open last bin `[f_low, ∞)` a point at `f_low`.
fn histogram_nodes(h: &[HistogramBin], m: f64) -> Result<Option<Nodes>, String> {
    let g = (0.6f64).sqrt();
    let mut pts = Vec::with_capacity(3 * h.len());
    for b in h {
        if !(b.f_low >= 0.0 && b.f_low.is_finite() && b.f_high >= b.f_low) {
            return Err(format!(
                "f bin [{}, {}) is not ordered and ≥ 0",
                b.f_low, b.f_high
            ));
        }
        if !(b.count >= 0.0 && b.count.is_finite()) {
            return Err(format!(
                "f bin [{}, {}) has count {}",
                b.f_low, b.f_high, b.count
            ));
        }
        if b.count == 0.0 {
            continue;
        }
        if b.f_high.is_infinite() || b.f_high == b.f_low {
            pts.push((b.f_low, b.count));
        } else {
            let (mid, half) = (0.5 * (b.f_low + b.f_high), 0.5 * (b.f_high - b.f_low));
            pts.push((mid - g * half, b.count * 5.0 / 18.0));
            pts.push((mid, b.count * 8.0 / 18.0));
            pts.push((mid + g * half, b.count * 5.0 / 18.0));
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
            let n = (20.0 * sigma / (sigma / 8.0).min(FIT_LOG_STEP)).ceil() as usize;
            for i in 0..=n {
                let z = -10.0 + 20.0 * i as f64 / n as f64;
                pts.push(((mu + sigma * z).exp(), (-0.5 * z * z).exp()));
            }
        }
        Fit::Gamma { shape: k, scale } => {
            if !(k > 0.0 && scale > 0.0 && k.is_finite() && scale.is_finite()) {
                return None;
            }
            let t_lo = (k * scale).ln() - (10.0 / k.sqrt() + 40.0 / k).min(25.0);
            let t_hi = (scale * (k + 10.0 * k.sqrt() + 40.0)).ln();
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
            nodes,
            range,
        });
    }
    if out.is_empty() {
        return Err(PredictionError::NoStates);
    }
    Ok((out, sigmas, skipped))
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
    if !(strength.d_min_m > 0.0) {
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
        InitialGrading::Curve(c) => c.sieve_m[c.percent_passing.partition_point(|&p| p < 100.0)],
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
    let non_empty: Vec<Vec<bool>> = prepared
        .iter()
        .map(|s| s.nodes.iter().map(Option::is_some).collect())
        .collect();
    // `survivors`: checked up to the previous stress; `pending`: newborns never checked;
    // `original`: initial mass never crushed.
    let mut survivors = mass;
    let mut pending = vec![0.0; n];
    let mut original = survivors.clone();
    let mut fines = 0.0;
    let mut d50 = initial_d50;
    let mut diag = Diagnostics {
        states_skipped: skipped,
        ..Diagnostics::default()
    };
    let mut steps = Vec::with_capacity(grid.len());
    let (mut h_surv, mut h_new) = (vec![0.0; n_break], vec![0.0; n_break]);
    let (mut out_of_range, mut borrowed) = (vec![false; n_break], vec![false; n_break]);
    let scatter = |c: f64, j: usize, into: &mut [f64], fines: &mut f64| {
        for &(off, share) in &targets {
            into[j + off] += c * share;
        }
        *fines += c * lost;
    };
    for (k, &sigma) in grid.iter().enumerate() {
        let sigma_prev = if k == 0 { 0.0 } else { grid[k - 1] };
        let weights = state_weights(&ln_sigma, sigma);
        let (sm, spm) = (sigma.powf(m), sigma_prev.powf(m));
        for j in 0..n_break {
            let s0m = strength.sigma0(d[j]).powf(m);
            let i_d = d[j] / d50;
            (h_surv[j], h_new[j]) = (0.0, 0.0);
            (out_of_range[j], borrowed[j]) = (false, false);
            for &(s, w) in &weights {
                let st = &prepared[s];
                let lk = lookup(&st.edges, &non_empty[s], st.range, i_d);
                let nodes = st.nodes[lk.bin]
                    .as_ref()
                    .expect("lookup picks a non-empty bin");
                h_surv[j] += w * nodes.hazard((sm - spm) / s0m);
                h_new[j] += w * nodes.hazard(sm / s0m);
                out_of_range[j] |= lk.out_of_range;
                borrowed[j] |= lk.borrowed;
            }
        }
        // Generation 0: the classes as they stand.
        let mut exposed = vec![false; n_break];
        let mut newborn = vec![0.0; n];
        for j in 0..n_break {
            exposed[j] = survivors[j] > 0.0 || pending[j] > 0.0;
            let from_survivors = survivors[j] * h_surv[j];
            let from_pending = pending[j] * h_new[j];
            survivors[j] += (pending[j] - from_pending) - from_survivors;
            pending[j] = 0.0;
            original[j] -= original[j] * h_surv[j];
            scatter(from_survivors + from_pending, j, &mut newborn, &mut fines);
        }
        // Cascade: newborns checked again at σ with σ_prev = 0.
        let mut generations = 0;
        loop {
            for j in n_break..n {
                survivors[j] += newborn[j];
                newborn[j] = 0.0;
            }
            if newborn[..n_break].iter().all(|&x| x == 0.0) {
                break;
            }
            if options
                .cascade_depth
                .is_some_and(|depth| generations >= depth)
            {
                for j in 0..n_break {
                    pending[j] += newborn[j];
                }
                break;
            }
            generations += 1;
            let mut next = vec![0.0; n];
            for j in 0..n_break {
                if newborn[j] == 0.0 {
                    continue;
                }
                exposed[j] = true;
                let crushed = newborn[j] * h_new[j];
                survivors[j] += newborn[j] - crushed;
                scatter(crushed, j, &mut next, &mut fines);
            }
            newborn = next;
        }
        for j in 0..n_break {
            if exposed[j] {
                diag.out_of_range_uses += out_of_range[j] as usize;
                diag.borrowed_bin_uses += borrowed[j] as usize;
            }
        }
        let class_mass: Vec<f64> = survivors.iter().zip(&pending).map(|(s, p)| s + p).collect();
        d50 = mass_median(&d, &class_mass);
        let uncascaded: f64 = pending.iter().sum();
        diag.max_generations = diag.max_generations.max(generations);
        diag.uncascaded_mass_max = diag.uncascaded_mass_max.max(uncascaded);
        diag.uncascaded_mass_final = uncascaded;
        steps.push(PredictionStep {
            sigma_v_pa: sigma,
            crushed_fraction: 1.0 - original.iter().sum::<f64>(),
            d50_m: d50,
            class_mass,
            fines,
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
