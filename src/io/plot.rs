//! PNG and SVG line/scatter plots with `plotters`, using an embedded font.
//!
//! The font (DejaVu Sans, from the `dejavu` crate) is compiled in and handed to
//! plotters' `ab_glyph` renderer, so plotting needs no fontconfig/freetype or
//! installed fonts. Data are mapped to axis space (log10 for log axes) before
//! plotting and tick positions are computed here, so linear and log axes share
//! one code path and get readable decade labels.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{Context, anyhow, bail};
use plotters::coord::Shift;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::prelude::*;

use super::atomic::write_bytes_atomic;

/// How a series is drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SeriesStyle {
    /// Solid line through the points.
    Line,
    /// Markers only.
    Points,
    /// Solid line with markers.
    LinePoints,
    /// Dashed line through the points.
    Dashed,
}

/// One labelled data series.
///
/// Points are `(x, y)` in the caller's units. Non-finite points, and points
/// with a coordinate <= 0 on a log axis, are skipped; lines break there.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend text; empty for no legend entry.
    pub label: String,
    /// Data points `(x, y)`.
    pub points: Vec<(f64, f64)>,
    /// Line/marker style.
    pub style: SeriesStyle,
    /// RGB colour; `None` = palette by series index.
    pub color: Option<(u8, u8, u8)>,
}

/// Axis description; `log` draws a log10 axis (values <= 0 are skipped with no panic).
#[derive(Clone, Debug)]
pub struct Axis {
    /// Axis title, including units, e.g. "σ_v (kPa)".
    pub label: String,
    /// Log10 scale instead of linear.
    pub log: bool,
    /// Shown `(min, max)` in data units; `None` = from data with a small margin.
    /// Must be finite with `min < max` (and `min > 0` on a log axis).
    pub range: Option<(f64, f64)>,
}

/// Optional shaded band (e.g. the spread between seeds): lower and upper y at each x.
///
/// `x`, `lower` and `upper` are paired by index; extra entries in a longer
/// vector are ignored. Drawn translucent, beneath all series.
#[derive(Clone, Debug)]
pub struct Band {
    /// Legend text; empty for no legend entry.
    pub label: String,
    /// Abscissae, in x-axis data units.
    pub x: Vec<f64>,
    /// Lower bound at each `x`, in y-axis data units.
    pub lower: Vec<f64>,
    /// Upper bound at each `x`, in y-axis data units.
    pub upper: Vec<f64>,
    /// RGB colour; `None` = palette by band index.
    pub color: Option<(u8, u8, u8)>,
}

/// A complete 2-D plot: axes, bands and series.
#[derive(Clone, Debug)]
pub struct Figure {
    /// Caption above the plot.
    pub title: String,
    /// Horizontal axis.
    pub x: Axis,
    /// Vertical axis.
    pub y: Axis,
    /// Series, drawn in order over the bands.
    pub series: Vec<Series>,
    /// Shaded bands, drawn first.
    pub bands: Vec<Band>,
}

/// Writes `stem.png` (1000x700 px) and `stem.svg`; returns the two paths. Errors name the file.
///
/// The extensions are appended to `stem` (so `run.v2` gives `run.v2.png`).
/// Both files are written atomically. A figure without any plottable point
/// (no series, empty series, all NaN, or only values <= 0 on a log axis) is
/// not an error: it is drawn as an empty frame with a "no data" note. An
/// invalid explicit [`Axis::range`] is an error.
pub fn write_figure(stem: &Path, fig: &Figure) -> anyhow::Result<(PathBuf, PathBuf)> {
    let png_path = with_suffix(stem, "png");
    let svg_path = with_suffix(stem, "svg");
    ensure_font()?;
    let plan = Plan::new(fig).with_context(|| format!("{}: invalid figure", png_path.display()))?;

    // Render both in memory first, so a drawing error leaves neither file half-updated.
    let mut rgb = vec![0u8; WIDTH as usize * HEIGHT as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (WIDTH, HEIGHT)).into_drawing_area();
        draw(&root, fig, &plan)
            .and_then(|()| root.present())
            .map_err(|e| anyhow!("{}: drawing failed: {e}", png_path.display()))?;
    }
    let png =
        encode_png(&rgb).with_context(|| format!("{}: PNG encoding failed", png_path.display()))?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        draw(&root, fig, &plan)
            .and_then(|()| root.present())
            .map_err(|e| anyhow!("{}: drawing failed: {e}", svg_path.display()))?;
    }
    write_bytes_atomic(&png_path, &png)?;
    write_bytes_atomic(&svg_path, svg.as_bytes())?;
    Ok((png_path, svg_path))
}

