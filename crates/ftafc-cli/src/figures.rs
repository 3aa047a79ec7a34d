//! Figures of a run, drawn with plotters into PNG and SVG with an embedded font (DejaVu Sans),
//! so they render on a machine without system fonts.

use anyhow::{Result, anyhow};
use ftafc::Trajectory;
use image::ImageEncoder;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

pub(crate) const FONT: &str = "sans-serif";
const WIDTH: u32 = 1000;
const PANEL_HEIGHT: u32 = 340;

pub(crate) const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
const BOUND: RGBColor = RGBColor(90, 90, 90);

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is compiled in; registering it cannot fail at run time unless the bytes
        // are not a font, which a test would catch.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    });
}

/// One curve.
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub color: RGBColor,
    pub dashed: bool,
}

/// One panel (subplot) of a figure.
pub struct Panel {
    pub y_label: String,
    pub series: Vec<Series>,
    pub log_y: bool,
}

/// A figure: panels stacked vertically over a common time axis.
pub struct Figure {
    pub title: String,
    pub panels: Vec<Panel>,
    pub t0: f64,
    pub t_end: f64,
    /// Where a stopped run stopped, and why (drawn as a marker in every panel).
    pub stop: Option<(f64, String)>,
}

/// Colour of the stop marker.
const STOP: RGBColor = RGBColor(200, 30, 30);

/// The vertical markers of a panel: `T0`, and the stop of a stopped run.
fn markers<DB: DrawingBackend, CT: plotters::coord::CoordTranslate<From = (f64, f64)>>(
    chart: &mut ChartContext<'_, DB, CT>,
    fig: &Figure,
    lo: f64,
    hi: f64,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    chart
        .draw_series(DashedLineSeries::new(
            vec![(fig.t0, lo), (fig.t0, hi)],
            6,
            4,
            BOUND.stroke_width(1),
        ))?
        .label(format!("T0 = {:.3} s", fig.t0))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BOUND));
    if let Some((t, why)) = &fig.stop {
        chart
            .draw_series(LineSeries::new(
                vec![(*t, lo), (*t, hi)],
                STOP.stroke_width(2),
            ))?
            .label(format!("stopped at t = {t:.6} s: {why}"))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], STOP.stroke_width(2)));
    }
    Ok(())
}

/// Largest magnitude on a figure axis (an axis spanning more than f64 has no ticks).
const AXIS_LIMIT: f64 = 1e300;

