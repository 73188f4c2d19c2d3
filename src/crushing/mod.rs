//! Particle crushing: tensile-stress measures, Weibull strength, the criteria, fragment
//! patterns and the replacement of crushed grains in the running assembly (SCIENCE.md §2–5).
//! Knows the engine, not the oedometer or files.

pub mod criterion;
pub mod fragments;
pub mod strength;
pub mod tensile;

use crate::analysis::grading::d50_of_spheres;
use crate::analysis::stress::{ParticleStressState, particle_stress_states};
use crate::dem::contact::law::ContactHistory;
use crate::dem::contact::pair_geometry;
use crate::dem::materials::{ContactModel, Material};
use crate::dem::{ParticleSet, World};
use crate::math::{DVec3, stream};
use criterion::{CheckOutcome, CheckedGrain, Criterion, decide};
use fragments::{FragmentPattern, Obstacle, ObstacleShape, Placement, spread_into_voids};
use rand::RngExt;
use std::collections::{BTreeMap, HashMap};
use strength::WeibullStrength;
use tensile::{TensileMeasure, tensile_stress};

/// Stream purposes.
const STRENGTH_PURPOSE: u64 = 0x57;
const ANGLE_PURPOSE: u64 = 0xA6;

/// Diameter-index bins, geometric in `I_d = d/d₅₀`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DiameterBins {
    /// Lower edge of the first bin.
    pub lowest: f64,
    /// Bins per factor of 2 in `I_d`.
    pub per_octave: usize,
    /// Number of bins; indices outside go to the first or last.
    pub count: usize,
}

impl DiameterBins {
    /// Bin of a diameter index.
    pub fn index(&self, i_d: f64) -> usize {
        let x = (i_d / self.lowest).log2() * self.per_octave as f64;
        (x.floor().max(0.0) as usize).min(self.count - 1)
    }

    /// Edges `(low, high)` of bin `k`.
    pub fn edges(&self, k: usize) -> (f64, f64) {
        let w = 1.0 / self.per_octave as f64;
        (
            self.lowest * 2f64.powf(k as f64 * w),
            self.lowest * 2f64.powf((k + 1) as f64 * w),
        )
    }
}

/// Everything the crushing needs to know.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct CrushingParameters {
    /// Criterion.
    pub criterion: Criterion,
    /// Tensile-stress measure.
    pub measure: TensileMeasure,
    /// Fragment pattern.
    pub pattern: FragmentPattern,
    /// Where the fragments go.
    pub placement: Placement,
    /// Strength.
    pub strength: WeibullStrength,
    /// Most grains replaced per check; the rest waits for the next check.
    pub max_per_check: usize,
    /// The cap grows with the sample: at least this fraction of the particles may be
    /// replaced per check (0 = the fixed `max_per_check` alone).
    pub max_fraction_per_check: f64,
    /// Pace of the release of newborn fragments' overlaps, as the inertial number of their
    /// separation `I_sep = v_rel √(ρ_inertial/σ_v)`: each reference overlap falls by
    /// `I_sep √(σ_v/ρ_inertial) Δt` per step (dimensionless).
    pub release_inertial_number: f64,
    /// A release may push at first with this multiple of the assembly's mean normal contact
    /// force (0 = no cap); the multiple doubles every `release_cap_doubling_steps` of the
    /// release's age, so that a release held by its neighbours waits for them to give way
    /// instead of building a force that throws them, and still ends.
    pub release_force_ratio: f64,
    /// Steps of a release's age over which its force cap doubles.
    pub release_cap_doubling_steps: usize,
    /// Diameter-index bins.
    pub bins: DiameterBins,
    /// Fewest grains for a bin's own `p(f)`.
    pub min_bin_count: usize,
    /// Stress grid of the joint-probability hazard.
    pub hazard_grid: criterion::HazardGrid,
    /// `d₅₀` for `I_d`, m; `None` = the current grading's.
    pub d50_fixed: Option<f64>,
    /// Run seed.
    pub seed: u64,
    /// Solid density, kg/m³.
    pub density: f64,
    /// Density scaling factor and the diameter below which inertia is raised, m.
    pub scaling: (f64, f64),
    /// Grain material, contact model and time-step safety (the step follows the fragments).
    pub time_step: (Material, ContactModel, f64),
}

impl CrushingParameters {
    /// Most grains one check may replace in a sample of `particles` particles: the larger of
    /// `max_per_check` and `max_fraction_per_check` of the particles (rounded down).
    pub fn cap(&self, particles: usize) -> usize {
        let scaled = (self.max_fraction_per_check * particles as f64).floor() as usize;
        self.max_per_check.max(scaled)
    }
}

/// What a grain remembers between checks.
#[derive(Clone, Copy, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct GrainMemory {
    /// Largest `σ_v` at which it was checked, Pa.
    pub sigma_prev: f64,
    /// Largest `σ_t` it had at a check, Pa.
    pub sigma_t_max: f64,
    /// Strength drawn at birth, Pa.
    pub strength: f64,
}

