"""Grid-map helpers and the envelope and plant figures of the design report.

Pass/fail over the envelope, the valve and fluid/friction curves, and the
colour maps of the hydraulic and design quantities over the grid; like every
report figure, they only read result data.
"""
from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap

from ..results import loop_keys
from .figure_base import COLORS, L_PER_MIN, _adjust, _figure, _tick_labels, clabel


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
