"""``servo-design simulate``, through the CLI as a subprocess.

- The CLI equals the API (``servo_design.simulate`` on the same plant, controller and
  scenario, built here through the public stages) to 1e-12: a reference file (with an
  F_ext column in kN), a ``--profile`` entry, and an open-loop command file.
- Open loop against an independent reference: constant valve commands on a plant at
  rest reach the steady flow-balance velocity u_v * V_MAX (hand-worked in
  tests/test_hardening_base.py), and a command beyond the limit is applied saturated.
- Every bad input file: exit 2, one line on stderr naming the file (row, column), no
  traceback, nothing written.

The config is the small one of the hardening tests (one grid point, one PID).
"""
from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import servo_design as sd
from servo_design.config import ConfigError, parse_config
from servo_design.controller import open_loop
from servo_design.cli import main
from servo_design.datafiles import MAX_BYTES
from test_hardening_base import BASE, V_MAX_EXTEND, V_MAX_RETRACT, mutated, write_config

ROOT = Path(__file__).resolve().parents[1]


def _cli(args, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "servo_design.cli", "simulate", *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})


def _run(args, cwd: Path) -> tuple[int, str, str]:
    p = _cli(args, cwd)
    out, err = p.communicate(timeout=300)
    return p.returncode, out, err


def _write(path: Path, rows: list[list], header: list[str]) -> Path:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return path


def _trajectory(path: Path) -> tuple[list[str], np.ndarray]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array([[float(v) for v in r] for r in rows[1:]])


def _api_columns(sim, plant) -> np.ndarray:
    """The trajectory.csv columns from an API result, computed here (t, r, states, p_L, u_v, F_ext)."""
    x = np.asarray(sim.x)
    p_l = x[:, 2] - plant.area_ratio * x[:, 3]
    return np.column_stack([sim.t, sim.r, x, p_l, sim.u, sim.F_ext])


def _api_pid(plant, cfg):
    grid = sd.linearize_grid(plant, cfg.grid_positions, load_pressures=[0.0], outputs=("x_p",))
    # designed as the run designs it: robust over the box's corners
    corners = [g for _, g in sd.corner_grids(plant, cfg.grid_positions, cfg.robustness, load_pressures=[0.0])]
    return sd.schedule(sd.design_grid(grid, cfg.design_specs(), ["pid"], robust=corners), "pid")


def _same(cli: np.ndarray, api: np.ndarray) -> None:
    assert cli.shape == api.shape
    scale = np.maximum(np.max(np.abs(api), axis=0), 1e-300)
    assert np.max(np.abs(cli - api) / scale) <= 1e-12


@pytest.fixture(scope="module")
def cfg_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("simulate")
    write_config(d)
    return d


# --------------------------------------------------------------------------- CLI equals API
def test_reference_file_cli_equals_api(cfg_dir):
    """r in mm and F_ext in kN through the CLI; the same signal in SI through sd.simulate."""
    t = [0.0, 0.05, 0.15, 0.25]
    r_mm = [250.0, 250.0, 253.0, 253.0]
    f_kn = [0.0, 0.0, 2.0, 2.0]
    ref = _write(cfg_dir / "ref <&>.csv", [list(v) for v in zip(t, r_mm, f_kn)], ["t [s]", "r [mm]", "F_ext [kN]"])
    rc, out, err = _run(["cfg.yaml", "--reference", ref.name, "--out", "ref_out"], cfg_dir)
    assert rc == 0, err
    header, cli = _trajectory(cfg_dir / "ref_out" / "trajectory.csv")
    assert header == ["t [s]", "r [m]", "x_p [m]", "v_p [m/s]", "p_A [Pa]", "p_B [Pa]", "x_v [-]", "v_v [1/s]",
                      "p_L [Pa]", "u_v [-]", "F_ext [N]"]

    cfg = sd.load_config(cfg_dir / "cfg.yaml")
    plant = cfg.build_plant()
    sc = sd.make_scenario("sampled", times=tuple(t), values=tuple(v * 1e-3 for v in r_mm),
                          forces=tuple(f * 1e3 - plant.load.force for f in f_kn), duration=t[-1])
    sim = sd.simulate(plant, _api_pid(plant, cfg), sc)
    api = _api_columns(sim, plant)
    _same(cli, api)
    assert cli[-1, -1] == 2000.0 and cli[0, 2] == 0.25          # F_ext in N, start at the first reference value
    e = api[:, 1] - api[:, 2]
    assert f"following error: max {np.max(np.abs(e)) * 1e3:.4g} mm, RMS {np.sqrt(np.mean(e * e)) * 1e3:.4g} mm" in out
    html = (cfg_dir / "ref_out" / "report.html").read_text()
    assert "ref &lt;&amp;&gt;.csv" in html and "ref <&>" not in html      # autoescaped
    assert "following error, max" in html
    names = sorted(p.name for p in (cfg_dir / "ref_out").iterdir())
    assert names == sorted([".servo-design-manifest.json", "trajectory.csv", "report.html", "position.png",
                            "valve.png", "pressures.png", "following_error.png"])
    # the output format reads back as an input: trajectory.csv as a reference gives the same run
    rc, _, err = _run(["cfg.yaml", "--reference", "ref_out/trajectory.csv", "--out", "again"], cfg_dir)
    assert rc == 0, err
    assert np.array_equal(_trajectory(cfg_dir / "again" / "trajectory.csv")[1], cli)


