"""Summary report of a sweep: figures from the rows, one template -> HTML and PDF.

Reads a :class:`servo_design.sweep.SweepResult` only; it never runs a design. A study is
drawn as grouped lines (one line per combination of the other swept values, so a 2-D
grid reads as a family of curves, never as points joined in index order); Monte-Carlo
samples as histograms with the spec limit and its failing side marked.
"""
from __future__ import annotations

import base64
import io
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from markupsafe import Markup, escape

from .render import CONTROLLER_LABELS, TEMPLATES, _env, fmt_num, write_documents

#: display factors for swept key paths (SI -> engineering unit)
DISPLAY = {"m": ("mm", 1e3), "Pa": ("bar", 1e-5), "m^3/s": ("l/min", 6e4), "m^3": ("l", 1e3),
           "Hz": ("Hz", 1.0), "kg": ("kg", 1.0), "N": ("N", 1.0), "N*s/m": ("N s/m", 1.0),
           "m^3/(s*Pa)": ("l/min/bar", 6e9)}

#: metric (the part of a column after the controller, without ".worst") -> (label, unit, rule);
#: rule "abs" means |value| >= limit passes (signed margins), "min" value >= limit, "max" value <= limit.
METRICS = {
    "phase_margin": ("phase margin", "deg", "abs"),
    "gain_margin": ("gain margin", "dB", "abs"),
    "bandwidth": ("bandwidth", "Hz", "min"),
    "overshoot": ("overshoot (linear)", "%", "max"),
    "settling_time": ("settling time (linear)", "s", "max"),
    "nl.step.overshoot_pct": ("nonlinear step: overshoot", "%", "max"),
    "nl.step.settling_time_s": ("nonlinear step: settling time", "s", "max"),
}
#: columns per table block: wider tables are split into blocks (index repeated) so each fits an A4 page
TABLE_COLUMNS = 8
_SECTIONS = ("fluid", "supply", "valve", "cylinder", "load", "friction", "lines", "power_unit", "motor",
             "environment")


def _unit(path: str) -> tuple[str, float]:
    from ..config import param_spec
    spec = param_spec(path)
    if spec is None:
        return "", 1.0
    u = spec.unit
    if spec.display and spec.display != u and u != "dB":     # the config's own display unit (E_max in GPa)
        from ..config import _converted
        try:
            f = _converted(1.0, u, spec.display)
            if math.isclose(_converted(2.0, u, spec.display), 2.0 * f):    # linear units only (not degC)
                return spec.display, f
        except Exception:  # a display unit pint cannot reach: the table below
            pass
    return DISPLAY.get(u, (u, 1.0))


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _num(v) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and v is not None else math.nan


def _metric_of(col: str) -> str | None:
    """``pid.phase_margin.worst`` -> ``phase_margin`` (None for a column without a known metric)."""
    parts = col.split(".", 1)
    if len(parts) != 2 or not parts[1].endswith(".worst"):
        return None
    m = parts[1][: -len(".worst")]
    return m if m in METRICS else None


def spec_limit(metric: str, specs) -> float | None:
    """The spec value a metric is judged against, in the row's unit (None: no limit)."""
    if specs is None:
        return None
    base = {"nl.step.overshoot_pct": "overshoot", "nl.step.settling_time_s": "settling_time"}.get(metric, metric)
    v = getattr(specs, base, None)
    if v is None:
        return None
    return 100.0 * float(v) if base == "overshoot" else float(v)


def _metric_columns(result) -> list[str]:
    return [c for c in result.columns if _metric_of(c) is not None
            and np.isfinite([_num(r.get(c)) for r in result.rows if r.get("ok")]).any()]


def _met_column(col: str) -> str:
    """The ``.met`` flag judging a ``.worst`` column (nonlinear: ``<c>.nl.step.overshoot.met``)."""
    c, m = col.split(".", 1)
    m = m[: -len(".worst")]
    m = {"nl.step.overshoot_pct": "nl.step.overshoot", "nl.step.settling_time_s": "nl.step.settling_time"}.get(m, m)
    return f"{c}.{m}.met"


