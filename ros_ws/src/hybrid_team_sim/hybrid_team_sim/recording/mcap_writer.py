"""MCAP writing in rosbag2's layout: profile "ros2", schemas "ros2msg", messages ROS 2 CDR.

`BagWriter` writes the files `ros2 bag play`, Foxglove and `rosbags` open directly:

* schema name `pkg/msg/Name`, encoding `ros2msg`, data = `msg_defs.schema_text(type)` (the .msg
  text, then `====...` / `MSG: pkg/Name` blocks for nested types, as rosbag2 stores it);
* channel message encoding `cdr`, channel metadata `offered_qos_profiles` (rosbag2's YAML, the
  strings form of metadata version 9 that Jazzy writes), so `ros2 bag play` re-offers e.g.
  transient-local durability for /formation/reference;
* message data = CDR little-endian with the `00 01 00 00` encapsulation header, produced by the
  transport's codec generated from the same `.msg` files (transport/cdr.py; unknown fields, wrong
  types, integers out of range and over-long bounded sequences raise `CdrEncodeError` instead of
  being coerced or cut).

Crash safety: messages go into chunks; a chunk is written to the file (unbuffered `os.write`) as
soon as it exceeds `chunk_size` bytes or its oldest message is older than `flush_interval_s`, so a
SIGKILL loses at most the chunk that was still being filled.  The summary/footer is written by
`close()`; `bag.load_run` reads files without it (`truncated=True`).

Never silently lose data: an I/O error raises `BagWriteError` (and the writer refuses further
writes); encoding errors raise before anything is added.  `close()` is idempotent.
"""
from __future__ import annotations

import numbers
import os
import threading
import time
import warnings
from collections.abc import Mapping
from pathlib import Path

from hybrid_team_control.transport import cdr, msg_defs

try:                                   # the mcap package compresses zstd chunks with `zstandard`
    import zstandard as _zstandard     # noqa: F401
    DEFAULT_COMPRESSION = "zstd"
except ImportError:                    # pragma: no cover - depends on the environment
    DEFAULT_COMPRESSION = None

CDR_LE_HEADER = b"\x00\x01\x00\x00"
SCENARIO_METADATA = "hybrid_team"      # metadata record name; key "scenario_yaml" holds the YAML
DEFAULT_CHUNK_SIZE = 256 * 1024
DEFAULT_FLUSH_INTERVAL_S = 1.0
LIBRARY = "hybrid_team_sim.recording"


class BagWriteError(OSError):
    """Writing the MCAP file failed (the file holds everything up to the last complete chunk)."""


class CdrEncodeError(ValueError):
    """A message does not fit its .msg definition."""


# ----------------------------------------------------------------------------------------------
# rosbag2 QoS metadata
# ----------------------------------------------------------------------------------------------
_INFINITE = {"sec": 9223372036, "nsec": 854775807}      # RMW_DURATION_INFINITE as rosbag2 dumps it


def qos_profile_yaml(reliability: str = "reliable", durability: str = "volatile",
                     history: str = "keep_last", depth: int = 10) -> str:
    """rosbag2's `offered_qos_profiles` YAML (one publisher), metadata version 9 (Jazzy) style."""
    for name, value, allowed in (("reliability", reliability, ("reliable", "best_effort")),
                                 ("durability", durability, ("volatile", "transient_local")),
                                 ("history", history, ("keep_last", "keep_all"))):
        if value not in allowed:
            raise ValueError(f"qos {name} {value!r}: expected one of {allowed}")
    if int(depth) < 0:
        raise ValueError(f"qos depth {depth}: must be >= 0")
    dur = f"\n    sec: {_INFINITE['sec']}\n    nsec: {_INFINITE['nsec']}"
    return (f"- history: {history}\n  depth: {int(depth)}\n  reliability: {reliability}\n"
            f"  durability: {durability}\n  deadline:{dur}\n  lifespan:{dur}\n"
            f"  liveliness: automatic\n  liveliness_lease_duration:{dur}\n"
            f"  avoid_ros_namespace_conventions: false\n")


