//! Drawing a figure: panels stacked over a common time axis, tick labels from [`axis::tick`]
//! (typeset: `10⁻³`, `−2`), curves clipped honestly at the axis ([`axis::clip`]: a curve that
//! leaves the axis stops at the edge, with a marker where it leaves and the extreme it reaches
//! written beside it where that fits, and always in the caption).
//!
//! Two looks from the same drawing code ([`Look`]): `screen` (a title, the legend and the
//! figure's notes in a column to the right of each panel: the report's layout) and `paper`
//! (a journal's one- or two-column width in points, fonts of 8 to 9 pt, no title, the legend
//! in a band above each panel, the notes only in the caption).
//!
//! Everything is drawn once, as SVG (plotters), at [`SUBPIXEL`] logical units per output unit
//! (plotters places everything at whole logical units, so a curve is placed to a tenth of a
//! pixel or point), in the bundled font Libertinus Serif (`fonts/`, SIL OFL), which every SVG
//! embeds; the PNG is that SVG rendered by resvg and the PDF that SVG converted by svg2pdf, so
//! all formats show the same figure and none depends on the machine's fonts.
//!
//! Labels may carry sub- and superscripts the font has no character for as `_{...}` and
//! `^{...}` (`k_{c2}`, `y_{d}`): the SVG writes them as raised or lowered `tspan`s.

use super::axis::{self, Excursion};
use anyhow::{Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// The font every figure names (and embeds).
pub const FONT: &str = "Libertinus Serif";
/// Libertinus Serif Regular, as released (SIL OFL 1.1, `fonts/OFL.txt`).
static FONT_OTF: &[u8] = include_bytes!("../../fonts/LibertinusSerif-Regular.otf");
/// Its subset embedded in each SVG (`fonts/README.md` says how it was made).
static FONT_WOFF2: &[u8] = include_bytes!("../../fonts/LibertinusSerif-Regular-subset.woff2");
/// Logical drawing units per unit of the written size (pixel or point): curves, text and
/// marks are placed to `1 / SUBPIXEL` of a pixel.
pub const SUBPIXEL: u32 = 10;
/// Scale of the PNG relative to the SVG of a figure drawn in pixels.
pub const PNG_SCALE: f32 = 2.0;
/// Resolution of the PNG of a figure drawn in points (the `paper` look).
pub const PAPER_DPI: f32 = 600.0;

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

/// The look of a run's figures (`--style`, `[figures] style`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Look {
    /// The report's layout: 1100 px wide, a title, the legend and the notes beside each panel.
    #[default]
    Screen,
    /// A journal's: one column (3.5 in) or two (7.16 in) wide in points, fonts of 8 to 9 pt,
    /// lines of 0.8 to 1 pt, no title, the legend above each panel, notes in the caption.
    Paper { two_columns: bool },
}

/// The formats a figure is written in (`--format svg,pdf,png`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Formats {
    pub svg: bool,
    pub png: bool,
    pub pdf: bool,
}

impl Default for Formats {
    /// SVG alone: a run's six figures cost about 25 ms as SVG and 250 ms more as PNG, so the
    /// PNG and the PDF are written when asked for.
    fn default() -> Self {
        Formats {
            svg: true,
            png: false,
            pdf: false,
        }
    }
}

impl Formats {
    /// From a list such as `svg,pdf` (`svg`, `png`, `pdf`; at least one, none twice).
    pub fn parse(list: &str) -> std::result::Result<Formats, String> {
        if list.trim().is_empty() {
            return Err("name at least one figure format (svg, png, pdf)".into());
        }
        let mut f = Formats {
            svg: false,
            png: false,
            pdf: false,
        };
        for w in list.split(',').map(str::trim) {
            let slot = match w {
                "svg" => &mut f.svg,
                "png" => &mut f.png,
                "pdf" => &mut f.pdf,
                other => {
                    return Err(format!(
                        "unknown figure format {other:?} (expected svg, png or pdf, comma-separated)"
                    ));
                }
            };
            if *slot {
                return Err(format!("figure format {w} given twice"));
            }
            *slot = true;
        }
        Ok(f)
    }
}

/// Sizes of a look, in logical units ([`SUBPIXEL`] per pixel or point).
#[derive(Clone, Copy, Debug)]
struct Geometry {
    /// Logical units per design pixel (the unit of the small marks, gaps and margins).
    unit: f64,
    width: i32,
    /// Height of a panel's axes (without its legend band).
    panel_h: i32,
    title: bool,
    /// Width of the legend column (the `screen` look); 0: a band above the panel.
    legend_w: i32,
    /// Font sizes as plotters takes them (the SVG's `font-size` is 1 / 1.24 of these).
    tick: f64,
    desc: f64,
    legend: f64,
    annot: f64,
    note: f64,
    line: u32,
    bound_line: u32,
    /// Width of the grid lines.
    grid: u32,
    x_labels: usize,
    y_labels: usize,
    /// The written size's unit: pixels (`""`) or points.
    out_unit: &'static str,
}

