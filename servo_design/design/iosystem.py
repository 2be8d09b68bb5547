"""The scheduled controller in continuous time, as a python-control ``NonlinearIOSystem``.

python-control cannot interconnect a sampled controller with a continuous plant, so
:func:`scheduled_iosystem` gives the continuous law of a :class:`~.schedule.GridDesign`
method (its ``A, B, C, D``, before sampling), scheduled exactly as :func:`~.schedule.schedule`
schedules the sampled one: the same axes and nodes, multilinear interpolation with the
nearest value held outside, the trimmed valve opening interpolated and the signal trims
held from the nearest grid point, the optional ``p_L_f`` filter, the valve limit and
back-calculation anti-windup. It closes the loop on ``plant.to_iosystem()`` in
``ct.interconnect``::

    K = scheduled_iosystem(gd, "pid")
    G = plant.to_iosystem(outputs=("x_p", "p_A", "p_B", "p_L"))
    loop = ct.interconnect([G, K], inplist=["r", "F_ext"], outlist=["x_p", "u_v"])

What the continuous law leaves out is what sampling adds: the zero-order hold (about half
a sample of lag) and the computation delay of ``specs.computation_delay`` samples. The
sampled law is the one the workbench verifies (:func:`servo_design.simulate`).
"""
from __future__ import annotations

import dataclasses

import control as ct
import numpy as np

from ..controller import DiscreteController, grid_weights
from ..linearization import signal_unit
from .schedule import GridDesign, schedule

#: Signals the controller may read that a plant's ``to_iosystem`` outputs carry under the same name.
PLANT_SIGNALS = ("x_p", "v_p", "p_A", "p_B", "p_L", "F_L", "x_v", "v_v")


class ScheduledIOSystem(ct.NonlinearIOSystem):
    """A continuous-time scheduled controller (a ``control.NonlinearIOSystem``), see the module docstring.

    States ``z0 .. z{n-1}`` (deviation from each grid point's trim: zero is the trim) and, with
    a p_L filter, ``p_L_f``. Inputs: the law's signals (``r``, then the measured ones, SI) and
    any scheduling signal it does not read otherwise. Output ``u_v``, saturated at ``u_limit``.

    Attributes
    ----------
    table : DiscreteController
        The scheduled tables, continuous matrices in the places of ``Ad .. Dd`` (its
        ``sample_time`` is only the sampled law's, kept for reference).
    Aw : ndarray (n,)
        Back-calculation rate on the states [1/s]: ``dz/dt += Aw (sat(u) - u)``.
    u_limit : float
        Valve command limit [-].
    schedule_tau : float
        Time constant of the p_L filter [s] (0: none).
    signal_units : dict of str to str
        SI unit of every input and output (and of the state ``p_L_f``; the states z have none).
    """

    def __init__(self, table: DiscreteController, aw: np.ndarray, name: str, motor: bool = False):
        self.table = table
        self.Aw = np.asarray(aw, float)
        self.u_limit = float(table.u_limit)
        self.schedule_tau = float(table.schedule_tau)
        law = [s for s in table.inputs if s != "one"]
        # an axis of one node schedules nothing: its signal is not needed
        live = [np.size(c) > 1 for c in table.schedule_grid]
        sched = ["p_L" if s == "p_L_f" else s for s, on in zip(table.schedule, live) if on]
        ins = law + [s for s in dict.fromkeys(sched) if s not in law]
        for s in ins:
            if s not in PLANT_SIGNALS and s not in ("r", "r_dot"):
                raise ValueError(f"{name}: controller signal {s!r}: expected one of r, r_dot, "
                                 f"{', '.join(PLANT_SIGNALS)}")
        self._law = np.array([ins.index(s) for s in law], dtype=int)
        self._one = "one" in table.inputs
        self._nz = table.n_states
        filt = self.schedule_tau > 0 and any(on and s == "p_L_f" for s, on in zip(table.schedule, live))
        self.schedule_tau = self.schedule_tau if filt else 0.0
        self._sched = [(-1 if not on else None if s == "p_L_f" else ins.index(s))
                       for s, on in zip(table.schedule, live)]
        self._i_pl = ins.index("p_L") if filt else None
        states = [f"z{k}" for k in range(self._nz)] + (["p_L_f"] if filt else [])
        self._stack = np.concatenate([np.concatenate([table.Ad, table.Bd], axis=-1),
                                      np.concatenate([table.Cd, table.Dd], axis=-1)], axis=-2)
        self._last = None
        super().__init__(self._update, self._output, inputs=ins, outputs=["u_v"], states=states, name=name)
        self.signal_units = {s: signal_unit(s, motor) for s in ins + ["u_v"]}
        if filt:
            self.signal_units["p_L_f"] = "Pa"

    def _law_at(self, x, u):
        """(dz/dt, u_s) at state x and inputs u: the law at the current schedule.

        The tables as one stacked array ``[[A, B], [C, D]]`` per node, interpolated with the
        weights of :func:`~servo_design.controller.grid_weights` (the rule of
        :meth:`DiscreteController.matrices_at`). python-control evaluates the output
        several times at one (x, u) while it resolves the interconnection: the last
        result is kept.
        """
        key = (x.tobytes(), u.tobytes())
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        nz, tab = self._nz, self.table
        sigma = [x[nz] if i is None else 0.0 if i < 0 else u[i] for i in self._sched]
        idx, wts = grid_weights(tab.schedule_grid, np.asarray(sigma, float))
        S = sum(wt * self._stack[i] for i, wt in zip(idx, wts) if wt != 0.0)
        v = np.concatenate([x[:nz], u[self._law], [1.0] if self._one else []])
        out = S @ v
        uc = float(tab.u_offset + out[nz])
        us = min(max(uc, -self.u_limit), self.u_limit)
        dz = out[:nz] + self.Aw * (us - uc)
        self._last = (key, (dz, us))
        return dz, us

    def _update(self, t, x, u, params):
        x, u = np.asarray(x, float), np.asarray(u, float)
        dz = self._law_at(x, u)[0].copy()
        if self._i_pl is None:
            return dz
        return np.append(dz, (u[self._i_pl] - x[self._nz]) / self.schedule_tau)

    def _output(self, t, x, u, params):
        return np.array([self._law_at(np.asarray(x, float), np.asarray(u, float))[-1]])

    def initial_state(self, p_L: float = 0.0) -> np.ndarray:
        """The controller's state at a trim: z = 0 and, with the filter, ``p_L_f = p_L`` [Pa].

        The sampled law starts its filter on the first measured p_L; give the same here
        (``X0=[x_plant, K.initial_state(p_L0)]`` in ``ct.input_output_response``).
        """
        return np.concatenate([np.zeros(self._nz), [float(p_L)] if self._i_pl is not None else []])


