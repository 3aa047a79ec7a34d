//! Whole runs of the bundled scenario files through the library.

use crate::common::{assert_tracks, example as load, run};
use ftafc::scenario::{self, Status};
use std::path::Path;

#[test]
fn expression_plant_matches_builtin_example_1() {
    let (sa, sb) = (
        load("paper-example-1.toml"),
        load("paper-example-1-expr.toml"),
    );
    let (a, b) = (run(&sa), run(&sb));
    assert_tracks("builtin", &sa, &a);
    assert_tracks("expr", &sb, &b);
    // The early transient of docs/method.md §5: u(0) about -3.2e3 and x2 swinging from 0.1
    // to about -4.8 within milliseconds.
    assert!(
        (a.samples[0].u + 3158.1).abs() < 0.1,
        "u(0) = {}",
        a.samples[0].u
    );
    let dip = a
        .samples
        .iter()
        .filter(|r| r.t <= 0.05)
        .map(|r| r.x[1])
        .fold(f64::INFINITY, f64::min);
    assert!((-4.9..-4.7).contains(&dip), "x2 dips to {dip}");
    assert_eq!(a.samples.len(), b.samples.len());
    let mut worst: f64 = 0.0;
    let scale: Vec<f64> = (0..2)
        .map(|i| a.samples.iter().map(|s| s.x[i].abs()).fold(0.0, f64::max))
        .collect();
    for (sa, sb) in a.samples.iter().zip(&b.samples) {
        assert_eq!(sa.t, sb.t);
        for (i, sc) in scale.iter().enumerate() {
            worst = worst.max((sa.x[i] - sb.x[i]).abs() / (1e-8 + 1e-6 * sc));
        }
    }
    // Within the solver tolerance (rtol 1e-6, atol 1e-8) relative to each state's size over the
    // run: in error coordinates x2 = alpha1 + z2 is rebuilt, so its error is alpha1's error,
    // which a relative tolerance taken where x2 crosses zero would not bound.
    assert!(worst < 1.0, "largest deviation {worst} tolerance units");
}

#[test]
fn third_order_example_completes_inside_constraints() {
    let s = load("third-order.toml");
    assert_eq!(s.design.order(), 3);
    let tr = assert_tracks("third-order", &s, &run(&s));
    assert!(tr.settling_time < 2.0, "{tr:?}");
}

#[test]
fn the_other_bundled_examples_track_inside_a_tenth_of_the_funnel() {
    for f in [
        "paper-example-2.toml",
        "negative-direction.toml",
        "unknown-direction.toml",
        "fourth-order.toml",
    ] {
        let s = load(f);
        assert_tracks(f, &s, &run(&s));
    }
}

#[test]
fn assumption_check_sees_the_direction() {
    let text = |f: &str| {
        std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../examples")
                .join(f),
        )
        .unwrap()
    };
    let gn = |src: &str| {
        let p = scenario::parse(src, "t.toml").unwrap();
        scenario::assumption_checks(&p)
            .into_iter()
            .find(|c| c.rule == "assumption_gn")
            .unwrap()
    };
    let neg = text("negative-direction.toml");
    assert_eq!(gn(&neg).status, Status::Pass);
    let wrong = neg.replace("direction = \"negative\"", "direction = \"positive\"");
    let c = gn(&wrong);
    assert_eq!(c.status, Status::Fail, "{}", c.message);
    assert!(
        c.message.contains("negative (direction \"negative\")"),
        "{}",
        c.message
    );
    assert_eq!(gn(&text("unknown-direction.toml")).status, Status::Pass);
    // A gain that changes sign on the box: suggest the Nussbaum controller.
    let mixed = neg.replace("- (1 + x1^2)*u", "+ x1*u");
    let c = gn(&mixed);
    assert_eq!(c.status, Status::Fail);
    assert!(c.message.contains("either sign"), "{}", c.message);
    // g1 vanishing somewhere on the box is flagged.
    let g1 = text("paper-example-1-expr.toml").replace("\"0.1*x1 + x2\"", "\"0.1*x1 + x1^2*x2\"");
    let p = scenario::parse(&g1, "t.toml").unwrap();
    let c = scenario::assumption_checks(&p)
        .into_iter()
        .find(|c| c.rule == "assumption_g")
        .unwrap();
    assert_ne!(c.status, Status::Pass, "{}", c.message);
}

