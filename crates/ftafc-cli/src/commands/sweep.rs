//! `ftafc sweep`: many runs of one base scenario, in parallel (rayon), sharded across machines,
//! resumable, and `ftafc sweep merge`. Each finished run is appended to `DIR/journal.csv` as
//! one line in a single write (the line is the run's row of `runs.csv`); `runs.csv` is written
//! from the journal at the end, in index order.

use crate::files;
use crate::sha256_hex as hash;
use anyhow::{Context, Result, bail};
use ftafc::scenario;
use ftafc::sweep::{MAX_RUNS, RunStatus, Sweep, header};
use rayon::prelude::*;
use serde_json::json;
use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// The command line of `ftafc sweep`.
#[derive(clap::Args)]
pub struct Args {
    /// The sweep file (TOML), or `merge` followed by the shard folders.
    #[arg(required = true)]
    pub args: Vec<PathBuf>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Worker threads (default: every core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Run only shard K of N (the indices i with i mod N = K - 1).
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    /// Continue a sweep stopped earlier in the same --out.
    #[arg(long)]
    pub resume: bool,
    /// Write each run's trajectory.csv and summary.json under DIR/runs/<index>/.
    #[arg(long)]
    pub keep_trajectories: bool,
    /// Run more than 1e7 runs.
    #[arg(long)]
    pub force: bool,
    /// The runs.csv column drawn in the map of a two-key grid (first of the histograms).
    #[arg(long, default_value = "max_abs_z1_after_T0")]
    pub metric: String,
}

/// `K/N` with `1 <= K <= N`.
pub fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (k, n) = s.split_once('/').ok_or("--shard takes K/N, e.g. 2/8")?;
    let k: usize = k
        .trim()
        .parse()
        .map_err(|_| "--shard K/N: K is not a number")?;
    let n: usize = n
        .trim()
        .parse()
        .map_err(|_| "--shard K/N: N is not a number")?;
    if n == 0 || k == 0 || k > n {
        return Err(format!("--shard {k}/{n}: needs 1 <= K <= N"));
    }
    Ok((k, n))
}

/// Field `i` of a line of `runs.csv`, unquoted: a field may hold a comma inside its quotes (a
/// reference `max(t, 0)`), so the line is split as CSV, not at every comma.
fn field(line: &str, i: usize) -> String {
    crate::csv::fields(line)
        .into_iter()
        .nth(i)
        .unwrap_or_default()
        .into_owned()
}

/// `DIR/runs/<index>/trajectory.csv` and `summary.json` of one run: the files `ftafc run` writes
/// for the same scenario (the summary with its conditioning along the run and its actuation
/// verdict), `wall_time_s` aside.
fn keep_run(
    dir: &Path,
    index: usize,
    scn: &ftafc::scenario::Scenario,
    t: &ftafc::Trajectory,
    verdict: Option<&ftafc::actuation::ActuationVerdict>,
    wall: f64,
) -> Result<()> {
    let d = files::subdir(&files::subdir(dir, "runs")?, &index.to_string())?;
    files::write_atomic(&d.join("trajectory.csv"), ftafc::output::csv(t).as_bytes())?;
    let s = ftafc::output::run_summary(scn, t, wall, verdict);
    files::write_atomic(&d.join("summary.json"), s.to_json().as_bytes())
}

/// One run of the sweep: its row of `runs.csv` (without the index), its status, and the error
/// of writing its kept trajectory (`--keep-trajectories`), if any.
fn run_one(
    sweep: &Sweep,
    base_text: &str,
    base_file: &str,
    n: usize,
    index: usize,
    keep: Option<&Path>,
    interrupt: &Arc<std::sync::atomic::AtomicBool>,
) -> (String, RunStatus, Option<anyhow::Error>) {
    let r = ftafc::sweep::run_row(sweep, base_text, base_file, n, index, Some(&**interrupt));
    let wall: f64 = r.fields.last().and_then(|w| w.parse().ok()).unwrap_or(0.0);
    let kept = match (keep, &r.run) {
        (Some(dir), Some((scn, t, v))) => keep_run(dir, index, scn, t, v.as_ref(), wall).err(),
        _ => None,
    };
    (r.fields.join(","), r.status, kept)
}

