//! CSV tables of particles (`x,y,z,radius`, SI) and gradings (`sieve_m,percent_passing`).

use super::atomic::write_atomic;
use crate::math::DVec3;
use std::path::Path;

/// A table that could not be read: file, line, column and what is wrong.
#[derive(Debug, thiserror::Error)]
#[error("{file}:{line}: {message}")]
pub struct TableError {
    /// File.
    pub file: String,
    /// 1-based line (0 when the file itself is the problem).
    pub line: u64,
    /// What is wrong.
    pub message: String,
}

/// Reads a CSV whose header holds at least `columns`; returns each row's values in that order.
/// Every value must be a finite number.
pub fn read_numeric_csv(path: &Path, columns: &[&str]) -> Result<Vec<Vec<f64>>, TableError> {
    let err = |line: u64, message: String| super::tables::table_error(path, line, message);
    let (mut rdr, header) = super::tables::open(path)?;
    let idx: Vec<usize> = columns
        .iter()
        .map(|c| {
            header.iter().position(|h| h == *c).ok_or_else(|| {
                err(
                    1,
                    format!(
                        "missing column `{c}` (header is `{}`; need {})",
                        header.iter().collect::<Vec<_>>().join(","),
                        columns.join(",")
                    ),
                )
            })
        })
        .collect::<Result<_, _>>()?;
    let mut out = Vec::new();
    for rec in rdr.records() {
        let rec = rec.map_err(|e| err(e.position().map_or(0, |p| p.line()), e.to_string()))?;
        let line = rec.position().map_or(0, |p| p.line());
        let mut row = Vec::with_capacity(idx.len());
        for (&k, name) in idx.iter().zip(columns) {
            let s = rec.get(k).unwrap_or("");
            let v: f64 = s
                .parse()
                .map_err(|_| err(line, format!("column `{name}`: `{s}` is not a number")))?;
            if !v.is_finite() {
                return Err(err(line, format!("column `{name}`: `{s}` is not finite")));
            }
            row.push(v);
        }
        out.push(row);
    }
    if out.is_empty() {
        return Err(err(0, "no data rows".into()));
    }
    Ok(out)
}

/// Reads a packing: centres (m) and radii (m). Radii must be > 0.
pub fn read_packing_csv(path: &Path) -> Result<(Vec<DVec3>, Vec<f64>), TableError> {
    let rows = read_numeric_csv(path, &["x", "y", "z", "radius"])?;
    let mut pos = Vec::with_capacity(rows.len());
    let mut rad = Vec::with_capacity(rows.len());
    for (k, r) in rows.iter().enumerate() {
        if r[3] <= 0.0 {
            return Err(TableError {
                file: path.display().to_string(),
                line: k as u64 + 2,
                message: format!("column `radius`: {} must be > 0 (m)", r[3]),
            });
        }
        pos.push(DVec3::new(r[0], r[1], r[2]));
        rad.push(r[3]);
    }
    Ok((pos, rad))
}

/// Parses the embedded benchmark packing text (`x,y,z,radius`).
pub fn parse_packing_text(text: &str) -> Vec<[f64; 4]> {
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let v: Vec<f64> = l.split(',').filter_map(|s| s.trim().parse().ok()).collect();
            (v.len() == 4).then(|| [v[0], v[1], v[2], v[3]])
        })
        .collect()
}

/// Writes a packing `x,y,z,radius` (SI) atomically.
pub fn write_packing_csv(path: &Path, pos: &[DVec3], radius: &[f64]) -> std::io::Result<()> {
    write_atomic(path, |w| {
        writeln!(w, "x,y,z,radius")?;
        for (x, r) in pos.iter().zip(radius) {
            writeln!(w, "{:e},{:e},{:e},{:e}", x.x, x.y, x.z, r)?;
        }
        Ok(())
    })
}

/// Reads a grading `sieve_m,percent_passing`.
pub fn read_grading_csv(path: &Path) -> Result<(Vec<f64>, Vec<f64>), TableError> {
    let rows = read_numeric_csv(path, &["sieve_m", "percent_passing"])?;
    Ok((
        rows.iter().map(|r| r[0]).collect(),
        rows.iter().map(|r| r[1]).collect(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packing_round_trip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("p.csv");
        write_packing_csv(&p, &[DVec3::new(1.0, 2.0, 3.0)], &[0.5]).unwrap();
        let (pos, r) = read_packing_csv(&p).unwrap();
        assert_eq!(pos[0], DVec3::new(1.0, 2.0, 3.0));
        assert_eq!(r[0], 0.5);
        std::fs::write(&p, "x,y,z,radius\n1,2,3,0.5\n1,2,abc,0.5\n").unwrap();
        let e = read_packing_csv(&p).unwrap_err().to_string();
        assert!(
            e.contains(":3:") && e.contains("`abc` is not a number"),
            "{e}"
        );
        std::fs::write(&p, "x,y,radius\n1,2,3\n").unwrap();
        assert!(
            read_packing_csv(&p)
                .unwrap_err()
                .to_string()
                .contains("missing column `z`")
        );
        std::fs::write(&p, "x,y,z,radius\n1,2,3,-1\n").unwrap();
        assert!(
            read_packing_csv(&p)
                .unwrap_err()
                .to_string()
                .contains("must be > 0")
        );
    }

    #[test]
    fn shared_gradings_are_valid_inputs() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/gradings");
        if let Ok(entries) = std::fs::read_dir(&dir) {
            for e in entries
                .flatten()
                .filter(|e| e.path().extension().is_some_and(|x| x == "csv"))
            {
                let (s, p) = read_grading_csv(&e.path()).unwrap();
                crate::analysis::grading::GradingCurve::new(s, p).unwrap();
            }
        }
    }
}
