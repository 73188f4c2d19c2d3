//! The figures of a run (SCIENCE.md §6) and of a comparison of runs, built from the run's
//! tables and drawn with [`super::plot`]. Stresses are shown in MPa, sizes in mm.

use super::plot::{Axis, Band, Figure, PALETTE, Series, SeriesStyle, write_figure};
use crate::analysis::compression::CompressionAnalysis;
use crate::analysis::results::{GradingState, first_unloading};
use crate::analysis::statistics::fit_line;
use crate::analysis::tables::{CompressionRow, HistogramRow, PredictionRow, StatsRow};
use std::path::{Path, PathBuf};

/// A figure written to disk, for the report.
#[derive(Clone, Debug)]
pub struct FigureFile {
    /// File stem (`plots/<name>.png` and `.svg`).
    pub name: String,
    /// Caption.
    pub title: String,
    /// The PNG.
    pub png: PathBuf,
}

/// What the figures of one run are drawn from.
pub struct RunView<'a> {
    /// Legend name of the run.
    pub label: String,
    /// `compression.csv`.
    pub rows: &'a [CompressionRow],
    /// `grading.csv`, by state.
    pub gradings: &'a [GradingState],
    /// `particle_stats.csv`.
    pub stats: &'a [StatsRow],
    /// `f_histograms.csv`.
    pub histograms: &'a [HistogramRow],
    /// Compression-curve analysis.
    pub analysis: &'a CompressionAnalysis,
    /// The analytic prediction, when there is one.
    pub prediction: Option<&'a [PredictionRow]>,
}

fn mpa(s: f64) -> f64 {
    s / 1e6
}

fn axis(label: &str, log: bool) -> Axis {
    Axis {
        label: label.into(),
        log,
        range: None,
    }
}

fn series(label: impl Into<String>, points: Vec<(f64, f64)>, style: SeriesStyle) -> Series {
    Series {
        label: label.into(),
        points,
        style,
        color: None,
    }
}

fn colored(mut s: Series, c: (u8, u8, u8)) -> Series {
    s.color = Some(c);
    s
}

const SIGMA: &str = "vertical stress σ_v (MPa)";

/// Points of a curve, `(x, y)`.
type Points = Vec<(f64, f64)>;
/// A breakage index of a recorded state, and of a predicted one.
type Index = fn(&CompressionRow) -> Option<f64>;
type PredIndex = fn(&PredictionRow) -> Option<f64>;
/// Name, colour and the two selectors of a breakage index.
type BreakageSeries = (&'static str, (u8, u8, u8), Index, PredIndex);

/// Writes figures into a folder and keeps the list for the report.
struct Sink {
    dir: PathBuf,
    files: Vec<FigureFile>,
}

impl Sink {
    fn new(dir: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir)?;
        Ok(Sink {
            dir: dir.into(),
            files: Vec::new(),
        })
    }

    fn emit(&mut self, name: &str, fig: Figure) -> anyhow::Result<()> {
        let (png, _) = write_figure(&self.dir.join(name), &fig)?;
        self.files.push(FigureFile {
            name: name.into(),
            title: fig.title,
            png,
        });
        Ok(())
    }
}

/// Loading and unloading branches as `(σ_v MPa, y)`; the unloading branch starts at the peak.
fn branches(
    rows: &[CompressionRow],
    y: impl Fn(&CompressionRow) -> Option<f64>,
) -> (Points, Points) {
    let k = first_unloading(rows);
    let pts = |rs: &[CompressionRow]| -> Vec<(f64, f64)> {
        rs.iter()
            .filter_map(|r| y(r).map(|v| (mpa(r.sigma_v_pa), v)))
            .collect()
    };
    let load = pts(&rows[..k]);
    let mut unload = pts(&rows[k..]);
    if !unload.is_empty()
        && let Some(&p) = load.last()
    {
        unload.insert(0, p);
    }
    (load, unload)
}

