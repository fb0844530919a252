"""The rclpy backend: our nodes as `rclpy.node.Node` subclasses, with the small API of DdsNode.

What rclpy does here, as a ROS 2 user expects it:
- `rclpy.init` reads the command line's `--ros-args` (remaps, `-p`, `--params-file`, log levels)
  and installs rclpy's SIGINT/SIGTERM handlers; `node.ok()` is the context's `ok()`, and a
  shut-down context ends `spin_once` (ExternalShutdownException is caught there).
- Parameters are declared up front with typed defaults (`declare_parameter`), so `ros2 param
  list/get` show them and a wrong-typed override (`-p agents:=3`) is refused at start-up.
- Callbacks run from an rclpy executor (`SingleThreadedExecutor`, or the experimental C++
  `EventsExecutor` with $HYBRID_TEAM_RCLPY_EXECUTOR=events; design/NOTES.md N30 has both measured).

What it does not do: convert every message between Python objects and C structs. Publishers and
subscriptions are created with the rosidl-generated type (so the type support, the type hash and
`ros2 topic echo` are those of `hybrid_team_msgs`), but the data path is serialized: `publish`
hands rclpy the CDR bytes our generated codec (cdr.py) wrote (`Publisher.publish(bytes)`, i.e.
`rcl_publish_serialized_message`) and subscriptions are `raw=True`, decoded by the same codec. The
messages the node code sees are therefore the same light classes on both backends, the bytes on
the wire are the same, and the per-message rosidl conversion (≈ 2 ms per step for the paper set's
states, N30) is gone. A subscription or publisher created with a rosidl class instead of a type
name behaves exactly as plain rclpy.
"""
from __future__ import annotations

import os
import sys

from . import cdr, idl, msg_defs
from . import qos as qos_mod

ENV_EXECUTOR = "HYBRID_TEAM_RCLPY_EXECUTOR"
EXECUTORS = ("single", "events")
_class = []


def _is_rosidl_class(t) -> bool:
    return isinstance(t, type) and hasattr(t, "_TYPE_SUPPORT")


def _type_name(t) -> str:
    return msg_defs.normalize(t) if isinstance(t, str) else idl.ros_type_name(t)


class RclpyPublisher:
    """`publish(msg, timestamp=None)`: a light message (or anything with the fields as attributes)
    is encoded by cdr.py and published serialized; a rosidl message is published as rclpy does.
    `timestamp` (DDS source timestamp) is not settable through rclpy and is ignored."""

    def __init__(self, pub, type_name: str):
        self._pub, self.type_name, self.topic = pub, type_name, pub.topic_name
        encode, rosidl_cls, publish = cdr.codec(type_name).encode, pub.msg_type, pub.publish
        self.published = 0                        # samples written (the launcher's loss check)

        def publish_msg(msg, timestamp: int | None = None) -> None:
            publish(msg if isinstance(msg, (bytes, rosidl_cls)) else encode(msg, True))
            self.published += 1
        self.publish = publish_msg

    def matched_count(self) -> int:
        return self._pub.get_subscription_count()

    def destroy(self) -> None:
        self._pub.destroy()


class RclpySubscription:
    """Delivers each sample decoded by cdr.py (the light class); a sample that does not decode is
    dropped and counted in `decode_errors` (`last_decode_error` says why), as DdsSubscription."""

    def __init__(self, type_name: str, topic: str, callback, raw: bool):
        self.type_name, self.topic, self.callback, self.raw = type_name, topic, callback, bool(raw)
        self.decode_errors, self.last_decode_error = 0, None
        self._sub = None
        self._alive = None                 # from the liveliness-changed events (None: none yet)
        decode = cdr.codec(type_name).decode

        def on_bytes(data: bytes) -> None:
            if raw:
                callback(data)
                return
            try:
                msg = decode(data)
            except ValueError as exc:
                self._decode_failed(exc)
                return
            callback(msg)
        self.on_bytes = on_bytes

    def _decode_failed(self, exc) -> None:
        from .node import count_decode_error
        count_decode_error(self, exc, "rclpy")

    def matched_count(self) -> int:
        return self._sub.get_publisher_count()

    def on_liveliness(self, info) -> None:
        self._alive = int(info.alive_count)

    def alive_count(self) -> int:
        """Matched publishers whose liveliness is asserted (the subscription's liveliness-changed
        event, delivered by the executor; before the first one, the matched count)."""
        return self.matched_count() if self._alive is None else self._alive

    def destroy(self) -> None:
        self._sub.destroy()


