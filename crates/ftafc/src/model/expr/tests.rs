use super::*;

fn vars(names: &[&str]) -> Vec<String> {
    names.iter().map(|s| s.to_string()).collect()
}

fn ev(src: &str, x: f64) -> f64 {
    let v = vars(&["x"]);
    let c = vec![("m".to_string(), 0.5)];
    let e = Expr::parse(
        src,
        &Symbols {
            variables: &v,
            constants: &c,
        },
    )
    .unwrap();
    e.eval(&[x])
}

fn err(src: &str) -> ExprError {
    let v = vars(&["x", "t"]);
    Expr::parse(
        src,
        &Symbols {
            variables: &v,
            constants: &[],
        },
    )
    .unwrap_err()
}

#[test]
fn precedence() {
    assert_eq!(ev("-x^2", 3.0), -9.0);
    assert_eq!(ev("2^3^2", 0.0), 512.0);
    assert_eq!(ev("1 - 2 - 3", 0.0), -4.0);
    assert_eq!(ev("8 / 4 / 2", 0.0), 1.0);
    assert_eq!(ev("2 + 3 * 4", 0.0), 14.0);
    assert_eq!(ev("(2 + 3) * 4", 0.0), 20.0);
    assert_eq!(ev("2^-1", 0.0), 0.5);
    assert_eq!(ev("-2^2", 0.0), -4.0);
    assert_eq!(ev("--x", 2.0), 2.0);
    assert_eq!(ev("x*-x", 2.0), -4.0);
    assert!((ev("exp(-(x-1)^2)", 3.0) - (-4.0f64).exp()).abs() < 1e-15);
    assert_eq!(ev("2*m*x", 3.0), 3.0);
    assert!((ev("1.5e-3 + .5 + 2E2", 0.0) - 200.5015).abs() < 1e-12);
    assert_eq!(ev("x^0.5", 4.0), 2.0);
    assert_eq!(ev("2^x", 3.0), 8.0);
}

#[test]
fn every_function() {
    let x = 0.3f64;
    let cases: [(&str, f64); 22] = [
        ("sin(x)", x.sin()),
        ("cos(x)", x.cos()),
        ("tan(x)", x.tan()),
        ("asin(x)", x.asin()),
        ("acos(x)", x.acos()),
        ("atan(x)", x.atan()),
        ("sinh(x)", x.sinh()),
        ("cosh(x)", x.cosh()),
        ("tanh(x)", x.tanh()),
        ("asinh(x)", x.asinh()),
        ("acosh(1 + x)", (1.0 + x).acosh()),
        ("atanh(x)", x.atanh()),
        ("exp(x)", x.exp()),
        ("ln(x)", x.ln()),
        ("log10(x)", x.log10()),
        ("sqrt(x)", x.sqrt()),
        ("abs(-x)", x),
        ("atan2(x, -1)", x.atan2(-1.0)),
        ("min(x, 0.2)", 0.2),
        ("max(x, 0.2)", x),
        ("pi", std::f64::consts::PI),
        ("e", std::f64::consts::E),
    ];
    for (src, want) in cases {
        let got = ev(src, x);
        assert!((got - want).abs() < 1e-15, "{src}: {got} vs {want}");
    }
}

#[test]
fn function_derivatives_are_exact() {
    // d/dx of every function at x = 0.3 against Richardson central differences.
    let v = vars(&["x"]);
    for f in FUNC1.iter().map(|(n, _)| *n).chain(["atan2", "min", "max"]) {
        let src = match f {
            "acosh" => "acosh(1.5 + x)".to_string(),
            "atan2" | "min" | "max" => format!("{f}(x, 0.1)"),
            _ => format!("{f}(x)"),
        };
        let e = Expr::parse(
            &src,
            &Symbols {
                variables: &v,
                constants: &[],
            },
        )
        .unwrap();
        let d = e.eval(&[Dual64::new(0.3, 1.0)]).eps;
        let g = |h: f64| (e.eval(&[0.3 + h]) - e.eval(&[0.3 - h])) / (2.0 * h);
        let fd = (4.0 * g(1e-4) - g(2e-4)) / 3.0;
        assert!((d - fd).abs() < 1e-8, "{src}: {d} vs {fd}");
    }
}

