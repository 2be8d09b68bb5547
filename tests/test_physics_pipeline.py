"""Lumped lines: volume, the lumping rule 4.3.19, laminar resistance (servo_design.physics.pipeline)."""
import math

import pytest

from servo_design.physics import fluid as fl
from servo_design.physics import pipeline as pl


def test_line_volume():
    # 2 m of 10 mm bore: pi/4 * 1e-4 * 2 = 0.157 l
    assert pl.line_volume(2.0, 0.01) == pytest.approx(math.pi / 4 * 1e-4 * 2, rel=1e-15)


def test_lumping_rule():
    # 4.3.19: l < c / (10 f_max). Oil at 1.6 GPa, 870 kg/m^3 -> c = 1356.1 m/s; f_max = 100 Hz -> 1.356 m
    c = fl.wave_speed(1.6e9, 870.0)
    assert pl.lumped_length_limit(c, 100.0) == pytest.approx(1.3561, abs=1e-4)
    # the limit is a tenth of the wavelength c / f_max
    assert pl.lumped_length_limit(c, 50.0) == pytest.approx(c / 50.0 / 10.0, rel=1e-15)


def test_laminar_resistance_hagen_poiseuille():
    # 3.3.3: Q = pi R^4 / (8 eta) dp/l  ->  R_h = 128 eta l / (pi d^4)
    eta, l, d = 0.04, 3.0, 0.008
    r = pl.line_resistance_laminar(l, d, eta)
    q = 1e-4
    dp = r * q
    assert q == pytest.approx(math.pi * (d / 2) ** 4 / (8 * eta) * dp / l, rel=1e-14)


# ---------------------------------------------------------------- distributed lines

import numba
import numpy as np
from scipy.special import jve

RHO, E_OIL = 870.0, 1.6e9
C_OIL = math.sqrt(E_OIL / RHO)  # 1356.1 m/s


def ladder_matrix(n, length, diameter, rho, E, viscosity=0.0, closed_at_valve=True):
    """Linear A matrix of the N-segment ladder (docs/model_extended.md), written from the balances.

    States [p_0 .. p_N-1, q_1 .. q_N]; node N is held at constant pressure. Node 0 (the valve end) has
    half a segment volume and no inflow (closed). With ``closed_at_valve=False`` the line is turned
    round: node 0 is held at constant pressure and node N is closed with its half volume only.
    """
    area = math.pi * diameter ** 2 / 4
    ls = length / n
    cap = area * ls / E                      # segment capacitance V_s / E
    ind = rho * ls / area                    # segment inertance rho l_s / A
    res = 128 * viscosity * ls / (math.pi * diameter ** 4)
    caps = np.full(n + 1, cap)
    caps[0] = caps[n] = cap / 2              # end nodes carry half a segment
    free = list(range(n)) if closed_at_valve else list(range(1, n + 1))   # pressure nodes that are states
    m = len(free) + n
    a = np.zeros((m, m))
    row = {j: i for i, j in enumerate(free)}
    for k in range(1, n + 1):                # flow q_k from node k-1 to node k
        qi = len(free) + k - 1
        if k - 1 in row:
            a[qi, row[k - 1]] += 1 / ind     # L dq_k/dt = p_{k-1} - p_k - R q_k
            a[row[k - 1], qi] -= 1 / caps[k - 1]   # q_k leaves node k-1
        if k in row:
            a[qi, row[k]] -= 1 / ind
            a[row[k], qi] += 1 / caps[k]     # q_k enters node k
        a[qi, qi] = -res / ind
    return a


def ladder_frequencies(a):
    lam = np.linalg.eigvals(a)
    return np.sort(np.abs(lam.imag[lam.imag > 0])) / (2 * math.pi), lam


