//! Fuzzy basis (docs/method.md §3): product inference, singleton fuzzifier, centre-average defuzzifier,
//! one rule per point of a tensor grid of Gaussian membership functions,
//! `xi_j(Z) = prod_k exp(-(Z_k - c_{k,m_k(j)})^2 / w_k^2)`, `S(Z) = xi(Z) / sum_j xi_j(Z)`.
//!
//! Only `S_i^T S_i` enters the controller; for a tensor grid it factorises exactly as
//! `S_i^T S_i = prod_{k<=i} r_k(x_k)`, `r_k = (sum_m g_km^2) / (sum_m g_km)^2`.

use crate::law::Real;
use crate::scalar::Scalar;

/// Most terms [`FuzzyBasis::factor_series`] computes: `r_k` and its first 11 derivatives.
pub const MAX_SERIES: usize = 12;

/// `1 / i` for the series' `i`-th terms (entry 0 unused), as the exported C has it.
pub const RECIP: [f64; MAX_SERIES] = [
    0.0,
    1.0,
    1.0 / 2.0,
    1.0 / 3.0,
    1.0 / 4.0,
    1.0 / 5.0,
    1.0 / 6.0,
    1.0 / 7.0,
    1.0 / 8.0,
    1.0 / 9.0,
    1.0 / 10.0,
    1.0 / 11.0,
];

/// Membership-function layout: per state dimension `k`, the centres `c_k` and width `w_k`.
#[derive(Clone, Debug, PartialEq)]
pub struct FuzzyBasis {
    centers: Vec<Vec<f64>>,
    widths: Vec<f64>,
    /// Where the centres of dimension `k` lie on a uniform grid: its spacing `h` and the
    /// constant `exp(-2 h^2 / w^2)` of [`FuzzyBasis::factor_by_ratios`] (which then needs two
    /// exponentials, not one per centre).
    spacing: Vec<Option<(f64, f64)>>,
}

/// Per dimension, the spacing `h` of its centres if they are the grid `c_0 + m h` (to the
/// rounding of computing that grid, so `uniform`'s layout and the same centres given
/// explicitly agree), with `exp(-2 h^2 / w^2)`, for [`FuzzyBasis::factor_by_ratios`].
fn spacings(centers: &[Vec<f64>], widths: &[f64]) -> Vec<Option<(f64, f64)>> {
    centers
        .iter()
        .zip(widths)
        .map(|(c, &w)| {
            let p = c.len();
            if p < 2 {
                return None;
            }
            let h = (c[p - 1] - c[0]) / (p - 1) as f64;
            let tol = 8.0 * f64::EPSILON * c[0].abs().max(c[p - 1].abs());
            let on_grid = c
                .iter()
                .enumerate()
                .all(|(m, &cm)| (cm - (c[0] + m as f64 * h)).abs() <= tol);
            (h > 0.0 && h.is_finite() && on_grid).then(|| (h, (-2.0 * h * h / (w * w)).exp()))
        })
        .collect()
}

/// The index of the centre of the uniform grid `c` (spacing `h`) nearest `x`, clamped to the
/// grid. A NaN `x` lands on 0 (and stays NaN through `x - c_m0`).
fn nearest_centre(c: &[f64], h: f64, x: f64) -> usize {
    let p = c.len();
    let nearest = ((x - c[0]) / h).round();
    if nearest >= (p - 1) as f64 {
        p - 1
    } else if nearest > 0.0 {
        nearest as usize
    } else {
        0
    }
}

impl FuzzyBasis {
    /// docs/method.md §3 defaults: `p` centres `linspace(-k_ck, k_ck, p)`, width `2 k_ck / (p - 1)`.
    /// With `p = 1` the single centre is 0 and the width `k_ck`.
    pub fn uniform(k_c: &[f64], p: usize) -> Self {
        let centers: Vec<Vec<f64>> = k_c
            .iter()
            .map(|&k| {
                if p == 1 {
                    vec![0.0]
                } else {
                    (0..p)
                        .map(|m| -k + 2.0 * k * m as f64 / (p - 1) as f64)
                        .collect()
                }
            })
            .collect();
        let widths: Vec<f64> = k_c
            .iter()
            .map(|&k| if p == 1 { k } else { 2.0 * k / (p - 1) as f64 })
            .collect();
        let spacing = spacings(&centers, &widths);
        FuzzyBasis {
            centers,
            widths,
            spacing,
        }
    }

    /// Explicit centres and widths per state dimension (checked by [`crate::controller::design::DesignBuilder`]).
    pub fn explicit(centers: Vec<Vec<f64>>, widths: Vec<f64>) -> Self {
        let spacing = spacings(&centers, &widths);
        FuzzyBasis {
            centers,
            widths,
            spacing,
        }
    }

