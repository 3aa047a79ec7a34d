//! The evaluation engine: the backstepping recursion of docs/method.md §4 recorded once per design as an
//! expression graph, with the exact partial derivatives every step needs built into the graph
//! symbolically, and evaluated by a compact interpreter over a flat instruction array.
//!
//! Why. The reference path of [`crate::controller`] differentiates step `i - 1` for step `i`
//! by nesting one more num-dual gradient layer over everything before it: at order `n` step 1
//! runs in a number of `prod_m (4m + 3)` components (1155 at `n = 4`), most of them
//! zeros or repeated mixed partials. Here the same generic step functions run once over a
//! recording symbol [`Sym`]; the gradient of `alpha_m` with respect to its `4m + 2` signals is
//! built by reverse accumulation over the recorded graph (new nodes in the same graph, so step
//! `m + 1`, and its own gradient, are recorded on top of it); structurally equal nodes are
//! shared (hash-consing), so every common subexpression exists once; constant operands fold.
//! The graph then keeps only what the outputs need and is laid out as one instruction per
//! node.
//!
//! Evaluation is one pass over the instructions in `f64`, plus, for a Jacobian, one
//! forward-mode pass of `K` tangent directions (instructions that do not depend on the state
//! skip it). The three value-dependent decisions of the recursion are ops of their own: the
//! series branch of `atanh(w)/w` ([`crate::law::barrier::atanh_over_derivative`], any derivative
//! order), the shift of the fuzzy exponents (a value with zero derivative) and the
//! admissibility checks ([`Guard`]), replayed in the recursion's order after the pass.
//!
//! The graph holds the states `x_2..x_n` as leaves with a rebuild rule, so one tape serves
//! both coordinate forms: in plant coordinates they are inputs; in the error coordinates of
//! docs/method.md §5a `x_{m+1} = alpha_m + z_{m+1}` is formed as soon as `alpha_m` is known, with the
//! rounding error of that sum passed to step `m + 1` exactly as the reference path does.

use crate::controller::design::Design;
use crate::controller::{Fault, Guard, Lower, MAXV, Signals, StepOut, level1, step};
use crate::controller::{idx_mu, idx_th, idx_x, idx_yd};
use crate::law::fuzzy::FuzzyBasis;
use crate::scalar::MAX_ORDER;
use crate::scalar::Real;
use crate::scalar::Scalar;
use num_dual::{Dual64, DualSVec};
use std::cell::RefCell;
use std::collections::HashMap;
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub};
use std::sync::atomic::{AtomicU64, Ordering};

const MAXN: usize = MAX_ORDER;

/// Unary operations of the graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Un {
    Neg,
    Exp,
    Tan,
    /// `k`-th derivative of `A(w) = atanh(w)/w`.
    AtanhOver(u8),
    /// Shift of the exponents of fuzzy dimension `k` (zero derivative).
    Shift(u8),
}

/// Binary operations of the graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Bin {
    Add,
    Sub,
    Mul,
    Div,
}

/// An input signal: `x_1`, `y_d^(j)`, `mu^(j)`, `thetahat_j` (1-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Input {
    X1,
    Yd(u8),
    Mu(u8),
    Th(u8),
}

/// A node of the expression graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Node {
    Input(Input),
    /// A constant, by its bits (so that equal constants are one node).
    Const(u64),
    Un(Un, u32),
    Bin(Bin, u32, u32),
    /// The state `x_i` (`i >= 2`): an input in plant coordinates, `alpha_{i-1} + z_i` in error
    /// coordinates. A leaf for differentiation; the second field is the node of `alpha_{i-1}`.
    X(u8, u32),
    /// The rounding error of `alpha_{i-1} + z_i` (zero in plant coordinates). A leaf with zero
    /// derivative.
    Dz(u8, u32),
}

/// The graph being recorded.
#[derive(Default)]
struct Graph {
    nodes: Vec<Node>,
    index: HashMap<Node, u32>,
    guards: Vec<(Guard, u32, u32)>,
}

/// The recording context of [`Sym`].
#[derive(Default)]
pub struct Recorder {
    graph: RefCell<Graph>,
}

impl Recorder {
    fn push(&self, node: Node) -> u32 {
        let mut g = self.graph.borrow_mut();
        if let Some(&id) = g.index.get(&node) {
            return id;
        }
        let id = g.nodes.len() as u32;
        g.nodes.push(node);
        g.index.insert(node, id);
        id
    }

    fn node(&self, id: u32) -> Node {
        self.graph.borrow().nodes[id as usize]
    }

    fn len(&self) -> usize {
        self.graph.borrow().nodes.len()
    }

