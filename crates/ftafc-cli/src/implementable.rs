//! `ftafc implementable`: the largest sample period at which the design holds (SPEC §5b).

use crate::run::sample_period_estimate;
use crate::{EXIT_STOPPED, default_out, interrupt_flag, load, report, watched};
use anyhow::{Result, bail};
use ftafc::output;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

/// `ftafc implementable FILE`: sampled runs from `--max` down, then bisection; writes
/// `implementable.json`.
pub fn implementable(file: &Path, out: Option<PathBuf>, lo: f64, hi: f64) -> Result<u8> {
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
    let search = watched(|| {
        ftafc::implementation::largest_sample_time(
            lo,
            hi,
            ftafc::implementation::SEARCH_RATIO,
            |ts| {
                let mut o = scn.options.clone();
                let mut imp = base.clone();
                imp.sample_time = ts;
                o.implementation = Some(imp);
                let traj = scn.simulate_observed(o, &*flag);
                let (holds, run) = match &traj {
                    Ok(t) => (t.held(), output::trial(t)),
                    Err(e) => (
                        false,
                        json!({ "status": "error", "message": e.to_string() }),
                    ),
                };
                let what = match &traj {
                    Ok(t) if t.completed() && holds => "holds".to_string(),
                    Ok(t) => t
                        .stop
                        .as_ref()
                        .map_or("completed, but a margin is not positive".into(), |r| {
                            format!("stopped: {r}")
                        }),
                    Err(e) => format!("error: {e}"),
                };
                say!("  Ts = {ts:.4e} s: {what}");
                ftafc::implementation::Trial {
                    sample_time: ts,
                    holds,
                    run,
                }
            },
        )
    });
    let interrupted = flag.load(Ordering::Relaxed);
    let wall = start.elapsed().as_secs_f64();
    let runs: Vec<serde_json::Value> = search
        .trials
        .iter()
        .map(|t| {
            let mut v = json!({ "sample_time": t.sample_time, "holds": t.holds });
            if let (serde_json::Value::Object(m), serde_json::Value::Object(r)) = (&mut v, &t.run) {
                m.extend(r.clone());
            }
            v
        })
        .collect();
    let largest = if interrupted { None } else { search.largest };
    let doc = json!({
        "scenario": scn.name,
        "file": file.display().to_string(),
        "t_end": scn.options.t_end,
        "bounds": [lo, hi],
        "ratio": ftafc::implementation::SEARCH_RATIO,
        "implementation": output::implementation(Some(&base)),
        "largest_sample_time": largest,
        "smallest_failing_sample_time": if interrupted { None } else { search.smallest_failing },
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
        match search.largest {
            Some(ts) => say!(
                "  largest sample period: {ts:.4e} s ({:.4e} Hz){}",
                1.0 / ts,
                search
                    .smallest_failing
                    .map_or(" (the upper bound)".into(), |f| format!(
                        "; fails at {f:.4e} s"
                    ))
            ),
            None => say!("  no sample period in [{lo:e}, {hi:e}] s holds"),
        }
    }
    if let Some(e) = estimate {
        say!("  estimate from the conditioning: Ts < 2 / max|eig(J)| = {e:.4e} s");
    }
    say!("  wrote {}", out.join("implementable.json").display());
    Ok(if interrupted { EXIT_STOPPED } else { 0 })
}
