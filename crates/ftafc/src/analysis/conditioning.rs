//! Conditioning of a design: how stiff the closed loop is and how large the controller's gains
//! `du/dx_i` get as the funnel closes (docs/method.md §5). After `T0` the fastest closed-loop mode grows
//! roughly like `mu^-4` (n = 2), `mu^-12` (n = 3), `mu^-28` (n = 4); past some point a sampled
//! controller cannot follow it, and further on double precision cannot compute `u` finely
//! enough.
//!
//! Thresholds (documented in `docs/errors.md`):
//! - [`SAMPLED_LIMIT`]: a controller sampled at 1 kHz (zero-order hold) cannot follow a mode
//!   faster than `2 / Ts = 2000 /s` (the stability bound of the explicit discretisation).
//! - Stiffness alone does not limit a continuous run: Radau IIA is L-stable, and in error
//!   coordinates the bundled fourth-order example runs with modes of 1.1e19 /s and `u`
//!   resolved to 8e-3 of its range. What limits it is how finely `u` can be computed
//!   ([`Precision`]).
//! - Representability: when `eps |x_i| |du/dx_i| > 1` (the relative spacing of f64 at the
//!   state times the gain) a change of the state by one unit in the last place moves `u` by more
//!   than one unit: the design is meaningless in double precision.

use crate::controller::ControllerState;
use crate::controller::design::Design;
use crate::controller::{Fault, FaultAt};
use crate::law::performance::PerformanceFunction;
use crate::model::plant::Plant;
use crate::model::reference::Reference;
use crate::sim::closed_loop::{ClosedLoop, Trajectory};
use nalgebra::DMatrix;
use num_dual::Dual64;

/// Fastest mode a controller sampled at 1 kHz can follow (1/s).
pub const SAMPLED_LIMIT: f64 = 2000.0;

/// The conditioning at one time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point {
    /// Time.
    pub t: f64,
    /// `mu(t)`.
    pub mu: f64,
    /// Largest `|eigenvalue|` of the closed-loop Jacobian (1/s).
    pub stiffness: f64,
    /// Largest `|du/dx_i|`.
    pub max_du_dx: f64,
    /// `max_i eps |x_i| |du/dx_i|`: above 1 the gains are not representable in f64.
    pub rounding: f64,
}

/// The first bound on the sample period of a design whose fastest closed-loop mode is
/// `stiffness` (1/s): `Ts < 2 / lambda_max`, the stability limit of a forward-Euler /
/// zero-order-hold discretisation of that mode (docs/method.md §5b).
pub fn sample_period_bound(stiffness: f64) -> f64 {
    if stiffness > 0.0 {
        2.0 / stiffness
    } else {
        f64::INFINITY
    }
}

/// Most QR iterations of the eigenvalue computation.
const EIGEN_ITERATIONS: usize = 10_000;

/// Largest eigenvalue magnitude of a row-major `m x m` matrix; NaN when an entry is not finite
/// or the Schur iteration does not converge within a bounded number of steps.
pub fn spectral_radius(jac: &[f64], m: usize) -> f64 {
    if jac.len() != m * m || jac.iter().any(|v| !v.is_finite()) {
        return f64::NAN;
    }
    let a = DMatrix::from_row_slice(m, m, jac);
    match nalgebra::linalg::Schur::try_new(a, f64::EPSILON, EIGEN_ITERATIONS) {
        Some(s) => s
            .complex_eigenvalues()
            .iter()
            .map(|c| c.norm())
            .fold(0.0, f64::max),
        None => f64::NAN,
    }
}

/// `max_i eps |x_i| |du/dx_i|` for the gains `g = du/dx` at the state `y`.
fn rounding(g: &[f64], y: &[f64]) -> f64 {
    g.iter().zip(y).fold(0.0f64, |a, (gi, xi)| {
        a.max(f64::EPSILON * xi.abs() * gi.abs())
    })
}

