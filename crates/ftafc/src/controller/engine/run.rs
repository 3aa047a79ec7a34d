//! The interpreter: one pass over the tape's instructions in `f64`, in the runs of one op of
//! the tape's [`Schedule`], with `K` forward tangent directions carried beside the values where
//! the scalar has them ([`Tangent`]), the admissibility checks replayed after the pass, and (in
//! tests) the rounding bound of every output.

use super::*;

/// Where the states `x_2..x_n` come from in an evaluation.
#[derive(Clone, Copy)]
pub(crate) enum Leaves<'a, T> {
    /// Plant coordinates: `x_1..x_n` given.
    State(&'a [T]),
    /// Error coordinates (docs/method.md §5a): `x_1` and `z_2..z_n` given (`z[i - 1]` is `z_i`, `z[0]`
    /// unused).
    Error(T, &'a [T; MAXN]),
}

/// The scalars the engine evaluates over: `f64`, and first-order dual numbers whose tangent is
/// carried by the forward pass.
pub trait Tangent: Scalar {
    /// Number of tangent directions.
    const K: usize;
    /// The tangent of the number, written into `out` (`K` entries).
    fn tangent(&self, out: &mut [f64]);
    /// A number from its value and tangent.
    fn build(re: f64, tangent: &[f64]) -> Self;
}

impl Tangent for f64 {
    const K: usize = 0;
    fn tangent(&self, _: &mut [f64]) {}
    fn build(re: f64, _: &[f64]) -> Self {
        re
    }
}

impl Tangent for Dual64 {
    const K: usize = 1;
    fn tangent(&self, out: &mut [f64]) {
        out[0] = self.eps;
    }
    fn build(re: f64, t: &[f64]) -> Self {
        Dual64::new(re, t[0])
    }
}

impl<const K: usize> Tangent for DualSVec<f64, K> {
    const K: usize = K;
    fn tangent(&self, out: &mut [f64]) {
        match &self.eps.0 {
            Some(g) => out[..K].copy_from_slice(g.as_slice()),
            None => out[..K].fill(0.0),
        }
    }
    fn build(re: f64, t: &[f64]) -> Self {
        if t.iter().all(|&v| v == 0.0) {
            return DualSVec::from_re(re);
        }
        let mut d = DualSVec::from_re(re);
        d.eps = num_dual::Derivative::some(nalgebra::SVector::<f64, K>::from_column_slice(t));
        d
    }
}

/// The terms of each fuzzy factor `r_d` last computed in a pass: at which operand (its bits)
/// and `r_d^(0..)` there. Every [`Op::Fuzzy`] of a dimension has the same operand (the state
/// `x_d`), so one call of [`FuzzyBasis::factor_series`] per dimension serves the value and every
/// derivative, with the one more a tangent needs where the pass carries tangents.
pub(super) struct FuzzyMemo {
    at: [Option<u64>; MAXN],
    terms: [[f64; MAX_SERIES]; MAXN],
    /// 1 in a pass that differentiates the ops (tangents, adjoints), else 0.
    extra: usize,
}

impl FuzzyMemo {
    pub(super) fn new(derivatives: bool) -> Self {
        FuzzyMemo {
            at: [None; MAXN],
            terms: [[0.0; MAX_SERIES]; MAXN],
            extra: usize::from(derivatives),
        }
    }

    /// `r_d^(j)(a)` for the instruction parameter `k` ([`fuzzy_dj`]).
    #[inline]
    pub(super) fn term(&mut self, tape: &Tape, k: u8, extra: usize, a: f64) -> f64 {
        let (d, j) = fuzzy_dj(k);
        if self.at[d] != Some(a.to_bits()) {
            tape.fuzzy
                .factor_series(d, a, &mut self.terms[d][..tape.fuzzy_terms[d] + self.extra]);
            self.at[d] = Some(a.to_bits());
        }
        self.terms[d][j + extra]
    }
}

thread_local! {
    /// Scratch of the last tape evaluated on this thread: its id, the values and the tangents.
    static SCRATCH: RefCell<(u64, Vec<f64>, Vec<f64>)> = const { RefCell::new((0, Vec::new(), Vec::new())) };
}

impl Tape {
    /// Evaluates the recursion at the leaves, `y_d^(0..n)` and `mu^(0..n)`, with thetahat
    /// `th`; in the scalar `T` (its tangents carried forward), writing the outputs into `o`,
    /// the states (rebuilt ones in error coordinates) into `x` and the gradient of every
    /// `alpha_m` into `grads` if given. Returns the first failed check in the order of the
    /// recursion, as the reference path does.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn run<T: Tangent>(
        &self,
        leaves: Leaves<'_, T>,
        yd: &[f64],
        mu: &[f64],
        th: &[T],
        grads: Option<&mut [[T; MAXV]; MAXN]>,
        o: &mut StepOut<T>,
        x: &mut [T; MAXN],
    ) -> Result<(), Fault> {
        SCRATCH.with(|cell| {
            let mut scratch = cell.borrow_mut();
            let (owner, vals, tans) = &mut *scratch;
            let k = T::K;
            if *owner != self.id || vals.len() != self.slots || tans.len() != self.slots * k {
                *owner = self.id;
                vals.clear();
                vals.resize(self.slots, 0.0);
                tans.clear();
                tans.resize(self.slots * k, 0.0);
                // The constants' slots: no instruction or input writes them, so they hold for
                // every later pass of this tape on this scratch.
                self.write_consts(vals);
            }
            // The number of directions as a constant of the pass, so its loops unroll.
            macro_rules! directions {
                ($($k:literal),+) => {
                    match T::K {
                        $($k => self.pass::<T, $k>(leaves, yd, mu, th, vals, tans),)+
                        k => unreachable!("{k} tangent directions: at most 2 MAX_ORDER + 1"),
                    }
                };
            }
            directions!(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11);
            for &(g, a, b) in &self.guards {
                g.check(vals[a as usize], vals[b as usize])?;
            }
            let get = |s: u32| {
                T::build(
                    vals[s as usize],
                    &tans[s as usize * k..(s as usize + 1) * k],
                )
            };
            let n = self.n;
            *o = StepOut::zero();
            o.kz = get(self.out.kz);
            o.e = get(self.out.e);
            for i in 0..n {
                o.alpha[i] = get(self.out.alpha[i]);
                o.z[i] = get(self.out.z[i]);
                o.theta_dot[i] = get(self.out.theta_dot[i]);
                x[i] = get(self.out.x[i]);
            }
            if let Some(grads) = grads {
                for (m, g) in self.out.grads.iter().enumerate() {
                    for (c, &s) in g.iter().enumerate() {
                        grads[m][c] = get(s);
                    }
                }
            }
            Ok(())
        })
    }

    /// A first-order bound of the rounding error of the outputs in `f64`: for each output,
    /// `eps sum_k |v_k| |d out / d v_k|` over every value `v_k` the tape computes (each
    /// operation's rounding, carried to the output by its adjoint). Returned in the order
    /// `alpha_1..alpha_{n-1}, -B_n, z_1..z_n, thetahat_1'..thetahat_n', e`, then the gradients
    /// of `alpha_1..alpha_{n-1}` one after the other.
    #[cfg(test)]
    pub(crate) fn rounding(
        &self,
        leaves: Leaves<'_, f64>,
        yd: &[f64],
        mu: &[f64],
        th: &[f64],
    ) -> Vec<f64> {
        let mut v = vec![0.0; self.slots];
        self.values(leaves, yd, mu, th, &mut v);
        let o = &self.out;
        let n = self.n;
        let outs: Vec<u32> = o.alpha[..n]
            .iter()
            .chain(&o.z[..n])
            .chain(&o.theta_dot[..n])
            .chain([&o.e])
            .chain(o.grads.iter().flatten())
            .copied()
            .collect();
        let first = self.first as usize;
        outs.iter()
            .map(|&out| {
                let mut adj = vec![0.0; self.slots];
                let mut memo = FuzzyMemo::new(true);
                let mut own = 0.0;
                adj[out as usize] = 1.0;
                for (k, ins) in self.code.iter().enumerate().rev() {
                    let me = first + k;
                    let a = adj[me];
                    if a == 0.0 {
                        continue;
                    }
                    let (p, q) = (ins.a as usize, ins.b as usize);
                    match ins.op {
                        Op::Add => {
                            adj[p] += a;
                            adj[q] += a;
                        }
                        Op::Sub => {
                            adj[p] += a;
                            adj[q] -= a;
                        }
                        Op::Mul => {
                            adj[p] += a * v[q];
                            adj[q] += a * v[p];
                        }
                        Op::Div => {
                            adj[p] += a / v[q];
                            adj[q] -= a * v[me] / v[q];
                        }
                        Op::X => {
                            if let Leaves::Error(..) = leaves {
                                adj[p] += a;
                            }
                        }
                        Op::Dz => {}
                        Op::Fuzzy => {
                            adj[p] += a * memo.term(self, ins.k, 1, v[p]);
                            // Its own rounding, beyond that of its result.
                            let (d, j) = fuzzy_dj(ins.k);
                            let mut r = [0.0; MAX_SERIES];
                            self.fuzzy.factor_series_rounding(d, v[p], &mut r[..=j]);
                            own += r[j] * a.abs();
                        }
                        op => adj[p] += a * unary_derivative(op, ins.k, v[p], v[me]),
                    }
                }
                own + f64::EPSILON * v.iter().zip(&adj).map(|(v, a)| (v * a).abs()).sum::<f64>()
            })
            .collect()
    }

    /// The values of every slot into `v`.
    #[cfg(test)]
    pub(super) fn values<T: Tangent>(
        &self,
        leaves: Leaves<'_, T>,
        yd: &[f64],
        mu: &[f64],
        th: &[T],
        v: &mut [f64],
    ) {
        self.write_consts(v);
        self.pass::<T, 0>(leaves, yd, mu, th, v, &mut []);
    }

    /// The constants into their slots of `v`.
    fn write_consts(&self, v: &mut [f64]) {
        for &(s, c) in &self.consts {
            v[s as usize] = c;
        }
    }

    /// One pass over the instructions, with the constants already in their slots of `v`: the
    /// value of every other slot into `v` and, for `K > 0`, the
    /// `K` tangent directions of every active slot into the rows of `t`, forward mode. The
    /// instructions go run by run of the tape's [`Schedule`] for the pass (`values` or
    /// `tangents`): one loop per run of one op, the value and tangents of an instruction
    /// together.
    pub(super) fn pass<T: Tangent, const K: usize>(
        &self,
        leaves: Leaves<'_, T>,
        yd: &[f64],
        mu: &[f64],
        th: &[T],
        v: &mut [f64],
        t: &mut [f64],
    ) {
        let rows: &mut [[f64; K]] = if K == 0 {
            &mut []
        } else {
            t.as_chunks_mut::<K>().0
        };
        assert!(v.len() == self.slots && (K == 0 || rows.len() == self.slots));
        for &(s, inp) in &self.inputs {
            let s = s as usize;
            let leaf = match inp {
                Input::X1 => match leaves {
                    Leaves::State(x) => x[0],
                    Leaves::Error(x1, _) => x1,
                },
                Input::Th(j) => th[j as usize - 1],
                Input::Yd(j) => {
                    v[s] = yd[j as usize];
                    continue;
                }
                Input::Mu(j) => {
                    v[s] = mu[j as usize];
                    continue;
                }
            };
            v[s] = leaf.re();
            if K > 0 {
                leaf.tangent(&mut rows[s]);
            }
        }
        assert_eq!(v.len(), self.first as usize + self.code.len());
        let mut memo = FuzzyMemo::new(K > 0);
        if K == 0 {
            for (r, run) in self.values.iter() {
                self.values_of(r.op, run, leaves, v, &mut memo);
            }
            return;
        }
        let mut seed = [0.0; K];
        for (r, run) in self.tangents.iter() {
            if !r.active {
                self.values_of(r.op, run, leaves, v, &mut memo);
                continue;
            }
            // Value and tangents of each instruction of a run of one op.
            macro_rules! each {
                (|$a:ident, $b:ident, $da:ident, $db:ident, $dst:ident, $p:ident| $body:expr) => {
                    for placed in run {
                        let (me, $p) = (placed.dst as usize, &placed.ins);
                        let ($a, $b) = (v[$p.a as usize], v[$p.b as usize]);
                        let (lo, hi) = rows.split_at_mut(me);
                        let $dst = &mut hi[0];
                        let ($da, $db) = (&lo[$p.a as usize], &lo[$p.b as usize]);
                        v[me] = $body;
                    }
                };
            }
            match r.op {
                Op::Add => each!(|a, b, da, db, dst, _p| {
                    for c in 0..K {
                        dst[c] = da[c] + db[c];
                    }
                    a + b
                }),
                Op::Sub => each!(|a, b, da, db, dst, _p| {
                    for c in 0..K {
                        dst[c] = da[c] - db[c];
                    }
                    a - b
                }),
                Op::Mul => each!(|a, b, da, db, dst, _p| {
                    for c in 0..K {
                        dst[c] = da[c] * b + a * db[c];
                    }
                    a * b
                }),
                Op::Div => each!(|a, b, da, db, dst, _p| {
                    let val = a / b;
                    let inv = 1.0 / b;
                    for c in 0..K {
                        dst[c] = (da[c] - val * db[c]) * inv;
                    }
                    val
                }),
                Op::X => each!(|a, _b, da, _db, dst, p| match leaves {
                    Leaves::State(x) => {
                        x[p.k as usize - 1].tangent(dst);
                        x[p.k as usize - 1].re()
                    }
                    Leaves::Error(_, z) => {
                        z[p.k as usize - 1].tangent(&mut seed);
                        for c in 0..K {
                            dst[c] = da[c] + seed[c];
                        }
                        a + z[p.k as usize - 1].re()
                    }
                }),
                Op::Fuzzy => each!(|a, _b, da, _db, dst, p| {
                    let f = memo.term(self, p.k, 1, a);
                    for c in 0..K {
                        dst[c] = f * da[c];
                    }
                    memo.term(self, p.k, 0, a)
                }),
                op => each!(|a, b, da, _db, dst, p| {
                    let val = self.value(p, a, b, leaves, &mut memo);
                    let f = unary_derivative(op, p.k, a, val);
                    for c in 0..K {
                        dst[c] = f * da[c];
                    }
                    val
                }),
            }
        }
    }

    /// The values of the instructions `run`, all of op `op`, into `v`.
    #[inline(always)]
    fn values_of<T: Tangent>(
        &self,
        op: Op,
        run: &[Placed],
        leaves: Leaves<'_, T>,
        v: &mut [f64],
        memo: &mut FuzzyMemo,
    ) {
        macro_rules! binary {
            ($f:expr) => {
                for p in run {
                    v[p.dst as usize] = $f(v[p.ins.a as usize], v[p.ins.b as usize]);
                }
            };
        }
        match op {
            Op::Add => binary!(|a: f64, b: f64| a + b),
            Op::Sub => binary!(|a: f64, b: f64| a - b),
            Op::Mul => binary!(|a: f64, b: f64| a * b),
            Op::Div => binary!(|a: f64, b: f64| a / b),
            _ => {
                for p in run {
                    let (a, b) = (v[p.ins.a as usize], v[p.ins.b as usize]);
                    v[p.dst as usize] = self.value(&p.ins, a, b, leaves, memo);
                }
            }
        }
    }

    /// The value of instruction `ins` from its operands' values `a`, `b`.
    #[inline(always)]
    pub(super) fn value<T: Tangent>(
        &self,
        ins: &Instr,
        a: f64,
        b: f64,
        leaves: Leaves<'_, T>,
        memo: &mut FuzzyMemo,
    ) -> f64 {
        match ins.op {
            Op::Add => a + b,
            Op::Sub => a - b,
            Op::Mul => a * b,
            Op::Div => a / b,
            Op::Neg => -a,
            Op::Exp => a.exp(),
            Op::Tan => a.tan(),
            Op::AtanhOver => crate::law::barrier::atanh_over_derivative(a, ins.k as usize),
            Op::Fuzzy => memo.term(self, ins.k, 0, a),
            Op::X => match leaves {
                Leaves::State(x) => x[ins.k as usize - 1].re(),
                Leaves::Error(_, z) => a + z[ins.k as usize - 1].re(),
            },
            Op::Dz => match leaves {
                Leaves::State(_) => 0.0,
                Leaves::Error(_, z) => {
                    let z = z[ins.k as usize - 1].re();
                    let x = a + z;
                    let bz = x - a;
                    (a - (x - bz)) + (z - bz)
                }
            },
        }
    }
}

/// The derivative of a unary op at operand `a` with result `r`.
pub(super) fn unary_derivative(op: Op, k: u8, a: f64, r: f64) -> f64 {
    match op {
        Op::Neg => -1.0,
        Op::Exp => r,
        Op::Tan => 1.0 + r * r,
        Op::AtanhOver => crate::law::barrier::atanh_over_derivative(a, k as usize + 1),
        _ => 0.0,
    }
}
