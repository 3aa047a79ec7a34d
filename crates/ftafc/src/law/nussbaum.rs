//! Nussbaum gain (docs/method.md §6): `N(zeta) = exp(zeta^2) cos(pi zeta / 2)`, used when the sign of
//! `g_n` is unknown: `u = N(zeta) B_n`, `zeta' = k_zn B_n`.

use crate::scalar::Scalar;
use std::f64::consts::PI;

/// `N(zeta) = exp(zeta^2) cos(pi zeta / 2)`.
pub fn gain<D: Scalar>(zeta: D) -> D {
    (zeta * zeta).exp() * (zeta * (PI / 2.0)).cos()
}

/// Largest `|zeta|` for which `exp(zeta^2)` is finite in f64 (`sqrt(ln(f64::MAX))`).
pub fn max_abs_zeta() -> f64 {
    f64::MAX.ln().sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values() {
        assert_eq!(gain(0.0f64), 1.0);
        assert!(gain(1.0f64).abs() < 1e-15);
        assert!((gain(2.0f64) + 4f64.exp()).abs() < 1e-9);
        assert!(gain::<f64>(max_abs_zeta() * 0.999).is_finite());
        assert!(!gain::<f64>(max_abs_zeta() * 1.001).is_finite());
    }

    #[test]
    fn nussbaum_property_sign_changes_grow() {
        // sup and inf of the running mean of N over [0, s] go to +inf and -inf.
        let mut sup = f64::MIN;
        let mut inf = f64::MAX;
        let mut integral = 0.0;
        let h = 1e-4;
        let mut s = 0.0;
        while s < 7.0 {
            integral += gain::<f64>(s + h / 2.0) * h;
            s += h;
            sup = sup.max(integral / s);
            inf = inf.min(integral / s);
        }
        assert!(sup > 1e8 && inf < -1e8, "{sup} {inf}");
    }
}
