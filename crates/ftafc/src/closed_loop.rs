//! Closed loop of plant and controller (SPEC §5), integrated by diffsol's stiff solvers with
//! exact Jacobian-vector products from num-dual.
//!
//! The state is `[x_1..x_n, thetahat_1..thetahat_n]`, plus `zeta` for the Nussbaum
//! controller. A run stops with a [`StopReason`] and keeps the trajectory computed so far
//! when `|z1| >= mu(t)`, `|x_i| >= k_ci`, `|alpha_{i-1}| >= k_ci`, or a value stops being
//! finite; the time of the fault is located by bisection on the solver's interpolant.

use crate::controller::{ControllerState, Evaluation, Fault};
use crate::design::{Design, DesignError, Direction};
use crate::plant::Plant;
use crate::radau::{Radau, RadauError, System};
use crate::reference::Reference;
use crate::{MAX_ORDER, Scalar};
use diffsol::{
    NalgebraLU, NalgebraMat, OdeBuilder, OdeEquationsImplicit, OdeSolverMethod,
    OdeSolverStopReason, Vector,
};
use num_dual::Dual64;
use std::cell::{Cell, RefCell};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use thiserror::Error;

const MAXN: usize = MAX_ORDER;

/// The implicit integration method.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Radau IIA of order 5 with full Newton (this crate's [`crate::radau`] module; default).
    Radau5,
    /// diffsol's variable-order BDF (orders 1-5).
    Bdf,
    /// diffsol's TR-BDF2 (L-stable, order 2 SDIRK).
    TrBdf2,
    /// diffsol's ESDIRK34 (L-stable, order 3).
    Esdirk34,
}

impl Method {
    /// Name used in scenario files.
    pub fn name(self) -> &'static str {
        match self {
            Method::Radau5 => "radau5",
            Method::Bdf => "bdf",
            Method::TrBdf2 => "tr-bdf2",
            Method::Esdirk34 => "esdirk34",
        }
    }
    /// Parses a scenario-file name.
    pub fn from_name(s: &str) -> Option<Method> {
        match s {
            "radau5" => Some(Method::Radau5),
            "bdf" => Some(Method::Bdf),
            "tr-bdf2" => Some(Method::TrBdf2),
            "esdirk34" => Some(Method::Esdirk34),
            _ => None,
        }
    }
}

/// Integration settings.
#[derive(Clone, Debug)]
pub struct SimulationOptions {
    /// Final time.
    pub t_end: f64,
    /// Spacing of the uniform output grid.
    pub output_step: f64,
    /// Relative tolerance (default 1e-6).
    pub rtol: f64,
    /// Absolute tolerance (default 1e-8).
    pub atol: f64,
    /// Largest number of accepted steps before the run stops.
    pub max_steps: usize,
    /// Newton convergence factor of the implicit solver (diffsol default 0.2; tighter keeps
    /// the fast error `z_n` on its slow manifold, SPEC §5).
    pub newton_tolerance: f64,
    /// Integration method.
    pub method: Method,
    /// Set from outside (e.g. on SIGINT) to stop the run with [`StopReason::Interrupted`].
    pub interrupt: Option<Arc<AtomicBool>>,
}

impl Default for SimulationOptions {
    fn default() -> Self {
        SimulationOptions {
            t_end: 20.0,
            output_step: 0.005,
            rtol: 1e-6,
            atol: 1e-8,
            max_steps: 2_000_000,
            newton_tolerance: 0.01,
            method: Method::Radau5,
            interrupt: None,
        }
    }
}

/// Why a run stopped before `t_end` (SPEC §5). Indices are 1-based.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum StopReason {
    /// `|z1| >= mu(t)`.
    #[error("t = {t}: tracking error left the funnel, |z1| = {} >= mu = {mu}", z1.abs())]
    FunnelExit { t: f64, z1: f64, mu: f64 },
    /// `|x_i| >= k_ci`.
    #[error("t = {t}: state constraint breached, |x{index}| = {} >= k_c{index} = {bound}", value.abs())]
    StateConstraint {
        t: f64,
        index: usize,
        value: f64,
        bound: f64,
    },
    /// `|alpha_{i-1}| >= k_ci` (`index = i - 1`).
    #[error("t = {t}: virtual control outside the next constraint, |alpha{index}| = {} >= k_c{} = {bound}", value.abs(), index + 1)]
    VirtualControl {
        t: f64,
        index: usize,
        value: f64,
        bound: f64,
    },
    /// `exp(zeta^2)` beyond f64.
    #[error("t = {t}: Nussbaum gain overflow, |zeta| = {zeta} > {limit}")]
    NussbaumOverflow { t: f64, zeta: f64, limit: f64 },
    /// A controller or plant value stopped being finite.
    #[error("t = {t}: non-finite value in {what}")]
    NonFinite { t: f64, what: String },
    /// The solver failed (step size underflow, repeated Newton failures, ...).
    #[error("t = {t}: solver failure: {message}")]
    SolverFailure { t: f64, message: String },
    /// The step size fell below what f64 time can resolve.
    #[error(
        "t = {t}: step size underflow (h = {h:e}): the loop changes faster than the integrator can resolve"
    )]
    StepSizeUnderflow { t: f64, h: f64 },
    /// The step limit was reached.
    #[error("t = {t}: step limit of {steps} accepted steps reached")]
    StepLimit { t: f64, steps: usize },
    /// Stopped from outside.
    #[error("t = {t}: interrupted")]
    Interrupted { t: f64 },
}

