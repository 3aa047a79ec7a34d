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
            Method::Bdf => "bdf",
            Method::TrBdf2 => "tr-bdf2",
            Method::Esdirk34 => "esdirk34",
        }
    }
    /// Parses a scenario-file name.
    pub fn from_name(s: &str) -> Option<Method> {
        match s {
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
            method: Method::Bdf,
            interrupt: None,
        }
    }
}

/// Why a run stopped before `t_end` (SPEC §5). Indices are 1-based.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum StopReason {
    /// `|z1| >= mu(t)`.
    #[error("t = {t}: tracking error left the funnel, |z1| = {z1} >= mu = {mu}")]
    FunnelExit { t: f64, z1: f64, mu: f64 },
    /// `|x_i| >= k_ci`.
    #[error("t = {t}: state constraint breached, |x{index}| = {value} >= k_c{index} = {bound}")]
    StateConstraint {
        t: f64,
        index: usize,
        value: f64,
        bound: f64,
    },
    /// `|alpha_{i-1}| >= k_ci` (`index = i - 1`).
    #[error("t = {t}: |alpha{index}| = {value} >= k_c{} = {bound}", index + 1)]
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
            | StopReason::StepLimit { t, .. }
            | StopReason::Interrupted { t } => *t,
        }
    }
    /// The state or step index concerned, if any.
    pub fn index(&self) -> Option<usize> {
        match self {
            StopReason::StateConstraint { index, .. } | StopReason::VirtualControl { index, .. } => {
                Some(*index)
            }
            _ => None,
        }
    }

    fn from_fault(t: f64, f: Fault) -> StopReason {
        match f {
            Fault::FunnelExit { z1, mu } => StopReason::FunnelExit { t, z1, mu },
            Fault::StateConstraint { index, value, bound } => StopReason::StateConstraint {
                t,
                index,
                value,
                bound,
            },
            Fault::VirtualControl { index, value, bound } => StopReason::VirtualControl {
                t,
                index,
                value,
                bound,
            },
            Fault::NussbaumOverflow { zeta, limit } => StopReason::NussbaumOverflow { t, zeta, limit },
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

/// Controller and plant at one state of the loop, over any scalar.
struct Loop<'a, P: Plant, R: Reference> {
    design: &'a Design,
    plant: &'a P,
    reference: &'a R,
    n: usize,
    nussbaum: bool,
}

impl<P: Plant, R: Reference> Loop<'_, P, R> {
    fn dim(&self) -> usize {
        2 * self.n + usize::from(self.nussbaum)
    }

    fn yd(&self, t: f64) -> [f64; MAXN + 1] {
        let mut yd = [0.0; MAXN + 1];
        self.reference.derivatives(t, &mut yd[..self.n + 1]);
        yd
    }

    fn eval<D: Scalar>(&self, t: f64, y: &[D]) -> Result<Evaluation<D>, Fault> {
        let n = self.n;
        let zeta = if self.nussbaum { y[2 * n] } else { D::from(0.0) };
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
            return Err(Fault::NonFinite { what: "plant dynamics" });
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
            return Err(Fault::NonFinite { what: "plant dynamics" });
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
        self.design.check_initial(&self.x0, &yd[..n + 1], &self.state0)?;
        Ok(())
    }

    /// Runs the loop to `t_end` or to the first fault. `Err` only when the run cannot start.
    pub fn run(&self) -> Result<Trajectory, SimulationError> {
        self.check()?;
        let n = self.design.order();
        let lp = Loop {
            design: self.design,
            plant: self.plant,
            reference: self.reference,
            n,
            nussbaum: self.design.direction() == Direction::Unknown,
        };
        let dim = lp.dim();
        let mut y0 = vec![0.0; dim];
        y0[..n].copy_from_slice(&self.x0);
        y0[n..2 * n].copy_from_slice(self.state0.theta());
        if lp.nussbaum {
            y0[2 * n] = self.state0.zeta;
        }
        let rhs_count = Cell::new(0usize);
        let jvp_count = Cell::new(0usize);
        let last_fault: RefCell<Option<(f64, Fault)>> = RefCell::new(None);
        let o = &self.options;
        let y0c = y0.clone();
        let lpr = &lp;
        let mut problem = OdeBuilder::<NalgebraMat<f64>>::new()
            .rtol(o.rtol)
            .atol(vec![o.atol; dim])
            .rhs_implicit(
                |y: &[f64], _p: &[f64], t: f64, dy: &mut [f64]| {
                    rhs_count.set(rhs_count.get() + 1);
                    if let Err(f) = lpr.rhs(t, y, dy) {
                        dy.fill(f64::NAN);
                        *last_fault.borrow_mut() = Some((t, f));
                    }
                },
                |y: &[f64], _p: &[f64], t: f64, v: &[f64], jv: &mut [f64]| {
                    jvp_count.set(jvp_count.get() + 1);
                    let mut yd = [Dual64::from(0.0); 2 * MAXN + 1];
                    for k in 0..y.len() {
                        yd[k] = Dual64::new(y[k], v[k]);
                    }
                    let mut out = [Dual64::from(0.0); 2 * MAXN + 1];
                    match lpr.rhs(t, &yd[..y.len()], &mut out[..y.len()]) {
                        Ok(()) => {
                            for k in 0..y.len() {
                                jv[k] = out[k].eps;
                            }
                        }
                        Err(_) => jv.fill(f64::NAN),
                    }
                },
            )
            .init(move |_p: &[f64], _t: f64, y: &mut [f64]| y.copy_from_slice(&y0c), dim)
            .build()
            .map_err(|e| SimulationError::Setup(e.to_string()))?;
        problem.ode_options.max_number_timesteps = o.max_steps;
        problem.ode_options.nonlinear_solver_tolerance = o.newton_tolerance;
        let result = match o.method {
            Method::Bdf => {
                let s = problem
                    .bdf::<NalgebraLU<f64>>()
                    .map_err(|e| SimulationError::Setup(e.to_string()))?;
                drive(s, &lp, &y0, o, &last_fault)
            }
            Method::TrBdf2 => {
                let s = problem
                    .tr_bdf2::<NalgebraLU<f64>>()
                    .map_err(|e| SimulationError::Setup(e.to_string()))?;
                drive(s, &lp, &y0, o, &last_fault)
            }
            Method::Esdirk34 => {
                let s = problem
                    .esdirk34::<NalgebraLU<f64>>()
                    .map_err(|e| SimulationError::Setup(e.to_string()))?;
                drive(s, &lp, &y0, o, &last_fault)
            }
        };
        let (samples, stop, solver_stats) = result;
        let stats = SolverStats {
            steps: solver_stats.number_of_steps,
            rhs_evaluations: rhs_count.get(),
            jvp_evaluations: jvp_count.get(),
            jacobian_evaluations: jvp_count.get() / dim,
            linear_solver_setups: solver_stats.number_of_linear_solver_setups,
            error_test_failures: solver_stats.number_of_error_test_failures,
            newton_failures: solver_stats.number_of_nonlinear_solver_fails,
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
}

/// Locates the first time in `(t_ok, t_bad]` where the loop faults, by bisection on the
/// solver's interpolant (valid over the last step).
fn locate<'a, Eqn, S, P: Plant, R: Reference>(
    solver: &S,
    lp: &Loop<'_, P, R>,
    mut t_ok: f64,
    mut t_bad: f64,
    mut fault: Fault,
) -> StopReason
where
    Eqn: OdeEquationsImplicit<T = f64> + 'a,
    S: OdeSolverMethod<'a, Eqn>,
{
    for _ in 0..60 {
        if t_bad - t_ok <= 1e-12 * t_bad.abs().max(1.0) {
            break;
        }
        let tm = 0.5 * (t_ok + t_bad);
        let Ok(y) = solver.interpolate(tm) else { break };
        match lp.sample(tm, &y.clone_as_vec()) {
            Ok(_) => t_ok = tm,
            Err(f) => {
                t_bad = tm;
                fault = f;
            }
        }
    }
    StopReason::from_fault(t_bad, fault)
}

type DriveResult = (Vec<Sample>, Option<StopReason>, diffsol::ode_solver::OdeSolverStatistics);

fn drive<'a, Eqn, S, P: Plant, R: Reference>(
    mut solver: S,
    lp: &Loop<'_, P, R>,
    y0: &[f64],
    o: &SimulationOptions,
    last_fault: &RefCell<Option<(f64, Fault)>>,
) -> DriveResult
where
    Eqn: OdeEquationsImplicit<T = f64, V = diffsol::NalgebraVec<f64>> + 'a,
    S: OdeSolverMethod<'a, Eqn>,
{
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
    let stats = |s: &S| s.get_statistics().clone();
    match lp.sample(0.0, y0) {
        Ok(s) => samples.push(s),
        Err(f) => {
            let st = stats(&solver);
            return (samples, Some(StopReason::from_fault(0.0, f)), st);
        }
    }
    let mut next_k = 1;
    if let Err(e) = solver.set_stop_time(o.t_end) {
        let st = stats(&solver);
        return (
            samples,
            Some(StopReason::SolverFailure {
                t: 0.0,
                message: e.to_string(),
            }),
            st,
        );
    }
    let mut t_prev = 0.0;
    loop {
        if let Some(flag) = &o.interrupt {
            if flag.load(Ordering::Relaxed) {
                let st = stats(&solver);
                return (samples, Some(StopReason::Interrupted { t: t_prev }), st);
            }
        }
        let res = solver.step();
        let st = solver.state();
        let t_new = st.t;
        let reached_end = match res {
            Ok(OdeSolverStopReason::TstopReached) => true,
            Ok(_) => false,
            Err(e) => {
                let steps = solver.get_statistics().number_of_steps;
                let reason = if steps >= o.max_steps {
                    StopReason::StepLimit { t: t_prev, steps }
                } else if let Some((tf, f)) = last_fault.borrow_mut().take() {
                    // The solver gave up because every trial step left the admissible set.
                    match f {
                        Fault::NonFinite { what } => StopReason::NonFinite {
                            t: tf,
                            what: format!("{what} (solver: {e})"),
                        },
                        other => StopReason::from_fault(tf.max(t_prev), other),
                    }
                } else {
                    StopReason::SolverFailure {
                        t: t_prev,
                        message: e.to_string(),
                    }
                };
                let s = stats(&solver);
                return (samples, Some(reason), s);
            }
        };
        let y_new = st.y.clone_as_vec();
        // Output grid points inside the step just taken.
        let mut t_ok = t_prev;
        while next_k <= last_k && grid(next_k) <= t_new {
            let tg = grid(next_k);
            let y = if tg == t_new {
                y_new.clone()
            } else {
                match solver.interpolate(tg) {
                    Ok(v) => v.clone_as_vec(),
                    Err(e) => {
                        let s = stats(&solver);
                        return (
                            samples,
                            Some(StopReason::SolverFailure {
                                t: tg,
                                message: e.to_string(),
                            }),
                            s,
                        );
                    }
                }
            };
            match lp.sample(tg, &y) {
                Ok(s) => samples.push(s),
                Err(f) => {
                    let reason = locate(&solver, lp, t_ok, tg, f);
                    let s = stats(&solver);
                    return (samples, Some(reason), s);
                }
            }
            t_ok = tg;
            next_k += 1;
        }
        if let Err(f) = lp.sample(t_new, &y_new) {
            let reason = locate(&solver, lp, t_ok, t_new, f);
            let s = stats(&solver);
            return (samples, Some(reason), s);
        }
        last_fault.borrow_mut().take();
        if reached_end {
            let s = stats(&solver);
            return (samples, None, s);
        }
        t_prev = t_new;
    }
}
