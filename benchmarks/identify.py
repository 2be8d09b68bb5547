"""Speed of a 3-parameter identify fit: the compiled simulator against control.input_output_response.

    python benchmarks/identify.py

The fit of data/identification/steps.csv (0.5 s at 2 kHz, x_p, p_A, p_B) for
the bulk modulus, the viscous friction and the rated flow, as
``servo-design identify`` runs it (target: <= 10 s). The same residual
driven through ``control.input_output_response`` (the plant's
``to_iosystem``, LSODA, the command given at the samples) is timed per
simulation; the ratio is per simulation and for the fit (its number of
simulations times that time: the full python-control fit is not run, it
would take that long).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from servo_design.config import load_config
from servo_design.identification.workflow import prepare_identification, run_identification

ROOT = Path(__file__).resolve().parents[1]


def main() -> dict:
    import control as ct
    cfg = load_config(ROOT / "configs" / "identification-rig.yaml")
    inputs = prepare_identification(cfg, str(ROOT / "configs" / "identification-rig.yaml"),
                                    [str(ROOT / "data" / "identification" / "steps.csv")],
                                    fit=["fluid.bulk_modulus.value", "friction.viscous", "valve.rated_flow"])
    cfg.identification["intervals"] = "jacobian"       # the fit alone (intervals: benchmarks/identify_coverage.py)
    from servo_design.identification import fit as F
    count = [0]
    simulate = F.Problem.simulate

    def counted(self, values, e):
        count[0] += 1
        return simulate(self, values, e)
    F.Problem.simulate = counted
    run_identification(inputs, progress=False)         # compile and warm up
    count[0] = 0
    t0 = time.perf_counter()
    run_identification(inputs, progress=False)
    t_fit = time.perf_counter() - t0
    nfev = count[0]
    exp = inputs.experiments[0]
    plant = cfg.build_plant()
    sys_ = plant.to_iosystem(outputs=("x_p", "p_A", "p_B"))
    from servo_design.identification.fit import Problem
    x0 = Problem(cfg, [], [exp], [{}], {}).start(plant, exp, 0)
    U = np.vstack([exp.u_v, np.zeros_like(exp.u_v)])
    t0 = time.perf_counter()
    ct.input_output_response(sys_, exp.t, U, x0, solve_ivp_method="LSODA", solve_ivp_kwargs={"rtol": 1e-6})
    t_io = time.perf_counter() - t0
    t_sim = t_fit / max(nfev, 1)
    print(f"identify fit (3 parameters + start offsets, 0.5 s at 2 kHz, two passes, statistics): {t_fit:.2f} s, "
          f"{nfev} simulations (target <= 10 s)")
    print(f"one simulation: compiled <= {1e3 * t_sim:.2f} ms (fit time / simulations), "
          f"control.input_output_response {t_io:.2f} s, ratio >= {t_io / t_sim:.0f}x")
    print(f"the same fit through input_output_response: ~{t_io * nfev:.0f} s (simulations x its time)")
    return {"fit_s": t_fit, "io_sim_s": t_io}


if __name__ == "__main__":
    main()