/// e–log σ_v compression curve: loading and unloading branches, σ_v in Pa on input, axis shown in kPa.
///
/// Each point is `(σ_v, e)`: vertical effective stress in Pa and void ratio
/// (dimensionless). An empty `unloading` branch is left out of the legend.
pub fn compression_curve(
    stem: &Path,
    loading: &[(f64, f64)],
    unloading: &[(f64, f64)],
) -> anyhow::Result<(PathBuf, PathBuf)> {
    let to_kpa = |pts: &[(f64, f64)]| pts.iter().map(|&(s, e)| (s / 1e3, e)).collect();
    let mut series = vec![Series {
        label: "loading".into(),
        points: to_kpa(loading),
        style: SeriesStyle::LinePoints,
        color: None,
    }];
    if !unloading.is_empty() {
        series.push(Series {
            label: "unloading".into(),
            points: to_kpa(unloading),
            style: SeriesStyle::LinePoints,
            color: None,
        });
    }
    let fig = Figure {
        title: "Compression curve".into(),
        x: Axis {
            label: "Vertical stress σ_v (kPa)".into(),
            log: true,
            range: None,
        },
        y: Axis {
            label: "Void ratio e".into(),
            log: false,
            range: None,
        },
        series,
        bands: Vec::new(),
    };
    write_figure(stem, &fig)
}

/// Image size, px.
const WIDTH: u32 = 1000;
const HEIGHT: u32 = 700;
/// Family name the embedded font is registered under (plotters' default lookup).
const FONT: &str = "sans-serif";

/// Matplotlib's "tab10": distinct, colour-blind friendlier than pure RGB.
pub const PALETTE: [(u8, u8, u8); 10] = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
];

fn pick_color(color: Option<(u8, u8, u8)>, index: usize) -> RGBColor {
    let (r, g, b) = color.unwrap_or(PALETTE[index % PALETTE.len()]);
    RGBColor(r, g, b)
}

/// plotters' ab_glyph backend has a global font table; register once per process.
fn ensure_font() -> anyhow::Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok()
    });
    if ok {
        Ok(())
    } else {
        bail!("embedded DejaVu Sans font could not be parsed")
    }
}

fn with_suffix(stem: &Path, ext: &str) -> PathBuf {
    let mut s = stem.as_os_str().to_owned();
    s.push(".");
    s.push(ext);
    PathBuf::from(s)
}

fn encode_png(rgb: &[u8]) -> Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, WIDTH, HEIGHT);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()?;
    Ok(out)
}

/// One axis after mapping: shown interval and ticks, in axis space (log10 for log axes).
struct AxisPlan {
    log: bool,
    lo: f64,
    hi: f64,
    major: Vec<f64>,
    minor: Vec<f64>,
    /// Linear axes only: label every tick in scientific notation.
    sci: bool,
}

impl AxisPlan {
    /// Data value -> axis space; `None` if it cannot be shown on this axis.
    fn map(log: bool, v: f64) -> Option<f64> {
        match (v.is_finite(), log) {
            (false, _) => None,
            (true, false) => Some(v),
            (true, true) if v > 0.0 => Some(v.log10()),
            (true, true) => None,
        }
    }

    fn new(axis: &Axis, data: &[f64]) -> anyhow::Result<Self> {
        let (lo, hi) = match axis.range {
            Some((a, b)) => {
                let ok = a.is_finite() && b.is_finite() && a < b && (!axis.log || a > 0.0);
                if !ok {
                    bail!(
                        "axis \"{}\": range ({a}, {b}) must be finite, increasing{}",
                        axis.label,
                        if axis.log {
                            " and positive (log axis)"
                        } else {
                            ""
                        }
                    );
                }
                let m = |v| Self::map(axis.log, v).unwrap_or(0.0);
                (m(a), m(b))
            }
            None => auto_range(data, axis.log),
        };
        if !(hi - lo).is_finite() || hi - lo <= 0.0 {
            bail!(
                "axis \"{}\": cannot show the interval ({lo}, {hi}){}",
                axis.label,
                if axis.log { " (log10 units)" } else { "" }
            );
        }
        let (major, minor) = if axis.log {
            log_ticks(lo, hi)
        } else {
            linear_ticks(lo, hi)
        };
        let max_abs = major.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let sci = !axis.log && (max_abs >= 1e5 || (max_abs > 0.0 && max_abs < 1e-3));
        Ok(Self {
            log: axis.log,
            lo,
            hi,
            major,
            minor,
            sci,
        })
    }

