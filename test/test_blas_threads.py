"""Every process of the package runs BLAS on one thread unless its environment says otherwise
(eha_control/__init__.py: the start-up design took 13 s instead of 0.7 s with OpenBLAS's pool on busy cores)."""
from __future__ import annotations

import os
import subprocess
import sys

CHECK = ("import eha_control.nodes.controller_node, numpy, os; "
         "print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'], os.environ['MKL_NUM_THREADS'])")


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                                          "MKL_NUM_THREADS")}
    return {**env, **extra}


def test_a_node_process_sets_one_blas_thread_before_numpy_loads() -> None:
    out = subprocess.run([sys.executable, "-c", CHECK], env=_env(), capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["1", "1", "1"]


def test_the_environment_still_decides() -> None:
    out = subprocess.run([sys.executable, "-c", CHECK], env=_env(OPENBLAS_NUM_THREADS="2"), capture_output=True,
                         text=True, check=True)
    assert out.stdout.split() == ["2", "1", "1"]
