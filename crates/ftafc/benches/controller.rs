//! One controller evaluation (u, every alpha_i, thetahat') for n = 2..5 with the default fuzzy
//! grid (`controller_evaluate/n=..` as the design runs it, `controller_evaluate_nested/n=..` by
//! the nested-dual reference path), one exact closed-loop Jacobian in error coordinates
//! (`closed_loop_jacobian/n=..`, both paths), the cost of recording the evaluation engine's
//! tape for a design (`engine_record/n=..`), one fuzzy factor with its derivatives as the
//! tape's op computes it (`fuzzy_factor/terms=..`, five centres), and the closed loop of the
//! bundled scenarios.
//!
//! `cargo bench -p ftafc --bench controller`

use criterion::{Criterion, criterion_group, criterion_main};
use ftafc::{ControllerState, Coordinates, Design, ErrorLoop, Evaluator};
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
    for (group, evaluator) in [
        ("controller_evaluate", Evaluator::Auto),
        ("controller_evaluate_nested", Evaluator::Nested),
        ("controller_evaluate_engine", Evaluator::Engine),
    ] {
        let mut g = c.benchmark_group(group);
        // The engine against the nested path at n = 2, where Auto chooses between them.
        let orders = if evaluator == Evaluator::Engine {
            2..=2
        } else {
            2..=5
        };
        for n in orders {
            let (d, x, yd, st) = point(n);
            let d = d.with_evaluator(evaluator);
            if n == 5 && evaluator == Evaluator::Nested {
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
}

/// A pure-feedback chain of order `n` for the Jacobian benchmark:
/// `x_i' = x_{i+1} + 0.1 x_i^2 / (1 + x_i^2)`, `x_n' = (1 + 0.1 x_1^2) u + 0.1 sin x_n`.
struct Chain(usize);

impl ftafc::Plant for Chain {
    fn order(&self) -> usize {
        self.0
    }
    fn f<D: ftafc::Scalar>(&self, _t: f64, x: &[D], u: D, dx: &mut [D]) {
        let n = self.0;
        for i in 0..n - 1 {
            dx[i] = x[i + 1] + x[i] * x[i] / (x[i] * x[i] + 1.0) * 0.1;
        }
        dx[n - 1] = (x[0] * x[0] * 0.1 + 1.0) * u + x[n - 1].sin() * 0.1;
    }
    fn disturbance(&self, _t: f64, d: &mut [f64]) {
        d.fill(0.0);
    }
    fn name(&self) -> &str {
        "chain"
    }
}

/// The reference of the benchmark point: `y_d^(j)` fixed at the point's values.
struct Fixed(Vec<f64>);

impl ftafc::Reference for Fixed {
    fn derivatives(&self, _t: f64, out: &mut [f64]) {
        let k = out.len();
        out.copy_from_slice(&self.0[..k]);
    }
}

/// The exact Jacobian of the error-coordinate closed loop (docs/method.md §5a) at the benchmark point:
/// one pass over gradient numbers seeded in all `2n` states.
fn jacobian(c: &mut Criterion) {
    for (group, evaluator) in [
        ("closed_loop_jacobian", Evaluator::Auto),
        ("closed_loop_jacobian_nested", Evaluator::Nested),
        ("closed_loop_jacobian_engine", Evaluator::Engine),
    ] {
        let mut g = c.benchmark_group(group);
        let orders = if evaluator == Evaluator::Engine {
            2..=2
        } else {
            2..=5
        };
        for n in orders {
            if n == 5 && evaluator == Evaluator::Nested {
                // Minutes per sample: the nested Jacobian of order 5 is the reason the
                // engine exists.
                continue;
            }
            let (d, x, yd, st) = point(n);
            let d = d.with_evaluator(evaluator);
            let plant = Chain(n);
            let reference = Fixed(yd);
            let lp = ErrorLoop::new(&d, &plant, &reference);
            let mut y = x.clone();
            y.extend_from_slice(st.theta());
            let w = lp.from_state(0.5, &y).unwrap();
            lp.jacobian(0.5, &w).unwrap();
            if n >= 4 && evaluator == Evaluator::Nested {
                g.sample_size(10);
            }
            g.bench_function(format!("n={n}"), |b| {
                b.iter(|| black_box(lp.jacobian(black_box(0.5), black_box(&w)).unwrap()[0]))
            });
        }
        g.finish();
    }
}

/// Recording, differentiating and compiling the recursion of a design into the engine's tape
/// (once per design and run).
fn record(c: &mut Criterion) {
    let mut g = c.benchmark_group("engine_record");
    for n in 2..=5 {
        let (d, ..) = point(n);
        let tape = ftafc::engine::Tape::record(&d).unwrap();
        eprintln!(
            "engine_record/n={n}: {} tape instructions in {} runs of one op ({} nodes recorded)",
            tape.instructions(),
            tape.runs(),
            tape.recorded()
        );
        g.bench_function(format!("n={n}"), |b| {
            b.iter(|| {
                black_box(
                    ftafc::engine::Tape::record(black_box(&d))
                        .unwrap()
                        .instructions(),
                )
            })
        });
    }
    g.finish();
}

/// One fuzzy factor `r_k` and its first `terms - 1` derivatives at once (the tape's fused op,
/// `FuzzyBasis::factor_series`), on the default grid of five centres, between two centres.
fn fuzzy_factor(c: &mut Criterion) {
    let basis = ftafc::fuzzy::FuzzyBasis::uniform(&[3.2], 5);
    let mut g = c.benchmark_group("fuzzy_factor");
    for terms in [1, 3, 6] {
        g.bench_function(format!("terms={terms}"), |b| {
            let mut out = [0.0; 6];
            b.iter(|| {
                basis.factor_series(0, black_box(0.37), &mut out[..terms]);
                black_box(out[terms - 1])
            })
        });
    }
    g.finish();
}

/// The bundled scenario files, integration only (no conditioning, files or figures), at their
/// own tolerances: `closed_loop/<file>` in error coordinates, `closed_loop/<file> (state)` in
/// plant coordinates.
fn closed_loop(c: &mut Criterion) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples");
    let mut g = c.benchmark_group("closed_loop");
    g.sample_size(10);
    for (file, state_too) in [
        ("paper-example-1.toml", true),
        ("paper-example-2.toml", true),
        ("third-order.toml", false),
        (
            "../crates/ftafc/tests/data/third-order-large-error.toml",
            false,
        ),
        ("../crates/ftafc/tests/data/fourth-order-mu1.toml", false),
    ] {
        let text = std::fs::read_to_string(dir.join(file)).unwrap();
        let file = file.rsplit('/').next().unwrap();
        let s = ftafc::scenario::load(&text, file).unwrap();
        let mut forms = vec![(Coordinates::Error, file.to_string())];
        if state_too {
            forms.push((Coordinates::State, format!("{file} (state)")));
        }
        for (coords, name) in forms {
            let mut o = s.options.clone();
            o.coordinates = coords;
            let t = s.simulate_with(o.clone()).unwrap();
            eprintln!(
                "{name}: steps {}, newton iterations per step {:.2}, jacobians per step {:.2}",
                t.stats.steps,
                t.stats.newton_iterations as f64 / t.stats.steps as f64,
                t.stats.jacobian_evaluations as f64 / t.stats.steps as f64
            );
            g.bench_function(name, |b| {
                b.iter(|| black_box(s.simulate_with(o.clone()).unwrap().samples.len()))
            });
        }
    }
    g.finish();
}

/// Sampled-data runs (docs/method.md §5b), 20 s each: `sampled/sampled-1khz.toml` as bundled (1 kHz,
/// saturation, noise), the same without noise and saturation, and Example 1's plant and
/// reference with the same 1 kHz design in continuous time for comparison.
fn sampled(c: &mut Criterion) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples");
    let text = std::fs::read_to_string(dir.join("sampled-1khz.toml")).unwrap();
    let s = ftafc::scenario::load(&text, "sampled-1khz.toml").unwrap();
    let mut g = c.benchmark_group("sampled");
    g.sample_size(20);
    let bundled = s.options.clone();
    let mut plain = bundled.clone();
    plain.implementation = Some(ftafc::Implementation::new(1e-3));
    let mut continuous = bundled.clone();
    continuous.implementation = None;
    for (name, o) in [
        ("sampled-1khz.toml", bundled),
        ("sampled-1khz.toml (no noise, no saturation)", plain),
        ("sampled-1khz.toml (continuous)", continuous),
    ] {
        let t = s.simulate_with(o.clone()).unwrap();
        assert!(t.completed());
        g.bench_function(name, |b| {
            b.iter(|| black_box(s.simulate_with(o.clone()).unwrap().samples.len()))
        });
    }
    g.finish();
}

/// The per-run overhead of a sweep beyond the simulation: writing two values into the base
/// file's text and loading it with every check (`sweep/overhead (apply + load)`).
fn sweep_overhead(c: &mut Criterion) {
    use ftafc::sweep::{Value, apply};
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples");
    let base = std::fs::read_to_string(dir.join("paper-example-1.toml")).unwrap();
    let point = vec![
        ("performance.mu_t0".to_string(), Value::Num(0.1)),
        ("controller.k[1]".to_string(), Value::Num(5.0)),
    ];
    let mut g = c.benchmark_group("sweep");
    g.bench_function("overhead (apply + load)", |b| {
        b.iter(|| {
            let t = apply(&base, &point).unwrap();
            black_box(
                ftafc::scenario::load(&t, "base.toml")
                    .unwrap()
                    .design
                    .order(),
            )
        })
    });
    g.finish();
}

criterion_group!(
    benches,
    evaluation,
    jacobian,
    record,
    fuzzy_factor,
    closed_loop,
    sampled,
    sweep_overhead
);
criterion_main!(benches);
