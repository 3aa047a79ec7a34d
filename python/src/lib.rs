//! `ftafc._native`: the Python extension module over the `ftafc` library crate.
//!
//! Everything numeric happens in the library; this module only converts. Scenario files are
//! parsed and checked by `ftafc::scenario`, runs are `Scenario::simulate_with`, the tables and
//! JSON documents are those of `ftafc::output` and `ftafc::sweep`, so what Python sees is what
//! the command line writes: the same columns, the same numbers, the same messages. The GIL is
//! released around every simulation; a run keeps answering Ctrl-C through the library's
//! interrupt flag.

#![forbid(unsafe_code)]

use ftafc::output;
use ftafc::scenario::{self, CheckLine, Scenario, ScenarioError};
use ftafc::sweep::{self, Sweep};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods};
use pyo3::exceptions::{PyKeyboardInterrupt, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

/// `ftafc.ScenarioError` (defined in `ftafc/_errors.py`).
fn raise_scenario(
    py: Python<'_>,
    text: String,
    file: &str,
    key: &str,
    place: Option<(usize, usize)>,
) -> PyErr {
    let made = (|| -> PyResult<PyErr> {
        let cls = py.import("ftafc._errors")?.getattr("ScenarioError")?;
        let v = cls.call1((text, file, key, place.map(|p| p.0), place.map(|p| p.1)))?;
        Ok(PyErr::from_value(v))
    })();
    made.unwrap_or_else(|err| err)
}

/// `ftafc.ScenarioError` from the library's located error, with the command line's message.
fn scenario_error(py: Python<'_>, e: &ScenarioError) -> PyErr {
    let place = (e.line > 0).then_some((e.line, e.column));
    raise_scenario(py, e.to_string(), &e.file, &e.key, place)
}

/// `ftafc.ScenarioError` for a value that has no place in a file (it came from a Python dict):
/// `line` and `column` are `None`.
fn key_error(py: Python<'_>, file: &str, key: &str, message: String) -> PyErr {
    let text = if key.is_empty() {
        format!("{file}: {message}")
    } else {
        format!("{file}: {key}: {message}")
    };
    raise_scenario(py, text, file, key, None)
}

/// `ftafc.SimulationError` with the command line's message.
fn simulation_error(py: Python<'_>, message: String) -> PyErr {
    let made = (|| -> PyResult<PyErr> {
        let cls = py.import("ftafc._errors")?.getattr("SimulationError")?;
        Ok(PyErr::from_value(cls.call1((message,))?))
    })();
    made.unwrap_or_else(|err| err)
}

/// A JSON document as Python objects (`json.loads` of its text, so a dict equals what
/// `json.load` gives for the file the command line writes).
fn to_python<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(v).map_err(|e| PyValueError::new_err(e.to_string()))?;
    py.import("json")?.call_method1("loads", (text,))
}

/// Runs `f` with the GIL released, polling for Ctrl-C every 50 ms: a `KeyboardInterrupt`
/// raises the flag `f` watches, and is raised once `f` has returned.
fn detached<T: Send>(
    py: Python<'_>,
    flag: &Arc<AtomicBool>,
    f: impl FnOnce() -> T + Send,
) -> PyResult<T> {
    let mut signal: Option<PyErr> = None;
    let out = py.detach(|| {
        let me = std::thread::current();
        std::thread::scope(|s| {
            // The worker wakes this thread when it is done, so a short run returns at once.
            let worker = s.spawn(move || {
                let out = f();
                me.unpark();
                out
            });
            while !worker.is_finished() {
                std::thread::park_timeout(Duration::from_millis(50));
                if signal.is_none()
                    && let Err(e) = Python::attach(|py| py.check_signals())
                {
                    flag.store(true, Ordering::SeqCst);
                    signal = Some(e);
                }
            }
            worker.join()
        })
    });
    if let Some(e) = signal {
        return Err(e);
    }
    out.map_err(|_| simulation_error(py, "internal error: the run panicked".into()))
}

/// The rates of a plant written in Python: `f(t, x, u) -> x'` (NumPy in, NumPy or a sequence
/// out) and optionally `jacobian(t, x, u) -> (df/dx, df/du)`; without it, central differences
/// ([`ftafc::plant::central_differences`]). Each call takes the GIL; the first Python error
/// is kept (the loop stops on the non-finite rate it leaves) and raised after the run.
struct PyRates {
    f: Py<PyAny>,
    jacobian: Option<Py<PyAny>>,
    error: std::sync::Mutex<Option<PyErr>>,
}

impl PyRates {
    fn keep(&self, e: PyErr) {
        if let Ok(mut g) = self.error.lock()
            && g.is_none()
        {
            *g = Some(e);
        }
    }

    /// The first error a call raised since the last `take_error`.
    fn take_error(&self) -> Option<PyErr> {
        self.error.lock().ok().and_then(|mut g| g.take())
    }

    fn floats(v: &Bound<'_, PyAny>, len: usize, what: &str) -> PyResult<Vec<f64>> {
        let out: Vec<f64> = match v.extract::<numpy::PyReadonlyArrayDyn<'_, f64>>() {
            Ok(a) => a.as_array().iter().copied().collect(),
            Err(_) => v.extract().map_err(|_| {
                PyTypeError::new_err(format!(
                    "{what}: expected {len} floats, got {}",
                    v.get_type()
                        .name()
                        .map(|n| n.to_string())
                        .unwrap_or_default()
                ))
            })?,
        };
        if out.len() != len {
            return Err(PyValueError::new_err(format!(
                "{what}: expected {len} values, got {}",
                out.len()
            )));
        }
        Ok(out)
    }
}

impl ftafc::plant::PlantRates for PyRates {
    fn rates(&self, t: f64, x: &[f64], u: f64, dx: &mut [f64]) -> bool {
        Python::attach(|py| {
            let r = (|| -> PyResult<()> {
                let xa = PyArray1::from_slice(py, x);
                let out = self.f.bind(py).call1((t, xa, u))?;
                dx.copy_from_slice(&Self::floats(&out, dx.len(), "plant(t, x, u)")?);
                Ok(())
            })();
            r.map_err(|e| self.keep(e)).is_ok()
        })
    }

    fn jacobian(&self, t: f64, x: &[f64], u: f64, jx: &mut [f64], ju: &mut [f64]) -> bool {
        let Some(j) = &self.jacobian else {
            return ftafc::plant::central_differences(self, t, x, u, jx, ju);
        };
        Python::attach(|py| {
            let r = (|| -> PyResult<()> {
                let xa = PyArray1::from_slice(py, x);
                let out = j.bind(py).call1((t, xa, u))?;
                let (a, b): (Bound<'_, PyAny>, Bound<'_, PyAny>) = out.extract().map_err(|_| {
                    PyTypeError::new_err("jacobian(t, x, u): expected a pair (df/dx, df/du)")
                })?;
                let n = ju.len();
                jx.copy_from_slice(&Self::floats(
                    &a,
                    n * n,
                    "jacobian(t, x, u)[0] (df/dx, n x n)",
                )?);
                ju.copy_from_slice(&Self::floats(&b, n, "jacobian(t, x, u)[1] (df/du)")?);
                Ok(())
            })();
            r.map_err(|e| self.keep(e)).is_ok()
        })
    }
}

