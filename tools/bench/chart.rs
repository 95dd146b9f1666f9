//! Charts of the benchmark (plotters, PNG + SVG) and grey images (png crate). Consumes series of
//! (x, y) points; produces `<stem>.png` and `<stem>.svg`. Log axes are drawn by plotting log10 of
//! the values on linear axes with 10^v tick labels, so one code path serves every axis kind.
//!
//! Text needs a font: one TrueType file is looked up at run time among common system paths (or
//! `FV_BENCH_FONT`) and registered with plotters' ab_glyph backend, so no system library is linked.
//! Without a font the charts are drawn without any text (the numbers are in results.json).

use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

static FONT: OnceLock<bool> = OnceLock::new();

const FONT_CANDIDATES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/truetype/freefont/FreeSans.ttf",
    "/Library/Fonts/Arial.ttf",
];

/// Registers a font once; true if text can be drawn.
pub fn have_font() -> bool {
    *FONT.get_or_init(|| {
        if std::env::var_os("FV_BENCH_NO_FONT").is_some() {
            return false;
        }
        let mut paths: Vec<PathBuf> = Vec::new();
        if let Some(p) = std::env::var_os("FV_BENCH_FONT") {
            paths.push(PathBuf::from(p));
        }
        paths.extend(FONT_CANDIDATES.iter().map(PathBuf::from));
        for p in paths {
            if let Ok(bytes) = std::fs::read(&p) {
                // plotters keeps a &'static reference: the font lives for the whole process anyway.
                let leaked: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, leaked).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    /// Draw the connecting line (false: markers only).
    pub line: bool,
    pub marker: Marker,
}

/// The point marker of a series (same colour per resampler; the marker tells the variants apart).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Marker {
    Circle,
    Triangle,
    Cross,
}

impl Series {
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
        Series { name: name.into(), points, line: true, marker: Marker::Circle }
    }
}

#[derive(Clone, Debug)]
pub struct Chart<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub log_x: bool,
    pub log_y: bool,
    /// Optional extra polyline drawn dashed-grey (e.g. a Pareto front), not in the legend.
    pub front: Option<Vec<(f64, f64)>>,
}

/// Fixed colours per method name so every chart uses the same one for the same resampler.
pub fn colour_of(name: &str, i: usize) -> RGBColor {
    let base = name.split([' ', '/', '(']).next().unwrap_or(name);
    match base {
        "fourier" => RGBColor(214, 39, 40),
        "fourier+hamming" => RGBColor(255, 127, 14),
        "linear" => RGBColor(31, 119, 180),
        "catmull-rom" => RGBColor(44, 160, 44),
        "bspline" => RGBColor(148, 103, 189),
        "cubic-4ef" => RGBColor(140, 86, 75),
        "analytic" => RGBColor(0, 0, 0),
        _ => {
            const P: [RGBColor; 6] = [
                RGBColor(23, 190, 207),
                RGBColor(188, 189, 34),
                RGBColor(227, 119, 194),
                RGBColor(127, 127, 127),
                RGBColor(31, 119, 180),
                RGBColor(214, 39, 40),
            ];
            P[i % P.len()]
        }
    }
}

fn tr(v: f64, log: bool) -> Option<f64> {
    if log {
        (v > 0.0 && v.is_finite()).then(|| v.log10())
    } else {
        v.is_finite().then_some(v)
    }
}

