//! The figures of a run, or of several runs compared: built from what a run writes
//! (`trajectory.csv`, `summary.json`, `conditioning.csv`), so `ftafc plot` redraws the figures of
//! a past run exactly as `ftafc run` drew them, and `ftafc compare` overlays runs.

pub mod axis;
mod draw;
pub mod sweep;
pub mod tune;

pub use draw::{
    COLORS, Drawable, FONT, Figure, Formats, Look, Panel, Series, Style, font_face_css, html, svg,
    write,
};

use anyhow::{Context, Result, anyhow, bail};
use draw::{BOUND, Marker, STOP};
use ftafc::output::Signal;
use ftafc::summary::Summary;
use std::path::Path;

/// How the figures are drawn and written: the command line's `--style`, `--columns` and
/// `--format`, each over the scenario's `[figures]` table.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct FigureArgs {
    /// Look of the figures: `screen` (the report's: 1100 px wide, titled, legend and notes
    /// beside each panel) or `paper` (a journal's: 3.5 in or 7.16 in wide, 8-9 pt text, no
    /// title, notes in figures/captions.md). Default: the scenario's [figures] style, else
    /// screen.
    #[arg(long, value_enum)]
    pub style: Option<StyleArg>,
    /// Width of `paper` figures in journal columns: 1 (3.5 in) or 2 (7.16 in). Default: the
    /// scenario's [figures] columns, else 1.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub columns: Option<u8>,
    /// Formats written, comma-separated: svg, png, pdf. Default: the scenario's [figures]
    /// format, else svg.
    #[arg(long, value_parser = Formats::parse)]
    pub format: Option<Formats>,
}

/// `--style`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum StyleArg {
    Screen,
    Paper,
}

impl FigureArgs {
    /// The look and formats: each flag given, else the `[figures]` table's key, else the
    /// default (screen, svg).
    pub fn resolve(&self, cfg: &ftafc::scenario::FiguresConfig) -> (Look, Formats) {
        use ftafc::scenario::{FigureColumns, FigureFormat, FigureStyle};
        let paper = match self.style {
            Some(s) => s == StyleArg::Paper,
            None => cfg.style == Some(FigureStyle::Paper),
        };
        let two = match self.columns {
            Some(c) => c == 2,
            None => cfg.columns == Some(FigureColumns::Two),
        };
        let look = if paper {
            Look::Paper { two_columns: two }
        } else {
            Look::Screen
        };
        let formats = self.format.unwrap_or_else(|| match &cfg.format {
            Some(list) if !list.is_empty() => Formats {
                svg: list.contains(&FigureFormat::Svg),
                png: list.contains(&FigureFormat::Png),
                pdf: list.contains(&FigureFormat::Pdf),
            },
            _ => Formats::default(),
        });
        (look, formats)
    }
}

/// The figures a run has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    TrackingError,
    TransformedError,
    States,
    AdaptiveParameters,
    NussbaumArgument,
    VirtualControlAndInput,
    Stiffness,
}

impl Kind {
    /// Every kind, in the order of the paper's figures.
    pub const ALL: [Kind; 7] = [
        Kind::TrackingError,
        Kind::TransformedError,
        Kind::States,
        Kind::AdaptiveParameters,
        Kind::NussbaumArgument,
        Kind::VirtualControlAndInput,
        Kind::Stiffness,
    ];

    /// The file stem `ftafc run` writes it under.
    pub fn stem(self) -> &'static str {
        match self {
            Kind::TrackingError => "tracking_error",
            Kind::TransformedError => "transformed_error",
            Kind::States => "states",
            Kind::AdaptiveParameters => "adaptive_parameters",
            Kind::NussbaumArgument => "nussbaum_argument",
            Kind::VirtualControlAndInput => "virtual_control_and_input",
            Kind::Stiffness => "stiffness",
        }
    }
}

