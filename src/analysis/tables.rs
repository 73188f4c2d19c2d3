//! The rows of a run folder's tables (`compression.csv`, `grading.csv`, `particle_stats.csv`,
//! `f_histograms.csv`) and of a laboratory curve, as plain data. `io::tables` reads and writes
//! them.

/// One recorded state of `compression.csv`. SI units; compression positive.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CompressionRow {
    /// Stage (0 = seating).
    pub stage: usize,
    /// Time steps since the start.
    pub step: u64,
    /// The stage's target stress, Pa.
    pub target_pa: f64,
    /// Mean vertical stress, Pa.
    pub sigma_v_pa: f64,
    /// Top platen stress, Pa.
    pub sigma_top_pa: f64,
    /// Bottom platen stress, Pa.
    pub sigma_bottom_pa: f64,
    /// Ring radial stress, Pa.
    pub sigma_h_pa: f64,
    /// Void ratio of the geometric solid: the union of the spheres inside the cell, plus the
    /// volume declared lost as fines (`apollonian`).
    pub void_ratio: f64,
    /// Nominal void ratio: the sum of the sphere volumes (plus lost fines) as the solid.
    #[serde(default)]
    pub void_ratio_nominal: f64,
    /// Void ratio of the spheres alone (the union, without the lost fines).
    #[serde(default)]
    pub void_ratio_spheres: f64,
    /// Solid that takes no space, `(ΣV − V(∪B ∩ cell))/V_solid`.
    #[serde(default)]
    pub hidden_volume_fraction: f64,
    /// Overlaps of sibling fragments (of one parent), over the solid.
    #[serde(default)]
    pub lens_sibling_fraction: f64,
    /// Overlaps of every other pair, over the solid.
    #[serde(default)]
    pub lens_ordinary_fraction: f64,
    /// Parts of spheres beyond the platens and the ring, over the solid.
    #[serde(default)]
    pub wall_cap_fraction: f64,
    /// Volume declared lost as fines, m³.
    #[serde(default)]
    pub lost_volume_m3: f64,
    /// `1 − H/H₀`.
    pub axial_strain: f64,
    /// `σ_h/σ_v`.
    pub k0: f64,
    /// `2 × particle–particle contacts / N`.
    pub coordination_number: f64,
    /// Particles in the DEM.
    pub n_particles: usize,
    /// Crushing events so far.
    pub n_crushed: usize,
    /// Unbalanced-force ratio.
    pub unbalanced_force_ratio: f64,
    /// Inertial number of the stage.
    pub inertial_number: f64,
    /// Sample height, m.
    pub height_m: f64,
    /// Mass fraction of the sample that has been part of a crushed grain (lost fines included).
    pub crushed_fraction: f64,
    /// Volume the fragments born since the last state hid at birth, which their releases
    /// opened, m³.
    #[serde(default)]
    pub release_volume_m3: f64,
    /// `Σ σ_v ΔV` of those births: the work of opening that volume against `σ_v`, J.
    #[serde(default)]
    pub release_sigma_dv_j: f64,
    /// Elastic energy the releases put in since the last state, J.
    #[serde(default)]
    pub release_work_j: f64,
    /// Fastest particle in an unfinished release at a check since the last state, m/s.
    #[serde(default)]
    pub release_peak_speed_m_s: f64,
    /// Largest separation inertial number `v_rel √(ρ_inertial/σ_v)` of a release since the
    /// last state.
    #[serde(default)]
    pub release_inertial_number: f64,
    /// Median separation inertial number of the releases at the checks since the last state
    /// (the upper edge of its half-decade bin).
    #[serde(default)]
    pub release_inertial_number_p50: Option<f64>,
    /// Its 99th percentile.
    #[serde(default)]
    pub release_inertial_number_p99: Option<f64>,
    /// Median length of the releases that ended since the last state, steps (the upper edge of
    /// its half-decade bin).
    #[serde(default)]
    pub release_steps_p50: Option<f64>,
    /// Steps of the longest release that ended since the last state.
    #[serde(default)]
    pub release_steps_max: u64,
    /// Crushes since the last state of grains that touched (or were) a fragment whose release
    /// was unfinished.
    #[serde(default)]
    pub crushes_near_release: usize,
    /// Geometric void ratio when the stage first reached its target stress: `void_ratio`
    /// minus it is what the stage's crushing did at constant stress.
    #[serde(default)]
    pub void_ratio_at_target: Option<f64>,
    /// Size at 10 % passing, m (empty when below the finest sieve).
    pub d10_m: Option<f64>,
    /// Size at 30 % passing, m.
    pub d30_m: Option<f64>,
    /// Size at 50 % passing, m.
    pub d50_m: Option<f64>,
    /// Size at 60 % passing, m.
    pub d60_m: Option<f64>,
    /// `d₆₀/d₁₀`.
    pub cu: Option<f64>,
    /// `d₃₀²/(d₁₀ d₆₀)`.
    pub cz: Option<f64>,
    /// Hardin's relative breakage.
    pub br_hardin: Option<f64>,
    /// Einav's relative breakage.
    pub br_einav: Option<f64>,
    /// Fractal dimension fitted to the grading.
    pub fractal_dimension: Option<f64>,
    /// Lower end of the fractal fit, m.
    pub fractal_fit_low_m: Option<f64>,
    /// Upper end of the fractal fit, m.
    pub fractal_fit_high_m: Option<f64>,
    /// Coefficient of determination of the fractal fit (below 0.95, or `D < 0`: not fractal
    /// yet).
    #[serde(default)]
    pub fractal_fit_r_squared: Option<f64>,
}