    /// Centres of dimension `k` (0-based).
    pub fn centers(&self, k: usize) -> &[f64] {
        &self.centers[k]
    }

    /// Width of dimension `k` (0-based).
    pub fn width(&self, k: usize) -> f64 {
        self.widths[k]
    }

    /// The spacing `h` of dimension `k`'s centres and `exp(-2 h^2 / w^2)` if they lie on a
    /// uniform grid ([`FuzzyBasis::factor_by_ratios`]), else `None`.
    pub fn grid(&self, k: usize) -> Option<(f64, f64)> {
        self.spacing[k]
    }

    /// Number of state dimensions described.
    pub fn dims(&self) -> usize {
        self.centers.len()
    }

    /// Factor `r_k(x_k) = (sum_m g_km^2) / (sum_m g_km)^2` of dimension `k` (0-based), by
    /// [`FuzzyBasis::factor_direct`] or, for numbers on a uniform grid, by
    /// [`FuzzyBasis::factor_by_ratios`] ([`Real::fuzzy_factor`] chooses).
    pub fn factor<D: Real>(&self, k: usize, x: D) -> D {
        D::fuzzy_factor(self, k, x)
    }

    /// [`FuzzyBasis::factor`] from one exponential per centre. The exponents are shifted by the
    /// largest one ([`FuzzyBasis::shift`], a constant, so derivatives stay exact), which keeps
    /// the ratio finite however far `x_k` lies from the centres.
    pub fn factor_direct<D: Scalar>(&self, k: usize, x: D) -> D {
        let w2 = self.widths[k] * self.widths[k];
        let shift = D::from(self.shift(k, x.re()));
        let mut s1 = D::from(0.0);
        let mut s2 = D::from(0.0);
        for &cm in &self.centers[k] {
            let d = x - cm;
            let g = (-(d * d) / w2 - shift).exp();
            s1 += g;
            s2 += g * g;
        }
        s2 / (s1 * s1)
    }

    /// [`FuzzyBasis::factor`] on a uniform grid (spacing `h`) from two exponentials. `r_k` does
    /// not change when every `g_km` is multiplied by the same number, so the centre `m0` nearest
    /// `x` gets `g = 1` and its neighbours the products of the ratios
    /// `g_{m+1} / g_m = exp((2 (x - c_m) h - h^2) / w^2)`, of which each is the last times the
    /// constant `exp(-2 h^2 / w^2)` (downwards the same with `-h`). Every `g` is at most about 1
    /// and underflows to 0 far from `x`, as the shifted exponentials do; derivatives are
    /// those of the same function. Falls back to [`FuzzyBasis::factor_direct`] off a uniform grid.
    pub fn factor_by_ratios<D: Scalar>(&self, k: usize, x: D) -> D {
        let Some((h, step)) = self.spacing[k] else {
            return self.factor_direct(k, x);
        };
        let c = &self.centers[k];
        let p = c.len();
        let w2 = self.widths[k] * self.widths[k];
        let m0 = nearest_centre(c, h, x.re());
        let d = x - c[m0];
        let mut s1 = D::one();
        let mut s2 = D::one();
        for (dir, count) in [(1.0, p - 1 - m0), (-1.0, m0)] {
            if count == 0 {
                continue;
            }
            let mut ratio = ((d * (2.0 * dir * h) - h * h) / w2).exp();
            let mut g = D::one();
            for _ in 0..count {
                g *= ratio;
                s1 += g;
                s2 += g * g;
                ratio *= step;
            }
        }
        s2 / (s1 * s1)
    }

