"""Robustness of the fixed designs: their sampled loops on perturbed plants at the corners of a box.

``design.robustness: {bulk_modulus: x_E, mass: x_m, valve_frequency: x_v}`` spans the box of
plants with the effective bulk modulus E'(p) scaled by ``1 -+ x_E`` (in every bulk-modulus
model: :attr:`servo_design.components.Fluid.bulk_modulus_scale`), the moving mass (a motor:
its inertia) by ``1 -+ x_m`` and the valve's natural frequency by ``1 -+ x_v``. Each corner
plant is trimmed and linearized at the grid's operating points (the vectorized linearization,
one pass per corner) and the designed controller of every point, unchanged, closes its
sampled loop (hold and computation delay included) on it: the same margins, Ms and
closed-loop eigenvalues as the nominal verdict (:mod:`servo_design.margins`). The worst corner
of each point enters its verdict (:func:`robust_verdict`).

The corners are the usual worst cases of these parameters: omega_h grows with sqrt(E'/m)
and the loop gain at the hydraulic mode with it, the valve's phase lag with 1/f_v; a box
corner is where the three act together. Parameters inside the box are not checked.
"""
from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from ..design.specs import margin_failures

#: The box keys (design.robustness) in corner order.
KEYS = ("bulk_modulus", "mass", "valve_frequency")
#: Symbols of the corner labels ("E' x 0.7, m x 1.2, f_v x 0.8"); a motor's mass is its inertia J.
SYMBOLS = {"bulk_modulus": "E'", "mass": "m", "valve_frequency": "f_v"}
#: The source of every robustness failure text.
PREFIX = "robustness: "


def box_corners(box: dict[str, float]) -> list[dict[str, float]]:
    """The corners of the box as factors per key (keys with a variation of 0 left out).

    Parameters
    ----------
    box : dict of str to float
        Relative variations [-] per key of :data:`KEYS`, each in [0, 1).

    Returns
    -------
    list of dict
        ``2**k`` corners for ``k`` keys with a non-zero variation, e.g.
        ``{"bulk_modulus": 0.7, "mass": 1.2, "valve_frequency": 0.8}``; empty for an empty box.
    """
    for k, v in box.items():
        if k not in KEYS:
            raise ValueError(f"robustness box: unknown key {k!r}: expected {', '.join(KEYS)}")
        if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v < 1.0):
            raise ValueError(f"robustness box: {k} = {v!r}: expected a fraction in [0, 1)")
    keys = [k for k in KEYS if box.get(k, 0.0) > 0.0]
    if not keys:
        return []
    return [dict(zip(keys, f)) for f in itertools.product(*[(1.0 - box[k], 1.0 + box[k]) for k in keys])]


def corner_label(corner: dict[str, float], motor: bool = False) -> str:
    """``"E' x 0.7, m x 1.2, f_v x 0.8"`` (a motor: ``J x 1.2``)."""
    sym = dict(SYMBOLS, mass="J") if motor else SYMBOLS
    return ", ".join(f"{sym[k]} x {corner[k]:.4g}" for k in KEYS if k in corner)


def perturbed_plant(plant, corner: dict[str, float]):
    """The plant with the corner's factors applied (a new HydraulicServoPlant; the plant is unchanged).

    ``bulk_modulus`` scales E'(p) of the chambers, lines and supply node in any bulk-modulus
    model; ``mass`` the load and piston mass (not the oil mass, which the options may add),
    a motor's inertia; ``valve_frequency`` the spool's natural frequency.
    """
    kw = {}
    f = corner.get("bulk_modulus", 1.0)
    if f != 1.0:
        kw["fluid"] = dataclasses.replace(plant.fluid, bulk_modulus_scale=plant.fluid.bulk_modulus_scale * f)
    f = corner.get("mass", 1.0)
    if f != 1.0:
        if plant.motor is not None:
            kw["motor"] = dataclasses.replace(plant.motor, inertia=plant.motor.inertia * f)
        else:
            kw["load"] = dataclasses.replace(plant.load, mass=plant.load.mass * f)
            kw["cylinder"] = dataclasses.replace(plant.cylinder, piston_mass=plant.cylinder.piston_mass * f)
    f = corner.get("valve_frequency", 1.0)
    if f != 1.0:
        kw["valve"] = dataclasses.replace(plant.valve, natural_frequency=plant.valve.natural_frequency * f)
    return dataclasses.replace(plant, **kw) if kw else plant


def corner_grids(plant, positions, box: dict[str, float], load_pressures=None, load_forces=None,
                 outputs=("x_p",)) -> list:
    """The plants at the corners of the robustness box, each trimmed and linearized at the grid's
    operating points, as :func:`servo_design.linearization.linearize_grid` takes them.

    Parameters
    ----------
    plant : HydraulicServoPlant
        The nominal plant.
    positions : array_like
        Piston positions [m] (a motor: shaft angles [rad]).
    box : dict of str to float
        Relative variations per key of :data:`KEYS` (``config.robustness``).
    load_pressures, load_forces : array_like, optional
        The grid's second axis [Pa] or [N], as for ``linearize_grid``.

    Returns
    -------
    list of (dict, LinearGrid)
        Per corner of :func:`box_corners` its factors and its grid (empty for an empty box); the
        ``robust`` argument of :func:`servo_design.design.design_grid` takes the grids.
    """
    from ..linearization import linearize_grid
    kw = {"load_forces": load_forces} if load_forces is not None else {"load_pressures": load_pressures}
    return [(c, linearize_grid(perturbed_plant(plant, c), positions, outputs=outputs, **kw)) for c in box_corners(box)]


