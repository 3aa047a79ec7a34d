//! The closed loop in backstepping error coordinates (docs/method.md §5a): agreement with the plant
//! coordinates on the states, a resolved `u`, higher orders that complete, the exact Jacobian
//! of the new right-hand side, and the estimate of the error of `u`.

use crate::common::{assert_tracks, derivative_agrees, load, richardson, row_size};

/// Per-entry tolerance of the Jacobian check: relative to the difference, plus a floor
/// relative to the row.
const REL: f64 = 1e-6;
const ABS: f64 = 1e-9;
use ftafc::scenario::Scenario;
use ftafc::{Coordinates, ErrorLoop, Trajectory};

fn example(n: usize) -> Scenario {
    load(&format!("../../examples/paper-example-{n}.toml"))
}

fn with(s: &Scenario, coords: Coordinates, rtol: f64, atol: f64) -> Trajectory {
    let mut o = s.options.clone();
    o.coordinates = coords;
    o.rtol = rtol;
    o.atol = atol;
    let t = s.simulate_with(o).unwrap();
    assert!(t.completed(), "{}: {:?}", s.name, t.stop);
    t
}

/// Largest `|a - b|` of the states over the common output grid.
fn state_gap(a: &Trajectory, b: &Trajectory) -> f64 {
    assert_eq!(a.samples.len(), b.samples.len());
    let mut w: f64 = 0.0;
    for (sa, sb) in a.samples.iter().zip(&b.samples) {
        assert_eq!(sa.t, sb.t);
        for i in 0..a.n {
            w = w.max((sa.x[i] - sb.x[i]).abs());
        }
    }
    w
}

/// Largest `|u_a - u_b|` after `T0`, relative to the range of `u_b` there.
fn u_gap_after_t0(a: &Trajectory, b: &Trajectory) -> f64 {
    let t0 = a.design.performance().t0();
    let after: Vec<usize> = (0..b.samples.len())
        .filter(|&i| b.samples[i].t > t0)
        .collect();
    let lo = after
        .iter()
        .map(|&i| b.samples[i].u)
        .fold(f64::MAX, f64::min);
    let hi = after
        .iter()
        .map(|&i| b.samples[i].u)
        .fold(f64::MIN, f64::max);
    let gap = after
        .iter()
        .map(|&i| (a.samples[i].u - b.samples[i].u).abs())
        .fold(0.0, f64::max);
    gap / (hi - lo)
}

#[test]
fn both_forms_agree_on_the_states_of_the_paper_examples() {
    for n in [1, 2] {
        let s = example(n);
        let e = with(&s, Coordinates::Error, 1e-8, 1e-10);
        let x = with(&s, Coordinates::State, 1e-8, 1e-10);
        let gap = state_gap(&e, &x);
        assert!(gap < 1e-6, "example {n}: states differ by {gap:e}");
    }
}

#[test]
fn u_after_t0_is_resolved_at_the_default_tolerances() {
    // The reference: the error form at rtol 1e-10.
    for (n, rtol, atol) in [(1, 1e-10, 1e-12), (2, 1e-10, 1e-12)] {
        let s = example(n);
        let fine = with(&s, Coordinates::Error, rtol, atol);
        let default = with(&s, Coordinates::Error, s.options.rtol, s.options.atol);
        let gap = u_gap_after_t0(&default, &fine);
        assert!(gap < 1e-3, "example {n}: u off by {gap:e} of its range");
        eprintln!("example {n}: u after T0 off by {gap:.2e} of its range");
        // The estimate says so too, and the state form's u is flagged as unresolved.
        let est = default.u_error.unwrap();
        assert_eq!(est.resolved(), Some(true), "example {n}: {est:?}");
        let state = with(&s, Coordinates::State, s.options.rtol, s.options.atol);
        let gap_state = u_gap_after_t0(&state, &fine);
        assert!(
            gap_state > 0.1,
            "example {n}: state form u gap {gap_state:e}"
        );
        assert_eq!(
            state.u_error.unwrap().resolved(),
            Some(false),
            "example {n}"
        );
    }
}

