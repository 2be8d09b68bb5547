"""Writing a run's outputs (results.json, models, controllers, gains, figures, report) into a
fresh folder that :func:`servo_design.outputs.folder.atomic_folder` swaps into place.
"""
from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from ..progress import StageTimer
from ..results import RunResult, dedupe, gain_unit, is_tuning_knob, sanitize


OUTPUT_FILES = ("results.json", "linear_models.npz", "linear_models.mat", "gains.csv")


def write_outputs(result: RunResult, out_dir: str | os.PathLike, formats: Sequence[str] = ("html", "pdf"),
                  timer: StageTimer | None = None) -> Path:
    """Write every output into a temporary sibling of ``out_dir``, then swap it into place.

    :func:`servo_design.outputs.atomic_folder`: ``out_dir`` is checked first
    (it may hold only what an earlier run wrote, unchanged), the new folder
    gets a manifest and replaces it in one atomic step; on any failure the
    temporary folder is removed and ``out_dir`` is untouched.
    """
    from .folder import atomic_folder, check_target
    out = check_target(out_dir, option="output folder")
    with atomic_folder(out, kind="run") as tmp:
        _write_all(result, tmp, formats, timer or StageTimer())
    return out


#: Plain names of the metrics whose null values are summarized, and why such a value is missing.
_METRIC_NAMES = {"rise_time_s": "rise time", "overshoot_pct": "overshoot", "settling_time_s": "settling time",
                 "oscillation_hz": "oscillation frequency", "load_recovery_time_s": "load-step recovery time"}
_WHY_NULL = {
    "rise_time_s": "a load step or hold has no reference step, and a response that never crosses 90 % has no "
                   "rise time",
    "overshoot_pct": "a load step or hold has no reference step",
    "settling_time_s": "a load step or hold has no reference step, and a run still outside the 2 % band at its "
                       "end has no settling time (its verdict says so)",
    "oscillation_hz": "none of them oscillates in its tail, so there is no frequency to give (not a fault)",
    "load_recovery_time_s": "the deviation did not come back within 10 % of its peak before the run ended (the "
                            "load-step verdict of those runs names it)"}
_WHERE = {"verification": "nonlinear verification runs at the grid points",
          "midpoints": "nonlinear runs between the grid points",
          "operating_points": "local designs' nonlinear steps"}


def _nonfinite_summary(paths: list[str]) -> list[str]:
    """One sentence per kind of missing value (indices folded), instead of one per value.

    A metric that does not exist for a run (a load step's rise time, the frequency of an
    oscillation that is not there) is written as null; the sentence says where, how often
    and why, in words, not as a JSON path.
    """
    import re
    groups: dict[str, int] = {}
    for p in paths:
        key = re.sub(r"\[\d+\]", "[*]", p.split(" = ")[0].replace("results.json: ", ""))
        groups[key] = groups.get(key, 0) + 1
    merged: dict[tuple, list[str]] = {}          # the step figures missing in the same runs: one sentence
    out = []
    for key, n in groups.items():
        section, metric = key.split("[*]", 1)[0], key.rsplit(".", 1)[-1]
        if metric in _METRIC_NAMES and section in _WHERE:
            ctrl = re.search(r"designs\.([^.]+)\.", key)
            family = "step" if metric in ("rise_time_s", "overshoot_pct", "settling_time_s") else metric
            merged.setdefault((section, ctrl.group(1) if ctrl else "", n, family), []).append(metric)
        elif re.fullmatch(r"operating_points\[\*\]\.designs\.[^.]+\.gains\.\w+", key):
            ctrl, name = key.split(".")[2], key.split(".")[-1]
            why = (": the tuner put no limit on w_c / w_i there" if name == "integral_cap" else
                   "; check that design's gains")
            out.append(f"The {ctrl} design's {name} is infinite or undefined at {n} grid point{'s' if n > 1 else ''}"
                       f"{why}. results.json holds null there and the report n/a.")
        elif key == "summary[*].nonlinear[*].worst":
            out.append(f"results.json: summary[].nonlinear[].worst is null in {n} row{'s' if n > 1 else ''}: the "
                       f"worst run there did not settle or recover before it ended (page 1 says 'not within t s', "
                       f"with the run's length; its verdict names it).")
        else:
            out.append(f"results.json: {key} is not a finite number (NaN or infinite) at {n} "
                       f"place{'s' if n > 1 else ''} and is written as null; the report shows n/a there.")
    for (section, ctrl, n, family), metrics in merged.items():
        names = [_METRIC_NAMES[m] for m in metrics]
        what = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
        why = "; ".join(dict.fromkeys(_WHY_NULL[m] for m in metrics)) if family != "step" else (
            _WHY_NULL["settling_time_s"] if "settling_time_s" in metrics else _WHY_NULL[metrics[0]])
        if section == "operating_points":
            why = "the local design's small step did not reach 90 % or settle in the 2 % band within its run"
        who = f" ({ctrl})" if ctrl else ""
        verb = "is" if len(names) == 1 else "are"
        out.append(f"The {what} {verb} undefined in {n} {_WHERE[section]}{who}: {why}. results.json holds null "
                   f"there and the report n/a.")
    return out


