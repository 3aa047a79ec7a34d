//! The evaluation entry points of [`Design`], one per question:
//!
//! | question | entry point | docs/method.md |
//! |---|---|---|
//! | the controller at a point: `u`, `alpha_i`, `z_i`, `e`, `thetahat'`, `zeta'` | [`Design::evaluate`] | §4, §6 |
//! | the same over any scalar (exact derivatives by dual numbers) | [`Design::evaluate_generic`] | §4, §6 |
//! | the same from error coordinates `(x_1, z_2..z_n)`, with every `grad alpha_m` | [`Design::evaluate_error_generic`] | §5a |
//! | the virtual controls alone, with every admissibility check | [`Design::virtual_controls`] | §5 |
//! | one `alpha_m` as a function of its signals, and its gradient | [`Design::virtual_control`], [`Design::virtual_control_gradient`] | §8 |
//! | whether the initial point is admissible | [`Design::check_initial`] | §7 |
//!
//! Each goes by the evaluation engine's tape where the design uses it ([`Design::tape`]) and
//! by nested dual numbers (the reference path) otherwise; the simulation's own fast paths over
//! `f64` and first-order duals are crate-internal.

use super::*;

/// The lowest order [`Evaluator::Auto`] evaluates by the engine.
pub const ENGINE_FROM: usize = 3;

impl Design {
    /// Evaluates the controller at time `t` (docs/method.md §4, §6) for plant state `x`
    /// (`n` entries), reference derivatives `yd = y_d^(0..n)` (`n + 1` entries) and the
    /// adaptive state. Returns `u`, every `alpha_i`, `z_i`, `e`, `mu^(0..n)`, `thetahat'` and
    /// `zeta'`, or the [`Fault`] that makes the point inadmissible.
    ///
    /// Allocation: by the evaluation engine (from order [`ENGINE_FROM`], or at every order with
    /// [`Evaluator::Engine`]) the tape is recorded at the design's first evaluation, and the
    /// values go through a per-thread scratch buffer that grows when a thread first evaluates
    /// a tape larger than any before it, and is reused after. By nested dual numbers nothing is
    /// allocated for `n <= 3`; for `n >= 4` they may need a larger stack, which is then
    /// allocated for the call.
    pub fn evaluate(
        &self,
        t: f64,
        x: &[f64],
        yd: &[f64],
        state: &ControllerState,
    ) -> Result<ControllerOutput, Fault> {
        self.evaluate_in(t, x, yd, state.theta(), state.zeta)
    }

    /// The tape of the evaluation engine ([`crate::controller::engine`]) if this design's values
    /// are evaluated by it: always with [`Evaluator::Engine`], from order [`ENGINE_FROM`] on with
    /// [`Evaluator::Auto`], never with [`Evaluator::Nested`]. Recorded on first use.
    pub fn tape(&self) -> Option<&Tape> {
        self.tape_for(0)
    }

    /// The tape for an evaluation carrying `k` tangent directions: as [`Design::tape`] for
    /// values (`k = 0`); with [`Evaluator::Auto`] derivatives (the closed-loop Jacobian, input
    /// gains) go by the engine at every order, where it is faster than the nested numbers from
    /// `n = 2` on (the Jacobian of order 2: 2.8 against 8.4 us).
    pub(super) fn tape_for(&self, k: usize) -> Option<&Tape> {
        let engine = match self.evaluator {
            Evaluator::Nested => false,
            Evaluator::Engine => true,
            Evaluator::Auto => k > 0 || self.n >= ENGINE_FROM,
        };
        if engine { self.engine.get(self) } else { None }
    }

