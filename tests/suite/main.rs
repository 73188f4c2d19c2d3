//! The integration tests, in one binary: one build and one link instead of one per file, and
//! every test in the same pool of test threads. Each module is one subject; run one with
//! `cargo test --test suite oedometer::`.

mod cli;
mod contact_physics;
mod crushing;
mod fuzz;
mod oedometer;
mod reliability;
mod results;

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
