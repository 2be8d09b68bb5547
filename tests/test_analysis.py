"""Loop analysis against closed forms and an independent dense frequency sweep."""
import numpy as np
import pytest
import control as ct
from scipy.optimize import brentq
from scipy import signal

from servo_design import analysis as an


def _pi_hydraulic_loop():
    """PI on an integrating plant with a light resonance: the loop of a hydraulic position servo."""
    wh, zh, kv = 200.0, 0.05, 40.0
    P = ct.ss(ct.tf([kv * wh ** 2], [1, 2 * zh * wh, wh ** 2, 0]))
    Kp, Ki = 0.1, 0.8
    K = ct.ss([[0.0]], [[Ki, -Ki]], [[1.0]], [[Kp, -Kp]])        # inputs [r, y], gains in B and D
    num = np.polymul([Kp, Ki], [kv * wh ** 2])
    den = np.polymul([1, 0], [1, 2 * zh * wh, wh ** 2, 0])
    return P, K, num, den


def _sweep(num, den, w):
    """Independent reference: scipy's polynomial frequency response, nearest-sample crossings."""
    _, h = signal.freqs(num, den, worN=w)
    mag = 20 * np.log10(np.abs(h))
    ph = np.degrees(np.unwrap(np.angle(h)))
    i = np.nonzero(np.diff(np.sign(mag)))[0]
    pm = [(ph[k] + 180.0) % 360.0 for k in i]
    q = np.floor((ph + 180.0) / 360.0)
    j = np.nonzero(np.diff(q))[0]
    gm = [-mag[k] for k in j]
    return min(pm), min(gm, key=abs)


def test_margins_with_integrator_match_dense_sweep():
    # Type-2 loop (PI on an integrating plant): the phase tends to -180 deg as w -> 0,
    # the case where python-control has reported a spurious gain margin (upstream bug python-control#784).
    P, K, num, den = _pi_hydraulic_loop()
    a = an.analyze_loop(P, K, step=False)
    pm_ref, gm_ref = _sweep(num, den, np.logspace(-3, 4, 400_000))
    assert a.stable
    assert abs(a.phase_margin_deg - pm_ref) < 0.5
    assert abs(a.gain_margin_db - gm_ref) < 0.1
    # the module's own brute-force cross-check agrees too
    sw = an.sweep_margins(ct.tf(num, den), np.logspace(-3, 4, 200_000))
    assert abs(sw["pm"] - a.phase_margin_deg) < 0.5 and abs(sw["gm"] - a.gain_margin_db) < 0.1


def test_margins_closed_form_third_order():
    # L = k / (s (s + 1)^2): phase -180 deg at w = 1 where |L| = k / 2, so GM = 20 log10(2 / k).
    k = 0.5
    P = ct.ss(ct.tf([k], [1, 2, 1, 0]))
    K = ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), [[1.0, -1.0]])
    a = an.analyze_loop(P, K, step=False)
    assert a.gain_margin_db == pytest.approx(20 * np.log10(2 / k), abs=1e-6)
    assert a.phase_crossover_hz * 2 * np.pi == pytest.approx(1.0, rel=1e-6)
    wc = brentq(lambda w: k / (w * (1 + w * w)) - 1, 1e-6, 10)
    pm = 180 - 90 - 2 * np.degrees(np.arctan(wc))
    assert a.phase_margin_deg == pytest.approx(pm, abs=1e-6)
    assert a.delay_margin_s == pytest.approx(np.radians(pm) / wc, rel=1e-6)
    assert a.crossover_hz * 2 * np.pi == pytest.approx(wc, rel=1e-6)


def test_unstable_loop_detected_and_counted():
    k = 3.0                                          # above the critical gain 2 of k / (s (s + 1)^2)
    P = ct.ss(ct.tf([k], [1, 2, 1, 0]))
    K = ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), [[1.0, -1.0]])
    a = an.analyze_loop(P, K, step=False)
    assert not a.stable and a.gain_margin_db < 0
    w = an.frequency_grid(np.linalg.eigvals(P.A))
    L = an.loop_response(P, K, w)
    m = an.margins_batch(w, L)
    n_rhp = an.unstable_poles(m["swing"], np.linalg.eigvals(P.A), w)
    ref = np.sum(ct.feedback(ct.tf([k], [1, 2, 1, 0])).poles().real > 0)
    assert round(float(n_rhp)) == ref == 2