/// One row of `grading.csv`: mass percent passing at one sieve of one recorded state.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GradingRow {
    /// Stage.
    pub stage: usize,
    /// Step.
    pub step: u64,
    /// Mean vertical stress, Pa.
    pub sigma_v_pa: f64,
    /// Sieve aperture, m.
    pub sieve_m: f64,
    /// Mass percent passing.
    pub percent_passing: f64,
}

/// One row of `particle_stats.csv`: a diameter-index bin at a recorded state.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StatsRow {
    /// Stage.
    pub stage: usize,
    /// Step.
    pub step: u64,
    /// Mean vertical stress, Pa.
    pub sigma_v_pa: f64,
    /// Lower bin edge, `I_d`.
    pub i_d_low: f64,
    /// Upper bin edge, `I_d`.
    pub i_d_high: f64,
    /// Grains with contacts.
    pub count: usize,
    /// Grains without contacts.
    pub n_rattlers: usize,
    /// Mean contacts per grain with contacts.
    pub coordination_mean: f64,
    /// Mean normal contact force, N.
    pub contact_force_mean_n: f64,
    /// Mean `f`.
    pub f_mean: f64,
    /// 10th percentile of `f`.
    pub f_p10: f64,
    /// Median `f`.
    pub f_p50: f64,
    /// 90th percentile of `f`.
    pub f_p90: f64,
    /// `gamma`, `lognormal` or empty.
    pub fit: String,
    /// Gamma shape, or mean of `ln f`.
    pub fit_param1: Option<f64>,
    /// Gamma scale, or standard deviation of `ln f`.
    pub fit_param2: Option<f64>,
    /// `Σ h` since the previous state.
    pub hazard_sum: f64,
    /// `Σ w` since the previous state.
    pub weight_sum: f64,
    /// Expected count carried on.
    pub carried: f64,
    /// Fraction of the bin's grains at the previous state that crushed since.
    pub p_crush: f64,
}

/// One row of `f_histograms.csv`: the count of one `f` interval of one bin at one state.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HistogramRow {
    /// Stage.
    pub stage: usize,
    /// Step.
    pub step: u64,
    /// Mean vertical stress, Pa.
    pub sigma_v_pa: f64,
    /// Lower bin edge, `I_d`.
    pub i_d_low: f64,
    /// Upper bin edge, `I_d`.
    pub i_d_high: f64,
    /// Lower edge of the `f` interval.
    pub f_low: f64,
    /// Upper edge of the `f` interval (`inf` for the last).
    pub f_high: f64,
    /// Grains in it.
    pub count: usize,
}

/// A laboratory compression curve (`sigma_v_pa,void_ratio`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LabPoint {
    /// Vertical stress, Pa.
    pub sigma_v_pa: f64,
    /// Void ratio.
    pub void_ratio: f64,
}

/// One stress of `prediction.csv`: the analytic prediction of SCIENCE.md §4.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PredictionRow {
    /// Vertical stress, Pa.
    pub sigma_v_pa: f64,
    /// Mass fraction that has been part of a crushed grain.
    pub crushed_fraction: f64,
    /// Hardin's relative breakage.
    pub br_hardin: Option<f64>,
    /// Einav's relative breakage.
    pub br_einav: Option<f64>,
    /// Mass-median diameter, m.
    pub d50_m: f64,
}

/// One row of `prediction_grading.csv`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PredictionGradingRow {
    /// Vertical stress, Pa.
    pub sigma_v_pa: f64,
    /// Sieve aperture, m.
    pub sieve_m: f64,
    /// Mass percent passing.
    pub percent_passing: f64,
}