    /// The symbol of node `id` (a constant node becomes a constant symbol, so it folds).
    fn sym(&self, id: u32) -> Sym<'_> {
        match self.node(id) {
            Node::Const(bits) => Sym::C(f64::from_bits(bits)),
            _ => Sym::N(id, self),
        }
    }

    fn input(&self, i: Input) -> Sym<'_> {
        Sym::N(self.push(Node::Input(i)), self)
    }

    fn id_of(&self, s: Sym<'_>) -> u32 {
        match s {
            Sym::C(v) => self.push(Node::Const(v.to_bits())),
            Sym::N(id, _) => id,
        }
    }

    /// The gradient of `y` with respect to the leaves `wrt`, by reverse accumulation over the
    /// graph: every adjoint is a new symbol in the same graph.
    fn gradient<'r>(&'r self, y: Sym<'r>, wrt: &[Sym<'r>]) -> Vec<Sym<'r>> {
        let zero = Sym::C(0.0);
        let Sym::N(yid, _) = y else {
            return vec![zero; wrt.len()];
        };
        let len = yid as usize + 1;
        // Which nodes depend on a leaf in `wrt` (leaves are X, Input; Dz and Shift are not
        // differentiated through).
        let mut dep = vec![false; len];
        for w in wrt {
            if let Sym::N(id, _) = *w
                && (id as usize) < len
            {
                dep[id as usize] = true;
            }
        }
        for id in 0..len {
            if dep[id] {
                continue;
            }
            dep[id] = match self.node(id as u32) {
                Node::Un(Un::Shift(_), _) => false,
                Node::Un(_, a) => dep[a as usize],
                Node::Bin(_, a, b) => dep[a as usize] || dep[b as usize],
                _ => false,
            };
        }
        let mut adj: Vec<Option<Sym<'r>>> = vec![None; len];
        adj[yid as usize] = Some(Sym::C(1.0));
        let acc = |adj: &mut Vec<Option<Sym<'r>>>, p: u32, v: Sym<'r>| {
            if dep[p as usize] {
                let slot = &mut adj[p as usize];
                *slot = Some(match *slot {
                    Some(s) => s + v,
                    None => v,
                });
            }
        };
        for id in (0..len).rev() {
            let Some(a) = adj[id] else { continue };
            if !dep[id] {
                continue;
            }
            let me = self.sym(id as u32);
            match self.node(id as u32) {
                Node::Bin(op, p, q) => {
                    let (sp, sq) = (self.sym(p), self.sym(q));
                    match op {
                        Bin::Add => {
                            acc(&mut adj, p, a);
                            acc(&mut adj, q, a);
                        }
                        Bin::Sub => {
                            acc(&mut adj, p, a);
                            acc(&mut adj, q, -a);
                        }
                        Bin::Mul => {
                            acc(&mut adj, p, a * sq);
                            acc(&mut adj, q, a * sp);
                        }
                        Bin::Div => {
                            acc(&mut adj, p, a / sq);
                            acc(&mut adj, q, -(a * me / sq));
                        }
                    }
                }
                Node::Un(op, p) => match op {
                    Un::Neg => acc(&mut adj, p, -a),
                    Un::Exp => acc(&mut adj, p, a * me),
                    Un::Tan => acc(&mut adj, p, a * (me * me + 1.0)),
                    Un::AtanhOver(k) => {
                        let d = Sym::N(self.push(Node::Un(Un::AtanhOver(k + 1), p)), self);
                        acc(&mut adj, p, a * d)
                    }
                    Un::Shift(_) => {}
                },
                _ => {}
            }
        }
        wrt.iter()
            .map(|w| match *w {
                Sym::N(id, _) if (id as usize) < len => adj[id as usize].unwrap_or(zero),
                _ => zero,
            })
            .collect()
    }
}

/// The recording scalar: a constant, or a node of the graph of a [`Recorder`].
#[derive(Clone, Copy)]
pub enum Sym<'r> {
    /// A known constant (folded at once).
    C(f64),
    /// Node `id` of the recorder's graph.
    N(u32, &'r Recorder),
}

