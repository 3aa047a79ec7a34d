//! Tune files: the search for a design that holds on a board. A tune file names a base
//! scenario (usually with an `[implementation]`), the keys to vary inside bounds, the cases
//! every candidate must hold on, the requirements on each case's run and what to minimise; the
//! keys are the sweep's dotted keys (`"performance.mu_t0"`, `"controller.k[1]"`).
//!
//! ```toml
//! base = "board.toml"
//! seed = 1
//! max_runs = 400                 # scenario runs in all (candidates x cases)
//!
//! [vary]
//! "performance.mu_t0" = { min = 0.3, max = 1.0, scale = "log" }
//! "controller.k[1]"   = { min = 0.2, max = 20.0, scale = "log" }
//!
//! [[case]]
//! "implementation.noise_seed" = 1
//! [[case]]
//! "implementation.noise_seed" = 2
//! "plant.initial_state[1]" = 2.6
//!
//! [random]                       # more cases, drawn with the sweep's distributions
//! cases = 4
//! "plant.initial_state[2]" = { uniform = [-0.2, 0.2] }
//!
//! [require]                      # on every case
//! completed = true
//! saturated_fraction = { max = 0.10 }
//! actuation = "ok"
//!
//! [minimize]
//! metric = "performance.mu_t0"   # a varied key or a metric; or terms = { iae_after_T0 = 1.0 }
//! over_cases = "max"             # or "mean"
//! ```
//!
//! The search itself is in [`search`].

pub mod report;
pub mod search;

use crate::scenario::ScenarioError;
use crate::scenario::metrics;
use crate::scenario::sweep::{
    self, Dist, Value, apply, error_at, error_at_key, has_key, in_file_order, split_key, value_of,
};
use crate::value::Given;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::ops::Range;
use toml::Spanned;

/// Mixed into the seed of the holdout cases' draws, so they are not the search's cases.
const HOLDOUT_SALT: u64 = 0x0068_6f6c_646f_7574;

/// Default budget of scenario runs.
pub const DEFAULT_MAX_RUNS: usize = 400;
/// Largest budget a tune file may ask for.
pub const MAX_RUNS: usize = 10_000_000;

/// How a varied key is searched between its bounds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scale {
    /// Uniformly in the value.
    Linear,
    /// Uniformly in its logarithm (bounds > 0).
    Log,
}

/// A varied key and its bounds.
#[derive(Clone, Debug, PartialEq)]
pub struct Param {
    /// The dotted key, as written.
    pub key: String,
    /// Lower bound.
    pub min: f64,
    /// Upper bound.
    pub max: f64,
    /// Search scale.
    pub scale: Scale,
}

impl Param {
    /// The value at the unit coordinate `u` in `[0, 1]`.
    pub fn value(&self, u: f64) -> f64 {
        let u = u.clamp(0.0, 1.0);
        let v = match self.scale {
            Scale::Linear => self.min + (self.max - self.min) * u,
            Scale::Log => (self.min.ln() + (self.max.ln() - self.min.ln()) * u).exp(),
        };
        v.clamp(self.min, self.max)
    }

    /// The unit coordinate of `v` (clamped into the bounds).
    pub fn unit(&self, v: f64) -> f64 {
        let v = v.clamp(self.min, self.max);
        match self.scale {
            Scale::Linear => (v - self.min) / (self.max - self.min),
            Scale::Log => (v.ln() - self.min.ln()) / (self.max.ln() - self.min.ln()),
        }
    }
}

/// What a requirement asks of a metric.
#[derive(Clone, Debug, PartialEq)]
pub enum Bound {
    /// A yes/no metric equal to this (`completed = true`).
    Flag(bool),
    /// A numeric metric inside `[min, max]` (either may be absent).
    Range(Option<f64>, Option<f64>),
    /// A named metric equal to this (`actuation = "ok"`).
    Name(String),
}

/// A requirement on every case's run.
#[derive(Clone, Debug, PartialEq)]
pub struct Requirement {
    /// The metric's name (as in `runs.csv`).
    pub metric: String,
    /// What it must satisfy.
    pub bound: Bound,
}

