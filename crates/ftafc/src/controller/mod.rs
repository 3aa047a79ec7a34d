//! The backstepping recursion of docs/method.md §4 (known control direction) and §6 (Nussbaum gain).
//!
//! Step `i` needs the exact partial derivatives of the virtual control `alpha_{i-1}` with
//! respect to every signal it depends on,
//! `v_{i-1} = (x_1..x_{i-1}, y_d^(0..i-1), mu^(0..i-1), thetahat_1..thetahat_{i-1})`
//! (`4(i-1) + 2` variables). They are obtained by evaluating steps `1..i-1` over a num-dual
//! gradient number `DualSVec<D, 4(i-1)+2>` whose inner scalar `D` is the scalar of step `i`.
//! Step `i+1` differentiates step `i` again, so for order `n` the derivatives nest to depth
//! `n - 1`; the depth is fixed at compile time by the functions `level1..level5`.
//! Every numeric routine is written once, generic over [`Scalar`].

pub mod design;
pub mod engine;

use crate::controller::design::{Design, DesignError, Direction, Evaluator};
use crate::controller::engine::{Leaves, Tangent, Tape};
use crate::law::barrier;
use crate::law::nussbaum;
use crate::law::performance::{phi_term, transformed_error, varphi};
use crate::scalar::MAX_ORDER;
use crate::scalar::Scalar;
use crate::scalar::{Grad, Real};
use num_dual::DualSVec;
use thiserror::Error;

const MAXN: usize = MAX_ORDER;
/// Size of the gradient of `alpha_{n-1}` for the largest `n`.
pub(crate) const MAXV: usize = 4 * (MAXN - 1) + 2;

/// Why the controller cannot be evaluated at a point (docs/method.md §5). Indices are 1-based.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum Fault {
    /// `|z1| >= mu(t)`: the tracking error left the performance funnel.
    #[error("tracking error left the funnel: |z1| = {} >= mu = {mu}", z1.abs())]
    FunnelExit { z1: f64, mu: f64 },
    /// `|x_i| >= k_ci`.
    #[error("state constraint breached: |x{index}| = {} >= k_c{index} = {bound}", value.abs())]
    StateConstraint {
        index: usize,
        value: f64,
        bound: f64,
    },
    /// `|alpha_{i-1}| >= k_ci` (`index` is `i - 1`).
    #[error("virtual control outside the next constraint: |alpha{index}| = {} >= k_c{} = {bound}", value.abs(), index + 1)]
    VirtualControl {
        index: usize,
        value: f64,
        bound: f64,
    },
    /// `exp(zeta^2)` of the Nussbaum gain overflows f64.
    #[error("Nussbaum gain overflow: |zeta| = {zeta} > {limit} (exp(zeta^2) beyond f64)")]
    NussbaumOverflow { zeta: f64, limit: f64 },
    /// A value stopped being finite.
    #[error("non-finite value in {what}")]
    NonFinite { what: &'static str },
    /// Wrong number of entries in an input slice.
    #[error("{what} has {got} entries, expected {expected}")]
    Length {
        what: &'static str,
        expected: usize,
        got: usize,
    },
}

/// A [`Fault`] and the time it happened at (a loop evaluated along a path of times).
#[derive(Clone, Debug, PartialEq, Error)]
#[error("t = {t}: {fault}")]
pub struct FaultAt {
    /// The time.
    pub t: f64,
    /// What failed.
    pub fault: Fault,
}

/// An admissibility check of the recursion (docs/method.md §5), `|v| < bound`: where it fails the
/// point is outside the controller's domain and the check names the [`Fault`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Guard {
    /// `|z1| < mu(t)` (step 1).
    Funnel,
    /// `|x_i| < k_ci` (step `i`).
    State(usize),
    /// `|alpha_m| < k_c(m+1)` (step `m + 1`).
    VirtualControl(usize),
}

impl Guard {
    /// Checks `|v| < bound` (false for NaN) and names the fault where it fails.
    pub fn check(self, v: f64, bound: f64) -> Result<(), Fault> {
        if v.abs() < bound {
            return Ok(());
        }
        Err(match (self, v.is_finite()) {
            (Guard::Funnel, true) => Fault::FunnelExit { z1: v, mu: bound },
            (Guard::Funnel, false) => Fault::NonFinite { what: "z1" },
            (Guard::State(index), true) => Fault::StateConstraint {
                index,
                value: v,
                bound,
            },
            (Guard::State(_), false) => Fault::NonFinite { what: "x" },
            (Guard::VirtualControl(index), true) => Fault::VirtualControl {
                index,
                value: v,
                bound,
            },
            (Guard::VirtualControl(_), false) => Fault::NonFinite { what: "alpha" },
        })
    }
}