fn with_branches(
    out: &mut Vec<Series>,
    label: &str,
    rows: &[CompressionRow],
    y: impl Fn(&CompressionRow) -> Option<f64>,
    color: Option<(u8, u8, u8)>,
) {
    let (load, unload) = branches(rows, y);
    let sep = if label.is_empty() { "" } else { ", " };
    let mut a = series(
        format!("{label}{sep}loading"),
        load,
        SeriesStyle::LinePoints,
    );
    a.color = color;
    out.push(a);
    if !unload.is_empty() {
        let mut b = series(
            format!("{label}{sep}unloading"),
            unload,
            SeriesStyle::Dashed,
        );
        b.color = color;
        out.push(b);
    }
}

/// The normal compression line fitted in `log e – log σ_v`, drawn over its fit range.
fn ncl_line(rows: &[CompressionRow], a: &CompressionAnalysis) -> Option<Series> {
    let (lo, hi) = (a.ncl_fit_low_pa?, a.ncl_fit_high_pa?);
    let k = first_unloading(rows);
    let (x, y): (Vec<f64>, Vec<f64>) = rows[..k]
        .iter()
        .filter(|r| r.sigma_v_pa >= lo && r.sigma_v_pa <= hi && r.void_ratio > 0.0)
        .map(|r| (r.sigma_v_pa.log10(), r.void_ratio.log10()))
        .unzip();
    let l = fit_line(&x, &y)?;
    let e = |s: f64| 10f64.powf(l.intercept + l.slope * s.log10());
    Some(colored(
        series(
            format!("NCL fit: slope {:.3}", -l.slope),
            vec![(mpa(lo), e(lo)), (mpa(hi), e(hi))],
            SeriesStyle::Dashed,
        ),
        (200, 30, 30),
    ))
}

/// A state's label: its stress, and "unl." on unloading.
fn state_label(rows: &[CompressionRow], stage: usize, step: u64, sigma: f64) -> String {
    let k = first_unloading(rows);
    let unl = rows
        .iter()
        .position(|r| r.stage == stage && r.step == step)
        .is_some_and(|i| i >= k);
    format!("{:.3} MPa{}", mpa(sigma), if unl { " (unl.)" } else { "" })
}

/// Distinct states of the stats table, in order: (stage, step, σ_v).
fn stat_states(stats: &[StatsRow]) -> Vec<(usize, u64, f64)> {
    let mut out: Vec<(usize, u64, f64)> = Vec::new();
    for s in stats {
        if out.last().is_none_or(|l| (l.0, l.1) != (s.stage, s.step)) {
            out.push((s.stage, s.step, s.sigma_v_pa));
        }
    }
    out
}

/// Distinct `I_d` bins of the stats table, by lower edge.
fn bins(stats: &[StatsRow]) -> Vec<(f64, f64)> {
    let mut b: Vec<(f64, f64)> = stats.iter().map(|s| (s.i_d_low, s.i_d_high)).collect();
    b.sort_by(|x, y| x.0.total_cmp(&y.0));
    b.dedup();
    b
}

/// Up to three states for the `p(f | I_d)` figures: the first, the first with crushing and the
/// last loading state.
fn chosen_states(v: &RunView) -> Vec<(usize, u64, f64)> {
    let states = stat_states(v.stats);
    let k = first_unloading(v.rows);
    let loading: Vec<_> = states
        .iter()
        .copied()
        .filter(|&(st, sp, _)| {
            v.rows
                .iter()
                .position(|r| r.stage == st && r.step == sp)
                .is_some_and(|i| i < k)
        })
        .collect();
    let mut chosen = Vec::new();
    if let Some(&f) = loading.first() {
        chosen.push(f);
    }
    let crushing = v.rows[..k].iter().find(|r| r.n_crushed > 0);
    if let Some(c) = crushing
        && let Some(&s) = loading.iter().find(|s| (s.0, s.1) == (c.stage, c.step))
    {
        chosen.push(s);
    }
    if let Some(&l) = loading.last() {
        chosen.push(l);
    }
    chosen.dedup();
    chosen
}

