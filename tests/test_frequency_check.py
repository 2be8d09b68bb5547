"""The sinestream check of the linearization against the nonlinear plant (analysis.frequency_check).

Independent references: a plant whose nonlinear model is linear for small signals (no Coulomb or
Stribeck friction, a valve command well inside the spool's underlap, where both metering edges
act linearly) must match its own linearization; and a linear model deliberately made wrong by a
known factor must show exactly that factor as the deviation, and be flagged.
"""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

import servo_design as sd
from servo_design.analysis.frequency_check import FLAG_DB, N_FREQUENCIES, check_text, frequency_check, sinestream
from servo_design.analysis.loops import design_at
from servo_design.stages import design_points, grid_axes, point_entries, trim_and_linearize

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def linear_axis():
    """The main example's axis on one grid point, friction viscous only, underlap 2 %."""
    raw = yaml.safe_load((ROOT / "configs" / "industrial-63-36.yaml").read_text())
    raw["friction"] = {"viscous": "2000 N*s/m", "coulomb": "0 N", "static": "0 N",
                       "stribeck_velocity": "10 mm/s"}
    raw["valve"]["lap"] = "-2 %"
    raw["operating_grid"] = {"positions": ["250 mm"], "load_pressures": ["20 bar"]}
    cfg = sd.parse_config(raw)
    plant = cfg.build_plant()
    positions, axis, loads = grid_axes(cfg)
    lin = trim_and_linearize(plant, positions, loads, axis)
    specs = cfg.design_specs()
    gd = design_points(lin, specs, "pid")
    p = point_entries(plant, lin, {"pid": gd}, ["pid"], axis)[0]
    return plant, lin, p, design_at(gd, (0, 0), "pid").controller


def test_sinestream_whole_periods_below_half_f_h():
    f, n = sinestream(42.0, 1e-3)
    assert np.all(f <= 0.5 * 42.0) and np.all(f >= 0.05 * 42.0 * 0.9)
    assert np.allclose(f * n * 1e-3, 1.0) and 8 <= f.size <= N_FREQUENCIES


def test_linear_plant_matches_its_linearization(linear_axis):
    plant, lin, p, ctrl = linear_axis
    fc = frequency_check(plant, lin, p, ctrl, "x_p", amplitude=0.002)
    assert abs(fc.max_db) < 0.1 and abs(fc.max_deg) < 1.0, fc.as_dict()
    assert not fc.flagged and check_text(fc, "point 0") is None
    assert fc.frequencies_hz.max() <= 0.5 * p.natural_frequency_hz


def test_given_trim_is_the_simulators(linear_axis):
    """The workflow hands the grid's trim (x0) to the check instead of trimming again: the same run."""
    plant, lin, p, ctrl = linear_axis
    a = frequency_check(plant, lin, p, ctrl, "x_p", amplitude=0.002)
    b = frequency_check(plant, lin, p, ctrl, "x_p", amplitude=0.002, x0=lin.ops.x[tuple(p.grid_index)])
    assert b.as_dict() == a.as_dict()


def test_wrong_linear_model_is_flagged(linear_axis):
    plant, lin, p, ctrl = linear_axis
    wrong = copy.deepcopy(lin)
    wrong.B[..., 0] *= 1.25                      # a flow gain 25 % too high: -1.94 dB seen from the plant
    fc = frequency_check(plant, wrong, p, ctrl, "x_p", amplitude=0.002)
    assert fc.flagged and fc.max_db < -FLAG_DB
    assert fc.max_db == pytest.approx(-20 * np.log10(1.25), abs=0.1)
    text = check_text(fc, "point 0 (x_p = 250 mm)")
    assert text.startswith("Linearization check at point 0") and "dB" in text
