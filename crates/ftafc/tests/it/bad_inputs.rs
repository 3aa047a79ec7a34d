//! Every bad scenario gets an error naming the file, the key path, the line and the column.

use ftafc::scenario;

const BASE: &str = include_str!("../../../../examples/paper-example-1.toml");
const EXPR: &str = include_str!("../../../../examples/third-order.toml");

/// `(what, text, key, needle)`: the error must name `key`, and its line must be the first line
/// of `text` containing `needle` (or 0 to skip the line check).
fn cases() -> Vec<(&'static str, String, &'static str, &'static str)> {
    let r = |a: &str, b: &str| BASE.replacen(a, b, 1);
    let e = |a: &str, b: &str| EXPR.replacen(a, b, 1);
    let im = |body: &str| {
        BASE.replacen(
            "[simulation]",
            &format!("[implementation]\n{body}\n\n[simulation]"),
            1,
        )
    };
    let long_name = format!("name = \"{}\"", "n".repeat(201));
    vec![
        (
            "a name of 201 characters (it titles every figure and console line)",
            r("name = \"paper-example-1\"", &long_name),
            "name",
            "name = ",
        ),
        (
            "malformed TOML",
            r("lambda = 0.3", "lambda = 0.3.1"),
            "performance.lambda",
            "lambda = 0.3.1",
        ),
        (
            "unclosed array",
            r("k = [3.2, 8.0]", "k = [3.2, 8.0"),
            "performance",
            "[performance]",
        ),
        (
            "unknown top-level key",
            r("name = \"paper-example-1\"", "name = \"x\"\nspeed = 3"),
            "speed",
            "speed = 3",
        ),
        (
            "unknown nested key",
            r("tau = 1.0", "tau = 1.0\ngamma = 2.0"),
            "performance.gamma",
            "gamma = 2.0",
        ),
        (
            "missing key",
            r("tau = 1.0\n", ""),
            "performance.tau",
            "[performance]",
        ),
        (
            "missing table",
            r("[reference]\ny = \"2*cos(t)\"\n", ""),
            "reference",
            "",
        ),
        (
            "wrong type",
            r("mu0 = 1.0", "mu0 = \"one\""),
            "performance.mu0",
            "mu0 = \"one\"",
        ),
        (
            "wrong element type",
            r("k = [6.4, 3.2]", "k = [6.4, \"a\"]"),
            "controller.k",
            "k = [6.4, \"a\"]",
        ),
        (
            "vector length",
            r("k = [6.4, 3.2]", "k = [6.4, 3.2, 1.0]"),
            "controller.k",
            "k = [6.4, 3.2, 1.0]",
        ),
        (
            "initial state length",
            r("initial_state = [2.5, 0.1]", "initial_state = [2.5]"),
            "plant.initial_state",
            "initial_state",
        ),
        (
            "NaN",
            r("mu0 = 1.0", "mu0 = nan"),
            "performance.mu0",
            "mu0 = nan",
        ),
        (
            "inf",
            r("a = [1.0, 1.0]", "a = [1.0, inf]"),
            "controller.a[2]",
            "a = [1.0, inf]",
        ),
        (
            "negative gain",
            r("k = [6.4, 3.2]", "k = [-6.4, 3.2]"),
            "controller.k[1]",
            "k = [-6.4, 3.2]",
        ),
        (
            "zero gain",
            r("beta = [5.0, 5.0]", "beta = [5.0, 0.0]"),
            "controller.beta[2]",
            "beta = [5.0, 0.0]",
        ),
        (
            "zero sigma",
            r("sigma = [5.0, 5.0]", "sigma = [0, 5.0]"),
            "controller.sigma[1]",
            "sigma = [0, 5.0]",
        ),
        (
            "lambda >= 1/n",
            r("lambda = 0.3", "lambda = 0.5"),
            "performance.lambda",
            "lambda = 0.5",
        ),
        (
            "negative mu_t0",
            r("mu_t0 = 0.05", "mu_t0 = -0.05"),
            "performance.mu_t0",
            "mu_t0 = -0.05",
        ),
        (
            "zero constraint",
            r("k = [3.2, 8.0]", "k = [3.2, 0.0]"),
            "constraints.k[2]",
            "k = [3.2, 0.0]",
        ),
        (
            "state outside constraint",
            r("initial_state = [2.5, 0.1]", "initial_state = [2.5, 8.5]"),
            "plant.initial_state[2]",
            "initial_state",
        ),
        (
            "outside the funnel",
            r("initial_state = [2.5, 0.1]", "initial_state = [0.5, 0.1]"),
            "plant.initial_state[1]",
            "initial_state",
        ),
        (
            "alpha1(0) outside k_c2",
            r("k = [3.2, 8.0]", "k = [3.2, 5.0]"),
            "constraints.k[2]",
            "k = [3.2, 5.0]",
        ),
        (
            "negative theta0",
            r("theta0 = [0.2, 0.2]", "theta0 = [0.2, -0.1]"),
            "controller.theta0[2]",
            "theta0",
        ),
        (
            "zeta0 without unknown direction",
            r("theta0 = [0.2, 0.2]", "theta0 = [0.2, 0.2]\nzeta0 = 0.8"),
            "controller.zeta0",
            "zeta0",
        ),
        (
            "unknown direction name",
            r("direction = \"positive\"", "direction = \"up\""),
            "controller.direction",
            "direction",
        ),
        (
            "builtin and f",
            r(
                "builtin = \"paper-example-1\"",
                "builtin = \"paper-example-1\"\nf = [\"x2\", \"u\"]",
            ),
            "plant.f",
            "f = [",
        ),
        (
            "unknown builtin",
            r("builtin = \"paper-example-1\"", "builtin = \"pendulum\""),
            "plant.builtin",
            "builtin",
        ),
        (
            "unknown function",
            e("(1 + 0.2*cos(x1))", "(1 + 0.2*sni(x1))"),
            "plant.f[2]",
            "sni",
        ),
        (
            "unknown variable",
            e("m*x1*x2", "q*x1*x2"),
            "plant.f[3]",
            "q*x1",
        ),
        (
            "state beyond x(i+1)",
            e("\"-0.5*x1 + x2 + 0.1*x2^3\"", "\"-0.5*x1 + x3 + 0.1*x2^3\""),
            "plant.f[1]",
            "x3 + 0.1",
        ),
        (
            "u before the last row",
            e("(1 + 0.2*cos(x1))*x3\"", "(1 + 0.2*cos(x1))*x3 + u\""),
            "plant.f[2]",
            "x3 + u",
        ),
        (
            "expression syntax",
            e("0.4*sin(t) + 0.2*cos(0.5*t)", "0.4*sin(t + 0.2*cos(0.5*t)"),
            "reference.y",
            "0.4*sin",
        ),
        (
            // sqrt(t) has no finite derivative at t = 0: the reference is named, not the
            // initial state (the controller's first evaluation is where it shows).
            "reference not differentiable at t = 0",
            e("0.4*sin(t) + 0.2*cos(0.5*t)", "0.2 + sqrt(t)"),
            "reference.y",
            "0.2 + sqrt",
        ),
        (
            "reference uses a state",
            e("0.4*sin(t) + 0.2*cos(0.5*t)", "0.4*sin(x1)"),
            "reference.y",
            "0.4*sin",
        ),
        (
            "disturbance length",
            e("\"0.1*sin(3*t)\"]", "]").replacen(", ]", "]", 1),
            "plant.disturbance",
            "disturbance",
        ),
        (
            "output_step <= 0",
            r("output_step = 0.005", "output_step = 0"),
            "simulation.output_step",
            "output_step",
        ),
        (
            "t_end <= 0",
            r("t_end = 20.0", "t_end = -1.0"),
            "simulation.t_end",
            "t_end",
        ),
        (
            "unknown method",
            r("atol = 1e-8", "atol = 1e-8\nmethod = \"rk4\""),
            "simulation.method",
            "method =",
        ),
        #[cfg(not(feature = "diffsol"))]
        (
            "a diffsol method in a build without diffsol",
            r("atol = 1e-8", "atol = 1e-8\nmethod = \"bdf\""),
            "simulation.method",
            "method =",
        ),
        (
            "unknown coordinates",
            r("atol = 1e-8", "atol = 1e-8\ncoordinates = \"polar\""),
            "simulation.coordinates",
            "coordinates",
        ),
        (
            "unknown evaluator",
            r("atol = 1e-8", "atol = 1e-8\nevaluator = \"jit\""),
            "simulation.evaluator",
            "evaluator",
        ),
        (
            "rtol below machine precision",
            r("rtol = 1e-6", "rtol = 1e-300"),
            "simulation.rtol",
            "rtol",
        ),
        (
            "centers_per_state = 0",
            r("centers_per_state = 5", "centers_per_state = 0"),
            "controller.fuzzy.centers_per_state",
            "centers_per_state",
        ),
        (
            "reserved constant name",
            e("constants = { m = 0.5 }", "constants = { t = 0.5 }"),
            "plant.constants.t",
            "constants",
        ),
        (
            "expression nested 9000 deep",
            r(
                "y = \"2*cos(t)\"",
                &format!("y = \"{}t{}\"", "(".repeat(9000), ")".repeat(9000)),
            ),
            "reference.y",
            "y = \"(((",
        ),
        (
            "20000 unary minus signs",
            r(
                "y = \"2*cos(t)\"",
                &format!("y = \"{}t\"", "-".repeat(20000)),
            ),
            "reference.y",
            "y = \"---",
        ),
        (
            "too many rows with the default horizon",
            r("t_end = 20.0\noutput_step = 0.005", "output_step = 1e-9"),
            "simulation.output_step",
            "output_step",
        ),
        (
            "1e-6 s rows over 20 s: 2e7 rows, 17 GB, beyond the memory cap",
            r(
                "t_end = 20.0\noutput_step = 0.005",
                "t_end = 20.0\noutput_step = 1e-6",
            ),
            "simulation.output_step",
            "output_step",
        ),
        (
            "u_range too wide for f64",
            e("u_range = [-50.0, 50.0]", "u_range = [-1e308, 1e308]"),
            "check.u_range",
            "u_range",
        ),
        (
            "sample_time zero",
            im("sample_time = 0.0"),
            "implementation.sample_time",
            "sample_time",
        ),
        (
            "sample_time negative",
            im("sample_time = -1e-3"),
            "implementation.sample_time",
            "sample_time",
        ),
        (
            "sample_time longer than the run",
            im("sample_time = 30.0"),
            "implementation.sample_time",
            "sample_time",
        ),
        (
            "u_min >= u_max",
            im("sample_time = 1e-3\nu_min = 5.0\nu_max = 5.0"),
            "implementation.u_max",
            "u_max",
        ),
        (
            "noise of the wrong length",
            im("sample_time = 1e-3\nnoise_std = [0.1]"),
            "implementation.noise_std",
            "noise_std",
        ),
        (
            "negative noise",
            im("sample_time = 1e-3\nnoise_std = [0.1,\n  -0.2]"),
            "implementation.noise_std[2]",
            "-0.2",
        ),
        (
            "negative quantization",
            im("sample_time = 1e-3\nquantization = [-1e-3, 0.0]"),
            "implementation.quantization[1]",
            "quantization",
        ),
        (
            "quantization too fine to quantize",
            im("sample_time = 1e-3\nquantization = [5e-324, 0.0]"),
            "implementation.quantization[1]",
            "quantization",
        ),
        (
            "a sample period of 1e300",
            im("sample_time = 1e300"),
            "implementation.sample_time",
            "sample_time",
        ),
        (
            "unknown implementation key",
            im("sample_time = 1e-3\nsample_rate = 1000.0"),
            "implementation.sample_rate",
            "sample_rate",
        ),
        (
            "bad delay",
            im("sample_time = 1e-3\ndelay = \"two-samples\""),
            "implementation.delay",
            "delay",
        ),
        (
            "limits without a sample time",
            im("u_min = -1.0"),
            "implementation.sample_time",
            "[implementation]",
        ),
        (
            "negative slew limit",
            im("sample_time = 1e-3\nu_rate = -4.0"),
            "implementation.u_rate",
            "u_rate",
        ),
        (
            "u_range reversed",
            e("u_range = [-50.0, 50.0]", "u_range = [50.0, -50.0]"),
            "check.u_range",
            "u_range",
        ),
    ]
}