fn text(name: &str) -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../examples")
            .join(name),
    )
    .unwrap()
}

#[test]
fn a_vanishing_input_gain_is_named_not_called_either_sign() {
    // g2 = 3 (1 - tanh(u)^2) on u in [-100, 100]: positive, but down to 0 (and rounding values
    // of order -1e-16 where tanh(u) = 1 in f64).
    let t = text("paper-example-1-expr.toml").replacen(
        "0.1*x1*x2 - 0.2*x1 + (1 + x1^2)*u",
        "0.1*x1*x2 - 0.2*x1 + 3*tanh(u)",
        1,
    );
    let p = scenario::parse(&t, "tanh.toml").unwrap();
    let lines = scenario::assumption_checks(&p);
    let gn = lines.iter().find(|l| l.rule == "assumption_gn").unwrap();
    assert_eq!(gn.status, Status::Warn, "{}", gn.message);
    assert!(gn.message.contains("approaches 0"), "{}", gn.message);
    assert!(gn.message.contains("control authority is lost"));
    assert!(!gn.message.contains("either sign"), "{}", gn.message);
}

#[test]
fn a_plant_without_its_input_fails_assumption_1() {
    // f2 = -x2: no u at all, so g2 = 0 everywhere; likewise f1 without x2.
    let t =
        text("paper-example-1-expr.toml").replacen("0.1*x1*x2 - 0.2*x1 + (1 + x1^2)*u", "-x2", 1);
    let p = scenario::parse(&t, "no-u.toml").unwrap();
    let lines = scenario::assumption_checks(&p);
    let gn = lines.iter().find(|l| l.rule == "assumption_gn").unwrap();
    assert_eq!(gn.status, Status::Fail, "{}", gn.message);
    assert!(
        gn.message.contains("does not depend on u"),
        "{}",
        gn.message
    );
    // `run` refuses it unless forced: the gate names the rule, placed in the text.
    let c = scenario::Checked::load(&t, "no-u.toml").unwrap();
    let refused = c.runnable(false).unwrap_err();
    let gn = refused
        .lines
        .iter()
        .find(|l| l.rule == "assumption_gn")
        .unwrap();
    assert!(gn.location.is_some(), "{gn:?}");
    assert!(
        refused
            .to_string()
            .starts_with("no-u.toml: `ftafc check` fails: ")
    );
    assert!(c.runnable(true).is_ok());
    // The bundled example runs unforced, and its lines are those of `ftafc check`.
    let bundled = text("paper-example-1-expr.toml");
    let c = scenario::Checked::load(&bundled, "e.toml").unwrap();
    assert!(c.runnable(false).is_ok() && c.failed().is_empty());
    assert_eq!(c.lines(), scenario::check(&bundled, "e.toml").unwrap());
}

#[test]
fn a_nussbaum_start_that_blows_up_is_warned_about() {
    let line = |t: &str| {
        let p = scenario::parse(t, "n.toml").unwrap();
        scenario::rules(&p)
            .into_iter()
            .find(|l| l.rule == "nussbaum_start")
            .unwrap()
    };
    let bundled = text("unknown-direction.toml");
    assert_eq!(line(&bundled).status, Status::Pass);
    let far = bundled.replacen(
        "initial_state = [2.05, 0.0]",
        "initial_state = [2.5, 0.1]",
        1,
    );
    let l = line(&far);
    assert_eq!(l.status, Status::Warn, "{}", l.message);
    assert_eq!(l.key, "controller.zeta0");
    assert!(l.location.is_some());
    // The warning is right: that run stops within milliseconds.
    let s = scenario::load(&far, "n.toml").unwrap();
    let r = s.simulate().unwrap();
    assert!(
        !r.completed() && r.stop.as_ref().unwrap().t() < 0.01,
        "{:?}",
        r.stop
    );
}

