//! Closed loop of plant and controller (docs/method.md §5), integrated by this crate's Radau IIA method
//! (or, for comparison and with the `diffsol` feature, diffsol's BDF and SDIRK methods) with
//! exact Jacobians from num-dual.
//!
//! Two formulations of the same loop:
//! - [`ErrorLoop`] (default): backstepping error coordinates
//!   `w = (x_1, z_2..z_n, thetahat, zeta)` (docs/method.md §5a). The fast errors `z_i` are states of
//!   their own, so their tolerances can be set by what they do to `u`: the absolute tolerance of
//!   `z_i` is `min(atol, U_TOLERANCE (atol + rtol |u|) / |du/dz_i|)`, which holds the local
//!   error of `u` to [`U_TOLERANCE`] times the `atol + rtol |x|` rule of the states.
//! - [`ClosedLoop`]: the plant's coordinates `[x, thetahat, zeta]`, the paper's formulation.
//!
//! A run stops with a [`StopReason`] and keeps the trajectory computed so far when
//! `|z1| >= mu(t)`, `|x_i| >= k_ci`, `|alpha_{i-1}| >= k_ci`, or a value stops being finite,
//! judged on the accepted trajectory only: the time of the fault is located by bisection on the
//! integrator's dense output, and the last admissible point is the last row. The metrics cover
//! every accepted step and the stop, not only the output rows.

#[cfg(feature = "diffsol")]
mod diffsol_adapter;
mod error_form;
pub(crate) mod sampled;
mod state_form;

pub use error_form::ErrorLoop;
pub use sampled::{PLANT_ATOL, PLANT_RTOL, SampledStats};
pub use state_form::ClosedLoop;

use crate::controller::design::{Design, DesignError};
use crate::controller::{ControllerState, Evaluation, Fault, FaultAt};
use crate::model::plant::Plant;
use crate::model::reference::Reference;
use crate::scalar::MAX_ORDER;
use crate::scalar::Scalar;
use crate::sim::implementation::Implementation;
use crate::sim::radau::{Failure, Radau, RadauError, System};
use num_dual::Dual64;
use std::cell::{Cell, RefCell};
use std::sync::atomic::{AtomicBool, Ordering};
use thiserror::Error;

const MAXN: usize = MAX_ORDER;

/// In error coordinates the local error of `u` is held to `U_TOLERANCE (atol + rtol |u|)`
/// through the tolerances of the `z_i`. Measured at the default tolerances against error-form
/// runs at rtol 1e-10 (Example 1) and 1e-9 (Example 2), the largest error of `u` after `T0` over
/// every row as a share of its range, and the steps: 300 gives 2.9e-4 / 1.3e-4 in 1058 / 1033
/// steps (99 % of the rows within 7.8e-5 / 9.1e-5); 200 gives 2.2e-4 / 8.7e-5 in 1143 / 1143;
/// 100 gives 6.5e-5 / 1.4e-4 in 1370 / 1376. The third-order example: 7.6e-4 at 300 and 7.0e-4 at
/// 100, from single rows inside long steps (99 % within 2.3e-4 and 1.4e-4). Before Newton's
/// first ratio stopped counting as divergence (see the integrator), 1000 had given 9.2e-4 /
/// 8.0e-4.
pub const U_TOLERANCE: f64 = 300.0;

/// No scaled tolerance (of a `z_i`) goes below `ROUNDING_FLOOR` times the rounding floor of its
/// component:
/// `eps sum_j |J_kj| |y_j| / |J_kk|`, what rounding the other components (each by `eps |y_j|`)
/// moves the component's fast equilibrium by. A `z_i` slaved to `x_1` through a large gain
/// cannot be computed more finely than that; a tolerance near it makes the error estimate sit
/// at a noise floor of about 1 whatever the step, and the steps collapse (Example 2 at rtol
/// 1e-10: 641365 steps).
pub(crate) const ROUNDING_FLOOR: f64 = 100.0;

/// The rounding floor of component `k` at `y` for the row-major `m x m` Jacobian `jac`:
/// [`ROUNDING_FLOOR`] `eps sum_j |J_kj| |y_j| / |J_kk|` (0 where `J_kk` vanishes).
pub(crate) fn rounding_floor(jac: &[f64], y: &[f64], k: usize) -> f64 {
    let m = y.len();
    let row = &jac[k * m..(k + 1) * m];
    let diag = row[k].abs();
    let spread: f64 = row.iter().zip(y).map(|(j, v)| (j * v).abs()).sum();
    if crate::value::is_positive(diag) {
        ROUNDING_FLOOR * f64::EPSILON * spread / diag
    } else {
        0.0
    }
}

/// Most output rows a run may have (`t_end / output_step`): a run keeps its rows in memory
/// and writes them as CSV and figures, about [`BYTES_PER_ROW`] each, so 5e6 rows need about
/// 4.4 GB; beyond, a run is refused before it starts rather than failing an allocation.
pub const MAX_ROWS: f64 = 5e6;

/// Memory a run needs per output row (the row, its CSV text and the figures' points), for the
/// messages of [`MAX_ROWS`].
pub const BYTES_PER_ROW: f64 = 870.0;

/// Smallest relative tolerance accepted: below it the error test asks for more than f64
/// resolves.
pub const MIN_RTOL: f64 = 1e-14;

/// What watches a run from outside: asked at every evaluation of the loop whether to stop
/// (the run then ends with [`StopReason::Interrupted`], keeping what it computed), and told
/// after every accepted step how far the run has come. A command line's Ctrl-C, a sweep's
/// cancel button and a Python thread all observe runs this way ([`Simulation::observed`]).
pub trait Observer: Sync {
    /// Whether the run should stop now.
    fn should_stop(&self) -> bool {
        false
    }
    /// The run has reached time `t` of `t_end`.
    fn progress(&self, _t: f64, _t_end: f64) {}
}

