//! One run's metrics as a typed row: the columns of `runs.csv` after the varied keys, the
//! values `ftafc tune` requires and minimises, by the same names.

use crate::analysis::actuation::{Actuation, ActuationVerdict};
use crate::sim::closed_loop::Trajectory;

/// A metric's value.
#[derive(Clone, Debug, PartialEq)]
pub enum MetricValue {
    /// A number (`None` where the run cannot tell, written as an empty field).
    Num(Option<f64>),
    /// A count.
    Count(Option<usize>),
    /// A yes/no (`None` where the run cannot tell: `settled` of a run that ended before `T0`).
    Flag(Option<bool>),
    /// A name (`status`, `stop_reason`, `actuation`), empty where there is none.
    Name(Option<String>),
}

impl MetricValue {
    /// The value as a `runs.csv` field: numbers in their shortest round-trip form.
    pub fn to_field(&self) -> String {
        match self {
            MetricValue::Num(v) => v.map_or(String::new(), |x| format!("{x:?}")),
            MetricValue::Count(v) => v.map_or(String::new(), |x| x.to_string()),
            MetricValue::Flag(b) => b.map_or(String::new(), |b| b.to_string()),
            MetricValue::Name(s) => s.as_deref().map_or(String::new(), super::sweep::csv_field),
        }
    }

    /// The value as a number: flags are 1 and 0, names have none.
    pub fn number(&self) -> Option<f64> {
        match self {
            MetricValue::Num(v) => *v,
            MetricValue::Count(v) => v.map(|c| c as f64),
            MetricValue::Flag(b) => b.map(|b| if b { 1.0 } else { 0.0 }),
            MetricValue::Name(_) => None,
        }
    }
}

/// The metrics of one run (completed or stopped).
#[derive(Clone, Debug, PartialEq)]
pub struct RunMetrics {
    /// `completed` or `stopped`.
    pub completed: bool,
    /// The stop's kind (`funnel_exit`, `state_constraint`, ...).
    pub stop_reason: Option<&'static str>,
    /// When it stopped.
    pub t_stop: Option<f64>,
    /// The last time reached.
    pub t_reached: f64,
    /// The horizon `t_end`.
    pub t_end: f64,
    /// Order of the plant.
    pub n: usize,
    /// See [`crate::sim::closed_loop::Metrics`].
    pub funnel_held: bool,
    /// Within `mu_t0` after `T0`, and completed.
    pub settled: bool,
    /// `max |z1|` after `T0`.
    pub max_abs_z1_after_t0: Option<f64>,
    /// `k_ci - max |x_i|`.
    pub constraint_margin: Vec<f64>,
    /// `k_c(i+1) - max |alpha_i|`.
    pub virtual_control_margin: Vec<f64>,
    /// `max |u|` (as applied).
    pub max_abs_u: f64,
    /// The estimated error of `u` (Radau IIA).
    pub u_error_estimate: Option<f64>,
    /// Accepted integration steps.
    pub steps: usize,
    /// Share of samples clipped by saturation (sampled runs).
    pub saturated_fraction: Option<f64>,
    /// Share of samples clipped by the slew limit (sampled runs).
    pub rate_limited_fraction: Option<f64>,
    /// `max |u_cmd|`, the command before the actuator.
    pub max_abs_u_cmd: f64,
    /// Total variation of `u` per second after `T0`.
    pub u_total_variation: Option<f64>,
    /// `integral |z1| dt` after `T0`.
    pub iae_after_t0: Option<f64>,
    /// Controller evaluations on the board (sampled runs).
    pub controller_samples: Option<usize>,
    /// The actuation verdict (sampled runs).
    pub actuation: Option<Actuation>,
    /// Total variation of `u` after `T0` over the continuous design's.
    pub chattering_ratio: Option<f64>,
}

