"""Benchmark: the default example run, YAML to report, with the time of every stage.

Runs ``servo_design.workflow.run`` on the README's main-job config into a
temporary folder and prints the stage times, the total and its ratio to the
60 s budget of the main example (no assertion: this is a measurement).

Usage::

    python benchmarks/run_example.py [CONFIG] [--formats html,pdf] [--tiny] [--repeat N]
    python benchmarks/run_example.py [CONFIG] --baseline REV [--no-warmup]

``--baseline REV`` checks REV out into a temporary git worktree (removed
afterwards, also on Ctrl-C) and runs its main job and the current one side by
side, one after the other on the same machine: each as ``python -m
servo_design.cli run`` on its own tree's copy of the config (PYTHONPATH on that
tree) into its own temporary folder. It prints the stage times of both (from
each run's timings.json), the wall times and the end-to-end ratio. A warm-up run
of each first fills its numba cache (a fresh checkout compiles the simulator);
``--no-warmup`` times the cold runs.

``--tiny`` shrinks the grid to 2 x 2 points, one controller and one detail
point (the CI smoke test). The first run in a fresh process includes numba
compilation of the simulator (cached on disk afterwards); ``--repeat 2``
shows the warm time as well.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "configs" / "industrial-63-36.yaml"
BUDGET_S = 60.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=str(DEFAULT))
    ap.add_argument("--formats", default="html,pdf")
    ap.add_argument("--tiny", action="store_true", help="2 x 2 grid, one controller (CI smoke test)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--baseline", metavar="REV", help="also run REV's job from a checkout of REV, side by side")
    ap.add_argument("--no-warmup", action="store_true", help="--baseline: no warm-up run before the timed ones")
    args = ap.parse_args(argv)
    if args.baseline:
        return compare(args.baseline, Path(args.config), args.formats, warmup=not args.no_warmup)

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
        print_verification_share(res, total, robust_design_extra(cfg) if k == 0 else None)
    return 0


def robust_design_extra(cfg) -> float:
    """Seconds the robustness corners add to the design stage: the run's design (robust over the
    corners of ``design.robustness``) less the same design without them, on the run's grid, each
    the faster of two runs in this process."""
    import servo_design as sd
    plant, specs = cfg.build_plant(), cfg.design_specs()
    kw = ({"load_pressures": cfg.grid_load_pressures} if cfg.grid_load_pressures is not None
          else {"load_forces": cfg.grid_load_forces} if cfg.grid_load_forces is not None else {})
    outputs = tuple(specs.measured)
    grid = sd.linearize_grid(plant, cfg.grid_positions, outputs=outputs, **kw)
    box = dict(cfg.robustness or {})
    if not any(v > 0 for v in box.values()):
        return 0.0
    corners = [g for _, g in sd.corner_grids(plant, cfg.grid_positions, box, outputs=outputs, **kw)]
    best = {}
    for robust in (None, corners, None, corners):
        t0 = time.perf_counter()
        sd.design_grid(grid, specs, list(cfg.controllers), robust=robust)
        dt = time.perf_counter() - t0
        key = robust is not None
        best[key] = min(best.get(key, np.inf), dt)
    return best[True] - best[False]


def _timed_cli_run(tree: Path, config: Path, out: Path, formats: str) -> tuple[float, dict]:
    """Wall time [s] of ``servo-design run`` from ``tree`` and that run's timings.json (stage -> s)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, "-m", "servo_design.cli", "run", str(config), "--out", str(out), "--quiet",
           "--formats", formats]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 3):           # 3: --strict only; a failed spec is still a finished run
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"servo-design run in {tree} exited {proc.returncode}: {tail}")
    path = out / "timings.json"
    return wall, (json.loads(path.read_text()) if path.exists() else {})


