//! Test protocols built on the engine.
