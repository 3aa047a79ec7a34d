//! The checks that evaluate the design along its reference: the precision of `u` where it is
//! computed from rounded states ([`precision_lines`]), Assumption 1 and the reference bounds
//! ([`assumption_checks`]) and the conditioning of the closed loop ([`conditioning_checks`]).

use super::rules::*;
use super::*;

/// Whether the run computes `u` from `x` (a sampled run, `coordinates = "state"`) rather than
/// in error coordinates: what limits how finely it resolves `u` ([`Precision::run_share`]).
///
/// [`Precision::run_share`]: crate::analysis::conditioning::Precision::run_share
fn computes_u_from_x(s: &Scenario) -> bool {
    s.options.implementation.is_some()
        || s.options.coordinates == crate::sim::closed_loop::Coordinates::State
}

/// The two verdicts on the precision of `u` (docs/method.md §5a, §5b), from [`Precision`]:
/// - `conditioning`: whether the run can resolve `u` after `T0` (to 1 % of its range, the run's
///   own test). In error coordinates (the default) that is the floor the loop's `z_i` cannot go
///   below; in plant coordinates, and in a sampled run, whose board computes `u` from the
///   measured `x`, it is what one ulp of `x` does to `u`. A fail here is a continuous run whose
///   `u` would not be resolved, so `run` refuses it unless forced. A sampled run is only warned
///   about: it computes `u` in f64 as the board does, so the rounding it shows is the board's.
/// - `board_precision`: whether a board that computes `u` from measured `x` can, in `f64` and
///   in `f32`, and what measurement noise of the file's `noise_std` does to `u`. For a
///   continuous design it is information (a warning at most): the simulation does not compute
///   `u` that way.
///
/// `fix` is appended to a failing `conditioning` message.
///
/// [`Precision`]: crate::analysis::conditioning::Precision
pub fn precision_lines(
    s: &Scenario,
    pr: &crate::analysis::conditioning::Precision,
    fix: &str,
) -> Vec<CheckLine> {
    use crate::analysis::conditioning::Precision;
    let line = |status, rule, key: &str, message: String| CheckLine {
        status,
        rule,
        key: key.into(),
        location: None,
        message,
    };
    let share = |v: f64| v / pr.u_range;
    let span = if pr.after_t0 {
        "on the ideal manifold after T0"
    } else {
        "on the ideal manifold (the horizon ends before T0)"
    };
    let range = format!("the range {:.3e} of the feed-forward u {span}", pr.u_range);
    let board = |ulp: f64, kind: &str| {
        format!(
            "in {kind} one ulp of the measured x moves u by {ulp:.1e} ({:.1e} of {range})",
            share(ulp)
        )
    };
    let sampled = s.options.implementation.as_ref();
    let mut out = Vec::new();
    // What the run itself computes u from, and how finely.
    let from_x = computes_u_from_x(s);
    let what = if from_x {
        let how = if sampled.is_some() {
            "the sampled run computes u from the measured x"
        } else {
            "simulation.coordinates = \"state\" computes u from x"
        };
        format!("{how}: {}", board(pr.ulp_f64, "f64"))
    } else {
        format!(
            "in error coordinates the rounding floor of the z_i moves u by {:.1e} ({:.1e} of {range})",
            pr.error_floor,
            pr.simulation_share()
        )
    };
    let value = pr.run_share(from_x);
    let tenth = 0.1 * Precision::RESOLVED;
    out.push(match Precision::resolves(value) {
        Some(true) => line(Status::Pass, "conditioning", "performance.mu_t0", format!("{what}: the run can resolve u")),
        // A sampled run computes u from the measured x in f64 exactly as the board does: the
        // rounding is the board's own, which the run shows, not an error of the simulation.
        _ if sampled.is_some() => line(Status::Warn, "conditioning", "performance.mu_t0", format!(
            "{what}: above {tenth} of the range, an f64 board's u carries rounding of that size, and the sampled run, which computes u as the board does, shows it{fix}"
        )),
        None => line(Status::Warn, "conditioning", "performance.mu_t0", format!(
            "{what}: between {tenth} and {} of the range, close to the limit; the run's own estimate of u's error says whether it is resolved{fix}",
            Precision::RESOLVED
        )),
        Some(false) => line(Status::Fail, "conditioning", "performance.mu_t0", format!(
            "{what}: more than {} of the range, so the run cannot resolve u{fix}",
            Precision::RESOLVED
        )),
    });
    // The board's view, in f64 and f32, and the noise.
    let kind = |ulp: f64, name: &str| match Precision::resolves(share(ulp)) {
        Some(true) => format!("{name} resolves u"),
        None => format!("{name} is close to the limit"),
        Some(false) => format!("{name} cannot resolve u"),
    };
    let mut verdict = format!(
        "a board computing u from measured x: {}, {}",
        kind(pr.ulp_f64, "f64"),
        kind(pr.ulp_f32, "f32")
    );
    let mut msg = format!("{}; {}", board(pr.ulp_f64, "f64"), board(pr.ulp_f32, "f32"));
    let mut noisy = false;
    if let Some(sigma) = sampled.and_then(|i| i.noise_std.as_ref()) {
        let worst = sigma.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let du = pr.max_du_dx * worst;
        msg.push_str(&format!(
            "; measurement noise of noise_std up to {worst:e} moves u by up to |du/dx| sigma = {du:.1e} ({:.1e} of the range)",
            share(du)
        ));
        if share(du) > 1.0 {
            noisy = true;
            verdict.push_str(
                "; the noise alone moves u by more than its range: expect a saturated or chattering command",
            );
        }
    }
    let f64_ok = Precision::resolves(share(pr.ulp_f64)) == Some(true);
    out.push(line(
        if f64_ok && !noisy {
            Status::Pass
        } else {
            Status::Warn
        },
        "board_precision",
        "performance.mu_t0",
        format!("{msg}: {verdict}"),
    ));
    out
}

