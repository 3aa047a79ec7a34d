//! `ftafc plot DIR` (the figures of a past run, redrawn from its files) and `ftafc compare
//! DIR...` (several runs overlaid, and their metrics side by side).

use crate::figures::{self, RunData};
use crate::report;
use anyhow::{Result, bail};
use serde_json::Value;
use std::path::Path;

/// The file stem of each figure kind in a run's `figures/` folder: the name `run` gives it
/// (`tracking_error`), or the name `reproduce` gave it (`fig01_tracking_error`) where the
/// folder holds one, so `plot` redraws a folder under the names it already has.
fn stems(figdir: &Path) -> impl Fn(figures::Kind) -> Option<String> {
    let mut found: Vec<String> = std::fs::read_dir(figdir)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .filter_map(|e| {
                    let p = e.path();
                    if !["svg", "png", "pdf"]
                        .iter()
                        .any(|x| p.extension() == Some(x.as_ref()))
                    {
                        return None;
                    }
                    Some(p.file_stem()?.to_string_lossy().into_owned())
                })
                .collect()
        })
        .unwrap_or_default();
    found.sort();
    found.dedup();
    move |k: figures::Kind| {
        let stem = k.stem();
        let named = found
            .iter()
            .find(|f| f.as_str() == stem || f.ends_with(&format!("_{stem}")))
            .cloned();
        Some(named.unwrap_or_else(|| stem.to_string()))
    }
}

/// `ftafc plot DIR [--out DIR/figures]`.
pub fn plot(dir: &Path, out: Option<&Path>, figs: &figures::FigureArgs) -> Result<u8> {
    let data = RunData::load(dir)?;
    // As the run drew them: the [figures] table of its scenario, under the flags.
    let cfg = crate::read(&dir.join("scenario.toml"))
        .ok()
        .and_then(|t| ftafc::scenario::figures_config(&t))
        .unwrap_or_default();
    let (look, formats) = figs.resolve(&cfg);
    let out = match out {
        Some(o) => o.to_path_buf(),
        None => report::subdir(dir, "figures")?,
    };
    let _lock = report::prepare_out(&out, None, &[])?;
    let figs = figures::figures(&data, look);
    figures::write_all(&figs, &out, formats, stems(&dir.join("figures")))?;
    say!(
        "{}: {} figures redrawn into {}",
        data.name,
        figs.len(),
        out.display()
    );
    Ok(0)
}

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
    let _lock = report::prepare_out(out, None, &["compare.csv"])?;
    let figs = figures::compare(&runs, look);
    figures::write_all(&figs, &report::subdir(out, "figures")?, formats, |k| {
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
    report::write_atomic(&out.join("compare.csv"), csv.as_bytes())?;
    say!(
        "wrote {} and {} figures into {}",
        out.join("compare.csv").display(),
        figs.len(),
        out.join("figures").display()
    );
    Ok(0)
}