def test_inertance_from_newton_and_capacitance():
    # Oil column of mass rho A l under a pressure difference dp: dv/dt = dp A / (rho A l), dQ/dt = A dv/dt
    l, d, dp = 3.0, 0.012, 1e5
    area = math.pi * d ** 2 / 4
    dq_dt = area * dp * area / (RHO * area * l)
    assert pl.line_inertance(l, d, RHO) == pytest.approx(dp / dq_dt, rel=1e-14)
    # C = V / E: the volume the line takes up per pascal, from the density law d(rho)/rho = dp/E
    assert pl.line_capacitance(l, d, E_OIL) == pytest.approx(area * l / E_OIL, rel=1e-14)
    # L C = (l / c)^2: the segment's wave transit time squared
    assert pl.line_inertance(l, d, RHO) * pl.line_capacitance(l, d, E_OIL) == pytest.approx((l / C_OIL) ** 2,
                                                                                            rel=1e-13)


def test_segment_count_rule_and_clip():
    # ceil(10 f_max l / c): 4 m at 100 Hz -> 10 * 100 * 4 / 1356.1 = 2.95 -> 3
    assert pl.line_segment_count(4.0, C_OIL, 100.0, 1.0, 50.0) == 3.0
    # every segment obeys 4.3.19, one fewer would not
    for l in (1.5, 4.0, 7.3, 20.0):
        n = pl.line_segment_count(l, C_OIL, 100.0, 1.0, 1000.0)
        assert l / n <= pl.lumped_length_limit(C_OIL, 100.0) < l / (n - 1)
    # an exact integer ratio is not bumped up by rounding: l = 3 c / (10 f) -> 3
    assert pl.line_segment_count(3 * C_OIL / 1000.0, C_OIL, 100.0, 1.0, 50.0) == 3.0
    # clipped to [n_min, n_max], broadcasting over lengths
    n = pl.line_segment_count(np.array([0.1, 4.0, 1000.0]), C_OIL, 100.0, 3.0, 40.0)
    np.testing.assert_array_equal(n, [3.0, 3.0, 40.0])


def test_quarter_wave_frequency():
    # 5 m of oil at c = 1356.1 m/s: c / (4 l) = 1356.13 / 20 = 67.806 Hz (lambda / 4 = l)
    assert pl.quarter_wave_frequency(5.0, C_OIL) == pytest.approx(67.806, abs=1e-3)


@pytest.mark.parametrize("closed_at_valve", [True, False])
@pytest.mark.parametrize("n", [1, 2, 3, 5, 10, 17])
def test_ladder_eigenfrequencies_match_closed_form(n, closed_at_valve):
    # the lossless ladder's eigenvalues are +-j 2 pi f_k with f_k = (n c / (pi l)) sin((2k - 1) pi / (4n));
    # turning the line round (closed at the far end, constant pressure at the valve) changes nothing
    l, d = 5.0, 0.01
    f, lam = ladder_frequencies(ladder_matrix(n, l, d, RHO, E_OIL, closed_at_valve=closed_at_valve))
    assert np.max(np.abs(lam.real)) < 1e-9 * np.max(np.abs(lam.imag))      # lossless: no damping
    k = np.arange(1, n + 1)
    np.testing.assert_allclose(f, pl.segmented_line_resonance(k, n, l, C_OIL), rtol=1e-10)
    assert f[0] == pytest.approx(pl.segmented_line_first_resonance(n, l, C_OIL), rel=1e-10)


def test_ladder_converges_to_quarter_wave():
    # relative error 1 - sin(x)/x, x = pi / (4 N): the smallest N for 2 % is 3, for 0.5 % it is 5
    l = 5.0
    f_qw = pl.quarter_wave_frequency(l, C_OIL)
    err = {n: 1 - pl.segmented_line_first_resonance(n, l, C_OIL) / f_qw for n in range(1, 12)}
    assert err[2] > 0.02 > err[3]
    assert err[4] > 0.005 > err[5]
    assert all(err[n] > err[n + 1] > 0 for n in range(1, 11))               # monotone, from below
    # the segment count at f_max = f_qw (and n_min = 1) already gives N = 3 ...
    n = pl.line_segment_count(l, C_OIL, f_qw, 1.0, 100.0)
    assert n == 3.0
    f1 = ladder_frequencies(ladder_matrix(int(n), l, 0.01, RHO, E_OIL))[0][0]
    assert abs(f1 / f_qw - 1) < 0.02
    # ... and at f_max = 4 f_qw, N = 10: 0.1 %; the rule bounds every mode below f_max by 1.64 %
    n = pl.line_segment_count(l, C_OIL, 4 * f_qw, 3.0, 100.0)
    assert n == 10.0
    f = ladder_frequencies(ladder_matrix(int(n), l, 0.01, RHO, E_OIL))[0]
    exact = (2 * np.arange(1, 11) - 1) * f_qw
    below = exact <= 4 * f_qw
    assert np.all(np.abs(f[below] / exact[below] - 1) < 1 - math.sin(math.pi / 10) / (math.pi / 10))
    assert abs(f[0] / f_qw - 1) < 0.0011


