"""MCAP bags in the rosbag2 layout: writer, crash-tolerant reader and recovery.

Files written here follow what ``rosbag2_storage_mcap`` (ROS 2 Jazzy) writes, so ``ros2 bag play``,
``ros2 bag info``, Foxglove and third-party MCAP readers open them:

* header profile ``ros2``;
* one schema per message type, named ``pkg/msg/Type``, encoding ``ros2msg``, whose data is the
  concatenated ``.msg`` definition produced by :func:`message_definition` (the algorithm of
  ``rosbag2_cpp::LocalMessageDefinitionSource::get_full_text``);
* one channel per topic, message encoding ``cdr``, metadata ``offered_qos_profiles`` (empty by
  default: rosbag2 then uses its default QoS on playback);
* messages as CDR bytes from ``rclpy.serialization.serialize_message`` (or raw bytes from a
  ``raw=True`` subscription), in chunks (zstd by default) with message indexes and a summary.

A process killed while recording leaves a file without summary or footer. :meth:`BagWriter.flush`
ends the current chunk, so such a file is readable up to the last flushed chunk:
:func:`read_messages` and :func:`read_bag_info` read it linearly and stop quietly at the first
incomplete record (``truncated=True``); :func:`recover_bag` rewrites it into a complete bag.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import os
import re
import struct
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from functools import cache
from pathlib import Path
from typing import IO, Any, NamedTuple, Self

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

try:
    from ament_index_python.packages import get_package_share_directory
except ImportError:  # pragma: no cover
    get_package_share_directory = None  # type: ignore[assignment]
try:  # zstandard and lz4 are dependencies of mcap; their errors mark a damaged (cut) chunk.
    from zstandard import ZstdError
except ImportError:  # pragma: no cover
    ZstdError = ValueError  # type: ignore[misc,assignment]

__all__ = [
    "BagMessage",
    "BagWriter",
    "message_class",
    "message_definition",
    "read_attachments",
    "read_bag_info",
    "read_messages",
    "recover_bag",
    "type_name_of",
]

PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
LIBRARY = f"eha_control.bag.mcap_io {LIBRARY_IDENTIFIER}"
MCAP_MAGIC = b"\x89MCAP0\r\n"
_SEPARATOR = "=" * 80 + "\n"
_PRIMITIVES = frozenset(
    {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
     "int32", "uint32", "int64", "uint64", "string", "wstring"}
)
# Errors that a cut or half-written record raises while being parsed.
_DAMAGE_ERRORS: tuple[type[BaseException], ...] = (
    McapError, struct.error, EOFError, ValueError, ZstdError, RuntimeError, MemoryError,
)
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE,
                "": CompressionType.NONE}


# --------------------------------------------------------------------------- message definitions

def _split_type_name(type_name: str) -> tuple[str, str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (pkg, interface namespace, Type)."""
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f"not a ROS interface type name: {type_name!r} (expected pkg/msg/Type)")


def _share_dir_candidates(pkg: str) -> Iterator[Path]:
    """Share directories that may hold ``pkg``: ament index first, then install-prefix guesses."""
    if get_package_share_directory is not None:
        # an unset AMENT_PREFIX_PATH (the pip-installed ROS stack) raises OSError
        with contextlib.suppress(LookupError, OSError, ValueError):
            yield Path(get_package_share_directory(pkg))
    prefixes: list[Path] = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(Path(sys.prefix))
    spec = importlib.util.find_spec(pkg) if pkg.isidentifier() else None
    if spec is not None and spec.origin:
        # <prefix>/lib/pythonX.Y/site-packages/<pkg>/__init__.py -> <prefix>
        parents = Path(spec.origin).resolve().parents
        if len(parents) > 4:
            prefixes.append(parents[4])
    for prefix in prefixes:
        yield prefix / "share" / pkg


@cache
def _interface_text(type_name: str) -> str:
    """Raw text of the ``.msg`` file for ``type_name`` (``pkg/Type`` or ``pkg/msg/Type``)."""
    pkg, ns, name = _split_type_name(type_name)
    for share in _share_dir_candidates(pkg):
        path = share / ns / f"{name}.msg"
        if path.is_file():
            return path.read_bytes().decode("utf-8")
    raise FileNotFoundError(f"no {ns}/{name}.msg found for package {pkg!r} (checked the ament index and "
                            f"{sys.prefix}/share); is the message package installed?")


