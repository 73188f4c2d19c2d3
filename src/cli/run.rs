//! The `run`, `check` and `bench` subcommands.

use super::{Failure, init_compute};
use crate::dem::step::with_busy_workers;
use crate::io::checkpoint;
use crate::io::output::RunOutput;
use crate::io::{packing, read_config, resolve_grading};
use crate::protocol::config::Config;
use crate::protocol::oedometer::{StageError, StageProgress};
use crate::protocol::{Cursor, OedometerTest, STOPPED, bench, estimate};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::Instant;

fn load_config(path: Option<&Path>) -> Result<Config, Failure> {
    match path {
        Some(p) => read_config(p).map_err(Failure::usage),
        None => Ok(Config::embedded_default()),
    }
}

/// A new folder under `runs/` named by date and time (suffixed if it exists).
fn default_out_dir() -> PathBuf {
    let stamp = chrono::Local::now().format("%Y%m%d-%H%M%S").to_string();
    let base = PathBuf::from("runs");
    let mut dir = base.join(&stamp);
    let mut k = 1;
    while dir.exists() {
        dir = base.join(format!("{stamp}-{k}"));
        k += 1;
    }
    dir
}

/// Shows a stage's progress on the bar, or without a terminal (logs, CI), where the bar is
/// hidden, as a line every 50 checks.
fn progress_reporter(bar: ProgressBar, plain: bool) -> impl FnMut(&StageProgress) + Send {
    let mut checks = 0usize;
    move |p: &StageProgress| {
        let what = if p.stage == 0 {
            "seating".to_string()
        } else {
            format!("stage {} (target {:.3} MPa)", p.stage, p.target_pa / 1e6)
        };
        let msg = format!(
            "{what}: step {}, {} particles, σ_top {:.4} MPa, e_nominal {:.4}, unbalanced {:.1e}, releasing {}",
            p.steps,
            p.particles,
            p.state.sigma_top_pa / 1e6,
            p.state.void_ratio_nominal,
            p.state.unbalanced_force_ratio,
            p.releasing
        );
        bar.set_position(p.stage as u64);
        checks += 1;
        if plain && checks.is_multiple_of(50) {
            eprintln!("{msg}");
        }
        bar.set_message(msg);
    }
}

/// Entries a run writes into its folder; `--overwrite` removes these and nothing else.
pub const RUN_ENTRIES: &[&str] = &[
    "config.toml",
    "summary.json",
    "compression.csv",
    "energy.csv",
    "grading.csv",
    "crush_events.csv",
    "particle_stats.csv",
    "f_histograms.csv",
    "packing_initial.csv",
    "packing_final.csv",
    "particles.pvd",
    "contacts.pvd",
    "report.html",
    "checkpoint.bin",
    "checkpoint.prev.bin",
    "vtk",
    "plots",
    "prediction",
    "fault",
];

/// Refuses an output folder that holds anything but a run, and a run unless `overwrite`
/// (whose files are then removed, and only they).
fn prepare_out_dir(dir: &Path, overwrite: bool) -> Result<(), Failure> {
    let Ok(mut entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    if entries.next().is_none() {
        return Ok(());
    }
    if !dir.join("config.toml").exists() {
        return Err(Failure::usage(anyhow::anyhow!(
            "--out {} exists, is not empty and is not a grainbreak run folder: choose a new or empty folder",
            dir.display()
        )));
    }
    if !overwrite {
        return Err(Failure::usage(anyhow::anyhow!(
            "--out {} already holds a run: pass --overwrite to replace it, or continue it with `grainbreak resume {}`",
            dir.display(),
            dir.display()
        )));
    }
    for e in RUN_ENTRIES {
        let p = dir.join(e);
        let r = if p.is_dir() {
            std::fs::remove_dir_all(&p)
        } else if p.exists() {
            std::fs::remove_file(&p)
        } else {
            Ok(())
        };
        r.map_err(|err| Failure::run(anyhow::anyhow!("cannot remove {}: {err}", p.display())))?;
    }
    Ok(())
}

/// The flag a first SIGINT/SIGTERM sets (the run then stops at its next check and writes what
/// it has); a second signal exits at once. Files are only ever replaced by renames, so none is
/// left half-written either way.
fn stop_flag() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, OnceLock};
    static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
    FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        let f = flag.clone();
        let _ = ctrlc::set_handler(move || {
            if f.swap(true, Ordering::SeqCst) {
                eprintln!("\nsecond signal: exiting now");
                std::process::exit(super::EXIT_INTERRUPTED);
            }
            eprintln!("\nsignal: stopping at the next check and writing the outputs (signal again to exit at once)");
        });
        flag
    })
    .clone()
}

