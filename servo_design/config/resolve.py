"""Resolution of a validated schema model into SI values.

Components, grid, design, simulation and identification settings, with their defaults filled in.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel

from .. import components as comp
from .base import ConfigError, _Problem
from .checks import _check_edges
from .declarations import (BULK_KEYS, DESIGN_PARAMS, FLUID_KEYS, IDENTIFICATION_NOISE, IDENTIFICATION_PARAMS,
                           IDENTIFICATION_WEIGHTS, LINE_SIDES, LOOP_FEEDBACK, LOOP_SIGNALS, ROBUSTNESS_PARAMS,
                           SIMULATION_INITIAL, SPEC_PARAMS, _POS)
from .derived import _hold_limits
from .quantities import convert_param, show
from .schema import _spec


def _resolve_simulation(m, c: dict[str, Any]) -> dict[str, Any]:
    """``simulation`` in SI, ``{"initial": {"x_p", "p_A", "p_B"}}`` (None where not given); x_p inside the stroke."""
    init = {k: getattr(m.simulation.initial, k) for k in SIMULATION_INITIAL}
    if init["x_p"] is not None:
        p = "simulation.initial.x_p"
        if c["motor"] is not None:
            raise ConfigError(p, f"{p}: {show(init['x_p'], SIMULATION_INITIAL['x_p'])} given for a motor, expected "
                                 "no piston position (a motor starts at shaft angle 0)")
        stroke = c["cylinder"].stroke
        if init["x_p"] > stroke:
            raise ConfigError(p, f"{p}: {show(init['x_p'], _POS)} is outside the stroke, expected 0 <= x_p <= "
                                 f"{show(stroke, _POS)} (cylinder.stroke)")
    return {"initial": init}


def _resolve_identification(m) -> dict[str, Any]:
    """``identification`` in SI with defaults filled in (docs/identification.md)."""
    i = m.identification
    out = {k: getattr(i, k) if getattr(i, k) is not None else spec.default
           for k, spec in IDENTIFICATION_PARAMS.items()}
    for k in ("bootstrap_samples", "segments", "max_evaluations"):
        if out[k] != int(out[k]):
            raise ConfigError(f"identification.{k}", f"identification.{k}: {out[k]:g} is not a whole number")
        out[k] = int(out[k])
    out["parameters"] = i.parameters or {}
    out["noise"] = {k: getattr(i.noise, k) for k in IDENTIFICATION_NOISE}
    out["weights"] = {k: getattr(i.weights, k) if getattr(i.weights, k) is not None else 1.0
                      for k in IDENTIFICATION_WEIGHTS}
    return out


def _given(model: BaseModel) -> dict[str, Any]:
    """The keys a user set, with their converted values."""
    return {k: getattr(model, k) for k in model.model_fields_set if getattr(model, k) is not None}


def _build(path: str, cls, values: dict[str, Any]):
    try:
        return cls(**values)
    except ValueError as e:  # a component's own cross-check not mirrored here
        raise ConfigError(path, f"{path}: {e}") from None


def _plain(d: dict) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


def _resolve_components(m) -> tuple[dict[str, Any], dict[str, Any]]:
    fluid_vals: dict[str, Any] = {}
    oil = m.fluid.oil
    if oil is not None:
        fluid_vals.update(comp.OILS[oil])
    fluid_vals.update({FLUID_KEYS[k]: v for k, v in _given(m.fluid).items() if k in FLUID_KEYS})
    bm = m.fluid.bulk_modulus
    if isinstance(bm, BaseModel):
        fluid_vals.update({BULK_KEYS[k]: v for k, v in _given(bm).items()})
    elif bm is not None:  # one value: the constant model
        try:
            fluid_vals["bulk_modulus"] = convert_param(comp.specs(comp.Fluid)["bulk_modulus"], bm)
        except _Problem as e:
            raise ConfigError("fluid.bulk_modulus", f"fluid.bulk_modulus: {e.text}") from None
        fluid_vals["bulk_modulus_model"] = "constant"
    valve_vals: dict[str, Any] = {}
    preset = m.valve.preset
    if preset is not None:
        valve_vals.update(comp.VALVES[preset])
    valve_vals.update({k: v for k, v in _given(m.valve).items() if k != "preset"})
    if "rated_flow" not in valve_vals:
        raise ConfigError("valve.rated_flow", "valve.rated_flow: missing required value (rated flow Q_N per land "
                                              "at full command: a flow (m^3/s), e.g. '40 l/min'; or give "
                                              "valve.preset: " + ", ".join(comp.VALVES) + ")")
    supply = _given(m.supply)
    p_t = supply.get("tank_pressure", _spec("supply", "tank_pressure").default)
    if supply["pressure"] <= p_t:
        raise ConfigError("supply.pressure", f"supply.pressure: {show(supply['pressure'], _spec('supply', 'pressure'))}"
                                             f" must be greater than supply.tank_pressure = "
                                             f"{show(p_t, _spec('supply', 'tank_pressure'))}")
    if m.motor is None:
        for sec, keys in (("cylinder", "bore, rod, stroke"), ("load", "mass")):
            if getattr(m, sec) is None:
                raise ConfigError(sec, f"{sec}: missing required section (a mapping with at least {keys}; "
                                       "or give a motor section)")
    elif m.cylinder is not None or m.load is not None:
        sec = "cylinder" if m.cylinder is not None else "load"
        raise ConfigError(sec, f"{sec}: a motor drive has no {sec} section, expected either motor or "
                               "cylinder and load")
    cyl = _given(m.cylinder) if m.cylinder is not None else {"bore": 0.063, "rod": 0.036}
    if cyl["rod"] >= cyl["bore"]:
        rod, bore = show(cyl["rod"], _spec("cylinder", "rod")), show(cyl["bore"], _spec("cylinder", "bore"))
        raise ConfigError("cylinder.rod", f"cylinder.rod: {rod} must be smaller than cylinder.bore = {bore}")
    out = {
        "fluid": _build("fluid", comp.Fluid, fluid_vals),
        "supply": _build("supply", comp.Supply, supply),
        "valve": _build("valve", comp.Valve, valve_vals),
        "cylinder": _build("cylinder", comp.Cylinder, cyl),
        **{f"line_{k}": _build(f"lines.{k}", comp.Line, _line_defaults(k, _given(getattr(m.lines, k))))
           for k in LINE_SIDES},
        "load": _build("load", comp.Load, _given(m.load) if m.load is not None else {}),
        "motor": None if m.motor is None else _build("motor", comp.Motor, _given(m.motor)),
        "environment": _build("environment", comp.Environment, _given(m.environment)),
        "power_unit": _build("power_unit", comp.PowerUnit, _given(m.power_unit)),
        "friction": _build("friction", comp.Friction, _given(m.friction)),
        "options": _build("options", comp.Options, _given(m.options)),
    }
    _check_edges(out["valve"])
    return out, {"oil": oil, "preset": preset}


def _line_defaults(side: str, given: dict[str, Any]) -> dict[str, Any]:
    """Lines p (supply) and t (return) default to no line at all."""
    if side in ("p", "t") and "length" not in given:
        given = {"length": 0.0, **given}
    return given


def _resolve_grid(m, c: dict[str, Any]) -> dict[str, Any]:
    g = m.operating_grid
    if g.load_pressures is not None and g.load_forces is not None:
        raise ConfigError("operating_grid.load_forces", "operating_grid.load_forces: give load_pressures or "
                                                        "load_forces, not both")
    pos = g.positions
    if pos is None and c["motor"] is not None:
        pos = (np.array([0.0]), [("start",)])      # a motor's linearization does not depend on its angle
    elif pos is None:
        stroke = c["cylinder"].stroke
        pos = (np.linspace(0.1 * stroke, 0.9 * stroke, 5), [("start",)] * 5)
    loads = g.load_pressures if g.load_pressures is not None else g.load_forces
    return {"positions": pos, "load_pressures": g.load_pressures, "load_forces": g.load_forces, "loads": loads}


def _resolve_detail(mode, shape) -> tuple[list[tuple[int, int]], str]:
    """(i, j) pairs of the detail points, and the rule ("all", "corners", "centre", "none", "list")."""
    n, k = shape
    if mode is None:
        mode = "corners"
    if mode == "all":
        return [(i, j) for i in range(n) for j in range(k)], mode
    if mode == "none":
        return [], mode
    if mode == "centre":
        return [(n // 2, k // 2)], mode
    if mode == "corners":  # the four corners of the grid (fewer on a 1-wide axis)
        pts = [(0, 0), (0, k - 1), (n - 1, 0), (n - 1, k - 1)]
        return list(dict.fromkeys(pts)), mode
    for idx, (i, j) in enumerate(mode):
        if i >= n or j >= k:
            p = f"report.detail_points[{idx}]"
            raise ConfigError(p, f"{p}: [{i}, {j}] is outside the {n} x {k} grid, expected indices "
                                 f"0 ... {n - 1} and 0 ... {k - 1}")
    return list(dict.fromkeys(mode)), "list"


def _design(m) -> dict[str, Any]:
    d = m.design
    specs = {k: getattr(d.specs, k) if getattr(d.specs, k) is not None else SPEC_PARAMS[k].default
             for k in SPEC_PARAMS}
    loop = d.loop or "position"
    measured = d.measured or [LOOP_SIGNALS[loop]]
    if not any(s in measured for s in LOOP_FEEDBACK[loop]):
        path = "design.measured" if d.measured else "design.loop"
        raise ConfigError(path, f"{path}: a {loop} loop needs its signal {' or '.join(LOOP_FEEDBACK[loop])} among "
                                f"design.measured = [{', '.join(measured)}]")
    robust = {k: getattr(d.robustness, k) if getattr(d.robustness, k) is not None else ROBUSTNESS_PARAMS[k].default
              for k in ROBUSTNESS_PARAMS}
    return {"loop": loop, "measured": tuple(measured),
            "sample_time": d.sample_time if d.sample_time is not None else DESIGN_PARAMS["sample_time"].default,
            "computation_delay": 1 if d.computation_delay is None else d.computation_delay,
            "robustness": robust, "controllers": list(d.controllers or ["pid"]), "specs": specs,
            "valve_command": d.valve_command}


def _default_step(loop: str, c: dict[str, Any]) -> dict[str, Any]:
    """One step of the loop's reference: 2 % of the stroke, 10 % of the no-load speed, force or pressure."""
    if loop == "position":
        return {"type": "step", "size": 0.02 * c["cylinder"].stroke if c["motor"] is None else 0.1}
    f_min, f_max, _, pl_max = _hold_limits(c)
    if loop == "velocity":
        a_a = f_max / max(c["supply"].pressure, 1.0)
        v = c["valve"].rated_flow / a_a * 0.1
        return {"type": "speed_step" if c["motor"] is not None else "velocity_step", "size": v}
    if loop == "force":
        return {"type": "force_step", "size": 0.1 * f_max}
    return {"type": "pressure_step", "size": 0.1 * pl_max}
