//! The controller's explicit state and what one evaluation yields: the adaptive parameters
//! `thetahat` and the Nussbaum argument `zeta` ([`ControllerState`]), kept apart from the
//! design constants; the outputs `u`, `alpha_i`, `z_i`, `e`, the adaptive laws
//! ([`Evaluation`]) and, in error coordinates, the gradients of the `alpha_m` ([`ErrorEvaluation`]).

use super::*;

/// Adaptive state of the controller: `thetahat_1..thetahat_n` and the Nussbaum argument
/// `zeta` (unused for a known direction). Kept apart from the design constants.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControllerState {
    pub(super) theta: [f64; MAXN],
    pub(super) n: usize,
    /// Nussbaum argument `zeta`.
    pub zeta: f64,
}

impl ControllerState {
    /// State with `thetahat = theta` and the given `zeta`, by the rules of docs/method.md §7
    /// ([`crate::controller::design::rule::theta0`] and [`crate::controller::design::rule::zeta0`]).
    pub fn new(theta: &[f64], zeta: f64) -> Result<Self, DesignError> {
        if theta.is_empty() || theta.len() > MAXN {
            return Err(DesignError::UnsupportedOrder {
                n: theta.len(),
                max: MAXN,
            });
        }
        crate::controller::design::rule::theta0(theta)?;
        let mut t = [0.0; MAXN];
        t[..theta.len()].copy_from_slice(theta);
        crate::controller::design::rule::zeta0(zeta)?;
        Ok(ControllerState {
            theta: t,
            n: theta.len(),
            zeta,
        })
    }

    /// Builds a state from raw values without the sign check (for states reached by
    /// integration, where `thetahat` may be any finite value).
    pub fn from_raw(theta: &[f64], zeta: f64) -> Self {
        let mut t = [0.0; MAXN];
        let n = theta.len().min(MAXN);
        t[..n].copy_from_slice(&theta[..n]);
        ControllerState { theta: t, n, zeta }
    }

    /// `thetahat_1..thetahat_n`.
    pub fn theta(&self) -> &[f64] {
        &self.theta[..self.n]
    }
}

/// Everything the controller computes at one point, generic over the scalar: `u`, the
/// virtual controls, the errors and the adaptive-law derivatives.
#[derive(Clone, Copy, Debug)]
pub struct Evaluation<D> {
    pub(super) n: usize,
    /// Control input `u`.
    pub u: D,
    /// `B_n` of the last step (`u = -B_n`, `+B_n` or `N(zeta) B_n`).
    pub b_n: D,
    /// Transformed error `e`.
    pub e: D,
    /// `zeta'` (zero for a known direction).
    pub zeta_dot: D,
    /// Nussbaum gain `N(zeta)` (zero for a known direction).
    pub nussbaum: D,
    pub(super) alpha: [D; MAXN],
    pub(super) z: [D; MAXN],
    pub(super) theta_dot: [D; MAXN],
    pub(super) mu: [f64; MAXN + 1],
    pub(super) k_zn: D,
}

impl<D: Copy + From<f64>> Evaluation<D> {
    /// An evaluation of order `n` with every output zero (filled in place).
    pub(crate) fn zero(n: usize) -> Self {
        let z = D::from(0.0);
        Evaluation {
            n,
            u: z,
            b_n: z,
            e: z,
            zeta_dot: z,
            nussbaum: z,
            alpha: [z; MAXN],
            z: [z; MAXN],
            theta_dot: [z; MAXN],
            mu: [0.0; MAXN + 1],
            k_zn: z,
        }
    }
}

impl<D: Copy> Evaluation<D> {
    /// Plant order.
    pub fn order(&self) -> usize {
        self.n
    }
    /// Virtual controls `alpha_1..alpha_{n-1}`.
    pub fn alpha(&self) -> &[D] {
        &self.alpha[..self.n - 1]
    }
    /// Errors `z_1..z_n` (`z_1 = x_1 - y_d`, `z_i = x_i - alpha_{i-1}`).
    pub fn z(&self) -> &[D] {
        &self.z[..self.n]
    }
    /// Adaptive-law derivatives `thetahat_1'..thetahat_n'`.
    pub fn theta_dot(&self) -> &[D] {
        &self.theta_dot[..self.n]
    }
    /// `mu^(0..n)(t)`.
    pub fn mu(&self) -> &[f64] {
        &self.mu[..self.n + 1]
    }
    /// `k_zn`, the barrier-weighted last error.
    pub fn k_zn(&self) -> D {
        self.k_zn
    }
}

/// The controller output at one point in `f64`.
pub type ControllerOutput = Evaluation<f64>;

/// The controller evaluated from error coordinates (docs/method.md §5a): the rebuilt states, the
/// controller output there, and the exact gradient of every virtual control.
#[derive(Clone, Copy, Debug)]
pub struct ErrorEvaluation<D> {
    pub(super) x: [D; MAXN],
    /// The controller output at the rebuilt state.
    pub ev: Evaluation<D>,
    /// `grads[m - 1]`: gradient of `alpha_m` in the signal layout of [`Design::virtual_control`].
    pub(crate) grads: [[D; MAXV]; MAXN],
    pub(super) yd: [f64; MAXN + 1],
}

impl<D: Scalar> ErrorEvaluation<D> {
    /// An evaluation of order `n` with every output zero (filled in place).
    pub(crate) fn zero(n: usize) -> Self {
        let z = D::from(0.0);
        ErrorEvaluation {
            x: [z; MAXN],
            ev: Evaluation::zero(n),
            grads: [[z; MAXV]; MAXN],
            yd: [0.0; MAXN + 1],
        }
    }

    /// The rebuilt plant state `x_1..x_n` (`x_i = alpha_{i-1} + z_i`).
    pub fn x(&self) -> &[D] {
        &self.x[..self.ev.n]
    }

    /// The reference derivatives `y_d^(0..n)` the controller was evaluated with.
    pub fn yd(&self) -> &[f64] {
        &self.yd[..self.ev.n + 1]
    }

    /// `alpha_m'` along the motion of the loop (docs/method.md §5a), by the chain rule through the exact
    /// partials: `sum_j dalpha/dx_j x_j' + sum_j dalpha/dy_d^(j) y_d^(j+1)
    /// + sum_j dalpha/dmu^(j) mu^(j+1) + sum_j dalpha/dthetahat_j thetahat_j'`, with `xdot`
    /// the true plant derivatives `x_1'..x_m'`.
    pub fn alpha_dot(&self, m: usize, xdot: &[D]) -> D {
        let g = &self.grads[m - 1];
        let (yd, mu) = (&self.yd, &self.ev.mu);
        let mut s = D::from(0.0);
        for j in 1..=m {
            s += g[idx_x(j)] * xdot[j - 1] + g[idx_th(m, j)] * self.ev.theta_dot[j - 1];
        }
        for j in 0..=m {
            s += g[idx_yd(m, j)] * yd[j + 1] + g[idx_mu(m, j)] * mu[j + 1];
        }
        s
    }
}
