"""The coverage benchmark's plumbing with 3 draws (the coverage itself needs >= 100: run the script). ~10 s."""
from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_coverage_benchmark_runs_three_draws(capsys):
    spec = importlib.util.spec_from_file_location("identify_coverage", ROOT / "benchmarks" / "identify_coverage.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(["--draws", "3"])
    assert set(out) == {"fluid.bulk_modulus.value", "friction.viscous", "valve.rated_flow"}
    assert all(0.0 <= a <= 1.0 and 0.0 <= b <= 1.0 for a, b in out.values())
    assert "coverage profile" in capsys.readouterr().out