/// The names of the columns [`RunMetrics::values`] gives, for a plant of order `n`.
pub fn names(n: usize) -> Vec<String> {
    let mut h: Vec<String> = [
        "status",
        "stop_reason",
        "t_stop",
        "funnel_held",
        "settled",
        "max_abs_z1_after_T0",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    h.extend((1..=n).map(|i| format!("constraint_margin_x{i}")));
    h.extend((1..n).map(|i| format!("virtual_control_margin_alpha{i}")));
    h.extend(
        [
            "max_abs_u",
            "u_error_estimate",
            "steps",
            "saturated_fraction",
            "rate_limited_fraction",
            "max_abs_u_cmd",
            "u_total_variation",
            "iae_after_T0",
            "controller_samples",
            "actuation",
            "chattering_ratio",
        ]
        .iter()
        .map(|s| s.to_string()),
    );
    h
}

/// Names a tune file may require or minimise beyond [`names`]: `completed` (1 when the run
/// reached `t_end`) and `t_reached` (the last time simulated).
pub const EXTRA: &[&str] = &["completed", "t_reached"];

impl RunMetrics {
    /// The metrics of `traj`, with its actuation verdict where one was made.
    pub fn of(traj: &Trajectory, verdict: Option<&ActuationVerdict>) -> RunMetrics {
        let m = traj.metrics();
        RunMetrics {
            completed: traj.completed(),
            stop_reason: traj.stop.as_ref().map(|r| r.kind()),
            t_stop: traj.stop.as_ref().map(|r| r.t()),
            t_reached: traj.extremes.t_last,
            t_end: traj.options.t_end,
            n: traj.n,
            funnel_held: m.funnel_held,
            settled: m.settled,
            max_abs_z1_after_t0: m.max_abs_z1_after_t0,
            constraint_margin: m.constraint_margin,
            virtual_control_margin: m.virtual_control_margin,
            max_abs_u: m.max_abs_u,
            u_error_estimate: traj.u_error.map(|e| e.max),
            steps: traj.stats.steps,
            saturated_fraction: traj.sampled.map(|s| s.saturated_fraction()),
            rate_limited_fraction: traj.sampled.map(|s| s.rate_limited_fraction()),
            max_abs_u_cmd: m.max_abs_u_cmd,
            u_total_variation: m.u_total_variation,
            iae_after_t0: m.iae_after_t0,
            controller_samples: traj.sampled.map(|s| s.samples),
            actuation: verdict.map(|v| v.verdict),
            chattering_ratio: verdict.and_then(|v| v.chattering_ratio),
        }
    }

    /// The values in the order of [`names`].
    pub fn values(&self) -> Vec<MetricValue> {
        use MetricValue::*;
        let mut v = vec![
            Name(Some(
                if self.completed {
                    "completed"
                } else {
                    "stopped"
                }
                .into(),
            )),
            Name(self.stop_reason.map(String::from)),
            Num(self.t_stop),
            Flag(Some(self.funnel_held)),
            Flag(self.max_abs_z1_after_t0.map(|_| self.settled)),
            Num(self.max_abs_z1_after_t0),
        ];
        v.extend(self.constraint_margin.iter().map(|&x| Num(Some(x))));
        v.extend(self.virtual_control_margin.iter().map(|&x| Num(Some(x))));
        v.extend([
            Num(Some(self.max_abs_u)),
            Num(self.u_error_estimate),
            Count(Some(self.steps)),
            Num(self.saturated_fraction),
            Num(self.rate_limited_fraction),
            Num(Some(self.max_abs_u_cmd)),
            Num(self.u_total_variation),
            Num(self.iae_after_t0),
            Count(self.controller_samples),
            Name(self.actuation.map(|a| a.name().to_string())),
            Num(self.chattering_ratio),
        ]);
        v
    }

    /// The metric called `name` ([`names`] or [`EXTRA`]), `None` for an unknown name.
    /// Names match without regard to case (`iae_after_t0` is `iae_after_T0`).
    pub fn get(&self, name: &str) -> Option<MetricValue> {
        match name {
            "completed" => return Some(MetricValue::Flag(Some(self.completed))),
            "t_reached" => return Some(MetricValue::Num(Some(self.t_reached))),
            _ => {}
        }
        names(self.n)
            .iter()
            .position(|c| c.eq_ignore_ascii_case(name))
            .map(|i| self.values().swap_remove(i))
    }
}

/// Whether `name` is a metric of a run of a plant of order `n` (without regard to case).
pub fn is_metric(name: &str, n: usize) -> bool {
    EXTRA.contains(&name) || names(n).iter().any(|c| c.eq_ignore_ascii_case(name))
}