#[test]
fn u_error_warning_fires_when_under_resolved_and_not_when_resolved() {
    let s = example(2);
    let loose = with(&s, Coordinates::Error, 1e-2, 1e-3);
    let tight = with(&s, Coordinates::Error, 1e-7, 1e-9);
    let (l, t) = (loose.u_error.unwrap(), tight.u_error.unwrap());
    assert_eq!(l.resolved(), Some(false), "loose: {l:?}");
    assert_eq!(t.resolved(), Some(true), "tight: {t:?}");
    assert!(l.max_after_t0.unwrap() > 100.0 * t.max_after_t0.unwrap());
}

/// Tolerances far below what f64 resolves of the `z_i` do not make the steps collapse: each
/// `z_i` tolerance stops at its rounding floor. Before the floor, Example 2 at rtol 1e-11 hit
/// the limit of 2e6 steps at t = 3.1 s (and took 641365 steps at 1e-10); with it, 9365 steps,
/// and its `u` after `T0` agrees with the run at 1e-10 to 1e-5 of its range (measured: 6.9e-7).
#[test]
fn tolerances_below_the_rounding_floor_do_not_collapse_the_steps() {
    let s = example(2);
    let mut o = s.options.clone();
    o.max_steps = 50_000;
    let mut run = |rtol: f64, atol: f64| {
        o.rtol = rtol;
        o.atol = atol;
        let t = s.simulate_with(o.clone()).unwrap();
        assert!(
            t.completed(),
            "rtol {rtol}: {:?} after {} steps",
            t.stop,
            t.stats.steps
        );
        t
    };
    let (a, b) = (run(1e-11, 1e-13), run(1e-10, 1e-12));
    let gap = u_gap_after_t0(&a, &b);
    assert!(gap < 1e-5, "u differs by {gap:e} of its range");
}

#[test]
fn third_order_examples_complete_in_error_coordinates() {
    for path in [
        "../../examples/third-order.toml",
        "tests/data/third-order-large-error.toml",
    ] {
        let s = load(path);
        let t = s.simulate().unwrap();
        assert_tracks(path, &s, &t);
        if path.contains("large") {
            assert!(t.samples[0].u.abs() > 1e3, "u(0) = {}", t.samples[0].u);
        }
        assert_eq!(t.u_error.unwrap().resolved(), Some(true), "{path}");
    }
}

#[test]
fn fourth_order_with_a_wide_funnel_tracks_inside_a_tenth_of_it() {
    let s = load("tests/data/fourth-order-mu1.toml");
    assert_eq!(s.options.t_end, 20.0);
    let t = s.simulate().unwrap();
    assert_tracks("fourth-order mu_t0 = 1", &s, &t);
}

/// The error-form Jacobian (one pass over gradient numbers) against central differences of
/// the error-form right-hand side, at points along a short run.
fn check_jacobian(s: &Scenario, t_end: f64) {
    let mut o = s.options.clone();
    o.t_end = t_end;
    o.output_step = t_end / 20.0;
    let traj = s.simulate_with(o).unwrap();
    let lp = ErrorLoop::new(&s.design, &s.plant, &s.reference);
    let m = lp.dim();
    let mut checked = 0;
    for smp in traj.samples.iter().step_by(3) {
        let mut y: Vec<f64> = smp.x[..s.design.order()].to_vec();
        y.extend_from_slice(&smp.theta[..s.design.order()]);
        if m > y.len() {
            y.push(smp.zeta);
        }
        let w = lp.from_state(smp.t, &y).unwrap();
        let jac = lp.jacobian(smp.t, &w).unwrap();
        for c in 0..m {
            // Richardson-extrapolated central differences. An error z_i near zero (on the
            // manifold) still gets steps well above the rounding of the right-hand side: a step
            // of 1e-10 leaves differences of rounding of 1e-6 relative in the z1' row.
            let column = richardson(1e-3 * w[c].abs().max(1e-2), |h| {
                let mut wh = w.clone();
                wh[c] += h;
                let mut f = vec![0.0; m];
                lp.right_hand_side(smp.t, &wh, &mut f).ok()?;
                Some(f)
            })
            .expect("the differences stay inside the admissible set");
            for (r, &fd) in column.iter().enumerate() {
                let (ad, row) = (jac[r * m + c], row_size(&jac, m, r));
                assert!(
                    derivative_agrees(ad, fd, row, REL, ABS),
                    "{} t = {}: J[{r}][{c}] AD {ad:e} FD {fd:e} (row {row:e})",
                    s.name,
                    smp.t
                );
            }
        }
        checked += 1;
    }
    assert!(checked >= 5);
}

