//! [`Real`]: the numbers the laws and the backstepping steps are written over, every
//! [`Scalar`] and the recording symbol of the controller's evaluation engine.

use crate::law::{barrier, fuzzy::FuzzyBasis};
use crate::scalar::Scalar;

/// What the backstepping steps of docs/method.md §4 are written over: every [`Scalar`], and the
/// recording symbol of the evaluation engine (`crate::controller::engine`), which runs the same steps once per design to
/// record them as an expression graph. It has the arithmetic the steps use plus two hooks
/// where a value decides something: the removable singularity of `atanh(w)/w` and the fuzzy
/// factor (a number by the nearest centre, the symbol as one operation of its own). The
/// third, the admissibility checks, belongs to the controller ([`crate::controller::Guarded`]).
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
    /// The factor `r_k(x)` of `S^T S` ([`FuzzyBasis::factor`]): a number takes the two
    /// exponentials of [`FuzzyBasis::factor_by_ratios`] (whose nearest centre is a value's
    /// choice), the symbol records `r_k` as one operation whose derivatives are operations too
    /// ([`FuzzyBasis::factor_series`]).
    fn fuzzy_factor(basis: &FuzzyBasis, k: usize, x: Self) -> Self;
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
    fn fuzzy_factor(basis: &FuzzyBasis, k: usize, x: Self) -> Self {
        basis.factor_by_ratios(k, x)
    }
}