/// Adaptive state of the controller: `thetahat_1..thetahat_n` and the Nussbaum argument
/// `zeta` (unused for a known direction). Kept apart from the design constants.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControllerState {
    theta: [f64; MAXN],
    n: usize,
    /// Nussbaum argument `zeta`.
    pub zeta: f64,
}

impl ControllerState {
    /// State with `thetahat = theta` and the given `zeta`; checks `thetahat_i >= 0` and
    /// finiteness (docs/method.md §7).
    pub fn new(theta: &[f64], zeta: f64) -> Result<Self, DesignError> {
        if theta.is_empty() || theta.len() > MAXN {
            return Err(DesignError::UnsupportedOrder {
                n: theta.len(),
                max: MAXN,
            });
        }
        let mut t = [0.0; MAXN];
        for (i, &v) in theta.iter().enumerate() {
            if !v.is_finite() {
                return Err(DesignError::NonFinite {
                    name: format!("theta0[{}]", i + 1),
                    value: v,
                });
            }
            if v < 0.0 {
                return Err(DesignError::NegativeTheta {
                    index: i + 1,
                    value: v,
                });
            }
            t[i] = v;
        }
        if !zeta.is_finite() {
            return Err(DesignError::NonFinite {
                name: "zeta0".into(),
                value: zeta,
            });
        }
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
    n: usize,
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
    alpha: [D; MAXN],
    z: [D; MAXN],
    theta_dot: [D; MAXN],
    mu: [f64; MAXN + 1],
    k_zn: D,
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
    fn zero() -> Self {
        Lower {
            out: StepOut::zero(),
            grad: [D::from(0.0); MAXV],
        }
    }
}

/// One level of the recursion: steps `1..i` evaluated into the output (written in place: the
/// outputs of the nested numbers are large, and returning them by value copied them at every
/// level).
type Level<D> = fn(&Design, &Signals<D>, &mut StepOut<D>) -> Result<(), Fault>;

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

/// A number carrying a value in `D` and its gradient in `M` signals: what the steps below
/// step `i` are lifted into to give the gradient of `alpha_{i-1}` ([`lift`]). Over any `D`
/// that is num-dual's `DualSVec<D, M>`; an `f64` evaluation's innermost level may use the dense
/// [`Grad`] instead.
pub(crate) trait Lifted<D>: Real {
    /// Directions.
    const M: usize;
    /// `x` as a constant.
    fn constant(x: D) -> Self;
    /// `x` moving along direction `k`.
    fn seed(x: D, k: usize) -> Self;
    /// The value.
    fn value(&self) -> D;
    /// The gradient, into `out` (`M` entries).
    fn gradient(&self, out: &mut [D]);
}

impl<D: Scalar, const M: usize> Lifted<D> for DualSVec<D, M> {
    const M: usize = M;
    fn constant(x: D) -> Self {
        DualSVec::from_re(x)
    }
    fn seed(x: D, k: usize) -> Self {
        DualSVec::from_re(x).derivative(k)
    }
    fn value(&self) -> D {
        self.re
    }
    fn gradient(&self, out: &mut [D]) {
        match &self.eps.0 {
            Some(g) => out[..M].copy_from_slice(g.as_slice()),
            None => out[..M].fill(D::from(0.0)),
        }
    }
}

impl<const M: usize> Lifted<f64> for Grad<M> {
    const M: usize = M;
    fn constant(x: f64) -> Self {
        Grad::from(x)
    }
    fn seed(x: f64, k: usize) -> Self {
        Grad::seed(x, k)
    }
    fn value(&self) -> f64 {
        self.re
    }
    fn gradient(&self, out: &mut [f64]) {
        out[..M].copy_from_slice(&self.g);
    }
}

/// Evaluates steps `1..m` over gradient numbers `U` seeded in the `4m + 2` signals of
/// `alpha_m` and projects the result back to `D`, into `lower`.
#[inline]
fn lift<D: Scalar, U: Lifted<D>>(
    d: &Design,
    m: usize,
    v: &Signals<D>,
    level: Level<U>,
    lower: &mut Lower<D>,
) -> Result<(), Fault> {
    debug_assert_eq!(U::M, 4 * m + 2);
    let mut s = Signals {
        x: v.x.map(U::constant),
        yd: v.yd.map(U::constant),
        mu: v.mu.map(U::constant),
        th: v.th.map(U::constant),
        dz: v.dz.map(U::constant),
    };
    for j in 1..=m {
        s.x[j - 1] = U::seed(v.x[j - 1], idx_x(j));
        s.th[j - 1] = U::seed(v.th[j - 1], idx_th(m, j));
    }
    for j in 0..=m {
        s.yd[j] = U::seed(v.yd[j], idx_yd(m, j));
        s.mu[j] = U::seed(v.mu[j], idx_mu(m, j));
    }
    let mut o = StepOut::zero();
    level(d, &s, &mut o)?;
    o.alpha[m - 1].gradient(&mut lower.grad);
    let out = &mut lower.out;
    for k in 0..MAXN {
        out.alpha[k] = o.alpha[k].value();
        out.z[k] = o.z[k].value();
        out.theta_dot[k] = o.theta_dot[k].value();
        out.sts[k] = o.sts[k].value();
    }
    out.kz = o.kz.value();
    out.e = o.e.value();
    Ok(())
}

/// Step 1 (docs/method.md §4): `alpha_1` and `thetahat_1'`.
pub(crate) fn level1<D: Real>(
    d: &Design,
    v: &Signals<D>,
    out: &mut StepOut<D>,
) -> Result<(), Fault> {
    let z1 = v.x[0] - v.yd[0];
    let mu = v.mu[0];
    D::guard(Guard::Funnel, z1, mu)?;
    let e = transformed_error(z1, mu);
    let vp = varphi(e, mu);
    let ph = phi_term(z1, mu, v.mu[1], vp);
    let s1 = d.fuzzy.factor(0, v.x[0]);
    let a2 = 2.0 * d.a[0] * d.a[0];
    let evp = e * vp;
    let dyd = v.yd[1];
    let alpha1 = -(e * d.k[0] / vp)
        - v.th[0] * evp * s1 / a2
        - evp * dyd * dyd * 0.5
        - evp
        - e * ph * ph / (vp * 2.0);
    let kz1 = evp;
    let thdot1 = kz1 * kz1 * s1 * (d.beta[0] / a2) - v.th[0] * (d.beta[0] * d.sigma[0]);
    *out = StepOut::zero();
    out.kz = kz1;
    out.e = e;
    out.alpha[0] = alpha1;
    out.z[0] = z1;
    out.theta_dot[0] = thdot1;
    out.sts[0] = s1;
    Ok(())
}

/// Step `i >= 2` (docs/method.md §4): `-B_i` (which is `alpha_i` for `i < n`) and `thetahat_i'`.
pub(crate) fn step<D: Real>(
    d: &Design,
    i: usize,
    v: &Signals<D>,
    lower: &Lower<D>,
    out: &mut StepOut<D>,
) -> Result<(), Fault> {
    let m = i - 1;
    let k = d.k_c[i - 1];
    let xi = v.x[i - 1];
    let ap = lower.out.alpha[m - 1];
    D::guard(Guard::State(i), xi, D::from(k))?;
    D::guard(Guard::VirtualControl(m), ap, D::from(k))?;
    let g = &lower.grad;
    let z = xi - ap + v.dz[i - 1];
    let ci = barrier::c(k, xi);
    let kzi = barrier::k_z(k, xi, z);
    let rho = barrier::rho(k, xi, ap);

    // S_j^T S_j for j = 1..i as prefix products of the factorised basis: the lower steps
    // formed them up to i - 1 (the values, with their derivatives in D, are the same).
    let mut sts = lower.out.sts;
    sts[i - 1] = sts[i - 2] * d.fuzzy.factor(i - 1, v.x[i - 1]);

    let half = 0.5;
    let mut bracket = D::from(0.0);
    let mut h_sum = D::from(0.0);
    for j in 1..=m {
        let gx = g[idx_x(j)];
        let t = gx * v.x[j];
        bracket += t * t * half + gx * gx;
        h_sum += gx * gx * sts[j - 1];
        let gth = g[idx_th(m, j)] * lower.out.theta_dot[j - 1];
        bracket += gth * gth * half;
    }
    for j in 0..=m {
        let gy = g[idx_yd(m, j)] * v.yd[j + 1];
        let gm = g[idx_mu(m, j)] * v.mu[j + 1];
        bracket += (gy * gy + gm * gm) * half;
    }
    let zrc = z * rho * rho * ci;
    let phi = kzi + zrc * bracket;
    let h = kzi * sts[i - 1] + zrc * h_sum;
    let a2 = 2.0 * d.a[i - 1] * d.a[i - 1];
    let kzp = lower.out.kz;
    let b = z * d.k[i - 1] + kzp * kzp * z * ci * half + phi + v.th[i - 1] * h / a2;
    let thdot = kzi * h * (d.beta[i - 1] / a2) - v.th[i - 1] * (d.beta[i - 1] * d.sigma[i - 1]);

    *out = lower.out;
    out.alpha[i - 1] = -b;
    out.z[i - 1] = z;
    out.theta_dot[i - 1] = thdot;
    out.kz = kzi;
    out.sts = sts;
    Ok(())
}

fn level2<D: Scalar>(d: &Design, v: &Signals<D>, out: &mut StepOut<D>) -> Result<(), Fault> {
    let mut lower = Lower::zero();
    lift::<D, DualSVec<D, 6>>(d, 1, v, level1, &mut lower)?;
    step(d, 2, v, &lower, out)
}
fn level3<D: Scalar>(d: &Design, v: &Signals<D>, out: &mut StepOut<D>) -> Result<(), Fault> {
    let mut lower = Lower::zero();
    lift::<D, DualSVec<D, 10>>(d, 2, v, level2, &mut lower)?;
    step(d, 3, v, &lower, out)
}
fn level4<D: Scalar>(d: &Design, v: &Signals<D>, out: &mut StepOut<D>) -> Result<(), Fault> {
    let mut lower = Lower::zero();
    lift::<D, DualSVec<D, 14>>(d, 3, v, level3, &mut lower)?;
    step(d, 4, v, &lower, out)
}
fn level5<D: Scalar>(d: &Design, v: &Signals<D>, out: &mut StepOut<D>) -> Result<(), Fault> {
    let mut lower = Lower::zero();
    lift::<D, DualSVec<D, 18>>(d, 4, v, level4, &mut lower)?;
    step(d, 5, v, &lower, out)
}

/// The controller evaluated from error coordinates (docs/method.md §5a): the rebuilt states, the
/// controller output there, and the exact gradient of every virtual control.
#[derive(Clone, Copy, Debug)]
pub struct ErrorEvaluation<D> {
    x: [D; MAXN],
    /// The controller output at the rebuilt state.
    pub ev: Evaluation<D>,
    /// `grads[m - 1]`: gradient of `alpha_m` in the signal layout of [`Design::virtual_control`].
    pub(crate) grads: [[D; MAXV]; MAXN],
    yd: [f64; MAXN + 1],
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

/// The recursion of one order in error coordinates: steps `1..n-1` in turn, each lifted to
/// give `alpha_m` with its gradient and so `x_{m+1} = alpha_m + z_{m+1}`, then step `n`.
pub(crate) type Rebuild<D> = fn(
    &Design,
    &mut Signals<D>,
    &[D; MAXN],
    &mut [[D; MAXV]; MAXN],
    &mut StepOut<D>,
) -> Result<(), Fault>;

macro_rules! rebuild {
    ($name:ident, $n:literal, $(($m:literal, $len:literal, $level:ident)),+) => {
        pub(crate) fn $name<D: Scalar>(
            d: &Design,
            s: &mut Signals<D>,
            z: &[D; MAXN],
            grads: &mut [[D; MAXV]; MAXN],
            out: &mut StepOut<D>,
        ) -> Result<(), Fault> {
            let mut lower = Lower::zero();
            $(
                rebuild_level::<D, DualSVec<D, $len>>(d, $m, s, z, grads, $level, &mut lower)?;
            )+
            step(d, $n, s, &lower, out)
        }
    };
}

/// Lifts steps `1..m` ([`lift`]) for `alpha_m` and its gradient, and rebuilds
/// `x_{m+1} = alpha_m + z_{m+1}` with the rounding error of the sum.
fn rebuild_level<D: Scalar, U: Lifted<D>>(
    d: &Design,
    m: usize,
    s: &mut Signals<D>,
    z: &[D; MAXN],
    grads: &mut [[D; MAXV]; MAXN],
    level: Level<U>,
    lower: &mut Lower<D>,
) -> Result<(), Fault> {
    lift::<D, U>(d, m, s, level, lower)?;
    grads[m - 1] = lower.grad;
    let a = lower.out.alpha[m - 1];
    let x = a + z[m];
    // The rounding error of the sum (Knuth's TwoSum), so step m + 1 sees z exactly.
    let bz = x - a;
    s.dz[m] = (a - (x - bz)) + (z[m] - bz);
    s.x[m] = x;
    Ok(())
}

/// [`rebuild2`] in `f64`, with step 1 lifted into the dense [`Grad`] (same arithmetic as the
/// generic path, a fraction of its cost).
fn rebuild2_values(
    d: &Design,
    s: &mut Signals<f64>,
    z: &[f64; MAXN],
    grads: &mut [[f64; MAXV]; MAXN],
    out: &mut StepOut<f64>,
) -> Result<(), Fault> {
    let mut lower = Lower::zero();
    rebuild_level::<f64, Grad<6>>(d, 1, s, z, grads, level1, &mut lower)?;
    step(d, 2, s, &lower, out)
}

/// The error-coordinate recursion of order `n` in `f64`: [`rebuild_fn`], by the dense
/// gradient number at order 2.
pub(crate) fn rebuild_values(n: usize) -> Rebuild<f64> {
    if n == 2 {
        rebuild2_values
    } else {
        rebuild_fn::<f64>(n)
    }
}
rebuild!(rebuild2, 2, (1, 6, level1));
rebuild!(rebuild3, 3, (1, 6, level1), (2, 10, level2));
rebuild!(
    rebuild4,
    4,
    (1, 6, level1),
    (2, 10, level2),
    (3, 14, level3)
);
rebuild!(
    rebuild5,
    5,
    (1, 6, level1),
    (2, 10, level2),
    (3, 14, level3),
    (4, 18, level4)
);

/// The error-coordinate recursion of order `n` over `D`.
pub(crate) fn rebuild_fn<D: Scalar>(n: usize) -> Rebuild<D> {
    match n {
        2 => rebuild2::<D>,
        3 => rebuild3::<D>,
        4 => rebuild4::<D>,
        5 => rebuild5::<D>,
        _ => unreachable!("the builder admits 2 <= n <= MAX_ORDER"),
    }
}

/// Stack the nested dual numbers of order `n` need, as a rough upper bound.
fn stack_need<D>(n: usize) -> usize {
    // Components of the innermost number: prod over levels of (4m + 3).
    let comps: usize = (1..n).map(|m| 4 * m + 3).product();
    comps * std::mem::size_of::<D>() * 400
}

/// Runs `f`, an evaluation whose dual numbers nest as for order `n` over `D`, on a stack large
/// enough for them: from `n = 4` on they may exceed a thread's default stack.
fn on_stack<D, T>(n: usize, f: impl FnOnce() -> T) -> T {
    if n >= 4 {
        stacker::maybe_grow(stack_need::<D>(n), 2 * stack_need::<D>(n), f)
    } else {
        f()
    }
}

impl Design {
    /// Evaluates the controller at time `t` (docs/method.md §4, §6) for plant state `x`
    /// (`n` entries), reference derivatives `yd = y_d^(0..n)` (`n + 1` entries) and the
    /// adaptive state. Returns `u`, every `alpha_i`, `z_i`, `e`, `mu^(0..n)`, `thetahat'` and
    /// `zeta'`, or the [`Fault`] that makes the point inadmissible.
    ///
    /// No heap allocation for `n <= 3`; for `n >= 4` the nested dual numbers may need a larger
    /// stack, which is then allocated for the call.
    pub fn evaluate(
        &self,
        t: f64,
        x: &[f64],
        yd: &[f64],
        state: &ControllerState,
    ) -> Result<ControllerOutput, Fault> {
        self.evaluate_in(t, x, yd, state.theta(), state.zeta)
    }

