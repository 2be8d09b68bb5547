"""CI smoke test of benchmarks/frequency_check.py at a tiny size (no timing asserts).

Its independent reference: the same sinestream through python-control's continuous closed
loop (RK45 on ``plant.to_iosystem``) must give the same plant estimate as our compiled
sampled-data run, to 0.1 dB (the controller's hold, which differs, cancels in Y/U).
Budget: ~6 s (python-control integrates ~1 s of a stiff plant; the kernel load is shared).
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "frequency_check.py"


def test_frequency_check_benchmark_smoke(capsys):
    spec = importlib.util.spec_from_file_location("bench_frequency_check", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    r = mod.run(n_frequencies=2, repeat=1)
    mod.report(r)
    assert "ratio python-control / ours" in capsys.readouterr().out
    assert r["n_frequencies"] == 2 and all(np.isfinite(v) for v in r.values())
    assert r["estimates_db_apart"] < 0.1