impl StopReason {
    /// Stable machine-readable name (used in `summary.json`).
    pub fn kind(&self) -> &'static str {
        match self {
            StopReason::FunnelExit { .. } => "funnel_exit",
            StopReason::StateConstraint { .. } => "state_constraint",
            StopReason::VirtualControl { .. } => "virtual_control_constraint",
            StopReason::NussbaumOverflow { .. } => "nussbaum_overflow",
            StopReason::NonFinite { .. } => "non_finite",
            StopReason::SolverFailure { .. } => "solver_failure",
            StopReason::StepSizeUnderflow { .. } => "step_size_underflow",
            StopReason::StepLimit { .. } => "step_limit",
            StopReason::Interrupted { .. } => "interrupted",
        }
    }
    /// Time of the stop.
    pub fn t(&self) -> f64 {
        match self {
            StopReason::FunnelExit { t, .. }
            | StopReason::StateConstraint { t, .. }
            | StopReason::VirtualControl { t, .. }
            | StopReason::NussbaumOverflow { t, .. }
            | StopReason::NonFinite { t, .. }
            | StopReason::SolverFailure { t, .. }
            | StopReason::StepSizeUnderflow { t, .. }
            | StopReason::StepLimit { t, .. }
            | StopReason::Interrupted { t } => *t,
        }
    }
    /// The state or step index concerned, if any.
    pub fn index(&self) -> Option<usize> {
        match self {
            StopReason::StateConstraint { index, .. }
            | StopReason::VirtualControl { index, .. } => Some(*index),
            _ => None,
        }
    }

    fn from_fault(t: f64, f: Fault) -> StopReason {
        match f {
            Fault::FunnelExit { z1, mu } => StopReason::FunnelExit { t, z1, mu },
            Fault::StateConstraint {
                index,
                value,
                bound,
            } => StopReason::StateConstraint {
                t,
                index,
                value,
                bound,
            },
            Fault::VirtualControl {
                index,
                value,
                bound,
            } => StopReason::VirtualControl {
                t,
                index,
                value,
                bound,
            },
            Fault::NussbaumOverflow { zeta, limit } => {
                StopReason::NussbaumOverflow { t, zeta, limit }
            }
            Fault::NonFinite { what } => StopReason::NonFinite {
                t,
                what: what.to_string(),
            },
            Fault::Length { .. } => StopReason::NonFinite {
                t,
                what: f.to_string(),
            },
        }
    }
}

/// Errors that prevent a run from starting.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum SimulationError {
    /// A design or initial-point check failed.
    #[error(transparent)]
    Design(#[from] DesignError),
    /// The plant's order differs from the design's.
    #[error("plant order {plant} differs from design order {design}")]
    Order { plant: usize, design: usize },
    /// An option is out of range.
    #[error("simulation option {name} = {value}: {expected}")]
    Option {
        name: &'static str,
        value: f64,
        expected: &'static str,
    },
    /// The solver could not be set up.
    #[error("solver setup failed: {0}")]
    Setup(String),
}

/// One row of the output grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Time.
    pub t: f64,
    /// Plant state `x_1..x_n` (first `n` entries).
    pub x: [f64; MAXN],
    /// Reference `y_d(t)`.
    pub yd: f64,
    /// Funnel `mu(t)`.
    pub mu: f64,
    /// Transformed error `e`.
    pub e: f64,
    /// Virtual controls `alpha_1..alpha_{n-1}`.
    pub alpha: [f64; MAXN],
    /// Errors `z_1..z_n`.
    pub z: [f64; MAXN],
    /// Control input `u`.
    pub u: f64,
    /// Adaptive parameters `thetahat_1..thetahat_n`.
    pub theta: [f64; MAXN],
    /// Nussbaum argument `zeta` (0 for a known direction).
    pub zeta: f64,
    /// Nussbaum gain `N(zeta)` (0 for a known direction).
    pub nussbaum: f64,
}

