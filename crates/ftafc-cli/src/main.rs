//! `ftafc`: the command line of the ftafc library. It parses scenario files, runs the closed
//! loop, prints, writes files and draws; the mathematics lives in the library.

mod figures;
mod files;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use ftafc::scenario::{self, Scenario};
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

mod commands;
mod csv;
mod html;

use commands::*;

fn stdout_failed(e: std::io::Error) -> ! {
    eprintln!("error: cannot write to standard output: {e}");
    std::process::exit(i32::from(EXIT_BAD))
}

/// Exit code of a run stopped by a safety condition (outputs still written).
pub(crate) const EXIT_STOPPED: u8 = 3;
/// Exit code of bad input or a failed check.
pub(crate) const EXIT_BAD: u8 = 2;

#[derive(Parser)]
#[command(
    name = "ftafc",
    version,
    about = "Finite-time adaptive fuzzy tracking control of state-constrained pure-feedback systems",
    disable_help_subcommand = true
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the help of ftafc or of one of its commands (`ftafc help run`).
    Help {
        /// The command (and subcommand) whose help to print.
        command: Vec<String>,
    },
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
        #[command(flatten)]
        figures: figures::FigureArgs,
    },
    /// Redraw every figure of a past run from DIR/trajectory.csv and DIR/summary.json (no
    /// simulation).
    Plot {
        /// The run's output folder.
        dir: PathBuf,
        /// Where the figures go (default: DIR/figures).
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        figures: figures::FigureArgs,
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
        #[command(flatten)]
        figures: figures::FigureArgs,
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
        #[command(flatten)]
        figures: figures::FigureArgs,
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
        /// Nussbaum argument zeta (default: the scenario's zeta0); only for `direction = "unknown"`.
        #[arg(long, allow_hyphen_values = true)]
        zeta: Option<f64>,
    },
    /// Checks a design before it runs, one line each (pass / warn / fail): the rules of
    /// docs/method.md §7, Assumption 1 on the constraint box, the reference bounds and the
    /// conditioning of the closed loop (whether `u` can be resolved, the sample-period
    /// estimate). Exit code 2 when a line fails; `run` refuses such a design unless --force.
    Check {
        /// Scenario file (TOML).
        file: PathBuf,
    },
    /// Largest feasible gains K_1..K_{n-1} (paper Section IV, docs/method.md §8).
    Feasibility {
        /// Scenario file (TOML).
        file: PathBuf,
        /// `set`: semi-infinite program over Omega; `simulate`: closed-loop runs.
        #[arg(long, value_enum, default_value = "set")]
        mode: feasibility::Mode,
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
    /// Largest sample period at which the design holds (docs/method.md §5b), by bisection with sampled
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
        /// Largest share of samples the actuator may clip for actuation `ok` (the tune file's
        /// `saturated_fraction = { max = .. }`).
        #[arg(long, default_value_t = ftafc::actuation::DEFAULT_MAX_SATURATION)]
        max_saturation: f64,
        /// Largest total variation of u after T0, as a multiple of the continuous design's,
        /// for actuation `ok`.
        #[arg(long, default_value_t = ftafc::actuation::DEFAULT_MAX_CHATTERING)]
        max_chattering: f64,
    },
    /// The board's controller as C99 (one .c, one .h) or as an FMI 2.0 co-simulation unit,
    /// compiled and measured (code size, stack, instructions and time per step, f32 error):
    /// writes DIR/<prefix>.c and .h (or DIR/<prefix>.fmu), DIR/README.md and DIR/export.json.
    Export(export::Args),
    /// Search the design space for a controller that meets the tune file's [require] on every
    /// case (CMA-ES with restarts): writes DIR/tuned.toml, tune.csv, tune.json, figures/ and
    /// the best design's run in DIR/best/. Exit 0 when the best design holds on every case
    /// and every holdout case, 3 when it does not (or none was found), 2 on bad input.
    Tune {
        /// Tune file (TOML; see docs/tune.md).
        file: PathBuf,
        /// Output folder (default: out/<file stem>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Worker threads (default: every core; the result does not depend on it).
        #[arg(long)]
        jobs: Option<usize>,
        /// Continue the search recorded in DIR/journal.jsonl (the same candidates again).
        #[arg(long)]
        resume: bool,
        /// Fresh cases the best design is verified on (drawn with another seed).
        #[arg(long, default_value_t = 8)]
        holdout: usize,
        /// Bracket the best value of this varied key for which a design meeting [require]
        /// exists (writes DIR/frontier.csv).
        #[arg(long)]
        frontier: Option<String>,
        /// With --frontier: the largest value is best (default: the smallest; for
        /// implementation.sample_time the largest).
        #[arg(long)]
        largest: bool,
    },
}