def _msg_dependencies(text: str, package: str) -> set[str]:
    """Non-primitive field types of a ``.msg`` text, as rosbag2 names them.

    Package-relative types (``Header`` inside std_msgs) become ``package/Header``; qualified ones keep
    the spelling of the file (``std_msgs/Header``). Array suffixes (``[]``, ``[3]``, ``[<=5]``) and
    bounded strings (``string<=5``) are handled; constants are always primitive. Unlike rosbag2,
    ``wstring`` counts as primitive (rosbag2's list lacks it, so it would fall back to an IDL schema).
    """
    deps: set[str] = set()
    for line in text.splitlines():
        code = line.split("#", 1)[0].strip()
        if not code:
            continue
        field_type = code.split()[0]
        field_type = re.sub(r"\[[^\]]*\]$", "", field_type)  # float64[], Point[3], string[<=5]
        field_type = re.sub(r"<=\d+$", "", field_type)  # string<=10
        if field_type in _PRIMITIVES:
            continue
        deps.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return deps


@cache
def message_definition(type_name: str) -> str:
    """rosbag2-style concatenated ``ros2msg`` definition of ``type_name`` (e.g. ``sensor_msgs/msg/JointState``).

    The type's own ``.msg`` text comes first; every transitive dependency follows once, depth-first
    in sorted order, as ``"\\n" + "=" * 80 + "\\nMSG: pkg/Type\\n" + <its .msg text>``, exactly like
    ``rosbag2_cpp::LocalMessageDefinitionSource::get_full_text`` (which writes e.g.
    ``MSG: std_msgs/Header`` and ``MSG: builtin_interfaces/Time``).
    """
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"message definition of {type_name} nests too deeply")
        text = _interface_text(name)
        out = text
        for dep in sorted(_msg_dependencies(text, _split_type_name(name)[0])):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + _SEPARATOR + "MSG: " + dep + "\n" + append(dep, depth - 1)
        return out

    return append(type_name, 50)


# --------------------------------------------------------------------------- message classes

@cache
def message_class(type_name: str) -> type:
    """The rclpy message class for ``pkg/msg/Type`` (or ``pkg/Type``), imported with importlib."""
    pkg, ns, name = _split_type_name(type_name)
    try:
        return getattr(importlib.import_module(f"{pkg}.{ns}"), name)
    except (ImportError, AttributeError) as exc:
        raise ImportError(f"cannot import message class for {type_name!r}: {exc}") from exc


