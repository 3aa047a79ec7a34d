//! The controller as it runs on a board (docs/method.md §5b), as a state machine: at each
//! sample `t_k` it takes the measured state, evaluates the controller with its adaptive state
//! `(thetahat_k, zeta_k)`, passes the command through the actuator's slew limit and saturation
//! (and a one-sample computation delay), and advances `thetahat` and `zeta` by forward Euler:
//!
//! ```text
//! u_k            = controller(t_k, xm_k, thetahat_k, zeta_k)
//! v_k            = sat(rate(u_k))                  |v_k - v_{k-1}| <= u_rate Ts, v_{-1} = 0
//! output         = v_k, or v_{k-1} with a one-sample delay (0 at the first sample)
//! thetahat_{k+1} = thetahat_k + Ts thetahat'_k,   zeta_{k+1} = zeta_k + Ts zeta'_k
//! ```
//!
//! The sampled-data simulator ([`crate::sim::closed_loop`]) drives this type, and the C code
//! and FMUs of `ftafc export` are generated to do exactly what [`Board::step`] does, so the
//! board's behaviour is written once. No allocation after [`Board::new`], no I/O.

use crate::controller::design::{Design, Direction, Evaluator};
use crate::controller::{ControllerState, Evaluation, Fault};
use crate::reference::Reference;
use crate::scalar::MAX_ORDER;
use crate::sim::implementation::{Delay, Implementation};

const MAXN: usize = MAX_ORDER;

/// What one sample of the board produced.
#[derive(Clone, Copy, Debug)]
pub struct BoardStep {
    /// The value the actuator applies from this sample to the next.
    pub u: f64,
    /// The controller's command `u_k` before the actuator's limits.
    pub u_cmd: f64,
    /// The command was clipped by `u_min` / `u_max`.
    pub saturated: bool,
    /// The command was clipped by the slew limit.
    pub rate_limited: bool,
    /// The controller's outputs at the sample (with the adaptive state it used).
    pub evaluation: Evaluation<f64>,
}

/// The registers of a board between samples: its adaptive state and its actuator memory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoardState {
    /// `thetahat_k` (the first `n` entries).
    pub theta: [f64; MAXN],
    /// `zeta_k` (unused for a known direction).
    pub zeta: f64,
    /// The actuator's last output `v_{k-1}` (0 before the first sample).
    pub last_v: f64,
    /// With a one-sample delay, the value to apply at the next sample.
    pub pending: f64,
    /// Samples taken.
    pub samples: u64,
}

/// The controller on a board: a design, its reference, the `[implementation]` settings that
/// the board itself applies (period, actuator limits, delay) and the adaptive state.
///
/// With the default [`Evaluator::Auto`] the board evaluates the controller by the engine's
/// tape at every order: that is the computation the exported C performs, operation for
/// operation, so a run of the simulator and a loop around the generated code take the same
/// values (the nested path agrees only to rounding, which a sensitive loop amplifies).
#[derive(Clone, Debug)]
pub struct Board<'a, R: Reference> {
    design: std::borrow::Cow<'a, Design>,
    reference: &'a R,
    imp: &'a Implementation,
    initial: ControllerState,
    state: BoardState,
}

impl<'a, R: Reference> Board<'a, R> {
    /// A board at rest with the adaptive state `initial` (`thetahat(0)`, `zeta(0)`).
    pub fn new(
        design: &'a Design,
        reference: &'a R,
        imp: &'a Implementation,
        initial: ControllerState,
    ) -> Self {
        // Borrowed when the design already names its evaluator (its recorded tape is then
        // shared with every board built from it), a copy for the engine otherwise.
        let design = match design.evaluator() {
            Evaluator::Auto => std::borrow::Cow::Owned(design.with_evaluator(Evaluator::Engine)),
            _ => std::borrow::Cow::Borrowed(design),
        };
        Board {
            design,
            reference,
            imp,
            initial,
            state: Self::rest(&initial),
        }
    }

    fn rest(initial: &ControllerState) -> BoardState {
        let mut theta = [0.0; MAXN];
        theta[..initial.theta().len()].copy_from_slice(initial.theta());
        BoardState {
            theta,
            zeta: initial.zeta,
            last_v: 0.0,
            pending: 0.0,
            samples: 0,
        }
    }

    /// Back to the state of [`Board::new`].
    pub fn reset(&mut self) {
        self.state = Self::rest(&self.initial);
    }

