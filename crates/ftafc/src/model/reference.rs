//! Reference signals `y_d(t)` with their derivatives `y_d^(0..k)` (the controller needs
//! `k = n`).

/// A reference trajectory for the output `y = x_1`.
pub trait Reference {
    /// Writes `y_d^(j)(t)` for `j = 0..out.len()` into `out`.
    fn derivatives(&self, t: f64, out: &mut [f64]);

    /// `y_d^(0..n)(t)` in the first `n + 1` entries (the rest zero): what the controller of
    /// order `n` takes.
    fn jets(&self, t: f64, n: usize) -> [f64; crate::scalar::MAX_ORDER + 1] {
        let mut yd = [0.0; crate::scalar::MAX_ORDER + 1];
        self.derivatives(t, &mut yd[..n + 1]);
        yd
    }
}

/// `y_d = amplitude * cos(omega t + phase)`, derivatives in closed form. The paper's
/// references are `2 cos t` (Example 1) and `sin t = cos(t - pi/2)` (Example 2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sinusoid {
    /// Amplitude.
    pub amplitude: f64,
    /// Angular frequency (rad/s).
    pub omega: f64,
    /// Phase (rad).
    pub phase: f64,
}

impl Sinusoid {
    /// `a cos(w t)`.
    pub fn cos(amplitude: f64, omega: f64) -> Self {
        Sinusoid {
            amplitude,
            omega,
            phase: 0.0,
        }
    }
    /// `a sin(w t)`.
    pub fn sin(amplitude: f64, omega: f64) -> Self {
        Sinusoid {
            amplitude,
            omega,
            phase: -std::f64::consts::FRAC_PI_2,
        }
    }
}

impl Reference for Sinusoid {
    fn derivatives(&self, t: f64, out: &mut [f64]) {
        let arg = self.omega * t + self.phase;
        let (s, c) = arg.sin_cos();
        let mut scale = self.amplitude;
        for (j, o) in out.iter_mut().enumerate() {
            *o = scale
                * match j % 4 {
                    0 => c,
                    1 => -s,
                    2 => -c,
                    _ => s,
                };
            scale *= self.omega;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_is_shifted_cos() {
        let r = Sinusoid::sin(1.0, 1.0);
        let mut o = [0.0; 3];
        r.derivatives(0.3, &mut o);
        assert!((o[0] - 0.3f64.sin()).abs() < 1e-15);
        assert!((o[1] - 0.3f64.cos()).abs() < 1e-15);
        assert!((o[2] + 0.3f64.sin()).abs() < 1e-15);
    }
}

use crate::model::expr::{Expr, ExprError, Symbols};

/// A reference written as an expression in `t`; its derivatives come from automatic
/// differentiation (nested dual numbers), never from finite differences.
#[derive(Clone, Debug, PartialEq)]
pub struct ExprReference {
    expr: Expr,
}

impl ExprReference {
    /// Parses `y_d(t)`.
    pub fn new(src: &str, constants: &[(String, f64)]) -> Result<Self, ExprError> {
        let names = vec!["t".to_string()];
        let expr = Expr::parse(
            src,
            &Symbols {
                variables: &names,
                constants,
            },
        )?;
        Ok(ExprReference { expr })
    }

    /// The source text.
    pub fn source(&self) -> &str {
        self.expr.source()
    }

    /// The parsed expression.
    pub(crate) fn expr(&self) -> &Expr {
        &self.expr
    }
}

impl Reference for ExprReference {
    fn derivatives(&self, t: f64, out: &mut [f64]) {
        self.expr.time_derivatives(0, 1, t, out);
    }
}

/// Largest `|y_d^(j)|` for `j = 0..out.len()` over `[0, t_end]`, sampled at `samples + 1`
/// uniform points (the paper's `A_j`).
pub fn sup_derivatives<R: Reference>(r: &R, t_end: f64, samples: usize, out: &mut [f64]) {
    out.fill(0.0);
    let mut buf = [0.0; 8];
    let k = out.len().min(8);
    for s in 0..=samples {
        let t = t_end * s as f64 / samples as f64;
        r.derivatives(t, &mut buf[..k]);
        for j in 0..k {
            out[j] = out[j].max(buf[j].abs());
        }
    }
}

/// Any reference a scenario can give.
#[derive(Clone, Debug, PartialEq)]
pub enum ReferenceModel {
    /// A sinusoid in closed form.
    Sinusoid(Sinusoid),
    /// An expression in `t`.
    Expression(ExprReference),
}

impl Reference for ReferenceModel {
    fn derivatives(&self, t: f64, out: &mut [f64]) {
        match self {
            ReferenceModel::Sinusoid(s) => s.derivatives(t, out),
            ReferenceModel::Expression(e) => e.derivatives(t, out),
        }
    }
}
