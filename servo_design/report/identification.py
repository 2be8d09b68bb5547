"""The figures and the HTML/PDF report of ``servo-design identify`` (they read a finished IdentificationRun)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .page import page

#: Display unit and factor from SI per signal.
DISPLAY = {"x_p": ("mm", 1e3), "v_p": ("mm/s", 1e3), "p_A": ("bar", 1e-5), "p_B": ("bar", 1e-5),
           "p_S": ("bar", 1e-5), "p_L": ("bar", 1e-5)}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _traces_figure(tr: dict, title: str, path: Path, residuals: bool) -> None:
    plt = _plt()
    sig = list(tr["measured"])
    fig, axes = plt.subplots(len(sig), 1, sharex=True, figsize=(7.4, 1.3 + 1.7 * len(sig)), constrained_layout=True,
                             squeeze=False)
    for ax, s in zip(axes[:, 0], sig):
        unit, k = DISPLAY[s]
        if residuals:
            ax.plot(tr["t"], (tr["measured"][s] - tr["fitted"][s]) * k, color="#9467bd", lw=0.8)
            ax.axhline(0.0, color="0.3", lw=0.6)
            ax.set_ylabel(f"{s} meas. - sim. [{unit}]", fontsize=8)
        else:
            ax.plot(tr["t"], tr["measured"][s] * k, color="0.55", lw=0.8, label="measured")
            ax.plot(tr["t"], tr["fitted"][s] * k, color="#1f77b4", lw=1.2, label="simulated")
            if tr.get("u_v") is None and tr.get("r") is not None and s == tr.get("loop"):
                ax.plot(tr["t"], tr["r"] * k, color="0.2", lw=0.8, ls="--", label="reference r")    # closed loop
            ax.set_ylabel(f"{s} [{unit}]", fontsize=8)
            ax.legend(loc="best", fontsize=7)
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(title, fontsize=9)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _correlation_figure(keys: list[str], rho: np.ndarray, path: Path) -> None:
    plt = _plt()
    n = len(keys)
    fig, ax = plt.subplots(figsize=(1.6 + 0.9 * n, 1.2 + 0.8 * n), constrained_layout=True)
    ax.imshow(rho, vmin=-1, vmax=1, cmap="RdBu_r")
    for i in range(n):
        for j in range(n):
            ax.text(j, i, f"{rho[i, j]:+.2f}", ha="center", va="center", fontsize=8)
    short = [k.split(".", 1)[-1] for k in keys]
    ax.set_xticks(range(n), short, rotation=30, ha="right", fontsize=7)
    ax.set_yticks(range(n), short, fontsize=7)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _frf_figure(est, path: Path) -> None:
    from ..identification.frf import COHERENCE_MIN
    plt = _plt()
    ok = est.coherence >= COHERENCE_MIN
    fig, (a1, a2, a3) = plt.subplots(3, 1, sharex=True, figsize=(7.4, 6.6), constrained_layout=True,
                                     gridspec_kw={"height_ratios": [3, 3, 1.4]})
    g, gm = 20 * np.log10(np.maximum(est.gain, 1e-300)), 20 * np.log10(np.abs(est.model_H))
    ph, phm = est.phase_deg, est.model_phase_deg
    for ax, y, ym, lab in ((a1, g, gm, f"gain [dB re 1 {est.unit}]"), (a2, ph, phm, "phase [deg]")):
        ax.semilogx(est.f[~ok], y[~ok], ".", color="0.8", ms=3, label=f"estimate, coherence < {COHERENCE_MIN}")
        ax.semilogx(est.f[ok], y[ok], ".", color="#d62728", ms=4, label=f"{est.method} estimate")
        ax.semilogx(est.f, ym, color="#1f77b4", lw=1.2, label="linearized model")
        ax.set_ylabel(lab, fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    a1.legend(loc="best", fontsize=7)
    a3.semilogx(est.f, est.coherence, color="0.3", lw=1.0)
    a3.axhline(COHERENCE_MIN, color="#d62728", lw=0.6, ls=":")
    a3.set_ylim(0, 1.05)
    a3.set_ylabel("coherence", fontsize=8)
    a3.set_xlabel("f [Hz]")
    if ok.any():            # where the test put energy, and a little beyond
        a3.set_xlim(est.f[0], min(est.f[-1], 2.0 * est.f[ok].max()))
    a3.grid(True, which="both", alpha=0.3)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_figures(run, folder: Path) -> list[tuple[str, str]]:
    """The PNG figures; (file, caption) in page order."""
    out = []
    for kind, traces in (("fit", run.traces), ("validation", run.validation_traces)):
        if not run.estimates and kind == "fit" and run.inputs.frf_signal is not None:
            continue                      # an FRF-only run: no fitted model to compare
        for k, tr in enumerate(traces, 1):
            name = Path(tr["file"]).name
            f = f"{kind}_{k}.png"
            _traces_figure(tr, f"{kind}: {name}", folder / f, residuals=False)
            out.append((f, f"{'Fit' if kind == 'fit' else 'Validation'} data {name}: measured (grey) and "
                           "simulated with the estimates (blue)"))
            f = f"{kind}_{k}_residuals.png"
            _traces_figure(tr, f"residuals: {name}", folder / f, residuals=True)
            out.append((f, f"Residuals, measured minus simulated: {name}"))
    if run.correlation is not None and len(run.estimates) > 1:
        _correlation_figure(list(run.estimates), run.correlation, folder / "correlation.png")
        # first: it is small, and at the end it would sit alone on a page
        out.insert(0, ("correlation.png", "Correlation of the estimates (linearized)"))
    if run.frf is not None:
        _frf_figure(run.frf, folder / "frf.png")
        out.append(("frf.png", f"Frequency response {run.frf.signal}/u_v: {run.frf.method} estimate (points; grey "
                               "where the coherence is low) and the plant linearized at the test's start (line)"))
    return out


_INTERVALS = {
    "profile": "The recommended interval is the profile likelihood: each parameter is moved away from its estimate and "
               "the others are refitted until the weighted sum of squares grows by 3.84 s² (the 95 % quantile of "
               "chi-square with one degree of freedom; s² the residual variance). It follows the curvature of the "
               "real cost, so it is asymmetric where the model is nonlinear in the parameter.",
    "bootstrap": "The recommended interval is a residual bootstrap: moving blocks of the residuals (which keeps "
                 "their correlation in time) are added to the fitted simulation, the fit is repeated, and the "
                 "interval is the 2.5 ... 97.5 % percentile of the estimates.",
    "jacobian": "The recommended interval is the linearized one (identification.intervals: jacobian).",
}
_JACOBIAN = ("The Jacobian interval is linearized: estimate ± 1.96 standard deviations of s² (JᵀJ)⁻¹ in the fit's "
             "scaled coordinates (logarithmic for positive parameters). It assumes white residuals; residuals "
             "correlated in time (unmodelled dynamics, a drifting sensor) make it optimistic.")


def _table(stats: list[dict]) -> tuple[list[str], list[list[str]]]:
    sig = list(dict.fromkeys(s for st in stats for s in st["fit_pct"]))
    rows = []
    for st in stats:
        row = [Path(st["file"]).name]
        for s in sig:
            if s in st["fit_pct"]:
                unit, k = DISPLAY[s]
                fp = st["fit_pct"][s]
                row.append(("n/a" if math.isnan(fp) else f"{fp:.1f} %") + f" ({st['rmse'][s] * k:.3g} {unit})")
            else:
                row.append("")
        rows.append(row)
    return sig, rows


def render_page(run, figures: list[tuple[str, str]]) -> str:
    """report.html (Jinja2, autoescaped)."""
    from .. import __version__
    inp = run.inputs
    rows = [("config", inp.config_path), ("data", ", ".join(e.file for e in inp.experiments)),
            ("validation data", ", ".join(e.file for e in inp.validation) or "none"),
            ("experiments", "; ".join(f"{Path(e.file).name}: {e.t.size} samples, {e.duration:g} s, "
                                      f"{'closed loop (' + str(inp.controller) + ')' if e.closed_loop else 'open loop'}"
                                      f"{'' if e.uniform else ', non-uniform sampling'}" for e in inp.experiments))]
    if run.estimates:
        res = run.result
        rows += [("method", "output error: scipy.optimize.least_squares (trf) on the compiled simulator, "
                            "residuals weighted by each signal's noise level"),
                 ("noise levels", "; ".join(f"{Path(e.file).name}: " + ", ".join(
                     f"{s} {n[s] * DISPLAY[s][1]:.3g} {DISPLAY[s][0]}" for s in n)
                     for e, n in zip(inp.experiments, run.noise))),
                 ("fit", f"{res.nfev} simulations, residual variance s² = {run.s2:.3g} ({res.message})")]
    rows.append(("servo-design", __version__))
    params = []
    for i, p in enumerate(inp.parameters):
        lo, hi = run.ci95[i]
        jl, jh = run.ci95_jacobian[i]
        b = " ... ".join(p.display(x) if math.isfinite(x) else "∞" for x in (p.low, p.high))
        params.append([p.key, p.display(p.initial), p.display(run.estimates[p.key]),
                       f"{p.display(lo)} ... {p.display(hi)}", f"{p.display(jl)} ... {p.display(jh)}", b])
    keys = [k.split(".", 1)[-1] for k in run.estimates]
    corr = ([(k, [f"{v:+.3f}" for v in row]) for k, row in zip(keys, run.correlation)]
            if run.correlation is not None and len(keys) > 1 else [])
    fits = []
    if run.estimates:
        fits.append(("Fit data", _table(run.fit_stats)))
    if run.validation_stats:
        fits.append(("Validation data (not used in the fit)", _table(run.validation_stats)))
    frf = None
    if run.frf is not None:
        f = run.frf
        frf = (f"{f.method} estimate of {f.signal}/u_v from {Path(inp.experiments[0].file).name} "
               f"({'S_ry/S_ru: a closed-loop log with r, u_v and y' if f.method == 'indirect' else 'S_uy/S_uu'}); "
               f"it holds for the test's amplitude, u_v {f.amplitude:.3g} RMS ({f.peak:.3g} peak) about its mean. "
               f"Model: the plant {'with the estimates' if run.estimates else 'of the config'} linearized at the "
               "test's first samples. The data are in frf.csv.")
    return page("identification.html.j2", command="identify", heading="Identification", name=inp.cfg.name,
                rows=rows, warnings=run.warnings, params=params, method=run.ci95_method,
                interval_text=_INTERVALS[run.ci95_method] + " " + _JACOBIAN, keys=keys, corr=corr, fits=fits,
                frf=frf, figures=figures)


def write_pdf(html: str, folder: Path) -> Path:
    """report.pdf from the page (weasyprint, figures from ``folder``)."""
    import logging

    import weasyprint
    logging.getLogger("weasyprint").setLevel(logging.ERROR)
    logging.getLogger("fontTools").setLevel(logging.ERROR)
    p = folder / "report.pdf"
    weasyprint.HTML(string=html, base_url=str(folder)).write_pdf(str(p))
    return p
