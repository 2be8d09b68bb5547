"""Family figures: per controller, every grid point's Bode of L, root locus and step in one figure.

Colour is the piston position x_p (a colour bar with the grid's positions), line
style (and, for poles, the marker) the load of the point (a legend), so that a
curve names its point. Points that fail the verdict of that controller are
drawn on top over a thick red outline, unless every point fails (then the outline tells
nothing and would hide the curves; the legend says so). Every curve of a kind is one
``LineCollection`` (one artist, not one per point: the figures stay fast on
large grids).
"""
from __future__ import annotations

import numpy as np

from .envelope import _axes_info
from .figure_base import _adjust, _figure, clabel, log_minor_ticks

#: Line styles and pole markers by load index (they repeat beyond six loads).
STYLES = ("-", (0, (5, 2)), (0, (1, 1.5)), (0, (6, 2, 1, 2)), (0, (2, 3)), (0, (8, 2, 1, 2, 1, 2)))
MARKERS = ("o", "s", "^", "D", "v", "P")
FAIL = "#d62728"


def point_colors(n: int) -> list:
    """``n`` colours of the positions (viridis without its pale yellow end)."""
    import matplotlib
    cmap = matplotlib.colormaps["viridis"]
    return [cmap(0.9 * k / max(n - 1, 1)) for k in range(n)]


def members(result, c: str) -> list[tuple]:
    """(point, loop, failing, colour, style index) of every grid point with a loop of controller ``c``."""
    nx, nl = result.shape
    cols = point_colors(nx)
    out = []
    for p in result.points:
        L = (result.loops.get(p.index) or {}).get(c)
        de = p.designs.get(c)
        if L is None or de is None:
            continue
        i, j = p.grid_index
        out.append((p, L, not de.meets_specs, cols[i], j))
    return out


def marked(fail_mask) -> list:
    """The failing points to outline: all of ``fail_mask``, or none when every point fails."""
    fail_mask = [bool(f) for f in fail_mask]
    return [False] * len(fail_mask) if fail_mask and all(fail_mask) else fail_mask


def _collections(ax, curves, fail_mask, colors, styles, lw=1.0):
    """Draw ``curves`` ((n_k, 2) arrays) as collections: all, then the failing ones on top over red."""
    from matplotlib.collections import LineCollection
    fail_mask = marked(fail_mask)
    ok = [k for k in range(len(curves)) if not fail_mask[k]]
    bad = [k for k in range(len(curves)) if fail_mask[k]]
    if ok:
        ax.add_collection(LineCollection([curves[k] for k in ok], colors=[colors[k] for k in ok],
                                         linestyles=[styles[k] for k in ok], linewidths=lw, zorder=2))
    if bad:
        ax.add_collection(LineCollection([curves[k] for k in bad], colors=FAIL, linewidths=lw + 2.4,
                                         alpha=0.55, zorder=3))
        ax.add_collection(LineCollection([curves[k] for k in bad], colors=[colors[k] for k in bad],
                                         linestyles=[styles[k] for k in bad], linewidths=lw + 0.3, zorder=4))


