//! Radau IIA (3 stages, order 5, L-stable, stiffly accurate) with full Newton iterations on the
//! stage equations, for the small dense closed-loop systems of this crate.
//!
//! Why written here: the closed loop has a fast mode of 1e7..1e10 /s whose error `z_n` enters
//! the adaptive laws quadratically. Any predictor that leaves the slow manifold makes the first
//! Newton update inaccurate; the modified-Newton solvers of diffsol (BDF, SDIRK) then see a
//! convergence rate near 1 on the second iteration, declare divergence and cut the step, and
//! end up taking 1e5..1e6 steps (see the closing notes of issue 3). Starting every step from
//! the last state (`Z = 0`) and using the exact Jacobian at every iterate (cheap here: the
//! system has at most 11 states and the Jacobian comes from dual numbers) converges in a few
//! iterations at steps orders of magnitude larger. The error estimate is Hairer and Wanner's
//! embedded order-3 formula filtered by `(I - h gamma0 J)^{-1}`; dense output is the
//! collocation polynomial.

use nalgebra::{DMatrix, DVector};

/// The ODE `y' = F(t, y)` with an exact Jacobian.
pub(crate) trait System {
    /// `Err(())` where `F` is undefined (the caller records why).
    fn rhs(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), ()>;
    /// Row-major `dim x dim`.
    fn jacobian(&self, t: f64, y: &[f64], jac: &mut [f64]) -> Result<(), ()>;
    /// Starting guess for the state at `t + dt` from `y0` and `f0 = F(t, y0)` (default:
    /// `y0` itself). A system with a known slow manifold projects onto it here.
    fn guess(&self, _t: f64, y0: &[f64], _f0: &[f64], _dt: f64, out: &mut [f64]) {
        out.copy_from_slice(y0);
    }
}

/// Counters of a run.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct RadauStats {
    pub steps: usize,
    pub rejected: usize,
    pub newton_failures: usize,
    pub rhs: usize,
    pub jacobians: usize,
    pub lu: usize,
}

struct Tableau {
    c: [f64; 3],
    a: [[f64; 3]; 3],
    gamma0: f64,
    /// Coefficients of the stage increments in the error estimate.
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
    // gamma0: the real eigenvalue of A.
    let gamma0 = (6.0 + 81f64.cbrt() - 9f64.cbrt()) / 30.0;
    // Embedded weights (gamma0 at c = 0, bh at c1..c3) of order 3.
    let m = DMatrix::from_row_slice(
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
    let bh = m.lu().solve(&rhs).expect("Vandermonde system is regular");
    let am = DMatrix::from_fn(3, 3, |i, j| a[i][j]);
    let ainv = am.try_inverse().expect("A is regular");
    let mut e = [0.0; 3];
    for (j, ej) in e.iter_mut().enumerate() {
        *ej = (0..3).map(|i| (bh[i] - a[2][i]) * ainv[(i, j)]).sum();
    }
    Tableau { c, a, gamma0, e }
}

/// The last accepted step, for dense output: start time, step size, start state, stage
/// increments.
type LastStep = (f64, f64, Vec<f64>, [Vec<f64>; 3]);

/// Radau IIA integrator state.
pub(crate) struct Radau {
    tab: Tableau,
    m: usize,
    pub t: f64,
    pub y: Vec<f64>,
    h: f64,
    t_end: f64,
    rtol: f64,
    atol: f64,
    newton_tol: f64,
    /// Previous step, for dense output: start time, step, start state, stage increments.
    prev: Option<LastStep>,
    first: bool,
    /// Steps are shortened to land on this time (an output time), then resume their size.
    pub t_stop: f64,
    pub stats: RadauStats,
    max_steps: usize,
}

/// Why a step could not be taken.
#[derive(Debug)]
pub(crate) enum RadauError {
    StepSizeUnderflow { t: f64, h: f64 },
    StepLimit,
}

impl Radau {
    pub fn new(
        y0: &[f64],
        t_end: f64,
        rtol: f64,
        atol: f64,
        newton_tol: f64,
        max_steps: usize,
    ) -> Self {
        Radau {
            tab: tableau(),
            m: y0.len(),
            t: 0.0,
            y: y0.to_vec(),
            h: 0.0,
            t_end,
            rtol,
            atol,
            newton_tol,
            prev: None,
            first: true,
            t_stop: t_end,
            stats: RadauStats::default(),
            max_steps,
        }
    }

