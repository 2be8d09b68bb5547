"""Margins against python-control's ``stability_margins(..., returnall=True)``.

The reference loops are rebuilt here from the linear grid and the controller matrices
alone, with python-control: the plant on scaled states (``grid.scaling.x``), measured
signals picked by state name, the loop ``L = -K_y P`` (continuous) or ``-K_y(z) G_y(z)``
with ``G_y = c2d(P, dt, "zoh")`` (sampled), then ``minreal``.

python-control's conventions, as used here:

- ``returnall=True`` gives every crossing: GM as a *ratio* 1/|L| (converted to dB),
  PM = ``mod(arg L, 360) - 180`` [deg], frequencies in rad/s;
- its "poly" method (continuous loops) counts a phase crossover at w = 0 for a loop with
  an integrator (L(0) is infinite, GM ratio 0); ``epsw`` drops it, as the tool does;
- for these sampled loops of order ~10 with poles near z = 1 the "poly" method and the
  default "frd" grid are numerically off (spurious low-frequency crossings, degrees of
  error), so the sampled reference is python-control's "frd" method on a dense grid,
  ``0 < w < pi / dt``, which is the band the tool searches.
"""
import warnings

import control as ct
import numpy as np
import pytest

from servo_design import margins as mgn
from servo_design.design import DesignSpecs
from servo_design.design.schedule import design_grid
from servo_design.linearization import linearize_grid
from servo_design.plant import HydraulicServoPlant

MEAS = ("x_p", "p_A", "p_B")
#: Without the computation delay: the designs these comparisons were set up on (the delay's own
#: effect on the sampled margins is tested in tests/test_robust_delay.py).
SPECS = DesignSpecs(measured=MEAS, computation_delay=0)
#: Agreement demanded: crossing frequency (relative), phase margin [deg], gain margin [dB].
TOL_F, TOL_PM, TOL_GM = 1e-3, 0.05, 0.02
DEVIATIONS: dict[str, float] = {"f_rel": 0.0, "pm_deg": 0.0, "gm_db": 0.0}


def _reference_loop(grid, i, j, mg, sampled, dt):
    """-K_y P (or -K_y(z) G_y(z)) built with python-control only, minreal'd."""
    sc = np.asarray(grid.scaling.x, float)
    A = grid.A[i, j] * sc[None, :] / sc[:, None]
    B = grid.B[i, j][:, :1] / sc[:, None]
    states = list(grid.states)
    meas = list(mg.inputs[1:])
    C = np.zeros((len(meas), A.shape[0]))
    for k, s in enumerate(meas):
        C[k, states.index(s)] = sc[states.index(s)]
    P = ct.ss(A, B, C, np.zeros((len(meas), 1)))
    if sampled:
        P = ct.c2d(P, dt, "zoh")
        K = ct.ss(mg.Ad[i, j], mg.Bd[i, j][:, 1:], mg.Cd[i, j], mg.Dd[i, j][:, 1:], dt)
    else:
        K = ct.ss(mg.A[i, j], mg.B[i, j][:, 1:], mg.C[i, j], mg.D[i, j][:, 1:])
    L_full = -ct.series(P, K)
    return L_full, ct.minreal(L_full, verbose=False)