    /// The tape of the evaluation engine ([`crate::controller::engine`]) if this design's values
    /// are evaluated by it: always with [`Evaluator::Engine`], from order [`ENGINE_FROM`] on with
    /// [`Evaluator::Auto`], never with [`Evaluator::Nested`]. Recorded on first use.
    pub fn tape(&self) -> Option<&Tape> {
        self.tape_for(0)
    }

    /// The tape for an evaluation carrying `k` tangent directions: as [`Design::tape`] for
    /// values (`k = 0`); with [`Evaluator::Auto`] derivatives (the closed-loop Jacobian, input
    /// gains) go by the engine at every order, where it is faster than the nested numbers from
    /// `n = 2` on (the Jacobian of order 2: 2.8 against 8.4 us).
    fn tape_for(&self, k: usize) -> Option<&Tape> {
        let engine = match self.evaluator {
            Evaluator::Nested => false,
            Evaluator::Engine => true,
            Evaluator::Auto => k > 0 || self.n >= ENGINE_FROM,
        };
        if engine { self.engine.get(self) } else { None }
    }

    /// [`Design::evaluate`] over `f64` or a first-order dual number, by the evaluation engine
    /// where the design uses it ([`Design::tape`]) and by nested dual numbers otherwise.
    pub fn evaluate_in<T: Tangent>(
        &self,
        t: f64,
        x: &[T],
        yd: &[f64],
        theta: &[T],
        zeta: T,
    ) -> Result<Evaluation<T>, Fault> {
        let Some(tape) = self.tape_for(T::K) else {
            return self.evaluate_generic(t, x, yd, theta, zeta);
        };
        let clock = self.clock(t, yd)?;
        self.check_inputs(x, self.n, theta, zeta)?;
        let (mut o, mut xs) = (StepOut::zero(), [T::from(0.0); MAXN]);
        let yd = &clock.yd[..self.n + 1];
        tape.run(
            Leaves::State(x),
            yd,
            &clock.mu,
            theta,
            None,
            &mut o,
            &mut xs,
        )?;
        let mut ev = Evaluation::zero(self.n);
        self.finish(&o, clock.mu, zeta, &mut ev)?;
        Ok(ev)
    }

