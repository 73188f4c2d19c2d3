//! `grainbreak compare`: several finished runs (each alone, or a folder of seeds) overlaid in one
//! set of plots and one report, with laboratory data when given. It reads the runs and writes
//! only into its own output folder.

use super::figures::{ComparedRun, LabOverlay, RunView, write_comparison_figures};
use super::report::{Block, num, write_report};
use super::run_folder::RunTables;
use super::tables::{finite, read_rows};
use crate::analysis::compression::CompressionAnalysis;
use crate::analysis::results::{CurveDifference, analyze_rows, curve_difference, loading_branch};
use crate::analysis::tables::LabPoint;
use anyhow::Context;
use std::path::{Path, PathBuf};

/// Laboratory data: a compression curve and, optionally, a grading.
pub struct LabData {
    /// `(σ_v Pa, e)`, in file order.
    pub curve: Vec<(f64, f64)>,
    /// `(sieve m, percent passing)`.
    pub grading: Option<Vec<(f64, f64)>>,
    /// Where it came from.
    pub source: String,
}

/// Reads a laboratory compression curve (`sigma_v_pa,void_ratio`) and optional grading
/// (`sieve_m,percent_passing`, the format of `../shared/data/gradings/`).
pub fn read_lab(curve: &Path, grading: Option<&Path>) -> anyhow::Result<LabData> {
    let pts: Vec<LabPoint> = read_rows(curve, |r: &LabPoint| {
        finite(&[("sigma_v_pa", r.sigma_v_pa), ("void_ratio", r.void_ratio)])?;
        if r.sigma_v_pa <= 0.0 {
            return Err(format!(
                "column `sigma_v_pa`: {} Pa, must be > 0",
                r.sigma_v_pa
            ));
        }
        if r.void_ratio <= 0.0 {
            return Err(format!(
                "column `void_ratio`: {}, must be > 0",
                r.void_ratio
            ));
        }
        Ok(())
    })?;
    let grading = match grading {
        Some(g) => {
            let (s, p) = super::packing::read_grading_csv(g)?;
            Some(s.into_iter().zip(p).collect())
        }
        None => None,
    };
    Ok(LabData {
        curve: pts.iter().map(|p| (p.sigma_v_pa, p.void_ratio)).collect(),
        grading,
        source: curve.display().to_string(),
    })
}

/// One compared entry: a run folder, or a folder whose subfolders are runs (seeds).
pub struct Entry {
    /// Legend name (the folder's name).
    pub label: String,
    /// Its runs.
    pub runs: Vec<RunTables>,
    /// Their compression analyses.
    pub analyses: Vec<CompressionAnalysis>,
}

/// Reads an entry: `dir` itself when it holds `config.toml`, else every subfolder that does
/// (sorted by name).
pub fn read_entry(dir: &Path) -> anyhow::Result<Entry> {
    let dirs: Vec<PathBuf> = if dir.join("config.toml").exists() {
        vec![dir.to_path_buf()]
    } else {
        let mut d: Vec<PathBuf> = std::fs::read_dir(dir)
            .with_context(|| format!("cannot read {}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("config.toml").exists())
            .collect();
        d.sort();
        if d.is_empty() {
            anyhow::bail!(
                "{} is neither a run folder (no config.toml) nor a folder of runs",
                dir.display()
            );
        }
        d
    };
    let runs = dirs
        .iter()
        .map(|d| RunTables::load(d))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let analyses = runs.iter().map(|r| analyze_rows(&r.rows)).collect();
    Ok(Entry {
        label: dir
            .file_name()
            .map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into()),
        runs,
        analyses,
    })
}

/// Mean and range of the values present, as "mean (min–max)".
fn stat(v: &[Option<f64>]) -> String {
    let x: Vec<f64> = v
        .iter()
        .flatten()
        .copied()
        .filter(|x| x.is_finite())
        .collect();
    if x.is_empty() {
        return "–".into();
    }
    let m = x.iter().sum::<f64>() / x.len() as f64;
    if x.len() == 1 {
        return num(Some(m));
    }
    let (lo, hi) = x
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| {
            (a.min(y), b.max(y))
        });
    format!("{} ({}–{})", num(Some(m)), num(Some(lo)), num(Some(hi)))
}

