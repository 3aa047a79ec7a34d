//! Sweeps and Monte Carlo sets over scenario keys: a sweep file names a base scenario and what
//! varies, by the dotted keys of `docs/scenario.md` with 1-based indices
//! (`"performance.mu_t0"`, `"controller.k[1]"`, `"plant.constants.m"`,
//! `"implementation.sample_time"`). `[grid]` lists values (their Cartesian product), `[random]`
//! draws `samples` points from per-key distributions; both together run every grid point times
//! every sample. Run `i` is `grid point i / samples`, sample `i % samples`; sample `j` draws from
//! its own ChaCha8 stream `j` of the seed, so any run can be built alone (shards, resume) and
//! gives the same values.
//!
//! Each run's scenario is the base file's text with the values written in (comments and layout
//! kept), loaded with every check of a scenario file: a run is exactly the single run of that
//! file.

use crate::scenario::{ScenarioError, line_col};
use crate::value::Given;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::ops::Range;
use toml::Spanned;

/// Most runs a sweep may have without being forced.
pub const MAX_RUNS: usize = 10_000_000;

/// A value of a varied key.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    /// A number.
    Num(f64),
    /// An integer, as written in the sweep file (written back as an integer).
    Int(i64),
    /// A string (`simulation.coordinates`, `implementation.delay`, ...).
    Str(String),
}

impl Value {
    /// The value as a CSV field: a number in its shortest round-trip form.
    pub fn to_field(&self) -> String {
        match self {
            Value::Num(v) => format!("{v:?}"),
            Value::Int(i) => i.to_string(),
            Value::Str(s) => csv_field(s),
        }
    }
    fn to_toml(&self) -> toml_edit::Value {
        match self {
            Value::Num(v) => toml_edit::Value::from(*v),
            Value::Int(i) => toml_edit::Value::from(*i),
            Value::Str(s) => toml_edit::Value::from(s.as_str()),
        }
    }
}

/// A CSV field, quoted where it must be.
pub fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// A distribution of `[random]`.
#[derive(Clone, Debug, PartialEq)]
pub enum Dist {
    /// Uniform on `[lo, hi)`.
    Uniform(f64, f64),
    /// Gaussian with mean and standard deviation.
    Normal(f64, f64),
    /// `exp` of a uniform on `[ln lo, ln hi)`, for `0 < lo < hi`.
    LogUniform(f64, f64),
    /// One of the values, each with the same probability.
    Choice(Vec<Value>),
}

impl Dist {
    pub(crate) fn draw(&self, rng: &mut ChaCha8Rng) -> Value {
        match self {
            Dist::Uniform(lo, hi) => Value::Num(lo + (hi - lo) * rng.random::<f64>()),
            Dist::LogUniform(lo, hi) => {
                let (a, b) = (lo.ln(), hi.ln());
                Value::Num((a + (b - a) * rng.random::<f64>()).exp().clamp(*lo, *hi))
            }
            Dist::Normal(m, s) => {
                let z: f64 = StandardNormal.sample(rng);
                Value::Num(m + s * z)
            }
            Dist::Choice(v) => v[rng.random_range(0..v.len())].clone(),
        }
    }
}

/// A sweep: the base scenario and what varies.
#[derive(Clone, Debug, PartialEq)]
pub struct Sweep {
    /// `base`, as written (relative to the sweep file).
    pub base: String,
    /// `[grid]`: keys and their values, in file order.
    pub grid: Vec<(String, Vec<Value>)>,
    /// `[random]`: keys and their distributions, in file order.
    pub random: Vec<(String, Dist)>,
    /// Samples per grid point (1 without `[random]`).
    pub samples: usize,
    /// Seed of `[random]`.
    pub seed: u64,
    file: String,
    text: String,
    spans: Vec<(String, Range<usize>)>,
}

/// `[grid]`: key -> list of values, with their places.
type RawGrid = Spanned<BTreeMap<String, Spanned<Vec<Spanned<toml::Value>>>>>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSweep {
    base: Spanned<String>,
    grid: Option<RawGrid>,
    random: Option<Spanned<BTreeMap<String, Spanned<toml::Value>>>>,
}