def scheduled_iosystem(grid_design: GridDesign, method: str, filter_tau: float = 0.0,
                       name: str | None = None) -> ScheduledIOSystem:
    """The continuous law of ``method``, gain-scheduled as :func:`~.schedule.schedule` does the sampled one.

    Parameters
    ----------
    grid_design : GridDesign
        With grid axes ``x_p`` and ``p_L`` or ``v_p`` (a load-force grid scheduled on p_L,
        as the run does it: :func:`servo_design.stages.schedulable`).
    method : str
        A method of ``grid_design``.
    filter_tau : float
        As for :func:`~.schedule.schedule`: > 0 schedules a p_L axis on ``p_L`` filtered
        with this time constant [s] (a state ``p_L_f``, ``d p_L_f/dt = (p_L - p_L_f)/tau``).
    name : str, optional
        System name; default ``"<method>_ct"``.

    Returns
    -------
    ScheduledIOSystem
        A ``control.NonlinearIOSystem``: ``dz/dt = A(s) z + B(s) w + Aw (sat(u) - u)``,
        ``u_v = sat(C(s) z + D(s) w)``, with ``w`` the inputs and the constant 1 that carries
        the trims, ``s`` the scheduling signals.

    Notes
    -----
    The matrices are the design's continuous ones (for a law designed in discrete time,
    its Tustin inverse). The design's trims enter as for the sampled law: at each grid
    point the continuous controller's output is the trimmed opening ``u0`` at its
    trim, where ``u0 = u_offset + Dd w0`` of the sampled form. The anti-windup is the
    sampled law's back-calculation per sample ``a`` turned into the rate ``a / T_s`` on the
    same (integrator) state; the design's own states come before any computation-delay
    states of the sampled law, so the continuous law has the first ``n`` of them.
    """
    mg = grid_design[method]
    ts = float(grid_design.specs.sample_time)
    nz = mg.A.shape[-1]
    w0 = mg.w0 if mg.w0 is not None else np.zeros(mg.Dd.shape[:-2] + (mg.Dd.shape[-1],))
    u0 = np.asarray(mg.u_offset, float) + np.einsum("abj,abj->ab", mg.Dd[..., 0, :], w0)
    aw_d = mg.anti_windup(ts)
    aw = np.zeros(nz) if aw_d is None else np.asarray(aw_d, float)[:nz] / ts
    # the continuous matrices in the sampled ones' places, scheduled by the one schedule()
    # (no computation delay: that is a property of the sampled law)
    info = {k: v for k, v in mg.info.items() if k != "anti_windup"}
    mg_c = dataclasses.replace(mg, Ad=mg.A, Bd=mg.B, Cd=mg.C, Dd=mg.D, Bd_one=None,
                               u_offset=u0 - np.einsum("abj,abj->ab", mg.D[..., 0, :], w0),
                               info=dict(info, computation_delay=0))
    table = schedule(dataclasses.replace(grid_design, methods={method: mg_c}), method, filter_tau=filter_tau)
    motor = bool(getattr(grid_design.grid, "motor", False))
    K = ScheduledIOSystem(table, aw, name or f"{method}_ct", motor=motor)
    K.signal_units["r"] = signal_unit(grid_design.specs.controlled, motor)    # the reference of the loop's signal
    return K
