"""Transport round trip: AgentState (27 floats) out, AgentCommand (12 floats) back, between two OS
processes over our node wrapper (the state -> command leg of the lock-step loop).

    .venv/bin/python bench/transport.py [--rounds 2000] [--backend dds] [--domain N] [--codec-only]
                                        [--periods 0 0.01]

First the codec section: us per message to encode and decode AgentState, AgentCommand and
ControllerDiagnostics with cyclonedds's IdlStruct serialize/deserialize and with the generated
codec of transport/cdr.py that the DDS backend uses (same bytes, checked), and their ratio; then,
where rclpy imports, rosidl's own path (build the message, rclpy.serialization) against the codec
that the rclpy backend puts on the wire instead.

The echo process is this script with --echo. Both use ROS 2 default QoS (reliable, keep-last 10)
and ROS_LOCALHOST_ONLY=1 unless ROS_LOCALHOST_ONLY / ROS_AUTOMATIC_DISCOVERY_RANGE are set.
Reports median and p99 of the round trip and of publish() alone, back to back (period 0) and
with one round per control period (0.01 s: both processes idle between rounds, as in a loop paced
at 100 Hz). Target: p99 <= 1 ms.
"""
from __future__ import annotations

import argparse
import os
import random
import statistics
import subprocess
import sys
import time
import timeit

from hybrid_team_control.transport import STATE, create_node

STATE_T, COMMAND_T = "hybrid_team_msgs/msg/AgentState", "hybrid_team_msgs/msg/AgentCommand"


DIAG_T = "hybrid_team_msgs/msg/ControllerDiagnostics"
CODEC_SAMPLES = {                      # the sizes of a follower's messages
    STATE_T: dict(agent_id="team1/follower1", team=1, index=1, role=1, step=1234,
                  state=[0.1 * i for i in range(27)]),
    COMMAND_T: dict(agent_id="team1/follower1", step=1234, torque=[0.1 * i for i in range(12)]),
    DIAG_T: dict(agent_id="team1/follower1", step=1234, tracking_error=[0.1 * i for i in range(27)],
                 position_error=0.05, reference_state=[0.2 * i for i in range(27)],
                 error_state=[0.3 * i for i in range(27)], feedback=[0.4 * i for i in range(12)],
                 compute_time_us=321.0, dropped_inputs=1, lost_inputs=2, stale_reference_steps=3),
}


