"""The gain-schedule figure of the design report and the gain helpers its caption and tables use."""
from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .envelope import _axes_info
from .figure_base import COLORS, _adjust, _figure, _tick_labels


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
