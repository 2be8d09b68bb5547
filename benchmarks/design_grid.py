"""Benchmark: PID and LQI design plus margins over an n x n operating grid.

Prints the time per grid point of each stage and in total, and writes the
gains (CSV, JSON) and controllers (.mat) of the run to a temporary folder.
Usage: ``python benchmarks/design_grid.py [n]`` (default 20; CI smoke test: 3).
Target: the 20 x 20 grid, LQI and PID plus margins, in < 0.5 s.

It also prints a ratio against the plain python-control way on the same work: the batched
analysis calls of the design layer are counted while it runs (loops whose frequency response and
margins were evaluated, and step responses), and each is priced at what python-control's own
``frequency_response`` + ``stability_margins(returnall=True)`` (per loop) and ``step_response``
(per step) take, timed on a stated subsample of the designed loops and extrapolated.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import control as ct

from servo_design import analysis as an
from servo_design import margins as mgn
from servo_design.analysis.loops import plant_for
from servo_design.design import DesignSpecs
from servo_design.design.schedule import check_between_points, design_grid, design_workers, schedule
from servo_design.linearization import linearize_grid
from servo_design.plant import HydraulicServoPlant


WORKERS_ENV = "SERVO_DESIGN_DESIGN_WORKERS"


def main(n: int = 20) -> None:
    plant = HydraulicServoPlant()
    stroke = plant.cylinder.stroke
    ps = plant.supply.pressure
    xs = np.linspace(0.02 * stroke, 0.98 * stroke, n)
    pls = np.linspace(-0.4 * ps, 0.4 * ps, n)
    specs = DesignSpecs(measured=("x_p", "v_p", "p_A", "p_B", "x_v", "v_v"))
    grid = linearize_grid(plant, xs, load_pressures=pls)
    design_grid(linearize_grid(plant, xs[:2], load_pressures=pls[:2]), specs, methods=("pid", "lqi"))  # warm-up
    times, counts = {}, {}
    print(f"design workers: {design_workers()} (the PID's candidates; $SERVO_DESIGN_DESIGN_WORKERS)")
    for method in ("pid", "lqi"):
        t0 = time.perf_counter()
        gd = design_grid(grid, specs, methods=(method,))
        times[method] = time.perf_counter() - t0
        # the work is counted on a serial run of the same design: forked workers' calls are not seen here
        os.environ[WORKERS_ENV], saved = "1", os.environ.get(WORKERS_ENV)
        try:
            with _Counting() as c:
                design_grid(grid, specs, methods=(method,))
        finally:
            os.environ.pop(WORKERS_ENV) if saved is None else os.environ.__setitem__(WORKERS_ENV, saved)
        counts[method] = c.counts
        mg = gd[method]
        w = gd.worst_case(method)
        print(f"{method:4s}: {times[method]:.3f} s for {n * n} points = {1e3 * times[method] / n / n:.2f} ms/point; "
              f"{int(np.sum(mg.meets_specs))}/{n * n} meet the specs; worst PM {w['pm']:.1f} deg, "
              f"GM {w['gm']:.2f} dB, Ms {w['ms']:.3f}")
    total = sum(times.values())
    print(f"total PID + LQI + margins (continuous and sampled): {total:.3f} s = {1e3 * total / n / n:.2f} ms/point "
          f"(target 0.5 s for 400 points: ratio {total / 0.5 * 400 / (n * n):.2f})")
    gd = design_grid(grid, specs, methods=("pid", "lqi"))
    _versus_python_control(gd, grid, times, counts, n)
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


class _Counting:
    """Counts the loops the design layer analyses, by wrapping its batched entry points.

    ``loops``: rows of L passed to a margins routine (one frequency response and its margins
    each; an L passed on to a second routine right after counts once); ``steps``: step responses. Both count what the batched code computes, not candidates
    it never evaluates.
    """

    _WRAP = ((an, "margins_light"), (an, "margins_batch"), (mgn, "margins_batch"), (an, "step_batch"))

    def __enter__(self):
        self.counts = {"loops": 0, "steps": 0, "freqs": 0}
        self._last = None   # the design layer hands one L to both margins routines: count it once
        self._saved = [(mod, name, getattr(mod, name)) for mod, name in self._WRAP]
        for mod, name, fun in self._saved:
            setattr(mod, name, self._wrap(name, fun))
        return self

    def _wrap(self, name, fun):
        def counted(*args, **kw):
            if name == "step_batch":
                A, B = np.asarray(args[0]), np.asarray(args[1])
                self.counts["steps"] += int(np.prod(A.shape[:-2])) * int(B.shape[-1])
            else:
                L = args[1]
                if L is not self._last:
                    self._last = L
                    shape = np.shape(L)
                    self.counts["loops"] += int(np.prod(shape[:-1]))
                    self.counts["freqs"] += int(np.prod(shape))
            return fun(*args, **kw)
        return counted

    def __exit__(self, *exc):
        for mod, name, fun in self._saved:
            setattr(mod, name, fun)


def _python_control_costs(gd, grid, method, idx, n_freq, n_t):
    """Seconds per loop of python-control's frequency_response + stability_margins, and per step
    response, on the designed loops at grid points ``idx`` (scaled states, SI signals)."""
    t_fr = t_st = 0.0
    omega = np.logspace(-1, 4, n_freq)
    for k, ij in enumerate([idx[0]] + list(idx)):        # the first pass warms python-control up
        mg = gd[method]
        inputs = list(mg.inputs)
        n_ref = sum(1 for x in inputs if x in ("r", "r_dot"))
        P = plant_for(grid, ij, inputs[n_ref:])
        G = ct.ss(P.A, P.B, P.C, P.D)
        A, B, C, D = (M[ij] for M in (mg.A, mg.B, mg.C, mg.D))
        Ky = ct.ss(A, B[:, n_ref:], C, D[:, n_ref:])
        Kr = ct.ss(A, B[:, :n_ref], C, D[:, :n_ref])
        t0 = time.perf_counter()
        L = -Ky * G
        ct.frequency_response(L, omega)
        ct.stability_margins(L, returnall=True)
        t1 = time.perf_counter()
        T = (ct.feedback(G, Ky, sign=1) * Kr)[0, 0]
        ct.step_response(T, T=np.linspace(0.0, 1.0, n_t))
        t2 = time.perf_counter()
        if k:
            t_fr += t1 - t0
            t_st += t2 - t1
    return t_fr / len(idx), t_st / len(idx)


def _versus_python_control(gd, grid, times, counts, n, n_sub=4):
    """Print the design layer's time against the same work priced at python-control's per-loop cost."""
    rng = np.random.default_rng(0)
    flat = rng.choice(n * n, size=min(n_sub, n * n), replace=False)
    idx = [(int(k) // n, int(k) % n) for k in flat]
    print(f"versus python-control (per loop frequency_response on as many frequencies as the design layer used "
          f"on average + stability_margins; step_response on 600 samples per step; timed on {len(idx)} designed "
          f"loops per method, grid indices {idx}, and extrapolated to the counted work):")
    ours = theirs = 0.0
    for method in ("pid", "lqi"):
        c = counts[method]
        n_freq = max(int(round(c["freqs"] / max(c["loops"], 1))), 2)
        per_loop, per_step = _python_control_costs(gd, grid, method, idx, n_freq, 600)
        t_pc = c["loops"] * per_loop + c["steps"] * per_step
        ours, theirs = ours + times[method], theirs + t_pc
        print(f"  {method:4s}: {c['loops']} loops ({n_freq} frequencies each on average) + {c['steps']} steps "
              f"analysed; python-control "
              f"{1e3 * per_loop:.2f} ms/loop, {1e3 * per_step:.2f} ms/step -> {t_pc:.1f} s; ours {times[method]:.2f} s; "
              f"ratio {t_pc / times[method]:.0f}x")
    print(f"  both: python-control {theirs:.1f} s (extrapolated) vs ours {ours:.2f} s: ratio {theirs / ours:.0f}x")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20)
