"""Fitted parameters: config key paths, their transforms, and which keys act in a plant.

A parameter is a numeric plant key of the config (``friction.viscous``,
``fluid.bulk_modulus.value``, ``lines.a.length``, ...). The fit works on a
scaled coordinate ``z``: ``z = ln(theta / theta_0)`` for a parameter that is
positive with a lower bound >= 0 (so a step in ``z`` is a relative change
whatever the magnitude, and the bound 0 is never crossed), otherwise
``z = (theta - theta_0) / scale``. A key that does not change the plant's
equations (its packed parameter vector, or what an active term reads) is
refused with one line naming it.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..config import BULK_KEY_MODELS, BULK_KEYS, FLUID_KEYS, LINE_SIDES, ConfigError, RunConfig, _Problem
from ..config import parse_quantity, plant_key_spec, show


def slot(key: str) -> tuple[str, str]:
    """(entry of ``RunConfig.components``, dataclass field) of a config key path."""
    parts = key.split(".")
    if parts[0] == "fluid":
        if parts[1] == "bulk_modulus":
            return "fluid", BULK_KEYS[parts[2]]
        return "fluid", FLUID_KEYS[parts[1]]
    if parts[0] == "lines":
        return f"line_{parts[1]}", parts[2]
    return parts[0], parts[1]


def value_of(cfg: RunConfig, key: str) -> float:
    """The config's value of ``key`` [SI]."""
    comp, name = slot(key)
    return float(getattr(cfg.components[comp], name))


def components_with(cfg: RunConfig, values: Mapping[str, float]) -> dict[str, Any]:
    """The config's components with ``values`` (key path -> SI) put in (component checks apply)."""
    c = dict(cfg.components)
    grouped: dict[str, dict[str, float]] = {}
    for key, v in values.items():
        comp, name = slot(key)
        grouped.setdefault(comp, {})[name] = float(v)
    for comp, kw in grouped.items():
        c[comp] = dataclasses.replace(c[comp], **kw)
    return c


def plant_with(cfg: RunConfig, values: Mapping[str, float]):
    """The :class:`~servo_design.plant.HydraulicServoPlant` of ``cfg`` with ``values`` substituted."""
    from ..plant import HydraulicServoPlant, Lines
    c = components_with(cfg, values)
    return HydraulicServoPlant(fluid=c["fluid"], supply=c["supply"], valve=c["valve"], cylinder=c["cylinder"],
                               lines=Lines(**{k: c[f"line_{k}"] for k in LINE_SIDES}), load=c["load"],
                               friction=c["friction"], options=c["options"], environment=c["environment"],
                               motor=c["motor"], power_unit=c["power_unit"])


def _why_inert(cfg: RunConfig, key: str) -> str:
    """The reason a key does not act, in the words of the config's own inert-key warnings."""
    c = cfg.components
    parts = key.split(".")
    if parts[:2] == ["fluid", "bulk_modulus"] and parts[2] in BULK_KEY_MODELS:
        models = BULK_KEY_MODELS[parts[2]]
        return (f"with fluid.bulk_modulus.model = {c['fluid'].bulk_modulus_model} (only {' and '.join(models)} "
                f"read{'s' if len(models) == 1 else ''} it)")
    if parts[0] in ("friction", "cylinder", "load") and c["motor"] is not None:
        return "with a motor (its parameters are the motor section's)"
    if parts[0] == "motor" and c["motor"] is None:
        return "with a cylinder (there is no motor section)"
    if parts[0] == "power_unit" and c["power_unit"].type == "ideal":
        return "with power_unit.type = ideal (a constant supply pressure)"
    if parts[0] == "lines" and c[f"line_{parts[1]}"].length == 0 and parts[2] != "length":
        return f"with lines.{parts[1]}.length = 0 (no line)"
    return "in this model: changing it leaves the plant's equations unchanged"


def check_acting(cfg: RunConfig, keys: list[str], option: str = "--fit") -> None:
    """Refuse keys that do not act in the chosen model (one line naming the key).

    A key acts if changing it changes the plant's packed parameters (what the
    compiled simulator reads) or, for ``load.force``, the constant force;
    three parameters are packed but read only by a term that is switched off:
    ``friction.stribeck_velocity`` without static friction,
    ``valve.hysteresis_smoothing`` without hysteresis and ``environment.position``
    without stiffness (unless that key is fitted too).
    """
    base = plant_with(cfg, {})
    c = cfg.components
    off = {"friction.stribeck_velocity": ("friction.static", c["friction"].static),
           "valve.hysteresis_smoothing": ("valve.hysteresis", c["valve"].hysteresis),
           "environment.position": ("environment.stiffness", c["environment"].stiffness)}
    for key in keys:
        if key in off and off[key][1] == 0 and off[key][0] not in keys:
            raise ConfigError(option, f"{option}: {key} does not act with {off[key][0]} = 0 (fit {off[key][0]} "
                                      "too, or give it a value)")
        if cfg.components[slot(key)[0]] is None:
            raise ConfigError(option, f"{option}: {key} does not act {_why_inert(cfg, key)}")
        v = value_of(cfg, key)
        spec = plant_key_spec(key)
        trial = v * 1.1 if v != 0 else (0.01 if spec.high is None or spec.high > 0.01 else spec.high / 2)
        if spec.high is not None and trial >= spec.high:
            trial = v * 0.9 if v != 0 else spec.high / 2
        try:
            other = plant_with(cfg, {key: trial})
        except ValueError:
            continue                        # a value the components refuse: it is read, so it acts
        if key == "load.force":
            acts = other.load.force != base.load.force
        else:
            acts = other.theta.shape != base.theta.shape or bool(np.any(other.theta != base.theta))
        if not acts:
            raise ConfigError(option, f"{option}: {key} does not act {_why_inert(cfg, key)}")