/// Solver statistics of a run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SolverStats {
    /// Accepted steps.
    pub steps: usize,
    /// Right-hand side evaluations.
    pub rhs_evaluations: usize,
    /// Jacobian-vector products (each is one dual-number evaluation of the loop).
    pub jvp_evaluations: usize,
    /// Full Jacobians formed (`jvp_evaluations / state dimension`).
    pub jacobian_evaluations: usize,
    /// LU factorisations.
    pub linear_solver_setups: usize,
    /// Rejected steps (local error test).
    pub error_test_failures: usize,
    /// Newton convergence failures.
    pub newton_failures: usize,
}

/// The result of a run: the samples on the output grid, why it stopped (if it did), and the
/// parameters that produced it.
#[derive(Clone, Debug)]
pub struct Trajectory {
    /// Plant order.
    pub n: usize,
    /// Whether the Nussbaum controller ran (columns `zeta, N`).
    pub nussbaum: bool,
    /// Samples on the output grid, up to the stop.
    pub samples: Vec<Sample>,
    /// `None` when the run reached `t_end`.
    pub stop: Option<StopReason>,
    /// Solver statistics.
    pub stats: SolverStats,
    /// The design used.
    pub design: Design,
    /// The options used (without the interrupt flag).
    pub options: SimulationOptions,
}

impl Trajectory {
    /// Whether the run reached `t_end`.
    pub fn completed(&self) -> bool {
        self.stop.is_none()
    }
}

/// A closed-loop simulation: design, plant, reference, initial point and options.
pub struct Simulation<'a, P: Plant, R: Reference> {
    design: &'a Design,
    plant: &'a P,
    reference: &'a R,
    x0: Vec<f64>,
    state0: ControllerState,
    options: SimulationOptions,
}

/// Controller and plant at one state of the loop, over any scalar: the closed-loop
/// right-hand side `y' = F(t, y)`, `y = [x, thetahat, (zeta)]`, and its exact Jacobian.
pub struct ClosedLoop<'a, P: Plant, R: Reference> {
    design: &'a Design,
    plant: &'a P,
    reference: &'a R,
    n: usize,
    nussbaum: bool,
}

type Loop<'a, P, R> = ClosedLoop<'a, P, R>;

impl<'a, P: Plant, R: Reference> ClosedLoop<'a, P, R> {
    /// The loop of `design` around `plant` tracking `reference`.
    pub fn new(design: &'a Design, plant: &'a P, reference: &'a R) -> Self {
        ClosedLoop {
            design,
            plant,
            reference,
            n: design.order(),
            nussbaum: design.direction() == Direction::Unknown,
        }
    }

    /// Writes `F(t, y)` into `dy`; `Err` where the controller or the plant faults.
    pub fn right_hand_side(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), Fault> {
        self.rhs(t, y, dy)
    }

    /// The exact Jacobian `dF/dy` at `(t, y)`, row-major (`dim x dim`), from forward-mode
    /// dual numbers, one column per evaluation.
    pub fn jacobian(&self, t: f64, y: &[f64]) -> Result<Vec<f64>, Fault> {
        let m = self.dim();
        let mut jac = vec![0.0; m * m];
        let mut yd = [Dual64::from(0.0); 2 * MAXN + 1];
        let mut out = [Dual64::from(0.0); 2 * MAXN + 1];
        for c in 0..m {
            for k in 0..m {
                yd[k] = Dual64::new(y[k], if k == c { 1.0 } else { 0.0 });
            }
            self.rhs(t, &yd[..m], &mut out[..m])?;
            for r in 0..m {
                jac[r * m + c] = out[r].eps;
            }
        }
        Ok(jac)
    }

    /// Dimension of the closed-loop state: `2n`, plus one for `zeta`.
    pub fn dim(&self) -> usize {
        2 * self.n + usize::from(self.nussbaum)
    }

    fn yd(&self, t: f64) -> [f64; MAXN + 1] {
        let mut yd = [0.0; MAXN + 1];
        self.reference.derivatives(t, &mut yd[..self.n + 1]);
        yd
    }

    fn eval<D: Scalar>(&self, t: f64, y: &[D]) -> Result<Evaluation<D>, Fault> {
        let n = self.n;
        let zeta = if self.nussbaum {
            y[2 * n]
        } else {
            D::from(0.0)
        };
        self.design
            .evaluate_generic(t, &y[..n], &self.yd(t)[..n + 1], &y[n..2 * n], zeta)
    }

    /// The closed-loop right-hand side; `Err` where the controller or plant faults.
    fn rhs<D: Scalar>(&self, t: f64, y: &[D], dy: &mut [D]) -> Result<(), Fault> {
        let n = self.n;
        let ev = self.eval(t, y)?;
        self.plant.dynamics(t, &y[..n], ev.u, &mut dy[..n]);
        dy[n..2 * n].copy_from_slice(ev.theta_dot());
        if self.nussbaum {
            dy[2 * n] = ev.zeta_dot;
        }
        if dy.iter().any(|v| !v.re().is_finite()) {
            return Err(Fault::NonFinite {
                what: "plant dynamics",
            });
        }
        Ok(())
    }

