"""PID tuner, realisation and hydraulic P rule."""
import numpy as np
import pytest
import control as ct

from servo_design import analysis as an
from servo_design.design import DesignSpecs
from servo_design.design.pid import design_p_hydraulic_rule, design_pid  # the implementation, without the deprecation wrapper
from servo_design.design import pid as pidmod
from servo_design.linearization import linearize_grid
from servo_design.plant import HydraulicServoPlant

PLANT = HydraulicServoPlant()
STROKE = PLANT.cylinder.stroke


@pytest.fixture(scope="module")
def stroke_models():
    g = linearize_grid(PLANT, [0.02 * STROKE, 0.5 * STROKE, 0.98 * STROKE], load_pressures=[0.0])
    return [g.model(i, 0) for i in range(3)]


@pytest.mark.parametrize("kind", ["pid", "pi"])
def test_tuner_meets_phase_margin_at_mid_and_both_ends(stroke_models, kind):
    specs = DesignSpecs(overshoot=1.0)           # overshoot is not what this test is about
    for m in stroke_models:
        d = design_pid(m, specs, kind=kind)
        a = d.analysis
        assert a.stable
        assert abs(a.phase_margin_deg - specs.phase_margin) < 1.0, (kind, a.phase_margin_deg)
        # and the other specs it tunes for
        assert a.gain_margin_db >= specs.gain_margin - 0.05
        assert a.ms <= specs.sensitivity_peak + 0.01
        # independent check of the PM: python-control's frequency response of the plant,
        # times the parallel-form controller, crossing found on a fine linear grid
        w = np.linspace(0.8, 1.25, 40001) * a.crossover_hz * 2 * np.pi
        Pr = ct.ss(m.A, m.B[:, :1], m.C[:1], 0).frequency_response(w)
        Pjw = Pr.magnitude.ravel() * np.exp(1j * Pr.phase.ravel())
        L = pidmod.pid_response(d.gains, 1j * w) * Pjw
        k = np.argmin(np.abs(np.abs(L) - 1))
        pm = np.degrees(np.angle(L[k])) % 360 - 180
        assert abs(pm - specs.phase_margin) < 1.0


def test_realisation_equals_parallel_pid():
    Kp, Ki, Kd, Tf = 3.0, 20.0, 0.05, 0.002
    A, B, C, D = pidmod.pid_matrices(Kp, Ki, Kd, Tf)
    w = np.logspace(-1, 4, 50)
    h = an.ss_response(A, B[:, :1], C, D[:, :1], w)[:, 0, 0]
    ref = Kp + Ki / (1j * w) + Kd * 1j * w / (Tf * 1j * w + 1)
    assert np.allclose(h, ref, rtol=1e-10)
    # second input is -y: the same with the opposite sign
    h2 = an.ss_response(A, B[:, 1:], C, D[:, 1:], w)[:, 0, 0]
    assert np.allclose(h2, -ref, rtol=1e-10)
    # scheduled gains sit on the integrator input: C has no gain in it
    assert np.allclose(C, [[1.0, -1.0]])


def test_structure_gives_requested_phase_and_parallel_form():
    wc = 10.0
    for kind, phi in (("pi", -0.6), ("pid", -0.1), ("pid", 0.5)):
        wi, wd = pidmod.structure_at(kind, wc, phi)
        h = pidmod.shape_response(wi, wd, 1j * wc)
        assert np.angle(h) == pytest.approx(phi, abs=1e-10)
        Kp, Ki, Kd, Tf = pidmod.parallel_gains(2.0, wi, wd)
        w = np.logspace(-1, 3, 30)
        series = 2.0 * pidmod.shape_response(wi, wd, 1j * w)
        par = pidmod.pid_response({"Kp": Kp, "Ki": Ki, "Kd": Kd, "Tf": Tf}, 1j * w)
        assert np.allclose(series, par, rtol=1e-10)


def test_hydraulic_rule_gain_margin_closed_form():
    # classic model x/u = K0 / (s (s^2/wh^2 + 2 zh s/wh + 1)): GM = 2 zh wh / Kv exactly
    wh, zh, K0 = 150.0, 0.2, 0.3
    P = ct.ss(ct.tf([K0], [1 / wh ** 2, 2 * zh / wh, 1, 0]))
    d = design_p_hydraulic_rule(P, wh, zh, DesignSpecs(gain_margin=6.0))
    # (the velocity gain is read at wh / 100, 1e-4 off the DC limit)
    assert d.gains["Kp"] * K0 == pytest.approx(2 * zh * wh / 10 ** 0.3, rel=1e-3)
    assert d.analysis.gain_margin_db == pytest.approx(6.0, abs=0.02)


