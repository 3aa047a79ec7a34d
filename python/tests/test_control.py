"""ftafc inside python-control: the controller, the board and the closed loop as nlsys, and
ftafc's runs as TimeResponseData, each against ftafc's own run of the same scenario."""

import os

import numpy as np
import pytest

import ftafc
from conftest import EXAMPLES

if os.environ.get("FTAFC_REQUIRE_CONTROL"):
    import control as ct  # CI installs it: a missing python-control is a failure there
else:
    ct = pytest.importorskip("control")
import ftafc.control as fc  # noqa: E402

SOLVER = {"method": "Radau", "rtol": 1e-9, "atol": 1e-11}


def short(name, t_end, step=0.01, **more):
    values = {"simulation.t_end": t_end, "simulation.output_step": step, **more}
    return ftafc.load(EXAMPLES / name).with_values(values)


def python_plant():
    """Example 1's plant written in Python (docs/method.md §9)."""

    def rates(t, x, u, params):
        x1, x2 = x
        return [0.1 * x1 + x2 + 0.5 * np.cos(t),
                0.1 * x1 * x2 - 0.2 * x1 + (1 + x1 ** 2) * u[0] + 0.5 * np.cos(10 * t)]

    return ct.nlsys(rates, lambda t, x, u, params: x, inputs=["u"], outputs=["x1", "x2"],
                    states=["x1", "x2"], name="plant")


@pytest.mark.parametrize("name", ["paper-example-1.toml", "unknown-direction.toml"])
def test_the_closed_loop_system_is_ftafc_s_run(name):
    scn = short(name, 1.0)
    own = scn.simulate(force=True)
    assert own.completed
    loop = fc.closed_loop(scn)
    n = scn.order
    assert loop.ninputs == 0 and loop.nstates == 2 * n + int(scn.nussbaum)
    r = ct.input_output_response(loop, own.t, initial_state=loop.x0, solve_ivp_kwargs=SOLVER)
    assert r.success
    # Plant coordinates and an explicit step pattern against error coordinates and Radau IIA:
    # the same loop to the integrators' tolerances.
    for i in range(n):
        scale = max(1.0, np.max(np.abs(own.x[:, i])))
        assert np.max(np.abs(r.outputs[i] - own.x[:, i])) < 1e-6 * scale, i
    assert np.all(r.outputs[n + 3] == 1.0), "left the admissible set"
    np.testing.assert_allclose(r.outputs[n + 2], own.mu, rtol=1e-12)


def test_the_controller_around_a_python_plant_is_ftafc_s_run():
    scn = short("paper-example-1.toml", 1.0)
    own = scn.simulate()
    ctrl = fc.controller(scn, outputs=("u", "admissible", "z1", "mu", "alpha"))
    assert ctrl.input_labels == ["x1", "x2"] and ctrl.state_labels == ["thetahat1", "thetahat2"]
    assert ctrl.output_labels == ["u", "admissible", "z1", "mu", "alpha1"]
    # interconnect first evaluates the outputs at x = 0, outside the funnel: no exception.
    loop = ct.interconnect([python_plant(), ctrl], inplist=[],
                           outlist=["x1", "x2", "u", "admissible", "z1", "mu", "alpha1"])
    x0 = np.concatenate([scn.initial_state[0], ctrl.x0])
    r = ct.input_output_response(loop, own.t, initial_state=x0, solve_ivp_kwargs=SOLVER)
    assert r.success and np.all(r.outputs[3] == 1.0)
    assert np.max(np.abs(r.outputs[0] - own.x[:, 0])) < 1e-6
    # The outputs along the way are the run's: u and alpha1 at its states.
    ev = ctrl.output(0.0, ctrl.x0, own.x[0])
    assert ev[0] == pytest.approx(own.u[0], rel=1e-12)
    assert ev[4] == pytest.approx(own.alpha[0, 0], rel=1e-12)


def test_outside_the_admissible_set_the_controller_says_so_and_holds():
    scn = ftafc.load(EXAMPLES / "paper-example-1.toml")
    ctrl = fc.controller(scn, outputs=("u", "admissible"))
    # x = 0 at t = 0: z1 = -2 outside mu(0) = 1.05.
    assert list(ctrl.output(0.0, ctrl.x0, [0.0, 0.0])) == [0.0, 0.0]
    assert list(ctrl.dynamics(0.0, ctrl.x0, [0.0, 0.0])) == [0.0, 0.0]
    with pytest.raises(ValueError, match="2 entries"):
        scn._law(0.0, [0.0], [0.2, 0.2], 0.0)
    u, ok = ctrl.output(0.0, ctrl.x0, [2.5, 0.1])
    assert ok == 1.0 and u == pytest.approx(scn.evaluate(0.0, [2.5, 0.1])["u"], rel=1e-14)


def test_the_board_as_a_discrete_system_is_the_board_ftafc_runs():
    # Fed the states the run's board measured, the discrete-time system commands what the
    # run applied, sample for sample.
    scn = short("sampled-1khz.toml", 0.5, step=1e-3)
    own = scn.simulate()
    assert own.completed
    board = fc.controller(scn, sampled=True,
                          outputs=("u", "u_cmd", "saturated", "admissible", "z1"))
    assert board.dt == 1e-3 and board.nstates == scn.order + 3
    xm = np.vstack([own["xm1"], own["xm2"]])
    t = np.arange(len(own.t)) * 1e-3
    r = ct.input_output_response(board, t, xm, initial_state=board.x0)
    np.testing.assert_array_equal(r.outputs[0], own.u)
    np.testing.assert_array_equal(r.outputs[1], own["u_cmd"])
    # z1 as the board sees it: at the measured state.
    np.testing.assert_allclose(r.outputs[4], own["xm1"] - own.yd, rtol=0, atol=1e-12)
    assert np.all(r.outputs[3] == 1.0)
    s = own.summary
    assert np.sum(r.outputs[2]) == round(s["saturated_fraction"] * s["controller_samples"])
    assert np.all(r.outputs[2] == (np.abs(own["u_cmd"]) > 20.0))


def test_an_ftafc_run_is_a_time_response():
    import matplotlib  # installed with python-control
    matplotlib.use("Agg")
    scn = short("unknown-direction.toml", 0.5)
    res = scn.simulate(force=True)
    resp = res.to_control()
    assert isinstance(resp, ct.TimeResponseData)
    np.testing.assert_array_equal(resp.time, res.t)
    assert resp.output_labels == ["x1", "x2", "u"] and resp.noutputs == 3
    assert resp.state_labels[-1] == "zeta" and resp.nstates == 5
    np.testing.assert_array_equal(resp.outputs[2], res.u)
    np.testing.assert_array_equal(resp.states[4], res.zeta)
    assert resp.success
    resp.plot()


def test_bad_requests_are_clear_errors():
    scn = ftafc.load(EXAMPLES / "paper-example-1.toml")
    with pytest.raises(ValueError, match="not an output"):
        fc.controller(scn, outputs=("u", "speed"))
    with pytest.raises(ValueError, match="board only"):
        fc.controller(scn, outputs=("u_cmd",))
    with pytest.raises(ValueError, match="implementation"):
        fc.controller(scn, sampled=True)
    with pytest.raises(ValueError, match="twice"):
        fc.controller(scn, outputs=("u", "u"))
