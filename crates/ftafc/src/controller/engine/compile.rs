//! From graph to tape: the instruction set ([`Op`], [`Instr`]), the compiled [`Tape`] of one
//! design (dead nodes dropped, one slot per instruction, the state-dependent slots marked) and
//! the cell that records it on first use.

use super::*;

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
    /// `r_d^(j)(a)`, the fuzzy factor of dimension `d` or a derivative, `k = d + 16 j`
    /// ([`fuzzy_k`]).
    Fuzzy,
    /// `x_k` from `alpha_{k-1}` (slot `a`) and the leaves.
    X,
    /// The rounding error of `alpha_{k-1} + z_k` (slot `a` holds `alpha_{k-1}`). The last op:
    /// [`Schedule`] numbers the ops up to it.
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

/// An instruction of a pass's order, with the slot it writes.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Placed {
    pub(crate) dst: u32,
    pub(crate) ins: Instr,
}

/// A stretch of a [`Schedule`]: `len` instructions of one op, all carrying tangents (`active`)
/// or none.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Run {
    pub(crate) op: Op,
    pub(crate) active: bool,
    pub(crate) len: u32,
}

/// The instructions of a tape reordered for a pass, as runs of one op.
///
/// A pass in the recorded order decodes and dispatches every instruction, and the next
/// instruction usually reads the result of the one before: at order 4 that took about 6.6 ns
/// per instruction (an indirect jump the processor cannot predict over 1762 instructions, then
/// a dependent load). Here the instructions are sorted by dependency level (1 + the highest
/// level of their operands; constants and inputs are level 0), inside a level by op (and, for
/// the pass with tangents, by whether the slot carries them), the op order reversed from one
/// level to the next so that a level's last run can continue into the next level's first. Each
/// run is then one loop over independent instructions. Every instruction computes what it
/// computed in the recorded order from the same operands, so values and tangents are the same
/// to the bit.
#[derive(Clone, Debug, Default)]
pub(crate) struct Schedule {
    pub(crate) order: Vec<Placed>,
    /// The runs, in the order of `order`.
    pub(crate) runs: Vec<Run>,
}

impl Schedule {
    /// The schedule of `code` (its first instruction writing slot `first`); with `active`
    /// (which slots carry tangents), runs do not mix slots that do and slots that do not.
    fn of(first: u32, code: &[Instr], active: Option<&[bool]>) -> Schedule {
        // Two kinds per op (its slots carry tangents or not), numbered by the op's place in
        // the enum.
        let kinds = 2 * (Op::Dz as usize + 1);
        let mut level = vec![0u32; first as usize + code.len()];
        let mut keyed = Vec::with_capacity(code.len());
        for (i, ins) in code.iter().enumerate() {
            let me = first as usize + i;
            let l = 1 + level[ins.a as usize].max(level[ins.b as usize]);
            level[me] = l;
            let on = active.is_some_and(|a| a[me]);
            let kind = 2 * ins.op as usize + usize::from(on);
            let kind = if l.is_multiple_of(2) {
                kinds - 1 - kind
            } else {
                kind
            };
            // (level, kind, index) packed into one key: at most 2e6 instructions (MAX_NODES)
            // fit in 32 bits, the 22 kinds in 8.
            keyed.push((u64::from(l) << 40) | ((kind as u64) << 32) | i as u64);
        }
        keyed.sort_unstable();
        let mut order = Vec::with_capacity(code.len());
        let mut runs: Vec<Run> = Vec::new();
        for &key in &keyed {
            let i = (key & 0xffff_ffff) as usize;
            let ins = code[i];
            let dst = first + i as u32;
            order.push(Placed { dst, ins });
            let on = active.is_some_and(|a| a[dst as usize]);
            match runs.last_mut() {
                Some(r) if r.op == ins.op && r.active == on => r.len += 1,
                _ => runs.push(Run {
                    op: ins.op,
                    active: on,
                    len: 1,
                }),
            }
        }
        Schedule { order, runs }
    }

    /// Each run with its instructions, in order.
    pub(crate) fn iter(&self) -> impl Iterator<Item = (Run, &[Placed])> {
        let mut at = 0;
        self.runs.iter().map(move |&r| {
            let run = &self.order[at..at + r.len as usize];
            at += r.len as usize;
            (r, run)
        })
    }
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
    pub(super) x: [u32; MAXN],
    /// `grads[m - 1]`: the gradient of `alpha_m` in the layout of the controller.
    pub(super) grads: Vec<Vec<u32>>,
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
    /// The order of the instructions in a pass of values: by dependency level, then by op
    /// ([`Schedule`]).
    pub(crate) values: Schedule,
    /// The order in a pass with tangents: by level, op and whether the slot carries them
    /// (depends on the state `x`, `z`, `thetahat`; only those do).
    pub(crate) tangents: Schedule,
    pub(crate) guards: Vec<(Guard, u32, u32)>,
    pub(crate) out: Outputs,
    pub(crate) fuzzy: FuzzyBasis,
    /// How many terms of each `r_d` the values of the tape's [`Op::Fuzzy`] instructions take
    /// (the highest derivative plus one; 0 for a dimension without one). A pass with tangents
    /// takes one more.
    pub(crate) fuzzy_terms: [usize; MAXN],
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

/// The parameter of an [`Op::Fuzzy`] instruction for dimension `d` and derivative `j`.
pub(crate) fn fuzzy_k(d: u8, j: u8) -> u8 {
    assert!(
        d < 16 && usize::from(j) + 1 < crate::law::fuzzy::MAX_SERIES,
        "fuzzy factor of dimension {d}, derivative {j}"
    );
    d + 16 * j
}

/// The dimension and derivative of an [`Op::Fuzzy`] instruction's parameter.
pub(crate) fn fuzzy_dj(k: u8) -> (usize, usize) {
    (usize::from(k % 16), usize::from(k / 16))
}

pub(super) static TAPE_ID: AtomicU64 = AtomicU64::new(1);

/// Largest graph the recorder builds before it gives up (the nested path is then used).
pub(super) const MAX_NODES: usize = 2_000_000;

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

    pub(super) fn compile(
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
                        Un::Fuzzy(d, j) => (Op::Fuzzy, fuzzy_k(d, j)),
                    };
                    (ins(op, k, sl(a), sl(a)), act(a))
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
        let mut fuzzy_terms = [0; MAXN];
        for ins in code.iter().filter(|i| i.op == Op::Fuzzy) {
            let (d, j) = fuzzy_dj(ins.k);
            fuzzy_terms[d] = fuzzy_terms[d].max(j + 1);
        }
        Tape {
            values: Schedule::of(first, &code, None),
            tangents: Schedule::of(first, &code, Some(&active)),
            fuzzy_terms,
            id: TAPE_ID.fetch_add(1, Ordering::Relaxed),
            n,
            slots: next as usize,
            consts,
            inputs,
            first,
            code,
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

    /// Number of runs of one op in the order of a pass of values (the tape's `Schedule`).
    pub fn runs(&self) -> usize {
        self.values.runs.len()
    }

    /// Number of graph nodes recorded, before the unused ones were dropped.
    pub fn recorded(&self) -> usize {
        self.recorded
    }
}