impl Look {
    fn geometry(self) -> Geometry {
        let s = f64::from(SUBPIXEL);
        match self {
            Look::Screen => Geometry {
                unit: s,
                width: 1100 * SUBPIXEL as i32,
                panel_h: 330 * SUBPIXEL as i32,
                title: true,
                legend_w: 270 * SUBPIXEL as i32,
                tick: 16.0 * s,
                desc: 17.0 * s,
                legend: 15.0 * s,
                annot: 14.0 * s,
                note: 14.0 * s,
                line: 2 * SUBPIXEL,
                bound_line: SUBPIXEL,
                grid: SUBPIXEL,
                x_labels: 11,
                y_labels: 7,
                out_unit: "",
            },
            Look::Paper { two_columns } => {
                // Points: 8 pt ticks and legend, 9 pt axis descriptions; 1 pt curves and
                // 0.8 pt bounds; a design pixel of 0.7 pt.
                let pt = |v: f64| v * 1.24 * s;
                Geometry {
                    unit: 0.7 * s,
                    width: if two_columns { 5155 } else { 2520 },
                    panel_h: if two_columns { 1700 } else { 1500 },
                    title: false,
                    legend_w: 0,
                    tick: pt(8.0),
                    desc: pt(9.0),
                    legend: pt(8.0),
                    annot: pt(8.0),
                    note: pt(8.0),
                    line: SUBPIXEL,
                    bound_line: 8 * SUBPIXEL / 10,
                    grid: 4 * SUBPIXEL / 10,
                    x_labels: if two_columns { 9 } else { 5 },
                    y_labels: 5,
                    out_unit: "pt",
                }
            }
        }
    }
}

impl Geometry {
    /// A length of `px` design pixels in logical units.
    fn d(&self, px: f64) -> i32 {
        (px * self.unit).round() as i32
    }
    /// Height of a row of the `paper` legend band: room for a subscript below the line.
    fn legend_row(&self) -> i32 {
        (1.8 * self.legend / 1.24) as i32
    }
    /// Dash and gap of a dashed curve, and of a dotted one.
    fn dash(&self, style: Style) -> (u32, u32) {
        let (a, b) = if style == Style::Dotted {
            (2.0, 4.0)
        } else {
            (8.0, 5.0)
        };
        (self.d(a).max(1) as u32, self.d(b).max(1) as u32)
    }
}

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
    /// A remark on the panel (what the output rows do not show): in the caption, and under
    /// the legend in the `screen` look.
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
    /// The title of the `screen` look (the run's name and what is drawn).
    pub title: String,
    /// What is drawn, for the caption (the title without the run's name).
    pub caption: String,
    pub panels: Vec<Panel>,
    pub t_end: f64,
    pub markers: Vec<Marker>,
    pub look: Look,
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

/// What is decided about a panel before it is drawn: its axis, legend and notes.
pub(crate) struct Plan {
    pub(crate) lo: f64,
    pub(crate) hi: f64,
    pub(crate) legend: Vec<LegendEntry>,
    /// What the caption says of the panel: the extremes off the axis, what the rows miss.
    pub(crate) notes: Vec<String>,
    /// Height of the legend band above the panel (the `paper` look).
    band: i32,
}

/// The layout of a figure: each panel's plan, and the one width of the tick-label area that
/// lines up their time axes.
pub(crate) struct Layout {
    g: Geometry,
    pub(crate) plans: Vec<Plan>,
    y_area: i32,
}

impl Figure {
    pub(crate) fn layout(&self) -> Layout {
        let g = self.look.geometry();
        let t_end = time_span(self);
        let ranges: Vec<(f64, f64, Option<f64>)> =
            self.panels.iter().map(|p| y_range(self, p)).collect();
        let y_area = self
            .panels
            .iter()
            .zip(&ranges)
            .map(|(p, r)| y_area(&g, p, r))
            .max()
            .unwrap_or(g.d(80.0));
        let band_w = g.width - y_area - g.d(12.0);
        let plans = self
            .panels
            .iter()
            .zip(ranges)
            .enumerate()
            .map(|(k, (p, (lo, hi, fitted_from)))| {
                // In the `paper` look the markers (T0, a stop) are named once, above the first
                // panel.
                let markers: &[Marker] = if g.legend_w > 0 || k == 0 {
                    &self.markers
                } else {
                    &[]
                };
                let legend = p.legend(markers, lo, hi, t_end);
                let band = if g.legend_w > 0 {
                    0
                } else {
                    legend_band(&g, &legend, band_w).1
                };
                Plan {
                    lo,
                    hi,
                    notes: panel_notes(p, lo, hi, fitted_from),
                    legend,
                    band,
                }
            })
            .collect();
        Layout { g, plans, y_area }
    }

    fn title_h(g: &Geometry) -> i32 {
        if g.title { g.d(40.0) } else { 0 }
    }

