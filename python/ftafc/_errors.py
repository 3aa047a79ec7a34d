"""The exceptions of ftafc, with the places the command line reports."""

from typing import Optional


class ScenarioError(ValueError):
    """A scenario (or a sweep, or a value given to ``with_values``) that ftafc refuses.

    ``str(error)`` is the command line's message. ``file`` names the scenario, ``key`` is the
    dotted key concerned (``"controller.k[2]"``; empty for a syntax error outside any key),
    ``line`` and ``column`` are 1-based, or ``None`` where the value came from Python rather
    than from a line of the file.
    """

    def __init__(
        self,
        message: str,
        file: str = "",
        key: str = "",
        line: Optional[int] = None,
        column: Optional[int] = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.file = file
        self.key = key
        self.line = line
        self.column = column

    def __reduce__(self):
        return (type(self), (self.message, self.file, self.key, self.line, self.column))


class SimulationError(RuntimeError):
    """A run that could not be made: its settings are out of range, ``ftafc check`` fails
    (pass ``force=True``), or the controller is undefined at the point asked for.

    A run that starts and then stops (a funnel exit, a constraint breach, a non-finite value)
    is not an error: it returns a result whose ``status`` is ``"stopped"`` and whose
    ``stop_reason`` says why.
    """
