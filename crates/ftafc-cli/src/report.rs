//! Output files: `trajectory.csv`, `summary.json`, written atomically (an exclusive temporary
//! file in the same folder, then a rename), so an interrupted run never leaves a half-written
//! file and no file outside the output folder is touched.

use anyhow::{Context, Result};
use ftafc::scenario::{PlantSource, Scenario};
use ftafc::{Direction, Trajectory};
use serde_json::{Value, json};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// Temporary files being written, so that a process ended by a signal removes them.
static PENDING: std::sync::Mutex<Vec<PathBuf>> = std::sync::Mutex::new(Vec::new());

/// Removes every temporary file still being written (called before the process exits on a
/// signal).
pub fn remove_pending() {
    if let Ok(p) = PENDING.lock() {
        for f in p.iter() {
            let _ = std::fs::remove_file(f);
        }
    }
}

/// Writes `bytes` to `path` atomically: into a new temporary file in the same folder (created
/// exclusively, with an unpredictable name, never through a symlink), then renamed over
/// `path` (a symlink at `path` is replaced, its target untouched). The temporary is removed on
/// every failure path, and by [`remove_pending`] when a signal ends the process.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let tmp = tempfile::Builder::new()
        .prefix(".ftafc-")
        .suffix(".tmp")
        .tempfile_in(&dir)
        .with_context(|| format!("cannot create a temporary file in {}", dir.display()))?;
    let registered = tmp.path().to_path_buf();
    if let Ok(mut p) = PENDING.lock() {
        p.push(registered.clone());
    }
    let r = finish_atomic(tmp, path, bytes);
    if let Ok(mut p) = PENDING.lock() {
        p.retain(|f| *f != registered);
    }
    r
}

fn finish_atomic(mut tmp: tempfile::NamedTempFile, path: &Path, bytes: &[u8]) -> Result<()> {
    tmp.write_all(bytes)
        .and_then(|_| tmp.flush())
        .with_context(|| format!("cannot write {}", path.display()))?;
    tmp.as_file().sync_all().ok();
    tmp.persist(path)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {}", path.display(), e.error))?;
    Ok(())
}

/// An exclusive lock on an output folder for the lifetime of the value: a second `ftafc`
/// writing into the same folder gets a clear error instead of a mixed folder. The lock is the
/// operating system's (released when the process ends, however it ends).
pub struct FolderLock {
    _file: std::fs::File,
}

impl FolderLock {
    pub fn acquire(dir: &Path) -> Result<FolderLock> {
        let path = dir.join(".ftafc.lock");
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .with_context(|| format!("cannot create the lock file {}", path.display()))?;
        match file.try_lock() {
            Ok(()) => Ok(FolderLock { _file: file }),
            Err(std::fs::TryLockError::WouldBlock) => anyhow::bail!(
                "{} is in use by another ftafc run (lock {}); choose another --out or wait",
                dir.display(),
                path.display()
            ),
            Err(std::fs::TryLockError::Error(e)) => {
                Err(e).with_context(|| format!("cannot lock {}", path.display()))
            }
        }
    }
}

/// Prepares an output folder before any computation: creates it, checks that a file can be
/// written there, refuses when one of `outputs` would overwrite `input` (the scenario file),
/// and locks it.
pub fn prepare_out(dir: &Path, input: Option<&Path>, outputs: &[&str]) -> Result<FolderLock> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    if let Some(input) = input
        && let Ok(inp) = std::fs::canonicalize(input)
    {
        for o in outputs {
            if let Ok(p) = std::fs::canonicalize(dir.join(o))
                && p == inp
            {
                anyhow::bail!(
                    "--out {}: writing {o} there would overwrite the scenario file {}",
                    dir.display(),
                    input.display()
                );
            }
        }
    }
    tempfile::Builder::new()
        .prefix(".ftafc-")
        .tempfile_in(dir)
        .with_context(|| format!("--out {}: cannot write there", dir.display()))?;
    FolderLock::acquire(dir)
}

/// Which optional columns a run's CSV has: `u_cmd` where the actuator can clip the command,
/// `xm1..xmn` where the measured state can differ from the true one (sampled runs).
#[derive(Clone, Copy, Debug, Default)]
pub struct Columns {
    pub u_cmd: bool,
    pub measured: bool,
}