    /// The registers now (before the next sample).
    pub fn state(&self) -> &BoardState {
        &self.state
    }

    /// Puts the board in `state` (registers saved from an earlier [`Board::state`]), so that a
    /// caller holding the state itself (a discrete-time system of another tool) steps the same
    /// board.
    pub fn set_state(&mut self, state: BoardState) {
        self.state = state;
    }

    /// The design.
    pub fn design(&self) -> &Design {
        &self.design
    }

    /// One sample at `t` from the measured state `xm` (`n` entries), `y_d^(0..n)(t)` from the
    /// board's reference.
    pub fn step(&mut self, t: f64, xm: &[f64]) -> Result<BoardStep, Fault> {
        let n = self.design.order();
        let yd = self.reference.jets(t, n);
        self.step_with(t, xm, &yd[..n + 1])
    }

    /// [`Board::step`] with `y_d^(0..n)(t)` given (a reference read from an input). On a
    /// fault the registers are left as they were.
    pub fn step_with(&mut self, t: f64, xm: &[f64], yd: &[f64]) -> Result<BoardStep, Fault> {
        let n = self.design.order();
        let s = &self.state;
        let ev =
            self.design
                .evaluate(t, xm, yd, &ControllerState::from_raw(&s.theta[..n], s.zeta))?;
        let ts = self.imp.sample_time;
        let mut theta = s.theta;
        for i in 0..n {
            theta[i] += ts * ev.theta_dot()[i];
        }
        let mut zeta = s.zeta;
        if self.design.direction() == Direction::Unknown {
            zeta += ts * ev.zeta_dot;
        }
        if theta[..n].iter().any(|v| !v.is_finite()) || !zeta.is_finite() {
            return Err(Fault::NonFinite {
                what: "adaptive law",
            });
        }
        let u_cmd = ev.u;
        let mut v = u_cmd;
        let mut rate_limited = false;
        if let Some(r) = self.imp.u_rate {
            let lim = r * ts;
            let c = v.clamp(s.last_v - lim, s.last_v + lim);
            rate_limited = c != v;
            v = c;
        }
        let sat = self.imp.saturate(v);
        let saturated = sat != v;
        v = sat;
        let (u, pending) = match self.imp.delay {
            Delay::None => (v, s.pending),
            Delay::OneSample => (s.pending, v),
        };
        self.state = BoardState {
            theta,
            zeta,
            last_v: v,
            pending,
            samples: s.samples + 1,
        };
        Ok(BoardStep {
            u,
            u_cmd,
            saturated,
            rate_limited,
            evaluation: ev,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::Sinusoid;

    #[test]
    fn a_board_limits_delays_and_integrates_as_documented() {
        let d = crate::scenario::paper::example_1().design;
        let r = Sinusoid::cos(2.0, 1.0);
        let mut imp = Implementation::new(1e-3);
        imp.u_max = Some(5.0);
        imp.u_min = Some(-5.0);
        imp.u_rate = Some(2000.0);
        imp.delay = Delay::OneSample;
        let st = ControllerState::new(&[0.2, 0.2], 0.0).unwrap();
        let mut b = Board::new(&d, &r, &imp, st);
        let x = [2.5, 0.1];
        let first = b.step(0.0, &x).unwrap();
        let ev = d
            .with_evaluator(Evaluator::Engine)
            .evaluate(0.0, &x, &[2.0, 0.0, -2.0], &st)
            .expect("Example 1 starts admissible");
        assert_eq!(first.u_cmd, ev.u);
        // Delayed: nothing applied at the first sample; the command is slew limited to 2.
        assert_eq!(first.u, 0.0);
        assert!(first.rate_limited && ev.u.abs() > 2.0);
        assert_eq!(b.state().last_v, 2.0 * ev.u.signum());
        assert_eq!(b.state().theta[0], 0.2 + 1e-3 * ev.theta_dot()[0]);
        let second = b.step(1e-3, &x).unwrap();
        assert_eq!(second.u, 2.0 * ev.u.signum());
        b.reset();
        assert_eq!(b.state().samples, 0);
        assert_eq!(b.step(0.0, &x).unwrap().u_cmd, first.u_cmd);
        // A fault leaves the registers as they were.
        let before = *b.state();
        assert!(matches!(
            b.step(2e-3, &[9.0, 0.1]),
            Err(Fault::StateConstraint { index: 1, .. })
        ));
        assert_eq!(*b.state(), before);
    }
}
