//! The exact gradients of `alpha_{i-1}` used by the recursion agree with Richardson-extrapolated
//! central differences at random admissible points, for n = 2, 3 and 4 (order 5: through the
//! closed-loop Jacobian in `error_coordinates`).

use crate::common::{derivative_agrees, richardson};
use ftafc::Design;

/// Per-entry tolerance: relative to the difference, plus a floor relative to the largest
/// partial of the gradient.
const REL: f64 = 1e-6;
const ABS: f64 = 1e-9;
use ftafc::controller::signal_count;
use rand::{Rng, SeedableRng, rngs::StdRng};

fn design(n: usize) -> Design {
    let kc = [2.0, 40.0, 800.0, 20000.0, 1e6];
    Design::builder(n)
        .performance(0.9 / (n as f64 + 1.0), 1.0, 0.1, 1.0)
        .constraints(&kc[..n])
        .gains(&[1.5, 0.8, 0.5, 0.3, 0.2][..n])
        .a(&[1.0, 1.3, 0.9, 1.1, 1.0][..n])
        .beta(&[2.0, 1.0, 3.0, 1.0, 1.0][..n])
        .sigma(&[0.5, 1.0, 0.7, 1.0, 1.0][..n])
        .build()
        .unwrap()
}

/// A random point of the signals of `alpha_m`: `z1` well inside the funnel, moderate states.
fn random_point(rng: &mut StdRng, d: &Design, m: usize) -> Vec<f64> {
    let mut v = vec![0.0; signal_count(m)];
    let mu0 = rng.random_range(0.3..1.1);
    let yd0 = rng.random_range(-0.5..0.5);
    v[0] = yd0 + mu0 * rng.random_range(-0.7..0.7);
    for j in 2..=m {
        v[j - 1] = d.k_c()[j - 1] * rng.random_range(-0.05..0.05);
    }
    v[m] = yd0;
    for j in 1..=m {
        v[m + j] = rng.random_range(-1.0..1.0);
    }
    v[2 * m + 1] = mu0;
    for j in 1..=m {
        v[2 * m + 1 + j] = rng.random_range(-1.0..1.0);
    }
    for j in 1..=m {
        v[3 * m + 1 + j] = rng.random_range(0.0..2.0);
    }
    v
}

fn partial(d: &Design, m: usize, v: &[f64], k: usize) -> Option<f64> {
    let f = |h: f64| {
        let mut p = v.to_vec();
        p[k] += h;
        Some(vec![d.virtual_control(m, &p).ok()?])
    };
    Some(richardson(1e-2 * v[k].abs().max(0.05), f)?[0])
}

fn check_order(n: usize, points: usize) {
    let d = design(n);
    let m = n - 1;
    let mut rng = StdRng::seed_from_u64(7 + n as u64);
    let mut accepted = 0;
    let mut worst: f64 = 0.0;
    for _ in 0..points * 4 {
        if accepted == points {
            break;
        }
        let v = random_point(&mut rng, &d, m);
        let Ok((alpha, grad)) = d.virtual_control_gradient(m, &v) else {
            continue;
        };
        let plain = d.virtual_control(m, &v).unwrap();
        assert!((alpha - plain).abs() <= 1e-12 * plain.abs().max(1.0));
        let scale = grad.iter().fold(0.0f64, |a, g| a.max(g.abs())).max(1e-12);
        let mut ok = true;
        let mut fds = Vec::new();
        for k in 0..grad.len() {
            match partial(&d, m, &v, k) {
                Some(fd) => fds.push(fd),
                None => {
                    ok = false;
                    break;
                }
            }
        }
        if !ok {
            continue;
        }
        for (k, (&g, &fd)) in grad.iter().zip(&fds).enumerate() {
            // In units of the per-entry tolerance.
            worst = worst.max((g - fd).abs() / (REL * fd.abs() + ABS * scale));
            assert!(
                derivative_agrees(g, fd, scale, REL, ABS),
                "n={n} variable {k}: AD {g:e} vs FD {fd:e} at {v:?}"
            );
        }
        accepted += 1;
    }
    assert_eq!(accepted, points, "n={n}: too few admissible points");
    eprintln!("n={n}: {accepted} points, worst deviation {worst:.2} of the tolerance");
}

#[test]
fn gradients_n2() {
    check_order(2, 300);
}

#[test]
fn gradients_n3() {
    check_order(3, 200);
}

#[test]
fn gradients_n4() {
    check_order(4, 200);
}
