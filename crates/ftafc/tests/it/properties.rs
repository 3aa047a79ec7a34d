//! Property tests: random scenarios drawn inside the checked design space either complete or
//! stop with a typed reason, never a NaN in the samples, never a panic, and enough of them
//! load and complete that this is not passed by refusing every draw. Random controller inputs
//! give a value or a typed fault, never a panic; drawn from the admissible region, most reach
//! the computed branch.

use ftafc::ControllerState;
use ftafc::scenario;
use proptest::prelude::*;

#[allow(clippy::too_many_arguments)]
fn scenario_text(
    lambda: f64,
    mu0: f64,
    mu_t0: f64,
    tau: f64,
    kc: (f64, f64),
    gains: [f64; 8],
    plant: (f64, f64, f64, f64),
    reference: (f64, f64),
    x0: (f64, f64),
) -> String {
    let (a1, b1, c2, d2) = plant;
    let (amp, w) = reference;
    format!(
        r#"name = "random"
[plant]
f = ["{a1}*x1 + {b1}*x2", "{c2}*x1*x2 + ({d2} + x1^2)*u"]
disturbance = ["0.05*sin(t)", "0.05*cos(3*t)"]
initial_state = [{}, {}]
[reference]
y = "{amp}*sin({w}*t)"
[constraints]
k = [{}, {}]
[performance]
lambda = {lambda}
mu0 = {mu0}
mu_t0 = {mu_t0}
tau = {tau}
[controller]
k = [{}, {}]
a = [{}, {}]
beta = [{}, {}]
sigma = [{}, {}]
theta0 = [0.1, 0.1]
[simulation]
t_end = 4.0
output_step = 0.01
"#,
        x0.0,
        x0.1,
        kc.0,
        kc.1,
        gains[0],
        gains[1],
        gains[2],
        gains[3],
        gains[4],
        gains[5],
        gains[6],
        gains[7]
    )
}

/// Runs `cases` draws of `strategy` through `test` with a fixed seed (the same cases on every
/// machine), failing on the first failing case with proptest's shrunk input.
fn run_cases<S: Strategy>(
    cases: u32,
    strategy: S,
    test: impl Fn(S::Value) -> Result<(), TestCaseError>,
) where
    S::Value: std::fmt::Debug,
{
    let config = ProptestConfig {
        cases,
        failure_persistence: None,
        rng_algorithm: proptest::test_runner::RngAlgorithm::ChaCha,
        ..ProptestConfig::default()
    };
    let mut runner = proptest::test_runner::TestRunner::new_with_rng(
        config,
        proptest::test_runner::TestRng::from_seed(
            proptest::test_runner::RngAlgorithm::ChaCha,
            &[7; 32],
        ),
    );
    if let Err(e) = runner.run(&strategy, test) {
        panic!("{e}");
    }
}

/// Random scenarios: the ones `check` admits complete (or stop with a typed reason, inside
/// their last row), with finite samples; and enough of them load and complete that the
/// property is not passed by rejecting every draw (floors: 3/4 of the draws load and 3/4
/// complete; with this seed all 64 do).
#[test]
fn random_scenarios_complete_or_stop_typed() {
    use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};
    const CASES: u32 = 64;
    let (loaded, completed) = (AtomicUsize::new(0), AtomicUsize::new(0));
    let strategy = (
        (0.05f64..0.45, 0.5f64..2.0, 0.05f64..0.5, 0.5f64..2.0),
        (2.5f64..4.0, 10.0f64..60.0),
        prop::array::uniform8(0.2f64..8.0),
        (-0.5f64..0.5, 0.5f64..2.0, -0.3f64..0.3, 0.5f64..2.0),
        (0.2f64..1.2, 0.2f64..2.0),
        (-0.4f64..0.4, -1.0f64..1.0),
    );
    run_cases(
        CASES,
        strategy,
        |(perf, kc, gains, plant, reference, x0)| {
            let (lambda, mu0, mu_t0, tau) = perf;
            let text = scenario_text(lambda, mu0, mu_t0, tau, kc, gains, plant, reference, x0);
            // Draws that `check` refuses are outside the design space.
            let Ok(s) = scenario::load(&text, "random.toml") else {
                return Ok(());
            };
            loaded.fetch_add(1, Relaxed);
            let t = s.simulate().expect("a checked scenario starts");
            for smp in &t.samples {
                prop_assert!(
                    smp.x
                        .iter()
                        .chain(&smp.theta)
                        .chain(&smp.alpha)
                        .chain(&smp.z)
                        .all(|v| v.is_finite())
                );
                prop_assert!(smp.u.is_finite() && smp.e.is_finite() && smp.mu.is_finite());
            }
            match &t.stop {
                None => {
                    completed.fetch_add(1, Relaxed);
                    prop_assert!(
                        t.samples.last().is_some_and(|r| r.t == s.options.t_end),
                        "{}",
                        text
                    );
                }
                Some(r) => {
                    prop_assert!(!r.kind().is_empty());
                    prop_assert!(r.t().is_finite() && r.t() >= 0.0 && r.t() <= s.options.t_end);
                    prop_assert!(t.samples.last().is_none_or(|x| x.t <= r.t() + 1e-12));
                }
            }
            Ok(())
        },
    );
    let (l, c) = (loaded.into_inner(), completed.into_inner());
    let n = CASES as usize;
    assert!(
        4 * l >= 3 * n && 4 * c >= 3 * n,
        "{l} of {n} draws loaded, {c} completed: the property was barely exercised"
    );
}

