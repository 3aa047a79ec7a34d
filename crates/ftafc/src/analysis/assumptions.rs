//! The paper's Assumption 1 checked on the constraint box by sampling: the control gains
//! `g_i = df_i/dx_{i+1}` (`g_n = df_n/du`) must keep one sign and stay away from zero.
//! Also the reference bounds `A_j = sup |y_d^(j)|` the design relies on.

use crate::analysis::sampling::{PRIMES, halton};
use crate::model::plant::Plant;
use crate::model::reference::{Reference, sup_derivatives};
use num_dual::Dual64;

/// Observed range of one control gain.
#[derive(Clone, Debug, PartialEq)]
pub struct GainRange {
    /// 1-based row: `g_i = df_i/dx_{i+1}`, and `g_n = df_n/du`.
    pub index: usize,
    /// Smallest value seen.
    pub min: f64,
    /// Largest value seen.
    pub max: f64,
    /// Smallest `|g_i|` seen.
    pub min_abs: f64,
    /// Where `|g_i|` was smallest: `(t, x, u)`.
    pub min_abs_at: (f64, Vec<f64>, f64),
    /// Number of points evaluated (non-finite values are skipped and counted in `non_finite`).
    pub samples: usize,
    /// Points where `g_i` was not finite.
    pub non_finite: usize,
}

/// Sign of a gain over the box.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sign {
    /// `g > tol` everywhere.
    Positive,
    /// `g < -tol` everywhere.
    Negative,
    /// Both signs (or zero) seen.
    Either,
    /// One sign but `|g|` comes within the tolerance of zero.
    NearZero,
}

impl GainRange {
    /// Classifies with relative tolerance `rel` of the largest `|g|` (and absolute `1e-12`).
    pub fn sign(&self, rel: f64) -> Sign {
        let tol = self.tolerance(rel);
        // Values within the tolerance of zero (rounding of a vanishing gain) count as zero.
        let pos = self.max > tol;
        let neg = self.min < -tol;
        match (pos, neg) {
            (true, true) => Sign::Either,
            (true, false) if self.min_abs > tol && self.min > 0.0 => Sign::Positive,
            (false, true) if self.min_abs > tol && self.max < 0.0 => Sign::Negative,
            _ => Sign::NearZero,
        }
    }

    /// The tolerance of [`GainRange::sign`]: `rel` times the largest `|g|`, at least `1e-12`.
    pub fn tolerance(&self, rel: f64) -> f64 {
        (rel * self.min.abs().max(self.max.abs())).max(1e-12)
    }
}

/// Samples the box `|x_i| < k_ci` (at `shrink * k_ci`), `u` in `u_range` and `t` in
/// `[0, t_end]` on `samples` Halton points plus every corner (at `t = 0`), and returns the range
/// of each `g_i`.
pub fn control_gains<P: Plant>(
    plant: &P,
    k_c: &[f64],
    u_range: [f64; 2],
    t_end: f64,
    samples: usize,
) -> Vec<GainRange> {
    let n = plant.order();
    let shrink = 0.999;
    let mut out: Vec<GainRange> = (1..=n)
        .map(|index| GainRange {
            index,
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            min_abs: f64::INFINITY,
            min_abs_at: (0.0, vec![0.0; n], 0.0),
            samples: 0,
            non_finite: 0,
        })
        .collect();
    let eval = |t: f64, x: &[f64], u: f64, out: &mut Vec<GainRange>| {
        // (x, u) moving along x_{i+1} (u for the last row): g_i = df_i/dx_{i+1}.
        let mut xu = x.to_vec();
        xu.push(u);
        let mut d = vec![Dual64::from(0.0); n + 1];
        for i in 0..n {
            crate::scalar::seed::unit(&xu, i + 1, &mut d);
            let mut dx = vec![Dual64::from(0.0); n];
            plant.f(t, &d[..n], d[n], &mut dx);
            let g = dx[i].eps;
            let r = &mut out[i];
            if !g.is_finite() || !dx[i].re.is_finite() {
                r.non_finite += 1;
                continue;
            }
            r.samples += 1;
            r.min = r.min.min(g);
            r.max = r.max.max(g);
            if g.abs() < r.min_abs {
                r.min_abs = g.abs();
                r.min_abs_at = (t, x.to_vec(), u);
            }
        }
    };
    let mut x = vec![0.0; n];
    for k in 1..=samples {
        for i in 0..n {
            x[i] = (2.0 * halton(k, PRIMES[i]) - 1.0) * shrink * k_c[i];
        }
        let u = u_range[0] + (u_range[1] - u_range[0]) * halton(k, PRIMES[n % PRIMES.len()]);
        let t = t_end * halton(k, PRIMES[(n + 1) % PRIMES.len()]);
        eval(t, &x, u, &mut out);
    }
    for mask in 0..(1usize << (n + 1)) {
        for i in 0..n {
            x[i] = if mask >> i & 1 == 1 { shrink } else { -shrink } * k_c[i];
        }
        let u = if mask >> n & 1 == 1 {
            u_range[1]
        } else {
            u_range[0]
        };
        eval(0.0, &x, u, &mut out);
    }
    out
}

/// `A_j = sup |y_d^(j)|` for `j = 0..=order` over `[0, t_end]`, sampled at 20 000 uniform
/// points (the one place that samples them: `check`, the rules and the feasibility set all
/// take their `A_j` from here).
pub fn reference_bounds<R: Reference>(r: &R, t_end: f64, order: usize) -> Vec<f64> {
    let mut a = vec![0.0; order + 1];
    sup_derivatives(r, t_end, 20_000, &mut a);
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::plant::{InvertedPendulum, PaperExample1};

    #[test]
    fn paper_plants_have_positive_gains() {
        let g = control_gains(&PaperExample1, &[3.2, 8.0], [-100.0, 100.0], 20.0, 2000);
        assert_eq!(g[0].sign(1e-6), Sign::Positive);
        assert!((g[0].min - 1.0).abs() < 1e-12 && (g[0].max - 1.0).abs() < 1e-12);
        assert_eq!(g[1].sign(1e-6), Sign::Positive);
        assert!(g[1].min >= 1.0 && g[1].max <= 1.0 + 3.2f64.powi(2));
        assert!(g[1].max > 10.0, "corners reach 1 + 3.2^2: {}", g[1].max);
        let p = InvertedPendulum::default();
        let g = control_gains(&p, &[1.2, 3.5], [-100.0, 100.0], 20.0, 2000);
        assert_eq!(g[1].sign(1e-6), Sign::Positive);
        let g2 = control_gains(&p, &[2.0, 3.5], [-100.0, 100.0], 20.0, 2000);
        assert_eq!(
            g2[1].sign(1e-6),
            Sign::Either,
            "cos x1 changes sign beyond pi/2"
        );
    }
}