def test_manual_gains_are_checked():
    P = ct.ss(ct.tf([0.3 * 150 ** 2], [1, 2 * 0.2 * 150, 150 ** 2, 0]))
    d = design_pid(P, DesignSpecs(), kind="p", gains={"Kp": 1e4})
    assert not d.meets_specs
    assert any("unstable" in f for f in d.failed_specs)
    with pytest.raises(ValueError, match="unknown keys"):
        design_pid(P, DesignSpecs(), kind="p", gains={"Kq": 1.0})


def test_unmeetable_spec_reported_not_raised(stroke_models):
    # a 40 Hz closed-loop bandwidth is beyond a loop limited by a ~30 Hz, 1 %-damped resonance
    d = design_pid(stroke_models[1], DesignSpecs(bandwidth=40.0), kind="pi")
    assert not d.meets_specs
    assert any(f.startswith("bandwidth") and "< 40.0 Hz" in f for f in d.failed_specs)
    # a crossover forced above the resonance: the tuner says which margins fail and by how much
    d = design_pid(stroke_models[1], DesignSpecs(crossover=60.0), kind="pid")
    assert not d.meets_specs
    assert any("tuner" in f and "phase margin" in f for f in d.failed_specs)


def _classic_point():
    from servo_design.design.models import LinearPoint
    Ap, m, b, beta, Vt, Kq, Kc = 2e-3, 500.0, 2e3, 1.4e9, 1e-3, 5e-4, 1e-12
    A = np.array([[0, 1, 0], [0, -b / m, Ap / m], [0, -4 * beta / Vt * Ap, -4 * beta / Vt * Kc]])
    B = np.array([[0.0], [0.0], [4 * beta / Vt * Kq]])
    wh = np.sqrt(4 * beta * Ap ** 2 / (Vt * m))
    pt = LinearPoint(A=A, B=B, states=("x_p", "v_p", "p_A"), scales=np.array([0.5, 0.2, 2.1e7]),
                     x0=np.array([0.25, 0.0, 0.0]), omega_h=wh)
    return pt, Ap, b, Kq, Kc


def test_velocity_feedforward_is_inverse_velocity_gain():
    pt, Ap, b, Kq, Kc = _classic_point()
    d = design_pid(pt, DesignSpecs(), kind="pi", velocity_feedforward=True, step=False)
    # steady motion: p = b v / A_p and Kq u = A_p v + Kc p  ->  v / u = Kq / (A_p + Kc b / A_p)
    assert d.gains["K_ff"] == pytest.approx((Ap + Kc * b / Ap) / Kq, rel=1e-3)
    assert d.controller.inputs == ("r", "r_dot", "x_p")
    # the feed-forward acts outside the loop: margins as without it
    d0 = design_pid(pt, DesignSpecs(), kind="pi", step=False)
    assert d.analysis.phase_margin_deg == pytest.approx(d0.analysis.phase_margin_deg, abs=1e-9)


def test_load_pressure_feedback_adds_damping(stroke_models):
    from servo_design.design.models import as_point
    m = stroke_models[1]
    pt = as_point(m)
    k = pidmod.pressure_feedback_gain(pt)
    As, Bs, T = pt.scaled()
    c = pt.measurement(("p_L",)) @ T

    def zeta_min(A):
        ev = np.linalg.eigvals(A)
        ev = ev[np.abs(ev.imag) > 1e-6]
        return np.min(-ev.real / np.abs(ev))

    assert zeta_min(As - k * Bs @ c) > 10 * zeta_min(As)
    d = design_pid(m, DesignSpecs(measured=("x_p", "p_L")), kind="pi", pressure_feedback="auto", step=False)
    assert d.analysis.stable and "p_L" in d.controller.inputs
    assert d.gains["K_pL"] == pytest.approx(k)
    # the damped plant allows a far higher loop bandwidth than the plain PI
    d0 = design_pid(m, DesignSpecs(measured=("x_p", "p_L")), kind="pi", step=False)
    assert d.analysis.bandwidth_hz > 10 * d0.analysis.bandwidth_hz
