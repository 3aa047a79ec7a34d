//! The signals each step of the recursion reads (states, `y_d^(j)`, `mu^(j)`, `thetahat_j`), their
//! layout as the `4m + 2` arguments of `alpha_m` ([`signal_count`], [`pack_signals`]), the instant
//! of an evaluation and what one step hands the next.

use super::*;

/// Size of the gradient of `alpha_{n-1}` for the largest `n`.
pub(crate) const MAXV: usize = 4 * (MAXN - 1) + 2;

/// The signals of time at one instant `t`: the reference derivatives `y_d^(0..n)(t)` and the
/// performance function `mu^(0..n)(t)` (docs/method.md §3, §4). Built by [`Design::clock`]; a loop that
/// evaluates the controller many times at the same instant (the stages of an implicit step)
/// builds it once.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Clock {
    pub(crate) t: f64,
    pub(crate) yd: [f64; MAXN + 1],
    pub(crate) mu: [f64; MAXN + 1],
}

/// The signals step `i` is a function of (only the first entries are used at a level).
#[derive(Clone, Copy)]
pub(crate) struct Signals<D> {
    pub(crate) x: [D; MAXN],
    pub(crate) yd: [D; MAXN + 1],
    pub(crate) mu: [D; MAXN + 1],
    pub(crate) th: [D; MAXN],
    /// Rounding corrections of the errors: step `i` uses `z_i = x_i - alpha_{i-1} + dz_i`.
    /// Zero in state coordinates; in error coordinates `dz_i` is the rounding error of the
    /// rebuilt `x_i = alpha_{i-1} + z_i`, so that `z_i` keeps its full relative precision.
    pub(crate) dz: [D; MAXN],
}

impl<D: Copy> Signals<D> {
    /// Every signal set to `v`.
    pub(crate) fn splat(v: D) -> Self {
        Signals {
            x: [v; MAXN],
            yd: [v; MAXN + 1],
            mu: [v; MAXN + 1],
            th: [v; MAXN],
            dz: [v; MAXN],
        }
    }
}

/// What steps `1..i` produce, in the scalar they were evaluated in.
#[derive(Clone, Copy)]
pub(crate) struct StepOut<D> {
    /// `alpha_1..alpha_i`; the slot of step `i` holds `-B_i`.
    pub(crate) alpha: [D; MAXN],
    pub(crate) z: [D; MAXN],
    pub(crate) theta_dot: [D; MAXN],
    pub(crate) kz: D,
    pub(crate) e: D,
    /// `S_j^T S_j` for `j = 1..i` (prefix products of the factorised fuzzy basis), which step
    /// `i + 1` extends by one factor instead of forming again.
    pub(crate) sts: [D; MAXN],
}

impl<D: Copy + From<f64>> StepOut<D> {
    /// Every output zero.
    pub(crate) fn zero() -> Self {
        let z = D::from(0.0);
        StepOut {
            alpha: [z; MAXN],
            z: [z; MAXN],
            theta_dot: [z; MAXN],
            kz: z,
            e: z,
            sts: [z; MAXN],
        }
    }
}

/// Steps `1..i-1` seen from step `i`: values, and the gradient of `alpha_{i-1}`.
pub(crate) struct Lower<D> {
    pub(crate) out: StepOut<D>,
    pub(crate) grad: [D; MAXV],
}

impl<D: Copy + From<f64>> Lower<D> {
    pub(super) fn zero() -> Self {
        Lower {
            out: StepOut::zero(),
            grad: [D::from(0.0); MAXV],
        }
    }
}

/// Index of a signal in the gradient of `alpha_m`:
/// `x_1..x_m`, `y_d^(0..m)`, `mu^(0..m)`, `thetahat_1..thetahat_m`.
#[inline]
pub(crate) fn idx_x(j: usize) -> usize {
    j - 1
}
#[inline]
pub(crate) fn idx_yd(m: usize, j: usize) -> usize {
    m + j
}
#[inline]
pub(crate) fn idx_mu(m: usize, j: usize) -> usize {
    2 * m + 1 + j
}
#[inline]
pub(crate) fn idx_th(m: usize, j: usize) -> usize {
    3 * m + 1 + j
}

/// Number of signals `alpha_m` depends on: `4m + 2`.
pub fn signal_count(m: usize) -> usize {
    4 * m + 2
}

/// The `4m + 2` signals of `alpha_m` as the slice [`Design::virtual_control`] takes:
/// `x_1..x_m`, `y_d^(0..m)`, `mu^(0..m)`, `thetahat_1..thetahat_m` (the one layout the
/// recursion, the engine and the feasibility search share).
pub fn pack_signals(m: usize, x: &[f64], yd: &[f64], mu: &[f64], theta: &[f64]) -> Vec<f64> {
    let mut v = vec![0.0; signal_count(m)];
    for j in 1..=m {
        v[idx_x(j)] = x[j - 1];
        v[idx_th(m, j)] = theta[j - 1];
    }
    for j in 0..=m {
        v[idx_yd(m, j)] = yd[j];
        v[idx_mu(m, j)] = mu[j];
    }
    v
}

pub(super) fn signals_from_slice(m: usize, v: &[f64]) -> Signals<f64> {
    let mut s = Signals::splat(0.0);
    for j in 1..=m {
        s.x[j - 1] = v[idx_x(j)];
        s.th[j - 1] = v[idx_th(m, j)];
    }
    for j in 0..=m {
        s.yd[j] = v[idx_yd(m, j)];
        s.mu[j] = v[idx_mu(m, j)];
    }
    s
}
