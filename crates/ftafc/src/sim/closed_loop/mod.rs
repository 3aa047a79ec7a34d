//! Closed loop of plant and controller (docs/method.md §5), integrated by this crate's Radau IIA method
//! (or, for comparison and with the `diffsol` feature, diffsol's BDF and SDIRK methods) with
//! exact Jacobians: the controller's by the evaluation engine's tangent pass over its tape
//! (by nested num-dual numbers with `simulation.evaluator = "nested"`), the plant's by num-dual.
//! A sampled run (docs/method.md §5b, module `sampled`) holds the board's command between samples
//! and integrates the plant alone with an explicit Dormand–Prince method.
//!
//! Two formulations of the same loop:
//! - [`ErrorLoop`] (default): backstepping error coordinates
//!   `w = (x_1, z_2..z_n, thetahat, zeta)` (docs/method.md §5a). The fast errors `z_i` are states of
//!   their own, so their tolerances can be set by what they do to `u`: the absolute tolerance of
//!   `z_i` is `min(atol, U_TOLERANCE (atol + rtol |u|) / |du/dz_i|)`, which holds the local
//!   error of `u` to [`U_TOLERANCE`] times the `atol + rtol |x|` rule of the states, and no
//!   lower than a multiple of what rounding of the other components lets a `z_i` resolve
//!   (its rounding floor); module `tolerance` says how both figures were chosen.
//! - [`ClosedLoop`]: the plant's coordinates `[x, thetahat, zeta]`, the paper's formulation.
//!
//! A run stops with a [`StopReason`] and keeps the trajectory computed so far when
//! `|z1| >= mu(t)`, `|x_i| >= k_ci`, `|alpha_{i-1}| >= k_ci`, or a value stops being finite,
//! judged on the accepted trajectory only: the time of the fault is located by bisection on the
//! integrator's dense output, and the last admissible point is the last row. The metrics cover
//! every accepted step and the stop, not only the output rows.

#[cfg(feature = "diffsol")]
mod diffsol_adapter;
mod driver;
mod error_form;
mod options;
mod outcome;
pub(crate) mod sampled;
mod state_form;
mod tolerance;
mod trajectory;

use driver::*;
pub use error_form::ErrorLoop;
pub use options::*;
pub use outcome::*;
pub use sampled::{PLANT_ATOL, PLANT_RTOL, SampledStats};
pub use state_form::ClosedLoop;
pub use tolerance::*;
pub use trajectory::*;

use crate::controller::design::{Design, DesignError};
use crate::controller::{ControllerState, Evaluation, Fault, FaultAt};
use crate::model::plant::Plant;
use crate::model::reference::Reference;
use crate::scalar::MAX_ORDER;
use crate::scalar::Scalar;
use crate::sim::implementation::Implementation;
use crate::sim::radau::{Failure, Radau, RadauError, System};
use num_dual::Dual64;
use std::cell::{Cell, RefCell};
use std::sync::atomic::{AtomicBool, Ordering};
use thiserror::Error;

const MAXN: usize = MAX_ORDER;

/// A closed-loop simulation: design, plant, reference, initial point and options.
pub struct Simulation<'a, P: Plant, R: Reference> {
    design: &'a Design,
    plant: &'a P,
    reference: &'a R,
    x0: Vec<f64>,
    state0: ControllerState,
    options: SimulationOptions,
    observer: Option<&'a dyn Observer>,
}

/// The plant's rates `x' = f(t, x, u) + d(t)`, `Err` when one is not finite.
fn plant_rates<P: Plant, D: Scalar>(
    plant: &P,
    t: f64,
    x: &[D],
    u: D,
    dx: &mut [D],
) -> Result<(), Fault> {
    let mut d = [0.0; MAXN];
    plant.disturbance(t, &mut d[..x.len()]);
    plant_rates_with(plant, t, x, u, &d, dx)
}

/// [`plant_rates`] with the disturbance `d(t)` given ([`Plant::dynamics_with`]).
fn plant_rates_with<P: Plant, D: Scalar>(
    plant: &P,
    t: f64,
    x: &[D],
    u: D,
    d: &[f64; MAXN],
    dx: &mut [D],
) -> Result<(), Fault> {
    plant.dynamics_with(t, x, u, d, dx);
    if dx.iter().any(|v| !v.re().is_finite()) {
        return Err(Fault::NonFinite {
            what: "plant dynamics",
        });
    }
    Ok(())
}