    /// The caption of the figure: what is drawn, then per panel what lies off its axis and
    /// what the output rows do not show (`_{...}` markup kept).
    pub fn caption_text(&self) -> String {
        let layout = self.layout();
        let mut c: String = match self.caption.chars().next() {
            Some(f) => f
                .to_uppercase()
                .chain(self.caption.chars().skip(1))
                .collect(),
            None => String::new(),
        };
        if !c.ends_with('.') {
            c.push('.');
        }
        let several = self.panels.len() > 1;
        for (p, plan) in self.panels.iter().zip(&layout.plans) {
            if plan.notes.is_empty() {
                continue;
            }
            let notes = plan.notes.join("; ");
            if several {
                c.push_str(&format!(" Panel {}: {notes}.", p.y_label));
            } else {
                let mut ch = notes.chars();
                let first: String = ch
                    .next()
                    .map(|f| f.to_uppercase().collect())
                    .unwrap_or_default();
                c.push_str(&format!(" {first}{}.", ch.as_str()));
            }
        }
        c
    }
}

/// The notes of a panel on an axis `[lo, hi]`: each curve's farthest excursion off the axis
/// on each side, where the axis was fitted from, and the panel's own note.
fn panel_notes(panel: &Panel, lo: f64, hi: f64, fitted_from: Option<f64>) -> Vec<String> {
    let mut notes: Vec<String> = Vec::new();
    if !panel.log_y {
        for s in panel.series.iter().filter(|s| !s.bound) {
            let (_, exc) = axis::clip(&s.points, lo, hi);
            notes.extend(excursions(s, &exc).into_iter().map(|x| x.note));
        }
    }
    if let Some(from) = fitted_from
        && !notes.is_empty()
    {
        notes.push(format!("axis fitted to t ≥ {} s", axis::value(from)));
    }
    let mut out = Vec::new();
    if !notes.is_empty() {
        out.push(format!("off scale: {}", notes.join("; ")));
    }
    out.extend(panel.note.clone());
    out
}

/// Something drawn into an SVG of a given size.
pub trait Drawable {
    /// Width and height in logical units.
    fn size(&self) -> (u32, u32);
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static;
    /// Logical units per unit of the written size, and that unit (`""`: pixels, or `"pt"`).
    fn units(&self) -> (u32, &'static str) {
        (1, "")
    }
}

impl Drawable for Figure {
    fn size(&self) -> (u32, u32) {
        let l = self.layout();
        let h: i32 =
            l.plans.iter().map(|p| l.g.panel_h + p.band).sum::<i32>() + Figure::title_h(&l.g);
        (l.g.width as u32, h.max(l.g.panel_h) as u32)
    }
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        draw(root, self)
    }
    fn units(&self) -> (u32, &'static str) {
        (SUBPIXEL, self.look.geometry().out_unit)
    }
}

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is compiled in (plotters measures text with it); registering it cannot fail
        // at run time unless the bytes are not a font, which a test would catch.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, FONT_OTF);
    });
}

/// The width and height of `text` at the plotters font size `size` (logical units).
fn measure(text: &str, size: f64) -> (i32, i32) {
    register_font();
    (FONT, size).into_font().box_size(text).map_or(
        (
            (0.6 * size) as i32 * text.chars().count() as i32,
            size as i32,
        ),
        |(w, h)| (w as i32, h as i32),
    )
}

/// The figure as SVG text: drawn by plotters at its logical size, then given its written size
/// (`width`/`height` in pixels or points, the `viewBox` in logical units), the embedded font
/// and the sub- and superscripts of its `_{...}`/`^{...}` markup.
pub fn svg<T: Drawable>(fig: &T) -> Result<String> {
    register_font();
    let (w, h) = fig.size();
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, (w, h)).into_drawing_area();
        fig.draw_on(root)?;
    }
    Ok(finish_svg(&text, (w, h), fig.units()))
}

/// The font as base64 (computed once).
fn font_base64() -> &'static str {
    static B: OnceLock<String> = OnceLock::new();
    B.get_or_init(|| {
        use base64::Engine;
        base64::engine::general_purpose::STANDARD.encode(FONT_WOFF2)
    })
}

/// The CSS rule that gives a page or an SVG the figures' font (its subset, embedded).
pub fn font_face_css() -> String {
    format!(
        "@font-face{{font-family:\"{FONT}\";src:url(data:font/woff2;base64,{}) format(\"woff2\")}}",
        font_base64()
    )
}

fn finish_svg(text: &str, (w, h): (u32, u32), (per, unit): (u32, &str)) -> String {
    let size = |v: u32| -> String {
        let x = f64::from(v) / f64::from(per);
        format!("{x}{unit}")
    };
    let head = format!("<svg width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\"");
    let mut out = String::with_capacity(text.len() + 60_000);
    let body = match text.find(&head) {
        Some(i) => {
            out.push_str(&text[..i]);
            out.push_str(&format!(
                "<svg width=\"{}\" height=\"{}\" viewBox=\"0 0 {w} {h}\"",
                size(w),
                size(h)
            ));
            &text[i + head.len()..]
        }
        None => text,
    };
    // The font, right after the opening tag.
    match body.find('>') {
        Some(i) => {
            out.push_str(&body[..=i]);
            out.push_str(&format!(
                "\n<defs><style>{}</style></defs>",
                font_face_css()
            ));
            out.push_str(&markup_to_tspans(&body[i + 1..]));
        }
        None => out.push_str(body),
    }
    out.replace(
        &format!("font-family=\"{FONT}\""),
        &format!("font-family=\"{FONT}, serif\""),
    )
}

