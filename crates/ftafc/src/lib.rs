//! # ftafc
//!
//! Finite-time adaptive fuzzy tracking control of state-constrained pure-feedback systems
//! (Wu, Wang, Ma), as fixed by the project's `docs/method.md`.
//!
//! The crate is organised after the paper's concepts, one folder per layer (each module is
//! also re-exported at the top level, so `ftafc::performance` is `ftafc::law::performance`):
//!
//! | module | paper / docs/method.md |
//! |---|---|
//! | [`scalar`] | the numbers everything is written over (`f64` or dual numbers) |
//! | [`law`]`::`[`performance`] | finite-time performance function `mu(t)` and the error transformation (§2) |
//! | [`law`]`::`[`fuzzy`] | fuzzy basis `S_i` and the factorised `S_i^T S_i` (§3) |
//! | [`law`]`::`[`barrier`] | barrier terms `c_i`, `k_zi`, `rho_{i-1}` (§4) |
//! | [`law`]`::`[`nussbaum`] | Nussbaum gain `N(zeta)` (§6) |
//! | [`controller`]`::`[`design`] | design constants and their checks (§7) |
//! | [`controller`] | backstepping recursion with exact derivatives (§4, §6) |
//! | [`controller`]`::`[`engine`] | the recursion recorded once per design as an expression graph, with its derivatives, and evaluated from a flat tape (§4) |
//! | [`model`]`::`[`plant`] | the plant class (§1) and the paper's two plants (§9) |
//! | [`model`]`::`[`reference`](mod@reference) | reference signals `y_d` and their derivatives |
//! | [`sim`]`::`[`closed_loop`] | simulation of plant + controller, in error coordinates (§5a) or plant coordinates (§5), or sampled (§5b) |
//! | [`sim`]`::`[`implementation`] | the controller as it runs on hardware: sample period, actuator limits, noise, delay (§5b) |
//! | [`model`]`::`[`expr`] | the expression language of scenario files (plants and references as text) |
//! | [`analysis`] | [`assumptions`] (Assumption 1 on the constraint box), [`conditioning`] (stiffness and `f64` resolution of `u`), [`feasibility`] (largest feasible gains, docs/method.md §8) |
//! | [`scenario`] | scenario files, their rules and check lines; [`sweep`] files and runs; [`output`]: the text of `trajectory.csv` and `summary.json` |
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
//! // The controller of the paper's Example 1 at t = 0 (docs/method.md §9 conformance values).
//! let design = ftafc::scenario::paper::example_1().design;
//! let state = ControllerState::new(&[0.2, 0.2], 0.0).unwrap();
//! let out = design.evaluate(0.0, &[2.5, 0.1], &[2.0, 0.0, -2.0], &state).unwrap();
//! assert!((out.u + 3158.099311571694).abs() < 1e-6);
//!
//! // The closed loop for one second.
//! let options = SimulationOptions { t_end: 1.0, output_step: 0.01, ..SimulationOptions::default() };
//! let run = Simulation::new(&design, &PaperExample1, &Sinusoid::cos(2.0, 1.0), &[2.5, 0.1], state, options)
//!     .run()
//!     .unwrap();
//! // It completes, and its first control value is the early transient's -3.2e3.
//! assert!(run.completed());
//! assert!((run.samples[0].u + 3158.1).abs() < 0.1);
//! ```

#![forbid(unsafe_code)]
// Index loops mirror the paper's subscripts; `!(a < b)` is deliberate: it also catches NaN.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

pub mod analysis;
pub mod board;
pub mod controller;
pub mod export;
pub mod law;
pub mod model;
pub mod scalar;
pub mod scenario;
pub mod sim;
pub mod value;

pub use analysis::{actuation, assumptions, conditioning, feasibility};
pub use controller::{design, engine};
pub use law::{barrier, fuzzy, nussbaum, performance};
pub use model::{expr, plant, reference};
pub use scenario::{metrics, output, summary, sweep, tune};
pub use sim::{closed_loop, implementation};

pub use board::{Board, BoardState, BoardStep};
pub use controller::{
    ControllerOutput, ControllerState, ErrorEvaluation, Evaluation, Fault, FaultAt,
};
pub use design::{Design, DesignBuilder, DesignError, Direction, Evaluator};
pub use fuzzy::FuzzyBasis;
pub use implementation::{Delay, Implementation};
pub use law::Real;
pub use performance::PerformanceFunction;
pub use plant::Plant;
pub use reference::Reference;
pub use scalar::{MAX_ORDER, Scalar};
pub use sim::closed_loop::{
    ClosedLoop, Coordinates, ErrorLoop, Extremes, Method, Metrics, Observer, Sample, SampledStats,
    Simulation, SimulationError, SimulationOptions, SolverStats, StopReason, Trajectory,
    UErrorEstimate,
};
