"""The figures and the HTML page of ``servo-design simulate`` (they read a finished SimulationRun)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..simulation import DISPLAY, FIGURES, SimulationRun, error_text, trajectory_columns
from ..results import CONTROLLER_LABELS
from .page import page


def _display(run: SimulationRun, signal: str) -> tuple[str, float]:
    return DISPLAY[signal][run.is_motor]


def _trace(run: SimulationRun, signal: str) -> np.ndarray:
    return np.asarray(run.result.signal(signal))


def write_figures(run: SimulationRun, folder: Path) -> list[tuple[str, str]]:
    """The PNG figures; returns (file, caption) in page order."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    r = run.result
    t = np.asarray(r.t)
    sig = run.inputs.signal
    out = []

    def save(fig, name, caption):
        fig.savefig(folder / name, dpi=110)
        plt.close(fig)
        out.append((name, caption))

    rows = ["x_p", "v_p"] if sig in ("u_v", "x_p") else [sig, "x_p"]
    fig, axes = plt.subplots(len(rows), 1, sharex=True, figsize=(7.4, 4.6), constrained_layout=True)
    for ax, s in zip(axes, rows):
        unit, k = _display(run, s)
        if s == sig:
            ax.plot(t, np.asarray(r.r) * k, "--", color="0.4", label="reference r")
        ax.plot(t, _trace(run, s) * k, color="#1f77b4", label=s)
        ax.set_ylabel(f"{s} [{unit}]")
        ax.grid(True, alpha=0.3)
        if s == sig:
            ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    save(fig, FIGURES[0], "Position and velocity" if sig in ("u_v", "x_p") else f"{sig} and its reference")

    fig, ax = plt.subplots(figsize=(7.4, 3.0), constrained_layout=True)
    lim = float(r.info.get("u_limit", 1.0))
    if np.any(np.abs(np.asarray(r.u_cmd) - np.asarray(r.u)) > 0):
        ax.step(t, r.u_cmd, where="post", color="0.6", lw=1.0, label="u_v asked (before saturation)")
    ax.step(t, r.u, where="post", color="#d62728", label="u_v applied")
    ax.plot(t, np.asarray(r.x)[:, 4], color="#2ca02c", lw=1.0, label="spool x_v")
    near = np.max(np.abs(r.u_cmd)) > 0.5 * lim      # the limits only when the command comes near them
    for y in ((-lim, lim) if near else ()):
        ax.axhline(y, color="0.3", lw=0.6, ls=":")
    ax.set_ylabel("valve [-]")
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    save(fig, FIGURES[1], "Valve command and spool position" + (f" (saturation at ±{lim:g}, dotted)" if near else
                                                                   f" (saturation at ±{lim:g}, not reached)"))

    fig, ax = plt.subplots(figsize=(7.4, 3.2), constrained_layout=True)
    x = np.asarray(r.x)
    ax.plot(t, x[:, 2] * 1e-5, label="p_A")
    ax.plot(t, x[:, 3] * 1e-5, label="p_B")
    if "p_S" in run.state_names:
        ax.plot(t, x[:, run.state_names.index("p_S")] * 1e-5, label="p_S", color="0.4")
    ax.set_ylabel("gauge pressure [bar]")
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    save(fig, FIGURES[2], "Chamber pressures (gauge)")

    if run.following_error is not None:
        unit, k = _display(run, sig)
        fig, ax = plt.subplots(figsize=(7.4, 2.8), constrained_layout=True)
        ax.plot(t, (np.asarray(r.r) - _trace(run, sig)) * k, color="#9467bd")
        ax.axhline(0.0, color="0.3", lw=0.6)
        ax.set_ylabel(f"r - {sig} [{unit}]")
        ax.set_xlabel("t [s]")
        ax.grid(True, alpha=0.3)
        save(fig, FIGURES[3], "Following error")
    return out


def render_page(run: SimulationRun, figures: list[tuple[str, str]]) -> str:
    """report.html: what was run, the following error, warnings, the figures (Jinja2, autoescaped)."""
    from .. import __version__
    r = run.result
    info = r.info
    what = {"command": "valve command file (open loop)", "reference": "reference file",
            "profile": "profile entry"}[run.inputs.kind]
    label = ("none (open loop)" if run.inputs.method is None else
             f"{CONTROLLER_LABELS.get(run.inputs.method, run.inputs.method)}, scheduled over the operating grid "
             "as servo-design run designs it")
    rows = [("config", run.config), ("input", f"{what}: {run.inputs.source}"), ("controller", label),
            ("simulated", f"{float(r.t[-1]):g} s, {len(r.t)} samples of {info['sample_time'] * 1e3:g} ms"),
            ("start", f"x_p = {float(r.x[0, 0]) * _display(run, 'x_p')[1]:.6g} {_display(run, 'x_p')[0]}, "
                      f"p_A = {float(r.x[0, 2]) * 1e-5:.4g} bar, p_B = {float(r.x[0, 3]) * 1e-5:.4g} bar")]
    text = error_text(run)
    if text is not None:
        unit, k = _display(run, run.inputs.signal)
        rows += [("following error, max", f"{run.following_error['max'] * k:.4g} {unit}"),
                 ("following error, RMS", f"{run.following_error['rms'] * k:.4g} {unit}")]
    rows += [("solver", f"{info['method']}, {info['n_steps']} steps ({info['n_rejected']} rejected), "
                        f"{info['wall_time_s']:.2f} s" + (", FAILED" if info["solver_failed"] else "")),
             ("servo-design", __version__)]
    cols = [f"{n} [{u}]" for n, u, _ in trajectory_columns(run)]
    return page("simulate.html.j2", command="simulate", heading="Simulation", name=run.name, rows=rows,
                warnings=run.warnings, figures=figures, columns=cols)
