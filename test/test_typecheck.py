"""mypy over eha_control and eha_sim (config: pyproject.toml [tool.mypy]) reports no error.

The cache lives in build/mypy_cache: a run after an unchanged tree takes ~2 s, a first run ~15 s.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MYPY_TIMEOUT_S = 600  # a cold run on a loaded 2-core machine


def mypy(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mypy", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=MYPY_TIMEOUT_S)


def test_mypy_reports_no_error():
    r = mypy()
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("Success: no issues found"), r.stdout


def test_mypy_sees_a_type_error(tmp_path):
    """The same configuration on code with a type error fails (the test above cannot pass by accident)."""
    bad = tmp_path / "bad.py"
    bad.write_text("from eha_control.model.eha import EHAParams\n\nEHAParams.from_dict(3)\n")
    r = mypy(str(bad))
    assert r.returncode == 1, r.stdout + r.stderr
    assert "[arg-type]" in r.stdout, r.stdout
