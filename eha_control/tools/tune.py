"""./eha.sh tune: the design's free parameters chosen by Optuna (TPE, seeded) on Monte Carlo plants.

The search space (config/tune.yaml) names each parameter, the params-file section it lives in and its
bounds, which must lie within its parameter spec's range (eha_control/param_specs.py). A trial's
candidate is checked first: its designed loop (`controller_gains`, the sampled-data design with the DOB
in the loop) must be stable, else the trial is rejected without simulation. Otherwise every sample of
the Monte Carlo set (`montecarlo.sample_jobs`: the ranges file, --samples, --seed) runs through the
executor and the objective is the p95 or the max of the RMS errors. The best candidate is written as a
params overlay (`./eha.sh run --params` takes it) and validated on a held-out sample set (another seed)
against the shipped defaults. ROS-free.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from eha_control.config import ConfigError, config_file, load_params
from eha_control.control.design import controller_gains, loop_matrix, poles
from eha_control.control.paper_cases import case_params
from eha_control.param_specs import NODE_SPECS, numeric_range
from eha_control.tools.executor import ExecutorError, ExecutorSpec, Runner, open_runner
from eha_control.tools.montecarlo import Range, read_ranges, rows_of, sample_jobs, summarize
from eha_control.tools.robustness import load_yaml, read_velocity, run_job

COMMON = "/**"  # a parameter of every node (the DOB's KP, KI: the DOB and the controller's design)
Params = dict[str, dict[str, Any]]


@dataclasses.dataclass(frozen=True)
class Dim:
    """One free parameter: its params-file section and search bounds (log-uniform if `log`)."""

    name: str
    section: str
    low: float
    high: float
    log: bool
    why: str

    def sections(self, params: Params) -> list[str]:
        """The parameter sections it sets: its own, or for /** every section that has it."""
        return [s for s in params if self.name in params[s]] if self.section == COMMON else [self.section]


def _dim(where: str, name: str, body: Any) -> Dim:
    """One search-space entry checked against its parameter spec (ConfigError naming it)."""
    if not isinstance(body, dict) or set(body) - {"section", "low", "high", "log", "why"}:
        raise ConfigError(f"{where}: {name}: expected section, low, high, log and why, got {body!r}")
    section, lo, hi, log = body.get("section"), body.get("low"), body.get("high"), body.get("log", False)
    specs = [NODE_SPECS[s] for s in ("dob_node", "controller_node")] if section == COMMON else \
        [NODE_SPECS[section]] if section in NODE_SPECS else []
    if not specs:
        raise ConfigError(f"{where}: {name}: section must be {COMMON} or one of {', '.join(NODE_SPECS)}, "
                          f"got {section!r}")
    if not all(name in s for s in specs):
        raise ConfigError(f"{where}: {name}: not a parameter of {section}")
    bad = f"{where}: {name}: needs finite low < high (> 0 with log: true), got [{lo!r}, {hi!r}]"
    if not isinstance(lo, (int, float)) or not isinstance(hi, (int, float)) or isinstance(lo, bool) \
            or isinstance(hi, bool):
        raise ConfigError(bad)
    lo, hi = float(lo), float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi)) or not lo < hi or (log and lo <= 0) or not isinstance(log, bool):
        raise ConfigError(bad)
    for s in specs:
        s_lo, s_hi = numeric_range(s[name])
        if not (s_lo <= lo and hi <= s_hi):
            raise ConfigError(f"{where}: {name}: [{lo:g}, {hi:g}] reaches outside its range "
                              f"[{s_lo:g}, {s_hi:g}] {s[name][1]}")
    if not isinstance(body.get("why"), str) or not body["why"].strip():
        raise ConfigError(f"{where}: {name}: needs 'why:', one line saying why these bounds")
    return Dim(name, str(section), lo, hi, log, body["why"].strip())


def read_space(path: str | Path) -> list[Dim]:
    """The `space:` of a search-space file (ConfigError if bad)."""
    raw = load_yaml(path)
    if not isinstance(raw, dict) or not isinstance(raw.get("space"), dict) or not raw["space"]:
        raise ConfigError(f"{path}: expected 'space:' mapping parameter names to their bounds")
    return [_dim(f"{path}: space", str(n), b) for n, b in raw["space"].items()]


def with_values(params: Params, space: Sequence[Dim], values: dict[str, float]) -> Params:
    """The parameters with the candidate's values set where each lives."""
    p = copy.deepcopy(params)
    for d in space:
        for s in d.sections(p):
            p[s][d.name] = float(values[d.name])
    return p


def overlay_doc(space: Sequence[Dim], values: dict[str, float]) -> dict[str, Any]:
    """The candidate as a params-file document (ROS form) that `./eha.sh run --params` takes."""
    doc: dict[str, Any] = {}
    for d in space:
        doc.setdefault(d.section, {"ros__parameters": {}})["ros__parameters"][d.name] = float(values[d.name])
    return doc


def design_rejection(params: Params, case: str) -> str | None:
    """Why the case's designed loop (model as plant, DOB in the loop) is unstable, or None if it is stable:
    the damping design finds no stable gains, or a pole of the sampled loop is not in the left half-plane."""
    cp = case_params(case, params)["controller_node"]
    dt = 1.0 / float(cp["rate_hz"])
    try:
        model, gains, design = controller_gains(cp, dt)
    except ValueError as exc:
        return str(exc)
    s = design.poles if design is not None else \
        tuple(poles(loop_matrix(model, gains, float(cp["KP"]), float(cp["KI"]), dt), dt))
    worst = max(complex(v).real for v in s)
    return f"a designed pole at Re = {worst:.3g} 1/s" if worst >= 0.0 else None


def objective_of(rms: Sequence[float], objective: str) -> float:
    """The p95 or the max of the RMS errors (an unstable sample's inf counts as the largest)."""
    a = np.asarray(rms, dtype=float)
    if not a.size:
        return math.inf
    return float(np.percentile(a, 95.0, method="inverted_cdf")) if objective == "p95" else float(a.max())


@dataclasses.dataclass(frozen=True)
class SampleSet:
    """The Monte Carlo plants a candidate is judged on."""

    ranges: tuple[Range, ...]
    case: str
    duration: float
    seed: int
    samples: int
    velocity_hz_key: bool  # x2 from the velocity estimator (its bandwidth: the candidate's can_bridge_node)

    def evaluate(self, params: Params, run: Runner) -> list[dict[str, Any]]:
        """Every sample's row for these parameters."""
        vel = float(params["can_bridge_node"]["velocity_bandwidth_hz"]) if self.velocity_hz_key else None
        jobs = sample_jobs(params, self.ranges, [self.case], self.duration, self.seed, self.samples, vel)
        return rows_of(jobs, run(run_job, jobs))


def study_trial(trial: Any, space: Sequence[Dim], base: Params, sset: SampleSet, objective: str, run: Runner,
                log: Callable[[str], None]) -> float:
    """One Optuna trial: suggest, reject an unstable design, else the objective over the sample set."""
    import optuna

    values = {d.name: trial.suggest_float(d.name, d.low, d.high, log=d.log) for d in space}
    p = with_values(base, space, values)
    reason = design_rejection(p, sset.case)
    if reason:
        trial.set_user_attr("rejected", reason)
        log(f"trial {trial.number}: rejected before simulation: {reason}")
        raise optuna.TrialPruned(reason)
    rows = sset.evaluate(p, run)
    ok = [r for r in rows if not r["failed"]]
    value = objective_of([r["rms_err_mm"] for r in ok], objective)
    trial.set_user_attr("failed", len(rows) - len(ok))
    trial.set_user_attr("unstable", sum(1 for r in ok if r["diverged"]))
    log(f"trial {trial.number}: {objective} RMS {value:.5g} mm ({trial.user_attrs['unstable']} unstable, "
        f"{trial.user_attrs['failed']} failed of {len(rows)}); "
        + ", ".join(f"{k}={v:.4g}" for k, v in values.items()))
    return value


def _study(args: Any) -> Any:
    """The Optuna study (in args.storage if given: resumed when it exists); ConfigError if the storage cannot
    be opened. TPE seeded with --tpe-seed plus the trials already stored: a resumed study goes on to new
    candidates instead of repeating its first ones."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        study = optuna.create_study(storage=args.storage, study_name=args.study, direction="minimize",
                                    load_if_exists=True)
    except Exception as exc:  # optuna's storages raise their backends' errors: one line for any
        raise ConfigError(f"--storage {args.storage}: cannot open the study: {str(exc).splitlines()[0]}") from None
    study.sampler = optuna.samplers.TPESampler(seed=args.tpe_seed + len(study.trials))
    return study


def trials_markdown(study: Any, objective: str) -> str:
    """One line per trial: its objective (or why it was rejected) and the best so far."""
    lines = [f"| trial | {objective} RMS [mm] | best so far [mm] | note |", "|---|---|---|---|"]
    best = math.inf
    for t in study.trials:
        v = t.value if t.value is not None else math.nan
        best = min(best, v) if math.isfinite(v) or v == math.inf else best
        note = t.user_attrs.get("rejected", "") or (f"{t.user_attrs.get('unstable', 0)} unstable" if
                                                    t.user_attrs.get("unstable") else "")
        lines.append(f"| {t.number} | {'rejected' if math.isnan(v) else f'{v:.5g}'} | {best:.5g} | {note} |")
    return "\n".join(lines) + "\n"


def plot_trials(study: Any, objective: str, path: Path) -> None:
    """The objective over the trials and the best so far (rejected trials as crosses on the bottom edge)."""
    from matplotlib.figure import Figure

    done = [(t.number, t.value) for t in study.trials if t.value is not None and math.isfinite(t.value)]
    rejected = [t.number for t in study.trials if t.value is None]
    fig = Figure(figsize=(6.0, 3.4), dpi=100)
    ax = fig.add_subplot()
    if done:
        n, v = zip(*done, strict=True)
        ax.plot(n, v, "o", ms=4, label=f"trial's {objective} RMS")
        ax.step(n, np.minimum.accumulate(v), where="post", label="best so far")
        if rejected:
            ax.plot(rejected, [min(v)] * len(rejected), "x", color="C3", label="rejected (unstable design)")
        ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel(f"{objective} of RMS error [mm]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def holdout_markdown(rows: dict[str, list[dict[str, Any]]], case: str, meta: str) -> str:
    """The held-out set's percentiles for each candidate (same samples)."""
    lines = [meta, "", "| parameters | samples | failed | unstable | RMS p50 [mm] | RMS p95 [mm] | RMS max [mm] | "
             "max err p95 [mm] |", "|---|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        s = summarize(r, [case])[0]
        lines.append(f"| {name} | {s['samples']} | {s['failed']} | {100 * s['unstable_share']:.1f} % | "
                     + " | ".join(f"{v:.5g}" for v in s["rms_mm"]) + f" | {s['max_mm'][1]:.5g} |")
    return "\n".join(lines) + "\n"


def write_overlay(path: Path, space: Sequence[Dim], values: dict[str, float], header: str) -> None:
    """The tuned values as a params overlay, checked by loading it as `run --params` would."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"# {line}\n" for line in header.splitlines())
                    + yaml.safe_dump(overlay_doc(space, values), sort_keys=False))
    load_params(path)


def _sets(args: Any, base: Params) -> tuple[SampleSet, SampleSet, str]:
    """The tuning and the held-out sample sets, and the ranges file."""
    vfile = args.ranges or str(config_file("robustness_mc.yaml"))
    ranges = tuple(read_ranges(vfile, base["plant_node"]))
    sset = SampleSet(ranges, args.case, args.duration, args.seed, args.samples, read_velocity(vfile, base) is not None)
    held = dataclasses.replace(sset, seed=args.holdout_seed if args.holdout_seed is not None else args.seed + 1,
                               samples=args.holdout_samples or args.samples)
    return sset, held, vfile


def run_cli(args: Any) -> int:
    """./eha.sh tune: the study, the overlay and the held-out comparison; the exit code."""
    from eha_control.tools.robustness import WINDOW_S

    if args.duration <= WINDOW_S:
        print(f"eha.sh tune: --duration must be > {WINDOW_S} s (the RMS is taken from {WINDOW_S} s on)",
              file=sys.stderr)
        return 2
    base = load_params(args.params)
    space = read_space(args.space or config_file("tune.yaml"))
    sset, held, vfile = _sets(args, base)
    if held.seed == sset.seed:
        print("eha.sh tune: --holdout-seed must differ from --seed (the held-out samples are other plants)",
              file=sys.stderr)
        return 2
    study = _study(args)
    if not study.trials:  # a new study's first trial: the starting parameters, so every trial is judged against them
        study.enqueue_trial({d.name: float(base[d.sections(base)[0]][d.name]) for d in space})
    spec = ExecutorSpec(args.executor, args.jobs, args.scheduler)
    out = Path(args.out)
    report = out.with_suffix("")
    report.mkdir(parents=True, exist_ok=True)
    try:
        with open_runner(spec, "sample") as run:
            study.optimize(lambda t: study_trial(t, space, base, sset, args.objective, run, print),
                           n_trials=args.trials)
            done = [t for t in study.trials if t.value is not None]
            if not done:
                print("eha.sh tune: every trial was rejected (unstable design): widen or move config/tune.yaml's "
                      "bounds", file=sys.stderr)
                return 1
            best = study.best_trial
            if set(best.params) != {d.name for d in space}:
                raise ConfigError(f"study '{args.study}' in {args.storage} was made over other parameters "
                                  f"({', '.join(sorted(best.params))}): use another --study")
            tuned = with_values(base, space, best.params)
            rows = {"shipped defaults": held.evaluate(base, run), "tuned": held.evaluate(tuned, run)}
    except ExecutorError as exc:
        print(f"eha.sh tune: {exc}", file=sys.stderr)
        return 2
    header = (f"./eha.sh tune: case {sset.case}, {args.objective} of RMS over {sset.samples} samples of seed "
              f"{sset.seed} ({vfile}); best of {len(study.trials)} trials (trial {best.number}, "
              f"{best.value:.5g} mm)\nrun with: ./eha.sh run --params {out}")
    write_overlay(out, space, best.params, header)
    meta = (f"Held out: {held.samples} samples of seed {held.seed} ({vfile}), case {held.case}, {held.duration:g} s; "
            f"ran on {spec.describe()}")
    md = trials_markdown(study, args.objective) + "\n" + holdout_markdown(rows, held.case, meta)
    md += "\n| parameter | shipped | tuned |\n|---|---|---|\n" + "".join(
        f"| {d.name} | {base[d.sections(base)[0]][d.name]:.5g} | {best.params[d.name]:.5g} |\n" for d in space)
    (report / "tune.md").write_text(md)
    plot_trials(study, args.objective, report / "tune.png")
    print(md, end="")
    print(f"wrote {out} (./eha.sh run --params {out}), {report}/tune.md, {report}/tune.png")
    return 0