/// y-limits that stay readable when a few samples spike: the range of the middle 99% of the
/// values (by time after the first 2% of the horizon), unless the full range is not much wider.
/// Returns the limits and, if clipped, a note with the peak value.
fn robust_limits(series: &[Series], t_end: f64) -> ((f64, f64), Option<String>) {
    let all: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .filter(|p| p.1.is_finite())
        .collect();
    if all.is_empty() {
        return ((-1.0, 1.0), None);
    }
    let (lo, hi) = all
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let mut late: Vec<f64> = all
        .iter()
        .filter(|p| p.0 >= 0.02 * t_end)
        .map(|p| p.1)
        .collect();
    let pad = |a: f64, b: f64| {
        let span = (b - a).abs().max(1e-12 * a.abs().max(b.abs())).max(1e-300);
        (a - 0.08 * span, b + 0.08 * span)
    };
    if late.len() < 10 {
        return (pad(lo, hi), None);
    }
    late.sort_by(|a, b| a.total_cmp(b));
    let q = |f: f64| late[((late.len() - 1) as f64 * f).round() as usize];
    let (qlo, qhi) = (q(0.0), q(1.0));
    let span = (qhi - qlo).max(1e-300);
    if hi - lo <= 4.0 * span {
        return (pad(lo, hi), None);
    }
    // Clip to the late range, and say where the peak is.
    let peak = all
        .iter()
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        .copied()
        .unwrap_or((0.0, 0.0));
    let note = format!(
        "off scale: peak {:.4e} at t = {:.4} s (y range fitted to t >= {:.3} s)",
        peak.1,
        peak.0,
        0.02 * t_end
    );
    (pad(qlo, qhi), Some(note))
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, fig: &Figure) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {x}");
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(&fig.title, (FONT, 22)).map_err(e)?;
    let areas = root.split_evenly((fig.panels.len(), 1));
    for (panel, area) in fig.panels.iter().zip(areas) {
        let x_range = 0.0..fig.t_end;
        let is_last = std::ptr::eq(panel, fig.panels.last().expect("non-empty"));
        if panel.log_y {
            let vals: Vec<f64> = panel
                .series
                .iter()
                .flat_map(|s| s.points.iter().map(|p| p.1))
                .filter(|v| v.is_finite() && *v > 0.0)
                .collect();
            // No positive finite value (a run stopped at once): a unit decade, and no curve.
            let (lo, hi) = if vals.is_empty() {
                (1.0, 10.0)
            } else {
                let lo = vals.iter().copied().fold(f64::MAX, f64::min).max(1e-300);
                let hi = vals.iter().copied().fold(f64::MIN, f64::max);
                (lo.min(AXIS_LIMIT / 10.0), hi.max(lo * 10.0).min(AXIS_LIMIT))
            };
            let mut chart = ChartBuilder::on(&area)
                .margin(10)
                .x_label_area_size(if is_last { 40 } else { 25 })
                .y_label_area_size(80)
                .build_cartesian_2d(x_range, (lo / 2.0..hi * 2.0).log_scale())
                .map_err(e)?;
            chart
                .configure_mesh()
                .x_desc(if is_last { "t (s)" } else { "" })
                .y_desc(panel.y_label.as_str())
                .label_style((FONT, 14))
                .y_label_formatter(&|v| format!("{v:.0e}"))
                .draw()
                .map_err(e)?;
            markers(&mut chart, fig, lo / 2.0, hi * 2.0).map_err(e)?;
            for s in &panel.series {
                let pts: Vec<(f64, f64)> = s
                    .points
                    .iter()
                    .copied()
                    .filter(|p| p.1 > 0.0 && p.1.is_finite())
                    .collect();
                let c = s.color;
                chart
                    .draw_series(LineSeries::new(pts, c.stroke_width(2)))
                    .map_err(e)?
                    .label(s.label.as_str())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                    });
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font((FONT, 14))
                .draw()
                .map_err(e)?;
            continue;
        }
        let ((lo, hi), mut note) = robust_limits(&panel.series, fig.t_end);
        // Axis ranges stay finite (ticks of an infinite span never end): limit them.
        let (lo, hi) =
            if lo < -AXIS_LIMIT || hi > AXIS_LIMIT || lo >= hi || lo.is_nan() || hi.is_nan() {
                note = Some(format!(
                    "off scale: values beyond ±{AXIS_LIMIT:e}; axis limited to that{}",
                    note.map_or(String::new(), |n| format!("; {n}"))
                ));
                let lo = if lo.is_finite() {
                    lo.max(-AXIS_LIMIT)
                } else {
                    -AXIS_LIMIT
                };
                let hi = if hi.is_finite() {
                    hi.min(AXIS_LIMIT)
                } else {
                    AXIS_LIMIT
                };
                if lo < hi {
                    (lo, hi)
                } else {
                    (-AXIS_LIMIT, AXIS_LIMIT)
                }
            } else {
                (lo, hi)
            };
        let mut chart = ChartBuilder::on(&area)
            .margin(10)
            .x_label_area_size(if is_last { 40 } else { 25 })
            .y_label_area_size(80)
            .build_cartesian_2d(x_range, lo..hi)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(if is_last { "t (s)" } else { "" })
            .y_desc(panel.y_label.as_str())
            .label_style((FONT, 14))
            .light_line_style(RGBColor(238, 238, 238))
            .draw()
            .map_err(e)?;
        markers(&mut chart, fig, lo, hi).map_err(e)?;
        for s in &panel.series {
            let c = s.color;
            // Clip to the view so off-scale spikes draw as a line to the border.
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .map(|&(t, v)| (t, v.clamp(lo, hi)))
                .collect();
            let width = if s.dashed { 1 } else { 2 };
            let drawn = if s.dashed {
                chart.draw_series(DashedLineSeries::new(pts, 8, 5, c.stroke_width(width)))
            } else {
                chart.draw_series(LineSeries::new(pts, c.stroke_width(width)))
            }
            .map_err(e)?;
            if !s.label.is_empty() {
                drawn.label(s.label.as_str()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(width))
                });
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 14))
            .draw()
            .map_err(e)?;
        if let Some(note) = note {
            area.draw(&Text::new(
                note,
                (100, 16),
                (FONT, 13).into_font().color(&RED),
            ))
            .map_err(e)?;
        }
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Something drawn into a PNG and an SVG of a given size.
pub trait Drawable {
    fn size(&self) -> (u32, u32);
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static;
}