/// One crushing event.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct CrushEvent {
    /// Stage.
    pub stage: usize,
    /// Step.
    pub step: u64,
    /// Sample vertical stress, Pa.
    pub sigma_v_pa: f64,
    /// Id of the crushed grain.
    pub parent_id: u64,
    /// Its generation (0 = original grain).
    pub generation: u32,
    /// Its centre, m.
    pub position: [f64; 3],
    /// Its diameter, m.
    pub diameter_m: f64,
    /// Its tensile stress, Pa.
    pub tensile_stress_pa: f64,
    /// Drawn strength (`weibull-strength`) or `σ₀(d)` (`joint-probability`), Pa.
    pub strength_pa: f64,
    /// Its hazard `h_i` (joint-probability only).
    pub hazard: Option<f64>,
    /// `σ_t / σ_v`.
    pub f: f64,
    /// `d / d₅₀`.
    pub i_d: f64,
    /// Ids of the fragments.
    pub fragment_ids: Vec<u64>,
    /// Fragment pattern.
    pub pattern: FragmentPattern,
    /// Elastic energy its contacts held just before, J.
    pub parent_elastic_j: f64,
    /// Kinetic energy of the fragments minus the parent's, J (inertial masses).
    pub kinetic_change_j: f64,
    /// Mass that left the DEM as fines, kg.
    pub mass_lost_kg: f64,
    /// Volume the fragments' overlaps hid at birth (`Σ V_fragment − V(∪ fragments)`), which
    /// their release must open, m³.
    pub release_volume_m3: f64,
    /// The grain touched, or was, a fragment whose release was unfinished.
    pub near_release: bool,
}

/// What the releases of fragment overlaps did since the last recorded state (SCIENCE.md §5).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReleaseLedger {
    /// Crushing events.
    pub events: usize,
    /// Events whose grain touched (or was) a fragment still in its release: cascades the
    /// push itself may cause.
    pub events_near_release: usize,
    /// Volume the events' fragments hid at birth, m³.
    pub volume_m3: f64,
    /// `Σ σ_v ΔV` of the events: the work of opening that volume against the vertical stress, J.
    pub sigma_dv_j: f64,
    /// Fastest particle in an unfinished release at a check, m/s.
    pub peak_speed_m_s: f64,
    /// Largest separation inertial number `v_rel √(ρ_inertial/σ_v)` of an unfinished release
    /// at a check.
    pub max_inertial_number: f64,
    /// The separation inertial numbers of the releases at the checks, counted in
    /// [`RELEASE_BINS`] bins of a half-decade from 1e-6 (the first bin takes all below, the
    /// last all above): one count per release per check.
    pub inertial_number_counts: [u64; RELEASE_BINS],
    /// Releases that ended, by their length in steps: half-decades from 1e3 (the first bin
    /// takes all shorter, the last all longer, up to 1e7).
    pub duration_counts: [u64; RELEASE_BINS - 6],
    /// Steps of the longest release that ended.
    pub longest_steps: u64,
}

/// Bins of [`ReleaseLedger::inertial_number_counts`]: half-decades from 1e-6 to 10.
pub const RELEASE_BINS: usize = 14;

impl ReleaseLedger {
    /// Counts a release's separation inertial number `i` at a check.
    fn count(&mut self, i: f64) {
        let bin = ((i.log10() + 6.0) * 2.0).floor();
        let bin = if bin.is_nan() {
            0.0
        } else {
            bin.clamp(0.0, (RELEASE_BINS - 1) as f64)
        };
        self.inertial_number_counts[bin as usize] += 1;
    }

    /// The separation inertial number below which a fraction `q` of the counts lie (the upper
    /// edge of the bin that holds the quantile); `None` without counts.
    pub fn inertial_number_quantile(&self, q: f64) -> Option<f64> {
        let total: u64 = self.inertial_number_counts.iter().sum();
        if total == 0 {
            return None;
        }
        let mut seen = 0;
        for (b, &n) in self.inertial_number_counts.iter().enumerate() {
            seen += n;
            if seen as f64 >= q * total as f64 {
                return Some(10f64.powf((b as f64 + 1.0) / 2.0 - 6.0));
            }
        }
        Some(f64::INFINITY)
    }

    /// Counts a release that ended after `steps` steps.
    fn count_duration(&mut self, steps: u64) {
        let bin = (((steps.max(1) as f64).log10() - 3.0) * 2.0).floor();
        let last = (self.duration_counts.len() - 1) as f64;
        self.duration_counts[bin.clamp(0.0, last) as usize] += 1;
        self.longest_steps = self.longest_steps.max(steps);
    }

    /// The length (steps) below which a fraction `q` of the ended releases lie (the upper
    /// edge of its half-decade bin); `None` when none ended.
    pub fn duration_quantile(&self, q: f64) -> Option<f64> {
        let total: u64 = self.duration_counts.iter().sum();
        let mut seen = 0;
        for (b, &n) in self.duration_counts.iter().enumerate() {
            seen += n;
            if total > 0 && seen as f64 >= q * total as f64 {
                return Some(10f64.powf((b as f64 + 1.0) / 2.0 + 3.0));
            }
        }
        None
    }

