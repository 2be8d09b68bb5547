"""Reliability: every limit checked before work starts, no silent or late errors.

Every case runs the command line as a user would (``python -m servo_design.cli``
in a subprocess) and states its exit code: 2 and exactly one line
``servo-design: error: <key path or file>: ...`` on stderr (nothing on stdout,
nothing written) for a bad config; 0 and a warning naming the key for a key
without effect. The quick cases (config errors, ``check``) run side by side
in one thread pool, so the file stays well under a minute; the few real runs
use the small config of test_hardening_base.py (one grid point, one PID).

Independent figures: the no-load velocity of test_hardening_base (it scales
with the rated flow), and the standard-normal tail Q(10) = 7.62e-24.
"""
from __future__ import annotations

import concurrent.futures as cf
import copy
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

from test_hardening_base import BASE, V_MAX_EXTEND, mutated, strict_json

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "servo_design.cli"]
TIMEOUT_S = 300


def cli(args: list[str], cwd: Path, timeout: float = TIMEOUT_S) -> subprocess.CompletedProcess:
    """One ``servo-design`` command in ``cwd``; the elapsed wall time is kept on the result.

    A command still running after ``timeout`` is killed and returns code None
    (a limit that is not enforced fails its own test, not the whole pool).
    """
    t0 = time.monotonic()
    try:
        r = subprocess.run(CLI + args, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        r = subprocess.CompletedProcess(e.cmd, None, str(e.stdout or ""), f"killed after {timeout:g} s\n")
    r.elapsed = time.monotonic() - t0
    return r


def _dump(d: dict) -> str:
    return yaml.safe_dump(d, sort_keys=False)


def _sweep_cfg(sweep: dict, changes: dict | None = None) -> str:
    d = mutated(changes or {})
    d["sweep"] = sweep
    return _dump(d)


# =============================================================================
# Quick cases: (id, files, command, expected exit code, expected stderr or stdout line)
# =============================================================================
@dataclass
class Case:
    """A command on a few files; ``err`` is the whole expected stderr line (exit 2) or a stdout line (exit 0)."""

    id: str
    files: dict[str, str | bytes]
    args: list[str]
    rc: int
    err: str | None = None
    out: list[str] = field(default_factory=list)


_MASS_N = {"distribution": "normal", "mean": "500 kg", "std": "50 kg"}
# a 1 l/min valve: the no-load velocity is 1/40 of the base's (flow is linear in Q_N); a 400 mm step without
# duration then runs for twice its slew time, 2 * 0.4 m / v
_V_SLOW = V_MAX_EXTEND / 40.0
_T_SLEW = 2.0 * 0.4 / _V_SLOW

QUICK = [
    # ---- item 4: limits -----------------------------------------------------------------------------------
    # a step without duration runs for up to MAX_STEP_HORIZON_S = 5 s: 5 s / 0.1 us = 5e7 samples > 2e6
    Case("implied-duration-step", {"cfg.yaml": _dump(mutated({"design.sample_time": "0.1 us"}))},
         ["run", "cfg.yaml", "--out", "out"], 2,
         "verification.scenarios[0].duration: not given, so the run lasts up to 5 s (time + up to "
         "MAX_STEP_HORIZON_S = 5 s), which is 5e+07 samples of design.sample_time = 0.0001 ms, expected at most "
         "2000000 samples (the simulator's step limit)"),
    # the start time alone passes (16 s / 10 us = 1.6e6 samples) but the run lasts 16 + 5 s = 2.1e6 samples
    Case("implied-duration-load-step", {"cfg.yaml": _dump(mutated({
        "design.sample_time": "10 us",
        "verification.scenarios": [{"type": "load_step", "force": "1 kN", "time": "16 s"}]}))},
         ["run", "cfg.yaml", "--out", "out"], 2,
         "verification.scenarios[0].duration: not given, so the run lasts up to 21 s (time + up to "
         "MAX_STEP_HORIZON_S = 5 s), which is 2.1e+06 samples of design.sample_time = 0.01 ms, expected at most "
         "2000000 samples (the simulator's step limit)"),
    Case("implied-duration-slow-large-step", {"cfg.yaml": _dump(mutated({
        "design.sample_time": "10 us", "valve.rated_flow": "1 l/min", "operating_grid.positions": ["50 mm"],
        "verification.scenarios": [{"type": "step", "size": "400 mm"}]}))},
         ["run", "cfg.yaml", "--out", "out"], 2,
         f"verification.scenarios[0].duration: not given, so the run lasts up to {_T_SLEW:.4g} s (time + twice "
         f"the slew time at the no-load velocity {_V_SLOW * 1e3:.4g} mm/s), which is {_T_SLEW / 1e-5:.3g} samples "
         "of design.sample_time = 0.01 ms, expected at most 2000000 samples (the simulator's step limit)"),
    Case("study-variant-cap", {"sw.yaml": _sweep_cfg({"study": {"parameters": {
        "supply.pressure": {"start": "150 bar", "stop": "250 bar", "num": 1000},
        "valve.rated_flow": {"start": "20 l/min", "stop": "60 l/min", "num": 1000}}}})},
         ["sweep", "sw.yaml", "--executor", "serial", "--out", "out"], 2,
         "sweep.study.parameters: 1000 x 1000 = 1000000 variants (grid mode), expected at most 10000 "
         "(MAX_VARIANTS; each is a full design run)"),
    Case("study-variant-cap-zip", {"sw.yaml": _sweep_cfg({"study": {"mode": "zip", "parameters": {
        "load.mass": [f"{500 + i * 0.01:.2f} kg" for i in range(10001)]}}})},
         ["sweep", "sw.yaml", "--executor", "serial", "--out", "out"], 2,
         "sweep.study.parameters: 10001 variants (zip mode), expected at most 10000 (MAX_VARIANTS; each is a full "
         "design run)"),
    Case("sweep-dev-zero", {}, ["sweep", "/dev/zero", "--executor", "serial", "--out", "out"], 2,
         "/dev/zero: file is more than 1 MB, expected at most 1 MB"),
    Case("sweep-non-utf8", {"bad.yaml": b"name: \xff\xfe\n" + _sweep_cfg({"study": {"parameters": {
        "supply.pressure": ["150 bar"]}}}).encode()}, ["sweep", "bad.yaml", "--out", "out"], 2,
         "bad.yaml: not UTF-8 text (byte 6)"),
    Case("edges-all-zero", {"cfg.yaml": _dump(mutated({"valve.edge_factors": [0, 0, 0, 0]}))},
         ["run", "cfg.yaml", "--out", "out"], 2,
         "valve.edge_factors: [0, 0, 0, 0] closes both edges of chamber A (P-A and A-T), expected at least one of "
         "them > 0 (a sealed chamber cannot be controlled)"),
    Case("edges-chamber-b-sealed", {"cfg.yaml": _dump(mutated({"valve.edge_factors": [1, 1, 0, 0]}))},
         ["run", "cfg.yaml", "--out", "out"], 2,
         "valve.edge_factors: [1, 1, 0, 0] closes both edges of chamber B (P-B and B-T), expected at least one of "
         "them > 0 (a sealed chamber cannot be controlled)"),
    Case("edges-one-way", {"cfg.yaml": _dump(mutated({"valve.edge_factors": [1, 0, 0, 1]}))},
         ["run", "cfg.yaml", "--out", "out"], 2,
         "valve.edge_factors: [1, 0, 0, 1] leaves no chamber with both a supply and a return edge, expected P-A "
         "and A-T > 0, or P-B and B-T > 0 (otherwise no rest state holds the load)"),
    # a three-way control (B-T closed: chamber B held at p_s, A meters) is a real design, not refused
    Case("edges-three-way-accepted", {"cfg.yaml": _dump(mutated({"valve.edge_factors": [1, 1, 1, 0]}))},
         ["check", "cfg.yaml"], 0, out=["config OK"]),
    Case("tiny-cylinder", {"cfg.yaml": _dump(mutated({"cylinder.bore": "1e-90 m", "cylinder.rod": "1e-91 m"}))},
         ["run", "cfg.yaml", "--out", "out"], 2,
         "cylinder.bore: 1e-90 m gives piston areas of 7.85e-181 m^2 and a hydraulic natural frequency of 0 ... "
         "0 Hz, expected an actuator the model can resolve (a finite natural frequency > 0)"),
    Case("axis-num-1", {"cfg.yaml": _dump(mutated({
        "operating_grid.positions": {"start": "100 mm", "stop": "400 mm", "num": 1}}))},
         ["run", "cfg.yaml", "--out", "out"], 2,
         "operating_grid.positions.num: 1 gives the one point start = 100 mm and ignores stop = 400 mm, expected "
         "num >= 2 (or a list for one point)"),
    Case("axis-num-1-start-is-stop", {"cfg.yaml": _dump(mutated({
        "operating_grid.positions": {"start": "100 mm", "stop": "100 mm", "num": 1}}))},
         ["check", "cfg.yaml"], 0, out=["config OK"]),
    Case("sweep-axis-num-1", {"sw.yaml": _sweep_cfg({"study": {"parameters": {
        "supply.pressure": {"start": "150 bar", "stop": "250 bar", "num": 1}}}})},
         ["sweep", "sw.yaml", "--executor", "serial", "--out", "out"], 2,
         "sweep.study.parameters.supply.pressure.num: 1 gives the one value start = 150 bar and ignores stop = "
         "250 bar, expected num >= 2 (or a list for one value)"),
    # Q(10) = 7.62e-24 of a normal lies 10 standard deviations above its mean
    Case("mc-bound-outside", {"sw.yaml": _sweep_cfg({"monte_carlo": {"samples": 20, "parameters": {
        "load.mass": {**_MASS_N, "low": "1000 kg"}}}})},
         ["sweep", "sw.yaml", "--executor", "serial", "--out", "out"], 2,
         "sweep.monte_carlo.parameters.load.mass.low: [1000, inf] kg keeps 7.62e-24 of the normal distribution "
         "(mean 500 kg, std 50 kg), expected bounds that keep at least 1e-06 of it"),
    Case("mc-bound-outside-std-0", {"sw.yaml": _sweep_cfg({"monte_carlo": {"samples": 20, "parameters": {
        "load.mass": {**_MASS_N, "std": "0 kg", "high": "400 kg"}}}})},
         ["sweep", "sw.yaml", "--executor", "serial", "--out", "out"], 2,
         "sweep.monte_carlo.parameters.load.mass.high: [-inf, 400] kg keeps 0 of the normal distribution "
         "(mean 500 kg, std 0 kg), expected bounds that keep at least 1e-06 of it"),
    # a narrow window 4 standard deviations out (P = 1.6e-4): rejection alone gave up after 100 rounds
    Case("mc-narrow-window-samples", {"sw.yaml": _sweep_cfg({"monte_carlo": {"samples": 200, "parameters": {
        "load.mass": {**_MASS_N, "low": "700 kg", "high": "710 kg"}}}})},
         ["check", "sw.yaml"], 0, out=["sweep: monte-carlo with 200 samples", "config OK"]),
]


def _write(folder: Path, files: dict[str, str | bytes]) -> None:
    for name, text in files.items():
        (folder / name).write_bytes(text if isinstance(text, bytes) else text.encode())


#: Every command of this file that needs no earlier one: id -> (files, args). Run side by side (fixture ``jobs``).
JOBS: dict[str, tuple[dict[str, str | bytes], list[str]]] = {c.id: (c.files, c.args) for c in QUICK}


@pytest.fixture(scope="module")
def jobs(tmp_path_factory) -> dict[str, tuple[subprocess.CompletedProcess, Path, set]]:
    """Every job of :data:`JOBS`, run side by side: id -> (result, its folder, names in it before the run)."""
    folders = {}
    for k, (files, _) in JOBS.items():
        folder = tmp_path_factory.mktemp(k)
        _write(folder, files)
        folders[k] = (folder, {p.name for p in folder.iterdir()})
    with cf.ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2)) as pool:
        futs = {k: pool.submit(cli, JOBS[k][1], folders[k][0]) for k in JOBS}
        return {k: (f.result(), *folders[k]) for k, f in futs.items()}


