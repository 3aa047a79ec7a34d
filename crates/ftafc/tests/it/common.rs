//! Helpers every test module shares: the repository's example files and scenarios.

use ftafc::Design;
use ftafc::Trajectory;
use ftafc::scenario::{self, Scenario};
use std::path::{Path, PathBuf};

/// A path relative to this crate's folder (`tests/data/...`, `../../examples/...`).
pub fn crate_path(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// The text of `examples/<name>`.
pub fn example_text(name: &str) -> String {
    std::fs::read_to_string(crate_path("../../examples").join(name)).unwrap()
}

/// `examples/<name>`, loaded.
pub fn example(name: &str) -> Scenario {
    scenario::load(&example_text(name), name).unwrap_or_else(|e| panic!("{e}"))
}

/// A scenario file given relative to this crate's folder, loaded.
pub fn load(rel: &str) -> Scenario {
    let text = std::fs::read_to_string(crate_path(rel)).unwrap();
    scenario::load(&text, rel).unwrap_or_else(|e| panic!("{e}"))
}

/// A scenario text, loaded.
pub fn load_text(text: &str) -> Scenario {
    scenario::load(text, "t.toml").unwrap_or_else(|e| panic!("{e}"))
}

/// The scenario's closed loop with its own settings.
pub fn run(s: &Scenario) -> Trajectory {
    s.simulate().unwrap()
}

/// The design of the paper's Example 1 (docs/method.md §9).
pub fn example1() -> Design {
    ftafc::plant::PaperExample1::paper_design()
}

/// How a completed run tracked, beyond what completing already guarantees: every evaluation
/// checks `|z1| < mu`, `|x_i| < k_ci` and `|alpha_i| < k_c(i+1)` and a failing point stops the
/// run, so "the funnel held" and positive margins hold by construction. These do not.
#[derive(Debug)]
pub struct Tracking {
    /// The largest `|z1|` at or after `T0` over `mu_t0`: the funnel only needs it below 1.
    pub worst_after_t0: f64,
    /// The last output time at which `|z1|` exceeds a tenth of `mu_t0` (0 if never).
    pub settling_time: f64,
    /// `T0`.
    pub t0: f64,
}

/// [`Tracking`] of a run of `s`.
pub fn tracking(s: &Scenario, t: &Trajectory) -> Tracking {
    let p = s.design.performance();
    let (t0, tenth) = (p.t0(), 0.1 * p.mu_t0);
    let z1 = |r: &ftafc::Sample| (r.x[0] - r.yd).abs();
    let worst = t
        .samples
        .iter()
        .filter(|r| r.t >= t0)
        .map(z1)
        .fold(f64::NAN, f64::max);
    let settling_time = t
        .samples
        .iter()
        .filter(|r| z1(r) > tenth)
        .map(|r| r.t)
        .fold(0.0, f64::max);
    Tracking {
        worst_after_t0: worst / p.mu_t0,
        settling_time,
        t0,
    }
}

/// A run of `s` that completed and tracks well inside its funnel: `|z1|` stays below a tenth
/// of `mu_t0` from before `T0` on (the paper's claim is only that it stays below `mu_t0`).
pub fn assert_tracks(name: &str, s: &Scenario, t: &Trajectory) -> Tracking {
    assert!(t.completed(), "{name}: {:?}", t.stop);
    let tr = tracking(s, t);
    assert!(
        tr.worst_after_t0 < 0.1 && tr.settling_time < tr.t0,
        "{name}: {tr:?}"
    );
    tr
}