/// What the figures show of one run: its columns and what `summary.json` says about it.
#[derive(Clone, Debug)]
pub struct RunData {
    /// The scenario's name.
    pub name: String,
    /// The name in a comparison's legend (the name, made unique).
    pub label: String,
    columns: Vec<String>,
    /// Column-major values.
    values: Vec<Vec<f64>>,
    pub n: usize,
    pub t0: f64,
    /// The horizon, or what was computed of a stopped run.
    pub t_end: f64,
    /// Where and why the run stopped.
    pub stop: Option<(f64, String)>,
    pub k_c: Vec<f64>,
    pub state_names: Vec<String>,
    pub units: Vec<String>,
    pub input_name: String,
    pub input_unit: String,
    /// `[implementation]`: sample time, `u_min`, `u_max`, whether the actuator limits `u`.
    pub sampled: Option<(f64, Option<f64>, Option<f64>, bool)>,
    pub saturated_fraction: Option<f64>,
    /// `max_abs_u` of `summary.json`: the largest `|u|` the run saw (between rows too).
    pub max_abs_u: Option<f64>,
    /// `(t, max |eig(J)|)` along the run, from `conditioning.csv`.
    pub stiffness: Option<Vec<(f64, f64)>>,
}

/// `DIR/summary.json`, read as a [`Summary`]; an error names the file, line and column.
pub fn read_summary(dir: &Path) -> Result<Summary> {
    let f = dir.join("summary.json");
    Summary::from_json(&crate::read(&f)?)
        .map_err(|e| anyhow!("{}: not a summary of ftafc run: {e}", f.display()))
}

fn parse_csv(text: &str, what: &str) -> Result<(Vec<String>, Vec<Vec<f64>>)> {
    let mut lines = text.lines();
    let header = crate::csv::owned_fields(lines.next().ok_or_else(|| anyhow!("{what}: empty"))?);
    let mut cols = vec![Vec::new(); header.len()];
    for (i, l) in lines.enumerate() {
        let f = crate::csv::fields(l);
        if f.len() != header.len() {
            bail!(
                "{what}:{}: {} fields, expected {}",
                i + 2,
                f.len(),
                header.len()
            );
        }
        for (c, v) in cols.iter_mut().zip(f) {
            c.push(v.parse::<f64>().with_context(|| {
                format!(
                    "{what}:{}: not a number: {}",
                    i + 2,
                    ftafc::value::Cut(&v, 60)
                )
            })?);
        }
    }
    Ok((header, cols))
}

impl RunData {
    /// From the texts of `trajectory.csv` and `conditioning.csv` (optional) and `summary.json`
    /// as a value; `what` names the run in errors.
    pub fn new(
        csv: &str,
        summary: &Summary,
        conditioning: Option<&str>,
        what: &str,
    ) -> Result<RunData> {
        let (columns, values) = parse_csv(csv, &format!("{what}/trajectory.csv"))?;
        let p = &summary.parameters;
        let n = p.n;
        if !(2..=ftafc::MAX_ORDER).contains(&n) {
            bail!("{what}/summary.json: parameters.n = {n} is not an order ftafc supports");
        }
        let strings = |v: &[String], default: Vec<String>| -> Vec<String> {
            if v.len() == n { v.to_vec() } else { default }
        };
        let plant = &p.plant;
        let k_c = p.constraints.k.clone();
        if k_c.len() != n {
            bail!("{what}/summary.json: parameters.constraints.k must have {n} numbers");
        }
        let t_horizon = p.simulation.t_end;
        let stop = summary
            .stop_reason
            .as_ref()
            .map(|r| (r.t.unwrap_or(f64::NAN), r.kind.replace('_', " ")));
        let sampled = p
            .implementation
            .as_ref()
            .map(|imp| (imp.sample_time, imp.u_min, imp.u_max, imp.limits_input()));
        let stiffness = match conditioning {
            None => None,
            Some(text) => {
                let (h, c) = parse_csv(text, &format!("{what}/conditioning.csv"))?;
                let it = h.iter().position(|x| x == "t");
                let is = h.iter().position(|x| x == "max_abs_eig");
                match (it, is) {
                    (Some(a), Some(b)) => {
                        Some(c[a].iter().copied().zip(c[b].iter().copied()).collect())
                    }
                    _ => bail!("{what}/conditioning.csv: needs the columns t and max_abs_eig"),
                }
            }
        };
        let mut d = RunData {
            name: summary.scenario.clone(),
            label: String::new(),
            columns,
            values,
            n,
            t0: summary
                .t0
                .ok_or_else(|| anyhow!("{what}/summary.json: T0 is missing or not a number"))?,
            t_end: t_horizon,
            stop,
            k_c,
            state_names: strings(
                &plant.state_names,
                (1..=n).map(|i| Signal::X.column(i)).collect(),
            )
            .into_iter()
            .enumerate()
            // The default names typeset: x₁, not x1.
            .map(|(i, s)| {
                if s == Signal::X.column(i + 1) {
                    indexed("x", i + 1)
                } else {
                    s
                }
            })
            .collect(),
            units: strings(&plant.units, vec![String::new(); n]),
            input_name: plant.input_name.clone(),
            input_unit: plant.input_unit.clone(),
            sampled,
            saturated_fraction: summary.saturated_fraction,
            max_abs_u: summary.max_abs_u,
            stiffness,
        };
        d.label = d.name.clone();
        for c in ["t", "z1", "mu", "e", "u", "yd"] {
            if d.col(c).is_none() {
                bail!("{what}/trajectory.csv: no column {c}");
            }
        }
        // Times finite and increasing: a NaN or a step back would draw lines back across the
        // figure.
        let t = d.col("t").unwrap_or(&[]);
        if t.first().is_some_and(|v| !v.is_finite()) {
            bail!("{what}/trajectory.csv:2: t = {} is not finite", t[0]);
        }
        for (i, w) in t.windows(2).enumerate() {
            if !w[1].is_finite() || w[1] <= w[0] {
                bail!(
                    "{what}/trajectory.csv:{}: t = {} after t = {}: times must be finite and increasing",
                    i + 3,
                    w[1],
                    w[0]
                );
            }
        }
        // The time axis covers the horizon, or what was computed of a stopped run.
        if let Some((ts, _)) = &d.stop {
            let last = d.col("t").and_then(|t| t.last().copied()).unwrap_or(0.0);
            d.t_end = last.max(if ts.is_finite() { *ts } else { 0.0 }).max(1e-9);
        }
        Ok(d)
    }