/// `_{..}` and `^{..}` in the text of each `<text>` element as lowered and raised `tspan`s
/// at 70 % of the element's font size (the markup of the labels; XML-escaped text never
/// contains it otherwise unless a name does, which then is typeset the same way).
fn markup_to_tspans(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut rest = s;
    while let Some(i) = rest.find("<text ") {
        out.push_str(&rest[..i]);
        let el = &rest[i..];
        let (Some(open_end), Some(close)) = (el.find('>'), el.find("</text>")) else {
            out.push_str(el);
            return out;
        };
        let tag = &el[..=open_end];
        let size = tag
            .split("font-size=\"")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(10.0);
        out.push_str(tag);
        out.push_str(&tspans(&el[open_end + 1..close], 0.7 * size));
        rest = &el[close..];
    }
    out.push_str(rest);
    out
}

/// The markup of one text as `tspan`s of font size `small`, and a combining hat (U+0302) as
/// a circumflex placed over the letter before it: the font positions the combining mark for
/// lower-case letters of x-height, where it would cut into the top of `θ`. (The offsets are
/// Libertinus Serif's: `θ` is 0.489 em wide with its ink centred at 0.245 em and its top at
/// 0.698 em; the circumflex's ink is centred at 0.177 em and starts at 0.525 em.)
fn tspans(text: &str, small: f64) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    let mut open = 0;
    while let Some(i) = rest.find(['_', '^', '\u{302}']) {
        let (before, from) = rest.split_at(i);
        out.push_str(before);
        if let Some(after) = from.strip_prefix('\u{302}') {
            out.push_str(
                "<tspan dx=\"-0.421em\" baseline-shift=\"0.235em\">\u{2c6}</tspan><tspan dx=\"0.072em\">",
            );
            open += 1;
            rest = after;
            continue;
        }
        let shift = if from.starts_with('_') {
            "sub"
        } else {
            "super"
        };
        match from[1..]
            .strip_prefix('{')
            .and_then(|r| r.find('}').map(|j| (r, j)))
        {
            Some((r, j)) if !r[..j].contains('{') => {
                out.push_str(&format!(
                    "<tspan baseline-shift=\"{shift}\" font-size=\"{:.2}\">{}</tspan>",
                    small,
                    &r[..j]
                ));
                rest = &r[j + 1..];
            }
            _ => {
                out.push_str(&from[..1]);
                rest = &from[1..];
            }
        }
    }
    out.push_str(rest);
    for _ in 0..open {
        out.push_str("</tspan>");
    }
    out
}

/// A label's markup as HTML: `k_{c2}` as `k<sub>c2</sub>` (the text escaped).
pub fn html(label: &str) -> String {
    let esc = |t: &str| {
        t.replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
    };
    let mut out = String::new();
    let mut rest = label;
    while let Some(i) = rest.find(['_', '^']) {
        let (before, from) = rest.split_at(i);
        out.push_str(&esc(before));
        let tag = if from.starts_with('_') { "sub" } else { "sup" };
        match from[1..]
            .strip_prefix('{')
            .and_then(|r| r.find('}').map(|j| (r, j)))
        {
            Some((r, j)) => {
                out.push_str(&format!("<{tag}>{}</{tag}>", esc(&r[..j])));
                rest = &r[j + 1..];
            }
            None => {
                out.push_str(&esc(&from[..1]));
                rest = &from[1..];
            }
        }
    }
    out.push_str(&esc(rest));
    out
}

/// The resvg options with the bundled font as the only font (the one the SVG names).
fn render_options() -> &'static resvg::usvg::Options<'static> {
    static OPT: OnceLock<resvg::usvg::Options<'static>> = OnceLock::new();
    OPT.get_or_init(|| {
        let mut o = resvg::usvg::Options::default();
        let db = o.fontdb_mut();
        db.load_font_data(FONT_OTF.to_vec());
        db.set_serif_family(FONT);
        db.set_sans_serif_family(FONT);
        o
    })
}

fn tree(svg: &str) -> Result<resvg::usvg::Tree> {
    resvg::usvg::Tree::from_str(svg, render_options())
        .map_err(|e| anyhow!("cannot read the SVG to render it: {e}"))
}

