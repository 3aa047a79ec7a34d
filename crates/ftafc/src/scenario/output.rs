//! A run's outputs as text and JSON values, the one definition that the command line (which
//! writes them to files) and the Python package (which hands them to NumPy and dicts) share:
//! the text of `trajectory.csv` (its columns laid out by [`Layout`]), `summary.json` of `ftafc
//! run` ([`run_summary`], a [`Summary`]), `conditioning.csv`, `implementable.json`'s trials and
//! the answer of `ftafc eval`. Building a value is not I/O: nothing here reads or writes a file.

use crate::analysis::actuation::{ActuationLimits, ActuationVerdict};
use crate::controller::ControllerState;
use crate::scenario::Scenario;
use crate::scenario::summary::{ActuationSummary, Summary};
use crate::sim::closed_loop::Trajectory;
use serde_json::{Value, json};
use std::fmt::Write as _;

pub use crate::scenario::layout::{Layout, Signal};

/// The trajectory as a table: the [`Layout::header`] columns and the values row by row
/// (row-major, `header.len()` values per output row), exactly the numbers of `trajectory.csv`.
pub fn table(traj: &Trajectory) -> (Vec<String>, Vec<f64>) {
    let layout = Layout::of(traj);
    let header = layout.header();
    let mut v: Vec<f64> = Vec::with_capacity(header.len() * traj.samples.len());
    for s in &traj.samples {
        layout.row(s, &mut v);
    }
    debug_assert_eq!(v.len(), header.len() * traj.samples.len());
    (header, v)
}

/// The trajectory as CSV text, every number in its shortest round-trip form (full precision);
/// an exact zero is `0.0`, never `-0.0` (`alpha_i` and `u` on the reference at rest).
pub fn csv(traj: &Trajectory) -> String {
    let (header, values) = table(traj);
    let mut out = header.join(",");
    out.push('\n');
    for row in values.chunks(header.len()) {
        for (i, v) in row.iter().enumerate() {
            if i > 0 {
                out.push(',');
            }
            let _ = write!(out, "{:?}", v + 0.0);
        }
        out.push('\n');
    }
    out
}

/// What `implementable.json` keeps of one sampled run.
pub fn trial(t: &Trajectory) -> Value {
    let stop = t.stop.as_ref().map_or(
        Value::Null,
        |r| json!({ "kind": r.kind(), "t": num(r.t()), "message": r.to_string() }),
    );
    json!({
        "status": if t.completed() { "completed" } else { "stopped" },
        "stop_reason": stop,
        "t_stop": t.stop.as_ref().map_or(Value::Null, |r| num(r.t())),
        "funnel_held": t.metrics().funnel_held,
        "controller_samples": t.sampled.map(|s| s.samples),
        "saturated_fraction": t.sampled.map_or(Value::Null, |s| num(s.saturated_fraction())),
        "rate_limited_fraction": t.sampled.map_or(Value::Null, |s| num(s.rate_limited_fraction())),
        "max_abs_u": num(t.metrics().max_abs_u),
        "max_abs_u_cmd": num(t.metrics().max_abs_u_cmd),
        "u_total_variation": t.metrics().u_total_variation.map_or(Value::Null, num),
        "iae_after_T0": t.metrics().iae_after_t0.map_or(Value::Null, num),
    })
}

/// JSON numbers must be finite; anything else becomes null. An exact zero is `0.0`, never
/// `-0.0`.
pub fn num(v: f64) -> Value {
    if v.is_finite() {
        json!(v + 0.0)
    } else {
        Value::Null
    }
}

/// A name as it may be shown on a terminal or in a figure: control characters escaped.
pub fn printable(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_control() {
                c.escape_unicode().to_string()
            } else {
                c.to_string()
            }
        })
        .collect()
}

/// The conditioning of the closed loop at (at most) 400 rows of a run (docs/method.md §5a diagnostics).
pub fn conditioning_points(
    s: &Scenario,
    traj: &Trajectory,
) -> Vec<crate::analysis::conditioning::Point> {
    crate::analysis::conditioning::along_trajectory(traj, &s.plant, &s.reference, 400)
}

/// `conditioning.csv`: `t, max_abs_eig, max_abs_du_dx, rounding` at the conditioning points
/// (the stiffness figure is drawn from it).
pub fn conditioning_csv(points: &[crate::analysis::conditioning::Point]) -> String {
    let mut out = String::from("t,max_abs_eig,max_abs_du_dx,rounding\n");
    for p in points {
        let _ = writeln!(
            out,
            "{:?},{:?},{:?},{:?}",
            p.t, p.stiffness, p.max_du_dx, p.rounding
        );
    }
    out
}