    /// Adds `o` to this ledger (maxima taken, counts summed).
    pub fn add(&mut self, o: &ReleaseLedger) {
        self.events += o.events;
        self.events_near_release += o.events_near_release;
        self.volume_m3 += o.volume_m3;
        self.sigma_dv_j += o.sigma_dv_j;
        self.peak_speed_m_s = self.peak_speed_m_s.max(o.peak_speed_m_s);
        self.max_inertial_number = self.max_inertial_number.max(o.max_inertial_number);
        for (a, b) in self
            .inertial_number_counts
            .iter_mut()
            .zip(o.inertial_number_counts)
        {
            *a += b;
        }
        for (a, b) in self.duration_counts.iter_mut().zip(o.duration_counts) {
            *a += b;
        }
        self.longest_steps = self.longest_steps.max(o.longest_steps);
    }
}

#[cfg(test)]
mod ledger_tests {
    use super::ReleaseLedger;

    #[test]
    fn the_ledger_counts_quantiles_and_adds_up() {
        let mut a = ReleaseLedger::default();
        for i in [2e-4, 5e-4, 9e-4, 2e-3] {
            a.count(i);
        }
        a.count_duration(40_000);
        // Half-decade bins: 9e-4 lies in [10^-3.5, 10^-3), 2e-3 in [10^-3, 10^-2.5).
        assert_eq!(a.inertial_number_quantile(0.75), Some(1e-3));
        assert!((a.inertial_number_quantile(1.0).unwrap() - 10f64.powf(-2.5)).abs() < 1e-15);
        assert_eq!(a.inertial_number_quantile(0.1), Some(10f64.powf(-3.5)));
        let mut b = ReleaseLedger::default();
        b.count_duration(900_000);
        b.add(&a);
        assert_eq!(b.longest_steps, 900_000);
        assert_eq!(b.duration_counts.iter().sum::<u64>(), 2);
        assert_eq!(b.inertial_number_counts.iter().sum::<u64>(), 4);
        // 40,000 steps lie in [10^4.5, 10^5).
        assert_eq!(b.duration_quantile(0.5), Some(1e5));
        assert_eq!(ReleaseLedger::default().duration_quantile(0.5), None);
    }
}

/// Per-bin sums since the last recorded state.
#[derive(Clone, Copy, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct BinTally {
    /// `Σ h` over the checks.
    pub hazard_sum: f64,
    /// `Σ w` over the checks.
    pub weight_sum: f64,
    /// Grains that crushed.
    pub crushed: usize,
}

/// The crushing state of a run.
#[derive(serde::Serialize, serde::Deserialize)]
pub struct Crusher {
    /// Parameters.
    pub params: CrushingParameters,
    /// Memory per grain id.
    /// (Ordered, so that a checkpoint's bytes depend on the state alone.)
    pub memory: BTreeMap<u64, GrainMemory>,
    /// Expected count each bin carries.
    pub carried: Vec<f64>,
    /// Checks done.
    pub checks: u64,
    /// Every event so far.
    pub events: Vec<CrushEvent>,
    /// Mass lost as fines, kg.
    pub mass_lost_kg: f64,
    /// Largest energy change of one check's replacements, J.
    pub max_check_energy_j: f64,
    /// Sums since the last recorded state.
    pub tally: Vec<BinTally>,
    /// The releases since the last recorded state.
    pub release: ReleaseLedger,
    /// The step at which each unfinished release began, by its pair's ids (smaller first).
    release_births: BTreeMap<(u64, u64), u64>,
    /// Bin of every grain with contacts at the last recorded state.
    previous_bins: BTreeMap<u64, usize>,
    /// Events at the last recorded state.
    events_at_record: usize,
}

/// Upper edges of the `f` histogram bins of `f_histograms.csv` (0 to 10 by 0.1, then one bin
/// to infinity).
pub fn f_histogram_edges() -> Vec<f64> {
    let mut e: Vec<f64> = (1..=100).map(|k| k as f64 * 0.1).collect();
    e.push(f64::INFINITY);
    e
}

/// Statistics of one diameter-index bin at a recorded state (`particle_stats.csv`).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct BinStatistics {
    /// Lower edge in `I_d`.
    pub i_d_low: f64,
    /// Upper edge in `I_d`.
    pub i_d_high: f64,
    /// Grains with at least one contact.
    pub count: usize,
    /// Grains without contacts.
    pub n_rattlers: usize,
    /// Mean contacts of the grains with contacts.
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
    /// Better of the gamma and log-normal fits.
    pub fit: Option<crate::analysis::statistics::Fit>,
    /// `Σ h` since the previous state.
    pub hazard_sum: f64,
    /// `Σ w` since the previous state.
    pub weight_sum: f64,
    /// Expected count carried to the next check.
    pub carried: f64,
    /// Fraction of the bin's grains at the previous state that crushed since.
    pub p_crush: f64,
    /// Histogram of `f` (counts per [`f_histogram_edges`] bin).
    pub f_histogram: Vec<usize>,
}

