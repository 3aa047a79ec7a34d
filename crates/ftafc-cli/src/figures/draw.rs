//! Drawing a figure: panels stacked over a common time axis, each with its legend in a column
//! to the right of the data (so it never covers a curve), tick labels from [`axis::tick`],
//! curves clipped honestly at the axis ([`axis::clip`]: a curve that leaves the axis stops at
//! the edge, with a marker where it leaves and the extreme it reaches written beside it).
//!
//! Everything is drawn once, as SVG (plotters), with an embedded font (DejaVu Sans); the PNG is
//! that SVG rendered at twice the size by resvg, so both formats show the same figure and
//! neither depends on the machine's fonts.

use super::axis::{self, Excursion};
use anyhow::{Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

pub const FONT: &str = "sans-serif";
/// Width of a figure (SVG pixels; the PNG has twice as many).
pub const WIDTH: u32 = 1100;
/// Width of the legend column at the right of each panel.
pub const LEGEND_W: u32 = 270;
const PANEL_HEIGHT: u32 = 330;
const TITLE_H: u32 = 40;
/// Scale of the PNG relative to the SVG.
pub const PNG_SCALE: f32 = 2.0;

pub const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
/// Colour of bounds (funnel, constraints, limits) and of `T0`.
pub const BOUND: RGBColor = RGBColor(90, 90, 90);
/// Colour of the stop marker and of off-scale notes.
pub const STOP: RGBColor = RGBColor(200, 30, 30);

/// How a curve is drawn (and its legend swatch with it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Style {
    Solid,
    /// Bounds: the funnel, the constraints, the actuator's limits.
    Dashed,
    /// The time `T0`, so that its swatch differs from every bound's.
    Dotted,
}

/// One curve.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend text; an empty label has no legend entry.
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub color: RGBColor,
    pub style: Style,
    /// A bound (funnel, constraint, limit): it widens the axis only when it is near the data,
    /// and is never reported as off scale.
    pub bound: bool,
    /// Context for the other curves (the controller's command beside the applied input): it
    /// fits the axis only while it stays within [`CONTEXT_RANGE`] times the others' extent,
    /// else it is clipped at the axis and reported off scale, so that a command of 1e9 does not
    /// flatten the applied input of a few units.
    pub context: bool,
}

/// How far beyond the other curves' extent a context curve may widen the axis.
pub const CONTEXT_RANGE: f64 = 4.0;

/// One panel (subplot) of a figure.
#[derive(Clone, Debug)]
pub struct Panel {
    pub y_label: String,
    pub series: Vec<Series>,
    pub log_y: bool,
    /// Legend entries that name a style rather than a curve (in a comparison: "dashed: ±mu").
    pub keys: Vec<(String, Style)>,
    /// A remark drawn under the legend (what the output rows do not show).
    pub note: Option<String>,
    /// Whether early spikes may be left off the axis ([`axis::limits`]); not for a quantity
    /// whose whole course is the point (the tracking error in its funnel, the states).
    pub robust: bool,
}

/// A vertical line across every panel (`T0`, where a run stopped).
#[derive(Clone, Debug)]
pub struct Marker {
    pub t: f64,
    pub label: String,
    pub color: RGBColor,
    pub style: Style,
}

/// A figure: panels stacked vertically over a common time axis `[0, t_end]`.
#[derive(Clone, Debug)]
pub struct Figure {
    pub title: String,
    pub panels: Vec<Panel>,
    pub t_end: f64,
    pub markers: Vec<Marker>,
}

/// A legend entry: its swatch and text.
#[derive(Clone, Debug, PartialEq)]
pub struct LegendEntry {
    pub label: String,
    pub color: RGBColor,
    pub style: Style,
}