    /// [`Design::evaluate`] over any scalar by nested dual numbers (the reference path): with
    /// dual numbers in `x`, `theta` and `zeta` it yields exact derivatives of the controller
    /// outputs (the closed-loop Jacobian).
    pub fn evaluate_generic<D: Scalar>(
        &self,
        t: f64,
        x: &[D],
        yd: &[f64],
        theta: &[D],
        zeta: D,
    ) -> Result<Evaluation<D>, Fault> {
        let n = self.n;
        let clock = self.clock(t, yd)?;
        let s = self.signals(&clock, x, n, theta, zeta)?;
        let mut o = StepOut::zero();
        on_stack::<D, _>(n, || match n {
            2 => level2(self, &s, &mut o),
            3 => level3(self, &s, &mut o),
            4 => level4(self, &s, &mut o),
            5 => level5(self, &s, &mut o),
            _ => unreachable!("the builder admits 2 <= n <= MAX_ORDER"),
        })?;
        let mut ev = Evaluation::zero(n);
        self.finish(&o, clock.mu, zeta, &mut ev)?;
        Ok(ev)
    }

    /// The controller from the error coordinates of docs/method.md §5a: the states are rebuilt in order,
    /// `x_1 = x1`, `x_i = alpha_{i-1}(x_1..x_{i-1}, ...) + z_i` (`z = [z_2..z_n]`), and the
    /// controller is evaluated there. The result also holds the exact gradient of every
    /// `alpha_m`, from which [`ErrorEvaluation::alpha_dot`] forms `alpha_m'`.
    pub fn evaluate_error_generic<D: Scalar>(
        &self,
        t: f64,
        x1: D,
        z: &[D],
        yd: &[f64],
        theta: &[D],
        zeta: D,
    ) -> Result<ErrorEvaluation<D>, Fault> {
        let clock = self.clock(t, yd)?;
        let mut out = ErrorEvaluation::zero(self.n);
        self.evaluate_error_with(
            rebuild_fn::<D>(self.n),
            &clock,
            x1,
            z,
            theta,
            zeta,
            &mut out,
        )?;
        Ok(out)
    }

