"""One small node API over two backends: rclpy (where ROS 2 is installed) or native Cyclone DDS
with rmw_cyclonedds_cpp's wire conventions (topics `rt/<name>`, types `pkg::msg::dds_::Name_`,
CDR, ROS 2 QoS, ROS_DOMAIN_ID and the Jazzy discovery-range variables).

    node = create_node("agent_controller", namespace="/team1")
    pub = node.create_publisher("hybrid_team_msgs/AgentCommand", "command", qos.STATE)
    node.create_subscription("hybrid_team_msgs/AgentState", "state", on_state, qos.STATE)
    while running: node.spin_once(0.1)

Parameters are declared up front with typed defaults (`create_node(..., parameters={"scenario": ""})`)
and read with `node.param(name)`; `--ros-args -p name:=value` (and `--params-file`, `-r __ns:=` /
`__node:=`) override them, with the default's type. SIGINT/SIGTERM end `node.ok()` (rclpy: its
context's); `shutdown()` at the end of a process. The rclpy backend is transport/rclpy_backend.py.
"""
from __future__ import annotations

import ctypes as ct
import json
import math
import os
import re
import signal
import sys
import threading
import time
import warnings

from . import cdr, idl, msg_defs
from . import qos as qos_mod

ENV_BACKEND = "HYBRID_TEAM_BACKEND"
# With unicast discovery (static peers, LOCALHOST) a participant that joins later is found by the
# others only when it reaches their port, and Fast DDS (rmw_fastrtps_cpp) probes only the first
# few participant indices of a peer: the native nodes therefore re-announce to their peers every
# SPDP_INTERVAL instead of Cyclone's 30 s (design/NOTES.md N31)
SPDP_INTERVAL = "1s"
BACKENDS = ("rclpy", "dds")
_SLICE = 0.05          # longest single DDS wait, so signals (Ctrl-C) are handled promptly


class BackendUnavailable(RuntimeError):
    """The requested transport backend cannot be used here."""


# ---------------------------------------------------------------------------------------------
# Backend selection, names, arguments

_rclpy_error: list = []


def rclpy_available() -> bool:
    if not _rclpy_error:
        try:
            import rclpy  # noqa: F401
            _rclpy_error.append(None)
        except Exception as exc:  # ImportError, or a broken ROS 2 environment
            _rclpy_error.append(exc)
    return _rclpy_error[0] is None


def select_backend(backend: str = "auto") -> str:
    """'rclpy' or 'dds': an explicit `backend` wins, then $HYBRID_TEAM_BACKEND, then rclpy if it
    imports. Raises BackendUnavailable if rclpy is forced but missing."""
    source = "backend argument"
    if backend in (None, "", "auto"):
        backend, source = os.environ.get(ENV_BACKEND, "").strip().lower() or "auto", ENV_BACKEND
    if backend == "auto":
        return "rclpy" if rclpy_available() else "dds"
    if backend not in BACKENDS:
        raise ValueError(f"{source}: unknown transport backend {backend!r} (expected auto, rclpy or dds)")
    if backend == "rclpy" and not rclpy_available():
        raise BackendUnavailable(
            f"transport backend 'rclpy' was requested ({source}) but rclpy cannot be imported "
            f"({_rclpy_error[0]}). Source a ROS 2 Jazzy setup (source /opt/ros/jazzy/setup.bash) "
            f"or use the native DDS backend ({ENV_BACKEND}=dds).")
    return backend


_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _check_name(name: str, what: str) -> str:
    tokens = name.strip("/").split("/")
    if (not name.startswith("/") or "//" in name or (name.endswith("/") and name != "/")
            or (name != "/" and not all(_TOKEN.match(t) for t in tokens))):
        raise ValueError(f"invalid {what} {name!r}")
    return name


def normalize_namespace(namespace: str | None) -> str:
    ns = (namespace or "").strip()
    ns = "/" + ns.strip("/") if ns.strip("/") else "/"
    return _check_name(ns, "namespace")


