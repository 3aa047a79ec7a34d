//! A run's outputs as text and JSON values, the one definition that the command line (which
//! writes them to files) and the Python package (which hands them to NumPy and dicts) share:
//! the columns and text of `trajectory.csv`, `summary.json`, `implementable.json`'s trials and
//! the answer of `ftafc eval`. Building a value is not I/O: nothing here reads or writes a file.

use crate::analysis::actuation::{ActuationLimits, ActuationVerdict};
use crate::controller::ControllerState;
use crate::controller::design::Direction;
use crate::scenario::{PlantSource, Scenario};
use crate::sim::closed_loop::Trajectory;
use serde_json::{Value, json};
use std::fmt::Write as _;

/// Which optional columns a run's CSV has: `u_cmd` where the actuator can clip the command,
/// `xm1..xmn` where the measured state can differ from the true one (sampled runs).
#[derive(Clone, Copy, Debug, Default)]
pub struct Columns {
    pub u_cmd: bool,
    pub measured: bool,
}

impl Columns {
    pub fn of(traj: &Trajectory) -> Columns {
        traj.options
            .implementation
            .as_ref()
            .map_or(Columns::default(), |i| Columns {
                u_cmd: i.limits_input() || i.delay != crate::sim::implementation::Delay::None,
                measured: i.measures_inexactly(),
            })
    }
}

/// The CSV columns: `t, x1..xn, yd, z1, mu, e, alpha1..alpha{n-1}, z2..zn, u`, then `u_cmd`
/// and `xm1..xmn` where [`Columns`] says so, `theta1..thetan`, then `zeta, N` for the Nussbaum
/// controller.
pub fn csv_header(n: usize, nussbaum: bool, c: Columns) -> Vec<String> {
    let mut h = vec!["t".to_string()];
    h.extend((1..=n).map(|i| format!("x{i}")));
    h.extend(["yd", "z1", "mu", "e"].map(String::from));
    h.extend((1..n).map(|i| format!("alpha{i}")));
    h.extend((2..=n).map(|i| format!("z{i}")));
    h.push("u".into());
    if c.u_cmd {
        h.push("u_cmd".into());
    }
    if c.measured {
        h.extend((1..=n).map(|i| format!("xm{i}")));
    }
    h.extend((1..=n).map(|i| format!("theta{i}")));
    if nussbaum {
        h.push("zeta".into());
        h.push("N".into());
    }
    h
}

/// The trajectory as a table: the [`csv_header`] columns and the values row by row (row-major,
/// `header.len()` values per output row), exactly the numbers of `trajectory.csv`.
pub fn table(traj: &Trajectory) -> (Vec<String>, Vec<f64>) {
    let n = traj.n;
    let c = Columns::of(traj);
    let header = csv_header(n, traj.nussbaum, c);
    let mut v: Vec<f64> = Vec::with_capacity(header.len() * traj.samples.len());
    for s in &traj.samples {
        v.push(s.t);
        v.extend_from_slice(&s.x[..n]);
        v.extend([s.yd, s.z[0], s.mu, s.e]);
        v.extend_from_slice(&s.alpha[..n - 1]);
        v.extend_from_slice(&s.z[1..n]);
        v.push(s.u);
        if c.u_cmd {
            v.push(s.u_cmd);
        }
        if c.measured {
            v.extend_from_slice(&s.xm[..n]);
        }
        v.extend_from_slice(&s.theta[..n]);
        if traj.nussbaum {
            v.push(s.zeta);
            v.push(s.nussbaum);
        }
    }
    debug_assert_eq!(v.len(), header.len() * traj.samples.len());
    (header, v)
}

/// The trajectory as CSV text, every number in its shortest round-trip form (full precision).
pub fn csv(traj: &Trajectory) -> String {
    let (header, values) = table(traj);
    let mut out = header.join(",");
    out.push('\n');
    for row in values.chunks(header.len()) {
        for (i, v) in row.iter().enumerate() {
            if i > 0 {
                out.push(',');
            }
            let _ = write!(out, "{v:?}");
        }
        out.push('\n');
    }
    out
}

/// The `[implementation]` settings as JSON (`null` in continuous time).
pub fn implementation(i: Option<&crate::sim::implementation::Implementation>) -> Value {
    let Some(i) = i else { return Value::Null };
    json!({
        "sample_time": i.sample_time,
        "u_min": i.u_min,
        "u_max": i.u_max,
        "u_rate": i.u_rate,
        "noise_std": i.noise_std,
        "noise_seed": i.noise_seed,
        "delay": match i.delay {
            crate::sim::implementation::Delay::None => json!(0),
            crate::sim::implementation::Delay::OneSample => json!("one-sample"),
        },
        "quantization": i.quantization,
    })
}