def type_name_of(msg_or_class: Any) -> str:
    """``pkg/msg/Type`` of an rclpy message instance or class (``sensor_msgs.msg._joint_state`` -> ...)."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    parts = cls.__module__.split(".")
    if len(parts) < 2 or not hasattr(cls, "get_fields_and_field_types"):
        raise TypeError(f"{cls!r} is not a generated ROS message class")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


def _deserialize(data: bytes, type_name: str) -> Any:
    from rclpy.serialization import deserialize_message  # rclpy only when messages are decoded

    return deserialize_message(data, message_class(type_name))


def _ns(t: Any) -> int:
    """Nanoseconds from an int or an object with ``nanoseconds`` (rclpy.time.Time)."""
    value = int(t.nanoseconds) if hasattr(t, "nanoseconds") else int(t)
    if value < 0:
        raise ValueError(f"MCAP times are unsigned nanoseconds, got {value}")
    return value


# --------------------------------------------------------------------------- writer

class BagWriter:
    """Write an MCAP bag in the rosbag2 layout (see module docstring). Thread-safe; a context manager.

    ``counts`` maps each registered topic to the number of messages written to it.
    """

    def __init__(self, path: str | os.PathLike[str], chunk_size: int = 262144, compression: str = "zstd",
                 library: str = LIBRARY) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, got {compression!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.counts: dict[str, int] = {}
        self._types: dict[str, str] = {}
        self._channel_ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self._lock = threading.Lock()
        self._closed = False
        self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        self._writer.start(profile=PROFILE, library=library)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def topics(self) -> dict[str, str]:
        """Registered topics -> type names."""
        return dict(self._types)

    def add_topic(self, topic: str, type_name: str, *, qos_profiles: str = "", definition: str | None = None) -> None:
        """Register ``topic`` with ``type_name`` (``pkg/msg/Type``); registering it again is a no-op.

        ``qos_profiles`` is stored as the channel's ``offered_qos_profiles`` (rosbag2 YAML; "" is
        accepted by every rosbag2 version). ``definition`` overrides :func:`message_definition`
        (used when copying a bag whose types are not installed here).
        """
        pkg, ns, name = _split_type_name(type_name)
        type_name = f"{pkg}/{ns}/{name}"
        with self._lock:
            self._check_open()
            if topic in self._types:
                if self._types[topic] != type_name:
                    raise ValueError(f"topic {topic} already registered as {self._types[topic]}, not {type_name}")
                return
            schema_id = self._schema_ids.get(type_name)
            if schema_id is None:
                text = definition if definition is not None else message_definition(type_name)
                schema_id = self._writer.register_schema(type_name, SCHEMA_ENCODING, text.encode("utf-8"))
                self._schema_ids[type_name] = schema_id
            self._channel_ids[topic] = self._writer.register_channel(
                topic, MESSAGE_ENCODING, schema_id, {"offered_qos_profiles": qos_profiles})
            self._types[topic] = type_name
            self.counts[topic] = 0

    def write(self, topic: str, msg: Any, log_time_ns: Any, publish_time_ns: Any = None) -> None:
        """Write ``msg`` (an rclpy message, or its CDR ``bytes``) on ``topic`` at ``log_time_ns``.

        A message object on an unregistered topic registers it with the message's type; raw bytes
        need :meth:`add_topic` first. ``publish_time_ns`` defaults to ``log_time_ns``.
        """
        if isinstance(msg, (bytes, bytearray, memoryview)):
            data = bytes(msg)
            if topic not in self._types:
                raise KeyError(f"topic {topic} is not registered; call add_topic() before writing raw bytes")
        else:
            msg_type = type_name_of(msg)
            if topic not in self._types:
                self.add_topic(topic, msg_type)
            elif self._types[topic] != msg_type:
                raise TypeError(f"topic {topic} is {self._types[topic]}, got a {msg_type} message")
            from rclpy.serialization import serialize_message  # rclpy only when a message object is written

            data = serialize_message(msg)
        log_time = _ns(log_time_ns)
        publish_time = log_time if publish_time_ns is None else _ns(publish_time_ns)
        with self._lock:
            self._check_open()
            self._writer.add_message(self._channel_ids[topic], log_time=log_time, data=data,
                                     publish_time=publish_time, sequence=self.counts[topic] & 0xFFFFFFFF)
            self.counts[topic] += 1

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        """Write a metadata record ``name`` with string keys and values (values are ``str()``-ed)."""
        with self._lock:
            self._check_open()
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def add_attachment(self, name: str, data: bytes, media_type: str = "application/octet-stream",
                       log_time_ns: int | None = None, create_time_ns: int | None = None) -> None:
        """Write an attachment (e.g. the parameter YAML); times default to the wall clock now."""
        now = time.time_ns()
        with self._lock:
            self._check_open()
            self._writer.add_attachment(
                create_time=now if create_time_ns is None else _ns(create_time_ns),
                log_time=now if log_time_ns is None else _ns(log_time_ns),
                name=name, media_type=media_type, data=bytes(data))

    def flush(self, fsync: bool = False) -> None:
        """End the current chunk and push it to the OS, so a killed process leaves it readable.

        Uses ``mcap.writer.Writer.flush()`` (public in mcap >= 1.3); with an older mcap it falls
        back to the private ``Writer._Writer__finalize_chunk()``. ``fsync`` also survives power loss.
        """
        with self._lock:
            if self._closed:
                return
            if hasattr(self._writer, "flush"):
                self._writer.flush()
            else:  # pragma: no cover - mcap < 1.3
                finalize = getattr(self._writer, "_Writer__finalize_chunk", None)
                if finalize is None:
                    raise RuntimeError("this mcap version cannot end a chunk early")
                finalize()
                self._file.flush()
            if fsync:
                os.fsync(self._file.fileno())

    def close(self) -> None:
        """Write the last chunk, the summary (schemas, channels, statistics, indexes) and the footer."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._file.close()

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"bag {self.path} is closed")


