"""./eha.sh robustness: the offline closed loop over plant-vs-model variants, in parallel jobs.

Each job is one (variant, case): `eha_sim.simulate` with the plant's parameters changed as the
variant says (scale factors, values, changes during the run) while the DOB and the controller keep
the model of the run's parameters. Jobs are independent; `run_jobs` hands them to an executor (a
process pool over the machine's cores by default: the one thing a cluster run would replace).
Output: the table printed, Markdown and JSON tables, and a heat map (variants x cases, RMS on a log
colour scale, diverged and saturated marked).
"""
from __future__ import annotations

import argparse
import concurrent.futures
import copy
import dataclasses
import difflib
import json
import math
import os
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from eha_control.config import ConfigError, config_file, load_params
from eha_control.control.paper_cases import CASES, case_params
from eha_control.model.eha import EHAParams
from eha_control.param_specs import MODEL, rig_inconsistency
from eha_sim.plant import RigEffects, SensorModel
from eha_sim.simulate import metrics, simulate

SCALABLE = tuple(f.name for f in dataclasses.fields(EHAParams) if f.type in ("float", float))
SETTABLE = (*SCALABLE, "valve_tau", *(f.name for f in dataclasses.fields(SensorModel)),
            *(f.name for f in dataclasses.fields(RigEffects)))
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
            if out[name] < 0.0 or (kind == "scale" and v <= 0.0):
                raise ConfigError(f"{where}: {kind}: {name} must be > 0, got {v!r}")
    return out


def read_variants(path: str | os.PathLike, base: dict[str, Any]) -> list[Variant]:
    """The variants of a variant file, resolved against the plant parameters `base` (ConfigError if bad)."""
    try:
        raw = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such variant file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {getattr(exc, 'problem', None) or exc}") from None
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


def run_job(job: tuple[dict[str, dict[str, Any]], Variant, str, float]) -> dict[str, Any]:
    """One (variant, case): the closed loop and its figures over WINDOW_S to the end."""
    params, variant, case, duration = job
    p = job_params(params, case, variant)
    tr = simulate(p, duration, variant.events)
    m = metrics(tr, WINDOW_S, duration)
    u_max = float(p["controller_node"]["u_max"])
    idx = [i for i, t in enumerate(tr.t) if t >= WINDOW_S]
    sat = sum(1 for i in idx if abs(tr.u[i]) >= u_max * (1.0 - 1e-9)) / max(1, len(idx))
    stable = bool(m.get("stable", 0.0)) and math.isfinite(m["rms_err_mm"])
    return {"variant": variant.name, "case": case, "rms_err_mm": m["rms_err_mm"] if stable else math.inf,
            "max_err_mm": m["max_err_mm"] if stable else math.inf, "diverged": not stable,
            "saturated_fraction": sat, "saturated": sat > SAT_FRACTION,
            "max_abs_u_mA": m.get("max_abs_u_mA", math.nan)}


def run_jobs(jobs: Iterable[Any], fn: Callable[[Any], dict[str, Any]], executor: concurrent.futures.Executor
             ) -> list[dict[str, Any]]:
    """`fn` over `jobs` on `executor`, results in the jobs' order."""
    return list(executor.map(fn, jobs))


def _cell(r: dict[str, Any]) -> str:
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
            text = "diverged" if r["diverged"] else f"{r['rms_err_mm']:.2g}" + ("\nsat" if r["saturated"] else "")
            shade = 1.0 if r["diverged"] else float(np.asarray(im.norm(r["rms_err_mm"])))
            ax.text(j, i, text, ha="center", va="center", fontsize=7, color="black" if shade > 0.6 else "white")
    ax.set_xticks(range(len(cases)), [f"case {c}" for c in cases])
    ax.set_yticks(range(len(variants)), variants, fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, label="RMS tracking error [mm]")
    fig.tight_layout()
    fig.savefig(path)


def run_cli(args: argparse.Namespace) -> int:
    params = load_params(args.params)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES]
    if bad or not cases:
        print(f"eha.sh robustness: --cases: unknown case(s) {', '.join(bad) or '(none)'} "
              f"(one or more of {', '.join(CASES)})", file=sys.stderr)
        return 2
    if args.duration <= WINDOW_S:
        print(f"eha.sh robustness: --duration must be > {WINDOW_S} s (the RMS is taken from {WINDOW_S} s on)",
              file=sys.stderr)
        return 2
    vfile = args.variants or config_file("robustness.yaml")
    variants = read_variants(vfile, params["plant_node"])
    jobs = [(params, v, c, args.duration) for v in variants for c in cases]
    workers = args.jobs or os.cpu_count() or 1
    with concurrent.futures.ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as ex:
        rows = run_jobs(jobs, run_job, ex)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = [v.name for v in variants]
    meta = (f"Offline closed loop at {float(params['controller_node']['rate_hz']):g} Hz, RMS of x1d - x1 over "
            f"{WINDOW_S:g}-{args.duration:g} s; plant per variant ({vfile}), DOB and controller on the model of "
            f"{args.params or 'config/eha.yaml'}"
            + (" (variants with model_too: plant = model, gains designed for it)" if any(v.model_too for v in variants)
               else "")
            + f". (sat): |u| at u_max more than {100 * SAT_FRACTION:g} % of the time.")
    md = markdown(rows, names, cases, meta)
    (out / "robustness.md").write_text(md)
    (out / "robustness.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1, default=str))
    heat_map(rows, names, cases, out / "robustness.png", f"RMS tracking error, plant vs model ({Path(vfile).name})")
    print(md, end="")
    print(f"wrote {out}/robustness.md, robustness.json, robustness.png")
    return 0
