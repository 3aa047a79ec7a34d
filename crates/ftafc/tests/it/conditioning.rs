//! Conditioning diagnostics: the stiffness measured along simulated runs, the
//! pre-run estimate of `check`, its growth with 1/mu, and the flag on a third-order design.

use crate::common::{assert_tracks, example_text as example, load_text, run};
use ftafc::conditioning::{
    self, along_reference, along_trajectory, growth_exponent, suggest_mu_t0,
};
use ftafc::scenario::{self, Status};

fn check_example(file: &str, lo: f64, hi: f64) {
    let s = load_text(&example(file));
    let t = run(&s);
    assert!(t.completed());
    let t0 = s.design.performance().t0();
    let pts = along_trajectory(&t, &s.plant, &s.reference, 400);
    let after = pts
        .iter()
        .filter(|p| p.t >= t0)
        .map(|p| p.stiffness)
        .fold(0.0, f64::max);
    assert!(
        after > lo && after < hi,
        "{file}: max stiffness after T0 = {after:e}"
    );
    let pre = along_reference(
        &s.design,
        &s.plant,
        &s.reference,
        &s.state0,
        s.options.t_end,
    )
    .unwrap();
    let (est, _, rounding) = conditioning::worst(&pre);
    assert!(
        est / after < 10.0 && after / est < 10.0,
        "{file}: estimate {est:e} vs along the run {after:e}"
    );
    assert!(rounding < 1.0);
}

#[test]
fn example_1_stiffness() {
    check_example("paper-example-1.toml", 1e7, 3e8);
}

#[test]
fn example_2_stiffness() {
    check_example("paper-example-2.toml", 1e9, 3e10);
}

#[test]
fn growth_exponents_match_spec() {
    for (file, want) in [
        ("paper-example-1.toml", -4.0),
        ("paper-example-2.toml", -4.0),
        ("third-order.toml", -12.0),
    ] {
        let s = load_text(&example(file));
        let p = growth_exponent(
            &s.design,
            &s.plant,
            &s.reference,
            &s.state0,
            s.options.t_end,
        )
        .unwrap();
        assert!((p - want).abs() < 0.5, "{file}: exponent {p}");
    }
}

#[test]
fn third_order_with_small_funnel_is_flagged_and_the_suggestion_runs() {
    let text = example("third-order.toml").replace("mu_t0 = 0.3", "mu_t0 = 0.05");
    let s = load_text(&text);
    let (lines, _) = scenario::conditioning_checks(&s);
    let c = lines.iter().find(|l| l.rule == "conditioning").unwrap();
    // Close to the limit (its run does not resolve u: the agreement test below).
    assert_eq!(c.status, Status::Warn, "{}", c.message);
    let m = suggest_mu_t0(
        &s.design,
        &s.plant,
        &s.reference,
        &s.state0,
        s.options.t_end,
        false,
    )
    .unwrap();
    assert!(m > 0.05 && m < 1.0, "suggested {m}");
    let shown = format!("{m:.6}");
    let shown = shown.trim_end_matches('0').trim_end_matches('.');
    assert!(
        c.message.contains(&format!(
            "smallest mu_t0 at which u is resolved (bisection): {shown}"
        )),
        "{}",
        c.message
    );
    // The suggested design passes the same verdict, runs to completion (past T0) inside its
    // constraints and resolves u; one percent below it, the verdict no longer passes.
    let fixed = text.replace("mu_t0 = 0.05", &format!("mu_t0 = {m}"));
    let s2 = load_text(&fixed);
    let (lines2, _) = scenario::conditioning_checks(&s2);
    let c2 = lines2.iter().find(|l| l.rule == "conditioning").unwrap();
    assert_eq!(c2.status, Status::Pass, "{}", c2.message);
    let t = run(&s2);
    assert_tracks("suggested mu_t0", &s2, &t);
    assert_eq!(t.u_error.and_then(|e| e.resolved()), Some(true));
    let below = text.replace("mu_t0 = 0.05", &format!("mu_t0 = {}", m / 1.02));
    let (lines3, _) = scenario::conditioning_checks(&load_text(&below));
    let c3 = lines3.iter().find(|l| l.rule == "conditioning").unwrap();
    assert_ne!(c3.status, Status::Pass, "{}", c3.message);
}

