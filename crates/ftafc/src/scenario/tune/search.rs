//! The search of a [`Tune`]: candidates evaluated on every case, scored so that a failing
//! candidate still gives the optimiser a slope, and CMA-ES (the `cmaes` crate) with restarts
//! of growing population (IPOP) in the unit cube of the varied keys.
//!
//! **Coordinates.** Each varied key is searched in a unit coordinate `u` in `[0, 1]` (of its
//! logarithm where `scale = "log"`); CMA-ES moves freely in `R^d` and a point `y` is folded
//! into the cube by reflection at the faces (`u = y mod 2`, mirrored above 1), so every
//! candidate is inside the bounds and the landscape has no flat penalty region.
//!
//! **Cost.** A candidate is feasible when every case meets every requirement. Its cost is then
//! the objective (worst case or mean, as the file says), squashed by the monotone
//! `sign(v) ln(1 + |v|)` so that any objective ranks below any infeasible candidate. An
//! infeasible candidate costs [`INFEASIBLE`] plus its mean shortfall over the cases: 100 times
//! the share of the horizon it did not reach (a run refused by the scenario's rules reaches
//! none of it), then the violated requirements, each as `ln(1 + excess / |bound|)` (at most 99
//! in all). A candidate that got further, or missed its requirements by less, costs less.
//!
//! **Determinism.** The optimiser's random numbers come from the seed alone; each candidate is
//! evaluated on its own, so the result is the same whatever the number of threads, and the
//! record is sorted by generation and point. A resumed search replays the same optimiser on
//! the recorded costs of its journal, which gives the same candidates again.

use super::{Bound, OverCases, Param, Scale, Tune};
use crate::analysis::actuation::ActuationLimits;
use crate::scenario::metrics::RunMetrics;
use crate::scenario::sweep::{Value, apply};
use crate::sim::closed_loop::Observer;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Cost of an infeasible candidate before its shortfall: above every feasible cost.
pub const INFEASIBLE: f64 = 1e6;
/// Threads that wait for a [`CandidateRunner`]'s results (candidates in flight at once).
pub const RUNNER_THREADS: usize = 64;
/// Initial step of CMA-ES in the unit cube.
pub const SIGMA0: f64 = 0.3;
/// A run of CMA-ES ends (and the next starts) when its steps are below this in the cube.
pub const TOL_X: f64 = 1e-4;

/// One case's run of a candidate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CaseRun {
    /// Index of the case (explicit cases first, then the drawn ones; holdout cases after).
    pub case: usize,
    /// The metrics as `runs.csv` fields (empty where the run was refused).
    pub fields: Vec<String>,
    /// Why the scenario's rules refused the values (no run).
    pub refused: Option<String>,
    /// Every requirement met.
    pub feasible: bool,
    /// The objective's value on this case (`None` where a term has none).
    pub objective: Option<f64>,
    /// How far from feasible (0 when feasible).
    pub shortfall: f64,
    /// The requirements this run did not meet, each as `metric = value (wanted)`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub unmet: Vec<String>,
}

/// One candidate: a point of the search and its runs on every case.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Its number in the record (by generation, then point).
    pub id: usize,
    /// The generation of the search that proposed it (over all restarts).
    pub generation: usize,
    /// The restart it belongs to (0: the first run of CMA-ES).
    pub restart: usize,
    /// The optimiser's point (before folding into the cube).
    pub point: Vec<f64>,
    /// The values of the varied keys, in the order of `[vary]`.
    pub values: Vec<f64>,
    /// The runs, one per case.
    pub cases: Vec<CaseRun>,
    /// Every case feasible.
    pub feasible: bool,
    /// The objective over the cases (`None` when infeasible).
    pub objective: Option<f64>,
    /// What the optimiser was told.
    pub cost: f64,
}