impl Panel {
    /// The legend of the panel, in order: each labelled curve with its own colour and style,
    /// the style keys, then the figure's markers.
    /// The legend for an axis `[lo, hi]` over `[0, t_end]`: a bound that lies beyond the axis
    /// and a marker after the end say so.
    fn legend(&self, markers: &[Marker], lo: f64, hi: f64, t_end: f64) -> Vec<LegendEntry> {
        let mut v: Vec<LegendEntry> = self
            .series
            .iter()
            .filter(|s| !s.label.is_empty())
            .map(|s| {
                let outside = s.bound
                    && !s.points.is_empty()
                    && s.points.iter().all(|p| !(p.1 >= lo && p.1 <= hi));
                let mirrored = s.bound
                    && self.series.iter().any(|o| {
                        o.bound
                            && o.label.is_empty()
                            && o.points.iter().any(|p| p.1 >= lo && p.1 <= hi)
                    });
                LegendEntry {
                    label: if outside && !mirrored {
                        format!("{} (beyond the axis)", s.label)
                    } else {
                        s.label.clone()
                    },
                    color: s.color,
                    style: s.style,
                }
            })
            .collect();
        v.extend(self.keys.iter().map(|(l, s)| LegendEntry {
            label: l.clone(),
            color: BOUND,
            style: *s,
        }));
        v.extend(markers.iter().map(|m| LegendEntry {
            label: if m.t > t_end {
                format!("{} (after the end)", m.label)
            } else {
                m.label.clone()
            },
            color: m.color,
            style: m.style,
        }));
        v
    }
}

/// Something drawn into an SVG of a given size.
pub trait Drawable {
    fn size(&self) -> (u32, u32);
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static;
}

impl Drawable for Figure {
    fn size(&self) -> (u32, u32) {
        (
            WIDTH,
            PANEL_HEIGHT * self.panels.len().max(1) as u32 + TITLE_H,
        )
    }
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        draw(root, self)
    }
}

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is compiled in (plotters measures text with it); registering it cannot fail
        // at run time unless the bytes are not a font, which a test would catch.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    });
}

/// The figure as SVG text.
pub fn svg<T: Drawable>(fig: &T) -> Result<String> {
    register_font();
    let (w, h) = fig.size();
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, (w, h)).into_drawing_area();
        fig.draw_on(root)?;
    }
    Ok(text)
}

/// The resvg options with DejaVu Sans as the only font (the one the SVG names).
fn render_options() -> &'static resvg::usvg::Options<'static> {
    static OPT: OnceLock<resvg::usvg::Options<'static>> = OnceLock::new();
    OPT.get_or_init(|| {
        let mut o = resvg::usvg::Options::default();
        let db = o.fontdb_mut();
        db.load_font_data(dejavu::sans::regular().to_vec());
        db.set_sans_serif_family("DejaVu Sans");
        o
    })
}

/// An SVG rendered to PNG at [`PNG_SCALE`] times its size.
pub fn png(svg: &str) -> Result<Vec<u8>> {
    let tree = resvg::usvg::Tree::from_str(svg, render_options())
        .map_err(|e| anyhow!("cannot read the SVG to render it: {e}"))?;
    let size = tree
        .size()
        .to_int_size()
        .scale_by(PNG_SCALE)
        .ok_or_else(|| anyhow!("figure too large to render"))?;
    let mut pm = resvg::tiny_skia::Pixmap::new(size.width(), size.height())
        .ok_or_else(|| anyhow!("figure too large to render"))?;
    pm.fill(resvg::tiny_skia::Color::WHITE);
    resvg::render(
        &tree,
        resvg::tiny_skia::Transform::from_scale(PNG_SCALE, PNG_SCALE),
        &mut pm.as_mut(),
    );
    pm.encode_png()
        .map_err(|e| anyhow!("cannot encode the PNG: {e}"))
}

/// Writes `stem.svg` and `stem.png` (each through a temporary file and a rename).
pub fn write<T: Drawable>(fig: &T, stem: &Path) -> Result<()> {
    let text = svg(fig)?;
    let bytes = png(&text)?;
    crate::report::write_atomic(&stem.with_extension("svg"), text.as_bytes())?;
    crate::report::write_atomic(&stem.with_extension("png"), &bytes)?;
    Ok(())
}

