//! Times sampled-data runs of a scenario file (median of `RUNS`, default 21) with the board's
//! controller evaluated by the engine's tape (`auto`, as shipped) and by nested dual numbers.
//!
//! `cargo run --release -p ftafc --example sampled_cost -- examples/sampled-1khz.toml`
//! (`EVAL=auto|nested` times one of them).

use ftafc::Evaluator;
use std::time::Instant;

fn main() {
    let runs: usize = std::env::var("RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(21);
    for f in std::env::args().skip(1) {
        let text = std::fs::read_to_string(&f).unwrap();
        let mut s = ftafc::scenario::load(&text, &f).unwrap();
        let base = s.design.clone();
        let mut first: Option<Vec<f64>> = None;
        let evs = match std::env::var("EVAL").as_deref() {
            Ok("nested") => vec![Evaluator::Nested],
            Ok("auto") => vec![Evaluator::Auto],
            _ => vec![Evaluator::Auto, Evaluator::Nested],
        };
        for ev in evs {
            s.design = base.with_evaluator(ev);
            let mut times = Vec::with_capacity(runs);
            let mut last = None;
            for _ in 0..runs {
                let t0 = Instant::now();
                let t = s.simulate_with(s.options.clone()).unwrap();
                times.push(t0.elapsed().as_secs_f64());
                last = Some(t);
            }
            times.sort_by(f64::total_cmp);
            let t = last.unwrap();
            let u: Vec<f64> = t.samples.iter().map(|s| s.u).collect();
            let dev = first.as_ref().map_or(0.0, |a| {
                a.iter()
                    .zip(&u)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max)
            });
            if first.is_none() {
                first = Some(u);
            }
            println!(
                "{f}: {ev:?}: median {:.2} ms (quartiles {:.2} - {:.2}), {} samples, {} plant steps, {} plant evaluations, completed {}, max |u - auto| {dev:.2e}",
                times[runs / 2] * 1e3,
                times[runs / 4] * 1e3,
                times[3 * runs / 4] * 1e3,
                t.sampled.map_or(0, |s| s.samples),
                t.stats.steps,
                t.stats.rhs_evaluations,
                t.completed()
            );
        }
    }
}
