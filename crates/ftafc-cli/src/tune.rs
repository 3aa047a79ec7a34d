//! `ftafc tune FILE --out DIR`: the search of a tune file (the library's
//! `scenario::tune`), its journal, its outputs (`tuned.toml`, `tune.csv`, `tune.json`,
//! figures, the best design's run) and its verification on fresh holdout cases; with
//! `--frontier KEY`, the best value of one key for which a design meeting `[require]` exists.

use crate::{EXIT_BAD, EXIT_STOPPED, read, report, watched};
use anyhow::{Context, Result, bail};
use ftafc::actuation::ActuationLimits;
use ftafc::scenario::metrics;
use ftafc::sweep::{Value, csv_field};
use ftafc::tune::search::{
    Candidate, FrontierPoint, Generation, Outcome, Problem, TuneObserver, frontier_answer,
};
use ftafc::tune::{Scale, Tune};
use serde_json::{Value as Json, json};
use sha2::{Digest, Sha256};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// The files `ftafc tune` writes into its folder.
const OUTPUTS: &[&str] = &[
    "tuned.toml",
    "tune.csv",
    "tune.json",
    "journal.jsonl",
    "frontier.csv",
];

/// Options of `ftafc tune`.
pub struct Args {
    pub file: PathBuf,
    pub out: PathBuf,
    pub jobs: Option<usize>,
    pub resume: bool,
    pub holdout: usize,
    pub frontier: Option<String>,
    pub largest: bool,
}