    /// [`Design::evaluate_error_generic`] over `f64` or a first-order dual number at the instant
    /// `clock`, into `out`: by the evaluation engine where the design uses it
    /// ([`Design::tape`]), else by `rebuild` (the nested recursion of the design's order, given
    /// explicitly so that a caller over a wide dual number instantiates only that order).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn evaluate_error_in<T: Tangent>(
        &self,
        rebuild: Rebuild<T>,
        clock: &Clock,
        x1: T,
        z: &[T],
        theta: &[T],
        zeta: T,
        out: &mut ErrorEvaluation<T>,
    ) -> Result<(), Fault> {
        let Some(tape) = self.tape_for(T::K) else {
            return self.evaluate_error_with(rebuild, clock, x1, z, theta, zeta, out);
        };
        let zz = self.check_errors(z)?;
        self.check_inputs(&[x1], 1, theta, zeta)?;
        let yd = &clock.yd[..self.n + 1];
        let mut o = StepOut::zero();
        tape.run(
            Leaves::Error(x1, &zz),
            yd,
            &clock.mu,
            theta,
            Some(&mut out.grads),
            &mut o,
            &mut out.x,
        )?;
        out.yd = clock.yd;
        self.finish(&o, clock.mu, zeta, &mut out.ev)
    }

    /// Checks the errors `z = [z_2..z_n]` of an error-coordinate evaluation and lays them out
    /// as `[_, z_2..z_n]`.
    fn check_errors<D: Scalar>(&self, z: &[D]) -> Result<[D; MAXN], Fault> {
        let n = self.n;
        if z.len() != n - 1 {
            return Err(Fault::Length {
                what: "z",
                expected: n - 1,
                got: z.len(),
            });
        }
        if z.iter().any(|v| !v.re().is_finite()) {
            return Err(Fault::NonFinite { what: "z" });
        }
        let mut zz = [D::from(0.0); MAXN];
        zz[1..n].copy_from_slice(z);
        Ok(zz)
    }

