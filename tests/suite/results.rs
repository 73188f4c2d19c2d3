//! The results a user reads (issue 4): the files of a small crushing run, its plots and report,
//! `analyze`, `predict` and `compare`.

use super::{run_into, run_ok, summary};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Every file under `dir` with its bytes.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().into(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

fn header(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .next()
        .unwrap()
        .split(',')
        .map(String::from)
        .collect()
}

/// A small crushing run with weak grains (150 grains, 0.1 → 4 MPa, unloaded to 1 MPa).
fn crushing_run(dir: &Path) -> PathBuf {
    let cfg = dir.join("weak.toml");
    std::fs::write(
        &cfg,
        "[sample]\nn_particles = 150\npreparation_attempts = 1\n\
         [loading]\nstages_pa = [1e5, 1e6, 2e6, 4e6, 1e6]\n\
         [crushing]\nsigma_ref_pa = 12e6\nrelease_inertial_number = 0.1\n[output]\nvtk = false\n",
    )
    .unwrap();
    let out = dir.join("run");
    run_into(&cfg, &out);
    out
}

#[test]
fn a_crushing_run_writes_results_plots_and_a_report_and_analyze_rewrites_them() {
    let tmp = tempfile::tempdir().unwrap();
    let run = crushing_run(tmp.path());

    let comp = header(&run.join("compression.csv"));
    for col in "d10_m,d30_m,d50_m,d60_m,cu,cz,br_hardin,br_einav,fractal_dimension,fractal_fit_low_m,fractal_fit_high_m,crushed_fraction".split(',') {
        assert!(comp.iter().any(|h| h == col), "compression.csv lacks {col}");
    }
    assert_eq!(
        header(&run.join("grading.csv")),
        ["stage", "step", "sigma_v_pa", "sieve_m", "percent_passing"]
    );
    // The grains crushed, so breakage grew from exactly 0, and the grading ends at 100 %.
    let rows: Vec<BTreeMap<String, String>> = csv::Reader::from_path(run.join("compression.csv"))
        .unwrap()
        .deserialize()
        .map(|r| r.unwrap())
        .collect();
    let f = |r: &BTreeMap<String, String>, k: &str| r[k].parse::<f64>().unwrap();
    assert_eq!(f(&rows[0], "br_hardin"), 0.0);
    assert_eq!(f(&rows[0], "crushed_fraction"), 0.0);
    let peak = &rows[rows.len() - 2];
    assert!(f(peak, "n_crushed") > 0.0, "the weak grains must crush");
    assert!(f(peak, "br_hardin") > 0.0 && f(peak, "br_einav") > 0.0);
    assert!(f(peak, "crushed_fraction") > 0.0 && f(peak, "crushed_fraction") <= 1.0);
    let grading = std::fs::read_to_string(run.join("grading.csv")).unwrap();
    let last = grading.lines().last().unwrap();
    assert!(last.ends_with(",100.0"), "{last}");

    let s = summary(&run);
    for key in [
        "yield_stress_pa",
        "yield_stress_casagrande_pa",
        "compression_index",
        "swelling_index",
        "ncl_log_slope",
        "ncl_fit_low_pa",
        "ncl_fit_high_pa",
        "k0_before_yield",
        "k0_after_yield",
        "k0_unloading",
    ] {
        assert!(s.get(key).is_some(), "summary.json lacks {key}");
    }
    assert!(s["k0_unloading"].as_f64().unwrap() > 0.0);
    assert!(s["swelling_index"].as_f64().is_some());

    assert_eq!(
        header(&run.join("prediction/prediction.csv")),
        [
            "sigma_v_pa",
            "crushed_fraction",
            "br_hardin",
            "br_einav",
            "d50_m"
        ]
    );
    assert!(run.join("prediction/prediction_grading.csv").exists());
    let pj: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run.join("prediction/prediction.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(pj["options"]["steps_per_decade"], 50.0);
    assert!(pj["options"]["size_classes_m"].as_array().unwrap().len() > 1);

    // Every plot is a valid PNG and SVG, and the report embeds every PNG.
    let mut pngs = 0;
    for e in std::fs::read_dir(run.join("plots")).unwrap() {
        let p = e.unwrap().path();
        match p.extension().and_then(|x| x.to_str()) {
            Some("png") => {
                let dec =
                    png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&p).unwrap()));
                let info = dec.read_info().unwrap();
                assert!(info.info().width >= 800, "{}", p.display());
                assert!(p.with_extension("svg").exists());
                pngs += 1;
            }
            Some("svg") => {
                let text = std::fs::read_to_string(&p).unwrap();
                let mut r = quick_xml::Reader::from_str(&text);
                loop {
                    match r.read_event() {
                        Ok(quick_xml::events::Event::Eof) => break,
                        Ok(_) => {}
                        Err(e) => panic!("{}: {e}", p.display()),
                    }
                }
            }
            _ => {}
        }
    }
    for name in [
        "compression",
        "compression_loglog",
        "grading",
        "breakage",
        "crushed_fraction",
        "crushing_probability",
        "k0",
        "f_distribution_1",
    ] {
        assert!(
            run.join("plots").join(format!("{name}.png")).exists(),
            "{name}"
        );
    }
    let report = std::fs::read_to_string(run.join("report.html")).unwrap();
    assert_eq!(report.matches("src=\"data:image/png;base64,").count(), pngs);
    assert!(report.contains("yield stress") && report.contains("[crushing]"));
    assert!(!report.contains("src=\"http") && !report.contains("<script"));

    // analyze rebuilds exactly the derived files and leaves the measured ones alone.
    let before = snapshot(&run);
    std::fs::remove_dir_all(run.join("plots")).unwrap();
    std::fs::remove_dir_all(run.join("prediction")).unwrap();
    std::fs::remove_file(run.join("report.html")).unwrap();
    run_ok(&["analyze", run.to_str().unwrap()]);
    let after = snapshot(&run);
    assert_eq!(
        before.keys().collect::<Vec<_>>(),
        after.keys().collect::<Vec<_>>()
    );
    for (k, v) in &before {
        // The prediction records its own wall time; the SVG/PNG and report are drawn again.
        let redrawn = k.starts_with("plots") || k.ends_with("report.html");
        if !redrawn && !k.ends_with("prediction.json") {
            assert!(after[k] == *v, "analyze changed {}", k.display());
        }
    }

    // predict from the run's statistics alone gives the same prediction as the run wrote.
    let pdir = tmp.path().join("pred");
    run_ok(&[
        "predict",
        "--stats",
        run.join("particle_stats.csv").to_str().unwrap(),
        "--out",
        pdir.to_str().unwrap(),
    ]);
    assert_eq!(
        std::fs::read(pdir.join("prediction.csv")).unwrap(),
        std::fs::read(run.join("prediction/prediction.csv")).unwrap()
    );

    // compare with laboratory data writes only into its own folder.
    let lab = tmp.path().join("lab.csv");
    std::fs::write(
        &lab,
        "sigma_v_pa,void_ratio\n2e5,0.7\n1.5e6,0.65\n3e6,0.6\n1e8,0.1\n",
    )
    .unwrap();
    let cdir = tmp.path().join("cmp");
    let before = snapshot(&run);
    let out = run_ok(&[
        "compare",
        run.to_str().unwrap(),
        "--data",
        lab.to_str().unwrap(),
        "--out",
        cdir.to_str().unwrap(),
    ]);
    assert!(out.contains("rms Δe"), "{out}");
    assert_eq!(snapshot(&run), before, "compare wrote into the run");
    let c = std::fs::read_to_string(cdir.join("comparison.csv")).unwrap();
    assert!(c.lines().count() == 2 && c.contains("rms Δe vs lab"), "{c}");
    let r = std::fs::read_to_string(cdir.join("report.html")).unwrap();
    assert!(r.contains("points outside") && r.contains("compare_compression"));
}