/// Text wrapped at `width` characters (words kept whole where they fit).
fn wrap(s: &str, width: usize) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let mut line = String::new();
    for word in s.split(' ') {
        if !line.is_empty() && line.chars().count() + 1 + word.chars().count() > width {
            out.push(std::mem::take(&mut line));
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
    }
    if !line.is_empty() || out.is_empty() {
        out.push(line);
    }
    out
}

/// Approximate width in pixels of `s` at font size `px` (DejaVu Sans averages 0.6 em).
pub fn text_width(s: &str, px: f64) -> f64 {
    0.6 * px * s.chars().count() as f64
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, fig: &Figure) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {x}");
    root.fill(&WHITE).map_err(e)?;
    // A long title gets a smaller font rather than being cut at the edges.
    let size =
        (f64::from(WIDTH - 40) / (0.6 * fig.title.chars().count().max(1) as f64)).clamp(11.0, 20.0);
    let root = root.titled(&fig.title, (FONT, size)).map_err(e)?;
    let areas = root.split_evenly((fig.panels.len().max(1), 1));
    let last = fig.panels.len().saturating_sub(1);
    // One width of the tick-label area for every panel, so their time axes line up.
    let ranges: Vec<(f64, f64, Option<f64>)> = fig.panels.iter().map(|p| y_range(fig, p)).collect();
    let y_area = fig
        .panels
        .iter()
        .zip(&ranges)
        .map(|(p, r)| y_area(p, r))
        .max()
        .unwrap_or(80);
    for (k, ((panel, area), range)) in fig.panels.iter().zip(areas).zip(&ranges).enumerate() {
        draw_panel(&area, fig, panel, k == last, y_area, *range)
            .map_err(|x| anyhow!("drawing failed: {x}"))?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// The y-range of a log panel: the positive finite values, padded by a factor 2.
fn log_range(panel: &Panel) -> (f64, f64) {
    let vals: Vec<f64> = panel
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    if vals.is_empty() {
        return (1.0, 10.0);
    }
    let lo = vals.iter().copied().fold(f64::MAX, f64::min).max(1e-300);
    let hi = vals.iter().copied().fold(f64::MIN, f64::max);
    let (lo, hi) = (
        lo.min(axis::AXIS_LIMIT / 10.0),
        hi.max(lo * 10.0).min(axis::AXIS_LIMIT),
    );
    (lo / 2.0, hi * 2.0)
}

/// The y-range of a panel: `(lo, hi, fitted_from)`.
fn y_range(fig: &Figure, panel: &Panel) -> (f64, f64, Option<f64>) {
    if panel.log_y {
        let (a, b) = log_range(panel);
        return (a, b, None);
    }
    let mut data: Vec<(f64, f64)> = panel
        .series
        .iter()
        .filter(|s| !s.bound && !s.context)
        .flat_map(|s| s.points.iter().copied())
        .collect();
    let bounds: Vec<f64> = panel
        .series
        .iter()
        .filter(|s| s.bound)
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .collect();
    let extent = data
        .iter()
        .map(|p| p.1)
        .chain(bounds.iter().copied())
        .filter(|v| v.is_finite())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    for c in panel.series.iter().filter(|s| s.context) {
        let reach = c
            .points
            .iter()
            .map(|p| p.1)
            .filter(|v| v.is_finite())
            .fold(0.0f64, |m, v| m.max(v.abs()));
        if reach <= CONTEXT_RANGE * extent {
            data.extend(c.points.iter().copied());
        }
    }
    let mut r = axis::limits_with_bounds(&data, &bounds, time_span(fig), panel.robust);
    if !panel.robust {
        // A panel whose whole course is the point (the tracking error in its funnel, the
        // states in their constraints) shows a bound it shows at all whole: the lower branch
        // of the funnel from -mu(0), not cut where the data end. A bound far from the data
        // (k_c = 1e6) stays off the axis.
        let (lo, hi) = (r.lo, r.hi);
        let shown: Vec<f64> = panel
            .series
            .iter()
            .filter(|s| s.bound && s.points.iter().any(|p| p.1 >= lo && p.1 <= hi))
            .flat_map(|s| s.points.iter().map(|p| p.1))
            .filter(|v| v.is_finite() && (*v < lo || *v > hi))
            .collect();
        if !shown.is_empty() {
            data.extend(shown.into_iter().map(|v| (0.0, v)));
            r = axis::limits_with_bounds(&data, &bounds, time_span(fig), panel.robust);
        }
    }
    (r.lo, r.hi, r.fitted_from)
}

fn time_span(fig: &Figure) -> f64 {
    if fig.t_end > 0.0 { fig.t_end } else { 1.0 }
}

/// Room for the widest tick label of a panel and the axis description beside it.
fn y_area(panel: &Panel, r: &(f64, f64, Option<f64>)) -> u32 {
    let (lo, hi, _) = *r;
    let (span, mag) = (hi - lo, lo.abs().max(hi.abs()));
    let widest = axis::nice_ticks(lo, hi, 7, panel.log_y)
        .iter()
        .map(|v| axis::tick(*v, span, mag, panel.log_y).chars().count())
        .max()
        .unwrap_or(4)
        .max(3);
    (text_width(&"0".repeat(widest + 1), 14.0) + 34.0) as u32
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    fig: &Figure,
    panel: &Panel,
    is_last: bool,
    y_area: u32,
    (lo, hi, fitted_from): (f64, f64, Option<f64>),
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>>
where
    DB::ErrorType: 'static,
{
    let (w, _) = area.dim_in_pixel();
    let (plot, legend) = area.split_horizontally(w.saturating_sub(LEGEND_W));
    let t_end = time_span(fig);
    let (span, mag) = (hi - lo, lo.abs().max(hi.abs()));
    let ytick = |v: &f64| axis::tick(*v, span, mag, panel.log_y);
    let xtick = |v: &f64| axis::tick(*v, t_end, t_end, false);
    let x_desc = if is_last { "t (s)" } else { "" };
    let mut off_note: Option<String> = None;
    macro_rules! body {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_labels(11)
                .y_labels(7)
                .x_label_formatter(&xtick)
                .y_label_formatter(&ytick)
                .x_desc(x_desc)
                .y_desc(panel.y_label.as_str())
                .label_style((FONT, 14))
                .axis_desc_style((FONT, 15))
                .light_line_style(RGBColor(246, 246, 246))
                .draw()?;
            for m in fig.markers.iter().filter(|m| m.t <= t_end) {
                let pts = vec![(m.t, lo), (m.t, hi)];
                match m.style {
                    Style::Dashed => {
                        chart.draw_series(DashedLineSeries::new(
                            pts,
                            6,
                            4,
                            m.color.stroke_width(1),
                        ))?;
                    }
                    Style::Dotted => {
                        chart.draw_series(DashedLineSeries::new(
                            pts,
                            2,
                            4,
                            m.color.stroke_width(2),
                        ))?;
                    }
                    Style::Solid => {
                        chart.draw_series(LineSeries::new(pts, m.color.stroke_width(2)))?;
                    }
                }
            }
            let mut notes: Vec<String> = Vec::new();
            // The annotations already written on the panel (pixel boxes), so no two overlap.
            let mut placed: Vec<[i32; 4]> = Vec::new();
            for s in &panel.series {
                let pts: Vec<(f64, f64)> = if panel.log_y {
                    s.points
                        .iter()
                        .map(|&(t, v)| (t, if v > 0.0 { v } else { f64::NAN }))
                        .collect()
                } else {
                    s.points.clone()
                };
                let (segs, exc) = axis::clip(&pts, lo, hi);
                let width = if s.style == Style::Dashed { 1 } else { 2 };
                for seg in segs {
                    match s.style {
                        Style::Dotted => {
                            chart.draw_series(DashedLineSeries::new(
                                seg,
                                2,
                                4,
                                s.color.stroke_width(width),
                            ))?;
                        }
                        Style::Dashed => {
                            chart.draw_series(DashedLineSeries::new(
                                seg,
                                8,
                                5,
                                s.color.stroke_width(width),
                            ))?;
                        }
                        Style::Solid => {
                            chart.draw_series(LineSeries::new(seg, s.color.stroke_width(width)))?;
                        }
                    }
                }
                if !panel.log_y && !s.bound {
                    off_scale(&mut chart, s, &exc, &mut notes, &mut placed)?;
                }
            }
            if let Some(from) = fitted_from
                && !notes.is_empty()
            {
                notes.push(format!("axis fitted to t >= {} s", axis::value(from)));
            }
            if !notes.is_empty() {
                off_note = Some(format!("off scale: {}", notes.join("; ")));
            }
        }};
    }
    let builder = |b: &mut ChartBuilder<'_, '_, DB>| {
        b.margin_top(18)
            .margin_right(30)
            .margin_left(6)
            .margin_bottom(6)
            .x_label_area_size(if is_last { 48 } else { 30 })
            .y_label_area_size(y_area);
    };
    let mut b = ChartBuilder::on(&plot);
    builder(&mut b);
    if panel.log_y {
        body!(b.build_cartesian_2d(0.0..t_end, (lo..hi).log_scale())?);
    } else {
        body!(b.build_cartesian_2d(0.0..t_end, lo..hi)?);
    }
    let notes: Vec<&str> = off_note
        .as_deref()
        .into_iter()
        .chain(panel.note.as_deref())
        .collect();
    draw_legend(&legend, &panel.legend(&fig.markers, lo, hi, t_end), &notes)?;
    Ok(())
}

