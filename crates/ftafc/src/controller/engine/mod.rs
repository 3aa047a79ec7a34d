//! The evaluation engine: the backstepping recursion of docs/method.md §4 recorded once per design as an
//! expression graph, with the exact partial derivatives every step needs built into the graph
//! symbolically, and evaluated by a compact interpreter over a flat instruction array.
//!
//! Why. The reference path of [`crate::controller`] differentiates step `i - 1` for step `i`
//! by nesting one more num-dual gradient layer over everything before it: at order `n` step 1
//! runs in a number of `prod_m (4m + 3)` components (1155 at `n = 4`), most of them
//! zeros or repeated mixed partials. Here the same generic step functions run once over a
//! recording symbol [`Sym`]; the gradient of `alpha_m` with respect to its `4m + 2` signals is
//! built by reverse accumulation over the recorded graph (new nodes in the same graph, so step
//! `m + 1`, and its own gradient, are recorded on top of it); structurally equal nodes are
//! shared (hash-consing), so every common subexpression exists once; constant operands fold.
//! The graph then keeps only what the outputs need and is laid out as one instruction per
//! node.
//!
//! Evaluation is one pass over the instructions in `f64`, plus, for a Jacobian, one
//! forward-mode pass of `K` tangent directions (instructions that do not depend on the state
//! skip it). A pass goes by dependency level in runs of one op (`Schedule`), each run one
//! loop over independent instructions, rather than instruction by instruction in the recorded
//! order. The three value-dependent decisions of the recursion are ops of their own: the
//! series branch of `atanh(w)/w` ([`crate::law::barrier::atanh_over_derivative`], any derivative
//! order), the fuzzy factor `r_k` and its derivatives (whose nearest centre is a value's
//! choice; one op per derivative, all computed by one call of
//! [`crate::law::fuzzy::FuzzyBasis::factor_series`] per state and pass) and the admissibility
//! checks ([`Guard`]), replayed in the recursion's order after the pass.
//!
//! The graph holds the states `x_2..x_n` as leaves with a rebuild rule, so one tape serves
//! both coordinate forms: in plant coordinates they are inputs; in the error coordinates of
//! docs/method.md §5a `x_{m+1} = alpha_m + z_{m+1}` is formed as soon as `alpha_m` is known, with the
//! rounding error of that sum passed to step `m + 1` exactly as the reference path does.

use crate::controller::design::Design;
use crate::controller::{Fault, Guard, Lower, MAXV, Signals, StepOut, level1, step};
use crate::controller::{idx_mu, idx_th, idx_x, idx_yd};
use crate::law::Real;
use crate::law::fuzzy::{FuzzyBasis, MAX_SERIES};
use crate::scalar::MAX_ORDER;
use crate::scalar::Scalar;
use num_dual::{Dual64, DualSVec};
use std::cell::RefCell;
use std::collections::HashMap;
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub};
use std::sync::atomic::{AtomicU64, Ordering};

const MAXN: usize = MAX_ORDER;

mod compile;
mod graph;
mod run;
#[cfg(test)]
mod tests;

pub use compile::*;
pub use graph::*;
pub use run::*;
