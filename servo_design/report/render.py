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

TEMPLATES = Path(__file__).parent / "templates"

CONTROLLER_LABELS = {"pid": "PID", "pi": "PI", "p": "P", "lqi": "LQI", "lqr": "LQR",
                     "state_feedback": "State feedback"}


def _env() -> jinja2.Environment:
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)),
                             autoescape=jinja2.select_autoescape(["html", "j2", "html.j2"], default=True),
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    env.filters["num"] = fmt_num
    env.filters["vs"] = fmt_vs
    env.filters["clabel"] = lambda c: CONTROLLER_LABELS.get(c, c)
    env.filters["abbr"] = lambda keys: " ".join(SPEC_ABBR.get(k, k) for k in keys)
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
    load_unit = ("bar", 1e-5) if result.load_axis == "p_L" else ("kN", 1e-3)
    details = []
    motor = bool(getattr(result, "is_motor", False))
    judged = {(v.point, v.controller, v.label): [f["text"] for f in v.failures] for v in result.verification_runs}
    for d in result.details:
        p = result.points[d.index]
        details.append({"index": d.index, "label": d.label, "figures": by_point.get(d.index, []),
                        "designs": p.designs, "point": p,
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
        "grid_text": f"{nx} positions x {nl} {'load pressures' if result.load_axis == 'p_L' else 'load forces'}",
        "positions_mm": [v * 1e3 for v in result.grid["positions"]],
        "loads_disp": [v * load_unit[1] for v in result.grid["loads"]],
        "load_unit": load_unit[0],
        "load_name": "load pressure p_L" if result.load_axis == "p_L" else "load force F_ext",
        "img": _img_data,
        "point_text": lambda p: _point_text(p, result.load_axis),
        "recovery_band_pct": _recovery_band_pct(result),
    }


def _recovery_band_pct(result) -> float:
    """The load-step recovery band of the run's specs [% of the peak deviation] (design.specs)."""
    from ..design.specs import LOAD_RECOVERY_BAND
    specs = ((getattr(result, "parameters", None) or {}).get("design") or {}).get("specs") or {}
    return 100.0 * specs.get("load_step_recovery_band", LOAD_RECOVERY_BAND)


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


def _point_text(p, load_axis: str) -> str:
    load = f"p_L = {p.p_L / 1e5:.1f} bar" if load_axis == "p_L" else f"F = {p.F_ext / 1e3:.2f} kN"
    return f"x_p = {p.x_p * 1e3:.1f} mm, {load}"


def _img_data(folder: Path, fref) -> str:
    data = (Path(folder) / fref.file).read_bytes()
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def render_html(result, figures, folder: Path) -> str:
    """The report as one self-contained HTML string."""
    env = _env()
    css = (TEMPLATES / "report.css").read_text(encoding="utf-8")
    ctx = build_context(result, figures)
    ctx["css"] = css
    ctx["folder"] = Path(folder)
    return env.get_template("report.html.j2").render(**ctx)


def render_report(result, figures, folder: str | Path, formats: Sequence[str] = ("html", "pdf")) -> list[Path]:
    """Write report.html and/or report.pdf into ``folder``; return the written paths."""
    folder = Path(folder)
    html = render_html(result, figures, folder)
    return write_documents(html, folder, "report", formats)


def write_documents(html: str, folder: str | Path, stem: str, formats: Sequence[str]) -> list[Path]:
    """Write ``html`` as ``<stem>.html`` and/or, through WeasyPrint, ``<stem>.pdf`` in ``folder``."""
    folder = Path(folder)
    out = []
    if "html" in formats:
        p = folder / f"{stem}.html"
        p.write_text(html, encoding="utf-8")
        out.append(p)
    if "pdf" in formats:
        import logging

        import weasyprint
        logging.getLogger("weasyprint").setLevel(logging.ERROR)
        logging.getLogger("fontTools").setLevel(logging.ERROR)
        p = folder / f"{stem}.pdf"
        # base_url is the output folder, and the HTML references nothing outside it
        weasyprint.HTML(string=html, base_url=str(folder)).write_pdf(str(p))
        out.append(p)
    return out