/// Width and height (pixels) of an annotation of `chars` characters at the annotations' size
/// (DejaVu Sans at 12 units: 9.7 px, about 0.6 em per character), with a margin.
fn annotation_box(chars: usize) -> (i32, i32) {
    ((chars as f64 * 5.9).ceil() as i32 + 4, 14)
}

/// Where the annotation `label` of an excursion leaving the axis at `exit` goes, as an offset
/// from `exit`: beside the exit (right of it, or left where the plot ends first), just inside
/// the axis, moved down (up, below the axis) past the annotations already `placed` on the
/// panel so that no two overlap, and kept inside the plotting area. The box it takes is added
/// to `placed`.
fn annotation_place<DB: DrawingBackend, CT>(
    chart: &ChartContext<'_, DB, CT>,
    exit: (f64, f64),
    above: bool,
    label: &str,
    placed: &mut Vec<[i32; 4]>,
) -> (i32, i32)
where
    CT: plotters::coord::CoordTranslate<From = (f64, f64)>,
{
    let (ex, ey) = chart.as_coord_spec().translate(&exit);
    let (xr, yr) = chart.plotting_area().get_pixel_range();
    let (w, h) = annotation_box(label.chars().count());
    let x = if ex + 9 + w <= xr.end {
        ex + 9
    } else {
        (ex - 9 - w).max(xr.start)
    };
    let mut y = if above { ey + 12 } else { ey - 12 - h };
    let step = if above { h } else { -h };
    let overlaps = |y: i32| {
        placed
            .iter()
            .any(|b| x < b[2] && b[0] < x + w && y < b[3] && b[1] < y + h)
    };
    for _ in 0..40 {
        if !overlaps(y) {
            break;
        }
        y += step;
    }
    let y = y.clamp(yr.start, (yr.end - h).max(yr.start));
    placed.push([x, y, x + w, y + h]);
    (x - ex, y - ey)
}