/// An SVG rendered to PNG: at [`PNG_SCALE`] times its size in pixels, or at [`PAPER_DPI`]
/// when its size is in points.
pub fn png(svg: &str) -> Result<Vec<u8>> {
    let tree = tree(svg)?;
    // usvg reads a size in points as 4/3 pixels each.
    let per_px = if svg_in_points(svg) {
        PAPER_DPI / 96.0
    } else {
        PNG_SCALE
    };
    let size = tree
        .size()
        .to_int_size()
        .scale_by(per_px)
        .ok_or_else(|| anyhow!("figure too large to render"))?;
    let mut pm = resvg::tiny_skia::Pixmap::new(size.width(), size.height())
        .ok_or_else(|| anyhow!("figure too large to render"))?;
    pm.fill(resvg::tiny_skia::Color::WHITE);
    let (sx, sy) = (
        size.width() as f32 / tree.size().width(),
        size.height() as f32 / tree.size().height(),
    );
    resvg::render(
        &tree,
        resvg::tiny_skia::Transform::from_scale(sx, sy),
        &mut pm.as_mut(),
    );
    pm.encode_png()
        .map_err(|e| anyhow!("cannot encode the PNG: {e}"))
}

fn svg_in_points(svg: &str) -> bool {
    svg.find("<svg ")
        .and_then(|i| svg[i..].find('>').map(|j| &svg[i..i + j]))
        .is_some_and(|tag| tag.contains("pt\" height="))
}

/// An SVG converted to a one-page PDF of its size (a size in pixels at 96 per inch), its
/// text kept as text in the embedded font.
pub fn pdf(svg: &str) -> Result<Vec<u8>> {
    let tree = tree(svg)?;
    svg2pdf::to_pdf(
        &tree,
        svg2pdf::ConversionOptions::default(),
        svg2pdf::PageOptions { dpi: 96.0 },
    )
    .map_err(|e| anyhow!("cannot convert the figure to PDF: {e}"))
}

/// Writes `stem.svg`, `stem.png` and `stem.pdf` as `formats` asks (each through a temporary
/// file and a rename), and removes those of an earlier run in a format not asked for, so the
/// folder never mixes figures of two runs.
pub fn write<T: Drawable>(fig: &T, stem: &Path, formats: Formats) -> Result<()> {
    for (on, ext) in [
        (formats.svg, "svg"),
        (formats.png, "png"),
        (formats.pdf, "pdf"),
    ] {
        let old = stem.with_extension(ext);
        if !on && std::fs::symlink_metadata(&old).is_ok() {
            std::fs::remove_file(&old)
                .map_err(|e| anyhow!("cannot remove the stale {}: {e}", old.display()))?;
        }
    }
    let text = svg(fig)?;
    if formats.png {
        let bytes = png(&text)?;
        crate::files::write_atomic(&stem.with_extension("png"), &bytes)?;
    }
    if formats.pdf {
        let bytes = pdf(&text)?;
        crate::files::write_atomic(&stem.with_extension("pdf"), &bytes)?;
    }
    if formats.svg {
        crate::files::write_atomic(&stem.with_extension("svg"), text.as_bytes())?;
    }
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

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, fig: &Figure) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {x}");
    let layout = fig.layout();
    let g = &layout.g;
    root.fill(&WHITE).map_err(e)?;
    let mut rest = if g.title {
        // A long title gets a smaller font rather than being cut at the edges.
        let size = (f64::from(g.width - g.d(40.0))
            / (0.6 * g.unit * fig.title.chars().count().max(1) as f64))
            .clamp(11.0, 20.0);
        let (top, rest) = root.split_vertically(Figure::title_h(g));
        top.draw(&Text::new(
            fig.title.clone(),
            (g.width / 2, g.d(20.0)),
            (FONT, size * g.unit).into_font().color(&BLACK).pos(
                plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Center,
                    plotters::style::text_anchor::VPos::Center,
                ),
            ),
        ))
        .map_err(e)?;
        rest
    } else {
        root
    };
    let last = fig.panels.len().saturating_sub(1);
    for (k, (panel, plan)) in fig.panels.iter().zip(&layout.plans).enumerate() {
        let (area, below) = rest.split_vertically(g.panel_h + plan.band);
        rest = below;
        draw_panel(&area, fig, panel, plan, k == last, layout.y_area, g)
            .map_err(|x| anyhow!("drawing failed: {x}"))?;
    }
    rest.present().map_err(e)?;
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
fn y_area(g: &Geometry, panel: &Panel, r: &(f64, f64, Option<f64>)) -> i32 {
    let (lo, hi, _) = *r;
    let (span, mag) = (hi - lo, lo.abs().max(hi.abs()));
    let widest = axis::nice_ticks(lo, hi, g.y_labels, panel.log_y)
        .iter()
        .map(|v| measure(&axis::tick(*v, span, mag, panel.log_y), g.tick).0)
        .max()
        .unwrap_or(0)
        .max(measure("0.00", g.tick).0);
    widest + measure("0", g.tick).0 + g.d(10.0) + (1.5 * g.desc) as i32
}

