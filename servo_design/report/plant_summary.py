"""Page 1's plant figures and the values the config did not state, as display text.

Read from the result (the resolved SI parameters, the derived figures and the grid points); no
physics is computed here. The rows go into the summary section of report.html.j2.
"""
from __future__ import annotations

import math
from typing import Any, Callable

Rows = list[tuple[str, str]]


def pretty_units(text: str) -> str:
    """Unit text as printed: ``mm^2/s`` -> ``mm²/s``, ``N*s/m`` -> ``N·s/m``, ``um`` -> ``µm``."""
    for a, b in (("^2", "²"), ("^3", "³"), ("*", "·"), (" um", " µm"), ("degC", "°C")):
        text = text.replace(a, b)
    return text


def unit_text(unit: str, section: str = "") -> str:
    """A parameter table's unit as printed; a motor's speeds in rad/s (its "1/s" is per radian)."""
    if section == "motor" and unit in ("1/s", "1/s^2"):
        unit = "rad/s" if unit == "1/s" else "rad/s^2"
    return pretty_units(f" {unit}")[1:] if unit else unit


def unstated_rows(result) -> list[dict[str, Any]]:
    """The result's unstated values for the table: units printed, a motor's speeds in rad/s, a short source."""
    out = []
    for u in getattr(result, "unstated", None) or []:
        text = pretty_units(u["shown"])
        if u["path"].startswith("motor.") and text.endswith(" 1/s"):
            text = text[:-4] + " rad/s"
        out.append({**u, "shown": text, "source": u["source"].split(" ")[0]})
    return out


def unstated_sources(result) -> list[str]:
    """The named sources (oils, valve presets) of the unstated values, for the note above the table."""
    return sorted({u["source"] for u in getattr(result, "unstated", None) or [] if u["source"] != "default"})


def halves(rows: list) -> list[list]:
    """``rows`` cut into two consecutive columns (the first one the longer); [] for no rows."""
    k = (len(rows) + 1) // 2
    return [rows[:k], rows[k:]] if rows else []


def span(values, fmt: str = "{:.3g}") -> str:
    """``lo … hi`` of the finite values (one value if both print alike), ``n/a`` if there is none."""
    v = [float(x) for x in values or [] if x is not None and math.isfinite(float(x))]
    if not v:
        return "n/a"
    lo, hi = fmt.format(min(v)), fmt.format(max(v))
    return lo if lo == hi else f"{lo} … {hi}"


def _mode(par, der, pts) -> Rows:
    if not pts:
        return []
    f = [p.natural_frequency_hz for p in pts]
    lo = min(range(len(pts)), key=lambda i: f[i] if math.isfinite(f[i]) else math.inf)
    return [("Hydraulic mode over the grid",
             f"f_h = {span(f)} Hz (ω_h = {span([2 * math.pi * x for x in f], '{:.4g}')} rad/s; lowest at "
             f"#{pts[lo].index}), ζ_h = {span([p.damping_ratio for p in pts], '{:.2g}')} "
             "(the hydraulic pole pair of the linearized plant)")]


def _valve(par, der, pts) -> Rows:
    v = par.get("valve") or {}
    if not v:
        return []
    lap = v.get("lap", 0.0)
    centre = "underlap" if lap < 0 else "overlap" if lap > 0 else "critical centre"
    return [("Valve", f"Q_N = {v['rated_flow'] * 6e4:.4g} l/min per land at Δp_N = "
                      f"{v['rated_pressure_drop'] / 1e5:.4g} bar, f_v = {v['natural_frequency']:.4g} Hz, "
                      f"ζ_v = {v['damping']:.3g}, lap {100 * lap:+.3g} % ({centre})"
                      + (f", preset {v['preset']}" if v.get("preset") else ""))]


