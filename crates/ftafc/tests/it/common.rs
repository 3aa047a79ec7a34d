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
    ftafc::scenario::paper::example_1().design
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

/// Whether an exact derivative `ad` agrees with a finite difference `fd` entry by entry:
/// `|ad - fd| <= rel |fd| + abs * row`, where `row` is the size of the derivatives it sits among
/// (the largest entry of its Jacobian row or gradient). A tolerance scaled by the largest entry
/// of the whole matrix would leave entries of size 1 unchecked next to one of 3e7.
pub fn derivative_agrees(ad: f64, fd: f64, row: f64, rel: f64, abs: f64) -> bool {
    (ad - fd).abs() <= rel * fd.abs() + abs * row
}

/// The largest `|entry|` of row `r` of the row-major `m x m` matrix `jac`.
pub fn row_size(jac: &[f64], m: usize, r: usize) -> f64 {
    jac[r * m..(r + 1) * m]
        .iter()
        .fold(0.0, |a, v| a.max(v.abs()))
}

/// Finite differences of a vector function `g(h)` (the function at the point moved by `h`) at
/// the point, entry by entry as accurate as differences get: central differences at `h`, `h/2`
/// and `h/4` extrapolated twice (Richardson, truncation `O(h^6)`), for `h = h_max, h_max/10,
/// ..., h_max/10^6`, and for each entry the estimate with the smallest error bound, taken as its
/// gap to the estimate at the next smaller step plus the rounding of its own differences
/// (`16 eps max|g| / h`). Large steps lose to curvature, small ones to rounding: near the funnel
/// a plain central difference at a step above its rounding is off by 1e-3 relative, and at tiny
/// steps quantised differences can agree with each other exactly while both are wrong. Steps at
/// which `g` fails (the moved point leaves the admissible set) are skipped; `None` if no pair
/// of steps is left.
pub fn richardson(h_max: f64, g: impl Fn(f64) -> Option<Vec<f64>>) -> Option<Vec<f64>> {
    // The extrapolated estimate at h0 and the rounding bound of each entry.
    let extrapolated = |h0: f64| -> Option<(Vec<f64>, Vec<f64>)> {
        let mut size: Vec<f64> = Vec::new();
        let mut cd = |h: f64| -> Option<Vec<f64>> {
            let (p, m) = (g(h)?, g(-h)?);
            size.resize(p.len(), 0.0);
            for (r, s) in size.iter_mut().enumerate() {
                *s = s.max(p[r].abs()).max(m[r].abs());
            }
            Some(p.iter().zip(&m).map(|(a, b)| (a - b) / (2.0 * h)).collect())
        };
        let (d1, d2, d3) = (cd(h0)?, cd(h0 / 2.0)?, cd(h0 / 4.0)?);
        let value = (0..d1.len())
            .map(|r| {
                let r1 = (4.0 * d2[r] - d1[r]) / 3.0;
                let r2 = (4.0 * d3[r] - d2[r]) / 3.0;
                (16.0 * r2 - r1) / 15.0
            })
            .collect();
        let rounding = size.iter().map(|s| 16.0 * f64::EPSILON * s / h0).collect();
        Some((value, rounding))
    };
    let estimates: Vec<_> = (0..7)
        .map(|k| extrapolated(h_max * 10f64.powi(-k)))
        .collect();
    let mut best: Option<Vec<(f64, f64)>> = None;
    for pair in estimates.windows(2) {
        let (Some((a, rounding)), Some((b, _))) = (&pair[0], &pair[1]) else {
            continue;
        };
        let best = best.get_or_insert_with(|| vec![(f64::INFINITY, f64::NAN); a.len()]);
        for (r, slot) in best.iter_mut().enumerate() {
            let bound = (a[r] - b[r]).abs() + rounding[r];
            if bound < slot.0 {
                *slot = (bound, a[r]);
            }
        }
    }
    best.map(|b| b.into_iter().map(|(_, v)| v).collect())
}
