//! The checks of a parsed scenario: the rules of docs/method.md §7 ([`rules`]), Assumption 1 and the
//! reference bounds ([`assumption_checks`]), the conditioning of the design
//! ([`conditioning_checks`]), and all of them as `ftafc check` prints them ([`check`]).

use super::*;

/// Outcome of one check.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// The rule holds.
    Pass,
    /// A sufficient condition fails or a risk is noted; the run may still work.
    Warn,
    /// The rule is broken: the scenario is refused.
    Fail,
}

impl Status {
    /// `pass`, `warn`, `fail`.
    pub fn name(self) -> &'static str {
        match self {
            Status::Pass => "pass",
            Status::Warn => "warn",
            Status::Fail => "fail",
        }
    }
}

/// One line of `ftafc check`.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckLine {
    /// Pass, warn or fail.
    pub status: Status,
    /// Short rule name.
    pub rule: &'static str,
    /// Key path concerned (may be empty).
    pub key: String,
    /// 1-based line and column in the file, when the rule concerns one value.
    pub location: Option<(usize, usize)>,
    /// Explanation with the numbers.
    pub message: String,
}

impl Parsed {
    pub(super) fn line(
        &self,
        status: Status,
        rule: &'static str,
        at: Option<&Located<f64>>,
        key: &str,
        message: String,
    ) -> CheckLine {
        CheckLine {
            status,
            rule,
            key: at.map_or(key.to_string(), |l| l.key.clone()),
            location: at.map(|l| line_col(&self.text, l.span.start)),
            message,
        }
    }

    /// The first failed check as an error.
    pub(super) fn error_of(&self, c: &CheckLine) -> ScenarioError {
        let (line, column) = c.location.unwrap_or((1, 1));
        ScenarioError {
            file: self.file.clone(),
            key: c.key.clone(),
            line,
            column,
            message: c.message.clone(),
            expr_column: None,
        }
    }

    pub(super) fn design(&self) -> Option<Design> {
        let v = |x: &[Located<f64>]| x.iter().map(|l| l.value).collect::<Vec<f64>>();
        let mut b = Design::builder(self.n)
            .performance(
                self.lambda.value,
                self.mu0.value,
                self.mu_t0.value,
                self.tau.value,
            )
            .constraints(&v(&self.k_c))
            .gains(&v(&self.gains[0]))
            .a(&v(&self.gains[1]))
            .beta(&v(&self.gains[2]))
            .sigma(&v(&self.gains[3]))
            .direction(self.direction);
        b = match &self.fuzzy {
            FuzzyChoice::Uniform(p) => b.centers_per_state(*p),
            FuzzyChoice::Explicit(c, w) => b.fuzzy_explicit(c.clone(), w.clone()),
        };
        b.build().ok().map(|d| d.with_evaluator(self.evaluator))
    }
}

