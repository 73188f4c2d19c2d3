//! The `analyze`, `predict`, `compare` and `study` subcommands: results of finished runs.

use super::Failure;
use crate::analysis::breakage::percent_passing;
use crate::analysis::results::{GradingState, grading_states};
use crate::analysis::tables::{GradingRow, HistogramRow, StatsRow};
use crate::io::compare::{compare as write_comparison, read_entry, read_lab};
use crate::io::run_folder::{breakage_settings, derive_all, run_prediction, write_prediction};
use crate::io::tables::read_rows;
use crate::io::{read_config, resolve_grading};
use crate::protocol::config::Config;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `grainbreak analyze DIR`.
pub fn analyze(dir: &Path) -> Result<(), Failure> {
    let started = Instant::now();
    let d = derive_all(dir, true).map_err(Failure::usage)?;
    let a = &d.analysis;
    println!(
        "analysed {} in {:.2} s: yield {} MPa, C_c {}, NCL log slope {}; prediction: {}",
        dir.display(),
        started.elapsed().as_secs_f64(),
        crate::io::report::num(a.yield_stress_pa.map(|s| s / 1e6)),
        crate::io::report::num(a.compression_index),
        crate::io::report::num(a.ncl_log_slope),
        d.no_prediction
            .as_deref()
            .unwrap_or("written to prediction/")
    );
    Ok(())
}

/// `grainbreak predict [CONFIG] --stats FILE --out PDIR`.
pub fn predict(config: Option<PathBuf>, stats: &Path, out: &Path) -> Result<(), Failure> {
    let started = Instant::now();
    let dir = stats.parent().unwrap_or(Path::new("."));
    // The run's own config when none is given, so its strength and pattern are used.
    let cfg = match &config {
        Some(p) => read_config(p).map_err(Failure::usage)?,
        None if dir.join("config.toml").exists() => {
            read_config(&dir.join("config.toml")).map_err(Failure::usage)?
        }
        None => Config::embedded_default(),
    };
    let stat_rows: Vec<StatsRow> = read_rows(stats, |_| Ok(())).map_err(Failure::usage)?;
    let hist_path = dir.join("f_histograms.csv");
    let hist: Vec<HistogramRow> = if hist_path.exists() {
        read_rows(&hist_path, |_| Ok(())).map_err(Failure::usage)?
    } else {
        Vec::new()
    };
    let grading_path = dir.join("grading.csv");
    let (initial, grading_source): (GradingState, String) = if grading_path.exists() {
        let rows: Vec<GradingRow> = read_rows(&grading_path, |_| Ok(())).map_err(Failure::usage)?;
        let g = grading_states(&rows)
            .map_err(|e| Failure::usage(anyhow::anyhow!("{}: {e}", grading_path.display())))?;
        (
            g.into_iter().next().ok_or_else(|| {
                Failure::usage(anyhow::anyhow!("{}: no state", grading_path.display()))
            })?,
            format!("{} (first state)", grading_path.display()),
        )
    } else {
        let curve = resolve_grading(&cfg).map_err(Failure::usage)?;
        let (lo, hi) = (
            curve.sieve_m[0],
            *curve.sieve_m.last().unwrap_or(&curve.sieve_m[0]),
        );
        let sieves = cfg.analysis.sieves(lo, hi, cfg.crushing.d_min_m);
        let d = curve.sample_diameters(20_000, &mut crate::math::stream(cfg.solver.seed, 0, 0));
        (
            GradingState {
                stage: 0,
                step: 0,
                sigma_v_pa: 0.0,
                percent_passing: percent_passing(&d, 0.0, &sieves),
                sieve_m: sieves,
            },
            "the config's grading (20,000 grains drawn)".into(),
        )
    };
    let p = run_prediction(&cfg, &stat_rows, &hist, &initial).map_err(Failure::usage)?;
    let secs = started.elapsed().as_secs_f64();
    let rows = write_prediction(
        out,
        &p,
        &initial.sieve_m,
        &breakage_settings(&cfg),
        &format!(
            "{}{}; initial grading: {grading_source}",
            stats.display(),
            if hist.is_empty() {
                String::new()
            } else {
                format!(", {}", hist_path.display())
            }
        ),
        secs,
    )
    .map_err(Failure::run)?;
    let last = rows.last();
    println!(
        "prediction in {:.3} s: {} stresses, crushed fraction {} and B_r {} at {} MPa; written to {}",
        secs,
        rows.len(),
        crate::io::report::num(last.map(|r| r.crushed_fraction)),
        crate::io::report::num(last.and_then(|r| r.br_hardin)),
        crate::io::report::num(last.map(|r| r.sigma_v_pa / 1e6)),
        out.display()
    );
    Ok(())
}