def resolve_topic(topic: str, namespace: str = "/", node_name: str = "") -> str:
    """ROS 2 name resolution: '/abs' stays, 'rel' -> '<ns>/rel', '~/x' -> '<ns>/<node>/x'."""
    ns = normalize_namespace(namespace)
    base = ns.rstrip("/")
    if topic.startswith("~"):
        if topic not in ("~",) and not topic.startswith("~/"):
            raise ValueError(f"invalid topic name {topic!r}")
        topic = f"{base}/{node_name}{topic[1:]}"
    elif not topic.startswith("/"):
        topic = f"{base}/{topic}"
    return _check_name(topic, "topic name")


def _yaml_value(text: str):
    import yaml
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        out.update(_flatten(v, key + ".") if isinstance(v, dict) else {key: v})
    return out


def split_ros_args(argv) -> tuple:
    """(the program's own arguments, the `--ros-args ...` tail) of a command line (no program name)."""
    argv = list(argv)
    if "--ros-args" not in argv:
        return argv, []
    i = argv.index("--ros-args")
    return argv[:i], argv[i:]


def parse_ros_args(argv, node_name: str, namespace: str):
    """(name, namespace, parameter overrides) from the `--ros-args` sections of argv, as rcl reads
    them: `-p/--param n:=v`, `--params-file f`, `-r/--remap [node:]__node|__ns:=v`."""
    import yaml
    params, files, remaps = {}, [], {}
    args, inside, i = list(argv or ()), False, 0
    while i < len(args):
        a = args[i]
        if a == "--ros-args":
            inside = True
        elif a == "--" and inside:
            inside = False
        elif inside and a in ("-p", "--param", "-r", "--remap", "--params-file", "--log-level",
                              "-e", "--enclave"):
            if i + 1 >= len(args):
                raise ValueError(f"--ros-args: {a} needs an argument")
            value, i = args[i + 1], i + 1
            if a in ("-p", "--param"):
                name, sep, text = value.partition(":=")
                if not sep:
                    raise ValueError(f"--ros-args {a} {value!r}: expected name:=value")
                params[name] = _yaml_value(text)
            elif a in ("-r", "--remap"):
                lhs, sep, rhs = value.partition(":=")
                target, _, lhs = lhs.rpartition(":")
                if sep and (not target or target == node_name):
                    remaps[lhs] = rhs
            elif a == "--params-file":
                files.append(value)
        i += 1
    name = remaps.get("__node", remaps.get("__name", node_name))
    namespace = remaps.get("__ns", namespace)
    ns = normalize_namespace(namespace)
    fq = f"{ns.rstrip('/')}/{name}"
    merged = {}
    for path in files:
        with open(path) as fh:
            doc = yaml.safe_load(fh) or {}
        for key in ("/**", name, fq.lstrip("/"), fq):       # more specific entries win
            section = doc.get(key)
            if isinstance(section, dict):
                merged.update(_flatten(section.get("ros__parameters") or {}))
    merged.update(params)
    return name, ns, merged


def domain_id_from_env(env=None) -> int:
    text = (env if env is not None else os.environ).get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    try:
        did = int(text)
    except ValueError:
        raise ValueError(f"ROS_DOMAIN_ID={text!r} is not an integer") from None
    if not 0 <= did <= 232:
        raise ValueError(f"ROS_DOMAIN_ID={did} out of range 0..232")
    return did


