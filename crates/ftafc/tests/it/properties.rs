//! Property tests: random scenarios drawn inside the checked design space either complete
//! with the SPEC invariants (funnel held, constraints respected) or stop with a typed reason;
//! never a NaN in the samples, never a panic. Random controller inputs, finite or not, give a
//! value or a typed fault, never a panic.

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

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn random_scenarios_complete_or_stop_typed(
        lambda in 0.05f64..0.45,
        mu0 in 0.5f64..2.0,
        mu_t0 in 0.05f64..0.5,
        tau in 0.5f64..2.0,
        kc in (2.5f64..4.0, 10.0f64..60.0),
        gains in prop::array::uniform8(0.2f64..8.0),
        plant in (-0.5f64..0.5, 0.5f64..2.0, -0.3f64..0.3, 0.5f64..2.0),
        reference in (0.2f64..1.2, 0.2f64..2.0),
        x0 in (-0.4f64..0.4, -1.0f64..1.0),
    ) {
        let text = scenario_text(lambda, mu0, mu_t0, tau, kc, gains, plant, reference, x0);
        // Draws that `check` refuses are outside the design space.
        let s = match scenario::load(&text, "random.toml") {
            Ok(s) => s,
            Err(_) => return Ok(()),
        };
        let t = s.simulate()
            .expect("a checked scenario starts");
        for smp in &t.samples {
            prop_assert!(smp.x.iter().chain(&smp.theta).chain(&smp.alpha).chain(&smp.z).all(|v| v.is_finite()));
            prop_assert!(smp.u.is_finite() && smp.e.is_finite() && smp.mu.is_finite());
        }
        let m = t.metrics();
        match &t.stop {
            None => {
                prop_assert!(m.funnel_held, "{}", text);
                prop_assert!(m.constraint_margin.iter().all(|&c| c > 0.0), "{}", text);
                prop_assert!(m.virtual_control_margin.iter().all(|&c| c > 0.0), "{}", text);
            }
            Some(r) => {
                prop_assert!(!r.kind().is_empty());
                prop_assert!(r.t().is_finite() && r.t() >= 0.0);
                prop_assert!(t.samples.last().is_none_or(|x| x.t <= r.t() + 1e-12));
            }
        }
    }

    #[test]
    fn controller_never_panics(
        t in prop::num::f64::ANY,
        x in prop::array::uniform2(prop::num::f64::ANY),
        yd in prop::array::uniform3(prop::num::f64::ANY),
        th in prop::array::uniform2(prop::num::f64::ANY),
        zeta in prop::num::f64::ANY,
    ) {
        let d = ftafc::plant::PaperExample1::paper_design()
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
