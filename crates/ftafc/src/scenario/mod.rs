//! Scenario files (TOML): plant, reference, constraints, performance function, controller
//! and simulation settings. Every error names the file, the key path, the line and the
//! column, and says what was expected. The format is documented in `docs/scenario.md`.
//!
//! Loading has two phases: [`parse`] reads the file into typed values (types, lengths,
//! expressions), then [`rules`] applies the checks of docs/method.md §7, each as one [`CheckLine`];
//! [`load`] does both and fails on the first failed rule.

mod checked;
pub mod feasibility;
pub mod implementable;
pub mod layout;
mod locate;
pub mod metrics;
mod numeric_checks;
pub mod output;
pub mod paper;
mod parse;
mod rules;
mod schema;
pub mod summary;
pub mod sweep;
pub mod tune;

pub use checked::{Checked, Refused};
pub use feasibility::feasibility_setup;
use locate::key_at;
pub use locate::{KeyError, line_col, locate_key, place};
pub use numeric_checks::{
    ASSUMPTION_SAMPLES, DEFAULT_FEASIBILITY_MARGIN, DEFAULT_U_RANGE, FAILED_CHECK_POINTS,
    assumption_checks, conditioning_checks,
};
pub use parse::{parse, parse_with_plant};
pub use rules::{CheckLine, Status, check, check_parsed, rules};
use schema::*;
pub use schema::{
    FeasibilityConfig, FigureColumns, FigureFormat, FigureStyle, FiguresConfig, figures_config,
};

use crate::controller::ControllerState;
use crate::controller::design::{Design, Direction};
use crate::model::plant::{ExprPlant, Plant, PlantModel};
use crate::model::reference::{ExprReference, Reference, ReferenceModel};
use crate::sim::closed_loop::{Coordinates, Method, SimulationOptions};
use crate::sim::implementation::{Delay, Implementation};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::ops::Range;
use thiserror::Error;
use toml::Spanned;

/// The largest input file (scenario, sweep, tune, CSV, summary) the front ends read: 64 MiB.
/// A file beyond it, or one that is not a regular file (a FIFO, `/dev/zero`), is refused
/// before it is read.
pub const MAX_FILE_BYTES: u64 = 64 << 20;

/// The longest scenario `name` (characters) a file may give.
pub const MAX_NAME: usize = 200;

/// The longest key (characters) a [`ScenarioError`] shows whole.
const MAX_SHOWN_KEY: usize = 200;
/// The longest message (characters) a [`ScenarioError`] shows whole: the longest the program
/// writes (a list of the metrics) is about 600; beyond, it is the user's text echoed.
const MAX_SHOWN_MESSAGE: usize = 2000;

/// A scenario error at a place in a file.
#[derive(Clone, Debug, Error, PartialEq)]
#[error(
    "{file}:{line}:{column}: {}{}: {}",
    crate::value::Cut(key, MAX_SHOWN_KEY),
    expr_column.map_or(String::new(), |c| format!(", column {c}")),
    crate::value::Cut(message, MAX_SHOWN_MESSAGE)
)]
pub struct ScenarioError {
    /// File name as given.
    pub file: String,
    /// Key path (`controller.k[2]`); empty for a syntax error outside any key.
    pub key: String,
    /// 1-based line.
    pub line: usize,
    /// 1-based column (characters).
    pub column: usize,
    /// What is wrong and what was expected.
    pub message: String,
    /// For an error inside an expression string: the 1-based column within the expression.
    pub expr_column: Option<usize>,
}

/// What the states and the input are called, and their units (`[plant] state_names`, `units`,
/// `input_name`, `input_unit`): used in every label of the figures and the report.
#[derive(Clone, Debug, PartialEq)]
pub struct Labels {
    /// One name per state (default `x1..xn`).
    pub state_names: Vec<String>,
    /// One unit per state (default: none, an empty string).
    pub units: Vec<String>,
    /// The input's name (default `u`).
    pub input_name: String,
    /// The input's unit (default: none).
    pub input_unit: String,
}

impl Labels {
    /// The default labels of an order-`n` plant: `x1..xn` and `u`, without units.
    pub fn default_for(n: usize) -> Labels {
        Labels {
            state_names: (1..=n).map(|i| format!("x{i}")).collect(),
            units: vec![String::new(); n],
            input_name: "u".into(),
            input_unit: String::new(),
        }
    }
}

/// A value with the place it came from.
#[derive(Clone, Debug, PartialEq)]
pub struct Located<T> {
    /// The value.
    pub value: T,
    /// Key path.
    pub key: String,
    /// Byte range in the file.
    pub span: Range<usize>,
}