def executor_kind(env=None) -> str:
    kind = (env if env is not None else os.environ).get(ENV_EXECUTOR, "").strip().lower() or "single"
    if kind not in EXECUTORS:
        raise ValueError(f"{ENV_EXECUTOR}={kind!r}: expected one of {', '.join(EXECUTORS)}")
    return kind


class _RclpyNodeApi:
    """DdsNode's API over rclpy.node.Node: the methods of RclpyNode (see node_class), which puts
    this class before Node in its bases, so that `super()` here is Node."""
    backend = "rclpy"

    def __init__(self, name: str, namespace: str, parameters: dict, args, domain_id):
        from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

        from .node import normalize_namespace
        context, fresh = _context(domain_id, sys.argv if args is None else args)
        cli_args = None
        if not fresh and args is not None:     # the context read another command line
            cli_args = list(args)[1:] if list(args)[:1] != ["--ros-args"] else list(args)
        super().__init__(name, namespace=normalize_namespace(namespace), cli_args=cli_args,
                         context=context)
        self.name, self.namespace = self.get_name(), self.get_namespace()
        self.domain_id = self.context.get_domain_id()
        self._ran = 0
        self._own_pubs = []
        self._wrappers = []           # RclpyPublisher (their publish counts)
        self._destroyed = self._interrupted = False
        self._typed = {}
        for pname, default in (parameters or {}).items():
            self._declare(pname, default)
        if executor_kind() == "events":
            from rclpy.experimental import EventsExecutor
            self._exec = EventsExecutor(context=self.context)
        else:
            self._exec = SingleThreadedExecutor(context=self.context)
        self._exec.add_node(self)
        self._shutdown_exc = ExternalShutdownException

    # -- parameters
    def _declare(self, pname: str, default):
        from .node import check_parameter_default
        check_parameter_default(pname, default)
        from rclpy.exceptions import InvalidParameterTypeException
        self._typed[pname] = type(default)
        try:
            self.declare_parameter(pname, default)
        except InvalidParameterTypeException as exc:
            self.destroy_node()
            raise ValueError(f"parameter {pname!r}: override has the wrong type (the parameter is a "
                             f"{type(default).__name__}, default {default!r}): {exc}") from None

    def param(self, pname: str):
        """The value of a declared parameter (override from --ros-args / the launch file's
        `parameters=`, else its declared default)."""
        if pname not in self._typed:
            raise KeyError(f"{self.get_fully_qualified_name()}: parameter {pname!r} was not declared")
        value = self.get_parameter(pname).value
        return self._typed[pname](value) if self._typed[pname] is float else value

    # -- endpoints
    @property
    def fully_qualified_name(self) -> str:
        return self.get_fully_qualified_name()

    def message_type(self, type_name):
        """The light message class (cdr.py): what subscriptions deliver and publish encodes."""
        return cdr.message_class(_type_name(type_name))

    def resolve_topic(self, topic: str) -> str:
        from .node import resolve_topic
        return resolve_topic(topic, self.namespace, self.name)

    def _counted(self, callback):
        def run(*a):
            self._ran += 1
            callback(*a)
        return run

    def create_publisher(self, msg_type, topic: str, qos_profile=qos_mod.STATE, **kwargs):
        q = qos_mod.to_rclpy(qos_profile) if isinstance(qos_profile, qos_mod.QosProfile) else qos_profile
        if _is_rosidl_class(msg_type):
            return super().create_publisher(msg_type, topic, q, **kwargs)
        name = _type_name(msg_type)
        pub = super().create_publisher(idl.rosidl_message_type(name), topic, q, **kwargs)
        self._own_pubs.append(pub)
        wrapper = RclpyPublisher(pub, name)
        self._wrappers.append(wrapper)
        return wrapper

    def published_counts(self) -> dict:
        """Topic (fully qualified) -> samples this node's publishers wrote."""
        out = {}
        for w in self._wrappers:
            out[w.topic] = out.get(w.topic, 0) + w.published
        return out

    def create_subscription(self, msg_type, topic: str, callback, qos_profile=qos_mod.STATE,
                            raw: bool = False, **kwargs):
        q = qos_mod.to_rclpy(qos_profile) if isinstance(qos_profile, qos_mod.QosProfile) else qos_profile
        if _is_rosidl_class(msg_type):
            return super().create_subscription(msg_type, topic, self._counted(callback), q,
                                               raw=raw, **kwargs)
        name = _type_name(msg_type)
        wrapper = RclpySubscription(name, topic, callback, raw)
        if "event_callbacks" not in kwargs:
            from rclpy.event_handler import SubscriptionEventCallbacks
            kwargs["event_callbacks"] = SubscriptionEventCallbacks(liveliness=wrapper.on_liveliness)
        wrapper._sub = super().create_subscription(idl.rosidl_message_type(name), topic,
                                                   self._counted(wrapper.on_bytes), q, raw=True, **kwargs)
        return wrapper

    def create_timer(self, timer_period_sec: float, callback, *args, **kwargs):
        if not timer_period_sec > 0:
            raise ValueError(f"timer period {timer_period_sec!r} must be > 0")
        return super().create_timer(timer_period_sec, self._counted(callback), *args, **kwargs)

    # -- spinning
    def ok(self) -> bool:
        return not (self._destroyed or self._interrupted) and self.context.ok()

    def spin_once(self, timeout_sec: float | None = None) -> int:
        """Wait up to timeout_sec for work, then run every callback that is ready (rclpy's
        spin_once runs one). Returns how many ran; 0 once the context is shut down."""
        start = self._ran
        try:
            self._exec.spin_once(timeout_sec=timeout_sec)
            last = start
            while self._ran != last:
                last = self._ran
                self._exec.spin_once(timeout_sec=0)
        except (self._shutdown_exc, KeyboardInterrupt):
            # rclpy's SIGINT handler shuts the context down and raises KeyboardInterrupt
            # in the spinning thread (ros2/examples: `except (KeyboardInterrupt,
            # ExternalShutdownException)`): the node's loop ends through ok()
            self._interrupted = True
        return self._ran - start

    def wait_for(self, predicate, timeout_sec: float) -> bool:
        from .node import spin_until
        return spin_until(self, predicate, timeout_sec)

    def wait_for_acks(self, timeout_sec: float) -> bool:
        """Block until every matched reliable reader acknowledged all this node's publishers
        wrote, or timeout_sec passes (Publisher.wait_for_all_acked). True if all were."""
        import time

        from rclpy.duration import Duration
        end, ok = time.monotonic() + timeout_sec, True
        for pub in self._own_pubs:
            left = max(0.0, end - time.monotonic())
            ok = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
        return ok

    def destroy(self) -> None:
        if self._destroyed:
            return
        self._destroyed = True
        try:
            self._exec.remove_node(self)
            self._exec.shutdown()
        except Exception:            # noqa: BLE001 - the context may be gone already
            pass
        self.destroy_node()