/// Points of the ideal manifold at which the gate of [`super::Checked`] tests the gains.
pub const FAILED_CHECK_POINTS: usize = 40;

/// Default relative margin of `ftafc feasibility`: the gains keep `sup |alpha_{i-1}|` at or
/// below `0.95 k_ci`.
pub const DEFAULT_FEASIBILITY_MARGIN: f64 = 0.05;

/// Default box for `u` in the assumption check when `check.u_range` is not given.
pub const DEFAULT_U_RANGE: [f64; 2] = [-100.0, 100.0];

/// Points sampled in the box by the assumption check (plus every corner).
pub const ASSUMPTION_SAMPLES: usize = 4096;

/// The assumption check of `ftafc check`: the range of every control gain `g_i` on the
/// constraint box (docs/method.md §1, Assumption 1), what it says about the control direction, and the
/// reference bounds `A_j`.
pub fn assumption_checks(p: &Parsed) -> Vec<CheckLine> {
    use crate::analysis::assumptions::{Sign, control_gains, reference_bounds};
    use Status::*;
    let n = p.n;
    let kc: Vec<f64> = p.k_c.iter().map(|l| l.value).collect();
    let mut out = Vec::new();
    if !kc.iter().all(|k| crate::value::is_positive(*k)) {
        return out;
    }
    let u_range = p.u_range.unwrap_or(DEFAULT_U_RANGE);
    let gains = control_gains(&p.plant, &kc, u_range, p.options.t_end, ASSUMPTION_SAMPLES);
    let rel = 1e-6;
    for g in &gains {
        let i = g.index;
        let what = if i < n {
            format!("g{i} = df{i}/dx{}", i + 1)
        } else {
            format!("g{i} = df{i}/du")
        };
        let box_u = if i == n {
            format!(", u in [{}, {}]", u_range[0], u_range[1])
        } else {
            String::new()
        };
        let range = if g.samples == 0 {
            format!(
                "{what} could not be evaluated at any of the points of |x_i| < k_ci{box_u} (not finite at all {} of them)",
                g.non_finite
            )
        } else {
            format!(
                "{what} in [{:.6e}, {:.6e}] over {} points of |x_i| < k_ci{box_u}",
                g.min, g.max, g.samples,
            )
        };
        let nf = if g.non_finite > 0 {
            format!("; not finite at {} points", g.non_finite)
        } else {
            String::new()
        };
        let sign = if g.samples == 0 {
            Sign::Either
        } else {
            g.sign(rel)
        };
        let rule = if i < n {
            "assumption_g"
        } else {
            "assumption_gn"
        };
        // A gain that is zero at every point: the plant does not depend on x_{i+1} (on u for
        // i = n) at all, so no controller acts through it.
        let vanishes = g.samples > 0 && g.non_finite == 0 && g.min == 0.0 && g.max == 0.0;
        let line = if vanishes {
            let var = if i < n {
                format!("x{}", i + 1)
            } else {
                "u".to_string()
            };
            p.line(
                Fail,
                rule,
                None,
                "plant",
                format!(
                    "g{i} = df{i}/d{var} is zero at every one of the {} points of the box: f{i} does not depend on {var}, so Assumption 1 (0 < g{i}0 < |g{i}|) fails and no control acts through it",
                    g.samples
                ),
            )
        } else if i < n {
            match sign {
                Sign::Positive => p.line(
                    if nf.is_empty() { Pass } else { Warn },
                    rule,
                    None,
                    "plant",
                    format!("{range}: positive{nf}"),
                ),
                Sign::NearZero => p.line(
                    Warn,
                    rule,
                    None,
                    "plant",
                    format!(
                        "{range}: comes within {rel:e} (relative) of zero at t = {}, x = {:?}{nf}",
                        g.min_abs_at.0, g.min_abs_at.1
                    ),
                ),
                Sign::Negative | Sign::Either => p.line(
                    Fail,
                    rule,
                    None,
                    "plant",
                    format!("{range}: Assumption 1 needs g{i} > 0 on the box{nf}"),
                ),
            }
        } else {
            let dir = p.direction;
            let observed = match sign {
                Sign::Positive => "positive (direction \"positive\")",
                Sign::Negative => "negative (direction \"negative\")",
                Sign::NearZero => "approaches 0 (or vanishes): control authority is lost there",
                Sign::Either => {
                    "of either sign (use direction \"unknown\", the Nussbaum controller)"
                }
            };
            let contradicts = match (sign, dir) {
                (_, Direction::Unknown) => false,
                (Sign::Positive, Direction::Positive) | (Sign::Negative, Direction::Negative) => {
                    false
                }
                (Sign::NearZero, Direction::Positive) => g.min < -g.tolerance(rel),
                (Sign::NearZero, Direction::Negative) => g.max > g.tolerance(rel),
                _ => true,
            };
            let near = if sign == Sign::NearZero {
                format!(
                    " (min |g{i}| = {:.3e} at t = {}, x = {:?}, u = {})",
                    g.min_abs, g.min_abs_at.0, g.min_abs_at.1, g.min_abs_at.2
                )
            } else {
                String::new()
            };
            let msg = format!(
                "{range}: {observed}{near}; the file says direction = \"{}\"{nf}",
                dir.name()
            );
            if contradicts {
                p.line(
                    Fail,
                    rule,
                    None,
                    "controller.direction",
                    format!("{msg}, which contradicts it"),
                )
            } else if sign == Sign::NearZero || !nf.is_empty() {
                p.line(Warn, rule, None, "controller.direction", msg)
            } else {
                p.line(Pass, rule, None, "controller.direction", msg)
            }
        };
        out.push(line);
    }
    let a = reference_bounds(&p.reference, p.options.t_end, n);
    let list: Vec<String> = a
        .iter()
        .enumerate()
        .map(|(j, v)| format!("A{j} = {}", fmt_short(*v)))
        .collect();
    out.push(p.line(
        Pass,
        "reference_bounds",
        None,
        "reference.y",
        format!("sup |y_d^(j)| over [0, t_end]: {}", list.join(", ")),
    ));
    // The plant where the run starts, with the controller's first input (a design that the
    // rules admit; otherwise their failure is the message).
    if let Ok(d) = p.design() {
        let x0: Vec<f64> = p.initial_state.iter().map(|l| l.value).collect();
        let theta: Vec<f64> = p.theta0.iter().map(|l| l.value).collect();
        let st = crate::controller::ControllerState::from_raw(
            &theta,
            p.zeta0.as_ref().map_or(0.0, |z| z.value),
        );
        let yd = p.reference.jets(0.0, n);
        // The input over the first period: the controller's u(0), or on a board what its
        // actuator passes at the first sample (slew limit, saturation, a one-sample delay's 0),
        // by the board's own code, at the unmeasured x(0).
        let first = d.check_initial(&x0, &yd[..n + 1], &st).ok().and_then(|o| {
            match &p.options.implementation {
                None => Some(o.u),
                Some(imp) => crate::board::Board::new(&d, &p.reference, imp, st)
                    .step_with(0.0, &x0, &yd[..n + 1])
                    .ok()
                    .map(|b| b.u),
            }
        });
        if let Some(u) = first {
            out.push(super::rules::plant_at_start(p, &x0, u));
        }
    }
    out
}

