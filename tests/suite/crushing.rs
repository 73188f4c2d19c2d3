//! Crushing physics: tensile measures, replacement conservation, the criteria's statistics,
//! single-grain Weibull recovery and thread invariance (SCIENCE.md §2–5, §7 items 7 and 9).

use grainbreak::analysis::stress::particle_stress_states;
use grainbreak::analysis::weibull::fit_weibull;
use grainbreak::crushing::criterion::{CheckedGrain, Criterion, HazardGrid, decide};
use grainbreak::crushing::fragments::{FragmentPattern, Placement};
use grainbreak::crushing::strength::WeibullStrength;
use grainbreak::crushing::tensile::{TensileMeasure, tensile_stress};
use grainbreak::crushing::{Crusher, CrushingParameters, DiameterBins};
use grainbreak::dem::materials::{ContactModel, Material, PairParameters};
use grainbreak::dem::{ParticleSet, SolverParameters, Wall, WallShape, World};
use grainbreak::math::DVec3;
use grainbreak::protocol::single_particle::SingleParticleTest;
use rand::{RngExt, SeedableRng};

fn quartz() -> Material {
    Material {
        youngs_modulus_pa: 70e9,
        poisson_ratio: 0.3,
    }
}

/// Hertz–Mindlin between quartz grains: friction 0.5, restitution 0.5, no rolling resistance.
fn quartz_pair() -> PairParameters {
    PairParameters::new(
        ContactModel::HertzMindlin,
        &quartz(),
        &quartz(),
        0.5,
        0.5,
        0.0,
    )
}

fn silica(d_min: f64) -> WeibullStrength {
    WeibullStrength {
        modulus: 3.3,
        sigma_ref_pa: 37.5e6,
        d_ref_m: 2e-3,
        size_exponent: 3.0 / 3.3,
        d_min_m: d_min,
    }
}

/// SCIENCE.md §2: every tensile measure of a sphere squeezed between two platens by F is F/d².
#[test]
fn tensile_measures_of_a_squeezed_sphere_equal_f_over_d2() {
    let r = 1e-3;
    let delta = 1e-7;
    let pair = quartz_pair();
    let mut p = ParticleSet::default();
    p.push(DVec3::new(0.0, 0.0, r - delta), r, 2650.0);
    let walls = vec![
        Wall {
            name: "b".into(),
            shape: WallShape::Plane {
                point: DVec3::ZERO,
                normal: DVec3::Z,
            },
            velocity: DVec3::ZERO,
            params: pair,
        },
        Wall {
            name: "t".into(),
            shape: WallShape::Plane {
                point: DVec3::new(0.0, 0.0, 2.0 * r - 2.0 * delta),
                normal: -DVec3::Z,
            },
            velocity: DVec3::ZERO,
            params: pair,
        },
    ];
    let w = World::new(
        p,
        walls,
        pair,
        SolverParameters {
            dt: 1e-9,
            gravity: DVec3::ZERO,
            local_damping: 0.0,
            skin: 1e-4,
        },
    );
    let f = w.wall_contacts.force(0, 1).z.abs();
    assert!(f > 0.0 && (w.wall_contacts.force(0, 0).z - f).abs() < 1e-9 * f);
    let st = particle_stress_states(&w)[0];
    let d = 2.0 * r;
    for m in [
        TensileMeasure::MaxContactForce,
        TensileMeasure::Octahedral,
        TensileMeasure::MajorPrincipal,
        TensileMeasure::Mean,
    ] {
        let s = tensile_stress(m, &st.stress, st.max_normal_force, d);
        // The branch vectors end at mid-overlap, so the particle stress is low by δ/(2r).
        let rel = (s / (f / (d * d)) - 1.0).abs();
        println!("{m:?}: σ_t d²/F − 1 = {rel:.2e}");
        assert!(rel < 1e-4, "{m:?}: {rel}");
    }
}

