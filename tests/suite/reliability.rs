//! Long runs that survive (issue 6): stop and resume bit for bit, killed and interrupted runs,
//! numerical faults, and output folders that are never clobbered.

use super::{grainbreak, output, run_into, run_ok, summary};
use grainbreak::io::checkpoint;
use std::path::{Path, PathBuf};
use std::process::Command;

/// A short crushing run: 150 weak grains, 0.1 → 4 MPa and back to 1 MPa, with the servo's
/// adaptive gain (its state is part of what a resume must restore).
fn config(dir: &Path) -> PathBuf {
    let p = dir.join("weak.toml");
    std::fs::write(
        &p,
        "[sample]\nn_particles = 150\npreparation_attempts = 1\n\
         [loading]\nstages_pa = [1e5, 1e6, 2e6, 4e6, 1e6]\n\
         [solver]\nservo_max_boost = 16.0\n\
         [crushing]\nsigma_ref_pa = 12e6\nrelease_inertial_number = 0.1\n[output]\nvtk = false\nplots = false\n",
    )
    .unwrap();
    p
}

/// Waits (at most 2 minutes) until the run writing to `dir` has left its first checkpoint.
fn wait_for_checkpoint(dir: &Path) {
    let t0 = std::time::Instant::now();
    while !dir.join(checkpoint::FILE).exists() {
        assert!(t0.elapsed().as_secs() < 120, "no checkpoint appeared");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// Sends the signal named `signal` (`KILL`, `INT`, `TERM`) to `child`.
fn send(signal: &str, child: &std::process::Child) {
    Command::new("kill")
        .args([&format!("-{signal}"), &child.id().to_string()])
        .status()
        .unwrap();
}

/// The files a resumed run must reproduce exactly.
const IDENTICAL: [&str; 6] = [
    "compression.csv",
    "crush_events.csv",
    "packing_final.csv",
    "grading.csv",
    "particle_stats.csv",
    "energy.csv",
];

fn assert_same_results(a: &Path, b: &Path) {
    for f in IDENTICAL {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        assert!(
            x == y,
            "{f} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
}

/// Steps of the recorded states and of the crushing events of a finished run.
fn steps_of(dir: &Path) -> (Vec<u64>, Vec<u64>) {
    let col = |f: &str| -> Vec<u64> {
        let mut r = csv::Reader::from_path(dir.join(f)).unwrap();
        let k = r
            .headers()
            .unwrap()
            .iter()
            .position(|h| h == "step")
            .unwrap();
        r.records()
            .map(|x| x.unwrap()[k].parse().unwrap())
            .collect()
    };
    (col("compression.csv"), col("crush_events.csv"))
}

/// The short crushing run's config and the folder of the run done in one go.
fn reference_run(tmp: &Path) -> (PathBuf, PathBuf) {
    let cfg = config(tmp);
    let whole = tmp.join("whole");
    run_into(&cfg, &whole);
    (cfg, whole)
}

#[test]
fn stopped_anywhere_and_resumed_the_run_is_bit_identical() {
    let tmp = tempfile::tempdir().unwrap();
    let (cfg, whole) = reference_run(tmp.path());
    let (records, events) = steps_of(&whole);
    assert!(
        events.len() > 10,
        "the grains must crush ({} events)",
        events.len()
    );
    // Mid-stage (between the first two loading records), right at a crushing event, and just
    // after a later one; the last resume runs with one thread instead of two.
    let mut stops = vec![
        (records[1] + records[2]) / 2,
        events[0],
        events[events.len() / 2] + 1,
    ];
    stops.sort();
    stops.dedup();
    let parts = tmp.path().join("parts");
    let out = output(&[
        "run",
        cfg.to_str().unwrap(),
        "--out",
        parts.to_str().unwrap(),
        "--threads",
        "2",
        "--stop-at-step",
        &stops[0].to_string(),
    ]);
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("grainbreak resume"));
    // Each checkpoint carries the wall time of the run so far, so a resumed run's wall time
    // counts its earlier sessions.
    let mut wall_before = Vec::new();
    for s in &stops[1..] {
        let (ck, _) = checkpoint::read(&parts).unwrap();
        wall_before.push(ck.output.wall_seconds_before);
        if ck.test.world.step >= *s {
            continue; // the previous stop's check was already past this point
        }
        let out = output(&[
            "resume",
            parts.to_str().unwrap(),
            "--stop-at-step",
            &s.to_string(),
        ]);
        assert_eq!(
            out.status.code(),
            Some(130),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    wall_before.push(
        checkpoint::read(&parts)
            .unwrap()
            .0
            .output
            .wall_seconds_before,
    );
    run_ok(&["resume", parts.to_str().unwrap(), "--threads", "1"]);
    assert_same_results(&whole, &parts);
    assert!(
        wall_before[0] > 0.0 && wall_before.windows(2).all(|w| w[1] >= w[0]),
        "the wall time carried by the checkpoints: {wall_before:?}"
    );
    let (whole_s, parts_s) = (summary(&whole), summary(&parts));
    assert!(parts_s["wall_seconds"].as_f64().unwrap() > *wall_before.last().unwrap());
    // The work done, in particle-steps, is that of the unbroken run, and it is the particle
    // count summed over the steps: less than the final count times the steps, since grains
    // crushed.
    assert_eq!(parts_s["particle_steps"], whole_s["particle_steps"]);
    let ps = whole_s["particle_steps"].as_u64().unwrap();
    let (n0, n1, steps) = (
        whole_s["n_particles_initial"].as_u64().unwrap(),
        whole_s["n_particles_final"].as_u64().unwrap(),
        whole_s["steps"].as_u64().unwrap(),
    );
    assert!(
        n1 > n0 && n0 * steps < ps && ps < n1 * steps,
        "{ps} particle-steps"
    );

    // A finished run says so and changes nothing.
    let before = std::fs::read(parts.join("summary.json")).unwrap();
    let out = run_ok(&["resume", parts.to_str().unwrap()]);
    assert!(out.contains("nothing to do"));
    assert_eq!(std::fs::read(parts.join("summary.json")).unwrap(), before);
}

/// Every CSV in `dir` is complete: a header and rows with as many fields.
fn assert_tables_complete(dir: &Path) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "csv") {
            let mut r = csv::Reader::from_path(&p).unwrap();
            let n = r.headers().unwrap().len();
            for rec in r.records() {
                let rec = rec.unwrap_or_else(|e| panic!("{}: {e}", p.display()));
                assert_eq!(rec.len(), n, "{}: a short row", p.display());
            }
        }
    }
}

#[test]
fn killed_or_interrupted_runs_leave_complete_files_and_resume_identically() {
    let tmp = tempfile::tempdir().unwrap();
    let (cfg, whole) = reference_run(tmp.path());

    for (name, signal) in [("killed", "KILL"), ("interrupted", "INT")] {
        let dir = tmp.path().join(name);
        let mut child = grainbreak()
            .args(["run", cfg.to_str().unwrap(), "--out", dir.to_str().unwrap()])
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        // Wait for the first checkpoint (after the seating record), then a little longer.
        wait_for_checkpoint(&dir);
        std::thread::sleep(std::time::Duration::from_millis(700));
        send(signal, &child);
        let status = child.wait().unwrap();
        if signal == "INT" && status.code().is_some() {
            assert_eq!(status.code(), Some(130), "Ctrl-C exits with 130");
        }
        assert_tables_complete(&dir);
        checkpoint::read(&dir).expect("a complete checkpoint is always left");
        run_ok(&["resume", dir.to_str().unwrap()]);
        assert_same_results(&whole, &dir);
    }
}

#[test]
fn a_run_made_unstable_stops_with_the_fault_a_good_checkpoint_and_a_snapshot() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("hard.toml");
    std::fs::write(
        &cfg,
        "[sample]\nn_particles = 150\npreparation_attempts = 1\n[loading]\nstages_pa = [1e5, 1e6, 2e6]\n\
         [crushing]\ncriterion = \"none\"\n[output]\nvtk = false\nplots = false\n",
    )
    .unwrap();
    let dir = tmp.path().join("run");
    let out = output(&[
        "run",
        cfg.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
        "--stop-at-step",
        "1",
    ]);
    assert_eq!(out.status.code(), Some(130));
    // The time step made 40 times too large in the saved state.
    let (mut ck, _) = checkpoint::read(&dir).unwrap();
    ck.test.world.solver.dt *= 40.0;
    let good_step = ck.test.world.step;
    checkpoint::write(&dir, &ck.cursor, &ck.test, &ck.output).unwrap();
    let out = output(&["resume", dir.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("time step") && err.contains("particle") && err.contains("step"),
        "{err}"
    );
    assert!(err.contains("fault/"), "{err}");
    for f in ["fault/particles.vtu", "fault/contacts.vtu"] {
        assert!(std::fs::metadata(dir.join(f)).unwrap().len() > 0, "{f}");
    }
    let (ck, _) = checkpoint::read(&dir).unwrap();
    assert_eq!(
        ck.test.world.step, good_step,
        "the checkpoint is from before the fault"
    );
    let s = summary(&dir);
    assert_eq!(s["completed"], false);
}

#[test]
fn output_folders_are_never_clobbered_and_bad_checkpoints_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("tiny.toml");
    std::fs::write(
        &cfg,
        "[sample]\nn_particles = 100\npreparation_attempts = 1\n[loading]\nstages_pa = [1e5]\n\
         [output]\nvtk = false\nplots = false\n",
    )
    .unwrap();
    let dir = tmp.path().join("run");
    let (c, d) = (cfg.to_str().unwrap(), dir.to_str().unwrap());
    run_ok(&["run", c, "--out", d]);
    let out = output(&["run", c, "--out", d]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--overwrite") && err.contains("resume"),
        "{err}"
    );
    run_ok(&["run", c, "--out", d, "--overwrite"]);

    let other = tmp.path().join("photos");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("holiday.jpg"), b"x").unwrap();
    let out = output(&["run", c, "--out", other.to_str().unwrap(), "--overwrite"]);
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(std::fs::read(other.join("holiday.jpg")).unwrap(), b"x");
    assert_eq!(std::fs::read_dir(&other).unwrap().count(), 1);

    // A checkpoint of another version, and a damaged one, are refused with a clear message.
    let ck = dir.join(checkpoint::FILE);
    let good = std::fs::read(&ck).unwrap();
    let mut other_version = good.clone();
    other_version[8] ^= 0x7f;
    std::fs::write(&ck, &other_version).unwrap();
    let out = output(&["resume", d]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("format") && err.contains("written by grainbreak"),
        "{err}"
    );
    let mut damaged = good.clone();
    let n = damaged.len();
    damaged[n - 10] ^= 0x01;
    std::fs::write(&ck, &damaged).unwrap();
    let _ = std::fs::remove_file(dir.join(checkpoint::PREVIOUS));
    let out = output(&["resume", d]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("checksum"));
}