    /// From a run folder: `trajectory.csv`, `summary.json`, and `conditioning.csv` if present.
    pub fn load(dir: &Path) -> Result<RunData> {
        let read = |f: &str| crate::read(&dir.join(f));
        let csv = read("trajectory.csv")?;
        let summary = read_summary(dir)?;
        let cond = crate::read(&dir.join("conditioning.csv")).ok();
        RunData::new(&csv, &summary, cond.as_deref(), &dir.display().to_string())
    }

    /// A column by name.
    pub fn col(&self, name: &str) -> Option<&[f64]> {
        self.columns
            .iter()
            .position(|c| c == name)
            .map(|i| self.values[i].as_slice())
    }

    fn has(&self, name: &str) -> bool {
        self.col(name).is_some()
    }

    fn points(&self, name: &str) -> Vec<(f64, f64)> {
        match (self.col("t"), self.col(name)) {
            (Some(t), Some(v)) => t.iter().copied().zip(v.iter().copied()).collect(),
            _ => Vec::new(),
        }
    }

    fn map(&self, name: &str, f: impl Fn(f64) -> f64) -> Vec<(f64, f64)> {
        self.points(name)
            .into_iter()
            .map(|(t, v)| (t, f(v)))
            .collect()
    }

    fn constant(&self, v: f64) -> Vec<(f64, f64)> {
        match self.col("t") {
            Some(t) if !t.is_empty() => vec![(t[0], v), (*t.last().unwrap_or(&t[0]), v)],
            _ => Vec::new(),
        }
    }

    /// A zero-order hold drawn as steps: each row's value held until the next row.
    fn steps(&self, name: &str) -> Vec<(f64, f64)> {
        let p = self.points(name);
        let mut out = Vec::with_capacity(2 * p.len());
        for w in p.windows(2) {
            out.push(w[0]);
            out.push((w[1].0, w[0].1));
        }
        if let Some(l) = p.last() {
            out.push(*l);
        }
        out
    }

    /// `name (unit)`, or the name alone.
    fn with_unit(name: &str, unit: &str) -> String {
        if unit.is_empty() {
            name.to_string()
        } else {
            format!("{name} ({unit})")
        }
    }

    /// The label of state `i` (0-based): `theta (rad)`, or `x₁`.
    pub fn state(&self, i: usize) -> String {
        RunData::with_unit(&self.state_names[i], &self.units[i])
    }

    /// The label of the input: `tau (N m)`, or `u`.
    pub fn input(&self) -> String {
        RunData::with_unit(&self.input_name, &self.input_unit)
    }
}

/// Above this many points a curve is decimated ([`decimate`]).
const DECIMATE_ABOVE: usize = 50_000;
/// Time buckets of a decimated curve: four points each at most.
const DECIMATE_BUCKETS: usize = 5_000;

