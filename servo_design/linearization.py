"""Exact analytic linearization of the plant at operating points and over grids.

The Jacobians come from :meth:`HydraulicServoPlant.jacobians` (analytic, no
finite differences), evaluated for all grid points in one broadcast call.
Every numerical algorithm that runs on these models (eigenvalues, solves,
frequency responses here; Riccati, margins downstream) works on *scaled*
states: ``x = T_x x_s``, ``u = T_u u_s``, ``y = T_y y_s`` with positions by the
stroke, pressures by p_s, velocity by ``v_ref`` and spool rate by omega_v
(:class:`Scaling`). The scaling is carried in the model objects; what the user
sees (:meth:`LinearModel.ss`, metrics) is in SI again.

Friction: linearizing the smoothed Coulomb term ``tanh(v / v_e) F_c`` at
``v = 0`` gives a slope ``(F_c0 + F_s0) / v_e`` (5e5 N s/m with the defaults)
that swamps the real damping. ``friction="viscous"`` (default) keeps only
the viscous slope sigma; ``"smoothed"`` keeps the full slope of the smoothed
curve; ``"moving"`` requires a moving operating point and uses the true slope
there. See docs/model_operating.md. The spool hysteresis ``f_hs tanh(v_v / w)``
has the same artefact (slope ``f_hs / w`` at rest): ``hysteresis="ignore"``
(default) drops it, ``"smoothed"`` keeps it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from . import plant as pm
from .operating import OperatingPointResult, reference_values, trim
from .physics import valve as vl
from .physics.friction import friction_stribeck_d
from .physics.smooth import clip_unit, reg_root, reg_root_d, smooth_sign_d

__all__ = ["Scaling", "LinearModel", "LinearGrid", "linearize", "linearize_grid", "linearize_thesis",
           "reduced_models", "ReducedModels", "FRICTION_MODES", "output_matrix"]

STATES = pm.STATES
INPUTS = pm.INPUTS
#: Selectable outputs: the plant's outputs plus the spool states.
OUTPUT_NAMES = pm.OUTPUTS + ("x_v", "v_v")
FRICTION_MODES = ("viscous", "smoothed", "moving")
HYSTERESIS_MODES = ("ignore", "smoothed")


#: Unit of each named signal of the linear models and simulations (SI; ``-`` dimensionless).
SIGNAL_UNITS = {"x_p": "m", "v_p": "m/s", "p_A": "Pa", "p_B": "Pa", "p_L": "Pa", "p_S": "Pa", "F_L": "N",
                "x_v": "-", "v_v": "1/s", "u_v": "-", "F_ext": "N", "r": "m"}


#: A hydraulic motor's own names of the generic signals: its "position" x_p is the shaft angle,
#: its "force" a torque. The API names a motor's signals so on request (``ss(names="motor")``);
#: the generic names stay valid everywhere.
MOTOR_NAMES = {"x_p": "theta", "v_p": "omega", "F_ext": "T_ext", "F_L": "T_L"}
#: SI units of the signals that differ on a motor (under either name).
MOTOR_UNITS = {"x_p": "rad", "v_p": "rad/s", "F_ext": "N*m", "F_L": "N*m", "r": "rad"}


def signal_unit(name: str, motor: bool = False) -> str:
    """SI unit of a signal or state name (:data:`SIGNAL_UNITS`; line and supply nodes by their prefix).

    ``motor``: of a hydraulic motor's signal (:data:`MOTOR_UNITS`; its names of
    :data:`MOTOR_NAMES` accepted too).
    """
    if motor:
        name = {v: k for k, v in MOTOR_NAMES.items()}.get(name, name)
        if name in MOTOR_UNITS:
            return MOTOR_UNITS[name]
    if name in SIGNAL_UNITS:
        return SIGNAL_UNITS[name]
    if name.startswith("p"):
        return "Pa"
    if name.startswith("q"):
        return "m^3/s"
    return "?"


# --------------------------------------------------------------------------- scaling
@dataclass(frozen=True)
class Scaling:
    """Diagonal scales: physical = scale * scaled.

    Attributes
    ----------
    x : ndarray (6,)
        (stroke [m], v_ref [m/s], p_s [Pa], p_s [Pa], 1, omega_v [1/s]).
    u : ndarray (2,)
        (1, F_ref = A_A p_s [N]).
    y : ndarray (n_y,)
        Scale of each selected output (that of its state; p_s for p_L).
    """

    x: np.ndarray
    u: np.ndarray
    y: np.ndarray

    @classmethod
    def from_plant(cls, plant, outputs: Sequence[str] = ("x_p",)) -> "Scaling":
        """Default scales of ``plant`` (see :func:`servo_design.operating.reference_values`)."""
        r = reference_values(plant)
        x = np.asarray(plant.state_scales, float)
        u = np.array([1.0, r["F_ref"]])
        ys = dict(zip(plant.state_names, x))
        ys.update(p_L=r["p_s"], F_L=r["F_ref"], p_S=r["p_s"])
        return cls(x=x, u=u, y=np.array([ys[o] for o in outputs]))

    def scale(self, A, B, C, D):
        """Scaled ``(T_x^-1 A T_x, T_x^-1 B T_u, T_y^-1 C T_x, T_y^-1 D T_u)``; broadcasts over leading axes."""
        tx, tu, ty = self.x, self.u, self.y
        return (A * tx[None, :] / tx[:, None], B * tu[None, :] / tx[:, None],
                C * tx[None, :] / ty[:, None], D * tu[None, :] / ty[:, None])

    def unscale(self, As, Bs, Cs, Ds):
        """Inverse of :meth:`scale`."""
        tx, tu, ty = self.x, self.u, self.y
        return (As * tx[:, None] / tx[None, :], Bs * tx[:, None] / tu[None, :],
                Cs * ty[:, None] / tx[None, :], Ds * ty[:, None] / tu[None, :])


def output_matrix(plant, outputs: Sequence[str]) -> np.ndarray:
    """C (n_y, n) selecting ``outputs`` (x_p, v_p, p_A, p_B, p_L, F_L, p_S, x_v, v_v or any state)."""
    C = np.zeros((len(outputs), plant.n_states))
    for k, o in enumerate(outputs):
        if o not in OUTPUT_NAMES and o not in plant.state_names:
            raise ValueError(f"outputs: {o!r} is not an output: expected one of {', '.join(OUTPUT_NAMES)}")
        C[k] = plant.output_row(o)
    return C


# --------------------------------------------------------------------------- core (vectorized)
def _check_friction(plant, op: OperatingPointResult, friction: str) -> None:
    if friction not in FRICTION_MODES:
        raise ValueError(f"friction = {friction!r}: expected one of {', '.join(FRICTION_MODES)}")
    if friction == "moving":
        v_e = plant.theta[pm.V_E]
        slow = np.abs(op.v_p) < 3.0 * v_e
        if np.any(slow):
            v = float(np.asarray(op.v_p)[slow].ravel()[0])
            raise ValueError(f"friction = 'moving' needs a moving operating point: |v_p| = {abs(v):g} m/s, "
                             f"expected >= 3 v_e = {3 * v_e:g} m/s (trim with v_p != 0, or use 'viscous')")


def _jacobians(plant, op: OperatingPointResult, friction: str, hysteresis: str = "ignore"):
    """(A, B) over the operating points, with the chosen friction and hysteresis slopes."""
    _check_friction(plant, op, friction)
    if hysteresis not in HYSTERESIS_MODES:
        raise ValueError(f"hysteresis = {hysteresis!r}: expected one of {', '.join(HYSTERESIS_MODES)}")
    A, B = plant.jacobians(op.x, op.u)
    if hysteresis == "ignore":
        th = plant.theta
        w = th[pm.W_V]
        # the smoothed sign's slope at v_v = 0 is a numerical artefact, like the friction's
        A[..., 5, 5] += w * w * th[pm.F_HS] * smooth_sign_d(op.x[..., 5], th[pm.W_HS])
    if friction == "viscous":
        th = plant.theta
        m = pm.plant_forces(op.x[..., 0], op.x[..., 1], op.x[..., 2], op.x[..., 3], th)[3]
        slope = friction_stribeck_d(op.x[..., 1], th[pm.SIGMA], th[pm.F_C], th[pm.F_S], th[pm.C_S], th[pm.V_E])
        # replace the smoothed-curve slope by the viscous coefficient alone
        A[..., 1, 1] += (slope - th[pm.SIGMA]) / m
    return A, B


def valve_coefficients(plant, op: OperatingPointResult) -> dict[str, np.ndarray]:
    """Valve sensitivity coefficients at the operating points (thesis 4.4.4-4.4.10, corrected).

    Per edge (order P-A, A-T, P-B, B-T), flow positive in the edge's
    direction: ``K_Qx_edges`` [m^3/s per unit x_v] and ``K_Qp_edges``
    [m^3/(s Pa)] (derivative with respect to the chamber pressure the edge
    touches), and ``K_px_edges = -K_Qx / K_Qp`` of each edge. Per chamber, flow into the chamber positive: ``K_Qx_A``,
    ``K_Qp_A``, ``K_px_A = -K_Qx_A / K_Qp_A`` [Pa per unit x_v] (the blocked-port
    pressure gain: the change of p_A per unit x_v at zero chamber flow;
    positive for A, negative for B), and the same for B. Eq. 4.4.10 prints
    ``K_px = K_Qx / K_Qp``; the minus sign follows from dQ = 0.
    """
    th = plant.theta
    x_v = clip_unit(op.x_v)
    p_a, p_b, p_s, p_t = op.p_A, op.p_B, th[pm.P_S], th[pm.P_T]
    k = pm._k_edges(th)
    o = vl.edge_openings(x_v, th[pm.LAP], th[pm.EPS])
    d = vl.edge_openings_d(x_v, th[pm.LAP], th[pm.EPS])
    dl = th[pm.DELTA]
    drops = (p_s - p_a, p_a - p_t, p_s - p_b, p_b - p_t)
    dsign = (-1.0, 1.0, -1.0, 1.0)          # d(drop)/d(chamber pressure)
    kqx = np.stack([k[i] * d[i] * reg_root(drops[i], dl) for i in range(4)], axis=-1)
    kqp = np.stack([dsign[i] * k[i] * o[i] * reg_root_d(drops[i], dl) for i in range(4)], axis=-1)
    out = {"K_Qx_edges": kqx, "K_Qp_edges": kqp,
           "K_Qx_A": kqx[..., 0] - kqx[..., 1], "K_Qp_A": kqp[..., 0] - kqp[..., 1],
           "K_Qx_B": kqx[..., 2] - kqx[..., 3], "K_Qp_B": kqp[..., 2] - kqp[..., 3]}
    with np.errstate(divide="ignore", invalid="ignore"):
        out["K_px_A"] = -out["K_Qx_A"] / out["K_Qp_A"]
        out["K_px_B"] = -out["K_Qx_B"] / out["K_Qp_B"]
        out["K_px_edges"] = -kqx / kqp       # edge alone at zero flow change (inf for a closed edge)
    return out


def _hydraulic_pair(As: np.ndarray):
    """omega_h, zeta_h of the two fastest poles of the scaled mechanical-hydraulic block A[:4, :4].

    With extension states (distributed lines, supply pressure) the chamber block alone misses the
    line volumes: the pair is then the complex pole pair of the whole model in which the piston
    velocity takes the largest share of the (scaled) eigenvector.
    """
    if As.shape[-1] > 6:
        return _hydraulic_pair_extended(As)
    lam = np.linalg.eigvals(As[..., :4, :4])
    order = np.argsort(-np.abs(lam), axis=-1)
    lam = np.take_along_axis(lam, order, axis=-1)
    l1, l2 = lam[..., 0], lam[..., 1]
    w = np.sqrt(np.abs(np.real(l1 * l2)))
    return w, -np.real(l1 + l2) / (2.0 * w)


def hydraulic_mode(lam: np.ndarray, V: np.ndarray):
    """The hydraulic mode among eigenvalues ``lam`` (..., n) with eigenvectors ``V`` (..., n, n).

    Returns (index (...), found (...)): the complex pole (positive imaginary part) in whose
    eigenvector the piston velocity, state 1, takes the largest share; ``found`` is False where
    there is no complex pole.
    """
    share = np.abs(V[..., 1, :]) / np.maximum(np.linalg.norm(V, axis=-2), 1e-300)
    cplx = lam.imag > 1e-9 * np.abs(lam)
    return np.argmax(np.where(cplx, share, -1.0), axis=-1), np.any(cplx, axis=-1)


def _hydraulic_pair_extended(As: np.ndarray):
    lam, V = np.linalg.eig(As)
    i, found = hydraulic_mode(lam, V)
    li = np.take_along_axis(lam, i[..., None], axis=-1)[..., 0]
    w = np.where(found, np.abs(li), np.nan)
    return w, np.where(found, -li.real / np.where(found, w, 1.0), np.nan)


def _static_gains(As, Bs, scaling: Scaling):
    """Velocity per unit u_v [m/s] and per N of F_ext [m/(s N)] at steady state.

    The piston position is an integrator (its column of A is zero at a trim
    inside the stroke), so the steady response of states 1..5 is
    ``-A_r^-1 B_r`` with ``A_r = A[1:, 1:]``; computed on scaled matrices.
    """
    Ar, Br = As[..., 1:, 1:], Bs[..., 1:, :]
    try:
        g = -np.linalg.solve(Ar, Br)
    except np.linalg.LinAlgError:
        g = -np.linalg.pinv(Ar) @ Br
    vel = g[..., 0, :] * scaling.x[1] / scaling.u
    return vel[..., 0], vel[..., 1]


def _metrics(plant, op, A, B, scaling: Scaling) -> dict[str, np.ndarray]:
    tx, tu = scaling.x, scaling.u
    As, Bs = A * tx[None, :] / tx[:, None], B * tu[None, :] / tx[:, None]
    m = valve_coefficients(plant, op)
    m["poles"] = np.linalg.eigvals(As)
    m["omega_h"], m["zeta_h"] = _hydraulic_pair(As)
    m["omega_h_stiffness"] = np.asarray(plant.natural_frequency(op.x))
    m["velocity_gain"], m["force_velocity_gain"] = _static_gains(As, Bs, scaling)
    m["omega_v"] = np.sqrt(-A[..., 5, 4])
    m["damping_v"] = -A[..., 5, 5] / (2.0 * m["omega_v"])
    return m


def _model_response(A, B, C, D, scaling: Scaling, omega, i_in: int, i_out: int) -> np.ndarray:
    """Complex frequency response y[i_out]/u[i_in] at ``omega`` (last axis), on scaled matrices."""
    As, Bs, Cs, Ds = scaling.scale(A, B, C, D)
    omega = np.asarray(omega, float)
    n = As.shape[-1]
    s = 1j * omega
    M = s[..., None, None] * np.eye(n) - As[..., None, :, :]
    rhs = np.broadcast_to(Bs[..., None, :, i_in:i_in + 1], M.shape[:-1] + (1,))
    xs = np.linalg.solve(M, rhs)[..., 0]
    g = np.einsum("...k,...wk->...w", Cs[..., i_out, :], xs) + Ds[..., i_out, i_in][..., None]
    return g * scaling.y[i_out] / scaling.u[i_in]


class _Signals:
    """Signal names and units of a linear model (``inputs``, ``outputs``, ``states``, ``motor``)."""

    @property
    def signal_names(self) -> dict[str, str]:
        """Generic signal name -> the plant's own (a motor's ``theta``, ``omega``, ``T_ext``, ``T_L``)."""
        names = (*self.inputs, *self.outputs, *self.states)
        return {s: MOTOR_NAMES.get(s, s) if self.motor else s for s in names}

    @property
    def signal_units(self) -> dict[str, str]:
        """Generic signal name -> SI unit (a motor's angle in rad, its torques in N*m)."""
        return {s: signal_unit(s, self.motor) for s in (*self.inputs, *self.outputs, *self.states)}

    def _labels(self, names: str) -> dict[str, str]:
        if names not in ("generic", "motor"):
            raise ValueError(f"names = {names!r}: expected 'generic' or 'motor'")
        return self.signal_names if names == "motor" else {s: s for s in self.signal_names}


# --------------------------------------------------------------------------- one point
@dataclass
class LinearModel(_Signals):
    """Linearization of the plant at one operating point (SI matrices, scaling carried along).

    Attributes
    ----------
    A, B, C, D : ndarray
        (6, 6), (6, 2), (n_y, 6), (n_y, 2), SI units.
    scaling : Scaling
    states, inputs, outputs : tuple of str
    op : OperatingPointResult
    metrics : dict
        Valve coefficients (:func:`valve_coefficients`), ``omega_h`` [rad/s]
        and ``zeta_h`` [-] of the hydraulic pole pair, ``omega_h_stiffness``
        (frozen-volume formula), ``poles`` (6,) [1/s], ``velocity_gain``
        [m/s per unit u_v] and ``force_velocity_gain`` [m/(s N)] (true steady state, including
        the slow pressure-level mode), ``omega_v``, ``damping_v``.
    friction : str
    kind : str
        "full" or "thesis".
    motor : bool
        Of a hydraulic motor: x_p is the shaft angle [rad], v_p its speed [rad/s], F_ext
        and F_L torques [N*m] (:attr:`signal_units`; their own names :attr:`signal_names`).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    scaling: Scaling
    states: tuple
    inputs: tuple
    outputs: tuple
    op: OperatingPointResult
    metrics: dict = field(default_factory=dict)
    friction: str = "viscous"
    kind: str = "full"
    hysteresis: str = "ignore"
    motor: bool = False

    def ss(self, name: str = "lin", scaled: bool = False,
           names: str = "generic") -> "control.StateSpace":  # noqa: F821
        """python-control ``StateSpace`` with named signals; inputs and outputs always in SI.

        Parameters
        ----------
        name : str
        scaled : bool
            Scale the states only (``x = T_x z``, ``T_x`` = :attr:`Scaling.x`: stroke,
            reference velocity, supply pressure, ...; states named ``<state>_s``). The
            transfer functions are the same; the matrices are well conditioned (the SI
            ones hold entries near 1e10), so ``ct.margin``, ``ct.lqr`` and ``ct.minreal`` on
            a loop built from it work without further scaling. A controller with SI inputs
            (``x_p`` [m], ``p_A`` [Pa], ...) closes the loop on it directly.
        names : {"generic", "motor"}
            Signal labels: the generic ones (``x_p``, ``v_p``, ``F_ext``, ...), or the plant's
            own (:attr:`signal_names`: a motor's ``theta``, ``omega``, ``T_ext``; a cylinder's
            are the generic ones).

        Returns
        -------
        control.StateSpace
            With ``signal_units``: the unit of every input and output (and state) signal,
            under its label.
        """
        import control as ct
        lab = self._labels(names)
        A, B, C = self.A, self.B, self.C
        states = [lab[s] for s in self.states]
        if scaled:
            tx = self.scaling.x
            A, B, C = A * tx[None, :] / tx[:, None], B / tx[:, None], C * tx[None, :]
            states = [s + "_s" for s in states]
        units = self.signal_units
        sys = ct.ss(A, B, C, self.D, states=states, inputs=[lab[s] for s in self.inputs],
                    outputs=[lab[s] for s in self.outputs], name=name)
        sys.signal_units = {**{lab[s]: units[s] for s in (*self.inputs, *self.outputs)},
                            **{s: ("-" if scaled else units[s0]) for s, s0 in zip(states, self.states)}}
        return sys

    def response(self, omega, input: str = "u_v", output: str = "x_p") -> np.ndarray:
        """Complex frequency response ``output / input`` at ``omega`` [rad/s] (SI), computed scaled."""
        return _model_response(self.A, self.B, self.C, self.D, self.scaling, omega,
                               _index(self.inputs, input, "input"), _index(self.outputs, output, "output"))


def _index(names, name, what):
    if name not in names:
        raise ValueError(f"{what} = {name!r}: expected one of {', '.join(names)}")
    return list(names).index(name)


def _single(op: OperatingPointResult) -> OperatingPointResult:
    if not isinstance(op, OperatingPointResult):
        raise ValueError(f"op = {type(op).__name__}: expected an OperatingPointResult from operating.trim")
    if op.shape != ():
        raise ValueError(f"op has grid shape {op.shape}: expected one point (index it, or use linearize_grid)")
    return op


def linearize(plant, op: OperatingPointResult, *, outputs: Sequence[str] = ("x_p",),
              friction: str = "viscous", hysteresis: str = "ignore") -> LinearModel:
    """Exact linearization at one operating point.

    Parameters
    ----------
    plant : HydraulicServoPlant
    op : OperatingPointResult
        One point (shape ``()``), from :func:`servo_design.operating.trim`.
    outputs : sequence of str
        From x_p, v_p, p_A, p_B, p_L, x_v, v_v.
    friction : {"viscous", "smoothed", "moving"}
        Friction slope in A[1, 1], see module docstring.
    hysteresis : {"ignore", "smoothed"}
        Spool hysteresis slope in A[5, 5] (only matters if ``Valve.hysteresis > 0``).

    Returns
    -------
    LinearModel
    """
    op = _single(op)
    outputs = tuple(outputs)
    A, B = _jacobians(plant, op, friction, hysteresis)
    C = output_matrix(plant, outputs)
    D = np.zeros((len(outputs), 2))
    sc = Scaling.from_plant(plant, outputs)
    return LinearModel(A, B, C, D, sc, plant.state_names, INPUTS, outputs, op, _metrics(plant, op, A, B, sc),
                       friction, hysteresis=hysteresis, motor=plant.is_motor)


def thesis_zetas(plant, op: OperatingPointResult) -> np.ndarray:
    """zeta_1 ... zeta_14 of thesis eq. 4.4.12 at ``op`` (index 0 is zeta_1), corrected.

    Corrections: ``m`` is the moving mass including oil at the operating
    point; ``zeta_14 = omega_v^2 K_v`` (normalised command, u_max = 1/K_v);
    the flow-pressure coefficients are signed as flow into the chamber per
    chamber pressure (so zeta_7, zeta_9 <= 0).
    """
    th = plant.theta
    x = op.x
    m = pm.plant_forces(x[..., 0], x[..., 1], x[..., 2], x[..., 3], th)[3]
    e_a, e_b = plant.bulk_moduli(x)
    f = plant.flows(x)
    vc = valve_coefficients(plant, op)
    w = th[pm.W_V]
    return np.stack(np.broadcast_arrays(
        th[pm.SIGMA] / m, th[pm.A_A] / m, th[pm.A_A] + 0 * m, th[pm.K_LI] + 0 * m, e_a / f["V_A"], e_b / f["V_B"],
        vc["K_Qp_A"], vc["K_Qx_A"], vc["K_Qp_B"], vc["K_Qx_B"], w * w + 0 * m, 2 * th[pm.D_V] * w + 0 * m,
        1.0 / m, w * w * th[pm.K_V] + 0 * m), axis=-1)


def linearize_thesis(plant, op: OperatingPointResult, *, outputs: Sequence[str] = ("x_p",)) -> LinearModel:
    """Reduced linear model of thesis eq. 4.4.11 with zeta_1..14 of 4.4.12, corrected.

    Corrections to the printed 4.4.11: row 4, column 4 is
    ``zeta_6 (zeta_9 - zeta_4)`` (the print has ``-zeta_6 (zeta_9 + zeta_4)``,
    which with consistent signs doubles the leakage and flips the valve
    term); external leakage ``K_Le`` is added to the pressure diagonal.
    Neglected (docs/model_operating.md): volume change with x_p (d/dx_p
    terms), pressure dependence of E', the smoothed Coulomb/Stribeck
    friction slope (only sigma), the change of oil mass with x_p, the
    hysteresis slope of the spool and end-stop contact. At a trimmed point the
    d/dx_p and dE'/dp terms multiply the net chamber flow, which is zero, so
    they vanish there (tests/test_linearize.py checks this).
    """
    op = _single(op)
    outputs = tuple(outputs)
    z = thesis_zetas(plant, op)
    z1, z2, z3, z4, z5, z6, z7, z8, z9, z10, z11, z12, z13, z14 = z
    a, th = plant.area_ratio, plant.theta
    A = np.array([
        [0, 1, 0, 0, 0, 0],
        [0, -z1, z2, -a * z2, 0, 0],
        [0, -z3 * z5, z5 * (z7 - z4 - th[pm.K_LEA]), z4 * z5, z8 * z5, 0],
        [0, a * z3 * z6, z4 * z6, z6 * (z9 - z4 - th[pm.K_LEB]), z10 * z6, 0],
        [0, 0, 0, 0, 0, 1],
        [0, 0, 0, 0, -z11, -z12]], float)
    B = np.array([[0, 0], [0, -z13], [0, 0], [0, 0], [0, 0], [z14, 0]], float)
    C = output_matrix(plant, outputs)
    D = np.zeros((len(outputs), 2))
    sc = Scaling.from_plant(plant, outputs)
    met = _metrics(plant, op, A, B, sc)
    met["zeta"] = z
    return LinearModel(A, B, C, D, sc, STATES, INPUTS, outputs, op, met, "viscous", "thesis")


# --------------------------------------------------------------------------- grids
AXES = {"load_pressures": "p_L", "load_forces": "F_ext", "velocities": "v_p"}


@dataclass
class LinearGrid(_Signals):
    """Linearizations over a grid positions x (load pressure | load force | velocity).

    Attributes
    ----------
    A, B, C, D : ndarray
        Shapes (n_x, n_p, 6, 6), (n_x, n_p, 6, 2), (n_x, n_p, n_y, 6), (n_x, n_p, n_y, 2), SI.
    coords : tuple of ndarray
        (positions [m], second coordinate [Pa | N | m/s]).
    axis_names : tuple of str
        ("x_p", "p_L" | "F_ext" | "v_p").
    ops : OperatingPointResult
        Operating points, grid shape (n_x, n_p).
    metrics : dict of ndarray
        Per point, as :attr:`LinearModel.metrics` (leading axes (n_x, n_p)).
    scaling : Scaling
    outputs : tuple of str
    friction : str
    motor : bool
        Of a hydraulic motor (units and names as :attr:`LinearModel.motor`).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    coords: tuple
    axis_names: tuple
    ops: OperatingPointResult
    metrics: dict
    scaling: Scaling
    outputs: tuple
    friction: str = "viscous"
    states: tuple = STATES
    inputs: tuple = INPUTS
    hysteresis: str = "ignore"
    rows: dict = field(default_factory=dict)
    y0: np.ndarray | None = None
    row_trims: dict = field(default_factory=dict)
    motor: bool = False
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def shape(self) -> tuple[int, int]:
        return self.A.shape[:2]

    @property
    def positions(self) -> np.ndarray:
        return self.coords[0]

    def _axis(self, name):
        return self.coords[1] if self.axis_names[1] == name else None

    @property
    def load_pressures(self):
        """Second coordinate if it is p_L [Pa], else None."""
        return self._axis("p_L")

    @property
    def load_forces(self):
        """Second coordinate if it is F_ext [N], else None."""
        return self._axis("F_ext")

    @property
    def velocities(self):
        """Second coordinate if it is v_p [m/s], else None."""
        return self._axis("v_p")

    def _check(self, i, j):
        n_x, n_p = self.shape
        if not (-n_x <= i < n_x and -n_p <= j < n_p):
            raise ValueError(f"grid index ({i}, {j}): expected within shape {self.shape}")

    def ss(self, i: int, j: int, scaled: bool = False, names: str = "generic") -> "control.StateSpace":  # noqa: F821
        """``StateSpace`` of grid point (i, j) (see :meth:`LinearModel.ss`), built on first request.

        ``scaled=True`` scales the states only; inputs and outputs stay in SI under their names
        (``names="motor"``: a motor's own, :attr:`signal_names`).
        """
        self._check(i, j)
        self._labels(names)
        key = ("scaled" if scaled else "si", i % self.shape[0], j % self.shape[1], names)
        if key not in self._cache:
            self._cache[key] = self.model(i, j).ss(name=f"lin_{key[1]}_{key[2]}", scaled=scaled, names=names)
        return self._cache[key]

    def model(self, i: int, j: int) -> LinearModel:
        """:class:`LinearModel` of grid point (i, j)."""
        self._check(i, j)
        met = {k: v[i, j] for k, v in self.metrics.items()}
        return LinearModel(self.A[i, j], self.B[i, j], self.C[i, j], self.D[i, j], self.scaling, self.states,
                           self.inputs, self.outputs, self.ops[i, j], met, self.friction, hysteresis=self.hysteresis,
                           motor=self.motor)

    def nearest_index(self, x_p: float, q: float) -> tuple[int, int]:
        """Grid indices nearest to position ``x_p`` and second coordinate ``q``."""
        return (int(np.argmin(np.abs(self.coords[0] - x_p))), int(np.argmin(np.abs(self.coords[1] - q))))

    def nearest(self, x_p: float, q: float) -> "control.StateSpace":  # noqa: F821
        """``StateSpace`` of the grid point nearest to (x_p, second coordinate)."""
        return self.ss(*self.nearest_index(x_p, q))

    def response(self, omega, input: str = "u_v", output: str = "x_p") -> np.ndarray:
        """Frequency responses of all points, shape (n_x, n_p, n_omega)."""
        return _model_response(self.A, self.B, self.C, self.D, self.scaling, omega,
                               _index(self.inputs, input, "input"), _index(self.outputs, output, "output"))

    # --- files ---------------------------------------------------------------
    def save_npz(self, path) -> None:
        """Save everything needed by :meth:`load_npz` (no pickles)."""
        data = {"A": self.A, "B": self.B, "C": self.C, "D": self.D, "coord_0": self.coords[0],
                "coord_1": self.coords[1], "axis_names": np.array(self.axis_names),
                "outputs": np.array(self.outputs), "states": np.array(self.states), "inputs": np.array(self.inputs),
                "friction": np.array(self.friction), "hysteresis": np.array(self.hysteresis),
                "scale_x": self.scaling.x, "scale_u": self.scaling.u,
                "scale_y": self.scaling.y, "motor": np.array(self.motor)}
        data.update(self.ops.to_arrays("op_"))
        data.update({"m_" + k: np.asarray(v) for k, v in self.metrics.items()})
        np.savez_compressed(path, **data)

    @classmethod
    def load_npz(cls, path) -> "LinearGrid":
        """Read a grid written by :meth:`save_npz`."""
        with np.load(path, allow_pickle=False) as d:
            return cls(A=d["A"], B=d["B"], C=d["C"], D=d["D"], coords=(d["coord_0"], d["coord_1"]),
                       axis_names=tuple(str(s) for s in d["axis_names"]),
                       ops=OperatingPointResult.from_arrays(d, "op_"),
                       metrics={k[2:]: d[k] for k in d.files if k.startswith("m_")},
                       scaling=Scaling(d["scale_x"], d["scale_u"], d["scale_y"]),
                       outputs=tuple(str(s) for s in d["outputs"]), friction=str(d["friction"]),
                       states=tuple(str(s) for s in d["states"]), inputs=tuple(str(s) for s in d["inputs"]),
                       hysteresis=str(d["hysteresis"]) if "hysteresis" in d.files else "ignore",
                       motor=bool(d["motor"]) if "motor" in d.files else False)

    def save_mat(self, path, extra: dict | None = None) -> None:
        """MATLAB/Octave export: A, B, C, D (n_x, n_p, ., .), grid vectors, signal names, key metrics.

        ``extra`` arrays (e.g. the controllers of controllers.npz) are written beside them.
        """
        from scipy.io import savemat
        cell = lambda names: np.array(list(names), dtype=object)  # noqa: E731
        data = {"A": self.A, "B": self.B, "C": self.C, "D": self.D,
                "x_p": self.coords[0], self.axis_names[1]: self.coords[1],
                "axis_names": cell(self.axis_names), "state_names": cell(self.states),
                "input_names": cell(self.inputs), "output_names": cell(self.outputs),
                "state_scale": self.scaling.x, "input_scale": self.scaling.u, "output_scale": self.scaling.y,
                "x0": self.ops.x, "u0": self.ops.u, "friction": self.friction}
        for k in ("omega_h", "zeta_h", "poles", "velocity_gain", "K_Qx_A", "K_Qx_B", "K_Qp_A", "K_Qp_B"):
            data[k] = self.metrics[k]
        for k, v in (extra or {}).items():
            data[k] = cell(v.tolist()) if v.dtype.kind in "US" and v.ndim else v
        savemat(path, data, do_compression=True)


def linearize_grid(plant, positions, *, load_pressures=None, load_forces=None, velocities=None,
                   outputs: Sequence[str] = ("x_p",), friction: str = "viscous", v_p: float = 0.0,
                   p_L: float | None = None, F_ext: float | None = None,
                   hysteresis: str = "ignore") -> LinearGrid:
    """Trim and linearize over positions x one second axis, in one vectorized pass.

    Parameters
    ----------
    plant : HydraulicServoPlant
    positions : array_like (n_x,)
        Piston positions [m].
    load_pressures, load_forces, velocities : array_like (n_p,), optional
        The second axis: p_L [Pa], F_ext [N] or v_p [m/s]; at most one. If
        none is given the axis is ``load_forces = [plant.load.force]``.
    outputs : sequence of str
    friction : {"viscous", "smoothed", "moving"}
    hysteresis : {"ignore", "smoothed"}
    v_p : float
        Velocity at every point when the second axis is a load [m/s].
    p_L, F_ext : float, optional
        Load at every point when the second axis is velocity (default
        ``F_ext = plant.load.force``).

    Returns
    -------
    LinearGrid
    """
    given = {k: v for k, v in (("load_pressures", load_pressures), ("load_forces", load_forces),
                               ("velocities", velocities)) if v is not None}
    if len(given) > 1:
        raise ValueError(f"linearize_grid: got {', '.join(given)}: expected at most one second axis")
    if not given:
        given = {"load_forces": [plant.load.force]}
    (key, q), = given.items()
    xs = np.atleast_1d(np.asarray(positions, float))
    q = np.atleast_1d(np.asarray(q, float))
    if xs.ndim != 1 or q.ndim != 1:
        raise ValueError("linearize_grid: positions and the second axis must be 1-D vectors")
    X, Q = xs[:, None], q[None, :]
    if key == "load_pressures":
        ops = trim(plant, X, p_L=Q, v_p=v_p)
    elif key == "load_forces":
        ops = trim(plant, X, F_ext=Q, v_p=v_p)
    else:
        ops = trim(plant, X, p_L=p_L, F_ext=F_ext, v_p=Q) if (p_L is not None or F_ext is not None) \
            else trim(plant, X, F_ext=plant.load.force, v_p=Q)
    shape = (xs.size, q.size)
    ops = _broadcast_ops(ops, shape)
    outputs = tuple(outputs)
    A, B = _jacobians(plant, ops, friction, hysteresis)
    C = np.broadcast_to(output_matrix(plant, outputs), shape + (len(outputs), plant.n_states)).copy()
    D = np.zeros(shape + (len(outputs), 2))
    sc = Scaling.from_plant(plant, outputs)
    return LinearGrid(A, B, C, D, (xs, q), ("x_p", AXES[key]), ops, _metrics(plant, ops, A, B, sc), sc,
                      outputs, friction, states=plant.state_names, hysteresis=hysteresis,
                      rows=signal_rows(plant), y0=_outputs_at(plant, ops.x, outputs),
                      row_trims={k: v[..., 0] for k, v in ((o, _outputs_at(plant, ops.x, (o,)))
                                                          for o in ("p_L", "F_L", "p_S"))},
                      motor=plant.is_motor)


def _outputs_at(plant, x, outputs) -> np.ndarray:
    """Values (..., n_y) of named outputs at states ``x`` (with their offsets, e.g. F_L's -k_e x_e)."""
    o = plant.outputs(x)
    return np.stack([np.asarray(o[k] if k in o else x[..., plant.index(k)], float) for k in outputs], axis=-1)


def signal_rows(plant) -> dict[str, np.ndarray]:
    """SI rows of C (n,) of the outputs that are not states: p_L, F_L (environment force), p_S."""
    return {o: plant.output_row(o) for o in ("p_L", "F_L", "p_S")}


def _broadcast_ops(op: OperatingPointResult, shape) -> OperatingPointResult:
    b = lambda a: np.broadcast_to(np.asarray(a), shape).copy()  # noqa: E731
    return OperatingPointResult(
        np.broadcast_to(op.x, shape + op.x.shape[-1:]).copy(), np.broadcast_to(op.u, shape + (2,)).copy(),
        *(b(getattr(op, n)) for n in ("x_p", "v_p", "p_A", "p_B", "p_L", "x_v", "F_ext", "residual", "converged")),
        iterations=op.iterations)


# --------------------------------------------------------------------------- reduced models
@dataclass
class ReducedModels:
    """Third- and fifth-order design models fitted from full linearizations.

    ``G3(s) = K w_h^2 / (s (s^2 + 2 z_h w_h s + w_h^2))`` (u_v -> x_p) and
    ``G5(s) = G3(s) w_v^2 / (s^2 + 2 D_v w_v s + w_v^2)``, with ``K`` the
    velocity gain, (w_h, z_h) the hydraulic pole pair and (w_v, D_v) the spool
    of the full model; ``K`` is fitted to the full model's magnitude over the
    band below 0.3 omega_h. Arrays have the grid shape (``()`` for one point).

    Attributes
    ----------
    gain, omega_h, zeta_h, omega_v, damping_v : ndarray
    band : tuple of ndarray
        (low, high) of the comparison band [rad/s].
    dev3_db, dev3_deg, dev5_db, dev5_deg : ndarray
        Largest |magnitude| [dB] and |phase| [deg] deviation from the full
        model (u_v -> x_p) in the band.
    """

    gain: np.ndarray
    omega_h: np.ndarray
    zeta_h: np.ndarray
    omega_v: np.ndarray
    damping_v: np.ndarray
    band: tuple
    dev3_db: np.ndarray
    dev3_deg: np.ndarray
    dev5_db: np.ndarray
    dev5_deg: np.ndarray

    def _p(self, index):
        index = index if isinstance(index, tuple) else (index,)
        return [float(np.asarray(a)[index]) for a in
                (self.gain, self.omega_h, self.zeta_h, self.omega_v, self.damping_v)]

    def third_order(self, index=()) -> "control.TransferFunction":  # noqa: F821
        """G3 (u_v -> x_p) of one point as a python-control transfer function."""
        import control as ct
        k, w, z, _, _ = self._p(index)
        return ct.tf([k * w * w], [1.0, 2 * z * w, w * w, 0.0], inputs="u_v", outputs="x_p")

    def fifth_order(self, index=()) -> "control.TransferFunction":  # noqa: F821
        """G5 (u_v -> x_p) of one point."""
        import control as ct
        k, w, z, wv, dv = self._p(index)
        return self.third_order(index) * ct.tf([wv * wv], [1.0, 2 * dv * wv, wv * wv])

    def response(self, omega, order: int = 3) -> np.ndarray:
        """Complex responses of all points at ``omega`` [rad/s] (last axis)."""
        s = 1j * np.asarray(omega, float)
        w = self.omega_h[..., None]
        g = self.gain[..., None] * w * w / (s * (s * s + 2 * self.zeta_h[..., None] * w * s + w * w))
        if order == 5:
            wv = self.omega_v[..., None]
            g = g * wv * wv / (s * s + 2 * self.damping_v[..., None] * wv * s + wv * wv)
        elif order != 3:
            raise ValueError(f"order = {order!r}: expected 3 or 5")
        return g


def _deviation(g_ref, g):
    db = np.max(np.abs(20 * np.log10(np.abs(g) / np.abs(g_ref))), axis=-1)
    deg = np.max(np.abs(np.degrees(np.angle(g / g_ref))), axis=-1)
    return db, deg


def reduced_models(lin, band=None, n_freq: int = 60) -> ReducedModels:
    """Fit the 3rd- and 5th-order design models and report their deviation in a band.

    Parameters
    ----------
    lin : LinearModel or LinearGrid
        Must have the output ``x_p``.
    band : (float, float), optional
        Comparison band [rad/s]; default per point ``(0.01 omega_h, omega_h)``.
    n_freq : int
        Log-spaced frequencies in the band.

    Returns
    -------
    ReducedModels
    """
    met = lin.metrics
    w_h = np.asarray(met["omega_h"])
    if band is None:
        lo, hi = 0.01 * w_h, 1.0 * w_h
    else:
        lo, hi = np.broadcast_arrays(np.asarray(band[0], float) + 0 * w_h, np.asarray(band[1], float) + 0 * w_h)
        if np.any(lo <= 0) or np.any(hi <= lo):
            raise ValueError(f"band = {band!r}: expected 0 < low < high [rad/s]")
    frac = np.linspace(0.0, 1.0, n_freq)
    omega = np.exp(np.log(lo)[..., None] + (np.log(hi) - np.log(lo))[..., None] * frac)
    red = ReducedModels(np.ones(w_h.shape), w_h, np.asarray(met["zeta_h"]),
                        np.asarray(met["omega_v"]), np.asarray(met["damping_v"]), (lo, hi),
                        *([np.zeros(w_h.shape)] * 4))
    g_full = _model_response(lin.A, lin.B, lin.C, lin.D, lin.scaling, omega, 0,
                             _index(lin.outputs, "x_p", "output"))
    # gain: least squares in log magnitude over the band below 0.3 omega_h. Not the DC velocity
    # gain: at rest a slow pressure-level mode (~0.1 rad/s) shifts the true DC gain by ~1 %.
    low = omega <= 0.3 * w_h[..., None]
    low[..., 0] = True
    ratio = np.log(np.abs(g_full / red.response(omega, 3)))
    red.gain = np.sign(met["velocity_gain"]) * np.exp(np.sum(ratio * low, axis=-1) / np.sum(low, axis=-1))
    red.dev3_db, red.dev3_deg = _deviation(g_full, red.response(omega, 3))
    red.dev5_db, red.dev5_deg = _deviation(g_full, red.response(omega, 5))
    return red
