//! Figures for papers: a small declarative description ([`Figure`] of stacked [`Panel`]s of
//! [`Series`]) rendered with `plotters` to both PNG and SVG. This crate computes nothing
//! about the physics; callers hand it finished numbers.
//!
//! The machine has no system fonts, so DejaVu Sans (Bitstream Vera licence, shipped in
//! `assets/fonts/`) is compiled in and registered as `sans-serif`.

use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::{Path, PathBuf};
use std::sync::Once;

static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // The bundled font is a valid TrueType file; a failure here would show up as a
        // rendering error below, not as a panic.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// How a series is drawn.
#[derive(Clone, Debug, PartialEq)]
pub enum Mark {
    /// A solid line.
    Line,
    /// A dashed line.
    Dashed,
    /// Filled circles.
    Points,
    /// Circles with vertical error bars (one half-length per point).
    ErrorBars(Vec<f64>),
}

/// One data series.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend label (empty: no legend entry).
    pub label: String,
    /// Points (x, y); non-finite points are skipped.
    pub points: Vec<(f64, f64)>,
    /// Drawing style.
    pub mark: Mark,
    /// Palette index (0 blue, 1 red, 2 green, 3 orange, 4 purple, 5 grey, 6 black).
    pub color: usize,
}

impl Series {
    /// A line series.
    pub fn line(label: &str, points: Vec<(f64, f64)>, color: usize) -> Self {
        Series {
            label: label.to_string(),
            points,
            mark: Mark::Line,
            color,
        }
    }

    /// A point series.
    pub fn points(label: &str, points: Vec<(f64, f64)>, color: usize) -> Self {
        Series {
            label: label.to_string(),
            points,
            mark: Mark::Points,
            color,
        }
    }
}

/// A horizontal or vertical reference line.
#[derive(Clone, Debug, PartialEq)]
pub struct Reference {
    /// Position on its axis.
    pub value: f64,
    /// Legend label.
    pub label: String,
}

/// One panel (a set of axes).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Panel {
    /// x-axis label, with unit.
    pub x_label: String,
    /// y-axis label, with unit.
    pub y_label: String,
    /// Data.
    pub series: Vec<Series>,
    /// Horizontal dash-dotted reference lines.
    pub hlines: Vec<Reference>,
    /// Vertical dash-dotted reference lines.
    pub vlines: Vec<Reference>,
    /// Fixed x range (default: data).
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range (default: data, padded).
    pub y_range: Option<(f64, f64)>,
    /// Logarithmic x axis (data must be > 0).
    pub log_x: bool,
    /// Logarithmic y axis (data must be > 0).
    pub log_y: bool,
}

/// A figure: panels stacked vertically, sharing the width.
#[derive(Clone, Debug, PartialEq)]
pub struct Figure {
    /// Title above the first panel.
    pub title: String,
    /// Panels, top to bottom.
    pub panels: Vec<Panel>,
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
}

impl Figure {
    /// A figure of the given panels, 1000 px wide, 380 px per panel.
    pub fn new(title: &str, panels: Vec<Panel>) -> Self {
        let h = 120 + 340 * panels.len() as u32;
        Figure {
            title: title.to_string(),
            panels,
            width: 1000,
            height: h,
        }
    }
}

/// A failure to write a figure.
#[derive(Debug)]
pub struct PlotError(pub String);

impl std::fmt::Display for PlotError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "cannot draw figure: {}", self.0)
    }
}

impl std::error::Error for PlotError {}

const PALETTE: [RGBColor; 7] = [
    RGBColor(31, 90, 180),
    RGBColor(200, 40, 40),
    RGBColor(40, 150, 60),
    RGBColor(230, 130, 20),
    RGBColor(120, 60, 170),
    RGBColor(120, 120, 120),
    RGBColor(0, 0, 0),
];

fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// Write `fig` as `dir/stem.png` and `dir/stem.svg`; returns both paths.
pub fn save(fig: &Figure, dir: &Path, stem: &str) -> Result<Vec<PathBuf>, PlotError> {
    register_font();
    std::fs::create_dir_all(dir).map_err(|e| PlotError(format!("{}: {e}", dir.display())))?;
    let png = dir.join(format!("{stem}.png"));
    let svg = dir.join(format!("{stem}.svg"));
    {
        let root = BitMapBackend::new(&png, (fig.width, fig.height)).into_drawing_area();
        draw(&root, fig)?;
        root.present()
            .map_err(|e| PlotError(format!("{}: {e}", png.display())))?;
    }
    {
        let root = SVGBackend::new(&svg, (fig.width, fig.height)).into_drawing_area();
        draw(&root, fig)?;
        root.present()
            .map_err(|e| PlotError(format!("{}: {e}", svg.display())))?;
    }
    Ok(vec![png, svg])
}