def discovery_config(env=None) -> str | None:
    """The Cyclone DDS configuration rmw_cyclonedds_cpp (Jazzy) builds from ROS_LOCALHOST_ONLY,
    ROS_AUTOMATIC_DISCOVERY_RANGE and ROS_STATIC_PEERS, followed by $CYCLONEDDS_URI (which, coming
    later, can still override it). None: nothing to add, Cyclone reads $CYCLONEDDS_URI itself."""
    env = env if env is not None else os.environ
    peers = [p.strip() for p in env.get("ROS_STATIC_PEERS", "").split(";") if p.strip()]
    if env.get("ROS_LOCALHOST_ONLY", "").strip() == "1":
        rng, peers = "LOCALHOST", []
    else:
        rng = env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip() or "SUBNET"
        if rng not in ("OFF", "LOCALHOST", "SUBNET", "SYSTEM_DEFAULT"):
            warnings.warn(f"ROS_AUTOMATIC_DISCOVERY_RANGE={rng!r} is invalid, assuming LOCALHOST")
            rng = "LOCALHOST"
    localhost = rng == "LOCALHOST"
    no_multicast = rng in ("LOCALHOST", "OFF")
    use_peers = rng in ("LOCALHOST", "SUBNET") and (localhost or peers)
    if rng == "SYSTEM_DEFAULT" or not (no_multicast or use_peers):
        return None
    xml = "<CycloneDDS><Domain>"
    if no_multicast:
        xml += "<General><AllowMulticast>false</AllowMulticast></General>"
    if rng == "OFF":
        xml += (f"<Discovery><ParticipantIndex>none</ParticipantIndex>"
                f"<Tag>ros_discovery_off_{os.getpid()}</Tag>")
    else:
        xml += "<Discovery><ParticipantIndex>auto</ParticipantIndex>"
        xml += "<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>"
        if use_peers:
            xml += f"<SPDPInterval>{SPDP_INTERVAL}</SPDPInterval>"
    if use_peers:
        xml += "<Peers>" + ('<Peer address="localhost"/>' if localhost else "")
        xml += "".join(f'<Peer address="{p}"/>' for p in (peers if rng != "OFF" else []))
        xml += "</Peers>"
    xml += "</Discovery></Domain></CycloneDDS>,"
    return xml + env.get("CYCLONEDDS_URI", "")


def _type_name(t) -> str:
    return msg_defs.normalize(t) if isinstance(t, str) else idl.ros_type_name(t)


def create_node(name: str, namespace: str = "", backend: str = "auto", parameters: dict | None = None,
                args=None, domain_id: int | None = None):
    """A node of the selected backend (see select_backend). `parameters`: the node's parameters
    and their typed defaults (bool, int, float or str), declared up front; `--ros-args -p` and
    `--params-file` override them, with the default's type. `args`: the command line to read
    `--ros-args` from (default sys.argv, program name first); `domain_id`: overrides $ROS_DOMAIN_ID."""
    chosen = select_backend(backend)
    if chosen == "rclpy":
        from .rclpy_backend import node_class
        return node_class()(name, namespace, dict(parameters or {}), args, domain_id)
    return DdsNode(name, namespace, dict(parameters or {}), args, domain_id)


def spin_until(node, predicate, timeout_sec: float) -> bool:
    """Spin `node` (either backend) until predicate() is true (True) or timeout_sec passes or the
    node is shut down (predicate() then)."""
    end = time.monotonic() + timeout_sec
    while not predicate():
        left = end - time.monotonic()
        if left <= 0 or not node.ok():
            return bool(predicate())
        node.spin_once(min(left, 0.01))
    return True


def node_for_main(executable: str, parameters: dict, argv: list):
    """The node of an executable's main (its declared `parameters`, `argv` without the program
    name), or None after one line `<executable>: error: <reason>` on stderr (e.g. a wrong-typed
    `-p` override)."""
    try:
        return create_node(executable, parameters=parameters, args=[executable, *argv])
    except ValueError as exc:
        print(f"{executable}: error: {exc}", file=sys.stderr)
        return None


def report_published(node, ack_timeout: float = 2.0) -> bool:
    """What a node does before it exits: wait (at most `ack_timeout` s) until every matched reader
    acknowledged what its publishers wrote, then print one stdout line `PUBLISHED {topic: count}`
    (the samples it wrote per topic), which the launcher compares with what the recorder received
    so that no loss is silent. Returns whether every reader acknowledged."""
    try:
        acked = bool(node.wait_for_acks(ack_timeout))
    except Exception:                 # noqa: BLE001 - e.g. an rclpy context already shut down
        acked = False
    try:
        counts = node.published_counts()
    except AttributeError:            # a node type without counts (a test stand-in)
        return acked
    print("PUBLISHED " + json.dumps(counts, sort_keys=True), flush=True)
    return acked


def shutdown() -> None:
    """End of the process's ROS side: rclpy.try_shutdown() where rclpy was used (idempotent)."""
    from .rclpy_backend import shutdown as rclpy_shutdown
    rclpy_shutdown()