def test_profile_cli_equals_api(cfg_dir):
    """A verification-style step entry; the default folder reports/<name>-simulate."""
    rc, out, err = _run(["cfg.yaml", "--profile", "{type: step, size: 4 mm, duration: 0.2 s}", "--controller",
                         "pid"], cfg_dir)
    assert rc == 0, err
    folder = cfg_dir / "reports" / "hardening-simulate"
    _, cli = _trajectory(folder / "trajectory.csv")
    cfg = sd.load_config(cfg_dir / "cfg.yaml")
    plant = cfg.build_plant()
    sc = sd.make_scenario("step", size=4e-3, direction="extend", start=0.25, duration=0.2)
    sim = sd.simulate(plant, _api_pid(plant, cfg), sc)
    _same(cli, _api_columns(sim, plant))
    assert np.all(cli[:, 1] == 0.254)
    assert f"done: {Path('reports') / 'hardening-simulate'}" in out
    assert '"kind": "simulate"' in (folder / ".servo-design-manifest.json").read_text()


# --------------------------------------------------------------------------- open loop
def test_open_loop_flow_balance_and_saturation(cfg_dir):
    """+0.2, then 1.5 (saturated to 1), then -0.2: steady velocities u V_MAX of the hand-worked flow balance."""
    rows = [[0.0, 0.2], [0.4, 0.2], [0.401, 1.5], [0.6, 1.5], [0.601, -0.2], [1.0, -0.2]]
    cmd = _write(cfg_dir / "cmd.csv", rows, ["t [s]", "u_v [-]"])
    rc, out, err = _run(["cfg.yaml", "--command", cmd.name, "--out", "ol"], cfg_dir)
    assert rc == 0, err
    assert "following error" not in out
    header, d = _trajectory(cfg_dir / "ol" / "trajectory.csv")
    t, x_p, v_p, u_v = d[:, 0], d[:, 2], d[:, 3], d[:, header.index("u_v [-]")]
    assert x_p[0] == 0.25 and v_p[0] == 0.0                        # at rest, mid-stroke
    segments = ((0.4, 0.2, 0.2 * V_MAX_EXTEND), (0.6, 1.0, V_MAX_EXTEND), (1.0, -0.2, -0.2 * V_MAX_RETRACT))
    for t_end, u, v_ref in segments:
        k = np.searchsorted(t, t_end - 1e-9)
        window = slice(k - 50, k)                                  # the last 50 ms of each segment
        assert np.all(u_v[window] == u)
        v = (x_p[k - 1] - x_p[k - 51]) / (t[k - 1] - t[k - 51])    # mean velocity over the window
        assert abs(v - v_ref) < 0.015 * abs(v_ref), (t_end, v, v_ref)
    # and the CLI equals the API's open loop
    cfg = sd.load_config(cfg_dir / "cfg.yaml")
    plant = cfg.build_plant()
    sc = sd.make_scenario("sampled", times=tuple(r[0] for r in rows), values=tuple(r[1] for r in rows),
                          signal="u_v", duration=1.0)
    sim = sd.simulate(plant, open_loop(cfg.design["sample_time"]), sc)
    _same(d, _api_columns(sim, plant))


def test_simulation_initial(tmp_path, monkeypatch, capsys):
    """simulation.initial sets x_p, p_A, p_B of the start; outside the stroke is a config error."""
    write_config(tmp_path, {"simulation": {"initial": {"x_p": "100 mm", "p_A": "50 bar", "p_B": "60 bar"}}})
    _write(tmp_path / "cmd.csv", [[0.0, 0.0], [0.02, 0.0]], ["t [s]", "u_v [-]"])
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "cfg.yaml", "--command", "cmd.csv", "--out", "o"]) == 0, capsys.readouterr().err
    _, d = _trajectory(tmp_path / "o" / "trajectory.csv")
    assert (d[0, 2], d[0, 4], d[0, 5]) == (0.1, 5e6, 6e6)
    with pytest.raises(ConfigError, match=r"^simulation.initial.x_p: 600 mm is outside the stroke"):
        parse_config(mutated({"simulation": {"initial": {"x_p": "600 mm"}}}))


