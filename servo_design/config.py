"""YAML run configuration -> validated SI parameters.

The only layer that sees units as strings. A config file is read with
``yaml.safe_load`` semantics (a SafeLoader that also rejects duplicate keys,
deep nesting and alias bombs), checked by pydantic models generated from the
parameter declarations in :mod:`servo_design.components`, converted to SI
floats through the one pint registry, and cross-checked (rod < bore, supply >
tank, grid inside the stroke, ...). Every problem is reported as one
:class:`ConfigError` line naming the key path, the value and what was
expected, e.g. ``cylinder.rod: 70 mm must be smaller than cylinder.bore = 63 mm``.

Layout of a config: see docs/config.md (generated from :func:`schema_rows` by
``python -m servo_design.docgen``).
"""
from __future__ import annotations

import dataclasses
import difflib
import functools
import hashlib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Callable, Optional

import numpy as np
import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, create_model, model_validator

from . import components as comp
from .components import ParamSpec
from .units import Q_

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


# --------------------------------------------------------------------------
# quantities
# --------------------------------------------------------------------------
_KIND = {
    "Pa": "a pressure", "m": "a length", "m^3": "a volume", "m^3/s": "a flow", "kg": "a mass", "N": "a force",
    "s": "a time", "Hz": "a frequency", "m/s": "a velocity", "degC": "a temperature", "kg/m^3": "a density",
    "m^2/s": "a kinematic viscosity", "N*s/m": "a viscous friction coefficient", "N/m": "a stiffness",
    "m^3/(s*Pa)": "a leakage coefficient", "1/s": "a rate", "deg": "an angle", "dB": "a gain in dB",
    "": "a dimensionless number",
}
_ANGLES = {"degree", "radian", "arcminute", "arcsecond", "turn", "revolution", "grade"}
_NUMBER = re.compile(r"\s*([+-]?(?:(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?|nan|inf(?:inity)?))\s*(.*?)\s*$",
                     re.IGNORECASE)


def expected(unit: str) -> str:
    """``"a pressure (Pa)"``: what a quantity in ``unit`` is, for messages."""
    kind = _KIND.get(unit, "a quantity")
    return f"{kind} ({unit})" if unit and unit != "dB" else kind


def show(value_si: float, spec_or_unit: ParamSpec | str) -> str:
    """An SI float in the display unit of a spec, e.g. ``show(0.063, bore) == "63 mm"``."""
    if isinstance(spec_or_unit, ParamSpec):
        si, disp = spec_or_unit.unit, spec_or_unit.display or spec_or_unit.unit
    else:
        si = disp = spec_or_unit
    if si == "dB" or disp == si:
        return f"{value_si:g} {si}".rstrip()
    try:
        v = _converted(float(value_si), si or "", disp)
    except Exception:  # a display unit pint cannot reach: fall back to SI
        return f"{value_si:g} {si}".rstrip()
    if abs(v) < 1e-12 * max(1.0, abs(value_si)):
        v = 0.0
    return f"{v:.6g} {disp}".rstrip()


def _raw(value: Any) -> str:
    """The value as the user wrote it, for messages."""
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, float):
        return f"{value:g}"
    return repr(value) if not isinstance(value, (int, float)) else str(value)


# pint's parsing is most of the time of reading a config, and a sweep reads the same texts for every
# sample: the two pint calls are memoized (pure functions of their arguments; errors are not cached)
@functools.lru_cache(maxsize=4096)
def _units_of(text: str) -> str:
    """pint's name of the unit ``text`` (raises what pint raises)."""
    return str(Q_(1.0, text).units)


@functools.lru_cache(maxsize=4096)
def _converted(number: float, text: str, unit: str) -> float:
    """``number`` [``text``] in ``unit`` (raises what pint raises)."""
    return float(Q_(number, text).to(unit).magnitude)


def parse_quantity(value: Any, unit: str, example: str = "") -> float:
    """A number (taken as ``unit``) or a string with a unit -> float in ``unit``.

    ``unit`` is an SI unit string of :mod:`servo_design.components`, ``"deg"``
    or ``"dB"`` (decibels are read as plain numbers: pint's dB is a
    logarithmic power ratio, not what a gain margin means). Raises
    :class:`_Problem` (a ``ValueError``) with a message without the key path.
    """
    want = expected(unit)
    hint = f", e.g. '{example}'" if example else ""
    if value is None:
        raise _Problem(f"no value given, expected {want}{hint}")
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise _Problem(f"{_raw(value)[:60]} is not a quantity, expected {want}{hint}")
    if isinstance(value, (int, float)):
        try:
            out = float(value)
        except OverflowError:
            raise _Problem(f"{str(value)[:40]} is too large, expected {want}") from None
        if not math.isfinite(out):
            raise _Problem(f"{_raw(value)} is not a finite number, expected {want}")
        return out
    if len(value) > 100:
        raise _Problem(f"{value[:40]!r}... is too long for a quantity, expected {want}{hint}")
    m = _NUMBER.fullmatch(value)
    if m is None:
        raise _Problem(f"cannot read {value!r} as a quantity, expected {want}{hint}")
    number, text = float(m.group(1)), m.group(2)
    if re.match(r",\d", text):
        raise _Problem(f"cannot read {value!r}: use a decimal point, expected {want}{hint}")
    if not math.isfinite(number):
        raise _Problem(f"{value!r} is not a finite number, expected {want}")
    if text == "" or (unit == "dB" and text in ("dB", "db")):
        return number
    if unit == "dB":
        raise _Problem(f"{value!r} has unit {text}, expected {want}{hint}")
    try:
        units = _units_of(text)
    except Exception:  # pint raises many types for unreadable units
        raise _Problem(f"cannot read the unit {text!r} of {value!r}, expected {want}{hint}") from None
    # pint treats angles as dimensionless: keep "5 %" out of angles and "60 deg" out of ratios
    is_angle = units in _ANGLES
    if (unit == "deg") != is_angle:
        raise _Problem(f"{value!r} has unit {text}, expected {want}")
    try:
        # 15 digits: drop the last-bit noise of unit factors (36 mm -> 0.036, not 0.036000000000000004)
        out = float(f"{_converted(number, text, unit or 'dimensionless'):.15g}")
    except Exception:
        raise _Problem(f"{value!r} has unit {text}, expected {want}") from None
    if not math.isfinite(out):
        raise _Problem(f"{value!r} is too large, expected {want}")
    return out


def _bound_text(spec: ParamSpec, value: float) -> str | None:
    """``"must be > 0 mm"`` if ``value`` violates the declared bounds, else None."""
    try:
        spec.check("value", value)
        return None
    except ValueError:
        pass
    if spec.low is not None and (value < spec.low or (spec.low_open and value == spec.low)):
        return f"must be {'>' if spec.low_open else '>='} {show(spec.low, spec)}"
    if spec.high is not None and (value > spec.high or (spec.high_open and value == spec.high)):
        return f"must be {'<' if spec.high_open else '<='} {show(spec.high, spec)}"
    return "is out of range"