/// `summary.json` of `ftafc run`: [`Summary::of`] with the conditioning along the run and the
/// actuation verdict (`verdict` from [`Scenario::actuation`], none in continuous time).
pub fn run_summary(
    s: &Scenario,
    traj: &Trajectory,
    wall: f64,
    verdict: Option<&ActuationVerdict>,
) -> Summary {
    Summary::of(s, traj, wall)
        .with_conditioning(&conditioning_points(s, traj), s.design.performance().t0())
        .with_actuation(verdict, &ActuationLimits::default())
}

/// The `[implementation]` settings as JSON (`null` in continuous time).
pub fn implementation(i: Option<&crate::sim::implementation::Implementation>) -> Value {
    json!(i)
}

/// The actuation keys of `summary.json` as a JSON map ([`ActuationSummary`]).
pub fn actuation(
    v: Option<&ActuationVerdict>,
    limits: &ActuationLimits,
) -> serde_json::Map<String, Value> {
    match json!(ActuationSummary::of(v, limits)) {
        Value::Object(m) => m,
        _ => unreachable!("a struct serialises as a map"),
    }
}

/// Why [`evaluation`] gave no answer.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum EvaluationError {
    /// An argument (`t`, `x`, `theta`, `zeta`) has the wrong length or value. Each front end
    /// names the argument its own way (`--theta`, `theta=`).
    #[error("{argument}: {problem}")]
    Input {
        /// The argument, as the library names it.
        argument: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// The controller is not defined at the point (docs/method.md §5 admissibility).
    #[error("the controller cannot be evaluated at t = {t}: {fault}")]
    Fault {
        /// The time asked for.
        t: f64,
        /// The check that failed.
        fault: crate::controller::Fault,
    },
}

/// The controller of a scenario at one point, as `ftafc eval` prints it: `u`, the virtual
/// controls `alpha_i`, the errors `z_i`, `e = z_1 / mu`, `mu` and its derivatives, the
/// reference's derivatives, `thetahat'` and `zeta'` (docs/method.md §4, §6). `theta` and `zeta` default
/// to the scenario's `controller.theta0` and `zeta0`.
pub fn evaluation(
    s: &Scenario,
    t: f64,
    x: &[f64],
    theta: Option<&[f64]>,
    zeta: Option<f64>,
) -> Result<Value, EvaluationError> {
    let bad = |argument, problem: String| Err(EvaluationError::Input { argument, problem });
    let n = s.design.order();
    if x.len() != n {
        return bad("x", format!("has {} values, expected n = {n}", x.len()));
    }
    let theta = theta.unwrap_or(s.state0.theta());
    if theta.len() != n {
        return bad(
            "theta",
            format!("has {} values, expected n = {n}", theta.len()),
        );
    }
    if !t.is_finite() {
        return bad("t", format!("must be a finite number, got {t}"));
    }
    if let Some(v) = x.iter().find(|v| !v.is_finite()) {
        return bad("x", format!("must be finite numbers, got {v}"));
    }
    let direction = s.design.direction();
    if zeta.is_some() && direction != crate::controller::design::Direction::Unknown {
        return bad(
            "zeta",
            format!(
                "the design's control direction is known (controller.direction = \"{}\"): zeta, the Nussbaum gain's argument, is not a state of its controller",
                direction.name()
            ),
        );
    }
    let zeta = zeta.unwrap_or(s.state0.zeta);
    // Validated like controller.theta0 and zeta0 (docs/method.md §7: thetahat >= 0, finite).
    let st = ControllerState::new(theta, zeta).map_err(|e| {
        let argument = match e {
            crate::controller::design::DesignError::ZetaOutOfRange { .. } => "zeta",
            _ => "theta",
        };
        EvaluationError::Input {
            argument,
            problem: e.to_string(),
        }
    })?;
    let mut yd = vec![0.0; n + 1];
    crate::model::reference::Reference::derivatives(&s.reference, t, &mut yd);
    let o = s
        .design
        .evaluate(t, x, &yd, &st)
        .map_err(|fault| EvaluationError::Fault { t, fault })?;
    // `+ 0.0`: a value that is exactly zero prints as 0, not -0 (`u = -K z` at `z = 0`).
    let p = |v: f64| v + 0.0;
    let ps = |v: &[f64]| v.iter().map(|&v| v + 0.0).collect::<Vec<f64>>();
    Ok(json!({
        "t": p(t),
        "u": p(o.u),
        "alpha": ps(o.alpha()),
        "z": ps(o.z()),
        "e": p(o.e),
        "mu": p(o.mu()[0]),
        "mu_derivatives": ps(o.mu()),
        "yd_derivatives": ps(&yd),
        "theta_dot": ps(o.theta_dot()),
        "zeta_dot": p(o.zeta_dot),
    }))
}