pub(crate) fn value_of(v: &toml::Value) -> Option<Value> {
    match v {
        toml::Value::Float(f) => Some(Value::Num(*f)),
        toml::Value::Integer(i) => Some(Value::Int(*i)),
        toml::Value::String(s) => Some(Value::Str(s.clone())),
        _ => None,
    }
}

/// The keys of a table in the order they appear in the text (a `BTreeMap` sorts them).
pub(crate) fn in_file_order<T>(map: &BTreeMap<String, Spanned<T>>) -> Vec<(&String, &Spanned<T>)> {
    let mut v: Vec<_> = map.iter().collect();
    v.sort_by_key(|(_, s)| s.span().start);
    v
}

impl Sweep {
    fn err(&self, key: &str, message: impl Into<String>) -> ScenarioError {
        error_at_key(&self.file, &self.text, &self.spans, key, message)
    }

    /// Parses a sweep file (`file` names it in errors).
    pub fn parse(text: &str, file: &str) -> Result<Sweep, ScenarioError> {
        let raw: RawSweep = toml::from_str(text).map_err(|e| {
            let span = e.span().unwrap_or(0..0);
            error_at(file, text, "", &span, e.message().trim())
        })?;
        let mut s = Sweep {
            base: raw.base.get_ref().clone(),
            grid: Vec::new(),
            random: Vec::new(),
            samples: 1,
            seed: 1,
            file: file.to_string(),
            text: text.to_string(),
            spans: Vec::new(),
        };
        if let Some(g) = &raw.grid {
            for (key, vals) in in_file_order(g.get_ref()) {
                s.spans.push((key.clone(), vals.span()));
                if vals.get_ref().is_empty() {
                    return Err(s.err(key, "an empty list: a grid axis needs at least one value"));
                }
                let mut out = Vec::new();
                for v in vals.get_ref() {
                    match value_of(v.get_ref()) {
                        Some(x) => out.push(x),
                        None => {
                            return Err(error_at(
                                file,
                                text,
                                key,
                                &v.span(),
                                format!(
                                    "a grid value must be a number or a string, got {}",
                                    Given(v.get_ref())
                                ),
                            ));
                        }
                    }
                }
                s.grid.push((key.clone(), out));
            }
            if g.get_ref().is_empty() {
                return Err(error_at(file, text, "grid", &g.span(), "an empty [grid]"));
            }
        }
        if let Some(r) = &raw.random {
            let mut samples = None;
            for (key, v) in in_file_order(r.get_ref()) {
                s.spans.push((key.clone(), v.span()));
                match key.as_str() {
                    "samples" => match v.get_ref() {
                        toml::Value::Integer(n) if *n >= 1 => samples = Some(*n as usize),
                        other => {
                            return Err(s.err(
                                key,
                                format!("must be an integer >= 1, got {}", Given(other)),
                            ));
                        }
                    },
                    "seed" => match v.get_ref() {
                        toml::Value::Integer(n) if *n >= 0 => s.seed = *n as u64,
                        other => {
                            return Err(s.err(
                                key,
                                format!("must be an integer >= 0, got {}", Given(other)),
                            ));
                        }
                    },
                    _ => {
                        let d = dist(v.get_ref()).map_err(|m| s.err(key, m))?;
                        s.random.push((key.clone(), d));
                    }
                }
            }
            if s.random.is_empty() {
                return Err(error_at(
                    file,
                    text,
                    "random",
                    &r.span(),
                    "[random] varies no key",
                ));
            }
            s.samples = samples.ok_or_else(|| {
                error_at(
                    file,
                    text,
                    "random.samples",
                    &r.span(),
                    "is required: the number of random samples",
                )
            })?;
        }
        if s.grid.is_empty() && s.random.is_empty() {
            return Err(error_at(
                file,
                text,
                "",
                &(0..0),
                "nothing varies: give [grid] or [random]",
            ));
        }
        for (k, _) in &s.grid {
            if s.random.iter().any(|(r, _)| r == k) {
                return Err(s.err(k, "varied in both [grid] and [random]"));
            }
        }
        Ok(s)
    }

