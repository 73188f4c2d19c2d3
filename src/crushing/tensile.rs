//! Tensile-stress measures of a particle (SCIENCE.md §2), each scaled so that a sphere squeezed
//! between two platens by a force `F` gives exactly `F/d²`.

use crate::math::{Sym3, octahedral_shear};
use std::f64::consts::PI;

/// Which characteristic tensile stress a grain's strength is compared with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TensileMeasure {
    /// `F_max / d²`, the largest normal contact force.
    MaxContactForce,
    /// Octahedral shear stress `q` over its two-platen value `2√2/π ≈ 0.900`.
    Octahedral,
    /// Major principal stress `σ₁` over `6/π ≈ 1.910`.
    MajorPrincipal,
    /// Mean stress `p` over `2/π ≈ 0.637`.
    Mean,
}

/// The grain's characteristic tensile stress, Pa, from its Love–Weber stress `stress` (Pa), its
/// largest normal contact force `f_max` (N) and diameter `d` (m).
pub fn tensile_stress(measure: TensileMeasure, stress: &Sym3, f_max: f64, d: f64) -> f64 {
    let d2 = d * d;
    match measure {
        TensileMeasure::MaxContactForce => f_max / d2,
        TensileMeasure::Octahedral => {
            let (p, _) = stress.eigen();
            octahedral_shear(p) / (2.0 * 2f64.sqrt() / PI)
        }
        TensileMeasure::MajorPrincipal => stress.eigen().0[0] / (6.0 / PI),
        TensileMeasure::Mean => stress.mean() / (2.0 / PI),
    }
}
