//! `ftafc report DIR` (and `run --report`, `reproduce`): one self-contained HTML page per run
//! folder (or for both of the paper's examples): the scenario, the lines of `ftafc check`, the
//! paper's claims against the measured values, the summary metrics, the stop reason if any,
//! and every figure as inline SVG. No script, no network, no external file: the page is
//! complete on its own and renders the same everywhere.

use crate::commands::check::{CheckRow, read_check_json, rows};
use crate::figures::{self, RunData};
use anyhow::Result;
use ftafc::scenario;
use ftafc::summary::Summary;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One of the paper's claims and what the run measured.
#[derive(Clone, Debug, PartialEq)]
pub struct Claim {
    pub claim: String,
    pub measured: String,
    /// Whether the run backs the claim (`None`: a figure, not a yes/no claim).
    pub holds: Option<bool>,
}

fn yes(b: bool) -> &'static str {
    if b { "yes" } else { "NO" }
}

fn f(v: Option<f64>) -> f64 {
    v.unwrap_or(f64::NAN)
}

/// The paper's claims (Theorem 1: the run completes, `|z1| < mu(t)` always, `|z1| <= mu_t0`
/// after `T0`, the state and virtual-control constraints hold, `u` stays bounded) against the
/// values of a run's `summary.json`, as `ftafc reproduce` prints them.
pub fn claims(s: &Summary) -> Vec<Claim> {
    let k_c = &s.parameters.constraints.k;
    let n = k_c.len();
    let completed = s.completed();
    let mut out = vec![
        Claim {
            claim: "run completes to t_end".into(),
            measured: yes(completed).into(),
            holds: Some(completed),
        },
        Claim {
            claim: "|z1| < mu(t) for all t".into(),
            measured: yes(s.funnel_held).into(),
            holds: Some(s.funnel_held),
        },
        Claim {
            claim: format!(
                "|z1| <= mu_t0 after T0 (T0 = {} s)",
                ftafc::value::fixed(f(s.t0), 3)
            ),
            measured: match s.max_abs_z1_after_t0 {
                Some(v) => format!(
                    "{} (max {v:.2e} vs {})",
                    yes(s.settled.unwrap_or(false)),
                    f(s.mu_t0)
                ),
                None => "not reached (the run ended before T0)".into(),
            },
            holds: s.settled,
        },
    ];
    let margin = |v: &[Option<f64>], i: usize| f(v.get(i).copied().flatten());
    for (i, &k) in k_c.iter().enumerate() {
        let m = margin(&s.constraint_margin, i);
        out.push(Claim {
            claim: format!("|x{}| < k_c{}", i + 1, i + 1),
            measured: format!("{} (max {:.3} < {})", yes(m > 0.0), k - m, k),
            holds: Some(m > 0.0),
        });
    }
    for i in 0..n.saturating_sub(1) {
        let m = margin(&s.virtual_control_margin, i);
        out.push(Claim {
            claim: format!("|alpha{}| < k_c{}", i + 1, i + 2),
            measured: format!(
                "{} (max {:.3} < {})",
                yes(m > 0.0),
                k_c[i + 1] - m,
                k_c[i + 1]
            ),
            holds: Some(m > 0.0),
        });
    }
    out.push(Claim {
        claim: "u bounded: max |u| (after T0)".into(),
        measured: format!("{:.3e} ({:.3e})", f(s.max_abs_u), f(s.max_abs_u_after_t0)),
        holds: None,
    });
    out
}

/// What a report shows of one run folder.
pub struct Run {
    pub dir: PathBuf,
    pub summary: Summary,
    pub scenario: Option<String>,
    /// Every line of `ftafc check` on `scenario`, from the folder's `check.json` when the run
    /// wrote them all for this text, or else checked here.
    pub checks: Option<std::result::Result<Vec<CheckRow>, String>>,
    pub data: RunData,
}

impl Run {
    /// The run in `dir`, with its figure data already built.
    pub fn read(dir: &Path, data: RunData) -> Result<Run> {
        let summary = figures::read_summary(dir)?;
        let scenario = crate::read(&dir.join("scenario.toml")).ok();
        let checks = scenario.as_ref().map(|text| {
            let written = crate::read(&dir.join("check.json")).ok();
            match written.and_then(|j| read_check_json(&j, text)) {
                Some(rows) => Ok(rows),
                None => scenario::check(text, &format!("{}/scenario.toml", dir.display()))
                    .map(|l| rows(&l))
                    .map_err(|e| e.to_string()),
            }
        });
        Ok(Run {
            dir: dir.to_path_buf(),
            summary,
            scenario,
            checks,
            data,
        })
    }
}

/// Text safe inside HTML.
pub fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

const STYLE: &str = "body{font-family:'DejaVu Sans',Verdana,sans-serif;margin:2em auto;max-width:1180px;color:#222;line-height:1.4}\
h1{font-size:1.6em}h2{font-size:1.3em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}\
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left;vertical-align:top}\
th{background:#f3f3f3}td.num{font-family:'DejaVu Sans Mono',monospace}.yes{color:#1a7f37}.no{color:#c62828;font-weight:bold}\
.warn{color:#9a6700}.stop{border:2px solid #c62828;background:#fff4f4;padding:.6em}\
pre{background:#f7f7f7;border:1px solid #ddd;padding:.8em;overflow-x:auto;font-size:.9em}\
figure.fig{margin:1.2em 0}figure.fig svg{width:100%;height:auto;display:block}figcaption{font-size:.9em;color:#555}";

