//! Board verdicts and the tune search: the actuation verdict on a relay, a saturated, a
//! chattering and a clean run; a stopped run is never settled; a resumed search is the same
//! search; the frontier of one key agrees with a fine sweep over it.

use crate::common::{example_text, load_text};
use ftafc::actuation::{Actuation, ActuationLimits};
use ftafc::sim::closed_loop::Observer;
use ftafc::sweep::{Value, apply};
use ftafc::tune::Tune;
use ftafc::tune::search::{Candidate, Problem, TuneObserver, Unobserved, frontier, journal_fault};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// The 1 kHz board of Example 1 (|u| <= 20, noise 1e-3) with `edits` written in.
fn board(edits: &[(&str, Value)]) -> ftafc::scenario::Scenario {
    let v: Vec<(String, Value)> = edits
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    load_text(&apply(&example_text("board-1khz.toml"), &v).unwrap())
}

fn verdict(
    s: &ftafc::scenario::Scenario,
) -> (ftafc::Trajectory, ftafc::actuation::ActuationVerdict) {
    let t = s.simulate().unwrap();
    let v = s.actuation(&t, &ActuationLimits::default(), None).unwrap();
    (t, v)
}

#[test]
fn the_actuation_verdict_tells_a_relay_a_saturated_a_chattering_and_a_clean_run() {
    // The paper's design on the board: the actuator clips nine commands in ten.
    let (t, v) = verdict(&board(&[("simulation.t_end", Value::Num(3.0))]));
    assert_eq!(v.verdict, Actuation::Relay, "{v:?}");
    assert!(v.clipped_fraction > 0.5);
    assert!(
        t.metrics().max_abs_u_cmd > 1e3 * t.metrics().max_abs_u,
        "{:?}",
        t.metrics()
    );
    // mu_t0 = 1: the early transient saturates 6-8 % of the samples.
    let (_, v) = verdict(&board(&[("performance.mu_t0", Value::Num(1.0))]));
    assert_eq!(v.verdict, Actuation::Saturated, "{v:?}");
    assert!(
        v.clipped_fraction > 0.05 && v.clipped_fraction < 0.5,
        "{v:?}"
    );
    // mu_t0 = 2: hardly clipped, but the noise of 1e-3 times |du/dx| makes u vary hundreds of
    // times as much as the continuous design.
    let wide = [
        ("performance.mu_t0", Value::Num(2.0)),
        ("controller.k[1]", Value::Num(1.0)),
        ("controller.k[2]", Value::Num(1.0)),
    ];
    let (t, v) = verdict(&board(&wide));
    assert_eq!(v.verdict, Actuation::Chattering, "{v:?}");
    assert!(v.clipped_fraction < 0.01, "{v:?}");
    let r = v.chattering_ratio.unwrap();
    assert!(r > 50.0, "{r}");
    let tv = t.metrics().u_total_variation.unwrap();
    assert!((tv / v.reference_variation.unwrap() - r).abs() < 1e-9 * r);
    // The same design with an exact measurement: as smooth as in continuous time.
    let mut exact = wide.to_vec();
    exact.push(("implementation.noise_std[1]", Value::Num(0.0)));
    exact.push(("implementation.noise_std[2]", Value::Num(0.0)));
    let (t, v) = verdict(&board(&exact));
    assert_eq!(v.verdict, Actuation::Ok, "{v:?}");
    let r = v.chattering_ratio.unwrap();
    assert!((0.5..1.5).contains(&r), "{r}");
    // The integral of |z1| after T0 is at most the time after T0 times the largest |z1|.
    let m = t.metrics();
    let bound = (20.0 - m.t0) * m.max_abs_z1_after_t0.unwrap();
    let iae = m.iae_after_t0.unwrap();
    assert!(iae > 0.0 && iae <= bound * (1.0 + 1e-12), "{iae} {bound}");
    // A continuous run has no verdict.
    let mut c = board(&[]);
    c.options.implementation = None;
    c.options.t_end = 1.0;
    let ct = c.simulate().unwrap();
    assert!(
        c.actuation(&ct, &ActuationLimits::default(), None)
            .is_none()
    );
}

