"""Results of the grid designs: one method's designs (:class:`MethodGrid`), several
methods' (:class:`GridDesign`), and :func:`method_grid`, the one path from a controller's
matrices over the grid to its analysis and spec check.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from ..controller import DiscreteController, with_computation_delay
from . import pid as _pid
from . import smoothing as _sm
from .griddata import _GridData, _trims
from .gridanalysis import _analyze_batch, _failures
from .specs import DesignSpecs


@dataclass
class MethodGrid:
    """One method's designs at every grid point.

    Attributes
    ----------
    gains : dict of str to ndarray (n1, n2)
        SI gains.
    A, B, C, D : ndarray
        Continuous controllers, leading axes (n1, n2); inputs ``inputs``.
    Ad, Bd, Cd, Dd : ndarray
        The sampled controllers.
    u_offset : ndarray (n1, n2)
        ``u0 - Dd w0``: the command offset of the sampled controller in the deviation form
        ``z[k+1] = Ad z + Bd (w - w0)``, ``u = u0 + Cd z + Dd (w - w0)`` [-].
    w0 : ndarray (n1, n2, nw)
        The inputs at the trim (r = x_p0, measured signals) [SI].
    Bd_one : ndarray (n1, n2, nz)
        ``-Bd w0``: the state-equation offset (zero for PI with static pressure feedback; an
        observer or a derivative on the measurement has one). A local controller started
        at z0 = 0 needs it as the column of the constant input "one"
        (:meth:`MethodGrid.local_controller`).
    margins, margins_discrete : dict of ndarray (n1, n2)
        ``pm, gm, gm_up, gm_low, ms, dm, wc, wpc, wc_low, bw, dmargin, stable`` (frequencies in
        rad/s; ``pm``, ``gm`` signed, python-control's convention, see :mod:`servo_design.margins`).
        The sampled loop is ``-K_y(z) G_y(z)`` with the ZOH-sampled plant.
    crossings, crossings_discrete : list of list of list of margins.Crossing
        Every gain and phase crossover per point ``[i][j]``, continuous and sampled loop.
    failed : dict of (i, j) to list of str
    gain_jumps : dict of str to float
        Per gain (tuning knobs such as ``b`` or ``R_scale`` left out, :data:`TUNING_KNOBS`) the
        largest change between neighbouring grid points relative to that gain's largest
        |value| on the grid (:func:`smoothing.gain_jumps`) [-].
    """

    method: str
    inputs: tuple
    gains: dict
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    Cd: np.ndarray
    Dd: np.ndarray
    u_offset: np.ndarray
    margins: dict
    margins_discrete: dict
    failed: dict
    info: dict = field(default_factory=dict)
    w0: np.ndarray = None
    Bd_one: np.ndarray = None
    crossings: list = None
    crossings_discrete: list = None
    gain_jumps: dict = field(default_factory=dict)

    @property
    def meets_specs(self) -> np.ndarray:
        shape = self.u_offset.shape
        ok = np.ones(shape, bool)
        for ij in self.failed:
            ok[ij] = False
        return ok

    def anti_windup(self, sample_time) -> np.ndarray | None:
        """Back-calculation gains on the integrator state (None without one)."""
        if self.info.get("anti_windup") is not None:       # a given law's own (design.given)
            return np.asarray(self.info["anti_windup"], float)
        if self.method not in ("pi", "pid", "lqi", "state_feedback") or not self.Ad.shape[-1]:
            return None
        aw = np.zeros(self.Ad.shape[-1])
        # on the integrator: the first state of a PID, the last of the design's own states
        # (the computation-delay states follow them, :func:`with_computation_delay`)
        own = self.Ad.shape[-1] - int(self.info.get("computation_delay", 0))
        aw[0 if self.method in ("pi", "pid") else own - 1] = min(1.0, sample_time * 10.0)
        return aw

    def neighbour_gains(self, i, j) -> list[dict]:
        """The gains of the grid neighbours of point (i, j), as :func:`design_point` takes them."""
        n1, n2 = self.u_offset.shape
        return [{k: float(v[a, b]) for k, v in self.gains.items()}
                for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)) if 0 <= a < n1 and 0 <= b < n2]

    def one_columns(self):
        """(Bd, Dd) with the trim offsets appended as the column of the constant input "one"."""
        b1 = self.Bd_one if self.Bd_one is not None else np.zeros(self.Bd.shape[:-1])
        Bd = np.concatenate([self.Bd, b1[..., None]], axis=-1)
        Dd = np.concatenate([self.Dd, np.asarray(self.u_offset, float)[..., None, None]
                             * np.ones(self.Dd.shape[:-2] + (1, 1))], axis=-1)
        return Bd, Dd

    def local_controller(self, i, j, sample_time, u_limit=1.0) -> DiscreteController:
        """The sampled local controller of point (i, j), exact from z0 = 0 at its trim.

        Its offsets enter through the constant input "one" (the state-equation offset of
        an observer or derivative filter included), unlike ``u_offset`` alone.
        """
        Bd, Dd = self.one_columns()
        return DiscreteController(name=f"{self.method}-local", sample_time=sample_time,
                                  inputs=tuple(self.inputs) + ("one",), Ad=self.Ad[i, j], Bd=Bd[i, j],
                                  Cd=self.Cd[i, j], Dd=Dd[i, j], u_limit=u_limit, u_offset=0.0,
                                  Aw=self.anti_windup(sample_time), info={"method": self.method, "point": (i, j)})


@dataclass
class GridDesign:
    """Designs of several methods over a grid, with their spec check."""

    specs: DesignSpecs
    coords: tuple
    axis_names: tuple
    methods: dict
    grid: object = None

    def __getitem__(self, method) -> MethodGrid:
        if method not in self.methods:
            raise ValueError(f"method = {method!r}: expected one of {', '.join(self.methods)}")
        return self.methods[method]

    def controller_ss(self, method: str, i: int, j: int) -> "ct.StateSpace":
        """The sampled controller of ``method`` at grid point (i, j) as a python-control ``StateSpace``.

        Deviation form: inputs ``w - w0`` named as :attr:`MethodGrid.inputs` (``r``, then the
        measured signals, SI), output ``u_v - u0`` [-], sample time ``specs.sample_time``:
        ``z[k+1] = Ad z + Bd (w - w0)``, ``u_v = u0 + Cd z + Dd (w - w0)``. With ``G`` the plant
        from ``u_v`` to the measured signals (ZOH-discretized), ``-K[:, 1:] * G`` is the loop
        broken at the valve input, for ``ct.margin`` and ``ct.stability_margins``.
        """
        import control as ct
        mg = self[method]
        n1, n2 = mg.Ad.shape[:2]
        if not (-n1 <= i < n1 and -n2 <= j < n2):
            raise ValueError(f"grid index ({i}, {j}): expected within shape {(n1, n2)}")
        nz = mg.Ad.shape[-1]
        sys = ct.ss(mg.Ad[i, j], mg.Bd[i, j], mg.Cd[i, j], mg.Dd[i, j], self.specs.sample_time,
                    inputs=list(mg.inputs), outputs=["u_v"], states=[f"z{k}" for k in range(nz)],
                    name=f"{method}_{i % n1}_{j % n2}")
        from ..linearization import signal_unit
        sys.signal_units = {s: signal_unit(s) for s in list(mg.inputs) + ["u_v"]}
        return sys

    def report(self, method=None) -> list[str]:
        """Every spec failure, one line per point and spec, plus the worst case per method."""
        lines = []
        for name, mg in self.methods.items():
            if method is not None and name != method:
                continue
            for (i, j), fails in sorted(mg.failed.items()):
                where = f"{self.axis_names[0]}={self.coords[0][i]:.4g}, {self.axis_names[1]}={self.coords[1][j]:.4g}"
                lines += [f"{name} at {where}: {f}" for f in fails]
            w = self.worst_case(name)
            lines.append(f"{name}: {int(np.sum(~mg.meets_specs))} of {mg.meets_specs.size} points fail; worst "
                         f"PM {w['pm']:.1f} deg, GM {w['gm']:.2f} dB, Ms {w['ms']:.2f}")
        return lines

    def worst_case(self, method) -> dict:
        """Worst margins over the grid (continuous loop; smallest |PM|, |GM_dB|, signed) and where."""
        m = self[method].margins
        pm, gm = m["pm"], m["gm"]
        i_pm, i_gm, i_ms = (np.unravel_index(np.nanargmin(v), v.shape) for v in (np.abs(pm), np.abs(gm), -m["ms"]))
        return {"pm": float(m["pm"][i_pm]), "pm_at": i_pm, "gm": float(gm[i_gm]), "gm_at": i_gm,
                "ms": float(m["ms"][i_ms]), "ms_at": i_ms}

    # --- export -----------------------------------------------------------------
    def gains_table(self, method) -> list[dict]:
        mg = self[method]
        rows = []
        for i, a in enumerate(self.coords[0]):
            for j, b in enumerate(self.coords[1]):
                r = {self.axis_names[0]: float(a), self.axis_names[1]: float(b)}
                r.update({k: float(v[i, j]) for k, v in mg.gains.items()})
                r.update({f"{k}": float(v[i, j]) for k, v in mg.margins.items()})
                r["meets_specs"] = bool(mg.meets_specs[i, j])
                rows.append(r)
        return rows

    def to_csv(self, path, method) -> None:
        """Gains and margins of every point, one row each (CSV)."""
        import csv
        rows = self.gains_table(method)
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)

    def to_json(self, path, method=None) -> None:
        """Gains, margins, failures and the grid (JSON)."""
        out = {"axes": {n: np.asarray(c).tolist() for n, c in zip(self.axis_names, self.coords)},
               "specs": {k: v for k, v in vars(self.specs).items()}, "methods": {}}
        for name, mg in self.methods.items():
            if method is not None and name != method:
                continue
            out["methods"][name] = {
                "inputs": list(mg.inputs), "gains": {k: v.tolist() for k, v in mg.gains.items()},
                "margins": {k: np.where(np.isfinite(v), v, np.nan).tolist() if v.dtype != bool else v.tolist()
                            for k, v in mg.margins.items()},
                "failed": {f"{i},{j}": v for (i, j), v in mg.failed.items()},
                "sample_time": self.specs.sample_time}
        with open(path, "w") as f:
            json.dump(out, f, indent=1, default=lambda o: None if o is None else str(o))

    def to_mat(self, path) -> None:
        """All methods' continuous and sampled controller arrays and the grid (MATLAB .mat)."""
        from scipy.io import savemat
        d = {"axis_names": np.array(self.axis_names, dtype=object), "sample_time": self.specs.sample_time}
        for n, c in zip(("grid_1", "grid_2"), self.coords):
            d[n] = np.asarray(c)
        for name, mg in self.methods.items():
            for k in ("A", "B", "C", "D", "Ad", "Bd", "Cd", "Dd", "u_offset"):
                d[f"{name}_{k}"] = getattr(mg, k)
            d[f"{name}_inputs"] = np.array(mg.inputs, dtype=object)
            for k, v in mg.gains.items():
                d[f"{name}_gain_{k}"] = v
        savemat(path, d)


def method_grid(g: _GridData, specs, method, meas, gains, mats, u0, info, disc, discrete=None) -> MethodGrid:
    """A :class:`MethodGrid` from continuous controllers ``mats`` (A, B, C, D over the grid, inputs
    ``["r", *meas]``): sampled (``disc``, or the given ``discrete`` matrices of a design made in
    discrete time), analysed continuous and sampled, and checked against the specs.

    The one path from a controller's matrices to its verdict, shared by the tuned designs and
    the user-given ones (:mod:`servo_design.design.given`).
    """
    A, B, C, D = mats
    ctl = meas.index(specs.controlled)
    if discrete is not None:
        Ad, Bd, Cd, Dd = discrete           # designed in discrete time (A..D: its Tustin inverse)
    else:
        Ad, Bd, Cd, Dd = _pid.discretize(A, B, C, D, specs.sample_time, disc)
    # the sampled law as it runs: the computation delay as states after the controller's own
    # (a given law that already holds some of it, as an export does, gets only what is missing)
    inside = int(info.get("delay_inside", 0))
    Ad, Bd, Cd, Dd = with_computation_delay(Ad, Bd, Cd, Dd, max(0, int(specs.computation_delay) - inside))
    m, cr = _analyze_batch(g, A, B, C, D, meas, ctl, crossings=True)
    md, cr_d = _analyze_batch(g, Ad, Bd, Cd, Dd, meas, ctl, dt=specs.sample_time, crossings=True)
    failed = _failures(m, specs)
    for ij, f in _failures(md, specs, label=f"sampled at {specs.sample_time:g} s").items():
        failed.setdefault(ij, []).extend(f)
    # deviation form: inputs w enter as w - w0 (w0: the trim), so z0 = 0 is the trim at every point
    # (the reference's trim is that of the controlled signal)
    w0 = np.concatenate([_trims(g, (specs.controlled,)), _trims(g, meas)], axis=-1)
    u_off = u0 - np.einsum("abj,abj->ab", Dd[..., 0, :], w0)
    b_one = -np.einsum("abkj,abj->abk", Bd, w0)
    return MethodGrid(method=method, inputs=("r",) + tuple(meas), gains=gains, A=A, B=B, C=C, D=D,
                      Ad=Ad, Bd=Bd, Cd=Cd, Dd=Dd, u_offset=u_off, margins=m, margins_discrete=md,
                      failed=failed, info=dict(info, computation_delay=max(int(specs.computation_delay), inside)), w0=w0, Bd_one=b_one, crossings=cr, crossings_discrete=cr_d,
                      gain_jumps=_sm.gain_jumps({k: v for k, v in gains.items() if k not in TUNING_KNOBS}))


#: Entries of ``MethodGrid.gains`` that are tuning knobs, not gains: no jump is reported for them.
TUNING_KNOBS = ("b", "c", "integral_cap", "w_hp", "Q_integral_scale", "R_scale", "bandwidth_scale",
                "hydraulic_damping")