    fn label(&self, t: f64) -> String {
        if self.log {
            format_value(10f64.powf(t), None)
        } else {
            format_value(t, Some(self.sci))
        }
    }
}

/// Data extent plus a 5 % margin; degenerate or empty data get a usable interval.
fn auto_range(data: &[f64], log: bool) -> (f64, f64) {
    let (lo, hi) = data
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
            (l.min(v), h.max(v))
        });
    if lo > hi {
        // No data: one decade on log axes, the unit interval otherwise.
        return (0.0, 1.0);
    }
    let span = hi - lo;
    let pad = if span > 0.0 {
        0.05 * span
    } else if log {
        0.5
    } else if lo != 0.0 {
        0.1 * lo.abs()
    } else {
        1.0
    };
    (lo - pad, hi + pad)
}

/// Smallest 1-2-5 step giving at most `target` intervals over `span`.
fn nice_step(span: f64, target: f64) -> f64 {
    let raw = span / target;
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    let nice = if f <= 1.0 {
        1.0
    } else if f <= 2.0 {
        2.0
    } else if f <= 5.0 {
        5.0
    } else {
        10.0
    };
    nice * mag
}

/// Multiples of `step` within [lo, hi]; integer multiples keep 0 exact.
fn multiples(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let eps = step * 1e-9;
    let first = ((lo - eps) / step).ceil() as i64;
    let last = ((hi + eps) / step).floor() as i64;
    // Guards against a pathological step producing millions of ticks.
    if last < first || last - first > 1000 {
        return Vec::new();
    }
    (first..=last).map(|k| k as f64 * step).collect()
}

fn linear_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    let step = nice_step(hi - lo, 7.0);
    (multiples(lo, hi, step), multiples(lo, hi, step / 5.0))
}

/// Ticks in log10 space: decades when there are at least three, else 1-2-5
/// or 1..9 mantissas, and linear ticks for a range narrower than that.
fn log_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    let in_range = |t: &f64| *t >= lo - 1e-9 && *t <= hi + 1e-9;
    let mantissa_ticks = |mantissas: &[f64]| -> Vec<f64> {
        let d0 = lo.floor() as i64;
        let d1 = hi.ceil() as i64;
        (d0..=d1)
            .flat_map(|d| mantissas.iter().map(move |m| d as f64 + m.log10()))
            .filter(in_range)
            .collect()
    };
    let all: Vec<f64> = (1..=9).map(f64::from).collect();
    let span = hi - lo;
    if span > 12.0 {
        let k = (span / 8.0).ceil();
        return (multiples(lo, hi, k), multiples(lo, hi, 1.0));
    }
    let decades = multiples(lo, hi, 1.0);
    if decades.len() >= 3 {
        return (decades, mantissa_ticks(&all));
    }
    let one_two_five = mantissa_ticks(&[1.0, 2.0, 5.0]);
    if one_two_five.len() >= 3 {
        return (one_two_five, mantissa_ticks(&all));
    }
    let nines = mantissa_ticks(&all);
    if nines.len() >= 3 {
        return (nines, Vec::new());
    }
    // Narrower than a factor of ~3: plain linear ticks in value space.
    let (vlo, vhi) = (10f64.powf(lo), 10f64.powf(hi));
    let (major, minor) = linear_ticks(vlo, vhi);
    let to_log = |v: Vec<f64>| v.into_iter().filter(|x| *x > 0.0).map(f64::log10).collect();
    (to_log(major), to_log(minor))
}

