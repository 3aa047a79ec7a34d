//! `summary.json` as a typed row: what a run measured ([`Summary`]), the parameters it ran with
//! ([`Parameters`]) and what `ftafc run` adds after the simulation (the conditioning along the
//! run, the actuation verdict of a sampled run). The command line writes it, `ftafc report`,
//! `ftafc compare` and the figures read it back by these types, and the Python package hands
//! it out as a dict: one definition of every key.
//!
//! The metrics are those of [`RunMetrics`] (the row of `runs.csv` and of `ftafc tune`), so a
//! run's summary and its sweep row cannot disagree. Numbers a run cannot tell (a maximum after
//! `T0` of a run that ended before `T0`) and numbers that are not finite are `null`. The keys
//! are written in alphabetical order.

use crate::analysis::actuation::{Actuation, ActuationLimits, ActuationVerdict};
use crate::analysis::conditioning::Point;
use crate::controller::design::Direction;
use crate::scenario::metrics::RunMetrics;
use crate::scenario::{PlantSource, Scenario};
use crate::sim::closed_loop::Trajectory;
use crate::sim::implementation::Implementation;
use serde::{Deserialize, Deserializer, Serialize};
use std::collections::BTreeMap;

/// A finite number, else `None` (written as `null`).
fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// An `Option` field that must be present, though it may be `null` (serde takes a missing
/// `Option` as `None` unless told otherwise): it tells a summary with the key from one without.
fn present<'de, D: Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<Option<T>, D::Error> {
    Option::<T>::deserialize(d)
}

/// `completed` or `stopped`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunStatus {
    /// Ran to `t_end`.
    Completed,
    /// Stopped early (see `stop_reason`).
    Stopped,
}

/// Why a run stopped.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StopSummary {
    /// The stop's kind (`funnel_exit`, `state_constraint`, ...).
    pub kind: String,
    /// When.
    pub t: Option<f64>,
    /// The state or virtual control concerned, where there is one.
    pub index: Option<usize>,
    /// The diagnostic, as the console prints it.
    pub message: String,
}

impl StopSummary {
    /// Why `traj` stopped (`None`: it completed).
    pub fn of(traj: &Trajectory) -> Option<StopSummary> {
        traj.stop.as_ref().map(|r| StopSummary {
            kind: r.kind().to_string(),
            t: finite(r.t()),
            index: r.index(),
            message: r.to_string(),
        })
    }
}

/// The estimated error of `u` (Radau IIA runs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct UErrorSummary {
    /// Over the run.
    pub max: Option<f64>,
    /// After `T0`.
    #[serde(rename = "max_after_T0")]
    pub max_after_t0: Option<f64>,
    /// Range of `u` after `T0`.
    #[serde(rename = "range_after_T0")]
    pub range_after_t0: Option<f64>,
    /// `max_after_T0 / range_after_T0`.
    #[serde(rename = "relative_after_T0")]
    pub relative_after_t0: Option<f64>,
    /// Whether `u` is resolved (`null`: the run ended before `T0`).
    pub resolved: Option<bool>,
}

/// The plant: its source and its labels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlantSummary {
    /// `builtin = "..."`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub builtin: Option<String>,
    /// A function given by the caller.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub function: Option<bool>,
    /// `f = [...]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub f: Option<Vec<String>>,
    /// `disturbance = [...]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbance: Option<Vec<String>>,
    /// `constants = {...}`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub constants: Option<BTreeMap<String, f64>>,
    /// One name per state (older summaries have none: `x1..xn` then).
    #[serde(default)]
    pub state_names: Vec<String>,
    /// One unit per state.
    #[serde(default)]
    pub units: Vec<String>,
    /// The input's name.
    #[serde(default = "default_input_name")]
    pub input_name: String,
    /// The input's unit.
    #[serde(default)]
    pub input_unit: String,
}

fn default_input_name() -> String {
    "u".into()
}

/// `reference.y`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReferenceSummary {
    /// The expression of `y_d(t)`.
    pub y: String,
}

/// `constraints.k`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConstraintsSummary {
    /// `k_c1..k_cn`.
    pub k: Vec<f64>,
}

/// The performance function's constants.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PerformanceSummary {
    /// `lambda`.
    pub lambda: f64,
    /// `mu0`.
    pub mu0: f64,
    /// `mu_T0`.
    pub mu_t0: f64,
    /// `tau`.
    pub tau: f64,
}