@pytest.mark.parametrize("case", QUICK, ids=[c.id for c in QUICK])
def test_quick_case(case: Case, jobs):
    r, folder, before = jobs[case.id]
    assert "Traceback" not in r.stderr
    if case.rc == 2:
        # one line naming the key or file, nothing on stdout, nothing written
        assert (r.returncode, r.stdout, r.stderr) == (2, "", f"servo-design: error: {case.err}\n")
        assert {p.name for p in folder.iterdir()} == before
        assert r.elapsed < 60.0          # refused up front (the unbounded cases took minutes and GBs)
    else:
        assert r.returncode == case.rc, r.stderr
        for line in case.out:
            assert line in r.stdout.splitlines()


# =============================================================================
# Keys without effect: a warning naming the key, exit 0
# =============================================================================
def _lines(prefix: str, text: str) -> list[str]:
    return [ln.strip()[len(prefix):] for ln in text.splitlines() if ln.strip().startswith(prefix)]


INERT = [
    ({"fluid.bulk_modulus": {"model": "constant", "value": "1.5 GPa", "a1": 0.3}},
     "fluid.bulk_modulus.a1: 0.3 has no effect with fluid.bulk_modulus.model = constant (only lee reads it)"),
    ({"fluid.bulk_modulus": {"model": "hoffmann", "air_fraction": "1 %"}},
     "fluid.bulk_modulus.air_fraction: 1 % has no effect with fluid.bulk_modulus.model = hoffmann (only air "
     "reads it)"),
    ({"fluid.bulk_modulus": {"model": "hoffmann", "value": "1.5 GPa"}},
     "fluid.bulk_modulus.value: 1.5 GPa has no effect with fluid.bulk_modulus.model = hoffmann (only constant and "
     "air read it)"),
    ({"power_unit": {"relief_pressure": "250 bar"}},
     "power_unit.relief_pressure: 250 bar has no effect with power_unit.type = ideal (a constant supply pressure; "
     "give type fixed_pump or compensated_pump)"),
    ({"power_unit": {"type": "fixed_pump", "pump_flow": "60 l/min", "relief_pressure": "230 bar",
                     "compensator_band": "5 bar"}},
     "power_unit.compensator_band: 5 bar has no effect with power_unit.type = fixed_pump (only compensated_pump "
     "reads it)"),
    ({"power_unit": {"type": "fixed_pump", "pump_flow": "60 l/min", "relief_pressure": "230 bar",
                     "accumulator_precharge": "100 bar"}},
     "power_unit.accumulator_precharge: 100 bar has no effect with power_unit.accumulator_volume = 0 (no "
     "accumulator)"),
    ({"lines.a.model": "lumped", "lines.a.segments": 4},
     "lines.a.segments: 4 has no effect with lines.a.model = lumped; only a distributed line has segments and "
     "line friction"),
    ({"lines.b.friction": "first_mode"},   # 0.5 m: auto lumps it
     "lines.b.friction: first_mode has no effect with lines.b.model = auto, which lumps this line (shorter than "
     "c/(10 f_max) = "),
    ({"lines.p": {"diameter": "20 mm"}},
     "lines.p.diameter: 20 mm has no effect with lines.p.length = 0 (no line)"),
    ({"valve.hysteresis_smoothing": 5},
     "valve.hysteresis_smoothing: 5 1/s has no effect with valve.hysteresis = 0 (it smooths the hysteresis sign "
     "only)"),
    ({"friction": {"static": "0 N", "stribeck_velocity": "20 mm/s"}},
     "friction.stribeck_velocity: 20 mm/s has no effect with friction.static = 0 (it sets the decay of the static "
     "excess only)"),
    ({"environment": {"position": "10 mm"}},
     "environment.position: 10 mm has no effect with environment.stiffness = 0 (no spring)"),
    ({"verification.scenarios": [{"type": "sine", "amplitude": "1 mm", "frequency": "2 Hz", "time": "0.1 s"}]},
     "verification.scenarios[0].time: 0.1 s has no effect for a sine scenario (the sine starts at t = 0)"),
    ({"verification.scenarios": [{"type": "ramp", "velocity": "50 mm/s", "distance": "100 mm"}]},
     "verification.scenarios[0].duration: not given, so the run lasts 0.5 s, but the ramp ends at 2 s (time + "
     "distance / velocity): it is cut short (give a duration)"),
]


