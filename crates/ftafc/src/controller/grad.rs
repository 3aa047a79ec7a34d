//! [`Grad`]: the dense first-order gradient number the innermost level of an `f64` evaluation
//! is lifted into.

use super::{Fault, Guard, Guarded};
use crate::law::{Real, barrier, fuzzy::FuzzyBasis};

/// A value with its gradient in `N` directions, dense: `re + sum_k g_k eps_k`. What the
/// innermost level of an `f64` evaluation is lifted into ([`super::recursion`]'s `lift`):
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
    fn fuzzy_factor(basis: &FuzzyBasis, k: usize, x: Self) -> Self {
        let r = basis.factor_by_ratios(k, num_dual::Dual64::new(x.re, 1.0));
        x.chain(r.re, r.eps)
    }
}

impl<const N: usize> Guarded for Grad<N> {
    fn guard(g: Guard, v: Self, bound: Self) -> Result<(), Fault> {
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