/// Reads the journal: index -> row. A line cut short by a kill (no newline) is ignored.
fn read_journal(path: &Path) -> Result<(Option<String>, BTreeMap<usize, String>)> {
    let mut rows = BTreeMap::new();
    // A journal planted as a symlink (or a FIFO) is refused, not read or extended.
    match std::fs::symlink_metadata(path) {
        Err(_) => return Ok((None, rows)),
        Ok(m) if !m.file_type().is_file() => bail!(
            "{}: not a regular file (a symlink or a device): refusing to read or extend it",
            path.display()
        ),
        Ok(_) => {}
    }
    let text = crate::read(path)?;
    if !text.is_empty() && !text.starts_with("# sweep ") {
        bail!(
            "{}: not a journal of ftafc sweep (its first line is not ours); choose another --out",
            path.display()
        );
    }
    let mut id = None;
    let complete = match text.rfind('\n') {
        Some(p) => &text[..=p],
        None => "",
    };
    for line in complete.lines() {
        if let Some(h) = line.strip_prefix("# sweep ") {
            id = Some(h.to_string());
            continue;
        }
        let Some((i, row)) = line.split_once(',') else {
            continue;
        };
        if let Ok(i) = i.parse::<usize>() {
            rows.insert(i, row.to_string());
        }
    }
    Ok((id, rows))
}

