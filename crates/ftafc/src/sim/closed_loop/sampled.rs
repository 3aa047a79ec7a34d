//! The sampled-data loop of docs/method.md §5b: the controller evaluated once per sample period at the
//! measured state, its adaptive laws advanced by forward Euler, its output held (and limited
//! by the actuator) until the next sample, and the plant alone integrated in between by
//! Dormand–Prince 5(4) at tight tolerances (the plant with `u` held is not stiff).
//!
//! What is checked where:
//! - the true state, at every accepted integration step: `|x_i| < k_ci` and `|z1| < mu(t)`; a
//!   breach is located by bisection (single steps from the start of the step);
//! - the virtual controls at the true state (with the board's `thetahat_k`), at every sample and
//!   output row: `|alpha_{i-1}| < k_ci`, with `|x_i| < k_ci` and `|z1| < mu` (the rows show them,
//!   with the board's command, measurement and adaptive state; the controller's last step at
//!   the true state, whose `u` no actuator applies, is not evaluated);
//! - the controller at the measured state, at every sample: when noise or quantization put it
//!   outside the admissible set, the board cannot compute `u` and the run stops with
//!   [`StopReason::MeasuredState`].

use super::Observer;
use super::{
    Drive, OutputGrid, Sample, SimulationOptions, SolverStats, StopReason, plant_rates_with,
};
use crate::controller::design::Design;
use crate::controller::{ControllerState, Evaluation, Fault};
use crate::model::plant::Plant;
use crate::model::reference::Reference;
use crate::scalar::MAX_ORDER;
use crate::sim::dopri::{Dopri, State, StepError};
use crate::sim::implementation::Implementation;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use std::cell::Cell;

const MAXN: usize = MAX_ORDER;

/// Relative tolerance of the plant integration between samples (at most; a tighter
/// `simulation.rtol` is used as given).
pub const PLANT_RTOL: f64 = 1e-10;
/// Absolute tolerance of the plant integration between samples (at most).
pub const PLANT_ATOL: f64 = 1e-12;

/// Counters of a sampled run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SampledStats {
    /// Controller evaluations on the board (samples taken).
    pub samples: usize,
    /// Samples whose command was clipped by `u_min` / `u_max`.
    pub saturated: usize,
    /// Samples whose command was clipped by the slew limit.
    pub rate_limited: usize,
}

impl SampledStats {
    /// Share of samples where the command was clipped by saturation.
    pub fn saturated_fraction(&self) -> f64 {
        if self.samples == 0 {
            0.0
        } else {
            self.saturated as f64 / self.samples as f64
        }
    }
    /// Share of samples where the command was clipped by the slew limit.
    pub fn rate_limited_fraction(&self) -> f64 {
        if self.samples == 0 {
            0.0
        } else {
            self.rate_limited as f64 / self.samples as f64
        }
    }
}

/// What the board holds over one sample period.
#[derive(Clone, Copy, Debug)]
struct Registers {
    theta: [f64; MAXN],
    zeta: f64,
    u_cmd: f64,
    applied: f64,
    xm: State,
    /// `N(zeta_k)` of the board's evaluation.
    nussbaum: f64,
}

/// Why the integration between samples stopped early.
#[derive(Clone, Debug)]
enum Halt {
    /// The plant's rates failed at a stage.
    Rhs(Fault),
    /// The state at the end of an accepted step is inadmissible.
    Breach {
        t0: f64,
        y0: State,
        t1: f64,
        fault: Fault,
    },
}

/// The rig around the board: the true plant state, its checks and the sensor.
struct Rig<'a, R: Reference> {
    design: &'a Design,
    reference: &'a R,
    n: usize,
    imp: &'a Implementation,
}

