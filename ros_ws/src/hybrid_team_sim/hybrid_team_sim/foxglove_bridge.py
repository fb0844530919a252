"""`hybrid-team view`: a live view of a run in Foxglove without ROS tools (issue 17 item 5).

A Foxglove WebSocket server (subprotocol foxglove.websocket.v1, PyPI `foxglove-websocket`) serves
the run's topics as they arrive over DDS: each topic one channel, its messages the raw CDR the
node receives (encoding `cdr`), its schema the concatenated .msg text of MCAP's ros2msg profile.
Open https://app.foxglove.dev -> Open connection -> Foxglove WebSocket -> ws://localhost:8765.

    python -m hybrid_team_sim.foxglove_bridge --scenario SCENARIO.yaml [--port 8765] [--backend dds]
    python -m hybrid_team_sim.foxglove_bridge --topics /tf /formation/markers /x:std_msgs/msg/String

Default topics: /tf and /formation/markers, and with --scenario every agent's joint_states,
robot_description and AgentState topic. Transient-local topics (robot descriptions,
/formation/reference) are read transient local, and their latest sample is sent to every client
that subscribes later. The node spins in the main thread; the server runs in a thread with its
own asyncio loop; messages cross over by `loop.call_soon_threadsafe`.
"""
from __future__ import annotations

import argparse
import asyncio
import errno
import json
import logging
import sys
import threading
import time
import warnings
from urllib.parse import urlencode

SUBPROTOCOL = "foxglove.websocket.v1"
QUEUE_MAX = 10000              # messages waiting for the clients; beyond that new ones are dropped
STREAM_DEPTH = 100             # reader history of the volatile topics (best effort)


class ViewError(RuntimeError):
    """The view cannot start (bad topic, port in use, ...): one line for the user."""


# ---------------------------------------------------------------------------------------------
# The pure part: topics and their channels

def channel(topic: str, type_name: str) -> dict:
    """The Advertise entry (without id) of `topic`: CDR messages, ros2msg schema (as MCAP stores it)."""
    from hybrid_team_control.transport import msg_defs
    try:
        name = msg_defs.normalize(type_name)
        schema = msg_defs.schema_text(name)
    except ValueError as exc:                  # msg_defs.MsgDefinitionError: no such type
        raise ViewError(f"topic {topic}: {exc}") from None
    return {"topic": topic, "encoding": "cdr", "schemaName": name, "schema": schema,
            "schemaEncoding": "ros2msg"}


def channel_table(specs) -> list:
    """One channel per (topic, type) of `specs`, in order; a topic listed twice is an error."""
    seen, out = set(), []
    for topic, typ in specs:
        if topic in seen:
            raise ViewError(f"topic {topic} listed twice")
        seen.add(topic)
        out.append(channel(topic, typ))
    return out


def parse_topic(spec: str) -> tuple:
    """'topic' (a known run or visualization topic) or 'topic:pkg/msg/Type' -> (topic, type)."""
    from .recording.recorder import topic_type
    topic, sep, typ = spec.partition(":")
    if not topic.startswith("/"):
        raise ViewError(f"topic {topic!r}: expected a fully qualified name like /tf")
    if not sep:
        typ = topic_type(topic)
        if typ is None:
            raise ViewError(f"topic {topic}: unknown type; give it as {topic}:pkg/msg/Type")
    return topic, typ


def scenario_topics(scenario) -> list:
    """(topic, type) of a loaded Scenario's viewer topics: the visualizer's (whether or not the
    file enables it: `launch --visualize` does) and every AgentState topic."""
    from hybrid_team_control.runtime.agent_topics import KINDS, topic_of, visualization_topics
    state_type, _, array_type, array_leaf = KINDS["state"]
    out = visualization_topics(scenario.agent_ids)
    if scenario.per_team_topics:
        out += [(f"/team{i}/{array_leaf}", array_type) for i in scenario.teams]
    else:
        out += [(topic_of("state", a, False), state_type) for a in scenario.agent_ids]
    return out


def default_topics(scenario_path=None) -> list:
    """/tf and /formation/markers, or with a scenario file `scenario_topics` of it."""
    from hybrid_team_control.runtime.agent_topics import VIS_GLOBAL
    if scenario_path is None:
        return list(VIS_GLOBAL.items())
    from hybrid_team_control.runtime.scenario import load_scenario
    try:
        sc = load_scenario(scenario_path, check_gain_files=False)
    except ValueError as exc:
        raise ViewError(str(exc)) from None
    return scenario_topics(sc)


def is_latched(topic: str) -> bool:
    """Transient local at its publisher: robot descriptions, /formation/reference."""
    from hybrid_team_control.runtime.agent_topics import is_latched_topic
    return topic == "/formation/reference" or is_latched_topic(topic)


