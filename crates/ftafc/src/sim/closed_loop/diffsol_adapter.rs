//! diffsol's BDF, TR-BDF2 and ESDIRK34 on the same loop, for comparison with the default
//! Radau IIA (`simulation.method`); only with the non-default `diffsol` cargo feature, since
//! nothing else needs the crates it brings.

use super::*;
use diffsol::{
    NalgebraLU, NalgebraMat, OdeBuilder, OdeEquationsImplicit, OdeSolverMethod,
    OdeSolverStopReason, Vector,
};

/// Runs the loop `sys` with one of diffsol's methods.
pub(super) fn run<F: Form>(
    method: Method,
    o: &SimulationOptions,
    sys: &Recording<'_, F>,
    y0: &[f64],
    t0: f64,
    observer: Option<&dyn Observer>,
) -> Result<(Drive, SolverStats), SimulationError> {
    let dim = y0.len();
    let y0c = y0.to_vec();
    let atol = sys.tolerances(0.0, y0, o);
    let mut problem = OdeBuilder::<NalgebraMat<f64>>::new()
        .rtol(o.rtol)
        .atol(atol)
        .rhs_implicit(
            |y: &[f64], _p: &[f64], t: f64, dy: &mut [f64]| {
                if System::rhs(sys, t, y, dy).is_err() {
                    dy.fill(f64::NAN);
                }
            },
            |y: &[f64], _p: &[f64], t: f64, v: &[f64], jv: &mut [f64]| {
                if sys.jvp(t, y, v, jv).is_err() {
                    jv.fill(f64::NAN);
                }
            },
        )
        .init(
            move |_p: &[f64], _t: f64, y: &mut [f64]| y.copy_from_slice(&y0c),
            dim,
        )
        .build()
        .map_err(|e| SimulationError::Diffsol(e.to_string()))?;
    problem.ode_options.max_number_timesteps = o.max_steps;
    problem.ode_options.nonlinear_solver_tolerance = o.newton_tolerance;
    let setup = |e: diffsol::DiffsolError| SimulationError::Diffsol(e.to_string());
    macro_rules! go {
        ($solver:expr) => {{
            let mut st = DiffsolStepper {
                solver: $solver.map_err(setup)?,
                sys,
                max_steps: o.max_steps,
                started: false,
                t_end: o.t_end,
                _eqn: std::marker::PhantomData,
            };
            let r = drive(&mut st, sys.form, y0, o, t0, observer);
            Ok((r, st.stats()))
        }};
    }
    match method {
        Method::Bdf => go!(problem.bdf::<NalgebraLU<f64>>()),
        Method::TrBdf2 => go!(problem.tr_bdf2::<NalgebraLU<f64>>()),
        Method::Esdirk34 => go!(problem.esdirk34::<NalgebraLU<f64>>()),
        Method::Radau5 => unreachable!("handled by run_form"),
    }
}

struct DiffsolStepper<'s, 'f, 'e, Eqn, S, F: Form> {
    solver: S,
    sys: &'s Recording<'f, F>,
    max_steps: usize,
    started: bool,
    t_end: f64,
    _eqn: std::marker::PhantomData<&'e Eqn>,
}

impl<'e, Eqn, S, F: Form> DiffsolStepper<'_, '_, 'e, Eqn, S, F>
where
    Eqn: OdeEquationsImplicit<T = f64, V = diffsol::NalgebraVec<f64>> + 'e,
    S: OdeSolverMethod<'e, Eqn>,
{
    fn stats(&self) -> SolverStats {
        let s = self.solver.get_statistics();
        let dim = self.sys.form.dim();
        SolverStats {
            steps: s.number_of_steps,
            rhs_evaluations: self.sys.rhs.get(),
            jvp_evaluations: self.sys.jvp.get(),
            jacobian_evaluations: self.sys.jvp.get() / dim,
            linear_solver_setups: s.number_of_linear_solver_setups,
            error_test_failures: s.number_of_error_test_failures,
            newton_failures: s.number_of_nonlinear_solver_fails,
            newton_iterations: 0,
        }
    }
}

impl<'e, Eqn, S, F: Form> Integrator for DiffsolStepper<'_, '_, 'e, Eqn, S, F>
where
    Eqn: OdeEquationsImplicit<T = f64, V = diffsol::NalgebraVec<f64>> + 'e,
    S: OdeSolverMethod<'e, Eqn>,
{
    fn advance(&mut self) -> Result<bool, StopReason> {
        let t_prev = self.solver.state().t;
        if !self.started {
            self.started = true;
            self.solver
                .set_stop_time(self.t_end)
                .map_err(|e| StopReason::SolverFailure {
                    t: 0.0,
                    message: e.to_string(),
                })?;
        }
        match self.solver.step() {
            Ok(OdeSolverStopReason::TstopReached) => Ok(true),
            Ok(_) => Ok(false),
            Err(e) => {
                let steps = self.solver.get_statistics().number_of_steps;
                Err(if self.sys.interrupted.get() {
                    StopReason::Interrupted { t: t_prev }
                } else if steps >= self.max_steps {
                    StopReason::StepLimit { t: t_prev, steps }
                } else {
                    let y = self.state();
                    match underflow(self.sys, self.sys.form, t_prev, 0.0, &y) {
                        StopReason::StepSizeUnderflow { .. } => StopReason::SolverFailure {
                            t: t_prev,
                            message: e.to_string(),
                        },
                        r => r,
                    }
                })
            }
        }
    }
    fn time(&self) -> f64 {
        self.solver.state().t
    }
    fn state(&self) -> Vec<f64> {
        self.solver.state().y.clone_as_vec()
    }
    fn dense(&self, t: f64) -> Option<Vec<f64>> {
        self.solver.interpolate(t).ok().map(|v| v.clone_as_vec())
    }
    fn clear_fault(&self) {
        self.sys.last_fault.borrow_mut().take();
    }
}
