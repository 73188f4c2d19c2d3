//! Oedometer-level physics (SCIENCE.md §7 items 5 and 6, the energy budget, thread invariance
//! and the servo's boost as a quasi-static acceleration) on small uncrushable samples.

use super::{Collect, bits, on_threads, record_bits};
use grainbreak::analysis::grading::GradingCurve;
use grainbreak::analysis::packing::solid_fraction_in_cylinder;
use grainbreak::analysis::stress::{boundary_stress, particle_stresses, volume_averaged_stress};
use grainbreak::math::DVec3;
use grainbreak::protocol::config::Config;
use grainbreak::protocol::oedometer::top_height;
use grainbreak::protocol::{OedometerTest, Record};

fn small_config(n: usize, friction: f64, stages: &[f64]) -> Config {
    let mut c = Config::default();
    c.sample.n_particles = n;
    c.sample.initial_void_ratio = 0.75;
    c.sample.preparation_attempts = 1;
    c.material.friction = friction;
    c.loading.stages_pa = stages.to_vec();
    c.solver.gravity_m_s2 = 0.0;
    c.validate().unwrap();
    c
}

fn run(c: &Config) -> (OedometerTest, Vec<Record>) {
    let g = GradingCurve::uniform(c.sample.grading.d_min_m, c.sample.grading.d_max_m);
    let mut t =
        OedometerTest::prepare(c, &g, None, &mut |_| Ok(())).unwrap_or_else(|e| panic!("{e}"));
    let mut obs = Collect(Vec::new());
    t.run(&mut obs).unwrap();
    (t, obs.0)
}

/// §7.5: at equilibrium the volume average of the Love–Weber particle stresses equals the
/// boundary-average stress (within 2%), and σ_v lies between the top and bottom platen stresses.
#[test]
fn love_weber_average_equals_boundary_stress() {
    let c = small_config(300, 0.5, &[1e5, 1e6]);
    let (t, recs) = run(&c);
    let w = &t.world;
    let h = top_height(w);
    let volume = t.cell.area() * h;
    let (stress, _) = particle_stresses(w);
    let inner = volume_averaged_stress(w, &stress, volume);
    let outer = boundary_stress(w, DVec3::new(0.0, 0.0, 0.5 * h), volume);
    for k in 0..3 {
        let rel = (inner.0[k] - outer.0[k]).abs() / outer.0[k];
        println!(
            "component {k}: particles {:.5e} Pa, boundary {:.5e} Pa, rel {rel:.2e}",
            inner.0[k], outer.0[k]
        );
        assert!(rel < 0.02, "component {k}: {rel}");
    }
    let s = recs.last().unwrap().state;
    assert!((s.sigma_v_pa - outer.0[2]).abs() < 1e-9 * s.sigma_v_pa);
    let (lo, hi) = (
        s.sigma_top_pa.min(s.sigma_bottom_pa),
        s.sigma_top_pa.max(s.sigma_bottom_pa),
    );
    assert!(
        s.sigma_v_pa > 0.98 * lo && s.sigma_v_pa < 1.02 * hi,
        "{s:?}"
    );
}

/// §7.6 and the energy budget: K₀ rises on unloading above its loading value, is lower for the
/// rougher grains (μ = 0.5 against μ = 0.1), and the energy budget closes within 1% of the
/// boundary work.
#[test]
fn k0_on_unloading_and_with_friction_and_energy_budget() {
    let stages = [1e5, 1e6, 4e6, 1e6, 2.5e5];
    let mut k0 = Vec::new();
    for mu in [0.5, 0.1] {
        let (_, recs) = run(&small_config(300, mu, &stages));
        let loading = recs[2].state.k0;
        let unloading = recs[4].state.k0;
        println!(
            "mu {mu}: K0 loading (4 MPa) {loading:.3}, unloading (0.25 MPa) {unloading:.3}, e {:.4} -> {:.4}",
            recs[0].void_ratio(),
            recs[2].void_ratio()
        );
        assert!(
            unloading > loading,
            "mu {mu}: K0 unloading {unloading} <= loading {loading}"
        );
        let e = recs.last().unwrap().energy;
        println!(
            "mu {mu}: boundary work {:.4e} J, residual {:.3e} J",
            e.boundary_work_j, e.residual_j
        );
        assert!(e.boundary_work_j > 0.0);
        assert!(
            e.residual_j.abs() < 0.01 * e.boundary_work_j,
            "energy residual {} of {}",
            e.residual_j,
            e.boundary_work_j
        );
        k0.push(loading);
    }
    assert!(
        k0[0] < k0[1],
        "K0 with mu 0.5 ({}) should be below mu 0.1 ({})",
        k0[0],
        k0[1]
    );
}

