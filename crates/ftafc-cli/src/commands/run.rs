//! `ftafc run`: one scenario, its outputs, figures and (with `--report`) its report.

use crate::commands::check::check_line;
use crate::figures::{self, Kind, RunData};
use crate::{EXIT_STOPPED, default_out, files, html, interrupt_flag, read, watched};
use anyhow::{Result, bail};
use ftafc::Trajectory;
use ftafc::actuation::{Actuation, ActuationLimits, ActuationVerdict};
use ftafc::output;
use ftafc::scenario::{self, Scenario};
use ftafc::summary::Summary;
use std::path::{Path, PathBuf};

/// The files `ftafc run` writes into its folder (none may be the scenario file itself).
pub(crate) const RUN_OUTPUTS: &[&str] = &[
    "trajectory.csv",
    "summary.json",
    "conditioning.csv",
    "scenario.toml",
    "check.json",
    "report.html",
];

/// `ftafc run FILE [--out DIR] [--force] [--report]`.
pub fn run(
    file: &Path,
    out: Option<PathBuf>,
    force: bool,
    with_report: bool,
    figs: &figures::FigureArgs,
) -> Result<u8> {
    let text = read(file)?;
    let checked = checked_text(file, &text, force)?;
    let scn = checked.scenario();
    let look = figs.resolve(&scn.figures);
    let out = default_out(file, out);
    let _lock = files::prepare_out(&out, Some(file), RUN_OUTPUTS)?;
    let beyond = scn.options.implementation.as_ref().and_then(|imp| {
        let bound = scn.sample_period_estimate()?;
        (imp.sample_time > bound).then_some((imp.sample_time, bound))
    });
    if let Some((ts, bound)) = beyond {
        say!(
            "WARNING: implementation.sample_time = {ts} s is beyond the estimated largest period 2 / max|eig(J)| = {bound:.3e} s (ftafc check); the funnel or the constraints may be lost"
        );
    }
    let (traj, _, data, verdict) = run_to(
        &checked,
        with_report,
        &out,
        &|k| Some(k.stem().to_string()),
        look,
    )?;
    print_run(scn, &traj, verdict.as_ref(), &out);
    if let Some((ts, bound)) = beyond
        && traj.completed()
    {
        // The run contradicts the warning: say so, and what the estimate is.
        say!(
            "  the run held at Ts = {ts} s, {:.1e} times the estimate: 2 / max|eig(J)| is taken on the ideal manifold without the actuator's limits and is a first bound only (`ftafc implementable` measures the largest period that holds)",
            ts / bound
        );
    }
    if with_report {
        let page = html::report(&[html::Run::read(&out, data)?], None)?;
        files::write_atomic(&out.join("report.html"), page.as_bytes())?;
        say!("  wrote {}", out.join("report.html").display());
    }
    Ok(if traj.completed() { 0 } else { EXIT_STOPPED })
}

/// The checked scenario of `file` (text `text`), refused unless `ftafc check` passes on it or
/// `force` is set (the failed checks printed either way).
fn checked_text(file: &Path, text: &str, force: bool) -> Result<scenario::Checked> {
    let name = file.display().to_string();
    let checked = scenario::Checked::new(scenario::parse(text, &name)?)?;
    for c in checked.failed() {
        eprintln!("{}", check_line(&name, text, c));
    }
    if checked.runnable(force).is_err() {
        bail!("{name}: `ftafc check` fails (above); pass --force to go on anyway");
    }
    if !checked.failed().is_empty() {
        eprintln!("--force: going on although `ftafc check` fails");
    }
    Ok(checked)
}

/// The scenario of [`checked_text`] of a file.
pub(crate) fn checked(file: &Path, force: bool) -> Result<Scenario> {
    Ok(checked_text(file, &read(file)?, force)?.into_scenario())
}

/// Samples beyond which a sampled run says up front that it is long (about a minute here).
const LONG_RUN_SAMPLES: f64 = 1e8;

