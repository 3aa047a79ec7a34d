//! The expression language of scenario files: plants `f_i`, disturbances `d_i` and references
//! `y_d(t)`, evaluated over any [`Scalar`] so the solver gets exact Jacobians and the controller
//! exact reference derivatives.
//!
//! Grammar (usual precedence, `^` right-associative and binding tighter than unary minus,
//! so `-x^2 = -(x^2)` and `2^3^2 = 2^(3^2)`):
//!
//! ```text
//! expr    := term (("+" | "-") term)*
//! term    := unary (("*" | "/") unary)*
//! unary   := ("-" | "+") unary | power
//! power   := atom ("^" unary)?
//! atom    := number | name | name "(" expr ("," expr)* ")" | "(" expr ")"
//! ```
//!
//! Functions: `sin cos tan asin acos atan sinh cosh tanh asinh acosh atanh exp ln log10 sqrt
//! abs` (one argument), `atan2(y, x) min(a, b) max(a, b)` (two). Constants `pi`, `e`.

use crate::scalar::Scalar;
use num_dual::Dual64;
use std::fmt;

/// A parse or name-resolution error, with the 1-based character column where it applies.
#[derive(Clone, Debug, PartialEq)]
pub struct ExprError {
    /// 1-based column (in characters) of the offending token.
    pub column: usize,
    /// What went wrong and what was expected.
    pub message: String,
}

impl fmt::Display for ExprError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "column {}: {}", self.column, self.message)
    }
}

impl std::error::Error for ExprError {}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Func1 {
    Sin,
    Cos,
    Tan,
    Asin,
    Acos,
    Atan,
    Sinh,
    Cosh,
    Tanh,
    Asinh,
    Acosh,
    Atanh,
    Exp,
    Ln,
    Log10,
    Sqrt,
    Abs,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Func2 {
    Atan2,
    Min,
    Max,
}

const FUNC1: [(&str, Func1); 17] = [
    ("sin", Func1::Sin),
    ("cos", Func1::Cos),
    ("tan", Func1::Tan),
    ("asin", Func1::Asin),
    ("acos", Func1::Acos),
    ("atan", Func1::Atan),
    ("sinh", Func1::Sinh),
    ("cosh", Func1::Cosh),
    ("tanh", Func1::Tanh),
    ("asinh", Func1::Asinh),
    ("acosh", Func1::Acosh),
    ("atanh", Func1::Atanh),
    ("exp", Func1::Exp),
    ("ln", Func1::Ln),
    ("log10", Func1::Log10),
    ("sqrt", Func1::Sqrt),
    ("abs", Func1::Abs),
];

const FUNC2: [(&str, Func2); 3] = [
    ("atan2", Func2::Atan2),
    ("min", Func2::Min),
    ("max", Func2::Max),
];

#[derive(Clone, Debug, PartialEq)]
enum Node {
    Const(f64),
    Var(usize),
    Neg(Box<Node>),
    /// `a0 +- a1 +- ...`, left to right (`true`: subtract). A flat chain is one node, so
    /// long sums neither recurse deeply nor drop recursively.
    Sum(Box<Node>, Vec<(bool, Node)>),
    /// `a0 */ a1 */ ...`, left to right (`true`: divide).
    Product(Box<Node>, Vec<(bool, Node)>),
    /// Power with a constant integer exponent.
    Powi(Box<Node>, i32),
    /// Power with a constant real exponent.
    Powf(Box<Node>, f64),
    /// Power with a variable exponent.
    Pow(Box<Node>, Box<Node>),
    Call1(Func1, Box<Node>),
    Call2(Func2, Box<Node>, Box<Node>),
}

/// A compiled expression over a fixed list of variables (slots).
#[derive(Clone, Debug, PartialEq)]
pub struct Expr {
    root: Node,
    /// The tree in postfix order, what [`Expr::eval`] runs (the tree itself is what the C
    /// export prints).
    code: Vec<Ins>,
    /// The most operands [`Expr::code`] holds at once.
    height: usize,
    used: Vec<bool>,
    source: String,
}

/// One instruction of an expression in postfix order: push a value, or replace the top one or
/// two values by the result of an operation on them (the left operand below the right one).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Ins {
    Const(f64),
    Var(usize),
    Neg,
    Add,
    Sub,
    Mul,
    Div,
    Powi(i32),
    Powf(f64),
    Pow,
    Call1(Func1),
    Call2(Func2),
}

