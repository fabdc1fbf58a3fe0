"""Monte Carlo robustness: the offline closed loop over plants drawn from parameter distributions.

A ranges file's `ranges:` section gives one distribution per plant parameter (the model's, the load's,
the sensors' and the rig effects', as `robustness.SETTABLE` names them); sample i of seed S draws every
parameter from a generator seeded with (S, i) alone, so a sample's plant, and so the whole table, is the
same whichever executor or how many workers run it. Each (sample, case) is `robustness.run_job`: the
plant gets the sample's values, the DOB and the controller keep the model of the run's parameters.
ROS-free; the command line is `robustness.run_cli`.
"""
from __future__ import annotations

import dataclasses
import difflib
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from eha_control.config import ConfigError, config_file, load_params
from eha_control.param_specs import PLANT, numeric_range, rig_inconsistency
from eha_control.tools.executor import Outcome
from eha_control.tools.robustness import (
    SCALABLE,
    SETTABLE,
    WINDOW_S,
    Variant,
    checked_cases,
    executor_spec,
    heat_map,
    load_yaml,
    read_velocity,
    run_on,
)

DISTRIBUTIONS = ("uniform", "normal")  # uniform: [low, high]; normal: [mean, std], clipped to the spec's range
DRAWN = tuple(n for n in SETTABLE if n != "noise_seed")  # noise_seed: drawn per sample, not from a range
PERCENTILES = (50.0, 95.0)  # reported with the max
TITLE_SPACE = 0.3  # the scatter's title above its panels [in]
SEED_MAX = int(numeric_range(PLANT["noise_seed"])[1])  # each sample's sensor-noise seed is drawn below this


@dataclasses.dataclass(frozen=True)
class Range:
    """One parameter's distribution: uniform [a, b] or normal (mean a, std b), as factors of the model's
    value if `scale`, clipped to the parameter spec's range."""

    name: str
    dist: str
    a: float
    b: float
    scale: bool
    why: str

    def draw(self, rng: np.random.Generator, base: dict[str, Any]) -> float:
        v = rng.uniform(self.a, self.b) if self.dist == "uniform" else rng.normal(self.a, self.b)
        v = v * float(base[self.name]) if self.scale else v
        lo, hi = numeric_range(PLANT[self.name])
        return float(min(max(v, lo), hi))


def _range(where: str, name: str, body: Any, base: dict[str, Any]) -> Range:
    """One `ranges:` entry checked (ConfigError naming it)."""
    if name not in DRAWN:
        close = difflib.get_close_matches(name, DRAWN, n=1)
        raise ConfigError(f"{where}: unknown plant parameter '{name}'" + (f" (did you mean '{close[0]}'?)" if close
                                                                          else ""))
    dists = [d for d in DISTRIBUTIONS if isinstance(body, dict) and d in body]
    extra = set(body) - {*DISTRIBUTIONS, "scale", "why"} if isinstance(body, dict) else set()
    if len(dists) != 1 or extra:
        raise ConfigError(f"{where}: {name}: expected one of {' | '.join(DISTRIBUTIONS)}: [a, b] with "
                          f"'why:' (and 'scale: true' for factors of the model's value), got {body!r}")
    pair, scale, why = body[dists[0]], body.get("scale", False), body.get("why")
    if not (isinstance(pair, list) and len(pair) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in pair)):
        raise ConfigError(f"{where}: {name}: {dists[0]} needs two finite numbers, got {pair!r}")
    a, b = float(pair[0]), float(pair[1])
    if not isinstance(scale, bool) or (scale and name not in SCALABLE):
        raise ConfigError(f"{where}: {name}: scale must be true or false (true only for the model's "
                          f"{', '.join(SCALABLE)}), got {scale!r}")
    if not isinstance(why, str) or not why.strip():
        raise ConfigError(f"{where}: {name}: needs 'why:', one line saying where the range comes from")
    if (dists[0] == "uniform" and not a <= b) or (dists[0] == "normal" and b < 0.0):
        raise ConfigError(f"{where}: {name}: " + ("uniform needs low <= high" if dists[0] == "uniform"
                                                   else "normal needs a std >= 0") + f", got {pair!r}")
    lo, hi = numeric_range(PLANT[name])
    centre = [a, b] if dists[0] == "uniform" else [a]
    values = [v * float(base[name]) if scale else v for v in centre]
    if any(not lo <= v <= hi for v in values):
        raise ConfigError(f"{where}: {name}: {dists[0]} {pair!r} reaches outside its range [{lo:g}, {hi:g}] "
                          f"{PLANT[name][1]}")
    return Range(name, dists[0], a, b, scale, why.strip())


