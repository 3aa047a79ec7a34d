//! `ftafc`: the command line of the ftafc library. It parses scenario files, runs the closed
//! loop, prints, writes files and draws; the mathematics lives in the library.

mod figures;
mod report;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use figures::{Kind, RunData};
use ftafc::Trajectory;
use ftafc::output;
use ftafc::scenario::{self, Scenario, Status};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// `println!` that ends the process with one line on stderr and exit code 2 when standard output
/// cannot be written (`> /dev/full`), instead of panicking.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout().lock(), $($arg)*) {
            $crate::stdout_failed(e)
        }
    }};
}

mod html;
mod plot;
mod sweep;
mod sweep_figures;

fn stdout_failed(e: std::io::Error) -> ! {
    eprintln!("error: cannot write to standard output: {e}");
    std::process::exit(i32::from(EXIT_BAD))
}

const EXAMPLE_1: &str = include_str!("../../../examples/paper-example-1.toml");
const EXAMPLE_2: &str = include_str!("../../../examples/paper-example-2.toml");

/// Exit code of a run stopped by a safety condition (outputs still written).
const EXIT_STOPPED: u8 = 3;
/// Exit code of bad input or a failed check.
const EXIT_BAD: u8 = 2;

#[derive(Parser)]
#[command(
    name = "ftafc",
    version,
    about = "Finite-time adaptive fuzzy tracking control of state-constrained pure-feedback systems"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate a scenario: writes DIR/trajectory.csv, DIR/summary.json and DIR/figures/.
    Run {
        /// Scenario file (TOML).
        file: PathBuf,
        /// Output folder (default: out/<file stem>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Run even when a check of `ftafc check` fails (Assumption 1, conditioning).
        #[arg(long)]
        force: bool,
        /// Also write DIR/report.html (as `ftafc report DIR`).
        #[arg(long)]
        report: bool,
    },
    /// Redraw every figure of a past run from DIR/trajectory.csv and DIR/summary.json (no
    /// simulation).
    Plot {
        /// The run's output folder.
        dir: PathBuf,
        /// Where the figures go (default: DIR/figures).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Overlay the figures of several runs, each in its own colour, and tabulate their
    /// summary metrics side by side: writes OUT/figures/ and OUT/compare.csv.
    Compare {
        /// The runs' output folders.
        #[arg(required = true, num_args = 1..)]
        dirs: Vec<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Write DIR/report.html: one self-contained page with the scenario, the check lines, the
    /// paper's claims against the measured values, the metrics and every figure.
    Report {
        /// The run's output folder.
        dir: PathBuf,
    },
    /// Run both examples of the paper (built in) with all eleven figures.
    Reproduce {
        /// Output folder (default: out).
        #[arg(long, default_value = "out")]
        out: PathBuf,
    },
    /// Evaluate the controller at one point and print JSON.
    Eval {
        /// Scenario file (TOML).
        file: PathBuf,
        /// Time t.
        #[arg(long, allow_hyphen_values = true)]
        t: f64,
        /// Plant state x1,x2,...
        #[arg(
            long,
            value_delimiter = ',',
            allow_hyphen_values = true,
            required = true
        )]
        x: Vec<f64>,
        /// Adaptive parameters thetahat1,... (default: the scenario's theta0).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        theta: Option<Vec<f64>>,
        /// Nussbaum argument zeta (default: the scenario's zeta0).
        #[arg(long, allow_hyphen_values = true)]
        zeta: Option<f64>,
    },
    /// The checks of SPEC §7, one line each: pass / warn / fail.
    Check {
        /// Scenario file (TOML).
        file: PathBuf,
    },
    /// Largest feasible gains K_1..K_{n-1} (paper Section IV, SPEC §8).
    Feasibility {
        /// Scenario file (TOML).
        file: PathBuf,
        /// `set`: semi-infinite program over Omega; `simulate`: closed-loop runs.
        #[arg(long, value_enum, default_value = "set")]
        mode: Mode,
        /// Write a copy of the scenario with the gains replaced.
        #[arg(long)]
        apply: Option<PathBuf>,
        /// Output folder for feasibility.json (default: out/<file stem>).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Runs a grid or Monte Carlo set of scenarios in parallel: writes DIR/runs.csv and
    /// DIR/sweep.json. `ftafc sweep merge DIR... --out DIR` joins shards.
    Sweep(sweep::Args),
    /// Largest sample period at which the design holds (SPEC §5b), by bisection with sampled
    /// runs; writes OUT/implementable.json.
    Implementable {
        /// Scenario file (TOML); its other [implementation] settings are kept.
        file: PathBuf,
        /// Output folder (default: out/<file stem>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Smallest period tried (s).
        #[arg(long, default_value_t = ftafc::implementation::DEFAULT_SEARCH[0])]
        min: f64,
        /// Largest period tried (s).
        #[arg(long, default_value_t = ftafc::implementation::DEFAULT_SEARCH[1])]
        max: f64,
    },
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Mode {
    Set,
    Simulate,
}

fn main() -> ExitCode {
    // Like other command-line tools, end quietly when the reader of stdout goes away
    // (`ftafc check f.toml | head`) instead of panicking on a broken pipe.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            // Help, version, or a usage error: printed by clap, but a failed write is an error.
            if let Err(w) = e.print() {
                stdout_failed(w);
            }
            return ExitCode::from(u8::try_from(e.exit_code()).unwrap_or(EXIT_BAD));
        }
    };
    match dispatch(cli.command) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(EXIT_BAD)
        }
    }
}

