//! C99 for an expression, for `ftafc export`: as one C expression over values (a plant's
//! rates), or as statements over truncated Taylor series (a reference's derivatives). The C
//! names the generated file defines are `FT_<FUNCTION>` for the math functions (so that one
//! text serves `double` and `float`), `ft_powi`, `ft_min`, `ft_max`, and the `ft_j_*`
//! series operations of [`crate::export`].

use super::{Expr, Func1, Func2, Node};
use std::fmt::Write;

/// A C literal for `v` in the file's real type: the shortest decimal that reads back as `v`
/// (`f32`: as `v` rounded to float, with the `f` suffix).
pub(crate) fn literal(v: f64, single: bool) -> String {
    if v.is_nan() {
        return "(FT_REAL)NAN".into();
    }
    if v.is_infinite() {
        return if v > 0.0 {
            "(FT_REAL)HUGE_VAL"
        } else {
            "(-(FT_REAL)HUGE_VAL)"
        }
        .into();
    }
    let s = if single {
        format!("{:e}f", v as f32)
    } else {
        format!("{v:e}")
    };
    if v < 0.0 || s.starts_with('-') {
        format!("({s})")
    } else {
        s
    }
}

fn func1(f: Func1) -> &'static str {
    match f {
        Func1::Sin => "FT_SIN",
        Func1::Cos => "FT_COS",
        Func1::Tan => "FT_TAN",
        Func1::Asin => "FT_ASIN",
        Func1::Acos => "FT_ACOS",
        Func1::Atan => "FT_ATAN",
        Func1::Sinh => "FT_SINH",
        Func1::Cosh => "FT_COSH",
        Func1::Tanh => "FT_TANH",
        Func1::Asinh => "FT_ASINH",
        Func1::Acosh => "FT_ACOSH",
        Func1::Atanh => "FT_ATANH",
        Func1::Exp => "FT_EXP",
        Func1::Ln => "FT_LOG",
        Func1::Log10 => "FT_LOG10",
        Func1::Sqrt => "FT_SQRT",
        Func1::Abs => "FT_FABS",
    }
}

fn value(n: &Node, vars: &[String], single: bool, out: &mut String) {
    let lit = |v: f64| literal(v, single);
    match n {
        Node::Const(c) => out.push_str(&lit(*c)),
        Node::Var(s) => out.push_str(&vars[*s]),
        Node::Neg(a) => {
            out.push_str("(-");
            value(a, vars, single, out);
            out.push(')');
        }
        Node::Sum(a, rest) | Node::Product(a, rest) => {
            let ops = if matches!(n, Node::Sum(..)) {
                [" + ", " - "]
            } else {
                [" * ", " / "]
            };
            out.push_str(&"(".repeat(rest.len() + 1));
            value(a, vars, single, out);
            out.push(')');
            for (flag, b) in rest {
                out.push_str(ops[usize::from(*flag)]);
                value(b, vars, single, out);
                out.push(')');
            }
        }
        Node::Powi(a, p) => {
            out.push_str("ft_powi(");
            value(a, vars, single, out);
            let _ = write!(out, ", {p})");
        }
        Node::Powf(a, p) => {
            out.push_str("FT_POW(");
            value(a, vars, single, out);
            let _ = write!(out, ", {})", lit(*p));
        }
        Node::Pow(a, b) => {
            out.push_str("FT_POW(");
            value(a, vars, single, out);
            out.push_str(", ");
            value(b, vars, single, out);
            out.push(')');
        }
        Node::Call1(f, a) => {
            out.push_str(func1(*f));
            out.push('(');
            value(a, vars, single, out);
            out.push(')');
        }
        Node::Call2(f, a, b) => {
            out.push_str(match f {
                Func2::Atan2 => "FT_ATAN2(",
                Func2::Min => "ft_min(",
                Func2::Max => "ft_max(",
            });
            value(a, vars, single, out);
            out.push_str(", ");
            value(b, vars, single, out);
            out.push(')');
        }
    }
}

impl Expr {
    /// The expression as one C expression; slot `k` is written `vars[k]`.
    pub(crate) fn to_c(&self, vars: &[String], single: bool) -> String {
        let mut s = String::new();
        value(&self.root, vars, single, &mut s);
        s
    }

    /// Statements that leave the truncated Taylor series (`FT_J` coefficients) of the
    /// expression in a series variable, whose name is returned; slot `k` is the series
    /// `vars[k]`. Temporaries are `j<prefix><count>`.
    pub(crate) fn to_c_series(
        &self,
        vars: &[String],
        single: bool,
        prefix: &str,
        out: &mut String,
    ) -> String {
        let mut count = 0;
        series(&self.root, vars, single, prefix, &mut count, out)
    }
}

fn series(
    n: &Node,
    vars: &[String],
    single: bool,
    prefix: &str,
    count: &mut usize,
    out: &mut String,
) -> String {
    fn fresh(prefix: &str, count: &mut usize, out: &mut String) -> String {
        *count += 1;
        let name = format!("j{prefix}{count}");
        let _ = writeln!(out, "    FT_REAL {name}[FT_J];");
        name
    }
    match n {
        Node::Const(c) => {
            let r = fresh(prefix, count, out);
            let _ = writeln!(out, "    ft_j_const({r}, {});", literal(*c, single));
            r
        }
        Node::Var(s) => vars[*s].clone(),
        Node::Neg(a) => {
            let a = series(a, vars, single, prefix, count, out);
            let r = fresh(prefix, count, out);
            let _ = writeln!(out, "    ft_j_neg({r}, {a});");
            r
        }
        Node::Sum(a, rest) | Node::Product(a, rest) => {
            let mut acc = series(a, vars, single, prefix, count, out);
            for (flag, b) in rest {
                let b = series(b, vars, single, prefix, count, out);
                let r = fresh(prefix, count, out);
                let op = match (matches!(n, Node::Sum(..)), *flag) {
                    (true, false) => "add",
                    (true, true) => "sub",
                    (false, false) => "mul",
                    (false, true) => "div",
                };
                let _ = writeln!(out, "    ft_j_{op}({r}, {acc}, {b});");
                acc = r;
            }
            acc
        }
        Node::Powi(a, p) => {
            let a = series(a, vars, single, prefix, count, out);
            let r = fresh(prefix, count, out);
            let _ = writeln!(out, "    ft_j_powi({r}, {a}, {p});");
            r
        }
        Node::Powf(a, p) => {
            let a = series(a, vars, single, prefix, count, out);
            let r = fresh(prefix, count, out);
            let _ = writeln!(out, "    ft_j_powf({r}, {a}, {});", literal(*p, single));
            r
        }
        Node::Pow(a, b) => {
            let a = series(a, vars, single, prefix, count, out);
            let b = series(b, vars, single, prefix, count, out);
            let r = fresh(prefix, count, out);
            let _ = writeln!(out, "    ft_j_pow({r}, {a}, {b});");
            r
        }
        Node::Call1(f, a) => {
            let a = series(a, vars, single, prefix, count, out);
            let r = fresh(prefix, count, out);
            let name = func1(*f)[3..].to_ascii_lowercase();
            let _ = writeln!(out, "    ft_j_{name}({r}, {a});");
            r
        }
        Node::Call2(f, a, b) => {
            let a = series(a, vars, single, prefix, count, out);
            let b = series(b, vars, single, prefix, count, out);
            let r = fresh(prefix, count, out);
            let name = match f {
                Func2::Atan2 => "atan2",
                Func2::Min => "min",
                Func2::Max => "max",
            };
            let _ = writeln!(out, "    ft_j_{name}({r}, {a}, {b});");
            r
        }
    }
}