/// How the cases' values of the objective combine.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OverCases {
    /// The worst case.
    Max,
    /// The mean over the cases.
    Mean,
}

/// What is minimised: a weighted sum of metrics or varied keys (one term of weight 1 for
/// `metric = ...`).
#[derive(Clone, Debug, PartialEq)]
pub struct Objective {
    /// `(name, weight)`: a varied key or a metric.
    pub terms: Vec<(String, f64)>,
    /// How the cases combine.
    pub over_cases: OverCases,
}

/// A tune file, parsed and checked on its own (its keys are checked against the base scenario
/// by [`Tune::validate`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Tune {
    /// `base`, as written (relative to the tune file).
    pub base: String,
    /// Seed of the search and of `[random]` cases.
    pub seed: u64,
    /// Budget of scenario runs (candidates times cases).
    pub max_runs: usize,
    /// `[vary]`, in file order.
    pub vary: Vec<Param>,
    /// `[[case]]`: each a list of overrides of the base.
    pub cases: Vec<Vec<(String, Value)>>,
    /// `[random]`: keys and their distributions.
    pub random: Vec<(String, Dist)>,
    /// `[random] cases`: how many cases to draw.
    pub random_cases: usize,
    /// `[require]`, in file order.
    pub require: Vec<Requirement>,
    /// `[minimize]`.
    pub objective: Objective,
    file: String,
    text: String,
    spans: Vec<(String, Range<usize>)>,
}

type RawTable = Spanned<BTreeMap<String, Spanned<toml::Value>>>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTune {
    base: Spanned<String>,
    seed: Option<Spanned<toml::Value>>,
    max_runs: Option<Spanned<toml::Value>>,
    vary: Option<RawTable>,
    case: Option<Vec<RawTable>>,
    random: Option<RawTable>,
    require: Option<RawTable>,
    minimize: Option<RawTable>,
}

fn number(v: &toml::Value) -> Option<f64> {
    v.as_float().or(v.as_integer().map(|i| i as f64))
}

impl Tune {
    fn err(&self, key: &str, message: impl Into<String>) -> ScenarioError {
        error_at_key(&self.file, &self.text, &self.spans, key, message)
    }

    /// The tune file's name, as given to [`Tune::parse`].
    pub fn file(&self) -> &str {
        &self.file
    }

    /// The tune file's text.
    pub fn text(&self) -> &str {
        &self.text
    }

