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

import math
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
    "check",
    "load",
    "sweep",
    "__version__",
]

__version__: str = _native.version()


def load(path: "str | Any") -> Scenario:
    """Loads a scenario file (TOML, see docs/scenario.md) with every check of ``ftafc run``.

    Raises :class:`ScenarioError` (with ``file``, ``key``, ``line``, ``column``) when the file
    cannot be read or a value is refused.
    """
    return _native.load(path)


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
