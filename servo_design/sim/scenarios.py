"""Named simulation scenarios: reference trajectory and external force over time.

All values are SI floats. ``start`` is the initial piston position from the
retracted end [m]; ``None`` means mid-stroke (resolved by the simulator, which
knows the stroke). Each scenario provides ``reference(t, stroke) -> (r, r_dot)``
and ``force(t) -> F_ext`` (added to the plant's constant ``Load.force``;
positive opposes extension), vectorised over ``t``.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from ..results import PointEntry


def _check_positive(where: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{where} = {value!r}: expected a finite number > 0")


def _check_finite(where: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value)):
        raise ValueError(f"{where} = {value!r}: expected a finite number")


def _check_series(where: str, times, values, what: str) -> None:
    """1-D finite ``times`` (strictly increasing) and ``values`` of the same length >= 2."""
    tt, vv = np.asarray(times, float), np.asarray(values, float)
    if tt.ndim != 1 or tt.shape != vv.shape or tt.size < 2:
        raise ValueError(f"{where}: times ({tt.size}) and {what} ({vv.size}) must be 1-D of the same length >= 2")
    if not (np.all(np.isfinite(tt)) and np.all(np.isfinite(vv)) and np.all(np.diff(tt) > 0)):
        raise ValueError(f"{where}.times: expected finite, strictly increasing times [s] and finite {what}")


def _piecewise(times, values, t):
    """(value, slope) of the piecewise-linear signal through (times, values) at ``t``; held outside."""
    tt, vv = np.asarray(times, float), np.asarray(values, float)
    r = np.interp(t, tt, vv)
    slope = np.diff(vv) / np.diff(tt)
    seg = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, slope.size - 1)
    inside = (t >= tt[0]) & (t < tt[-1])
    return r, np.where(inside, slope[seg], 0.0)


@dataclass(frozen=True)
class Scenario:
    """Base scenario: hold the start position for ``duration``.

    Parameters
    ----------
    duration : float
        Simulated time [s].
    start : float or None
        Initial piston position [m]; None: mid-stroke.
    load_force : float
        Constant external force over the whole run [N] (positive opposes extension).
    signal : str
        The controlled signal the reference is in: ``x_p`` (position loops), ``v_p``
        (velocity), ``F_L`` (force) or ``p_L`` (pressure).
    base : float or None
        Reference before any step, in the unit of ``signal``; None: the start
        position (position loops).
    """

    duration: float = 0.5
    start: float | None = None
    load_force: float = 0.0
    signal: str = "x_p"
    base: float | None = None
    name = "hold"

    def __post_init__(self):
        _check_positive(f"{type(self).__name__}.duration", self.duration)
        if self.start is not None:
            _check_finite(f"{type(self).__name__}.start", self.start)
        _check_finite(f"{type(self).__name__}.load_force", self.load_force)

    def start_position(self, stroke: float) -> float:
        """Initial position [m] for a cylinder of ``stroke`` [m]."""
        return 0.5 * stroke if self.start is None else float(self.start)

    def reference_base(self, stroke: float) -> float:
        """Reference before any change: :attr:`base`, or the start position."""
        return self.start_position(stroke) if self.base is None else float(self.base)

    def reference(self, t, stroke: float):
        """(r, r_dot) [signal unit, per s] at times ``t`` [s]."""
        t = np.asarray(t, float)
        return np.full_like(t, self.reference_base(stroke)), np.zeros_like(t)

    def force(self, t):
        """External force [N] at times ``t`` [s] (in addition to ``Load.force``)."""
        return np.full_like(np.asarray(t, float), self.load_force)

    def step_info(self, stroke: float):
        """(t_step, r_before, r_after) for step-like scenarios, else None."""
        return None

    def to_dict(self) -> dict:
        """Type name and field values (SI floats)."""
        return {"type": self.name, **{f.name: getattr(self, f.name) for f in fields(self)}}


@dataclass(frozen=True)
class StepScenario(Scenario):
    """Position step of ``size`` [m] at ``t_step`` [s], extending or retracting."""

    size: float = 0.01
    direction: str = "extend"
    t_step: float = 0.0
    name = "step"

    def __post_init__(self):
        super().__post_init__()
        _check_positive("StepScenario.size", self.size)
        if self.direction not in ("extend", "retract"):
            raise ValueError(f"StepScenario.direction = {self.direction!r}: expected 'extend' or 'retract'")
        if not (0.0 <= self.t_step < self.duration):
            raise ValueError(f"StepScenario.t_step = {self.t_step!r}: expected 0 <= t_step < duration")

    @property
    def signed_size(self) -> float:
        return self.size if self.direction == "extend" else -self.size

    def target(self, stroke: float) -> float:
        return self.reference_base(stroke) + self.signed_size

    def reference(self, t, stroke: float):
        t = np.asarray(t, float)
        r0 = self.reference_base(stroke)
        return np.where(t >= self.t_step, self.target(stroke), r0), np.zeros_like(t)

    def step_info(self, stroke: float):
        return self.t_step, self.reference_base(stroke), self.target(stroke)


@dataclass(frozen=True)
class EndStopScenario(StepScenario):
    """A step commanding ``overtravel`` [m] beyond the stroke end (``direction``); ``size`` is unused."""

    overtravel: float = 0.02
    name = "end_stop"

    def __post_init__(self):
        super().__post_init__()
        _check_positive("EndStopScenario.overtravel", self.overtravel)

    def target(self, stroke: float) -> float:
        return stroke + self.overtravel if self.direction == "extend" else -self.overtravel


@dataclass(frozen=True)
class RampScenario(Scenario):
    """Ramp at ``rate`` [m/s] from ``t_start`` for ``ramp_time`` [s], then hold."""

    rate: float = 0.05
    t_start: float = 0.0
    ramp_time: float | None = None
    name = "ramp"

    def __post_init__(self):
        super().__post_init__()
        _check_finite("RampScenario.rate", self.rate)
        if self.ramp_time is not None:
            _check_positive("RampScenario.ramp_time", self.ramp_time)

    def reference(self, t, stroke: float):
        t = np.asarray(t, float)
        t_end = np.inf if self.ramp_time is None else self.t_start + self.ramp_time
        tau = np.clip(t, self.t_start, t_end) - self.t_start
        moving = (t >= self.t_start) & (t < t_end)
        return self.start_position(stroke) + self.rate * tau, np.where(moving, self.rate, 0.0)


@dataclass(frozen=True)
class SineScenario(Scenario):
    """Sine ``start + amplitude sin(2 pi frequency t)`` [m]."""

    amplitude: float = 0.005
    frequency: float = 1.0
    name = "sine"

    def __post_init__(self):
        super().__post_init__()
        _check_positive("SineScenario.amplitude", self.amplitude)
        _check_positive("SineScenario.frequency", self.frequency)

    def reference(self, t, stroke: float):
        t = np.asarray(t, float)
        w = 2.0 * np.pi * self.frequency
        return (self.start_position(stroke) + self.amplitude * np.sin(w * t),
                self.amplitude * w * np.cos(w * t))


@dataclass(frozen=True)
class TrajectoryScenario(Scenario):
    """Piecewise-linear position trajectory through (times [s], positions [m]).

    The start position is the first trajectory point unless ``start`` is given.
    """

    times: tuple = (0.0, 1.0)
    positions: tuple = (0.25, 0.25)
    name = "trajectory"

    def __post_init__(self):
        super().__post_init__()
        _check_series("TrajectoryScenario", self.times, self.positions, "positions")

    @classmethod
    def from_csv(cls, path, time_column: str = "time", position_column: str = "position",
                 **kw) -> "TrajectoryScenario":
        """Read a CSV with a header naming ``time_column`` [s] and ``position_column`` [m]."""
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        if not rows or time_column not in rows[0] or position_column not in rows[0]:
            raise ValueError(f"{path}: expected CSV columns {time_column!r} and {position_column!r}")
        times = tuple(float(r[time_column]) for r in rows)
        pos = tuple(float(r[position_column]) for r in rows)
        kw.setdefault("duration", times[-1])
        return cls(times=times, positions=pos, **kw)

    def start_position(self, stroke: float) -> float:
        return float(self.positions[0]) if self.start is None else float(self.start)

    def reference(self, t, stroke: float):
        r, rdot = _piecewise(self.times, self.positions, np.asarray(t, float))
        r = r + (self.start_position(stroke) - float(self.positions[0])) if self.start is not None else r
        return r, rdot


@dataclass(frozen=True)
class LoadStepScenario(Scenario):
    """Hold the start position; a force step of ``force_step`` [N] at ``t_step`` [s]."""

    force_step: float = 5000.0
    t_step: float = 0.05
    name = "load_step"

    def __post_init__(self):
        super().__post_init__()
        _check_finite("LoadStepScenario.force_step", self.force_step)
        if not (0.0 <= self.t_step < self.duration):
            raise ValueError(f"LoadStepScenario.t_step = {self.t_step!r}: expected 0 <= t_step < duration")

    def force(self, t):
        t = np.asarray(t, float)
        return self.load_force + np.where(t >= self.t_step, self.force_step, 0.0)


@dataclass(frozen=True)
class ChirpScenario(Scenario):
    """Linear-frequency sweep ``start + amplitude sin(phi(t))`` [m] from ``f0`` to ``f1`` over ``duration``.

    ``phi(t) = 2 pi (f0 t + (f1 - f0) t^2 / (2 duration))``: the instantaneous
    frequency ``f0 + (f1 - f0) t / duration`` [Hz] rises (or falls) linearly.
    """

    amplitude: float = 0.005
    f0: float = 0.5
    f1: float = 10.0
    name = "chirp"

    def __post_init__(self):
        super().__post_init__()
        for key in ("amplitude", "f0", "f1"):
            _check_positive(f"ChirpScenario.{key}", getattr(self, key))

    def frequency(self, t):
        """Instantaneous frequency [Hz] at times ``t`` [s]."""
        return self.f0 + (self.f1 - self.f0) * np.asarray(t, float) / self.duration

    def reference(self, t, stroke: float):
        t = np.asarray(t, float)
        k = (self.f1 - self.f0) / self.duration
        phi = 2.0 * np.pi * (self.f0 * t + 0.5 * k * t * t)
        return (self.reference_base(stroke) + self.amplitude * np.sin(phi),
                self.amplitude * 2.0 * np.pi * (self.f0 + k * t) * np.cos(phi))


@dataclass(frozen=True)
class SampledScenario(Scenario):
    """A measured or prescribed signal: piecewise linear through (times [s], values), force likewise.

    The reference ``r`` is ``values`` in the SI unit of ``signal`` (``x_p``, ``v_p``,
    ``F_L``, ``p_L``), or the valve command [-] itself for an open-loop run
    (``signal="u_v"``, with :func:`servo_design.controller.open_loop`). Before the
    first time the first value holds, after the last the last. ``forces`` (same
    length as ``times``), when given, is the external force in addition to
    ``Load.force`` [N]; ``load_force`` is then unused. The start position is the
    first value for a position reference, else ``start`` (None: mid-stroke).
    """

    times: tuple = (0.0, 1.0)
    values: tuple = (0.0, 0.0)
    forces: tuple | None = None
    name = "sampled"

    def __post_init__(self):
        super().__post_init__()
        _check_series("SampledScenario", self.times, self.values, "values")
        if self.forces is not None:
            ff = np.asarray(self.forces, float)
            if ff.shape != np.shape(self.times) or not np.all(np.isfinite(ff)):
                raise ValueError(f"SampledScenario.forces: expected {len(self.times)} finite forces [N]")

    def start_position(self, stroke: float) -> float:
        if self.start is None and self.signal == "x_p":
            return float(self.values[0])
        return super().start_position(stroke)

    def reference(self, t, stroke: float):
        return _piecewise(self.times, self.values, np.asarray(t, float))

    def force(self, t):
        if self.forces is None:
            return super().force(t)
        return np.interp(np.asarray(t, float), np.asarray(self.times, float), np.asarray(self.forces, float))


SCENARIOS = {c.name: c for c in (Scenario, StepScenario, EndStopScenario, RampScenario, SineScenario,
                                 TrajectoryScenario, LoadStepScenario, ChirpScenario,
                                 SampledScenario)}


def make_scenario(type: str, **si_kwargs) -> Scenario:
    """Build a named scenario from SI keyword arguments (the config layer's entry point).

    ``type`` is one of ``hold, step, end_stop, ramp, sine, trajectory, load_step, chirp, sampled``;
    ``trajectory`` also accepts ``csv=<path>`` (columns ``time``, ``position``).
    """
    if type not in SCENARIOS:
        raise ValueError(f"scenario type = {type!r}: expected one of {', '.join(SCENARIOS)}")
    cls = SCENARIOS[type]
    if type == "trajectory" and "csv" in si_kwargs:
        path = si_kwargs.pop("csv")
        return cls.from_csv(path, **si_kwargs)
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(si_kwargs) - known)
    if unknown:
        raise ValueError(f"scenario {type!r}: unknown parameter(s) {', '.join(unknown)}: expected some of "
                         f"{', '.join(sorted(known))}")
    return cls(**si_kwargs)


# =============================================================================
# Config scenarios at a grid point
# =============================================================================
def scenario_kwargs(sc: dict, p: PointEntry, plant, horizon: float = 0.3) -> dict:
    """Config scenario (SI) -> make_scenario keywords, started at the point's position and load."""
    typ = sc["type"]
    kw: dict[str, Any] = {"start": float(sc.get("position", p.x_p)),
                          "load_force": float(p.F_ext - plant.load.force)}
    if "duration" in sc:
        kw["duration"] = float(sc["duration"])
    t0 = sc.get("time")
    if typ == "step":
        size = float(sc["size"])
        kw.update(size=abs(size), direction="extend" if size >= 0 else "retract")
        if t0 is not None:
            kw["t_step"] = float(t0)
        # a large step is slewed by the valve: give it the travel time at full opening twice over
        from ..physics.valve import no_load_velocity
        a_a, _ = plant.areas
        v_max = float(no_load_velocity(plant.valve.rated_flow, plant.valve.rated_pressure_drop, a_a,
                                       plant.area_ratio, plant.supply.pressure, plant.supply.tank_pressure,
                                       size >= 0))
        slew = 2.0 * abs(size) / v_max if v_max > 0 else 0.0
        kw.setdefault("duration", kw.get("t_step", 0.0) + max(horizon, slew))
    elif typ in REFERENCE_STEPS:
        size = float(sc["size"])
        sig = REFERENCE_STEPS[typ]
        kw.update(size=abs(size), direction="extend" if size >= 0 else "retract", signal=sig,
                  base=signal_at_rest(plant, p, sig))
        if t0 is not None:
            kw["t_step"] = float(t0)
        kw.setdefault("duration", kw.get("t_step", 0.0) + horizon)
        typ = "step"
    elif typ == "load_step":
        kw["force_step"] = float(sc["force"])
        kw["t_step"] = float(t0) if t0 is not None else 0.1 * horizon
        kw.setdefault("duration", kw["t_step"] + horizon)
    elif typ == "ramp":
        v = float(sc["velocity"])
        kw.update(rate=v, ramp_time=abs(float(sc["distance"]) / v) if v else None)
        if t0 is not None:
            kw["t_start"] = float(t0)
    elif typ == "sine":
        kw.update(amplitude=float(sc["amplitude"]), frequency=float(sc["frequency"]))
    else:
        kw.update({k: v for k, v in sc.items() if k not in ("type", "position", "time")})
    return kw


def sensor_from_config(sensor: dict | None):
    """(Sensor, seed) for the simulator from the config's ``verification.sensor`` (SI)."""
    from .closed_loop import Sensor
    s = dict(sensor or {})
    pn = float(s.get("pressure_noise", 0.0) or 0.0)
    noise = {"x_p": float(s.get("position_noise", 0.0) or 0.0), "v_p": float(s.get("velocity_noise", 0.0) or 0.0),
             "p_A": pn, "p_B": pn, "p_L": pn}
    quant = {"x_p": float(s.get("position_resolution", 0.0) or 0.0)}
    sensor_obj = Sensor(noise_std={k: v for k, v in noise.items() if v > 0},
                        quantization={k: v for k, v in quant.items() if v > 0})
    return sensor_obj, int(s.get("seed", 0) or 0)


def signal_at_rest(plant, p: PointEntry, signal: str) -> float:
    """Value of a controlled signal at the point's rest state (the reference before a step)."""
    if signal == "v_p":
        return 0.0
    if signal == "p_L":
        return float(p.p_L)
    from ..plant import environment_force
    return float(environment_force(p.x_p, 0.0, plant.theta))


#: Step scenarios of the non-position loops -> the signal their reference is in.
REFERENCE_STEPS = {"velocity_step": "v_p", "speed_step": "v_p", "force_step": "F_L", "pressure_step": "p_L"}


def scenario_for(scenario: dict, p: PointEntry, plant, horizon: float = 0.3, signal: str = "x_p"):
    """The simulator's Scenario of a config scenario at point ``p`` of a loop on ``signal``.

    Loop-signal steps become steps of that signal; a load step or hold of a velocity, force or
    pressure loop holds the loop's own reference at its rest value.
    """
    from .closed_loop import make_scenario
    kw = scenario_kwargs(scenario, p, plant, horizon=horizon)
    if scenario["type"] in ("load_step", "hold") and signal != "x_p":
        kw.update(signal=signal, base=signal_at_rest(plant, p, signal))
    return make_scenario("step" if scenario["type"] in REFERENCE_STEPS else scenario["type"], **kw)


def jsonable(v):
    if isinstance(v, np.generic):
        return v.item()
    return v


#: Display unit and factor SI -> display of a loop signal: (cylinder, motor).
SIGNAL_DISPLAY = {"x_p": (("mm", 1e3), ("deg", 180.0 / np.pi)), "v_p": (("mm/s", 1e3), ("rpm", 30.0 / np.pi)),
                  "F_L": (("kN", 1e-3), ("N m", 1.0)), "p_L": (("bar", 1e-5), ("bar", 1e-5)),
                  "u_v": (("-", 1.0),) * 2}

#: Per scenario type (and motor flag): the label's words, the dict key, the factor SI -> display
#: and the number format with its unit.
_LABELS = {("step", True): ("step", "size", 180 / np.pi, "{:+.1f} deg"),
           ("step", False): ("step", "size", 1e3, "{:+.1f} mm"),
           ("load_step", True): ("load-torque step", "force", 1.0, "{:+.3g} N m"),
           ("load_step", False): ("load step", "force", 1e-3, "{:+.1f} kN"),
           ("velocity_step", False): ("velocity step", "size", 1e3, "{:+.0f} mm/s"),
           ("speed_step", False): ("speed step", "size", 60 / (2 * np.pi), "{:+.0f} rpm"),
           ("force_step", False): ("force step", "size", 1e-3, "{:+.2f} kN"),
           ("pressure_step", False): ("pressure step", "size", 1e-5, "{:+.1f} bar"),
           ("ramp", False): ("ramp", "velocity", 1e3, "{:+.0f} mm/s")}


def scenario_label(s: dict, motor: bool = False) -> str:
    """Short human label of a scenario dict (SI floats); ``motor``: angles and torques."""
    typ = s.get("type", "?")
    row = _LABELS.get((typ, motor)) or _LABELS.get((typ, False))
    if row is not None:
        words, key, factor, fmt = row
        return f"{words} {fmt.format(float(s.get(key, 0.0)) * factor)}"
    if typ == "sine":
        return f"sine {float(s.get('amplitude', 0.0)) * 1e3:.1f} mm, {float(s.get('frequency', 0.0)):g} Hz"
    if typ == "chirp":
        return (f"chirp {float(s.get('amplitude', 0.0)) * 1e3:.1f} mm, {float(s.get('f0', 0.0)):g} ... "
                f"{float(s.get('f1', 0.0)):g} Hz")
    return str(typ).replace("_", " ")
