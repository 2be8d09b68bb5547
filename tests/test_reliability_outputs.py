"""Reliability of the output folder, through the CLI as a user runs it.

- Nothing the tool did not write is removed: ``run`` and ``sweep`` refuse (exit 2,
  naming the entries) a folder with a user's file, before any work.
- At every instant ``--out`` is the complete previous report or the complete new
  one: a torture test SIGKILLs ``run`` at 20 random moments of its write phase and
  at each step of the swap, first run included.
- One writer per folder (a lock naming its holder's pid); a killed run's
  temporary and old folders are removed by the next run; a fallback swap's window
  is repaired; SIGTERM and SIGHUP unwind like Ctrl-C (exit 143, 129).
- ``--out`` below a file, or on a symlink loop: one line, exit 2, before any work.

Each real run is the two-point, one-controller hardening config (a few seconds).
"""
from __future__ import annotations

import os
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from servo_design import outputs
from servo_design.results import results_schema, validate_json
from test_hardening_base import strict_json, write_config

TWO_POINTS = {"operating_grid.positions": ["200 mm", "300 mm"], "report.formats": ["html", "pdf"]}


def _cli(args: list[str], cwd: Path, hook: str | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop(outputs.FAULT_HOOK, None)
    if hook:
        env[outputs.FAULT_HOOK] = hook
    return subprocess.run([sys.executable, "-m", "servo_design.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _one_line(r: subprocess.CompletedProcess) -> str:
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _assert_complete(out: Path, figures: set[str]) -> str:
    """``out`` is a whole report: schema-valid results.json, a readable PDF, every figure, every manifest entry."""
    from pypdf import PdfReader
    doc = strict_json((out / "results.json").read_text(encoding="utf-8"))
    assert validate_json(doc, results_schema()) == []
    assert len(PdfReader(out / "report.pdf").pages) > 0
    assert {p.name for p in (out / "figures").iterdir()} == figures
    manifest = outputs.read_manifest(out)
    assert manifest is not None and outputs.foreign_entries(out) == []
    for rel, e in manifest["entries"].items():
        assert (out / rel).exists(), rel
    return doc["provenance"]["created"]


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """A config, and one complete report of it (module scope: the run is real, about 5-20 s)."""
    tmp = tmp_path_factory.mktemp("reliability")
    cfg = write_config(tmp, TWO_POINTS)
    r = _cli(["run", "cfg.yaml", "--out", "base", "--quiet"], tmp)
    assert r.returncode == 0, r.stderr
    return tmp, cfg, tmp / "base"


def _fresh(project, tmp_path: Path, with_report: bool = True) -> Path:
    root, cfg, base = project
    shutil.copy(cfg, tmp_path / "cfg.yaml")
    if with_report:
        shutil.copytree(base, tmp_path / "out")
    return tmp_path / "out"


# --- 1. no lost files ---------------------------------------------------------------------------------
def test_run_refuses_an_earlier_report_holding_a_users_note(project, tmp_path):
    out = _fresh(project, tmp_path)
    (out / "notes.txt").write_text("my sign-off notes")
    before = _tree(tmp_path)
    t0 = time.monotonic()
    r = _cli(["run", "cfg.yaml", "--out", "out", "--quiet"], tmp_path)
    assert r.returncode == 2
    assert _one_line(r).startswith("servo-design: error: --out: out holds entries servo-design did not write: "
                                   "notes.txt, expected")
    assert _tree(tmp_path) == before and sorted(os.listdir(tmp_path)) == ["cfg.yaml", "out"]
    assert time.monotonic() - t0 < 60          # refused before the compute, not after it


def test_run_refuses_a_report_file_the_user_changed(project, tmp_path):
    out = _fresh(project, tmp_path)
    with open(out / "report.html", "a", encoding="utf-8") as fh:
        fh.write("<!-- reviewed, signed: J. Doe -->")
    r = _cli(["run", "cfg.yaml", "--out", "out", "--quiet"], tmp_path)
    assert r.returncode == 2 and "report.html (changed)" in _one_line(r)
    assert (out / "report.html").read_text(encoding="utf-8").endswith("signed: J. Doe -->")


def test_sweep_keeps_a_users_file_in_its_default_folder(tmp_path):
    cfg = yaml.safe_load(write_config(tmp_path).read_text())
    cfg["sweep"] = {"study": {"parameters": {"supply.pressure": ["200 bar", "210 bar"]}}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    folder = tmp_path / "reports" / "hardening-sweep"
    folder.mkdir(parents=True)
    (folder / "notes.txt").write_text("x")
    r = _cli(["sweep", "cfg.yaml", "--executor", "serial", "--quiet"], tmp_path)
    assert r.returncode == 2
    assert _one_line(r).startswith("servo-design: error: output folder (default): reports/hardening-sweep holds "
                                   "notes.txt and no servo-design manifest")
    assert (folder / "notes.txt").read_text() == "x"
    assert sorted(os.listdir(tmp_path / "reports")) == ["hardening-sweep"]     # no task store, no lock left


def test_sweep_replaces_its_own_output_and_refuses_once_a_note_is_added(tmp_path):
    cfg = yaml.safe_load(write_config(tmp_path).read_text())
    cfg["sweep"] = {"study": {"parameters": {"supply.pressure": ["200 bar", "210 bar"]}}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    args = ["sweep", "cfg.yaml", "--executor", "serial", "--quiet", "--formats", "html", "--out", "sw"]
    assert _cli(args, tmp_path).returncode == 0
    assert outputs.read_manifest(tmp_path / "sw")["kind"] == "sweep"
    assert _cli(args + ["--resume"], tmp_path).returncode == 0           # its own output: replaced
    (tmp_path / "sw" / "cache" / "mine.json").write_text("{}")
    r = _cli(args + ["--resume"], tmp_path)
    assert r.returncode == 2 and "cache/mine.json" in _one_line(r)
    assert (tmp_path / "sw" / "cache" / "mine.json").is_file()


def test_read_only_earlier_report_is_refused_and_nothing_left(project, tmp_path):
    out = _fresh(project, tmp_path)
    os.chmod(out / "figures", 0o555)
    try:
        before = _tree(tmp_path)
        r = _cli(["run", "cfg.yaml", "--out", "out", "--quiet"], tmp_path)
        assert r.returncode == 2
        assert _one_line(r).startswith("servo-design: error: --out: out is read-only (figures/), expected a "
                                       "writable folder")
        assert _tree(tmp_path) == before and sorted(os.listdir(tmp_path)) == ["cfg.yaml", "out"]
    finally:
        os.chmod(out / "figures", 0o755)


# --- 2. one writer, left-overs, signals -------------------------------------------------------------------
def test_second_run_on_a_locked_folder_exits_2_naming_the_holder(project, tmp_path):
    out = _fresh(project, tmp_path)
    before = _tree(out)
    with outputs.output_lock(out):             # this test process is "the first run"
        r = _cli(["run", "cfg.yaml", "--out", "out", "--quiet"], tmp_path)
    assert r.returncode == 2
    assert _one_line(r) == (f"servo-design: error: --out: out is being written by another servo-design run "
                            f"(pid {os.getpid()}), expected one run per output folder (wait for it or choose "
                            "another folder)")
    assert _tree(out) == before
    assert sorted(os.listdir(tmp_path)) == ["cfg.yaml", "out"]        # the lock file went with its holder


def test_two_runs_racing_for_one_folder(project, tmp_path):
    """Two real runs at once: one writes, the other exits 2 naming a pid; nothing is left aside (~10-40 s)."""
    _fresh(project, tmp_path)
    env = {k: v for k, v in os.environ.items() if k != outputs.FAULT_HOOK}
    cmd = [sys.executable, "-m", "servo_design.cli", "run", "cfg.yaml", "--out", "out", "--quiet"]
    procs = [subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    for p in procs:
        p.stdout.close()
        p.stderr.close()
    codes = sorted(rc for rc, _ in results)
    if codes == [0, 0]:          # the second started after the first had finished: serial, also correct
        pytest.skip("the two runs did not overlap on this machine")
    assert codes == [0, 2], results
    loser = [err for rc, err in results if rc == 2][0]
    assert "is being written by another servo-design run (pid " in loser and "Traceback" not in loser
    assert sorted(os.listdir(tmp_path)) == ["cfg.yaml", "out"]


def test_dead_runs_temporary_and_old_folders_are_removed_by_the_next_run(project, tmp_path):
    out = _fresh(project, tmp_path)
    dead = _dead_pid()
    for name in (f".out.tmp-{dead}-0badc0de", f".out.old-{dead}-deadbeef"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text("{")
    live = tmp_path / f".out.tmp-{os.getpid()}-12345678"       # a live owner's folder is left alone
    live.mkdir()
    unrelated = tmp_path / ".out.tmp-keep"                     # not of the tool's naming: left alone
    unrelated.mkdir()
    r = _cli(["run", "cfg.yaml", "--out", "out", "--quiet", "--formats", "html"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(tmp_path)) == sorted(["cfg.yaml", "out", live.name, unrelated.name])
    assert not (out / "report.pdf").exists() and (out / "report.html").is_file()


def test_a_fallback_swap_killed_between_its_renames_is_repaired(project, tmp_path, monkeypatch):
    """Where RENAME_EXCHANGE is missing the swap is two renames; a kill between them leaves out missing."""
    out = _fresh(project, tmp_path)
    before = _tree(out)
    aside = tmp_path / f".out.old-{_dead_pid()}-0123abcd"
    os.rename(out, aside)                                   # the state after the first rename
    with outputs.output_lock(out):
        assert out.is_dir() and not aside.exists()
    assert _tree(out) == before
    # and the fallback swap itself, with the exchange unavailable
    monkeypatch.setattr(outputs.folder, "_renameat2_exchange", lambda a, b: False)
    new = tmp_path / ".new"
    new.mkdir()
    (new / "x").write_text("new")
    old = outputs.swap_in(new, out)
    assert (out / "x").read_text() == "new" and _tree(old) == before


def test_swap_uses_one_exchange_where_linux_has_it(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    (a / "f").write_text("a"), (b / "f").write_text("b")
    if not outputs.folder._renameat2_exchange(a, b):
        pytest.skip("RENAME_EXCHANGE is not available on this platform or file system")
    assert (a / "f").read_text() == "b" and (b / "f").read_text() == "a"


@pytest.mark.parametrize("sig, code, name", [("TERM", 143, "SIGTERM"), ("HUP", 129, "SIGHUP")])
def test_sigterm_and_sighup_while_writing_keep_the_previous_report(project, tmp_path, sig, code, name):
    out = _fresh(project, tmp_path)
    before = _tree(out)
    r = _cli(["run", "cfg.yaml", "--out", "out", "--quiet"], tmp_path, hook=f"{sig}@0.3")
    assert r.returncode == code
    assert _one_line(r) == f"servo-design: error: interrupted by {name}; no output written, out is as it was"
    assert _tree(out) == before and sorted(os.listdir(tmp_path)) == ["cfg.yaml", "out"]


def test_sigterm_during_the_swap_is_held_until_the_new_report_is_in(project, tmp_path):
    out = _fresh(project, tmp_path)
    old_created = strict_json((out / "results.json").read_text())["provenance"]["created"]
    r = _cli(["run", "cfg.yaml", "--out", "out", "--quiet"], tmp_path, hook="TERM@after-swap")
    assert r.returncode == 143
    assert _one_line(r) == "servo-design: error: interrupted by SIGTERM after the new output was in place at out"
    figures = {p.name for p in (project[2] / "figures").iterdir()}
    assert _assert_complete(out, figures) != old_created
    assert sorted(os.listdir(tmp_path)) == ["cfg.yaml", "out"]


# --- --out paths that cannot work, refused before any work --------------------------------------------------
def test_out_below_a_file_is_refused_up_front(project, tmp_path):
    _fresh(project, tmp_path, with_report=False)
    (tmp_path / "afile").write_text("x")
    r = _cli(["run", "cfg.yaml", "--out", "afile/sub", "--quiet"], tmp_path)
    assert r.returncode == 2
    assert _one_line(r) == (f"servo-design: error: --out: afile/sub: {tmp_path / 'afile'} is a file, expected a "
                            "folder to write into")
    assert sorted(os.listdir(tmp_path)) == ["afile", "cfg.yaml"]


def test_out_on_a_symlink_loop_is_one_line(project, tmp_path):
    _fresh(project, tmp_path, with_report=False)
    os.symlink("loop2", tmp_path / "loop1")
    os.symlink("loop1", tmp_path / "loop2")
    for command in (["run", "cfg.yaml"], ["sweep", "cfg.yaml"]):
        r = _cli(command + ["--out", "loop1/x", "--quiet"], tmp_path)
        assert r.returncode == 2
        line = _one_line(r)
        assert line.startswith("servo-design: error: --out: loop1/x cannot be resolved (") and \
            line.endswith("), expected a folder path")


# --- the torture test -------------------------------------------------------------------------------------
def _torture_lane(project, lane: Path, moments: list[str], figures: set[str]) -> set[str]:
    """Run and SIGKILL ``run`` at each moment in one folder; returns which states were seen after the kills."""
    base = project[2]
    lane.mkdir()
    out = _fresh(project, lane, with_report=False)
    seen = set()
    for k, hook in enumerate(moments):
        first_run = k % 6 == 0 or hook == "KILL@before-swap"
        if first_run:
            shutil.rmtree(out, ignore_errors=True)
        elif not out.exists():
            shutil.copytree(base, out)
        before = _assert_complete(out, figures) if out.exists() else None
        r = _cli(["run", "cfg.yaml", "--out", "out", "--quiet"], lane, hook=hook)
        assert r.returncode in (-9, 0), (hook, r.returncode, r.stderr)
        if out.exists():
            after = _assert_complete(out, figures)
            seen.add("new" if after != before else "old")
        else:
            assert first_run, f"{hook}: the previous report is gone"
            seen.add("none")
    r = _cli(["run", "cfg.yaml", "--out", "out", "--quiet", "--formats", "html"], lane)
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(lane)) == ["cfg.yaml", "out"]      # every left-over cleaned
    return seen


def test_sigkill_at_any_moment_leaves_a_complete_report(project, tmp_path):
    """SIGKILL ``run`` at 20 random moments of its write phase and at every step of the swap.

    After each kill ``out`` holds a complete report, old or new (or nothing on a first run). Left-overs
    of the killed run are removed by the next one. Two lanes run side by side (budget ~2 min on two cores).
    """
    from concurrent.futures import ThreadPoolExecutor
    base = project[2]
    figures = {p.name for p in (base / "figures").iterdir()}
    timings = strict_json((base / "timings.json").read_text())
    write_phase = sum(v for k, v in timings.items() if k == "figures" or k.startswith(("results.json", "report")))
    rng = random.Random(13)
    moments = [f"KILL@{rng.uniform(0.0, 1.1 * write_phase):.3f}" for _ in range(20)]
    moments += [f"KILL@{stage}" for stage in outputs.FAULT_STAGES]
    lanes = [moments[0::2], moments[1::2]]
    with ThreadPoolExecutor(2) as ex:
        seen = set().union(*ex.map(lambda k: _torture_lane(project, tmp_path / f"lane{k}", lanes[k], figures),
                                   range(2)))
    assert {"old", "new"} <= seen