def test_ladder_with_steady_friction_decays_at_4nu_over_r2():
    # R_s / L_s = 32 nu / d^2 in every segment: each mode obeys L C s^2 + R C s + lambda = 0,
    # so every eigenvalue has real part -R/(2L) = -(line_friction_frequency)/2 = -4 nu / r^2
    eta = 46e-6 * RHO                                  # VG46 at 40 degC
    d = 0.01
    lam = np.linalg.eigvals(ladder_matrix(8, 5.0, d, RHO, E_OIL, viscosity=eta))
    np.testing.assert_allclose(lam.real, -pl.line_friction_frequency(d, 46e-6) / 2, rtol=1e-9)
    assert pl.line_friction_frequency(d, 46e-6) == pytest.approx(4 * 46e-6 / 0.005 ** 2 * 2, rel=1e-14)
    # 10 mm line of VG46: corner 8 nu / r^2 = 14.7 rad/s = 2.34 Hz
    assert pl.line_friction_frequency(d, 46e-6) / (2 * math.pi) == pytest.approx(2.343, abs=1e-3)


def test_short_line_responds_like_the_lumped_volume():
    # A 0.5 m line into a closed chamber of 0.2 l, driven by a flow q_0 at the valve end: far below the
    # line's resonance the port pressure p_0 / q_0 is that of one lumped volume, 1 / (j w (V_line + V_d) / E).
    l, d, vd, n = 0.5, 0.01, 2e-4, 4
    area = math.pi * d ** 2 / 4
    ls = l / n
    cap, ind = area * ls / E_OIL, RHO * ls / area
    caps = np.full(n + 1, cap)
    caps[0] = cap / 2
    caps[n] = cap / 2 + vd / E_OIL             # far-end half volume goes to the chamber
    m = (n + 1) + n
    a = np.zeros((m, m))
    for k in range(1, n + 1):
        qi = n + k
        a[qi, k - 1], a[qi, k] = 1 / ind, -1 / ind
        a[k - 1, qi] -= 1 / caps[k - 1]
        a[k, qi] += 1 / caps[k]
    b = np.zeros(m)
    b[0] = 1 / caps[0]                         # q_0 enters node 0
    c_lumped = (pl.line_volume(l, d) + vd) / E_OIL
    # Low-frequency expansion: each segment k carries the flow of the capacitance beyond it, C_k, so
    # p_0 / q_0 = 1 / (j w C_tot) * (1 - w^2 K + O(w^4)), K = sum_k L_s C_k^2 / C_tot; K ~ 1 / w_h^2 with
    # w_h = 1 / sqrt(L_line C_d) the line's oil column on the chamber's oil spring (191 Hz here).
    c_down = np.cumsum(caps[::-1])[::-1][1:]            # capacitance beyond segment k = 1..n
    K = np.sum(ind * c_down ** 2) / c_lumped
    f_h = 1 / (2 * math.pi * math.sqrt(pl.line_inertance(l, d, RHO) * vd / E_OIL))
    assert 1 / (2 * math.pi * math.sqrt(K)) == pytest.approx(f_h, rel=0.05)
    for f in (1.0, 10.0, 50.0):
        w = 2 * math.pi * f
        x = np.linalg.solve(1j * w * np.eye(m) - a, b)
        ratio = x[0] * (1j * w * c_lumped)
        assert abs(ratio.imag) < 1e-12 and abs(ratio - 1) < 1.1 * w ** 2 * K      # the lumped volume ...
        assert abs(ratio - (1 - w ** 2 * K)) < 3 * (w ** 2 * K) ** 2                # ... to second order
    assert abs(ratio - 1) > 1e-6                           # but not identical: the test can see the line