impl<R: Reference> Rig<'_, R> {
    fn yd(&self, t: f64) -> [f64; MAXN + 1] {
        self.reference.jets(t, self.n)
    }

    /// The constraints on the true state alone: `|x_i| < k_ci`, then `|z1| < mu(t)`.
    fn check_state(&self, t: f64, x: &State) -> Result<(f64, f64), Fault> {
        let k_c = self.design.k_c();
        for i in 0..self.n {
            if !x[i].is_finite() {
                return Err(Fault::NonFinite {
                    what: "plant state",
                });
            }
            if !(x[i].abs() < k_c[i]) {
                return Err(Fault::StateConstraint {
                    index: i + 1,
                    value: x[i],
                    bound: k_c[i],
                });
            }
        }
        let mut yd = [0.0];
        self.reference.derivatives(t, &mut yd);
        let z1 = x[0] - yd[0];
        let mu = self.design.performance().value_from(self.design.mu_base, t);
        if !(z1.abs() < mu) {
            return Err(Fault::FunnelExit { z1, mu });
        }
        Ok((z1, mu))
    }

    /// The output row at `(t, x)` from the controller `ev` there: `u` as applied, the board's
    /// command, measurement and adaptive state.
    fn row_from(
        &self,
        t: f64,
        yd0: f64,
        x: &[f64],
        ev: &Evaluation<f64>,
        reg: &Registers,
    ) -> Sample {
        let n = self.n;
        let mut s = Sample::from_evaluation(t, yd0, x, ev);
        s.u = reg.applied;
        s.u_cmd = reg.u_cmd;
        s.xm[..n].copy_from_slice(&reg.xm[..n]);
        s.theta[..n].copy_from_slice(&reg.theta[..n]);
        s.zeta = reg.zeta;
        s
    }

    /// [`Rig::check_state`] and the virtual controls `|alpha_{i-1}| < k_ci` at the true state
    /// with the board's `thetahat` (what locates a breach of them between two evaluations).
    fn check_controls(&self, t: f64, x: &State, theta: &[f64; MAXN]) -> Result<(), Fault> {
        self.check_state(t, x)?;
        let n = self.n;
        let yd = self.yd(t);
        self.design
            .virtual_controls(t, &x[..n], &yd[..n + 1], &theta[..n])
            .map(|_| ())
    }

    /// The row at `(t, x)` (a sample or an output row): the virtual controls at the true state
    /// with the board's `thetahat` (which checks `|alpha_{i-1}| < k_ci` there), the board's
    /// command, measurement and adaptive state, and `N(zeta)` of its evaluation.
    fn row_at(&self, t: f64, yd: &[f64], x: &State, reg: &Registers) -> Result<Sample, Fault> {
        let n = self.n;
        let (e, alpha) = self
            .design
            .virtual_controls(t, &x[..n], &yd[..n + 1], &reg.theta[..n])?;
        let mut s = Sample {
            t,
            x: [0.0; MAXN],
            yd: yd[0],
            mu: self.design.performance().value_from(self.design.mu_base, t),
            e,
            alpha,
            z: [0.0; MAXN],
            u: reg.applied,
            u_cmd: reg.u_cmd,
            xm: [0.0; MAXN],
            theta: [0.0; MAXN],
            zeta: reg.zeta,
            nussbaum: reg.nussbaum,
        };
        s.x[..n].copy_from_slice(&x[..n]);
        s.z[0] = x[0] - yd[0];
        for i in 1..n {
            s.z[i] = x[i] - alpha[i - 1];
        }
        s.xm[..n].copy_from_slice(&reg.xm[..n]);
        s.theta[..n].copy_from_slice(&reg.theta[..n]);
        Ok(s)
    }

    /// [`Rig::row_at`] with `y_d^(0..n)(t)` formed here.
    fn row(&self, t: f64, x: &State, reg: &Registers) -> Result<Sample, Fault> {
        self.row_at(t, &self.yd(t), x, reg)
    }

    /// The measured state `q(x + noise)`.
    fn measure(&self, x: &State, rng: &mut ChaCha8Rng) -> State {
        let mut xm = *x;
        if let Some(std) = &self.imp.noise_std {
            for i in 0..self.n {
                let w: f64 = StandardNormal.sample(rng);
                if std[i] > 0.0 {
                    xm[i] += std[i] * w;
                }
            }
        }
        if let Some(q) = &self.imp.quantization {
            for i in 0..self.n {
                if q[i] > 0.0 {
                    // `+ 0.0`: a small negative reading rounds to 0, not -0 (which a converter
                    // does not produce, and the rows would print).
                    xm[i] = q[i] * (xm[i] / q[i]).round() + 0.0;
                }
            }
        }
        xm
    }
}

