"""Benchmark: PID and LQI design plus margins over an n x n operating grid.

Prints the time per grid point of each stage and in total, and writes the
gains (CSV, JSON) and controllers (.mat) of the run to a temporary folder.
Usage: ``python benchmarks/design_grid.py [n]`` (default 20; CI smoke test: 3).
Target: the 20 x 20 grid, LQI and PID plus margins, in < 0.5 s.
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from servo_design.design import DesignSpecs
from servo_design.design.schedule import check_between_points, design_grid, schedule
from servo_design.linearization import linearize_grid
from servo_design.plant import HydraulicServoPlant


def main(n: int = 20) -> None:
    plant = HydraulicServoPlant()
    stroke = plant.cylinder.stroke
    ps = plant.supply.pressure
    xs = np.linspace(0.02 * stroke, 0.98 * stroke, n)
    pls = np.linspace(-0.4 * ps, 0.4 * ps, n)
    specs = DesignSpecs(measured=("x_p", "v_p", "p_A", "p_B", "x_v", "v_v"))
    grid = linearize_grid(plant, xs, load_pressures=pls)
    design_grid(linearize_grid(plant, xs[:2], load_pressures=pls[:2]), specs, methods=("pid", "lqi"))  # warm-up
    times = {}
    for method in ("pid", "lqi"):
        t0 = time.perf_counter()
        gd = design_grid(grid, specs, methods=(method,))
        times[method] = time.perf_counter() - t0
        mg = gd[method]
        w = gd.worst_case(method)
        print(f"{method:4s}: {times[method]:.3f} s for {n * n} points = {1e3 * times[method] / n / n:.2f} ms/point; "
              f"{int(np.sum(mg.meets_specs))}/{n * n} meet the specs; worst PM {w['pm']:.1f} deg, "
              f"GM {w['gm']:.2f} dB, Ms {w['ms']:.3f}")
    total = sum(times.values())
    print(f"total PID + LQI + margins (continuous and sampled): {total:.3f} s = {1e3 * total / n / n:.2f} ms/point "
          f"(target 0.5 s for 400 points: ratio {total / 0.5 * 400 / (n * n):.2f})")
    gd = design_grid(grid, specs, methods=("pid", "lqi"))
    fine = linearize_grid(plant, np.linspace(xs[0], xs[-1], 2 * n - 1), load_pressures=np.linspace(pls[0], pls[-1], 2 * n - 1))
    t0 = time.perf_counter()
    rep = check_between_points(gd, fine, "pid")
    print(f"between-point check of the PID schedule on {(2 * n - 1) ** 2} plants: {time.perf_counter() - t0:.3f} s, "
          f"{len(rep.failed)} failing points, worst {rep.worst()}")
    out = Path(tempfile.mkdtemp(prefix="design_grid_"))
    gd.to_csv(out / "pid_gains.csv", "pid")
    gd.to_json(out / "gains.json")
    gd.to_mat(out / "controllers.mat")
    schedule(gd, "lqi")
    print(f"exports written to {out}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20)
