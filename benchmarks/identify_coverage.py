"""Coverage of the 95 % intervals of servo-design identify over seeded noise draws.

    python benchmarks/identify_coverage.py [--draws 100] [--intervals profile|bootstrap]

Each draw: a 0.5 s command staircase at 2 kHz on configs/identification-rig.yaml
with known parameters (bulk modulus 1.05 GPa, viscous friction 4000 N s/m,
rated flow 17.5 l/min), simulated once by the project's simulator; fresh
sensor noise per draw (5 um on x_p, 0.3 bar on p_A and p_B; noise levels
estimated from the data, as a user would); a fit of the three from 30-40 %
off; the recommended and the Jacobian interval checked against the truth.
Prints the coverage per parameter (expected about 95 %) and the time.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from servo_design.config import load_config
from servo_design.identification import fit as F
from servo_design.identification.data import Experiment, noise_estimate
from servo_design.identification.model import parameter

ROOT = Path(__file__).resolve().parents[1]
TRUTH = {"fluid.bulk_modulus.value": 1.05e9, "friction.viscous": 4000.0, "valve.rated_flow": 17.5 / 60000}
START = (1.35, 0.65, 1.3)
TS = 5e-4


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=100)
    ap.add_argument("--intervals", choices=("profile", "bootstrap"), default="profile")
    args = ap.parse_args(argv)
    cfg = load_config(ROOT / "configs" / "identification-rig.yaml")
    t = np.arange(1001) * TS
    u = np.zeros_like(t)
    for t0, v in ((0.02, 0.3), (0.15, -0.25), (0.32, 0.15)):
        u[t >= t0] = v
    base = Experiment("staircase", t, 0.0, u, None, None, {}, TS, True, 40)
    from servo_design.sim.closed_loop import rest_state
    from servo_design.identification.model import plant_with
    x0 = rest_state(plant_with(cfg, TRUTH), 0.15, 0.0)[0]
    rest = {"x_p": np.full(t.size, x0[0]), "p_A": np.full(t.size, x0[2]), "p_B": np.full(t.size, x0[3])}
    clean = F.Problem(cfg, [], [base.with_signals(rest)], [dict.fromkeys(rest, 1.0)], {}).predict(TRUTH, 0)
    sd = {"x_p": 5e-6, "p_A": 3e4, "p_B": 3e4}
    hits = {k: [0, 0] for k in TRUTH}
    t_wall = time.perf_counter()
    for draw in range(args.draws):
        rng = np.random.default_rng(1000 + draw)
        meas = {s: clean[s] + sd[s] * rng.standard_normal(t.size) for s in clean}
        exp = base.with_signals(meas)
        params = [parameter(cfg, k, initial=v * f) for (k, v), f in zip(TRUTH.items(), START)]
        pr = F.Problem(cfg, params, [exp], [{s: noise_estimate(y) for s, y in meas.items()}], {})
        res = F.fit(pr)
        blocks = pr.residual_blocks(pr.values(res.z))          # noise from the residuals, refit (as identify)
        pr.noise = [{s: pr.noise[0][s] * float(np.sqrt(np.mean(r * r))) for s, r in blocks[0].items()}]
        res = F.fit(pr, res.z)
        ci = (F.profile_intervals(pr, res) if args.intervals == "profile"
              else F.bootstrap_intervals(pr, res, 40, seed=draw)[0])
        cj = F.jacobian_intervals(pr, res)
        for k, (lo, hi), (jl, jh) in zip(TRUTH, ci, cj):
            hits[k][0] += lo <= TRUTH[k] <= hi
            hits[k][1] += jl <= TRUTH[k] <= jh
    wall = time.perf_counter() - t_wall
    print(f"{args.draws} draws, {args.intervals} intervals, {wall:.1f} s ({wall / args.draws:.2f} s per draw)")
    out = {}
    for k, (a, b) in hits.items():
        out[k] = (a / args.draws, b / args.draws)
        print(f"  {k:<28} coverage {args.intervals} {100 * a / args.draws:5.1f} %, Jacobian {100 * b / args.draws:5.1f} %")
    return out


if __name__ == "__main__":
    main()