    /// Number of runs: the product of the grid axes times the samples, `None` on overflow.
    pub fn len(&self) -> Option<usize> {
        self.grid
            .iter()
            .try_fold(self.samples, |acc, (_, v)| acc.checked_mul(v.len()))
    }

    /// Whether the sweep has no run (never: an empty grid is an error).
    pub fn is_empty(&self) -> bool {
        self.len() == Some(0)
    }

    /// The varied keys: grid keys, then random keys, each as written in the file.
    pub fn keys(&self) -> Vec<&str> {
        self.grid
            .iter()
            .map(|(k, _)| k.as_str())
            .chain(self.random.iter().map(|(k, _)| k.as_str()))
            .collect()
    }

    /// The values of run `index`, in the order of [`Sweep::keys`].
    pub fn point(&self, index: usize) -> Vec<(String, Value)> {
        let mut out = Vec::with_capacity(self.grid.len() + self.random.len());
        let mut g = index / self.samples;
        // The last grid key varies fastest.
        let mut grid_vals: Vec<(String, Value)> = Vec::with_capacity(self.grid.len());
        for (k, v) in self.grid.iter().rev() {
            grid_vals.push((k.clone(), v[g % v.len()].clone()));
            g /= v.len();
        }
        grid_vals.reverse();
        out.extend(grid_vals);
        if !self.random.is_empty() {
            let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
            rng.set_stream((index % self.samples) as u64);
            for (k, d) in &self.random {
                out.push((k.clone(), d.draw(&mut rng)));
            }
        }
        out
    }

    /// Checks every key against the base scenario before any run: each grid value, and one
    /// draw of each random key, is written into the base and the result loaded; an error is
    /// reported at the key in the sweep file.
    pub fn validate(&self, base_text: &str, base_file: &str) -> Result<(), ScenarioError> {
        let mut trials: Vec<(String, Value)> = Vec::new();
        for (k, vals) in &self.grid {
            for v in vals {
                trials.push((k.clone(), v.clone()));
            }
        }
        let p0 = self.point(0);
        for (k, _) in &self.random {
            let v = p0.iter().find(|(kk, _)| kk == k).map(|(_, v)| v.clone());
            if let Some(v) = v {
                trials.push((k.clone(), v));
            }
            if let Some((_, Dist::Choice(vs))) = self.random.iter().find(|(kk, _)| kk == k) {
                for v in vs {
                    trials.push((k.clone(), v.clone()));
                }
            }
        }
        for k in self.keys() {
            if let Some(m) = unknown_constant(base_text, k) {
                return Err(self.err(k, m));
            }
        }
        for (k, v) in trials {
            let text = apply(base_text, &[(k.clone(), v.clone())]).map_err(|m| self.err(&k, m))?;
            // A number where the base has a number is a value the rules may refuse: that run
            // is a refused row (docs/sweep.md), not an error of the sweep file.
            if matches!(v, Value::Num(_)) && read_number(base_text, &k).is_some() {
                continue;
            }
            crate::scenario::parse(&text, base_file).map_err(|e| {
                self.err(
                    &k,
                    format!(
                        "{} = {}: the base scenario refuses it: {}",
                        k,
                        v.to_field(),
                        e.message
                    ),
                )
            })?;
        }
        Ok(())
    }
}

/// [`error_at`] at the place recorded for `key` in `spans` (the file's start if none).
pub(crate) fn error_at_key(
    file: &str,
    text: &str,
    spans: &[(String, Range<usize>)],
    key: &str,
    message: impl Into<String>,
) -> ScenarioError {
    let span = spans
        .iter()
        .find(|(k, _)| k == key)
        .map_or(0..0, |(_, s)| s.clone());
    error_at(file, text, key, &span, message)
}

pub(crate) fn error_at(
    file: &str,
    text: &str,
    key: &str,
    span: &Range<usize>,
    message: impl Into<String>,
) -> ScenarioError {
    let (line, column) = line_col(text, span.start);
    ScenarioError {
        file: file.to_string(),
        key: key.to_string(),
        line,
        column,
        message: message.into(),
        expr_column: None,
    }
}