/// `g_n = df_n/du` of `plant` at `(t, x, u)`, exactly (one dual evaluation).
pub(crate) fn input_gain<P: Plant>(plant: &P, t: f64, x: &[f64], u: f64) -> f64 {
    let n = plant.order();
    // x and u together, moving along u.
    let mut xu = [0.0; MAXN + 1];
    xu[..n].copy_from_slice(&x[..n]);
    xu[n] = u;
    let mut d = [Dual64::from(0.0); MAXN + 1];
    crate::scalar::seed::unit(&xu[..=n], n, &mut d[..=n]);
    let mut dx = [Dual64::from(0.0); MAXN];
    plant.f(t, &d[..n], d[n], &mut dx[..n]);
    dx[n - 1].eps
}

/// Below this `|g_n|` the plant no longer responds to `u` (docs/method.md §1, Assumption 1 fails).
pub const LOST_AUTHORITY: f64 = 1e-8;

/// A formulation of the loop as an ODE `y' = F(t, y)` for the integrators.
pub(crate) trait Form {
    fn dim(&self) -> usize;
    fn order(&self) -> usize;
    fn nussbaum(&self) -> bool;
    fn rhs(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), Fault>;
    /// The Jacobian (row-major) and `du/dy`; returns `u`.
    fn jacobian_u(&self, t: f64, y: &[f64], jac: &mut [f64], du: &mut [f64]) -> Result<f64, Fault>;
    /// `F` over forward-mode dual numbers (for diffsol's Jacobian-vector products).
    #[cfg(feature = "diffsol")]
    fn rhs_dual(&self, t: f64, y: &[Dual64], dy: &mut [Dual64]) -> Result<(), Fault>;
    /// `J v` by one evaluation of [`Form::rhs_dual`] seeded in the direction `v`.
    #[cfg(feature = "diffsol")]
    fn jvp(&self, t: f64, y: &[f64], v: &[f64], jv: &mut [f64]) -> Result<(), Fault> {
        let m = y.len();
        let mut yd = [Dual64::from(0.0); 2 * MAXN + 1];
        crate::scalar::seed::direction(&y[..m], &v[..m], &mut yd[..m]);
        let mut out = [Dual64::from(0.0); 2 * MAXN + 1];
        self.rhs_dual(t, &yd[..m], &mut out[..m])?;
        for k in 0..m {
            jv[k] = out[k].eps;
        }
        Ok(())
    }
    /// A starting guess for Newton (`false`: extrapolate the last step).
    fn guess(&self, _t: f64, _y0: &[f64], _f0: &[f64], _dt: f64, _out: &mut [f64]) -> bool {
        false
    }
    /// Whether component `k`'s absolute tolerance is scaled by its effect on `u`.
    fn scaled(&self, k: usize) -> bool;
    /// The output row at `(t, y)`, `Err` where the point is inadmissible.
    fn sample(&self, t: f64, y: &[f64]) -> Result<Sample, Fault>;
    /// [`Form::sample`] and `F(t, y)` into `dy` (`true` where `F` is defined there), from one
    /// evaluation where the form can: an accepted point is sampled, and the next step starts
    /// from `F` at the same point.
    fn sample_rate(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(Sample, bool), Fault> {
        let s = self.sample(t, y)?;
        Ok((s, self.rhs(t, y, dy).is_ok()))
    }
    /// The plant's input gain `g_n = df_n/du` at `(t, x, u)`.
    fn input_gain(&self, t: f64, x: &[f64], u: f64) -> f64;
}

impl<'a, P: Plant, R: Reference> Simulation<'a, P, R> {
    /// A simulation from `x(0) = x0` and the adaptive state `state0`.
    pub fn new(
        design: &'a Design,
        plant: &'a P,
        reference: &'a R,
        x0: &[f64],
        state0: ControllerState,
        options: SimulationOptions,
    ) -> Self {
        Simulation {
            design,
            plant,
            reference,
            x0: x0.to_vec(),
            state0,
            options,
            observer: None,
        }
    }

    /// The same simulation, watched by `observer` (which can stop it and sees its progress).
    pub fn observed(mut self, observer: &'a dyn Observer) -> Self {
        self.observer = Some(observer);
        self
    }

    fn check(&self) -> Result<(), SimulationError> {
        let n = self.design.order();
        if self.plant.order() != n {
            return Err(SimulationError::Order {
                plant: self.plant.order(),
                design: n,
            });
        }
        let o = &self.options;
        o.validate()?;
        if let Some(imp) = &o.implementation {
            imp.validate(n, o.t_end)
                .and_then(|()| imp.validate_quantization(self.design.k_c()))
                .map_err(SimulationError::Implementation)?;
        }
        let yd = self.reference.jets(0.0, n);
        self.design
            .check_initial(&self.x0, &yd[..n + 1], &self.state0)?;
        Ok(())
    }