/// The rows of a `paper` legend band of width `width`: each entry's offset and row, and the
/// band's height.
fn legend_band(g: &Geometry, entries: &[LegendEntry], width: i32) -> (Vec<(i32, i32)>, i32) {
    if entries.is_empty() {
        return (Vec::new(), 0);
    }
    let row_h = g.legend_row();
    let (mut x, mut row) = (0, 0);
    let mut at = Vec::with_capacity(entries.len());
    for en in entries {
        let w = g.d(26.0) + measure(&en.label, g.legend).0;
        if x > 0 && x + w > width {
            x = 0;
            row += 1;
        }
        at.push((x, row));
        x += w + g.d(12.0);
    }
    (at, (row + 1) * row_h + g.d(6.0))
}

/// A line in the legend's swatch style (a line, three dashes, five dots) from `x0` at
/// height `mid`, `g.d(24)` long.
fn swatch<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    g: &Geometry,
    en: &LegendEntry,
    (x0, mid): (i32, i32),
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let width = if en.style == Style::Dashed {
        g.bound_line
    } else {
        g.line
    };
    let (count, len, pitch) = match en.style {
        Style::Solid => (1, 24.0, 0.0),
        Style::Dashed => (3, 6.0, 9.0),
        Style::Dotted => (5, 2.0, 5.5),
    };
    for k in 0..count {
        let a = x0 + g.d(pitch * f64::from(k));
        area.draw(&PathElement::new(
            vec![(a, mid), (a + g.d(len), mid)],
            en.color.stroke_width(width),
        ))?;
    }
    Ok(())
}

/// The pixel segments of a curve: every drawn piece between successive points.
type Segment = [(i32, i32); 2];

/// Whether the segment `s` crosses or touches the box `b` (`[x0, y0, x1, y1]`).
fn crosses(s: &Segment, b: &[i32; 4]) -> bool {
    let [(x0, y0), (x1, y1)] = *s;
    if x0.max(x1) < b[0] || x0.min(x1) > b[2] || y0.max(y1) < b[1] || y0.min(y1) > b[3] {
        return false;
    }
    let inside = |x: i32, y: i32| x >= b[0] && x <= b[2] && y >= b[1] && y <= b[3];
    if inside(x0, y0) || inside(x1, y1) {
        return true;
    }
    // The box's corners on both sides of the segment's line: it passes through.
    let side = |x: i32, y: i32| {
        (i64::from(x1 - x0) * i64::from(y - y0) - i64::from(y1 - y0) * i64::from(x - x0)).signum()
    };
    let c = [
        side(b[0], b[1]),
        side(b[2], b[1]),
        side(b[0], b[3]),
        side(b[2], b[3]),
    ];
    c.iter().any(|v| *v >= 0) && c.iter().any(|v| *v <= 0)
}

/// The pieces of the polyline through `pts` in pixels.
fn segments_px<DB: DrawingBackend, CT>(
    chart: &ChartContext<'_, DB, CT>,
    pts: &[(f64, f64)],
) -> Vec<Segment>
where
    CT: plotters::coord::CoordTranslate<From = (f64, f64)>,
{
    let spec = chart.as_coord_spec();
    let px: Vec<(i32, i32)> = pts.iter().map(|p| spec.translate(p)).collect();
    px.windows(2).map(|w| [w[0], w[1]]).collect()
}

#[allow(clippy::too_many_arguments)]
fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    fig: &Figure,
    panel: &Panel,
    plan: &Plan,
    is_last: bool,
    y_area: i32,
    g: &Geometry,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>>