/// The stack of the postfix evaluation kept on the call stack: expressions whose operands pile
/// up higher get one on the heap.
const STACK: usize = 16;

/// Appends `n` in postfix order to `code`; returns the stack height it needs.
fn postfix(n: &Node, code: &mut Vec<Ins>) -> usize {
    match n {
        Node::Const(c) => {
            code.push(Ins::Const(*c));
            1
        }
        Node::Var(s) => {
            code.push(Ins::Var(*s));
            1
        }
        Node::Neg(a) => {
            let h = postfix(a, code);
            code.push(Ins::Neg);
            h
        }
        Node::Sum(a, rest) | Node::Product(a, rest) => {
            let sum = matches!(n, Node::Sum(..));
            let mut h = postfix(a, code);
            for (inverse, b) in rest {
                h = h.max(1 + postfix(b, code));
                code.push(match (sum, inverse) {
                    (true, false) => Ins::Add,
                    (true, true) => Ins::Sub,
                    (false, false) => Ins::Mul,
                    (false, true) => Ins::Div,
                });
            }
            h
        }
        Node::Powi(a, p) => {
            let h = postfix(a, code);
            code.push(Ins::Powi(*p));
            h
        }
        Node::Powf(a, p) => {
            let h = postfix(a, code);
            code.push(Ins::Powf(*p));
            h
        }
        Node::Pow(a, b) => {
            let h = postfix(a, code).max(1 + postfix(b, code));
            code.push(Ins::Pow);
            h
        }
        Node::Call1(f, a) => {
            let h = postfix(a, code);
            code.push(Ins::Call1(*f));
            h
        }
        Node::Call2(f, a, b) => {
            let h = postfix(a, code).max(1 + postfix(b, code));
            code.push(Ins::Call2(*f));
            h
        }
    }
}

/// What a name in an expression may refer to.
pub struct Symbols<'a> {
    /// Variable names, by slot.
    pub variables: &'a [String],
    /// Named constants.
    pub constants: &'a [(String, f64)],
}

#[derive(Clone, Debug, PartialEq)]
enum Tok {
    Num(f64),
    Name(String),
    Op(char),
    End,
}

/// Deepest nesting of an expression (parentheses, signs, calls, powers).
pub const MAX_DEPTH: usize = 200;

struct Parser<'s> {
    toks: Vec<(Tok, usize)>,
    pos: usize,
    depth: usize,
    sym: &'s Symbols<'s>,
    used: Vec<bool>,
}

fn lex(src: &str) -> Result<Vec<(Tok, usize)>, ExprError> {
    let chars: Vec<char> = src.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let col = i + 1;
        if c.is_whitespace() {
            i += 1;
        } else if c.is_ascii_digit()
            || (c == '.' && chars.get(i + 1).is_some_and(|d| d.is_ascii_digit()))
        {
            let start = i;
            while i < chars.len() && (chars[i].is_ascii_digit() || chars[i] == '.') {
                i += 1;
            }
            if i < chars.len() && (chars[i] == 'e' || chars[i] == 'E') {
                let mut j = i + 1;
                if j < chars.len() && (chars[j] == '+' || chars[j] == '-') {
                    j += 1;
                }
                if j < chars.len() && chars[j].is_ascii_digit() {
                    i = j;
                    while i < chars.len() && chars[i].is_ascii_digit() {
                        i += 1;
                    }
                }
            }
            let text: String = chars[start..i].iter().collect();
            let v: f64 = text.parse().map_err(|_| ExprError {
                column: col,
                message: format!("malformed number '{text}'"),
            })?;
            out.push((Tok::Num(v), col));
        } else if c.is_alphabetic() || c == '_' {
            let start = i;
            while i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            out.push((Tok::Name(chars[start..i].iter().collect()), col));
        } else if "+-*/^(),".contains(c) {
            out.push((Tok::Op(c), col));
            i += 1;
        } else {
            return Err(ExprError {
                column: col,
                message: format!("unexpected character '{c}'"),
            });
        }
    }
    out.push((Tok::End, chars.len() + 1));
    Ok(out)
}