impl Crusher {
    /// Starts with every grain of `p` at rest in memory (strengths drawn from their streams).
    pub fn new(params: CrushingParameters, p: &ParticleSet) -> Self {
        let n_bins = params.bins.count;
        let mut c = Crusher {
            memory: BTreeMap::new(),
            carried: vec![0.0; n_bins],
            checks: 0,
            events: Vec::new(),
            mass_lost_kg: 0.0,
            max_check_energy_j: 0.0,
            tally: vec![BinTally::default(); n_bins],
            release: ReleaseLedger::default(),
            release_births: BTreeMap::new(),
            previous_bins: BTreeMap::new(),
            events_at_record: 0,
            params,
        };
        for k in 0..p.len() {
            c.remember_newborn(p.id[k], 2.0 * p.radius[k]);
        }
        c
    }

    fn remember_newborn(&mut self, id: u64, d: f64) {
        let u: f64 = stream(self.params.seed, id, STRENGTH_PURPOSE).random();
        let strength = self.params.strength.draw(d, 1.0 - u);
        self.memory.insert(
            id,
            GrainMemory {
                strength,
                ..Default::default()
            },
        );
    }

    /// The `d₅₀` that `I_d` refers to now, m.
    pub fn d50(&self, p: &ParticleSet) -> f64 {
        self.params.d50_fixed.unwrap_or_else(|| {
            d50_of_spheres(&p.radius.iter().map(|r| 2.0 * r).collect::<Vec<_>>())
        })
    }

    /// Characteristic tensile stress, `f` and bin of every particle under `sigma_v` (Pa).
    pub fn classify(
        &self,
        p: &ParticleSet,
        states: &[ParticleStressState],
        sigma_v: f64,
    ) -> Vec<(f64, f64, usize)> {
        let d50 = self.d50(p);
        (0..p.len())
            .map(|k| {
                let d = 2.0 * p.radius[k];
                let st = tensile_stress(
                    self.params.measure,
                    &states[k].stress,
                    states[k].max_normal_force,
                    d,
                );
                (st, st / sigma_v, self.params.bins.index(d / d50))
            })
            .collect()
    }

    /// One crushing check under the sample's vertical stress `sigma_v` (Pa): decides who
    /// crushes and replaces them. Returns the number of grains replaced.
    pub fn check(&mut self, w: &mut World, sigma_v: f64, stage: usize) -> usize {
        if self.params.criterion == Criterion::None || sigma_v <= 0.0 {
            return 0;
        }
        let states = particle_stress_states(w);
        let cls = self.classify(&w.particles, &states, sigma_v);
        let p = &w.particles;
        // A fragment still being separated from its siblings has no stress of its own yet:
        // its release contacts are left out of it, so what remains is the push of the release
        // on its neighbours, unbalanced. It is not eligible (nor in `p(f)`) until it ends.
        let in_release = w.contacts.particles_in_release(p.len());
        let mut idx = Vec::new();
        let mut grains = Vec::new();
        for k in 0..p.len() {
            let d = 2.0 * p.radius[k];
            if states[k].contacts == 0 || in_release[k] || !self.params.strength.breakable(d) {
                continue;
            }
            let m = self.memory.get(&p.id[k]).copied().unwrap_or_default();
            grains.push(CheckedGrain {
                id: p.id[k],
                diameter: d,
                sigma_t: cls[k].0,
                f: cls[k].1,
                bin: cls[k].2,
                sigma_prev: m.sigma_prev,
                sigma_t_max: m.sigma_t_max,
                strength: m.strength,
            });
            idx.push(k);
        }
        let out: CheckOutcome = decide(
            self.params.criterion,
            &grains,
            self.params.bins.count,
            &self.params.strength,
            self.params.hazard_grid,
            sigma_v,
            &self.carried,
            self.params.min_bin_count,
            self.params.seed,
            self.checks,
        );
        self.checks += 1;
        for (b, t) in out.bins.iter().zip(self.tally.iter_mut()) {
            t.hazard_sum += b.hazard_sum;
            t.weight_sum += b.weight_sum;
        }
        self.carried = out.bins.iter().map(|b| b.carried_out).collect();
        // The cap: the most certain first; what it leaves is carried (joint-probability) or
        // still over its strength at the next check (weibull-strength).
        let mut chosen: Vec<usize> = (0..grains.len()).filter(|&g| out.crush[g]).collect();
        chosen.sort_by(|&a, &b| {
            out.priority[a]
                .total_cmp(&out.priority[b])
                .then(grains[a].id.cmp(&grains[b].id))
        });
        let cap = self.params.cap(w.particles.len());
        if chosen.len() > cap {
            for &g in &chosen[cap..] {
                if self.params.criterion == Criterion::JointProbability {
                    self.carried[grains[g].bin] += 1.0;
                }
            }
            chosen.truncate(cap);
        }
        for g in &grains {
            let m = self.memory.entry(g.id).or_default();
            m.sigma_prev = m.sigma_prev.max(sigma_v);
            m.sigma_t_max = m.sigma_t_max.max(g.sigma_t);
        }
        if chosen.is_empty() {
            return 0;
        }
        // Replace in particle order, so ids and positions do not depend on the decision order.
        let mut parents: Vec<(usize, usize)> = chosen.iter().map(|&g| (idx[g], g)).collect();
        parents.sort_unstable();
        let energy_before = stored_elastic_energy(w) + w.kinetic_energy();
        let d50 = self.d50(&w.particles);
        let n = self.replace(w, &parents, &grains, &out, &states, sigma_v, stage, d50);
        let change = stored_elastic_energy(w) + w.kinetic_energy() - energy_before;
        w.energy.replacement_j += change;
        self.max_check_energy_j = self.max_check_energy_j.max(change.abs());
        n
    }

