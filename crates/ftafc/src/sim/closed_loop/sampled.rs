//! The sampled-data loop of docs/method.md §5b: the controller evaluated once per sample period at the
//! measured state, its adaptive laws advanced by forward Euler, its output held (and limited
//! by the actuator) until the next sample, and the plant alone integrated in between by
//! Dormand–Prince 5(4) at tight tolerances (the plant with `u` held is not stiff).
//!
//! What is checked where:
//! - the true state, at every accepted integration step: `|x_i| < k_ci` and `|z1| < mu(t)`; a
//!   breach is located by bisection (single steps from the start of the step);
//! - the whole controller at the true state (with the board's `thetahat_k`, `zeta_k`), at every
//!   sample and output row: that also checks `|alpha_{i-1}| < k_ci`;
//! - the controller at the measured state, at every sample: when noise or quantization put it
//!   outside the admissible set, the board cannot compute `u` and the run stops with
//!   [`StopReason::MeasuredState`].

use super::Observer;
use super::{Drive, OutputGrid, Sample, SimulationOptions, SolverStats, StopReason, plant_rates};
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
    /// `mu0^lambda` of the design's performance function, computed once.
    mu_base: f64,
}

impl<R: Reference> Rig<'_, R> {
    fn yd(&self, t: f64) -> [f64; MAXN + 1] {
        let mut yd = [0.0; MAXN + 1];
        self.reference.derivatives(t, &mut yd[..self.n + 1]);
        yd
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
        let mu = self.design.performance().value_from(self.mu_base, t);
        if !(z1.abs() < mu) {
            return Err(Fault::FunnelExit { z1, mu });
        }
        Ok((z1, mu))
    }

    /// The controller at `(t, x)` with the adaptive state `(theta, zeta)`; `yd = y_d^(0..n)(t)`.
    fn evaluate(
        &self,
        t: f64,
        yd: &[f64],
        x: &[f64],
        theta: &[f64],
        zeta: f64,
    ) -> Result<Evaluation<f64>, Fault> {
        self.design.evaluate(
            t,
            x,
            &yd[..self.n + 1],
            &ControllerState::from_raw(theta, zeta),
        )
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

    /// The output row at `(t, x)`: the controller at the true state with the board's adaptive
    /// state (which also checks `|alpha_{i-1}| < k_ci` there).
    fn row_at(&self, t: f64, yd: &[f64], x: &State, reg: &Registers) -> Result<Sample, Fault> {
        let n = self.n;
        let ev = self.evaluate(t, yd, &x[..n], &reg.theta[..n], reg.zeta)?;
        Ok(self.row_from(t, yd[0], &x[..n], &ev, reg))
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

    /// The sample at `(t, x)` between output rows: the virtual controls at the true state
    /// (which checks `|alpha_{i-1}| < k_ci` there, as [`Rig::row_at`] does) without the
    /// derivatives of the last step; `nussbaum` is `N(zeta)` of the board's evaluation.
    fn light_row(
        &self,
        t: f64,
        yd: &[f64],
        x: &State,
        reg: &Registers,
        nussbaum: f64,
    ) -> Result<Sample, Fault> {
        let n = self.n;
        let (e, alpha) = self
            .design
            .virtual_controls(t, &x[..n], &yd[..n + 1], &reg.theta[..n])?;
        let mut s = Sample {
            t,
            x: [0.0; MAXN],
            yd: yd[0],
            mu: self.design.performance().value_from(self.mu_base, t),
            e,
            alpha,
            z: [0.0; MAXN],
            u: reg.applied,
            u_cmd: reg.u_cmd,
            xm: [0.0; MAXN],
            theta: [0.0; MAXN],
            zeta: reg.zeta,
            nussbaum,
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
                    xm[i] = q[i] * (xm[i] / q[i]).round();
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
    let t0 = design.performance().t0();
    let b = Rig {
        design,
        reference,
        n,
        imp,
        mu_base: design.performance().base(),
    };
    let ts = imp.sample_time;
    let eps_t = 1e-9 * ts;
    let t_end = o.t_end;
    let k_last = (t_end / ts + 1e-9).floor() as u64;
    let sample_t = |k: u64| -> f64 {
        let t = k as f64 * ts;
        if (t - t_end).abs() <= eps_t { t_end } else { t }
    };
    let end_is_sample = (sample_t(k_last) - t_end).abs() <= eps_t;
    let g = OutputGrid::new(o);
    let (grid, last_row) = (|k: usize| g.time(k), g.last);
    let mut d = Drive::new(&g);
    let mut stats = SampledStats::default();
    let mut dopri = Dopri::new(n, o.rtol.min(PLANT_RTOL), o.atol.min(PLANT_ATOL));
    let u_held = Cell::new(0.0);
    let mut f = |t: f64, x: &State, dx: &mut State| -> Result<(), Fault> {
        plant_rates(plant, t, &x[..n], u_held.get(), &mut dx[..n])
    };
    let mut rng = ChaCha8Rng::seed_from_u64(imp.noise_seed);
    let inexact = imp.measures_inexactly();

    let mut x: State = [0.0; MAXN];
    x[..n].copy_from_slice(x0);
    let mut board = crate::board::Board::new(design, reference, imp, *state0);
    let mut last_ok: Option<Sample> = None;
    // The start of the last interval integrated: its sample time, state and registers.
    let mut last_interval: Option<(f64, State, Registers)> = None;
    let mut next_row = 0usize;

    let solver_stats = |dopri: &Dopri| SolverStats {
        steps: dopri.accepted,
        rhs_evaluations: dopri.evaluations,
        error_test_failures: dopri.rejected,
        ..SolverStats::default()
    };
    macro_rules! halt {
        ($r:expr, $last:expr) => {{
            let r = $r;
            let d = d.end(Some(r), $last, n, t0);
            return (d, solver_stats(&dopri), stats);
        }};
    }

    for k in 0..=k_last {
        let tk = sample_t(k);
        if k % 256 == 0
            && let Some(ob) = observer
            && {
                ob.progress(tk, o.t_end);
                ob.should_stop()
            }
        {
            halt!(
                StopReason::Interrupted {
                    t: last_ok.map_or(0.0, |s| s.t)
                },
                last_ok
            );
        }
        // The board: measure, compute, limit, update its adaptive state.
        let xm = b.measure(&x, &mut rng);
        let yd = b.yd(tk);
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
                    && b.check_state(tk, &x).is_ok() =>
            {
                halt!(StopReason::MeasuredState { t: tk, fault }, last_ok)
            }
            Err(fault @ Fault::VirtualControl { .. }) if last_interval.is_some() => {
                // The virtual controls are checked at the samples only: locate the breach in
                // the interval that ended here, at the true state, with the command that was
                // held over it.
                let (ta, ya, rega) = last_interval.expect("checked");
                let check = |tt: f64, yy: &State| b.check_controls(tt, yy, &rega.theta);
                let (tb, fault, ok) = locate(&mut dopri, &mut f, ta, &ya, tk, fault, &check);
                let last = ok
                    .and_then(|(tt, yy)| b.row(tt, &yy, &rega).ok())
                    .or(last_ok);
                halt!(StopReason::from_fault(tb, fault), last)
            }
            Err(fault) => halt!(StopReason::from_fault(tk, fault), last_ok),
        };
        let ev = out.evaluation;
        stats.samples += 1;
        stats.rate_limited += usize::from(out.rate_limited);
        stats.saturated += usize::from(out.saturated);
        let applied = out.u;
        u_held.set(applied);
        let reg = Registers {
            theta,
            zeta,
            u_cmd: out.u_cmd,
            applied,
            xm,
        };
        // The true state at the sample: with the whole controller where an output row shows
        // it, else its virtual controls only (the same checks, without the last step's
        // derivatives).
        let here = if inexact {
            let at_row = next_row <= last_row && grid(next_row) <= tk + eps_t;
            let r = if at_row {
                b.row_at(tk, &yd, &x, &reg)
            } else {
                b.light_row(tk, &yd, &x, &reg, ev.nussbaum)
            };
            match r {
                Ok(s) => s,
                Err(fault) => halt!(StopReason::from_fault(tk, fault), last_ok),
            }
        } else {
            b.row_from(tk, yd[0], &x[..n], &ev, &reg)
        };
        d.extremes.observe(&here, n, t0);
        last_ok = Some(here);
        // Rows at this sample time (within rounding) show the new command.
        while next_row <= last_row && grid(next_row) <= tk + eps_t {
            let mut r = here;
            r.t = grid(next_row);
            d.samples.push(r);
            next_row += 1;
        }
        if k == k_last && end_is_sample {
            break;
        }
        let t_next = if k == k_last { t_end } else { sample_t(k + 1) };
        last_interval = Some((tk, x, reg));
        // The plant alone until the next sample, stopping at the output rows in between.
        let mut t = tk;
        loop {
            // Where this segment starts (a sample or an output row).
            let (t_seg, x_seg) = (t, x);
            let row_here = next_row <= last_row && grid(next_row) < t_next - eps_t;
            let target = if row_here { grid(next_row) } else { t_next };
            let step_limit = o.max_steps.saturating_add(stats.samples);
            let mut on_step = |ta: f64, ya: &State, tb: f64, yb: &State| -> Result<(), Halt> {
                match b.check_state(tb, yb) {
                    Ok((z1, mu)) => {
                        d.extremes.observe_point(tb, &yb[..n], z1, mu, t0);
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
            let result = dopri.advance(&mut fh, t, &x, target, &mut on_step);
            match result {
                Ok(y) => x = y,
                Err(StepError::Rhs(Halt::Breach {
                    t0: ta,
                    y0,
                    t1,
                    fault,
                })) => {
                    let check = |tt: f64, yy: &State| b.check_state(tt, yy).map(|_| ());
                    let (tb, fault, ok) = locate(&mut dopri, &mut f, ta, &y0, t1, fault, &check);
                    let last = ok
                        .and_then(|(tt, yy)| b.row(tt, &yy, &reg).ok())
                        .or(last_ok);
                    halt!(StopReason::from_fault(tb, fault), last)
                }
                Err(StepError::Rhs(Halt::Rhs(fault))) => {
                    halt!(StopReason::from_fault(t, fault), last_ok)
                }
                Err(StepError::Underflow { h }) => {
                    halt!(StopReason::StepSizeUnderflow { t, h }, last_ok)
                }
            }
            if dopri.accepted > step_limit {
                halt!(
                    StopReason::StepLimit {
                        t: target,
                        steps: dopri.accepted
                    },
                    last_ok
                );
            }
            t = target;
            let final_rows = !row_here && k == k_last && !end_is_sample;
            if row_here || final_rows {
                while next_row <= last_row && grid(next_row) <= t + eps_t {
                    match b.row(t, &x, &reg) {
                        Ok(mut s) => {
                            d.extremes.observe(&s, n, t0);
                            s.t = grid(next_row);
                            last_ok = Some(s);
                            d.samples.push(s);
                        }
                        Err(fault @ Fault::VirtualControl { .. }) => {
                            // Located between the segment's start and this row.
                            let check = |tt: f64, yy: &State| b.check_controls(tt, yy, &reg.theta);
                            let (tb, fault, ok) =
                                locate(&mut dopri, &mut f, t_seg, &x_seg, t, fault, &check);
                            let last = ok
                                .and_then(|(tt, yy)| b.row(tt, &yy, &reg).ok())
                                .or(last_ok);
                            halt!(StopReason::from_fault(tb, fault), last)
                        }
                        Err(fault) => halt!(StopReason::from_fault(t, fault), last_ok),
                    }
                    next_row += 1;
                }
            }
            if !row_here {
                break;
            }
        }
    }
    (d.end(None, last_ok, n, t0), solver_stats(&dopri), stats)
}