#[cfg(not(feature = "diffsol"))]
#[test]
fn a_diffsol_method_says_which_feature_it_needs() {
    let text = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../examples/paper-example-1.toml"),
    )
    .unwrap()
    .replace("[simulation]", "[simulation]\nmethod = \"esdirk34\"");
    let e = scenario::load(&text, "m.toml").unwrap_err();
    assert_eq!(e.key, "simulation.method");
    assert!(e.message.contains("`diffsol` cargo feature"), "{e}");
}

#[test]
fn every_bad_input_names_file_key_line_and_column() {
    let cases = cases();
    assert!(cases.len() >= 25);
    for (what, text, key, needle) in cases {
        let err = match scenario::load(&text, "bad.toml") {
            Ok(_) => panic!("{what}: accepted"),
            Err(e) => e,
        };
        assert_eq!(err.file, "bad.toml", "{what}");
        // Numbers in messages as people write them: never a run of 20 digits (1e300 printed
        // in full was 301).
        let digits = err
            .message
            .split(|c: char| !c.is_ascii_digit())
            .map(str::len)
            .max()
            .unwrap_or(0);
        assert!(digits < 20, "{what}: {}", err.message);
        assert_eq!(err.key, key, "{what}: {err}");
        if !needle.is_empty() {
            let line = text.lines().position(|l| l.contains(needle)).unwrap() + 1;
            assert_eq!(err.line, line, "{what}: {err}");
        }
        assert!(err.column >= 1, "{what}");
        let shown = err.to_string();
        assert!(
            shown.starts_with(&format!("bad.toml:{}:{}: {key}", err.line, err.column)),
            "{what}: {shown}"
        );
        assert!(err.message.len() > 10, "{what}: message too terse: {shown}");
    }
}

