"""Figures of the design report, drawn from a :class:`~servo_design.results.RunResult`.

Every function here only reads result data (no simulation, no design, no
physics): the workflow evaluated every curve already. Figures are RGB PNG
(WeasyPrint renders SVG about 30x slower, and splits an alpha channel into a
second image) in engineering units (mm, bar, l/min, Hz, kN), drawn for print:
:data:`WIDTH` is the text width of the A4 page, so the PDF shows them at 100 %
and :data:`DPI` pixels per inch (the stylesheet's ``image-resolution``).

Speed: no layout engine (fixed margins in inches, :func:`_adjust`; titles at a
fixed height), and a figure of the same kind and shape is reused within a
process (:func:`_figure`: its axes and ticks stay, the data artists go), so the
detail-point figures after the first skip creating axes and ticks; the two
workers get the figures of one function as one task (:func:`worker_tasks`), so
that each figure is built once; tick labels are measured only where a drawing
needs it (:func:`_no_unused_ticklabel_boxes`). Text drawing (about a third of a
figure's time, in matplotlib's Agg text rendering) is what remains.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from ..results import loop_keys  # noqa: E402

DPI = 150            # pixels per inch of the PNGs, for print (report.css: image-resolution)
WIDTH = 186 / 25.4   # figure width [in]: the text width of the A4 page (210 mm - 2 x 12 mm margins)
PNG_COMPRESS = 3     # zlib level: within 3 % of the size at 6, about 30 % faster

CONTROLLER_LABELS = {"pid": "PID", "pi": "PI", "p": "P", "lqi": "LQI", "lqr": "LQR",
                     "state_feedback": "State feedback"}
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b")

plt.rcParams.update({"font.size": 8.5, "axes.titlesize": 9, "axes.labelsize": 8.5, "legend.fontsize": 7.5,
                     "xtick.labelsize": 7.5, "ytick.labelsize": 7.5, "axes.grid": True, "grid.alpha": 0.3,
                     "lines.linewidth": 1.3, "figure.dpi": DPI,
                     # a title at a fixed height: matplotlib otherwise measures the tick labels at every draw
                     "axes.titley": 1.0,
                     # glyphs as designed (hinting snaps them to a screen's pixel grid): for print, ~10 % faster
                     "text.hinting": "no_hinting", "text.hinting_factor": 1})

L_PER_MIN = 60000.0  # m^3/s -> l/min


@dataclass
class FigureRef:
    """A written figure: its id, report section, title, file (relative to the output folder), caption."""

    id: str
    section: str
    title: str
    file: str
    caption: str
    point: int | None = None


#: Figures kept for reuse in this process, by kind and shape (see :func:`_figure`).
_REUSE: dict[tuple, Any] = {}


def _figure(kind: str | None, nrows: int, ncols: int, height: float, **subplot_kw):
    """(figure, axes array nrows x ncols) of width :data:`WIDTH` and ``height`` inches, not in pyplot.

    With a ``kind``, the figure of the same kind and shape drawn before in this
    process comes back with its axes, ticks and scales kept and its data
    artists, legends and labels removed; axis limits autoscale again unless the
    caller sets them. A figure function that reuses must set everything that
    it varies on every call (it does: each one draws from scratch on the axes).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    key = (kind, nrows, ncols, round(height, 4), tuple(sorted(subplot_kw.items())))
    if kind is not None and key in _REUSE:
        fig, axs = _REUSE[key]
        for leg in list(fig.legends):
            leg.remove()
        for t in list(fig.texts):
            t.remove()
        for ax in list(fig.axes):            # axes added by the caller (a colour bar) go, the grid stays
            if not any(ax is a for a in axs.flat):
                ax.remove()
        for ax in axs.flat:
            _clear_data(ax)
        return fig, axs
    fig = Figure(figsize=(WIDTH, height), dpi=DPI)
    FigureCanvasAgg(fig)
    axs = fig.subplots(nrows, ncols, squeeze=False, **subplot_kw)
    if kind is not None:
        _REUSE[key] = (fig, axs)
    return fig, axs


def _clear_data(ax) -> None:
    """Remove what a figure function adds to ``ax`` (lines, patches, collections, texts, legend,
    titles and labels), keep the axes, ticks and scales, and let the limits autoscale again."""
    from matplotlib.transforms import Bbox
    for group in (ax.lines, ax.patches, ax.collections, ax.texts, ax.images):
        for a in list(group):
            a.remove()
    if ax.get_legend() is not None:
        ax.get_legend().remove()
    ax.set_title("")
    ax.set_xlabel("")
    ax.set_ylabel("")
    ax.set_axis_on()
    ax.dataLim.set(Bbox.null())
    ax.ignore_existing_data_limits = True
    ax.set_autoscale_on(True)
    ax.relim()


