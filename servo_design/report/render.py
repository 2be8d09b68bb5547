"""Fill the one report template and write report.html and report.pdf.

The HTML is self-contained: figures are embedded as base64 PNG data URIs and
the CSS is inlined, so the file opens offline. The PDF is WeasyPrint's
rendering of the same HTML with the print rules of the stylesheet (page
breaks before each section and each detail point). Every user string reaches
the template through Jinja2 autoescaping.
"""
from __future__ import annotations

import base64
import math
from pathlib import Path
from typing import Any, Sequence

import jinja2
import numpy as np

from ..results import CONTROLLER_LABELS  # one table of the labels (re-exported: render.CONTROLLER_LABELS)
from .plant_summary import halves, plant_key_figures, unit_text, unstated_rows, unstated_sources

TEMPLATES = Path(__file__).parent / "templates"


def _env() -> jinja2.Environment:
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)),
                             autoescape=jinja2.select_autoescape(["html", "j2", "html.j2"], default=True),
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    env.filters["num"] = fmt_num
    env.filters["vs"] = fmt_vs
    env.filters["clabel"] = lambda c: CONTROLLER_LABELS.get(c, c)
    env.filters["unit"] = unit_text
    env.filters["abbr"] = lambda keys: " ".join(SPEC_ABBR.get(k, k) for k in keys)
    env.globals["inf"] = float("inf")
    return env


#: Short names of spec keys for dense tables (legend printed under the table).
SPEC_ABBR = {"phase_margin": "PM", "gain_margin": "GM", "bandwidth": "BW", "crossover": "wc", "overshoot": "OS",
             "settling_time": "ts", "sensitivity_peak": "Ms", "stability": "unstable", "other": "other"}


def fmt_num(v: Any, digits: int = 3, unit: str = "") -> str:
    """Format a number for the report: ``n/a`` for None/NaN, ``inf`` kept readable."""
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    if math.isnan(f):
        return "n/a"
    if math.isinf(f):
        return "∞" if f > 0 else "-∞"
    if 10 ** digits <= abs(f) < 1e6:
        # whole numbers rounded to ``digits`` significant figures ("1100", not "1.1e+03", which
        # also overflowed the report's narrow table columns)
        s = f"{round(f, digits - 1 - int(math.floor(math.log10(abs(f))))):.0f}"
    else:
        s = f"{f:.{digits}g}"
    return f"{s} {unit}".strip()


def fmt_vs(v: Any, limit: Any, digits: int = 3) -> str:
    """A value shown beside its limit with the digits that tell the two apart (never rounded onto it:
    59.96 against 60 reads "59.96", 0.3041 against 0.3 "0.304"); :func:`fmt_num` otherwise."""
    try:
        f, g = float(v), float(limit)
    except (TypeError, ValueError):
        return fmt_num(v, digits)
    if not (math.isfinite(f) and math.isfinite(g)) or f == g:
        return fmt_num(v, digits)
    from ..design.specs import shown
    text = fmt_num(f, digits)
    if text == fmt_num(g, digits) or fmt_num(g, digits) == text.split()[0]:
        return shown(f, "", g).split(" ")[0]
    return text


def _scaled(m: dict, key: str, factor: float, digits: int = 3) -> str:
    v = m.get(key)
    if v is None or isinstance(v, bool):
        return "n/a"
    try:
        f = float(v)
    except (TypeError, ValueError):
        return "n/a"
    return fmt_num(f * factor, digits)


#: Controlled signal -> (final-error unit and factor, max-error unit and factor) of the verification table.
ERROR_UNITS = {"x_p": (("µm", 1e6), ("mm", 1e3)), "v_p": (("mm/s", 1e3), ("mm/s", 1e3)),
               "F_L": (("N", 1.0), ("N", 1.0)), "p_L": (("bar", 1e-5), ("bar", 1e-5))}
