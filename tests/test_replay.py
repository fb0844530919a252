"""Replay over DDS: a `replay` process republishes a recorded MCAP; a raw Cyclone DDS subscriber in
this test (not our node wrapper) and a `recorder` process receive the same messages, in order, at
the recorded timing.

Tolerance: each message's arrival time, after removing the common start offset (median), is within
±20 ms of its recorded log-time offset at rate 1 (noisy 2-core machine); /clock carries the
recorded time within ±30 ms of the wall offset; the recorder process's receive times (log times of
its re-recording) follow the recorded ones within ±40 ms (a second process's scheduling adds to
the jitter).
"""
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

cyclonedds = pytest.importorskip("cyclonedds")

from hybrid_team_control.transport import idl, msg_defs  # noqa: E402
from hybrid_team_control.transport.node import discovery_config  # noqa: E402
from hybrid_team_sim.recording.bag import bag_info, iter_messages, load_run  # noqa: E402
from hybrid_team_sim.recording.mcap_writer import BagWriter  # noqa: E402
from conftest import BACKENDS, fresh_domain_id  # noqa: E402

T0 = 1_700_000_000_000_000_000
# timing bounds on an idle machine; each is widened by the scheduling delay measured on the machine
# around the run (`_scheduling_delay`), so that a loaded machine widens them instead of failing them
TOL_S = 0.020
CLOCK_TOL_S = 0.030
RECORDER_TOL_S = 0.040        # receive times in a second Python process (its own scheduling)


def _scheduling_delay(duration_s: float = 0.3) -> float:
    """The 99th percentile of how late a 1 ms sleep wakes up in this process now [s]: what the
    machine's load adds to any wall-clock timing measured here."""
    late, end = [], time.monotonic() + duration_s
    while time.monotonic() < end:
        t0 = time.monotonic()
        time.sleep(0.001)
        late.append(time.monotonic() - t0 - 0.001)
    return float(np.percentile(late, 99))
LO_ONLY = '<CycloneDDS><Domain><General><Interfaces><NetworkInterface name="lo"/></Interfaces></General></Domain></CycloneDDS>'
TOPICS = {"/team1/leader/state": "hybrid_team_msgs/msg/AgentState",
          "/team1/leader/command": "hybrid_team_msgs/msg/AgentCommand",
          "/formation/reference": "hybrid_team_msgs/msg/FormationReference",
          "/clock": "rosgraph_msgs/msg/Clock"}


def _stamp(ns):
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _write_recording(path):
    """~1.2 s: state every 20 ms, command 5 ms after it, a 150 ms gap, a burst, two references,
    and a recorded /clock (left out by --clock)."""
    w = BagWriter(path)
    for t, typ in TOPICS.items():
        w.add_topic(t, typ)
    times, k = [], 0
    t = 0
    while t < 1_200_000_000:
        times.append(t)
        t += 20_000_000 if not 400_000_000 <= t < 550_000_000 else 150_000_000
    times += [700_000_000 + i * 2_000_000 for i in range(1, 5)]         # a burst
    for t in sorted(times):
        hdr = {"stamp": _stamp(t), "frame_id": "world"}
        w.write("/clock", {"clock": _stamp(t)}, T0 + t)
        w.write("/team1/leader/state", {"header": hdr, "agent_id": "team1/leader", "team": 1,
                                        "index": 0, "role": 0, "step": k,
                                        "state": np.arange(6.0) + k}, T0 + t + 1000)
        w.write("/team1/leader/command", {"header": hdr, "agent_id": "team1/leader", "step": k,
                                          "torque": [0.5 * k, -0.5 * k]}, T0 + t + 5_000_000)
        if k in (0, 30):
            w.write("/formation/reference", {"header": hdr, "r01": np.full(9, float(k)), "offsets": [
                {"agent_id": "team1/leader", "offset": np.zeros(9) + k}]}, T0 + t + 2000)
        k += 1
    w.close()


@pytest.fixture(params=BACKENDS)
def dds_env(monkeypatch, request):
    """The replay and recorder processes on each backend in turn; the test's own reader is a raw
    Cyclone participant either way (an independent observer of what went on the wire)."""
    env = {"ROS_LOCALHOST_ONLY": "1", "ROS_DOMAIN_ID": str(fresh_domain_id()),
           "CYCLONEDDS_URI": LO_ONLY, "HYBRID_TEAM_BACKEND": request.param}
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    return {**os.environ, **env}