pub(crate) fn dist(v: &toml::Value) -> Result<Dist, String> {
    let t = v.as_table().ok_or(
        "must be a table: { uniform = [lo, hi] }, { log_uniform = [lo, hi] }, { normal = [mean, std] } or { choice = [...] }",
    )?;
    if t.len() != 1 {
        return Err("needs exactly one of uniform, log_uniform, normal, choice".into());
    }
    let (name, args) = t.iter().next().expect("one entry");
    let nums = |a: &toml::Value| -> Result<(f64, f64), String> {
        let a = a.as_array().ok_or("must be a list of two numbers")?;
        let f: Vec<f64> = a
            .iter()
            .filter_map(|x| x.as_float().or(x.as_integer().map(|i| i as f64)))
            .collect();
        if a.len() != 2 || f.len() != 2 || f.iter().any(|x| !x.is_finite()) {
            return Err("must be a list of two finite numbers".into());
        }
        // A range whose width overflows (uniform = [-1.7e308, 1.7e308]) would draw inf.
        if !(f[1] - f[0]).is_finite() {
            return Err(format!(
                "[{}, {}]: the width of the range is not a finite number",
                crate::value::Num(f[0]),
                crate::value::Num(f[1])
            ));
        }
        Ok((f[0], f[1]))
    };
    match name.as_str() {
        "uniform" => {
            let (lo, hi) = nums(args).map_err(|m| format!("uniform {m}"))?;
            if lo >= hi {
                return Err(format!("uniform = [{lo}, {hi}]: needs lo < hi"));
            }
            Ok(Dist::Uniform(lo, hi))
        }
        "log_uniform" => {
            let (lo, hi) = nums(args).map_err(|m| format!("log_uniform {m}"))?;
            if !(lo > 0.0 && lo < hi) {
                return Err(format!("log_uniform = [{lo}, {hi}]: needs 0 < lo < hi"));
            }
            Ok(Dist::LogUniform(lo, hi))
        }
        "normal" => {
            let (m, s) = nums(args).map_err(|m| format!("normal {m}"))?;
            if s < 0.0 {
                return Err(format!(
                    "normal = [{m}, {s}]: the standard deviation must be >= 0"
                ));
            }
            Ok(Dist::Normal(m, s))
        }
        "choice" => {
            let a = args.as_array().ok_or("choice must be a list")?;
            if a.is_empty() {
                return Err("choice = []: needs at least one value".into());
            }
            let vals: Option<Vec<Value>> = a.iter().map(value_of).collect();
            Ok(Dist::Choice(
                vals.ok_or("choice values must be numbers or strings")?,
            ))
        }
        other => Err(format!(
            "unknown distribution '{other}', expected uniform, log_uniform, normal or choice"
        )),
    }
}

/// Whether the TOML `text` has a value at the table path `path`.
pub(crate) fn has_key(text: &str, path: &[&str]) -> bool {
    let Ok(doc) = text.parse::<toml_edit::DocumentMut>() else {
        return false;
    };
    let mut item = doc.as_item();
    for p in path {
        match item.as_table_like().and_then(|t| t.get(p)) {
            Some(i) => item = i,
            None => return false,
        }
    }
    true
}

/// Splits `a.b[2]` into `(["a", "b"], Some(2))`.
pub(crate) fn split_key(key: &str) -> Result<(Vec<&str>, Option<usize>), String> {
    let (path, index) = match key.strip_suffix(']').and_then(|k| k.rsplit_once('[')) {
        Some((p, i)) => {
            let i: usize = i
                .parse()
                .map_err(|_| format!("'{key}': the index must be a positive integer"))?;
            if i == 0 {
                return Err(format!("'{key}': indices are 1-based"));
            }
            (p, Some(i))
        }
        None => (key, None),
    };
    let parts: Vec<&str> = path.split('.').collect();
    if parts
        .iter()
        .any(|p| p.is_empty() || p.contains(['[', ']', ' ']))
    {
        return Err(format!(
            "'{key}' is not a dotted key (like controller.k[1])"
        ));
    }
    Ok((parts, index))
}

