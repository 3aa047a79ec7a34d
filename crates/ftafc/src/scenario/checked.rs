//! One checked scenario: the scenario, the lines of `ftafc check` it was built with, and the
//! one gate that decides whether it runs ([`Checked::runnable`]). `ftafc run`, `ftafc export`
//! and Python's `Scenario.simulate` build it once and read it; `run` writes its lines to
//! `check.json` so that the report reads them instead of checking again.

use super::numeric_checks::{
    FAILED_CHECK_POINTS, assumption_checks, conditioning_checks, precision_lines,
};
use super::rules::{CheckLine, Status, rules_and_design};
use super::{Parsed, Scenario, ScenarioError, build, place};
use thiserror::Error;

/// A scenario that passed the rules of loading (docs/method.md §7), with the checks that can
/// still fail beyond them: Assumption 1 on the constraint box, and whether a run resolves `u`
/// on the ideal manifold (at [`FAILED_CHECK_POINTS`] points, the same criterion as the
/// conditioning lines of `ftafc check`).
#[derive(Clone, Debug)]
pub struct Checked {
    scenario: Scenario,
    file: String,
    text: String,
    /// The rule lines (every one passed or warned: a failed rule is a load error).
    rules: Vec<CheckLine>,
    /// The assumption lines, every status.
    assumptions: Vec<CheckLine>,
    /// The failed lines of the gate, placed in the text.
    failed: Vec<CheckLine>,
}

/// A scenario refused by the gate: `ftafc check` fails on it beyond the rules of loading.
/// Each front end says how to go on anyway (`--force`, `force=True`).
#[derive(Clone, Debug, Error, PartialEq)]
#[error("{file}: `ftafc check` fails: {}", first_line(.lines))]
pub struct Refused {
    /// The scenario's file name as given.
    pub file: String,
    /// The failed lines, placed in the text (at least one).
    pub lines: Vec<CheckLine>,
}

fn first_line(lines: &[CheckLine]) -> String {
    lines.first().map_or(String::new(), |l| {
        format!("{} {}: {}", l.rule, l.key, l.message)
    })
}

impl Checked {
    /// Applies the rules to a parsed scenario, builds it, and runs the gate's checks once.
    /// `Err` is the first failed rule, located.
    pub fn new(p: Parsed) -> Result<Checked, ScenarioError> {
        let (rule_lines, design) = rules_and_design(&p);
        if let Some(bad) = rule_lines.iter().find(|c| c.status == Status::Fail) {
            return Err(p.error_of(bad));
        }
        let assumptions = assumption_checks(&p);
        let (file, text) = (p.file.clone(), p.text.clone());
        let scenario = build(p, design)?;
        let mut failed: Vec<CheckLine> = assumptions
            .iter()
            .filter(|c| c.status == Status::Fail)
            .cloned()
            .collect();
        if let Some(pr) = crate::analysis::conditioning::precision(
            &scenario.design,
            &scenario.plant,
            &scenario.reference,
            &scenario.state0,
            scenario.options.t_end,
            FAILED_CHECK_POINTS,
        ) {
            failed.extend(
                precision_lines(
                    &scenario,
                    &pr,
                    "; `ftafc check` bisects for the smallest mu_t0 that brings it back",
                )
                .into_iter()
                .filter(|l| l.status == Status::Fail),
            );
        }
        for l in &mut failed {
            place(&text, l);
        }
        Ok(Checked {
            scenario,
            file,
            text,
            rules: rule_lines,
            assumptions,
            failed,
        })
    }

    /// [`Checked::new`] of a scenario text.
    pub fn load(text: &str, file: &str) -> Result<Checked, ScenarioError> {
        Checked::new(super::parse(text, file)?)
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The scenario, taken out.
    pub fn into_scenario(self) -> Scenario {
        self.scenario
    }

    /// The file name as given.
    pub fn file(&self) -> &str {
        &self.file
    }

    /// The scenario's text.
    pub fn text(&self) -> &str {
        &self.text
    }

    /// The gate's failed lines (empty when the scenario runs unforced).
    pub fn failed(&self) -> &[CheckLine] {
        &self.failed
    }

    /// The gate: the scenario, when no line fails or `force` is set; otherwise [`Refused`]
    /// with the failed lines.
    pub fn runnable(&self, force: bool) -> Result<&Scenario, Refused> {
        if self.failed.is_empty() || force {
            Ok(&self.scenario)
        } else {
            Err(Refused {
                file: self.file.clone(),
                lines: self.failed.clone(),
            })
        }
    }

    /// Every line of `ftafc check`, in its order and placed: the rules and the assumption lines
    /// kept from [`Checked::new`], then the conditioning lines (the walk along the reference at
    /// every point, and the bisection for a `mu_t0`), computed here.
    pub fn lines(&self) -> Vec<CheckLine> {
        let mut lines = self.rules.clone();
        lines.extend(self.assumptions.iter().cloned());
        lines.extend(conditioning_checks(&self.scenario).0);
        for l in &mut lines {
            place(&self.text, l);
        }
        lines
    }
}
