//! What a run computed: its output rows ([`Sample`]), the extremes over every accepted step
//! ([`Extremes`]), the [`Trajectory`] that holds them with the stop, and the [`Metrics`] of
//! docs/method.md §8 read from it.

use super::*;

/// One row of the output grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Time.
    pub t: f64,
    /// Plant state `x_1..x_n` (first `n` entries).
    pub x: [f64; MAXN],
    /// Reference `y_d(t)`.
    pub yd: f64,
    /// Funnel `mu(t)`.
    pub mu: f64,
    /// Transformed error `e`.
    pub e: f64,
    /// Virtual controls `alpha_1..alpha_{n-1}`.
    pub alpha: [f64; MAXN],
    /// Errors `z_1..z_n`.
    pub z: [f64; MAXN],
    /// Control input `u` (of a sampled run: as applied, held and limited).
    pub u: f64,
    /// The controller's command (of a sampled run: computed at the last sample; else `u`).
    pub u_cmd: f64,
    /// The measured state (of a sampled run: at the last sample; else `x`).
    pub xm: [f64; MAXN],
    /// Adaptive parameters `thetahat_1..thetahat_n`.
    pub theta: [f64; MAXN],
    /// Nussbaum argument `zeta` (0 for a known direction).
    pub zeta: f64,
    /// Nussbaum gain `N(zeta)` (0 for a known direction).
    pub nussbaum: f64,
}

impl Sample {
    /// A sample of the controller output `ev` at the plant state `x` (adaptive state left 0).
    pub(super) fn from_evaluation(t: f64, yd: f64, x: &[f64], ev: &Evaluation<f64>) -> Sample {
        let n = ev.order();
        let mut s = Sample {
            t,
            x: [0.0; MAXN],
            yd,
            mu: ev.mu()[0],
            e: ev.e,
            alpha: [0.0; MAXN],
            z: [0.0; MAXN],
            u: ev.u,
            u_cmd: ev.u,
            xm: [0.0; MAXN],
            theta: [0.0; MAXN],
            zeta: 0.0,
            nussbaum: ev.nussbaum,
        };
        s.x[..n].copy_from_slice(&x[..n]);
        s.xm[..n].copy_from_slice(&x[..n]);
        s.alpha[..n - 1].copy_from_slice(ev.alpha());
        s.z[..n].copy_from_slice(ev.z());
        s
    }
}

/// Extremes over every point the run computed (output rows, accepted steps, the stop).
#[derive(Clone, Debug, PartialEq)]
pub struct Extremes {
    /// `max |x_i|`; a breached constraint counts with the breaching value.
    pub max_abs_x: [f64; MAXN],
    /// `max |alpha_i|`; likewise.
    pub max_abs_alpha: [f64; MAXN],
    /// `max |u|`.
    pub max_abs_u: f64,
    /// `max |u|` over `t >= T0`.
    pub max_abs_u_after_t0: Option<f64>,
    /// `max |z1|` over `t >= T0`.
    pub max_abs_z1_after_t0: Option<f64>,
    /// `min u`, `max u` over `t >= T0`.
    pub u_after_t0: Option<(f64, f64)>,
    /// `|z1| < mu` at every point.
    pub funnel_held: bool,
    /// Last time reached on the accepted trajectory.
    pub t_last: f64,
    /// `max |u_cmd|`: the controller's command before the actuator (of a continuous run, `u`).
    pub max_abs_u_cmd: f64,
    /// Total variation of `u` over `t >= T0`: the sum of `|u(t_j) - u(t_{j-1})|` over the
    /// points computed (output rows and accepted steps; of a sampled run, every sample).
    pub u_variation_after_t0: f64,
    /// `integral of |z1| dt` over `t >= T0`, by the trapezoidal rule over the points computed.
    pub iae_after_t0: f64,
    /// The last point that entered the integrals: `(t, |z1|)` and `u`.
    pub(super) last_z1: Option<(f64, f64)>,
    pub(super) last_u: Option<f64>,
}