impl Drawable for Figure {
    fn size(&self) -> (u32, u32) {
        (WIDTH, PANEL_HEIGHT * self.panels.len() as u32 + 40)
    }
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        draw(root, self)
    }
}

/// Writes `stem.png` and `stem.svg` (each through a temporary file and a rename).
pub fn write<T: Drawable>(fig: &T, stem: &Path) -> Result<()> {
    register_font();
    let (w, h) = fig.size();
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    // Drawn in memory, encoded, and written like every other output (atomically).
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        fig.draw_on(root)?;
    }
    let mut bytes = Vec::new();
    image::codecs::png::PngEncoder::new(&mut bytes)
        .write_image(&rgb, w, h, image::ColorType::Rgb8)
        .map_err(|e| anyhow!("cannot encode {}: {e}", png.display()))?;
    crate::report::write_atomic(&png, &bytes)?;
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, (w, h)).into_drawing_area();
        fig.draw_on(root)?;
    }
    crate::report::write_atomic(&svg, text.as_bytes())?;
    Ok(())
}

fn series(
    traj: &Trajectory,
    label: &str,
    color: usize,
    f: impl Fn(&ftafc::Sample) -> f64,
) -> Series {
    Series {
        label: label.to_string(),
        points: traj.samples.iter().map(|s| (s.t, f(s))).collect(),
        color: COLORS[color % COLORS.len()],
        dashed: false,
    }
}

fn bound(traj: &Trajectory, label: &str, f: impl Fn(&ftafc::Sample) -> f64) -> Series {
    Series {
        label: label.to_string(),
        points: traj.samples.iter().map(|s| (s.t, f(s))).collect(),
        color: BOUND,
        dashed: true,
    }
}

/// A zero-order hold drawn as steps: each row's value held until the next row.
fn steps(traj: &Trajectory, f: impl Fn(&ftafc::Sample) -> f64) -> Vec<(f64, f64)> {
    let mut pts = Vec::with_capacity(2 * traj.samples.len());
    for w in traj.samples.windows(2) {
        pts.push((w[0].t, f(&w[0])));
        pts.push((w[1].t, f(&w[0])));
    }
    if let Some(s) = traj.samples.last() {
        pts.push((s.t, f(s)));
    }
    pts
}

/// The curves of the input panel: `u`, and for a sampled run the held `u` as steps, the
/// command where the actuator clips it, and the actuator's limits.
fn input_series(traj: &Trajectory) -> Vec<Series> {
    let Some(imp) = &traj.options.implementation else {
        return vec![series(traj, "u", 1, |s| s.u)];
    };
    let mut out = vec![Series {
        label: format!("u applied (held, Ts = {} s)", imp.sample_time),
        points: steps(traj, |s| s.u),
        color: COLORS[1],
        dashed: false,
    }];
    if imp.limits_input() {
        let share = traj.sampled.map_or(0.0, |s| s.saturated_fraction());
        out.push(Series {
            label: "u_cmd (controller)".into(),
            points: steps(traj, |s| s.u_cmd),
            color: COLORS[0],
            dashed: true,
        });
        for (i, lim) in [imp.u_min, imp.u_max].into_iter().enumerate() {
            if let Some(v) = lim {
                out.push(bound(
                    traj,
                    &if i == 0 {
                        format!(
                            "u_min/u_max: saturated in {:.1} % of samples",
                            100.0 * share
                        )
                    } else {
                        String::new()
                    },
                    move |_| v,
                ));
            }
        }
    }
    out
}

