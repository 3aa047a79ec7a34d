"""sweep(): the rows of `ftafc sweep`'s runs.csv, whichever executor runs them."""

import csv
import math
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import pytest

import ftafc
from conftest import EXAMPLES

GRID = {"performance.mu_t0": [0.05, 0.2], "controller.k[1]": [4.0, 6.4, 8.0]}


@pytest.fixture(scope="module")
def short(example1):
    return example1.with_values({"simulation.t_end": 2.0})


@pytest.fixture(scope="module")
def local(short):
    return ftafc.sweep(short, grid=GRID)


def test_grid_rows_and_values(local, short):
    assert [r["index"] for r in local] == list(range(6))
    # The last key varies fastest.
    assert [(r["performance.mu_t0"], r["controller.k[1]"]) for r in local] == [
        (m, k) for m in GRID["performance.mu_t0"] for k in GRID["controller.k[1]"]]
    assert "wall_time_s" not in local[0]
    assert all(r["status"] == "completed" for r in local)
    # Each row is the single run of the same values.
    r = local[4]
    single = short.with_values({"performance.mu_t0": 0.2, "controller.k[1]": 6.4}).simulate()
    s = single.summary
    assert r["max_abs_u"] == s["max_abs_u"] and r["steps"] == s["steps"]
    assert r["max_abs_z1_after_T0"] == s["max_abs_z1_after_T0"]
    assert r["funnel_held"] is s["funnel_held"] and r["settled"] is s["settled"]
    assert r["constraint_margin_x1"] == s["constraint_margin"][0]


def test_rows_equal_cli_runs_csv(local, short, cli, tmp_path):
    base = tmp_path / "base.toml"
    base.write_text(short.text)
    sw = tmp_path / "sweep.toml"
    sw.write_text('base = "base.toml"\n[grid]\n'
                  + "".join(f'"{k}" = {v}\n' for k, v in GRID.items()))
    cli("sweep", sw, "--out", tmp_path / "out", "--jobs", "2")
    with open(tmp_path / "out" / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(local)
    for want, got in zip(rows, local):
        assert list(want)[:-1] == list(got)  # the columns, wall_time_s aside
        for k, v in got.items():
            w = want[k]
            if v is None:
                assert w == ""
            elif isinstance(v, bool):
                assert w == ("true" if v else "false")
            elif isinstance(v, int):
                assert int(w) == v
            elif isinstance(v, float):
                assert float(w) == v
            else:
                assert w == v


def test_same_table_with_a_process_pool(local, short):
    with ProcessPoolExecutor(max_workers=2) as ex:
        assert ftafc.sweep(short, grid=GRID, executor=ex, chunksize=1) == local


def test_same_table_with_a_thread_pool(local, short):
    with ThreadPoolExecutor(max_workers=3) as ex:
        assert ftafc.sweep(short, grid=GRID, executor=ex, chunksize=2) == local


def test_same_table_with_dask(local, short):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            got = ftafc.sweep(short, grid=GRID, executor=client.get_executor())
    assert got == local


def test_jobs_do_not_change_the_table(local, short):
    assert ftafc.sweep(short, grid=GRID, jobs=1) == local


def test_timings_and_frame(short):
    pd = pytest.importorskip("pandas")
    rows = ftafc.sweep(short, grid={"performance.mu_t0": [0.1]}, timings=True)
    assert rows[0]["wall_time_s"] > 0
    df = ftafc.sweep(short, grid=GRID, as_frame=True)
    assert isinstance(df, pd.DataFrame) and len(df) == 6
    assert list(df.columns[:3]) == ["index", "performance.mu_t0", "controller.k[1]"]


def test_monte_carlo_is_seeded(short):
    rnd = {"plant.initial_state[1]": {"uniform": [2.4, 2.6]}}
    a = ftafc.sweep(short, random=rnd, samples=4, seed=7)
    b = ftafc.sweep(short, random=dict(rnd, samples=4, seed=7))
    c = ftafc.sweep(short, random=rnd, samples=4, seed=8)
    assert a == b and a != c
    assert all(2.4 <= r["plant.initial_state[1]"] < 2.6 for r in a)


def test_refused_values_are_rows(short):
    rows = ftafc.sweep(short, grid={"performance.lambda": [0.3, 0.9]})
    assert [r["status"] for r in rows] == ["completed", "refused"]
    assert rows[1]["stop_reason"].startswith("refused: performance.lambda")
    assert rows[1]["max_abs_u"] is None


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"grid": {"performance.nope": [1.0]}}, "performance.nope"),
        ({"grid": {"performance.mu_t0": []}}, "performance.mu_t0"),
        ({"random": {"performance.mu_t0": {"uniform": [0.2, 0.1]}}, "samples": 3},
         "performance.mu_t0"),
        ({"random": {"performance.mu_t0": {"uniform": [0.1, 0.2]}}}, "random.samples"),
        ({}, ""),
    ],
)
def test_bad_sweeps_raise_before_any_run(short, kwargs, key):
    with pytest.raises(ftafc.ScenarioError) as e:
        ftafc.sweep(short, **kwargs)
    assert e.value.key == key


def test_sweep_wall_time_is_finite(short):
    rows = ftafc.sweep(short, grid={"performance.mu_t0": [0.1]}, timings=True)
    assert math.isfinite(rows[0]["wall_time_s"])