    /// Parses a tune file (`file` names it in errors).
    pub fn parse(text: &str, file: &str) -> Result<Tune, ScenarioError> {
        let at = |key: &str, span: &Range<usize>, m: String| error_at(file, text, key, span, m);
        let raw: RawTune = toml::from_str(text).map_err(|e| {
            let span = e.span().unwrap_or(0..0);
            error_at(file, text, "", &span, e.message().trim())
        })?;
        let int = |v: &Spanned<toml::Value>, key: &str, lo: i64, hi: i64| match v.get_ref() {
            toml::Value::Integer(n) if (lo..=hi).contains(n) => Ok(*n),
            other => Err(at(
                key,
                &v.span(),
                format!("must be an integer in [{lo}, {hi}], got {}", Given(other)),
            )),
        };
        let seed = match &raw.seed {
            Some(v) => int(v, "seed", 0, i64::MAX)? as u64,
            None => 1,
        };
        let max_runs = match &raw.max_runs {
            Some(v) => int(v, "max_runs", 1, MAX_RUNS as i64)? as usize,
            None => DEFAULT_MAX_RUNS,
        };
        let mut t = Tune {
            base: raw.base.get_ref().clone(),
            seed,
            max_runs,
            vary: Vec::new(),
            cases: Vec::new(),
            random: Vec::new(),
            random_cases: 0,
            require: Vec::new(),
            objective: Objective {
                terms: Vec::new(),
                over_cases: OverCases::Max,
            },
            file: file.to_string(),
            text: text.to_string(),
            spans: Vec::new(),
        };
        if let Some(v) = &raw.max_runs {
            t.spans.push(("max_runs".into(), v.span()));
        }
        let Some(vary) = &raw.vary else {
            return Err(at(
                "vary",
                &(0..0),
                "is required: the keys to search, as \"key\" = { min = .., max = .. }".into(),
            ));
        };
        for (key, v) in in_file_order(vary.get_ref()) {
            t.spans.push((format!("vary.{key}"), v.span()));
            let p =
                param(key, v.get_ref()).map_err(|m| at(&format!("vary.{key}"), &v.span(), m))?;
            t.vary.push(p);
        }
        if t.vary.is_empty() {
            return Err(at(
                "vary",
                &vary.span(),
                "an empty [vary]: nothing to tune".into(),
            ));
        }
        for (i, c) in raw.case.iter().flatten().enumerate() {
            let mut overrides = Vec::new();
            for (key, v) in in_file_order(c.get_ref()) {
                let name = format!("case[{}].{key}", i + 1);
                t.spans.push((name.clone(), v.span()));
                split_key(key).map_err(|m| at(&name, &v.span(), m))?;
                let val = value_of(v.get_ref()).ok_or_else(|| {
                    at(
                        &name,
                        &v.span(),
                        format!(
                            "a case value must be a number or a string, got {}",
                            Given(v.get_ref())
                        ),
                    )
                })?;
                if t.vary.iter().any(|p| &p.key == key) {
                    return Err(at(
                        &name,
                        &v.span(),
                        format!("'{key}' is varied in [vary]: a case cannot fix it"),
                    ));
                }
                overrides.push((key.clone(), val));
            }
            t.cases.push(overrides);
        }
        if let Some(r) = &raw.random {
            let mut cases = None;
            for (key, v) in in_file_order(r.get_ref()) {
                let name = format!("random.{key}");
                t.spans.push((name.clone(), v.span()));
                if key == "cases" {
                    cases = Some(int(v, &name, 1, 100_000)? as usize);
                    continue;
                }
                split_key(key).map_err(|m| at(&name, &v.span(), m))?;
                if t.vary.iter().any(|p| &p.key == key) {
                    return Err(at(
                        &name,
                        &v.span(),
                        format!("'{key}' is varied in [vary]: it cannot also be drawn"),
                    ));
                }
                let d = sweep::dist(v.get_ref()).map_err(|m| at(&name, &v.span(), m))?;
                t.random.push((key.clone(), d));
            }
            t.random_cases = cases.ok_or_else(|| {
                at(
                    "random.cases",
                    &r.span(),
                    "is required: how many cases to draw".into(),
                )
            })?;
            if t.random.is_empty() {
                return Err(at("random", &r.span(), "[random] draws no key".into()));
            }
        }
        for (key, v) in raw.require.iter().flat_map(|r| in_file_order(r.get_ref())) {
            let name = format!("require.{key}");
            t.spans.push((name.clone(), v.span()));
            let bound = requirement(v.get_ref()).map_err(|m| at(&name, &v.span(), m))?;
            t.require.push(Requirement {
                metric: key.clone(),
                bound,
            });
        }
        let Some(min) = &raw.minimize else {
            return Err(at(
                "minimize",
                &(0..0),
                "is required: metric = \"...\" or terms = { metric = weight, ... }".into(),
            ));
        };
        for (key, v) in in_file_order(min.get_ref()) {
            let name = format!("minimize.{key}");
            t.spans.push((name.clone(), v.span()));
            let bad = |m: String| at(&name, &v.span(), m);
            match key.as_str() {
                "metric" => {
                    let s = v
                        .get_ref()
                        .as_str()
                        .ok_or_else(|| bad("must be a string: a varied key or a metric".into()))?;
                    t.objective.terms.push((s.to_string(), 1.0));
                }
                "terms" => {
                    let tab = v
                        .get_ref()
                        .as_table()
                        .ok_or_else(|| bad("must be a table: { metric = weight, ... }".into()))?;
                    if tab.is_empty() {
                        return Err(bad("an empty table: nothing to minimise".into()));
                    }
                    for (m, w) in tab {
                        let w = number(w)
                            .filter(|w| w.is_finite() && *w != 0.0)
                            .ok_or_else(|| {
                                bad(format!("{m}: the weight must be a finite non-zero number"))
                            })?;
                        t.objective.terms.push((m.clone(), w));
                    }
                }
                "over_cases" => {
                    t.objective.over_cases = match v.get_ref().as_str() {
                        Some("max") => OverCases::Max,
                        Some("mean") => OverCases::Mean,
                        _ => {
                            return Err(bad(format!(
                                "must be \"max\" or \"mean\", got {}",
                                Given(v.get_ref())
                            )));
                        }
                    }
                }
                other => {
                    return Err(bad(format!(
                        "unknown key '{other}' in [minimize] (metric, terms, over_cases)"
                    )));
                }
            }
        }
        if t.objective.terms.is_empty() {
            return Err(at(
                "minimize",
                &min.span(),
                "needs metric = \"...\" or terms = { ... }".into(),
            ));
        }
        if min.get_ref().contains_key("metric") && min.get_ref().contains_key("terms") {
            return Err(t.err("minimize.terms", "give metric or terms, not both"));
        }
        Ok(t)
    }

