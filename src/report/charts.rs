//! Charts with plotters, written as SVG and PNG. Text is drawn with an embedded font (Noto Sans,
//! from the `notosans` crate, registered once), so charts render on a machine without fonts.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static FONT: Once = Once::new();

fn register() {
    FONT.call_once(|| {
        let _ =
            plotters::style::register_font("sans-serif", FontStyle::Normal, notosans::REGULAR_TTF);
        let _ = plotters::style::register_font("sans-serif", FontStyle::Bold, notosans::BOLD_TTF);
    });
}

/// A chart of labelled line series.
#[derive(Default)]
pub struct LineChart<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub series: Vec<(String, Vec<(f64, f64)>)>,
    /// Extra marked points with a label (e.g. the -1 point).
    pub points: Vec<(String, (f64, f64))>,
    /// Equal axis scaling around the data (Nyquist plots).
    pub square: bool,
    /// Filled translucent areas (spread bands, uncertainty ellipses), drawn under the lines.
    pub areas: Vec<Area>,
    /// A logarithmic x axis (x > 0; ticks at the decades, minor ticks between).
    pub log_x: bool,
    /// A logarithmic y axis (y > 0).
    pub log_y: bool,
    /// A marker at every point (sweep charts).
    pub markers: bool,
    /// Markers without joining lines.
    pub points_only: bool,
}

/// A closed polygon filled in the colour of a series.
pub struct Area {
    /// A legend entry (none: the area belongs to its series' entry).
    pub label: Option<String>,
    /// The series whose colour it takes.
    pub series: usize,
    pub points: Vec<(f64, f64)>,
}

impl Area {
    /// The band between `lo` and `hi` over `x`: points `(x, lo, hi)`.
    pub fn band(series: usize, pts: &[(f64, f64, f64)]) -> Area {
        let mut points: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.2)).collect();
        points.extend(pts.iter().rev().map(|p| (p.0, p.1)));
        Area {
            label: None,
            series,
            points,
        }
    }
}

const W: u32 = 1100;
const H: u32 = 560;

fn palette(i: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(23, 190, 207),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
    ];
    C[i % C.len()]
}

fn bounds(c: &LineChart) -> Option<((f64, f64), (f64, f64))> {
    let lx = |p: (f64, f64)| {
        (
            if c.log_x { p.0.log10() } else { p.0 },
            if c.log_y { p.1.log10() } else { p.1 },
        )
    };
    let pts = c
        .series
        .iter()
        .flat_map(|s| s.1.iter().copied())
        .chain(c.points.iter().map(|p| p.1))
        .chain(c.areas.iter().flat_map(|a| a.points.iter().copied()))
        .map(lx)
        .filter(|(x, y)| x.is_finite() && y.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        return None;
    }
    let pad = |a: f64, b: f64| {
        let d = (b - a).abs().max(1e-9 * a.abs().max(1.0));
        (a - 0.05 * d, b + 0.05 * d)
    };
    let (mut xr, mut yr) = (pad(x0, x1), pad(y0, y1));
    if c.square {
        let (dx, dy) = (xr.1 - xr.0, yr.1 - yr.0);
        let aspect = (W - LEGEND_W) as f64 / H as f64;
        if dx / dy < aspect {
            let m = 0.5 * (xr.0 + xr.1);
            xr = (m - 0.5 * dy * aspect, m + 0.5 * dy * aspect);
        } else {
            let m = 0.5 * (yr.0 + yr.1);
            yr = (m - 0.5 * dx / aspect, m + 0.5 * dx / aspect);
        }
    }
    Some((xr, yr))
}

/// Width of the legend panel right of the plotting area.
const LEGEND_W: u32 = 250;