def read_ranges(path: str | Path, base: dict[str, Any]) -> list[Range]:
    """The `ranges:` of a variant file, checked against the plant parameters `base` (ConfigError if bad)."""
    raw = load_yaml(path)
    if not isinstance(raw, dict) or not isinstance(raw.get("ranges"), dict) or not raw["ranges"]:
        raise ConfigError(f"{path}: expected 'ranges:' mapping plant parameters to distributions")
    return [_range(f"{path}: ranges", str(name), body, base) for name, body in raw["ranges"].items()]


def draw_sample(ranges: Sequence[Range], base: dict[str, Any], seed: int, index: int) -> dict[str, float]:
    """Sample `index` of `seed`: each range's value and a sensor-noise seed, from a generator seeded
    with (seed, index) only (ConfigError if the values cannot go together)."""
    rng = np.random.default_rng((seed, index))
    values: dict[str, Any] = {r.name: r.draw(rng, base) for r in ranges}
    values["noise_seed"] = int(rng.integers(0, SEED_MAX))
    reason = rig_inconsistency({**base, **values})
    if reason:
        raise ConfigError(f"sample {index} of seed {seed}: {reason} (narrow the ranges)")
    return values


Params = dict[str, dict[str, Any]]


def sample_jobs(params: Params, ranges: Sequence[Range], cases: Sequence[str], duration: float, seed: int,
                samples: int, velocity_hz: float | None) -> list[tuple[Any, ...]]:
    """`robustness.run_job`'s jobs: every case of every sample, sample by sample."""
    base = params["plant_node"]
    draws = [draw_sample(ranges, base, seed, i) for i in range(samples)]
    return [(params, Variant(str(i), values), c, duration, velocity_hz) for i, values in enumerate(draws)
            for c in cases]


def rows_of(jobs: Sequence[tuple[Any, ...]], outcomes: Sequence[Outcome]) -> list[dict[str, Any]]:
    """One row per job: its sample index, case, drawn values and figures, or the failure after retries."""
    rows = []
    for job, o in zip(jobs, outcomes, strict=True):
        variant, case = job[1], job[2]
        row = {"sample": int(variant.name), "case": case, "values": dict(variant.plant), "attempts": o.attempts,
               "failed": o.error}
        row.update(o.value if o.ok else {"rms_err_mm": math.nan, "max_err_mm": math.nan, "diverged": False,
                                         "saturated": False})
        row.pop("variant", None)
        rows.append(row)
    return rows


def _pct(values: list[float]) -> list[float]:
    """The PERCENTILES and the max of values (an unstable sample's inf counts as the largest)."""
    if not values:
        return [math.nan] * (len(PERCENTILES) + 1)
    a = np.asarray(values, dtype=float)
    return [float(np.percentile(a, q, method="inverted_cdf")) for q in PERCENTILES] + [float(a.max())]


def summarize(rows: Sequence[dict[str, Any]], cases: Sequence[str]) -> list[dict[str, Any]]:
    """Per case: the samples, the failed, the unstable share and the RMS and max error percentiles."""
    out = []
    for c in cases:
        mine = [r for r in rows if r["case"] == c]
        run = [r for r in mine if not r["failed"]]
        unstable = sum(1 for r in run if r["diverged"])
        out.append({"case": c, "samples": len(mine), "failed": len(mine) - len(run),
                    "unstable_share": unstable / len(run) if run else math.nan,
                    "rms_mm": _pct([r["rms_err_mm"] for r in run]), "max_mm": _pct([r["max_err_mm"] for r in run])})
    return out


def _f(v: float) -> str:
    return "diverged" if v == math.inf else "-" if math.isnan(v) else f"{v:.4g}"


