//! The run configuration: a TOML file read with serde (`deny_unknown_fields`), every key with a
//! documented default, then checked by [`Config::validate`], whose errors name the field, the
//! value and what is allowed. `grainbreak example` prints [`EXAMPLE_CONFIG`], the commented
//! default, which parses to exactly `Config::default()`.

use crate::crushing::criterion::Criterion;
use crate::crushing::fragments::{FragmentPattern, Placement};
use crate::crushing::tensile::TensileMeasure;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The commented default configuration (also the embedded default of `grainbreak run`).
pub const EXAMPLE_CONFIG: &str = include_str!("default_config.toml");

/// A bad value in a config or on the command line.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("{field} = {value}: {allowed}")]
pub struct ConfigError {
    /// Dotted key, e.g. `material.poisson_ratio`.
    pub field: String,
    /// The offending value as written.
    pub value: String,
    /// What is allowed.
    pub allowed: String,
}

fn bad(field: &str, value: impl std::fmt::Display, allowed: &str) -> ConfigError {
    ConfigError {
        field: field.into(),
        value: value.to_string(),
        allowed: allowed.into(),
    }
}

/// Grain material.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MaterialConfig {
    /// Solid density, kg/m³.
    pub density_kg_m3: f64,
    /// Young's modulus, Pa.
    pub youngs_modulus_pa: f64,
    /// Poisson's ratio.
    pub poisson_ratio: f64,
    /// Interparticle friction coefficient.
    pub friction: f64,
    /// Coefficient of restitution, (0, 1].
    pub restitution: f64,
    /// Rolling friction coefficient (0 = off).
    pub rolling_friction: f64,
}

impl Default for MaterialConfig {
    fn default() -> Self {
        // Quartz: E ≈ 70 GPa, ν ≈ 0.3 are the values most DEM studies of silica sand use.
        MaterialConfig {
            density_kg_m3: 2650.0,
            youngs_modulus_pa: 70e9,
            poisson_ratio: 0.3,
            friction: 0.5,
            restitution: 0.5,
            rolling_friction: 0.0,
        }
    }
}

/// Contact law.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ContactModelName {
    /// Hertz–Mindlin with tangential history.
    HertzMindlin,
    /// Linear springs.
    Linear,
}

/// Contact model selection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContactConfig {
    /// `hertz-mindlin` or `linear`.
    pub model: ContactModelName,
    /// Linear model: normal stiffness, N/m.
    pub normal_stiffness_n_m: f64,
    /// Linear model: shear stiffness, N/m.
    pub shear_stiffness_n_m: f64,
}

impl Default for ContactConfig {
    fn default() -> Self {
        ContactConfig {
            model: ContactModelName::HertzMindlin,
            normal_stiffness_n_m: 1e6,
            shear_stiffness_n_m: 7e5,
        }
    }
}

/// How grain sizes are given.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GradingKind {
    /// Mass percent passing linear in `log d` from `d_min_m` (0 %) to `d_max_m` (100 %).
    Uniform,
    /// `sieve_m` and `percent_passing` tables.
    Table,
    /// A CSV file with columns `sieve_m,percent_passing`.
    File,
}

/// The grading of the initial sample.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GradingConfig {
    /// `uniform`, `table` or `file`.
    pub kind: GradingKind,
    /// Uniform: smallest diameter, m.
    pub d_min_m: f64,
    /// Uniform: largest diameter, m.
    pub d_max_m: f64,
    /// Table: sieve sizes, m, increasing.
    pub sieve_m: Vec<f64>,
    /// Table: mass percent passing each sieve, non-decreasing, 0 at the first and 100 at the last.
    pub percent_passing: Vec<f64>,
    /// File: path of a `sieve_m,percent_passing` CSV (relative to the config file).
    pub file: String,
}

impl Default for GradingConfig {
    fn default() -> Self {
        GradingConfig {
            kind: GradingKind::Uniform,
            d_min_m: 1.2e-3,
            d_max_m: 1.8e-3,
            sieve_m: Vec::new(),
            percent_passing: Vec::new(),
            file: String::new(),
        }
    }
}

/// The sample and its preparation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SampleConfig {
    /// Number of grains.
    pub n_particles: usize,
    /// Target void ratio after seating at the first stage stress.
    pub initial_void_ratio: f64,
    /// Accepted difference between the reached and the target void ratio.
    pub void_ratio_tolerance: f64,
    /// Preparation attempts (bisection on the preparation friction) before accepting the closest.
    pub preparation_attempts: usize,
    /// Preparation friction of the first attempt; 0 = the lowest (0.02), which gives the
    /// densest sample. A value known to come near a loose target saves the attempts between.
    pub preparation_friction: f64,
    /// Grading.
    pub grading: GradingConfig,
}

impl Default for SampleConfig {
    fn default() -> Self {
        SampleConfig {
            n_particles: 800,
            initial_void_ratio: 0.70,
            void_ratio_tolerance: 0.01,
            preparation_attempts: 4,
            preparation_friction: 0.0,
            grading: GradingConfig::default(),
        }
    }
}