fn dispatch(cmd: Command) -> Result<u8> {
    // The signal handler for every phase (see `WATCHED`).
    interrupt_flag();
    match cmd {
        Command::Run {
            file,
            out,
            force,
            report: with_report,
        } => {
            let text = read(&file)?;
            let parsed = scenario::parse(&text, &file.display().to_string())?;
            let failed_assumptions = parsed.clone();
            let mut scn = scenario::finish(parsed)?;
            scn.name = output::printable(&scn.name);
            let failed = scenario::failed_checks(&failed_assumptions, &scn);
            if !failed.is_empty() {
                for c in &failed {
                    eprintln!("{}", check_line(&file.display().to_string(), &text, c));
                }
                if force {
                    eprintln!("--force: running although `ftafc check` fails");
                } else {
                    bail!(
                        "{}: `ftafc check` fails (above); pass --force to run anyway",
                        file.display()
                    );
                }
            }
            let out = default_out(&file, out);
            let _lock = report::prepare_out(&out, Some(&file), RUN_OUTPUTS)?;
            if let Some(imp) = &scn.options.implementation
                && let Some(bound) = sample_period_estimate(&scn)
                && imp.sample_time > bound
            {
                say!(
                    "WARNING: implementation.sample_time = {} s is beyond the estimated largest period 2 / max|eig(J)| = {bound:.3e} s (ftafc check); expect the funnel or the constraints to be lost",
                    imp.sample_time
                );
            }
            let (traj, _, data) = run_to(&scn, &text, &out, &|k| Some(k.stem().to_string()))?;
            print_run(&scn, &traj, &out);
            if with_report {
                let page = html::report(&[html::Run::read(&out, data)?], None)?;
                report::write_atomic(&out.join("report.html"), page.as_bytes())?;
                say!("  wrote {}", out.join("report.html").display());
            }
            Ok(if traj.completed() { 0 } else { EXIT_STOPPED })
        }
        Command::Reproduce { out } => reproduce(&out),
        Command::Plot { dir, out } => plot::plot(&dir, out.as_deref()),
        Command::Compare { dirs, out } => plot::compare(&dirs, &out),
        Command::Report { dir } => html::write_report(&dir),
        Command::Eval {
            file,
            t,
            x,
            theta,
            zeta,
        } => eval(&file, t, &x, theta, zeta),
        Command::Check { file } => check(&file),
        Command::Feasibility {
            file,
            mode,
            apply,
            out,
        } => feasibility(&file, mode, apply.as_deref(), out),
        Command::Implementable {
            file,
            out,
            min,
            max,
        } => implementable(&file, out, min, max),
        Command::Sweep(a) => {
            if a.args[0].as_os_str() == "merge" {
                return sweep::merge(&a.args[1..], &a.out, &a.metric);
            }
            if a.args.len() > 1 {
                bail!("sweep takes one sweep file (or `merge DIR...`)");
            }
            if a.jobs == Some(0) {
                bail!("--jobs 0: needs at least one worker");
            }
            sweep::run(a, interrupt_flag())
        }
    }
}

fn default_out(file: &Path, out: Option<PathBuf>) -> PathBuf {
    let stem = file
        .file_stem()
        .map_or("scenario".into(), |s| s.to_string_lossy().into_owned());
    out.unwrap_or_else(|| Path::new("out").join(stem))
}

