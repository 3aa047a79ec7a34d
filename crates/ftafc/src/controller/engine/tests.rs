use super::*;
use crate::law::barrier::atanh_over_derivative;
use num_dual::Dual3_64;

#[test]
fn atanh_over_derivatives_match_dual_numbers() {
    for &w in &[
        -0.93, -0.6, -0.5, -0.35, -0.1, -0.04, 0.0, 0.02, 0.0999, 0.1, 0.3, 0.49, 0.51, 0.8, 0.97,
    ] {
        let d = crate::law::barrier::atanh_over(Dual3_64::new(w, 1.0, 0.0, 0.0));
        for (k, want) in [d.re, d.v1, d.v2, d.v3].into_iter().enumerate() {
            let got = atanh_over_derivative(w, k);
            assert!(
                (got - want).abs() <= 1e-11 * want.abs().max(1.0),
                "w = {w}, k = {k}: {got} vs {want}"
            );
        }
        // Fourth and fifth derivatives by Richardson-extrapolated central differences of
        // the third and fourth.
        for k in 4..=5 {
            let c = |h: f64| {
                (atanh_over_derivative(w + h, k - 1) - atanh_over_derivative(w - h, k - 1))
                    / (2.0 * h)
            };
            let h = 1e-3 * (1.0 - w.abs());
            let fd = (4.0 * c(h / 2.0) - c(h)) / 3.0;
            let got = atanh_over_derivative(w, k);
            assert!(
                (got - fd).abs() <= 1e-5 * fd.abs().max(1.0),
                "w = {w}, k = {k}: {got} vs {fd}"
            );
        }
    }
}

/// Each schedule holds every instruction once, after every instruction it reads, in runs of
/// one op (and, for the pass with tangents, of slots that all carry tangents or none), and with
/// at most three runs for every four instructions from order 3 on.
#[test]
fn schedules_are_dependency_orders_in_runs_of_one_op() {
    for n in 2..=5 {
        let (d, _) = points(n, 1, 1);
        let tape = Tape::record(&d).unwrap();
        let first = tape.first as usize;
        for (name, sched) in [("values", &tape.values), ("tangents", &tape.tangents)] {
            let mut done = vec![false; tape.slots];
            done[..first].fill(true);
            let mut count = 0;
            for (run, placed) in sched.iter() {
                for p in placed {
                    let (ins, q) = (tape.code[p.dst as usize - first], p.ins);
                    assert_eq!((ins.op, ins.a, ins.b, ins.k), (q.op, q.a, q.b, q.k));
                    assert_eq!(q.op, run.op, "n = {n}, {name}: slot {}", p.dst);
                    assert!(
                        done[q.a as usize] && done[q.b as usize],
                        "n = {n}, {name}: slot {} reads a slot not yet computed",
                        p.dst
                    );
                    assert!(
                        !done[p.dst as usize],
                        "n = {n}, {name}: slot {} twice",
                        p.dst
                    );
                    done[p.dst as usize] = true;
                }
                count += placed.len();
            }
            assert_eq!(count, tape.code.len(), "n = {n}, {name}");
            assert!(
                done.iter().all(|&d| d),
                "n = {n}, {name}: an instruction is missing"
            );
            if n >= 3 {
                assert!(
                    4 * sched.runs.len() < 3 * tape.code.len(),
                    "n = {n}, {name}: {} runs of {} instructions",
                    sched.runs.len(),
                    tape.code.len()
                );
            }
        }
        // The tangent schedule's runs are homogeneous in whether their slots carry tangents:
        // a slot is active when an operand is (or it is an active input or an `x_k`).
        let mut active = vec![false; tape.slots];
        for &(s, inp) in &tape.inputs {
            active[s as usize] = matches!(inp, Input::X1 | Input::Th(_));
        }
        for (k, ins) in tape.code.iter().enumerate() {
            active[first + k] = ins.op == Op::X
                || (ins.op != Op::Dz && (active[ins.a as usize] || active[ins.b as usize]));
        }
        for (run, placed) in tape.tangents.iter() {
            for p in placed {
                assert_eq!(
                    active[p.dst as usize], run.active,
                    "n = {n}: slot {}",
                    p.dst
                );
            }
        }
    }
}

