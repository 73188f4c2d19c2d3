//! The `run`, `check` and `bench` subcommands.

use super::{Failure, init_threads};
use crate::io::output::RunOutput;
use crate::io::{packing, read_config, resolve_grading};
use crate::protocol::config::Config;
use crate::protocol::{OedometerTest, bench, estimate};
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

/// `grainbreak run`.
pub fn run(
    config: Option<PathBuf>,
    out: Option<PathBuf>,
    packing_file: Option<PathBuf>,
    threads: Option<usize>,
    seed: Option<u64>,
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
    let n_threads = init_threads(cfg.solver.threads)?;
    let dir = out.unwrap_or_else(default_out_dir);
    let mut output = RunOutput::create(&dir, cfg.output.vtk).map_err(Failure::run)?;
    crate::io::atomic::write_bytes_atomic(&dir.join("config.toml"), cfg.to_toml().as_bytes())
        .map_err(Failure::run)?;

    let bar = ProgressBar::new(cfg.loading.stage_targets().len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] stage {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    // Without a terminal (logs, CI) the bar is hidden: print a line every few checks instead.
    let plain = !std::io::IsTerminal::is_terminal(&std::io::stderr());
    let b = bar.clone();
    let mut checks = 0usize;
    let mut seat = move |p: &crate::protocol::oedometer::StageProgress| {
        let msg = format!(
            "preparing: step {}, σ_top {:.4} MPa, e {:.4}, unbalanced {:.1e}",
            p.steps,
            p.state.sigma_top_pa / 1e6,
            p.state.void_ratio,
            p.state.unbalanced_force_ratio
        );
        checks += 1;
        if plain && checks.is_multiple_of(50) {
            eprintln!("{msg}");
        }
        b.set_message(msg);
        Ok(())
    };
    let mut test = OedometerTest::prepare(&cfg, &grading, pack, &mut seat).map_err(Failure::run)?;
    packing::write_packing_csv(
        &dir.join("packing_initial.csv"),
        &test.world.particles.pos,
        &test.world.particles.radius,
    )
    .map_err(Failure::run)?;
    let b = bar.clone();
    let mut checks = 0usize;
    output.on_progress = Box::new(move |p| {
        b.set_position(p.stage as u64);
        let msg = format!(
            "target {:.3} MPa: step {}, σ_top {:.4} MPa, e {:.4}, unbalanced {:.1e}",
            p.target_pa / 1e6,
            p.steps,
            p.state.sigma_top_pa / 1e6,
            p.state.void_ratio,
            p.state.unbalanced_force_ratio
        );
        checks += 1;
        if plain && checks.is_multiple_of(50) {
            eprintln!("stage {}: {msg}", p.stage);
        }
        b.set_message(msg);
    });
    let steps_before = test.world.step;
    let result = test.run(&mut output);
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    // Whatever happened, leave the final packing, the plots and the summary of what was done.
    packing::write_packing_csv(
        &dir.join("packing_final.csv"),
        &test.world.particles.pos,
        &test.world.particles.radius,
    )
    .map_err(Failure::run)?;
    if cfg.output.plots && !output.records().is_empty() {
        output.write_plots().map_err(Failure::run)?;
    }
    let summary = summary_json(
        &test,
        &output,
        n_threads,
        wall,
        test.world.step - steps_before,
        result.as_ref().err(),
    );
    crate::io::atomic::write_bytes_atomic(
        &dir.join("summary.json"),
        serde_json::to_string_pretty(&summary)
            .unwrap_or_default()
            .as_bytes(),
    )
    .map_err(Failure::run)?;
    result.map_err(|e| {
        Failure::run(e.context(format!(
            "the run stopped; files up to the last recorded state are in {}",
            dir.display()
        )))
    })?;
    let last = output.records().last();
    println!(
        "done in {:.1} s: {} states recorded, e {:.4} -> {:.4}, results in {}",
        wall,
        output.records().len(),
        output
            .records()
            .first()
            .map_or(f64::NAN, |r| r.state.void_ratio),
        last.map_or(f64::NAN, |r| r.state.void_ratio),
        dir.display()
    );
    Ok(())
}

fn summary_json(
    t: &OedometerTest,
    out: &RunOutput,
    threads: usize,
    wall: f64,
    run_steps: u64,
    error: Option<&anyhow::Error>,
) -> serde_json::Value {
    let recs = out.records();
    let w = &t.world;
    let c = &t.config;
    let tm = w.timers;
    let total_particle_steps = w.particles.len() as f64 * w.step as f64;
    serde_json::json!({
        "version": env!("CARGO_PKG_VERSION"),
        "seed": c.solver.seed,
        "threads": threads,
        "completed": error.is_none(),
        "error": error.map(|e| format!("{e:#}")),
        "n_particles_initial": t.n_particles_initial,
        "n_particles_final": w.particles.len(),
        "initial_void_ratio": recs.first().map(|r| r.state.void_ratio),
        "final_void_ratio": recs.last().map(|r| r.state.void_ratio),
        "target_initial_void_ratio": c.sample.initial_void_ratio,
        "max_stress_pa": recs.iter().map(|r| r.state.sigma_top_pa).fold(0.0, f64::max),
        "n_records": recs.len(),
        "steps": w.step,
        "steps_loading": run_steps,
        "steps_preparation": t.preparation.steps,
        "wall_seconds": wall,
        "particle_steps_per_second": total_particle_steps / wall.max(1e-9),
        "cell_diameter_m": 2.0 * t.cell.radius_m,
        "initial_height_m": t.initial_height,
        "d50_initial_m": t.d50,
        "preparation": t.preparation,
        "solver": {
            "time_step_s": w.solver.dt,
            "time_step_safety": c.solver.time_step_safety,
            "density_scaling": c.solver.density_scaling,
            "scaling_min_diameter_m": c.solver.scaling_min_diameter_m,
            "local_damping": c.solver.local_damping,
            "equilibrium_tolerance": c.solver.equilibrium_tolerance,
            "stress_tolerance": c.solver.stress_tolerance,
            "max_inertial_number": c.solver.max_inertial_number,
            "max_inertial_number_measured": recs.iter().map(|r| r.inertial_number).fold(0.0, f64::max),
            "servo_gain": c.solver.servo_gain,
            "skin_m": w.solver.skin,
            "contact_model": format!("{:?}", c.contact.model),
            "neighbour_rebuilds": w.contacts.rebuilds,
        },
        "stage_seconds": {
            "integrate": tm.integrate.as_secs_f64(),
            "neighbours": tm.neighbours.as_secs_f64(),
            "pair_forces": tm.pair_forces.as_secs_f64(),
            "walls_gather": tm.walls_gather.as_secs_f64(),
        },
        "energy_final": recs.last().map(|r| r.energy),
    })
}

/// `grainbreak check`.
pub fn check(path: &Path) -> Result<(), Failure> {
    let cfg = read_config(path).map_err(Failure::usage)?;
    let grading = resolve_grading(&cfg).map_err(Failure::usage)?;
    let (dt, r_cell) = estimate(&cfg, &grading);
    print!("{}", cfg.to_toml());
    let targets = cfg.loading.stage_targets();
    let n = cfg.sample.n_particles as f64;
    // Rough cost: about 20k steps per stage plus 4k per preparation attempt (measured on the default run).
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
        "# estimated cost: about {:.1e} steps, {:.1e} particle-steps (at 3e6 particle-steps/s: {:.0} s)",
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
    let n = init_threads(threads)?;
    let rows = packing::parse_packing_text(bench::PEER_PACKING_CSV);
    let mut w = bench::bench_world(&rows, tiles);
    let r = bench::run_bench(&mut w, warmup, steps, n).map_err(Failure::run)?;
    if json {
        println!("{}", serde_json::to_string(&r).unwrap_or_default());
    } else {
        println!(
            "{} particles, {} steps on {} threads: {:.3} s, {:.3e} particle-steps/s, {:.3} contacts/particle, platen force {:.2} N, {} rebuilds",
            r.particles,
            r.steps,
            r.threads,
            r.wall_seconds,
            r.particle_steps_per_second,
            r.contacts_per_particle,
            r.platen_force_n,
            r.rebuilds
        );
        println!(
            "stages (s): integrate {:.3}, neighbours {:.3}, pair forces {:.3}, walls+gather {:.3}",
            r.stage_seconds[0], r.stage_seconds[1], r.stage_seconds[2], r.stage_seconds[3]
        );
    }
    Ok(())
}