/// Marks where a curve leaves the axis (a triangle on the edge, pointing the way it goes) and
/// writes the extreme it reaches beside the largest excursion on each side; the panel's note
/// gets the same numbers.
fn off_scale<DB: DrawingBackend, CT>(
    chart: &mut ChartContext<'_, DB, CT>,
    s: &Series,
    exc: &[Excursion],
    notes: &mut Vec<String>,
    placed: &mut Vec<[i32; 4]>,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>>
where
    CT: plotters::coord::CoordTranslate<From = (f64, f64)>,
{
    if exc.is_empty() {
        return Ok(());
    }
    let name = if s.label.is_empty() {
        "curve"
    } else {
        s.label.as_str()
    };
    for above in [true, false] {
        let side: Vec<&Excursion> = exc.iter().filter(|x| x.above == above).collect();
        // The farthest excursion: the largest value above the axis, the smallest below it.
        let Some(worst) = side.iter().copied().max_by(|a, b| {
            let (x, y) = if above {
                (a.extreme.1, b.extreme.1)
            } else {
                (-a.extreme.1, -b.extreme.1)
            };
            x.partial_cmp(&y).unwrap_or(std::cmp::Ordering::Equal)
        }) else {
            continue;
        };
        let tip: Vec<(i32, i32)> = if above {
            vec![(-6, 9), (6, 9), (0, -1)]
        } else {
            vec![(-6, -9), (6, -9), (0, 1)]
        };
        for x in &side {
            chart.draw_series(std::iter::once(
                EmptyElement::at(x.exit) + Polygon::new(tip.clone(), s.color.filled()),
            ))?;
        }
        let v = if worst.extreme.1.is_finite() {
            axis::value(worst.extreme.1)
        } else {
            format!("{}", worst.extreme.1)
        };
        let what = format!(
            "{name} {} {v} at t = {} s",
            if above { "up to" } else { "down to" },
            axis::value(worst.extreme.0)
        );
        let label = format!("{v} at t = {} s", axis::value(worst.extreme.0));
        let (dx, dy) = annotation_place(chart, worst.exit, above, &label, placed);
        chart.draw_series(std::iter::once(
            EmptyElement::at(worst.exit)
                + Text::new(label, (dx, dy), (FONT, 12).into_font().color(&STOP)),
        ))?;
        let more = side.len() - 1;
        notes.push(if more > 0 {
            format!("{what} (and {more} more excursions)")
        } else {
            what
        });
    }
    Ok(())
}

/// The legend column: one entry per line, its swatch drawn in the entry's own style (a solid
/// line, or three dashes).
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
    notes: &[&str],
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let mut y = 26i32;
    let x0 = 8i32;
    for en in entries {
        let lines = wrap(&en.label, 32);
        let mid = y + 7;
        match en.style {
            Style::Solid => {
                area.draw(&PathElement::new(
                    vec![(x0, mid), (x0 + 28, mid)],
                    en.color.stroke_width(2),
                ))?;
            }
            Style::Dashed | Style::Dotted => {
                // Three dashes, or five dots: (pieces, length, pitch, width).
                let (count, len, pitch, width) = if en.style == Style::Dashed {
                    (3, 6, 11, 1)
                } else {
                    (5, 2, 6, 2)
                };
                for k in 0..count {
                    let a = x0 + pitch * k;
                    area.draw(&PathElement::new(
                        vec![(a, mid), (a + len, mid)],
                        en.color.stroke_width(width),
                    ))?;
                }
            }
        }
        for (i, l) in lines.iter().enumerate() {
            area.draw(&Text::new(
                l.clone(),
                (x0 + 36, y + 17 * i as i32),
                (FONT, 13).into_font().color(&BLACK),
            ))?;
        }
        y += 17 * lines.len() as i32 + 6;
    }
    // Notes in red below the entries (what is off the axis, what the rows do not show).
    for n in notes {
        y += 8;
        for l in wrap(n, 40) {
            area.draw(&Text::new(l, (x0, y), (FONT, 12).into_font().color(&STOP)))?;
            y += 15;
        }
    }
    Ok(())
}