impl Parser<'_> {
    fn peek(&self) -> &Tok {
        &self.toks[self.pos].0
    }
    fn col(&self) -> usize {
        self.toks[self.pos].1
    }
    fn err<T>(&self, message: String) -> Result<T, ExprError> {
        Err(ExprError {
            column: self.col(),
            message,
        })
    }
    fn describe(t: &Tok) -> String {
        match t {
            Tok::Num(v) => format!("number {v}"),
            Tok::Name(n) => format!("'{n}'"),
            Tok::Op(c) => format!("'{c}'"),
            Tok::End => "end of expression".into(),
        }
    }
    fn expect(&mut self, c: char) -> Result<(), ExprError> {
        if *self.peek() == Tok::Op(c) {
            self.pos += 1;
            Ok(())
        } else {
            let found = Self::describe(self.peek());
            self.err(format!("expected '{c}', found {found}"))
        }
    }

    fn expr(&mut self) -> Result<Node, ExprError> {
        let first = self.term()?;
        let mut rest = Vec::new();
        while let Tok::Op(c @ ('+' | '-')) = self.peek() {
            let sub = *c == '-';
            self.pos += 1;
            rest.push((sub, self.term()?));
        }
        Ok(if rest.is_empty() {
            first
        } else {
            Node::Sum(Box::new(first), rest)
        })
    }

    fn term(&mut self) -> Result<Node, ExprError> {
        let first = self.unary()?;
        let mut rest = Vec::new();
        while let Tok::Op(c @ ('*' | '/')) = self.peek() {
            let div = *c == '/';
            self.pos += 1;
            rest.push((div, self.unary()?));
        }
        Ok(if rest.is_empty() {
            first
        } else {
            Node::Product(Box::new(first), rest)
        })
    }

    /// Every nesting (parentheses, a call's arguments, a sign, an exponent) passes here once:
    /// the depth is bounded, and with it the recursion of parsing, evaluation and drop.
    fn unary(&mut self) -> Result<Node, ExprError> {
        if self.depth >= MAX_DEPTH {
            return self.err(format!(
                "nested deeper than {MAX_DEPTH} levels (parentheses, signs, calls or powers)"
            ));
        }
        self.depth += 1;
        let r = self.unary_inner();
        self.depth -= 1;
        r
    }

    fn unary_inner(&mut self) -> Result<Node, ExprError> {
        match self.peek() {
            Tok::Op('-') => {
                self.pos += 1;
                Ok(match self.unary()? {
                    Node::Const(v) => Node::Const(-v),
                    n => Node::Neg(Box::new(n)),
                })
            }
            Tok::Op('+') => {
                self.pos += 1;
                self.unary()
            }
            _ => self.power(),
        }
    }

    fn power(&mut self) -> Result<Node, ExprError> {
        let base = self.atom()?;
        if *self.peek() != Tok::Op('^') {
            return Ok(base);
        }
        self.pos += 1;
        let exp = self.unary()?;
        Ok(match exp {
            Node::Const(p) if p.fract() == 0.0 && p.abs() <= 1024.0 => {
                Node::Powi(Box::new(base), p as i32)
            }
            Node::Const(p) => Node::Powf(Box::new(base), p),
            e => Node::Pow(Box::new(base), Box::new(e)),
        })
    }

    fn atom(&mut self) -> Result<Node, ExprError> {
        let col = self.col();
        match self.peek().clone() {
            Tok::Num(v) => {
                self.pos += 1;
                Ok(Node::Const(v))
            }
            Tok::Op('(') => {
                self.pos += 1;
                let e = self.expr()?;
                self.expect(')')?;
                Ok(e)
            }
            Tok::Name(name) => {
                self.pos += 1;
                if *self.peek() == Tok::Op('(') {
                    return self.call(&name, col);
                }
                if let Some(slot) = self.sym.variables.iter().position(|v| *v == name) {
                    self.used[slot] = true;
                    return Ok(Node::Var(slot));
                }
                if let Some((_, v)) = self.sym.constants.iter().find(|(n, _)| *n == name) {
                    return Ok(Node::Const(*v));
                }
                match name.as_str() {
                    "pi" => Ok(Node::Const(std::f64::consts::PI)),
                    "e" => Ok(Node::Const(std::f64::consts::E)),
                    _ => {
                        let hint = if FUNC1.iter().any(|(n, _)| *n == name)
                            || FUNC2.iter().any(|(n, _)| *n == name)
                        {
                            format!("'{name}' is a function and needs parentheses")
                        } else {
                            let known: Vec<&str> =
                                self.sym.variables.iter().map(|s| s.as_str()).collect();
                            format!(
                                "unknown variable '{name}' (known here: {})",
                                known.join(", ")
                            )
                        };
                        Err(ExprError {
                            column: col,
                            message: hint,
                        })
                    }
                }
            }
            t => self.err(format!(
                "expected a number, a name or '(', found {}",
                Self::describe(&t)
            )),
        }
    }

    fn call(&mut self, name: &str, col: usize) -> Result<Node, ExprError> {
        self.expect('(')?;
        let mut args = vec![self.expr()?];
        while *self.peek() == Tok::Op(',') {
            self.pos += 1;
            args.push(self.expr()?);
        }
        self.expect(')')?;
        if let Some((_, f)) = FUNC1.iter().find(|(n, _)| *n == name) {
            if args.len() != 1 {
                return Err(ExprError {
                    column: col,
                    message: format!("function '{name}' takes 1 argument, got {}", args.len()),
                });
            }
            return Ok(Node::Call1(*f, Box::new(args.pop().expect("one argument"))));
        }
        if let Some((_, f)) = FUNC2.iter().find(|(n, _)| *n == name) {
            if args.len() != 2 {
                return Err(ExprError {
                    column: col,
                    message: format!("function '{name}' takes 2 arguments, got {}", args.len()),
                });
            }
            let b = args.pop().expect("two arguments");
            let a = args.pop().expect("two arguments");
            return Ok(Node::Call2(*f, Box::new(a), Box::new(b)));
        }
        Err(ExprError {
            column: col,
            message: format!("unknown function '{name}'"),
        })
    }
}