def test_disk_margin_equals_python_control():
    P, K, num, den = _pi_hydraulic_loop()
    a = an.analyze_loop(P, K, step=False)
    w = np.logspace(-3, 4, 20001)
    dm, dgm, dpm = ct.disk_margins(ct.tf(num, den), w)
    assert a.disk_margin == pytest.approx(dm, rel=2e-3)
    assert a.disk_gain_margin_db == pytest.approx(dgm, rel=5e-3)
    assert a.disk_phase_margin_deg == pytest.approx(dpm, rel=5e-3)


def test_sensitivity_peak_and_bandwidth_closed_form():
    # L = w0 / s: S = s / (s + w0), |S| -> 1, T = w0 / (s + w0): -3 dB at w0.
    w0 = 7.0
    P = ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]])
    K = ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), [[w0, -w0]])
    a = an.analyze_loop(P, K)
    assert a.bandwidth_hz * 2 * np.pi == pytest.approx(w0, rel=1e-3)
    assert a.ms == pytest.approx(1.0, abs=1e-3)
    assert a.phase_margin_deg == pytest.approx(90.0, abs=1e-6)
    # first-order step: 10-90 % rise time ln(9) / w0, no overshoot, 2 % settling ln(50) / w0
    assert a.step.rise_time_s == pytest.approx(np.log(9) / w0, rel=2e-2)
    assert a.step.overshoot_pct == pytest.approx(0.0, abs=1e-6)
    assert a.step.settling_time_s == pytest.approx(np.log(50) / w0, rel=2e-2)


def test_sampled_loop_loses_the_hold_phase():
    # Pure gain on an integrator, sampled: the hold adds w dt / 2 of lag at crossover,
    # the discrete integrator-controller is exact (static gain).
    w0, dt = 20.0, 1e-3
    P = ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]])
    Kd = ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), [[w0, -w0]], dt)
    a = an.analyze_loop(P, Kd, dt=dt, step=False)
    # |ZOH| ~ 1 at w dt = 0.02, so the crossover stays ~w0 and PM = 90 - w0 dt/2 [rad]
    assert a.phase_margin_deg == pytest.approx(90 - np.degrees(w0 * dt / 2), abs=0.05)


def test_compiled_screening_margins_equal_the_numpy_reference():
    """analysis.margins_light (compiled kernel) against its numpy form on 600 random loops, a
    lightly damped integrating plant with delay, plus rows with NaN, infinite and zero entries:
    the same figures to rounding, the same non-finite entries, the same crossover counts."""
    from servo_design.analysis.core import margins_light, margins_light_numpy
    rng = np.random.default_rng(7)
    w = np.geomspace(0.1, 3000.0, 400)
    s = 1j * w
    rows = []
    for _ in range(600):
        K, wn, z = 10 ** rng.uniform(-1, 3), 10 ** rng.uniform(1, 3), 10 ** rng.uniform(-2.5, 0)
        rows.append(K / (s * ((s / wn) ** 2 + 2 * z * s / wn + 1)) * np.exp(-s * rng.uniform(0, 3e-3)))
    L = np.array(rows)
    L[5, 100] = np.nan
    L[6, :] = np.inf
    L[7, 300:] = np.nan
    L[8, 0] = 0.0
    with np.errstate(all="ignore"):
        ref = margins_light_numpy(w[None], L)
    got = margins_light(w[None], L)
    for k, v in ref.items():
        a, b = np.asarray(v, float), np.asarray(got[k], float)
        assert np.array_equal(np.isfinite(a), np.isfinite(b)) and np.array_equal(np.isnan(a), np.isnan(b)), k
        fin = np.isfinite(a)
        assert np.allclose(b[fin], a[fin], rtol=1e-10, atol=1e-12), k
    assert np.array_equal(got["n_gc"], ref["n_gc"])
    assert np.sum(ref["n_gc"] >= 3) > 10          # the sample has loops with several crossings
