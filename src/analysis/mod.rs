//! Pure functions on simulation results: gradings, sample and particle stresses.

pub mod grading;
pub mod packing;
pub mod prediction;
pub mod statistics;
pub mod stress;
pub mod weibull;