/// The estimate `2 / max|eig(J)|` along the ideal manifold (`None` where it cannot be formed).
fn sample_period_estimate(scn: &Scenario) -> Option<f64> {
    let pts = ftafc::conditioning::along_reference(
        &scn.design,
        &scn.plant,
        &scn.reference,
        &scn.state0,
        scn.options.t_end,
    )
    .ok()?;
    let (stiff, _, _) = ftafc::conditioning::worst(&pts);
    Some(ftafc::conditioning::sample_period_bound(stiff))
}

fn implementable(file: &Path, out: Option<PathBuf>, lo: f64, hi: f64) -> Result<u8> {
    let scn = load(file)?;
    if !(lo.is_finite() && lo > 0.0 && hi.is_finite() && lo < hi) {
        bail!("--min {lo} and --max {hi}: need finite 0 < min < max");
    }
    if hi > scn.options.t_end {
        bail!(
            "--max {hi}: longer than the run (simulation.t_end = {} s)",
            scn.options.t_end
        );
    }
    let out = default_out(file, out);
    let _lock = report::prepare_out(&out, Some(file), &["implementable.json"])?;
    let base = scn
        .options
        .implementation
        .clone()
        .unwrap_or_else(|| ftafc::Implementation::new(hi));
    let flag = interrupt_flag();
    let estimate = sample_period_estimate(&scn);
    say!(
        "{}: largest sample period in [{lo:e}, {hi:e}] s, by sampled runs over {} s",
        scn.name,
        scn.options.t_end
    );
    let start = std::time::Instant::now();
    let search = watched(|| {
        ftafc::implementation::largest_sample_time(
            lo,
            hi,
            ftafc::implementation::SEARCH_RATIO,
            |ts| {
                let mut o = scn.options.clone();
                let mut imp = base.clone();
                imp.sample_time = ts;
                o.implementation = Some(imp);
                o.interrupt = Some(flag.clone());
                let traj = scn.simulate_with(o);
                let (holds, run) = match &traj {
                    Ok(t) => (t.held(), output::trial(t)),
                    Err(e) => (
                        false,
                        json!({ "status": "error", "message": e.to_string() }),
                    ),
                };
                let what = match &traj {
                    Ok(t) if t.completed() && holds => "holds".to_string(),
                    Ok(t) => t
                        .stop
                        .as_ref()
                        .map_or("completed, but a margin is not positive".into(), |r| {
                            format!("stopped: {r}")
                        }),
                    Err(e) => format!("error: {e}"),
                };
                say!("  Ts = {ts:.4e} s: {what}");
                ftafc::implementation::Trial {
                    sample_time: ts,
                    holds,
                    run,
                }
            },
        )
    });
    let interrupted = flag.load(Ordering::Relaxed);
    let wall = start.elapsed().as_secs_f64();
    let runs: Vec<serde_json::Value> = search
        .trials
        .iter()
        .map(|t| {
            let mut v = json!({ "sample_time": t.sample_time, "holds": t.holds });
            if let (serde_json::Value::Object(m), serde_json::Value::Object(r)) = (&mut v, &t.run) {
                m.extend(r.clone());
            }
            v
        })
        .collect();
    let largest = if interrupted { None } else { search.largest };
    let doc = json!({
        "scenario": scn.name,
        "file": file.display().to_string(),
        "t_end": scn.options.t_end,
        "bounds": [lo, hi],
        "ratio": ftafc::implementation::SEARCH_RATIO,
        "implementation": output::implementation(Some(&base)),
        "largest_sample_time": largest,
        "smallest_failing_sample_time": if interrupted { None } else { search.smallest_failing },
        "estimate_2_over_lambda_max": estimate.map(output::num),
        "interrupted": interrupted,
        "runs": runs,
        "wall_time_s": wall,
        "ftafc_version": env!("CARGO_PKG_VERSION"),
    });
    let text = serde_json::to_string_pretty(&doc)? + "\n";
    report::write_atomic(&out.join("implementable.json"), text.as_bytes())?;
    if interrupted {
        say!("  interrupted: no answer");
    } else {
        match search.largest {
            Some(ts) => say!(
                "  largest sample period: {ts:.4e} s ({:.4e} Hz){}",
                1.0 / ts,
                search
                    .smallest_failing
                    .map_or(" (the upper bound)".into(), |f| format!(
                        "; fails at {f:.4e} s"
                    ))
            ),
            None => say!("  no sample period in [{lo:e}, {hi:e}] s holds"),
        }
    }
    if let Some(e) = estimate {
        say!("  estimate from the conditioning: Ts < 2 / max|eig(J)| = {e:.4e} s");
    }
    say!("  wrote {}", out.join("implementable.json").display());
    Ok(if interrupted { EXIT_STOPPED } else { 0 })
}