/// The number at the dotted `key` of the scenario `text` (`None`: no such key, or not a
/// number).
pub fn read_number(text: &str, key: &str) -> Option<f64> {
    read_value(text, key, |v| {
        v.as_float().or(v.as_integer().map(|i| i as f64))
    })
}

/// The integer at the dotted `key` of the scenario `text` (`None` if it is absent or not an
/// integer): a count such as `controller.fuzzy.centers_per_state`, which `tune` cannot vary.
pub(crate) fn read_integer(text: &str, key: &str) -> Option<i64> {
    read_value(text, key, toml_edit::Value::as_integer)
}

/// `read` of the TOML value at the dotted `key` of `text`.
fn read_value<T>(
    text: &str,
    key: &str,
    read: impl Fn(&toml_edit::Value) -> Option<T>,
) -> Option<T> {
    let doc: toml_edit::DocumentMut = text.parse().ok()?;
    let (parts, index) = split_key(key).ok()?;
    let mut item = doc.as_item();
    for p in &parts {
        item = item.as_table_like()?.get(p)?;
    }
    let v = match index {
        None => item.as_value()?,
        Some(i) => item.as_array()?.get(i - 1)?,
    };
    read(v)
}

/// Why `key` names a constant the scenario `text` does not have (`plant.constants.mm` where
/// the plant defines `m`), or `None`. A constant is a free-form key: writing one the plant does
/// not use would vary nothing, so a sweep, `tune` and Python's `with_values` all refuse it.
pub fn unknown_constant(text: &str, key: &str) -> Option<String> {
    let name = key.strip_prefix("plant.constants.")?;
    (!has_key(text, &["plant", "constants", name]))
        .then(|| format!("the base scenario has no constant '{name}' in [plant] constants"))
}

/// Writes `values` into the scenario `text` at their dotted keys, keeping comments and layout;
/// a missing table (`[implementation]`) or key is added. `Err` names what does not fit (an
/// index beyond a list, a key under a value).
pub fn apply(text: &str, values: &[(String, Value)]) -> Result<String, String> {
    let mut doc: toml_edit::DocumentMut = text
        .parse()
        .map_err(|e| format!("the base scenario is not TOML: {e}"))?;
    for (key, value) in values {
        let (parts, index) = split_key(key)?;
        let (last, tables) = parts.split_last().expect("non-empty");
        let mut item: &mut toml_edit::Item = doc.as_item_mut();
        for t in tables {
            let table = item
                .as_table_like_mut()
                .ok_or_else(|| format!("'{key}': {t} is not inside a table"))?;
            if table.get(t).is_none() {
                let mut new = toml_edit::Table::new();
                new.set_implicit(true);
                table.insert(t, toml_edit::Item::Table(new));
            }
            item = table.get_mut(t).expect("inserted");
            if !item.is_table_like() {
                return Err(format!("'{key}': {t} is a value, not a table"));
            }
        }
        let table = item.as_table_like_mut().expect("checked");
        match index {
            None => {
                table.insert(last, toml_edit::value(value.to_toml()));
            }
            Some(i) => {
                let arr = table
                    .get_mut(last)
                    .and_then(|it| it.as_array_mut())
                    .ok_or_else(|| format!("'{key}': the base scenario has no list {last} here"))?;
                if i > arr.len() {
                    return Err(format!(
                        "'{key}': index {i} beyond the {} entries of the list",
                        arr.len()
                    ));
                }
                let decor = arr.get(i - 1).map(|v| v.decor().clone());
                arr.replace(i - 1, value.to_toml());
                if let (Some(d), Some(v)) = (decor, arr.get_mut(i - 1)) {
                    *v.decor_mut() = d;
                }
            }
        }
    }
    Ok(doc.to_string())
}

/// The columns of `runs.csv` after `index` and the varied keys: the names of
/// [`crate::scenario::metrics::RunMetrics`], then `wall_time_s`.
pub fn metric_columns(n: usize) -> Vec<String> {
    let mut h = crate::scenario::metrics::names(n);
    h.push("wall_time_s".into());
    h
}