/// A curve of more than [`DECIMATE_ABOVE`] points reduced to the first, lowest, highest and last
/// point of each of [`DECIMATE_BUCKETS`] equal time buckets, in time order: at the figures'
/// width (1100 px, a bucket under a quarter of a pixel) it draws the same envelope, and a 1e6-row
/// run writes figures of megabytes instead of 74 MB. Shorter curves are kept as they are.
fn decimate(points: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    if points.len() <= DECIMATE_ABOVE {
        return points;
    }
    let (t0, t1) = (points[0].0, points[points.len() - 1].0);
    let width = (t1 - t0) / DECIMATE_BUCKETS as f64;
    if !width.is_finite() || width <= 0.0 {
        return points;
    }
    let bucket = |t: f64| (((t - t0) / width) as usize).min(DECIMATE_BUCKETS - 1);
    let mut out = Vec::with_capacity(4 * DECIMATE_BUCKETS);
    let mut i = 0;
    while i < points.len() {
        let b = bucket(points[i].0);
        let start = i;
        let (mut lo, mut hi) = (i, i);
        while i < points.len() && bucket(points[i].0) == b {
            if points[i].1 < points[lo].1 {
                lo = i;
            }
            if points[i].1 > points[hi].1 {
                hi = i;
            }
            i += 1;
        }
        let mut keep = [start, lo, hi, i - 1];
        keep.sort_unstable();
        let mut last = usize::MAX;
        for k in keep {
            if k != last {
                out.push(points[k]);
                last = k;
            }
        }
    }
    out
}

/// `name` with the index `i` in subscript digits: `α₁`, `x₂`.
pub fn indexed(name: &str, i: usize) -> String {
    let sub: String = i
        .to_string()
        .chars()
        .filter_map(|c| c.to_digit(10).and_then(|d| char::from_u32(0x2080 + d)))
        .collect();
    format!("{name}{sub}")
}

/// `θ̂` (theta with a combining circumflex): the adaptive parameters' symbol.
pub const THETA_HAT: &str = "\u{3b8}\u{302}";

fn series(label: impl Into<String>, points: Vec<(f64, f64)>, color: usize) -> Series {
    let points = decimate(points);
    Series {
        label: label.into(),
        points,
        color: COLORS[color % COLORS.len()],
        style: Style::Solid,
        bound: false,
        context: false,
    }
}

fn bound(label: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
    let points = decimate(points);
    Series {
        label: label.into(),
        points,
        color: BOUND,
        style: Style::Dashed,
        bound: true,
        context: false,
    }
}

fn panel(y_label: impl Into<String>, series: Vec<Series>) -> Panel {
    Panel {
        y_label: y_label.into(),
        series,
        log_y: false,
        keys: Vec::new(),
        note: None,
        robust: true,
    }
}

/// The curves of the input panel: `u`, and for a sampled run the held `u` as steps, the
/// command where the actuator clips it, and the actuator's limits.
fn input_series(r: &RunData) -> Vec<Series> {
    let u = r.input_name.clone();
    let Some((ts, lo, hi, limits)) = r.sampled else {
        return vec![series(u, r.points("u"), 1)];
    };
    let mut out = vec![series(
        format!("{u} applied (held, T_{{s}} = {ts} s)"),
        r.steps("u"),
        1,
    )];
    if limits && r.has(Signal::UCmd.stem()) {
        let share = r.saturated_fraction.unwrap_or(0.0);
        let mut c = series(
            format!("{u}_{{cmd}} (controller)"),
            r.steps(Signal::UCmd.stem()),
            0,
        );
        c.style = Style::Dashed;
        // The applied input sets the axis; a command far beyond the actuator's limits is
        // clipped at it and reported off scale.
        c.context = true;
        out.push(c);
        let mut first = true;
        for v in [lo, hi].into_iter().flatten() {
            out.push(bound(
                if first {
                    format!(
                        "{u}_{{min}}/{u}_{{max}}: saturated in {:.1} % of samples",
                        100.0 * share
                    )
                } else {
                    String::new()
                },
                r.constant(v),
            ));
            first = false;
        }
    }
    out
}

/// `±k_{ci} = ±v`: the legend of the constraint on state `i` (1-based).
fn constraint_label(i: usize, k: f64) -> String {
    format!("±k_{{c{i}}} = ±{}", axis::value(k))
}