    /// [`Design::evaluate`] over `f64` or a first-order dual number, by the evaluation engine
    /// where the design uses it ([`Design::tape`]) and by nested dual numbers otherwise.
    pub(crate) fn evaluate_in<T: Tangent>(
        &self,
        t: f64,
        x: &[T],
        yd: &[f64],
        theta: &[T],
        zeta: T,
    ) -> Result<Evaluation<T>, Fault> {
        let Some(tape) = self.tape_for(T::K) else {
            return self.evaluate_generic(t, x, yd, theta, zeta);
        };
        let clock = self.clock(t, yd)?;
        self.check_inputs(x, self.n, theta, zeta)?;
        let (mut o, mut xs) = (StepOut::zero(), [T::from(0.0); MAXN]);
        let yd = &clock.yd[..self.n + 1];
        tape.run(
            Leaves::State(x),
            yd,
            &clock.mu,
            theta,
            None,
            &mut o,
            &mut xs,
        )?;
        let mut ev = Evaluation::zero(self.n);
        self.finish(&o, clock.mu, zeta, &mut ev)?;
        Ok(ev)
    }

    /// [`Design::evaluate`] over any scalar by nested dual numbers (the reference path): with
    /// dual numbers in `x`, `theta` and `zeta` it yields exact derivatives of the controller
    /// outputs (the closed-loop Jacobian).
    pub fn evaluate_generic<D: Scalar>(
        &self,
        t: f64,
        x: &[D],
        yd: &[f64],
        theta: &[D],
        zeta: D,
    ) -> Result<Evaluation<D>, Fault> {
        let n = self.n;
        let clock = self.clock(t, yd)?;
        let s = self.signals(&clock, x, n, theta, zeta)?;
        let mut o = StepOut::zero();
        on_stack::<D, _>(n, || match n {
            2 => level2(self, &s, &mut o),
            3 => level3(self, &s, &mut o),
            4 => level4(self, &s, &mut o),
            5 => level5(self, &s, &mut o),
            _ => unreachable!("the builder admits 2 <= n <= MAX_ORDER"),
        })?;
        let mut ev = Evaluation::zero(n);
        self.finish(&o, clock.mu, zeta, &mut ev)?;
        Ok(ev)
    }

    /// The controller from the error coordinates of docs/method.md §5a: the states are rebuilt in order,
    /// `x_1 = x1`, `x_i = alpha_{i-1}(x_1..x_{i-1}, ...) + z_i` (`z = [z_2..z_n]`), and the
    /// controller is evaluated there. The result also holds the exact gradient of every
    /// `alpha_m`, from which [`ErrorEvaluation::alpha_dot`] forms `alpha_m'`.
    pub fn evaluate_error_generic<D: Scalar>(
        &self,
        t: f64,
        x1: D,
        z: &[D],
        yd: &[f64],
        theta: &[D],
        zeta: D,
    ) -> Result<ErrorEvaluation<D>, Fault> {
        let clock = self.clock(t, yd)?;
        let mut out = ErrorEvaluation::zero(self.n);
        self.evaluate_error_with(
            rebuild_fn::<D>(self.n),
            &clock,
            x1,
            z,
            theta,
            zeta,
            &mut out,
        )?;
        Ok(out)
    }

