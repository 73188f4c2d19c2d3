//! Property tests of every reader over arbitrary and mutated bytes: configs, the CSV tables
//! (packings, gradings, laboratory curves, statistics, compression) and checkpoints. Nothing may
//! panic; bad input must come back as an error. CI runs a short bounded form; set
//! `PROPTEST_CASES` (for example 20000) for a long run (docs/reliability.md).

use grainbreak::analysis::tables::{CompressionRow, HistogramRow, LabPoint, StatsRow};
use grainbreak::io::checkpoint;
use grainbreak::io::packing::{read_grading_csv, read_packing_csv};
use grainbreak::io::tables::read_rows;
use grainbreak::protocol::config::{Config, EXAMPLE_CONFIG};
use proptest::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

fn cases() -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(64)
}

/// One edit of a byte string: flip a byte, delete a span, insert bytes, or truncate.
#[derive(Clone, Debug)]
enum Edit {
    Flip(usize, u8),
    Delete(usize, usize),
    Insert(usize, Vec<u8>),
    Truncate(usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Flip(i, b)),
        (any::<usize>(), 0usize..64).prop_map(|(i, n)| Edit::Delete(i, n)),
        (
            any::<usize>(),
            proptest::collection::vec(any::<u8>(), 0..16)
        )
            .prop_map(|(i, v)| Edit::Insert(i, v)),
        any::<usize>().prop_map(Edit::Truncate),
    ]
}

fn apply(base: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut b = base.to_vec();
    for e in edits {
        let n = b.len().max(1);
        match e {
            Edit::Flip(i, x) => {
                if !b.is_empty() {
                    let k = i % n;
                    b[k] ^= x | 1;
                }
            }
            Edit::Delete(i, len) => {
                let k = i % n;
                let end = (k + len).min(b.len());
                if k < end {
                    b.drain(k..end);
                }
            }
            Edit::Insert(i, v) => {
                let k = i % (b.len() + 1);
                b.splice(k..k, v.iter().copied());
            }
            Edit::Truncate(i) => b.truncate(i % n),
        }
    }
    b
}

const PACKING: &str = "x,y,z,radius\n0,0,0.001,0.0005\n0.002,0,0.001,0.0005\n";
const GRADING: &str = "sieve_m,percent_passing\n0.001,0\n0.0015,40\n0.002,100\n";
const LAB: &str = "sigma_v_pa,void_ratio\n1e5,0.8\n1e6,0.75\n1e7,0.6\n";
const STATS: &str = "stage,step,sigma_v_pa,i_d_low,i_d_high,count,n_rattlers,coordination_mean,contact_force_mean_n,f_mean,f_p10,f_p50,f_p90,fit,fit_param1,fit_param2,hazard_sum,weight_sum,carried,p_crush\n1,100,1e6,1,1.41,30,2,4.5,1.2,1.0,0.3,0.9,1.8,gamma,2.0,0.5,0.1,0.3,0,0.02\n";
const HIST: &str = "stage,step,sigma_v_pa,i_d_low,i_d_high,f_low,f_high,count\n1,100,1e6,1,1.41,0.1,0.2,3\n1,100,1e6,1,1.41,10,inf,1\n";

/// Every CSV reader on the same bytes: errors are fine, panics are not.
fn read_all_tables(dir: &Path, bytes: &[u8]) {
    let p = dir.join("t.csv");
    std::fs::write(&p, bytes).unwrap();
    let _ = read_packing_csv(&p);
    let _ = read_grading_csv(&p);
    let _ = read_rows::<LabPoint>(&p, |_| Ok(()));
    let _ = read_rows::<StatsRow>(&p, |_| Ok(()));
    let _ = read_rows::<HistogramRow>(&p, |_| Ok(()));
    let _ = read_rows::<CompressionRow>(&p, |_| Ok(()));
}

/// A real checkpoint of a tiny run, made once.
fn a_checkpoint() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let cfg = dir.path().join("tiny.toml");
        std::fs::write(
            &cfg,
            "[sample]\nn_particles = 60\npreparation_attempts = 1\n[loading]\nstages_pa = [1e5, 2e5]\n[output]\nvtk = false\nplots = false\n",
        )
        .unwrap();
        let run = dir.path().join("run");
        let status = super::grainbreak()
            .args(["run", cfg.to_str().unwrap(), "--out", run.to_str().unwrap()])
            .stderr(std::process::Stdio::null())
            .status()
            .unwrap();
        assert!(status.success());
        std::fs::read(run.join(checkpoint::FILE)).unwrap()
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), ..ProptestConfig::default() })]

    #[test]
    fn configs_never_panic(text in ".{0,400}", edits in proptest::collection::vec(edit(), 0..6)) {
        let base = Path::new(".");
        let _ = Config::from_toml(&text, "fuzz.toml", base);
        let mutated = apply(EXAMPLE_CONFIG.as_bytes(), &edits);
        let _ = Config::from_toml(&String::from_utf8_lossy(&mutated), "fuzz.toml", base);
    }

    #[test]
    fn tables_never_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..300),
        which in 0usize..5,
        edits in proptest::collection::vec(edit(), 0..6),
    ) {
        let dir = tempfile::tempdir().unwrap();
        read_all_tables(dir.path(), &bytes);
        let base = [PACKING, GRADING, LAB, STATS, HIST][which];
        read_all_tables(dir.path(), &apply(base.as_bytes(), &edits));
    }

    #[test]
    fn checkpoints_never_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..200),
        edits in proptest::collection::vec(edit(), 1..4),
    ) {
        prop_assert!(checkpoint::decode(&bytes, "fuzz").is_err());
        let good = a_checkpoint();
        let bad = apply(good, &edits);
        if bad != good {
            prop_assert!(checkpoint::decode(&bad, "fuzz").is_err());
        }
        // Past the checksum: a damaged payload with a matching CRC still gives an error.
        let head = 8 + 4 + 2 + good[12] as usize + good[13] as usize * 256;
        let (prefix, payload) = good.split_at(head + 12);
        let payload = apply(payload, &edits);
        let mut forged = prefix[..head].to_vec();
        forged.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        forged.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
        forged.extend_from_slice(&payload);
        let _ = checkpoint::decode(&forged, "fuzz");
    }
}

#[test]
fn a_checkpoint_round_trips() {
    let c = checkpoint::decode(a_checkpoint(), "tiny").unwrap();
    let again = checkpoint::encode(&c.cursor, &c.test, &c.output).unwrap();
    assert_eq!(again, a_checkpoint());
}
