"""``servo-design simulate``: one nonlinear run of a given valve command or reference, written out.

Three inputs (docs/simulate.md):

- ``--command FILE.csv``: open loop. Columns ``t [s]``, ``u_v [-]``, optional
  ``F_ext``. The command is applied as :func:`servo_design.controller.open_loop`
  applies it: linear between rows, sampled at ``design.sample_time``, held
  (ZOH), saturated at ``design.specs.valve_command_limit``.
- ``--reference FILE.csv``: columns ``t [s]``, ``r [unit of the loop]``,
  optional ``F_ext``, followed by a controller of ``design.controllers``.
- ``--profile ENTRY``: one ``verification.scenarios`` entry, e.g.
  ``{type: step, size: 5 mm}``, followed likewise.

The controller is designed and scheduled exactly as ``servo-design run`` does
it (:func:`servo_design.stages.scheduled_controller`) and run by
:func:`servo_design.sim.closed_loop.simulate`, so the numbers are those of
the API. ``F_ext`` in a file is the whole external force (it replaces
``load.force`` over the run; without the column ``load.force`` acts).

The start: the trimmed rest state at the first reference value (a position
loop), or at ``simulation.initial.x_p`` / mid-stroke (open loop and the other
loops), under the force at t = 0; ``simulation.initial.p_A`` and ``p_B``
replace the trimmed chamber pressures. A ``--profile`` entry's own
``position`` comes first.

Outputs (:func:`write_simulation`, crash-safe through :func:`servo_design.outputs.atomic_folder`):
``trajectory.csv`` (SI, units in the header, floats in ``repr``), PNG figures
and ``report.html``.
"""
from __future__ import annotations

import math
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .config import DESIGN_PARAMS, MAX_SIM_SAMPLES, ConfigError, RunConfig, parse_scenario, read_yaml, show
from .datafiles import DataFileError, read_signals, write_signals
from .sim.scenarios import SIGNAL_DISPLAY

#: SI unit of the reference per controlled signal: (cylinder, motor).
REFERENCE_UNITS = {"x_p": ("m", "rad"), "v_p": ("m/s", "rad/s"), "F_L": ("N", "N*m"), "p_L": ("Pa", "Pa"),
                   "u_v": ("", "")}
#: Display unit and factor from SI per signal: (cylinder, motor).
DISPLAY = SIGNAL_DISPLAY
#: Figure files, in page order.
FIGURES = ("position.png", "valve.png", "pressures.png", "following_error.png")


@dataclass
class SimulationInputs:
    """A checked ``simulate`` request, before any design work.

    Attributes
    ----------
    kind : {"command", "reference", "profile"}
    source : str
        The file, or the profile entry as given (for the page).
    scenario : Scenario
        What the simulator runs (SI).
    method : str or None
        The controller of ``design.controllers``; None for open loop.
    signal : str
        The reference's signal: the loop's ``x_p``, ``v_p``, ``F_L``, ``p_L``, or ``u_v`` (open loop).
    x0 : ndarray or None
        The initial state when ``simulation.initial`` sets pressures; None: the simulator's trimmed rest.
    """

    kind: str
    source: str
    scenario: Any
    method: str | None
    signal: str
    x0: np.ndarray | None = None


@dataclass
class SimulationRun:
    """One finished ``simulate`` run: the inputs, the :class:`~servo_design.sim.result.SimulationResult`, figures."""

    name: str
    config: str
    inputs: SimulationInputs
    result: Any
    state_names: tuple
    state_units: tuple
    is_motor: bool
    following_error: dict | None
    warnings: list[str] = field(default_factory=list)


# =============================================================================
# inputs
# =============================================================================
def reference_unit(signal: str, motor: bool = False) -> str:
    """SI unit of a reference in ``signal`` (``""`` for the dimensionless valve command)."""
    return REFERENCE_UNITS[signal][1 if motor else 0]


def _start(cfg: RunConfig) -> float | None:
    """``simulation.initial.x_p``, else None (the scenario's own rule: first position value or mid-stroke)."""
    return cfg.simulation["initial"]["x_p"]


