//! The controller as it runs on hardware (docs/method.md §5b): a sample period, the actuator's limits,
//! the sensor's noise and resolution, and a computation delay. The settings only; the sampled
//! loop itself is in [`crate::sim::closed_loop`].

use crate::value::Num;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use thiserror::Error;

/// When the control value computed at `t_k` reaches the actuator.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Delay {
    /// At `t_k` (no delay).
    #[default]
    None,
    /// At `t_{k+1}`: the value is computed during one sample period (`d = Ts`).
    OneSample,
}

/// Written (in `summary.json`) as in scenario files: `0` or `"one-sample"`.
impl Serialize for Delay {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Delay::None => s.serialize_u64(0),
            Delay::OneSample => s.serialize_str("one-sample"),
        }
    }
}

impl<'de> Deserialize<'de> for Delay {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        match serde_json::Value::deserialize(d)? {
            serde_json::Value::String(s) if s == "one-sample" => Ok(Delay::OneSample),
            v if v.as_f64() == Some(0.0) => Ok(Delay::None),
            v => Err(serde::de::Error::custom(format!(
                "delay: expected 0 or \"one-sample\", got {v}"
            ))),
        }
    }
}

impl Delay {
    /// The name used in scenario files: `0` or `"one-sample"`.
    pub fn name(self) -> &'static str {
        match self {
            Delay::None => "0",
            Delay::OneSample => "one-sample",
        }
    }
}

/// A sampled-data implementation of the controller (docs/method.md §5b):
///
/// ```text
/// xm_k = q(x(t_k) + n_k)                          measured state (noise, then quantization)
/// u_k  = controller(t_k, xm_k, thetahat_k, zeta_k)
/// thetahat_{k+1} = thetahat_k + Ts thetahat'_k,  zeta_{k+1} = zeta_k + Ts zeta'_k
/// v_k  = sat(rate(u_k))                           actuator: slew limit, then saturation
/// u(t) = v_k on [t_k + d, t_{k+1} + d)            zero-order hold, d in {0, Ts}; u = 0 before d
/// ```
///
/// The controller is not told about the actuator's limits. `summary.json` writes the settings
/// by these field names; reading them back does not validate them ([`Implementation::validate`]
/// does).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Implementation {
    /// Sample period `Ts` (s).
    pub sample_time: f64,
    /// Lower actuator limit (none: unbounded).
    pub u_min: Option<f64>,
    /// Upper actuator limit (none: unbounded).
    pub u_max: Option<f64>,
    /// Slew limit `|v_k - v_{k-1}| <= u_rate Ts` (per second; none: unlimited). The actuator
    /// starts at rest, `v_{-1} = 0`.
    pub u_rate: Option<f64>,
    /// Standard deviation of the Gaussian measurement noise on each `x_i` (none: exact).
    pub noise_std: Option<Vec<f64>>,
    /// Seed of the noise (ChaCha8; the same seed gives the same noise on every machine).
    pub noise_seed: u64,
    /// Computation delay.
    pub delay: Delay,
    /// Resolution of each measured `x_i`: `q round(x / q)` (none, or 0 for a state: exact).
    pub quantization: Option<Vec<f64>>,
}

/// Default seed of the measurement noise.
pub const DEFAULT_NOISE_SEED: u64 = 1;

/// An implementation setting out of range; `key` is the scenario key below `implementation`
/// (`"u_max"`, `"noise_std[2]"`).
#[derive(Clone, Debug, Error, PartialEq)]
#[error("implementation.{key}: {message}")]
pub struct ImplementationError {
    /// Key below `[implementation]`, 1-based index where there is one.
    pub key: String,
    /// What is wrong.
    pub message: String,
}

impl Implementation {
    /// Sampling at `sample_time` with no limits, noise or delay.
    pub fn new(sample_time: f64) -> Self {
        Implementation {
            sample_time,
            u_min: None,
            u_max: None,
            u_rate: None,
            noise_std: None,
            noise_seed: DEFAULT_NOISE_SEED,
            delay: Delay::None,
            quantization: None,
        }
    }

    /// Whether the applied `u` can differ from the commanded one (saturation or slew limit).
    pub fn limits_input(&self) -> bool {
        self.u_min.is_some() || self.u_max.is_some() || self.u_rate.is_some()
    }

    /// Whether the measured state can differ from the true one (noise or quantization).
    pub fn measures_inexactly(&self) -> bool {
        let any = |v: &Option<Vec<f64>>| v.as_ref().is_some_and(|v| v.iter().any(|&s| s > 0.0));
        any(&self.noise_std) || any(&self.quantization)
    }

