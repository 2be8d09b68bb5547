"""Every linearization checked: a sinestream on the nonlinear plant against the linear plant's Bode.

At a detail point, :func:`frequency_check` excites the *nonlinear* plant (the compiled
simulator, :func:`servo_design.sim.closed_loop.simulate`) with one small sine of the valve
command per frequency, estimates the plant's frequency response from the valve command to
the controlled output by correlation (the DFT at the excitation frequency over whole
periods), and compares it with the linear plant of that point (the linearization the
design used). The largest deviations in magnitude and phase below 0.5 omega_h are the
verdict's figures (:data:`FLAG_DB`, :data:`FLAG_DEG`).

Why closed loop
---------------
A position plant is an integrator from the valve command to x_p: a sine around the trimmed
command in open loop makes the piston drift away (any offset of the trim, the unequal flow
gains of a differential cylinder in and out, Coulomb friction), so the operating point the
linearization belongs to is lost within a few cycles, and the end stops end the run. The
check therefore runs the loop closed with the point's own designed controller, which holds
the operating point, and adds the excitation to the controller's output: the plant input
``u = u_ctrl + d``. Plant input and output are both measured, so the estimate
``Y(w) / U(w)`` is the plant's response whatever the controller does (there is no noise to
correlate with the feedback: the simulation is deterministic and the sensor ideal).
The controller's reference is held at the operating point.

Why the ZOH-sampled linear plant
--------------------------------
The simulator holds the command over each sample (zero-order hold) and reports the states
at the sample instants, so the sequences u[k], y[k] are related, for a linear plant, exactly
by the ZOH discretization G_d(z) of the continuous plant G(s) (python-control's
``c2d(..., "zoh")``). The deviation is judged against G_d(e^{jwT}); comparing with G(jw)
would charge the hold's half-sample lag (5 deg at 30 Hz and 1 ms) to the linearization.
Each frequency is rounded to a whole number of samples per period, so the DFT over whole
periods has no leakage at the excitation frequency.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..results import PointEntry, num_or_none
from .loops import plant_for

#: Valve-command amplitude of the sinestream [-, fraction of the rated command]: small, yet
#: the piston velocity it drives (about 1 % of the no-load velocity) moves it clear of the
#: stick band of the smoothed friction, where no viscous linearization holds.
AMPLITUDE = 0.01
#: Number of log-spaced frequencies, from :data:`LOW_RATIO` to :data:`HIGH_RATIO` times f_h.
N_FREQUENCIES = 10
LOW_RATIO = 0.05
HIGH_RATIO = 0.5
#: Periods run before the measured ones (transient of the change of frequency), and measured periods.
SETTLE_CYCLES = 3
MEASURED_CYCLES = 3
#: Shortest settling time given to each frequency [s], however short its periods.
MIN_SETTLE_S = 0.05
#: A deviation beyond these flags the linearization (unrounded values, no tolerance).
FLAG_DB = 0.5
FLAG_DEG = 3.0


@dataclass
class FrequencyCheck:
    """The sinestream estimate at one point, the linear plant beside it, and the largest deviations.

    ``frequencies_hz``: the excitation frequencies; ``estimate``: the nonlinear plant's
    response from the valve command to ``signal`` there [SI unit of the signal per unit
    command]; ``linear``: the ZOH-sampled linear plant at the same frequencies; ``curve_hz``,
    ``curve``: the continuous linear plant on a dense grid (the Bode the figure draws).
    ``max_db``, ``max_deg``: the deviation estimate / linear of largest magnitude (sign
    kept: negative, the nonlinear plant has less gain or more lag), at ``f_db_hz``,
    ``f_deg_hz``. ``amplitude``: the injected valve-command amplitude [-].
    """

    point: int
    signal: str
    amplitude: float
    f_limit_hz: float
    frequencies_hz: np.ndarray
    estimate: np.ndarray
    linear: np.ndarray
    curve_hz: np.ndarray = field(default_factory=lambda: np.zeros(0))
    curve: np.ndarray = field(default_factory=lambda: np.zeros(0, complex))
    max_db: float = float("nan")
    f_db_hz: float = float("nan")
    max_deg: float = float("nan")
    f_deg_hz: float = float("nan")
    controller: str = ""

    @property
    def flagged(self) -> bool:
        """True when a deviation exceeds :data:`FLAG_DB` or :data:`FLAG_DEG` (or was not measured)."""
        return not (abs(self.max_db) <= FLAG_DB and abs(self.max_deg) <= FLAG_DEG)

    def as_dict(self) -> dict:
        """The results.json entry (``frequency_check`` of an operating point)."""
        return {"max_db": num_or_none(self.max_db), "f_db_hz": num_or_none(self.f_db_hz),
                "max_deg": num_or_none(self.max_deg), "f_deg_hz": num_or_none(self.f_deg_hz),
                "amplitude": float(self.amplitude), "signal": self.signal,
                "f_limit_hz": num_or_none(self.f_limit_hz), "flagged": bool(self.flagged),
                "frequencies_hz": [float(f) for f in self.frequencies_hz],
                "deviation_db": [num_or_none(v) for v in _db(self.estimate / self.linear)],
                "deviation_deg": [num_or_none(v) for v in _deg(self.estimate / self.linear)]}


def _db(h):
    return 20.0 * np.log10(np.abs(h))


def _deg(h):
    return np.degrees(np.angle(h))


def excitation_controller(controller, r0: float):
    """The designed controller with its reference held at ``r0`` and the excitation added to its output.

    The reference input ``r`` of the returned controller is the excitation ``d`` [-], passed
    straight to the valve command (``D = 1``, not through the controller's computation
    delay); the designed law sees the constant ``r0`` through its ``one`` input, and
    ``r_dot`` (a constant reference's derivative) is dropped.
    """
    from ..controller import DiscreteController
    if controller.schedule:
        raise ValueError(f"{controller.name}: expected a fixed (unscheduled) controller for the frequency check")
    ins = list(controller.inputs)
    Bd, Dd = np.array(controller.Bd, float), np.array(controller.Dd, float)
    if "r" not in ins:
        raise ValueError(f"{controller.name}: inputs {ins}: expected a reference input 'r'")
    if "one" not in ins:
        ins.append("one")
        Bd = np.hstack([Bd, np.zeros((Bd.shape[0], 1))])
        Dd = np.hstack([Dd, np.zeros((1, 1))])
    ir, io = ins.index("r"), ins.index("one")
    Bd[:, io] += Bd[:, ir] * r0
    Dd[:, io] += Dd[:, ir] * r0
    Bd[:, ir], Dd[:, ir] = 0.0, 1.0
    if "r_dot" in ins:
        Bd[:, ins.index("r_dot")], Dd[:, ins.index("r_dot")] = 0.0, 0.0
    return DiscreteController(f"{controller.name} + excitation", controller.sample_time, tuple(ins),
                              controller.Ad, Bd, controller.Cd, Dd, u_limit=controller.u_limit,
                              u_offset=controller.u_offset, Aw=controller.Aw, z0=controller.z0)


def sinestream(f_h: float, sample_time: float, n: int = N_FREQUENCIES, low: float = LOW_RATIO,
               high: float = HIGH_RATIO) -> tuple[np.ndarray, np.ndarray]:
    """(frequencies [Hz], samples per period) log-spaced over ``low ... high`` x ``f_h``, whole samples per period.

    Frequencies that round to the same period are kept once; none lies above ``high * f_h``.
    """
    if not (f_h > 0 and np.isfinite(f_h)):
        raise ValueError(f"f_h = {f_h!r} Hz: expected a finite hydraulic natural frequency > 0")
    f = np.geomspace(low * f_h, high * f_h, n)
    periods = np.unique(np.ceil(1.0 / (f * sample_time) - 1e-9).astype(int))[::-1]
    periods = periods[periods >= 4]          # at least 4 samples a period (well below Nyquist)
    if periods.size == 0:
        raise ValueError(f"sample time {sample_time:g} s: too slow to excite up to {high * f_h:.3g} Hz")
    return 1.0 / (periods * sample_time), periods


def sinestream_signal(periods, sample_time: float, amplitude: float) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """(samples of the excitation [-], measured windows (first, end, samples per period)) of a sinestream.

    The frequencies follow one another in one signal, each sine starting at phase 0 (so the
    signal is continuous across a change), :data:`SETTLE_CYCLES` periods (at least
    :data:`MIN_SETTLE_S`) before its :data:`MEASURED_CYCLES` measured periods; a last zero sample
    ends it.
    """
    d, windows, k0 = [], [], 0
    for N in periods:
        N = int(N)
        settle = max(SETTLE_CYCLES, int(np.ceil(MIN_SETTLE_S / (N * sample_time))))
        n = (settle + MEASURED_CYCLES) * N
        d.append(amplitude * np.sin(2.0 * np.pi * np.arange(n) / N))
        windows.append((k0 + settle * N, k0 + n, N))
        k0 += n
    return np.concatenate(d + [np.zeros(1)]), windows


def correlate(y, u, windows) -> np.ndarray:
    """Y(w) / U(w) per window: the DFT coefficients at the window's frequency (whole periods, no leakage)."""
    est = np.empty(len(windows), complex)
    for m, (a, b, N) in enumerate(windows):
        e = np.exp(-2j * np.pi * np.arange(b - a) / N)        # a starts a whole period: phase 0
        est[m] = np.dot(y[a:b], e) / np.dot(u[a:b], e)
    return est


def frequency_check(plant, lin, point: PointEntry, controller, signal: str = "x_p", *,
                    amplitude: float = AMPLITUDE, n_frequencies: int = N_FREQUENCIES,
                    f_h: float | None = None, x0=None) -> FrequencyCheck:
    """Sinestream check of the linear plant at ``point`` against the nonlinear plant.

    Parameters
    ----------
    plant : HydraulicServoPlant
    lin : LinearGrid
        The grid's linear models (``point.grid_index`` picks the one checked).
    point : PointEntry
        The operating point (position, external force, f_h).
    controller : DiscreteController
        The point's fixed designed controller (holds the operating point; see the module
        docstring for why the loop is closed).
    signal : str
        The controlled output (``x_p``, ``v_p``, ``F_L`` or ``p_L``).
    amplitude : float
        Valve-command amplitude of every sine [-].
    f_h : float, optional
        Hydraulic natural frequency [Hz]; default ``point.natural_frequency_hz``.
    x0 : array_like (n_states,), optional
        The point's trimmed state (the operating point ``lin`` was linearized at, e.g.
        ``lin.ops.x[point.grid_index]``); default: trimmed again by the simulator
        (:func:`servo_design.sim.closed_loop.rest_state`).

    Returns
    -------
    FrequencyCheck
    """
    import control as ct

    from ..sim.closed_loop import simulate
    from ..sim.scenarios import SampledScenario, signal_at_rest
    if not (0 < amplitude <= controller.u_limit):
        raise ValueError(f"amplitude = {amplitude!r}: expected 0 < amplitude <= {controller.u_limit:g}")
    fh = float(point.natural_frequency_hz if f_h is None else f_h)
    T = float(controller.sample_time)
    freqs, periods = sinestream(fh, T, n_frequencies)
    r0 = float(point.x_p) if signal == "x_p" else signal_at_rest(plant, point, signal)
    ctrl = excitation_controller(controller, r0)
    d, windows = sinestream_signal(periods, T, amplitude)
    t = np.arange(d.size) * T
    sc = SampledScenario(duration=float(t[-1]), start=float(point.x_p), signal="u_v",
                         load_force=float(point.F_ext - plant.load.force), times=tuple(t), values=tuple(d))
    res = simulate(plant, ctrl, sc, x0=x0)
    if res.info.get("solver_failed") or len(res.t) < t.size:
        raise RuntimeError(f"point {point.index}: the sinestream run failed ({res.info.get('message')})")
    est = correlate(np.asarray(res.signal(signal), float), np.asarray(res.u, float), windows)
    P = plant_for(lin, point.grid_index, [signal])
    G = ct.ss(P.A, P.B, P.C, P.D)
    lin_d = np.asarray(ct.c2d(G, T, "zoh")(np.exp(2j * np.pi * freqs * T))).ravel()
    curve_hz = np.geomspace(0.5 * freqs[0], HIGH_RATIO * fh * 1.6, 200)
    curve = np.asarray(G(2j * np.pi * curve_hz)).ravel()
    out = FrequencyCheck(point.index, signal, float(amplitude), HIGH_RATIO * fh, freqs, est, lin_d,
                         curve_hz, curve)
    dev = est / lin_d
    ddb, ddeg = _db(dev), _deg(dev)
    i, j = int(np.argmax(np.abs(ddb))), int(np.argmax(np.abs(ddeg)))
    out.max_db, out.f_db_hz, out.max_deg, out.f_deg_hz = float(ddb[i]), float(freqs[i]), float(ddeg[j]), float(freqs[j])
    return out


def check_text(fc: FrequencyCheck, where: str) -> str | None:
    """The warning sentence of a flagged check, or None when it passes."""
    if not fc.flagged:
        return None
    return (f"Linearization check at {where}: the nonlinear plant's frequency response from the valve command "
            f"to {fc.signal} departs from the linear model by {fc.max_db:+.2f} dB at {fc.f_db_hz:.3g} Hz and "
            f"{fc.max_deg:+.1f} deg at {fc.f_deg_hz:.3g} Hz (limits {FLAG_DB:g} dB, {FLAG_DEG:g} deg, below "
            f"{fc.f_limit_hz:.3g} Hz = 0.5 f_h, sine of {100 * fc.amplitude:g} % valve command). The design's "
            f"margins rest on that linear model: trust the nonlinear verification runs at this point more than "
            f"its linear margins.")


def check_details(plant, lin, details, points, designs, controllers, signal: str = "x_p") -> list[str]:
    """:func:`frequency_check` at every detail point; sets ``DetailPoint.frequency_check``, returns warnings.

    The plant's response does not depend on the controller that holds the operating point, so
    one check per point is enough: with the first controller designed there.
    """
    from .loops import design_at
    by_index = {p.index: p for p in points}
    out, wheres = [], {}
    for dp in details:
        p = by_index[dp.index]
        num, _, rest = dp.label.partition(": ")
        where = f"point {num.lstrip('#')}" + (f" ({rest})" if rest else "")
        for c in controllers:
            try:
                ctrl = design_at(designs[c], p.grid_index, c).controller
                dp.frequency_check = frequency_check(plant, lin, p, ctrl, signal,
                                                     x0=lin.ops.x[tuple(p.grid_index)])
                dp.frequency_check.controller = c
            except Exception as exc:  # noqa: BLE001 - one point's failed check must not end the run: report it
                out.append(f"Linearization check at {where}: the sinestream with the {c} design could not be "
                           f"evaluated ({type(exc).__name__}: {exc}); this point's linear model is unchecked.")
                continue
            wheres[dp.index] = where
            break
    checks = [dp.frequency_check for dp in details if dp.frequency_check is not None]
    flagged = [fc for fc in checks if fc.flagged]
    if len(flagged) == 1:
        out.append(check_text(flagged[0], wheres[flagged[0].point]))
    elif flagged:
        out.append(summary_text(flagged, len(checks), wheres))
    return out


def summary_text(flagged: list[FrequencyCheck], n_checked: int, wheres: dict[int, str]) -> str:
    """One warning sentence for several flagged points: which, and the worst deviations where."""
    wdb = max(flagged, key=lambda fc: abs(fc.max_db))
    wdeg = max(flagged, key=lambda fc: abs(fc.max_deg))
    fc0 = flagged[0]
    return (f"Linearization check: at {len(flagged)} of {n_checked} detail points "
            f"({', '.join(str(fc.point) for fc in flagged)}) the nonlinear plant's frequency response from the "
            f"valve command to {fc0.signal} departs from the linear model by more than {FLAG_DB:g} dB or "
            f"{FLAG_DEG:g} deg below 0.5 f_h (sine of {100 * fc0.amplitude:g} % valve command); worst "
            f"{wdb.max_db:+.2f} dB at {wdb.f_db_hz:.3g} Hz at {wheres[wdb.point]} and {wdeg.max_deg:+.1f} deg at "
            f"{wdeg.f_deg_hz:.3g} Hz at {wheres[wdeg.point]}. The margins there rest on a linear model the plant "
            f"does not follow at this amplitude: trust the nonlinear verification runs more than the linear "
            f"margins (the report's linearization check shows the curves).")