    /// [`Design::evaluate_error_generic`] by nested dual numbers, with the recursion of the
    /// design's order given explicitly.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn evaluate_error_with<D: Scalar>(
        &self,
        rebuild: Rebuild<D>,
        clock: &Clock,
        x1: D,
        z: &[D],
        theta: &[D],
        zeta: D,
        out: &mut ErrorEvaluation<D>,
    ) -> Result<(), Fault> {
        let n = self.n;
        let zz = self.check_errors(z)?;
        let mut s = self.signals(clock, &[x1], 1, theta, zeta)?;
        let mut o = StepOut::zero();
        on_stack::<D, _>(n, || rebuild(self, &mut s, &zz, &mut out.grads, &mut o))?;
        out.x[..n].copy_from_slice(&s.x[..n]);
        out.yd = clock.yd;
        self.finish(&o, clock.mu, zeta, &mut out.ev)
    }

    /// The signals of time at `t` (`y_d^(0..n)`, `yd`, checked, and `mu^(0..n)(t)`).
    pub(crate) fn clock(&self, t: f64, yd: &[f64]) -> Result<Clock, Fault> {
        let n = self.n;
        if yd.len() != n + 1 {
            return Err(Fault::Length {
                what: "yd",
                expected: n + 1,
                got: yd.len(),
            });
        }
        if yd.iter().any(|v| !v.is_finite()) {
            return Err(Fault::NonFinite { what: "reference" });
        }
        if !t.is_finite() {
            return Err(Fault::NonFinite { what: "t" });
        }
        let mut c = Clock {
            t,
            yd: [0.0; MAXN + 1],
            mu: [0.0; MAXN + 1],
        };
        c.yd[..n + 1].copy_from_slice(yd);
        self.performance.derivatives(t, &mut c.mu[..n + 1]);
        Ok(c)
    }