/// Bins with fewer grains are left out of the `p(f | I_d)` figures: their histograms are noise.
const MIN_GRAINS_FOR_DENSITY: usize = 20;

/// Width of the `f` classes of the `p(f | I_d)` figures (the table's 0.1 is too fine to read).
const DENSITY_WIDTH: f64 = 0.25;

/// Probability density of `f` on classes of [`DENSITY_WIDTH`] from 0 to the largest finite
/// `f`, empty classes drawn at 0, as a step line.
fn density(h: &[&HistogramRow], total: usize) -> Vec<(f64, f64)> {
    let top = h
        .iter()
        .filter(|r| r.f_high.is_finite())
        .map(|r| r.f_high)
        .fold(0.0, f64::max);
    let n = (top / DENSITY_WIDTH).ceil() as usize;
    let mut counts = vec![0usize; n];
    for r in h.iter().filter(|r| r.f_high.is_finite()) {
        let k = ((0.5 * (r.f_low + r.f_high)) / DENSITY_WIDTH) as usize;
        counts[k.min(n.saturating_sub(1))] += r.count;
    }
    let mut pts = Vec::with_capacity(2 * n);
    for (k, &c) in counts.iter().enumerate() {
        let y = c as f64 / (total as f64 * DENSITY_WIDTH);
        pts.push((k as f64 * DENSITY_WIDTH, y));
        pts.push(((k + 1) as f64 * DENSITY_WIDTH, y));
    }
    pts
}

