//! The only code that touches files: configs, tables, packings, VTK, plots and the run folder.
//! Every file is written atomically (temporary name, then rename).

pub mod atomic;
pub mod checkpoint;
pub mod compare;
pub mod figures;
pub mod output;
pub mod packing;
pub mod plot;
pub mod report;
pub mod run_folder;
pub mod summary;
pub mod tables;
pub mod vtk;

use crate::analysis::grading::GradingCurve;
use crate::protocol::config::{Config, ConfigReadError, GradingKind};
use std::path::Path;

/// Reads and validates a config file.
pub fn read_config(path: &Path) -> Result<Config, ConfigReadError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigReadError::Io {
        path: path.display().to_string(),
        cause: source,
    })?;
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    Config::from_toml(&text, &path.display().to_string(), &base)
}

/// The grading a config describes (reading its CSV file when `kind = "file"`).
pub fn resolve_grading(c: &Config) -> anyhow::Result<GradingCurve> {
    let g = &c.sample.grading;
    Ok(match g.kind {
        GradingKind::Uniform => GradingCurve::uniform(g.d_min_m, g.d_max_m),
        GradingKind::Table => GradingCurve::new(g.sieve_m.clone(), g.percent_passing.clone())
            .map_err(|e| anyhow::anyhow!("sample.grading: {e}"))?,
        GradingKind::File => {
            let path = c.base_dir.join(&g.file);
            let (s, p) = packing::read_grading_csv(&path)?;
            GradingCurve::new(s, p)
                .map_err(|e| anyhow::anyhow!("{} (sample.grading.file): {e}", path.display()))?
        }
    })
}