    /// Sets `x_i = alpha_{i-1}(t1, out) + z_i(t0, y0)` for `i = 2..n` in `out`.
    fn project(&self, t0: f64, y0: &[f64], t1: f64, out: &mut [f64]) -> Result<(), Fault> {
        let ev = self.eval(t0, y0)?;
        self.place(t1, out, ev.z())
    }

    /// The closed-loop state on the ideal manifold at `t`: `z1 = 0` (`x1 = y_d`),
    /// `z_i = 0` (`x_i = alpha_{i-1}`), with the given adaptive state.
    pub fn on_manifold(&self, t: f64, theta: &[f64], zeta: f64) -> Result<Vec<f64>, Fault> {
        let n = self.n;
        let mut y = vec![0.0; self.dim()];
        y[0] = self.yd(t)[0];
        y[n..2 * n].copy_from_slice(&theta[..n]);
        if self.nussbaum {
            y[2 * n] = zeta;
        }
        self.place(t, &mut y, &[0.0; MAXN])?;
        Ok(y)
    }

    /// `du/dx_i` for `i = 1..n` at `(t, y)`, exactly (dual numbers).
    pub fn input_gains(&self, t: f64, y: &[f64]) -> Result<Vec<f64>, Fault> {
        let n = self.n;
        let m = self.dim();
        let mut out = Vec::with_capacity(n);
        let mut yd = [Dual64::from(0.0); 2 * MAXN + 1];
        for i in 0..n {
            for k in 0..m {
                yd[k] = Dual64::new(y[k], if k == i { 1.0 } else { 0.0 });
            }
            out.push(self.eval(t, &yd[..m])?.u.eps);
        }
        Ok(out)
    }

    /// Sets `x_i = alpha_{i-1}(t1, out) + z[i-1]` for `i = 2..n`, in order.
    fn place(&self, t1: f64, out: &mut [f64], z: &[f64]) -> Result<(), Fault> {
        let n = self.n;
        let mut mu = [0.0; MAXN + 1];
        self.design.performance().derivatives(t1, &mut mu[..n + 1]);
        let yd = self.yd(t1);
        let mut v = [0.0; 4 * MAXN + 2];
        for i in 2..=n {
            let m = i - 1;
            for j in 1..=m {
                v[j - 1] = out[j - 1];
                v[3 * m + 1 + j] = out[n + j - 1];
            }
            for j in 0..=m {
                v[m + j] = yd[j];
                v[2 * m + 1 + j] = mu[j];
            }
            let a = self.design.virtual_control(m, &v[..4 * m + 2])?;
            out[i - 1] = a + z[i - 1];
        }
        Ok(())
    }

    fn sample(&self, t: f64, y: &[f64]) -> Result<Sample, Fault> {
        let n = self.n;
        let ev = self.eval(t, y)?;
        let mut s = Sample {
            t,
            x: [0.0; MAXN],
            yd: self.yd(t)[0],
            mu: ev.mu()[0],
            e: ev.e,
            alpha: [0.0; MAXN],
            z: [0.0; MAXN],
            u: ev.u,
            theta: [0.0; MAXN],
            zeta: 0.0,
            nussbaum: 0.0,
        };
        s.x[..n].copy_from_slice(&y[..n]);
        s.alpha[..n - 1].copy_from_slice(ev.alpha());
        s.z[..n].copy_from_slice(ev.z());
        s.theta[..n].copy_from_slice(&y[n..2 * n]);
        if self.nussbaum {
            s.zeta = y[2 * n];
            s.nussbaum = ev.nussbaum;
        }
        // The plant must be finite here too, or the solver would be fed garbage.
        let mut dx = [0.0; MAXN];
        self.plant.dynamics(t, &y[..n], ev.u, &mut dx[..n]);
        if dx[..n].iter().any(|v| !v.is_finite()) {
            return Err(Fault::NonFinite {
                what: "plant dynamics",
            });
        }
        Ok(s)
    }
}

impl<'a, P: Plant, R: Reference> Simulation<'a, P, R> {
    /// A simulation from `x(0) = x0` and the adaptive state `state0`.
    pub fn new(
        design: &'a Design,
        plant: &'a P,
        reference: &'a R,
        x0: &[f64],
        state0: ControllerState,
        options: SimulationOptions,
    ) -> Self {
        Simulation {
            design,
            plant,
            reference,
            x0: x0.to_vec(),
            state0,
            options,
        }
    }

