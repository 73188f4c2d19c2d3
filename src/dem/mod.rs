//! The DEM engine: soft spheres, contacts, walls and the time step. It knows nothing of
//! crushing, oedometers or files; those build on it.

pub mod contact;
pub mod integrator;
pub mod materials;
pub mod parallel;
pub mod particles;
pub mod step;
pub mod walls;

pub use materials::{ContactModel, Material, PairParameters};
pub use particles::{ParticleHandle, ParticleSet};
pub use step::{DemFault, EnergyLedger, SolverParameters, World};
pub use walls::{Wall, WallShape};