/// One generation of the search.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Generation {
    /// Its number.
    pub generation: usize,
    /// The restart it belongs to.
    pub restart: usize,
    /// Population size.
    pub population: usize,
    /// Scenario runs so far (candidates times cases).
    pub runs: usize,
    /// Feasible candidates so far.
    pub feasible: usize,
    /// The best cost so far.
    pub best_cost: f64,
    /// The best feasible objective so far.
    pub best_objective: Option<f64>,
}

/// The outcome of [`Problem::search`].
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    /// Every candidate, by generation and point.
    pub candidates: Vec<Candidate>,
    /// Index in `candidates` of the best (the feasible one of least objective, else the one
    /// of least cost).
    pub best: Option<usize>,
    /// Per generation.
    pub history: Vec<Generation>,
    /// Scenario runs spent (replayed ones included).
    pub runs: usize,
    /// Runs taken from the journal instead of simulated.
    pub replayed_runs: usize,
    /// Stopped from outside before the budget was spent.
    pub interrupted: bool,
    /// Why the search ended.
    pub end: String,
}

/// What watches a search.
pub trait TuneObserver: Sync {
    /// A candidate was evaluated (not called for one replayed from the journal).
    fn candidate(&self, _c: &Candidate) {}
    /// A generation ended.
    fn generation(&self, _g: &Generation) {}
}

/// Watches nothing.
pub struct Unobserved;
impl TuneObserver for Unobserved {}

/// A candidate's runs on every case of the search, as [`Problem::evaluate`] scores them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evaluated {
    /// The runs, one per case.
    pub runs: Vec<CaseRun>,
    /// Every case feasible.
    pub feasible: bool,
    /// The objective over the cases.
    pub objective: Option<f64>,
    /// What the optimiser is told.
    pub cost: f64,
}

/// Runs the search's candidates elsewhere (the Python package's executors): for the values of
/// the varied keys, what [`Problem::evaluate`] gives on [`Problem::cases`] of a problem without
/// fixed values. An error ends the search.
pub trait CandidateRunner: Sync {
    /// The candidate `values` on every case.
    fn run(&self, values: &[f64]) -> Result<Evaluated, String>;
}

/// A tune file with its base scenario's text: what a candidate's runs are built from.
pub struct Problem<'a> {
    /// The tune file.
    pub tune: &'a Tune,
    /// The base scenario's text.
    pub base_text: &'a str,
    /// Its name in messages.
    pub base_file: &'a str,
    /// Thresholds of the actuation verdict.
    pub limits: ActuationLimits,
    /// Values fixed for every candidate beyond the base (a frontier's key).
    pub fixed: Vec<(String, Value)>,
    /// End the search after the first generation with a feasible candidate (the frontier's
    /// question is whether one exists).
    pub until_feasible: bool,
    /// Where the search's candidates run (none: here, on the search's threads). Used only
    /// without `fixed` values (the frontier's searches run here).
    pub runner: Option<&'a dyn CandidateRunner>,
}