impl Columns {
    pub fn of(traj: &Trajectory) -> Columns {
        traj.options
            .implementation
            .as_ref()
            .map_or(Columns::default(), |i| Columns {
                u_cmd: i.limits_input() || i.delay != ftafc::Delay::None,
                measured: i.measures_inexactly(),
            })
    }
}

/// The CSV columns: `t, x1..xn, yd, z1, mu, e, alpha1..alpha{n-1}, z2..zn, u`, then `u_cmd`
/// and `xm1..xmn` where [`Columns`] says so, `theta1..thetan`, then `zeta, N` for the Nussbaum
/// controller.
pub fn csv_header(n: usize, nussbaum: bool, c: Columns) -> Vec<String> {
    let mut h = vec!["t".to_string()];
    h.extend((1..=n).map(|i| format!("x{i}")));
    h.extend(["yd", "z1", "mu", "e"].map(String::from));
    h.extend((1..n).map(|i| format!("alpha{i}")));
    h.extend((2..=n).map(|i| format!("z{i}")));
    h.push("u".into());
    if c.u_cmd {
        h.push("u_cmd".into());
    }
    if c.measured {
        h.extend((1..=n).map(|i| format!("xm{i}")));
    }
    h.extend((1..=n).map(|i| format!("theta{i}")));
    if nussbaum {
        h.push("zeta".into());
        h.push("N".into());
    }
    h
}

/// The trajectory as CSV text, every number in its shortest round-trip form (full precision).
pub fn csv(traj: &Trajectory) -> String {
    let n = traj.n;
    let c = Columns::of(traj);
    let mut out = csv_header(n, traj.nussbaum, c).join(",");
    out.push('\n');
    for s in &traj.samples {
        let mut row: Vec<f64> = vec![s.t];
        row.extend_from_slice(&s.x[..n]);
        row.extend([s.yd, s.z[0], s.mu, s.e]);
        row.extend_from_slice(&s.alpha[..n - 1]);
        row.extend_from_slice(&s.z[1..n]);
        row.push(s.u);
        if c.u_cmd {
            row.push(s.u_cmd);
        }
        if c.measured {
            row.extend_from_slice(&s.xm[..n]);
        }
        row.extend_from_slice(&s.theta[..n]);
        if traj.nussbaum {
            row.push(s.zeta);
            row.push(s.nussbaum);
        }
        for (i, v) in row.iter().enumerate() {
            if i > 0 {
                out.push(',');
            }
            let _ = write!(out, "{v:?}");
        }
        out.push('\n');
    }
    out
}

/// The `[implementation]` settings as JSON (`null` in continuous time).
pub fn implementation(i: Option<&ftafc::Implementation>) -> Value {
    let Some(i) = i else { return Value::Null };
    json!({
        "sample_time": i.sample_time,
        "u_min": i.u_min,
        "u_max": i.u_max,
        "u_rate": i.u_rate,
        "noise_std": i.noise_std,
        "noise_seed": i.noise_seed,
        "delay": match i.delay {
            ftafc::Delay::None => json!(0),
            ftafc::Delay::OneSample => json!("one-sample"),
        },
        "quantization": i.quantization,
    })
}

/// The parameters a run used, as JSON (for `summary.json`).
pub fn parameters(s: &Scenario) -> Value {
    let d = &s.design;
    let p = d.performance();
    let plant = match &s.plant_source {
        PlantSource::Builtin(b) => json!({ "builtin": b }),
        PlantSource::Expressions { f, disturbance } => json!({
            "f": f,
            "disturbance": disturbance,
            "constants": s.constants.iter().map(|(k, v)| (k.clone(), json!(v))).collect::<serde_json::Map<_, _>>(),
        }),
    };
    let fuzzy: Vec<Value> = (0..d.order())
        .map(|k| json!({ "centers": d.fuzzy().centers(k), "width": d.fuzzy().width(k) }))
        .collect();
    json!({
        "n": d.order(),
        "plant": plant,
        "initial_state": s.x0,
        "reference": { "y": s.reference_source },
        "constraints": { "k": d.k_c() },
        "performance": { "lambda": p.lambda, "mu0": p.mu0, "mu_t0": p.mu_t0, "tau": p.tau },
        "controller": {
            "direction": d.direction().name(),
            "k": d.k(), "a": d.a(), "beta": d.beta(), "sigma": d.sigma(),
            "theta0": s.state0.theta(),
            "zeta0": if d.direction() == Direction::Unknown { json!(s.state0.zeta) } else { Value::Null },
            "fuzzy": fuzzy,
        },
        "simulation": {
            "t_end": s.options.t_end, "output_step": s.options.output_step,
            "rtol": s.options.rtol, "atol": s.options.atol,
            "method": s.options.method.name(), "newton_tolerance": s.options.newton_tolerance,
            "max_steps": s.options.max_steps,
            "coordinates": s.options.coordinates.name(),
        },
        "implementation": implementation(s.options.implementation.as_ref()),
    })
}