fn hash(text: &str) -> String {
    Sha256::digest(text.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The journal's first line: which tune file and base it belongs to.
fn journal_id(tune_text: &str, base_text: &str, frontier: Option<&str>) -> String {
    format!(
        "ftafc tune {} {} {}",
        hash(tune_text),
        hash(base_text),
        frontier.unwrap_or("-")
    )
}

/// Reads a journal: its id line and its candidates (a line cut short by a kill is ignored).
fn read_journal(path: &Path) -> Result<(Option<String>, Vec<Candidate>)> {
    let meta = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(_) => return Ok((None, Vec::new())),
    };
    if !meta.file_type().is_file() {
        bail!(
            "{}: not a regular file (a symlink or a device): refusing to read or extend it",
            path.display()
        );
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let complete = match text.rfind('\n') {
        Some(p) => &text[..=p],
        None => "",
    };
    let mut lines = complete.lines();
    let Some(first) = lines.next() else {
        return Ok((None, Vec::new()));
    };
    let Some(id) = first.strip_prefix("# ") else {
        bail!(
            "{}: not a journal of ftafc tune (its first line is not ours); choose another --out",
            path.display()
        );
    };
    let mut out = Vec::new();
    for (i, l) in lines.enumerate() {
        let c: Candidate = serde_json::from_str(l).with_context(|| {
            format!(
                "{}:{}: not a journal line of ftafc tune",
                path.display(),
                i + 2
            )
        })?;
        out.push(c);
    }
    Ok((Some(id.to_string()), out))
}

/// The progress bar and the journal, fed by the search's worker threads.
struct Watch {
    journal: Mutex<std::fs::File>,
    error: Mutex<Option<anyhow::Error>>,
    bar: Option<indicatif::ProgressBar>,
    runs: AtomicUsize,
    feasible: AtomicUsize,
    best: Mutex<Option<f64>>,
    per: usize,
}

impl TuneObserver for Watch {
    fn candidate(&self, c: &Candidate) {
        let line = serde_json::to_string(c).unwrap_or_default() + "\n";
        if let Ok(mut f) = self.journal.lock()
            && let Err(e) = f.write_all(line.as_bytes())
        {
            self.error
                .lock()
                .expect("lock")
                .get_or_insert(anyhow::Error::new(e).context("cannot append to the journal"));
        }
        let runs = self.runs.fetch_add(self.per, Ordering::Relaxed) + self.per;
        if c.feasible {
            self.feasible.fetch_add(1, Ordering::Relaxed);
        }
        let best = {
            let mut b = self.best.lock().expect("lock");
            if let Some(o) = c.objective {
                *b = Some(b.map_or(o, |x: f64| x.min(o)));
            }
            *b
        };
        if let Some(bar) = &self.bar {
            bar.set_position(runs as u64);
            bar.set_message(format!(
                "{} feasible, best {}",
                self.feasible.load(Ordering::Relaxed),
                best.map_or("none yet".into(), |b| format!("{b:.6e}"))
            ));
        }
    }
    fn generation(&self, g: &Generation) {
        if self.bar.is_none() {
            eprintln!(
                "  generation {} (restart {}, {} candidates): {} runs, {} feasible, best {}",
                g.generation,
                g.restart,
                g.population,
                g.runs,
                g.feasible,
                g.best_objective
                    .map_or("none yet".into(), |b| format!("{b:.6e}"))
            );
        }
    }
}

/// `ftafc tune FILE --out DIR`.
pub fn run(a: Args, interrupt: Arc<AtomicBool>) -> Result<u8> {
    let text = read(&a.file)?;
    let fname = a.file.display().to_string();
    let tune = Tune::parse(&text, &fname)?;
    let base_path = a.file.parent().unwrap_or(Path::new(".")).join(&tune.base);
    let base_text = read(&base_path).with_context(|| {
        format!(
            "{fname}: base = \"{}\": cannot read {}",
            tune.base,
            base_path.display()
        )
    })?;
    let base_file = base_path.display().to_string();
    tune.validate(&base_text, &base_file)?;
    let frontier = match &a.frontier {
        Some(k) => Some(
            tune.vary
                .iter()
                .position(|p| &p.key == k)
                .ok_or_else(|| {
                    anyhow::anyhow!(
                        "--frontier {k}: not a key of [vary] (the frontier brackets a varied key between its bounds: {})",
                        tune.vary.iter().map(|p| p.key.as_str()).collect::<Vec<_>>().join(", ")
                    )
                })?,
        ),
        None => None,
    };
    if a.jobs == Some(0) {
        bail!("--jobs 0: needs at least one worker");
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = a.jobs.unwrap_or(cores).min(cores.max(1) * 4).max(1);
    for input in [&a.file, &base_path] {
        if let Ok(inp) = std::fs::canonicalize(input)
            && let Ok(out) = std::fs::canonicalize(&a.out)
            && inp == out
        {
            bail!("--out {}: is an input", a.out.display());
        }
    }
    let _lock = report::prepare_out(&a.out, Some(&a.file), OUTPUTS)?;
    report::prepare_out(&a.out, Some(&base_path), OUTPUTS)
        .map(drop)
        .ok();
    let journal = a.out.join("journal.jsonl");
    let id = journal_id(&text, &base_text, a.frontier.as_deref());
    let (old_id, done) = read_journal(&journal)?;
    if old_id.is_some() {
        if !a.resume {
            bail!(
                "{} holds the journal of an earlier tune; pass --resume to continue it, or choose another --out",
                a.out.display()
            );
        }
        if old_id.as_deref() != Some(id.as_str()) {
            bail!(
                "--resume: {} is the journal of another tune (the tune file, its base or --frontier differ)",
                journal.display()
            );
        }
    }
    if let Ok(bytes) = std::fs::read(&journal) {
        let keep = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |p| p + 1);
        if keep < bytes.len() {
            let f = std::fs::OpenOptions::new().write(true).open(&journal)?;
            f.set_len(keep as u64)?;
        }
    }
    let mut jf = report::open_append(&journal)?;
    if old_id.is_none() {
        jf.write_all(format!("# {id}\n").as_bytes())?;
    }
    let per = tune.case_count();
    eprintln!(
        "{fname}: tuning {} over {} case(s), at most {} runs ({} candidates), seed {}, {} thread(s){}",
        tune.vary
            .iter()
            .map(|p| p.key.as_str())
            .collect::<Vec<_>>()
            .join(", "),
        per,
        tune.max_runs,
        tune.max_runs / per,
        tune.seed,
        jobs,
        if done.is_empty() {
            String::new()
        } else {
            format!("; {} candidates from the journal", done.len())
        }
    );
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let bar = tty.then(|| {
        let b = indicatif::ProgressBar::new(tune.max_runs as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} runs, {msg}, ETA {eta}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let watch = Watch {
        journal: Mutex::new(jf),
        error: Mutex::new(None),
        bar,
        runs: AtomicUsize::new(0),
        feasible: AtomicUsize::new(0),
        best: Mutex::new(None),
        per,
    };
    let limits = ActuationLimits::default();
    let problem = Problem {
        tune: &tune,
        base_text: &base_text,
        base_file: &base_file,
        limits,
        fixed: Vec::new(),
        until_feasible: false,
    };
    let start = std::time::Instant::now();
    let (outcome, front) = match frontier {
        None => (
            watched(|| problem.search(jobs, &done, &*interrupt, &watch))
                .map_err(|m| anyhow::anyhow!("{fname}: {m}"))?,
            None,
        ),
        Some(i) => {
            let f = watched(|| {
                ftafc::tune::search::frontier(
                    &problem,
                    i,
                    a.largest,
                    jobs,
                    &done,
                    &*interrupt,
                    &watch,
                )
            })
            .map_err(|m| anyhow::anyhow!("{fname}: {m}"))?;
            (f.0, Some(f.1))
        }
    };
    if let Some(b) = &watch.bar {
        b.finish_and_clear();
    }
    if let Some(e) = watch.error.lock().expect("lock").take() {
        return Err(e);
    }
    let interrupted = outcome.interrupted || interrupt.load(Ordering::Relaxed);
    // Verification of the best design: its runs on the cases, then fresh holdout cases.
    let best = outcome.best.map(|b| &outcome.candidates[b]);
    let verification = match best {
        Some(b) if b.feasible && !interrupted => {
            let holdout = tune.holdout(a.holdout, &base_text);
            let numbered: Vec<(usize, Vec<(String, Value)>)> = holdout
                .iter()
                .enumerate()
                .map(|(h, c)| (per + h, c.clone()))
                .collect();
            let (runs, _, _, _) = watched(|| problem.evaluate(&b.values, &numbered, &*interrupt));
            Some((holdout, runs))
        }
        _ => None,
    };
    let wall = start.elapsed().as_secs_f64();
    write_outputs(
        &a,
        &tune,
        &base_text,
        &outcome,
        verification.as_ref(),
        front.as_ref(),
        frontier,
        interrupted,
        wall,
        jobs,
    )
}

/// The holdout cases and the best design's runs on them.
type Verification = (Vec<Vec<(String, Value)>>, Vec<ftafc::tune::search::CaseRun>);

#[allow(clippy::too_many_arguments)]
fn write_outputs(
    a: &Args,
    tune: &Tune,
    base_text: &str,
    o: &Outcome,
    verification: Option<&Verification>,
    front: Option<&Vec<FrontierPoint>>,
    frontier: Option<usize>,
    interrupted: bool,
    wall: f64,
    jobs: usize,
) -> Result<u8> {
    let base = ftafc::scenario::parse(base_text, "base").map_err(|e| anyhow::anyhow!("{e}"))?;
    let n = base.n;
    let keys: Vec<&str> = tune.vary.iter().map(|p| p.key.as_str()).collect();
    // tune.csv: one row per run.
    let mut csv = String::from("candidate,generation,restart,");
    csv.push_str(
        &keys
            .iter()
            .map(|k| csv_field(k))
            .collect::<Vec<_>>()
            .join(","),
    );
    csv.push_str(",case,refused,");
    csv.push_str(&metrics::names(n).join(","));
    csv.push_str(",case_feasible,case_objective,cost,feasible\n");
    let width = metrics::names(n).len();
    let opt = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x:?}"));
    for c in &o.candidates {
        for r in &c.cases {
            let mut row = vec![
                c.id.to_string(),
                c.generation.to_string(),
                c.restart.to_string(),
            ];
            row.extend(c.values.iter().map(|v| format!("{v:?}")));
            row.push(r.case.to_string());
            row.push(r.refused.as_deref().map_or(String::new(), csv_field));
            if r.fields.len() == width {
                row.extend(r.fields.iter().cloned());
            } else {
                row.extend(std::iter::repeat_n(String::new(), width));
            }
            row.push(r.feasible.to_string());
            row.push(opt(r.objective));
            row.push(format!("{:?}", c.cost));
            row.push(c.feasible.to_string());
            csv.push_str(&row.join(","));
            csv.push('\n');
        }
    }
    report::write_atomic(&a.out.join("tune.csv"), csv.as_bytes())?;
    let best = o.best.map(|b| &o.candidates[b]);
    let feasible_best = best.filter(|b| b.feasible);
    let per = tune.case_count();
    let cases_json: Vec<Json> = (0..per)
        .map(|j| {
            Json::Object(
                tune.case(j)
                    .into_iter()
                    .map(|(k, v)| (k, value_json(&v)))
                    .collect(),
            )
        })
        .collect();
    let held_cases = best.map_or(0, |b| b.cases.iter().filter(|r| r.feasible).count());
    let (holdout_json, holdout_held, holdout_total) = match verification {
        Some((cases, runs)) => (
            cases
                .iter()
                .zip(runs)
                .map(|(c, r)| {
                    json!({
                        "overrides": Json::Object(c.iter().map(|(k, v)| (k.clone(), value_json(v))).collect()),
                        "feasible": r.feasible,
                        "refused": r.refused,
                        "metrics": metrics_json(n, &r.fields),
                    })
                })
                .collect::<Vec<_>>(),
            runs.iter().filter(|r| r.feasible).count(),
            runs.len(),
        ),
        None => (Vec::new(), 0, 0),
    };
    let (front_best, front_beyond) = front.map_or((None, None), |p| frontier_answer(p, a.largest));
    let doc = json!({
        "tune": a.file.display().to_string(),
        "base": tune.base,
        "seed": tune.seed,
        "max_runs": tune.max_runs,
        "cases": cases_json,
        "vary": tune.vary.iter().map(|p| json!({
            "key": p.key, "min": p.min, "max": p.max,
            "scale": match p.scale { Scale::Log => "log", Scale::Linear => "linear" },
        })).collect::<Vec<_>>(),
        "runs": o.runs,
        "replayed_runs": o.replayed_runs,
        "candidates": o.candidates.len(),
        "feasible_candidates": o.candidates.iter().filter(|c| c.feasible).count(),
        "end": o.end,
        "interrupted": interrupted,
        "best": best.map(|b| json!({
            "candidate": b.id,
            "feasible": b.feasible,
            "values": Json::Object(keys.iter().zip(&b.values).map(|(k, v)| (k.to_string(), json!(v))).collect()),
            "objective": b.objective,
            "cost": b.cost,
            "cases": b.cases.iter().map(|r| json!({
                "case": r.case,
                "feasible": r.feasible,
                "objective": r.objective,
                "refused": r.refused,
                "metrics": metrics_json(n, &r.fields),
            })).collect::<Vec<_>>(),
        })),
        "verification": {
            "cases_held": held_cases,
            "cases": per,
            "holdout_held": holdout_held,
            "holdout": holdout_total,
            "holdout_cases": holdout_json,
            "all_held": feasible_best.is_some() && holdout_held == holdout_total,
        },
        "history": o.history,
        "frontier": front.map(|p| json!({
            "key": frontier.map(|i| tune.vary[i].key.clone()),
            "goal": if a.largest { "largest" } else { "smallest" },
            "best_value": front_best,
            "first_failing_value": front_beyond,
            "points": p.iter().map(|q| json!({
                "value": q.value, "feasible": q.feasible, "runs": q.runs, "best_objective": q.best_objective,
            })).collect::<Vec<_>>(),
        })),
        "jobs": jobs,
        "wall_time_s": wall,
        "ftafc_version": env!("CARGO_PKG_VERSION"),
    });
    report::write_atomic(
        &a.out.join("tune.json"),
        (serde_json::to_string_pretty(&doc)? + "\n").as_bytes(),
    )?;
    if let Some(p) = front {
        let mut f = String::from("value,feasible,runs,best_objective\n");
        for q in p {
            f.push_str(&format!(
                "{:?},{},{},{}\n",
                q.value,
                q.feasible,
                q.runs,
                q.best_objective.map_or(String::new(), |v| format!("{v:?}"))
            ));
        }
        report::write_atomic(&a.out.join("frontier.csv"), f.as_bytes())?;
    }
    crate::tune_figures::write(
        &a.out,
        tune,
        o,
        front
            .map(|p| p.iter().map(|q| (q.value, q.feasible)).collect::<Vec<_>>())
            .as_deref(),
        frontier,
    )?;
    // tuned.toml: the base with the best values written in, comments kept.
    if let Some(b) = feasible_best {
        let values: Vec<(String, Value)> = keys
            .iter()
            .zip(&b.values)
            .map(|(k, v)| (k.to_string(), Value::Num(*v)))
            .collect();
        let body = ftafc::sweep::apply(base_text, &values).map_err(|m| anyhow::anyhow!(m))?;
        let header = format!(
            "# Tuned by `ftafc tune {}` (ftafc {}): seed {}, {} runs, candidate {} of {}.\n# Best {}: {:.6e} over {} case(s) ({}); holdout: {} of {} held.\n# Values: {}\n",
            a.file.display(),
            env!("CARGO_PKG_VERSION"),
            tune.seed,
            o.runs,
            b.id,
            o.candidates.len(),
            tune.objective
                .terms
                .iter()
                .map(|(m, w)| if *w == 1.0 {
                    m.clone()
                } else {
                    format!("{w} {m}")
                })
                .collect::<Vec<_>>()
                .join(" + "),
            b.objective.unwrap_or(f64::NAN),
            per,
            match tune.objective.over_cases {
                ftafc::tune::OverCases::Max => "worst case",
                ftafc::tune::OverCases::Mean => "mean",
            },
            holdout_held,
            holdout_total,
            values
                .iter()
                .map(|(k, v)| format!("{k} = {}", v.to_field()))
                .collect::<Vec<_>>()
                .join(", ")
        );
        report::write_atomic(&a.out.join("tuned.toml"), (header + &body).as_bytes())?;
        // The best design's own run, on its worst case.
        let worst = b
            .cases
            .iter()
            .max_by(|x, y| {
                x.objective
                    .unwrap_or(f64::NEG_INFINITY)
                    .partial_cmp(&y.objective.unwrap_or(f64::NEG_INFINITY))
                    .unwrap_or(std::cmp::Ordering::Equal)
            })
            .map_or(0, |r| r.case);
        let mut all = values.clone();
        all.extend(tune.case(worst));
        let text = ftafc::sweep::apply(base_text, &all).map_err(|m| anyhow::anyhow!(m))?;
        let dir = a.out.join("best");
        std::fs::create_dir_all(&dir)?;
        let scn = ftafc::scenario::load(&text, &a.out.join("tuned.toml").display().to_string())?;
        crate::run::run_to(&scn, &text, &dir, &|k| Some(k.stem().to_string()))?;
    }
    // The console.
    say!(
        "{}: {} candidates, {} runs ({} from the journal), {} feasible; {} in {:.1} s",
        a.file.display(),
        o.candidates.len(),
        o.runs,
        o.replayed_runs,
        o.candidates.iter().filter(|c| c.feasible).count(),
        o.end,
        wall
    );
    if let Some(p) = front {
        let k = frontier.map_or("", |i| tune.vary[i].key.as_str());
        match frontier_answer(p, a.largest) {
            (Some(v), beyond) => say!(
                "  frontier: the {} {k} with a design meeting [require]: {v:.6e}{}",
                if a.largest { "largest" } else { "smallest" },
                beyond.map_or(" (the bound)".into(), |b| format!(" (none at {b:.6e})"))
            ),
            (None, _) => {
                say!("  frontier: no value of {k} in its bounds has a design meeting [require]")
            }
        }
    }
    match (best, feasible_best) {
        (_, Some(b)) => {
            say!(
                "  best: candidate {}, objective {:.6e}: {}",
                b.id,
                b.objective.unwrap_or(f64::NAN),
                keys.iter()
                    .zip(&b.values)
                    .map(|(k, v)| format!("{k} = {v:.6e}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
            say!(
                "  verification: {held_cases} of {per} case(s) held; holdout: {holdout_held} of {holdout_total} held"
            );
            say!("  wrote {}", a.out.join("tuned.toml").display());
        }
        (Some(b), None) => say!(
            "  NO candidate met [require] on every case; the closest (candidate {}, cost {:.4e}) is in tune.json; no tuned.toml",
            b.id,
            b.cost
        ),
        (None, None) => say!("  no candidate was evaluated"),
    }
    say!("  wrote {}", a.out.display());
    if interrupted {
        eprintln!(
            "interrupted: the best so far is kept; `ftafc tune {} --out {} --resume` continues",
            a.file.display(),
            a.out.display()
        );
        return Ok(EXIT_STOPPED);
    }
    Ok(
        if feasible_best.is_some() && holdout_held == holdout_total {
            0
        } else if feasible_best.is_none() && best.is_none() {
            EXIT_BAD
        } else {
            EXIT_STOPPED
        },
    )
}

fn value_json(v: &Value) -> Json {
    match v {
        Value::Num(x) => json!(x),
        Value::Int(i) => json!(i),
        Value::Str(s) => json!(s),
    }
}

/// A run's metric fields as a JSON object (numbers where they parse).
fn metrics_json(n: usize, fields: &[String]) -> Json {
    if fields.is_empty() {
        return Json::Null;
    }
    Json::Object(
        metrics::names(n)
            .into_iter()
            .zip(fields)
            .map(|(k, f)| {
                let v = if f.is_empty() {
                    Json::Null
                } else if f == "true" || f == "false" {
                    json!(f == "true")
                } else if let Ok(x) = f.parse::<f64>() {
                    json!(x)
                } else {
                    json!(f.trim_matches('"'))
                };
                (k, v)
            })
            .collect(),
    )
}