/// Large, tiny and boundary arguments: the value agrees with f64 and every derivative (to
/// third order, nested duals) is finite where the function is, and matches differences.
#[test]
fn functions_stay_finite_with_their_derivatives() {
    use num_dual::{Dual3_64, Dual64, HyperDual64};
    let cases: [(&str, &[f64]); 11] = [
        (
            "tanh(x)",
            &[
                -1e4, -800.0, -25.0, -1e-300, 0.0, 1e-12, 0.3, 19.9, 20.1, 710.0, 1e300,
            ],
        ),
        (
            "asinh(x)",
            &[
                -1e300, -1e200, -1e9, -1.0, 0.0, 1e-300, 2.0, 1e8, 1.1e8, 1e160, 1e300,
            ],
        ),
        ("acosh(x)", &[1.0 + 1e-9, 2.0, 1e7, 1e8, 2e8, 1e200, 1e300]),
        ("sinh(x)", &[-700.0, -1e-300, 0.0, 3.0, 700.0]),
        ("cosh(x)", &[-700.0, 0.0, 1e-300, 700.0]),
        ("exp(x)", &[-1e4, -700.0, 0.0, 700.0]),
        ("atanh(x)", &[-0.999999, -1e-300, 0.0, 0.5, 0.999999]),
        // (Where a derivative itself exceeds f64, e.g. sqrt'' at 1e-300, it is not tested.)
        ("sqrt(x)", &[1e-100, 1e-10, 1.0, 1e300]),
        ("x^2.5", &[1e-300, 3.0, 1e100]),
        ("x^3", &[-1e100, -1e-300, 0.0, 2.0, 1e100]),
        ("x^-2", &[-1e100, 1e-50, 3.0, 1e100]),
    ];
    let names = vars(&["x"]);
    let sym = Symbols {
        variables: &names,
        constants: &[],
    };
    for (src, xs) in cases {
        let e = Expr::parse(src, &sym).unwrap();
        for &x in xs {
            let f = e.eval(&[x]);
            let reference = match src {
                "tanh(x)" => x.tanh(),
                "asinh(x)" => x.asinh(),
                "acosh(x)" => x.acosh(),
                "sinh(x)" => x.sinh(),
                "cosh(x)" => x.cosh(),
                "exp(x)" => x.exp(),
                "sqrt(x)" => x.sqrt(),
                "x^2.5" => x.powf(2.5),
                "x^3" => x.powi(3),
                "x^-2" => x.powi(-2),
                _ => x.atanh(),
            };
            assert!(
                (f - reference).abs() <= 4.0 * f64::EPSILON * reference.abs() || f == reference,
                "{src} at {x}: {f} vs {reference}"
            );
            if !f.is_finite() {
                continue;
            }
            let d1 = e.eval(&[Dual64::new(x, 1.0)]);
            let d2 = e.eval(&[HyperDual64::new(x, 1.0, 1.0, 0.0)]);
            let d3 = e.eval(&[Dual3_64::new(x, 1.0, 0.0, 0.0)]);
            for (k, v) in [
                (1, d1.eps),
                (2, d2.eps1eps2),
                (1, d3.v1),
                (2, d3.v2),
                (3, d3.v3),
            ] {
                assert!(v.is_finite(), "{src} at {x}: derivative {k} = {v}");
            }
            // First derivative against a central difference where one is meaningful.
            let h = 1e-6 * if x == 0.0 { 1e-3 } else { x.abs() };
            if x.abs() < 1e6
                && (src != "acosh(x)" || x - 1e3 * h > 1.0)
                && (src != "atanh(x)" || x.abs() + 1e3 * h < 1.0)
            {
                let fd = (e.eval(&[x + h]) - e.eval(&[x - h])) / (2.0 * h);
                // (No difference across the edge of the domain, e.g. sqrt near 0.)
                let h = if fd.is_finite() { h } else { continue };
                assert!(
                    (d1.eps - fd).abs()
                        <= 1e-5 * fd.abs() + 10.0 * f64::EPSILON * f.abs() / h + 10.0 * h * h,
                    "{src} at {x}: {} vs {fd}",
                    d1.eps
                );
            }
            // In the large-argument forms the derivative is the function's own.
            if src == "asinh(x)" && x.abs() > 1e8 && x.abs() < 1e150 {
                let exact = 1.0 / (1.0 + x * x).sqrt();
                assert!((d1.eps - exact).abs() <= 1e-15 * exact, "{src} at {x}");
            }
            if src == "tanh(x)" && x.abs() > 20.0 && x.abs() < 300.0 {
                let exact = 1.0 - x.tanh().powi(2);
                let c = 1.0 / x.cosh().powi(2);
                assert!(
                    (d1.eps - c).abs() <= 1e-12 * c + 1e-300,
                    "{src} at {x}: {} {c} {exact}",
                    d1.eps
                );
            }
        }
    }
}

