//! The sampled-data loop of docs/method.md §5b: convergence to the continuous loop, saturation, noise,
//! delay, and the largest sample period.

use ftafc::implementation::{Trial, largest_sample_time};
use ftafc::scenario::{self, Scenario};
use ftafc::{Delay, Implementation, Trajectory};

const MILD: &str = include_str!("../../../../examples/sampled-1khz.toml");
const EXAMPLE_1: &str = include_str!("../../../../examples/paper-example-1.toml");

/// The mild design without its `[implementation]` table, over `t_end`.
fn mild(t_end: f64) -> Scenario {
    let start = MILD.find("[implementation]").unwrap();
    let end = MILD.find("[simulation]").unwrap();
    let text = format!("{}{}", &MILD[..start], &MILD[end..]).replacen(
        "t_end = 20.0",
        &format!("t_end = {t_end}"),
        1,
    );
    scenario::load(&text, "mild.toml").unwrap()
}

fn sampled(s: &Scenario, imp: Implementation) -> Trajectory {
    let mut o = s.options.clone();
    o.implementation = Some(imp);
    s.simulate_with(o).unwrap()
}

/// A sampled run with one output row per sample.
fn row_per_sample(s: &Scenario, imp: Implementation) -> Trajectory {
    let mut o = s.options.clone();
    o.output_step = imp.sample_time;
    o.implementation = Some(imp);
    s.simulate_with(o).unwrap()
}

/// Largest difference of the states over the common output rows.
fn max_state_diff(a: &Trajectory, b: &Trajectory) -> f64 {
    assert_eq!(a.samples.len(), b.samples.len());
    a.samples
        .iter()
        .zip(&b.samples)
        .map(|(p, q)| {
            assert!((p.t - q.t).abs() < 1e-12);
            (0..a.n).fold(0.0f64, |m, i| m.max((p.x[i] - q.x[i]).abs()))
        })
        .fold(0.0, f64::max)
}

#[test]
fn converges_to_the_continuous_loop_at_first_order() {
    let s = mild(2.0);
    let mut o = s.options.clone();
    o.rtol = 1e-11;
    o.atol = 1e-13;
    o.output_step = 0.01;
    let cont = s.simulate_with(o.clone()).unwrap();
    assert!(cont.completed());
    let errs: Vec<f64> = [4e-4, 2e-4, 1e-4]
        .iter()
        .map(|&ts| {
            let mut oo = o.clone();
            oo.implementation = Some(Implementation::new(ts));
            let r = s.simulate_with(oo).unwrap();
            assert!(r.completed(), "Ts = {ts}: {:?}", r.stop);
            max_state_diff(&cont, &r)
        })
        .collect();
    let p1 = (errs[0] / errs[1]).log2();
    let p2 = (errs[1] / errs[2]).log2();
    assert!(errs[2] < 1e-2, "{errs:?}");
    for p in [p1, p2] {
        assert!(
            (0.85..1.15).contains(&p),
            "order {p1}, {p2}: errors {errs:?}"
        );
    }
}

#[test]
fn saturation_is_never_exceeded_and_wide_limits_change_nothing() {
    let s = mild(5.0);
    let free = sampled(&s, Implementation::new(1e-3));
    let peak = free.extremes.max_abs_u;
    let (lo, hi) = (-0.5 * peak, 0.4 * peak);
    let mut imp = Implementation::new(1e-3);
    imp.u_min = Some(lo);
    imp.u_max = Some(hi);
    let r = sampled(&s, imp.clone());
    assert!(r.samples.iter().all(|p| (lo..=hi).contains(&p.u)));
    let st = r.sampled.unwrap();
    assert!(st.saturated > 0 && st.saturated_fraction() > 0.0);
    // Somewhere the command is outside and the applied value sits on the limit.
    assert!(
        r.samples
            .iter()
            .any(|p| (p.u_cmd > hi && p.u == hi) || (p.u_cmd < lo && p.u == lo))
    );
    assert!(r.extremes.max_abs_u <= -lo);

    let mut wide = Implementation::new(1e-3);
    wide.u_min = Some(-2.0 * peak);
    wide.u_max = Some(2.0 * peak);
    let w = sampled(&s, wide);
    assert_eq!(w.samples, free.samples);
    assert_eq!(w.sampled.unwrap().saturated, 0);
}

