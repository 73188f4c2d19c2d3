//! The command line: exit codes, error messages and the files a run writes.

use super::{output, run_into, run_ok, summary};
use std::path::Path;

fn run_err(args: &[&str]) -> (i32, String) {
    let out = output(args);
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Every config shipped in `examples/` reads and validates (a study or benchmark found broken
/// only after hours of other runs would be costly).
#[test]
fn shipped_example_configs_are_valid() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples");
    let mut folders = vec![root];
    let mut n = 0;
    while let Some(dir) = folders.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                folders.push(path);
            } else if path.extension().is_some_and(|e| e == "toml") {
                grainbreak::io::read_config(&path)
                    .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                n += 1;
            }
        }
    }
    assert!(n >= 7, "{n} example configs found");
}

#[test]
fn example_is_a_valid_config() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("example.toml");
    std::fs::write(&p, run_ok(&["example"])).unwrap();
    let check = run_ok(&["check", p.to_str().unwrap()]);
    assert!(check.contains("# time step:"), "{check}");
    assert!(
        check.contains("youngs_modulus_pa = 70000000000.0"),
        "{check}"
    );
}

#[test]
fn bad_input_exits_2_and_names_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            "[material]\npoisson_ratio = 0.6\n",
            "material.poisson_ratio = 0.6",
        ),
        (
            "[solver]\ntime_step_safety = 2\n",
            "solver.time_step_safety = 2",
        ),
        ("[sample]\nn_particles = 0\n", "sample.n_particles"),
        (
            "[cell]\nwall_frction = 0.1\n",
            "unknown field `wall_frction`",
        ),
        (
            "[sample.grading]\nkind = \"file\"\nfile = \"missing.csv\"\n",
            "missing.csv",
        ),
        (
            "[loading]\nstages_pa = [1e5, -1]\n",
            "loading.stages_pa[1] = -1",
        ),
    ];
    for (k, (text, expect)) in cases.iter().enumerate() {
        let p = dir.path().join(format!("bad{k}.toml"));
        std::fs::write(&p, text).unwrap();
        let (code, err) = run_err(&["check", p.to_str().unwrap()]);
        assert_eq!(code, 2, "{text}: {err}");
        assert!(
            err.contains(expect),
            "{text}: expected `{expect}` in `{err}`"
        );
        let (code, _) = run_err(&[
            "run",
            p.to_str().unwrap(),
            "--out",
            dir.path().join(format!("out{k}")).to_str().unwrap(),
        ]);
        assert_eq!(code, 2);
        assert!(
            !dir.path().join(format!("out{k}")).exists(),
            "a rejected config must not create its output folder"
        );
    }
    let packing = dir.path().join("p.csv");
    std::fs::write(
        &packing,
        "x,y,z,radius\n0,0,0.001,0.0005\n0,0,nan?,0.0005\n",
    )
    .unwrap();
    let (code, err) = run_err(&[
        "run",
        "--packing",
        packing.to_str().unwrap(),
        "--out",
        dir.path().join("o").to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(
        err.contains("p.csv:3") && err.contains("column `z`"),
        "{err}"
    );
    let (code, err) = run_err(&["bench", "--steps", "0"]);
    assert_eq!(code, 2, "{err}");
    let (code, _) = run_err(&["run", "--threads", "many"]);
    assert_eq!(code, 2);
}

/// A small run writes every file of the contract.
#[test]
fn small_run_writes_the_contract() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, "[sample]\nn_particles = 200\ninitial_void_ratio = 0.75\npreparation_attempts = 1\n[loading]\nstages_pa = [1e5, 4e5, 2e5]\n").unwrap();
    let out = dir.path().join("run");
    run_into(&cfg, &out);
    for f in [
        "config.toml",
        "summary.json",
        "compression.csv",
        "energy.csv",
        "packing_initial.csv",
        "packing_final.csv",
        "particles.pvd",
        "contacts.pvd",
        "plots/compression.png",
        "plots/compression.svg",
        "vtk/particles_0000.vtu",
        "vtk/contacts_0002.vtu",
    ] {
        let p = out.join(f);
        assert!(
            p.exists() && std::fs::metadata(&p).unwrap().len() > 0,
            "{f} missing or empty"
        );
    }
    let comp = std::fs::read_to_string(out.join("compression.csv")).unwrap();
    let header = comp.lines().next().unwrap();
    for col in "stage,step,sigma_v_pa,sigma_top_pa,sigma_bottom_pa,sigma_h_pa,void_ratio,axial_strain,k0,coordination_number,n_particles,n_crushed,unbalanced_force_ratio,inertial_number".split(',') {
        assert!(header.split(',').any(|h| h == col), "compression.csv lacks {col}");
    }
    assert_eq!(comp.lines().count(), 4, "one row per stage");
    let energy = std::fs::read_to_string(out.join("energy.csv")).unwrap();
    for col in "stage,step,boundary_work_j,elastic_j,kinetic_j,friction_j,viscous_j,local_damping_j,replacement_j,residual_j".split(',') {
        assert!(energy.lines().next().unwrap().split(',').any(|h| h == col), "energy.csv lacks {col}");
    }
    let s = summary(&out);
    for key in [
        "version",
        "seed",
        "threads",
        "n_particles_initial",
        "n_particles_final",
        "initial_void_ratio",
        "final_void_ratio",
        "max_stress_pa",
        "steps",
        "wall_seconds",
        "particle_steps",
        "particle_steps_per_second",
        "solver",
    ] {
        assert!(!s[key].is_null(), "summary.json lacks {key}");
    }
    assert_eq!(s["n_particles_initial"], 200);
    assert_eq!(s["threads"], 2);
    // The resolved config is a complete, valid config that reproduces the run's settings.
    let resolved = out.join("config.toml");
    run_ok(&["check", resolved.to_str().unwrap()]);
    let png = std::fs::read(out.join("plots/compression.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    // The final packing is a valid packing input.
    let again = dir.path().join("again");
    std::fs::write(&cfg, "[loading]\nstages_pa = [1e5]\n").unwrap();
    run_ok(&[
        "run",
        cfg.to_str().unwrap(),
        "--packing",
        out.join("packing_final.csv").to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
    ]);
    assert!(Path::new(&again.join("compression.csv")).exists());
}

#[test]
fn bench_runs_an_oedometer_packing_and_rejects_a_bad_one() {
    let dir = tempfile::tempdir().expect("temp dir");
    // A 4 × 4 layer of two sizes (factor 2) resting on the bottom of a cell on the z axis.
    let mut csv = String::from("x,y,z,radius\n");
    for k in 0..16 {
        let r = if k % 2 == 0 { 1e-3 } else { 0.5e-3 };
        let (x, y) = (
            (k % 4) as f64 * 2.2e-3 - 3.3e-3,
            (k / 4) as f64 * 2.2e-3 - 3.3e-3,
        );
        csv += &format!("{x},{y},{r},{r}\n");
    }
    let good = dir.path().join("packing.csv");
    std::fs::write(&good, csv).expect("write");
    let out = run_ok(&[
        "bench",
        "--packing",
        good.to_str().unwrap(),
        "--steps",
        "50",
        "--warmup",
        "5",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON object");
    assert_eq!(v["particles"], 16);
    assert_eq!(v["diameter_range_m"][0].as_f64(), Some(1e-3));
    assert_eq!(v["diameter_range_m"][1].as_f64(), Some(2e-3));
    assert!(v["contact_steps_per_second"].as_f64().is_some());

    let bad = dir.path().join("below.csv");
    std::fs::write(&bad, "x,y,z,radius\n0,0,-0.01,0.001\n0.003,0,0.001,0.001\n").expect("write");
    let (code, err) = run_err(&["bench", "--packing", bad.to_str().unwrap(), "--steps", "5"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("--packing") && err.contains("bottom at z = 0"),
        "{err}"
    );
}