def _python_control_margins(L, sampled, dt):
    """(gain crossings [(Hz, PM)], phase crossings [(Hz, GM dB)]) from stability_margins."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if sampled:
            w = np.logspace(-1, np.log10(np.pi / dt), 10001)[:-1]
            gm, pm, _, wpc, wgc, _ = ct.stability_margins(ct.frd(L, w), returnall=True)
        else:
            gm, pm, _, wpc, wgc, _ = ct.stability_margins(L, returnall=True, method="poly", epsw=1e-6)
        gm_db = 20 * np.log10(np.asarray(gm, float))
    gcs = sorted(zip(np.asarray(wgc) / (2 * np.pi), np.asarray(pm, float)))
    pcs = sorted((f, g) for f, g in zip(np.asarray(wpc) / (2 * np.pi), gm_db) if np.isfinite(g))
    return gcs, pcs


def _closed_loop_stable(L_full, sampled):
    poles = ct.poles(ct.feedback(L_full, 1))
    if sampled:
        return bool(np.all(np.abs(poles) < 1 + 1e-9))
    return bool(np.all(poles.real < 1e-9 * np.max(np.abs(poles))))


def _compare(ours, m_ours, ref, stable_ref, stable_ours):
    gcs = [(c.frequency_hz, c.margin) for c in ours if c.type == "gain"]
    pcs = [(c.frequency_hz, c.margin) for c in ours if c.type == "phase"]
    ref_g, ref_p = ref
    assert len(gcs) == len(ref_g), (gcs, ref_g)
    assert len(pcs) == len(ref_p), (pcs, ref_p)
    for (f, p), (fr, pr) in zip(gcs, ref_g):
        DEVIATIONS["f_rel"] = max(DEVIATIONS["f_rel"], abs(f / fr - 1))
        DEVIATIONS["pm_deg"] = max(DEVIATIONS["pm_deg"], abs(p - pr))
        assert f == pytest.approx(fr, rel=TOL_F) and p == pytest.approx(pr, abs=TOL_PM)
    for (f, g), (fr, gr) in zip(pcs, ref_p):
        DEVIATIONS["f_rel"] = max(DEVIATIONS["f_rel"], abs(f / fr - 1))
        DEVIATIONS["gm_db"] = max(DEVIATIONS["gm_db"], abs(g - gr))
        assert f == pytest.approx(fr, rel=TOL_F) and g == pytest.approx(gr, abs=TOL_GM)
    # the reported margins: python-control's selection (smallest |PM|, smallest |GM_dB|, signed)
    if ref_g:
        f_sel, pm_sel = min(ref_g, key=lambda c: abs(c[1]))
        assert m_ours["pm"] == pytest.approx(pm_sel, abs=TOL_PM)
        assert m_ours["wc"] / (2 * np.pi) == pytest.approx(f_sel, rel=TOL_F)
    if ref_p:
        f_sel, gm_sel = min(ref_p, key=lambda c: abs(c[1]))
        assert m_ours["gm"] == pytest.approx(gm_sel, abs=TOL_GM)
        assert m_ours["wpc"] / (2 * np.pi) == pytest.approx(f_sel, rel=TOL_F)
    assert stable_ours == stable_ref


@pytest.fixture(scope="module")
def grid_design():
    plant = HydraulicServoPlant()
    s = plant.cylinder.stroke
    grid = linearize_grid(plant, np.linspace(0.05 * s, 0.95 * s, 5), load_pressures=[-6e6, -2e6, 2e6, 6e6])
    return grid, design_grid(grid, SPECS, methods=("pid", "lqi"))


@pytest.mark.parametrize("sampled", [False, True], ids=["continuous", "sampled"])
def test_crossings_match_python_control_on_20_points(grid_design, sampled):
    grid, gd = grid_design
    dt = SPECS.sample_time
    DEVIATIONS.update(f_rel=0.0, pm_deg=0.0, gm_db=0.0)
    n1, n2 = grid.A.shape[:2]
    assert n1 * n2 >= 20
    n_multi = 0
    for method in ("pid", "lqi"):
        mg = gd[method]
        cr = mg.crossings_discrete if sampled else mg.crossings
        m = mg.margins_discrete if sampled else mg.margins
        for i in range(n1):
            for j in range(n2):
                L_full, L = _reference_loop(grid, i, j, mg, sampled, dt)
                ref = _python_control_margins(L, sampled, dt)
                n_multi += len(ref[0]) > 1
                _compare(cr[i][j], {k: float(v[i, j]) for k, v in m.items()}, ref,
                         _closed_loop_stable(L_full, sampled), bool(m["stable"][i, j]))
    print(f"\nmax deviation from stability_margins ({'sampled' if sampled else 'continuous'}): "
          f"frequency {DEVIATIONS['f_rel']:.2e} (relative), PM {DEVIATIONS['pm_deg']:.2e} deg, "
          f"GM {DEVIATIONS['gm_db']:.2e} dB; {n_multi} loops with several gain crossovers")


def test_industrial_pid_point0_three_crossings():
    """The main example's PID at grid point 0 crosses 0 dB three times (the pressure feedback
    damps the hydraulic mode): python-control gives PM 81.1, -75.7, 107.3 deg and GM 12.03,
    21.36 dB on the sampled loop; the reported PM is the signed -75.7 at 40.2 Hz."""
    from pathlib import Path

    from servo_design.config import load_config
    cfg = load_config(Path(__file__).resolve().parents[1] / "configs" / "industrial-63-36.yaml")
    plant = cfg.build_plant()
    import dataclasses
    specs = dataclasses.replace(cfg.design_specs(), computation_delay=0)     # the case as reported, no delay
    pos = np.asarray(cfg.grid_positions, float)[:1]
    loads = np.asarray(cfg.grid_load_pressures, float)[:1]
    grid = linearize_grid(plant, pos, load_pressures=loads)
    mg = design_grid(grid, specs, methods=("pid",))["pid"]
    L_full, L = _reference_loop(grid, 0, 0, mg, True, specs.sample_time)
    ref = _python_control_margins(L, True, specs.sample_time)
    assert [round(f, 1) for f, _ in ref[0]] == pytest.approx([6.4, 40.2, 44.0], abs=0.1)
    _compare(mg.crossings_discrete[0][0], {k: float(v[0, 0]) for k, v in mg.margins_discrete.items()}, ref,
             _closed_loop_stable(L_full, True), bool(mg.margins_discrete["stable"][0, 0]))
    assert mg.margins_discrete["pm"][0, 0] < 0 < mg.margins_discrete["gm"][0, 0]
    L_full_c, L_c = _reference_loop(grid, 0, 0, mg, False, specs.sample_time)
    _compare(mg.crossings[0][0], {k: float(v[0, 0]) for k, v in mg.margins.items()},
             _python_control_margins(L_c, False, specs.sample_time), _closed_loop_stable(L_full_c, False),
             bool(mg.margins["stable"][0, 0]))


def test_selection_keeps_sign_and_pairs_frequency():
    """Smallest |PM| with its own crossing (the pairing bug kept wc from another one)."""
    cr = [mgn.Crossing("gain", 4.0, 157.0), mgn.Crossing("gain", 30.1, -113.0), mgn.Crossing("gain", 59.5, 72.6),
          mgn.Crossing("phase", 20.0, -8.0), mgn.Crossing("phase", 90.0, 7.5)]
    m = mgn.select(cr)
    assert m["pm"] == 72.6 and m["wc"] == pytest.approx(2 * np.pi * 59.5)
    assert m["gm"] == 7.5 and m["wpc"] == pytest.approx(2 * np.pi * 90.0)
    assert m["gm_up"] == 7.5 and m["gm_low"] == -8.0
    assert m["wc_low"] == pytest.approx(2 * np.pi * 4.0)


def test_phase_margin_wrap_is_python_controls():
    # python-control: PM = remainder(angle(L, deg), 360) - 180, in [-180, 180)
    L = np.exp(1j * np.radians([-120.0, 60.0, 0.0, -180.0 + 1e-9, 179.0]))
    want = np.remainder(np.angle(L, deg=True), 360.0) - 180.0
    assert np.allclose(mgn.phase_margin_deg(L), want)
    assert np.all((mgn.phase_margin_deg(L) >= -180) & (mgn.phase_margin_deg(L) < 180))


def test_failed_spec_text_never_rounds_to_a_pass():
    from servo_design.design.specs import shown
    assert shown(0.3041, ">", 0.3, "s") == "0.304 s > 0.300 s"
    assert shown(0.30001, ">", 0.3, "s") == "0.30001 s > 0.30000 s"
    assert shown(59.96, "<", 60.0, "deg") == "59.96 deg < 60.00 deg"
    assert shown(5.2, ">", 5.0, "%") == "5.20 % > 5.00 %"
    for v, lim in ((0.3000004, 0.3), (59.999999, 60.0), (2.0000001, 2.0)):
        a, _, b = shown(v, ">", lim).partition(" > ")
        assert a != b and float(a) != float(b)


def test_verdict_is_strict_on_signed_margins():
    from servo_design.design.specs import margin_failures
    s = DesignSpecs(phase_margin=60.0, gain_margin=6.0, sensitivity_peak=2.0)
    assert margin_failures(-60.0, -6.0, 2.0, s) == []               # |PM|, |GM| on the boundary: met
    assert margin_failures(75.7, 12.0, 1.5, s) == []
    f = margin_failures(-59.999, 12.0, 1.5, s)
    assert len(f) == 1 and "59.999 deg < 60.000 deg" in f[0] and "PM -60.00" not in f[0]
    assert len(margin_failures(61.0, 5.9999, 1.5, s)) == 1
    assert len(margin_failures(61.0, 7.0, 2.0 + 1e-12, s)) == 1       # no hidden (1 + 1e-9) on Ms
    assert len(margin_failures(float("nan"), 7.0, 1.5, s)) == 1
