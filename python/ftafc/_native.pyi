"""Type stubs of ``ftafc._native``, the Rust extension module (see ``ftafc/__init__.py``)."""

from os import PathLike
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union, Callable

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

class Scenario:
    """A scenario file (TOML, docs/scenario.md), loaded and checked as ``ftafc run`` loads it:
    plant, reference, design constants of docs/method.md §7, initial state and simulation settings."""

    @staticmethod
    def from_toml(
        text: str,
        file: str = "<string>",
        plant: Optional[Callable[[float, FloatArray, float], Any]] = None,
        jacobian: Optional[Callable[[float, FloatArray, float], Tuple[Any, Any]]] = None,
    ) -> "Scenario":
        """Loads a scenario from its TOML text; ``file`` names it in error messages.
        Raises ``ScenarioError`` with the line and column of a bad value. With ``plant``
        (``plant(t, x, u) -> x'``, the disturbance included) the plant is that function and
        ``[plant]`` holds ``initial_state`` but no ``builtin`` or ``f``; ``jacobian(t, x, u) ->
        (df/dx, df/du)`` gives its first derivatives (else central differences)."""
    @property
    def plant_function(self) -> Tuple[Optional[Callable[..., Any]], Optional[Callable[..., Any]]]:
        """The plant and Jacobian functions given to ``from_toml`` (``(None, None)`` else)."""
    @property
    def state_names(self) -> List[str]:
        """``[plant] state_names`` (default ``x1..xn``)."""
    @property
    def input_name(self) -> str:
        """``[plant] input_name`` (default ``u``)."""
    def columns_of(self, signal: str) -> List[str]:
        """The table columns of one signal (``"x"``: ``x1..xn``, ``"alpha"``: ``alpha1..``)."""
    @property
    def sample_time(self) -> Optional[float]:
        """``implementation.sample_time``, or ``None`` in continuous time."""
    @property
    def initial_state(self) -> Tuple[List[float], List[float], float]:
        """``x(0)``, ``thetahat(0)`` and ``zeta(0)``."""
    @property
    def nussbaum(self) -> bool:
        """Whether the control direction is unknown (the Nussbaum law, state ``zeta``)."""
    @property
    def name(self) -> str:
        """The scenario's ``name``."""
    @property
    def order(self) -> int:
        """The plant order ``n``."""
    @property
    def text(self) -> str:
        """The TOML text the scenario was loaded from."""
    @property
    def file(self) -> str:
        """The file name used in messages."""
    def with_values(self, values: Mapping[str, Union[float, int, str]]) -> "Scenario":
        """A copy with the values written in at their dotted keys (``"performance.mu_t0"``,
        ``"controller.k[1]"``, 1-based indices, the keys of a sweep file), loaded with every
        check. An unknown key or a refused value raises ``ScenarioError`` naming the key."""
    def check(self) -> List["CheckLine"]:
        """The lines of ``ftafc check``: the docs/method.md §7 rules, Assumption 1 and the conditioning
        of the design (can ``u`` be resolved in double precision)."""
    def simulate(self, force: bool = False) -> "SimulationResult":
        """Simulates the closed loop with the scenario's ``[simulation]`` settings, releasing
        the GIL while it runs (Ctrl-C stops it). Raises ``SimulationError`` when ``ftafc check``
        fails (unless ``force``) or a setting is out of range; a run that stops early returns
        a result with ``status == "stopped"``."""
    def evaluate(
        self,
        t: float,
        x: Sequence[float],
        theta: Optional[Sequence[float]] = None,
        zeta: Optional[float] = None,
    ) -> Dict[str, Any]:
        """The controller at one point, as ``ftafc eval`` prints it: ``u``, ``alpha``, ``z``,
        ``e``, ``mu``, ``mu_derivatives``, ``yd_derivatives``, ``theta_dot``, ``zeta_dot``.
        ``theta`` and ``zeta`` default to ``controller.theta0`` and ``zeta0`` (``zeta`` only for
        ``direction = "unknown"``; for a known direction it is a ``ValueError``). Raises
        ``ValueError`` for a wrong length and ``SimulationError`` where the controller is not
        defined (outside the funnel or the constraints)."""

class CheckLine:
    """One line of ``ftafc check``."""

    name: str
    """The rule's short name."""
    verdict: str
    """``"pass"``, ``"warn"`` or ``"fail"``."""
    message: str
    """What was checked, with the numbers."""
    key: str
    """The dotted key concerned (may be empty)."""
    line: Optional[int]
    """1-based line in the scenario text, where the line has a place."""
    column: Optional[int]
    """1-based column, where the line has a place."""