def test_chirp_scenario():
    """Instantaneous frequency f0 -> f1 (from zero crossings), and the entry through the config."""
    c = sd.make_scenario("chirp", amplitude=1e-3, f0=1.0, f1=9.0, duration=2.0, start=0.2)
    t = np.linspace(0.0, 2.0, 200001)
    r, rdot = c.reference(t, 0.5)
    s = r - 0.2
    pos = s > 0
    zc = t[1:][pos[1:] != pos[:-1]]
    # the phase is quadratic, so half a cycle between crossings is the frequency at their midpoint
    f_half = 0.5 / np.diff(zc)
    mid = 0.5 * (zc[1:] + zc[:-1])
    assert np.allclose(f_half, 1.0 + 4.0 * mid, rtol=2e-3)
    assert np.allclose(rdot[1:-1], np.gradient(r, t)[1:-1], atol=1e-3 * np.max(np.abs(rdot)))
    cfg = parse_config(mutated({"verification.scenarios": [{"type": "chirp", "amplitude": "2 mm", "f0": "1 Hz",
                                                            "f1": "5 Hz", "duration": "1 s"}]}))
    assert cfg.scenarios == [{"type": "chirp", "amplitude": 0.002, "f0": 1.0, "f1": 5.0, "duration": 1.0}]
    with pytest.raises(ConfigError, match=r"^verification.scenarios\[0\].duration: missing required value"):
        parse_config(mutated({"verification.scenarios": [{"type": "chirp", "amplitude": "2 mm", "f0": "1 Hz",
                                                          "f1": "5 Hz"}]}))


# --------------------------------------------------------------------------- bad input
#: Bad CSV files (the rules of docs/simulate.md), each through a subprocess: (id, option, file name, bytes, message after "error: ").
BAD = [
    ("missing-column", "--command", "c.csv", b"t [s],x [-]\n0,0\n1,0\n",
     "c.csv: no column u_v, expected columns t [s], u_v [-] (found: t [s], x [-])"),
    ("time-not-increasing", "--command", "c.csv", b"t [s],u_v [-]\n0,0\n0.5,0\n0.5,0.1\n",
     "c.csv: row 4, column t [s]: 0.5 s is not after the previous row's 0.5 s, expected strictly increasing times"),
    ("nan", "--reference", "r.csv", b"t [s],r [mm]\n0,250\n1,nan\n",
     "r.csv: row 3, column r [mm]: nan is not a finite number"),
    ("wrong-unit", "--reference", "r.csv", b"t [s],r [bar]\n0,250\n1,250\n",
     "r.csv: column r [bar]: unit bar has the wrong dimension, expected a length (m)"),
    ("empty", "--command", "c.csv", b"",
     "c.csv: empty, expected a header row such as 't [s], u_v [-]' and data rows"),
    ("not-utf8", "--command", "c.csv", b"t [s],u_v [-]\n0,0\n1,\xff\n", "c.csv: not UTF-8 text (byte 20)"),
    ("too-big", "--command", "c.csv", None, f"c.csv: file is 20.0 MB, expected at most {MAX_BYTES / 1e6:g} MB"),
]
#: More bad files and usage errors, through cli.main in this process (the same code, without ~2 s of imports).
BAD_IN_PROCESS = [
    ("not-a-number", ["--command", "c.csv"], b"t [s],u_v [-]\n0,0\n1,half\n",
     "c.csv: row 3, column u_v [-]: 'half' is not a number"),
    ("no-unit", ["--command", "c.csv"], b"t [s],u_v\n0,0\n1,0\n",
     "c.csv: row 1, column 2: 'u_v' is not a name with its unit in brackets, expected e.g. 't [s]', 'u_v [-]', "
     "'r [mm]'"),
    ("one-row", ["--command", "c.csv"], b"t [s],u_v [-]\n0,0\n",
     "c.csv: 1 data row, expected at least 2 samples below the header"),
    ("ragged-row", ["--command", "c.csv"], b"t [s],u_v [-]\n0,0\n1,0,3\n",
     "c.csv: row 3: 3 values, expected 2 (one per column of the header)"),
    ("force-unit", ["--command", "c.csv"], b"t [s],u_v [-],F_ext [mm]\n0,0,0\n1,0,0\n",
     "c.csv: column F_ext [mm]: unit mm has the wrong dimension, expected a force (N)"),
    ("negative-time", ["--command", "c.csv"], b"t [s],u_v [-]\n-1,0\n1,0\n",
     "c.csv: row 2, column t [s]: -1 s is negative, expected times >= 0"),
    ("too-long", ["--command", "c.csv"], b"t [s],u_v [-]\n0,0\n3000,0\n",
     "c.csv: column t: the last time 3000 s is 3e+06 samples of design.sample_time = 1 ms, expected at most "
     "2000000 samples (the simulator's step limit)"),
    ("missing-file", ["--command", "nothere.csv"], None,
     "nothere.csv: cannot read the file (No such file or directory)"),
    ("profile-unknown-key", ["--profile", "{type: step, sise: 5 mm}"], None,
     "--profile.sise: unknown key for a step scenario (did you mean 'size'?)"),
    ("profile-yaml", ["--profile", "{type: step, size: [5 mm}"], None,
     "--profile: YAML syntax error at line 1, column 25: expected ',' or ']', but got '}'"),
    ("profile-wrong-loop", ["--profile", "{type: force_step, size: 1 kN}"], None,
     "--profile.type: force_step does not fit a position loop, expected step (or load_step, hold)"),
    ("profile-outside-stroke", ["--profile", "{type: step, size: 5 mm, position: 600 mm}"], None,
     "--profile.position: 600 mm is outside the stroke, expected 0 ... 500 mm"),
    ("unknown-controller", ["--profile", "{type: step, size: 5 mm}", "--controller", "lqr"], None,
     "--controller: 'lqr' is not one of design.controllers (pid)"),
    ("open-loop-reference", ["--profile", "{type: step, size: 5 mm}", "--open-loop"], None,
     "--open-loop: given with a reference, expected --command FILE.csv (the valve command of an open-loop run)"),
]


