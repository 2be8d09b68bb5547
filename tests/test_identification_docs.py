"""docs/identification.md runs as written: its servo-design commands, then its Python blocks (budget ~25 s)."""
from __future__ import annotations

import re
import shlex
from pathlib import Path

from servo_design.cli import main

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "identification.md"


def test_identification_doc_runs(tmp_path, monkeypatch, capsys):
    text = DOC.read_text(encoding="utf-8")
    commands = [line for block in re.findall(r"^```sh\n(.*?)^```", text, flags=re.S | re.M)
                for line in block.splitlines() if line.startswith("servo-design ")]
    assert len(commands) >= 2
    for name in ("configs", "data"):
        (tmp_path / name).symlink_to(ROOT / name)
    monkeypatch.chdir(tmp_path)
    for cmd in commands:
        assert main(shlex.split(cmd)[1:]) == 0, cmd
    out = capsys.readouterr().out
    assert "friction.viscous = " in out and "validation check.csv" in out
    ns: dict = {}
    for k, code in enumerate(re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)):
        exec(compile(code, f"docs/identification.md block {k + 1}", "exec"), ns)
    assert (tmp_path / "reports" / "identification-rig-identify" / "report.pdf").is_file()
    assert (tmp_path / "reports" / "rig-frf" / "frf.csv").is_file()