/// How the plant was given (kept for reports and `--apply`).
#[derive(Clone, Debug, PartialEq)]
pub enum PlantSource {
    /// `builtin = "..."`.
    Builtin(String),
    /// `f = [...]`, `disturbance = [...]`, `constants = {...}`.
    Expressions {
        /// `f`.
        f: Vec<String>,
        /// `disturbance` (empty = none).
        disturbance: Vec<String>,
    },
    /// A function given by the caller ([`parse_with_plant`]).
    External,
}

/// A scenario after the first phase: typed, lengths checked, expressions parsed, but the
/// rules of docs/method.md §7 not yet applied.
#[derive(Clone, Debug)]
pub struct Parsed {
    file: String,
    text: String,
    /// Scenario name.
    pub name: String,
    /// Order `n`.
    pub n: usize,
    /// The plant.
    pub plant: PlantModel,
    /// How the plant was given.
    pub plant_source: PlantSource,
    /// Named constants.
    pub constants: Vec<(String, f64)>,
    /// The reference.
    pub reference: ReferenceModel,
    /// Source of the reference.
    pub reference_source: String,
    initial_state: Vec<Located<f64>>,
    /// State and input names and units.
    pub labels: Labels,
    k_c: Vec<Located<f64>>,
    lambda: Located<f64>,
    mu0: Located<f64>,
    mu_t0: Located<f64>,
    tau: Located<f64>,
    direction: Direction,
    gains: [Vec<Located<f64>>; 4],
    theta0: Vec<Located<f64>>,
    zeta0: Option<Located<f64>>,
    fuzzy: FuzzyChoice,
    evaluator: crate::controller::design::Evaluator,
    /// Simulation settings.
    pub options: SimulationOptions,
    /// `check.u_range`.
    pub u_range: Option<[f64; 2]>,
    /// The `[feasibility]` table.
    pub feasibility: FeasibilityConfig,
    /// The `[figures]` table.
    pub figures: FiguresConfig,
}

#[derive(Clone, Debug, PartialEq)]
enum FuzzyChoice {
    Uniform(usize),
    Explicit(Vec<Vec<f64>>, Vec<f64>),
}

/// A scenario ready to run.
#[derive(Clone, Debug)]
pub struct Scenario {
    /// Scenario name, as it may be shown on a terminal or in a figure (control characters
    /// escaped, [`output::printable`]): every front end prints it as it is.
    pub name: String,
    /// The plant.
    pub plant: PlantModel,
    /// How the plant was given.
    pub plant_source: PlantSource,
    /// Named constants.
    pub constants: Vec<(String, f64)>,
    /// The reference.
    pub reference: ReferenceModel,
    /// Source of the reference expression.
    pub reference_source: String,
    /// The checked design.
    pub design: Design,
    /// `x(0)`.
    pub x0: Vec<f64>,
    /// State and input names and units.
    pub labels: Labels,
    /// `thetahat(0)`, `zeta(0)`.
    pub state0: ControllerState,
    /// Simulation settings.
    pub options: SimulationOptions,
    /// `check.u_range`.
    pub u_range: Option<[f64; 2]>,
    /// The `[feasibility]` table.
    pub feasibility: FeasibilityConfig,
    /// The `[figures]` table.
    pub figures: FiguresConfig,
}

