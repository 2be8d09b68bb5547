"""Hardening, bad input: the gaps left by tests/test_bad_configs.py.

tests/test_bad_configs.py holds the main suite (75 cases through load_config
and ``check``). Here: the classes of docs/hardening.md it does not reach through
``servo-design run`` (YAML syntax, ``!!python`` tags, deep nesting, huge
files, alias bombs, non-UTF-8), the remaining physically impossible
combinations (chamber B without volume, grid points at a stroke end, ...),
and the output-folder guard of ``run`` and ``sweep``. Every case: exit code 2,
exactly one stderr line ``servo-design: error: <key path>: <value> <expected>``,
no traceback, nothing written. Expected numbers are worked out by hand.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from servo_design.cli import main
from test_hardening_base import BASE_YAML, DELETE, V_MAX_EXTEND, V_MAX_RETRACT, write_config


def _only(folder: Path, names: list[str]) -> None:
    assert sorted(p.name for p in folder.iterdir()) == sorted(names)


def _run_cli(argv, capsys) -> tuple[int, str, str]:
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


# --- YAML-level problems through `servo-design run` (load_config is covered in test_bad_configs.py)
BIG = "name: x\ndescription: '" + "x" * 1_100_000 + "'\n"
ALIAS_BOMB = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{c}: &{c} [{', '.join(['*' + p] * 10)}]\n" for p, c in zip("abcdef", "bcdefg"))
TEXT_CASES = [
    ("syntax-error", "name: x\n  bad: [",
     "bad.yaml: YAML syntax error at line 2, column 6: mapping values are not allowed here"),
    ("python-object", "name: !!python/object/apply:os.system ['touch pwned']\n",
     "bad.yaml: YAML syntax error at line 1, column 7: could not determine a constructor for the tag "
     "'tag:yaml.org,2002:python/object/apply:os.system'"),
    ("python-name", "name: !!python/name:os.system\n",
     "bad.yaml: YAML syntax error at line 1, column 7: could not determine a constructor for the tag "
     "'tag:yaml.org,2002:python/name:os.system'"),
    ("deep-nesting", BASE_YAML + "extra: " + "[" * 40 + "]" * 40 + "\n",
     "extra[0][0][0][0][0][0][0][0][0][0][0][0]: nesting deeper than 12 levels"),
    ("very-deep-nesting", "a: " + "[" * 20000 + "]" * 20000, "bad.yaml: nesting deeper than 12 levels"),
    ("alias-bomb", ALIAS_BOMB, "bad.yaml: too many YAML nodes (more than 50000, aliases expanded)"),
    ("very-large-file", BIG, "bad.yaml: file is 1.1 MB, expected at most 1 MB"),
    ("duplicate-key", BASE_YAML + "name: again\n", "name: duplicate key at line 21 (first given at line 1)"),
    ("not-utf8", b"name: \xff\xfe\n", "bad.yaml: not UTF-8 text (byte 6)"),
    ("unknown-top-key", BASE_YAML + "cylnder: {}\n", "cylnder: unknown key (did you mean 'cylinder'?)"),
]


@pytest.mark.parametrize("text, message", [c[1:] for c in TEXT_CASES], ids=[c[0] for c in TEXT_CASES])
def test_run_rejects_bad_yaml(tmp_path, monkeypatch, capsys, text, message):
    monkeypatch.chdir(tmp_path)
    f = tmp_path / "bad.yaml"
    f.write_bytes(text if isinstance(text, bytes) else text.encode())
    rc, out, err = _run_cli(["run", "bad.yaml", "--out", "out", "--quiet"], capsys)
    assert (rc, out, err) == (2, "", f"servo-design: error: {message}\n")
    _only(tmp_path, ["bad.yaml"])  # no output folder, no temporary, and the tag ran nothing ("pwned")


def test_duplicate_key_line_numbers_are_those_of_the_file():
    # the duplicate case above relies on the base having 20 lines and name on line 1
    lines = BASE_YAML.splitlines()
    assert len(lines) == 20 and lines[0].startswith("name:")


def test_subprocess_bad_yaml_no_traceback(tmp_path):
    (tmp_path / "bad.yaml").write_text("name: !!python/object/apply:os.system ['touch pwned']\n")
    r = subprocess.run([sys.executable, "-m", "servo_design.cli", "run", "bad.yaml", "--out", "out"],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2
    assert r.stdout == ""
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert r.stderr.startswith("servo-design: error: bad.yaml: YAML syntax error at line 1, column 7: ")
    _only(tmp_path, ["bad.yaml"])


# --- value and combination cases the main suite lacks (id, changes, exact message)
CASES = [
    # wrong dimension for another pressure, and for the stroke (a pressure given as a length and vice versa)
    ("tank-as-length", {"supply.tank_pressure": "1 mm"},
     "supply.tank_pressure: '1 mm' has unit mm, expected a pressure (Pa)"),
    ("stroke-as-pressure", {"cylinder.stroke": "500 bar"},
     "cylinder.stroke: '500 bar' has unit bar, expected a length (m)"),
    # non-finite in other spellings and places
    ("minus-inf", {"supply.pressure": "-inf bar"},
     "supply.pressure: '-inf bar' is not a finite number, expected a pressure (Pa)"),
    ("nan-string", {"load.mass": "nan kg"}, "load.mass: 'nan kg' is not a finite number, expected a mass (kg)"),
    ("inf-float", {"cylinder.bore": float("inf")}, "cylinder.bore: inf is not a finite number, expected a length (m)"),
    ("nan-grid", {"operating_grid.positions": ["nan mm"]},
     "operating_grid.positions[0]: 'nan mm' is not a finite number, expected a length (m)"),
    # negative where it makes no sense
    ("negative-supply", {"supply.pressure": "-210 bar"}, "supply.pressure: -210 bar must be > 0 bar"),
    ("negative-bore", {"cylinder.bore": "-63 mm"}, "cylinder.bore: -63 mm must be > 0 mm"),
    ("negative-line-length", {"lines.a.length": "-1 m"}, "lines.a.length: -1 m must be >= 0 m"),
    # supply <= tank with a negative-gauge supply would be caught by the bound: a supply below a raised tank
    ("supply-below-tank-2", {"supply.pressure": "5 bar", "supply.tank_pressure": "6 bar"},
     "supply.pressure: 5 bar must be greater than supply.tank_pressure = 6 bar"),
    # chamber B without volume at the extended end (side A is in the main suite)
    ("no-chamber-volume-b", {"cylinder.dead_volume_b": 0, "lines.b.length": 0},
     "cylinder.dead_volume_b: 0 l with a 0 l line leaves chamber B without volume at the extended end, "
     "expected dead plus line volume > 0"),
    # grid points at a stroke end: accepted by the bounds, but the trim needs the piston off its end stops
    ("grid-at-retracted-end", {"operating_grid.positions": ["0 mm", "250 mm"]},
     "operating_grid.positions[0]: 0 mm is at a stroke end, expected 0 < x_p < 500 mm (a grid point needs "
     "the piston off its end stops)"),
    ("grid-at-extended-end", {"operating_grid.positions": ["250 mm", "0.5 m"]},
     "operating_grid.positions[1]: 500 mm is at a stroke end, expected 0 < x_p < 500 mm (a grid point needs "
     "the piston off its end stops)"),
    ("grid-range-from-zero", {"operating_grid.positions": {"start": "0 mm", "stop": "400 mm", "num": 3}},
     "operating_grid.positions.start: 0 mm is at a stroke end, expected 0 < x_p < 500 mm (a grid point needs "
     "the piston off its end stops)"),
    # F_max = p_s A_A - p_T A_B = 65.2522 kN, F_min = -(p_s A_B - p_T A_A) = -43.775 kN (test_hardening_base)
    ("load-force-pulling-too-much", {"load.force": "-44 kN"},
     "load.force: -44 kN cannot be held by the supply, expected -43.775 kN < F < 65.2522 kN "
     "(p_s A_A - p_T A_B and -(p_s A_B - p_T A_A))"),
    # 1/(10 * 20 Hz) = 5 ms
    ("sample-time-vs-crossover", {"design.specs": {"crossover": "20 Hz"}, "design.sample_time": "6 ms"},
     "design.sample_time: 6 ms is too slow for design.specs.crossover = 20 Hz, expected <= 5 ms "
     "(10 samples per period)"),
    # a scenario the simulator cannot finish: 1000 s / 0.1 ms = 1e7 samples > its 2e6 step limit (and ~1 GB of
    # stored samples): refused up front instead of running into the step limit (or out of memory)
    ("scenario-too-long", {"design.sample_time": "0.1 ms", "verification.scenarios": [
        {"type": "step", "size": "5 mm", "duration": "1000 s"}]},
     "verification.scenarios[0].duration: 1000 s is 1e+07 samples of design.sample_time = 0.1 ms, expected at "
     "most 2000000 samples (the simulator's step limit)"),
    ("scenario-starts-too-late", {"design.sample_time": "0.1 ms", "verification.scenarios": [
        {"type": "load_step", "force": "1 kN", "time": "300 s"}]},
     "verification.scenarios[0].time: 300 s is 3e+06 samples of design.sample_time = 0.1 ms, expected at "
     "most 2000000 samples (the simulator's step limit)"),
    # output paths from the config: the name is the folder name
    ("name-with-slash", {"name": "a/b"}, "name: 'a/b' may contain only letters, digits, - and _ (1 to 64 of them)"),
    ("name-script", {"name": "<script>alert(1)</script>"},
     "name: '<script>alert(1)</script>' may contain only letters, digits, - and _ (1 to 64 of them)"),
    ("name-dotdot", {"name": ".."}, "name: '..' may contain only letters, digits, - and _ (1 to 64 of them)"),
    ("name-absolute", {"name": "/tmp/x"},
     "name: '/tmp/x' may contain only letters, digits, - and _ (1 to 64 of them)"),
    ("missing-mass", {"load.mass": DELETE}, "load.mass: missing required value (moving mass of the load (piston "
                                            "and rod included unless given separately): a mass (kg), e.g. '500 kg')"),
]


@pytest.mark.parametrize("changes, message", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_run_rejects_bad_values(tmp_path, monkeypatch, capsys, changes, message):
    monkeypatch.chdir(tmp_path)
    write_config(tmp_path, changes, "bad.yaml")
    rc, out, err = _run_cli(["run", "bad.yaml", "--quiet"], capsys)  # default output reports/<name>
    assert (rc, out, err) == (2, "", f"servo-design: error: {message}\n")
    _only(tmp_path, ["bad.yaml"])


def test_near_the_stroke_ends_is_accepted(tmp_path):
    from servo_design.config import load_config
    cfg = load_config(write_config(tmp_path, {"operating_grid.positions": ["0.01 mm", "499.99 mm"]}))
    assert cfg.grid_positions.tolist() == pytest.approx([1e-5, 0.49999])


# --- the output folder: `run` replaces it as a whole, so it must not hold anything else
def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("command", ["run", "sweep"])
@pytest.mark.parametrize("out, message", [
    ("notes.txt", "--out: notes.txt is a file, expected a folder (it is replaced by the run)"),
    (".", "--out: . holds the config file, expected a separate output folder (it is replaced by the run)"),
    ("..", "--out: .. holds the config file, expected a separate output folder (it is replaced by the run)"),
    ("data", "--out: data holds measurement.csv and no servo-design manifest (.servo-design-manifest.json), "
             "expected a new or empty folder or an unchanged earlier output of servo-design (it is replaced by the "
             "run; move those away or choose another folder)"),
], ids=["file", "cwd", "parent", "foreign-folder"])
def test_out_folder_guard(tmp_path, monkeypatch, capsys, command, out, message):
    proj = tmp_path / "proj"
    proj.mkdir()
    monkeypatch.chdir(proj)
    write_config(proj)
    (proj / "notes.txt").write_text("keep me")
    (proj / "data").mkdir()
    (proj / "data" / "measurement.csv").write_text("t,x\n0,0\n")
    before = _tree(tmp_path)
    rc, stdout, err = _run_cli([command, "cfg.yaml", "--out", out, "--quiet"], capsys)
    assert (rc, stdout, err) == (2, "", f"servo-design: error: {message}\n")
    assert _tree(tmp_path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["proj"]


def test_out_folder_guard_holds_cwd_from_elsewhere(tmp_path, monkeypatch, capsys):
    # the config elsewhere, the output folder an ancestor of the working folder
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    cfg = write_config(tmp_path / "a")
    monkeypatch.chdir(work)
    rc, out, err = _run_cli(["run", str(cfg), "--out", str(tmp_path), "--quiet"], capsys)
    assert rc == 2 and out == ""
    assert err == (f"servo-design: error: --out: {tmp_path} holds the config file, expected a separate output "
                   "folder (it is replaced by the run)\n")
    assert cfg.is_file() and work.is_dir()


def test_valve_too_small_is_a_warning_not_an_error(tmp_path):
    # docs/hardening.md lists "a valve too small to reach the requested bandwidth" among the impossible combinations;
    # the config layer reports it as a warning (the run still shows what the valve reaches): checked here
    # exactly, and through a real run in test_hardening_faults.py (it reaches results.json and the report)
    from servo_design.config import load_config
    cfg = load_config(write_config(tmp_path, {"valve.natural_frequency": "20 Hz"}))
    assert cfg.warnings == ["valve.natural_frequency: 20 Hz is below 3 x the requested bandwidth 8 Hz; the valve "
                            "will limit the loop (valve too small)"]


def test_default_output_folder_is_guarded_too(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    write_config(tmp_path)
    (tmp_path / "reports" / "hardening").mkdir(parents=True)
    (tmp_path / "reports" / "hardening" / "thesis.tex").write_text("not a report")
    rc, out, err = _run_cli(["run", "cfg.yaml", "--quiet"], capsys)
    assert (rc, out) == (2, "")
    assert err == ("servo-design: error: output folder (default): reports/hardening holds thesis.tex and no "
                   "servo-design manifest (.servo-design-manifest.json), expected a new or empty folder or an "
                   "unchanged earlier output of servo-design (it is replaced by the run; move those away or choose "
                   "another folder)\n")
    assert (tmp_path / "reports" / "hardening" / "thesis.tex").read_text() == "not a report"


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="needs /dev/zero")
def test_endless_file_is_read_bounded(tmp_path, monkeypatch, capsys):
    # a character device reports size 0 and never ends: the reader stops after MAX_BYTES + 1 bytes
    monkeypatch.chdir(tmp_path)
    rc, out, err = _run_cli(["run", "/dev/zero", "--out", "out", "--quiet"], capsys)
    assert (rc, out, err) == (2, "", "servo-design: error: /dev/zero: file is more than 1 MB, expected at most 1 MB\n")
    assert list(tmp_path.iterdir()) == []


def test_derived_no_load_velocities_are_the_flow_balance(tmp_path):
    # the valve-too-small warning and `check` rest on these; for a differential cylinder the supply drop does
    # not split equally over the two lands (only for alpha = 1): extend 457.8 mm/s, retract 374.9 mm/s
    from servo_design.config import load_config
    d = load_config(write_config(tmp_path)).derived()
    got = (d["v_max_extend"], d["v_max_retract"])
    if got != pytest.approx((V_MAX_EXTEND, V_MAX_RETRACT), rel=1e-9):
        pytest.fail(f"config.derived_figures gives {got[0]:.4g} / {got[1]:.4g} m/s (supply drop split equally "
                     f"over both lands), the flow balance {V_MAX_EXTEND:.4g} / {V_MAX_RETRACT:.4g} m/s: "
                     "docs/hardening.md, fix 7")