# --------------------------------------------------------------------------- reader

class BagMessage(NamedTuple):
    """One message from :func:`read_messages`."""

    topic: str
    type_name: str
    log_time_ns: int
    msg: Any


class _Scan:
    """Linear, crash-tolerant pass over an MCAP file's records (chunks are opened)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.header: Header | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.footer = False
        self.data_end = False
        self.chunk_count = 0
        self.error: str | None = None

    @property
    def truncated(self) -> bool:
        return not self.footer

    def records(self, stop_at_data_end: bool = False) -> Iterator[Any]:
        """Yield Header, Schema, Channel, Message, Metadata and Attachment records in file order."""
        with open(self.path, "rb") as f:
            magic = f.read(len(MCAP_MAGIC))
            if magic != MCAP_MAGIC[: len(magic)]:
                raise ValueError(f"{self.path} is not an MCAP file")
            f.seek(0)
            it = iter(StreamReader(f, emit_chunks=True, record_size_limit=1 << 32).records)
            while True:
                try:
                    record = next(it)
                    inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
                except StopIteration:
                    return
                except _DAMAGE_ERRORS as exc:  # a cut / half-written record: end of readable data
                    self.error = f"{type(exc).__name__}: {exc}"
                    return
                if isinstance(record, Chunk):
                    self.chunk_count += 1
                for rec in inner:
                    if isinstance(rec, Header):
                        self.header = rec
                    elif isinstance(rec, Schema):
                        self.schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        self.channels[rec.id] = rec
                    elif isinstance(rec, DataEnd):
                        self.data_end = True
                    elif isinstance(rec, Footer):
                        self.footer = True
                    yield rec
                if self.data_end and stop_at_data_end:
                    return

    def type_of(self, channel: Channel) -> str:
        schema = self.schemas.get(channel.schema_id)
        return schema.name if schema is not None else ""


def read_messages(path: str | os.PathLike[str], topics: Iterable[str] | None = None,
                  raw: bool = False) -> Iterator[BagMessage]:
    """Yield ``(topic, type_name, log_time_ns, msg)`` in file order, decoding CDR to rclpy messages.

    ``topics`` limits the output; ``raw=True`` yields the CDR bytes instead of messages. A file
    whose writer was killed is read up to its last complete chunk, without raising.
    """
    wanted = None if topics is None else set([topics] if isinstance(topics, str) else topics)
    scan = _Scan(path)
    for rec in scan.records(stop_at_data_end=True):
        if not isinstance(rec, Message):
            continue
        channel = scan.channels.get(rec.channel_id)
        if channel is None or (wanted is not None and channel.topic not in wanted):
            continue
        type_name = scan.type_of(channel)
        yield BagMessage(channel.topic, type_name, rec.log_time, rec.data if raw else _deserialize(rec.data, type_name))


def _ends_with_footer(path: Path) -> bool:
    size = path.stat().st_size
    if size < 2 * len(MCAP_MAGIC) + 29:
        return False
    with open(path, "rb") as f:
        f.seek(size - len(MCAP_MAGIC) - 29)
        tail = f.read()
    return tail[:1] == b"\x02" and tail[-len(MCAP_MAGIC):] == MCAP_MAGIC


def _info_from_summary(path: Path) -> dict[str, Any] | None:
    """Bag info from the summary section of a complete file; None if it is missing or unusable."""
    if not _ends_with_footer(path):
        return None
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return None
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except _DAMAGE_ERRORS:
        return None
    stats = summary.statistics
    topics = {}
    for cid, ch in summary.channels.items():
        schema = summary.schemas.get(ch.schema_id)
        topics[ch.topic] = _topic_entry(schema, ch, stats.channel_message_counts.get(cid, 0))
    attachments = {a.name: {"media_type": a.media_type, "size": a.data_size, "log_time_ns": a.log_time,
                            "create_time_ns": a.create_time} for a in summary.attachment_indexes}
    has = stats.message_count > 0
    return _info(path, header, truncated=False, topics=topics, count=stats.message_count,
                 start=stats.message_start_time if has else None, end=stats.message_end_time if has else None,
                 metadata=metadata, attachments=attachments, chunks=stats.chunk_count, error=None)


def _topic_entry(schema: Schema | None, ch: Channel, count: int) -> dict[str, Any]:
    return {"type": schema.name if schema else "", "count": count, "message_encoding": ch.message_encoding,
            "schema_encoding": schema.encoding if schema else "", "metadata": dict(ch.metadata)}


def _info(path: Path, header: Header | None, *, truncated: bool, topics: dict[str, Any], count: int,
          start: int | None, end: int | None, metadata: dict[str, dict[str, str]], attachments: dict[str, Any],
          chunks: int, error: str | None) -> dict[str, Any]:
    return {
        "path": str(path), "size": path.stat().st_size, "profile": header.profile if header else None,
        "library": header.library if header else None, "truncated": truncated, "error": error,
        "message_count": count, "start_time_ns": start, "end_time_ns": end,
        "duration_ns": (end - start) if start is not None and end is not None else 0,
        "chunk_count": chunks, "topics": topics, "metadata": metadata, "attachments": attachments,
    }


def read_bag_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Summary of a bag: ``topics`` {topic: {type, count, message_encoding, schema_encoding, metadata}},
    ``message_count``, ``start_time_ns``/``end_time_ns``/``duration_ns`` (log times), ``metadata``
    {name: {key: value}}, ``attachments`` {name: {media_type, size, log_time_ns, create_time_ns}},
    ``profile``, ``library``, ``chunk_count`` and ``truncated`` (no footer: the writer did not close
    it; everything up to the last complete chunk is counted, ``error`` says where reading stopped).

    A complete file is summarized from its summary section; otherwise the file is scanned.
    """
    p = Path(path)
    info = _info_from_summary(p)
    if info is not None:
        return info
    scan = _Scan(p)
    counts: dict[int, int] = {}
    start: int | None = None
    end: int | None = None
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, Any] = {}
    for rec in scan.records():
        if isinstance(rec, Message):
            counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
            start = rec.log_time if start is None else min(start, rec.log_time)
            end = rec.log_time if end is None else max(end, rec.log_time)
        elif isinstance(rec, Metadata):
            metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Attachment):
            attachments[rec.name] = {"media_type": rec.media_type, "size": len(rec.data),
                                     "log_time_ns": rec.log_time, "create_time_ns": rec.create_time}
    topics = {ch.topic: _topic_entry(scan.schemas.get(ch.schema_id), ch, counts.get(cid, 0))
              for cid, ch in scan.channels.items()}
    return _info(p, scan.header, truncated=scan.truncated, topics=topics, count=sum(counts.values()), start=start,
                 end=end, metadata=metadata, attachments=attachments, chunks=scan.chunk_count, error=scan.error)