/// Writes the comparison into `out`: plots, `comparison.csv` (key numbers per run) and
/// `report.html`. Returns each entry's differences from the laboratory curve (per run).
pub fn compare(
    entries: &[Entry],
    lab: Option<&LabData>,
    out: &Path,
) -> anyhow::Result<Vec<Vec<Option<CurveDifference>>>> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let compared: Vec<ComparedRun> = entries
        .iter()
        .map(|e| ComparedRun {
            label: e.label.clone(),
            seeds: e
                .runs
                .iter()
                .zip(&e.analyses)
                .map(|(r, a)| RunView {
                    label: e.label.clone(),
                    rows: &r.rows,
                    gradings: &r.gradings,
                    stats: &r.stats,
                    histograms: &r.histograms,
                    analysis: a,
                    prediction: None,
                })
                .collect(),
        })
        .collect();
    let overlay = lab.map(|l| LabOverlay {
        curve: &l.curve,
        grading: l.grading.as_deref(),
    });
    let figures = write_comparison_figures(&out.join("plots"), &compared, overlay.as_ref())?;

    let diffs: Vec<Vec<Option<CurveDifference>>> = entries
        .iter()
        .map(|e| {
            e.runs
                .iter()
                .map(|r| lab.and_then(|l| curve_difference(&loading_branch(&r.rows), &l.curve)))
                .collect()
        })
        .collect();

    let header: Vec<String> = [
        "run",
        "seeds",
        "grains",
        "e initial",
        "e at max σ_v",
        "max σ_v (MPa)",
        "yield (MPa)",
        "C_c",
        "NCL log slope",
        "K₀ before yield",
        "K₀ after yield",
        "B_r at max",
        "B_r* at max",
        "crushed fraction at max",
        "C_u initial",
        "C_u at max",
        "rms Δe vs lab",
        "max Δe vs lab",
    ]
    .map(String::from)
    .to_vec();
    let mut table = Vec::new();
    for (e, d) in entries.iter().zip(&diffs) {
        let at_max = |f: &dyn Fn(&crate::analysis::tables::CompressionRow) -> Option<f64>| {
            e.runs
                .iter()
                .map(|r| {
                    let k = crate::analysis::results::first_unloading(&r.rows);
                    r.rows[..k].last().and_then(f)
                })
                .collect::<Vec<_>>()
        };
        let a = |f: fn(&CompressionAnalysis) -> Option<f64>| {
            e.analyses.iter().map(f).collect::<Vec<_>>()
        };
        table.push(vec![
            e.label.clone(),
            e.runs.len().to_string(),
            e.runs
                .first()
                .map_or("–".into(), |r| r.config.sample.n_particles.to_string()),
            stat(
                &e.runs
                    .iter()
                    .map(|r| r.rows.first().map(|x| x.void_ratio))
                    .collect::<Vec<_>>(),
            ),
            stat(&at_max(&|r| Some(r.void_ratio))),
            stat(&at_max(&|r| Some(r.sigma_v_pa / 1e6))),
            stat(
                &a(|x| x.yield_stress_pa)
                    .iter()
                    .map(|v| v.map(|s| s / 1e6))
                    .collect::<Vec<_>>(),
            ),
            stat(&a(|x| x.compression_index)),
            stat(&a(|x| x.ncl_log_slope)),
            stat(&a(|x| x.k0_before_yield)),
            stat(&a(|x| x.k0_after_yield)),
            stat(&at_max(&|r| r.br_hardin)),
            stat(&at_max(&|r| r.br_einav)),
            stat(&at_max(&|r| Some(r.crushed_fraction))),
            stat(
                &e.runs
                    .iter()
                    .map(|r| r.rows.first().and_then(|x| x.cu))
                    .collect::<Vec<_>>(),
            ),
            stat(&at_max(&|r| r.cu)),
            stat(
                &d.iter()
                    .map(|x| x.map(|x| x.rms_void_ratio))
                    .collect::<Vec<_>>(),
            ),
            stat(
                &d.iter()
                    .map(|x| x.map(|x| x.max_void_ratio))
                    .collect::<Vec<_>>(),
            ),
        ]);
    }
    super::atomic::write_atomic(&out.join("comparison.csv"), |w| {
        let mut c = csv::Writer::from_writer(w);
        c.write_record(&header)?;
        for r in &table {
            c.write_record(r)?;
        }
        c.flush()
    })?;

    let mut blocks = vec![Block::Paragraph(format!(
        "{} runs compared. Values are means over seeds with their range in brackets. Bands in \
         the plots span the seeds.",
        entries.len()
    ))];
    if let Some(l) = lab {
        blocks.push(Block::Paragraph(format!(
            "Laboratory curve: {} ({} points). Differences in e are taken at the laboratory \
             stresses inside each run's loading range, the DEM interpolated in log σ_v.",
            l.source,
            l.curve.len()
        )));
        let mut rows = Vec::new();
        for (e, d) in entries.iter().zip(&diffs) {
            for (r, x) in e.runs.iter().zip(d) {
                rows.push(vec![
                    r.dir.display().to_string(),
                    num(x.map(|x| x.rms_void_ratio)),
                    num(x.map(|x| x.max_void_ratio)),
                    num(x.map(|x| x.max_at_sigma_v_pa / 1e6)),
                    x.map_or("0".into(), |x| x.n_compared.to_string()),
                    x.map_or(l.curve.len().to_string(), |x| x.n_outside.to_string()),
                ]);
            }
        }
        blocks.push(Block::Heading("Against the laboratory curve".into()));
        blocks.push(Block::Table {
            header: [
                "run",
                "rms Δe",
                "max |Δe|",
                "at σ_v (MPa)",
                "points compared",
                "points outside",
            ]
            .map(String::from)
            .to_vec(),
            rows,
        });
    }
    blocks.push(Block::Heading("Key numbers".into()));
    blocks.push(Block::Table {
        header,
        rows: table,
    });
    blocks.push(Block::Heading("Plots".into()));
    blocks.extend(figures.into_iter().map(Block::Figure));
    write_report(&out.join("report.html"), "grainbreak comparison", &blocks)?;
    Ok(diffs)
}