fn read(file: &Path) -> Result<String> {
    std::fs::read_to_string(file)
        .with_context(|| format!("cannot read scenario file {}", file.display()))
}

fn load(file: &Path) -> Result<Scenario> {
    let text = read(file)?;
    let mut scn = scenario::load(&text, &file.display().to_string())?;
    scn.name = output::printable(&scn.name);
    Ok(scn)
}

/// The files `ftafc run` writes into its folder (none may be the scenario file itself).
const RUN_OUTPUTS: &[&str] = &[
    "trajectory.csv",
    "summary.json",
    "conditioning.csv",
    "scenario.toml",
    "report.html",
];

/// Whether the current phase watches the interrupt flag (a simulation, which then stops and
/// writes what it computed). In any other phase SIGINT, SIGTERM or SIGHUP end the process at
/// once (exit 130): every output is written atomically, so nothing is left half-written.
static WATCHED: AtomicBool = AtomicBool::new(false);

/// Exit code of a process ended by a signal outside a simulation.
const EXIT_SIGNAL: i32 = 130;

fn interrupt_flag() -> Arc<AtomicBool> {
    static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    FLAG.get_or_init(|| {
        let f = Arc::new(AtomicBool::new(false));
        let g = f.clone();
        // Without a handler (e.g. another one is installed) a signal simply ends the process;
        // the atomic writes still leave no half-written file.
        let _ = ctrlc::set_handler(move || {
            if WATCHED.load(Ordering::SeqCst) && !g.load(Ordering::SeqCst) {
                g.store(true, Ordering::SeqCst);
            } else {
                report::remove_pending();
                eprintln!("interrupted");
                std::process::exit(EXIT_SIGNAL);
            }
        });
        f
    })
    .clone()
}

/// Runs `f` as a phase that watches the interrupt flag (a second signal still ends the process).
fn watched<T>(f: impl FnOnce() -> T) -> T {
    WATCHED.store(true, Ordering::SeqCst);
    let r = f();
    WATCHED.store(false, Ordering::SeqCst);
    r
}

/// Runs a scenario and writes its outputs into `out`: `trajectory.csv`, `summary.json`,
/// `conditioning.csv`, `scenario.toml` (the scenario's text, for `ftafc report`) and the
/// figures, each under the file stem `stem` gives its kind (none for `None`). The figures are
/// drawn from the written texts, exactly as `ftafc plot` redraws them.
fn run_to(
    scn: &Scenario,
    text: &str,
    out: &Path,
    stem: &dyn Fn(Kind) -> Option<String>,
) -> Result<(Trajectory, serde_json::Value, RunData)> {
    let mut options = scn.options.clone();
    options.interrupt = Some(interrupt_flag());
    let start = std::time::Instant::now();
    let traj =
        watched(|| scn.simulate_with(options)).map_err(|e| anyhow::anyhow!("{}: {e}", scn.name))?;
    let wall = start.elapsed().as_secs_f64();
    let points = output::conditioning_points(scn, &traj);
    let extra = output::conditioning_summary(&points, scn.design.performance().t0());
    let csv = output::csv(&traj);
    let cond = output::conditioning_csv(&points);
    let summary = output::summary(scn, &traj, wall, extra);
    report::write_atomic(&out.join("trajectory.csv"), csv.as_bytes())?;
    let json = serde_json::to_string_pretty(&summary)? + "\n";
    report::write_atomic(&out.join("summary.json"), json.as_bytes())?;
    report::write_atomic(&out.join("conditioning.csv"), cond.as_bytes())?;
    report::write_atomic(&out.join("scenario.toml"), text.as_bytes())?;
    let data = RunData::new(&csv, &summary, Some(&cond), &out.display().to_string())?;
    figures::write_all(&figures::figures(&data), &out.join("figures"), stem)?;
    Ok((traj, summary, data))
}

