"""Sweep layer: spec parsing, variant expansion, seeding and executors."""
from __future__ import annotations

import json

import numpy as np
import pytest

from servo_design.config import ConfigError
from servo_design.sweep import (Distribution, Variant, make_variants, mc_statistics, parse_sweep, pick_best,
                                run_tasks, set_path)

BASE = {"name": "t", "supply": {"pressure": "210 bar"}, "load": {"mass": "500 kg"}}


def probe(v: Variant) -> dict:
    """A deterministic task that depends on the variant's seed and overrides only."""
    rng = np.random.default_rng(v.seed)
    return {"index": v.index, "key": v.key, "ok": True, "draw": float(rng.normal()),
            "mass": float(v.overrides.get("load.mass", 0.0))}


def test_study_grid_expands_cartesian_product_with_units():
    spec = parse_sweep({"study": {"parameters": {"supply.pressure": ["160 bar", "210 bar"],
                                                 "load.mass": {"start": "100 kg", "stop": "300 kg", "num": 3}}}},
                       BASE)
    vs = make_variants(spec, BASE)
    assert len(vs) == 6
    assert vs[0].raw["supply"]["pressure"] == "160 bar"
    assert BASE["supply"]["pressure"] == "210 bar"          # base untouched
    masses = sorted({v.raw["load"]["mass"] for v in vs})
    assert masses == ["100.0 kilogram", "200.0 kilogram", "300.0 kilogram"]
    assert len({v.key for v in vs}) == 6


def test_zip_mode_needs_equal_lengths():
    with pytest.raises(ConfigError, match="unequal length"):
        parse_sweep({"study": {"mode": "zip", "parameters": {"supply.pressure": ["1 bar"],
                                                             "load.mass": ["1 kg", "2 kg"]}}}, BASE)


@pytest.mark.parametrize("section, message", [
    ({"studdy": {}}, "sweep.studdy: unknown key (did you mean 'study'?)"),
    ({"monte_carlo": {"samples": 0, "parameters": {"load.mass": {"distribution": "normal", "mean": 1, "std": 1}}}},
     "sweep.monte_carlo.samples: 0, expected an integer 1 ... 100000"),
    ({"monte_carlo": {"parameters": {"load.mass": {"distribution": "gamma"}}}},
     "sweep.monte_carlo.parameters.load.mass.distribution: 'gamma', expected one of normal, uniform, lognormal"),
    ({"monte_carlo": {"parameters": {"load.mass": {"distribution": "normal", "mean": "500 bar", "std": 1}}}},
     "sweep.monte_carlo.parameters.load.mass.mean: '500 bar' has unit bar"),
    ({"monte_carlo": {"parameters": {"load.mass": {"distribution": "normal", "mean": 1}}}},
     "sweep.monte_carlo.parameters.load.mass.std: missing"),
    ({"monte_carlo": {"parameters": {"load.colour": {"distribution": "normal", "mean": 1, "std": 1}}}},
     "sweep.monte_carlo.parameters.load.colour: unknown key path (did you mean 'load.force'?)"),
    ({"monte_carlo": {"parameters": {"design.loop": {"distribution": "normal", "mean": 1, "std": 1}}}},
     "sweep.monte_carlo.parameters.design.loop: not a numeric model parameter"),
    ({"study": {"parameters": {"supply.presure": ["100 bar"]}}},
     "sweep.study.parameters.supply.presure: unknown key path (did you mean 'supply.pressure'?)"),
    ({"study": {"parameters": {"supply.pressure": []}}},
     "sweep.study.parameters.supply.pressure: empty list, expected at least one value"),
    ({"monte_carlo": {"parameters": {"load.mass": {"distribution": "normal", "mean": "500 kg", "std": "-1 kg"}}}},
     "sweep.monte_carlo.parameters.load.mass.std: -1, expected >= 0"),
    ({"objective": {"maximise": "x"}, "study": {"parameters": {"load.mass": [1]}}}, "sweep.objective:"),
])
def test_bad_sweep_sections_name_the_path(section, message):
    with pytest.raises(ConfigError) as e:
        parse_sweep(section, BASE)
    assert str(e.value).startswith(message)


def test_truncated_normal_respects_bounds_and_moments():
    d = Distribution("load.mass", "normal", 500.0, 50.0, low=450.0, high=np.inf)
    x = d.sample(np.random.default_rng(1), 20000)
    assert x.min() >= 450.0
    # mean of a normal truncated at -1 sigma: mu + sigma * phi(-1) / (1 - Phi(-1)) = 500 + 50 * 0.2876
    assert abs(x.mean() - (500.0 + 50.0 * 0.24197 / 0.84134)) < 1.0