/// A plant given as Python functions.
#[derive(Clone)]
struct PyPlant {
    rates: Arc<PyRates>,
}

impl PyPlant {
    /// The functions `f` and `jacobian` (the order is the length of the scenario's
    /// `[plant] initial_state`, which the library reads and checks at its key).
    fn new(py: Python<'_>, f: Py<PyAny>, jacobian: Option<Py<PyAny>>) -> PyResult<PyPlant> {
        if !f.bind(py).is_callable() || jacobian.as_ref().is_some_and(|j| !j.bind(py).is_callable())
        {
            return Err(PyTypeError::new_err(
                "plant and jacobian must be callables f(t, x, u)",
            ));
        }
        Ok(PyPlant {
            rates: Arc::new(PyRates {
                f,
                jacobian,
                error: std::sync::Mutex::new(None),
            }),
        })
    }

    /// The rates as the library takes them.
    fn dyn_rates(&self) -> Arc<dyn ftafc::plant::PlantRates> {
        self.rates.clone()
    }

    /// The first error the functions raised (and clears it).
    fn raised(&self) -> Option<PyErr> {
        self.rates.take_error()
    }
}

/// Reads a scenario text, with the plant `plant` when one is given.
fn parse_text(
    text: &str,
    file: &str,
    plant: Option<&PyPlant>,
) -> Result<scenario::Parsed, ScenarioError> {
    match plant {
        Some(p) => scenario::parse_with_plant(text, file, &p.dyn_rates()),
        None => scenario::parse(text, file),
    }
}

/// A scenario: the TOML text of a scenario file, loaded and checked as `ftafc run` loads it.
#[pyclass(frozen, module = "ftafc", name = "Scenario")]
pub struct ScenarioPy {
    text: String,
    file: String,
    scn: Scenario,
    /// The scenario with the gate's checks (`ftafc run` refuses it unless forced when a line
    /// fails), built at the first `simulate`.
    checked: OnceLock<Result<scenario::Checked, ScenarioError>>,
    /// The design as the board evaluates it (its tape recorded once, on the first sample).
    board_design: OnceLock<ftafc::design::Design>,
    /// A plant written in Python (`plant=` of `from_toml` / `load`), or `None`.
    plant: Option<PyPlant>,
}

impl ScenarioPy {
    fn new(
        py: Python<'_>,
        text: String,
        file: String,
        plant: Option<PyPlant>,
    ) -> PyResult<ScenarioPy> {
        let scn = parse_text(&text, &file, plant.as_ref())
            .and_then(scenario::finish)
            .map_err(|e| scenario_error(py, &e))?;
        if let Some(e) = plant.as_ref().and_then(|p| p.raised()) {
            return Err(e);
        }
        Ok(ScenarioPy {
            text,
            file,
            scn,
            checked: OnceLock::new(),
            board_design: OnceLock::new(),
            plant,
        })
    }
}

/// A Python value of a dotted key, as a sweep writes it into a scenario.
fn value_of(py: Python<'_>, file: &str, key: &str, v: &Bound<'_, PyAny>) -> PyResult<sweep::Value> {
    if v.is_instance_of::<pyo3::types::PyBool>() {
        return Err(key_error(
            py,
            file,
            key,
            format!("'{key}': a value must be a number or a string, got a bool"),
        ));
    }
    if let Ok(i) = v.extract::<i64>() {
        return Ok(sweep::Value::Int(i));
    }
    if let Ok(x) = v.extract::<f64>() {
        return Ok(sweep::Value::Num(x));
    }
    if let Ok(s) = v.extract::<String>() {
        return Ok(sweep::Value::Str(s));
    }
    Err(key_error(
        py,
        file,
        key,
        format!(
            "'{key}': a value must be a number or a string, got {}",
            v.get_type().name()?
        ),
    ))
}

#[pymethods]
impl ScenarioPy {
    /// Loads a scenario from its TOML text; `file` names it in error messages. With `plant`,
    /// a function `plant(t, x, u) -> x'` (NumPy in, NumPy out; the disturbance included), the
    /// scenario's plant is that function: its `[plant]` table holds `initial_state` (and the
    /// names) but no `builtin` or `f`. `jacobian(t, x, u) -> (df/dx, df/du)` gives the first
    /// derivatives the loop needs; without it they are taken by central differences.
    #[staticmethod]
    #[pyo3(signature = (text, file = "<string>".to_string(), plant = None, jacobian = None))]
    fn from_toml(
        py: Python<'_>,
        text: String,
        file: String,
        plant: Option<Py<PyAny>>,
        jacobian: Option<Py<PyAny>>,
    ) -> PyResult<ScenarioPy> {
        let plant = match plant {
            Some(f) => Some(PyPlant::new(py, f, jacobian)?),
            None if jacobian.is_some() => {
                return Err(PyTypeError::new_err(
                    "jacobian= is for a plant given as a function (plant=)",
                ));
            }
            None => None,
        };
        ScenarioPy::new(py, text, file, plant)
    }

    /// The plant written in Python and its Jacobian (`None`, `None` for a plant of the file).
    #[getter]
    fn plant_function(&self, py: Python<'_>) -> (Option<Py<PyAny>>, Option<Py<PyAny>>) {
        match &self.plant {
            Some(p) => (
                Some(p.rates.f.clone_ref(py)),
                p.rates.jacobian.as_ref().map(|j| j.clone_ref(py)),
            ),
            None => (None, None),
        }
    }

    /// The scenario's name (`name` in the file).
    #[getter]
    fn name(&self) -> &str {
        &self.scn.name
    }

    /// The plant order `n`.
    #[getter]
    fn order(&self) -> usize {
        self.scn.design.order()
    }

    /// The TOML text the scenario was loaded from.
    #[getter]
    fn text(&self) -> &str {
        &self.text
    }

    /// The file name used in messages.
    #[getter]
    fn file(&self) -> &str {
        &self.file
    }

    /// Pickles as its text and file name, and its plant functions if it has them (so a
    /// scenario can be sent to another process; functions pickle by name).
    #[allow(clippy::type_complexity)]
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(
        Bound<'py, PyAny>,
        (String, String, Option<Py<PyAny>>, Option<Py<PyAny>>),
    )> {
        let this = slf.get();
        let (f, j) = this.plant_function(slf.py());
        Ok((
            slf.get_type().getattr("from_toml")?,
            (this.text.clone(), this.file.clone(), f, j),
        ))
    }

    fn __repr__(&self) -> String {
        format!(
            "Scenario(name={:?}, n={}, file={:?})",
            self.scn.name,
            self.scn.design.order(),
            self.file
        )
    }

