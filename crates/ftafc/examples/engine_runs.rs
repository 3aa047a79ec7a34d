//! Runs scenario files with the nested-dual and the engine evaluators and prints the wall time,
//! the solver statistics and how far the two trajectories are apart.
//!
//! `cargo run --release -p ftafc --example engine_runs -- examples/third-order.toml`
//! (`EVAL=engine|nested|auto` runs one evaluator). The cost of one right-hand side and one
//! Jacobian is the benchmark's (`cargo bench -p ftafc --bench controller -- closed_loop_jacobian`).

use ftafc::Evaluator;
use std::time::Instant;

fn main() {
    let files: Vec<String> = std::env::args().skip(1).collect();
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        let mut s = ftafc::scenario::load(&text, &f).unwrap();
        let base = s.design.clone();
        let mut runs = Vec::new();
        let evs = match std::env::var("EVAL").as_deref() {
            Ok("engine") => vec![Evaluator::Engine],
            Ok("nested") => vec![Evaluator::Nested],
            Ok("auto") => vec![Evaluator::Auto],
            _ => vec![Evaluator::Nested, Evaluator::Engine],
        };
        for ev in evs {
            s.design = base.with_evaluator(ev);
            let t0 = Instant::now();
            let r = s.simulate();
            let dt = t0.elapsed();
            match r {
                Ok(t) => {
                    println!(
                        "{f} {ev:?}: {:?}, steps {}, jac {}, stop {:?}",
                        dt, t.stats.steps, t.stats.jacobian_evaluations, t.stop
                    );
                    runs.push(t);
                }
                Err(e) => println!("{f} {ev:?}: error {e}"),
            }
        }
        if runs.len() == 2 {
            let (a, b) = (&runs[0], &runs[1]);
            let mut worst_x = 0.0f64;
            let mut worst_u = 0.0f64;
            let (mut umin, mut umax) = (f64::MAX, f64::MIN);
            for s in &a.samples {
                umin = umin.min(s.u);
                umax = umax.max(s.u);
            }
            for (p, q) in a.samples.iter().zip(&b.samples) {
                for i in 0..p.x.len() {
                    worst_x = worst_x.max((p.x[i] - q.x[i]).abs() / p.x[i].abs().max(1e-3));
                }
                worst_u = worst_u.max((p.u - q.u).abs() / (umax - umin));
            }
            println!(
                "  rows {} vs {}; worst x rel {:.2e}, worst u / range {:.2e}",
                a.samples.len(),
                b.samples.len(),
                worst_x,
                worst_u
            );
        }
    }
}