/// The conditioning at state `y` and time `t`.
pub fn at<P: Plant, R: Reference>(
    lp: &ClosedLoop<'_, P, R>,
    t: f64,
    y: &[f64],
    mu: f64,
) -> Result<Point, Fault> {
    let m = lp.dim();
    let jac = lp.jacobian(t, y)?;
    let stiffness = spectral_radius(&jac, m);
    let g = lp.input_gains(t, y)?;
    let max_du_dx = g.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let rounding = rounding(&g, y);
    if !stiffness.is_finite() || !max_du_dx.is_finite() {
        return Err(Fault::NonFinite {
            what: "conditioning",
        });
    }
    Ok(Point {
        t,
        mu,
        stiffness,
        max_du_dx,
        rounding,
    })
}

/// Times at which the design is assessed: denser near `T0` and sampled after it.
pub fn times(p: &PerformanceFunction, t_end: f64) -> Vec<f64> {
    let t0 = p.t0().min(t_end);
    let mut ts: Vec<f64> = (0..120)
        .map(|k| t0 * (1.0 - (1.0 - k as f64 / 120.0).powi(2)))
        .collect();
    if t_end > t0 {
        ts.extend((0..=80).map(|k| t0 + (t_end - t0) * k as f64 / 80.0));
    }
    ts
}

/// The conditioning along the reference, on the ideal manifold (`z_i = 0`, `thetahat` and
/// `zeta` at their initial values): no integration needed.
pub fn along_reference<P: Plant, R: Reference>(
    design: &Design,
    plant: &P,
    reference: &R,
    state0: &ControllerState,
    t_end: f64,
) -> Result<Vec<Point>, FaultAt> {
    let lp = ClosedLoop::new(design, plant, reference);
    let mut out = Vec::new();
    for t in times(design.performance(), t_end) {
        let y = lp
            .on_manifold(t, state0.theta(), state0.zeta)
            .map_err(|fault| FaultAt { t, fault })?;
        out.push(
            at(&lp, t, &y, design.performance().value(t)).map_err(|fault| FaultAt { t, fault })?,
        );
    }
    Ok(out)
}

/// How finely `u` can be computed on the ideal manifold (after `T0` when the horizon reaches
/// it, where the funnel is narrowest), two ways (docs/method.md §5a, §5b):
/// - from measured plant states, as a board does: one unit in the last place of `x_i` moves `u`
///   by `eps |x_i| |du/dx_i|`, in `f64` and in `f32`;
/// - by the simulation in error coordinates, which integrates `z_i` instead of `x_i`: each
///   `z_k` cannot be held finer than its rounding floor (the floor of its tolerance,
///   `100 eps sum_j |J_kj| |w_j| / |J_kk|`), which moves `u` by `|du/dz_k|` times that.
///
/// Both are set against the range of `u` a run needs there, the scale by which a run judges
/// whether `u` is resolved. On the ideal manifold the controller's own `u` is 0 (every `z_i`
/// is), so the scale is the feed-forward the plant needs to follow the reference exactly
/// (`feed_forward`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Precision {
    /// Largest `|du/dx_i|`.
    pub max_du_dx: f64,
    /// Largest `max_i eps_f64 |x_i| |du/dx_i|`.
    pub ulp_f64: f64,
    /// Largest `max_i eps_f32 |x_i| |du/dx_i|`.
    pub ulp_f32: f64,
    /// Largest `sum_k |du/dz_k| floor_k` of the error-coordinate loop.
    pub error_floor: f64,
    /// `max u - min u` of the feed-forward over the points, or its largest `|u|` if that is
    /// larger than the range (at least `1e-300`).
    pub u_range: f64,
    /// Whether the points lie after `T0` (else the horizon ends before it).
    pub after_t0: bool,
}

impl Precision {
    /// The share of `u`'s range below which a run counts `u` as resolved (the threshold of the
    /// run's own warning).
    pub const RESOLVED: f64 = 0.01;

    /// The error-coordinate loop's floor on `u` as a share of its range.
    pub fn simulation_share(&self) -> f64 {
        self.error_floor / self.u_range
    }

    /// What limits the run's own `u`, as a share of its range: one ulp of `x` in `f64` where
    /// the run computes `u` from `x` (`from_x`: a sampled run, `coordinates = "state"`), else
    /// the error-coordinate floor.
    pub fn run_share(&self, from_x: bool) -> f64 {
        if from_x {
            self.ulp_f64 / self.u_range
        } else {
            self.simulation_share()
        }
    }

