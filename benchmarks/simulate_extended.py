"""Benchmark: the extended plant (distributed lines, power unit) in our simulator vs python-control.

The closed-loop 10 mm position step of benchmarks/simulate_closed_loop.py (P control,
Kp = 30 /m, |u| <= 1) on two extended plants:

* ``long lines``: 6 m of 12 mm hose per side, modelled distributed (4 segments per line,
  22 states; the lines' acoustic modes near 50-300 Hz make the model stiffer);
* ``power unit``: fixed pump, relief valve and 2 l accumulator (supply pressure a state,
  7 states).

Each is simulated by :func:`servo_design.sim.closed_loop.simulate` (compiled Rosenbrock 2(3), 1 kHz
sampled P controller, finite-difference Jacobian of the extended plant, one difference per group of
structurally independent columns) and by
``control.input_output_response`` on ``plant.to_iosystem`` closed with a continuous P
controller (RK45, python-control's default). Prints wall times, the ratio, our real-time
factor and the agreement of the two (continuous vs 1 ms ZOH controller: a few % of the step).

    python benchmarks/simulate_extended.py                  # 0.3 s simulated
    python benchmarks/simulate_extended.py --duration 0.02  # CI smoke size
"""
from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import numpy as np

_BASE = Path(__file__).resolve().parent / "simulate_closed_loop.py"
_spec = importlib.util.spec_from_file_location("bench_simulate_closed_loop", _BASE)
base = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(base)

#: Stated agreement tolerance (checked by the CI smoke test): max |x_ours - x_ct| / step.
TOL_CT_REL_STEP = 0.08


def plants() -> dict:
    """The two extended plants of the benchmark."""
    from servo_design.components import Line, PowerUnit
    from servo_design.plant import HydraulicServoPlant, Lines
    return {
        "long lines": HydraulicServoPlant(lines=Lines(a=Line(length=6.0, diameter=0.012),
                                                      b=Line(length=6.0, diameter=0.012))),
        "power unit": HydraulicServoPlant(power_unit=PowerUnit(type="fixed_pump", pump_flow=30 / 60000,
                                                               relief_pressure=2.1e7,
                                                               relief_gradient=3 / 60000 / 1e5,
                                                               accumulator_volume=2e-3,
                                                               accumulator_precharge=1.4e7)),
    }


def run(duration: float = 0.3, repeat: int = 5) -> dict:
    """Run the benchmark; returns the figures per plant (SI, seconds)."""
    import control as ct

    from servo_design.sim.closed_loop import StepScenario, rest_state, simulate
    out = {}
    for name, plant in plants().items():
        scen = StepScenario(duration=duration, start=base.X_START, size=base.STEP, t_step=0.0)
        x0, _, _ = rest_state(plant, base.X_START)
        simulate(plant, base.p_controller(base.TS), scen, x0=x0)          # compile / load the cache
        walls, cpus, ours = base.timings(lambda: simulate(plant, base.p_controller(base.TS), scen, x0=x0), repeat)
        t_ours = float(walls.min())
        cl = base.ct_closed_loop(plant)
        T = ours.t
        U = np.vstack([np.full(T.size, base.X_START + base.STEP), np.zeros(T.size)])
        t_ct, resp = base.best_time(lambda: ct.input_output_response(cl, T, U, X0=x0), 1)
        x_ct = np.asarray(resp.outputs).reshape(-1)
        out[name] = {"states": plant.n_states, "duration_s": duration, "ours_s": t_ours, "ct_s": t_ct,
                     "ratio": t_ct / t_ours, "realtime_factor": duration / t_ours,
                     "ours_cpu_median_s": float(np.median(cpus)),
                     "realtime_factor_median": duration / float(np.median(walls)),
                     "realtime_factor_cpu_median": duration / max(float(np.median(cpus)), 1e-9),
                     "steps": ours.info["n_steps"], "rhs": ours.info["n_rhs"],
                     "ct_max_rel_step": float(np.max(np.abs(ours.x[:, 0] - x_ct)) / base.STEP),
                     "moved_rel_step": float((ours.x[-1, 0] - base.X_START) / base.STEP)}
    return out


def report(r: dict) -> None:
    for name, m in r.items():
        print(f"{name} ({m['states']} states), {m['duration_s']:g} s closed-loop step:")
        print(f"  ours (compiled Rosenbrock, 1 ms ZOH)        {m['ours_s'] * 1e3:9.1f} ms   "
              f"({m['steps']} steps, {m['rhs']} rhs)")
        print(f"  control.input_output_response (RK45)        {m['ct_s'] * 1e3:9.1f} ms")
        print(f"  ratio ct / ours                             {m['ratio']:9.1f} x")
        print(f"  real-time factor (ours, end to end)         {m['realtime_factor']:9.1f} x   (best wall time; "
              f"median {m['realtime_factor_median']:.0f} x, CPU time median {m['realtime_factor_cpu_median']:.0f} x: "
              f"{m['ours_cpu_median_s'] / m['duration_s'] * 1e3:.2f} ms CPU per simulated second)")
        print(f"  max |x_ours - x_ct| / step                  {m['ct_max_rel_step']:9.3f}  "
              f"(continuous vs 1 ms ZOH P controller; tolerance {TOL_CT_REL_STEP})")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=0.3, help="simulated time [s]")
    ap.add_argument("--repeat", type=int, default=5, help="repeats of our simulator (best time)")
    a = ap.parse_args(argv)
    report(run(a.duration, a.repeat))


if __name__ == "__main__":
    main()