/// The interrupt flag, and a bar of the simulated time with the time left (drawn only on a
/// terminal, a few times a second).
struct Progress<'a> {
    flag: &'a std::sync::atomic::AtomicBool,
    bar: indicatif::ProgressBar,
}

impl ftafc::Observer for Progress<'_> {
    fn should_stop(&self) -> bool {
        self.flag.load(std::sync::atomic::Ordering::Relaxed)
    }
    fn progress(&self, t: f64, t_end: f64) {
        if t_end > 0.0 {
            self.bar
                .set_position((1000.0 * (t / t_end).clamp(0.0, 1.0)) as u64);
        }
    }
}

fn progress_bar() -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::with_draw_target(
        Some(1000),
        indicatif::ProgressDrawTarget::stderr_with_hz(4),
    );
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {percent}% of the simulated time, {elapsed} so far, about {eta} left",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

/// Runs a checked scenario and writes its outputs into `out`: `trajectory.csv`,
/// `summary.json`, `conditioning.csv`, `scenario.toml` (the scenario's text, for `ftafc
/// report`), `check.json` (every line of `ftafc check` with `all_checks`, for the report; the
/// gate's failed lines only otherwise) and the figures, each under the file stem `stem` gives
/// its kind (none for `None`). The figures are drawn from the written texts, exactly as `ftafc
/// plot` redraws them.
pub(crate) fn run_to(
    checked: &scenario::Checked,
    all_checks: bool,
    out: &Path,
    stem: &dyn Fn(Kind) -> Option<String>,
    (look, formats): (figures::Look, figures::Formats),
) -> Result<(Trajectory, Summary, RunData, Option<ActuationVerdict>)> {
    let (scn, text) = (checked.scenario(), checked.text());
    let flag = interrupt_flag();
    if let Some(imp) = &scn.options.implementation {
        let samples = scn.options.t_end / imp.sample_time;
        if samples > LONG_RUN_SAMPLES {
            eprintln!(
                "{}: {samples:.2e} samples (sample_time = {} s over t_end = {} s): a long run; its progress and time left are shown on a terminal, and Ctrl-C stops it and keeps what was computed",
                scn.name, imp.sample_time, scn.options.t_end
            );
        }
    }
    let progress = Progress {
        flag: &flag,
        bar: progress_bar(),
    };
    let start = std::time::Instant::now();
    let traj = watched(|| scn.simulate_observed(scn.options.clone(), &progress))
        .map_err(|e| anyhow::anyhow!("{}: {e}", scn.name))?;
    progress.bar.finish_and_clear();
    let wall = start.elapsed().as_secs_f64();
    // The finished simulation is written first, so a signal in the phases after it (the
    // continuous reference, the conditioning pass, the figures) never loses it: the summary
    // is then completed with what those phases add.
    let csv = output::csv(&traj);
    files::write_atomic(&out.join("trajectory.csv"), csv.as_bytes())?;
    files::write_atomic(&out.join("scenario.toml"), text.as_bytes())?;
    let checks = if all_checks {
        crate::commands::check::check_json(text, &checked.lines(), true)?
    } else {
        crate::commands::check::check_json(text, checked.failed(), false)?
    };
    files::write_atomic(&out.join("check.json"), checks.as_bytes())?;
    let first = Summary::of(scn, &traj, wall);
    files::write_atomic(&out.join("summary.json"), first.to_json().as_bytes())?;
    // A sampled run's actuation is judged against the same design in continuous time.
    let limits = ActuationLimits::default();
    let verdict = watched(|| scn.actuation(&traj, &limits, Some(&*flag)));
    let points = output::conditioning_points(scn, &traj);
    let cond = output::conditioning_csv(&points);
    let summary = first
        .with_conditioning(&points, scn.design.performance().t0())
        .with_actuation(verdict.as_ref(), &limits);
    files::write_atomic(&out.join("summary.json"), summary.to_json().as_bytes())?;
    files::write_atomic(&out.join("conditioning.csv"), cond.as_bytes())?;
    let data = RunData::new(&csv, &summary, Some(&cond), &out.display().to_string())?;
    figures::write_all(
        &figures::figures(&data, look),
        &files::subdir(out, "figures")?,
        formats,
        stem,
    )?;
    Ok((traj, summary, data, verdict))
}