/// Stops a run once it has passed a time.
struct StopAt(f64, AtomicBool);
impl Observer for StopAt {
    fn should_stop(&self) -> bool {
        self.1.load(Ordering::Relaxed)
    }
    fn progress(&self, t: f64, _: f64) {
        if t >= self.0 {
            self.1.store(true, Ordering::Relaxed);
        }
    }
}

#[test]
fn a_run_stopped_after_the_settling_window_is_not_settled() {
    let s = load_text(&example_text("paper-example-1.toml"));
    // T0 = 3.33 s and the window 0.5 s: a stop at 4.2 s is long enough to have been called
    // settled before (the funnel held to that point).
    let stop = StopAt(4.2, AtomicBool::new(false));
    let t = s.simulate_observed(s.options.clone(), &stop).unwrap();
    assert!(!t.completed());
    let m = t.metrics();
    assert!(t.extremes.t_last > 4.0 && m.funnel_held, "{m:?}");
    assert!(m.max_abs_z1_after_t0.unwrap() <= m.mu_t0);
    assert!(!m.settled, "{m:?}");
    // Run to the end, the same design settles.
    assert!(s.simulate().unwrap().metrics().settled);
}

const TUNE: &str = r#"base = "board-1khz.toml"
seed = 5
max_runs = 84
[vary]
"performance.mu_t0" = { min = 0.3, max = 3.0, scale = "log" }
"controller.k[1]" = { min = 0.5, max = 8.0, scale = "log" }
[[case]]
"simulation.t_end" = 6.0
[require]
completed = true
saturated_fraction = { max = 0.05 }
[minimize]
metric = "performance.mu_t0"
"#;

/// The 1 kHz board's text and a tune file over it, parsed and validated.
fn board_tune(text: &str) -> (String, Tune) {
    let base = example_text("board-1khz.toml");
    let tune = Tune::parse(text, "t.toml").unwrap();
    tune.validate(&base, "board-1khz.toml").unwrap();
    (base, tune)
}

/// Records the candidates evaluated and asks the search to stop after `limit`.
struct Count {
    seen: AtomicUsize,
    limit: usize,
    stop: AtomicBool,
    log: Mutex<Vec<Candidate>>,
}
impl TuneObserver for Count {
    fn candidate(&self, c: &Candidate) {
        self.log.lock().unwrap().push(c.clone());
        if self.seen.fetch_add(1, Ordering::SeqCst) + 1 >= self.limit {
            self.stop.store(true, Ordering::SeqCst);
        }
    }
}
impl Observer for Count {
    fn should_stop(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }
}

#[test]
fn an_interrupted_search_keeps_its_best_and_resumes_to_the_same_result() {
    let (base, tune) = board_tune(TUNE);
    let p = Problem::new(&tune, &base, "board-1khz.toml");
    let never = AtomicBool::new(false);
    let full = p.search(2, &[], &never, &Unobserved).unwrap();
    assert!(!full.interrupted);
    assert_eq!(full.runs, 84 / 6 * 6);
    let best = &full.candidates[full.best.unwrap()];
    assert!(best.feasible, "{best:?}");
    // Interrupted after 10 candidates: what was evaluated is kept, the best among it too.
    let cut = Count {
        seen: AtomicUsize::new(0),
        limit: 10,
        stop: AtomicBool::new(false),
        log: Mutex::new(Vec::new()),
    };
    let part = p.search(1, &[], &cut, &cut).unwrap();
    assert!(part.interrupted);
    let journal = cut.log.into_inner().unwrap();
    assert!(journal.len() >= 10 && part.candidates.len() == journal.len());
    assert!(part.best.is_some());
    // Every journal line passes the check `--resume` makes; an edited one does not.
    for c in &journal {
        assert_eq!(journal_fault(&tune, c, None), None, "{c:?}");
    }
    type Edit = fn(&mut Candidate);
    let edits: [(&str, Edit); 4] = [
        ("values", |c| c.values.clear()),
        ("value", |c| c.values[1] *= 1.5),
        ("cases", |c| c.cases.clear()),
        ("cost", |c| c.cost = f64::NAN),
    ];
    for (what, edit) in edits {
        let mut c = journal[3].clone();
        edit(&mut c);
        assert!(journal_fault(&tune, &c, None).is_some(), "{what}");
        // The search itself refuses it too (a library caller's journal), before any run.
        let e = p.search(1, &[c], &never, &Unobserved).unwrap_err();
        assert!(
            e.starts_with("journal candidate 1: not a candidate"),
            "{what}: {e}"
        );
    }
    // Resumed from the journal: the same candidates, the same best, nothing run twice.
    let resumed = p.search(2, &journal, &never, &Unobserved).unwrap();
    assert_eq!(resumed.replayed_runs, journal.len() * tune.case_count());
    assert_eq!(resumed.candidates, full.candidates);
    assert_eq!(resumed.best, full.best);
}