/// `grainbreak compare DIR... --out CDIR [--data FILE] [--grading FILE]`.
pub fn compare(
    dirs: &[PathBuf],
    data: Option<&Path>,
    grading: Option<&Path>,
    out: &Path,
) -> Result<(), Failure> {
    if grading.is_some() && data.is_none() {
        return Err(Failure::usage(anyhow::anyhow!(
            "--grading needs --data (the laboratory compression curve)"
        )));
    }
    for d in dirs {
        if out.starts_with(d) {
            return Err(Failure::usage(anyhow::anyhow!(
                "--out {} is inside the compared run {}: compare writes only into its own folder",
                out.display(),
                d.display()
            )));
        }
    }
    let lab = match data {
        Some(d) => Some(read_lab(d, grading).map_err(Failure::usage)?),
        None => None,
    };
    let entries = dirs
        .iter()
        .map(|d| read_entry(d))
        .collect::<anyhow::Result<Vec<_>>>()
        .map_err(Failure::usage)?;
    let diffs = write_comparison(&entries, lab.as_ref(), out).map_err(Failure::run)?;
    for (e, d) in entries.iter().zip(&diffs) {
        let rms: Vec<String> = d
            .iter()
            .map(|x| crate::io::report::num(x.map(|x| x.rms_void_ratio)))
            .collect();
        if lab.is_some() {
            println!(
                "{}: rms Δe against the laboratory {}",
                e.label,
                rms.join(", ")
            );
        }
    }
    println!(
        "compared {} entries; report in {}",
        entries.len(),
        out.join("report.html").display()
    );
    Ok(())
}

/// The runs of a study in progress, and whether a signal asked it to stop.
#[derive(Default)]
struct StudyRuns {
    stop: std::sync::atomic::AtomicBool,
    children: std::sync::Mutex<Vec<u32>>,
}

impl StudyRuns {
    fn stopped(&self) -> bool {
        self.stop.load(std::sync::atomic::Ordering::SeqCst)
    }

    /// Runs `cmd` to its end in a process group of its own, known to the signal handler.
    fn run(&self, cmd: &mut std::process::Command) -> std::io::Result<std::process::ExitStatus> {
        #[cfg(unix)]
        std::os::unix::process::CommandExt::process_group(cmd, 0);
        let mut child = {
            // Spawned under the lock, so a signal cannot pass between the spawn and the record.
            let mut children = self.children.lock().expect("lock");
            if self.stopped() {
                return Err(std::io::Error::other("study stopped"));
            }
            let child = cmd.spawn()?;
            children.push(child.id());
            child
        };
        let status = child.wait();
        self.children
            .lock()
            .expect("lock")
            .retain(|&id| id != child.id());
        status
    }

    /// The first signal: stop starting runs and pass a SIGTERM to each one in progress.
    fn signal(&self) {
        let children = self.children.lock().expect("lock");
        if self.stop.swap(true, std::sync::atomic::Ordering::SeqCst) {
            return;
        }
        eprintln!(
            "\nsignal: the {} runs in progress stop at their next check; no new run starts",
            children.len()
        );
        #[cfg(unix)]
        for &id in children.iter() {
            // SAFETY: kill(2) only sends a signal. A listed child is running or was reaped an
            // instant ago (it is unlisted right after its wait), far too soon for its id to be reused.
            unsafe {
                libc::kill(id as libc::pid_t, libc::SIGTERM);
            }
        }
    }
}

/// True when the run in `dir` has finished (its summary says so; a stopped run also writes one).
fn completed(dir: &Path) -> bool {
    std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .is_some_and(|v| v["completed"] == true)
}

/// The study's signal handler (installed once per process).
fn study_stop() -> std::sync::Arc<StudyRuns> {
    use std::sync::{Arc, OnceLock};
    static RUNS: OnceLock<Arc<StudyRuns>> = OnceLock::new();
    RUNS.get_or_init(|| {
        let runs = Arc::new(StudyRuns::default());
        let r = runs.clone();
        let _ = ctrlc::set_handler(move || r.signal());
        runs
    })
    .clone()
}

