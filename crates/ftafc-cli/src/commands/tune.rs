//! `ftafc tune FILE --out DIR`: the search of a tune file (the library's
//! `scenario::tune`), its journal, its outputs (`tuned.toml`, `tune.csv`, `tune.json`,
//! figures, the best design's run) and its verification on fresh holdout cases; with
//! `--frontier KEY`, the best value of one key for which a design meeting `[require]` exists.

use crate::files;
use crate::sha256_hex as hash;
use crate::{EXIT_STOPPED, read, watched};
use anyhow::{Context, Result, bail};
use ftafc::tune::Tune;
use ftafc::tune::report::{self, Report, Settings};
use ftafc::tune::search::{Candidate, Generation, Problem, TuneObserver};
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
    let text = crate::read(path)?;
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
    let _lock = files::prepare_out(&a.out, Some(&a.file), OUTPUTS)?;
    files::prepare_out(&a.out, Some(&base_path), OUTPUTS)
        .map(drop)
        .ok();
    let journal = a.out.join("journal.jsonl");
    let id = journal_id(&text, &base_text, a.frontier.as_deref());
    let (old_id, done) = read_journal(&journal)?;
    for (i, c) in done.iter().enumerate() {
        if let Some(why) = ftafc::tune::search::journal_fault(&tune, c, frontier) {
            bail!(
                "{}:{}: not a candidate of this tune ({why}): the journal was edited; choose another --out",
                journal.display(),
                i + 2
            );
        }
    }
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
    files::drop_partial_line(&journal)?;
    let mut jf = files::open_append(&journal)?;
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
    let problem = Problem::new(&tune, &base_text, &base_file);
    let start = std::time::Instant::now();
    let settings = Settings {
        jobs,
        holdout: a.holdout,
        frontier,
        largest: a.largest,
    };
    let report = watched(|| report::run(&problem, &fname, &settings, &done, &*interrupt, &watch))
        .map_err(|m| anyhow::anyhow!("{fname}: {m}"))?;
    if let Some(b) = &watch.bar {
        b.finish_and_clear();
    }
    if let Some(e) = watch.error.lock().expect("lock").take() {
        return Err(e);
    }
    let wall = start.elapsed().as_secs_f64();
    write_outputs(&a, &tune, &base_text, &report, wall)
}