def _title(col: str) -> str:
    c, m = col.split(".", 1)
    label, unit, _ = METRICS[_metric_of(col)]
    return f"{CONTROLLER_LABELS.get(c, c)}: worst {label} [{unit}]"


def _draw_limit(ax, metric: str, limit: float | None, *, vertical: bool) -> None:
    """The spec limit as a line, the failing side shaded (both signs for the signed margins)."""
    if limit is None:
        return
    rule = METRICS[metric][2]
    line = ax.axvline if vertical else ax.axhline
    span = ax.axvspan if vertical else ax.axhspan
    lo, hi = (ax.get_xlim() if vertical else ax.get_ylim())
    kw = dict(color="tab:red", lw=1.0, ls="--", zorder=1, label="spec limit")
    text = {"abs": f"|·| ≥ {limit:g}", "min": f"≥ {limit:g}", "max": f"≤ {limit:g}"}[rule]
    shown = -limit if rule == "abs" and lo < 0 and hi < limit else limit
    if rule == "abs":
        line(limit, **kw)
        if lo < 0:
            line(-limit, **{**kw, "label": None})
        span(max(-limit, lo), min(limit, hi), color="tab:red", alpha=0.08, zorder=0)
    elif rule == "min":
        line(limit, **kw)
        span(lo, min(limit, hi), color="tab:red", alpha=0.08, zorder=0)
    else:
        line(limit, **kw)
        span(max(limit, lo), hi, color="tab:red", alpha=0.08, zorder=0)
    if vertical:
        ax.annotate(f"spec {text}", (shown, 0.5), xycoords=("data", "axes fraction"), rotation=90, fontsize=6.5,
                    color="tab:red", ha="right", va="center", xytext=(-2, 0), textcoords="offset points")
    else:
        ax.annotate(f"spec {text}", (0.01, shown), xycoords=("axes fraction", "data"), fontsize=6.5,
                    color="tab:red", ha="left", va="bottom", xytext=(0, 1), textcoords="offset points")
    if vertical:
        ax.set_xlim(lo, hi)
    else:
        ax.set_ylim(lo, hi)


def _fit_limits(ax, values: np.ndarray, limit: float | None, rule: str, *, vertical: bool) -> None:
    """Axis limits that show the data and the spec line (for signed margins, the nearer sign's line)."""
    v = values[np.isfinite(values)]
    if not v.size:
        return
    pts = [v.min(), v.max()]
    if limit is not None:
        pts.append(-limit if rule == "abs" and np.median(v) < 0 else limit)
    lo, hi = min(pts), max(pts)
    pad = 0.08 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.1
    (ax.set_xlim if vertical else ax.set_ylim)(lo - pad, hi + pad)


def _groups(result, path: str, ok: list[dict]) -> list[tuple[str, list[dict]]]:
    """Rows grouped by the values of the other swept parameters (zip mode: one path, one group)."""
    others = [p for p in result.spec.study if p != path]
    if result.spec.study_mode == "zip" or not others:
        return [("", ok)]
    groups: dict[tuple, list[dict]] = {}
    for r in ok:
        groups.setdefault(tuple(_num(r.get(p)) for p in others), []).append(r)
    out = []
    for key in sorted(groups):
        label = ", ".join(f"{p} = {fmt_num(v * _unit(p)[1])} {_unit(p)[0]}".strip() for p, v in zip(others, key))
        out.append((label, groups[key]))
    return out


def _controllers(cols: list[str]) -> list[str]:
    """Controllers of the metric columns, in order of appearance (one figure each)."""
    return list(dict.fromkeys(c.split(".", 1)[0] for c in cols))