/// The panels of one figure of one run (`None` where the run has no such figure), with what
/// the figure shows (its title and caption).
fn panels(r: &RunData, kind: Kind) -> Option<(String, Vec<Panel>)> {
    let n = r.n;
    let x1 = &r.state_names[0];
    let u1 = &r.units[0];
    let z1 = RunData::with_unit(&format!("z₁ = {x1} − y_{{d}}"), u1);
    Some(match kind {
        Kind::TrackingError => {
            let mut log = panel(
                RunData::with_unit("|z₁|", u1),
                vec![
                    series("|z₁|", r.map("z1", f64::abs), 0),
                    bound("μ(t)", r.points("mu")),
                ],
            );
            log.log_y = true;
            (
                format!("tracking error {z1} in the funnel ±μ(t); below, |z₁| on a log axis"),
                vec![
                    Panel {
                        robust: false,
                        ..panel(
                            z1.clone(),
                            vec![
                                series("z₁", r.points("z1"), 0),
                                bound("±μ(t)", r.points("mu")),
                                bound("", r.map("mu", |v| -v)),
                            ],
                        )
                    },
                    log,
                ],
            )
        }
        Kind::TransformedError => (
            "transformed error e = tan(πz₁ / (2μ))".into(),
            vec![panel("e", vec![series("e", r.points("e"), 0)])],
        ),
        Kind::States => (
            "states and constraints ±k_{ci}".into(),
            (0..n)
                .map(|i| {
                    let k = r.k_c[i];
                    let x = indexed("x", i + 1);
                    let name = if r.state_names[i] == x {
                        x.clone()
                    } else {
                        format!("{} = {x}", r.state_names[i])
                    };
                    let mut s = vec![series(name, r.points(&Signal::X.column(i + 1)), i)];
                    if i == 0 {
                        let mut yd = series("y_{d}", r.points("yd"), 3);
                        yd.style = Style::Dashed;
                        s.push(yd);
                    }
                    s.push(bound(constraint_label(i + 1, k), r.constant(k)));
                    s.push(bound("", r.constant(-k)));
                    Panel {
                        robust: false,
                        ..panel(r.state(i), s)
                    }
                })
                .collect(),
        ),
        Kind::AdaptiveParameters => (
            format!("adaptive parameters {THETA_HAT}_{{i}}"),
            vec![panel(
                THETA_HAT,
                (0..n)
                    .map(|i| {
                        let c = Signal::Theta.column(i + 1);
                        series(indexed(THETA_HAT, i + 1), r.points(&c), i)
                    })
                    .collect(),
            )],
        ),
        Kind::NussbaumArgument => {
            if !r.has(Signal::Zeta.stem()) {
                return None;
            }
            (
                "Nussbaum argument ζ and gain N(ζ)".into(),
                vec![
                    panel("ζ", vec![series("ζ", r.points(Signal::Zeta.stem()), 4)]),
                    panel(
                        "N(ζ)",
                        vec![series("N(ζ) = exp(ζ²) cos(πζ / 2)", r.points("N"), 5)],
                    ),
                ],
            )
        }
        Kind::VirtualControlAndInput => {
            let mut v: Vec<Panel> = (0..n - 1)
                .map(|i| {
                    let a = indexed("α", i + 1);
                    let k = r.k_c[i + 1];
                    let unit = &r.units[i + 1];
                    panel(
                        RunData::with_unit(&a, unit),
                        vec![
                            series(a.clone(), r.points(&Signal::Alpha.column(i + 1)), i),
                            bound(constraint_label(i + 2, k), r.constant(k)),
                            bound("", r.constant(-k)),
                        ],
                    )
                })
                .collect();
            let mut up = panel(r.input(), input_series(r));
            // The output rows can miss the peak of u between them: say what the run saw.
            let rows = r
                .col("u")
                .map_or(0.0, |u| u.iter().fold(0.0f64, |a, v| a.max(v.abs())));
            if let Some(m) = r.max_abs_u
                && m > 1.01 * rows
            {
                up.note = Some(format!(
                    "between output rows |{}| reaches {} (max_abs_u of summary.json); the rows peak at {}",
                    r.input_name,
                    axis::value(m),
                    axis::value(rows)
                ));
            }
            v.push(up);
            ("virtual control(s) and control input".into(), v)
        }
        Kind::Stiffness => {
            let st = r.stiffness.as_ref()?;
            let mut p = panel(
                "max |λ(J)| (1/s)",
                vec![series("max |λ(J)|", st.clone(), 0)],
            );
            p.log_y = true;
            (
                "largest magnitude |λ(J)| of an eigenvalue of the closed loop's Jacobian J (1/s)"
                    .into(),
                vec![p],
            )
        }
    })
}