def test_lognormal_median():
    d = Distribution("valve.natural_frequency", "lognormal", 80.0, 0.2)
    x = d.sample(np.random.default_rng(2), 20001)
    assert abs(np.median(x) / 80.0 - 1.0) < 0.01


def _mc_spec(n=6, seed=7):
    return parse_sweep({"monte_carlo": {"samples": n, "seed": seed, "parameters": {
        "load.mass": {"distribution": "uniform", "low": "400 kg", "high": "600 kg"}}}}, BASE)


def test_monte_carlo_is_seeded_and_every_sample_has_its_own_seed():
    a = make_variants(_mc_spec(), BASE)
    b = make_variants(_mc_spec(), BASE)
    assert [v.overrides for v in a] == [v.overrides for v in b]
    assert len({v.seed for v in a}) == len(a)
    c = make_variants(_mc_spec(seed=8), BASE)
    assert [v.overrides for v in a] != [v.overrides for v in c]
    assert all(400.0 <= v.raw["load"]["mass"] <= 600.0 for v in a)


def test_executors_give_identical_rows():
    """serial, processes and Dask give the same rows; Dask does not merge equal-argument tasks."""
    vs = make_variants(_mc_spec(n=4), BASE)
    # two variants with identical content but different index must both run
    vs.append(Variant(len(vs), vs[0].kind, vs[0].overrides, vs[0].raw, vs[0].seed))
    serial = run_tasks(probe, vs, executor="serial")
    procs = run_tasks(probe, vs, executor="processes", workers=2)
    dask = run_tasks(probe, vs, executor="dask", workers=2)
    dump = lambda rows: json.dumps(rows, sort_keys=True)
    assert dump(serial) == dump(procs) == dump(dask)
    assert len(dask) == len(vs)
    assert serial[-1]["draw"] == serial[0]["draw"] and serial[-1]["index"] != serial[0]["index"]


def test_pick_best_respects_constraint_and_sense():
    rows = [{"index": 0, "ok": True, "m": 3.0, "all_specs_met": False},
            {"index": 1, "ok": True, "m": 2.0, "all_specs_met": True},
            {"index": 2, "ok": True, "m": 1.0, "all_specs_met": True},
            {"index": 3, "ok": False, "m": 9.0, "all_specs_met": True}]
    assert pick_best(rows, ("maximize", "m"), "all_specs")["index"] == 1
    assert pick_best(rows, ("maximize", "m"), "none")["index"] == 0
    assert pick_best(rows, ("minimize", "m"), "all_specs")["index"] == 2
    assert pick_best(rows[:1], ("maximize", "m"), "all_specs") is None


def test_mc_statistics_probability():
    rows = [{"index": i, "ok": True, "pid.phase_margin.met": i % 4 != 0, "x": float(i)} for i in range(8)]
    s = mc_statistics(rows)
    assert s["probability"]["pid.phase_margin.met"] == 0.75
    assert s["quantiles"]["x"]["median"] == 3.5


def test_set_path_creates_sections():
    d = {}
    set_path(d, "verification.sensor.seed", 3)
    assert d == {"verification": {"sensor": {"seed": 3}}}


# ---------------------------------------------------------------------------
# End to end on a tiny config (one grid point, one controller)
# ---------------------------------------------------------------------------
from pathlib import Path  # noqa: E402

import yaml  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _tiny(tmp_path, sweep: dict) -> Path:
    cfg = yaml.safe_load((ROOT / "configs" / "industrial-63-36.yaml").read_text())
    cfg["operating_grid"] = {"positions": ["250 mm"], "load_pressures": ["0 bar"]}
    cfg["design"]["controllers"] = ["pid"]
    cfg["verification"] = {"scenarios": [{"type": "step", "size": "5 mm"}]}
    cfg["report"] = {"formats": ["html"], "detail_points": "none"}
    cfg["sweep"] = sweep
    p = tmp_path / "sweep.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


def test_study_end_to_end_names_the_best_variant(tmp_path):
    from servo_design.sweep import run_sweep
    p = _tiny(tmp_path, {"study": {"parameters": {"supply.pressure": ["100 bar", "210 bar"]}},
                         "objective": {"maximize": "omega_h_min_hz", "subject_to": "none"}})
    res = run_sweep(p, executor="serial", out=tmp_path / "out", progress=False, formats=("html",))
    rows = res.rows
    assert [r["supply.pressure"] for r in rows] == [1.0e7, 2.1e7]
    # omega_h grows with supply pressure through Lee's E'(p): the higher pressure wins
    assert rows[1]["omega_h_min_hz"] > rows[0]["omega_h_min_hz"]
    assert res.best["index"] == 1
    out = tmp_path / "out"
    assert {"sweep.csv", "sweep.json", "sweep_report.html"} <= {f.name for f in out.iterdir()}
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["best"]["index"] == 1 and doc["provenance"]["config_sha256"]


