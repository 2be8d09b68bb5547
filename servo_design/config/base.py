"""Limits of what a config may hold, and the error types of the config layer."""
from __future__ import annotations

import re


#: Largest config file accepted [bytes].
MAX_BYTES = 1_000_000
#: Deepest nesting of mappings/lists accepted.
MAX_DEPTH = 12
#: Most YAML nodes accepted after alias expansion (guards against alias bombs).
MAX_NODES = 50_000
#: Longest string value accepted [characters].
MAX_STRING = 2000
#: Most points on one grid axis, and in the whole grid.
MAX_AXIS_POINTS = 200
MAX_GRID_POINTS = 2000
#: Most controller samples in one verification scenario (the simulator's default step limit, max_steps).
MAX_SIM_SAMPLES = 2_000_000
#: Longest step-response horizon of the figures and the nonlinear step runs [s] (a scenario without
#: ``duration`` runs up to this long after its ``time``; a large step longer, to slew at full opening).
MAX_STEP_HORIZON_S = 5.0
#: Simulated time of a ramp, sine, hold or end_stop scenario without ``duration`` [s]
#: (the default of :class:`servo_design.sim.scenarios.Scenario`).
DEFAULT_SCENARIO_S = 0.5


class ConfigError(ValueError):
    """A config problem: one line ``"<key path>: <value> <what was expected>"``.

    Attributes
    ----------
    path : str
        Dotted key path of the offending value (``"cylinder.rod"``,
        ``"verification.scenarios[1].size"``); ``""`` for file-level problems.
    """

    def __init__(self, path: str, message: str):
        super().__init__(message)
        self.path = path


class _Problem(ValueError):
    """Raised inside validators: ``text`` without the path; ``sub`` extends the path."""

    def __init__(self, text: str, sub: tuple = ()):
        super().__init__(text)
        self.text = text
        self.sub = tuple(sub)


def _join(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            part = str(part)
            if not re.fullmatch(r"[A-Za-z0-9_. -]{1,60}", part):  # odd keys: quoted, one line, short
                part = repr(part[:40])
            out += ("." if out else "") + part
    return out