/// The oedometer cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CellConfig {
    /// Inner diameter of the ring, m; 0 = chosen so that the sample height is
    /// `height_to_diameter` times the diameter.
    pub diameter_m: f64,
    /// Sample height over cell diameter when `diameter_m = 0`.
    pub height_to_diameter: f64,
    /// Friction coefficient between grains and the ring.
    pub wall_friction: f64,
    /// Friction coefficient between grains and the two platens.
    pub platen_friction: f64,
    /// Young's modulus of ring and platens, Pa (steel).
    pub wall_youngs_modulus_pa: f64,
    /// Poisson's ratio of ring and platens.
    pub wall_poisson_ratio: f64,
}

impl Default for CellConfig {
    fn default() -> Self {
        CellConfig {
            diameter_m: 0.0,
            height_to_diameter: 0.5,
            wall_friction: 0.1,
            platen_friction: 0.5,
            wall_youngs_modulus_pa: 200e9,
            wall_poisson_ratio: 0.3,
        }
    }
}

/// The stress path.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoadingConfig {
    /// Explicit list of target top-platen stresses, Pa (overrides the log-spaced series when
    /// not empty). The first is the seating stress; unloading stages are those below the maximum
    /// that come after it.
    pub stages_pa: Vec<f64>,
    /// Log-spaced loading: first (seating) stress, Pa.
    pub start_pa: f64,
    /// Log-spaced loading: largest stress, Pa.
    pub max_pa: f64,
    /// Log-spaced loading: stages per decade.
    pub stages_per_decade: usize,
    /// Unloading targets after the maximum, Pa, decreasing (may be empty).
    pub unload_pa: Vec<f64>,
}

impl Default for LoadingConfig {
    fn default() -> Self {
        LoadingConfig {
            stages_pa: Vec::new(),
            start_pa: 1e5,
            max_pa: 4e7,
            stages_per_decade: 2,
            unload_pa: vec![1e7, 1e6],
        }
    }
}

impl LoadingConfig {
    /// The full list of stage targets, Pa.
    pub fn stage_targets(&self) -> Vec<f64> {
        if !self.stages_pa.is_empty() {
            return self.stages_pa.clone();
        }
        let mut out = Vec::new();
        let decades = (self.max_pa / self.start_pa).log10();
        let n = (decades * self.stages_per_decade as f64 - 1e-9)
            .ceil()
            .max(0.0) as usize;
        for k in 0..n {
            out.push(self.start_pa * 10f64.powf(k as f64 / self.stages_per_decade as f64));
        }
        out.push(self.max_pa);
        out.extend(self.unload_pa.iter().copied());
        out
    }
}

/// Solver options.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SolverConfig {
    /// Time step as a fraction of the critical (Rayleigh) time step.
    pub time_step_safety: f64,
    /// Inertial mass over true mass for every grain (1 = off).
    pub density_scaling: f64,
    /// Grains smaller than this diameter (m) get the inertial mass of a grain of this size
    /// (times `density_scaling`), so fragments do not shrink the time step; 0 = off.
    pub scaling_min_diameter_m: f64,
    /// Cundall local damping coefficient, [0, 1).
    pub local_damping: f64,
    /// A stage is in equilibrium when the unbalanced-force ratio is below this.
    pub equilibrium_tolerance: f64,
    /// ... and the top platen stress is within this fraction of its target.
    pub stress_tolerance: f64,
    /// Largest inertial number the servo may impose (sets the platen's speed limit).
    pub max_inertial_number: f64,
    /// Servo gain as a fraction of the platen contact stiffness (PFC-style), (0, 1].
    pub servo_gain: f64,
    /// Largest factor by which the servo may raise its gain while the stress error closes
    /// slowly (1 = a fixed gain), [1, 1000].
    pub servo_max_boost: f64,
    /// Steps between equilibrium checks.
    pub check_interval: usize,
    /// Give up on a stage after this many steps.
    pub max_steps_per_stage: usize,
    /// Stop with a fault when two grains overlap by more than this fraction of the smaller
    /// radius (contacts of fragments still being separated excepted).
    pub max_overlap_ratio: f64,
    /// Largest two-step stability index a particle may keep: at each check, a particle whose
    /// contacts (dashpots and springs summed, local damping included) come within this
    /// fraction of the step's period-2 limit gets a larger inertial mass; 0 ≤ value ≤ 1, 0 = off.
    pub stability_limit: f64,
    /// Verlet skin as a fraction of the smallest diameter.
    pub skin_fraction: f64,
    /// Gravity, m/s² (downwards).
    pub gravity_m_s2: f64,
    /// Random seed: fixes the run.
    pub seed: u64,
    /// Worker threads, 0 = all cores. Results do not depend on it.
    pub threads: usize,
}