#[test]
fn error_form_jacobian_matches_central_differences() {
    check_jacobian(&example(1), 5.0);
    check_jacobian(&example(2), 5.0);
    check_jacobian(&load("../../examples/third-order.toml"), 5.0);
    // Fourth order: the evaluation engine's tangents through three recorded gradient layers.
    check_jacobian(&load("tests/data/fourth-order-mu1.toml"), 5.0);
}

#[test]
fn error_and_state_coordinates_map_into_each_other() {
    let s = example(1);
    let mut o = s.options.clone();
    o.t_end = 5.0;
    let traj = s.simulate_with(o).unwrap();
    let lp = ErrorLoop::new(&s.design, &s.plant, &s.reference);
    for smp in traj.samples.iter().step_by(50) {
        let y = [smp.x[0], smp.x[1], smp.theta[0], smp.theta[1]];
        let w = lp.from_state(smp.t, &y).unwrap();
        assert!(
            (w[1] - smp.z[1]).abs() <= 1e-9 * smp.z[1].abs().max(1e-6),
            "z2 of the run"
        );
        let back = lp.to_state(smp.t, &w).unwrap();
        for k in 0..4 {
            assert!(
                (back[k] - y[k]).abs() <= 4.0 * f64::EPSILON * y[k].abs().max(1.0),
                "{k}"
            );
        }
    }
}

/// The third-order example run by the evaluation engine (the default from n = 3) and by the
/// nested-dual reference path: the same run up to the solver's tolerances (their Jacobians and
/// right-hand sides differ in the last bits, so Newton's iterates do), with `u` resolved by
/// both.
#[test]
fn engine_and_nested_runs_agree_on_the_third_order_example() {
    let s = load("../../examples/third-order.toml");
    assert!(s.design.tape().is_some(), "Auto uses the engine at n = 3");
    let a = with(&s, Coordinates::Error, 1e-8, 1e-10);
    let mut nested = s.clone();
    nested.design = s.design.with_evaluator(ftafc::Evaluator::Nested);
    assert!(nested.design.tape().is_none());
    let b = with(&nested, Coordinates::Error, 1e-8, 1e-10);
    let gap = state_gap(&a, &b);
    assert!(gap < 1e-6, "states differ by {gap:e}");
    let ug = u_gap_after_t0(&a, &b);
    assert!(ug < 1e-5, "u after T0 differs by {ug:e} of its range");
}

/// Order 5, the largest the builder admits: its closed loop (by the evaluation engine's tape,
/// gradients four levels deep) runs to its horizon and tracks inside a tenth of its funnel, and
/// its Jacobian agrees with differences entry by entry. (Its `u` after T0 is not resolved at
/// any tolerance: `u` reaches 4e7 in the transient, and the run says so.)
#[test]
fn fifth_order_with_a_wide_funnel_runs_and_tracks() {
    let s = load("tests/data/fifth-order-mu1.toml");
    assert_eq!(s.design.order(), 5);
    let t = s.simulate().unwrap();
    assert_tracks("fifth-order mu_t0 = 1", &s, &t);
    assert_eq!(t.u_error.unwrap().resolved(), Some(false));
    check_jacobian(&s, 2.0);
}