    fn check(&self) -> Result<(), SimulationError> {
        let n = self.design.order();
        if self.plant.order() != n {
            return Err(SimulationError::Order {
                plant: self.plant.order(),
                design: n,
            });
        }
        let o = &self.options;
        let positive = |name: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(SimulationError::Option {
                    name,
                    value: v,
                    expected: "must be a positive finite number",
                })
            }
        };
        positive("t_end", o.t_end)?;
        positive("output_step", o.output_step)?;
        positive("rtol", o.rtol)?;
        positive("atol", o.atol)?;
        positive("newton_tolerance", o.newton_tolerance)?;
        if o.t_end / o.output_step > 1e8 {
            return Err(SimulationError::Option {
                name: "output_step",
                value: o.output_step,
                expected: "gives more than 1e8 output rows",
            });
        }
        let mut yd = [0.0; MAXN + 1];
        self.reference.derivatives(0.0, &mut yd[..n + 1]);
        self.design
            .check_initial(&self.x0, &yd[..n + 1], &self.state0)?;
        Ok(())
    }

    /// Runs the loop to `t_end` or to the first fault. `Err` only when the run cannot start.
    pub fn run(&self) -> Result<Trajectory, SimulationError> {
        self.check()?;
        let n = self.design.order();
        let lp = Loop::new(self.design, self.plant, self.reference);
        let dim = lp.dim();
        let mut y0 = vec![0.0; dim];
        y0[..n].copy_from_slice(&self.x0);
        y0[n..2 * n].copy_from_slice(self.state0.theta());
        if lp.nussbaum {
            y0[2 * n] = self.state0.zeta;
        }
        let o = &self.options;
        let sys = Recording {
            lp: &lp,
            last_fault: RefCell::new(None),
            rhs: Cell::new(0),
            jvp: Cell::new(0),
        };
        let (samples, stop, stats) = match o.method {
            Method::Radau5 => {
                let mut st = RadauStepper {
                    radau: Radau::new(
                        &y0,
                        o.t_end,
                        o.rtol,
                        o.atol,
                        o.newton_tolerance,
                        o.max_steps,
                    ),
                    sys: &sys,
                };
                let (a, b) = drive(&mut st, &lp, &y0, o);
                (a, b, st.stats())
            }
            method => self.run_diffsol(method, &sys, &y0)?,
        };
        let mut options = self.options.clone();
        options.interrupt = None;
        Ok(Trajectory {
            n,
            nussbaum: lp.nussbaum,
            samples,
            stop,
            stats,
            design: self.design.clone(),
            options,
        })
    }

    fn run_diffsol(
        &self,
        method: Method,
        sys: &Recording<'_, '_, P, R>,
        y0: &[f64],
    ) -> Result<(Vec<Sample>, Option<StopReason>, SolverStats), SimulationError> {
        let o = &self.options;
        let dim = y0.len();
        let y0c = y0.to_vec();
        let mut problem = OdeBuilder::<NalgebraMat<f64>>::new()
            .rtol(o.rtol)
            .atol(vec![o.atol; dim])
            .rhs_implicit(
                |y: &[f64], _p: &[f64], t: f64, dy: &mut [f64]| {
                    if System::rhs(sys, t, y, dy).is_err() {
                        dy.fill(f64::NAN);
                    }
                },
                |y: &[f64], _p: &[f64], t: f64, v: &[f64], jv: &mut [f64]| {
                    if sys.jvp(t, y, v, jv).is_err() {
                        jv.fill(f64::NAN);
                    }
                },
            )
            .init(
                move |_p: &[f64], _t: f64, y: &mut [f64]| y.copy_from_slice(&y0c),
                dim,
            )
            .build()
            .map_err(|e| SimulationError::Setup(e.to_string()))?;
        problem.ode_options.max_number_timesteps = o.max_steps;
        problem.ode_options.nonlinear_solver_tolerance = o.newton_tolerance;
        let setup = |e: diffsol::DiffsolError| SimulationError::Setup(e.to_string());
        macro_rules! go {
            ($solver:expr) => {{
                let mut st = DiffsolStepper {
                    solver: $solver.map_err(setup)?,
                    sys,
                    max_steps: o.max_steps,
                    started: false,
                    t_end: o.t_end,
                    _eqn: std::marker::PhantomData,
                };
                let (a, b) = drive(&mut st, sys.lp, y0, o);
                Ok((a, b, st.stats()))
            }};
        }
        match method {
            Method::Bdf => go!(problem.bdf::<NalgebraLU<f64>>()),
            Method::TrBdf2 => go!(problem.tr_bdf2::<NalgebraLU<f64>>()),
            Method::Esdirk34 => go!(problem.esdirk34::<NalgebraLU<f64>>()),
            Method::Radau5 => unreachable!("handled by run"),
        }
    }
}

