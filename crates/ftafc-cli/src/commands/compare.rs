//! `ftafc compare DIR...`: several runs overlaid, and their metrics side by side.

use crate::figures::{self, RunData};
use crate::files;
use anyhow::{Result, bail};
use ftafc::metrics::MetricValue;
use ftafc::summary::Summary;
use std::path::Path;

/// One row of `compare.csv`: its name and its value in a run's summary.
type MetricRow = (String, Box<dyn Fn(&Summary) -> MetricValue>);

/// The metrics of `compare.csv`, for plants of order up to `n`.
fn metric_rows(n: usize) -> Vec<MetricRow> {
    use MetricValue::{Count, Flag, Name, Num};
    let row = |name: &str, f: Box<dyn Fn(&Summary) -> MetricValue>| (name.to_string(), f);
    let mut v: Vec<MetricRow> = vec![
        row(
            "status",
            Box::new(|s| {
                Name(Some(
                    if s.completed() {
                        "completed"
                    } else {
                        "stopped"
                    }
                    .into(),
                ))
            }),
        ),
        row("T0", Box::new(|s| Num(s.t0))),
        row("mu_t0", Box::new(|s| Num(s.mu_t0))),
        row("funnel_held", Box::new(|s| Flag(Some(s.funnel_held)))),
        row("settled", Box::new(|s| Flag(s.settled))),
        row(
            "max_abs_z1_after_T0",
            Box::new(|s| Num(s.max_abs_z1_after_t0)),
        ),
        row("max_abs_u", Box::new(|s| Num(s.max_abs_u))),
        row(
            "max_abs_u_after_T0",
            Box::new(|s| Num(s.max_abs_u_after_t0)),
        ),
        row(
            "max_stiffness",
            Box::new(|s| Num(s.conditioning.and_then(|c| c.max_stiffness))),
        ),
        row(
            "max_abs_du_dx",
            Box::new(|s| Num(s.conditioning.and_then(|c| c.max_abs_du_dx))),
        ),
        row("steps", Box::new(|s| Count(Some(s.steps)))),
        row(
            "rhs_evaluations",
            Box::new(|s| Count(Some(s.rhs_evaluations))),
        ),
        row("t_stop", Box::new(|s| Num(s.t_stop))),
    ];
    for i in 0..n {
        v.push((
            format!("constraint_margin_x{}", i + 1),
            Box::new(move |s| Num(s.constraint_margin.get(i).copied().flatten())),
        ));
    }
    for i in 0..n.saturating_sub(1) {
        v.push((
            format!("virtual_control_margin_alpha{}", i + 1),
            Box::new(move |s| Num(s.virtual_control_margin.get(i).copied().flatten())),
        ));
    }
    v.push(row(
        "u_error_relative_after_T0",
        Box::new(|s| Num(s.u_error_estimate.and_then(|e| e.relative_after_t0))),
    ));
    v
}

/// `ftafc compare DIR1 DIR2 ... --out DIR`.
pub fn compare(
    dirs: &[std::path::PathBuf],
    out: &Path,
    figs_args: &figures::FigureArgs,
) -> Result<u8> {
    let (look, formats) = figs_args.resolve(&Default::default());
    if dirs.is_empty() {
        bail!("compare: name at least one run folder");
    }
    crate::out_is_not_an_input(out, dirs)?;
    let mut runs = Vec::new();
    let mut summaries = Vec::new();
    for d in dirs {
        runs.push(RunData::load(d)?);
        summaries.push(figures::read_summary(d)?);
    }
    let paths: Vec<&Path> = dirs.iter().map(|d| d.as_path()).collect();
    figures::label_runs(&mut runs, &paths);
    let _lock = files::prepare_out(out, None, &["compare.csv"])?;
    let figs = figures::compare(&runs, look);
    figures::write_all(&figs, &files::subdir(out, "figures")?, formats, |k| {
        Some(k.stem().to_string())
    })?;
    let n = runs.iter().map(|r| r.n).max().unwrap_or(2);
    let mut csv = String::from("metric");
    for r in &runs {
        csv.push(',');
        csv.push_str(&ftafc::sweep::csv_field(&r.label));
    }
    csv.push('\n');
    let rows = metric_rows(n);
    let width = rows.iter().map(|r| r.0.len()).max().unwrap_or(10) + 2;
    // The console shows each label cut to 60 characters (a run folder's summary.json may name
    // its scenario at any length; compare.csv keeps the label whole).
    let shown: Vec<String> = runs
        .iter()
        .map(|r| ftafc::value::Cut(&r.label, 60).to_string())
        .collect();
    let colw = shown
        .iter()
        .map(|l| l.chars().count().max(14))
        .collect::<Vec<_>>();
    let mut table = format!("{:<width$}", "metric");
    for (l, w) in shown.iter().zip(&colw) {
        table.push_str(&format!("{l:<w$}  "));
    }
    say!("{}", table.trim_end());
    for (name, metric) in rows {
        csv.push_str(&name);
        let mut line = format!("{name:<width$}");
        for (s, w) in summaries.iter().zip(&colw) {
            let v = metric(s).to_field();
            csv.push(',');
            csv.push_str(&v);
            line.push_str(&format!("{:<w$}  ", if v.is_empty() { "n/a" } else { &v }));
        }
        csv.push('\n');
        say!("{}", line.trim_end());
    }
    files::write_atomic(&out.join("compare.csv"), csv.as_bytes())?;
    say!(
        "wrote {} and {} figures into {}",
        out.join("compare.csv").display(),
        figs.len(),
        out.join("figures").display()
    );
    Ok(0)
}
