//! `ftafc feasibility`: the largest feasible gains (paper Section IV, docs/method.md §8).

use crate::{EXIT_BAD, default_out, files, interrupt_flag, watched};
use anyhow::{Context, Result, bail};
use ftafc::output;
use ftafc::scenario::{self};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Mode {
    Set,
    Simulate,
}

/// `ftafc feasibility FILE [--mode set|simulate] [--apply OUT.toml]`: writes
/// `feasibility.json`.
pub fn feasibility(
    file: &Path,
    mode: Mode,
    apply: Option<&Path>,
    out: Option<PathBuf>,
) -> Result<u8> {
    use ftafc::feasibility::funnel_fraction;
    let (scn, text) = crate::load_for_diagnosis(file)?;
    let (om, set, sim) = scenario::feasibility_setup(&scn).map_err(|e| {
        let (line, col) = scenario::locate_key(&text, &e.key).unwrap_or((1, 1));
        anyhow::anyhow!("{}:{line}:{col}: {e}", file.display())
    })?;
    let n = scn.design.order();
    let out = default_out(file, out);
    let _lock = files::prepare_out(&out, Some(file), &["feasibility.json"])?;
    say!("Omega ([feasibility] table; defaults where not given):");
    say!(
        "  e_max      = {}   (|z1| <= {:.4} mu(t))",
        om.e_max,
        funnel_fraction(om.e_max)
    );
    say!("  z_max      = {}   (|z_j|, j = 2..n-1)", om.z_max);
    say!("  theta_max  = {}", om.theta_max);
    say!(
        "  yd_bounds  = {:?}   (|y_d^(j)| <= A_j, j = 0..n-1)",
        om.yd_bounds
    );
    say!("  t          in [0, {:.6}] (T0) for mu^(j)", om.t_max);
    say!("  k_bounds   = {:?}", set.k_bounds);
    say!(
        "  samples    = {}, verify_samples = {}, seed = {}, margin = {}",
        set.samples,
        set.verify_samples,
        set.seed,
        set.margin
    );
    let bar = indicatif::ProgressBar::new_spinner();
    bar.set_message(format!("{mode:?} mode: searching"));
    bar.enable_steady_tick(std::time::Duration::from_millis(120));
    let found = scenario::feasibility::find(
        &scn,
        match mode {
            Mode::Set => scenario::feasibility::Mode::Set,
            Mode::Simulate => scenario::feasibility::Mode::Simulate,
        },
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
    bar.finish_and_clear();
    say!();
    if let Some(rep) = &found.set {
        if rep.infeasible {
            say!(
                "INFEASIBLE: already at the lower gain bounds some sup |alpha_(i-1)| >= k_ci; the terms without K are too large on this Omega (reduce e_max / z_max, or widen k_c)."
            );
        }
        say!(
            "{:<12} {:>14} {:>14} {:>14}  worst point (e, z_2.., theta.., y_d^(0..), t)",
            "constraint",
            "k_ci",
            "sup|alpha|",
            "margin"
        );
        for c in &rep.constraints {
            say!(
                "{:<12} {:>14.6} {:>14.6} {:>14.6}  {:?}",
                format!("|alpha{}|<k_c{}", c.index - 1, c.index),
                c.bound,
                c.sup,
                c.margin,
                c.worst_point
            );
        }
        if let Some(a) = &rep.initial_alpha {
            for (j, v) in a.iter().enumerate() {
                say!(
                    "{:<12} {:>14.6} {:>14.6} {:>14.6}  initial point x(0), t = 0",
                    format!("|alpha{}(0)|<k_c{}", j + 1, j + 2),
                    scn.design.k_c()[j + 1],
                    v,
                    scn.design.k_c()[j + 1] - v
                );
            }
        }
    }
    if let Some(rep) = &found.simulated {
        say!(
            "simulate mode: {} closed-loop runs ({} per candidate, spread {} k_c, t_end {})",
            rep.runs,
            sim.runs,
            sim.initial_state_spread,
            sim.options.t_end
        );
        for (i, m) in rep.state_margins.iter().enumerate() {
            say!("  k_c{} - max|x{}|      = {m:.6}", i + 1, i + 1);
        }
        for (i, m) in rep.alpha_margins.iter().enumerate() {
            say!("  k_c{} - max|alpha{}|  = {m:.6}", i + 2, i + 1);
        }
    }
    let gains = found.gains.clone();
    let mut json = found.document;
    let wall = json["wall_time_s"].as_f64().unwrap_or(0.0);
    let old = &scn.design.k()[..n - 1];
    let bounds = match mode {
        Mode::Set => set.k_bounds.clone(),
        Mode::Simulate => sim.k_bounds.clone(),
    };
    match &gains {
        Some(g) => {
            say!(
                "\ngains {} = {:?} (file: {:?}); {:.2} s",
                if n == 2 {
                    "K_1".to_string()
                } else {
                    format!("K_1..K_{}", n - 1)
                },
                g,
                old,
                wall
            );
            for (j, (&a, b)) in found.at_bound.iter().zip(&bounds).enumerate() {
                if a {
                    say!(
                        "  K_{} = {} sits at its search bound (k_bounds[{}] = [{}, {}]): the constraints may allow another value",
                        j + 1,
                        g[j],
                        j + 1,
                        b[0],
                        b[1]
                    );
                }
            }
        }
        None => say!("\nno feasible gains found in k_bounds (file: {old:?}); {wall:.2} s"),
    }
    // The applied file is verified by its own simulation before anything is reported applied.
    let mut applied: Option<(PathBuf, String)> = None;
    if let Some(dest) = apply {
        let Some(g) = gains.clone() else {
            bail!("--apply: no feasible gains to apply");
        };
        let mut doc: toml_edit::DocumentMut = text
            .parse()
            .with_context(|| format!("{}: not TOML", file.display()))?;
        let mut k: Vec<f64> = scn.design.k().to_vec();
        k[..n - 1].copy_from_slice(&g);
        let mut arr = toml_edit::Array::new();
        for v in k {
            arr.push(v);
        }
        doc["controller"]["k"] = toml_edit::value(arr);
        let new_text = doc.to_string();
        let check = scenario::load(&new_text, &dest.display().to_string())?;
        let flag = interrupt_flag();
        let run = watched(|| check.simulate_observed(check.options.clone(), &*flag))
            .map_err(|e| anyhow::anyhow!("--apply: the applied file cannot run: {e}"))?;
        let m = run.metrics();
        let verdict = json!({
            "file": dest.display().to_string(),
            "status": if run.completed() { "completed" } else { "stopped" },
            "stop_reason": run.stop.as_ref().map(|r| r.to_string()),
            "held": run.held(),
            "constraint_margin": m.constraint_margin.iter().map(|&v| output::num(v)).collect::<Vec<_>>(),
            "virtual_control_margin": m.virtual_control_margin.iter().map(|&v| output::num(v)).collect::<Vec<_>>(),
        });
        json["applied"] = verdict;
        if !run.held() {
            let why = run
                .stop
                .as_ref()
                .map_or("a margin is not positive".to_string(), |r| r.to_string());
            json["verified_by_simulation"] = json!(false);
            let path = out.join("feasibility.json");
            files::write_atomic(
                &path,
                (serde_json::to_string_pretty(&json)? + "\n").as_bytes(),
            )?;
            bail!(
                "--apply: the gains {g:?} fail in a simulation of the applied file ({why}); {} not written (see {})",
                dest.display(),
                path.display()
            );
        }
        json["verified_by_simulation"] = json!(true);
        applied = Some((dest.to_path_buf(), new_text));
    }
    let path = out.join("feasibility.json");
    files::write_atomic(
        &path,
        (serde_json::to_string_pretty(&json)? + "\n").as_bytes(),
    )?;
    say!("wrote {}", path.display());
    if let Some((dest, new_text)) = applied {
        files::write_atomic(&dest, new_text.as_bytes())?;
        say!(
            "wrote {} with controller.k replaced; verified by a simulation of that file over {} s (completed, funnel and constraints held)",
            dest.display(),
            scn.options.t_end
        );
    }
    Ok(if gains.is_some() { 0 } else { EXIT_BAD })
}
