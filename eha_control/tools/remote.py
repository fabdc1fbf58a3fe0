"""Reaching a running graph from the shell tools (param, topic): a short-lived rclpy node on its domain."""
from __future__ import annotations

import contextlib
from collections.abc import Iterator

from eha_control.tools import registry

DEFAULT_WAIT_S = 10.0  # how long a tool waits for a node, a service or a topic, and for an answer [s]
WAIT = [DEFAULT_WAIT_S]  # this invocation's (--wait): discovery on a busy machine can take seconds
RESEND_S = 1.0  # a service request not answered this long is sent again (`call`) [s]


def wait_s() -> float:
    return WAIT[0]


class ToolError(Exception):
    """One line for the user; the tool exits 1."""


DOMAIN = [""]  # which domain the tool uses and why (for the error that finds nothing there)


def where() -> str:
    return DOMAIN[0]


@contextlib.contextmanager
def tool_node(name: str) -> Iterator:
    """An rclpy node on the running graph's domain (a tool is a process of its own), shut down on exit."""
    DOMAIN[0] = registry.use_running_graph()  # before rclpy.init: the domain is fixed then
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from eha_control.nodes.qos import use_fastdds_profiles

    use_fastdds_profiles()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(name, start_parameter_services=False)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def call(node, client, request, wait: float | None = None):
    """Call a service and wait (up to `wait`, default wait_s()) for it and its answer; ToolError if there is none.

    The request is sent again every RESEND_S until one is answered: rmw_fastrtps drops a service's response when
    the client's response reader is not matched within 100 ms of the request (ros2/rmw_fastrtps#390, #467), which
    on a busy machine happens right after a node starts; a later request is answered once discovery is done. The
    parameter services this serves (list, get, set) give the same answer to the same request."""
    import time

    import rclpy

    timeout = wait_s() if wait is None else wait
    if not client.wait_for_service(timeout_sec=timeout):
        raise ToolError(f"no service {client.srv_name} on {where()}")
    deadline = time.monotonic() + timeout
    futures = []
    try:
        while True:
            futures.append(client.call_async(request))
            rclpy.spin_until_future_complete(node, futures[-1],
                                             timeout_sec=max(0.0, min(RESEND_S, deadline - time.monotonic())))
            for fut in futures:
                if fut.done() and fut.result() is not None:
                    return fut.result()
            if time.monotonic() >= deadline:
                raise ToolError(f"{client.srv_name} did not answer in {timeout:.0f} s ({len(futures)} requests)")
    finally:
        for fut in futures:
            if not fut.done():
                client.remove_pending_request(fut)