/// Beyond this `|x|`, `asinh` and `acosh` are `ln(2|x|)` to within 1e-17 relative (the next
/// term is `1/(4x^2)`), and `tanh` is `(1 - e)/(1 + e)`, `e = exp(-2|x|) < 5e-18`.
const LARGE: f64 = 1e8;
const TANH_LARGE: f64 = 20.0;

/// `tanh` with every derivative finite: num-dual's `sinh / cosh` is NaN past `|x| = 710`.
fn tanh<D: Scalar>(x: D) -> D {
    if x.re().abs() <= TANH_LARGE {
        return x.tanh();
    }
    let neg = x.re() < 0.0;
    let ax = if neg { -x } else { x };
    let e = (ax * D::from(-2.0)).exp();
    let t = (D::from(1.0) - e) / (D::from(1.0) + e);
    if neg { -t } else { t }
}

/// `asinh` with every derivative finite: num-dual's derivatives square `x` (infinite past
/// `|x| = 1.3e154`, NaN in the third).
fn asinh<D: Scalar>(x: D) -> D {
    if x.re().abs() <= LARGE {
        return x.asinh();
    }
    let neg = x.re() < 0.0;
    let ax = if neg { -x } else { x };
    let a = ax.ln() + D::from(std::f64::consts::LN_2);
    if neg { -a } else { a }
}

/// `acosh` with every derivative finite (as [`asinh`]).
fn acosh<D: Scalar>(x: D) -> D {
    if x.re() <= LARGE {
        return x.acosh();
    }
    x.ln() + D::from(std::f64::consts::LN_2)
}

