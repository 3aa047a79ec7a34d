//! # ftafc
//!
//! Finite-time adaptive fuzzy tracking control of state-constrained pure-feedback systems
//! (Wu, Wang, Ma), as fixed by the project's `SPEC.md`.
//!
//! The crate is organised after the paper's concepts:
//!
//! | module | paper / SPEC |
//! |---|---|
//! | [`performance`] | finite-time performance function `mu(t)` and the error transformation (§2) |
//! | [`fuzzy`] | fuzzy basis `S_i` and the factorised `S_i^T S_i` (§3) |
//! | [`barrier`] | barrier terms `c_i`, `k_zi`, `rho_{i-1}` (§4) |
//! | [`nussbaum`] | Nussbaum gain `N(zeta)` (§6) |
//! | [`design`] | design constants and their checks (§7) |
//! | [`controller`] | backstepping recursion with exact derivatives (§4, §6) |
//! | [`engine`] | the recursion recorded once per design as an expression graph, with its derivatives, and evaluated from a flat tape (§4) |
//! | [`plant`] | the plant class (§1) and the paper's two plants (§9) |
//! | [`reference`] | reference signals `y_d` and their derivatives |
//! | [`closed_loop`] | simulation of plant + controller, in error coordinates (§5a) or plant coordinates (§5), or sampled (§5b) |
//! | [`implementation`] | the controller as it runs on hardware: sample period, actuator limits, noise, delay (§5b) |
//!
//! The library does no I/O. Every numeric routine of the controller is written once, generic
//! over a [`Scalar`] (an `f64` or a num-dual dual number of any nesting depth), so the partial
//! derivatives of the virtual controls are exact.
//!
//! ```
//! use ftafc::plant::PaperExample1;
//! use ftafc::reference::Sinusoid;
//! use ftafc::{ControllerState, Simulation, SimulationOptions};
//!
//! // The controller of the paper's Example 1 at t = 0 (SPEC §9 conformance values).
//! let design = PaperExample1::paper_design();
//! let state = ControllerState::new(&[0.2, 0.2], 0.0).unwrap();
//! let out = design.evaluate(0.0, &[2.5, 0.1], &[2.0, 0.0, -2.0], &state).unwrap();
//! assert!((out.u + 3158.099311571694).abs() < 1e-6);
//!
//! // The closed loop for one second.
//! let options = SimulationOptions { t_end: 1.0, output_step: 0.01, ..SimulationOptions::default() };
//! let run = Simulation::new(&design, &PaperExample1, &Sinusoid::cos(2.0, 1.0), &[2.5, 0.1], state, options)
//!     .run()
//!     .unwrap();
//! assert!(run.completed() && run.metrics().funnel_held);
//! ```

#![forbid(unsafe_code)]
// Index loops mirror the paper's subscripts; `!(a < b)` is deliberate: it also catches NaN.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

pub mod assumptions;
pub mod barrier;
pub mod closed_loop;
pub mod conditioning;
pub mod controller;
pub mod design;
mod dopri;
pub mod engine;
pub mod expr;
pub mod feasibility;
pub mod fuzzy;
pub mod implementation;
pub mod nussbaum;
pub mod output;
pub mod performance;
pub mod plant;
mod radau;
pub mod reference;
mod sampling;
pub mod scenario;
pub mod sweep;

pub use design::{Design, DesignBuilder, DesignError, Direction, Evaluator};
pub use fuzzy::FuzzyBasis;
pub use implementation::{Delay, Implementation};
pub use performance::PerformanceFunction;

/// Highest plant order the controller supports (derivatives nest to depth `n - 1`).
pub const MAX_ORDER: usize = 5;

/// The scalar type the controller, plants and references are written over: `f64` or any
/// (nested) num-dual number with `f64` as its primitive.
pub trait Scalar: num_dual::DualNum<Primitive = f64> + Copy {}
impl<T: num_dual::DualNum<Primitive = f64> + Copy> Scalar for T {}

/// What the backstepping steps of SPEC §4 are written over: every [`Scalar`], and the
/// recording symbol of the evaluation [`engine`], which runs the same steps once per design to
/// record them as an expression graph. It has the arithmetic the steps use plus three hooks
/// where a value decides something: the removable singularity of `atanh(w)/w`, the shift of the
/// fuzzy exponents, and the admissibility checks (a number checks them at once, the symbol
/// records them for every later evaluation).
pub trait Real:
    Copy
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + std::ops::Neg<Output = Self>
    + std::ops::Add<f64, Output = Self>
    + std::ops::Sub<f64, Output = Self>
    + std::ops::Mul<f64, Output = Self>
    + std::ops::Div<f64, Output = Self>
    + std::ops::AddAssign
    + std::ops::MulAssign
    + From<f64>
{
    /// `e^x`.
    fn exp(self) -> Self;
    /// `tan x`.
    fn tan(self) -> Self;
    /// `A(w) = atanh(w)/w` with `A(0) = 1` ([`barrier::atanh_over`]).
    fn atanh_over(self) -> Self;
    /// The constant shift of the exponents of fuzzy dimension `k` at `x`
    /// ([`FuzzyBasis::shift`]): a value, not differentiated.
    fn fuzzy_shift(basis: &FuzzyBasis, k: usize, x: Self) -> Self;
    /// The admissibility check `|v| < bound` of SPEC §5 ([`controller::Guard`]).
    fn guard(g: controller::Guard, v: Self, bound: Self) -> Result<(), controller::Fault>;
}

impl<T: Scalar> Real for T {
    fn exp(self) -> Self {
        num_dual::DualNum::exp(&self)
    }
    fn tan(self) -> Self {
        num_dual::DualNum::tan(&self)
    }
    fn atanh_over(self) -> Self {
        barrier::atanh_over(self)
    }
    fn fuzzy_shift(basis: &FuzzyBasis, k: usize, x: Self) -> Self {
        T::from(basis.shift(k, x.re()))
    }
    fn guard(g: controller::Guard, v: Self, bound: Self) -> Result<(), controller::Fault> {
        g.check(v.re(), bound.re())
    }
}

pub use closed_loop::{
    ClosedLoop, Coordinates, ErrorLoop, Extremes, Method, Metrics, Sample, SampledStats,
    Simulation, SimulationError, SimulationOptions, SolverStats, StopReason, Trajectory,
    UErrorEstimate,
};
pub use controller::{ControllerOutput, ControllerState, ErrorEvaluation, Evaluation, Fault};
pub use plant::Plant;
pub use reference::Reference;