/// The label of the `T0` marker.
fn t0_label(t0: f64) -> String {
    format!("T₀ = {} s", axis::value(t0))
}

/// The markers of a run: `T0` (dotted, unlike every bound) and, for a stopped run, where it
/// stopped.
fn markers(r: &RunData, label_prefix: &str) -> Vec<Marker> {
    let mut m = vec![Marker {
        t: r.t0,
        label: format!("{label_prefix}{}", t0_label(r.t0)),
        color: BOUND,
        style: Style::Dotted,
    }];
    if let Some((t, why)) = &r.stop {
        m.push(Marker {
            t: *t,
            label: format!("{label_prefix}stopped at t = {} s: {why}", axis::value(*t)),
            color: STOP,
            style: Style::Solid,
        });
    }
    m
}

/// The figures of one run, by kind, in the look `look`.
pub fn figures(r: &RunData, look: Look) -> Vec<(Kind, Figure)> {
    Kind::ALL
        .iter()
        .filter_map(|&k| {
            let (title, panels) = panels(r, k)?;
            Some((
                k,
                Figure {
                    title: format!("{}: {title}", r.name),
                    caption: title,
                    panels,
                    t_end: r.t_end,
                    markers: markers(r, ""),
                    look,
                },
            ))
        })
        .collect()
}

/// The figures of several runs overlaid: each run in its own colour, named in the legend by
/// its label; bounds drawn dashed in the run's colour and named once as a style key.
pub fn compare(runs: &[RunData], look: Look) -> Vec<(Kind, Figure)> {
    let names: Vec<&str> = runs.iter().map(|r| r.label.as_str()).collect();
    let t_end = runs.iter().map(|r| r.t_end).fold(0.0, f64::max);
    let mut out = Vec::new();
    for &kind in &Kind::ALL {
        let per: Vec<(usize, (String, Vec<Panel>))> = runs
            .iter()
            .enumerate()
            .filter_map(|(i, r)| panels(r, kind).map(|p| (i, p)))
            .collect();
        let Some((_, (title, first))) = per.first() else {
            continue;
        };
        let count = per.iter().map(|(_, (_, p))| p.len()).max().unwrap_or(0);
        let mut merged: Vec<Panel> = (0..count)
            .map(|k| Panel {
                y_label: first.get(k).map_or(String::new(), |p| p.y_label.clone()),
                series: Vec::new(),
                log_y: first.get(k).is_some_and(|p| p.log_y),
                keys: Vec::new(),
                note: None,
                robust: first.get(k).is_none_or(|p| p.robust),
            })
            .collect();
        for (i, (_, ps)) in &per {
            let color = COLORS[*i % COLORS.len()];
            for (k, p) in ps.iter().enumerate() {
                let m = &mut merged[k];
                let mut named = false;
                for s in &p.series {
                    let mut s = s.clone();
                    if s.style == Style::Dashed && !s.bound {
                        // A dashed curve that is not a bound (the reference y_d, the command
                        // u_cmd): its own entry in the run's colour, so that its swatch is
                        // not the bounds' key; drawn once where runs share it exactly.
                        // (Named then for no run.)
                        if let Some(o) = m
                            .series
                            .iter_mut()
                            .find(|o| o.style == Style::Dashed && !o.bound && o.points == s.points)
                        {
                            o.label = s.label.clone();
                            continue;
                        }
                        s.label = format!("{} ({})", s.label, runs[*i].label);
                    } else if s.style == Style::Dashed {
                        if !s.label.is_empty() {
                            let key = format!("dashed: {}", s.label);
                            if !m.keys.iter().any(|(l, _)| *l == key) {
                                m.keys.push((key, Style::Dashed));
                            }
                        }
                        s.label = String::new();
                    } else if named {
                        s.label = String::new();
                    } else {
                        s.label = runs[*i].label.clone();
                        named = true;
                    }
                    s.color = color;
                    m.series.push(s);
                }
            }
        }
        let mut marks: Vec<Marker> = Vec::new();
        for r in runs {
            for mut m in markers(r, &format!("{}: ", r.label)) {
                if m.style == Style::Dotted
                    && let Some(prev) = marks
                        .iter_mut()
                        .find(|p| p.t == m.t && p.style == Style::Dotted)
                {
                    // One T0 line for every run that shares it.
                    if !prev.label.starts_with("T₀") {
                        prev.label = t0_label(m.t);
                    }
                    continue;
                }
                if m.style == Style::Solid {
                    m.color = STOP;
                }
                marks.push(m);
            }
        }
        out.push((
            kind,
            Figure {
                title: format!("{} runs compared: {title}", names.len()),
                caption: format!(
                    "{} runs compared ({}): {title}",
                    names.len(),
                    names.join(", ")
                ),
                panels: merged,
                t_end,
                markers: marks,
                look,
            },
        ));
    }
    out
}

