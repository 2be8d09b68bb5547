"""Smooth gain schedules: the neighbour-aware pick, reproducing one point alone, no sign changes."""
from pathlib import Path

import numpy as np
import pytest

from servo_design.config import load_config
from servo_design.design import smoothing as sm
from servo_design.design.schedule import TUNING_KNOBS, design_grid, design_point
from servo_design.linearization import linearize_grid

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


# --- the pick rule on hand-made candidates (independent of any design) ----------------------
def test_pick_point_keeps_the_best_tier_over_smoothness():
    # candidate 0 matches the neighbour exactly but fails the step (tier 1); 1 passes (tier 0)
    k = sm.pick_point([1, 0], {"Ki": [20.0, 45.0]}, [{"Ki": 20.0}])
    assert k == 1


def test_pick_point_avoids_a_sign_change_when_a_candidate_can():
    # same tier: candidate 0 is closer (|-1 - 2| = 3 < |30 - 2|) but flips the sign
    assert sm.pick_point([0, 0], {"K": [-1.0, 30.0]}, [{"K": 2.0}]) == 1
    # ...unless every candidate of the tier flips: then the closer one
    assert sm.pick_point([0, 0], {"K": [-1.0, -30.0]}, [{"K": 2.0}]) == 0


def test_pick_point_ignores_signs_of_negligible_gains():
    # -1e-4 is below 1e-3 of the largest |value| (30): no sign, so the closer candidate wins
    assert sm.pick_point([0, 0], {"K": [-1e-4, 30.0]}, [{"K": 1e-4}, {"K": 2.0}]) == 0


def test_pick_point_least_change_then_order():
    assert sm.pick_point([0, 0, 0], {"Ki": [40.0, 22.0, 21.0]}, [{"Ki": 21.0}, {"Ki": 23.0}]) == 1
    assert sm.pick_point([0, 0], {"Ki": [5.0, 5.0]}, []) == 0


def test_smooth_pick_removes_a_zig_zag():
    # 1 x 5 grid; candidate 0 (Ki 20) passes everywhere, candidate 1 (Ki 45) too, except at the
    # ends; the first-passing rule (candidate 1 first) would zig-zag, the smooth pick does not
    tier = np.array([[0, 0, 0, 0, 0], [3, 0, 3, 0, 3]])
    gains = {0: {"Ki": np.full(5, 20.0)}, 1: {"Ki": np.full(5, 45.0)}}
    pick = sm.smooth_pick(tier, lambda k: gains[k], (1, 5), order=[1, 0])
    assert pick.tolist() == [0, 0, 0, 0, 0]


def test_gain_jumps_and_sign_changes_closed_form():
    g = {"Ki": np.array([[20.0, 40.0], [25.0, 30.0]]), "K": np.array([[1.0, -2.0], [1e-4, 3.0]]),
         "zero": np.zeros((2, 2))}
    j = sm.gain_jumps(g)
    assert j["Ki"] == pytest.approx(20.0 / 40.0)           # 20 -> 40 across the first row
    assert j["K"] == pytest.approx(5.0 / 3.0)              # -2 -> 3 down the second column
    assert j["zero"] == 0.0
    s = sm.sign_changes(g)
    assert s["Ki"] == [] and s["zero"] == []
    # 1e-4 < 1e-3 * 3 is ignored: only (0,0)-(0,1) and (0,1)-(1,1) change sign
    assert sorted(s["K"]) == [((0, 0), (0, 1)), ((0, 1), (1, 1))]


# --- the bundled examples ----------------------------------------------------------------------
def _grid(name):
    cfg = load_config(CONFIGS / f"{name}.yaml")
    plant = cfg.build_plant()
    from servo_design.stages import grid_axes
    positions, load_axis, loads = grid_axes(cfg)
    kw = {"load_pressures": loads} if load_axis == "p_L" else {"load_forces": loads}
    return cfg, linearize_grid(plant, positions, outputs=("x_p",), **kw)


@pytest.fixture(scope="module")
def main_example():
    cfg, lin = _grid("industrial-63-36")
    return cfg, lin, design_grid(lin, cfg.design_specs(), list(dict.fromkeys(list(cfg.controllers) + ALONE)))