MOTOR_ERROR_UNITS = {"x_p": (("mrad", 1e3), ("deg", 180 / 3.141592653589793)),
                     "v_p": (("rpm", 60 / (2 * 3.141592653589793)), ("rpm", 60 / (2 * 3.141592653589793)))}


def error_units(signal: str = "x_p", motor: bool = False):
    """((final unit, factor), (max unit, factor)) of the tracking errors of a loop on ``signal``."""
    table = {**ERROR_UNITS, **(MOTOR_ERROR_UNITS if motor else {})}
    return table.get(signal, (("SI", 1.0), ("SI", 1.0)))


def _settling(m: dict) -> str:
    """Settling time [ms]; a step that has not settled by the end of its run reads so (it fails), not n/a."""
    ts = m.get("settling_time_s")
    ov = m.get("overshoot_pct")
    if (ts is None or (isinstance(ts, float) and math.isnan(ts))) and isinstance(ov, (int, float)) \
            and math.isfinite(ov):
        h = m.get("horizon_s")
        return f"not settled in {h * 1e3:.0f}" if isinstance(h, (int, float)) else "not settled"
    return _scaled(m, "settling_time_s", 1e3)


def metric_cells(m: dict, signal: str = "x_p", motor: bool = False) -> dict[str, str]:
    """Nonlinear-run metrics (SI) as display strings in engineering units (errors in the loop's signal)."""
    (_, f_fin), (_, f_max) = error_units(signal, motor)
    flags = [name for key, name in (("cavitation", "cavitation"), ("end_stop_contact", "end stop"),
                                    ("solver_failed", "solver failed")) if m.get(key)]
    sat = m.get("saturation_time_s") or 0.0
    if sat:
        flags.append(f"saturated {sat * 1e3:.0f} ms")

    def rng(a, b):
        return f"{_scaled(m, a, 1e-5)} … {_scaled(m, b, 1e-5)}"
    return {"rise_ms": _scaled(m, "rise_time_s", 1e3), "overshoot_pct": _scaled(m, "overshoot_pct", 1.0, 2),
            "settling_ms": _settling(m), "error_um": _scaled(m, "steady_state_error", f_fin),
            "tracking_max_mm": _scaled(m, "tracking_max", f_max),
            "deviation_mm": _scaled(m, "max_deviation_from_linear_m" if "max_deviation_from_linear_m" in m
                                    else "max_deviation_from_linear", f_max),
            "p_A_bar": rng("p_A_min", "p_A_max"), "p_B_bar": rng("p_B_min", "p_B_max"),
            "flags": ", ".join(flags) or "none"}


