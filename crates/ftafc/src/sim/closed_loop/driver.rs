//! The driver of a continuous run: the closed loop as the integrator's [`System`] (recording the
//! extremes and faults of every accepted step), the Radau stepper, the location of a fault
//! by bisection on the dense output, and the loop over the output grid ([`drive`]).

use super::*;

/// The loop as an ODE system for the integrators: counts evaluations, records why an
/// evaluation failed, keeps `u` and `du/dy` of the last Jacobian, and sees the interrupt.
pub(super) struct Recording<'f, F: Form> {
    pub(super) form: &'f F,
    pub(super) last_fault: RefCell<Option<FaultAt>>,
    pub(super) rhs: Cell<usize>,
    pub(super) jvp: Cell<usize>,
    pub(super) jacobians: Cell<usize>,
    /// `u` and `du/dy` at the last Jacobian.
    pub(super) du: RefCell<(f64, Vec<f64>)>,
    /// The rounding floor of each scaled component at the last Jacobian (0 for the others;
    /// [`ROUNDING_FLOOR`]).
    pub(super) floor: RefCell<Vec<f64>>,
    pub(super) observer: Option<&'f dyn Observer>,
    pub(super) interrupted: Cell<bool>,
}

impl<'f, F: Form> Recording<'f, F> {
    pub(super) fn new(form: &'f F, observer: Option<&'f dyn Observer>) -> Self {
        Recording {
            form,
            last_fault: RefCell::new(None),
            rhs: Cell::new(0),
            jvp: Cell::new(0),
            jacobians: Cell::new(0),
            du: RefCell::new((0.0, vec![0.0; form.dim()])),
            floor: RefCell::new(vec![0.0; form.dim()]),
            observer,
            interrupted: Cell::new(false),
        }
    }

    pub(super) fn record(&self, t: f64, f: Fault) {
        *self.last_fault.borrow_mut() = Some(FaultAt { t, fault: f });
    }

    pub(super) fn stopping(&self) -> bool {
        if self.observer.is_some_and(|o| o.should_stop()) {
            self.interrupted.set(true);
        }
        self.interrupted.get()
    }

    #[cfg(feature = "diffsol")]
    pub(super) fn jvp(&self, t: f64, y: &[f64], v: &[f64], jv: &mut [f64]) -> Result<(), Failure> {
        if self.stopping() {
            return Err(Failure::Stop);
        }
        self.jvp.set(self.jvp.get() + 1);
        self.form.jvp(t, y, v, jv).map_err(|f| {
            self.record(t, f);
            Failure::Undefined
        })
    }

    /// Keeps what the tolerances need of a Jacobian `jac` at `y`: `u`, `du/dy` and the rounding
    /// floor `eps sum_j |J_kj| |y_j| / |J_kk|` of each scaled component.
    pub(super) fn keep(&self, y: &[f64], u: f64, du: Vec<f64>, jac: &[f64]) {
        *self.du.borrow_mut() = (u, du);
        let mut floor = self.floor.borrow_mut();
        for (k, f) in floor.iter_mut().enumerate() {
            if self.form.scaled(k) {
                *f = rounding_floor(jac, y, k);
            }
        }
    }

    /// The absolute tolerances at `(t, y)`: `atol`, and for the scaled components
    /// `min(atol, U_TOLERANCE (atol + rtol |u|) / |du/dy_k|)`, but not below
    /// [`ROUNDING_FLOOR`] times their rounding floor, from the last Jacobian (computing `u`
    /// `du/dy` and the floor if no Jacobian was formed yet).
    pub(super) fn tolerances(&self, t: f64, y: &[f64], o: &SimulationOptions) -> Vec<f64> {
        let m = y.len();
        if self.jacobians.get() == 0 {
            let mut jac = vec![0.0; m * m];
            let mut du = vec![0.0; m];
            if let Ok(u) = self.form.jacobian_u(t, y, &mut jac, &mut du) {
                self.keep(y, u, du, &jac);
            }
        }
        let (u, du) = &*self.du.borrow();
        let floor = self.floor.borrow();
        (0..m)
            .map(|k| {
                let g = du[k].abs();
                if self.form.scaled(k) && crate::value::is_positive(g) {
                    o.atol
                        .min(U_TOLERANCE * (o.atol + o.rtol * u.abs()) / g)
                        .max(floor[k])
                        .max(f64::MIN_POSITIVE)
                } else {
                    o.atol
                }
            })
            .collect()
    }
}