class SimulationResult:
    """A run: the columns of ``trajectory.csv`` as NumPy arrays (one row per output time) and
    ``summary.json`` as a dict."""

    columns: List[str]
    """The column names of ``trajectory.csv``, in order."""
    data: FloatArray
    """Every column: shape ``(len(t), len(columns))``."""
    t: FloatArray
    """Output times (s)."""
    x: FloatArray
    """Plant state ``x1..xn``, shape ``(len(t), n)``."""
    u: FloatArray
    """Control input ``u``."""
    z: FloatArray
    """Errors ``z1..zn``, shape ``(len(t), n)``."""
    alpha: FloatArray
    """Virtual controls ``alpha1..alpha{n-1}``, shape ``(len(t), n - 1)``."""
    theta: FloatArray
    """Adaptive parameters ``thetahat1..thetahatn``, shape ``(len(t), n)``."""
    mu: FloatArray
    """Performance function ``mu(t)``."""
    yd: FloatArray
    """Reference ``y_d(t)``."""
    e: FloatArray
    """``e = z1 / mu``."""
    zeta: Optional[FloatArray]
    """Nussbaum variable ``zeta`` (unknown control direction), else ``None``."""
    summary: Dict[str, Any]
    """``summary.json`` of ``ftafc run`` as a dict."""
    status: str
    """``"completed"`` or ``"stopped"``."""
    stop_reason: Optional[Dict[str, Any]]
    """Why the run stopped: ``kind``, ``t``, ``index``, ``message``; ``None`` if it completed."""
    @property
    def completed(self) -> bool:
        """Whether the run reached ``t_end``."""
    def __getitem__(self, column: str) -> FloatArray:
        """One column by name (``result["z1"]``)."""
    def __len__(self) -> int:
        """The number of output rows."""
    def to_pandas(self) -> Any:
        """The table as a pandas ``DataFrame`` with the ``trajectory.csv`` columns."""
    @property
    def scenario(self) -> Scenario:
        """The scenario that was run."""
    def to_control(self) -> Any:
        """The run as python-control's ``TimeResponseData`` (``ftafc.control.to_control``)."""

def load(
    path: Union[str, "PathLike[str]"],
    plant: Optional[Callable[..., Any]] = None,
    jacobian: Optional[Callable[..., Any]] = None,
) -> Scenario:
    """Loads a scenario file (``plant``, ``jacobian`` as in ``Scenario.from_toml``)."""

def check_toml(text: str, file: str = "<string>") -> List[CheckLine]:
    """The check lines of a scenario text (a failing design is reported, not raised)."""

def sweep_plan(
    scenario: Scenario,
    grid: Optional[Mapping[str, Any]] = None,
    random: Optional[Mapping[str, Any]] = None,
    samples: Optional[int] = None,
    seed: Optional[int] = None,
) -> Tuple[str, int, List[str]]:
    """The sweep file text, its number of runs and the ``runs.csv`` header."""

def sweep_rows(
    scenario_text: str,
    scenario_file: str,
    sweep_text: str,
    indices: List[int],
    jobs: Optional[int] = None,
    timings: bool = False,
) -> List[Dict[str, Any]]:
    """The ``runs.csv`` rows of the given runs, as dicts."""

def tune_files(path: Union[str, "PathLike[str]"]) -> Tuple[str, str, str]:
    """A tune file's text, its base scenario's text and the base's path."""

def tune_run(
    tune_text: str,
    tune_file: str,
    base_text: str,
    base_file: str,
    jobs: Optional[int] = None,
    holdout: int = 8,
    frontier: Optional[str] = None,
    largest: bool = False,
    runner: Optional[Callable[[List[float]], str]] = None,
) -> Tuple[str, str, Optional[str]]:
    """Runs a tune: ``tune.json`` (JSON text), ``tune.csv`` and ``tuned.toml``; ``runner``
    runs the search's candidates (given their values, returns ``tune_candidate``'s JSON)."""

def tune_candidate(
    tune_text: str,
    tune_file: str,
    base_text: str,
    base_file: str,
    values: List[float],
) -> str:
    """One candidate of a tune's search on every case, as JSON."""

def implementable(
    scenario: Scenario,
    min: float = 1e-7,
    max: float = 0.1,
    max_saturation: float = 0.05,
    max_chattering: float = 3.0,
) -> str:
    """``implementable.json`` as JSON text."""

def feasibility(scenario: Scenario, mode: str = "set") -> str:
    """``feasibility.json`` as JSON text."""

def version() -> str:
    """The ftafc library's version."""
