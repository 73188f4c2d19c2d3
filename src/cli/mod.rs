//! The command line.
/// Entry point; returns the process exit status.
pub fn main() -> i32 { 0 }