/// Tick text: plain decimals for 1e-3 <= |v| < 1e5, else `1e5` style.
/// `sci`: `Some` forces one notation for a whole linear axis; `None` decides per value.
fn format_value(v: f64, sci: Option<bool>) -> String {
    // Round to 10 significant digits to hide float noise like 0.30000000000000004.
    let v: f64 = format!("{v:.9e}").parse().unwrap_or(v);
    if v == 0.0 {
        return "0".into();
    }
    let use_sci = sci.unwrap_or_else(|| !(1e-3..1e5).contains(&v.abs()));
    if use_sci {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// What to draw, in axis space, clipped to the shown box.
struct Plan {
    x: AxisPlan,
    y: AxisPlan,
    /// Per series: polyline pieces (breaks at skipped points and the box edge).
    lines: Vec<Vec<Vec<(f64, f64)>>>,
    /// Per series: markers inside the box.
    markers: Vec<Vec<(f64, f64)>>,
    /// Per band: clipped polygons.
    bands: Vec<Vec<Vec<(f64, f64)>>>,
    has_data: bool,
    legend_pos: SeriesLabelPosition,
}

impl Plan {
    fn new(fig: &Figure) -> anyhow::Result<Self> {
        let (lx, ly) = (fig.x.log, fig.y.log);
        let map_pt = |(x, y): (f64, f64)| Some((AxisPlan::map(lx, x)?, AxisPlan::map(ly, y)?));

        // Runs of consecutive valid points, so lines break at gaps.
        let runs: Vec<Vec<Vec<(f64, f64)>>> = fig
            .series
            .iter()
            .map(|s| split_runs(s.points.iter().map(|&p| map_pt(p))))
            .collect();
        let band_runs: Vec<Vec<Vec<(f64, f64, f64)>>> = fig
            .bands
            .iter()
            .map(|b| {
                let triples =
                    b.x.iter()
                        .zip(&b.lower)
                        .zip(&b.upper)
                        .map(|((&x, &l), &u)| {
                            Some((
                                AxisPlan::map(lx, x)?,
                                AxisPlan::map(ly, l)?,
                                AxisPlan::map(ly, u)?,
                            ))
                        });
                split_runs(triples)
            })
            .collect();

        let (mut xs, mut ys) = (Vec::new(), Vec::new());
        for &(x, y) in runs.iter().flatten().flatten() {
            xs.push(x);
            ys.push(y);
        }
        for &(x, l, u) in band_runs.iter().flatten().flatten() {
            xs.push(x);
            ys.extend([l, u]);
        }
        let has_data = !xs.is_empty();
        let x = AxisPlan::new(&fig.x, &xs)?;
        let y = AxisPlan::new(&fig.y, &ys)?;
        let bbox = (x.lo, x.hi, y.lo, y.hi);

        let lines = runs
            .iter()
            .map(|rs| rs.iter().flat_map(|r| clip_polyline(r, bbox)).collect())
            .collect();
        let markers = runs
            .iter()
            .map(|rs| {
                rs.iter()
                    .flatten()
                    .copied()
                    .filter(|&p| inside(p, bbox))
                    .collect()
            })
            .collect();
        let bands = band_runs
            .iter()
            .map(|rs| {
                rs.iter()
                    .map(|r| {
                        // Upper edge left to right, lower edge back.
                        let poly: Vec<(f64, f64)> = r
                            .iter()
                            .map(|&(x, _, u)| (x, u))
                            .chain(r.iter().rev().map(|&(x, l, _)| (x, l)))
                            .collect();
                        clip_polygon(&poly, bbox)
                    })
                    .filter(|p| p.len() >= 3)
                    .collect()
            })
            .collect();
        let legend_pos = legend_corner(xs.iter().copied().zip(ys.iter().copied()), bbox);
        Ok(Self {
            x,
            y,
            lines,
            markers,
            bands,
            has_data,
            legend_pos,
        })
    }
}

fn split_runs<T>(items: impl Iterator<Item = Option<T>>) -> Vec<Vec<T>> {
    let mut runs = vec![Vec::new()];
    for it in items {
        match it {
            Some(p) => runs.last_mut().expect("never empty").push(p),
            None if runs.last().is_some_and(|r| !r.is_empty()) => runs.push(Vec::new()),
            None => {}
        }
    }
    runs.retain(|r| !r.is_empty());
    runs
}

type BBox = (f64, f64, f64, f64);

fn inside((x, y): (f64, f64), (x0, x1, y0, y1): BBox) -> bool {
    x >= x0 && x <= x1 && y >= y0 && y <= y1
}

/// Liang–Barsky clipping of each segment; plotters does not clip to the plot area itself.
fn clip_polyline(pts: &[(f64, f64)], bbox: BBox) -> Vec<Vec<(f64, f64)>> {
    if pts.len() == 1 {
        return Vec::new();
    }
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    for w in pts.windows(2) {
        match clip_segment(w[0], w[1], bbox) {
            Some((a, b)) => {
                if cur.last() != Some(&a) {
                    if cur.len() >= 2 {
                        out.push(std::mem::take(&mut cur));
                    }
                    cur.clear();
                    cur.push(a);
                }
                cur.push(b);
            }
            None => {
                if cur.len() >= 2 {
                    out.push(std::mem::take(&mut cur));
                }
                cur.clear();
            }
        }
    }
    if cur.len() >= 2 {
        out.push(cur);
    }
    out
}

fn clip_segment(
    a: (f64, f64),
    b: (f64, f64),
    (x0, x1, y0, y1): BBox,
) -> Option<((f64, f64), (f64, f64))> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, a.0 - x0),
        (dx, x1 - a.0),
        (-dy, a.1 - y0),
        (dy, y1 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    if t0 > t1 {
        return None;
    }
    let at = |t: f64| {
        if t == 0.0 {
            a
        } else if t == 1.0 {
            b
        } else {
            (a.0 + t * dx, a.1 + t * dy)
        }
    };
    Some((at(t0), at(t1)))
}

/// Sutherland–Hodgman clipping of a polygon to the box.
fn clip_polygon(poly: &[(f64, f64)], (x0, x1, y0, y1): BBox) -> Vec<(f64, f64)> {
    // Each edge: signed distance inside (>= 0 keeps the point).
    let edges: [&dyn Fn((f64, f64)) -> f64; 4] =
        [&|p| p.0 - x0, &|p| x1 - p.0, &|p| p.1 - y0, &|p| y1 - p.1];
    let mut pts = poly.to_vec();
    for d in edges {
        if pts.is_empty() {
            break;
        }
        let mut next = Vec::with_capacity(pts.len() + 4);
        for i in 0..pts.len() {
            let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
            let (da, db) = (d(a), d(b));
            if da >= 0.0 {
                next.push(a);
            }
            if (da >= 0.0) != (db >= 0.0) {
                let t = da / (da - db);
                next.push((a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1)));
            }
        }
        pts = next;
    }
    pts
}

