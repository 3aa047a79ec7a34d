//! Feasibility check and gain design (paper Section IV, docs/method.md §8): choose `K_1..K_{n-1}` to
//! maximise `sum K_j` subject to `k_ci > sup_Omega |alpha_{i-1}(K)|`, `i = 2..n`.
//!
//! The paper's `Omega` does not bound every argument of `alpha_{i-1}`; here it is explicit
//! ([`Omega`]): a box on the transformed error `e` (so `z1 = mu Psi(e)`), on `z_2..z_{n-1}`,
//! on `thetahat_j` (`[0, theta_max]`), `y_d^(j)` in `[-A_j, A_j]`, and `t` in `[0, T0]` for the
//! `mu^(j)` (constant after `T0`). A point of `Omega` fixes the states recursively:
//! `x_1 = y_d + mu Psi(e)`, `x_j = alpha_{j-1} + z_j`.
//!
//! The semi-infinite program is solved by an exchange method: COBYLA (feasible means
//! `c(K) >= 0`) over `K` against a growing set of worst-case points, each found by a shifted
//! Halton sample of `Omega` plus a local pattern search; it stops when a dense verification
//! sample (a different shift) finds no violation.

use crate::analysis::sampling::{PRIMES, halton};
use crate::controller::design::Design;
use crate::controller::{ControllerState, pack_signals};
use crate::law::performance::psi;
use crate::model::plant::Plant;
use crate::model::reference::Reference;
use crate::sim::closed_loop::Simulation;
use crate::sim::closed_loop::SimulationOptions;
use std::f64::consts::PI;

/// The set `Omega` over which `sup |alpha_{i-1}|` is taken.
#[derive(Clone, Debug, PartialEq)]
pub struct Omega {
    /// `|e| <= e_max` (`|z1| <= mu (2/pi) atan(e_max)`).
    pub e_max: f64,
    /// `|z_j| <= z_max` for `j = 2..n-1`.
    pub z_max: f64,
    /// `0 <= thetahat_j <= theta_max`.
    pub theta_max: f64,
    /// `|y_d^(j)| <= yd_bounds[j]`, `j = 0..n-1`.
    pub yd_bounds: Vec<f64>,
    /// `t` in `[0, t_max]` for `mu^(j)(t)` (`T0`; after it the `mu^(j)` are constant).
    pub t_max: f64,
}

/// Settings of the search.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    /// `[lo, hi]` per gain `K_1..K_{n-1}`.
    pub k_bounds: Vec<[f64; 2]>,
    /// Points of the quasi-random sample of `Omega` per constraint and round.
    pub samples: usize,
    /// Points of the final verification sample.
    pub verify_samples: usize,
    /// Seed of the sample shifts.
    pub seed: u64,
    /// Relative safety margin: feasible means `sup |alpha| <= (1 - margin) k_c`.
    pub margin: f64,
}

/// One constraint `k_ci > sup |alpha_{i-1}|` at the gains found.
#[derive(Clone, Debug, PartialEq)]
pub struct ConstraintReport {
    /// `i` (the constraint on `alpha_{i-1}`).
    pub index: usize,
    /// `k_ci`.
    pub bound: f64,
    /// `sup_Omega |alpha_{i-1}|` found (verification sample plus local search).
    pub sup: f64,
    /// `k_ci - sup`.
    pub margin: f64,
    /// Where: the signals of `alpha_{i-1}` in the layout of [`Design::virtual_control`].
    pub worst_signals: Vec<f64>,
    /// The same point as `(e, z_2.., thetahat.., y_d^(0..), t)`.
    pub worst_point: Vec<f64>,
}

/// Result of a feasibility search.
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    /// Gains `K_1..K_{n-1}` found (`K_n` unchanged).
    pub gains: Vec<f64>,
    /// Per constraint.
    pub constraints: Vec<ConstraintReport>,
    /// Whether the verification sample found no violation.
    pub verified: bool,
    /// Evaluations of a virtual control.
    pub evaluations: usize,
    /// Exchange rounds.
    pub rounds: usize,
    /// `|alpha_{i-1}(0)|` at the initial point, when it was required.
    pub initial_alpha: Option<Vec<f64>>,
    /// The constraints fail already at the lower gain bounds: no gains in the box are feasible
    /// for this `Omega` (the terms of `alpha` that do not contain `K` are too large).
    pub infeasible: bool,
}