/// Reduce a long series to at most ~`max` points keeping each bucket's extremes.
pub fn decimate(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    if points.len() <= max || max < 4 {
        return points.to_vec();
    }
    let buckets = max / 2;
    let per = points.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets + 2);
    for chunk in points.chunks(per) {
        let (mut lo, mut hi) = (chunk[0], chunk[0]);
        let (mut ilo, mut ihi) = (0, 0);
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < lo.1 {
                lo = *p;
                ilo = i;
            }
            if p.1 > hi.1 {
                hi = *p;
                ihi = i;
            }
        }
        if ilo <= ihi {
            out.push(lo);
            out.push(hi);
        } else {
            out.push(hi);
            out.push(lo);
        }
    }
    out
}

fn data_range(values: impl Iterator<Item = f64>, pad: bool) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo <= f64::EPSILON * hi.abs().max(1e-300) {
        let d = if lo == 0.0 { 1.0 } else { 0.05 * lo.abs() };
        return (lo - d, hi + d);
    }
    if pad {
        let d = 0.06 * (hi - lo);
        (lo - d, hi + d)
    } else {
        (lo, hi)
    }
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, fig: &Figure) -> Result<(), PlotError>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| PlotError(e.to_string());
    root.fill(&WHITE).map_err(err)?;
    let (title_area, body) = root.split_vertically(50);
    title_area
        .titled(&fig.title, ("sans-serif", 22).into_font())
        .map_err(err)?;
    let areas = body.split_evenly((fig.panels.len().max(1), 1));
    for (panel, area) in fig.panels.iter().zip(areas.iter()) {
        draw_panel(area, panel)?;
    }
    Ok(())
}

type Prepared = Vec<(Series, Vec<(f64, f64)>, Vec<f64>)>;

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &Panel) -> Result<(), PlotError>
where
    DB::ErrorType: 'static,
{
    let series: Prepared = p
        .series
        .iter()
        .map(|s| {
            let errs = match &s.mark {
                Mark::ErrorBars(e) => e.clone(),
                _ => Vec::new(),
            };
            let pts: Vec<(f64, f64, f64)> = s
                .points
                .iter()
                .enumerate()
                .map(|(i, &(x, y))| (x, y, errs.get(i).copied().unwrap_or(0.0)))
                .filter(|(x, y, _)| {
                    x.is_finite()
                        && y.is_finite()
                        && (!p.log_x || *x > 0.0)
                        && (!p.log_y || *y > 0.0)
                })
                .collect();
            let xy: Vec<(f64, f64)> = pts.iter().map(|&(x, y, _)| (x, y)).collect();
            let e: Vec<f64> = pts.iter().map(|t| t.2).collect();
            let xy = if matches!(s.mark, Mark::Line | Mark::Dashed) {
                decimate(&xy, 6000)
            } else {
                xy
            };
            (s.clone(), xy, e)
        })
        .collect();
    let xr = match p.x_range {
        Some(r) => r,
        None => range_of(
            series
                .iter()
                .flat_map(|s| s.1.iter().map(|q| q.0))
                .chain(p.vlines.iter().map(|r| r.value)),
            false,
            p.log_x,
        ),
    };
    let yr = match p.y_range {
        Some(r) => r,
        None => {
            let mut vals: Vec<f64> = Vec::new();
            for (s, xy, e) in &series {
                for (i, q) in xy.iter().enumerate() {
                    vals.push(q.1);
                    if let (Mark::ErrorBars(_), Some(d)) = (&s.mark, e.get(i)) {
                        vals.push(q.1 + d);
                        if !p.log_y {
                            vals.push(q.1 - d);
                        }
                    }
                }
            }
            vals.extend(p.hlines.iter().map(|r| r.value));
            range_of(vals.into_iter(), true, p.log_y)
        }
    };
    let log_axis = |r: (f64, f64)| {
        let (bold, light) = log_ticks(r);
        (r.0..r.1)
            .log_scale()
            .with_key_points(bold)
            .with_light_points(light)
    };
    let (lx, ly) = (|| log_axis(xr), || log_axis(yr));
    match (p.log_x, p.log_y) {
        (false, false) => render(area, p, &series, xr.0..xr.1, yr.0..yr.1, xr, yr),
        (true, false) => render(area, p, &series, lx(), yr.0..yr.1, xr, yr),
        (false, true) => render(area, p, &series, xr.0..xr.1, ly(), xr, yr),
        (true, true) => render(area, p, &series, lx(), ly(), xr, yr),
    }
}

