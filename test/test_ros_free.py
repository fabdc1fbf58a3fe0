"""The offline modules import no rclpy: the topic names and the bag re-run work without a ROS graph."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("module", ["eha_control.topics", "eha_control.stamps", "eha_control.tools.replay"])
def test_offline_module_imports_no_rclpy(module):
    """In a fresh interpreter (this one has rclpy loaded): importing the module loads no rclpy module."""
    code = (f"import sys, {module}\n"
            "print(sorted(m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.')))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", f"{module} imports {r.stdout.strip()}"


def test_the_check_sees_rclpy():
    """The same check on a module that does import rclpy reports it (the test above cannot pass by accident)."""
    code = "import sys, eha_control.nodes.qos\nprint('rclpy' in sys.modules)\n"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0 and r.stdout.strip() == "True", r.stderr
