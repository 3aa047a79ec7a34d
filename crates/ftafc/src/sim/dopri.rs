//! Dormand–Prince 5(4) with step-size control (Hairer, Nørsett, Wanner, *Solving ODEs I*,
//! II.5): the explicit integrator of the plant between two samples of a sampled-data run
//! (docs/method.md §5b), where `u` is held constant and the plant alone is not stiff.
//!
//! Written here rather than taken from a crate because a sampled run restarts the integration
//! at every sample (the held `u` jumps): tens of millions of restarts per run at microsecond
//! periods. A one-step method over stack arrays restarts for free; the ODE crates at hand
//! (diffsol's `tsit45` among them) set up a problem and a solver state per start.

use crate::scalar::MAX_ORDER;

const MAXN: usize = MAX_ORDER;

const C: [f64; 7] = [0.0, 0.2, 0.3, 0.8, 8.0 / 9.0, 1.0, 1.0];
const A: [[f64; 6]; 7] = [
    [0.0; 6],
    [0.2, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [
        19372.0 / 6561.0,
        -25360.0 / 2187.0,
        64448.0 / 6561.0,
        -212.0 / 729.0,
        0.0,
        0.0,
    ],
    [
        9017.0 / 3168.0,
        -355.0 / 33.0,
        46732.0 / 5247.0,
        49.0 / 176.0,
        -5103.0 / 18656.0,
        0.0,
    ],
    [
        35.0 / 384.0,
        0.0,
        500.0 / 1113.0,
        125.0 / 192.0,
        -2187.0 / 6784.0,
        11.0 / 84.0,
    ],
];
/// Fifth-order weights minus the embedded fourth-order ones.
const E: [f64; 7] = [
    71.0 / 57600.0,
    0.0,
    -71.0 / 16695.0,
    71.0 / 1920.0,
    -17253.0 / 339200.0,
    22.0 / 525.0,
    -1.0 / 40.0,
];

/// Why a step could not be taken.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum StepError<F> {
    /// The right-hand side failed at a stage.
    Rhs(F),
    /// The step size fell below what `t` resolves.
    Underflow { h: f64 },
}

/// A fixed-capacity state vector of the plant.
pub(crate) type State = [f64; MAXN];

/// Dormand–Prince 5(4) over `n <= MAX_ORDER` components.
#[derive(Clone, Debug)]
pub(crate) struct Dopri {
    n: usize,
    rtol: f64,
    atol: f64,
    /// The step size to try next (carried from one interval to the next).
    pub h: f64,
    /// Accepted and rejected steps, right-hand side evaluations.
    pub accepted: usize,
    pub rejected: usize,
    pub evaluations: usize,
}

impl Dopri {
    pub fn new(n: usize, rtol: f64, atol: f64) -> Self {
        Dopri {
            n,
            rtol,
            atol,
            h: 0.0,
            accepted: 0,
            rejected: 0,
            evaluations: 0,
        }
    }

    /// One step of size `h` from `(t, y)` without error control: the new state and the error
    /// estimate (scaled RMS, `<= 1` passes).
    pub fn step<F, E>(&mut self, f: &mut F, t: f64, y: &State, h: f64) -> Result<(State, f64), E>
    where
        F: FnMut(f64, &State, &mut State) -> Result<(), E>,
    {
        let n = self.n;
        let mut k = [[0.0; MAXN]; 7];
        f(t, y, &mut k[0])?;
        let mut ys = [0.0; MAXN];
        for s in 1..7 {
            for i in 0..n {
                let mut acc = 0.0;
                for j in 0..s {
                    acc += A[s][j] * k[j][i];
                }
                ys[i] = y[i] + h * acc;
            }
            let mut ks = [0.0; MAXN];
            f(t + C[s] * h, &ys, &mut ks)?;
            k[s] = ks;
        }
        self.evaluations += 7;
        // The last stage is evaluated at the new point (y1 = ys of stage 7).
        let y1 = ys;
        let mut err = 0.0;
        for i in 0..n {
            let mut e = 0.0;
            for s in 0..7 {
                e += E[s] * k[s][i];
            }
            let sc = self.atol + self.rtol * y[i].abs().max(y1[i].abs());
            err += (h * e / sc).powi(2);
        }
        Ok((y1, (err / n as f64).sqrt()))
    }

