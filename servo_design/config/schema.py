"""The schema of a config file.

Pydantic models generated from the parameter declarations (RunConfigModel), the validators of the
structured keys, and the documented key table (_SCHEMA, schema_rows, param_spec) that docs/config.md
is generated from.
"""
from __future__ import annotations

import dataclasses
import re
from typing import Annotated, Any, Callable, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, create_model, model_validator

from .. import components as comp
from ..components import ParamSpec
from .base import MAX_AXIS_POINTS, MAX_STRING, _Problem
from .declarations import (BULK_KEYS, CONTROLLERS, DESIGN_PARAMS, FLUID_KEYS, FORMATS, IDENTIFICATION_NOISE,
                           IDENTIFICATION_PARAMS, IDENTIFICATION_WEIGHTS, LINE_SIDES, LOOPS, MEASURED, PLANT_SECTIONS,
                           REQUIRED, ROBUSTNESS_PARAMS, SCENARIOS, SENSOR_PARAMS, SIMULATION_INITIAL, SPEC_PARAMS)
from .quantities import _KIND, _did_you_mean, _example, _raw, _validator, convert_param, expected, parse_quantity, show


class _Section(BaseModel):
    """Base of every config section: a mapping with known keys only."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data):
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise _Problem(f"{_raw(data)[:60]} is not a mapping, expected keys "
                           + ", ".join(cls.model_fields))
        for key in data:
            if not isinstance(key, str) or key not in cls.model_fields:
                raise _Problem("unknown key" + _did_you_mean(key, cls.model_fields), (str(key),))
        return data


#: key path -> (ParamSpec or description, required) for every schema entry (docs, hints).
_SCHEMA: dict[str, tuple[ParamSpec | str, bool]] = {}


def _param_fields(prefix: str, declared: dict[str, ParamSpec], layout: dict[str, str],
                  required: tuple = ()) -> dict[str, tuple]:
    fields = {}
    for key, name in layout.items():
        spec = declared[name]
        req = key in required
        _SCHEMA[f"{prefix}.{key}"] = (spec, req)
        fields[key] = (Annotated[Any, _validator(lambda v, s=spec: convert_param(s, v))],
                       Field(... if req else None, description=spec.description))
    return fields


def _component_model(section: str, cls, layout: dict[str, str] | None = None, extra: dict | None = None,
                     prefix: str | None = None):
    declared = comp.specs(cls)
    layout = layout or {k: k for k in declared}
    fields = _param_fields(prefix or section, declared, layout, REQUIRED.get(section, ()))
    fields.update(extra or {})
    return create_model(f"{cls.__name__}Config", __base__=_Section, **fields)


def _choice(options: tuple, what: str):
    def conv(v):
        if not isinstance(v, str) or v not in options:
            raise _Problem(f"{_raw(v)[:60]} is not {what}: {', '.join(options)}" + _did_you_mean(v, options))
        return v
    return conv


def _string(pattern: str | None = None, what: str = "") -> Callable:
    def conv(v):
        if v is None:
            return ""
        if not isinstance(v, (str, int, float)) or isinstance(v, bool):
            raise _Problem(f"{_raw(v)[:60]} is not text")
        v = str(v)
        if len(v) > MAX_STRING:
            raise _Problem(f"text of {len(v)} characters is too long, expected at most {MAX_STRING}")
        if pattern is not None and not re.fullmatch(pattern, v):
            raise _Problem(f"{v[:60]!r} {what}")
        return v
    return conv


def _list_of(conv: Callable, what: str, unique: bool = True, allow_single: bool = True) -> Callable:
    def run(v):
        if allow_single and isinstance(v, str):
            v = [s.strip() for s in v.split(",")]
        if not isinstance(v, list) or not v:
            raise _Problem(f"{_raw(v)[:60]} is not a non-empty list of {what}")
        out = []
        for i, item in enumerate(v):
            try:
                c = conv(item)
            except _Problem as e:
                raise _Problem(e.text, (i,) + e.sub) from None
            if unique and c in out:
                raise _Problem(f"{c!r} is listed twice", (i,))
            out.append(c)
        return out
    return run


def _axis(unit: str, spec: ParamSpec) -> Callable:
    """A grid axis: ``{start, stop, num}`` or a list of quantities -> (values, source paths)."""
    ex = _example(spec)

    def run(v):
        if isinstance(v, dict):
            for key in v:
                if key not in ("start", "stop", "num"):
                    raise _Problem("unknown key" + _did_you_mean(key, ("start", "stop", "num")), (str(key),))
            for key in ("start", "stop", "num"):
                if key not in v:
                    what = "an integer >= 1" if key == "num" else expected(unit)
                    raise _Problem(f"missing required value, expected {what}", (key,))
            num = v["num"]
            if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= MAX_AXIS_POINTS:
                raise _Problem(f"{_raw(num)[:40]} is not an integer in 1 ... {MAX_AXIS_POINTS}", ("num",))
            ends = {}
            for key in ("start", "stop"):
                try:
                    ends[key] = parse_quantity(v[key], unit, ex)
                except _Problem as e:
                    raise _Problem(e.text, (key,)) from None
            if num == 1 and ends["stop"] != ends["start"]:
                raise _Problem(f"1 gives the one point start = {show(ends['start'], spec)} and ignores stop = "
                               f"{show(ends['stop'], spec)}, expected num >= 2 (or a list for one point)", ("num",))
            if num > 1 and ends["stop"] <= ends["start"]:
                raise _Problem(f"{show(ends['stop'], spec)} must be greater than start = "
                               f"{show(ends['start'], spec)}", ("stop",))
            values = np.linspace(ends["start"], ends["stop"], num)
            src = [("start",)] + [("stop",) if i == num - 1 else ("start",) for i in range(1, num)]
            return values, src
        if isinstance(v, (int, float, str)) and not isinstance(v, bool):
            v = [v]
        if not isinstance(v, list) or not v:
            raise _Problem(f"{_raw(v)[:60]} is neither {{start, stop, num}} nor a non-empty list of "
                           f"{_KIND.get(unit, 'quantitie')}s")
        if len(v) > MAX_AXIS_POINTS:
            raise _Problem(f"{len(v)} points, expected at most {MAX_AXIS_POINTS}")
        values = []
        for i, item in enumerate(v):
            try:
                values.append(parse_quantity(item, unit, ex))
            except _Problem as e:
                raise _Problem(e.text, (i,)) from None
            if i and values[-1] <= values[-2]:
                raise _Problem(f"{show(values[-1], spec)} is not greater than the point before "
                               f"({show(values[-2], spec)}), expected increasing values", (i,))
        return np.array(values), [(i,) for i in range(len(values))]
    return run


def _scenario(v):
    if not isinstance(v, dict):
        raise _Problem(f"{_raw(v)[:60]} is not a mapping with a type, expected e.g. {{type: step, size: 10 mm}}")
    kind = v.get("type")
    if not isinstance(kind, str) or kind not in SCENARIOS:
        raise _Problem(f"{_raw(kind)[:60]} is not a scenario type: {', '.join(SCENARIOS)}"
                       + _did_you_mean(kind, SCENARIOS), ("type",))
    table = SCENARIOS[kind]
    out = {"type": kind}
    for key in v:
        if key != "type" and key not in table:
            raise _Problem(f"unknown key for a {kind} scenario" + _did_you_mean(key, table), (str(key),))
    for key, (spec, req) in table.items():
        if key not in v:
            if req:
                raise _Problem(f"missing required value, expected {expected(spec.unit)}", (key,))
            continue
        try:
            out[key] = convert_param(spec, v[key])
        except _Problem as e:
            raise _Problem(e.text, (key,)) from None
    if kind == "step" and out["size"] == 0.0:
        raise _Problem(f"{_raw(v['size'])} is no step, expected a non-zero length (m)", ("size",))
    if "time" in out and "duration" in out and out["time"] >= out["duration"]:
        raise _Problem(f"{_raw(v['time'])} must be less than duration = {show(out['duration'], 's')}", ("time",))
    return out


def _seed(v):
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2 ** 32:
        raise _Problem(f"{_raw(v)[:40]} is not an integer in 0 ... 2**32-1")
    return v


def _detail_points(v):
    if v in ("all", "corners", "centre", "none"):
        return v
    if not isinstance(v, list):
        raise _Problem(f"{_raw(v)[:60]} is not all, corners, centre, none or a list of [i, j] grid indices")
    out = []
    for i, item in enumerate(v):
        if isinstance(item, int) and not isinstance(item, bool):
            item = [item, 0]
        if (not isinstance(item, list) or len(item) != 2
                or not all(isinstance(k, int) and not isinstance(k, bool) and k >= 0 for k in item)):
            raise _Problem(f"{_raw(item)[:60]} is not a pair [i, j] of grid indices >= 0", (i,))
        out.append(tuple(item))
    return out


def _detail_cap(v):
    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 1000:
        raise _Problem(f"{_raw(v)[:40]} is not a count of detail points, expected an integer 1 ... 1000")
    return v


def _delay(v):
    from ..design.specs import MAX_DELAY
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_DELAY:
        raise _Problem(f"{_raw(v)[:40]} is not a whole number of samples in 0 ... {MAX_DELAY}")
    return v


def _measured(v):
    if v not in MEASURED:
        raise _Problem(f"{_raw(v)[:60]} is not a measured output: {', '.join(MEASURED)}"
                       + _did_you_mean(v, MEASURED))
    return v


def _section(prefix: str, name: str, params: dict[str, ParamSpec], extra: dict | None = None):
    return create_model(name, __base__=_Section, **_param_fields(prefix, params, {k: k for k in params}),
                        **(extra or {}))


def _v(fn, default=None, description=""):
    return (Annotated[Any, _validator(fn)], Field(default, description=description))


def _sub(model, description=""):
    return (model, Field(default_factory=model, description=description))


def _simulation_model():
    initial = _section("simulation.initial", "SimulationInitialConfig", SIMULATION_INITIAL)
    return create_model("SimulationConfig", __base__=_Section, initial=_sub(initial))


def plant_key_spec(key: Any) -> ParamSpec:
    """The ParamSpec of a numeric plant key (``friction.viscous``); raises _Problem naming it otherwise."""
    spec = param_spec(key) if isinstance(key, str) else None
    if (not isinstance(key, str) or key.split(".")[0] not in PLANT_SECTIONS or spec is None
            or spec.choices is not None or isinstance(spec.default, (tuple, bool, int))):
        options = [k for k in _SCHEMA if k.split(".")[0] in PLANT_SECTIONS and param_spec(k) is not None]
        raise _Problem(f"{_raw(key)[:60]} is not a numeric plant key, expected e.g. friction.viscous, "
                       "valve.rated_flow, fluid.bulk_modulus.value" + _did_you_mean(key, options))
    return spec


def _id_parameters(v):
    """``{KEY: {initial, min, max}}`` -> ``{KEY: {"initial", "min", "max"}}`` in SI (None where not given)."""
    if v is None:
        return {}
    if not isinstance(v, dict):
        raise _Problem(f"{_raw(v)[:60]} is not a mapping, expected {{KEY: {{initial, min, max}}}}")
    out = {}
    for key, entry in v.items():
        try:
            spec = plant_key_spec(key)
        except _Problem as e:
            raise _Problem(e.text, (str(key),)) from None
        entry = {} if entry is None else entry
        if not isinstance(entry, dict):
            raise _Problem(f"{_raw(entry)[:60]} is not a mapping, expected keys initial, min, max", (key,))
        got = dict.fromkeys(("initial", "min", "max"))
        for k, x in entry.items():
            if k not in got:
                raise _Problem("unknown key" + _did_you_mean(k, got), (key, str(k)))
            try:
                got[k] = convert_param(spec, x)
            except _Problem as e:
                raise _Problem(e.text, (key, k)) from None
        if got["min"] is not None and got["max"] is not None and not got["min"] < got["max"]:
            raise _Problem(f"{show(got['min'], spec)} is not below max = {show(got['max'], spec)}", (key, "min"))
        for side, bad in (("min", lambda x: x > got["initial"]), ("max", lambda x: x < got["initial"])):
            if got["initial"] is not None and got[side] is not None and bad(got[side]):
                raise _Problem(f"{show(got['initial'], spec)} is outside [min, max], expected a start inside the "
                               "bounds", (key, "initial"))
        out[key] = got
    return out


def _identification_model():
    noise = _section("identification.noise", "IdentificationNoiseConfig", IDENTIFICATION_NOISE)
    weights = _section("identification.weights", "IdentificationWeightsConfig", IDENTIFICATION_WEIGHTS)
    _SCHEMA["identification.parameters"] = ("Parameters to fit when --fit is not given, with optional start and "
                                            "bounds: {KEY: {initial, min, max}}, KEY a numeric plant key such as "
                                            "friction.viscous (default start: the config's value; bounds: the "
                                            "key's declared range)", False)
    return _section("identification", "IdentificationConfig", IDENTIFICATION_PARAMS, {
        "parameters": _v(_id_parameters, None), "noise": _sub(noise), "weights": _sub(weights)})


def _build_schema():
    _SCHEMA.clear()
    _SCHEMA["name"] = ("Run name, used as the output folder name (letters, digits, - and _)", True)
    _SCHEMA["description"] = ("Free text shown in the report", False)
    _SCHEMA["fluid.oil"] = ("Named oil whose data fill the fluid defaults: " + ", ".join(comp.OILS), False)
    _SCHEMA["fluid.bulk_modulus"] = ("Bulk-modulus model and parameters, or one value (constant model)", False)
    bulk = _component_model("fluid", comp.Fluid, BULK_KEYS, prefix="fluid.bulk_modulus")
    fluid = _component_model("fluid", comp.Fluid, FLUID_KEYS, extra={
        "oil": _v(_choice(tuple(comp.OILS), "a named oil")),
        "bulk_modulus": _v(lambda v: v if isinstance(v, (int, float, str)) and not isinstance(v, bool)
                           else bulk.model_validate(v)),
    })
    _SCHEMA["valve.preset"] = ("Named valve whose ratings fill the valve defaults: " + ", ".join(comp.VALVES),
                               False)
    valve = _component_model("valve", comp.Valve, extra={
        "preset": _v(_choice(tuple(comp.VALVES), "a named valve"))})
    line_models = {side: _component_model("lines", comp.Line, prefix=f"lines.{side}") for side in LINE_SIDES}
    for side in ("p", "t"):           # supply and return lines default to none (_line_defaults)
        spec, req = _SCHEMA[f"lines.{side}.length"]
        _SCHEMA[f"lines.{side}.length"] = (dataclasses.replace(spec, default=0.0), req)
    lines = create_model("LinesConfig", __base__=_Section, **{k: _sub(v) for k, v in line_models.items()})
    pos, lp, lf = (ParamSpec("", "m", 0.25, display="mm"), ParamSpec("", "Pa", 5e6, display="bar"),
                   ParamSpec("", "N", 1e4, display="kN"))
    _SCHEMA["operating_grid.positions"] = ("Piston positions from the retracted end: {start, stop, num} or a "
                                           "list (default: 5 points over 10 ... 90 % of the stroke)", False)
    _SCHEMA["operating_grid.load_pressures"] = ("Load pressures p_L = p_A - alpha p_B: {start, stop, num} or a "
                                                "list (default: the load force only)", False)
    _SCHEMA["operating_grid.load_forces"] = ("External forces instead of load_pressures (not both)", False)
    grid = create_model("GridConfig", __base__=_Section, positions=_v(_axis("m", pos)),
                        load_pressures=_v(_axis("Pa", lp)), load_forces=_v(_axis("N", lf)))
    specs = _section("design.specs", "SpecsConfig", SPEC_PARAMS)
    _SCHEMA["design.loop"] = ("Controlled quantity: " + ", ".join(LOOPS), False)
    _SCHEMA["design.measured"] = ("Measured outputs fed back: " + ", ".join(MEASURED) + " (default [x_p])", False)
    _SCHEMA["design.controllers"] = ("Controllers to design at every grid point: " + ", ".join(CONTROLLERS)
                                     + " (default [pid]); or given ones: {name, type: pid, gains, "
                                     "pressure_feedback, schedule} or {name, type: state_space, file, "
                                     "controller} (docs/api.md, given controllers)", False)
    _SCHEMA["design.valve_command"] = ("Engineering unit of the valve command for given PID gains: {unit, "
                                       "range: [full retract, full extend]} (default u_v [-], range -1 ... 1)",
                                       False)
    from .given import _valve_command, controller_entry
    robust = _section("design.robustness", "RobustnessConfig", ROBUSTNESS_PARAMS)
    _SCHEMA["design.computation_delay"] = ("Samples from the measurement to the valve command it produces "
                                           "(default 1: written at the next tick, as on a PLC or servo drive); "
                                           "in the sampled analysis, the simulation and the export", False)
    design = _section("design", "DesignConfig", DESIGN_PARAMS, {
        "computation_delay": _v(_delay),
        "robustness": _sub(robust),
        "loop": _v(_choice(LOOPS, "a loop")),
        "measured": _v(_list_of(_measured, "outputs")),
        "controllers": _v(_list_of(controller_entry, "controllers")),
        "valve_command": _v(_valve_command),
        "specs": _sub(specs)})
    sensor = _section("verification.sensor", "SensorConfig", SENSOR_PARAMS, {"seed": _v(_seed)})
    _SCHEMA["verification.sensor.seed"] = ("Seed of the noise generator (same seed, same results)", False)
    _SCHEMA["verification.scenarios"] = ("Nonlinear verification runs: a list of {type: step|load_step|ramp|sine"
                                         ", ...} (default: one step of 2 % of the stroke)", False)
    verification = create_model("VerificationConfig", __base__=_Section,
                                scenarios=_v(_list_of(_scenario, "scenarios", unique=False, allow_single=False)),
                                sensor=_sub(sensor))
    _SCHEMA["report.formats"] = ("Report formats: html, pdf (default both)", False)
    _SCHEMA["report.detail_points"] = ("Grid points with full plots: corners (the corners, each controller's worst "
                                       "point and every failing point, at most detail_cap), all, centre, none or "
                                       "a list of [i, j] (default corners)", False)
    _SCHEMA["report.detail_cap"] = ("Most detail points of detail_points: corners (default 8)", False)
    report = create_model("ReportConfig", __base__=_Section,
                          formats=_v(_list_of(_choice(FORMATS, "a format"), "formats")),
                          detail_points=_v(_detail_points), detail_cap=_v(_detail_cap))
    root = create_model(
        "RunConfigModel", __base__=_Section,
        name=_v(_string(r"[A-Za-z0-9_-]{1,64}", "may contain only letters, digits, - and _ (1 to 64 of them)"),
                ...),
        description=_v(_string(), ""),
        fluid=_sub(fluid), supply=(_component_model("supply", comp.Supply), ...),
        valve=_sub(valve), cylinder=(Optional[_component_model("cylinder", comp.Cylinder)], None),
        lines=_sub(lines), load=(Optional[_component_model("load", comp.Load)], None),
        motor=(Optional[_component_model("motor", comp.Motor)], None),
        environment=_sub(_component_model("environment", comp.Environment)),
        power_unit=_sub(_component_model("power_unit", comp.PowerUnit)),
        friction=_sub(_component_model("friction", comp.Friction)),
        options=_sub(_component_model("options", comp.Options)), operating_grid=_sub(grid), design=_sub(design),
        verification=_sub(verification), simulation=_sub(_simulation_model()),
        identification=_sub(_identification_model()), report=_sub(report),
        sweep=_v(lambda v: v, None))  # opaque here: servo_design.sweep validates it
    _SCHEMA["sweep"] = ("Parameter study or Monte-Carlo section, read by servo-design sweep (checked there); "
                        "a single run ignores it", False)
    return root


RunConfigModel = _build_schema()


def schema_rows() -> list[tuple[str, str, str, str, str, str]]:
    """(key path, description, SI unit, display unit, default, bounds/choices) of every documented key."""
    rows = []
    for path, (entry, req) in _SCHEMA.items():
        if isinstance(entry, str):
            rows.append((path, entry, "", "", "required" if req else "", ""))
            continue
        s = entry
        if req:
            default = "required"
        elif s.default is None:
            default = "none"
        elif isinstance(s.default, tuple):
            default = ", ".join(f"{d:g}" for d in s.default)
        elif isinstance(s.default, bool) or s.choices is not None:
            default = str(s.default).lower() if isinstance(s.default, bool) else str(s.default)
        else:
            default = show(float(s.default), s)
        if s.choices is not None:
            bounds = ", ".join(str(c).lower() if isinstance(c, bool) else str(c) for c in s.choices)
        else:
            parts = []
            if s.low is not None:
                parts.append(f"{'>' if s.low_open else '>='} {show(s.low, s)}")
            if s.high is not None:
                parts.append(f"{'<' if s.high_open else '<='} {show(s.high, s)}")
            bounds = ", ".join(parts)
        rows.append((path, s.description, s.unit, s.display or s.unit, default, bounds))
    return rows


def param_spec(path: str) -> ParamSpec | None:
    """The declared :class:`ParamSpec` of a config key path (``"cylinder.bore"``), or None."""
    entry = _SCHEMA.get(path, (None,))[0]
    return entry if isinstance(entry, ParamSpec) else None


def _spec(section: str, key: str) -> ParamSpec:
    entry = _SCHEMA[f"{section}.{key}"][0]
    if not isinstance(entry, ParamSpec):
        raise TypeError(f"{section}.{key} is not a declared parameter")
    return entry