/// One dimension of the fuzzy basis.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FuzzySummary {
    /// Centres.
    pub centers: Vec<f64>,
    /// Width.
    pub width: f64,
}

/// The controller's constants and initial state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerSummary {
    /// `positive`, `negative` or `unknown`.
    pub direction: String,
    /// Gains `k_i`.
    pub k: Vec<f64>,
    /// `a_i`.
    pub a: Vec<f64>,
    /// `beta_i`.
    pub beta: Vec<f64>,
    /// `sigma_i`.
    pub sigma: Vec<f64>,
    /// `thetahat(0)`.
    pub theta0: Vec<f64>,
    /// `zeta(0)` of the Nussbaum controller, else `null`.
    pub zeta0: Option<f64>,
    /// The fuzzy basis, per state.
    pub fuzzy: Vec<FuzzySummary>,
}

/// `[simulation]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimulationSummary {
    /// Horizon.
    pub t_end: f64,
    /// Output step.
    pub output_step: f64,
    /// Relative tolerance.
    pub rtol: f64,
    /// Absolute tolerance.
    pub atol: f64,
    /// Integration method.
    #[serde(default)]
    pub method: String,
    /// Newton tolerance.
    #[serde(default)]
    pub newton_tolerance: f64,
    /// Step limit.
    #[serde(default)]
    pub max_steps: usize,
    /// `plant` or `error` coordinates.
    #[serde(default)]
    pub coordinates: String,
}

/// The parameters a run used.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Parameters {
    /// Order of the plant.
    pub n: usize,
    /// The plant.
    pub plant: PlantSummary,
    /// `x(0)`.
    pub initial_state: Vec<f64>,
    /// The reference.
    pub reference: ReferenceSummary,
    /// The state constraints.
    pub constraints: ConstraintsSummary,
    /// The performance function.
    pub performance: PerformanceSummary,
    /// The controller.
    pub controller: ControllerSummary,
    /// The simulation options.
    pub simulation: SimulationSummary,
    /// The board (`null` in continuous time).
    pub implementation: Option<Implementation>,
}

impl Parameters {
    /// The parameters of `s`.
    pub fn of(s: &Scenario) -> Parameters {
        let d = &s.design;
        let p = d.performance();
        let labels = &s.labels;
        let mut plant = PlantSummary {
            builtin: None,
            function: None,
            f: None,
            disturbance: None,
            constants: None,
            state_names: labels.state_names.clone(),
            units: labels.units.clone(),
            input_name: labels.input_name.clone(),
            input_unit: labels.input_unit.clone(),
        };
        match &s.plant_source {
            PlantSource::Builtin(b) => plant.builtin = Some(b.clone()),
            PlantSource::External => plant.function = Some(true),
            PlantSource::Expressions { f, disturbance } => {
                plant.f = Some(f.clone());
                plant.disturbance = Some(disturbance.clone());
                plant.constants = Some(s.constants.iter().cloned().collect());
            }
        }
        let o = &s.options;
        Parameters {
            n: d.order(),
            plant,
            initial_state: s.x0.clone(),
            reference: ReferenceSummary {
                y: s.reference_source.clone(),
            },
            constraints: ConstraintsSummary {
                k: d.k_c().to_vec(),
            },
            performance: PerformanceSummary {
                lambda: p.lambda,
                mu0: p.mu0,
                mu_t0: p.mu_t0,
                tau: p.tau,
            },
            controller: ControllerSummary {
                direction: d.direction().name().to_string(),
                k: d.k().to_vec(),
                a: d.a().to_vec(),
                beta: d.beta().to_vec(),
                sigma: d.sigma().to_vec(),
                theta0: s.state0.theta().to_vec(),
                zeta0: (d.direction() == Direction::Unknown).then_some(s.state0.zeta),
                fuzzy: (0..d.order())
                    .map(|k| FuzzySummary {
                        centers: d.fuzzy().centers(k).to_vec(),
                        width: d.fuzzy().width(k),
                    })
                    .collect(),
            },
            simulation: SimulationSummary {
                t_end: o.t_end,
                output_step: o.output_step,
                rtol: o.rtol,
                atol: o.atol,
                method: o.method.name().to_string(),
                newton_tolerance: o.newton_tolerance,
                max_steps: o.max_steps,
                coordinates: o.coordinates.name().to_string(),
            },
            implementation: o.implementation.clone(),
        }
    }
}