impl Default for SolverConfig {
    fn default() -> Self {
        SolverConfig {
            time_step_safety: 0.1,
            density_scaling: 1.0,
            scaling_min_diameter_m: 1.2e-3,
            local_damping: 0.7,
            equilibrium_tolerance: 1e-3,
            stress_tolerance: 0.01,
            max_inertial_number: 1e-3,
            servo_gain: 0.01,
            servo_max_boost: 1.0,
            check_interval: 100,
            max_steps_per_stage: 10_000_000,
            max_overlap_ratio: 0.5,
            stability_limit: 0.8,
            skin_fraction: 0.1,
            gravity_m_s2: 9.81,
            seed: 1,
            threads: 0,
        }
    }
}

/// Where `I_d = d/d₅₀` takes its `d₅₀` from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum D50Reference {
    /// The current grading of the assembly.
    Current,
    /// The initial grading.
    Initial,
}

/// Particle crushing.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CrushingConfig {
    /// `joint-probability`, `weibull-strength` or `none`.
    pub criterion: Criterion,
    /// `max-contact-force`, `octahedral`, `major-principal` or `mean`.
    pub tensile_measure: TensileMeasure,
    /// `two-spheres`, `four-spheres` or `apollonian`.
    pub pattern: FragmentPattern,
    /// `voids` (spread into the room around the parent) or `envelope` (inside it).
    pub placement: Placement,
    /// Weibull modulus `m`.
    pub weibull_modulus: f64,
    /// Characteristic strength at `d_ref_m`, Pa (`F/d²` scale).
    pub sigma_ref_pa: f64,
    /// Reference diameter, m.
    pub d_ref_m: f64,
    /// Size exponent `b` of `σ₀ ∝ d^(−b)`; absent = `3/m`.
    pub size_exponent: Option<f64>,
    /// Comminution limit, m: grains at or below it no longer break.
    pub d_min_m: f64,
    /// Steps between crushing checks (there is one more at each stage's equilibrium).
    pub check_interval: usize,
    /// Most grains replaced per check; the rest is carried to the next check.
    pub max_per_check: usize,
    /// At least this fraction of the particles may be replaced per check, so that the cap
    /// grows with the sample as it crushes (0 = `max_per_check` alone), in [0, 1].
    pub max_fraction_per_check: f64,
    /// Pace of the release of newborn fragments' overlaps, as the inertial number of their
    /// separation, `I_sep = v_rel √(ρ_inertial/σ_v)` (dimensionless): the fragments push their
    /// neighbours aside at `v_rel = I_sep √(σ_v/ρ_inertial)`.
    pub release_inertial_number: f64,
    /// The force a release may build at first, as a multiple of the assembly's mean normal
    /// contact force (0 = no cap); it doubles every `release_cap_doubling_steps` of the
    /// release's age, so a held release waits for its neighbours to give way and still ends.
    pub release_force_ratio: f64,
    /// Steps of a release's age over which its force cap doubles.
    pub release_cap_doubling_steps: usize,
    /// Diameter-index bins per factor of two.
    pub bins_per_octave: usize,
    /// Lower edge of the first bin, in `I_d`.
    pub lowest_diameter_index: f64,
    /// Number of bins.
    pub n_bins: usize,
    /// Fewest grains for a bin's own `p(f)`; smaller bins borrow from their neighbours.
    pub min_bin_count: usize,
    /// Levels per decade of `σ_v` of the grid on which the joint-probability hazard is
    /// integrated (each grain's `f` persists within a level); 0 = SCIENCE.md §4's
    /// single-interval formula, whose result depends on `check_interval`.
    pub hazard_levels_per_decade: f64,
    /// `current` or `initial`.
    pub d50_reference: D50Reference,
}

impl Default for CrushingConfig {
    fn default() -> Self {
        // Typical silica-sand values after McDowell (2002), not measurements.
        CrushingConfig {
            criterion: Criterion::JointProbability,
            tensile_measure: TensileMeasure::MaxContactForce,
            pattern: FragmentPattern::TwoSpheres,
            placement: Placement::Voids,
            weibull_modulus: 3.3,
            sigma_ref_pa: 37.5e6,
            d_ref_m: 2e-3,
            size_exponent: None,
            d_min_m: 0.3e-3,
            check_interval: 2000,
            max_per_check: 50,
            max_fraction_per_check: 0.0,
            release_inertial_number: 1e-3,
            release_force_ratio: 2.0,
            release_cap_doubling_steps: 20_000,
            bins_per_octave: 2,
            lowest_diameter_index: 0.0625,
            n_bins: 12,
            min_bin_count: 30,
            hazard_levels_per_decade: 50.0,
            d50_reference: D50Reference::Current,
        }
    }
}

impl CrushingConfig {
    /// The Weibull strength these keys describe.
    pub fn strength(&self) -> crate::crushing::strength::WeibullStrength {
        crate::crushing::strength::WeibullStrength {
            modulus: self.weibull_modulus,
            sigma_ref_pa: self.sigma_ref_pa,
            d_ref_m: self.d_ref_m,
            size_exponent: self.resolved_size_exponent(),
            d_min_m: self.d_min_m,
        }
    }

