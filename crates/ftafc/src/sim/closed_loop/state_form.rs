//! The closed loop in plant coordinates `y = [x_1..x_n, thetahat_1..thetahat_n (, zeta)]`
//! (docs/method.md §5): the paper's formulation. Kept for comparison (`simulation.coordinates =
//! "state"`) and for the conditioning diagnostics, which are stated in `x`.

use super::{Form, Sample, plant_rates};
use crate::controller::design::{Design, Direction};
use crate::controller::engine::Tangent;
use crate::controller::{Evaluation, Fault};
use crate::model::plant::Plant;
use crate::model::reference::Reference;
use crate::scalar::MAX_ORDER;
use crate::scalar::seed;
use num_dual::Dual64;

const MAXN: usize = MAX_ORDER;

/// Controller and plant at one state of the loop, over any scalar: the closed-loop
/// right-hand side `y' = F(t, y)`, `y = [x, thetahat, (zeta)]`, and its exact Jacobian.
pub struct ClosedLoop<'a, P: Plant, R: Reference> {
    design: &'a Design,
    plant: &'a P,
    reference: &'a R,
    n: usize,
    nussbaum: bool,
}

impl<'a, P: Plant, R: Reference> ClosedLoop<'a, P, R> {
    /// The loop of `design` around `plant` tracking `reference`.
    pub fn new(design: &'a Design, plant: &'a P, reference: &'a R) -> Self {
        ClosedLoop {
            design,
            plant,
            reference,
            n: design.order(),
            nussbaum: design.direction() == Direction::Unknown,
        }
    }

    /// Writes `F(t, y)` into `dy`; `Err` where the controller or the plant faults.
    pub fn right_hand_side(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), Fault> {
        self.rhs(t, y, dy).map(|_| ())
    }

    /// The exact Jacobian `dF/dy` at `(t, y)`, row-major (`dim x dim`), from forward-mode
    /// dual numbers, one column per evaluation.
    pub fn jacobian(&self, t: f64, y: &[f64]) -> Result<Vec<f64>, Fault> {
        let m = self.dim();
        let mut jac = vec![0.0; m * m];
        let mut du = vec![0.0; m];
        self.jacobian_u(t, y, &mut jac, &mut du)?;
        Ok(jac)
    }

    fn jacobian_u(&self, t: f64, y: &[f64], jac: &mut [f64], du: &mut [f64]) -> Result<f64, Fault> {
        let m = self.dim();
        let mut yd = [Dual64::from(0.0); 2 * MAXN + 1];
        let mut out = [Dual64::from(0.0); 2 * MAXN + 1];
        let mut u = 0.0;
        for c in 0..m {
            seed::unit(&y[..m], c, &mut yd[..m]);
            let uc = self.rhs(t, &yd[..m], &mut out[..m])?;
            for r in 0..m {
                jac[r * m + c] = out[r].eps;
            }
            du[c] = uc.eps;
            u = uc.re;
        }
        Ok(u)
    }

    /// Dimension of the closed-loop state: `2n`, plus one for `zeta`.
    pub fn dim(&self) -> usize {
        2 * self.n + usize::from(self.nussbaum)
    }

    fn yd(&self, t: f64) -> [f64; MAXN + 1] {
        self.reference.jets(t, self.n)
    }

    fn eval<D: Tangent>(&self, t: f64, y: &[D]) -> Result<Evaluation<D>, Fault> {
        let n = self.n;
        let zeta = if self.nussbaum {
            y[2 * n]
        } else {
            D::from(0.0)
        };
        self.design
            .evaluate_in(t, &y[..n], &self.yd(t)[..n + 1], &y[n..2 * n], zeta)
    }

    /// The closed-loop right-hand side and `u`; `Err` where the controller or plant faults.
    fn rhs<D: Tangent>(&self, t: f64, y: &[D], dy: &mut [D]) -> Result<D, Fault> {
        let n = self.n;
        let ev = self.eval(t, y)?;
        plant_rates(self.plant, t, &y[..n], ev.u, &mut dy[..n])?;
        dy[n..2 * n].copy_from_slice(ev.theta_dot());
        if self.nussbaum {
            dy[2 * n] = ev.zeta_dot;
        }
        if dy.iter().any(|v| !v.re().is_finite()) {
            return Err(Fault::NonFinite {
                what: "adaptive law",
            });
        }
        Ok(ev.u)
    }

    /// Sets `x_i = alpha_{i-1}(t1, out) + z_i(t0, y0)` for `i = 2..n` in `out`.
    fn project(&self, t0: f64, y0: &[f64], t1: f64, out: &mut [f64]) -> Result<(), Fault> {
        let ev = self.eval(t0, y0)?;
        self.place(t1, out, ev.z())
    }

