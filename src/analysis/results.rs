//! Everything derived from a run's measured tables (SCIENCE.md §6): the gradings' sizes and
//! coefficients, the breakage indices and the compression-curve analysis. One function fills
//! the derived columns of `compression.csv`, for the run as it records and for `analyze`.

use super::breakage::{PassingCurve, breakage_indices, characteristic_sizes};
use super::compression::{CompressionAnalysis, CompressionState, analyze_compression};
use super::prediction::Prediction;
use super::tables::{CompressionRow, GradingRow, PredictionGradingRow, PredictionRow};

/// What the breakage indices are measured against.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct BreakageSettings {
    /// Lower size of Hardin's potential, Einav's areas and the fractal fit, m: Hardin's
    /// 0.074 mm (or a configured size) or the comminution limit, whichever is larger.
    pub lower_size_m: f64,
    /// Fractal dimension `D` of Einav's ultimate grading.
    pub ultimate_fractal_dimension: f64,
}

/// The grading of one recorded state.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GradingState {
    /// Stage.
    pub stage: usize,
    /// Step.
    pub step: u64,
    /// Mean vertical stress, Pa.
    pub sigma_v_pa: f64,
    /// Sieves, m, increasing.
    pub sieve_m: Vec<f64>,
    /// Mass percent passing each sieve.
    pub percent_passing: Vec<f64>,
}

impl GradingState {
    /// The curve.
    pub fn curve(&self) -> PassingCurve<'_> {
        PassingCurve::new(&self.sieve_m, &self.percent_passing)
    }

    /// Its rows of `grading.csv`.
    pub fn rows(&self) -> impl Iterator<Item = GradingRow> + '_ {
        self.sieve_m
            .iter()
            .zip(&self.percent_passing)
            .map(|(&s, &p)| GradingRow {
                stage: self.stage,
                step: self.step,
                sigma_v_pa: self.sigma_v_pa,
                sieve_m: s,
                percent_passing: p,
            })
    }
}

/// Groups the rows of `grading.csv` by recorded state (consecutive rows of one stage and step),
/// in file order; errors name the row whose sieves do not increase.
pub fn grading_states(rows: &[GradingRow]) -> Result<Vec<GradingState>, String> {
    let mut out: Vec<GradingState> = Vec::new();
    for (k, r) in rows.iter().enumerate() {
        match out.last_mut() {
            Some(g) if g.stage == r.stage && g.step == r.step => {
                if r.sieve_m <= *g.sieve_m.last().unwrap_or(&0.0) {
                    return Err(format!(
                        "row {}: sieve {} m does not increase within state (stage {}, step {})",
                        k + 1,
                        r.sieve_m,
                        r.stage,
                        r.step
                    ));
                }
                g.sieve_m.push(r.sieve_m);
                g.percent_passing.push(r.percent_passing);
            }
            _ => out.push(GradingState {
                stage: r.stage,
                step: r.step,
                sigma_v_pa: r.sigma_v_pa,
                sieve_m: vec![r.sieve_m],
                percent_passing: vec![r.percent_passing],
            }),
        }
    }
    Ok(out)
}

/// Largest size of a grading, m: its first sieve at 100 % passing.
pub fn largest_size(g: &GradingState) -> f64 {
    g.sieve_m
        .iter()
        .zip(&g.percent_passing)
        .find(|&(_, &p)| p >= 100.0)
        .map_or(*g.sieve_m.last().unwrap_or(&0.0), |(&s, _)| s)
}

/// Fills the grading and breakage columns of every row from the grading of the same state
/// (matched by stage and step; the first grading is the initial one). Rows without a grading
/// keep empty columns.
pub fn derive_compression_columns(
    rows: &mut [CompressionRow],
    gradings: &[GradingState],
    s: &BreakageSettings,
) {
    let Some(initial) = gradings.first() else {
        return;
    };
    let d_max = largest_size(initial);
    for r in rows.iter_mut() {
        let Some(g) = gradings
            .iter()
            .find(|g| g.stage == r.stage && g.step == r.step)
        else {
            continue;
        };
        let c = characteristic_sizes(g.curve());
        let b = breakage_indices(
            initial.curve(),
            g.curve(),
            s.lower_size_m,
            d_max,
            s.ultimate_fractal_dimension,
        );
        r.d10_m = c.d10_m;
        r.d30_m = c.d30_m;
        r.d50_m = c.d50_m;
        r.d60_m = c.d60_m;
        r.cu = c.cu;
        r.cz = c.cz;
        r.br_hardin = b.br_hardin;
        r.br_einav = b.br_einav;
        r.fractal_dimension = b.fractal_dimension;
        r.fractal_fit_low_m = b.fractal_fit_low_m;
        r.fractal_fit_high_m = b.fractal_fit_high_m;
        r.fractal_fit_r_squared = b.fractal_fit_r_squared;
    }
}