where
    DB::ErrorType: 'static,
{
    let (lo, hi) = (plan.lo, plan.hi);
    let (w, _) = area.dim_in_pixel();
    let (band, area) = area.split_vertically(plan.band);
    let (plot, legend) = area.split_horizontally(w as i32 - g.legend_w);
    let t_end = time_span(fig);
    let (span, mag) = (hi - lo, lo.abs().max(hi.abs()));
    let ytick = |v: &f64| axis::tick(*v, span, mag, panel.log_y);
    let xtick = |v: &f64| axis::tick(*v, t_end, t_end, false);
    let x_desc = if is_last { "t (s)" } else { "" };
    let axis_line = BLACK.stroke_width(g.d(1.0).max(1) as u32);
    macro_rules! body {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_labels(g.x_labels)
                .y_labels(g.y_labels)
                .x_label_formatter(&xtick)
                .y_label_formatter(&ytick)
                .x_desc(x_desc)
                .y_desc(panel.y_label.as_str())
                .label_style((FONT, g.tick))
                .axis_desc_style((FONT, g.desc))
                .axis_style(axis_line)
                .set_all_tick_mark_size(g.d(5.0))
                .bold_line_style(RGBColor(225, 225, 225).stroke_width(g.grid))
                .light_line_style(if g.legend_w > 0 {
                    RGBColor(246, 246, 246).stroke_width(g.grid)
                } else {
                    // A journal's figure: the major grid only.
                    WHITE.mix(0.0).stroke_width(0)
                })
                .draw()?;
            // Every drawn piece of every curve in pixels, so that no annotation covers one.
            let mut drawn: Vec<Segment> = Vec::new();
            for m in fig.markers.iter().filter(|m| m.t <= t_end) {
                let pts = vec![(m.t, lo), (m.t, hi)];
                drawn.extend(segments_px(&chart, &pts));
                match m.style {
                    Style::Dashed | Style::Dotted => {
                        let (a, b) = g.dash(m.style);
                        chart.draw_series(DashedLineSeries::new(
                            pts,
                            a,
                            b,
                            m.color.stroke_width(if m.style == Style::Dotted {
                                g.line
                            } else {
                                g.bound_line
                            }),
                        ))?;
                    }
                    Style::Solid => {
                        chart.draw_series(LineSeries::new(pts, m.color.stroke_width(g.line)))?;
                    }
                }
            }
            let mut off: Vec<(&Series, Vec<Excursion>)> = Vec::new();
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
                let width = if s.style == Style::Dashed {
                    g.bound_line
                } else {
                    g.line
                };
                for seg in segs {
                    drawn.extend(segments_px(&chart, &seg));
                    match s.style {
                        Style::Dotted | Style::Dashed => {
                            let (a, b) = g.dash(s.style);
                            chart.draw_series(DashedLineSeries::new(
                                seg,
                                a,
                                b,
                                s.color.stroke_width(width),
                            ))?;
                        }
                        Style::Solid => {
                            chart.draw_series(LineSeries::new(seg, s.color.stroke_width(width)))?;
                        }
                    }
                }
                if !panel.log_y && !s.bound && !exc.is_empty() {
                    off.push((s, exc));
                }
            }
            // The off-scale marks and annotations, once every curve is down.
            let mut placed: Vec<[i32; 4]> = Vec::new();
            for (s, exc) in &off {
                off_scale(&mut chart, g, s, exc, &drawn, &mut placed)?;
            }
        }};
    }
    let mut b = ChartBuilder::on(&plot);
    if g.legend_w > 0 {
        b.margin_top(g.d(18.0))
            .margin_right(g.d(30.0))
            .margin_left(g.d(6.0))
            .margin_bottom(g.d(6.0))
            .x_label_area_size(g.d(if is_last { 48.0 } else { 30.0 }));
    } else {
        // The rotated y description starts at the left margin: room for the hat of θ̂.
        b.margin_top(g.d(4.0))
            .margin_right(g.d(14.0))
            .margin_left(g.d(6.0))
            .margin_bottom(g.d(2.0))
            .x_label_area_size(g.d(if is_last { 40.0 } else { 24.0 }));
    }
    b.y_label_area_size(y_area);
    if panel.log_y {
        body!(b.build_cartesian_2d(0.0..t_end, (lo..hi).log_scale())?);
    } else {
        body!(b.build_cartesian_2d(0.0..t_end, lo..hi)?);
    }
    if g.legend_w > 0 {
        let notes: Vec<String> = plan.notes.clone();
        draw_legend(&legend, g, &plan.legend, &notes)?;
    } else {
        let (w, _) = band.dim_in_pixel();
        let (at, _) = legend_band(g, &plan.legend, w as i32 - y_area - g.d(12.0));
        let row_h = g.legend_row();
        for (en, (x, row)) in plan.legend.iter().zip(at) {
            let (x, y) = (y_area + x, g.d(4.0) + row * row_h);
            swatch(&band, g, en, (x, y + row_h / 2))?;
            band.draw(&Text::new(
                en.label.clone(),
                (x + g.d(26.0), y + row_h / 2),
                (FONT, g.legend).into_font().color(&BLACK).pos(
                    plotters::style::text_anchor::Pos::new(
                        plotters::style::text_anchor::HPos::Left,
                        plotters::style::text_anchor::VPos::Center,
                    ),
                ),
            ))?;
        }
    }
    Ok(())
}

/// What one side of a curve's excursions off the axis says: the farthest excursion (where it
/// leaves the axis, the extreme it reaches), the annotation beside it, and the caption's note.
struct OffScale {
    above: bool,
    exit: (f64, f64),
    label: String,
    note: String,
}

/// The farthest excursion of `s` on each side of the axis, with its texts.
fn excursions(s: &Series, exc: &[Excursion]) -> Vec<OffScale> {
    let name = if s.label.is_empty() {
        "curve"
    } else {
        s.label.as_str()
    };
    let mut out = Vec::new();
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
        let v = if worst.extreme.1.is_finite() {
            axis::value(worst.extreme.1)
        } else {
            format!("{}", worst.extreme.1)
        };
        let what = format!(
            "{} {} {v} at t = {} s",
            name,
            if above { "up to" } else { "down to" },
            axis::value(worst.extreme.0)
        );
        let more = side.len() - 1;
        let drawn = if worst.extreme.1.is_finite() {
            axis::typeset(worst.extreme.1)
        } else {
            v.clone()
        };
        out.push(OffScale {
            above,
            exit: worst.exit,
            label: format!("{drawn} at t = {} s", axis::typeset(worst.extreme.0)),
            note: if more > 0 {
                format!("{what} (and {more} more excursions)")
            } else {
                what
            },
        });
    }
    out
}