    /// Advances from `(t, y)` to `t_end` exactly, by accepted steps; `on_step(t0, y0, t1, y1,
    /// h)` sees each accepted step and may stop the integration by returning `Err`.
    pub fn advance<F, G, E>(
        &mut self,
        f: &mut F,
        t: f64,
        y: &State,
        t_end: f64,
        on_step: &mut G,
    ) -> Result<State, StepError<E>>
    where
        F: FnMut(f64, &State, &mut State) -> Result<(), E>,
        G: FnMut(f64, &State, f64, &State) -> Result<(), E>,
    {
        let mut t = t;
        let mut y = *y;
        if self.h <= 0.0 || !self.h.is_finite() {
            self.h = t_end - t;
        }
        while t < t_end {
            let remaining = t_end - t;
            // Land on `t_end` exactly; stretch a step that would leave a sliver.
            let mut h = self.h.min(remaining);
            if remaining - h < 1e-3 * h {
                h = remaining;
            }
            if h <= 4.0 * f64::EPSILON * t.abs().max(1.0) && h < remaining {
                return Err(StepError::Underflow { h });
            }
            let (y1, err) = match self.step(f, t, &y, h) {
                Ok(r) => r,
                Err(e) => {
                    // A stage left the domain of the plant: retry smaller, as for a large error.
                    if h <= 4.0 * f64::EPSILON * t.abs().max(1.0) {
                        return Err(StepError::Rhs(e));
                    }
                    self.rejected += 1;
                    self.h = 0.25 * h;
                    continue;
                }
            };
            let fac = if err == 0.0 {
                5.0
            } else {
                (0.9 * err.powf(-0.2)).clamp(0.2, 5.0)
            };
            if err <= 1.0 && err.is_finite() {
                let t1 = if h == remaining { t_end } else { t + h };
                on_step(t, &y, t1, &y1).map_err(StepError::Rhs)?;
                self.accepted += 1;
                t = t1;
                y = y1;
                // Keep the step the error allows, not the one the interval cut short.
                if h == remaining && h < self.h {
                    self.h = self.h.max(h * fac);
                } else {
                    self.h = h * fac;
                }
            } else {
                self.rejected += 1;
                self.h = h * if err.is_finite() { fac.min(1.0) } else { 0.25 };
            }
        }
        Ok(y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `y' = -y`, `y'' = -y` as a pair: fifth order, and the tolerance is met.
    #[test]
    fn harmonic_oscillator_to_tolerance_and_order_five() {
        let mut f = |_t: f64, y: &State, dy: &mut State| -> Result<(), ()> {
            dy[0] = y[1];
            dy[1] = -y[0];
            Ok(())
        };
        let mut y0 = [0.0; MAXN];
        y0[0] = 1.0;
        let mut d = Dopri::new(2, 1e-10, 1e-12);
        let y = d
            .advance(&mut f, 0.0, &y0, 10.0, &mut |_, _, _, _| Ok(()))
            .unwrap();
        assert!((y[0] - 10f64.cos()).abs() < 1e-8, "{}", y[0]);
        assert!((y[1] + 10f64.sin()).abs() < 1e-8);
        // Fixed steps: halving h divides the error by about 2^5.
        let errs: Vec<f64> = [0.1f64, 0.05]
            .iter()
            .map(|&h| {
                let mut d = Dopri::new(2, 1.0, 1.0);
                let mut y = y0;
                let mut t = 0.0;
                for _ in 0..(1.0 / h).round() as usize {
                    y = d.step(&mut f, t, &y, h).unwrap().0;
                    t += h;
                }
                (y[0] - 1f64.cos()).abs()
            })
            .collect();
        let order = (errs[0] / errs[1]).log2();
        assert!((4.6..5.6).contains(&order), "order {order}");
    }

    #[test]
    fn lands_on_the_end_and_reports_steps() {
        let mut f = |t: f64, _y: &State, dy: &mut State| -> Result<(), ()> {
            dy[0] = t.cos();
            Ok(())
        };
        let mut d = Dopri::new(1, 1e-10, 1e-12);
        let mut last = 0.0;
        let y = d
            .advance(&mut f, 0.0, &[0.0; MAXN], 2.5, &mut |_, _, t1, _| {
                last = t1;
                Ok(())
            })
            .unwrap();
        assert_eq!(last, 2.5);
        assert!((y[0] - 2.5f64.sin()).abs() < 1e-9);
        assert!(d.accepted > 1);
    }
}