def codec_section(number: int = 5000, repeat: int = 5) -> None:
    """cyclonedds IdlStruct serialize/deserialize vs the generated codec, us per message (best of
    `repeat` runs of `number` calls)."""
    from hybrid_team_control.transport import cdr, idl

    def us(fn):
        return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6

    print(f"codec, us per message (best of {repeat} x {number}):")
    print(f"  {'message':<22}{'bytes':>6}  {'encode: cyclonedds':>18} {'cdr.py':>7} {'ratio':>6}"
          f"  {'decode: cyclonedds':>18} {'cdr.py':>7} {'ratio':>6}")
    for type_name, values in CODEC_SAMPLES.items():
        I, c = idl.message_type(type_name), cdr.codec(type_name)
        values = dict(values, header={"stamp": {"sec": 12, "nanosec": 345678901}, "frame_id": "world"})
        ref, light = idl.from_dict(type_name, values), idl.from_dict(type_name, values, cdr.message_class)
        data = ref.serialize()
        assert c.encode(light) == data and c.encode(c.decode(data)) == data       # same bytes
        ser, enc = us(ref.serialize), us(lambda: c.encode(light))
        des, dec = us(lambda: I.deserialize(data)), us(lambda: c.decode(data))
        print(f"  {type_name.split('/')[-1]:<22}{len(data):>6}  {ser:>18.2f} {enc:>7.2f} {ser / enc:>5.1f}x"
              f"  {des:>18.2f} {dec:>7.2f} {des / dec:>5.1f}x")
    print(f"  (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    try:
        from rclpy.serialization import deserialize_message, serialize_message
    except ImportError:
        print("  (rclpy is not importable here: no rosidl comparison)")
        return
    print("rosidl (rclpy.serialization, what plain rclpy does per message: build the rosidl message from "
          "the values, serialize; deserialize, values back as a numpy array) vs the generated codec "
          "(the rclpy backend's data path, N32), us per message:")
    print(f"  {'message':<22}  {'build+encode: rosidl':>20} {'cdr.py':>7} {'ratio':>6}"
          f"  {'decode: rosidl':>14} {'cdr.py':>7} {'ratio':>6}")
    import numpy as np
    for type_name, values in CODEC_SAMPLES.items():
        c, R, L = cdr.codec(type_name), idl.rosidl_message_type(type_name), cdr.message_class(type_name)
        arrays = {k: np.asarray(v, dtype=float) for k, v in values.items() if isinstance(v, list)}
        scalars = {k: v for k, v in values.items() if not isinstance(v, list)}
        data = c.encode(L(**scalars, **arrays))
        first = next(iter(arrays))
        ros_enc = us(lambda: serialize_message(R(**scalars, **{k: a.tolist() for k, a in arrays.items()})))
        our_enc = us(lambda: c.encode(L(**scalars, **arrays), True))
        ros_dec = us(lambda: np.asarray(getattr(deserialize_message(data, R), first)))
        our_dec = us(lambda: getattr(c.decode(data), first))
        print(f"  {type_name.split('/')[-1]:<22}  {ros_enc:>20.2f} {our_enc:>7.2f} {ros_enc / our_enc:>5.1f}x"
              f"  {ros_dec:>14.2f} {our_dec:>7.2f} {ros_dec / our_dec:>5.1f}x")


def echo(backend: str) -> None:
    node = create_node("bench_echo", "/bench", backend=backend, args=[])
    Command = node.message_type(COMMAND_T)
    pub = node.create_publisher(COMMAND_T, "command", STATE)
    cmd = Command(agent_id="team1/follower1", torque=[0.0] * 12)

    def on_state(msg):
        cmd.step = msg.step
        cmd.header.stamp = msg.header.stamp
        cmd.torque = [x * 0.5 for x in msg.state[:12]]
        pub.publish(cmd)

    node.create_subscription(STATE_T, "state", on_state, STATE)
    deadline = time.monotonic() + 300          # the parent terminates us; this is a safety net
    while time.monotonic() < deadline:
        node.spin_once(0.5)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: random 150..229)")
    ap.add_argument("--codec-only", action="store_true", help="only the codec section")
    ap.add_argument("--codec-number", type=int, default=5000, help="calls per codec timing run")
    ap.add_argument("--periods", type=float, nargs="+", default=[0.0, 0.01],
                    help="seconds from one round's start to the next, each run in turn [0 0.01]")
    ap.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.echo:
        echo(a.backend)
        return 0
    codec_section(a.codec_number)
    if a.codec_only:
        return 0

    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(a.domain if a.domain is not None else random.randint(1, 100)))
    if "ROS_AUTOMATIC_DISCOVERY_RANGE" not in env:
        env.setdefault("ROS_LOCALHOST_ONLY", "1")
    os.environ.update(env)
    t0 = time.monotonic()
    child = subprocess.Popen([sys.executable, __file__, "--echo", "--backend", a.backend], env=env)
    try:
        node = create_node("bench_ping", "/bench", backend=a.backend, args=[])
        State = node.message_type(STATE_T)
        pub = node.create_publisher(STATE_T, "state", STATE)
        got = []
        sub = node.create_subscription(COMMAND_T, "command", lambda m: got.append(m.step), STATE)
        if not node.wait_for(lambda: pub.matched_count() and sub.matched_count(), 20.0):
            print("echo process not matched within 20 s", file=sys.stderr)
            return 1
        print(f"backend {node.backend}, domain {node.domain_id}: echo matched "
              f"{time.monotonic() - t0:.2f} s after its launch")
        msg = State(agent_id="team1/follower1", team=1, index=1, role=State.ROLE_FOLLOWER,
                    state=[0.1 * i for i in range(27)])
        msg.header.frame_id = "world"
        for period in a.periods:
            rtt, pub_us = [], []
            for step in range(a.warmup + a.rounds):
                msg.step = step
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(step * 10_000_000, 1_000_000_000)
                t = time.perf_counter_ns()
                pub.publish(msg)
                tp = time.perf_counter_ns()
                end = time.monotonic() + 2.0
                while (not got or got[-1] != step) and time.monotonic() < end:
                    node.spin_once(0.1)
                if not got or got[-1] != step:
                    print(f"step {step}: no answer within 2 s", file=sys.stderr)
                    return 1
                if step >= a.warmup:
                    rtt.append((time.perf_counter_ns() - t) / 1e3)
                    pub_us.append((tp - t) / 1e3)
                rest = period - (time.perf_counter_ns() - t) / 1e9
                if rest > 0:
                    time.sleep(rest)
            rtt.sort()
            p99 = rtt[int(0.99 * (len(rtt) - 1))]
            pace = "back to back" if period <= 0 else f"one per {period * 1e3:g} ms"
            print(f"round trip AgentState(27) -> AgentCommand(12), {a.rounds} rounds {pace}: "
                  f"median {statistics.median(rtt):.0f} us, p99 {p99:.0f} us, max {rtt[-1]:.0f} us "
                  f"(target p99 <= 1000 us: {'met' if p99 <= 1000 else 'NOT met'})")
            print(f"  publish() alone: median {statistics.median(pub_us):.0f} us; load average "
                  f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (other load inflates p99)")
        node.destroy()
        return 0
    finally:
        child.terminate()
        try:
            child.wait(5)
        except subprocess.TimeoutExpired:
            child.kill()


if __name__ == "__main__":
    sys.exit(main())
