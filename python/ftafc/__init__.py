"""ftafc: finite-time adaptive fuzzy tracking control of state-constrained pure-feedback
systems (Wu, Wang, Ma), from Python.

The mathematics and the simulation are the Rust library's; this package hands its results to
NumPy (and pandas), with the same columns, numbers and messages as the ``ftafc`` command line::

    import ftafc
    scn = ftafc.load("examples/paper-example-1.toml")
    res = scn.simulate()              # the GIL is released while it runs
    res.t, res.x[:, 0], res.u         # NumPy arrays, the columns of trajectory.csv
    res.summary["funnel_held"]        # summary.json as a dict
    rows = ftafc.sweep(scn, grid={"performance.mu_t0": [0.05, 0.1]})
"""

from __future__ import annotations

import json
import math
import os
from typing import Any, Dict, List, Mapping, Optional, Sequence

from . import _native
from ._errors import ScenarioError, SimulationError
from ._native import CheckLine, Scenario, SimulationResult

__all__ = [
    "CheckLine",
    "Scenario",
    "ScenarioError",
    "SimulationError",
    "SimulationResult",
    "TuneResult",
    "check",
    "feasibility",
    "implementable",
    "load",
    "sweep",
    "tune",
    "__version__",
]

__version__: str = _native.version()


def load(path: "str | Any", plant: Any = None, jacobian: Any = None) -> Scenario:
    """Loads a scenario file (TOML, see docs/scenario.md) with every check of ``ftafc run``.

    ``plant`` (and ``jacobian``): the plant as a Python function, as in
    :meth:`Scenario.from_toml`.

    Raises :class:`ScenarioError` (with ``file``, ``key``, ``line``, ``column``) when the file
    cannot be read or a value is refused.
    """
    return _native.load(path, plant, jacobian)


def check(source: "str | Any", *, text: Optional[str] = None) -> List[CheckLine]:
    """The lines of ``ftafc check`` for a scenario file, or for its ``text`` (then ``source``
    only names it): unlike :func:`load`, a design that fails a rule is reported line by line
    (``verdict == "fail"``) instead of raising. A text that does not parse raises
    :class:`ScenarioError`.
    """
    if text is None:
        path = str(source)
        try:
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except OSError as e:
            raise ScenarioError(f"cannot read {path}: {e}", path) from None
        return _native.check_toml(text, path)
    return _native.check_toml(text, str(source))


def _sweep_chunk(
    scenario_text: str,
    scenario_file: str,
    sweep_text: str,
    indices: Sequence[int],
    timings: bool,
) -> List[Dict[str, Any]]:
    """One task of an executor: the rows of ``indices``, on one thread of the worker."""
    return _native.sweep_rows(scenario_text, scenario_file, sweep_text, list(indices), 1, timings)