/// The loop as an ODE system for the integrators, recording why an evaluation failed.
struct Recording<'l, 'a, P: Plant, R: Reference> {
    lp: &'l Loop<'a, P, R>,
    last_fault: RefCell<Option<(f64, Fault)>>,
    rhs: Cell<usize>,
    jvp: Cell<usize>,
}

impl<P: Plant, R: Reference> Recording<'_, '_, P, R> {
    fn record(&self, t: f64, f: Fault) {
        *self.last_fault.borrow_mut() = Some((t, f));
    }

    fn jvp(&self, t: f64, y: &[f64], v: &[f64], jv: &mut [f64]) -> Result<(), ()> {
        self.jvp.set(self.jvp.get() + 1);
        let m = y.len();
        let mut yd = [Dual64::from(0.0); 2 * MAXN + 1];
        for k in 0..m {
            yd[k] = Dual64::new(y[k], v[k]);
        }
        let mut out = [Dual64::from(0.0); 2 * MAXN + 1];
        match self.lp.rhs(t, &yd[..m], &mut out[..m]) {
            Ok(()) => {
                for k in 0..m {
                    jv[k] = out[k].eps;
                }
                Ok(())
            }
            Err(f) => {
                self.record(t, f);
                Err(())
            }
        }
    }

    /// The stop reason after the integrator gave up at `t_prev` with `message`.
    fn failure(&self, t_prev: f64, message: String) -> StopReason {
        match self.last_fault.borrow_mut().take() {
            Some((tf, Fault::NonFinite { what })) => StopReason::NonFinite {
                t: tf,
                what: format!("{what} (solver: {message})"),
            },
            Some((tf, other)) => StopReason::from_fault(tf.max(t_prev), other),
            None => StopReason::SolverFailure { t: t_prev, message },
        }
    }
}

impl<P: Plant, R: Reference> System for Recording<'_, '_, P, R> {
    /// Explicit Euler for `x_1`, `thetahat`, `zeta`; `x_i = alpha_{i-1} + z_i` with the errors
    /// `z_i` kept: the guess stays on the slow manifold of the fast errors.
    fn guess(&self, t: f64, y0: &[f64], f0: &[f64], dt: f64, out: &mut [f64]) {
        for k in 0..y0.len() {
            out[k] = y0[k] + dt * f0[k];
        }
        let _ = self.lp.project(t, y0, t + dt, out);
    }
    fn rhs(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), ()> {
        self.rhs.set(self.rhs.get() + 1);
        self.lp.rhs(t, y, dy).map_err(|f| self.record(t, f))
    }
    fn jacobian(&self, t: f64, y: &[f64], jac: &mut [f64]) -> Result<(), ()> {
        let m = y.len();
        let mut v = [0.0; 2 * MAXN + 1];
        let mut col = [0.0; 2 * MAXN + 1];
        for c in 0..m {
            v[..m].fill(0.0);
            v[c] = 1.0;
            self.jvp(t, y, &v[..m], &mut col[..m])?;
            for r in 0..m {
                jac[r * m + c] = col[r];
            }
        }
        Ok(())
    }
}

/// What `drive` needs of an integrator: accepted steps, the state, dense output.
trait Integrator {
    /// One accepted step; `Ok(true)` when `t_end` is reached.
    fn advance(&mut self) -> Result<bool, StopReason>;
    fn time(&self) -> f64;
    fn state(&self) -> Vec<f64>;
    /// The state at `t` within the last step.
    fn dense(&self, t: f64) -> Option<Vec<f64>>;
    fn clear_fault(&self);
    fn stats(&self) -> SolverStats;
    /// Asks the integrator to land a step on `t` (an output time) if it can.
    fn set_stop(&mut self, _t: f64) {}
}

struct RadauStepper<'s, 'l, 'a, P: Plant, R: Reference> {
    radau: Radau,
    sys: &'s Recording<'l, 'a, P, R>,
}

impl<P: Plant, R: Reference> Integrator for RadauStepper<'_, '_, '_, P, R> {
    fn advance(&mut self) -> Result<bool, StopReason> {
        let t_prev = self.radau.t;
        self.radau.step(self.sys).map_err(|e| match e {
            RadauError::StepLimit => StopReason::StepLimit {
                t: t_prev,
                steps: self.radau.stats.steps,
            },
            RadauError::StepSizeUnderflow { t, h } => {
                match self.sys.last_fault.borrow_mut().take() {
                    // The trial steps kept leaving the admissible set: that is the reason.
                    Some((tf, f)) => StopReason::from_fault(tf.max(t), f),
                    None => StopReason::StepSizeUnderflow { t, h },
                }
            }
        })
    }
    fn time(&self) -> f64 {
        self.radau.t
    }
    fn state(&self) -> Vec<f64> {
        self.radau.y.clone()
    }
    fn dense(&self, t: f64) -> Option<Vec<f64>> {
        self.radau.interpolate(t)
    }
    fn clear_fault(&self) {
        self.sys.last_fault.borrow_mut().take();
    }
    fn set_stop(&mut self, t: f64) {
        self.radau.t_stop = t;
    }
    fn stats(&self) -> SolverStats {
        let s = self.radau.stats;
        SolverStats {
            steps: s.steps,
            rhs_evaluations: self.sys.rhs.get(),
            jvp_evaluations: self.sys.jvp.get(),
            jacobian_evaluations: s.jacobians,
            linear_solver_setups: s.lu,
            error_test_failures: s.rejected,
            newton_failures: s.newton_failures,
        }
    }
}

