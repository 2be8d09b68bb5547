"""A hydraulic motor's signals in the API: its own names (theta, omega, T_ext) and units (rad, rad/s, N*m).

The generic names (x_p, v_p, F_ext) stay valid everywhere; the motor's are aliases of the same
signals. Reference units: the shaft angle is in rad, its speed in rad/s, the external load a
torque in N*m (configs/motor-speed-drive.yaml gives its grid loads in N m). Budget ~2 s.
"""
from __future__ import annotations

import numpy as np
import pytest

import servo_design as sd


@pytest.fixture(scope="module")
def motor():
    cfg = sd.load_config("configs/motor-speed-drive.yaml")
    plant = cfg.build_plant()
    assert plant.is_motor
    grid = sd.linearize_grid(plant, cfg.grid_positions, load_forces=cfg.grid_load_forces,
                             outputs=("x_p", "v_p", "p_A", "p_B"))
    return cfg, plant, grid


def test_units_and_names_of_a_motor_grid(motor):
    _, _, grid = motor
    assert grid.motor
    u = grid.signal_units
    assert (u["x_p"], u["v_p"], u["F_ext"], u["p_A"], u["u_v"]) == ("rad", "rad/s", "N*m", "Pa", "-")
    n = grid.signal_names
    assert (n["x_p"], n["v_p"], n["F_ext"], n["p_A"]) == ("theta", "omega", "T_ext", "p_A")
    # the same for one point, and through a save/load round trip
    assert grid.model(0, 1).signal_units == u and grid.model(0, 1).signal_names == n


def test_motor_names_label_the_same_signals(motor):
    _, _, grid = motor
    G = grid.ss(0, 1, scaled=True, names="motor")
    Gg = grid.ss(0, 1, scaled=True)
    assert G.input_labels == ["u_v", "T_ext"] and G.output_labels == ["theta", "omega", "p_A", "p_B"]
    assert Gg.input_labels == ["u_v", "F_ext"] and Gg.output_labels == ["x_p", "v_p", "p_A", "p_B"]
    assert G.signal_units["omega"] == "rad/s" and G.signal_units["T_ext"] == "N*m"
    assert Gg.signal_units["v_p"] == "rad/s" and Gg.signal_units["F_ext"] == "N*m"
    w = np.logspace(0, 3, 7)
    np.testing.assert_array_equal(G["omega", "T_ext"](1j * w), Gg["v_p", "F_ext"](1j * w))
    # the speed per valve opening in SI from the model's SI matrices, evaluated independently
    A, B, C = grid.A[0, 1], grid.B[0, 1], grid.C[0, 1]
    ref = np.array([C[1] @ np.linalg.solve(1j * wi * np.eye(6) - A, B[:, 0]) for wi in w])
    np.testing.assert_allclose(G["omega", "u_v"](1j * w), ref, rtol=1e-9)
    with pytest.raises(ValueError, match="names = 'rpm'"):
        grid.ss(0, 1, names="rpm")


def test_a_cylinder_keeps_its_names_and_units():
    plant = sd.HydraulicServoPlant()
    lin = sd.linearize(plant, sd.trim(plant, 0.25, p_L=0.0), outputs=("x_p", "p_L"))
    assert not lin.motor
    G = lin.ss(names="motor")
    assert G.input_labels == ["u_v", "F_ext"] and G.output_labels == ["x_p", "p_L"]
    assert G.signal_units["x_p"] == "m" and G.signal_units["F_ext"] == "N"


def test_motor_grid_round_trip_keeps_the_flag(motor, tmp_path):
    _, _, grid = motor
    grid.save_npz(tmp_path / "g.npz")
    back = sd.LinearGrid.load_npz(tmp_path / "g.npz")
    assert back.motor and back.signal_units == grid.signal_units


def test_motor_iosystems_carry_motor_units(motor):
    cfg, plant, grid = motor
    P = plant.to_iosystem(outputs=("x_p", "v_p"))
    assert (P.signal_units["x_p"], P.signal_units["v_p"], P.signal_units["F_ext"]) == ("rad", "rad/s", "N*m")
    from servo_design.stages import schedulable
    gd = schedulable(sd.design_grid(grid, cfg.design_specs(), ["pi"]), grid)
    K = sd.scheduled_iosystem(gd, "pi")
    assert K.signal_units["v_p"] == "rad/s" and K.signal_units["r"] == "rad/s"     # a speed loop's reference


def test_gain_units_are_the_signal_units():
    """Gain units come from linearization.signal_unit: a motor's angle, speed and torque too."""
    from servo_design.results import gain_unit
    assert [gain_unit(k, "x_p") for k in ("Kp", "Ki", "Kd", "K_v_p", "K_x_v", "K_v_v")] == \
        ["1/m", "1/(m s)", "s/m", "1/(m/s)", "-", "s"]
    assert [gain_unit(k, "x_p", True) for k in ("Kp", "K_v_p", "K_F_L")] == ["1/rad", "1/(rad/s)", "1/(N*m)"]
    assert [gain_unit(k, "F_L", True) for k in ("Kp", "Ki", "Kd")] == ["1/(N*m)", "1/(N*m s)", "s/(N*m)"]
    assert gain_unit("Kp", "F_L") == "1/N" and gain_unit("Kp", "unknown") == "1/SI"