#: Methods designed point by point against the grid in the main example (LQI is not enabled
#: there, but its per-point door must still agree; pole placement is left out for time).
ALONE = ["pid", "lqi"]


# about 25 s: the main example's designs, then three points of each method designed alone
def test_one_point_alone_equals_the_grid_design(main_example):
    cfg, lin, gd = main_example
    specs = cfg.design_specs()
    for method in ALONE:
        mg = gd[method]
        for i, j in ((0, 0), (2, 1), (4, 2)):
            one = design_point(lin, i, j, specs, method, neighbours=mg.neighbour_gains(i, j))
            for k, v in mg.gains.items():
                assert one.gains[k][0, 0] == pytest.approx(v[i, j], rel=1e-9, abs=1e-300), (method, (i, j), k)
            for M in ("Ad", "Bd", "Cd", "Dd"):
                a, b = getattr(one, M)[0, 0], getattr(mg, M)[i, j]
                assert np.allclose(a, b, rtol=1e-7, atol=1e-9 * np.max(np.abs(b))), (method, (i, j), M)
            assert one.meets_specs[0, 0] == mg.meets_specs[i, j]


def test_main_example_reports_gain_jumps(main_example):
    cfg, lin, gd = main_example
    for method in cfg.controllers:
        jumps = gd[method].gain_jumps
        gains = {k: v for k, v in gd[method].gains.items() if k not in TUNING_KNOBS}
        assert set(jumps) == set(gains)
        for k, v in gains.items():     # independent: the largest neighbour step over the largest |value|
            top = np.max(np.abs(v))
            steps = np.concatenate([np.abs(np.diff(v, axis=0)).ravel(), np.abs(np.diff(v, axis=1)).ravel()])
            assert jumps[k] == pytest.approx(steps.max() / top if top > 0 else 0.0)


# about 40 s over all bundled examples (designs only, no nonlinear runs); the sweep examples are left
# out: their system is industrial-63-36's key for key (tests/test_sweep_examples.py checks it)
@pytest.mark.parametrize("name", sorted(p.stem for p in CONFIGS.glob("*.yaml") if "\nsweep:" not in p.read_text()))
def test_no_gain_changes_sign_between_neighbours(name, main_example):
    if name == "industrial-63-36":
        cfg, lin, gd = main_example
    else:
        cfg, lin = _grid(name)
        gd = design_grid(lin, cfg.design_specs(), list(cfg.controllers))
    for method in cfg.controllers:
        gains = {k: v for k, v in gd[method].gains.items() if k not in TUNING_KNOBS}
        top = {k: np.max(np.abs(v)) for k, v in gains.items()}
        for k, v in gains.items():     # written out here rather than through smoothing.sign_changes
            s = np.where(np.abs(v) < 1e-3 * top[k], 0.0, np.sign(v))
            flips = np.sum(s[1:, :] * s[:-1, :] < 0) + np.sum(s[:, 1:] * s[:, :-1] < 0)
            assert flips == 0, (name, method, k, np.round(v, 6).tolist())


def test_closest_tiers_prefers_the_smallest_relative_miss():
    """Where no candidate meets everything, the one closest to the specs wins: a loop 20 % short of
    its bandwidth (miss 0.2) beats one overshooting four times the limit (miss 3.0), though the latter
    meets the bandwidth; a candidate missing a margin comes last, whatever its step; one meeting
    everything first."""
    from servo_design.design.smoothing import closest_tiers
    ok = np.array([[True], [True], [False], [True]])
    full = np.array([[False], [False], [False], [True]])
    pm = np.array([[70.0], [65.0], [89.0], [61.0]])
    miss = np.array([[0.2], [3.0], [np.inf], [0.0]])
    tier, score = closest_tiers(ok, full, pm, miss)
    order = sorted(range(4), key=lambda k: (tier[k, 0], score[k, 0]))
    assert order == [3, 0, 1, 2]
    tier, score = closest_tiers(ok[:3], full[:3], pm[:3], miss[:3])
    assert min(range(3), key=lambda k: (tier[k, 0], score[k, 0])) == 0