    /// `b`, with its default `3/m` resolved.
    pub fn resolved_size_exponent(&self) -> f64 {
        self.size_exponent.unwrap_or(3.0 / self.weibull_modulus)
    }
}

/// Output options.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    /// Write VTK files for ParaView at every recorded state.
    pub vtk: bool,
    /// Write the PNG/SVG plots.
    pub plots: bool,
    /// Wall-clock minutes between checkpoints within a stage (0 = only at recorded states).
    pub checkpoint_minutes: f64,
}

impl Default for OutputConfig {
    fn default() -> Self {
        OutputConfig {
            vtk: true,
            plots: true,
            checkpoint_minutes: 10.0,
        }
    }
}

/// Derived results: breakage indices and the analytic prediction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AnalysisConfig {
    /// Hardin's cut-off size, m (the comminution limit is used when larger).
    pub hardin_cutoff_m: f64,
    /// Fractal dimension `D` of Einav's ultimate grading (0 < D < 3).
    pub ultimate_fractal_dimension: f64,
    /// The analytic prediction (SCIENCE.md §4).
    pub prediction: crate::analysis::prediction::PredictionOptions,
}

impl Default for AnalysisConfig {
    fn default() -> Self {
        AnalysisConfig {
            hardin_cutoff_m: crate::analysis::breakage::HARDIN_CUTOFF_M,
            ultimate_fractal_dimension: crate::analysis::breakage::ULTIMATE_FRACTAL_DIMENSION,
            prediction: Default::default(),
        }
    }
}

impl AnalysisConfig {
    /// The sieves of a run whose grains span `d_lo..d_hi` (m): from below the finest fragment
    /// the comminution limit allows (apollonian's `d_min/3`) and the breakage indices' lower
    /// size, to above the largest grain.
    pub fn sieves(&self, d_lo: f64, d_hi: f64, d_min_m: f64) -> Vec<f64> {
        crate::analysis::breakage::sieve_series(
            d_lo.min(self.lower_size_m(d_min_m)).min(d_min_m / 3.0),
            d_hi,
        )
    }

    /// The lower size of the breakage indices, m: the cut-off or the comminution limit
    /// `d_min_m`, whichever is larger.
    pub fn lower_size_m(&self, d_min_m: f64) -> f64 {
        self.hardin_cutoff_m.max(d_min_m)
    }
}

/// A whole run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Grain material.
    pub material: MaterialConfig,
    /// Contact law.
    pub contact: ContactConfig,
    /// Sample.
    pub sample: SampleConfig,
    /// Oedometer cell.
    pub cell: CellConfig,
    /// Stress path.
    pub loading: LoadingConfig,
    /// Solver.
    pub solver: SolverConfig,
    /// Crushing.
    pub crushing: CrushingConfig,
    /// Outputs.
    pub output: OutputConfig,
    /// Derived results.
    pub analysis: AnalysisConfig,
    /// Folder that relative paths in the config are taken from (not a key).
    #[serde(skip)]
    pub base_dir: PathBuf,
}

/// Reading a config: syntax or unknown keys, or a bad value.
#[derive(Debug, thiserror::Error)]
pub enum ConfigReadError {
    /// The file could not be read.
    #[error("cannot read {path}: {cause}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        cause: std::io::Error,
    },
    /// TOML syntax, a wrong type or an unknown key (the message names line and key).
    #[error("{path}: {message}")]
    Parse {
        /// File.
        path: String,
        /// What toml said.
        message: String,
    },
    /// A value out of range.
    #[error("{path}: {cause}")]
    Invalid {
        /// File.
        path: String,
        /// Which value.
        cause: ConfigError,
    },
}

/// Keys that no longer exist, and what replaced them.
const REMOVED_KEYS: [(&str, &str, &str); 2] = [
    (
        "crushing",
        "sibling_force_cap",
        "removed: a release no longer holds at a fixed force cap (that hid the fragments' \
         volume); it always ends, at the pace of crushing.release_inertial_number, under a cap \
         that grows with its age (crushing.release_force_ratio, docs/crushing.md)",
    ),
    (
        "crushing",
        "sibling_decay_steps",
        "removed: the release's pace is crushing.release_inertial_number, the separation's \
         inertial number (docs/crushing.md)",
    ),
];

/// Refuses a config that sets a removed key, naming what replaced it (serde would only call
/// it unknown).
fn refuse_removed_keys(text: &str) -> Result<(), ConfigError> {
    let Ok(table) = text.parse::<toml::Table>() else {
        return Ok(()); // the typed parse reports the syntax error
    };
    for (section, key, why) in REMOVED_KEYS {
        if let Some(v) = table.get(section).and_then(|s| s.get(key)) {
            return Err(bad(&format!("{section}.{key}"), v, why));
        }
    }
    Ok(())
}