/// The numbers in `s` (a legend label) rounded to 4 significant digits: identified models and
/// circles read `0.9981 exp(-1.02s)/(2.013s + 1)`, not 12 digits.
pub fn sig4_text(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let b = s.as_bytes();
    let mut i = 0;
    while i < b.len() {
        let starts = b[i].is_ascii_digit()
            && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_'));
        if starts {
            let mut j = i;
            while j < b.len() && (b[j].is_ascii_digit() || b[j] == b'.') {
                j += 1;
            }
            if j < b.len() && (b[j] == b'e' || b[j] == b'E') {
                let mut k = j + 1;
                if k < b.len() && (b[k] == b'-' || b[k] == b'+') {
                    k += 1;
                }
                if k < b.len() && b[k].is_ascii_digit() {
                    while k < b.len() && b[k].is_ascii_digit() {
                        k += 1;
                    }
                    j = k;
                }
            }
            match s[i..j].parse::<f64>() {
                Ok(v) => out.push_str(&super::table::sig4(Some(v))),
                Err(_) => out.push_str(&s[i..j]),
            }
            i = j;
        } else {
            let ch = s[i..].chars().next().unwrap_or(' ');
            out.push(ch);
            i += ch.len_utf8();
        }
    }
    out
}

/// A legend label at 4 significant digits, wrapped to lines that fit the panel (at most 3).
fn fit_label(s: &str) -> String {
    const WIDTH: usize = 28;
    let s = sig4_text(s);
    let mut lines: Vec<String> = vec![String::new()];
    for ch in s.chars() {
        let cur = lines.last_mut().expect("one line");
        cur.push(ch);
        let n = cur.chars().count();
        if n >= WIDTH {
            // break after the last space or operator of the line, else here
            let cut = cur
                .char_indices()
                .filter(|(_, c)| matches!(c, ' ' | '*' | '/' | '+' | ','))
                .map(|(i, c)| i + c.len_utf8())
                .next_back()
                .filter(|i| *i > WIDTH / 2)
                .unwrap_or(cur.len());
            let rest = cur.split_off(cut);
            lines.push(rest);
        }
    }
    if lines.len() > 3 {
        lines.truncate(3);
        lines[2].push_str("...");
    }
    lines.retain(|l| !l.is_empty());
    lines.join("\n")
}

/// The legend entries of a chart: label, colour, kind (0 line, 1 area, 2 cross).
fn legend_entries(c: &LineChart) -> Vec<(String, RGBColor, u8)> {
    let mut v = Vec::new();
    for (i, (name, _)) in c.series.iter().enumerate() {
        v.push((fit_label(name), palette(i), 0));
    }
    for a in &c.areas {
        if let Some(l) = &a.label {
            v.push((fit_label(l), palette(a.series), 1));
        }
    }
    for (name, _) in &c.points {
        v.push((fit_label(name), BLACK, 2));
    }
    v
}

/// Draw the legend in its own panel (never on the data).
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, RGBColor, u8)],
    markers: bool,
) -> Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    let font = ("sans-serif", 14).into_font().color(&BLACK);
    let mut y = 60;
    for (label, col, kind) in entries {
        let col = *col;
        match kind {
            0 => {
                area.draw(&PathElement::new(
                    vec![(6, y), (30, y)],
                    col.stroke_width(2),
                ))
                .map_err(e)?;
                if markers {
                    area.draw(&Circle::new((18, y), 3, col.filled()))
                        .map_err(e)?;
                }
            }
            1 => area
                .draw(&Rectangle::new(
                    [(6, y - 6), (30, y + 6)],
                    col.mix(0.35).filled(),
                ))
                .map_err(e)?,
            _ => area
                .draw(&Cross::new((18, y), 5, col.stroke_width(2)))
                .map_err(e)?,
        }
        for (i, line) in label.lines().enumerate() {
            area.draw(&Text::new(
                line.to_string(),
                (38, y - 8 + 17 * i as i32),
                font.clone(),
            ))
            .map_err(e)?;
        }
        y += 24 + 17 * (label.lines().count() as i32 - 1).max(0);
    }
    Ok(())
}

