//! Reading a scenario file into typed, located values ([`parse`]): types, lengths,
//! expressions, each error at its key, line and column.

use super::*;
use crate::value::Given;

struct Ctx<'a> {
    file: &'a str,
    text: &'a str,
    /// The rates of the plant the caller gives instead of `plant.builtin` / `plant.f`.
    external: Option<&'a std::sync::Arc<dyn crate::model::plant::PlantRates>>,
}

impl Ctx<'_> {
    pub(super) fn err(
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

    /// A per-state list with the wrong number of entries.
    fn wrong_length(
        &self,
        key: &str,
        span: &Range<usize>,
        got: usize,
        n: usize,
        from: &str,
    ) -> ScenarioError {
        self.err(
            key,
            span,
            format!("has {got} entries, expected {n} (one per state; n = {n} from {from})"),
        )
    }

    pub(super) fn vec(
        &self,
        key: &str,
        v: &SVec,
        n: usize,
        from: &str,
    ) -> Result<Vec<Located<f64>>, ScenarioError> {
        if v.get_ref().len() != n {
            return Err(self.wrong_length(key, &v.span(), v.get_ref().len(), n, from));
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
    pub(super) fn label(
        &self,
        key: &str,
        v: &Spanned<String>,
        name: bool,
    ) -> Result<String, ScenarioError> {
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

    pub(super) fn labels(
        &self,
        p: &RawPlant,
        n: usize,
        from: &str,
    ) -> Result<Labels, ScenarioError> {
        let mut l = Labels::default_for(n);
        let list = |key: &str,
                    v: &Option<Spanned<Vec<Spanned<String>>>>,
                    out: &mut Vec<String>,
                    name: bool|
         -> Result<(), ScenarioError> {
            let Some(v) = v else { return Ok(()) };
            if v.get_ref().len() != n {
                return Err(self.wrong_length(key, &v.span(), v.get_ref().len(), n, from));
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

    pub(super) fn num(&self, key: &str, v: &SNum) -> Located<f64> {
        Located {
            value: *v.get_ref(),
            key: key.to_string(),
            span: v.span(),
        }
    }

    /// A name from a fixed set: `parse` maps it, `what` and `expected` word the error.
    pub(super) fn named<T>(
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
    parse_in(Ctx {
        file,
        text,
        external: None,
    })
}

/// [`parse`] of a scenario whose plant the caller gives (`plant`, rates computed outside the
/// library): its `[plant]` table then holds `initial_state` (whose length is the order) and
/// the names, units, but neither `builtin` nor `f`, and the scenario's checks and runs use
/// `plant`.
pub fn parse_with_plant(
    text: &str,
    file: &str,
    plant: &std::sync::Arc<dyn crate::model::plant::PlantRates>,
) -> Result<Parsed, ScenarioError> {
    parse_in(Ctx {
        file,
        text,
        external: Some(plant),
    })
}

fn parse_in(cx: Ctx<'_>) -> Result<Parsed, ScenarioError> {
    let (text, file) = (cx.text, cx.file);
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
    // The name titles every figure, the report and the console's lines: at most MAX_NAME
    // characters (a 70 000-character name made `compare`'s table unprintable). Control
    // characters are escaped where it is shown.
    if let Some(s) = &raw.name {
        let v = s.get_ref();
        if v.chars().count() > MAX_NAME {
            return Err(cx.err(
                "name",
                &s.span(),
                format!(
                    "must be at most {MAX_NAME} characters, got {}",
                    Given(&toml::Value::String(v.clone()))
                ),
            ));
        }
    }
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
    let (constants, plant, plant_source, n, from) = plant(&cx, &raw.plant)?;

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
    let (direction, gains, theta0, zeta0, fuzzy) =
        controller(&cx, raw.controller.get_ref(), n, &from)?;

    let (mut options, evaluator) = simulation(&cx, raw.simulation.as_ref())?;
    if let Some(imp) = &raw.implementation {
        let bounds: Vec<f64> = k_c.iter().map(|k| k.value).collect();
        options.implementation = implementation(&cx, imp, n, options.t_end, &bounds)?;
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
        figures: raw.figures.clone().unwrap_or_default(),
    })
}

/// `[plant]`: the named constants and the plant (built in, or the rows of `f` and
/// `disturbance` as expressions); its order `n` and the key it was read from.
#[allow(clippy::type_complexity)]
fn plant(
    cx: &Ctx<'_>,
    spanned: &Spanned<RawPlant>,
) -> Result<(Vec<(String, f64)>, PlantModel, PlantSource, usize, String), ScenarioError> {
    let plant_raw = spanned.get_ref();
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
    if let Some(p) = cx.external {
        if let Some(k) = [
            (
                "plant.builtin",
                plant_raw.builtin.as_ref().map(|b| b.span()),
            ),
            ("plant.f", plant_raw.f.as_ref().map(|f| f.span())),
        ]
        .into_iter()
        .find_map(|(k, s)| s.map(|s| (k, s)))
        {
            return Err(cx.err(
                k.0,
                &k.1,
                "the plant is given as a function: remove plant.builtin and plant.f (or do not pass a plant)",
            ));
        }
        if let Some(d) = &plant_raw.disturbance {
            return Err(cx.err(
                "plant.disturbance",
                &d.span(),
                "the plant is given as a function: its rates include the disturbance",
            ));
        }
        let state = &plant_raw.initial_state;
        let n = state.get_ref().len();
        if !(2..=crate::scalar::MAX_ORDER).contains(&n) {
            return Err(cx.err(
                "plant.initial_state",
                &state.span(),
                format!(
                    "has {n} entries; with the plant given as a function its length is the order, and the controller handles orders 2..={}",
                    crate::scalar::MAX_ORDER
                ),
            ));
        }
        return Ok((
            constants,
            PlantModel::External(crate::model::plant::ExternalPlant::new(n, p.clone())),
            PlantSource::External,
            n,
            "plant.initial_state".to_string(),
        ));
    }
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
                &spanned.span(),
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
                let (line, col) = line_col(cx.text, item.span().start);
                ScenarioError {
                    file: cx.file.to_string(),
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
    Ok((constants, plant, plant_source, n, from))
}

/// `[controller]`: the control direction, the gains `K, a, beta, sigma`, `thetahat(0)`,
/// `zeta(0)` and the fuzzy basis.
#[allow(clippy::type_complexity)]
fn controller(
    cx: &Ctx<'_>,
    c: &RawController,
    n: usize,
    from: &str,
) -> Result<
    (
        Direction,
        [Vec<Located<f64>>; 4],
        Vec<Located<f64>>,
        Option<Located<f64>>,
        FuzzyChoice,
    ),
    ScenarioError,
> {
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
        cx.vec("controller.k", &c.k, n, from)?,
        cx.vec("controller.a", &c.a, n, from)?,
        cx.vec("controller.beta", &c.beta, n, from)?,
        cx.vec("controller.sigma", &c.sigma, n, from)?,
    ];
    let theta0 = cx.vec("controller.theta0", &c.theta0, n, from)?;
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
                    let w = cx.vec("controller.fuzzy.widths", widths, n, from)?;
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
    Ok((direction, gains, theta0, zeta0, fuzzy))
}

/// `[simulation]`: the integration settings and the evaluator.
fn simulation(
    cx: &Ctx<'_>,
    s: Option<&RawSimulation>,
) -> Result<(SimulationOptions, crate::controller::design::Evaluator), ScenarioError> {
    let mut options = SimulationOptions::default();
    let mut evaluator = crate::controller::design::Evaluator::Auto;
    if let Some(s) = s {
        // The values as given; their rules are the options' own (below).
        let set = |v: &Option<SNum>, to: &mut f64| {
            if let Some(v) = v {
                *to = *v.get_ref();
            }
        };
        set(&s.t_end, &mut options.t_end);
        set(&s.output_step, &mut options.output_step);
        set(&s.rtol, &mut options.rtol);
        set(&s.atol, &mut options.atol);
        set(&s.newton_tolerance, &mut options.newton_tolerance);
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
        if let Err(e) = options.validate() {
            // At the key of the file that sets the value in force; too many rows with the
            // default output_step are blamed on t_end.
            let given = match e.field {
                "t_end" => &s.t_end,
                "output_step" => &s.output_step,
                "rtol" => &s.rtol,
                "atol" => &s.atol,
                _ => &s.newton_tolerance,
            };
            // (The default options pass every rule, so a value of the file is to blame; were
            // none given, the error is placed at the start of the file rather than panic.)
            let (name, span) = match (given, &s.t_end) {
                (Some(v), _) => (e.field, v.span()),
                (None, Some(t)) => ("t_end", t.span()),
                (None, None) => (e.field, 0..0),
            };
            return Err(cx.err(format!("simulation.{name}"), &span, e.message));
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
    }
    Ok((options, evaluator))
}

/// The `[implementation]` table (docs/method.md §5b): `None` when it is empty.
fn implementation(
    cx: &Ctx<'_>,
    raw: &Spanned<RawImplementation>,
    n: usize,
    t_end: f64,
    k_c: &[f64],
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
                    format!("must be 0 or \"one-sample\", got {}", Given(other)),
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
    imp.validate(n, t_end)
        .and_then(|()| imp.validate_quantization(k_c))
        .map_err(|e| {
            // At the entry's own key where it has a place, else at its list's.
            let list = e.key.split('[').next().unwrap_or(&e.key);
            let span = spans
                .iter()
                .find(|(k, _)| *k == e.key)
                .or_else(|| spans.iter().find(|(k, _)| k == list))
                .map_or(raw.span(), |(_, s)| s.clone());
            cx.err(format!("implementation.{}", e.key), &span, e.message)
        })?;
    Ok(Some(imp))
}
