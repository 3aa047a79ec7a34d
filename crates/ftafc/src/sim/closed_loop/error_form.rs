//! The closed loop in backstepping error coordinates (docs/method.md §5a):
//! `w = (x_1, z_2..z_n, thetahat_1..thetahat_n [, zeta])`, with the plant state rebuilt in
//! order, `x_i = alpha_{i-1}(x_1..x_{i-1}, y_d^(0..i-1), mu^(0..i-1), thetahat_1..thetahat_{i-1}) + z_i`,
//! and the dynamics
//!
//! ```text
//! x_1' = f_1(x_1, x_2) + d_1(t)
//! z_i' = f_i(x_1..x_{i+1}) + d_i(t) - alpha_{i-1}'          (x_{n+1} = u)
//! ```
//!
//! where `alpha_{i-1}'` is the chain rule through the exact partials the controller computes
//! anyway, with the true plant derivatives. The errors `z_i` are integrator states with their
//! own relative precision, so the tolerances act on them directly instead of on the
//! cancellation `x_i - alpha_{i-1}`.
//!
//! The Jacobian is exact and taken in one pass: the whole right-hand side is evaluated over a
//! gradient number `DualSVec<f64, 2n+1>` seeded in every component of `w` (for that, the
//! recursion of the design's order is instantiated over that type alone).

use super::{Form, Sample, plant_rates_with};
use crate::controller::design::{Design, Direction};
use crate::controller::engine::Tangent;
use crate::controller::{Clock, ErrorEvaluation, Fault, Rebuild, rebuild_values};
use crate::model::plant::Plant;
use crate::model::reference::Reference;
use crate::scalar::{MAX_ORDER, Scalar};
#[cfg(feature = "diffsol")]
use num_dual::Dual64;
use num_dual::DualSVec;
use std::cell::RefCell;

const MAXN: usize = MAX_ORDER;
const MAXDIM: usize = 2 * MAXN + 1;

/// The closed loop of `design` around `plant` tracking `reference`, in error coordinates.
pub struct ErrorLoop<'a, P: Plant, R: Reference> {
    design: &'a Design,
    plant: &'a P,
    reference: &'a R,
    n: usize,
    nussbaum: bool,
    /// The last [`INSTANTS`] instants evaluated, and the slot the next one replaces.
    instants: RefCell<([Option<Instant>; INSTANTS], usize)>,
}

/// What the loop needs of time alone at one instant: the controller's [`Clock`] and the
/// plant's disturbance `d(t)`.
#[derive(Clone, Copy)]
struct Instant {
    clock: Clock,
    d: [f64; MAXN],
}

/// Instants remembered by [`ErrorLoop`]: the start and the three stage times of a step.
const INSTANTS: usize = 4;

impl<'a, P: Plant, R: Reference> ErrorLoop<'a, P, R> {
    /// The loop of `design` around `plant` tracking `reference`.
    pub fn new(design: &'a Design, plant: &'a P, reference: &'a R) -> Self {
        ErrorLoop {
            design,
            plant,
            reference,
            n: design.order(),
            nussbaum: design.direction() == Direction::Unknown,
            instants: RefCell::new(([None; INSTANTS], 0)),
        }
    }

    /// Dimension of `w`: `2n`, plus one for `zeta`.
    pub fn dim(&self) -> usize {
        2 * self.n + usize::from(self.nussbaum)
    }

    fn yd(&self, t: f64) -> [f64; MAXN + 1] {
        self.reference.jets(t, self.n)
    }

    /// `f` of the instant `t` (the reference, performance function and disturbance there),
    /// read in place from the last few instants asked for when `t` is one of them: an implicit
    /// step evaluates the loop at the same stage times in every Newton iteration.
    fn instant<T>(&self, t: f64, f: impl FnOnce(&Instant) -> Result<T, Fault>) -> Result<T, Fault> {
        let mut memo = self.instants.borrow_mut();
        let (slots, next) = &mut *memo;
        let hit = slots.iter().position(|c| {
            c.as_ref()
                .is_some_and(|c| c.clock.t.to_bits() == t.to_bits())
        });
        let k = match hit {
            Some(k) => k,
            None => {
                let clock = self.design.clock(t, &self.yd(t)[..self.n + 1])?;
                let mut d = [0.0; MAXN];
                self.plant.disturbance(t, &mut d[..self.n]);
                let k = *next;
                slots[k] = Some(Instant { clock, d });
                *next = (k + 1) % INSTANTS;
                k
            }
        };
        let at = slots[k].as_ref().expect("filled above");
        f(at)
    }

