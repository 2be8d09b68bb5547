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
it (:func:`servo_design.workflow.scheduled_controller`) and run by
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
from .workflow import CONTROLLER_LABELS

#: SI unit of the reference per controlled signal: (cylinder, motor).
REFERENCE_UNITS = {"x_p": ("m", "rad"), "v_p": ("m/s", "rad/s"), "F_L": ("N", "N*m"), "p_L": ("Pa", "Pa"),
                   "u_v": ("", "")}
#: Display unit and factor from SI per signal: (cylinder, motor).
DISPLAY = {"x_p": (("mm", 1e3), ("deg", 180.0 / math.pi)), "v_p": (("mm/s", 1e3), ("rpm", 30.0 / math.pi)),
           "F_L": (("kN", 1e-3), ("N m", 1.0)), "p_L": (("bar", 1e-5), ("bar", 1e-5)), "u_v": (("-", 1.0),) * 2}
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
    from .workflow import scenario_for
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
    from .workflow import scheduled_controller
    return scheduled_controller(cfg, inputs.method, plant)


def following_error(result, signal: str) -> dict[str, float]:
    """Max and RMS of ``r - y`` over the run [SI unit of ``signal``]."""
    e = np.asarray(result.r) - np.asarray(result.signal(signal))
    return {"max": float(np.max(np.abs(e))), "rms": float(np.sqrt(np.mean(e * e)))}


def run_simulation(cfg: RunConfig, inputs: SimulationInputs) -> SimulationRun:
    """Design the controller if one is asked for, and simulate the nonlinear plant (no files written)."""
    from .sim.closed_loop import simulate
    from .workflow import sensor_from_config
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
        figures = write_figures(run, tmp)
        (tmp / "report.html").write_text(render_page(run, figures), encoding="utf-8")
    return Path(out)


def _display(run: SimulationRun, signal: str) -> tuple[str, float]:
    return DISPLAY[signal][run.is_motor]


def _trace(run: SimulationRun, signal: str) -> np.ndarray:
    return np.asarray(run.result.signal(signal))