/// Gives every run a distinct legend label: its scenario name, with its folder's name where
/// two runs share a name (and a number where they share that too).
pub fn label_runs(runs: &mut [RunData], dirs: &[&Path]) {
    for i in 0..runs.len() {
        let dup = runs
            .iter()
            .enumerate()
            .any(|(j, r)| j != i && r.name == runs[i].name);
        runs[i].label = if dup {
            let last = dirs[i].file_name().map_or_else(
                || dirs[i].display().to_string(),
                |f| f.to_string_lossy().into_owned(),
            );
            format!("{} ({last})", runs[i].name)
        } else {
            runs[i].name.clone()
        };
    }
    // Still equal (the same folder twice): number them.
    for i in 0..runs.len() {
        if runs[..i].iter().any(|r| r.label == runs[i].label) {
            runs[i].label = format!("{} #{}", runs[i].label, i + 1);
        }
    }
}

/// Writes every figure into `dir` as `<stem>.svg` (and `.png`, `.pdf` as `formats` asks),
/// the stem from `name`, and `captions.md`: one caption per figure written, in the order of
/// `figs`.
pub fn write_all(
    figs: &[(Kind, Figure)],
    dir: &Path,
    formats: Formats,
    name: impl Fn(Kind) -> Option<String>,
) -> Result<()> {
    use rayon::prelude::*;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    // Each figure is drawn, rendered and written on its own (the PNG rendering is most of a
    // run's time after its simulation), on every core; the bytes do not depend on the order.
    let jobs: Vec<(&Figure, String)> = figs
        .iter()
        .filter_map(|(k, f)| name(*k).map(|stem| (f, stem)))
        .collect();
    let results: Vec<Result<()>> = jobs
        .par_iter()
        .map(|(f, stem)| write(*f, &dir.join(stem), formats))
        .collect();
    results.into_iter().collect::<Result<()>>()?;
    let captions: Vec<(String, String)> = jobs
        .iter()
        .map(|(f, stem)| (stem.clone(), f.caption_text()))
        .collect();
    crate::files::write_atomic(&dir.join("captions.md"), captions_md(&captions).as_bytes())
}

