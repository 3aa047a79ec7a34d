//! What a sampled run asks of its actuator: whether the board's command stays in the range and
//! the smoothness of the continuous design, or has become a saturated relay or chatters.
//!
//! A run that holds its funnel with the actuator pinned at `u_min`/`u_max` is not a controller
//! anyone ships: the funnel held because the plant happened to tolerate bang-bang input. The
//! verdict puts that beside the funnel's:
//!
//! - `relay`: the command was clipped (saturation or slew limit) in more than
//!   [`ActuationLimits::relay`] of the samples (default 50 %);
//! - `saturated`: clipped in more than [`ActuationLimits::max_saturation`] (default 5 %);
//! - `chattering`: the total variation of the applied `u` per second after `T0` exceeds
//!   [`ActuationLimits::max_chattering`] (default 3) times that of the same design run in
//!   continuous time (the reference run);
//! - `ok`: none of these.

use crate::sim::closed_loop::Trajectory;

/// Default share of clipped samples above which a run is `saturated`.
pub const DEFAULT_MAX_SATURATION: f64 = 0.05;
/// Default share of clipped samples above which a run is a `relay`.
pub const DEFAULT_RELAY: f64 = 0.5;
/// Default ratio of total variation (sampled over continuous) above which a run `chatters`.
pub const DEFAULT_MAX_CHATTERING: f64 = 3.0;

/// The thresholds of the verdict.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActuationLimits {
    /// Largest share of clipped samples that is still `ok`.
    pub max_saturation: f64,
    /// Share of clipped samples above which the run is a `relay`.
    pub relay: f64,
    /// Largest ratio of the total variation of `u` after `T0` to the continuous run's.
    pub max_chattering: f64,
}

impl Default for ActuationLimits {
    fn default() -> Self {
        ActuationLimits {
            max_saturation: DEFAULT_MAX_SATURATION,
            relay: DEFAULT_RELAY,
            max_chattering: DEFAULT_MAX_CHATTERING,
        }
    }
}

/// The actuation verdict of a sampled run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Actuation {
    /// Clipped rarely and no rougher than the continuous design.
    Ok,
    /// Clipped in more than `max_saturation` of the samples.
    Saturated,
    /// Clipped in more than `relay` of the samples: the actuator works as a relay.
    Relay,
    /// Total variation of `u` more than `max_chattering` times the continuous design's.
    Chattering,
}

impl Actuation {
    /// The name written in `summary.json`, `runs.csv` and the console.
    pub fn name(self) -> &'static str {
        match self {
            Actuation::Ok => "ok",
            Actuation::Saturated => "saturated",
            Actuation::Relay => "relay",
            Actuation::Chattering => "chattering",
        }
    }

    /// The verdict of a name (`"ok"`, `"saturated"`, `"relay"`, `"chattering"`).
    pub fn from_name(s: &str) -> Option<Actuation> {
        [
            Actuation::Ok,
            Actuation::Saturated,
            Actuation::Relay,
            Actuation::Chattering,
        ]
        .into_iter()
        .find(|a| a.name() == s)
    }
}

/// The verdict with the figures it rests on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActuationVerdict {
    /// The verdict.
    pub verdict: Actuation,
    /// Share of samples whose command the actuator clipped (the larger of the saturated and
    /// the slew-limited shares).
    pub clipped_fraction: f64,
    /// Total variation of the applied `u` per second after `T0`, over the continuous run's
    /// (`None`: not assessed, because either run ended before `T0` or no reference was run).
    pub chattering_ratio: Option<f64>,
    /// The continuous run's total variation of `u` per second after `T0`.
    pub reference_variation: Option<f64>,
}

/// The ratio of two total variations; `0 / 0` is 1 (both flat), `v / 0` infinite.
fn ratio(v: f64, reference: f64) -> f64 {
    if reference > 0.0 {
        v / reference
    } else if v > 0.0 {
        f64::INFINITY
    } else {
        1.0
    }
}

/// The total variation of `u` per second after `T0` of a continuous run, when it completed
/// (a stopped reference says nothing about the design's smoothness).
pub fn reference_variation(continuous: &Trajectory) -> Option<f64> {
    if !continuous.completed() {
        return None;
    }
    continuous.metrics().u_total_variation
}

/// The verdict of a sampled run (`None` for a continuous one, and for a run stopped before its
/// first sample). `reference` is
/// [`reference_variation`] of the same design in continuous time, when it was run.
pub fn assess(
    run: &Trajectory,
    reference: Option<f64>,
    limits: &ActuationLimits,
) -> Option<ActuationVerdict> {
    let st = run.sampled?;
    // A run that stopped before its first sample commanded nothing: there is no verdict.
    if st.samples == 0 {
        return None;
    }
    let clipped = st.saturated_fraction().max(st.rate_limited_fraction());
    let chattering_ratio = match (run.metrics().u_total_variation, reference) {
        (Some(v), Some(r)) => Some(ratio(v, r)),
        _ => None,
    };
    let verdict = if clipped > limits.relay {
        Actuation::Relay
    } else if clipped > limits.max_saturation {
        Actuation::Saturated
    } else if chattering_ratio.is_some_and(|r| r > limits.max_chattering) {
        Actuation::Chattering
    } else {
        Actuation::Ok
    };
    Some(ActuationVerdict {
        verdict,
        clipped_fraction: clipped,
        chattering_ratio,
        reference_variation: reference,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_ratio_edges() {
        for a in [
            Actuation::Ok,
            Actuation::Saturated,
            Actuation::Relay,
            Actuation::Chattering,
        ] {
            assert_eq!(Actuation::from_name(a.name()), Some(a));
        }
        assert_eq!(Actuation::from_name("fine"), None);
        assert_eq!(ratio(0.0, 0.0), 1.0);
        assert_eq!(ratio(1.0, 0.0), f64::INFINITY);
        assert_eq!(ratio(6.0, 2.0), 3.0);
    }
}
