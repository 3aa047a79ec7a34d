from typing import Any, Dict, List, Mapping, Optional, Sequence, Union
from os import PathLike

from ._errors import ScenarioError as ScenarioError, SimulationError as SimulationError
from ._native import CheckLine as CheckLine, Scenario as Scenario, SimulationResult as SimulationResult

__version__: str

def load(path: Union[str, "PathLike[str]"]) -> Scenario:
    """Loads a scenario file (TOML, docs/scenario.md) with every check of ``ftafc run``."""

def check(source: Union[str, "PathLike[str]"], *, text: Optional[str] = None) -> List[CheckLine]:
    """The lines of ``ftafc check`` for a scenario file, or for its ``text``."""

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
) -> Union[List[Dict[str, Any]], Any]:
    """Runs a sweep or Monte Carlo set over ``scenario`` and returns its ``runs.csv`` table."""

class TuneResult:
    """The result of :func:`tune`: ``tune.json`` (``document``), ``tune.csv`` (``csv_text``,
    ``rows``) and ``tuned.toml`` (``tuned_toml``, ``None`` without a feasible design)."""

    document: Dict[str, Any]
    csv_text: str
    tuned_toml: Optional[str]
    @property
    def best(self) -> Optional[Dict[str, Any]]: ...
    @property
    def all_held(self) -> bool: ...
    @property
    def rows(self) -> List[Dict[str, str]]: ...
    def scenario(self) -> Scenario: ...
    def plot(self, ax: Any = None) -> Any: ...

def tune(
    path: Union[str, "PathLike[str]"],
    *,
    jobs: Optional[int] = None,
    holdout: int = 8,
    frontier: Optional[str] = None,
    largest: bool = False,
    executor: Any = None,
) -> TuneResult:
    """Runs a tune file (docs/tune.md) as ``ftafc tune`` does (its candidates on ``executor``
    when one is given)."""

def implementable(
    scenario: Union[Scenario, str, "PathLike[str]"],
    *,
    min: float = 1e-7,
    max: float = 0.1,
    max_saturation: float = 0.05,
    max_chattering: float = 3.0,
) -> Dict[str, Any]:
    """``ftafc implementable`` on ``scenario``: ``implementable.json`` as a dict."""

def feasibility(
    scenario: Union[Scenario, str, "PathLike[str]"], *, mode: str = "set"
) -> Dict[str, Any]:
    """``ftafc feasibility`` on ``scenario``: ``feasibility.json`` as a dict."""