/// `captions.md`: a heading per figure (its file stem) and its caption, sub- and
/// superscripts as HTML.
pub fn captions_md(captions: &[(String, String)]) -> String {
    let mut md = String::from(
        "# Figure captions\n\nOne caption per figure: what is drawn, what lies off its axes (the \
         extreme each curve reaches), and what the output rows do not show.\n",
    );
    for (stem, c) in captions {
        md.push_str(&format!("\n## {stem}\n\n{}\n", html(c)));
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The figures of Example 1 (4 s) and of a sampled run with limits, from the files a run
    /// writes.
    fn runs() -> Vec<RunData> {
        let ex1 = include_str!("../../../../examples/paper-example-1.toml")
            .replace("t_end = 20.0", "t_end = 4.0");
        let board = include_str!("../../../../examples/board-1khz.toml")
            .replace("t_end = 20.0", "t_end = 1.0");
        [ex1, board]
            .iter()
            .map(|text| {
                let scn = ftafc::scenario::load(text, "test.toml").unwrap();
                let traj = scn.simulate().unwrap();
                let csv = ftafc::output::csv(&traj);
                let summary = ftafc::summary::Summary::of(&scn, &traj, 0.0);
                RunData::new(&csv, &summary, None, "test").unwrap()
            })
            .collect()
    }

    /// In every panel of every figure (of one run and of runs compared, in both looks), the
    /// legend swatches of distinct entries differ in colour or in line style (solid, dashed,
    /// dotted), and every label names a distinct thing.
    #[test]
    fn legend_swatches_of_distinct_series_differ() {
        let mut rs = runs();
        let mut checked = 0;
        let mut figs: Vec<Figure> = Vec::new();
        for look in [Look::Screen, Look::Paper { two_columns: false }] {
            for r in &rs {
                figs.extend(figures(r, look).into_iter().map(|(_, f)| f));
            }
        }
        rs[1].label = "board".into();
        figs.extend(compare(&rs, Look::Screen).into_iter().map(|(_, f)| f));
        for f in &figs {
            let layout = f.layout();
            for plan in &layout.plans {
                let e = &plan.legend;
                for (i, a) in e.iter().enumerate() {
                    for b in &e[..i] {
                        assert_ne!(a.label, b.label, "{}: two entries {:?}", f.title, a.label);
                        assert!(
                            a.color != b.color || a.style != b.style,
                            "{}: {:?} and {:?} have the same swatch",
                            f.title,
                            a.label,
                            b.label
                        );
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 40, "{checked} pairs");
    }

    /// No drawn piece of a curve lies outside its axis, and every curve that leaves the axis
    /// (a point beyond it) is in the figure's caption with the extreme it reaches, in every
    /// figure of both runs; the caption says what is drawn first.
    #[test]
    fn captions_name_what_lies_off_the_axis() {
        let rs = runs();
        let mut off = 0;
        for r in &rs {
            for (_, f) in figures(r, Look::Paper { two_columns: false }) {
                let c = f.caption_text();
                let layout = f.layout();
                for (p, plan) in f.panels.iter().zip(&layout.plans) {
                    if p.log_y {
                        continue;
                    }
                    for s in p.series.iter().filter(|s| !s.bound) {
                        let (segs, exc) = axis::clip(&s.points, plan.lo, plan.hi);
                        for q in segs.iter().flatten() {
                            assert!(q.1 >= plan.lo && q.1 <= plan.hi, "{}: {q:?}", f.title);
                        }
                        let beyond = s.points.iter().any(|q| q.1 > plan.hi || q.1 < plan.lo);
                        assert_eq!(beyond, !exc.is_empty(), "{}: {}", f.title, s.label);
                        if beyond {
                            let name = if s.label.is_empty() {
                                "curve"
                            } else {
                                &s.label
                            };
                            assert!(
                                c.contains(&format!("{name} up to"))
                                    || c.contains(&format!("{name} down to")),
                                "{}: {c}",
                                s.label
                            );
                            off += 1;
                        }
                    }
                }
            }
        }
        assert!(off >= 3, "{off} curves off their axes");
        let figs = figures(&rs[0], Look::Paper { two_columns: false });
        let (_, ap) = figs
            .iter()
            .find(|(k, _)| *k == Kind::AdaptiveParameters)
            .unwrap();
        let c = ap.caption_text();
        assert!(c.starts_with("Adaptive parameters θ̂_{i}."), "{c}");
        let md = captions_md(&[("adaptive_parameters".into(), c)]);
        assert!(md.contains("θ̂<sub>i</sub>"), "{md}");
    }

    /// A million-point curve keeps its ends, its global extremes and its order in at most four
    /// points per bucket; a short curve is untouched.
    #[test]
    fn decimation_keeps_the_envelope() {
        let n = 1_000_000;
        let pts: Vec<(f64, f64)> = (0..n)
            .map(|i| {
                let t = i as f64 * 1e-5;
                (t, (37.0 * t).sin() + if i == 123_457 { 5.0 } else { 0.0 })
            })
            .collect();
        let d = decimate(pts.clone());
        assert!(
            d.len() <= 4 * DECIMATE_BUCKETS && d.len() >= DECIMATE_BUCKETS,
            "{}",
            d.len()
        );
        assert_eq!((d[0], d[d.len() - 1]), (pts[0], pts[n - 1]));
        assert!(d.windows(2).all(|w| w[1].0 > w[0].0));
        let max = |v: &[(f64, f64)]| v.iter().fold(f64::MIN, |a, p| a.max(p.1));
        let min = |v: &[(f64, f64)]| v.iter().fold(f64::MAX, |a, p| a.min(p.1));
        assert_eq!((max(&d), min(&d)), (max(&pts), min(&pts)));
        assert!(d.contains(&pts[123_457]), "the spike survives");
        let short: Vec<(f64, f64)> = pts[..DECIMATE_ABOVE].to_vec();
        assert_eq!(decimate(short.clone()), short);
    }
}
