"""./eha.sh robustness: the offline closed loop over plant-vs-model variants, in parallel jobs.

Each job is one (variant, case): `eha_sim.simulate` with the plant's parameters changed as the
variant says (scale factors, values, changes during the run) while the DOB and the controller keep
the model of the run's parameters. Jobs are independent; `executor.run_all` hands them to Dask (a
LocalCluster of one worker per core by default, or a running scheduler) or to a process pool.
Output: the table printed, Markdown and JSON tables, and a heat map (variants x cases, RMS on a log
colour scale, diverged and saturated marked).
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import difflib
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from eha_control.config import ConfigError, config_file, load_params
from eha_control.control.paper_cases import CASES, case_params
from eha_control.model.eha import EHAParams
from eha_control.param_specs import MODEL, PLANT, numeric_range, rig_inconsistency
from eha_control.tools.executor import ExecutorError, ExecutorSpec, Outcome, run_all
from eha_sim.plant import RigEffects, SensorModel
from eha_sim.simulate import metrics, simulate

SCALABLE = tuple(f.name for f in dataclasses.fields(EHAParams) if f.type in ("float", float))
SENSOR_PARAMS = tuple("noise_seed" if f.name == "seed" else f.name for f in dataclasses.fields(SensorModel)
                      if f.init)  # plant_node's names of SensorModel.from_dict
SETTABLE = tuple(dict.fromkeys((*SCALABLE, "valve_tau", *SENSOR_PARAMS,
                                *(f.name for f in dataclasses.fields(RigEffects)))))
WINDOW_S = 2.0  # RMS from this time to the end of the run [s]
SAT_FRACTION = 0.01  # a job whose |u| sits at u_max for more than this fraction of the window is marked saturated


@dataclasses.dataclass(frozen=True)
class Variant:
    """How the plant differs from the model: values from t = 0, and (t, values) changes during the run."""

    name: str
    plant: dict[str, float]
    events: tuple[tuple[float, dict[str, float]], ...] = ()
    model_too: bool = False  # the DOB and the controller get the plant's model values as well (plant = model)


def _values(where: str, body: Any, base: dict[str, Any]) -> dict[str, float]:
    """The absolute plant values of one `scale`/`set` block pair."""
    if not isinstance(body, dict) or set(body) - {"scale", "set", "t"}:
        raise ConfigError(f"{where}: expected 'scale:' and/or 'set:' mappings, got {body!r}")
    out: dict[str, float] = {}
    for kind, allowed in (("scale", SCALABLE), ("set", SETTABLE)):
        block = body.get(kind) or {}
        if not isinstance(block, dict):
            raise ConfigError(f"{where}: {kind} must map parameter names to numbers")
        for name, v in block.items():
            if name not in allowed:
                close = difflib.get_close_matches(str(name), allowed, n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                raise ConfigError(f"{where}: {kind}: unknown plant parameter '{name}'{hint}")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{where}: {kind}: {name} must be a finite number, got {v!r}")
            out[name] = float(v) * float(base[name]) if kind == "scale" else float(v)
            if kind == "scale" and v <= 0.0:
                raise ConfigError(f"{where}: {kind}: {name} must be > 0, got {v!r}")
            lo, hi = numeric_range(PLANT[name])
            if not lo <= out[name] <= hi:
                raise ConfigError(f"{where}: {kind}: {name}={out[name]:g} outside [{lo:g}, {hi:g}] {PLANT[name][1]}")
    return out


def load_yaml(path: str | os.PathLike) -> Any:
    """A variant (or ranges) file's YAML (ConfigError if it cannot be read)."""
    try:
        return yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such variant file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {getattr(exc, 'problem', None) or exc}") from None


VELOCITY_SOURCES = ("sensor", "estimator")  # x2: the plant's velocity sensor, or the CAN bridge's estimator on x1


def read_velocity(path: str | os.PathLike, params: dict[str, dict[str, Any]]) -> float | None:
    """A variant file's `velocity:` (default sensor): the estimator's bandwidth [Hz] (can_bridge_node's
    velocity_bandwidth_hz) for `estimator`, None for the plant's velocity sensor."""
    raw = load_yaml(path)
    source = raw.get("velocity", "sensor") if isinstance(raw, dict) else "sensor"
    if source not in VELOCITY_SOURCES:
        raise ConfigError(f"{path}: velocity must be one of {', '.join(VELOCITY_SOURCES)}, got {source!r}")
    return float(params["can_bridge_node"]["velocity_bandwidth_hz"]) if source == "estimator" else None