@dataclasses.dataclass
class RobustResult:
    """One method's sampled loops at every box corner and grid point.

    Attributes
    ----------
    box : dict of str to float
        The relative variations [-].
    corners : list of dict
        Factors per corner (:func:`box_corners`).
    margins : list of dict of ndarray (n1, n2)
        Per corner the batched margins of the sampled loop (``pm``, ``gm``, ``ms``, ``dmargin``,
        ``wc``, ``wpc`` [rad/s], ``stable``), as the design layer computes them nominally.
    motor : bool
        Labels say J (inertia) for the mass.
    """

    box: dict
    corners: list
    margins: list
    motor: bool = False

    def worst(self, i: int, j: int) -> dict:
        """The worst corner of point (i, j) per figure, for results.json (``robustness``).

        Unstable corners are listed; the margins are taken over the stable corners (the
        smallest |PM| and |GM_dB|, signs kept; the largest Ms; the smallest disk margin),
        each with its corner. None where no corner is stable.
        """
        lab = [corner_label(c, self.motor) for c in self.corners]
        st = [bool(m["stable"][i, j]) for m in self.margins]
        ok = [k for k, s in enumerate(st) if s]

        def pick(key, fn, by=lambda v: v):
            if not ok:
                return None, None
            k = fn(ok, key=lambda q: by(float(self.margins[q][key][i, j])))
            v = float(self.margins[k][key][i, j])
            return (v if math.isfinite(v) else None), lab[k]

        pm, pm_at = pick("pm", min, abs)
        gm, gm_at = pick("gm", min, abs)
        ms, ms_at = pick("ms", max)
        dm, dm_at = pick("dmargin", min)
        return {"box": dict(self.box), "n_corners": len(self.corners), "stable": all(st),
                "unstable_corners": [lab[k] for k, s in enumerate(st) if not s],
                "phase_margin_deg": pm, "phase_margin_corner": pm_at, "gain_margin_db": gm,
                "gain_margin_corner": gm_at, "sensitivity_peak": ms, "sensitivity_peak_corner": ms_at,
                "disk_margin": dm, "disk_margin_corner": dm_at}


def robust_verdict(res: RobustResult, specs) -> dict[tuple[int, int], list[str]]:
    """Failure texts per point (i, j) from the worst corners; no entry where every corner passes.

    The nominal rule (:func:`servo_design.design.specs.margin_failures`: a stable closed loop,
    |PM| and |GM_dB| at least their specs, Ms at most its spec, unrounded) at every corner.
    Each failed item names its worst corner: ``"robustness: phase margin |PM| 41.2 deg <
    45.0 deg (PM +41.2 deg at 38 Hz) at E' x 0.7, m x 1.2, f_v x 0.8"``.
    """
    out: dict[tuple[int, int], list[str]] = {}
    if not res.corners:
        return out
    n1, n2 = np.shape(res.margins[0]["pm"])
    hz = lambda v: float(v) / (2 * np.pi)  # noqa: E731
    pre = PREFIX
    for i in range(n1):
        for j in range(n2):
            w = res.worst(i, j)
            f = []
            if w["unstable_corners"]:
                n = len(w["unstable_corners"])
                f.append(f"{pre}closed loop unstable at {w['unstable_corners'][0]}"
                         + (f" ({n} of {w['n_corners']} corners)" if n > 1 else ""))
            ok = [k for k, m in enumerate(res.margins) if m["stable"][i, j]]
            if ok:
                k_pm = min(ok, key=lambda q: abs(float(res.margins[q]["pm"][i, j])))
                k_gm = min(ok, key=lambda q: abs(float(res.margins[q]["gm"][i, j])))
                k_ms = max(ok, key=lambda q: float(res.margins[q]["ms"][i, j]))
                inf = math.inf
                # one item per call: the other two at values that pass (|PM|, |GM| infinite, Ms 1)
                for k, vals in ((k_pm, lambda m: (m["pm"], inf, 1.0)), (k_gm, lambda m: (inf, m["gm"], 1.0)),
                                (k_ms, lambda m: (inf, inf, m["ms"]))):
                    m = {key: v[i, j] for key, v in res.margins[k].items()}
                    pm, gm, ms = (float(v) for v in vals(m))
                    for text in margin_failures(pm, gm, ms, specs, pre, hz(m["wc"]), hz(m["wpc"])):
                        f.append(f"{text} at {corner_label(res.corners[k], res.motor)}")
            if f:
                out[(i, j)] = f
    return out
