//! How a run ended: the [`StopReason`] of a run that stopped, the [`SimulationError`] of one
//! that could not start, the integrator's [`SolverStats`] and the estimate of the error of `u`
//! along the run ([`UErrorEstimate`]).

use super::*;

/// Why a run stopped before `t_end` (docs/method.md §5). Indices are 1-based.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum StopReason {
    /// The closed loop left the controller's domain (docs/method.md §5): the funnel, a state or
    /// virtual-control constraint, the Nussbaum gain's range, or a non-finite value; located
    /// at the crossing.
    #[error("t = {t}: {fault}")]
    Fault { t: f64, fault: Fault },
    /// The integrator could not give what the run needs: no dense output at an output row, or
    /// (with the `diffsol` feature) an error of diffsol's solver, whose message is kept. A
    /// step size that underflows is [`StopReason::StepSizeUnderflow`].
    #[error("t = {t}: solver failure: {message}")]
    SolverFailure { t: f64, message: String },
    /// The step size fell below what f64 time can resolve; `u` is the control input at the
    /// last accepted point where it could be evaluated (a first clue: a `u` of 1e18 says the
    /// design, not the integrator, is at fault).
    #[error(
        "t = {t}: step size underflow (h = {h:e}){}: the loop changes faster than the integrator can resolve",
        at_u(*.u)
    )]
    StepSizeUnderflow { t: f64, h: f64, u: Option<f64> },
    /// The step size collapsed where the plant's input gain `g_n = df_n/du` vanishes.
    #[error(
        "t = {t}: control authority is lost: g_n = df_n/du = {gain:e} at u = {u:e} (the plant no longer responds to u; the steps collapsed)"
    )]
    ControlAuthorityLost { t: f64, gain: f64, u: f64 },
    /// The step limit was reached.
    #[error("t = {t}: step limit of {steps} accepted steps reached")]
    StepLimit { t: f64, steps: usize },
    /// Stopped from outside.
    #[error("t = {t}: interrupted")]
    Interrupted { t: f64 },
    /// A sampled run's controller could not be evaluated at the measured state (noise or
    /// quantization put it outside the admissible set, while the true state was inside).
    #[error("t = {t}: the controller cannot be evaluated at the measured state: {fault}")]
    MeasuredState { t: f64, fault: Fault },
}

impl StopReason {
    /// Stable machine-readable name (used in `summary.json`).
    pub fn kind(&self) -> &'static str {
        match self {
            StopReason::Fault { fault, .. } => match fault {
                Fault::FunnelExit { .. } => "funnel_exit",
                Fault::StateConstraint { .. } => "state_constraint",
                Fault::VirtualControl { .. } => "virtual_control_constraint",
                Fault::NussbaumOverflow { .. } => "nussbaum_overflow",
                Fault::NonFinite { .. } | Fault::Length { .. } => "non_finite",
            },
            StopReason::SolverFailure { .. } => "solver_failure",
            StopReason::StepSizeUnderflow { .. } => "step_size_underflow",
            StopReason::ControlAuthorityLost { .. } => "control_authority_lost",
            StopReason::StepLimit { .. } => "step_limit",
            StopReason::Interrupted { .. } => "interrupted",
            StopReason::MeasuredState { .. } => "measured_state",
        }
    }
    /// Time of the stop.
    pub fn t(&self) -> f64 {
        match self {
            StopReason::Fault { t, .. }
            | StopReason::SolverFailure { t, .. }
            | StopReason::StepSizeUnderflow { t, .. }
            | StopReason::ControlAuthorityLost { t, .. }
            | StopReason::StepLimit { t, .. }
            | StopReason::MeasuredState { t, .. }
            | StopReason::Interrupted { t } => *t,
        }
    }
    /// The state or step index concerned, if any.
    pub fn index(&self) -> Option<usize> {
        match self {
            StopReason::Fault { fault, .. } | StopReason::MeasuredState { fault, .. } => {
                match fault {
                    Fault::StateConstraint { index, .. } | Fault::VirtualControl { index, .. } => {
                        Some(*index)
                    }
                    _ => None,
                }
            }
            _ => None,
        }
    }

    pub(super) fn from_fault(t: f64, fault: Fault) -> StopReason {
        StopReason::Fault { t, fault }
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
    #[error(transparent)]
    Option(#[from] OptionError),
    /// The method is one of diffsol's and this build does not have the `diffsol` feature.
    #[error("simulation.method = \"{0}\" needs ftafc built with the `diffsol` cargo feature")]
    MethodUnavailable(&'static str),
    /// diffsol could not set up its solver (its error's message: `DiffsolError` is neither
    /// `Clone` nor `PartialEq`, which this error is).
    #[cfg(feature = "diffsol")]
    #[error("diffsol could not set up its solver: {0}")]
    Diffsol(String),
    /// A sampled-data setting is out of range.
    #[error(transparent)]
    Implementation(#[from] crate::sim::implementation::ImplementationError),
}

/// Solver statistics of a run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SolverStats {
    /// Accepted steps.
    pub steps: usize,
    /// Right-hand side evaluations.
    pub rhs_evaluations: usize,
    /// Jacobian-vector products (diffsol's methods; each is one dual-number evaluation).
    pub jvp_evaluations: usize,
    /// Full Jacobians formed.
    pub jacobian_evaluations: usize,
    /// LU factorisations.
    pub linear_solver_setups: usize,
    /// Rejected steps (local error test).
    pub error_test_failures: usize,
    /// Newton convergence failures.
    pub newton_failures: usize,
    /// Newton iterations (Radau IIA only).
    pub newton_iterations: usize,
}

/// An estimate of the error in `u` along the run: the integrator's local error estimate of
/// each accepted step projected through the exact `du/dw` (docs/method.md §5a). For the stiff errors
/// `z_i`, whose global error is their local error, this is the error with which `u` is known.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UErrorEstimate {
    /// Largest over the run.
    pub max: f64,
    /// Largest over `t >= T0` (`None` if the run ended before `T0`).
    pub max_after_t0: Option<f64>,
    /// `max u - min u` over `t >= T0`.
    pub range_after_t0: Option<f64>,
}

impl UErrorEstimate {
    /// Share of the range of `u` after `T0` that the estimate amounts to (`None` before `T0`).
    pub fn relative_after_t0(&self) -> Option<f64> {
        match (self.max_after_t0, self.range_after_t0) {
            (Some(e), Some(r)) if r > 0.0 => Some(e / r),
            (Some(e), Some(_)) => Some(if e > 0.0 { f64::INFINITY } else { 0.0 }),
            _ => None,
        }
    }
    /// Whether `u` after `T0` is resolved to 1 % of its range (`None` before `T0`).
    pub fn resolved(&self) -> Option<bool> {
        self.relative_after_t0().map(|r| r <= 0.01)
    }
}

/// ` where u = ...` of a step size underflow, when `u` is known.
fn at_u(u: Option<f64>) -> String {
    u.map_or(String::new(), |u| format!(" where u = {u:.4e}"))
}