    #[allow(clippy::too_many_arguments)]
    fn replace(
        &mut self,
        w: &mut World,
        parents: &[(usize, usize)],
        grains: &[CheckedGrain],
        out: &CheckOutcome,
        states: &[ParticleStressState],
        sigma_v: f64,
        stage: usize,
        d50: f64,
    ) -> usize {
        let prm = self.params.clone();
        let p = &w.particles;
        let in_release = w.contacts.particles_in_release(p.len());
        let mut keep = vec![true; p.len()];
        let mut added = ParticleSet {
            next_id: p.next_id,
            ..Default::default()
        };
        let mut events = Vec::new();
        // Each parent's fragments, as a range of `added`.
        let mut broods: HashMap<usize, std::ops::Range<usize>> = HashMap::new();
        let reach = match prm.placement {
            Placement::Envelope => None,
            // A fragment spread to where its sibling just touches it reaches 1.59 r.
            Placement::Voids => Some(2.6),
            Placement::Reinsert => Some(fragments::REINSERT_REACH),
        };
        let near = reach.map(|reach| Neighbourhood::new(p, reach));
        for &(k, g) in parents {
            keep[k] = false;
            let (x, r, v, om) = (p.pos[k], p.radius[k], p.vel[k], p.omega[k]);
            let (_, dirs) = states[k].stress.eigen();
            let angle = 2.0
                * std::f64::consts::PI
                * stream(prm.seed, p.id[k], ANGLE_PURPOSE).random::<f64>();
            let first = added.len();
            let mut ids = Vec::new();
            let mut frags = prm.pattern.fragments(r, dirs, angle);
            if let Some(near) = &near {
                let obstacles = near.obstacles(w, k, &keep, &added);
                frags = match prm.placement {
                    Placement::Reinsert => {
                        fragments::reinsert(&frags, x, r, &obstacles, 0.5 * prm.strength.d_min_m)
                    }
                    _ => spread_into_voids(&frags, x, &obstacles),
                };
            }
            for f in frags {
                let id = added.push(x + f.offset, f.radius, prm.density);
                let a = added.len() - 1;
                added.vel[a] = v + om.cross(f.offset);
                added.omega[a] = om;
                added.generation[a] = p.generation[k] + 1;
                ids.push(id);
            }
            broods.insert(k, first..added.len());
            let ke_parent = 0.5 * p.inertial_mass[k] * v.length_squared()
                + 0.5 * p.inertia[k] * om.length_squared();
            let grain = &grains[g];
            let near_release = in_release[k]
                || w.contacts.pairs_of(k).any(|(pair, _)| {
                    in_release[w.contacts.i[pair] as usize]
                        || in_release[w.contacts.j[pair] as usize]
                });
            events.push(CrushEvent {
                stage,
                step: w.step,
                sigma_v_pa: sigma_v,
                parent_id: p.id[k],
                generation: p.generation[k],
                position: x.to_array(),
                diameter_m: 2.0 * r,
                tensile_stress_pa: grain.sigma_t,
                strength_pa: if prm.criterion == Criterion::WeibullStrength {
                    grain.strength
                } else {
                    prm.strength.sigma0(2.0 * r)
                },
                hazard: (prm.criterion == Criterion::JointProbability).then_some(out.hazard[g]),
                f: grain.f,
                i_d: 2.0 * r / d50,
                fragment_ids: ids,
                pattern: prm.pattern,
                parent_elastic_j: particle_elastic_energy(w, k),
                kinetic_change_j: -ke_parent,
                mass_lost_kg: p.mass[k] * (1.0 - prm.pattern.placed_volume_fraction()),
                release_volume_m3: birth_overlap(&added, first..added.len()),
                near_release,
            });
        }
        added.apply_density_scaling(prm.scaling.0, 0.5 * prm.scaling.1, prm.density);
        let mean_force = w.last.pairs.force_sum_n / w.last.pairs.touching.max(1) as f64;
        let seeds = release_seeds(
            w,
            parents,
            &broods,
            &added,
            release_speed(prm.release_inertial_number, sigma_v),
            self.release_cap(0) * mean_force,
        );
        for (key, _) in &seeds {
            self.release_births.insert(*key, w.step);
        }
        // Fragments' kinetic energy (inertial masses) completes each event's change.
        let mut a = 0;
        for e in &mut events {
            for _ in 0..e.fragment_ids.len() {
                e.kinetic_change_j += 0.5 * added.inertial_mass[a] * added.vel[a].length_squared()
                    + 0.5 * added.inertia[a] * added.omega[a].length_squared();
                a += 1;
            }
        }
        for a in 0..added.len() {
            self.remember_newborn(added.id[a], 2.0 * added.radius[a]);
        }
        for &(k, g) in parents {
            self.memory.remove(&w.particles.id[k]);
            self.tally[grains[g].bin].crushed += 1;
        }
        for e in &events {
            self.mass_lost_kg += e.mass_lost_kg;
            self.release.events += 1;
            self.release.events_near_release += e.near_release as usize;
            self.release.volume_m3 += e.release_volume_m3;
            self.release.sigma_dv_j += e.sigma_v_pa * e.release_volume_m3;
        }
        self.events.extend(events);
        w.contacts.seeded.extend(seeds);
        w.replace_particles(&keep, &added);
        // The time step follows the smallest (inertial) fragment.
        let (mat, model, safety) = prm.time_step;
        let dt = safety * crate::dem::integrator::critical_time_step(&w.particles, &mat, &model);
        if dt < w.solver.dt {
            w.solver.dt = dt;
        }
        parents.len()
    }