    /// The closed-loop state on the ideal manifold at `t`: `z1 = 0` (`x1 = y_d`),
    /// `z_i = 0` (`x_i = alpha_{i-1}`), with the given adaptive state.
    pub fn on_manifold(&self, t: f64, theta: &[f64], zeta: f64) -> Result<Vec<f64>, Fault> {
        let n = self.n;
        let mut y = vec![0.0; self.dim()];
        y[0] = self.yd(t)[0];
        y[n..2 * n].copy_from_slice(&theta[..n]);
        if self.nussbaum {
            y[2 * n] = zeta;
        }
        self.place(t, &mut y, &[0.0; MAXN])?;
        Ok(y)
    }

    /// `du/dx_i` for `i = 1..n` at `(t, y)`, exactly (dual numbers).
    pub fn input_gains(&self, t: f64, y: &[f64]) -> Result<Vec<f64>, Fault> {
        let n = self.n;
        let m = self.dim();
        let mut out = Vec::with_capacity(n);
        let mut yd = [Dual64::from(0.0); 2 * MAXN + 1];
        for i in 0..n {
            seed::unit(&y[..m], i, &mut yd[..m]);
            out.push(self.eval(t, &yd[..m])?.u.eps);
        }
        Ok(out)
    }

    /// Sets `x_i = alpha_{i-1}(t1, out) + z[i-1]` for `i = 2..n`, in order.
    fn place(&self, t1: f64, out: &mut [f64], z: &[f64]) -> Result<(), Fault> {
        let n = self.n;
        let yd = self.yd(t1);
        let mut z_rest = [0.0; MAXN];
        z_rest[..n - 1].copy_from_slice(&z[1..n]);
        let zeta = if self.nussbaum { out[2 * n] } else { 0.0 };
        let clock = self.design.clock(t1, &yd[..n + 1])?;
        let mut ev = crate::controller::ErrorEvaluation::zero(n);
        self.design.evaluate_error_in(
            crate::controller::rebuild_fn::<f64>(n),
            &clock,
            out[0],
            &z_rest[..n - 1],
            &out[n..2 * n],
            zeta,
            &mut ev,
        )?;
        out[1..n].copy_from_slice(&ev.x()[1..n]);
        Ok(())
    }
}

impl<P: Plant, R: Reference> Form for ClosedLoop<'_, P, R> {
    fn dim(&self) -> usize {
        ClosedLoop::dim(self)
    }
    fn order(&self) -> usize {
        self.n
    }
    fn nussbaum(&self) -> bool {
        self.nussbaum
    }
    fn rhs(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), Fault> {
        ClosedLoop::rhs(self, t, y, dy).map(|_| ())
    }
    fn jacobian_u(&self, t: f64, y: &[f64], jac: &mut [f64], du: &mut [f64]) -> Result<f64, Fault> {
        ClosedLoop::jacobian_u(self, t, y, jac, du)
    }
    #[cfg(feature = "diffsol")]
    fn rhs_dual(&self, t: f64, y: &[Dual64], dy: &mut [Dual64]) -> Result<(), Fault> {
        ClosedLoop::rhs(self, t, y, dy).map(|_| ())
    }
    /// Explicit Euler for `x_1`, `thetahat`, `zeta`; `x_i = alpha_{i-1} + z_i` with the errors
    /// `z_i` kept: the guess stays on the slow manifold of the fast errors.
    fn guess(&self, t: f64, y0: &[f64], f0: &[f64], dt: f64, out: &mut [f64]) -> bool {
        for k in 0..y0.len() {
            out[k] = y0[k] + dt * f0[k];
        }
        let _ = self.project(t, y0, t + dt, out);
        true
    }
    fn scaled(&self, _k: usize) -> bool {
        false
    }
    fn input_gain(&self, t: f64, x: &[f64], u: f64) -> f64 {
        super::input_gain(self.plant, t, x, u)
    }
    fn sample(&self, t: f64, y: &[f64]) -> Result<Sample, Fault> {
        let n = self.n;
        let ev = self.eval(t, y)?;
        let mut s = Sample::from_evaluation(t, self.yd(t)[0], &y[..n], &ev);
        s.theta[..n].copy_from_slice(&y[n..2 * n]);
        if self.nussbaum {
            s.zeta = y[2 * n];
        }
        let mut dx = [0.0; MAXN];
        plant_rates(self.plant, t, &y[..n], ev.u, &mut dx[..n])?;
        Ok(s)
    }
}
