//! The `grainbreak` command line: subcommands, progress bars and exit codes
//! (0 success, 2 bad config or arguments, 1 failure during a run).

mod results;
mod run;

use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// grainbreak: DEM oedometer tests with particle crushing.
#[derive(Parser, Debug)]
#[command(name = "grainbreak", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run an oedometer test (the embedded default when no CONFIG is given).
    Run {
        /// TOML config; see `grainbreak example`.
        config: Option<PathBuf>,
        /// Output folder (default: a new folder under runs/ named by date and time).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Start from this packing (CSV `x,y,z,radius`, SI) instead of preparing one.
        #[arg(long)]
        packing: Option<PathBuf>,
        /// Worker threads (overrides solver.threads; 0 = all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Random seed (overrides solver.seed).
        #[arg(long)]
        seed: Option<u64>,
        /// Replace the run already in `--out` (its files only).
        #[arg(long)]
        overwrite: bool,
        /// Stop (as Ctrl-C would, with a checkpoint) at the first check at or after this step.
        #[arg(long, hide = true)]
        stop_at_step: Option<u64>,
    },
    /// Continue a stopped run from its last checkpoint (bit-identical to an unbroken run).
    Resume {
        /// Run folder.
        dir: PathBuf,
        /// Worker threads (results do not depend on it; default: the run's own setting).
        #[arg(long)]
        threads: Option<usize>,
        /// Stop again (with a checkpoint) at the first check at or after this step.
        #[arg(long, hide = true)]
        stop_at_step: Option<u64>,
    },
    /// Print the default config with a comment on every key.
    Example,
    /// Validate a config and print the resolved values, the time step and a cost estimate.
    Check {
        /// TOML config.
        config: PathBuf,
    },
    /// Single-grain crushing test: squeeze grains between platens, fit Weibull (or fit `--data`).
    SingleParticle {
        /// TOML config (its [material] and [crushing] tables); the embedded default when absent.
        config: Option<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Fit this measured `single_particle.csv` (`diameter_m,failure_force_n`) instead of running DEM.
        #[arg(long)]
        data: Option<PathBuf>,
        /// Grain diameters to test, m (comma-separated; default: d_ref/2, d_ref, 2 d_ref).
        #[arg(long, value_delimiter = ',')]
        sizes: Vec<f64>,
        /// Grains per size.
        #[arg(long, default_value_t = 300)]
        per_size: usize,
        /// Worker threads (0 = all cores).
        #[arg(long, default_value_t = 0)]
        threads: usize,
    },
    /// Recompute every derived result of a finished run (columns, analysis, prediction, plots,
    /// report) from its files, without rerunning the DEM.
    Analyze {
        /// Run folder.
        dir: PathBuf,
    },
    /// Analytic prediction of crushing (SCIENCE.md §4) from a run's measured p(f | I_d).
    Predict {
        /// TOML config for the strength, pattern and options (default: the run's config.toml
        /// beside the statistics, else the embedded default).
        config: Option<PathBuf>,
        /// A run's `particle_stats.csv` (its `f_histograms.csv` and `grading.csv` beside it are
        /// used when present).
        #[arg(long)]
        stats: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Overlay finished runs (and laboratory data) in one set of plots and one report.
    Compare {
        /// Run folders, or folders of runs (seeds of one config, shown as a band).
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Laboratory compression curve, CSV `sigma_v_pa,void_ratio`.
        #[arg(long)]
        data: Option<PathBuf>,
        /// Laboratory grading, CSV `sieve_m,percent_passing` (with --data).
        #[arg(long)]
        grading: Option<PathBuf>,
        /// Output folder (only it is written).
        #[arg(long)]
        out: PathBuf,
    },
    /// Run every config of a study folder with several seeds, then compare them.
    Study {
        /// Folder of `*.toml` configs (for example examples/grading_study).
        folder: PathBuf,
        /// Output folder: one subfolder per config, one `seed-N` per seed, and `comparison/`.
        #[arg(long)]
        out: PathBuf,
        /// Seeds per config.
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        /// Runs at a time, one thread each (0 = one per core).
        #[arg(long, default_value_t = 0)]
        jobs: usize,
        /// Laboratory compression curve to overlay.
        #[arg(long)]
        data: Option<PathBuf>,
    },
    /// Run the shared peer benchmark problem and print its speed.
    Bench {
        /// Worker threads (0 = all cores).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Timed steps.
        #[arg(long, default_value_t = 10_000)]
        steps: usize,
        /// Untimed warm-up steps.
        #[arg(long, default_value_t = 1_000)]
        warmup: usize,
        /// Tile the 10,000-grain bed N × N times in x–y (N² × 10,000 grains).
        #[arg(long, default_value_t = 1)]
        tiles: usize,
        /// Benchmark this oedometer packing instead (`packing_initial.csv` of a run, e.g. of
        /// `examples/bench_polydisperse.toml`), with the peer problem's contact law.
        #[arg(long, conflicts_with = "tiles")]
        packing: Option<PathBuf>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
}

/// Exit status of a run stopped by a signal (128 + SIGINT, as shells report Ctrl-C).
pub const EXIT_INTERRUPTED: i32 = 130;

/// A failure with its exit status.
pub struct Failure {
    code: i32,
    error: anyhow::Error,
}

impl Failure {
    /// Bad config or arguments: exit status 2.
    pub fn usage(error: impl Into<anyhow::Error>) -> Self {
        Failure {
            code: 2,
            error: error.into(),
        }
    }
    /// Stopped by SIGINT or SIGTERM: exit status [`EXIT_INTERRUPTED`].
    pub fn interrupted(error: impl Into<anyhow::Error>) -> Self {
        Failure {
            code: EXIT_INTERRUPTED,
            error: error.into(),
        }
    }
    /// Failure during a run: exit status 1.
    pub fn run(error: impl Into<anyhow::Error>) -> Self {
        Failure {
            code: 1,
            error: error.into(),
        }
    }
}

/// Sets the global thread pool (0 = all cores) and fixes the build of the pair kernel (see
/// `GRAINBREAK_KERNEL` in the README); returns the thread count.
pub fn init_compute(n: usize) -> Result<usize, Failure> {
    crate::dem::contact::check_kernel_choice().map_err(|e| Failure::usage(anyhow::anyhow!(e)))?;
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build_global();
    Ok(rayon::current_num_threads())
}

/// Entry point; returns the process exit status.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return code;
        }
    };
    let res = match cli.command {
        Command::Run {
            config,
            out,
            packing,
            threads,
            seed,
            overwrite,
            stop_at_step,
        } => run::run(config, out, packing, threads, seed, overwrite, stop_at_step),
        Command::Resume {
            dir,
            threads,
            stop_at_step,
        } => run::resume(&dir, threads, stop_at_step),
        Command::Example => {
            print!("{}", crate::protocol::config::EXAMPLE_CONFIG);
            Ok(())
        }
        Command::Check { config } => run::check(&config),
        Command::Bench {
            threads,
            steps,
            warmup,
            tiles,
            packing,
            json,
        } => run::bench(threads, steps, warmup, tiles, packing, json),
        Command::Analyze { dir } => results::analyze(&dir),
        Command::Predict { config, stats, out } => results::predict(config, &stats, &out),
        Command::Compare {
            dirs,
            data,
            grading,
            out,
        } => results::compare(&dirs, data.as_deref(), grading.as_deref(), &out),
        Command::Study {
            folder,
            out,
            seeds,
            jobs,
            data,
        } => results::study(&folder, &out, seeds, jobs, data.as_deref()),
        Command::SingleParticle {
            config,
            out,
            data,
            sizes,
            per_size,
            threads,
        } => run::single_particle(config, out, data, sizes, per_size, threads),
    };
    match res {
        Ok(()) => 0,
        Err(f) => {
            eprintln!("error: {:#}", f.error);
            f.code
        }
    }
}