impl Extremes {
    pub(super) fn new() -> Self {
        Extremes {
            max_abs_x: [0.0; MAXN],
            max_abs_alpha: [0.0; MAXN],
            max_abs_u: 0.0,
            max_abs_u_after_t0: None,
            max_abs_z1_after_t0: None,
            u_after_t0: None,
            funnel_held: true,
            t_last: 0.0,
            max_abs_u_cmd: 0.0,
            u_variation_after_t0: 0.0,
            iae_after_t0: 0.0,
            last_z1: None,
            last_u: None,
        }
    }

    pub(super) fn observe(&mut self, s: &Sample, n: usize, t0: f64) {
        self.observe_point(s.t, &s.x[..n], s.z[0], s.mu, t0);
        for i in 0..n - 1 {
            self.max_abs_alpha[i] = self.max_abs_alpha[i].max(s.alpha[i].abs());
        }
        self.max_abs_u = self.max_abs_u.max(s.u.abs());
        self.max_abs_u_cmd = self.max_abs_u_cmd.max(s.u_cmd.abs());
        if let Some(prev) = self.last_u
            && s.t >= t0
        {
            self.u_variation_after_t0 += (s.u - prev).abs();
        }
        self.last_u = Some(s.u);
        if s.t >= t0 {
            let v = s.u.abs();
            self.max_abs_u_after_t0 = Some(self.max_abs_u_after_t0.map_or(v, |m| m.max(v)));
            self.u_after_t0 = Some(match self.u_after_t0 {
                None => (s.u, s.u),
                Some((a, b)) => (a.min(s.u), b.max(s.u)),
            });
        }
    }

    /// A point where only the plant state was checked (a sampled run between samples).
    pub(super) fn observe_point(&mut self, t: f64, x: &[f64], z1: f64, mu: f64, t0: f64) {
        for (m, v) in self.max_abs_x.iter_mut().zip(x) {
            *m = m.max(v.abs());
        }
        if !(z1.abs() < mu) {
            self.funnel_held = false;
        }
        if t >= t0 {
            self.max_abs_z1_after_t0 = Some(
                self.max_abs_z1_after_t0
                    .map_or(z1.abs(), |m| m.max(z1.abs())),
            );
        }
        // The points of a run come in time order; a point seen twice adds nothing.
        if let Some((tp, ap)) = self.last_z1 {
            let lo = tp.max(t0);
            if t > lo {
                self.iae_after_t0 += (t - lo) * 0.5 * (ap + z1.abs());
            }
        }
        if self.last_z1.is_none_or(|(tp, _)| t >= tp) {
            self.last_z1 = Some((t, z1.abs()));
        }
        self.t_last = self.t_last.max(t);
    }

    /// Folds the breaching value of a stop into the extremes.
    pub(super) fn observe_stop(&mut self, r: &StopReason) {
        match *r {
            StopReason::Fault {
                fault: Fault::StateConstraint { index, value, .. },
                ..
            } => {
                self.max_abs_x[index - 1] = self.max_abs_x[index - 1].max(value.abs());
            }
            StopReason::Fault {
                fault: Fault::VirtualControl { index, value, .. },
                ..
            } => {
                self.max_abs_alpha[index - 1] = self.max_abs_alpha[index - 1].max(value.abs());
            }
            StopReason::Fault {
                fault: Fault::FunnelExit { .. },
                ..
            } => self.funnel_held = false,
            _ => {}
        }
    }
}

/// How long after `T0` a run must have gone on before it may be called settled: one tenth of
/// `T0`, at least 0.5 s.
pub fn settle_window(t0: f64) -> f64 {
    (0.1 * t0).max(0.5)
}

/// The result of a run: the samples on the output grid, why it stopped (if it did), and the
/// parameters that produced it.
#[derive(Clone, Debug)]
pub struct Trajectory {
    /// Plant order.
    pub n: usize,
    /// Whether the Nussbaum controller ran (columns `zeta, N`).
    pub nussbaum: bool,
    /// Samples on the output grid up to the stop; a stopped run ends with its last admissible
    /// point.
    pub samples: Vec<Sample>,
    /// `None` when the run reached `t_end`.
    pub stop: Option<StopReason>,
    /// Solver statistics.
    pub stats: SolverStats,
    /// Extremes over every point computed.
    pub extremes: Extremes,
    /// The estimated error of `u` (Radau IIA only).
    pub u_error: Option<UErrorEstimate>,
    /// Counters of a sampled run (`None` in continuous time).
    pub sampled: Option<SampledStats>,
    /// The design used.
    pub design: Design,
    /// The options used.
    pub options: SimulationOptions,
}

