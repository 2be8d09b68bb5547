"""The sampled controllers of a run as plain arrays (controllers.npz and linear_models.mat).

The array layout is documented in docs/results.md.
"""
from __future__ import annotations

import numpy as np


# =============================================================================
# Controller export (docs/results.md, "controllers.npz")
# =============================================================================
#: How the scheduled law interpolates its tables (written beside the arrays).
SCHEDULE_RULE = ("multilinear in the scheduling axes, held at the nearest node outside; the trims of the "
                 "measured signals held from the nearest grid point (nodes on both sides of each midpoint)")


def controller_arrays(name: str, mg, controller, sample_time: float, u_limit: float) -> dict:
    """The sampled controller of one method at every grid point, as plain arrays for export.

    Parameters
    ----------
    name : str
        Key prefix ``c`` of the arrays (the method).
    mg : servo_design.design.schedule.MethodGrid
        The designs over the grid.
    controller : DiscreteController or None
        The scheduled law (its axes, p_L filter time constant and anti-windup gains).
    sample_time, u_limit : float
        [s] and [-].

    Returns
    -------
    dict of str to ndarray
        ``c_A (n1, n2, nk, nk)``, ``c_B (n1, n2, nk, 1+m)``, ``c_C (n1, n2, 1, nk)``,
        ``c_D (n1, n2, 1, 1+m)``, ``c_nk``, ``c_u0``, ``c_w0``, ``c_dt``, ``c_inputs``, ``c_u_limit``, ``c_computation_delay``, the
        continuous design ``c_cont_A .. c_cont_D``, and the schedule data ``c_schedule_*``. The law:
        ``x[n+1] = A x[n] + B w[n]``, ``u_v[n] = u0 + C x[n] + D w[n]``, ``w = [r - r0; y - y0]`` (SI).
    """
    c = name
    n1, n2, nk = mg.Ad.shape[0], mg.Ad.shape[1], mg.Ad.shape[-1]
    Dd = np.asarray(mg.Dd, float)
    w0 = np.asarray(mg.w0, float) if mg.w0 is not None else np.zeros(Dd.shape[:2] + (Dd.shape[-1],))
    u0 = np.asarray(mg.u_offset, float) + np.einsum("ijkm,ijm->ij", Dd, w0)
    out = {f"{c}_A": mg.Ad, f"{c}_B": mg.Bd, f"{c}_C": mg.Cd, f"{c}_D": Dd,
           f"{c}_nk": np.full((n1, n2), nk), f"{c}_u0": u0, f"{c}_w0": w0, f"{c}_dt": np.array(sample_time),
           f"{c}_inputs": np.array(list(mg.inputs)), f"{c}_u_limit": np.array(u_limit),
           f"{c}_cont_A": mg.A, f"{c}_cont_B": mg.B, f"{c}_cont_C": mg.C, f"{c}_cont_D": mg.D,
           f"{c}_schedule_rule": np.array(SCHEDULE_RULE),
           # samples of computation delay inside c_A .. c_D (its last states): a reader must not add it again
           f"{c}_computation_delay": np.array(int((mg.info or {}).get("computation_delay", 0)))}
    if controller is not None:
        out[f"{c}_schedule_axes"] = np.array(list(controller.schedule))
        for k, ax in enumerate(controller.schedule_grid):
            out[f"{c}_schedule_axis_{k}"] = np.asarray(ax, float)
        out[f"{c}_schedule_filter_tau"] = np.array(float(controller.schedule_tau))
        out[f"{c}_anti_windup"] = np.zeros(nk) if controller.Aw is None else np.asarray(controller.Aw, float)
    return {k: np.asarray(v) for k, v in out.items()}