    /// At an equilibrium check under the vertical stress `sigma_v` (Pa): sets the pace of
    /// every unfinished release to the present stress (`δ_ref` falls by
    /// `I_sep √(σ_v/ρ) Δt` per step, `ρ` the larger inertial density of the pair), notes the
    /// releases' speeds, and returns the ids of their grains in particle order (empty when
    /// every release has ended).
    pub fn pace_releases(&mut self, w: &mut World, sigma_v: f64) -> Vec<u64> {
        let p = &w.particles;
        let speed = release_speed(self.params.release_inertial_number, sigma_v);
        let mean_force = w.last.pairs.force_sum_n / w.last.pairs.touching.max(1) as f64;
        let mut grains = Vec::new();
        let mut paces = Vec::new();
        let mut births = BTreeMap::new();
        for pair in w.contacts.releasing() {
            let (a, b) = (w.contacts.i[pair] as usize, w.contacts.j[pair] as usize);
            let n = (p.pos[a] - p.pos[b]).normalize_or_zero();
            let v_rel = (p.vel[a] - p.vel[b]).dot(n).abs();
            let rho = inertial_density(p, a).max(inertial_density(p, b));
            let l = &mut self.release;
            l.peak_speed_m_s = l
                .peak_speed_m_s
                .max(p.vel[a].length())
                .max(p.vel[b].length());
            let key = (p.id[a].min(p.id[b]), p.id[a].max(p.id[b]));
            let born = self.release_births.get(&key).copied().unwrap_or(w.step);
            births.insert(key, born);
            if sigma_v > 0.0 {
                let i_sep = v_rel * (rho / sigma_v).sqrt();
                l.max_inertial_number = l.max_inertial_number.max(i_sep);
                l.count(i_sep);
                let cap = self.release_cap(w.step - born) * mean_force;
                paces.push((pair, speed(rho) * w.solver.dt, cap));
            }
            grains.extend([a, b]);
        }
        for (key, born) in &self.release_births {
            if !births.contains_key(key) {
                self.release.count_duration(w.step - born);
            }
        }
        self.release_births = births;
        w.contacts.set_release_paces(&paces);
        grains.sort_unstable();
        grains.dedup();
        grains.into_iter().map(|k| w.particles.id[k]).collect()
    }

    /// The force cap of a release `age` steps old, as a multiple of the mean contact force
    /// (0 = none).
    fn release_cap(&self, age: u64) -> f64 {
        let doubling = self.params.release_cap_doubling_steps.max(1) as f64;
        self.params.release_force_ratio * (age as f64 / doubling).exp2()
    }

    /// The releases since the last call (the last recorded state); starts the next period.
    pub fn take_release_ledger(&mut self) -> ReleaseLedger {
        std::mem::take(&mut self.release)
    }

    /// The family of every particle: its parent's id for a fragment, `u64::MAX` for an
    /// original grain (fragments of one parent are siblings).
    pub fn families(&self, p: &ParticleSet) -> Vec<u64> {
        let parent: HashMap<u64, u64> = self
            .events
            .iter()
            .flat_map(|e| e.fragment_ids.iter().map(move |&f| (f, e.parent_id)))
            .collect();
        p.id.iter()
            .map(|id| parent.get(id).copied().unwrap_or(u64::MAX))
            .collect()
    }