def read_attachments(path: str | os.PathLike[str]) -> dict[str, tuple[str, bytes]]:
    """Attachments of a bag (complete or truncated): {name: (media_type, data)}."""
    return {rec.name: (rec.media_type, rec.data) for rec in _Scan(path).records() if isinstance(rec, Attachment)}


def recover_bag(src: str | os.PathLike[str], dst: str | os.PathLike[str], compression: str = "zstd") -> dict[str, int]:
    """Copy everything readable from a (possibly truncated) bag into a complete bag; return its counts.

    Schemas, QoS metadata, messages (as raw CDR), metadata records and attachments are copied, so
    ``ros2 bag play`` and indexed readers can use the result (like ``mcap recover``).
    """
    if Path(src).resolve() == Path(dst).resolve():
        raise ValueError("recover_bag needs a different destination file")
    scan = _Scan(src)
    with BagWriter(dst, compression=compression) as out:
        for rec in scan.records():
            if isinstance(rec, Message):
                ch = scan.channels.get(rec.channel_id)
                schema = scan.schemas.get(ch.schema_id) if ch is not None else None
                if ch is None or schema is None:
                    continue
                if ch.topic not in out.counts:
                    out.add_topic(ch.topic, schema.name, definition=schema.data.decode("utf-8"),
                                  qos_profiles=ch.metadata.get("offered_qos_profiles", ""))
                out.write(ch.topic, rec.data, rec.log_time, rec.publish_time)
            elif isinstance(rec, Metadata):
                out.add_metadata(rec.name, rec.metadata)
            elif isinstance(rec, Attachment):
                out.add_attachment(rec.name, rec.data, rec.media_type, rec.log_time, rec.create_time)
        return dict(out.counts)