    /// Runs the loop to `t_end` or to the first fault. `Err` only when the run cannot start.
    pub fn run(&self) -> Result<Trajectory, SimulationError> {
        self.check()?;
        let n = self.design.order();
        let state_form = ClosedLoop::new(self.design, self.plant, self.reference);
        let dim = state_form.dim();
        let mut y0 = vec![0.0; dim];
        y0[..n].copy_from_slice(&self.x0);
        y0[n..2 * n].copy_from_slice(self.state0.theta());
        if state_form.nussbaum() {
            y0[2 * n] = self.state0.zeta;
        }
        let mut sampled_stats = None;
        let (run, stats) = match (&self.options.implementation, self.options.coordinates) {
            (Some(imp), _) => {
                let (run, stats, st) = sampled::run(
                    self.design,
                    self.plant,
                    self.reference,
                    &self.x0,
                    &self.state0,
                    &self.options,
                    imp,
                    self.observer,
                );
                sampled_stats = Some(st);
                (run, stats)
            }
            (None, Coordinates::State) => self.run_form(&state_form, &y0)?,
            (None, Coordinates::Error) => {
                let ef = ErrorLoop::new(self.design, self.plant, self.reference);
                let w0 = ef
                    .from_state(0.0, &y0)
                    .map_err(|f| SimulationError::Design(DesignError::InitialEvaluation(f)))?;
                self.run_form(&ef, &w0)?
            }
        };
        let mut run = run;
        if run.samples.is_empty() {
            // A stop before the first row (the board could not compute its first sample, a
            // plant's rates failed at once): the initial point, admissible by the checks above,
            // is still the first row, and the extremes and margins start from it. On a board
            // nothing was commanded or applied there.
            let yd = self.reference.jets(0.0, n);
            if let Ok(ev) = self
                .design
                .evaluate(0.0, &self.x0, &yd[..n + 1], &self.state0)
            {
                let mut s = Sample::from_evaluation(0.0, yd[0], &self.x0, &ev);
                if self.options.implementation.is_some() {
                    s.u = 0.0;
                    s.u_cmd = f64::NAN;
                    s.xm = [f64::NAN; MAXN];
                }
                run.extremes.observe(&s, n, self.design.performance().t0());
                run.samples.push(s);
            }
        }
        let options = self.options.clone();
        Ok(Trajectory {
            n,
            nussbaum: state_form.nussbaum(),
            samples: run.samples,
            stop: run.stop,
            stats,
            extremes: run.extremes,
            u_error: run.u_error,
            sampled: sampled_stats,
            design: self.design.clone(),
            options,
        })
    }

    fn run_form<F: Form>(
        &self,
        form: &F,
        y0: &[f64],
    ) -> Result<(Drive, SolverStats), SimulationError> {
        let o = &self.options;
        let sys = Recording::new(form, self.observer);
        let t0 = self.design.performance().t0();
        match o.method {
            Method::Radau5 => {
                let atol = sys.tolerances(0.0, y0, o);
                let mut st = RadauStepper {
                    radau: Radau::new(y0, o.t_end, o.rtol, &atol, o.newton_tolerance, o.max_steps),
                    sys: &sys,
                    options: o,
                    jacobians_seen: 0,
                };
                let r = drive(&mut st, form, y0, o, t0, self.observer);
                Ok((r, st.stats()))
            }
            #[cfg(feature = "diffsol")]
            method => diffsol_adapter::run(method, o, &sys, y0, t0, self.observer),
            #[cfg(not(feature = "diffsol"))]
            method => Err(SimulationError::MethodUnavailable(method.name())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::plant::ExprPlant;

    #[test]
    fn input_gain_is_exact_and_sees_a_saturating_input() {
        let p = ExprPlant::new(&["x2".into(), "x1*x2 + 3*tanh(u)".into()], &[], &[]).unwrap();
        assert!((input_gain(&p, 0.0, &[0.3, 0.1], 0.0) - 3.0).abs() < 1e-15);
        let g = input_gain(&p, 0.0, &[0.3, 0.1], 0.5);
        assert!((g - 3.0 * (1.0 - 0.5f64.tanh().powi(2))).abs() < 1e-14);
        // Where tanh saturates the plant no longer responds to u.
        assert!(input_gain(&p, 0.0, &[0.3, 0.1], 1e3).abs() < LOST_AUTHORITY);
        assert!(input_gain(&p, 0.0, &[0.3, 0.1], 5.0).abs() > LOST_AUTHORITY);
    }
}