def read_variants(path: str | os.PathLike, base: dict[str, Any]) -> list[Variant]:
    """The variants of a variant file, resolved against the plant parameters `base` (ConfigError if bad)."""
    raw = load_yaml(path)
    if not isinstance(raw, dict) or not isinstance(raw.get("variants"), dict) or not raw["variants"]:
        raise ConfigError(f"{path}: expected 'variants:' mapping each name to its changes")
    out = []
    for name, body in raw["variants"].items():
        where = f"{path}: variant '{name}'"
        body = body or {}
        if not isinstance(body, dict) or set(body) - {"scale", "set", "events", "model_too"}:
            got = sorted(body) if isinstance(body, dict) else repr(body)
            raise ConfigError(f"{where}: keys are scale, set, events and model_too, got {got}")
        model_too = body.get("model_too", False)
        if not isinstance(model_too, bool):
            raise ConfigError(f"{where}: model_too must be true or false, got {model_too!r}")
        events = []
        for k, ev in enumerate(body.get("events") or []):
            t = ev.get("t") if isinstance(ev, dict) else None
            if isinstance(t, bool) or not isinstance(t, (int, float)) or not t >= 0.0:
                raise ConfigError(f"{where}: events[{k}]: needs 't: T' with T >= 0 [s]")
            events.append((float(t), _values(f"{where}: events[{k}]", ev, base)))
        plant = _values(where, {k: body.get(k) for k in ("scale", "set")}, base)
        for values in (plant, *(e[1] for e in events)):
            reason = rig_inconsistency({**base, **plant, **values})
            if reason:
                raise ConfigError(f"{where}: {reason}")
        out.append(Variant(str(name), plant, tuple(events), model_too))
    return out


MODEL_NAMES = tuple(n for n in MODEL if n != "rate_hz")  # the model (7): what model_too hands to the model


def job_params(params: dict[str, dict[str, Any]], case: str, variant: Variant) -> dict[str, dict[str, Any]]:
    """The run's parameters for one job: the case's, with the variant's plant. model_too: the DOB and the
    controller get the same model values (their damping is then designed for them), and the PI
    baseline's feed-forward is that model's alpha/(gamma kv sqrt(Ps))."""
    p = case_params(case, copy.deepcopy(params))
    p["plant_node"].update(variant.plant)
    if variant.model_too:
        model = {k: v for k, v in variant.plant.items() if k in MODEL_NAMES}
        for node in ("dob_node", "controller_node"):
            p[node].update(model)
        c = p["controller_node"]
        c["pi_Kff"] = float(c["alpha"]) / (float(c["gamma"]) * float(c["kv"]) * math.sqrt(float(c["Ps"])))
    return p


Job = tuple[dict[str, dict[str, Any]], Variant, str, float] | tuple[dict[str, dict[str, Any]], Variant, str,
                                                                  float, float | None]


def run_job(job: Job) -> dict[str, Any]:
    """One (variant, case[, velocity estimator bandwidth]): the closed loop and its figures over WINDOW_S to
    the end (x2 from the CAN bridge's velocity estimator when a bandwidth [Hz] is given)."""
    params, variant, case, duration, *velocity = job
    p = job_params(params, case, variant)
    tr = simulate(p, duration, variant.events, velocity[0] if velocity else None)
    m = metrics(tr, WINDOW_S, duration)
    u_max = float(p["controller_node"]["u_max"])
    idx = [i for i, t in enumerate(tr.t) if t >= WINDOW_S]
    sat = sum(1 for i in idx if abs(tr.u[i]) >= u_max * (1.0 - 1e-9)) / max(1, len(idx))
    stable = bool(m.get("stable", 0.0)) and math.isfinite(m["rms_err_mm"])
    return {"variant": variant.name, "case": case, "rms_err_mm": m["rms_err_mm"] if stable else math.inf,
            "max_err_mm": m["max_err_mm"] if stable else math.inf, "diverged": not stable,
            "saturated_fraction": sat, "saturated": sat > SAT_FRACTION,
            "max_abs_u_mA": m.get("max_abs_u_mA", math.nan)}


def _cell(r: dict[str, Any]) -> str:
    if r.get("failed"):
        return "failed"
    if r["diverged"]:
        return "diverged"
    return f"{r['rms_err_mm']:.4f}" + (" (sat)" if r["saturated"] else "")


def markdown(rows: list[dict[str, Any]], variants: list[str], cases: list[str], meta: str) -> str:
    by = {(r["variant"], r["case"]): r for r in rows}
    head = "| variant | " + " | ".join(f"case {c} RMS [mm]" for c in cases) + " |"
    lines = [meta, "", head, "|---|" + "---|" * len(cases)]
    lines += [f"| {v} | " + " | ".join(_cell(by[(v, c)]) for c in cases) + " |" for v in variants]
    return "\n".join(lines) + "\n"