/// A touching chain of moving, spinning grains, all weak enough to crush at the first check.
fn chain_world(n: usize) -> World {
    let pair = quartz_pair();
    let mut p = ParticleSet::default();
    let r = 0.75e-3;
    for k in 0..n {
        p.push(
            DVec3::new(k as f64 * (2.0 * r - 2e-6), 0.1e-3 * (k % 2) as f64, 0.0),
            r * (1.0 + 0.05 * k as f64),
            2650.0,
        );
        p.vel[k] = DVec3::new(0.01 * k as f64, -0.02, 0.005);
        p.omega[k] = DVec3::new(3.0, -1.0, 2.0 * k as f64);
    }
    World::new(
        p,
        vec![],
        pair,
        SolverParameters {
            dt: 1e-8,
            gravity: DVec3::ZERO,
            local_damping: 0.0,
            skin: 1e-4,
        },
    )
}

fn weak_params(pattern: FragmentPattern) -> CrushingParameters {
    CrushingParameters {
        criterion: Criterion::WeibullStrength,
        measure: TensileMeasure::MaxContactForce,
        pattern,
        placement: Placement::Envelope,
        strength: WeibullStrength {
            sigma_ref_pa: 1.0,
            ..silica(1e-4)
        },
        max_per_check: 100,
        max_fraction_per_check: 0.0,
        release_inertial_number: 1e-3,
        release_force_ratio: 2.0,
        release_cap_doubling_steps: 20_000,
        bins: DiameterBins {
            lowest: 0.0625,
            per_octave: 2,
            count: 12,
        },
        min_bin_count: 30,
        hazard_grid: HazardGrid {
            levels_per_decade: 50.0,
        },
        d50_fixed: None,
        seed: 9,
        density: 2650.0,
        scaling: (1.0, 0.0),
        time_step: (quartz(), ContactModel::HertzMindlin, 0.2),
    }
}

/// SCIENCE.md §7 item 9: mass and linear momentum across a replacement, to round-off; the
/// mass that apollonian loses is tracked exactly.
#[test]
fn replacement_conserves_mass_and_momentum() {
    for pattern in [
        FragmentPattern::TwoSpheres,
        FragmentPattern::FourSpheres,
        FragmentPattern::Apollonian,
    ] {
        let mut w = chain_world(6);
        let mass0 = w.particles.total_mass();
        let mom = |w: &World| -> DVec3 {
            (0..w.particles.len())
                .map(|k| w.particles.vel[k] * w.particles.mass[k])
                .sum()
        };
        let com = |w: &World| -> DVec3 {
            (0..w.particles.len())
                .map(|k| w.particles.pos[k] * w.particles.mass[k])
                .sum::<DVec3>()
                / w.particles.total_mass()
        };
        let (p0, c0) = (mom(&w), com(&w));
        let mut crusher = Crusher::new(weak_params(pattern), &w.particles);
        let n = crusher.check(&mut w, 1e5, 1);
        assert_eq!(
            n, 6,
            "{pattern:?}: every grain touches a neighbour and is weak"
        );
        let mass1 = w.particles.total_mass();
        let lost = crusher.mass_lost_kg;
        println!(
            "{pattern:?}: {} particles, mass change {:.2e}, lost {:.4e} kg",
            w.particles.len(),
            (mass1 + lost - mass0) / mass0,
            lost
        );
        assert!(
            ((mass1 + lost) - mass0).abs() < 1e-14 * mass0,
            "{pattern:?}"
        );
        if pattern == FragmentPattern::Apollonian {
            assert!((lost / mass0 - (1.0 - pattern.placed_volume_fraction())).abs() < 1e-12);
        } else {
            assert_eq!(lost, 0.0);
            assert!(
                (mom(&w) - p0).length() < 1e-14 * p0.length(),
                "{pattern:?}: momentum"
            );
            assert!(
                (com(&w) - c0).length() < 1e-12 * c0.length(),
                "{pattern:?}: centre of mass"
            );
        }
        assert_eq!(crusher.events.len(), 6);
        assert!(crusher.events.iter().all(|e| {
            e.generation == 0
                && e.fragment_ids.len()
                    == pattern
                        .fragments(1.0, [DVec3::X, DVec3::Y, DVec3::Z], 0.0)
                        .len()
        }));
        // Sibling contacts start at zero force: the replacement adds no elastic energy there.
        w.step().unwrap();
        let decaying = (0..w.contacts.len())
            .filter(|&k| w.contacts.reference_overlap(k) > 0.0)
            .count();
        if pattern != FragmentPattern::Apollonian {
            assert!(
                decaying >= 6,
                "{pattern:?}: {decaying} decaying sibling contacts"
            );
        }
    }
}