def reader_qos(topic: str):
    """Transient local (reliable, depth 1) for a latched topic, else best effort: a viewer never
    slows a run's writers and matches reliable and best-effort ones."""
    from hybrid_team_control.transport import qos
    if is_latched(topic):
        return qos.QosProfile(durability="transient_local", depth=1)
    return qos.QosProfile(reliability="best_effort", depth=STREAM_DEPTH)


def app_url(host: str, port: int) -> str:
    """The Foxglove web app opening this server as its data source."""
    return "https://app.foxglove.dev/?" + urlencode({"ds": "foxglove-websocket", "ds.url": f"ws://{host}:{port}"})


# ---------------------------------------------------------------------------------------------
# The server (its own thread and asyncio loop)

def _server_module():
    """foxglove_websocket.server, quietly: it is built on websockets' legacy API (deprecated in
    websockets 14, still in the pinned 17.4), whose deprecation warnings say nothing to a user."""
    for pattern in (r"websockets\.", r"remove second argument of ws_handler"):
        warnings.filterwarnings("ignore", message=pattern, category=DeprecationWarning)
    import foxglove_websocket.server as fws
    return fws


def _logger() -> logging.Logger:
    log = logging.getLogger("hybrid_team_sim.foxglove_bridge")
    if not log.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("[view] %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False
    return log


def _server_class():
    """FoxgloveServer that sends a latched channel's latest sample to each new subscriber. It
    extends the server's own message handling (`_handle_client_text_message`, `_send_message_data`,
    `_task`): private names, stable in the pinned 0.1.4, the package's last release."""
    fws = _server_module()

    class LiveServer(fws.FoxgloveServer):
        latest: dict                        # channel id -> (receive time ns, CDR bytes)

        async def _handle_client_text_message(self, client, message):
            await super()._handle_client_text_message(client, message)
            if message.get("op") != "subscribe":
                return
            for sub in message.get("subscriptions", ()):
                got = self.latest.get(sub.get("channelId"))
                if got is not None and client.subscriptions.get(sub.get("id")) == sub.get("channelId"):
                    await self._send_message_data(client.connection, subscription=sub["id"],
                                                  timestamp=got[0], payload=got[1])

    return LiveServer, fws.FoxgloveServerListener


def _open_error(exc: BaseException, host: str, port: int) -> ViewError:
    if isinstance(exc, OSError) and exc.errno == errno.EADDRINUSE:
        return ViewError(f"port {port} on {host} is in use (another view or Foxglove bridge?): "
                         f"choose another with --port")
    if isinstance(exc, OSError):
        return ViewError(f"cannot listen on {host}:{port}: {exc.strerror or exc}")
    return ViewError(f"cannot start the WebSocket server on {host}:{port}: {type(exc).__name__}: {exc}")


class Bridge:
    """The WebSocket side: `start()` (raises ViewError), `callback(topic)` for the node's raw
    subscriptions (any thread), `stop()`. Counts received, forwarded and dropped messages."""

    def __init__(self, specs, host: str = "127.0.0.1", port: int = 8765, name: str = "hybrid-team view"):
        self.channels = channel_table(specs)
        self.host, self.port, self.name = host, int(port), name
        self.received = {c["topic"]: 0 for c in self.channels}
        self.forwarded = self.dropped = 0
        self._ids, self._latched, self._wanted = {}, set(), set()
        self._loop = self._server = self._queue = self._stop = None
        self._ready, self._error, self._classes = threading.Event(), None, None
        self._thread = threading.Thread(target=self._run, name="foxglove-ws", daemon=True)

    def start(self, timeout: float = 15.0) -> "Bridge":
        self._classes = _server_class()           # imported here: an ImportError is the caller's
        self._thread.start()
        if not self._ready.wait(timeout):
            raise ViewError(f"the WebSocket server on {self.host}:{self.port} did not start in {timeout:g} s")
        if self._error is not None:
            self._thread.join(5.0)
            raise self._error
        return self

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        try:
            loop.run_until_complete(self._main())
        except Exception as exc:            # noqa: BLE001 - reported by start()
            if self._error is None:
                self._error = _open_error(exc, self.host, self.port)
        finally:
            self._ready.set()
            loop.close()

    async def _open(self):
        """The started server, or the ViewError of its failed start."""
        LiveServer, Listener = self._classes
        bridge = self

        class _Wanted(Listener):
            def on_subscribe(self, server, channel_id):
                bridge._wanted.add(channel_id)

            def on_unsubscribe(self, server, channel_id):
                bridge._wanted.discard(channel_id)

        server = LiveServer(self.host, self.port, self.name, logger=_logger())
        server.latest = {}
        server.set_listener(_Wanted())
        server.start()
        opened = asyncio.ensure_future(server.wait_opened())
        await asyncio.wait({opened, server._task}, return_when=asyncio.FIRST_COMPLETED)
        if not opened.done():
            opened.cancel()
            raise _open_error(server._task.exception(), self.host, self.port)
        sockets = opened.result().sockets or []
        if sockets:
            self.port = sockets[0].getsockname()[1]      # the one chosen for --port 0
        return server

    async def _main(self) -> None:
        try:
            server = await self._open()
        except ViewError as exc:
            self._error = exc
            return
        self._loop, self._server = asyncio.get_running_loop(), server
        self._queue, self._stop = asyncio.Queue(QUEUE_MAX), asyncio.Event()
        for ch in self.channels:
            cid = self._ids[ch["topic"]] = await server.add_channel(ch)
            if is_latched(ch["topic"]):
                self._latched.add(cid)
        self._ready.set()
        sender = asyncio.ensure_future(self._send_loop())
        await self._stop.wait()
        sender.cancel()
        server.close()
        await server.wait_closed()

    async def _send_loop(self) -> None:
        while True:
            cid, t, data = await self._queue.get()
            if cid not in self._wanted:
                continue
            try:
                await self._server.send_message(cid, t, data)
                self.forwarded += 1
            except Exception:                   # noqa: BLE001 - logged; the other clients go on
                _logger().exception("sending a message on channel %s failed", cid)

    def _put(self, cid: int, t: int, data: bytes) -> None:
        """(loop thread) Keep a latched sample; queue it for the subscribed clients."""
        if cid in self._latched:
            self._server.latest[cid] = (t, data)
        if cid not in self._wanted:
            return
        try:
            self._queue.put_nowait((cid, t, data))
        except asyncio.QueueFull:
            self.dropped += 1

    def callback(self, topic: str):
        """A raw subscription's callback: hands the CDR bytes and the receive time to the loop."""
        cid = self._ids[topic]

        def on_bytes(data) -> None:
            self.received[topic] += 1
            try:
                self._loop.call_soon_threadsafe(self._put, cid, time.time_ns(), bytes(data))
            except RuntimeError:                  # the loop is closed: stopping
                pass
        return on_bytes

    def stop(self, timeout: float = 5.0) -> None:
        if self._loop is not None and self._thread.is_alive():
            try:
                self._loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:
                pass
        if self._thread.is_alive():
            self._thread.join(timeout)

    def stats(self) -> dict:
        return {"received": dict(self.received), "forwarded": self.forwarded, "dropped": self.dropped}


# ---------------------------------------------------------------------------------------------
# The runner

def run_view(specs, host: str = "127.0.0.1", port: int = 8765, backend: str = "auto",
             domain_id: int | None = None, duration: float | None = None, log=print) -> dict:
    """Serve `specs` [(topic, type)] until SIGINT/SIGTERM or `duration` s; returns the stats."""
    from hybrid_team_control.transport import create_node
    from hybrid_team_control.transport.node import shutdown
    bridge = Bridge(specs, host, port).start()
    node = None
    try:
        node = create_node("foxglove_bridge", backend=backend, domain_id=domain_id, args=["foxglove_bridge"])
        for ch in bridge.channels:
            topic = ch["topic"]
            node.create_subscription(ch["schemaName"], topic, bridge.callback(topic), reader_qos(topic), raw=True)
        log(f"READY foxglove_bridge ws://{host}:{bridge.port} ({len(bridge.channels)} topics, {node.backend})")
        log(f"[view] open {app_url(host, bridge.port)}")
        end = None if duration is None else time.monotonic() + float(duration)
        while node.ok() and (end is None or time.monotonic() < end):
            node.spin_once(0.05)
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            node.destroy()
        bridge.stop()
        shutdown()
    stats = bridge.stats()
    log("foxglove_bridge: " + json.dumps(stats, sort_keys=True))
    return stats


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hybrid-team view", description="\n\n".join(__doc__.split("\n\n")[:3]),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--host", default="127.0.0.1", help="address to listen on [127.0.0.1]")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (0: any free one) [8765]")
    p.add_argument("--scenario", help="scenario YAML: serve its agents' visualization and state topics")
    p.add_argument("--topics", nargs="+", metavar="TOPIC",
                   help="serve exactly these instead (topic, or topic:pkg/msg/Type for one of unknown type)")
    p.add_argument("--backend", default="auto", choices=["auto", "rclpy", "dds"])
    p.add_argument("--domain-id", type=int, help="DDS domain (default $ROS_DOMAIN_ID)")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    return p


def main(argv=None) -> int:
    from hybrid_team_control.transport import BackendUnavailable
    ns = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    if not 0 <= ns.port <= 65535:
        print(f"hybrid-team view: error: --port {ns.port}: expected 0-65535", file=sys.stderr)
        return 2
    try:
        specs = [parse_topic(s) for s in ns.topics] if ns.topics else default_topics(ns.scenario)
        run_view(specs, ns.host, ns.port, backend=ns.backend, domain_id=ns.domain_id, duration=ns.duration,
                 log=lambda text: print(text, flush=True))
    except (ViewError, BackendUnavailable) as exc:
        print(f"hybrid-team view: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:                 # foxglove-websocket missing (or a backend)
        print(f"hybrid-team view: error: {exc} (pip install -r requirements.lock)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:                  # Ctrl-C before the node was up
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