@dataclass(frozen=True)
class Parameter:
    """One fitted parameter: its key, start, bounds [SI] and the transform to the fit coordinate ``z``."""

    key: str
    unit: str
    initial: float
    low: float
    high: float
    log: bool
    scale: float

    def to_z(self, value: float) -> float:
        if self.log:
            return math.log(value / self.initial) if value > 0 else -math.inf
        return (value - self.initial) / self.scale

    def from_z(self, z: float) -> float:
        return self.initial * math.exp(z) if self.log else self.initial + z * self.scale

    @property
    def z_bounds(self) -> tuple[float, float]:
        return self.to_z(self.low), (self.to_z(self.high) if math.isfinite(self.high) else math.inf)

    def display(self, value: float) -> str:
        return show(value, plant_key_spec(self.key))


def _declared_bounds(spec) -> tuple[float, float]:
    lo = -math.inf if spec.low is None else float(spec.low)
    hi = math.inf if spec.high is None else float(spec.high)
    span = (hi - lo) if math.isfinite(hi - lo) else max(abs(lo), abs(hi), 1.0)
    if spec.low_open:                      # an open bound is kept just inside
        lo = lo + 1e-9 * span if lo != 0 else 0.0
    if spec.high_open:
        hi = hi - 1e-9 * span
    return lo, hi


def parameter(cfg: RunConfig, key: str, initial: float | None = None, low: float | None = None,
              high: float | None = None, where: str = "--fit") -> Parameter:
    """A :class:`Parameter` for ``key``: start (default the config's value) and bounds inside the declared range."""
    try:
        spec = plant_key_spec(key)
    except _Problem as e:
        raise ConfigError(where, f"{where}: {e.text}") from None
    d_lo, d_hi = _declared_bounds(spec)
    lo = d_lo if low is None else max(low, d_lo)
    hi = d_hi if high is None else min(high, d_hi)
    x0 = value_of(cfg, key) if initial is None else float(initial)
    if not lo < hi:
        raise ConfigError(where, f"{where}: {key}: bounds {show(lo, spec)} .. {show(hi, spec)} are empty, expected "
                                 f"min < max inside the declared range")
    if not lo <= x0 <= hi:
        raise ConfigError(where, f"{where}: {key}: the start {show(x0, spec)} is outside the bounds "
                                 f"{show(lo, spec)} .. {show(hi, spec)}")
    log = lo >= 0 and x0 > 0
    if log and lo == 0:
        lo = 0.0
    scale = abs(x0) if x0 != 0 else ((hi - lo) / 100 if math.isfinite(hi - lo) else 1.0)
    if not log and x0 in (lo, hi):          # least_squares needs a start strictly inside the bounds
        x0 = x0 + 1e-6 * (hi - lo) * (1 if x0 == lo else -1)
    return Parameter(key, spec.unit, float(x0), float(lo), float(hi), log, float(scale))


def parse_fit_option(text: str) -> tuple[str, float | None, float | None]:
    """``KEY`` or ``KEY=MIN..MAX`` (units allowed on either side, e.g. ``friction.viscous=500..5000 N*s/m``)."""
    if "=" not in text:
        return text.strip(), None, None
    key, _, rng = text.partition("=")
    key = key.strip()
    try:
        spec = plant_key_spec(key)
    except _Problem as e:
        raise ConfigError("--fit", f"--fit {key}: {e.text}") from None
    if ".." not in rng:
        raise ConfigError("--fit", f"--fit {text}: expected KEY=MIN..MAX, e.g. friction.viscous=500..5000 N*s/m")
    a, _, b = (s.strip() for s in rng.partition(".."))
    unit_a, unit_b = (s.split(None, 1)[1] if len(s.split(None, 1)) == 2 else "" for s in (a, b))
    if unit_b and not unit_a:
        a = f"{a} {unit_b}"                 # "500..5000 N*s/m": the unit written once applies to both
    if unit_a and not unit_b:
        b = f"{b} {unit_a}"
    out = []
    for side in (a, b):
        try:
            out.append(parse_quantity(side, spec.unit) if side else None)
        except _Problem as e:
            raise ConfigError("--fit", f"--fit {text}: {e.text}") from None
    if out[0] is not None and out[1] is not None and not out[0] < out[1]:
        raise ConfigError("--fit", f"--fit {text}: MIN {show(out[0], spec)} is not below MAX {show(out[1], spec)}")
    return key, out[0], out[1]
