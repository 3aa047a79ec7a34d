//! The checks of a parsed scenario: the rules of docs/method.md §7 ([`rules`]), and all the checks
//! as `ftafc check` prints them ([`check`]), with those that evaluate the design along its
//! reference (Assumption 1, the conditioning) from `numeric_checks`.

use super::numeric_checks::*;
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
        // A line without a place of its own is placed at its key, as `check` prints it.
        let (line, column) = c
            .location
            .or_else(|| {
                let mut l = c.clone();
                place(&self.text, &mut l);
                l.location
            })
            .unwrap_or((1, 1));
        ScenarioError {
            file: self.file.clone(),
            key: c.key.clone(),
            line,
            column,
            message: c.message.clone(),
            expr_column: None,
        }
    }

    /// The design of the file's constants, or the builder's error (a rule the checks above
    /// it did not cover).
    pub(super) fn design(&self) -> Result<Design, crate::controller::design::DesignError> {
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
        b.build().map(|d| d.with_evaluator(self.evaluator))
    }
}

/// Phase two: the checks of docs/method.md §7, one line each, in a fixed order.
pub fn rules(p: &Parsed) -> Vec<CheckLine> {
    rules_and_design(p).0
}

/// [`rules`], and the design they built on the way (`None` when a rule failed before it).
pub(super) fn rules_and_design(p: &Parsed) -> (Vec<CheckLine>, Option<Design>) {
    use Status::*;
    let mut out = Vec::new();
    let n = p.n;
    // The design constants, by the design's own rules (`controller::design::rule`): a failed
    // rule prints the builder's words at the key of the value.
    use crate::controller::design::{DesignError, rule};
    let l = &p.lambda;
    out.push(match rule::lambda(l.value, n) {
        Ok(()) => p.line(
            Pass,
            "lambda",
            Some(l),
            "",
            format!(
                "lambda = {} lies in (0, 1/n) = (0, {})",
                l.value,
                fmt_short(1.0 / n as f64)
            ),
        ),
        Err(e) => p.line(Fail, "lambda", Some(l), "", e.at_key()),
    });
    for (name, v) in [("mu0", &p.mu0), ("mu_t0", &p.mu_t0), ("tau", &p.tau)] {
        out.push(match rule::positive(name, v.value) {
            Ok(()) => p.line(Pass, name, Some(v), "", format!("{name} = {} > 0", v.value)),
            Err(e) => p.line(Fail, name, Some(v), "", e.at_key()),
        });
    }
    // The entry an error of a list names (1-based), located.
    let entry = |vals: &'_ [Located<f64>], e: &DesignError| {
        let i = match e {
            DesignError::NonPositiveEntry { index, .. }
            | DesignError::NegativeTheta { index, .. } => *index,
            _ => 1,
        };
        vals.get(i - 1).cloned()
    };
    let values = |vals: &[Located<f64>]| vals.iter().map(|l| l.value).collect::<Vec<f64>>();
    for (name, what, vals) in [
        ("k_c", "k_ci", &p.k_c),
        ("K", "K_i", &p.gains[0]),
        ("a", "a_i", &p.gains[1]),
        ("beta", "beta_i", &p.gains[2]),
        ("sigma", "sigma_i", &p.gains[3]),
    ] {
        out.push(match rule::positive_entries(name, &values(vals)) {
            Ok(()) => p.line(
                Pass,
                name,
                None,
                &vals[0].key.replace("[1]", ""),
                format!("every {what} > 0"),
            ),
            Err(e) => p.line(Fail, name, entry(vals, &e).as_ref(), "", e.at_key()),
        });
    }
    out.push(match rule::theta0(&values(&p.theta0)) {
        Ok(()) => p.line(
            Pass,
            "theta0",
            None,
            "controller.theta0",
            "every thetahat_i(0) >= 0".into(),
        ),
        Err(e) => p.line(
            Fail,
            "theta0",
            entry(&p.theta0, &e).as_ref(),
            "",
            e.at_key(),
        ),
    });
    if let Some(z) = &p.zeta0 {
        out.push(match rule::zeta0(z.value) {
            Ok(()) => p.line(
                Pass,
                "zeta0",
                Some(z),
                "",
                format!("zeta0 = {} is finite", z.value),
            ),
            Err(e) => p.line(Fail, "zeta0", Some(z), "", e.at_key()),
        });
    }
    // The initial point, by the design's rules: inside the constraints, and inside the funnel.
    out.push(
        match rule::initial_state(&values(&p.initial_state), &values(&p.k_c)) {
            Ok(()) => p.line(
                Pass,
                "initial_state",
                None,
                "plant.initial_state",
                "every |x_i(0)| < k_ci".into(),
            ),
            Err(e) => {
                let at = match &e {
                    DesignError::InitialStateOutside { index, .. } => {
                        p.initial_state.get(index - 1)
                    }
                    _ => p.initial_state.first(),
                };
                p.line(Fail, "initial_state", at, "", e.at_key())
            }
        },
    );
    let yd = p.reference.jets(0.0, n);
    let mu_at0 = p.mu_t0.value + p.mu0.value;
    let z1 = p.initial_state[0].value - yd[0];
    out.push(match rule::initial_funnel(z1, p.mu0.value, p.mu_t0.value) {
        Ok(()) => p.line(
            Pass,
            "funnel",
            None,
            "plant.initial_state[1]",
            format!("|z1(0)| = {:.6} < mu(0) = {mu_at0}", z1.abs()),
        ),
        Err(e) => p.line(Fail, "funnel", Some(&p.initial_state[0]), "", e.at_key()),
    });
    // Virtual controls at t = 0 (needs a valid design).
    let any_fail = out.iter().any(|c| c.status == Fail);
    let design = if any_fail {
        None
    } else {
        match p.design() {
            Ok(d) => Some(d),
            Err(e) => {
                out.push(p.line(Fail, "design", None, "controller", e.to_string()));
                None
            }
        }
    };
    if let Some(d) = &design {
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
                    use crate::controller::design::DesignError;
                    let mut message = e.to_string();
                    let (at, key) = match &e {
                        DesignError::InitialVirtualControl { index, next, .. } => {
                            message.push_str(&on_the_reference(d, &x0, &yd[..n + 1], &st, *index));
                            (Some(&p.k_c[next - 1]), "controller")
                        }
                        // A reference that is not finite at t = 0 (sqrt(t), ln(t)): name the
                        // reference and the derivative, not the initial state.
                        DesignError::InitialEvaluation(crate::controller::Fault::NonFinite {
                            what: "reference",
                        }) => {
                            let bad: Vec<String> = yd[..n + 1]
                                .iter()
                                .enumerate()
                                .filter(|(_, v)| !v.is_finite())
                                .map(|(j, v)| format!("y_d^({j})(0) = {v}"))
                                .collect();
                            message = format!(
                                "{message}: {} (the controller of order {n} takes y_d and its first {n} derivatives, finite and continuous)",
                                bad.join(", ")
                            );
                            (None, "reference.y")
                        }
                        // The controller fails at the initial point: name that point.
                        _ => (p.initial_state.first(), "controller"),
                    };
                    out.push(p.line(Fail, "virtual_controls", at, key, message));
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
    let design = design.filter(|_| !out.iter().any(|c| c.status == Fail));
    (out, design)
}

