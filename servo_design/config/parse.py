"""Entry points: a config file, text or mapping -> RunConfig.

Parse, resolve and check in order; one scenario entry given on the command line (parse_scenario).
"""
from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from ..components import ParamSpec
from .base import ConfigError, _Problem, _join
from .checks import _check_grid, _check_scenario_loop, _check_scenario_stroke, _check_timing, _check_volumes
from .declarations import FORMATS, SENSOR_PARAMS
from .inert import _inert_keys
from .quantities import _example, expected
from .reading import decode_config, read_config_bytes, read_yaml
from .resolve import (_default_step, _design, _resolve_components, _resolve_detail, _resolve_grid,
                      _resolve_identification, _resolve_simulation)
from .run_config import RunConfig
from .stated import stated_paths
from .schema import RunConfigModel, _SCHEMA, _scenario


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
    extra["stated"] = stated_paths(data)   # which values the file stated (the report lists the rest)
    extra["simulation"] = _resolve_simulation(m, components)
    extra["identification"] = _resolve_identification(m)
    _check_volumes(components)
    grid = _resolve_grid(m, components)
    warnings: list[str] = []
    _check_grid(components, grid)
    design = _design(m)
    from .given import resolve_given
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
                    detail_cap=m.report.detail_cap or 8, _extra=extra)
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


def load_config_text(text: str | bytes, source: str = "config") -> RunConfig:
    """Validate YAML text (or bytes) into a :class:`RunConfig`."""
    raw = text.encode("utf-8", "surrogatepass") if isinstance(text, str) else text
    data = read_yaml(decode_config(raw, source), source)
    return parse_config(data, source=source, sha256=hashlib.sha256(raw).hexdigest())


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
