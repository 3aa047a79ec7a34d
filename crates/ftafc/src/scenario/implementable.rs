//! The largest sample period at which a design holds on its board (docs/method.md §5b), found with
//! real sampled runs, and the largest at which it also holds with actuation `ok`; the document
//! `implementable.json` that the command line writes and the Python package returns.

use crate::analysis::actuation::{self, Actuation, ActuationLimits};
use crate::scenario::{Scenario, output};
use crate::sim::closed_loop::Observer;
use crate::sim::implementation::{Search, Trial, largest_sample_time};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};

/// What the search keeps of one sampled run.
#[derive(Clone, Debug)]
pub struct Tried {
    /// The funnel and every constraint held to `t_end`.
    pub holds: bool,
    /// It held with actuation `ok`.
    pub ok: bool,
    /// It held but chattered, with this ratio of total variations (the verdict's figure).
    pub chattering: Option<f64>,
    /// One line on the run (`holds; actuation relay`, `stopped: ...`).
    pub what: String,
    /// What `implementable.json` keeps of it.
    pub json: Value,
}

/// Why the search cannot start: which argument (`min`, `max`, `max_saturation`,
/// `max_chattering`), its value, and what is wrong. Each front end names the argument its own
/// way (`--max-saturation`, `max_saturation=`).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{argument} = {value}: {problem}")]
pub struct RangeError {
    /// The argument, as the library names it.
    pub argument: &'static str,
    /// Its value.
    pub value: f64,
    /// What is wrong.
    pub problem: String,
}

/// Checks the search range and the thresholds for a run of `t_end` seconds.
pub fn check_range(
    lo: f64,
    hi: f64,
    t_end: f64,
    limits: &ActuationLimits,
) -> Result<(), RangeError> {
    let bad = |argument, value, problem: String| {
        Err(RangeError {
            argument,
            value,
            problem,
        })
    };
    if !(lo.is_finite() && lo > 0.0 && hi.is_finite() && lo < hi) {
        return bad(
            "min",
            lo,
            format!("needs finite 0 < min < max, with max = {hi}"),
        );
    }
    if hi > t_end {
        return bad(
            "max",
            hi,
            format!("longer than the run (simulation.t_end = {t_end} s)"),
        );
    }
    if t_end / lo > crate::sim::implementation::MAX_SAMPLES {
        return bad(
            "min",
            lo,
            format!(
                "more than {:e} samples over t_end = {t_end} s; no run of the range could be tested",
                crate::sim::implementation::MAX_SAMPLES
            ),
        );
    }
    if !(limits.max_saturation.is_finite() && (0.0..=1.0).contains(&limits.max_saturation)) {
        return bad(
            "max_saturation",
            limits.max_saturation,
            "needs a share in [0, 1]".into(),
        );
    }
    if !(limits.max_chattering.is_finite() && limits.max_chattering >= 1.0) {
        return bad(
            "max_chattering",
            limits.max_chattering,
            "needs a finite ratio >= 1".into(),
        );
    }
    Ok(())
}

/// The two searches over `[lo, hi]`: sampled runs from `hi` down by decades, then bisection
/// in `log Ts` to [`crate::sim::implementation::SEARCH_RATIO`]; once for the funnel and the
/// constraints, then below that answer (reusing its runs) for actuation `ok`. The same design
/// in continuous time is run once as the reference of the chattering verdict. `on_trial` is
/// told of each run of the search, in the search's order; the result is `implementable.json`
/// (`file` names the scenario there). The runs go on every core ([`search_on`]).
pub fn search(
    scn: &Scenario,
    file: &str,
    lo: f64,
    hi: f64,
    limits: &ActuationLimits,
    stop: &dyn Observer,
    on_trial: &mut dyn FnMut(f64, &Tried),
) -> Value {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    search_on(cores, scn, file, lo, hi, limits, stop, on_trial)
}

/// One sampled run's cancel flag, over the caller's stop.
struct Cancellable<'a> {
    user: &'a dyn Observer,
    cancelled: AtomicBool,
}

impl Observer for Cancellable<'_> {
    fn should_stop(&self) -> bool {
        self.cancelled.load(Ordering::Relaxed) || self.user.should_stop()
    }
}