#[test]
fn expression_error_points_at_the_character() {
    let text = EXPR.replacen("(1 + 0.2*cos(x1))", "(1 + 0.2*sni(x1))", 1);
    let e = scenario::load(&text, "bad.toml").unwrap_err();
    let line = text.lines().nth(e.line - 1).unwrap();
    let at: String = line.chars().skip(e.column - 1).take(3).collect();
    assert_eq!(at, "sni", "{e}");
    assert_eq!(e.expr_column, Some(18));
    assert!(
        e.to_string()
            .contains("plant.f[2], column 18: unknown function 'sni'"),
        "{e}"
    );
}

/// The variables an error in row `f_i` lists are those the row may use (pure-feedback form),
/// not every slot of the plant (attack B15).
#[test]
fn an_unknown_variable_in_an_early_row_lists_what_that_row_may_use() {
    let f1 = EXPR
        .lines()
        .find(|l| l.trim_start().starts_with("f = ["))
        .unwrap();
    let (head, rest) = f1.split_once('"').unwrap();
    let text = EXPR.replacen(f1, &format!("{head}\"q + {rest}"), 1);
    let e = scenario::load(&text, "bad.toml").unwrap_err();
    assert_eq!(e.key, "plant.f[1]", "{e}");
    assert!(
        e.message
            .contains("unknown variable 'q' (known here: t, x1, x2)"),
        "{e}"
    );
}