def compare(rev: str, config: Path, formats: str, warmup: bool = True) -> int:
    """Run REV's main job and the current one side by side; print stage times and the ratio."""
    config = config.resolve()
    try:
        rel = config.relative_to(ROOT)
    except ValueError:
        print(f"--baseline: config {config} is not inside {ROOT}: expected a config of the repository "
              "(each version runs its own copy)", file=sys.stderr)
        return 2
    sha = subprocess.run(["git", "rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}"], cwd=ROOT,
                         capture_output=True, text=True)
    if sha.returncode != 0:
        print(f"--baseline {rev!r}: not a commit of {ROOT}", file=sys.stderr)
        return 2
    sha = sha.stdout.strip()
    tmp = Path(tempfile.mkdtemp(prefix="servo-baseline-"))
    tree = tmp / "checkout"
    try:
        subprocess.run(["git", "worktree", "add", "--detach", "--quiet", str(tree), sha], cwd=ROOT, check=True)
        base_cfg = tree / rel
        if not base_cfg.exists():
            print(f"--baseline {rev}: {rel} does not exist in that revision", file=sys.stderr)
            return 2
        runs = {}
        for label, root, cfg in (("baseline", tree, base_cfg), ("current", ROOT, config)):
            if warmup:
                _timed_cli_run(root, cfg, tmp / f"{label}-warmup", formats)
            runs[label] = _timed_cli_run(root, cfg, tmp / label, formats)
            print(f"  {label:8s} run done: {runs[label][0]:.2f} s", flush=True)
    finally:                                     # also on Ctrl-C (KeyboardInterrupt) and errors
        subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        shutil.rmtree(tmp, ignore_errors=True)
        subprocess.run(["git", "worktree", "prune"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    (w_b, t_b), (w_c, t_c) = runs["baseline"], runs["current"]
    print(f"{rel}: baseline {rev} ({sha[:10]}) vs current ({ROOT.name}), formats {formats}"
          f"{', after a warm-up run each' if warmup else ', cold (no warm-up)'}")
    print(f"  {'stage':30s} {'baseline':>9s} {'current':>9s} {'ratio':>7s}")
    for name in list(t_b) + [k for k in t_c if k not in t_b]:
        b, c = t_b.get(name), t_c.get(name)
        fb = f"{b:9.2f}" if b is not None else f"{'-':>9s}"
        fc = f"{c:9.2f}" if c is not None else f"{'-':>9s}"
        ratio = f"{b / c:6.1f}x" if b is not None and c else ""
        print(f"  {name:30s} {fb} {fc} {ratio:>7s}")
    print(f"  {'wall, end to end (process)':30s} {w_b:9.2f} {w_c:9.2f} {w_b / w_c:6.2f}x   (baseline / current)")
    return 0


#: The full-grid nonlinear verification and the robustness corners together may add this share of the rest.
VERIFICATION_BUDGET = 0.30


def print_verification_share(res, total: float, design_extra: float | None = None) -> None:
    """The nonlinear verification (grid points and midpoints) and robustness stages against the rest of the run.

    "Adds" is measured against the run without them: their time over (total - their time). The
    number of nonlinear runs and the simulated time per wall second show what the stage does.
    ``design_extra`` [s] (:func:`robust_design_extra`): what designing against the robustness
    corners adds inside the design stage; it counts as robustness time.
    """
    keys = [k for k in res.timings if k.startswith("nonlinear verification") or "robust" in k]
    t_v = sum(res.timings[k] for k in keys)
    t_sim = sum(res.timings[k] for k in keys if k.startswith("nonlinear verification"))
    if design_extra is not None:
        print(f"  robust design: the corners add {design_extra:.2f} s to the design stage (measured apart, the "
              f"faster of two designs with and without them)")
        t_v += design_extra
        keys.append("robust design")
    rest = max(total - t_v, 1e-9)
    runs = list(res.verification_runs) + list(getattr(res, "midpoints", []) or [])
    sim_s = sum(float(r.metrics.get("horizon_s") or 0.0) for r in runs)
    print(f"  verification + robustness ({', '.join(keys)}): {t_v:.2f} s for {len(runs)} nonlinear runs "
          f"({len(res.verification_runs)} at grid points, {len(runs) - len(res.verification_runs)} between them; "
          f">= {sim_s:.1f} s simulated in {t_sim:.2f} s, {sim_s / max(t_sim, 1e-9):.0f}x real time)")
    print(f"  adds {100 * t_v / rest:.1f} % to the rest of the run ({rest:.2f} s); budget "
          f"{100 * VERIFICATION_BUDGET:.0f} % -> ratio {t_v / rest / VERIFICATION_BUDGET:.2f} of the budget")


if __name__ == "__main__":
    sys.exit(main())
