//! The `[feasibility]` table: the set `Omega` and the search settings of `ftafc feasibility`,
//! with their defaults.

use super::*;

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
                        "needs {} pair(s) [lo, hi] with 0 < lo < hi (one per gain {})",
                        n - 1,
                        if n == 2 {
                            "K_1".to_string()
                        } else {
                            format!("K_1..K_{}", n - 1)
                        }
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

/// How `ftafc feasibility` searches.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// The semi-infinite program over the set Omega (docs/method.md §8).
    Set,
    /// Candidate gains checked by closed-loop runs.
    Simulate,
}

/// What a feasibility search found: the gains (`None` when none is feasible), the report of
/// its mode, and `feasibility.json` (without the `applied` keys of `--apply`).
#[derive(Clone, Debug)]
pub struct Found {
    /// The feasible gains `K_1..K_{n-1}`.
    pub gains: Option<Vec<f64>>,
    /// The set-mode report.
    pub set: Option<crate::analysis::feasibility::Report>,
    /// The simulate-mode report.
    pub simulated: Option<crate::analysis::feasibility::SimulateReport>,
    /// Which gains sit at a bound of the search (`K_j` of `at_bound[j]`).
    pub at_bound: Vec<bool>,
    /// `feasibility.json`.
    pub document: serde_json::Value,
}

/// Runs the feasibility search of a scenario with its `[feasibility]` settings.
pub fn find(s: &Scenario, mode: Mode) -> Result<Found, crate::scenario::KeyError> {
    use crate::analysis::feasibility::{Problem, simulate};
    use crate::scenario::output::num;
    use serde_json::json;
    let (om, set, sim) = feasibility_setup(s)?;
    let n = s.design.order();
    let start = std::time::Instant::now();
    let (gains, mut doc, set_rep, sim_rep, bounds) = match mode {
        Mode::Set => {
            let mut yd0 = vec![0.0; n + 1];
            crate::model::reference::Reference::derivatives(&s.reference, 0.0, &mut yd0);
            let rep = Problem::new(&s.design, &om)
                .with_initial_point(&s.x0, &yd0, s.state0)
                .solve(&set);
            let doc = json!({
                "mode": "set",
                "initial_alpha": rep.initial_alpha,
                "scenario": s.name,
                "gains": rep.gains,
                "verified": rep.verified,
                "infeasible": rep.infeasible,
                "rounds": rep.rounds,
                "evaluations": rep.evaluations,
                "omega": {
                    "e_max": om.e_max, "z_max": om.z_max, "theta_max": om.theta_max,
                    "yd_bounds": om.yd_bounds, "t": [0.0, om.t_max],
                },
                "settings": { "k_bounds": set.k_bounds, "samples": set.samples, "verify_samples": set.verify_samples, "seed": set.seed, "margin": set.margin },
                "constraints": rep.constraints.iter().map(|c| json!({
                    "index": c.index, "k_c": c.bound, "sup_abs_alpha": num(c.sup), "margin": num(c.margin),
                    "worst_point": c.worst_point, "worst_signals": c.worst_signals,
                })).collect::<Vec<_>>(),
            });
            let gains = (!rep.infeasible).then(|| rep.gains.clone());
            (gains, doc, Some(rep), None, set.k_bounds.clone())
        }
        Mode::Simulate => {
            let rep = simulate(&s.design, &s.plant, &s.reference, &s.x0, &s.state0, &sim);
            let kc = s.design.k_c();
            let ok = rep.all_completed
                && rep
                    .state_margins
                    .iter()
                    .enumerate()
                    .all(|(i, &m)| m >= sim.margin * kc[i] && m > 0.0)
                && rep
                    .alpha_margins
                    .iter()
                    .enumerate()
                    .all(|(i, &m)| m >= sim.margin * kc[i + 1] && m > 0.0);
            let doc = json!({
                "mode": "simulate", "scenario": s.name, "gains": rep.gains, "runs": rep.runs,
                "all_completed": rep.all_completed, "feasible": ok,
                "state_margins": rep.state_margins.iter().map(|&v| num(v)).collect::<Vec<_>>(),
                "alpha_margins": rep.alpha_margins.iter().map(|&v| num(v)).collect::<Vec<_>>(),
                "settings": { "margin": sim.margin, "k_bounds": sim.k_bounds, "initial_state_spread": sim.initial_state_spread, "runs": sim.runs, "seed": sim.seed, "max_candidates": sim.max_candidates, "t_end": sim.options.t_end },
            });
            let gains = ok.then(|| rep.gains.clone());
            (gains, doc, None, Some(rep), sim.k_bounds.clone())
        }
    };
    doc["wall_time_s"] = json!(start.elapsed().as_secs_f64());
    doc["ftafc_version"] = json!(env!("CARGO_PKG_VERSION"));
    doc["paper_gains"] = json!(s.design.k());
    let at_bound: Vec<bool> = gains.as_ref().map_or(Vec::new(), |g| {
        g.iter()
            .zip(&bounds)
            .map(|(v, b)| (v - b[1]).abs() <= 1e-6 * b[1] || (v - b[0]).abs() <= 1e-6 * b[0])
            .collect()
    });
    if gains.is_some() {
        doc["at_bound"] = json!(at_bound);
    }
    Ok(Found {
        gains,
        set: set_rep,
        simulated: sim_rep,
        at_bound,
        document: doc,
    })
}
