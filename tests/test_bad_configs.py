"""Bad-input suite: broken configs, each with its exact one-line message.

Each case mutates the bundled industrial example (a valid config) in one place,
writes it as YAML and checks the exact ConfigError text and key path; the CLI
cases check exit code 2, the message on stderr, no traceback and no output.
Expected numbers are worked out by hand in the comments (independent of the
code under test).
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from servo_design.cli import main
from servo_design.config import ConfigError, load_config
from test_hardening_base import DELETE
from test_hardening_base import mutated as _mutated

EXAMPLE = Path(__file__).resolve().parent.parent / "servo_design" / "examples" / "industrial-63-36.yaml"
BASE = yaml.safe_load(EXAMPLE.read_text())


def mutated(changes: dict) -> dict:
    """The example with ``{"a.b.c": value}`` set (or deleted with DELETE)."""
    return _mutated(changes, BASE)


# (id, changes, expected path, expected message)
CASES = [
    # --- wrong units or dimensions
    ("pressure-as-length", {"supply.pressure": "210 mm"}, "supply.pressure",
     "supply.pressure: '210 mm' has unit mm, expected a pressure (Pa)"),
    ("flow-per-time", {"valve.rated_flow": "40 l/min/s"}, "valve.rated_flow",
     "valve.rated_flow: '40 l/min/s' has unit l/min/s, expected a flow (m^3/s)"),
    ("bore-as-mass", {"cylinder.bore": "63 kg"}, "cylinder.bore",
     "cylinder.bore: '63 kg' has unit kg, expected a length (m)"),
    ("frequency-as-time", {"valve.natural_frequency": "80 s"}, "valve.natural_frequency",
     "valve.natural_frequency: '80 s' has unit s, expected a frequency (Hz)"),
    ("unknown-unit", {"load.mass": "500 kgg"}, "load.mass",
     "load.mass: cannot read the unit 'kgg' of '500 kgg', expected a mass (kg), e.g. '500 kg'"),
    ("decimal-comma", {"cylinder.bore": "63,5 mm"}, "cylinder.bore",
     "cylinder.bore: cannot read '63,5 mm': use a decimal point, expected a length (m), e.g. '63 mm'"),
    ("no-number", {"cylinder.stroke": "mm"}, "cylinder.stroke",
     "cylinder.stroke: cannot read 'mm' as a quantity, expected a length (m), e.g. '500 mm'"),
    ("angle-for-ratio", {"valve.lap": "5 deg"}, "valve.lap",
     "valve.lap: '5 deg' has unit deg, expected a dimensionless number"),
    ("percent-for-angle", {"design.specs.phase_margin": "60 %"}, "design.specs.phase_margin",
     "design.specs.phase_margin: '60 %' has unit %, expected an angle (deg)"),
    ("dbm-for-db", {"design.specs.gain_margin": "6 dBm"}, "design.specs.gain_margin",
     "design.specs.gain_margin: '6 dBm' has unit dBm, expected a gain in dB, e.g. '6 dB'"),
    ("bool-for-quantity", {"cylinder.bore": True}, "cylinder.bore",
     "cylinder.bore: True is not a quantity, expected a length (m), e.g. '63 mm'"),
    ("list-for-quantity", {"load.mass": [500]}, "load.mass",
     "load.mass: [500] is not a quantity, expected a mass (kg), e.g. '500 kg'"),
    ("time-for-grid-position", {"operating_grid.positions": ["50 mm", "1 s"]}, "operating_grid.positions[1]",
     "operating_grid.positions[1]: '1 s' has unit s, expected a length (m)"),
    ("scenario-force-as-length", {"verification.scenarios": [{"type": "load_step", "force": "5 mm"}]},
     "verification.scenarios[0].force",
     "verification.scenarios[0].force: '5 mm' has unit mm, expected a force (N)"),
    # --- unknown keys, with did-you-mean
    ("typo-bore", {"cylinder.bor": "63 mm"}, "cylinder.bor", "cylinder.bor: unknown key (did you mean 'bore'?)"),
    ("typo-section", {"cylindr": {"bore": "63 mm"}}, "cylindr", "cylindr: unknown key (did you mean 'cylinder'?)"),
    ("typo-nested", {"lines.a.lenght": "1 m"}, "lines.a.lenght", "lines.a.lenght: unknown key (did you mean 'length'?)"),
    ("typo-spec", {"design.specs.phase_margn": "45 deg"}, "design.specs.phase_margn",
     "design.specs.phase_margn: unknown key (did you mean 'phase_margin'?)"),
    ("unknown-no-match", {"valve.colour": "blue"}, "valve.colour", "valve.colour: unknown key"),
    ("typo-grid-axis", {"operating_grid.positions": {"start": "50 mm", "stopp": "450 mm", "num": 3}},
     "operating_grid.positions.stopp", "operating_grid.positions.stopp: unknown key (did you mean 'stop'?)"),
    ("typo-scenario-key", {"verification.scenarios": [{"type": "step", "siz": "1 mm"}]},
     "verification.scenarios[0].siz",
     "verification.scenarios[0].siz: unknown key for a step scenario (did you mean 'size'?)"),
    ("typo-choice", {"cylinder.type": "differental"}, "cylinder.type",
     "cylinder.type: 'differental' is not one of: differential, symmetric (did you mean 'differential'?)"),
    ("typo-controller", {"design.controllers": ["pid", "lqq"]}, "design.controllers[1]",
     "design.controllers[1]: 'lqq' is not a controller: pid, pi, p, lqi, lqr, state_feedback, or a mapping "
     "{name, type: pid|state_space, ...} (did you mean 'lqr'?)"),
    ("typo-oil", {"fluid.oil": "ISO VG 47"}, "fluid.oil",
     "fluid.oil: 'ISO VG 47' is not a named oil: ISO VG 32, ISO VG 46, ISO VG 68 (did you mean 'ISO VG 46'?)"),
    ("typo-bulk-model", {"fluid.bulk_modulus": {"model": "le"}}, "fluid.bulk_modulus.model",
     "fluid.bulk_modulus.model: 'le' is not one of: constant, lee, hoffmann, eggerth, air (did you mean 'lee'?)"),
    ("typo-scenario-type", {"verification.scenarios": [{"type": "stp", "size": "1 mm"}]},
     "verification.scenarios[0].type",
     "verification.scenarios[0].type: 'stp' is not a scenario type: step, load_step, ramp, sine, velocity_step, "
     "speed_step, force_step, pressure_step, hold, end_stop, chirp "
     "(did you mean 'step'?)"),
    ("bad-format", {"report.formats": ["html", "docx"]}, "report.formats[1]",
     "report.formats[1]: 'docx' is not a format: html, pdf"),
    ("bad-valve-preset", {"valve.preset": "servo-41"}, "valve.preset",
     "valve.preset: 'servo-41' is not a named valve: servo-40, servo-10-hr, prop-100 (did you mean 'servo-40'?)"),
    # --- missing required values
    ("missing-name", {"name": DELETE}, "name",
     "name: missing required value (run name, used as the output folder name (letters, digits, - and _))"),
    ("missing-bore", {"cylinder.bore": DELETE}, "cylinder.bore",
     "cylinder.bore: missing required value (piston (bore) diameter D: a length (m), e.g. '63 mm')"),
    ("missing-supply", {"supply": DELETE}, "supply",
     "supply: missing required section (a mapping with at least pressure)"),
    ("missing-rated-flow", {"valve.rated_flow": DELETE}, "valve.rated_flow",
     "valve.rated_flow: missing required value (rated flow Q_N per land at full command: a flow (m^3/s), "
     "e.g. '40 l/min'; or give valve.preset: servo-40, servo-10-hr, prop-100)"),
    ("empty-value", {"load.mass": None}, "load.mass",
     "load.mass: no value given, expected a mass (kg), e.g. '500 kg'"),
    ("missing-scenario-size", {"verification.scenarios": [{"type": "step"}]}, "verification.scenarios[0].size",
     "verification.scenarios[0].size: missing required value, expected a length (m)"),
    ("missing-grid-num", {"operating_grid.positions": {"start": "50 mm", "stop": "450 mm"}},
     "operating_grid.positions.num",
     "operating_grid.positions.num: missing required value, expected an integer >= 1"),
    ("section-not-mapping", {"load": [500]}, "load", "load: [500] is not a mapping, expected keys mass, force"),
    # --- non-finite, negative, out of the declared bounds
    ("nan", {"cylinder.stroke": float("nan")}, "cylinder.stroke",
     "cylinder.stroke: nan is not a finite number, expected a length (m)"),
    ("inf-string", {"supply.pressure": "inf bar"}, "supply.pressure",
     "supply.pressure: 'inf bar' is not a finite number, expected a pressure (Pa)"),
    ("overflow", {"supply.pressure": "1e400 bar"}, "supply.pressure",
     "supply.pressure: '1e400 bar' is not a finite number, expected a pressure (Pa)"),
    ("negative-dead-volume", {"cylinder.dead_volume_a": "-0.1 l"}, "cylinder.dead_volume_a",
     "cylinder.dead_volume_a: -0.1 l must be >= 0 l"),
    ("negative-mass", {"load.mass": -5}, "load.mass", "load.mass: -5 kg must be > 0 kg"),
    ("zero-stroke", {"cylinder.stroke": "0 mm"}, "cylinder.stroke", "cylinder.stroke: 0 mm must be > 0 mm"),
    ("lap-100-percent", {"valve.lap": "100 %"}, "valve.lap", "valve.lap: 100 % must be < 100 %"),
    ("negative-frequency", {"valve.natural_frequency": -3}, "valve.natural_frequency",
     "valve.natural_frequency: -3 Hz must be > 0 Hz"),
    ("bad-name", {"name": "../../etc"}, "name",
     "name: '../../etc' may contain only letters, digits, - and _ (1 to 64 of them)"),
    ("grid-num-zero", {"operating_grid.positions": {"start": "50 mm", "stop": "450 mm", "num": 0}},
     "operating_grid.positions.num", "operating_grid.positions.num: 0 is not an integer in 1 ... 200"),
    ("grid-not-increasing", {"operating_grid.positions": ["100 mm", "50 mm"]}, "operating_grid.positions[1]",
     "operating_grid.positions[1]: 50 mm is not greater than the point before (100 mm), expected increasing values"),
    ("edge-factors-length", {"valve.edge_factors": [1, 1, 1]}, "valve.edge_factors",
     "valve.edge_factors: [1, 1, 1] is not a list of 4 numbers"),
    ("edge-factor-negative", {"valve.edge_factors": [1, 1, -0.5, 1]}, "valve.edge_factors[2]",
     "valve.edge_factors[2]: -0.5 must be >= 0"),
    ("seed-negative", {"verification.sensor": {"seed": -1}}, "verification.sensor.seed",
     "verification.sensor.seed: -1 is not an integer in 0 ... 2**32-1"),
    # --- physically impossible combinations
    ("rod-larger-than-bore", {"cylinder.rod": "70 mm"}, "cylinder.rod",
     "cylinder.rod: 70 mm must be smaller than cylinder.bore = 63 mm"),
    ("rod-equals-bore", {"cylinder.rod": "63 mm"}, "cylinder.rod",
     "cylinder.rod: 63 mm must be smaller than cylinder.bore = 63 mm"),
    ("supply-below-tank", {"supply.tank_pressure": "250 bar"}, "supply.pressure",
     "supply.pressure: 210 bar must be greater than supply.tank_pressure = 250 bar"),
    ("supply-equals-tank", {"supply.pressure": "1 bar"}, "supply.pressure",
     "supply.pressure: 1 bar must be greater than supply.tank_pressure = 1 bar"),
    ("grid-outside-stroke", {"operating_grid.positions": {"start": "50 mm", "stop": "550 mm", "num": 3}},
     "operating_grid.positions.stop",
     "operating_grid.positions.stop: 550 mm is outside the stroke, expected 0 ... 500 mm (cylinder.stroke)"),
    ("grid-list-outside-stroke", {"operating_grid.positions": ["-10 mm", "100 mm"]}, "operating_grid.positions[0]",
     "operating_grid.positions[0]: -10 mm is outside the stroke, expected 0 ... 500 mm (cylinder.stroke)"),
    ("no-chamber-volume", {"cylinder.dead_volume_a": 0, "lines.a.length": 0}, "cylinder.dead_volume_a",
     "cylinder.dead_volume_a: 0 l with a 0 l line leaves chamber A without volume at the retracted end, "
     "expected dead plus line volume > 0"),
    # F_max = p_s A_A - p_T A_B = 21e6*3.11725e-3 - 1e5*2.09937e-3 = 65.252 kN;
    # F_min = -(p_s A_B - p_T A_A) = -(44.087 - 0.312) kN = -43.775 kN
    ("load-force-too-large", {"load.force": "80 kN"}, "load.force",
     "load.force: 80 kN cannot be held by the supply, expected -43.775 kN < F < 65.2522 kN "
     "(p_s A_A - p_T A_B and -(p_s A_B - p_T A_A))"),
    ("grid-force-too-large", {"operating_grid.load_pressures": DELETE, "operating_grid.load_forces": ["-50 kN", 0]},
     "operating_grid.load_forces[0]",
     "operating_grid.load_forces[0]: -50 kN cannot be held by the supply, expected -43.775 kN < F < 65.2522 kN"),
    # alpha = (63^2 - 36^2)/63^2 = 0.673469; p_T - alpha p_s = 1 - 141.43 = -140.429 bar; p_s - alpha p_T = 209.327 bar
    ("grid-load-pressure-too-large", {"operating_grid.load_pressures": [0, "250 bar"]},
     "operating_grid.load_pressures[1]",
     "operating_grid.load_pressures[1]: 250 bar cannot be held by the supply, expected -140.429 bar < p_L < "
     "209.327 bar (p_T - alpha p_s ... p_s - alpha p_T)"),
    ("both-load-axes", {"operating_grid.load_forces": [0]}, "operating_grid.load_forces",
     "operating_grid.load_forces: give load_pressures or load_forces, not both"),
    # 1/(10 * 8 Hz) = 12.5 ms
    ("sample-time-too-slow", {"design.sample_time": "20 ms", "design.specs.bandwidth": "8 Hz"}, "design.sample_time",
     "design.sample_time: 20 ms is too slow for design.specs.bandwidth = 8 Hz, expected <= 12.5 ms "
     "(10 samples per period)"),
    ("force-loop-without-pressure", {"design.loop": "force", "design.measured": ["x_p"]}, "design.measured",
     "design.measured: a force loop needs its signal F_L or p_L among design.measured = [x_p]"),
    ("detail-point-outside-grid", {"report.detail_points": [[5, 0]]}, "report.detail_points[0]",
     "report.detail_points[0]: [5, 0] is outside the 5 x 3 grid, expected indices 0 ... 4 and 0 ... 2"),
    ("step-larger-than-stroke", {"verification.scenarios": [{"type": "step", "size": "0.6 m"}]},
     "verification.scenarios[0].size",
     "verification.scenarios[0].size: 600 mm does not fit in the stroke, expected less than 500 mm"),
]


@pytest.mark.parametrize("changes, path, message", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_config_message(tmp_path, changes, path, message):
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(mutated(changes), sort_keys=False))
    with pytest.raises(ConfigError) as info:
        load_config(f)
    assert str(info.value) == message
    assert info.value.path == path
    assert "\n" not in str(info.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]


def test_suite_is_large_enough():
    assert len(CASES) >= 40
    assert len({c[0] for c in CASES}) == len(CASES)


def test_the_base_is_valid():
    load_config(EXAMPLE)


# (id, YAML text, expected message); the file is called bad.yaml
TEXT_CASES = [
    ("syntax-error", "name: x\n  bad: [", "bad.yaml: YAML syntax error at line 2, column 6: mapping values are "
                                          "not allowed here"),
    ("unclosed-flow", "name: x\nsupply: {pressure: 210 bar\n",
     "bad.yaml: YAML syntax error at line 3, column 1: expected ',' or '}', but got '<stream end>'"),
    ("tab-indent", "name: x\nsupply:\n\tpressure: 210 bar\n",
     "bad.yaml: YAML syntax error at line 3, column 1: found character '\\t' that cannot start any token"),
    ("duplicate-key", "name: a\nsupply: {pressure: 210 bar}\nname: b\n",
     "name: duplicate key at line 3 (first given at line 1)"),
    ("duplicate-nested-key", "name: a\ncylinder:\n  bore: 63 mm\n  bore: 80 mm\n",
     "cylinder.bore: duplicate key at line 4 (first given at line 3)"),
    ("deep-nesting", "name: x\nsupply: " + "[" * 40 + "]" * 40 + "\n",
     "supply[0][0][0][0][0][0][0][0][0][0][0][0]: nesting deeper than 12 levels"),
    ("very-deep-nesting", "a: " + "[" * 5000 + "]" * 5000, "bad.yaml: nesting deeper than 12 levels"),
    ("alias-bomb", "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [{', '.join(['*' + p] * 10)}]\n" for p, c in zip("abcdef", "bcdefg")),
     "bad.yaml: too many YAML nodes (more than 50000, aliases expanded)"),
    ("python-object", "name: !!python/object/apply:os.system ['echo hi']\n",
     "bad.yaml: YAML syntax error at line 1, column 7: could not determine a constructor for the tag "
     "'tag:yaml.org,2002:python/object/apply:os.system'"),
    ("top-level-list", "- name: x\n", "bad.yaml: the top level is list, expected a mapping of sections "
                                      "(name, supply, valve, cylinder, load, ...)"),
    ("empty-file", "", "bad.yaml: the file is empty, expected a mapping of sections"),
    ("comment-only", "# nothing\n", "bad.yaml: the file is empty, expected a mapping of sections"),
]


@pytest.mark.parametrize("text, message", [c[1:] for c in TEXT_CASES], ids=[c[0] for c in TEXT_CASES])
def test_bad_yaml_text(tmp_path, monkeypatch, text, message):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as info:
        load_config("bad.yaml")
    assert str(info.value) == message


def test_file_too_large(tmp_path):
    f = tmp_path / "big.yaml"
    f.write_text("name: x\ndescription: '" + "x" * 1_100_000 + "'\n")
    with pytest.raises(ConfigError, match=r"big.yaml: file is 1.1 MB, expected at most 1 MB$"):
        load_config(f)


def test_not_utf8(tmp_path):
    f = tmp_path / "bin.yaml"
    f.write_bytes(b"name: \xff\xfe\n")
    with pytest.raises(ConfigError, match=r"bin.yaml: not UTF-8 text \(byte 6\)$"):
        load_config(f)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match=r"nope.yaml: cannot read the file \(No such file or directory\)$"):
        load_config(tmp_path / "nope.yaml")


# --- the CLI on bad configs: exit 2, one line on stderr, no traceback, nothing written
CLI_SAMPLE = [c for c in CASES if c[0] in ("pressure-as-length", "typo-bore", "rod-larger-than-bore",
                                           "negative-dead-volume", "grid-outside-stroke", "missing-bore",
                                           "nan", "sample-time-too-slow")]


@pytest.mark.parametrize("changes, path, message", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_cli_check_exit_code_2(tmp_path, capsys, changes, path, message):
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(mutated(changes), sort_keys=False))
    assert main(["check", str(f)]) == 2
    out, err = capsys.readouterr()
    assert (out, err) == ("", f"servo-design: error: {message}\n")


@pytest.mark.parametrize("command", ["check", "run"])
@pytest.mark.parametrize("changes, path, message", [c[1:] for c in CLI_SAMPLE], ids=[c[0] for c in CLI_SAMPLE])
def test_cli_exit_code_2(tmp_path, capsys, command, changes, path, message):
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(mutated(changes), sort_keys=False))
    args = [command, str(f)] + (["--out", str(tmp_path / "out")] if command == "run" else [])
    assert main(args) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err == f"servo-design: error: {message}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]


def test_cli_yaml_syntax_error(tmp_path, capsys):
    f = tmp_path / "bad.yaml"
    f.write_text("name: [x\n")
    assert main(["check", str(f)]) == 2
    out, err = capsys.readouterr()
    assert err.startswith(f"servo-design: error: {f}: YAML syntax error at line 2, column 1: ")
    assert err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize("case", ["typo-bore", "grid-outside-stroke"])
def test_cli_subprocess(tmp_path, case):
    changes, path, message = next(c[1:] for c in CASES if c[0] == case)
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(mutated(changes), sort_keys=False))
    r = subprocess.run([sys.executable, "-m", "servo_design.cli", "run", str(f), "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2
    assert r.stdout == ""
    assert r.stderr == f"servo-design: error: {message}\n"
    assert "Traceback" not in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]


# --- doubtful but possible configs: accepted, with an exact warning
# (id, changes, expected warnings)
WARN_CASES = [
    # 3 x 8 Hz = 24 Hz > 20 Hz
    ("valve-too-slow", {"valve.natural_frequency": "20 Hz", "design.specs.bandwidth": "8 Hz"},
     ["valve.natural_frequency: 20 Hz is below 3 x the requested bandwidth 8 Hz; the valve will limit the loop "
      "(valve too small)"]),
    # v_max = Q_N sqrt((210 - 1)/2/35) / A_A = 666.7e-6 * 1.7279 / 3.1172e-3 = 369.5 mm/s;
    # needed: 2 pi 8 Hz 10 mm = 502.7 mm/s
    ("valve-flow-too-small", {"verification.scenarios": [{"type": "step", "size": "10 mm"}],
                              "design.specs.bandwidth": "8 Hz"},
     ["valve.rated_flow: 40 l/min moves the piston at most 458 mm/s, a 10 mm step at 8 Hz bandwidth needs "
      "503 mm/s: the valve saturates (too small for the requested bandwidth)"]),
    # 8 Hz demanded > f_h,min / 3 with a 5 t load: f_h,min = 32.5 Hz * sqrt(500/5000) = 10.3 Hz (oil mass aside)
    ("bandwidth-above-hydraulic-resonance", {"load.mass": "5000 kg", "design.specs.bandwidth": "8 Hz",
                                             "verification.scenarios": [{"type": "step", "size": "1 mm"}]},
     ["design.specs.bandwidth: 8 Hz is above a third of the lowest hydraulic natural frequency 10.3 Hz; expect "
      "to need state feedback (or not to reach it)"]),
    # 1/(5 f_h,max) = 1/(5 * 54.7 Hz) = 3.7 ms < 5 ms; bandwidth 1 Hz keeps the sample-time error away
    ("slow-sampling-of-resonance", {"design.sample_time": "5 ms", "design.specs.bandwidth": "1 Hz"},
     ["design.sample_time: 5 ms samples the hydraulic resonance (up to 54.7 Hz) fewer than 5 times per period; "
      "the discrete design may miss it"]),
]


@pytest.mark.parametrize("changes, expected", [c[1:] for c in WARN_CASES], ids=[c[0] for c in WARN_CASES])
def test_warning_message(tmp_path, changes, expected):
    f = tmp_path / "doubtful.yaml"
    f.write_text(yaml.safe_dump(mutated(changes), sort_keys=False))
    assert load_config(f).warnings == expected