    fn norm(&self, v: &[f64], ya: &[f64], yb: &[f64]) -> f64 {
        let s: f64 = v
            .iter()
            .zip(ya.iter().zip(yb))
            .map(|(e, (a, b))| {
                let sc = self.atol + self.rtol * a.abs().max(b.abs());
                (e / sc) * (e / sc)
            })
            .sum();
        (s / v.len() as f64).sqrt()
    }

    fn initial_step<S: System>(&mut self, sys: &S) -> f64 {
        let mut f0 = vec![0.0; self.m];
        self.stats.rhs += 1;
        if sys.rhs(self.t, &self.y, &mut f0).is_err() {
            return 1e-8;
        }
        let d0 = self.norm(&self.y, &self.y, &self.y);
        let d1 = self.norm(&f0, &self.y, &self.y);
        let h = if d0 < 1e-5 || d1 < 1e-5 {
            1e-6
        } else {
            0.01 * d0 / d1
        };
        h.min(self.t_end - self.t).max(1e-12)
    }

    /// One accepted step (retrying internally with smaller steps). Returns whether `t_end`
    /// was reached.
    pub fn step<S: System>(&mut self, sys: &S) -> Result<bool, RadauError> {
        if self.stats.steps >= self.max_steps {
            return Err(RadauError::StepLimit);
        }
        if self.first {
            self.h = self.initial_step(sys);
            self.first = false;
        }
        let m = self.m;
        let mut f0 = vec![0.0; m];
        self.stats.rhs += 1;
        let f0_ok = sys.rhs(self.t, &self.y, &mut f0).is_ok();
        let mut jac = vec![0.0; m * m];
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
            if h < 1e-14 * self.t.abs().max(1.0) {
                return Err(RadauError::StepSizeUnderflow { t: self.t, h });
            }
            match self.attempt(sys, h, &f0, f0_ok, &mut jac, rejected_before) {
                Some((z, err)) => {
                    let fac = (0.9 * err.max(1e-10).powf(-0.25)).clamp(0.2, 5.0);
                    if err <= 1.0 {
                        let y_old = self.y.clone();
                        for k in 0..m {
                            self.y[k] += z[2][k];
                        }
                        self.prev = Some((self.t, h, y_old, z));
                        self.t = if landing { target } else { self.t + h };
                        self.stats.steps += 1;
                        let next = if rejected_before {
                            h * fac.min(1.0)
                        } else {
                            h * fac
                        };
                        // A step shortened to land keeps the size the controller had planned.
                        self.h = if landing && !rejected_before {
                            next.max(self.h)
                        } else {
                            next
                        };
                        return Ok(self.t >= self.t_end);
                    }
                    self.stats.rejected += 1;
                    rejected_before = true;
                    self.h = h * fac.min(0.5);
                }
                None => {
                    self.stats.newton_failures += 1;
                    rejected_before = true;
                    self.h = h * 0.25;
                }
            }
        }
    }

    /// Solves the stage equations from the system's starting guess, first by Newton with the
    /// stage Jacobians of the guess kept fixed (one LU), then, if that does not contract, by
    /// full Newton; returns the stage increments and the scaled error estimate, or `None`.
    /// (Simplified Newton with the single Jacobian at the step's start was tried on the
    /// paper's examples: it does not contract on this problem.)
    fn attempt<S: System>(
        &mut self,
        sys: &S,
        h: f64,
        f0: &[f64],
        f0_ok: bool,
        jac: &mut [f64],
        rejected_before: bool,
    ) -> Option<([Vec<f64>; 3], f64)> {
        if !f0_ok {
            return None;
        }
        let m = self.m;
        self.stats.jacobians += 1;
        sys.jacobian(self.t, &self.y, jac).ok()?;
        let j0 = jac.to_vec();
        let z = match self.newton(sys, h, f0, jac, false) {
            Some(z) => z,
            None => self.newton(sys, h, f0, jac, true)?,
        };
        // Error estimate: (I - h gamma0 J0)^{-1} (gamma0 h f0 + sum e_j Z_j).
        let tab = &self.tab;
        let g = h * tab.gamma0;
        let mut mat = DMatrix::<f64>::identity(m, m);
        for r in 0..m {
            for c in 0..m {
                mat[(r, c)] -= g * j0[r * m + c];
            }
        }
        let lu = mat.lu();
        self.stats.lu += 1;
        let raw: Vec<f64> = (0..m)
            .map(|k| g * f0[k] + tab.e[0] * z[0][k] + tab.e[1] * z[1][k] + tab.e[2] * z[2][k])
            .collect();
        let mut err = lu.solve(&DVector::from_column_slice(&raw))?;
        let y1: Vec<f64> = (0..m).map(|k| self.y[k] + z[2][k]).collect();
        let mut en = self.norm(err.as_slice(), &self.y, &y1);
        if en >= 1.0 && (self.stats.steps == 0 || rejected_before) {
            // Hairer's improved estimate for very stiff components.
            let ye: Vec<f64> = (0..m).map(|k| self.y[k] + err[k]).collect();
            let mut fe = vec![0.0; m];
            self.stats.rhs += 1;
            if sys.rhs(self.t, &ye, &mut fe).is_ok() {
                let tab = &self.tab;
                let raw2: Vec<f64> = (0..m)
                    .map(|k| {
                        g * fe[k] + tab.e[0] * z[0][k] + tab.e[1] * z[1][k] + tab.e[2] * z[2][k]
                    })
                    .collect();
                if let Some(e2) = lu.solve(&DVector::from_column_slice(&raw2)) {
                    err = e2;
                    en = self.norm(err.as_slice(), &self.y, &y1);
                }
            }
        }
        if !en.is_finite() {
            return None;
        }
        Some((z, en))
    }

