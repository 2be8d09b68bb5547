"""The plant's figures for the report's system section: valve, bulk-modulus and friction
curves and the resolved parameter table (computed here; the report only draws them).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..physics import friction as _friction
from ..physics import valve as _valve
from ..physics.smooth import clip_unit
from ..results import Curves


def physics_curves(plant) -> Curves:
    """Evaluate valve, bulk-modulus and Stribeck curves of ``plant`` for the report."""
    th = plant.theta
    v, fl = plant.valve, plant.fluid
    ps, pt = plant.supply.pressure, plant.supply.tank_pressure
    k = plant.edge_coefficients

    def load_flow(x_v, p_l):
        # symmetric split of the load pressure around the mean of p_s and p_T
        pa, pb = (ps + pt + p_l) / 2.0, (ps + pt - p_l) / 2.0
        qa, qb = _valve.valve_flows(clip_unit(x_v), pa, pb, ps, pt, k, v.lap, v.opening_smoothing,
                                    v.transition_pressure)
        return (qa - qb) / 2.0

    p_l = np.linspace(-(ps - pt), ps - pt, 201)
    levels = np.array([0.25, 0.5, 0.75, 1.0])
    q_pq = np.array([load_flow(x, p_l) for x in levels])
    x_v = np.linspace(-1.0, 1.0, 401)
    p_levels = np.array([0.0, 1 / 3, 2 / 3]) * (ps - pt)
    q_qx = np.array([load_flow(x_v, pl_) for pl_ in p_levels])
    p = np.linspace(0.0, max(ps, 1e5) * 1.2, 200)
    from ..plant import bulk_modulus
    e = np.broadcast_to(bulk_modulus(p, th)[0], p.shape).astype(float)
    from ..plant import C_S, F_C, F_S, SIGMA, V_E
    # the friction the plant uses (a motor's torques are packed into the same slots)
    vmax = max(10 * th[C_S], 0.05)
    vel = np.linspace(-vmax, vmax, 801)
    f = _friction.friction_stribeck(vel, th[SIGMA], th[F_C], th[F_S], th[C_S], th[V_E])
    return Curves(p_l, levels, q_pq, x_v, p_levels, q_qx, p, e, fl.bulk_modulus_model, vel, np.asarray(f), v.lap,
                  rotary=plant.is_motor)


_SECTIONS = (("fluid", "Fluid"), ("supply", "Supply"), ("valve", "Valve"), ("cylinder", "Cylinder"),
             ("load", "Load"), ("friction", "Friction"), ("options", "Options"))


def parameter_table(plant) -> list[dict[str, Any]]:
    """Rows (section, key, description, value in display unit, unit, SI value, SI unit) of the plant."""
    from ..components import specs
    from ..units import from_si
    rows = []
    skip = {"cylinder", "load", "friction"} if plant.is_motor else set()
    comps = [(s, getattr(plant, s)) for s, _ in _SECTIONS if s not in skip]
    comps += [("lines.a", plant.lines.a), ("lines.b", plant.lines.b)]
    comps += [(f"lines.{k}", getattr(plant.lines, k)) for k in ("p", "t") if getattr(plant.lines, k).length > 0]
    if plant.is_motor:
        comps.insert(3, ("motor", plant.motor))
    if plant.environment.stiffness > 0 or plant.environment.damping > 0:
        comps.append(("environment", plant.environment))
    if plant.power_unit.type != "ideal":
        comps.insert(2, ("power_unit", plant.power_unit))
    for sec, comp in comps:
        for key, sp in specs(comp).items():
            val = getattr(comp, key)
            disp, unit = val, sp.unit
            if isinstance(val, (int, float)) and not isinstance(val, bool) and sp.display and sp.display != sp.unit:
                try:
                    disp, unit = from_si(val, sp.unit or "dimensionless", sp.display), sp.display
                except Exception:
                    disp, unit = val, sp.unit
            rows.append({"section": sec, "key": key, "description": sp.description, "value": _fmt(disp),
                         "unit": unit, "si": val, "si_unit": sp.unit})
    return rows


def _fmt(v) -> str:
    if isinstance(v, bool) or isinstance(v, str):
        return str(v)
    if isinstance(v, (tuple, list)):
        return ", ".join(_fmt(x) for x in v)
    if isinstance(v, (int, float)):
        if v == 0:
            return "0"
        return f"{v:.4g}"
    return str(v)


def derived_figures(plant) -> dict[str, Any]:
    a_a, a_b = plant.areas
    return {"area_a_m2": a_a, "area_b_m2": a_b, "area_ratio": plant.area_ratio,
            "edge_coefficients": list(plant.edge_coefficients), "base_volumes_m3": list(plant.base_volumes),
            "line_volumes_m3": list(plant.line_volumes), "moving_mass_kg": plant.moving_mass,
            "is_motor": plant.is_motor, "n_states": plant.n_states, "state_names": list(plant.state_names),
            "line_rule": plant.line_rule, "oil_mass_kg": _oil_mass_range(plant)}


def _oil_mass_range(plant) -> list[float] | None:
    """[least, most] oil mass moving with the piston over the stroke (eq. 4.3.22) [kg]; None if not counted."""
    if plant.is_motor or not plant.options.include_oil_mass:
        return None
    from ..physics.cylinder import chamber_volumes, oil_mass
    a_a, a_b = plant.areas
    x = np.array([0.0, plant.cylinder.stroke])
    v_a, v_b = chamber_volumes(x, a_a, a_b, plant.cylinder.stroke, *plant.base_volumes)
    m = np.asarray(oil_mass(plant.fluid.density, v_a, v_b), float)
    return [float(m.min()), float(m.max())]
