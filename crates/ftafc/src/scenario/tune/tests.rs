use super::*;

const BASE: &str = include_str!("../../../../../examples/paper-example-1.toml");

fn parse(text: &str) -> Result<Tune, ScenarioError> {
    Tune::parse(text, "t.toml")
}

const GOOD: &str = r#"base = "b.toml"
seed = 3
max_runs = 40
[vary]
"performance.mu_t0" = { min = 0.3, max = 1.0, scale = "log" }
"controller.k[1]" = { min = 0.5, max = 8.0 }
[[case]]
"plant.initial_state[1]" = 2.4
[random]
cases = 2
"plant.initial_state[2]" = { uniform = [-0.1, 0.1] }
[require]
completed = true
saturated_fraction = { max = 0.1 }
actuation = "ok"
[minimize]
metric = "performance.mu_t0"
over_cases = "mean"
"#;

#[test]
fn a_tune_file_parses_and_validates() {
    let t = parse(GOOD).unwrap();
    assert_eq!((t.seed, t.max_runs, t.case_count()), (3, 40, 3));
    assert_eq!(t.vary[0].scale, Scale::Log);
    assert_eq!(t.vary[1].scale, Scale::Linear);
    assert_eq!(t.objective.over_cases, OverCases::Mean);
    assert_eq!(t.require.len(), 3);
    t.validate(BASE, "b.toml").unwrap();
    // Drawn cases are reproducible and differ from each other.
    assert_eq!(t.case(1), t.case(1));
    assert_ne!(t.case(1), t.case(2));
    assert_eq!(
        t.case(0),
        vec![("plant.initial_state[1]".to_string(), Value::Num(2.4))]
    );
    // Log coordinates: the middle of [0.3, 1] is its geometric mean.
    let p = &t.vary[0];
    assert!((p.value(0.5) - (0.3f64 * 1.0).sqrt()).abs() < 1e-15);
    assert!((p.unit(p.value(0.3)) - 0.3).abs() < 1e-12);
}

fn error(text: &str) -> ScenarioError {
    match parse(text).and_then(|t| t.validate(BASE, "b.toml").map(|_| t)) {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e,
    }
}

#[test]
fn bad_tune_files_are_located_errors() {
    let swap = |from: &str, to: &str| GOOD.replace(from, to);
    let cases = [
        // An empty [vary].
        ("base = \"b.toml\"\n[vary]\n".to_string(), "vary", "empty"),
        (
            swap("min = 0.5, max = 8.0", "min = 8.0, max = 0.5"),
            "vary.controller.k[1]",
            "below max",
        ),
        (
            swap(
                "min = 0.3, max = 1.0, scale = \"log\"",
                "min = -1.0, max = 1.0, scale = \"log\"",
            ),
            "vary.performance.mu_t0",
            "min > 0",
        ),
        (
            swap("\"controller.k[1]\"", "\"controller.kk[1]\""),
            "vary.controller.kk[1]",
            "no number",
        ),
        (
            swap("saturated_fraction", "saturation_share"),
            "require.saturation_share",
            "unknown metric",
        ),
        (
            swap("actuation = \"ok\"", "actuation = \"fine\""),
            "require.actuation",
            "unknown verdict",
        ),
        (
            swap("completed = true", "completed = { min = 1 }"),
            "require.completed",
            "true or false",
        ),
        (
            swap(
                "metric = \"performance.mu_t0\"",
                "metric = \"controller.beta[1]\"",
            ),
            "minimize.metric",
            "neither",
        ),
        (
            swap(
                "\"plant.initial_state[1]\" = 2.4",
                "\"performance.mu_t0\" = 0.5",
            ),
            "case[1].performance.mu_t0",
            "varied",
        ),
        (
            swap(
                "\"plant.initial_state[1]\" = 2.4",
                "\"plant.initial_state[1]\" = \"far\"",
            ),
            "case[1].plant.initial_state[1]",
            "refuses",
        ),
        (swap("max_runs = 40", "max_runs = 0"), "max_runs", "integer"),
        // The value as written in short, not 301 digits.
        (
            swap("max_runs = 40", "max_runs = 1e300"),
            "max_runs",
            "got 1e300",
        ),
        (
            swap("seed = 3", "seed = 3\nbudget = 4"),
            "",
            "unknown field",
        ),
    ];
    for (text, key, words) in cases {
        let e = error(&text);
        assert_eq!(e.key, key, "{e}");
        assert!(e.message.contains(words), "{e}");
        assert!(e.line >= 1, "{e}");
    }
    // The place is the key's line in the tune file.
    let e = error(&swap("min = 0.5, max = 8.0", "min = 8.0, max = 0.5"));
    assert_eq!(e.line, 6, "{e}");
}

/// A count (the number of fuzzy centres) cannot be searched by CMA-ES: the error says so and
/// where, not only that the base refuses a fraction.
#[test]
fn an_integer_key_is_refused_as_not_continuous() {
    let text = GOOD.replace(
        "\"controller.k[1]\" = { min = 0.5, max = 8.0 }",
        "\"controller.fuzzy.centers_per_state\" = { min = 3, max = 9 }",
    );
    let e = parse(&text).unwrap().validate(BASE, "b.toml").unwrap_err();
    assert_eq!(e.key, "vary.controller.fuzzy.centers_per_state", "{e}");
    assert!(
        e.message.contains("is an integer in the base scenario (5)")
            && e.message.contains("continuous values only")
            && e.message.contains("ftafc sweep"),
        "{e}"
    );
    assert_eq!(e.line, 6, "{e}");
}

/// A budget that cannot pay for one generation on every case is refused with the tune file's
/// other errors, at `max_runs`, before anything is written (it was found once the search had
/// started, after the output folder and its journal were made).
#[test]
fn a_budget_below_one_generation_is_a_located_error() {
    // 2 varied keys: a first population of 4 + floor(3 ln 2) = 6, on 3 cases 18 runs.
    let text = GOOD.replace("max_runs = 40", "max_runs = 17");
    let e = parse(&text).unwrap().validate(BASE, "b.toml").unwrap_err();
    assert_eq!((e.key.as_str(), e.line), ("max_runs", 3), "{e}");
    assert!(
        e.message.contains("allows 5 candidates on 3 case(s)")
            && e.message.contains("(6 candidates, 18 runs)"),
        "{e}"
    );
    let ok = GOOD.replace("max_runs = 40", "max_runs = 18");
    parse(&ok).unwrap().validate(BASE, "b.toml").unwrap();
}