/// Writes what a tune leaves behind (`tune.csv`, `tune.json`, `frontier.csv`, the figures,
/// `tuned.toml` and the best design's run in `best/`), prints the summary and gives the exit
/// code.
fn write_outputs(a: &Args, tune: &Tune, base_text: &str, r: &Report, wall: f64) -> Result<u8> {
    let o = &r.outcome;
    files::write_atomic(&a.out.join("tune.csv"), report::csv(tune, r).as_bytes())?;
    let doc = report::document(tune, r, wall);
    files::write_atomic(
        &a.out.join("tune.json"),
        (serde_json::to_string_pretty(&doc)? + "\n").as_bytes(),
    )?;
    if let Some(p) = &r.frontier {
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
        files::write_atomic(&a.out.join("frontier.csv"), f.as_bytes())?;
    }
    let points: Option<Vec<(f64, bool)>> = r
        .frontier
        .as_ref()
        .map(|p| p.iter().map(|q| (q.value, q.feasible)).collect());
    crate::figures::tune::write(&a.out, tune, o, points.as_deref(), r.frontier_key)?;
    if let Some(text) = report::tuned_text(tune, r, base_text) {
        let text = text.map_err(|m| anyhow::anyhow!(m))?;
        files::write_atomic(&a.out.join("tuned.toml"), text.as_bytes())?;
        // The best design's own run, on its worst case.
        if let Some(Ok(t)) = r
            .worst_case()
            .and_then(|j| report::best_case_text(tune, r, base_text, j))
        {
            let dir = crate::files::subdir(&a.out, "best")?;
            let checked = ftafc::scenario::Checked::load(
                &t,
                &a.out.join("tuned.toml").display().to_string(),
            )?;
            crate::commands::run::run_to(
                &checked,
                false,
                &dir,
                &|k| Some(k.stem().to_string()),
                Default::default(),
            )?;
        }
    }
    let keys: Vec<&str> = tune.vary.iter().map(|p| p.key.as_str()).collect();
    let per = tune.case_count();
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
    if r.frontier.is_some() {
        let k = r.frontier_key.map_or("", |i| tune.vary[i].key.as_str());
        match r.frontier_answer() {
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
    let (held, total) = (r.holdout_held(), r.holdout_runs.len());
    match (r.best(), r.feasible_best()) {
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
                "  verification: {} of {per} case(s) held; holdout: {held} of {total} held{}",
                b.cases.iter().filter(|c| c.feasible).count(),
                if held < total {
                    let first = r.holdout_runs.iter().position(|c| !c.feasible);
                    let why = first.map_or(String::new(), |k| {
                        let c = &r.holdout_runs[k];
                        match &c.refused {
                            Some(w) => format!("; holdout case {} was refused: {w}", k + 1),
                            None => {
                                format!("; holdout case {} missed {}", k + 1, c.unmet.join(", "))
                            }
                        }
                    });
                    format!(
                        ": the design does NOT hold on every fresh case (tune.json, verification){why}"
                    )
                } else {
                    String::new()
                }
            );
            if let Some(line) = actuation_line(tune, r) {
                say!("{line}");
            }
            say!("  wrote {}", a.out.join("tuned.toml").display());
        }
        (Some(b), None) => {
            // Where the closest candidate fell short: its case furthest from [require].
            let worst = b
                .cases
                .iter()
                .max_by(|x, y| x.shortfall.total_cmp(&y.shortfall));
            let missed = worst.map_or(String::new(), |c| match (&c.refused, c.unmet.is_empty()) {
                (Some(why), _) => {
                    format!("; on case {} the scenario refused it: {why}", c.case + 1)
                }
                (None, false) => {
                    format!("; on case {} it missed {}", c.case + 1, c.unmet.join(", "))
                }
                (None, true) => String::new(),
            });
            say!(
                "  NO candidate met [require] on every case; the closest is candidate {} (cost {:.6e}: {:e} plus its mean shortfall {:.4}){missed}; its runs are in tune.json and tune.csv; no tuned.toml",
                b.id,
                b.cost,
                ftafc::tune::search::INFEASIBLE,
                b.cost - ftafc::tune::search::INFEASIBLE
            )
        }
        (None, None) => say!("  no candidate was evaluated"),
    }
    say!("  wrote {}", a.out.display());
    if r.interrupted {
        eprintln!(
            "interrupted: the best so far is kept; `ftafc tune {} --out {} --resume` continues",
            a.file.display(),
            a.out.display()
        );
        return Ok(EXIT_STOPPED);
    }
    Ok(if r.all_held() { 0 } else { EXIT_STOPPED })
}

/// The console's line on the actuation of the best design's verification runs: a tune whose
/// `[require]` does not bound the actuation can hold its funnel with a relay or a chattering
/// command, and the verdict says so beside "held".
fn actuation_line(tune: &Tune, r: &Report) -> Option<String> {
    let t = r.best_actuation()?;
    let total: usize = t.counts.iter().sum();
    let names = ["ok", "saturated", "relay", "chattering"];
    let mut parts: Vec<String> = names
        .iter()
        .zip(t.counts)
        .filter(|(_, c)| *c > 0)
        .map(|(v, c)| format!("{v} on {c}"))
        .collect();
    if t.counts[0] == total {
        return Some(format!(
            "  actuation of the best design: ok on all {total} verification runs (clipped in at most {:.2} % of the samples)",
            100.0 * t.max_clipped
        ));
    }
    if t.counts[1] + t.counts[2] > 0 {
        parts.push(format!(
            "clipped in up to {:.2} % of the samples",
            100.0 * t.max_clipped
        ));
    }
    if t.counts[3] > 0 {
        parts.push(format!(
            "u varies up to {:.1}x as much per second after T0 as in continuous time",
            t.max_chattering
        ));
    }
    let hint = if tune.require.iter().any(|q| q.metric == "actuation") {
        ""
    } else {
        "; [require] does not bound it (actuation = \"ok\" does)"
    };
    Some(format!(
        "  WARNING: actuation of the best design over its {total} verification runs: {}{hint}",
        parts.join(", ")
    ))
}