impl<'r> Sym<'r> {
    fn rec(self, other: Sym<'r>) -> &'r Recorder {
        match (self, other) {
            (Sym::N(_, r), _) | (_, Sym::N(_, r)) => r,
            _ => unreachable!("two constants fold before a node is made"),
        }
    }

    #[allow(clippy::redundant_guards)]
    fn bin(self, op: Bin, other: Sym<'r>) -> Sym<'r> {
        use Sym::C;
        match (op, self, other) {
            (Bin::Add, C(a), C(b)) => return C(a + b),
            (Bin::Sub, C(a), C(b)) => return C(a - b),
            (Bin::Mul, C(a), C(b)) => return C(a * b),
            (Bin::Div, C(a), C(b)) => return C(a / b),
            (Bin::Add, C(z), x) | (Bin::Add, x, C(z)) if z == 0.0 => return x,
            (Bin::Sub, x, C(z)) if z == 0.0 => return x,
            (Bin::Sub, C(z), x) if z == 0.0 => return -x,
            (Bin::Mul, C(z), _) | (Bin::Mul, _, C(z)) if z == 0.0 => return C(0.0),
            (Bin::Mul, C(o), x) | (Bin::Mul, x, C(o)) if o == 1.0 => return x,
            (Bin::Mul, C(o), x) | (Bin::Mul, x, C(o)) if o == -1.0 => return -x,
            (Bin::Div, x, C(o)) if o == 1.0 => return x,
            (Bin::Div, C(z), _) if z == 0.0 => return C(0.0),
            _ => {}
        }
        let r = self.rec(other);
        let (mut a, mut b) = (r.id_of(self), r.id_of(other));
        if matches!(op, Bin::Add | Bin::Mul) && a > b {
            std::mem::swap(&mut a, &mut b);
        }
        Sym::N(r.push(Node::Bin(op, a, b)), r)
    }

    fn un(self, op: Un, f: impl Fn(f64) -> f64) -> Sym<'r> {
        match self {
            Sym::C(a) => Sym::C(f(a)),
            Sym::N(id, r) => {
                if op == Un::Neg
                    && let Node::Un(Un::Neg, inner) = r.node(id)
                {
                    return r.sym(inner);
                }
                Sym::N(r.push(Node::Un(op, id)), r)
            }
        }
    }
}

macro_rules! sym_bin {
    ($tr:ident, $f:ident, $op:ident) => {
        impl<'r> $tr for Sym<'r> {
            type Output = Sym<'r>;
            fn $f(self, o: Sym<'r>) -> Sym<'r> {
                self.bin(Bin::$op, o)
            }
        }
        impl<'r> $tr<f64> for Sym<'r> {
            type Output = Sym<'r>;
            fn $f(self, o: f64) -> Sym<'r> {
                self.bin(Bin::$op, Sym::C(o))
            }
        }
    };
}
sym_bin!(Add, add, Add);
sym_bin!(Sub, sub, Sub);
sym_bin!(Mul, mul, Mul);
sym_bin!(Div, div, Div);

impl<'r> Neg for Sym<'r> {
    type Output = Sym<'r>;
    fn neg(self) -> Sym<'r> {
        self.un(Un::Neg, |a| -a)
    }
}
impl AddAssign for Sym<'_> {
    fn add_assign(&mut self, o: Self) {
        *self = *self + o;
    }
}
impl MulAssign for Sym<'_> {
    fn mul_assign(&mut self, o: Self) {
        *self = *self * o;
    }
}
impl From<f64> for Sym<'_> {
    fn from(v: f64) -> Self {
        Sym::C(v)
    }
}

impl Real for Sym<'_> {
    fn exp(self) -> Self {
        self.un(Un::Exp, f64::exp)
    }
    fn tan(self) -> Self {
        self.un(Un::Tan, f64::tan)
    }
    fn atanh_over(self) -> Self {
        self.un(Un::AtanhOver(0), crate::law::barrier::atanh_over::<f64>)
    }
    fn fuzzy_shift(basis: &FuzzyBasis, k: usize, x: Self) -> Self {
        match x {
            Sym::C(v) => Sym::C(basis.shift(k, v)),
            Sym::N(..) => x.un(Un::Shift(k as u8), |_| unreachable!()),
        }
    }
    fn fuzzy_factor(basis: &FuzzyBasis, k: usize, x: Self) -> Self {
        basis.factor_direct(k, x)
    }
    fn guard(g: Guard, v: Self, bound: Self) -> Result<(), Fault> {
        if let (Sym::C(a), Sym::C(b)) = (v, bound) {
            return g.check(a, b);
        }
        let r = v.rec(bound);
        let (a, b) = (r.id_of(v), r.id_of(bound));
        r.graph.borrow_mut().guards.push((g, a, b));
        Ok(())
    }
}

/// What an instruction computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Op {
    Add,
    Sub,
    Mul,
    Div,
    Neg,
    Exp,
    Tan,
    /// `A^(k)(a)`.
    AtanhOver,
    /// The fuzzy shift of dimension `k` at `a`.
    Shift,
    /// `x_k` from `alpha_{k-1}` (slot `a`) and the leaves.
    X,
    /// The rounding error of `alpha_{k-1} + z_k` (slot `a` holds `alpha_{k-1}`).
    Dz,
}