    /// Checks the state inputs of an evaluation (lengths, finiteness, `|x_i| < k_ci`); `x`
    /// may hold only the leading `nx` states (the rest are rebuilt by the caller).
    fn check_inputs<D: Scalar>(
        &self,
        x: &[D],
        nx: usize,
        theta: &[D],
        zeta: D,
    ) -> Result<(), Fault> {
        let n = self.n;
        for (what, got, expected) in [("x", x.len(), nx), ("theta", theta.len(), n)] {
            if got != expected {
                return Err(Fault::Length {
                    what,
                    expected,
                    got,
                });
            }
        }
        if x.iter().any(|v| !v.re().is_finite()) {
            return Err(Fault::NonFinite { what: "x" });
        }
        if theta.iter().any(|v| !v.re().is_finite()) || !zeta.re().is_finite() {
            return Err(Fault::NonFinite {
                what: "adaptive state",
            });
        }
        for (i, &xi) in x.iter().enumerate() {
            if !(xi.re().abs() < self.k_c[i]) {
                return Err(Fault::StateConstraint {
                    index: i + 1,
                    value: xi.re(),
                    bound: self.k_c[i],
                });
            }
        }
        Ok(())
    }

    /// [`Design::check_inputs`] and the signals laid out for the nested recursion.
    fn signals<D: Scalar>(
        &self,
        clock: &Clock,
        x: &[D],
        nx: usize,
        theta: &[D],
        zeta: D,
    ) -> Result<Signals<D>, Fault> {
        let n = self.n;
        self.check_inputs(x, nx, theta, zeta)?;
        let mut s = Signals::splat(D::from(0.0));
        s.x[..x.len()].copy_from_slice(x);
        s.th[..n].copy_from_slice(theta);
        for j in 0..=n {
            s.yd[j] = D::from(clock.yd[j]);
            s.mu[j] = D::from(clock.mu[j]);
        }
        Ok(s)
    }

    /// The last step's `B_n` turned into `u` by the control direction (docs/method.md §4, §6).
    fn finish<D: Scalar>(
        &self,
        o: &StepOut<D>,
        mu: [f64; MAXN + 1],
        zeta: D,
        ev: &mut Evaluation<D>,
    ) -> Result<(), Fault> {
        let n = self.n;
        let zero = D::from(0.0);
        let b = -o.alpha[n - 1];
        let (u, zeta_dot, nu) = match self.direction {
            Direction::Positive => (-b, zero, zero),
            Direction::Negative => (b, zero, zero),
            Direction::Unknown => {
                let limit = nussbaum::max_abs_zeta();
                if zeta.re().abs() > limit {
                    return Err(Fault::NussbaumOverflow {
                        zeta: zeta.re(),
                        limit,
                    });
                }
                let nz = nussbaum::gain(zeta);
                (nz * b, o.kz * b, nz)
            }
        };
        *ev = Evaluation {
            n,
            u,
            b_n: b,
            e: o.e,
            zeta_dot,
            nussbaum: nu,
            alpha: o.alpha,
            z: o.z,
            theta_dot: o.theta_dot,
            mu,
            k_zn: o.kz,
        };
        ev.alpha[n - 1] = zero;
        if !u.re().is_finite() {
            return Err(Fault::NonFinite { what: "u" });
        }
        if ev.theta_dot().iter().any(|v| !v.re().is_finite()) || !zeta_dot.re().is_finite() {
            return Err(Fault::NonFinite {
                what: "adaptive law",
            });
        }
        Ok(())
    }

    /// The initial-point checks of docs/method.md §7: `|x_i(0)| < k_ci`, `|z1(0)| < mu(0)`,
    /// `|alpha_{i-1}(0)| < k_ci`, and a finite controller output. `yd0 = y_d^(0..n)(0)`.
    pub fn check_initial(
        &self,
        x0: &[f64],
        yd0: &[f64],
        state: &ControllerState,
    ) -> Result<ControllerOutput, DesignError> {
        crate::controller::design::check_vec("initial_state", x0, self.n, false)?;
        if state.theta().len() != self.n {
            return Err(DesignError::Length {
                name: "theta0",
                expected: self.n,
                got: state.theta().len(),
            });
        }
        for (i, &x) in x0.iter().enumerate() {
            if x.abs() >= self.k_c[i] {
                return Err(DesignError::InitialStateOutside {
                    index: i + 1,
                    value: x.abs(),
                    bound: self.k_c[i],
                });
            }
        }
        match self.evaluate(0.0, x0, yd0, state) {
            Ok(o) => Ok(o),
            Err(Fault::FunnelExit { z1, mu }) => {
                Err(DesignError::InitialFunnel { z1: z1.abs(), mu })
            }
            Err(Fault::VirtualControl {
                index,
                value,
                bound,
            }) => Err(DesignError::InitialVirtualControl {
                index,
                next: index + 1,
                value: value.abs(),
                bound,
            }),
            Err(f) => Err(DesignError::InitialEvaluation(f.to_string())),
        }
    }
}