    /// What a share `v` of `u`'s range (a floor or the effect of one ulp) means for resolving
    /// `u`: below a tenth of [`Precision::RESOLVED`] it is resolved with room to spare
    /// (`Some(true)`), above [`Precision::RESOLVED`] it is not (`Some(false)`), and between the
    /// two the floor is within a factor 10 of the limit, where the run's own error estimate
    /// (which adds the integrator's local errors to the floor) decides (`None`). Measured on
    /// the bundled examples: floors of 3e-8 to 3e-3 of the range, all resolved; the third-order
    /// example at `mu_t0 = 0.05` has 7.8e-3 and is not.
    pub fn resolves(v: f64) -> Option<bool> {
        if v <= 0.1 * Self::RESOLVED {
            Some(true)
        } else if v <= Self::RESOLVED {
            None
        } else {
            Some(false)
        }
    }
}

/// [`Precision`] at about `points` times of [`times`] on the ideal manifold (`thetahat`, `zeta`
/// at their initial values); `None` where the loop cannot be evaluated there.
pub fn precision<P: Plant, R: Reference>(
    design: &Design,
    plant: &P,
    reference: &R,
    state0: &ControllerState,
    t_end: f64,
    points: usize,
) -> Option<Precision> {
    use crate::sim::closed_loop::{ErrorLoop, Form, rounding_floor};
    let lp = ClosedLoop::new(design, plant, reference);
    let el = ErrorLoop::new(design, plant, reference);
    let t0 = design.performance().t0();
    let all = times(design.performance(), t_end);
    let after: Vec<f64> = all.iter().copied().filter(|&t| t >= t0).collect();
    let after_t0 = !after.is_empty();
    let ts = if after_t0 { after } else { all };
    let stride = (ts.len() / points.max(1)).max(1);
    let m = el.dim();
    let (mut jac, mut du) = (vec![0.0; m * m], vec![0.0; m]);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut p = Precision {
        max_du_dx: 0.0,
        ulp_f64: 0.0,
        ulp_f32: 0.0,
        error_floor: 0.0,
        u_range: 0.0,
        after_t0,
    };
    for &t in ts.iter().rev().step_by(stride) {
        let y = lp.on_manifold(t, state0.theta(), state0.zeta).ok()?;
        let g = lp.input_gains(t, &y).ok()?;
        for (gi, xi) in g.iter().zip(&y) {
            p.max_du_dx = p.max_du_dx.max(gi.abs());
            p.ulp_f64 = p.ulp_f64.max(f64::EPSILON * xi.abs() * gi.abs());
            p.ulp_f32 = p.ulp_f32.max(f64::from(f32::EPSILON) * xi.abs() * gi.abs());
        }
        let w = el.from_state(t, &y).ok()?;
        let u = Form::jacobian_u(&el, t, &w, &mut jac, &mut du).ok()?;
        let floor: f64 = (0..m)
            .filter(|&k| Form::scaled(&el, k))
            .map(|k| du[k].abs() * rounding_floor(&jac, &w, k))
            .sum();
        if !(u.is_finite() && floor.is_finite() && p.max_du_dx.is_finite()) {
            return None;
        }
        let _ = u;
        p.error_floor = p.error_floor.max(floor);
        let ff = feed_forward(plant, reference, t)?;
        lo = lo.min(ff);
        hi = hi.max(ff);
    }
    p.u_range = (hi - lo).max(lo.abs().max(hi.abs())).max(1e-300);
    Some(p)
}

/// Step of the central differences in time of [`feed_forward`].
const FEED_FORWARD_STEP: f64 = 1e-3;

