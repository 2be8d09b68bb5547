"""The public API: docs/api.md runs as written, and the scaled models give true margins.

Every ```python block of docs/api.md is executed in order in one namespace, from
the repository root's configs, in a temporary working folder (budget ~30 s).
"""
from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
API_DOC = ROOT / "docs" / "api.md"


def _blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def test_api_doc_blocks_run(tmp_path, monkeypatch):
    blocks = _blocks(API_DOC.read_text(encoding="utf-8"))
    assert len(blocks) >= 8
    (tmp_path / "configs").symlink_to(ROOT / "configs")
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    for k, code in enumerate(blocks):
        try:
            exec(compile(code, f"docs/api.md block {k + 1}", "exec"), ns)
        except Exception as e:  # noqa: BLE001 - name the block that failed
            pytest.fail(f"docs/api.md block {k + 1} failed: {type(e).__name__}: {e}\n{code}")
    assert (tmp_path / "step.png").stat().st_size > 1000 and (tmp_path / "bode.png").stat().st_size > 1000
    assert (tmp_path / "reports" / "api-example" / "report.html").is_file()


def test_every_public_name_resolves():
    import servo_design as sd
    for name in sd.__all__:
        assert getattr(sd, name) is not None, name
    with pytest.raises(AttributeError):
        sd.no_such_stage      # noqa: B018
    # the stages are functions, not the submodules they live in
    import servo_design.linearization  # noqa: F401
    import servo_design.sim.closed_loop  # noqa: F401
    assert callable(sd.linearize) and callable(sd.simulate) and callable(sd.compute)


def _dense_margins(A, B, C, kp, w):
    """Gain and phase margin of ``kp * C (jw - A)^-1 B`` by a dense sweep in SI (an independent reference)."""
    g = kp * np.array([C @ np.linalg.solve(1j * wi * np.eye(A.shape[0]) - A, B) for wi in w]).ravel()
    mag, ph = np.abs(g), np.unwrap(np.angle(g))
    k = np.where(np.diff(np.sign(mag - 1.0)))[0][0]                 # first gain crossover
    t = (0 - np.log(mag[k])) / (np.log(mag[k + 1]) - np.log(mag[k]))
    wc = w[k] * (w[k + 1] / w[k]) ** t
    pm = 180.0 + np.degrees(ph[k] + t * (ph[k + 1] - ph[k]))
    m = np.where(np.diff(np.sign(ph + np.pi)))[0][0]                # first phase crossover
    s = (-np.pi - ph[m]) / (ph[m + 1] - ph[m])
    gm = 1.0 / np.exp(np.log(mag[m]) + s * (np.log(mag[m + 1]) - np.log(mag[m])))
    return gm, pm, wc


@pytest.mark.parametrize("i, j", [(0, 0), (1, 1), (2, 2)])
def test_margin_on_the_state_scaled_model_is_right(i, j):
    """``ct.margin`` on a P loop closed on ``LinearGrid.ss(i, j, scaled=True)`` matches a dense SI sweep."""
    import control as ct
    import servo_design as sd
    plant = sd.HydraulicServoPlant()
    grid = sd.linearize_grid(plant, [0.1, 0.25, 0.4], load_pressures=[-40e5, 0.0, 60e5],
                             outputs=("x_p", "p_A", "p_B"))
    G = grid.ss(i, j, scaled=True)
    assert G.input_labels == ["u_v", "F_ext"] and G.output_labels == ["x_p", "p_A", "p_B"]
    kp = 3.0
    gm, pm, wpc, wgc = ct.margin(kp * G["x_p", "u_v"])
    w = np.logspace(0, 4, 40000)
    gm_ref, pm_ref, wc_ref = _dense_margins(grid.A[i, j], grid.B[i, j][:, 0], grid.C[i, j][0], kp, w)
    assert gm == pytest.approx(gm_ref, rel=2e-3)
    assert pm == pytest.approx(pm_ref, abs=0.05)
    assert wgc == pytest.approx(wc_ref, rel=1e-3)
    # the same transfer function as the SI realization, evaluated directly
    g_si = grid.model(i, j).response([wgc])[0]
    assert abs(kp * g_si) == pytest.approx(1.0, rel=1e-6)


def test_classic_single_model_designs_point_to_design_point():
    # one design, whichever door: the run's design at a point is design_point (equal to the grid's
    # design there: tests/test_design_smoothing.py); the classic single-model doors warn and say so
    import control as ct

    import servo_design as sd
    from servo_design.design import pid, statefeedback
    assert sd.design_pid.__wrapped__ is pid.design_pid and sd.design_lqi.__wrapped__ is statefeedback.design_lqi
    assert sd.design_point.__module__ == "servo_design.design.schedule"
    # a bare plant u_v -> x_p: an integrator behind a 50 Hz second-order valve (cheap to tune)
    w = 2 * np.pi * 50.0
    plant = ct.tf([0.5 * w ** 2], [1.0, 1.4 * w, w ** 2, 0.0])
    with pytest.warns(DeprecationWarning, match=r"design_point\(grid, i, j, specs, 'pid'"):
        d = sd.design_pid(ct.ss(plant), sd.DesignSpecs())
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        same = pid.design_pid(ct.ss(plant), sd.DesignSpecs())      # the implementation itself: no warning
    assert d.gains == same.gains
    with pytest.warns(DeprecationWarning, match=r"design_point\(grid, i, j, specs, 'lqi'"):
        with pytest.raises(Exception):
            sd.design_lqi(None)
    assert sd.design_pid.__doc__.startswith("Deprecated: use design_point(")