def summary_markdown(summary: Sequence[dict[str, Any]], meta: str) -> str:
    """The percentile table, one line per case."""
    q = [f"p{p:g}" for p in PERCENTILES] + ["max"]
    head = ("| case | samples | failed | unstable | " + " | ".join(f"RMS {n} [mm]" for n in q) + " | "
            + " | ".join(f"max err {n} [mm]" for n in q) + " |")
    lines = [meta, "", head, "|---|" + "---|" * (3 + 2 * len(q))]
    for s in summary:
        lines.append(f"| {s['case']} | {s['samples']} | {s['failed']} | {100 * s['unstable_share']:.1f} % | "
                     + " | ".join(_f(v) for v in s["rms_mm"]) + " | " + " | ".join(_f(v) for v in s["max_mm"])
                     + " |")
    return "\n".join(lines) + "\n"


def worst(rows: Sequence[dict[str, Any]], case: str, count: int) -> list[dict[str, Any]]:
    """The `count` worst samples of a case: failed first, then diverged, then by RMS error."""
    mine = [r for r in rows if r["case"] == case]
    return sorted(mine, key=lambda r: (not r["failed"], not r["diverged"], -np.nan_to_num(r["rms_err_mm"])))[:count]


def worst_variants(rows: Sequence[dict[str, Any]], cases: Sequence[str], count: int, velocity: str) -> dict:
    """A variant file holding each case's worst samples as fixed variants: ./eha.sh robustness re-runs them."""
    variants = {f"sample {r['sample']}": {"set": dict(r["values"])} for c in cases for r in worst(rows, c, count)}
    return {"velocity": velocity, "variants": variants}


def worst_markdown(rows: Sequence[dict[str, Any]], cases: Sequence[str], count: int) -> str:
    """The worst samples of each case with their drawn values."""
    lines = []
    for c in cases:
        lines.append(f"\nWorst {count} of case {c}:\n")
        for r in worst(rows, c, count):
            what = f"failed ({r['failed']})" if r["failed"] else (
                "diverged" if r["diverged"] else f"RMS {r['rms_err_mm']:.4g} mm, max {r['max_err_mm']:.4g} mm")
            vals = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in r["values"].items())
            lines.append(f"- sample {r['sample']}: {what}; {vals}")
    return "\n".join(lines) + "\n"


def write_worst(path: Path, rows: Sequence[dict[str, Any]], cases: Sequence[str], count: int, velocity: str) -> None:
    path.write_text("# The worst Monte Carlo samples as fixed variants (./eha.sh robustness --variants THIS)\n"
                    + yaml.safe_dump(worst_variants(rows, cases, count, velocity), sort_keys=False))


def scatter(rows: Sequence[dict[str, Any]], ranges: Sequence[Range], cases: Sequence[str], path: Path,
            title: str) -> None:
    """RMS error against each drawn parameter, one panel per parameter, one colour per case; unstable
    samples as crosses on the top edge, failed ones left out."""
    from matplotlib.figure import Figure

    cols = min(4, len(ranges))
    nrow = math.ceil(len(ranges) / cols)
    fig = Figure(figsize=(3.2 * cols, 2.6 * nrow + 0.6), dpi=100)
    ok = [r for r in rows if not r["failed"]]
    finite = [r["rms_err_mm"] for r in ok if math.isfinite(r["rms_err_mm"])]
    top = max(finite) * 1.5 if finite else 1.0
    for k, rg in enumerate(ranges):
        ax = fig.add_subplot(nrow, cols, k + 1)
        for j, c in enumerate(cases):
            mine = [r for r in ok if r["case"] == c]
            x = [r["values"][rg.name] for r in mine if not r["diverged"]]
            y = [r["rms_err_mm"] for r in mine if not r["diverged"]]
            ax.scatter(x, y, s=4, alpha=0.5, color=f"C{j}", label=f"case {c}", linewidths=0)
            xd = [r["values"][rg.name] for r in mine if r["diverged"]]
            ax.scatter(xd, [top] * len(xd), s=16, marker="x", color=f"C{j}")
        ax.set_yscale("log")
        ax.set_xlabel(f"{rg.name} [{PLANT[rg.name][1]}]", fontsize=8)
        ax.tick_params(labelsize=7)
        if k % cols == 0:
            ax.set_ylabel("RMS error [mm]", fontsize=8)
    fig.axes[0].legend(fontsize=7, markerscale=2)
    fig.suptitle(title + " (x at the top: unstable)", fontsize=9)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - TITLE_SPACE / fig.get_figheight()))
    fig.savefig(path)