/// Bisection for the first inadmissible time in `(t_ok, t_bad]`, by single Dormand–Prince
/// steps from the start `(t0, y0)` of the step that crossed.
#[allow(clippy::too_many_arguments)]
fn locate<F>(
    dopri: &mut Dopri,
    f: &mut F,
    t0: f64,
    y0: &State,
    mut t_bad: f64,
    mut fault: Fault,
    check: &dyn Fn(f64, &State) -> Result<(), Fault>,
) -> (f64, Fault, Option<(f64, State)>)
where
    F: FnMut(f64, &State, &mut State) -> Result<(), Fault>,
{
    let mut ok: Option<(f64, State)> = check(t0, y0).is_ok().then_some((t0, *y0));
    let mut t_ok = t0;
    for _ in 0..60 {
        if t_bad - t_ok <= 1e-12 * t_bad.abs().max(1.0) {
            break;
        }
        let tm = 0.5 * (t_ok + t_bad);
        let Ok((ym, _)) = dopri.step(f, t0, y0, tm - t0) else {
            t_bad = tm;
            continue;
        };
        match check(tm, &ym) {
            Ok(()) => {
                t_ok = tm;
                ok = Some((tm, ym));
            }
            Err(e) => {
                t_bad = tm;
                fault = e;
            }
        }
    }
    (t_bad, fault, ok)
}

/// A stop of the sampled loop: why, and the last admissible row it ends on.
struct Stop(StopReason, Option<Sample>);

/// What locating a breach checks: the true state alone ([`Rig::check_state`]), or also the
/// virtual controls with the board's `thetahat` ([`Rig::check_controls`]).
enum Checks {
    State,
    Controls([f64; MAXN]),
}

/// The plant's disturbance `d(t)` at the instant whose bits it holds.
type Disturbance = (Option<u64>, State);

/// The sampled loop's state: the rig, the plant's integrator, the true state, the rows so far
/// and the counters.
struct Loop<'a, P: Plant, R: Reference> {
    rig: Rig<'a, R>,
    plant: &'a P,
    /// The disturbance of the last instant the plant was evaluated at.
    disturbance: &'a Cell<Disturbance>,
    dopri: Dopri,
    d: Drive,
    stats: SampledStats,
    grid: OutputGrid,
    /// The true plant state.
    x: State,
    /// The command the actuator holds.
    u_held: f64,
    /// The next output row to write.
    next_row: usize,
    /// The last admissible row (a stop ends on it).
    last_ok: Option<Sample>,
    /// The start of the last interval integrated: its sample time, state and registers.
    last_interval: Option<(f64, State, Registers)>,
    /// Times closer than this are one instant.
    eps_t: f64,
    /// `T0`.
    t0: f64,
    max_steps: usize,
    /// Whether the measured state can differ from the true one (noise, quantization).
    inexact: bool,
}

impl<'a, P: Plant, R: Reference> Loop<'a, P, R> {
    /// The plant's rates with the command `u` held. The disturbance `d(t)` of the last instant
    /// is kept: the last two stages of a Dormand–Prince step share their time, and the next
    /// step of one period starts there.
    fn rates(
        &self,
        u: f64,
    ) -> impl FnMut(f64, &State, &mut State) -> Result<(), Fault> + use<'a, P, R> {
        let (plant, n): (&'a P, usize) = (self.plant, self.rig.n);
        let memo: &'a Cell<Disturbance> = self.disturbance;
        move |t: f64, x: &State, dx: &mut State| {
            let mut d = memo.get();
            if d.0 != Some(t.to_bits()) {
                plant.disturbance(t, &mut d.1[..n]);
                d.0 = Some(t.to_bits());
                memo.set(d);
            }
            plant_rates_with(plant, t, &x[..n], u, &d.1, &mut dx[..n])
        }
    }