def _laminar_resistance_ratio(alpha):
    """Re Z(omega) / R_0 of a rigid laminar line (Brown 1962), from the Bessel-function impedance.

    Z = j w rho / (A (1 - 2 J1(k) / (k J0(k)))), k = alpha sqrt(-j), R_0 = 8 rho nu / (A r^2).
    jve scales J0 and J1 alike, so the ratio does not overflow.
    """
    k = alpha * np.sqrt(-1j)
    z = 1j / (1 - 2 * jve(1, k) / (k * jve(0, k)))
    return z.real * alpha ** 2 / 8, z.imag     # resistance ratio, inertance ratio


def test_resistance_factor_against_bessel_impedance():
    d, nu = 0.01, 46e-6
    alpha = np.geomspace(1e-2, 3e3, 400)
    omega = (alpha / (d / 2)) ** 2 * nu
    exact = np.array([_laminar_resistance_ratio(a)[0] for a in alpha])
    np.testing.assert_allclose(pl.line_resistance_factor(omega, d, nu), exact, rtol=0.02)
    # the limits: steady resistance at low frequency, Stokes layer a / (4 sqrt 2) + 3/8 at high
    assert pl.line_resistance_factor(1e-6, d, nu) == pytest.approx(1.0, rel=1e-9)
    a = 1e4
    assert _laminar_resistance_ratio(a)[0] == pytest.approx(a / (4 * math.sqrt(2)) + 0.375, rel=1e-3)


def test_friction_corner_criterion():
    # At the corner omega = 8 nu / r^2 (alpha^2 = 8) the exact resistance is 5.2 % above the steady one,
    # 0.6 % at a third of it; the low-frequency inertance is 4/3 rho l / A (Poiseuille profile) and falls
    # to rho l / A (plug flow) in the acoustic range (alpha = 15 for the first mode of 5 m of 10 mm line).
    r_c, l_c = _laminar_resistance_ratio(math.sqrt(8))
    assert r_c == pytest.approx(1.052, abs=1e-3)
    assert _laminar_resistance_ratio(math.sqrt(8 / 3))[0] == pytest.approx(1.006, abs=1e-3)
    assert _laminar_resistance_ratio(0.1)[1] == pytest.approx(4 / 3, rel=1e-6)
    w1 = 2 * math.pi * pl.quarter_wave_frequency(5.0, C_OIL)
    alpha1 = 0.005 * math.sqrt(w1 / 46e-6)
    r1, l1 = _laminar_resistance_ratio(alpha1)
    assert alpha1 == pytest.approx(15.2, abs=0.1) and l1 < 1.1 and r1 == pytest.approx(3.09, abs=0.01)


def test_pipeline_functions_compile_in_njit():
    @numba.njit
    def kernel(l, d):
        n = pl.line_segment_count(l, C_OIL, 100.0, 3.0, 50.0)
        return (n + pl.line_inertance(l, d, RHO) + pl.line_capacitance(l, d, E_OIL)
                + pl.segmented_line_first_resonance(n, l, C_OIL) + pl.quarter_wave_frequency(l, C_OIL)
                + pl.line_friction_frequency(d, 46e-6) + pl.line_resistance_factor(100.0, d, 46e-6))
    l, d = 4.0, 0.01
    expected = (3.0 + pl.line_inertance(l, d, RHO) + pl.line_capacitance(l, d, E_OIL)
                + pl.segmented_line_first_resonance(3.0, l, C_OIL) + pl.quarter_wave_frequency(l, C_OIL)
                + pl.line_friction_frequency(d, 46e-6) + pl.line_resistance_factor(100.0, d, 46e-6))
    assert kernel(l, d) == pytest.approx(expected, rel=1e-14)