def default_qos_yaml(topic: str) -> str:
    """The QoS our nodes offer on `topic` (transport.qos): LATCHED (transient-local, depth 1) for
    the formation reference and the robot descriptions, CLOCK_PUBLISHER for /clock, STREAM
    (reliable, volatile, keep-last STREAM_DEPTH) for the per-step streams."""
    from hybrid_team_control.runtime.agent_topics import is_latched_topic
    from hybrid_team_control.transport import qos
    p = (qos.LATCHED if topic == "/formation/reference" or is_latched_topic(topic) else
         qos.CLOCK_PUBLISHER if topic == "/clock" else qos.STREAM)
    return qos_profile_yaml(p.reliability, p.durability, p.history, p.depth)


# ----------------------------------------------------------------------------------------------
# CDR: the transport's codec (transport/cdr.py), the same bytes the DDS backend sends
# ----------------------------------------------------------------------------------------------
def cdr_encoder(type_name: str):
    """A function message (dict, or object with the fields as attributes) -> CDR bytes (header,
    padded to 4 like the DDS wire). A dict with a key the type does not have, a value of the
    wrong kind, an integer out of range or an over-long bounded sequence raises CdrEncodeError
    naming the field; nothing is coerced or cut."""
    type_name = msg_defs.normalize(type_name)
    codec = cdr.codec(type_name)

    def serialize(message) -> bytes:
        try:
            msg = cdr.from_mapping(type_name, message) if isinstance(message, Mapping) else message
            return codec.encode(msg, True)
        except cdr.CdrError as exc:
            raise CdrEncodeError(str(exc)) from None
    return serialize


def serialize_cdr(type_name: str, message) -> bytes:
    return cdr_encoder(type_name)(message)


# ----------------------------------------------------------------------------------------------
# The writer
# ----------------------------------------------------------------------------------------------
class _RawFile:
    """Unbuffered file for mcap's Writer: every write reaches the OS (survives SIGKILL) and short
    writes are retried; errors propagate.  Deliberately not an io.RawIOBase (mcap would wrap it in
    a BufferedWriter)."""

    def __init__(self, path: Path, overwrite: bool):
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        self.fd = os.open(path, flags | getattr(os, "O_CLOEXEC", 0), 0o644)
        self.pos = 0

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        n = 0
        while n < len(view):
            w = os.write(self.fd, view[n:])
            if w <= 0:
                raise OSError("write returned 0 bytes")
            n += w
        self.pos += n
        return n

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self.fd)

    def close(self) -> None:
        if self.fd is not None:
            fd, self.fd = self.fd, None
            os.close(fd)


