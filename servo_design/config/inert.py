"""Warnings for keys a user set that the chosen models do not read.

One warning per key, naming it; defaults never count.
"""
from __future__ import annotations

from typing import Any, TYPE_CHECKING

from pydantic import BaseModel

from .declarations import BULK_KEY_MODELS, LINE_SIDES
from .derived import derived_figures
from .quantities import show
from .resolve import _given
from .schema import param_spec

if TYPE_CHECKING:
    from .run_config import RunConfig


def _shown(path: str, value: Any) -> str:
    spec = param_spec(path)
    if spec is not None and isinstance(value, float) and spec.choices is None:
        return show(value, spec)
    return str(value).lower() if isinstance(value, bool) else str(value)


def _inert(path: str, value: Any, why: str) -> str:
    return f"{path}: {_shown(path, value)} has no effect {why}"


def _inert_keys(m, cfg: RunConfig) -> list[str]:
    """Warnings for keys the user set that the chosen models do not read (one per key, naming it).

    Only keys given in the file count, never defaults. The rules follow what
    the plant packs (plant.HydraulicServoPlant._pack, _pack_extension) and
    what the workflow passes to the simulator (servo_design.sim.scenarios.scenario_kwargs).
    """
    c, out = cfg.components, []
    bm = m.fluid.bulk_modulus
    model = c["fluid"].bulk_modulus_model
    if isinstance(bm, BaseModel):
        for key, value in _given(bm).items():
            models = BULK_KEY_MODELS.get(key)
            if models and model not in models:
                out.append(_inert(f"fluid.bulk_modulus.{key}", value, f"with fluid.bulk_modulus.model = {model} "
                                  f"(only {' and '.join(models)} read{'s' if len(models) == 1 else ''} it)"))
    out += _inert_power_unit(_given(m.power_unit), c["power_unit"])
    rule = derived_figures(cfg)["line_rule"]["lines"]
    for side in LINE_SIDES:
        out += _inert_line(side, _given(getattr(m.lines, side)), c[f"line_{side}"], rule[side])
    valve, fric = _given(m.valve), _given(m.friction)
    if "hysteresis_smoothing" in valve and c["valve"].hysteresis == 0:
        out.append(_inert("valve.hysteresis_smoothing", valve["hysteresis_smoothing"],
                          "with valve.hysteresis = 0 (it smooths the hysteresis sign only)"))
    if c["motor"] is not None:
        for key, value in fric.items():
            out.append(_inert(f"friction.{key}", value, "with a motor (its friction is motor.viscous_torque, "
                              "coulomb_torque, static_torque, stribeck_speed, smoothing_speed)"))
        if "include_oil_mass" in _given(m.options):
            out.append(_inert("options.include_oil_mass", c["options"].include_oil_mass,
                              "with a motor (the oil in a motor does not move with the shaft)"))
    elif "stribeck_velocity" in fric and c["friction"].static == 0:
        out.append(_inert("friction.stribeck_velocity", fric["stribeck_velocity"],
                          "with friction.static = 0 (it sets the decay of the static excess only)"))
    env = _given(m.environment)
    if "position" in env and c["environment"].stiffness == 0:
        out.append(_inert("environment.position", env["position"], "with environment.stiffness = 0 (no spring)"))
    for i, sc in enumerate(cfg.scenarios):
        if sc["type"] == "sine" and "time" in sc:
            out.append(_inert(f"verification.scenarios[{i}].time", f"{sc['time']:g} s",
                              "for a sine scenario (the sine starts at t = 0)"))
    return out


def _inert_power_unit(given: dict[str, Any], pu) -> list[str]:
    out = []
    for key, value in given.items():
        path = f"power_unit.{key}"
        if key == "type":
            continue
        if pu.type == "ideal":
            out.append(_inert(path, value, "with power_unit.type = ideal (a constant supply pressure; give "
                                           "type fixed_pump or compensated_pump)"))
        elif key == "compensator_band" and pu.type != "compensated_pump":
            out.append(_inert(path, value, f"with power_unit.type = {pu.type} (only compensated_pump reads it)"))
        elif key in ("accumulator_precharge", "polytropic_exponent") and pu.accumulator_volume == 0:
            out.append(_inert(path, value, "with power_unit.accumulator_volume = 0 (no accumulator)"))
    return out


def _inert_line(side: str, given: dict[str, Any], line, rule: dict[str, Any]) -> list[str]:
    out = []
    for key, value in given.items():
        path = f"lines.{side}.{key}"
        if line.length == 0 and key in ("diameter", "model", "segments", "friction"):
            out.append(_inert(path, value, f"with lines.{side}.length = 0 (no line)"))
        elif key in ("segments", "friction") and not rule["distributed"] and line.length > 0:
            why = (f"with lines.{side}.model = lumped" if line.model == "lumped" else
                   f"with lines.{side}.model = auto, which lumps this line ({rule['reason']})")
            out.append(_inert(path, value, f"{why}; only a distributed line has segments and line friction"))
    return out