def _actuator(par, der, pts) -> Rows:
    mot, cyl = par.get("motor"), par.get("cylinder") or {}
    if der.get("is_motor") and mot:
        return [("Motor", f"D = {mot['displacement'] * 1e6:.4g} cm³/rev ({der['area_a_m2'] * 1e6:.4g} cm³/rad), "
                          f"inertia J = {mot['inertia']:.4g} kg m²")]
    if not cyl:
        return []
    return [("Cylinder", f"{cyl.get('type', '')} {cyl['bore'] * 1e3:.4g}/{cyl['rod'] * 1e3:.4g} × "
                         f"{cyl['stroke'] * 1e3:.4g} mm; A_A = {der['area_a_m2'] * 1e4:.4g} cm², "
                         f"A_B = {der['area_b_m2'] * 1e4:.4g} cm², α = A_B/A_A = {der['area_ratio']:.4g}")]


def _supply(par, der, pts) -> Rows:
    sup, pu = par.get("supply") or {}, par.get("power_unit") or {}
    if not sup:
        return []
    tank = f"p_T = {sup['tank_pressure'] / 1e5:.4g} bar"
    if pu.get("type") in (None, "ideal"):
        return [("Supply", f"p_s = {sup['pressure'] / 1e5:.4g} bar, {tank}; ideal (constant supply pressure)")]
    acc = (f", accumulator {pu['accumulator_volume'] * 1e3:.3g} l pre-charged to "
           f"{pu['accumulator_precharge'] / 1e5:.4g} bar" if pu.get("accumulator_volume") else "")
    return [("Supply", f"power unit {pu['type'].replace('_', ' ')}: pump {pu['pump_flow'] * 6e4:.4g} l/min, "
                       f"relief {pu['relief_pressure'] / 1e5:.4g} bar{acc}; p_s is a state of the power unit; {tank}")]


def _lines(par, der, pts) -> Rows:
    shown = [f"{k.upper()} {ln['length']:.3g} m × {ln['diameter'] * 1e3:.3g} mm"
             for k, ln in (par.get("lines") or {}).items() if ln.get("length")]
    dist = [k.upper() for k, r in ((der.get("line_rule") or {}).get("lines") or {}).items() if r.get("distributed")]
    return [("Lines", (", ".join(shown) if shown else "none (valve on the actuator)")
             + (f"; distributed: {', '.join(dist)}" if dist else "; all lumped into the chamber volumes"))]


def _mass(par, der, pts) -> Rows:
    m = der.get("moving_mass_kg")
    if m is None:
        return []
    if der.get("is_motor"):
        return [("Moving inertia", f"{m:.4g} kg m²")]
    load, piston = (par.get("load") or {}).get("mass", 0.0), (par.get("cylinder") or {}).get("piston_mass", 0.0)
    oil = der.get("oil_mass_kg")
    text = f"load {load:.4g} kg" + (f" + piston {piston:.4g} kg" if piston else "")
    text += (f" + oil in chambers and lines {span(oil)} kg over the stroke (options.include_oil_mass)"
             if oil else "; the oil's mass is not counted")
    return [("Moving mass", text)]


def _fluid(par, der, pts) -> Rows:
    fl = par.get("fluid") or {}
    bm = fl.get("bulk_modulus") or {}
    if not bm:
        return []
    model = bm.get("model")
    name, e = ("E_max", bm.get("E_max")) if model in ("lee", "hoffmann") else ("E", bm.get("value"))
    return [("Fluid", (f"{fl['oil']}, " if fl.get("oil") else "")
             + f"{fl.get('temperature', math.nan):.3g} °C, ρ = {fl.get('density', math.nan):.4g} kg/m³; "
             f"bulk modulus model {model}" + (f", {name} = {e / 1e9:.3g} GPa" if e else "")
             + (f", air {100 * bm['air_fraction']:.3g} %" if model == "air" else ""))]


#: The rows of page 1's plant table, in order.
ROWS: tuple[Callable[..., Rows], ...] = (_mode, _valve, _actuator, _supply, _lines, _mass, _fluid)


def plant_key_figures(result) -> Rows:
    """(item, figures) rows of the plant that shape the design, in engineering units, for page 1.

    The hydraulic mode over the grid (f_h, omega_h, zeta_h at the grid points, the values the point
    table lists), valve, actuator, supply, lines, moving mass and fluid, from the resolved parameters.
    """
    par, der = result.parameters or {}, result.derived or {}
    return [row for f in ROWS for row in f(par, der, result.points)]