class BagWriter:
    """Write a ROS 2 MCAP file.

    `chunk_size`: bytes (uncompressed) after which a chunk is written; `flush_interval_s`: a chunk
    whose first message is older than this is written at the next `write()`/`flush()` (None: only
    by size); `compression`: "zstd" (default when available), "lz4" or None; `fsync`: fsync after
    every chunk (power-loss safety; not needed for SIGKILL)."""

    def __init__(self, path, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 compression: str | None = DEFAULT_COMPRESSION,
                 flush_interval_s: float | None = DEFAULT_FLUSH_INTERVAL_S,
                 fsync: bool = False, overwrite: bool = True):
        from mcap.writer import CompressionType, Writer
        comp = {None: CompressionType.NONE, "none": CompressionType.NONE, "": CompressionType.NONE,
                "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}
        if compression not in comp:
            raise ValueError(f"compression {compression!r}: expected 'zstd', 'lz4' or None")
        if int(chunk_size) <= 0:
            raise ValueError(f"chunk_size {chunk_size}: must be > 0")
        self.path = Path(path)
        self.chunk_size = int(chunk_size)
        self.compression = compression or None
        self.flush_interval_s = flush_interval_s
        self._fsync = fsync
        self._lock = threading.RLock()
        self._closed = False
        self._failed: BaseException | None = None
        self._schemas: dict = {}          # type_name -> schema id
        self._channels: dict = {}         # topic -> (channel id, type_name, encoder)
        self.message_counts: dict = {}    # topic -> messages written
        self.metadata: dict = {}          # name -> dict written
        self._chunk_started: float | None = None
        self._chunks_seen = 0
        try:
            self._file = _RawFile(self.path, overwrite)
        except OSError as exc:
            self._closed = True
            raise BagWriteError(exc.errno, f"cannot create {self.path}: {exc.strerror}") from exc
        try:
            self._mcap = Writer(self._file, chunk_size=self.chunk_size, compression=comp[compression])
            self._mcap.start(profile="ros2", library=LIBRARY)
        except Exception as exc:
            self._closed = True
            self._file.close()
            raise BagWriteError(getattr(exc, "errno", None) or 0,
                                f"cannot start MCAP {self.path}: {exc}") from exc
        # mcap's Writer has no public "close the current chunk now"; use its private method when
        # present (mcap 1.x), else chunks are closed by size only.
        self._finalize_chunk = getattr(self._mcap, "_Writer__finalize_chunk", None)
        self._chunk_builder = getattr(self._mcap, "_Writer__chunk_builder", None)

    # -- properties ------------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_count(self) -> int:
        return sum(self.message_counts.values())

    @property
    def topics(self) -> dict:
        return {t: c[1] for t, c in self._channels.items()}

    # -- API -------------------------------------------------------------------------------
    def add_topic(self, topic: str, type_name: str, qos_profile_yaml: str | None = None) -> int:
        """Register a channel (and its schema, once per type). Re-adding a topic with the same
        type is a no-op; with another type an error."""
        type_name = msg_defs.normalize(type_name)
        msg_defs.dds_topic_name(topic)                 # validates a fully qualified name
        with self._lock:
            self._check_open()
            if topic in self._channels:
                if self._channels[topic][1] != type_name:
                    raise ValueError(f"topic {topic}: already added as {self._channels[topic][1]}, "
                                     f"not {type_name}")
                return self._channels[topic][0]
            encoder = cdr_encoder(type_name)
            qos = default_qos_yaml(topic) if qos_profile_yaml is None else str(qos_profile_yaml)
            try:
                if type_name not in self._schemas:
                    self._schemas[type_name] = self._mcap.register_schema(
                        name=type_name, encoding="ros2msg",
                        data=msg_defs.schema_text(type_name).encode("utf-8"))
                cid = self._mcap.register_channel(
                    topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name],
                    metadata={"offered_qos_profiles": qos})
            except Exception as exc:
                self._fail(exc, f"registering {topic}")
            self._channels[topic] = (cid, type_name, encoder)
            self.message_counts[topic] = 0
            return cid

    def write(self, topic: str, message, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one message (dict, object with the fields as attributes, or its CDR bytes)."""
        with self._lock:
            self._check_open()
            try:
                cid, type_name, encoder = self._channels[topic]
            except KeyError:
                raise ValueError(f"{self.path}: topic {topic!r} was not added (add_topic first)") from None
            log_time = _uint64(log_time_ns, "log_time_ns")
            pub_time = log_time if publish_time_ns is None else _uint64(publish_time_ns, "publish_time_ns")
            if isinstance(message, (bytes, bytearray, memoryview)):
                data = bytes(message)              # already ROS 2 CDR (e.g. taken raw from DDS)
                if len(data) < 4 or data[:2] not in (b"\x00\x01", b"\x00\x00"):
                    raise CdrEncodeError(f"{topic} ({type_name}): serialized data lacks a CDR header")
            else:
                try:
                    data = encoder(message)
                except CdrEncodeError as exc:
                    raise CdrEncodeError(f"{topic} ({type_name}): {exc}") from None
            seq = self.message_counts[topic] & 0xFFFFFFFF
            if self._chunk_started is None:
                self._chunk_started = time.monotonic()
            try:
                self._mcap.add_message(channel_id=cid, log_time=log_time, data=data,
                                       publish_time=pub_time, sequence=seq)
            except Exception as exc:
                self._fail(exc, f"writing {topic}")
            self.message_counts[topic] += 1
            self._after_add()

    def add_metadata(self, name: str, data: Mapping) -> None:
        """A metadata record (string keys and values); written to the file immediately."""
        if not isinstance(name, str) or not name:
            raise ValueError("metadata name must be a non-empty string")
        for k, v in data.items():
            if not isinstance(k, str) or not isinstance(v, str):
                raise TypeError(f"metadata {name!r}: keys and values must be str, got {k!r}: "
                                f"{type(v).__name__}")
        with self._lock:
            self._check_open()
            try:
                self._mcap.add_metadata(name, dict(data))
            except Exception as exc:
                self._fail(exc, f"writing metadata {name!r}")
            self.metadata[name] = dict(data)

    def add_scenario(self, scenario_yaml: str, **extra: str) -> None:
        """The scenario YAML text (and optional extra string keys) as metadata "hybrid_team"."""
        self.add_metadata(SCENARIO_METADATA, {"scenario_yaml": scenario_yaml, **extra})

    def flush(self) -> None:
        """Write the chunk being filled now (if it holds messages)."""
        with self._lock:
            self._check_open()
            self._write_chunk()

    def flush_if_due(self) -> bool:
        """Write the chunk being filled if its first message is older than flush_interval_s
        (call periodically so a quiet topic does not keep data in memory). True if written."""
        with self._lock:
            self._check_open()
            if (self.flush_interval_s is not None and self._chunk_started is not None
                    and time.monotonic() - self._chunk_started >= self.flush_interval_s):
                self._write_chunk()
                return True
            return False

    def close(self) -> None:
        """Write the last chunk, the summary and the footer; close the file. Idempotent. After a
        write error the file is closed as it is (readable as truncated)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                if self._failed is None:
                    try:
                        self._mcap.finish()
                        if self._fsync:
                            self._file.fsync()
                    except Exception as exc:
                        self._failed = exc
                        raise BagWriteError(getattr(exc, "errno", None) or 0,
                                            f"{self.path}: finishing the MCAP failed: {exc}") from exc
            finally:
                self._file.close()

    def __enter__(self):
        return self

    def __del__(self):
        # a writer dropped without close() would lose its last chunk: close it, loudly
        if getattr(self, "_closed", True) or not hasattr(self, "_mcap"):
            return
        try:
            warnings.warn(f"BagWriter({self.path}) was not closed; closing it now",
                          ResourceWarning, stacklevel=2)
            self.close()
        except Exception:
            pass

    def __exit__(self, *exc):
        self.close()
        return False

    # -- internals -------------------------------------------------------------------------
    def _check_open(self):
        if self._failed is not None:
            raise BagWriteError(getattr(self._failed, "errno", None) or 0,
                                f"{self.path}: writer failed earlier: {self._failed}")
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")

    def _fail(self, exc: BaseException, what: str):
        self._failed = exc
        raise BagWriteError(getattr(exc, "errno", None) or 0, f"{self.path}: {what} failed: {exc}") from exc

    def _after_add(self):
        # did mcap close a chunk by size?
        if self._chunk_builder is not None and self._chunk_builder.num_messages == 0:
            self._chunk_written()
            return
        if (self.flush_interval_s is not None and self._chunk_started is not None
                and time.monotonic() - self._chunk_started >= self.flush_interval_s):
            self._write_chunk()

    def _write_chunk(self):
        if self._finalize_chunk is None or self._chunk_started is None:
            return
        try:
            self._finalize_chunk()
        except Exception as exc:
            self._fail(exc, "writing a chunk")
        self._chunk_written()

    def _chunk_written(self):
        self._chunk_started = None
        self._chunks_seen += 1
        if self._fsync:
            try:
                self._file.fsync()
            except OSError as exc:
                self._fail(exc, "fsync")


def _uint64(value, what: str) -> int:
    if not isinstance(value, numbers.Integral):
        raise TypeError(f"{what} must be an integer (ns), got {type(value).__name__}")
    value = int(value)
    if not 0 <= value < 2 ** 64:
        raise ValueError(f"{what} {value} out of uint64 range")
    return value