/// What `implementable.json` keeps of one sampled run.
pub fn trial(t: &Trajectory) -> Value {
    let stop = t.stop.as_ref().map_or(
        Value::Null,
        |r| json!({ "kind": r.kind(), "t": num(r.t()), "message": r.to_string() }),
    );
    json!({
        "status": if t.completed() { "completed" } else { "stopped" },
        "stop_reason": stop,
        "t_stop": t.stop.as_ref().map_or(Value::Null, |r| num(r.t())),
        "funnel_held": t.metrics().funnel_held,
        "controller_samples": t.sampled.map(|s| s.samples),
        "saturated_fraction": t.sampled.map_or(Value::Null, |s| num(s.saturated_fraction())),
        "max_abs_u": num(t.metrics().max_abs_u),
    })
}

/// JSON numbers must be finite; anything else becomes null.
pub fn num(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

/// `summary.json`.
pub fn summary(
    s: &Scenario,
    traj: &Trajectory,
    wall: f64,
    extra: serde_json::Map<String, Value>,
) -> Value {
    let m = traj.metrics();
    let stop = match &traj.stop {
        None => Value::Null,
        Some(r) => {
            json!({ "kind": r.kind(), "t": num(r.t()), "index": r.index(), "message": r.to_string() })
        }
    };
    let mut v = json!({
        "scenario": s.name,
        "status": if traj.completed() { "completed" } else { "stopped" },
        "stop_reason": stop,
        "T0": num(m.t0),
        "mu_t0": num(m.mu_t0),
        "max_abs_z1_after_T0": m.max_abs_z1_after_t0.map_or(Value::Null, num),
        "settled": m.settled,
        "funnel_held": m.funnel_held,
        "constraint_margin": m.constraint_margin.iter().map(|&v| num(v)).collect::<Vec<_>>(),
        "virtual_control_margin": m.virtual_control_margin.iter().map(|&v| num(v)).collect::<Vec<_>>(),
        "max_abs_u": num(m.max_abs_u),
        "max_abs_u_after_T0": m.max_abs_u_after_t0.map_or(Value::Null, num),
        "u_error_estimate": traj.u_error.map_or(Value::Null, |e| json!({
            "max": num(e.max),
            "max_after_T0": e.max_after_t0.map_or(Value::Null, num),
            "range_after_T0": e.range_after_t0.map_or(Value::Null, num),
            "relative_after_T0": e.relative_after_t0().map_or(Value::Null, num),
            "resolved": e.resolved(),
        })),
        "implementation": implementation(traj.options.implementation.as_ref()),
        "saturated_fraction": traj.sampled.map_or(Value::Null, |st| num(st.saturated_fraction())),
        "rate_limited_fraction": traj.sampled.map_or(Value::Null, |st| num(st.rate_limited_fraction())),
        "controller_samples": traj.sampled.map_or(Value::Null, |st| json!(st.samples)),
        "samples": traj.samples.len(),
        "t_last": traj.samples.last().map_or(Value::Null, |x| num(x.t)),
        "steps": traj.stats.steps,
        "rhs_evaluations": traj.stats.rhs_evaluations,
        "jacobian_evaluations": traj.stats.jacobian_evaluations,
        "jvp_evaluations": traj.stats.jvp_evaluations,
        "linear_solver_setups": traj.stats.linear_solver_setups,
        "error_test_failures": traj.stats.error_test_failures,
        "newton_failures": traj.stats.newton_failures,
        "newton_iterations": traj.stats.newton_iterations,
        "t_stop": traj.stop.as_ref().map_or(Value::Null, |r| num(r.t())),
        "wall_time_s": wall,
        "ftafc_version": env!("CARGO_PKG_VERSION"),
        "parameters": parameters(s),
    });
    if let Value::Object(map) = &mut v {
        map.extend(extra);
    }
    v
}