/// Index of the first unloading row: the one after the last row at the largest target stress
/// (`rows.len()` when the test never unloads).
pub fn first_unloading(rows: &[CompressionRow]) -> usize {
    let peak = rows.iter().map(|r| r.target_pa).fold(0.0, f64::max);
    rows.iter()
        .rposition(|r| r.target_pa == peak)
        .map_or(rows.len(), |k| k + 1)
}

/// The compression-curve analysis of the recorded states (the seating row is the first loading
/// state of the curve, but its K₀ is left out of the K₀ means).
pub fn analyze_rows(rows: &[CompressionRow]) -> CompressionAnalysis {
    let k_unload = first_unloading(rows);
    let states: Vec<CompressionState> = rows
        .iter()
        .enumerate()
        .map(|(k, r)| CompressionState {
            sigma_v_pa: r.sigma_v_pa,
            void_ratio: r.void_ratio,
            // The seated sample's K₀ is the preparation's, not the loading's (1.1–1.3 in
            // docs/validation.md): the K₀ means leave it out (they skip non-finite values).
            k0: if r.stage == 0 { f64::NAN } else { r.k0 },
            unloading: k >= k_unload,
        })
        .collect();
    analyze_compression(&states)
}

/// Void ratio of a compression curve at `sigma_v_pa`, interpolated linearly in `log σ_v` between
/// the loading states around it; `None` outside their range.
pub fn void_ratio_at(loading: &[(f64, f64)], sigma_v_pa: f64) -> Option<f64> {
    let x = sigma_v_pa.log10();
    loading.windows(2).find_map(|w| {
        let ((s0, e0), (s1, e1)) = (w[0], w[1]);
        let (x0, x1) = (s0.log10(), s1.log10());
        (x1 > x0 && x >= x0 && x <= x1).then(|| e0 + (x - x0) / (x1 - x0) * (e1 - e0))
    })
}

/// Differences of a simulated loading curve from laboratory points (`σ_v` Pa, `e`): the
/// root-mean-square and the largest `|e_DEM − e_lab|` at the laboratory stresses the
/// simulation covers, and how many it covers.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct CurveDifference {
    /// Root-mean-square difference in `e`.
    pub rms_void_ratio: f64,
    /// Largest absolute difference in `e`.
    pub max_void_ratio: f64,
    /// Stress of the largest difference, Pa.
    pub max_at_sigma_v_pa: f64,
    /// Laboratory points inside the simulated range.
    pub n_compared: usize,
    /// Laboratory points outside it (not compared).
    pub n_outside: usize,
}

/// Compares a simulated loading curve (increasing `σ_v`) with laboratory points; `None` when
/// no laboratory point lies within the simulated range.
pub fn curve_difference(loading: &[(f64, f64)], lab: &[(f64, f64)]) -> Option<CurveDifference> {
    let mut sq = 0.0;
    let (mut n, mut max, mut at) = (0usize, 0.0f64, f64::NAN);
    for &(s, e) in lab {
        if let Some(e_dem) = void_ratio_at(loading, s) {
            let d = (e_dem - e).abs();
            sq += d * d;
            n += 1;
            if d >= max {
                max = d;
                at = s;
            }
        }
    }
    (n > 0).then(|| CurveDifference {
        rms_void_ratio: (sq / n as f64).sqrt(),
        max_void_ratio: max,
        max_at_sigma_v_pa: at,
        n_compared: n,
        n_outside: lab.len() - n,
    })
}

/// The loading branch of a run as `(σ_v, e)`, stresses strictly increasing (a repeated or
/// lower stress keeps the earlier state).
pub fn loading_branch(rows: &[CompressionRow]) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    for r in &rows[..first_unloading(rows)] {
        if out.last().is_none_or(|l| r.sigma_v_pa > l.0) {
            out.push((r.sigma_v_pa, r.void_ratio));
        }
    }
    out
}

