//! The integration tests, in one binary: one build and one link instead of one per file, and
//! every test in the same pool of test threads. Each module is one subject; run one with
//! `cargo test --test suite oedometer::`. What several modules need (running the binary,
//! collecting a run's records, comparing runs to the bit) is defined here once.

mod cli;
mod contact_physics;
mod crushing;
mod fuzz;
mod oedometer;
mod reliability;
mod results;

use grainbreak::math::DVec3;
use grainbreak::protocol::{Observer, OedometerTest, Record};
use std::path::Path;
use std::process::{Command, Output};

/// The command of this build's `grainbreak` binary.
fn grainbreak() -> Command {
    Command::new(env!("CARGO_BIN_EXE_grainbreak"))
}

/// Runs `grainbreak args` to the end and returns its exit status and output.
fn output(args: &[&str]) -> Output {
    grainbreak().args(args).output().unwrap()
}

/// Runs `grainbreak args`, fails the test with its standard error unless it exits 0, and returns
/// its standard output.
fn run_ok(args: &[&str]) -> String {
    let out = output(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs `grainbreak run config --out out --threads 2`, failing the test unless it succeeds.
fn run_into(config: &Path, out: &Path) {
    run_ok(&[
        "run",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--threads",
        "2",
    ]);
}

/// The `summary.json` of the run folder `dir`.
fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap()
}

/// An observer that keeps every record of a run.
struct Collect(Vec<Record>);

impl Observer for Collect {
    fn record(&mut self, _t: &OedometerTest, rec: &Record) -> anyhow::Result<()> {
        self.0.push(*rec);
        Ok(())
    }
}

/// `f()` run on a rayon pool of its own with `threads` threads.
fn on_threads<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

/// The bits of every coordinate of `v`, to compare two runs to the bit.
fn bits(v: &[DVec3]) -> Vec<u64> {
    v.iter()
        .flat_map(|x| x.to_array())
        .map(f64::to_bits)
        .collect()
}

/// The bits of each record's vertical stress, void ratio, energy residual and K₀.
fn record_bits(recs: &[Record]) -> Vec<u64> {
    recs.iter()
        .flat_map(|r| {
            [
                r.state.sigma_v_pa,
                r.void_ratio(),
                r.energy.residual_j,
                r.state.k0,
            ]
        })
        .map(f64::to_bits)
        .collect()
}