/// `f(x)` as the expression language defines it.
fn call1<D: Scalar>(f: Func1, x: D) -> D {
    match f {
        Func1::Sin => x.sin(),
        Func1::Cos => x.cos(),
        Func1::Tan => x.tan(),
        Func1::Asin => x.asin(),
        Func1::Acos => x.acos(),
        Func1::Atan => x.atan(),
        Func1::Sinh => x.sinh(),
        Func1::Cosh => x.cosh(),
        Func1::Tanh => tanh(x),
        Func1::Asinh => asinh(x),
        Func1::Acosh => acosh(x),
        Func1::Atanh => x.atanh(),
        Func1::Exp => x.exp(),
        Func1::Ln => x.ln(),
        Func1::Log10 => x.log10(),
        Func1::Sqrt => x.sqrt(),
        Func1::Abs => {
            if x.re() < 0.0 {
                -x
            } else {
                x
            }
        }
    }
}

/// `f(x, y)` as the expression language defines it.
fn call2<D: Scalar>(f: Func2, x: D, y: D) -> D {
    match f {
        Func2::Atan2 => x.atan2(y),
        Func2::Min => {
            if y.re() < x.re() {
                y
            } else {
                x
            }
        }
        Func2::Max => {
            if y.re() > x.re() {
                y
            } else {
                x
            }
        }
    }
}

/// Evaluates postfix `code` on the stack `st` (at least as many values as the code's height):
/// each node computes what the tree's node computes (`eval_node`, the tests' reference), from
/// the same operands in the same order, so the values are the same to the bit.
#[inline(always)]
fn eval_postfix<D: Scalar>(code: &[Ins], v: &[D], st: &mut [D]) -> D {
    let mut sp = 0;
    for ins in code {
        match *ins {
            Ins::Const(c) => {
                st[sp] = D::from(c);
                sp += 1;
            }
            Ins::Var(s) => {
                st[sp] = v[s];
                sp += 1;
            }
            Ins::Neg => st[sp - 1] = -st[sp - 1],
            Ins::Powi(p) => st[sp - 1] = st[sp - 1].powi(p),
            Ins::Powf(p) => st[sp - 1] = st[sp - 1].powf(p),
            Ins::Call1(f) => st[sp - 1] = call1(f, st[sp - 1]),
            op => {
                sp -= 1;
                let (a, b) = (st[sp - 1], st[sp]);
                st[sp - 1] = match op {
                    Ins::Add => a + b,
                    Ins::Sub => a - b,
                    Ins::Mul => a * b,
                    Ins::Div => a / b,
                    Ins::Pow => a.powd(b),
                    Ins::Call2(f) => call2(f, a, b),
                    _ => unreachable!("unary and leaf instructions are matched above"),
                };
            }
        }
    }
    st[0]
}

/// The expression's value by walking its tree: the definition the postfix evaluation is
/// tested against.
#[cfg(test)]
fn eval_node<D: Scalar>(n: &Node, v: &[D]) -> D {
    match n {
        Node::Const(c) => D::from(*c),
        Node::Var(s) => v[*s],
        Node::Neg(a) => -eval_node(a, v),
        Node::Sum(a, rest) => rest.iter().fold(eval_node(a, v), |acc, (sub, b)| {
            let b = eval_node(b, v);
            if *sub { acc - b } else { acc + b }
        }),
        Node::Product(a, rest) => rest.iter().fold(eval_node(a, v), |acc, (div, b)| {
            let b = eval_node(b, v);
            if *div { acc / b } else { acc * b }
        }),
        Node::Powi(a, p) => eval_node(a, v).powi(*p),
        Node::Powf(a, p) => eval_node(a, v).powf(*p),
        Node::Pow(a, b) => eval_node(a, v).powd(eval_node(b, v)),
        Node::Call1(f, a) => call1(*f, eval_node(a, v)),
        Node::Call2(f, a, b) => {
            let x = eval_node(a, v);
            let y = eval_node(b, v);
            call2(*f, x, y)
        }
    }
}

impl Expr {
    /// Parses `src` against the names of `symbols`.
    pub fn parse(src: &str, symbols: &Symbols<'_>) -> Result<Expr, ExprError> {
        let toks = lex(src)?;
        let mut p = Parser {
            toks,
            pos: 0,
            depth: 0,
            sym: symbols,
            used: vec![false; symbols.variables.len()],
        };
        if *p.peek() == Tok::End {
            return p.err("empty expression".into());
        }
        let root = p.expr()?;
        if *p.peek() != Tok::End {
            let found = Parser::describe(p.peek());
            return p.err(format!(
                "expected an operator or the end of the expression, found {found}"
            ));
        }
        let mut code = Vec::new();
        let height = postfix(&root, &mut code);
        Ok(Expr {
            root,
            code,
            height,
            used: p.used,
            source: src.to_string(),
        })
    }

