"""tune() and implementable(): the command line's tune.json and implementable.json, from
Python, and the board metrics of a sampled run."""

import json

import pytest

import ftafc
from conftest import EXAMPLES

TUNE = """base = "{base}"
seed = 2
max_runs = 12
[vary]
"performance.mu_t0" = {{ min = 1.0, max = 3.0, scale = "log" }}
"controller.k[1]" = {{ min = 0.5, max = 4.0, scale = "log" }}
[require]
completed = true
saturated_fraction = {{ max = 0.05 }}
[minimize]
metric = "performance.mu_t0"
"""


@pytest.fixture(scope="module")
def tune_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("tune")
    f = d / "tune.toml"
    f.write_text(TUNE.format(base=(EXAMPLES / "board-1khz.toml").as_posix()))
    return f


def test_tune_gives_the_command_lines_result(tune_file, cli, tmp_path):
    res = ftafc.tune(tune_file, jobs=1, holdout=2)
    assert res.all_held
    assert res.document["runs"] == 12
    assert res.tuned_toml.startswith("# Tuned by `ftafc tune")
    assert len(res.rows) == 12
    cli("tune", tune_file, "--out", tmp_path / "out", "--jobs", "2", "--holdout", "2")
    doc = json.loads((tmp_path / "out" / "tune.json").read_text())
    assert doc["best"]["values"] == res.best["values"]
    assert doc["best"]["cases"] == res.best["cases"]
    assert (tmp_path / "out" / "tuned.toml").read_text() == res.tuned_toml
    # The tuned design loads and runs as tuned.
    s = res.scenario().simulate().summary
    assert s["saturated_fraction"] == res.best["cases"][0]["metrics"]["saturated_fraction"]
    assert s["actuation"] == res.best["cases"][0]["metrics"]["actuation"]


def test_tune_on_an_executor_gives_the_same_search(tune_file):
    from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

    local = ftafc.tune(tune_file, jobs=2, holdout=2)
    for make in (ThreadPoolExecutor, ProcessPoolExecutor):
        with make(2) as ex:
            remote = ftafc.tune(tune_file, holdout=2, executor=ex)
        assert remote.csv_text == local.csv_text, make
        assert remote.best == local.best
        assert remote.tuned_toml == local.tuned_toml
        assert remote.document["verification"] == local.document["verification"]

    class Broken:
        def submit(self, *args):
            raise RuntimeError("the cluster is down")

    with pytest.raises(ftafc.SimulationError, match="the cluster is down"):
        ftafc.tune(tune_file, holdout=0, executor=Broken())


def test_tune_refuses_bad_input(tune_file, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(tune_file.read_text().replace("controller.k[1]", "controller.kk[1]"))
    with pytest.raises(ftafc.ScenarioError) as e:
        ftafc.tune(bad)
    assert e.value.key == "vary.controller.kk[1]" and e.value.line == 6
    with pytest.raises(ValueError):
        ftafc.tune(tune_file, jobs=0)
    with pytest.raises(ftafc.ScenarioError):
        ftafc.tune(tmp_path / "missing.toml")


def test_a_sampled_run_reports_its_actuation():
    # Its first 2 s, which it completes (the whole example stops at about 2.5 s).
    scn = ftafc.load(EXAMPLES / "board-1khz.toml").with_values({"simulation.t_end": 2.0})
    s = scn.simulate().summary
    assert s["actuation"] == "relay"
    assert s["saturated_fraction"] > 0.5
    assert s["max_abs_u_cmd"] > 1e3 * s["max_abs_u"]
    assert s["actuation_detail"]["relay"] == 0.5


def test_implementable_answers_both_questions(cli, tmp_path):
    scn = ftafc.load(EXAMPLES / "sampled-1khz.toml")
    doc = ftafc.implementable(scn, min=1e-3)
    assert 0.03 < doc["largest_sample_time"] < 0.04
    assert doc["largest_sample_time_actuation_ok"] is None
    cli("implementable", EXAMPLES / "sampled-1khz.toml", "--min", "1e-3", "--out", tmp_path)
    other = json.loads((tmp_path / "implementable.json").read_text())
    for k in ["largest_sample_time", "smallest_failing_sample_time",
              "largest_sample_time_actuation_ok", "reference_u_total_variation"]:
        assert other[k] == doc[k], k
    assert [r["sample_time"] for r in other["runs"]] == [r["sample_time"] for r in doc["runs"]]
    with pytest.raises(ValueError):
        ftafc.implementable(scn, min=0.1, max=0.01)


def test_feasibility_gives_the_command_lines_gains(cli, tmp_path):
    scn = ftafc.load(EXAMPLES / "paper-example-1.toml")
    doc = ftafc.feasibility(scn)
    assert doc["mode"] == "set" and len(doc["gains"]) == 1
    cli("feasibility", EXAMPLES / "paper-example-1.toml", "--out", tmp_path)
    other = json.loads((tmp_path / "feasibility.json").read_text())
    assert other["gains"] == doc["gains"]
    assert other["constraints"] == doc["constraints"]
    with pytest.raises(ValueError):
        ftafc.feasibility(scn, mode="guess")


def test_feasibility_and_implementable_take_a_path():
    # As tune() does: the path of a scenario file is loaded; anything else is a TypeError that
    # says what is expected.
    path = EXAMPLES / "paper-example-1.toml"
    a, b = ftafc.feasibility(path), ftafc.feasibility(ftafc.load(path))
    a.pop("wall_time_s"), b.pop("wall_time_s")
    assert a == b
    assert ftafc.feasibility(str(path))["gains"] == a["gains"]
    short = ftafc.implementable(path, min=0.01, max=0.1)
    assert short["largest_sample_time"] is None and short["bounds"] == [0.01, 0.1]
    with pytest.raises(TypeError, match="a Scenario or the path of a scenario file, got int"):
        ftafc.feasibility(3)
    with pytest.raises(ftafc.ScenarioError):
        ftafc.feasibility(path.with_name("missing.toml"))