def _motor_with_cylinder_keys() -> str:
    d = yaml.safe_load((ROOT / "configs" / "motor-speed-drive.yaml").read_text())
    d["friction"] = {"coulomb": "100 N"}
    d["options"] = {"include_oil_mass": False}
    return _dump(d)


def _inert_groups() -> tuple[list[list[int]], list[dict]]:
    """INERT cases merged into as few configs as their keys allow (each config is one ``check``)."""
    groups: list[tuple[dict, list[int]]] = []
    for i, (changes, _) in enumerate(INERT):
        for merged, members in groups:
            if not any(k.split(".")[0] in {m.split(".")[0] for m in merged} for k in changes):
                merged.update(changes)
                members.append(i)
                break
        else:
            groups.append((dict(changes), [i]))
    return [m for _, m in groups], [g for g, _ in groups]


INERT_MEMBERS, INERT_CONFIGS = _inert_groups()
for _g, _changes in enumerate(INERT_CONFIGS):
    JOBS[f"inert-{_g}"] = ({"cfg.yaml": _dump(mutated(_changes))}, ["check", "cfg.yaml"])
JOBS["inert-motor"] = ({"cfg.yaml": _motor_with_cylinder_keys()}, ["check", "cfg.yaml"])
JOBS["inert-effective"] = ({"cfg.yaml": _dump(mutated({"fluid.bulk_modulus": {"model": "lee", "a1": 0.3}, "lines.a": {
    "model": "distributed", "segments": 4, "length": "0.5 m", "diameter": "10 mm"}}))}, ["check", "cfg.yaml"])


