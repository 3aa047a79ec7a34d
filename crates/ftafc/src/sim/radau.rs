//! Radau IIA (3 stages, order 5, L-stable, stiffly accurate) for the small dense closed-loop
//! systems of this crate, after Hairer and Wanner's RADAU5: simplified Newton iterations on the
//! stage equations in the eigenbasis of the Runge-Kutta matrix (one real and one complex
//! `m x m` system instead of one `3m x 3m` system), a Jacobian kept across steps while Newton
//! contracts fast, starting values extrapolated from the last collocation polynomial, the
//! embedded order-3 error estimate filtered by `(I - h gamma0 J)^{-1}`, per-component absolute
//! tolerances, and dense output from the collocation polynomial.
//!
//! Why written here: the error-coordinate loop changes the absolute tolerance of each `z_i`
//! between steps (by its effect on `u`), and the driver needs dense output and the local error
//! estimate of every accepted step; diffsol, the ODE crate used besides, offers no Radau method,
//! and its BDF and SDIRK methods take the tolerances once at the start. In plant coordinates
//! their modified Newton also trips its divergence test again and again (Example 1: 1.6e5 BDF
//! steps, where this method takes 9.7e3; in error coordinates it takes 1.5e3).

use nalgebra::{Complex, DMatrix, DVector};

/// Why the right-hand side or Jacobian could not be evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Failure {
    /// `F` is undefined at this point: the step is retried smaller.
    Undefined,
    /// Stop now (an interrupt): the step is abandoned.
    Stop,
}

/// The ODE `y' = F(t, y)` with an exact Jacobian.
pub(crate) trait System {
    /// `Err` where `F` is undefined (the caller records why).
    fn rhs(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), Failure>;
    /// Row-major `dim x dim`.
    fn jacobian(&self, t: f64, y: &[f64], jac: &mut [f64]) -> Result<(), Failure>;
    /// A starting guess for the state at `t + dt` from `y0` and `f0 = F(t, y0)`, or `false` to
    /// extrapolate the last collocation polynomial (the default).
    fn guess(&self, _t: f64, _y0: &[f64], _f0: &[f64], _dt: f64, _out: &mut [f64]) -> bool {
        false
    }
}

/// Counters of a run.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct RadauStats {
    pub steps: usize,
    pub rejected: usize,
    pub newton_failures: usize,
    pub newton_iterations: usize,
    pub rhs: usize,
    pub jacobians: usize,
    pub lu: usize,
}

/// Radau IIA constants: nodes, matrix, its transformation to block-diagonal form and the
/// error-estimate weights.
struct Tableau {
    c: [f64; 3],
    /// Real eigenvalue of `A^{-1}` (`1 / gamma0`).
    gamma: f64,
    /// Complex pair `alpha +- i beta` of `A^{-1}`.
    alpha: f64,
    beta: f64,
    /// `A^{-1} = T diag(gamma, [[alpha, beta], [-beta, alpha]]) T^{-1}`.
    t: [[f64; 3]; 3],
    ti: [[f64; 3]; 3],
    /// `gamma0` and the coefficients of the stage increments in the error estimate.
    gamma0: f64,
    e: [f64; 3],
}