/// The conditioning of the closed loop along a run (docs/method.md §5a diagnostics): the
/// largest stiffness estimate and `|du/dx|`, over the run and after `T0`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConditioningSummary {
    /// Largest `|eigenvalue|` of the closed-loop Jacobian (1/s).
    pub max_stiffness: Option<f64>,
    /// The same after `T0`.
    #[serde(rename = "max_stiffness_after_T0")]
    pub max_stiffness_after_t0: Option<f64>,
    /// Largest `|du/dx|`.
    pub max_abs_du_dx: Option<f64>,
    /// The same after `T0`.
    #[serde(rename = "max_abs_du_dx_after_T0")]
    pub max_abs_du_dx_after_t0: Option<f64>,
    /// Number of points assessed.
    pub conditioning_points: usize,
}

impl ConditioningSummary {
    /// The worst of `points`, over the run and after `t0`.
    pub fn of(points: &[Point], t0: f64) -> Self {
        let after: Vec<Point> = points.iter().filter(|p| p.t >= t0).copied().collect();
        let (stiff, gain, _) = crate::analysis::conditioning::worst(points);
        let (stiff_after, gain_after, _) = crate::analysis::conditioning::worst(&after);
        ConditioningSummary {
            max_stiffness: finite(stiff),
            max_stiffness_after_t0: finite(stiff_after),
            max_abs_du_dx: finite(gain),
            max_abs_du_dx_after_t0: finite(gain_after),
            conditioning_points: points.len(),
        }
    }
}

/// What an actuation verdict rests on, and the thresholds applied.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActuationDetail {
    /// Share of samples clipped (saturation or slew limit, the larger).
    pub clipped_fraction: Option<f64>,
    /// Total variation of `u` after `T0` over the continuous design's.
    pub chattering_ratio: Option<f64>,
    /// Whether the ratio could be formed.
    pub chattering_assessed: bool,
    /// The continuous design's total variation of `u` per second after `T0`.
    pub reference_u_total_variation: Option<f64>,
    /// Threshold of `saturated`.
    pub max_saturation: f64,
    /// Threshold of `relay`.
    pub relay: f64,
    /// Threshold of `chattering`.
    pub max_chattering: f64,
}

/// The actuation keys: the verdict's name (`null` in continuous time) and its detail.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActuationSummary {
    /// `ok`, `saturated`, `relay` or `chattering`.
    #[serde(deserialize_with = "present")]
    pub actuation: Option<String>,
    /// What it rests on.
    #[serde(deserialize_with = "present")]
    pub actuation_detail: Option<ActuationDetail>,
}

impl ActuationSummary {
    /// The keys of verdict `v` (none in continuous time) under `limits`.
    pub fn of(v: Option<&ActuationVerdict>, limits: &ActuationLimits) -> Self {
        ActuationSummary {
            actuation: v.map(|v| v.verdict.name().to_string()),
            actuation_detail: v.map(|v| ActuationDetail {
                clipped_fraction: finite(v.clipped_fraction),
                chattering_ratio: v.chattering_ratio.and_then(finite),
                chattering_assessed: v.chattering_ratio.is_some(),
                reference_u_total_variation: v.reference_variation.and_then(finite),
                max_saturation: limits.max_saturation,
                relay: limits.relay,
                max_chattering: limits.max_chattering,
            }),
        }
    }

    /// The verdict, if its name is one.
    pub fn verdict(&self) -> Option<Actuation> {
        self.actuation.as_deref().and_then(Actuation::from_name)
    }
}