/// A flag set from outside (a signal handler, another thread) stops the run.
impl Observer for AtomicBool {
    fn should_stop(&self) -> bool {
        self.load(Ordering::Relaxed)
    }
}

/// The implicit integration method.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Radau IIA of order 5 with full Newton (this crate's `sim::radau` module; default).
    Radau5,
    /// diffsol's variable-order BDF (orders 1-5).
    Bdf,
    /// diffsol's TR-BDF2 (L-stable, order 2 SDIRK).
    TrBdf2,
    /// diffsol's ESDIRK34 (L-stable, order 3).
    Esdirk34,
}

impl Method {
    /// Whether this build has the method: Radau IIA always, diffsol's methods with the
    /// `diffsol` cargo feature.
    pub fn available(self) -> bool {
        self == Method::Radau5 || cfg!(feature = "diffsol")
    }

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

/// The coordinates the loop is integrated in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Coordinates {
    /// Backstepping error coordinates `w = (x_1, z_2..z_n, thetahat, zeta)` (docs/method.md §5a; default).
    Error,
    /// The plant's coordinates `[x, thetahat, zeta]` (docs/method.md §5).
    State,
}

impl Coordinates {
    /// Name used in scenario files.
    pub fn name(self) -> &'static str {
        match self {
            Coordinates::Error => "error",
            Coordinates::State => "state",
        }
    }
    /// Parses a scenario-file name.
    pub fn from_name(s: &str) -> Option<Coordinates> {
        match s {
            "error" => Some(Coordinates::Error),
            "state" => Some(Coordinates::State),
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
    /// Absolute tolerance (default 1e-8); for the errors `z_i` of the error coordinates it is
    /// tightened to `U_TOLERANCE (atol + rtol |u|) / |du/dz_i|` where that is smaller.
    pub atol: f64,
    /// Largest number of accepted steps before the run stops.
    pub max_steps: usize,
    /// Newton stops when its estimated remaining error is below this fraction of the error
    /// tolerance (default 0.01).
    pub newton_tolerance: f64,
    /// Integration method.
    pub method: Method,
    /// Coordinates of the integration (default [`Coordinates::Error`]).
    pub coordinates: Coordinates,
    /// A sampled-data implementation of the controller (docs/method.md §5b); `None`: continuous time.
    pub implementation: Option<Implementation>,
}

impl SimulationOptions {
    /// The number of output rows the settings ask for, `t_end / output_step` (checked against
    /// [`MAX_ROWS`] by the simulation and, at the key that sets it, by the scenario file).
    pub fn output_rows(&self) -> f64 {
        self.t_end / self.output_step
    }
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
            coordinates: Coordinates::Error,
            implementation: None,
        }
    }
}

/// Why a run stopped before `t_end` (docs/method.md §5). Indices are 1-based.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum StopReason {
    /// The closed loop left the controller's domain (docs/method.md §5): the funnel, a state or
    /// virtual-control constraint, the Nussbaum gain's range, or a non-finite value; located
    /// at the crossing.
    #[error("t = {t}: {fault}")]
    Fault { t: f64, fault: Fault },
    /// The solver failed (step size underflow, repeated Newton failures, ...).
    #[error("t = {t}: solver failure: {message}")]
    SolverFailure { t: f64, message: String },
    /// The step size fell below what f64 time can resolve.
    #[error(
        "t = {t}: step size underflow (h = {h:e}): the loop changes faster than the integrator can resolve"
    )]
    StepSizeUnderflow { t: f64, h: f64 },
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

    fn from_fault(t: f64, fault: Fault) -> StopReason {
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
    #[error("simulation option {name} = {value}: {expected}")]
    Option {
        name: &'static str,
        value: f64,
        expected: &'static str,
    },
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
    /// Control input `u` (of a sampled run: as applied, held and limited).
    pub u: f64,
    /// The controller's command (of a sampled run: computed at the last sample; else `u`).
    pub u_cmd: f64,
    /// The measured state (of a sampled run: at the last sample; else `x`).
    pub xm: [f64; MAXN],
    /// Adaptive parameters `thetahat_1..thetahat_n`.
    pub theta: [f64; MAXN],
    /// Nussbaum argument `zeta` (0 for a known direction).
    pub zeta: f64,
    /// Nussbaum gain `N(zeta)` (0 for a known direction).
    pub nussbaum: f64,
}

impl Sample {
    /// A sample of the controller output `ev` at the plant state `x` (adaptive state left 0).
    fn from_evaluation(t: f64, yd: f64, x: &[f64], ev: &Evaluation<f64>) -> Sample {
        let n = ev.order();
        let mut s = Sample {
            t,
            x: [0.0; MAXN],
            yd,
            mu: ev.mu()[0],
            e: ev.e,
            alpha: [0.0; MAXN],
            z: [0.0; MAXN],
            u: ev.u,
            u_cmd: ev.u,
            xm: [0.0; MAXN],
            theta: [0.0; MAXN],
            zeta: 0.0,
            nussbaum: ev.nussbaum,
        };
        s.x[..n].copy_from_slice(&x[..n]);
        s.xm[..n].copy_from_slice(&x[..n]);
        s.alpha[..n - 1].copy_from_slice(ev.alpha());
        s.z[..n].copy_from_slice(ev.z());
        s
    }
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

/// Extremes over every point the run computed (output rows, accepted steps, the stop).
#[derive(Clone, Debug, PartialEq)]
pub struct Extremes {
    /// `max |x_i|`; a breached constraint counts with the breaching value.
    pub max_abs_x: [f64; MAXN],
    /// `max |alpha_i|`; likewise.
    pub max_abs_alpha: [f64; MAXN],
    /// `max |u|`.
    pub max_abs_u: f64,
    /// `max |u|` over `t >= T0`.
    pub max_abs_u_after_t0: Option<f64>,
    /// `max |z1|` over `t >= T0`.
    pub max_abs_z1_after_t0: Option<f64>,
    /// `min u`, `max u` over `t >= T0`.
    pub u_after_t0: Option<(f64, f64)>,
    /// `|z1| < mu` at every point.
    pub funnel_held: bool,
    /// Last time reached on the accepted trajectory.
    pub t_last: f64,
    /// `max |u_cmd|`: the controller's command before the actuator (of a continuous run, `u`).
    pub max_abs_u_cmd: f64,
    /// Total variation of `u` over `t >= T0`: the sum of `|u(t_j) - u(t_{j-1})|` over the
    /// points computed (output rows and accepted steps; of a sampled run, every sample).
    pub u_variation_after_t0: f64,
    /// `integral of |z1| dt` over `t >= T0`, by the trapezoidal rule over the points computed.
    pub iae_after_t0: f64,
    /// The last point that entered the integrals: `(t, |z1|)` and `u`.
    last_z1: Option<(f64, f64)>,
    last_u: Option<f64>,
}

impl Extremes {
    fn new() -> Self {
        Extremes {
            max_abs_x: [0.0; MAXN],
            max_abs_alpha: [0.0; MAXN],
            max_abs_u: 0.0,
            max_abs_u_after_t0: None,
            max_abs_z1_after_t0: None,
            u_after_t0: None,
            funnel_held: true,
            t_last: 0.0,
            max_abs_u_cmd: 0.0,
            u_variation_after_t0: 0.0,
            iae_after_t0: 0.0,
            last_z1: None,
            last_u: None,
        }
    }

