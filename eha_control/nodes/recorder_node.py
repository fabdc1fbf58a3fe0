"""recorder_node: every /eha topic, /clock and /diagnostics into one MCAP bag (rosbag2 layout).

Subscriptions are raw (CDR bytes straight into the bag, no deserialization) and polled
(`nodes/polled.py`): every poll_period the recorder takes what all topics queued, merged in
publication order, instead of being woken for each of the ~4 messages per period. Chunks are
flushed at least every flush_period so a killed recorder leaves a bag readable up to its last
chunk. The run's parameters are stored as a metadata record and the params file as an attachment.

In chain_node (`members` with recorder_node, `./eha.sh run --compose`) the recorder is a node of the
chain's process: the chain's thread takes what is queued every poll_period, between two samples, and
hands it to a writer thread that writes the bag: file I/O never runs on the 1 kHz thread (a write() can
wait tens of ms for the disk). With a realtime chain the writer runs at SCHED_FIFO one below it
(`writer_realtime`, `schedule_writer`): it shares the chain's GIL, and at normal scheduling a writer
preempted while holding it stalled the chain. Its readers of the chain's
topics are then in the writers' own process: Fast DDS delivers inside publish(), where a reader in another
process costs each writer a UDP send per message (measured ~75 us of the writer's CPU per message on a
2-core VM, docs/design.md "Composed chain").
A killed chain then leaves the bag readable up to its last chunk (chunk_size, flush_period).

Log times: realtime, the system clock when DDS received the message (its reception timestamp,
not the later poll). Lockstep, simulation time taken from the data itself: a stamped message's
own stamp (header.stamp, /clock), an unstamped one (the currents) the newest stamp before it in
publication order, so the recorder needs no /clock subscription of its own.
"""
from __future__ import annotations

import os
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import QoSProfile
from std_msgs.msg import Bool

from eha_control.bag import cdr
from eha_control.bag.mcap_io import BagWriter, message_class
from eha_control.config import load_params
from eha_control.nodes.diagnostics import write_summary
from eha_control.nodes.params import declare_params
from eha_control.nodes.polled import PolledInputs, topic_handler
from eha_control.nodes.qos import EHA_QOS, LATCHED_QOS
from eha_control.nodes.runner import run
from eha_control.param_specs import RECORDER
from eha_control.rt.loop import background_process, set_thread_realtime
from eha_control.topics import RECORDED_TOPICS, TOPIC_DHAT, TOPIC_RECORDER_READY, TOPIC_REF, TOPIC_STATE

READY_POLL_S = 0.05  # matched-publisher check period until ready [s]
_FLUSH, _STOP = object(), object()  # the composed writer thread's markers
# sample-stamped topics (their CDR starts with the sample's Time); diagnostics carry their own clocks
STAMPED = {TOPIC_STATE, TOPIC_REF, TOPIC_DHAT, "/clock"}


def params_metadata(params_file: str) -> dict[str, str]:
    """Flattened `node.param -> value` strings of the run's effective parameters."""
    params = load_params(params_file or None)
    return {f"{node}.{k}": repr(v) for node, vals in params.items() for k, v in vals.items()}


# EHA_QOS with a deeper reader queue: 10 s at 1 kHz instead of 2 s (about 1 MB per topic when full),
# so a recorder starved by a loaded machine falls behind instead of losing acknowledged samples.
RECORD_QOS = QoSProfile(history=EHA_QOS.history, depth=10_000, reliability=EHA_QOS.reliability,
                        durability=EHA_QOS.durability)