/// Phase two: the checks of docs/method.md §7, one line each, in a fixed order.
pub fn rules(p: &Parsed) -> Vec<CheckLine> {
    use Status::*;
    let mut out = Vec::new();
    let n = p.n;
    // lambda in (0, 1/n)
    let l = &p.lambda;
    let bound = 1.0 / n as f64;
    out.push(if l.value.is_finite() && l.value > 0.0 && l.value < bound {
        p.line(
            Pass,
            "lambda",
            Some(l),
            "",
            format!(
                "lambda = {} lies in (0, 1/n) = (0, {})",
                l.value,
                fmt_short(bound)
            ),
        )
    } else {
        p.line(
            Fail,
            "lambda",
            Some(l),
            "",
            format!(
                "lambda = {} must lie in (0, 1/n) = (0, {}) for n = {n}",
                l.value,
                fmt_short(bound)
            ),
        )
    });
    for (rule, v) in [("mu0", &p.mu0), ("mu_t0", &p.mu_t0), ("tau", &p.tau)] {
        out.push(if crate::value::is_positive(v.value) {
            p.line(Pass, rule, Some(v), "", format!("{rule} = {} > 0", v.value))
        } else {
            p.line(
                Fail,
                rule,
                Some(v),
                "",
                format!("{rule} = {} must be a positive finite number", v.value),
            )
        });
    }
    let positive_all = |rule: &'static str,
                        name: &str,
                        vals: &[Located<f64>],
                        out: &mut Vec<CheckLine>| {
        match vals
            .iter()
            .find_map(|l| crate::value::positive(l.value).err().map(|e| (l, e)))
        {
            Some((bad, e)) => out.push(p.line(Fail, rule, Some(bad), "", e.to_string())),
            None => out.push(p.line(
                Pass,
                rule,
                None,
                &vals[0].key.replace("[1]", ""),
                format!("every {name} > 0"),
            )),
        }
    };
    positive_all("k_c", "k_ci", &p.k_c, &mut out);
    positive_all("K", "K_i", &p.gains[0], &mut out);
    positive_all("a", "a_i", &p.gains[1], &mut out);
    positive_all("beta", "beta_i", &p.gains[2], &mut out);
    positive_all("sigma", "sigma_i", &p.gains[3], &mut out);
    match p
        .theta0
        .iter()
        .find(|l| !(l.value.is_finite() && l.value >= 0.0))
    {
        Some(bad) => out.push(p.line(
            Fail,
            "theta0",
            Some(bad),
            "",
            format!(
                "thetahat(0) must be a finite number >= 0, got {}",
                bad.value
            ),
        )),
        None => out.push(p.line(
            Pass,
            "theta0",
            None,
            "controller.theta0",
            "every thetahat_i(0) >= 0".into(),
        )),
    }
    if let Some(z) = &p.zeta0 {
        out.push(
            if z.value.is_finite() && z.value.abs() <= crate::law::nussbaum::max_abs_zeta() {
                p.line(
                    Pass,
                    "zeta0",
                    Some(z),
                    "",
                    format!("zeta0 = {} is finite", z.value),
                )
            } else {
                p.line(
                    Fail,
                    "zeta0",
                    Some(z),
                    "",
                    format!(
                        "zeta0 = {} must be finite with exp(zeta0^2) in f64",
                        z.value
                    ),
                )
            },
        );
    }
    // Initial state inside the constraints.
    let mut x_ok = true;
    for (i, (x, k)) in p.initial_state.iter().zip(&p.k_c).enumerate() {
        if !(x.value.is_finite() && x.value.abs() < k.value) {
            x_ok = false;
            out.push(p.line(
                Fail,
                "initial_state",
                Some(x),
                "",
                format!(
                    "|x{}(0)| = {} must be below k_c{} = {}",
                    i + 1,
                    x.value.abs(),
                    i + 1,
                    k.value
                ),
            ));
            break;
        }
    }
    if x_ok {
        out.push(p.line(
            Pass,
            "initial_state",
            None,
            "plant.initial_state",
            "every |x_i(0)| < k_ci".into(),
        ));
    }
    // Funnel at t = 0.
    let mut yd = [0.0; crate::scalar::MAX_ORDER + 1];
    p.reference.derivatives(0.0, &mut yd[..n + 1]);
    let mu_at0 = p.mu_t0.value + p.mu0.value;
    let z1 = p.initial_state[0].value - yd[0];
    let funnel_ok = z1.is_finite() && z1.abs() < mu_at0;
    out.push(if funnel_ok {
        p.line(
            Pass,
            "funnel",
            None,
            "plant.initial_state[1]",
            format!("|z1(0)| = {:.6} < mu(0) = {mu_at0}", z1.abs()),
        )
    } else {
        p.line(
            Fail,
            "funnel",
            Some(&p.initial_state[0]),
            "",
            format!(
                "|z1(0)| = |x1(0) - y_d(0)| = {} must be below mu(0) = mu0 + mu_t0 = {mu_at0}",
                z1.abs()
            ),
        )
    });
    // Virtual controls at t = 0 (needs a valid design).
    let any_fail = out.iter().any(|c| c.status == Fail);
    if let (false, Some(d)) = (any_fail, p.design()) {
        {
            let theta: Vec<f64> = p.theta0.iter().map(|l| l.value).collect();
            let x0: Vec<f64> = p.initial_state.iter().map(|l| l.value).collect();
            let st = ControllerState::from_raw(&theta, p.zeta0.as_ref().map_or(0.0, |z| z.value));
            match d.check_initial(&x0, &yd[..n + 1], &st) {
                Ok(o) => {
                    let worst = o
                        .alpha()
                        .iter()
                        .enumerate()
                        .map(|(i, a)| {
                            format!(
                                "|alpha{}(0)| = {:.6} < k_c{} = {}",
                                i + 1,
                                a.abs(),
                                i + 2,
                                d.k_c()[i + 1]
                            )
                        })
                        .collect::<Vec<_>>()
                        .join(", ");
                    out.push(p.line(Pass, "virtual_controls", None, "constraints.k", worst));
                    if d.direction() == Direction::Unknown
                        && let Some(z) = &p.zeta0
                    {
                        out.push(nussbaum_start(p, z, &o, d.performance().t0()));
                    }
                }
                Err(e) => {
                    let mut message = e.to_string();
                    let at = match &e {
                        crate::controller::design::DesignError::InitialVirtualControl {
                            index,
                            next,
                            ..
                        } => {
                            message.push_str(&on_the_reference(&d, &x0, &yd[..n + 1], &st, *index));
                            Some(&p.k_c[next - 1])
                        }
                        // The controller fails at the initial point: name that point.
                        _ => p.initial_state.first(),
                    };
                    out.push(p.line(Fail, "virtual_controls", at, "controller", message));
                }
            }
        }
    }
    // Paper's sufficient condition A0 + mu(0) < k_c1.
    let a = crate::analysis::assumptions::reference_bounds(&p.reference, p.options.t_end, 0);
    let kc1 = p.k_c[0].value;
    out.push(if a[0] + mu_at0 < kc1 {
        p.line(Pass, "sufficient_x1", None, "constraints.k[1]", format!("A0 + mu(0) = {:.6} < k_c1 = {kc1}", a[0] + mu_at0))
    } else {
        p.line(
            Warn,
            "sufficient_x1",
            Some(&p.k_c[0]),
            "",
            format!(
                "A0 + mu(0) = {} + {} = {} >= k_c1 = {kc1}: the paper's sufficient condition for |x1| < k_c1 fails (the run may still respect the constraint)",
                fmt_short(a[0]),
                fmt_short(mu_at0),
                fmt_short(a[0] + mu_at0)
            ),
        )
    });
    out
}