struct SplitMix(u64);
impl SplitMix {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A shifted (Cranley-Patterson) Halton sample of the unit cube of dimension `dim`.
fn sample(dim: usize, count: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = SplitMix(seed);
    let shift: Vec<f64> = (0..dim).map(|_| rng.next()).collect();
    (1..=count)
        .map(|k| {
            (0..dim)
                .map(|d| (halton(k, PRIMES[d % PRIMES.len()]) + shift[d]).fract())
                .collect()
        })
        .collect()
}

/// One constraint of the outer problem, feasible where it is `>= 0`.
type Constraint<'a> = Box<dyn Fn(&[f64], &mut ()) -> f64 + 'a>;

/// The feasibility problem of one design.
pub struct Problem<'a> {
    design: &'a Design,
    omega: &'a Omega,
    evaluations: std::cell::Cell<usize>,
    initial: Option<(Vec<f64>, Vec<f64>, ControllerState)>,
}

impl<'a> Problem<'a> {
    /// The problem for `design` over `omega`.
    pub fn new(design: &'a Design, omega: &'a Omega) -> Self {
        Problem {
            design,
            omega,
            evaluations: std::cell::Cell::new(0),
            initial: None,
        }
    }

    /// Also require the docs/method.md §7 initial-point rule `|alpha_{i-1}(0)| < k_ci` at `x(0)`,
    /// `y_d^(0..n)(0)` and the initial adaptive state, which may lie outside `Omega`.
    pub fn with_initial_point(mut self, x0: &[f64], yd0: &[f64], state0: ControllerState) -> Self {
        self.initial = Some((x0.to_vec(), yd0.to_vec(), state0));
        self
    }

    /// `|alpha_{i-1}(0)|` at the initial point for design `d` (`+inf` where it faults).
    fn initial_alpha(&self, d: &Design) -> Option<Vec<f64>> {
        let (x0, yd0, st) = self.initial.as_ref()?;
        let n = d.order();
        Some(match d.evaluate(0.0, x0, yd0, st) {
            Ok(o) => o.alpha().iter().map(|a| a.abs()).collect(),
            Err(_) => vec![f64::INFINITY; n - 1],
        })
    }

    /// Dimension of `Omega` for the constraint on `alpha_m`: `e`, `z_2..z_m`, `thetahat_1..m`,
    /// `y_d^(0..m)`, `t`.
    pub fn dim(m: usize) -> usize {
        3 * m + 2
    }

    /// Maps a point of the unit cube to `(point, signals)` of `alpha_m`, or `None` where a
    /// lower virtual control cannot be evaluated.
    fn point(&self, d: &Design, m: usize, u: &[f64]) -> Option<(Vec<f64>, Vec<f64>)> {
        let o = self.omega;
        let lerp = |v: f64, lo: f64, hi: f64| lo + (hi - lo) * v;
        let e = lerp(u[0], -o.e_max, o.e_max);
        let zs: Vec<f64> = (0..m.saturating_sub(1))
            .map(|j| lerp(u[1 + j], -o.z_max, o.z_max))
            .collect();
        let th: Vec<f64> = (0..m).map(|j| lerp(u[m + j], 0.0, o.theta_max)).collect();
        let yd: Vec<f64> = (0..=m)
            .map(|j| lerp(u[2 * m + j], -o.yd_bounds[j], o.yd_bounds[j]))
            .collect();
        let t = lerp(u[3 * m + 1], 0.0, o.t_max);
        let mut mu = vec![0.0; m + 1];
        d.performance().derivatives(t, &mut mu);
        let mut x = vec![0.0; m];
        x[0] = yd[0] + mu[0] * psi(e);
        let signals = |k: usize, x: &[f64]| pack_signals(k, x, &yd, &mu, &th);
        for j in 2..=m {
            self.evaluations.set(self.evaluations.get() + 1);
            x[j - 1] = d.virtual_control(j - 1, &signals(j - 1, &x)).ok()? + zs[j - 2];
            if !(x[j - 1].abs() < d.k_c()[j - 1]) {
                return None;
            }
        }
        let mut p = vec![e];
        p.extend(&zs);
        p.extend(&th);
        p.extend(&yd);
        p.push(t);
        Some((p, signals(m, &x)))
    }