/// Results do not depend on the number of threads: 1 and 2 threads give the same bits.
#[test]
fn one_and_two_threads_give_identical_results() {
    let c = small_config(200, 0.5, &[1e5, 5e5]);
    let go = |n: usize| {
        on_threads(n, || {
            let (t, recs) = run(&c);
            (
                bits(&t.world.particles.pos),
                record_bits(&recs),
                t.world.step,
            )
        })
    };
    let a = go(1);
    let b = go(2);
    assert_eq!(a.2, b.2, "step counts differ");
    assert!(a.1 == b.1, "recorded states differ between 1 and 2 threads");
    assert!(a.0 == b.0, "final positions differ between 1 and 2 threads");
}

/// §7.6: a frictionless monodisperse packing prepared by compression reaches a solid fraction
/// near 0.64 in an interior region at least two diameters from every wall.
#[test]
fn frictionless_monodisperse_packing_fraction() {
    let mut c = small_config(1500, 0.0, &[1e5]);
    // Frictionless packings creep towards equilibrium very slowly; the solid fraction is
    // settled long before the unbalanced force is: 0.6335 at this tolerance (40,200 steps of
    // preparation) and at 5e-2, 0.6357 at 1e-2 (200,500 steps, five times the time).
    c.solver.equilibrium_tolerance = 2e-2;
    c.solver.stress_tolerance = 0.1;
    c.sample.grading.d_min_m = 1.5e-3;
    c.sample.grading.d_max_m = 1.5e-3;
    c.sample.initial_void_ratio = 0.65;
    c.cell.height_to_diameter = 1.0;
    c.cell.wall_friction = 0.0;
    c.cell.platen_friction = 0.0;
    let (t, _) = run(&c);
    let w = &t.world;
    let d = 1.5e-3;
    let h = top_height(w);
    let phi = solid_fraction_in_cylinder(
        &w.particles.pos,
        &w.particles.radius,
        t.cell.radius_m - 2.0 * d,
        2.0 * d,
        h - 2.0 * d,
        400_000,
    );
    println!(
        "frictionless monodisperse: interior solid fraction {phi:.4} (cell radius {:.2} d, height {:.2} d)",
        t.cell.radius_m / d,
        h / d
    );
    assert!((phi - 0.64).abs() < 0.02, "solid fraction {phi}");
}

/// `sample.preparation_friction` sets the first attempt's friction, and more preparation
/// friction packs looser (the order the bisection relies on).
#[test]
fn first_preparation_friction_is_the_configured_one() {
    let prepare = |first: f64| {
        let mut c = small_config(150, 0.5, &[1e5]);
        c.sample.preparation_friction = first;
        c.validate().unwrap();
        let g = GradingCurve::uniform(c.sample.grading.d_min_m, c.sample.grading.d_max_m);
        let t = OedometerTest::prepare(&c, &g, None, &mut |_| Ok(())).unwrap();
        t.preparation.attempts
    };
    let densest = prepare(0.0);
    let loose = prepare(0.4);
    assert_eq!(densest.len(), 1);
    assert_eq!(loose.len(), 1);
    assert_eq!(densest[0].0, 0.02);
    assert_eq!(loose[0].0, 0.4);
    assert!(
        loose[0].1 > densest[0].1 + 0.02,
        "e {} at friction 0.4 against {} at 0.02",
        loose[0].1,
        densest[0].1
    );
}

/// The servo's adaptive boost (`solver.servo_max_boost`) is a quasi-static acceleration: on an
/// uncrushable sample it reaches the same states (void ratio, K₀) in fewer steps than the fixed
/// gain, and keeps the stage-mean inertial number under its limit.
#[test]
fn servo_boost_reaches_the_same_states_in_fewer_steps() {
    let stages = [1e5, 1e6, 4e6, 1e6];
    let runs: Vec<Vec<Record>> = [1.0, 16.0]
        .into_iter()
        .map(|boost| {
            let mut c = small_config(300, 0.5, &stages);
            c.solver.servo_max_boost = boost;
            c.validate().unwrap();
            run(&c).1
        })
        .collect();
    let steps = |recs: &[Record]| recs.last().unwrap().step - recs[0].step;
    let (fixed, boosted) = (&runs[0], &runs[1]);
    println!(
        "steps after seating: fixed {}, boosted {}",
        steps(fixed),
        steps(boosted)
    );
    for (a, b) in fixed.iter().zip(boosted) {
        println!(
            "{:.2e} Pa: e {:.5} / {:.5}, K0 {:.4} / {:.4}, I {:.1e} / {:.1e}",
            a.target_pa,
            a.void_ratio(),
            b.void_ratio(),
            a.state.k0,
            b.state.k0,
            a.inertial_number,
            b.inertial_number
        );
        assert!((a.void_ratio() - b.void_ratio()).abs() < 1e-3);
        assert!((a.state.k0 - b.state.k0).abs() < 0.03 * a.state.k0);
        assert!(b.inertial_number <= 1e-3 * 1.01, "{}", b.inertial_number);
    }
    assert!(
        (steps(boosted) as f64) < 0.75 * steps(fixed) as f64,
        "boosted {} against fixed {} steps",
        steps(boosted),
        steps(fixed)
    );
}
