"""Generate the bundled identification example data (run once; the CSVs are committed).

    python data/make_identification_data.py

The "machine" is configs/identification-rig.yaml with the parameters the
catalogue does not know (bulk modulus 1.05 GPa, viscous friction 4000 N s/m,
valve flow 17.5 l/min instead of 1.4 GPa, 2500 N s/m, 20 l/min), simulated by
servo_design's own simulator at 2 kHz with sensor noise (5 um on x_p,
0.3 bar on the pressures, seed 7). Files in data/identification/:
steps.csv and moves.csv (fit), check.csv (validation), chirp.csv (a
small-amplitude command chirp for the frequency-response estimate).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from servo_design.config import load_config
from servo_design.controller import open_loop
from servo_design.datafiles import write_signals
from servo_design.identification.model import plant_with
from servo_design.sim.closed_loop import rest_state, simulate
from servo_design.sim.scenarios import make_scenario

ROOT = Path(__file__).resolve().parents[1]
TRUTH = {"fluid.bulk_modulus.value": 1.05e9, "friction.viscous": 4000.0, "valve.rated_flow": 17.5 / 60000}
TS = 5e-4


def commands(name: str, t: np.ndarray) -> np.ndarray:
    """The valve command of each experiment [-]."""
    u = np.zeros_like(t)
    if name == "steps":
        for t0, v in ((0.02, 0.3), (0.15, -0.25), (0.32, 0.15)):
            u[t >= t0] = v
    elif name == "moves":
        for t0, v in ((0.03, -0.2), (0.12, 0.35), (0.22, -0.1), (0.36, 0.2)):
            u[t >= t0] = v
    elif name == "check":
        u = 0.2 * np.sin(2 * np.pi * 6 * t) * (t >= 0.02)
    else:                           # chirp: 2 to 150 Hz over the record, 3 % command
        f0, f1, d = 2.0, 150.0, t[-1]
        u = 0.03 * np.sin(2 * np.pi * (f0 * t + 0.5 * (f1 - f0) / d * t ** 2))
    return np.round(u, 12)


def main() -> None:
    cfg = load_config(ROOT / "configs" / "identification-rig.yaml")
    plant = plant_with(cfg, TRUTH)
    rng = np.random.default_rng(7)
    for name, duration in (("steps", 0.5), ("moves", 0.5), ("check", 0.5), ("chirp", 1.0)):
        t = np.arange(int(round(duration / TS)) + 1) * TS
        u = commands(name, t)
        sc = make_scenario("sampled", times=tuple(t), values=tuple(u), signal="u_v", duration=float(t[-1]))
        x0, _, _ = rest_state(plant, 0.15, 0.0)
        res = simulate(plant, open_loop(TS), sc, x0=x0, rtol=1e-7)
        x = np.asarray(res.x)
        cols = [("t", "s", res.t), ("u_v", "-", u),
                ("x_p", "mm", 1e3 * (x[:, 0] + 5e-6 * rng.standard_normal(t.size))),
                ("p_A", "bar", 1e-5 * (x[:, 2] + 3e4 * rng.standard_normal(t.size))),
                ("p_B", "bar", 1e-5 * (x[:, 3] + 3e4 * rng.standard_normal(t.size)))]
        if name == "chirp":
            cols.insert(3, ("v_p", "mm/s", 1e3 * x[:, 1]))
        write_signals(ROOT / "data" / "identification" / f"{name}.csv", cols)
        print(f"wrote data/identification/{name}.csv ({t.size} rows)")


if __name__ == "__main__":
    main()