/// The states `x_1..x_k` of the plant following the reference exactly at `t`: `x_1 = y_d`,
/// and each `x_{i+1}` solving `f_i(t, x_1..x_{i+1}) + d_i(t) = x_i'` (docs/method.md §1: `f_i`
/// depends on `x_1..x_{i+1}` only), with `x_i'` by central differences of the same chain in
/// time. `None` where Newton does not converge or a value is not finite.
fn following<P: Plant, R: Reference>(
    plant: &P,
    reference: &R,
    t: f64,
    k: usize,
) -> Option<Vec<f64>> {
    use crate::scalar::MAX_ORDER;
    let n = plant.order();
    if k == 1 {
        return Some(vec![reference.jets(t, n)[0]]);
    }
    let mut x = following(plant, reference, t, k - 1)?;
    let h = FEED_FORWARD_STEP;
    let a = following(plant, reference, t - h, k - 1)?;
    let b = following(plant, reference, t + h, k - 1)?;
    let target = (b[k - 2] - a[k - 2]) / (2.0 * h);
    let mut d = [0.0; MAX_ORDER];
    plant.disturbance(t, &mut d[..n]);
    // Newton on x_k in f_{k-1}(t, x_1..x_k) + d_{k-1} = target, from x_k = 0.
    x.push(0.0);
    solve(|s| {
        let mut xd = [Dual64::from(0.0); MAX_ORDER];
        for (j, v) in x.iter().enumerate() {
            xd[j] = Dual64::from(*v);
        }
        xd[k - 1] = Dual64::new(s, 1.0);
        let mut dx = [Dual64::from(0.0); MAX_ORDER];
        plant.f(t, &xd[..n], Dual64::from(0.0), &mut dx[..n]);
        (dx[k - 2].re + d[k - 2] - target, dx[k - 2].eps)
    })
    .map(|s| {
        x[k - 1] = s;
        x
    })
}

/// A root of `g` by Newton from 0 (`g(s) -> (value, slope)`), `None` when it does not converge
/// in 50 steps or stalls on a zero slope.
fn solve(g: impl Fn(f64) -> (f64, f64)) -> Option<f64> {
    let mut s = 0.0;
    for _ in 0..50 {
        let (v, dv) = g(s);
        if !(v.is_finite() && dv.is_finite()) || dv == 0.0 {
            return None;
        }
        let step = v / dv;
        s -= step;
        if step.abs() <= 1e-12 * (1.0 + s.abs()) {
            return s.is_finite().then_some(s);
        }
    }
    None
}

/// The feed-forward `u` of the plant following the reference exactly at `t`: the `u` with
/// `f_n(t, x, u) + d_n(t) = x_n'` on [`following`]'s states. The controller's own `u` is 0 on
/// the ideal manifold (every `z_i` is), so this is the scale of `u` a run needs after `T0`.
fn feed_forward<P: Plant, R: Reference>(plant: &P, reference: &R, t: f64) -> Option<f64> {
    use crate::scalar::MAX_ORDER;
    let n = plant.order();
    let h = FEED_FORWARD_STEP;
    let x = following(plant, reference, t, n)?;
    let a = following(plant, reference, t - h, n)?;
    let b = following(plant, reference, t + h, n)?;
    let target = (b[n - 1] - a[n - 1]) / (2.0 * h);
    let mut d = [0.0; MAX_ORDER];
    plant.disturbance(t, &mut d[..n]);
    solve(|u| {
        let mut dx = [0.0; MAX_ORDER];
        plant.f(t, &x, u, &mut dx[..n]);
        (
            dx[n - 1] + d[n - 1] - target,
            crate::sim::closed_loop::input_gain(plant, t, &x, u),
        )
    })
}

/// The conditioning along a simulated trajectory, at (at most about) `max_points` samples.
pub fn along_trajectory<P: Plant, R: Reference>(
    traj: &Trajectory,
    plant: &P,
    reference: &R,
    max_points: usize,
) -> Vec<Point> {
    let lp = ClosedLoop::new(&traj.design, plant, reference);
    let n = traj.n;
    let stride = (traj.samples.len() / max_points.max(1)).max(1);
    traj.samples
        .iter()
        .step_by(stride)
        .filter_map(|s| {
            let mut y = s.x[..n].to_vec();
            y.extend_from_slice(&s.theta[..n]);
            if traj.nussbaum {
                y.push(s.zeta);
            }
            at(&lp, s.t, &y, s.mu).ok()
        })
        .collect()
}

