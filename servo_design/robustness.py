"""Robustness of a fixed design: the nominal controllers on a perturbed plant.

Used by Monte-Carlo sweeps (``servo_design.sweep``): the design is made once on
the nominal config; every sample rebuilds only the plant, relinearizes the same
grid, and checks the *nominal* controllers on it: linear margins at every grid
point, and the nonlinear scenarios of the config with the scheduled controller
at the centre of the envelope.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class NominalDesign:
    """Everything a sample needs from the nominal run (picklable)."""

    methods: list[str]
    local: dict[str, dict[tuple[int, int], dict]]  # method -> grid index -> controller arrays
    controllers: dict[str, Any]                     # method -> scheduled DiscreteController
    specs: Any
    shape: tuple[int, int]
    centre: tuple[int, int]


def _linear_grid(cfg, plant):
    from .stages import trim_and_linearize, grid_axes
    positions, axis, loads = grid_axes(cfg)
    return trim_and_linearize(plant, positions, loads, axis)


def nominal_design(cfg) -> NominalDesign:
    """Design every configured controller on the nominal plant and schedule it."""
    from .stages import design_points, schedule_design
    from .analysis.loops import design_at
    plant = cfg.build_plant()
    lin = _linear_grid(cfg, plant)
    specs = cfg.design_specs()
    n_x, n_p = lin.A.shape[:2]
    local, ctrl, methods = {}, {}, []
    for m in cfg.controllers:
        try:
            gd = design_points(lin, specs, m)
            local[m] = {(i, j): _plain_design(design_at(gd, (i, j), m), specs) for i in range(n_x) for j in range(n_p)}
            ctrl[m] = dataclasses.replace(schedule_design(gd, m, plant), info={})
            methods.append(m)
        except ValueError:
            continue
    if not methods:
        raise ValueError("monte_carlo: no controller could be designed on the nominal plant")
    return NominalDesign(methods, local, ctrl, specs, (n_x, n_p), (n_x // 2, n_p // 2))


def _plain_design(d, specs) -> dict[str, Any]:
    """The controller of a Design as plain arrays (python-control systems do not pickle)."""
    from .analysis.loops import controller_io
    n_ref, meas = controller_io(d, specs)
    k = d.system
    return {"A": np.asarray(k.A, float), "B": np.asarray(k.B, float), "C": np.asarray(k.C, float),
            "D": np.asarray(k.D, float), "n_ref": n_ref, "measured": list(meas)}


def evaluate_fixed_design(cfg, nominal: NominalDesign) -> dict[str, Any]:
    """Row of metrics of the nominal design on the plant of ``cfg``.

    Columns per controller: ``<c>.phase_margin.worst`` [deg], ``<c>.gain_margin.worst``
    [dB] over the grid (linear, fixed controller), ``<c>.stable`` (all points),
    ``<c>.nl.<scenario>.<metric>.worst`` from the nonlinear runs, the ``.met``
    flags against the specs, and ``all_specs_met``.
    """
    from . import analysis as an
    from .analysis.loops import PlainSS, plant_for
    plant = cfg.build_plant()
    lin = _linear_grid(cfg, plant)
    lin._alpha = plant.area_ratio
    s = nominal.specs
    row: dict[str, Any] = {}
    all_met = True
    for m in nominal.methods:
        pms, gms, stable = _grid_margins(an, lin, nominal.local[m], PlainSS, plant_for)
        # signed margins (python-control's convention): the worst is the smallest magnitude
        pm, gm = min(pms, key=abs), min(gms, key=abs)
        row[f"{m}.phase_margin.worst"] = pm
        row[f"{m}.gain_margin.worst"] = gm
        row[f"{m}.stable"] = stable
        row[f"{m}.phase_margin.met"] = bool(stable and abs(pm) >= s.phase_margin)
        row[f"{m}.gain_margin.met"] = bool(stable and abs(gm) >= s.gain_margin)
        row.update(_nonlinear(cfg, plant, nominal, m))
        all_met &= all(v for k, v in row.items() if k.startswith(f"{m}.") and k.endswith(".met"))
    row["all_specs_met"] = bool(all_met)
    return row


def _grid_margins(an, lin, local, PlainSS, plant_for):
    """Worst-case margins of fixed local controllers on the plants of ``lin``.

    All loops are evaluated on one frequency grid (dense at every lightly
    damped pole pair), every crossing found there and refined on the exact
    response in one batch (:func:`margins.margins_batch`); per point the signed
    PM and GM of smallest magnitude. Stability comes from the closed-loop eigenvalues.
    """
    from . import margins as mgn
    loops, poles, stable = [], [], True
    for ij, d in local.items():
        k = PlainSS(d["A"], d["B"], d["C"], d["D"])
        P = plant_for(lin, ij, d["measured"])
        loops.append((P, k, d["n_ref"]))
        A_cl = an.closed_loop(P, k, d["n_ref"])[0]
        ev = np.linalg.eigvals(A_cl)
        poles.append(np.concatenate([np.linalg.eigvals(P.A), ev]))
        stable &= bool(np.all(ev.real < an.MARGINAL * max(1.0, float(np.max(np.abs(ev))))))
    omega = an.frequency_grid(np.concatenate(poles))
    L = np.array([an.loop_response(P, k, omega, n_ref=n) for P, k, n in loops])

    def Lfun(q, w):
        out = np.empty(q.size, complex)
        for k_ in np.unique(q):
            at = q == k_
            P, k, n = loops[k_]
            out[at] = an.loop_response(P, k, w[at], n_ref=n)
        return out
    b, _ = mgn.margins_batch(omega, L, Lfun)
    return [float(x) for x in b["pm"]], [float(x) for x in b["gm"]], stable


def _nonlinear(cfg, plant, nominal, m) -> dict[str, Any]:
    """Nonlinear scenarios at the centre point with the nominal scheduled controller."""
    from .sim.closed_loop import simulate
    from .sim.scenarios import REFERENCE_STEPS, scenario_for
    from .results import PointEntry
    from .operating import trim
    from .stages import grid_axes
    i, j = nominal.centre
    positions, axis, loads = grid_axes(cfg)
    x_p = float(positions[i])
    kw = {"p_L": float(loads[j])} if axis == "p_L" else {"F_ext": float(loads[j])}
    op = trim(plant, x_p, **kw)
    p = PointEntry(0, (i, j), x_p, float(op.p_L), float(op.p_A), float(op.p_B), float(op.x_v), float(op.F_ext),
                   0.0, 0.0, np.zeros(0), {})
    out: dict[str, Any] = {}
    s = nominal.specs
    for sc in cfg.scenarios:
        if sc["type"] not in ("step", "load_step", *REFERENCE_STEPS):
            continue
        r = simulate(plant, nominal.controllers[m], scenario_for(sc, p, plant, signal=s.controlled))
        met = r.metrics()
        base = f"{m}.nl.{sc['type']}"
        for k in ("overshoot_pct", "settling_time_s", "steady_state_error", "saturation_time_s"):
            v = met.get(k)
            if isinstance(v, (int, float, np.floating)) and not isinstance(v, bool):
                key = f"{base}.{k}.worst"
                out[key] = max(float(v), out.get(key, -np.inf))
        # the lowest chamber pressure (cavitation margin) and supply pressure: the lowest is the worst
        lows = {"p_min": min((met[k] for k in ("p_A_min", "p_B_min") if met.get(k) is not None), default=None),
                "p_S_min": met.get("p_S_min")}
        for k, v in lows.items():
            if v is not None:
                key = f"{base}.{k}.worst"
                out[key] = min(float(v), out.get(key, np.inf))
        if sc["type"] != "load_step":
            ov = out.get(f"{base}.overshoot_pct.worst")
            out[f"{base}.overshoot.met"] = bool(ov is not None and np.isfinite(ov) and ov <= 100 * s.overshoot)
            if s.settling_time:
                ts = out.get(f"{base}.settling_time_s.worst")
                out[f"{base}.settling_time.met"] = bool(ts is not None and np.isfinite(ts) and ts <= s.settling_time)
        out[f"{base}.cavitation"] = bool(met.get("cavitation", False))
    return out