/// `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// The scenario's name.
    pub scenario: String,
    /// `completed` or `stopped`.
    pub status: RunStatus,
    /// Why it stopped (`null`: it completed).
    pub stop_reason: Option<StopSummary>,
    /// When it stopped.
    pub t_stop: Option<f64>,
    /// `T0`, the settling time of the performance function.
    #[serde(rename = "T0")]
    pub t0: Option<f64>,
    /// `mu_T0`.
    pub mu_t0: Option<f64>,
    /// `max |z1|` after `T0` (`null`: the run ended before `T0`).
    #[serde(rename = "max_abs_z1_after_T0")]
    pub max_abs_z1_after_t0: Option<f64>,
    /// `|z1| <= mu_T0` after `T0`, and completed (`null`: never put to the test).
    pub settled: Option<bool>,
    /// `|z1| < mu(t)` at every point checked.
    pub funnel_held: bool,
    /// `k_ci - max |x_i|`.
    pub constraint_margin: Vec<Option<f64>>,
    /// `k_c(i+1) - max |alpha_i|`.
    pub virtual_control_margin: Vec<Option<f64>>,
    /// `max |u|` as applied.
    pub max_abs_u: Option<f64>,
    /// The same after `T0`.
    #[serde(rename = "max_abs_u_after_T0")]
    pub max_abs_u_after_t0: Option<f64>,
    /// The estimated error of `u` (Radau IIA).
    pub u_error_estimate: Option<UErrorSummary>,
    /// The board (`null` in continuous time).
    pub implementation: Option<Implementation>,
    /// Share of samples clipped by saturation (sampled runs).
    pub saturated_fraction: Option<f64>,
    /// Share of samples clipped by the slew limit (sampled runs).
    pub rate_limited_fraction: Option<f64>,
    /// Controller evaluations on the board (sampled runs).
    pub controller_samples: Option<usize>,
    /// `max |u_cmd|`, the command before the actuator.
    pub max_abs_u_cmd: Option<f64>,
    /// Total variation of `u` per second after `T0`.
    pub u_total_variation: Option<f64>,
    /// `integral |z1| dt` after `T0`.
    #[serde(rename = "iae_after_T0")]
    pub iae_after_t0: Option<f64>,
    /// Output rows.
    pub samples: usize,
    /// Time of the last output row.
    pub t_last: Option<f64>,
    /// Accepted integration steps.
    pub steps: usize,
    /// Right-hand-side evaluations.
    #[serde(default)]
    pub rhs_evaluations: usize,
    /// Jacobian evaluations.
    #[serde(default)]
    pub jacobian_evaluations: usize,
    /// Jacobian-vector products.
    #[serde(default)]
    pub jvp_evaluations: usize,
    /// LU factorisations.
    #[serde(default)]
    pub linear_solver_setups: usize,
    /// Rejected steps.
    #[serde(default)]
    pub error_test_failures: usize,
    /// Newton failures.
    #[serde(default)]
    pub newton_failures: usize,
    /// Newton iterations.
    #[serde(default)]
    pub newton_iterations: usize,
    /// Wall time of the simulation (s).
    pub wall_time_s: f64,
    /// The version that wrote it.
    pub ftafc_version: String,
    /// The parameters the run used.
    pub parameters: Parameters,
    /// The conditioning along the run (`ftafc run` adds it after the simulation).
    #[serde(flatten)]
    pub conditioning: Option<ConditioningSummary>,
    /// The actuation verdict (`ftafc run` adds it after the simulation).
    #[serde(flatten)]
    pub actuation: Option<ActuationSummary>,
}

impl Summary {
    /// The summary of `traj`, a run of `s` that took `wall` seconds, without the conditioning
    /// and actuation keys.
    pub fn of(s: &Scenario, traj: &Trajectory, wall: f64) -> Summary {
        let m = traj.metrics();
        let row = RunMetrics::of(traj, None);
        let st = &traj.stats;
        Summary {
            scenario: s.name.clone(),
            status: if row.completed {
                RunStatus::Completed
            } else {
                RunStatus::Stopped
            },
            stop_reason: StopSummary::of(traj),
            t_stop: row.t_stop.and_then(finite),
            t0: finite(m.t0),
            mu_t0: finite(m.mu_t0),
            max_abs_z1_after_t0: row.max_abs_z1_after_t0.and_then(finite),
            settled: row.max_abs_z1_after_t0.map(|_| row.settled),
            funnel_held: row.funnel_held,
            constraint_margin: row.constraint_margin.iter().map(|&v| finite(v)).collect(),
            virtual_control_margin: row
                .virtual_control_margin
                .iter()
                .map(|&v| finite(v))
                .collect(),
            max_abs_u: finite(row.max_abs_u),
            max_abs_u_after_t0: m.max_abs_u_after_t0.and_then(finite),
            u_error_estimate: traj.u_error.map(|e| UErrorSummary {
                max: finite(e.max),
                max_after_t0: e.max_after_t0.and_then(finite),
                range_after_t0: e.range_after_t0.and_then(finite),
                relative_after_t0: e.relative_after_t0().and_then(finite),
                resolved: e.resolved(),
            }),
            implementation: traj.options.implementation.clone(),
            saturated_fraction: row.saturated_fraction.and_then(finite),
            rate_limited_fraction: row.rate_limited_fraction.and_then(finite),
            controller_samples: row.controller_samples,
            max_abs_u_cmd: finite(row.max_abs_u_cmd),
            u_total_variation: row.u_total_variation.and_then(finite),
            iae_after_t0: row.iae_after_t0.and_then(finite),
            samples: traj.samples.len(),
            t_last: traj.samples.last().and_then(|x| finite(x.t)),
            steps: row.steps,
            rhs_evaluations: st.rhs_evaluations,
            jacobian_evaluations: st.jacobian_evaluations,
            jvp_evaluations: st.jvp_evaluations,
            linear_solver_setups: st.linear_solver_setups,
            error_test_failures: st.error_test_failures,
            newton_failures: st.newton_failures,
            newton_iterations: st.newton_iterations,
            wall_time_s: wall,
            ftafc_version: env!("CARGO_PKG_VERSION").to_string(),
            parameters: Parameters::of(s),
            conditioning: None,
            actuation: None,
        }
    }

