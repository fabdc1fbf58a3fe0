"""Parameter files: the ROS 2 `node: ros__parameters:` YAML, read and checked without ROS."""
from __future__ import annotations

import difflib
import os
from pathlib import Path
from typing import Any

import yaml

from eha_control.param_specs import EXTRA_DEFAULTS, NODE_SPECS, check_value, rig_inconsistency

NODES = ("plant_node", "dob_node", "controller_node", "reference_node", "recorder_node")
ROS_BUILTIN_PARAMS = ("use_sim_time", "start_type_description_service")  # declared by rclpy itself
WILDCARDS = ("/**", "**")


class ConfigError(ValueError):
    """A parameters file that cannot be used; the message names the file, the section and the key."""


def config_file(name: str) -> Path:
    """config/<name> of the source tree, or of the installed share/eha_control."""
    here = Path(__file__).resolve().parent.parent / "config" / name
    if here.exists():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("eha_control")) / "config" / name
    except Exception as exc:  # pragma: no cover - only without a source tree
        raise FileNotFoundError(f"config/{name} not found") from exc


def default_params_file() -> Path:
    """config/eha.yaml of the source tree, or of the installed share/eha_control."""
    return config_file("eha.yaml")


def load_params(path: str | os.PathLike | None = None) -> dict[str, dict[str, Any]]:
    """Return {node_name: {param: value}} with defaults, overlaid by `path` if given.

    As with rcl's --params-file, the overlay's `/**` section reaches every node, those only the
    defaults name (can_bridge_node, rig_emulator) included, and its own node sections win over it.
    """
    params = _defaults()
    if path is not None:
        overlay_params(params, path)
    return params


def _defaults() -> dict[str, dict[str, Any]]:
    """config/eha.yaml with its `/**` section merged into every section."""
    common, params = _read(default_params_file())
    for name in set(NODES) | set(params):
        params[name] = {**common, **params.get(name, {})}
    return params