def node_class():
    """The RclpyNode class (built on first use, so that importing this module needs no rclpy)."""
    if _class:
        return _class[0]
    from rclpy.node import Node

    class RclpyNode(_RclpyNodeApi, Node):
        """A ROS 2 node (rclpy.node.Node) with DdsNode's API: `create_publisher(type, topic, qos)`,
        `create_subscription(type, topic, callback, qos, raw=False)`, `create_timer`,
        `spin_once(timeout)` (runs every ready callback), `wait_for`, `param`, `ok`, `destroy`."""

    _class.append(RclpyNode)
    return RclpyNode


_contexts = {}      # domain id -> rclpy Context, for nodes on another domain than the default one


def _context(domain_id, args):
    """(context, just initialized) for a node on `domain_id` (None: $ROS_DOMAIN_ID). The default
    context is initialized from the process's command line (its --ros-args are the global
    arguments) with rclpy's SIGINT/SIGTERM handlers; a node on another domain gets a context of its
    own, as rclpy needs (the domain is a context option)."""
    import rclpy
    from rclpy.utilities import get_default_context

    from .node import domain_id_from_env
    if domain_id is None:
        domain_id = domain_id_from_env()
    default = get_default_context()
    if not default.ok():
        rclpy.init(args=list(args), domain_id=domain_id)
        return default, True
    if int(domain_id) == default.get_domain_id():
        return default, False
    ctx = _contexts.get(int(domain_id))
    if ctx is None or not ctx.ok():
        ctx = _contexts[int(domain_id)] = rclpy.Context()
        rclpy.init(args=list(args), context=ctx, domain_id=int(domain_id))
        return ctx, True
    return ctx, False


def shutdown() -> None:
    """rclpy.try_shutdown() of every context this process initialized (idempotent)."""
    if "rclpy" in sys.modules:
        import rclpy
        for ctx in list(_contexts.values()):
            rclpy.try_shutdown(context=ctx)
        _contexts.clear()
        rclpy.try_shutdown()