    /// Whether output row `k` is due at `t` (within rounding).
    fn row_due(&self, t: f64) -> bool {
        self.next_row <= self.grid.last && self.grid.time(self.next_row) <= t + self.eps_t
    }

    /// Locates the first inadmissible time in `(ta, tb]` (by the checks `what` names),
    /// integrating from `(ta, ya)` with the command `u` held over that interval, and the stop
    /// there, ending on the last admissible row before it (as the registers `reg` show it),
    /// else on the last row so far.
    #[allow(clippy::too_many_arguments)]
    fn located(
        &mut self,
        (ta, ya): (f64, &State),
        tb: f64,
        fault: Fault,
        u: f64,
        reg: &Registers,
        what: Checks,
    ) -> Stop {
        let mut f = self.rates(u);
        let rig = &self.rig;
        let check = |tt: f64, yy: &State| match &what {
            Checks::State => rig.check_state(tt, yy).map(|_| ()),
            Checks::Controls(theta) => rig.check_controls(tt, yy, theta),
        };
        let (t, fault, ok) = locate(&mut self.dopri, &mut f, ta, ya, tb, fault, &check);
        let last = ok
            .and_then(|(tt, yy)| rig.row(tt, &yy, reg).ok())
            .or(self.last_ok);
        Stop(StopReason::from_fault(t, fault), last)
    }

