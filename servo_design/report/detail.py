"""Figures of a detail point: Bode of L with every crossover, |S| and |T|, root locus, steps.

Read-only on the result, like every report figure (the figure reuse, fixed
margins and colours are those of :mod:`servo_design.report.figure_base`). The
numbers written on the figures are those of the report's tables, formatted by
the same rules (:func:`servo_design.report.render.fmt_num`): the Bode's
crossover labels read as the crossing list under the point's table, Ms and the
bandwidth as the table's columns.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..verdict import SETTLING_BAND   # the settling band of the step figures: the verdict's
from .figure_base import COLORS, _adjust, _figure, clabel, log_minor_ticks

#: Damping ratios of the root-locus grid (rays from the origin).
ZETA_GRID = (0.1, 0.2, 0.3, 0.5, 0.7, 0.9)


def _num(v, digits: int = 3) -> str:
    from .render import fmt_num
    return fmt_num(v, digits)


def _color(result, c: str) -> str:
    return COLORS[(result.controllers.index(c) if c in result.controllers else 0) % len(COLORS)]


def _crossings(result, d, c: str, L) -> list[dict]:
    """Every crossing of controller ``c``'s continuous loop at detail point ``d`` (the table's list);
    the loop data's own crossover and phase crossover when the result carries no list."""
    de = result.points[d.index].designs.get(c) if d.index < len(result.points) else None
    if de is not None and de.crossings:
        return list(de.crossings)
    out = []
    if L.crossover_hz and L.phase_margin_deg is not None:
        out.append({"type": "gain", "frequency_hz": L.crossover_hz, "phase_margin_deg": L.phase_margin_deg})
    if L.phase_crossover_hz and L.gain_margin_db is not None:
        out.append({"type": "phase", "frequency_hz": L.phase_crossover_hz, "gain_margin_db": L.gain_margin_db})
    return out


def _logx_interp(f0, f, v) -> float:
    return float(np.interp(np.log(f0), np.log(f), v))


def place_labels(ax, requests, fontsize: float = 6.5) -> None:
    """Write ``requests`` (x, y in data, text, colour) beside their points, each moved up or down
    from its point until it overlaps no label placed before it (a leader line when moved far).
    Call after the axis limits are set."""
    fig = ax.figure
    k = fig.dpi / 72.0                                  # points -> pixels
    box = ax.get_window_extent()
    placed: list[tuple] = []
    h = (fontsize + 1.5) * k
    for x, y, text, col in sorted(requests, key=lambda q: q[0]):
        px, py = ax.transData.transform((x, y))
        w = 0.56 * fontsize * len(text) * k
        right = px + 6 * k + w > box.x1
        x0 = px - 6 * k - w if right else px + 6 * k
        choice = None
        for dy in (4, -12, 14, -22, 24, -32, 34, -42, 44, -52):
            y0 = py + dy * k
            if y0 < box.y0 or y0 + h > box.y1:
                continue
            if not any(x0 < b[1] and x0 + w > b[0] and y0 < b[3] and y0 + h > b[2] for b in placed):
                choice = dy
                break
        if choice is None:
            choice = 4
        y0 = py + choice * k
        placed.append((x0, x0 + w, y0, y0 + h))
        far = abs(choice) > 15
        ax.annotate(text, (x, y), xytext=(-6 if right else 6, choice), textcoords="offset points",
                    ha="right" if right else "left", va="bottom", fontsize=fontsize, color=col,
                    arrowprops=dict(arrowstyle="-", color=col, lw=0.5, shrinkA=0, shrinkB=2) if far else None)


def _nearest_branch(value: float, exact: float, period: float = 360.0) -> float:
    """``exact`` moved by whole periods to the one nearest ``value`` (the unwrapped curve's branch)."""
    return exact + period * round((value - exact) / period)