/// Random controller inputs drawn from the admissible region of Example 1's design with the
/// Nussbaum gain before T0 (|x1| < 3.2, |x2| < 8, |z1| within a tenth of mu, thetahat in
/// [0, 1], moderate zeta), where most points pass every check and reach the computed branch: there `u`, `thetahat'` and `zeta'` are finite or
/// the point is refused with a typed fault. At least three quarters of the draws must be evaluated.
#[test]
fn controller_on_admissible_inputs_is_finite_or_faults() {
    use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};
    const CASES: u32 = 256;
    let evaluated = AtomicUsize::new(0);
    let d = ftafc::scenario::paper::example_1()
        .design
        .to_builder()
        .direction(ftafc::Direction::Unknown)
        .build()
        .unwrap();
    let strategy = (
        0.0f64..3.3,
        (-3.1f64..3.1, -7.9f64..7.9),
        (-2.0f64..2.0, -2.0f64..2.0, -2.0f64..2.0),
        (0.0f64..1.0, 0.0f64..1.0),
        -20.0f64..20.0,
    );
    run_cases(CASES, strategy, |(t, x, yd, th, zeta)| {
        // A reference near x1 keeps most draws inside the funnel and |alpha1| below k_c2.
        let mu = d.performance().value(t);
        let yd = [x.0 - 0.1 * mu * yd.0 / 2.0, yd.1, yd.2];
        let st = ControllerState::new(&[th.0, th.1], zeta).unwrap();
        if let Ok(o) = d.evaluate(t, &[x.0, x.1], &yd, &st) {
            evaluated.fetch_add(1, Relaxed);
            prop_assert!(o.u.is_finite());
            prop_assert!(o.theta_dot().iter().all(|v| v.is_finite()));
            prop_assert!(o.zeta_dot.is_finite());
        }
        Ok(())
    });
    let e = evaluated.into_inner();
    assert!(
        4 * e >= 3 * CASES as usize,
        "only {e} of {CASES} draws were evaluated"
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// Any f64 at all, NaN and infinities included: a value or a typed fault, never a panic.
    #[test]
    fn controller_never_panics(
        t in prop::num::f64::ANY,
        x in prop::array::uniform2(prop::num::f64::ANY),
        yd in prop::array::uniform3(prop::num::f64::ANY),
        th in prop::array::uniform2(prop::num::f64::ANY),
        zeta in prop::num::f64::ANY,
    ) {
        let d = ftafc::scenario::paper::example_1().design
            .to_builder()
            .direction(ftafc::Direction::Unknown)
            .build()
            .unwrap();
        let st = ControllerState::from_raw(&th, zeta);
        if let Ok(o) = d.evaluate(t, &x, &yd, &st) {
            prop_assert!(o.u.is_finite());
            prop_assert!(o.theta_dot().iter().all(|v| v.is_finite()));
        }
    }

    #[test]
    fn scenario_parser_never_panics(text in "\\PC{0,400}") {
        let _ = scenario::load(&text, "fuzz.toml");
    }

    #[test]
    fn expressions_never_panic(src in "[-+*/^(),.0-9a-z ]{0,60}", x in prop::num::f64::ANY) {
        let names = vec!["t".to_string(), "x1".to_string()];
        if let Ok(e) = ftafc::expr::Expr::parse(&src, &ftafc::expr::Symbols { variables: &names, constants: &[] }) {
            let _ = e.eval(&[x, x]);
            let mut out = [0.0; 4];
            e.time_derivatives(0, 2, x, &mut out);
        }
    }
}