    fn observe(&mut self, s: &Sample, n: usize, t0: f64) {
        self.observe_point(s.t, &s.x[..n], s.z[0], s.mu, t0);
        for i in 0..n - 1 {
            self.max_abs_alpha[i] = self.max_abs_alpha[i].max(s.alpha[i].abs());
        }
        self.max_abs_u = self.max_abs_u.max(s.u.abs());
        self.max_abs_u_cmd = self.max_abs_u_cmd.max(s.u_cmd.abs());
        if let Some(prev) = self.last_u
            && s.t >= t0
        {
            self.u_variation_after_t0 += (s.u - prev).abs();
        }
        self.last_u = Some(s.u);
        if s.t >= t0 {
            let v = s.u.abs();
            self.max_abs_u_after_t0 = Some(self.max_abs_u_after_t0.map_or(v, |m| m.max(v)));
            self.u_after_t0 = Some(match self.u_after_t0 {
                None => (s.u, s.u),
                Some((a, b)) => (a.min(s.u), b.max(s.u)),
            });
        }
    }

    /// A point where only the plant state was checked (a sampled run between samples).
    fn observe_point(&mut self, t: f64, x: &[f64], z1: f64, mu: f64, t0: f64) {
        for (m, v) in self.max_abs_x.iter_mut().zip(x) {
            *m = m.max(v.abs());
        }
        if !(z1.abs() < mu) {
            self.funnel_held = false;
        }
        if t >= t0 {
            self.max_abs_z1_after_t0 = Some(
                self.max_abs_z1_after_t0
                    .map_or(z1.abs(), |m| m.max(z1.abs())),
            );
        }
        // The points of a run come in time order; a point seen twice adds nothing.
        if let Some((tp, ap)) = self.last_z1 {
            let lo = tp.max(t0);
            if t > lo {
                self.iae_after_t0 += (t - lo) * 0.5 * (ap + z1.abs());
            }
        }
        if self.last_z1.is_none_or(|(tp, _)| t >= tp) {
            self.last_z1 = Some((t, z1.abs()));
        }
        self.t_last = self.t_last.max(t);
    }

    /// Folds the breaching value of a stop into the extremes.
    fn observe_stop(&mut self, r: &StopReason) {
        match *r {
            StopReason::Fault {
                fault: Fault::StateConstraint { index, value, .. },
                ..
            } => {
                self.max_abs_x[index - 1] = self.max_abs_x[index - 1].max(value.abs());
            }
            StopReason::Fault {
                fault: Fault::VirtualControl { index, value, .. },
                ..
            } => {
                self.max_abs_alpha[index - 1] = self.max_abs_alpha[index - 1].max(value.abs());
            }
            StopReason::Fault {
                fault: Fault::FunnelExit { .. },
                ..
            } => self.funnel_held = false,
            _ => {}
        }
    }
}

/// How long after `T0` a run must have gone on before it may be called settled: one tenth of
/// `T0`, at least 0.5 s.
pub fn settle_window(t0: f64) -> f64 {
    (0.1 * t0).max(0.5)
}

/// The result of a run: the samples on the output grid, why it stopped (if it did), and the
/// parameters that produced it.
#[derive(Clone, Debug)]
pub struct Trajectory {
    /// Plant order.
    pub n: usize,
    /// Whether the Nussbaum controller ran (columns `zeta, N`).
    pub nussbaum: bool,
    /// Samples on the output grid up to the stop; a stopped run ends with its last admissible
    /// point.
    pub samples: Vec<Sample>,
    /// `None` when the run reached `t_end`.
    pub stop: Option<StopReason>,
    /// Solver statistics.
    pub stats: SolverStats,
    /// Extremes over every point computed.
    pub extremes: Extremes,
    /// The estimated error of `u` (Radau IIA only).
    pub u_error: Option<UErrorEstimate>,
    /// Counters of a sampled run (`None` in continuous time).
    pub sampled: Option<SampledStats>,
    /// The design used.
    pub design: Design,
    /// The options used.
    pub options: SimulationOptions,
}

impl Trajectory {
    /// Whether the run reached `t_end`.
    pub fn completed(&self) -> bool {
        self.stop.is_none()
    }

