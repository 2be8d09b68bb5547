"""servo-design: a control-design workbench for electro-hydraulic servo systems.

The public API is the pipeline, one name per stage (docs/api.md)::

    cfg = load_config("axis.yaml")               # or parse_config(dict)
    plant = cfg.build_plant()                    # HydraulicServoPlant; plant.to_iosystem()
    op = trim(plant, 0.25, p_L=0.0)              # operating point
    lin = linearize(plant, op, outputs=("x_p", "p_A", "p_B"))   # LinearModel; lin.ss(scaled=True)
    grid = linearize_grid(plant, positions, load_pressures=...)  # LinearGrid; grid.ss(i, j, scaled=True)
    gd = design_grid(grid, cfg.design_specs(), ["pid"])          # one point alone, as the grid: design_point
    gd = given_grid(grid, cfg.design_specs(), GivenPID("site", {"Kp": 40.0}))   # or a controller of your own
    ctrl = schedule(gd, "pid")                   # DiscreteController (the sampled, scheduled law)
    sim = simulate(plant, ctrl, make_scenario("step", size=5e-3, x0=0.25))
    result = compute(cfg)                        # the whole run as `servo-design run` does it, no files
    write_outputs(result, "reports/axis")        # the report folder, crash-safe

Names are imported on first use, so ``import servo_design`` stays light.
"""
from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: Public name -> module that defines it (relative to the package).
_EXPORTS = {
    "load_config": ".config", "parse_config": ".config", "RunConfig": ".config", "ConfigError": ".config",
    "HydraulicServoPlant": ".plant",
    "trim": ".operating", "OperatingPointResult": ".operating",
    "linearize": ".linearization", "linearize_grid": ".linearization", "LinearModel": ".linearization",
    "LinearGrid": ".linearization", "SIGNAL_UNITS": ".linearization",
    "DesignSpecs": ".design", "Design": ".design", "design_pid": ".design", "design_lqi": ".design",
    "design_lqr": ".design", "design_state_feedback": ".design", "design_grid": ".design", "design_point": ".design",
    "GridDesign": ".design", "schedule": ".design", "check_between_points": ".design",
    "corner_grids": ".analysis.robust",
    "GivenPID": ".design.given", "GivenStateSpace": ".design.given", "given_grid": ".design.given",
    "DiscreteController": ".controller", "open_loop": ".controller",
    "scheduled_iosystem": ".design.iosystem", "ScheduledIOSystem": ".design.iosystem",
    "read_signals": ".datafiles", "write_signals": ".datafiles",
    "simulate": ".sim.closed_loop", "Sensor": ".sim.closed_loop", "SimulationResult": ".sim.result",
    "make_scenario": ".sim.scenarios", "Scenario": ".sim.scenarios",
    "compute": ".workflow", "RunResult": ".results", "write_outputs": ".outputs.write",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'servo_design' has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