/// The growth exponent `p` of the stiffness, `max |eig(J)| ~ mu^p`: the design is assessed
/// along the reference after `T0` (where `mu = mu_t0` is constant, so only the funnel width
/// varies) for `mu_t0` scaled by `1, 1/2, ..., 1/32` (towards the asymptotic regime of a
/// closing funnel), and `p` is the least-squares slope of
/// `log(stiffness)` against `log(mu_t0)`. Near -4 for n = 2, -12 for n = 3 (docs/method.md §5).
pub fn growth_exponent<P: Plant, R: Reference>(
    design: &Design,
    plant: &P,
    reference: &R,
    state0: &ControllerState,
    t_end: f64,
) -> Option<f64> {
    let base = *design.performance();
    let t0 = base.t0();
    if t_end <= t0 {
        return None;
    }
    let mut pts = Vec::new();
    for k in 0..6 {
        let mut p = base;
        p.mu_t0 = base.mu_t0 * f64::powi(2.0, -k);
        let Ok(d) = design.with_performance(p) else {
            continue;
        };
        let lp = ClosedLoop::new(&d, plant, reference);
        let mut worst: f64 = 0.0;
        for j in 0..=40 {
            let t = t0 + (t_end - t0) * j as f64 / 40.0;
            let Ok(y) = lp.on_manifold(t, state0.theta(), state0.zeta) else {
                continue;
            };
            if let Ok(pt) = at(&lp, t, &y, p.mu_t0) {
                worst = worst.max(pt.stiffness);
            }
        }
        if worst > 0.0 {
            pts.push((p.mu_t0.ln(), worst.ln()));
        }
    }
    if pts.len() < 3 {
        return None;
    }
    let k = pts.len() as f64;
    let (sx, sy) = pts.iter().fold((0.0, 0.0), |(a, b), p| (a + p.0, b + p.1));
    let (mx, my) = (sx / k, sy / k);
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (x, y) in &pts {
        sxy += (x - mx) * (y - my);
        sxx += (x - mx) * (x - mx);
    }
    (sxx > 0.0).then(|| sxy / sxx)
}

/// Worst values over a set of points.
pub fn worst(points: &[Point]) -> (f64, f64, f64) {
    points
        .iter()
        .fold((0.0f64, 0.0f64, 0.0f64), |(a, b, c), p| {
            (a.max(p.stiffness), b.max(p.max_du_dx), c.max(p.rounding))
        })
}

/// The smallest `mu_t0` (by bisection in `log mu_t0`, to 1 %) at which the run can resolve `u`
/// with room to spare: the `conditioning` verdict of [`Precision::resolves`] on
/// [`Precision::run_share`] is a pass (`from_x`: the run computes `u` from `x`, as a sampled run
/// or `coordinates = "state"` does; else in error coordinates). Larger than the design's own
/// when that fails, smaller (how far the funnel could still close) when it passes; `None` if
/// even `mu_t0 = 1e3 * mu0` does not.
pub fn suggest_mu_t0<P: Plant, R: Reference>(
    design: &Design,
    plant: &P,
    reference: &R,
    state0: &ControllerState,
    t_end: f64,
    from_x: bool,
) -> Option<f64> {
    let ok = |mu_t0: f64| -> bool {
        let mut p = *design.performance();
        p.mu_t0 = mu_t0;
        let Ok(d) = design.with_performance(p) else {
            return false;
        };
        precision(&d, plant, reference, state0, t_end, usize::MAX)
            .is_some_and(|pr| Precision::resolves(pr.run_share(from_x)) == Some(true))
    };
    let current = design.performance().mu_t0;
    // Bracket the threshold: [lo, hi] with `ok(hi)` and not `ok(lo)`.
    let (mut lo, mut hi) = if ok(current) {
        let mut lo = current;
        let mut found = false;
        for _ in 0..30 {
            lo *= 0.5;
            if !ok(lo) {
                found = true;
                break;
            }
        }
        if !found {
            return Some(lo);
        }
        (lo, 2.0 * lo)
    } else {
        let cap = 1e3 * design.performance().mu0.max(current);
        let mut lo = current;
        let mut hi = current;
        loop {
            hi *= 2.0;
            if hi > cap {
                return None;
            }
            if ok(hi) {
                break;
            }
            lo = hi;
        }
        (lo, hi)
    };
    while hi / lo > 1.01 {
        let mid = (lo * hi).sqrt();
        if ok(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Some(hi)
}
