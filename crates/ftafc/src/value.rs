//! Checks of single values that every layer makes (design constants, simulation options,
//! sampled-data settings, scenario keys): one definition, one message. The scenario layer
//! turns a failed check into a located error at the key.

use thiserror::Error;

/// A number as a message shows it: as written in decimal where that is short (`0.001`, `-1`,
/// `2.5`), in exponent form where the decimal would run to tens of digits (`1e300`, `5e-324`,
/// `1.7e308`), so that no message holds a 300-digit number.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Num(pub f64);

impl std::fmt::Display for Num {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // An exact zero prints as 0, never -0 (the controller's u(0) at rest on the reference).
        let v = if self.0 == 0.0 { 0.0 } else { self.0 };
        let a = v.abs();
        if v.is_finite() && (a >= 1e16 || (a != 0.0 && a < 1e-5)) {
            write!(f, "{v:e}")
        } else {
            write!(f, "{v}")
        }
    }
}

/// A TOML value as a message shows it ("got ..."): numbers as [`Num`] shows them (`1e300`, not
/// 301 digits), and anything longer than 60 characters cut there ([`Cut`]: a string or an
/// array of a million elements is not echoed whole).
pub struct Given<'a>(pub &'a toml::Value);

impl std::fmt::Display for Given<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = match self.0 {
            toml::Value::Float(x) => Num(*x).to_string(),
            other => other.to_string(),
        };
        Cut(&s, 60).fmt(f)
    }
}

/// Text from the user's input as a message shows it: `Cut(text, max)` is the text whole up to
/// `max` characters, else its first `max` with `...` and the count of the characters left out (a 100 000-character key or
/// variable name is not echoed whole).
pub struct Cut<'a>(pub &'a str, pub usize);

impl std::fmt::Display for Cut<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Cut(s, max) = *self;
        match s.char_indices().nth(max) {
            Some((i, _)) => write!(
                f,
                "{}... ({} more characters)",
                &s[..i],
                s[i..].chars().count()
            ),
            None => f.write_str(s),
        }
    }
}

/// `v` with `decimals` decimals (`3.333`), in exponent form with as many where fixed decimals
/// would run to tens of digits (`3.333e300`, from a `lambda` of 1e-300).
pub fn fixed(v: f64, decimals: usize) -> String {
    if v.is_finite() && v.abs() >= 1e9 {
        format!("{v:.decimals$e}")
    } else {
        format!("{v:.decimals$}")
    }
}

/// A value that must be a positive finite number and is not.
#[derive(Clone, Copy, Debug, PartialEq, Error)]
#[error("must be a positive finite number, got {}", Num(*.0))]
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
    fn a_given_value_is_short() {
        assert_eq!(Given(&toml::Value::Float(1e300)).to_string(), "1e300");
        assert_eq!(Given(&toml::Value::Float(2.5)).to_string(), "2.5");
        assert_eq!(Given(&toml::Value::Integer(-3)).to_string(), "-3");
        let long = Given(&toml::Value::String("é".repeat(100))).to_string();
        assert_eq!(
            long,
            format!("\"{}... (42 more characters)", "é".repeat(59))
        );
        assert_eq!(Cut("abc", 3).to_string(), "abc");
        assert_eq!(Cut("abcd", 3).to_string(), "abc... (1 more characters)");
    }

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
        assert_eq!(
            NotPositive(-1e300).to_string(),
            "must be a positive finite number, got -1e300"
        );
        for (v, s) in [
            (1e300, "1e300"),
            (5e-324, "5e-324"),
            (1.7e308, "1.7e308"),
            (0.001, "0.001"),
            (20.0, "20"),
            (1e-7, "1e-7"),
            (0.0, "0"),
            (-0.0, "0"),
        ] {
            assert_eq!(Num(v).to_string(), s);
        }
    }
}