/// One instruction: the op, its parameter and the slots of its operands; it writes the next
/// slot. Every operand slot is below the instruction's own (checked when the tape is built).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Instr {
    pub(crate) op: Op,
    pub(crate) k: u8,
    pub(crate) a: u32,
    pub(crate) b: u32,
}

/// The slots of the recursion's outputs.
#[derive(Clone, Debug)]
pub(crate) struct Outputs {
    /// `alpha_1..alpha_{n-1}`, then `-B_n`.
    pub(crate) alpha: [u32; MAXN],
    pub(crate) z: [u32; MAXN],
    pub(crate) theta_dot: [u32; MAXN],
    pub(crate) kz: u32,
    pub(crate) e: u32,
    /// `x_1..x_n`.
    x: [u32; MAXN],
    /// `grads[m - 1]`: the gradient of `alpha_m` in the layout of the controller.
    grads: Vec<Vec<u32>>,
}

/// The compiled recursion of one design: constants, input slots, instructions, output slots
/// and the admissibility checks in the recursion's order.
#[derive(Debug)]
pub struct Tape {
    pub(crate) id: u64,
    pub(crate) n: usize,
    pub(crate) slots: usize,
    pub(crate) consts: Vec<(u32, f64)>,
    pub(crate) inputs: Vec<(u32, Input)>,
    pub(crate) first: u32,
    pub(crate) code: Vec<Instr>,
    /// Whether a slot depends on the state (`x`, `z`, `thetahat`): only those carry tangents.
    pub(crate) active: Vec<bool>,
    pub(crate) guards: Vec<(Guard, u32, u32)>,
    pub(crate) out: Outputs,
    pub(crate) fuzzy: FuzzyBasis,
    /// Nodes recorded (before dead-code removal).
    pub(crate) recorded: usize,
}

/// The tape of a design, recorded on first use and shared by its clones.
#[derive(Clone, Default)]
pub(crate) struct EngineCell(std::sync::OnceLock<Option<std::sync::Arc<Tape>>>);

impl EngineCell {
    /// The tape of `design`, recorded now if it was not yet.
    pub(crate) fn get(&self, design: &Design) -> Option<&Tape> {
        self.0
            .get_or_init(|| Tape::record(design).map(std::sync::Arc::new))
            .as_deref()
    }
}

impl PartialEq for EngineCell {
    /// A cache: equal designs are equal whatever they have cached.
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl std::fmt::Debug for EngineCell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("EngineCell")
    }
}

static TAPE_ID: AtomicU64 = AtomicU64::new(1);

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

thread_local! {
    /// Scratch of the last tape evaluated on this thread: its id, the values and the tangents.
    static SCRATCH: RefCell<(u64, Vec<f64>, Vec<f64>)> = const { RefCell::new((0, Vec::new(), Vec::new())) };
}

/// Largest graph the recorder builds before it gives up (the nested path is then used).
const MAX_NODES: usize = 2_000_000;

impl Tape {
    /// Records and compiles the recursion of `design`. `None` if the recording finds the
    /// design inadmissible everywhere (a check that fails on constants alone) or too large.
    pub fn record(design: &Design) -> Option<Tape> {
        let n = design.order();
        let rec = Recorder::default();
        let zero = Sym::C(0.0);
        let mut s = Signals::splat(zero);
        s.x[0] = rec.input(Input::X1);
        for j in 0..=n {
            s.yd[j] = rec.input(Input::Yd(j as u8));
            s.mu[j] = rec.input(Input::Mu(j as u8));
        }
        for j in 1..=n {
            s.th[j - 1] = rec.input(Input::Th(j as u8));
        }
        let mut out = StepOut::zero();
        level1(design, &s, &mut out).ok()?;
        let mut grads: Vec<Vec<Sym>> = Vec::new();
        for i in 2..=n {
            let m = i - 1;
            let mut leaves = vec![zero; 4 * m + 2];
            for j in 1..=m {
                leaves[idx_x(j)] = s.x[j - 1];
                leaves[idx_th(m, j)] = s.th[j - 1];
            }
            for j in 0..=m {
                leaves[idx_yd(m, j)] = s.yd[j];
                leaves[idx_mu(m, j)] = s.mu[j];
            }
            let g = rec.gradient(out.alpha[m - 1], &leaves);
            let alpha = rec.id_of(out.alpha[m - 1]);
            s.x[i - 1] = Sym::N(rec.push(Node::X(i as u8, alpha)), &rec);
            s.dz[i - 1] = Sym::N(rec.push(Node::Dz(i as u8, alpha)), &rec);
            let mut grad = [zero; MAXV];
            grad[..g.len()].copy_from_slice(&g);
            grads.push(g);
            let lower = Lower { out, grad };
            step(design, i, &s, &lower, &mut out).ok()?;
            if rec.len() > MAX_NODES {
                return None;
            }
        }
        Some(Self::compile(design, &rec, &s, &out, &grads))
    }