/// What starting on the reference (`x1(0) = y_d(0)`, so `z1(0) = 0`) does to `alpha_index(0)`,
/// as a clause for the message of a failed initial virtual control: most often the tracking
/// error's terms dominate `alpha_i` at the start, and this is the change that removes them.
fn on_the_reference(
    d: &crate::Design,
    x0: &[f64],
    yd: &[f64],
    st: &ControllerState,
    index: usize,
) -> String {
    if x0[0] == yd[0] {
        return String::new();
    }
    let mut x = x0.to_vec();
    x[0] = yd[0];
    let bound = d.k_c()[index];
    let value = match d.evaluate(0.0, &x, yd, st) {
        Ok(o) => o.alpha()[index - 1].abs(),
        Err(crate::Fault::VirtualControl {
            index: i, value, ..
        }) if i == index => value.abs(),
        // An earlier virtual control or the controller itself fails there: nothing to say.
        Err(_) => return String::new(),
    };
    if value < bound {
        format!(
            "; it comes from the tracking error z1(0) = {}: starting on the reference \
             (x1(0) = y_d(0) = {}) gives |alpha{index}(0)| = {}, inside k_c{} = {bound}",
            fmt_short(x0[0] - yd[0]),
            fmt_short(yd[0]),
            fmt_short(value),
            index + 1
        )
    } else {
        format!(
            "; starting on the reference (x1(0) = y_d(0) = {}) still gives |alpha{index}(0)| = \
             {}: the gains or the later states' initial values dominate it",
            fmt_short(yd[0]),
            fmt_short(value)
        )
    }
}

