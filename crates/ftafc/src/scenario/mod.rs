//! Scenario files (TOML): plant, reference, constraints, performance function, controller
//! and simulation settings. Every error names the file, the key path, the line and the
//! column, and says what was expected. The format is documented in `docs/scenario.md`.
//!
//! Loading has two phases: [`parse`] reads the file into typed values (types, lengths,
//! expressions), then [`rules`] applies the checks of SPEC §7, each as one [`CheckLine`];
//! [`load`] does both and fails on the first failed rule.

pub mod output;
pub mod sweep;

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

/// A scenario error at a place in a file.
#[derive(Clone, Debug, Error, PartialEq)]
#[error("{file}:{line}:{column}: {key}{}: {message}", expr_column.map_or(String::new(), |c| format!(", column {c}")))]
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

type SNum = Spanned<f64>;
type SVec = Spanned<Vec<Spanned<f64>>>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    name: Option<Spanned<String>>,
    plant: Spanned<RawPlant>,
    reference: Spanned<RawReference>,
    constraints: Spanned<RawConstraints>,
    performance: Spanned<RawPerformance>,
    controller: Spanned<RawController>,
    simulation: Option<RawSimulation>,
    check: Option<RawCheck>,
    feasibility: Option<FeasibilityConfig>,
    implementation: Option<Spanned<RawImplementation>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawImplementation {
    sample_time: Option<SNum>,
    u_min: Option<SNum>,
    u_max: Option<SNum>,
    u_rate: Option<SNum>,
    noise_std: Option<SVec>,
    noise_seed: Option<Spanned<i64>>,
    delay: Option<Spanned<toml::Value>>,
    quantization: Option<SVec>,
}