def test_monte_carlo_identical_on_all_three_executors(tmp_path):
    from servo_design.sweep import run_sweep
    p = _tiny(tmp_path, {"monte_carlo": {"samples": 2, "seed": 3, "parameters": {
        "load.mass": {"distribution": "normal", "mean": "500 kg", "std": "50 kg", "low": "300 kg"}}}})
    a = run_sweep(p, executor="serial", out=tmp_path / "a", progress=False, formats=("html",))
    b = run_sweep(p, executor="dask", workers=2, out=tmp_path / "b", progress=False, formats=("html",))
    run_sweep(p, executor="processes", workers=2, out=tmp_path / "p", progress=False, formats=("html",))
    ja = json.loads((tmp_path / "a" / "sweep.json").read_text())
    jb = json.loads((tmp_path / "b" / "sweep.json").read_text())
    jp = json.loads((tmp_path / "p" / "sweep.json").read_text())
    assert ja["rows"] == jb["rows"] == jp["rows"] and ja["statistics"] == jb["statistics"] == jp["statistics"]
    # the tables themselves, byte for byte
    assert (tmp_path / "a" / "sweep.csv").read_bytes() == (tmp_path / "b" / "sweep.csv").read_bytes() \
        == (tmp_path / "p" / "sweep.csv").read_bytes()
    assert all(r["ok"] for r in a.rows), [r["error"] for r in a.rows]
    assert 0.0 <= a.stats["probability"]["all_specs_met"] <= 1.0
    # resume: nothing is recomputed, same rows
    c = run_sweep(p, executor="serial", out=tmp_path / "a", resume=True, progress=False, formats=("html",))
    assert json.dumps(c.rows, sort_keys=True) == json.dumps(a.rows, sort_keys=True)


def test_dask_with_a_running_scheduler_address():
    """--scheduler tcp://... : tasks go to an existing scheduler (here one started on loopback)."""
    from dask.distributed import LocalCluster
    vs = make_variants(_mc_spec(n=3), BASE)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=40) as cluster:
        rows = run_tasks(probe, vs, executor="dask", scheduler=cluster.scheduler_address)
    assert json.dumps(rows, sort_keys=True) == json.dumps(run_tasks(probe, vs, executor="serial"), sort_keys=True)


def test_zero_spread_monte_carlo_reproduces_the_nominal_design(tmp_path):
    """Samples equal to the nominal plant give exactly the nominal design's check, and its margins
    agree with the design layer's own analysis of the same loops."""
    from servo_design.config import load_config
    from servo_design.robustness import evaluate_fixed_design, nominal_design
    from servo_design.sweep import run_sweep
    from servo_design.workflow import compute
    p = _tiny(tmp_path, {"monte_carlo": {"samples": 2, "seed": 1, "parameters": {
        "load.mass": {"distribution": "normal", "mean": "500 kg", "std": "0 kg"},
        "friction.coulomb": {"distribution": "uniform", "low": "300 N", "high": "300 N"}}}})
    res = run_sweep(p, executor="serial", out=tmp_path / "mc", progress=False, formats=("html",))
    raw = yaml.safe_load(p.read_text())
    raw.pop("sweep")
    q = tmp_path / "nominal.yaml"
    q.write_text(yaml.safe_dump(raw))
    cfg = load_config(q)
    ref = evaluate_fixed_design(cfg, nominal_design(cfg))
    for row in res.rows:
        assert row["load.mass"] == 500.0 and row["friction.coulomb"] == 300.0
        for k, v in ref.items():
            if isinstance(v, float) and not np.isfinite(v):      # NaN or inf (did not settle) in, null out
                assert row[k] is None
            else:
                assert row[k] == v, k
    # the fixed-design check of the nominal plant agrees with the design layer's margins at that
    # point (those come from its batched search on a lean frequency grid: within 1 deg / 0.3 dB)
    run = compute(cfg)
    d = run.points[0].designs["pid"]
    assert ref["pid.phase_margin.worst"] == pytest.approx(d.phase_margin_deg, abs=1.0)
    assert ref["pid.gain_margin.worst"] == pytest.approx(d.gain_margin_db, abs=0.3)


