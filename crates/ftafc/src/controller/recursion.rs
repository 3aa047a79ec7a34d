//! The backstepping recursion of docs/method.md §4, written once over the scalar: step 1
//! ([`level1`]) and step `i` ([`step`]), each step lifted into a gradient number over the
//! signals of the one before (so that `alpha_{i-1}'` is exact), the nested levels of orders
//! 2 to 5 and their rebuild in error coordinates (docs/method.md §5a).

use super::*;

/// One level of the recursion: steps `1..i` evaluated into the output (written in place: the
/// outputs of the nested numbers are large, and returning them by value copied them at every
/// level).
pub(super) type Level<D> = fn(&Design, &Signals<D>, &mut StepOut<D>) -> Result<(), Fault>;

/// A number carrying a value in `D` and its gradient in `M` signals: what the steps below
/// step `i` are lifted into to give the gradient of `alpha_{i-1}` ([`lift`]). Over any `D`
/// that is num-dual's `DualSVec<D, M>`; an `f64` evaluation's innermost level may use the dense
/// [`Grad`] instead.
pub(crate) trait Lifted<D>: Guarded {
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
pub(super) fn lift<D: Scalar, U: Lifted<D>>(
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
pub(crate) fn level1<D: Guarded>(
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
pub(crate) fn step<D: Guarded>(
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

pub(super) fn level2<D: Scalar>(
    d: &Design,
    v: &Signals<D>,
    out: &mut StepOut<D>,
) -> Result<(), Fault> {
    let mut lower = Lower::zero();
    lift::<D, DualSVec<D, 6>>(d, 1, v, level1, &mut lower)?;
    step(d, 2, v, &lower, out)
}
pub(super) fn level3<D: Scalar>(
    d: &Design,
    v: &Signals<D>,
    out: &mut StepOut<D>,
) -> Result<(), Fault> {
    let mut lower = Lower::zero();
    lift::<D, DualSVec<D, 10>>(d, 2, v, level2, &mut lower)?;
    step(d, 3, v, &lower, out)
}
pub(super) fn level4<D: Scalar>(
    d: &Design,
    v: &Signals<D>,
    out: &mut StepOut<D>,
) -> Result<(), Fault> {
    let mut lower = Lower::zero();
    lift::<D, DualSVec<D, 14>>(d, 3, v, level3, &mut lower)?;
    step(d, 4, v, &lower, out)
}
pub(super) fn level5<D: Scalar>(
    d: &Design,
    v: &Signals<D>,
    out: &mut StepOut<D>,
) -> Result<(), Fault> {
    let mut lower = Lower::zero();
    lift::<D, DualSVec<D, 18>>(d, 4, v, level4, &mut lower)?;
    step(d, 5, v, &lower, out)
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
pub(super) fn rebuild_level<D: Scalar, U: Lifted<D>>(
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
pub(super) fn rebuild2_values(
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
pub(super) fn stack_need<D>(n: usize) -> usize {
    // Components of the innermost number: prod over levels of (4m + 3).
    let comps: usize = (1..n).map(|m| 4 * m + 3).product();
    comps * std::mem::size_of::<D>() * 400
}

/// Runs `f`, an evaluation whose dual numbers nest as for order `n` over `D`, on a stack large
/// enough for them: from `n = 4` on they may exceed a thread's default stack.
pub(super) fn on_stack<D, T>(n: usize, f: impl FnOnce() -> T) -> T {
    if n >= 4 {
        stacker::maybe_grow(stack_need::<D>(n), 2 * stack_need::<D>(n), f)
    } else {
        f()
    }
}
