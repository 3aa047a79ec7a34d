//! Design constants of the controller and their checks (docs/method.md §7).
//!
//! A [`Design`] holds everything the paper calls a design parameter: the performance function
//! `(lambda, mu0, muT0, tau)`, the state constraints `k_ci`, the gains `K_i, a_i, beta_i,
//! sigma_i`, the fuzzy layout and the control direction. It holds no state: the adaptive
//! parameters `thetahat_i` and the Nussbaum argument `zeta` live in
//! [`crate::controller::ControllerState`].

use crate::law::fuzzy::FuzzyBasis;
use crate::law::performance::PerformanceFunction;
use crate::scalar::MAX_ORDER;
use thiserror::Error;

/// Sign of the control gain `g_n = df_n/du` (docs/method.md §4, §6).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    /// `g_n > 0`: `u = -B_n`.
    Positive,
    /// `g_n < 0`: `u = +B_n`.
    Negative,
    /// Sign unknown: the Nussbaum controller `u = N(zeta) B_n`, `zeta' = k_zn B_n`.
    Unknown,
}

impl Direction {
    /// The name used in scenario files.
    pub fn name(self) -> &'static str {
        match self {
            Direction::Positive => "positive",
            Direction::Negative => "negative",
            Direction::Unknown => "unknown",
        }
    }
}

