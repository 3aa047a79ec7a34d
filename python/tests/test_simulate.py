"""simulate(): the same table and summary as `ftafc run`, NumPy views, pandas, the GIL."""

import csv
import json
import threading

import numpy as np
import pytest

import ftafc
from conftest import EXAMPLES


def run_cli(cli, tmp_path, name):
    out = tmp_path / name
    cli("run", EXAMPLES / f"{name}.toml", "--out", out)
    with open(out / "trajectory.csv", newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:], json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("name", ["paper-example-1", "paper-example-2", "unknown-direction"])
def test_result_equals_trajectory_csv(cli, tmp_path, name):
    header, rows, summary = run_cli(cli, tmp_path, name)
    r = ftafc.load(EXAMPLES / f"{name}.toml").simulate()
    assert r.columns == header
    assert r.data.shape == (len(rows), len(header))
    # Column by column, every printed digit: the CSV holds shortest round-trip decimals, so
    # equal doubles print the same digits.
    for j, col in enumerate(header):
        want = np.array([float(row[j]) for row in rows])
        got = r[col]
        bad = np.flatnonzero(got != want)
        assert bad.size == 0, f"{name}: column {col} differs first at row {bad[:1]}"
    # The named views are the same numbers.
    n = r.x.shape[1]
    assert np.array_equal(r.t, r["t"]) and np.array_equal(r.u, r["u"])
    assert np.array_equal(r.mu, r["mu"]) and np.array_equal(r.e, r["e"])
    assert np.array_equal(r.yd, r["yd"])
    for i in range(n):
        assert np.array_equal(r.x[:, i], r[f"x{i + 1}"])
        assert np.array_equal(r.z[:, i], r[f"z{i + 1}"])
        assert np.array_equal(r.theta[:, i], r[f"theta{i + 1}"])
    for i in range(n - 1):
        assert np.array_equal(r.alpha[:, i], r[f"alpha{i + 1}"])
    assert (r.zeta is not None) == ("zeta" in header)
    # summary.json, the wall-clock time aside.
    got = dict(r.summary)
    assert got.pop("wall_time_s") > 0 and summary.pop("wall_time_s") > 0
    assert got == summary
    assert r.status == summary["status"] == "completed" and r.stop_reason is None


def test_columns_of_names_the_table_columns(example1):
    r = example1.with_values({"simulation.t_end": 0.1}).simulate()
    n = example1.order
    assert example1.columns_of("x") == [f"x{i}" for i in range(1, n + 1)]
    for signal, view in [("x", r.x), ("alpha", r.alpha), ("theta", r.theta)]:
        names = example1.columns_of(signal)
        assert view.shape[1] == len(names)
        for j, c in enumerate(names):
            assert np.array_equal(view[:, j], r[c])
    assert example1.columns_of("u") == ["u"]
    with pytest.raises(ValueError, match="not a signal"):
        example1.columns_of("alphas")


def test_unknown_column(example1):
    r = example1.with_values({"simulation.t_end": 0.1}).simulate()
    with pytest.raises(KeyError, match="not a column"):
        r["x9"]


def test_stopped_run_is_a_result_not_an_error(cli, tmp_path):
    # A step budget far too small for the horizon: the run stops, keeps what it computed and
    # says why.
    text = (EXAMPLES / "paper-example-1.toml").read_text()
    scn = ftafc.Scenario.from_toml(text, "p.toml").with_values(
        {"simulation.max_steps": 50, "simulation.t_end": 5.0})
    r = scn.simulate()
    assert r.status == "stopped" and not r.completed
    assert r.stop_reason["kind"] == r.summary["stop_reason"]["kind"] == "step_limit"
    assert r.summary["t_stop"] == r.stop_reason["t"] < 5.0
    assert len(r.t) == r.summary["samples"] and r.t[-1] == r.summary["t_last"]


def test_failed_check_refuses_unless_forced():
    # Example 1 with the wrong control direction: `ftafc check` fails Assumption 2 (the sign
    # of the input gain), so `run` refuses it without --force; so does simulate().
    text = (EXAMPLES / "paper-example-1.toml").read_text()
    scn = ftafc.Scenario.from_toml(text, "p.toml").with_values(
        {"controller.direction": "negative", "simulation.t_end": 0.01})
    fails = [l for l in scn.check() if l.verdict == "fail"]
    assert [l.name for l in fails] == ["assumption_gn"]
    with pytest.raises(ftafc.SimulationError, match="force=True") as e:
        scn.simulate()
    assert "assumption_gn" in str(e.value)
    # Forced, the wrong sign drives the loop away at once: x2 races to its constraint and the
    # step size collapses within 1e-4 s.
    forced = scn.simulate(force=True)
    assert forced.status == "stopped", forced.summary
    assert forced.stop_reason["kind"] == "step_size_underflow"
    assert forced.stop_reason["t"] < 1e-3