struct DiffsolStepper<'s, 'l, 'a, 'e, Eqn, S, P: Plant, R: Reference> {
    solver: S,
    sys: &'s Recording<'l, 'a, P, R>,
    max_steps: usize,
    started: bool,
    t_end: f64,
    _eqn: std::marker::PhantomData<&'e Eqn>,
}

impl<'e, Eqn, S, P: Plant, R: Reference> Integrator for DiffsolStepper<'_, '_, '_, 'e, Eqn, S, P, R>
where
    Eqn: OdeEquationsImplicit<T = f64, V = diffsol::NalgebraVec<f64>> + 'e,
    S: OdeSolverMethod<'e, Eqn>,
{
    fn advance(&mut self) -> Result<bool, StopReason> {
        let t_prev = self.solver.state().t;
        if !self.started {
            self.started = true;
            self.solver
                .set_stop_time(self.t_end)
                .map_err(|e| StopReason::SolverFailure {
                    t: 0.0,
                    message: e.to_string(),
                })?;
        }
        match self.solver.step() {
            Ok(OdeSolverStopReason::TstopReached) => Ok(true),
            Ok(_) => Ok(false),
            Err(e) => {
                let steps = self.solver.get_statistics().number_of_steps;
                Err(if steps >= self.max_steps {
                    StopReason::StepLimit { t: t_prev, steps }
                } else {
                    self.sys.failure(t_prev, e.to_string())
                })
            }
        }
    }
    fn time(&self) -> f64 {
        self.solver.state().t
    }
    fn state(&self) -> Vec<f64> {
        self.solver.state().y.clone_as_vec()
    }
    fn dense(&self, t: f64) -> Option<Vec<f64>> {
        self.solver.interpolate(t).ok().map(|v| v.clone_as_vec())
    }
    fn clear_fault(&self) {
        self.sys.last_fault.borrow_mut().take();
    }
    fn stats(&self) -> SolverStats {
        let s = self.solver.get_statistics();
        let dim = self.sys.lp.dim();
        SolverStats {
            steps: s.number_of_steps,
            rhs_evaluations: self.sys.rhs.get(),
            jvp_evaluations: self.sys.jvp.get(),
            jacobian_evaluations: self.sys.jvp.get() / dim,
            linear_solver_setups: s.number_of_linear_solver_setups,
            error_test_failures: s.number_of_error_test_failures,
            newton_failures: s.number_of_nonlinear_solver_fails,
        }
    }
}

/// Locates the first time in `(t_ok, t_bad]` where the loop faults, by bisection on the
/// integrator's dense output (valid over the last step).
fn locate<P: Plant, R: Reference>(
    integ: &dyn Integrator,
    lp: &Loop<'_, P, R>,
    mut t_ok: f64,
    mut t_bad: f64,
    mut fault: Fault,
) -> StopReason {
    for _ in 0..60 {
        if t_bad - t_ok <= 1e-12 * t_bad.abs().max(1.0) {
            break;
        }
        let tm = 0.5 * (t_ok + t_bad);
        let Some(y) = integ.dense(tm) else { break };
        match lp.sample(tm, &y) {
            Ok(_) => t_ok = tm,
            Err(f) => {
                t_bad = tm;
                fault = f;
            }
        }
    }
    StopReason::from_fault(t_bad, fault)
}

