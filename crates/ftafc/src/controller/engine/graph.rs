//! The expression graph the recursion is recorded into: its nodes (inputs, constants, unary
//! and binary operations, the rebuilt states), the [`Recorder`] that shares structurally equal
//! nodes and builds gradients by reverse accumulation, and the recording scalar [`Sym`].

use super::*;
use crate::controller::Guarded;

/// Unary operations of the graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Un {
    Neg,
    Exp,
    Tan,
    /// `k`-th derivative of `A(w) = atanh(w)/w`.
    AtanhOver(u8),
    /// `r_k^(j)`, the `j`-th derivative of the fuzzy factor of dimension `k` (0-based):
    /// `Fuzzy(k, j)` ([`FuzzyBasis::factor_series`]).
    Fuzzy(u8, u8),
}

/// Binary operations of the graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(super) enum Bin {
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
pub(super) enum Node {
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
pub(super) struct Graph {
    pub(super) nodes: Vec<Node>,
    pub(super) index: HashMap<Node, u32>,
    pub(super) guards: Vec<(Guard, u32, u32)>,
}

/// The recording context of [`Sym`].
#[derive(Default)]
pub struct Recorder {
    pub(super) graph: RefCell<Graph>,
}

impl Recorder {
    pub(super) fn push(&self, node: Node) -> u32 {
        let mut g = self.graph.borrow_mut();
        if let Some(&id) = g.index.get(&node) {
            return id;
        }
        let id = g.nodes.len() as u32;
        g.nodes.push(node);
        g.index.insert(node, id);
        id
    }

    pub(super) fn node(&self, id: u32) -> Node {
        self.graph.borrow().nodes[id as usize]
    }

    pub(super) fn len(&self) -> usize {
        self.graph.borrow().nodes.len()
    }

    /// The symbol of node `id` (a constant node becomes a constant symbol, so it folds).
    pub(super) fn sym(&self, id: u32) -> Sym<'_> {
        match self.node(id) {
            Node::Const(bits) => Sym::C(f64::from_bits(bits)),
            _ => Sym::N(id, self),
        }
    }

    pub(super) fn input(&self, i: Input) -> Sym<'_> {
        Sym::N(self.push(Node::Input(i)), self)
    }

    pub(super) fn id_of(&self, s: Sym<'_>) -> u32 {
        match s {
            Sym::C(v) => self.push(Node::Const(v.to_bits())),
            Sym::N(id, _) => id,
        }
    }

    /// The gradient of `y` with respect to the leaves `wrt`, by reverse accumulation over the
    /// graph: every adjoint is a new symbol in the same graph.
    pub(super) fn gradient<'r>(&'r self, y: Sym<'r>, wrt: &[Sym<'r>]) -> Vec<Sym<'r>> {
        let zero = Sym::C(0.0);
        let Sym::N(yid, _) = y else {
            return vec![zero; wrt.len()];
        };
        let len = yid as usize + 1;
        // Which nodes depend on a leaf in `wrt` (leaves are X, Input; Dz is not differentiated
        // through).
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
                    Un::Fuzzy(k, j) => {
                        let d = Sym::N(self.push(Node::Un(Un::Fuzzy(k, j + 1), p)), self);
                        acc(&mut adj, p, a * d)
                    }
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
    pub(super) fn rec(self, other: Sym<'r>) -> &'r Recorder {
        match (self, other) {
            (Sym::N(_, r), _) | (_, Sym::N(_, r)) => r,
            _ => unreachable!("two constants fold before a node is made"),
        }
    }

    #[allow(clippy::redundant_guards)]
    pub(super) fn bin(self, op: Bin, other: Sym<'r>) -> Sym<'r> {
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

    pub(super) fn un(self, op: Un, f: impl Fn(f64) -> f64) -> Sym<'r> {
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
    fn fuzzy_factor(basis: &FuzzyBasis, k: usize, x: Self) -> Self {
        x.un(Un::Fuzzy(k as u8, 0), |v| {
            let mut r = [0.0];
            basis.factor_series(k, v, &mut r);
            r[0]
        })
    }
}

impl Guarded for Sym<'_> {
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