#[test]
fn deep_nesting_is_an_error_and_flat_chains_work() {
    let names = vars(&["x"]);
    let sym = Symbols {
        variables: &names,
        constants: &[],
    };
    let deep = format!("{}x{}", "(".repeat(9000), ")".repeat(9000));
    let e = Expr::parse(&deep, &sym).unwrap_err();
    assert!(e.message.contains("nested deeper than 200"), "{e}");
    assert!(e.column <= 201 && e.column > 190, "{}", e.column);
    let minus = format!("{}x", "-".repeat(20000));
    assert!(Expr::parse(&minus, &sym).is_err());
    let pow = format!("x{}", "^x".repeat(5000));
    assert!(Expr::parse(&pow, &sym).is_err());
    let ok = format!("{}x{}", "(".repeat(150), ")".repeat(150));
    assert_eq!(Expr::parse(&ok, &sym).unwrap().eval(&[2.0]), 2.0);
    let flat = vec!["x"; 50000].join(" + ");
    let e = Expr::parse(&flat, &sym).unwrap();
    assert_eq!(e.eval(&[1.0]), 50000.0);
    let d = e.eval(&[num_dual::Dual64::new(1.0, 1.0)]);
    assert_eq!(d.eps, 50000.0);
    let prod = vec!["x"; 50000].join("*");
    assert_eq!(Expr::parse(&prod, &sym).unwrap().eval(&[1.0]), 1.0);
    let mixed = vec!["x"; 30000].join(" - ");
    assert_eq!(
        Expr::parse(&mixed, &sym).unwrap().eval(&[1.0]),
        1.0 - 29999.0
    );
}

#[test]
fn error_messages() {
    let e = err("sin(x) + sni(x)");
    assert_eq!(e.column, 10);
    assert_eq!(e.message, "unknown function 'sni'");
    let e = err("x + y");
    assert_eq!(e.column, 5);
    assert!(
        e.message.starts_with("unknown variable 'y'"),
        "{}",
        e.message
    );
    let e = err("(x + 1");
    assert_eq!(e.message, "expected ')', found end of expression");
    let e = err("x + * 2");
    assert_eq!(e.column, 5);
    assert!(e.message.starts_with("expected a number"));
    let e = err("x $ 2");
    assert_eq!(
        (e.column, e.message.as_str()),
        (3, "unexpected character '$'")
    );
    let e = err("atan2(x)");
    assert_eq!(e.message, "function 'atan2' takes 2 arguments, got 1");
    let e = err("sin(x, t)");
    assert_eq!(e.message, "function 'sin' takes 1 argument, got 2");
    let e = err("");
    assert_eq!(e.message, "empty expression");
    let e = err("x 2");
    assert!(e.message.starts_with("expected an operator"));
    let e = err("sin + 1");
    assert!(e.message.contains("needs parentheses"));
    let e = err("1..2");
    assert!(e.message.starts_with("malformed number"));
}

#[test]
fn reference_derivatives_to_order_five() {
    let v = vars(&["t"]);
    let e = Expr::parse(
        "2*cos(t)",
        &Symbols {
            variables: &v,
            constants: &[],
        },
    )
    .unwrap();
    let t = 0.7f64;
    let mut out = [0.0; 6];
    e.time_derivatives(0, 1, t, &mut out);
    let want = [
        2.0 * t.cos(),
        -2.0 * t.sin(),
        -2.0 * t.cos(),
        2.0 * t.sin(),
        2.0 * t.cos(),
        -2.0 * t.sin(),
    ];
    for k in 0..6 {
        assert!(
            (out[k] - want[k]).abs() < 1e-14,
            "order {k}: {} vs {}",
            out[k],
            want[k]
        );
    }
    let e = Expr::parse(
        "0.4*sin(t) + 0.2*cos(0.5*t) + t^3",
        &Symbols {
            variables: &v,
            constants: &[],
        },
    )
    .unwrap();
    let mut out = [0.0; 5];
    e.time_derivatives(0, 1, t, &mut out);
    let want3 = -0.4 * t.cos() + 0.2 * 0.125 * (0.5 * t).sin() + 6.0;
    assert!((out[3] - want3).abs() < 1e-14);
    let want4 = 0.4 * t.sin() + 0.2 * 0.0625 * (0.5 * t).cos();
    assert!((out[4] - want4).abs() < 1e-14);
}