/// Writes every figure of a run into `plots` and returns them in report order.
pub fn write_run_figures(plots: &Path, v: &RunView) -> anyhow::Result<Vec<FigureFile>> {
    let mut sink = Sink::new(plots)?;
    let fig = |title: &str, x: Axis, y: Axis, series: Vec<Series>| Figure {
        title: title.into(),
        x,
        y,
        series,
        bands: Vec::new(),
    };

    let mut s = Vec::new();
    with_branches(&mut s, "", v.rows, |r| Some(r.void_ratio), None);
    sink.emit(
        "compression",
        fig(
            "Compression curve",
            axis(SIGMA, true),
            axis("void ratio e", false),
            s,
        ),
    )?;

    let mut s = Vec::new();
    with_branches(&mut s, "", v.rows, |r| Some(r.void_ratio), None);
    s.extend(ncl_line(v.rows, v.analysis));
    sink.emit(
        "compression_loglog",
        fig(
            "log e – log σ_v with the normal compression line",
            axis(SIGMA, true),
            axis("void ratio e (log)", true),
            s,
        ),
    )?;

    let n = v.gradings.len().max(2) as f64 - 1.0;
    let s: Vec<Series> = v
        .gradings
        .iter()
        .enumerate()
        .map(|(k, g)| {
            // Blue to red with the state, so the curves read in order of loading.
            let t = k as f64 / n;
            let shade = ((40.0 + 200.0 * t) as u8, 60, (230.0 - 200.0 * t) as u8);
            let mut c = series(
                state_label(v.rows, g.stage, g.step, g.sigma_v_pa),
                g.sieve_m
                    .iter()
                    .zip(&g.percent_passing)
                    .map(|(&d, &p)| (d * 1e3, p))
                    .collect(),
                SeriesStyle::Line,
            );
            c.color = Some(shade);
            c
        })
        .collect();
    sink.emit(
        "grading",
        fig(
            "Grading at each recorded state",
            axis("sieve size (mm)", true),
            axis("mass passing (%)", false),
            s,
        ),
    )?;

    let mut s = Vec::new();
    let load = &v.rows[..first_unloading(v.rows)];
    let dem = |y: Index| -> Points {
        load.iter()
            .filter_map(|r| y(r).map(|b| (mpa(r.sigma_v_pa), b)))
            .collect()
    };
    let indices: [BreakageSeries; 2] = [
        ("B_r (Hardin)", PALETTE[0], |r| r.br_hardin, |r| r.br_hardin),
        ("B_r* (Einav)", PALETTE[1], |r| r.br_einav, |r| r.br_einav),
    ];
    for (name, color, y, _) in indices {
        s.push(colored(
            series(format!("{name}, DEM"), dem(y), SeriesStyle::LinePoints),
            color,
        ));
    }
    if let Some(p) = v.prediction {
        for (name, color, _, y) in indices {
            let pts = p
                .iter()
                .filter_map(|r| y(r).map(|b| (mpa(r.sigma_v_pa), b)))
                .collect();
            s.push(colored(
                series(format!("{name}, prediction"), pts, SeriesStyle::Dashed),
                color,
            ));
        }
    }
    sink.emit(
        "breakage",
        fig(
            "Relative breakage: DEM and analytic prediction",
            axis(SIGMA, true),
            axis("relative breakage", false),
            s,
        ),
    )?;

    let mut s = vec![series(
        "DEM",
        dem(|r| Some(r.crushed_fraction)),
        SeriesStyle::LinePoints,
    )];
    if let Some(p) = v.prediction {
        s.push(series(
            "prediction",
            p.iter()
                .map(|r| (mpa(r.sigma_v_pa), r.crushed_fraction))
                .collect(),
            SeriesStyle::Dashed,
        ));
    }
    sink.emit(
        "crushed_fraction",
        fig(
            "Crushed mass fraction",
            axis(SIGMA, true),
            axis("crushed fraction", false),
            s,
        ),
    )?;

    let all_bins = bins(v.stats);
    for (n, (stage, step, sigma)) in chosen_states(v).into_iter().enumerate() {
        let s: Vec<Series> = all_bins
            .iter()
            .filter_map(|&(lo, hi)| {
                let h: Vec<&HistogramRow> = v
                    .histograms
                    .iter()
                    .filter(|h| h.stage == stage && h.step == step && h.i_d_low == lo)
                    .collect();
                let total: usize = h.iter().map(|h| h.count).sum();
                (total >= MIN_GRAINS_FOR_DENSITY).then(|| {
                    series(
                        format!("I_d {lo:.3}–{hi:.3} ({total} grains)"),
                        density(&h, total),
                        SeriesStyle::Line,
                    )
                })
            })
            .collect();
        sink.emit(
            &format!("f_distribution_{}", n + 1),
            fig(
                &format!("p(f | I_d) at σ_v = {:.3} MPa", mpa(sigma)),
                axis("f = σ_t / σ_v", false),
                axis("probability density", false),
                s,
            ),
        )?;
    }

    let states = stat_states(v.stats);
    let s: Vec<Series> = all_bins
        .iter()
        .filter_map(|&(lo, hi)| {
            let pts: Vec<(f64, f64)> = v
                .stats
                .iter()
                .filter(|r| r.i_d_low == lo && r.stage > 0)
                .filter(|r| {
                    states
                        .iter()
                        .position(|s| (s.0, s.1) == (r.stage, r.step))
                        .is_some_and(|i| i > 0)
                })
                .map(|r| (mpa(r.sigma_v_pa), r.p_crush))
                .collect();
            pts.iter()
                .any(|p| p.1 > 0.0)
                .then(|| series(format!("I_d {lo:.3}–{hi:.3}"), pts, SeriesStyle::LinePoints))
        })
        .collect();
    sink.emit(
        "crushing_probability",
        fig(
            "Crushing probability per I_d bin since the previous state",
            axis(SIGMA, true),
            axis("fraction of the bin crushed", false),
            s,
        ),
    )?;

    let mut s = Vec::new();
    with_branches(&mut s, "", v.rows, |r| Some(r.k0), None);
    sink.emit(
        "k0",
        fig(
            "Lateral stress ratio K₀",
            axis(SIGMA, true),
            axis("K₀ = σ_h / σ_v", false),
            s,
        ),
    )?;
    Ok(sink.files)
}