def _fails(rows: list[dict], col: str, limit: float | None, rule: str) -> tuple[np.ndarray, np.ndarray]:
    """(failed by the run's own flag, beyond the spec limit but without a flag in the row).

    A study row has no ``.met`` flag for the nonlinear step metrics (the run's verdict judges
    those through its own verification checks); those values are compared with the limit
    here, unrounded, and drawn apart so the figure never contradicts the verdict silently.
    """
    flag = [r.get(_met_column(col)) for r in rows]
    y = np.array([_num(r.get(col)) for r in rows])
    failed = np.array([f is False for f in flag])
    beyond = np.zeros(len(rows), bool)
    if limit is not None:
        bad = {"abs": np.abs(y) < limit, "min": y < limit, "max": y > limit}[rule]
        beyond = np.array([f is None for f in flag]) & bad
    return failed, beyond


def study_figures(result) -> list[tuple[str, str]]:
    """Worst-case specs against each swept parameter (one figure per controller), one line per
    value of the other parameters."""
    import matplotlib
    matplotlib.use("Agg")
    ok = [r for r in result.rows if r.get("ok")]
    mets = _metric_columns(result)
    figs = []
    for path in result.spec.study:
        if not np.isfinite([_num(r.get(path)) for r in ok]).any():
            continue
        for ctrl in _controllers(mets):
            figs.append(_study_figure(result, path, ctrl, ok, [m for m in mets if m.split(".", 1)[0] == ctrl]))
    return figs


def _study_panel(ax, result, path: str, m: str, groups, colours) -> bool:
    """One metric against ``path``; True if a value lies beyond the limit without a verdict flag."""
    unit, f = _unit(path)
    metric = _metric_of(m)
    limit = spec_limit(metric, getattr(result, "design_specs", None))
    beyond_any = False
    for (label, rows), colour in zip(groups, colours):
        x = np.array([_num(r.get(path)) * f for r in rows])
        y = np.array([_num(r.get(m)) for r in rows])
        failed, beyond = _fails(rows, m, limit, METRICS[metric][2])
        beyond_any |= bool(beyond.any())
        order = np.argsort(x)
        ax.plot(x[order], y[order], color=colour, lw=1.2, marker="o", ms=3.5, label=label or None, zorder=2)
        ax.scatter(x[failed], y[failed], s=70, facecolors="none", edgecolors="tab:red", linewidths=1.5, zorder=3)
        ax.scatter(x[beyond], y[beyond], s=70, marker="^", facecolors="none", edgecolors="tab:orange",
                   linewidths=1.5, zorder=3)
    allv = np.array([_num(r.get(m)) for rows in (g[1] for g in groups) for r in rows])
    _fit_limits(ax, allv, limit, METRICS[metric][2], vertical=False)
    _draw_limit(ax, metric, limit, vertical=False)
    ax.set_title(_title(m), fontsize=8)
    ax.set_xlabel(f"{path} [{unit}]" if unit else path, fontsize=7)
    ax.tick_params(labelsize=7)
    ax.ticklabel_format(axis="both", useOffset=False, style="plain")
    ax.grid(alpha=0.3)
    return beyond_any


