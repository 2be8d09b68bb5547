"""The servo-design CLI: commands, exit codes, messages, no tracebacks.

The run command is tested against a stand-in workflow module (recording its
call) so that exit codes 0/1/3 can be forced; one real run of the industrial
example checks the wiring end to end.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
import types
from pathlib import Path

import pytest

from servo_design.cli import example_names, main
from servo_design.config import RunConfig, load_config

ROOT = Path(__file__).resolve().parent.parent
INDUSTRIAL = ROOT / "configs" / "industrial-63-36.yaml"


def test_usage_errors_exit_2(capsys):
    assert main([]) == 2
    assert main(["bogus"]) == 2
    assert main(["check"]) == 2
    err = capsys.readouterr().err
    assert "usage: servo-design" in err and "Traceback" not in err


def test_help_exits_0(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for cmd in ("check", "init", "run"):
        assert cmd in out


# --- init ---------------------------------------------------------------------
@pytest.mark.parametrize("name", ["industrial-63-36", "symmetric-high-response", "heavy-load"])
def test_init_writes_the_example(tmp_path, capsys, name):
    assert name in example_names()
    target = tmp_path / "axis.yaml"
    assert main(["init", "--example", name, str(target)]) == 0
    assert target.read_bytes() == (ROOT / "configs" / f"{name}.yaml").read_bytes()
    assert load_config(target).name == name
    assert f"wrote {target}" in capsys.readouterr().out


def test_init_default_path_and_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["init"]) == 0
    assert (tmp_path / "industrial-63-36.yaml").is_file()
    (tmp_path / "sub").mkdir()
    assert main(["init", "--example", "heavy-load", "sub"]) == 0
    assert (tmp_path / "sub" / "heavy-load.yaml").is_file()


def test_init_list(capsys):
    assert main(["init", "--list"]) == 0
    out = capsys.readouterr().out.splitlines()
    names = [ln.split()[0] for ln in out]
    assert names == ["force-test-cylinder", "heavy-load", "industrial-63-36", "industrial-63-36-montecarlo",
                     "industrial-63-36-study", "long-line-actuator", "motor-speed-drive", "power-unit-rig",
                     "symmetric-high-response"]
    line = out[names.index("industrial-63-36")]
    assert "63/36" not in line and line.endswith("industrial position axis (the README's main job).")
    assert out[names.index("industrial-63-36-study")].endswith(
        "sweep: supply pressure x valve size on the industrial axis.")
    assert len({len(re.match(r"\S+ +", ln).group()) for ln in out}) == 1     # the descriptions in one column


def test_init_refuses_to_overwrite(tmp_path, capsys):
    target = tmp_path / "axis.yaml"
    target.write_text("mine\n")
    assert main(["init", str(target)]) == 2
    assert target.read_text() == "mine\n"
    assert capsys.readouterr().err == (f"servo-design: error: {target}: file exists, not overwritten "
                                       "(choose another PATH or remove it)\n")


def test_init_unknown_example(tmp_path, capsys):
    assert main(["init", "--example", "heavy-lod", str(tmp_path / "x.yaml")]) == 2
    err = capsys.readouterr().err
    assert err == ("servo-design: error: --example: unknown example 'heavy-lod' (did you mean 'heavy-load'?), "
                   "expected one of: force-test-cylinder, heavy-load, industrial-63-36, industrial-63-36-montecarlo, "
                   "industrial-63-36-study, long-line-actuator, motor-speed-drive, power-unit-rig, "
                   "symmetric-high-response\n")
    assert list(tmp_path.iterdir()) == []


def test_init_missing_folder(tmp_path, capsys):
    assert main(["init", str(tmp_path / "no" / "x.yaml")]) == 2
    assert "does not exist" in capsys.readouterr().err


# --- check ------------------------------------------------------------------------
def test_check_prints_resolved_and_derived(capsys):
    assert main(["check", str(INDUSTRIAL)]) == 0
    out = capsys.readouterr().out
    lines = {ln.split()[0]: ln for ln in out.splitlines() if ln.startswith("  ")}
    assert lines["cylinder.bore"].split()[1:] == ["0.063", "m", "(63", "mm)"]
    assert lines["supply.pressure"].split()[1:] == ["2.1e+07", "Pa", "(210", "bar)"]
    assert lines["valve.rated_flow"].split()[1:] == ["0.000666667", "m^3/s", "(40", "l/min)"]
    assert lines["operating_grid.positions"].split()[1:] == ["[50,", "150,", "250,", "350,", "450]", "mm"]
    d = load_config(INDUSTRIAL).derived()
    assert f"{d['f_h_min_hz']:.4g} ... {d['f_h_max_hz']:.4g} Hz; minimum at x_p = " \
           f"{d['f_h_min_position_m'] * 1e3:.4g} mm" in out
    # A_A = pi/4 63^2 mm^2 = 31.17 cm^2, alpha = 1 - (36/63)^2 = 0.6735
    assert "31.17 cm^2, 20.99 cm^2" in out and "0.6735" in out
    assert "line a: l vs c/(10 f_max)" in out and "0.5 m: lumped into the volume it joins" in out
    assert out.rstrip().endswith("config OK")


def test_check_prints_warnings(tmp_path, capsys):
    text = INDUSTRIAL.read_text().replace("natural_frequency: 80 Hz", "natural_frequency: 20 Hz").replace(
        "bandwidth: 3 Hz", "bandwidth: 8 Hz")
    f = tmp_path / "w.yaml"
    f.write_text(text)
    assert main(["check", str(f)]) == 0
    out = capsys.readouterr().out
    assert "Warnings (1):" in out
    assert "  warning: valve.natural_frequency: 20 Hz is below 3 x the requested bandwidth 8 Hz" in out


def test_check_json(capsys):
    assert main(["check", "--json", str(INDUSTRIAL)]) == 0
    doc = json.loads(capsys.readouterr().out)
    cfg = load_config(INDUSTRIAL)
    assert doc["parameters"] == cfg.resolved_parameters()
    assert doc["derived"]["alpha"] == pytest.approx(1 - (36 / 63) ** 2, rel=1e-12)
    assert doc["warnings"] == [] and doc["config_sha256"] == cfg.config_sha256


def test_check_subprocess_console_script():
    script = Path(sys.executable).with_name("servo-design")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "servo_design.cli"]
    r = subprocess.run(cmd + ["check", str(INDUSTRIAL)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stderr == "" and "config OK" in r.stdout


# --- run, with a stand-in workflow ------------------------------------------------
class _Result:
    def __init__(self, met):
        self.all_specs_met = met


@pytest.fixture
def fake_workflow(monkeypatch):
    calls = []
    mod = types.ModuleType("servo_design.workflow")
    mod.behaviour = {"met": True, "raise": None}

    def run(config, out_dir=None, formats=("html", "pdf"), progress=True):
        calls.append({"config": config, "out_dir": out_dir, "formats": formats, "progress": progress})
        if mod.behaviour["raise"] is not None:
            raise mod.behaviour["raise"]
        return _Result(mod.behaviour["met"])

    mod.run = run
    mod.calls = calls
    monkeypatch.setitem(sys.modules, "servo_design.workflow", mod)
    return mod


def test_run_calls_the_workflow(tmp_path, fake_workflow, capsys):
    assert main(["run", str(INDUSTRIAL), "--out", str(tmp_path / "o"), "--formats", "html", "--quiet"]) == 0
    (call,) = fake_workflow.calls
    assert isinstance(call["config"], RunConfig) and call["config"].name == "industrial-63-36"
    assert Path(call["out_dir"]) == tmp_path / "o"
    assert call["formats"] == ["html"] and call["progress"] is False
    assert capsys.readouterr().out == ""


def test_run_defaults(tmp_path, monkeypatch, fake_workflow, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(INDUSTRIAL)]) == 0
    (call,) = fake_workflow.calls
    assert Path(call["out_dir"]) == Path("reports") / "industrial-63-36"
    assert call["formats"] == ["html", "pdf"] and call["progress"] is True
    assert "done: reports/industrial-63-36" in capsys.readouterr().out


def test_run_strict_exit_3_when_specs_fail(tmp_path, fake_workflow, capsys):
    fake_workflow.behaviour["met"] = False
    args = ["run", str(INDUSTRIAL), "--out", str(tmp_path / "o")]
    assert main(args) == 0          # specs failing is not an error ...
    assert main(args + ["--strict"]) == 3   # ... unless --strict
    assert "some specs are not met" in capsys.readouterr().out
    fake_workflow.behaviour["met"] = True
    assert main(args + ["--strict"]) == 0


def test_run_failure_exit_1_one_line(tmp_path, fake_workflow, capsys):
    fake_workflow.behaviour["raise"] = RuntimeError("integrator failed at t = 0.1 s\nsecond line")
    assert main(["run", str(INDUSTRIAL), "--out", str(tmp_path / "o"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err == "servo-design: error: run failed: RuntimeError: integrator failed at t = 0.1 s\n"


def test_run_config_error_from_workflow_is_exit_2(tmp_path, fake_workflow, capsys):
    from servo_design.config import ConfigError
    fake_workflow.behaviour["raise"] = ConfigError("design.loop", "design.loop: 'force' needs p_L measured")
    assert main(["run", str(INDUSTRIAL), "--quiet"]) == 2
    assert capsys.readouterr().err == "servo-design: error: design.loop: 'force' needs p_L measured\n"


def test_run_bad_formats(tmp_path, fake_workflow, capsys):
    assert main(["run", str(INDUSTRIAL), "--formats", "html,docx"]) == 2
    assert capsys.readouterr().err == ("servo-design: error: --formats: 'docx' is not a report format, expected a "
                                       "comma separated list of html, pdf\n")
    assert fake_workflow.calls == []


# --- one real run ---------------------------------------------------------------------
@pytest.mark.slow
def test_real_run_of_the_industrial_example(tmp_path, capsys):
    pytest.importorskip("servo_design.workflow")
    # the example on a 2-point grid with one controller: the wiring, not the design, is under test
    text = INDUSTRIAL.read_text()
    text = text.replace("positions: {start: 50 mm, stop: 450 mm, num: 5}", "positions: [100 mm, 400 mm]")
    text = text.replace("  load_pressures: {start: -50 bar, stop: 100 bar, num: 3}\n", "")
    text = text.replace("controllers: [pid, lqi, state_feedback]", "controllers: [pid]")
    text = text.replace("    - {type: load_step, force: 5 kN}\n", "")
    text = text.replace("detail_points: corners", "detail_points: centre")
    f = tmp_path / "small.yaml"
    f.write_text(text)
    cfg = load_config(f)
    assert cfg.grid_shape == (2, 1) and cfg.controllers == ["pid"] and len(cfg.scenarios) == 1
    out = tmp_path / "ind"
    rc = main(["run", str(f), "--out", str(out), "--formats", "html", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    res = json.loads((out / "results.json").read_text())
    assert res["provenance"]["config_sha256"] == cfg.config_sha256
    assert res["parameters"]["cylinder"]["bore"] == 0.063
    assert res["grid"]["positions"] == pytest.approx(cfg.grid_positions.tolist())
    assert (out / "report.html").is_file()


# --- sweep ------------------------------------------------------------------------
def test_sweep_calls_the_sweep_layer(tmp_path, monkeypatch, capsys):
    calls = []
    mod = types.ModuleType("servo_design.sweep")
    mod.run_sweep = lambda path, **kw: calls.append((path, kw))
    monkeypatch.setitem(sys.modules, "servo_design.sweep", mod)
    assert main(["sweep", "x.yaml", "--executor", "serial", "--workers", "2", "--out", "o", "--resume",
                 "--quiet", "--formats", "html"]) == 0
    assert calls == [("x.yaml", {"executor": "serial", "scheduler": None, "workers": 2, "out": "o", "resume": True,
                                 "progress": False, "formats": ["html"],
                                 "option": "--out"})]
    assert main(["sweep", "x.yaml", "--scheduler", "tcp://127.0.0.1:8786"]) == 2
    assert capsys.readouterr().err == "servo-design: error: --scheduler: only with --executor dask\n"
    assert main(["sweep", "x.yaml", "--executor", "threads"]) == 2


def test_check_validates_a_sweep_section(tmp_path, capsys):
    pytest.importorskip("servo_design.sweep")
    f = tmp_path / "sw.yaml"
    f.write_text(INDUSTRIAL.read_text() + "\nsweep:\n  study:\n    parameters:\n"
                 "      supply.pressure: [160 bar, 210 bar]\n")
    assert load_config(f).has_sweep
    assert main(["check", str(f)]) == 0
    assert "sweep: study with 2 variants" in capsys.readouterr().out
    f.write_text(INDUSTRIAL.read_text() + "\nsweep:\n  study:\n    parameters:\n      supply.pressure: []\n")
    assert main(["check", str(f)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("servo-design: error: ") and err.count("\n") == 1


def test_check_says_which_lines_are_distributed_and_why(capsys):
    """6 m hoses: c = sqrt(E'/rho) ~ 1267 m/s and f_max = 80 Hz (the valve) allow 1.58 m lumped;
    each line gets ceil(10 f_max l / c) = ceil(3.79) = 4 segments, 2 states per segment."""
    assert main(["check", str(ROOT / "configs" / "long-line-actuator.yaml")]) == 0
    out = capsys.readouterr().out
    rows = [ln for ln in out.splitlines() if ln.strip().startswith("line a:") or ln.strip().startswith("line b:")]
    assert len(rows) == 2
    for ln in rows:
        assert "6 m: distributed, 4 segments (8 states); longer than c/(10 f_max) = 1.58 m" in ln
    assert "plant states                                 22" in out
    assert main(["check", str(ROOT / "configs" / "power-unit-rig.yaml")]) == 0
    out = capsys.readouterr().out
    # the relief valve holds p_crack + Q/gradient = 210 bar + (30 l/min)/(3 l/min/bar) = 220 bar
    assert "fixed pump: supply pressure with nothing drawn 220 bar" in out
    assert "line p:" in out and "3 m: distributed, 3 segments (6 states)" in out
