//! The control laws of the paper, each pure and written once over a [`Real`] (every [`crate::scalar::Scalar`]): the finite-time performance function (docs/method.md §2), the fuzzy basis (§3), the barrier terms (§4) and the Nussbaum gain (§6).

pub mod barrier;
pub mod fuzzy;
pub mod nussbaum;
pub mod performance;
mod real;

pub use real::Real;