/// One run of a comparison, with the spread of its seeds when it stands for several.
pub struct ComparedRun<'a> {
    /// Legend name.
    pub label: String,
    /// Its runs (one per seed): `compression.csv` rows, gradings, stats.
    pub seeds: Vec<RunView<'a>>,
}

/// Mean and range over seeds of `y` at each loading state (seeds matched by state index).
fn seed_band(
    c: &ComparedRun,
    y: impl Fn(&CompressionRow) -> Option<f64>,
) -> (Vec<(f64, f64)>, Option<Band>) {
    let loads: Vec<&[CompressionRow]> = c
        .seeds
        .iter()
        .map(|v| &v.rows[..first_unloading(v.rows)])
        .collect();
    let n = loads.iter().map(|l| l.len()).min().unwrap_or(0);
    let (mut mean, mut bx, mut lo, mut hi) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for k in 0..n {
        let vals: Vec<(f64, f64)> = loads
            .iter()
            .filter_map(|l| y(&l[k]).map(|v| (l[k].sigma_v_pa, v)))
            .collect();
        if vals.is_empty() {
            continue;
        }
        let s = vals.iter().map(|v| v.0).sum::<f64>() / vals.len() as f64;
        let m = vals.iter().map(|v| v.1).sum::<f64>() / vals.len() as f64;
        mean.push((mpa(s), m));
        bx.push(mpa(s));
        lo.push(vals.iter().map(|v| v.1).fold(f64::INFINITY, f64::min));
        hi.push(vals.iter().map(|v| v.1).fold(f64::NEG_INFINITY, f64::max));
    }
    let band = (c.seeds.len() > 1).then(|| Band {
        label: String::new(),
        x: bx,
        lower: lo,
        upper: hi,
        color: None,
    });
    (mean, band)
}

/// Laboratory data overlaid on a comparison.
pub struct LabOverlay<'a> {
    /// Compression curve `(σ_v Pa, e)`.
    pub curve: &'a [(f64, f64)],
    /// Grading `(sieve m, percent passing)`, if given.
    pub grading: Option<&'a [(f64, f64)]>,
}