    /// Number of cases each candidate runs on (at least 1: the base itself).
    pub fn case_count(&self) -> usize {
        (self.cases.len() + self.random_cases).max(1)
    }

    /// Candidates in the first generation of CMA-ES: its default population `4 + floor(3 ln d)`
    /// for `d` varied keys (later restarts double it).
    pub fn first_population(&self) -> usize {
        4 + (3.0 * (self.vary.len() as f64).ln()).floor() as usize
    }

    /// Why `max_runs` cannot pay for one generation on every case, if it cannot.
    pub(crate) fn budget_error(&self) -> Option<String> {
        let (per, lambda0) = (self.case_count(), self.first_population());
        let budget = self.max_runs / per;
        (budget < lambda0).then(|| {
            format!(
                "max_runs = {} allows {budget} candidates on {per} case(s): fewer than one generation of CMA-ES ({lambda0} candidates, {} runs)",
                self.max_runs,
                lambda0 * per
            )
        })
    }

    /// The overrides of case `j` (explicit cases first, then the drawn ones).
    pub fn case(&self, j: usize) -> Vec<(String, Value)> {
        if j < self.cases.len() {
            return self.cases[j].clone();
        }
        let k = j - self.cases.len();
        if k < self.random_cases {
            return self.draw(self.seed, k as u64);
        }
        Vec::new()
    }

    /// One draw of `[random]` from its own ChaCha8 stream `stream` of `seed`.
    fn draw(&self, seed: u64, stream: u64) -> Vec<(String, Value)> {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        self.random
            .iter()
            .map(|(k, d)| (k.clone(), d.draw(&mut rng)))
            .collect()
    }

    /// The `count` holdout cases of the verification: fresh draws of `[random]` from another
    /// seed, each over the explicit case of its turn (so the explicit cases' overrides stay),
    /// with a fresh `implementation.noise_seed` where the base has measurement noise and no
    /// case sets one.
    pub fn holdout(&self, count: usize, base_text: &str) -> Vec<Vec<(String, Value)>> {
        let noisy = has_key(base_text, &["implementation", "noise_std"]);
        let sets_seed =
            |c: &[(String, Value)]| c.iter().any(|(k, _)| k == "implementation.noise_seed");
        (0..count)
            .map(|h| {
                let mut c = if self.cases.is_empty() {
                    Vec::new()
                } else {
                    self.cases[h % self.cases.len()].clone()
                };
                if !self.random.is_empty() {
                    let drawn = self.draw(self.seed ^ HOLDOUT_SALT, h as u64);
                    c.retain(|(k, _)| !drawn.iter().any(|(d, _)| d == k));
                    c.extend(drawn);
                }
                if noisy && !sets_seed(&c) {
                    c.push((
                        "implementation.noise_seed".into(),
                        Value::Int(1_000_003 + h as i64),
                    ));
                }
                c
            })
            .collect()
    }