/// diffsol's methods (built with the `diffsol` feature; `.ci/run` runs this) on Example 1 in
/// error coordinates to t = 5 (past T0): each completes and its states agree with Radau IIA's at
/// every output row to 1e-4 of each state's size, which is what rtol = 1e-6 allows over a stiff
/// run (the methods' own errors, not rounding).
#[cfg(feature = "diffsol")]
#[test]
fn diffsol_methods_agree_with_radau_on_example_1() {
    use ftafc::Method;
    let s = load("paper-example-1.toml");
    let run = |method: Method| {
        let mut o = s.options.clone();
        o.t_end = 5.0;
        o.method = method;
        s.simulate_with(o).unwrap()
    };
    let reference = run(Method::Radau5);
    let scale: Vec<f64> = (0..2)
        .map(|i| {
            reference
                .samples
                .iter()
                .fold(0.0f64, |a, r| a.max(r.x[i].abs()))
        })
        .collect();
    for method in [Method::Bdf, Method::TrBdf2, Method::Esdirk34] {
        let t = run(method);
        assert!(t.completed(), "{method:?}: {:?}", t.stop);
        assert_eq!(t.samples.len(), reference.samples.len());
        let mut worst: f64 = 0.0;
        for (a, b) in t.samples.iter().zip(&reference.samples) {
            assert_eq!(a.t, b.t);
            for (i, sc) in scale.iter().enumerate() {
                worst = worst.max((a.x[i] - b.x[i]).abs() / sc);
            }
        }
        eprintln!("{method:?}: worst state deviation {worst:.2e} of the state's size");
        assert!(worst < 1e-4, "{method:?}: {worst:e}");
    }
}

/// `ftafc eval` (and Python's `evaluate`) and `trajectory.csv`: a value that is exactly zero is
/// 0, not -0 (`u` and `alpha_1` of a double integrator on its reference at rest were `-0.0`),
/// and `zeta` is refused
/// for a design whose control direction is known, where it is no state of the controller.
#[test]
fn eval_prints_no_negative_zero_and_refuses_a_zeta_it_would_ignore() {
    let text = r#"name = "double-integrator"
[plant]
f = ["x2", "u"]
initial_state = [0.0, 0.0]
[reference]
y = "0*t"
[constraints]
k = [1.0, 10.0]
[performance]
lambda = 0.3
mu0 = 1.0
mu_t0 = 0.1
tau = 1.0
[controller]
direction = "positive"
k = [1.0, 1.0]
a = [1.0, 1.0]
beta = [1.0, 1.0]
sigma = [1.0, 1.0]
theta0 = [0.0, 0.0]
[simulation]
t_end = 1.0
"#;
    let s = scenario::load(text, "di.toml").unwrap();
    let v = ftafc::output::evaluation(&s, 0.0, &[0.0, 0.0], None, None).unwrap();
    let printed = serde_json::to_string(&v).unwrap();
    assert!(!printed.contains("-0.0"), "{printed}");
    assert_eq!(v["u"], 0.0);
    // The run at rest: its u and alpha1 are -0 in f64 at every row; trajectory.csv writes 0.0.
    let t = s.simulate().unwrap();
    assert!(
        t.samples
            .iter()
            .any(|r| r.u == 0.0 && r.u.is_sign_negative())
    );
    let csv = ftafc::output::csv(&t);
    assert!(!csv.contains("-0.0"), "{}", &csv[..400.min(csv.len())]);
    match ftafc::output::evaluation(&s, 0.0, &[0.0, 0.0], None, Some(1.0)) {
        Err(ftafc::output::EvaluationError::Input { argument, problem }) => {
            assert_eq!(argument, "zeta");
            assert!(problem.contains("direction is known"), "{problem}");
        }
        other => panic!("{other:?}"),
    }
    // With an unknown direction zeta is the controller's state, and taken.
    let nussbaum = text
        .replace("\"positive\"", "\"unknown\"")
        .replace("theta0 = [0.0, 0.0]", "theta0 = [0.0, 0.0]\nzeta0 = 0.5");
    let s = scenario::load(&nussbaum, "di.toml").unwrap();
    let a = ftafc::output::evaluation(&s, 0.0, &[0.1, 0.0], None, Some(1.0)).unwrap();
    let b = ftafc::output::evaluation(&s, 0.0, &[0.1, 0.0], None, None).unwrap();
    assert_ne!(a["u"], b["u"], "{a} {b}");
}
