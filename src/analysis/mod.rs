//! Pure functions on simulation results: gradings, breakage indices, compression curves,
//! sample and particle stresses.

pub mod breakage;
pub mod compression;
pub mod grading;
pub mod packing;
pub mod prediction;
pub mod statistics;
pub mod stress;
pub mod weibull;