/// The progress bar of a run with `stages` stages.
fn stage_bar(stages: usize) -> ProgressBar {
    let bar = ProgressBar::new(stages as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] stage {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

/// Without a terminal (logs, CI) the bar is hidden and a line is printed every few checks.
fn plain_output() -> bool {
    !std::io::IsTerminal::is_terminal(&std::io::stderr())
}

/// Checkpoint and stop settings of a run's writer.
fn configure(output: &mut RunOutput, cfg: &Config, stop_at_step: Option<u64>) {
    output.stop = stop_flag();
    output.checkpoint_every = (cfg.output.checkpoint_minutes > 0.0)
        .then(|| std::time::Duration::from_secs_f64(60.0 * cfg.output.checkpoint_minutes));
    output.stop_at_step = stop_at_step;
}

/// `grainbreak run`.
#[allow(clippy::too_many_arguments)]
pub fn run(
    config: Option<PathBuf>,
    out: Option<PathBuf>,
    packing_file: Option<PathBuf>,
    threads: Option<usize>,
    seed: Option<u64>,
    overwrite: bool,
    stop_at_step: Option<u64>,
) -> Result<(), Failure> {
    let mut cfg = load_config(config.as_deref())?;
    if let Some(t) = threads {
        cfg.solver.threads = t;
    }
    if let Some(s) = seed {
        cfg.solver.seed = s;
    }
    cfg.validate().map_err(Failure::usage)?;
    let grading = resolve_grading(&cfg).map_err(Failure::usage)?;
    let pack = match &packing_file {
        Some(p) => Some(packing::read_packing_csv(p).map_err(Failure::usage)?),
        None => None,
    };
    let n_threads = init_compute(cfg.solver.threads)?;
    let dir = out.unwrap_or_else(default_out_dir);
    prepare_out_dir(&dir, overwrite)?;
    let mut output = RunOutput::create(&dir, cfg.output.vtk).map_err(Failure::run)?;
    configure(&mut output, &cfg, stop_at_step);
    crate::io::atomic::write_bytes_atomic(&dir.join("config.toml"), cfg.to_toml().as_bytes())
        .map_err(Failure::run)?;

    let bar = stage_bar(cfg.loading.stage_targets().len());
    let started = Instant::now();
    let mut seat = progress_reporter(bar.clone(), plain_output());
    let mut seat = move |p: &StageProgress| {
        seat(p);
        Ok(())
    };
    let test = with_busy_workers(|| OedometerTest::prepare(&cfg, &grading, pack, &mut seat))
        .map_err(Failure::run)?;
    packing::write_packing_csv(
        &dir.join("packing_initial.csv"),
        &test.world.particles.pos,
        &test.world.particles.radius,
    )
    .map_err(Failure::run)?;
    continue_run(test, Cursor::default(), output, bar, n_threads, started)
}

/// `grainbreak resume DIR`: continues a stopped run from its checkpoint.
pub fn resume(
    dir: &Path,
    threads: Option<usize>,
    stop_at_step: Option<u64>,
) -> Result<(), Failure> {
    let (ck, path) = checkpoint::read(dir).map_err(Failure::usage)?;
    if ck.cursor.finished(&ck.test) {
        println!(
            "{}: the run has finished (its checkpoint is after the last stage); nothing to do",
            dir.display()
        );
        return Ok(());
    }
    let n_threads = init_compute(threads.unwrap_or(ck.test.config.solver.threads))?;
    let cfg = ck.test.config.clone();
    let mut output = RunOutput::with_state(dir, cfg.output.vtk, ck.output);
    configure(&mut output, &cfg, stop_at_step);
    eprintln!(
        "resuming {} from {} (stage {}, step {} of the stage)",
        dir.display(),
        path.display(),
        ck.cursor.stage,
        ck.cursor.steps
    );
    let bar = stage_bar(cfg.loading.stage_targets().len());
    continue_run(ck.test, ck.cursor, output, bar, n_threads, Instant::now())
}

/// Runs a prepared (or restored) test from `cursor` and writes its outputs, whatever happens.
fn continue_run(
    mut test: OedometerTest,
    cursor: Cursor,
    mut output: RunOutput,
    bar: ProgressBar,
    n_threads: usize,
    started: Instant,
) -> Result<(), Failure> {
    let dir = output.dir.clone();
    output.start_session(started);
    output.on_progress = Box::new(progress_reporter(bar.clone(), plain_output()));
    // On a worker of rayon's pool, the other workers waiting busily, so each parallel stage of
    // a step starts without waking a thread (see `with_busy_workers`).
    let result = with_busy_workers(|| test.run_from(cursor, &mut output));
    bar.finish_and_clear();
    let wall = output.wall_seconds();
    let interrupted = output.stop.load(std::sync::atomic::Ordering::SeqCst)
        || result.as_ref().is_err_and(|e| {
            matches!(e.downcast_ref::<StageError>(), Some(StageError::Stopped(m)) if m == STOPPED)
        });
    let fault = result
        .as_ref()
        .err()
        .and_then(|e| e.downcast_ref::<StageError>())
        .is_some_and(|e| {
            !matches!(
                e,
                StageError::Stopped(_)
                    | StageError::NotConverged { .. }
                    | StageError::LostFinesOverfill { .. }
            )
        });
    if fault {
        test.world.refresh_pair_results();
        output
            .write_fault_snapshot(&test.world)
            .map_err(Failure::run)?;
    }
    // Whatever happened, leave the final packing, the plots and the summary of what was done.
    packing::write_packing_csv(
        &dir.join("packing_final.csv"),
        &test.world.particles.pos,
        &test.world.particles.radius,
    )
    .map_err(Failure::run)?;
    let summary = crate::io::summary::RunSummary::new(
        &test,
        output.records(),
        n_threads,
        wall,
        result.as_ref().err(),
    );
    if summary.volume.lost_fines_overfill {
        eprintln!(
            "warning: the volume declared lost as fines ({:.3e} m³), packed at a solid fraction of {}, is {:.2} times the voids of the skeleton: the run's void ratio counts solid that could not fit (summary.json, volume)",
            summary.volume.lost_volume_m3,
            crate::io::summary::FINES_SOLID_FRACTION,
            summary.volume.lost_fines_to_voids
        );
    }
    crate::io::atomic::write_bytes_atomic(
        &dir.join("summary.json"),
        serde_json::to_string_pretty(&summary)
            .unwrap_or_default()
            .as_bytes(),
    )
    .map_err(Failure::run)?;
    if !output.records().is_empty() {
        crate::io::run_folder::derive_all(&dir, test.config.output.plots).map_err(Failure::run)?;
    }
    if interrupted {
        return Err(Failure::interrupted(anyhow::anyhow!(
            "stopped: a checkpoint and the files up to the last recorded state are in {}; continue with `grainbreak resume {}`",
            dir.display(),
            dir.display()
        )));
    }
    result.map_err(|e| {
        let what = if fault {
            format!(
                "the run stopped on a numerical fault; the state at the fault is in {}/fault/ (ParaView), the last good checkpoint in {}/{}",
                dir.display(),
                dir.display(),
                checkpoint::FILE
            )
        } else {
            format!(
                "the run stopped; files up to the last recorded state are in {}",
                dir.display()
            )
        };
        Failure::run(e.context(what))
    })?;
    let last = output.records().last();
    println!(
        "done in {:.1} s: {} states recorded, e {:.4} -> {:.4}, results in {}",
        wall,
        output.records().len(),
        output
            .records()
            .first()
            .map_or(f64::NAN, |r| r.void_ratio()),
        last.map_or(f64::NAN, |r| r.void_ratio()),
        dir.display()
    );
    Ok(())
}

/// `grainbreak check`.
pub fn check(path: &Path) -> Result<(), Failure> {
    let cfg = read_config(path).map_err(Failure::usage)?;
    let grading = resolve_grading(&cfg).map_err(Failure::usage)?;
    let (dt, r_cell) = estimate(&cfg, &grading);
    print!("{}", cfg.to_toml());
    let targets = cfg.loading.stage_targets();
    let n = cfg.sample.n_particles as f64;
    // Rough cost of an uncrushable test: about 20k steps per stage and 30k per preparation
    // attempt (measured on the default runs). Crushing stages take several times longer and the
    // particle count grows, so this is a lower bound when grains break.
    let steps = 20_000.0 * targets.len() as f64 + 30_000.0 * cfg.sample.preparation_attempts as f64;
    println!("\n# resolved");
    println!("# d50 of the grading: {:.4e} m", grading.size_at(50.0));
    println!("# cell diameter: {:.4e} m", 2.0 * r_cell);
    println!("# time step: {dt:.4e} s");
    println!(
        "# stages (Pa): {}",
        targets
            .iter()
            .map(|t| format!("{t:.3e}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "# estimated cost without crushing: about {:.1e} steps, {:.1e} particle-steps (at 3e6 particle-steps/s: {:.0} s); crushing stages take several times longer",
        steps,
        steps * n,
        steps * n / 3e6
    );
    Ok(())
}

/// `grainbreak bench`.
pub fn bench(
    threads: usize,
    steps: usize,
    warmup: usize,
    tiles: usize,
    packing: Option<PathBuf>,
    json: bool,
) -> Result<(), Failure> {
    if tiles == 0 || tiles > 20 {
        return Err(Failure::usage(anyhow::anyhow!(
            "--tiles = {tiles}: an integer from 1 to 20"
        )));
    }
    if steps == 0 {
        return Err(Failure::usage(anyhow::anyhow!(
            "--steps = 0: an integer >= 1"
        )));
    }
    let n = init_compute(threads)?;
    let mut w = match packing {
        Some(path) => {
            let (pos, radius) = packing::read_packing_csv(&path)
                .map_err(|e| Failure::usage(anyhow::Error::from(e)))?;
            bench::packing_world(&pos, &radius)
                .map_err(|e| Failure::usage(anyhow::anyhow!("--packing {}: {e}", path.display())))?
        }
        None => bench::bench_world(&packing::parse_packing_text(bench::PEER_PACKING_CSV), tiles),
    };
    let r = bench::run_bench(&mut w, warmup, steps, n).map_err(Failure::run)?;
    if json {
        println!("{}", serde_json::to_string(&r).unwrap_or_default());
    } else {
        println!(
            "{} particles ({:.3e}–{:.3e} m), {} steps of {:.3e} s on {} threads: {:.3} s, {:.3e} particle-steps/s, {:.3e} contact-steps/s, {:.3} contacts/particle, platen force {:.2} N, {} rebuilds, {} pair kernel",
            r.particles,
            r.diameter_range_m[0],
            r.diameter_range_m[1],
            r.steps,
            r.dt_s,
            r.threads,
            r.wall_seconds,
            r.particle_steps_per_second,
            r.contact_steps_per_second,
            r.contacts_per_particle,
            r.platen_force_n,
            r.rebuilds,
            r.kernel
        );
        println!(
            "stages (s): integrate {:.3}, neighbours {:.3}, pair forces {:.3}, walls+gather {:.3}",
            r.stage_seconds[0], r.stage_seconds[1], r.stage_seconds[2], r.stage_seconds[3]
        );
    }
    Ok(())
}

/// `grainbreak single-particle`.
pub fn single_particle(
    config: Option<PathBuf>,
    out: PathBuf,
    data: Option<PathBuf>,
    sizes: Vec<f64>,
    per_size: usize,
    threads: usize,
) -> Result<(), Failure> {
    use crate::analysis::weibull::{fit_weibull, weibull_plot_points};
    let cfg = load_config(config.as_deref())?;
    let k = &cfg.crushing;
    if per_size < 3 {
        return Err(Failure::usage(anyhow::anyhow!(
            "--per-size = {per_size}: at least 3 grains per size"
        )));
    }
    let sizes = if sizes.is_empty() {
        vec![0.5 * k.d_ref_m, k.d_ref_m, 2.0 * k.d_ref_m]
    } else {
        sizes
    };
    if let Some(bad) = sizes.iter().find(|d| !(**d > 0.0 && d.is_finite())) {
        return Err(Failure::usage(anyhow::anyhow!(
            "--sizes: {bad} is not a diameter in m > 0"
        )));
    }
    let samples: Vec<(f64, f64, f64)> = match &data {
        Some(path) => packing::read_numeric_csv(path, &["diameter_m", "failure_force_n"])
            .map_err(Failure::usage)?
            .into_iter()
            .map(|r| (r[0], r[1], r[1] / (r[0] * r[0])))
            .collect(),
        None => {
            init_compute(threads)?;
            let (grain, model, _, _) = crate::protocol::contact_parameters(&cfg);
            let test = crate::protocol::single_particle::SingleParticleTest {
                strength: crate::protocol::crushing_parameters(&cfg, k.d_ref_m, grain, model)
                    .strength,
                measure: k.tensile_measure,
                grain,
                platen: crate::dem::Material {
                    youngs_modulus_pa: cfg.cell.wall_youngs_modulus_pa,
                    poisson_ratio: cfg.cell.wall_poisson_ratio,
                },
                density: cfg.material.density_kg_m3,
                model,
                seed: cfg.solver.seed,
            };
            test.run(&sizes, per_size)
                .into_iter()
                .map(|f| (f.diameter_m, f.failure_force_n, f.failure_stress_pa))
                .collect()
        }
    };
    std::fs::create_dir_all(&out)
        .map_err(|e| Failure::run(anyhow::anyhow!("cannot create {}: {e}", out.display())))?;
    let mut csv = String::from("diameter_m,failure_force_n,failure_stress_pa\n");
    for (d, f, s) in &samples {
        csv.push_str(&format!("{d:e},{f:e},{s:e}\n"));
    }
    crate::io::atomic::write_bytes_atomic(&out.join("single_particle.csv"), csv.as_bytes())
        .map_err(Failure::run)?;
    let pairs: Vec<(f64, f64)> = samples
        .iter()
        .filter(|s| s.2.is_finite())
        .map(|s| (s.0, s.2))
        .collect();
    let fit = fit_weibull(&pairs, k.d_ref_m, 0.02)
        .map_err(|e| Failure::run(anyhow::anyhow!("Weibull fit: {e}")))?;
    let json = serde_json::json!({
        "source": if data.is_some() { "data" } else { "dem" },
        "input_m": if data.is_some() { None } else { Some(k.weibull_modulus) },
        "fitted_m": fit.modulus_m,
        "input_size_exponent": if data.is_some() { None } else { Some(k.resolved_size_exponent()) },
        "fitted_size_exponent": fit.size_exponent_b,
        "input_sigma_ref_pa": if data.is_some() { None } else { Some(k.sigma_ref_pa) },
        "fitted_sigma_ref_pa": fit.sigma_ref_pa,
        "d_ref_m": fit.d_ref_m,
        "method": "maximum likelihood per size class, size exponent by least squares of ln sigma0 on ln d",
        "sizes": fit.sizes,
    });
    crate::io::atomic::write_bytes_atomic(
        &out.join("weibull_fit.json"),
        serde_json::to_string_pretty(&json)
            .unwrap_or_default()
            .as_bytes(),
    )
    .map_err(Failure::run)?;
    let groups = crate::analysis::weibull::group_size_classes(&pairs, 0.02)
        .map_err(|e| Failure::run(anyhow::anyhow!("{e}")))?;
    let series = groups
        .iter()
        .map(|(d, s)| crate::io::plot::Series {
            label: format!("d = {:.3} mm", d * 1e3),
            points: weibull_plot_points(s)
                .into_iter()
                .map(|(x, y)| (x.exp() / 1e6, y))
                .collect(),
            style: crate::io::plot::SeriesStyle::Points,
            color: None,
        })
        .collect();
    let fig = crate::io::plot::Figure {
        title: format!(
            "Weibull plot: fitted m = {:.2}, b = {:.2}",
            fit.modulus_m, fit.size_exponent_b
        ),
        x: crate::io::plot::Axis {
            label: "failure stress F/d² (MPa)".into(),
            log: true,
            range: None,
        },
        y: crate::io::plot::Axis {
            label: "ln(−ln S)".into(),
            log: false,
            range: None,
        },
        series,
        bands: vec![],
    };
    crate::io::plot::write_figure(&out.join("weibull"), &fig).map_err(Failure::run)?;
    println!(
        "{} grains: fitted m = {:.3}, size exponent b = {:.3}, sigma_ref = {:.4e} Pa at {:.3e} m; results in {}",
        pairs.len(),
        fit.modulus_m,
        fit.size_exponent_b,
        fit.sigma_ref_pa,
        fit.d_ref_m,
        out.display()
    );
    Ok(())
}