/// The conditioning lines of `ftafc check`: stiffness and `du/dx` along the
/// reference on the ideal manifold, their growth with `1/mu`, and a suggested `mu_t0`.
pub fn conditioning_checks(
    s: &Scenario,
) -> (Vec<CheckLine>, Vec<crate::analysis::conditioning::Point>) {
    use crate::analysis::conditioning::{
        Precision, SAMPLED_LIMIT, along_reference, growth_exponent, suggest_mu_t0, worst,
    };
    use Status::*;
    let line = |status, rule, message: String| CheckLine {
        status,
        rule,
        key: "performance.mu_t0".into(),
        location: None,
        message,
    };
    let mut out = Vec::new();
    let pts = match along_reference(
        &s.design,
        &s.plant,
        &s.reference,
        &s.state0,
        s.options.t_end,
    ) {
        Ok(p) => p,
        Err(crate::controller::FaultAt { t, fault: f }) => {
            out.push(line(
                Warn,
                "conditioning",
                format!("cannot evaluate the loop on the ideal manifold at t = {t}: {f}"),
            ));
            return (out, Vec::new());
        }
    };
    let (stiff, gain, rounding) = worst(&pts);
    let exp = growth_exponent(
        &s.design,
        &s.plant,
        &s.reference,
        &s.state0,
        s.options.t_end,
    )
    .map_or("n/a".to_string(), |e| {
        // A local slope: it steepens as the funnel closes (the fourth-order example: 28 from
        // mu_t0 = 1 to 0.5, 52 from 0.125 to 0.0625), so say where it was taken.
        let m = s.design.performance().mu_t0;
        format!(
            "{e:.2} (fitted over mu_t0 = {} down to {})",
            fmt_short(m),
            crate::value::Num(m / 32.0)
        )
    });
    let summary = format!(
        "on the ideal manifold: max |eig(J)| = {stiff:.3e} /s, max |du/dx| = {gain:.3e}, eps*|x|*|du/dx| = {rounding:.2e}; stiffness ~ mu^{exp} after T0"
    );
    // The stiffness along the manifold: information. Radau IIA is L-stable, so how fast the
    // modes are does not stop a continuous run; how finely u can be computed does (the
    // `conditioning` line), and on a board the period (`sample_period`).
    out.push(line(
        Pass,
        "stiffness",
        format!(
            "{summary}: the implicit integrator (Radau IIA by default, L-stable) follows modes this fast; whether the run resolves u is the `conditioning` line, what a board's period allows the `sample_period` line"
        ),
    ));
    // Whether the run resolves u, and whether a board could compute it (the same verdicts as
    // `run`'s gate, at every point of the walk).
    match crate::analysis::conditioning::precision(
        &s.design,
        &s.plant,
        &s.reference,
        &s.state0,
        s.options.t_end,
        usize::MAX,
    ) {
        Some(pr) => {
            let from_x = computes_u_from_x(s);
            // The smallest mu_t0 the run resolves u at, where this one may not (a bisection of
            // the same verdict).
            let fix = if Precision::resolves(pr.run_share(from_x)) == Some(true) {
                String::new()
            } else {
                suggest_mu_t0(
                    &s.design,
                    &s.plant,
                    &s.reference,
                    &s.state0,
                    s.options.t_end,
                    from_x,
                )
                .map_or("; no mu_t0 up to 1e3*mu0 resolves it".to_string(), |m| {
                    format!(
                        "; smallest mu_t0 at which u is resolved (bisection): {}",
                        fmt_short(m)
                    )
                })
            };
            out.extend(precision_lines(s, &pr, &fix));
        }
        None => out.push(line(
            Warn,
            "conditioning",
            "cannot evaluate u's precision on the ideal manifold".into(),
        )),
    }
    let bound = crate::analysis::conditioning::sample_period_bound(stiff);
    let at = pts
        .iter()
        .max_by(|a, b| a.stiffness.total_cmp(&b.stiffness))
        .map_or(0.0, |p| p.t);
    let estimate = format!(
        "largest sample period Ts < 2 / max|eig(J)| = {bound:.3e} s ({:.3e} Hz) on the ideal manifold (fastest mode {stiff:.3e} /s at t = {at:.3} s; a first bound: `ftafc implementable` finds it with sampled runs)",
        1.0 / bound
    );
    match &s.options.implementation {
        Some(imp) if imp.sample_time > bound => out.push(CheckLine {
            status: Warn,
            rule: "sample_period",
            key: "implementation.sample_time".into(),
            location: None,
            message: format!(
                "{estimate}: implementation.sample_time = {} s is beyond it, so the funnel or the constraints may be lost; the bound is taken on the ideal manifold without the actuator's limits and is often orders of magnitude below what holds (`ftafc implementable` measures the largest period)",
                imp.sample_time
            ),
        }),
        Some(imp) => out.push(CheckLine {
            status: Pass,
            rule: "sample_period",
            key: "implementation.sample_time".into(),
            location: None,
            message: format!("{estimate}: implementation.sample_time = {} s is within it", imp.sample_time),
        }),
        None if stiff > SAMPLED_LIMIT => out.push(line(
            Warn,
            "sample_period",
            format!("{estimate}: a controller sampled at 1 kHz cannot follow"),
        )),
        None => out.push(line(Pass, "sample_period", format!("{estimate}: a 1 kHz sampled controller can follow"))),
    }
    out.extend(first_period(s));
    (out, pts)
}