/// A 100 000-character unknown key or variable name is shown cut, not echoed whole (twice: as
/// the key and in the message), with the place still whole.
#[test]
fn a_huge_name_is_shown_cut() {
    let name = "z".repeat(100_000);
    let cases = [
        BASE.replacen(
            "[simulation]",
            &format!(
                "[simulation]
{name} = 1"
            ),
            1,
        ),
        EXPR.replacen("y = \"", &format!("y = \"{name} + "), 1),
    ];
    for text in cases {
        let e = scenario::load(&text, "bad.toml").unwrap_err();
        let shown = e.to_string();
        assert!(e.message.len() + e.key.len() > 100_000, "{shown}");
        assert!(shown.len() < 3000, "{} bytes", shown.len());
        assert!(
            shown.starts_with(&format!("bad.toml:{}:{}: ", e.line, e.column))
                && shown.contains("... (")
                && shown.contains(" more characters)"),
            "{}",
            &shown[..300]
        );
    }
}

/// A simulation option breaks the same rule, in the same words, whether the scenario file sets
/// it (located at its key) or a library caller passes it to the simulation.
#[test]
fn an_option_rule_has_the_same_words_in_the_file_and_in_the_library() {
    let base = scenario::load(BASE, "base.toml").unwrap();
    type Set = fn(&mut ftafc::SimulationOptions);
    let cases: [(&str, &str, Set); 4] = [
        ("t_end = 20.0", "t_end = -1.0", |o| o.t_end = -1.0),
        ("rtol = 1e-6", "rtol = 1e-300", |o| o.rtol = 1e-300),
        ("atol = 1e-8", "atol = nan", |o| o.atol = f64::NAN),
        (
            "t_end = 20.0\noutput_step = 0.005",
            "t_end = 20.0\noutput_step = 1e-6",
            |o| o.output_step = 1e-6,
        ),
    ];
    for (from, to, set) in cases {
        let file = scenario::load(&BASE.replacen(from, to, 1), "bad.toml").unwrap_err();
        let mut options = base.options.clone();
        set(&mut options);
        let lib = base.simulate_with(options).unwrap_err().to_string();
        assert!(
            lib.ends_with(&format!("{}: {}", file.key, file.message)),
            "{to}: the library says '{lib}', the file '{file}'"
        );
    }
}