impl<'a> Problem<'a> {
    /// The search of `tune` over its base scenario (`base_text`, named `base_file` in
    /// messages), with the default thresholds of the actuation verdict.
    pub fn new(tune: &'a Tune, base_text: &'a str, base_file: &'a str) -> Problem<'a> {
        Problem {
            tune,
            base_text,
            base_file,
            limits: ActuationLimits::default(),
            fixed: Vec::new(),
            until_feasible: false,
            runner: None,
        }
    }
}

/// Why `c`, read from a journal, cannot be a candidate of `tune`'s search, if it cannot
/// (`frontier`: the index in `[vary]` of the key `--frontier` brackets). A journal is this
/// program's own record: a candidate whose shape does not fit the tune, or whose values do not
/// follow from its point, was edited, and replaying it would hand the optimiser and the
/// verification values the search never ran (a candidate with no values made the verification
/// index past its end).
pub fn journal_fault(tune: &Tune, c: &Candidate, frontier: Option<usize>) -> Option<String> {
    let d = tune.vary.len();
    if c.point.len() != d || c.values.len() != d {
        return Some(format!(
            "{} point coordinates and {} values, for {d} varied keys",
            c.point.len(),
            c.values.len()
        ));
    }
    if c.point.iter().chain(&c.values).any(|v| !v.is_finite())
        || !c.cost.is_finite()
        || c.objective.is_some_and(|o| !o.is_finite())
    {
        return Some("a number that is not finite".into());
    }
    // The values as the search forms them from its point; a frontier's candidate has its
    // key's unit coordinate first in the point and its value inserted, as `frontier` does.
    let expected = match frontier {
        None => point_values(&tune.vary, &c.point),
        Some(i) => {
            let others = tune.vary.iter().enumerate().filter(|&(k, _)| k != i);
            let mut v = point_values(others.map(|(_, p)| p), &c.point[1..]);
            v.insert(i, tune.vary[i].value(c.point[0]));
            v
        }
    };
    if expected
        .iter()
        .zip(&c.values)
        .any(|(e, v)| e.to_bits() != v.to_bits())
    {
        return Some("its values are not those of its point".into());
    }
    let cases = tune.case_count();
    if c.cases.len() != cases || c.cases.iter().enumerate().any(|(j, r)| r.case != j) {
        return Some(format!("{} case runs, for {cases} cases", c.cases.len()));
    }
    if c.feasible != c.cases.iter().all(|r| r.feasible) {
        return Some("'feasible' does not follow from its case runs".into());
    }
    None
}

/// The first candidate of `journal` that [`journal_fault`] refuses, as the search's error.
fn refuse_edited(
    tune: &Tune,
    journal: &[Candidate],
    frontier: Option<usize>,
) -> Result<(), String> {
    match journal
        .iter()
        .enumerate()
        .find_map(|(j, c)| journal_fault(tune, c, frontier).map(|why| (j, why)))
    {
        Some((j, why)) => Err(format!(
            "journal candidate {}: not a candidate of this tune ({why})",
            j + 1
        )),
        None => Ok(()),
    }
}

/// The values of the keys `vary` at the optimiser's point `y`, folded into the cube.
fn point_values<'a>(vary: impl IntoIterator<Item = &'a Param>, y: &[f64]) -> Vec<f64> {
    vary.into_iter()
        .zip(y)
        .map(|(p, &v)| p.value(fold(v)))
        .collect()
}

/// Folds a point of `R` into `[0, 1]` by reflection at 0 and 1.
pub fn fold(y: f64) -> f64 {
    let r = y.rem_euclid(2.0);
    if r <= 1.0 { r } else { 2.0 - r }
}

/// `sign(v) ln(1 + |v|)`: monotone, so it keeps the objective's order.
fn squash(v: f64) -> f64 {
    v.signum() * v.abs().ln_1p()
}

fn excess(by: f64, bound: f64) -> f64 {
    (by / bound.abs().max(1e-12)).ln_1p()
}