    /// A copy with the named values written in, by the dotted keys of a sweep file
    /// (`"performance.mu_t0"`, `"controller.k[1]"`, `"plant.constants.m"`, ...), loaded with
    /// every check.
    fn with_values(&self, py: Python<'_>, values: &Bound<'_, PyDict>) -> PyResult<ScenarioPy> {
        let mut vals = Vec::with_capacity(values.len());
        for (k, v) in values.iter() {
            let key: String = k
                .extract()
                .map_err(|_| PyTypeError::new_err("with_values: keys must be strings"))?;
            let val = value_of(py, &self.file, &key, &v)?;
            if let Some(m) = sweep::unknown_constant(&self.text, &key) {
                return Err(key_error(py, &self.file, &key, format!("'{key}': {m}")));
            }
            vals.push((key, val));
        }
        let first = vals.first().map_or("", |(k, _)| k.as_str()).to_string();
        let text =
            sweep::apply(&self.text, &vals).map_err(|m| key_error(py, &self.file, &first, m))?;
        // The values come from Python, so an error names the key, not a line of the file.
        let loaded = parse_text(&text, &self.file, self.plant.as_ref()).and_then(scenario::finish);
        if let Some(e) = self.plant.as_ref().and_then(|p| p.raised()) {
            return Err(e);
        }
        let scn = loaded.map_err(|e| {
            let key = if e.key.is_empty() {
                first.as_str()
            } else {
                e.key.as_str()
            };
            key_error(py, &self.file, key, e.message.clone())
        })?;
        Ok(ScenarioPy {
            text,
            file: self.file.clone(),
            scn,
            checked: OnceLock::new(),
            board_design: OnceLock::new(),
            plant: self.plant.clone(),
        })
    }

    /// The lines of `ftafc check`.
    fn check(&self, py: Python<'_>) -> PyResult<Vec<CheckLinePy>> {
        match &self.plant {
            None => check_lines(py, &self.text, &self.file),
            Some(p) => {
                let parsed = parse_text(&self.text, &self.file, Some(p))
                    .map_err(|e| scenario_error(py, &e))?;
                let lines = scenario::check_parsed(&self.text, parsed);
                if let Some(e) = p.raised() {
                    return Err(e);
                }
                Ok(lines.iter().map(check_line).collect())
            }
        }
    }

    /// Simulates the closed loop (the GIL is released while it runs).
    #[pyo3(signature = (force = false))]
    fn simulate(slf: &Bound<'_, Self>, force: bool) -> PyResult<SimulationResult> {
        let py = slf.py();
        let this = slf.get();
        if !force {
            let checked = this
                .checked
                .get_or_init(|| {
                    parse_text(&this.text, &this.file, this.plant.as_ref())
                        .and_then(scenario::Checked::new)
                })
                .as_ref()
                .map_err(|e| scenario_error(py, e))?;
            if let Err(refused) = checked.runnable(false) {
                return Err(simulation_error(
                    py,
                    format!("{refused} (pass force=True to run anyway)"),
                ));
            }
        }
        let flag = Arc::new(AtomicBool::new(false));
        let options = this.scn.options.clone();
        let scn = &this.scn;
        let watch = flag.clone();
        let (res, wall) = detached(py, &flag, move || {
            let start = Instant::now();
            let r = scn.simulate_observed(options, &*watch);
            let wall = start.elapsed().as_secs_f64();
            // A sampled run's actuation verdict, against the design in continuous time.
            let r = r.map(|t| {
                let limits = ftafc::actuation::ActuationLimits::default();
                let v = scn.actuation(&t, &limits, Some(&*watch));
                (t, v)
            });
            (r, wall)
        })?;
        // An exception of a plant written in Python is the error, not the stop it caused.
        if let Some(e) = this.plant.as_ref().and_then(|p| p.raised()) {
            return Err(e);
        }
        let (traj, verdict) =
            res.map_err(|e| simulation_error(py, format!("{}: {e}", scn.name)))?;
        SimulationResult::new(py, traj, slf.clone().unbind(), wall, verdict)
    }

    /// The state names (`[plant] state_names`, default `x1..xn`).
    #[getter]
    fn state_names(&self) -> Vec<String> {
        self.scn.labels.state_names.clone()
    }

    /// `implementation.sample_time` (s), or `None` in continuous time.
    #[getter]
    fn sample_time(&self) -> Option<f64> {
        self.scn
            .options
            .implementation
            .as_ref()
            .map(|i| i.sample_time)
    }

    /// The table columns of one signal of this scenario's runs (`"x"` gives `["x1", ..,
    /// "xn"]`, `"alpha"` gives `["alpha1", .., "alpha{n-1}"]`, `"u"` gives `["u"]`), named as
    /// `trajectory.csv` and `SimulationResult.columns` name them.
    fn columns_of(&self, signal: &str) -> PyResult<Vec<String>> {
        use ftafc::output::Signal;
        let s = Signal::ALL
            .into_iter()
            .find(|s| s.stem() == signal)
            .ok_or_else(|| {
                let names: Vec<&str> = Signal::ALL.iter().map(|s| s.stem()).collect();
                PyValueError::new_err(format!(
                    "{signal:?}: not a signal (one of {})",
                    names.join(", ")
                ))
            })?;
        Ok(s.indices(self.scn.design.order())
            .map(|i| s.column(i))
            .collect())
    }

    /// The input's name (`[plant] input_name`, default `u`).
    #[getter]
    fn input_name(&self) -> &str {
        &self.scn.labels.input_name
    }

    /// `x(0)`, `thetahat(0)` and `zeta(0)` of the scenario.
    #[getter]
    fn initial_state(&self) -> (Vec<f64>, Vec<f64>, f64) {
        (
            self.scn.x0.clone(),
            self.scn.state0.theta().to_vec(),
            self.scn.state0.zeta,
        )
    }

    /// Whether the control direction is unknown (the Nussbaum law, with the state `zeta`).
    #[getter]
    fn nussbaum(&self) -> bool {
        self.scn.design.direction() == ftafc::design::Direction::Unknown
    }

    /// The control law at one point, for `ftafc.control`: `(fault, u, theta_dot, zeta_dot,
    /// z1, mu, alpha)`. `fault` is `None` where the controller is defined, else why it is not
    /// (the numbers are then zero).
    #[allow(clippy::type_complexity)]
    fn _law(
        &self,
        t: f64,
        x: Vec<f64>,
        theta: Vec<f64>,
        zeta: f64,
    ) -> PyResult<(Option<String>, f64, Vec<f64>, f64, f64, f64, Vec<f64>)> {
        use ftafc::reference::Reference as _;
        let n = self.scn.design.order();
        if x.len() != n || theta.len() != n {
            return Err(PyValueError::new_err(format!(
                "x and thetahat need {n} entries each (got {} and {})",
                x.len(),
                theta.len()
            )));
        }
        let yd = self.scn.reference.jets(t, n);
        let state = ftafc::ControllerState::from_raw(&theta, zeta);
        Ok(
            match self.scn.design.evaluate(t, &x, &yd[..n + 1], &state) {
                Ok(ev) => (
                    None,
                    ev.u,
                    ev.theta_dot().to_vec(),
                    ev.zeta_dot,
                    ev.z()[0],
                    ev.mu()[0],
                    ev.alpha().to_vec(),
                ),
                Err(f) => (
                    Some(f.to_string()),
                    0.0,
                    vec![0.0; n],
                    0.0,
                    0.0,
                    0.0,
                    vec![0.0; n - 1],
                ),
            },
        )
    }