pub(crate) fn print_run(
    scn: &Scenario,
    traj: &Trajectory,
    verdict: Option<&ActuationVerdict>,
    out: &Path,
) {
    let m = traj.metrics();
    match &traj.stop {
        None => say!("{}: completed t = {} s", scn.name, traj.options.t_end),
        Some(r) => say!("{}: STOPPED: {r}", scn.name),
    }
    say!(
        "  funnel held: {}, settled within mu_t0 = {} after T0 = {} s: {}",
        match (&traj.stop, m.funnel_held) {
            // A stopped run held its funnel only as far as it went.
            (Some(r), true) => format!("yes, until the stop at t = {}", ftafc::value::Num(r.t())),
            _ => yes(m.funnel_held).to_string(),
        },
        m.mu_t0,
        ftafc::value::fixed(m.t0, 3),
        m.max_abs_z1_after_t0
            .map_or("not reached (the run ended before T0)".into(), |v| {
                format!("{} (max |z1| = {v:.3e})", yes(m.settled))
            })
    );
    let margins: Vec<String> = m
        .constraint_margin
        .iter()
        .enumerate()
        .map(|(i, v)| format!("{}: {v:.4}", ftafc::output::Signal::X.column(i + 1)))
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
                    "  command clipped: saturation in {:.2} % of samples, slew limit in {:.2} %; max |u_cmd| = {:.4e}",
                    100.0 * st.saturated_fraction(),
                    100.0 * st.rate_limited_fraction(),
                    m.max_abs_u_cmd
                );
            }
            if let Some(v) = verdict {
                print_actuation(v, &m, traj.stop.as_ref().map(|_| st.samples));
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

/// The actuation line of a sampled run, and a WARNING where the verdict is not `ok`. For a run
/// that stopped (`stopped`: its number of controller samples), the line says that the verdict
/// covers only the samples before the stop: an `ok` over one sample is no verdict on the design.
pub(crate) fn print_actuation(v: &ActuationVerdict, m: &ftafc::Metrics, stopped: Option<usize>) {
    let tv = m
        .u_total_variation
        .map_or("n/a (the run ended before T0)".into(), |v| {
            format!("{v:.4e} per s")
        });
    let ratio = match (v.chattering_ratio, v.reference_variation) {
        (Some(r), _) => format!("{r:.3}x the continuous design's"),
        (None, None) => {
            "chattering not assessed (the same design in continuous time did not complete past T0)"
                .into()
        }
        (None, Some(_)) => "chattering not assessed (this run ended before T0)".into(),
    };
    let scope = stopped.map_or(String::new(), |k| {
        format!(
            " (over the {k} sample{} before the stop only)",
            if k == 1 { "" } else { "s" }
        )
    });
    say!(
        "  actuation{scope}: {}: command clipped in {:.2} % of samples; total variation of u after T0 {tv}, {ratio}",
        v.verdict.name(),
        100.0 * v.clipped_fraction
    );
    let l = ActuationLimits::default();
    match v.verdict {
        Actuation::Ok => {}
        Actuation::Relay => say!(
            "  WARNING: actuation is a relay: the actuator clipped the command in {:.1} % of the samples (above {:.0} %); what held rested on the actuator's limits, not on this controller",
            100.0 * v.clipped_fraction,
            100.0 * l.relay
        ),
        Actuation::Saturated => say!(
            "  WARNING: actuation saturated: the actuator clipped the command in {:.1} % of the samples (above {:.0} %)",
            100.0 * v.clipped_fraction,
            100.0 * l.max_saturation
        ),
        Actuation::Chattering => say!(
            "  WARNING: actuation chatters: u varies {:.1}x as much per second after T0 as the same design in continuous time (above {}x)",
            v.chattering_ratio.unwrap_or(f64::NAN),
            l.max_chattering
        ),
    }
}

fn yes(b: bool) -> &'static str {
    if b { "yes" } else { "NO" }
}