def _save_png(fig, path: Path) -> None:
    """Draw ``fig`` and write it as an RGB PNG at :data:`DPI` (no alpha channel: an opaque white
    figure gains nothing from it, and WeasyPrint would split it into a second image)."""
    from PIL import Image
    fig.set_dpi(DPI)
    _fix_label_positions(fig)
    with _no_unused_ticklabel_boxes(fig):
        fig.canvas.draw()
    w, h = fig.canvas.get_width_height(physical=True)
    rgb = Image.frombuffer("RGBA", (w, h), fig.canvas.buffer_rgba(), "raw", "RGBA", 0, 1).convert("RGB")
    rgb.save(path, format="PNG", dpi=(DPI, DPI), compress_level=PNG_COMPRESS)


#: Axis labels at fixed distances from the axes [in] (x label below, y label left of it): matplotlib
#: otherwise measures every tick label of the axis to place them, at every draw.
XLABEL_GAP, YLABEL_GAP = 0.27, 0.42


def _fix_label_positions(fig) -> None:
    """Place the bottom x labels and the left y labels of ``fig`` at :data:`XLABEL_GAP` and
    :data:`YLABEL_GAP` from their axes (in axes fractions of the axes' size now)."""
    w, h = fig.get_size_inches()
    for ax in fig.axes:
        pos = ax.get_position()
        if ax.xaxis.get_label_position() == "bottom" and ax.get_xlabel():
            ax.xaxis.set_label_coords(0.5, -XLABEL_GAP / max(pos.height * h, 1e-3))
        if ax.yaxis.get_label_position() == "left" and ax.get_ylabel():
            ax.yaxis.set_label_coords(-YLABEL_GAP / max(pos.width * w, 1e-3), 0.5)


@contextlib.contextmanager
def _no_unused_ticklabel_boxes(fig):
    """While drawing ``fig``: an axis measures its tick labels only to place an offset text below them.

    matplotlib's ``Axis.draw`` measures every tick label (a text layout each, about 10 % of a
    figure's drawing) for two uses: the axis label (placed at fixed coordinates here, see
    :func:`_fix_label_positions`) and the offset text, which a y axis places above the axes
    without them and an x axis needs only when there is one. Elsewhere (``get_tightbbox``) the
    axes measure as usual.
    """
    from matplotlib.axis import Axis, XAxis
    original = getattr(Axis, "_get_ticklabel_bboxes", None)
    axes = [a for ax in fig.axes for a in (ax.xaxis, ax.yaxis)] if original is not None else []

    def boxes(axis):
        def get(ticks, renderer):
            needs = (isinstance(axis, XAxis) and axis.major.formatter.get_offset()) or axis._autolabelpos
            return original(axis, ticks, renderer) if needs else ([], [])
        return get
    for a in axes:
        a._get_ticklabel_bboxes = boxes(a)
    try:
        yield
    finally:
        for a in axes:
            a.__dict__.pop("_get_ticklabel_bboxes", None)


def log_minor_ticks(ax) -> None:
    """Minor ticks of a log x axis at 2 and 5 of each decade only (eight per decade are as many
    tick artists as the rest of the figure), unlabelled."""
    from matplotlib.ticker import LogLocator, NullFormatter
    ax.xaxis.set_minor_locator(LogLocator(base=10.0, subs=(2.0, 5.0)))
    ax.xaxis.set_minor_formatter(NullFormatter())


