//! Pure functions on simulation results: gradings, sample and particle stresses.

pub mod grading;
pub mod packing;
pub mod stress;