    fn compile(
        design: &Design,
        rec: &Recorder,
        s: &Signals<Sym>,
        out: &StepOut<Sym>,
        grads: &[Vec<Sym>],
    ) -> Tape {
        let n = design.order();
        let id = |v: Sym| rec.id_of(v);
        let alpha: Vec<u32> = (0..n).map(|i| id(out.alpha[i])).collect();
        let z: Vec<u32> = (0..n).map(|i| id(out.z[i])).collect();
        let td: Vec<u32> = (0..n).map(|i| id(out.theta_dot[i])).collect();
        let xs: Vec<u32> = (0..n).map(|i| id(s.x[i])).collect();
        let (kz, e) = (id(out.kz), id(out.e));
        let gr: Vec<Vec<u32>> = grads
            .iter()
            .map(|g| g.iter().map(|&v| id(v)).collect())
            .collect();
        let g = rec.graph.borrow();
        let nodes = &g.nodes;
        let mut needed = vec![false; nodes.len()];
        let roots = alpha
            .iter()
            .chain(&z)
            .chain(&td)
            .chain(&xs)
            .chain([&kz, &e])
            .chain(gr.iter().flatten())
            .copied()
            .chain(g.guards.iter().flat_map(|&(_, a, b)| [a, b]));
        for r in roots {
            needed[r as usize] = true;
        }
        for i in (0..nodes.len()).rev() {
            if !needed[i] {
                continue;
            }
            match nodes[i] {
                Node::Un(_, a) | Node::X(_, a) | Node::Dz(_, a) => needed[a as usize] = true,
                Node::Bin(_, a, b) => {
                    needed[a as usize] = true;
                    needed[b as usize] = true;
                }
                _ => {}
            }
        }
        // Slots: constants and inputs first, then one per instruction in graph order.
        let mut slot = vec![u32::MAX; nodes.len()];
        let mut next = 0u32;
        let (mut consts, mut inputs) = (Vec::new(), Vec::new());
        for (i, node) in nodes.iter().enumerate() {
            if !needed[i] {
                continue;
            }
            match *node {
                Node::Const(bits) => consts.push((next, f64::from_bits(bits))),
                Node::Input(inp) => inputs.push((next, inp)),
                _ => continue,
            }
            slot[i] = next;
            next += 1;
        }
        let first = next;
        let mut code = Vec::new();
        let mut active = vec![false; next as usize];
        for &(sl, inp) in &inputs {
            active[sl as usize] = matches!(inp, Input::X1 | Input::Th(_));
        }
        for (i, node) in nodes.iter().enumerate() {
            if !needed[i] {
                continue;
            }
            let sl = |a: u32| slot[a as usize];
            let ins = |op, k, a, b| Instr { op, k, a, b };
            let act = |a: u32| active[sl(a) as usize];
            let (ins, act) = match *node {
                Node::Un(op, a) => {
                    let (op, k) = match op {
                        Un::Neg => (Op::Neg, 0),
                        Un::Exp => (Op::Exp, 0),
                        Un::Tan => (Op::Tan, 0),
                        Un::AtanhOver(k) => (Op::AtanhOver, k),
                        Un::Shift(k) => (Op::Shift, k),
                    };
                    (ins(op, k, sl(a), sl(a)), op != Op::Shift && act(a))
                }
                Node::Bin(op, a, b) => {
                    let op = match op {
                        Bin::Add => Op::Add,
                        Bin::Sub => Op::Sub,
                        Bin::Mul => Op::Mul,
                        Bin::Div => Op::Div,
                    };
                    (ins(op, 0, sl(a), sl(b)), act(a) || act(b))
                }
                Node::X(k, a) => (ins(Op::X, k, sl(a), sl(a)), true),
                Node::Dz(k, a) => (ins(Op::Dz, k, sl(a), sl(a)), false),
                _ => continue,
            };
            assert!(
                ins.a < next && ins.b < next,
                "an operand is computed before its instruction"
            );
            slot[i] = next;
            next += 1;
            code.push(ins);
            active.push(act);
        }
        let to = |v: &[u32]| {
            let mut a = [0u32; MAXN];
            for (k, &i) in v.iter().enumerate() {
                a[k] = slot[i as usize];
            }
            a
        };
        Tape {
            id: TAPE_ID.fetch_add(1, Ordering::Relaxed),
            n,
            slots: next as usize,
            consts,
            inputs,
            first,
            code,
            active,
            guards: g
                .guards
                .iter()
                .map(|&(k, a, b)| (k, slot[a as usize], slot[b as usize]))
                .collect(),
            out: Outputs {
                alpha: to(&alpha),
                z: to(&z),
                theta_dot: to(&td),
                kz: slot[kz as usize],
                e: slot[e as usize],
                x: to(&xs),
                grads: gr
                    .iter()
                    .map(|g| g.iter().map(|&i| slot[i as usize]).collect())
                    .collect(),
            },
            fuzzy: design.fuzzy.clone(),
            recorded: nodes.len(),
        }
    }