/// Decade ticks of `[lo, hi]` (log10 units): majors at the decades, minors at 2..9 x decade;
/// where fewer than two decades fall inside, 2 and 5 get labels too.
fn log_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    let (mut major, mut minor) = (Vec::new(), Vec::new());
    let d0 = lo.floor() as i32 - 1;
    let d1 = hi.ceil() as i32 + 1;
    let inside = |x: f64| x >= lo && x <= hi;
    let decades = (d0..=d1).filter(|d| inside(*d as f64)).count();
    for d in d0..=d1 {
        if inside(d as f64) {
            major.push(d as f64);
        }
        for m in 2..=9 {
            let x = d as f64 + (m as f64).log10();
            if inside(x) {
                if decades < 2 && (m == 2 || m == 5) {
                    major.push(x);
                } else {
                    minor.push(x);
                }
            }
        }
    }
    (major, minor)
}

type Chart2d<'a, DB> = ChartContext<
    'a,
    DB,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The grid, tick marks and labels of a logarithmic axis (the chart in log10 units): decades
/// labelled, minor ticks at 2..9 x decade.
fn log_axis<DB: DrawingBackend>(
    chart: &mut Chart2d<DB>,
    plot: &DrawingArea<DB, Shift>,
    along_x: bool,
    (x0, x1, y0, y1): (f64, f64, f64, f64),
) -> Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    let (major, minor) = if along_x {
        log_ticks(x0, x1)
    } else {
        log_ticks(y0, y1)
    };
    let ends = |v: f64| {
        if along_x {
            [(v, y0), (v, y1)]
        } else {
            [(x0, v), (x1, v)]
        }
    };
    let font = ("sans-serif", 14).into_font().color(&BLACK);
    for (vs, grey, len) in [(&minor, 242u8, 4), (&major, 215u8, 8)] {
        for v in vs {
            let [a, b] = ends(*v);
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![a, b],
                    RGBColor(grey, grey, grey).stroke_width(1),
                )))
                .map_err(e)?;
            let (px, py) = chart.backend_coord(&a);
            let tip = if along_x {
                (px, py + len)
            } else {
                (px - len, py)
            };
            plot.draw(&PathElement::new(
                vec![(px, py), tip],
                BLACK.stroke_width(1),
            ))
            .map_err(e)?;
        }
    }
    for v in &major {
        let (px, py) = chart.backend_coord(&ends(*v)[0]);
        let label = super::table::sig4(Some(10f64.powf(*v)));
        let (w, h) = plot.estimate_text_size(&label, &font).map_err(e)?;
        let at = if along_x {
            (px - w as i32 / 2, py + 10)
        } else {
            (px - w as i32 - 11, py - h as i32 / 2)
        };
        plot.draw(&Text::new(label, at, font.clone())).map_err(e)?;
    }
    Ok(())
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, c: &LineChart) -> Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let Some(((x0, x1), (y0, y1))) = bounds(c) else {
        return Ok(());
    };
    let entries = legend_entries(c);
    let (plot, legend) = root.split_horizontally(W - LEGEND_W);
    // tick values within rounding of zero (-1.11e-16) read 0
    let snap = |v: f64, span: f64| if v.abs() < 1e-9 * span { 0.0 } else { v };
    let fmt_x = |v: &f64| super::table::sig4(Some(snap(*v, x1 - x0)));
    let fmt_y = |v: &f64| super::table::sig4(Some(snap(*v, y1 - y0)));
    let mut chart = ChartBuilder::on(&plot)
        .caption(c.title, ("sans-serif", 20))
        .margin(14)
        .x_label_area_size(48)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(e)?;
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(c.x_label)
        .y_desc(c.y_label)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .light_line_style(RGBColor(238, 238, 238))
        .max_light_lines(4)
        .x_label_formatter(&fmt_x)
        .y_label_formatter(&fmt_y);
    if c.log_x {
        mesh.x_labels(0).disable_x_mesh();
    }
    if c.log_y {
        mesh.y_labels(0).disable_y_mesh();
    }
    mesh.draw().map_err(e)?;
    for (on, along_x) in [(c.log_x, true), (c.log_y, false)] {
        if on {
            log_axis(&mut chart, &plot, along_x, (x0, x1, y0, y1))?;
        }
    }
    let t = |(x, y): (f64, f64)| {
        (
            if c.log_x { x.log10() } else { x },
            if c.log_y { y.log10() } else { y },
        )
    };
    for a in &c.areas {
        let col = palette(a.series);
        let pts: Vec<(f64, f64)> = a
            .points
            .iter()
            .map(|p| t(*p))
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
        if pts.len() < 3 {
            continue;
        }
        chart
            .draw_series(std::iter::once(Polygon::new(pts, col.mix(0.2).filled())))
            .map_err(e)?;
    }
    for (i, (_, pts)) in c.series.iter().enumerate() {
        let col = palette(i);
        let clean: Vec<(f64, f64)> = pts
            .iter()
            .map(|p| t(*p))
            .filter(|(x, y)| x.is_finite() && y.is_finite() && *y >= y0 && *y <= y1)
            .collect();
        if c.markers {
            chart
                .draw_series(clean.iter().map(|p| Circle::new(*p, 4, col.filled())))
                .map_err(e)?;
        }
        if !c.points_only {
            chart
                .draw_series(LineSeries::new(clean, col.stroke_width(2)))
                .map_err(e)?;
        }
    }
    for (_, p) in &c.points {
        chart
            .draw_series(std::iter::once(Cross::new(t(*p), 7, BLACK.stroke_width(2))))
            .map_err(e)?;
    }
    draw_legend(&legend, &entries, c.markers)?;
    root.present().map_err(e)?;
    Ok(())
}