    /// `r_k^(i)(x)` for `i = 0..out.len()` (at most [`MAX_SERIES`] entries) in `f64`, all at
    /// once: the value and derivatives of [`FuzzyBasis::factor`], one instruction of the
    /// controller's tape. The same `g_km` as [`FuzzyBasis::factor_by_ratios`] on a uniform grid
    /// (else [`FuzzyBasis::factor_direct`]), so `out[0]` is that function's value bit for bit;
    /// each `g_km` is then the exponential of a polynomial in `x` of degree 1 (on a grid:
    /// `g_m(x + t) = g_m e^(m s t)`, `s = 2 h / w^2` upwards, `-s` downwards) or 2 (off a grid),
    /// whose Taylor coefficients follow by the recurrence of `exp`; `S1 = sum g`,
    /// `S2 = sum g^2` and `r = S2 / S1^2` are then truncated Taylor series (coefficients
    /// `f^(i) / i!`), the last by series division (`S1 >= 1`: the largest `g` is 1).
    ///
    /// Written as plain loops over `f64` in a fixed order, so that the C of `ftafc export`
    /// (`crate::export`) can repeat it operation for operation.
    pub fn factor_series(&self, k: usize, x: f64, out: &mut [f64]) {
        let len = out.len();
        assert!(
            (1..=MAX_SERIES).contains(&len),
            "{len} terms of r_k: 1 to {MAX_SERIES}"
        );
        let c = &self.centers[k];
        let p = c.len();
        let w2 = self.widths[k] * self.widths[k];
        let mut s1 = [0.0; MAX_SERIES];
        let mut s2 = [0.0; MAX_SERIES];
        match self.spacing[k] {
            Some((h, step)) => {
                let m0 = nearest_centre(c, h, x);
                let d = x - c[m0];
                s1[0] = 1.0;
                s2[0] = 1.0;
                for (dir, count) in [(1.0, p - 1 - m0), (-1.0, m0)] {
                    if count == 0 {
                        continue;
                    }
                    let mut ratio = ((d * (2.0 * dir * h) - h * h) / w2).exp();
                    let slope = 2.0 * dir * h / w2;
                    // s^i / i!, then the m-th neighbour's terms g (m s)^i / i! and
                    // g^2 (2 m s)^i / i! (m^i and 2^i exact), with no chain through m.
                    let mut pw = [0.0; MAX_SERIES];
                    pw[0] = 1.0;
                    for i in 1..len {
                        pw[i] = pw[i - 1] * slope * RECIP[i];
                    }
                    let mut g = 1.0;
                    for m in 1..=count {
                        g *= ratio;
                        s1[0] += g;
                        s2[0] += g * g;
                        let gg = g * g;
                        let (mut mp, mut two) = (1.0, 1.0);
                        for i in 1..len {
                            mp *= m as f64;
                            two *= 2.0;
                            let c = mp * pw[i];
                            s1[i] += g * c;
                            s2[i] += gg * (c * two);
                        }
                        ratio *= step;
                    }
                }
            }
            None => {
                let shift = self.shift(k, x);
                for &cm in c {
                    let d = x - cm;
                    let g = (-(d * d) / w2 - shift).exp();
                    s1[0] += g;
                    s2[0] += g * g;
                    // g(x + t) = g E(t), E = exp(b1 t + b2 t^2): E_i = (b1 E_(i-1) + 2 b2 E_(i-2)) / i;
                    // g^2 the same with 2 b1, 2 b2.
                    let (b1, b2) = (-2.0 * d / w2, -1.0 / w2);
                    let mut e1 = [0.0; MAX_SERIES];
                    let mut e2 = [0.0; MAX_SERIES];
                    e1[0] = 1.0;
                    e2[0] = 1.0;
                    for i in 1..len {
                        let before = if i >= 2 { e1[i - 2] } else { 0.0 };
                        let before2 = if i >= 2 { e2[i - 2] } else { 0.0 };
                        e1[i] = (b1 * e1[i - 1] + 2.0 * b2 * before) * RECIP[i];
                        e2[i] = (2.0 * b1 * e2[i - 1] + 4.0 * b2 * before2) * RECIP[i];
                        s1[i] += g * e1[i];
                        s2[i] += g * g * e2[i];
                    }
                }
            }
        }
        // r = S2 / q, q = S1^2: r_0 = S2_0 / q_0 (the number path's value),
        // r_i = (S2_i - sum_(l=1..i) q_l r_(i-l)) / q_0.
        let mut q = [0.0; MAX_SERIES];
        let mut r = [0.0; MAX_SERIES];
        q[0] = s1[0] * s1[0];
        r[0] = s2[0] / q[0];
        out[0] = r[0];
        let inv = 1.0 / q[0];
        let mut factorial = 1.0;
        for i in 1..len {
            for l in 0..=i {
                q[i] += s1[l] * s1[i - l];
            }
            let mut num = s2[i];
            for l in 1..=i {
                num -= q[l] * r[i - l];
            }
            r[i] = num * inv;
            factorial *= i as f64;
            out[i] = r[i] * factorial;
        }
    }

