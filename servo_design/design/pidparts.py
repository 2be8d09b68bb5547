"""Parts of the grid PID shared by the tuned designs and the given ones
(:mod:`servo_design.design.given`): the dynamic pressure feedback (its signals, weights and
matrices), its admission specs, and the padding of PID matrices. The high-pass corner
(HP_RATIO, :func:`hp_corner`) is in :mod:`.schedule`, which reads it at call time.
"""
from __future__ import annotations

import numpy as np


def PF_SPECS(specs):
    """Inner pressure-loop admission: its own loop at the valve keeps the phase-margin spec
    (that crossover, near omega_h, stays one of the whole loop's), GM 3 dB below the spec
    and Ms 25 % above it (the outer position loop adds to both at lower frequency)."""
    import dataclasses
    return dataclasses.replace(specs, phase_margin=specs.phase_margin + 1.0,
                               gain_margin=max(specs.gain_margin - 3.0, 0.0),
                               sensitivity_peak=specs.sensitivity_peak / 0.8)


def _pressure_signals(measured):
    """Pressure signals a PID can feed back: p_L, or p_A with p_B (empty if not measured)."""
    if "p_L" in measured:
        return ("p_L",)
    if "p_A" in measured and "p_B" in measured:
        return ("p_A", "p_B")
    return ()


def pressure_row(psig, alpha) -> np.ndarray:
    """Weights giving p_L from the pressure inputs ``psig``: p_L itself, or p_A - alpha p_B."""
    return np.array([1.0]) if tuple(psig) == ("p_L",) else np.array([1.0, -alpha])


def pressure_feedback_mats(A, B, C, D, k, w_hp, row):
    """PID matrices (N, ...) with the dynamic pressure feedback ``u -= k s/(s + w_hp) p_L`` appended.

    The high-pass state z' = w_hp (p_L - z) and u -= k (p_L - z), with p_L = ``row`` times the
    pressure inputs (appended after the PID's inputs); ``k``, ``w_hp`` (N,) [1/Pa], [rad/s].
    """
    N, nz0 = A.shape[0], A.shape[-1]
    k, w_hp = np.broadcast_to(np.asarray(k, float), (N,)), np.broadcast_to(np.asarray(w_hp, float), (N,))
    A2 = np.zeros((N, nz0 + 1, nz0 + 1))
    A2[:, :nz0, :nz0] = A
    A2[:, nz0, nz0] = -w_hp
    B2 = np.zeros((N, nz0 + 1, B.shape[-1] + row.size))
    B2[:, :nz0, :B.shape[-1]] = B
    B2[:, nz0, B.shape[-1]:] = w_hp[:, None] * row[None, :]
    C2 = np.concatenate([C, k[:, None, None]], axis=-1)
    D2 = np.concatenate([D, -k[:, None, None] * row[None, None, :]], axis=-1)
    return A2, B2, C2, D2


def _pad_pid(M, nz):
    A, B, C, D = M
    k = A.shape[0]
    if k == nz:
        return M
    A2 = np.zeros((nz, nz))
    A2[:k, :k] = A
    A2[k:, k:] = -np.eye(nz - k) * 1.0          # inert, decoupled, stable state
    B2 = np.zeros((nz, B.shape[1]))
    B2[:k] = B
    C2 = np.zeros((1, nz))
    C2[:, :k] = C
    return A2, B2, C2, D