fn td(s: &str) -> String {
    format!("<td>{}</td>", esc(s))
}

fn verdict(h: Option<bool>) -> &'static str {
    match h {
        Some(true) => "<td class=\"yes\">backed</td>",
        Some(false) => "<td class=\"no\">NOT backed</td>",
        None => "<td>measured</td>",
    }
}

/// The claims of several runs side by side: one row per claim.
fn claims_table(runs: &[&Run]) -> String {
    let cols: Vec<Vec<Claim>> = runs.iter().map(|r| claims(&r.summary)).collect();
    let rows = cols.iter().map(Vec::len).max().unwrap_or(0);
    let mut h = String::from("<table id=\"claims\"><thead><tr><th>paper's claim</th>");
    for r in runs {
        let _ = write!(
            h,
            "<th>{} (measured)</th><th>verdict</th>",
            esc(&r.data.name)
        );
    }
    h.push_str("</tr></thead><tbody>");
    for k in 0..rows {
        let claim = cols
            .iter()
            .find_map(|c| c.get(k).map(|c| c.claim.clone()))
            .unwrap_or_default();
        let _ = write!(h, "<tr class=\"claim\">{}", td(&claim));
        for c in &cols {
            match c.get(k) {
                Some(c) => {
                    let _ = write!(h, "{}{}", td(&c.measured), verdict(c.holds));
                }
                None => h.push_str("<td></td><td></td>"),
            }
        }
        h.push_str("</tr>");
    }
    h.push_str("</tbody></table>");
    h
}

/// The metrics of `summary.json` worth a reader's eye, in a fixed order.
fn metrics_table(s: &Summary) -> String {
    use crate::figures::axis::value;
    let mut h = String::from("<table class=\"metrics\"><tbody>");
    let num = |v: Option<f64>| v.map_or("n/a".into(), value);
    let count = |v: usize| value(v as f64);
    let flag = |v: Option<bool>| v.map_or("n/a".into(), |b| b.to_string());
    let list = |v: &[Option<f64>]| v.iter().map(|&x| num(x)).collect::<Vec<_>>().join(", ");
    let ue = s.u_error_estimate.as_ref();
    let status = if s.completed() {
        "completed"
    } else {
        "stopped"
    };
    let cond = s.conditioning.as_ref();
    let mut rows: Vec<(&str, String)> = vec![
        ("status", status.into()),
        ("T0 (s)", num(s.t0)),
        ("mu_t0", num(s.mu_t0)),
        ("max |z1| after T0", num(s.max_abs_z1_after_t0)),
        ("funnel held", flag(Some(s.funnel_held))),
        ("settled within mu_t0 after T0", flag(s.settled)),
        (
            "constraint margins k_ci - max |x_i|",
            list(&s.constraint_margin),
        ),
        (
            "virtual-control margins k_c(i+1) - max |alpha_i|",
            list(&s.virtual_control_margin),
        ),
        ("max |u|", num(s.max_abs_u)),
        ("max |u| after T0", num(s.max_abs_u_after_t0)),
        (
            "estimated error of u after T0 (relative to its range)",
            num(ue.and_then(|e| e.relative_after_t0)),
        ),
        ("u resolved", flag(ue.and_then(|e| e.resolved))),
        (
            "largest closed-loop eigenvalue (1/s)",
            num(cond.and_then(|c| c.max_stiffness)),
        ),
        ("largest |du/dx|", num(cond.and_then(|c| c.max_abs_du_dx))),
        ("integrator steps", count(s.steps)),
        ("right-hand-side evaluations", count(s.rhs_evaluations)),
        ("output rows", count(s.samples)),
        ("wall time (s)", value(s.wall_time_s)),
    ];
    if let Some(imp) = &s.implementation {
        let act = s.actuation.as_ref();
        rows.push(("sample time (s)", value(imp.sample_time)));
        rows.push((
            "controller samples",
            s.controller_samples.map_or("n/a".into(), count),
        ));
        rows.push(("saturated fraction", num(s.saturated_fraction)));
        rows.push(("slew-limited fraction", num(s.rate_limited_fraction)));
        rows.push(("max |u_cmd| (before the actuator)", num(s.max_abs_u_cmd)));
        rows.push((
            "total variation of u per s after T0",
            num(s.u_total_variation),
        ));
        rows.push((
            "variation over the continuous design's",
            num(act
                .and_then(|a| a.actuation_detail)
                .and_then(|d| d.chattering_ratio)),
        ));
        rows.push((
            "actuation verdict",
            act.and_then(|a| a.actuation.clone())
                .unwrap_or_else(|| "n/a".into()),
        ));
    }
    rows.push(("integral of |z1| after T0", num(s.iae_after_t0)));
    for (k, v) in rows {
        let _ = write!(
            h,
            "<tr><th>{}</th><td class=\"num\">{}</td></tr>",
            esc(k),
            esc(&v)
        );
    }
    h.push_str("</tbody></table>");
    h
}