def build_context(result, figures) -> dict[str, Any]:
    """Template context: plain data only, read from the result."""
    secs: dict[str, list] = {}
    for fref in figures:
        secs.setdefault(fref.section, []).append(fref)
    by_point: dict[int, list] = {}
    for fref in secs.get("detail", []):
        by_point.setdefault(fref.point, []).append(fref)
    nx, nl = result.shape
    motor = bool(getattr(result, "is_motor", False))
    load_unit, load_name, pos = loop_units(result)
    details = []
    judged = {(v.point, v.controller, v.label): [f["text"] for f in v.failures] for v in result.verification_runs}
    for d in result.details:
        p = result.points[d.index]
        details.append({"index": d.index, "label": d.label, "figures": by_point.get(d.index, []),
                        "reason": getattr(d, "reason", ""),
                        "designs": p.designs, "point": p, "load_text": load_text(p, motor),
                        "traces": [{"controller": t.controller, "label": t.label,
                                    "failures": [x.split(": ", 1)[-1] for x in
                                                 judged.get((d.index, t.controller, t.label), [])],
                                    **metric_cells(t.metrics, getattr(t, "signal", "x_p"), motor)}
                                   for t in d.traces],
                        "error_units": error_units(getattr(d.traces[0], "signal", "x_p") if d.traces else "x_p",
                                                   motor)})
    groups: dict[str, list] = {}
    for row in result.parameter_table:
        groups.setdefault(row["section"], []).append(row)
    return {
        "r": result,
        "summary": result.summary(),
        "categories": [("linear", "Linear loop"), ("sampled", "Sampled loop"), ("nonlinear", "Nonlinear runs"),
                       ("robustness", "Robustness"), ("schedule", "Schedule between grid points")],
        "fig": secs,
        "details": details,
        "param_groups": groups,
        "param_columns": split_columns(list(groups.items())),
        "grid_text": (f"{nx} {pos['plural'] if nx > 1 else pos['singular']} x {nl} "
                      f"{'load pressure' if result.load_axis == 'p_L' else 'load ' + load_name.split(' ')[1]}"
                      f"{'s' if nl > 1 else ''}"),
        "pos": pos,
        "positions_disp": [v * pos["factor"] for v in result.grid["positions"]],
        "loads_disp": [v * load_unit[1] for v in result.grid["loads"]],
        "load_unit": load_unit[0],
        "load_factor": load_unit[1],
        "load_name": load_name,
        "freq_checks": frequency_check_rows(result),
        "control_laws": control_laws(result),
        "plant_rows": plant_key_figures(result),
        "unstated_columns": halves(unstated_rows(result)),
        "unstated_sources": unstated_sources(result),
        "knob_rows": knob_rows(result),
        "img": _img_data,
        "point_text": lambda p: _point_text(p, result.load_axis, motor),
        "recovery_band_pct": _recovery_band_pct(result),
    }


def _recovery_band_pct(result) -> float:
    """The load-step recovery band of the run's specs [% of the peak deviation] (design.specs)."""
    from ..design.specs import LOAD_RECOVERY_BAND
    specs = ((getattr(result, "parameters", None) or {}).get("design") or {}).get("specs") or {}
    return 100.0 * specs.get("load_step_recovery_band", LOAD_RECOVERY_BAND)


def frequency_check_rows(result) -> list[dict[str, Any]]:
    """Rows of the report's linearization-check table, one per detail point with a check."""
    from ..analysis.frequency_check import FLAG_DB, FLAG_DEG
    rows = []
    for d in result.details:
        fc = getattr(d, "frequency_check", None)
        if fc is None:
            continue
        rows.append({"label": d.label, "flagged": fc.flagged, "f_limit": fc.f_limit_hz, "signal": fc.signal,
                     "db": f"{fc.max_db:+.2f} dB at {fc.f_db_hz:.3g} Hz",
                     "deg": f"{fc.max_deg:+.1f} deg at {fc.f_deg_hz:.3g} Hz",
                     "amplitude_pct": 100 * fc.amplitude, "n": len(fc.frequencies_hz),
                     "controller": CONTROLLER_LABELS.get(fc.controller, fc.controller),
                     "flag_db": f"{FLAG_DB:g}", "flag_deg": f"{FLAG_DEG:g}"})
    return rows


#: What each tuning knob of a design means (servo_design.design.schedule.TUNING_KNOBS).
KNOB_MEANINGS = {"b": "set-point weight of the proportional term",
                 "c": "set-point weight of the derivative term",
                 "integral_cap": "the tuner's limit on w_c / w_i (integral corner below the crossover)",
                 "w_hp": "corner of the pressure feedback's high-pass s/(s + w_hp)",
                 "Q_integral_scale": "LQI weight on the integral of the error, relative to the default",
                 "R_scale": "LQ weight on the valve command, relative to the default",
                 "bandwidth_scale": "pole-placement bandwidth, relative to the default",
                 "hydraulic_damping": "damping ratio placed on the hydraulic poles"}