def _key(fig, result, rect, n_fail: int, markers: bool = False, n_all: int | None = None, failing=(),
         steps: bool = False) -> None:
    """The colour bar of x_p (ticks at the grid positions) and the legend of the loads and of failing
    (``n_fail`` of the ``n_all`` points drawn, ``failing`` their indices; all failing: said in words,
    no outline); ``steps``: also the step figure's spec lines."""
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.cm import ScalarMappable
    from matplotlib.lines import Line2D
    x, y, xl, yl = _axes_info(result)
    nx, nl = result.shape
    cax = fig.add_axes(rect)
    edges = np.arange(nx + 1) - 0.5
    sm = ScalarMappable(norm=BoundaryNorm(edges, nx), cmap=ListedColormap(point_colors(nx)))
    cb = fig.colorbar(sm, cax=cax, ticks=np.arange(nx))
    from .figure_base import _tick_labels
    step = max(1, int(np.ceil(nx / 12)))
    labels = _tick_labels(x)
    cb.set_ticks(np.arange(0, nx, step), labels=[labels[k] for k in range(0, nx, step)])
    cb.ax.tick_params(labelsize=6.5)
    cb.set_label(xl.replace("piston position ", ""), fontsize=7)
    sym = yl.split(" [")[0].replace("load pressure ", "").replace("load force ", "")
    unit = yl.split("[")[-1].rstrip("]") if "[" in yl else ""
    handles = [Line2D([], [], color="0.25", lw=1.2, ls=STYLES[j % len(STYLES)],
                      marker=MARKERS[j % len(MARKERS)] if markers else None, ms=4,
                      label=f"{sym} = {y[j]:.3g} {unit}") for j in range(nl)]
    if n_all is not None and n_fail == n_all and n_all > 0:
        handles.append(Line2D([], [], lw=0, label=f"every point ({n_all}) fails\nthe verdict"))
    else:
        which = ", ".join(f"#{k}" for k in list(failing)[:6]) + (", ..." if len(failing) > 6 else "")
        handles.append(Line2D([], [], color=FAIL, lw=3.5, alpha=0.6,
                              label=f"fails the verdict ({n_fail})" + (f":\n{which}" if which else "")))
    if steps:
        from matplotlib.patches import Patch
        handles += [Line2D([], [], color="#d62728", lw=0.8, ls="--", label="overshoot limit"),
                    Line2D([], [], color="#2ca02c", lw=0.8, ls="--", label="settling-time spec"),
                    Patch(color="#2ca02c", alpha=0.18, lw=0, label="2 % band after it")]
    fig.legend(handles=handles, loc="upper right", bbox_to_anchor=(1.0 - 0.02, rect[1] - 0.02), fontsize=6.5,
               frameon=False, handlelength=2.6)


def _fig_key_layout(fig, key_w: float = 1.45):
    """Plot area left of a key column ``key_w`` inches wide; returns the key's colour-bar rect."""
    w, h = fig.get_size_inches()
    return [1 - (key_w - 0.15) / w, 0.55, 0.12 / w, 0.4]


def fig_family_bode(result, c):
    """Bode of L at every grid point of controller ``c``."""
    from .detail import bode_view
    fig, ((am,), (ap,)) = _figure("fam_bode", 2, 1, 4.0, sharex=True)
    mem = members(result, c)
    mags = [np.column_stack([L.freq_hz, L.mag_db]) for _, L, *_ in mem]
    phs = [np.column_stack([L.freq_hz, L.phase_deg]) for _, L, *_ in mem]
    fail = [m[2] for m in mem]
    cols = [m[3] for m in mem]
    sty = [STYLES[m[4] % len(STYLES)] for m in mem]
    _collections(am, mags, fail, cols, sty)
    _collections(ap, phs, fail, cols, sty)
    am.set_xscale("log")
    f = np.concatenate([L.freq_hz for _, L, *_ in mem]) if mem else np.array([1.0, 10.0])
    am.set_xlim(f.min(), f.max())
    log_minor_ticks(am)
    mg = np.concatenate([L.mag_db for _, L, *_ in mem]) if mem else np.array([-1.0, 1.0])
    ph = np.concatenate([L.phase_deg for _, L, *_ in mem]) if mem else np.array([-180.0, 0.0])
    bode_view(am, ap, mg, ph)
    am.axhline(0, color="k", lw=0.8)
    am.set_ylabel("magnitude |L| [dB]")
    ap.set_ylabel("phase [deg]")
    ap.set_xlabel("frequency [Hz]")
    am.set_title(f"{clabel(c)}: loop L at all {len(mem)} grid points")
    _adjust(fig, l=0.65, r=1.6, b=0.45, t=0.3, hspace=0.08)
    _key(fig, result, _fig_key_layout(fig), sum(fail), n_all=len(fail), failing=[m[0].index for m in mem if m[2]])
    return fig