    /// One sample of the board (`[implementation]`), for `ftafc.control`: from the registers
    /// `[thetahat_1..n, zeta, v_prev, pending]` and the measured state at `t`, `(fault, u,
    /// u_cmd, saturated, rate_limited, registers')`. `fault` is `None` where the board computes
    /// `u`, else why it cannot (then `u = u_cmd = 0` and the registers are returned unchanged).
    #[allow(clippy::type_complexity)]
    fn _board_step(
        &self,
        t: f64,
        xm: Vec<f64>,
        registers: Vec<f64>,
    ) -> PyResult<(Option<String>, f64, f64, bool, bool, Vec<f64>)> {
        let n = self.scn.design.order();
        let Some(imp) = self.scn.options.implementation.as_ref() else {
            return Err(PyValueError::new_err(format!(
                "{}: no [implementation] table: a board needs implementation.sample_time",
                self.file
            )));
        };
        if xm.len() != n || registers.len() != n + 3 {
            return Err(PyValueError::new_err(format!(
                "x needs {n} entries and the registers {} (got {} and {})",
                n + 3,
                xm.len(),
                registers.len()
            )));
        }
        let design = self.board_design.get_or_init(|| {
            self.scn
                .design
                .with_evaluator(ftafc::design::Evaluator::Engine)
        });
        let mut board = ftafc::board::Board::new(design, &self.scn.reference, imp, self.scn.state0);
        let mut st = *board.state();
        st.theta[..n].copy_from_slice(&registers[..n]);
        st.zeta = registers[n];
        st.last_v = registers[n + 1];
        st.pending = registers[n + 2];
        board.set_state(st);
        Ok(match board.step(t, &xm) {
            Ok(out) => {
                let s = board.state();
                let mut r = s.theta[..n].to_vec();
                r.extend([s.zeta, s.last_v, s.pending]);
                (None, out.u, out.u_cmd, out.saturated, out.rate_limited, r)
            }
            Err(f) => (Some(f.to_string()), 0.0, 0.0, false, false, registers),
        })
    }

    /// The plant's rates `x' = f(t, x, u) + d(t)` (for `ftafc.control.closed_loop`).
    fn _plant_rates(&self, t: f64, x: Vec<f64>, u: f64) -> PyResult<Vec<f64>> {
        use ftafc::plant::Plant as _;
        let n = self.scn.design.order();
        if x.len() != n {
            return Err(PyValueError::new_err(format!(
                "x needs {n} entries (got {})",
                x.len()
            )));
        }
        let mut dx = vec![0.0; n];
        self.scn.plant.dynamics(t, &x, u, &mut dx);
        Ok(dx)
    }

    /// The controller at one point, as `ftafc eval` prints it (a dict).
    #[pyo3(signature = (t, x, theta = None, zeta = None))]
    fn evaluate<'py>(
        &self,
        py: Python<'py>,
        t: f64,
        x: Vec<f64>,
        theta: Option<Vec<f64>>,
        zeta: Option<f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        match output::evaluation(&self.scn, t, &x, theta.as_deref(), zeta) {
            Ok(v) => to_python(py, &v),
            Err(e @ output::EvaluationError::Input { .. }) => {
                Err(PyValueError::new_err(e.to_string()))
            }
            Err(e) => Err(simulation_error(py, e.to_string())),
        }
    }
}

/// One line of `ftafc check`.
#[pyclass(frozen, get_all, module = "ftafc", name = "CheckLine")]
pub struct CheckLinePy {
    /// The rule's short name (`lambda`, `assumption-1`, `conditioning`, ...).
    name: String,
    /// `"pass"`, `"warn"` or `"fail"`.
    verdict: String,
    /// What was checked, with the numbers.
    message: String,
    /// The dotted key concerned (may be empty).
    key: String,
    /// 1-based line in the scenario text, when the line has a place.
    line: Option<usize>,
    /// 1-based column, when the line has a place.
    column: Option<usize>,
}

#[pymethods]
impl CheckLinePy {
    fn __repr__(&self) -> String {
        format!(
            "CheckLine(name={:?}, verdict={:?}, key={:?}, line={}, message={:?})",
            self.name,
            self.verdict,
            self.key,
            self.line.map_or("None".to_string(), |l| l.to_string()),
            self.message
        )
    }
}

fn check_line(l: &CheckLine) -> CheckLinePy {
    CheckLinePy {
        name: l.rule.to_string(),
        verdict: l.status.name().to_string(),
        message: l.message.clone(),
        key: l.key.clone(),
        line: l.location.map(|p| p.0),
        column: l.location.map(|p| p.1),
    }
}

fn check_lines(py: Python<'_>, text: &str, file: &str) -> PyResult<Vec<CheckLinePy>> {
    let lines = scenario::check(text, file).map_err(|e| scenario_error(py, &e))?;
    Ok(lines.iter().map(check_line).collect())
}

/// The check lines of a scenario text that need not load (a failing design is reported line by
/// line instead of raising); a text that does not parse raises `ScenarioError`.
#[pyfunction]
#[pyo3(signature = (text, file = "<string>".to_string()))]
fn check_toml(py: Python<'_>, text: String, file: String) -> PyResult<Vec<CheckLinePy>> {
    check_lines(py, &text, &file)
}

/// The result of a run: the columns of `trajectory.csv` as NumPy arrays and `summary.json` as a
/// dict.
#[pyclass(frozen, module = "ftafc")]
pub struct SimulationResult {
    /// The column names of `trajectory.csv`, in order.
    #[pyo3(get)]
    columns: Vec<String>,
    /// Every column, one row per output time (`len(t)` x `len(columns)`).
    #[pyo3(get)]
    data: Py<PyArray2<f64>>,
    /// Output times (s).
    #[pyo3(get)]
    t: Py<PyArray1<f64>>,
    /// Plant state, one column per state `x1..xn`.
    #[pyo3(get)]
    x: Py<PyArray2<f64>>,
    /// Control input `u` (the applied input in a sampled run).
    #[pyo3(get)]
    u: Py<PyArray1<f64>>,
    /// Errors `z1..zn`.
    #[pyo3(get)]
    z: Py<PyArray2<f64>>,
    /// Virtual controls `alpha1..alpha{n-1}`.
    #[pyo3(get)]
    alpha: Py<PyArray2<f64>>,
    /// Adaptive parameters `thetahat1..thetahatn`.
    #[pyo3(get)]
    theta: Py<PyArray2<f64>>,
    /// Performance function `mu(t)`.
    #[pyo3(get)]
    mu: Py<PyArray1<f64>>,
    /// Reference `y_d(t)`.
    #[pyo3(get)]
    yd: Py<PyArray1<f64>>,
    /// `e = z1 / mu`.
    #[pyo3(get)]
    e: Py<PyArray1<f64>>,
    /// Nussbaum variable `zeta` (unknown control direction only).
    #[pyo3(get)]
    zeta: Option<Py<PyArray1<f64>>>,
    /// `"completed"` or `"stopped"`.
    #[pyo3(get)]
    status: String,
    /// Why the run stopped (`kind`, `t`, `index`, `message`), or `None`.
    #[pyo3(get)]
    stop_reason: Py<PyAny>,
    /// The scenario that was run.
    scenario: Py<ScenarioPy>,
    /// What `summary` is made from, on first access (`None` in a result rebuilt by pickle,
    /// which carries its summary).
    run: Option<RunParts>,
    summary: OnceLock<serde_json::Value>,
}