/// Corner whose quarter of the plot holds the fewest data points; ties favour upper right.
fn legend_corner(
    pts: impl Iterator<Item = (f64, f64)>,
    (x0, x1, y0, y1): BBox,
) -> SeriesLabelPosition {
    let (fx, fy) = (0.4, 0.35);
    let mut counts = [0usize; 4];
    for (x, y) in pts {
        let u = (x - x0) / (x1 - x0);
        let v = (y - y0) / (y1 - y0);
        let right = u > 1.0 - fx;
        let left = u < fx;
        let top = v > 1.0 - fy;
        let bottom = v < fy;
        counts[0] += usize::from(right && top);
        counts[1] += usize::from(left && top);
        counts[2] += usize::from(right && bottom);
        counts[3] += usize::from(left && bottom);
    }
    let best = (0..4).min_by_key(|&i| (counts[i], i)).unwrap_or(0);
    [
        SeriesLabelPosition::UpperRight,
        SeriesLabelPosition::UpperLeft,
        SeriesLabelPosition::LowerRight,
        SeriesLabelPosition::LowerLeft,
    ][best]
        .clone()
}

/// Linear coordinate in axis space whose ticks are the precomputed ones.
///
/// plotters' own `WithKeyPoints` wrapper cannot take a label formatter, hence this.
struct TickedAxis<'p>(&'p AxisPlan);