/// The tables of a prediction on the sieves `sieves_m`: per stress its crushed fraction,
/// breakage indices (against the prediction's own initial grading, so both start at 0) and
/// `d₅₀`, and its grading.
pub fn prediction_tables(
    p: &Prediction,
    sieves_m: &[f64],
    s: &BreakageSettings,
) -> (Vec<PredictionRow>, Vec<PredictionGradingRow>) {
    let initial = p.initial_percent_passing(sieves_m);
    let initial_curve = PassingCurve::new(sieves_m, &initial);
    let d_max = largest_size(&GradingState {
        stage: 0,
        step: 0,
        sigma_v_pa: 0.0,
        sieve_m: sieves_m.to_vec(),
        percent_passing: initial.clone(),
    });
    let (mut rows, mut grading) = (Vec::new(), Vec::new());
    for (k, st) in p.steps.iter().enumerate() {
        let passing = p.percent_passing(k, sieves_m);
        let b = breakage_indices(
            initial_curve,
            PassingCurve::new(sieves_m, &passing),
            s.lower_size_m,
            d_max,
            s.ultimate_fractal_dimension,
        );
        rows.push(PredictionRow {
            sigma_v_pa: st.sigma_v_pa,
            crushed_fraction: st.crushed_fraction,
            br_hardin: b.br_hardin,
            br_einav: b.br_einav,
            d50_m: st.d50_m,
        });
        grading.extend(
            sieves_m
                .iter()
                .zip(&passing)
                .map(|(&sieve_m, &percent_passing)| PredictionGradingRow {
                    sigma_v_pa: st.sigma_v_pa,
                    sieve_m,
                    percent_passing,
                }),
        );
    }
    (rows, grading)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(stage: usize, target: f64, s: f64, e: f64) -> CompressionRow {
        CompressionRow {
            stage,
            step: stage as u64 * 10,
            target_pa: target,
            sigma_v_pa: s,
            void_ratio: e,
            ..Default::default()
        }
    }

    /// Interpolation in `log σ_v`: halfway in the logarithm is halfway in `e`; the RMS and the
    /// largest difference are computed at the laboratory stresses inside the range only.
    #[test]
    fn lab_differences_by_hand() {
        let rows = [
            row(0, 1e5, 1e5, 0.8),
            row(1, 1e6, 1e6, 0.7),
            row(2, 1e7, 1e7, 0.5),
            row(3, 1e6, 1e6, 0.55),
        ];
        let load = loading_branch(&rows);
        assert_eq!(load.len(), 3);
        assert!((void_ratio_at(&load, 10f64.powf(6.5)).unwrap() - 0.6).abs() < 1e-12);
        let lab = [(10f64.powf(5.5), 0.74), (1e7, 0.52), (1e8, 0.1)];
        let d = curve_difference(&load, &lab).unwrap();
        // DEM at 10^5.5 is 0.75 (diff 0.01); at 1e7 0.5 (diff 0.02); 1e8 outside.
        assert_eq!((d.n_compared, d.n_outside), (2, 1));
        assert!(
            (d.rms_void_ratio - ((0.01f64.powi(2) + 0.02f64.powi(2)) / 2.0).sqrt()).abs() < 1e-12
        );
        assert!((d.max_void_ratio - 0.02).abs() < 1e-12 && d.max_at_sigma_v_pa == 1e7);
        assert_eq!(first_unloading(&rows), 3);
    }

    /// Gradings group by state; the derived columns of an unchanged grading give zero breakage,
    /// and the sizes come from the curve.
    #[test]
    fn derived_columns_of_an_unchanged_grading() {
        let sieves = [0.5e-3, 1e-3, 2e-3];
        let passing = [0.0, 50.0, 100.0];
        let mut rows = Vec::new();
        for (stage, step) in [(0usize, 0u64), (1, 10)] {
            for k in 0..3 {
                rows.push(GradingRow {
                    stage,
                    step,
                    sigma_v_pa: 1e5,
                    sieve_m: sieves[k],
                    percent_passing: passing[k],
                });
            }
        }
        let g = grading_states(&rows).unwrap();
        assert_eq!(g.len(), 2);
        assert_eq!(largest_size(&g[0]), 2e-3);
        let mut c = vec![row(0, 1e5, 1e5, 0.7), row(1, 1e6, 1e6, 0.6)];
        let s = BreakageSettings {
            lower_size_m: 0.074e-3,
            ultimate_fractal_dimension: 2.5,
        };
        derive_compression_columns(&mut c, &g, &s);
        assert!((c[1].d50_m.unwrap() - 1e-3).abs() < 1e-15);
        assert_eq!(c[1].br_hardin, Some(0.0));
        assert_eq!(c[1].br_einav, Some(0.0));
        rows.swap(0, 1);
        assert!(grading_states(&rows).is_err());
    }
}
