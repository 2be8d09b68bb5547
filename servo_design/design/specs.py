"""Design specifications, the design result object and the spec check."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..analysis import LoopAnalysis

#: Loop -> the signal it controls (a force loop: p_L when only that is measured, see
#: :func:`controlled_signal`).
LOOPS = {"position": "x_p", "velocity": "v_p", "force": "F_L", "pressure": "p_L"}
#: Largest computation delay [samples] (a longer one is a slower sample time, not a delay).
MAX_DELAY = 10
MEASURABLE = ("x_p", "v_p", "p_A", "p_B", "p_L", "x_v", "v_v", "F_L")
#: Default recovery band of a load step, as a fraction of its peak deviation (``design.specs.load_step_recovery_band``).
LOAD_RECOVERY_BAND = 0.1


@dataclass(frozen=True)
class DesignSpecs:
    """What the closed loop must achieve (defaults a hydraulics engineer would start from).

    Parameters
    ----------
    loop : str
        Controlled quantity: ``"position"`` (x_p), ``"velocity"`` (v_p), ``"pressure"`` (p_L),
        ``"force"`` (the load-cell force F_L when measured, else the load pressure p_L, the
        thesis's simpler variant 2.2.2.2, whose steady force is off by the friction force).
    measured : tuple of str
        Measured plant signals; the controlled one must be among them.
    phase_margin : float
        Minimum |phase margin| [deg] (the grid PID aims 1 deg above it on its grid and keeps
        DESIGN_MARGIN_DEG above it on the exact margins; the verdict has no tolerance).
    gain_margin : float
        Minimum gain margin [dB].
    bandwidth : float or None
        Required closed-loop -3 dB bandwidth [Hz] (None: as high as the margins allow).
    crossover : float or None
        Required gain crossover [Hz] (None: free).
    overshoot : float
        Maximum step overshoot [fraction].
    settling_time : float or None
        Maximum 2 % settling time [s].
    sensitivity_peak : float
        Maximum Ms = max |S| [-].
    valve_command_limit : float
        |u_v| limit [-].
    sample_time : float
        Controller sample time [s].
    computation_delay : int
        Samples between the measurement and the valve command it produces (1: the command
        computed from step n is written at step n + 1, as on a PLC or servo drive). The
        sampled controllers carry it as states (:func:`servo_design.controller.with_computation_delay`).
    steady_state_error : float
        Largest error at the end of a nonlinear step [fraction of the step] (servo_design.verdict).
    load_step_deviation : float or None
        Largest peak deviation of the controlled signal after a nonlinear load step [SI unit of
        the signal] (None: no demand).
    load_step_recovery : float or None
        Longest recovery time after a nonlinear load step [s] (None: ``settling_time``).
    load_step_recovery_band : float
        Recovery band of a load step, as a fraction of its peak deviation, in (0, 1): the run has
        recovered once the deviation stays within it (servo_design.verdict.trace_checks).
    """

    loop: str = "position"
    measured: tuple = ("x_p",)
    phase_margin: float = 60.0
    gain_margin: float = 6.0
    bandwidth: float | None = None
    crossover: float | None = None
    overshoot: float = 0.05
    settling_time: float | None = None
    sensitivity_peak: float = 2.0
    valve_command_limit: float = 1.0
    sample_time: float = 1e-3
    computation_delay: int = 1
    steady_state_error: float = 0.02
    load_step_deviation: float | None = None
    load_step_recovery: float | None = None
    load_step_recovery_band: float = LOAD_RECOVERY_BAND

    def __post_init__(self):
        if self.loop not in LOOPS:
            raise ValueError(f"DesignSpecs.loop = {self.loop!r}: expected one of {', '.join(LOOPS)}")
        object.__setattr__(self, "measured", tuple(self.measured))
        for m in self.measured:
            if m not in MEASURABLE:
                raise ValueError(f"DesignSpecs.measured: {m!r}: expected signals from {', '.join(MEASURABLE)}")
        if self.controlled not in self.measured:
            raise ValueError(f"DesignSpecs.measured = {self.measured}: expected it to include the controlled "
                             f"signal {self.controlled!r} of the {self.loop} loop")
        for name, lo, hi in (("phase_margin", 0.0, 90.0), ("gain_margin", 0.0, 60.0), ("overshoot", 0.0, 10.0),
                             ("sensitivity_peak", 1.0, 100.0), ("valve_command_limit", 0.0, 10.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"DesignSpecs.{name} = {v!r}: expected a number in [{lo:g}, {hi:g}]")
        if not (isinstance(self.steady_state_error, (int, float)) and 0.0 <= self.steady_state_error <= 1.0):
            raise ValueError(f"DesignSpecs.steady_state_error = {self.steady_state_error!r}: expected a number in "
                             "[0, 1]")
        band = self.load_step_recovery_band
        if isinstance(band, bool) or not (isinstance(band, (int, float)) and 0.0 < band < 1.0):
            raise ValueError(f"DesignSpecs.load_step_recovery_band = {band!r}: expected a fraction in (0, 1)")
        for name in ("bandwidth", "crossover", "settling_time", "sample_time", "load_step_deviation",
                     "load_step_recovery"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"DesignSpecs.{name} = {v!r}: expected a positive number or None")
        d = self.computation_delay
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or not 0 <= d <= MAX_DELAY:
            raise ValueError(f"DesignSpecs.computation_delay = {d!r}: expected a whole number of samples in "
                             f"0 ... {MAX_DELAY}")
        if self.sample_time is None:
            raise ValueError("DesignSpecs.sample_time = None: expected a positive sample time [s]")

    @property
    def controlled(self) -> str:
        """Name of the controlled signal (force loop: F_L, or p_L when only that is measured)."""
        return controlled_signal(self.loop, self.measured)


def controlled_signal(loop: str, measured) -> str:
    """The signal a ``loop`` controls with the ``measured`` signals: :data:`LOOPS`, but a force
    loop without the load cell F_L and with p_L controls the load pressure p_L.

    The one rule behind :attr:`DesignSpecs.controlled`, for the places that hold only the
    config's (or a result's) ``loop`` and ``measured`` and no specs object.
    """
    if loop == "force" and "F_L" not in measured and "p_L" in measured:
        return "p_L"
    return LOOPS[loop]


@dataclass
class Design:
    """One controller design and its check against the specs.

    Attributes
    ----------
    method : str
    gains : dict of str to float
        Physical (SI) gains, e.g. Kp [1/m], Ki [1/(m s)], Kd [s/m], Tf [s] for a position PID.
    system : control.StateSpace
        Continuous controller, inputs ``[r, y...]`` (``info["inputs"]``), output u_v.
    controller : DiscreteController
        The sampled controller for the simulator.
    analysis : LoopAnalysis
        Continuous loop analysis.
    meets_specs : bool
    failed_specs : list of str
    analysis_discrete : LoopAnalysis or None
        Analysis with the sampled controller and its hold.
    info : dict
    """

    method: str
    gains: dict
    system: object
    controller: object
    analysis: LoopAnalysis
    meets_specs: bool
    failed_specs: list
    analysis_discrete: LoopAnalysis | None = None
    info: dict = field(default_factory=dict)


def _decimals(limit: float, digits: int) -> int:
    """Decimals that show ``limit`` with ``digits`` significant digits (at least 0)."""
    if not math.isfinite(limit) or limit == 0:
        return max(digits - 1, 0)
    return max(digits - 1 - math.floor(math.log10(abs(limit))), 0)


def shown(value: float, op: str, limit: float, unit: str = "", digits: int = 3) -> str:
    """``"value op limit unit"`` with as many decimals as it takes for the two to differ.

    A failed spec must never read as a pass: 0.3041 s against 0.3 s reads
    "0.304 s > 0.300 s", 59.96 deg against 60 deg "59.96 deg < 60.00 deg".

    Parameters
    ----------
    value, limit : float
        Achieved value and spec limit (same unit).
    op : str
        The comparison that failed, e.g. "<" or ">".
    unit : str
        Unit text appended to both numbers.
    digits : int
        Significant digits of the limit to start from.
    """
    u = f" {unit}" if unit else ""
    if not (math.isfinite(value) and math.isfinite(limit)):
        return f"{value:g}{u} {op} {limit:g}{u}"
    d = _decimals(limit, digits)
    while d < 12 and f"{value:.{d}f}" == f"{limit:.{d}f}":
        d += 1
    return f"{value:.{d}f}{u} {op} {limit:.{d}f}{u}"


def _signed_margin(value: float, limit: float, unit: str, name: str, f_hz: float | None) -> str:
    """``"|v| < limit unit (name +-|v| unit at f Hz)"``, the signed value with the same digits."""
    text = shown(abs(value), "<", limit, unit)
    sign = "-" if value < 0 else "+"
    at = f" at {f_hz:.4g} Hz" if f_hz is not None and math.isfinite(f_hz) else ""
    return f"{text} ({name} {sign}{text.split(' ')[0]} {unit}{at})"


def margin_failures(pm: float, gm: float, ms: float, specs: DesignSpecs, pre: str = "",
                    wc: float | None = None, wpc: float | None = None) -> list[str]:
    """The margin part of the verdict (one rule for every loop).

    For a loop whose closed loop is stable (from its eigenvalues; the caller checks that
    first): ``|PM| >=`` the
    phase-margin spec, ``|GM_dB| >=`` the gain-margin spec and ``Ms <=`` its spec, each on
    the unrounded value, no tolerance. ``pm``, ``gm`` are the reported (signed) margins
    [deg, dB] of :mod:`servo_design.margins`; ``wc``, ``wpc`` their crossings [Hz], named in
    the text.
    """
    out = []
    if not (abs(pm) >= specs.phase_margin):
        out.append(f"{pre}phase margin |PM| {_signed_margin(pm, specs.phase_margin, 'deg', 'PM', wc)}")
    if not (abs(gm) >= specs.gain_margin):
        out.append(f"{pre}gain margin |GM| {_signed_margin(gm, specs.gain_margin, 'dB', 'GM', wpc)}")
    if not (ms <= specs.sensitivity_peak):
        out.append(f"{pre}sensitivity peak Ms {shown(ms, '>', specs.sensitivity_peak)}")
    return out


def check_specs(a: LoopAnalysis, specs: DesignSpecs, label: str = "") -> list[str]:
    """Human-readable list of the specs the analysed loop fails (empty when all hold).

    The strict rule of :func:`margin_failures` on the margins (python-control's convention,
    :mod:`servo_design.margins`); bandwidth and crossover (the lowest gain crossover) at least
    their specs, overshoot and settling time at most theirs, on unrounded values.
    """
    pre = f"{label}: " if label else ""
    if not a.stable:
        return [f"{pre}closed loop unstable (largest pole real part "
                f"{np.max(np.real(a.closed_loop_poles)):.3g})" if a.sample_time is None else
                f"{pre}closed loop unstable (largest |z| {np.max(np.abs(a.closed_loop_poles)):.4g})"]
    out = margin_failures(a.phase_margin_deg, a.gain_margin_db, a.ms, specs, pre, a.crossover_hz,
                          a.phase_crossover_hz)
    if specs.bandwidth is not None and not (a.bandwidth_hz >= specs.bandwidth):
        out.append(f"{pre}bandwidth {shown(a.bandwidth_hz, '<', specs.bandwidth, 'Hz')}")
    low = a.gain_crossings[0][0] if a.gain_crossings else math.nan
    if specs.crossover is not None and not (low >= specs.crossover):
        out.append(f"{pre}crossover (lowest gain crossover) {shown(low, '<', specs.crossover, 'Hz')}")
    if a.step is not None:
        if not (a.step.overshoot_pct <= 100 * specs.overshoot):
            out.append(f"{pre}overshoot {shown(a.step.overshoot_pct, '>', 100 * specs.overshoot, '%')}")
        if specs.settling_time is not None and not (a.step.settling_time_s <= specs.settling_time):
            out.append(f"{pre}settling time {shown(a.step.settling_time_s, '>', specs.settling_time, 's')}")
    return out