    /// `|alpha_m|` at a unit-cube point for design `d`; `+inf` where it cannot be evaluated
    /// (a lower constraint already fails there).
    fn abs_alpha(&self, d: &Design, m: usize, u: &[f64]) -> f64 {
        match self.point(d, m, u) {
            Some((_, v)) => {
                self.evaluations.set(self.evaluations.get() + 1);
                d.virtual_control(m, &v).map_or(f64::INFINITY, f64::abs)
            }
            None => f64::INFINITY,
        }
    }

    /// `sup |alpha_m|` over a sample plus a local pattern search from its best point; returns
    /// the value and the unit-cube point.
    pub fn sup(&self, d: &Design, m: usize, count: usize, seed: u64) -> (f64, Vec<f64>) {
        let dim = Self::dim(m);
        let pts = sample(dim, count, seed);
        let mut best = (f64::NEG_INFINITY, vec![0.5; dim]);
        // Corners of the (e, yd) box matter most: include the all-extreme points.
        for p in pts.iter().cloned().chain(corners(dim)) {
            let v = self.abs_alpha(d, m, &p);
            if v > best.0 {
                best = (v, p);
                if v.is_infinite() {
                    return best;
                }
            }
        }
        // Pattern search in the unit cube.
        let mut step = 0.125;
        while step > 1e-5 {
            let mut improved = false;
            for k in 0..dim {
                for s in [step, -step] {
                    let mut q = best.1.clone();
                    q[k] = (q[k] + s).clamp(0.0, 1.0);
                    let v = self.abs_alpha(d, m, &q);
                    if v > best.0 {
                        best = (v, q);
                        improved = true;
                        if v.is_infinite() {
                            return best;
                        }
                    }
                }
            }
            if !improved {
                step *= 0.5;
            }
        }
        best
    }

    fn with_gains(&self, k: &[f64]) -> Option<Design> {
        let mut g = self.design.k().to_vec();
        g[..k.len()].copy_from_slice(k);
        self.design.with_gains(&g).ok()
    }

