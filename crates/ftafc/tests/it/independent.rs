//! The control law against values computed by a separate symbolic implementation of the
//! method (docs/method.md §9): the Nussbaum controller of the paper's Example 2 at two points
//! with `zeta'`, and the bundled third-order example; and two board runs (§5b) against the
//! rows of a separate implementation of the sampled loop (`tests/data/independent/`). Every evaluation path (nested dual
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

/// The rows of a sampled run computed by the separate implementation
/// `tests/data/independent/sampled_n2.py` (docs/method.md §2-4 and §5b from the text, sympy for
/// the partials, 40-digit arithmetic for the law, DOP853 at `rtol = 1e-12` between samples):
/// `t, x1, x2, u_cmd, u, thetahat_1, thetahat_2, zeta` at every output row.
fn independent_rows(name: &str) -> Vec<[f64; 8]> {
    let text = std::fs::read_to_string(crate::common::crate_path(&format!(
        "tests/data/independent/{name}.csv"
    )))
    .unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|c| c.parse().unwrap()).collect();
            v.try_into().unwrap()
        })
        .collect()
}

/// A board run (docs/method.md §5b: the controller at every sample, thetahat and zeta by forward
/// Euler, the command limited by the slew rate then saturated, held one period late, measured
/// through a quantizer) against the separate implementation, row by row, to 1e-10 of
/// `max(1, |value|)` (they agree to about 3e-13). A delay missing, a slew limit 0.1 % off or
/// `zeta'` 1e-6 off each fail it (tried). The order of the two limits is not tested: with
/// `v_(k-1)` inside `[u_min, u_max]` both orders clip to the same value.
#[test]
fn sampled_runs_against_an_independent_implementation() {
    for name in ["board-pure-feedback", "board-nussbaum"] {
        let s = crate::common::load(&format!("tests/data/independent/{name}.toml"));
        let t = s.simulate().unwrap();
        assert!(t.completed(), "{name}: {:?}", t.stop);
        let want = independent_rows(name);
        assert_eq!(t.samples.len(), want.len(), "{name}: rows");
        let columns = ["t", "x1", "x2", "u_cmd", "u", "theta1", "theta2", "zeta"];
        for (s, w) in t.samples.iter().zip(&want) {
            let got = [
                s.t, s.x[0], s.x[1], s.u_cmd, s.u, s.theta[0], s.theta[1], s.zeta,
            ];
            for c in 0..8 {
                let err = (got[c] - w[c]).abs() / w[c].abs().max(1.0);
                assert!(
                    err < 1e-10,
                    "{name} at t = {}: {} = {:.16e}, independent {:.16e} ({err:.1e})",
                    w[0],
                    columns[c],
                    got[c],
                    w[c]
                );
            }
        }
    }
}