fn print_run(scn: &Scenario, traj: &Trajectory, out: &Path) {
    let m = traj.metrics();
    match &traj.stop {
        None => say!("{}: completed t = {} s", scn.name, traj.options.t_end),
        Some(r) => say!("{}: STOPPED: {r}", scn.name),
    }
    say!(
        "  funnel held: {}, settled within mu_t0 = {} after T0 = {:.3} s: {} (max |z1| = {})",
        yes(m.funnel_held),
        m.mu_t0,
        m.t0,
        yes(m.settled),
        m.max_abs_z1_after_t0
            .map_or("n/a".into(), |v| format!("{v:.3e}"))
    );
    let margins: Vec<String> = m
        .constraint_margin
        .iter()
        .enumerate()
        .map(|(i, v)| format!("x{}: {v:.4}", i + 1))
        .collect();
    say!(
        "  constraint margins k_ci - max|x_i|: {}",
        margins.join(", ")
    );
    match (&traj.sampled, &traj.options.implementation) {
        (Some(st), Some(imp)) => {
            say!(
                "  max |u| = {:.4e} (as applied); sampled at Ts = {} s: {} controller samples, plant steps {}, plant evaluations {}",
                m.max_abs_u,
                imp.sample_time,
                st.samples,
                traj.stats.steps,
                traj.stats.rhs_evaluations
            );
            if imp.limits_input() {
                say!(
                    "  command clipped: saturation in {:.2} % of samples, slew limit in {:.2} %",
                    100.0 * st.saturated_fraction(),
                    100.0 * st.rate_limited_fraction()
                );
            }
        }
        _ => say!(
            "  max |u| = {:.4e}; steps {}, rhs {}, jacobians {}",
            m.max_abs_u,
            traj.stats.steps,
            traj.stats.rhs_evaluations,
            traj.stats.jacobian_evaluations
        ),
    }
    if let Some(e) = &traj.u_error {
        match (e.max_after_t0, e.relative_after_t0()) {
            (Some(a), Some(r)) => {
                say!(
                    "  estimated error of u: {:.2e} over the run, {a:.2e} after T0 ({:.2e} of its range)",
                    e.max,
                    r
                );
                if e.resolved() == Some(false) {
                    say!(
                        "  WARNING: u after T0 is not resolved: its estimated error is {:.1} % of its range; tighten simulation.rtol/atol",
                        100.0 * r
                    );
                }
            }
            _ => say!(
                "  estimated error of u: {:.2e} (the run ended before T0)",
                e.max
            ),
        }
    }
    say!("  wrote {}", out.display());
}

fn yes(b: bool) -> &'static str {
    if b { "yes" } else { "NO" }
}

fn reproduce(out: &Path) -> Result<u8> {
    use figures::Kind::*;
    let cases = [
        (
            EXAMPLE_1,
            "paper-example-1",
            [
                (TrackingError, "fig01_tracking_error"),
                (TransformedError, "fig02_transformed_error"),
                (States, "fig03_states"),
                (AdaptiveParameters, "fig04_adaptive_parameters"),
                (VirtualControlAndInput, "fig05_virtual_control_and_input"),
                (Stiffness, "stiffness"),
            ]
            .to_vec(),
        ),
        (
            EXAMPLE_2,
            "paper-example-2",
            [
                (TrackingError, "fig06_tracking_error"),
                (TransformedError, "fig07_transformed_error"),
                (States, "fig08_states"),
                (AdaptiveParameters, "fig09_adaptive_parameters"),
                (NussbaumArgument, "fig10_nussbaum_argument"),
                (VirtualControlAndInput, "fig11_virtual_control_and_input"),
                (Stiffness, "stiffness"),
            ]
            .to_vec(),
        ),
    ];
    let _lock = report::prepare_out(out, None, &["report.html"])?;
    let mut rows: Vec<(String, Vec<String>)> = Vec::new();
    let mut runs = Vec::new();
    let mut code = 0;
    for (col, (text, name, figs)) in cases.iter().enumerate() {
        let scn = scenario::load(text, &format!("<built-in {name}.toml>"))?;
        let dir = out.join(name);
        let _lock = report::prepare_out(&dir, None, &[])?;
        let stem = |k: figures::Kind| {
            figs.iter()
                .find(|(kind, _)| *kind == k)
                .map(|(_, f)| f.to_string())
        };
        let (traj, summary, data) = run_to(&scn, text, &dir, &stem)?;
        print_run(&scn, &traj, &dir);
        if !traj.completed() {
            code = EXIT_STOPPED;
        }
        for (k, c) in html::claims(&summary).into_iter().enumerate() {
            if col == 0 {
                rows.push((c.claim, vec![c.measured]));
            } else if let Some(r) = rows.get_mut(k) {
                r.1.push(c.measured);
            } else {
                rows.push((c.claim, vec!["".into(), c.measured]));
            }
        }
        runs.push(html::Run::read(&dir, data)?);
    }
    say!();
    say!(
        "{:<42} {:<34} Example 2 (measured)",
        "paper's claim",
        "Example 1 (measured)"
    );
    say!("{}", "-".repeat(110));
    for (claim, vals) in rows {
        say!(
            "{:<42} {:<34} {}",
            claim,
            vals.first().cloned().unwrap_or_default(),
            vals.get(1).cloned().unwrap_or_default()
        );
    }
    let page = html::report(&runs, Some("The paper's two examples"))?;
    report::write_atomic(&out.join("report.html"), page.as_bytes())?;
    say!("wrote {}", out.join("report.html").display());
    Ok(code)
}

