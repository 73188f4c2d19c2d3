//! Pure functions on simulation results.