def sweep(
    scenario: Scenario,
    grid: Optional[Mapping[str, Sequence[Any]]] = None,
    random: Optional[Mapping[str, Any]] = None,
    *,
    samples: Optional[int] = None,
    seed: Optional[int] = None,
    executor: Any = None,
    jobs: Optional[int] = None,
    chunksize: Optional[int] = None,
    timings: bool = False,
    as_frame: bool = False,
) -> "List[Dict[str, Any]] | Any":
    """Runs a sweep or Monte Carlo set over ``scenario``, as ``ftafc sweep`` does, and returns
    its ``runs.csv`` table: one dict per run, in index order (a pandas ``DataFrame`` with
    ``as_frame=True``).

    ``grid`` maps dotted keys to lists of values (their Cartesian product, the last key varying
    fastest); ``random`` maps dotted keys to distributions, ``{"uniform": [lo, hi]}``,
    ``{"normal": [mean, std]}`` or ``{"choice": [...]}``, drawn ``samples`` times from ChaCha8
    streams of ``seed`` (default 1) for every grid point. The keys are those of a sweep file
    (docs/sweep.md).

    ``executor=None`` runs on ``jobs`` threads in Rust (default: every core). Any
    :class:`concurrent.futures.Executor` (a ``ProcessPoolExecutor``, a Dask
    ``Client.get_executor()``, ...) runs the runs there instead, in tasks of ``chunksize`` runs.
    Every run is deterministic and built from its index alone, so the table is the same
    whichever executor runs it. ``wall_time_s``, the one column that is not, is left out unless
    ``timings=True``.

    Values the scenario's rules refuse are rows with ``status == "refused"``; a run that stops
    is a row with its ``stop_reason``. A key that is unknown, a value of the wrong type or an
    empty axis raises :class:`ScenarioError` before any run.
    """
    if scenario.plant_function[0] is not None:
        raise ValueError(
            f"{scenario.file}: a plant given as a Python function runs in simulate(), check(), "
            "implementable() and feasibility(); a sweep builds its runs from the scenario's text "
            "(in other processes too), so loop over with_values(...).simulate() instead")
    sweep_text, runs, header = _native.sweep_plan(scenario, grid, random, samples, seed)
    if executor is None:
        rows = _native.sweep_rows(
            scenario.text, scenario.file, sweep_text, list(range(runs)), jobs, timings
        )
    else:
        size = chunksize if chunksize is not None else max(1, math.ceil(runs / 256))
        if size < 1:
            raise ValueError("chunksize must be at least 1")
        futures = [
            executor.submit(
                _sweep_chunk,
                scenario.text,
                scenario.file,
                sweep_text,
                list(range(start, min(start + size, runs))),
                timings,
            )
            for start in range(0, runs, size)
        ]
        rows = [row for f in futures for row in f.result()]
    if as_frame:
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("sweep(as_frame=True) needs pandas: pip install pandas") from None
        columns = [c for c in header if timings or c != "wall_time_s"]
        keys = list(rows[0].keys()) if rows else columns
        return pd.DataFrame(rows, columns=keys)
    return rows


class TuneResult:
    """The result of :func:`tune`: ``document`` is ``tune.json`` of ``ftafc tune`` as a dict,
    ``rows`` its ``tune.csv`` (one dict per scenario run), ``tuned_toml`` the text of
    ``tuned.toml`` (``None`` when no candidate met ``[require]`` on every case)."""

    def __init__(self, document: Dict[str, Any], csv_text: str, tuned_toml: Optional[str]):
        self.document = document
        self.csv_text = csv_text
        self.tuned_toml = tuned_toml

    @property
    def best(self) -> Optional[Dict[str, Any]]:
        """The best candidate: its values, objective and runs on every case."""
        return self.document["best"]

    @property
    def all_held(self) -> bool:
        """The best design met ``[require]`` on every case and every holdout case."""
        return bool(self.document["verification"]["all_held"])

    @property
    def rows(self) -> List[Dict[str, str]]:
        import csv
        import io

        return list(csv.DictReader(io.StringIO(self.csv_text)))

    def scenario(self) -> Scenario:
        """The tuned design as a :class:`Scenario` (raises when there is none)."""
        if self.tuned_toml is None:
            raise SimulationError("no candidate met [require] on every case: nothing to load")
        return Scenario.from_toml(self.tuned_toml, "tuned.toml")

    def plot(self, ax: Any = None) -> Any:
        """The best feasible objective against the runs spent (matplotlib, imported here)."""
        try:
            import matplotlib.pyplot as plt
        except ImportError:
            raise ImportError("TuneResult.plot() needs matplotlib: pip install matplotlib") from None
        if ax is None:
            _, ax = plt.subplots()
        hist = self.document["history"]
        xs = [g["runs"] for g in hist if g["best_objective"] is not None]
        ys = [g["best_objective"] for g in hist if g["best_objective"] is not None]
        ax.step(xs, ys, where="post")
        ax.set_xlabel("scenario runs")
        ax.set_ylabel("best feasible objective")
        return ax

    def __repr__(self) -> str:
        b = self.best
        what = "no candidate" if b is None else f"best {b['values']} objective {b['objective']}"
        return f"<TuneResult {self.document['runs']} runs, {what}, all_held={self.all_held}>"