    /// The error coordinates `w` of the plant-coordinate state `y = [x, thetahat (, zeta)]`:
    /// `z_i = x_i - alpha_{i-1}` (docs/method.md §5a, `z_i(0) = x_i(0) - alpha_{i-1}(0)`).
    pub fn from_state(&self, t: f64, y: &[f64]) -> Result<Vec<f64>, Fault> {
        let n = self.n;
        let zeta = if self.nussbaum { y[2 * n] } else { 0.0 };
        let ev = self
            .design
            .evaluate_in(t, &y[..n], &self.yd(t)[..n + 1], &y[n..2 * n], zeta)?;
        let mut w = y.to_vec();
        w[1..n].copy_from_slice(&ev.z()[1..n]);
        Ok(w)
    }

    /// The plant-coordinate state `[x, thetahat (, zeta)]` of `w`.
    pub fn to_state(&self, t: f64, w: &[f64]) -> Result<Vec<f64>, Fault> {
        let mut ev = ErrorEvaluation::zero(self.n);
        self.eval(rebuild_values(self.n), t, w, &mut ev)?;
        let mut y = w.to_vec();
        y[1..self.n].copy_from_slice(&ev.x()[1..self.n]);
        Ok(y)
    }

    /// The controller at `(t, w)`, into `ev`; the plant's disturbance at `t`.
    fn eval<D: Tangent>(
        &self,
        rb: Rebuild<D>,
        t: f64,
        w: &[D],
        ev: &mut ErrorEvaluation<D>,
    ) -> Result<[f64; MAXN], Fault> {
        let n = self.n;
        let zeta = if self.nussbaum {
            w[2 * n]
        } else {
            D::from(0.0)
        };
        self.instant(t, |at| {
            self.design
                .evaluate_error_in(rb, &at.clock, w[0], &w[1..n], &w[n..2 * n], zeta, ev)?;
            Ok(at.d)
        })
    }

    /// `w' = F(t, w)` and `u`, over any scalar; `Err` where the controller or plant faults.
    fn rhs_with<D: Tangent>(
        &self,
        rb: Rebuild<D>,
        t: f64,
        w: &[D],
        dw: &mut [D],
    ) -> Result<D, Fault> {
        let n = self.n;
        let mut ev = ErrorEvaluation::zero(n);
        let d = self.eval(rb, t, w, &mut ev)?;
        let mut xdot = [D::from(0.0); MAXN];
        plant_rates_with(self.plant, t, ev.x(), ev.ev.u, &d, &mut xdot[..n])?;
        self.rates(&ev, &xdot, dw)?;
        Ok(ev.ev.u)
    }

    /// `w'` from the controller `ev` and the true plant derivatives `xdot` at the same point.
    fn rates<D: Scalar>(
        &self,
        ev: &ErrorEvaluation<D>,
        xdot: &[D; MAXN],
        dw: &mut [D],
    ) -> Result<(), Fault> {
        let n = self.n;
        dw[0] = xdot[0];
        for i in 2..=n {
            dw[i - 1] = xdot[i - 1] - ev.alpha_dot(i - 1, &xdot[..i - 1]);
        }
        dw[n..2 * n].copy_from_slice(ev.ev.theta_dot());
        if self.nussbaum {
            dw[2 * n] = ev.ev.zeta_dot;
        }
        if dw.iter().any(|v| !v.re().is_finite()) {
            return Err(Fault::NonFinite {
                what: "error dynamics",
            });
        }
        Ok(())
    }

    /// The output row at `(t, w)` and the evaluation it came from, with the plant derivatives
    /// there.
    fn sample_with(
        &self,
        t: f64,
        w: &[f64],
        ev: &mut ErrorEvaluation<f64>,
        xdot: &mut [f64; MAXN],
    ) -> Result<Sample, Fault> {
        let n = self.n;
        let d = self.eval(rebuild_values(n), t, w, ev)?;
        let mut s = Sample::from_evaluation(t, ev.yd()[0], ev.x(), &ev.ev);
        s.theta[..n].copy_from_slice(&w[n..2 * n]);
        if self.nussbaum {
            s.zeta = w[2 * n];
        }
        plant_rates_with(self.plant, t, ev.x(), ev.ev.u, &d, &mut xdot[..n])?;
        Ok(s)
    }

