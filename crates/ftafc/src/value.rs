//! Checks of single values that every layer makes (design constants, simulation options,
//! sampled-data settings, scenario keys): one definition, one message. The scenario layer
//! turns a failed check into a located error at the key.

use thiserror::Error;

/// A value that must be a positive finite number and is not.
#[derive(Clone, Copy, Debug, PartialEq, Error)]
#[error("must be a positive finite number, got {0}")]
pub struct NotPositive(pub f64);

/// `v`, if it is a positive finite number.
pub fn positive(v: f64) -> Result<f64, NotPositive> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(NotPositive(v))
    }
}

/// Whether `v` is a positive finite number (NaN is not).
pub fn is_positive(v: f64) -> bool {
    positive(v).is_ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn positive_finite_only() {
        assert_eq!(positive(2.5), Ok(2.5));
        for v in [0.0, -1.0, f64::NAN, f64::INFINITY, -0.0] {
            assert!(positive(v).is_err(), "{v}");
        }
        assert_eq!(
            NotPositive(-1.0).to_string(),
            "must be a positive finite number, got -1"
        );
    }
}