impl Problem<'_> {
    /// The values of the varied keys at the optimiser's point `y`.
    pub fn values_at(&self, y: &[f64]) -> Vec<f64> {
        point_values(&self.tune.vary, y)
    }

    /// The scenario text of a candidate on one case.
    pub fn text(&self, values: &[f64], case: &[(String, Value)]) -> Result<String, String> {
        let mut all: Vec<(String, Value)> = self.fixed.clone();
        all.extend(
            self.tune
                .vary
                .iter()
                .zip(values)
                .map(|(p, &v)| (p.key.clone(), Value::Num(v))),
        );
        all.extend(case.iter().cloned());
        apply(self.base_text, &all)
    }

    /// Runs a candidate (`values` of the varied keys) on one case.
    pub fn run_case(
        &self,
        values: &[f64],
        index: usize,
        case: &[(String, Value)],
        stop: &dyn Observer,
        references: &mut Vec<(String, Option<f64>)>,
    ) -> CaseRun {
        let refused = |why: String| CaseRun {
            case: index,
            fields: Vec::new(),
            refused: Some(why),
            feasible: false,
            objective: None,
            shortfall: 100.0 + 99.0,
            unmet: Vec::new(),
        };
        let text = match self.text(values, case) {
            Ok(t) => t,
            Err(m) => return refused(m),
        };
        let scn = match crate::scenario::load(&text, self.base_file) {
            Ok(s) => s,
            Err(e) => return refused(format!("{}: {}", e.key, e.message)),
        };
        let traj = match scn.simulation(scn.options.clone()).observed(stop).run() {
            Ok(t) => t,
            Err(e) => return refused(e.to_string()),
        };
        // The continuous reference of the actuation verdict, once per distinct design and
        // initial point (cases that differ only in the board share it).
        let verdict = traj.sampled.and_then(|_| {
            let key = without_implementation(&text);
            let r = match references.iter().find(|(k, _)| *k == key) {
                Some((_, r)) => *r,
                None => {
                    let r = scn.continuous_variation(Some(stop));
                    references.push((key, r));
                    r
                }
            };
            crate::analysis::actuation::assess(&traj, r, &self.limits)
        });
        let m = RunMetrics::of(&traj, verdict.as_ref());
        let (mut shortfall, mut violations) = (0.0, 0.0);
        if !m.completed {
            shortfall += 100.0 * (1.0 - (m.t_reached / m.t_end).clamp(0.0, 1.0));
        }
        let mut unmet = Vec::new();
        for r in &self.tune.require {
            let got = m.get(&r.metric);
            let before = violations;
            violations += match (&r.bound, got.as_ref()) {
                (Bound::Flag(b), Some(v)) if v.number() == Some(if *b { 1.0 } else { 0.0 }) => 0.0,
                (Bound::Range(lo, hi), Some(v)) => match v.number() {
                    None => 1.0,
                    Some(x) => {
                        let below =
                            lo.map_or(0.0, |lo| if x < lo { excess(lo - x, lo) } else { 0.0 });
                        let above =
                            hi.map_or(0.0, |hi| if x > hi { excess(x - hi, hi) } else { 0.0 });
                        below + above
                    }
                },
                (Bound::Name(want), Some(crate::scenario::metrics::MetricValue::Name(have))) => {
                    if have.as_deref() == Some(want.as_str()) {
                        0.0
                    } else if r.metric == "actuation" && want == "ok" {
                        // How far from ok: the clipped share and the roughness beyond their
                        // thresholds.
                        let l = &self.limits;
                        let clipped = m
                            .saturated_fraction
                            .unwrap_or(0.0)
                            .max(m.rate_limited_fraction.unwrap_or(0.0));
                        let chat = m.chattering_ratio.unwrap_or(0.0);
                        1.0 + excess((clipped - l.max_saturation).max(0.0), l.max_saturation)
                            + excess((chat - l.max_chattering).max(0.0), l.max_chattering)
                    } else {
                        1.0
                    }
                }
                _ => 1.0,
            };
            if violations > before {
                // Formatted only for a requirement the run missed.
                let shown = got
                    .as_ref()
                    .map_or("none".to_string(), |v| match v.to_field() {
                        f if f.is_empty() => "none".to_string(),
                        f => f.trim_matches('"').to_string(),
                    });
                let wanted = match &r.bound {
                    Bound::Flag(b) => format!("wanted {b}"),
                    Bound::Name(n) => format!("wanted {n}"),
                    Bound::Range(lo, hi) => match (lo, hi) {
                        (Some(lo), Some(hi)) => format!("wanted in [{lo}, {hi}]"),
                        (Some(lo), None) => format!("wanted >= {lo}"),
                        (None, Some(hi)) => format!("wanted <= {hi}"),
                        (None, None) => "wanted a number".to_string(),
                    },
                };
                unmet.push(format!("{} = {shown} ({wanted})", r.metric));
            }
        }
        shortfall += violations.min(99.0);
        let objective = self.objective(values, &m);
        if objective.is_none() && shortfall == 0.0 {
            shortfall = 1.0;
        }
        CaseRun {
            case: index,
            fields: m.values().iter().map(|v| v.to_field()).collect(),
            refused: None,
            feasible: shortfall == 0.0,
            objective,
            shortfall,
            unmet,
        }
    }

    /// The objective on one case's run: the weighted sum of its terms.
    fn objective(&self, values: &[f64], m: &RunMetrics) -> Option<f64> {
        let mut sum = 0.0;
        for (name, w) in &self.tune.objective.terms {
            let fixed = self.fixed.iter().find_map(|(k, v)| match v {
                Value::Num(x) if k == name => Some(*x),
                _ => None,
            });
            let v = match (self.tune.vary.iter().position(|p| &p.key == name), fixed) {
                (Some(i), _) => values[i],
                (None, Some(x)) => x,
                (None, None) => m.get(name)?.number()?,
            };
            sum += w * v;
        }
        sum.is_finite().then_some(sum)
    }

    /// Runs a candidate on `cases` and scores it: `(runs, feasible, objective, cost)`.
    pub fn evaluate(
        &self,
        values: &[f64],
        cases: &[(usize, Vec<(String, Value)>)],
        stop: &dyn Observer,
    ) -> (Vec<CaseRun>, bool, Option<f64>, f64) {
        let mut refs = Vec::new();
        let runs: Vec<CaseRun> = cases
            .iter()
            .map(|(j, c)| self.run_case(values, *j, c, stop, &mut refs))
            .collect();
        let feasible = runs.iter().all(|r| r.feasible);
        let objective = if feasible {
            let v: Vec<f64> = runs.iter().filter_map(|r| r.objective).collect();
            Some(match self.tune.objective.over_cases {
                OverCases::Max => v.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
                OverCases::Mean => v.iter().sum::<f64>() / v.len() as f64,
            })
        } else {
            None
        };
        let cost = match objective {
            Some(o) => squash(o),
            None => INFEASIBLE + runs.iter().map(|r| r.shortfall).sum::<f64>() / runs.len() as f64,
        };
        (runs, feasible, objective, cost)
    }

    /// The cases of the search, numbered.
    pub fn cases(&self) -> Vec<(usize, Vec<(String, Value)>)> {
        (0..self.tune.case_count())
            .map(|j| (j, self.tune.case(j)))
            .collect()
    }

    /// The search: CMA-ES from the base's values (clamped into the bounds), then restarts
    /// from random points with twice the population, until the budget of scenario runs is
    /// spent, the stop is asked for, or a generation would exceed the budget. `journal` holds
    /// candidates of an earlier search of the same file (by their points); they are not run
    /// again. `jobs` threads evaluate each generation.
    pub fn search(
        &self,
        jobs: usize,
        journal: &[Candidate],
        stop: &dyn Observer,
        observer: &dyn TuneObserver,
    ) -> Result<Outcome, String> {
        let t = self.tune;
        let d = t.vary.len();
        let cases = self.cases();
        let per = cases.len();
        let budget = t.max_runs / per;
        let lambda0 = t.first_population();
        if let Some(m) = t.budget_error() {
            return Err(m);
        }
        refuse_edited(t, journal, None)?;
        let memo: HashMap<Vec<u64>, &Candidate> = journal
            .iter()
            .map(|c| (c.point.iter().map(|v| v.to_bits()).collect(), c))
            .collect();
        let record: Mutex<Vec<Candidate>> = Mutex::new(Vec::new());
        let failure: Mutex<Option<String>> = Mutex::new(None);
        let replayed = AtomicUsize::new(0);
        let generation = AtomicUsize::new(0);
        let restart_no = AtomicUsize::new(0);
        let start: Vec<f64> = t
            .vary
            .iter()
            .map(|p| {
                crate::scenario::sweep::read_number(self.base_text, &p.key)
                    .map_or(0.5, |v| p.unit(v))
            })
            .collect();
        let objective = |y: &cmaes::DVector<f64>| -> f64 {
            let point: Vec<f64> = y.iter().copied().collect();
            let bits: Vec<u64> = point.iter().map(|v| v.to_bits()).collect();
            let (g, r) = (
                generation.load(Ordering::SeqCst),
                restart_no.load(Ordering::SeqCst),
            );
            if let Some(c) = memo.get(&bits) {
                let mut c = (*c).clone();
                c.generation = g;
                c.restart = r;
                let cost = c.cost;
                replayed.fetch_add(1, Ordering::Relaxed);
                record.lock().expect("record").push(c);
                return cost;
            }
            if stop.should_stop() {
                return 1e300;
            }
            let values = self.values_at(&point);
            let (runs, feasible, obj, cost) = match self.runner.filter(|_| self.fixed.is_empty()) {
                Some(r) => match r.run(&values) {
                    Ok(e) => (e.runs, e.feasible, e.objective, e.cost),
                    Err(m) => {
                        failure.lock().expect("failure").get_or_insert(m);
                        return 1e300;
                    }
                },
                None => self.evaluate(&values, &cases, stop),
            };
            if stop.should_stop() {
                return 1e300;
            }
            let c = Candidate {
                id: 0,
                generation: g,
                restart: r,
                point,
                values,
                cases: runs,
                feasible,
                objective: obj,
                cost,
            };
            observer.candidate(&c);
            record.lock().expect("record").push(c);
            cost
        };
        // With a runner the threads only wait for its results: enough of them to keep a
        // generation in flight.
        let threads = if self.runner.is_some() && self.fixed.is_empty() {
            jobs.max(RUNNER_THREADS)
        } else {
            jobs
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .build()
            .map_err(|e| format!("cannot start the worker threads: {e}"))?;
        let mut history = Vec::new();
        let mut used = 0usize;
        let mut pop = lambda0;
        let mut restart = 0usize;
        let mut g = 0usize;
        let mut interrupted = false;
        let end: String;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(t.seed);
        rng.set_stream(1);
        'restarts: loop {
            if used + pop > budget {
                end = format!(
                    "budget: the next generation ({pop} candidates) would exceed max_runs = {}",
                    t.max_runs
                );
                break;
            }
            let mean: Vec<f64> = if restart == 0 {
                start.clone()
            } else {
                (0..d).map(|_| rng.random::<f64>()).collect()
            };
            let seed = t
                .seed
                .wrapping_mul(0x9e37_79b9_7f4a_7c15)
                .wrapping_add(restart as u64);
            let mut opts = cmaes::CMAESOptions::new(mean, SIGMA0)
                .population_size(pop)
                .seed(seed);
            opts.tol_x = Some(TOL_X);
            let mut es = opts
                .build(&objective)
                .map_err(|e| format!("CMA-ES: {e:?}"))?;
            restart_no.store(restart, Ordering::SeqCst);
            loop {
                if used + pop > budget {
                    end = format!("budget: max_runs = {} spent", t.max_runs);
                    break 'restarts;
                }
                generation.store(g, Ordering::SeqCst);
                let term = pool.install(|| es.next_parallel());
                used += pop;
                if let Some(m) = failure.lock().expect("failure").take() {
                    return Err(format!("a candidate's runs failed where they ran: {m}"));
                }
                if stop.should_stop() {
                    interrupted = true;
                    end = "interrupted".into();
                    // The last generation's unfinished candidates were not recorded.
                    break 'restarts;
                }
                let rec = record.lock().expect("record");
                let feasible = rec.iter().filter(|c| c.feasible).count();
                let best_cost = rec.iter().map(|c| c.cost).fold(f64::INFINITY, f64::min);
                let best_objective = rec
                    .iter()
                    .filter_map(|c| c.objective)
                    .fold(None, |a: Option<f64>, v| Some(a.map_or(v, |a| a.min(v))));
                drop(rec);
                let gen_rec = Generation {
                    generation: g,
                    restart,
                    population: pop,
                    runs: used * per,
                    feasible,
                    best_cost,
                    best_objective,
                };
                observer.generation(&gen_rec);
                history.push(gen_rec);
                g += 1;
                if self.until_feasible && feasible > 0 {
                    end = "a feasible candidate found".into();
                    break 'restarts;
                }
                if term.is_some() {
                    break;
                }
            }
            restart += 1;
            pop *= 2;
        }
        let mut candidates = record.into_inner().expect("record");
        candidates.sort_by(|a, b| {
            (a.generation, &a.point)
                .partial_cmp(&(b.generation, &b.point))
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        for (i, c) in candidates.iter_mut().enumerate() {
            c.id = i;
        }
        let best = best_of(&candidates);
        let runs = candidates.len() * per;
        Ok(Outcome {
            candidates,
            best,
            history,
            runs,
            replayed_runs: replayed.into_inner() * per,
            interrupted,
            end,
        })
    }
}

/// The best candidate: the feasible one of least objective (the first of equals), else the
/// one of least cost.
pub fn best_of(c: &[Candidate]) -> Option<usize> {
    let key = |c: &Candidate| {
        (
            if c.feasible { 0 } else { 1 },
            c.objective.unwrap_or(c.cost),
        )
    };
    (0..c.len()).min_by(|&a, &b| {
        key(&c[a])
            .partial_cmp(&key(&c[b]))
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(a.cmp(&b))
    })
}

/// The scenario text without its `[implementation]` table (the continuous design).
fn without_implementation(text: &str) -> String {
    match text.parse::<toml_edit::DocumentMut>() {
        Ok(mut d) => {
            d.remove("implementation");
            d.to_string()
        }
        Err(_) => text.to_string(),
    }
}

/// Forwards a frontier sub-search's candidates with the frontier's key put back in (so the
/// journal and the record hold whole candidates).
struct Inserted<'a> {
    inner: &'a dyn TuneObserver,
    index: usize,
    u: f64,
    v: f64,
}