def _did_you_mean(word: str, options) -> str:
    close = difflib.get_close_matches(str(word), [str(o) for o in options], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _example(spec: ParamSpec) -> str:
    if spec.choices is not None or not isinstance(spec.default, (int, float)) or isinstance(spec.default, bool):
        return ""
    return show(float(spec.default), spec)


def convert_param(spec: ParamSpec, value: Any) -> Any:
    """Config value -> SI value of one declared parameter (bounds checked by ``spec``)."""
    if spec.choices is not None:
        if isinstance(value, bool) and all(isinstance(c, bool) for c in spec.choices):
            return value
        if value not in spec.choices or isinstance(value, bool) != isinstance(spec.choices[0], bool):
            opts = ", ".join(str(c).lower() if isinstance(c, bool) else str(c) for c in spec.choices)
            raise _Problem(f"{_raw(value)[:60]} is not one of: {opts}" + _did_you_mean(value, spec.choices))
        return value
    if isinstance(spec.default, tuple):
        if not isinstance(value, (list, tuple)) or len(value) != len(spec.default):
            raise _Problem(f"{_raw(value)[:60]} is not a list of {len(spec.default)} numbers")
        item = ParamSpec(spec.description, spec.unit, 0.0, spec.low, spec.high, spec.low_open, spec.high_open,
                         spec.display)
        out = []
        for i, v in enumerate(value):
            try:
                out.append(convert_param(item, v))
            except _Problem as e:
                raise _Problem(e.text, (i,)) from None
        return tuple(out)
    out = parse_quantity(value, spec.unit, _example(spec))
    bad = _bound_text(spec, out)
    if bad:
        shown = value if isinstance(value, str) else show(out, spec.unit)
        raise _Problem(f"{shown} {bad}")
    return out


def _validator(fn: Callable[[Any], Any]):
    """A pydantic before-validator calling ``fn(value)``.

    ``fn`` raises :class:`_Problem`; pydantic keeps the exception in the
    error's ``ctx``, from where :func:`_first_error` takes its text and sub-path.
    A one-argument wrapper keeps pydantic from passing a validation-info argument.
    """
    def run(value):
        return fn(value)
    return BeforeValidator(run)


# --------------------------------------------------------------------------
# YAML reading
# --------------------------------------------------------------------------
def _check_nodes(root: yaml.Node, source: str) -> None:
    """Depth, size and duplicate-key checks on the composed YAML tree."""
    count = 0
    stack = [(root, 0, ())]
    while stack:
        node, depth, loc = stack.pop()
        count += 1
        if count > MAX_NODES:
            raise ConfigError("", f"{source}: too many YAML nodes (more than {MAX_NODES}, aliases expanded)")
        if depth > MAX_DEPTH:
            raise ConfigError(_join(loc), f"{_join(loc) or source}: nesting deeper than {MAX_DEPTH} levels")
        if isinstance(node, yaml.MappingNode):
            seen: dict[str, int] = {}
            for key, val in node.value:
                k = key.value if isinstance(key, yaml.ScalarNode) else "<complex key>"
                if not isinstance(key, yaml.ScalarNode):
                    raise ConfigError(_join(loc), f"{_join(loc) or source}: line {key.start_mark.line + 1}: "
                                                  "mapping keys must be plain names")
                if k in seen:
                    p = _join(loc + (k,))
                    raise ConfigError(p, f"{p}: duplicate key at line {key.start_mark.line + 1} "
                                         f"(first given at line {seen[k]})")
                seen[k] = key.start_mark.line + 1
                stack.append((val, depth + 1, loc + (k,)))
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                stack.append((item, depth + 1, loc + (i,)))


def read_yaml(text: str, source: str = "config") -> Any:
    """Parse YAML text with the safe loader only, after the tree checks."""
    try:
        loader = yaml.SafeLoader(text)
    except yaml.YAMLError as e:  # the reader rejects control characters up front
        raise ConfigError("", f"{source}: YAML error: {' '.join(str(e).split())}") from None
    try:
        node = loader.get_single_node()
        if node is None:
            raise ConfigError("", f"{source}: the file is empty, expected a mapping of sections")
        _check_nodes(node, source)
        return loader.construct_document(node)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        what = (e.problem or e.context or "invalid YAML").strip()
        raise ConfigError("", f"{source}: YAML syntax error{where}: {what}") from None
    except yaml.YAMLError as e:
        raise ConfigError("", f"{source}: YAML error: {' '.join(str(e).split())}") from None
    except RecursionError:
        raise ConfigError("", f"{source}: nesting deeper than {MAX_DEPTH} levels") from None
    finally:
        loader.dispose()


# --------------------------------------------------------------------------
# schema: pydantic models generated from the component declarations
# --------------------------------------------------------------------------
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

FLUID_KEYS = {"temperature": "temperature", "density": "density", "kinematic_viscosity": "kinematic_viscosity",
              "vapour_pressure": "vapour_pressure", "cavitation_width": "cavitation_width"}
BULK_KEYS = {"model": "bulk_modulus_model", "value": "bulk_modulus", "E_max": "E_max", "a1": "lee_a1",
             "a2": "lee_a2", "a3": "lee_a3", "p_max": "lee_p_max", "air_fraction": "air_fraction",
             "reference_pressure": "air_reference_pressure", "polytropic_exponent": "polytropic_exponent"}
#: Values a config must state: they define the system (no sensible default).
REQUIRED = {"supply": ("pressure",), "cylinder": ("bore", "rod", "stroke"), "load": ("mass",)}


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


# Declarations of the non-component parameters, in the same ParamSpec form.
DESIGN_PARAMS = {
    "sample_time": ParamSpec("Controller sample time", "s", 1e-3, 0.0, 1.0, low_open=True, display="ms"),
}
SPEC_PARAMS = {
    "phase_margin": ParamSpec("Least phase margin of the loop (Skogestad & Postlethwaite: > 30 deg; 45-60 "
                              "common)", "deg", 45.0, 0.0, 90.0, high_open=True, display="deg"),
    "gain_margin": ParamSpec("Least gain margin (> 6 dB, i.e. a factor 2, is the usual rule)", "dB", 6.0, 0.0,
                             60.0, display="dB"),
    "bandwidth": ParamSpec("Least closed-loop bandwidth (-3 dB of the reference response); none: no demand",
                           "Hz", None, 0.0, 1e4, low_open=True, display="Hz"),
    "crossover": ParamSpec("Least open-loop gain crossover frequency; none: no demand", "Hz", None, 0.0, 1e4,
                           low_open=True, display="Hz"),
    "overshoot": ParamSpec("Largest step overshoot", "", 0.05, 0.0, 1.0, display="%"),
    "settling_time": ParamSpec("Largest 2 % settling time of a step; none: no demand", "s", None, 0.0, 100.0,
                               low_open=True, display="s"),
    "sensitivity_peak": ParamSpec("Largest peak of the sensitivity |S| (Ms < 2 is the usual rule)", "", 2.0,
                                  1.0, 100.0),
    "steady_state_error": ParamSpec("Largest error at the end of a nonlinear step, as a fraction of the step size "
                                    "(default: the 2 % settling band)", "", 0.02, 0.0, 1.0, display="%"),
    "load_step_deviation": ParamSpec("Largest peak deviation of the controlled signal after a nonlinear load step, "
                                     "a plain number in the SI unit of the loop's signal (m; m/s, rad/s for a "
                                     "motor's speed; N; Pa); none: no demand", "", None, 0.0, 1e12, low_open=True),
    "load_step_recovery": ParamSpec("Longest time from a nonlinear load step until the deviation stays within 10 % "
                                    "of its peak; none: the settling_time spec (no demand if that is none)", "s",
                                    None, 0.0, 100.0, low_open=True, display="s"),
    "valve_command_limit": ParamSpec("Largest valve command |u_v| the step may demand", "", 1.0, 0.0, 1.0,
                                     low_open=True, display="%"),
}
#: ``design.robustness``: the box of plant variations whose corners every design must also pass
#: (servo_design.analysis.robust); 0 leaves a parameter out.
ROBUSTNESS_PARAMS = {
    "bulk_modulus": ParamSpec("Relative variation of the effective bulk modulus E'(p), in every bulk-modulus "
                              "model (corners E' x (1 -+ x))", "", 0.3, 0.0, 0.9, display="%"),
    "mass": ParamSpec("Relative variation of the moving mass (a motor: its inertia)", "", 0.2, 0.0, 0.9,
                      display="%"),
    "valve_frequency": ParamSpec("Relative variation of the valve's natural frequency", "", 0.2, 0.0, 0.9,
                                 display="%"),
}
SENSOR_PARAMS = {
    "position_noise": ParamSpec("Standard deviation of the position measurement noise", "m", 0.0, 0.0, 0.1,
                                display="um"),
    "position_resolution": ParamSpec("Quantization step of the position sensor (0: none)", "m", 0.0, 0.0, 0.1,
                                     display="um"),
    "pressure_noise": ParamSpec("Standard deviation of the pressure measurement noise", "Pa", 0.0, 0.0, 1e7,
                                display="bar"),
    "velocity_noise": ParamSpec("Standard deviation of the velocity measurement noise", "m/s", 0.0, 0.0, 10.0,
                                display="mm/s"),
}
_T0 = ParamSpec("Time of the step or start of the signal", "s", None, 0.0, 1e3, display="s")
_DUR = ParamSpec("Simulated time", "s", None, 0.0, 1e3, low_open=True, display="s")
_POS = ParamSpec("Initial piston position (default: each grid position)", "m", None, 0.0, 50.0, display="mm")
#: Verification scenarios: type -> {key: (ParamSpec, required)}. Values go to simulate.make_scenario.
SCENARIOS: dict[str, dict[str, tuple[ParamSpec, bool]]] = {
    "step": {"size": (ParamSpec("Position step of the reference", "m", None, -50.0, 50.0, display="mm"), True),
             "time": (_T0, False), "duration": (_DUR, False), "position": (_POS, False)},
    "load_step": {"force": (ParamSpec("Step of the external force (positive opposes extension)", "N", None,
                                      -1e9, 1e9, display="kN"), True),
                  "time": (_T0, False), "duration": (_DUR, False), "position": (_POS, False)},
    "ramp": {"velocity": (ParamSpec("Reference velocity", "m/s", None, -100.0, 100.0, display="mm/s"), True),
             "distance": (ParamSpec("Travel of the ramp", "m", None, -50.0, 50.0, display="mm"), True),
             "time": (_T0, False), "duration": (_DUR, False), "position": (_POS, False)},
    "sine": {"amplitude": (ParamSpec("Amplitude of the position reference", "m", None, 0.0, 50.0,
                                     low_open=True, display="mm"), True),
             "frequency": (ParamSpec("Frequency of the reference", "Hz", None, 0.0, 1e4, low_open=True,
                                     display="Hz"), True),
             "time": (_T0, False), "duration": (_DUR, False), "position": (_POS, False)},
    "velocity_step": {"size": (ParamSpec("Step of the velocity reference (cylinder velocity loops)", "m/s", None,
                                         -100.0, 100.0, display="mm/s"), True),
                      "time": (_T0, False), "duration": (_DUR, False), "position": (_POS, False)},
    "speed_step": {"size": (ParamSpec("Step of the shaft-speed reference (motor velocity loops)", "1/s", None,
                                      -1e4, 1e4, display="rpm"), True),
                   "time": (_T0, False), "duration": (_DUR, False)},
    "force_step": {"size": (ParamSpec("Step of the force reference (force loops: F_L, or A_A p_L)", "N", None,
                                      -1e9, 1e9, display="kN"), True),
                   "time": (_T0, False), "duration": (_DUR, False), "position": (_POS, False)},
    "pressure_step": {"size": (ParamSpec("Step of the load-pressure reference (pressure loops)", "Pa", None,
                                         -1e9, 1e9, display="bar"), True),
                      "time": (_T0, False), "duration": (_DUR, False), "position": (_POS, False)},
    "hold": {"duration": (_DUR, False), "position": (_POS, False)},
    "end_stop": {"overtravel": (ParamSpec("Command beyond the stroke end", "m", 0.02, 0.0, 50.0, low_open=True,
                                          display="mm"), False),
                 "direction": (ParamSpec("Stroke end to run into", "", "extend", choices=("extend", "retract")),
                               False),
                 "duration": (_DUR, False), "position": (_POS, False)},
}
CONTROLLERS = ("pid", "pi", "p", "lqi", "lqr", "state_feedback")
#: Loop -> the signal it controls (as servo_design.design.specs.LOOPS).
LINE_SIDES = ("a", "b", "p", "t")
LOOP_SIGNALS = {"position": "x_p", "velocity": "v_p", "force": "F_L", "pressure": "p_L"}
#: Signals that may carry a loop's controlled quantity (force: the load cell F_L, or p_L as the simpler variant).
LOOP_FEEDBACK = {"position": ("x_p",), "velocity": ("v_p",), "force": ("F_L", "p_L"), "pressure": ("p_L",)}
#: The step scenario type of each loop (the reference is in the loop's signal).
LOOP_STEP = {"position": "step", "velocity": "velocity_step", "force": "force_step", "pressure": "pressure_step"}
LOOPS = tuple(LOOP_SIGNALS)
MEASURED = ("x_p", "v_p", "p_A", "p_B", "p_L", "x_v", "v_v", "F_L")
FORMATS = ("html", "pdf")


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


def _delay(v):
    from .design.specs import MAX_DELAY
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


# --------------------------------------------------------------------------
# servo-design simulate: the chirp scenario, the simulation section, one scenario entry from the CLI
# --------------------------------------------------------------------------
SCENARIOS["chirp"] = {
    "amplitude": (ParamSpec("Amplitude of the position reference", "m", None, 0.0, 50.0, low_open=True,
                            display="mm"), True),
    "f0": (ParamSpec("Frequency at the start of the sweep", "Hz", None, 0.0, 1e4, low_open=True, display="Hz"),
           True),
    "f1": (ParamSpec("Frequency at the end of the sweep (linear in time)", "Hz", None, 0.0, 1e4, low_open=True,
                     display="Hz"), True),
    "duration": (ParamSpec("Sweep time from f0 to f1 (the whole run)", "s", None, 0.0, 1e3, low_open=True,
                           display="s"), True),
    "position": (_POS, False)}
#: ``simulation.initial``: the start of ``servo-design simulate`` (each key alone overrides the trimmed rest).
SIMULATION_INITIAL = {
    "x_p": ParamSpec("Initial piston position (default: the reference's first value in a position loop, else "
                     "mid-stroke)", "m", None, 0.0, 50.0, display="mm"),
    "p_A": ParamSpec("Initial pressure in chamber A, gauge (default: the trimmed rest at x_p)", "Pa", None, -1e5,
                     1e9, display="bar"),
    "p_B": ParamSpec("Initial pressure in chamber B, gauge (default: the trimmed rest at x_p)", "Pa", None, -1e5,
                     1e9, display="bar"),
}


def _simulation_model():
    initial = _section("simulation.initial", "SimulationInitialConfig", SIMULATION_INITIAL)
    return create_model("SimulationConfig", __base__=_Section, initial=_sub(initial))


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


# --------------------------------------------------------------------------
# servo-design identify: initial values, bounds, noise levels and method of a parameter fit
# --------------------------------------------------------------------------
#: Sections whose numeric keys are plant parameters (what ``identification.parameters`` may name).
PLANT_SECTIONS = ("fluid", "supply", "valve", "cylinder", "lines", "load", "friction", "motor", "environment",
                  "power_unit", "options")
#: Measured signals of an identification experiment -> SI unit and display unit.
ID_SIGNALS = {"x_p": ("m", "um", 0.1), "v_p": ("m/s", "mm/s", 10.0), "p_A": ("Pa", "bar", 1e7),
              "p_B": ("Pa", "bar", 1e7), "p_S": ("Pa", "bar", 1e7)}
IDENTIFICATION_NOISE = {s: ParamSpec(f"Standard deviation of the measurement noise of {s} (default: estimated "
                                     "from each file's second differences)", u, None, 0.0, hi, low_open=True,
                                     display=d) for s, (u, d, hi) in ID_SIGNALS.items()}
IDENTIFICATION_WEIGHTS = {s: ParamSpec(f"Extra weight of {s} in the fit, multiplying 1/noise (0: not fitted)", "",
                                       1.0, 0.0, 1e6) for s in ID_SIGNALS}
INTERVAL_METHODS = ("profile", "bootstrap", "jacobian")
IDENTIFICATION_PARAMS = {
    "intervals": ParamSpec("How the recommended 95 % intervals (ci95) are made: profile likelihood, residual "
                           "bootstrap, or the Jacobian (linearized) alone", "", "profile", choices=INTERVAL_METHODS),
    "bootstrap_samples": ParamSpec("Refits of the residual bootstrap", "", 40, 5, 10000),
    "segments": ParamSpec("Multiple shooting: segments per experiment, each with its own initial state (1: "
                          "single shooting)", "", 1, 1, 100),
    "max_evaluations": ParamSpec("Most simulations of the fit (least_squares max_nfev per parameter set)", "",
                                 200, 5, 100000),
}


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


def parse_scenario(value: Any, cfg: RunConfig, where: str = "--profile") -> dict[str, Any]:
    """One ``verification.scenarios`` entry (a mapping, as YAML gives it) checked for ``cfg`` -> SI dict.

    The same checks as the config's own scenarios (keys, units, bounds, the loop
    it fits, the stroke, the step limit); errors name ``where`` instead of
    ``verification.scenarios[i]``.
    """
    try:
        s = _scenario(value)
    except _Problem as e:
        path = where + "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in e.sub)
        raise ConfigError(path, f"{path}: {e.text}") from None
    probe = dataclasses.replace(cfg, scenarios=[s], warnings=[])
    probe._extra = dict(cfg._extra)
    try:
        _check_scenario_loop(0, s, cfg.design["loop"], cfg.components["motor"] is not None)
        _check_scenario_stroke(0, s, cfg.components)
        _check_timing(probe, [])
    except ConfigError as e:
        path = e.path.replace("verification.scenarios[0]", where)
        raise ConfigError(path, str(e).replace("verification.scenarios[0]", where)) from None
    return s


def _check_scenario_stroke(i: int, s: dict[str, Any], c: dict[str, Any]) -> None:
    """A scenario's start position inside the stroke, its step or ramp shorter than the stroke."""
    stroke = c["cylinder"].stroke if c["motor"] is None else math.inf
    if "position" in s and s["position"] > stroke:
        p = f"verification.scenarios[{i}].position"
        raise ConfigError(p, f"{p}: {show(s['position'], _POS)} is outside the stroke, expected 0 ... "
                             f"{show(stroke, _POS)}")
    if s["type"] in ("step", "ramp") and abs(s.get("size", s.get("distance", 0.0))) >= stroke:
        key = "size" if s["type"] == "step" else "distance"
        p = f"verification.scenarios[{i}].{key}"
        raise ConfigError(p, f"{p}: {show(s[key], _POS)} does not fit in the stroke, expected less than "
                             f"{show(stroke, _POS)}")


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
    from .config_given import _valve_command, controller_entry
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
    _SCHEMA["report.detail_points"] = ("Grid points with full plots: all, corners, centre, none or a list of "
                                       "[i, j] (default corners)", False)
    report = create_model("ReportConfig", __base__=_Section,
                          formats=_v(_list_of(_choice(FORMATS, "a format"), "formats")),
                          detail_points=_v(_detail_points))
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


# --------------------------------------------------------------------------
# resolution and cross-field checks
# --------------------------------------------------------------------------
def _first_error(err: ValidationError) -> ConfigError:
    e = err.errors()[0]
    loc = tuple(p for p in e["loc"] if p != "function-before")
    exc = (e.get("ctx") or {}).get("error")
    if isinstance(exc, _Problem):
        path = _join(loc + exc.sub)
        return ConfigError(path, f"{path or '<top level>'}: {exc.text}")
    path = _join(loc)
    if e["type"] == "missing":
        hint = _SCHEMA.get(path)
        if hint and isinstance(hint[0], ParamSpec):
            ex = _example(hint[0])
            d = hint[0].description
            what = f"{d[:1].lower() + d[1:]}: {expected(hint[0].unit)}" + (f", e.g. '{ex}'" if ex else "")
        elif hint:
            what = hint[0][:1].lower() + hint[0][1:]
        else:
            keys = [k.split(".")[-1] for k, (_, req) in _SCHEMA.items() if req and k.startswith(path + ".")]
            return ConfigError(path, f"{path}: missing required section (a mapping with at least "
                                     f"{', '.join(keys)})")
        return ConfigError(path, f"{path}: missing required value ({what})")
    return ConfigError(path, f"{path or '<top level>'}: {e['msg']}")


def param_spec(path: str) -> ParamSpec | None:
    """The declared :class:`ParamSpec` of a config key path (``"cylinder.bore"``), or None."""
    entry = _SCHEMA.get(path, (None,))[0]
    return entry if isinstance(entry, ParamSpec) else None


def _spec(section: str, key: str) -> ParamSpec:
    entry = _SCHEMA[f"{section}.{key}"][0]
    if not isinstance(entry, ParamSpec):
        raise TypeError(f"{section}.{key} is not a declared parameter")
    return entry


def _given(model: BaseModel) -> dict[str, Any]:
    """The keys a user set, with their converted values."""
    return {k: getattr(model, k) for k in model.model_fields_set if getattr(model, k) is not None}


def _build(path: str, cls, values: dict[str, Any]):
    try:
        return cls(**values)
    except ValueError as e:  # a component's own cross-check not mirrored here
        raise ConfigError(path, f"{path}: {e}") from None


@dataclass
class RunConfig:
    """A validated run configuration with SI values.

    Built by :func:`load_config` or :func:`parse_config`; do not construct it directly.
    """

    name: str
    description: str
    components: dict[str, Any]
    grid_positions: np.ndarray
    grid_load_pressures: np.ndarray | None
    grid_load_forces: np.ndarray | None
    design: dict[str, Any]
    controllers: list[str]
    scenarios: list[dict[str, Any]]
    sensor: dict[str, Any]
    report_formats: list[str]
    detail_pairs: list[tuple[int, int]]
    detail_points_mode: str
    config_sha256: str
    source: str = ""
    warnings: list[str] = field(default_factory=list)
    _extra: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def detail_points(self) -> str | list[int]:
        """Detail points as :func:`servo_design.points.select_detail_points` reads them.

        ``"all"``, ``"corners"`` (the four corners) or ``"centre"``; or a list of
        flat grid indices ``i * n_loads + j`` (``"none"`` gives ``[]``). The
        (position, load) index pairs are :attr:`detail_pairs`.
        """
        if self.detail_points_mode in ("all", "corners", "centre"):
            return self.detail_points_mode
        k = self.grid_shape[1]
        return [i * k + j for i, j in self.detail_pairs]

    def build_plant(self):
        """The :class:`~servo_design.plant.HydraulicServoPlant` of this config."""
        from .plant import HydraulicServoPlant, Lines
        c = self.components
        return HydraulicServoPlant(fluid=c["fluid"], supply=c["supply"], valve=c["valve"], cylinder=c["cylinder"],
                                   lines=Lines(**{k: c[f"line_{k}"] for k in LINE_SIDES}), load=c["load"],
                                   friction=c["friction"], options=c["options"], environment=c["environment"],
                                   motor=c["motor"], power_unit=c["power_unit"])

    @property
    def simulation(self) -> dict[str, Any]:
        """``simulation`` in SI: ``{"initial": {"x_p": ..., "p_A": ..., "p_B": ...}}``, None where not given."""
        return self._extra.get("simulation") or {"initial": dict.fromkeys(SIMULATION_INITIAL)}

    @property
    def identification(self) -> dict[str, Any]:
        """``identification`` in SI (docs/identification.md): parameters, noise, weights, intervals, segments."""
        return self._extra["identification"]

    @property
    def given_controllers(self) -> dict[str, Any]:
        """Name -> :class:`~servo_design.design.given.GivenPID` or ``GivenStateSpace`` of the given
        entries of ``design.controllers`` (the others are designed)."""
        return self._extra.get("given_controllers") or {}

    @property
    def has_sweep(self) -> bool:
        """True if the file also holds a ``sweep:`` section (for ``servo-design sweep``)."""
        return self._extra.get("sweep") is not None

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(number of positions, number of load points; 1 if no load axis)."""
        loads = self.grid_load_pressures if self.grid_load_pressures is not None else self.grid_load_forces
        return len(self.grid_positions), (1 if loads is None else len(loads))

    def design_specs(self):
        """The :class:`servo_design.design.specs.DesignSpecs` of ``design.specs``."""
        from .design.specs import DesignSpecs
        d = self.design
        return DesignSpecs(loop=d["loop"], measured=tuple(d["measured"]), sample_time=d["sample_time"],
                           computation_delay=d["computation_delay"], **d["specs"])

    @property
    def robustness(self) -> dict[str, float]:
        """``design.robustness`` in SI fractions: ``{bulk_modulus, mass, valve_frequency}`` [-]."""
        return dict(self.design["robustness"])

    def resolved_parameters(self) -> dict[str, Any]:
        """Every parameter in SI, nested like the config (JSON-ready)."""
        c = self.components
        fl = c["fluid"]
        fluid = {"oil": self._extra.get("oil")}
        fluid.update({k: getattr(fl, n) for k, n in FLUID_KEYS.items()})
        fluid["bulk_modulus"] = {k: getattr(fl, n) for k, n in BULK_KEYS.items()}
        out: dict[str, Any] = {"name": self.name, "description": self.description, "fluid": fluid}
        for sec in ("supply", "valve", "cylinder"):
            out[sec] = _plain(c[sec].to_dict())
        out["valve"]["preset"] = self._extra.get("preset")
        out["lines"] = {k: _plain(c[f"line_{k}"].to_dict()) for k in LINE_SIDES}
        for sec in ("environment", "power_unit", "motor"):
            out[sec] = None if c[sec] is None else _plain(c[sec].to_dict())
        for sec in ("load", "friction", "options"):
            out[sec] = _plain(c[sec].to_dict())
        grid: dict[str, Any] = {"positions": self.grid_positions.tolist()}
        if self.grid_load_pressures is not None:
            grid["load_pressures"] = self.grid_load_pressures.tolist()
        if self.grid_load_forces is not None:
            grid["load_forces"] = self.grid_load_forces.tolist()
        out["operating_grid"] = grid
        out["design"] = {"loop": self.design["loop"], "measured": list(self.design["measured"]),
                         "sample_time": self.design["sample_time"], "controllers": list(self.controllers),
                         "computation_delay": self.design["computation_delay"],
                         "robustness": dict(self.design["robustness"]), "specs": dict(self.design["specs"])}
        out["verification"] = {"scenarios": [dict(s) for s in self.scenarios], "sensor": dict(self.sensor)}
        out["report"] = {"formats": list(self.report_formats), "detail_points": self.detail_points_mode,
                         "detail_pairs": [list(p) for p in self.detail_pairs]}
        return out

    def derived(self) -> dict[str, Any]:
        """Derived figures for ``servo-design check`` (see :func:`derived_figures`)."""
        return derived_figures(self)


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


def _check_edges(valve) -> None:
    """A valve that can meter: each chamber keeps an edge, and one chamber can both fill and drain.

    ``edge_factors`` scale the edges P-A, A-T, P-B, B-T. A chamber with both
    its edges at 0 is sealed (its pressure has no equation at rest: the trim's
    Jacobian is singular). A chamber with only one edge is pinned at rest to
    p_s or p_T; that is a three-way control when the other chamber has both
    edges, but with no such chamber nothing can set the load pressure (no rest
    state, no supply or no return), so the trim cannot converge.
    """
    f = [float(x) for x in valve.edge_factors]
    shown = "[" + ", ".join(f"{x:g}" for x in f) + "]"
    p = "valve.edge_factors"
    for side, (inlet, outlet) in (("A", (f[0], f[1])), ("B", (f[2], f[3]))):
        if inlet == 0.0 and outlet == 0.0:
            raise ConfigError(p, f"{p}: {shown} closes both edges of chamber {side} (P-{side} and {side}-T), "
                                 f"expected at least one of them > 0 (a sealed chamber cannot be controlled)")
    if not ((f[0] > 0 and f[1] > 0) or (f[2] > 0 and f[3] > 0)):
        raise ConfigError(p, f"{p}: {shown} leaves no chamber with both a supply and a return edge, expected "
                             "P-A and A-T > 0, or P-B and B-T > 0 (otherwise no rest state holds the load)")


def _line_defaults(side: str, given: dict[str, Any]) -> dict[str, Any]:
    """Lines p (supply) and t (return) default to no line at all."""
    if side in ("p", "t") and "length" not in given:
        given = {"length": 0.0, **given}
    return given


def _check_volumes(c: dict[str, Any]) -> None:
    from .physics.pipeline import line_volume
    cy = c["cylinder"]
    if c["motor"] is not None:
        return          # the motor's own port volumes are declared > 0 where it matters (min_volume floor)
    for side, line in (("a", c["line_a"]), ("b", c["line_b"])):
        dead = getattr(cy, f"dead_volume_{side}")
        lv = float(line_volume(line.length, line.diameter))
        if dead + lv <= 0.0:
            end = "retracted" if side == "a" else "extended"
            p = f"cylinder.dead_volume_{side}"
            litres = ParamSpec("", "m^3", 0.0, display="l")
            raise ConfigError(p, f"{p}: {show(dead, litres)} with a {show(lv, litres)} line leaves chamber "
                                 f"{side.upper()} without volume at the {end} end, expected dead plus line volume > 0")


def _hold_limits(c: dict[str, Any]) -> tuple[float, float, float, float]:
    """(F_min, F_max, p_L min, p_L max) a resting piston can hold with this supply."""
    from .physics.cylinder import piston_areas
    cy, s = c["cylinder"], c["supply"]
    a_a, a_b = (float(a) for a in piston_areas(cy.bore, cy.rod, cy.type == "symmetric"))
    if c["motor"] is not None:
        from .physics.motor import motor_displacement_per_radian
        a_a = a_b = float(motor_displacement_per_radian(c["motor"].displacement))
    alpha = a_b / a_a
    f_max = s.pressure * a_a - s.tank_pressure * a_b
    f_min = -(s.pressure * a_b - s.tank_pressure * a_a)
    return f_min, f_max, s.tank_pressure - alpha * s.pressure, s.pressure - alpha * s.tank_pressure


def _grid_point_path(base: str, src: tuple) -> str:
    return _join((base,) + src) if isinstance(src[0], str) else _join((base, src[0]))


def _check_grid(c: dict[str, Any], grid: dict[str, Any]) -> None:
    stroke = c["cylinder"].stroke
    pos, src = grid["positions"]
    ps = _spec("cylinder", "stroke")
    for x, s in zip(pos, src) if c["motor"] is None else ():   # a shaft angle has no ends
        if x < 0.0 or x > stroke:
            p = _grid_point_path("operating_grid.positions", s)
            raise ConfigError(p, f"{p}: {show(x, ps)} is outside the stroke, expected 0 ... {show(stroke, ps)} "
                                 "(cylinder.stroke)")
        if x == 0.0 or x == stroke:  # the trim (operating.py) needs the piston off its end stops
            p = _grid_point_path("operating_grid.positions", s)
            raise ConfigError(p, f"{p}: {show(x, ps)} is at a stroke end, expected 0 < x_p < {show(stroke, ps)} "
                                 "(a grid point needs the piston off its end stops)")
    f_min, f_max, pl_min, pl_max = _hold_limits(c)
    fs, prs = ParamSpec("", "N", 0.0, display="kN"), ParamSpec("", "Pa", 0.0, display="bar")
    force = c["load"].force if c["motor"] is None else c["motor"].load_torque
    env = c["environment"]
    for x, s in zip(pos, src) if env.stiffness > 0 and grid["load_pressures"] is None else ():
        f = (force if grid["load_forces"] is None else 0.0) + env.stiffness * (x - env.position)
        extra = [] if grid["load_forces"] is None else [f + g for g in grid["load_forces"][0]]
        for total in [f] if not extra else extra:
            if not f_min < total < f_max:
                p = _grid_point_path("operating_grid.positions", s)
                raise ConfigError(p, f"{p}: {show(x, ps)} presses the environment with "
                                     f"{show(env.stiffness * (x - env.position), fs)} (k_e (x_p - x_e)); with the "
                                     f"load that is {show(total, fs)}, which the supply cannot hold: expected "
                                     f"{show(f_min, fs)} < F < {show(f_max, fs)}")
    if not f_min < force < f_max:
        raise ConfigError("load.force", f"load.force: {show(force, fs)} cannot be held by the supply, expected "
                                        f"{show(f_min, fs)} < F < {show(f_max, fs)} (p_s A_A - p_T A_B and "
                                        "-(p_s A_B - p_T A_A))")
    if grid["load_forces"] is not None:
        for f, s in zip(*grid["load_forces"]):
            if not f_min < f < f_max:
                p = _grid_point_path("operating_grid.load_forces", s)
                raise ConfigError(p, f"{p}: {show(f, fs)} cannot be held by the supply, expected "
                                     f"{show(f_min, fs)} < F < {show(f_max, fs)}")
    if grid["load_pressures"] is not None:
        for pl, s in zip(*grid["load_pressures"]):
            if not pl_min < pl < pl_max:
                p = _grid_point_path("operating_grid.load_pressures", s)
                raise ConfigError(p, f"{p}: {show(pl, prs)} cannot be held by the supply, expected "
                                     f"{show(pl_min, prs)} < p_L < {show(pl_max, prs)} (p_T - alpha p_s ... "
                                     "p_s - alpha p_T)")
    n = len(pos) * (1 if grid["loads"] is None else len(grid["loads"][0]))
    if n > MAX_GRID_POINTS:
        raise ConfigError("operating_grid", f"operating_grid: {n} points, expected at most {MAX_GRID_POINTS}")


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


def _check_scenario_loop(i: int, s: dict[str, Any], loop: str, motor: bool) -> None:
    """A step scenario must step the loop's own reference (position, velocity, force or pressure)."""
    steps = ("step", "velocity_step", "speed_step", "force_step", "pressure_step", "ramp", "sine", "end_stop",
             "chirp")
    want = LOOP_STEP[loop]
    if loop == "velocity" and motor:
        want = "speed_step"
    if s["type"] in steps and s["type"] != want and not (loop == "position" and s["type"] in
                                                          ("ramp", "sine", "end_stop", "chirp") and not motor):
        p = f"verification.scenarios[{i}].type"
        raise ConfigError(p, f"{p}: {s['type']} does not fit a {loop} loop{' of a motor' if motor else ''}, "
                             f"expected {want} (or load_step, hold)")


def scenario_horizon(s: dict[str, Any], v_max: tuple[float, float] = (math.inf, math.inf),
                     rotary: bool = False) -> tuple[float, str]:
    """Longest time a verification scenario simulates [s], and what sets it.

    A given ``duration`` is the horizon. Without one, the workflow
    (:func:`servo_design.sim.scenarios.scenario_kwargs`) runs a step, reference
    step or load step for ``time`` plus the loop's step horizon, at most
    :data:`MAX_STEP_HORIZON_S`, and a position step at least twice its slew
    time at the no-load velocity ``v_max`` (extend, retract); a ramp, sine,
    hold or end stop for :data:`DEFAULT_SCENARIO_S`. ``rotary``: a motor
    (``v_max`` in rad/s).
    """
    if "duration" in s:
        return s["duration"], "its duration"
    t0 = s.get("time", 0.0)
    cap = f"time + up to MAX_STEP_HORIZON_S = {MAX_STEP_HORIZON_S:g} s"
    if s["type"] == "step":
        v = v_max[0] if s["size"] >= 0 else v_max[1]
        slew = 2.0 * abs(s["size"]) / v if v > 0 else math.inf
        if slew > MAX_STEP_HORIZON_S:
            speed = f"{v:.4g} rad/s" if rotary else f"{v * 1e3:.4g} mm/s"
            return t0 + slew, f"time + twice the slew time at the no-load velocity {speed}"
        return t0 + MAX_STEP_HORIZON_S, cap
    if s["type"] in ("load_step", "velocity_step", "speed_step", "force_step", "pressure_step"):
        return t0 + MAX_STEP_HORIZON_S, cap
    return DEFAULT_SCENARIO_S, f"the default duration {DEFAULT_SCENARIO_S:g} s"


def _check_scenario_samples(i: int, s: dict[str, Any], h: float, fig: dict[str, Any], warnings: list[str]) -> None:
    """The samples a scenario simulates, given or implied, against :data:`MAX_SIM_SAMPLES`.

    The simulator stores every controller sample and steps at least once per
    sample, so the count bounds both memory and time. A scenario without
    ``duration`` counts at its implied horizon (:func:`scenario_horizon`).
    """
    hs = DESIGN_PARAMS["sample_time"]
    for key in ("duration", "time"):
        if key in s and not s[key] / h <= MAX_SIM_SAMPLES:
            p = f"verification.scenarios[{i}].{key}"
            raise ConfigError(p, f"{p}: {s[key]:g} s is {s[key] / h:.3g} samples of design.sample_time = "
                                 f"{show(h, hs)}, expected at most {MAX_SIM_SAMPLES} samples (the "
                                 "simulator's step limit)")
    if "duration" in s:
        return
    t_end, why = scenario_horizon(s, (fig["v_max_extend"], fig["v_max_retract"]), bool(fig.get("is_motor")))
    p = f"verification.scenarios[{i}].duration"
    if not t_end / h <= MAX_SIM_SAMPLES:
        raise ConfigError(p, f"{p}: not given, so the run lasts up to {t_end:.4g} s ({why}), which is "
                             f"{t_end / h:.3g} samples of design.sample_time = {show(h, hs)}, expected at most "
                             f"{MAX_SIM_SAMPLES} samples (the simulator's step limit)")
    if s["type"] == "ramp" and s["velocity"] != 0:
        t_ramp = s.get("time", 0.0) + abs(s["distance"] / s["velocity"])
        if t_ramp > t_end:
            warnings.append(f"{p}: not given, so the run lasts {t_end:g} s, but the ramp ends at {t_ramp:.4g} s "
                            "(time + distance / velocity): it is cut short (give a duration)")


def _check_actuator_resolved(cfg: RunConfig, fig: dict[str, Any]) -> None:
    """A hydraulic natural frequency the model can compute (finite and > 0); else the actuator is degenerate."""
    f_lo, f_hi = fig["f_h_min_hz"], fig["f_h_max_hz"]
    if math.isfinite(f_lo) and math.isfinite(f_hi) and f_lo > 0.0:
        return
    c = cfg.components
    if c["motor"] is not None:
        key, size = "motor.displacement", f"{c['motor'].displacement:.3g} m^3"
    else:
        key, size = "cylinder.bore", f"{c['cylinder'].bore:.3g} m"
    raise ConfigError(key, f"{key}: {size} gives piston areas of {fig['area_a_m2']:.3g} m^2 and a hydraulic "
                           f"natural frequency of {f_lo:.3g} ... {f_hi:.3g} Hz, expected an actuator the model "
                           "can resolve (a finite natural frequency > 0)")


def _check_timing(cfg: RunConfig, warnings: list[str]) -> None:
    """Sample time against the demanded loop speed and the scenario lengths; valve against the bandwidth (warnings)."""
    d = cfg.design
    h, specs = d["sample_time"], d["specs"]
    hs = DESIGN_PARAMS["sample_time"]
    env = cfg.components["environment"]
    if (d["loop"] == "velocity" and cfg.components["motor"] is None and env.stiffness == 0
            and any(sc["type"] == "load_step" for sc in cfg.scenarios)):
        warnings.append("verification.scenarios: a velocity loop does not hold position; a load_step drifts the "
                        "piston and may run it into an end stop (shorten the run or start it mid-stroke)")
    if d["loop"] in ("force", "pressure") and env.stiffness == 0 and cfg.components["motor"] is None:
        warnings.append(f"design.loop: a {d['loop']} loop on a free mass (environment.stiffness = 0) holds no "
                        "force at rest and reaches almost no bandwidth; give the environment it presses on")
    fig = derived_figures(cfg)
    _check_actuator_resolved(cfg, fig)
    for i, s in enumerate(cfg.scenarios):
        _check_scenario_samples(i, s, h, fig, warnings)
    for key in ("bandwidth", "crossover"):
        f = specs[key]
        if f is not None and h > 1.0 / (10.0 * f):
            raise ConfigError("design.sample_time",
                              f"design.sample_time: {show(h, hs)} is too slow for design.specs.{key} = {f:g} Hz, "
                              f"expected <= {show(1.0 / (10.0 * f), hs)} (10 samples per period)")
    f_h_min, f_h_max = fig["f_h_min_hz"], fig["f_h_max_hz"]
    if h > 1.0 / (5.0 * f_h_max):
        warnings.append(f"design.sample_time: {show(h, hs)} samples the hydraulic resonance (up to {f_h_max:.3g} Hz) "
                        "fewer than 5 times per period; the discrete design may miss it")
    valve = cfg.components["valve"]
    f_b = specs["bandwidth"] or specs["crossover"]
    if f_b is not None:
        if valve.natural_frequency < 3.0 * f_b:
            warnings.append(f"valve.natural_frequency: {valve.natural_frequency:g} Hz is below 3 x the requested "
                            f"bandwidth {f_b:g} Hz; the valve will limit the loop (valve too small)")
        if f_b > f_h_min / 3.0:
            warnings.append(f"design.specs.bandwidth: {f_b:g} Hz is above a third of the lowest hydraulic natural "
                            f"frequency {f_h_min:.3g} Hz; expect to need state feedback (or not to reach it)")
        steps = [abs(s["size"]) for s in cfg.scenarios if s["type"] == "step"]
        if steps:
            need = 2.0 * math.pi * f_b * max(steps)
            if fig["v_max_extend"] < need:
                q_n = show(valve.rated_flow, _spec("valve", "rated_flow"))
                warnings.append(f"valve.rated_flow: {q_n} moves the piston at most {fig['v_max_extend'] * 1e3:.0f} "
                                f"mm/s, a {max(steps) * 1e3:g} mm step at "
                                f"{f_b:g} Hz bandwidth needs {need * 1e3:.0f} mm/s: the valve saturates "
                                "(too small for the requested bandwidth)")
    for side, r in fig["line_rule"]["lines"].items():
        if r["length_m"] > r["limit_m"] and not r["distributed"]:
            warnings.append(f"lines.{side}.length: {r['length_m']:g} m is longer than c/(10 f_max) = "
                            f"{r['limit_m']:.3g} m (f_max = {fig['f_max_hz']:.3g} Hz) but modelled lumped: line "
                            f"dynamics are not negligible (set lines.{side}.model: auto or distributed)")


#: fluid.bulk_modulus keys -> the bulk-modulus models that read them (Fluid.bulk_modulus_args).
BULK_KEY_MODELS = {"value": ("constant", "air"), "E_max": ("lee", "hoffmann"), "a1": ("lee",), "a2": ("lee",),
                   "a3": ("lee",), "p_max": ("lee",), "air_fraction": ("air",), "reference_pressure": ("air",),
                   "polytropic_exponent": ("air",)}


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


def derived_figures(cfg: RunConfig, n: int = 201) -> dict[str, Any]:
    """Areas, alpha, edge coefficients, omega_h over the stroke, pipeline rule per line [SI].

    omega_h is evaluated at rest along the stroke with the load force of
    ``load.force``: ``p_B = (p_s + p_T - p_L)/(1 + alpha)``, ``p_A = p_L + alpha p_B``
    (a critically lapped valve at null). ``f_max`` of the pipeline rule
    (eq. 4.3.19, ``l < c/(10 f_max)``) is the larger of the highest hydraulic
    natural frequency and the valve's natural frequency.
    """
    if "derived" in cfg._extra:
        return cfg._extra["derived"]
    plant = cfg.build_plant()
    a_a, a_b = plant.areas
    alpha = plant.area_ratio
    p_s, p_t = plant.supply_pressure, plant.supply.tank_pressure
    p_l = plant.load.force / a_a              # (a motor's load torque: the plant puts it there)
    p_b = (p_s + p_t - p_l) / (1.0 + alpha)
    p_a = p_l + alpha * p_b
    x = np.zeros((1 if plant.is_motor else n, 6))
    x[:, 0] = 0.0 if plant.is_motor else np.linspace(0.0, plant.cylinder.stroke, n)
    x[:, 2], x[:, 3] = p_a, p_b
    f_h = np.asarray(plant.natural_frequency(x)) / (2.0 * np.pi)
    i_min = int(np.argmin(f_h))
    rule = plant.line_rule
    v = plant.valve
    from .physics.valve import no_load_velocity
    v_ext = float(no_load_velocity(v.rated_flow, v.rated_pressure_drop, a_a, alpha, p_s, p_t, True))
    v_ret = float(no_load_velocity(v.rated_flow, v.rated_pressure_drop, a_a, alpha, p_s, p_t, False))
    pu = plant.power_unit
    out = {
        "area_a_m2": a_a, "area_b_m2": a_b, "alpha": alpha, "edge_coefficients": list(plant.edge_coefficients),
        "base_volumes_m3": list(plant.base_volumes), "line_volumes_m3": list(plant.line_volumes),
        "p_A_rest_pa": p_a, "p_B_rest_pa": p_b,
        "f_h_min_hz": float(f_h[i_min]), "f_h_min_position_m": float(x[i_min, 0]), "f_h_max_hz": float(f_h.max()),
        "f_h_max_position_m": float(x[int(np.argmax(f_h)), 0]),
        "wave_speed_m_s": rule["wave_speed_m_s"], "f_max_hz": rule["f_max_hz"],
        "line_a_limit_m": rule["lines"]["a"]["limit_m"], "line_b_limit_m": rule["lines"]["b"]["limit_m"],
        "line_rule": rule, "n_states": plant.n_states, "is_motor": plant.is_motor,
        "power_unit": None if pu.type == "ideal" else (
            f"{pu.type.replace('_', ' ')}: supply pressure with nothing drawn {p_s / 1e5:.4g} bar"
            + (f", accumulator {pu.accumulator_volume * 1e3:.3g} l pre-charged to "
               f"{pu.accumulator_precharge / 1e5:.4g} bar" if pu.accumulator_volume > 0 else "")),
        "v_max_extend": v_ext, "v_max_retract": v_ret,
        "force_limits_n": list(_hold_limits(cfg.components)[:2]),
    }
    cfg._extra["derived"] = out
    return out


def parse_config(data: Any, *, source: str = "config", sha256: str = "") -> RunConfig:
    """Validate a config already read from YAML (a dict) into a :class:`RunConfig`.

    Raises
    ------
    ConfigError
        The first problem found, as one line.
    """
    if not isinstance(data, dict):
        raise ConfigError("", f"{source}: the top level is {type(data).__name__}, expected a mapping of sections "
                              "(name, supply, valve, cylinder, load, ...)")
    try:
        m = RunConfigModel.model_validate(data)
    except ValidationError as err:
        raise _first_error(err) from None
    components, extra = _resolve_components(m)
    extra["sweep"] = m.sweep
    extra["simulation"] = _resolve_simulation(m, components)
    extra["identification"] = _resolve_identification(m)
    _check_volumes(components)
    grid = _resolve_grid(m, components)
    warnings: list[str] = []
    _check_grid(components, grid)
    design = _design(m)
    from .config_given import resolve_given
    design["controllers"], given, shas = resolve_given(design["controllers"], design,
                                                       components["motor"] is not None, source)
    extra["given_controllers"] = given
    if shas:   # the files a config names are part of it (sweep --resume, the report's provenance)
        sha256 = hashlib.sha256(" ".join([sha256] + shas).encode()).hexdigest()
    scen = m.verification.scenarios or [_default_step(design["loop"], components)]
    for i, s in enumerate(scen):
        _check_scenario_loop(i, s, design["loop"], components["motor"] is not None)
        _check_scenario_stroke(i, s, components)
    sensor = {k: (getattr(m.verification.sensor, k) if getattr(m.verification.sensor, k) is not None
                  else SENSOR_PARAMS[k].default) for k in SENSOR_PARAMS}
    sensor["seed"] = m.verification.sensor.seed if m.verification.sensor.seed is not None else 0
    pos = grid["positions"][0]
    lp = None if grid["load_pressures"] is None else grid["load_pressures"][0]
    lf = None if grid["load_forces"] is None else grid["load_forces"][0]
    shape = (len(pos), 1 if grid["loads"] is None else len(grid["loads"][0]))
    detail, mode = _resolve_detail(m.report.detail_points, shape)
    cfg = RunConfig(name=m.name, description=m.description or "", components=components, grid_positions=pos,
                    grid_load_pressures=lp, grid_load_forces=lf, design=design, controllers=design["controllers"],
                    scenarios=[dict(s) for s in scen], sensor=sensor,
                    report_formats=list(m.report.formats or list(FORMATS)), detail_pairs=detail,
                    detail_points_mode=mode, config_sha256=sha256, source=source, warnings=warnings,
                    _extra=extra)
    try:
        cfg.build_plant()
    except ValueError as e:
        raise ConfigError("", f"{source}: {e}") from None
    _check_timing(cfg, warnings)
    warnings += _inert_keys(m, cfg)
    try:  # the design layer's own checks of the specs, so a bad spec is a config error (exit 2)
        cfg.design_specs()
    except ImportError:
        pass
    except ValueError as e:
        raise ConfigError("design", f"design: {e}") from None
    return cfg


def decode_config(raw: bytes, source: str = "config") -> str:
    """Config bytes -> text: at most :data:`MAX_BYTES`, strict UTF-8 (as ``run``, ``check`` and ``sweep`` read)."""
    if len(raw) > MAX_BYTES:
        size = f"more than {MAX_BYTES / 1e6:g} MB" if len(raw) == MAX_BYTES + 1 else f"{len(raw) / 1e6:.1f} MB"
        raise ConfigError("", f"{source}: file is {size}, expected at most {MAX_BYTES / 1e6:g} MB")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError("", f"{source}: not UTF-8 text (byte {e.start})") from None


def load_config_text(text: str | bytes, source: str = "config") -> RunConfig:
    """Validate YAML text (or bytes) into a :class:`RunConfig`."""
    raw = text.encode("utf-8", "surrogatepass") if isinstance(text, str) else text
    data = read_yaml(decode_config(raw, source), source)
    return parse_config(data, source=source, sha256=hashlib.sha256(raw).hexdigest())


def read_config_bytes(path: str | Path) -> bytes:
    """The bytes of a config file, reading at most :data:`MAX_BYTES` + 1 (an endless ``/dev/zero`` stops there).

    Raises
    ------
    ConfigError
        The file is larger than :data:`MAX_BYTES`, a folder, or unreadable.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_BYTES:
            raise ConfigError("", f"{p}: file is {size / 1e6:.1f} MB, expected at most {MAX_BYTES / 1e6:g} MB")
        with p.open("rb") as fh:
            raw = fh.read(MAX_BYTES + 1)
    except ConfigError:
        raise
    except IsADirectoryError:
        raise ConfigError("", f"{p}: is a directory, expected a YAML file") from None
    except OSError as e:
        raise ConfigError("", f"{p}: cannot read the file ({e.strerror or e})") from None
    if len(raw) > MAX_BYTES:
        raise ConfigError("", f"{p}: file is more than {MAX_BYTES / 1e6:g} MB, expected at most "
                              f"{MAX_BYTES / 1e6:g} MB")
    return raw


def load_config(path: str | Path) -> RunConfig:
    """Read, validate and resolve a YAML config file.

    Parameters
    ----------
    path : str or Path
        The config file (at most :data:`MAX_BYTES`).

    Returns
    -------
    RunConfig

    Raises
    ------
    ConfigError
        One line naming the key path, the value and what was expected.
    """
    return load_config_text(read_config_bytes(path), str(Path(path)))