/// The `first_period` line of a sampled design: its run over the first period in which the
/// board's first command acts (`[0, Ts]`, `[0, 2 Ts]` with a one-sample delay), simulated as
/// `run` simulates it (the same seeded noise, the same actuator). The estimate of the
/// `sample_period` line says what may happen; this says what does, where it is decided
/// first: a command computed from a large initial error, held for a whole period, can drive
/// the plant out of its constraints before the board samples again.
fn first_period(s: &Scenario) -> Option<CheckLine> {
    use crate::sim::implementation::Delay;
    let imp = s.options.implementation.as_ref()?;
    let ts = imp.sample_time;
    let periods = if imp.delay == Delay::OneSample {
        2.0
    } else {
        1.0
    };
    let mut o = s.options.clone();
    o.t_end = (periods * ts).min(s.options.t_end);
    o.output_step = o.t_end;
    // Where the first command acts: over the first period, or (one sample late) the second.
    let over = if imp.delay == Delay::OneSample {
        format!(
            "applied one period late, over [Ts, 2 Ts] with Ts = {} s (u = 0 before)",
            crate::value::Num(ts)
        )
    } else {
        format!(
            "held over the first period [0, Ts], Ts = {} s",
            crate::value::Num(ts)
        )
    };
    let line = |status, message: String| CheckLine {
        status,
        rule: "first_period",
        key: "implementation.sample_time".into(),
        location: None,
        message,
    };
    let horizon = o.t_end;
    let t = match s.simulate_with(o) {
        Ok(t) => t,
        Err(e) => {
            return Some(line(
                Status::Warn,
                format!("the first period cannot be simulated: {e}"),
            ));
        }
    };
    let first = t.samples.first();
    // The row at t = 0 shows the command and, without a delay, the value the actuator holds.
    let command = first.map_or(String::new(), |r| {
        let applied = if imp.delay == Delay::None && r.u != r.u_cmd {
            format!(" (the actuator holds {:.4e})", r.u)
        } else {
            String::new()
        };
        format!(" u_0 = {:.4e}{applied}", r.u_cmd)
    });
    Some(match &t.stop {
        None => line(
            Status::Pass,
            format!(
                "the board's first command{command}, {over}, keeps the funnel and every constraint to t = {}",
                crate::value::Num(horizon)
            ),
        ),
        Some(r) => line(
            Status::Warn,
            format!(
                "the board's first command{command}, {over}, stops the run there: {r}; a shorter period, actuator limits (implementation.u_min/u_max) or a smaller initial error keep the first command from carrying the plant that far"
            ),
        ),
    })
}
