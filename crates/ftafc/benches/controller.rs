//! One controller evaluation (u, every alpha_i, thetahat') for n = 2..5 with the default fuzzy
//! grid, and the closed loop of the paper's Example 1 end to end.
//!
//! `cargo bench -p ftafc --bench controller`

use criterion::{Criterion, criterion_group, criterion_main};
use ftafc::plant::PaperExample1;
use ftafc::reference::Sinusoid;
use ftafc::{ControllerState, Design, Simulation, SimulationOptions};
use std::hint::black_box;

/// A design and an admissible point for order `n` (errors small, inside every constraint).
pub fn point(n: usize) -> (Design, Vec<f64>, Vec<f64>, ControllerState) {
    let kc = [3.0, 100.0, 1e6, 1e14, 1e40];
    let d = Design::builder(n)
        .performance(0.9 / (n as f64 + 1.0), 1.0, 0.1, 1.0)
        .constraints(&kc[..n])
        .gains(&vec![1.0; n])
        .a(&vec![1.0; n])
        .beta(&vec![1.0; n])
        .sigma(&vec![1.0; n])
        .build()
        .unwrap();
    let yd: Vec<f64> = (0..=n)
        .map(|j| [0.5, 0.3, -0.2, 0.1, -0.05, 0.02][j])
        .collect();
    let st = ControllerState::new(&vec![0.2; n], 0.0).unwrap();
    // Walk up the recursion, putting x_i on alpha_{i-1} plus a small error.
    let mut x = vec![0.0; n];
    x[0] = yd[0] + 0.1;
    for i in 1..n {
        let mut probe = x.clone();
        probe[i] = 0.0;
        let o = d
            .evaluate(0.5, &probe, &yd, &st)
            .unwrap_or_else(|f| panic!("n={n}: {f}"));
        x[i] = o.alpha()[i - 1] + 1e-4;
    }
    d.evaluate(0.5, &x, &yd, &st).unwrap();
    (d, x, yd, st)
}

fn evaluation(c: &mut Criterion) {
    let mut g = c.benchmark_group("controller_evaluate");
    for n in 2..=5 {
        let (d, x, yd, st) = point(n);
        if n == 5 {
            g.sample_size(10);
        }
        g.bench_function(format!("n={n}"), |b| {
            b.iter(|| {
                black_box(
                    d.evaluate(black_box(0.5), black_box(&x), &yd, &st)
                        .unwrap()
                        .u,
                )
            })
        });
    }
    g.finish();
}

fn example1(c: &mut Criterion) {
    let d = ftafc::plant::PaperExample1::paper_design();
    let r = Sinusoid::cos(2.0, 1.0);
    let mut g = c.benchmark_group("closed_loop");
    g.sample_size(10);
    g.bench_function("paper-example-1 integration (20 s)", |b| {
        b.iter(|| {
            let st = ControllerState::new(&[0.2, 0.2], 0.0).unwrap();
            let t = Simulation::new(
                &d,
                &PaperExample1,
                &r,
                &[2.5, 0.1],
                st,
                SimulationOptions::default(),
            )
            .run()
            .unwrap();
            black_box(t.samples.len())
        })
    });
    g.finish();
}

criterion_group!(benches, evaluation, example1);
criterion_main!(benches);