def fig_bode(result, d):
    """Open-loop Bode of every controller at a detail point, every crossing marked and labelled."""
    fig, ((am,), (ap,)) = _figure("bode", 2, 1, 4.2, sharex=True)
    mag_labels, ph_labels = [], []
    for c, L in d.loops.items():
        col = _color(result, c)
        am.semilogx(L.freq_hz, L.mag_db, color=col, label=clabel(c))
        ap.semilogx(L.freq_hz, L.phase_deg, color=col, label=clabel(c))
        for x in _crossings(result, d, c, L):
            fx = float(x["frequency_hz"])
            if x["type"] == "gain" and x.get("phase_margin_deg") is not None:
                pm = float(x["phase_margin_deg"])
                # the phase there is pm - 180 (mod 360): on the branch of the drawn curve
                ph = _nearest_branch(_logx_interp(fx, L.freq_hz, L.phase_deg), pm - 180.0)
                am.plot(fx, 0.0, "o", color=col, ms=5)
                ap.plot([fx, fx], [ph - pm, ph], color=col, lw=2.2, alpha=0.8)
                ap.plot(fx, ph, "o", color=col, ms=5)
                ph_labels.append((fx, ph, f"PM {pm:+.1f}° at {_num(fx)} Hz", col))
            elif x["type"] == "phase":
                gm = x.get("gain_margin_db")
                mg = -float(gm) if gm is not None else _logx_interp(fx, L.freq_hz, L.mag_db)
                am.plot([fx, fx], [mg, 0.0], color=col, lw=2.2, alpha=0.8)
                am.plot(fx, mg, "s", color=col, ms=5)
                ap.plot(fx, _nearest_branch(_logx_interp(fx, L.freq_hz, L.phase_deg), -180.0), "s", color=col,
                        ms=4)
                text = f"GM {gm:+.2f} dB" if gm is not None else "GM n/a"
                mag_labels.append((fx, mg, f"{text} at {_num(fx)} Hz", col))
    am.axhline(0, color="k", lw=0.8)
    bode_view(am, ap, np.concatenate([L.mag_db for L in d.loops.values()]),
              np.concatenate([L.phase_deg for L in d.loops.values()]))
    am.set_ylabel("magnitude |L| [dB]")
    ap.set_ylabel("phase [deg]")
    ap.set_xlabel("frequency [Hz]")
    from matplotlib.lines import Line2D
    handles = [Line2D([], [], color=_color(result, c), lw=1.5, label=clabel(c)) for c in d.loops]
    handles += [Line2D([], [], color="0.3", ls="none", marker="o", ms=5, label="gain crossover, PM bar to -180°"),
                Line2D([], [], color="0.3", ls="none", marker="s", ms=5, label="phase crossover, GM bar to 0 dB")]
    am.legend(handles=handles, loc="lower left", ncol=2, fontsize=6.5)
    f_all = np.concatenate([L.freq_hz for L in d.loops.values()])
    am.set_xlim(f_all.min(), f_all.max())
    _adjust(fig, l=0.65, r=0.1, b=0.45, t=0.1, hspace=0.08)
    log_minor_ticks(am)
    place_labels(am, mag_labels)
    place_labels(ap, ph_labels)
    return fig


def bode_view(am, ap, mags, phases) -> None:
    """The y-views of a Bode of L: magnitude (``am``) over ``mags`` within -100 ... 80 dB, phase
    (``ap``) over ``phases`` within -630 ... 90 deg, each with a margin; a line at every -180 deg
    (mod 360) branch inside the phase view, ticks every 90 deg."""
    am.set_ylim(max(np.nanmin(mags), -100) - 5, min(np.nanmax(mags), 80) + 5)
    lo, hi = max(np.nanmin(phases), -630) - 10, min(np.nanmax(phases), 90) + 10
    for level in np.arange(-900, 181, 360):
        if lo <= level <= hi:
            ap.axhline(level, color="k", lw=0.8)
    ap.set_yticks(np.arange(-900, 181, 90))
    ap.set_ylim(lo, hi)