fn check_table(lines: &std::result::Result<Vec<CheckRow>, String>) -> String {
    let lines = match lines {
        Ok(l) => l,
        Err(e) => {
            return format!(
                "<p class=\"no\">the scenario does not parse: {}</p>",
                esc(e)
            );
        }
    };
    let mut h = String::from(
        "<table class=\"check\"><thead><tr><th>verdict</th><th>rule</th><th>key</th><th>line</th><th>message</th></tr></thead><tbody>",
    );
    for l in lines {
        let class = match l.status.as_str() {
            "pass" => "yes",
            "warn" => "warn",
            _ => "no",
        };
        let _ = write!(
            h,
            "<tr><td class=\"{class}\">{}</td>{}{}{}{}</tr>",
            esc(&l.status),
            td(&l.rule),
            td(&l.key),
            td(&l.line.map_or(String::new(), |p| p.to_string())),
            td(&l.message)
        );
    }
    h.push_str("</tbody></table>");
    h
}

/// The SVG of a figure, ready to inline: no XML prolog, and no namespace declaration (HTML
/// gives inline SVG its namespace), so the page names no address at all.
/// The figures' font is given once by the page, not by each figure.
fn inline_svg(svg: &str) -> String {
    let s = match svg.find("<svg") {
        Some(i) => &svg[i..],
        None => svg,
    };
    s.replacen(" xmlns=\"http://www.w3.org/2000/svg\"", "", 1)
        .replacen(
            &format!("\n<defs><style>{}</style></defs>", figures::font_face_css()),
            "",
            1,
        )
}

fn run_section(r: &Run, with_claims: bool) -> Result<String> {
    let s = &r.summary;
    let name = &r.data.name;
    let mut h = String::new();
    let _ = write!(h, "<section class=\"run\"><h2>{}</h2>", esc(name));
    let status = if s.completed() {
        "completed"
    } else {
        "stopped"
    };
    let _ = write!(
        h,
        "<p>Folder <code>{}</code>: <b>{}</b>, t = 0 .. {} s.</p>",
        esc(&r.dir.display().to_string()),
        esc(status),
        crate::figures::axis::value(r.data.t_end)
    );
    if let Some(stop) = &s.stop_reason {
        let _ = write!(
            h,
            "<div class=\"stop\"><b>Stopped</b> at t = {} s ({}): {}</div>",
            serde_json::json!(stop.t),
            esc(&stop.kind),
            esc(&stop.message)
        );
    }
    if with_claims {
        h.push_str("<h3>The paper's claims</h3>");
        h.push_str(&claims_table(&[r]));
    }
    h.push_str("<h3>Metrics</h3>");
    h.push_str(&metrics_table(s));
    match (&r.scenario, &r.checks) {
        (Some(text), Some(checks)) => {
            h.push_str("<h3>Checks (<code>ftafc check</code>)</h3>");
            h.push_str(&check_table(checks));
            h.push_str("<h3>Scenario</h3>");
            let _ = write!(h, "<pre class=\"scenario\">{}</pre>", esc(text));
        }
        _ => h.push_str(
            "<p class=\"warn\">No scenario.toml in the folder (a run of an older ftafc): no checks and no scenario text.</p>",
        ),
    }
    h.push_str("<h3>Figures</h3>");
    for (kind, fig) in figures::figures(&r.data, figures::Look::Screen) {
        let svg = figures::svg(&fig)?;
        let _ = write!(
            h,
            "<figure class=\"fig\" id=\"{}-{}\">{}<figcaption>{}</figcaption></figure>",
            esc(name),
            kind.stem(),
            inline_svg(&svg).trim_end(),
            figures::html(&fig.caption_text())
        );
    }
    h.push_str("</section>");
    Ok(h)
}

/// The report page of `runs` (one run, or the paper's examples side by side with `title`).
pub fn report(runs: &[Run], title: Option<&str>) -> Result<String> {
    let names: Vec<&str> = runs.iter().map(|r| r.data.name.as_str()).collect();
    let heading = title.map_or_else(
        || format!("ftafc report: {}", names.join(", ")),
        |t| t.to_string(),
    );
    let mut h = String::from("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">");
    let _ = write!(
        h,
        "<title>{}</title><style>{STYLE}{}</style></head><body><h1>{}</h1>",
        esc(&heading),
        figures::font_face_css(),
        esc(&heading)
    );
    let _ = write!(
        h,
        "<p>Finite-time adaptive fuzzy tracking control of state-constrained pure-feedback systems; written by ftafc {}.</p>",
        env!("CARGO_PKG_VERSION")
    );
    let several = runs.len() > 1;
    if several {
        h.push_str("<h2>The paper's claims</h2>");
        h.push_str(&claims_table(&runs.iter().collect::<Vec<_>>()));
    }
    for r in runs {
        h.push_str(&run_section(r, !several)?);
    }
    h.push_str("</body></html>\n");
    Ok(h)
}
