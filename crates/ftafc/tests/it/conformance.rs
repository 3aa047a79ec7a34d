//! docs/method.md §9 conformance values: Example 1 at t = 0, pure function evaluation.

use crate::common::example1;
use ftafc::{ControllerState, Design};

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

#[test]
fn example1_at_t0() {
    let d = example1();
    let st = ControllerState::new(&[0.2, 0.2], 0.0).unwrap();
    // y_d = 2 cos t: y_d(0) = 2, y_d'(0) = 0, y_d''(0) = -2.
    let o = d
        .evaluate(0.0, &[2.5, 0.1], &[2.0, 0.0, -2.0], &st)
        .unwrap();
    let mu = o.mu();
    assert!(rel(mu[0], 1.05) < 1e-14 && rel(mu[1], -1.0) < 1e-14 && rel(mu[2], 0.7) < 1e-14);
    let checks = [
        ("e", o.e, 0.9278644034740524),
        ("alpha_1", o.alpha()[0], -5.125859678240529),
        ("z_2", o.z()[1], 5.225859678240528),
        ("u", o.u, -3158.099311571694),
        ("thetahat_1'", o.theta_dot()[0], 2.5427575488410827),
        ("thetahat_2'", o.theta_dot()[1], 15517.680877897476),
    ];
    for (name, got, want) in checks {
        assert!(
            rel(got, want) < 1e-9,
            "{name}: got {got:.16e}, want {want:.16e}"
        );
    }
}

#[test]
fn initial_point_rules_of_spec_7() {
    use ftafc::DesignError;
    let d = example1();
    let st = ControllerState::new(&[0.2, 0.2], 0.0).unwrap();
    let yd = [2.0, 0.0, -2.0];
    assert!(d.check_initial(&[2.5, 0.1], &yd, &st).is_ok());
    assert!(matches!(
        d.check_initial(&[3.3, 0.1], &yd, &st),
        Err(DesignError::InitialStateOutside { index: 1, .. })
    ));
    assert!(matches!(
        d.check_initial(&[2.5, -8.0], &yd, &st),
        Err(DesignError::InitialStateOutside { index: 2, .. })
    ));
    assert!(matches!(
        d.check_initial(&[0.9, 0.1], &yd, &st),
        Err(DesignError::InitialFunnel { .. })
    ));
    let narrow = Design::builder(2)
        .performance(0.3, 1.0, 0.05, 1.0)
        .constraints(&[3.2, 5.0])
        .gains(d.k())
        .a(&[1.0, 1.0])
        .beta(&[5.0, 5.0])
        .sigma(&[5.0, 5.0])
        .build()
        .unwrap();
    assert!(matches!(
        narrow.check_initial(&[2.5, 0.1], &yd, &st),
        Err(DesignError::InitialVirtualControl {
            index: 1,
            next: 2,
            ..
        })
    ));
    assert!(matches!(
        ControllerState::new(&[0.2, -0.1], 0.0),
        Err(DesignError::NegativeTheta { index: 2, .. })
    ));
    assert!(matches!(
        ControllerState::new(&[0.2, 0.2], f64::NAN),
        Err(DesignError::ZetaOutOfRange { .. })
    ));
    assert!(matches!(
        d.check_initial(&[2.5, f64::INFINITY], &yd, &st),
        Err(DesignError::NonFinite { .. })
    ));
}
