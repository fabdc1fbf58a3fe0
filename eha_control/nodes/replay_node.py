"""replay_node: publish a bag's topics with their recorded timing (scaled by `rate`), like `ros2 bag play --clock`.

Messages go out as the recorded CDR bytes (``Publisher.publish`` takes ``bytes`` in rclpy 7), at
wall time start + (log time - first log time) / rate. With ``publish_clock`` it publishes /clock
from the log times (at most every ``clock_period`` of bag time, and always before the message that
advances it), so nodes with ``use_sim_time`` follow the bag; the bag's own /clock is then not replayed.
A truncated bag is played up to its last complete chunk. The node exits when the bag is done.
"""
from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock

from eha_control.bag.mcap_io import message_class, read_bag_info, read_messages
from eha_control.nodes.diagnostics import write_summary
from eha_control.nodes.qos import EHA_QOS
from eha_control.nodes.runner import run
from eha_control.stamps import set_stamp

# Parameter defaults (the node has no section in config/eha.yaml: it plays whatever bag it is given).
DEFAULTS = {
    "bag": ("", "bag to play (MCAP, eha_control contract)"),
    "rate": (1.0, "playback speed factor (2.0 = twice as fast)"),
    "publish_clock": (True, "publish /clock from the log times (the recorded /clock is then skipped)"),
    "clock_period": (0.001, "least bag time between two /clock messages [s]"),
    "topics": ("", "comma-separated topics to play ('' = all)"),
    "start_delay": (0.5, "wait this long after start-up, for discovery [s]"),
    "wait_for_subscribers": (0, "before starting, wait until every publisher has this many subscribers"),
    "wait_timeout": (10.0, "give up waiting for subscribers after this long [s]"),
    "summary_path": ("", "write a JSON summary here at exit ('' = none)"),
}
OTHER_QOS = QoSProfile(depth=100)  # /diagnostics and anything outside /eha, as the recorder subscribes
POLL_S = 0.05  # longest single sleep, so a shutdown request is seen promptly [s]
JOIN_S = 2.0  # wait this long for the playback thread at shutdown [s]


