"""./eha.sh param: list, get, set, dump and load a running node's parameters (as `ros2 param`).

Every change goes through the node's own set_parameters service, so it is validated by the node
(ranges, whole gain sets, fixed parameters) exactly as from any ROS tool; a refused change prints
the node's reason and exits 1. `dump` writes a params file that `./eha.sh run --params` takes.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import yaml

from eha_control.tools.remote import WAIT, ToolError, call, tool_node, wait_s, where

# rcl_interfaces/msg/ParameterType
NOT_SET, BOOL, INTEGER, DOUBLE, STRING = 0, 1, 2, 3, 4
DOUBLE_ARRAY = 8


def from_value(v: Any) -> Any:
    """rcl_interfaces/ParameterValue -> Python value (None if not set)."""
    return {BOOL: lambda: v.bool_value, INTEGER: lambda: v.integer_value, DOUBLE: lambda: v.double_value,
            STRING: lambda: v.string_value, 5: lambda: list(v.byte_array_value), 6: lambda: list(v.bool_array_value),
            7: lambda: list(v.integer_array_value), DOUBLE_ARRAY: lambda: list(v.double_array_value),
            9: lambda: list(v.string_array_value)}.get(v.type, lambda: None)()


def to_value(value: Any, like: int) -> Any:
    """A Python value as a ParameterValue of the parameter's current type `like` where it converts
    without loss (20 for a double is 20.0, as in a params file); else of the value's own type (the node
    then refuses it with its reason)."""
    from rcl_interfaces.msg import ParameterValue

    if like == DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if like == DOUBLE_ARRAY and isinstance(value, list):
        value = [float(x) if isinstance(x, int) and not isinstance(x, bool) else x for x in value]
    if isinstance(value, bool):
        return ParameterValue(type=BOOL, bool_value=value)
    if isinstance(value, int):
        return ParameterValue(type=INTEGER, integer_value=value)
    if isinstance(value, float):
        return ParameterValue(type=DOUBLE, double_value=value)
    if isinstance(value, str):
        return ParameterValue(type=STRING, string_value=value)
    if isinstance(value, list) and all(isinstance(x, float) for x in value):
        return ParameterValue(type=DOUBLE_ARRAY, double_array_value=value)
    raise ToolError(f"cannot set a parameter to {value!r}")


class Remote:
    """The parameter services of one running node."""

    def __init__(self, node, name: str) -> None:
        from rcl_interfaces.srv import GetParameters, ListParameters, SetParametersAtomically

        self.node, self.name = node, name.lstrip("/")
        base = f"/{self.name}"
        self.list_cli = node.create_client(ListParameters, f"{base}/list_parameters")
        self.get_cli = node.create_client(GetParameters, f"{base}/get_parameters")
        self.set_cli = node.create_client(SetParametersAtomically, f"{base}/set_parameters_atomically")
        if not self.list_cli.wait_for_service(timeout_sec=wait_s()):
            raise ToolError(f"no node '{self.name}' answers on {where()}")

    def names(self) -> list[str]:
        from rcl_interfaces.srv import ListParameters

        return sorted(call(self.node, self.list_cli, ListParameters.Request()).result.names)

    def get(self, names: list[str]) -> dict[str, tuple[int, Any]]:
        from rcl_interfaces.srv import GetParameters

        vals = call(self.node, self.get_cli, GetParameters.Request(names=names)).values
        return {n: (v.type, from_value(v)) for n, v in zip(names, vals)}

    def set(self, values: dict[str, Any]) -> None:
        """All at once (the node validates them as one set); ToolError with the node's reason."""
        from rcl_interfaces.msg import Parameter
        from rcl_interfaces.srv import SetParametersAtomically

        current = self.get(list(values))
        unknown = [n for n, (t, _) in current.items() if t == NOT_SET]
        if unknown:
            raise ToolError(f"{self.name} has no parameter {', '.join(unknown)}")
        req = SetParametersAtomically.Request(parameters=[
            Parameter(name=n, value=to_value(v, current[n][0])) for n, v in values.items()])
        res = call(self.node, self.set_cli, req).result
        if not res.successful:
            raise ToolError(f"{self.name} refused: {res.reason or 'no reason given'}")


def parse_value(text: str) -> Any:
    """A command-line value as YAML reads it (20, 2.5e-3, true, a string)."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def run_cli(args: argparse.Namespace) -> int:
    WAIT[0] = args.wait
    try:
        with tool_node("eha_param") as node:
            remote = Remote(node, args.node)
            if args.action == "list":
                for n in remote.names():
                    print(n)
            elif args.action == "get":
                if not args.name:
                    raise ToolError("param get NODE NAME: the parameter's name is missing")
                (t, v), = remote.get([args.name]).values()
                if t == NOT_SET:
                    raise ToolError(f"{remote.name} has no parameter {args.name}")
                print(v)
            elif args.action == "set":
                if not args.name or args.value is None:
                    raise ToolError("param set NODE NAME VALUE: the name or the value is missing")
                remote.set({args.name: parse_value(args.value)})
                print(f"{remote.name}: {args.name} = {remote.get([args.name])[args.name][1]}")
            elif args.action == "dump":
                values = {n: v for n, (_, v) in remote.get(remote.names()).items()}
                text = yaml.safe_dump({remote.name: {"ros__parameters": values}}, sort_keys=True)
                if args.name:
                    Path(args.name).write_text(text)
                    print(f"{remote.name}: {len(values)} parameters written to {args.name}")
                else:
                    sys.stdout.write(text)
            else:  # load
                if not args.name:
                    raise ToolError("param load NODE FILE: the file is missing")
                values = file_values(Path(args.name), remote.name)
                now = {n: v for n, (_, v) in remote.get(list(values)).items()}
                changed = {n: v for n, v in values.items() if now.get(n) != v}
                if changed:
                    remote.set(changed)  # one change: the node validates them as a set
                print(f"{remote.name}: {len(changed)} parameters changed from {args.name}"
                      f" ({len(values) - len(changed)} already as in the file)")
    except ToolError as exc:
        print(f"eha.sh param: {exc}", file=sys.stderr)
        return 1
    return 0


def file_values(path: Path, node: str) -> dict[str, Any]:
    """The values a params file gives `node` (its `/**` section, then its own), checked like `--params`."""
    from eha_control.config import read_overlay

    common, overlay = read_overlay(path)
    values = {**common, **overlay.get(node, {})}
    if not values:
        raise ToolError(f"{path} sets nothing for {node}")
    return values
