"""Static checks of the code itself: pyflakes' rules (ruff's F: unused imports and variables,
undefined names, shadowed redefinitions) over imap/, tests/ and scripts/."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_no_pyflakes_findings():
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    if ruff is None:
        pytest.fail("ruff is not installed: it comes with the dev extra (bash scripts/bootstrap.sh)")
    out = subprocess.run([ruff, "check", "--select", "F", "--no-cache", "--output-format", "concise",
                          "imap", "tests", "scripts"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-1000:]