/// The header of `runs.csv`: `index`, the varied keys as written, the [`metric_columns`].
pub fn header(keys: &[&str], n: usize) -> Vec<String> {
    let mut h = vec!["index".to_string()];
    h.extend(keys.iter().map(|k| csv_field(k)));
    h.extend(metric_columns(n));
    h
}

/// How a run of a sweep ended (the `status` column of `runs.csv`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunStatus {
    /// The whole horizon was simulated.
    Completed,
    /// The run stopped early (a fault, a breach, an interrupt); `stop_reason` says why.
    Stopped,
    /// The scenario's rules refused the values; no simulation ran.
    Refused,
}

impl RunStatus {
    /// The name written in `runs.csv`.
    pub fn name(self) -> &'static str {
        match self {
            RunStatus::Completed => "completed",
            RunStatus::Stopped => "stopped",
            RunStatus::Refused => "refused",
        }
    }
}

/// One run of a sweep: its row of `runs.csv` and, where it ran, its scenario and trajectory.
#[derive(Clone, Debug)]
pub struct RunRow {
    /// The run's fields of `runs.csv` after the index, every one CSV-quoted where it must be,
    /// `wall_time_s` last.
    pub fields: Vec<String>,
    /// The `status` column.
    pub status: RunStatus,
    /// The scenario, trajectory and actuation verdict (sampled runs) of a run that was
    /// simulated (`None` when refused).
    #[allow(clippy::type_complexity)]
    pub run: Option<(
        crate::scenario::Scenario,
        crate::sim::closed_loop::Trajectory,
        Option<crate::analysis::actuation::ActuationVerdict>,
    )>,
}

