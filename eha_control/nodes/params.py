"""Node parameters: declared with descriptors (defaults from config/eha.yaml), checked on every live change."""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node

from eha_control.config import load_params
from eha_control.param_specs import EXTRA_DEFAULTS, check_value

START_ONLY = ("nice", "rt_priority", "cpu_dma_latency")  # scheduling: applied once, when the node starts


def declare_params(node: Node, specs: dict[str, tuple], node_name: str) -> dict[str, Any]:
    """Declare every spec'd parameter (default from config/eha.yaml) with its descriptor; return values."""
    defaults = {**EXTRA_DEFAULTS, **load_params().get(node_name, {})}
    out = {}
    for name, spec in specs.items():
        desc, unit, lo, hi = spec
        default = defaults[name]
        d = ParameterDescriptor(description=f"{desc} [{unit}]")
        if lo is not None and isinstance(default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi))]
        elif lo is not None and isinstance(default, int) and not isinstance(default, bool):
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        out[name] = node.declare_parameter(name, default, d).value
        reason = check_value(spec, name, out[name])
        if reason:
            raise ValueError(f"{node_name}: {reason}")
    return out


def make_param_callback(node: Node, specs: dict[str, tuple], current: dict[str, Any],
                        apply: Callable[[dict[str, Any]], str | None],
                        fixed: tuple[str, ...] = ()) -> Callable:
    """on_set_parameters callback: range/finiteness check, then `apply(new_values)`; reason on reject."""

    def cb(params: list) -> SetParametersResult:
        new = dict(current)
        for p in params:
            if (p.name in fixed or p.name in START_ONLY) and p.value != current.get(p.name):
                # (the same value passes: a dumped params file loads back)
                return SetParametersResult(successful=False, reason=f"{p.name} cannot change at run time")
            if p.name in specs:
                reason = check_value(specs[p.name], p.name, p.value)
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
            new[p.name] = p.value
        reason = apply(new)
        if reason:
            node.get_logger().warning(f"rejected parameter change: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        current.update(new)
        return SetParametersResult(successful=True)

    return cb