fn eval(file: &Path, t: f64, x: &[f64], theta: Option<Vec<f64>>, zeta: Option<f64>) -> Result<u8> {
    let scn = load(file)?;
    let v = output::evaluation(&scn, t, x, theta.as_deref(), zeta)?;
    say!("{}", serde_json::to_string_pretty(&v)?);
    Ok(0)
}

fn check(file: &Path) -> Result<u8> {
    let text = read(file)?;
    let name = file.display().to_string();
    let lines = match scenario::check(&text, &name) {
        Ok(l) => l,
        Err(e) => {
            say!("fail  {:<18} {e}", "parse");
            return Ok(EXIT_BAD);
        }
    };
    let mut code = 0;
    for l in &lines {
        say!("{}", check_line(&name, &text, l));
        if l.status == Status::Fail {
            code = EXIT_BAD;
        }
    }
    Ok(code)
}

/// One line of `ftafc check`: verdict, rule, the place (for a warning or failure), the key and
/// the message.
fn check_line(file: &str, text: &str, l: &scenario::CheckLine) -> String {
    let mut l = l.clone();
    scenario::place(text, &mut l);
    let loc = match (l.status, l.location) {
        (Status::Pass, _) | (_, None) => String::new(),
        (_, Some((line, col))) => format!("{file}:{line}:{col}: "),
    };
    let key = if l.key.is_empty() {
        String::new()
    } else {
        format!("{}: ", l.key)
    };
    format!(
        "{:<5} {:<18} {loc}{key}{}",
        l.status.name(),
        l.rule,
        l.message
    )
}