    /// Statistics per diameter-index bin at a recorded state under `sigma_v` (Pa); starts the
    /// sums for the next state.
    pub fn record_statistics(&mut self, w: &World, sigma_v: f64) -> Vec<BinStatistics> {
        use crate::analysis::statistics::{best_fit, quantile};
        let nb = self.params.bins.count;
        let states = particle_stress_states(w);
        let cls = self.classify(&w.particles, &states, sigma_v.max(f64::MIN_POSITIVE));
        let edges = f_histogram_edges();
        let mut f_by_bin: Vec<Vec<f64>> = vec![Vec::new(); nb];
        let (mut rattlers, mut contacts, mut force_sum) =
            (vec![0usize; nb], vec![0usize; nb], vec![0.0f64; nb]);
        let mut now_bins = BTreeMap::new();
        for k in 0..w.particles.len() {
            let b = cls[k].2;
            if states[k].contacts == 0 {
                rattlers[b] += 1;
                continue;
            }
            f_by_bin[b].push(cls[k].1);
            contacts[b] += states[k].contacts as usize;
            force_sum[b] += states[k].normal_force_sum;
            now_bins.insert(w.particles.id[k], b);
        }
        let mut previous_count = vec![0usize; nb];
        for &b in self.previous_bins.values() {
            previous_count[b] += 1;
        }
        let mut crushed_since = vec![0usize; nb];
        for e in &self.events[self.events_at_record..] {
            if let Some(&b) = self.previous_bins.get(&e.parent_id) {
                crushed_since[b] += 1;
            }
        }
        let tally = std::mem::replace(&mut self.tally, vec![BinTally::default(); nb]);
        let out = (0..nb)
            .map(|b| {
                let mut f = f_by_bin[b].clone();
                f.sort_by(f64::total_cmp);
                let n = f.len();
                let mut hist = vec![0usize; edges.len()];
                for &x in &f {
                    hist[edges.partition_point(|&e| e <= x).min(edges.len() - 1)] += 1;
                }
                let (lo, hi) = self.params.bins.edges(b);
                BinStatistics {
                    i_d_low: lo,
                    i_d_high: hi,
                    count: n,
                    n_rattlers: rattlers[b],
                    coordination_mean: if n > 0 {
                        contacts[b] as f64 / n as f64
                    } else {
                        0.0
                    },
                    contact_force_mean_n: if contacts[b] > 0 {
                        force_sum[b] / contacts[b] as f64
                    } else {
                        0.0
                    },
                    f_mean: if n > 0 {
                        f.iter().sum::<f64>() / n as f64
                    } else {
                        f64::NAN
                    },
                    f_p10: quantile(&f, 0.1),
                    f_p50: quantile(&f, 0.5),
                    f_p90: quantile(&f, 0.9),
                    fit: best_fit(&f),
                    hazard_sum: tally[b].hazard_sum,
                    weight_sum: tally[b].weight_sum,
                    carried: self.carried[b],
                    p_crush: if previous_count[b] > 0 {
                        crushed_since[b] as f64 / previous_count[b] as f64
                    } else {
                        0.0
                    },
                    f_histogram: hist,
                }
            })
            .collect();
        self.previous_bins = now_bins;
        self.events_at_record = self.events.len();
        out
    }
}

/// The particles of an assembly by cells, for the bodies around a crushed grain.
struct Neighbourhood {
    size: f64,
    reach: f64,
    cells: HashMap<[i64; 3], Vec<usize>>,
}

impl Neighbourhood {
    /// For fragments that reach at most `reach` parent radii from its centre: cells of
    /// `(reach + 1) r_max`, so that every body they may meet is within a cell.
    fn new(p: &ParticleSet, reach: f64) -> Self {
        let size = (reach + 1.0) * p.radius_range().1.max(f64::MIN_POSITIVE);
        let mut cells: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
        for (k, &x) in p.pos.iter().enumerate() {
            cells
                .entry(crate::math::grid_cell(x, size))
                .or_default()
                .push(k);
        }
        Neighbourhood { size, reach, cells }
    }

    /// What the fragments of parent `k` may not press into further than it did: the
    /// particles around it that stay (`keep`), the fragments placed so far in this check
    /// (`added`), and the walls.
    fn obstacles(&self, w: &World, k: usize, keep: &[bool], added: &ParticleSet) -> Vec<Obstacle> {
        let p = &w.particles;
        let (x, r) = (p.pos[k], p.radius[k]);
        let sphere = |c: DVec3, rc: f64| Obstacle {
            shape: ObstacleShape::Sphere(c, rc),
            allowed_overlap: (r + rc - (x - c).length()).max(0.0),
        };
        let c = crate::math::grid_cell(x, self.size);
        let mut out = Vec::new();
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(list) = self.cells.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) else {
                        continue;
                    };
                    for &q in list {
                        if keep[q]
                            && q != k
                            && (p.pos[q] - x).length() < self.reach * r + p.radius[q]
                        {
                            out.push(sphere(p.pos[q], p.radius[q]));
                        }
                    }
                }
            }
        }
        for a in 0..added.len() {
            if (added.pos[a] - x).length() < self.reach * r + added.radius[a] {
                out.push(sphere(added.pos[a], added.radius[a]));
            }
        }
        for wall in &w.walls {
            let (_, dist) = wall.normal_and_distance(x);
            out.push(Obstacle {
                shape: ObstacleShape::Wall(wall.shape),
                allowed_overlap: (r - dist).max(0.0),
            });
        }
        out
    }
}

/// The release's speed (m/s) for a pair of inertial density `rho` (kg/m³): the separation at
/// inertial number `i_sep` under `sigma_v` (Pa), `I_sep √(σ_v/ρ)`.
fn release_speed(i_sep: f64, sigma_v: f64) -> impl Fn(f64) -> f64 {
    move |rho| i_sep * (sigma_v.max(0.0) / rho).sqrt()
}

/// The volume the overlaps of fragments `brood` of `p` hide, `Σ V − V(∪)`, m³: what their
/// release must open.
fn birth_overlap(p: &ParticleSet, brood: std::ops::Range<usize>) -> f64 {
    use crate::analysis::union::{CellRegion, union_volume};
    let family = vec![0; brood.len()];
    let (pos, radius) = (&p.pos[brood.clone()], &p.radius[brood]);
    union_volume(pos, radius, &family, &CellRegion::unbounded()).hidden_m3()
}