/// The cap on replacements per check: the fixed `max_per_check`, or the fraction of the
/// particles when that is larger. What it leaves crushes at the next check: under
/// weibull-strength a deferred grain is still over its strength.
#[test]
fn a_check_replaces_at_most_its_cap_and_the_cap_grows_with_the_sample() {
    let n = 20;
    for (fixed, fraction, cap, next_cap) in [(3, 0.0, 3, 3), (3, 0.25, 5, 6), (8, 0.25, 8, 8)] {
        let mut w = chain_world(n);
        let params = CrushingParameters {
            max_per_check: fixed,
            max_fraction_per_check: fraction,
            ..weak_params(FragmentPattern::TwoSpheres)
        };
        assert_eq!(params.cap(n), cap);
        let mut crusher = Crusher::new(params, &w.particles);
        // Every grain touches a neighbour and is weak: the first check is held to the cap.
        assert_eq!(crusher.check(&mut w, 1e5, 1), cap, "cap {cap}");
        assert_eq!(
            w.particles.len(),
            n + cap,
            "two-spheres adds one particle per event"
        );
        // Each event added a particle, so the fraction's cap has grown.
        assert_eq!(crusher.params.cap(w.particles.len()), next_cap);
        w.step().unwrap();
        assert_eq!(
            crusher.check(&mut w, 1e5, 1),
            next_cap,
            "the deferred grains come next"
        );
        assert_eq!(crusher.events.len(), cap + next_cap);
    }
}

/// SCIENCE.md §4: under weibull-strength, the number crushed per bin over a check agrees with
/// Σ w (variance Σ w(1 − w)), grains having survived their earlier stress.
#[test]
fn weibull_strength_crushes_sum_w_in_expectation() {
    let s = silica(0.0);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    let d = 1.5e-3;
    let mut grains = Vec::new();
    for id in 0..20_000u64 {
        let strength = s.draw(d, 1.0 - rng.random::<f64>());
        let first: f64 = 20e6 + 30e6 * rng.random::<f64>();
        if strength <= first {
            continue; // crushed at the first check
        }
        let second = first * (0.7 + 0.6 * rng.random::<f64>());
        grains.push(CheckedGrain {
            id,
            diameter: d,
            sigma_t: second,
            f: 1.0,
            bin: 0,
            sigma_prev: 1e6,
            sigma_t_max: first,
            strength,
        });
    }
    let out = decide(
        Criterion::WeibullStrength,
        &grains,
        1,
        &s,
        HazardGrid {
            levels_per_decade: 50.0,
        },
        2e6,
        &[0.0],
        30,
        1,
        0,
    );
    let crushed = out.crush.iter().filter(|&&c| c).count() as f64;
    let w = out.bins[0].weight_sum;
    let sd: f64 = out.weight.iter().map(|w| w * (1.0 - w)).sum::<f64>().sqrt();
    println!(
        "survivors {}, crushed {crushed}, Σw {w:.1}, sd {sd:.1}",
        grains.len()
    );
    assert!(
        (crushed - w).abs() < 3.0 * sd,
        "crushed {crushed}, Σw {w}, sd {sd}"
    );
}

