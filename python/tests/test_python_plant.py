"""A plant written in Python, simulated by ftafc's own loop (error coordinates, Radau IIA),
against the same plant built in."""

import pickle

import numpy as np
import pytest

import ftafc
from conftest import EXAMPLES


def example_1(t, x, u):
    """Example 1's plant with its disturbance (docs/method.md §9)."""
    x1, x2 = x
    return np.array([0.1 * x1 + x2 + 0.5 * np.cos(t),
                     0.1 * x1 * x2 - 0.2 * x1 + (1.0 + x1 * x1) * u + 0.5 * np.cos(10.0 * t)])


def example_1_jacobian(t, x, u):
    x1, x2 = x
    dfdx = np.array([[0.1, 1.0], [0.1 * x2 - 0.2 + 2.0 * x1 * u, 0.1 * x1]])
    return dfdx, np.array([0.0, 1.0 + x1 * x1])


def text_without_plant(t_end=2.0):
    text = (EXAMPLES / "paper-example-1.toml").read_text()
    assert 'builtin = "paper-example-1"\n' in text
    return text.replace('builtin = "paper-example-1"\n', "").replace(
        "t_end = 20.0", f"t_end = {t_end}")


@pytest.fixture(scope="module")
def builtin():
    return ftafc.load(EXAMPLES / "paper-example-1.toml").with_values(
        {"simulation.t_end": 2.0}).simulate()


@pytest.mark.parametrize("jacobian", [None, example_1_jacobian], ids=["differences", "exact"])
def test_a_python_plant_runs_as_the_same_plant_built_in(builtin, jacobian):
    scn = ftafc.Scenario.from_toml(text_without_plant(), "py.toml", plant=example_1,
                                   jacobian=jacobian)
    assert scn.plant_function[0] is example_1
    r = scn.simulate()
    assert r.completed and len(r.t) == len(builtin.t)
    # The same loop; only the Jacobian of the Newton iteration may differ (by its 1e-10).
    np.testing.assert_allclose(r.x, builtin.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.u, builtin.u, rtol=1e-8, atol=1e-8)
    assert r.summary["parameters"]["plant"]["function"] is True


def test_check_sees_the_python_plant():
    scn = ftafc.Scenario.from_toml(text_without_plant(), "py.toml", plant=example_1)
    lines = {l.name: l for l in scn.check()}
    assert lines["assumption_gn"].verdict == "pass", lines["assumption_gn"].message
    # A plant whose input gain vanishes fails Assumption 1 as the expression would.
    dead = ftafc.Scenario.from_toml(
        text_without_plant(), "dead.toml", plant=lambda t, x, u: np.array([x[1], -x[0]]))
    assert {l.name: l.verdict for l in dead.check()}["assumption_gn"] == "fail"
    with pytest.raises(ftafc.SimulationError, match="assumption_gn"):
        dead.simulate()


def test_an_exception_of_the_plant_is_raised_with_its_type():
    calls = []

    def broken(t, x, u):
        calls.append(t)
        if t > 0.5:
            raise ZeroDivisionError("the plant broke at t > 0.5")
        return example_1(t, x, u)

    scn = ftafc.Scenario.from_toml(text_without_plant(), "py.toml", plant=broken)
    with pytest.raises(ZeroDivisionError, match="broke"):
        scn.simulate()
    wrong = ftafc.Scenario.from_toml(text_without_plant(), "py.toml",
                                     plant=lambda t, x, u: [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="expected 2 values, got 3"):
        wrong.simulate(force=True)


def test_bad_plant_arguments_are_clear_errors():
    text = (EXAMPLES / "paper-example-1.toml").read_text()
    with pytest.raises(ftafc.ScenarioError, match="given as a function"):
        ftafc.Scenario.from_toml(text, "both.toml", plant=example_1)
    with pytest.raises(TypeError, match="callable"):
        ftafc.Scenario.from_toml(text_without_plant(), "x.toml", plant=3.0)
    with pytest.raises(TypeError, match="plant="):
        ftafc.Scenario.from_toml(text, "x.toml", jacobian=example_1_jacobian)
    # The order is initial_state's length, checked by the library at its key and line.
    short = text_without_plant().replace("initial_state = [2.5, 0.1]", "initial_state = [2.5]")
    with pytest.raises(ftafc.ScenarioError, match="orders 2") as e:
        ftafc.Scenario.from_toml(short, "short.toml", plant=example_1)
    assert e.value.key == "plant.initial_state" and e.value.line is not None
    scn = ftafc.Scenario.from_toml(text_without_plant(), "py.toml", plant=example_1)
    with pytest.raises(ValueError, match="sweep"):
        ftafc.sweep(scn, grid={"performance.mu_t0": [0.05, 0.1]})


def test_a_scenario_with_a_python_plant_pickles_and_takes_values():
    scn = ftafc.Scenario.from_toml(text_without_plant(), "py.toml", plant=example_1,
                                   jacobian=example_1_jacobian)
    back = pickle.loads(pickle.dumps(scn))
    assert back.plant_function == (example_1, example_1_jacobian)
    other = back.with_values({"simulation.t_end": 1.0})
    assert other.plant_function[0] is example_1
    r = other.simulate()
    same = ftafc.load(EXAMPLES / "paper-example-1.toml").with_values(
        {"simulation.t_end": 1.0}).simulate()
    np.testing.assert_allclose(r.x, same.x, rtol=0, atol=1e-9)
