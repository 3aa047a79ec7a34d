//! What a run is asked to do: [`SimulationOptions`] (method, coordinates, tolerances, output
//! grid, limits), the [`Observer`] that may stop it from outside, and the limits every run
//! is held to ([`MAX_ROWS`], [`MIN_RTOL`]).

use super::*;

/// Most output rows a run may have (`t_end / output_step`): a run keeps its rows in memory
/// and writes them as CSV and figures, about [`BYTES_PER_ROW`] each, so 5e6 rows need about
/// 4.4 GB; beyond, a run is refused before it starts rather than failing an allocation.
pub const MAX_ROWS: f64 = 5e6;

/// Memory a run needs per output row (the row, its CSV text and the figures' points), for the
/// messages of [`MAX_ROWS`].
pub const BYTES_PER_ROW: f64 = 870.0;

/// Smallest relative tolerance accepted: below it the error test asks for more than f64
/// resolves.
pub const MIN_RTOL: f64 = 1e-14;

/// What watches a run from outside: asked at every evaluation of the loop whether to stop
/// (the run then ends with [`StopReason::Interrupted`], keeping what it computed), and told
/// after every accepted step how far the run has come. A command line's Ctrl-C, a sweep's
/// cancel button and a Python thread all observe runs this way ([`Simulation::observed`]).
pub trait Observer: Sync {
    /// Whether the run should stop now.
    fn should_stop(&self) -> bool {
        false
    }
    /// The run has reached time `t` of `t_end`.
    fn progress(&self, _t: f64, _t_end: f64) {}
}

/// A flag set from outside (a signal handler, another thread) stops the run.
impl Observer for AtomicBool {
    fn should_stop(&self) -> bool {
        self.load(Ordering::Relaxed)
    }
}

/// The implicit integration method.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Radau IIA of order 5 with full Newton (this crate's `sim::radau` module; default).
    Radau5,
    /// diffsol's variable-order BDF (orders 1-5).
    Bdf,
    /// diffsol's TR-BDF2 (L-stable, order 2 SDIRK).
    TrBdf2,
    /// diffsol's ESDIRK34 (L-stable, order 3).
    Esdirk34,
}

impl Method {
    /// Whether this build has the method: Radau IIA always, diffsol's methods with the
    /// `diffsol` cargo feature.
    pub fn available(self) -> bool {
        self == Method::Radau5 || cfg!(feature = "diffsol")
    }

    /// Name used in scenario files.
    pub fn name(self) -> &'static str {
        match self {
            Method::Radau5 => "radau5",
            Method::Bdf => "bdf",
            Method::TrBdf2 => "tr-bdf2",
            Method::Esdirk34 => "esdirk34",
        }
    }
    /// Parses a scenario-file name.
    pub fn from_name(s: &str) -> Option<Method> {
        match s {
            "radau5" => Some(Method::Radau5),
            "bdf" => Some(Method::Bdf),
            "tr-bdf2" => Some(Method::TrBdf2),
            "esdirk34" => Some(Method::Esdirk34),
            _ => None,
        }
    }
}

/// The coordinates the loop is integrated in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Coordinates {
    /// Backstepping error coordinates `w = (x_1, z_2..z_n, thetahat, zeta)` (docs/method.md §5a; default).
    Error,
    /// The plant's coordinates `[x, thetahat, zeta]` (docs/method.md §5).
    State,
}

impl Coordinates {
    /// Name used in scenario files.
    pub fn name(self) -> &'static str {
        match self {
            Coordinates::Error => "error",
            Coordinates::State => "state",
        }
    }
    /// Parses a scenario-file name.
    pub fn from_name(s: &str) -> Option<Coordinates> {
        match s {
            "error" => Some(Coordinates::Error),
            "state" => Some(Coordinates::State),
            _ => None,
        }
    }
}

