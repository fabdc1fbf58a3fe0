"""MCAP bags in the rosbag2 layout: definitions, round trips (own and third-party readers), crashes.

No ROS nodes are started; conftest.py sets the loopback-only DDS environment the crash subprocess inherits.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from mcap_ros2._dynamic import generate_dynamic
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from eha_control.bag.mcap_io import (
    BagWriter,
    _interface_text,
    _msg_dependencies,
    message_class,
    message_definition,
    read_attachments,
    read_bag_info,
    read_messages,
    recover_bag,
    type_name_of,
)

REPO = Path(__file__).resolve().parents[1]
SEP = "=" * 80 + "\n"
TYPES = {
    "/eha/state": "sensor_msgs/msg/JointState",
    "/eha/reference": "trajectory_msgs/msg/JointTrajectory",
    "/eha/disturbance_estimate": "geometry_msgs/msg/WrenchStamped",
    "/eha/valve_current": "std_msgs/msg/Float64",
    "/eha/applied_current": "std_msgs/msg/Float64",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
T0 = 1_000_000_000  # log times start at 1 s (sim time)


def _stamp(t_ns: int) -> Time:
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def sample_messages(k: int) -> list[tuple[str, object]]:
    """One message per topic for step k, with values that depend on k."""
    t = T0 + k * 1_000_000
    js = JointState(name=["piston"], position=[1e-3 * k], velocity=[-2e-3 * k], effort=[10.0 * k])
    js.header.stamp = _stamp(t)
    traj = JointTrajectory(joint_names=["piston"])
    traj.header.stamp = _stamp(t)
    traj.points = [JointTrajectoryPoint(positions=[0.5 * k], velocities=[0.1], accelerations=[-0.2],
                                        time_from_start=Duration(sec=0, nanosec=1000 * k))]
    w = WrenchStamped()
    w.header.stamp = _stamp(t)
    w.header.frame_id = "piston"
    w.wrench.force.x = -3.25 * k
    diag = DiagnosticArray()
    diag.header.stamp = _stamp(t)
    diag.status = [DiagnosticStatus(level=DiagnosticStatus.WARN, name="controller", message=f"step {k}",
                                    hardware_id="eha", values=[KeyValue(key="jitter_us", value=str(k))])]
    return [
        ("/eha/state", js),
        ("/eha/reference", traj),
        ("/eha/disturbance_estimate", w),
        ("/eha/valve_current", Float64(data=0.01 * k)),
        ("/eha/applied_current", Float64(data=-0.01 * k)),
        ("/clock", Clock(clock=_stamp(t))),
        ("/diagnostics", diag),
    ]


def write_bag(path: Path, steps: int, flush_every: int = 0, **kw) -> dict[str, int]:
    with BagWriter(path, **kw) as bag:
        for topic, type_name in TYPES.items():
            bag.add_topic(topic, type_name)
        for k in range(steps):
            for topic, msg in sample_messages(k):
                bag.write(topic, msg, T0 + k * 1_000_000)
            if flush_every and (k + 1) % flush_every == 0:
                bag.flush()
        bag.add_metadata("eha_run", {"case": 4, "mode": "sim", "lockstep": True})
        bag.add_attachment("params.yaml", b"controller:\n  k1: 50.0\n", "application/yaml")
        return dict(bag.counts)


@pytest.fixture(scope="module")
def bag_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("bag") / "run.mcap"
    write_bag(path, steps=200, chunk_size=8192)
    return path


# ------------------------------------------------------------------ message definitions

def test_joint_state_definition_matches_rosbag2_layout():
    d = message_definition("sensor_msgs/msg/JointState")
    js, header, stamp = (_interface_text(t) for t in
                         ("sensor_msgs/msg/JointState", "std_msgs/Header", "builtin_interfaces/Time"))
    # What rosbag2_cpp::LocalMessageDefinitionSource::get_full_text builds for JointState.
    assert d == (js + "\n" + SEP + "MSG: std_msgs/Header\n" + header
                 + "\n" + SEP + "MSG: builtin_interfaces/Time\n" + stamp)
    assert d.splitlines()[0] == js.splitlines()[0]
    assert "std_msgs/Header header" in js and "builtin_interfaces/Time stamp" in header
    assert re.findall(r"^MSG: (.*)$", d, re.MULTILINE) == ["std_msgs/Header", "builtin_interfaces/Time"]
    assert re.findall(r"^=+$", d, re.MULTILINE) == ["=" * 80] * 2
    assert message_definition("sensor_msgs/msg/JointState") is d  # cached


@pytest.mark.parametrize("type_name, deps", [
    ("std_msgs/msg/Float64", []),
    ("rosgraph_msgs/msg/Clock", ["builtin_interfaces/Time"]),
    ("trajectory_msgs/msg/JointTrajectory", ["std_msgs/Header", "builtin_interfaces/Time",
                                             "trajectory_msgs/JointTrajectoryPoint", "builtin_interfaces/Duration"]),
    ("geometry_msgs/msg/WrenchStamped", ["geometry_msgs/Wrench", "geometry_msgs/Vector3", "std_msgs/Header",
                                         "builtin_interfaces/Time"]),
    ("diagnostic_msgs/msg/DiagnosticArray", ["diagnostic_msgs/DiagnosticStatus", "diagnostic_msgs/KeyValue",
                                             "std_msgs/Header", "builtin_interfaces/Time"]),
    # bounded strings, bounded and nested arrays
    ("shape_msgs/msg/SolidPrimitive", ["geometry_msgs/Polygon", "geometry_msgs/Point32"]),
    ("type_description_interfaces/msg/TypeDescription", [
        "type_description_interfaces/IndividualTypeDescription", "type_description_interfaces/Field",
        "type_description_interfaces/FieldType"]),
])
def test_definitions_depth_first_and_parsable_by_mcap_ros2(type_name, deps):
    d = message_definition(type_name)
    assert re.findall(r"^MSG: (.*)$", d, re.MULTILINE) == deps
    parsed = generate_dynamic(type_name, d)  # the Foxglove/mcap_ros2 parser accepts it
    assert type_name in parsed
    assert all(dep in parsed for dep in deps)


def test_dependency_parser_handles_arrays_bounds_relative_names_and_constants():
    text = textwrap.dedent("""\
        # Header header   <- a comment, not a field
        uint8 MODE_A=1
        string<=10 NAME="x"
        Header header
        float64[] a
        string[<=5] b
        string<=8[3] c
        wstring w
        Point[3] corners  # relative to the package
        geometry_msgs/Vector3[<=2] v
        builtin_interfaces/Duration d
        int32 x 5
        """)
    assert _msg_dependencies(text, "geometry_msgs") == {
        "geometry_msgs/Header", "geometry_msgs/Point", "geometry_msgs/Vector3", "builtin_interfaces/Duration"}


def test_dependency_parser_agrees_with_rosbag2_regex_on_all_installed_msgs():
    # rosbag2_cpp's MSG_FIELD_TYPE_REGEX and PRIMITIVE_TYPES (local_message_definition_source.cpp)
    rx = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
    prims = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
             "uint32", "int64", "uint64", "string"}
    share = Path(sys.prefix) / "share"
    files = sorted(share.glob("*/msg/*.msg"))
    if not files:
        pytest.skip("no ROS .msg definitions under sys.prefix/share to check against "
                    "(the ros-jazzy-* wheels install them)")
    for f in files:
        pkg, text = f.parts[-3], f.read_text(encoding="utf-8")
        ref = {m if "/" in m else f"{pkg}/{m}" for m in rx.findall(text) if m not in prims}
        assert _msg_dependencies(text, pkg) == ref, f


def test_message_class_and_type_name():
    assert message_class("sensor_msgs/msg/JointState") is JointState
    assert message_class("std_msgs/Float64") is Float64
    assert type_name_of(JointState()) == "sensor_msgs/msg/JointState"
    assert type_name_of(Clock) == "rosgraph_msgs/msg/Clock"
    with pytest.raises(ImportError):
        message_class("no_such_msgs/msg/Nope")
    with pytest.raises(FileNotFoundError):
        message_definition("std_msgs/msg/NoSuchType")


# ------------------------------------------------------------------ round trips

def _check_values(topic: str, msg, k: int) -> None:
    if topic == "/eha/state":
        assert list(msg.name) == ["piston"]
        assert list(msg.position) == [1e-3 * k] and list(msg.effort) == [10.0 * k]
        assert msg.header.stamp.sec == 1 and msg.header.stamp.nanosec == k * 1_000_000
    elif topic == "/eha/reference":
        assert msg.points[0].positions[0] == 0.5 * k and msg.points[0].time_from_start.nanosec == 1000 * k
    elif topic == "/eha/disturbance_estimate":
        assert msg.wrench.force.x == -3.25 * k and msg.header.frame_id == "piston"
    elif topic == "/eha/valve_current":
        assert msg.data == 0.01 * k
    elif topic == "/eha/applied_current":
        assert msg.data == -0.01 * k
    elif topic == "/clock":
        assert msg.clock.nanosec == k * 1_000_000
    elif topic == "/diagnostics":
        st = msg.status[0]
        assert st.message == f"step {k}" and st.values[0].key == "jitter_us" and st.values[0].value == str(k)
    else:  # pragma: no cover
        raise AssertionError(topic)


def test_own_reader_round_trip(bag_path):
    msgs = list(read_messages(bag_path))
    assert len(msgs) == 200 * len(TYPES)
    for i, (topic, type_name, log_time, msg) in enumerate(msgs):
        k = i // len(TYPES)
        assert type_name == TYPES[topic] and log_time == T0 + k * 1_000_000
        assert type(msg) is message_class(type_name)
        _check_values(topic, msg, k)
    expected = dict(sample_messages(7))
    assert msgs[7 * len(TYPES)].msg == expected["/eha/state"]  # rclpy message equality
    only = list(read_messages(bag_path, topics=["/clock"]))
    assert [m.topic for m in only] == ["/clock"] * 200
    raw = next(read_messages(bag_path, topics="/eha/valve_current", raw=True))
    assert raw.msg == serialize_message(Float64(data=0.0))


def test_info_from_summary(bag_path):
    info = read_bag_info(bag_path)
    assert info["truncated"] is False and info["profile"] == "ros2"
    assert info["message_count"] == 200 * len(TYPES)
    assert info["start_time_ns"] == T0 and info["end_time_ns"] == T0 + 199 * 1_000_000
    assert info["chunk_count"] > 5
    for topic, type_name in TYPES.items():
        entry = info["topics"][topic]
        assert entry == {"type": type_name, "count": 200, "message_encoding": "cdr", "schema_encoding": "ros2msg",
                         "metadata": {"offered_qos_profiles": ""}}
    assert info["metadata"] == {"eha_run": {"case": "4", "mode": "sim", "lockstep": "True"}}
    assert info["attachments"]["params.yaml"]["media_type"] == "application/yaml"
    assert read_attachments(bag_path) == {"params.yaml": ("application/yaml", b"controller:\n  k1: 50.0\n")}


def test_third_party_reader(bag_path):
    with open(bag_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert {s.name for s in summary.schemas.values()} == set(TYPES.values())
        assert len(summary.schemas) == 6  # the two Float64 topics share one schema, as in rosbag2
        for schema in summary.schemas.values():
            assert schema.encoding == "ros2msg"
            assert schema.data.decode() == message_definition(schema.name)
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert set(by_topic) == set(TYPES)
        for topic, ch in by_topic.items():
            assert ch.message_encoding == "cdr"
            assert summary.schemas[ch.schema_id].name == TYPES[topic]
            assert summary.statistics.channel_message_counts[ch.id] == 200
        seen: dict[str, int] = {}
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            k = seen.get(channel.topic, 0)
            seen[channel.topic] = k + 1
            assert message.log_time == T0 + k * 1_000_000 and schema.name == TYPES[channel.topic]
            _check_values(channel.topic, decoded, k)
        assert seen == dict.fromkeys(TYPES, 200)
        assert [(m.name, m.metadata) for m in reader.iter_metadata()] == [
            ("eha_run", {"case": "4", "mode": "sim", "lockstep": "True"})]
        atts = list(reader.iter_attachments())
        assert [(a.name, a.media_type, a.data) for a in atts] == [
            ("params.yaml", "application/yaml", b"controller:\n  k1: 50.0\n")]


@pytest.mark.parametrize("compression", ["none", "lz4", "zstd"])
def test_compressions_and_raw_bytes(tmp_path, compression):
    path = tmp_path / f"{compression}.mcap"
    with BagWriter(path, compression=compression) as bag:
        bag.add_topic("/eha/valve_current", "std_msgs/msg/Float64")
        for k in range(50):
            bag.write("/eha/valve_current", serialize_message(Float64(data=k + 0.5)), T0 + k, publish_time_ns=T0)
        bag.write("/eha/state", JointState(name=["piston"]), T0 + 50)  # auto-registers
        assert bag.counts == {"/eha/valve_current": 50, "/eha/state": 1}
    assert [m.msg.data for m in read_messages(path, topics=["/eha/valve_current"])] == [k + 0.5 for k in range(50)]
    info = read_bag_info(path)
    assert info["topics"]["/eha/state"]["type"] == "sensor_msgs/msg/JointState"
    with open(path, "rb") as f:
        msgs = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    assert len(msgs) == 51 and msgs[0].message.publish_time == T0


def test_writer_errors(tmp_path):
    with pytest.raises(ValueError):
        BagWriter(tmp_path / "x.mcap", compression="bz2")
    bag = BagWriter(tmp_path / "e.mcap")
    bag.add_topic("/eha/valve_current", "std_msgs/msg/Float64")
    with pytest.raises(TypeError):
        bag.write("/eha/valve_current", JointState(), T0)
    with pytest.raises(KeyError):
        bag.write("/unregistered", b"\x00\x01\x00\x00", T0)
    with pytest.raises(ValueError):
        bag.add_topic("/eha/valve_current", "sensor_msgs/msg/JointState")
    bag.close()
    bag.close()  # idempotent
    with pytest.raises(ValueError):
        bag.write("/eha/valve_current", Float64(), T0)
    assert read_bag_info(tmp_path / "e.mcap")["truncated"] is False


def test_context_manager_closes_on_exception(tmp_path):
    path = tmp_path / "exc.mcap"
    with pytest.raises(RuntimeError), BagWriter(path) as bag:
        bag.write("/clock", Clock(clock=_stamp(T0)), T0)
        raise RuntimeError("node crashed")
    info = read_bag_info(path)
    assert info["truncated"] is False and info["topics"]["/clock"]["count"] == 1


# ------------------------------------------------------------------ crashes and truncation

def _prefix_ok(msgs, full) -> None:
    assert [tuple(m) for m in msgs] == [tuple(m) for m in full[: len(msgs)]]


def test_cut_file_reads_up_to_last_complete_chunk(bag_path, tmp_path):
    data = bag_path.read_bytes()
    full = list(read_messages(bag_path))
    cut = tmp_path / "cut.mcap"
    counts = []
    for frac in (0.0, 0.001, 0.05, 0.3, 0.6, 0.9, 0.97, 0.999):
        cut.write_bytes(data[: int(len(data) * frac)])
        msgs = list(read_messages(cut))  # must not raise
        _prefix_ok(msgs, full)
        info = read_bag_info(cut)
        assert info["truncated"] is True
        assert info["message_count"] == len(msgs)
        counts.append(len(msgs))
    assert counts == sorted(counts) and counts[0] == 0
    # at 60 %: exactly the messages of the chunks that lie wholly before the cut
    cut_at = int(len(data) * 0.6)
    cut.write_bytes(data[:cut_at])
    with open(bag_path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
        complete = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= cut_at]
        expected = 0
        for c in complete:
            f.seek(c.chunk_start_offset + 9)  # skip opcode and record length
            expected += sum(isinstance(r, Message) for r in breakup_chunk(Chunk.read(ReadDataStream(f))))
    assert 0 < len(complete) < len(chunks)
    info = read_bag_info(cut)
    n = info["message_count"]
    assert n == expected and 0 < n < len(full)
    assert info["end_time_ns"] == complete[-1].message_end_time
    assert sum(t["count"] for t in info["topics"].values()) == n
    assert info["profile"] == "ros2" and info["error"]
    # a cut inside the summary section loses nothing
    cut.write_bytes(data[:-20])
    assert len(list(read_messages(cut))) == len(full)
    assert read_bag_info(cut)["truncated"] is True


def test_not_an_mcap_file(tmp_path):
    p = tmp_path / "junk.mcap"
    p.write_bytes(b"hello world, not a bag")
    with pytest.raises(ValueError):
        list(read_messages(p))


CRASH = """
import os, sys
from eha_control.bag.mcap_io import BagWriter
from std_msgs.msg import Float64
bag = BagWriter(sys.argv[1], chunk_size=1 << 20)
bag.add_metadata("eha_run", {"case": "2"})
for k in range(300):
    bag.write("/eha/valve_current", Float64(data=float(k)), 1000 + k)
    if k == 249:
        bag.flush()