    /// Whether the run reached `t_end` with the funnel and every constraint held (the
    /// criterion of [`crate::sim::implementation::largest_sample_time`]).
    pub fn held(&self) -> bool {
        let m = self.metrics();
        self.completed()
            && m.funnel_held
            && m.constraint_margin.iter().all(|&v| v > 0.0)
            && m.virtual_control_margin.iter().all(|&v| v > 0.0)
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
    observer: Option<&'a dyn Observer>,
}

/// The plant's rates `x' = f(t, x, u) + d(t)`, `Err` when one is not finite.
fn plant_rates<P: Plant, D: Scalar>(
    plant: &P,
    t: f64,
    x: &[D],
    u: D,
    dx: &mut [D],
) -> Result<(), Fault> {
    let mut d = [0.0; MAXN];
    plant.disturbance(t, &mut d[..x.len()]);
    plant_rates_with(plant, t, x, u, &d, dx)
}

/// [`plant_rates`] with the disturbance `d(t)` given ([`Plant::dynamics_with`]).
fn plant_rates_with<P: Plant, D: Scalar>(
    plant: &P,
    t: f64,
    x: &[D],
    u: D,
    d: &[f64; MAXN],
    dx: &mut [D],
) -> Result<(), Fault> {
    plant.dynamics_with(t, x, u, d, dx);
    if dx.iter().any(|v| !v.re().is_finite()) {
        return Err(Fault::NonFinite {
            what: "plant dynamics",
        });
    }
    Ok(())
}

/// `g_n = df_n/du` of `plant` at `(t, x, u)`, exactly (one dual evaluation).
pub(crate) fn input_gain<P: Plant>(plant: &P, t: f64, x: &[f64], u: f64) -> f64 {
    let n = plant.order();
    // x and u together, moving along u.
    let mut xu = [0.0; MAXN + 1];
    xu[..n].copy_from_slice(&x[..n]);
    xu[n] = u;
    let mut d = [Dual64::from(0.0); MAXN + 1];
    crate::scalar::seed::unit(&xu[..=n], n, &mut d[..=n]);
    let mut dx = [Dual64::from(0.0); MAXN];
    plant.f(t, &d[..n], d[n], &mut dx[..n]);
    dx[n - 1].eps
}

/// Below this `|g_n|` the plant no longer responds to `u` (docs/method.md §1, Assumption 1 fails).
pub const LOST_AUTHORITY: f64 = 1e-8;

/// A formulation of the loop as an ODE `y' = F(t, y)` for the integrators.
pub(crate) trait Form {
    fn dim(&self) -> usize;
    fn order(&self) -> usize;
    fn nussbaum(&self) -> bool;
    fn rhs(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), Fault>;
    /// The Jacobian (row-major) and `du/dy`; returns `u`.
    fn jacobian_u(&self, t: f64, y: &[f64], jac: &mut [f64], du: &mut [f64]) -> Result<f64, Fault>;
    /// `F` over forward-mode dual numbers (for diffsol's Jacobian-vector products).
    #[cfg(feature = "diffsol")]
    fn rhs_dual(&self, t: f64, y: &[Dual64], dy: &mut [Dual64]) -> Result<(), Fault>;
    /// `J v` by one evaluation of [`Form::rhs_dual`] seeded in the direction `v`.
    #[cfg(feature = "diffsol")]
    fn jvp(&self, t: f64, y: &[f64], v: &[f64], jv: &mut [f64]) -> Result<(), Fault> {
        let m = y.len();
        let mut yd = [Dual64::from(0.0); 2 * MAXN + 1];
        crate::scalar::seed::direction(&y[..m], &v[..m], &mut yd[..m]);
        let mut out = [Dual64::from(0.0); 2 * MAXN + 1];
        self.rhs_dual(t, &yd[..m], &mut out[..m])?;
        for k in 0..m {
            jv[k] = out[k].eps;
        }
        Ok(())
    }
    /// A starting guess for Newton (`false`: extrapolate the last step).
    fn guess(&self, _t: f64, _y0: &[f64], _f0: &[f64], _dt: f64, _out: &mut [f64]) -> bool {
        false
    }
    /// Whether component `k`'s absolute tolerance is scaled by its effect on `u`.
    fn scaled(&self, k: usize) -> bool;
    /// The output row at `(t, y)`, `Err` where the point is inadmissible.
    fn sample(&self, t: f64, y: &[f64]) -> Result<Sample, Fault>;
    /// [`Form::sample`] and `F(t, y)` into `dy` (`true` where `F` is defined there), from one
    /// evaluation where the form can: an accepted point is sampled, and the next step starts
    /// from `F` at the same point.
    fn sample_rate(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(Sample, bool), Fault> {
        let s = self.sample(t, y)?;
        Ok((s, self.rhs(t, y, dy).is_ok()))
    }
    /// The plant's input gain `g_n = df_n/du` at `(t, x, u)`.
    fn input_gain(&self, t: f64, x: &[f64], u: f64) -> f64;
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
            observer: None,
        }
    }