@pytest.mark.parametrize("i", range(len(INERT)), ids=[w.split(":")[0] for _, w in INERT])
def test_key_without_effect_warns(i, jobs):
    (g,) = [g for g, members in enumerate(INERT_MEMBERS) if i in members]
    r = jobs[f"inert-{g}"][0]
    assert r.returncode == 0, r.stderr
    hits = [w for w in _lines("warning: ", r.stdout) if w.startswith(INERT[i][1])]
    assert len(hits) == 1, r.stdout


def test_cylinder_keys_without_effect_on_a_motor(jobs):
    r = jobs["inert-motor"][0]
    assert r.returncode == 0, r.stderr
    warns = _lines("warning: ", r.stdout)
    assert ("friction.coulomb: 100 N has no effect with a motor (its friction is motor.viscous_torque, "
            "coulomb_torque, static_torque, stribeck_speed, smoothing_speed)") in warns
    assert ("options.include_oil_mass: false has no effect with a motor (the oil in a motor does not move with the "
            "shaft)") in warns


def test_keys_with_effect_do_not_warn(jobs):
    r = jobs["inert-effective"][0]
    assert r.returncode == 0, r.stderr
    assert "has no effect" not in r.stdout


JOBS["inert-run"] = ({"cfg.yaml": _dump(mutated({
    "fluid.bulk_modulus": {"model": "constant", "value": "1.5 GPa", "a1": 0.3},
    "power_unit": {"relief_pressure": "250 bar"}, "lines.a.model": "lumped", "lines.a.segments": 4}))},
    ["run", "cfg.yaml", "--out", "out"])


