"""Loading, with_values, check, evaluate and the errors, against the command line."""

import json
import sys

import pytest

import ftafc
from conftest import EXAMPLES

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    tomllib = pytest.importorskip("tomli")


def flatten(d, prefix=""):
    """A TOML document as {dotted key: value}, list items 1-based like the sweep keys."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif isinstance(v, list) and all(not isinstance(x, (dict, list)) for x in v):
            for i, x in enumerate(v, 1):
                out[f"{key}[{i}]"] = x
        else:
            out[key] = v
    return out


def test_load_and_from_toml_agree(example1):
    text = (EXAMPLES / "paper-example-1.toml").read_text()
    s = ftafc.Scenario.from_toml(text, "mine.toml")
    assert s.name == example1.name == "paper-example-1"
    assert s.order == 2 and s.file == "mine.toml" and s.text == text


def test_with_values_changes_exactly_the_named_values(example1):
    before = flatten(tomllib.loads(example1.text))
    changed = {"performance.mu_t0": 0.1, "controller.k[1]": 4.0}
    s = example1.with_values(changed)
    after = flatten(tomllib.loads(s.text))
    for k, v in changed.items():
        assert before[k] != v and after[k] == v
    assert {k: v for k, v in after.items() if k not in changed} == {
        k: v for k, v in before.items() if k not in changed
    }
    # The original is untouched, and the copy runs with the new values.
    assert flatten(tomllib.loads(example1.text)) == before
    p = s.with_values({"simulation.t_end": 0.5}).simulate().summary["parameters"]
    assert p["performance"]["mu_t0"] == 0.1 and p["controller"]["k"][0] == 4.0


def test_with_values_adds_an_implementation_table(example1):
    s = example1.with_values({"implementation.sample_time": 1e-4, "simulation.t_end": 0.2})
    assert s.simulate().summary["implementation"]["sample_time"] == 1e-4


@pytest.mark.parametrize(
    "values, key",
    [
        ({"performance.mu_t00": 0.1}, "performance.mu_t00"),
        ({"controller.k[7]": 1.0}, "controller.k[7]"),
        ({"nosuchtable.x": 1.0}, "nosuchtable"),
    ],
)
def test_with_values_unknown_key_names_it(example1, values, key):
    with pytest.raises(ftafc.ScenarioError) as e:
        example1.with_values(values)
    assert key in str(e.value)
    # The whole key, down to the part that is unknown (an unknown table ends the key there).
    assert e.value.key == key
    assert e.value.line is None  # the value came from Python, not from a line of the file


def test_with_values_refused_value_names_the_key(example1):
    with pytest.raises(ftafc.ScenarioError) as e:
        example1.with_values({"performance.lambda": 0.9})
    assert e.value.key == "performance.lambda"
    assert "lambda" in str(e.value)


def test_with_values_rejects_a_bool(example1):
    with pytest.raises(ftafc.ScenarioError) as e:
        example1.with_values({"performance.mu_t0": True})
    assert e.value.key == "performance.mu_t0"


def test_bad_text_has_line_and_column():
    text = (EXAMPLES / "paper-example-1.toml").read_text()
    lines = text.splitlines()
    i = next(k for k, l in enumerate(lines) if l.strip().startswith("mu_t0"))
    lines[i] = "mu_t0 = -0.05"
    with pytest.raises(ftafc.ScenarioError) as e:
        ftafc.Scenario.from_toml("\n".join(lines) + "\n", "bad.toml")
    err = e.value
    assert (err.file, err.key, err.line) == ("bad.toml", "performance.mu_t0", i + 1)
    assert err.column == lines[i].index("-0.05") + 1
    assert str(err).startswith(f"bad.toml:{i + 1}:{err.column}:")


def test_syntax_error_has_line_and_column():
    with pytest.raises(ftafc.ScenarioError) as e:
        ftafc.Scenario.from_toml('name = "x"\n[plant]\nbuiltin = 3\n', "s.toml")
    assert (e.value.line, e.value.column, e.value.key) == (3, 11, "plant.builtin")


def test_scenario_error_pickles():
    import pickle

    with pytest.raises(ftafc.ScenarioError) as e:
        ftafc.Scenario.from_toml("name = \n", "s.toml")
    back = pickle.loads(pickle.dumps(e.value))
    assert (back.file, back.key, back.line, back.column, str(back)) == (
        e.value.file, e.value.key, e.value.line, e.value.column, str(e.value))


def test_load_missing_file():
    with pytest.raises(ftafc.ScenarioError) as e:
        ftafc.load("/nonexistent/scenario.toml")
    assert "cannot read" in str(e.value)


def test_check_matches_the_cli(example1, cli):
    out = cli("check", EXAMPLES / "paper-example-1.toml").stdout.splitlines()
    lines = example1.check()
    assert len(lines) == len(out) > 5
    for l, o in zip(lines, out):
        verdict, name = o.split()[:2]
        assert (l.verdict, l.name) == (verdict, name)
        assert l.message in o
        if l.key:
            assert l.key in o
    assert all(l.verdict in ("pass", "warn") for l in lines)
    assert {"lambda", "mu_t0"} <= {l.name for l in lines}


def test_check_reports_a_failing_design():
    text = (EXAMPLES / "paper-example-1.toml").read_text().replace("lambda = 0.3", "lambda = 0.7")
    assert "lambda = 0.7" in text
    lines = ftafc.check("bad.toml", text=text)
    bad = [l for l in lines if l.verdict == "fail"]
    assert bad and bad[0].key == "performance.lambda"
    assert bad[0].line == text.splitlines().index("lambda = 0.7") + 1
    with pytest.raises(ftafc.ScenarioError):
        ftafc.Scenario.from_toml(text, "bad.toml")


def test_evaluate_matches_cli_eval(example1, cli):
    args = ["--t", "0.2", "--x", "2.3,0.0", "--theta", "0.3,0.7"]
    want = json.loads(cli("eval", EXAMPLES / "paper-example-1.toml", *args).stdout)
    got = example1.evaluate(0.2, [2.3, 0.0], [0.3, 0.7])
    assert got == want
    # docs/method.md §9: u at t = 0 of Example 1.
    assert abs(example1.evaluate(0.0, [2.5, 0.1])["u"] + 3158.099311571694) < 1e-6


def test_evaluate_errors(example1):
    with pytest.raises(ValueError, match="expected n = 2"):
        example1.evaluate(0.0, [2.5])
    with pytest.raises(ftafc.SimulationError, match="cannot be evaluated"):
        example1.evaluate(0.0, [9.0, 0.1])  # outside the constraint |x1| < 3


def test_scenario_pickles(example1):
    import pickle

    s = example1.with_values({"performance.mu_t0": 0.2})
    back = pickle.loads(pickle.dumps(s))
    assert (back.text, back.file, back.name) == (s.text, s.file, s.name)


def test_with_values_refuses_a_constant_the_plant_does_not_define():
    # As `ftafc sweep` refuses it: writing plant.constants.mm would vary nothing.
    s = ftafc.Scenario.from_toml((EXAMPLES / "third-order.toml").read_text(), "third-order.toml")
    assert s.with_values({"plant.constants.m": 0.6}).simulate  # a constant it has
    with pytest.raises(ftafc.ScenarioError) as e:
        s.with_values({"plant.constants.mm": 1.0})
    assert e.value.key == "plant.constants.mm" and e.value.line is None
    assert "no constant 'mm'" in str(e.value)


def test_with_values_takes_large_integers(example1):
    # 10**20 does not fit an i64: it is taken as the number it is (and refused for what it
    # does, not for its Python type).
    with pytest.raises(ftafc.ScenarioError) as e:
        example1.with_values({"simulation.t_end": 10**20})
    assert "got int" not in str(e.value) and e.value.key == "simulation.output_step"


def test_sweep_errors_from_dicts_have_no_line(example1):
    with pytest.raises(ftafc.ScenarioError) as e:
        ftafc.sweep(example1, grid={"performance.nosuch": [1.0]})
    assert e.value.line is None and e.value.column is None
    assert "performance.nosuch" in str(e.value)