    /// A bound of the rounding error of each `out[i]` of [`FuzzyBasis::factor_series`] at `x`
    /// (taken as exact): the same series with every term's absolute value, times `N eps` with
    /// `N = 3 p + 4 i + 16` a generous count of the roundings on any path to the term (`p`
    /// centres: each `g` takes at most `2 p + 3`, the series `2 i`, the division `2 i + 2`).
    #[cfg(test)]
    pub(crate) fn factor_series_rounding(&self, k: usize, x: f64, out: &mut [f64]) {
        let len = out.len();
        let p = self.centers[k].len();
        let mut s1 = [0.0; MAX_SERIES];
        let mut s2 = [0.0; MAX_SERIES];
        let w2 = self.widths[k] * self.widths[k];
        for &cm in &self.centers[k] {
            let d = x - cm;
            let g = (-(d * d) / w2 - self.shift(k, x)).exp();
            // |g (x + t)| <= g e^(|b1| t + |b2| t^2) term by term.
            let (b1, b2) = ((2.0 * d / w2).abs(), 1.0 / w2);
            let mut e1 = [0.0; MAX_SERIES];
            let mut e2 = [0.0; MAX_SERIES];
            e1[0] = 1.0;
            e2[0] = 1.0;
            s1[0] += g;
            s2[0] += g * g;
            for i in 1..len {
                let before = if i >= 2 { e1[i - 2] } else { 0.0 };
                let before2 = if i >= 2 { e2[i - 2] } else { 0.0 };
                e1[i] = (b1 * e1[i - 1] + 2.0 * b2 * before) / i as f64;
                e2[i] = (2.0 * b1 * e2[i - 1] + 4.0 * b2 * before2) / i as f64;
                s1[i] += g * e1[i];
                s2[i] += g * g * e2[i];
            }
        }
        let mut q = [0.0; MAX_SERIES];
        let mut r = [0.0; MAX_SERIES];
        let mut factorial = 1.0;
        for i in 0..len {
            for l in 0..=i {
                q[i] += s1[l] * s1[i - l];
            }
            let mut num = s2[i];
            for l in 1..=i {
                num += q[l] * r[i - l];
            }
            r[i] = num / q[0];
            if i > 0 {
                factorial *= i as f64;
            }
            out[i] = (3 * p + 4 * i + 16) as f64 * f64::EPSILON * r[i] * factorial;
        }
    }