    /// With the conditioning at `points`, `t0` the design's `T0`.
    pub fn with_conditioning(mut self, points: &[Point], t0: f64) -> Summary {
        self.conditioning = Some(ConditioningSummary::of(points, t0));
        self
    }

    /// With the actuation verdict `v` under `limits` (`null` keys in continuous time).
    pub fn with_actuation(
        mut self,
        v: Option<&ActuationVerdict>,
        limits: &ActuationLimits,
    ) -> Self {
        self.actuation = Some(ActuationSummary::of(v, limits));
        self
    }

    /// Whether the run reached `t_end`.
    pub fn completed(&self) -> bool {
        self.status == RunStatus::Completed
    }

    /// As a JSON value, its keys in alphabetical order.
    pub fn to_value(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("a summary is plain data")
    }

    /// The text of `summary.json`: pretty-printed, keys in alphabetical order, a final newline.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(&self.to_value()).expect("a summary is plain data") + "\n"
    }

    /// Reads `summary.json`'s text.
    pub fn from_json(text: &str) -> Result<Summary, serde_json::Error> {
        serde_json::from_str(text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::output::run_summary;

    /// The keys of `summary.json`, in the order written.
    const KEYS: &[&str] = &[
        "T0",
        "actuation",
        "actuation_detail",
        "conditioning_points",
        "constraint_margin",
        "controller_samples",
        "error_test_failures",
        "ftafc_version",
        "funnel_held",
        "iae_after_T0",
        "implementation",
        "jacobian_evaluations",
        "jvp_evaluations",
        "linear_solver_setups",
        "max_abs_du_dx",
        "max_abs_du_dx_after_T0",
        "max_abs_u",
        "max_abs_u_after_T0",
        "max_abs_u_cmd",
        "max_abs_z1_after_T0",
        "max_stiffness",
        "max_stiffness_after_T0",
        "mu_t0",
        "newton_failures",
        "newton_iterations",
        "parameters",
        "rate_limited_fraction",
        "rhs_evaluations",
        "samples",
        "saturated_fraction",
        "scenario",
        "settled",
        "status",
        "steps",
        "stop_reason",
        "t_last",
        "t_stop",
        "u_error_estimate",
        "u_total_variation",
        "virtual_control_margin",
        "wall_time_s",
    ];

    fn run(text: &str) -> (Scenario, Trajectory) {
        let s = crate::scenario::load(text, "test.toml").unwrap();
        let t = s.simulate().unwrap();
        (s, t)
    }

    /// A key of every kind (numbers, counts, flags, lists, a stop, nested maps, the keys `run`
    /// adds) is written in alphabetical order, and the text reads back to the same summary.
    #[test]
    fn writes_every_key_in_order_and_reads_back_the_same() {
        let board = include_str!("../../../../examples/board-1khz.toml")
            .replace("t_end = 20.0", "t_end = 2.7");
        let ex1 = crate::scenario::paper::EXAMPLE_1.replace("t_end = 20.0", "t_end = 4.0");
        for text in [ex1, board] {
            let (s, t) = run(&text);
            let limits = ActuationLimits::default();
            let verdict = s.actuation(&t, &limits, None);
            let full = run_summary(&s, &t, 0.25, verdict.as_ref());
            let json = full.to_json();
            let keys: Vec<String> = match serde_json::from_str(&json).unwrap() {
                serde_json::Value::Object(m) => m.keys().cloned().collect(),
                _ => panic!("not a map"),
            };
            assert_eq!(keys, KEYS);
            let written: Vec<usize> = KEYS
                .iter()
                .map(|k| json.find(&format!("\n  \"{k}\": ")).unwrap())
                .collect();
            assert!(written.windows(2).all(|w| w[0] < w[1]), "{json}");
            assert_eq!(Summary::from_json(&json).unwrap(), full);
            assert!(full.conditioning.is_some() && full.actuation.is_some());
        }
    }

    /// A stopped board run says why, with its actuation verdict; the summary written before the
    /// conditioning and verdict reads back without them, not with empty ones.
    #[test]
    fn a_stopped_run_and_a_first_summary_read_back_as_written() {
        let board = include_str!("../../../../examples/board-1khz.toml");
        let (s, t) = run(board);
        let first = Summary::of(&s, &t, 0.0);
        assert_eq!(first.status, RunStatus::Stopped);
        let stop = first.stop_reason.as_ref().unwrap();
        assert_eq!(stop.t, first.t_stop);
        assert!(!stop.message.is_empty() && !stop.kind.is_empty());
        let back = Summary::from_json(&first.to_json()).unwrap();
        assert_eq!(back, first);
        assert!(back.conditioning.is_none() && back.actuation.is_none());
        assert_eq!(back.implementation.unwrap().sample_time, 1e-3);
        // Continuous time: the actuation keys are there, and null.
        let (s, t) = run(crate::scenario::paper::EXAMPLE_2);
        let full = run_summary(&s, &t, 0.0, None);
        let v = full.to_value();
        assert!(v["actuation"].is_null() && v["actuation_detail"].is_null());
        assert_eq!(v["implementation"], serde_json::Value::Null);
        let back = Summary::from_json(&full.to_json()).unwrap();
        assert_eq!(
            back.actuation,
            Some(ActuationSummary::of(None, &ActuationLimits::default()))
        );
    }

    /// The metrics are `RunMetrics`'s, value for value.
    #[test]
    fn metrics_are_the_sweep_rows() {
        let (s, t) = run(&crate::scenario::paper::EXAMPLE_1.replace("t_end = 20.0", "t_end = 5.0"));
        let m = RunMetrics::of(&t, None);
        let sum = Summary::of(&s, &t, 0.0);
        assert_eq!(sum.completed(), m.completed);
        assert_eq!(sum.max_abs_z1_after_t0, m.max_abs_z1_after_t0);
        assert_eq!(sum.settled, Some(m.settled));
        assert_eq!(sum.max_abs_u, Some(m.max_abs_u));
        assert_eq!(
            sum.constraint_margin,
            m.constraint_margin
                .iter()
                .map(|&v| Some(v))
                .collect::<Vec<_>>()
        );
        assert_eq!(sum.steps, m.steps);
        assert_eq!(sum.iae_after_t0, m.iae_after_t0);
    }

    /// A summary of an older ftafc, without the keys added since (labels, counters, the
    /// board's metrics), still reads, with the defaults the figures use.
    #[test]
    fn an_older_summary_without_the_newer_keys_reads() {
        let (s, t) = run(crate::scenario::paper::EXAMPLE_2);
        let mut v = Summary::of(&s, &t, 0.0).to_value();
        let m = v.as_object_mut().unwrap();
        for k in [
            "jvp_evaluations",
            "newton_failures",
            "iae_after_T0",
            "controller_samples",
            "u_total_variation",
            "max_abs_u_cmd",
        ] {
            assert!(m.remove(k).is_some(), "{k}");
        }
        let plant = m["parameters"]["plant"].as_object_mut().unwrap();
        for k in ["state_names", "units", "input_name", "input_unit"] {
            assert!(plant.remove(k).is_some(), "{k}");
        }
        let back = Summary::from_json(&v.to_string()).unwrap();
        assert_eq!(back.parameters.plant.input_name, "u");
        assert!(back.parameters.plant.state_names.is_empty());
        assert_eq!((back.jvp_evaluations, back.iae_after_t0), (0, None));
        // The basic keys stay required: a file without them is not a summary.
        let mut v = Summary::of(&s, &t, 0.0).to_value();
        v.as_object_mut().unwrap().remove("funnel_held");
        let e = Summary::from_json(&v.to_string()).unwrap_err().to_string();
        assert!(e.contains("funnel_held"), "{e}");
    }

    #[test]
    fn a_delay_reads_as_written_and_other_values_are_refused() {
        use crate::sim::implementation::Delay;
        for (text, d) in [("0", Delay::None), ("\"one-sample\"", Delay::OneSample)] {
            let k: Delay = serde_json::from_str(text).unwrap();
            assert_eq!(k, d);
            assert_eq!(serde_json::to_string(&k).unwrap(), text);
        }
        assert!(serde_json::from_str::<Delay>("1").is_err());
        assert!(serde_json::from_str::<Delay>("\"two\"").is_err());
    }
}
