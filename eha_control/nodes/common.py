"""Shared node plumbing: parameter declaration with descriptors, QoS, stamps, diagnostics, main()."""
from __future__ import annotations

import inspect
import json
import math
import os
import signal
import sys
import time
from typing import Any, Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String

from eha_control.bag import cdr
from eha_control.config import config_file, load_params
from eha_control.param_specs import EXTRA_DEFAULTS, check_value
from eha_control.rt.loop import hold_cpu_dma_latency, set_nice, set_realtime_priority, set_timer_slack

# Reliable, deep queues: at 1 kHz nothing may be dropped between nodes or into the recorder.
# VOLATILE: a restarted controller must act on fresh samples only, never on history; the
# recorder instead gates the start of a run (see recorder_node: /eha/recorder/ready).
EHA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
# Latched status topics (the recorder's ready flag): late subscribers get the last value.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
TOPIC_RECORDER_READY = "/eha/recorder/ready"
# Answering nodes announce on TOPIC_READY (std_msgs/String, latched: one sample per writer) that their
# start gate passed; the plant or bridge with `wait_for_answers` starts only once every role is there.
TOPIC_READY = "/eha/ready"
# One keyless topic, a latched sample per writer: the reader's history must hold one per writer (depth 1
# kept only the last of three that arrived together; measured)
READY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=16, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
ANSWERING_ROLES = ("dob", "controller", "reference")

EVENT_LOG_INTERVAL_S = 1.0  # fault transitions inside realtime loops: at most one log line per second [s]
EXECUTOR_SHUTDOWN_S = 1.0  # wait at most this long for the executor to stop at exit [s]
EXIT_ACK_TIMEOUT_S = 3.0  # after on_shutdown: wait at most this long for readers to acknowledge every sample [s]
FASTDDS_PROFILES_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"  # Fast DDS 2.x XML profiles (config/fastdds.xml)
SPIN_POLL_S = 0.1  # spin_once timeout of event-driven nodes; bounds the reaction to a stop signal [s]
SERVICE_PERIOD_S = 0.02  # nodes that poll their inputs serve timers and parameter services this often [s]
READER_WAIT_POLL_S = 0.01  # start: how often a node checks that its data writers have matched their readers [s]

TOPIC_STATE = "/eha/state"
TOPIC_REF = "/eha/reference"
TOPIC_DHAT = "/eha/disturbance_estimate"
TOPIC_VALVE = "/eha/valve_current"
TOPIC_APPLIED = "/eha/applied_current"


def stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def set_stamp(stamp: Any, ns: int) -> None:
    stamp.sec, stamp.nanosec = divmod(int(ns), 1_000_000_000)


def finite(*vals: float) -> bool:
    return all(math.isfinite(v) for v in vals)


def state_values(data: bytes) -> tuple[int, tuple[float, float, float] | None]:
    """(header.stamp [ns], (x1, x2, effort)) of a /eha/state JointState's CDR bytes; the values are
    None when a field is missing or non-finite (stamp -1 when the bytes are malformed)."""
    try:
        t_ns, *vals = cdr.joint_state(data)
    except cdr.CdrError:
        return -1, None
    if any(v is None for v in vals) or not finite(*vals):
        return t_ns, None
    return t_ns, (vals[0], vals[1], vals[2])


def warm_up_logging() -> None:
    """Fill the caches rclpy's logger fills on its first call, before a realtime loop starts.

    rclpy identifies each log call site with inspect.getframeinfo, whose first call maps every
    loaded module to its file: measured 18 ms of CPU inside one 1 ms step (the first EventLog line
    of a run). The log calls of the loops all come through this module (EventLog).
    """
    inspect.getframeinfo(inspect.currentframe())


def prepare_realtime(node: Node, priority: int) -> None:
    """For a node whose thread runs a realtime loop: 1 ns timer slack, SCHED_FIFO if asked (logged if refused)."""
    set_timer_slack()
    why = set_realtime_priority(priority)
    if why and why != "disabled":
        node.get_logger().warning(f"SCHED_FIFO not available ({why}); normal scheduling")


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


START_ONLY = ("nice", "rt_priority", "cpu_dma_latency")  # scheduling: applied once, when the node starts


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


def log_at(logger: Any, level: str, text: str) -> None:
    """Log `text` at `level` ("info", "warn"/"warning", "error"), each level from a call site of its own.

    rclpy keys a log call's context by its call site and raises ValueError ("Logger severity cannot be
    changed between calls") when one site logs at a second severity: `getattr(logger, level)(text)`
    killed a node at its first "resumed" line after a warning.
    """
    if level in ("warn", "warning"):
        logger.warning(text)
    elif level == "error":
        logger.error(text)
    else:
        logger.info(text)


class EventLog:
    """At most one log line per `min_interval` (rclpy logging costs ~100 us: too much inside a 1 kHz
    loop when a fault flaps); suppressed lines are counted and the count is given with the next one."""

    def __init__(self, node: Node, min_interval: float = EVENT_LOG_INTERVAL_S) -> None:
        self.logger = node.get_logger()
        self.min_interval = min_interval
        self.last = -math.inf
        self.suppressed = 0

    def __call__(self, level: str, text: str) -> None:
        now = time.monotonic()
        if now - self.last < self.min_interval:
            self.suppressed += 1
            return
        if self.suppressed:
            text += f" ({self.suppressed} similar events not logged)"
        log_at(self.logger, level, text)
        self.last, self.suppressed = now, 0


def diagnostics(node: Node, name: str, values: dict[str, Any], level: int = 0, message: str = "ok") -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.header.stamp = node.get_clock().now().to_msg()
    st = DiagnosticStatus(level=bytes([level]), name=name, message=message, hardware_id="eha")
    st.values = [KeyValue(key=k, value=f"{v:.6g}" if isinstance(v, float) else str(v)) for k, v in values.items()]
    msg.status = [st]
    return msg


