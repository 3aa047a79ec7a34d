//! What a tune leaves behind, built without I/O so that the command line (which writes
//! them) and the Python package (which returns them) share one definition: the run of a tune
//! (the search or the frontier, then the verification of its best design on fresh holdout
//! cases), `tune.csv` (one row per scenario run), `tune.json` and `tuned.toml`.

use super::search::{
    Candidate, CaseRun, FrontierPoint, Outcome, Problem, TuneObserver, frontier, frontier_answer,
};
use super::{OverCases, Scale, Tune};
use crate::scenario::metrics;
use crate::scenario::sweep::{Value, apply, csv_field};
use crate::sim::closed_loop::Observer;
use serde_json::{Value as Json, json};

/// How to run a tune.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    /// Worker threads (the result does not depend on them).
    pub jobs: usize,
    /// Fresh cases the best design is verified on.
    pub holdout: usize,
    /// The varied key (index in `[vary]`) whose frontier is bracketed, if any.
    pub frontier: Option<usize>,
    /// With a frontier: the largest value is best (else the smallest).
    pub largest: bool,
}

/// The actuation verdicts of a tuned design's verification runs ([`Report::best_actuation`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ActuationTally {
    /// Runs whose verdict was `ok`, `saturated`, `relay`, `chattering` (in the order of
    /// [`Actuation`](crate::analysis::actuation::Actuation)).
    pub counts: [usize; 4],
    /// The largest share of samples the actuator clipped (by saturation or the slew limit).
    pub max_clipped: f64,
    /// The largest total variation of `u` after `T0` over the continuous design's.
    pub max_chattering: f64,
}

/// A finished (or interrupted) tune.
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    /// The tune file's name.
    pub file: String,
    /// The base scenario's order.
    pub n: usize,
    /// The search (or every search of the frontier).
    pub outcome: Outcome,
    /// The frontier's bracketing, when asked for.
    pub frontier: Option<Vec<FrontierPoint>>,
    /// The key of the frontier.
    pub frontier_key: Option<usize>,
    /// With a frontier: the largest value was best.
    pub largest: bool,
    /// The holdout cases (overrides of the base).
    pub holdout: Vec<Vec<(String, Value)>>,
    /// The best design's runs on them.
    pub holdout_runs: Vec<CaseRun>,
    /// Stopped from outside.
    pub interrupted: bool,
    /// Worker threads used.
    pub jobs: usize,
}

impl Report {
    /// The best candidate (feasible or not).
    pub fn best(&self) -> Option<&Candidate> {
        self.outcome.best.map(|b| &self.outcome.candidates[b])
    }
    /// The best candidate, when it met every requirement on every case.
    pub fn feasible_best(&self) -> Option<&Candidate> {
        self.best().filter(|b| b.feasible)
    }
    /// Holdout cases on which the best design met every requirement.
    pub fn holdout_held(&self) -> usize {
        self.holdout_runs.iter().filter(|r| r.feasible).count()
    }
    /// A feasible best design that also held on every holdout case.
    pub fn all_held(&self) -> bool {
        self.feasible_best().is_some() && self.holdout_held() == self.holdout_runs.len()
    }
    /// The actuation verdicts of the best design's runs (its cases, then the holdout cases):
    /// how many runs had each verdict, the largest clipped share and the largest chattering
    /// ratio. `None` for a continuous-time design (no verdict) or when no feasible design was
    /// found.
    pub fn best_actuation(&self) -> Option<ActuationTally> {
        use crate::analysis::actuation::Actuation;
        let b = self.feasible_best()?;
        let names = metrics::names(self.n);
        let at = |k: &str| names.iter().position(|m| m == k);
        let (va, vs, vr, vc) = (
            at("actuation")?,
            at("saturated_fraction")?,
            at("rate_limited_fraction")?,
            at("chattering_ratio")?,
        );
        let mut t = ActuationTally::default();
        for r in b.cases.iter().chain(&self.holdout_runs) {
            let Some(v) = r
                .fields
                .get(va)
                .and_then(|v| Actuation::from_name(v.trim_matches('"')))
            else {
                continue;
            };
            t.counts[v as usize] += 1;
            let num = |i: usize| {
                r.fields
                    .get(i)
                    .and_then(|f| f.parse::<f64>().ok())
                    .unwrap_or(0.0)
            };
            t.max_clipped = t.max_clipped.max(num(vs)).max(num(vr));
            t.max_chattering = t.max_chattering.max(num(vc));
        }
        (t.counts.iter().sum::<usize>() > 0).then_some(t)
    }
    /// The frontier's answer: its best value and the nearest failing one beyond.
    pub fn frontier_answer(&self) -> (Option<f64>, Option<f64>) {
        self.frontier
            .as_ref()
            .map_or((None, None), |p| frontier_answer(p, self.largest))
    }
    /// The case on which the best design's objective is worst (its run is the one to show).
    pub fn worst_case(&self) -> Option<usize> {
        let b = self.feasible_best()?;
        b.cases
            .iter()
            .max_by(|x, y| {
                x.objective
                    .unwrap_or(f64::NEG_INFINITY)
                    .partial_cmp(&y.objective.unwrap_or(f64::NEG_INFINITY))
                    .unwrap_or(std::cmp::Ordering::Equal)
            })
            .map(|r| r.case)
    }
}

