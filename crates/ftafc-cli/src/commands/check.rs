//! `ftafc check` and `ftafc eval`: the design's checks, and the controller at one point.

use crate::{EXIT_BAD, read};
use anyhow::Result;
use ftafc::output;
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

/// `ftafc eval FILE --t T --x X1,X2,...`: the controller at one point, as JSON.
pub fn eval(
    file: &Path,
    t: f64,
    x: &[f64],
    theta: Option<Vec<f64>>,
    zeta: Option<f64>,
) -> Result<u8> {
    let (scn, _) = crate::load_for_diagnosis(file)?;
    let v = output::evaluation(&scn, t, x, theta.as_deref(), zeta)?;
    say!("{}", serde_json::to_string_pretty(&v)?);
    Ok(0)
}