def test_keys_without_effect_warn_on_stderr_of_run(jobs):
    # three keys without effect (as in docs/hardening.md), through a real run: exit 0, one warning line each on stderr
    r, folder, _ = jobs["inert-run"]
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    warns = _lines("warning: ", r.stderr)
    for key in ("fluid.bulk_modulus.a1: ", "power_unit.relief_pressure: ", "lines.a.segments: "):
        assert len([w for w in warns if w.startswith(key)]) == 1, r.stderr
    res = strict_json((folder / "out" / "results.json").read_text())
    assert any(w.startswith("config: lines.a.segments: 4 has no effect") for w in res["warnings"])


# =============================================================================
# detail_points: none verifies every point
# =============================================================================
# -40 kN pulls the piston out and sucks chamber A empty at 150 mm (test_hardening_faults); no point is plotted
JOBS["detail-none"] = ({"cfg.yaml": _dump(mutated({
    "operating_grid.positions": ["150 mm", "350 mm"], "report.detail_points": "none",
    "verification.scenarios": [{"type": "load_step", "force": "-40 kN"}]}))},
    ["run", "cfg.yaml", "--out", "out", "--quiet"])


def test_detail_points_none_still_verifies_every_point(jobs):
    r, folder, _ = jobs["detail-none"]
    assert (r.returncode, r.stderr) == (0, "")
    res = strict_json((folder / "out" / "results.json").read_text())
    assert res["detail_points"] == []
    runs = sorted((v["point"], v["controller"], v["scenario"], v["metrics"]["cavitation"])
                  for v in res["verification"])
    assert runs == [(0, "pid", "load_step", True), (1, "pid", "load_step", False)]
    cav = [w for w in res["warnings"] if w.startswith("Cavitation with PID: ")]
    assert len(cav) == 1 and "in 1 of 2 nonlinear verification runs" in cav[0] and "; points 0)." in cav[0]
    assert cav[0] in (folder / "out" / "report.html").read_text()