def _study_figure(result, path: str, ctrl: str, ok: list[dict], mets: list[str]) -> tuple[str, str]:
    """One controller's metrics against ``path``, three panels a row, the legend in a spare panel."""
    import matplotlib.pyplot as plt
    groups = _groups(result, path, ok)
    colours = plt.cm.viridis(np.linspace(0.0, 0.85, max(len(groups), 1)))
    n = len(mets)
    cols = min(3, n)
    nrows = int(math.ceil(n / cols))
    spare = nrows * cols > n
    fig, axes = plt.subplots(nrows, cols, figsize=(8.0, 2.25 * nrows + (0 if spare else 0.6)), squeeze=False)
    beyond_any = False
    for ax, m in zip(axes.flat, mets):
        beyond_any |= _study_panel(ax, result, path, m, groups, colours)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    handles.append(plt.Line2D([], [], ls="none", marker="o", ms=8, mfc="none", mec="tab:red", mew=1.5))
    labels.append("spec failed (the run's verdict)")
    if beyond_any:
        handles.append(plt.Line2D([], [], ls="none", marker="^", ms=8, mfc="none", mec="tab:orange", mew=1.5))
        labels.append("beyond the spec limit, not\njudged by the run's verdict")
    for ax in list(axes.flat)[n:]:
        ax.set_axis_off()
    if spare:
        axes.flat[n].legend(handles, labels, loc="center", fontsize=7, frameon=False)
        fig.tight_layout()
    else:
        fig.legend(handles, labels, loc="lower center", ncol=min(3, len(labels)), fontsize=7, frameon=False)
        fig.tight_layout(rect=(0, 0.6 / (2.25 * nrows + 0.6) + 0.02, 1, 1))
    others = [p for p in result.spec.study if p != path]
    how = f"; one line per value of {', '.join(others)}" if others and result.spec.study_mode == "grid" else ""
    return (f"{CONTROLLER_LABELS.get(ctrl, ctrl)}: worst case over the envelope against {path}{how}. Dashed red: "
            "the spec limit, its failing side shaded", _png(fig))


def _mc_columns(result) -> list[str]:
    ok = [r for r in result.rows if r.get("ok")]
    return [c for c in result.columns if _metric_of(c) in ("phase_margin", "gain_margin", "nl.step.overshoot_pct",
                                                           "nl.step.settling_time_s")
            and np.isfinite([_num(r.get(c)) for r in ok]).any()]


def mc_figures(result) -> list[tuple[str, str]]:
    """Histograms of margins and step metrics over the samples, with the spec limit marked."""
    import matplotlib
    matplotlib.use("Agg")
    ok = [r for r in result.rows if r.get("ok")]
    if not ok:
        return []
    cols = _mc_columns(result)
    return [fig for c in _controllers(cols)
            for fig in _mc_figure(result, ok, [m for m in cols if m.startswith(c + ".")])]


