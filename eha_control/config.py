"""Parameter files: the ROS 2 `node: ros__parameters:` YAML, read without ROS."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import yaml

NODES = ("plant_node", "dob_node", "controller_node", "reference_node", "recorder_node")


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
    common, params = _read(default_params_file())
    for name in set(NODES) | set(params):
        params[name] = {**common, **params.get(name, {})}
    if path is not None:
        overlay_params(params, path)
    return params


def overlay_params(params: dict[str, dict[str, Any]], path: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """Lay the params file `path` over `params` (in place; returned): its `/**` section over every
    section, then its node sections over that."""
    common, overlay = _read(Path(path))
    for name in set(params) | set(overlay):
        params.setdefault(name, {}).update({**common, **overlay.get(name, {})})
    return params


def _read(path: Path) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The `/**` wildcard section and the per-node sections of a params file."""
    with open(path) as f:
        raw = yaml.safe_load(f) or {}
    common: dict[str, Any] = {}
    out: dict[str, dict[str, Any]] = {}
    for node, body in raw.items():
        if not isinstance(body, dict) or "ros__parameters" not in body:
            raise ValueError(f"{path}: section '{node}' has no ros__parameters")
        values = dict(body["ros__parameters"] or {})
        if node in ("/**", "**"):
            common.update(values)
        else:
            out[node.lstrip("/")] = values
    return common, out


def write_params(params: dict[str, dict[str, Any]], path: str | os.PathLike) -> None:
    """Write params in the ROS 2 params-file form."""
    doc = {node: {"ros__parameters": dict(values)} for node, values in params.items()}
    with open(path, "w") as f:
        yaml.safe_dump(doc, f, sort_keys=False)