impl<F: Form> System for Recording<'_, F> {
    fn guess(&self, t: f64, y0: &[f64], f0: &[f64], dt: f64, out: &mut [f64]) -> bool {
        self.form.guess(t, y0, f0, dt, out)
    }
    fn rhs(&self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), Failure> {
        if self.stopping() {
            return Err(Failure::Stop);
        }
        self.rhs.set(self.rhs.get() + 1);
        self.form.rhs(t, y, dy).map_err(|f| {
            self.record(t, f);
            Failure::Undefined
        })
    }
    fn jacobian(&self, t: f64, y: &[f64], jac: &mut [f64]) -> Result<(), Failure> {
        if self.stopping() {
            return Err(Failure::Stop);
        }
        self.jacobians.set(self.jacobians.get() + 1);
        let mut du = vec![0.0; y.len()];
        match self.form.jacobian_u(t, y, jac, &mut du) {
            // A derivative that is not finite (e.g. `0*sqrt(x - c)` at `x = c`) is a fault of
            // the model at this point, not something a smaller step cures.
            Ok(_) if jac.iter().any(|v| !v.is_finite()) => {
                self.record(
                    t,
                    Fault::NonFinite {
                        what: "closed-loop Jacobian",
                    },
                );
                Err(Failure::Undefined)
            }
            Ok(u) => {
                self.keep(y, u, du, jac);
                Ok(())
            }
            Err(f) => {
                self.record(t, f);
                Err(Failure::Undefined)
            }
        }
    }
}

/// What `drive` needs of an integrator: accepted steps, the state, dense output.
pub(super) trait Integrator {
    /// One accepted step; `Ok(true)` when `t_end` is reached.
    fn advance(&mut self) -> Result<bool, StopReason>;
    fn time(&self) -> f64;
    fn state(&self) -> Vec<f64>;
    /// The state at `t` within the last step.
    fn dense(&self, t: f64) -> Option<Vec<f64>>;
    fn clear_fault(&self);
    /// Asks the integrator to land a step on `t` (a breakpoint) if it can.
    fn set_stop(&mut self, _t: f64) {}
    /// The estimated error of `u` over the last step, if the integrator provides one.
    fn u_error(&self) -> Option<f64> {
        None
    }
    /// Called after every accepted step (tolerance updates).
    fn accepted(&mut self) {}
    /// Whether the next step can start from `F` at the current point given by the driver
    /// ([`Integrator::start_rate`]).
    fn takes_rate(&self) -> bool {
        false
    }
    /// `F` at the current point, for the next step.
    fn start_rate(&mut self, _f0: &[f64]) {}
}

pub(super) struct RadauStepper<'s, 'f, 'o, F: Form> {
    pub(super) radau: Radau,
    pub(super) sys: &'s Recording<'f, F>,
    pub(super) options: &'o SimulationOptions,
    pub(super) jacobians_seen: usize,
}

impl<F: Form> RadauStepper<'_, '_, '_, F> {
    pub(super) fn stats(&self) -> SolverStats {
        let s = self.radau.stats;
        SolverStats {
            steps: s.steps,
            rhs_evaluations: self.sys.rhs.get(),
            jvp_evaluations: self.sys.jvp.get(),
            jacobian_evaluations: s.jacobians,
            linear_solver_setups: s.lu,
            error_test_failures: s.rejected,
            newton_failures: s.newton_failures,
            newton_iterations: s.newton_iterations,
        }
    }
}

impl<F: Form> Integrator for RadauStepper<'_, '_, '_, F> {
    fn advance(&mut self) -> Result<bool, StopReason> {
        let t_prev = self.radau.t;
        self.radau.step(self.sys).map_err(|e| match e {
            RadauError::StepLimit => StopReason::StepLimit {
                t: t_prev,
                steps: self.radau.stats.steps,
            },
            RadauError::Stopped => StopReason::Interrupted { t: t_prev },
            RadauError::StepSizeUnderflow { t, h } => {
                underflow(self.sys, self.sys.form, t, h, &self.radau.y)
            }
        })
    }
    fn time(&self) -> f64 {
        self.radau.t
    }
    fn state(&self) -> Vec<f64> {
        self.radau.y.clone()
    }
    fn dense(&self, t: f64) -> Option<Vec<f64>> {
        self.radau.interpolate(t)
    }
    fn clear_fault(&self) {
        self.sys.last_fault.borrow_mut().take();
    }
    fn set_stop(&mut self, t: f64) {
        self.radau.t_stop = t;
    }
    fn u_error(&self) -> Option<f64> {
        let du = &self.sys.du.borrow().1;
        let e: f64 = du
            .iter()
            .zip(&self.radau.last_error)
            .map(|(g, e)| g * e)
            .sum();
        Some(e.abs())
    }
    fn takes_rate(&self) -> bool {
        true
    }
    fn start_rate(&mut self, f0: &[f64]) {
        self.radau.start_rate(f0);
    }
    fn accepted(&mut self) {
        let j = self.sys.jacobians.get();
        if j != self.jacobians_seen {
            self.jacobians_seen = j;
            self.radau.atol = self
                .sys
                .tolerances(self.radau.t, &self.radau.y, self.options);
        }
    }
}