    /// The largest exponent `max_m -(x - c_km)^2 / sigma_k^2` of dimension `k` at `x`: the
    /// shift [`FuzzyBasis::factor`] subtracts, which cancels in the ratio.
    pub fn shift(&self, k: usize, x: f64) -> f64 {
        let w2 = self.widths[k] * self.widths[k];
        self.centers[k]
            .iter()
            .map(|&cm| -(x - cm) * (x - cm) / w2)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// `S_i^T S_i` for `Z_i = x[..i]`.
    pub fn sts<D: Real>(&self, x: &[D]) -> D {
        let mut p = D::from(1.0);
        for (k, &xk) in x.iter().enumerate() {
            p *= self.factor(k, xk);
        }
        p
    }

    /// Brute-force `S^T S` over every rule of the tensor grid (the tests' reference: its cost
    /// is exponential in the dimension).
    #[cfg(test)]
    fn sts_brute_force(&self, x: &[f64]) -> f64 {
        let dims = x.len();
        let sizes: Vec<usize> = (0..dims).map(|k| self.centers[k].len()).collect();
        let total: usize = sizes.iter().product();
        let mut xi = Vec::with_capacity(total);
        for j in 0..total {
            let mut rem = j;
            let mut prod = 1.0;
            for k in 0..dims {
                let m = rem % sizes[k];
                rem /= sizes[k];
                let d = x[k] - self.centers[k][m];
                prod *= (-d * d / (self.widths[k] * self.widths[k])).exp();
            }
            xi.push(prod);
        }
        let sum: f64 = xi.iter().sum();
        xi.iter().map(|v| (v / sum) * (v / sum)).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn factorised_equals_brute_force() {
        let kc = [3.2, 8.0, 1.5, 2.0];
        let basis = FuzzyBasis::uniform(&kc, 5);
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for dims in 1..=4 {
            for _ in 0..50 {
                let x: Vec<f64> = (0..dims).map(|k| rnd() * kc[k]).collect();
                let a = basis.sts(&x);
                let b = basis.sts_brute_force(&x);
                assert!(
                    (a - b).abs() < 1e-13 * b.abs().max(1e-300),
                    "{dims}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn explicit_layout_factorises_too() {
        let basis = FuzzyBasis::explicit(
            vec![vec![-1.0, 0.5, 2.0], vec![-3.0, 0.0, 1.0, 4.0]],
            vec![0.7, 1.9],
        );
        for x in [[0.3, -2.0], [1.9, 3.7], [-0.2, 0.1]] {
            let a = basis.sts(&x);
            let b = basis.sts_brute_force(&x);
            assert!((a - b).abs() < 1e-13 * b);
        }
    }

    #[test]
    fn ratios_agree_with_one_exponential_per_centre_with_their_derivatives() {
        use num_dual::Dual2_64;
        for p in [1, 2, 3, 5, 8] {
            let basis = FuzzyBasis::uniform(&[3.2, 1.5], p);
            for k in 0..2 {
                for i in -60..=60 {
                    let x = f64::from(i) * 0.0731 * basis.width(k).max(0.5);
                    let a = basis.factor_by_ratios(k, Dual2_64::from_re(x).derivative());
                    let b = basis.factor_direct(k, Dual2_64::from_re(x).derivative());
                    for (u, v) in [(a.re, b.re), (a.v1, b.v1), (a.v2, b.v2)] {
                        assert!(
                            (u - v).abs() <= 1e-12 * (1.0 + v.abs()),
                            "p={p} k={k} x={x}: {u} vs {v}"
                        );
                    }
                }
            }
        }
        // Far outside and at the edges: finite, and the same limit.
        let basis = FuzzyBasis::uniform(&[1.0], 5);
        for x in [-1e3, -1.0, 1.0, 1e3] {
            let a: f64 = basis.factor_by_ratios(0, x);
            let b: f64 = basis.factor_direct(0, x);
            assert!((a - b).abs() <= 1e-14 && a.is_finite(), "{x}: {a} vs {b}");
        }
        let nan: f64 = basis.factor_by_ratios(0, f64::NAN);
        assert!(nan.is_nan());
    }

    /// The fused factor's value is the number path's, bit for bit; its derivatives are those of
    /// dual numbers through the same function (orders 1 to 3) and, above, central differences
    /// of the order below (Richardson-extrapolated); on a grid and off one, near the centres
    /// and far outside them.
    #[test]
    fn factor_series_is_the_factor_and_its_derivatives() {
        use num_dual::Dual3_64;
        let grid = FuzzyBasis::uniform(&[3.2, 1.5], 5);
        let off = FuzzyBasis::explicit(vec![vec![-1.0, 0.5, 2.0, 2.2]], vec![0.7]);
        let single = FuzzyBasis::uniform(&[2.0], 1);
        for (basis, k) in [(&grid, 0), (&grid, 1), (&off, 0), (&single, 0)] {
            for i in -40..=40 {
                let x = f64::from(i) * 0.0917 * basis.width(k).max(0.5);
                let mut out = [0.0; 7];
                basis.factor_series(k, x, &mut out);
                let number: f64 = basis.factor(k, x);
                assert_eq!(out[0].to_bits(), number.to_bits(), "x = {x}");
                let d = basis.factor(k, Dual3_64::new(x, 1.0, 0.0, 0.0));
                for (j, want) in [d.v1, d.v2, d.v3].into_iter().enumerate() {
                    let got = out[j + 1];
                    assert!(
                        (got - want).abs() <= 1e-10 * (1.0 + want.abs()),
                        "k = {k}, x = {x}, order {}: {got} vs {want}",
                        j + 1
                    );
                }
                for j in 4..7 {
                    let at = |x: f64| {
                        let mut o = [0.0; 7];
                        basis.factor_series(k, x, &mut o);
                        o[j - 1]
                    };
                    let h = 1e-3 * basis.width(k);
                    let c = |h: f64| (at(x + h) - at(x - h)) / (2.0 * h);
                    let fd = (4.0 * c(h / 2.0) - c(h)) / 3.0;
                    let scale =
                        (1..=j).map(|i| i as f64).product::<f64>() / basis.width(k).powi(j as i32);
                    assert!(
                        (out[j] - fd).abs() <= 1e-5 * (scale + fd.abs()),
                        "k = {k}, x = {x}, order {j}: {} vs {fd}",
                        out[j]
                    );
                }
            }
        }
        // Fewer terms give the same leading terms, bit for bit (the C asks for fewer).
        let (mut a, mut b) = ([0.0; 3], [0.0; 7]);
        grid.factor_series(1, 0.37, &mut a);
        grid.factor_series(1, 0.37, &mut b);
        assert_eq!(a.map(f64::to_bits), [b[0], b[1], b[2]].map(f64::to_bits));
        let mut nan = [0.0; 3];
        grid.factor_series(0, f64::NAN, &mut nan);
        assert!(nan.iter().all(|v| v.is_nan()));
    }

    #[test]
    fn far_from_centres_stays_finite() {
        let basis = FuzzyBasis::uniform(&[1.0], 5);
        let r: f64 = basis.factor(0, 1e3);
        assert!(r.is_finite() && r > 0.0 && r <= 1.0);
    }
}