def write_summary(path: str, data: dict[str, Any]) -> None:
    """The node's end-of-run JSON, with the CPU time the process used (all threads) [s]."""
    if path:
        data = {**data, "cpu_s": time.process_time(), "pid": os.getpid()}
        with open(path, "w") as f:
            json.dump(data, f, indent=1, default=float)


def make_executor():
    """rclpy's C++ EventsExecutor (far less per-callback overhead at 1 kHz); the default one otherwise."""
    try:
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    except ImportError:  # pragma: no cover - older rclpy
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor()


class StopFlag:
    """Set by SIGINT/SIGTERM; the spin loops poll it, so a stop always goes through on_shutdown()."""

    def __init__(self) -> None:
        self.signal = 0

    def __call__(self, signum: int, _frame: object) -> None:
        self.signal = signum

    def __bool__(self) -> bool:
        return self.signal != 0


def poll_loop(poll: Callable[[], None], serve: Callable[[float], None], running: Callable[[], bool]) -> None:
    """A node with polled inputs: `poll()` (waits for and takes them, at most SERVICE_PERIOD_S at a
    time) while running(), and `serve(0.0)` (timers, services) every SERVICE_PERIOD_S in between."""
    last = time.monotonic()
    while running():
        poll()
        if time.monotonic() - last >= SERVICE_PERIOD_S:
            serve(0.0)
            last = time.monotonic()


def announce_ready(node: Node) -> None:
    """Publish the node's `ready_role` (if it has one) on TOPIC_READY, latched: it answers from now on.

    The plant's gate cannot see this itself: a DOB whose d_hat writer took 2.4 s to match its readers
    (a slow spell) answered nothing meanwhile, and the realtime run commanded 0 mA for its first 2.4 s
    (RMS 1.4 mm over 2-10 s against 0.002-0.01 mm after; measured)."""
    role = getattr(node, "ready_role", "")
    if role:
        node.pub_ready = node.create_publisher(String, TOPIC_READY, READY_QOS)
        node.pub_ready.publish(String(data=role))


class ReadyRoles:
    """The roles announced on TOPIC_READY, for a start gate (subscribes on creation)."""

    def __init__(self, node: Node) -> None:
        self.roles: set[str] = set()
        node.create_subscription(String, TOPIC_READY, lambda m: self.roles.add(m.data), READY_QOS)

    def complete(self) -> bool:
        return set(ANSWERING_ROLES) <= self.roles


def wait_for_readers(node: Node, n: int, running: Callable[[], bool]) -> bool:
    """Start gate of a node that answers others' samples (DOB, controller, reference): block, serving
    nothing, until each of its /eha data writers has matched `n` readers and (n > 0) each of its /eha
    and /clock readers has matched a writer; False if stopped first.

    A VOLATILE sample written before its writer has matched a reader never reaches that reader, and
    discovery matches a writer to a reader independently of the reverse: a lockstep bag missed the
    first 41 d_hat although the recorder's reader had already seen the DOB's writer (measured). The
    readers' side likewise: a reader drops what a writer it has not matched yet sends, until a
    heartbeat repairs it (a lockstep run's reference answered the first /clock more than 0.5 s late,
    and the plant resent its first sample)."""
    pubs = [p for p in node.publishers if p.topic_name.startswith("/eha/")]
    polled = getattr(node, "inputs", None)
    readers = [(s.topic_name, s.get_publisher_count) for s in node.subscriptions]
    readers += [(s.topic, s.publisher_count) for s in (polled.subs if polled is not None else ())]
    counts = [count for topic, count in readers if n > 0 and (topic.startswith("/eha/") or topic == "/clock")]
    while running():
        if all(p.get_subscription_count() >= n for p in pubs) and all(count() >= 1 for count in counts):
            return True
        time.sleep(READER_WAIT_POLL_S)
    return False


def use_fastdds_profiles() -> None:
    """Load config/fastdds.xml (reliable writers: heartbeat and NACK suppression 0.1 s) unless the
    user set their own file; before rclpy.init, which creates the DDS participant."""
    if FASTDDS_PROFILES_ENV not in os.environ:
        try:
            os.environ[FASTDDS_PROFILES_ENV] = str(config_file("fastdds.xml"))
        except FileNotFoundError as exc:  # an incomplete install: Fast DDS defaults, said once
            print(f"warning: {exc}; Fast DDS runs with its defaults (docs/design.md)", file=sys.stderr)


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


def process_settings(node: Node) -> None:
    """The node's `nice` and `cpu_dma_latency` for this process (each refusal logged)."""
    p = getattr(node, "p", {})
    nice = int(p.get("nice", 0))
    if nice:
        why = set_nice(nice)
        if why:
            node.get_logger().warning(f"nice {nice} not applied ({why})")
    dma = int(p.get("cpu_dma_latency", -1))
    why = hold_cpu_dma_latency(dma)
    if why:
        node.get_logger().warning(f"cpu_dma_latency {dma} us not held ({why}): idle CPUs halt, wake-ups cost more")


def pass_start_gate(node: Node, running: Callable[[], bool]) -> None:
    """wait_for_readers with the node's min_subscribers, then announce_ready (unless stopped first)."""
    if wait_for_readers(node, int(getattr(node, "p", {}).get("min_subscribers", 0)), running):
        announce_ready(node)


def shut_down(nodes: list[Node], executor: Any) -> int:
    """on_shutdown of every node, wait for readers to acknowledge, stop the executor, destroy; exit code."""
    code = 0
    for node in nodes:
        try:
            node.on_shutdown()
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