fn main() -> ExitCode {
    // Like other command-line tools, end quietly when the reader of stdout goes away
    // (`ftafc check f.toml | head`) instead of panicking on a broken pipe.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    #[cfg(unix)]
    files::capture_umask();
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
        Command::Help { command } => {
            use clap::CommandFactory as _;
            let mut c = Cli::command();
            let mut target = &mut c;
            for name in &command {
                target = match target.find_subcommand_mut(name) {
                    Some(t) => t,
                    None => bail!("help: no command '{name}' (ftafc help lists them)"),
                };
            }
            let text = target.render_long_help().to_string();
            say!("{}", text.trim_end());
            Ok(0)
        }
        Command::Run {
            file,
            out,
            force,
            report,
            figures,
        } => run::run(&file, out, force, report, &figures),
        Command::Reproduce { out, figures } => reproduce::reproduce(&out, &figures),
        Command::Plot { dir, out, figures } => plot::plot(&dir, out.as_deref(), &figures),
        Command::Compare { dirs, out, figures } => compare::compare(&dirs, &out, &figures),
        Command::Report { dir } => report::write_report(&dir),
        Command::Eval {
            file,
            t,
            x,
            theta,
            zeta,
        } => eval::eval(&file, t, &x, theta, zeta),
        Command::Check { file } => check::check(&file),
        Command::Feasibility {
            file,
            mode,
            apply,
            out,
        } => feasibility::feasibility(&file, mode, apply.as_deref(), out),
        Command::Implementable {
            file,
            out,
            min,
            max,
            max_saturation,
            max_chattering,
        } => implementable::implementable(
            &file,
            out,
            min,
            max,
            ftafc::actuation::ActuationLimits {
                max_saturation,
                max_chattering,
                ..Default::default()
            },
        ),
        Command::Export(a) => export::export(a),
        Command::Tune {
            file,
            out,
            jobs,
            resume,
            holdout,
            frontier,
            largest,
        } => {
            let largest = largest || frontier.as_deref() == Some("implementation.sample_time");
            tune::run(
                tune::Args {
                    out: default_out(&file, out),
                    file,
                    jobs,
                    resume,
                    holdout,
                    frontier,
                    largest,
                },
                interrupt_flag(),
            )
        }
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

pub(crate) fn default_out(file: &Path, out: Option<PathBuf>) -> PathBuf {
    let stem = file
        .file_stem()
        .map_or("scenario".into(), |s| s.to_string_lossy().into_owned());
    out.unwrap_or_else(|| Path::new("out").join(stem))
}

/// Refuses an output folder that is one of the input folders (`compare A B --out A` would
/// overwrite A's files).
pub(crate) fn out_is_not_an_input(out: &Path, inputs: &[PathBuf]) -> Result<()> {
    let Ok(o) = std::fs::canonicalize(out) else {
        return Ok(());
    };
    for d in inputs {
        if std::fs::canonicalize(d).is_ok_and(|i| i == o) {
            bail!(
                "--out {}: is the input {}; choose another folder",
                out.display(),
                d.display()
            );
        }
    }
    Ok(())
}

/// Reads an input file: a regular file (after symlinks) of at most
/// [`ftafc::scenario::MAX_FILE_BYTES`], as UTF-8 text. A FIFO or a device (`/dev/zero`) is
/// refused before any byte is read.
pub(crate) fn read(file: &Path) -> Result<String> {
    let meta =
        std::fs::metadata(file).with_context(|| format!("cannot read {}", file.display()))?;
    if !meta.is_file() {
        bail!(
            "{}: not a regular file (a FIFO, a device or a folder)",
            file.display()
        );
    }
    if meta.len() > ftafc::scenario::MAX_FILE_BYTES {
        bail!(
            "{}: {} bytes, more than the {} an input file may have",
            file.display(),
            meta.len(),
            ftafc::scenario::MAX_FILE_BYTES
        );
    }
    use std::io::Read as _;
    let mut text = String::new();
    std::fs::File::open(file)
        .and_then(|f| {
            f.take(ftafc::scenario::MAX_FILE_BYTES + 1)
                .read_to_string(&mut text)
        })
        .with_context(|| format!("cannot read {}", file.display()))?;
    Ok(text)
}

/// Lower-case hexadecimal SHA-256 of a text (the hashes of `sweep.json`, `tune.json` and
/// `check.json`).
pub(crate) fn sha256_hex(text: &str) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(text.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The scenario of `file` for `eval` and `feasibility`, the tools that diagnose a design: a
/// file whose only failures are rules about the initial point is loaded (they decide where a
/// run starts, not what the controller is), and those failures are shown as notes on standard
/// error.
pub(crate) fn load_for_diagnosis(file: &Path) -> Result<(Scenario, String)> {
    let text = read(file)?;
    let (scn, initial) = scenario::load_for_diagnosis(&text, &file.display().to_string())?;
    for l in &initial {
        let at = l
            .location
            .map_or(String::new(), |(line, col)| format!(":{line}:{col}"));
        eprintln!(
            "note: {}{at}: {}: {} (a run would refuse this start; diagnosing anyway)",
            file.display(),
            l.rule,
            l.message
        );
    }
    Ok((scn, text))
}

/// Whether the current phase watches the interrupt flag (a simulation, which then stops and
/// writes what it computed). In any other phase SIGINT, SIGTERM or SIGHUP end the process at
/// once (exit 130): every output is written atomically, so nothing is left half-written.
static WATCHED: AtomicBool = AtomicBool::new(false);

/// Exit code of a process ended by a signal outside a simulation.
const EXIT_SIGNAL: i32 = 130;

pub(crate) fn interrupt_flag() -> Arc<AtomicBool> {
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
                files::remove_pending();
                eprintln!("interrupted");
                std::process::exit(EXIT_SIGNAL);
            }
        });
        f
    })
    .clone()
}

/// Runs `f` as a phase that watches the interrupt flag (a second signal still ends the process).
pub(crate) fn watched<T>(f: impl FnOnce() -> T) -> T {
    WATCHED.store(true, Ordering::SeqCst);
    let r = f();
    WATCHED.store(false, Ordering::SeqCst);
    r
}