/// The stop reason when the step size underflowed at the accepted point `(t, y)`: the fault
/// the trial steps kept running into if the accepted point is at that boundary (within a
/// relative 1e-6), or, for a value that stops being finite, if the trials failed within 1e-10 s
/// of it; otherwise a step size underflow.
pub(super) fn underflow<F: Form>(
    sys: &Recording<'_, F>,
    form: &F,
    t: f64,
    h: f64,
    y: &[f64],
) -> StopReason {
    let fault = sys.last_fault.borrow_mut().take();
    let here = form.sample(t, y).ok();
    if let (Some(FaultAt { t: tf, fault: f }), Some(s)) = (fault, &here) {
        let near = |v: f64, bound: f64| bound - v.abs() <= 1e-6 * bound;
        let at_boundary = match &f {
            Fault::StateConstraint { index, bound, .. } => near(s.x[index - 1], *bound),
            Fault::VirtualControl { index, bound, .. } => near(s.alpha[index - 1], *bound),
            Fault::FunnelExit { .. } => near(s.z[0], s.mu),
            Fault::NonFinite { .. } => (tf - t).abs() <= 1e-10 * t.abs().max(1.0),
            _ => false,
        };
        if at_boundary {
            return StopReason::from_fault(tf.max(t), f);
        }
    }
    // Steps collapse where the plant stops responding to u (e.g. a saturating tanh(u)):
    // say so rather than blame the integrator.
    if let Some(s) = &here {
        let n = form.order();
        let g = form.input_gain(t, &s.x[..n], s.u);
        if g.abs() < LOST_AUTHORITY {
            return StopReason::ControlAuthorityLost { t, gain: g, u: s.u };
        }
    }
    StopReason::StepSizeUnderflow {
        t,
        h,
        u: here.map(|s| s.u),
    }
}

/// Locates the first time in `(t_ok, t_bad]` where the loop faults, by bisection on the
/// integrator's dense output (valid over the last step). Returns the stop and the last
/// admissible sample found.
pub(super) fn locate<F: Form>(
    integ: &dyn Integrator,
    form: &F,
    mut ok: Sample,
    mut t_bad: f64,
    mut fault: Fault,
) -> (StopReason, Sample) {
    for _ in 0..60 {
        if t_bad - ok.t <= 1e-12 * t_bad.abs().max(1.0) {
            break;
        }
        let tm = 0.5 * (ok.t + t_bad);
        let Some(y) = integ.dense(tm) else { break };
        match form.sample(tm, &y) {
            Ok(s) => ok = s,
            Err(f) => {
                t_bad = tm;
                fault = f;
            }
        }
    }
    (StopReason::from_fault(t_bad, fault), ok)
}

/// What `drive` produced.
pub(super) struct Drive {
    pub(super) samples: Vec<Sample>,
    pub(super) stop: Option<StopReason>,
    pub(super) extremes: Extremes,
    pub(super) u_error: Option<UErrorEstimate>,
}

impl Drive {
    pub(super) fn new(g: &OutputGrid) -> Drive {
        Drive {
            // Rows are added as they come; never reserve the whole grid up front.
            samples: Vec::with_capacity((g.last + 1).min(1 << 14)),
            stop: None,
            extremes: Extremes::new(),
            u_error: None,
        }
    }

    /// Ends a run: `last` (the last admissible point) becomes the last row if it is later than
    /// the rows so far, and a stop's breaching value enters the extremes.
    pub(super) fn end(
        mut self,
        stop: Option<StopReason>,
        last: Option<Sample>,
        n: usize,
        t0: f64,
    ) -> Drive {
        if let Some(s) = last
            && self.samples.last().is_none_or(|p| s.t > p.t)
        {
            self.extremes.observe(&s, n, t0);
            self.samples.push(s);
        }
        if let Some(r) = &stop {
            self.extremes.observe_stop(r);
        }
        self.stop = stop;
        self
    }
}

/// The uniform output grid `k * output_step`, `k = 0..=last`, whose last row is `t_end`.
#[derive(Clone, Copy, Debug)]
pub(super) struct OutputGrid {
    pub(super) step: f64,
    pub(super) t_end: f64,
    pub(super) len: usize,
    /// Index of the last row.
    pub(super) last: usize,
}

impl OutputGrid {
    pub(super) fn new(o: &SimulationOptions) -> OutputGrid {
        let len = (o.t_end / o.output_step + 1e-9).floor() as usize;
        let mut g = OutputGrid {
            step: o.output_step,
            t_end: o.t_end,
            len,
            last: len,
        };
        if g.time(len) < o.t_end * (1.0 - 1e-12) {
            g.last = len + 1;
        }
        g
    }

