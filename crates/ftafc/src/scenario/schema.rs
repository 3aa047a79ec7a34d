//! The schema of a scenario file: what serde reads, with the place of every value (the
//! typed, checked form is [`super::Parsed`]).

use super::*;

pub(super) type SNum = Spanned<f64>;
pub(super) type SVec = Spanned<Vec<Spanned<f64>>>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct Raw {
    pub(super) name: Option<Spanned<String>>,
    pub(super) plant: Spanned<RawPlant>,
    pub(super) reference: Spanned<RawReference>,
    pub(super) constraints: Spanned<RawConstraints>,
    pub(super) performance: Spanned<RawPerformance>,
    pub(super) controller: Spanned<RawController>,
    pub(super) simulation: Option<RawSimulation>,
    pub(super) check: Option<RawCheck>,
    pub(super) feasibility: Option<FeasibilityConfig>,
    pub(super) implementation: Option<Spanned<RawImplementation>>,
    pub(super) figures: Option<FiguresConfig>,
}

/// The `[figures]` table: how the command line draws the scenario's figures. Every key is
/// optional, and the command line's `--style`, `--columns` and `--format` override it.
#[derive(Clone, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct FiguresConfig {
    /// `"screen"` (the report's layout, the default) or `"paper"` (a journal's).
    pub style: Option<FigureStyle>,
    /// The `paper` width: 1 (one column, 3.5 in, the default) or 2 (two columns, 7.16 in).
    pub columns: Option<FigureColumns>,
    /// The formats written (default `["svg"]`).
    pub format: Option<Vec<FigureFormat>>,
}

/// The look of the figures (`[figures] style`).
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum FigureStyle {
    Screen,
    Paper,
}

/// A figure format (`[figures] format`).
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum FigureFormat {
    Svg,
    Png,
    Pdf,
}

/// The width of a `paper` figure in journal columns (`[figures] columns`: 1 or 2).
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(try_from = "i64")]
pub enum FigureColumns {
    One,
    Two,
}

impl TryFrom<i64> for FigureColumns {
    type Error = String;
    fn try_from(v: i64) -> Result<Self, String> {
        match v {
            1 => Ok(FigureColumns::One),
            2 => Ok(FigureColumns::Two),
            _ => Err(format!(
                "columns = {v}: expected 1 (one column) or 2 (two columns)"
            )),
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawImplementation {
    pub(super) sample_time: Option<SNum>,
    pub(super) u_min: Option<SNum>,
    pub(super) u_max: Option<SNum>,
    pub(super) u_rate: Option<SNum>,
    pub(super) noise_std: Option<SVec>,
    pub(super) noise_seed: Option<Spanned<i64>>,
    pub(super) delay: Option<Spanned<toml::Value>>,
    pub(super) quantization: Option<SVec>,
}

/// The `[feasibility]` table: the set `Omega` and the settings of `ftafc feasibility`. Every
/// key is optional; the defaults are printed by the command.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FeasibilityConfig {
    /// `|e| <= e_max` (default 0.05).
    pub e_max: Option<f64>,
    /// `|z_j| <= z_max`, `j = 2..n-1` (default 0.1).
    pub z_max: Option<f64>,
    /// `0 <= thetahat_j <= theta_max` (default `max(1, 2 max theta0)`).
    pub theta_max: Option<f64>,
    /// `|y_d^(j)| <= yd_bounds[j]`, `j = 0..n-1` (default: sampled over the horizon).
    pub yd_bounds: Option<Vec<f64>>,
    /// `[lo, hi]` per gain `K_1..K_{n-1}` (default `[0.01, 100]`).
    pub k_bounds: Option<Vec<Vec<f64>>>,
    /// Quasi-random points per constraint and round (default 512).
    pub samples: Option<usize>,
    /// Points of the verification sample (default 8192).
    pub verify_samples: Option<usize>,
    /// Seed of the samples (default 1).
    pub seed: Option<u64>,
    /// Relative safety margin on `k_ci` (default 0.05: `sup |alpha| <= 0.95 k_c`).
    pub margin: Option<f64>,
    /// Simulate mode: perturbation of `x_i(0)` as a fraction of `k_ci` (default 0.02).
    pub initial_state_spread: Option<f64>,
    /// Simulate mode: runs per candidate (default 3).
    pub runs: Option<usize>,
    /// Simulate mode: largest number of candidates (default 40).
    pub max_candidates: Option<usize>,
    /// Simulate mode: horizon of each run (default `simulation.t_end`).
    pub t_end: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPlant {
    pub(super) builtin: Option<Spanned<String>>,
    pub(super) f: Option<Spanned<Vec<Spanned<String>>>>,
    pub(super) disturbance: Option<Spanned<Vec<Spanned<String>>>>,
    pub(super) constants: Option<Spanned<BTreeMap<String, SNum>>>,
    pub(super) initial_state: SVec,
    pub(super) state_names: Option<Spanned<Vec<Spanned<String>>>>,
    pub(super) units: Option<Spanned<Vec<Spanned<String>>>>,
    pub(super) input_name: Option<Spanned<String>>,
    pub(super) input_unit: Option<Spanned<String>>,
}

/// Longest name or unit of [`Labels`] (characters).
pub(super) const MAX_LABEL: usize = 40;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawReference {
    pub(super) y: Spanned<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawConstraints {
    pub(super) k: SVec,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPerformance {
    pub(super) lambda: SNum,
    pub(super) mu0: SNum,
    pub(super) mu_t0: SNum,
    pub(super) tau: SNum,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawController {
    pub(super) direction: Option<Spanned<String>>,
    pub(super) k: SVec,
    pub(super) a: SVec,
    pub(super) beta: SVec,
    pub(super) sigma: SVec,
    pub(super) theta0: SVec,
    pub(super) zeta0: Option<SNum>,
    pub(super) fuzzy: Option<Spanned<RawFuzzy>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawFuzzy {
    pub(super) centers_per_state: Option<Spanned<i64>>,
    pub(super) centers: Option<Spanned<Vec<Vec<f64>>>>,
    pub(super) widths: Option<SVec>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSimulation {
    pub(super) t_end: Option<SNum>,
    pub(super) output_step: Option<SNum>,
    pub(super) rtol: Option<SNum>,
    pub(super) atol: Option<SNum>,
    pub(super) max_steps: Option<Spanned<i64>>,
    pub(super) method: Option<Spanned<String>>,
    pub(super) coordinates: Option<Spanned<String>>,
    pub(super) evaluator: Option<Spanned<String>>,
    pub(super) newton_tolerance: Option<SNum>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCheck {
    pub(super) u_range: Option<SVec>,
}

/// The `[figures]` table of a scenario's text, read alone (to redraw a past run's figures as
/// its run drew them); `None` where the text has none or it does not parse (a run checked it).
pub fn figures_config(text: &str) -> Option<FiguresConfig> {
    #[derive(Deserialize)]
    struct Only {
        figures: Option<FiguresConfig>,
    }
    toml::from_str::<Only>(text).ok()?.figures
}