impl Scenario {
    /// The scenario's closed loop with `options` (usually its own, possibly with another
    /// horizon), ready to run or to observe.
    pub fn simulation(
        &self,
        options: SimulationOptions,
    ) -> crate::sim::closed_loop::Simulation<'_, PlantModel, ReferenceModel> {
        crate::sim::closed_loop::Simulation::new(
            &self.design,
            &self.plant,
            &self.reference,
            &self.x0,
            self.state0,
            options,
        )
    }

    /// Runs the scenario's closed loop with `options`.
    pub fn simulate_with(
        &self,
        options: SimulationOptions,
    ) -> Result<crate::sim::closed_loop::Trajectory, crate::sim::closed_loop::SimulationError> {
        self.simulation(options).run()
    }

    /// [`Scenario::simulate_with`], watched by `observer` (which can stop the run and sees its
    /// progress).
    pub fn simulate_observed(
        &self,
        options: SimulationOptions,
        observer: &dyn crate::sim::closed_loop::Observer,
    ) -> Result<crate::sim::closed_loop::Trajectory, crate::sim::closed_loop::SimulationError> {
        self.simulation(options).observed(observer).run()
    }

    /// The total variation of `u` per second after `T0` of this design in continuous time (the
    /// scenario without its `[implementation]`): the reference of the actuation verdict of
    /// its sampled runs (`None` when the continuous run stops or ends before `T0`).
    pub fn continuous_variation(
        &self,
        observer: Option<&dyn crate::sim::closed_loop::Observer>,
    ) -> Option<f64> {
        let mut o = self.options.clone();
        o.implementation = None;
        let mut sim = self.simulation(o);
        if let Some(ob) = observer {
            sim = sim.observed(ob);
        }
        crate::analysis::actuation::reference_variation(&sim.run().ok()?)
    }

    /// The actuation verdict of a sampled run of this scenario, against its continuous run
    /// (run here, once). `None` for a continuous run.
    pub fn actuation(
        &self,
        run: &crate::sim::closed_loop::Trajectory,
        limits: &crate::analysis::actuation::ActuationLimits,
        observer: Option<&dyn crate::sim::closed_loop::Observer>,
    ) -> Option<crate::analysis::actuation::ActuationVerdict> {
        run.sampled?;
        let reference = self.continuous_variation(observer);
        crate::analysis::actuation::assess(run, reference, limits)
    }

    /// The first bound `2 / max|eig(J)|` of the sample period, along the ideal manifold of
    /// the scenario's run (docs/method.md §5b; `None` where it cannot be formed).
    pub fn sample_period_estimate(&self) -> Option<f64> {
        use crate::analysis::conditioning::{along_reference, sample_period_bound, worst};
        let pts = along_reference(
            &self.design,
            &self.plant,
            &self.reference,
            &self.state0,
            self.options.t_end,
        )
        .ok()?;
        Some(sample_period_bound(worst(&pts).0))
    }

    /// Runs the scenario's closed loop with its own simulation settings.
    pub fn simulate(
        &self,
    ) -> Result<crate::sim::closed_loop::Trajectory, crate::sim::closed_loop::SimulationError> {
        self.simulate_with(self.options.clone())
    }
}

/// Both phases: a scenario ready to run, or the first error.
pub fn load(text: &str, file: &str) -> Result<Scenario, ScenarioError> {
    let p = parse(text, file)?;
    finish(p)
}

/// The rules about the initial point only: a scenario that fails just these can still be
/// diagnosed (`eval` at any point, `feasibility` of its gains).
pub const INITIAL_POINT_RULES: &[&str] = &[
    "initial_state",
    "funnel",
    "virtual_controls",
    "nussbaum_start",
];

/// [`load`] for the diagnostic tools: every rule applies except those of
/// [`INITIAL_POINT_RULES`], which decide only where a run starts. Returns the scenario and the
/// failed initial-point rules (to show, not to refuse).
pub fn load_for_diagnosis(
    text: &str,
    file: &str,
) -> Result<(Scenario, Vec<CheckLine>), ScenarioError> {
    let p = parse(text, file)?;
    let checks = rules(&p);
    if let Some(bad) = checks
        .iter()
        .find(|c| c.status == Status::Fail && !INITIAL_POINT_RULES.contains(&c.rule))
    {
        return Err(p.error_of(bad));
    }
    let initial: Vec<CheckLine> = checks
        .into_iter()
        .filter(|c| c.status == Status::Fail)
        .collect();
    Ok((build(p, None)?, initial))
}

/// Applies [`rules`] to a parsed scenario and builds it.
pub fn finish(p: Parsed) -> Result<Scenario, ScenarioError> {
    let (checks, design) = rules::rules_and_design(&p);
    if let Some(bad) = checks.iter().find(|c| c.status == Status::Fail) {
        return Err(p.error_of(bad));
    }
    build(p, design)
}

/// Builds a parsed scenario whose [`rules`] have passed, with the design they built (`None`:
/// built here).
fn build(p: Parsed, design: Option<Design>) -> Result<Scenario, ScenarioError> {
    // The rules pass only a design that builds: an error here is theirs to report, so it is
    // given in the builder's words.
    let design = design
        .map_or_else(|| p.design(), Ok)
        .map_err(|e| ScenarioError {
            file: p.file.clone(),
            key: "controller".into(),
            line: 1,
            column: 1,
            message: e.to_string(),
            expr_column: None,
        })?;
    let theta: Vec<f64> = p.theta0.iter().map(|l| l.value).collect();
    let state0 = ControllerState::from_raw(&theta, p.zeta0.as_ref().map_or(0.0, |z| z.value));
    Ok(Scenario {
        name: output::printable(&p.name),
        plant: p.plant,
        plant_source: p.plant_source,
        constants: p.constants,
        reference: p.reference,
        reference_source: p.reference_source,
        design,
        x0: p.initial_state.iter().map(|l| l.value).collect(),
        labels: p.labels,
        state0,
        options: p.options,
        u_range: p.u_range,
        feasibility: p.feasibility,
        figures: p.figures,
    })
}