/// `ftafc sweep FILE --out DIR ...`.
pub fn run(a: Args, interrupt: Arc<std::sync::atomic::AtomicBool>) -> Result<u8> {
    let file = a.args[0].clone();
    let text = crate::read(&file)?;
    let sweep = Sweep::parse(&text, &file.display().to_string())?;
    let base_path = file.parent().unwrap_or(Path::new(".")).join(&sweep.base);
    let base_text = crate::read(&base_path).with_context(|| {
        format!(
            "{}: base = \"{}\": cannot read {}",
            file.display(),
            sweep.base,
            base_path.display()
        )
    })?;
    let base_file = base_path.display().to_string();
    let base = scenario::load(&base_text, &base_file)?;
    let n = base.design.order();
    sweep.validate(&base_text, &base_file)?;
    let total = sweep.len().unwrap_or(usize::MAX);
    if total > MAX_RUNS && !a.force {
        bail!(
            "{}: {total} runs (more than {MAX_RUNS:e}); pass --force to run them",
            file.display()
        );
    }
    if !header(&sweep.keys(), n).contains(&a.metric) || a.metric == "index" {
        bail!(
            "--metric {}: not a column of runs.csv (e.g. max_abs_z1_after_T0, max_abs_u, constraint_margin_x1, t_stop)",
            a.metric
        );
    }
    let (k, nshards) = a.shard.unwrap_or((1, 1));
    let mine: Vec<usize> = (0..total).filter(|i| i % nshards == k - 1).collect();
    let _lock = files::prepare_out(
        &a.out,
        Some(&file),
        &["runs.csv", "sweep.json", "journal.csv"],
    )?;
    let id = format!("{} {} shard {k}/{nshards}", hash(&text), hash(&base_text));
    let journal = a.out.join("journal.csv");
    let (old_id, done) = read_journal(&journal)?;
    if !done.is_empty() || old_id.is_some() {
        if !a.resume {
            bail!(
                "{} holds a journal of an earlier sweep; pass --resume to continue it, or choose another --out",
                a.out.display()
            );
        }
        if old_id.as_deref() != Some(id.as_str()) {
            bail!(
                "--resume: {} is the journal of another sweep (file, base or shard differ)",
                journal.display()
            );
        }
    }
    let pending: Vec<usize> = mine
        .iter()
        .copied()
        .filter(|i| !done.contains_key(i))
        .collect();
    // A line cut short by a kill is dropped before new lines are appended after it.
    files::drop_partial_line(&journal)?;
    let mut jf = files::open_append(&journal)?;
    if old_id.is_none() {
        jf.write_all(format!("# sweep {id}\n").as_bytes())?;
    }
    let jf = Mutex::new(jf);
    let keys = sweep.keys();
    eprintln!(
        "{}: {} runs of {} ({} in shard {k}/{nshards}, {} already done), varying {}",
        file.display(),
        total,
        base.name,
        mine.len(),
        mine.len() - pending.len(),
        keys.join(", ")
    );
    // No more threads than runs, nor than four per core (--jobs 100000 on 4 runs starts 4).
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = a
        .jobs
        .unwrap_or(cores)
        .min(4 * cores)
        .min(pending.len().max(1));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs.max(1))
        .build()
        .context("cannot start the worker threads")?;
    let start = std::time::Instant::now();
    let keep = a.keep_trajectories.then_some(a.out.as_path());
    let base = Base {
        sweep: &sweep,
        text: &base_text,
        file: &base_file,
        n,
    };
    run_pending(&base, &pool, &pending, keep, (&jf, &journal), &interrupt)?;
    drop(jf);
    let (_, rows) = read_journal(&journal)?;
    let missing = mine.iter().filter(|i| !rows.contains_key(i)).count();
    if interrupt.load(Ordering::Relaxed) || missing > 0 {
        eprintln!(
            "interrupted: {} of {} runs done; `ftafc sweep {} --out {} --resume` continues",
            mine.len() - missing,
            mine.len(),
            file.display(),
            a.out.display()
        );
        return Ok(3);
    }
    let header = header(&keys, n);
    let mut csv = header.join(",") + "\n";
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    let status_col = keys.len();
    // The actuation verdicts of the sampled runs (a board's runs can all complete with the
    // actuator pinned or the command chattering: the counts say so beside "completed").
    let actuation_col = ftafc::scenario::metrics::names(n)
        .iter()
        .position(|m| m == "actuation")
        .map(|p| status_col + p);
    let mut actuation: BTreeMap<String, usize> = BTreeMap::new();
    for i in &mine {
        let row = &rows[i];
        let status = field(row, status_col);
        *counts.entry(status).or_default() += 1;
        if let Some(c) = actuation_col {
            let v = field(row, c);
            if !v.is_empty() {
                *actuation.entry(v).or_default() += 1;
            }
        }
        csv.push_str(&format!("{i},{row}\n"));
    }
    files::write_atomic(&a.out.join("runs.csv"), csv.as_bytes())?;
    let space: Vec<serde_json::Value> = sweep
        .grid
        .iter()
        .map(|(k, v)| json!({ "key": k, "grid": v.iter().map(|x| x.to_field()).collect::<Vec<_>>() }))
        .chain(sweep.random.iter().map(|(k, d)| json!({ "key": k, "random": format!("{d:?}") })))
        .collect();
    let doc = json!({
        "sweep": file.display().to_string(),
        "base": base_file,
        "base_sha256": hash(&base_text),
        "sweep_sha256": hash(&text),
        "runs": total,
        "shard": [k, nshards],
        "runs_in_shard": mine.len(),
        "samples": sweep.samples,
        "seed": sweep.seed,
        "space": space,
        "counts": counts,
        "actuation_counts": actuation,
        "jobs": jobs,
        "wall_time_s": start.elapsed().as_secs_f64(),
        "ftafc_version": env!("CARGO_PKG_VERSION"),
    });
    let text = serde_json::to_string_pretty(&doc)? + "\n";
    files::write_atomic(&a.out.join("sweep.json"), text.as_bytes())?;
    crate::figures::sweep::write_figures(&a.out, &csv, &a.metric)?;
    let list = |m: &BTreeMap<String, usize>| {
        m.iter()
            .map(|(k, v)| format!("{v} {k}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    say!(
        "{} runs in {:.2} s ({:.1} runs/s on {jobs} jobs): {}{}; wrote {}",
        mine.len(),
        start.elapsed().as_secs_f64(),
        pending.len() as f64 / start.elapsed().as_secs_f64().max(1e-9),
        list(&counts),
        if actuation.is_empty() {
            String::new()
        } else {
            format!("; actuation: {}", list(&actuation))
        },
        a.out.join("runs.csv").display()
    );
    Ok(0)
}

/// The base scenario of a sweep: the sweep, the base file's text and name, the plant order.
struct Base<'a> {
    sweep: &'a Sweep,
    text: &'a str,
    file: &'a str,
    n: usize,
}