/// What a chart file shows.
enum Drawing<'a, 'b> {
    Line(&'a LineChart<'b>),
    Heat(&'a HeatMap<'b>),
    Multiples(&'a Multiples<'b>),
}

impl Drawing<'_, '_> {
    fn size(&self) -> (u32, u32) {
        match self {
            Drawing::Multiples(m) => m.size(),
            _ => (W, H),
        }
    }
}

fn render<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, d: &Drawing) -> Result<(), String> {
    match d {
        Drawing::Line(c) => draw(root, c),
        Drawing::Heat(h) => draw_heat(root, h),
        Drawing::Multiples(m) => draw_multiples(root, m),
    }
}

/// Write `<stem>.svg` and `<stem>.png`.
fn write_both(stem: &Path, d: &Drawing) -> Result<(), String> {
    register();
    let (w, h) = d.size();
    // appended, not `with_extension`: a stem like `load-theta=0.1` has a dot of its own
    let with = |ext: &str| {
        let mut f = stem.as_os_str().to_owned();
        f.push(ext);
        std::path::PathBuf::from(f)
    };
    let svg = with(".svg");
    let mut svg_text = String::new();
    {
        let root = SVGBackend::with_string(&mut svg_text, (w, h)).into_drawing_area();
        render(&root, d)?;
    }
    super::write_atomic(&svg, svg_text.as_bytes()).map_err(|e| e.to_string())?;
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        render(&root, d)?;
    }
    let png_path = with(".png");
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        // fdeflate: the AMIGO batch's report 0.09 s faster than the default level, for files
        // about twice as large (still 0.1-0.25 MB a page of small multiples)
        enc.set_compression(png::Compression::Fast);
        let mut w = enc.write_header().map_err(|e| e.to_string())?;
        w.write_image_data(&buf).map_err(|e| e.to_string())?;
        w.finish().map_err(|e| e.to_string())?;
    }
    super::write_atomic(&png_path, &bytes).map_err(|e| e.to_string())?;
    Ok(())
}

/// Write a line chart as `<stem>.svg` and `<stem>.png`.
pub fn write_line_chart(stem: &Path, c: &LineChart) -> Result<(), String> {
    write_both(stem, &Drawing::Line(c))
}