    /// Newton on `G(Z) = Z - h (A x I) F(y + Z) = 0`. With `full` the iteration matrix is
    /// rebuilt from the exact Jacobian at every stage and iterate; without, it is built once
    /// from the stage Jacobians at the starting guess.
    fn newton<S: System>(
        &mut self,
        sys: &S,
        h: f64,
        f0: &[f64],
        jac: &mut [f64],
        full: bool,
    ) -> Option<[Vec<f64>; 3]> {
        let m = self.m;
        let n3 = 3 * m;
        let mut z: [Vec<f64>; 3] = [vec![0.0; m], vec![0.0; m], vec![0.0; m]];
        let mut g = vec![0.0; m];
        for (j, zj) in z.iter_mut().enumerate() {
            sys.guess(self.t, &self.y, f0, self.tab.c[j] * h, &mut g);
            if g.iter().all(|v| v.is_finite()) {
                for k in 0..m {
                    zj[k] = g[k] - self.y[k];
                }
            }
        }
        let mut fz: [Vec<f64>; 3] = [vec![0.0; m], vec![0.0; m], vec![0.0; m]];
        let mut yst = vec![0.0; m];
        let mut big = DMatrix::<f64>::zeros(n3, n3);
        let mut res = DVector::<f64>::zeros(n3);
        let assemble = |big: &mut DMatrix<f64>, j: usize, jm: &[f64], a: &[[f64; 3]; 3]| {
            for i in 0..3 {
                let ha = h * a[i][j];
                for r in 0..m {
                    for c in 0..m {
                        big[(i * m + r, j * m + c)] =
                            if i == j && r == c { 1.0 } else { 0.0 } - ha * jm[r * m + c];
                    }
                }
            }
        };
        let mut min_norm = f64::INFINITY;
        let mut last_norm = f64::INFINITY;
        let mut lu = None;
        for iter in 0..(if full { 12 } else { 8 }) {
            for j in 0..3 {
                for k in 0..m {
                    yst[k] = self.y[k] + z[j][k];
                }
                let tj = self.t + self.tab.c[j] * h;
                self.stats.rhs += 1;
                sys.rhs(tj, &yst, &mut fz[j]).ok()?;
                if full || iter == 0 {
                    self.stats.jacobians += 1;
                    sys.jacobian(tj, &yst, jac).ok()?;
                    assemble(&mut big, j, jac, &self.tab.a);
                }
            }
            for i in 0..3 {
                for r in 0..m {
                    let s: f64 = (0..3).map(|j| self.tab.a[i][j] * fz[j][r]).sum();
                    res[i * m + r] = -(z[i][r] - h * s);
                }
            }
            if full || iter == 0 {
                self.stats.lu += 1;
                lu = Some(big.clone().lu());
            }
            let dz = lu.as_ref()?.solve(&res)?;
            if dz.iter().any(|v| !v.is_finite()) {
                return None;
            }
            for i in 0..3 {
                for r in 0..m {
                    z[i][r] += dz[i * m + r];
                }
            }
            let mut worst: f64 = 0.0;
            for i in 0..3 {
                let yi: Vec<f64> = (0..m).map(|k| self.y[k] + z[i][k]).collect();
                worst = worst.max(self.norm(&dz.as_slice()[i * m..(i + 1) * m], &self.y, &yi));
            }
            if worst <= self.newton_tol {
                return Some(z);
            }
            if full {
                // Full Newton may wander before it converges quadratically; growth by orders
                // of magnitude over the smallest update so far means divergence.
                if worst > 1e4 * min_norm && worst > 1.0 {
                    return None;
                }
            } else if iter > 0 && worst > 0.9 * last_norm {
                // The iteration matrix from the starting guess must contract.
                return None;
            }
            last_norm = worst;
            min_norm = min_norm.min(worst);
        }
        None
    }