# =============================================================================
# Resume: every cached task is checked against its variant
# =============================================================================
SWEEP_ARGS = ["sweep", "sw.yaml", "--executor", "serial", "--out", "out", "--formats", "html"]
JOBS["resume"] = ({"sw.yaml": _sweep_cfg({"monte_carlo": {"samples": 5, "seed": 3, "parameters": {
    "load.mass": {**_MASS_N, "low": "300 kg"}}}})}, SWEEP_ARGS)


def test_resume_recomputes_corrupt_or_mismatched_task_files(jobs):
    r, tmp_path, _ = jobs["resume"]              # the first, complete sweep
    assert r.returncode == 0, r.stderr
    first = strict_json((tmp_path / "out" / "sweep.json").read_text())["rows"]
    assert [row["index"] for row in first] == [0, 1, 2, 3, 4]
    files = sorted((tmp_path / ".out.tasks").glob("*.json"))
    assert len(files) == 5
    rows = [json.loads(f.read_text()) for f in files]
    bad = copy.deepcopy(rows)
    del bad[0]["index"]
    bad[2]["ok"] = "yes"
    bad[3]["index"] = 0                          # edited: would give index 0 twice
    files[0].write_text(json.dumps(bad[0]))
    files[1].write_text('{"index": 1, "key": ')  # torn / not JSON
    files[2].write_text(json.dumps(bad[2]))
    files[3].write_text(json.dumps(bad[3]))
    r = cli(SWEEP_ARGS + ["--resume"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    expect = {files[0]: "has no 'index'",
              files[1]: "not a readable JSON task file (JSONDecodeError)",
              files[2]: "'ok' or 'error' is missing or of the wrong type, expected a bool and a str",
              files[3]: "'index' is 0, expected 3 (its variant)"}
    warns = _lines("warning: ", r.stderr)
    for f, problem in expect.items():
        line = f"{f.resolve()}: {problem}; the task is recomputed"
        assert warns.count(line) == 1, r.stderr
    assert "sweep: 5 tasks (1 reused, 4 run, 0 failed)" in r.stdout
    doc = strict_json((tmp_path / "out" / "sweep.json").read_text())
    assert [row["index"] for row in doc["rows"]] == [0, 1, 2, 3, 4]
    assert doc["rows"] == first                  # recomputed exactly
    assert sum("the task is recomputed" in w for w in doc["warnings"]) == 4


def test_implied_duration_constants_match_the_simulator_and_workflow():
    # the config layer counts an implied duration with the same figures the run uses
    import dataclasses

    from servo_design import config
    from servo_design.analysis import loops
    from servo_design.sim.scenarios import Scenario
    (dur,) = [f.default for f in dataclasses.fields(Scenario) if f.name == "duration"]
    assert config.DEFAULT_SCENARIO_S == dur
    assert loops.MAX_STEP_HORIZON_S is config.MAX_STEP_HORIZON_S