/// A heat map of a metric over two swept parameters (cells at the grid points, in index space,
/// labelled with the values), with a colour bar; or a map of categories (the best method).
#[derive(Clone, Default)]
pub struct HeatMap<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    /// The grid values of each axis, ascending.
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    /// `z[j][i]` at `(x[i], y[j])`; categories: the index into `categories`.
    pub z: Vec<Vec<Option<f64>>>,
    /// The colour bar's title: the metric and its unit.
    pub unit: &'a str,
    /// Non-empty: a categorical map with a legend instead of a colour bar.
    pub categories: Vec<String>,
    /// The legend label of cells without a value (categorical maps).
    pub missing: &'a str,
}

fn viridis(t: f64) -> RGBColor {
    const A: [(f64, f64, f64); 5] = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let t = t.clamp(0.0, 1.0) * 4.0;
    let i = (t.floor() as usize).min(3);
    let f = t - i as f64;
    let mix = |a: f64, b: f64| (a + (b - a) * f).round() as u8;
    let (p, q) = (A[i], A[i + 1]);
    RGBColor(mix(p.0, q.0), mix(p.1, q.1), mix(p.2, q.2))
}

/// The colour scale of a heat map: `(lo, hi, log)`; logarithmic where positive values span more
/// than a factor of 20.
fn scale(z: &[Vec<Option<f64>>]) -> Option<(f64, f64, bool)> {
    let v: Vec<f64> = z
        .iter()
        .flatten()
        .flatten()
        .copied()
        .filter(|x| x.is_finite())
        .collect();
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !lo.is_finite() {
        return None;
    }
    let log = lo > 0.0 && hi / lo > 20.0;
    Some((
        lo,
        if hi > lo {
            hi
        } else {
            lo + 1e-12_f64.max(lo.abs() * 1e-9)
        },
        log,
    ))
}

fn unit_pos(x: f64, (lo, hi, log): (f64, f64, bool)) -> f64 {
    if log {
        (x / lo).ln() / (hi / lo).ln()
    } else {
        (x - lo) / (hi - lo)
    }
}