    /// `min(max(u, u_min), u_max)`.
    pub fn saturate(&self, u: f64) -> f64 {
        let mut v = u;
        if let Some(hi) = self.u_max {
            v = v.min(hi);
        }
        if let Some(lo) = self.u_min {
            v = v.max(lo);
        }
        v
    }

    /// Checks that each quantization step can quantize the states the constraints allow:
    /// `q(x) = q round(x / q)` needs `x / q` finite for `|x| < k_ci`, and a step below the
    /// smallest normal number (`5e-324`) cannot.
    pub fn validate_quantization(&self, k_c: &[f64]) -> Result<(), ImplementationError> {
        let Some(q) = &self.quantization else {
            return Ok(());
        };
        for (i, (&qi, &k)) in q.iter().zip(k_c).enumerate() {
            if qi > 0.0 && (qi < f64::MIN_POSITIVE || !(k / qi).is_finite()) {
                return Err(ImplementationError {
                    key: format!("quantization[{}]", i + 1),
                    message: format!(
                        "{} is too fine to quantize: x / q overflows for |x| up to k_c{} = {} (a step of 0 quantizes nothing)",
                        Num(qi),
                        i + 1,
                        Num(k)
                    ),
                });
            }
        }
        Ok(())
    }

    /// Checks the settings for a plant of order `n` and a horizon `t_end`.
    pub fn validate(&self, n: usize, t_end: f64) -> Result<(), ImplementationError> {
        let err = |key: &str, message: String| {
            Err(ImplementationError {
                key: key.to_string(),
                message,
            })
        };
        let ts = self.sample_time;
        if let Err(e) = crate::value::positive(ts) {
            return err("sample_time", e.to_string());
        }
        if ts > t_end {
            return err(
                "sample_time",
                format!(
                    "{} s is longer than the run (simulation.t_end = {} s)",
                    Num(ts),
                    Num(t_end)
                ),
            );
        }
        if t_end / ts > MAX_SAMPLES {
            return err(
                "sample_time",
                format!(
                    "{} s gives more than {MAX_SAMPLES:e} samples over {} s",
                    Num(ts),
                    Num(t_end)
                ),
            );
        }
        for (key, v) in [("u_min", self.u_min), ("u_max", self.u_max)] {
            if let Some(v) = v
                && !v.is_finite()
            {
                return err(key, format!("must be a finite number, got {}", Num(v)));
            }
        }
        if let (Some(lo), Some(hi)) = (self.u_min, self.u_max)
            && lo >= hi
        {
            return err(
                "u_max",
                format!("must be greater than u_min = {}, got {}", Num(lo), Num(hi)),
            );
        }
        if let Some(r) = self.u_rate
            && let Err(e) = crate::value::positive(r)
        {
            return err("u_rate", e.to_string());
        }
        for (key, v) in [
            ("noise_std", &self.noise_std),
            ("quantization", &self.quantization),
        ] {
            let Some(v) = v else { continue };
            if v.len() != n {
                return err(
                    key,
                    format!("has {} entries, expected {n} (one per state)", v.len()),
                );
            }
            for (i, &s) in v.iter().enumerate() {
                if !(s.is_finite() && s >= 0.0) {
                    return err(
                        &format!("{key}[{}]", i + 1),
                        format!("must be a finite number >= 0, got {}", Num(s)),
                    );
                }
            }
        }
        Ok(())
    }
}

/// Most samples a run may take.
pub const MAX_SAMPLES: f64 = 1e10;

/// Default search range of [`largest_sample_time`] (s).
pub const DEFAULT_SEARCH: [f64; 2] = [1e-7, 0.1];
/// [`largest_sample_time`] stops when the bracket `[holds, fails]` is narrower than this ratio.
pub const SEARCH_RATIO: f64 = 1.05;

/// One sampled run of the search: its period and whether the funnel and the constraints held
/// to the end.
#[derive(Clone, Debug, PartialEq)]
pub struct Trial<T> {
    /// Sample period tried.
    pub sample_time: f64,
    /// The run completed with the funnel and every constraint held.
    pub holds: bool,
    /// Whatever the caller keeps of the run (its stop reason, its time).
    pub run: T,
}

/// The outcome of [`largest_sample_time`].
#[derive(Clone, Debug, PartialEq)]
pub struct Search<T> {
    /// The largest period found to hold (`None`: none in the range does).
    pub largest: Option<f64>,
    /// The smallest period found to fail above it (`None` when the upper bound holds).
    pub smallest_failing: Option<f64>,
    /// Every run, in the order tried.
    pub trials: Vec<Trial<T>>,
}