def fig_sensitivity(result, d):
    """|S|, |T| of the loop broken at the valve command and |T_ry| (reference to output), with Ms and
    the bandwidth marked as the table gives them."""
    fig, ((ax,),) = _figure("sens", 1, 1, 2.9)
    top = 6.0
    labels: list[tuple] = []
    for c, L in d.loops.items():
        col = _color(result, c)
        Lc = 10 ** (L.mag_db / 20) * np.exp(1j * np.radians(L.phase_deg))
        with np.errstate(all="ignore"):
            S = 20 * np.log10(np.abs(1 / (1 + Lc)))
            T = 20 * np.log10(np.abs(Lc / (1 + Lc)))
        ax.semilogx(L.freq_hz, S, color=col, lw=1.4)
        ax.semilogx(L.freq_hz, T, color=col, lw=1.1, ls="--")
        de = result.points[d.index].designs.get(c)
        k = int(np.nanargmax(S))
        ms = de.sensitivity_peak if de is not None and de.sensitivity_peak is not None else float(10 ** (S[k] / 20))
        ax.plot(L.freq_hz[k], S[k], "^", color=col, ms=6)
        labels.append((L.freq_hz[k], S[k], f"Ms {_num(ms)} at {_num(L.freq_hz[k])} Hz", col))
        top = max(top, float(S[k]) + 4, float(np.nanmax(T)) + 4)
        if L.cl_mag_db is not None:
            ax.semilogx(L.freq_hz, L.cl_mag_db, color=col, lw=1.0, ls=":")
            bw = de.bandwidth_hz if de is not None else None
            if bw:
                level = _logx_interp(bw, L.freq_hz, L.cl_mag_db)
                ax.plot(bw, level, "D", color=col, ms=4.5)
                labels.append((bw, level, f"bandwidth {_num(bw)} Hz", col))
    ax.axhline(0, color="k", lw=0.6)
    ax.axhline(-3.0103, color="0.5", lw=0.6, ls=":")
    ax.set_ylim(-40, min(top, 30))
    f_all = np.concatenate([L.freq_hz for L in d.loops.values()])
    ax.set_xlim(f_all.min(), f_all.max())
    log_minor_ticks(ax)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("magnitude [dB]")
    from matplotlib.lines import Line2D
    handles = [Line2D([], [], color=_color(result, c), lw=1.5, label=clabel(c)) for c in d.loops]
    handles += [Line2D([], [], color="0.3", lw=1.4, label="|S| = |1/(1+L)|"),
                Line2D([], [], color="0.3", lw=1.1, ls="--", label="|T| = |L/(1+L)|"),
                Line2D([], [], color="0.3", lw=1.0, ls=":", label="|T_ry| reference to output"),
                Line2D([], [], color="0.3", ls="none", marker="^", label="Ms (peak of |S|)"),
                Line2D([], [], color="0.3", ls="none", marker="D", ms=4.5, label="-3 dB bandwidth")]
    ax.legend(handles=handles, loc="lower left", ncol=2, fontsize=6.5)
    _adjust(fig, l=0.65, r=0.1, b=0.45, t=0.1)
    place_labels(ax, labels)
    return fig


def nice_levels(r: float, n: int = 4) -> np.ndarray:
    """About ``n`` round values in (0, r] (1, 2, 5 steps): the natural-frequency circles."""
    if not (np.isfinite(r) and r > 0):
        return np.zeros(0)
    raw = r / n
    mag = 10 ** np.floor(np.log10(raw))
    step = max(m * mag for m in (1, 2, 5) if m * mag <= raw)
    return np.arange(step, r * 1.0001, step)


def zeta_grid(ax, r: float, label: bool = True) -> None:
    """Constant damping rays and constant natural-frequency half circles (in Hz) out to radius ``r``
    (one line collection)."""
    from matplotlib.collections import LineCollection
    th = np.linspace(np.pi / 2, 3 * np.pi / 2, 60)
    lines = []
    for fn in nice_levels(r):
        lines.append(np.column_stack([fn * np.cos(th), fn * np.sin(th)]))
        if label:
            ax.text(-fn * 0.995, 0.0, f"{fn:g}", fontsize=5.5, color="0.45", ha="right", va="bottom")
    for z in ZETA_GRID:
        c, s = -z, np.sqrt(1 - z * z)
        lines.append(np.array([[1.5 * r * c, -1.5 * r * s], [0.0, 0.0], [1.5 * r * c, 1.5 * r * s]]))
        if label:
            ax.text(0.93 * r * c, 0.93 * r * s, f"ζ {z:g}", fontsize=5.5, color="0.45", ha="center", va="center",
                    clip_on=True)
    ax.add_collection(LineCollection(lines, colors="0.75", linewidths=0.6, zorder=0))


