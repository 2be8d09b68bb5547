"""Derived figures of a resolved config.

Areas, the hydraulic natural frequency over the stroke, the pipeline rule, no-load velocities and
the forces a resting piston can hold (servo-design check prints them).
"""
from __future__ import annotations

from typing import Any, TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .run_config import RunConfig


def _hold_limits(c: dict[str, Any]) -> tuple[float, float, float, float]:
    """(F_min, F_max, p_L min, p_L max) a resting piston can hold with this supply."""
    from ..physics.cylinder import piston_areas
    cy, s = c["cylinder"], c["supply"]
    a_a, a_b = (float(a) for a in piston_areas(cy.bore, cy.rod, cy.type == "symmetric"))
    if c["motor"] is not None:
        from ..physics.motor import motor_displacement_per_radian
        a_a = a_b = float(motor_displacement_per_radian(c["motor"].displacement))
    alpha = a_b / a_a
    f_max = s.pressure * a_a - s.tank_pressure * a_b
    f_min = -(s.pressure * a_b - s.tank_pressure * a_a)
    return f_min, f_max, s.tank_pressure - alpha * s.pressure, s.pressure - alpha * s.tank_pressure


def derived_figures(cfg: RunConfig, n: int = 201) -> dict[str, Any]:
    """Areas, alpha, edge coefficients, omega_h over the stroke, pipeline rule per line [SI].

    omega_h is evaluated at rest along the stroke with the load force of
    ``load.force``: ``p_B = (p_s + p_T - p_L)/(1 + alpha)``, ``p_A = p_L + alpha p_B``
    (a critically lapped valve at null). ``f_max`` of the pipeline rule
    (eq. 4.3.19, ``l < c/(10 f_max)``) is the larger of the highest hydraulic
    natural frequency and the valve's natural frequency.
    """
    if "derived" in cfg._extra:
        return cfg._extra["derived"]
    plant = cfg.build_plant()
    a_a, a_b = plant.areas
    alpha = plant.area_ratio
    p_s, p_t = plant.supply_pressure, plant.supply.tank_pressure
    p_l = plant.load.force / a_a              # (a motor's load torque: the plant puts it there)
    p_b = (p_s + p_t - p_l) / (1.0 + alpha)
    p_a = p_l + alpha * p_b
    x = np.zeros((1 if plant.is_motor else n, 6))
    x[:, 0] = 0.0 if plant.is_motor else np.linspace(0.0, plant.cylinder.stroke, n)
    x[:, 2], x[:, 3] = p_a, p_b
    f_h = np.asarray(plant.natural_frequency(x)) / (2.0 * np.pi)
    i_min = int(np.argmin(f_h))
    rule = plant.line_rule
    v = plant.valve
    from ..physics.valve import no_load_velocity
    v_ext = float(no_load_velocity(v.rated_flow, v.rated_pressure_drop, a_a, alpha, p_s, p_t, True))
    v_ret = float(no_load_velocity(v.rated_flow, v.rated_pressure_drop, a_a, alpha, p_s, p_t, False))
    pu = plant.power_unit
    out = {
        "area_a_m2": a_a, "area_b_m2": a_b, "alpha": alpha, "edge_coefficients": list(plant.edge_coefficients),
        "base_volumes_m3": list(plant.base_volumes), "line_volumes_m3": list(plant.line_volumes),
        "p_A_rest_pa": p_a, "p_B_rest_pa": p_b,
        "f_h_min_hz": float(f_h[i_min]), "f_h_min_position_m": float(x[i_min, 0]), "f_h_max_hz": float(f_h.max()),
        "f_h_max_position_m": float(x[int(np.argmax(f_h)), 0]),
        "wave_speed_m_s": rule["wave_speed_m_s"], "f_max_hz": rule["f_max_hz"],
        "line_a_limit_m": rule["lines"]["a"]["limit_m"], "line_b_limit_m": rule["lines"]["b"]["limit_m"],
        "line_rule": rule, "n_states": plant.n_states, "is_motor": plant.is_motor,
        "power_unit": None if pu.type == "ideal" else (
            f"{pu.type.replace('_', ' ')}: supply pressure with nothing drawn {p_s / 1e5:.4g} bar"
            + (f", accumulator {pu.accumulator_volume * 1e3:.3g} l pre-charged to "
               f"{pu.accumulator_precharge / 1e5:.4g} bar" if pu.accumulator_volume > 0 else "")),
        "v_max_extend": v_ext, "v_max_retract": v_ret,
        "force_limits_n": list(_hold_limits(cfg.components)[:2]),
    }
    cfg._extra["derived"] = out
    return out
