"""What a plant written in Python costs against the same plant as an expression (a benchmark,
not a test).

    python python/examples/python_plant_cost.py [T_END] [--runs 7]

Example 1 over T_END seconds (default 20) four ways: the built-in plant, the plant as
expressions (`examples/paper-example-1-expr.toml`), and the plant as a Python function with
its Jacobian taken by central differences or given by a second function. Prints the median
wall time of `simulate()` over the runs, its ratio to the expression plant, the number of
plant calls, and the largest difference in x from the built-in run.
"""

import argparse
import pathlib
import statistics
import time

import numpy as np

import ftafc

ROOT = pathlib.Path(__file__).resolve().parents[2]
CALLS = [0]


def example_1(t, x, u):
    CALLS[0] += 1
    x1, x2 = x
    return np.array([0.1 * x1 + x2 + 0.5 * np.cos(t),
                     0.1 * x1 * x2 - 0.2 * x1 + (1.0 + x1 * x1) * u + 0.5 * np.cos(10.0 * t)])


def example_1_jacobian(t, x, u):
    CALLS[0] += 1
    x1, x2 = x
    return (np.array([[0.1, 1.0], [0.1 * x2 - 0.2 + 2.0 * x1 * u, 0.1 * x1]]),
            np.array([0.0, 1.0 + x1 * x1]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("t_end", nargs="?", type=float, default=20.0)
    ap.add_argument("--runs", type=int, default=7)
    a = ap.parse_args()
    values = {"simulation.t_end": a.t_end}
    text = (ROOT / "examples" / "paper-example-1.toml").read_text()
    bare = text.replace('builtin = "paper-example-1"\n', "")
    cases = [
        ("built-in", ftafc.load(ROOT / "examples" / "paper-example-1.toml")),
        ("expressions", ftafc.load(ROOT / "examples" / "paper-example-1-expr.toml")),
        ("Python, differences", ftafc.Scenario.from_toml(bare, "py.toml", plant=example_1)),
        ("Python, Jacobian", ftafc.Scenario.from_toml(bare, "py.toml", plant=example_1,
                                                       jacobian=example_1_jacobian)),
    ]
    results = {}
    for name, scn in cases:
        scn = scn.with_values(values)
        scn.simulate()  # the checks, cached
        times = []
        for _ in range(a.runs):
            CALLS[0] = 0
            start = time.perf_counter()
            r = scn.simulate()
            times.append(time.perf_counter() - start)
        results[name] = (statistics.median(times), CALLS[0], r)
    base = results["expressions"][0]
    ref = results["built-in"][2]
    print(f"Example 1 over {a.t_end} s, median of {a.runs} runs")
    for name, (med, calls, r) in results.items():
        dx = np.max(np.abs(r.x - ref.x)) if len(r.t) == len(ref.t) else float("nan")
        print(f"  {name:20s} {med * 1e3:9.1f} ms  {med / base:6.1f} x expressions  "
              f"{calls:7d} Python calls  max |x - built-in| = {dx:.1e}")


if __name__ == "__main__":
    main()
