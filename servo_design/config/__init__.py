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

The package follows that path, a step a module; every name is re-exported here,
so ``from servo_design.config import ...`` reads as before the split:

- ``base``: Limits of what a config may hold, and the error types of the config layer.
- ``quantities``: Quantities with units: config values -> SI floats, SI floats -> display text.
- ``reading``: Reading a config file: bytes, text and YAML.
- ``declarations``: Declarations of the keys that are not component parameters.
- ``schema``: The schema of a config file.
- ``resolve``: Resolution of a validated schema model into SI values.
- ``derived``: Derived figures of a resolved config.
- ``checks``: Cross-field checks of a resolved config.
- ``inert``: Warnings for keys a user set that the chosen models do not read.
- ``run_config``: The resolved run configuration, :class:`RunConfig`.
- ``parse``: Entry points: a config file, text or mapping -> RunConfig.
- ``given``: given controllers in ``design.controllers``, and ``design.valve_command``.
"""
from ..components import ParamSpec
from .base import (ConfigError, DEFAULT_SCENARIO_S, MAX_AXIS_POINTS, MAX_BYTES, MAX_DEPTH, MAX_GRID_POINTS, MAX_NODES,
                   MAX_SIM_SAMPLES, MAX_STEP_HORIZON_S, MAX_STRING, _Problem, _join)
from .quantities import (_ANGLES, _KIND, _NUMBER, _bound_text, _converted, _did_you_mean, _example, _raw, _units_of,
                         _validator, convert_param, expected, parse_quantity, show)
from .reading import _check_nodes, decode_config, read_config_bytes, read_yaml
from .declarations import (BULK_KEYS, BULK_KEY_MODELS, CONTROLLERS, DESIGN_PARAMS, FLUID_KEYS, FORMATS,
                           IDENTIFICATION_NOISE, IDENTIFICATION_PARAMS, IDENTIFICATION_WEIGHTS, ID_SIGNALS,
                           INTERVAL_METHODS, LINE_SIDES, LOOPS, LOOP_FEEDBACK, LOOP_SIGNALS, LOOP_STEP, MEASURED,
                           PLANT_SECTIONS, REQUIRED, ROBUSTNESS_PARAMS, SCENARIOS, SENSOR_PARAMS, SIMULATION_INITIAL,
                           SPEC_PARAMS, _DUR, _POS, _T0)
from .schema import (RunConfigModel, _SCHEMA, _Section, _axis, _build_schema, _choice, _component_model, _delay,
                     _detail_points, _id_parameters, _identification_model, _list_of, _measured, _param_fields,
                     _scenario, _section, _seed, _simulation_model, _spec, _string, _sub, _v, param_spec,
                     plant_key_spec, schema_rows)
from .resolve import (_build, _default_step, _design, _given, _line_defaults, _plain, _resolve_components,
                      _resolve_detail, _resolve_grid, _resolve_identification, _resolve_simulation)
from .derived import _hold_limits, derived_figures
from .checks import (_check_actuator_resolved, _check_edges, _check_grid, _check_scenario_loop,
                     _check_scenario_samples, _check_scenario_stroke, _check_timing, _check_volumes, _grid_point_path,
                     scenario_horizon)
from .inert import _inert, _inert_keys, _inert_line, _inert_power_unit, _shown
from .run_config import RunConfig
from .parse import _first_error, load_config, load_config_text, parse_config, parse_scenario

#: Every name of the package, private ones too: importable from servo_design.config as before the split.
__all__ = ["ParamSpec", "ConfigError", "DEFAULT_SCENARIO_S", "MAX_AXIS_POINTS", "MAX_BYTES", "MAX_DEPTH",
           "MAX_GRID_POINTS", "MAX_NODES", "MAX_SIM_SAMPLES", "MAX_STEP_HORIZON_S", "MAX_STRING", "_Problem",
           "_join", "_ANGLES", "_KIND", "_NUMBER", "_bound_text", "_converted", "_did_you_mean", "_example",
           "_raw", "_units_of", "_validator", "convert_param", "expected", "parse_quantity", "show",
           "_check_nodes", "decode_config", "read_config_bytes", "read_yaml", "BULK_KEYS", "BULK_KEY_MODELS",
           "CONTROLLERS", "DESIGN_PARAMS", "FLUID_KEYS", "FORMATS", "IDENTIFICATION_NOISE",
           "IDENTIFICATION_PARAMS", "IDENTIFICATION_WEIGHTS", "ID_SIGNALS", "INTERVAL_METHODS", "LINE_SIDES",
           "LOOPS", "LOOP_FEEDBACK", "LOOP_SIGNALS", "LOOP_STEP", "MEASURED", "PLANT_SECTIONS", "REQUIRED",
           "ROBUSTNESS_PARAMS", "SCENARIOS", "SENSOR_PARAMS", "SIMULATION_INITIAL", "SPEC_PARAMS", "_DUR", "_POS",
           "_T0", "RunConfigModel", "_SCHEMA", "_Section", "_axis", "_build_schema", "_choice", "_component_model",
           "_delay", "_detail_points", "_id_parameters", "_identification_model", "_list_of", "_measured",
           "_param_fields", "_scenario", "_section", "_seed", "_simulation_model", "_spec", "_string", "_sub",
           "_v", "param_spec", "plant_key_spec", "schema_rows", "_build", "_default_step", "_design", "_given",
           "_line_defaults", "_plain", "_resolve_components", "_resolve_detail", "_resolve_grid",
           "_resolve_identification", "_resolve_simulation", "_hold_limits", "derived_figures",
           "_check_actuator_resolved", "_check_edges", "_check_grid", "_check_scenario_loop",
           "_check_scenario_samples", "_check_scenario_stroke", "_check_timing", "_check_volumes",
           "_grid_point_path", "scenario_horizon", "_inert", "_inert_keys", "_inert_line", "_inert_power_unit",
           "_shown", "RunConfig", "_first_error", "load_config", "load_config_text", "parse_config",
           "parse_scenario"]
