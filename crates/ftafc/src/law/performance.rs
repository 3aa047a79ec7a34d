//! Finite-time performance function and error transformation (docs/method.md §2).
//!
//! `mu(t) = muT0 + (mu0^lambda - lambda*tau*t)^(1/lambda)` for `t < T0`, `muT0` afterwards,
//! with `T0 = mu0^lambda / (lambda*tau)`. The tracking error `z1 = x1 - y_d` is mapped to the
//! transformed error `e = tan(pi z1 / (2 mu))`, the inverse of `z1 = mu Psi(e)`,
//! `Psi(e) = (2/pi) atan(e)`.

use crate::law::Real;
use crate::scalar::Scalar;
use std::f64::consts::PI;

/// The finite-time performance function `mu(t)` of the paper (docs/method.md §2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PerformanceFunction {
    /// Exponent `lambda`, `0 < lambda < 1/n`.
    pub lambda: f64,
    /// Initial width above the final value, `mu(0) = muT0 + mu0`.
    pub mu0: f64,
    /// Final width `muT0`, reached at `T0`.
    pub mu_t0: f64,
    /// Rate `tau`.
    pub tau: f64,
}

impl PerformanceFunction {
    /// Settling time `T0 = mu0^lambda / (lambda tau)`.
    pub fn t0(&self) -> f64 {
        self.mu0.powf(self.lambda) / (self.lambda * self.tau)
    }

    /// `mu(t)`.
    pub fn value(&self, t: f64) -> f64 {
        self.value_from(self.base(), t)
    }

    /// `mu0^lambda`, the constant of `b(t) = mu0^lambda - lambda tau t`.
    pub fn base(&self) -> f64 {
        self.mu0.powf(self.lambda)
    }

    /// [`PerformanceFunction::value`] given `base = self.base()` (a loop that checks the
    /// funnel at every step computes that power once; the result is the same, bit for bit).
    pub fn value_from(&self, base: f64, t: f64) -> f64 {
        let mut out = [0.0];
        self.derivatives_from(base, t, &mut out);
        out[0]
    }

    /// Writes `mu^(k)(t)` for `k = 0..out.len()` into `out`, in closed form:
    /// `mu^(k) = (-lambda tau)^k prod_{m<k} (1/lambda - m) b^(1/lambda - k)`,
    /// `b = mu0^lambda - lambda tau t`; all derivatives vanish for `t >= T0`.
    pub fn derivatives(&self, t: f64, out: &mut [f64]) {
        self.derivatives_from(self.base(), t, out)
    }

    /// [`PerformanceFunction::derivatives`] given `base = self.base()`.
    pub fn derivatives_from(&self, base: f64, t: f64, out: &mut [f64]) {
        let b = base - self.lambda * self.tau * t;
        let p = 1.0 / self.lambda;
        if b <= 0.0 {
            for (k, o) in out.iter_mut().enumerate() {
                *o = if k == 0 { self.mu_t0 } else { 0.0 };
            }
            return;
        }
        let mut coef = 1.0;
        for (k, o) in out.iter_mut().enumerate() {
            let kf = k as f64;
            *o = coef * b.powf(p - kf);
            if k == 0 {
                *o += self.mu_t0;
            }
            coef *= -self.lambda * self.tau * (p - kf);
        }
    }
}

/// `Psi(e) = (2/pi) atan(e)`.
pub fn psi<D: Scalar>(e: D) -> D {
    e.atan() * (2.0 / PI)
}

/// Transformed error `e = tan(pi z1 / (2 mu))` (inverse of `z1 = mu Psi(e)`); needs `|z1| < mu`.
pub fn transformed_error<D: Real>(z1: D, mu: D) -> D {
    (z1 / mu * (PI / 2.0)).tan()
}

/// `varphi = 1 / (mu Psi'(e)) = pi (1 + e^2) / (2 mu)`.
pub fn varphi<D: Real>(e: D, mu: D) -> D {
    (e * e + 1.0) / mu * (PI / 2.0)
}

/// `Phi = -mu' Psi(e) / (mu Psi'(e)) = -mu' (z1/mu) varphi`.
pub fn phi_term<D: Real>(z1: D, mu: D, dmu: D, varphi: D) -> D {
    -(dmu * z1 / mu * varphi)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example() -> PerformanceFunction {
        PerformanceFunction {
            lambda: 0.3,
            mu0: 1.0,
            mu_t0: 0.05,
            tau: 1.0,
        }
    }

    #[test]
    fn spec_values_at_zero() {
        let p = example();
        let mut d = [0.0; 3];
        p.derivatives(0.0, &mut d);
        assert!((d[0] - 1.05).abs() < 1e-14);
        assert!((d[1] + 1.0).abs() < 1e-14);
        assert!((d[2] - 0.7).abs() < 1e-14);
        assert!((p.t0() - 10.0 / 3.0).abs() < 1e-14);
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let p = PerformanceFunction {
            lambda: 0.15,
            mu0: 1.3,
            mu_t0: 0.1,
            tau: 0.8,
        };
        let t0 = p.t0();
        for &t in &[0.0, 0.3 * t0, 0.6 * t0, 0.9 * t0] {
            let mut d = [0.0; 6];
            p.derivatives(t, &mut d);
            for k in 0..5 {
                // Richardson-extrapolated central difference of mu^(k).
                let f = |s: f64| {
                    let mut o = [0.0; 6];
                    p.derivatives(s, &mut o);
                    o[k]
                };
                let cd = |h: f64| (f(t + h) - f(t - h)) / (2.0 * h);
                let h = 1e-3 * t0;
                let fd = (4.0 * cd(h / 2.0) - cd(h)) / 3.0;
                let scale = d[k + 1].abs().max(1.0);
                assert!(
                    (fd - d[k + 1]).abs() < 1e-6 * scale,
                    "k={} t={t}: fd {fd} exact {}",
                    k + 1,
                    d[k + 1]
                );
            }
        }
    }

    #[test]
    fn continuous_at_t0_and_flat_after() {
        let p = PerformanceFunction {
            lambda: 0.15,
            mu0: 1.0,
            mu_t0: 0.05,
            tau: 1.0,
        };
        let t0 = p.t0();
        let mut before = [0.0; 6];
        let mut after = [0.0; 6];
        p.derivatives(t0 * (1.0 - 1e-9), &mut before);
        p.derivatives(t0 * (1.0 + 1e-9), &mut after);
        // n = 5 needs mu^(1..5): with lambda < 1/5 every one of them tends to zero at T0.
        for k in 0..6 {
            assert!(
                (before[k] - after[k]).abs() < 1e-6,
                "k={k}: {before:?} {after:?}"
            );
        }
        for &t in &[t0, t0 + 1.0, 100.0] {
            p.derivatives(t, &mut after);
            assert_eq!(after[0], 0.05);
            assert!(after[1..].iter().all(|&v| v == 0.0));
        }
    }

    #[test]
    fn transformation_inverts_psi() {
        for &z in &[-0.9, -0.3, 0.0, 0.2, 0.99] {
            let e: f64 = transformed_error(z, 1.0);
            assert!((psi(e) - z).abs() < 1e-12);
        }
    }
}
