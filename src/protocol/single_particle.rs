//! The single-grain crushing test: grains squeezed one at a time between two platens in DEM
//! until their characteristic tensile stress reaches their strength (the `weibull-strength`
//! draw of the run's strength parameters). This is the calibration path: a user compares the
//! fitted Weibull modulus and size exponent with their own laboratory data.

use crate::analysis::stress::particle_stress_states;
use crate::crushing::strength::WeibullStrength;
use crate::crushing::tensile::{TensileMeasure, tensile_stress};
use crate::dem::materials::{ContactModel, Material, PairParameters, rayleigh_time_step};
use crate::dem::{ParticleSet, SolverParameters, Wall, World};
use crate::math::{DVec3, stream};
use rand::RngExt;

/// One grain's failure.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Failure {
    /// Diameter, m.
    pub diameter_m: f64,
    /// Platen force at failure, N.
    pub failure_force_n: f64,
    /// `F/d²` at failure, Pa.
    pub failure_stress_pa: f64,
}

/// Settings of the test.
#[derive(Clone, Copy, Debug)]
pub struct SingleParticleTest {
    /// Strength parameters.
    pub strength: WeibullStrength,
    /// Tensile-stress measure compared with the strength.
    pub measure: TensileMeasure,
    /// Grain material.
    pub grain: Material,
    /// Platen material.
    pub platen: Material,
    /// Solid density, kg/m³.
    pub density: f64,
    /// Contact model.
    pub model: ContactModel,
    /// Seed.
    pub seed: u64,
}

/// Stream purpose of the strength draws of this test (apart from the oedometer's).
const SINGLE_PURPOSE: u64 = 0x5106;

impl SingleParticleTest {
    /// Squeezes grain `index` of diameter `d` (m): the top platen moves down so that the
    /// stress reaches the grain's drawn strength in about 2,000 steps; returns its failure.
    pub fn crush_one(&self, d: f64, index: u64) -> Failure {
        let u: f64 = stream(self.seed, index, SINGLE_PURPOSE).random();
        let strength = self.strength.draw(d, 1.0 - u);
        let r = 0.5 * d;
        let pair = PairParameters::new(self.model, &self.platen, &self.grain, 0.5, 0.5, 0.0);
        let mut p = ParticleSet::default();
        p.push(DVec3::new(0.0, 0.0, r), r, self.density);
        let dt = 0.2 * rayleigh_time_step(r, self.density, &self.grain);
        // Overlap at failure for a Hertz contact on each side, F = σ d²: speed for ~2,000 steps,
        // slow against the grain's own vibration (quasi-static squeeze).
        let f_fail = strength * d * d;
        let e_star = pair.e_star;
        let delta = (f_fail / (4.0 / 3.0 * e_star * r.sqrt())).powf(2.0 / 3.0);
        let v = 2.0 * delta / (2000.0 * dt);
        let mut top = Wall::plane("top", DVec3::new(0.0, 0.0, d), -DVec3::Z, pair);
        top.velocity = DVec3::new(0.0, 0.0, -v);
        let walls = vec![Wall::plane("bottom", DVec3::ZERO, DVec3::Z, pair), top];
        let solver = SolverParameters {
            dt,
            gravity: DVec3::ZERO,
            local_damping: 0.7,
            skin: 0.1 * d,
        };
        let mut w = World::new(p, walls, pair, solver);
        for _ in 0..200_000 {
            if w.step().is_err() {
                break;
            }
            let f_top = w.wall_contacts.force(0, 1).z.abs();
            // The same particle stress and tensile measure the oedometer's criteria use.
            let st = particle_stress_states(&w)[0];
            let sigma_t = tensile_stress(self.measure, &st.stress, st.max_normal_force, d);
            if sigma_t >= strength {
                return Failure {
                    diameter_m: d,
                    failure_force_n: f_top,
                    failure_stress_pa: f_top / (d * d),
                };
            }
        }
        Failure {
            diameter_m: d,
            failure_force_n: f64::NAN,
            failure_stress_pa: f64::NAN,
        }
    }

    /// Crushes `per_size` grains of each diameter in `sizes` (m), in parallel; the result does not
    /// depend on the thread count.
    pub fn run(&self, sizes: &[f64], per_size: usize) -> Vec<Failure> {
        use rayon::prelude::*;
        let jobs: Vec<(f64, u64)> = sizes
            .iter()
            .enumerate()
            .flat_map(|(s, &d)| (0..per_size).map(move |k| (d, (s * per_size + k) as u64)))
            .collect();
        jobs.par_iter()
            .map(|&(d, i)| self.crush_one(d, i))
            .collect()
    }
}