    /// Evaluates over any scalar; `vars` are the slot values.
    pub fn eval<D: Scalar>(&self, vars: &[D]) -> D {
        if self.height <= STACK {
            eval_postfix(&self.code, vars, &mut [D::from(0.0); STACK])
        } else {
            eval_postfix(&self.code, vars, &mut vec![D::from(0.0); self.height])
        }
    }

    /// The value by walking the tree (what [`Expr::eval`] must equal).
    #[cfg(test)]
    fn eval_tree<D: Scalar>(&self, vars: &[D]) -> D {
        eval_node(&self.root, vars)
    }

    /// Whether slot `k` appears in the expression.
    pub fn uses(&self, slot: usize) -> bool {
        self.used.get(slot).copied().unwrap_or(false)
    }

    /// Column (1-based) of the first use of the variable `name`, for error messages.
    pub fn column_of(&self, name: &str) -> Option<usize> {
        let toks = lex(&self.source).ok()?;
        toks.iter()
            .find_map(|(t, c)| (*t == Tok::Name(name.to_string())).then_some(*c))
    }

    /// The source text.
    pub fn source(&self) -> &str {
        &self.source
    }
}

/// Truncated Taylor jets in one variable, built from nested num-dual numbers: seeding
/// `t_k = t + eps` at every level makes the all-`eps` component of depth `j` the `j`-th
/// derivative.
trait Jet: Scalar {
    fn seed(t: f64) -> Self;
    fn write(&self, out: &mut [f64]);
}

impl Jet for f64 {
    fn seed(t: f64) -> Self {
        t
    }
    fn write(&self, out: &mut [f64]) {
        out[0] = *self;
    }
}

impl<T: Jet> Jet for num_dual::Dual<T> {
    fn seed(t: f64) -> Self {
        num_dual::Dual::new(T::seed(t), T::from(1.0))
    }
    fn write(&self, out: &mut [f64]) {
        let k = out.len() - 1;
        self.re.write(&mut out[..k]);
        let mut tmp = [0.0; 8];
        self.eps.write(&mut tmp[..k]);
        out[k] = tmp[k - 1];
    }
}

fn jet<J: Jet>(e: &Expr, slot: usize, nvars: usize, t: f64, out: &mut [f64]) {
    let mut vars = [J::from(0.0); 8];
    vars[slot] = J::seed(t);
    e.eval(&vars[..nvars]).write(out);
}

impl Expr {
    /// Writes `d^j/dt^j expr` for `j = 0..out.len()` (at most 8) into `out`, exactly (automatic
    /// differentiation), where slot `slot` of `nvars` is `t` and all other slots are 0.
    pub fn time_derivatives(&self, slot: usize, nvars: usize, t: f64, out: &mut [f64]) {
        type D1 = Dual64;
        type D2 = num_dual::Dual<D1>;
        type D3 = num_dual::Dual<D2>;
        type D4 = num_dual::Dual<D3>;
        type D5 = num_dual::Dual<D4>;
        type D6 = num_dual::Dual<D5>;
        type D7 = num_dual::Dual<D6>;
        match out.len() {
            0 => {}
            1 => jet::<f64>(self, slot, nvars, t, out),
            2 => jet::<D1>(self, slot, nvars, t, out),
            3 => jet::<D2>(self, slot, nvars, t, out),
            4 => jet::<D3>(self, slot, nvars, t, out),
            5 => jet::<D4>(self, slot, nvars, t, out),
            6 => jet::<D5>(self, slot, nvars, t, out),
            7 => jet::<D6>(self, slot, nvars, t, out),
            _ => jet::<D7>(self, slot, nvars, t, &mut out[..8]),
        }
    }
}

pub(crate) mod c;

#[cfg(test)]
mod tests;