def test_to_pandas(example1):
    pd = pytest.importorskip("pandas")
    r = example1.with_values({"simulation.t_end": 1.0}).simulate()
    df = r.to_pandas()
    assert isinstance(df, pd.DataFrame)
    assert list(df.columns) == r.columns and len(df) == len(r)
    assert np.array_equal(df["z1"].to_numpy(), r["z1"])


def test_simulate_releases_the_gil(example1):
    """While one thread runs a long simulation, another Python thread counts to N.

    Event-based, no clock: the counter starts when the simulating thread is about to call
    simulate() and, having counted to N, records whether the simulation is still running. Were
    the GIL held through the run, the counter could only move in a switch interval (5 ms) before
    the call enters Rust, far fewer than N = 1e5 iterations (about 30 ms of counting), and would
    finish after the run. The run (1200 s of Example 1) lasts 20 to 60 times as long as the count
    on the machines measured: both are CPU-bound, so the ratio does not depend on their speed.
    """
    long = example1.with_values({"simulation.t_end": 1200.0})
    n = 100_000
    started, done = threading.Event(), threading.Event()
    seen = {}

    def count():
        started.wait()
        i = 0
        while i < n:
            i += 1
        seen["simulating"] = not done.is_set()

    def simulate():
        started.set()
        seen["result"] = long.simulate()
        done.set()

    c = threading.Thread(target=count)
    c.start()
    s = threading.Thread(target=simulate)
    s.start()
    s.join()
    c.join()
    assert seen["result"].completed
    assert seen["simulating"], "the counter could not run while simulate() ran: the GIL was held"


def test_results_are_deterministic(example1):
    a = example1.with_values({"simulation.t_end": 2.0}).simulate()
    b = example1.with_values({"simulation.t_end": 2.0}).simulate()
    assert np.array_equal(a.data, b.data)


def test_ctrl_c_stops_a_long_run(tmp_path):
    """SIGINT during simulate() raises KeyboardInterrupt instead of waiting for the run."""
    import signal
    import subprocess
    import sys

    from conftest import EXAMPLES

    script = tmp_path / "long.py"
    # Python's own Ctrl-C handler, whatever the launcher left: a test run started in the
    # background of a shell without job control inherits SIGINT ignored, and Python then
    # installs no handler at all (the run would go on to its end, and prove nothing).
    script.write_text(
        "import ftafc, signal, sys\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        f"s = ftafc.load({str(EXAMPLES / 'paper-example-1.toml')!r})\n"
        "s = s.with_values({'simulation.t_end': 1e6, 'simulation.output_step': 1.0})\n"
        "print('started', flush=True)\n"
        "s.simulate()\n"
        "print('finished', flush=True)\n"
    )
    p = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "started"
    import time

    time.sleep(0.3)  # inside the run (a million seconds of simulated time take about half a minute)
    p.send_signal(signal.SIGINT)
    try:
        out, err = p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        p.kill()
        raise AssertionError("simulate() ignored Ctrl-C")
    assert "KeyboardInterrupt" in err and "finished" not in out, (p.returncode, out, err)


def test_summary_is_a_fresh_dict_each_time(example1):
    r = example1.with_values({"simulation.t_end": 0.2}).simulate()
    a = r.summary
    a["max_abs_u"] = -1.0
    a["parameters"]["n"] = 99
    b = r.summary
    assert b["max_abs_u"] > 0 and b["parameters"]["n"] == 2
    assert b is not a


def test_settled_is_none_before_t0(example1):
    # A run that ends before T0 never put "settled" to the test.
    r = example1.with_values({"simulation.t_end": 1.0}).simulate()
    assert r.summary["settled"] is None and r.summary["max_abs_z1_after_T0"] is None


@pytest.mark.parametrize("name", ["paper-example-1.toml", "unknown-direction.toml", "sampled-1khz.toml"])
def test_result_pickles(name):
    # A result sent to another process (multiprocessing, dask) or kept: every array, the
    # status, the stop and the summary come back; the summary is the one computed here.
    import pickle

    s = ftafc.load(EXAMPLES / name).with_values({"simulation.t_end": 0.3})
    r = s.simulate(force=True)
    back = pickle.loads(pickle.dumps(r))
    assert back.columns == r.columns and back.status == r.status
    assert back.stop_reason == r.stop_reason
    for a in ("data", "t", "x", "u", "z", "alpha", "theta", "mu", "yd", "e", "zeta"):
        if getattr(r, a) is None:
            assert getattr(back, a) is None
        else:
            np.testing.assert_array_equal(getattr(back, a), getattr(r, a))
    assert back.summary == r.summary
    assert repr(back) == repr(r) and len(back) == len(r)


def test_a_stopped_result_pickles():
    r = ftafc.load(EXAMPLES / "paper-example-1.toml").with_values(
        {"simulation.max_steps": 50, "simulation.t_end": 5.0}).simulate()
    back = pickle_roundtrip(r)
    assert back.status == "stopped" and not back.completed
    assert back.stop_reason == r.stop_reason and back.stop_reason["kind"] == "step_limit"
    assert back.summary == r.summary


def pickle_roundtrip(obj):
    import pickle

    return pickle.loads(pickle.dumps(obj))
