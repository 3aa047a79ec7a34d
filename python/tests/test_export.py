"""The FMUs of `ftafc export` in FMPy: both validate, the closed-loop unit simulates alone as
`ftafc run` does, and the controller unit co-simulated against the plant in a small master
loop here agrees too."""

import csv
import math
import os

import pytest

from conftest import EXAMPLES

if os.environ.get("FTAFC_REQUIRE_FMPY"):
    import fmpy  # noqa: F401  (CI installs it: a missing FMPy is a failure there)
else:
    fmpy = pytest.importorskip("fmpy")

from fmpy import extract, read_model_description, simulate_fmu  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

T_END = 5.0


@pytest.fixture(scope="module")
def exported(cli, tmp_path_factory):
    """Example 1's plant on a 1 kHz board (the bundled sampled-1khz design, without noise,
    5 s), its run, and both FMUs."""
    d = tmp_path_factory.mktemp("export")
    text = (EXAMPLES / "sampled-1khz.toml").read_text()
    text = text.replace("noise_std = [1e-3, 1e-3]", "noise_std = [0.0, 0.0]")
    text = text.replace("t_end = 20.0", f"t_end = {T_END}")
    scn = d / "board.toml"
    scn.write_text(text)
    cli("run", scn, "--out", d / "run")
    cli("export", scn, "--target", "fmu", "--out", d / "ctl")
    cli("export", scn, "--target", "fmu", "--closed-loop", "--out", d / "loop")
    with open(d / "run" / "trajectory.csv") as f:
        rows = list(csv.DictReader(f))
    return {
        "run": {round(float(r["t"]), 9): (float(r["x1"]), float(r["x2"])) for r in rows},
        "controller": str(d / "ctl" / "ftafc.fmu"),
        "loop": str(d / "loop" / "ftafc_loop.fmu"),
    }


def test_both_units_validate(exported):
    for unit in ("controller", "loop"):
        assert validate_fmu(exported[unit]) == [], unit
        md = read_model_description(exported[unit])
        assert md.fmiVersion == "2.0" and md.coSimulation is not None


def test_closed_loop_unit_simulates_as_ftafc_run(exported):
    r = simulate_fmu(exported["loop"], stop_time=T_END, output_interval=0.005,
                     output=["x1", "x2", "u", "status"])
    assert r["status"][-1] == 0
    worst, compared = 0.0, 0
    for row in r:
        key = round(float(row["time"]), 9)
        if key in exported["run"]:
            x1, x2 = exported["run"][key]
            worst = max(worst, abs(row["x1"] - x1), abs(row["x2"] - x2))
            compared += 1
    assert compared > 900
    assert worst <= 1e-6, worst


def rates(t, x, u):
    """Example 1's plant."""
    x1, x2 = x
    return (0.1 * x1 + x2 + 0.5 * math.cos(t),
            0.1 * x1 * x2 - 0.2 * x1 + (1 + x1 * x1) * u + 0.5 * math.cos(10 * t))


def rk4(t, x, u, h, substeps):
    dt = h / substeps
    for i in range(substeps):
        s = t + i * dt
        k1 = rates(s, x, u)
        k2 = rates(s + dt / 2, [x[j] + dt / 2 * k1[j] for j in range(2)], u)
        k3 = rates(s + dt / 2, [x[j] + dt / 2 * k2[j] for j in range(2)], u)
        k4 = rates(s + dt, [x[j] + dt * k3[j] for j in range(2)], u)
        x = [x[j] + dt / 6 * (k1[j] + 2 * k2[j] + 2 * k3[j] + k4[j]) for j in range(2)]
    return x


def test_controller_unit_in_a_master_loop_agrees_with_ftafc_run(exported):
    path = exported["controller"]
    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ts = float(md.defaultExperiment.stepSize)
    unit = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                     modelIdentifier=md.coSimulation.modelIdentifier, instanceName="board")
    unit.instantiate()
    unit.setupExperiment(startTime=0.0)
    unit.enterInitializationMode()
    unit.exitInitializationMode()
    x = [2.2, 0.0]
    worst, compared = 0.0, 0
    steps = round(T_END / ts)
    for k in range(steps):
        t = k * ts
        key = round(t, 9)
        if key in exported["run"]:
            want = exported["run"][key]
            worst = max(worst, abs(x[0] - want[0]), abs(x[1] - want[1]))
            compared += 1
        unit.setReal([vr["x1"], vr["x2"]], x)
        unit.doStep(currentCommunicationPoint=t, communicationStepSize=ts)
        (u,) = unit.getReal([vr["u"]])
        assert unit.getInteger([vr["status"]]) == [0]
        x = rk4(t, x, u, ts, 8)
    unit.terminate()
    unit.freeInstance()
    assert compared > 900
    assert worst <= 1e-6, worst