/// [`search`] with at most `jobs` sampled runs at once. The searches are replayed over the
/// runs known so far (`plan`); the first period they need is run, and beside it, on the other
/// cores, the periods they would need next if each pending run failed. A run the replay no
/// longer needs (a larger period held, or one that was assumed to fail held) is stopped and
/// forgotten. So the periods run, their order in `runs`, and both answers are those of one run
/// at a time (`jobs = 1`); only `wall_time_s` differs.
#[allow(clippy::too_many_arguments)]
pub fn search_on(
    jobs: usize,
    scn: &Scenario,
    file: &str,
    lo: f64,
    hi: f64,
    limits: &ActuationLimits,
    stop: &dyn Observer,
    on_trial: &mut dyn FnMut(f64, &Tried),
) -> Value {
    let start = std::time::Instant::now();
    let jobs = jobs.max(1);
    let base = scn
        .options
        .implementation
        .clone()
        .unwrap_or_else(|| crate::sim::implementation::Implementation::new(hi));
    let reference = scn.continuous_variation(Some(stop));
    let ratio = crate::sim::implementation::SEARCH_RATIO;
    let simulate = |ts: f64, observer: &dyn Observer| {
        let mut o = scn.options.clone();
        let mut imp = base.clone();
        imp.sample_time = ts;
        o.implementation = Some(imp);
        tried(scn.simulate_observed(o, observer), reference, limits)
    };
    let mut known: BTreeMap<u64, Tried> = BTreeMap::new();
    let mut reported = 0;
    let noisy = base.measures_inexactly();
    let mut plan_now = plan(lo, hi, ratio, noisy, &known);
    std::thread::scope(|s| {
        let (tx, rx) = std::sync::mpsc::channel::<(u64, Tried)>();
        let mut running: BTreeMap<u64, std::sync::Arc<Cancellable<'_>>> = BTreeMap::new();
        loop {
            for &ts in &plan_now.order[reported..] {
                let Some(t) = known.get(&ts.to_bits()) else {
                    break;
                };
                on_trial(ts, t);
                reported += 1;
            }
            let wanted: Vec<u64> = plan_now
                .needed
                .iter()
                .take(jobs)
                .map(|ts| ts.to_bits())
                .collect();
            let finished = wanted.is_empty() || stop.should_stop();
            running.retain(|ts, run| {
                let keep = !finished && wanted.contains(ts);
                if !keep {
                    run.cancelled.store(true, Ordering::Relaxed);
                }
                keep
            });
            if finished {
                break;
            }
            for &bits in &wanted {
                if running.contains_key(&bits) {
                    continue;
                }
                let run = std::sync::Arc::new(Cancellable {
                    user: stop,
                    cancelled: AtomicBool::new(false),
                });
                running.insert(bits, run.clone());
                let tx = tx.clone();
                let simulate = &simulate;
                s.spawn(move || {
                    let t = simulate(f64::from_bits(bits), &*run);
                    if !run.cancelled.load(Ordering::Relaxed) {
                        let _ = tx.send((bits, t));
                    }
                });
            }
            // Every run that reports completed, or was stopped by the caller (then it is the
            // last of the search, as it would be one at a time); a cancelled run does not
            // report. A duplicate of the same period still running is stopped.
            let Ok((bits, t)) = rx.recv() else { break };
            if let Some(run) = running.remove(&bits) {
                run.cancelled.store(true, Ordering::Relaxed);
            }
            known.insert(bits, t);
            plan_now = plan(lo, hi, ratio, noisy, &known);
        }
    });
    let Plan {
        held,
        actuated,
        worsening,
        order,
        ..
    } = plan_now;
    let interrupted = stop.should_stop();
    let runs: Vec<Value> = order[..reported]
        .iter()
        .map(|ts| {
            let t = &known[&ts.to_bits()];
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
    json!({
        "scenario": scn.name,
        "file": file,
        "t_end": scn.options.t_end,
        "bounds": [lo, hi],
        "ratio": ratio,
        "implementation": output::implementation(Some(&base)),
        "largest_sample_time": largest,
        "smallest_failing_sample_time": failing,
        "largest_sample_time_actuation_ok": largest_ok,
        "smallest_failing_sample_time_actuation_ok": failing_ok,
        "actuation_search_stopped": worsening.map(|w| json!({
            "why": "the chattering ratio did not fall from the larger period to the smaller one; with measurement noise or quantization each sample adds about |du/dx| sigma of variation, so the noise's share grows like 1/Ts: smaller periods were not run",
            "between": [w.at, w.above],
            "chattering_ratios": [w.ratio_at, w.ratio_above],
        })),
        "actuation_limits": {
            "max_saturation": limits.max_saturation,
            "relay": limits.relay,
            "max_chattering": limits.max_chattering,
        },
        "reference_u_total_variation": reference.map(output::num),
        "interrupted": interrupted,
        "runs": runs,
        "wall_time_s": start.elapsed().as_secs_f64(),
        "ftafc_version": env!("CARGO_PKG_VERSION"),
    })
}

/// What the search keeps of one sampled run, judged against the continuous design's total
/// variation of `u` (`reference`).
fn tried(
    result: Result<crate::sim::closed_loop::Trajectory, crate::sim::closed_loop::SimulationError>,
    reference: Option<f64>,
    limits: &ActuationLimits,
) -> Tried {
    match result {
        Ok(t) => {
            let v = actuation::assess(&t, reference, limits);
            let holds = t.held();
            let mut json = output::trial(&t);
            if let Value::Object(m) = &mut json {
                m.extend(output::actuation(v.as_ref(), limits));
            }
            let what = match (&t.stop, holds) {
                (None, true) => {
                    format!("holds; actuation {}", v.map_or("n/a", |v| v.verdict.name()))
                }
                (None, false) => "completed, but a margin is not positive".into(),
                (Some(r), _) => format!("stopped: {r}"),
            };
            let ok = holds && v.is_some_and(|v| v.verdict == Actuation::Ok);
            let chattering = v
                .filter(|v| holds && v.verdict == Actuation::Chattering)
                .and_then(|v| v.chattering_ratio);
            Tried {
                holds,
                ok,
                chattering,
                what,
                json,
            }
        }
        Err(e) => Tried {
            holds: false,
            ok: false,
            chattering: None,
            what: format!("error: {e}"),
            json: json!({ "status": "error", "message": e.to_string() }),
        },
    }
}

/// Where the descent for actuation `ok` stopped: from the period `above` to the period `at`
/// (a decade smaller) the chattering ratio did not fall.
#[derive(Clone, Copy, Debug)]
struct Worsening {
    above: f64,
    at: f64,
    ratio_above: f64,
    ratio_at: f64,
}

/// The two searches replayed over the runs known so far.
struct Plan {
    /// The search for the funnel and the constraints.
    held: Search<()>,
    /// The search for actuation `ok` below its answer (none if nothing holds).
    actuated: Option<Search<()>>,
    /// Where the descent for actuation `ok` stopped because the runs chatter more as the
    /// period shrinks.
    worsening: Option<Worsening>,
    /// Every period the searches consulted, in their order.
    order: Vec<f64>,
    /// The periods not known yet, in the order the searches would need them if each of them
    /// failed: the first is what the searches need now, the rest what they would need next.
    needed: Vec<f64>,
}

/// Replays both searches over `known`, taking every period not known yet as failing (and
/// listing it in [`Plan::needed`]). With nothing needed, the plan is the searches' answer.
/// `noisy`: the board measures inexactly (noise, quantization).
fn plan(lo: f64, hi: f64, ratio: f64, noisy: bool, known: &BTreeMap<u64, Tried>) -> Plan {
    let mut order: Vec<f64> = Vec::new();
    let mut needed: Vec<f64> = Vec::new();
    // (holds, ok, chattering ratio) of a period.
    let mut run = |ts: f64| -> (bool, bool, Option<f64>) {
        if !order.iter().any(|o| o.to_bits() == ts.to_bits()) {
            order.push(ts);
        }
        match known.get(&ts.to_bits()) {
            Some(t) => (t.holds, t.ok, t.chattering),
            None => {
                if !needed.iter().any(|o| o.to_bits() == ts.to_bits()) {
                    needed.push(ts);
                }
                (false, false, None)
            }
        }
    };
    let trial = |ts: f64, holds: bool| Trial {
        sample_time: ts,
        holds,
        run: (),
    };
    let held: Search<()> = largest_sample_time(lo, hi, ratio, |ts| trial(ts, run(ts).0));
    // Actuation `ok` implies holding: search below the first answer only, down by decades to
    // the first period that is ok, then bisection. On a board that measures inexactly, where
    // the runs chatter more as the period shrinks, the descent stops there: each sample adds
    // about |du/dx| sigma of variation, so the noise's share of the variation per second grows
    // like 1/Ts. (That is the reason for stopping, not a proof that no smaller period is ok:
    // the answer says so. Without noise or quantization the descent goes on to `lo`.)
    let mut worsening: Option<Worsening> = None;
    let actuated: Option<Search<()>> = held.largest.map(|top| {
        let (_, first_ok, first_chattering) = run(top);
        if first_ok {
            return Search {
                largest: Some(top),
                smallest_failing: held.smallest_failing,
                trials: Vec::new(),
            };
        }
        let (mut fail, mut prev) = (top, first_chattering);
        let mut good = None;
        let mut decade = 0;
        let mut ts = top;
        while ts > lo {
            decade += 1;
            ts = top / 10f64.powi(decade);
            if ts <= lo * (1.0 + 1e-9) {
                ts = lo;
            }
            let (_, ok, chattering) = run(ts);
            if ok {
                good = Some(ts);
                break;
            }
            if let (true, Some(a), Some(b)) = (noisy, prev, chattering)
                && b >= a
            {
                worsening = Some(Worsening {
                    above: fail,
                    at: ts,
                    ratio_above: a,
                    ratio_at: b,
                });
                fail = ts;
                break;
            }
            prev = chattering;
            fail = ts;
        }
        let Some(mut g) = good else {
            return Search {
                largest: None,
                smallest_failing: Some(fail),
                trials: Vec::new(),
            };
        };
        while fail / g > ratio {
            let mid = (g * fail).sqrt();
            if run(mid).1 {
                g = mid;
            } else {
                fail = mid;
            }
        }
        Search {
            largest: Some(g),
            smallest_failing: Some(fail),
            trials: Vec::new(),
        }
    });
    Plan {
        held,
        actuated,
        worsening,
        order,
        needed,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The searches run to their end over a design that holds at every period, is never `ok`
    /// and chatters like `1e-3 / Ts` (as measurement noise makes it): the periods consulted and
    /// where the descent for `ok` stopped.
    fn replay(noisy: bool) -> Plan {
        let (lo, hi) = (1e-7, 1e-1);
        let mut known: BTreeMap<u64, Tried> = BTreeMap::new();
        loop {
            let p = plan(lo, hi, 1.05, noisy, &known);
            if p.needed.is_empty() {
                return p;
            }
            for ts in p.needed {
                let t = Tried {
                    holds: true,
                    ok: false,
                    chattering: Some(1e-3 / ts),
                    what: String::new(),
                    json: Value::Null,
                };
                known.insert(ts.to_bits(), t);
            }
        }
    }

    #[test]
    fn the_descent_for_actuation_ok_stops_on_worsening_only_on_a_noisy_board() {
        let noisy = replay(true);
        let w = noisy.worsening.expect("the descent stopped");
        assert!((w.above / w.at - 10.0).abs() < 1e-9, "{w:?}");
        assert!(w.ratio_at >= w.ratio_above, "{w:?}");
        assert!(
            noisy.order.iter().all(|&ts| ts >= w.at),
            "{:?}",
            noisy.order
        );
        assert!(noisy.actuated.as_ref().unwrap().largest.is_none());
        // Without noise or quantization nothing says the ratio keeps growing: every decade
        // down to the bound is run.
        let exact = replay(false);
        assert!(exact.worsening.is_none());
        assert!(exact.order.contains(&1e-7), "{:?}", exact.order);
        assert!(exact.actuated.as_ref().unwrap().largest.is_none());
    }
}