def knob_rows(result) -> list[dict[str, Any]]:
    """Per controller and tuning knob: unit, meaning and the range over the grid (not gains of the law)."""
    import numpy as np

    from ..results import split_knobs
    from .schedule import _gain_unit
    rows = []
    for c in result.controllers:
        for name, tab in split_knobs(result.schedules.get(c) or {})[1].items():
            v = np.asarray(tab, float)
            v = v[np.isfinite(v)]
            lo, hi = (float(v.min()), float(v.max())) if v.size else (math.nan, math.nan)
            rng = "n/a" if not v.size else (f"{lo:.4g}" if lo == hi else f"{lo:.4g} … {hi:.4g}")
            rows.append({"controller": c, "name": name, "unit": _gain_unit(name, result), "range": rng,
                         "meaning": KNOB_MEANINGS.get(name, "")})
    return rows


def control_laws(result) -> list[dict[str, str]]:
    """The control law of each controller as an equation, with its gains' units and sign conventions."""
    from ..results import split_knobs
    from .schedule import _gain_unit, loop_signal
    sig, motor = loop_signal(result), bool(getattr(result, "is_motor", False))
    out = []
    for c in result.controllers:
        tab = result.schedules.get(c) or {}
        names = list(split_knobs(tab)[0])
        units = ", ".join(f"{n} [{_gain_unit(n, result)}]" for n in names)
        if "Kp" in tab:
            # a term whose gain is 0 at every point is left out of the law and said so
            zero = [k for k in ("Ki", "Kd") if k in tab and not np.any(np.asarray(tab[k], float))]
            law = ("u_v = u_v0 + Kp (b r − y)" + ("" if "Ki" in zero else " + Ki ∫(r − y) dt")
                   + ("" if "Kd" in zero else " + Kd s/(Tf s + 1) (c r − y)")
                   + (" − K_pL s/(s + w_hp) p_L" if "K_pL" in tab else ""))
            note = (f"y = {sig}, e = r − y; the pressure feedback subtracts (K_pL > 0 damps the hydraulic mode), "
                    "p_L = p_A − α p_B" if "K_pL" in tab else f"y = {sig}, e = r − y")
            if zero:
                note += "; " + " and ".join(zero) + " = 0 at every grid point (the term is left out)"
        elif "K_i" in tab:
            states = [n[2:] for n in names if n.startswith("K_") and n != "K_i"]
            law = ("u_v = u_v0 + z − Σ K_s (ŝ − s_0),  ż = K_i (r − " + sig + ")")
            note = (f"s over {', '.join(states)}; ŝ the measured state or its observer estimate, s_0 its trim; "
                    "z in valve-command units")
        elif "k_r" in tab:
            states = [n[2:] for n in names if n.startswith("K_") and n != "k_r"]
            law = "u_v = u_v0 − Σ K_s (ŝ − s_0) + k_r (r − r_0)"
            note = f"s over {', '.join(states)}; ŝ the measured state or its observer estimate, s_0 its trim"
        else:
            continue
        out.append({"label": CONTROLLER_LABELS.get(c, c), "law": law, "units": units,
                    "note": note + "; deviations from each grid point's trim (u_v0 the trimmed valve command); "
                                   "u_v > 0 connects P→A and B→T ("
                                   + ("the motor turns in the positive sense" if motor else "the piston extends")
                                   + "), |u_v| ≤ the command limit"})
    return out


def split_columns(groups: list[tuple[str, list]]) -> list[list[tuple[str, list]]]:
    """``groups`` (name, rows) in order, cut into two consecutive columns of about equal height.

    A group's height is its rows plus its header and the gap below it; the cut
    minimises the taller column (the balance a CSS multi-column box would
    find, without its layout cost).
    """
    if len(groups) < 2:
        return [groups, []]
    heights = [len(rows) + 2 for _, rows in groups]
    total = sum(heights)
    cut = min(range(1, len(groups)), key=lambda k: max(sum(heights[:k]), total - sum(heights[:k])))
    return [groups[:cut], groups[cut:]]