/// `grainbreak study FOLDER --out SDIR`: every `*.toml` of the folder, each with `seeds` seeds,
/// run as separate processes (`jobs` at a time, one thread each), then compared. Restarted, it
/// keeps the finished runs, resumes the stopped ones from their checkpoints and starts the rest
/// again. A SIGINT or SIGTERM passes one SIGTERM to every run in progress (each in its own
/// process group, so a terminal's Ctrl-C reaches it only this way): they stop at their next
/// check with a checkpoint, no new run starts, and the study exits with status 130.
pub fn study(
    folder: &Path,
    out: &Path,
    seeds: u64,
    jobs: usize,
    data: Option<&Path>,
) -> Result<(), Failure> {
    let mut configs: Vec<PathBuf> = std::fs::read_dir(folder)
        .map_err(|e| Failure::usage(anyhow::anyhow!("{}: {e}", folder.display())))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    configs.sort();
    if configs.is_empty() {
        return Err(Failure::usage(anyhow::anyhow!(
            "{} holds no .toml config",
            folder.display()
        )));
    }
    if seeds == 0 {
        return Err(Failure::usage(anyhow::anyhow!(
            "--seeds 0: need at least 1"
        )));
    }
    for c in &configs {
        read_config(c).map_err(Failure::usage)?;
    }
    let exe = std::env::current_exe().map_err(Failure::run)?;
    let mut tasks: Vec<(PathBuf, PathBuf, u64)> = Vec::new();
    for c in &configs {
        let stem = c
            .file_stem()
            .unwrap_or_default()
            .to_string_lossy()
            .to_string();
        for s in 1..=seeds {
            tasks.push((c.clone(), out.join(&stem).join(format!("seed-{s}")), s));
        }
    }
    let jobs = if jobs == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        jobs
    };
    println!(
        "study {}: {} configs × {seeds} seeds = {} runs, {jobs} at a time",
        folder.display(),
        configs.len(),
        tasks.len()
    );
    let next = std::sync::atomic::AtomicUsize::new(0);
    let failed = std::sync::Mutex::new(Vec::new());
    let runs = study_stop();
    std::thread::scope(|scope| {
        for _ in 0..jobs.min(tasks.len()) {
            scope.spawn(|| {
                loop {
                    if runs.stopped() {
                        break;
                    }
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    let Some((cfg, dir, seed)) = tasks.get(k) else {
                        break;
                    };
                    if completed(dir) {
                        println!("{}: already done, kept", dir.display());
                        continue;
                    }
                    if let Some(parent) = dir.parent() {
                        let _ = std::fs::create_dir_all(parent);
                    }
                    let log = std::fs::File::create(dir.with_extension("log"));
                    let mut cmd = std::process::Command::new(&exe);
                    if dir.join(crate::io::checkpoint::FILE).exists() {
                        // A run of an interrupted study: continue it.
                        cmd.arg("resume").arg(dir);
                    } else {
                        cmd.arg("run")
                            .arg(cfg)
                            .arg("--out")
                            .arg(dir)
                            .arg("--seed")
                            .arg(seed.to_string())
                            .arg("--overwrite");
                    }
                    cmd.arg("--threads")
                        .arg("1")
                        .stdout(std::process::Stdio::null())
                        .stderr(log.map_or(std::process::Stdio::null(), Into::into));
                    let status = runs.run(&mut cmd);
                    let ok = status.as_ref().is_ok_and(|s| s.success());
                    let outcome = match (ok, runs.stopped()) {
                        (true, _) => "done",
                        (false, true) => "stopped (resumable)",
                        (false, false) => "FAILED",
                    };
                    println!("{}: {outcome}", dir.display());
                    if !ok {
                        failed.lock().expect("lock").push(dir.clone());
                    }
                }
            });
        }
    });
    let failed = failed.into_inner().expect("lock");
    if runs.stopped() {
        return Err(Failure::interrupted(anyhow::anyhow!(
            "study stopped by a signal: the runs in progress wrote their checkpoints; run the same study command again to go on"
        )));
    }
    if !failed.is_empty() {
        return Err(Failure::run(anyhow::anyhow!(
            "{} runs failed (their logs are beside them): {}",
            failed.len(),
            failed
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        )));
    }
    let groups: Vec<PathBuf> = configs
        .iter()
        .map(|c| out.join(c.file_stem().unwrap_or_default()))
        .collect();
    compare(&groups, data, None, &out.join("comparison"))
}