    /// Writes `F(t, w)` into `dw`; `Err` where the controller or the plant faults.
    pub fn right_hand_side(&self, t: f64, w: &[f64], dw: &mut [f64]) -> Result<(), Fault> {
        self.rhs_with(rebuild_values(self.n), t, w, dw).map(|_| ())
    }

    /// The exact Jacobian `dF/dw` at `(t, w)`, row-major, from one evaluation over gradient
    /// numbers.
    pub fn jacobian(&self, t: f64, w: &[f64]) -> Result<Vec<f64>, Fault> {
        let m = self.dim();
        let mut jac = vec![0.0; m * m];
        let mut du = vec![0.0; m];
        self.jacobian_u(t, w, &mut jac, &mut du)?;
        Ok(jac)
    }

    fn jacobian_u(&self, t: f64, w: &[f64], jac: &mut [f64], du: &mut [f64]) -> Result<f64, Fault> {
        use crate::controller::{rebuild2, rebuild3, rebuild4, rebuild5};
        match self.n {
            2 => self.jacobian_in::<5>(rebuild2, t, w, jac, du),
            3 => self.jacobian_in::<7>(rebuild3, t, w, jac, du),
            4 => self.jacobian_in::<9>(rebuild4, t, w, jac, du),
            5 => self.jacobian_in::<11>(rebuild5, t, w, jac, du),
            _ => unreachable!("the builder admits 2 <= n <= MAX_ORDER"),
        }
    }

    /// The Jacobian over `DualSVec<f64, K>` (`K >= dim`), with `u` and `du/dw`.
    fn jacobian_in<const K: usize>(
        &self,
        rb: Rebuild<DualSVec<f64, K>>,
        t: f64,
        w: &[f64],
        jac: &mut [f64],
        du: &mut [f64],
    ) -> Result<f64, Fault> {
        let m = self.dim();
        debug_assert!(m <= K);
        let mut wd = [DualSVec::<f64, K>::from_re(0.0); MAXDIM];
        crate::scalar::seed::gradient(&w[..m], &mut wd[..m]);
        let mut out = [DualSVec::<f64, K>::from_re(0.0); MAXDIM];
        let u = self.rhs_with(rb, t, &wd[..m], &mut out[..m])?;
        for r in 0..m {
            for c in 0..m {
                jac[r * m + c] = out[r].eps.0.as_ref().map_or(0.0, |g| g[c]);
            }
        }
        for c in 0..m {
            du[c] = u.eps.0.as_ref().map_or(0.0, |g| g[c]);
        }
        Ok(u.re)
    }
}

impl<P: Plant, R: Reference> Form for ErrorLoop<'_, P, R> {
    fn dim(&self) -> usize {
        ErrorLoop::dim(self)
    }
    fn order(&self) -> usize {
        self.n
    }
    fn nussbaum(&self) -> bool {
        self.nussbaum
    }
    fn rhs(&self, t: f64, w: &[f64], dw: &mut [f64]) -> Result<(), Fault> {
        self.right_hand_side(t, w, dw)
    }
    fn jacobian_u(&self, t: f64, w: &[f64], jac: &mut [f64], du: &mut [f64]) -> Result<f64, Fault> {
        ErrorLoop::jacobian_u(self, t, w, jac, du)
    }
    #[cfg(feature = "diffsol")]
    fn rhs_dual(&self, t: f64, w: &[Dual64], dw: &mut [Dual64]) -> Result<(), Fault> {
        self.rhs_with(crate::controller::rebuild_fn::<Dual64>(self.n), t, w, dw)
            .map(|_| ())
    }
    fn scaled(&self, k: usize) -> bool {
        (1..self.n).contains(&k)
    }
    fn input_gain(&self, t: f64, x: &[f64], u: f64) -> f64 {
        super::input_gain(self.plant, t, x, u)
    }
    fn sample(&self, t: f64, w: &[f64]) -> Result<Sample, Fault> {
        let mut ev = ErrorEvaluation::zero(self.n);
        self.sample_with(t, w, &mut ev, &mut [0.0; MAXN])
    }
    fn sample_rate(&self, t: f64, w: &[f64], dw: &mut [f64]) -> Result<(Sample, bool), Fault> {
        let mut ev = ErrorEvaluation::zero(self.n);
        let mut xdot = [0.0; MAXN];
        let s = self.sample_with(t, w, &mut ev, &mut xdot)?;
        Ok((s, self.rates(&ev, &xdot, dw).is_ok()))
    }
}
