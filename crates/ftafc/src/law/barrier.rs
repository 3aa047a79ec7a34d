//! Barrier terms of the integral barrier Lyapunov function (docs/method.md §4):
//! `c_i = (k_ci^2 - x_i^2) / k_ci^2`, `k_zi = k_ci^2 z_i / (k_ci^2 - x_i^2) = z_i / c_i`, and
//! `rho_{i-1} = (k_ci / z_i) (atanh(x_i/k_ci) - atanh(alpha_{i-1}/k_ci))`.

use crate::law::Real;
use crate::scalar::Scalar;

/// `c_i = (k^2 - x^2) / k^2`, evaluated as `1 - (x/k)^2` (no overflow for large `k`).
pub fn c<D: Real>(k: f64, x: D) -> D {
    let r = x / k;
    -(r * r) + 1.0
}

/// `k_zi = k^2 z / (k^2 - x^2) = z / c_i`.
pub fn k_z<D: Real>(k: f64, x: D, z: D) -> D {
    z / c(k, x)
}

/// Below this `|w|` the series of `A(w)` is used; its first neglected term is `w^26/27`, so
/// the value and every derivative used by the recursion (to order 5) are exact to rounding.
const SERIES_LIMIT: f64 = 0.1;

/// `A(w) = atanh(w)/w` with `A(0) = 1`, written so its derivatives are exact near `w = 0`:
/// the series `sum_m w^(2m)/(2m+1)` is used for `|w| < 0.1`.
pub fn atanh_over<D: Scalar>(w: D) -> D {
    if w.re().abs() < SERIES_LIMIT {
        let w2 = w * w;
        let mut acc = D::from(1.0 / 25.0);
        for m in (0..12).rev() {
            acc = acc * w2 + 1.0 / (2 * m + 1) as f64;
        }
        acc
    } else {
        w.atanh() / w
    }
}

/// `rho_{i-1} = k^2 / (k^2 - x alpha) A(w)`, `w = k z / (k^2 - x alpha)`, `z = x - alpha`:
/// the removable singularity at `z = 0` is gone. Evaluated in `x/k`, `alpha/k` so that no
/// intermediate overflows for large `k`.
pub fn rho<D: Real>(k: f64, x: D, alpha: D) -> D {
    let (xs, als) = (x / k, alpha / k);
    let den = -(xs * als) + 1.0;
    let w = (xs - als) / den;
    w.atanh_over() / den
}

