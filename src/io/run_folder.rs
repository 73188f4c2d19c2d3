//! A finished (or stopped) run folder read back, and every derived result written from it:
//! the derived columns of `compression.csv`, the compression-curve analysis in
//! `summary.json`, the analytic prediction in `prediction/`, the plots and `report.html`.
//! The run calls [`derive_all`] when it ends and `grainbreak analyze` calls it on any folder,
//! so both write the same files the same way.

use super::figures::{RunView, write_run_figures};
use super::report::{Block, num, write_report};
use super::tables::{read_rows, write_rows};
use crate::analysis::compression::CompressionAnalysis;
use crate::analysis::grading::GradingCurve;
use crate::analysis::prediction::{InitialGrading, Prediction, predict, recorded_states};
use crate::analysis::results::{
    BreakageSettings, GradingState, analyze_rows, derive_compression_columns, grading_states,
    prediction_tables,
};
use crate::analysis::tables::{CompressionRow, GradingRow, HistogramRow, PredictionRow, StatsRow};
use crate::crushing::criterion::Criterion;
use crate::protocol::config::Config;
use anyhow::Context;
use std::path::{Path, PathBuf};

/// The measured tables of a run folder.
pub struct RunTables {
    /// The folder.
    pub dir: PathBuf,
    /// Its `config.toml`.
    pub config: Config,
    /// `compression.csv`.
    pub rows: Vec<CompressionRow>,
    /// `grading.csv`, by state.
    pub gradings: Vec<GradingState>,
    /// `particle_stats.csv` (empty for an uncrushable run).
    pub stats: Vec<StatsRow>,
    /// `f_histograms.csv`.
    pub histograms: Vec<HistogramRow>,
}

/// Reads a table that may legitimately hold no rows (an uncrushable run): an empty file or a
/// header alone gives no rows; a missing file is an error.
fn read_optional<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<Vec<T>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    if text.lines().filter(|l| !l.trim().is_empty()).count() <= 1 {
        return Ok(Vec::new());
    }
    Ok(read_rows(path, |_| Ok(()))?)
}

/// The breakage settings a config describes.
pub fn breakage_settings(c: &Config) -> BreakageSettings {
    BreakageSettings {
        lower_size_m: c.analysis.lower_size_m(c.crushing.d_min_m),
        ultimate_fractal_dimension: c.analysis.ultimate_fractal_dimension,
    }
}

impl RunTables {
    /// Reads a run folder; errors name the file (and line) that is missing or bad.
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let cfg_path = dir.join("config.toml");
        if !cfg_path.exists() {
            anyhow::bail!(
                "{} is not a grainbreak run folder: it has no config.toml",
                dir.display()
            );
        }
        let config = super::read_config(&cfg_path)?;
        let rows: Vec<CompressionRow> = read_rows(&dir.join("compression.csv"), |_| Ok(()))?;
        let grading_rows: Vec<GradingRow> =
            read_rows(&dir.join("grading.csv"), |r: &GradingRow| {
                crate::io::tables::finite(&[
                    ("sieve_m", r.sieve_m),
                    ("percent_passing", r.percent_passing),
                ])
            })?;
        let gradings = grading_states(&grading_rows)
            .map_err(|e| anyhow::anyhow!("{}: {e}", dir.join("grading.csv").display()))?;
        Ok(RunTables {
            dir: dir.into(),
            stats: read_optional(&dir.join("particle_stats.csv"))?,
            histograms: read_optional(&dir.join("f_histograms.csv"))?,
            config,
            rows,
            gradings,
        })
    }

    /// Sieves of the run (those of its first grading).
    pub fn sieves(&self) -> &[f64] {
        self.gradings.first().map_or(&[], |g| &g.sieve_m[..])
    }
}

/// What [`derive_all`] found.
pub struct Derived {
    /// The compression-curve analysis.
    pub analysis: CompressionAnalysis,
    /// The prediction's rows, when the run crushes and has statistics.
    pub prediction: Option<Vec<PredictionRow>>,
    /// Why there is no prediction, when there is none.
    pub no_prediction: Option<String>,
}

