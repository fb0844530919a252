"""The two backends on one domain under every ROS 2 discovery setting (issue 13): the native Cyclone
DDS nodes and the rclpy nodes (rmw_fastrtps_cpp, the Jazzy default, from the PyPI wheels) exchange
AgentState in both directions, each side in its own process with the same ROS_* variables, and so
does a bare Cyclone participant configured exactly as rmw_cyclonedds_cpp configures its domain
(tests/interop_peer.py; rmw_cyclonedds_cpp itself is not installable here).

SUBNET and static-peer runs are confined to the loopback interface (CYCLONEDDS_URI and a Fast DDS
profile, tests/data/fastdds_loopback.xml), so that no discovery traffic leaves this host; the
LOCALHOST and ROS_LOCALHOST_ONLY runs are unconfined (that is what they are for).
"""
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import fresh_domain_id

HERE = Path(__file__).resolve().parent
PEER = str(HERE / "interop_peer.py")
LOOPBACK = {
    "CYCLONEDDS_URI": '<CycloneDDS><Domain><General><Interfaces><NetworkInterface name="lo" multicast="true"/>'
                      "</Interfaces></General></Domain></CycloneDDS>",
    "FASTRTPS_DEFAULT_PROFILES_FILE": str(HERE / "data" / "fastdds_loopback.xml"),
}
SETTINGS = {
    "ROS_LOCALHOST_ONLY=1": {"ROS_LOCALHOST_ONLY": "1"},
    "LOCALHOST": {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"},
    "SUBNET": {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", **LOOPBACK},
    "default (unset)": dict(LOOPBACK),
    "ROS_STATIC_PEERS": {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": "127.0.0.1", **LOOPBACK},
    "LOCALHOST + ROS_STATIC_PEERS": {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_STATIC_PEERS": "127.0.0.1"},
}
pytestmark = pytest.mark.slow


def _env(setting: dict) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("ROS_LOCALHOST_ONLY", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS",
                        "CYCLONEDDS_URI", "FASTRTPS_DEFAULT_PROFILES_FILE", "HYBRID_TEAM_BACKEND")}
    env.update(setting)
    env["ROS_DOMAIN_ID"] = str(fresh_domain_id())
    return env


def _exchange(pub: str, sub: str, env: dict, wait: float = 25.0, extra_publishers: int = 0):
    """Start `extra_publishers` idle native participants first (so that the publisher's participant
    index is not among the first few), then the publisher, then the subscriber; returns the
    subscriber's (count, agent_id)."""
    procs = [subprocess.Popen([sys.executable, PEER, "idle", "dds", str(wait + 15)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for _ in range(extra_publishers)]
    if procs:
        time.sleep(2.0)
    procs.append(subprocess.Popen([sys.executable, PEER, "pub", pub, str(wait + 10)], env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
    try:
        out = subprocess.run([sys.executable, PEER, "sub", sub, str(wait)], env=env, capture_output=True,
                             text=True, timeout=wait + 30)
    finally:
        for p in procs:
            p.kill()
            p.wait()
    line = [x for x in out.stdout.splitlines() if x.startswith("GOT ")]
    assert line, (out.stdout, out.stderr)
    _, n, first, last, who = line[-1].split()
    return int(n), who


PAIRS = [("dds", "rclpy"), ("rclpy", "dds"), ("dds", "rmw_cyclonedds"), ("rmw_cyclonedds", "dds")]


@pytest.mark.parametrize("setting", list(SETTINGS))
@pytest.mark.parametrize("pub,sub", PAIRS, ids=[f"{p}->{s}" for p, s in PAIRS])
def test_backends_exchange_state_under_every_discovery_setting(setting, pub, sub):
    n, who = _exchange(pub, sub, _env(SETTINGS[setting]))
    assert n >= 5 and who == f"peer/{pub}", (setting, pub, sub, n)


@pytest.mark.parametrize("pub,sub", [("dds", "rclpy"), ("rclpy", "dds")])
def test_discovery_off_isolates_processes_on_both_backends(pub, sub):
    # OFF: no discovery beyond the process (rmw semantics) on both sides: nothing arrives
    n, _ = _exchange(pub, sub, _env({"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"}), wait=6.0)
    assert n == 0


def test_a_late_rclpy_node_finds_native_participants_beyond_the_first_indices():
    """LOCALHOST: Fast DDS probes only the first participant indices of its localhost peer; with
    seven native participants already up, the publisher's index is beyond them and it is found
    only because the native nodes re-announce every second (N31), not after Cyclone's 30 s."""
    t0 = time.monotonic()
    n, who = _exchange("dds", "rclpy", _env({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}),
                       wait=12.0, extra_publishers=6)
    assert n >= 5 and who == "peer/dds"
    assert time.monotonic() - t0 < 40
