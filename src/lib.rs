//! # grainbreak
//!
//! Discrete element simulation of particle crushing in one-dimensional (oedometer)
//! compression. Dependencies point one way:
//!
//! - [`math`]: vectors and symmetric tensors.
//! - [`dem`]: the engine (particles, contacts, walls, the time step); knows nothing else.
//! - [`analysis`]: pure functions on results (sample stress, void ratio, compression curve).
//! - [`protocol`]: sample preparation, the servo-controlled oedometer test and the benchmark.
//! - [`io`]: the only code that touches files: config, tables, packings, VTK, plots.
//! - [`cli`]: the `grainbreak` command line.
#![warn(missing_docs)]

pub mod analysis;
pub mod cli;
pub mod crushing;
pub mod dem;
pub mod io;
pub mod math;
pub mod protocol;