/// The lowest order [`Evaluator::Auto`] evaluates by the engine.
pub const ENGINE_FROM: usize = 3;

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

fn signals_from_slice(m: usize, v: &[f64]) -> Signals<f64> {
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

impl Design {
    fn check_signals(&self, m: usize, v: &[f64]) -> Result<(), Fault> {
        if m == 0 || m >= self.n {
            return Err(Fault::Length {
                what: "virtual control index",
                expected: self.n - 1,
                got: m,
            });
        }
        if v.len() != signal_count(m) {
            return Err(Fault::Length {
                what: "signals",
                expected: signal_count(m),
                got: v.len(),
            });
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Err(Fault::NonFinite { what: "signals" });
        }
        Ok(())
    }

    /// The virtual controls `alpha_1..alpha_{n-1}` and the transformed error `e` at time `t`,
    /// plant state `x` and adaptive parameters `theta`, with every admissibility check of a
    /// full evaluation there (docs/method.md §5): `|x_i| < k_ci`, `|z1| < mu`,
    /// `|alpha_{i-1}| < k_ci`. It runs the recursion to step `n - 1` in `f64` only, without
    /// the derivatives the last step needs: what a simulation checks at the true state of a
    /// sampled run between the board's own evaluations.
    pub fn virtual_controls(
        &self,
        t: f64,
        x: &[f64],
        yd: &[f64],
        theta: &[f64],
    ) -> Result<(f64, [f64; MAXN]), Fault> {
        let n = self.n;
        let clock = self.clock(t, yd)?;
        let s = self.signals(&clock, x, n, theta, 0.0)?;
        let mut o = StepOut::zero();
        let m = n - 1;
        on_stack::<f64, _>(m, || match m {
            1 => level1(self, &s, &mut o),
            2 => level2(self, &s, &mut o),
            3 => level3(self, &s, &mut o),
            4 => level4(self, &s, &mut o),
            _ => unreachable!("the builder admits 2 <= n <= MAX_ORDER"),
        })?;
        Guard::State(n).check(x[n - 1], self.k_c[n - 1])?;
        Guard::VirtualControl(m).check(o.alpha[m - 1], self.k_c[n - 1])?;
        let mut alpha = [0.0; MAXN];
        alpha[..m].copy_from_slice(&o.alpha[..m]);
        Ok((o.e, alpha))
    }

    /// The virtual control `alpha_m` (`1 <= m < n`) as a function of its signals, laid out as
    /// `v = [x_1..x_m, y_d^(0..m), mu^(0..m), thetahat_1..thetahat_m]` (`4m + 2` values).
    /// This is the function whose supremum the feasibility check bounds (docs/method.md §8).
    pub fn virtual_control(&self, m: usize, v: &[f64]) -> Result<f64, Fault> {
        self.check_signals(m, v)?;
        let s = signals_from_slice(m, v);
        let mut o = StepOut::zero();
        on_stack::<f64, _>(m, || match m {
            1 => level1(self, &s, &mut o),
            2 => level2(self, &s, &mut o),
            3 => level3(self, &s, &mut o),
            4 => level4(self, &s, &mut o),
            _ => unreachable!("m < n <= MAX_ORDER"),
        })?;
        Ok(o.alpha[m - 1])
    }

    /// `alpha_m` and its exact gradient with respect to the signals of
    /// [`Design::virtual_control`], as the recursion computes it for step `m + 1`.
    pub fn virtual_control_gradient(&self, m: usize, v: &[f64]) -> Result<(f64, Vec<f64>), Fault> {
        self.check_signals(m, v)?;
        let s = signals_from_slice(m, v);
        // The gradient of alpha_m nests as deep as order m + 1.
        let mut lower = Lower::zero();
        let l = &mut lower;
        on_stack::<f64, _>(m + 1, || match m {
            1 => lift::<f64, DualSVec<f64, 6>>(self, 1, &s, level1, l),
            2 => lift::<f64, DualSVec<f64, 10>>(self, 2, &s, level2, l),
            3 => lift::<f64, DualSVec<f64, 14>>(self, 3, &s, level3, l),
            4 => lift::<f64, DualSVec<f64, 18>>(self, 4, &s, level4, l),
            _ => unreachable!("m < n <= MAX_ORDER"),
        })?;
        Ok((
            lower.out.alpha[m - 1],
            lower.grad[..signal_count(m)].to_vec(),
        ))
    }
}