impl TuneObserver for Inserted<'_> {
    fn candidate(&self, c: &Candidate) {
        let mut c = c.clone();
        c.values.insert(self.index, self.v);
        c.point.insert(0, self.u);
        self.inner.candidate(&c);
    }
    fn generation(&self, g: &Generation) {
        self.inner.generation(g);
    }
}

/// One point of the frontier's bracketing.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrontierPoint {
    /// The key's value.
    pub value: f64,
    /// A design meeting `[require]` was found there.
    pub feasible: bool,
    /// Scenario runs spent there.
    pub runs: usize,
    /// The best objective found there.
    pub best_objective: Option<f64>,
}

/// The frontier of key `i`: its best value (the smallest, or the largest with `largest`) for
/// which some design meeting `[require]` exists. Bisection in the key's own scale between its
/// bounds; at each value, a search over the other varied keys (stopped at its first feasible
/// candidate). Returns every candidate of every search and the bracketing.
pub fn frontier(
    p: &Problem<'_>,
    i: usize,
    largest: bool,
    jobs: usize,
    journal: &[Candidate],
    stop: &dyn Observer,
    watch: &dyn TuneObserver,
) -> Result<(Outcome, Vec<FrontierPoint>), String> {
    refuse_edited(p.tune, journal, Some(i))?;
    let key = &p.tune.vary[i];
    let mut rest = p.tune.clone();
    rest.vary.remove(i);
    let mut all: Vec<Candidate> = Vec::new();
    let mut points: Vec<FrontierPoint> = Vec::new();
    let mut history = Vec::new();
    let mut runs = 0;
    let mut replayed = 0;
    let mut try_value = |u: f64| -> Result<bool, String> {
        let v = key.value(u);
        let fixed = vec![(key.key.clone(), Value::Num(v))];
        let q = Problem {
            tune: &rest,
            base_text: p.base_text,
            base_file: p.base_file,
            limits: p.limits,
            fixed,
            until_feasible: true,
            runner: None,
        };
        let (feasible, obj, r, cands, h, rep) = if rest.vary.is_empty() {
            let (cases, feasible, objective, cost) = q.evaluate(&[], &q.cases(), stop);
            let c = Candidate {
                id: 0,
                generation: points.len(),
                restart: 0,
                point: vec![u],
                values: vec![v],
                cases,
                feasible,
                objective,
                cost,
            };
            watch.candidate(&c);
            (
                feasible,
                objective,
                q.tune.case_count(),
                vec![c],
                Vec::new(),
                0,
            )
        } else {
            // This value's candidates of an earlier search, without the frontier's key.
            let mine: Vec<Candidate> = journal
                .iter()
                .filter(|c| c.point.first().map(|x| x.to_bits()) == Some(u.to_bits()))
                .map(|c| {
                    let mut c = c.clone();
                    c.point.remove(0);
                    c.values.remove(i);
                    c
                })
                .collect();
            let w = Inserted {
                inner: watch,
                index: i,
                u,
                v,
            };
            let o = q.search(jobs, &mine, stop, &w)?;
            let mut cands = o.candidates;
            for c in &mut cands {
                c.values.insert(i, v);
                c.point.insert(0, u);
            }
            let b = best_of(&cands);
            let feasible = b.is_some_and(|b| cands[b].feasible);
            let obj = b.and_then(|b| cands[b].objective);
            (feasible, obj, o.runs, cands, o.history, o.replayed_runs)
        };
        runs += r;
        replayed += rep;
        history.extend(h);
        all.extend(cands);
        points.push(FrontierPoint {
            value: v,
            feasible,
            runs: r,
            best_objective: obj,
        });
        Ok(feasible)
    };
    // u = 0 is the key's min, 1 its max; `good` is the end the frontier wants.
    let (want, easy) = if largest { (1.0, 0.0) } else { (0.0, 1.0) };
    let tol = match key.scale {
        Scale::Log => (1.05f64).ln() / (key.max / key.min).ln(),
        Scale::Linear => 0.01,
    };
    let mut interrupted = false;
    if try_value(easy)? && !stop.should_stop() && !try_value(want)? {
        {
            let (mut ok, mut bad) = (easy, want);
            while (ok - bad).abs() > tol {
                if stop.should_stop() {
                    interrupted = true;
                    break;
                }
                let mid = 0.5 * (ok + bad);
                if try_value(mid)? {
                    ok = mid;
                } else {
                    bad = mid;
                }
            }
        }
    }
    interrupted |= stop.should_stop();
    for (id, c) in all.iter_mut().enumerate() {
        c.id = id;
    }
    // The best design is one at the frontier's value: the feasible candidate whose key is
    // best, of least objective among those.
    let better = |a: f64, b: f64| if largest { a > b } else { a < b };
    let mut best: Option<usize> = None;
    for (j, c) in all.iter().enumerate().filter(|(_, c)| c.feasible) {
        let take = match best {
            None => true,
            Some(b) => {
                let (x, y) = (c.values[i], all[b].values[i]);
                better(x, y)
                    || (x == y
                        && c.objective.unwrap_or(f64::INFINITY)
                            < all[b].objective.unwrap_or(f64::INFINITY))
            }
        };
        if take {
            best = Some(j);
        }
    }
    let best = best.or_else(|| best_of(&all));
    let outcome = Outcome {
        candidates: all,
        best,
        history,
        runs,
        replayed_runs: replayed,
        interrupted,
        end: "frontier bracketed".into(),
    };
    Ok((outcome, points))
}

/// The frontier's answer: the best feasible value tried, and the nearest infeasible one beyond.
pub fn frontier_answer(points: &[FrontierPoint], largest: bool) -> (Option<f64>, Option<f64>) {
    let better = |a: f64, b: f64| if largest { a > b } else { a < b };
    let mut best: Option<f64> = None;
    for p in points.iter().filter(|p| p.feasible) {
        if best.is_none_or(|b| better(p.value, b)) {
            best = Some(p.value);
        }
    }
    let beyond = points
        .iter()
        .filter(|p| !p.feasible && best.is_none_or(|b| better(p.value, b)))
        .map(|p| p.value)
        .fold(None, |acc: Option<f64>, v| match acc {
            None => Some(v),
            Some(a) => Some(if better(a, v) { v } else { a }),
        });
    (best, beyond)
}