impl Config {
    /// Parses TOML text (`origin` names it in errors) and validates it.
    pub fn from_toml(text: &str, origin: &str, base_dir: &Path) -> Result<Config, ConfigReadError> {
        refuse_removed_keys(text).map_err(|cause| ConfigReadError::Invalid {
            path: origin.into(),
            cause,
        })?;
        let mut c: Config = toml::from_str(text).map_err(|e| ConfigReadError::Parse {
            path: origin.into(),
            message: e.to_string(),
        })?;
        c.base_dir = base_dir.to_path_buf();
        c.validate().map_err(|source| ConfigReadError::Invalid {
            path: origin.into(),
            cause: source,
        })?;
        Ok(c)
    }

    /// The embedded default, validated.
    pub fn embedded_default() -> Config {
        Config::from_toml(EXAMPLE_CONFIG, "<embedded default>", Path::new("."))
            .expect("embedded default config is valid")
    }

    /// The resolved config as TOML, every default filled in.
    pub fn to_toml(&self) -> String {
        let mut c = self.clone();
        c.crushing.size_exponent = Some(c.crushing.resolved_size_exponent());
        toml::to_string_pretty(&c).expect("config serialises")
    }

    /// Checks every value against its allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let m = &self.material;
        pos("material.density_kg_m3", m.density_kg_m3)?;
        pos("material.youngs_modulus_pa", m.youngs_modulus_pa)?;
        range(
            "material.poisson_ratio",
            m.poisson_ratio,
            -1.0,
            0.5,
            "-1 < value < 0.5",
        )?;
        nonneg("material.friction", m.friction)?;
        if !(m.restitution > 0.0 && m.restitution <= 1.0) {
            return Err(bad("material.restitution", m.restitution, "0 < value <= 1"));
        }
        nonneg("material.rolling_friction", m.rolling_friction)?;
        if self.contact.model == ContactModelName::Linear {
            pos(
                "contact.normal_stiffness_n_m",
                self.contact.normal_stiffness_n_m,
            )?;
            pos(
                "contact.shear_stiffness_n_m",
                self.contact.shear_stiffness_n_m,
            )?;
        }
        let s = &self.sample;
        if s.n_particles < 2 || s.n_particles > 50_000_000 {
            return Err(bad(
                "sample.n_particles",
                s.n_particles,
                "an integer from 2 to 50000000",
            ));
        }
        range(
            "sample.initial_void_ratio",
            s.initial_void_ratio,
            0.3,
            3.0,
            "0.3 < value < 3 (spheres jam near 0.56 when frictionless)",
        )?;
        pos("sample.void_ratio_tolerance", s.void_ratio_tolerance)?;
        if s.preparation_attempts == 0 || s.preparation_attempts > 20 {
            return Err(bad(
                "sample.preparation_attempts",
                s.preparation_attempts,
                "an integer from 1 to 20",
            ));
        }
        if !(0.0..=self.material.friction).contains(&s.preparation_friction) {
            return Err(bad(
                "sample.preparation_friction",
                s.preparation_friction,
                &format!(
                    "0 <= value <= material.friction (0 = start at the lowest, {})",
                    super::preparation::MIN_PREPARATION_FRICTION
                ),
            ));
        }
        let g = &s.grading;
        match g.kind {
            GradingKind::Uniform => {
                pos("sample.grading.d_min_m", g.d_min_m)?;
                if g.d_max_m < g.d_min_m || !g.d_max_m.is_finite() {
                    return Err(bad(
                        "sample.grading.d_max_m",
                        g.d_max_m,
                        "a diameter in m, >= sample.grading.d_min_m",
                    ));
                }
            }
            GradingKind::Table => {
                crate::analysis::grading::GradingCurve::new(g.sieve_m.clone(), g.percent_passing.clone())
                    .map_err(|e| bad("sample.grading", e, "sieve_m increasing and > 0, percent_passing non-decreasing from 0 to 100, same length >= 2"))?;
            }
            GradingKind::File => {
                if g.file.is_empty() {
                    return Err(bad(
                        "sample.grading.file",
                        "\"\"",
                        "the path of a sieve_m,percent_passing CSV",
                    ));
                }
            }
        }
        let c = &self.cell;
        if !(c.diameter_m == 0.0 || (c.diameter_m > 0.0 && c.diameter_m.is_finite())) {
            return Err(bad(
                "cell.diameter_m",
                c.diameter_m,
                "0 (automatic) or a diameter in m > 0",
            ));
        }
        range(
            "cell.height_to_diameter",
            c.height_to_diameter,
            0.05,
            20.0,
            "0.05 < value < 20",
        )?;
        nonneg("cell.wall_friction", c.wall_friction)?;
        nonneg("cell.platen_friction", c.platen_friction)?;
        pos("cell.wall_youngs_modulus_pa", c.wall_youngs_modulus_pa)?;
        range(
            "cell.wall_poisson_ratio",
            c.wall_poisson_ratio,
            -1.0,
            0.5,
            "-1 < value < 0.5",
        )?;
        let l = &self.loading;
        if l.stages_pa.is_empty() {
            pos("loading.start_pa", l.start_pa)?;
            if l.max_pa < l.start_pa || !l.max_pa.is_finite() {
                return Err(bad(
                    "loading.max_pa",
                    l.max_pa,
                    "a stress in Pa >= loading.start_pa",
                ));
            }
            if l.stages_per_decade == 0 || l.stages_per_decade > 100 {
                return Err(bad(
                    "loading.stages_per_decade",
                    l.stages_per_decade,
                    "an integer from 1 to 100",
                ));
            }
            for (k, &u) in l.unload_pa.iter().enumerate() {
                let prev = if k == 0 { l.max_pa } else { l.unload_pa[k - 1] };
                if !(u > 0.0 && u < prev) {
                    return Err(bad(
                        &format!("loading.unload_pa[{k}]"),
                        u,
                        "decreasing stresses in Pa, > 0 and below the previous stage",
                    ));
                }
            }
        } else {
            for (k, &v) in l.stages_pa.iter().enumerate() {
                pos(&format!("loading.stages_pa[{k}]"), v)?;
            }
        }
        let k = &self.crushing;
        pos("crushing.weibull_modulus", k.weibull_modulus)?;
        pos("crushing.sigma_ref_pa", k.sigma_ref_pa)?;
        pos("crushing.d_ref_m", k.d_ref_m)?;
        if let Some(b) = k.size_exponent {
            range(
                "crushing.size_exponent",
                b,
                -10.0,
                10.0,
                "a finite exponent, -10 < b < 10 (3/m by default)",
            )?;
        }
        nonneg("crushing.d_min_m", k.d_min_m)?;
        let d_largest = match g.kind {
            GradingKind::Uniform => Some(g.d_max_m),
            GradingKind::Table => g.sieve_m.last().copied(),
            GradingKind::File => None,
        };
        if let Some(d) = d_largest
            && k.criterion != Criterion::None
            && k.d_min_m >= d
        {
            return Err(bad(
                "crushing.d_min_m",
                k.d_min_m,
                &format!(
                    "a comminution limit in m below the largest grain ({d:e} m), or nothing can crush"
                ),
            ));
        }
        for (field, v) in [
            ("crushing.check_interval", k.check_interval),
            ("crushing.max_per_check", k.max_per_check),
            ("crushing.bins_per_octave", k.bins_per_octave),
            ("crushing.n_bins", k.n_bins),
            ("crushing.min_bin_count", k.min_bin_count),
        ] {
            if v == 0 {
                return Err(bad(field, 0, "an integer >= 1"));
            }
        }
        if !(0.0..=1.0).contains(&k.max_fraction_per_check) {
            return Err(bad(
                "crushing.max_fraction_per_check",
                k.max_fraction_per_check,
                "a fraction of the particles, 0 <= value <= 1 (0 = max_per_check alone)",
            ));
        }
        pos("crushing.lowest_diameter_index", k.lowest_diameter_index)?;
        if !(k.hazard_levels_per_decade == 0.0
            || (1.0..=1000.0).contains(&k.hazard_levels_per_decade))
        {
            return Err(bad(
                "crushing.hazard_levels_per_decade",
                k.hazard_levels_per_decade,
                "0 (no grid) or 1 <= value <= 1000 (default 50)",
            ));
        }
        if !(k.release_force_ratio >= 0.0 && k.release_force_ratio.is_finite()) {
            return Err(bad(
                "crushing.release_force_ratio",
                k.release_force_ratio,
                "a multiple of the mean contact force >= 0 (0 = no cap)",
            ));
        }
        if k.release_cap_doubling_steps == 0 {
            return Err(bad(
                "crushing.release_cap_doubling_steps",
                0,
                "an integer >= 1",
            ));
        }
        if !(k.release_inertial_number >= 1e-6 && k.release_inertial_number <= 0.1) {
            return Err(bad(
                "crushing.release_inertial_number",
                k.release_inertial_number,
                "1e-6 <= value <= 0.1 (quasi-static at 1e-3 or below)",
            ));
        }
        if !(self.output.checkpoint_minutes >= 0.0 && self.output.checkpoint_minutes.is_finite()) {
            return Err(bad(
                "output.checkpoint_minutes",
                self.output.checkpoint_minutes,
                "minutes >= 0 (0 = checkpoints only at recorded states)",
            ));
        }
        let a = &self.analysis;
        pos("analysis.hardin_cutoff_m", a.hardin_cutoff_m)?;
        range(
            "analysis.ultimate_fractal_dimension",
            a.ultimate_fractal_dimension,
            0.0,
            3.0,
            "0 < D < 3 (2.5 for crushed sands)",
        )?;
        let pr = &a.prediction;
        if !(pr.steps_per_decade >= 1.0 && pr.steps_per_decade <= 10_000.0) {
            return Err(bad(
                "analysis.prediction.steps_per_decade",
                pr.steps_per_decade,
                "1 <= value <= 10000 (default 50)",
            ));
        }
        if let Some([lo, hi]) = pr.sigma_range_pa
            && !(lo > 0.0 && hi > lo && hi.is_finite())
        {
            return Err(bad(
                "analysis.prediction.sigma_range_pa",
                format!("[{lo}, {hi}]"),
                "[low, high] in Pa with 0 < low < high",
            ));
        }
        let v = &self.solver;
        range(
            "solver.time_step_safety",
            v.time_step_safety,
            0.0,
            1.0,
            "0 < value < 1 (about 0.2)",
        )?;
        if !(v.density_scaling >= 1.0 && v.density_scaling.is_finite()) {
            return Err(bad(
                "solver.density_scaling",
                v.density_scaling,
                "a factor >= 1 (1 = off)",
            ));
        }
        nonneg("solver.scaling_min_diameter_m", v.scaling_min_diameter_m)?;
        if !(v.local_damping >= 0.0 && v.local_damping < 1.0) {
            return Err(bad(
                "solver.local_damping",
                v.local_damping,
                "0 <= value < 1 (about 0.7)",
            ));
        }
        range(
            "solver.equilibrium_tolerance",
            v.equilibrium_tolerance,
            0.0,
            1.0,
            "0 < value < 1 (about 1e-4)",
        )?;
        range(
            "solver.stress_tolerance",
            v.stress_tolerance,
            0.0,
            0.5,
            "0 < value < 0.5 (about 0.01)",
        )?;
        range(
            "solver.max_inertial_number",
            v.max_inertial_number,
            0.0,
            0.1,
            "0 < value < 0.1 (quasi-static below 1e-3)",
        )?;
        if !(v.servo_gain > 0.0 && v.servo_gain <= 1.0) {
            return Err(bad("solver.servo_gain", v.servo_gain, "0 < value <= 1"));
        }
        if !(1.0..=1000.0).contains(&v.servo_max_boost) {
            return Err(bad(
                "solver.servo_max_boost",
                v.servo_max_boost,
                "1 <= value <= 1000",
            ));
        }
        if v.check_interval == 0 {
            return Err(bad("solver.check_interval", 0, "an integer >= 1"));
        }
        if !(v.max_overlap_ratio > 0.0 && v.max_overlap_ratio <= 2.0) {
            return Err(bad(
                "solver.max_overlap_ratio",
                v.max_overlap_ratio,
                "a fraction of the smaller radius, 0 < value <= 2 (default 0.5)",
            ));
        }
        if !(0.0..=1.0).contains(&v.stability_limit) {
            return Err(bad(
                "solver.stability_limit",
                v.stability_limit,
                "0 <= value <= 1 (default 0.8; 0 = off)",
            ));
        }
        if v.max_steps_per_stage < v.check_interval {
            return Err(bad(
                "solver.max_steps_per_stage",
                v.max_steps_per_stage,
                "an integer >= solver.check_interval",
            ));
        }
        range(
            "solver.skin_fraction",
            v.skin_fraction,
            0.0,
            2.0,
            "0 < value < 2 (about 0.1)",
        )?;
        if !(v.gravity_m_s2 >= 0.0 && v.gravity_m_s2 < 1e3) {
            return Err(bad(
                "solver.gravity_m_s2",
                v.gravity_m_s2,
                "0 <= value < 1000",
            ));
        }
        if v.threads > 1024 {
            return Err(bad("solver.threads", v.threads, "0 (all cores) to 1024"));
        }
        Ok(())
    }
}