_PARAM_TYPES = (bool, int, float, str)


def check_parameter_default(name: str, default) -> None:
    if type(default) not in _PARAM_TYPES:
        raise TypeError(f"parameter {name!r}: default {default!r} must be a bool, int, float or str "
                        f"(its type is the parameter's type)")


def typed_override(name: str, default, value):
    """An override of a parameter, checked against the type of its default as rclpy checks it
    (InvalidParameterTypeException there, ValueError here); an int is accepted for a float."""
    want = type(default)
    if want is float and type(value) is int:
        return float(value)
    if type(value) is not want:
        raise ValueError(f"parameter {name!r}: override {value!r} is a {type(value).__name__}, "
                         f"but the parameter is a {want.__name__} (default {default!r})")
    return value


# SIGINT/SIGTERM for DDS nodes, as rclpy.init installs them for rclpy's: the first stops every
# node's ok() (and so its loop); a custom handler installed before is still called
_shutdown = {"requested": False, "installed": False, "previous": {}}


def _on_signal(signum, frame):
    _shutdown["requested"] = True
    prev = _shutdown["previous"].get(signum)
    if callable(prev) and prev not in (signal.default_int_handler,):
        prev(signum, frame)


def _install_signal_handlers() -> None:
    if _shutdown["installed"] or threading.current_thread() is not threading.main_thread():
        return
    for sig in (signal.SIGINT, signal.SIGTERM):
        _shutdown["previous"][sig] = signal.signal(sig, _on_signal)
    _shutdown["installed"] = True


def shutdown_requested() -> bool:
    return _shutdown["requested"]


# ---------------------------------------------------------------------------------------------
# Native Cyclone DDS backend

class _Domain:
    """One DomainParticipant per process and domain, shared by all DDS nodes (composition)."""
    _all: dict = {}
    _lock = threading.Lock()

    def __init__(self, domain_id: int):
        from cyclonedds.domain import Domain, DomainParticipant
        from cyclonedds.qos import Policy, Qos
        from cyclonedds.core import DDSException
        config = discovery_config()
        try:
            self.domain = Domain(domain_id, config) if config is not None else None
            self.participant = DomainParticipant(domain_id, qos=Qos(Policy.Userdata(b"enclave=/;")))
        except DDSException as exc:
            if "PRECONDITION_NOT_MET" in str(exc):
                hint = (" This process already holds the domain through a participant created outside"
                        " this wrapper (e.g. a raw cyclonedds DomainParticipant): it cannot be created"
                        " again with the discovery settings; delete that participant first or use"
                        " another ROS_DOMAIN_ID.")
            elif config and "ParticipantIndex>auto" in config:
                hint = (" With localhost-only discovery (as rmw_cyclonedds_cpp configures it) a host has"
                        " room for 32 participants (processes) per domain: compose nodes into fewer"
                        " processes or raise <MaxAutoParticipantIndex> via CYCLONEDDS_URI.")
            else:
                hint = ""
            raise RuntimeError(f"cannot join DDS domain {domain_id}: {exc}.{hint}") from exc
        self.domain_id, self.topics, self.refs = domain_id, {}, 0

    @classmethod
    def acquire(cls, domain_id: int) -> "_Domain":
        with cls._lock:
            d = cls._all.get(domain_id) or cls._all.setdefault(domain_id, cls(domain_id))
            d.refs += 1
            return d

    def release(self):
        with self._lock:
            self.refs -= 1
            if self.refs == 0:
                del self._all[self.domain_id]
                self.topics.clear()
                _delete(self.participant)
                if self.domain is not None:
                    _delete(self.domain)

    def topic(self, dds_topic: str, cls):
        from cyclonedds.topic import Topic
        with self._lock:
            key = (dds_topic, cls)
            if key not in self.topics:
                self.topics[key] = Topic(self.participant, dds_topic, cls)
            return self.topics[key]


def _delete(entity):
    entity.__del__()     # cyclonedds deletes on __del__; calling it twice is a no-op


