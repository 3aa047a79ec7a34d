"""ftafc inside python-control: the controller and the closed loop as ``NonlinearIOSystem``\\ s.

The control law is the library's (the same code ``ftafc run`` evaluates); python-control only
integrates and interconnects. Three systems and one conversion::

    import control as ct, ftafc, ftafc.control as fc
    scn = ftafc.load("examples/paper-example-1.toml")
    ctrl = fc.controller(scn)            # states thetahat1..n (zeta), inputs x, outputs u, admissible
    loop = fc.closed_loop(scn)           # the whole loop, no inputs
    board = fc.controller(board_scn, sampled=True)   # discrete time, dt = sample_time
    resp = ct.input_output_response(loop, T, initial_state=loop.x0)
    ftafc_resp = scn.simulate().to_control()         # a TimeResponseData of an ftafc run

**Outside the admissible set** (outside the funnel ``|z1| < mu(t)``, a state or virtual
control beyond its bound, a non-finite value) the controller is not defined. A probe there is
not an error: the systems return ``u = 0`` and hold the adaptive state (``thetahat' = 0``,
``zeta' = 0``; on the board the registers are kept), and the output ``admissible`` is 0
(1 inside). Zero is returned rather than NaN because python-control's ``interconnect`` and
``linearize`` evaluate the outputs at points the loop never visits (``x = 0`` first); a
simulated loop that reaches such a point has lost the paper's guarantees, and ``admissible``
says from when.

See docs/python.md, "With python-control". Needs the ``control`` package
(``pip install control``).
"""

from __future__ import annotations

from typing import Any, Iterable, List, Optional, Sequence

import numpy as np

__all__ = ["controller", "closed_loop", "to_control"]

#: The outputs ``controller(..., outputs=...)`` can give (``alpha`` stands for
#: ``alpha1..alpha{n-1}``; ``u_cmd``, ``saturated``, ``rate_limited`` on the board only).
OUTPUTS = ("u", "admissible", "z1", "mu", "alpha", "u_cmd", "saturated", "rate_limited")


def _ct():
    try:
        import control
    except ImportError as e:  # pragma: no cover - the message is the test
        raise ImportError("ftafc.control needs python-control: pip install control") from e
    return control


class _Memo:
    """The last evaluation of a function of ``(t, state, input)``: python-control asks for the
    rates and the outputs at the same point one after the other."""

    def __init__(self, f):
        self.f = f
        self.key = None
        self.value = None

    def __call__(self, t, a, b):
        key = (float(t), tuple(np.ravel(a).tolist()), tuple(np.ravel(b).tolist()))
        if key != self.key:
            self.value = self.f(*key)
            self.key = key
        return self.value


def _output_names(scenario, outputs: Iterable[str], sampled: bool) -> List[str]:
    names = []
    for o in outputs:
        if o not in OUTPUTS:
            raise ValueError(f"{o!r}: not an output of the controller (one of {', '.join(OUTPUTS)})")
        if o in ("u_cmd", "saturated", "rate_limited") and not sampled:
            raise ValueError(f"{o!r}: an output of the board only (sampled=True)")
        if o == "u":
            names.append(scenario.input_name)
        elif o == "alpha":
            names.extend(scenario.columns_of("alpha"))
        else:
            names.append(o)
    if len(set(names)) != len(names):
        raise ValueError(f"outputs {list(outputs)!r} name one signal twice")
    return names


def _adaptive(scenario):
    _, theta0, zeta0 = scenario.initial_state
    names = [f"thetahat{i}" for i in range(1, scenario.order + 1)]
    x0 = list(theta0)
    if scenario.nussbaum:
        names.append("zeta")
        x0.append(zeta0)
    return names, x0, zeta0


def controller(
    scenario,
    *,
    outputs: Sequence[str] = ("u", "admissible"),
    sampled: bool = False,
    name: str = "ftafc_controller",
):
    """The controller of ``scenario`` as a python-control ``NonlinearIOSystem``.

    Inputs: the measured states, named as the scenario's ``state_names``. States: the adaptive
    parameters ``thetahat1..n`` (and ``zeta`` with an unknown control direction). Outputs:
    ``outputs``, from ``u`` (named as the scenario's input), ``admissible`` (1 where the
    controller is defined, 0 elsewhere, where ``u = 0``), ``z1``, ``mu``, ``alpha``
    (``alpha1..``). The system's ``x0`` is ``thetahat(0)`` (and ``zeta(0)``).

    With ``sampled=True`` it is the board of the scenario's ``[implementation]`` (docs/method.md
    §5b) as a discrete-time system with ``dt = sample_time``: the same board ``ftafc run``
    simulates and ``ftafc export`` generates (slew limit, saturation, one-sample delay, forward
    Euler for the adaptive laws). Its states are the board's registers: ``thetahat1..n``,
    ``zeta``, ``v_prev`` (the last limited command) and ``pending`` (the delayed one); its
    outputs may also be ``u_cmd``, ``saturated`` and ``rate_limited``. Measurement noise and
    quantization are not the board's: add them in the loop.
    """
    ct = _ct()
    n = scenario.order
    states, x0, zeta0 = _adaptive(scenario)
    out_names = _output_names(scenario, outputs, sampled)
    inputs = list(scenario.state_names)
    if sampled:
        return _board(ct, scenario, outputs, out_names, inputs, x0, zeta0, name)
    nuss = scenario.nussbaum

    def law(t, xc, xm):
        theta = list(xc[:n])
        zeta = xc[n] if nuss else zeta0
        return scenario._law(t, list(xm), theta, zeta)

    memo = _Memo(law)

    def updfcn(t, xc, xm, params):
        fault, _, theta_dot, zeta_dot, _, _, _ = memo(t, xc, xm)
        rates = list(theta_dot)
        if nuss:
            rates.append(zeta_dot)
        return np.array(rates)

    def outfcn(t, xc, xm, params):
        fault, u, _, _, z1, mu, alpha = memo(t, xc, xm)
        values = {"u": u, "admissible": float(fault is None), "z1": z1, "mu": mu}
        y: List[float] = []
        for o in outputs:
            y.extend(alpha if o == "alpha" else [values[o]])
        return np.array(y)

    sys = ct.nlsys(updfcn, outfcn, inputs=inputs, outputs=out_names, states=states, name=name)
    sys.x0 = np.array(x0, dtype=float)
    return sys