def _check_samples(path: str, t_end: float, cfg: RunConfig) -> None:
    h = cfg.design["sample_time"]
    if t_end / h > MAX_SIM_SAMPLES:
        raise DataFileError(path, f"{path}: column t: the last time {t_end:g} s is {t_end / h:.3g} samples of "
                                  f"design.sample_time = {show(h, DESIGN_PARAMS['sample_time'])}, expected at most "
                                  f"{MAX_SIM_SAMPLES} samples (the simulator's step limit)")


def _sampled(path: str, column: str, signal: str, cfg: RunConfig, plant):
    """A SampledScenario from a CSV with ``t``, ``column`` (in the unit of ``signal``) and optional ``F_ext``."""
    from .sim.scenarios import make_scenario
    motor = plant.is_motor
    d = read_signals(path, {"t": "s", column: reference_unit(signal, motor)}, {"F_ext": "N*m" if motor else "N"})
    t = d["t"]
    _check_samples(path, float(t[-1]), cfg)
    forces = None if "F_ext" not in d else tuple((d["F_ext"] - plant.load.force).tolist())
    return make_scenario("sampled", times=tuple(t.tolist()), values=tuple(d[column].tolist()), forces=forces,
                         signal=signal, duration=float(t[-1]), start=_start(cfg))


def _profile(text: str, cfg: RunConfig, plant, signal: str):
    """The Scenario of one ``verification.scenarios`` entry given as YAML text, as the run builds it."""
    from .sim.closed_loop import rest_state
    from .sim.scenarios import scenario_for
    entry = parse_scenario(read_yaml(text, "--profile"), cfg, where="--profile")
    x_start = _start(cfg)
    if x_start is None:
        x_start = 0.5 * plant.stroke         # mid-stroke (a motor: mid-span), as a sampled scenario starts
    x, _, _ = rest_state(plant, x_start, plant.load.force)
    p_l = float(x[2] - plant.area_ratio * x[3])
    point = types.SimpleNamespace(x_p=x_start, F_ext=plant.load.force, p_L=p_l)   # what scenario_for reads
    return scenario_for(entry, point, plant, signal=signal)


def _initial_state(cfg: RunConfig, plant, scenario) -> np.ndarray | None:
    """The trimmed rest with ``simulation.initial.p_A``/``p_B`` put in; None when neither is given."""
    init = cfg.simulation["initial"]
    if init["p_A"] is None and init["p_B"] is None:
        return None
    from .sim.closed_loop import rest_state
    f0 = float(plant.load.force + scenario.force(np.zeros(1))[0])
    x, _, _ = rest_state(plant, scenario.start_position(plant.stroke), f0)
    for i, key in ((2, "p_A"), (3, "p_B")):
        if init[key] is not None:
            x[i] = init[key]
    return x


def prepare_simulation(cfg: RunConfig, *, command: str | None = None, reference: str | None = None,
                       profile: str | None = None, controller: str | None = None, open_loop: bool = False
                       ) -> SimulationInputs:
    """Check a ``simulate`` request and read its input (cheap: no design yet).

    Exactly one of ``command`` (a CSV path; open loop), ``reference`` (a CSV
    path) or ``profile`` (YAML text of one scenario entry). ``controller`` is
    one of ``cfg.controllers`` (default the first); ``open_loop`` only with a
    command.

    Raises
    ------
    ConfigError
        One line: a bad option combination, file or entry (exit 2 in the CLI).
    """
    given = [k for k, v in (("--command", command), ("--reference", reference), ("--profile", profile))
             if v is not None]
    if len(given) != 1:
        raise ConfigError("", f"{' and '.join(given) or 'input'}: expected exactly one of --command, --reference, "
                              "--profile")
    plant = cfg.build_plant()
    if command is not None:
        if controller is not None:
            raise ConfigError("--controller", f"--controller: {controller} given with --command, expected none "
                                              "(a command file is an open-loop run)")
        sc = _sampled(command, "u_v", "u_v", cfg, plant)
        return SimulationInputs("command", str(command), sc, None, "u_v", _initial_state(cfg, plant, sc))
    if open_loop:
        raise ConfigError("--open-loop", "--open-loop: given with a reference, expected --command FILE.csv (the "
                                         "valve command of an open-loop run)")
    method = controller if controller is not None else cfg.controllers[0]
    if method not in cfg.controllers:
        raise ConfigError("--controller", f"--controller: {method!r} is not one of design.controllers "
                                          f"({', '.join(cfg.controllers)})")
    signal = cfg.design_specs().controlled
    if reference is not None:
        sc = _sampled(reference, "r", signal, cfg, plant)
        kind, source = "reference", str(reference)
    else:
        sc = _profile(profile, cfg, plant, signal)
        kind, source = "profile", " ".join(str(profile).split())
    return SimulationInputs(kind, source, sc, method, signal, _initial_state(cfg, plant, sc))