    /// Number of instructions.
    pub fn instructions(&self) -> usize {
        self.code.len()
    }

    /// Number of graph nodes recorded, before the unused ones were dropped.
    pub fn recorded(&self) -> usize {
        self.recorded
    }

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
                        op => adj[p] += a * unary_derivative(op, ins.k, v[p], v[me]),
                    }
                }
                f64::EPSILON * v.iter().zip(&adj).map(|(v, a)| (v * a).abs()).sum::<f64>()
            })
            .collect()
    }

    /// The values of every slot into `v`.
    #[cfg(test)]
    fn values<T: Tangent>(
        &self,
        leaves: Leaves<'_, T>,
        yd: &[f64],
        mu: &[f64],
        th: &[T],
        v: &mut [f64],
    ) {
        self.pass::<T, 0>(leaves, yd, mu, th, v, &mut []);
    }

    /// One pass over the instructions: the value of every slot into `v` and, for `K > 0`, the
    /// `K` tangent directions of every active slot into the rows of `t`, forward mode (the
    /// values and tangents of one instruction together, so each instruction is decoded once).
    fn pass<T: Tangent, const K: usize>(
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
        for &(s, c) in &self.consts {
            v[s as usize] = c;
        }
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
        let first = self.first as usize;
        assert_eq!(v.len(), first + self.code.len());
        let mut seed = [0.0; K];
        for (k, ins) in self.code.iter().enumerate() {
            let me = first + k;
            let (a, b) = (v[ins.a as usize], v[ins.b as usize]);
            if K == 0 || !self.active[me] {
                v[me] = self.value(ins, a, b, leaves);
                continue;
            }
            // Value and tangent in one dispatch.
            let (lo, hi) = rows.split_at_mut(me);
            let dst = &mut hi[0];
            let (da, db) = (&lo[ins.a as usize], &lo[ins.b as usize]);
            v[me] = match ins.op {
                Op::Add => {
                    for c in 0..K {
                        dst[c] = da[c] + db[c];
                    }
                    a + b
                }
                Op::Sub => {
                    for c in 0..K {
                        dst[c] = da[c] - db[c];
                    }
                    a - b
                }
                Op::Mul => {
                    for c in 0..K {
                        dst[c] = da[c] * b + a * db[c];
                    }
                    a * b
                }
                Op::Div => {
                    let val = a / b;
                    let inv = 1.0 / b;
                    for c in 0..K {
                        dst[c] = (da[c] - val * db[c]) * inv;
                    }
                    val
                }
                Op::X => match leaves {
                    Leaves::State(x) => {
                        x[ins.k as usize - 1].tangent(dst);
                        x[ins.k as usize - 1].re()
                    }
                    Leaves::Error(_, z) => {
                        z[ins.k as usize - 1].tangent(&mut seed);
                        for c in 0..K {
                            dst[c] = da[c] + seed[c];
                        }
                        a + z[ins.k as usize - 1].re()
                    }
                },
                op => {
                    let val = self.value(ins, a, b, leaves);
                    let f = unary_derivative(op, ins.k, a, val);
                    for c in 0..K {
                        dst[c] = f * da[c];
                    }
                    val
                }
            };
        }
    }

    /// The value of instruction `ins` from its operands' values `a`, `b`.
    #[inline(always)]
    fn value<T: Tangent>(&self, ins: &Instr, a: f64, b: f64, leaves: Leaves<'_, T>) -> f64 {
        match ins.op {
            Op::Add => a + b,
            Op::Sub => a - b,
            Op::Mul => a * b,
            Op::Div => a / b,
            Op::Neg => -a,
            Op::Exp => a.exp(),
            Op::Tan => a.tan(),
            Op::AtanhOver => crate::law::barrier::atanh_over_derivative(a, ins.k as usize),
            Op::Shift => self.fuzzy.shift(ins.k as usize, a),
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
fn unary_derivative(op: Op, k: u8, a: f64, r: f64) -> f64 {
    match op {
        Op::Neg => -1.0,
        Op::Exp => r,
        Op::Tan => 1.0 + r * r,
        Op::AtanhOver => crate::law::barrier::atanh_over_derivative(a, k as usize + 1),
        _ => 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::law::barrier::atanh_over_derivative;
    use num_dual::Dual3_64;

    #[test]
    fn atanh_over_derivatives_match_dual_numbers() {
        for &w in &[
            -0.93, -0.6, -0.5, -0.35, -0.1, -0.04, 0.0, 0.02, 0.0999, 0.1, 0.3, 0.49, 0.51, 0.8,
            0.97,
        ] {
            let d = crate::law::barrier::atanh_over(Dual3_64::new(w, 1.0, 0.0, 0.0));
            for (k, want) in [d.re, d.v1, d.v2, d.v3].into_iter().enumerate() {
                let got = atanh_over_derivative(w, k);
                assert!(
                    (got - want).abs() <= 1e-11 * want.abs().max(1.0),
                    "w = {w}, k = {k}: {got} vs {want}"
                );
            }
            // Fourth and fifth derivatives by Richardson-extrapolated central differences of
            // the third and fourth.
            for k in 4..=5 {
                let c = |h: f64| {
                    (atanh_over_derivative(w + h, k - 1) - atanh_over_derivative(w - h, k - 1))
                        / (2.0 * h)
                };
                let h = 1e-3 * (1.0 - w.abs());
                let fd = (4.0 * c(h / 2.0) - c(h)) / 3.0;
                let got = atanh_over_derivative(w, k);
                assert!(
                    (got - fd).abs() <= 1e-5 * fd.abs().max(1.0),
                    "w = {w}, k = {k}: {got} vs {fd}"
                );
            }
        }
    }

    use crate::controller::ControllerState;
    use crate::controller::design::Design;
    use crate::controller::design::Evaluator;
    use crate::controller::{ErrorEvaluation, rebuild_fn};
    use rand::{Rng, SeedableRng};

    /// A point of the recursion: `t`, `x`, `y_d^(0..n)`, `thetahat`.
    type Point = (f64, Vec<f64>, Vec<f64>, Vec<f64>);

    /// A design of order `n` and admissible points walked up the recursion: `x_1` in the
    /// funnel, `x_i = alpha_{i-1} + z_i` with small `z_i`.
    pub(crate) fn points(n: usize, count: usize, seed: u64) -> (Design, Vec<Point>) {
        let d = Design::builder(n)
            .performance(0.9 / (n as f64 + 1.0), 1.0, 0.1, 2.0)
            .constraints(&[3.0, 100.0, 1e6, 1e14, 1e40][..n])
            .gains(&vec![1.0; n])
            .a(&vec![1.0; n])
            .beta(&vec![1.0; n])
            .sigma(&vec![0.5; n])
            .build()
            .unwrap()
            .with_evaluator(Evaluator::Nested);
        let walker = d.with_evaluator(Evaluator::Engine);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::new();
        // A bounded number of draws: a design with no admissible point fails instead of hanging.
        for _ in 0..100 * count {
            if out.len() == count {
                break;
            }
            let t = rng.random_range(0.0..3.0);
            let yd: Vec<f64> = (0..=n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let theta: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..2.0)).collect();
            let mu = d.performance().value(t);
            let mut x = vec![0.0; n];
            x[0] = yd[0] + rng.random_range(-0.8..0.8) * mu;
            let st = ControllerState::new(&theta, 0.0).unwrap();
            let mut ok = true;
            for i in 1..n {
                let mut probe = x.clone();
                probe[i] = 0.0;
                match walker.evaluate(t, &probe, &yd, &st) {
                    Ok(o) => x[i] = o.alpha()[i - 1] + rng.random_range(-0.2..0.2),
                    Err(_) => ok = false,
                }
            }
            if ok && walker.evaluate(t, &x, &yd, &st).is_ok() {
                out.push((t, x, yd, theta));
            }
        }
        assert_eq!(
            out.len(),
            count,
            "order {n}: only {} admissible points in {} draws",
            out.len(),
            100 * count
        );
        (d, out)
    }

    /// The dense gradient number of the `f64` error-coordinate path at order 2 does num-dual's
    /// arithmetic exactly: every output, every gradient entry and every rebuilt state agree
    /// bit for bit with the generic path over `DualSVec`.
    #[test]
    fn dense_gradient_path_is_num_duals_bit_for_bit() {
        let (d, pts) = points(2, 200, 7);
        for (t, x, yd, theta) in &pts {
            let st = ControllerState::new(theta, 0.0).unwrap();
            let z = d.evaluate(*t, x, yd, &st).unwrap().z()[1..].to_vec();
            let clock = d.clock(*t, yd).unwrap();
            let (mut a, mut b) = (ErrorEvaluation::zero(2), ErrorEvaluation::zero(2));
            d.evaluate_error_with(
                crate::controller::rebuild_values(2),
                &clock,
                x[0],
                &z,
                theta,
                0.0,
                &mut a,
            )
            .unwrap();
            d.evaluate_error_with(rebuild_fn::<f64>(2), &clock, x[0], &z, theta, 0.0, &mut b)
                .unwrap();
            let bits = |e: &ErrorEvaluation<f64>| {
                let mut v: Vec<u64> = vec![e.ev.u.to_bits(), e.ev.e.to_bits()];
                for s in [e.x(), e.ev.alpha(), e.ev.z(), e.ev.theta_dot()] {
                    v.extend(s.iter().map(|q| q.to_bits()));
                }
                v.extend(e.grads[0][..6].iter().map(|q| q.to_bits()));
                v
            };
            assert_eq!(bits(&a), bits(&b), "at t = {t}, x = {x:?}");
        }
    }

    /// The engine gives the reference path's outputs, to rounding: the two differ by a few
    /// times the rounding bound of the engine's own computation (the nested path rounds the
    /// same intermediate values, in another order). In plant coordinates only where the
    /// errors `z_i` are resolved in f64 (elsewhere neither result means anything: that is
    /// why the loop runs in error coordinates); in error coordinates everywhere, with the
    /// gradients of every virtual control.
    #[test]
    fn engine_matches_nested_duals() {
        for n in 2..=5 {
            let (d, pts) = points(n, if n == 5 { 10 } else { 50 }, n as u64);
            let e = d.with_evaluator(Evaluator::Engine);
            let tape = e.tape().unwrap();
            let (mut worst, mut state_points) = (0.0f64, 0);
            for (t, x, yd, theta) in &pts {
                let mut mu = [0.0; MAXN + 1];
                d.performance().derivatives(*t, &mut mu[..n + 1]);
                let mut check = |p: f64, q: f64, r: f64, what: &str| {
                    let bound = 4.0 * r + 1e-300;
                    worst = worst.max((p - q).abs() / bound);
                    assert!(
                        (p - q).abs() <= bound,
                        "n = {n}, {what}: {p} vs {q} (bound {bound:e}) at {x:?}"
                    );
                };
                let st = ControllerState::new(theta, 0.0).unwrap();
                let a = d.evaluate(*t, x, yd, &st).unwrap();
                let b = e.evaluate(*t, x, yd, &st).unwrap();
                let r = tape.rounding(Leaves::State(x), yd, &mu, theta);
                if (0..n).all(|i| r[n + i] < 1e-6 * b.z()[i].abs()) {
                    state_points += 1;
                    for i in 0..n - 1 {
                        check(a.alpha()[i], b.alpha()[i], r[i], "alpha");
                    }
                    check(a.u, b.u, r[n - 1], "u");
                    for i in 0..n {
                        check(a.z()[i], b.z()[i], r[n + i], "z");
                        check(a.theta_dot()[i], b.theta_dot()[i], r[2 * n + i], "theta'");
                    }
                    check(a.e, b.e, r[3 * n], "e");
                }
                // Error coordinates at the same point.
                let z: Vec<f64> = b.z()[1..].to_vec();
                let mut zz = [0.0; MAXN];
                zz[1..n].copy_from_slice(&z);
                let r = tape.rounding(Leaves::Error(x[0], &zz), yd, &mu, theta);
                let clock = d.clock(*t, yd).unwrap();
                let (mut ra, mut rb) = (ErrorEvaluation::zero(n), ErrorEvaluation::zero(n));
                d.evaluate_error_in(rebuild_fn::<f64>(n), &clock, x[0], &z, theta, 0.0, &mut ra)
                    .unwrap();
                e.evaluate_error_in(rebuild_fn::<f64>(n), &clock, x[0], &z, theta, 0.0, &mut rb)
                    .unwrap();
                check(ra.ev.u, rb.ev.u, r[n - 1], "u (error)");
                for i in 0..n {
                    check(
                        ra.ev.theta_dot()[i],
                        rb.ev.theta_dot()[i],
                        r[2 * n + i],
                        "theta' (error)",
                    );
                }
                let mut k = 3 * n + 1;
                for m in 1..n {
                    for c in 0..4 * m + 2 {
                        check(ra.grads[m - 1][c], rb.grads[m - 1][c], r[k], "gradient");
                        k += 1;
                    }
                }
            }
            assert!(
                n >= 5 || state_points > 0,
                "n = {n}: no point resolved in plant coordinates"
            );
            eprintln!(
                "n = {n}: worst difference / bound {worst:.2e} ({state_points} of {} in plant coordinates)",
                pts.len()
            );
        }
    }
}
