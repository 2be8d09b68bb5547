"""Quantities with units: config values -> SI floats, SI floats -> display text.

The one place that parses units (through the pint registry of servo_design.units).
"""
from __future__ import annotations

import difflib
import functools
import math
import re
from typing import Any, Callable

from pydantic import BeforeValidator

from ..components import ParamSpec
from ..units import Q_
from .base import _Problem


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
