//! `ftafc implementable`: the largest sample period at which the design holds (SPEC §5b), and
//! the largest at which it holds with actuation `ok` (not saturated, not a relay, not
//! chattering).

use crate::run::sample_period_estimate;
use crate::{EXIT_STOPPED, default_out, interrupt_flag, load, report, watched};
use anyhow::{Result, bail};
use ftafc::actuation::{self, ActuationLimits};
use ftafc::implementation::{Search, Trial, largest_sample_time};
use ftafc::output;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

/// What the search keeps of one sampled run.
#[derive(Clone)]
struct Tried {
    holds: bool,
    ok: bool,
    json: Value,
}

/// `ftafc implementable FILE`: sampled runs from `--max` down, then bisection, once for the
/// funnel and the constraints and once more (below the first answer, reusing its runs) for
/// actuation `ok`; writes `implementable.json`.
pub fn implementable(
    file: &Path,
    out: Option<PathBuf>,
    lo: f64,
    hi: f64,
    limits: ActuationLimits,
) -> Result<u8> {
    let scn = load(file)?;
    if !(lo.is_finite() && lo > 0.0 && hi.is_finite() && lo < hi) {
        bail!("--min {lo} and --max {hi}: need finite 0 < min < max");
    }
    if hi > scn.options.t_end {
        bail!(
            "--max {hi}: longer than the run (simulation.t_end = {} s)",
            scn.options.t_end
        );
    }
    if !(limits.max_saturation.is_finite() && (0.0..=1.0).contains(&limits.max_saturation)) {
        bail!(
            "--max-saturation {}: needs a share in [0, 1]",
            limits.max_saturation
        );
    }
    if !(limits.max_chattering.is_finite() && limits.max_chattering >= 1.0) {
        bail!(
            "--max-chattering {}: needs a finite ratio >= 1",
            limits.max_chattering
        );
    }
    let out = default_out(file, out);
    let _lock = report::prepare_out(&out, Some(file), &["implementable.json"])?;
    let base = scn
        .options
        .implementation
        .clone()
        .unwrap_or_else(|| ftafc::Implementation::new(hi));
    let flag = interrupt_flag();
    let estimate = sample_period_estimate(&scn);
    say!(
        "{}: largest sample period in [{lo:e}, {hi:e}] s, by sampled runs over {} s",
        scn.name,
        scn.options.t_end
    );
    let start = std::time::Instant::now();
    // The same design in continuous time, once: the reference of the chattering verdict.
    let reference = watched(|| scn.continuous_variation(Some(&*flag)));
    match reference {
        Some(v) => say!("  continuous design: total variation of u after T0 {v:.4e} per s"),
        None => say!(
            "  continuous design: did not reach T0 completed; chattering is not assessed (saturation is)"
        ),
    }
    let mut tried: BTreeMap<u64, Tried> = BTreeMap::new();
    let mut order: Vec<f64> = Vec::new();
    let mut run = |ts: f64| -> Tried {
        if let Some(t) = tried.get(&ts.to_bits()) {
            return t.clone();
        }
        let mut o = scn.options.clone();
        let mut imp = base.clone();
        imp.sample_time = ts;
        o.implementation = Some(imp);
        let traj = watched(|| scn.simulate_observed(o, &*flag));
        let t = match &traj {
            Ok(t) => {
                let v = actuation::assess(t, reference, &limits);
                let holds = t.held();
                let mut json = output::trial(t);
                if let Value::Object(m) = &mut json {
                    m.extend(output::actuation(v.as_ref(), &limits));
                }
                let what = match (&t.stop, holds) {
                    (None, true) => {
                        format!("holds; actuation {}", v.map_or("n/a", |v| v.verdict.name()))
                    }
                    (None, false) => "completed, but a margin is not positive".into(),
                    (Some(r), _) => format!("stopped: {r}"),
                };
                say!("  Ts = {ts:.4e} s: {what}");
                let ok = holds && v.is_some_and(|v| v.verdict == actuation::Actuation::Ok);
                Tried { holds, ok, json }
            }
            Err(e) => {
                say!("  Ts = {ts:.4e} s: error: {e}");
                Tried {
                    holds: false,
                    ok: false,
                    json: json!({ "status": "error", "message": e.to_string() }),
                }
            }
        };
        tried.insert(ts.to_bits(), t.clone());
        order.push(ts);
        t
    };
    let ratio = ftafc::implementation::SEARCH_RATIO;
    let trial = |ts: f64, holds: bool| Trial {
        sample_time: ts,
        holds,
        run: (),
    };
    let held: Search<()> = largest_sample_time(lo, hi, ratio, |ts| trial(ts, run(ts).holds));
    let actuated: Option<Search<()>> = match held.largest {
        Some(top) if !flag.load(Ordering::Relaxed) => {
            // Actuation `ok` implies holding: search below the first answer only.
            let search_lo = lo.min(top);
            if top > search_lo {
                Some(largest_sample_time(search_lo, top, ratio, |ts| {
                    trial(ts, run(ts).ok)
                }))
            } else {
                let ok = run(top).ok;
                Some(Search {
                    largest: ok.then_some(top),
                    smallest_failing: (!ok).then_some(top),
                    trials: Vec::new(),
                })
            }
        }
        _ => None,
    };
    let interrupted = flag.load(Ordering::Relaxed);
    let wall = start.elapsed().as_secs_f64();
    let runs: Vec<Value> = order
        .iter()
        .map(|ts| {
            let t = &tried[&ts.to_bits()];
            let mut v = json!({ "sample_time": ts, "holds": t.holds, "actuation_ok": t.ok });
            if let (Value::Object(m), Value::Object(r)) = (&mut v, &t.json) {
                m.extend(r.clone());
            }
            v
        })
        .collect();
    let answer = |s: Option<&Search<()>>| {
        if interrupted {
            (None, None)
        } else {
            s.map_or((None, None), |s| (s.largest, s.smallest_failing))
        }
    };
    let (largest, failing) = answer(Some(&held));
    let (largest_ok, failing_ok) = answer(actuated.as_ref());
    let doc = json!({
        "scenario": scn.name,
        "file": file.display().to_string(),
        "t_end": scn.options.t_end,
        "bounds": [lo, hi],
        "ratio": ratio,
        "implementation": output::implementation(Some(&base)),
        "largest_sample_time": largest,
        "smallest_failing_sample_time": failing,
        "largest_sample_time_actuation_ok": largest_ok,
        "smallest_failing_sample_time_actuation_ok": failing_ok,
        "actuation_limits": {
            "max_saturation": limits.max_saturation,
            "relay": limits.relay,
            "max_chattering": limits.max_chattering,
        },
        "reference_u_total_variation": reference.map(output::num),
        "estimate_2_over_lambda_max": estimate.map(output::num),
        "interrupted": interrupted,
        "runs": runs,
        "wall_time_s": wall,
        "ftafc_version": env!("CARGO_PKG_VERSION"),
    });
    let text = serde_json::to_string_pretty(&doc)? + "\n";
    report::write_atomic(&out.join("implementable.json"), text.as_bytes())?;
    if interrupted {
        say!("  interrupted: no answer");
    } else {
        let line = |what: &str, l: Option<f64>, f: Option<f64>| match l {
            Some(ts) => say!(
                "  {what}: {ts:.4e} s ({:.4e} Hz){}",
                1.0 / ts,
                f.map_or(" (the upper bound)".into(), |f| format!(
                    "; fails at {f:.4e} s"
                ))
            ),
            None => say!("  {what}: none in [{lo:e}, {hi:e}] s"),
        };
        line(
            "largest sample period, funnel and constraints held",
            largest,
            failing,
        );
        line(
            &format!(
                "largest sample period with actuation ok (clipped <= {:.0} %, variation <= {}x continuous)",
                100.0 * limits.max_saturation,
                limits.max_chattering
            ),
            largest_ok,
            failing_ok,
        );
    }
    if let Some(e) = estimate {
        say!("  estimate from the conditioning: Ts < 2 / max|eig(J)| = {e:.4e} s");
    }
    say!("  wrote {}", out.join("implementable.json").display());
    Ok(if interrupted { EXIT_STOPPED } else { 0 })
}