def test_killed_sweep_resumes_without_recomputing(tmp_path):
    """SIGKILL a sweep partway; --resume finishes it with the same table and keeps the finished tasks."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from servo_design.sweep import task_store
    p = _tiny(tmp_path, {"study": {"parameters": {"load.mass": ["300 kg", "400 kg", "500 kg", "600 kg",
                                                                "700 kg", "800 kg"]}}})
    out = tmp_path / "killed"
    store = task_store(out)
    cmd = [sys.executable, "-m", "servo_design.cli", "sweep", str(p), "--executor", "serial", "--out", str(out),
           "--quiet", "--formats", "html"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    t0 = time.time()
    while time.time() - t0 < 120 and len(list(store.glob("*.json"))) < 2 and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = {f.name: (f.stat().st_mtime_ns, f.read_text()) for f in store.glob("*.json")}
    assert 2 <= len(before) < 6, "the sweep must be killed partway"
    assert not out.exists()                             # no half-written output folder

    rc = subprocess.run(cmd + ["--resume"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert rc.returncode == 0, rc.stderr
    for name, (mtime, text) in before.items():          # finished tasks were not recomputed
        f = store / name
        assert f.stat().st_mtime_ns == mtime and f.read_text() == text
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["provenance"]["reused_tasks"] == len(before)

    ref_out = tmp_path / "uninterrupted"
    ref_cmd = [str(ref_out) if c == str(out) else c for c in cmd]
    rc = subprocess.run(ref_cmd, cwd=tmp_path,
                        capture_output=True, text=True, timeout=300)
    assert rc.returncode == 0, rc.stderr
    import csv
    got = list(csv.DictReader((out / "sweep.csv").open()))
    want = list(csv.DictReader((ref_out / "sweep.csv").open()))
    diff = [(w["index"], k, g.get(k), w[k]) for g, w in zip(got, want) for k in w if g.get(k) != w[k]]
    assert len(got) == len(want) and not diff, diff[:5]
    assert (out / "sweep.csv").read_text() == (ref_out / "sweep.csv").read_text()


def test_flat_summary_takes_the_lowest_pressures_as_the_worst():
    """p_min (lowest chamber pressure, min of p_A_min and p_B_min) and p_S_min aggregate by min
    over the traces; the other metrics by max."""
    import types

    from servo_design.sweep import _flat_summary
    tr = [types.SimpleNamespace(controller="pid", scenario="step",
                                metrics={"overshoot_pct": o, "p_A_min": pa, "p_B_min": pb, "p_S_min": ps})
          for o, pa, pb, ps in ((2.0, 5e6, 3e6, 2.1e7), (4.0, 4e6, 6e6, 1.9e7))]
    res = types.SimpleNamespace(all_specs_met=True, summary=lambda: [], points=[],
                                details=[types.SimpleNamespace(traces=tr)])
    row = _flat_summary(res)
    assert row["pid.nl.step.p_min.worst"] == 3e6
    assert row["pid.nl.step.p_S_min.worst"] == 1.9e7
    assert row["pid.nl.step.overshoot_pct.worst"] == 4.0


def test_stacked_loop_response_matches_python_control():
    """The Monte-Carlo margins' stacked Hessenberg evaluation of L = -K_y P equals python-control's
    frequency response of the same loop (an independent evaluation), also where the elimination
    pivots (a stiff random plant) and with a static controller."""
    import control as ct

    from servo_design.robustness import _LoopStack
    from servo_design.analysis.loops import PlainSS as _SS
    rng = np.random.default_rng(3)
    w = np.logspace(-2, 4, 37)
    for nk in (2, 0):
        loops, ref = [], []
        for _ in range(3):
            A = rng.standard_normal((6, 6)) * np.logspace(0, 3, 6)[:, None] - 50 * np.eye(6)
            P = _SS(A, rng.standard_normal((6, 1)), rng.standard_normal((2, 6)), np.zeros((2, 1)))
            k = _SS(-np.diag(rng.uniform(1, 100, nk)), rng.standard_normal((nk, 3)), rng.standard_normal((1, nk)),
                    rng.standard_normal((1, 3)))
            loops.append((P, k, 1))
            Pc = ct.ss(P.A, P.B, P.C, P.D)
            Kc = ct.ss(k.A, k.B[:, 1:], k.C, k.D[:, 1:]) if nk else ct.ss([], [], [], k.D[:, 1:])
            ref.append(-np.squeeze(ct.frequency_response(Kc * Pc, w).complex))
        got = _LoopStack.of(loops).on_grid(None, w)
        np.testing.assert_allclose(got, np.array(ref), rtol=1e-9, atol=0)