    /// [`Design::evaluate_error_generic`] over `f64` or a first-order dual number at the instant
    /// `clock`, into `out`: by the evaluation engine where the design uses it
    /// ([`Design::tape`]), else by `rebuild` (the nested recursion of the design's order, given
    /// explicitly so that a caller over a wide dual number instantiates only that order).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn evaluate_error_in<T: Tangent>(
        &self,
        rebuild: Rebuild<T>,
        clock: &Clock,
        x1: T,
        z: &[T],
        theta: &[T],
        zeta: T,
        out: &mut ErrorEvaluation<T>,
    ) -> Result<(), Fault> {
        let Some(tape) = self.tape_for(T::K) else {
            return self.evaluate_error_with(rebuild, clock, x1, z, theta, zeta, out);
        };
        let zz = self.check_errors(z)?;
        self.check_inputs(&[x1], 1, theta, zeta)?;
        let yd = &clock.yd[..self.n + 1];
        let mut o = StepOut::zero();
        tape.run(
            Leaves::Error(x1, &zz),
            yd,
            &clock.mu,
            theta,
            Some(&mut out.grads),
            &mut o,
            &mut out.x,
        )?;
        out.yd = clock.yd;
        self.finish(&o, clock.mu, zeta, &mut out.ev)
    }

    /// Checks the errors `z = [z_2..z_n]` of an error-coordinate evaluation and lays them out
    /// as `[_, z_2..z_n]`.
    pub(super) fn check_errors<D: Scalar>(&self, z: &[D]) -> Result<[D; MAXN], Fault> {
        let n = self.n;
        if z.len() != n - 1 {
            return Err(Fault::Length {
                what: "z",
                expected: n - 1,
                got: z.len(),
            });
        }
        if z.iter().any(|v| !v.re().is_finite()) {
            return Err(Fault::NonFinite { what: "z" });
        }
        let mut zz = [D::from(0.0); MAXN];
        zz[1..n].copy_from_slice(z);
        Ok(zz)
    }

    /// [`Design::evaluate_error_generic`] by nested dual numbers, with the recursion of the
    /// design's order given explicitly.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn evaluate_error_with<D: Scalar>(
        &self,
        rebuild: Rebuild<D>,
        clock: &Clock,
        x1: D,
        z: &[D],
        theta: &[D],
        zeta: D,
        out: &mut ErrorEvaluation<D>,
    ) -> Result<(), Fault> {
        let n = self.n;
        let zz = self.check_errors(z)?;
        let mut s = self.signals(clock, &[x1], 1, theta, zeta)?;
        let mut o = StepOut::zero();
        on_stack::<D, _>(n, || rebuild(self, &mut s, &zz, &mut out.grads, &mut o))?;
        out.x[..n].copy_from_slice(&s.x[..n]);
        out.yd = clock.yd;
        self.finish(&o, clock.mu, zeta, &mut out.ev)
    }

    /// The signals of time at `t` (`y_d^(0..n)`, `yd`, checked, and `mu^(0..n)(t)`).
    pub(crate) fn clock(&self, t: f64, yd: &[f64]) -> Result<Clock, Fault> {
        let n = self.n;
        if yd.len() != n + 1 {
            return Err(Fault::Length {
                what: "yd",
                expected: n + 1,
                got: yd.len(),
            });
        }
        if yd.iter().any(|v| !v.is_finite()) {
            return Err(Fault::NonFinite { what: "reference" });
        }
        if !t.is_finite() {
            return Err(Fault::NonFinite { what: "t" });
        }
        let mut c = Clock {
            t,
            yd: [0.0; MAXN + 1],
            mu: [0.0; MAXN + 1],
        };
        c.yd[..n + 1].copy_from_slice(yd);
        self.performance
            .derivatives_from(self.mu_base, t, &mut c.mu[..n + 1]);
        Ok(c)
    }

    /// Checks the state inputs of an evaluation (lengths, finiteness, `|x_i| < k_ci`); `x`
    /// may hold only the leading `nx` states (the rest are rebuilt by the caller).
    pub(super) fn check_inputs<D: Scalar>(
        &self,
        x: &[D],
        nx: usize,
        theta: &[D],
        zeta: D,
    ) -> Result<(), Fault> {
        let n = self.n;
        for (what, got, expected) in [("x", x.len(), nx), ("theta", theta.len(), n)] {
            if got != expected {
                return Err(Fault::Length {
                    what,
                    expected,
                    got,
                });
            }
        }
        if x.iter().any(|v| !v.re().is_finite()) {
            return Err(Fault::NonFinite { what: "x" });
        }
        if theta.iter().any(|v| !v.re().is_finite()) || !zeta.re().is_finite() {
            return Err(Fault::NonFinite {
                what: "adaptive state",
            });
        }
        for (i, &xi) in x.iter().enumerate() {
            if !(xi.re().abs() < self.k_c[i]) {
                return Err(Fault::StateConstraint {
                    index: i + 1,
                    value: xi.re(),
                    bound: self.k_c[i],
                });
            }
        }
        Ok(())
    }

    /// [`Design::check_inputs`] and the signals laid out for the nested recursion.
    pub(super) fn signals<D: Scalar>(
        &self,
        clock: &Clock,
        x: &[D],
        nx: usize,
        theta: &[D],
        zeta: D,
    ) -> Result<Signals<D>, Fault> {
        let n = self.n;
        self.check_inputs(x, nx, theta, zeta)?;
        let mut s = Signals::splat(D::from(0.0));
        s.x[..x.len()].copy_from_slice(x);
        s.th[..n].copy_from_slice(theta);
        for j in 0..=n {
            s.yd[j] = D::from(clock.yd[j]);
            s.mu[j] = D::from(clock.mu[j]);
        }
        Ok(s)
    }

    /// The last step's `B_n` turned into `u` by the control direction (docs/method.md §4, §6).
    pub(super) fn finish<D: Scalar>(
        &self,
        o: &StepOut<D>,
        mu: [f64; MAXN + 1],
        zeta: D,
        ev: &mut Evaluation<D>,
    ) -> Result<(), Fault> {
        let n = self.n;
        let zero = D::from(0.0);
        let b = -o.alpha[n - 1];
        let (u, zeta_dot, nu) = match self.direction {
            Direction::Positive => (-b, zero, zero),
            Direction::Negative => (b, zero, zero),
            Direction::Unknown => {
                let limit = nussbaum::max_abs_zeta();
                if zeta.re().abs() > limit {
                    return Err(Fault::NussbaumOverflow {
                        zeta: zeta.re(),
                        limit,
                    });
                }
                let nz = nussbaum::gain(zeta);
                (nz * b, o.kz * b, nz)
            }
        };
        *ev = Evaluation {
            n,
            u,
            b_n: b,
            e: o.e,
            zeta_dot,
            nussbaum: nu,
            alpha: o.alpha,
            z: o.z,
            theta_dot: o.theta_dot,
            mu,
            k_zn: o.kz,
        };
        ev.alpha[n - 1] = zero;
        if !u.re().is_finite() {
            return Err(Fault::NonFinite { what: "u" });
        }
        if ev.theta_dot().iter().any(|v| !v.re().is_finite()) || !zeta_dot.re().is_finite() {
            return Err(Fault::NonFinite {
                what: "adaptive law",
            });
        }
        Ok(())
    }

    /// The initial-point checks of docs/method.md §7: `|x_i(0)| < k_ci`, `|z1(0)| < mu(0)`,
    /// `|alpha_{i-1}(0)| < k_ci`, and a finite controller output. `yd0 = y_d^(0..n)(0)`.
    pub fn check_initial(
        &self,
        x0: &[f64],
        yd0: &[f64],
        state: &ControllerState,
    ) -> Result<ControllerOutput, DesignError> {
        crate::controller::design::check_vec("initial_state", x0, self.n, false)?;
        if state.theta().len() != self.n {
            return Err(DesignError::Length {
                name: "theta0",
                expected: self.n,
                got: state.theta().len(),
            });
        }
        use crate::controller::design::rule;
        rule::initial_state(x0, &self.k_c)?;
        let p = &self.performance;
        rule::initial_funnel(x0[0] - yd0[0], p.mu0, p.mu_t0)?;
        match self.evaluate(0.0, x0, yd0, state) {
            Ok(o) => Ok(o),
            Err(Fault::FunnelExit { z1, mu }) => {
                Err(DesignError::InitialFunnel { z1: z1.abs(), mu })
            }
            Err(Fault::VirtualControl {
                index,
                value,
                bound,
            }) => Err(DesignError::InitialVirtualControl {
                index,
                next: index + 1,
                value: value.abs(),
                bound,
            }),
            Err(f) => Err(DesignError::InitialEvaluation(f)),
        }
    }

    pub(super) fn check_signals(&self, m: usize, v: &[f64]) -> Result<(), Fault> {
        if m == 0 || m >= self.n {
            return Err(Fault::Length {
                what: "virtual control index",
                expected: self.n - 1,
                got: m,
            });
        }
        if v.len() != signal_count(m) {
            return Err(Fault::Length {
                what: "signals",
                expected: signal_count(m),
                got: v.len(),
            });
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Err(Fault::NonFinite { what: "signals" });
        }
        Ok(())
    }

    /// The virtual controls `alpha_1..alpha_{n-1}` and the transformed error `e` at time `t`,
    /// plant state `x` and adaptive parameters `theta`, with every admissibility check of a
    /// full evaluation there (docs/method.md §5): `|x_i| < k_ci`, `|z1| < mu`,
    /// `|alpha_{i-1}| < k_ci`. It runs the recursion to step `n - 1` in `f64` only, without
    /// the derivatives the last step needs: what a simulation checks at the true state of a
    /// sampled run between the board's own evaluations.
    pub fn virtual_controls(
        &self,
        t: f64,
        x: &[f64],
        yd: &[f64],
        theta: &[f64],
    ) -> Result<(f64, [f64; MAXN]), Fault> {
        let n = self.n;
        let clock = self.clock(t, yd)?;
        let s = self.signals(&clock, x, n, theta, 0.0)?;
        let mut o = StepOut::zero();
        let m = n - 1;
        on_stack::<f64, _>(m, || match m {
            1 => level1(self, &s, &mut o),
            2 => level2(self, &s, &mut o),
            3 => level3(self, &s, &mut o),
            4 => level4(self, &s, &mut o),
            _ => unreachable!("the builder admits 2 <= n <= MAX_ORDER"),
        })?;
        Guard::State(n).check(x[n - 1], self.k_c[n - 1])?;
        Guard::VirtualControl(m).check(o.alpha[m - 1], self.k_c[n - 1])?;
        let mut alpha = [0.0; MAXN];
        alpha[..m].copy_from_slice(&o.alpha[..m]);
        Ok((o.e, alpha))
    }

    /// The virtual control `alpha_m` (`1 <= m < n`) as a function of its signals, laid out as
    /// `v = [x_1..x_m, y_d^(0..m), mu^(0..m), thetahat_1..thetahat_m]` (`4m + 2` values).
    /// This is the function whose supremum the feasibility check bounds (docs/method.md §8).
    pub fn virtual_control(&self, m: usize, v: &[f64]) -> Result<f64, Fault> {
        self.check_signals(m, v)?;
        let s = signals_from_slice(m, v);
        let mut o = StepOut::zero();
        on_stack::<f64, _>(m, || match m {
            1 => level1(self, &s, &mut o),
            2 => level2(self, &s, &mut o),
            3 => level3(self, &s, &mut o),
            4 => level4(self, &s, &mut o),
            _ => unreachable!("m < n <= MAX_ORDER"),
        })?;
        Ok(o.alpha[m - 1])
    }

    /// `alpha_m` and its exact gradient with respect to the signals of
    /// [`Design::virtual_control`], as the recursion computes it for step `m + 1`.
    pub fn virtual_control_gradient(&self, m: usize, v: &[f64]) -> Result<(f64, Vec<f64>), Fault> {
        self.check_signals(m, v)?;
        let s = signals_from_slice(m, v);
        // The gradient of alpha_m nests as deep as order m + 1.
        let mut lower = Lower::zero();
        let l = &mut lower;
        on_stack::<f64, _>(m + 1, || match m {
            1 => lift::<f64, DualSVec<f64, 6>>(self, 1, &s, level1, l),
            2 => lift::<f64, DualSVec<f64, 10>>(self, 2, &s, level2, l),
            3 => lift::<f64, DualSVec<f64, 14>>(self, 3, &s, level3, l),
            4 => lift::<f64, DualSVec<f64, 18>>(self, 4, &s, level4, l),
            _ => unreachable!("m < n <= MAX_ORDER"),
        })?;
        Ok((
            lower.out.alpha[m - 1],
            lower.grad[..signal_count(m)].to_vec(),
        ))
    }
}