/// Steps the integrator to `t_end`, sampling the uniform output grid from its dense output
/// and checking the admissible set after every step.
fn drive<P: Plant, R: Reference>(
    integ: &mut dyn Integrator,
    lp: &Loop<'_, P, R>,
    y0: &[f64],
    o: &SimulationOptions,
) -> (Vec<Sample>, Option<StopReason>) {
    let grid_len = (o.t_end / o.output_step + 1e-9).floor() as usize;
    let grid = |k: usize| -> f64 {
        if k > grid_len {
            o.t_end
        } else {
            (k as f64 * o.output_step).min(o.t_end)
        }
    };
    let last_k = if grid(grid_len) < o.t_end * (1.0 - 1e-12) {
        grid_len + 1
    } else {
        grid_len
    };
    let mut samples = Vec::with_capacity(last_k + 1);
    match lp.sample(0.0, y0) {
        Ok(s) => samples.push(s),
        Err(f) => return (samples, Some(StopReason::from_fault(0.0, f))),
    }
    let mut next_k = 1;
    let mut t_prev = 0.0;
    loop {
        if let Some(flag) = &o.interrupt
            && flag.load(Ordering::Relaxed)
        {
            return (samples, Some(StopReason::Interrupted { t: t_prev }));
        }
        if next_k <= last_k {
            integ.set_stop(grid(next_k));
        }
        let reached_end = match integ.advance() {
            Ok(done) => done,
            Err(reason) => return (samples, Some(reason)),
        };
        let t_new = integ.time();
        let y_new = integ.state();
        let mut t_ok = t_prev;
        while next_k <= last_k && grid(next_k) <= t_new {
            let tg = grid(next_k);
            let y = if tg == t_new {
                y_new.clone()
            } else {
                match integ.dense(tg) {
                    Some(v) => v,
                    None => {
                        return (
                            samples,
                            Some(StopReason::SolverFailure {
                                t: tg,
                                message: "no dense output".into(),
                            }),
                        );
                    }
                }
            };
            match lp.sample(tg, &y) {
                Ok(s) => samples.push(s),
                Err(f) => {
                    let reason = locate(integ, lp, t_ok, tg, f);
                    return (samples, Some(reason));
                }
            }
            t_ok = tg;
            next_k += 1;
        }
        if let Err(f) = lp.sample(t_new, &y_new) {
            let reason = locate(integ, lp, t_ok, t_new, f);
            return (samples, Some(reason));
        }
        integ.clear_fault();
        if reached_end {
            return (samples, None);
        }
        t_prev = t_new;
    }
}

/// Headline metrics of a run, backing the paper's claims.
#[derive(Clone, Debug, PartialEq)]
pub struct Metrics {
    /// Settling time `T0`.
    pub t0: f64,
    /// Final funnel width `muT0`.
    pub mu_t0: f64,
    /// `max |z1|` over samples with `t >= T0` (`None` if the run ended before `T0`).
    pub max_abs_z1_after_t0: Option<f64>,
    /// `|z1| <= muT0` at every sample with `t >= T0` (false if the run ended before `T0`).
    pub settled: bool,
    /// `|z1| < mu` at every sample, and the run did not stop on a funnel exit.
    pub funnel_held: bool,
    /// Per state, `k_ci - max |x_i|`.
    pub constraint_margin: Vec<f64>,
    /// Per virtual control, `k_c(i+1) - max |alpha_i|`.
    pub virtual_control_margin: Vec<f64>,
    /// `max |u|`.
    pub max_abs_u: f64,
    /// `max |u|` over `t >= T0`.
    pub max_abs_u_after_t0: Option<f64>,
}

impl Trajectory {
    /// The metrics of SPEC's claims over the samples computed.
    pub fn metrics(&self) -> Metrics {
        let d = &self.design;
        let n = self.n;
        let t0 = d.performance().t0();
        let mu_t0 = d.performance().mu_t0;
        let after: Vec<&Sample> = self.samples.iter().filter(|s| s.t >= t0).collect();
        let max_after = |f: &dyn Fn(&Sample) -> f64| {
            (!after.is_empty()).then(|| after.iter().map(|s| f(s)).fold(0.0, f64::max))
        };
        let max_abs_z1_after_t0 = max_after(&|s| s.z[0].abs());
        let settled = max_abs_z1_after_t0.is_some_and(|m| m <= mu_t0);
        let funnel_held = self.samples.iter().all(|s| s.z[0].abs() < s.mu)
            && !matches!(self.stop, Some(StopReason::FunnelExit { .. }));
        let constraint_margin = (0..n)
            .map(|i| {
                d.k_c()[i]
                    - self
                        .samples
                        .iter()
                        .map(|s| s.x[i].abs())
                        .fold(0.0, f64::max)
            })
            .collect();
        let virtual_control_margin = (0..n - 1)
            .map(|i| {
                d.k_c()[i + 1]
                    - self
                        .samples
                        .iter()
                        .map(|s| s.alpha[i].abs())
                        .fold(0.0, f64::max)
            })
            .collect();
        Metrics {
            t0,
            mu_t0,
            max_abs_z1_after_t0,
            settled,
            funnel_held,
            constraint_margin,
            virtual_control_margin,
            max_abs_u: self.samples.iter().map(|s| s.u.abs()).fold(0.0, f64::max),
            max_abs_u_after_t0: max_after(&|s| s.u.abs()),
        }
    }
}