/// SCIENCE.md §7 item 7: 300 grains at each of three sizes squeezed in DEM recover the input
/// Weibull modulus within 10 % and the size exponent within 15 %.
#[test]
fn single_grain_test_recovers_weibull_parameters() {
    let steel = Material {
        youngs_modulus_pa: 200e9,
        poisson_ratio: 0.3,
    };
    let t = SingleParticleTest {
        strength: silica(0.0),
        measure: TensileMeasure::MaxContactForce,
        grain: quartz(),
        platen: steel,
        density: 2650.0,
        model: ContactModel::HertzMindlin,
        seed: 4,
    };
    let fails = t.run(&[1e-3, 2e-3, 4e-3], 300);
    assert!(fails.iter().all(|f| f.failure_stress_pa.is_finite()));
    let samples: Vec<(f64, f64)> = fails
        .iter()
        .map(|f| (f.diameter_m, f.failure_stress_pa))
        .collect();
    let fit = fit_weibull(&samples, 2e-3, 0.02).unwrap();
    println!(
        "fitted m {:.3} (input 3.3), b {:.3} (input {:.3}), σ_ref {:.4e}",
        fit.modulus_m,
        fit.size_exponent_b,
        3.0 / 3.3,
        fit.sigma_ref_pa
    );
    assert!((fit.modulus_m / 3.3 - 1.0).abs() < 0.10);
    assert!((fit.size_exponent_b / (3.0 / 3.3) - 1.0).abs() < 0.15);
}

/// The engine copes with the particle count rising more than tenfold and radii spanning more
/// than a factor of 10 during a run (crushing issue, item 5); the Verlet list stays exact.
#[test]
fn engine_copes_with_tenfold_growth_and_wide_radii() {
    use grainbreak::dem::contact::law::ContactHistory;
    let pair = quartz_pair();
    let mut p = ParticleSet::default();
    for i in 0..5 {
        for j in 0..5 {
            for k in 0..4 {
                let big = (i + j + k) % 2 == 0;
                p.push(
                    DVec3::new(i as f64, j as f64, k as f64) * 3.3e-3,
                    if big { 1.66e-3 } else { 0.4e-3 },
                    2650.0,
                );
            }
        }
    }
    let n0 = p.len();
    let solver = SolverParameters {
        dt: 2e-8,
        gravity: DVec3::ZERO,
        local_damping: 0.7,
        skin: 2e-5,
    };
    let mut w = World::new(p, vec![], pair, solver);
    let pattern = FragmentPattern::FourSpheres;
    for generation in 0..3 {
        let p = &w.particles;
        // Large grains crush once, small ones at every generation.
        let crush: Vec<bool> = (0..p.len())
            .map(|k| p.radius[k] < 0.5e-3 || (generation == 0 && p.radius[k] > 1e-3))
            .collect();
        let mut added = ParticleSet {
            next_id: p.next_id,
            ..Default::default()
        };
        let mut seeds = Vec::new();
        for k in (0..p.len()).filter(|&k| crush[k]) {
            let first = added.len();
            for f in pattern.fragments(p.radius[k], [DVec3::X, DVec3::Y, DVec3::Z], 0.3) {
                added.push(p.pos[k] + f.offset, f.radius, 2650.0);
            }
            for a in first..added.len() {
                for b in a + 1..added.len() {
                    let ov = 2.0 * added.radius[a] - (added.pos[a] - added.pos[b]).length();
                    seeds.push((
                        (added.id[a], added.id[b]),
                        ContactHistory {
                            delta_ref: ov,
                            delta_ref_step: ov / 20.0,
                            ..Default::default()
                        },
                    ));
                }
            }
        }
        let keep: Vec<bool> = crush.iter().map(|c| !c).collect();
        w.contacts.seeded.extend(seeds);
        w.replace_particles(&keep, &added);
        for _ in 0..60 {
            w.step().unwrap();
        }
    }
    let n = w.particles.len();
    let (r_min, r_max) = w.particles.radius_range();
    println!(
        "{n0} -> {n} particles, radii {r_min:.3e} .. {r_max:.3e} (span {:.1}), {} candidate pairs",
        r_max / r_min,
        w.contacts.len()
    );
    assert!(n >= 10 * n0, "{n}");
    assert!(r_max / r_min > 10.0, "span {}", r_max / r_min);
    let p = &w.particles;
    assert!(p.pos.iter().all(|x| x.is_finite()));
    let listed: std::collections::BTreeSet<(u32, u32)> = (0..w.contacts.len())
        .map(|k| (w.contacts.i[k], w.contacts.j[k]))
        .collect();
    let touching =
        grainbreak::dem::contact::detection::find_pairs_brute_force(&p.pos, &p.radius, 0.0);
    assert!(!touching.is_empty());
    assert!(
        touching.iter().all(|q| listed.contains(q)),
        "a touching pair is missing from the Verlet list"
    );
}