/// A run's trajectory, wall time and actuation verdict: what its `summary` is made from.
type RunParts = (
    ftafc::Trajectory,
    f64,
    Option<ftafc::actuation::ActuationVerdict>,
);

impl SimulationResult {
    fn new(
        py: Python<'_>,
        traj: ftafc::Trajectory,
        scenario: Py<ScenarioPy>,
        wall: f64,
        verdict: Option<ftafc::actuation::ActuationVerdict>,
    ) -> PyResult<SimulationResult> {
        let (columns, values) = output::table(&traj);
        let status = if traj.completed() {
            "completed"
        } else {
            "stopped"
        };
        let stop_reason = to_python(
            py,
            &serde_json::json!(ftafc::summary::StopSummary::of(&traj)),
        )?
        .unbind();
        Self::from_table(
            py,
            columns,
            values,
            status,
            stop_reason,
            scenario,
            Some((traj, wall, verdict)),
            OnceLock::new(),
        )
    }

    /// The result of the table `values` (row-major, `columns.len()` per row), as a run or as
    /// pickle rebuilds it.
    #[allow(clippy::too_many_arguments)]
    fn from_table(
        py: Python<'_>,
        columns: Vec<String>,
        values: Vec<f64>,
        status: &str,
        stop_reason: Py<PyAny>,
        scenario: Py<ScenarioPy>,
        run: Option<RunParts>,
        summary: OnceLock<serde_json::Value>,
    ) -> PyResult<SimulationResult> {
        let cols = columns.len();
        if cols == 0 || !values.len().is_multiple_of(cols) {
            return Err(PyValueError::new_err(format!(
                "a table of {} values does not have {cols} columns",
                values.len()
            )));
        }
        let rows = values.len() / cols;
        let n = scenario.get().scn.design.order();
        let col = |c: &str| -> PyResult<usize> {
            columns
                .iter()
                .position(|h| h == c)
                .ok_or_else(|| PyValueError::new_err(format!("the table has no column {c:?}")))
        };
        let pick = |names: &[String]| -> PyResult<Py<PyArray2<f64>>> {
            let idx = names
                .iter()
                .map(|c| col(c))
                .collect::<PyResult<Vec<usize>>>()?;
            let mut out = Vec::with_capacity(rows * idx.len());
            for r in values.chunks(cols) {
                out.extend(idx.iter().map(|&i| r[i]));
            }
            let a = Array2::from_shape_vec((rows, idx.len()), out)
                .map_err(|e| PyValueError::new_err(e.to_string()))?;
            Ok(a.into_pyarray(py).unbind())
        };
        let one = |name: &str| -> PyResult<Py<PyArray1<f64>>> {
            let i = col(name)?;
            let v: Vec<f64> = values.chunks(cols).map(|r| r[i]).collect();
            Ok(PyArray1::from_vec(py, v).unbind())
        };
        use ftafc::output::Signal;
        let names = |s: Signal| -> Vec<String> { s.indices(n).map(|i| s.column(i)).collect() };
        // z1 is a column of its own (beside yd and mu), z2..zn come after the alphas.
        let z: Vec<String> = std::iter::once(Signal::Z1.stem().to_string())
            .chain(names(Signal::Z))
            .collect();
        let zeta = match columns.iter().any(|c| c == Signal::Zeta.stem()) {
            true => Some(one(Signal::Zeta.stem())?),
            false => None,
        };
        Ok(SimulationResult {
            t: one(Signal::T.stem())?,
            x: pick(&names(Signal::X))?,
            u: one(Signal::U.stem())?,
            z: pick(&z)?,
            alpha: pick(&names(Signal::Alpha))?,
            theta: pick(&names(Signal::Theta))?,
            mu: one(Signal::Mu.stem())?,
            yd: one(Signal::Yd.stem())?,
            e: one(Signal::E.stem())?,
            zeta,
            data: Array2::from_shape_vec((rows, cols), values)
                .map_err(|e| PyValueError::new_err(e.to_string()))?
                .into_pyarray(py)
                .unbind(),
            status: status.to_string(),
            stop_reason,
            columns,
            scenario,
            run,
            summary,
        })
    }

    /// `summary.json`, computed once.
    fn summary_value(&self) -> &serde_json::Value {
        self.summary.get_or_init(|| match &self.run {
            Some((traj, wall, verdict)) => {
                output::run_summary(&self.scenario.get().scn, traj, *wall, verdict.as_ref())
                    .to_value()
            }
            // A rebuilt result always carries its summary.
            None => serde_json::Value::Null,
        })
    }
}

/// Rebuilds a pickled [`SimulationResult`] from what its `__reduce__` gave.
#[pyfunction]
fn _simulation_result(
    py: Python<'_>,
    scenario: Py<ScenarioPy>,
    columns: Vec<String>,
    values: Vec<f64>,
    status: String,
    stop_reason: Py<PyAny>,
    summary: String,
) -> PyResult<SimulationResult> {
    if status != "completed" && status != "stopped" {
        return Err(PyValueError::new_err(format!(
            "{status:?}: not a run's status"
        )));
    }
    let summary: serde_json::Value =
        serde_json::from_str(&summary).map_err(|e| PyValueError::new_err(e.to_string()))?;
    SimulationResult::from_table(
        py,
        columns,
        values,
        &status,
        stop_reason,
        scenario,
        None,
        OnceLock::from(summary),
    )
}

