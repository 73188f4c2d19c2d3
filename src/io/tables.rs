//! One reader and one writer for every CSV table of a run folder (the rows are in
//! [`crate::analysis::tables`]).
//!
//! Numbers are written in Rust's shortest round-trip form, so a table read back gives the same
//! `f64` bits (what `analyze` and `resume` rely on). Empty cells are `None`.

use super::atomic::write_atomic;
use super::packing::TableError;
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::path::Path;

/// Reads a CSV table into rows of `T`; errors name the file, the line and the column.
/// `check` rejects a parsed row with a message (for ranges serde cannot express).
pub fn read_rows<T: DeserializeOwned>(
    path: &Path,
    check: impl Fn(&T) -> Result<(), String>,
) -> Result<Vec<T>, TableError> {
    let err = |line: u64, message: String| table_error(path, line, message);
    let (mut rdr, header) = open(path)?;
    let mut out = Vec::new();
    for rec in rdr.records() {
        let rec = rec.map_err(|e| err(e.position().map_or(0, |p| p.line()), e.to_string()))?;
        let line = rec.position().map_or(0, |p| p.line());
        let row: T = rec.deserialize(Some(&header)).map_err(|e| {
            let column = match e.kind() {
                csv::ErrorKind::Deserialize { err, .. } => err
                    .field()
                    .and_then(|k| Some((header.get(k as usize)?, rec.get(k as usize)?)))
                    .map(|(c, v)| format!("column `{c}`, value `{v}`: "))
                    .unwrap_or_default(),
                _ => String::new(),
            };
            let message = match e.kind() {
                csv::ErrorKind::Deserialize { err, .. } => err.kind().to_string(),
                _ => e.to_string(),
            };
            err(
                line,
                format!("{column}{message} (header: {})", header_text(&header)),
            )
        })?;
        check(&row).map_err(|m| err(line, m))?;
        out.push(row);
    }
    if out.is_empty() {
        return Err(err(0, "no data rows".into()));
    }
    Ok(out)
}

/// An error of the table at `path`.
pub fn table_error(path: &Path, line: u64, message: String) -> TableError {
    TableError {
        file: path.display().to_string(),
        line,
        message,
    }
}

/// Opens a CSV table (fields trimmed) and reads its header.
pub fn open(path: &Path) -> Result<(csv::Reader<std::fs::File>, csv::StringRecord), TableError> {
    let mut rdr = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| table_error(path, 0, format!("cannot open: {e}")))?;
    let header = rdr
        .headers()
        .map_err(|e| table_error(path, 1, format!("bad header: {e}")))?
        .clone();
    Ok((rdr, header))
}

fn header_text(h: &csv::StringRecord) -> String {
    h.iter().collect::<Vec<_>>().join(",")
}

/// Writes rows of `T` as a CSV table with a header, atomically.
pub fn write_rows<T: Serialize>(path: &Path, rows: &[T]) -> std::io::Result<()> {
    let mut buf = Vec::new();
    {
        let mut w = csv::Writer::from_writer(&mut buf);
        for r in rows {
            w.serialize(r).map_err(std::io::Error::other)?;
        }
        w.flush()?;
    }
    if rows.is_empty() {
        return write_atomic(path, |_| Ok(()));
    }
    super::atomic::write_bytes_atomic(path, &buf)
}

/// Every value finite, for rows of measured data.
pub fn finite(values: &[(&str, f64)]) -> Result<(), String> {
    for (name, v) in values {
        if !v.is_finite() {
            return Err(format!("column `{name}`: {v} is not a finite number"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::tables::{CompressionRow, HistogramRow, LabPoint, StatsRow};

    /// The header serde writes is the documented one.
    #[test]
    fn statistics_headers_are_the_documented_columns() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.csv");
        let s = "stage,step,sigma_v_pa,i_d_low,i_d_high,count,n_rattlers,coordination_mean,contact_force_mean_n,f_mean,f_p10,f_p50,f_p90,fit,fit_param1,fit_param2,hazard_sum,weight_sum,carried,p_crush\n1,2,3,4,5,6,7,8,9,10,11,12,13,gamma,1,2,0,0,0,0\n";
        std::fs::write(&p, s).unwrap();
        let rows: Vec<StatsRow> = read_rows(&p, |_| Ok(())).unwrap();
        write_rows(&p, &rows).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(
            text.lines().next().unwrap(),
            crate::io::output::STATS_COLUMNS
        );
        let h = "stage,step,sigma_v_pa,i_d_low,i_d_high,f_low,f_high,count\n1,2,3,4,5,0.1,inf,3\n";
        std::fs::write(&p, h).unwrap();
        let rows: Vec<HistogramRow> = read_rows(&p, |_| Ok(())).unwrap();
        assert_eq!(rows[0].f_high, f64::INFINITY);
        write_rows(&p, &rows).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(
            text.lines().next().unwrap(),
            crate::io::output::HISTOGRAM_COLUMNS
        );
    }

    #[test]
    fn rows_round_trip_to_the_bit_and_errors_name_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.csv");
        let row = CompressionRow {
            stage: 2,
            step: 123,
            sigma_v_pa: 1.0 / 3.0 * 1e7,
            void_ratio: 0.1 + 0.2,
            d10_m: None,
            d50_m: Some(1.2345678901234567e-3),
            ..Default::default()
        };
        write_rows(&p, std::slice::from_ref(&row)).unwrap();
        let back: Vec<CompressionRow> = read_rows(&p, |_| Ok(())).unwrap();
        assert_eq!(back, vec![row]);

        let q = dir.path().join("lab.csv");
        std::fs::write(&q, "sigma_v_pa,void_ratio\n1e5,0.7\n2e5,abc\n").unwrap();
        let e = read_rows::<LabPoint>(&q, |_| Ok(()))
            .unwrap_err()
            .to_string();
        assert!(e.contains("lab.csv:3") && e.contains("void_ratio"), "{e}");
        std::fs::write(&q, "sigma_v_pa,void_ratio\n-1e5,0.7\n").unwrap();
        let e = read_rows::<LabPoint>(&q, |r| {
            if r.sigma_v_pa > 0.0 {
                Ok(())
            } else {
                Err(format!("sigma_v_pa is {}: must be > 0", r.sigma_v_pa))
            }
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("lab.csv:2") && e.contains("must be > 0"), "{e}");
    }
}