def heat_map(rows: list[dict[str, Any]], variants: list[str], cases: list[str], path: Path, title: str) -> None:
    from matplotlib.colors import LogNorm  # matplotlib: only when drawing (the shell tools start faster)
    from matplotlib.figure import Figure

    by = {(r["variant"], r["case"]): r for r in rows}
    rms = np.array([[by[(v, c)]["rms_err_mm"] for c in cases] for v in variants], dtype=float)
    finite = rms[np.isfinite(rms) & (rms > 0)]
    lo, hi = (finite.min(), finite.max()) if finite.size else (1e-4, 1.0)
    fig = Figure(figsize=(4.2 + 1.3 * len(cases), 1.2 + 0.42 * len(variants)), dpi=110)
    ax = fig.add_subplot()
    masked = np.ma.masked_invalid(np.where(rms > 0, rms, np.nan))
    im = ax.imshow(masked, cmap="viridis", norm=LogNorm(vmin=lo, vmax=max(hi, lo * 1.0001)), aspect="auto")
    ax.set_facecolor("0.55")  # diverged cells: grey
    for i, v in enumerate(variants):
        for j, c in enumerate(cases):
            r = by[(v, c)]
            text = "failed" if r.get("failed") else "diverged" if r["diverged"] else \
                f"{r['rms_err_mm']:.2g}" + ("\nsat" if r["saturated"] else "")
            shade = 1.0 if r["diverged"] else float(np.asarray(im.norm(r["rms_err_mm"])))
            ax.text(j, i, text, ha="center", va="center", fontsize=7, color="black" if shade > 0.6 else "white")
    ax.set_xticks(range(len(cases)), [f"case {c}" for c in cases])
    ax.set_yticks(range(len(variants)), variants, fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, label="RMS tracking error [mm]")
    fig.tight_layout()
    fig.savefig(path)


def checked_cases(args: argparse.Namespace) -> list[str] | None:
    """--cases and --duration checked: the cases, or None after one line on stderr."""
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES]
    if bad or not cases:
        print(f"eha.sh robustness: --cases: unknown case(s) {', '.join(bad) or '(none)'} "
              f"(one or more of {', '.join(CASES)})", file=sys.stderr)
        return None
    if args.duration <= WINDOW_S:
        print(f"eha.sh robustness: --duration must be > {WINDOW_S} s (the RMS is taken from {WINDOW_S} s on)",
              file=sys.stderr)
        return None
    return cases


def executor_spec(args: argparse.Namespace) -> ExecutorSpec:
    """--executor, --jobs and --scheduler as an ExecutorSpec."""
    return ExecutorSpec(args.executor, args.jobs, args.scheduler)


def run_on(spec: ExecutorSpec, jobs: list[Any], what: str) -> list[Outcome] | None:
    """`run_job` over the jobs on the executor; None after one line on stderr if it cannot be had."""
    try:
        return run_all(run_job, jobs, spec, what)
    except ExecutorError as exc:
        print(f"eha.sh robustness: {exc}", file=sys.stderr)
        return None


def _failed_row(job: Job, o: Outcome) -> dict[str, Any]:
    return {"variant": job[1].name, "case": job[2], "rms_err_mm": math.nan, "max_err_mm": math.nan,
            "diverged": True, "saturated_fraction": math.nan, "saturated": False, "max_abs_u_mA": math.nan,
            "failed": o.error}


def run_cli(args: argparse.Namespace) -> int:
    params = load_params(args.params)
    cases = checked_cases(args)
    if cases is None:
        return 2
    vfile = args.variants or config_file("robustness.yaml")
    variants = read_variants(vfile, params["plant_node"])
    velocity = read_velocity(vfile, params)
    jobs = [(params, v, c, args.duration, velocity) for v in variants for c in cases]
    spec = executor_spec(args)
    outcomes = run_on(spec, jobs, "job")
    if outcomes is None:
        return 2
    rows = [o.value if o.ok else _failed_row(j, o) for j, o in zip(jobs, outcomes, strict=True)]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = [v.name for v in variants]
    meta = (f"Offline closed loop at {float(params['controller_node']['rate_hz']):g} Hz, RMS of x1d - x1 over "
            f"{WINDOW_S:g}-{args.duration:g} s; plant per variant ({vfile}), DOB and controller on the model of "
            f"{args.params or 'config/eha.yaml'}"
            + (" (variants with model_too: plant = model, gains designed for it)" if any(v.model_too for v in variants)
               else "")
            + (f"; x2 from the velocity estimator at {velocity:g} Hz" if velocity else "")
            + f". (sat): |u| at u_max more than {100 * SAT_FRACTION:g} % of the time.")
    md = markdown(rows, names, cases, meta)
    failed = [f"{r['variant']} / case {r['case']}: {r['failed']}" for r in rows if r.get("failed")]
    md += "".join(f"\nfailed after a retry: {f}" for f in failed) + ("\n" if failed else "")
    (out / "robustness.md").write_text(md)
    (out / "robustness.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1, default=str))
    heat_map(rows, names, cases, out / "robustness.png", f"RMS tracking error, plant vs model ({Path(vfile).name})")
    print(md, end="")
    print(f"wrote {out}/robustness.md, robustness.json, robustness.png")
    return 1 if failed else 0