class DdsPublisher:
    """`publish(msg, timestamp=None)`: msg is a `DdsNode.message_type()` object (or any object with
    the fields as attributes, e.g. the IdlStruct of idl.py), encoded by cdr.py and handed to Cyclone
    as `DataWriter.write` would (same bytes: CDR padded to 4; `timestamp`: source timestamp in ns
    since the epoch, default now). Bad content raises cdr.CdrError (a ValueError)."""

    def __init__(self, node, type_name: str, topic: str, qos):
        from cyclonedds._clayer import ddspy_write, ddspy_write_ts
        from cyclonedds.core import DDSException
        from cyclonedds.pub import DataWriter
        self.type_name, self.topic = type_name, topic
        self.msg_type = idl.message_type(type_name)          # the Topic's type (XTypes info)
        self.codec = cdr.codec(type_name)
        dds_topic = node._domain.topic(msg_defs.dds_topic_name(topic), self.msg_type)
        self._writer = DataWriter(node._domain.participant, dds_topic, qos_mod.to_dds(qos))
        encode, ref = self.codec.encode, self._writer._ref
        self.published = 0                        # samples written (the launcher's loss check)

        def publish(msg, timestamp: int | None = None) -> None:
            data = encode(msg, True)
            ret = ddspy_write(ref, data) if timestamp is None else ddspy_write_ts(ref, data, timestamp)
            if ret < 0:
                raise DDSException(ret, f"Occurred while writing a sample on {topic}")
            self.published += 1
        self.publish = publish

    def matched_count(self) -> int:
        return self._writer.get_publication_matched_status().current_count

    def destroy(self):
        _delete(self._writer)


class DdsSubscription:
    """The callback gets each valid sample decoded by cdr.py (a `DdsNode.message_type()` object);
    a sample that does not decode is dropped and counted in `decode_errors` (`last_decode_error`
    says why). `raw=True`: the callback gets the sample's serialized CDR bytes (as rclpy's
    raw=True), without deserializing — what a recorder needs."""

    def __init__(self, node, type_name: str, topic: str, callback, qos, raw: bool = False):
        from cyclonedds._clayer import ddspy_take
        from cyclonedds.core import ReadCondition, SampleState, ViewState, InstanceState
        from cyclonedds.sub import DataReader
        self._ddspy_take = ddspy_take                # raw samples, as DataReader.take gets them
        self.type_name, self.topic, self.callback = type_name, topic, callback
        self.msg_type = idl.message_type(type_name)
        p = qos_mod.as_profile(qos)
        dds_topic = node._domain.topic(msg_defs.dds_topic_name(topic), self.msg_type)
        self._reader = DataReader(node._domain.participant, dds_topic, qos_mod.to_dds(p))
        self._cond = ReadCondition(self._reader, SampleState.Any | ViewState.Any | InstanceState.Any)
        self._n = p.depth if p.history == "keep_last" else 256
        self._mask = int(SampleState.Any | ViewState.Any | InstanceState.Any)
        self.raw = bool(raw)
        self.codec = cdr.codec(type_name)
        self.decode_errors, self.last_decode_error = 0, None

    def take(self) -> int:
        """Take every sample; run the callback on the valid ones. Returns the number run."""
        ret = self._ddspy_take(self._reader._ref, self._mask, self._n)
        if isinstance(ret, int):
            raise RuntimeError(f"take on {self.topic} failed ({ret})")
        ran, callback, decode = 0, self.callback, (None if self.raw else self.codec.decode)
        for data, info in ret:
            if not info.valid_data:                       # instance state change, no data
                continue
            if decode is None:
                callback(bytes(data))
            else:
                try:
                    msg = decode(data)
                except ValueError as exc:
                    self._decode_failed(exc)
                    continue
                callback(msg)
            ran += 1
        return ran

    def _decode_failed(self, exc) -> None:
        count_decode_error(self, exc, "dds")

    def matched_count(self) -> int:
        return self._reader.get_subscription_matched_status().current_count

    def alive_count(self) -> int:
        """Matched writers whose liveliness is asserted (DDS LIVELINESS_CHANGED status): a writer
        with a finite lease whose process died stops counting one lease after its last assertion;
        one deleted (its process exited) at once."""
        return self._reader.get_liveliness_changed_status().alive_count

    def destroy(self):
        _delete(self._cond)
        _delete(self._reader)


