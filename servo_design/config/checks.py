"""Cross-field checks of a resolved config.

Valve edges, chamber volumes, the grid against the stroke and the supply, scenarios against the
loop, the stroke and the simulator's step limit, the sample time against the loop speed: a
ConfigError, or a warning.
"""
from __future__ import annotations

import math
from typing import Any, TYPE_CHECKING

from ..components import ParamSpec
from .base import ConfigError, DEFAULT_SCENARIO_S, MAX_GRID_POINTS, MAX_SIM_SAMPLES, MAX_STEP_HORIZON_S, _join
from .declarations import DESIGN_PARAMS, LOOP_STEP, _POS
from .derived import _hold_limits, derived_figures
from .quantities import show
from .schema import _spec

if TYPE_CHECKING:
    from .run_config import RunConfig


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


def _check_volumes(c: dict[str, Any]) -> None:
    from ..physics.pipeline import line_volume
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
