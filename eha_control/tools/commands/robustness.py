"""./eha.sh robustness: the offline closed loop over plant-vs-model variants (tools/robustness.py), or
over Monte Carlo samples of the plant with --samples (tools/montecarlo.py)."""
from __future__ import annotations

import argparse
from typing import Any

from eha_control.tools.errors import nonnegative_int, positive_float, positive_int
from eha_control.tools.executor import EXECUTORS


def add_executor_options(p: argparse.ArgumentParser) -> None:
    """--executor, --jobs, --scheduler: where the jobs run (robustness and tune)."""
    p.add_argument("--executor", choices=EXECUTORS, default="dask",
                   help="dask: a LocalCluster on 127.0.0.1 (or --scheduler); processes: a local process pool")
    p.add_argument("--jobs", type=positive_int, default=None, help="workers (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run on this running Dask scheduler's workers instead of a LocalCluster")


def add_parser(sub: Any) -> None:
    """Its subparser of ./eha.sh's parser, with the options and their help."""
    r = sub.add_parser("robustness", help="the offline closed loop over plant-vs-model variants or Monte Carlo "
                                          "samples (exit 1 if a job failed after its retry)")
    r.add_argument("--cases", default="4,pi", help="comma-separated cases (1, 2, 3, 4, pi)")
    r.add_argument("--variants", default=None, help="variant file (default: config/robustness.yaml; with "
                                                    "--samples its ranges:, default config/robustness_mc.yaml)")
    r.add_argument("--samples", type=positive_int, default=None, help="Monte Carlo: this many plants drawn from "
                                                                       "the variant file's ranges:")
    r.add_argument("--seed", type=nonnegative_int, default=0, help="Monte Carlo: sample i is drawn from (seed, i)")
    r.add_argument("--worst", type=positive_int, default=5, help="Monte Carlo: the worst samples listed per case")
    r.add_argument("--duration", type=positive_float, default=6.0, help="simulated time per job [s]")
    add_executor_options(r)
    r.add_argument("--params", default=None, help="parameter overlay: the model (and gains) under test")
    r.add_argument("--out", default="out/robustness")


def main(args: argparse.Namespace) -> int:
    """The variants' (or samples') tables and figures; the exit code."""
    if args.samples:
        from eha_control.tools.montecarlo import run_cli as run_mc

        return run_mc(args)
    from eha_control.tools.robustness import run_cli

    return run_cli(args)
