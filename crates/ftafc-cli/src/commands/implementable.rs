//! `ftafc implementable`: the largest sample period at which the design holds (docs/method.md §5b), and
//! the largest at which it holds with actuation `ok` (not saturated, not a relay, not
//! chattering); the search is the library's `scenario::implementable`.

use crate::{EXIT_STOPPED, default_out, files, interrupt_flag, read, watched};
use anyhow::Result;
use ftafc::actuation::ActuationLimits;
use ftafc::output;
use ftafc::scenario::implementable::{check_range, search};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// `ftafc implementable FILE`: writes `implementable.json`.
pub fn implementable(
    file: &Path,
    out: Option<PathBuf>,
    lo: f64,
    hi: f64,
    limits: ActuationLimits,
) -> Result<u8> {
    // The period is what is searched: an [implementation] table without sample_time (its
    // limits, noise and delay only) is completed with a placeholder that the search replaces.
    let mut text = read(file)?;
    if let Ok(doc) = text.parse::<toml_edit::DocumentMut>()
        && doc
            .get("implementation")
            .and_then(|t| t.as_table_like())
            .is_some_and(|t| !t.contains_key("sample_time"))
    {
        let placeholder = ftafc::sweep::Value::Num(hi.min(1e-3).max(lo));
        if let Ok(t) = ftafc::sweep::apply(
            &text,
            &[("implementation.sample_time".to_string(), placeholder)],
        ) {
            text = t;
        }
    }
    let scn = ftafc::scenario::load(&text, &file.display().to_string())?;
    check_range(lo, hi, scn.options.t_end, &limits).map_err(|e| {
        anyhow::anyhow!(
            "--{} {}: {}",
            e.argument.replace('_', "-"),
            e.value,
            e.problem
        )
    })?;
    let out = default_out(file, out);
    let _lock = files::prepare_out(&out, Some(file), &["implementable.json"])?;
    let flag = interrupt_flag();
    let estimate = scn.sample_period_estimate();
    say!(
        "{}: largest sample period in [{lo:e}, {hi:e}] s, by sampled runs over {} s",
        scn.name,
        scn.options.t_end
    );
    let mut doc = watched(|| {
        search(
            &scn,
            &file.display().to_string(),
            lo,
            hi,
            &limits,
            &*flag,
            &mut |ts, t| say!("  Ts = {ts:.4e} s: {}", t.what),
        )
    });
    if let Value::Object(m) = &mut doc {
        m.insert(
            "estimate_2_over_lambda_max".into(),
            estimate.map_or(Value::Null, output::num),
        );
    }
    let text = serde_json::to_string_pretty(&doc)? + "\n";
    files::write_atomic(&out.join("implementable.json"), text.as_bytes())?;
    match doc["reference_u_total_variation"].as_f64() {
        Some(v) => say!("  continuous design: total variation of u after T0 {v:.4e} per s"),
        None => say!(
            "  continuous design: did not complete past T0; chattering is not assessed (saturation is)"
        ),
    }
    let interrupted = doc["interrupted"] == true;
    if interrupted {
        say!("  interrupted: no answer");
    } else {
        let stopped_at = doc["actuation_search_stopped"]["between"][0].as_f64();
        let line = |what: &str, l: &Value, f: &Value, down_to: Option<f64>| match (
            l.as_f64(),
            down_to,
        ) {
            (Some(ts), _) => say!(
                "  {what}: {ts:.4e} s ({:.4e} Hz){}",
                1.0 / ts,
                f.as_f64().map_or(" (the upper bound)".into(), |f| format!(
                    "; fails at {f:.4e} s"
                ))
            ),
            (None, Some(d)) => say!(
                "  {what}: none found in [{d:.4e}, {hi:e}] s (smaller periods not run, see below)"
            ),
            (None, None) => say!("  {what}: none in [{lo:e}, {hi:e}] s"),
        };
        line(
            "largest sample period, funnel and constraints held",
            &doc["largest_sample_time"],
            &doc["smallest_failing_sample_time"],
            None,
        );
        line(
            &format!(
                "largest sample period with actuation ok (clipped <= {:.0} %, variation <= {}x continuous)",
                100.0 * limits.max_saturation,
                limits.max_chattering
            ),
            &doc["largest_sample_time_actuation_ok"],
            &doc["smallest_failing_sample_time_actuation_ok"],
            stopped_at,
        );
    }
    let stopped = &doc["actuation_search_stopped"];
    if let (Some(w), Some(r)) = (
        stopped["between"].as_array(),
        stopped["chattering_ratios"].as_array(),
    ) {
        let f = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
        say!(
            "  (the search for actuation ok stopped at {:.4e} s: the chattering ratio was {:.1} there against {:.1} at {:.4e} s, not falling as the period shrinks; with measurement noise or quantization each sample adds about |du/dx| sigma of variation, so its share grows like 1/Ts; smaller periods were not run)",
            f(&w[0]),
            f(&r[0]),
            f(&r[1]),
            f(&w[1])
        );
    }
    if let Some(e) = estimate {
        say!("  estimate from the conditioning: Ts < 2 / max|eig(J)| = {e:.4e} s");
    }
    say!("  wrote {}", out.join("implementable.json").display());
    Ok(if interrupted { EXIT_STOPPED } else { 0 })
}
