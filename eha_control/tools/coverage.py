"""``python -m eha_control.tools.coverage N [--duration S] [--noise X1 X2 X3] [--exact] [--params FILE]``:
how often identify's 95 % intervals contain the truth.

Makes N synthetic bags of the `ident` profile (the offline closed loop of eha_sim under Case 4, written
in the bag contract as `./eha.sh cases` writes them), each with its own plant (a variation of the
mismatched plant of docs/identification.md, drawn from `VARIATION`) and its own sensor-noise seed,
identifies each with `./eha.sh identify`'s code path (signals from the bag, then `fit`) and prints per
parameter the fraction of bags whose interval contains the plant's value and the median interval width
relative to the truth, and how many bags identify found structure-limited (residuals not white).
`--exact`: without sensor noise (the model's structure and the data exact). `--params`: a params file
laid over config/eha.yaml for the plants (config/rig_like.yaml: effects the model lacks).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eha_control.config import load_params
from eha_control.control.paper_cases import case_params
from eha_control.tools.cases import write_trace_bag
from eha_control.tools.identify import ALL, IdentifyError, fit, signals

MISMATCH = {"alpha": 0.8, "gamma": 1.15, "m": 1.5}  # the mismatched plant: plant / model factors [-]
DIST_A = 30.0  # its Coulomb friction a [N]
VARIATION = {"alpha": (0.9, 1.1), "gamma": (0.9, 1.1), "m": (0.8, 1.2), "dist_a": (0.8, 1.2),
             "dist_m_L": (0.9, 1.1)}  # further factors per bag, uniform in these ranges [-]
NOISE = (0.2e-6, 0.2e-3, 2e3)  # default sensor noise std of x1 [m], x2 [m/s], x3 [Pa]
DURATION_S = 6.0  # simulated run [s]
SKIP_S = 0.5  # start-up left out of the fit [s]
SEED = 2026  # the variations' generator
TARGET = 0.90  # the coverage each parameter should reach [-]
NAMES = (*ALL, "G/alpha")


@dataclass
class Row:
    """One parameter over the bags: how many intervals held the truth, and their widths / truth."""

    inside: int = 0
    bags: int = 0
    widths: list[float] = field(default_factory=list)


def plant(i: int, exact: bool, noise: tuple[float, float, float], params: str | None = None
          ) -> dict[str, dict[str, Any]]:
    """Bag i's parameters: Case 4 with the mismatched plant, varied; sensor noise (seed i) unless exact.
    `params`: a params file laid over config/eha.yaml first (e.g. config/rig_like.yaml's plant)."""
    p = case_params("4", load_params(params))
    pp = p["plant_node"]
    for k, f in MISMATCH.items():
        pp[k] = pp[k] * f
    pp["dist_a"] = DIST_A
    rng = np.random.default_rng([SEED, i])
    for k, (lo, hi) in VARIATION.items():
        pp[k] = pp[k] * float(rng.uniform(lo, hi))
    if not exact:
        pp.update(noise_x1=noise[0], noise_x2=noise[1], noise_x3=noise[2], noise_seed=i + 1)
    p["reference_node"]["profile"] = "ident"
    return p


def truth(p: dict[str, dict[str, Any]]) -> dict[str, float]:
    """The plant's value of each identified parameter."""
    pp = p["plant_node"]
    g = float(pp["gamma"]) * float(pp["kv"])
    return {"m": pp["m"], "b": pp["b"], "dist_a": pp["dist_a"], "dist_m_L": pp["dist_m_L"],
            "dist_r": pp["dist_r"], "alpha": pp["alpha"], "beta": pp["beta"], "G": g, "G/alpha": g / pp["alpha"]}


def study(n: int, duration: float = DURATION_S, exact: bool = False, noise: tuple[float, float, float] = NOISE,
          workdir: Path | None = None, params: str | None = None, limited: list[bool] | None = None
          ) -> dict[str, Row]:
    """Identify n synthetic bags; per parameter, the intervals that contain the truth. `limited`, if given,
    gets each bag's structure-limited verdict (`Fit.structure_limited`)."""
    from eha_sim.simulate import simulate

    rows = {k: Row() for k in NAMES}
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        for i in range(n):
            p = plant(i, exact, noise, params)
            dt = 1.0 / float(p["controller_node"]["rate_hz"])
            bag = Path(tmp) / f"ident-{i}.mcap"
            write_trace_bag(simulate(p, duration), bag, p, dt, float(p["plant_node"]["current_limit"]))
            sig, run_params, dt = signals(bag, (SKIP_S, duration))
            f = fit(sig, run_params, dt)
            est = f.estimates
            if limited is not None:
                limited.append(f.structure_limited)
            for k, v in truth(p).items():
                lo, hi = est[k].ci95
                r = rows[k]
                r.bags += 1
                r.inside += int(lo <= v <= hi)
                r.widths.append((hi - lo) / abs(v) if v else hi - lo)
            bag.unlink()
    return rows


def table(rows: dict[str, Row]) -> str:
    """Markdown: per parameter, the coverage and the median width of the 95 % interval."""
    lines = ["| parameter | truth inside the 95 % interval | median width (relative to the truth) |",
             "|---|---|---|"]
    for k, r in rows.items():
        w = float(np.median(r.widths)) if r.widths else float("nan")
        width = f"{w:.3g} (absolute: truth 0)" if k == "b" else f"{100 * w:.3g} %"
        lines.append(f"| {k} | {r.inside}/{r.bags} ({100 * r.inside / max(r.bags, 1):.0f} %) | {width} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eha_control.tools.coverage", description=__doc__.split("\n\n")[0])
    ap.add_argument("n", type=int, help="number of synthetic bags (>= 1)")
    ap.add_argument("--duration", type=float, default=DURATION_S, help="simulated run per bag [s]")
    ap.add_argument("--noise", type=float, nargs=3, default=NOISE, metavar=("X1", "X2", "X3"),
                    help="sensor noise std of x1 [m], x2 [m/s], x3 [Pa]")
    ap.add_argument("--exact", action="store_true", help="no sensor noise (the data exactly the model's)")
    ap.add_argument("--params", help="a params file laid over config/eha.yaml for the plants "
                                     "(e.g. config/rig_like.yaml: effects the model (7) lacks)")
    args = ap.parse_args(argv)
    if args.n < 1 or not args.duration > SKIP_S + 1.0 or min(args.noise) < 0.0:
        print("coverage: needs N >= 1, --duration above 1.5 s and noise >= 0", file=sys.stderr)
        return 2
    if args.params and not Path(args.params).is_file():
        print(f"coverage: no such params file: {args.params}", file=sys.stderr)
        return 2
    limited: list[bool] = []
    try:
        rows = study(args.n, args.duration, args.exact, tuple(args.noise), params=args.params, limited=limited)
    except (IdentifyError, ValueError) as exc:
        print(f"coverage: {exc}", file=sys.stderr)
        return 2
    noise = ("no sensor noise" if args.exact else
             f"sensor noise x1 {args.noise[0]:g} m, x2 {args.noise[1]:g} m/s, x3 {args.noise[2]:g} Pa")
    plants = f", plants over {args.params}" if args.params else ""
    print(f"{args.n} synthetic ident bags, {args.duration:g} s, {noise}{plants}:")
    print(table(rows))
    print(f"structure-limited (residuals not white): {sum(limited)}/{len(limited)} bags")
    low = [k for k, r in rows.items() if r.inside < TARGET * r.bags]
    target = f"{100 * TARGET:.0f} %"
    print(f"below {target}: {', '.join(low)}" if low else f"every parameter at {target} or more")
    return 0


if __name__ == "__main__":
    sys.exit(main())
