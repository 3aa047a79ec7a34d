//! The numbers the controller is written over: [`Scalar`] (an `f64` or a num-dual dual number
//! of any nesting depth, so the partial derivatives of the virtual controls are exact) and
//! [`Real`] (every `Scalar`, and the recording symbol of the evaluation engine), with the
//! highest plant order the controller supports.

use crate::controller::{self, Guard};
use crate::law::{barrier, fuzzy::FuzzyBasis};

/// Highest plant order the controller supports (derivatives nest to depth `n - 1`).
pub const MAX_ORDER: usize = 5;

/// The scalar type the controller, plants and references are written over: `f64` or any
/// (nested) num-dual number with `f64` as its primitive.
pub trait Scalar: num_dual::DualNum<Primitive = f64> + Copy {}
impl<T: num_dual::DualNum<Primitive = f64> + Copy> Scalar for T {}

/// What the backstepping steps of docs/method.md §4 are written over: every [`Scalar`], and the
/// recording symbol of the evaluation [`engine`](crate::controller::engine), which runs the same steps once per design to
/// record them as an expression graph. It has the arithmetic the steps use plus four hooks
/// where a value decides something: the removable singularity of `atanh(w)/w`, the shift of the
/// fuzzy exponents, the fuzzy factor (a number by the nearest centre, the symbol by one
/// exponential per centre) and the admissibility checks (a number checks them at once, the
/// symbol records them for every later evaluation).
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
    /// The factor `r_k(x)` of `S^T S` ([`FuzzyBasis::factor`]): a number takes the two
    /// exponentials of [`FuzzyBasis::factor_by_ratios`] (whose nearest centre is a value's
    /// choice), the symbol records one per centre.
    fn fuzzy_factor(basis: &FuzzyBasis, k: usize, x: Self) -> Self;
    /// The admissibility check `|v| < bound` of docs/method.md §5 ([`controller::Guard`]).
    fn guard(g: Guard, v: Self, bound: Self) -> Result<(), controller::Fault>;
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
    fn fuzzy_factor(basis: &FuzzyBasis, k: usize, x: Self) -> Self {
        basis.factor_by_ratios(k, x)
    }
    fn guard(g: Guard, v: Self, bound: Self) -> Result<(), controller::Fault> {
        g.check(v.re(), bound.re())
    }
}

/// Seeding of dual numbers: the one place a point becomes duals in a direction, so every
/// derivative of the loop (Jacobian columns, input gains, Jacobian-vector products, the
/// one-pass gradient) is taken the same way.
pub(crate) mod seed {
    use num_dual::{Dual64, DualSVec};

    /// `y + eps v`: the point `y` moving in the direction `v` (a Jacobian-vector product).
    #[cfg_attr(not(feature = "diffsol"), allow(dead_code))]
    pub(crate) fn direction(y: &[f64], v: &[f64], out: &mut [Dual64]) {
        for (o, (&a, &b)) in out.iter_mut().zip(y.iter().zip(v)) {
            *o = Dual64::new(a, b);
        }
    }

    /// `y + eps e_k`: the point `y` moving along its coordinate `k` (one Jacobian column).
    pub(crate) fn unit(y: &[f64], k: usize, out: &mut [Dual64]) {
        for (i, (o, &a)) in out.iter_mut().zip(y).enumerate() {
            *o = Dual64::new(a, if i == k { 1.0 } else { 0.0 });
        }
    }

    /// `y` as gradient numbers over all its coordinates (the whole Jacobian in one pass).
    pub(crate) fn gradient<const K: usize>(y: &[f64], out: &mut [DualSVec<f64, K>]) {
        for (k, (o, &a)) in out.iter_mut().zip(y).enumerate() {
            *o = DualSVec::<f64, K>::from_re(a).derivative(k);
        }
    }
}

/// A value with its gradient in `N` directions, dense: `re + sum_k g_k eps_k`. What the
/// innermost level of an `f64` evaluation is lifted into ([`crate::controller`]'s `lift`):
/// the same first-order arithmetic as num-dual's `DualSVec<f64, N>` (the same formulas, in
/// the same order; `atanh_over` and the fuzzy factor by the chain rule, which agrees to
/// rounding and, for the factor of a seeded signal as in step 1, bit for bit), without its
/// optional derivative,
/// whose test at every operation cost more than the arithmetic at these sizes. Written here
/// because no crate offers a dense fixed-size gradient number that plugs into the
/// controller's generic steps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Grad<const N: usize> {
    /// The value.
    pub(crate) re: f64,
    /// The gradient.
    pub(crate) g: [f64; N],
}