#[test]
fn noise_is_seeded_and_zero_noise_is_no_noise() {
    let s = mild(3.0);
    let with = |std: f64, seed: u64| {
        let mut imp = Implementation::new(1e-3);
        imp.noise_std = Some(vec![std, std]);
        imp.noise_seed = seed;
        sampled(&s, imp)
    };
    let a = with(1e-3, 5);
    let b = with(1e-3, 5);
    let c = with(1e-3, 6);
    assert_eq!(a.samples, b.samples);
    assert_ne!(a.samples, c.samples);
    // The measured state differs from the true one by noise of about the given size.
    let dev: Vec<f64> = a.samples.iter().map(|p| p.xm[0] - p.x[0]).collect();
    let rms = (dev.iter().map(|d| d * d).sum::<f64>() / dev.len() as f64).sqrt();
    assert!((5e-4..2e-3).contains(&rms), "rms {rms}");
    let zero = with(0.0, 5);
    let none = sampled(&s, Implementation::new(1e-3));
    assert_eq!(zero.samples, none.samples);
}

#[test]
fn quantization_rounds_the_measurement() {
    let s = mild(1.0);
    let mut imp = Implementation::new(1e-3);
    imp.quantization = Some(vec![0.01, 0.0]);
    let r = sampled(&s, imp);
    for p in &r.samples {
        let q = p.xm[0] / 0.01;
        assert!((q - q.round()).abs() < 1e-9, "{}", p.xm[0]);
        // Rows fall on sample times here (0.005 s = 5 samples): the measurement is of this x.
        assert!((p.xm[0] - p.x[0]).abs() <= 0.005 * (1.0 + 1e-12));
        assert_eq!(p.xm[1], p.x[1], "a resolution of 0 measures exactly");
    }
}

/// A reading that rounds to zero is 0, never -0 (which the rows would print as `-0`).
#[test]
fn a_quantized_zero_is_not_negative() {
    let mut imp = Implementation::new(1e-3);
    imp.quantization = Some(vec![0.0, 0.5]);
    let r = row_per_sample(&mild(6.0), imp);
    let zeros: Vec<f64> = r
        .samples
        .iter()
        .filter(|p| p.xm[1] == 0.0)
        .map(|p| p.x[1])
        .collect();
    // Readings of both signs round to zero here.
    assert!(zeros.iter().any(|&x| x < 0.0) && zeros.iter().any(|&x| x > 0.0));
    for p in &r.samples {
        assert!(!(p.xm[1] == 0.0 && p.xm[1].is_sign_negative()), "{p:?}");
    }
}

#[test]
fn delay_shifts_u_by_exactly_one_sample() {
    let mut imp = Implementation::new(1e-3);
    imp.delay = Delay::OneSample;
    imp.u_min = Some(-1.0);
    imp.u_max = Some(1.0);
    let r = row_per_sample(&mild(1.0), imp.clone());
    assert!(r.completed());
    assert_eq!(r.samples.len(), 1001);
    assert_eq!(
        r.samples[0].u, 0.0,
        "nothing is applied before the first value arrives"
    );
    for k in 1..r.samples.len() {
        assert_eq!(
            r.samples[k].u,
            imp.saturate(r.samples[k - 1].u_cmd),
            "row {k}"
        );
    }
    assert!(r.samples.iter().any(|p| p.u_cmd.abs() > 1.0));
}

#[test]
fn slew_limit_bounds_the_change_per_sample() {
    let ts = 1e-3;
    let mut imp = Implementation::new(ts);
    imp.u_rate = Some(50.0);
    let r = row_per_sample(&mild(1.0), imp);
    let mut prev = 0.0;
    for p in &r.samples {
        assert!(
            (p.u - prev).abs() <= 50.0 * ts * (1.0 + 1e-12),
            "{} {prev}",
            p.u
        );
        prev = p.u;
    }
    assert!(r.sampled.unwrap().rate_limited > 0);
}

/// Runs `s` at `ts` with its other implementation settings and says whether it held.
fn holds(s: &Scenario, ts: f64) -> bool {
    let mut imp = s
        .options
        .implementation
        .clone()
        .unwrap_or_else(|| Implementation::new(ts));
    imp.sample_time = ts;
    sampled(s, imp).held()
}

fn search(s: &Scenario) -> Option<f64> {
    largest_sample_time(1e-7, 0.1, 1.05, |ts| Trial {
        sample_time: ts,
        holds: holds(s, ts),
        run: (),
    })
    .largest
}

#[test]
fn largest_sample_time_of_a_mild_design_is_above_one_millisecond() {
    let s = scenario::load(MILD, "sampled-1khz.toml").unwrap();
    let ts = search(&s).expect("a period holds");
    assert!(ts >= 1e-3, "{ts}");
    assert!(holds(&s, ts));
    assert!(!holds(&s, 2.0 * ts));
}