os._exit(0)  # as if SIGKILLed: no close(), no summary, no footer; 50 messages unflushed
"""


def test_killed_writer_leaves_readable_bag(tmp_path):
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    subprocess.run([sys.executable, "-c", CRASH, str(path)], check=True, env=env, timeout=120)
    info = read_bag_info(path)
    assert info["truncated"] is True
    assert info["topics"]["/eha/valve_current"]["count"] == 250
    assert info["start_time_ns"] == 1000 and info["end_time_ns"] == 1249
    assert info["metadata"] == {"eha_run": {"case": "2"}}
    assert [m.msg.data for m in read_messages(path)] == [float(k) for k in range(250)]
    # recovery produces a complete, indexed bag for ros2 bag play / Foxglove
    fixed = tmp_path / "fixed.mcap"
    assert recover_bag(path, fixed) == {"/eha/valve_current": 250}
    info2 = read_bag_info(fixed)
    assert info2["truncated"] is False and info2["metadata"] == info["metadata"]
    with open(fixed, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_summary().statistics.message_count == 250
        schema = next(iter(reader.get_summary().schemas.values()))
        assert schema.name == "std_msgs/msg/Float64" and schema.encoding == "ros2msg"
        assert [d.decoded_message.data for d in reader.iter_decoded_messages()][-1] == 249.0


SIGKILLED = """
import sys, time
from eha_control.bag.mcap_io import BagWriter
from rosgraph_msgs.msg import Clock
from builtin_interfaces.msg import Time
bag = BagWriter(sys.argv[1])
for k in range(150):
    bag.write("/clock", Clock(clock=Time(sec=k)), k * 1_000_000_000)
    if k == 99:
        bag.flush()
        print("flushed", flush=True)
time.sleep(60)
"""


def test_sigkilled_writer_keeps_flushed_chunks(tmp_path):
    path = tmp_path / "sigkill.mcap"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-c", SIGKILLED, str(path)], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "flushed"
    finally:
        proc.kill()  # SIGKILL
        proc.wait(timeout=30)
    info = read_bag_info(path)
    assert info["truncated"] is True and info["topics"]["/clock"]["count"] == 100
    assert [m.msg.clock.sec for m in read_messages(path)] == list(range(100))