/// Runs the `pending` indices on `pool`, appending each finished run's row to the journal
/// (`jf`, at `journal`) and showing the progress (a bar on a terminal, else a line every tenth).
/// A run interrupted, or whose trajectory could not be kept, is not journalled: `--resume`
/// redoes it. The first error of writing the journal or a kept run is returned.
fn run_pending(
    base: &Base<'_>,
    pool: &rayon::ThreadPool,
    pending: &[usize],
    keep: Option<&Path>,
    (jf, journal): (&Mutex<std::fs::File>, &Path),
    interrupt: &Arc<std::sync::atomic::AtomicBool>,
) -> Result<()> {
    let finished = AtomicUsize::new(0);
    let failed = AtomicUsize::new(0);
    let start = std::time::Instant::now();
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let bar = tty.then(|| {
        let b = indicatif::ProgressBar::new(pending.len() as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} runs, {msg}, ETA {eta}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let step = (pending.len() / 10).max(1);
    let write_err: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    crate::watched(|| {
        pool.install(|| {
            pending.par_iter().for_each(|&i| {
                if interrupt.load(Ordering::Relaxed) {
                    return;
                }
                let (row, status, kept) =
                    run_one(base.sweep, base.text, base.file, base.n, i, keep, interrupt);
                if let Some(e) = kept {
                    // A run whose trajectory could not be kept is not finished: --resume redoes it.
                    write_err.lock().expect("lock").get_or_insert(e);
                    return;
                }
                if interrupt.load(Ordering::Relaxed) {
                    return; // an interrupted run is not a finished one
                }
                if status != RunStatus::Completed {
                    failed.fetch_add(1, Ordering::Relaxed);
                }
                let line = format!("{i},{row}\n");
                if let Ok(mut f) = jf.lock()
                    && let Err(e) = f.write_all(line.as_bytes())
                {
                    *write_err.lock().expect("lock") = Some(
                        anyhow::Error::new(e)
                            .context(format!("cannot append to {}", journal.display())),
                    );
                }
                let c = finished.fetch_add(1, Ordering::Relaxed) + 1;
                let fails = failed.load(Ordering::Relaxed);
                match &bar {
                    Some(b) => {
                        b.set_message(format!("{fails} not completed"));
                        b.inc(1);
                    }
                    None if c.is_multiple_of(step) || c == pending.len() => {
                        eprintln!(
                            "  {c}/{} runs, {fails} not completed, {:.1} s",
                            pending.len(),
                            start.elapsed().as_secs_f64()
                        );
                    }
                    None => {}
                }
            })
        })
    });
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    match write_err.lock().expect("lock").take() {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// `ftafc sweep merge DIR... --out DIR`: the shards' rows in index order, one `runs.csv`.
pub fn merge(dirs: &[PathBuf], out: &Path, metric: &str) -> Result<u8> {
    if dirs.is_empty() {
        bail!("sweep merge: name the shard folders");
    }
    crate::out_is_not_an_input(out, dirs)?;
    let mut header: Option<String> = None;
    let mut rows: BTreeMap<usize, String> = BTreeMap::new();
    // The shards must be of one sweep: the same sweep file and base (by their hashes), the
    // same number of runs and of shards, each shard once.
    let mut first: Option<(PathBuf, serde_json::Value)> = None;
    let mut shards_seen: BTreeMap<u64, PathBuf> = BTreeMap::new();
    let mut wall = 0.0;
    for d in dirs {
        let jpath = d.join("sweep.json");
        let doc: serde_json::Value =
            serde_json::from_str(&crate::read(&jpath).with_context(|| {
                format!("{}: not a sweep's folder (no sweep.json)", d.display())
            })?)
            .with_context(|| format!("{}: not a sweep.json of ftafc", jpath.display()))?;
        let field = |k: &str| doc.get(k).cloned().unwrap_or(serde_json::Value::Null);
        let shard = field("shard");
        let (k, n) = match (
            shard.get(0).and_then(|v| v.as_u64()),
            shard.get(1).and_then(|v| v.as_u64()),
        ) {
            (Some(k), Some(n)) if k >= 1 && k <= n => (k, n),
            _ => bail!(
                "{}: no valid \"shard\" (a sweep.json of ftafc sweep?)",
                jpath.display()
            ),
        };
        if field("runs").as_u64().is_none() {
            bail!("{}: no \"runs\"", jpath.display());
        }
        wall += field("wall_time_s").as_f64().unwrap_or(0.0);
        match &first {
            None => first = Some((jpath.clone(), doc.clone())),
            Some((p0, d0)) => {
                for key in ["sweep_sha256", "base_sha256", "runs"] {
                    if d0.get(key) != doc.get(key) {
                        bail!(
                            "{}: {key} differs from {}'s: the shards are not of one sweep",
                            jpath.display(),
                            p0.display()
                        );
                    }
                }
                if d0["shard"][1] != shard[1] {
                    bail!(
                        "{}: shard {k}/{n}, but {} is of {} shards: the shards are not of one split",
                        jpath.display(),
                        p0.display(),
                        d0["shard"][1]
                    );
                }
            }
        }
        if let Some(other) = shards_seen.insert(k, d.clone()) {
            bail!(
                "shard {k}/{n} is given twice: {} and {}",
                other.display(),
                d.display()
            );
        }
        let path = d.join("runs.csv");
        let text = crate::read(&path)?;
        let mut lines = text.lines();
        let h = lines.next().unwrap_or("").to_string();
        match &header {
            None => header = Some(h),
            Some(h0) if *h0 != h => bail!(
                "{}: its columns differ from the first shard's",
                path.display()
            ),
            _ => {}
        }
        for (ln, line) in lines.enumerate() {
            let (i, _) = line
                .split_once(',')
                .with_context(|| format!("{}:{}: not a row", path.display(), ln + 2))?;
            let i: usize = i
                .parse()
                .with_context(|| format!("{}:{}: bad index", path.display(), ln + 2))?;
            if rows.insert(i, line.to_string()).is_some() {
                bail!("{}: run {i} is in more than one shard", path.display());
            }
        }
    }
    let (_, doc0) = first.expect("at least one shard");
    let total = doc0["runs"].as_u64().unwrap_or(0) as usize;
    let n = doc0["shard"][1].as_u64().unwrap_or(1);
    let missing: Vec<u64> = (1..=n).filter(|k| !shards_seen.contains_key(k)).collect();
    if !missing.is_empty() {
        bail!(
            "sweep merge: shard(s) {} of {n} missing: every run of the sweep must be present",
            missing
                .iter()
                .map(|k| format!("{k}/{n}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if rows.len() != total || rows.keys().next_back().is_some_and(|&i| i >= total) {
        bail!(
            "sweep merge: the shards hold {} of the sweep's {total} runs (finish the shards, \
             with --resume, then merge)",
            rows.len()
        );
    }
    let _lock = files::prepare_out(out, None, &[])?;
    let header = header.unwrap_or_default();
    let mut csv = header.clone() + "\n";
    let status_col = crate::csv::fields(&header)
        .iter()
        .position(|c| c == "status");
    let actuation_col = crate::csv::fields(&header)
        .iter()
        .position(|c| c == "actuation");
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    let mut actuation: BTreeMap<String, usize> = BTreeMap::new();
    for r in rows.values() {
        csv.push_str(r);
        csv.push('\n');
        if let Some(c) = status_col {
            *counts.entry(field(r, c)).or_default() += 1;
        }
        if let Some(c) = actuation_col {
            let v = field(r, c);
            if !v.is_empty() {
                *actuation.entry(v).or_default() += 1;
            }
        }
    }
    let mut doc = doc0.clone();
    doc["shard"] = json!([1, 1]);
    doc["runs_in_shard"] = json!(total);
    doc["counts"] = json!(counts);
    doc["actuation_counts"] = json!(actuation);
    doc["jobs"] = serde_json::Value::Null;
    doc["wall_time_s"] = json!(wall);
    doc["merged_from"] = json!(
        dirs.iter()
            .map(|d| d.display().to_string())
            .collect::<Vec<_>>()
    );
    files::write_atomic(&out.join("runs.csv"), csv.as_bytes())?;
    let text = serde_json::to_string_pretty(&doc)? + "\n";
    files::write_atomic(&out.join("sweep.json"), text.as_bytes())?;
    crate::figures::sweep::write_figures(out, &csv, metric)?;
    say!(
        "merged {} runs from {} folders into {}",
        rows.len(),
        dirs.len(),
        out.join("runs.csv").display()
    );
    Ok(0)
}