impl<const N: usize> Grad<N> {
    /// `re` moving along direction `k`.
    pub(crate) fn seed(re: f64, k: usize) -> Self {
        let mut g = [0.0; N];
        g[k] = 1.0;
        Grad { re, g }
    }

    /// The chain rule: `f(self)` from `f0 = f(re)` and `f1 = f'(re)`.
    fn chain(&self, f0: f64, f1: f64) -> Self {
        Grad {
            re: f0,
            g: self.g.map(|d| d * f1),
        }
    }
}

impl<const N: usize> From<f64> for Grad<N> {
    fn from(re: f64) -> Self {
        Grad { re, g: [0.0; N] }
    }
}

// The product and quotient rules use other operators than the one they implement.
#[allow(clippy::suspicious_arithmetic_impl)]
mod grad_ops {
    use super::Grad;
    use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub};

    impl<const N: usize> Add for Grad<N> {
        type Output = Self;
        #[inline]
        fn add(self, o: Self) -> Self {
            Grad {
                re: self.re + o.re,
                g: std::array::from_fn(|k| self.g[k] + o.g[k]),
            }
        }
    }
    impl<const N: usize> Sub for Grad<N> {
        type Output = Self;
        #[inline]
        fn sub(self, o: Self) -> Self {
            Grad {
                re: self.re - o.re,
                g: std::array::from_fn(|k| self.g[k] - o.g[k]),
            }
        }
    }
    impl<const N: usize> Mul for Grad<N> {
        type Output = Self;
        #[inline]
        fn mul(self, o: Self) -> Self {
            Grad {
                re: self.re * o.re,
                g: std::array::from_fn(|k| self.g[k] * o.re + o.g[k] * self.re),
            }
        }
    }
    impl<const N: usize> Div for Grad<N> {
        type Output = Self;
        #[inline]
        fn div(self, o: Self) -> Self {
            let inv = o.re.recip();
            Grad {
                re: self.re * inv,
                g: std::array::from_fn(|k| (self.g[k] * o.re - o.g[k] * self.re) * inv * inv),
            }
        }
    }
    impl<const N: usize> Neg for Grad<N> {
        type Output = Self;
        #[inline]
        fn neg(self) -> Self {
            Grad {
                re: -self.re,
                g: self.g.map(|d| -d),
            }
        }
    }
    impl<const N: usize> Add<f64> for Grad<N> {
        type Output = Self;
        #[inline]
        fn add(self, o: f64) -> Self {
            Grad {
                re: self.re + o,
                g: self.g,
            }
        }
    }
    impl<const N: usize> Sub<f64> for Grad<N> {
        type Output = Self;
        #[inline]
        fn sub(self, o: f64) -> Self {
            Grad {
                re: self.re - o,
                g: self.g,
            }
        }
    }
    impl<const N: usize> Mul<f64> for Grad<N> {
        type Output = Self;
        #[inline]
        fn mul(self, o: f64) -> Self {
            Grad {
                re: self.re * o,
                g: self.g.map(|d| d * o),
            }
        }
    }
    impl<const N: usize> Div<f64> for Grad<N> {
        type Output = Self;
        #[inline]
        fn div(self, o: f64) -> Self {
            Grad {
                re: self.re / o,
                g: self.g.map(|d| d / o),
            }
        }
    }
    impl<const N: usize> AddAssign for Grad<N> {
        #[inline]
        fn add_assign(&mut self, o: Self) {
            *self = *self + o;
        }
    }
    impl<const N: usize> MulAssign for Grad<N> {
        #[inline]
        fn mul_assign(&mut self, o: Self) {
            *self = *self * o;
        }
    }
}