/// Where the annotation `label` of an excursion leaving the axis at `exit` goes, as an offset
/// from `exit`: the first of a few places beside the exit (right of it, or left; moved down,
/// or up below the axis, row by row) whose box lies inside the plotting area and covers
/// neither an annotation already `placed` nor a piece of a `drawn` curve. `None` where no
/// place is free: the caption alone then says it. The box it takes is added to `placed`.
fn annotation_place<DB: DrawingBackend, CT>(
    chart: &ChartContext<'_, DB, CT>,
    g: &Geometry,
    exit: (f64, f64),
    above: bool,
    label: &str,
    drawn: &[Segment],
    placed: &mut Vec<[i32; 4]>,
) -> Option<(i32, i32)>
where
    CT: plotters::coord::CoordTranslate<From = (f64, f64)>,
{
    let (ex, ey) = chart.as_coord_spec().translate(&exit);
    let (xr, yr) = chart.plotting_area().get_pixel_range();
    let (tw, th) = measure(label, g.annot);
    let (w, h) = (tw + g.d(4.0), th + g.d(2.0));
    let gap = g.d(9.0);
    let free = |b: &[i32; 4]| {
        b[0] >= xr.start
            && b[2] <= xr.end
            && b[1] >= yr.start
            && b[3] <= yr.end
            && !placed
                .iter()
                .any(|p| b[0] < p[2] && p[0] < b[2] && b[1] < p[3] && p[1] < b[3])
            && !drawn.iter().any(|s| crosses(s, b))
    };
    let step = if above { h } else { -h };
    let y0 = if above { ey + gap } else { ey - gap - h };
    // Only places near the exit, so that the text reads as the exit's: none rather than one
    // beside another feature of the curve.
    for row in 0..8 {
        for x in [ex + gap, ex - gap - w, ex + gap + w / 2] {
            let y = y0 + row * step;
            let b = [x, y, x + w, y + h];
            if free(&b) {
                placed.push(b);
                return Some((x - ex, y - ey));
            }
        }
    }
    None
}

/// Marks where a curve leaves the axis (a triangle on the edge, pointing the way it goes) and
/// writes the extreme it reaches beside the largest excursion on each side where there is
/// room ([`annotation_place`]); the caption has the same numbers.
fn off_scale<DB: DrawingBackend, CT>(
    chart: &mut ChartContext<'_, DB, CT>,
    g: &Geometry,
    s: &Series,
    exc: &[Excursion],
    drawn: &[Segment],
    placed: &mut Vec<[i32; 4]>,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>>
where
    CT: plotters::coord::CoordTranslate<From = (f64, f64)>,
{
    let (a, b) = (g.d(6.0), g.d(9.0));
    // One triangle per excursion, but none over the one before it on the same edge: a curve
    // that leaves the axis hundreds of times (a relay) gets a row of marks, not a solid band.
    let mut last: [Option<i32>; 2] = [None, None];
    for x in exc {
        let px = chart.as_coord_spec().translate(&x.exit).0;
        let side = &mut last[usize::from(x.above)];
        if side.is_some_and(|l| (px - l).abs() < 2 * a + g.d(2.0)) {
            continue;
        }
        *side = Some(px);
        let tip: Vec<(i32, i32)> = if x.above {
            vec![(-a, b), (a, b), (0, -g.d(1.0))]
        } else {
            vec![(-a, -b), (a, -b), (0, g.d(1.0))]
        };
        chart.draw_series(std::iter::once(
            EmptyElement::at(x.exit) + Polygon::new(tip, s.color.filled()),
        ))?;
    }
    for o in excursions(s, exc) {
        if let Some((dx, dy)) = annotation_place(chart, g, o.exit, o.above, &o.label, drawn, placed)
        {
            chart.draw_series(std::iter::once(
                EmptyElement::at(o.exit)
                    + Text::new(
                        o.label,
                        (dx + g.d(2.0), dy + g.d(1.0)),
                        (FONT, g.annot).into_font().color(&STOP),
                    ),
            ))?;
        }
    }
    Ok(())
}

/// The legend column of the `screen` look: one entry per line, its swatch drawn in the
/// entry's own style, then the notes in red.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    g: &Geometry,
    entries: &[LegendEntry],
    notes: &[String],
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let mut y = g.d(26.0);
    let x0 = g.d(8.0);
    let line = g.d(19.0);
    for en in entries {
        let lines = wrap(&en.label, 32);
        swatch(area, g, en, (x0, y + g.d(7.0)))?;
        for (i, l) in lines.iter().enumerate() {
            area.draw(&Text::new(
                l.clone(),
                (x0 + g.d(36.0), y + line * i as i32),
                (FONT, g.legend).into_font().color(&BLACK),
            ))?;
        }
        y += line * lines.len() as i32 + g.d(6.0);
    }
    // Notes in red below the entries (what is off the axis, what the rows do not show).
    for n in notes {
        y += g.d(8.0);
        for l in wrap(n, 40) {
            area.draw(&Text::new(
                l,
                (x0, y),
                (FONT, g.note).into_font().color(&STOP),
            ))?;
            y += g.d(17.0);
        }
    }
    Ok(())
}