fn pos(field: &str, v: f64) -> Result<(), ConfigError> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(bad(field, v, "a finite number > 0"))
    }
}

fn nonneg(field: &str, v: f64) -> Result<(), ConfigError> {
    if v >= 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(bad(field, v, "a finite number >= 0"))
    }
}

fn range(field: &str, v: f64, lo: f64, hi: f64, allowed: &str) -> Result<(), ConfigError> {
    if v > lo && v < hi {
        Ok(())
    } else {
        Err(bad(field, v, allowed))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn example_parses_to_the_default() {
        let c = Config::embedded_default();
        let d = Config {
            base_dir: PathBuf::from("."),
            ..Default::default()
        };
        assert_eq!(c, d);
    }

    #[test]
    fn resolved_config_round_trips() {
        let mut c = Config::embedded_default();
        let back = Config::from_toml(&c.to_toml(), "x", Path::new(".")).unwrap();
        c.crushing.size_exponent = Some(3.0 / 3.3);
        assert_eq!(c, back);
    }

    /// Every `(section, key)` of a TOML table, sections dotted.
    fn keys(table: &toml::Table, prefix: &str, out: &mut Vec<String>) {
        for (k, v) in table {
            let name = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(t) => keys(t, &name, out),
                _ => out.push(name),
            }
        }
    }

    #[test]
    fn the_example_shows_every_key() {
        // The keys of the resolved default, every one filled in...
        let resolved: toml::Table = Config::default().to_toml().parse().unwrap();
        let mut wanted = Vec::new();
        keys(&resolved, "", &mut wanted);
        // ... and those the example writes, set or commented out (`# key = value`).
        let mut shown = Vec::new();
        let mut section = String::new();
        for line in EXAMPLE_CONFIG.lines() {
            let line = line.trim();
            if let Some(s) = line.strip_prefix('[') {
                section = s.split(']').next().unwrap().to_string();
            } else if let Some((k, _)) = line.trim_start_matches("# ").split_once(" =") {
                let k = k.trim();
                if !k.is_empty() && k.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
                    shown.push(format!("{section}.{k}"));
                }
            }
        }
        let missing: Vec<&String> = wanted.iter().filter(|k| !shown.contains(k)).collect();
        assert!(wanted.len() > 60, "{wanted:?}");
        assert!(missing.is_empty(), "grainbreak example lacks {missing:?}");
        // The optional keys the resolved default leaves out are shown commented.
        for k in [
            "analysis.prediction.sigma_range_pa",
            "analysis.prediction.cascade_depth",
        ] {
            assert!(shown.contains(&k.to_string()), "{k}");
        }
    }

    #[test]
    fn removed_keys_are_refused_naming_what_replaced_them() {
        let e = err("[crushing]\nsibling_force_cap = 0.1\n");
        assert!(
            e.contains("crushing.sibling_force_cap = 0.1")
                && e.contains("removed")
                && e.contains("crushing.release_inertial_number"),
            "{e}"
        );
        let e = err("[crushing]\nsibling_decay_steps = 20000\n");
        assert!(
            e.contains("crushing.sibling_decay_steps")
                && e.contains("crushing.release_inertial_number"),
            "{e}"
        );
        assert!(
            err("[crushing]\nrelease_inertial_number = 0.5\n")
                .contains("crushing.release_inertial_number = 0.5: 1e-6 <= value <= 0.1")
        );
        assert!(err("[crushing]\nplacement = \"inside\"\n").contains("unknown variant `inside`"));
    }

    fn err(text: &str) -> String {
        Config::from_toml(text, "t.toml", Path::new("."))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn bad_inputs_name_the_field() {
        assert!(err("[material]\npoisson_ratio = 0.7\n").contains("material.poisson_ratio = 0.7"));
        assert!(err("[material]\nfrictio = 0.5\n").contains("unknown field `frictio`"));
        assert!(err("[material]\nrestitution = 0\n").contains("0 < value <= 1"));
        assert!(err("[sample]\nn_particles = 1\n").contains("sample.n_particles"));
        assert!(
            err("[sample]\npreparation_friction = 0.6\n")
                .contains("sample.preparation_friction = 0.6")
        );
        assert!(err("[loading]\nstart_pa = 1e6\nmax_pa = 1e5\n").contains("loading.max_pa"));
        assert!(err("[loading]\nunload_pa = [1e6, 5e6]\n").contains("loading.unload_pa[1]"));
        assert!(err("[contact]\nmodel = \"hooke\"\n").contains("unknown variant `hooke`"));
        assert!(err("[solver]\nlocal_damping = 1.0\n").contains("solver.local_damping"));
        assert!(err("[solver]\nservo_max_boost = 0.5\n").contains("solver.servo_max_boost"));
        assert!(
            err("[solver]\nstability_limit = 1.5\n")
                .contains("solver.stability_limit = 1.5: 0 <= value <= 1")
        );
        assert!(err("[sample.grading]\nkind = \"table\"\nsieve_m = [1e-3, 2e-3]\npercent_passing = [50, 20]\n").contains("sample.grading"));
        assert!(err("[solver]\nseed = \"x\"\n").contains("invalid type"));
        assert!(err("[crushing]\nweibull_modulus = 0\n").contains("crushing.weibull_modulus = 0"));
        assert!(err("[crushing]\nsigma_ref_pa = -1e6\n").contains("crushing.sigma_ref_pa"));
        assert!(
            err("[crushing]\npattern = \"three-spheres\"\n")
                .contains("unknown variant `three-spheres`")
        );
        assert!(err("[crushing]\nd_min_m = 5e-3\n").contains("crushing.d_min_m"));
        assert!(err("[crushing]\ncriterion = \"maybe\"\n").contains("unknown variant"));
        assert!(
            err("[crushing]\nmax_fraction_per_check = 1.5\n")
                .contains("crushing.max_fraction_per_check = 1.5")
        );
    }

    #[test]
    fn log_spaced_stages() {
        let l = LoadingConfig {
            start_pa: 1e5,
            max_pa: 1e7,
            stages_per_decade: 2,
            unload_pa: vec![1e6],
            ..Default::default()
        };
        let s = l.stage_targets();
        assert_eq!(s.len(), 6);
        assert!((s[1] - 1e5 * 10f64.sqrt()).abs() < 1e-6);
        assert_eq!(s[4], 1e7);
        assert_eq!(s[5], 1e6);
    }
}