/// The `[feasibility]` table: the set `Omega` and the settings of `ftafc feasibility`. Every
/// key is optional; the defaults are printed by the command.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FeasibilityConfig {
    /// `|e| <= e_max` (default 0.05).
    pub e_max: Option<f64>,
    /// `|z_j| <= z_max`, `j = 2..n-1` (default 0.1).
    pub z_max: Option<f64>,
    /// `0 <= thetahat_j <= theta_max` (default `max(1, 2 max theta0)`).
    pub theta_max: Option<f64>,
    /// `|y_d^(j)| <= yd_bounds[j]`, `j = 0..n-1` (default: sampled over the horizon).
    pub yd_bounds: Option<Vec<f64>>,
    /// `[lo, hi]` per gain `K_1..K_{n-1}` (default `[0.01, 100]`).
    pub k_bounds: Option<Vec<Vec<f64>>>,
    /// Quasi-random points per constraint and round (default 512).
    pub samples: Option<usize>,
    /// Points of the verification sample (default 8192).
    pub verify_samples: Option<usize>,
    /// Seed of the samples (default 1).
    pub seed: Option<u64>,
    /// Relative safety margin on `k_ci` (default 0.05: `sup |alpha| <= 0.95 k_c`).
    pub margin: Option<f64>,
    /// Simulate mode: perturbation of `x_i(0)` as a fraction of `k_ci` (default 0.02).
    pub initial_state_spread: Option<f64>,
    /// Simulate mode: runs per candidate (default 3).
    pub runs: Option<usize>,
    /// Simulate mode: largest number of candidates (default 40).
    pub max_candidates: Option<usize>,
    /// Simulate mode: horizon of each run (default `simulation.t_end`).
    pub t_end: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlant {
    builtin: Option<Spanned<String>>,
    f: Option<Spanned<Vec<Spanned<String>>>>,
    disturbance: Option<Spanned<Vec<Spanned<String>>>>,
    constants: Option<Spanned<BTreeMap<String, SNum>>>,
    initial_state: SVec,
    state_names: Option<Spanned<Vec<Spanned<String>>>>,
    units: Option<Spanned<Vec<Spanned<String>>>>,
    input_name: Option<Spanned<String>>,
    input_unit: Option<Spanned<String>>,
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

/// Longest name or unit of [`Labels`] (characters).
const MAX_LABEL: usize = 40;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawReference {
    y: Spanned<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConstraints {
    k: SVec,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPerformance {
    lambda: SNum,
    mu0: SNum,
    mu_t0: SNum,
    tau: SNum,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawController {
    direction: Option<Spanned<String>>,
    k: SVec,
    a: SVec,
    beta: SVec,
    sigma: SVec,
    theta0: SVec,
    zeta0: Option<SNum>,
    fuzzy: Option<Spanned<RawFuzzy>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFuzzy {
    centers_per_state: Option<Spanned<i64>>,
    centers: Option<Spanned<Vec<Vec<f64>>>>,
    widths: Option<SVec>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSimulation {
    t_end: Option<SNum>,
    output_step: Option<SNum>,
    rtol: Option<SNum>,
    atol: Option<SNum>,
    max_steps: Option<Spanned<i64>>,
    method: Option<Spanned<String>>,
    coordinates: Option<Spanned<String>>,
    evaluator: Option<Spanned<String>>,
    newton_tolerance: Option<SNum>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCheck {
    u_range: Option<SVec>,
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
}

/// A scenario after the first phase: typed, lengths checked, expressions parsed, but the
/// rules of SPEC §7 not yet applied.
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
}

#[derive(Clone, Debug, PartialEq)]
enum FuzzyChoice {
    Uniform(usize),
    Explicit(Vec<Vec<f64>>, Vec<f64>),
}

/// A scenario ready to run.
#[derive(Clone, Debug)]
pub struct Scenario {
    /// Scenario name.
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
}

impl Scenario {
    /// Runs the scenario's closed loop with `options` (usually its own, possibly with another
    /// horizon).
    pub fn simulate_with(
        &self,
        options: SimulationOptions,
    ) -> Result<crate::sim::closed_loop::Trajectory, crate::sim::closed_loop::SimulationError> {
        crate::Simulation::new(
            &self.design,
            &self.plant,
            &self.reference,
            &self.x0,
            self.state0,
            options,
        )
        .run()
    }

    /// [`Scenario::simulate_with`], watched by `observer` (which can stop the run and sees its
    /// progress).
    pub fn simulate_observed(
        &self,
        options: SimulationOptions,
        observer: &dyn crate::sim::closed_loop::Observer,
    ) -> Result<crate::sim::closed_loop::Trajectory, crate::sim::closed_loop::SimulationError> {
        crate::sim::closed_loop::Simulation::new(
            &self.design,
            &self.plant,
            &self.reference,
            &self.x0,
            self.state0,
            options,
        )
        .observed(observer)
        .run()
    }

    /// Runs the scenario's closed loop with its own simulation settings.
    pub fn simulate(
        &self,
    ) -> Result<crate::sim::closed_loop::Trajectory, crate::sim::closed_loop::SimulationError> {
        self.simulate_with(self.options.clone())
    }
}

/// 1-based line and column (in characters) of byte `offset` of `text`.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

/// The key path at byte `offset`: the enclosing `[table]` header and the key of that line.
fn key_at(text: &str, offset: usize) -> String {
    let offset = offset.min(text.len());
    let line_start = text[..offset].rfind('\n').map_or(0, |p| p + 1);
    let line_end = text[offset..].find('\n').map_or(text.len(), |p| offset + p);
    let line = &text[line_start..line_end];
    let mut header = String::new();
    for l in text[..line_start].lines().rev() {
        let l = l.trim();
        if l.starts_with('[') {
            header = l.trim_matches(|c| c == '[' || c == ']').trim().to_string();
            break;
        }
    }
    let trimmed = line.trim();
    if trimmed.starts_with('[') {
        return trimmed
            .trim_matches(|c| c == '[' || c == ']')
            .trim()
            .to_string();
    }
    let key = trimmed
        .split_once('=')
        .map(|(k, _)| k.trim().trim_matches('"').to_string())
        .filter(|k| !k.is_empty() && !k.contains(' '));
    match (header.is_empty(), key) {
        (true, Some(k)) => k,
        (false, Some(k)) => format!("{header}.{k}"),
        (_, None) => header,
    }
}

struct Ctx<'a> {
    file: &'a str,
    text: &'a str,
}

impl Ctx<'_> {
    fn err(
        &self,
        key: impl Into<String>,
        span: &Range<usize>,
        message: impl Into<String>,
    ) -> ScenarioError {
        let (line, column) = line_col(self.text, span.start);
        ScenarioError {
            file: self.file.to_string(),
            key: key.into(),
            line,
            column,
            message: message.into(),
            expr_column: None,
        }
    }

    fn vec(
        &self,
        key: &str,
        v: &SVec,
        n: usize,
        from: &str,
    ) -> Result<Vec<Located<f64>>, ScenarioError> {
        if v.get_ref().len() != n {
            return Err(self.err(
                key,
                &v.span(),
                format!(
                    "has {} entries, expected {n} (one per state; n = {n} from {from})",
                    v.get_ref().len()
                ),
            ));
        }
        Ok(v.get_ref()
            .iter()
            .enumerate()
            .map(|(i, x)| Located {
                value: *x.get_ref(),
                key: format!("{key}[{}]", i + 1),
                span: x.span(),
            })
            .collect())
    }

    /// A name or unit: at most [`MAX_LABEL`] characters, no control characters; a name is not
    /// empty.
    fn label(&self, key: &str, v: &Spanned<String>, name: bool) -> Result<String, ScenarioError> {
        let s = v.get_ref();
        let why = if name && s.trim().is_empty() {
            Some("must not be empty".to_string())
        } else if s.chars().count() > MAX_LABEL {
            Some(format!("is longer than {MAX_LABEL} characters"))
        } else if s.chars().any(char::is_control) {
            Some("must not hold control characters".to_string())
        } else {
            None
        };
        match why {
            Some(m) => Err(self.err(key, &v.span(), m)),
            None => Ok(s.clone()),
        }
    }

    fn labels(&self, p: &RawPlant, n: usize, from: &str) -> Result<Labels, ScenarioError> {
        let mut l = Labels::default_for(n);
        let list = |key: &str,
                    v: &Option<Spanned<Vec<Spanned<String>>>>,
                    out: &mut Vec<String>,
                    name: bool|
         -> Result<(), ScenarioError> {
            let Some(v) = v else { return Ok(()) };
            if v.get_ref().len() != n {
                return Err(self.err(
                    key,
                    &v.span(),
                    format!(
                        "has {} entries, expected {n} (one per state; n = {n} from {from})",
                        v.get_ref().len()
                    ),
                ));
            }
            for (i, x) in v.get_ref().iter().enumerate() {
                out[i] = self.label(&format!("{key}[{}]", i + 1), x, name)?;
            }
            Ok(())
        };
        list(
            "plant.state_names",
            &p.state_names,
            &mut l.state_names,
            true,
        )?;
        list("plant.units", &p.units, &mut l.units, false)?;
        if let Some(v) = &p.input_name {
            l.input_name = self.label("plant.input_name", v, true)?;
        }
        if let Some(v) = &p.input_unit {
            l.input_unit = self.label("plant.input_unit", v, false)?;
        }
        Ok(l)
    }

    fn num(&self, key: &str, v: &SNum) -> Located<f64> {
        Located {
            value: *v.get_ref(),
            key: key.to_string(),
            span: v.span(),
        }
    }

    fn finite_positive(&self, key: &str, v: &SNum) -> Result<f64, ScenarioError> {
        crate::value::positive(*v.get_ref()).map_err(|e| self.err(key, &v.span(), e.to_string()))
    }

    /// A name from a fixed set: `parse` maps it, `what` and `expected` word the error.
    fn named<T>(
        &self,
        key: &str,
        v: &Spanned<String>,
        parse: fn(&str) -> Option<T>,
        what: &str,
        expected: &str,
    ) -> Result<T, ScenarioError> {
        parse(v.get_ref()).ok_or_else(|| {
            self.err(
                key,
                &v.span(),
                format!("unknown {what} '{}', expected {expected}", v.get_ref()),
            )
        })
    }
}

/// Phase one: reads `text` (named `file` in messages) into typed values.
pub fn parse(text: &str, file: &str) -> Result<Parsed, ScenarioError> {
    let cx = Ctx { file, text };
    let raw: Raw = toml::from_str(text).map_err(|e| {
        let span = e.span().unwrap_or(0..0);
        let mut key = key_at(text, span.start);
        let msg = e.message().trim().to_string();
        if let Some(rest) = msg.strip_prefix("missing field `")
            && let Some(field) = rest.split('`').next()
        {
            key = if key.is_empty() {
                field.to_string()
            } else {
                format!("{key}.{field}")
            };
        }
        cx.err(key, &span, msg)
    })?;
    let name = raw
        .name
        .as_ref()
        .map(|s| s.get_ref().clone())
        .unwrap_or_else(|| {
            std::path::Path::new(file)
                .file_stem()
                .map_or("scenario".into(), |s| s.to_string_lossy().into_owned())
        });

    let plant_raw = raw.plant.get_ref();
    let constants: Vec<(String, f64)> = match &plant_raw.constants {
        None => Vec::new(),
        Some(c) => {
            let mut out = Vec::new();
            for (k, v) in c.get_ref() {
                let key = format!("plant.constants.{k}");
                if !v.get_ref().is_finite() {
                    return Err(cx.err(
                        key,
                        &v.span(),
                        format!("must be a finite number, got {}", v.get_ref()),
                    ));
                }
                let reserved = ExprPlant::variable_names(crate::scalar::MAX_ORDER)
                    .iter()
                    .any(|n| n == k)
                    || k == "pi"
                    || k == "e";
                if reserved {
                    return Err(cx.err(
                        key,
                        &v.span(),
                        format!("'{k}' is reserved (a variable or built-in constant)"),
                    ));
                }
                out.push((k.clone(), *v.get_ref()));
            }
            out
        }
    };
    let (plant, plant_source, n, from) = match (&plant_raw.builtin, &plant_raw.f) {
        (Some(_), Some(f)) => {
            return Err(cx.err(
                "plant.f",
                &f.span(),
                "plant.builtin and plant.f are mutually exclusive: give one",
            ));
        }
        (None, None) => {
            return Err(cx.err(
                "plant",
                &raw.plant.span(),
                "needs either builtin = \"paper-example-1\" | \"paper-example-2\" or f = [...]",
            ));
        }
        (Some(b), None) => {
            let Some(p) = PlantModel::builtin(b.get_ref()) else {
                return Err(cx.err(
                    "plant.builtin",
                    &b.span(),
                    format!(
                        "unknown built-in plant '{}', expected one of: {}",
                        b.get_ref(),
                        PlantModel::BUILTINS.join(", ")
                    ),
                ));
            };
            if let Some(d) = &plant_raw.disturbance {
                return Err(cx.err(
                    "plant.disturbance",
                    &d.span(),
                    "a built-in plant has its own disturbance; use f = [...] to give another",
                ));
            }
            let n = p.order();
            (
                p,
                PlantSource::Builtin(b.get_ref().clone()),
                n,
                "plant.builtin".to_string(),
            )
        }
        (None, Some(f)) => {
            let rows: Vec<String> = f.get_ref().iter().map(|s| s.get_ref().clone()).collect();
            let n = rows.len();
            if !(2..=crate::scalar::MAX_ORDER).contains(&n) {
                return Err(cx.err(
                    "plant.f",
                    &f.span(),
                    format!(
                        "has {n} rows; the controller handles orders 2..={}",
                        crate::scalar::MAX_ORDER
                    ),
                ));
            }
            let dist: Vec<String> = match &plant_raw.disturbance {
                None => Vec::new(),
                Some(d) => {
                    if d.get_ref().len() != n {
                        return Err(cx.err(
                            "plant.disturbance",
                            &d.span(),
                            format!(
                                "has {} entries, expected {n} (one per row of plant.f)",
                                d.get_ref().len()
                            ),
                        ));
                    }
                    d.get_ref().iter().map(|s| s.get_ref().clone()).collect()
                }
            };
            let p = ExprPlant::new(&rows, &dist, &constants).map_err(|e| {
                let list = if e.list == "f" {
                    f
                } else {
                    plant_raw.disturbance.as_ref().expect("parsed")
                };
                let item = &list.get_ref()[e.row];
                // Column inside the string: the string starts one character after its quote.
                let (line, col) = line_col(text, item.span().start);
                ScenarioError {
                    file: file.to_string(),
                    key: format!("plant.{}[{}]", e.list, e.row + 1),
                    line,
                    column: col + e.error.column,
                    message: e.error.message.clone(),
                    expr_column: Some(e.error.column),
                }
            })?;
            (
                PlantModel::Expression(p),
                PlantSource::Expressions {
                    f: rows,
                    disturbance: dist,
                },
                n,
                "plant.f".to_string(),
            )
        }
    };

    let yraw = &raw.reference.get_ref().y;
    let reference = ExprReference::new(yraw.get_ref(), &constants).map_err(|e| {
        let (line, col) = line_col(text, yraw.span().start);
        ScenarioError {
            file: file.to_string(),
            key: "reference.y".into(),
            line,
            column: col + e.column,
            message: e.message.clone(),
            expr_column: Some(e.column),
        }
    })?;

    let initial_state = cx.vec("plant.initial_state", &plant_raw.initial_state, n, &from)?;
    let labels = cx.labels(plant_raw, n, &from)?;
    let k_c = cx.vec("constraints.k", &raw.constraints.get_ref().k, n, &from)?;
    let perf = raw.performance.get_ref();
    let c = raw.controller.get_ref();
    let direction = match &c.direction {
        None => Direction::Positive,
        Some(d) => match d.get_ref().as_str() {
            "positive" => Direction::Positive,
            "negative" => Direction::Negative,
            "unknown" => Direction::Unknown,
            other => {
                return Err(cx.err(
                    "controller.direction",
                    &d.span(),
                    format!("unknown direction '{other}', expected \"positive\", \"negative\" or \"unknown\""),
                ));
            }
        },
    };
    let gains = [
        cx.vec("controller.k", &c.k, n, &from)?,
        cx.vec("controller.a", &c.a, n, &from)?,
        cx.vec("controller.beta", &c.beta, n, &from)?,
        cx.vec("controller.sigma", &c.sigma, n, &from)?,
    ];
    let theta0 = cx.vec("controller.theta0", &c.theta0, n, &from)?;
    let zeta0 = match (&c.zeta0, direction) {
        (Some(z), Direction::Unknown) => Some(cx.num("controller.zeta0", z)),
        (Some(z), _) => {
            return Err(cx.err(
                "controller.zeta0",
                &z.span(),
                "zeta0 is only used with direction = \"unknown\" (the Nussbaum controller); remove it or set the direction",
            ));
        }
        (None, _) => None,
    };
    let fuzzy = match &c.fuzzy {
        None => FuzzyChoice::Uniform(5),
        Some(fz) => {
            let fz_ref = fz.get_ref();
            match (&fz_ref.centers_per_state, &fz_ref.centers, &fz_ref.widths) {
                (Some(p), None, None) => {
                    let v = *p.get_ref();
                    if !(1..=100).contains(&v) {
                        return Err(cx.err(
                            "controller.fuzzy.centers_per_state",
                            &p.span(),
                            format!("must be an integer from 1 to 100, got {v}"),
                        ));
                    }
                    FuzzyChoice::Uniform(v as usize)
                }
                (None, None, None) => FuzzyChoice::Uniform(5),
                (None, Some(centers), Some(widths)) => {
                    let cs = centers.get_ref();
                    if cs.len() != n {
                        return Err(cx.err(
                            "controller.fuzzy.centers",
                            &centers.span(),
                            format!(
                                "has {} rows, expected {n} (one list of centres per state)",
                                cs.len()
                            ),
                        ));
                    }
                    for (i, row) in cs.iter().enumerate() {
                        if row.is_empty() || row.iter().any(|v| !v.is_finite()) {
                            return Err(cx.err(
                                format!("controller.fuzzy.centers[{}]", i + 1),
                                &centers.span(),
                                "must be a non-empty list of finite numbers",
                            ));
                        }
                    }
                    let w = cx.vec("controller.fuzzy.widths", widths, n, &from)?;
                    for l in &w {
                        if let Err(e) = crate::value::positive(l.value) {
                            return Err(cx.err(&l.key, &l.span, e.to_string()));
                        }
                    }
                    FuzzyChoice::Explicit(cs.clone(), w.iter().map(|l| l.value).collect())
                }
                _ => {
                    return Err(cx.err(
                        "controller.fuzzy",
                        &fz.span(),
                        "give either centers_per_state, or both centers and widths",
                    ));
                }
            }
        }
    };

    let mut options = SimulationOptions::default();
    let mut evaluator = crate::Evaluator::Auto;
    if let Some(s) = &raw.simulation {
        if let Some(v) = &s.t_end {
            options.t_end = cx.finite_positive("simulation.t_end", v)?;
        }
        if let Some(v) = &s.output_step {
            options.output_step = cx.finite_positive("simulation.output_step", v)?;
        }
        if let Some(v) = &s.rtol {
            options.rtol = cx.finite_positive("simulation.rtol", v)?;
        }
        if let Some(v) = &s.atol {
            options.atol = cx.finite_positive("simulation.atol", v)?;
        }
        if let Some(v) = &s.newton_tolerance {
            options.newton_tolerance = cx.finite_positive("simulation.newton_tolerance", v)?;
        }
        if let Some(v) = &s.max_steps {
            if *v.get_ref() < 1 {
                return Err(cx.err(
                    "simulation.max_steps",
                    &v.span(),
                    format!("must be a positive integer, got {}", v.get_ref()),
                ));
            }
            options.max_steps = *v.get_ref() as usize;
        }
        if let Some(m) = &s.method {
            options.method = cx.named(
                "simulation.method",
                m,
                Method::from_name,
                "method",
                "\"radau5\", \"bdf\", \"tr-bdf2\" or \"esdirk34\"",
            )?;
            if !options.method.available() {
                return Err(cx.err(
                    "simulation.method",
                    &m.span(),
                    format!(
                        "\"{}\" is one of diffsol's methods: it needs ftafc built with the `diffsol` cargo feature (cargo build --release --features ftafc/diffsol); this build has \"radau5\"",
                        m.get_ref()
                    ),
                ));
            }
        }
        if let Some(c) = &s.coordinates {
            options.coordinates = cx.named(
                "simulation.coordinates",
                c,
                Coordinates::from_name,
                "coordinates",
                "\"error\" or \"state\"",
            )?;
        }
        if let Some(e) = &s.evaluator {
            evaluator = cx.named(
                "simulation.evaluator",
                e,
                crate::controller::design::Evaluator::from_name,
                "evaluator",
                "\"auto\", \"engine\" or \"nested\"",
            )?;
        }
        if let Some(v) = &s.rtol
            && options.rtol < crate::sim::closed_loop::MIN_RTOL
        {
            return Err(cx.err(
                "simulation.rtol",
                &v.span(),
                format!(
                    "rtol = {:e} is below machine precision (at least {:e})",
                    options.rtol,
                    crate::sim::closed_loop::MIN_RTOL
                ),
            ));
        }
        // The same limit as the simulation, on the values in force (defaults included),
        // blamed on the key of the file that sets it.
        if options.output_rows() > crate::sim::closed_loop::MAX_ROWS {
            let (key, span) = match (&s.output_step, &s.t_end) {
                (Some(os), _) => ("simulation.output_step", os.span()),
                (None, Some(te)) => ("simulation.t_end", te.span()),
                (None, None) => unreachable!("the defaults give 4000 rows"),
            };
            return Err(cx.err(
                key,
                &span,
                format!(
                    "gives more than {:e} rows (t_end = {} s, output_step = {} s)",
                    crate::sim::closed_loop::MAX_ROWS,
                    options.t_end,
                    options.output_step
                ),
            ));
        }
    }
    if let Some(imp) = &raw.implementation {
        options.implementation = implementation(&cx, imp, n, options.t_end)?;
    }
    let u_range = match raw.check.as_ref().and_then(|c| c.u_range.as_ref()) {
        None => None,
        Some(r) => {
            let v = r.get_ref();
            let ok = v.len() == 2
                && v.iter().all(|x| x.get_ref().is_finite())
                && v[0].get_ref() < v[1].get_ref()
                && (v[1].get_ref() - v[0].get_ref()).is_finite();
            if !ok {
                return Err(cx.err(
                    "check.u_range",
                    &r.span(),
                    "must be [low, high] with finite low < high (and a finite width high - low)",
                ));
            }
            Some([*v[0].get_ref(), *v[1].get_ref()])
        }
    };

    Ok(Parsed {
        file: file.to_string(),
        text: text.to_string(),
        name,
        n,
        plant,
        plant_source,
        constants,
        reference: ReferenceModel::Expression(reference),
        reference_source: yraw.get_ref().clone(),
        initial_state,
        labels,
        k_c,
        lambda: cx.num("performance.lambda", &perf.lambda),
        mu0: cx.num("performance.mu0", &perf.mu0),
        mu_t0: cx.num("performance.mu_t0", &perf.mu_t0),
        tau: cx.num("performance.tau", &perf.tau),
        direction,
        gains,
        theta0,
        zeta0,
        fuzzy,
        evaluator,
        options,
        u_range,
        feasibility: raw.feasibility.clone().unwrap_or_default(),
    })
}

/// How fast the Nussbaum argument leaves `zeta0`: at the initial rate `zeta'(0)`, the time to
/// the overflow of `exp(zeta^2)`; a warning when that is under 1 % of `T0` (the gain then swings
/// through `exp(zeta^2)` within the first milliseconds and the run stops).
fn nussbaum_start(
    p: &Parsed,
    z: &Located<f64>,
    o: &crate::controller::ControllerOutput,
    t0: f64,
) -> CheckLine {
    let limit = crate::law::nussbaum::max_abs_zeta();
    let rate = o.zeta_dot;
    let reach = if rate == 0.0 {
        f64::INFINITY
    } else {
        (limit - z.value.abs()).max(0.0) / rate.abs()
    };
    let msg = format!(
        "zeta(0) = {}, zeta'(0) = {rate:.4e}, N(zeta0) = {:.4e}, u(0) = {:.4e}: at that rate |zeta| reaches the overflow limit {limit:.3} of exp(zeta^2) in {reach:.3e} s",
        z.value, o.nussbaum, o.u
    );
    if reach < 0.01 * t0 {
        p.line(
            Status::Warn,
            "nussbaum_start",
            Some(z),
            "controller.zeta0",
            format!("{msg} (under 1 % of T0 = {t0:.3} s): the first evaluation drives the Nussbaum gain to blow up; reduce the initial error or the gains, or choose zeta0 where N(zeta0) has the right sign for the plant"),
        )
    } else {
        p.line(
            Status::Pass,
            "nussbaum_start",
            Some(z),
            "controller.zeta0",
            msg,
        )
    }
}

/// The `[implementation]` table (SPEC §5b): `None` when it is empty.
fn implementation(
    cx: &Ctx<'_>,
    raw: &Spanned<RawImplementation>,
    n: usize,
    t_end: f64,
) -> Result<Option<Implementation>, ScenarioError> {
    let r = raw.get_ref();
    let mut spans: Vec<(String, Range<usize>)> = Vec::new();
    let mut num = |key: &str, v: &Option<SNum>| {
        v.as_ref().map(|v| {
            spans.push((key.to_string(), v.span()));
            *v.get_ref()
        })
    };
    let u_min = num("u_min", &r.u_min);
    let u_max = num("u_max", &r.u_max);
    let u_rate = num("u_rate", &r.u_rate);
    let sample_time = num("sample_time", &r.sample_time);
    let mut vec = |key: &str, v: &Option<SVec>| {
        v.as_ref().map(|v| {
            spans.push((key.to_string(), v.span()));
            for (i, x) in v.get_ref().iter().enumerate() {
                spans.push((format!("{key}[{}]", i + 1), x.span()));
            }
            v.get_ref()
                .iter()
                .map(|x| *x.get_ref())
                .collect::<Vec<f64>>()
        })
    };
    let noise_std = vec("noise_std", &r.noise_std);
    let quantization = vec("quantization", &r.quantization);
    let noise_seed = match &r.noise_seed {
        None => crate::sim::implementation::DEFAULT_NOISE_SEED,
        Some(v) if *v.get_ref() >= 0 => *v.get_ref() as u64,
        Some(v) => {
            return Err(cx.err(
                "implementation.noise_seed",
                &v.span(),
                format!("must be an integer >= 0, got {}", v.get_ref()),
            ));
        }
    };
    let delay = match &r.delay {
        None => Delay::None,
        Some(v) => match v.get_ref() {
            toml::Value::Integer(0) => Delay::None,
            toml::Value::Float(x) if *x == 0.0 => Delay::None,
            toml::Value::String(s) if s == "one-sample" => Delay::OneSample,
            toml::Value::String(s) if s == "0" || s == "none" => Delay::None,
            other => {
                return Err(cx.err(
                    "implementation.delay",
                    &v.span(),
                    format!("must be 0 or \"one-sample\", got {other}"),
                ));
            }
        },
    };
    let Some(sample_time) = sample_time else {
        let given = r.u_min.is_some()
            || r.u_max.is_some()
            || r.u_rate.is_some()
            || r.noise_std.is_some()
            || r.noise_seed.is_some()
            || r.delay.is_some()
            || r.quantization.is_some();
        if given {
            return Err(cx.err(
                "implementation.sample_time",
                &raw.span(),
                "is required when [implementation] sets anything (the limits, noise and delay act on a sampled controller)",
            ));
        }
        return Ok(None);
    };
    let imp = Implementation {
        sample_time,
        u_min,
        u_max,
        u_rate,
        noise_std,
        noise_seed,
        delay,
        quantization,
    };
    imp.validate(n, t_end).map_err(|e| {
        let span = spans
            .iter()
            .find(|(k, _)| *k == e.key)
            .map_or(raw.span(), |(_, s)| s.clone());
        cx.err(format!("implementation.{}", e.key), &span, e.message)
    })?;
    Ok(Some(imp))
}

/// Outcome of one check.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// The rule holds.
    Pass,
    /// A sufficient condition fails or a risk is noted; the run may still work.
    Warn,
    /// The rule is broken: the scenario is refused.
    Fail,
}

impl Status {
    /// `pass`, `warn`, `fail`.
    pub fn name(self) -> &'static str {
        match self {
            Status::Pass => "pass",
            Status::Warn => "warn",
            Status::Fail => "fail",
        }
    }
}

/// One line of `ftafc check`.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckLine {
    /// Pass, warn or fail.
    pub status: Status,
    /// Short rule name.
    pub rule: &'static str,
    /// Key path concerned (may be empty).
    pub key: String,
    /// 1-based line and column in the file, when the rule concerns one value.
    pub location: Option<(usize, usize)>,
    /// Explanation with the numbers.
    pub message: String,
}

impl Parsed {
    fn line(
        &self,
        status: Status,
        rule: &'static str,
        at: Option<&Located<f64>>,
        key: &str,
        message: String,
    ) -> CheckLine {
        CheckLine {
            status,
            rule,
            key: at.map_or(key.to_string(), |l| l.key.clone()),
            location: at.map(|l| line_col(&self.text, l.span.start)),
            message,
        }
    }

    /// The first failed check as an error.
    fn error_of(&self, c: &CheckLine) -> ScenarioError {
        let (line, column) = c.location.unwrap_or((1, 1));
        ScenarioError {
            file: self.file.clone(),
            key: c.key.clone(),
            line,
            column,
            message: c.message.clone(),
            expr_column: None,
        }
    }

    fn design(&self) -> Option<Design> {
        let v = |x: &[Located<f64>]| x.iter().map(|l| l.value).collect::<Vec<f64>>();
        let mut b = Design::builder(self.n)
            .performance(
                self.lambda.value,
                self.mu0.value,
                self.mu_t0.value,
                self.tau.value,
            )
            .constraints(&v(&self.k_c))
            .gains(&v(&self.gains[0]))
            .a(&v(&self.gains[1]))
            .beta(&v(&self.gains[2]))
            .sigma(&v(&self.gains[3]))
            .direction(self.direction);
        b = match &self.fuzzy {
            FuzzyChoice::Uniform(p) => b.centers_per_state(*p),
            FuzzyChoice::Explicit(c, w) => b.fuzzy_explicit(c.clone(), w.clone()),
        };
        b.build().ok().map(|d| d.with_evaluator(self.evaluator))
    }
}

/// Phase two: the checks of SPEC §7, one line each, in a fixed order.
pub fn rules(p: &Parsed) -> Vec<CheckLine> {
    use Status::*;
    let mut out = Vec::new();
    let n = p.n;
    // lambda in (0, 1/n)
    let l = &p.lambda;
    let bound = 1.0 / n as f64;
    out.push(if l.value.is_finite() && l.value > 0.0 && l.value < bound {
        p.line(
            Pass,
            "lambda",
            Some(l),
            "",
            format!(
                "lambda = {} lies in (0, 1/n) = (0, {})",
                l.value,
                fmt_short(bound)
            ),
        )
    } else {
        p.line(
            Fail,
            "lambda",
            Some(l),
            "",
            format!(
                "lambda = {} must lie in (0, 1/n) = (0, {}) for n = {n}",
                l.value,
                fmt_short(bound)
            ),
        )
    });
    for (rule, v) in [("mu0", &p.mu0), ("mu_t0", &p.mu_t0), ("tau", &p.tau)] {
        out.push(if crate::value::is_positive(v.value) {
            p.line(Pass, rule, Some(v), "", format!("{rule} = {} > 0", v.value))
        } else {
            p.line(
                Fail,
                rule,
                Some(v),
                "",
                format!("{rule} = {} must be a positive finite number", v.value),
            )
        });
    }
    let positive_all = |rule: &'static str,
                        name: &str,
                        vals: &[Located<f64>],
                        out: &mut Vec<CheckLine>| {
        match vals
            .iter()
            .find_map(|l| crate::value::positive(l.value).err().map(|e| (l, e)))
        {
            Some((bad, e)) => out.push(p.line(Fail, rule, Some(bad), "", e.to_string())),
            None => out.push(p.line(
                Pass,
                rule,
                None,
                &vals[0].key.replace("[1]", ""),
                format!("every {name} > 0"),
            )),
        }
    };
    positive_all("k_c", "k_ci", &p.k_c, &mut out);
    positive_all("K", "K_i", &p.gains[0], &mut out);
    positive_all("a", "a_i", &p.gains[1], &mut out);
    positive_all("beta", "beta_i", &p.gains[2], &mut out);
    positive_all("sigma", "sigma_i", &p.gains[3], &mut out);
    match p
        .theta0
        .iter()
        .find(|l| !(l.value.is_finite() && l.value >= 0.0))
    {
        Some(bad) => out.push(p.line(
            Fail,
            "theta0",
            Some(bad),
            "",
            format!(
                "thetahat(0) must be a finite number >= 0, got {}",
                bad.value
            ),
        )),
        None => out.push(p.line(
            Pass,
            "theta0",
            None,
            "controller.theta0",
            "every thetahat_i(0) >= 0".into(),
        )),
    }
    if let Some(z) = &p.zeta0 {
        out.push(
            if z.value.is_finite() && z.value.abs() <= crate::law::nussbaum::max_abs_zeta() {
                p.line(
                    Pass,
                    "zeta0",
                    Some(z),
                    "",
                    format!("zeta0 = {} is finite", z.value),
                )
            } else {
                p.line(
                    Fail,
                    "zeta0",
                    Some(z),
                    "",
                    format!(
                        "zeta0 = {} must be finite with exp(zeta0^2) in f64",
                        z.value
                    ),
                )
            },
        );
    }
    // Initial state inside the constraints.
    let mut x_ok = true;
    for (i, (x, k)) in p.initial_state.iter().zip(&p.k_c).enumerate() {
        if !(x.value.is_finite() && x.value.abs() < k.value) {
            x_ok = false;
            out.push(p.line(
                Fail,
                "initial_state",
                Some(x),
                "",
                format!(
                    "|x{}(0)| = {} must be below k_c{} = {}",
                    i + 1,
                    x.value.abs(),
                    i + 1,
                    k.value
                ),
            ));
            break;
        }
    }
    if x_ok {
        out.push(p.line(
            Pass,
            "initial_state",
            None,
            "plant.initial_state",
            "every |x_i(0)| < k_ci".into(),
        ));
    }
    // Funnel at t = 0.
    let mut yd = [0.0; crate::scalar::MAX_ORDER + 1];
    p.reference.derivatives(0.0, &mut yd[..n + 1]);
    let mu_at0 = p.mu_t0.value + p.mu0.value;
    let z1 = p.initial_state[0].value - yd[0];
    let funnel_ok = z1.is_finite() && z1.abs() < mu_at0;
    out.push(if funnel_ok {
        p.line(
            Pass,
            "funnel",
            None,
            "plant.initial_state[1]",
            format!("|z1(0)| = {:.6} < mu(0) = {mu_at0}", z1.abs()),
        )
    } else {
        p.line(
            Fail,
            "funnel",
            Some(&p.initial_state[0]),
            "",
            format!(
                "|z1(0)| = |x1(0) - y_d(0)| = {} must be below mu(0) = mu0 + mu_t0 = {mu_at0}",
                z1.abs()
            ),
        )
    });
    // Virtual controls at t = 0 (needs a valid design).
    let any_fail = out.iter().any(|c| c.status == Fail);
    if let (false, Some(d)) = (any_fail, p.design()) {
        {
            let theta: Vec<f64> = p.theta0.iter().map(|l| l.value).collect();
            let x0: Vec<f64> = p.initial_state.iter().map(|l| l.value).collect();
            let st = ControllerState::from_raw(&theta, p.zeta0.as_ref().map_or(0.0, |z| z.value));
            match d.check_initial(&x0, &yd[..n + 1], &st) {
                Ok(o) => {
                    let worst = o
                        .alpha()
                        .iter()
                        .enumerate()
                        .map(|(i, a)| {
                            format!(
                                "|alpha{}(0)| = {:.6} < k_c{} = {}",
                                i + 1,
                                a.abs(),
                                i + 2,
                                d.k_c()[i + 1]
                            )
                        })
                        .collect::<Vec<_>>()
                        .join(", ");
                    out.push(p.line(Pass, "virtual_controls", None, "constraints.k", worst));
                    if d.direction() == Direction::Unknown
                        && let Some(z) = &p.zeta0
                    {
                        out.push(nussbaum_start(p, z, &o, d.performance().t0()));
                    }
                }
                Err(e) => {
                    let at = match &e {
                        crate::controller::design::DesignError::InitialVirtualControl {
                            next,
                            ..
                        } => Some(&p.k_c[next - 1]),
                        // The controller fails at the initial point: name that point.
                        _ => p.initial_state.first(),
                    };
                    out.push(p.line(Fail, "virtual_controls", at, "controller", e.to_string()));
                }
            }
        }
    }
    // Paper's sufficient condition A0 + mu(0) < k_c1.
    let a = crate::analysis::assumptions::reference_bounds(&p.reference, p.options.t_end, 0);
    let kc1 = p.k_c[0].value;
    out.push(if a[0] + mu_at0 < kc1 {
        p.line(Pass, "sufficient_x1", None, "constraints.k[1]", format!("A0 + mu(0) = {:.6} < k_c1 = {kc1}", a[0] + mu_at0))
    } else {
        p.line(
            Warn,
            "sufficient_x1",
            Some(&p.k_c[0]),
            "",
            format!(
                "A0 + mu(0) = {} + {} = {} >= k_c1 = {kc1}: the paper's sufficient condition for |x1| < k_c1 fails (the run may still respect the constraint)",
                fmt_short(a[0]),
                fmt_short(mu_at0),
                fmt_short(a[0] + mu_at0)
            ),
        )
    });
    out
}

fn fmt_short(v: f64) -> String {
    let s = format!("{v:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

/// Both phases: a scenario ready to run, or the first error.
pub fn load(text: &str, file: &str) -> Result<Scenario, ScenarioError> {
    let p = parse(text, file)?;
    finish(p)
}

/// Applies [`rules`] to a parsed scenario and builds it.
pub fn finish(p: Parsed) -> Result<Scenario, ScenarioError> {
    let checks = rules(&p);
    if let Some(bad) = checks.iter().find(|c| c.status == Status::Fail) {
        return Err(p.error_of(bad));
    }
    build(p)
}

/// Builds a parsed scenario whose [`rules`] have passed.
fn build(p: Parsed) -> Result<Scenario, ScenarioError> {
    let design = p.design().ok_or_else(|| ScenarioError {
        file: p.file.clone(),
        key: "controller".into(),
        line: 1,
        column: 1,
        message: "design rejected".into(),
        expr_column: None,
    })?;
    let theta: Vec<f64> = p.theta0.iter().map(|l| l.value).collect();
    let state0 = ControllerState::from_raw(&theta, p.zeta0.as_ref().map_or(0.0, |z| z.value));
    Ok(Scenario {
        name: p.name,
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
    })
}

/// The checks of `ftafc check` that can fail beyond the rules of [`load`]: Assumption 1 on the
/// constraint box, and the representability of the gains on the ideal manifold (the same
/// criterion as [`conditioning_checks`], without its bisection for a better `mu_t0`). Empty when
/// nothing fails; `ftafc run` refuses a design with a failed line unless forced.
pub fn failed_checks(p: &Parsed, s: &Scenario) -> Vec<CheckLine> {
    let mut out: Vec<CheckLine> = assumption_checks(p)
        .into_iter()
        .filter(|c| c.status == Status::Fail)
        .collect();
    if let Some(rounding) = crate::analysis::conditioning::worst_rounding(
        &s.design,
        &s.plant,
        &s.reference,
        &s.state0,
        s.options.t_end,
        FAILED_CHECK_POINTS,
    ) && rounding > 1.0
    {
        out.push(CheckLine {
            status: Status::Fail,
            rule: "conditioning",
            key: "performance.mu_t0".into(),
            location: None,
            message: format!(
                "the gains exceed what f64 represents on the ideal manifold (one ulp of x moves u by {rounding:.1e}); `ftafc check` bisects for the smallest mu_t0 that brings it back"
            ),
        });
    }
    out
}

/// Points of the ideal manifold at which [`failed_checks`] tests the gains.
pub const FAILED_CHECK_POINTS: usize = 40;

/// Default relative margin of `ftafc feasibility`: the gains keep `sup |alpha_{i-1}|` at or
/// below `0.95 k_ci`.
pub const DEFAULT_FEASIBILITY_MARGIN: f64 = 0.05;

/// Default box for `u` in the assumption check when `check.u_range` is not given.
pub const DEFAULT_U_RANGE: [f64; 2] = [-100.0, 100.0];

/// Points sampled in the box by the assumption check (plus every corner).
pub const ASSUMPTION_SAMPLES: usize = 4096;

/// The assumption check of `ftafc check`: the range of every control gain `g_i` on the
/// constraint box (SPEC §1, Assumption 1), what it says about the control direction, and the
/// reference bounds `A_j`.
pub fn assumption_checks(p: &Parsed) -> Vec<CheckLine> {
    use crate::analysis::assumptions::{Sign, control_gains, reference_bounds};
    use Status::*;
    let n = p.n;
    let kc: Vec<f64> = p.k_c.iter().map(|l| l.value).collect();
    let mut out = Vec::new();
    if !kc.iter().all(|k| crate::value::is_positive(*k)) {
        return out;
    }
    let u_range = p.u_range.unwrap_or(DEFAULT_U_RANGE);
    let gains = control_gains(&p.plant, &kc, u_range, p.options.t_end, ASSUMPTION_SAMPLES);
    let rel = 1e-6;
    for g in &gains {
        let i = g.index;
        let what = if i < n {
            format!("g{i} = df{i}/dx{}", i + 1)
        } else {
            format!("g{i} = df{i}/du")
        };
        let range = format!(
            "{what} in [{:.6e}, {:.6e}] over {} points of |x_i| < k_ci{}",
            g.min,
            g.max,
            g.samples,
            if i == n {
                format!(", u in [{}, {}]", u_range[0], u_range[1])
            } else {
                String::new()
            }
        );
        let nf = if g.non_finite > 0 {
            format!("; not finite at {} points", g.non_finite)
        } else {
            String::new()
        };
        let sign = if g.samples == 0 {
            Sign::Either
        } else {
            g.sign(rel)
        };
        let rule = if i < n {
            "assumption_g"
        } else {
            "assumption_gn"
        };
        let line = if i < n {
            match sign {
                Sign::Positive => p.line(
                    if nf.is_empty() { Pass } else { Warn },
                    rule,
                    None,
                    "plant",
                    format!("{range}: positive{nf}"),
                ),
                Sign::NearZero => p.line(
                    Warn,
                    rule,
                    None,
                    "plant",
                    format!(
                        "{range}: comes within {rel:e} (relative) of zero at t = {}, x = {:?}{nf}",
                        g.min_abs_at.0, g.min_abs_at.1
                    ),
                ),
                Sign::Negative | Sign::Either => p.line(
                    Fail,
                    rule,
                    None,
                    "plant",
                    format!("{range}: Assumption 1 needs g{i} > 0 on the box{nf}"),
                ),
            }
        } else {
            let dir = p.direction;
            let observed = match sign {
                Sign::Positive => "positive (direction \"positive\")",
                Sign::Negative => "negative (direction \"negative\")",
                Sign::NearZero => "approaches 0 (or vanishes): control authority is lost there",
                Sign::Either => {
                    "of either sign (use direction \"unknown\", the Nussbaum controller)"
                }
            };
            let contradicts = match (sign, dir) {
                (_, Direction::Unknown) => false,
                (Sign::Positive, Direction::Positive) | (Sign::Negative, Direction::Negative) => {
                    false
                }
                (Sign::NearZero, Direction::Positive) => g.min < -g.tolerance(rel),
                (Sign::NearZero, Direction::Negative) => g.max > g.tolerance(rel),
                _ => true,
            };
            let near = if sign == Sign::NearZero {
                format!(
                    " (min |g{i}| = {:.3e} at t = {}, x = {:?}, u = {})",
                    g.min_abs, g.min_abs_at.0, g.min_abs_at.1, g.min_abs_at.2
                )
            } else {
                String::new()
            };
            let msg = format!(
                "{range}: {observed}{near}; the file says direction = \"{}\"{nf}",
                dir.name()
            );
            if contradicts {
                p.line(
                    Fail,
                    rule,
                    None,
                    "controller.direction",
                    format!("{msg}, which contradicts it"),
                )
            } else if sign == Sign::NearZero || !nf.is_empty() {
                p.line(Warn, rule, None, "controller.direction", msg)
            } else {
                p.line(Pass, rule, None, "controller.direction", msg)
            }
        };
        out.push(line);
    }
    let a = reference_bounds(&p.reference, p.options.t_end, n);
    let list: Vec<String> = a
        .iter()
        .enumerate()
        .map(|(j, v)| format!("A{j} = {}", fmt_short(*v)))
        .collect();
    out.push(p.line(
        Pass,
        "reference_bounds",
        None,
        "reference.y",
        format!("sup |y_d^(j)| over [0, t_end]: {}", list.join(", ")),
    ));
    out
}

/// The conditioning lines of `ftafc check`: stiffness and `du/dx` along the
/// reference on the ideal manifold, their growth with `1/mu`, and a suggested `mu_t0`.
pub fn conditioning_checks(
    s: &Scenario,
) -> (Vec<CheckLine>, Vec<crate::analysis::conditioning::Point>) {
    use crate::analysis::conditioning::{
        F64_LIMIT, SAMPLED_LIMIT, along_reference, growth_exponent, suggest_mu_t0, worst,
    };
    use Status::*;
    let line = |status, rule, message: String| CheckLine {
        status,
        rule,
        key: "performance.mu_t0".into(),
        location: None,
        message,
    };
    let mut out = Vec::new();
    let pts = match along_reference(
        &s.design,
        &s.plant,
        &s.reference,
        &s.state0,
        s.options.t_end,
    ) {
        Ok(p) => p,
        Err(crate::controller::FaultAt { t, fault: f }) => {
            out.push(line(
                Warn,
                "conditioning",
                format!("cannot evaluate the loop on the ideal manifold at t = {t}: {f}"),
            ));
            return (out, Vec::new());
        }
    };
    let (stiff, gain, rounding) = worst(&pts);
    let exp = growth_exponent(
        &s.design,
        &s.plant,
        &s.reference,
        &s.state0,
        s.options.t_end,
    )
    .map_or("n/a".to_string(), |e| format!("{e:.2}"));
    let summary = format!(
        "on the ideal manifold: max |eig(J)| = {stiff:.3e} /s, max |du/dx| = {gain:.3e}, eps*|x|*|du/dx| = {rounding:.2e}; stiffness ~ mu^{exp} after T0"
    );
    let suggestion = || {
        suggest_mu_t0(
            &s.design,
            &s.plant,
            &s.reference,
            &s.state0,
            s.options.t_end,
            F64_LIMIT,
        )
        .map_or("no mu_t0 up to 1e3*mu0 brings it back".to_string(), |m| {
            format!(
                "smallest mu_t0 under the limit (bisection): {}",
                fmt_short(m)
            )
        })
    };
    if rounding > 1.0 {
        out.push(line(Fail, "conditioning", format!("{summary}: the gains exceed what f64 represents (one ulp of x moves u by {rounding:.1e}); {}", suggestion())));
    } else if stiff > F64_LIMIT {
        out.push(line(
            Warn,
            "conditioning",
            format!(
                "{summary}: above {F64_LIMIT:e} /s an f64 integrator cannot follow; {}",
                suggestion()
            ),
        ));
    } else {
        out.push(line(
            Pass,
            "conditioning",
            format!(
                "{summary}: below the f64 integrator limit {F64_LIMIT:e} /s; {}",
                suggestion()
            ),
        ));
    }
    let bound = crate::analysis::conditioning::sample_period_bound(stiff);
    let at = pts
        .iter()
        .max_by(|a, b| a.stiffness.total_cmp(&b.stiffness))
        .map_or(0.0, |p| p.t);
    let estimate = format!(
        "largest sample period Ts < 2 / max|eig(J)| = {bound:.3e} s ({:.3e} Hz) on the ideal manifold (fastest mode {stiff:.3e} /s at t = {at:.3} s; a first bound: `ftafc implementable` finds it with sampled runs)",
        1.0 / bound
    );
    match &s.options.implementation {
        Some(imp) if imp.sample_time > bound => out.push(CheckLine {
            status: Warn,
            rule: "sample_period",
            key: "implementation.sample_time".into(),
            location: None,
            message: format!(
                "{estimate}: implementation.sample_time = {} s is beyond it; expect the funnel or the constraints to be lost",
                imp.sample_time
            ),
        }),
        Some(imp) => out.push(CheckLine {
            status: Pass,
            rule: "sample_period",
            key: "implementation.sample_time".into(),
            location: None,
            message: format!("{estimate}: implementation.sample_time = {} s is within it", imp.sample_time),
        }),
        None if stiff > SAMPLED_LIMIT => out.push(line(
            Warn,
            "sample_period",
            format!("{estimate}: a controller sampled at 1 kHz cannot follow"),
        )),
        None => out.push(line(Pass, "sample_period", format!("{estimate}: a 1 kHz sampled controller can follow"))),
    }
    (out, pts)
}

/// Every line of `ftafc check` for a scenario text, in order: the rules of SPEC §7, the
/// assumption checks, then (when no rule fails) the conditioning checks. A line without a
/// place of its own is placed at its key. `Err` when the text does not parse.
pub fn check(text: &str, file: &str) -> Result<Vec<CheckLine>, ScenarioError> {
    let parsed = parse(text, file)?;
    let mut lines = rules(&parsed);
    lines.extend(assumption_checks(&parsed));
    // The rules have run: build the scenario without running them again.
    if !lines.iter().any(|l| l.status == Status::Fail)
        && let Ok(scn) = build(parsed)
    {
        lines.extend(conditioning_checks(&scn).0);
    }
    for l in &mut lines {
        place(text, l);
    }
    Ok(lines)
}

/// Places a check line without a place of its own at its key (`plant.f` for the plant).
pub fn place(text: &str, l: &mut CheckLine) {
    if l.location.is_none() {
        let key = if l.key == "plant" {
            "plant.f"
        } else {
            l.key.as_str()
        };
        l.location = locate_key(text, key);
    }
}

/// The 1-based line and column of `key` (`"feasibility.k_bounds"`: a table and a key in it) in
/// `text`, for errors found after parsing.
pub fn locate_key(text: &str, key: &str) -> Option<(usize, usize)> {
    let (table, name) = key.rsplit_once('.')?;
    let mut in_table = false;
    for (i, line) in text.lines().enumerate() {
        let l = line.trim_start();
        if l.starts_with('[') {
            in_table = l.trim_matches(|c| c == '[' || c == ']' || c == ' ') == table;
            continue;
        }
        if in_table
            && let Some(rest) = l.strip_prefix(name)
            && rest.trim_start().starts_with('=')
        {
            return Some((i + 1, line.len() - l.len() + 1));
        }
    }
    None
}

/// A value out of range at a dotted key, found after parsing (the caller locates the key in the
/// file with [`locate_key`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct KeyError {
    /// The dotted key (`feasibility.e_max`).
    pub key: String,
    /// What is wrong.
    pub message: String,
}

/// The set `Omega` and the search settings of `ftafc feasibility` from the `[feasibility]`
/// table and the defaults; a [`KeyError`] for an out-of-range value.
pub fn feasibility_setup(
    s: &Scenario,
) -> Result<
    (
        crate::analysis::feasibility::Omega,
        crate::analysis::feasibility::Settings,
        crate::analysis::feasibility::SimulateSettings,
    ),
    KeyError,
> {
    use crate::analysis::feasibility::{Settings, SimulateSettings, default_omega};
    let f = &s.feasibility;
    let n = s.design.order();
    let bad = |k: &str, m: String| KeyError {
        key: format!("feasibility.{k}"),
        message: m,
    };
    let positive = |k: &str, v: Option<f64>| -> Result<(), KeyError> {
        match v.map(crate::value::positive) {
            Some(Err(e)) => Err(bad(k, e.to_string())),
            _ => Ok(()),
        }
    };
    positive("e_max", f.e_max)?;
    positive("z_max", f.z_max)?;
    positive("theta_max", f.theta_max)?;
    positive("t_end", f.t_end)?;
    if let Some(m) = f.margin
        && !(m.is_finite() && (0.0..0.5).contains(&m))
    {
        return Err(bad("margin", format!("must lie in [0, 0.5), got {m}")));
    }
    if let Some(sp) = f.initial_state_spread
        && !(sp.is_finite() && (0.0..1.0).contains(&sp))
    {
        return Err(bad(
            "initial_state_spread",
            format!("must lie in [0, 1), got {sp}"),
        ));
    }
    let yd = match &f.yd_bounds {
        Some(v) => {
            if v.len() != n || v.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
                return Err(bad(
                    "yd_bounds",
                    format!("needs {n} finite numbers >= 0 (A_0..A_{})", n - 1),
                ));
            }
            v.clone()
        }
        None => crate::analysis::assumptions::reference_bounds(&s.reference, s.options.t_end, n)
            [..n]
            .to_vec(),
    };
    let mut om = default_omega(&s.design, yd, s.state0.theta());
    if let Some(v) = f.e_max {
        om.e_max = v;
    }
    if let Some(v) = f.z_max {
        om.z_max = v;
    }
    if let Some(v) = f.theta_max {
        om.theta_max = v;
    }
    let k_bounds = match &f.k_bounds {
        Some(b) => {
            let pair_ok = |p: &Vec<f64>| {
                p.len() == 2 && p[0].is_finite() && p[1].is_finite() && p[0] > 0.0 && p[0] < p[1]
            };
            if b.len() != n - 1 || !b.iter().all(pair_ok) {
                return Err(bad(
                    "k_bounds",
                    format!(
                        "needs {} pairs [lo, hi] with 0 < lo < hi (one per gain K_1..K_{})",
                        n - 1,
                        n - 1
                    ),
                ));
            }
            b.iter().map(|p| [p[0], p[1]]).collect()
        }
        None => vec![[0.01, 100.0]; n - 1],
    };
    let samples = f.samples.unwrap_or(512);
    let verify_samples = f.verify_samples.unwrap_or(8192);
    if samples == 0 || verify_samples == 0 || samples > 1_000_000 || verify_samples > 10_000_000 {
        return Err(bad(
            "samples",
            "samples and verify_samples must be between 1 and 1e6 / 1e7".into(),
        ));
    }
    let seed = f.seed.unwrap_or(1);
    let set = Settings {
        k_bounds: k_bounds.clone(),
        samples,
        verify_samples,
        seed,
        margin: f.margin.unwrap_or(DEFAULT_FEASIBILITY_MARGIN),
    };
    let mut options = s.options.clone();
    if let Some(t) = f.t_end {
        options.t_end = t;
    }
    let runs = f.runs.unwrap_or(3);
    let max_candidates = f.max_candidates.unwrap_or(40);
    if runs == 0 || runs > 1000 || max_candidates == 0 || max_candidates > 10_000 {
        return Err(bad(
            "runs",
            "runs must be 1..1000 and max_candidates 1..10000".into(),
        ));
    }
    let sim = SimulateSettings {
        k_bounds,
        initial_state_spread: f.initial_state_spread.unwrap_or(0.02),
        runs,
        seed,
        max_candidates,
        margin: f.margin.unwrap_or(DEFAULT_FEASIBILITY_MARGIN),
        options,
    };
    Ok((om, set, sim))
}