def confined(folder: Path, name: str) -> Path:
    """``folder/name``, refusing any name that would leave ``folder``."""
    p = (folder / name).resolve()
    if folder.resolve() not in p.parents:
        raise ValueError(f"output path {name!r}: expected a path inside {folder}")
    return p


def _write_all(result: RunResult, folder: Path, formats, timer: StageTimer) -> None:
    from .. import report
    from ..report import plots
    figdir = confined(folder, "figures")
    figdir.mkdir()
    with timer("figures"):
        figures = plots.make_figures(result, figdir)
    nonfinite: list[str] = []
    clean = sanitize(result.to_json(), nonfinite)
    warnings = list(result.warnings) + _nonfinite_summary(nonfinite)
    clean["warnings"] = dedupe(warnings)
    result.warnings = clean["warnings"]
    with timer("results.json, models, gains"):
        with open(confined(folder, "results.json"), "w", encoding="utf-8") as fh:
            json.dump(clean, fh, indent=1, allow_nan=False)
        _write_models(result, folder)
        _write_gains_csv(result, confined(folder, "gains.csv"))
    for f in formats:
        with timer(f"report {f}"):
            report.render_report(result, figures, folder, formats=(f,))
    # run timings vary from run to run: beside results.json, so that it stays byte-identical
    with open(confined(folder, "timings.json"), "w", encoding="utf-8") as fh:
        json.dump(sanitize({**dict(result.timings), **dict(timer.times)}), fh, indent=1, allow_nan=False)


def _write_models(result: RunResult, folder: Path) -> None:
    lin = result.linear_grid
    if lin is None:
        return
    lin = with_measured_outputs(lin, result)
    ctrl = {k: v for arrays in result.controller_exports.values() for k, v in arrays.items()}
    lin.save_npz(confined(folder, "linear_models.npz"))
    lin.save_mat(confined(folder, "linear_models.mat"), extra=ctrl)
    if ctrl:
        np.savez_compressed(confined(folder, "controllers.npz"), **ctrl)


def with_measured_outputs(lin, result: RunResult):
    """The grid with a C/D row for every signal a controller measures (x_p first), named in ``outputs``."""
    names = list(lin.outputs)
    for arrays in result.controller_exports.values():
        for s in arrays[next(k for k in arrays if k.endswith("_inputs"))][1:]:
            if str(s) not in names:
                names.append(str(s))
    if names == list(lin.outputs):
        return lin
    from ..linearization import Scaling
    n = lin.A.shape[-1]
    rows, scales = [], []
    for s in names:
        if s in lin.outputs:
            k = list(lin.outputs).index(s)
            rows.append(lin.C[..., k, :]), scales.append(lin.scaling.y[k])
        elif s in lin.states:
            k = list(lin.states).index(s)
            rows.append(np.broadcast_to(np.eye(n)[k], lin.A.shape[:2] + (n,))), scales.append(lin.scaling.x[k])
        else:           # p_L, F_L, p_S: the grid's signal rows, scaled as pressures or forces
            rows.append(np.broadcast_to(np.asarray(lin.rows[s], float), lin.A.shape[:2] + (n,)))
            scales.append(lin.scaling.u[1] if s == "F_L" else lin.scaling.x[list(lin.states).index("p_A")])
    C = np.stack(rows, axis=-2)
    D = np.zeros(C.shape[:-1] + (lin.B.shape[-1],))
    import dataclasses
    return dataclasses.replace(lin, C=C, D=D, outputs=tuple(names),
                               scaling=Scaling(lin.scaling.x, lin.scaling.u, np.asarray(scales, float)),
                               y0=None, _cache={})


def _write_gains_csv(result: RunResult, path: Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        load_col = "p_L_Pa" if result.load_axis == "p_L" else "F_ext_N"
        w.writerow(["controller", "index", "i", "j", "x_p_m", load_col, "kind", "name", "value", "unit"])
        signal = _controlled(result)
        for c in result.controllers:
            for p in result.points:
                d = p.designs.get(c)
                if d is None:
                    continue
                load = p.p_L if result.load_axis == "p_L" else p.F_ext
                # the gains of the law first, then the design's tuning knobs
                for k in sorted(d.gains, key=is_tuning_knob):
                    w.writerow([c, p.index, p.grid_index[0], p.grid_index[1], repr(p.x_p), repr(load),
                                "tuning" if is_tuning_knob(k) else "gain", k, repr(d.gains[k]),
                                gain_unit(k, signal, result.is_motor)])


def _controlled(result: RunResult) -> str:
    """The loop's controlled signal (from the resolved design parameters)."""
    from ..design.specs import LOOPS, controlled_signal
    loop = ((result.parameters or {}).get("design") or {}).get("loop", "position")
    measured = ((result.parameters or {}).get("design") or {}).get("measured") or []
    # a result without a known loop (hand-made, older) reads as a position loop
    return controlled_signal(loop, measured) if loop in LOOPS else "x_p"