def count_decode_error(sub, exc, backend: str) -> None:
    """A sample of subscription `sub` did not decode: dropped, counted in `sub.decode_errors`
    (`sub.last_decode_error` says why), reported on stderr the 1st, 10th, 100th, every 1000th time."""
    sub.decode_errors += 1
    sub.last_decode_error = str(exc)
    n = sub.decode_errors
    if n in (1, 10, 100) or n % 1000 == 0:
        print(f"[{backend}] {sub.topic}: dropped a sample that does not decode ({n} so far): {exc}",
              file=sys.stderr, flush=True)


class Timer:
    """Wall-clock timer fired from spin_once."""

    def __init__(self, period_sec: float, callback):
        if not period_sec > 0:
            raise ValueError(f"timer period {period_sec!r} must be > 0")
        self.period, self.callback = float(period_sec), callback
        self.next = time.monotonic() + self.period
        self.cancelled = False

    def cancel(self):
        self.cancelled = True


class NodeLogger:
    """What `DdsNode.get_logger()` returns: rclpy's logger methods, printed as rcutils formats
    them by default (`[LEVEL] [seconds.nanoseconds] [node name]: message`, on stderr)."""
    LEVELS = ("DEBUG", "INFO", "WARN", "ERROR", "FATAL")

    def __init__(self, name: str):
        self.name = name
        self.threshold = self.LEVELS.index(os.environ.get("HYBRID_TEAM_LOG_LEVEL", "INFO").upper()
                                           if os.environ.get("HYBRID_TEAM_LOG_LEVEL", "INFO").upper()
                                           in self.LEVELS else "INFO")

    def _log(self, level: str, msg) -> bool:
        if self.LEVELS.index(level) < self.threshold:
            return False
        t = time.time_ns()
        print(f"[{level}] [{t // 1_000_000_000}.{t % 1_000_000_000:09d}] [{self.name}]: {msg}",
              file=sys.stderr, flush=True)
        return True

    def debug(self, msg, **_):
        return self._log("DEBUG", msg)

    def info(self, msg, **_):
        return self._log("INFO", msg)

    def warning(self, msg, **_):
        return self._log("WARN", msg)

    warn = warning

    def error(self, msg, **_):
        return self._log("ERROR", msg)

    def fatal(self, msg, **_):
        return self._log("FATAL", msg)


