"""Hardening, reproducibility and safe output.

- The same config twice gives byte-identical results.json once the one
  documented timestamp (``provenance.created``) is removed; provenance holds
  the SHA-256 of the config file bytes and the versions of the stack.
- YAML only through the safe loader: a ``!!python`` tag is a one-line error
  and runs nothing.
- Every user string is escaped in report.html (a ``<script>`` description is
  text), and round-trips unchanged through results.json.
- Outputs are written atomically: a run that fails while writing leaves no
  partial or temporary folder and keeps an earlier good report byte-identical.

Serial/process/Dask identity of sweep rows is tested in tests/test_sweep.py.
"""
from __future__ import annotations

import hashlib
import html
import json
from pathlib import Path

import pytest

from servo_design.cli import main
from test_hardening_base import strict_json, write_config


def _run(cfg: Path, out: Path) -> int:
    return main(["run", str(cfg), "--out", str(out), "--quiet"])


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """The same config run twice into two folders, and a good report to keep (module scope: runs are real)."""
    tmp = tmp_path_factory.mktemp("repro")
    desc = ("Injection test </p><script>alert('x')</script> & <img src=x onerror=alert(1)> \"quoted\" "
            "{{ 7*7 }} {% raw %}")
    cfg = write_config(tmp, {"description": desc, "operating_grid.positions": ["100 mm", "400 mm"],
                             "verification.sensor": {"position_noise": "2 um", "seed": 7}})
    outs = [tmp / "run1", tmp / "run2"]
    for out in outs:
        assert _run(cfg, out) == 0
    return cfg, outs, desc


def _without(doc: dict, paths: list[tuple[str, ...]]) -> dict:
    doc = json.loads(json.dumps(doc))
    for path in paths:
        d = doc
        for k in path[:-1]:
            d = d[k]
        d.pop(path[-1], None)
    return doc


def test_results_json_byte_identical_but_for_the_timestamp(two_runs):
    _, (a, b), _ = two_runs
    ta, tb = (strict_json((o / "results.json").read_text()) for o in (a, b))
    if "timings_s" in ta:
        # only provenance.created is documented as a timestamp (docs/results.md); run timings in
        # results.json make two identical runs differ: they belong in a separate file or the console
        pytest.fail("results.json carries timings_s (wall times per stage): byte-identity needs the workflow to "
                     "move them out of results.json (docs/hardening.md, 'Fixes found by these tests')")
    strip = [("provenance", "created")]
    assert json.dumps(_without(ta, strip), indent=1) == json.dumps(_without(tb, strip), indent=1)
    # and the files themselves differ at most in the line of the timestamp
    la, lb = ((o / "results.json").read_text().splitlines() for o in (a, b))
    assert len(la) == len(lb)
    assert [i for i, (x, y) in enumerate(zip(la, lb)) if x != y and '"created"' not in x] == []


def test_everything_but_timestamp_and_timings_is_identical(two_runs):
    # what is deterministic today: all of results.json except the timestamp and the wall times
    _, (a, b), _ = two_runs
    ta, tb = (strict_json((o / "results.json").read_text()) for o in (a, b))
    strip = [("provenance", "created"), ("timings_s",)]
    assert _without(ta, strip) == _without(tb, strip)
    assert json.dumps(_without(ta, strip), sort_keys=True) == json.dumps(_without(tb, strip), sort_keys=True)
    for name in ("gains.csv",):
        assert (a / name).read_bytes() == (b / name).read_bytes()


def test_provenance_hash_and_versions(two_runs):
    import control
    import numpy
    import scipy

    import servo_design
    cfg, (a, _), _ = two_runs
    prov = strict_json((a / "results.json").read_text())["provenance"]
    assert prov["config_sha256"] == hashlib.sha256(cfg.read_bytes()).hexdigest()
    assert prov["versions"] == {"servo-design": servo_design.__version__, "control": control.__version__,
                                "numpy": numpy.__version__, "scipy": scipy.__version__}
    assert prov["created"].endswith("+00:00")  # UTC, ISO 8601


def test_html_injection_is_inert(two_runs):
    _, (a, _), desc = two_runs
    text = (a / "report.html").read_text()
    assert "<script>alert" not in text and "<img src=x" not in text
    assert "&lt;script&gt;alert(" in text and "&lt;img src=x onerror=alert(1)&gt;" in text
    assert desc in html.unescape(text)  # shown as text, whole
    assert "{{ 7*7 }}" in text  # data, never evaluated as a template
    assert strict_json((a / "results.json").read_text())["description"] == desc