fn tableau() -> Tableau {
    let s6 = 6f64.sqrt();
    let c = [(4.0 - s6) / 10.0, (4.0 + s6) / 10.0, 1.0];
    let a = [
        [
            (88.0 - 7.0 * s6) / 360.0,
            (296.0 - 169.0 * s6) / 1800.0,
            (-2.0 + 3.0 * s6) / 225.0,
        ],
        [
            (296.0 + 169.0 * s6) / 1800.0,
            (88.0 + 7.0 * s6) / 360.0,
            (-2.0 - 3.0 * s6) / 225.0,
        ],
        [(16.0 - s6) / 36.0, (16.0 + s6) / 36.0, 1.0 / 9.0],
    ];
    let am = DMatrix::from_fn(3, 3, |i, j| a[i][j]);
    let ainv = am.clone().try_inverse().expect("A is regular");
    // gamma0: the real eigenvalue of A.
    let gamma0 = (6.0 + 81f64.cbrt() - 9f64.cbrt()) / 30.0;
    let gamma = 1.0 / gamma0;
    // The complex eigenvalues of A^{-1}: trace and determinant of the remaining quadratic.
    let tr = ainv.trace() - gamma;
    let det = ainv.determinant() / gamma;
    let alpha = tr / 2.0;
    let beta = (det - alpha * alpha).sqrt();
    // Eigenvectors: (A^{-1} - gamma I) t1 = 0, and (A^{-1} - (alpha + i beta) I)(p + i q) = 0,
    // for which A^{-1} p = alpha p - beta q, A^{-1} q = beta p + alpha q.
    let null_real = {
        let m = &ainv - DMatrix::identity(3, 3) * gamma;
        null_vector(&m)
    };
    let (p, q) = {
        // Solve with the last component of the complex eigenvector fixed to 1.
        let mut mc = DMatrix::<Complex<f64>>::zeros(3, 3);
        for i in 0..3 {
            for j in 0..3 {
                mc[(i, j)] = Complex::new(ainv[(i, j)], 0.0);
            }
            mc[(i, i)] -= Complex::new(alpha, beta);
        }
        let v = null_vector_complex(&mc);
        (v.map(|z| z.re), v.map(|z| z.im))
    };
    // Columns: t1, p, q. With A^{-1} p = alpha p - beta q and A^{-1} q = beta p + alpha q,
    // T^{-1} A^{-1} T = [[gamma, 0, 0], [0, alpha, beta], [0, -beta, alpha]].
    let tm = DMatrix::from_fn(3, 3, |i, j| match j {
        0 => null_real[i],
        1 => p[i],
        _ => q[i],
    });
    let tim = tm.clone().try_inverse().expect("T is regular");
    let blk = &tim * &ainv * &tm;
    debug_assert!((blk[(1, 2)] - beta).abs() < 1e-9 && (blk[(2, 1)] + beta).abs() < 1e-9);
    // Embedded weights (gamma0 at c = 0, bh at c1..c3) of order 3.
    let vm = DMatrix::from_row_slice(
        3,
        3,
        &[
            1.0,
            1.0,
            1.0,
            c[0],
            c[1],
            c[2],
            c[0] * c[0],
            c[1] * c[1],
            1.0,
        ],
    );
    let rhs = DVector::from_row_slice(&[1.0 - gamma0, 0.5, 1.0 / 3.0]);
    let bh = vm.lu().solve(&rhs).expect("Vandermonde system is regular");
    let mut e = [0.0; 3];
    for (j, ej) in e.iter_mut().enumerate() {
        *ej = (0..3).map(|i| (bh[i] - a[2][i]) * ainv[(i, j)]).sum();
    }
    let arr = |m: &DMatrix<f64>| {
        let mut r = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] = m[(i, j)];
            }
        }
        r
    };
    Tableau {
        c,
        gamma,
        alpha: blk[(1, 1)],
        beta: blk[(1, 2)],
        t: arr(&tm),
        ti: arr(&tim),
        gamma0,
        e,
    }
}

/// A null vector of a singular real 3x3 matrix (the cross product of two independent rows).
fn null_vector(m: &DMatrix<f64>) -> [f64; 3] {
    let r = |i: usize| [m[(i, 0)], m[(i, 1)], m[(i, 2)]];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let cands = [cross(r(0), r(1)), cross(r(0), r(2)), cross(r(1), r(2))];
    let nrm = |v: &[f64; 3]| v.iter().map(|x| x * x).sum::<f64>();
    *cands
        .iter()
        .max_by(|a, b| nrm(a).total_cmp(&nrm(b)))
        .expect("three candidates")
}

