"""The paper's Example 1 loop built with python-control, two ways, against ftafc's own run.

1. ftafc's controller (``ftafc.control.controller``) around the plant written in Python as a
   python-control ``nlsys``, joined by ``interconnect``;
2. the whole loop from ftafc (``ftafc.control.closed_loop``);

both integrated by python-control (SciPy's Radau), and compared with ``Scenario.simulate``
(``to_control()`` makes its run a ``TimeResponseData`` too). Run from the repository root::

    python python/examples/with_python_control.py [T_END]
"""

import pathlib
import sys
import time

import control as ct
import numpy as np

import ftafc
import ftafc.control as fc

ROOT = pathlib.Path(__file__).resolve().parents[2]


def plant_example_1():
    """Example 1's plant in Python: x1' = 0.1 x1 + x2 + 0.5 cos t,
    x2' = 0.1 x1 x2 - 0.2 x1 + (1 + x1^2) u + 0.5 cos 10t."""

    def rates(t, x, u, params):
        x1, x2 = x
        return [0.1 * x1 + x2 + 0.5 * np.cos(t),
                0.1 * x1 * x2 - 0.2 * x1 + (1 + x1 ** 2) * u[0] + 0.5 * np.cos(10 * t)]

    return ct.nlsys(rates, lambda t, x, u, params: x, inputs=["u"], outputs=["x1", "x2"],
                    states=["x1", "x2"], name="plant")


def main(t_end: float = 2.0) -> None:
    scn = ftafc.load(ROOT / "examples" / "paper-example-1.toml").with_values(
        {"simulation.t_end": t_end})
    timepts = np.linspace(0.0, t_end, int(round(t_end / 0.01)) + 1)
    solver = {"method": "Radau", "rtol": 1e-8, "atol": 1e-10}

    ctrl = fc.controller(scn)
    plant = plant_example_1()
    loop = ct.interconnect([plant, ctrl], inplist=[], outlist=["x1", "x2", "u", "admissible"],
                           name="example-1")
    x0 = np.concatenate([scn.initial_state[0], ctrl.x0])
    start = time.perf_counter()
    r1 = ct.input_output_response(loop, timepts, initial_state=x0, solve_ivp_kwargs=solver)
    t1 = time.perf_counter() - start

    whole = fc.closed_loop(scn)
    start = time.perf_counter()
    r2 = ct.input_output_response(whole, timepts, initial_state=whole.x0,
                                  solve_ivp_kwargs=solver)
    t2 = time.perf_counter() - start

    start = time.perf_counter()
    own = scn.with_values({"simulation.output_step": 0.01}).simulate()
    t3 = time.perf_counter() - start
    ref = own.to_control()

    x1_ref = ref.outputs[0]
    print(f"Example 1 over {t_end} s, x1 compared on {len(timepts)} points")
    print(f"  interconnect(plant in Python, ftafc controller): {t1:8.3f} s, "
          f"max |x1 - ftafc| = {np.max(np.abs(r1.outputs[0] - x1_ref)):.2e}, "
          f"admissible throughout: {bool(np.all(r1.outputs[3] == 1.0))}")
    print(f"  ftafc.control.closed_loop:                      {t2:8.3f} s, "
          f"max |x1 - ftafc| = {np.max(np.abs(r2.outputs[0] - x1_ref)):.2e}")
    print(f"  ftafc's own run (Scenario.simulate):            {t3:8.3f} s")


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 2.0)