def dominant_radius(poles: np.ndarray, zeros: np.ndarray | None = None) -> float:
    """Size [Hz] of the view around the dominant closed-loop poles: 2.5 x the slowest pole (smallest
    |s|, a pair counts once), leaving out a pole at the origin and a pole next to a zero of the loop
    (within 20 % of its size: a dipole, e.g. the integral action's, that barely shows in the response).
    The fast and lightly damped modes stay in the full view."""
    p = np.asarray(poles)
    p = p[np.isfinite(p)]
    if p.size == 0:
        return 1.0
    big = np.max(np.abs(p))
    p = p[np.abs(p) > 1e-6 * max(big, 1e-300)]
    z = np.asarray(zeros if zeros is not None else [], complex)
    z = z[np.isfinite(z)]
    if z.size and p.size:
        dipole = np.min(np.abs(p[:, None] - z[None, :]), axis=1) < 0.2 * np.abs(p)
        p = p[~dipole] if np.any(~dipole) else p
    if p.size == 0:
        return 1.0
    return 2.5 * float(np.min(np.abs(p)))


def _locus_axes(ax, r: float, title: str) -> None:
    ax.axvline(0, color="k", lw=0.8)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlim(-r, 0.25 * r)
    ax.set_ylim(-r, r)
    ax.set_xlabel("real part [Hz]  (s / 2 pi)")
    ax.set_ylabel("imaginary part [Hz]")
    ax.set_title(title)
    ax.grid(False)


def locus_views(af, az, full: list, dom: list, title_full: str, title_dominant: str) -> None:
    """The two views of a root-locus figure with their ζ / f_n grids: ``af`` holding every pole of
    ``full`` (arrays [Hz]; 15 % beyond the farthest), ``az`` the largest of the dominant radii
    ``dom`` (:func:`dominant_radius`), never beyond the full view."""
    pts = np.concatenate(full) if full else np.array([1 + 1j])
    pts = pts[np.isfinite(pts)]
    r = float(np.max(np.abs(pts))) * 1.15 if pts.size else 1.0
    rd = min(max(dom) if dom else r, r)
    zeta_grid(af, r)
    zeta_grid(az, rd)
    _locus_axes(af, r, title_full)
    _locus_axes(az, rd, title_dominant)


def fig_loci(result, d):
    """Root locus with open-loop poles and zeros and the closed-loop poles, a ζ / f_n grid: full view
    (left) and the view around the dominant closed-loop poles (right)."""
    from matplotlib.collections import LineCollection
    fig, ((af, az),) = _figure("loci", 1, 2, 3.6)
    full, dom = [], []
    for c, L in d.loops.items():
        col = _color(result, c)
        R = L.rl_roots / (2 * np.pi)
        cl = L.cl_poles / (2 * np.pi)
        branches = [np.column_stack([R[:, b].real, R[:, b].imag]) for b in range(R.shape[1])]
        for ax in (af, az):
            # one artist for all branches of a loop (a line each would be one draw call each)
            ax.add_collection(LineCollection(branches, colors=col, linewidths=1.0, capstyle="projecting",
                                             joinstyle="round"), autolim=False)
            pz = L.ol_poles / (2 * np.pi)
            zz = L.ol_zeros / (2 * np.pi)
            ax.plot(pz.real, pz.imag, "x", color=col, ms=6, mew=1.4)
            if zz.size:
                ax.plot(zz.real, zz.imag, "o", mfc="none", color=col, ms=6)
            ax.plot(cl.real, cl.imag, "o", color=col, ms=4, zorder=5)
        full += [L.ol_poles / (2 * np.pi), cl]
        dom.append(dominant_radius(cl, L.ol_zeros / (2 * np.pi)))
    locus_views(af, az, full, dom, "Root locus, full view", "Around the dominant closed-loop poles")
    from matplotlib.lines import Line2D
    handles = [Line2D([], [], color=_color(result, c), lw=1.5, label=clabel(c)) for c in d.loops]
    handles += [Line2D([], [], color="0.3", ls="none", marker="x", ms=6, mew=1.4, label="open-loop pole"),
                Line2D([], [], color="0.3", ls="none", marker="o", mfc="none", ms=6, label="zero"),
                Line2D([], [], color="0.3", ls="none", marker="o", ms=4, label="closed-loop pole (design)"),
                Line2D([], [], color="0.75", lw=0.8, label="ζ rays, f_n circles [Hz]")]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=7, frameon=False)
    _adjust(fig, l=0.65, r=0.1, b=1.0, t=0.3, wspace=0.3)
    return fig