impl Ranged for TickedAxis<'_> {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        let frac = (v - self.0.lo) / (self.0.hi - self.0.lo);
        let px = f64::from(limit.0) + frac * f64::from(limit.1 - limit.0);
        // Clamp so far-off values cannot overflow i32 (drawn data are clipped anyway).
        px.round().clamp(-1e6, 1e6) as i32
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            self.0.minor.clone()
        } else {
            self.0.major.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.0.lo..self.0.hi
    }
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
    plan: &Plan,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(root)
        .caption(&fig.title, (FONT, 28))
        .margin(20)
        .x_label_area_size(65)
        .y_label_area_size(95)
        .build_cartesian_2d(TickedAxis(&plan.x), TickedAxis(&plan.y))?;

    let x_fmt = |t: &f64| plan.x.label(*t);
    let y_fmt = |t: &f64| plan.y.label(*t);
    chart
        .configure_mesh()
        .x_desc(fig.x.label.as_str())
        .y_desc(fig.y.label.as_str())
        .axis_desc_style((FONT, 22))
        .label_style((FONT, 18))
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .bold_line_style(BLACK.mix(0.18))
        .light_line_style(BLACK.mix(0.06))
        .draw()?;

    for (i, (band, polys)) in fig.bands.iter().zip(&plan.bands).enumerate() {
        let fill = pick_color(band.color, i).mix(0.25).filled();
        for poly in polys {
            chart.draw_series(std::iter::once(Polygon::new(poly.clone(), fill)))?;
        }
        if !band.label.is_empty() {
            chart
                .draw_series(std::iter::empty::<Polygon<(f64, f64)>>())?
                .label(band.label.as_str())
                .legend(move |(x, y)| Rectangle::new([(x, y - 7), (x + 24, y + 7)], fill));
        }
    }

    for (i, s) in fig.series.iter().enumerate() {
        let color = pick_color(s.color, i);
        let stroke = color.stroke_width(2);
        for piece in &plan.lines[i] {
            match s.style {
                SeriesStyle::Line | SeriesStyle::LinePoints => {
                    chart.draw_series(std::iter::once(PathElement::new(piece.clone(), stroke)))?;
                }
                SeriesStyle::Dashed => {
                    chart.draw_series(DashedLineSeries::new(
                        piece.iter().copied(),
                        10,
                        6,
                        stroke,
                    ))?;
                }
                SeriesStyle::Points => {}
            }
        }
        let radius = match s.style {
            SeriesStyle::Points => 5,
            SeriesStyle::LinePoints => 4,
            SeriesStyle::Line | SeriesStyle::Dashed => 0,
        };
        if radius > 0 {
            chart.draw_series(
                plan.markers[i]
                    .iter()
                    .map(|&p| Circle::new(p, radius, color.filled())),
            )?;
        }
        if !s.label.is_empty() {
            let style = s.style;
            chart
                .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
                .label(s.label.as_str())
                .legend(move |(x, y)| {
                    let (first, second, r) = legend_parts(style);
                    let dot = if r > 0 {
                        color.filled()
                    } else {
                        TRANSPARENT.filled()
                    };
                    EmptyElement::at((x, y))
                        + PathElement::new(first, stroke)
                        + PathElement::new(second, stroke)
                        + Circle::new((12, 0), r.max(1), dot)
                });
        }
    }

    let any_label = fig.series.iter().any(|s| !s.label.is_empty())
        || fig.bands.iter().any(|b| !b.label.is_empty());
    if any_label {
        chart
            .configure_series_labels()
            .position(plan.legend_pos.clone())
            .margin(12)
            .label_font((FONT, 18))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .draw()?;
    }

    if !plan.has_data {
        let area = chart.plotting_area();
        let (w, h) = area.dim_in_pixel();
        let grey = BLACK.mix(0.6);
        let style = TextStyle::from((FONT, 24).into_font()).color(&grey).pos(
            plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Center,
                plotters::style::text_anchor::VPos::Center,
            ),
        );
        area.strip_coord_spec()
            .draw_text("no data", &style, (w as i32 / 2, h as i32 / 2))?;
    }
    Ok(())
}

/// Backend pixel coordinate.
type Px = (i32, i32);