/// Runs a tune: the search (or, with `settings.frontier`, the frontier), then the best
/// design on `settings.holdout` fresh cases. `journal` holds candidates of an earlier run of
/// the same tune (`--resume`).
pub fn run(
    p: &Problem<'_>,
    file: &str,
    settings: &Settings,
    journal: &[Candidate],
    stop: &dyn Observer,
    observer: &dyn TuneObserver,
) -> Result<Report, String> {
    let n = crate::scenario::parse(p.base_text, p.base_file)
        .map_err(|e| e.to_string())?
        .n;
    let (outcome, front) = match settings.frontier {
        None => (p.search(settings.jobs, journal, stop, observer)?, None),
        Some(i) => {
            let (o, f) = frontier(
                p,
                i,
                settings.largest,
                settings.jobs,
                journal,
                stop,
                observer,
            )?;
            (o, Some(f))
        }
    };
    let interrupted = outcome.interrupted || stop.should_stop();
    let per = p.tune.case_count();
    let best = outcome.best.map(|b| outcome.candidates[b].clone());
    let (holdout, holdout_runs) = match best {
        Some(b) if b.feasible && !interrupted => {
            let holdout = p.tune.holdout(settings.holdout, p.base_text);
            let numbered: Vec<(usize, Vec<(String, Value)>)> = holdout
                .iter()
                .enumerate()
                .map(|(h, c)| (per + h, c.clone()))
                .collect();
            let (runs, _, _, _) = p.evaluate(&b.values, &numbered, stop);
            (holdout, runs)
        }
        _ => (Vec::new(), Vec::new()),
    };
    Ok(Report {
        file: file.to_string(),
        n,
        outcome,
        frontier: front,
        frontier_key: settings.frontier,
        largest: settings.largest,
        holdout,
        holdout_runs,
        interrupted: interrupted || stop.should_stop(),
        jobs: settings.jobs,
    })
}

/// `tune.csv`: one row per scenario run: the candidate, its generation and restart, the
/// varied keys' values, the case, why it was refused, the metrics of `runs.csv`, whether the
/// case met `[require]` and its objective, then the candidate's cost and feasibility.
pub fn csv(tune: &Tune, r: &Report) -> String {
    let (n, o) = (r.n, &r.outcome);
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
    csv
}