    /// Checks the tune file against its base scenario before any run: every varied key at
    /// both bounds, every explicit case, one draw of `[random]`, and every metric named in
    /// `[require]` and `[minimize]`; errors are located in the tune file.
    pub fn validate(&self, base_text: &str, base_file: &str) -> Result<(), ScenarioError> {
        let base = crate::scenario::parse(base_text, base_file).map_err(|e| {
            error_at(
                &self.file,
                &self.text,
                "base",
                &(0..0),
                format!("the base scenario is refused: {e}"),
            )
        })?;
        let n = base.n;
        let refused = |name: &str, key: &str, v: &Value, m: String| {
            self.err(
                name,
                format!(
                    "{key} = {}: the base scenario refuses it: {m}",
                    v.to_field()
                ),
            )
        };
        let try_values = |name: &str, values: &[(String, Value)]| -> Result<(), ScenarioError> {
            for (k, _) in values {
                if let Some(c) = k.strip_prefix("plant.constants.")
                    && !has_key(base_text, &["plant", "constants", c])
                {
                    return Err(self.err(
                        name,
                        format!("the base scenario has no constant '{c}' in [plant] constants"),
                    ));
                }
            }
            let text = apply(base_text, values).map_err(|m| self.err(name, m))?;
            crate::scenario::parse(&text, base_file).map_err(|e| {
                let (k, v) = values
                    .iter()
                    .find(|(k, _)| *k == e.key)
                    .or(values.first())
                    .expect("values");
                refused(name, k, v, e.message)
            })?;
            Ok(())
        };
        for p in &self.vary {
            let name = format!("vary.{}", p.key);
            if sweep::read_number(base_text, &p.key).is_none()
                && !p.key.starts_with("implementation.")
            {
                return Err(self.err(
                    &name,
                    format!(
                        "the base scenario has no number at '{}' (a varied key must be a number the scenario has)",
                        p.key
                    ),
                ));
            }
            for v in [p.min, p.max] {
                try_values(&name, &[(p.key.clone(), Value::Num(v))]).map_err(|e| {
                    // A count the scenario takes as an integer: say that the search is over
                    // continuous values, not only that the base refuses a fraction.
                    match sweep::read_integer(base_text, &p.key) {
                        Some(i) => self.err(
                            &name,
                            format!(
                                "'{}' is an integer in the base scenario ({i}), and tune varies continuous values only: fix it in the base, or vary it over a grid with `ftafc sweep`",
                                p.key
                            ),
                        ),
                        None => e,
                    }
                })?;
            }
        }
        for (i, c) in self.cases.iter().enumerate() {
            if c.is_empty() {
                continue;
            }
            let first = format!("case[{}].{}", i + 1, c[0].0);
            try_values(&first, c)?;
        }
        if self.random_cases > 0 {
            let d = self.draw(self.seed, 0);
            try_values(&format!("random.{}", d[0].0), &d)?;
        }
        for r in &self.require {
            let name = format!("require.{}", r.metric);
            if !metrics::is_metric(&r.metric, n) {
                return Err(self.err(
                    &name,
                    format!(
                        "unknown metric '{}' (one of: {}, {})",
                        r.metric,
                        metrics::EXTRA.join(", "),
                        metrics::names(n).join(", ")
                    ),
                ));
            }
            let kind = requirement_kind(&r.metric);
            let fits = matches!(
                (&r.bound, kind),
                (Bound::Flag(_), Kind::Flag)
                    | (Bound::Range(..), Kind::Num)
                    | (Bound::Name(_), Kind::Name)
            );
            if !fits {
                let want = match kind {
                    Kind::Flag => "true or false",
                    Kind::Num => "{ min = .., max = .. }",
                    Kind::Name => "a name in quotes",
                };
                return Err(self.err(&name, format!("'{}' takes {want}", r.metric)));
            }
            if let (Bound::Name(s), "actuation") = (&r.bound, r.metric.as_str())
                && crate::analysis::actuation::Actuation::from_name(s).is_none()
            {
                return Err(self.err(
                    &name,
                    format!("unknown verdict '{s}' (ok, saturated, relay, chattering)"),
                ));
            }
            if let (Bound::Name(s), "status") = (&r.bound, r.metric.as_str())
                && s != "completed"
                && s != "stopped"
            {
                return Err(self.err(&name, format!("unknown status '{s}' (completed, stopped)")));
            }
        }
        if let Some(m) = self.budget_error() {
            return Err(self.err("max_runs", m));
        }
        for (m, _) in &self.objective.terms {
            let name = if self.spans.iter().any(|(k, _)| k == "minimize.metric") {
                "minimize.metric".to_string()
            } else {
                "minimize.terms".to_string()
            };
            let varied = self.vary.iter().any(|p| &p.key == m);
            let numeric = metrics::is_metric(m, n) && requirement_kind(m) != Kind::Name;
            if !(varied || numeric) {
                return Err(self.err(
                    &name,
                    format!(
                        "'{m}' is neither a varied key nor a numeric metric (one of: {})",
                        metrics::names(n)
                            .into_iter()
                            .filter(|c| requirement_kind(c) != Kind::Name)
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// What kind of value a metric has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Flag,
    Num,
    Name,
}

fn requirement_kind(metric: &str) -> Kind {
    match metric {
        "completed" | "funnel_held" | "settled" => Kind::Flag,
        "status" | "stop_reason" | "actuation" => Kind::Name,
        _ => Kind::Num,
    }
}

fn param(key: &str, v: &toml::Value) -> Result<Param, String> {
    split_key(key)?;
    let t = v
        .as_table()
        .ok_or("must be a table: { min = .., max = .., scale = \"linear\" | \"log\" }")?;
    for k in t.keys() {
        if !["min", "max", "scale"].contains(&k.as_str()) {
            return Err(format!("unknown key '{k}' (min, max, scale)"));
        }
    }
    let bound = |name: &str| -> Result<f64, String> {
        let x = t.get(name).ok_or(format!("needs {name}"))?;
        number(x)
            .filter(|x| x.is_finite())
            .ok_or(format!("{name} must be a finite number, got {x}"))
    };
    let (min, max) = (bound("min")?, bound("max")?);
    if !(min < max) {
        return Err(format!("min = {min} must be below max = {max}"));
    }
    if !(max - min).is_finite() {
        return Err(format!(
            "[{min}, {max}]: the width of the range is not a finite number"
        ));
    }
    let scale = match t.get("scale").map(|s| s.as_str()) {
        None | Some(Some("linear")) => Scale::Linear,
        Some(Some("log")) => Scale::Log,
        Some(_) => return Err("scale must be \"linear\" or \"log\"".into()),
    };
    if scale == Scale::Log && !(min > 0.0) {
        return Err(format!(
            "scale = \"log\" needs min > 0 (the range [{min}, {max}] reaches zero or below)"
        ));
    }
    Ok(Param {
        key: key.to_string(),
        min,
        max,
        scale,
    })
}

fn requirement(v: &toml::Value) -> Result<Bound, String> {
    match v {
        toml::Value::Boolean(b) => Ok(Bound::Flag(*b)),
        toml::Value::String(s) => Ok(Bound::Name(s.clone())),
        toml::Value::Table(t) => {
            for k in t.keys() {
                if k != "min" && k != "max" {
                    return Err(format!("unknown key '{k}' (min, max)"));
                }
            }
            let get = |k: &str| -> Result<Option<f64>, String> {
                t.get(k)
                    .map(|x| {
                        number(x)
                            .filter(|x| x.is_finite())
                            .ok_or(format!("{k} must be a finite number, got {x}"))
                    })
                    .transpose()
            };
            let (lo, hi) = (get("min")?, get("max")?);
            if lo.is_none() && hi.is_none() {
                return Err("needs min, max or both".into());
            }
            if let (Some(a), Some(b)) = (lo, hi)
                && a > b
            {
                return Err(format!("min = {a} is above max = {b}"));
            }
            Ok(Bound::Range(lo, hi))
        }
        other => Err(format!(
            "must be true/false, a name in quotes or {{ min = .., max = .. }}, got {}",
            Given(other)
        )),
    }
}

#[cfg(test)]
mod tests;