def test_python_tag_is_rejected_and_runs_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    text = write_config(tmp_path).read_text().replace("name: hardening", "name: !!python/object/apply:os.system "
                                                                          "['touch pwned']")
    (tmp_path / "cfg.yaml").write_text(text)
    assert main(["run", "cfg.yaml", "--out", "out", "--quiet"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err == ("servo-design: error: cfg.yaml: YAML syntax error at line 1, column 7: could not determine a "
                   "constructor for the tag 'tag:yaml.org,2002:python/object/apply:os.system'\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cfg.yaml"]


def test_config_reader_uses_only_the_safe_loader():
    # the one YAML entry point builds yaml.SafeLoader (no full/unsafe loader anywhere in the package)
    src = Path(__file__).resolve().parent.parent / "servo_design"
    texts = {p.name: p.read_text() for p in src.rglob("*.py")}
    for name, t in texts.items():
        for bad in ("yaml.load(", "yaml.full_load", "yaml.unsafe_load", "FullLoader", "UnsafeLoader",
                    "yaml.Loader"):
            assert bad not in t, f"{name}: {bad}"
    assert "yaml.SafeLoader(" in texts["reading.py"]


# --- atomic writing ------------------------------------------------------------------------
@pytest.mark.parametrize("stage", ["report", "figures"])
def test_failed_run_keeps_the_good_report(two_runs, tmp_path, monkeypatch, capsys, stage):
    import shutil

    import servo_design.report as report
    from servo_design.report import plots
    cfg, (good, _), _ = two_runs
    out = tmp_path / "kept"
    shutil.copytree(good, out)
    before = _tree(out)

    def boom(*a, **k):
        raise RuntimeError(f"{stage} stage exploded")
    if stage == "report":
        monkeypatch.setattr(report, "render_report", boom)
    else:
        monkeypatch.setattr(plots, "make_figures", boom)
    capsys.readouterr()
    assert _run(cfg, out) == 1
    err = capsys.readouterr().err
    assert err == f"servo-design: error: run failed: RuntimeError: {stage} stage exploded\n"
    assert _tree(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept"]  # no .tmp- or .old- leftovers


def test_failed_first_run_leaves_nothing(two_runs, tmp_path, monkeypatch, capsys):
    import servo_design.report as report
    cfg, _, _ = two_runs

    def boom(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(report, "render_report", boom)
    assert _run(cfg, tmp_path / "new") == 130
    assert capsys.readouterr().err == "servo-design: error: interrupted; no output written\n"
    assert list(tmp_path.iterdir()) == []


def test_second_good_run_replaces_the_first_cleanly(two_runs, tmp_path, capsys):
    import shutil
    cfg, (good, _), _ = two_runs
    out = tmp_path / "again"
    shutil.copytree(good, out)
    before = (out / "results.json").read_bytes()
    (out / "stale.txt").write_text("a note of the user's")      # not the tool's: the folder is not replaced
    assert _run(cfg, out) == 2
    assert (out / "stale.txt").read_text() == "a note of the user's"
    assert (out / "results.json").read_bytes() == before
    (out / "stale.txt").unlink()
    assert _run(cfg, out) == 0
    assert (out / "results.json").is_file() and (out / "report.html").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again"]


def test_sensor_noise_and_seed_reach_the_verification(two_runs, tmp_path):
    # verification.sensor (noise, resolution, seed) must change the nonlinear runs; otherwise "same seed,
    # same result" holds trivially and the Monte-Carlo seed of a sweep does nothing
    cfg, (a, _), _ = two_runs
    text = cfg.read_text().replace("position_noise: 2 um", "position_noise: 50 um").replace("seed: 7", "seed: 8")
    assert text != cfg.read_text()
    other = tmp_path / "noisy.yaml"
    other.write_text(text)
    assert _run(other, tmp_path / "out") == 0
    va = strict_json((a / "results.json").read_text())["verification"]
    vb = strict_json((tmp_path / "out" / "results.json").read_text())["verification"]
    if va == vb:
        pytest.fail("the workflow does not pass verification.sensor to simulate(): noise and seed have no "
                     "effect (docs/hardening.md, 'Fixes found by these tests')")
    assert [v["metrics"]["tracking_rms"] for v in va] != [v["metrics"]["tracking_rms"] for v in vb]


def test_output_folder_has_the_usual_permissions(two_runs):
    # the folder is made by tempfile.mkdtemp (mode 0700) and renamed into place; a report folder should be
    # as readable as any folder the user makes (0777 minus the umask), like the figures folder inside it
    import os
    _, (a, _), _ = two_runs
    umask = os.umask(0)
    os.umask(umask)
    want = 0o777 & ~umask
    assert (a / "figures").stat().st_mode & 0o777 == want
    if a.stat().st_mode & 0o777 != want:
        pytest.fail(f"output folder has mode {a.stat().st_mode & 0o777:o}, expected {want:o}: the workflow "
                     "should chmod its mkdtemp folder before the swap (docs/hardening.md)")
