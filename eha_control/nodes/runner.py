"""The process of a node (or of several on one executor): rclpy start-up, the spin, a clean stop, shut-down."""
from __future__ import annotations

import signal
import sys
import time
from collections.abc import Callable
from typing import Any, cast

import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from eha_control.nodes.executor import SERVICE_PERIOD_S, SPIN_POLL_S, make_executor, poll_loop
from eha_control.nodes.logs import warm_up_logging
from eha_control.nodes.member import ChainMember
from eha_control.nodes.qos import use_fastdds_profiles
from eha_control.nodes.ready import pass_start_gate
from eha_control.nodes.scheduling import process_settings

EXECUTOR_SHUTDOWN_S = 1.0  # wait at most this long for the executor to stop at exit [s]
EXIT_ACK_TIMEOUT_S = 3.0  # after on_shutdown: wait at most this long for readers to acknowledge every sample [s]


class StopFlag:
    """Set by SIGINT/SIGTERM; the spin loops poll it, so a stop always goes through on_shutdown()."""

    def __init__(self) -> None:
        self.signal = 0

    def __call__(self, signum: int, _frame: object) -> None:
        self.signal = signum

    def __bool__(self) -> bool:
        return self.signal != 0


def wait_all_acked(node: Node, timeout_s: float) -> list[str]:
    """Block until every reliable reader matched by the node's publishers has acknowledged every
    sample, at most `timeout_s` in all; the topics still unacknowledged.

    At exit: a sample a busy reader (the recorder) has not yet taken in is repaired by DDS only while
    its writer lives; with the 0.1 s heartbeat of config/fastdds.xml this takes ~0.1 s."""
    end = time.monotonic() + timeout_s
    pending = []
    for pub in node.publishers:
        left = max(0.0, end - time.monotonic())
        if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
            pending.append(pub.topic_name)
    return pending


def shut_down(nodes: list[Node], executor: Any) -> int:
    """on_shutdown of every node, wait for readers to acknowledge, stop the executor, destroy; exit code."""
    code = 0
    for node in nodes:
        try:
            cast(ChainMember, node).on_shutdown()  # every node of this package has its end-of-run hook
        except Exception as exc:  # noqa: BLE001 - report, never hide a failing shutdown
            print(f"error during shutdown of {node.get_name()}: {exc}", file=sys.stderr)
            code = 1
    # Keep the DDS participant until the readers have everything: under load a recorder was
    # seconds behind and runs lost their last 0.7-1.5 s (docs/performance.md "Fast DDS profile"; measured).
    if rclpy.ok():
        for node in nodes:
            # nothing answers services any more: a node lingering here (a reader killed without
            # unmatching keeps it the whole timeout) must not shadow its successor's services
            for srv in list(node.services):
                node.destroy_service(srv)
        end = time.monotonic() + EXIT_ACK_TIMEOUT_S
        for node in nodes:
            pending = wait_all_acked(node, max(0.0, end - time.monotonic()))
            if pending:
                print(f"warning: readers did not acknowledge every sample of {', '.join(pending)} "
                      f"within {EXIT_ACK_TIMEOUT_S:.0f} s", file=sys.stderr)
    if executor is not None:  # stop the executor before its nodes go (rclpy teardown order)
        executor.shutdown(timeout_sec=EXECUTOR_SHUTDOWN_S)
    for node in nodes:
        inputs = getattr(node, "inputs", None)
        if inputs is not None:  # polled subscriptions hold the node's handle
            inputs.destroy()
        node.destroy_node()
    return code


def ros_main(build: Callable[[list[Node]], None], body: Callable[[list[Node], Any, Callable[[], bool]], int],
             args: list[str] | None = None) -> int:
    """rclpy main of a process holding nodes on one executor: `build(nodes)` appends them as it creates them
    (one that fails half-way still shuts down those before it), then `body(nodes, executor, running)` runs
    until SIGINT/SIGTERM (or it returns its exit code), then shut_down; bad parameters are one line, exit 2."""
    stop = StopFlag()
    use_fastdds_profiles()
    rclpy.init(args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop)
    nodes: list[Node] = []
    executor = None
    code = 0

    def running() -> bool:
        return not stop and rclpy.ok() and not any(getattr(n, "done", False) for n in nodes)

    try:
        build(nodes)
        executor = make_executor()
        for node in nodes:
            executor.add_node(node)
        code = body(nodes, executor, running)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, ParameterException) as exc:  # bad parameters: say why and fail
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    except Exception:  # a signal during start-up invalidates the context: that is a stop, not an error
        if rclpy.ok() and not stop:
            raise
    finally:
        closed = shut_down(nodes, executor)
        code = code or closed
        if rclpy.ok():
            rclpy.shutdown()
    return code


def run(node_factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """rclpy main of one node: build it, spin until SIGINT/SIGTERM or node.done, drain, then shut down cleanly.

    The node may define `loop` (a DeadlineLoop that then owns the thread and serves callbacks
    between its steps), `poll()` (a node with polled inputs: waits for and takes them, at most
    SERVICE_PERIOD_S at a time; the executor then serves timers and parameter services),
    `serve_inputs(timeout) -> bool` (between a loop's steps: waits for and takes polled inputs, True
    if it took one; the executor serves timers and services every SERVICE_PERIOD_S), `inputs` (its
    PolledInputs, destroyed with it), `drain(serve)` (called after a stop, before on_shutdown: e.g. the
    recorder takes in what is still queued) and `on_shutdown()`.
    """

    def build(nodes: list[Node]) -> None:
        nodes.append(node_factory())
        process_settings(nodes[0])

    def body(nodes: list[Node], executor: Any, running: Callable[[], bool]) -> int:
        node = nodes[0]
        pass_start_gate(node, running)
        serve_inputs = getattr(node, "serve_inputs", None)
        served = time.monotonic()

        def serve(timeout: float) -> None:
            nonlocal served
            if serve_inputs is None:
                executor.spin_once(timeout_sec=timeout)
                return
            # the node waits on its polled inputs; timers and services every SERVICE_PERIOD_S, right after
            # an input was handled (furthest from the next deadline), or later if none comes
            took = serve_inputs(timeout)
            now = time.monotonic()
            if now - served >= (SERVICE_PERIOD_S if took else 2.0 * SERVICE_PERIOD_S):
                served = now
                executor.spin_once(timeout_sec=0.0)

        loop = getattr(node, "loop", None)
        poll = getattr(node, "poll", None)
        if loop is not None:  # realtime: the deadline loop owns this thread and serves callbacks between steps
            warm_up_logging()
            loop.run(serve, running)
        elif poll is not None:
            poll_loop(poll, serve, running)
        while running():
            serve(SPIN_POLL_S)
        if hasattr(node, "drain") and rclpy.ok():
            node.drain(serve)
        return int(getattr(node, "exit_code", 0))

    return ros_main(build, body, args)
