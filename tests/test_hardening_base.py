"""Shared helpers of the hardening tests (no tests here): a small valid config and a strict JSON reader.

The base config is written out here (not taken from the bundled examples, which
other work changes): a 63/36 x 500 mm cylinder, 40 l/min valve at 35 bar per
land, 210 bar supply, 500 kg; one grid point, one PID, one 5 mm step, HTML only,
so that one real run takes a few seconds.
"""
from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import yaml

BASE_YAML = """\
name: hardening
description: small config of the hardening tests
supply: {pressure: 210 bar, tank_pressure: 1 bar}
valve: {rated_flow: 40 l/min, rated_pressure_drop: 35 bar, natural_frequency: 80 Hz, damping: 0.7}
cylinder: {bore: 63 mm, rod: 36 mm, stroke: 500 mm, dead_volume_a: 0.2 l, dead_volume_b: 0.2 l}
lines:
  a: {length: 0.5 m, diameter: 10 mm}
  b: {length: 0.5 m, diameter: 10 mm}
load: {mass: 500 kg}
operating_grid:
  positions: [250 mm]
design:
  controllers: [pid]
  specs: {bandwidth: 8 Hz}
verification:
  scenarios:
    - {type: step, size: 5 mm}
report:
  formats: [html]
  detail_points: all
"""
BASE = yaml.safe_load(BASE_YAML)
DELETE = object()

# hand-worked figures of the base (independent of the code under test)
P_S, P_T = 210e5, 1e5
A_A = math.pi / 4 * 0.063 ** 2                       # 3.11725e-3 m^2
A_B = A_A - math.pi / 4 * 0.036 ** 2                 # 2.09937e-3 m^2
Q_N = 40e-3 / 60                                     # 6.6667e-4 m^3/s per land at 35 bar
ALPHA = A_B / A_A                                    # 0.67347
# no-load, frictionless steady flow balance (equal edges Q = Q_N sqrt(dp/dp_N), A_A p_A = A_B p_B):
# extending p_s - p_A = (p_s - alpha p_T)/(1 + alpha^3); retracting p_A - p_T = (alpha p_s - p_T)/(1 + alpha^3)
V_MAX_EXTEND = Q_N * math.sqrt((P_S - ALPHA * P_T) / (1 + ALPHA ** 3) / 35e5) / A_A   # 0.4578 m/s
V_MAX_RETRACT = Q_N * math.sqrt((ALPHA * P_S - P_T) / (1 + ALPHA ** 3) / 35e5) / A_A  # 0.3749 m/s


def mutated(changes: dict, base: dict = BASE) -> dict:
    """``base`` with ``{"a.b.c": value}`` set (or deleted with DELETE)."""
    d = copy.deepcopy(base)
    for path, value in changes.items():
        keys = path.split(".")
        t = d
        for k in keys[:-1]:
            t = t.setdefault(k, {})
        if value is DELETE:
            del t[keys[-1]]
        else:
            t[keys[-1]] = value
    return d


def write_config(folder: Path, changes: dict | None = None, name: str = "cfg.yaml") -> Path:
    f = Path(folder) / name
    f.write_text(yaml.safe_dump(mutated(changes or {}), sort_keys=False))
    return f


def _reject_constant(text: str):
    raise ValueError(f"non-finite JSON constant {text}")


def strict_json(text: str):
    """``json.loads`` that refuses NaN, Infinity and -Infinity."""
    return json.loads(text, parse_constant=_reject_constant)


def all_numbers_finite(obj) -> bool:
    if isinstance(obj, dict):
        return all(all_numbers_finite(v) for v in obj.values())
    if isinstance(obj, list):
        return all(all_numbers_finite(v) for v in obj)
    if isinstance(obj, float):
        return math.isfinite(obj)
    return True