fn draw_heat<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, h: &HeatMap) -> Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let (nx, ny) = (h.x.len(), h.y.len());
    if nx == 0 || ny == 0 {
        return Ok(());
    }
    let (plot, side) = root.split_horizontally(W - LEGEND_W);
    let mut chart = ChartBuilder::on(&plot)
        .caption(h.title, ("sans-serif", 20))
        .margin(14)
        .x_label_area_size(48)
        .y_label_area_size(70)
        .build_cartesian_2d(-0.5..nx as f64 - 0.5, -0.5..ny as f64 - 0.5)
        .map_err(e)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(0)
        .y_labels(0)
        .x_desc(h.x_label)
        .y_desc(h.y_label)
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(e)?;
    let sc = if h.categories.is_empty() {
        scale(&h.z)
    } else {
        None
    };
    let colour = |v: Option<f64>| -> RGBColor {
        match (v, sc) {
            (Some(v), Some(s)) if v.is_finite() => viridis(unit_pos(v, s)),
            (Some(v), None) if !h.categories.is_empty() => palette(v as usize),
            _ => RGBColor(215, 215, 215),
        }
    };
    let font: TextStyle = ("sans-serif", 13).into();
    let annotate = nx * ny <= 64 && h.categories.is_empty();
    for (j, row) in h.z.iter().enumerate().take(ny) {
        for (i, v) in row.iter().enumerate().take(nx) {
            let (x, y) = (i as f64, j as f64);
            let col = colour(*v);
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)],
                    col.filled(),
                )))
                .map_err(e)?;
            if annotate {
                if let Some(v) = v {
                    let text = super::table::sig4(Some(*v));
                    let light =
                        (col.0 as f64 * 0.3 + col.1 as f64 * 0.59 + col.2 as f64 * 0.11) < 140.0;
                    let (px, py) = chart.backend_coord(&(x, y));
                    let (tw, th) = plot.estimate_text_size(&text, &font).map_err(e)?;
                    let c = if light { WHITE } else { BLACK };
                    plot.draw(&Text::new(
                        text,
                        (px - tw as i32 / 2, py - th as i32 / 2),
                        font.clone().color(&c),
                    ))
                    .map_err(e)?;
                }
            }
        }
    }
    // tick labels at the cells (every k-th where crowded)
    let lab: TextStyle = ("sans-serif", 14).into();
    let every = |n: usize| n.div_ceil(10).max(1);
    for i in (0..nx).step_by(every(nx)) {
        let (px, py) = chart.backend_coord(&(i as f64, -0.5));
        let t = super::table::sig4(Some(h.x[i]));
        let (tw, _) = plot.estimate_text_size(&t, &lab).map_err(e)?;
        plot.draw(&Text::new(t, (px - tw as i32 / 2, py + 8), lab.clone()))
            .map_err(e)?;
    }
    for j in (0..ny).step_by(every(ny)) {
        let (px, py) = chart.backend_coord(&(-0.5, j as f64));
        let t = super::table::sig4(Some(h.y[j]));
        let (tw, th) = plot.estimate_text_size(&t, &lab).map_err(e)?;
        plot.draw(&Text::new(
            t,
            (px - tw as i32 - 8, py - th as i32 / 2),
            lab.clone(),
        ))
        .map_err(e)?;
    }
    if h.categories.is_empty() {
        if let Some(s) = sc {
            colour_bar(&side, h.unit, s)?;
        }
    } else {
        let mut entries: Vec<(String, RGBColor, u8)> = h
            .categories
            .iter()
            .enumerate()
            .map(|(k, c)| (fit_label(c), palette(k), 1))
            .collect();
        if h.z.iter().flatten().any(|v| v.is_none()) {
            entries.push((fit_label(h.missing), RGBColor(215, 215, 215), 1));
        }
        let solid: Vec<(String, RGBColor, u8)> = entries;
        for (k, (label, col, _)) in solid.iter().enumerate() {
            let y = 60 + 24 * k as i32;
            side.draw(&Rectangle::new([(6, y - 7), (30, y + 7)], col.filled()))
                .map_err(e)?;
            side.draw(&Text::new(label.clone(), (38, y - 8), lab.clone()))
                .map_err(e)?;
        }
    }
    root.present().map_err(e)?;
    Ok(())
}

/// A vertical colour bar with 5 labelled ticks (values at 4 significant digits) and its title.
fn colour_bar<DB: DrawingBackend>(
    side: &DrawingArea<DB, Shift>,
    title: &str,
    s: (f64, f64, bool),
) -> Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    let (top, bottom) = (70i32, H as i32 - 70);
    let steps = 120;
    for k in 0..steps {
        let y0 = bottom - (bottom - top) * k / steps;
        let y1 = bottom - (bottom - top) * (k + 1) / steps;
        let col = viridis((k as f64 + 0.5) / steps as f64);
        side.draw(&Rectangle::new([(20, y1), (46, y0)], col.filled()))
            .map_err(e)?;
    }
    side.draw(&Rectangle::new(
        [(20, top), (46, bottom)],
        BLACK.stroke_width(1),
    ))
    .map_err(e)?;
    let font = ("sans-serif", 14).into_font();
    side.draw(&Text::new(fit_label(title), (10, top - 34), font.clone()))
        .map_err(e)?;
    let (lo, hi, log) = s;
    for k in 0..=4 {
        let t = k as f64 / 4.0;
        let v = if log {
            lo * (hi / lo).powf(t)
        } else {
            lo + (hi - lo) * t
        };
        let y = bottom - ((bottom - top) as f64 * t).round() as i32;
        side.draw(&PathElement::new(
            vec![(46, y), (52, y)],
            BLACK.stroke_width(1),
        ))
        .map_err(e)?;
        side.draw(&Text::new(
            super::table::sig4(Some(v)),
            (56, y - 8),
            font.clone(),
        ))
        .map_err(e)?;
    }
    if log {
        side.draw(&Text::new("(log scale)", (10, bottom + 14), font))
            .map_err(e)?;
    }
    Ok(())
}