use crate::controller::ControllerState;
use crate::controller::design::Design;
use crate::controller::design::Evaluator;
use crate::controller::{ErrorEvaluation, rebuild_fn};
use rand::{Rng, SeedableRng};

/// A point of the recursion: `t`, `x`, `y_d^(0..n)`, `thetahat`.
type Point = (f64, Vec<f64>, Vec<f64>, Vec<f64>);

/// A design of order `n` and admissible points walked up the recursion: `x_1` in the
/// funnel, `x_i = alpha_{i-1} + z_i` with small `z_i`.
pub(crate) fn points(n: usize, count: usize, seed: u64) -> (Design, Vec<Point>) {
    let d = Design::builder(n)
        .performance(0.9 / (n as f64 + 1.0), 1.0, 0.1, 2.0)
        .constraints(&[3.0, 100.0, 1e6, 1e14, 1e40][..n])
        .gains(&vec![1.0; n])
        .a(&vec![1.0; n])
        .beta(&vec![1.0; n])
        .sigma(&vec![0.5; n])
        .build()
        .unwrap()
        .with_evaluator(Evaluator::Nested);
    let walker = d.with_evaluator(Evaluator::Engine);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    // A bounded number of draws: a design with no admissible point fails instead of hanging.
    for _ in 0..100 * count {
        if out.len() == count {
            break;
        }
        let t = rng.random_range(0.0..3.0);
        let yd: Vec<f64> = (0..=n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let theta: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..2.0)).collect();
        let mu = d.performance().value(t);
        let mut x = vec![0.0; n];
        x[0] = yd[0] + rng.random_range(-0.8..0.8) * mu;
        let st = ControllerState::new(&theta, 0.0).unwrap();
        let mut ok = true;
        for i in 1..n {
            let mut probe = x.clone();
            probe[i] = 0.0;
            match walker.evaluate(t, &probe, &yd, &st) {
                Ok(o) => x[i] = o.alpha()[i - 1] + rng.random_range(-0.2..0.2),
                Err(_) => ok = false,
            }
        }
        if ok && walker.evaluate(t, &x, &yd, &st).is_ok() {
            out.push((t, x, yd, theta));
        }
    }
    assert_eq!(
        out.len(),
        count,
        "order {n}: only {} admissible points in {} draws",
        out.len(),
        100 * count
    );
    (d, out)
}

/// The dense gradient number of the `f64` error-coordinate path at order 2 does num-dual's
/// arithmetic exactly: every output, every gradient entry and every rebuilt state agree
/// bit for bit with the generic path over `DualSVec`.
#[test]
fn dense_gradient_path_is_num_duals_bit_for_bit() {
    let (d, pts) = points(2, 200, 7);
    for (t, x, yd, theta) in &pts {
        let st = ControllerState::new(theta, 0.0).unwrap();
        let z = d.evaluate(*t, x, yd, &st).unwrap().z()[1..].to_vec();
        let clock = d.clock(*t, yd).unwrap();
        let (mut a, mut b) = (ErrorEvaluation::zero(2), ErrorEvaluation::zero(2));
        d.evaluate_error_with(
            crate::controller::rebuild_values(2),
            &clock,
            x[0],
            &z,
            theta,
            0.0,
            &mut a,
        )
        .unwrap();
        d.evaluate_error_with(rebuild_fn::<f64>(2), &clock, x[0], &z, theta, 0.0, &mut b)
            .unwrap();
        let bits = |e: &ErrorEvaluation<f64>| {
            let mut v: Vec<u64> = vec![e.ev.u.to_bits(), e.ev.e.to_bits()];
            for s in [e.x(), e.ev.alpha(), e.ev.z(), e.ev.theta_dot()] {
                v.extend(s.iter().map(|q| q.to_bits()));
            }
            v.extend(e.grads[0][..6].iter().map(|q| q.to_bits()));
            v
        };
        assert_eq!(bits(&a), bits(&b), "at t = {t}, x = {x:?}");
    }
}