class RawSubscriber:
    """Plain cyclonedds readers on the rmw_cyclonedds_cpp names; arrival time stamped in the
    listener (Cyclone's receive thread)."""

    def __init__(self, domain_id):
        from cyclonedds.core import Listener, Qos, Policy
        from cyclonedds.domain import Domain, DomainParticipant
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic
        from cyclonedds.util import duration
        cfg = discovery_config()
        self.domain = Domain(domain_id, cfg) if cfg else None
        self.dp = DomainParticipant(domain_id)
        self.got, self.lock, self.readers, self.topics = [], threading.Lock(), [], []
        for topic, typ in TOPICS.items():
            cls = idl.message_type(typ)
            policies = [Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepAll,
                        Policy.DataRepresentation(use_cdrv0_representation=True)]
            if topic == "/formation/reference":
                policies.append(Policy.Durability.TransientLocal)
            tp = Topic(self.dp, msg_defs.dds_topic_name(topic), cls)
            listener = Listener(on_data_available=lambda r, topic=topic: self._on_data(r, topic))
            self.topics.append(tp)
            self.readers.append(DataReader(self.dp, tp, Qos(*policies), listener=listener))

    def _on_data(self, reader, topic):
        now = time.monotonic()
        for s in reader.take(N=100):
            info = getattr(s, "sample_info", None)
            if info is not None and info.valid_data:
                with self.lock:
                    self.got.append((now, topic, s))

    def close(self):
        for r in self.readers:
            r.__del__()
        self.dp.__del__()


def _plain(v):
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_plain(x) for x in v]
    return v.item() if hasattr(v, "item") else v


def _replay_with_recorder(bag, rec_out, dds_env, delay):
    """Replay `bag` (with --clock) to the test's raw subscriber and a `recorder` process writing
    rec_out; SIGTERM the recorder afterwards.  Returns (replay result, recorder, its output, the
    scheduling delay measured before and after the replay)."""
    recorder = subprocess.Popen(
        [sys.executable, "-m", "hybrid_team_sim.nodes.recorder", "--output", str(rec_out),
         "--agents", "team1/leader"], env=dds_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)
    try:
        replay = subprocess.run(
            [sys.executable, "-m", "hybrid_team_sim.nodes.replay", str(bag), "--clock",
             "--wait-matched", "15", "--min-subscribers", "2", "--delay", "0.3"],
            env=dds_env, capture_output=True, text=True, timeout=40)
        assert replay.returncode == 0, replay.stdout + replay.stderr
        assert "warning" not in replay.stdout, replay.stdout
        time.sleep(0.3)
        delay = max(delay, _scheduling_delay())
    finally:
        recorder.send_signal(signal.SIGTERM)
        try:
            rec_text, _ = recorder.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            recorder.kill()
            rec_text, _ = recorder.communicate()
    return replay, recorder, rec_text, delay


def _check_order_and_timing(data, recorded, delay, slack):
    """Arrival order and timing of the received messages against the recorded log times; returns
    (arrival times in recorded order, recorded offsets [s], timing deviations [s])."""
    # per topic (one writer each) the order is exact; across topics (DDS orders per writer only)
    # wherever log times are more than twice the timing tolerance apart
    pos = {}
    for i, (_, tp, s) in enumerate(data):
        key = (tp, int(getattr(s, "step", -1)), int(s.header.stamp.nanosec), int(s.header.stamp.sec))
        pos[key] = i
    keyed = [((tp, int(m.get("step", -1)), m["header"]["stamp"]["nanosec"], m["header"]["stamp"]["sec"]), t)
             for tp, _, t, m in recorded]
    arrival = np.array([got_t for got_t, _, _ in data])
    a = np.array([arrival[pos[k]] for k, _ in keyed])
    logs = np.array([t for _, t in keyed], dtype=np.int64)
    topics = np.array([k[0] for k, _ in keyed])
    order = np.array([pos[k] for k, _ in keyed])           # the subscriber's receive order
    for i in range(len(logs)):
        same = (logs > logs[i]) & (topics == topics[i])
        assert np.all(order[same] > order[i]), f"message {i} arrived after a later one of its topic"
        later = logs > logs[i] + 2e9 * (TOL_S + slack)
        assert np.all(a[later] > a[i]), f"message {i} arrived after a later one"
    # timing: recorded offsets within ±TOL after removing the common start offset
    offsets = (logs - logs.min()) / 1e9
    dev = (a - a.min()) - offsets
    dev -= np.median(dev)
    assert np.max(np.abs(dev)) <= TOL_S + slack, \
        f"timing deviation up to {np.max(np.abs(dev)) * 1e3:.1f} ms (scheduling delay {delay * 1e3:.1f} ms)"
    return a, offsets, dev