#[test]
fn largest_sample_time_of_the_papers_example_1_is_far_below_one_millisecond() {
    // The paper's design fails at every period above 1e-7 s over its 20 s (it loses the x2
    // constraint within the first sample at 1 kHz); over its first second the search finds
    // the period, far below 1 ms.
    let text = EXAMPLE_1.replacen("t_end = 20.0", "t_end = 1.0", 1);
    let s = scenario::load(&text, "ex1.toml").unwrap();
    let ts = search(&s).expect("a period holds over 1 s");
    assert!(ts < 1e-4, "{ts}");
    assert!(holds(&s, ts));
    assert!(!holds(&s, 2.0 * ts));
    let first = sampled(&s, Implementation::new(1e-3));
    assert!(!first.completed());
    assert!(first.stop.as_ref().unwrap().t() < 1e-3, "{:?}", first.stop);
}

/// `implementable` on several cores runs ahead of the search (the periods it would need next if
/// the pending runs failed) and drops what it no longer needs: the periods run, their order and
/// both answers are those of one run at a time, on a design that holds (bisection, then the
/// search for actuation ok) and on one that holds nowhere (every decade down to the bound).
#[test]
fn implementable_on_several_cores_answers_as_one_run_at_a_time() {
    use ftafc::actuation::ActuationLimits;
    use ftafc::scenario::implementable::search_on;
    use std::sync::atomic::AtomicBool;
    let mild = MILD.replacen("t_end = 20.0", "t_end = 4.0", 1);
    let ex1 = EXAMPLE_1.replacen("t_end = 20.0", "t_end = 0.5", 1);
    for (text, lo) in [(mild.as_str(), 1e-5), (ex1.as_str(), 1e-4)] {
        let s = scenario::load(text, "t.toml").unwrap();
        let limits = ActuationLimits::default();
        let stop = AtomicBool::new(false);
        let doc = |jobs: usize| {
            let mut told = Vec::new();
            let mut d = search_on(jobs, &s, "t.toml", lo, 0.1, &limits, &stop, &mut |ts, t| {
                told.push((ts, t.what.clone()))
            });
            d.as_object_mut().unwrap().remove("wall_time_s");
            (d, told)
        };
        let (one, told_one) = doc(1);
        let runs = one["runs"].as_array().unwrap().len();
        assert!(runs >= 4, "{one}");
        assert_eq!(told_one.len(), runs);
        for jobs in [2, 3] {
            let (many, told) = doc(jobs);
            assert_eq!(many, one, "{jobs} jobs");
            assert_eq!(told, told_one, "{jobs} jobs");
        }
    }
}

/// `check`'s `first_period` line runs the first period as `run` does: Example 1 at 1 kHz
/// without actuator limits leaves the constraints within it (u_0 = -3158 drives x2 to -8 in
/// 0.35 ms), which the line says with the run's own stop; with |u| <= 20 the first period
/// holds; with a one-sample delay u = 0 over the first period and u_0 acts over the second.
#[test]
fn the_first_period_line_is_the_runs_first_period() {
    let line = |extra: &str| {
        let text = format!("{EXAMPLE_1}\n[implementation]\nsample_time = 1e-3\n{extra}");
        let lines = scenario::check(&text, "e.toml").unwrap();
        let l = lines
            .into_iter()
            .find(|l| l.rule == "first_period")
            .expect("a first_period line");
        let run = scenario::load(&text, "e.toml").unwrap().simulate().unwrap();
        (l, run)
    };
    let (l, run) = line("");
    assert_eq!(l.status, scenario::Status::Warn, "{l:?}");
    let stop = run.stop.expect("the run stops");
    assert!(stop.t() < 1e-3, "{stop}");
    assert!(l.message.contains(&stop.to_string()), "{l:?}\n{stop}");
    assert!(l.message.contains("u_0 = -3.1581e3"), "{l:?}");
    let (l, _) = line("u_min = -20.0\nu_max = 20.0\n");
    assert_eq!(l.status, scenario::Status::Pass, "{l:?}");
    assert!(
        l.message.contains("(the actuator holds -2.0000e1)"),
        "{l:?}"
    );
    // Delayed: the same command acts over [Ts, 2 Ts] and the plant leaves the constraints there.
    let (l, run) = line("delay = \"one-sample\"\n");
    assert_eq!(l.status, scenario::Status::Warn, "{l:?}");
    assert!(
        l.message
            .contains("applied one period late, over [Ts, 2 Ts]"),
        "{l:?}"
    );
    let t = run.stop.expect("the delayed run stops").t();
    assert!((1e-3..2e-3).contains(&t), "{t}");
}