/// The largest sample period in `[lo, hi]` at which `run` holds, with real runs: `hi` first,
/// then down by decades to the first period that holds (`lo` last), then bisection in
/// `log Ts` until the bracket is narrower than `ratio`. A design that holds at a period is
/// assumed to hold below it; the trials show where that is not so.
pub fn largest_sample_time<T>(
    lo: f64,
    hi: f64,
    ratio: f64,
    mut run: impl FnMut(f64) -> Trial<T>,
) -> Search<T> {
    let mut trials = Vec::new();
    let mut tr = |ts: f64, trials: &mut Vec<Trial<T>>| {
        let t = run(ts);
        let h = t.holds;
        trials.push(t);
        h
    };
    if tr(hi, &mut trials) {
        return Search {
            largest: Some(hi),
            smallest_failing: None,
            trials,
        };
    }
    let mut fail = hi;
    let mut ok = None;
    let mut ts = hi;
    let mut decade = 0;
    while ts > lo {
        decade += 1;
        ts = hi / 10f64.powi(decade);
        // Snap to the lower bound where a decade lands on it within rounding (1e-7 is not
        // run twice as 1.0000000000000001e-07 and 1e-07).
        if ts <= lo * (1.0 + 1e-9) {
            ts = lo;
        }
        if tr(ts, &mut trials) {
            ok = Some(ts);
            break;
        }
        fail = ts;
    }
    let Some(mut good) = ok else {
        return Search {
            largest: None,
            smallest_failing: Some(fail),
            trials,
        };
    };
    while fail / good > ratio {
        let mid = (good * fail).sqrt();
        if tr(mid, &mut trials) {
            good = mid;
        } else {
            fail = mid;
        }
    }
    Search {
        largest: Some(good),
        smallest_failing: Some(fail),
        trials,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn search_brackets_the_threshold() {
        let threshold = 3.7e-4;
        let s = largest_sample_time(1e-7, 0.1, 1.05, |ts| Trial {
            sample_time: ts,
            holds: ts <= threshold,
            run: (),
        });
        let l = s.largest.unwrap();
        let f = s.smallest_failing.unwrap();
        assert!(l <= threshold && f > threshold && f / l <= 1.05, "{l} {f}");
        assert_eq!(s.trials[0].sample_time, 0.1);
        let none = largest_sample_time(1e-7, 0.1, 1.05, |ts| Trial {
            sample_time: ts,
            holds: false,
            run: (),
        });
        assert_eq!(none.largest, None);
        assert_eq!(none.trials.last().unwrap().sample_time, 1e-7);
        // 0.1 / 10^6 is 1.0000000000000001e-07: snapped to the bound, not run twice.
        let times: Vec<f64> = none.trials.iter().map(|t| t.sample_time).collect();
        assert_eq!(times.len(), 7, "{times:?}");
        assert!(times.windows(2).all(|w| w[1] < w[0] / 1.5), "{times:?}");
        let all = largest_sample_time(1e-7, 0.1, 1.05, |ts| Trial {
            sample_time: ts,
            holds: true,
            run: (),
        });
        assert_eq!((all.largest, all.trials.len()), (Some(0.1), 1));
    }

    #[test]
    fn saturation_and_validation() {
        let mut i = Implementation::new(1e-3);
        i.u_min = Some(-2.0);
        i.u_max = Some(3.0);
        assert_eq!(i.saturate(-5.0), -2.0);
        assert_eq!(i.saturate(5.0), 3.0);
        assert_eq!(i.saturate(1.5), 1.5);
        assert!(i.validate(2, 1.0).is_ok());
        i.u_max = Some(-2.0);
        assert_eq!(i.validate(2, 1.0).unwrap_err().key, "u_max");
        let mut j = Implementation::new(2.0);
        assert_eq!(j.validate(2, 1.0).unwrap_err().key, "sample_time");
        j.sample_time = 1e-3;
        j.noise_std = Some(vec![0.1]);
        assert_eq!(j.validate(2, 1.0).unwrap_err().key, "noise_std");
        j.noise_std = Some(vec![0.1, -1.0]);
        assert_eq!(j.validate(2, 1.0).unwrap_err().key, "noise_std[2]");
        j.noise_std = Some(vec![0.0, 0.0]);
        assert!(j.validate(2, 1.0).is_ok());
        assert!(!j.measures_inexactly());
    }
}
