"""./eha.sh tune: the design's free parameters by Optuna on Monte Carlo plants (tools/tune.py)."""
from __future__ import annotations

import argparse
from typing import Any

from eha_control.tools.commands.robustness import add_executor_options
from eha_control.tools.errors import nonnegative_int, positive_float, positive_int

CASES = ("1", "2", "3", "4")  # the designed laws (PI + FF has no free parameters of the design)
OBJECTIVES = ("p95", "max")  # of the RMS errors over the sample set


def add_parser(sub: Any) -> None:
    """Its subparser of ./eha.sh's parser, with the options and their help."""
    t = sub.add_parser("tune", help="K1v, K0v, K3, the adaptation, the DOB's KP, KI and the velocity estimator "
                                    "by Optuna over Monte Carlo plants; writes a params overlay")
    t.add_argument("--objective", choices=OBJECTIVES, default="p95", help="of the RMS errors over the samples")
    t.add_argument("--trials", type=positive_int, default=20, help="trials to run (added to a stored study's)")
    t.add_argument("--samples", type=positive_int, default=40, help="Monte Carlo plants per trial")
    t.add_argument("--seed", type=nonnegative_int, default=0, help="the tuning samples' seed")
    t.add_argument("--holdout-seed", type=nonnegative_int, default=None,
                   help="the held-out samples' seed (default: --seed + 1)")
    t.add_argument("--holdout-samples", type=positive_int, default=None, help="held-out plants (default: --samples)")
    t.add_argument("--tpe-seed", type=nonnegative_int, default=0, help="the TPE sampler's seed")
    t.add_argument("--case", choices=CASES, default="4")
    t.add_argument("--duration", type=positive_float, default=6.0, help="simulated time per sample [s]")
    t.add_argument("--ranges", default=None, help="the plants' ranges (default: config/robustness_mc.yaml)")
    t.add_argument("--space", default=None, help="the search space (default: config/tune.yaml)")
    t.add_argument("--params", default=None, help="parameter overlay the tune starts from (the 'shipped' column)")
    t.add_argument("--storage", default=None, metavar="sqlite:///FILE.db",
                   help="keep the study here (a second tune with the same --study resumes it)")
    t.add_argument("--study", default="eha_tune", help="the study's name in --storage")
    add_executor_options(t)
    t.add_argument("--out", default="out/tune/tuned.yaml", help="the tuned params overlay (report beside it)")


def main(args: argparse.Namespace) -> int:
    """The study, the overlay and the held-out comparison; the exit code."""
    from eha_control.tools.tune import run_cli

    return run_cli(args)
