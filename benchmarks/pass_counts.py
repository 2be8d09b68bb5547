"""Measurement: per bundled example and controller, the grid points passing the whole verdict.

Runs each example's job without writing files (``servo_design.compute``) and prints, per
controller, the points whose ``meets_specs`` holds (linear, sampled, nonlinear, robustness and
schedule, as the report's page 1 gives them) and per failure category its count and worst
point. It asserts nothing. Usage::

    PYTHONPATH=. python benchmarks/pass_counts.py [CONFIG ...] [-v]

``-v`` prints per failing point its failure texts (the diagnosis view).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Examples with a designed controller (the identification rig's P loop is left out; the sweep
#: examples are the main example with a sweep section).
EXAMPLES = ("industrial-63-36", "heavy-load", "symmetric-high-response", "long-line-actuator",
            "power-unit-rig", "motor-speed-drive", "force-test-cylinder")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("configs", nargs="*", help="config files (default: the bundled examples)")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    from servo_design import compute, load_config
    paths = [Path(c) for c in args.configs] or [ROOT / "configs" / f"{n}.yaml" for n in EXAMPLES]
    for path in paths:
        t0 = time.perf_counter()
        res = compute(load_config(path))
        print(f"{path.stem}: {len(res.points)} points, {time.perf_counter() - t0:.1f} s")
        for row in res.summary():
            cats = ", ".join(f"{k} {v['count']} (worst #{v['worst_index']})" for k, v in row["categories"].items()
                             if v.get("count"))
            print(f"  {row['label']:16s} {row['n_pass']:3d}/{row['n_points']:<3d} pass   {cats or 'no failures'}")
            if args.verbose:
                for p in res.points:
                    d = p.designs.get(row["controller"])
                    if d is not None and not d.meets_specs:
                        print(f"    #{p.index}: " + "; ".join(d.failed_specs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
