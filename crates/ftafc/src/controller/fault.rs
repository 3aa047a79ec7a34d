//! Why a point is not admissible: the [`Fault`] of an evaluation (a funnel exit, a constraint
//! breach, a value that is not finite, ...), located in time by [`FaultAt`], and the checks
//! ([`Guard`]) the recursion makes on the way, in its order.

use super::*;

/// Why the controller cannot be evaluated at a point (docs/method.md §5). Indices are 1-based.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum Fault {
    /// `|z1| >= mu(t)`: the tracking error left the performance funnel.
    #[error("tracking error left the funnel: |z1| = {} >= mu = {mu}", z1.abs())]
    FunnelExit { z1: f64, mu: f64 },
    /// `|x_i| >= k_ci`.
    #[error("state constraint breached: |x{index}| = {} >= k_c{index} = {bound}", value.abs())]
    StateConstraint {
        index: usize,
        value: f64,
        bound: f64,
    },
    /// `|alpha_{i-1}| >= k_ci` (`index` is `i - 1`).
    #[error("virtual control outside the next constraint: |alpha{index}| = {} >= k_c{} = {bound}", value.abs(), index + 1)]
    VirtualControl {
        index: usize,
        value: f64,
        bound: f64,
    },
    /// `exp(zeta^2)` of the Nussbaum gain overflows f64.
    #[error("Nussbaum gain overflow: |zeta| = {zeta} > {limit} (exp(zeta^2) beyond f64)")]
    NussbaumOverflow { zeta: f64, limit: f64 },
    /// A value stopped being finite.
    #[error("non-finite value in {what}")]
    NonFinite { what: &'static str },
    /// Wrong number of entries in an input slice.
    #[error("{what} has {got} entries, expected {expected}")]
    Length {
        what: &'static str,
        expected: usize,
        got: usize,
    },
}

/// A [`Fault`] and the time it happened at (a loop evaluated along a path of times).
#[derive(Clone, Debug, PartialEq, Error)]
#[error("t = {t}: {fault}")]
pub struct FaultAt {
    /// The time.
    pub t: f64,
    /// What failed.
    pub fault: Fault,
}

/// An admissibility check of the recursion (docs/method.md §5), `|v| < bound`: where it fails the
/// point is outside the controller's domain and the check names the [`Fault`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Guard {
    /// `|z1| < mu(t)` (step 1).
    Funnel,
    /// `|x_i| < k_ci` (step `i`).
    State(usize),
    /// `|alpha_m| < k_c(m+1)` (step `m + 1`).
    VirtualControl(usize),
}

impl Guard {
    /// Checks `|v| < bound` (false for NaN) and names the fault where it fails.
    pub fn check(self, v: f64, bound: f64) -> Result<(), Fault> {
        if v.abs() < bound {
            return Ok(());
        }
        Err(match (self, v.is_finite()) {
            (Guard::Funnel, true) => Fault::FunnelExit { z1: v, mu: bound },
            (Guard::Funnel, false) => Fault::NonFinite { what: "z1" },
            (Guard::State(index), true) => Fault::StateConstraint {
                index,
                value: v,
                bound,
            },
            (Guard::State(_), false) => Fault::NonFinite { what: "x" },
            (Guard::VirtualControl(index), true) => Fault::VirtualControl {
                index,
                value: v,
                bound,
            },
            (Guard::VirtualControl(_), false) => Fault::NonFinite { what: "alpha" },
        })
    }
}

/// A [`Real`] that makes the admissibility checks `|v| < bound` of docs/method.md §5 (the
/// [`Guard`]s of the recursion): a number checks them at once, the engine's symbol records them
/// for every later evaluation of its tape.
pub trait Guarded: Real {
    /// The check `g` of `|v| < bound`.
    fn guard(g: Guard, v: Self, bound: Self) -> Result<(), Fault>;
}

impl<T: Scalar> Guarded for T {
    fn guard(g: Guard, v: Self, bound: Self) -> Result<(), Fault> {
        g.check(v.re(), bound.re())
    }
}