def _adjust(fig, l=0.6, r=0.1, b=0.5, t=0.3, wspace=0.3, hspace=0.5):
    """Fixed margins in inches (a layout engine would re-measure every text, 2-3x slower to save)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=l / w, right=1 - r / w, bottom=b / h, top=1 - t / h, wspace=wspace, hspace=hspace)


def clabel(c: str) -> str:
    return CONTROLLER_LABELS.get(c, c)


def figure_jobs(result) -> list[tuple]:
    """(id, section, title, caption, point, function, args) of every report figure of ``result``."""
    jobs = [("summary_pass_fail", "summary", "Pass/fail over the envelope",
             "Each cell is a grid point; green: all specs met, red: at least one spec failed "
             "(the number counts the failed items: each spec of the linear and sampled loops, of every "
             "scenario on the nonlinear plant, every robustness corner item and every failing neighbouring "
             "midpoint of the schedule, as listed in the point's failures). The black frame marks the worst case.",
             None,
             fig_pass_fail, ())]
    if result.curves is not None:
        jobs.append(("valve_curves", "system", "Valve characteristics",
                     f"Load flow Q_L = (Q_A - Q_B)/2 of the valve with lap {result.curves.lap * 100:g} % "
                     "(p_A, p_B split symmetrically around (p_s + p_T)/2).", None, fig_valve, ()))
        jobs.append(("fluid_friction", "system", "Bulk modulus and friction",
                     f"Effective bulk modulus ({result.curves.bulk_model} model) and the Stribeck friction curve.",
                     None, fig_fluid_friction, ()))
    jobs.append(("maps_hydraulic", "maps", "Hydraulic natural frequency and damping",
                 "f_h = omega_h / 2 pi and zeta_h of the linearized plant at each grid point.", None,
                 fig_hydraulic_maps, ()))
    if result.controllers:
        jobs.append(("maps_design", "maps", "Margins and bandwidth over the grid",
                     "Gain margin, phase margin and closed-loop bandwidth of each local design, the values the "
                     "verdict and the summary use: the worse of the continuous loop and the sampled loop (the "
                     "controller with its hold). Hatched cells (red crosses when the grid has one row) fail "
                     "that panel's spec, judged on the unrounded value.", None, fig_design_maps, ()))
    for c in result.controllers:
        if result.schedules.get(c):
            from ..results import is_tuning_knob
            const = {n: v for n, v in constant_gains(result.schedules[c]).items() if not is_tuning_knob(n)}
            fixed = ("; the same at every point: " + ", ".join(f"{n} = {v:.4g} {_gain_unit(n, result)}"
                                                               for n, v in const.items()) if const else "")
            fixed += "; the tuning knobs are in the table above"
            jobs.append((f"schedule_{_safe(c)}", "schedule", f"Gain schedule: {clabel(c)}",
                         f"Gains of the local {clabel(c)} designs over the grid; the scheduled controller "
                         f"interpolates them multilinearly and holds the nearest value outside{fixed}.", None,
                         fig_schedule, (c,)))
    if frequency_check_points(result):
        jobs.append(("frequency_check", "freqcheck", "Linear plant against the nonlinear plant",
                     "Lines: the linear plant from the valve command to the controlled signal at each detail "
                     "point (the linearization the design used); circles: the sinestream estimate on the "
                     "nonlinear plant (closed loop, one small sine of the valve command per frequency, "
                     "correlated at its frequency). Right: their ratio against the linear plant with the "
                     "controller's hold, the figure the check judges; the band is the flag limit, the dotted "
                     "lines 0.5 f_h of each point.", None, fig_frequency_check, ()))
    from .detail import fig_bode, fig_loci, fig_sensitivity, fig_steps
    from .families import fig_family_bode, fig_family_locus, fig_family_steps
    for c in result.controllers if result.loops else ():
        lab, n = clabel(c), sum(1 for p in result.points if c in (result.loops.get(p.index) or {}))
        where = "θ" if result.is_motor else "x_p"
        key = (f"Colour: {where} (colour bar); line style: the load (legend); thick red outline, drawn on top: a "
               f"point where {lab} fails the verdict (none when every point fails: the legend says so).")
        jobs.append((f"family_{_safe(c)}_bode", "families", f"Open-loop Bode at every grid point: {lab}",
                     f"The loop L broken at the valve command at all {n} grid points. {key}", None,
                     fig_family_bode, (c,)))
        jobs.append((f"family_{_safe(c)}_locus", "families", f"Root loci at every grid point: {lab}",
                     "Closed-loop poles as the loop gain is scaled by k (lines), the design k = 1 (markers: one "
                     "shape per load); left the full view, right the view around the dominant poles, with "
                     f"damping-ratio rays and natural-frequency circles [Hz]. {key.replace('line style', 'line style and marker')}",
                     None, fig_family_locus, (c,)))
        jobs.append((f"family_{_safe(c)}_steps", "families", f"Steps at every grid point: {lab}",
                     "Left: the linear unit step of the local design at each point. Right: the first step "
                     "scenario of the scheduled controller on the nonlinear plant at each point, as a fraction "
                     "of the step, from the step on. Red dashed: the overshoot limit; green: the settling time "
                     f"and the 2 % band after it. {key}", None, fig_family_steps, (c,)))
    for k, d in enumerate(result.details):
        if d.loops:
            jobs.append((f"point{d.index}_bode", "detail", f"Open-loop Bode, {d.label}",
                         "Loop broken at the valve command. Circles: every gain crossover with its phase margin "
                         "as a bar to -180 deg; squares: every phase crossover with its gain margin as a bar to "
                         "0 dB; the labels are the crossings listed above.", d.index, fig_bode, (k,)))
            jobs.append((f"point{d.index}_sensitivity", "detail", f"Sensitivity and closed loop, {d.label}",
                         "|S| (solid) and |T| (dashed) of the loop broken at the valve command, with Ms at the "
                         "peak of |S| (triangle); |T_ry| from the reference to the controlled signal (dotted) "
                         "with the -3 dB bandwidth (diamond), the numbers of the table.", d.index,
                         fig_sensitivity, (k,)))
            jobs.append((f"point{d.index}_loci", "detail", f"Root locus, {d.label}",
                         "Closed-loop poles as the loop gain is scaled by k (lines), open-loop poles (x) and "
                         "zeros (o), the design's closed-loop poles (dots), on damping-ratio rays and "
                         "natural-frequency circles [Hz]; left the full view, right the view around the "
                         "dominant closed-loop poles.", d.index, fig_loci, (k,)))
        if d.traces or d.loops:
            jobs.append((f"point{d.index}_step", "detail", f"Closed-loop response, {d.label}",
                         "Per scenario: the scheduled controller on the nonlinear plant (solid) against the linear "
                         "prediction of the local design at this point (dashed; for a load step the linear "
                         "response to the force step), every controller on one time window; red dashed: the "
                         "overshoot limit, green: the settling time and the 2 % band after it; middle: the "
                         "valve command; right: the chamber pressures (and the supply pressure when the power "
                         "unit is modelled).", d.index, fig_steps, (k,)))
    return jobs


_JOB_RESULT = None


def _draw(job, figdir) -> FigureRef:
    fid, section, title, caption, point, fn, args = job
    res = _JOB_RESULT
    if section == "detail":                # (detail jobs carry the detail point's position, not the point)
        args = tuple(res.details[a] for a in args)
    fig = fn(res, *args)
    name = f"{fid}.png"
    _save_png(fig, Path(figdir) / name)
    return FigureRef(fid, section, title, f"figures/{name}", caption, point)


def _draw_indices(task):
    indices, figdir = task
    return [(i, _draw(_JOBS[i], figdir)) for i in indices]


def worker_tasks(jobs) -> list[list[int]]:
    """Job indices grouped into worker tasks: all figures drawn by the same function form one task
    (so that one worker draws them, creating that figure's axes and ticks once, :func:`_figure`),
    the largest tasks first, so that the two workers finish at about the same time."""
    groups: dict = {}
    for i, job in enumerate(jobs):
        groups.setdefault(job[5], []).append(i)
    return sorted(groups.values(), key=len, reverse=True)


_JOBS: list = []


def make_figures(result, figdir: Path, workers: int | None = None) -> list[FigureRef]:
    """Draw every report figure of ``result`` into ``figdir``; return their references in report order.

    ``workers`` > 1 draws in forked processes (matplotlib's Agg rendering is
    the slow part and is CPU bound); default: ``$SERVO_DESIGN_FIGURE_WORKERS``,
    else 2 when there are more than 6 figures. Drawing is serial when the
    process cannot fork safely (not a fork platform, a daemonic worker, or
    other threads running).
    """
    global _JOB_RESULT, _JOBS
    import os
    figdir = Path(figdir)
    jobs = figure_jobs(result)
    from ..procs import can_fork
    env = os.environ.get("SERVO_DESIGN_FIGURE_WORKERS")
    if workers is None:
        workers = int(env) if env else (min(2, os.cpu_count() or 1) if len(jobs) > 6 else 1)
    _JOB_RESULT, _JOBS = result, jobs
    try:
        if workers > 1 and can_fork():
            from concurrent.futures.process import BrokenProcessPool

            from ..procs import worker_pool
            try:
                # workers die with this process: a kill -9 while drawing leaves none behind
                with worker_pool(workers, "fork") as ex:
                    drawn = dict(r for rs in ex.map(_draw_indices, [(t, str(figdir)) for t in worker_tasks(jobs)])
                                 for r in rs)
                    return [drawn[i] for i in range(len(jobs))]
            except (BrokenProcessPool, OSError):
                pass  # e.g. no resources for a child: draw serially below
        return [_draw(j, figdir) for j in jobs]
    finally:
        _JOB_RESULT, _JOBS = None, []


def _safe(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in s)


# ---------------------------------------------------------------------------
# grid helpers
# ---------------------------------------------------------------------------
def _axes_info(result):
    motor = bool(getattr(result, "is_motor", False))
    if motor:                       # a motor: shaft angle and load torque
        x, xlab = np.asarray(result.grid["positions"], float), "shaft angle θ [rad]"
    else:
        x, xlab = np.asarray(result.grid["positions"]) * 1e3, "piston position x_p [mm]"
    if result.load_axis == "p_L":
        y, ylab = np.asarray(result.grid["loads"]) / 1e5, "load pressure p_L [bar]"
    elif motor:
        y, ylab = np.asarray(result.grid["loads"]), "load torque T_L [N·m]"
    else:
        y, ylab = np.asarray(result.grid["loads"]) / 1e3, "load force F_ext [kN]"
    return x, y, xlab, ylab


def _edges(v):
    v = np.asarray(v, float)
    if v.size == 1:
        return np.array([v[0] - 1.0, v[0] + 1.0]) if v[0] == 0 else np.array([v[0] * 0.9, v[0] * 1.1])
    mid = (v[1:] + v[:-1]) / 2
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def _grid_values(result, fn):
    nx, nl = result.shape
    Z = np.full((nx, nl), np.nan)
    for p in result.points:
        v = fn(p)
        Z[p.grid_index] = np.nan if v is None else v
    return Z


def _map(ax, result, Z, label, cmap="viridis", fail=None, fmt="{:.3g}"):
    """Colour map of Z (nx, nl) over the grid; a line plot when one axis has a single value."""
    x, y, xl, yl = _axes_info(result)
    nx, nl = Z.shape
    if nl == 1 or nx == 1:
        if nl == 1:
            ax.plot(x, Z[:, 0], "o-", color=COLORS[0])
            ax.set_xlabel(xl)
        else:
            ax.plot(y, Z[0, :], "o-", color=COLORS[0])
            ax.set_xlabel(yl)
        ax.set_ylabel(label)
        if fail is not None:
            xs = x if nl == 1 else y
            zz = Z[:, 0] if nl == 1 else Z[0, :]
            ff = fail[:, 0] if nl == 1 else fail[0, :]
            if ff.any():
                ax.plot(xs[ff], zz[ff], "x", color="#d62728", ms=8, mew=2, label="fails spec")
                ax.legend(loc="best")
        return
    finite = np.isfinite(Z)
    vmin, vmax = (float(np.nanmin(Z)), float(np.nanmax(Z))) if finite.any() else (0.0, 1.0)
    if vmax - vmin <= 1e-6 * max(abs(vmax), abs(vmin), 1e-300):  # constant: avoid a 1e-12 offset colour bar
        span = abs(vmax) * 0.05 or 1.0
        vmin, vmax = vmin - span, vmax + span
    m = ax.pcolormesh(_edges(x), _edges(y), Z.T, cmap=cmap, vmin=vmin, vmax=vmax, shading="flat",
                      edgecolors="white", linewidth=0.4)
    cb = ax.figure.colorbar(m, ax=ax, pad=0.02, fraction=0.08)
    cb.set_label(label)
    # tick labels with enough digits to tell neighbouring ticks apart (small ranges, e.g. zeta_h)
    from matplotlib.ticker import FormatStrFormatter
    ticks = cb.get_ticks()
    step = float(np.min(np.diff(ticks))) if len(ticks) > 1 else abs(vmax) or 1.0
    mag = max(abs(vmin), abs(vmax), 1e-300)
    if 1e-3 <= mag < 1e5:
        digits = int(max(0, -np.floor(np.log10(step)))) if step > 0 else 2
        cb.formatter = FormatStrFormatter(f"%.{min(digits, 6)}f")
    else:
        cb.formatter.set_useOffset(False)
    cb.update_ticks()
    ax.set_xlabel(xl)
    ax.set_ylabel(yl)
    ax.grid(False)
    if fail is not None and fail.any():
        ex, ey = _edges(x), _edges(y)
        for i, j in zip(*np.nonzero(fail)):
            ax.add_patch(plt.Rectangle((ex[i], ey[j]), ex[i + 1] - ex[i], ey[j + 1] - ey[j], fill=False,
                                       hatch="///", edgecolor="#d62728", lw=1.2))
    if nx * nl <= 40 and nx <= 7:
        # the values in the cells, in a font that fits the cell width (DejaVu Sans: digits 0.64 em,
        # a point 0.32 em), none below 5 pt
        texts = [["n/a" if not np.isfinite(Z[i, j]) else fmt.format(Z[i, j]) for j in range(nl)] for i in range(nx)]
        cell_pt = ax.get_position().width * ax.figure.get_figwidth() * 72 / nx
        em = max(sum(0.32 if ch in ".,:;" else 0.64 for ch in t) for row in texts for t in row)
        size = min(6.5, 0.7 * cell_pt / em)      # 30 % of the cell left free: neighbours never touch
        norm = (Z - vmin) / (vmax - vmin)
        for i in range(nx) if size >= 4.5 else ():
            for j in range(nl):
                dark = np.isfinite(norm[i, j]) and norm[i, j] < 0.45
                ax.text(x[i], y[j], texts[i][j], ha="center", va="center", fontsize=size,
                        color="white" if dark else "black")


# ---------------------------------------------------------------------------
# summary
# ---------------------------------------------------------------------------
def fig_pass_fail(result):
    """Per controller: the grid points passing the whole verdict (green), the number of failed items."""
    nc = max(len(result.controllers), 1)
    x, y, xl, yl = _axes_info(result)
    nx, nl = result.shape
    fig, axs = _figure(None, 1, nc, 2.3 if nl == 1 else 2.8)
    cmap = ListedColormap(["#d9534f", "#5cb85c"])
    summary = {r["controller"]: r for r in result.summary()}
    for ax, c in zip(axs[0], result.controllers):
        ok = _grid_values(result, lambda p: float(p.designs[c].meets_specs) if c in p.designs else None)
        nf = _grid_values(result, lambda p: len(p.designs[c].failed_specs) if c in p.designs else None)
        ex, ey = np.arange(nx + 1) - 0.5, np.arange(nl + 1) - 0.5
        ax.pcolormesh(ex, ey, ok.T, cmap=cmap, vmin=0, vmax=1, edgecolors="white", linewidth=0.5)
        for i in range(nx):
            for j in range(nl):
                if ok[i, j] == 0:
                    ax.text(i, j, f"{int(nf[i, j])}", ha="center", va="center", fontsize=6.5, color="white")
        w = summary[c]["worst_index"]
        if w is not None:
            wi, wj = divmod(w, nl)
            ax.add_patch(plt.Rectangle((wi - 0.5, wj - 0.5), 1, 1, fill=False, edgecolor="black", lw=1.8))
        ax.set_title(f"{clabel(c)}: {summary[c]['n_pass']}/{summary[c]['n_points']} pass")
        ax.set_xticks(range(nx), _tick_labels(x), rotation=90 if nx > 6 else 0)
        ax.set_yticks(range(nl), [f"{v:.3g}" for v in y])
        ax.set_xlabel(xl.replace("piston position ", ""))
        ax.set_ylabel(yl.replace("load pressure ", "").replace("load force ", ""))
        ax.grid(False)
        ax.set_aspect("auto")
    _adjust(fig, l=0.55, r=0.1, b=0.5, t=0.3, wspace=0.35)
    return fig


# ---------------------------------------------------------------------------
# system
# ---------------------------------------------------------------------------
def fig_valve(result):
    c = result.curves
    fig, ((a1, a2),) = _figure(None, 1, 2, 2.9)
    for k, (lev, q) in enumerate(zip(c.valve_pq_levels, c.valve_pq_Q_L)):
        a1.plot(c.valve_pq_p_L / 1e5, q * L_PER_MIN, color=COLORS[k % 6], label=f"x_v = {lev * 100:.0f} %")
        a1.plot(c.valve_pq_p_L / 1e5, -np.asarray(q)[::-1] * L_PER_MIN, color=COLORS[k % 6], ls=":", lw=1)
    a1.set_xlabel("load pressure p_L [bar]")
    a1.set_ylabel("load flow Q_L [l/min]")
    a1.set_title("Pressure-flow (dotted: negative x_v)")
    a1.legend(loc="upper right")
    for k, (lev, q) in enumerate(zip(c.valve_qx_levels, c.valve_qx_Q_L)):
        a2.plot(c.valve_qx_x_v * 100, q * L_PER_MIN, color=COLORS[k % 6], label=f"p_L = {lev / 1e5:.0f} bar")
    a2.set_xlabel("spool opening x_v [%]")
    a2.set_ylabel("load flow Q_L [l/min]")
    a2.set_title(f"Flow-signal, lap {c.lap * 100:g} %")
    a2.legend(loc="upper left")
    _adjust(fig, l=0.6, r=0.1, b=0.5, t=0.3, wspace=0.3)
    return fig


def fig_fluid_friction(result):
    c = result.curves
    fig, ((a1, a2),) = _figure(None, 1, 2, 2.7)
    a1.plot(c.bulk_p / 1e5, c.bulk_E / 1e9, color=COLORS[0], label=c.bulk_model)
    a1.set_xlabel("pressure p [bar]")
    a1.set_ylabel("effective bulk modulus E' [GPa]")
    a1.set_title("Bulk modulus")
    a1.set_ylim(bottom=0)
    a1.legend(loc="lower right")
    if getattr(c, "rotary", False):
        a2.plot(c.stribeck_v * 60 / (2 * np.pi), c.stribeck_F, color=COLORS[1], label="friction torque")
        a2.set_xlabel("shaft speed [rpm]")
        a2.set_ylabel("friction torque T_f [N m]")
    else:
        a2.plot(c.stribeck_v * 1e3, c.stribeck_F, color=COLORS[1], label="friction force")
        a2.set_xlabel("piston velocity v_p [mm/s]")
        a2.set_ylabel("friction force F_f [N]")
    a2.set_title("Stribeck friction")
    a2.legend(loc="lower right")
    _adjust(fig, l=0.6, r=0.1, b=0.5, t=0.3, wspace=0.3)
    return fig


# ---------------------------------------------------------------------------
# maps
# ---------------------------------------------------------------------------
def fig_hydraulic_maps(result):
    fig, ((a1, a2),) = _figure(None, 1, 2, 2.8)
    _adjust(fig, l=0.6, r=0.75, b=0.5, t=0.3, wspace=0.6)   # first: _map sizes the cell labels to the cells
    _map(a1, result, _grid_values(result, lambda p: p.natural_frequency_hz), "omega_h / 2 pi [Hz]", fmt="{:.1f}")
    a1.set_title("Hydraulic natural frequency f_h")
    _map(a2, result, _grid_values(result, lambda p: p.damping_ratio), "zeta_h [-]", cmap="magma", fmt="{:.3g}")
    a2.set_title("Hydraulic damping ratio zeta_h")
    return fig


def _verdict_value(key):
    """The value the verdict and the summary use: the worse of the continuous and the sampled loop."""
    from ..results import _achieved
    return lambda d: _achieved(d, key)


_DESIGN_COLS = (("gain_margin", "gain margin [dB]", _verdict_value("gain_margin"), "{:.1f}"),
                ("phase_margin", "phase margin [deg]", _verdict_value("phase_margin"), "{:.0f}"),
                ("bandwidth", "bandwidth [Hz]", _verdict_value("bandwidth"), "{:.1f}"))


def fig_design_maps(result):
    nc = max(len(result.controllers), 1)
    nl = result.shape[1]
    h = (2.0 if nl == 1 else 2.3) * nc + 0.3
    fig, axs = _figure(None, nc, 3, h)
    # first: _map fits the cell labels to the cells; one y label per row (the panels share the axes)
    _adjust(fig, l=0.6, r=0.6, b=0.5, t=0.3, wspace=0.5, hspace=0.75)
    for r, c in enumerate(result.controllers):
        for k, (key, lab, fn, fmt) in enumerate(_DESIGN_COLS):
            Z = _grid_values(result, lambda p: fn(p.designs[c]) if c in p.designs else None)
            fail = _grid_values(result, lambda p: float(key in loop_keys(p.designs[c])) if c in p.designs
                                else 0.0) > 0
            _map(axs[r, k], result, Z, lab, fail=fail, fmt=fmt)
            axs[r, k].set_title(f"{clabel(c)}: {lab.split(' [')[0]}")
            if k:
                axs[r, k].set_ylabel("")
    return fig


def fig_schedule(result, c):
    from ..results import is_tuning_knob
    tab = {n: v for n, v in result.schedules[c].items() if not is_tuning_knob(n)} or result.schedules[c]
    # a gain constant over the whole grid carries no schedule: named in the caption, not drawn;
    # tuning knobs are not gains of the law: the report lists them in a table
    names = [n for n in tab if not _constant(tab[n])] or list(tab)[:1]
    ncol = min(3, len(names))
    nrow = int(np.ceil(len(names) / ncol))
    fig, axs = _figure("schedule", nrow, ncol, 2.2 * nrow + 0.2)
    x, y, xl, yl = _axes_info(result)
    motor = bool(getattr(result, "is_motor", False))
    unit = "bar" if result.load_axis == "p_L" else ("N·m" if motor else "kN")
    sym = "p_L" if result.load_axis == "p_L" else ("T_L" if motor else "F")
    for k, name in enumerate(names):
        ax = axs[k // ncol, k % ncol]
        Z = np.asarray(tab[name], float)
        if len(x) == 1 and Z.shape[1] > 1:      # one position (a motor, a speed drive): the gain over the load
            ax.plot(y, Z[0, :], "o-", ms=3, color=COLORS[0])
        else:
            for j in range(Z.shape[1]):
                ax.plot(x, Z[:, j], "o-", ms=3, color=plt.cm.viridis(j / max(Z.shape[1] - 1, 1)),
                        label=f"{sym} = {y[j]:.3g} {unit}")
        gunit = _gain_unit(name, result)
        ax.set_title(f"{name} [{gunit}]")
        ax.set_xlabel(yl if len(x) == 1 and Z.shape[1] > 1 else xl)
        ax.set_ylabel(f"{name} [{gunit}]")
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4), useOffset=False)
        if len(x) == 1 and Z.shape[1] > 1:
            ax.set_xticks(y, _tick_labels(y))
        elif len(x) <= 6:     # ticks at the grid positions (one position: one tick, not five crowded ones)
            ax.set_xticks(x, _tick_labels(x))
        else:               # (a reused figure may hold the fixed ticks of an earlier call)
            from matplotlib.ticker import AutoLocator, ScalarFormatter
            ax.xaxis.set_major_locator(AutoLocator())
            ax.xaxis.set_major_formatter(ScalarFormatter())
    for k in range(len(names), nrow * ncol):
        axs[k // ncol, k % ncol].axis("off")
    h, lab = axs[0, 0].get_legend_handles_labels()
    if len(lab) > 1:
        fig.legend(h, lab, loc="lower center", ncol=min(len(lab), 5), frameon=False)
    _adjust(fig, l=0.7, r=0.1, b=0.5 + (0.35 if len(lab) > 1 else 0.0), t=0.3, wspace=0.55, hspace=0.75)
    return fig


def _constant(Z) -> bool:
    Z = np.asarray(Z, float)
    f = Z[np.isfinite(Z)]
    return f.size == 0 or float(np.ptp(f)) <= 1e-9 * max(float(np.max(np.abs(f))), 1e-300)


def constant_gains(tab: dict) -> dict[str, float]:
    """Gains of a schedule table that are the same at every grid point (for the caption)."""
    return {n: float(np.asarray(v, float).flat[0]) for n, v in tab.items() if _constant(v)}


def _gain_unit(name: str, result=None) -> str:
    """SI unit of a gain (:func:`servo_design.results.gain_unit`) in the loop of ``result``."""
    from ..results import gain_unit
    if result is None:
        return gain_unit(name)
    return gain_unit(name, loop_signal(result), bool(getattr(result, "is_motor", False)))


def loop_signal(result) -> str:
    """The controlled signal of the run's loop (x_p, v_p, F_L or p_L), from its resolved parameters."""
    from ..outputs.write import _controlled
    return _controlled(result)


def _tick_labels(values) -> list[str]:
    """Labels with as few decimals as keep neighbouring values apart (49.5, 50, 50.5 mm)."""
    v = np.asarray(values, float)
    for digits in range(0, 4):
        labels = [f"{x:.{digits}f}" for x in v]
        if len(set(labels)) == len(labels):
            return labels
    return [f"{x:.4g}" for x in v]


#: Controlled signal -> (scale to display, label) of the step figures; motors show the angle and speed.
_SIGNAL_AXES = {"x_p": (1e3, "x_p - x_p0 [mm]"), "v_p": (1e3, "v_p - v_p0 [mm/s]"),
                "F_L": (1e-3, "F_L - F_L0 [kN]"), "p_L": (1e-5, "p_L - p_L0 [bar]")}
_MOTOR_AXES = {"x_p": (180 / np.pi, "shaft angle - start [deg]"), "v_p": (60 / (2 * np.pi), "speed - start [rpm]")}


def _signal_axis(result, signal: str):
    """(scale, y label) of a controlled signal in the step figures."""
    motor = bool(getattr(result, "is_motor", False))
    table = {**_SIGNAL_AXES, **(_MOTOR_AXES if motor else {})}
    return table.get(signal, (1.0, f"{signal} - start [SI]"))


# ---------------------------------------------------------------------------
# linearization check (sinestream on the nonlinear plant)
# ---------------------------------------------------------------------------
#: Display unit and factor (SI -> display) of a controlled signal in the frequency-check figure.
_FRF_UNITS = {"x_p": ("mm", 1e3), "v_p": ("mm/s", 1e3), "F_L": ("kN", 1e-3), "p_L": ("bar", 1e-5)}
_FRF_MOTOR_UNITS = {"x_p": ("rad", 1.0), "v_p": ("rpm", 30.0 / np.pi)}


def frequency_check_points(result) -> list:
    """The detail points that carry a frequency check, in report order."""
    return [d for d in result.details if getattr(d, "frequency_check", None) is not None]


def fig_frequency_check(result):
    """Linear plant (lines) against the sinestream estimate on the nonlinear plant (markers), per detail point.

    Left: the plant's Bode from the valve command to the controlled signal, in engineering units per %
    of valve command. Right: the deviation estimate / ZOH-sampled linear plant (what the check
    judges), with the flag limits as a band.
    """
    from ..analysis.frequency_check import FLAG_DB, FLAG_DEG
    pts = frequency_check_points(result)
    fig, ((am, adm), (ap, adp)) = _figure(None, 2, 2, 4.4, sharex="col")
    sig = pts[0].frequency_check.signal
    units = {**_FRF_UNITS, **(_FRF_MOTOR_UNITS if getattr(result, "is_motor", False) else {})}
    unit, factor = units.get(sig, ("SI", 1.0))
    scale = factor / 100.0                       # per % of valve command
    for k, d in enumerate(pts):
        fc = d.frequency_check
        col = plt.cm.viridis(k / max(len(pts) - 1, 1)) if len(pts) > 6 else COLORS[k % 6]
        am.semilogx(fc.curve_hz, 20 * np.log10(np.abs(fc.curve) * scale), color=col, lw=1)
        ap.semilogx(fc.curve_hz, np.degrees(np.unwrap(np.angle(fc.curve))), color=col, lw=1)
        ph_lin = np.degrees(np.unwrap(np.angle(fc.curve)))
        ph_est = np.degrees(np.angle(fc.estimate))
        # put each estimate on the branch of the drawn linear phase at its frequency
        ref = np.interp(fc.frequencies_hz, fc.curve_hz, ph_lin)
        ph_est = ph_est + 360.0 * np.round((ref - ph_est) / 360.0)
        am.plot(fc.frequencies_hz, 20 * np.log10(np.abs(fc.estimate) * scale), "o", color=col, ms=4, mfc="none")
        ap.plot(fc.frequencies_hz, ph_est, "o", color=col, ms=4, mfc="none")
        dev = fc.estimate / fc.linear
        adm.semilogx(fc.frequencies_hz, 20 * np.log10(np.abs(dev)), "o-", color=col, ms=3, label=d.label)
        adp.semilogx(fc.frequencies_hz, np.degrees(np.angle(dev)), "o-", color=col, ms=3)
        for ax in (am, ap, adm, adp):
            ax.axvline(fc.f_limit_hz, color=col, lw=0.8, ls=":")
    for ax, lim, unit_d in ((adm, FLAG_DB, "dB"), (adp, FLAG_DEG, "deg")):
        ax.axhspan(-lim, lim, color="#5cb85c", alpha=0.15, lw=0)
        ax.axhline(0.0, color="k", lw=0.6)
        lo, hi = ax.get_ylim()
        ax.set_ylim(min(lo, -2 * lim), max(hi, 2 * lim))
    from matplotlib.ticker import FuncFormatter, NullFormatter
    f_lo = min(float(d.frequency_check.curve_hz[0]) for d in pts)
    f_hi = max(float(d.frequency_check.curve_hz[-1]) for d in pts)
    ticks = [v for v in (0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000) if f_lo <= v <= f_hi]
    for ax in (am, ap, adm, adp):
        ax.set_xlim(f_lo, f_hi)
        ax.set_xticks(ticks)
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
    am.set_ylabel(f"|G| [dB re 1 {unit} / %]")
    ap.set_ylabel("phase [deg]")
    ap.set_xlabel("frequency [Hz]")
    adm.set_ylabel("nonlinear / linear [dB]")
    adp.set_ylabel("nonlinear - linear [deg]")
    adp.set_xlabel("frequency [Hz]")
    am.set_title(f"Plant: valve command to {sig}")
    adm.set_title(f"Deviation (band: +-{FLAG_DB:g} dB, +-{FLAG_DEG:g} deg)")
    h, lab = adm.get_legend_handles_labels()
    longest = max(len(t) for t in lab)
    ncol = min(len(lab), 3 if longest <= 36 else 2 if longest <= 56 else 1)
    rows = int(np.ceil(len(lab) / ncol))
    fig.set_size_inches(WIDTH, 4.2 + 0.17 * rows)
    fig.legend(h, lab, loc="lower center", ncol=ncol, frameon=False, fontsize=7)
    _adjust(fig, l=0.7, r=0.1, b=0.55 + 0.17 * rows, t=0.3, wspace=0.35, hspace=0.12)
    return fig