def _spec(result, key: str):
    for s in result.specs:
        if s["key"] == key:
            return float(s["target"])
    return None


def _event_time(tr) -> float:
    """Time of the scenario's event [s]: the run lasts ``horizon_s`` after it."""
    h = tr.metrics.get("horizon_s")
    return float(tr.t[-1] - h) if isinstance(h, (int, float)) and np.isfinite(h) else 0.0


def step_bands(ax, t0: float, t1: float, size: float, overshoot_pct: float | None, settling_s: float | None,
               scale: float = 1.0) -> None:
    """The step's requirement bands from ``t0`` to ``t1`` [ms]: the overshoot limit above the final value
    and, from the settling time on, the settling band (2 % of the step) around it."""
    final = size * scale
    if overshoot_pct is not None:
        ax.plot([t0, t1], [final * (1 + overshoot_pct / 100)] * 2, color="#d62728", lw=0.8, ls="--", zorder=1)
    if settling_s is not None:
        ts = t0 + settling_s * 1e3
        if ts < t1:
            ax.fill_between([ts, t1], final - SETTLING_BAND * abs(final), final + SETTLING_BAND * abs(final),
                            color="#2ca02c", alpha=0.18, lw=0, zorder=0)
        ax.axvline(min(ts, t1), color="#2ca02c", lw=0.8, ls="--", zorder=1)


def y_limits(ax, nonlinear: list, linear: list, extra: list) -> bool:
    """y-limits holding the nonlinear runs, the reference and the linear predictions; a linear
    prediction that leaves the nonlinear range by more than 3x it (a diverging prediction) is left
    to run off the axes. True if one does."""
    def finite(v):
        v = np.asarray(v, float)
        return v[np.isfinite(v)]
    base = [finite(v) for v in nonlinear + extra]
    base = np.concatenate(base) if base else np.zeros(0)
    if base.size == 0:
        return False
    lo, hi = float(base.min()), float(base.max())
    span = max(hi - lo, 1e-12)
    off = False
    for v in linear:
        f = finite(v)
        if f.size < np.size(v) or (f.size and (f.max() > hi + 3 * span or f.min() < lo - 3 * span)):
            off = True
            continue
        if f.size:
            lo, hi = min(lo, float(f.min())), max(hi, float(f.max()))
    pad = 0.08 * (hi - lo) if hi > lo else max(abs(hi), 1e-3) * 0.1
    ax.set_ylim(lo - pad, hi + pad)
    return off