/// A design constant that failed a check. Indices are 1-based, as the paper's subscripts
/// (`k_c1` is `k_c[1]`).
#[derive(Clone, Debug, Error, PartialEq)]
pub enum DesignError {
    /// The order `n` is outside `2..=MAX_ORDER`.
    #[error("plant order n = {n} is not supported: the controller handles 2 <= n <= {max}")]
    UnsupportedOrder { n: usize, max: usize },
    /// `lambda` is not in `(0, 1/n)`.
    #[error("lambda = {lambda} must lie in (0, 1/n) = (0, {}) for n = {n}", short(*bound))]
    LambdaOutOfRange { lambda: f64, n: usize, bound: f64 },
    /// A scalar constant that must be a positive finite number is not (NaN and infinity are
    /// not).
    #[error("{name} = {value} must be a positive finite number")]
    NonPositive { name: &'static str, value: f64 },
    /// A per-state constant that must be a positive finite number is not.
    #[error("{name}[{index}]: {problem}")]
    NonPositiveEntry {
        name: &'static str,
        index: usize,
        problem: crate::value::NotPositive,
    },
    /// A number is NaN or infinite.
    #[error("{name} is not a finite number ({value})")]
    NonFinite { name: String, value: f64 },
    /// A per-state vector has the wrong length.
    #[error("{name} has {got} entries, expected {expected} (one per state)")]
    Length {
        name: &'static str,
        expected: usize,
        got: usize,
    },
    /// A required constant was not given to the builder.
    #[error("{name} is required")]
    Missing { name: &'static str },
    /// Fuzzy layout with no centres for a state.
    #[error("fuzzy centres of state {index} are empty")]
    EmptyCenters { index: usize },
    /// `zeta0` is not finite, or `exp(zeta0^2)` overflows f64 (the Nussbaum gain, eq. (4)).
    #[error("zeta0 = {value} must be finite with exp(zeta0^2) in f64")]
    ZetaOutOfRange { value: f64 },
    /// `zeta0` given for a known control direction.
    #[error("zeta0 is only used with direction = \"unknown\" (the Nussbaum controller)")]
    ZetaWithoutNussbaum,
    /// `thetahat_i(0)` is negative or not finite.
    #[error("theta0[{index}]: {}", theta_message(*value))]
    NegativeTheta { index: usize, value: f64 },
    /// `|x_i(0)| >= k_ci`.
    #[error("|x{index}(0)| = {value} must be below k_c{index} = {bound}")]
    InitialStateOutside {
        index: usize,
        value: f64,
        bound: f64,
    },
    /// `|z1(0)| >= mu(0)`.
    #[error("|z1(0)| = |x1(0) - y_d(0)| = {z1} must be below mu(0) = mu0 + mu_t0 = {mu}")]
    InitialFunnel { z1: f64, mu: f64 },
    /// `|alpha_{i-1}(0)| >= k_ci`.
    #[error("|alpha{index}(0)| = {value} must be below k_c{next} = {bound}")]
    InitialVirtualControl {
        index: usize,
        next: usize,
        value: f64,
        bound: f64,
    },
    /// The controller could not be evaluated at the initial point.
    #[error("the controller cannot be evaluated at t = 0: {0}")]
    InitialEvaluation(crate::controller::Fault),
}

impl DesignError {
    /// The message as a scenario file prints it at the key that holds the value: without the
    /// name of an entry that the key already names (`controller.k[2]: must be a positive
    /// finite number, got 0`), otherwise the whole message.
    pub fn at_key(&self) -> String {
        match self {
            DesignError::NonPositiveEntry { problem, .. } => problem.to_string(),
            DesignError::NegativeTheta { value, .. } => theta_message(*value),
            e => e.to_string(),
        }
    }
}

/// A bound as the messages show it: at most six decimals, trailing zeros dropped (`0.5`,
/// `0.333333`).
pub(crate) fn short(v: f64) -> String {
    let s = format!("{v:.6}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

fn theta_message(value: f64) -> String {
    format!("thetahat(0) must be a finite number >= 0, got {value}")
}

/// The rules of the design constants (docs/method.md §7), each written once: the builder
/// applies them, and `ftafc check` applies the same functions to the values of a scenario file
/// and prints their errors at its keys ([`DesignError::at_key`]).
pub mod rule {
    use super::DesignError;

    /// `lambda` in `(0, 1/n)`, which makes `rho = lambda^{-1}` exceed `n` (docs/method.md §7).
    pub fn lambda(lambda: f64, n: usize) -> Result<(), DesignError> {
        let bound = 1.0 / n as f64;
        if lambda.is_finite() && lambda > 0.0 && lambda < bound {
            Ok(())
        } else {
            Err(DesignError::LambdaOutOfRange { lambda, n, bound })
        }
    }

    /// A scalar constant positive and finite (`mu0`, `mu_t0`, `tau`).
    pub fn positive(name: &'static str, value: f64) -> Result<(), DesignError> {
        if crate::value::is_positive(value) {
            Ok(())
        } else {
            Err(DesignError::NonPositive { name, value })
        }
    }

    /// Every entry positive and finite (`k_c`, `K`, `a`, `beta`, `sigma`, the fuzzy widths):
    /// the error names the first that is not.
    pub fn positive_entries(name: &'static str, v: &[f64]) -> Result<(), DesignError> {
        for (i, &x) in v.iter().enumerate() {
            if let Err(problem) = crate::value::positive(x) {
                return Err(DesignError::NonPositiveEntry {
                    name,
                    index: i + 1,
                    problem,
                });
            }
        }
        Ok(())
    }

    /// Every `|x_i(0)| < k_ci`: the initial state inside the constraint set (Assumption 2).
    pub fn initial_state(x0: &[f64], k_c: &[f64]) -> Result<(), DesignError> {
        match x0
            .iter()
            .zip(k_c)
            .position(|(x, k)| !(x.is_finite() && x.abs() < *k))
        {
            Some(i) => Err(DesignError::InitialStateOutside {
                index: i + 1,
                value: x0[i].abs(),
                bound: k_c[i],
            }),
            None => Ok(()),
        }
    }

    /// `|z1(0)| < mu(0) = mu0 + mu_t0`: the tracking error starts inside the funnel.
    pub fn initial_funnel(z1: f64, mu0: f64, mu_t0: f64) -> Result<(), DesignError> {
        let mu = mu_t0 + mu0;
        if z1.is_finite() && z1.abs() < mu {
            Ok(())
        } else {
            Err(DesignError::InitialFunnel { z1: z1.abs(), mu })
        }
    }

    /// `zeta0` finite, with `exp(zeta0^2)` finite in f64
    /// ([`crate::law::nussbaum::max_abs_zeta`]).
    pub fn zeta0(value: f64) -> Result<(), DesignError> {
        if value.is_finite() && value.abs() <= crate::law::nussbaum::max_abs_zeta() {
            Ok(())
        } else {
            Err(DesignError::ZetaOutOfRange { value })
        }
    }

    /// Every `thetahat_i(0)` finite and `>= 0` (Theorem 1 starts the adaptive laws there).
    pub fn theta0(theta: &[f64]) -> Result<(), DesignError> {
        match theta.iter().position(|&v| !(v.is_finite() && v >= 0.0)) {
            Some(i) => Err(DesignError::NegativeTheta {
                index: i + 1,
                value: theta[i],
            }),
            None => Ok(()),
        }
    }
}

/// The design constants of the controller (docs/method.md §4, §7). Built and checked by
/// [`DesignBuilder`].
#[derive(Clone, Debug, PartialEq)]
pub struct Design {
    pub(crate) n: usize,
    pub(crate) performance: PerformanceFunction,
    /// `mu0^lambda` of `performance` ([`PerformanceFunction::base`]), computed once: every
    /// evaluation forms `mu^(0..n)(t)` from it.
    pub(crate) mu_base: f64,
    pub(crate) k_c: Vec<f64>,
    pub(crate) k: Vec<f64>,
    pub(crate) a: Vec<f64>,
    pub(crate) beta: Vec<f64>,
    pub(crate) sigma: Vec<f64>,
    pub(crate) fuzzy: FuzzyBasis,
    pub(crate) direction: Direction,
    pub(crate) evaluator: Evaluator,
    pub(crate) engine: crate::controller::engine::EngineCell,
}

/// How the controller and its exact derivatives are computed (the results agree to rounding).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Evaluator {
    /// The evaluation engine for orders where it is faster, nested dual numbers otherwise: the
    /// engine from order 3 on, and at order 2 for derivatives (the Jacobian) while the `f64`
    /// values take the nested numbers.
    #[default]
    Auto,
    /// Nested num-dual gradients, one layer per step: the reference path.
    Nested,
    /// The recorded expression graph of [`crate::controller::engine`], at every order.
    Engine,
}

impl Evaluator {
    /// The evaluator named `auto`, `engine` or `nested` (the scenario key
    /// `simulation.evaluator`).
    pub fn from_name(s: &str) -> Option<Evaluator> {
        match s {
            "auto" => Some(Evaluator::Auto),
            "engine" => Some(Evaluator::Engine),
            "nested" => Some(Evaluator::Nested),
            _ => None,
        }
    }
}

impl Design {
    /// The same design computed by `evaluator` (sharing the recorded tape, which does not
    /// depend on it).
    pub fn with_evaluator(&self, evaluator: Evaluator) -> Design {
        Design {
            evaluator,
            ..self.clone()
        }
    }

    /// How this design is evaluated.
    pub fn evaluator(&self) -> Evaluator {
        self.evaluator
    }

    /// Starts a builder for a plant of order `n`.
    pub fn builder(n: usize) -> DesignBuilder {
        DesignBuilder {
            n,
            ..DesignBuilder::default()
        }
    }

    /// Plant order `n`.
    pub fn order(&self) -> usize {
        self.n
    }
    /// The performance function `mu(t)`.
    pub fn performance(&self) -> &PerformanceFunction {
        &self.performance
    }
    /// Constraints `k_c1..k_cn`.
    pub fn k_c(&self) -> &[f64] {
        &self.k_c
    }
    /// Gains `K_1..K_n`.
    pub fn k(&self) -> &[f64] {
        &self.k
    }
    /// `a_1..a_n`.
    pub fn a(&self) -> &[f64] {
        &self.a
    }
    /// Adaptation rates `beta_1..beta_n`.
    pub fn beta(&self) -> &[f64] {
        &self.beta
    }
    /// Leakage `sigma_1..sigma_n`.
    pub fn sigma(&self) -> &[f64] {
        &self.sigma
    }
    /// The fuzzy layout.
    pub fn fuzzy(&self) -> &FuzzyBasis {
        &self.fuzzy
    }
    /// The control direction.
    pub fn direction(&self) -> Direction {
        self.direction
    }

    /// A builder holding this design's constants, to derive a variant.
    pub fn to_builder(&self) -> DesignBuilder {
        let p = self.performance;
        let centers = (0..self.n)
            .map(|k| self.fuzzy.centers(k).to_vec())
            .collect();
        let widths = (0..self.n).map(|k| self.fuzzy.width(k)).collect();
        Design::builder(self.n)
            .performance(p.lambda, p.mu0, p.mu_t0, p.tau)
            .constraints(&self.k_c)
            .gains(&self.k)
            .a(&self.a)
            .beta(&self.beta)
            .sigma(&self.sigma)
            .direction(self.direction)
            .fuzzy_explicit(centers, widths)
    }

    /// A copy with other gains `K` (checked as by the builder).
    pub fn with_gains(&self, k: &[f64]) -> Result<Design, DesignError> {
        check_vec("K", k, self.n, true)?;
        let mut d = self.clone();
        d.k = k.to_vec();
        // The tape holds the gains as constants: the copy records its own.
        d.engine = Default::default();
        Ok(d)
    }

    /// A copy with another performance function (checked as by the builder).
    pub fn with_performance(&self, p: PerformanceFunction) -> Result<Design, DesignError> {
        check_performance(&p, self.n)?;
        let mut d = self.clone();
        d.performance = p;
        d.mu_base = p.base();
        // The tape takes mu^(0..n) as inputs and holds none of the performance function's
        // constants, so the copy shares it (a test holds the copy equal to a fresh design).
        Ok(d)
    }
}

/// Builder of a [`Design`]; [`DesignBuilder::build`] runs the design checks of docs/method.md §7.
#[derive(Clone, Debug, Default)]
pub struct DesignBuilder {
    n: usize,
    performance: Option<PerformanceFunction>,
    k_c: Option<Vec<f64>>,
    k: Option<Vec<f64>>,
    a: Option<Vec<f64>>,
    beta: Option<Vec<f64>>,
    sigma: Option<Vec<f64>>,
    centers_per_state: Option<usize>,
    explicit_fuzzy: Option<(Vec<Vec<f64>>, Vec<f64>)>,
    direction: Option<Direction>,
}

impl DesignBuilder {
    /// Performance function `mu(t)` with `lambda, mu0, muT0, tau`.
    pub fn performance(mut self, lambda: f64, mu0: f64, mu_t0: f64, tau: f64) -> Self {
        self.performance = Some(PerformanceFunction {
            lambda,
            mu0,
            mu_t0,
            tau,
        });
        self
    }
    /// State constraints `k_c1..k_cn`.
    pub fn constraints(mut self, k_c: &[f64]) -> Self {
        self.k_c = Some(k_c.to_vec());
        self
    }
    /// Gains `K_1..K_n`.
    pub fn gains(mut self, k: &[f64]) -> Self {
        self.k = Some(k.to_vec());
        self
    }
    /// `a_1..a_n`.
    pub fn a(mut self, a: &[f64]) -> Self {
        self.a = Some(a.to_vec());
        self
    }
    /// `beta_1..beta_n`.
    pub fn beta(mut self, beta: &[f64]) -> Self {
        self.beta = Some(beta.to_vec());
        self
    }
    /// `sigma_1..sigma_n`.
    pub fn sigma(mut self, sigma: &[f64]) -> Self {
        self.sigma = Some(sigma.to_vec());
        self
    }
    /// Control direction (default positive).
    pub fn direction(mut self, d: Direction) -> Self {
        self.direction = Some(d);
        self
    }
    /// Uniform fuzzy grid with `p` centres per state (docs/method.md §3 default `p = 5`); replaces an
    /// explicit layout given before.
    pub fn centers_per_state(mut self, p: usize) -> Self {
        self.centers_per_state = Some(p);
        self.explicit_fuzzy = None;
        self
    }
    /// Explicit fuzzy centres and widths per state; replaces a uniform grid given before.
    pub fn fuzzy_explicit(mut self, centers: Vec<Vec<f64>>, widths: Vec<f64>) -> Self {
        self.explicit_fuzzy = Some((centers, widths));
        self.centers_per_state = None;
        self
    }

    /// Checks every design rule of docs/method.md §7 and returns the design.
    pub fn build(self) -> Result<Design, DesignError> {
        let n = self.n;
        if !(2..=MAX_ORDER).contains(&n) {
            return Err(DesignError::UnsupportedOrder { n, max: MAX_ORDER });
        }
        let performance = self.performance.ok_or(DesignError::Missing {
            name: "performance",
        })?;
        check_performance(&performance, n)?;
        let get = |v: Option<Vec<f64>>, name: &'static str| -> Result<Vec<f64>, DesignError> {
            let v = v.ok_or(DesignError::Missing { name })?;
            check_vec(name, &v, n, true)?;
            Ok(v)
        };
        let k_c = get(self.k_c, "k_c")?;
        let k = get(self.k, "K")?;
        let a = get(self.a, "a")?;
        let beta = get(self.beta, "beta")?;
        let sigma = get(self.sigma, "sigma")?;
        let fuzzy = match self.explicit_fuzzy {
            Some((centers, widths)) => {
                if centers.len() != n {
                    return Err(DesignError::Length {
                        name: "fuzzy centers",
                        expected: n,
                        got: centers.len(),
                    });
                }
                check_vec("fuzzy widths", &widths, n, true)?;
                for (i, c) in centers.iter().enumerate() {
                    if c.is_empty() {
                        return Err(DesignError::EmptyCenters { index: i + 1 });
                    }
                    for &v in c {
                        if !v.is_finite() {
                            return Err(DesignError::NonFinite {
                                name: format!("fuzzy centers[{}]", i + 1),
                                value: v,
                            });
                        }
                    }
                }
                FuzzyBasis::explicit(centers, widths)
            }
            None => {
                let p = self.centers_per_state.unwrap_or(5);
                if p == 0 {
                    return Err(DesignError::NonPositive {
                        name: "centers_per_state",
                        value: 0.0,
                    });
                }
                FuzzyBasis::uniform(&k_c, p)
            }
        };
        Ok(Design {
            n,
            mu_base: performance.base(),
            performance,
            k_c,
            k,
            a,
            beta,
            sigma,
            fuzzy,
            direction: self.direction.unwrap_or(Direction::Positive),
            evaluator: Evaluator::Auto,
            engine: Default::default(),
        })
    }
}

fn check_performance(p: &PerformanceFunction, n: usize) -> Result<(), DesignError> {
    rule::lambda(p.lambda, n)?;
    rule::positive("mu0", p.mu0)?;
    rule::positive("mu_t0", p.mu_t0)?;
    rule::positive("tau", p.tau)
}

pub(crate) fn check_vec(
    name: &'static str,
    v: &[f64],
    n: usize,
    positive: bool,
) -> Result<(), DesignError> {
    if v.len() != n {
        return Err(DesignError::Length {
            name,
            expected: n,
            got: v.len(),
        });
    }
    if positive {
        return rule::positive_entries(name, v);
    }
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(DesignError::NonFinite {
            name: format!("{name}[{}]", i + 1),
            value: v[i],
        }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> DesignBuilder {
        Design::builder(2)
            .performance(0.3, 1.0, 0.05, 1.0)
            .constraints(&[3.2, 8.0])
            .gains(&[6.4, 3.2])
            .a(&[1.0, 1.0])
            .beta(&[5.0, 5.0])
            .sigma(&[5.0, 5.0])
    }

    #[test]
    fn to_builder_round_trips() {
        let d = base().build().unwrap();
        assert_eq!(d.to_builder().build().unwrap(), d);
        // A later uniform grid replaces the copied layout: it follows the new constraints.
        let v = d
            .to_builder()
            .constraints(&[3.2, 5.0])
            .centers_per_state(5)
            .build()
            .unwrap();
        assert!((v.fuzzy().width(1) - 2.5).abs() < 1e-15);
    }

    /// A copy with other gains or another performance function computes with its own
    /// constants, also when the original's tape was recorded before the copy was made: the
    /// copy's evaluation equals a design built with those constants from the start.
    #[test]
    fn copies_with_other_constants_do_not_reuse_the_originals_tape() {
        use crate::controller::ControllerState;
        let st = ControllerState::new(&[0.2, 0.2], 0.0).unwrap();
        let (x, yd) = ([2.4, 0.3], [2.0, 0.0, -2.0]);
        for ev in [Evaluator::Engine, Evaluator::Auto, Evaluator::Nested] {
            let d = base().build().unwrap().with_evaluator(ev);
            d.evaluate(0.1, &x, &yd, &st).unwrap();
            let fresh = base()
                .gains(&[3.0, 1.5])
                .build()
                .unwrap()
                .with_evaluator(ev);
            let copy = d.with_gains(&[3.0, 1.5]).unwrap();
            let (a, b) = (
                copy.evaluate(0.1, &x, &yd, &st).unwrap(),
                fresh.evaluate(0.1, &x, &yd, &st).unwrap(),
            );
            assert_eq!(a.u, b.u, "{ev:?}: with_gains");
            let p = PerformanceFunction {
                lambda: 0.2,
                mu0: 1.5,
                mu_t0: 0.3,
                tau: 2.0,
            };
            let fresh = base()
                .performance(0.2, 1.5, 0.3, 2.0)
                .build()
                .unwrap()
                .with_evaluator(ev);
            let copy = d.with_performance(p).unwrap();
            let (a, b) = (
                copy.evaluate(0.1, &x, &yd, &st).unwrap(),
                fresh.evaluate(0.1, &x, &yd, &st).unwrap(),
            );
            assert_eq!(a.u, b.u, "{ev:?}: with_performance");
            // The Jacobian's path (first-order duals by the tape at every order with Auto).
            let dual = |d: &Design| {
                let xs = [num_dual::Dual64::new(2.4, 1.0), num_dual::Dual64::from(0.3)];
                let th = [num_dual::Dual64::from(0.2); 2];
                d.evaluate_in(0.1, &xs, &yd, &th, num_dual::Dual64::from(0.0))
                    .unwrap()
                    .u
            };
            let copy = d.with_gains(&[3.0, 1.5]).unwrap();
            let fresh = base()
                .gains(&[3.0, 1.5])
                .build()
                .unwrap()
                .with_evaluator(ev);
            dual(&d);
            assert_eq!(dual(&copy), dual(&fresh), "{ev:?}: with_gains, tangents");
        }
    }

    #[test]
    fn valid_design_builds() {
        let d = base().build().unwrap();
        assert_eq!(d.order(), 2);
        assert_eq!(d.fuzzy().centers(0).len(), 5);
        assert!((d.fuzzy().width(1) - 4.0).abs() < 1e-15);
    }

    #[test]
    fn lambda_rule() {
        for l in [0.0, -0.1, 0.5, 0.6] {
            let e = base().performance(l, 1.0, 0.05, 1.0).build().unwrap_err();
            assert!(
                matches!(e, DesignError::LambdaOutOfRange { n: 2, .. }),
                "{e}"
            );
        }
        let e = Design::builder(3)
            .performance(0.34, 1.0, 0.05, 1.0)
            .build()
            .unwrap_err();
        assert!(matches!(e, DesignError::LambdaOutOfRange { n: 3, .. }));
    }

    #[test]
    fn performance_positivity_rules() {
        let cases = [
            (base().performance(0.3, 0.0, 0.05, 1.0), "mu0"),
            (base().performance(0.3, 1.0, -0.05, 1.0), "mu_t0"),
            (base().performance(0.3, 1.0, 0.05, 0.0), "tau"),
        ];
        for (b, name) in cases {
            match b.build().unwrap_err() {
                DesignError::NonPositive { name: got, .. } => assert_eq!(got, name),
                e => panic!("{e}"),
            }
        }
    }

    #[test]
    fn per_state_positivity_rules() {
        let cases = [
            (base().constraints(&[3.2, 0.0]), "k_c", 2),
            (base().gains(&[-1.0, 3.2]), "K", 1),
            (base().a(&[1.0, 0.0]), "a", 2),
            (base().beta(&[0.0, 5.0]), "beta", 1),
            (base().sigma(&[5.0, -5.0]), "sigma", 2),
        ];
        for (b, name, index) in cases {
            match b.build().unwrap_err() {
                DesignError::NonPositiveEntry {
                    name: got,
                    index: i,
                    ..
                } => {
                    assert_eq!((got, i), (name, index));
                }
                e => panic!("{e}"),
            }
        }
    }

    #[test]
    fn non_finite_and_length_rules() {
        // NaN and infinity are not positive finite numbers: the same rule, the same words.
        let e = base().gains(&[f64::NAN, 1.0]).build().unwrap_err();
        assert!(
            matches!(
                e,
                DesignError::NonPositiveEntry {
                    name: "K",
                    index: 1,
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(
            e.to_string(),
            "K[1]: must be a positive finite number, got NaN"
        );
        assert_eq!(e.at_key(), "must be a positive finite number, got NaN");
        let e = base()
            .performance(0.3, f64::INFINITY, 0.05, 1.0)
            .build()
            .unwrap_err();
        assert_eq!(e.to_string(), "mu0 = inf must be a positive finite number");
        let e = base().performance(0.6, 1.0, 0.05, 1.0).build().unwrap_err();
        assert_eq!(
            e.to_string(),
            "lambda = 0.6 must lie in (0, 1/n) = (0, 0.5) for n = 2"
        );
        let e = Design::builder(3)
            .performance(0.34, 1.0, 0.05, 1.0)
            .build()
            .unwrap_err();
        assert!(e.to_string().contains("(0, 0.333333) for n = 3"), "{e}");
        let e = base().gains(&[1.0]).build().unwrap_err();
        assert!(matches!(
            e,
            DesignError::Length {
                name: "K",
                expected: 2,
                got: 1
            }
        ));
    }

    #[test]
    fn order_rule() {
        assert!(matches!(
            Design::builder(6).build().unwrap_err(),
            DesignError::UnsupportedOrder { n: 6, .. }
        ));
        assert!(matches!(
            Design::builder(1).build().unwrap_err(),
            DesignError::UnsupportedOrder { n: 1, .. }
        ));
    }
}