    /// One sample at `tk`: the board measures, computes, limits and updates its adaptive state;
    /// the true state is checked there and the rows due show the new command. Returns the
    /// registers held until the next sample.
    fn sample(
        &mut self,
        tk: f64,
        board: &mut crate::board::Board<'_, R>,
        rng: &mut ChaCha8Rng,
    ) -> Result<Registers, Box<Stop>> {
        let (n, x) = (self.rig.n, self.x);
        let inexact = self.inexact;
        let xm = self.rig.measure(&x, rng);
        let yd = self.rig.yd(tk);
        let (theta, zeta) = (board.state().theta, board.state().zeta);
        let out = match board.step_with(tk, &xm[..n], &yd[..n + 1]) {
            Ok(out) => out,
            Err(fault)
                if inexact
                    && !matches!(
                        fault,
                        Fault::NonFinite {
                            what: "adaptive law"
                        }
                    )
                    && self.rig.check_state(tk, &x).is_ok() =>
            {
                return Err(Box::new(Stop(
                    StopReason::MeasuredState { t: tk, fault },
                    self.last_ok,
                )));
            }
            Err(fault @ Fault::VirtualControl { .. }) if self.last_interval.is_some() => {
                // The virtual controls are checked at the samples only: locate the breach in
                // the interval that ended here, at the true state, with the command that was
                // held over it.
                let (ta, ya, rega) = self.last_interval.expect("checked");
                let u = self.u_held;
                let what = Checks::Controls(rega.theta);
                return Err(Box::new(self.located((ta, &ya), tk, fault, u, &rega, what)));
            }
            Err(fault) => {
                return Err(Box::new(Stop(
                    StopReason::from_fault(tk, fault),
                    self.last_ok,
                )));
            }
        };
        let ev = out.evaluation;
        self.stats.samples += 1;
        self.stats.rate_limited += usize::from(out.rate_limited);
        self.stats.saturated += usize::from(out.saturated);
        self.u_held = out.u;
        let reg = Registers {
            theta,
            zeta,
            u_cmd: out.u_cmd,
            applied: out.u,
            xm,
            nussbaum: ev.nussbaum,
        };
        // The true state at the sample: its virtual controls (the board's evaluation where the
        // board measured it exactly).
        let here = if inexact {
            self.rig
                .row_at(tk, &yd, &x, &reg)
                .map_err(|fault| Box::new(Stop(StopReason::from_fault(tk, fault), self.last_ok)))?
        } else {
            self.rig.row_from(tk, yd[0], &x[..n], &ev, &reg)
        };
        self.d.extremes.observe(&here, n, self.t0);
        self.last_ok = Some(here);
        // Rows at this sample time (within rounding) show the new command.
        while self.row_due(tk) {
            let mut r = here;
            r.t = self.grid.time(self.next_row);
            self.d.samples.push(r);
            self.next_row += 1;
        }
        Ok(reg)
    }
}
impl<P: Plant, R: Reference> Loop<'_, P, R> {
    /// The plant alone from the sample at `tk` to `t_next` with the registers `reg` held,
    /// stopping at the output rows in between (and, with `final_rows`, writing the rows due at
    /// `t_next`, the end of a horizon that is not a sample time).
    fn interval(
        &mut self,
        tk: f64,
        t_next: f64,
        reg: &Registers,
        final_rows: bool,
    ) -> Result<(), Box<Stop>> {
        let n = self.rig.n;
        let u = self.u_held;
        let mut t = tk;
        loop {
            // Where this segment starts (a sample or an output row).
            let (t_seg, x_seg) = (t, self.x);
            let row_here = self.next_row <= self.grid.last
                && self.grid.time(self.next_row) < t_next - self.eps_t;
            let target = if row_here {
                self.grid.time(self.next_row)
            } else {
                t_next
            };
            let step_limit = self.max_steps.saturating_add(self.stats.samples);
            let mut f = self.rates(u);
            let (rig, extremes, t0) = (&self.rig, &mut self.d.extremes, self.t0);
            let mut on_step = |ta: f64, ya: &State, tb: f64, yb: &State| -> Result<(), Halt> {
                match rig.check_state(tb, yb) {
                    Ok((z1, mu)) => {
                        extremes.observe_point(tb, &yb[..n], z1, mu, t0);
                        Ok(())
                    }
                    Err(fault) => Err(Halt::Breach {
                        t0: ta,
                        y0: *ya,
                        t1: tb,
                        fault,
                    }),
                }
            };
            let mut fh = |t: f64, x: &State, dx: &mut State| f(t, x, dx).map_err(Halt::Rhs);
            let result = self
                .dopri
                .advance(&mut fh, t, &self.x, target, &mut on_step);
            match result {
                Ok(y) => self.x = y,
                Err(StepError::Rhs(Halt::Breach {
                    t0: ta,
                    y0,
                    t1,
                    fault,
                })) => {
                    return Err(Box::new(self.located(
                        (ta, &y0),
                        t1,
                        fault,
                        u,
                        reg,
                        Checks::State,
                    )));
                }
                Err(StepError::Rhs(Halt::Rhs(fault))) => {
                    return Err(Box::new(Stop(
                        StopReason::from_fault(t, fault),
                        self.last_ok,
                    )));
                }
                Err(StepError::Underflow { h }) => {
                    return Err(Box::new(Stop(
                        StopReason::StepSizeUnderflow { t, h, u: Some(u) },
                        self.last_ok,
                    )));
                }
            }
            if self.dopri.accepted > step_limit {
                let r = StopReason::StepLimit {
                    t: target,
                    steps: self.dopri.accepted,
                };
                return Err(Box::new(Stop(r, self.last_ok)));
            }
            t = target;
            if row_here || final_rows {
                while self.row_due(t) {
                    match self.rig.row(t, &self.x, reg) {
                        Ok(mut s) => {
                            self.d.extremes.observe(&s, n, self.t0);
                            s.t = self.grid.time(self.next_row);
                            self.last_ok = Some(s);
                            self.d.samples.push(s);
                        }
                        Err(fault @ Fault::VirtualControl { .. }) => {
                            // Located between the segment's start and this row.
                            let what = Checks::Controls(reg.theta);
                            return Err(Box::new(self.located(
                                (t_seg, &x_seg),
                                t,
                                fault,
                                u,
                                reg,
                                what,
                            )));
                        }
                        Err(fault) => {
                            return Err(Box::new(Stop(
                                StopReason::from_fault(t, fault),
                                self.last_ok,
                            )));
                        }
                    }
                    self.next_row += 1;
                }
            }
            if !row_here {
                return Ok(());
            }
        }
    }

    /// The run's outcome, stopped by `stop` or complete.
    fn end(self, stop: Option<Stop>) -> (Drive, SolverStats, SampledStats) {
        let solver = SolverStats {
            steps: self.dopri.accepted,
            rhs_evaluations: self.dopri.evaluations,
            error_test_failures: self.dopri.rejected,
            ..SolverStats::default()
        };
        let (n, t0) = (self.rig.n, self.t0);
        let d = match stop {
            Some(Stop(r, last)) => self.d.end(Some(r), last, n, t0),
            None => self.d.end(None, self.last_ok, n, t0),
        };
        (d, solver, self.stats)
    }
}