def fig_steps(result, d):
    """Per scenario (rows): the controlled signal, nonlinear (solid) and linear (dashed), with the
    requirement bands; the valve command; the chamber pressures. Every controller on one time window."""
    from matplotlib.ticker import MaxNLocator, ScalarFormatter

    from .figure_base import _signal_axis
    by_sc: dict[str, list] = {}
    for tr in d.traces:
        by_sc.setdefault(tr.label, []).append(tr)
    if not by_sc:  # no nonlinear run: show the linear unit steps
        fig, ((ax,),) = _figure("steps_linear", 1, 1, 2.6)
        for c, L in d.loops.items():
            ax.plot(L.step_t * 1e3, L.step_y, "--", color=_color(result, c), label=f"{clabel(c)} linear")
        ax.set_xlabel("time [ms]")
        ax.set_ylabel("output / step size [-]")
        ax.legend(loc="lower right")
        _adjust(fig, l=0.65, r=0.1, b=0.45, t=0.15)
        return fig
    from ..verdict import STEP_TYPES
    n = len(by_sc)
    legend_h = 0.5
    fig, axs = _figure("steps", n, 3, 2.2 * n + 0.2 + legend_h)
    os_pct, ts_s = _spec(result, "overshoot"), _spec(result, "settling_time")
    notes = []
    for r, (lab, trs) in enumerate(by_sc.items()):
        ax, au, ap = axs[r]
        sig = getattr(trs[0], "signal", "x_p")
        scale, ylab = _signal_axis(result, sig)

        def series(tr):
            y = tr.x_p if (sig == "x_p" or getattr(tr, "y", None) is None) else tr.y
            return np.asarray(y, float)
        t_end = max(float(tr.t[-1]) for tr in trs) * 1e3
        nl, ln = [], []
        for tr in trs:
            col = _color(result, tr.controller)
            y = series(tr)
            y0 = y[0]
            t = tr.t * 1e3
            nl.append((y - y0) * scale)
            ax.plot(t, nl[-1], color=col, label=f"{clabel(tr.controller)} nonlinear")
            if tr.x_p_linear is not None:
                ln.append((np.asarray(tr.x_p_linear, float) - y0) * scale)
                ax.plot(t, ln[-1], "--", color=col, label=f"{clabel(tr.controller)} linear")
            au.plot(t, np.asarray(tr.u) * 100, color=col, label=clabel(tr.controller))
            ap.plot(t, np.asarray(tr.p_A) / 1e5, color=col, label="p_A")
            ap.plot(t, np.asarray(tr.p_B) / 1e5, color=col, ls="--", label="p_B")
            if getattr(tr, "p_S", None) is not None:
                ap.plot(t, np.asarray(tr.p_S) / 1e5, color=col, ls=":", label="p_S")
        tr0 = trs[0]
        ref = None
        if tr0.reference is not None:
            rr = np.asarray(tr0.reference, float)
            ref = (rr - (rr[0] if tr0.scenario == "load_step" else series(tr0)[0])) * scale
            ax.plot(tr0.t * 1e3, ref, ":", color="k", lw=1, label="reference")
        if tr0.scenario in STEP_TYPES and ref is not None:
            step_bands(ax, _event_time(tr0) * 1e3, t_end, float(ref[-1]), os_pct, ts_s)
        if y_limits(ax, nl, ln, [ref] if ref is not None else []):
            notes.append(lab)
        for a in (ax, au, ap):
            a.set_xlim(0.0, t_end)
            a.set_xlabel("time [ms]")
            a.xaxis.set_major_locator(MaxNLocator(5))
            a.yaxis.set_major_locator(MaxNLocator(5))
        ax.set_title(lab)
        ax.set_ylabel(ylab)
        au.set_title("valve command")
        au.set_ylabel("u_v [%]")
        ap.set_title("chamber pressures")
        ap.set_ylabel("pressure [bar]")
        ap.yaxis.set_major_formatter(ScalarFormatter(useOffset=False))
    # one legend for the figure, below the plots, so that no curve is covered
    seen: dict[str, Any] = {}
    for a in axs[:, 0]:
        for h, lb in zip(*a.get_legend_handles_labels()):
            seen.setdefault(lb, h)
    from matplotlib.lines import Line2D
    seen["p_A (solid), p_B (dashed), p_S (dotted)"] = Line2D([], [], color="0.3", lw=1.2)
    if os_pct is not None or ts_s is not None:
        seen["overshoot limit, settling time and 2 % band"] = Line2D([], [], color="#d62728", lw=0.8, ls="--")
    if notes:
        fig.text(0.01, 0.005, "The linear prediction leaves the axes (diverges) in: " + "; ".join(notes),
                 fontsize=6.5, color="#d62728")
    fig.legend(list(seen.values()), list(seen.keys()), loc="lower center", ncol=min(3, len(seen)), fontsize=7,
               frameon=False, bbox_to_anchor=(0.5, 0.04 / fig.get_figheight()))
    _adjust(fig, l=0.65, r=0.25, b=0.45 + legend_h, t=0.3, wspace=0.5, hspace=0.75)
    return fig
