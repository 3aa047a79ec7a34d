//! `ftafc check`: the design's checks, one line each, and `check.json` (the lines a run found,
//! which the report reads).

use crate::{EXIT_BAD, read};
use anyhow::Result;
use ftafc::scenario::{self, Status};
use std::path::Path;

/// `ftafc check FILE`: every check line; exit 2 when one fails.
pub fn check(file: &Path) -> Result<u8> {
    let text = read(file)?;
    let name = file.display().to_string();
    let lines = match scenario::check(&text, &name) {
        Ok(l) => l,
        Err(e) => {
            say!("fail  {:<18} {e}", "parse");
            return Ok(EXIT_BAD);
        }
    };
    let mut code = 0;
    for l in &lines {
        say!("{}", check_line(&name, &text, l));
        if l.status == Status::Fail {
            code = EXIT_BAD;
        }
    }
    Ok(code)
}

/// One line of `ftafc check`: verdict, rule, the place (for a warning or failure), the key and
/// the message.
pub(crate) fn check_line(file: &str, text: &str, l: &scenario::CheckLine) -> String {
    let mut l = l.clone();
    scenario::place(text, &mut l);
    let loc = match (l.status, l.location) {
        (Status::Pass, _) | (_, None) => String::new(),
        (_, Some((line, col))) => format!("{file}:{line}:{col}: "),
    };
    let key = if l.key.is_empty() {
        String::new()
    } else {
        format!("{}: ", l.key)
    };
    format!(
        "{:<5} {:<18} {loc}{key}{}",
        l.status.name(),
        l.rule,
        l.message
    )
}

/// The text of `check.json`: the lines `lines` found on the scenario text `text` (every line of
/// `ftafc check` when `complete`, the gate's failed lines only otherwise), with the SHA-256 of
/// that text, so that a reader can tell them from the lines of an edited `scenario.toml`.
pub(crate) fn check_json(
    text: &str,
    lines: &[scenario::CheckLine],
    complete: bool,
) -> Result<String> {
    let file = CheckFile {
        scenario_sha256: crate::sha256_hex(text),
        complete,
        lines: rows(lines),
    };
    Ok(serde_json::to_string_pretty(&file)? + "\n")
}

/// `check.json` (see [`check_json`]).
#[derive(serde::Serialize, serde::Deserialize)]
struct CheckFile {
    scenario_sha256: String,
    complete: bool,
    lines: Vec<CheckRow>,
}

/// One line of `ftafc check` as `check.json` holds it.
#[derive(serde::Serialize, serde::Deserialize, Clone, Debug, PartialEq)]
pub(crate) struct CheckRow {
    pub status: String,
    pub rule: String,
    pub key: String,
    pub line: Option<usize>,
    pub column: Option<usize>,
    pub message: String,
}

/// Every line of `ftafc check` from a `check.json` text, when it holds them all and was found
/// on the scenario text `text`; `None` otherwise (the reader then checks `text` itself).
pub(crate) fn read_check_json(json: &str, text: &str) -> Option<Vec<CheckRow>> {
    let f: CheckFile = serde_json::from_str(json).ok()?;
    (f.complete && f.scenario_sha256 == crate::sha256_hex(text)).then_some(f.lines)
}

/// [`CheckRow`]s of check lines.
pub(crate) fn rows(lines: &[scenario::CheckLine]) -> Vec<CheckRow> {
    lines
        .iter()
        .map(|l| CheckRow {
            status: l.status.name().into(),
            rule: l.rule.into(),
            key: l.key.clone(),
            line: l.location.map(|p| p.0),
            column: l.location.map(|p| p.1),
            message: l.message.clone(),
        })
        .collect()
}