class ReplayNode(Node):
    def __init__(self) -> None:
        super().__init__("replay_node")
        # dynamic typing: `-p rate:=2` (an integer) is as good as `-p rate:=2.0`
        self.p = {name: self.declare_parameter(name, default, ParameterDescriptor(
            description=desc, dynamic_typing=True)).value for name, (default, desc) in DEFAULTS.items()}
        if not self.p["bag"]:
            raise ValueError("replay_node needs -p bag:=FILE.mcap")
        if not float(self.p["rate"]) > 0.0:
            raise ValueError(f"rate must be > 0, got {self.p['rate']}")
        try:
            info = read_bag_info(self.p["bag"])
        except OSError as exc:  # run() reports ValueError as a clear error without a traceback
            raise ValueError(f"cannot read bag: {exc}") from exc
        wanted = {t.strip() for t in str(self.p["topics"]).split(",") if t.strip()}
        self.clock = bool(self.p["publish_clock"])
        self.pubs = {}
        for topic, entry in info["topics"].items():
            if (wanted and topic not in wanted) or (self.clock and topic == "/clock"):
                continue
            try:
                cls = message_class(entry["type"])
            except ImportError as exc:
                self.get_logger().warning(f"not replaying {topic}: {exc}")
                continue
            qos = EHA_QOS if topic.startswith("/eha") or topic == "/clock" else OTHER_QOS
            self.pubs[topic] = self.create_publisher(cls, topic, qos)
        self.pub_clock = self.create_publisher(Clock, "/clock", EHA_QOS) if self.clock else None
        if info["truncated"]:
            self.get_logger().warning(f"{self.p['bag']} is truncated: playing up to its last complete chunk")
        self.counts: dict[str, int] = {t: 0 for t in self.pubs}
        self.clock_count = 0
        self.bag_span_s = 0.0
        self.wall_s = float("nan")
        self.done = False
        self.exit_code = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._play, name="replay", daemon=True)
        self._thread.start()

    def _sleep_until(self, deadline: float) -> bool:
        """Sleep until the monotonic `deadline`; False if asked to stop."""
        while not self._stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0.0:
                return True
            time.sleep(min(left, POLL_S))
        return False

    def _wait_for_subscribers(self) -> None:
        need = int(self.p["wait_for_subscribers"])
        pubs = list(self.pubs.values()) + ([self.pub_clock] if self.pub_clock else [])
        if need <= 0 or not pubs:
            return
        end = time.monotonic() + float(self.p["wait_timeout"])
        while not self._stop.is_set() and time.monotonic() < end:
            if all(p.get_subscription_count() >= need for p in pubs):
                return
            time.sleep(POLL_S)
        self.get_logger().warning(f"not every publisher has {need} subscribers; playing anyway")

    def _play(self) -> None:
        try:
            self._wait_for_subscribers()
            if not self._sleep_until(time.monotonic() + float(self.p["start_delay"])):
                return
            rate = float(self.p["rate"])
            clock_ns = round(float(self.p["clock_period"]) * 1e9)
            first: int | None = None
            last_clock = -1
            msg = Clock()
            start = time.monotonic()
            for topic, _type, log_ns, data in read_messages(self.p["bag"], topics=list(self.pubs), raw=True):
                if first is None:
                    first = log_ns
                if not self._sleep_until(start + (log_ns - first) * 1e-9 / rate):
                    return
                if self.pub_clock is not None and (last_clock < 0 or log_ns - last_clock >= clock_ns):
                    set_stamp(msg.clock, log_ns)
                    self.pub_clock.publish(msg)
                    self.clock_count += 1
                    last_clock = log_ns
                self.pubs[topic].publish(bytes(data))
                self.counts[topic] += 1
                self.bag_span_s = (log_ns - first) * 1e-9
            self.wall_s = time.monotonic() - start
            self.get_logger().info(f"replayed {sum(self.counts.values())} messages, {self.bag_span_s:.3f} s of bag "
                                   f"in {self.wall_s:.3f} s at rate {rate:g}")
        except Exception as exc:  # noqa: BLE001 - a failed playback ends the node with an error, not a hang
            self.get_logger().error(f"playback failed: {type(exc).__name__}: {exc}")
            self.exit_code = 1
        finally:
            self.done = True

    def on_shutdown(self) -> None:
        self._stop.set()
        self._thread.join(timeout=JOIN_S)
        published = dict(self.counts)
        if self.pub_clock is not None:
            published["/clock"] = self.clock_count
        write_summary(self.p["summary_path"], {"node": "replay_node", "bag": self.p["bag"], "rate": self.p["rate"],
                                               "published": published, "bag_span_s": self.bag_span_s,
                                               "wall_s": self.wall_s})


def play_cli(args: argparse.Namespace) -> int:
    """./eha.sh replay BAG [--rate X] ...: this node in-process, with the options as ROS parameters."""
    if args.params or args.record:
        print("eha.sh replay: --params and --record belong to --rerun", file=sys.stderr)
        return 2
    if not Path(args.bag).is_file():
        print(f"eha.sh replay: no such bag: {args.bag}", file=sys.stderr)
        return 2
    ros = ["replay_node", "--ros-args", "-p", f"bag:={args.bag}", "-p", f"rate:={float(args.rate)!r}",
           "-p", f"publish_clock:={'false' if args.no_clock else 'true'}",
           "-p", f"start_delay:={float(args.start_delay)!r}",
           "-p", f"wait_for_subscribers:={int(args.wait_for_subscribers)}"]
    if args.topics:
        ros += ["-p", f"topics:={args.topics}"]
    code = run(ReplayNode, ros)
    return code


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run(ReplayNode, args))


if __name__ == "__main__":
    main()