def write_figures(run: SimulationRun, folder: Path) -> list[tuple[str, str]]:
    """The PNG figures; returns (file, caption) in page order."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    r = run.result
    t = np.asarray(r.t)
    sig = run.inputs.signal
    out = []

    def save(fig, name, caption):
        fig.savefig(folder / name, dpi=110)
        plt.close(fig)
        out.append((name, caption))

    rows = ["x_p", "v_p"] if sig in ("u_v", "x_p") else [sig, "x_p"]
    fig, axes = plt.subplots(len(rows), 1, sharex=True, figsize=(7.4, 4.6), constrained_layout=True)
    for ax, s in zip(axes, rows):
        unit, k = _display(run, s)
        if s == sig:
            ax.plot(t, np.asarray(r.r) * k, "--", color="0.4", label="reference r")
        ax.plot(t, _trace(run, s) * k, color="#1f77b4", label=s)
        ax.set_ylabel(f"{s} [{unit}]")
        ax.grid(True, alpha=0.3)
        if s == sig:
            ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    save(fig, FIGURES[0], "Position and velocity" if sig in ("u_v", "x_p") else f"{sig} and its reference")

    fig, ax = plt.subplots(figsize=(7.4, 3.0), constrained_layout=True)
    lim = float(r.info.get("u_limit", 1.0))
    if np.any(np.abs(np.asarray(r.u_cmd) - np.asarray(r.u)) > 0):
        ax.step(t, r.u_cmd, where="post", color="0.6", lw=1.0, label="u_v asked (before saturation)")
    ax.step(t, r.u, where="post", color="#d62728", label="u_v applied")
    ax.plot(t, np.asarray(r.x)[:, 4], color="#2ca02c", lw=1.0, label="spool x_v")
    near = np.max(np.abs(r.u_cmd)) > 0.5 * lim      # the limits only when the command comes near them
    for y in ((-lim, lim) if near else ()):
        ax.axhline(y, color="0.3", lw=0.6, ls=":")
    ax.set_ylabel("valve [-]")
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    save(fig, FIGURES[1], "Valve command and spool position" + (f" (saturation at ±{lim:g}, dotted)" if near else
                                                                   f" (saturation at ±{lim:g}, not reached)"))

    fig, ax = plt.subplots(figsize=(7.4, 3.2), constrained_layout=True)
    x = np.asarray(r.x)
    ax.plot(t, x[:, 2] * 1e-5, label="p_A")
    ax.plot(t, x[:, 3] * 1e-5, label="p_B")
    if "p_S" in run.state_names:
        ax.plot(t, x[:, run.state_names.index("p_S")] * 1e-5, label="p_S", color="0.4")
    ax.set_ylabel("gauge pressure [bar]")
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    save(fig, FIGURES[2], "Chamber pressures (gauge)")

    if run.following_error is not None:
        unit, k = _display(run, sig)
        fig, ax = plt.subplots(figsize=(7.4, 2.8), constrained_layout=True)
        ax.plot(t, (np.asarray(r.r) - _trace(run, sig)) * k, color="#9467bd")
        ax.axhline(0.0, color="0.3", lw=0.6)
        ax.set_ylabel(f"r - {sig} [{unit}]")
        ax.set_xlabel("t [s]")
        ax.grid(True, alpha=0.3)
        save(fig, FIGURES[3], "Following error")
    return out


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>servo-design simulate: {{ name }}</title>
<style>
body { font-family: system-ui, sans-serif; max-width: 56em; margin: 2em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 1em 0; }
th, td { text-align: left; padding: 0.25em 0.8em; border-bottom: 1px solid #ddd; vertical-align: top; }
th { font-weight: 600; white-space: nowrap; }
figure { margin: 1.5em 0; } img { max-width: 100%; } figcaption { color: #555; font-size: 0.9em; }
code { background: #f4f4f4; padding: 0 0.2em; } .warn { color: #a30; }
</style></head><body>
<h1>Simulation: {{ name }}</h1>
<table>
{% for k, v in rows %}<tr><th>{{ k }}</th><td>{{ v }}</td></tr>
{% endfor %}</table>
{% if warnings %}<h2>Warnings</h2><ul>{% for w in warnings %}<li class="warn">{{ w }}</li>{% endfor %}</ul>{% endif %}
{% for file, caption in figures %}<figure><img src="{{ file }}" alt="{{ caption }}">
<figcaption>{{ caption }}</figcaption></figure>
{% endfor %}
<p>Data: <a href="trajectory.csv">trajectory.csv</a> (SI, gauge pressures; columns
{% for c in columns %}<code>{{ c }}</code>{{ ", " if not loop.last }}{% endfor %}).</p>
</body></html>
"""


def render_page(run: SimulationRun, figures: list[tuple[str, str]]) -> str:
    """report.html: what was run, the following error, warnings, the figures (Jinja2, autoescaped)."""
    import jinja2
    from . import __version__
    r = run.result
    info = r.info
    what = {"command": "valve command file (open loop)", "reference": "reference file",
            "profile": "profile entry"}[run.inputs.kind]
    label = ("none (open loop)" if run.inputs.method is None else
             f"{CONTROLLER_LABELS.get(run.inputs.method, run.inputs.method)}, scheduled over the operating grid "
             "as servo-design run designs it")
    rows = [("config", run.config), ("input", f"{what}: {run.inputs.source}"), ("controller", label),
            ("simulated", f"{float(r.t[-1]):g} s, {len(r.t)} samples of {info['sample_time'] * 1e3:g} ms"),
            ("start", f"x_p = {float(r.x[0, 0]) * _display(run, 'x_p')[1]:.6g} {_display(run, 'x_p')[0]}, "
                      f"p_A = {float(r.x[0, 2]) * 1e-5:.4g} bar, p_B = {float(r.x[0, 3]) * 1e-5:.4g} bar")]
    text = error_text(run)
    if text is not None:
        unit, k = _display(run, run.inputs.signal)
        rows += [("following error, max", f"{run.following_error['max'] * k:.4g} {unit}"),
                 ("following error, RMS", f"{run.following_error['rms'] * k:.4g} {unit}")]
    rows += [("solver", f"{info['method']}, {info['n_steps']} steps ({info['n_rejected']} rejected), "
                        f"{info['wall_time_s']:.2f} s" + (", FAILED" if info["solver_failed"] else "")),
             ("servo-design", __version__)]
    env = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)
    cols = [f"{n} [{u}]" for n, u, _ in trajectory_columns(run)]
    return env.from_string(_PAGE).render(name=run.name, rows=rows, warnings=run.warnings, figures=figures,
                                         columns=cols)