#[pymethods]
impl SimulationResult {
    /// `summary.json` of `ftafc run` as a new dict on every access (computed once, on first
    /// access: the conditioning along the run that it reports takes a few milliseconds). A
    /// caller that changes the dict changes its own copy, not the result.
    #[getter]
    fn summary<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_python(py, self.summary_value())
    }

    /// Pickles as its scenario, its table, its status and its summary (so a result can be sent
    /// to another process, or kept): the copy has every array and the same `summary`.
    #[allow(clippy::type_complexity)]
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(
        Bound<'py, PyAny>,
        (
            Py<ScenarioPy>,
            Vec<String>,
            Vec<f64>,
            String,
            Py<PyAny>,
            String,
        ),
    )> {
        let py = slf.py();
        let this = slf.get();
        let values: Vec<f64> = this
            .data
            .bind(py)
            .to_vec()
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        let summary = serde_json::to_string(this.summary_value())
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok((
            py.import("ftafc._native")?.getattr("_simulation_result")?,
            (
                this.scenario.clone_ref(py),
                this.columns.clone(),
                values,
                this.status.clone(),
                this.stop_reason.clone_ref(py),
                summary,
            ),
        ))
    }

    /// One column of `trajectory.csv` by name (`result["x1"]`).
    fn __getitem__<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
        let i = self.columns.iter().position(|c| c == name).ok_or_else(|| {
            pyo3::exceptions::PyKeyError::new_err(format!(
                "{name:?}: not a column (columns: {})",
                self.columns.join(", ")
            ))
        })?;
        self.data
            .bind(py)
            .as_any()
            .get_item((pyo3::types::PySlice::full(py), i))
    }

    /// Whether the run reached `t_end`.
    #[getter]
    fn completed(&self) -> bool {
        self.status == "completed"
    }

    fn __len__(&self, py: Python<'_>) -> usize {
        self.t.bind(py).len().unwrap_or(0)
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        let name = &self.scenario.get().scn.name;
        format!(
            "SimulationResult(scenario={name:?}, status={:?}, rows={}, columns={})",
            self.status,
            self.__len__(py),
            self.columns.len()
        )
    }

    /// The scenario that was run.
    #[getter]
    fn scenario(&self, py: Python<'_>) -> Py<ScenarioPy> {
        self.scenario.clone_ref(py)
    }

    /// The run as python-control's `TimeResponseData` (`ftafc.control.to_control`; needs the
    /// `control` package).
    fn to_control<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        slf.py()
            .import("ftafc.control")?
            .getattr("to_control")?
            .call1((slf,))
    }

    /// The table as a pandas `DataFrame`, one column per `trajectory.csv` column (needs pandas).
    fn to_pandas<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let pd = py.import("pandas").map_err(|_| {
            pyo3::exceptions::PyImportError::new_err("to_pandas needs pandas: pip install pandas")
        })?;
        let kw = PyDict::new(py);
        kw.set_item("columns", PyList::new(py, &self.columns)?)?;
        pd.getattr("DataFrame")?
            .call((self.data.bind(py),), Some(&kw))
    }
}

/// Loads a scenario file (`plant`, `jacobian` as in `Scenario.from_toml`).
#[pyfunction]
#[pyo3(signature = (path, plant = None, jacobian = None))]
fn load(
    py: Python<'_>,
    path: std::path::PathBuf,
    plant: Option<Py<PyAny>>,
    jacobian: Option<Py<PyAny>>,
) -> PyResult<ScenarioPy> {
    let text = read_text(py, &path)?;
    ScenarioPy::from_toml(py, text, path.display().to_string(), plant, jacobian)
}

/// Reads an input file as the command line does: a regular file of at most
/// `ftafc::scenario::MAX_FILE_BYTES` (a FIFO or `/dev/zero` is refused before it is read).
fn read_text(py: Python<'_>, path: &std::path::Path) -> PyResult<String> {
    let file = path.display().to_string();
    let fail = |m: String| key_error(py, &file, "", m);
    let meta = std::fs::metadata(path).map_err(|e| fail(format!("cannot read {file}: {e}")))?;
    if !meta.is_file() {
        return Err(fail(format!(
            "{file}: not a regular file (a FIFO, a device or a folder)"
        )));
    }
    let cap = ftafc::scenario::MAX_FILE_BYTES;
    if meta.len() > cap {
        return Err(fail(format!(
            "{file}: {} bytes, more than the {cap} an input file may have",
            meta.len()
        )));
    }
    use std::io::Read as _;
    let mut text = String::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(cap + 1).read_to_string(&mut text))
        .map_err(|e| fail(format!("cannot read {file}: {e}")))?;
    Ok(text)
}

/// A Python value as TOML (numbers, strings, lists and dicts of them) for a sweep table.
fn toml_of(key: &str, v: &Bound<'_, PyAny>) -> Result<toml_edit::Value, String> {
    if v.is_instance_of::<pyo3::types::PyBool>() {
        return Err(format!("'{key}': a bool is not a value a sweep can vary"));
    }
    if let Ok(i) = v.extract::<i64>() {
        return Ok(i.into());
    }
    if let Ok(x) = v.extract::<f64>() {
        return Ok(x.into());
    }
    if let Ok(s) = v.extract::<String>() {
        return Ok(s.into());
    }
    if let Ok(d) = v.cast::<PyDict>() {
        let mut t = toml_edit::InlineTable::new();
        for (k, x) in d.iter() {
            let k: String = k
                .extract()
                .map_err(|_| format!("'{key}': keys must be strings"))?;
            t.insert(&k, toml_of(key, &x)?);
        }
        return Ok(toml_edit::Value::InlineTable(t));
    }
    if let Ok(it) = v.try_iter() {
        let mut a = toml_edit::Array::new();
        for x in it {
            let x = x.map_err(|e| e.to_string())?;
            a.push(toml_of(key, &x)?);
        }
        return Ok(toml_edit::Value::Array(a));
    }
    Err(format!(
        "'{key}': {} is not a number, a string, a list or a dict",
        v.get_type()
            .name()
            .map(|n| n.to_string())
            .unwrap_or_default()
    ))
}

/// The sweep file text of Python's `grid` / `random` dicts (`samples` and `seed` go into
/// `[random]`), parsed and validated against the scenario; returns `(text, runs, header)`.
#[pyfunction]
#[pyo3(signature = (scenario, grid = None, random = None, samples = None, seed = None))]
fn sweep_plan(
    py: Python<'_>,
    scenario: &ScenarioPy,
    grid: Option<&Bound<'_, PyDict>>,
    random: Option<&Bound<'_, PyDict>>,
    samples: Option<i64>,
    seed: Option<i64>,
) -> PyResult<(String, usize, Vec<String>)> {
    let mut doc = toml_edit::DocumentMut::new();
    doc["base"] = toml_edit::value(scenario.file.clone());
    let file = "<sweep>";
    let mut table = |name: &str,
                     d: Option<&Bound<'_, PyDict>>,
                     extra: &[(&str, Option<i64>)]|
     -> PyResult<()> {
        let mut t = toml_edit::Table::new();
        for (k, v) in extra {
            if let Some(v) = v {
                t.insert(k, toml_edit::value(*v));
            }
        }
        if let Some(d) = d {
            for (k, v) in d.iter() {
                let k: String = k
                    .extract()
                    .map_err(|_| PyTypeError::new_err("sweep: keys must be strings"))?;
                let v = toml_of(&k, &v).map_err(|m| key_error(py, file, &k, m))?;
                t.insert(&k, toml_edit::Item::Value(v));
            }
        }
        if !t.is_empty() {
            doc[name] = toml_edit::Item::Table(t);
        }
        Ok(())
    };
    table("grid", grid, &[])?;
    if random.is_some() || samples.is_some() || seed.is_some() {
        table("random", random, &[("samples", samples), ("seed", seed)])?;
    }
    let text = doc.to_string();
    // The sweep file is made here from Python dicts: an error names the key, and has no line
    // (docs/python.md), as with_values' do.
    let from_dicts = |e: ScenarioError| {
        if e.file == file {
            key_error(py, file, &e.key, e.message.clone())
        } else {
            scenario_error(py, &e)
        }
    };
    let sw = Sweep::parse(&text, file).map_err(from_dicts)?;
    sw.validate(&scenario.text, &scenario.file)
        .map_err(from_dicts)?;
    let runs = sw.len().filter(|&r| r <= sweep::MAX_RUNS).ok_or_else(|| {
        key_error(
            py,
            file,
            "",
            format!("more than {:e} runs", sweep::MAX_RUNS as f64),
        )
    })?;
    let header = sweep::header(&sw.keys(), scenario.scn.design.order());
    Ok((text, runs, header))
}

