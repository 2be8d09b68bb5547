"""The frequency-check figure of the design report: the linear plant against the sinestream estimate."""
from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .figure_base import COLORS, WIDTH, _adjust, _figure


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