/// Runs run `index` of `sweep` over the base scenario `base_text` (`base_file` names it in
/// messages; `n` is its order) and builds its row of `runs.csv`. A refused or stopped run is a
/// row with its reason, never an error. `observer`, when given, watches the simulation (and
/// can stop it early).
pub fn run_row(
    sweep: &Sweep,
    base_text: &str,
    base_file: &str,
    n: usize,
    index: usize,
    observer: Option<&dyn crate::sim::closed_loop::Observer>,
) -> RunRow {
    let start = std::time::Instant::now();
    let point = sweep.point(index);
    let mut fields: Vec<String> = point.iter().map(|(_, v)| v.to_field()).collect();
    let refused = |mut fields: Vec<String>, why: String| {
        fields.push(RunStatus::Refused.name().into());
        fields.push(csv_field(&why));
        // Every metric column after status and stop_reason is empty; wall_time_s follows.
        let rest = metric_columns(n).len() - 3;
        fields.extend(std::iter::repeat_n(String::new(), rest));
        (fields, RunStatus::Refused, None)
    };
    // The reason of a refused run names the key and the rule, not the base file's path.
    let scn = apply(base_text, &point)
        .map_err(|m| format!("refused: {m}"))
        .and_then(|t| {
            crate::scenario::load(&t, base_file)
                .map_err(|e| format!("refused: {}: {}", e.key, e.message))
        });
    let (mut fields, status, run) = match scn {
        Err(why) => refused(fields, why),
        Ok(scn) => {
            let mut sim = scn.simulation(scn.options.clone());
            if let Some(ob) = observer {
                sim = sim.observed(ob);
            }
            match sim.run() {
                Err(e) => refused(fields, format!("refused: {e}")),
                Ok(t) => {
                    let status = if t.completed() {
                        RunStatus::Completed
                    } else {
                        RunStatus::Stopped
                    };
                    let limits = crate::analysis::actuation::ActuationLimits::default();
                    let verdict = scn.actuation(&t, &limits, observer);
                    let m = crate::scenario::metrics::RunMetrics::of(&t, verdict.as_ref());
                    fields.extend(m.values().iter().map(|v| v.to_field()));
                    (fields, status, Some((scn, t, verdict)))
                }
            }
        }
    };
    fields.push(format!("{:.6}", start.elapsed().as_secs_f64()));
    RunRow {
        fields,
        status,
        run,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = include_str!("../../../../examples/paper-example-1.toml");

    #[test]
    fn grid_order_and_random_streams() {
        let s = Sweep::parse(
            "base = \"b.toml\"\n[grid]\n\"performance.mu_t0\" = [0.05, 0.1]\n\"controller.k[1]\" = [4.0, 5.0, 6.0]\n[random]\nsamples = 3\nseed = 9\n\"plant.initial_state[1]\" = { uniform = [2.4, 2.6] }\n",
            "s.toml",
        )
        .unwrap();
        assert_eq!(s.len(), Some(18));
        assert_eq!(
            s.keys(),
            [
                "performance.mu_t0",
                "controller.k[1]",
                "plant.initial_state[1]"
            ]
        );
        let p = s.point(3 * 4 + 2);
        assert_eq!(p[0].1, Value::Num(0.1));
        assert_eq!(p[1].1, Value::Num(5.0));
        // Sample j is the same at every grid point.
        assert_eq!(s.point(2)[2], p[2]);
        assert_ne!(s.point(1)[2], p[2]);
    }

    /// A seeded Monte Carlo: the same seed gives the same samples, and they follow the
    /// requested distributions (mean and spread within 5 standard errors over 4000 samples).
    #[test]
    fn random_samples_follow_their_distributions() {
        let text = "base = \"b.toml\"\n[random]\nsamples = 4000\nseed = 11\n\"a\" = { uniform = [2.0, 4.0] }\n\"b\" = { normal = [1.0, 0.5] }\n\"c\" = { choice = [1, 2, 3, 4] }\n";
        let s = Sweep::parse(text, "s.toml").unwrap();
        let again = Sweep::parse(text, "s.toml").unwrap();
        let n = 4000;
        let num = |v: &Value| match v {
            Value::Num(x) => *x,
            Value::Int(i) => *i as f64,
            Value::Str(_) => panic!(),
        };
        let mut cols = vec![Vec::new(); 3];
        for i in 0..n {
            let p = s.point(i);
            assert_eq!(p, again.point(i));
            for k in 0..3 {
                cols[k].push(num(&p[k].1));
            }
        }
        let stats = |v: &[f64]| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64;
            (m, var.sqrt())
        };
        let se = |sd: f64| 5.0 * sd / (n as f64).sqrt();
        let (m, sd) = stats(&cols[0]);
        assert!((m - 3.0).abs() < se(2.0 / 12f64.sqrt()), "uniform mean {m}");
        assert!((sd - 2.0 / 12f64.sqrt()).abs() < 0.05, "uniform sd {sd}");
        assert!(cols[0].iter().all(|x| (2.0..4.0).contains(x)));
        let (m, sd) = stats(&cols[1]);
        assert!((m - 1.0).abs() < se(0.5), "normal mean {m}");
        assert!((sd - 0.5).abs() < 0.03, "normal sd {sd}");
        for c in 1..=4 {
            let share = cols[2].iter().filter(|&&x| x == c as f64).count() as f64 / n as f64;
            assert!((share - 0.25).abs() < 0.035, "choice {c}: {share}");
        }
        let other = Sweep::parse(&text.replace("seed = 11", "seed = 12"), "s.toml").unwrap();
        assert_ne!(other.point(0), s.point(0));
    }

    #[test]
    fn apply_writes_values_and_adds_tables() {
        let t = apply(
            BASE,
            &[
                ("controller.k[2]".into(), Value::Num(1.5)),
                ("performance.mu_t0".into(), Value::Num(0.2)),
                ("implementation.sample_time".into(), Value::Num(1e-3)),
            ],
        )
        .unwrap();
        let s = crate::scenario::load(&t, "x.toml").unwrap();
        assert_eq!(s.design.k(), &[6.4, 1.5]);
        assert_eq!(s.design.performance().mu_t0, 0.2);
        assert_eq!(s.options.implementation.unwrap().sample_time, 1e-3);
        assert!(t.starts_with("# Example 1"));
        assert!(
            apply(BASE, &[("controller.k[3]".into(), Value::Num(1.0))])
                .unwrap_err()
                .contains("index 3 beyond the 2 entries")
        );
    }
}