/// A field of `runs.csv` as a Python value: `None` when empty, a bool, an int or a float by
/// its column, a varied value as the sweep wrote it, a string otherwise.
fn field<'py>(
    py: Python<'py>,
    column: &str,
    raw: &str,
    varied: Option<&sweep::Value>,
) -> PyResult<Bound<'py, PyAny>> {
    if let Some(v) = varied {
        return Ok(match v {
            sweep::Value::Num(x) => x.into_pyobject(py)?.into_any(),
            sweep::Value::Int(i) => i.into_pyobject(py)?.into_any(),
            sweep::Value::Str(s) => s.into_pyobject(py)?.into_any(),
        });
    }
    if raw.is_empty() {
        return Ok(py.None().into_bound(py));
    }
    Ok(match column {
        "status" | "stop_reason" | "actuation" => {
            let s = if raw.starts_with('"') {
                raw[1..raw.len() - 1].replace("\"\"", "\"")
            } else {
                raw.to_string()
            };
            s.into_pyobject(py)?.into_any()
        }
        "funnel_held" | "settled" => pyo3::types::PyBool::new(py, raw == "true")
            .to_owned()
            .into_any(),
        "steps" | "controller_samples" => raw
            .parse::<u64>()
            .map_err(|e| PyValueError::new_err(e.to_string()))?
            .into_pyobject(py)?
            .into_any(),
        _ => raw
            .parse::<f64>()
            .map_err(|e| PyValueError::new_err(format!("{column}: {e}")))?
            .into_pyobject(py)?
            .into_any(),
    })
}

/// Runs the sweep runs `indices` (on `jobs` threads, default every core, with the GIL
/// released) and returns their rows of `runs.csv` as dicts, in the order of `indices`;
/// `wall_time_s` only with `timings`.
#[pyfunction]
#[pyo3(signature = (scenario_text, scenario_file, sweep_text, indices, jobs = None, timings = false))]
fn sweep_rows<'py>(
    py: Python<'py>,
    scenario_text: String,
    scenario_file: String,
    sweep_text: String,
    indices: Vec<usize>,
    jobs: Option<usize>,
    timings: bool,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let sw = Sweep::parse(&sweep_text, "<sweep>").map_err(|e| scenario_error(py, &e))?;
    let base =
        scenario::load(&scenario_text, &scenario_file).map_err(|e| scenario_error(py, &e))?;
    let n = base.design.order();
    let total = sw.len().unwrap_or(usize::MAX);
    if let Some(&bad) = indices.iter().find(|&&i| i >= total) {
        return Err(PyValueError::new_err(format!(
            "run {bad} is beyond the sweep's {total} runs"
        )));
    }
    // No more threads than runs (jobs=5000 on two runs starts two).
    let jobs = workers(jobs)?.min(indices.len()).max(1);
    let flag = Arc::new(AtomicBool::new(false));
    let (sw_ref, text, file, idx) = (&sw, &scenario_text, &scenario_file, &indices);
    let flag2 = flag.clone();
    let rows = detached(py, &flag, move || {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(jobs).build();
        let run = || {
            idx.par_iter()
                .map(|&i| {
                    let r = sweep::run_row(sw_ref, text, file, n, i, Some(&*flag2));
                    (sw_ref.point(i), r.fields)
                })
                .collect::<Vec<_>>()
        };
        pool.map(|p| p.install(run))
    })?
    .map_err(|e| simulation_error(py, format!("cannot start the worker threads: {e}")))?;
    if flag.load(Ordering::SeqCst) {
        return Err(PyKeyboardInterrupt::new_err("sweep interrupted"));
    }
    let header = sweep::header(&sw.keys(), n);
    let nkeys = sw.keys().len();
    let mut out = Vec::with_capacity(rows.len());
    for (&i, (point, fields)) in indices.iter().zip(&rows) {
        let d = PyDict::new(py);
        d.set_item("index", i)?;
        for (c, (col, raw)) in header[1..].iter().zip(fields).enumerate() {
            if col == "wall_time_s" && !timings {
                continue;
            }
            let varied = (c < nkeys).then(|| &point[c].1);
            // A varied key's column is the key as written (unquoted).
            let name = if c < nkeys { point[c].0.as_str() } else { col };
            d.set_item(name, field(py, col, raw, varied)?)?;
        }
        out.push(d);
    }
    Ok(out)
}

/// The number of worker threads for `jobs`: every core by default, at least 1, at most
/// four per core (more threads than that only contend); 0 is refused as the CLI refuses it.
fn workers(jobs: Option<usize>) -> PyResult<usize> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    match jobs {
        Some(0) => Err(PyValueError::new_err("jobs=0: needs at least one worker")),
        Some(j) => Ok(j.min(4 * cores)),
        None => Ok(cores),
    }
}

/// A tune file's text, and its base scenario's text and path (relative to the tune file), as
/// `ftafc tune` reads them.
#[pyfunction]
fn tune_files(py: Python<'_>, path: std::path::PathBuf) -> PyResult<(String, String, String)> {
    let file = path.display().to_string();
    let text = read_text(py, &path)?;
    let tune = ftafc::tune::Tune::parse(&text, &file).map_err(|e| scenario_error(py, &e))?;
    let base = path
        .parent()
        .unwrap_or(std::path::Path::new("."))
        .join(&tune.base);
    let base_text = read_text(py, &base)?;
    Ok((text, base_text, base.display().to_string()))
}