    /// Solves the program by the exchange method.
    pub fn solve(&self, s: &Settings) -> Report {
        let n = self.design.order();
        let nk = n - 1;
        let kc = self.design.k_c();
        let bounds: Vec<(f64, f64)> = s.k_bounds.iter().map(|b| (b[0], b[1])).collect();
        let mut work: Vec<(usize, Vec<f64>)> = Vec::new();
        let mut k: Vec<f64> = (0..nk).map(|j| s.k_bounds[j][0]).collect();
        let mut rounds = 0;
        let mut verified = false;
        let mut infeasible = false;
        if let Some(d) = self.with_gains(&k) {
            infeasible = (1..n).any(|m| self.sup(&d, m, s.samples, s.seed).0 >= kc[m])
                || self
                    .initial_alpha(&d)
                    .is_some_and(|a| a.iter().enumerate().any(|(j, v)| *v >= kc[j + 1]));
        }
        for round in 0..if infeasible { 0 } else { 40 } {
            rounds = round + 1;
            // Worst points at the current gains.
            let Some(d) = self.with_gains(&k) else { break };
            let mut violated = false;
            for m in 1..n {
                let (v, u) = self.sup(
                    &d,
                    m,
                    s.samples,
                    s.seed.wrapping_add(round as u64 * 7919 + m as u64),
                );
                if v > (1.0 - 0.5 * s.margin) * kc[m] {
                    violated = true;
                }
                work.push((m, u));
            }
            // Outer problem: maximise sum K against the working set.
            let cons: Vec<_> = work
                .iter()
                .map(|(m, u)| {
                    let (m, u) = (*m, u.clone());
                    move |kk: &[f64], _: &mut ()| -> f64 {
                        match self.with_gains(kk) {
                            Some(d) => {
                                let a = self.abs_alpha(&d, m, &u);
                                if a.is_finite() {
                                    (1.0 - s.margin) * kc[m] - a
                                } else {
                                    -kc[m]
                                }
                            }
                            None => -kc[m],
                        }
                    }
                })
                .collect();
            let mut cons: Vec<Constraint<'_>> = cons
                .into_iter()
                .map(|c| Box::new(c) as Constraint<'_>)
                .collect();
            if self.initial.is_some() {
                for j in 0..nk {
                    cons.push(Box::new(move |kk: &[f64], _: &mut ()| -> f64 {
                        match self.with_gains(kk).and_then(|d| self.initial_alpha(&d)) {
                            Some(a) if a[j].is_finite() => (1.0 - s.margin) * kc[j + 1] - a[j],
                            _ => -kc[j + 1],
                        }
                    }));
                }
            }
            let obj = |kk: &[f64], _: &mut ()| -> f64 { -kk.iter().sum::<f64>() };
            let start: Vec<f64> = k
                .iter()
                .zip(&bounds)
                .map(|(v, b)| v.clamp(b.0, b.1))
                .collect();
            let rhobeg = bounds.iter().map(|b| 0.1 * (b.1 - b.0)).collect();
            let stop = cobyla::StopTols {
                xtol_abs: vec![1e-6; nk],
                ..cobyla::StopTols::default()
            };
            let res = cobyla::minimize(
                obj,
                &start,
                &bounds,
                &cons,
                (),
                2000,
                cobyla::RhoBeg::Set(rhobeg),
                Some(stop),
            );
            let cand = match res {
                Ok((_, x, _)) | Err((_, x, _)) => x,
            };
            // Keep the candidate only if it satisfies the working set. COBYLA can end a little
            // outside it (its linear models meet a cliff where a lower virtual control leaves
            // its constraint and alpha is undefined): then the gains go as far towards the
            // candidate as the working set allows (bisection on the segment from the current
            // gains, which satisfy it), instead of not moving at all.
            let tol = -1e-9 * kc.iter().fold(0.0f64, |a, b| a.max(*b));
            let fits = |kk: &[f64]| cons.iter().all(|c| c(kk, &mut ()) >= tol);
            // A partial step is no optimum of the working set: the next round goes on from it.
            let mut partial = false;
            if fits(&cand) {
                k = cand;
            } else if fits(&k)
                && let Some(kk) = toward(&k, &cand, 40, &fits)
            {
                k = kk;
                partial = true;
            }
            if !violated && !partial && round > 0 {
                // Verify with a dense sample under another shift.
                let Some(d) = self.with_gains(&k) else { break };
                let ok = (1..n).all(|m| {
                    self.sup(&d, m, s.verify_samples, s.seed ^ 0xA5A5_5A5A_1234_5678)
                        .0
                        < kc[m]
                }) && self
                    .initial_alpha(&d)
                    .is_none_or(|a| a.iter().enumerate().all(|(j, v)| *v < kc[j + 1]));
                if ok {
                    verified = true;
                    break;
                }
            }
        }
        let d = self.with_gains(&k).unwrap_or_else(|| self.design.clone());
        let constraints = (1..n)
            .map(|m| {
                let (sup, u) = self.sup(&d, m, s.verify_samples, s.seed ^ 0xA5A5_5A5A_1234_5678);
                let (p, v) = self.point(&d, m, &u).unwrap_or_default();
                ConstraintReport {
                    index: m + 1,
                    bound: kc[m],
                    sup,
                    margin: kc[m] - sup,
                    worst_signals: v,
                    worst_point: p,
                }
            })
            .collect();
        let initial_alpha = self.initial_alpha(&d);
        Report {
            gains: k,
            constraints,
            initial_alpha,
            verified,
            evaluations: self.evaluations.get(),
            rounds,
            infeasible,
        }
    }
}

/// The point farthest along the segment from `from` (which `fits`) towards `to` that `fits`,
/// by `halvings` bisections of the segment; `None` where no step off `from` was found to fit.
/// What the feasibility searches do with an optimiser's answer that does not fit: go as far
/// towards it as the constraints allow.
fn toward(
    from: &[f64],
    to: &[f64],
    halvings: usize,
    fits: &dyn Fn(&[f64]) -> bool,
) -> Option<Vec<f64>> {
    let along =
        |t: f64| -> Vec<f64> { from.iter().zip(to).map(|(a, b)| a + t * (b - a)).collect() };
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..halvings {
        let mid = 0.5 * (lo + hi);
        if fits(&along(mid)) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    (lo > 0.0).then(|| along(lo))
}

/// The vertices of the unit cube in the `e` and `y_d` directions (others at the centre), at
/// most 64 of them.
fn corners(dim: usize) -> impl Iterator<Item = Vec<f64>> {
    let k = dim.min(6);
    (0..(1usize << k)).map(move |mask| {
        (0..dim)
            .map(|d| if d < k { (mask >> d & 1) as f64 } else { 0.5 })
            .collect()
    })
}

/// Default `Omega` for a design and reference bounds `A_0..A_{n-1}`: `e_max = 0.05` (`|z1|`
/// within 3.2 % of the funnel), `z_max = 0.1`, `theta_max = max(1, 2 max thetahat(0))`, `t`
/// over `[0, T0]`. The gain `K_1` enters `alpha_1` as `K_1 e / varphi ~ K_1 e mu`, while the
/// other terms grow like `e / mu`: at `t = T0` they alone exceed `k_c2` for the paper's
/// examples once `e_max >= 0.1`, whatever `K_1`; a larger box is then reported infeasible.
pub fn default_omega(design: &Design, yd_bounds: Vec<f64>, theta0: &[f64]) -> Omega {
    Omega {
        e_max: 0.05,
        z_max: 0.1,
        theta_max: theta0.iter().fold(1.0f64, |a, t| a.max(2.0 * t)),
        yd_bounds,
        t_max: design.performance().t0(),
    }
}

/// `e_max` as the fraction of the funnel it covers, `|z1| <= frac mu`.
pub fn funnel_fraction(e_max: f64) -> f64 {
    2.0 / PI * e_max.atan()
}

/// Settings of the simulate mode.
#[derive(Clone, Debug)]
pub struct SimulateSettings {
    /// `[lo, hi]` per gain `K_1..K_{n-1}`.
    pub k_bounds: Vec<[f64; 2]>,
    /// Perturbation of each initial state, as a fraction of `k_ci` (uniform in `±spread k_ci`,
    /// kept inside the funnel and constraints).
    pub initial_state_spread: f64,
    /// Runs per candidate (the first is the nominal initial state).
    pub runs: usize,
    /// Seed of the perturbations.
    pub seed: u64,
    /// Largest number of candidates (closed-loop run sets) COBYLA may try.
    pub max_candidates: usize,
    /// Relative safety margin: feasible means every simulated `max |x_i|` and
    /// `max |alpha_{i-1}|` stays at or below `(1 - margin) k_ci`.
    pub margin: f64,
    /// Simulation settings of each run.
    pub options: SimulationOptions,
}

/// Result of the simulate mode.
#[derive(Clone, Debug)]
pub struct SimulateReport {
    /// Gains found.
    pub gains: Vec<f64>,
    /// Worst `k_ci - max_t |x_i|` over the runs, per state.
    pub state_margins: Vec<f64>,
    /// Worst `k_ci - max_t |alpha_{i-1}|` over the runs, `i = 2..n`.
    pub alpha_margins: Vec<f64>,
    /// Closed-loop runs made.
    pub runs: usize,
    /// Whether every run of the final gains completed.
    pub all_completed: bool,
}

/// The practitioner's version: maximise `sum K_j` subject to the simulated margins over a set
/// of perturbed initial states; each candidate is a set of full closed-loop runs.
pub fn simulate<P: Plant, R: Reference>(
    design: &Design,
    plant: &P,
    reference: &R,
    x0: &[f64],
    state0: &ControllerState,
    s: &SimulateSettings,
) -> SimulateReport {
    let n = design.order();
    let nk = n - 1;
    let mut rng = SplitMix(s.seed);
    let mut starts = vec![x0.to_vec()];
    let mut yd = vec![0.0; n + 1];
    reference.derivatives(0.0, &mut yd);
    let mu0 = design.performance().value(0.0);
    while starts.len() < s.runs.max(1) {
        let x: Vec<f64> = (0..n)
            .map(|i| {
                let k = design.k_c()[i];
                (x0[i] + s.initial_state_spread * k * (2.0 * rng.next() - 1.0))
                    .clamp(-0.99 * k, 0.99 * k)
            })
            .collect();
        if (x[0] - yd[0]).abs() < 0.95 * mu0 {
            starts.push(x);
        }
    }
    let runs = std::cell::Cell::new(0usize);
    let margins = |kk: &[f64]| -> Option<(Vec<f64>, Vec<f64>, bool)> {
        let mut g = design.k().to_vec();
        g[..nk].copy_from_slice(kk);
        let d = design.with_gains(&g).ok()?;
        let mut sm = vec![f64::INFINITY; n];
        let mut am = vec![f64::INFINITY; nk];
        let mut all = true;
        for x in &starts {
            runs.set(runs.get() + 1);
            let Ok(t) = Simulation::new(&d, plant, reference, x, *state0, s.options.clone()).run()
            else {
                return None;
            };
            all &= t.completed();
            let m = t.metrics();
            for i in 0..n {
                sm[i] = sm[i].min(if t.completed() {
                    m.constraint_margin[i]
                } else {
                    -1.0
                });
            }
            for i in 0..nk {
                am[i] = am[i].min(if t.completed() {
                    m.virtual_control_margin[i]
                } else {
                    -1.0
                });
            }
        }
        Some((sm, am, all))
    };
    let cache = std::cell::RefCell::new(Vec::<(Vec<f64>, Vec<f64>)>::new());
    let eval = |kk: &[f64]| -> Vec<f64> {
        if let Some((_, v)) = cache.borrow().iter().find(|(k, _)| k.as_slice() == kk) {
            return v.clone();
        }
        // Each margin less the required share of its bound.
        let kc = design.k_c();
        let v = match margins(kk) {
            Some((sm, am, _)) => sm
                .iter()
                .enumerate()
                .map(|(i, m)| m - s.margin * kc[i])
                .chain(am.iter().enumerate().map(|(i, m)| m - s.margin * kc[i + 1]))
                .collect(),
            None => vec![-1.0; n + nk],
        };
        cache.borrow_mut().push((kk.to_vec(), v.clone()));
        v
    };
    let cons: Vec<_> = (0..n + nk)
        .map(|j| move |kk: &[f64], _: &mut ()| eval(kk)[j])
        .collect();
    let bounds: Vec<(f64, f64)> = s.k_bounds.iter().map(|b| (b[0], b[1])).collect();
    let start: Vec<f64> = (0..nk)
        .map(|j| design.k()[j].clamp(bounds[j].0, bounds[j].1))
        .collect();
    let rhobeg = bounds.iter().map(|b| 0.1 * (b.1 - b.0)).collect();
    let stop = cobyla::StopTols {
        xtol_abs: vec![1e-3; nk],
        ..cobyla::StopTols::default()
    };
    let obj = |kk: &[f64], _: &mut ()| -> f64 { -kk.iter().sum::<f64>() };
    let res = cobyla::minimize(
        obj,
        &start,
        &bounds,
        &cons,
        (),
        s.max_candidates,
        cobyla::RhoBeg::Set(rhobeg),
        Some(stop),
    );
    let mut best = match res {
        Ok((_, x, _)) | Err((_, x, _)) => x,
    };
    // COBYLA may end infeasible (its linear models meet the cliff where a run stops): fall back
    // to the best feasible candidate it tried, then go from there towards its answer as far as
    // the runs hold (12 halvings of the segment).
    let fits = |kk: &[f64]| eval(kk).iter().all(|&c| c > 0.0);
    if !fits(&best) {
        let feasible = cache
            .borrow()
            .iter()
            .filter(|(_, v)| v.iter().all(|&x| x > 0.0))
            .max_by(|a, b| a.0.iter().sum::<f64>().total_cmp(&b.0.iter().sum::<f64>()))
            .map(|(k, _)| k.clone());
        if let Some(k) = feasible {
            best = toward(&k, &best, 12, &fits).unwrap_or(k);
        }
    }
    let (sm, am, all) = margins(&best).unwrap_or((vec![-1.0; n], vec![-1.0; nk], false));
    SimulateReport {
        gains: best,
        state_margins: sm,
        alpha_margins: am,
        runs: runs.get(),
        all_completed: all,
    }
}