    /// Time of row `k`.
    pub(super) fn time(&self, k: usize) -> f64 {
        if k > self.len {
            self.t_end
        } else {
            (k as f64 * self.step).min(self.t_end)
        }
    }
}

/// Steps the integrator to `t_end`, sampling the uniform output grid from its dense output,
/// checking the admissible set at every accepted step and output time, and keeping the
/// extremes of every point computed.
pub(super) fn drive<F: Form>(
    integ: &mut dyn Integrator,
    form: &F,
    y0: &[f64],
    o: &SimulationOptions,
    t0: f64,
    observer: Option<&dyn Observer>,
) -> Drive {
    let n = form.order();
    let g = OutputGrid::new(o);
    let (grid, last_k) = (|k: usize| g.time(k), g.last);
    let mut d = Drive::new(&g);
    let mut u_err_max: Option<f64> = None;
    let mut u_err_after: Option<f64> = None;
    let finish = |d: Drive,
                  stop: Option<StopReason>,
                  last: Option<Sample>,
                  ue: (Option<f64>, Option<f64>)| {
        let mut d = d.end(stop, last, n, t0);
        d.u_error = ue.0.map(|max| UErrorEstimate {
            max,
            max_after_t0: ue.1,
            range_after_t0: d.extremes.u_after_t0.map(|(a, b)| b - a),
        });
        d
    };
    let mut last_ok = match form.sample(0.0, y0) {
        Ok(s) => s,
        Err(f) => {
            let r = StopReason::from_fault(0.0, f);
            return finish(d, Some(r), None, (None, None));
        }
    };
    d.extremes.observe(&last_ok, n, t0);
    d.samples.push(last_ok);
    let mut next_k = 1;
    let mut f0 = vec![0.0; form.dim()];
    let mut breakpoint = if t0 > 0.0 && t0 < o.t_end {
        t0
    } else {
        o.t_end
    };
    loop {
        if observer.is_some_and(|ob| ob.should_stop()) {
            let r = StopReason::Interrupted { t: last_ok.t };
            return finish(d, Some(r), Some(last_ok), (u_err_max, u_err_after));
        }
        if integ.time() >= breakpoint {
            breakpoint = o.t_end;
        }
        integ.set_stop(breakpoint);
        let reached_end = match integ.advance() {
            Ok(done) => done,
            // The last accepted point, sampled after its step, is the stop row.
            Err(reason) => return finish(d, Some(reason), Some(last_ok), (u_err_max, u_err_after)),
        };
        let t_new = integ.time();
        if let Some(ob) = observer {
            ob.progress(t_new, o.t_end);
        }
        let y_new = integ.state();
        while next_k <= last_k && grid(next_k) <= t_new {
            let tg = grid(next_k);
            let y = if tg == t_new {
                Some(y_new.clone())
            } else {
                integ.dense(tg)
            };
            let Some(y) = y else {
                let r = StopReason::SolverFailure {
                    t: tg,
                    message: "no dense output".into(),
                };
                return finish(d, Some(r), Some(last_ok), (u_err_max, u_err_after));
            };
            match form.sample(tg, &y) {
                Ok(s) => {
                    d.extremes.observe(&s, n, t0);
                    d.samples.push(s);
                    last_ok = s;
                }
                Err(f) => {
                    let (r, ok) = locate(integ, form, last_ok, tg, f);
                    return finish(d, Some(r), Some(ok), (u_err_max, u_err_after));
                }
            }
            next_k += 1;
        }
        // The accepted point, and F there for the next step from the same evaluation.
        let sampled = if integ.takes_rate() {
            form.sample_rate(t_new, &y_new, &mut f0).map(|(s, ok)| {
                if ok {
                    integ.start_rate(&f0);
                }
                s
            })
        } else {
            form.sample(t_new, &y_new)
        };
        match sampled {
            Ok(s) => {
                d.extremes.observe(&s, n, t0);
                last_ok = s;
            }
            Err(f) => {
                let (r, ok) = locate(integ, form, last_ok, t_new, f);
                return finish(d, Some(r), Some(ok), (u_err_max, u_err_after));
            }
        }
        if let Some(e) = integ.u_error() {
            u_err_max = Some(u_err_max.map_or(e, |m| m.max(e)));
            if t_new > t0 {
                u_err_after = Some(u_err_after.map_or(e, |m| m.max(e)));
            }
        }
        integ.clear_fault();
        integ.accepted();
        if reached_end {
            return finish(d, None, Some(last_ok), (u_err_max, u_err_after));
        }
    }
}