    /// The collocation polynomial of the last step at `t` (within that step).
    pub fn interpolate(&self, t: f64) -> Option<Vec<f64>> {
        let (t0, h, y0, z) = self.prev.as_ref()?;
        let s = (t - t0) / h;
        let nodes = [0.0, self.tab.c[0], self.tab.c[1], 1.0];
        // Lagrange basis on the nodes; the value at node 0 is Z = 0.
        let mut w = [0.0; 4];
        for (i, wi) in w.iter_mut().enumerate() {
            let mut p = 1.0;
            for (j, &nj) in nodes.iter().enumerate() {
                if i != j {
                    p *= (s - nj) / (nodes[i] - nj);
                }
            }
            *wi = p;
        }
        Some(
            (0..self.m)
                .map(|k| y0[k] + w[1] * z[0][k] + w[2] * z[1][k] + w[3] * z[2][k])
                .collect(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// y' = -50 (y - cos t), a stiff linear problem with a known solution.
    struct Prothero;
    impl System for Prothero {
        fn rhs(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), ()> {
            dy[0] = -1e4 * (y[0] - t.cos()) - t.sin();
            dy[1] = y[0] - 2.0 * y[1];
            Ok(())
        }
        fn jacobian(&self, _t: f64, _y: &[f64], j: &mut [f64]) -> Result<(), ()> {
            j.copy_from_slice(&[-1e4, 0.0, 1.0, -2.0]);
            Ok(())
        }
    }

    fn solve(rtol: f64) -> (f64, usize) {
        let mut r = Radau::new(&[1.0, 0.0], 2.0, rtol, rtol * 1e-2, 1e-3, 1_000_000);
        while !r.step(&Prothero).unwrap() {}
        (r.y[0], r.stats.steps)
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
        // Non-stiff y' = -y on [0, 1] with fixed steps: error ratio between h and h/2 ~ 2^5.
        struct Decay;
        impl System for Decay {
            fn rhs(&self, _t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), ()> {
                dy[0] = -y[0] + (5.0 * _t).sin();
                Ok(())
            }
            fn jacobian(&self, _t: f64, _y: &[f64], j: &mut [f64]) -> Result<(), ()> {
                j[0] = -1.0;
                Ok(())
            }
        }
        let run = |steps: usize| {
            let mut r = Radau::new(&[1.0], 1.0, 1e-3, 1e-3, 1e-14, 10_000);
            r.first = false;
            for _ in 0..steps {
                r.h = 1.0 / steps as f64;
                let f0 = {
                    let mut f = [0.0];
                    Decay.rhs(r.t, &r.y, &mut f).unwrap();
                    f
                };
                let mut jac = [0.0];
                let (z, _) = r.attempt(&Decay, r.h, &f0, true, &mut jac, false).unwrap();
                r.y[0] += z[2][0];
                r.t += r.h;
            }
            r.y[0]
        };
        // Reference by a very fine run.
        let exact = run(2000);
        let e1 = (run(10) - exact).abs();
        let e2 = (run(20) - exact).abs();
        let order = (e1 / e2).log2();
        assert!(order > 4.6 && order < 5.6, "observed order {order}");
    }

    #[test]
    fn dense_output_matches_endpoints() {
        let mut r = Radau::new(&[1.0, 0.0], 1.0, 1e-6, 1e-8, 1e-3, 1000);
        let y_start = r.y.clone();
        r.step(&Prothero).unwrap();
        let (t0, h, _, _) = r.prev.clone().unwrap();
        let a = r.interpolate(t0).unwrap();
        let b = r.interpolate(t0 + h).unwrap();
        assert!((a[0] - y_start[0]).abs() < 1e-15);
        assert!((b[0] - r.y[0]).abs() < 1e-12);
    }
}