/// Legend sample for `style`: the solid or first dash, a second dash, and the
/// marker radius (0 = none), in pixels relative to the sample's left end.
///
/// One fixed shape for every style, because plotters' legend closure must
/// return a single element type.
fn legend_parts(style: SeriesStyle) -> (Vec<Px>, Vec<Px>, i32) {
    match style {
        SeriesStyle::Line => (vec![(0, 0), (24, 0)], vec![], 0),
        SeriesStyle::Points => (vec![], vec![], 5),
        SeriesStyle::LinePoints => (vec![(0, 0), (24, 0)], vec![], 4),
        SeriesStyle::Dashed => (vec![(0, 0), (8, 0)], vec![(14, 0), (24, 0)], 0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Width and height from the IHDR chunk, after checking the PNG signature.
    fn png_size(bytes: &[u8]) -> (u32, u32) {
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG magic");
        assert_eq!(&bytes[12..16], b"IHDR");
        let be = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().expect("4 bytes"));
        (be(16), be(20))
    }

    /// Decodes fully, so a corrupt stream fails the test; returns the RGB pixels.
    fn decode_png(path: &Path) -> Vec<u8> {
        let file = std::io::BufReader::new(std::fs::File::open(path).expect("open png"));
        let mut reader = png::Decoder::new(file).read_info().expect("png header");
        let mut buf = vec![0; reader.output_buffer_size().expect("size")];
        let info = reader.next_frame(&mut buf).expect("png frame");
        assert_eq!((info.width, info.height), (WIDTH, HEIGHT));
        buf.truncate(info.buffer_size());
        buf
    }

    fn sample_figure() -> Figure {
        Figure {
            title: "Test figure".into(),
            x: Axis {
                label: "Particle size d (mm)".into(),
                log: true,
                range: None,
            },
            y: Axis {
                label: "Percent passing (%)".into(),
                log: false,
                range: Some((0.0, 100.0)),
            },
            series: vec![
                Series {
                    label: "seed 1".into(),
                    points: vec![
                        (0.0, 0.0),
                        (0.1, 5.0),
                        (1.0, 40.0),
                        (f64::NAN, 50.0),
                        (10.0, 100.0),
                    ],
                    style: SeriesStyle::LinePoints,
                    color: None,
                },
                Series {
                    label: "dashed, beyond range".into(),
                    points: vec![(0.2, -20.0), (2.0, 50.0), (20.0, 140.0)],
                    style: SeriesStyle::Dashed,
                    color: Some((0, 0, 0)),
                },
                Series {
                    label: String::new(),
                    points: vec![(0.5, 20.0), (5.0, 80.0)],
                    style: SeriesStyle::Points,
                    color: None,
                },
            ],
            bands: vec![Band {
                label: "spread".into(),
                x: vec![0.1, 1.0, 10.0],
                lower: vec![2.0, 30.0, 95.0],
                upper: vec![8.0, 50.0, 105.0],
                color: None,
            }],
        }
    }

    #[test]
    fn writes_png_and_svg() {
        let dir = tempfile::tempdir().expect("tempdir");
        let stem = dir.path().join("fig");
        let (png_path, svg_path) = write_figure(&stem, &sample_figure()).expect("plot");
        assert_eq!(png_path, dir.path().join("fig.png"));
        assert_eq!(svg_path, dir.path().join("fig.svg"));
        let bytes = std::fs::read(&png_path).expect("read png");
        assert_eq!(png_size(&bytes), (1000, 700));
        let px = decode_png(&png_path);
        // Not a blank canvas: some pixels are dark (text, axes).
        assert!(px.chunks(3).any(|p| p.iter().all(|&c| c < 80)));
        let svg = std::fs::read_to_string(&svg_path).expect("read svg");
        assert!(svg.contains("<svg"));
        assert!(svg.contains("Particle size d (mm)"));
        assert!(svg.contains("Percent passing (%)"));
        assert!(svg.contains("seed 1"));
    }

    #[test]
    fn compression_curve_with_zero_stress_does_not_panic() {
        let dir = tempfile::tempdir().expect("tempdir");
        let stem = dir.path().join("compression");
        let loading = [
            (0.0, 0.9),
            (10e3, 0.85),
            (100e3, 0.78),
            (1e6, 0.62),
            (10e6, 0.45),
        ];
        let unloading = [(10e6, 0.45), (1e6, 0.47), (100e3, 0.49)];
        let (png_path, svg_path) = compression_curve(&stem, &loading, &unloading).expect("plot");
        assert_eq!(
            png_size(&std::fs::read(&png_path).expect("png")),
            (1000, 700)
        );
        let svg = std::fs::read_to_string(&svg_path).expect("svg");
        assert!(svg.contains("Vertical stress σ_v (kPa)"));
        assert!(svg.contains("Void ratio e"));
        // Decade ticks in kPa (plotters puts each <text> body on its own line).
        let texts: Vec<&str> = svg.lines().map(str::trim).collect();
        for tick in ["10", "100", "1000", "10000"] {
            assert!(texts.contains(&tick), "missing tick {tick}");
        }
    }

    #[test]
    fn empty_and_nan_data_draw_a_note() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut fig = sample_figure();
        fig.bands.clear();
        fig.series = vec![
            Series {
                label: "nothing".into(),
                points: vec![],
                style: SeriesStyle::Line,
                color: None,
            },
            Series {
                label: "nan".into(),
                points: vec![(f64::NAN, 1.0), (1.0, f64::INFINITY), (-1.0, 3.0)],
                style: SeriesStyle::LinePoints,
                color: None,
            },
        ];
        let (png_path, svg_path) = write_figure(&dir.path().join("empty"), &fig).expect("plot");
        decode_png(&png_path);
        assert!(
            std::fs::read_to_string(&svg_path)
                .expect("svg")
                .contains("no data")
        );

        fig.series.clear();
        fig.x.range = None;
        fig.y.range = None;
        write_figure(&dir.path().join("none"), &fig).expect("plot without series");
    }

    #[test]
    fn bad_range_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut fig = sample_figure();
        fig.x.range = Some((0.0, 10.0)); // log axis cannot start at 0
        let err = write_figure(&dir.path().join("bad"), &fig).expect_err("bad range");
        let msg = format!("{err:#}");
        assert!(msg.contains("bad.png") && msg.contains("range"), "{msg}");
        assert_eq!(std::fs::read_dir(dir.path()).expect("dir").count(), 0);
    }

    #[test]
    fn degenerate_ranges_do_not_panic() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut fig = sample_figure();
        fig.x.range = Some((1.0, 1.0 + 1e-16)); // rounds to an empty interval
        assert!(write_figure(&dir.path().join("a"), &fig).is_err());
        fig.x = Axis {
            label: "x".into(),
            log: false,
            range: None,
        };
        fig.series = vec![Series {
            label: "huge".into(),
            points: vec![(-1e308, 0.0), (1e308, 1.0)],
            style: SeriesStyle::Line,
            color: None,
        }];
        assert!(write_figure(&dir.path().join("b"), &fig).is_err());
        // A single point: the range widens around it.
        fig.series[0].points = vec![(3.0, 50.0)];
        fig.series[0].style = SeriesStyle::Points;
        write_figure(&dir.path().join("c"), &fig).expect("single point");
    }

    #[test]
    fn missing_directory_error_names_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let stem = dir.path().join("missing").join("fig");
        let err = write_figure(&stem, &sample_figure()).expect_err("no dir");
        assert!(format!("{err:#}").contains("fig.png"), "{err:#}");
    }

    #[test]
    fn tick_labels_are_readable() {
        assert_eq!(format_value(10f64.powf(-1.0), None), "0.1");
        assert_eq!(format_value(10f64.powf(3.0), None), "1000");
        assert_eq!(format_value(10f64.powf(5.0), None), "1e5");
        assert_eq!(format_value(10f64.powf(-4.0), None), "1e-4");
        assert_eq!(format_value(0.1 + 0.2, Some(false)), "0.3");
        assert_eq!(format_value(2.5e5, Some(true)), "2.5e5");
        assert_eq!(format_value(0.0, Some(true)), "0");

        let (major, _) = log_ticks(-1.2, 2.3);
        assert_eq!(major, vec![-1.0, 0.0, 1.0, 2.0]);
        // Less than a decade: 1..9 mantissas.
        let (major, _) = log_ticks(0.1, 0.9);
        let labels: Vec<String> = major
            .iter()
            .map(|t| format_value(10f64.powf(*t), None))
            .collect();
        assert_eq!(labels, ["2", "3", "4", "5", "6", "7"]);
        let (major, _) = linear_ticks(0.0, 1.0);
        assert_eq!(major.len(), 6);
        assert_eq!(major[0], 0.0);
    }

    #[test]
    fn clipping_keeps_lines_inside() {
        let bbox = (0.0, 1.0, 0.0, 1.0);
        let pieces = clip_polyline(&[(-1.0, 0.5), (0.5, 0.5), (2.0, 0.5)], bbox);
        assert_eq!(pieces, vec![vec![(0.0, 0.5), (0.5, 0.5), (1.0, 0.5)]]);
        assert!(clip_polyline(&[(2.0, 2.0), (3.0, 3.0)], bbox).is_empty());
        let poly = clip_polygon(&[(-1.0, -1.0), (2.0, -1.0), (2.0, 2.0), (-1.0, 2.0)], bbox);
        assert!(poly.iter().all(|&p| inside(p, bbox)));
        assert_eq!(poly.len(), 4);
    }
}