@pytest.fixture(scope="module")
def bad_runs(tmp_path_factory) -> dict:
    """The subprocess cases started at once (each is a fresh interpreter: ~2 s of imports), then collected."""
    runs = {}
    for case, option, name, data, _ in BAD:
        d = tmp_path_factory.mktemp(case)
        write_config(d)
        f = d / name
        if data is None:                      # sparse: the size check comes before any read
            with open(f, "wb") as fh:
                fh.truncate(MAX_BYTES + 1)
        else:
            f.write_bytes(data)
        runs[case] = (d, sorted(p.name for p in d.iterdir()), _cli(["cfg.yaml", option, name, "--out", "o"], d))
    done = {}
    for case, (d, before, p) in runs.items():
        out, err = p.communicate(timeout=300)
        done[case] = (d, before, p.returncode, out, err)
    return done


@pytest.mark.parametrize("case, message", [(c[0], c[4]) for c in BAD], ids=[c[0] for c in BAD])
def test_bad_csv_subprocess_one_line_exit_2_nothing_written(bad_runs, case, message):
    d, before, rc, out, err = bad_runs[case]
    assert rc == 2, err
    assert err == f"servo-design: error: {message}\n"
    assert out == "" and "Traceback" not in err
    assert sorted(p.name for p in d.iterdir()) == before            # no output folder, no lock, no temporary


@pytest.mark.parametrize("argv, data, message", [c[1:] for c in BAD_IN_PROCESS], ids=[c[0] for c in BAD_IN_PROCESS])
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, monkeypatch, capsys, argv, data, message):
    write_config(tmp_path)
    if data is not None:
        (tmp_path / "c.csv").write_bytes(data)
    before = sorted(p.name for p in tmp_path.iterdir())
    monkeypatch.chdir(tmp_path)
    rc = main(["simulate", "cfg.yaml", *argv])
    out, err = capsys.readouterr()
    assert rc == 2, err
    assert err == f"servo-design: error: {message}\n"
    assert out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_out_folder_guard(tmp_path, monkeypatch, capsys):
    """As for run: a folder holding a file of the user's is refused before any work; the input file is protected."""
    write_config(tmp_path)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    _write(tmp_path / "c.csv", [[0.0, 0.0], [0.01, 0.0]], ["t [s]", "u_v [-]"])
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "cfg.yaml", "--command", "c.csv", "--out", "mine"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("servo-design: error: --out: mine holds notes.txt and no servo-design manifest"), err
    assert sorted(p.name for p in (tmp_path / "mine").iterdir()) == ["notes.txt"]
    assert main(["simulate", "cfg.yaml", "--command", "c.csv", "--out", "."]) == 2
    assert "holds the config file" in capsys.readouterr().err