def percentile_heat_rows(summary: Sequence[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[str]]:
    """The summary's RMS percentiles as rows `robustness.heat_map` draws (percentile x case)."""
    names = [f"RMS p{p:g}" for p in PERCENTILES] + ["RMS max"]
    rows = [{"variant": n, "case": s["case"], "rms_err_mm": v, "diverged": v == math.inf or math.isnan(v),
             "saturated": False} for s in summary for n, v in zip(names, s["rms_mm"], strict=True)]
    return rows, names


def _meta(args: Any, params: Params, vfile: str, velocity_hz: float | None, spec_text: str) -> str:
    return (f"Monte Carlo: {args.samples} samples of seed {args.seed} from {vfile}, offline closed loop at "
            f"{float(params['controller_node']['rate_hz']):g} Hz, errors of x1d - x1 over {WINDOW_S:g}-"
            f"{args.duration:g} s; DOB and controller on the model of {args.params or 'config/eha.yaml'}"
            + (f"; x2 from the velocity estimator at {velocity_hz:g} Hz" if velocity_hz else "")
            + f". Unstable: diverged or non-finite (counted in the percentiles as infinite). Ran on: {spec_text}.")


def run_cli(args: Any) -> int:
    """./eha.sh robustness --samples N: the percentile table, the worst samples, the scatter and heat map."""
    params = load_params(args.params)
    cases = checked_cases(args)
    if cases is None:
        return 2
    vfile = args.variants or str(config_file("robustness_mc.yaml"))
    ranges = read_ranges(vfile, params["plant_node"])
    velocity_hz = read_velocity(vfile, params)
    jobs = sample_jobs(params, ranges, cases, args.duration, args.seed, args.samples, velocity_hz)
    spec = executor_spec(args)
    t0 = time.perf_counter()
    outcomes = run_on(spec, jobs, "sample")
    if outcomes is None:
        return 2
    wall = time.perf_counter() - t0
    rows = rows_of(jobs, outcomes)
    summary = summarize(rows, cases)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = _meta(args, params, vfile, velocity_hz, spec.describe())
    velocity = "estimator" if velocity_hz else "sensor"
    write_worst(out / "worst.yaml", rows, cases, args.worst, velocity)
    rerun = (f"./eha.sh robustness --variants {out / 'worst.yaml'} --cases {','.join(cases)} --duration "
             f"{args.duration:g}" + (f" --params {args.params}" if args.params else ""))
    failed = [f"sample {r['sample']} case {r['case']}: {r['failed']}" for r in rows if r["failed"]]
    md = (summary_markdown(summary, meta) + worst_markdown(rows, cases, args.worst)
          + f"\nRe-run the worst alone: {rerun}\n" + "".join(f"\nfailed after a retry: {f}" for f in failed)
          + ("\n" if failed else ""))
    (out / "robustness_mc.md").write_text(md)
    timing = {"executor": spec.describe(), "jobs": len(jobs), "wall_s": wall, "jobs_per_s": len(jobs) / wall}
    (out / "robustness_mc.json").write_text(json.dumps({"meta": meta, "summary": summary, "rows": rows,
                                                        "timing": timing}, indent=1))
    title = f"RMS error vs plant parameter ({Path(vfile).name}, {args.samples} samples, seed {args.seed})"
    scatter(rows, ranges, cases, out / "robustness_mc_scatter.png", title)
    hrows, names = percentile_heat_rows(summary)
    heat_map(hrows, names, cases, out / "robustness_mc.png", f"RMS percentiles over {args.samples} samples")
    print(md, end="")
    print(f"{len(jobs)} jobs ({args.samples} samples x {len(cases)} cases) in {wall:.1f} s on {spec.describe()} "
          f"(start-up included): {len(jobs) / wall:.2f} jobs/s")
    print(f"wrote {out}/robustness_mc.md, robustness_mc.json, robustness_mc.png, robustness_mc_scatter.png, worst.yaml")
    return 1 if failed else 0