def fig_family_locus(result, c):
    """Root loci and closed-loop poles of controller ``c`` at every grid point: full view and the view
    around the dominant poles, with the ζ / f_n grid."""
    from .detail import dominant_radius, locus_views
    fig, ((af, az),) = _figure("fam_locus", 1, 2, 3.5)
    mem = members(result, c)
    branches, bfail, bcol, bsty = [], [], [], []
    full, dom = [], []
    for p, L, bad, col, j in mem:
        R = L.rl_roots / (2 * np.pi)
        for b in range(R.shape[1]):
            branches.append(np.column_stack([R[:, b].real, R[:, b].imag]))
            bfail.append(bad)
            bcol.append(col)
            bsty.append(STYLES[j % len(STYLES)])
        cl = L.cl_poles / (2 * np.pi)
        full += [L.ol_poles / (2 * np.pi), cl]
        dom.append(dominant_radius(cl, L.ol_zeros / (2 * np.pi)))
    for ax in (af, az):
        _collections(ax, branches, [False] * len(branches), bcol, bsty, lw=0.7)
        outline = marked([m[2] for m in mem])
        for (p, L, _, col, j), bad in sorted(zip(mem, outline), key=lambda mb: mb[1]):   # failing poles on top
            cl = L.cl_poles / (2 * np.pi)
            ax.plot(cl.real, cl.imag, ls="none", marker=MARKERS[j % len(MARKERS)], ms=5.5 if bad else 4,
                    mfc=col, mec=FAIL if bad else col, mew=1.0 if bad else 0.5, zorder=6 if bad else 5)
    locus_views(af, az, full, dom, f"{clabel(c)}: root loci, full view", "dominant poles (markers: k = 1)")
    _adjust(fig, l=0.6, r=1.6, b=0.5, t=0.3, wspace=0.35)
    _key(fig, result, _fig_key_layout(fig), sum(m[2] for m in mem), markers=True, n_all=len(mem),
         failing=[m[0].index for m in mem if m[2]])
    return fig


def fig_family_steps(result, c):
    """Steps of controller ``c`` at every grid point over one time window: the linear unit step of the
    local design (left) and the scheduled controller's first step run on the nonlinear plant, as a
    fraction of the step (right), with the overshoot limit and the settling band."""
    from .detail import _event_time, _spec, step_bands
    fig, ((al, an),) = _figure("fam_steps", 1, 2, 3.0)
    mem = members(result, c)
    runs = [(result.family_steps.get(p.index) or {}).get(c) for p, *_ in mem]
    t_end = max([float(L.step_t[-1]) for _, L, *_ in mem] + [float(tr.t[-1] - _event_time(tr))
                                                              for tr in runs if tr is not None] + [1e-3]) * 1e3
    fail = [m[2] for m in mem]
    cols = [m[3] for m in mem]
    sty = [STYLES[m[4] % len(STYLES)] for m in mem]
    lin = [np.column_stack([L.step_t * 1e3, L.step_y]) for _, L, *_ in mem]
    _collections(al, lin, fail, cols, sty)
    curves, cf, cc, cs = [], [], [], []
    for k, tr in enumerate(runs):
        if tr is None:
            continue
        t0 = _event_time(tr)
        y = np.asarray(tr.y if tr.y is not None else tr.x_p, float)
        if tr.reference is None:
            continue
        keep = tr.t >= t0
        size = float(np.asarray(tr.reference, float)[-1] - y[keep][0])     # (the step may come at t = 0)
        if size == 0:
            continue
        curves.append(np.column_stack([(tr.t[keep] - t0) * 1e3, (y[keep] - y[keep][0]) / size]))
        cf.append(fail[k])
        cc.append(cols[k])
        cs.append(sty[k])
    _collections(an, curves, cf, cc, cs)
    os_pct, ts_s = _spec(result, "overshoot"), _spec(result, "settling_time")
    vals = [v[:, 1][np.isfinite(v[:, 1])] for v in lin + curves]
    vals = np.concatenate(vals) if vals else np.array([0.0, 1.0])
    lo, hi = max(min(float(vals.min()), -0.05), -1.0), min(max(float(vals.max()), 1.1), 2.5)
    for ax, title in ((al, f"{clabel(c)}: linear step, local design"),
                      (an, "nonlinear step, scheduled controller" if curves else "no nonlinear step run")):
        step_bands(ax, 0.0, t_end, 1.0, os_pct, ts_s)
        ax.set_xlim(0.0, t_end)
        ax.set_ylim(lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
        ax.set_xlabel("time after the step [ms]")
        ax.set_title(title)
    al.set_ylabel("output / step size [-]")
    _adjust(fig, l=0.6, r=1.6, b=0.5, t=0.3, wspace=0.25)
    _key(fig, result, _fig_key_layout(fig), sum(fail), n_all=len(fail), failing=[m[0].index for m in mem if m[2]],
         steps=True)
    return fig