/// A null vector of a singular complex 3x3 matrix (cross product of two rows).
fn null_vector_complex(m: &DMatrix<Complex<f64>>) -> [Complex<f64>; 3] {
    let r = |i: usize| [m[(i, 0)], m[(i, 1)], m[(i, 2)]];
    let cross = |a: [Complex<f64>; 3], b: [Complex<f64>; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let cands = [cross(r(0), r(1)), cross(r(0), r(2)), cross(r(1), r(2))];
    let nrm = |v: &[Complex<f64>; 3]| v.iter().map(|x| x.norm_sqr()).sum::<f64>();
    *cands
        .iter()
        .max_by(|a, b| nrm(a).total_cmp(&nrm(b)))
        .expect("three candidates")
}

/// The last accepted step, for dense output: start time, step size, start state, stage
/// increments.
#[derive(Clone)]
struct LastStep {
    t0: f64,
    h: f64,
    y0: Vec<f64>,
    z: [Vec<f64>; 3],
}

/// Radau IIA integrator state.
pub(crate) struct Radau {
    tab: Tableau,
    m: usize,
    pub t: f64,
    pub y: Vec<f64>,
    h: f64,
    t_end: f64,
    rtol: f64,
    /// Absolute tolerance per component; the caller may change it between steps.
    pub atol: Vec<f64>,
    /// Newton stops when the estimated remaining error is below this fraction of the
    /// tolerance.
    newton_tol: f64,
    prev: Option<LastStep>,
    first: bool,
    /// Steps are shortened to land on this time (a breakpoint), then resume their size.
    pub t_stop: f64,
    pub stats: RadauStats,
    max_steps: usize,
    jac: Vec<f64>,
    /// The Jacobian held is usable (possibly from an earlier point).
    jac_valid: bool,
    /// The Jacobian held was computed at the current `(t, y)`.
    jac_fresh: bool,
    /// `h` the factorisations were built with, if they match the Jacobian held.
    lu_h: Option<f64>,
    lu_real: Option<nalgebra::LU<f64, nalgebra::Dyn, nalgebra::Dyn>>,
    lu_cplx: Option<nalgebra::LU<Complex<f64>, nalgebra::Dyn, nalgebra::Dyn>>,
    faccon: f64,
    /// Local error estimate of the last accepted step (unscaled).
    pub last_error: Vec<f64>,
    /// `F(t, y)` at the current point, and whether it is known (given by the caller,
    /// [`Radau::start_rate`], or evaluated by the step).
    f0: Vec<f64>,
    f0_known: bool,
    /// Buffers of one step, kept across steps (no allocation per step or iteration).
    work: Work,
}

/// The working storage of a step: stage increments `Z`, their transform `W`, the stage
/// rates, the Newton right-hand sides and the error estimate.
struct Work {
    z: [Vec<f64>; 3],
    w: [Vec<f64>; 3],
    fz: [Vec<f64>; 3],
    dw: [Vec<f64>; 3],
    yst: Vec<f64>,
    dz: Vec<f64>,
    r1: DVector<f64>,
    r2: DVector<Complex<f64>>,
    ez: Vec<f64>,
    err: DVector<f64>,
    y1: Vec<f64>,
}

impl Work {
    fn new(m: usize) -> Work {
        let v = || vec![0.0; m];
        Work {
            z: [v(), v(), v()],
            w: [v(), v(), v()],
            fz: [v(), v(), v()],
            dw: [v(), v(), v()],
            yst: v(),
            dz: v(),
            r1: DVector::zeros(m),
            r2: DVector::zeros(m),
            ez: v(),
            err: DVector::zeros(m),
            y1: v(),
        }
    }
}

/// Why a step could not be taken.
#[derive(Debug, PartialEq)]
pub(crate) enum RadauError {
    StepSizeUnderflow { t: f64, h: f64 },
    StepLimit,
    Stopped,
}

/// Newton iterations per attempt (RADAU5's default).
///
/// Divergence is judged from the second ratio of successive corrections on, not the first
/// (RADAU5 judges the first too). In error coordinates a slow component driven by a fast one through
/// a large gain answers the fast one's first correction only in the second correction, which
/// can then be the larger although the iteration contracts by about 1e-2 per step. In Example 2
/// after T0, `thetahat_1'` moves with `x_1` by `d thetahat_1'/d x_1` ~ 3e4, and the manifold of
/// `z_2` moves with `x_1` by 7.5e5 units of its tolerance per unit of `x_1`'s. Judged as
/// divergence, that first ratio halved the step again and again: 688 false alarms in 2015 steps
/// whose error estimates had a median of 0.1. Not judged, the example takes 1379 steps with a
/// median error estimate of 0.47 and one divergence (at `U_TOLERANCE` 100, the value then). A truly diverging iteration is still
/// stopped by the later ratios, by the iteration limit and by any point where `F` is
/// undefined.
const NIT: usize = 7;

/// The Jacobian is kept for the next step when Newton's contraction `theta / (1 - theta)` was
/// below this. RADAU5 uses 1e-3; on the paper's examples in error coordinates 1e-2 forms a fifth
/// fewer Jacobians for the same steps (Example 1: 1097 instead of 1359 in 1467 against 1458
/// steps; Example 2: 1643 instead of 1901), with `u` still resolved to below 2e-4 of its range.
const JACOBIAN_REUSE: f64 = 1e-2;

impl Radau {
    pub fn new(
        y0: &[f64],
        t_end: f64,
        rtol: f64,
        atol: &[f64],
        newton_tol: f64,
        max_steps: usize,
    ) -> Self {
        let m = y0.len();
        Radau {
            tab: tableau(),
            m,
            t: 0.0,
            y: y0.to_vec(),
            h: 0.0,
            t_end,
            rtol,
            atol: atol.to_vec(),
            newton_tol,
            prev: None,
            first: true,
            t_stop: t_end,
            stats: RadauStats::default(),
            max_steps,
            jac: vec![0.0; m * m],
            jac_valid: false,
            jac_fresh: false,
            lu_h: None,
            lu_real: None,
            lu_cplx: None,
            faccon: 1.0,
            last_error: vec![0.0; m],
            f0: vec![0.0; m],
            f0_known: false,
            work: Work::new(m),
        }
    }

    /// Gives `F(t, y)` at the current point, which the next step then starts from instead of
    /// evaluating it (the caller evaluated the loop there anyway).
    pub fn start_rate(&mut self, f0: &[f64]) {
        self.f0.copy_from_slice(f0);
        self.f0_known = true;
    }

    /// Weighted RMS norm with the scales `atol_k + rtol max(|a_k|, |b_k|)`.
    fn norm(&self, v: &[f64], ya: &[f64], yb: &[f64]) -> f64 {
        norm(&self.atol, self.rtol, v, ya, yb)
    }

    fn initial_step(&self, f0: &[f64]) -> f64 {
        let d0 = self.norm(&self.y, &self.y, &self.y);
        let d1 = self.norm(f0, &self.y, &self.y);
        let h = if d0 < 1e-5 || d1 < 1e-5 {
            1e-6
        } else {
            0.01 * d0 / d1
        };
        h.min(self.t_end - self.t).max(1e-12)
    }

    /// Builds `E1 = gamma/h I - J` and `E2 = (alpha - i beta)/h I - J`.
    fn factor(&mut self, h: f64) {
        let m = self.m;
        let (g, a, b) = (self.tab.gamma / h, self.tab.alpha / h, self.tab.beta / h);
        let mut e1 = DMatrix::<f64>::zeros(m, m);
        let mut e2 = DMatrix::<Complex<f64>>::zeros(m, m);
        for r in 0..m {
            for c in 0..m {
                let j = self.jac[r * m + c];
                e1[(r, c)] = -j;
                e2[(r, c)] = Complex::new(-j, 0.0);
            }
            e1[(r, r)] += g;
            e2[(r, r)] += Complex::new(a, -b);
        }
        self.lu_real = Some(e1.lu());
        self.lu_cplx = Some(e2.lu());
        self.lu_h = Some(h);
        self.stats.lu += 1;
    }

    /// One accepted step (retrying internally with smaller steps). Returns whether `t_end`
    /// was reached.
    pub fn step<S: System>(&mut self, sys: &S) -> Result<bool, RadauError> {
        if self.stats.steps >= self.max_steps {
            return Err(RadauError::StepLimit);
        }
        let m = self.m;
        if !self.f0_known {
            self.stats.rhs += 1;
            match sys.rhs(self.t, &self.y, &mut self.f0) {
                Ok(()) => self.f0_known = true,
                Err(Failure::Stop) => return Err(RadauError::Stopped),
                // Undefined at an accepted point: no step can start here.
                Err(Failure::Undefined) => {
                    return Err(RadauError::StepSizeUnderflow { t: self.t, h: 0.0 });
                }
            }
        }
        if self.first {
            self.h = self.initial_step(&self.f0);
            self.first = false;
        }
        let mut rejected_before = false;
        loop {
            let target = self.t_stop.min(self.t_end);
            let remaining = target - self.t;
            let mut h = self.h.min(remaining);
            // Avoid a sliver of a step before the target.
            if remaining - h < 1e-3 * h {
                h = remaining;
            }
            let landing = h == remaining;
            if !(h >= 1e-14 * self.t.abs().max(1.0)) {
                return Err(RadauError::StepSizeUnderflow { t: self.t, h });
            }
            if !self.jac_valid {
                self.stats.jacobians += 1;
                match sys.jacobian(self.t, &self.y, &mut self.jac) {
                    Ok(()) => {}
                    Err(Failure::Stop) => return Err(RadauError::Stopped),
                    Err(Failure::Undefined) => {
                        return Err(RadauError::StepSizeUnderflow { t: self.t, h: 0.0 });
                    }
                }
                self.jac_valid = true;
                self.jac_fresh = true;
                self.lu_h = None;
            }
            if self.lu_h != Some(h) {
                self.factor(h);
            }
            if !self.newton(sys, h)? {
                self.stats.newton_failures += 1;
                if !self.jac_fresh {
                    // An old Jacobian: refresh it and try the same step again.
                    self.jac_valid = false;
                } else {
                    rejected_before = true;
                    self.h = h * 0.5;
                }
                continue;
            }
            let en = self.error(sys, h, rejected_before)?;
            let fac = (0.9 * en.max(1e-10).powf(-0.25)).clamp(0.2, 8.0);
            if en <= 1.0 {
                let prev = self.prev.get_or_insert_with(|| LastStep {
                    t0: 0.0,
                    h: 0.0,
                    y0: vec![0.0; m],
                    z: [vec![0.0; m], vec![0.0; m], vec![0.0; m]],
                });
                prev.t0 = self.t;
                prev.h = h;
                prev.y0.copy_from_slice(&self.y);
                for j in 0..3 {
                    prev.z[j].copy_from_slice(&self.work.z[j]);
                }
                for k in 0..m {
                    self.y[k] += self.work.z[2][k];
                }
                self.last_error.copy_from_slice(self.work.err.as_slice());
                self.f0_known = false;
                self.t = if landing { target } else { self.t + h };
                self.stats.steps += 1;
                let mut next = if rejected_before {
                    h * fac.min(1.0)
                } else {
                    h * fac
                };
                // A step shortened to land keeps the size the controller had planned.
                if landing && !rejected_before {
                    next = next.max(self.h);
                }
                // Keep the factorisation when the change would be small.
                if self.lu_h == Some(h) && next >= h && next <= 1.2 * h {
                    next = h;
                }
                self.h = next;
                // Keep the Jacobian while Newton contracts fast (RADAU5's `thet`).
                self.jac_fresh = false;
                if self.faccon > JACOBIAN_REUSE {
                    self.jac_valid = false;
                }
                return Ok(self.t >= self.t_end);
            }
            self.stats.rejected += 1;
            rejected_before = true;
            self.h = if self.stats.steps == 0 {
                h * 0.1
            } else {
                h * fac.min(0.5)
            };
        }
    }

    /// Simplified Newton on `Z - h (A x I) F(y + Z) = 0` in the eigenbasis of `A`, leaving `Z`
    /// in the work buffers; `false` when it does not converge (or `F` is undefined at an
    /// iterate).
    fn newton<S: System>(&mut self, sys: &S, h: f64) -> Result<bool, RadauError> {
        let m = self.m;
        let tab = &self.tab;
        let wk = &mut self.work;
        // Starting values.
        let mut custom = true;
        for j in 0..3 {
            wk.z[j].fill(0.0);
            if sys.guess(self.t, &self.y, &self.f0, tab.c[j] * h, &mut wk.yst) {
                if wk.yst.iter().all(|v| v.is_finite()) {
                    for k in 0..m {
                        wk.z[j][k] = wk.yst[k] - self.y[k];
                    }
                }
            } else {
                custom = false;
            }
        }
        if !custom && let Some(p) = &self.prev {
            for j in 0..3 {
                let tj = self.t + tab.c[j] * h;
                interpolate_step(p, &tab.c, tj, &mut wk.z[j]);
                for k in 0..m {
                    wk.z[j][k] -= self.y[k];
                }
            }
            if wk.z.iter().flatten().any(|v| !v.is_finite()) {
                for zj in &mut wk.z {
                    zj.fill(0.0);
                }
            }
        }
        // W = (T^{-1} x I) Z.
        for i in 0..3 {
            for k in 0..m {
                wk.w[i][k] = (0..3).map(|j| tab.ti[i][j] * wk.z[j][k]).sum();
            }
        }
        let (gh, ah, bh) = (tab.gamma / h, tab.alpha / h, tab.beta / h);
        let mut faccon = self.faccon.max(f64::EPSILON).powf(0.8);
        let mut dyno_old = 0.0;
        let fnewt = self.newton_tol;
        let (Some(lu1), Some(lu2)) = (&self.lu_real, &self.lu_cplx) else {
            return Ok(false);
        };
        for iter in 0..NIT {
            self.stats.newton_iterations += 1;
            for j in 0..3 {
                for k in 0..m {
                    wk.yst[k] = self.y[k] + wk.z[j][k];
                }
                let tj = self.t + tab.c[j] * h;
                self.stats.rhs += 1;
                match sys.rhs(tj, &wk.yst, &mut wk.fz[j]) {
                    Ok(()) => {}
                    Err(Failure::Stop) => return Err(RadauError::Stopped),
                    Err(Failure::Undefined) => return Ok(false),
                }
            }
            for k in 0..m {
                let tf = |i: usize| (0..3).map(|j| tab.ti[i][j] * wk.fz[j][k]).sum::<f64>();
                wk.r1[k] = tf(0) - gh * wk.w[0][k];
                let re = tf(1) - (ah * wk.w[1][k] + bh * wk.w[2][k]);
                let im = tf(2) - (-bh * wk.w[1][k] + ah * wk.w[2][k]);
                wk.r2[k] = Complex::new(re, im);
            }
            if !lu1.solve_mut(&mut wk.r1) || !lu2.solve_mut(&mut wk.r2) {
                return Ok(false);
            }
            for k in 0..m {
                wk.dw[0][k] = wk.r1[k];
                wk.dw[1][k] = wk.r2[k].re;
                wk.dw[2][k] = wk.r2[k].im;
            }
            if wk.dw.iter().flatten().any(|v| !v.is_finite()) {
                return Ok(false);
            }
            // Size of the update, in the tolerance norm of the stage increments.
            let mut dyno: f64 = 0.0;
            for i in 0..3 {
                for k in 0..m {
                    wk.w[i][k] += wk.dw[i][k];
                    wk.dz[k] = (0..3).map(|j| tab.t[i][j] * wk.dw[j][k]).sum();
                }
                dyno = dyno.max(norm(&self.atol, self.rtol, &wk.dz, &self.y, &self.y));
            }
            for i in 0..3 {
                for k in 0..m {
                    wk.z[i][k] = (0..3).map(|j| tab.t[i][j] * wk.w[j][k]).sum();
                }
            }
            if iter > 0 {
                let theta = dyno / dyno_old;
                if theta < 0.99 {
                    faccon = theta / (1.0 - theta);
                } else if iter == 1 && theta.is_finite() {
                    // The first ratio does not decide divergence (see `NIT`): not converged
                    // yet, and the next ratio judges.
                    faccon = f64::INFINITY;
                } else {
                    return Ok(false);
                }
            }
            dyno_old = dyno.max(f64::EPSILON);
            if faccon * dyno <= fnewt {
                self.faccon = faccon;
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// The embedded error estimate `(gamma/h I - J)^{-1} (f0 + sum e_j Z_j / (h gamma0))`
    /// (unscaled, left in the work buffers) and its tolerance norm; Hairer's improved estimate
    /// after a rejection.
    fn error<S: System>(
        &mut self,
        sys: &S,
        h: f64,
        rejected_before: bool,
    ) -> Result<f64, RadauError> {
        let m = self.m;
        let tab = &self.tab;
        let wk = &mut self.work;
        let hg = h * tab.gamma0;
        for k in 0..m {
            wk.ez[k] = (tab.e[0] * wk.z[0][k] + tab.e[1] * wk.z[1][k] + tab.e[2] * wk.z[2][k]) / hg;
        }
        let lu = self.lu_real.as_ref().expect("factorised before Newton");
        for k in 0..m {
            wk.err[k] = self.f0[k] + wk.ez[k];
        }
        if !lu.solve_mut(&mut wk.err) {
            wk.err.fill(f64::NAN);
            return Ok(f64::INFINITY);
        }
        for k in 0..m {
            wk.y1[k] = self.y[k] + wk.z[2][k];
        }
        let mut en = norm(&self.atol, self.rtol, wk.err.as_slice(), &self.y, &wk.y1);
        if en >= 1.0 && (self.stats.steps == 0 || rejected_before) {
            // y + err and F there, in the stage buffers (rewritten by the next Newton).
            for k in 0..m {
                wk.yst[k] = self.y[k] + wk.err[k];
            }
            self.stats.rhs += 1;
            match sys.rhs(self.t, &wk.yst, &mut wk.fz[0]) {
                Ok(()) => {
                    for k in 0..m {
                        wk.r1[k] = wk.fz[0][k] + wk.ez[k];
                    }
                    if lu.solve_mut(&mut wk.r1) {
                        wk.err.copy_from(&wk.r1);
                        en = norm(&self.atol, self.rtol, wk.err.as_slice(), &self.y, &wk.y1);
                    }
                }
                Err(Failure::Stop) => return Err(RadauError::Stopped),
                Err(Failure::Undefined) => {}
            }
        }
        if !en.is_finite() {
            en = f64::INFINITY;
        }
        Ok(en)
    }

    /// The collocation polynomial of the last step at `t` (within that step).
    pub fn interpolate(&self, t: f64) -> Option<Vec<f64>> {
        self.prev.as_ref().map(|p| {
            let mut v = vec![0.0; self.m];
            interpolate_step(p, &self.tab.c, t, &mut v);
            v
        })
    }

    /// Start and end of the last accepted step.
    #[cfg(test)]
    pub fn last_step(&self) -> Option<(f64, f64)> {
        self.prev.as_ref().map(|p| (p.t0, self.t))
    }
}

/// Weighted RMS norm of `v` with the scales `atol_k + rtol max(|a_k|, |b_k|)`.
fn norm(atol: &[f64], rtol: f64, v: &[f64], ya: &[f64], yb: &[f64]) -> f64 {
    let mut s = 0.0;
    for k in 0..v.len() {
        let sc = atol[k] + rtol * ya[k].abs().max(yb[k].abs());
        let r = v[k] / sc;
        s += r * r;
    }
    (s / v.len() as f64).sqrt()
}

/// The collocation polynomial of step `p` at `t` (Lagrange form on `0, c1, c2, 1`), into `out`.
fn interpolate_step(p: &LastStep, c: &[f64; 3], t: f64, out: &mut [f64]) {
    let s = (t - p.t0) / p.h;
    let nodes = [0.0, c[0], c[1], 1.0];
    let mut w = [0.0; 4];
    for (i, wi) in w.iter_mut().enumerate() {
        let mut q = 1.0;
        for (j, &nj) in nodes.iter().enumerate() {
            if i != j {
                q *= (s - nj) / (nodes[i] - nj);
            }
        }
        *wi = q;
    }
    for (k, o) in out.iter_mut().enumerate() {
        *o = p.y0[k] + w[1] * p.z[0][k] + w[2] * p.z[1][k] + w[3] * p.z[2][k];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `y0' = -1e4 (y0 - cos t) - sin t`, `y1' = y0 - 2 y1`: stiff, with the known solution
    /// `y0 = cos t` from `y0(0) = 1`.
    struct Prothero;
    impl System for Prothero {
        fn rhs(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), Failure> {
            dy[0] = -1e4 * (y[0] - t.cos()) - t.sin();
            dy[1] = y[0] - 2.0 * y[1];
            Ok(())
        }
        fn jacobian(&self, _t: f64, _y: &[f64], j: &mut [f64]) -> Result<(), Failure> {
            j.copy_from_slice(&[-1e4, 0.0, 1.0, -2.0]);
            Ok(())
        }
    }

    fn solve(rtol: f64) -> (f64, usize) {
        let mut r = Radau::new(&[1.0, 0.0], 2.0, rtol, &[rtol * 1e-2; 2], 0.03, 1_000_000);
        while !r.step(&Prothero).unwrap() {}
        (r.y[0], r.stats.steps)
    }

    #[test]
    fn transformation_block_diagonalises_the_inverse_matrix() {
        let tab = tableau();
        // gamma0 = 1/gamma is the real eigenvalue of A; alpha +- i beta RADAU5's constants.
        assert!(
            (tab.gamma - 3.637834252744496).abs() < 1e-12,
            "{}",
            tab.gamma
        );
        assert!(
            (tab.alpha - 2.681082873627752).abs() < 1e-12,
            "{}",
            tab.alpha
        );
        assert!((tab.beta - 3.050430199247411).abs() < 1e-12, "{}", tab.beta);
        for i in 0..3 {
            for j in 0..3 {
                let id: f64 = (0..3).map(|k| tab.t[i][k] * tab.ti[k][j]).sum();
                assert!((id - f64::from(u8::from(i == j))).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn stiff_solution_accurate_and_tolerance_proportional() {
        let exact = 2f64.cos();
        let (y_loose, n_loose) = solve(1e-4);
        let (y_tight, n_tight) = solve(1e-8);
        assert!((y_loose - exact).abs() < 1e-4, "{y_loose} vs {exact}");
        assert!((y_tight - exact).abs() < 1e-8, "{y_tight} vs {exact}");
        assert!(n_tight > n_loose);
        // Stiffness does not limit the step: far fewer steps than 2 * 1e4.
        assert!(n_tight < 2000, "{n_tight} steps");
    }

    #[test]
    fn order_five_on_fixed_steps() {
        // Non-stiff y' = -y + sin 5t on [0, 1] with fixed steps: error ratio between h and
        // h/2 ~ 2^5.
        struct Decay;
        impl System for Decay {
            fn rhs(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), Failure> {
                dy[0] = -y[0] + (5.0 * t).sin();
                Ok(())
            }
            fn jacobian(&self, _t: f64, _y: &[f64], j: &mut [f64]) -> Result<(), Failure> {
                j[0] = -1.0;
                Ok(())
            }
        }
        let run = |steps: usize| {
            let mut r = Radau::new(&[1.0], 1.0, 1e-3, &[1e-3], 1e-12, 10_000);
            r.first = false;
            let h = 1.0 / steps as f64;
            for _ in 0..steps {
                Decay.rhs(r.t, &r.y, &mut r.f0).unwrap();
                Decay.jacobian(r.t, &r.y, &mut r.jac).unwrap();
                r.factor(h);
                r.faccon = 1.0;
                assert!(r.newton(&Decay, h).unwrap());
                r.y[0] += r.work.z[2][0];
                r.t += h;
                r.prev = None;
            }
            r.y[0]
        };
        let exact = run(2000);
        let e1 = (run(10) - exact).abs();
        let e2 = (run(20) - exact).abs();
        let order = (e1 / e2).log2();
        assert!(order > 4.6 && order < 5.6, "observed order {order}");
    }

    /// Every output row of a run comes from the dense output, so it is checked inside the
    /// steps too: at five interior points of every accepted step of the Prothero problem
    /// (exact solution `y0 = cos t`, `y1 = (2 cos t + sin t)/5 - 2/5 e^{-2t}`), within the
    /// tolerance `atol + rtol |y|` at rtol 1e-5 and at 1e-8 (measured: 0.36 and 0.37 of it).
    #[test]
    fn dense_output_inside_the_steps_matches_the_exact_solution() {
        let exact = |t: f64| {
            [
                t.cos(),
                (2.0 * t.cos() + t.sin()) / 5.0 - 0.4 * (-2.0 * t).exp(),
            ]
        };
        let worst = |rtol: f64| {
            let atol = rtol * 1e-2;
            let mut r = Radau::new(&[1.0, 0.0], 2.0, rtol, &[atol; 2], 0.03, 1_000_000);
            let mut worst: f64 = 0.0;
            let mut interior = 0;
            loop {
                let done = r.step(&Prothero).unwrap();
                let (t0, t1) = r.last_step().unwrap();
                for k in 1..=5 {
                    let t = t0 + (t1 - t0) * f64::from(k) / 6.0;
                    let y = r.interpolate(t).unwrap();
                    let e = exact(t);
                    for i in 0..2 {
                        worst = worst.max((y[i] - e[i]).abs() / (atol + rtol * e[i].abs()));
                    }
                    interior += 1;
                }
                if done {
                    break;
                }
            }
            assert!(interior > 50, "{interior} interior points");
            worst
        };
        let (loose, tight) = (worst(1e-5), worst(1e-8));
        assert!(
            loose < 1.0 && tight < 1.0,
            "{loose} {tight} tolerance units"
        );
        eprintln!(
            "dense output: worst {loose:.3} (rtol 1e-5), {tight:.3} (rtol 1e-8) tolerance units"
        );
    }

    #[test]
    fn dense_output_matches_endpoints() {
        let mut r = Radau::new(&[1.0, 0.0], 1.0, 1e-6, &[1e-8; 2], 0.03, 1000);
        let y_start = r.y.clone();
        r.step(&Prothero).unwrap();
        let (t0, t1) = r.last_step().unwrap();
        let a = r.interpolate(t0).unwrap();
        let b = r.interpolate(t1).unwrap();
        assert!((a[0] - y_start[0]).abs() < 1e-15);
        assert!((b[0] - r.y[0]).abs() < 1e-12);
    }
}