/// 150 weak grains (σ_ref 12 MPa) that crush from about 1 MPa, released twenty times faster
/// than the default pace to keep the tests short (the bounds they check are the same).
fn weak_sample() -> grainbreak::protocol::config::Config {
    let mut c = grainbreak::protocol::config::Config::default();
    c.sample.n_particles = 150;
    c.sample.initial_void_ratio = 0.75;
    c.sample.preparation_attempts = 1;
    c.crushing.sigma_ref_pa = 12e6;
    c.crushing.release_inertial_number = 0.02;
    c
}

/// A crushing run is bit-identical on 1 and 2 threads (events, positions, records).
#[test]
fn crushing_run_is_identical_on_one_and_two_threads() {
    use super::{Collect, bits, on_threads, record_bits};
    use grainbreak::analysis::grading::GradingCurve;
    use grainbreak::protocol::OedometerTest;
    let mut c = weak_sample();
    // Not a multiple of the equilibrium checks' interval: between those, the pair stages keep
    // only the per-particle sums, and the crushing checks in between must still read the
    // per-pair results of their own step (stress asserts that they are not stale).
    c.crushing.check_interval = 1250;
    c.loading.stages_pa = vec![1e5, 4e6];
    c.solver.gravity_m_s2 = 0.0;
    let g = GradingCurve::uniform(c.sample.grading.d_min_m, c.sample.grading.d_max_m);
    let go = |n: usize| {
        on_threads(n, || {
            let mut t = OedometerTest::prepare(&c, &g, None, &mut |_| Ok(())).unwrap();
            let mut obs = Collect(Vec::new());
            t.run(&mut obs).unwrap();
            let events: Vec<(u64, u64, Vec<u64>)> = t
                .crusher
                .events
                .iter()
                .map(|e| (e.step, e.parent_id, e.fragment_ids.clone()))
                .collect();
            (bits(&t.world.particles.pos), events, record_bits(&obs.0))
        })
    };
    let (a, b) = (go(1), go(2));
    println!("{} crushing events", a.1.len());
    assert!(!a.1.is_empty(), "the test must crush something");
    assert!(a.1 == b.1, "crushing events differ between 1 and 2 threads");
    assert!(a.2 == b.2, "records differ");
    assert!(a.0 == b.0, "final positions differ");
}