/// `tune.json`: the settings, the cases, the best design with its runs on every case, the
/// verification, the convergence history and the frontier.
pub fn document(tune: &Tune, r: &Report, wall: f64) -> Json {
    let (n, o, jobs) = (r.n, &r.outcome, r.jobs);
    let interrupted = r.interrupted;
    let front = r.frontier.as_ref();
    let frontier = r.frontier_key;
    let keys: Vec<&str> = tune.vary.iter().map(|p| p.key.as_str()).collect();
    let verification = (!r.holdout.is_empty()).then_some((&r.holdout, &r.holdout_runs));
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
                        "unmet": r.unmet,
                        "metrics": metrics_json(n, &r.fields),
                    })
                })
                .collect::<Vec<_>>(),
            runs.iter().filter(|r| r.feasible).count(),
            runs.len(),
        ),
        None => (Vec::new(), 0, 0),
    };
    let (front_best, front_beyond) = front.map_or((None, None), |p| frontier_answer(p, r.largest));
    let doc = json!({
        "tune": r.file.clone(),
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
                "unmet": r.unmet,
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
            "actuation": r.best_actuation().map(|t| json!({
                "ok": t.counts[0],
                "saturated": t.counts[1],
                "relay": t.counts[2],
                "chattering": t.counts[3],
                "max_clipped_fraction": t.max_clipped,
                "max_chattering_ratio": t.max_chattering,
            })),
        },
        "history": &o.history,
        "frontier": front.map(|p| json!({
            "key": frontier.map(|i| tune.vary[i].key.clone()),
            "goal": if r.largest { "largest" } else { "smallest" },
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
    doc
}

/// `tuned.toml`: the base scenario with the best values written in (comments and layout
/// kept) under a header saying how they were found; `None` without a feasible design.
pub fn tuned_text(tune: &Tune, r: &Report, base_text: &str) -> Option<Result<String, String>> {
    let b = r.feasible_best()?;
    let values: Vec<(String, Value)> = tune
        .vary
        .iter()
        .zip(&b.values)
        .map(|(p, v)| (p.key.clone(), Value::Num(*v)))
        .collect();
    let body = match apply(base_text, &values) {
        Ok(t) => t,
        Err(m) => return Some(Err(m)),
    };
    let header = format!(
        "# Tuned by `ftafc tune {}` (ftafc {}): seed {}, {} runs, candidate {} of {}.\n# Best {}: {:.6e} over {} case(s) ({}); holdout: {} of {} held.\n# Values: {}\n",
        r.file,
        env!("CARGO_PKG_VERSION"),
        tune.seed,
        r.outcome.runs,
        b.id,
        r.outcome.candidates.len(),
        objective_name(tune),
        b.objective.unwrap_or(f64::NAN),
        tune.case_count(),
        match tune.objective.over_cases {
            OverCases::Max => "worst case",
            OverCases::Mean => "mean",
        },
        r.holdout_held(),
        r.holdout_runs.len(),
        values
            .iter()
            .map(|(k, v)| format!("{k} = {}", v.to_field()))
            .collect::<Vec<_>>()
            .join(", ")
    );
    Some(Ok(header + &body))
}

/// The scenario text of the best design on case `j` (its run is the tune's figures).
pub fn best_case_text(
    tune: &Tune,
    r: &Report,
    base_text: &str,
    j: usize,
) -> Option<Result<String, String>> {
    let b = r.feasible_best()?;
    let mut all: Vec<(String, Value)> = tune
        .vary
        .iter()
        .zip(&b.values)
        .map(|(p, v)| (p.key.clone(), Value::Num(*v)))
        .collect();
    all.extend(tune.case(j));
    Some(apply(base_text, &all))
}

/// The objective as text: `metric`, or `w1 m1 + w2 m2`.
pub fn objective_name(tune: &Tune) -> String {
    tune.objective
        .terms
        .iter()
        .map(|(m, w)| {
            if *w == 1.0 {
                m.clone()
            } else {
                format!("{w} {m}")
            }
        })
        .collect::<Vec<_>>()
        .join(" + ")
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
                } else if let Ok(i) = f.parse::<u64>() {
                    json!(i)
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