def _tune_candidate(
    tune_text: str, tune_file: str, base_text: str, base_file: str, values: Sequence[float]
) -> str:
    """One task of an executor: a candidate of a tune's search on every case (JSON)."""
    return _native.tune_candidate(tune_text, tune_file, base_text, base_file, list(values))


def tune(
    path: "str | os.PathLike[str]",
    *,
    jobs: Optional[int] = None,
    holdout: int = 8,
    frontier: Optional[str] = None,
    largest: bool = False,
    executor: Any = None,
) -> TuneResult:
    """Runs a tune file (docs/tune.md) as ``ftafc tune`` does, on ``jobs`` Rust threads
    (default: every core; the result does not depend on it), with the GIL released, and
    returns its outputs as a :class:`TuneResult`. ``frontier`` names a varied key whose best
    value (the smallest, or the largest with ``largest=True``) is bracketed.

    The candidates of one generation run in parallel; the search itself is sequential (each
    generation depends on the last). ``executor=None`` runs them on Rust threads. Any
    :class:`concurrent.futures.Executor` (a ``ProcessPoolExecutor``, a Dask
    ``Client.get_executor()``, ...) runs each candidate of a generation there as one task (all
    of a generation at once), as ``sweep`` does; every candidate's runs are deterministic, so
    the result is the same whichever executor runs them. The holdout cases and the searches of
    ``frontier`` run on ``jobs`` Rust threads.
    Raises :class:`ScenarioError` for a bad tune file or base scenario (located in the file).
    """
    path = os.fspath(path)
    text, base_text, base_file = _native.tune_files(path)
    runner = None
    if executor is not None:

        def runner(values: List[float]) -> str:
            return executor.submit(
                _tune_candidate, text, path, base_text, base_file, values
            ).result()

    doc, csv_text, tuned = _native.tune_run(
        text, path, base_text, base_file, jobs, holdout, frontier, largest, runner
    )
    return TuneResult(json.loads(doc), csv_text, tuned)


def _scenario(scenario: "Scenario | str | os.PathLike[str]") -> Scenario:
    """``scenario`` itself, or the scenario file it names loaded by :func:`load`."""
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, (str, os.PathLike)):
        return load(os.fspath(scenario))
    raise TypeError(
        f"expected a Scenario or the path of a scenario file, got {type(scenario).__name__}"
    )


def implementable(
    scenario: "Scenario | str | os.PathLike[str]",
    *,
    min: float = 1e-7,
    max: float = 0.1,
    max_saturation: float = 0.05,
    max_chattering: float = 3.0,
) -> Dict[str, Any]:
    """``ftafc implementable`` on ``scenario``: the largest sample period in ``[min, max]`` at
    which its sampled runs hold the funnel and the constraints, and the largest at which they
    also hold with actuation ``ok`` (the command clipped in at most ``max_saturation`` of the
    samples, ``u`` varying at most ``max_chattering`` times as much as in continuous time).
    Returns ``implementable.json`` as a dict (``largest_sample_time``,
    ``largest_sample_time_actuation_ok``, every run tried in ``runs``). ``scenario`` may also
    be the path of a scenario file."""
    return json.loads(
        _native.implementable(
            _scenario(scenario), min, max, max_saturation, max_chattering
        )
    )


def feasibility(
    scenario: "Scenario | str | os.PathLike[str]", *, mode: str = "set"
) -> Dict[str, Any]:
    """``ftafc feasibility`` on ``scenario``: the largest feasible gains ``K_1..K_{n-1}``
    (docs/method.md section 8) on the scenario's ``[feasibility]`` set (``mode="set"``) or by
    closed-loop runs (``mode="simulate"``). Returns ``feasibility.json`` as a dict
    (``infeasible`` in set mode, ``feasible`` in simulate mode, say whether gains were found).
    ``scenario`` may also be the path of a scenario file."""
    return json.loads(_native.feasibility(_scenario(scenario), mode))
