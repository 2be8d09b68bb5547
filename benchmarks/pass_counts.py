"""Measurement: per bundled example and controller, the grid points passing a strict verdict.

A point passes when its local design meets the linear and sampled specs (the design layer's
``meets_specs``: margins, Ms, bandwidth, linear step) *and* the scheduled controller passes
every configured scenario on the nonlinear plant, each run for a window of
``max(3 x settling spec, 3 x linear settling time, the scenario's own duration)`` (capped at
``MAX_STEP_HORIZON_S`` after the step):

* reference steps: overshoot <= spec, 2 % settling time <= spec (no spec: settled within the
  window), final error within the 2 % band, no limit cycle (the settling rule implies it);
* load steps: the response must recover into ``LOAD_RECOVERY`` of its peak deviation (from
  the value before the step) within the settling spec and stay there;
* every run: no end-stop contact, no cavitation, no solver failure.

This prints figures; it asserts nothing. Usage::

    PYTHONPATH=. python benchmarks/pass_counts.py [CONFIG ...] [--controllers pid] [-v]

``-v`` prints per point the failed items (the diagnosis view).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: Examples with a designed controller (the identification rig's P loop has no verification).
EXAMPLES = ("industrial-63-36", "heavy-load", "symmetric-high-response", "long-line-actuator",
            "power-unit-rig", "motor-speed-drive", "force-test-cylinder")
#: Settling band of steps, fraction of the step size.
BAND = 0.02
#: Recovery band of a load step, fraction of its peak deviation.
LOAD_RECOVERY = 0.1


def window(specs, lin_settling) -> float:
    """Judgement window after the step [s] (the scenario's own duration is applied by the caller)."""
    cands = [3.0 * specs.settling_time if specs.settling_time else 0.0,
             3.0 * lin_settling if lin_settling is not None and np.isfinite(lin_settling) else 0.0]
    return max(max(cands), 0.05)


def judge_step(r, specs) -> list[str]:
    """Strict step items of one nonlinear run (empty: passed)."""
    from servo_design.sim.result import step_metrics
    info = r.info
    t, y = np.asarray(r.t), np.asarray(r.signal(info.get("signal", "x_p")))
    t_step, r0, r1 = info["step_info"]
    m = step_metrics(t, y, t_step, r0, r1, settling_band=BAND)
    out = []
    if not m["overshoot_pct"] <= 100.0 * specs.overshoot:
        out.append(f"overshoot {m['overshoot_pct']:.2f} % > {100 * specs.overshoot:g} %")
    ts = m["settling_time_s"]
    if not np.isfinite(ts):
        out.append(f"not settled within {t[-1] - t_step:.2f} s")
    elif specs.settling_time is not None and not ts <= specs.settling_time:
        out.append(f"settling {ts:.3f} s > {specs.settling_time:g} s")
    e = abs((y[-1] - r1) / (r1 - r0))
    if not e <= BAND:
        out.append(f"final error {100 * e:.1f} % of the step")
    return out


def judge_load(r, t_step, limit) -> tuple[list[str], float]:
    """Load-step items: recovery into LOAD_RECOVERY x the peak deviation (from the value before
    the step) within ``limit`` [s], and a tail that does not oscillate; and the peak deviation."""
    info = r.info
    t, y = np.asarray(r.t), np.asarray(r.signal(info.get("signal", "x_p")))
    k = int(np.searchsorted(t, t_step))
    y0 = float(y[max(k - 1, 0)])
    dev = np.abs(y[k:] - y0)
    peak = float(np.max(dev)) if dev.size else 0.0
    out = []
    outside = np.flatnonzero(dev > LOAD_RECOVERY * peak)
    if outside.size and outside[-1] >= dev.size - 1:
        out.append(f"load step: not recovered into {LOAD_RECOVERY:g} x peak {peak:.3g} within "
                   f"{t[-1] - t_step:.2f} s")
    elif outside.size and limit is not None:
        rec = float(t[k:][outside[-1] + 1] - t[k])
        if not rec <= limit:
            out.append(f"load step: recovery {rec:.3f} s > {limit:g} s (peak {peak:.3g})")
    return out, peak


def measure(cfg_path, controllers=None, verbose=False) -> dict:
    """{controller: (n_pass, n_points, {point: [failed items]})} of one config."""
    from servo_design import stages
    from servo_design.analysis.loops import design_at
    from servo_design.config import MAX_STEP_HORIZON_S, load_config
    from servo_design.sim.closed_loop import make_scenario, simulate
    from servo_design.sim.scenarios import REFERENCE_STEPS, scenario_kwargs

    cfg = load_config(cfg_path)
    plant = cfg.build_plant()
    specs = cfg.design_specs()
    positions, load_axis, loads = stages.grid_axes(cfg)
    lin = stages.trim_and_linearize(plant, positions, loads, load_axis)
    out = {}
    for c in controllers or cfg.controllers:
        dz = stages.design_points(lin, specs, c)
        ctrl = stages.schedule_design(dz, c, plant)
        points = stages.point_entries(plant, lin, {c: dz}, [c], load_axis)
        fails = {}
        for p in points:
            d = design_at(dz, p.grid_index, c)
            items = [f"linear: {f}" for f in d.failed_specs]
            st = getattr(d.analysis, "step", None)
            ts_lin = getattr(st, "settling_time_s", None)
            H = window(specs, ts_lin)
            for sc in cfg.scenarios:
                kw = scenario_kwargs(sc, p, plant, horizon=H)
                typ = "step" if sc["type"] in REFERENCE_STEPS else sc["type"]
                t0 = float(kw.get("t_step", 0.0))
                kw["duration"] = min(max(kw.get("duration", 0.0), t0 + H), t0 + MAX_STEP_HORIZON_S)
                if sc["type"] == "load_step" and specs.controlled != "x_p":
                    from servo_design.sim.scenarios import signal_at_rest
                    kw.update(signal=specs.controlled, base=signal_at_rest(plant, p, specs.controlled))
                r = simulate(plant, ctrl, make_scenario(typ, **kw))
                m = r.metrics()
                lab = f"{sc['type']}"
                if typ == "step":
                    items += [f"{lab}: {x}" for x in judge_step(r, specs)]
                elif typ == "load_step":
                    li, _ = judge_load(r, t0, specs.settling_time)
                    items += [f"{lab}: {x}" for x in li]
                for key in ("end_stop_contact", "cavitation", "solver_failed"):
                    if m.get(key):
                        items.append(f"{lab}: {key}")
            if items:
                fails[p.index] = items
            if verbose:
                g = d.gains
                print(f"  {c} #{p.index:2d} {p.grid_index} Kp {g.get('Kp', 0):.4g} Ki {g.get('Ki', 0):.4g} "
                      f"cap {g.get('integral_cap', np.nan):g} b {g.get('b', np.nan):.2f} "
                      f"K_pL {g.get('K_pL', 0):.3g}: {'ok' if not items else '; '.join(items)}", flush=True)
        out[c] = (len(points) - len(fails), len(points), fails)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("configs", nargs="*", help="config files or example names (default: all examples)")
    ap.add_argument("--controllers", default=None, help="comma-separated (default: the config's)")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    names = args.configs or list(EXAMPLES)
    ctrls = args.controllers.split(",") if args.controllers else None
    rows = []
    for nm in names:
        path = Path(nm) if nm.endswith(".yaml") else ROOT / "configs" / f"{nm}.yaml"
        t0 = time.perf_counter()
        if args.verbose:
            print(path.stem, flush=True)
        res = measure(path, ctrls, args.verbose)
        el = time.perf_counter() - t0
        for c, (k, n, _) in res.items():
            rows.append((path.stem, c, k, n))
            print(f"{path.stem:26s} {c:15s} {k:3d}/{n:<3d} ({100.0 * k / n:5.1f} %)   [{el:.0f} s]", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