def _mc_figure(result, ok: list[dict], mets: list[str]) -> list[tuple[str, str]]:
    """One controller's histograms."""
    import matplotlib.pyplot as plt
    specs = getattr(result, "design_specs", None)
    c = mets[0].split(".", 1)[0]
    n = len(mets)
    cols = min(2, n)
    nrows = int(math.ceil(n / cols))
    fig, axes = plt.subplots(nrows, cols, figsize=(8.0, 2.6 * nrows), squeeze=False)
    for ax, m in zip(axes.flat, mets):
        metric = _metric_of(m)
        y = np.array([_num(r.get(m)) for r in ok])
        y = y[np.isfinite(y)]
        if y.size:
            ax.hist(y, bins=min(30, max(5, y.size // 3)), color="tab:blue", alpha=0.8, zorder=2)
        limit = spec_limit(metric, specs)
        _fit_limits(ax, y, limit, METRICS[metric][2], vertical=True)
        _draw_limit(ax, metric, limit, vertical=True)
        met = [r.get(_met_column(m)) for r in ok]
        if limit is not None and any(v is not None for v in met):
            p = 100.0 * np.mean([bool(v) for v in met])
            ax.text(0.98, 0.95, f"meets spec: {p:.1f} %", transform=ax.transAxes, ha="right", va="top", fontsize=7,
                    bbox=dict(facecolor="white", edgecolor="0.8", pad=2))
        ax.set_xlabel(METRICS[metric][1] and f"[{METRICS[metric][1]}]", fontsize=8)
        ax.set_title(_title(m), fontsize=9)
        ax.set_ylabel("samples", fontsize=8)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
        if limit is not None:
            ax.legend(fontsize=7, loc="upper left")
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.tight_layout()
    return [(f"{CONTROLLER_LABELS.get(c, c)}: distribution over the samples (worst case over the envelope per "
             "sample; the nonlinear step at the "
             "envelope's centre). Dashed red: the spec limit, its failing side shaded", _png(fig))]


def _head(col: str) -> Markup:
    """Column head with break opportunities after the dots, and the display unit."""
    unit = ""
    if "." in col and col.split(".")[0] in _SECTIONS:
        unit = _unit(col)[0]
    elif _metric_of(col) is not None:
        unit = METRICS[_metric_of(col)][1]
    parts = col.split(".")
    text = Markup("<wbr>").join([escape(p + ".") for p in parts[:-1]] + [escape(parts[-1])])
    return text + (Markup(f" [{escape(unit)}]") if unit else Markup(""))


def _display_row(row: dict) -> dict:
    """A row with swept model parameters in engineering units (bar, mm, l/min)."""
    out = dict(row)
    for k, v in row.items():
        if "." in k and k.split(".")[0] in _SECTIONS and isinstance(v, (int, float)) and not isinstance(v, bool):
            out[k] = v * _unit(k)[1]
    return out


def table_columns(result) -> list[str]:
    """The report table's columns: the variant, the verdict, passing points and each worst metric."""
    lead = [c for c in ("index", "ok") if c in result.columns]        # a sample's seed: in sweep.csv
    swept = list(result.spec.study) if result.kind == "study" else [d.path for d in result.spec.uncertain]
    rest = [c for c in result.columns if c == "all_specs_met" or c.endswith(".n_pass")]
    mets = [c for c in result.columns if _metric_of(c) is not None]
    return lead + [c for c in swept if c in result.columns] + rest + mets


def table_blocks(cols: list[str], width: int = TABLE_COLUMNS) -> list[list[str]]:
    """Columns split into blocks of at most ``width`` (the index repeated in each) that fit a page."""
    key = [c for c in cols if c == "index"]
    rest = [c for c in cols if c != "index"]
    step = max(1, width - len(key))
    return [key + rest[i:i + step] for i in range(0, len(rest), step)] or [key]


def render_sweep_report(result, folder: Path, formats: Sequence[str] = ("html", "pdf")) -> list[Path]:
    """Write sweep_report.html / sweep_report.pdf into ``folder``."""
    figs = study_figures(result) if result.kind == "study" else mc_figures(result)
    env = _env()
    css = (TEMPLATES / "report.css").read_text(encoding="utf-8")
    cols = table_columns(result)
    fails = {c: _met_column(c) for c in cols if _metric_of(c) is not None}
    unmet = sorted((sum(1 for r in result.rows if r.get("ok") and r.get(k) is False), k)
                   for k in {c for c in result.columns if c.endswith(".met")})
    specs = getattr(result, "design_specs", None)
    shown_rows = result.rows[:200]
    marks = [{} for _ in shown_rows]       # cell classes: "fail" (the run's flag), "beyond" (limit, no flag)
    for c in fails:
        metric = _metric_of(c)
        failed, beyond = _fails(shown_rows, c, spec_limit(metric, specs), METRICS[metric][2])
        for k in range(len(shown_rows)):
            if failed[k] or beyond[k]:
                marks[k][c] = "fail" if failed[k] else "beyond"
    ctx: dict[str, Any] = {"r": result, "figs": figs, "css": css, "blocks": table_blocks(cols), "marks": marks,
                           "best_cols": [c for c in cols if c not in ("index", "ok")],
                           "heads": {c: _head(c) for c in cols}, "fails": fails,
                           "rows": [_display_row(r) for r in shown_rows],
                           "unmet": [(k, n) for n, k in sorted(unmet, reverse=True) if n],
                           "best": _display_row(result.best) if result.best else None, "fmt": fmt_num,
                           "prob": sorted(result.stats.get("probability", {}).items())}
    html = env.get_template("sweep.html.j2").render(**ctx)
    return write_documents(html, folder, "sweep_report", formats)