    /// The same simulation, watched by `observer` (which can stop it and sees its progress).
    pub fn observed(mut self, observer: &'a dyn Observer) -> Self {
        self.observer = Some(observer);
        self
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
            crate::value::positive(v).map_err(|_| SimulationError::Option {
                name,
                value: v,
                expected: "must be a positive finite number",
            })
        };
        positive("t_end", o.t_end)?;
        positive("output_step", o.output_step)?;
        positive("rtol", o.rtol)?;
        positive("atol", o.atol)?;
        positive("newton_tolerance", o.newton_tolerance)?;
        if o.rtol < MIN_RTOL {
            return Err(SimulationError::Option {
                name: "rtol",
                value: o.rtol,
                expected: "is below machine precision (at least 1e-14)",
            });
        }
        if o.output_rows() > MAX_ROWS {
            return Err(SimulationError::Option {
                name: "output_step",
                value: o.output_step,
                expected: "gives more than 5e6 output rows (about 4.4 GB in memory)",
            });
        }
        if let Some(imp) = &o.implementation {
            imp.validate(n, o.t_end)
                .and_then(|()| imp.validate_quantization(self.design.k_c()))
                .map_err(SimulationError::Implementation)?;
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
        let state_form = ClosedLoop::new(self.design, self.plant, self.reference);
        let dim = state_form.dim();
        let mut y0 = vec![0.0; dim];
        y0[..n].copy_from_slice(&self.x0);
        y0[n..2 * n].copy_from_slice(self.state0.theta());
        if state_form.nussbaum() {
            y0[2 * n] = self.state0.zeta;
        }
        let mut sampled_stats = None;
        let (run, stats) = match (&self.options.implementation, self.options.coordinates) {
            (Some(imp), _) => {
                let (run, stats, st) = sampled::run(
                    self.design,
                    self.plant,
                    self.reference,
                    &self.x0,
                    &self.state0,
                    &self.options,
                    imp,
                    self.observer,
                );
                sampled_stats = Some(st);
                (run, stats)
            }
            (None, Coordinates::State) => self.run_form(&state_form, &y0)?,
            (None, Coordinates::Error) => {
                let ef = ErrorLoop::new(self.design, self.plant, self.reference);
                let w0 = ef.from_state(0.0, &y0).map_err(|f| {
                    SimulationError::Design(DesignError::InitialEvaluation(f.to_string()))
                })?;
                self.run_form(&ef, &w0)?
            }
        };
        let mut run = run;
        if run.samples.is_empty() {
            // A stop before the first row (the board could not compute its first sample, a
            // plant's rates failed at once): the initial point, admissible by the checks above,
            // is still the first row, and the extremes and margins start from it. On a board
            // nothing was commanded or applied there.
            let mut yd = [0.0; MAXN + 1];
            self.reference.derivatives(0.0, &mut yd[..n + 1]);
            if let Ok(ev) = self
                .design
                .evaluate(0.0, &self.x0, &yd[..n + 1], &self.state0)
            {
                let mut s = Sample::from_evaluation(0.0, yd[0], &self.x0, &ev);
                if self.options.implementation.is_some() {
                    s.u = 0.0;
                    s.u_cmd = f64::NAN;
                    s.xm = [f64::NAN; MAXN];
                }
                run.extremes.observe(&s, n, self.design.performance().t0());
                run.samples.push(s);
            }
        }
        let options = self.options.clone();
        Ok(Trajectory {
            n,
            nussbaum: state_form.nussbaum(),
            samples: run.samples,
            stop: run.stop,
            stats,
            extremes: run.extremes,
            u_error: run.u_error,
            sampled: sampled_stats,
            design: self.design.clone(),
            options,
        })
    }

    fn run_form<F: Form>(
        &self,
        form: &F,
        y0: &[f64],
    ) -> Result<(Drive, SolverStats), SimulationError> {
        let o = &self.options;
        let sys = Recording::new(form, self.observer);
        let t0 = self.design.performance().t0();
        match o.method {
            Method::Radau5 => {
                let atol = sys.tolerances(0.0, y0, o);
                let mut st = RadauStepper {
                    radau: Radau::new(y0, o.t_end, o.rtol, &atol, o.newton_tolerance, o.max_steps),
                    sys: &sys,
                    options: o,
                    jacobians_seen: 0,
                };
                let r = drive(&mut st, form, y0, o, t0, self.observer);
                Ok((r, st.stats()))
            }
            #[cfg(feature = "diffsol")]
            method => diffsol_adapter::run(method, o, &sys, y0, t0, self.observer),
            #[cfg(not(feature = "diffsol"))]
            method => Err(SimulationError::MethodUnavailable(method.name())),
        }
    }
}

/// The loop as an ODE system for the integrators: counts evaluations, records why an
/// evaluation failed, keeps `u` and `du/dy` of the last Jacobian, and sees the interrupt.
struct Recording<'f, F: Form> {
    form: &'f F,
    last_fault: RefCell<Option<FaultAt>>,
    rhs: Cell<usize>,
    jvp: Cell<usize>,
    jacobians: Cell<usize>,
    /// `u` and `du/dy` at the last Jacobian.
    du: RefCell<(f64, Vec<f64>)>,
    /// The rounding floor of each scaled component at the last Jacobian (0 for the others;
    /// [`ROUNDING_FLOOR`]).
    floor: RefCell<Vec<f64>>,
    observer: Option<&'f dyn Observer>,
    interrupted: Cell<bool>,
}

impl<'f, F: Form> Recording<'f, F> {
    fn new(form: &'f F, observer: Option<&'f dyn Observer>) -> Self {
        Recording {
            form,
            last_fault: RefCell::new(None),
            rhs: Cell::new(0),
            jvp: Cell::new(0),
            jacobians: Cell::new(0),
            du: RefCell::new((0.0, vec![0.0; form.dim()])),
            floor: RefCell::new(vec![0.0; form.dim()]),
            observer,
            interrupted: Cell::new(false),
        }
    }

    fn record(&self, t: f64, f: Fault) {
        *self.last_fault.borrow_mut() = Some(FaultAt { t, fault: f });
    }

    fn stopping(&self) -> bool {
        if self.observer.is_some_and(|o| o.should_stop()) {
            self.interrupted.set(true);
        }
        self.interrupted.get()
    }

    #[cfg(feature = "diffsol")]
    fn jvp(&self, t: f64, y: &[f64], v: &[f64], jv: &mut [f64]) -> Result<(), Failure> {
        if self.stopping() {
            return Err(Failure::Stop);
        }
        self.jvp.set(self.jvp.get() + 1);
        self.form.jvp(t, y, v, jv).map_err(|f| {
            self.record(t, f);
            Failure::Undefined
        })
    }

    /// Keeps what the tolerances need of a Jacobian `jac` at `y`: `u`, `du/dy` and the rounding
    /// floor `eps sum_j |J_kj| |y_j| / |J_kk|` of each scaled component.
    fn keep(&self, y: &[f64], u: f64, du: Vec<f64>, jac: &[f64]) {
        *self.du.borrow_mut() = (u, du);
        let mut floor = self.floor.borrow_mut();
        for (k, f) in floor.iter_mut().enumerate() {
            if self.form.scaled(k) {
                *f = rounding_floor(jac, y, k);
            }
        }
    }