def overlay_params(params: dict[str, dict[str, Any]], path: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """Lay the params file `path` over `params` (in place; returned): its `/**` section over every
    section, then its node sections over that. Every name, type and range is checked first
    (`check_overlay`): a file with a typo or a wrong value changes nothing and raises ConfigError."""
    common, overlay = _read(Path(path))
    common, overlay = check_overlay(path, common, overlay)
    plant = {**params.get("plant_node", {}), **common, **overlay.get("plant_node", {})}
    for name, values in (("plant_node", plant), ("rig_emulator", {**plant, **params.get("rig_emulator", {}), **common,
                                                                   **overlay.get("rig_emulator", {})})):
        reason = rig_inconsistency(values)
        if reason:
            raise ConfigError(f"{path}: {name}: {reason}")
    for name in set(params) | set(overlay):
        params.setdefault(name, {}).update({**common, **overlay.get(name, {})})
    return params


def read_overlay(path: str | os.PathLike) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """A params file's `/**` section and node sections, every name, type and range checked (ConfigError)."""
    return check_overlay(path, *_read(Path(path)))


def known_params(defaults: dict[str, dict[str, Any]] | None = None) -> dict[str, dict[str, Any]]:
    """{section: {name: default}} of every parameter a section of a params file may set."""
    defaults = defaults if defaults is not None else _defaults()
    known = {}
    for node, values in defaults.items():
        names = {**{k: EXTRA_DEFAULTS.get(k) for k in NODE_SPECS.get(node, {})}, **values}
        if node == "rig_emulator":  # the emulator reads plant_node, then its own section
            names = {**defaults.get("plant_node", {}), **names}
        known[node] = {**dict.fromkeys(ROS_BUILTIN_PARAMS, False), **names}
    return known


def _nearest(name: str, choices: Any) -> str:
    close = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


_TYPE_NAMES = {bool: "true or false", float: "a number", int: "an integer", str: "a string"}


def _checked(where: str, name: str, value: Any, default: Any, node: str) -> Any:
    """`value` as the parameter's type (an int where a float is expected becomes a float), or ConfigError."""
    if isinstance(default, bool) or isinstance(value, bool):
        ok = isinstance(default, bool) == isinstance(value, bool) or default is None
    elif isinstance(default, float):
        ok = isinstance(value, (int, float))
        value = float(value) if ok else value
    elif isinstance(default, int):
        ok = isinstance(value, int)
    elif isinstance(default, str):
        ok = isinstance(value, str)
    elif isinstance(default, list) and default and isinstance(default[0], str):
        ok = isinstance(value, list) and all(isinstance(v, str) for v in value)
    elif isinstance(default, list):
        ok = isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        value = [float(v) for v in value] if ok and default and isinstance(default[0], float) else value
    else:
        ok = True
    if not ok:
        want = (("a list of strings" if default and isinstance(default[0], str) else "a list of numbers")
                if isinstance(default, list) else _TYPE_NAMES.get(type(default), ""))
        raise ConfigError(f"{where}: {name} must be {want} (as in config/eha.yaml), got {value!r}")
    spec = NODE_SPECS.get(node, {}).get(name)
    reason = check_value(spec, name, value) if spec is not None else None
    if reason:
        raise ConfigError(f"{where}: {reason}")
    return value


def check_overlay(path: str | os.PathLike, common: dict[str, Any], overlay: dict[str, dict[str, Any]],
                  known: dict[str, dict[str, Any]] | None = None) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The overlay's sections with every name known, every value of its parameter's type and in range.

    As with rcl, a `/**` value reaches the sections that declare the name; it must be known to one.
    """
    known = known if known is not None else known_params()
    out: dict[str, dict[str, Any]] = {}
    for node, values in overlay.items():
        if node not in known:
            raise ConfigError(f"{path}: unknown section '{node}'{_nearest(node, known)}; "
                              f"sections: {', '.join(sorted(known))}")
        out[node] = {}
        for name, value in values.items():
            if name not in known[node]:
                raise ConfigError(f"{path}: {node}: unknown parameter '{name}'{_nearest(name, known[node])}")
            out[node][name] = _checked(f"{path}: {node}", name, value, known[node][name], node)
    common_out = {}
    for name, value in common.items():
        owners = [n for n in known if name in known[n]]
        if not owners:
            every = {k for names in known.values() for k in names}
            raise ConfigError(f"{path}: /**: unknown parameter '{name}'{_nearest(name, every)}")
        for n in owners:
            common_out[name] = _checked(f"{path}: /** ({n})", name, value, known[n][name], n)
    return common_out, out


def _read(path: Path) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The `/**` wildcard section and the per-node sections of a params file (ConfigError if unusable)."""
    try:
        with open(path) as f:
            raw = yaml.safe_load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such parameters file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a parameters file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        raise ConfigError(f"{path}: not valid YAML{at}: {getattr(exc, 'problem', None) or exc}") from None
    if raw is None:
        return {}, {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected 'node_name: ros__parameters: ...' sections, got a {type(raw).__name__}")
    common: dict[str, Any] = {}
    out: dict[str, dict[str, Any]] = {}
    for node, body in raw.items():
        if not isinstance(body, dict) or "ros__parameters" not in body:
            raise ConfigError(f"{path}: section '{node}' has no ros__parameters "
                              f"(expected '{node}: {{ros__parameters: {{name: value, ...}}}}')")
        if not isinstance(body["ros__parameters"] or {}, dict):
            raise ConfigError(f"{path}: {node}: ros__parameters must map names to values")
        extra = set(body) - {"ros__parameters"}
        if extra:
            raise ConfigError(f"{path}: section '{node}': unexpected key(s) {sorted(extra)} beside ros__parameters")
        values = dict(body["ros__parameters"] or {})
        if node in WILDCARDS:
            common.update(values)
        else:
            out[str(node).lstrip("/")] = values
    return common, out


def write_params(params: dict[str, dict[str, Any]], path: str | os.PathLike) -> None:
    """Write params in the ROS 2 params-file form."""
    doc = {node: {"ros__parameters": dict(values)} for node, values in params.items()}
    with open(path, "w") as f:
        yaml.safe_dump(doc, f, sort_keys=False)