def _check_clock(clocks, a, offsets, slack):
    """/clock: the recorded time at each wall offset (up to a common offset); returns the deviations
    of the ticks between the first and the last [s]."""
    assert len(clocks) >= 30                       # 40 Hz over ~1.2 s
    cl = np.array([(s.clock.sec * 1_000_000_000 + s.clock.nanosec - T0) / 1e9 for _, _, s in clocks])
    assert np.all(np.diff(cl) >= 0) and cl[0] == 0.0 and cl[-1] == pytest.approx(offsets.max(), abs=0.01)
    cdev = cl - (np.array([t for t, _, _ in clocks]) - a.min())
    cdev -= np.median(cdev[1:-1])                  # first/last: published at start/end, not on a tick
    assert np.max(np.abs(cdev[1:-1])) <= CLOCK_TOL_S + slack
    return cdev[1:-1]


def _check_rerecording(recorder, rec_text, rec_out, recorded, clocks, slack):
    """The recorder process closed cleanly on SIGTERM and holds the same messages at the same timing."""
    assert recorder.returncode == 0, rec_text
    assert not bag_info(rec_out).truncated
    run = load_run(rec_out)
    assert run.message_counts["/team1/leader/state"] == sum(tp == "/team1/leader/state" for tp, *_ in recorded)
    assert run.message_counts["/team1/leader/command"] == sum(tp == "/team1/leader/command" for tp, *_ in recorded)
    assert run.message_counts["/formation/reference"] == 2
    assert run.message_counts["/clock"] == len(clocks)
    np.testing.assert_array_equal(run.agents["team1/leader"].state_step,
                                  [m["step"] for tp, _, _, m in recorded if tp == "/team1/leader/state"])
    rlogs = np.array([t for tp, _, t, _ in iter_messages(rec_out, topics=["/team1/leader/state"])])
    want = np.array([t for tp, _, t, _ in recorded if tp == "/team1/leader/state"])
    rdev = (rlogs - rlogs[0] - (want - want[0])) / 1e9
    assert np.max(np.abs(rdev - np.median(rdev))) <= RECORDER_TOL_S + slack
    assert "written" in rec_text and "received" in rec_text


def test_replay_publishes_recorded_messages_at_recorded_timing(tmp_path, dds_env):
    bag = tmp_path / "recorded.mcap"
    _write_recording(bag)
    recorded = [m for m in iter_messages(bag) if m[0] != "/clock"]
    delay = _scheduling_delay()
    domain_id = int(dds_env["ROS_DOMAIN_ID"])
    sub = RawSubscriber(domain_id)
    rec_out = tmp_path / "rerecorded.mcap"
    try:
        replay, recorder, rec_text, delay = _replay_with_recorder(bag, rec_out, dds_env, delay)
    finally:
        sub.close()
    with sub.lock:
        got = list(sub.got)
    data = [g for g in got if g[1] != "/clock"]
    clocks = [g for g in got if g[1] == "/clock"]

    # the same messages, per topic in order and with the same content
    assert len(data) == len(recorded), (len(data), len(recorded), replay.stdout)
    for topic in TOPICS:
        if topic == "/clock":
            continue
        want = [_plain(m) for tp, _, _, m in recorded if tp == topic]
        have = [_plain(idl.to_dict(s)) for _, tp, s in data if tp == topic]
        assert have == want, topic
    slack = 3 * delay                              # the machine's load now (0 on an idle one)
    a, offsets, dev = _check_order_and_timing(data, recorded, delay, slack)
    cdev = _check_clock(clocks, a, offsets, slack)
    print(f"max message timing deviation {np.max(np.abs(dev)) * 1e3:.1f} ms, "
          f"/clock {np.max(np.abs(cdev)) * 1e3:.1f} ms")
    _check_rerecording(recorder, rec_text, rec_out, recorded, clocks, slack)