    /// The absolute tolerances at `(t, y)`: `atol`, and for the scaled components
    /// `min(atol, U_TOLERANCE (atol + rtol |u|) / |du/dy_k|)`, but not below
    /// [`ROUNDING_FLOOR`] times their rounding floor, from the last Jacobian (computing `u`
    /// `du/dy` and the floor if no Jacobian was formed yet).
    fn tolerances(&self, t: f64, y: &[f64], o: &SimulationOptions) -> Vec<f64> {
        let m = y.len();
        if self.jacobians.get() == 0 {
            let mut jac = vec![0.0; m * m];
            let mut du = vec![0.0; m];
            if let Ok(u) = self.form.jacobian_u(t, y, &mut jac, &mut du) {
                self.keep(y, u, du, &jac);
            }
        }
        let (u, du) = &*self.du.borrow();
        let floor = self.floor.borrow();
        (0..m)
            .map(|k| {
                let g = du[k].abs();
                if self.form.scaled(k) && crate::value::is_positive(g) {
                    o.atol
                        .min(U_TOLERANCE * (o.atol + o.rtol * u.abs()) / g)
                        .max(floor[k])
                        .max(f64::MIN_POSITIVE)
                } else {
                    o.atol
                }
            })
            .collect()
    }
}

impl<F: Form> System for Recording<'_, F> {
    fn guess(&self, t: f64, y0: &[f64], f0: &[f64], dt: f64, out: &mut [f64]) -> bool {
        self.form.guess(t, y0, f0, dt, out)
    }
    fn rhs(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), Failure> {
        if self.stopping() {
            return Err(Failure::Stop);
        }
        self.rhs.set(self.rhs.get() + 1);
        self.form.rhs(t, y, dy).map_err(|f| {
            self.record(t, f);
            Failure::Undefined
        })
    }
    fn jacobian(&self, t: f64, y: &[f64], jac: &mut [f64]) -> Result<(), Failure> {
        if self.stopping() {
            return Err(Failure::Stop);
        }
        self.jacobians.set(self.jacobians.get() + 1);
        let mut du = vec![0.0; y.len()];
        match self.form.jacobian_u(t, y, jac, &mut du) {
            // A derivative that is not finite (e.g. `0*sqrt(x - c)` at `x = c`) is a fault of
            // the model at this point, not something a smaller step cures.
            Ok(_) if jac.iter().any(|v| !v.is_finite()) => {
                self.record(
                    t,
                    Fault::NonFinite {
                        what: "closed-loop Jacobian",
                    },
                );
                Err(Failure::Undefined)
            }
            Ok(u) => {
                self.keep(y, u, du, jac);
                Ok(())
            }
            Err(f) => {
                self.record(t, f);
                Err(Failure::Undefined)
            }
        }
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
    /// Asks the integrator to land a step on `t` (a breakpoint) if it can.
    fn set_stop(&mut self, _t: f64) {}
    /// The estimated error of `u` over the last step, if the integrator provides one.
    fn u_error(&self) -> Option<f64> {
        None
    }
    /// Called after every accepted step (tolerance updates).
    fn accepted(&mut self) {}
    /// Whether the next step can start from `F` at the current point given by the driver
    /// ([`Integrator::start_rate`]).
    fn takes_rate(&self) -> bool {
        false
    }
    /// `F` at the current point, for the next step.
    fn start_rate(&mut self, _f0: &[f64]) {}
}

struct RadauStepper<'s, 'f, 'o, F: Form> {
    radau: Radau,
    sys: &'s Recording<'f, F>,
    options: &'o SimulationOptions,
    jacobians_seen: usize,
}

impl<F: Form> RadauStepper<'_, '_, '_, F> {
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
            newton_iterations: s.newton_iterations,
        }
    }
}