/// Ticks of a logarithmic axis over `r` (> 0): labelled at 1, 2 and 5 per decade (only at
/// the powers of ten beyond three decades), light grid lines at 1…9 per decade.
fn log_ticks(r: (f64, f64)) -> (Vec<f64>, Vec<f64>) {
    let (lo, hi) = (r.0.min(r.1), r.0.max(r.1));
    if !(lo > 0.0 && hi.is_finite()) {
        return (Vec::new(), Vec::new());
    }
    let (k0, k1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let wide = k1 - k0 > 3;
    let (mut bold, mut light) = (Vec::new(), Vec::new());
    for k in k0..=k1 {
        let decade = 10f64.powi(k);
        for m in 1..10 {
            // m · 10^k, written so that 0.001 is the same number as the literal.
            let v = if k < 0 {
                m as f64 / 10f64.powi(-k)
            } else {
                m as f64 * decade
            };
            if v < lo * (1.0 - 1e-12) || v > hi * (1.0 + 1e-12) {
                continue;
            }
            light.push(v);
            if m == 1 || (!wide && (m == 2 || m == 5)) {
                bold.push(v);
            }
        }
    }
    (bold, light)
}

/// Data range, padded on linear axes; on log axes positive values only, padded by a factor.
fn range_of(values: impl Iterator<Item = f64>, pad: bool, log: bool) -> (f64, f64) {
    if log {
        let (lo, hi) = data_range(values.filter(|v| *v > 0.0).map(f64::log10), pad);
        (10f64.powf(lo), 10f64.powf(hi))
    } else {
        data_range(values, pad)
    }
}

/// Log-axis tick: only 1, 2 and 5 × 10ⁿ are labelled (the others keep their grid line), in
/// the shortest form (`0.002`, `5e-5`).
fn log_tick_label(v: f64) -> String {
    if !(v > 0.0 && v.is_finite()) {
        return String::new();
    }
    let e = v.log10().floor();
    let m = v / 10f64.powf(e);
    let m_round = m.round();
    if (m - m_round).abs() > 1e-6 * m || ![1.0, 2.0, 5.0].contains(&m_round) {
        // Also catches a mantissa of 10 from rounding just below a decade.
        if (m - 10.0).abs() > 1e-6 {
            return String::new();
        }
    }
    let v = if (m - 10.0).abs() <= 1e-6 {
        10f64.powf(e + 1.0)
    } else {
        m_round * 10f64.powf(e)
    };
    if (1e-3..1e5).contains(&v) {
        let s = format!("{v:.6}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        let e = v.log10().floor();
        format!("{}e{}", (v / 10f64.powf(e)).round(), e as i32)
    }
}

fn tick_label(v: f64, span: f64) -> String {
    if v.abs() < 1e-9 * span {
        return "0".into();
    }
    let a = v.abs();
    if (1e-3..1e5).contains(&a) {
        let s = format!("{v:.5}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    } else {
        format!("{v:.3e}")
    }
}

/// The legend's corner: the one whose region (the outer 40 % of the width and 35 % of the
/// height) holds the fewest data points, lines sampled between their points too; ties go
/// to upper right, upper left, lower right, lower left, in that order.
fn legend_corner(
    series: &Prepared,
    xr: (f64, f64),
    yr: (f64, f64),
    log_x: bool,
    log_y: bool,
) -> Corner {
    let frac = |v: f64, r: (f64, f64), log: bool| {
        let t = |v: f64| {
            if log {
                v.max(f64::MIN_POSITIVE).log10()
            } else {
                v
            }
        };
        let (lo, hi) = (t(r.0), t(r.1));
        if hi > lo {
            (t(v) - lo) / (hi - lo)
        } else {
            0.5
        }
    };
    // [upper right, upper left, lower right, lower left]
    let mut counts = [0usize; 4];
    let mut add = |x: f64, y: f64| {
        let (fx, fy) = (frac(x, xr, log_x), frac(y, yr, log_y));
        let (right, left) = (fx > 0.6, fx < 0.4);
        let (upper, lower) = (fy > 0.65, fy < 0.35);
        for (k, inside) in [upper && right, upper && left, lower && right, lower && left]
            .into_iter()
            .enumerate()
        {
            counts[k] += usize::from(inside);
        }
    };
    for (s, xy, _) in series {
        let line = matches!(s.mark, Mark::Line | Mark::Dashed);
        for (i, &(x, y)) in xy.iter().enumerate() {
            add(x, y);
            if line && xy.len() < 200 {
                if let Some(&(x1, y1)) = xy.get(i + 1) {
                    for k in 1..8 {
                        let a = k as f64 / 8.0;
                        add(x + a * (x1 - x), y + a * (y1 - y));
                    }
                }
            }
        }
    }
    let best = (0..4).min_by_key(|&k| counts[k]).unwrap_or(0);
    [
        Corner::UpperRight,
        Corner::UpperLeft,
        Corner::LowerRight,
        Corner::LowerLeft,
    ][best]
}

/// A corner of a panel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Corner {
    UpperRight,
    UpperLeft,
    LowerRight,
    LowerLeft,
}

impl Corner {
    fn position(self) -> SeriesLabelPosition {
        match self {
            Corner::UpperRight => SeriesLabelPosition::UpperRight,
            Corner::UpperLeft => SeriesLabelPosition::UpperLeft,
            Corner::LowerRight => SeriesLabelPosition::LowerRight,
            Corner::LowerLeft => SeriesLabelPosition::LowerLeft,
        }
    }
}

fn render<DB, XS, YS>(
    area: &DrawingArea<DB, Shift>,
    p: &Panel,
    series: &Prepared,
    xs: XS,
    ys: YS,
    xr: (f64, f64),
    yr: (f64, f64),
) -> Result<(), PlotError>
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
    XS: AsRangedCoord<Value = f64>,
    YS: AsRangedCoord<Value = f64>,
    XS::CoordDescType: ValueFormatter<f64>,
    YS::CoordDescType: ValueFormatter<f64>,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| PlotError(e.to_string());
    let mut chart = ChartBuilder::on(area)
        .margin(12)
        .x_label_area_size(48)
        .y_label_area_size(96)
        .build_cartesian_2d(xs, ys)
        .map_err(err)?;
    let (sx, sy) = ((xr.1 - xr.0).abs(), (yr.1 - yr.0).abs());
    let (lx, ly) = (p.log_x, p.log_y);
    let fx = move |v: &f64| {
        if lx {
            log_tick_label(*v)
        } else {
            tick_label(*v, sx)
        }
    };
    let fy = move |v: &f64| {
        if ly {
            log_tick_label(*v)
        } else {
            tick_label(*v, sy)
        }
    };
    chart
        .configure_mesh()
        .x_desc(&p.x_label)
        .y_desc(&p.y_label)
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(err)?;
    let mut legend = false;
    for (s, xy, e) in series {
        let c = color(s.color);
        let anno = match &s.mark {
            Mark::Line => chart
                .draw_series(LineSeries::new(xy.iter().copied(), c.stroke_width(2)))
                .map_err(err)?,
            Mark::Dashed => chart
                .draw_series(DashedLineSeries::new(
                    xy.iter().copied(),
                    8,
                    5,
                    c.stroke_width(2),
                ))
                .map_err(err)?,
            Mark::Points => chart
                .draw_series(xy.iter().map(|&q| Circle::new(q, 3, c.filled())))
                .map_err(err)?,
            Mark::ErrorBars(_) => {
                let log_y = p.log_y;
                chart
                    .draw_series(xy.iter().zip(e.iter()).filter(|(_, d)| **d > 0.0).map(
                        |(&(x, y), &d)| {
                            let lo = if log_y { (y - d).max(y * 1e-3) } else { y - d };
                            PathElement::new(vec![(x, lo), (x, y + d)], c.stroke_width(1))
                        },
                    ))
                    .map_err(err)?;
                chart
                    .draw_series(xy.iter().map(|&q| Circle::new(q, 3, c.filled())))
                    .map_err(err)?
            }
        };
        if !s.label.is_empty() {
            legend = true;
            // The legend's sample: a dashed series gets two dashes (the solid sample has a
            // second, empty path so that both have the same type).
            let dashed = matches!(s.mark, Mark::Dashed);
            anno.label(s.label.clone()).legend(move |(x, y)| {
                let style = c.stroke_width(3);
                if dashed {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (8, 0)], style)
                        + PathElement::new(vec![(12, 0), (20, 0)], style)
                } else {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (20, 0)], style)
                        + PathElement::new(vec![(0, 0), (0, 0)], style)
                }
            });
        }
    }
    for (i, r) in p.hlines.iter().enumerate() {
        let c = color(6 - (i % 2));
        let a = chart
            .draw_series(DashedLineSeries::new(
                vec![(xr.0, r.value), (xr.1, r.value)],
                10,
                4,
                c.stroke_width(1),
            ))
            .map_err(err)?;
        if !r.label.is_empty() {
            legend = true;
            a.label(r.label.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(1))
            });
        }
    }
    for (i, r) in p.vlines.iter().enumerate() {
        let c = color(6 - (i % 2));
        let a = chart
            .draw_series(DashedLineSeries::new(
                vec![(r.value, yr.0), (r.value, yr.1)],
                10,
                4,
                c.stroke_width(1),
            ))
            .map_err(err)?;
        if !r.label.is_empty() {
            legend = true;
            a.label(r.label.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(1))
            });
        }
    }
    if legend {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .position(legend_corner(series, xr, yr, p.log_x, p.log_y).position())
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_png_and_svg() {
        let dir = std::env::temp_dir().join(format!("echolock-plot-{}", std::process::id()));
        let pts: Vec<(f64, f64)> = (0..500)
            .map(|i| (i as f64 * 0.01, (i as f64 * 0.05).sin()))
            .collect();
        let fig = Figure::new(
            "test",
            vec![
                Panel {
                    x_label: "t (s)".into(),
                    y_label: "I (A)".into(),
                    series: vec![Series::line("sin", pts.clone(), 0)],
                    hlines: vec![Reference {
                        value: 0.5,
                        label: "half".into(),
                    }],
                    ..Default::default()
                },
                Panel {
                    x_label: "f (Hz)".into(),
                    y_label: "gain".into(),
                    series: vec![Series {
                        label: "data".into(),
                        points: vec![(1.0, 10.0), (10.0, 5.0), (100.0, 0.5)],
                        mark: Mark::ErrorBars(vec![0.5, 0.2, 0.1]),
                        color: 1,
                    }],
                    log_x: true,
                    log_y: true,
                    ..Default::default()
                },
            ],
        );
        let paths = save(&fig, &dir, "fig").unwrap();
        for p in paths {
            let len = std::fs::metadata(&p).unwrap().len();
            assert!(len > 1000, "{}: {len} bytes", p.display());
        }
        let svg = std::fs::read_to_string(dir.join("fig.svg")).unwrap();
        assert!(svg.contains("t (s)") && svg.contains("half"));
        if std::env::var_os("ECHOLOCK_KEEP_TEST_FIGURES").is_none() {
            std::fs::remove_dir_all(&dir).unwrap();
        } else {
            eprintln!("kept {}", dir.display());
        }
    }

    #[test]
    fn decimation_keeps_extremes() {
        let pts: Vec<(f64, f64)> = (0..100_000)
            .map(|i| (i as f64, if i == 31_337 { 9.0 } else { 0.0 }))
            .collect();
        let d = decimate(&pts, 1000);
        assert!(d.len() <= 1002);
        assert!(d.iter().any(|p| p.1 == 9.0));
    }

    #[test]
    fn the_legend_avoids_the_data() {
        let line = |xy: Vec<(f64, f64)>| (Series::line("s", vec![], 0), xy, vec![]);
        // A curve that rises and stays high: the upper corners are full after the rise,
        // the lower right is empty.
        let rise: Vec<(f64, f64)> = (0..100)
            .map(|i| (i as f64, if i < 5 { i as f64 / 5.0 } else { 1.0 }))
            .collect();
        let p = legend_corner(&vec![line(rise)], (0.0, 100.0), (0.0, 1.05), false, false);
        assert_eq!(p, Corner::LowerRight);
        // Data low everywhere: upper right (the first choice).
        let low: Vec<(f64, f64)> = (0..100).map(|i| (i as f64, 0.1)).collect();
        let p = legend_corner(&vec![line(low)], (0.0, 100.0), (0.0, 1.0), false, false);
        assert_eq!(p, Corner::UpperRight);
    }

    #[test]
    fn log_ticks_per_decade() {
        let (bold, light) = log_ticks((3e-4, 0.012));
        assert_eq!(bold, vec![5e-4, 0.001, 0.002, 0.005, 0.01]);
        assert_eq!(light.len(), 7 + 9 + 1);
        let (bold, _) = log_ticks((1.0, 1e6));
        assert_eq!(bold, vec![1.0, 10.0, 100.0, 1e3, 1e4, 1e5, 1e6]);
        assert_eq!(log_ticks((0.0, 1.0)), (vec![], vec![]));
    }
}
