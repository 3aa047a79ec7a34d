//! Numerical faults stop a run with a typed reason, its time and context, and keep the
//! trajectory computed so far; none of them panics or writes a NaN into the samples.

use crate::common::{example1, load};
use ftafc::scenario::{self, Scenario};
use ftafc::{ControllerState, Direction, Fault, StopReason, Trajectory};
use std::path::Path;
use std::sync::atomic::AtomicBool;

fn run(s: &Scenario) -> Trajectory {
    let t = s.simulate().unwrap();
    for smp in &t.samples {
        let vals = [smp.t, smp.yd, smp.mu, smp.e, smp.u, smp.zeta, smp.nussbaum];
        assert!(
            vals.iter()
                .chain(&smp.x)
                .chain(&smp.theta)
                .chain(&smp.alpha)
                .chain(&smp.z)
                .all(|v| v.is_finite())
        );
    }
    t
}

fn last_t(t: &Trajectory) -> f64 {
    t.samples.last().unwrap().t
}

#[test]
fn state_constraint_breach() {
    let t = run(&load("tests/data/state-constraint.toml"));
    match t.stop.clone().unwrap() {
        StopReason::Fault {
            t: ts,
            fault:
                Fault::StateConstraint {
                    index,
                    bound,
                    value,
                },
        } => {
            assert_eq!(index, 1);
            assert_eq!(bound, 2.0);
            assert!(
                (value.abs() - 2.0).abs() < 1e-6,
                "located at the crossing: {value}"
            );
            assert!(ts > 0.5 && ts < 2.0);
            assert!(last_t(&t) <= ts && last_t(&t) > ts - 0.01);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn non_finite_right_hand_side() {
    let t = run(&load("tests/data/non-finite.toml"));
    match t.stop.clone().unwrap() {
        StopReason::Fault {
            t: ts,
            fault: Fault::NonFinite { what },
        } => {
            assert!((ts - 0.5).abs() < 1e-6, "{ts}");
            assert!(what.contains("plant"), "{what}");
        }
        other => panic!("{other:?}"),
    }
    assert!((last_t(&t) - 0.495).abs() < 1e-9 || (last_t(&t) - 0.5).abs() < 1e-9);
}

#[test]
fn step_limit_and_interrupt() {
    let mut s = load("../../examples/paper-example-1.toml");
    s.options.max_steps = 10;
    let t = run(&s);
    assert!(
        matches!(t.stop, Some(StopReason::StepLimit { steps: 10, .. })),
        "{:?}",
        t.stop
    );
    assert!(!t.samples.is_empty());
    let s = load("../../examples/paper-example-1.toml");
    let t = s
        .simulate_observed(s.options.clone(), &AtomicBool::new(true))
        .unwrap();
    assert_eq!(t.stop, Some(StopReason::Interrupted { t: 0.0 }));
    assert_eq!(t.samples.len(), 1);
    assert_eq!(t.stop.as_ref().unwrap().kind(), "interrupted");
}

/// An observer sees the run's progress, in order, up to `t_end`, and can stop it midway.
#[test]
fn an_observer_sees_progress_and_can_stop_the_run() {
    use std::sync::Mutex;
    struct Watch {
        seen: Mutex<Vec<f64>>,
        stop_after: f64,
    }
    impl ftafc::Observer for Watch {
        fn should_stop(&self) -> bool {
            self.seen
                .lock()
                .unwrap()
                .last()
                .is_some_and(|&t| t >= self.stop_after)
        }
        fn progress(&self, t: f64, t_end: f64) {
            assert_eq!(t_end, 20.0);
            self.seen.lock().unwrap().push(t);
        }
    }
    let s = load("../../examples/paper-example-1.toml");
    let all = Watch {
        seen: Mutex::new(Vec::new()),
        stop_after: f64::INFINITY,
    };
    let t = s.simulate_observed(s.options.clone(), &all).unwrap();
    let seen = all.seen.into_inner().unwrap();
    assert!(t.completed());
    assert_eq!(seen.len(), t.stats.steps, "one report per accepted step");
    assert!(seen.windows(2).all(|w| w[0] < w[1]) && *seen.last().unwrap() == 20.0);
    // Observing does not change the run.
    assert_eq!(t.samples, s.simulate().unwrap().samples);
    let half = Watch {
        seen: Mutex::new(Vec::new()),
        stop_after: 5.0,
    };
    let t = s.simulate_observed(s.options.clone(), &half).unwrap();
    match t.stop {
        Some(StopReason::Interrupted { t: ts }) => assert!((4.9..=5.5).contains(&ts), "{ts}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn step_size_underflow_when_the_loop_outruns_the_integrator() {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/unknown-direction.toml"),
    )
    .unwrap()
    .replace("initial_state = [2.05, 0.0]", "initial_state = [2.5, 0.1]");
    let s = scenario::load(&text, "u.toml").unwrap();
    let t = run(&s);
    match t.stop.clone().unwrap() {
        StopReason::StepSizeUnderflow { t: ts, h, u } => {
            assert!(ts > 0.0 && ts < 1e-3 && h < 1e-13);
            // The message names u where the steps collapsed.
            let u = u.expect("u at the last accepted point");
            let m = t.stop.as_ref().unwrap().to_string();
            assert!(m.contains(&format!("where u = {u:.4e}")), "{m}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn controller_faults_are_typed() {
    let d = example1();
    let st = ControllerState::new(&[0.2, 0.2], 0.0).unwrap();
    let yd = [2.0, 0.0, -2.0];
    assert!(matches!(
        d.evaluate(0.0, &[3.1, 0.1], &yd, &st),
        Err(Fault::FunnelExit { .. })
    ));
    assert!(matches!(
        d.evaluate(0.0, &[2.5, 8.1], &yd, &st),
        Err(Fault::StateConstraint { index: 2, .. })
    ));
    assert!(matches!(
        d.evaluate(0.0, &[f64::NAN, 0.1], &yd, &st),
        Err(Fault::NonFinite { .. })
    ));
    assert!(matches!(
        d.evaluate(0.0, &[2.5, 0.1], &[f64::INFINITY, 0.0, 0.0], &st),
        Err(Fault::NonFinite { .. })
    ));
    assert!(matches!(
        d.evaluate(0.0, &[2.5], &yd, &st),
        Err(Fault::Length { .. })
    ));
    let dk = d
        .to_builder()
        .constraints(&[3.2, 5.0])
        .centers_per_state(5)
        .build()
        .unwrap();
    assert!(matches!(
        dk.evaluate(0.0, &[2.5, 0.1], &yd, &st),
        Err(Fault::VirtualControl { index: 1, .. })
    ));
    let dn = d
        .to_builder()
        .direction(Direction::Unknown)
        .build()
        .unwrap();
    let big = ControllerState::from_raw(&[0.2, 0.2], 27.0);
    assert!(matches!(
        dn.evaluate(0.0, &[2.5, 0.1], &yd, &big),
        Err(Fault::NussbaumOverflow { .. })
    ));
    // Messages carry the numbers.
    let e = d
        .evaluate(0.0, &[3.1, 0.1], &yd, &st)
        .unwrap_err()
        .to_string();
    assert!(e.contains("|z1| = 1.1") && e.contains("mu = 1.05"), "{e}");
}

/// A stop before the first row still writes the initial point, and the margins come from
/// `x(0)` (attack B5): a quantizer of 100 measures Example 1's `x(0) = (2.2, 0)` as 0, which
/// the board cannot control from.
#[test]
fn a_stop_at_t0_keeps_the_initial_row_and_its_margins() {
    let text = crate::common::example_text("sampled-1khz.toml").replacen(
        "noise_std = [1e-3, 1e-3]",
        "quantization = [100.0, 100.0]",
        1,
    );
    let s = scenario::load(&text, "q.toml").unwrap();
    let t = s.simulate().unwrap();
    assert!(
        matches!(t.stop, Some(StopReason::MeasuredState { t, .. }) if t == 0.0),
        "{:?}",
        t.stop
    );
    assert_eq!(t.samples.len(), 1);
    let r = &t.samples[0];
    assert_eq!((r.t, r.x[0], r.x[1]), (0.0, 2.2, 0.0));
    assert_eq!(r.u, 0.0, "nothing was applied");
    assert!(r.u_cmd.is_nan(), "nothing was commanded");
    let m = t.metrics();
    assert_eq!(m.constraint_margin[0], 3.2 - 2.2);
    assert_eq!(m.constraint_margin[1], 8.0);
}

/// A virtual control that leaves its constraint between two samples is located there, and the
/// last row is the last admissible point before it (attack B6: the stop was reported at the
/// sample after, with the last row a sample earlier).
#[test]
fn a_sampled_virtual_control_breach_is_located_between_samples() {
    let text = crate::common::example_text("sampled-1khz.toml")
        .replacen("noise_std = [1e-3, 1e-3]", "u_rate = 1e-300", 1)
        .replacen("sample_time = 1e-3", "sample_time = 0.05", 1);
    let s = scenario::load(&text, "slew.toml").unwrap();
    let t = s.simulate().unwrap();
    let Some(StopReason::Fault { t: ts, .. }) = &t.stop else {
        panic!("{:?}", t.stop)
    };
    let last = t.samples.last().unwrap();
    assert!(
        last.t <= *ts && ts - last.t <= 1e-9 * ts.max(1.0),
        "stop at {ts}, last row at {}",
        last.t
    );
    // Not at a sample: between two.
    let k = ts / 0.05;
    assert!(
        (k - k.round()).abs() > 1e-6,
        "located at {ts}, a sample time"
    );
}

/// A plant that is not finite where the run starts fails `check`'s `plant_at_start` at its row
/// of `f`, and the gate refuses the run (which, forced, stops at t = 0): by its value
/// (`1/(x1 - 2.5)` from `x1(0) = 2.5`), or in continuous time by its derivative
/// (`sqrt(x2 - 0.1)` from `x2(0) = 0.1`). A board integrates the plant without derivatives, so
/// the second passes there; with a one-sample delay the first input is 0, not `u(0)`.
#[test]
fn a_plant_not_finite_at_the_start_fails_its_check_and_the_gate() {
    let text = crate::common::example_text("paper-example-1-expr.toml");
    let with = |from: &str, to: &str, extra: &str| {
        let t = text.replacen(from, to, 1);
        assert_ne!(t, text, "{from}");
        format!("{t}{extra}")
    };
    let line = |t: &str| {
        let lines = scenario::check(t, "p.toml").unwrap();
        lines
            .into_iter()
            .find(|l| l.rule == "plant_at_start")
            .expect("a plant_at_start line")
    };
    let board = "\n[implementation]\nsample_time = 1e-3\n";
    let value = with("\"0.1*x1 + x2\"", "\"0.1*x1 + x2 + 1/(x1 - 2.5)\"", "");
    let l = line(&value);
    assert_eq!(l.status, scenario::Status::Fail, "{l:?}");
    assert_eq!(l.key, "plant.f[1]");
    assert!(
        l.message.starts_with("x1' = f1(0, x(0), u) + d1(0) = inf"),
        "{l:?}"
    );
    let c = scenario::Checked::load(&value, "p.toml").unwrap();
    assert!(c.runnable(false).is_err());
    let forced = c.runnable(true).unwrap().simulate().unwrap();
    assert!(
        matches!(
            forced.stop,
            Some(StopReason::Fault { t, fault: Fault::NonFinite { .. } }) if t == 0.0
        ),
        "{:?}",
        forced.stop
    );

    // A disturbance that is not finite at t = 0 is placed at its own entry.
    let dist = with("\"0.5*cos(10*t)\"", "\"0.5*cos(10*t)/t\"", "");
    let l = line(&dist);
    assert_eq!(
        (l.status, l.key.as_str()),
        (scenario::Status::Fail, "plant.disturbance[2]"),
        "{l:?}"
    );
    assert!(l.message.starts_with("d2(0) = inf"), "{l:?}");

    let slope = with("\"0.1*x1 + x2\"", "\"0.1*x1 + x2 + sqrt(x2 - 0.1)\"", "");
    let l = line(&slope);
    assert_eq!(l.status, scenario::Status::Fail, "{l:?}");
    assert!(
        l.message
            .starts_with("the derivatives of f1 are not finite"),
        "{l:?}"
    );
    let l = line(&format!("{slope}{board}"));
    assert_eq!(l.status, scenario::Status::Pass, "{l:?}");
    assert!(l.message.ends_with(", finite"), "{l:?}");

    // In the second row, through u: finite only where u = 0 (sqrt(-u^2)), as over the
    // first period of a one-sample delay.
    let input = with(
        "\"0.1*x1*x2 - 0.2*x1 + (1 + x1^2)*u\"",
        "\"0.1*x1*x2 - 0.2*x1 + (1 + x1^2)*u + sqrt(-u^2)\"",
        "",
    );
    let l = line(&format!("{input}{board}"));
    assert_eq!(
        (l.status, l.key.as_str()),
        (scenario::Status::Fail, "plant.f[2]"),
        "{l:?}"
    );
    let l = line(&format!("{input}{board}delay = \"one-sample\"\n"));
    assert_eq!(l.status, scenario::Status::Pass, "{l:?}");
    assert!(l.message.contains("u = 0, finite"), "{l:?}");
    // Finite for |u| <= 1 only: u(0) = -3158 fails, the board's first input through a slew
    // limit of 100 /s (|v_0| <= 0.1 at Ts = 1 ms) or a saturation at -0.5 passes.
    let unit = with(
        "\"0.1*x1*x2 - 0.2*x1 + (1 + x1^2)*u\"",
        "\"0.1*x1*x2 - 0.2*x1 + (1 + x1^2)*u + 0*sqrt(1 - u^2)\"",
        "",
    );
    assert_eq!(line(&unit).status, scenario::Status::Fail);
    let l = line(&format!("{unit}{board}u_rate = 100.0\n"));
    assert_eq!(l.status, scenario::Status::Pass, "{l:?}");
    assert!(l.message.contains("u = -0.1"), "{l:?}");
    let l = line(&format!("{unit}{board}u_min = -0.5\n"));
    assert!(l.message.contains("u = -0.5, finite"), "{l:?}");
}
