//! The control law against values computed by a separate symbolic implementation of the
//! method (docs/method.md §9): the Nussbaum controller of the paper's Example 2 at two points
//! with `zeta'`, and the bundled third-order example. Every evaluation path (nested dual
//! numbers and the tape) must reproduce them to 1e-9 relative, so a term wrong in both paths
//! fails here. The negative direction is derived from the positive one by the sign rule of
//! docs/method.md §4 (`u = +B_n` where the positive law has `u = -B_n`, all else equal).

use crate::common::{example, example_text, load_text};
use ftafc::reference::Reference;
use ftafc::scenario::Scenario;
use ftafc::{ControllerState, Evaluation, Evaluator};

/// One point of the independent table: the inputs and the expected outputs.
struct Point {
    file: &'static str,
    t: f64,
    x: &'static [f64],
    theta: &'static [f64],
    zeta: f64,
    u: f64,
    alpha: &'static [f64],
    e: f64,
    theta_dot: &'static [f64],
    zeta_dot: Option<f64>,
}

const POINTS: [Point; 3] = [
    Point {
        file: "paper-example-2.toml",
        t: 0.5,
        x: &[0.4208669926581386, 0.9360863662779496],
        theta: &[0.006863913691803191, 0.0010606754368316152],
        zeta: 1.1611471258182824,
        u: -5.154188416670383,
        alpha: &[0.9260860804031855],
        e: -0.1567098446214799,
        theta_dot: &[0.009840985358359838, 0.0043400583827753955],
        zeta_dot: Some(0.05756622492357794),
    },
    Point {
        file: "paper-example-2.toml",
        t: 1.3,
        x: &[0.9595000820883355, 0.27932717427206283],
        theta: &[0.0034117882764169525, 0.0013546211513269268],
        zeta: 1.2093720116826638,
        u: -16.692708806551934,
        alpha: &[0.2769679887488763],
        e: -0.03148904456316544,
        theta_dot: &[-0.016613777951728095, -0.0035560792828836438],
        zeta_dot: Some(0.028424457074262416),
    },
    Point {
        file: "third-order.toml",
        t: 0.5,
        x: &[0.2955729551160741, 0.4873588311753735, 0.07010663032839558],
        theta: &[
            0.003165261596698573,
            0.0018064585231673557,
            0.00023507082744294802,
        ],
        zeta: 0.0,
        u: -1.2646515261938072,
        alpha: &[0.4890962990580506, 0.0700863114399728],
        e: -0.16168350999907274,
        theta_dot: &[
            0.01408790586286113,
            -0.001787269737073496,
            -0.00023081506147231936,
        ],
        zeta_dot: None,
    },
];

const EVALUATORS: [Evaluator; 3] = [Evaluator::Nested, Evaluator::Engine, Evaluator::Auto];

fn rel(got: f64, want: f64) -> f64 {
    (got - want).abs() / want.abs()
}

/// The controller of `s` at the point `p`, by `evaluator`.
fn evaluate(s: &Scenario, p: &Point, evaluator: Evaluator) -> Evaluation<f64> {
    let n = s.design.order();
    let mut yd = vec![0.0; n + 1];
    s.reference.derivatives(p.t, &mut yd);
    let st = ControllerState::new(p.theta, p.zeta).unwrap();
    s.design
        .with_evaluator(evaluator)
        .evaluate(p.t, p.x, &yd, &st)
        .unwrap_or_else(|f| panic!("{} at t = {}: {f}", p.file, p.t))
}

/// Every output of `o` against the table, to 1e-9 relative; `sign` multiplies the expected `u`.
fn assert_matches(o: &Evaluation<f64>, p: &Point, sign: f64, what: &str) {
    let mut checks = vec![("u".to_string(), o.u, sign * p.u), ("e".into(), o.e, p.e)];
    for (i, &a) in p.alpha.iter().enumerate() {
        checks.push((format!("alpha_{}", i + 1), o.alpha()[i], a));
    }
    for (i, &d) in p.theta_dot.iter().enumerate() {
        checks.push((format!("thetahat_{}'", i + 1), o.theta_dot()[i], d));
    }
    if let Some(zd) = p.zeta_dot {
        checks.push(("zeta'".into(), o.zeta_dot, zd));
    } else {
        assert_eq!(o.zeta_dot, 0.0, "{what}: zeta' of a known direction");
    }
    for (name, got, want) in checks {
        assert!(
            rel(got, want) < 1e-9,
            "{what}, {name}: got {got:.16e}, want {want:.16e} (relative error {:.1e})",
            rel(got, want)
        );
    }
}

#[test]
fn nussbaum_law_and_third_order_against_independent_values() {
    for p in &POINTS {
        let s = example(p.file);
        for ev in EVALUATORS {
            let o = evaluate(&s, p, ev);
            assert_matches(&o, p, 1.0, &format!("{} t = {} by {ev:?}", p.file, p.t));
        }
    }
}

/// The sign rule: the same design with `direction = "negative"` gives `u = +B_n` and leaves
/// every `alpha_i`, `e` and `thetahat'` as they are (they do not depend on the sign of `g_n`).
#[test]
fn negative_direction_by_the_sign_rule() {
    let p = &POINTS[2];
    let text = example_text(p.file);
    assert!(text.contains("direction = \"positive\""));
    let s = load_text(&text.replace("direction = \"positive\"", "direction = \"negative\""));
    for ev in EVALUATORS {
        let o = evaluate(&s, p, ev);
        assert_matches(&o, p, -1.0, &format!("negative third-order by {ev:?}"));
    }
}
