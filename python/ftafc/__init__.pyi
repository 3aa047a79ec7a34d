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