impl<const N: usize> Real for Grad<N> {
    fn exp(self) -> Self {
        let f = self.re.exp();
        self.chain(f, f)
    }
    fn tan(self) -> Self {
        // As num-dual: sin / cos by the quotient rule.
        let (s, c) = self.re.sin_cos();
        let (sin, cos) = (self.chain(s, c), self.chain(c, -s));
        sin / cos
    }
    fn atanh_over(self) -> Self {
        // The chain rule on the exact A(w) and A'(w) (num-dual differentiates the series or
        // atanh(w)/w; the two agree to rounding).
        self.chain(
            barrier::atanh_over(self.re),
            barrier::atanh_over_derivative(self.re, 1),
        )
    }
    fn fuzzy_shift(basis: &FuzzyBasis, k: usize, x: Self) -> Self {
        Self::from(basis.shift(k, x.re))
    }
    fn fuzzy_factor(basis: &FuzzyBasis, k: usize, x: Self) -> Self {
        let r = basis.factor_by_ratios(k, num_dual::Dual64::new(x.re, 1.0));
        x.chain(r.re, r.eps)
    }
    fn guard(g: Guard, v: Self, bound: Self) -> Result<(), controller::Fault> {
        g.check(v.re, bound.re)
    }
}

#[cfg(test)]
mod tests {
    use super::{Grad, Real};
    use crate::law::fuzzy::FuzzyBasis;
    use num_dual::DualSVec;

    type D3 = DualSVec<f64, 3>;

    fn pair(re: f64, g: [f64; 3]) -> (Grad<3>, D3) {
        let mut d = D3::from_re(re);
        d.eps = num_dual::Derivative::some(nalgebra::SVector::<f64, 3>::from(g));
        (Grad { re, g }, d)
    }

    fn parts(d: &D3) -> (f64, [f64; 3]) {
        let mut g = [0.0; 3];
        if let Some(v) = &d.eps.0 {
            g.copy_from_slice(v.as_slice());
        }
        (d.re, g)
    }

    /// Every operation of `Grad` against `DualSVec` on the same operands: bit for bit where it
    /// mirrors num-dual's formula, to rounding for `atanh_over` (both of its branches) and the
    /// fuzzy factor, which is bit for bit again for a seeded signal (how step 1 takes it).
    #[test]
    fn grad_operations_are_num_duals() {
        let basis = FuzzyBasis::uniform(&[2.0], 5);
        for (i, &(x, y)) in [(0.3, -1.7), (-0.05, 2.5), (0.6, 0.9), (-0.8, -0.02)]
            .iter()
            .enumerate()
        {
            let gx = [1.0, -0.5 * i as f64, 0.25];
            let gy = [0.0, 2.0, -1.0 / (i as f64 + 1.0)];
            let ((a, da), (b, db)) = (pair(x, gx), pair(y, gy));
            let exact = [
                (a + b, da + db),
                (a - b, da - db),
                (a * b, da * db),
                (a / b, da / db),
                (-a, -da),
                (a + 0.7, da + 0.7),
                (a - 0.7, da - 0.7),
                (a * 0.7, da * 0.7),
                (a / 0.7, da / 0.7),
                (Real::exp(a), Real::exp(da)),
                (Real::tan(a), Real::tan(da)),
            ];
            for (k, (g, d)) in exact.iter().enumerate() {
                assert_eq!((g.re, g.g), parts(d), "operation {k} at ({x}, {y})");
            }
            let close = |g: Grad<3>, d: D3, what: &str| {
                let (re, dg) = parts(&d);
                assert!(
                    (g.re - re).abs() <= 4.0 * f64::EPSILON * re.abs(),
                    "{what} at {x}"
                );
                for c in 0..3 {
                    let tol = 1e-14 * (1.0 + dg[c].abs());
                    assert!((g.g[c] - dg[c]).abs() <= tol, "{what} at {x}, {c}");
                }
            };
            close(Real::atanh_over(a), Real::atanh_over(da), "atanh_over");
            let (s, ds) = (a * 3.0, da * 3.0);
            let factor = |g: Grad<3>, d: D3| {
                (
                    Real::fuzzy_factor(&basis, 0, g),
                    Real::fuzzy_factor(&basis, 0, d),
                )
            };
            let (g, d) = factor(s, ds);
            close(g, d, "fuzzy factor");
            let (g, d) = factor(Grad::seed(s.re, 1), D3::from_re(s.re).derivative(1));
            assert_eq!(
                (g.re, g.g),
                parts(&d),
                "fuzzy factor of a seeded signal at {x}"
            );
        }
    }
}