/// What starting on the reference (`x1(0) = y_d(0)`, so `z1(0) = 0`) does to `alpha_index(0)`,
/// as a clause for the message of a failed initial virtual control: most often the tracking
/// error's terms dominate `alpha_i` at the start, and this is the change that removes them.
pub(super) fn on_the_reference(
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

pub(super) use crate::controller::design::short as fmt_short;

/// Every line of `ftafc check` for a scenario text, in order: the rules of docs/method.md §7, the
/// assumption checks, then (when no rule fails) the conditioning checks. A line without a
/// place of its own is placed at its key. `Err` when the text does not parse.
pub fn check(text: &str, file: &str) -> Result<Vec<CheckLine>, ScenarioError> {
    Ok(check_parsed(text, parse(text, file)?))
}

/// [`check`] of the scenario `parsed` read from `text` (a scenario with a plant of the caller's,
/// [`super::parse_with_plant`]).
pub fn check_parsed(text: &str, parsed: Parsed) -> Vec<CheckLine> {
    let (mut lines, design) = rules_and_design(&parsed);
    lines.extend(assumption_checks(&parsed));
    // The rules have run: build the scenario without running them again.
    if !lines.iter().any(|l| l.status == Status::Fail)
        && let Ok(scn) = build(parsed, design)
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
/// through `exp(zeta^2)` within the first instants, and the run may stop there before `N(zeta)`
/// takes the plant's sign: the bundled unknown-direction example from `x(0) = (2.5, 0.1)` does,
/// by a step size underflow at 4e-5 s, while a third-order design with this warning finds the
/// sign at `zeta = 3.17` and completes).
pub(super) fn nussbaum_start(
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
            format!("{msg} (under 1 % of T0 = {} s): the Nussbaum gain swings through exp(zeta^2) within the first instants, and the run may stop there (|zeta| at that limit, or the solver's step underflowing) before N(zeta) takes the sign the plant needs; a smaller initial error or smaller gains, or a zeta0 where N(zeta0) has the right sign for the plant, start it calmly", crate::value::fixed(t0, 3)),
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

/// The plant's rates at the start: `f(0, x(0), u) + d(0)` with the input `u` the run applies
/// first (the controller's `u(0)`; on a board what its actuator passes at the first sample),
/// and, for a continuous-time run, their derivatives in `x` and `u`, which the implicit
/// integrator needs. A plant that is not finite there (`1/(x1 - 0.2)` from `x1(0) = 0.2`,
/// `sqrt(x2)` from `x2(0) = 0`) stops any run at `t = 0`: the check says so before the run,
/// at the row of `f` that fails.
pub(super) fn plant_at_start(p: &Parsed, x0: &[f64], u: f64) -> CheckLine {
    use crate::model::plant::Plant;
    use num_dual::Dual64;
    const MAXN: usize = crate::scalar::MAX_ORDER;
    let n = p.n;
    let imp = p.options.implementation.as_ref();
    let row_key = |i: usize, list: &str| match &p.plant_source {
        PlantSource::Expressions { .. } => format!("plant.{list}[{}]", i + 1),
        _ => "plant".to_string(),
    };
    let point = format!(
        "x(0) = ({}), u = {}",
        x0.iter()
            .map(|v| crate::value::Num(*v).to_string())
            .collect::<Vec<_>>()
            .join(", "),
        crate::value::Num(u)
    );
    let fail =
        |key: String, message: String| p.line(Status::Fail, "plant_at_start", None, &key, message);
    let mut d = [0.0; MAXN];
    p.plant.disturbance(0.0, &mut d[..n]);
    if let Some(i) = d[..n].iter().position(|v| !v.is_finite()) {
        return fail(
            row_key(i, "disturbance"),
            format!(
                "d{}(0) = {}: the disturbance is not finite where the run starts, so the run would stop at t = 0",
                i + 1,
                d[i]
            ),
        );
    }
    let mut dx = [0.0; MAXN];
    p.plant.dynamics(0.0, x0, u, &mut dx[..n]);
    if let Some(i) = dx[..n].iter().position(|v| !v.is_finite()) {
        return fail(
            row_key(i, "f"),
            format!(
                "x{}' = f{}(0, x(0), u) + d{}(0) = {} at {point}: the plant's rates are not finite where the run starts, so it would stop at t = 0",
                i + 1,
                i + 1,
                i + 1,
                dx[i]
            ),
        );
    }
    if imp.is_none() {
        // Column j of the Jacobian: x_j (j < n) or u (j = n) seeded.
        for j in 0..=n {
            let mut xs = [Dual64::from(0.0); MAXN];
            for (k, v) in x0.iter().enumerate() {
                xs[k] = Dual64::new(*v, if k == j { 1.0 } else { 0.0 });
            }
            let ud = Dual64::new(u, if j == n { 1.0 } else { 0.0 });
            let mut dd = [Dual64::from(0.0); MAXN];
            p.plant.dynamics(0.0, &xs[..n], ud, &mut dd[..n]);
            if let Some(i) = dd[..n].iter().position(|v| !v.eps.is_finite()) {
                let by = if j == n {
                    "u".to_string()
                } else {
                    format!("x{}", j + 1)
                };
                return fail(
                    row_key(i, "f"),
                    format!(
                        "the derivatives of f{} are not finite at {point} (d f{}/d {by} evaluates to {}): the implicit integrator of a continuous-time run needs the plant's derivatives where it starts, so the run would stop at t = 0 (a sampled run, [implementation], integrates the plant without them)",
                        i + 1,
                        i + 1,
                        dd[i].eps
                    ),
                );
            }
        }
    }
    p.line(
        Status::Pass,
        "plant_at_start",
        None,
        "plant",
        format!(
            "f(0, x(0), u) + d(0) = ({}) at {point}{}",
            dx[..n]
                .iter()
                .map(|v| format!("{v:.6e}"))
                .collect::<Vec<_>>()
                .join(", "),
            if imp.is_none() {
                ", finite with its derivatives"
            } else {
                ", finite"
            }
        ),
    )
}