/// Write a heat map as `<stem>.svg` and `<stem>.png`.
pub fn write_heat_map(stem: &Path, h: &HeatMap) -> Result<(), String> {
    write_both(stem, &Drawing::Heat(h))
}

/// A panel of [`Multiples`]: its title and the points of each series (by label index).
pub type Panel = (String, Vec<(usize, Vec<(f64, f64)>)>);

/// Small multiples: one small panel per case (its title the case id), the same series labels in
/// every panel and one legend above them.
#[derive(Default)]
pub struct Multiples<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    /// The series labels (colours by index).
    pub labels: Vec<String>,
    /// Per panel: its title and, per label index, the points.
    pub panels: Vec<Panel>,
}

const PANEL_H: u32 = 200;
const MULTI_HEAD: u32 = 76;

impl Multiples<'_> {
    fn cols(&self) -> usize {
        (self.panels.len() as f64).sqrt().ceil().clamp(1.0, 6.0) as usize
    }
    fn size(&self) -> (u32, u32) {
        let rows = self.panels.len().div_ceil(self.cols()).max(1) as u32;
        (W, MULTI_HEAD + PANEL_H * rows)
    }
}

fn draw_multiples<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    m: &Multiples,
) -> Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let (head, body) = root.split_vertically(MULTI_HEAD);
    let font: TextStyle = ("sans-serif", 14).into();
    let title = format!("{} ({} against {})", m.title, m.y_label, m.x_label);
    head.draw(&Text::new(title, (14, 8), ("sans-serif", 20).into_font()))
        .map_err(e)?;
    let mut x = 14;
    for (k, l) in m.labels.iter().enumerate() {
        let col = palette(k);
        head.draw(&PathElement::new(
            vec![(x, 52), (x + 24, 52)],
            col.stroke_width(2),
        ))
        .map_err(e)?;
        let l = fit_label(l);
        head.draw(&Text::new(l.clone(), (x + 30, 44), font.clone()))
            .map_err(e)?;
        let (tw, _) = head.estimate_text_size(&l, &font).map_err(e)?;
        x += 30 + tw as i32 + 24;
    }
    let cols = m.cols();
    let rows = m.panels.len().div_ceil(cols).max(1);
    let areas = body.split_evenly((rows, cols));
    let fmt = |v: &f64| super::table::sig4(Some(*v));
    for (area, (title, series)) in areas.iter().zip(&m.panels) {
        let pts = series.iter().flat_map(|s| s.1.iter().copied());
        let (mut x0, mut x1, mut y0, mut y1) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for (a, b) in pts.filter(|(a, b)| a.is_finite() && b.is_finite()) {
            (x0, x1, y0, y1) = (x0.min(a), x1.max(a), y0.min(b), y1.max(b));
        }
        let dy = (y1 - y0).max(1e-9);
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 13))
            .margin(6)
            .x_label_area_size(22)
            .y_label_area_size(42)
            .build_cartesian_2d(x0..x1.max(x0 + 1e-9), (y0 - 0.05 * dy)..(y1 + 0.05 * dy))
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_labels(4)
            .y_labels(4)
            .label_style(("sans-serif", 11))
            .light_line_style(RGBColor(240, 240, 240))
            .max_light_lines(1)
            .x_label_formatter(&fmt)
            .y_label_formatter(&fmt)
            .draw()
            .map_err(e)?;
        for (k, pts) in series {
            let col = palette(*k);
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), col.stroke_width(1)))
                .map_err(e)?;
        }
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Write small multiples as `<stem>.svg` and `<stem>.png`.
pub fn write_multiples(stem: &Path, m: &Multiples) -> Result<(), String> {
    write_both(stem, &Drawing::Multiples(m))
}