/// Inertial density of particle `k` (inertial mass over volume), kg/m³.
fn inertial_density(p: &ParticleSet, k: usize) -> f64 {
    p.inertial_mass[k] / crate::dem::particles::sphere_volume(p.radius[k])
}

/// The reference overlaps of the newborn fragments (SCIENCE.md §5): every overlap of a
/// fragment with its siblings, and with the bodies its parent was still being separated from
/// (a surviving neighbour, or the fragments of a neighbour that crushed with it), starts at
/// zero force. Every other neighbour overlaps a fragment no more than it overlapped the
/// parent, so those contacts start plain. Each release falls at `speed(ρ) Δt` per step, `ρ`
/// the larger inertial density of the pair, under the force cap `force_cap_n` (N).
fn release_seeds(
    w: &World,
    parents: &[(usize, usize)],
    broods: &HashMap<usize, std::ops::Range<usize>>,
    added: &ParticleSet,
    speed: impl Fn(f64) -> f64,
    force_cap_n: f64,
) -> Vec<((u64, u64), ContactHistory)> {
    let p = &w.particles;
    let fragment = |a: usize| {
        (
            added.id[a],
            added.pos[a],
            added.radius[a],
            inertial_density(added, a),
        )
    };
    let mut seeds = Vec::new();
    let mut seed = |x: (u64, DVec3, f64, f64), y: (u64, DVec3, f64, f64)| {
        let overlap = x.2 + y.2 - (x.1 - y.1).length();
        if overlap > 0.0 {
            let step = speed(x.3.max(y.3)) * w.solver.dt;
            let history = ContactHistory {
                delta_ref: overlap,
                delta_ref_step: step,
                force_cap_n,
                ..Default::default()
            };
            seeds.push(((x.0.min(y.0), x.0.max(y.0)), history));
        }
    };
    for &(k, _) in parents {
        let brood = broods[&k].clone();
        for a in brood.clone() {
            for b in a + 1..brood.end {
                seed(fragment(a), fragment(b));
            }
        }
        for (pair, _) in w.contacts.pairs_of(k) {
            if w.contacts.reference_overlap(pair) <= 0.0 {
                continue;
            }
            let (i, j) = (w.contacts.i[pair] as usize, w.contacts.j[pair] as usize);
            let other = if i == k { j } else { i };
            match broods.get(&other) {
                // Two parents in one release, both crushed: their fragments, once.
                Some(theirs) if other > k => {
                    for a in brood.clone() {
                        for b in theirs.clone() {
                            seed(fragment(a), fragment(b));
                        }
                    }
                }
                Some(_) => {}
                None => {
                    let o = (
                        p.id[other],
                        p.pos[other],
                        p.radius[other],
                        inertial_density(p, other),
                    );
                    for a in brood.clone() {
                        seed(fragment(a), o);
                    }
                }
            }
        }
    }
    seeds
}

/// Elastic energy stored in the contacts of particle `k` (pairs and walls), J.
fn particle_elastic_energy(w: &World, k: usize) -> f64 {
    w.contacts
        .pairs_of(k)
        .map(|(pair, _)| pair_energy(w, pair))
        .sum::<f64>()
        + wall_energy(w, k)
}

/// Elastic energy of pair `pair`: the normal spring on `δ − δ_ref` and the tangential spring at
/// its last stiffness, J.
fn pair_energy(w: &World, pair: usize) -> f64 {
    let p = &w.particles;
    let c = &w.contacts;
    let (a, b) = (c.i[pair] as usize, c.j[pair] as usize);
    let (_, overlap, _, _) = pair_geometry(p.pos[a], p.radius[a], p.pos[b], p.radius[b]);
    let h = &c.history(pair);
    let r_eff = crate::dem::materials::effective_radius(p.radius[a], p.radius[b]);
    crate::dem::contact::law::normal_energy(&w.pair_params, r_eff, overlap - h.delta_ref)
        + 0.5 * h.tangential_stiffness * h.shear.length_squared()
}

/// Elastic energy of particle `k`'s wall contacts, J.
fn wall_energy(w: &World, k: usize) -> f64 {
    let p = &w.particles;
    w.wall_contacts
        .of(k)
        .iter()
        .map(|c| {
            let (h, wall) = (&c.history, &w.walls[c.wall as usize]);
            let (_, dist) = wall.normal_and_distance(p.pos[k]);
            crate::dem::contact::law::normal_energy(
                &wall.params,
                p.radius[k],
                p.radius[k] - dist - h.delta_ref,
            ) + 0.5 * h.tangential_stiffness * h.shear.length_squared()
        })
        .sum()
}

/// Elastic energy stored in every contact at the current positions and histories, J (normal
/// springs on `δ − δ_ref`, tangential springs at their last stiffness). Used around a
/// replacement, where the stored energy jumps.
pub fn stored_elastic_energy(w: &World) -> f64 {
    let pairs: f64 = (0..w.contacts.len()).map(|k| pair_energy(w, k)).sum();
    pairs
        + (0..w.particles.len())
            .map(|k| wall_energy(w, k))
            .sum::<f64>()
}