impl<F: Form> Integrator for RadauStepper<'_, '_, '_, F> {
    fn advance(&mut self) -> Result<bool, StopReason> {
        let t_prev = self.radau.t;
        self.radau.step(self.sys).map_err(|e| match e {
            RadauError::StepLimit => StopReason::StepLimit {
                t: t_prev,
                steps: self.radau.stats.steps,
            },
            RadauError::Stopped => StopReason::Interrupted { t: t_prev },
            RadauError::StepSizeUnderflow { t, h } => {
                underflow(self.sys, self.sys.form, t, h, &self.radau.y)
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
    fn u_error(&self) -> Option<f64> {
        let du = &self.sys.du.borrow().1;
        let e: f64 = du
            .iter()
            .zip(&self.radau.last_error)
            .map(|(g, e)| g * e)
            .sum();
        Some(e.abs())
    }
    fn takes_rate(&self) -> bool {
        true
    }
    fn start_rate(&mut self, f0: &[f64]) {
        self.radau.start_rate(f0);
    }
    fn accepted(&mut self) {
        let j = self.sys.jacobians.get();
        if j != self.jacobians_seen {
            self.jacobians_seen = j;
            self.radau.atol = self
                .sys
                .tolerances(self.radau.t, &self.radau.y, self.options);
        }
    }
}

/// The stop reason when the step size underflowed at the accepted point `(t, y)`: the fault
/// the trial steps kept running into if the accepted point is at that boundary (within a
/// relative 1e-6), or, for a value that stops being finite, if the trials failed within 1e-10 s
/// of it; otherwise a step size underflow.
fn underflow<F: Form>(sys: &Recording<'_, F>, form: &F, t: f64, h: f64, y: &[f64]) -> StopReason {
    let fault = sys.last_fault.borrow_mut().take();
    if let (Some(FaultAt { t: tf, fault: f }), Ok(s)) = (fault, form.sample(t, y)) {
        let near = |v: f64, bound: f64| bound - v.abs() <= 1e-6 * bound;
        let at_boundary = match &f {
            Fault::StateConstraint { index, bound, .. } => near(s.x[index - 1], *bound),
            Fault::VirtualControl { index, bound, .. } => near(s.alpha[index - 1], *bound),
            Fault::FunnelExit { .. } => near(s.z[0], s.mu),
            Fault::NonFinite { .. } => (tf - t).abs() <= 1e-10 * t.abs().max(1.0),
            _ => false,
        };
        if at_boundary {
            return StopReason::from_fault(tf.max(t), f);
        }
    }
    // Steps collapse where the plant stops responding to u (e.g. a saturating tanh(u)):
    // say so rather than blame the integrator.
    if let Ok(s) = form.sample(t, y) {
        let n = form.order();
        let g = form.input_gain(t, &s.x[..n], s.u);
        if g.abs() < LOST_AUTHORITY {
            return StopReason::ControlAuthorityLost { t, gain: g, u: s.u };
        }
    }
    StopReason::StepSizeUnderflow { t, h }
}

/// Locates the first time in `(t_ok, t_bad]` where the loop faults, by bisection on the
/// integrator's dense output (valid over the last step). Returns the stop and the last
/// admissible sample found.
fn locate<F: Form>(
    integ: &dyn Integrator,
    form: &F,
    mut ok: Sample,
    mut t_bad: f64,
    mut fault: Fault,
) -> (StopReason, Sample) {
    for _ in 0..60 {
        if t_bad - ok.t <= 1e-12 * t_bad.abs().max(1.0) {
            break;
        }
        let tm = 0.5 * (ok.t + t_bad);
        let Some(y) = integ.dense(tm) else { break };
        match form.sample(tm, &y) {
            Ok(s) => ok = s,
            Err(f) => {
                t_bad = tm;
                fault = f;
            }
        }
    }
    (StopReason::from_fault(t_bad, fault), ok)
}

/// What `drive` produced.
struct Drive {
    samples: Vec<Sample>,
    stop: Option<StopReason>,
    extremes: Extremes,
    u_error: Option<UErrorEstimate>,
}

impl Drive {
    fn new(g: &OutputGrid) -> Drive {
        Drive {
            // Rows are added as they come; never reserve the whole grid up front.
            samples: Vec::with_capacity((g.last + 1).min(1 << 14)),
            stop: None,
            extremes: Extremes::new(),
            u_error: None,
        }
    }

    /// Ends a run: `last` (the last admissible point) becomes the last row if it is later than
    /// the rows so far, and a stop's breaching value enters the extremes.
    fn end(mut self, stop: Option<StopReason>, last: Option<Sample>, n: usize, t0: f64) -> Drive {
        if let Some(s) = last
            && self.samples.last().is_none_or(|p| s.t > p.t)
        {
            self.extremes.observe(&s, n, t0);
            self.samples.push(s);
        }
        if let Some(r) = &stop {
            self.extremes.observe_stop(r);
        }
        self.stop = stop;
        self
    }
}

/// The uniform output grid `k * output_step`, `k = 0..=last`, whose last row is `t_end`.
#[derive(Clone, Copy, Debug)]
struct OutputGrid {
    step: f64,
    t_end: f64,
    len: usize,
    /// Index of the last row.
    last: usize,
}

impl OutputGrid {
    fn new(o: &SimulationOptions) -> OutputGrid {
        let len = (o.t_end / o.output_step + 1e-9).floor() as usize;
        let mut g = OutputGrid {
            step: o.output_step,
            t_end: o.t_end,
            len,
            last: len,
        };
        if g.time(len) < o.t_end * (1.0 - 1e-12) {
            g.last = len + 1;
        }
        g
    }

    /// Time of row `k`.
    fn time(&self, k: usize) -> f64 {
        if k > self.len {
            self.t_end
        } else {
            (k as f64 * self.step).min(self.t_end)
        }
    }
}

/// Steps the integrator to `t_end`, sampling the uniform output grid from its dense output,
/// checking the admissible set at every accepted step and output time, and keeping the
/// extremes of every point computed.
fn drive<F: Form>(
    integ: &mut dyn Integrator,
    form: &F,
    y0: &[f64],
    o: &SimulationOptions,
    t0: f64,
    observer: Option<&dyn Observer>,
) -> Drive {
    let n = form.order();
    let g = OutputGrid::new(o);
    let (grid, last_k) = (|k: usize| g.time(k), g.last);
    let mut d = Drive::new(&g);
    let mut u_err_max: Option<f64> = None;
    let mut u_err_after: Option<f64> = None;
    let finish = |d: Drive,
                  stop: Option<StopReason>,
                  last: Option<Sample>,
                  ue: (Option<f64>, Option<f64>)| {
        let mut d = d.end(stop, last, n, t0);
        d.u_error = ue.0.map(|max| UErrorEstimate {
            max,
            max_after_t0: ue.1,
            range_after_t0: d.extremes.u_after_t0.map(|(a, b)| b - a),
        });
        d
    };
    let mut last_ok = match form.sample(0.0, y0) {
        Ok(s) => s,
        Err(f) => {
            let r = StopReason::from_fault(0.0, f);
            return finish(d, Some(r), None, (None, None));
        }
    };
    d.extremes.observe(&last_ok, n, t0);
    d.samples.push(last_ok);
    let mut next_k = 1;
    let mut f0 = vec![0.0; form.dim()];
    let mut breakpoint = if t0 > 0.0 && t0 < o.t_end {
        t0
    } else {
        o.t_end
    };
    loop {
        if observer.is_some_and(|ob| ob.should_stop()) {
            let r = StopReason::Interrupted { t: last_ok.t };
            return finish(d, Some(r), Some(last_ok), (u_err_max, u_err_after));
        }
        if integ.time() >= breakpoint {
            breakpoint = o.t_end;
        }
        integ.set_stop(breakpoint);
        let reached_end = match integ.advance() {
            Ok(done) => done,
            // The last accepted point, sampled after its step, is the stop row.
            Err(reason) => return finish(d, Some(reason), Some(last_ok), (u_err_max, u_err_after)),
        };
        let t_new = integ.time();
        if let Some(ob) = observer {
            ob.progress(t_new, o.t_end);
        }
        let y_new = integ.state();
        while next_k <= last_k && grid(next_k) <= t_new {
            let tg = grid(next_k);
            let y = if tg == t_new {
                Some(y_new.clone())
            } else {
                integ.dense(tg)
            };
            let Some(y) = y else {
                let r = StopReason::SolverFailure {
                    t: tg,
                    message: "no dense output".into(),
                };
                return finish(d, Some(r), Some(last_ok), (u_err_max, u_err_after));
            };
            match form.sample(tg, &y) {
                Ok(s) => {
                    d.extremes.observe(&s, n, t0);
                    d.samples.push(s);
                    last_ok = s;
                }
                Err(f) => {
                    let (r, ok) = locate(integ, form, last_ok, tg, f);
                    return finish(d, Some(r), Some(ok), (u_err_max, u_err_after));
                }
            }
            next_k += 1;
        }
        // The accepted point, and F there for the next step from the same evaluation.
        let sampled = if integ.takes_rate() {
            form.sample_rate(t_new, &y_new, &mut f0).map(|(s, ok)| {
                if ok {
                    integ.start_rate(&f0);
                }
                s
            })
        } else {
            form.sample(t_new, &y_new)
        };
        match sampled {
            Ok(s) => {
                d.extremes.observe(&s, n, t0);
                last_ok = s;
            }
            Err(f) => {
                let (r, ok) = locate(integ, form, last_ok, t_new, f);
                return finish(d, Some(r), Some(ok), (u_err_max, u_err_after));
            }
        }
        if let Some(e) = integ.u_error() {
            u_err_max = Some(u_err_max.map_or(e, |m| m.max(e)));
            if t_new > t0 {
                u_err_after = Some(u_err_after.map_or(e, |m| m.max(e)));
            }
        }
        integ.clear_fault();
        integ.accepted();
        if reached_end {
            return finish(d, None, Some(last_ok), (u_err_max, u_err_after));
        }
    }
}

/// Headline metrics of a run, backing the paper's claims.
#[derive(Clone, Debug, PartialEq)]
pub struct Metrics {
    /// Settling time `T0`.
    pub t0: f64,
    /// Final funnel width `muT0`.
    pub mu_t0: f64,
    /// `max |z1|` over `t >= T0` (`None` if the run ended before `T0`).
    pub max_abs_z1_after_t0: Option<f64>,
    /// `|z1| <= muT0` at every point with `t >= T0`, and the run went on for at least
    /// [`settle_window`] after `T0` (false otherwise).
    pub settled: bool,
    /// `|z1| < mu` at every point, and the run did not stop on a funnel exit.
    pub funnel_held: bool,
    /// Per state, `k_ci - max |x_i|` (negative where a stop breached it).
    pub constraint_margin: Vec<f64>,
    /// Per virtual control, `k_c(i+1) - max |alpha_i|`.
    pub virtual_control_margin: Vec<f64>,
    /// `max |u|`.
    pub max_abs_u: f64,
    /// `max |u|` over `t >= T0`.
    pub max_abs_u_after_t0: Option<f64>,
    /// `max |u_cmd|`, the controller's command before the actuator (of a continuous run, `u`).
    pub max_abs_u_cmd: f64,
    /// Total variation of the applied `u` per second over `t >= T0` (`None` if the run ended
    /// at or before `T0`): a measure of chattering.
    pub u_total_variation: Option<f64>,
    /// `integral of |z1| dt` over `t >= T0` (`None` if the run ended at or before `T0`).
    pub iae_after_t0: Option<f64>,
}

impl Trajectory {
    /// The metrics of the paper's claims over every point the run computed.
    pub fn metrics(&self) -> Metrics {
        let d = &self.design;
        let n = self.n;
        let t0 = d.performance().t0();
        let mu_t0 = d.performance().mu_t0;
        let x = &self.extremes;
        let long_enough = x.t_last >= (t0 + settle_window(t0)).min(self.options.t_end);
        // A stopped run is never called settled: it did not stay in the funnel to the end.
        let settled =
            self.completed() && long_enough && x.max_abs_z1_after_t0.is_some_and(|m| m <= mu_t0);
        let after = x.t_last - t0;
        let past_t0 = (after > 0.0).then_some(after);
        Metrics {
            t0,
            mu_t0,
            max_abs_z1_after_t0: x.max_abs_z1_after_t0,
            settled,
            funnel_held: x.funnel_held,
            constraint_margin: (0..n).map(|i| d.k_c()[i] - x.max_abs_x[i]).collect(),
            virtual_control_margin: (0..n - 1)
                .map(|i| d.k_c()[i + 1] - x.max_abs_alpha[i])
                .collect(),
            max_abs_u: x.max_abs_u,
            max_abs_u_after_t0: x.max_abs_u_after_t0,
            max_abs_u_cmd: x.max_abs_u_cmd,
            u_total_variation: past_t0.map(|w| x.u_variation_after_t0 / w),
            iae_after_t0: past_t0.map(|_| x.iae_after_t0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::plant::ExprPlant;

    #[test]
    fn input_gain_is_exact_and_sees_a_saturating_input() {
        let p = ExprPlant::new(&["x2".into(), "x1*x2 + 3*tanh(u)".into()], &[], &[]).unwrap();
        assert!((input_gain(&p, 0.0, &[0.3, 0.1], 0.0) - 3.0).abs() < 1e-15);
        let g = input_gain(&p, 0.0, &[0.3, 0.1], 0.5);
        assert!((g - 3.0 * (1.0 - 0.5f64.tanh().powi(2))).abs() < 1e-14);
        // Where tanh saturates the plant no longer responds to u.
        assert!(input_gain(&p, 0.0, &[0.3, 0.1], 1e3).abs() < LOST_AUTHORITY);
        assert!(input_gain(&p, 0.0, &[0.3, 0.1], 5.0).abs() > LOST_AUTHORITY);
    }
}