def _board(ct, scenario, outputs, out_names, inputs, x0, zeta0, name):
    sample_time = _sample_time(scenario)
    n = scenario.order
    states = [f"thetahat{i}" for i in range(1, n + 1)] + ["zeta", "v_prev", "pending"]
    registers0 = list(x0[:n]) + [zeta0, 0.0, 0.0]

    def step(t, regs, xm):
        return scenario._board_step(t, list(xm), list(regs))

    memo = _Memo(step)

    def updfcn(t, regs, xm, params):
        return np.array(memo(t, regs, xm)[5])

    def outfcn(t, regs, xm, params):
        fault, u, u_cmd, sat, rate, _ = memo(t, regs, xm)
        values = {"u": u, "admissible": float(fault is None), "u_cmd": u_cmd,
                  "saturated": float(sat), "rate_limited": float(rate)}
        alpha: List[float] = []
        if any(o in ("z1", "mu", "alpha") for o in outputs):
            # The law at the board's registers (zeta stays zeta(0) with a known direction).
            _, _, _, _, z1, mu, alpha = scenario._law(t, list(xm), list(regs[:n]), regs[n])
            values.update(z1=z1, mu=mu)
        y: List[float] = []
        for o in outputs:
            y.extend(alpha if o == "alpha" else [values[o]])
        return np.array(y)

    sys = ct.nlsys(updfcn, outfcn, inputs=inputs, outputs=out_names, states=states,
                   dt=sample_time, name=name)
    sys.x0 = np.array(registers0, dtype=float)
    return sys


def _sample_time(scenario) -> float:
    ts = scenario.sample_time
    if ts is None:
        raise ValueError(f"{scenario.file}: sampled=True needs an [implementation] table "
                         "with sample_time")
    return ts


def closed_loop(scenario, *, name: str = "ftafc_closed_loop"):
    """The closed loop of ``scenario`` in continuous time (plant and controller, in plant
    coordinates) as a python-control ``NonlinearIOSystem`` without inputs.

    States: the plant's (``state_names``), ``thetahat1..n`` (and ``zeta``). Outputs: the
    plant's states, ``u`` (named as the scenario's input), ``z1``, ``mu`` and ``admissible``.
    ``x0`` is ``[x(0), thetahat(0), (zeta(0))]``. Where the controller is not defined the loop
    runs on with ``u = 0`` and frozen adaptive parameters, and ``admissible`` is 0.

    ftafc's own run (``Scenario.simulate``) integrates the same loop in error coordinates with
    an implicit solver and is far faster; this system is for python-control's tools (a
    linearisation, an interconnection with more blocks, its plots).
    """
    ct = _ct()
    n = scenario.order
    adaptive, a0, zeta0 = _adaptive(scenario)
    nuss = scenario.nussbaum
    x_0 = list(scenario.initial_state[0])

    def law(t, xs, _unused):
        x = list(xs[:n])
        theta = list(xs[n:2 * n])
        zeta = xs[2 * n] if nuss else zeta0
        fault, u, theta_dot, zeta_dot, z1, mu, _ = scenario._law(t, x, theta, zeta)
        dx = scenario._plant_rates(t, x, u)
        rates = dx + list(theta_dot) + ([zeta_dot] if nuss else [])
        return rates, [*x, u, z1, mu, float(fault is None)]

    memo = _Memo(law)

    def updfcn(t, xs, _u, params):
        return np.array(memo(t, xs, ())[0])

    def outfcn(t, xs, _u, params):
        return np.array(memo(t, xs, ())[1])

    outputs = list(scenario.state_names) + [scenario.input_name, "z1", "mu", "admissible"]
    sys = ct.nlsys(updfcn, outfcn, inputs=0, outputs=outputs,
                   states=list(scenario.state_names) + adaptive, name=name)
    sys.x0 = np.array(x_0 + a0, dtype=float)
    return sys


def to_control(result):
    """An ftafc run (:class:`ftafc.SimulationResult`) as python-control's ``TimeResponseData``.

    Outputs: the plant's states and ``u`` (the applied input in a sampled run); states: the
    plant's, ``thetahat1..n`` (and ``zeta``); no inputs (the closed loop has none). So
    ``.plot()`` and python-control's analysis of responses work on ftafc's runs.
    """
    ct = _ct()
    scn = result.scenario
    names = list(scn.state_names)
    outputs = np.vstack([result.x.T, result.u[np.newaxis, :]])
    states = [result.x.T, result.theta.T]
    state_labels = names + [f"thetahat{i}" for i in range(1, scn.order + 1)]
    if result.zeta is not None:
        states.append(result.zeta[np.newaxis, :])
        state_labels.append("zeta")
    return ct.TimeResponseData(
        np.asarray(result.t),
        outputs,
        states=np.vstack(states),
        output_labels=names + [scn.input_name],
        state_labels=state_labels,
        title=f"ftafc: {scn.name} ({result.status})",
        sysname=scn.name,
        issiso=False,
        plot_inputs=False,
        success=result.completed,
        message=None if result.completed else (result.stop_reason or {}).get("message"),
    )