class RecorderNode(Node):
    def __init__(self, composed: bool = False) -> None:
        """`composed`: held by chain_node, whose thread calls `take()` every poll_period (`take_due`)."""
        super().__init__("recorder_node")
        self.p = declare_params(self, RECORDER, "recorder_node")
        out = self.p["output"] or os.path.join("runs", time.strftime("%Y%m%d-%H%M%S") + ".mcap")
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        self.path = out
        self.bag = BagWriter(out, chunk_size=int(self.p["chunk_size"]))
        self.bag.add_metadata("eha_params", params_metadata(self.p["params_file"]))
        if self.p["params_file"]:
            self.bag.add_attachment("params.yaml", Path(self.p["params_file"]).read_bytes(), "application/yaml")
        self.received = {t: 0 for t in RECORDED_TOPICS}
        self.lockstep = bool(self.p["lockstep"])
        self.sim_ns = 0  # newest simulation time seen in the data (lockstep) [ns]
        self.poll_period = float(self.p["poll_period"])
        self.t_take = time.monotonic()
        self.inputs = PolledInputs(self)  # runner.run destroys them with the node
        self.subs = {}
        for topic, type_name in RECORDED_TOPICS.items():
            self.bag.add_topic(topic, type_name)
            qos = RECORD_QOS if topic.startswith("/eha") or topic == "/clock" else QoSProfile(depth=100)
            self.subs[topic] = self.inputs.add(message_class(type_name), topic, qos, topic_handler(self.write, topic),
                                               raw=True)
        self._queue: queue.SimpleQueue | None = None  # composed: (topic, data, t, sent) for the writer thread
        self._writer: threading.Thread | None = None
        if composed:
            self._queue = queue.SimpleQueue()
            self._writer = threading.Thread(target=self._write_loop, name="bag_writer", daemon=True)
            self._writer.start()
        self.create_timer(float(self.p["flush_period"]), self.flush)
        # Ready (latched) once every data topic has a matched publisher: the plant waits for it, so
        # no sample of the run is published before the recorder can receive it.
        self.expected = [t for t in RECORDED_TOPICS if t != "/diagnostics" and (t != "/clock" or self.lockstep)]
        self.pub_ready = self.create_publisher(Bool, TOPIC_RECORDER_READY, LATCHED_QOS)
        self.ready_timer = self.create_timer(READY_POLL_S, self.check_ready)
        self.get_logger().info(f"recording to {out}")

    def check_ready(self) -> None:
        if all(self.subs[t].publisher_count() > 0 for t in self.expected):
            self.pub_ready.publish(Bool(data=True))
            self.ready_timer.cancel()
            self.get_logger().info("all topics matched: ready")

    def poll(self) -> None:
        """Sleep poll_period, then write everything queued, in publication order."""
        time.sleep(self.poll_period)
        self.take()

    def take_due(self, now: float) -> int:
        """Composed: `take()` once poll_period has passed since the last one; the number written."""
        if now - self.t_take < self.poll_period:
            return 0
        self.t_take = now
        return self.take()

    def take(self) -> int:
        batch = self.inputs.take_batch()
        for sub, data, info in batch:
            self.write(sub.topic, data, info)
        return len(batch)

    def write(self, topic: str, data: bytes, info: dict) -> None:
        if self.lockstep:
            t = self.sim_ns
            if topic in STAMPED:
                try:
                    t = cdr.stamp_ns(data)
                except cdr.CdrError:
                    pass  # logged at the newest sample time; the bag keeps the bytes as received
                self.sim_ns = max(self.sim_ns, t)
            sent = t  # publish time on the same (simulation) clock
        else:
            t, sent = info["received_timestamp"], info["source_timestamp"]
        if self._queue is not None:
            self._queue.put((topic, data, t, sent))
        else:
            self.bag.write(topic, data, t, sent)
        self.received[topic] += 1

    def flush(self) -> None:
        """Write the current chunk out (on the writer thread when composed)."""
        if self._queue is not None:
            self._queue.put(_FLUSH)
        else:
            self.bag.flush()

    def schedule_writer(self, chain_priority: int) -> str:
        """Composed: the bag writer thread's scheduling, set by the chain once its own is (chain_priority: the
        chain's SCHED_FIFO priority, 0 = normal scheduling). With `writer_realtime` and a realtime chain, SCHED_FIFO
        one below the chain: a thread at normal scheduling that is preempted while it holds the GIL stalls the
        1 kHz thread until it gets a CPU again (a priority inversion: 30 ms chain stalls over CAN with normal-
        priority load beside, the machine's FIFO probe undisturbed). Else normal scheduling at `writer_nice`.
        '' on success, else why not."""
        if self._writer is None or self._writer.native_id is None:
            return ""
        tid = self._writer.native_id
        if bool(self.p["writer_realtime"]) and chain_priority > 1:
            return set_thread_realtime(tid, chain_priority - 1)
        return background_process(int(self.p["writer_nice"]), tid)

    def _write_loop(self) -> None:
        """Composed: the bag's writes, off the chain's thread, until _STOP (its scheduling: schedule_writer)."""
        q = self._queue
        assert q is not None  # the writer thread exists only with its queue
        while True:
            item = q.get()
            if item is _STOP:
                return
            if item is _FLUSH:
                self.bag.flush()
            else:
                self.bag.write(*item)

    def drain(self, serve: Callable[[float], None]) -> None:
        """After a stop: take in what DDS still holds until drain_quiet passes with no message."""
        deadline = time.monotonic() + float(self.p["drain_timeout"])
        quiet_s = float(self.p["drain_quiet"])
        quiet_since = time.monotonic()
        while time.monotonic() < deadline and time.monotonic() - quiet_since < quiet_s:
            time.sleep(self.poll_period)
            if self.take():
                quiet_since = time.monotonic()

    def on_shutdown(self) -> None:
        self.take()  # composed: what the chain's other members published while they shut down
        if self._writer is not None and self._queue is not None:  # composed: both or neither
            self._queue.put(_STOP)
            self._writer.join()
        self.bag.close()
        write_summary(self.p["summary_path"], {"node": "recorder_node", "bag": self.path, "received": self.received})
        self.get_logger().info(f"bag closed: {self.path} ({sum(self.received.values())} messages)")


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run(RecorderNode, args))


if __name__ == "__main__":
    main()