fn feasibility(file: &Path, mode: Mode, apply: Option<&Path>, out: Option<PathBuf>) -> Result<u8> {
    use ftafc::feasibility::{Problem, funnel_fraction, simulate};
    let text = read(file)?;
    let mut scn = scenario::load(&text, &file.display().to_string())?;
    scn.name = output::printable(&scn.name);
    let (om, set, sim) = scenario::feasibility_setup(&scn).map_err(|(k, m)| {
        let (line, col) = scenario::locate_key(&text, &k).unwrap_or((1, 1));
        anyhow::anyhow!("{}:{line}:{col}: {k}: {m}", file.display())
    })?;
    let n = scn.design.order();
    let out = default_out(file, out);
    let _lock = report::prepare_out(&out, Some(file), &["feasibility.json"])?;
    say!("Omega ([feasibility] table; defaults where not given):");
    say!(
        "  e_max      = {}   (|z1| <= {:.4} mu(t))",
        om.e_max,
        funnel_fraction(om.e_max)
    );
    say!("  z_max      = {}   (|z_j|, j = 2..n-1)", om.z_max);
    say!("  theta_max  = {}", om.theta_max);
    say!(
        "  yd_bounds  = {:?}   (|y_d^(j)| <= A_j, j = 0..n-1)",
        om.yd_bounds
    );
    say!("  t          in [0, {:.6}] (T0) for mu^(j)", om.t_max);
    say!("  k_bounds   = {:?}", set.k_bounds);
    say!(
        "  samples    = {}, verify_samples = {}, seed = {}, margin = {}",
        set.samples,
        set.verify_samples,
        set.seed,
        set.margin
    );
    let bar = indicatif::ProgressBar::new_spinner();
    bar.set_message(format!("{mode:?} mode: searching"));
    bar.enable_steady_tick(std::time::Duration::from_millis(120));
    let start = std::time::Instant::now();
    let (gains, json) = match mode {
        Mode::Set => {
            let mut yd0 = vec![0.0; n + 1];
            ftafc::Reference::derivatives(&scn.reference, 0.0, &mut yd0);
            let rep = Problem::new(&scn.design, &om)
                .with_initial_point(&scn.x0, &yd0, scn.state0)
                .solve(&set);
            bar.finish_and_clear();
            say!();
            if rep.infeasible {
                say!(
                    "INFEASIBLE: already at the lower gain bounds some sup |alpha_(i-1)| >= k_ci; the terms without K are too large on this Omega (reduce e_max / z_max, or widen k_c)."
                );
            }
            say!(
                "{:<12} {:>14} {:>14} {:>14}  worst point (e, z_2.., theta.., y_d^(0..), t)",
                "constraint",
                "k_ci",
                "sup|alpha|",
                "margin"
            );
            for c in &rep.constraints {
                say!(
                    "{:<12} {:>14.6} {:>14.6} {:>14.6}  {:?}",
                    format!("|alpha{}|<k_c{}", c.index - 1, c.index),
                    c.bound,
                    c.sup,
                    c.margin,
                    c.worst_point
                );
            }
            if let Some(a) = &rep.initial_alpha {
                for (j, v) in a.iter().enumerate() {
                    say!(
                        "{:<12} {:>14.6} {:>14.6} {:>14.6}  initial point x(0), t = 0",
                        format!("|alpha{}(0)|<k_c{}", j + 1, j + 2),
                        scn.design.k_c()[j + 1],
                        v,
                        scn.design.k_c()[j + 1] - v
                    );
                }
            }
            let json = json!({
                "mode": "set",
                "initial_alpha": rep.initial_alpha,
                "scenario": scn.name,
                "gains": rep.gains,
                "verified": rep.verified,
                "infeasible": rep.infeasible,
                "rounds": rep.rounds,
                "evaluations": rep.evaluations,
                "omega": {
                    "e_max": om.e_max, "z_max": om.z_max, "theta_max": om.theta_max,
                    "yd_bounds": om.yd_bounds, "t": [0.0, om.t_max],
                },
                "settings": { "k_bounds": set.k_bounds, "samples": set.samples, "verify_samples": set.verify_samples, "seed": set.seed, "margin": set.margin },
                "constraints": rep.constraints.iter().map(|c| json!({
                    "index": c.index, "k_c": c.bound, "sup_abs_alpha": output::num(c.sup), "margin": output::num(c.margin),
                    "worst_point": c.worst_point, "worst_signals": c.worst_signals,
                })).collect::<Vec<_>>(),
            });
            (
                if rep.infeasible {
                    None
                } else {
                    Some(rep.gains)
                },
                json,
            )
        }
        Mode::Simulate => {
            let rep = simulate(
                &scn.design,
                &scn.plant,
                &scn.reference,
                &scn.x0,
                &scn.state0,
                &sim,
            );
            bar.finish_and_clear();
            say!();
            say!(
                "simulate mode: {} closed-loop runs ({} per candidate, spread {} k_c, t_end {})",
                rep.runs,
                sim.runs,
                sim.initial_state_spread,
                sim.options.t_end
            );
            for (i, m) in rep.state_margins.iter().enumerate() {
                say!("  k_c{} - max|x{}|      = {m:.6}", i + 1, i + 1);
            }
            for (i, m) in rep.alpha_margins.iter().enumerate() {
                say!("  k_c{} - max|alpha{}|  = {m:.6}", i + 2, i + 1);
            }
            let kc = scn.design.k_c();
            let ok = rep.all_completed
                && rep
                    .state_margins
                    .iter()
                    .enumerate()
                    .all(|(i, &m)| m >= sim.margin * kc[i] && m > 0.0)
                && rep
                    .alpha_margins
                    .iter()
                    .enumerate()
                    .all(|(i, &m)| m >= sim.margin * kc[i + 1] && m > 0.0);
            let json = json!({
                "mode": "simulate", "scenario": scn.name, "gains": rep.gains, "runs": rep.runs,
                "all_completed": rep.all_completed, "feasible": ok,
                "state_margins": rep.state_margins.iter().map(|&v| output::num(v)).collect::<Vec<_>>(),
                "alpha_margins": rep.alpha_margins.iter().map(|&v| output::num(v)).collect::<Vec<_>>(),
                "settings": { "margin": sim.margin, "k_bounds": sim.k_bounds, "initial_state_spread": sim.initial_state_spread, "runs": sim.runs, "seed": sim.seed, "max_candidates": sim.max_candidates, "t_end": sim.options.t_end },
            });
            (ok.then_some(rep.gains), json)
        }
    };
    let wall = start.elapsed().as_secs_f64();
    let mut json = json;
    json["wall_time_s"] = json!(wall);
    json["ftafc_version"] = json!(env!("CARGO_PKG_VERSION"));
    json["paper_gains"] = json!(scn.design.k());
    let old = &scn.design.k()[..n - 1];
    let bounds = match mode {
        Mode::Set => set.k_bounds.clone(),
        Mode::Simulate => sim.k_bounds.clone(),
    };
    match &gains {
        Some(g) => {
            say!(
                "\ngains K_1..K_{} = {:?} (file: {:?}); {:.2} s",
                n - 1,
                g,
                old,
                wall
            );
            let at: Vec<bool> = g
                .iter()
                .zip(&bounds)
                .map(|(v, b)| (v - b[1]).abs() <= 1e-6 * b[1] || (v - b[0]).abs() <= 1e-6 * b[0])
                .collect();
            for (j, (&a, b)) in at.iter().zip(&bounds).enumerate() {
                if a {
                    say!(
                        "  K_{} = {} sits at its search bound (k_bounds[{}] = [{}, {}]): the constraints may allow another value",
                        j + 1,
                        g[j],
                        j + 1,
                        b[0],
                        b[1]
                    );
                }
            }
            json["at_bound"] = json!(at);
        }
        None => say!("\nno feasible gains found in k_bounds (file: {old:?}); {wall:.2} s"),
    }
    // The applied file is verified by its own simulation before anything is reported applied.
    let mut applied: Option<(PathBuf, String)> = None;
    if let Some(dest) = apply {
        let Some(g) = gains.clone() else {
            bail!("--apply: no feasible gains to apply");
        };
        let mut doc: toml_edit::DocumentMut = text
            .parse()
            .with_context(|| format!("{}: not TOML", file.display()))?;
        let mut k: Vec<f64> = scn.design.k().to_vec();
        k[..n - 1].copy_from_slice(&g);
        let mut arr = toml_edit::Array::new();
        for v in k {
            arr.push(v);
        }
        doc["controller"]["k"] = toml_edit::value(arr);
        let new_text = doc.to_string();
        let check = scenario::load(&new_text, &dest.display().to_string())?;
        let mut o = check.options.clone();
        o.interrupt = Some(interrupt_flag());
        let run = watched(|| check.simulate_with(o))
            .map_err(|e| anyhow::anyhow!("--apply: the applied file cannot run: {e}"))?;
        let m = run.metrics();
        let verdict = json!({
            "file": dest.display().to_string(),
            "status": if run.completed() { "completed" } else { "stopped" },
            "stop_reason": run.stop.as_ref().map(|r| r.to_string()),
            "held": run.held(),
            "constraint_margin": m.constraint_margin.iter().map(|&v| output::num(v)).collect::<Vec<_>>(),
            "virtual_control_margin": m.virtual_control_margin.iter().map(|&v| output::num(v)).collect::<Vec<_>>(),
        });
        json["applied"] = verdict;
        if !run.held() {
            let why = run
                .stop
                .as_ref()
                .map_or("a margin is not positive".to_string(), |r| r.to_string());
            json["verified_by_simulation"] = json!(false);
            let path = out.join("feasibility.json");
            report::write_atomic(
                &path,
                (serde_json::to_string_pretty(&json)? + "\n").as_bytes(),
            )?;
            bail!(
                "--apply: the gains {g:?} fail in a simulation of the applied file ({why}); {} not written (see {})",
                dest.display(),
                path.display()
            );
        }
        json["verified_by_simulation"] = json!(true);
        applied = Some((dest.to_path_buf(), new_text));
    }
    let path = out.join("feasibility.json");
    report::write_atomic(
        &path,
        (serde_json::to_string_pretty(&json)? + "\n").as_bytes(),
    )?;
    say!("wrote {}", path.display());
    if let Some((dest, new_text)) = applied {
        report::write_atomic(&dest, new_text.as_bytes())?;
        say!(
            "wrote {} with controller.k replaced; verified by a simulation of that file over {} s (completed, funnel and constraints held)",
            dest.display(),
            scn.options.t_end
        );
    }
    Ok(if gains.is_some() { 0 } else { EXIT_BAD })
}