/// Writes the comparison figures of several runs (each with its seeds as a band) into `plots`.
pub fn write_comparison_figures(
    plots: &Path,
    runs: &[ComparedRun],
    lab: Option<&LabOverlay>,
) -> anyhow::Result<Vec<FigureFile>> {
    let mut sink = Sink::new(plots)?;
    let palette = |k: usize| PALETTE[k % PALETTE.len()];
    let banded = |title: &str,
                  ylabel: &str,
                  ylog: bool,
                  y: &dyn Fn(&CompressionRow) -> Option<f64>,
                  lab_pts: Option<Vec<(f64, f64)>>| {
        let mut series_v = Vec::new();
        let mut bands = Vec::new();
        for (k, c) in runs.iter().enumerate() {
            let (mean, band) = seed_band(c, y);
            let n = c.seeds.len();
            let label = if n > 1 {
                format!("{} (mean of {n} seeds, band = range)", c.label)
            } else {
                c.label.clone()
            };
            series_v.push(colored(
                series(label, mean, SeriesStyle::LinePoints),
                palette(k),
            ));
            if let Some(mut b) = band {
                b.color = Some(palette(k));
                bands.push(b);
            }
        }
        if let Some(p) = lab_pts {
            series_v.push(colored(
                series("laboratory", p, SeriesStyle::Points),
                (0, 0, 0),
            ));
        }
        Figure {
            title: title.into(),
            x: axis(SIGMA, true),
            y: axis(ylabel, ylog),
            series: series_v,
            bands,
        }
    };
    let lab_e = lab.map(|l| l.curve.iter().map(|&(s, e)| (mpa(s), e)).collect());
    sink.emit(
        "compare_compression",
        banded(
            "Compression curves (loading)",
            "void ratio e",
            false,
            &|r| Some(r.void_ratio),
            lab_e,
        ),
    )?;
    sink.emit(
        "compare_breakage",
        banded(
            "Hardin's relative breakage B_r",
            "B_r",
            false,
            &|r| r.br_hardin,
            None,
        ),
    )?;
    sink.emit(
        "compare_k0",
        banded("K₀ on loading", "K₀", false, &|r| Some(r.k0), None),
    )?;

    let mut s = Vec::new();
    for (k, c) in runs.iter().enumerate() {
        if let Some(v) = c.seeds.first() {
            for (g, style) in [
                (v.gradings.first(), SeriesStyle::Dashed),
                (last_loading_grading(v), SeriesStyle::Line),
            ] {
                if let Some(g) = g {
                    s.push(colored(
                        series(
                            format!("{} at {:.3} MPa", c.label, mpa(g.sigma_v_pa)),
                            g.sieve_m
                                .iter()
                                .zip(&g.percent_passing)
                                .map(|(&d, &p)| (d * 1e3, p))
                                .collect(),
                            style,
                        ),
                        palette(k),
                    ));
                }
            }
        }
    }
    if let Some(g) = lab.and_then(|l| l.grading) {
        s.push(colored(
            series(
                "laboratory",
                g.iter().map(|&(d, p)| (d * 1e3, p)).collect(),
                SeriesStyle::LinePoints,
            ),
            (0, 0, 0),
        ));
    }
    sink.emit(
        "compare_grading",
        Figure {
            title: "Gradings: initial (dashed) and at the largest stress (first seed)".into(),
            x: axis("sieve size (mm)", true),
            y: axis("mass passing (%)", false),
            series: s,
            bands: Vec::new(),
        },
    )?;

    // Per-bin crushing probability against I_d over the loading: the grains that crushed over
    // the grains that were there, each state weighted by the bin's count at the state before.
    let s: Vec<Series> = runs
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let mut per_bin: Vec<(f64, f64, f64)> = Vec::new(); // (I_d mid, crushed, at risk)
            for v in &c.seeds {
                let loading = &v.rows[..first_unloading(v.rows)];
                let states = stat_states(v.stats);
                for w in states.windows(2) {
                    let (prev, now) = (w[0], w[1]);
                    if !loading.iter().any(|r| (r.stage, r.step) == (now.0, now.1)) {
                        continue;
                    }
                    for r in v
                        .stats
                        .iter()
                        .filter(|r| (r.stage, r.step) == (now.0, now.1))
                    {
                        let at_risk = v
                            .stats
                            .iter()
                            .find(|q| {
                                (q.stage, q.step) == (prev.0, prev.1) && q.i_d_low == r.i_d_low
                            })
                            .map_or(0.0, |q| q.count as f64);
                        if at_risk == 0.0 {
                            continue;
                        }
                        let mid = (r.i_d_low * r.i_d_high).sqrt();
                        match per_bin.iter_mut().find(|b| b.0 == mid) {
                            Some(e) => {
                                e.1 += r.p_crush * at_risk;
                                e.2 += at_risk;
                            }
                            None => per_bin.push((mid, r.p_crush * at_risk, at_risk)),
                        }
                    }
                }
            }
            per_bin.sort_by(|a, b| a.0.total_cmp(&b.0));
            colored(
                series(
                    c.label.clone(),
                    per_bin.into_iter().map(|b| (b.0, b.1 / b.2)).collect(),
                    SeriesStyle::LinePoints,
                ),
                palette(k),
            )
        })
        .collect();
    sink.emit(
        "compare_crushing_probability",
        Figure {
            title:
                "Crushing probability per state against I_d (loading, weighted by grains at risk)"
                    .into(),
            x: axis("diameter index I_d = d / d50", true),
            y: axis("fraction of the bin's grains crushed per state", false),
            series: s,
            bands: Vec::new(),
        },
    )?;
    Ok(sink.files)
}

/// The grading at the largest loading stress.
pub fn last_loading_grading<'a>(v: &RunView<'a>) -> Option<&'a GradingState> {
    let k = first_unloading(v.rows);
    let last = v.rows[..k].last()?;
    v.gradings
        .iter()
        .find(|g| g.stage == last.stage && g.step == last.step)
}
