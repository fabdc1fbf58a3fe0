"""How ./eha.sh starts a node: `ros2 run eha_control <exe>` where a ros2 CLI exists, else the installed executable."""
from __future__ import annotations

import os
import shutil
import sys


def node_command(exe: str) -> list[str]:
    """`ros2 run eha_control <exe>` where a ros2 CLI exists, else the installed executable."""
    if shutil.which("ros2"):
        return ["ros2", "run", "eha_control", exe]
    path = shutil.which(exe) or os.path.join(os.path.dirname(sys.executable), exe)
    return [path]