# =============================================================================
# the run
# =============================================================================
def controller_for(cfg: RunConfig, inputs: SimulationInputs, plant):
    """The DiscreteController of the run: open loop, or the scheduled design of ``inputs.method``."""
    if inputs.method is None:
        from .controller import open_loop
        return open_loop(cfg.design["sample_time"], cfg.design_specs().valve_command_limit)
    from .stages import scheduled_controller
    return scheduled_controller(cfg, inputs.method, plant)


def following_error(result, signal: str) -> dict[str, float]:
    """Max and RMS of ``r - y`` over the run [SI unit of ``signal``]."""
    e = np.asarray(result.r) - np.asarray(result.signal(signal))
    return {"max": float(np.max(np.abs(e))), "rms": float(np.sqrt(np.mean(e * e)))}


def run_simulation(cfg: RunConfig, inputs: SimulationInputs) -> SimulationRun:
    """Design the controller if one is asked for, and simulate the nonlinear plant (no files written)."""
    from .sim.closed_loop import simulate
    from .sim.scenarios import sensor_from_config
    plant = cfg.build_plant()
    ctrl = controller_for(cfg, inputs, plant)
    sensor, seed = sensor_from_config(cfg.sensor) if inputs.method is not None else (None, 0)
    res = simulate(plant, ctrl, inputs.scenario, x0=inputs.x0, sensor=sensor, seed=seed)
    fe = following_error(res, inputs.signal) if inputs.method is not None else None
    return SimulationRun(cfg.name, cfg.source, inputs, res, plant.state_names, plant.state_units, plant.is_motor, fe,
                         warnings=list(res.warnings))


def error_text(run: SimulationRun) -> str | None:
    """``following error: max 0.123 mm, RMS 0.0456 mm`` (None in open loop)."""
    if run.following_error is None:
        return None
    unit, k = DISPLAY[run.inputs.signal][run.is_motor]
    fe = run.following_error
    return f"following error: max {fe['max'] * k:.4g} {unit}, RMS {fe['rms'] * k:.4g} {unit}"


# =============================================================================
# outputs
# =============================================================================
def trajectory_columns(run: SimulationRun) -> list[tuple[str, str, np.ndarray]]:
    """(name, SI unit, values) of trajectory.csv: t, r, every state, p_L, u_v (after saturation), F_ext."""
    r = run.result
    x = np.asarray(r.x)
    motor = run.is_motor
    cols = [("t", "s", r.t), ("r", reference_unit(run.inputs.signal, motor) or "-", r.r)]
    cols += [(n, u, x[:, i]) for i, (n, u) in enumerate(zip(run.state_names, run.state_units))]
    cols += [("p_L", "Pa", r.p_L), ("u_v", "-", r.u), ("F_ext", "N*m" if motor else "N", r.F_ext)]
    return cols


def write_simulation(run: SimulationRun, out: str | Path, option: str = "output folder") -> Path:
    """Write trajectory.csv, the figures and report.html into ``out``, replacing it whole (crash-safe)."""
    from .outputs import atomic_folder
    with atomic_folder(out, kind="simulate", option=option) as tmp:
        write_signals(tmp / "trajectory.csv", trajectory_columns(run))
        from .report.simulate import render_page, write_figures
        figures = write_figures(run, tmp)
        (tmp / "report.html").write_text(render_page(run, figures), encoding="utf-8")
    return Path(out)
