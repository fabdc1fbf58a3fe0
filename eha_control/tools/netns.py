"""CAN graphs on python-can's udp_multicast inside a private network namespace (root only), and the
killed-chain trial that `./eha.sh bench` times and the tests check.

udp_multicast may not leave loopback (DESIGN.md): the namespace has only `lo`, up, with 224.0.0.0/4
routed to it. `watch_valve` records every VALVE_CMD frame on the bus with the monotonic time it was
received (a process of its own inside the namespace; Linux's monotonic clock is the same everywhere).
"""
from __future__ import annotations

import contextlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

KILL_AFTER_S = 1.0  # a trial's chain runs this long after its first state before the SIGKILL [s]
WATCH_S = 60.0  # the valve watcher's lifetime at most [s]
START_GUARD_S = 120.0  # a trial's graph start: a hang guard, not a timing bound [s]
HOLD_S = 0.3  # the driver is watched this long after the kill and after the run's end, whichever is later [s]
STARTED = "graph ready: publishing /eha/state"  # can_bridge_node's info line at its start gate
STATUS = "status"  # the watcher's tag of a DRIVER_STATUS row


def unavailable() -> str | None:
    """Why no namespace can be made here (None when one can)."""
    if os.geteuid() != 0:
        return "needs root to create a private network namespace (udp_multicast must not leave loopback)"
    if shutil.which("ip") is None:
        return "needs iproute2's 'ip' to create a network namespace (not on PATH)"
    try:
        import msgpack  # noqa: F401  (python-can's udp_multicast needs it)
    except ImportError:
        return "msgpack not installed (python-can udp_multicast needs it)"
    return None


@contextlib.contextmanager
def namespace(name: str) -> Iterator[str]:
    """A namespace `name` with loopback up and multicast routed to it, deleted at the end; RuntimeError
    with the failing command if it cannot be made."""
    cmds = [["ip", "netns", "add", name], ["ip", "netns", "exec", name, "ip", "link", "set", "lo", "up"],
            ["ip", "netns", "exec", name, "ip", "route", "add", "224.0.0.0/4", "dev", "lo"]]
    try:
        for c in cmds:
            r = subprocess.run(c, capture_output=True, text=True)
            if r.returncode != 0:
                raise RuntimeError(f"'{' '.join(c)}' failed: {r.stderr.strip()}")
        yield name
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)


def group() -> str:
    """A random multicast group: runs one after another do not hear each other's late frames."""
    return f"239.74.{random.randint(0, 255)}.{random.randint(1, 254)}"


def env() -> dict[str, str]:
    bin_dir = str(Path(sys.executable).parent)
    return {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "PATH": f"{bin_dir}:{os.environ['PATH']}"}


def watch_valve(ns: str, grp: str, out: Path, seconds: float = WATCH_S) -> subprocess.Popen:
    """Start the VALVE_CMD watcher in `ns` (JSON lines [monotonic s, current mA, enable] to `out`); returns
    once it listens."""
    proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "eha_control.tools.netns", "watch",
                             grp, str(out), str(seconds)], env=env(), stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline().strip() if proc.stdout is not None else ""
    if line != "listening":
        proc.kill()
        raise RuntimeError(f"the valve watcher did not start ({line!r})")
    return proc


def _watch(grp: str, out: str, seconds: float) -> None:
    import can

    from eha_control.canbus.codec import RigCodec

    codec, t_end = RigCodec(), time.monotonic() + seconds
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # flushes `out` on the way
    with open(out, "w", buffering=1) as f, can.Bus(interface="udp_multicast", channel=grp,
                                                   receive_own_messages=False) as bus:
        offset = time.time() - time.monotonic()  # system clock - monotonic [s]
        print("listening", flush=True)
        while time.monotonic() < t_end:
            msg = bus.recv(0.05)
            d = codec.decode(msg) if msg is not None else None
            if msg is None or d is None:
                continue
            # the kernel's receive time (udp_multicast's SO_TIMESTAMPNS, system clock) on the monotonic clock: a
            # watcher that falls behind still stamps each frame when it reached the host
            t = msg.timestamp - offset
            if d[0] == "valve":
                f.write(json.dumps([t, d[1]["current_mA"], bool(d[1].get("enable", True))]) + "\n")
            elif d[0] == "status":  # what the driver applies (its own watchdog included)
                f.write(json.dumps([t, STATUS, d[1]["applied_mA"], int(d[1]["status_bits"])]) + "\n")


