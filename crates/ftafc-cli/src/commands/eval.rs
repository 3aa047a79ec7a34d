//! `ftafc eval`: the controller at one point, as JSON.

use anyhow::Result;
use ftafc::output;
use std::path::Path;

/// `ftafc eval FILE --t T --x X1,X2,...`: the controller at one point, as JSON.
pub fn eval(
    file: &Path,
    t: f64,
    x: &[f64],
    theta: Option<Vec<f64>>,
    zeta: Option<f64>,
) -> Result<u8> {
    let (scn, _) = crate::load_for_diagnosis(file)?;
    let v = output::evaluation(&scn, t, x, theta.as_deref(), zeta).map_err(|e| match e {
        output::EvaluationError::Input { argument, problem } => {
            anyhow::anyhow!("--{argument}: {problem}")
        }
        e => e.into(),
    })?;
    say!("{}", serde_json::to_string_pretty(&v)?);
    Ok(0)
}