/// Integration settings.
#[derive(Clone, Debug)]
pub struct SimulationOptions {
    /// Final time.
    pub t_end: f64,
    /// Spacing of the uniform output grid.
    pub output_step: f64,
    /// Relative tolerance (default 1e-6).
    pub rtol: f64,
    /// Absolute tolerance (default 1e-8); for the errors `z_i` of the error coordinates it is
    /// tightened to `U_TOLERANCE (atol + rtol |u|) / |du/dz_i|` where that is smaller.
    pub atol: f64,
    /// Largest number of accepted steps before the run stops.
    pub max_steps: usize,
    /// Newton stops when its estimated remaining error is below this fraction of the error
    /// tolerance (default 0.01).
    pub newton_tolerance: f64,
    /// Integration method.
    pub method: Method,
    /// Coordinates of the integration (default [`Coordinates::Error`]).
    pub coordinates: Coordinates,
    /// A sampled-data implementation of the controller (docs/method.md §5b); `None`: continuous time.
    pub implementation: Option<Implementation>,
}

impl SimulationOptions {
    /// The number of output rows the settings ask for, `t_end / output_step` (checked against
    /// [`MAX_ROWS`] by [`SimulationOptions::validate`]).
    pub fn output_rows(&self) -> f64 {
        self.t_end / self.output_step
    }

    /// The rules of the options, once for every front end: `t_end`, `output_step`, `rtol`,
    /// `atol` and `newton_tolerance` positive and finite, `rtol` at least [`MIN_RTOL`],
    /// `max_steps` at least 1, and at most [`MAX_ROWS`] output rows. The simulation refuses
    /// options that break one; the scenario file locates the error at the key of `[simulation]`
    /// the [`OptionError`] names (the sampled implementation has its own rules,
    /// [`Implementation::validate`]).
    pub fn validate(&self) -> Result<(), OptionError> {
        let positive = |field: &'static str, v: f64| {
            crate::value::positive(v)
                .map(|_| ())
                .map_err(|e| OptionError {
                    field,
                    message: e.to_string(),
                })
        };
        positive("t_end", self.t_end)?;
        positive("output_step", self.output_step)?;
        positive("rtol", self.rtol)?;
        positive("atol", self.atol)?;
        positive("newton_tolerance", self.newton_tolerance)?;
        if self.max_steps < 1 {
            return Err(OptionError {
                field: "max_steps",
                message: "must be a positive integer, got 0".into(),
            });
        }
        if self.rtol < MIN_RTOL {
            return Err(OptionError {
                field: "rtol",
                message: format!(
                    "rtol = {:e} is below machine precision (at least {MIN_RTOL:e})",
                    self.rtol
                ),
            });
        }
        let rows = self.output_rows();
        if rows > MAX_ROWS {
            return Err(OptionError {
                field: "output_step",
                message: format!(
                    "gives {rows:.3e} rows (t_end = {} s, output_step = {} s), about {:.3e} GB in memory at {BYTES_PER_ROW} bytes a row; at most {MAX_ROWS:e} rows are written (make output_step larger)",
                    crate::value::Num(self.t_end),
                    crate::value::Num(self.output_step),
                    rows * BYTES_PER_ROW / 1e9,
                ),
            });
        }
        Ok(())
    }
}

/// A simulation option that breaks a rule of [`SimulationOptions::validate`]: the option's
/// name (its key in `[simulation]`) and what is wrong, with the numbers.
#[derive(Clone, Debug, Error, PartialEq)]
#[error("simulation.{field}: {message}")]
pub struct OptionError {
    /// The option (`"rtol"`).
    pub field: &'static str,
    /// What is wrong.
    pub message: String,
}

impl Default for SimulationOptions {
    fn default() -> Self {
        SimulationOptions {
            t_end: 20.0,
            output_step: 0.005,
            rtol: 1e-6,
            atol: 1e-8,
            max_steps: 2_000_000,
            newton_tolerance: 0.01,
            method: Method::Radau5,
            coordinates: Coordinates::Error,
            implementation: None,
        }
    }
}
