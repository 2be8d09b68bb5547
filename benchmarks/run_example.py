"""Benchmark: the default example run, YAML to report, with the time of every stage.

Runs ``servo_design.workflow.run`` on the README's main-job config into a
temporary folder and prints the stage times, the total and its ratio to the
60 s budget of issue 6 (no assertion: this is a measurement).

Usage::

    python benchmarks/run_example.py [CONFIG] [--formats html,pdf] [--tiny] [--repeat N]

``--tiny`` shrinks the grid to 2 x 2 points, one controller and one detail
point (the CI smoke test). The first run in a fresh process includes numba
compilation of the simulator (cached on disk afterwards); ``--repeat 2``
shows the warm time as well.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "configs" / "industrial-63-36.yaml"
BUDGET_S = 60.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=str(DEFAULT))
    ap.add_argument("--formats", default="html,pdf")
    ap.add_argument("--tiny", action="store_true", help="2 x 2 grid, one controller (CI smoke test)")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    from servo_design.config import load_config
    from servo_design.workflow import run
    t_import = time.perf_counter() - t0

    for k in range(max(1, args.repeat)):
        t0 = time.perf_counter()
        cfg = load_config(args.config)
        if args.tiny:
            cfg.grid_positions = cfg.grid_positions[[0, -1]]
            if cfg.grid_load_pressures is not None:
                cfg.grid_load_pressures = cfg.grid_load_pressures[[0, -1]]
            if cfg.grid_load_forces is not None:
                cfg.grid_load_forces = cfg.grid_load_forces[[0, -1]]
            cfg.controllers = cfg.controllers[:1]
            cfg.detail_pairs, cfg.detail_points_mode = [(0, 0)], "list"
        t_config = time.perf_counter() - t0
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            res = run(cfg, out_dir=Path(tmp) / cfg.name, formats=args.formats.split(","), progress=False)
            total = time.perf_counter() - t0
        n_pts = len(res.points)
        print(f"run {k + 1}: {Path(args.config).name}{' (tiny)' if args.tiny else ''}: {n_pts} grid points, "
              f"{len(res.controllers)} controllers, {len(res.details)} detail points")
        print(f"  {'import':30s} {t_import:7.2f} s" if k == 0 else "", end="\n" if k == 0 else "")
        print(f"  {'load config':30s} {t_config:7.2f} s")
        for name, v in res.timings.items():
            print(f"  {name:30s} {v:7.2f} s  ({100 * v / total:4.1f} %)")
        print(f"  {'total run':30s} {total:7.2f} s = {total / BUDGET_S:.2f} x the {BUDGET_S:.0f} s budget; "
              f"{1e3 * total / n_pts:.0f} ms per grid point")
        print_verification_share(res, total)
    return 0


#: The full-grid nonlinear verification and the robustness corners together may add this share of the rest.
VERIFICATION_BUDGET = 0.30


def print_verification_share(res, total: float) -> None:
    """The nonlinear verification (grid points and midpoints) and robustness stages against the rest of the run.

    "Adds" is measured against the run without them: their time over (total - their time). The
    number of nonlinear runs and the simulated time per wall second show what the stage does.
    """
    keys = [k for k in res.timings if k.startswith("nonlinear verification") or "robust" in k]
    t_v = sum(res.timings[k] for k in keys)
    rest = max(total - t_v, 1e-9)
    runs = list(res.verification_runs) + list(getattr(res, "midpoints", []) or [])
    sim_s = sum(float(r.metrics.get("horizon_s") or 0.0) for r in runs)
    print(f"  verification + robustness ({', '.join(keys)}): {t_v:.2f} s for {len(runs)} nonlinear runs "
          f"({len(res.verification_runs)} at grid points, {len(runs) - len(res.verification_runs)} between them; "
          f">= {sim_s:.1f} s simulated, {sim_s / max(t_v, 1e-9):.0f}x real time)")
    print(f"  adds {100 * t_v / rest:.1f} % to the rest of the run ({rest:.2f} s); budget "
          f"{100 * VERIFICATION_BUDGET:.0f} % -> ratio {t_v / rest / VERIFICATION_BUDGET:.2f} of the budget")


if __name__ == "__main__":
    sys.exit(main())