/// A signal to `grainbreak study` stops its runs in progress (each writes its checkpoint and a
/// summary that says it stopped), starts no new one, and exits with 130; the same command
/// again finishes the study.
#[test]
fn a_stopped_study_stops_its_runs_and_goes_on_when_started_again() {
    let tmp = tempfile::tempdir().unwrap();
    let folder = tmp.path().join("study");
    std::fs::create_dir(&folder).unwrap();
    std::fs::copy(config(tmp.path()), folder.join("weak.toml")).unwrap();
    let out = tmp.path().join("out");
    let args = [
        "study",
        folder.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--seeds",
        "2",
        "--jobs",
        "1",
    ];
    let mut study = grainbreak()
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let first = out.join("weak").join("seed-1");
    wait_for_checkpoint(&first);
    send("TERM", &study);
    assert_eq!(study.wait().unwrap().code(), Some(130));
    // The run had stopped before the study exited: its summary says so.
    let summary = std::fs::read_to_string(first.join("summary.json")).unwrap();
    assert!(summary.contains("\"completed\": false"), "{summary}");
    assert!(
        !out.join("weak").join("seed-2").exists(),
        "no new run starts"
    );
    run_ok(&args);
    for seed in ["seed-1", "seed-2"] {
        let summary = std::fs::read_to_string(out.join("weak").join(seed).join("summary.json"));
        assert!(summary.unwrap().contains("\"completed\": true"), "{seed}");
    }
    assert!(out.join("comparison").join("report.html").exists());
}