/// The engine gives the reference path's outputs, to rounding: the two differ by a few
/// times the rounding bound of the engine's own computation (the nested path rounds the
/// same intermediate values, in another order). In plant coordinates only where the
/// errors `z_i` are resolved in f64 (elsewhere neither result means anything: that is
/// why the loop runs in error coordinates); in error coordinates everywhere, with the
/// gradients of every virtual control.
#[test]
fn engine_matches_nested_duals() {
    for n in 2..=5 {
        let (d, pts) = points(n, if n == 5 { 10 } else { 50 }, n as u64);
        let e = d.with_evaluator(Evaluator::Engine);
        let tape = e.tape().unwrap();
        let (mut worst, mut state_points) = (0.0f64, 0);
        for (t, x, yd, theta) in &pts {
            let mut mu = [0.0; MAXN + 1];
            d.performance().derivatives(*t, &mut mu[..n + 1]);
            let mut check = |p: f64, q: f64, r: f64, what: &str| {
                let bound = 4.0 * r + 1e-300;
                worst = worst.max((p - q).abs() / bound);
                assert!(
                    (p - q).abs() <= bound,
                    "n = {n}, {what}: {p} vs {q} (bound {bound:e}) at {x:?}"
                );
            };
            let st = ControllerState::new(theta, 0.0).unwrap();
            let a = d.evaluate(*t, x, yd, &st).unwrap();
            let b = e.evaluate(*t, x, yd, &st).unwrap();
            let r = tape.rounding(Leaves::State(x), yd, &mu, theta);
            if (0..n).all(|i| r[n + i] < 1e-6 * b.z()[i].abs()) {
                state_points += 1;
                for i in 0..n - 1 {
                    check(a.alpha()[i], b.alpha()[i], r[i], "alpha");
                }
                check(a.u, b.u, r[n - 1], "u");
                for i in 0..n {
                    check(a.z()[i], b.z()[i], r[n + i], "z");
                    check(a.theta_dot()[i], b.theta_dot()[i], r[2 * n + i], "theta'");
                }
                check(a.e, b.e, r[3 * n], "e");
            }
            // Error coordinates at the same point.
            let z: Vec<f64> = b.z()[1..].to_vec();
            let mut zz = [0.0; MAXN];
            zz[1..n].copy_from_slice(&z);
            let r = tape.rounding(Leaves::Error(x[0], &zz), yd, &mu, theta);
            let clock = d.clock(*t, yd).unwrap();
            let (mut ra, mut rb) = (ErrorEvaluation::zero(n), ErrorEvaluation::zero(n));
            d.evaluate_error_in(rebuild_fn::<f64>(n), &clock, x[0], &z, theta, 0.0, &mut ra)
                .unwrap();
            e.evaluate_error_in(rebuild_fn::<f64>(n), &clock, x[0], &z, theta, 0.0, &mut rb)
                .unwrap();
            check(ra.ev.u, rb.ev.u, r[n - 1], "u (error)");
            for i in 0..n {
                check(
                    ra.ev.theta_dot()[i],
                    rb.ev.theta_dot()[i],
                    r[2 * n + i],
                    "theta' (error)",
                );
            }
            let mut k = 3 * n + 1;
            for m in 1..n {
                for c in 0..4 * m + 2 {
                    check(ra.grads[m - 1][c], rb.grads[m - 1][c], r[k], "gradient");
                    k += 1;
                }
            }
        }
        assert!(
            n >= 5 || state_points > 0,
            "n = {n}: no point resolved in plant coordinates"
        );
        eprintln!(
            "n = {n}: worst difference / bound {worst:.2e} ({state_points} of {} in plant coordinates)",
            pts.len()
        );
    }
}
