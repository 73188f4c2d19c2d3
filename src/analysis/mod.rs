//! Pure functions on simulation results: gradings, breakage indices, compression curves, the
//! analytic prediction of crushing, sample and particle stresses.

pub mod breakage;
pub mod compression;
pub mod grading;
pub mod packing;
pub mod prediction;
pub mod results;
pub mod statistics;
pub mod stress;
pub mod tables;
pub mod union;
pub mod weibull;