/// SCIENCE.md §5 and §7 check 12, in small: a crushing run whose fragments make room. At
/// every recorded state the hidden volume is below 0.5 % of the solid and the reported void
/// ratio is within 0.01 of a Monte-Carlo estimate of the union of the spheres in the cell
/// (written here, sharing nothing with the engine's union routine); the mass-conserving
/// pattern declares no loss, and every release has ended.
#[test]
fn fragments_make_room_and_the_void_ratio_is_the_geometric_one() {
    use grainbreak::analysis::grading::GradingCurve;
    use grainbreak::protocol::{Observer, OedometerTest, Record};
    use rand::{RngExt, SeedableRng};

    /// Void ratio of the union of the spheres inside the cell by Monte-Carlo, and its
    /// standard error.
    fn monte_carlo_void_ratio(t: &OedometerTest, points: usize) -> (f64, f64) {
        let p = &t.world.particles;
        let (r_cell, top) = (
            t.cell.radius_m,
            grainbreak::protocol::oedometer::top_height(&t.world),
        );
        // The spheres by cells of the largest diameter: a point meets only those of its own
        // cell and the 26 around it.
        let size = 2.0 * p.radius.iter().cloned().fold(0.0, f64::max);
        let cell = |x: DVec3| (x / size).floor().as_ivec3();
        let mut cells: std::collections::HashMap<_, Vec<usize>> = Default::default();
        for k in 0..p.len() {
            cells.entry(cell(p.pos[k])).or_default().push(k);
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut hit = 0usize;
        for _ in 0..points {
            let x = loop {
                let x = DVec3::new(
                    rng.random_range(-r_cell..r_cell),
                    rng.random_range(-r_cell..r_cell),
                    rng.random_range(0.0..top),
                );
                if x.x * x.x + x.y * x.y <= r_cell * r_cell {
                    break x;
                }
            };
            let c = cell(x);
            let covered = (-1..=1).any(|i| {
                (-1..=1).any(|j| {
                    (-1..=1).any(|l| {
                        cells
                            .get(&(c + glam::IVec3::new(i, j, l)))
                            .is_some_and(|list| {
                                list.iter()
                                    .any(|&k| (p.pos[k] - x).length_squared() < p.radius[k].powi(2))
                            })
                    })
                })
            });
            hit += covered as usize;
        }
        let phi = hit as f64 / points as f64;
        let se = (phi * (1.0 - phi) / points as f64).sqrt();
        (1.0 / phi - 1.0, se / (phi * phi))
    }

    struct Check(Vec<(Record, f64, f64)>);
    impl Observer for Check {
        fn record(&mut self, t: &OedometerTest, rec: &Record) -> anyhow::Result<()> {
            let (e, se) = monte_carlo_void_ratio(t, 200_000);
            self.0.push((*rec, e, se));
            Ok(())
        }
    }

    let mut c = weak_sample();
    c.loading.stages_pa = vec![1e5, 1.5e6, 3e6];
    let g = GradingCurve::uniform(c.sample.grading.d_min_m, c.sample.grading.d_max_m);
    let mut t = OedometerTest::prepare(&c, &g, None, &mut |_| Ok(())).unwrap();
    let mut obs = Check(Vec::new());
    t.run(&mut obs).unwrap();
    assert!(
        t.crusher.events.len() > 20,
        "{} events",
        t.crusher.events.len()
    );
    assert_eq!(t.crusher.mass_lost_kg, 0.0);
    assert!(t.world.contacts.releasing().next().is_none());
    for (rec, e_mc, se) in &obs.0 {
        let hidden = rec.volume.hidden_fraction();
        println!(
            "stage {}: {} particles, e {:.4} (nominal {:.4}), Monte-Carlo {e_mc:.4} ± {se:.4}, hidden {hidden:.2e}",
            rec.stage,
            rec.n_particles,
            rec.void_ratio(),
            rec.volume.void_ratio_nominal()
        );
        assert!(hidden < 0.005, "stage {}: hidden {hidden}", rec.stage);
        assert!(*se < 0.004, "{se}");
        assert!(
            (rec.void_ratio() - e_mc).abs() < 0.01,
            "stage {}",
            rec.stage
        );
    }
    // Crushing happened while the records were taken, and the fragments' room was paid for.
    let last = &obs.0.last().unwrap().0;
    assert!(last.n_particles > 150);
    assert!(obs.0.iter().map(|r| r.0.release.volume_m3).sum::<f64>() > 0.0);
}
