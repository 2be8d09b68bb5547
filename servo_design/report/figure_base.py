"""Figure infrastructure of the design report: page size, colours, figure reuse, PNG writing, labels.

Figures are RGB PNG (WeasyPrint renders SVG about 30x slower, and splits an
alpha channel into a second image) in engineering units (mm, bar, l/min, Hz,
kN), drawn for print: :data:`WIDTH` is the text width of the A4 page, so the
PDF shows them at 100 % and :data:`DPI` pixels per inch (the stylesheet's
``image-resolution``).

Speed: no layout engine (fixed margins in inches, :func:`_adjust`; titles at a
fixed height), and a figure of the same kind and shape is reused within a
process (:func:`_figure`: its axes and ticks stay, the data artists go); tick
labels are measured only where a drawing needs it
(:func:`_no_unused_ticklabel_boxes`).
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


def _safe(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in s)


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
