//! Self-contained HTML reports: one page, the plots embedded as PNG data, no scripts, no
//! server. The run report and the comparison report are both lists of [`Block`]s.

use super::atomic::write_bytes_atomic;
use super::figures::FigureFile;
use base64::Engine;
use std::fmt::Write;
use std::path::Path;

/// A piece of a report.
#[derive(Clone, Debug)]
pub enum Block {
    /// A section heading.
    Heading(String),
    /// A paragraph of text.
    Paragraph(String),
    /// A two-column table of names and values.
    KeyValues(Vec<(String, String)>),
    /// A table with a header.
    Table {
        /// Column names.
        header: Vec<String>,
        /// Rows of cells.
        rows: Vec<Vec<String>>,
    },
    /// A figure (its PNG is embedded).
    Figure(FigureFile),
    /// Preformatted text (the config).
    Pre(String),
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;\
padding:0 1em;color:#222}h1{font-size:1.6em}h2{font-size:1.25em;border-bottom:1px solid #ccc;\
padding-bottom:.2em;margin-top:1.6em}table{border-collapse:collapse;margin:.6em 0}\
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left;font-variant-numeric:tabular-nums}\
th{background:#f3f3f3}figure{margin:1em 0}figure img{max-width:100%;border:1px solid #ddd}\
figcaption{color:#555;font-size:.9em}pre{background:#f7f7f7;padding:.8em;overflow:auto;\
font-size:.85em;max-height:30em}";

/// Renders the page.
pub fn render(title: &str, blocks: &[Block]) -> anyhow::Result<String> {
    let mut h = String::new();
    write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title>\
         <style>{STYLE}</style></head><body>\n<h1>{}</h1>\n",
        escape(title),
        escape(title)
    )?;
    for b in blocks {
        match b {
            Block::Heading(t) => writeln!(h, "<h2>{}</h2>", escape(t))?,
            Block::Paragraph(t) => writeln!(h, "<p>{}</p>", escape(t))?,
            Block::KeyValues(kv) => {
                h.push_str("<table>\n");
                for (k, v) in kv {
                    writeln!(h, "<tr><th>{}</th><td>{}</td></tr>", escape(k), escape(v))?;
                }
                h.push_str("</table>\n");
            }
            Block::Table { header, rows } => {
                h.push_str("<table>\n<tr>");
                for c in header {
                    write!(h, "<th>{}</th>", escape(c))?;
                }
                h.push_str("</tr>\n");
                for r in rows {
                    h.push_str("<tr>");
                    for c in r {
                        write!(h, "<td>{}</td>", escape(c))?;
                    }
                    h.push_str("</tr>\n");
                }
                h.push_str("</table>\n");
            }
            Block::Figure(f) => {
                let png = std::fs::read(&f.png)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", f.png.display()))?;
                writeln!(
                    h,
                    "<figure id=\"{}\"><img alt=\"{}\" src=\"data:image/png;base64,{}\">\
                     <figcaption>{}</figcaption></figure>",
                    escape(&f.name),
                    escape(&f.title),
                    base64::engine::general_purpose::STANDARD.encode(png),
                    escape(&f.title)
                )?;
            }
            Block::Pre(t) => writeln!(h, "<pre>{}</pre>", escape(t))?,
        }
    }
    h.push_str("</body></html>\n");
    Ok(h)
}

/// Writes the page atomically.
pub fn write_report(path: &Path, title: &str, blocks: &[Block]) -> anyhow::Result<()> {
    let html = render(title, blocks)?;
    write_bytes_atomic(path, html.as_bytes())
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// A number for a report: 4 significant digits, or "–" when absent.
pub fn num(v: Option<f64>) -> String {
    match v {
        Some(x) if x.is_finite() => {
            if x != 0.0 && (x.abs() >= 1e5 || x.abs() < 1e-3) {
                format!("{x:.4e}")
            } else {
                format!("{}", (x * 1e4).round() / 1e4)
            }
        }
        _ => "–".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_escaped_and_numbers_are_short() {
        let h = render(
            "a <b> & c",
            &[
                Block::Paragraph("x < y".into()),
                Block::Table {
                    header: vec!["k".into()],
                    rows: vec![vec!["\"q\"".into()]],
                },
            ],
        )
        .unwrap();
        assert!(h.contains("a &lt;b&gt; &amp; c") && h.contains("x &lt; y"));
        assert!(h.contains("&quot;q&quot;") && !h.contains("<b>"));
        assert_eq!(num(Some(0.123456)), "0.1235");
        assert_eq!(num(Some(3.2e7)), "3.2000e7");
        assert_eq!(num(None), "–");
    }
}