/// The candidates of a frontier over the second of two keys, as the journal records them (the
/// frontier's unit coordinate first in the point), pass the check `--resume` makes; read as an
/// ordinary search's candidates they do not.
#[test]
fn a_frontiers_journal_passes_the_resume_check() {
    let (base, tune) = board_tune(TUNE);
    let p = Problem::new(&tune, &base, "board-1khz.toml");
    let cut = Count {
        seen: AtomicUsize::new(0),
        limit: 12,
        stop: AtomicBool::new(false),
        log: Mutex::new(Vec::new()),
    };
    frontier(&p, 1, false, 2, &[], &cut, &cut).unwrap();
    let journal = cut.log.into_inner().unwrap();
    assert!(journal.len() >= 12, "{}", journal.len());
    for c in &journal {
        assert_eq!(journal_fault(&tune, c, Some(1)), None, "{c:?}");
    }
    assert!(
        journal
            .iter()
            .any(|c| journal_fault(&tune, c, None).is_some())
    );
    // An edited line is refused by the frontier before it takes the line apart (it removed
    // the frontier's value from the candidate's values, past their end).
    let mut edited = journal[2].clone();
    edited.values.clear();
    let never = AtomicBool::new(false);
    let e = frontier(&p, 1, false, 1, &[edited], &never, &Unobserved).unwrap_err();
    assert!(e.starts_with("journal candidate 1: not a candidate"), "{e}");
}

#[test]
fn the_frontier_of_one_key_agrees_with_a_fine_sweep_over_it() {
    let text = r#"base = "board-1khz.toml"
max_runs = 10
[vary]
"performance.mu_t0" = { min = 0.3, max = 3.0, scale = "log" }
[[case]]
"simulation.t_end" = 5.0
[require]
completed = true
saturated_fraction = { max = 0.05 }
[minimize]
metric = "performance.mu_t0"
"#;
    let (base, tune) = board_tune(text);
    let p = Problem::new(&tune, &base, "board-1khz.toml");
    let never = AtomicBool::new(false);
    let (_, f) = frontier(&p, 0, false, 2, &[], &never, &Unobserved).unwrap();
    let (best, beyond) = ftafc::tune::search::frontier_answer(&f, false);
    let (best, beyond) = (best.unwrap(), beyond.unwrap());
    assert!(
        beyond < best && best / beyond <= 1.05 * (1.0 + 1e-12),
        "{best} {beyond}"
    );
    // A fine sweep of 60 log-spaced values over the bounds: its smallest feasible value lies
    // in the bracket (within one step of the sweep).
    let cases = p.cases();
    let feasible = |v: f64| p.evaluate(&[v], &cases, &never).1;
    let grid: Vec<f64> = (0..60)
        .map(|k| (0.3f64.ln() + (10f64.ln()) * k as f64 / 59.0).exp())
        .collect();
    let smallest = grid.iter().copied().find(|&v| feasible(v)).unwrap();
    let step = 10f64.powf(1.0 / 59.0);
    assert!(
        smallest >= beyond / step && smallest <= best * step,
        "sweep {smallest}, frontier [{beyond}, {best}]"
    );
    // And every swept value above the frontier is feasible (the bracket is the threshold).
    assert!(
        grid.iter()
            .filter(|&&v| v >= best * step)
            .all(|&v| feasible(v))
    );
}