/// The parameters a run used, as JSON (for `summary.json`).
pub fn parameters(s: &Scenario) -> Value {
    let d = &s.design;
    let p = d.performance();
    let plant = match &s.plant_source {
        PlantSource::Builtin(b) => json!({ "builtin": b }),
        PlantSource::External => json!({ "function": true }),
        PlantSource::Expressions { f, disturbance } => json!({
            "f": f,
            "disturbance": disturbance,
            "constants": s.constants.iter().map(|(k, v)| (k.clone(), json!(v))).collect::<serde_json::Map<_, _>>(),
        }),
    };
    let mut plant = plant;
    if let Value::Object(m) = &mut plant {
        m.insert("state_names".into(), json!(s.labels.state_names));
        m.insert("units".into(), json!(s.labels.units));
        m.insert("input_name".into(), json!(s.labels.input_name));
        m.insert("input_unit".into(), json!(s.labels.input_unit));
    }
    let fuzzy: Vec<Value> = (0..d.order())
        .map(|k| json!({ "centers": d.fuzzy().centers(k), "width": d.fuzzy().width(k) }))
        .collect();
    json!({
        "n": d.order(),
        "plant": plant,
        "initial_state": s.x0,
        "reference": { "y": s.reference_source },
        "constraints": { "k": d.k_c() },
        "performance": { "lambda": p.lambda, "mu0": p.mu0, "mu_t0": p.mu_t0, "tau": p.tau },
        "controller": {
            "direction": d.direction().name(),
            "k": d.k(), "a": d.a(), "beta": d.beta(), "sigma": d.sigma(),
            "theta0": s.state0.theta(),
            "zeta0": if d.direction() == Direction::Unknown { json!(s.state0.zeta) } else { Value::Null },
            "fuzzy": fuzzy,
        },
        "simulation": {
            "t_end": s.options.t_end, "output_step": s.options.output_step,
            "rtol": s.options.rtol, "atol": s.options.atol,
            "method": s.options.method.name(), "newton_tolerance": s.options.newton_tolerance,
            "max_steps": s.options.max_steps,
            "coordinates": s.options.coordinates.name(),
        },
        "implementation": implementation(s.options.implementation.as_ref()),
    })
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

/// JSON numbers must be finite; anything else becomes null.
pub fn num(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

/// The `stop_reason` of `summary.json`: `kind`, `t`, `index` and `message` of the stop, or
/// `null` for a run that completed.
pub fn stop_reason(traj: &Trajectory) -> Value {
    match &traj.stop {
        None => Value::Null,
        Some(r) => {
            json!({ "kind": r.kind(), "t": num(r.t()), "index": r.index(), "message": r.to_string() })
        }
    }
}

/// `summary.json`.
pub fn summary(
    s: &Scenario,
    traj: &Trajectory,
    wall: f64,
    extra: serde_json::Map<String, Value>,
) -> Value {
    let m = traj.metrics();
    let stop = stop_reason(traj);
    let mut v = json!({
        "scenario": s.name,
        "status": if traj.completed() { "completed" } else { "stopped" },
        "stop_reason": stop,
        "T0": num(m.t0),
        "mu_t0": num(m.mu_t0),
        "max_abs_z1_after_T0": m.max_abs_z1_after_t0.map_or(Value::Null, num),
        // Null when the run ended before T0: the claim was never put to the test.
        "settled": if m.max_abs_z1_after_t0.is_some() { json!(m.settled) } else { Value::Null },
        "funnel_held": m.funnel_held,
        "constraint_margin": m.constraint_margin.iter().map(|&v| num(v)).collect::<Vec<_>>(),
        "virtual_control_margin": m.virtual_control_margin.iter().map(|&v| num(v)).collect::<Vec<_>>(),
        "max_abs_u": num(m.max_abs_u),
        "max_abs_u_after_T0": m.max_abs_u_after_t0.map_or(Value::Null, num),
        "u_error_estimate": traj.u_error.map_or(Value::Null, |e| json!({
            "max": num(e.max),
            "max_after_T0": e.max_after_t0.map_or(Value::Null, num),
            "range_after_T0": e.range_after_t0.map_or(Value::Null, num),
            "relative_after_T0": e.relative_after_t0().map_or(Value::Null, num),
            "resolved": e.resolved(),
        })),
        "implementation": implementation(traj.options.implementation.as_ref()),
        "saturated_fraction": traj.sampled.map_or(Value::Null, |st| num(st.saturated_fraction())),
        "rate_limited_fraction": traj.sampled.map_or(Value::Null, |st| num(st.rate_limited_fraction())),
        "controller_samples": traj.sampled.map_or(Value::Null, |st| json!(st.samples)),
        "max_abs_u_cmd": num(m.max_abs_u_cmd),
        "u_total_variation": m.u_total_variation.map_or(Value::Null, num),
        "iae_after_T0": m.iae_after_t0.map_or(Value::Null, num),
        "samples": traj.samples.len(),
        "t_last": traj.samples.last().map_or(Value::Null, |x| num(x.t)),
        "steps": traj.stats.steps,
        "rhs_evaluations": traj.stats.rhs_evaluations,
        "jacobian_evaluations": traj.stats.jacobian_evaluations,
        "jvp_evaluations": traj.stats.jvp_evaluations,
        "linear_solver_setups": traj.stats.linear_solver_setups,
        "error_test_failures": traj.stats.error_test_failures,
        "newton_failures": traj.stats.newton_failures,
        "newton_iterations": traj.stats.newton_iterations,
        "t_stop": traj.stop.as_ref().map_or(Value::Null, |r| num(r.t())),
        "wall_time_s": wall,
        "ftafc_version": env!("CARGO_PKG_VERSION"),
        "parameters": parameters(s),
    });
    if let Value::Object(map) = &mut v {
        map.extend(extra);
    }
    v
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

/// What `summary.json` says of the conditioning along a run: the largest stiffness estimate and
/// `|du/dx|`, over the run and after `T0`.
pub fn conditioning_summary(
    points: &[crate::analysis::conditioning::Point],
    t0: f64,
) -> serde_json::Map<String, Value> {
    let worst = |after: bool| {
        points
            .iter()
            .filter(|p| !after || p.t >= t0)
            .fold((0.0f64, 0.0f64), |(a, b), p| {
                (a.max(p.stiffness), b.max(p.max_du_dx))
            })
    };
    let (stiff, gain) = worst(false);
    let (stiff_after, gain_after) = worst(true);
    let mut extra = serde_json::Map::new();
    extra.insert("max_stiffness".into(), num(stiff));
    extra.insert("max_abs_du_dx".into(), num(gain));
    extra.insert("max_stiffness_after_T0".into(), num(stiff_after));
    extra.insert("max_abs_du_dx_after_T0".into(), num(gain_after));
    extra.insert("conditioning_points".into(), json!(points.len()));
    extra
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

/// The conditioning keys of `summary.json` for a run ([`conditioning_summary`] of
/// [`conditioning_points`]).
pub fn conditioning(s: &Scenario, traj: &Trajectory) -> serde_json::Map<String, Value> {
    conditioning_summary(&conditioning_points(s, traj), s.design.performance().t0())
}

/// `summary.json` of `ftafc run`: [`summary`] with the [`conditioning`] keys and, for a
/// sampled run, the [`actuation`] keys (`verdict` from [`Scenario::actuation`]).
pub fn run_summary(
    s: &Scenario,
    traj: &Trajectory,
    wall: f64,
    verdict: Option<&ActuationVerdict>,
) -> Value {
    let mut extra = conditioning(s, traj);
    extra.extend(actuation(verdict, &ActuationLimits::default()));
    summary(s, traj, wall, extra)
}

/// The actuation keys of `summary.json`: `actuation` (the verdict's name, `null` in continuous
/// time) and `actuation_detail` (the figures it rests on and the thresholds applied).
pub fn actuation(
    v: Option<&ActuationVerdict>,
    limits: &ActuationLimits,
) -> serde_json::Map<String, Value> {
    let mut m = serde_json::Map::new();
    m.insert(
        "actuation".into(),
        v.map_or(Value::Null, |v| json!(v.verdict.name())),
    );
    m.insert(
        "actuation_detail".into(),
        v.map_or(Value::Null, |v| {
            json!({
                "clipped_fraction": num(v.clipped_fraction),
                "chattering_ratio": v.chattering_ratio.map_or(Value::Null, num),
                "chattering_assessed": v.chattering_ratio.is_some(),
                "reference_u_total_variation": v.reference_variation.map_or(Value::Null, num),
                "max_saturation": limits.max_saturation,
                "relay": limits.relay,
                "max_chattering": limits.max_chattering,
            })
        }),
    );
    m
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
    Ok(json!({
        "t": t,
        "u": o.u,
        "alpha": o.alpha(),
        "z": o.z(),
        "e": o.e,
        "mu": o.mu()[0],
        "mu_derivatives": o.mu(),
        "yd_derivatives": yd,
        "theta_dot": o.theta_dot(),
        "zeta_dot": o.zeta_dot,
    }))
}