def loop_units(result) -> tuple[tuple[str, float], str, dict[str, Any]]:
    """((load unit, SI factor), load name, position axis) in the actuator's own units.

    A cylinder: position x_p [mm], external force [kN]; a motor: shaft angle [rad] and load
    torque [N·m] (its "position" and "force" slots hold an angle and a torque).
    """
    motor = bool(getattr(result, "is_motor", False))
    if result.load_axis == "p_L":
        load_unit, load_name = ("bar", 1e-5), "load pressure p_L"
    elif motor:
        load_unit, load_name = ("N·m", 1.0), "load torque T_L"
    else:
        load_unit, load_name = ("kN", 1e-3), "load force F_ext"
    if motor:
        pos = {"name": "shaft angle θ", "unit": "rad", "factor": 1.0, "col": "θ [rad]", "singular": "shaft angle",
               "plural": "shaft angles"}
    else:
        pos = {"name": "x_p", "unit": "mm", "factor": 1e3, "col": "x_p [mm]", "singular": "position",
               "plural": "positions"}
    return load_unit, load_name, pos


def load_text(p, motor: bool = False) -> str:
    """The external load of a point: a force [kN], or a motor's load torque [N·m]."""
    return f"load torque T_L = {p.F_ext:.3g} N·m" if motor else f"F_ext = {p.F_ext / 1e3:.3g} kN"


def _point_text(p, load_axis: str, motor: bool = False) -> str:
    if motor:
        return f"p_L = {p.p_L / 1e5:.1f} bar" if load_axis == "p_L" else f"load torque {p.F_ext:.3g} N·m"
    load = f"p_L = {p.p_L / 1e5:.1f} bar" if load_axis == "p_L" else f"F = {p.F_ext / 1e3:.2f} kN"
    return f"x_p = {p.x_p * 1e3:.1f} mm, {load}"


def _img_data(folder: Path, fref) -> str:
    data = (Path(folder) / fref.file).read_bytes()
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def render_html(result, figures, folder: Path, inline: bool = True) -> str:
    """The report as one HTML string: self-contained (figures as data URLs), or with ``inline=False``
    linking the figures' files relative to ``folder``."""
    return _render_variants(result, figures, folder, (inline,))[0]


def _render_variants(result, figures, folder, inlines) -> list[str]:
    """The report's HTML once per entry of ``inlines`` (see :func:`render_html`), from one context."""
    ctx = build_context(result, figures)
    ctx["css"] = (TEMPLATES / "report.css").read_text(encoding="utf-8")
    ctx["folder"] = Path(folder)
    template = _env().get_template("report.html.j2")
    link = lambda folder, fref: fref.file  # noqa: E731
    return [template.render(**(ctx if inline else {**ctx, "img": link})) for inline in inlines]


def render_report(result, figures, folder: str | Path, formats: Sequence[str] = ("html", "pdf")) -> list[Path]:
    """Write report.html and/or report.pdf into ``folder``; return the written paths."""
    folder = Path(folder)
    # the PDF links the PNG files: WeasyPrint parses the 5 MB of base64 of the inlined figures ~0.5 s slower
    wanted = [(f, f == "html") for f in ("html", "pdf") if f in formats]
    htmls = _render_variants(result, figures, folder, [inline for _, inline in wanted])
    out = []
    for (fmt, _), html in zip(wanted, htmls):
        out += write_documents(html, folder, "report", (fmt,))
    return out


def write_documents(html: str, folder: str | Path, stem: str, formats: Sequence[str]) -> list[Path]:
    """Write ``html`` as ``<stem>.html`` and/or, through WeasyPrint, ``<stem>.pdf`` in ``folder``."""
    folder = Path(folder)
    out = []
    if "html" in formats:
        p = folder / f"{stem}.html"
        p.write_text(html, encoding="utf-8")
        out.append(p)
    if "pdf" in formats:
        from .pdf import write_pdf
        p = folder / f"{stem}.pdf"
        # base_url is the output folder, and the HTML references nothing outside it
        write_pdf(html, str(folder), str(p))
        out.append(p)
    return out
