"""What the Python call costs on top of the Rust run (a benchmark, not a test).

    python python/examples/overhead.py [SCENARIO.toml] [--runs 31]

For each run: the time of `simulate()` in Python minus the run's own `wall_time_s` (measured
in Rust around the integration), i.e. the checks' cache lookup, releasing and retaking the
GIL, the watcher thread, and the conversion of every column to NumPy. `summary` is built on
first access (the conditioning along the run it reports takes milliseconds) and is timed on
its own. Prints medians and quartiles.
"""

import argparse
import pathlib
import statistics
import time

import ftafc

HERE = pathlib.Path(__file__).resolve().parent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario", nargs="?",
                    default=str(HERE.parent.parent / "examples" / "paper-example-1.toml"))
    ap.add_argument("--runs", type=int, default=31)
    a = ap.parse_args()
    scn = ftafc.load(a.scenario)
    scn.simulate().summary  # warm up: the checks' cache, the engine's tape, NumPy's import
    over, run, summ = [], [], []
    for _ in range(a.runs):
        t0 = time.perf_counter()
        r = scn.simulate()
        t1 = time.perf_counter()
        s = r.summary
        t2 = time.perf_counter()
        over.append(t1 - t0 - s["wall_time_s"])
        run.append(s["wall_time_s"])
        summ.append(t2 - t1)

    def q(v):
        qs = statistics.quantiles(v, n=4)
        return f"median {statistics.median(v) * 1e3:.3f} ms (quartiles {qs[0] * 1e3:.3f}, {qs[2] * 1e3:.3f})"

    print(f"{scn.name}: {len(r)} rows x {len(r.columns)} columns, {a.runs} runs")
    print(f"  Rust run (wall_time_s):       {q(run)}")
    print(f"  Python overhead of simulate(): {q(over)}")
    print(f"  summary on first access:      {q(summ)}")


if __name__ == "__main__":
    main()
