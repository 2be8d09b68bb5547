"""Design on extended plants: dynamic pressure feedback with distributed lines.

With 6 m hoses the acoustic modes of the lines (zeta ~ 0.01 from laminar friction alone) sit
just above omega_h. The six-state admission score (least damping of all complex poles) is held
by those modes whatever the gain, so it picked a feedback that added no damping and the PID was
left at 0.37 Hz. The extended score damps the hydraulic mode (the pair the piston velocity
dominates) while every other mode keeps at least half its damping; checked here on the
eigenvalues of the closed inner loop, computed independently of the score.
"""
from __future__ import annotations

import numpy as np
import pytest

from servo_design.components import Line
from servo_design.design.pid import pressure_feedback_batch
from servo_design.design.schedule import HP_RATIO, PF_SPECS, _omega_grid, design_grid
from servo_design.design.specs import DesignSpecs
from servo_design.linearization import linearize_grid
from servo_design.plant import HydraulicServoPlant, Lines

SPECS = DesignSpecs(loop="position", measured=("x_p", "p_A", "p_B"), sample_time=1e-3, phase_margin=55.0,
                    gain_margin=6.0, bandwidth=1.0, overshoot=0.05, settling_time=1.0, sensitivity_peak=2.2)


@pytest.fixture(scope="module")
def long_lines():
    plant = HydraulicServoPlant(lines=Lines(a=Line(length=6.0, diameter=0.012), b=Line(length=6.0, diameter=0.012)))
    return plant, linearize_grid(plant, np.array([0.1, 0.25, 0.4]), load_forces=[0.0])


def _modes(A):
    lam, V = np.linalg.eig(A)
    cplx = lam.imag > 1e-9 * np.abs(lam)
    share = np.abs(V[1]) / np.linalg.norm(V, axis=0)
    i = np.flatnonzero(cplx)[np.argmax(share[cplx])]
    zeta = -lam.real / np.abs(lam)
    others = [zeta[k] for k in np.flatnonzero(cplx) if k != i]
    return zeta[i], min(others), np.all(lam.real < 1e-9 * np.max(np.abs(lam)))


def test_pressure_feedback_damps_the_hydraulic_mode_of_a_long_line_axis(long_lines):
    plant, lin = long_lines
    assert plant.n_states == 22
    s = lin.scaling.x
    As = (lin.A[:, 0] * s[None, None, :] / s[None, :, None])
    Bs = (lin.B[:, 0, :, :1] / s[None, :, None])
    c = np.zeros((1, plant.n_states))
    c[0, 2], c[0, 3] = s[2], -plant.area_ratio * s[3]                   # p_L from the scaled state
    wh = np.asarray(lin.metrics["omega_h"])[:, 0]
    omega = _omega_grid(np.linalg.eigvals(As))
    k = pressure_feedback_batch(As, Bs, c, s[2], omega=omega, specs=PF_SPECS(SPECS), w_hp=HP_RATIO * wh,
                                delay=0.5e-3)
    for q in range(As.shape[0]):
        # closed inner loop x' = A x - B k (p_L - z), z' = w (p_L - z), built here
        n, w = As.shape[-1], HP_RATIO * wh[q]
        M = np.zeros((n + 1, n + 1))
        M[:n, :n] = As[q] - k[q] * Bs[q] @ c
        M[:n, n] = k[q] * Bs[q][:, 0]
        M[n, :n], M[n, n] = w * c[0], -w
        M0 = M.copy()
        M0[:n, :n], M0[:n, n] = As[q], 0.0
        z_h, z_o, stable = _modes(M)
        z_h0, z_o0, _ = _modes(M0)
        assert stable
        assert z_h > 2.0 * z_h0, (z_h, z_h0)                            # the hydraulic mode is damped
        assert z_o >= 0.5 * min(z_o0, 1.0) - 1e-12                      # and no line mode is undamped


def test_pid_on_a_long_line_axis_reaches_the_bandwidth(long_lines):
    """(0.37 Hz with the six-state admission score; the long-line example asks 1 Hz.)"""
    _, lin = long_lines
    mg = design_grid(lin, SPECS, methods=("pid",))["pid"]
    assert not mg.failed
    assert np.min(mg.margins["bw"]) / (2 * np.pi) >= 1.0
    assert np.min(np.abs(mg.margins["pm"])) >= SPECS.phase_margin         # strict, signed margins
