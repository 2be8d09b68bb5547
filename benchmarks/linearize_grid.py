"""Benchmark: vectorized analytic grid linearization vs a loop of ``control.linearize``.

Both linearize the same trimmed grid of piston positions x load pressures of
the default plant. Prints points per second, their ratio, and the worst
relative difference of the A matrices, each against an exact reference
(Richardson-extrapolated central differences in scaled units, error ~1e-10).

    python benchmarks/linearize_grid.py            # 20 x 20 grid
    python benchmarks/linearize_grid.py --nx 3 --np 3

Relative differences are entrywise on scaled matrices (positions by stroke,
pressures by p_s, ...); entries below 1e-9 of their row's largest count
against that floor, so structural zeros do not divide by zero.
"""
from __future__ import annotations

import argparse
import time
import warnings

import numpy as np


def reference_jacobian(plant, x, u, sx, h=1e-5, h_v=1e-8):
    """Scaled central differences of ``plant.rhs`` with one Richardson step, vectorized over points.

    The velocity column uses ``h_v``: the Stribeck term is only C1 at v = 0.
    """
    cols = []
    for j in range(6):
        def diff(step):
            d = np.zeros(6)
            d[j] = step * sx[j]
            return (plant.rhs(x + d, u) - plant.rhs(x - d, u)) / (2 * step)
        step = h_v if j == 1 else h
        cols.append((4 * diff(step / 2) - diff(step)) / 3)
    return np.stack(cols, axis=-1) / sx[:, None]


def rel_diff(J, J_ref):
    floor = np.maximum(1e-9 * np.max(np.abs(J_ref), axis=-1, keepdims=True), 1e-300)
    return float(np.max(np.abs(J - J_ref) / np.maximum(np.abs(J_ref), floor)))


def best_time(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def run(nx: int = 20, np_: int = 20, repeat: int = 5, loop_points: int | None = None) -> dict:
    """Run the benchmark; returns the printed figures as a dict."""
    import control as ct

    from servo_design.linearization import Scaling, linearize_grid
    from servo_design.plant import HydraulicServoPlant

    plant = HydraulicServoPlant()
    positions = np.linspace(0.02, 0.48, nx)
    pressures = np.linspace(-100e5, 150e5, np_)
    t_grid, grid = best_time(lambda: linearize_grid(plant, positions, load_pressures=pressures,
                                                    friction="smoothed"), repeat)
    ops = grid.ops
    t_jac, (A_fast, _) = best_time(lambda: plant.jacobians(ops.x, ops.u), repeat)

    sys = plant.to_iosystem()
    flat_x, flat_u = ops.x.reshape(-1, 6), ops.u.reshape(-1, 2)
    n_loop = flat_x.shape[0] if loop_points is None else min(loop_points, flat_x.shape[0])
    A_ct = np.empty((n_loop, 6, 6))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for k in range(n_loop):
            A_ct[k] = ct.linearize(sys, flat_x[k], flat_u[k]).A
    t_loop = time.perf_counter() - t0

    sx = Scaling.from_plant(plant).x
    scale = lambda A: A * sx[None, :] / sx[:, None]  # noqa: E731
    A_ref = reference_jacobian(plant, flat_x[:n_loop], flat_u[:n_loop], sx)
    n = nx * np_
    res = {
        "points": n,
        "grid_points_per_s": n / t_grid,
        "jacobian_points_per_s": n / t_jac,
        "loop_points_per_s": n_loop / t_loop,
        "err_ours": rel_diff(scale(A_fast.reshape(-1, 6, 6)[:n_loop]), A_ref),
        "err_control": rel_diff(scale(A_ct), A_ref),
        "diff_ours_vs_control": rel_diff(scale(A_ct), scale(A_fast.reshape(-1, 6, 6)[:n_loop])),
    }
    res["ratio_grid"] = res["grid_points_per_s"] / res["loop_points_per_s"]
    res["ratio_jacobian"] = res["jacobian_points_per_s"] / res["loop_points_per_s"]
    return res


def report(res: dict) -> str:
    lines = [
        f"grid: {res['points']} points (positions x load pressures), default plant, friction='smoothed'",
        f"  linearize_grid (trim + Jacobians + metrics): {res['grid_points_per_s']:12.0f} points/s",
        f"  analytic Jacobians only (plant.jacobians):   {res['jacobian_points_per_s']:12.0f} points/s",
        f"  loop of control.linearize:                   {res['loop_points_per_s']:12.0f} points/s",
        f"  ratio, Jacobians vs loop:      {res['ratio_jacobian']:10.0f} x",
        f"  ratio, full grid vs loop:      {res['ratio_grid']:10.0f} x   (trim and metrics included on our side)",
        "worst relative A difference (scaled, entrywise):",
        f"  ours vs exact reference:               {res['err_ours']:.2e}",
        f"  control.linearize vs exact reference:  {res['err_control']:.2e}",
        f"  ours vs control.linearize:             {res['diff_ours_vs_control']:.2e}",
    ]
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nx", type=int, default=20, help="positions")
    ap.add_argument("--np", type=int, default=20, dest="np_", help="load pressures")
    ap.add_argument("--repeat", type=int, default=5, help="best of N for the vectorized timings")
    a = ap.parse_args(argv)
    res = run(a.nx, a.np_, a.repeat)
    print(report(res))
    return res


if __name__ == "__main__":
    main()