/// The stiffness line is information: modes far beyond 1e12 /s are followed (Radau IIA is
/// L-stable), and the bundled fourth-order design, at 7e18 /s on its ideal manifold, runs with
/// `u` resolved. `check` used to warn there that "an f64 integrator cannot follow".
#[test]
fn stiffness_alone_does_not_stop_a_run() {
    let s = load_text(&example("fourth-order.toml"));
    let (lines, pts) = scenario::conditioning_checks(&s);
    let (stiff, _, _) = conditioning::worst(&pts);
    assert!(stiff > 1e18, "{stiff:e}");
    let l = lines.iter().find(|l| l.rule == "stiffness").unwrap();
    assert_eq!(l.status, Status::Pass, "{}", l.message);
    assert!(l.message.contains("`conditioning` line"), "{}", l.message);
    // Its growth exponent is a local slope (steeper than the -28 near mu = 1 here): the line
    // says over which mu_t0 it was fitted.
    assert!(
        l.message
            .contains("(fitted over mu_t0 = 0.5 down to 0.015625)"),
        "{}",
        l.message
    );
    let t = run(&s);
    assert!(t.completed());
    assert_eq!(t.u_error.and_then(|e| e.resolved()), Some(true));
}

/// `check`'s verdict on `u` (`conditioning`) agrees with what the run does: a continuous design
/// it passes runs with `u` resolved after `T0`, one it fails does not (a warning is the zone
/// where the run's own estimate decides). Over every bundled example and the designs of the
/// issue: a fourth-order design with `mu_t0 = 1` (runs cleanly in error coordinates, and used to
/// fail `check` on plant coordinates), a fifth-order one, the third-order example with
/// `mu_t0 = 0.05`. Sampled designs compute `u` from the measured `x` in f64, which every bundled
/// one resolves: they pass.
#[test]
fn the_conditioning_verdict_agrees_with_the_run() {
    let dir = crate::common::crate_path("../../examples");
    let mut files: Vec<(String, String)> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read_to_string(&p).unwrap())
        })
        .collect();
    files.sort();
    for f in [
        "tests/data/fourth-order-mu1.toml",
        "tests/data/fifth-order-mu1.toml",
    ] {
        let text = std::fs::read_to_string(crate::common::crate_path(f)).unwrap();
        files.push((f.into(), text));
    }
    let narrow = example("third-order.toml").replace("mu_t0 = 0.3", "mu_t0 = 0.05");
    files.push(("third-order mu_t0 = 0.05".into(), narrow));
    let mut seen = [0; 3];
    let mut table = Vec::new();
    for (name, text) in &files {
        // Sweep and tune files are not scenarios.
        let Ok(s) = ftafc::scenario::load(text, name) else {
            assert!(
                name.starts_with("sweep") || name.starts_with("tune"),
                "{name}"
            );
            continue;
        };
        let (lines, _) = scenario::conditioning_checks(&s);
        let c = lines.iter().find(|l| l.rule == "conditioning").unwrap();
        let t = s.simulate().unwrap();
        let resolved = t.u_error.and_then(|e| e.resolved());
        table.push(format!("{name}: {:?}, run resolved {resolved:?}", c.status));
        match (c.status, s.options.implementation.is_some()) {
            (Status::Pass, false) => {
                seen[0] += 1;
                assert_eq!(resolved, Some(true), "{name}: {}", c.message)
            }
            (Status::Fail, false) => {
                seen[2] += 1;
                assert!(resolved != Some(true), "{name}: {}", c.message)
            }
            (Status::Pass, true) => seen[0] += 1,
            (Status::Warn, _) => seen[1] += 1,
            (st, true) => panic!("{name}: a bundled board design is {st:?}: {}", c.message),
        }
    }
    eprintln!("{}", table.join("\n"));
    // Both verdicts were put to the test.
    assert!(seen[0] >= 8 && seen[2] >= 1, "{seen:?}");
}

/// Where one ulp of `x` moves `u` by more than 1 % of its range, a continuous run in plant
/// coordinates is refused (its `u` is the simulation's rounding), but a sampled run is only
/// warned about: it computes `u` from the measured `x` in f64 as the board does, so the
/// rounding it shows is the board's own.
#[test]
fn a_board_that_cannot_resolve_u_is_simulated_not_refused() {
    let narrow = example("third-order.toml").replace("mu_t0 = 0.3", "mu_t0 = 0.1");
    let verdict = |text: &str| {
        let s = load_text(text);
        let (lines, _) = scenario::conditioning_checks(&s);
        let c = lines.iter().find(|l| l.rule == "conditioning").unwrap();
        let checked = scenario::Checked::load(text, "t.toml").unwrap();
        (c.status, c.message.clone(), checked.runnable(false).is_ok())
    };
    let state = narrow.replace("[simulation]", "[simulation]\ncoordinates = \"state\"");
    let (status, message, runnable) = verdict(&state);
    assert_eq!(status, Status::Fail, "{message}");
    assert!(!runnable);
    let board = format!("{narrow}\n[implementation]\nsample_time = 1e-4\n");
    let (status, message, runnable) = verdict(&board);
    assert_eq!(status, Status::Warn, "{message}");
    assert!(
        message.contains("an f64 board's u carries rounding"),
        "{message}"
    );
    assert!(runnable);
}
