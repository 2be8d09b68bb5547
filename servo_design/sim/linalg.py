"""Linear algebra of the Rosenbrock integrator (:mod:`.kernel`): W = I - h d J factorized and solved.

A general LU with partial pivoting (:func:`_lu`, :func:`_solve`) for any number of states, and the
structured factorization of the six-state plant's W (:func:`_lu6`, :func:`_solve6`).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..plant import JAC_INDEX

_JR = np.array([i for i, _ in JAC_INDEX], dtype=np.int64)
_JC = np.array([j for _, j in JAC_INDEX], dtype=np.int64)


@njit(cache=True, error_model="numpy")
def _lu(W, piv):
    """In-place LU factorization with partial pivoting; False if singular."""
    n = W.shape[0]
    for k in range(n):
        p = k
        big = abs(W[k, k])
        for i in range(k + 1, n):
            if abs(W[i, k]) > big:
                big = abs(W[i, k])
                p = i
        if big == 0.0 or not np.isfinite(big):
            return False
        piv[k] = p
        if p != k:
            for j in range(n):
                tmp = W[k, j]
                W[k, j] = W[p, j]
                W[p, j] = tmp
        inv = 1.0 / W[k, k]
        for i in range(k + 1, n):
            W[i, k] *= inv
            lik = W[i, k]
            if lik != 0.0:
                for j in range(k + 1, n):
                    W[i, j] -= lik * W[k, j]
    return True


@njit(cache=True, error_model="numpy")
def _solve(W, piv, B, row):
    """Solve (LU) x = B[row] in place (B[row] overwritten by x)."""
    n = W.shape[0]
    for k in range(n):
        p = piv[k]
        if p != k:
            tmp = B[row, k]
            B[row, k] = B[row, p]
            B[row, p] = tmp
    for i in range(1, n):
        s = B[row, i]
        for j in range(i):
            s -= W[i, j] * B[row, j]
        B[row, i] = s
    for i in range(n - 1, -1, -1):
        s = B[row, i]
        for j in range(i + 1, n):
            s -= W[i, j] * B[row, j]
        B[row, i] = s / W[i, i]


# --- the six-state plant: a structured factorization of W = I - h d J --------------------------
# J has the pattern of JAC_INDEX: rows 0..3 (x_p, v_p, p_A, p_B) couple among themselves and to
# x_v (column 4) only; the spool rows 4, 5 depend on x_v, v_v alone. W is block upper triangular,
# [[H, C], [0, S]] with H 4x4 (H[0, 2] = H[0, 3] = 0) and S 2x2, so W y = b is solved as
# S y_s = b_s, then H y_h = b_h - C y_s. Both blocks are eliminated without pivoting: W is the
# identity plus h d times the plant operator, whose pivots (dimensionless) stay near 1 or above for
# the steps the error control takes; a pivot below PIVOT_MIN (or not finite) hands the matrix to
# the general pivoted _lu instead.
PIVOT_MIN = 1e-2
_CORE_PATTERN = {(0, 1), (1, 0), (1, 1), (1, 2), (1, 3), (2, 0), (2, 1), (2, 2), (2, 3), (2, 4),
                 (3, 0), (3, 1), (3, 2), (3, 3), (3, 4), (4, 5), (5, 4), (5, 5)}
if not {(int(i), int(j)) for i, j in zip(_JR[:18], _JC[:18])} <= _CORE_PATTERN:
    raise RuntimeError("sim.linalg: plant_jacobian_entries left the sparsity pattern _lu6 assumes, expected "
                       "entries within _CORE_PATTERN (update _lu6/_solve6)")


@njit(cache=True, error_model="numpy")
def _lu6(W, F):
    """Structured factorization of the six-state W (see above) into F (14,); True if usable.

    W is left unchanged. F holds H = L U with L unit lower (l10, l20, l30, l21, l31, l32), the
    reciprocal pivots of U (1/u00, 1/u11, 1/u22, 1/u33) and u23 (U's other off-diagonal entries
    are W's: w01, w12, w13); and S = [[1, 0], [l54, 1]] [[w44, w45], [0, u55]] (l54, 1/u55, 1/w44).
    """
    w00 = W[0, 0]
    w44 = W[4, 4]
    if not (abs(w00) >= PIVOT_MIN and abs(w44) >= PIVOT_MIN):
        return False
    # spool block
    l54 = W[5, 4] / w44
    u55 = W[5, 5] - l54 * W[4, 5]
    # hydraulic block: column 0 (row 0 is [w00, w01, 0, 0])
    w01 = W[0, 1]
    l10 = W[1, 0] / w00
    l20 = W[2, 0] / w00
    l30 = W[3, 0] / w00
    u11 = W[1, 1] - l10 * w01
    a21 = W[2, 1] - l20 * w01
    a31 = W[3, 1] - l30 * w01
    if not (abs(u55) >= PIVOT_MIN and abs(u11) >= PIVOT_MIN):
        return False
    # column 1
    l21 = a21 / u11
    l31 = a31 / u11
    u12 = W[1, 2]
    u13 = W[1, 3]
    u22 = W[2, 2] - l21 * u12
    u23 = W[2, 3] - l21 * u13
    a32 = W[3, 2] - l31 * u12
    a33 = W[3, 3] - l31 * u13
    if not abs(u22) >= PIVOT_MIN:
        return False
    # column 2
    l32 = a32 / u22
    u33 = a33 - l32 * u23
    if not abs(u33) >= PIVOT_MIN:
        return False
    F[0] = l10
    F[1] = l20
    F[2] = l30
    F[3] = l21
    F[4] = l31
    F[5] = l32
    F[6] = 1.0 / w00
    F[7] = 1.0 / u11
    F[8] = 1.0 / u22
    F[9] = 1.0 / u33
    F[10] = l54
    F[11] = 1.0 / u55
    F[12] = 1.0 / w44
    F[13] = u23
    return True


@njit(cache=True, error_model="numpy")
def _solve6(W, F, B, row):
    """Solve W x = B[row] in place with the factors of :func:`_lu6`."""
    b0 = B[row, 0]
    b1 = B[row, 1]
    b4 = B[row, 4]
    y5 = (B[row, 5] - F[10] * b4) * F[11]
    y4 = (b4 - W[4, 5] * y5) * F[12]
    c2 = B[row, 2] - W[2, 4] * y4
    c3 = B[row, 3] - W[3, 4] * y4
    z1 = b1 - F[0] * b0
    z2 = c2 - F[1] * b0 - F[3] * z1
    z3 = c3 - F[2] * b0 - F[4] * z1 - F[5] * z2
    y3 = z3 * F[9]
    y2 = (z2 - F[13] * y3) * F[8]
    y1 = (z1 - W[1, 2] * y2 - W[1, 3] * y3) * F[7]
    y0 = (b0 - W[0, 1] * y1) * F[6]
    B[row, 0] = y0
    B[row, 1] = y1
    B[row, 2] = y2
    B[row, 3] = y3
    B[row, 4] = y4
    B[row, 5] = y5