class DdsNode:
    backend = "dds"

    def __init__(self, name: str, namespace: str, parameters: dict, args, domain_id):
        from cyclonedds.core import WaitSet
        self.name, self.namespace, overrides = parse_ros_args(
            sys.argv if args is None else args, name, namespace)
        if not _TOKEN.match(self.name):
            raise ValueError(f"invalid node name {self.name!r}")
        for pname, default in parameters.items():
            check_parameter_default(pname, default)
        self._params = {k: (typed_override(k, d, overrides[k]) if k in overrides else d)
                        for k, d in parameters.items()}
        _install_signal_handlers()
        self.domain_id = domain_id_from_env() if domain_id is None else int(domain_id)
        self._domain = _Domain.acquire(self.domain_id)
        self._waitset = WaitSet(self._domain.participant)
        self._pubs, self._subs, self._timers = [], [], []
        self._take_by_attach, self._triggered = {}, (ct.c_void_p * 1)()
        self._destroyed = False
        self._logger = None

    @property
    def fully_qualified_name(self) -> str:
        return f"{self.namespace.rstrip('/')}/{self.name}"

    def message_type(self, type_name):
        """The light message class (cdr.py) of a type: what subscriptions deliver and publish
        encodes fastest (`idl.message_type` objects are accepted too)."""
        return cdr.message_class(_type_name(type_name))

    def resolve_topic(self, topic: str) -> str:
        return resolve_topic(topic, self.namespace, self.name)

    def create_publisher(self, type_name, topic: str, qos=qos_mod.STATE) -> DdsPublisher:
        pub = DdsPublisher(self, _type_name(type_name), self.resolve_topic(topic), qos)
        self._pubs.append(pub)
        return pub

    def published_counts(self) -> dict:
        """Topic (fully qualified) -> samples this node's publishers wrote."""
        out = {}
        for p in self._pubs:
            out[p.topic] = out.get(p.topic, 0) + p.published
        return out

    def create_subscription(self, type_name, topic: str, callback, qos=qos_mod.STATE, raw: bool = False) -> DdsSubscription:
        sub = DdsSubscription(self, _type_name(type_name), self.resolve_topic(topic), callback, qos, raw)
        self._waitset.attach(sub._cond)
        # the waitset reports a triggered condition by its attach argument (the address of the
        # c_int cyclonedds attached it with): map it back to the subscription's take
        self._take_by_attach[ct.addressof(self._waitset.attached[-1][1])] = sub.take
        self._triggered = (ct.c_void_p * len(self._take_by_attach))()
        self._subs.append(sub)
        return sub

    def create_timer(self, period_sec: float, callback) -> Timer:
        t = Timer(period_sec, callback)
        self._timers.append(t)
        return t

    def _fire_timers(self) -> int:
        ran, now = 0, time.monotonic()
        for t in list(self._timers):
            if t.cancelled:
                self._timers.remove(t)
            elif now >= t.next:
                t.next += t.period
                if t.next <= now:                         # fell behind: skip missed periods
                    t.next = now + t.period
                t.callback()
                ran += 1
        return ran

    def spin_once(self, timeout_sec: float | None = None) -> int:
        """Wait up to timeout_sec (None: until something happens) for data or a due timer, then
        run the callbacks of all ready subscriptions and due timers. Returns how many ran."""
        deadline = math.inf if timeout_sec is None else time.monotonic() + max(0.0, timeout_sec)
        ws, xs, by_attach = self._waitset, self._triggered, self._take_by_attach
        n = len(self._subs)
        while True:
            now = time.monotonic()
            limit = min([deadline] + [t.next for t in self._timers if not t.cancelled])
            ran = 0
            if n:
                # dds_waitset_wait fills xs with the triggered conditions: take only from those
                k = ws._waitset_wait(ws._ref, xs, n, int(min(max(limit - now, 0.0), _SLICE) * 1e9))
                if k < 0:
                    raise RuntimeError(f"waitset wait failed ({k})")
                for i in range(min(k, n)):
                    ran += by_attach[xs[i]]()
            elif limit > now:
                time.sleep(min(limit - now, _SLICE))
            if self._timers:
                ran += self._fire_timers()
            if ran or time.monotonic() >= deadline or _shutdown["requested"]:
                return ran

    def wait_for(self, predicate, timeout_sec: float) -> bool:
        return spin_until(self, predicate, timeout_sec)

    def wait_for_acks(self, timeout_sec: float) -> bool:
        """Block until every matched reliable reader acknowledged all this node's publishers wrote
        (or timeout_sec passes): what a node does before it exits, so that its last samples are
        not lost with its writers. True if all were acknowledged."""
        from cyclonedds.util import duration
        end = time.monotonic() + timeout_sec
        ok = True
        for p in self._pubs:
            left = max(0.0, end - time.monotonic())
            ok = p._writer.wait_for_acks(duration(seconds=left)) and ok
        return ok

    def get_logger(self) -> NodeLogger:
        """The node's logger (rclpy's interface: info, warning, error, ...)."""
        if self._logger is None:
            self._logger = NodeLogger(self.fully_qualified_name.lstrip("/").replace("/", "."))
        return self._logger

    def param(self, name: str):
        """The value of a declared parameter (its override from --ros-args, else its default)."""
        if name not in self._params:
            raise KeyError(f"{self.fully_qualified_name}: parameter {name!r} was not declared")
        return self._params[name]

    def ok(self) -> bool:
        """False once the node is destroyed or SIGINT/SIGTERM arrived (rclpy: context.ok())."""
        return not self._destroyed and not _shutdown["requested"]

    def destroy(self):
        if self._destroyed:
            return
        self._destroyed = True
        for s in self._subs:
            self._waitset.detach(s._cond)
            s.destroy()
        for p in self._pubs:
            p.destroy()
        self._subs, self._pubs, self._timers = [], [], []
        _delete(self._waitset)
        self._domain.release()
