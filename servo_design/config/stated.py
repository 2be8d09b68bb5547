"""Which resolved values the config file stated, and which came from defaults.

The report lists the values nobody wrote down (default lines, the oil mass in
the moving mass, friction, the bulk-modulus model, spec defaults, ...), so
nothing hidden shapes the design. A value counts as stated when the file
names its key path, a key below it (``operating_grid.positions.start``) or a
key above it (``fluid.bulk_modulus: 1.6 GPa`` states the whole bulk-modulus
block). Values a named oil or valve preset filled in are listed with that
source. Values the chosen models do not read are left out, by the same rules
as the inert-key warnings (:mod:`servo_design.config.inert`).
"""
from __future__ import annotations

from typing import Any, Iterator, TYPE_CHECKING

from .declarations import BULK_KEY_MODELS, BULK_KEYS, FLUID_KEYS
from .inert import _shown
from .schema import param_spec

if TYPE_CHECKING:
    from .run_config import RunConfig

#: Descriptions of the unstated values that are not declared parameters.
_DESCRIPTIONS = {"design.computation_delay": "Computation delay of the controller [samples]",
                 "design.controllers": "Controllers designed and compared",
                 "operating_grid.positions": "Grid positions: 5 from 10 % to 90 % of the stroke",
                 "verification.scenarios": "Nonlinear verification scenarios",
                 "verification.sensor.seed": "Seed of the sensor noise"}

#: Top-level sections whose defaults shape the design and its verdict (report and provenance are left out).
SECTIONS = ("fluid", "supply", "valve", "cylinder", "lines", "load", "motor", "friction", "options", "environment",
            "power_unit", "operating_grid", "design", "verification")


def stated_paths(data: Any, prefix: str = "") -> set[str]:
    """Dotted key paths of every leaf the YAML mapping ``data`` holds (a list is one leaf)."""
    out: set[str] = set()
    if isinstance(data, dict) and data:
        for k, v in data.items():
            path = f"{prefix}.{k}" if prefix else str(k)
            out |= stated_paths(v, path) or {path}
    elif prefix:
        out.add(prefix)
    return out


def _leaves(d: dict, prefix: str = "") -> Iterator[tuple[str, Any]]:
    for k, v in d.items():
        path = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            yield from _leaves(v, path)
        else:
            yield path, v


def _is_stated(path: str, stated: set[str]) -> bool:
    parts = path.split(".")
    if any(".".join(parts[:i]) in stated for i in range(1, len(parts) + 1)):
        return True
    return any(s.startswith(path + ".") for s in stated)


def _unused(path: str, cfg: RunConfig) -> bool:
    """True for a value the chosen models do not read (the inert-key rules, applied to defaults)."""
    c = cfg.components
    sec, _, rest = path.partition(".")
    motor = c["motor"] is not None
    if sec in ("cylinder", "load", "friction") and motor or sec == "motor" and not motor:
        return True
    if path == "options.include_oil_mass" and motor or path == "valve.preset":
        return True
    if path == "operating_grid.positions":          # a motor's linearization does not depend on its angle
        return motor
    if path == "verification.sensor.seed":           # no noise: the seed draws nothing
        return not any(v for k, v in cfg.sensor.items() if k != "seed")
    if sec == "fluid" and rest.startswith("bulk_modulus."):
        models = BULK_KEY_MODELS.get(rest.split(".", 1)[1])
        return bool(models) and c["fluid"].bulk_modulus_model not in models
    if path == "valve.hysteresis_smoothing":
        return c["valve"].hysteresis == 0
    if path == "friction.stribeck_velocity":
        return c["friction"].static == 0
    if sec == "environment" and rest != "stiffness":
        return c["environment"].stiffness == 0 and (rest == "position" or c["environment"].damping == 0)
    if sec == "power_unit" and rest != "type":
        pu = c["power_unit"]
        return (pu.type == "ideal" or rest == "compensator_band" and pu.type != "compensated_pump"
                or rest in ("accumulator_precharge", "polytropic_exponent") and pu.accumulator_volume == 0)
    if sec == "lines":
        side, key = rest.split(".", 1)
        line = c[f"line_{side}"]
        if line.length == 0:
            return key != "length"
        if key in ("segments", "friction"):
            return not cfg.derived()["line_rule"]["lines"][side]["distributed"]
    return False


def _source(path: str, cfg: RunConfig) -> str:
    """Where an unstated value came from: a named oil, a valve preset, or the declared default."""
    from .. import components as comp
    sec, _, key = path.partition(".")
    oil, preset = cfg._extra.get("oil"), cfg._extra.get("preset")
    if sec == "fluid" and oil is not None:
        attr = BULK_KEYS.get(key.split(".", 1)[1]) if key.startswith("bulk_modulus.") else FLUID_KEYS.get(key)
        if attr in comp.OILS.get(oil, {}):
            return f"oil {oil}"
    if sec == "valve" and preset is not None and key in comp.VALVES.get(preset, {}):
        return f"valve preset {preset}"
    return "default"


def unstated_values(cfg: RunConfig) -> list[dict[str, Any]]:
    """The resolved values the config did not state and the models read.

    Returns
    -------
    list of dict
        ``{"path", "value" (SI, JSON-ready), "shown" (value with its display unit),
        "description", "source" ("default", "oil ...", "valve preset ...")}`` in config order.
    """
    stated = cfg._extra.get("stated")
    if stated is None:          # a RunConfig built without its file (tests): nothing is known to be stated
        stated = set()
    params = cfg.resolved_parameters()
    out = []
    for sec in SECTIONS:
        block = params.get(sec)
        if not isinstance(block, dict):
            continue
        for path, value in _leaves(block, sec):
            if value is None or _is_stated(path, stated) or _unused(path, cfg):
                continue
            if path in ("design.controllers", "verification.scenarios"):
                shown = ", ".join(str(v) if not isinstance(v, dict) else v.get("type", "?") for v in value)
            elif path == "operating_grid.positions":
                shown = ", ".join(f"{1e3 * v:.4g}" for v in value) + " mm"
            elif isinstance(value, list):
                shown = ", ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in value)
            else:
                shown = _shown(path, value)
            spec = param_spec(path)
            out.append({"path": path, "value": value, "shown": shown, "source": _source(path, cfg),
                        "description": spec.description if spec is not None else _DESCRIPTIONS.get(path, "")})
    return out


__all__ = ["SECTIONS", "stated_paths", "unstated_values"]