pub(super) fn fmt_short(v: f64) -> String {
    let s = format!("{v:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

/// The checks of `ftafc check` that can fail beyond the rules of [`load`]: Assumption 1 on the
/// constraint box, and whether the run can resolve `u` on the ideal manifold ([`precision_lines`],
/// the same criterion as [`conditioning_checks`], without its bisection for a better `mu_t0`,
/// at [`FAILED_CHECK_POINTS`] points). Empty when
/// nothing fails; `ftafc run` refuses a design with a failed line unless forced.
pub fn failed_checks(p: &Parsed, s: &Scenario) -> Vec<CheckLine> {
    let mut out: Vec<CheckLine> = assumption_checks(p)
        .into_iter()
        .filter(|c| c.status == Status::Fail)
        .collect();
    if let Some(pr) = crate::analysis::conditioning::precision(
        &s.design,
        &s.plant,
        &s.reference,
        &s.state0,
        s.options.t_end,
        FAILED_CHECK_POINTS,
    ) {
        out.extend(
            precision_lines(
                s,
                &pr,
                "; `ftafc check` bisects for the smallest mu_t0 that brings it back",
            )
            .into_iter()
            .filter(|l| l.status == Status::Fail),
        );
    }
    out
}

/// The two verdicts on the precision of `u` (docs/method.md §5a, §5b), from [`Precision`]:
/// - `conditioning`: whether the run can resolve `u` after `T0` (to 1 % of its range, the run's
///   own test). In error coordinates (the default) that is the floor the loop's `z_i` cannot go
///   below; in plant coordinates, and in a sampled run, whose board computes `u` from the
///   measured `x`, it is what one ulp of `x` does to `u`. A fail here is a run whose `u` would
///   not be resolved, so `run` refuses it unless forced.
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
    use crate::sim::closed_loop::Coordinates;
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
    let from_x = sampled.is_some() || s.options.coordinates == Coordinates::State;
    let (what, value) = if from_x {
        let how = if sampled.is_some() {
            "the sampled run computes u from the measured x"
        } else {
            "simulation.coordinates = \"state\" computes u from x"
        };
        (
            format!("{how}: {}", board(pr.ulp_f64, "f64")),
            share(pr.ulp_f64),
        )
    } else {
        (
            format!(
                "in error coordinates the rounding floor of the z_i moves u by {:.1e} ({:.1e} of {range})",
                pr.error_floor,
                pr.simulation_share()
            ),
            pr.simulation_share(),
        )
    };
    let tenth = 0.1 * Precision::RESOLVED;
    out.push(match Precision::resolves(value) {
        Some(true) => line(Status::Pass, "conditioning", "performance.mu_t0", format!("{what}: the run can resolve u")),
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

/// Points of the ideal manifold at which [`failed_checks`] tests the gains.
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
    out
}

/// The conditioning lines of `ftafc check`: stiffness and `du/dx` along the
/// reference on the ideal manifold, their growth with `1/mu`, and a suggested `mu_t0`.
pub fn conditioning_checks(
    s: &Scenario,
) -> (Vec<CheckLine>, Vec<crate::analysis::conditioning::Point>) {
    use crate::analysis::conditioning::{
        F64_LIMIT, SAMPLED_LIMIT, along_reference, growth_exponent, suggest_mu_t0, worst,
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
    .map_or("n/a".to_string(), |e| format!("{e:.2}"));
    let summary = format!(
        "on the ideal manifold: max |eig(J)| = {stiff:.3e} /s, max |du/dx| = {gain:.3e}, eps*|x|*|du/dx| = {rounding:.2e}; stiffness ~ mu^{exp} after T0"
    );
    let suggestion = || {
        suggest_mu_t0(
            &s.design,
            &s.plant,
            &s.reference,
            &s.state0,
            s.options.t_end,
            F64_LIMIT,
        )
        .map_or("no mu_t0 up to 1e3*mu0 brings it back".to_string(), |m| {
            format!(
                "smallest mu_t0 under the limit (bisection): {}",
                fmt_short(m)
            )
        })
    };
    let suggestion = suggestion();
    // The stiffness along the manifold: information, with the suggested mu_t0.
    out.push(if stiff > F64_LIMIT {
        line(
            Warn,
            "stiffness",
            format!(
                "{summary}: above {F64_LIMIT:e} /s an f64 integrator cannot follow; {suggestion}"
            ),
        )
    } else {
        line(
            Pass,
            "stiffness",
            format!("{summary}: below the f64 integrator limit {F64_LIMIT:e} /s; {suggestion}"),
        )
    });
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
            let fix = format!("; {suggestion}");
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
    (out, pts)
}

/// Every line of `ftafc check` for a scenario text, in order: the rules of docs/method.md §7, the
/// assumption checks, then (when no rule fails) the conditioning checks. A line without a
/// place of its own is placed at its key. `Err` when the text does not parse.
pub fn check(text: &str, file: &str) -> Result<Vec<CheckLine>, ScenarioError> {
    Ok(check_parsed(text, parse(text, file)?))
}

/// [`check`] of the scenario `parsed` read from `text` (a scenario with a plant of the caller's,
/// [`super::parse_with_plant`]).
pub fn check_parsed(text: &str, parsed: Parsed) -> Vec<CheckLine> {
    let mut lines = rules(&parsed);
    lines.extend(assumption_checks(&parsed));
    // The rules have run: build the scenario without running them again.
    if !lines.iter().any(|l| l.status == Status::Fail)
        && let Ok(scn) = build(parsed)
    {
        lines.extend(conditioning_checks(&scn).0);
    }
    for l in &mut lines {
        place(text, l);
    }
    lines
}

/// How fast the Nussbaum argument leaves `zeta0`: at the initial rate `zeta'(0)`, the time to
/// the overflow of `exp(zeta^2)`; a warning when that is under 1 % of `T0` (the gain then swings
/// through `exp(zeta^2)` within the first milliseconds and the run stops).
fn nussbaum_start(
    p: &Parsed,
    z: &Located<f64>,
    o: &crate::controller::ControllerOutput,
    t0: f64,
) -> CheckLine {
    let limit = crate::law::nussbaum::max_abs_zeta();
    let rate = o.zeta_dot;
    let reach = if rate == 0.0 {
        f64::INFINITY
    } else {
        (limit - z.value.abs()).max(0.0) / rate.abs()
    };
    let msg = format!(
        "zeta(0) = {}, zeta'(0) = {rate:.4e}, N(zeta0) = {:.4e}, u(0) = {:.4e}: at that rate |zeta| reaches the overflow limit {limit:.3} of exp(zeta^2) in {reach:.3e} s",
        z.value, o.nussbaum, o.u
    );
    if reach < 0.01 * t0 {
        p.line(
            Status::Warn,
            "nussbaum_start",
            Some(z),
            "controller.zeta0",
            format!("{msg} (under 1 % of T0 = {t0:.3} s): the first evaluation drives the Nussbaum gain to blow up; reduce the initial error or the gains, or choose zeta0 where N(zeta0) has the right sign for the plant"),
        )
    } else {
        p.line(
            Status::Pass,
            "nussbaum_start",
            Some(z),
            "controller.zeta0",
            msg,
        )
    }
}
