//! `ftafc compare DIR...`: several runs overlaid, and their metrics side by side.

use crate::figures::{self, RunData};
use crate::files;
use anyhow::{Result, bail};
use serde_json::Value;
use std::path::Path;

/// The metrics of `compare.csv`: `(row name, summary key, index into an array)`.
fn metric_rows(n: usize) -> Vec<(String, String, Option<usize>)> {
    let mut v: Vec<(String, String, Option<usize>)> = [
        "status",
        "T0",
        "mu_t0",
        "funnel_held",
        "settled",
        "max_abs_z1_after_T0",
        "max_abs_u",
        "max_abs_u_after_T0",
        "max_stiffness",
        "max_abs_du_dx",
        "steps",
        "rhs_evaluations",
        "t_stop",
    ]
    .iter()
    .map(|k| (k.to_string(), k.to_string(), None))
    .collect();
    for i in 0..n {
        v.push((
            format!("constraint_margin_x{}", i + 1),
            "constraint_margin".into(),
            Some(i),
        ));
    }
    for i in 0..n.saturating_sub(1) {
        v.push((
            format!("virtual_control_margin_alpha{}", i + 1),
            "virtual_control_margin".into(),
            Some(i),
        ));
    }
    v.push((
        "u_error_relative_after_T0".into(),
        "u_error_estimate".into(),
        None,
    ));
    v
}

fn field(s: &Value, key: &str, i: Option<usize>) -> String {
    let v = match (key, i) {
        ("u_error_estimate", _) => &s[key]["relative_after_T0"],
        (_, Some(i)) => &s[key][i],
        _ => &s[key],
    };
    match v {
        Value::Null => String::new(),
        Value::String(t) => ftafc::sweep::csv_field(t),
        Value::Number(x) if x.is_i64() || x.is_u64() => x.to_string(),
        Value::Number(x) => x.as_f64().map_or(x.to_string(), |f| format!("{f:?}")),
        other => other.to_string(),
    }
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
        let text = crate::read(&d.join("summary.json"))?;
        summaries.push(serde_json::from_str::<Value>(&text)?);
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
    let colw = runs
        .iter()
        .map(|r| r.label.len().max(14))
        .collect::<Vec<_>>();
    let mut table = format!("{:<width$}", "metric");
    for (r, w) in runs.iter().zip(&colw) {
        table.push_str(&format!("{:<w$}  ", r.label));
    }
    say!("{}", table.trim_end());
    for (name, key, i) in rows {
        csv.push_str(&name);
        let mut line = format!("{name:<width$}");
        for (s, w) in summaries.iter().zip(&colw) {
            let v = field(s, &key, i);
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