/// The `k`-th derivative `A^(k)(w)` of [`atanh_over`] in `f64`, for the evaluation engine.
/// `k = 0` is [`atanh_over`] itself. For `k >= 1` and `|w| < 1/2` the series
/// `sum_m w^(2m)/(2m+1)` differentiated term by term, `sum_m (2m)_k w^(2m-k)/(2m+1)` with the
/// falling factorial `(2m)_k`, summed until the terms fall below `2^-60` of the sum (each term
/// from the last); beyond, Leibniz's rule on `atanh(w) * (1/w)`, which does not cancel there:
/// `atanh^(j)(w) = (j-1)!/2 ((1-w)^-j + (-1)^(j-1) (1+w)^-j)`, `(1/w)^(i) = (-1)^i i! w^-(i+1)`.
pub fn atanh_over_derivative(w: f64, k: usize) -> f64 {
    if k == 0 {
        return atanh_over(w);
    }
    if w.abs() < 0.5 {
        // First term: the smallest m with 2m >= k.
        let m0 = k.div_ceil(2);
        let p0 = 2 * m0;
        let falling: f64 = (0..k).map(|j| (p0 - j) as f64).product();
        let w2 = w * w;
        let mut term = falling * w.powi((p0 - k) as i32) / (p0 + 1) as f64;
        let mut sum = term;
        let mut m = m0;
        loop {
            // term_{m+1} / term_m = w^2 (2m+2)(2m+1)/((2m+2-k)(2m+1-k)) (2m+1)/(2m+3).
            let (a, b) = ((2 * m + 2) as f64, (2 * m + 1) as f64);
            term *= w2 * a * b / ((a - k as f64) * (b - k as f64)) * b / (a + 1.0);
            sum += term;
            m += 1;
            if term.abs() <= 8.7e-19 * sum.abs() && m > m0 + k || m > 200 {
                return sum;
            }
        }
    }
    let fact = |j: usize| (1..=j).map(|v| v as f64).product::<f64>();
    let mut s = 0.0;
    let mut binom = 1.0;
    for j in 0..=k {
        let f = if j == 0 {
            w.atanh()
        } else {
            let sign = if (j - 1).is_multiple_of(2) { 1.0 } else { -1.0 };
            fact(j - 1) / 2.0 * ((1.0 - w).powi(-(j as i32)) + sign * (1.0 + w).powi(-(j as i32)))
        };
        let i = k - j;
        let g = if i.is_multiple_of(2) { 1.0 } else { -1.0 } * fact(i) * w.powi(-(i as i32 + 1));
        s += binom * f * g;
        binom = binom * (k - j) as f64 / (j + 1) as f64;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use num_dual::Dual64;

    fn rho_direct(k: f64, x: f64, a: f64) -> f64 {
        k / (x - a) * ((x / k).atanh() - (a / k).atanh())
    }

    #[test]
    fn rho_matches_definition_away_from_zero() {
        for &(k, x, a) in &[
            (3.0, 1.0, -2.0),
            (8.0, 0.1, -4.8),
            (1.2, 1.1, -1.1),
            (2.0, 0.5, 0.45),
        ] {
            let r = rho(k, x, a);
            let d = rho_direct(k, x, a);
            assert!((r - d).abs() < 1e-12 * d.abs(), "{r} {d}");
        }
    }

    /// Value, first and second derivatives in `x` (with a third through a nested dual) are
    /// continuous through `z = 0`.
    #[test]
    fn rho_smooth_through_zero() {
        use num_dual::Dual2_64;
        let k = 2.0;
        let a = 0.7;
        let eval = |x: f64| {
            let xd = Dual2_64::from_re(x).derivative();
            let r = rho(k, xd, Dual2_64::from_re(a));
            (r.re, r.v1, r.v2)
        };
        let at0 = eval(a);
        for &dz in &[1e-12, -1e-12, 1e-6, -1e-6] {
            let v = eval(a + dz);
            // Lipschitz bounds from the neighbouring derivative: a jump would break them.
            assert!(
                (v.0 - at0.0).abs() <= 2.0 * dz.abs() * (at0.1.abs() + 1.0),
                "{dz}: {v:?} vs {at0:?}"
            );
            assert!(
                (v.1 - at0.1).abs() <= 2.0 * dz.abs() * (at0.2.abs() + 1.0) + 1e-12,
                "{dz}: {v:?} vs {at0:?}"
            );
            assert!((v.2 - at0.2).abs() < 1e-4, "{dz}: {v:?} vs {at0:?}");
        }
        // Across the switch between series and closed form (|w| = 0.1) the value and slope agree.
        let den = k * k - a * a;
        let z_switch = 0.1 * den / k; // w = k z / (k^2 - x a) ~ 0.1 for x ~ a
        let below = eval(a + z_switch * 0.999_999);
        let above = eval(a + z_switch * 1.000_001);
        assert!((below.0 - above.0).abs() < 1e-6);
        assert!((below.1 - above.1).abs() < 1e-5);
    }

    #[test]
    fn series_derivatives_match_closed_form() {
        // Compare A'(w) from the series with the closed form derivative just below the switch.
        let w = 0.0999;
        let s = atanh_over(Dual64::from_re(w).derivative());
        let exact = (1.0 / (1.0 - w * w) - w.atanh() / w) / w;
        assert!((s.eps - exact).abs() < 1e-13);
        assert!((s.re - w.atanh() / w).abs() < 1e-15);
    }

    #[test]
    fn c_and_kz() {
        assert!((c(2.0, 1.0f64) - 0.75).abs() < 1e-15);
        assert!((k_z(2.0, 1.0f64, 0.3) - 0.4).abs() < 1e-15);
    }
}