fn fmt_tick(v: f64, log: bool) -> String {
    let x = if log { 10f64.powf(v) } else { v };
    if x == 0.0 {
        return "0".into();
    }
    let a = x.abs();
    if !(1e-3..1e4).contains(&a) {
        format!("{x:.0e}")
    } else if a >= 100.0 {
        format!("{x:.0}")
    } else if a >= 1.0 {
        format!("{x:.3}").trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{x:.4}").trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// Draws the chart as `<stem>.png` and `<stem>.svg`; returns both paths.
pub fn draw(stem: &Path, c: &Chart, series: &[Series]) -> Result<Vec<PathBuf>, String> {
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    {
        let root = BitMapBackend::new(&png, (width(series), 480)).into_drawing_area();
        draw_on(root, c, series)?;
    }
    {
        let root = SVGBackend::new(&svg, (width(series), 480)).into_drawing_area();
        draw_on(root, c, series)?;
    }
    Ok(vec![png, svg])
}

/// Charts with many series get their legend in a panel right of the plot (it would hide points).
const LEGEND_PANEL_FROM: usize = 7;
const LEGEND_PANEL_WIDTH: u32 = 230;

fn width(series: &[Series]) -> u32 {
    760 + if series.len() >= LEGEND_PANEL_FROM { LEGEND_PANEL_WIDTH } else { 0 }
}

fn draw_on<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    c: &Chart,
    series: &[Series],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: &dyn std::fmt::Display| x.to_string();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let text = have_font();
    let panel = series.len() >= LEGEND_PANEL_FROM;
    let (root, legend) = if panel {
        let (a, b) = root.split_horizontally(760);
        (a, Some(b))
    } else {
        (root, None)
    };
    let pts: Vec<Vec<(f64, f64)>> = series
        .iter()
        .map(|s| s.points.iter().filter_map(|&(x, y)| Some((tr(x, c.log_x)?, tr(y, c.log_y)?))).collect())
        .collect();
    let (x0, x1) = range(pts.iter().flatten().map(|p| p.0));
    let (y0, y1) = range(pts.iter().flatten().map(|p| p.1));
    let mut b = ChartBuilder::on(&root);
    b.margin(12);
    if text {
        b.caption(c.title, ("sans-serif", 18)).x_label_area_size(40).y_label_area_size(64);
    } else {
        b.x_label_area_size(4).y_label_area_size(4);
    }
    let mut ch = b.build_cartesian_2d(x0..x1, y0..y1).map_err(|x| e(&x))?;
    {
        let mut mesh = ch.configure_mesh();
        let (lx, ly) = (c.log_x, c.log_y);
        let fx = move |v: &f64| fmt_tick(*v, lx);
        let fy = move |v: &f64| fmt_tick(*v, ly);
        mesh.x_label_formatter(&fx).y_label_formatter(&fy);
        if text {
            mesh.x_desc(c.x_label).y_desc(c.y_label).label_style(("sans-serif", 13));
        } else {
            mesh.x_labels(0).y_labels(0);
        }
        mesh.light_line_style(RGBColor(235, 235, 235)).draw().map_err(|x| e(&x))?;
    }
    if let Some(f) = &c.front {
        let fp: Vec<(f64, f64)> = f.iter().filter_map(|&(x, y)| Some((tr(x, c.log_x)?, tr(y, c.log_y)?))).collect();
        ch.draw_series(LineSeries::new(fp, RGBColor(160, 160, 160).stroke_width(6))).map_err(|x| e(&x))?;
    }
    for (i, (s, p)) in series.iter().zip(&pts).enumerate() {
        let col = colour_of(&s.name, i);
        if s.line {
            ch.draw_series(LineSeries::new(p.clone(), col.stroke_width(2))).map_err(|x| e(&x))?;
        }
        let anno = match s.marker {
            Marker::Circle => ch.draw_series(p.iter().map(|&q| Circle::new(q, 3, col.filled()))),
            Marker::Triangle => ch.draw_series(p.iter().map(|&q| TriangleMarker::new(q, 5, col.filled()))),
            Marker::Cross => ch.draw_series(p.iter().map(|&q| Cross::new(q, 4, col.stroke_width(2)))),
        }
        .map_err(|x| e(&x))?;
        if text {
            let line =
                move |c: (i32, i32)| EmptyElement::at(c) + PathElement::new(vec![(0, 0), (18, 0)], col.stroke_width(2));
            let a = anno.label(s.name.clone());
            // the legend shows the series' line and its marker
            match s.marker {
                Marker::Circle => {
                    a.legend(move |c| line(c) + Circle::new((9, 0), 3, col.filled()));
                }
                Marker::Triangle => {
                    a.legend(move |c| line(c) + TriangleMarker::new((9, 0), 5, col.filled()));
                }
                Marker::Cross => {
                    a.legend(move |c| line(c) + Cross::new((9, 0), 4, col.stroke_width(2)));
                }
            }
        }
    }
    if let (true, Some(area)) = (text, &legend) {
        for (i, se) in series.iter().enumerate() {
            let col = colour_of(&se.name, i);
            let (x, y) = (8i32, 40 + 18 * i as i32);
            let at = |dx: i32| (x + dx, y);
            area.draw(&PathElement::new(vec![at(0), at(18)], col.stroke_width(2))).map_err(|q| e(&q))?;
            match se.marker {
                Marker::Circle => area.draw(&Circle::new(at(9), 3, col.filled())),
                Marker::Triangle => area.draw(&TriangleMarker::new(at(9), 5, col.filled())),
                Marker::Cross => area.draw(&Cross::new(at(9), 4, col.stroke_width(2))),
            }
            .map_err(|q| e(&q))?;
            area.draw(&Text::new(se.name.clone(), (x + 26, y - 7), ("sans-serif", 13))).map_err(|q| e(&q))?;
        }
    }
    if text && !series.is_empty() && !panel {
        ch.configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|x| e(&x))?;
    }
    root.present().map_err(|x| e(&x))?;
    if let Some(l) = legend {
        l.present().map_err(|x| e(&x))?;
    }
    Ok(())
}

/// Writes an 8-bit grey PNG (row-major, `w·h` values already in 0..=255).
pub fn write_grey(path: &Path, w: usize, h: usize, px: &[u8]) -> Result<(), String> {
    let f = std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), w as u32, h as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    let mut wr = enc.write_header().map_err(|e| e.to_string())?;
    wr.write_image_data(px).map_err(|e| e.to_string())?;
    Ok(())
}

/// Indices of the Pareto-optimal points (minimal x and y), sorted by x.
pub fn pareto(points: &[(f64, f64)]) -> Vec<usize> {
    let mut idx: Vec<usize> =
        (0..points.len()).filter(|&i| points[i].0.is_finite() && points[i].1.is_finite()).collect();
    idx.sort_by(|&a, &b| points[a].0.total_cmp(&points[b].0).then(points[a].1.total_cmp(&points[b].1)));
    let mut out = Vec::new();
    let mut best = f64::INFINITY;
    for i in idx {
        if points[i].1 < best {
            best = points[i].1;
            out.push(i);
        }
    }
    out
}