/// Runs the sampled loop. `y0 = [x(0), thetahat(0), (zeta(0))]`.
#[allow(clippy::too_many_arguments)]
pub(super) fn run<P: Plant, R: Reference>(
    design: &Design,
    plant: &P,
    reference: &R,
    x0: &[f64],
    state0: &ControllerState,
    o: &SimulationOptions,
    imp: &Implementation,
    observer: Option<&dyn Observer>,
) -> (Drive, SolverStats, SampledStats) {
    let n = design.order();
    let ts = imp.sample_time;
    let eps_t = 1e-9 * ts;
    let t_end = o.t_end;
    let k_last = (t_end / ts + 1e-9).floor() as u64;
    let sample_t = |k: u64| -> f64 {
        let t = k as f64 * ts;
        if (t - t_end).abs() <= eps_t { t_end } else { t }
    };
    let end_is_sample = (sample_t(k_last) - t_end).abs() <= eps_t;
    let grid = OutputGrid::new(o);
    let mut x: State = [0.0; MAXN];
    x[..n].copy_from_slice(x0);
    let disturbance = Cell::new((None, [0.0; MAXN]));
    let mut lp = Loop {
        disturbance: &disturbance,
        rig: Rig {
            design,
            reference,
            n,
            imp,
        },
        plant,
        dopri: Dopri::new(n, o.rtol.min(PLANT_RTOL), o.atol.min(PLANT_ATOL)),
        d: Drive::new(&grid),
        stats: SampledStats::default(),
        grid,
        x,
        u_held: 0.0,
        next_row: 0,
        last_ok: None,
        last_interval: None,
        eps_t,
        t0: design.performance().t0(),
        max_steps: o.max_steps,
        inexact: imp.measures_inexactly(),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(imp.noise_seed);
    let mut board = crate::board::Board::new(design, reference, imp, *state0);
    for k in 0..=k_last {
        let tk = sample_t(k);
        if k % 256 == 0
            && let Some(ob) = observer
            && {
                ob.progress(tk, o.t_end);
                ob.should_stop()
            }
        {
            let t = lp.last_ok.map_or(0.0, |s| s.t);
            let last = lp.last_ok;
            return lp.end(Some(Stop(StopReason::Interrupted { t }, last)));
        }
        let reg = match lp.sample(tk, &mut board, &mut rng) {
            Ok(reg) => reg,
            Err(stop) => return lp.end(Some(*stop)),
        };
        if k == k_last && end_is_sample {
            break;
        }
        let t_next = if k == k_last { t_end } else { sample_t(k + 1) };
        lp.last_interval = Some((tk, lp.x, reg));
        let final_rows = k == k_last && !end_is_sample;
        if let Err(stop) = lp.interval(tk, t_next, &reg, final_rows) {
            return lp.end(Some(*stop));
        }
    }
    lp.end(None)
}
