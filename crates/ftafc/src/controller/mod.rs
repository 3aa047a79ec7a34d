//! The backstepping recursion of docs/method.md §4 (known control direction) and §6 (Nussbaum gain).
//!
//! Step `i` needs the exact partial derivatives of the virtual control `alpha_{i-1}` with
//! respect to every signal it depends on,
//! `v_{i-1} = (x_1..x_{i-1}, y_d^(0..i-1), mu^(0..i-1), thetahat_1..thetahat_{i-1})`
//! (`4(i-1) + 2` variables). They are obtained by evaluating steps `1..i-1` over a num-dual
//! gradient number `DualSVec<D, 4(i-1)+2>` whose inner scalar `D` is the scalar of step `i`.
//! Step `i+1` differentiates step `i` again, so for order `n` the derivatives nest to depth
//! `n - 1`; the depth is fixed at compile time by the functions `level1..level5`.
//! Every numeric routine is written once, generic over [`Scalar`].

pub mod design;
pub mod engine;
mod evaluate;
mod fault;
mod grad;
mod recursion;
mod signals;
mod state;

pub use evaluate::*;
pub use fault::*;
pub(crate) use recursion::*;
pub use signals::*;
pub use state::*;

use crate::controller::design::{Design, DesignError, Direction, Evaluator};
use crate::controller::engine::{Leaves, Tangent, Tape};
use crate::law::Real;
use crate::law::barrier;
use crate::law::nussbaum;
use crate::law::performance::{phi_term, transformed_error, varphi};
use crate::scalar::MAX_ORDER;
use crate::scalar::Scalar;
use grad::Grad;
use num_dual::DualSVec;
use thiserror::Error;

const MAXN: usize = MAX_ORDER;