/// Runs a tune file (its text and name, and its base scenario's text and name) as
/// `ftafc tune` does: returns `tune.json` (JSON text), `tune.csv` and `tuned.toml` (`None`
/// without a feasible design). The GIL is released while it runs.
#[pyfunction]
#[pyo3(signature = (tune_text, tune_file, base_text, base_file, jobs = None, holdout = 8, frontier = None, largest = false, runner = None))]
#[allow(clippy::too_many_arguments)]
fn tune_run(
    py: Python<'_>,
    tune_text: String,
    tune_file: String,
    base_text: String,
    base_file: String,
    jobs: Option<usize>,
    holdout: usize,
    frontier: Option<String>,
    largest: bool,
    runner: Option<Py<PyAny>>,
) -> PyResult<(String, String, Option<String>)> {
    use ftafc::tune::report;
    let tune =
        ftafc::tune::Tune::parse(&tune_text, &tune_file).map_err(|e| scenario_error(py, &e))?;
    tune.validate(&base_text, &base_file)
        .map_err(|e| scenario_error(py, &e))?;
    let frontier = match &frontier {
        Some(k) => Some(tune.vary.iter().position(|p| &p.key == k).ok_or_else(|| {
            PyValueError::new_err(format!("frontier={k:?}: not a key of [vary]"))
        })?),
        None => None,
    };
    let largest =
        largest || frontier.is_some_and(|i| tune.vary[i].key == "implementation.sample_time");
    let settings = report::Settings {
        jobs: workers(jobs)?,
        holdout,
        frontier,
        largest,
    };
    let flag = Arc::new(AtomicBool::new(false));
    let watch = flag.clone();
    let (t, bt, bf) = (&tune, &base_text, &base_file);
    let file = tune_file.clone();
    let runner = runner.map(PyRunner);
    let (r, wall) = detached(py, &flag, move || {
        let start = Instant::now();
        let mut p = ftafc::tune::search::Problem::new(t, bt, bf);
        p.runner = runner
            .as_ref()
            .map(|r| r as &dyn ftafc::tune::search::CandidateRunner);
        let r = report::run(
            &p,
            &file,
            &settings,
            &[],
            &*watch,
            &ftafc::tune::search::Unobserved,
        );
        (r, start.elapsed().as_secs_f64())
    })?;
    let r = r.map_err(|m| simulation_error(py, format!("{tune_file}: {m}")))?;
    let doc = report::document(&tune, &r, wall);
    let tuned = report::tuned_text(&tune, &r, &base_text)
        .transpose()
        .map_err(|m| simulation_error(py, m))?;
    Ok((doc.to_string(), report::csv(&tune, &r), tuned))
}

/// A Python callable as the runner of a tune's candidates: called with the values of the
/// varied keys, it returns [`tune_candidate`]'s JSON (from wherever it ran them).
struct PyRunner(Py<PyAny>);

impl ftafc::tune::search::CandidateRunner for PyRunner {
    fn run(&self, values: &[f64]) -> Result<ftafc::tune::search::Evaluated, String> {
        Python::attach(|py| {
            let r = self
                .0
                .call1(py, (values.to_vec(),))
                .map_err(|e| e.to_string())?;
            let text: String = r.extract(py).map_err(|e: PyErr| e.to_string())?;
            serde_json::from_str(&text).map_err(|e| format!("not a candidate's result: {e}"))
        })
    }
}

/// One candidate of a tune's search (the values of its varied keys) on every case, as the
/// search scores it: JSON of `Evaluated`. What an executor's task of `tune()` runs.
#[pyfunction]
fn tune_candidate(
    py: Python<'_>,
    tune_text: String,
    tune_file: String,
    base_text: String,
    base_file: String,
    values: Vec<f64>,
) -> PyResult<String> {
    let tune =
        ftafc::tune::Tune::parse(&tune_text, &tune_file).map_err(|e| scenario_error(py, &e))?;
    tune.validate(&base_text, &base_file)
        .map_err(|e| scenario_error(py, &e))?;
    if values.len() != tune.vary.len() {
        return Err(PyValueError::new_err(format!(
            "{} values for the {} keys of [vary]",
            values.len(),
            tune.vary.len()
        )));
    }
    let flag = Arc::new(AtomicBool::new(false));
    let watch = flag.clone();
    let (t, bt, bf) = (&tune, &base_text, &base_file);
    let e = detached(py, &flag, move || {
        let p = ftafc::tune::search::Problem::new(t, bt, bf);
        let (runs, feasible, objective, cost) = p.evaluate(&values, &p.cases(), &*watch);
        ftafc::tune::search::Evaluated {
            runs,
            feasible,
            objective,
            cost,
        }
    })?;
    serde_json::to_string(&e).map_err(|e| simulation_error(py, e.to_string()))
}

/// `ftafc implementable` on a scenario: `implementable.json` as JSON text (the GIL is
/// released while it runs).
#[pyfunction]
#[pyo3(signature = (scenario, min = ftafc::implementation::DEFAULT_SEARCH[0], max = ftafc::implementation::DEFAULT_SEARCH[1], max_saturation = ftafc::actuation::DEFAULT_MAX_SATURATION, max_chattering = ftafc::actuation::DEFAULT_MAX_CHATTERING))]
fn implementable(
    py: Python<'_>,
    scenario: &Bound<'_, ScenarioPy>,
    min: f64,
    max: f64,
    max_saturation: f64,
    max_chattering: f64,
) -> PyResult<String> {
    let this = scenario.get();
    let limits = ftafc::actuation::ActuationLimits {
        max_saturation,
        max_chattering,
        ..Default::default()
    };
    ftafc::scenario::implementable::check_range(min, max, this.scn.options.t_end, &limits)
        .map_err(|e| PyValueError::new_err(format!("{}={}: {}", e.argument, e.value, e.problem)))?;
    let flag = Arc::new(AtomicBool::new(false));
    let watch = flag.clone();
    let (scn, file) = (&this.scn, &this.file);
    let doc = detached(py, &flag, move || {
        ftafc::scenario::implementable::search(
            scn,
            file,
            min,
            max,
            &limits,
            &*watch,
            &mut |_, _| {},
        )
    })?;
    Ok(doc.to_string())
}

/// `ftafc feasibility` on a scenario (`mode` "set" or "simulate"): `feasibility.json` as JSON
/// text (the GIL is released while it runs).
#[pyfunction]
#[pyo3(signature = (scenario, mode = "set"))]
fn feasibility(py: Python<'_>, scenario: &Bound<'_, ScenarioPy>, mode: &str) -> PyResult<String> {
    use ftafc::scenario::feasibility::{Mode, find};
    let mode = match mode {
        "set" => Mode::Set,
        "simulate" => Mode::Simulate,
        other => {
            return Err(PyValueError::new_err(format!(
                "mode={other:?}: expected \"set\" or \"simulate\""
            )));
        }
    };
    let this = scenario.get();
    let flag = Arc::new(AtomicBool::new(false));
    let scn = &this.scn;
    let found = detached(py, &flag, move || find(scn, mode))?;
    let found = found.map_err(|e| key_error(py, &this.file, &e.key, e.message))?;
    Ok(found.document.to_string())
}

/// The ftafc library's version.
#[pyfunction]
fn version() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<ScenarioPy>()?;
    m.add_class::<CheckLinePy>()?;
    m.add_class::<SimulationResult>()?;
    m.add_function(wrap_pyfunction!(load, m)?)?;
    m.add_function(wrap_pyfunction!(check_toml, m)?)?;
    m.add_function(wrap_pyfunction!(sweep_plan, m)?)?;
    m.add_function(wrap_pyfunction!(sweep_rows, m)?)?;
    m.add_function(wrap_pyfunction!(tune_run, m)?)?;
    m.add_function(wrap_pyfunction!(tune_candidate, m)?)?;
    m.add_function(wrap_pyfunction!(tune_files, m)?)?;
    m.add_function(wrap_pyfunction!(implementable, m)?)?;
    m.add_function(wrap_pyfunction!(feasibility, m)?)?;
    m.add_function(wrap_pyfunction!(version, m)?)?;
    m.add_function(wrap_pyfunction!(_simulation_result, m)?)?;
    Ok(())
}