/// The figures of a run, by kind: `(kind, figure)`. Kinds are the file names of
/// `ftafc run`; `reproduce` prefixes them with the paper's figure numbers.
pub fn figures(
    traj: &Trajectory,
    name: &str,
    stiffness: Option<&[(f64, f64)]>,
) -> Vec<(&'static str, Figure)> {
    let n = traj.n;
    let t0 = traj.design.performance().t0();
    // The time axis covers the horizon, or what was computed of a stopped run.
    let t_end = match &traj.stop {
        None => traj.options.t_end,
        Some(r) => traj
            .samples
            .last()
            .map_or(0.0, |s| s.t)
            .max(if r.t().is_finite() { r.t() } else { 0.0 })
            .max(1e-9),
    };
    let stop = traj
        .stop
        .as_ref()
        .map(|r| (r.t(), r.kind().replace('_', " ")));
    let kc = traj.design.k_c().to_vec();
    let fig = |title: String, panels: Vec<Panel>| Figure {
        title,
        panels,
        t0,
        t_end,
        stop: stop.clone(),
    };
    let mut out = vec![
        (
            "tracking_error",
            fig(
                format!("{name}: tracking error z1 = x1 - y_d in the funnel ±mu(t)"),
                vec![Panel {
                    y_label: "z1".into(),
                    series: vec![
                        series(traj, "z1", 0, |s| s.z[0]),
                        bound(traj, "±mu(t)", |s| s.mu),
                        bound(traj, "", |s| -s.mu),
                    ],
                    log_y: false,
                }],
            ),
        ),
        (
            "transformed_error",
            fig(
                format!("{name}: transformed error e = tan(pi z1 / (2 mu))"),
                vec![Panel {
                    y_label: "e".into(),
                    series: vec![series(traj, "e", 0, |s| s.e)],
                    log_y: false,
                }],
            ),
        ),
        (
            "states",
            fig(
                format!("{name}: states and constraints ±k_ci"),
                (0..n)
                    .map(|i| {
                        let k = kc[i];
                        let mut s = vec![series(traj, &format!("x{}", i + 1), i, move |s| s.x[i])];
                        if i == 0 {
                            let mut r = series(traj, "y_d", 3, |s| s.yd);
                            r.dashed = true;
                            s.push(r);
                        }
                        s.push(bound(traj, &format!("±k_c{} = ±{k}", i + 1), move |_| k));
                        s.push(bound(traj, "", move |_| -k));
                        Panel {
                            y_label: format!("x{}", i + 1),
                            series: s,
                            log_y: false,
                        }
                    })
                    .collect(),
            ),
        ),
        (
            "adaptive_parameters",
            fig(
                format!("{name}: adaptive parameters thetahat_i"),
                vec![Panel {
                    y_label: "thetahat".into(),
                    series: (0..n)
                        .map(|i| {
                            series(traj, &format!("thetahat{}", i + 1), i, move |s| s.theta[i])
                        })
                        .collect(),
                    log_y: false,
                }],
            ),
        ),
    ];
    let mut vc: Vec<Panel> = (0..n - 1)
        .map(|i| Panel {
            y_label: format!("alpha{}", i + 1),
            series: vec![series(traj, &format!("alpha{}", i + 1), i, move |s| {
                s.alpha[i]
            })],
            log_y: false,
        })
        .collect();
    vc.push(Panel {
        y_label: "u".into(),
        series: input_series(traj),
        log_y: false,
    });
    if traj.nussbaum {
        out.push((
            "nussbaum_argument",
            fig(
                format!("{name}: Nussbaum argument zeta and gain N(zeta)"),
                vec![
                    Panel {
                        y_label: "zeta".into(),
                        series: vec![series(traj, "zeta", 4, |s| s.zeta)],
                        log_y: false,
                    },
                    Panel {
                        y_label: "N(zeta)".into(),
                        series: vec![series(
                            traj,
                            "N(zeta) = exp(zeta^2) cos(pi zeta / 2)",
                            5,
                            |s| s.nussbaum,
                        )],
                        log_y: false,
                    },
                ],
            ),
        ));
    }
    out.push((
        "virtual_control_and_input",
        fig(
            format!("{name}: virtual control(s) and control input u"),
            vc,
        ),
    ));
    if let Some(st) = stiffness {
        out.push((
            "stiffness",
            fig(
                format!("{name}: largest closed-loop Jacobian eigenvalue magnitude (1/s)"),
                vec![Panel {
                    y_label: "|lambda|max (1/s)".into(),
                    series: vec![Series {
                        label: "max |eig(J)|".into(),
                        points: st.to_vec(),
                        color: COLORS[0],
                        dashed: false,
                    }],
                    log_y: true,
                }],
            ),
        ));
    }
    out
}
