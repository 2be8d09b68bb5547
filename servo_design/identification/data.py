"""Experiments: measured signal CSVs read into SI arrays, checked for what a fit needs.

A file holds ``t [s]``, the valve command ``u_v [-]`` (or, for a closed-loop
log, the reference ``r`` in the loop's unit and no ``u_v``), optional
``F_ext`` (the whole external force, positive opposing extension) and at
least one measured signal of :data:`MEASURED`. Other columns are ignored, so a
``trajectory.csv`` of ``servo-design simulate`` reads back with only its
measurable columns used. Pressures are gauge. Sampling may be non-uniform.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..config import MAX_SIM_SAMPLES
from ..datafiles import DataFileError, read_header, read_signals
from ..linearization import signal_unit

#: Signals a fit compares, in this order.
MEASURED = ("x_p", "v_p", "p_A", "p_B", "p_S")
#: Leading samples averaged for the initial state at most.
REST_SAMPLES = 50


def signal_units(motor: bool) -> dict[str, str]:
    """SI unit of each data column (a motor's position is an angle, its force a torque), as
    :func:`servo_design.linearization.signal_unit` names them; the valve command reads as a plain number."""
    return {**{k: signal_unit(k, motor) for k in (*MEASURED, "F_ext")}, "u_v": ""}


@dataclass
class Experiment:
    """One measured record, SI, time from 0 (the file's first time subtracted).

    Attributes
    ----------
    file : str
    t : ndarray
        Sample times from 0 [s].
    t0 : float
        The file's first time [s].
    u_v, r, F_ext : ndarray or None
        Valve command [-] (open loop), reference (closed loop, no ``u_v``), whole external force.
    signals : dict
        Measured signal name -> values (at ``t``).
    sample_time : float
        The median sample interval [s] (the simulator's step of record).
    uniform : bool
        All intervals equal to 1e-6.
    rest : int
        Leading samples with the input at its first value (averaged for the start).
    """

    file: str
    t: np.ndarray
    t0: float
    u_v: np.ndarray | None
    r: np.ndarray | None
    F_ext: np.ndarray | None
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    sample_time: float = 0.0
    uniform: bool = True
    rest: int = 1

    @property
    def closed_loop(self) -> bool:
        return self.u_v is None

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def with_signals(self, signals: dict[str, np.ndarray]) -> "Experiment":
        """The same record with other measured values (a bootstrap draw)."""
        return replace(self, signals=dict(signals))

    def initial(self, name: str) -> float | None:
        """Mean of the signal over the leading rest samples, or None if not measured."""
        y = self.signals.get(name)
        return None if y is None else float(np.mean(y[:self.rest]))


def read_experiment(path: str, motor: bool = False, reference_unit: str | None = None) -> Experiment:
    """Read one experiment file (format: module docstring).

    Parameters
    ----------
    path : str
    motor : bool
        Read positions as angles and forces as torques.
    reference_unit : str, optional
        SI unit of ``r`` for a closed-loop log (the loop's unit); None: ``r`` is not read.

    Raises
    ------
    DataFileError
        One line naming the file: besides :func:`~servo_design.datafiles.read_signals`'s
        checks, no ``u_v`` (and no usable ``r``), no measured signal, too many samples.
    """
    units = signal_units(motor)
    names = [n for n, _ in read_header(path)]
    optional = {k: units[k] for k in (*MEASURED, "F_ext")}
    if "u_v" in names:
        d = read_signals(path, {"t": "s", "u_v": ""}, optional)
    elif "r" in names and reference_unit is not None:
        d = read_signals(path, {"t": "s", "r": reference_unit}, optional)
    else:
        hint = (" (a closed-loop log with r needs --controller NAME)" if "r" in names else "")
        raise DataFileError(path, f"{path}: no column u_v, expected columns t [s], u_v [-] and measured signals "
                                  f"such as x_p [mm], p_A [bar]{hint} (found: {', '.join(names)})")
    r_logged = None
    if "u_v" in d and "r" in names and reference_unit is not None:
        unit = dict(read_header(path))["r"].strip()
        if unit not in ("-", "1", ""):      # a closed-loop log's reference (an open-loop one is the command)
            r_logged = read_signals(path, {"t": "s", "r": reference_unit})["r"]
    measured = {k: d[k] for k in MEASURED if k in d}
    if not measured:
        raise DataFileError(path, f"{path}: no measured signal, expected at least one of "
                                  + ", ".join(f"{k} [{units[k]}]" for k in MEASURED))
    t_file = d["t"]
    t = t_file - t_file[0]
    dt = np.diff(t)
    h = float(np.median(dt))
    if t[-1] / h > MAX_SIM_SAMPLES:
        raise DataFileError(path, f"{path}: column t: {t[-1]:g} s at a median interval of {h:g} s is "
                                  f"{t[-1] / h:.3g} samples, expected at most {MAX_SIM_SAMPLES}")
    u = d.get("u_v", d.get("r"))
    moved = np.flatnonzero(np.abs(u - u[0]) > 1e-12 * max(1.0, float(np.max(np.abs(u)))))
    rest = int(moved[0]) if moved.size else len(u)
    return Experiment(file=str(path), t=t, t0=float(t_file[0]), u_v=d.get("u_v"), r=d.get("r", r_logged), F_ext=d.get("F_ext"), signals=measured, sample_time=h,
                      uniform=bool(np.all(np.abs(dt - h) <= 1e-6 * h)), rest=max(1, min(rest, REST_SAMPLES)))


def noise_estimate(y: np.ndarray) -> float:
    """Standard deviation of white measurement noise from the second differences [unit of y].

    For a signal that is smooth over a few samples, ``y[k+1] - 2 y[k] + y[k-1]``
    is the noise's (variance 6 sigma^2); a median-based scale (1.4826 MAD) keeps
    steps and spikes from inflating it. Never below 1e-9 of the signal's range.
    """
    d2 = np.diff(np.asarray(y, float), 2)
    if d2.size < 3:
        return max(float(np.ptp(y)) * 1e-3, 1e-12)
    sigma = 1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / np.sqrt(6.0)
    return max(sigma, 1e-9 * float(np.ptp(y)), 1e-15)