#[test]
fn postfix_evaluation_equals_the_tree_to_the_bit() {
    let names = vars(&["t", "x", "y", "u"]);
    let c = vec![("m".to_string(), 0.7)];
    let sym = Symbols {
        variables: &names,
        constants: &c,
    };
    let sources = [
        "0.1*x*y - 0.2*x + (1 + x^2)*u",
        "-(x - 2*y)/(3 + u^2) + m*sin(t)*cos(10*t)",
        "atan2(y, x) + min(x, y)*max(u, -1) - abs(x - y)",
        "exp(-(x - 1)^2/0.3) + ln(1 + x^2) + log10(2 + y^2) + sqrt(4 + u^2)",
        "tan(0.3*x) + asin(0.1*y) + acos(0.2*u) + atan(x*y)",
        "sinh(0.1*x) + cosh(0.2*y) + tanh(30*u) + asinh(x) + acosh(2 + y^2) + atanh(0.3*u)",
        "x^2.5 + 2^x + x^y + (1 + y^2)^-1.5 - -x",
        "((((x + 1)*(y - 2))/((u + 3)*(x - 4))) + ((t*x - y*u)/(1 + t^2)))*(x + (y + (u + (t + (x + 1)))))",
        "x - y - u - t + x*y/u/(1 + t) - (x - (y - (u - (t - x))))",
    ];
    let point: [f64; 4] = [0.4, 0.9, -0.6, 1.3];
    for src in sources {
        let e = Expr::parse(src, &sym).unwrap();
        assert!(e.height <= STACK, "{src}: height {}", e.height);
        let (a, b) = (e.eval(&point), e.eval_tree(&point));
        assert_eq!(a.to_bits(), b.to_bits(), "{src}: {a} against {b}");
        // First-order duals along x, and jets in t (the reference derivatives).
        let d: Vec<Dual64> = point
            .iter()
            .enumerate()
            .map(|(k, &v)| Dual64::new(v, if k == 1 { 1.0 } else { 0.0 }))
            .collect();
        let (a, b) = (e.eval(&d), e.eval_tree(&d));
        assert_eq!(
            (a.re.to_bits(), a.eps.to_bits()),
            (b.re.to_bits(), b.eps.to_bits()),
            "{src}"
        );
        type J = num_dual::Dual<Dual64>;
        let j: Vec<J> = point
            .iter()
            .enumerate()
            .map(|(k, &v)| {
                if k == 0 {
                    J::new(Dual64::new(v, 1.0), Dual64::from(1.0))
                } else {
                    J::from(v)
                }
            })
            .collect();
        let (a, b) = (e.eval(&j), e.eval_tree(&j));
        let bits = |z: J| [z.re.re, z.re.eps, z.eps.re, z.eps.eps].map(f64::to_bits);
        assert_eq!(bits(a), bits(b), "{src}");
    }
    // Operands piled higher than the stack on the call stack: a stack on the heap.
    let tall = format!("x{}", "^(1 + 0.01*x".repeat(STACK + 4)) + &")".repeat(STACK + 4);
    let e = Expr::parse(&tall, &sym).unwrap();
    assert!(e.height > STACK, "height {}", e.height);
    assert_eq!(e.eval(&point).to_bits(), e.eval_tree(&point).to_bits());
    // A right-nested chain as high as the stack allows still runs in postfix.
    let edge = (0..STACK - 1).map(|_| "(x + ").collect::<String>() + "y" + &")".repeat(STACK - 1);
    let e = Expr::parse(&edge, &sym).unwrap();
    assert_eq!(e.height, STACK);
    assert_eq!(e.eval(&point).to_bits(), e.eval_tree(&point).to_bits());
}
