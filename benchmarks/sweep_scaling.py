"""Sweep scaling: the same Monte-Carlo sweep on 1 and 2 local workers and on a Dask LocalCluster.

Prints tasks per second, the parallel efficiency from 1 to 2 workers, and the
time of one Monte-Carlo sample (fixed-design check over the grid plus the
nonlinear scenarios: median wall and CPU time over the first samples, in process).
Targets: >= 80 % efficiency on this 2-core machine; one sample <= 10 ms.

    python benchmarks/sweep_scaling.py [--samples N] [--config PATH]
"""
from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def _base(config: Path, small: bool) -> dict:
    cfg = yaml.safe_load(config.read_text())
    if small:
        cfg["operating_grid"] = {"positions": ["150 mm", "350 mm"], "load_pressures": ["0 bar"]}
        cfg["design"]["controllers"] = ["pid"]
        cfg["verification"] = {"scenarios": [{"type": "step", "size": "5 mm"}]}
    return cfg


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "industrial-63-36.yaml")
    ap.add_argument("--full-grid", action="store_true", help="use the config's own grid and controllers")
    args = ap.parse_args(argv)

    from servo_design.config import parse_config
    from servo_design.robustness import nominal_design
    from servo_design.sweep import evaluate_mc_sample, make_variants, parse_sweep, run_tasks
    base = _base(args.config, not args.full_grid)
    spec = parse_sweep({"monte_carlo": {"samples": args.samples, "seed": 1, "parameters": {
        "load.mass": {"distribution": "normal", "mean": "500 kg", "std": "50 kg", "low": "300 kg"},
        "friction.coulomb": {"distribution": "uniform", "low": "200 N", "high": "400 N"},
        "valve.natural_frequency": {"distribution": "lognormal", "median": "80 Hz", "sigma": 0.1}}}}, base)
    variants = make_variants(spec, base)
    t = time.perf_counter()
    nominal = nominal_design(parse_config(copy.deepcopy(base)))
    t_design = time.perf_counter() - t
    evaluate_mc_sample(variants[0], nominal)                 # warm up (numba cache, imports)
    walls, cpus = [], []
    for v in variants[:10]:
        t, c = time.perf_counter(), time.process_time()
        evaluate_mc_sample(v, nominal)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    t_one, c_one = sorted(walls)[len(walls) // 2], sorted(cpus)[len(cpus) // 2]
    print(f"Monte-Carlo sweep, {len(variants)} samples, grid {len(base['operating_grid']['positions'])} x "
          f"{len(base['operating_grid']['load_pressures'])}, controllers {base['design']['controllers']}")
    print(f"  nominal design (once)              {t_design * 1e3:8.1f} ms")
    print(f"  one sample, in process             {t_one * 1e3:8.1f} ms   (target <= 10 ms; median wall time of "
          f"{len(walls)}; CPU time {c_one * 1e3:.1f} ms)")
    rates = {}
    ref = None
    for label, kw in (("serial", {"executor": "serial"}),
                      ("processes, 1 worker", {"executor": "processes", "workers": 1}),
                      ("processes, 2 workers", {"executor": "processes", "workers": 2}),
                      ("dask LocalCluster, 2 workers", {"executor": "dask", "workers": 2})):
        t = time.perf_counter()
        rows = run_tasks(evaluate_mc_sample, variants, nominal, **kw)
        dt = time.perf_counter() - t
        rates[label] = len(variants) / dt
        same = "" if ref is None else ("  identical rows" if rows == ref else "  ROWS DIFFER")
        ref = rows if ref is None else ref
        print(f"  {label:34s} {dt:7.2f} s  {rates[label]:7.1f} tasks/s{same}")
    # the same work on pools that are already started and warm (imports, compiled kernels):
    # what a long sweep sees once start-up is amortized
    import concurrent.futures as cf
    import multiprocessing as mp

    from servo_design.sweep import _call
    tasks = [(evaluate_mc_sample, v, nominal) for v in variants]
    for n in (1, 2):
        with cf.ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn")) as pool:
            list(pool.map(_call, tasks[:2 * n]))                 # warm every worker
            t = time.perf_counter()
            list(pool.map(_call, tasks))
            dt = time.perf_counter() - t
        rates[f"warm processes, {n}"] = len(tasks) / dt
        print(f"  {'processes, ' + str(n) + ' warm worker' + ('s' if n > 1 else ''):34s} {dt:7.2f} s  "
              f"{rates[f'warm processes, {n}']:7.1f} tasks/s")
    eff_w = rates["warm processes, 2"] / (2 * rates["warm processes, 1"])
    print(f"  parallel efficiency, warm workers   {eff_w * 100:5.1f} %   (target >= 80 %)")
    eff = rates["processes, 2 workers"] / (2 * rates["processes, 1 worker"])
    eff_d = rates["dask LocalCluster, 2 workers"] / (2 * rates["processes, 1 worker"])
    print(f"  parallel efficiency 1 -> 2 workers  processes {eff * 100:5.1f} %   dask {eff_d * 100:5.1f} %"
          "   (target >= 80 %; includes worker start-up)")


if __name__ == "__main__":
    main()