/// The prediction of a run from its own statistics, initial grading and config.
pub fn run_prediction(
    config: &Config,
    stats: &[StatsRow],
    histograms: &[HistogramRow],
    initial: &GradingState,
) -> anyhow::Result<Prediction> {
    // Tables of older runs may hold 99.99999999999999 % or 100.00000000000001 % at the top
    // (rounding of the mass sums): that is 100.
    let passing = initial
        .percent_passing
        .iter()
        .map(|&p| {
            if (p - 100.0).abs() < 1e-9 {
                100.0
            } else {
                p.clamp(0.0, 100.0)
            }
        })
        .collect();
    let curve = GradingCurve::new(initial.sieve_m.clone(), passing)
        .map_err(|e| anyhow::anyhow!("initial grading: {e}"))?;
    Ok(predict(
        &recorded_states(histograms, stats),
        &config.crushing.strength(),
        config.crushing.pattern,
        &InitialGrading::Curve(curve),
        &config.analysis.prediction,
    )?)
}

/// Writes `prediction.csv`, `prediction_grading.csv` and `prediction.json` into `out`.
pub fn write_prediction(
    out: &Path,
    p: &Prediction,
    sieves: &[f64],
    settings: &BreakageSettings,
    statistics_source: &str,
    seconds: f64,
) -> anyhow::Result<Vec<PredictionRow>> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let (rows, grading) = prediction_tables(p, sieves, settings);
    write_rows(&out.join("prediction.csv"), &rows)?;
    write_rows(&out.join("prediction_grading.csv"), &grading)?;
    let json = serde_json::json!({
        "statistics_file": statistics_source,
        "options": p.options,
        "diagnostics": p.diagnostics,
        "initial_d50_m": p.initial_d50_m,
        "breakage": settings,
        "sieves_m": sieves,
        "wall_seconds": seconds,
    });
    super::atomic::write_bytes_atomic(
        &out.join("prediction.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    Ok(rows)
}

/// Recomputes and writes every derived result of the run folder `dir` from its measured files.
/// It rewrites only derived files: the derived columns of `compression.csv`, the analysis keys
/// of `summary.json`, `prediction/`, `plots/` and `report.html`.
pub fn derive_all(dir: &Path, plots: bool) -> anyhow::Result<Derived> {
    let mut t = RunTables::load(dir)?;
    let settings = breakage_settings(&t.config);
    derive_compression_columns(&mut t.rows, &t.gradings, &settings);
    write_rows(&dir.join("compression.csv"), &t.rows)?;
    let analysis = analyze_rows(&t.rows);

    let (prediction, no_prediction) = if t.config.crushing.criterion == Criterion::None {
        (None, Some("the run is uncrushable".to_string()))
    } else if t.stats.is_empty() {
        (None, Some("particle_stats.csv has no rows".to_string()))
    } else {
        let started = std::time::Instant::now();
        match t
            .gradings
            .first()
            .context("grading.csv has no state")
            .and_then(|g| run_prediction(&t.config, &t.stats, &t.histograms, g))
        {
            Ok(p) => {
                let secs = started.elapsed().as_secs_f64();
                let rows = write_prediction(
                    &dir.join("prediction"),
                    &p,
                    t.sieves(),
                    &settings,
                    "particle_stats.csv, f_histograms.csv",
                    secs,
                )?;
                (Some(rows), None)
            }
            Err(e) => (None, Some(format!("{e:#}"))),
        }
    };

    let summary_path = dir.join("summary.json");
    let mut summary: serde_json::Value = match std::fs::read_to_string(&summary_path) {
        Ok(s) => serde_json::from_str(&s)
            .with_context(|| format!("{} is not valid JSON", summary_path.display()))?,
        Err(_) => serde_json::json!({}),
    };
    if let (Some(obj), serde_json::Value::Object(a)) =
        (summary.as_object_mut(), serde_json::to_value(analysis)?)
    {
        obj.extend(a);
        obj.insert(
            "prediction_error".into(),
            serde_json::to_value(&no_prediction)?,
        );
    }
    super::atomic::write_bytes_atomic(
        &summary_path,
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;

    if plots {
        let view = RunView {
            label: dir.display().to_string(),
            rows: &t.rows,
            gradings: &t.gradings,
            stats: &t.stats,
            histograms: &t.histograms,
            analysis: &analysis,
            prediction: prediction.as_deref(),
        };
        let figures = write_run_figures(&dir.join("plots"), &view)?;
        let blocks = run_report(&t, &summary, &analysis, prediction.as_deref(), figures);
        write_report(
            &dir.join("report.html"),
            "grainbreak oedometer test",
            &blocks,
        )?;
    }
    Ok(Derived {
        analysis,
        prediction,
        no_prediction,
    })
}

fn run_report(
    t: &RunTables,
    summary: &serde_json::Value,
    a: &CompressionAnalysis,
    prediction: Option<&[PredictionRow]>,
    figures: Vec<super::figures::FigureFile>,
) -> Vec<Block> {
    let g = |k: &str| summary.get(k).and_then(|v| v.as_f64());
    let mpa = |v: Option<f64>| num(v.map(|x| x / 1e6));
    let mm = |v: Option<f64>| num(v.map(|x| x * 1e3));
    let first = t.rows.first();
    let peak = t
        .rows
        .iter()
        .max_by(|x, y| x.sigma_v_pa.total_cmp(&y.sigma_v_pa));
    let mut blocks = vec![
        Block::Paragraph(format!(
            "Run folder {}. {} grains, criterion {}, pattern {}, seed {}. Completed: {}.",
            t.dir.display(),
            t.config.sample.n_particles,
            serde_json::to_value(t.config.crushing.criterion)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default(),
            t.config.crushing.pattern.name(),
            t.config.solver.seed,
            summary
                .get("completed")
                .map_or("unknown".into(), |v| v.to_string())
        )),
        Block::Heading("Key numbers".into()),
        Block::KeyValues(vec![
            (
                "initial void ratio".into(),
                num(first.map(|r| r.void_ratio)),
            ),
            (
                "void ratio at the largest stress (geometric; nominal)".into(),
                format!(
                    "{}; {}",
                    num(peak.map(|r| r.void_ratio)),
                    num(peak.map(|r| r.void_ratio_nominal))
                ),
            ),
            (
                "hidden volume, largest of the records (% of the solid)".into(),
                num(t
                    .rows
                    .iter()
                    .map(|r| 100.0 * r.hidden_volume_fraction)
                    .reduce(f64::max)),
            ),
            (
                "lost fines at a solid fraction of 0.6 / voids of the skeleton".into(),
                match summary.pointer("/volume/lost_fines_to_voids").and_then(|v| v.as_f64()) {
                    Some(x) if x > 1.0 => format!("{} (over 1: the fines could not fit)", num(Some(x))),
                    x => num(x),
                },
            ),
            ("largest σ_v (MPa)".into(), mpa(peak.map(|r| r.sigma_v_pa))),
            (
                "yield stress, max curvature (MPa)".into(),
                mpa(a.yield_stress_pa),
            ),
            (
                "yield stress, Casagrande (MPa)".into(),
                mpa(a.yield_stress_casagrande_pa),
            ),
            ("compression index C_c".into(), num(a.compression_index)),
            ("swelling index C_s".into(), num(a.swelling_index)),
            (
                "NCL slope in log e – log σ_v".into(),
                format!(
                    "{} (fit {}–{} MPa)",
                    num(a.ncl_log_slope),
                    mpa(a.ncl_fit_low_pa),
                    mpa(a.ncl_fit_high_pa)
                ),
            ),
            ("K₀ before yield".into(), num(a.k0_before_yield)),
            ("K₀ after yield".into(), num(a.k0_after_yield)),
            ("K₀ on unloading".into(), num(a.k0_unloading)),
            ("crushing events".into(), num(g("n_crush_events"))),
            (
                "original grains crushed".into(),
                num(g("n_original_grains_crushed")),
            ),
            (
                "d50 initial → at the largest stress (mm)".into(),
                format!(
                    "{} → {}",
                    mm(first.and_then(|r| r.d50_m)),
                    mm(peak.and_then(|r| r.d50_m))
                ),
            ),
            (
                "B_r (Hardin) at the largest stress".into(),
                num(peak.and_then(|r| r.br_hardin)),
            ),
            (
                "B_r* (Einav) at the largest stress".into(),
                num(peak.and_then(|r| r.br_einav)),
            ),
            (
                "B_r predicted at the same stress".into(),
                num(prediction.and_then(|p| {
                    let s = peak?.sigma_v_pa;
                    p.iter()
                        .min_by(|x, y| {
                            (x.sigma_v_pa / s)
                                .ln()
                                .abs()
                                .total_cmp(&(y.sigma_v_pa / s).ln().abs())
                        })
                        .and_then(|r| r.br_hardin)
                })),
            ),
            (
                "fractal dimension at the largest stress".into(),
                format!(
                    "{}{} (fit {}–{} mm, r² {})",
                    if peak.is_some_and(|r| {
                        crate::analysis::breakage::is_fractal(
                            r.fractal_dimension,
                            r.fractal_fit_r_squared,
                        )
                    }) {
                        ""
                    } else {
                        "not fractal yet: "
                    },
                    num(peak.and_then(|r| r.fractal_dimension)),
                    mm(peak.and_then(|r| r.fractal_fit_low_m)),
                    mm(peak.and_then(|r| r.fractal_fit_high_m)),
                    num(peak.and_then(|r| r.fractal_fit_r_squared))
                ),
            ),
            ("wall time (s)".into(), num(g("wall_seconds"))),
        ]),
        Block::Heading("Recorded states".into()),
        states_table(
            &[
                "stage",
                "σ_v (MPa)",
                "e",
                "K₀",
                "particles",
                "crushed",
                "d50 (mm)",
                "C_u",
                "B_r",
                "B_r*",
                "crushed fraction",
            ],
            &t.rows,
            |r| {
                vec![
                    r.stage.to_string(),
                    mpa(Some(r.sigma_v_pa)),
                    num(Some(r.void_ratio)),
                    num(Some(r.k0)),
                    r.n_particles.to_string(),
                    r.n_crushed.to_string(),
                    mm(r.d50_m),
                    num(r.cu),
                    num(r.br_hardin),
                    num(r.br_einav),
                    num(Some(r.crushed_fraction)),
                ]
            },
        ),
        Block::Heading("Making room: the solid and the releases per stage".into()),
        Block::Paragraph(
            "The void ratio is the geometric one (the union of the spheres in the cell); the nominal one counts overlaps twice. The releases of the fragments' birth overlaps open a volume ΔV against σ_v; their work goes into friction, damping and the platen (energy.csv). docs/crushing.md, \"Fragments that make room\".".into(),
        ),
        states_table(
            &[
                "stage",
                "e",
                "e nominal",
                "hidden (% of solid)",
                "Δe at constant σ_v",
                "ΔV opened (mm³)",
                "Σ σ_v ΔV (J)",
                "release work (J)",
                "I_sep median",
                "I_sep 99 %",
                "crushes near a release",
            ],
            &t.rows,
            |r| {
                vec![
                    r.stage.to_string(),
                    num(Some(r.void_ratio)),
                    num(Some(r.void_ratio_nominal)),
                    num(Some(100.0 * r.hidden_volume_fraction)),
                    num(r.void_ratio_at_target.map(|e| r.void_ratio - e)),
                    num(Some(r.release_volume_m3 * 1e9)),
                    num(Some(r.release_sigma_dv_j)),
                    num(Some(r.release_work_j)),
                    num(r.release_inertial_number_p50),
                    num(r.release_inertial_number_p99),
                    r.crushes_near_release.to_string(),
                ]
            },
        ),
        Block::Heading("Plots".into()),
    ];
    blocks.extend(figures.into_iter().map(Block::Figure));
    blocks.push(Block::Heading("Config".into()));
    blocks.push(Block::Pre(t.config.to_toml()));
    blocks
}

/// A table of the recorded states: `header`, and one row per state from `cells`.
fn states_table(
    header: &[&str],
    rows: &[CompressionRow],
    cells: impl Fn(&CompressionRow) -> Vec<String>,
) -> Block {
    Block::Table {
        header: header.iter().map(|h| h.to_string()).collect(),
        rows: rows.iter().map(cells).collect(),
    }
}