impl Trajectory {
    /// Whether the run reached `t_end`.
    pub fn completed(&self) -> bool {
        self.stop.is_none()
    }

    /// Whether the run reached `t_end` with the funnel and every constraint held (the
    /// criterion of [`crate::sim::implementation::largest_sample_time`]).
    pub fn held(&self) -> bool {
        let m = self.metrics();
        self.completed()
            && m.funnel_held
            && m.constraint_margin.iter().all(|&v| v > 0.0)
            && m.virtual_control_margin.iter().all(|&v| v > 0.0)
    }
}

/// Headline metrics of a run, backing the paper's claims.
#[derive(Clone, Debug, PartialEq)]
pub struct Metrics {
    /// Settling time `T0`.
    pub t0: f64,
    /// Final funnel width `muT0`.
    pub mu_t0: f64,
    /// `max |z1|` over `t >= T0` (`None` if the run ended before `T0`).
    pub max_abs_z1_after_t0: Option<f64>,
    /// `|z1| <= muT0` at every point with `t >= T0`, and the run went on for at least
    /// [`settle_window`] after `T0` (false otherwise).
    pub settled: bool,
    /// `|z1| < mu` at every point, and the run did not stop on a funnel exit.
    pub funnel_held: bool,
    /// Per state, `k_ci - max |x_i|` (negative where a stop breached it).
    pub constraint_margin: Vec<f64>,
    /// Per virtual control, `k_c(i+1) - max |alpha_i|`.
    pub virtual_control_margin: Vec<f64>,
    /// `max |u|`.
    pub max_abs_u: f64,
    /// `max |u|` over `t >= T0`.
    pub max_abs_u_after_t0: Option<f64>,
    /// `max |u_cmd|`, the controller's command before the actuator (of a continuous run, `u`).
    pub max_abs_u_cmd: f64,
    /// Total variation of the applied `u` per second over `t >= T0` (`None` if the run ended
    /// at or before `T0`): a measure of chattering.
    pub u_total_variation: Option<f64>,
    /// `integral of |z1| dt` over `t >= T0` (`None` if the run ended at or before `T0`).
    pub iae_after_t0: Option<f64>,
}

impl Trajectory {
    /// The metrics of the paper's claims over every point the run computed.
    pub fn metrics(&self) -> Metrics {
        let d = &self.design;
        let n = self.n;
        let t0 = d.performance().t0();
        let mu_t0 = d.performance().mu_t0;
        let x = &self.extremes;
        let long_enough = x.t_last >= (t0 + settle_window(t0)).min(self.options.t_end);
        // A stopped run is never called settled: it did not stay in the funnel to the end.
        let settled =
            self.completed() && long_enough && x.max_abs_z1_after_t0.is_some_and(|m| m <= mu_t0);
        let after = x.t_last - t0;
        let past_t0 = (after > 0.0).then_some(after);
        Metrics {
            t0,
            mu_t0,
            max_abs_z1_after_t0: x.max_abs_z1_after_t0,
            settled,
            funnel_held: x.funnel_held,
            constraint_margin: (0..n).map(|i| d.k_c()[i] - x.max_abs_x[i]).collect(),
            virtual_control_margin: (0..n - 1)
                .map(|i| d.k_c()[i + 1] - x.max_abs_alpha[i])
                .collect(),
            max_abs_u: x.max_abs_u,
            max_abs_u_after_t0: x.max_abs_u_after_t0,
            max_abs_u_cmd: x.max_abs_u_cmd,
            u_total_variation: past_t0.map(|w| x.u_variation_after_t0 / w),
            iae_after_t0: past_t0.map(|_| x.iae_after_t0),
        }
    }
}