@dataclass
class KillTrial:
    """A composed CAN graph whose chain process was SIGKILLed: what the bus carried before and after.

    Two outcomes are safe. With the CAN I/O child (`chain_io` false) the child keeps sending VALVE_CMD and
    settles the bus at 0 mA, then disables the driver. With `chain_io` the VALVE_CMD frames end with the
    chain, and the driver's own watchdog takes the valve to 0 mA: its DRIVER_STATUS frames (every 10 ms)
    report 0 mA applied with the WATCHDOG bit from then on."""

    t_kill: float  # monotonic time of the SIGKILL [s]
    before: list[list]  # VALVE_CMD frames [t, mA, enable] that reached the host before it (kernel receive time)
    after: list[list]  # ... and after it
    returncode: int  # of `./eha.sh run`
    stderr: str
    status_after: list[list] = field(default_factory=list)  # DRIVER_STATUS after it: [t, STATUS, mA, bits]

    def child_settled(self) -> bool:
        """Whether the bus after the kill ended with disabled-driver frames: the I/O child's neutral frames,
        which a chain that sends VALVE_CMD itself (`chain_io`) never leaves behind when it dies."""
        return bool(self.after) and not self.after[-1][2]

    def driver_settled_index(self) -> int | None:
        """Index in `status_after` of the first DRIVER_STATUS from which the driver applied only 0 mA with its
        watchdog bit set (None if the last one did not)."""
        from eha_control.canbus.codec import DriverStatus

        rows = self.status_after

        def zero(r: list) -> bool:
            return r[2] == 0.0 and bool(r[3] & DriverStatus.WATCHDOG)
        if not rows or not zero(rows[-1]):
            return None
        i = len(rows)
        while i > 0 and zero(rows[i - 1]):
            i -= 1
        return i

    def settled_index(self) -> int | None:
        """Index in `after` of the first frame from which the bus carried only 0 mA (None if the last frame
        after the kill was not 0 mA). Not simply the first 0 mA frame: the chain may have commanded 0 mA
        itself just before (a stale input), and currents it sent before it died still reach the I/O child."""
        if not self.after or self.after[-1][1] != 0.0:
            return None
        i = len(self.after)
        while i > 0 and self.after[i - 1][1] == 0.0:
            i -= 1
        return i

    def safe(self) -> bool:
        """The bus settled at 0 mA and its last frames disable the driver; or the commands ended with the chain
        and the driver's watchdog holds 0 mA."""
        if self.child_settled():
            return self.settled_index() is not None
        j = self.driver_settled_index()  # ... reported after the last VALVE_CMD the bus carried
        return j is not None and (not self.after or self.status_after[j][0] > self.after[-1][0])

    def zero_ms(self) -> float:
        """The kill -> the bus settled at 0 mA, or the driver reported 0 mA (to within its status period) [ms]
        (NaN if neither)."""
        if self.child_settled():
            i = self.settled_index()
            return float("nan") if i is None else 1e3 * (self.after[i][0] - self.t_kill)
        j = self.driver_settled_index()
        return float("nan") if j is None else 1e3 * (self.status_after[j][0] - self.t_kill)


def kill_trial(ns: str, run_dir: Path, params: str | None = None) -> KillTrial:
    """`./eha.sh run --mode can --compose` in `ns` against a rig emulator of the trial's own, SIGKILL of its
    chain_node KILL_AFTER_S after the first state, the VALVE_CMD and DRIVER_STATUS frames around it.
    `run_dir` is the run's <bag>.d.

    The emulator is not the run's (`--with-emulator`): a run stops its emulator as soon as it sees the chain
    gone, which can be before the driver's watchdog has reported. This one, and the watcher, see the driver
    until HOLD_S after the kill and after the run's end."""
    from eha_control.tools.can_run import READY_LINE
    from eha_control.tools.graph import node_pid

    grp = group()
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    stem = run_dir.name.removesuffix(".d")
    frames = run_dir.parent / f"{stem}.frames.jsonl"
    bag = run_dir.parent / f"{stem}.mcap"
    emu_log = run_dir.parent / f"{stem}.rig_emulator.log"
    watcher = watch_valve(ns, grp, frames)
    with open(emu_log, "w") as log:
        emulator = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "eha_sim.rig_emulator",
                                     "--can-interface", "udp_multicast", "--can-channel", grp,
                                     *(["--params", params] if params else [])],
                                    env=env(), stdout=subprocess.DEVNULL, stderr=log)
    cmd = ["ip", "netns", "exec", ns, sys.executable, "-m", "eha_control.tools.cli", "run", "--mode", "can",
           "--compose", "--case", "4", "--duration", "30", "--can-interface", "udp_multicast",
           "--can-channel", grp, "--record", str(bag), "--log-level", "info"] + (["--params", params] if params else [])
    run: subprocess.Popen | None = None
    try:
        t_end = time.monotonic() + START_GUARD_S
        while READY_LINE not in emu_log.read_text():  # on the bus before the graph: no frame of it lost
            if emulator.poll() is not None or time.monotonic() > t_end:
                raise RuntimeError(f"the trial's rig_emulator did not start: {emu_log.read_text()[-300:]}")
            time.sleep(0.02)
        run = subprocess.Popen(cmd, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        log_path = run_dir / "chain_node.log"
        while not (log_path.exists() and STARTED in log_path.read_text()):
            if run.poll() is not None or time.monotonic() > t_end:
                err = run.stderr.read() if run.poll() and run.stderr else ""
                raise RuntimeError(f"the composed CAN graph did not start: {err}")
            time.sleep(0.05)
        time.sleep(KILL_AFTER_S)
        pid = node_pid(run_dir, "chain_node")
        if pid is None:
            raise RuntimeError(f"no chain_node process of {run_dir}")
        os.kill(pid, signal.SIGKILL)
        t_kill = time.monotonic()
        _out, err = run.communicate(timeout=60)
        time.sleep(max(0.0, t_kill + HOLD_S - time.monotonic()) + HOLD_S)  # the driver, alone on the bus
    finally:
        if run is not None and run.poll() is None:
            run.kill()
            run.wait()
        for proc in (emulator, watcher):
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    rows = [json.loads(line) for line in frames.read_text().splitlines()]
    valve = [r for r in rows if r[1] != STATUS]
    return KillTrial(t_kill, [r for r in valve if r[0] < t_kill], [r for r in valve if r[0] >= t_kill],
                     run.returncode, err, [r for r in rows if r[1] == STATUS and r[0] >= t_kill])


if __name__ == "__main__":  # the watcher: python -m eha_control.tools.netns watch GROUP OUT SECONDS
    if len(sys.argv) != 5 or sys.argv[1] != "watch":
        print("usage: python -m eha_control.tools.netns watch GROUP OUT SECONDS", file=sys.stderr)
        raise SystemExit(2)
    _watch(sys.argv[2], sys.argv[3], float(sys.argv[4]))
