"""Lint as a test: ruff (rules in ruff.toml) over the package, the scripts, the tests, the launch
files and setup.py finds nothing. Each finding is printed as path:line:column: code message."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINTED = ["ductopus_ros", "scripts", "test", "launch", "setup.py"]


def test_ruff_finds_nothing() -> None:
    p = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--config",
                        str(ROOT / "ruff.toml"), "--output-format", "concise", *LINTED],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    findings = p.stdout.strip() + ("\n" + p.stderr.strip() if p.stderr.strip() else "")
    assert p.returncode == 0, f"ruff check {' '.join(LINTED)} (exit {p.returncode}):\n{findings}"
