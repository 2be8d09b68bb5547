"""Sinestream estimates of the nonlinear plant against the exact linearizations.

The estimate comes from time integration of the nonlinear right-hand side
only (no Jacobian enters the answer: it only helps the stiff solver), so it
is an independent reference for the linear models.
"""
import control as ct
import numpy as np
import pytest

from servo_design.components import Cylinder
from servo_design.frequency_response import compare_frequency_response, estimate_frequency_response
from servo_design.linearization import linearize, linearize_grid
from servo_design.operating import trim
from servo_design.plant import HydraulicServoPlant

FAST = dict(rtol=1e-6, periods=2)          # enough for 0.1 dB / 0.1 deg here, keeps the file fast


@pytest.fixture(scope="module")
def plant():
    return HydraulicServoPlant()


@pytest.fixture(scope="module")
def moving_grid(plant):
    # |v| = 0.05 m/s: on the rising part of the Stribeck curve (at 0.01 m/s its slope is negative
    # and the linearization is unstable: stick-slip), and short enough travel to stay inside the stroke
    return linearize_grid(plant, [0.1, 0.25, 0.4], velocities=[-0.05, 0.05], friction="moving")


@pytest.mark.parametrize("ij", [(0, 1), (1, 1), (2, 0)])
def test_bode_matches_estimate_below_half_omega_h(plant, moving_grid, ij):
    lm = moving_grid.model(*ij)
    w_h = lm.metrics["omega_h"]
    w = np.array([0.05, 0.15, 0.3, 0.5]) * w_h
    frd, info = estimate_frequency_response(plant, lm.op, w, amplitude=2e-3, return_info=True, **FAST)
    assert isinstance(frd, ct.FrequencyResponseData)
    assert frd.input_labels == ["u_v"] and frd.output_labels == ["x_p"]
    c = compare_frequency_response(lm, frd, band=(0.0, 0.5 * w_h * 1.0001))
    assert c["n"] == 4
    assert c["max_db"] < 0.5 and c["max_deg"] < 3.0
    assert np.all(info.fit_residual < 0.01)           # the response is a clean sinusoid


def test_other_input_and_output(plant, moving_grid):
    """F_ext -> p_L at a moving point: the force path and the pressure output."""
    op = moving_grid.ops[1, 1]
    lm = linearize(plant, op, outputs=("x_p", "p_L"), friction="moving")
    w = np.array([0.2, 0.4]) * lm.metrics["omega_h"]
    frd = estimate_frequency_response(plant, op, w, input="F_ext", output="p_L", **FAST)
    c = compare_frequency_response(lm, frd)
    assert c["max_db"] < 0.5 and c["max_deg"] < 3.0


def test_amplitude_dependence_at_rest(plant):
    """At rest the plant behaves like the smoothed-friction model only for tiny motions.

    Spool amplitude 2e-5: piston velocities far below v_e, the tanh friction is
    a steep viscous slope and the 'smoothed' linearization matches. Spool
    amplitude 0.1 (velocities >> v_e): Coulomb friction is a sign-switching
    force that barely damps, and the 'viscous' (default) model matches while
    the smoothed one is tens of degrees off.
    """
    op = trim(plant, 0.25, p_L=0.0)
    lv, ls = linearize(plant, op), linearize(plant, op, friction="smoothed")
    w = np.array([0.1]) * lv.metrics["omega_h"]
    tiny = estimate_frequency_response(plant, op, w, amplitude=2e-5, **FAST)
    large = estimate_frequency_response(plant, op, w, amplitude=0.1, **FAST)
    c = compare_frequency_response(ls, tiny)
    assert c["max_db"] < 0.1 and c["max_deg"] < 1.0
    c = compare_frequency_response(lv, large)
    assert c["max_db"] < 0.5 and c["max_deg"] < 3.0
    assert compare_frequency_response(ls, large)["max_deg"] > 15.0
    assert compare_frequency_response(lv, tiny)["max_deg"] > 15.0


def test_symmetric_cylinder_at_rest_small_amplitude():
    plant = HydraulicServoPlant(cylinder=Cylinder(type="symmetric"))
    op = trim(plant, 0.3, p_L=0.0)
    ls = linearize(plant, op, friction="smoothed")
    w = np.array([0.1, 0.3, 0.5]) * ls.metrics["omega_h"]
    c = compare_frequency_response(ls, estimate_frequency_response(plant, op, w, amplitude=2e-5, **FAST))
    assert c["max_db"] < 0.5 and c["max_deg"] < 3.0


def test_errors(plant, moving_grid):
    op = moving_grid.ops[2, 1]                       # x_p = 0.4, extending: little room left
    with pytest.raises(ValueError, match="clear of the end stops"):
        estimate_frequency_response(plant, op, [1.0])
    with pytest.raises(ValueError, match="input = 'Q'"):
        estimate_frequency_response(plant, op, [100.0], input="Q")
    with pytest.raises(ValueError, match="expected one OperatingPointResult point"):
        estimate_frequency_response(plant, moving_grid.ops, [100.0])
    lm = moving_grid.model(1, 1)
    frd = ct.frd(np.ones(2), [1.0, 2.0], inputs="u_v", outputs="x_p")
    with pytest.raises(ValueError, match="no frequency"):
        compare_frequency_response(lm, frd, band=(10.0, 20.0))
    c = compare_frequency_response(lm, ct.frd(lm.response([1.0, 2.0]), [1.0, 2.0], inputs="u_v", outputs="x_p"))
    assert c["max_db"] == pytest.approx(0.0, abs=1e-12) and c["max_deg"] == pytest.approx(0.0, abs=1e-10)
