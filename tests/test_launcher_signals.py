"""`hybrid-team launch` stopped by a signal, as timeout(1), systemd, `docker stop` and CI runners stop
it: SIGTERM and SIGHUP, like SIGINT, stop every node of the set (none is left behind with parent 1)
and the recording is closed (a complete MCAP, readable by rosbags)."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from conftest import fresh_domain_id

SMALL = Path("tests/data/scenario_small.yaml")
pytestmark = pytest.mark.slow


def _node_pids(marker: str) -> list:
    """Processes whose command line names `marker` (the run's own scenario file)."""
    out = subprocess.run(["pgrep", "-f", marker], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


@pytest.mark.parametrize("sig, backend", [(signal.SIGTERM, "dds"), (signal.SIGTERM, "rclpy"),
                                          (signal.SIGHUP, "dds")], ids=["SIGTERM-dds", "SIGTERM-rclpy", "SIGHUP-dds"])
def test_a_signal_to_the_launcher_stops_every_node_and_closes_the_recording(tmp_path, sig, backend):
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["gains"]["dir"] = str(Path("design/gains").resolve())
    cfg["duration"] = 300.0                     # far longer than the test: it must be stopped
    scen = tmp_path / "long_run.yaml"
    scen.write_text(yaml.safe_dump(cfg, sort_keys=False))
    bag = tmp_path / "stopped.mcap"
    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain_id()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    env.pop("ROS_LOCALHOST_ONLY", None)
    launcher = subprocess.Popen([sys.executable, "-m", "hybrid_team_sim.cli", "launch", str(scen), "--record", str(bag),
                                 "--backend", backend], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, start_new_session=True)
    lines = []
    try:
        t0 = time.monotonic()
        for line in launcher.stdout:            # until the run is going (the first progress line)
            lines.append(line)
            if "plant_simulator: t =" in line:
                break
            assert time.monotonic() - t0 < 240, "".join(lines)
        marker = str(tmp_path)                  # every node's command line names the run's files
        assert len(_node_pids(marker)) >= 9, "".join(lines)
        launcher.send_signal(sig)               # the launcher only, not its process group
        rest, _ = launcher.communicate(timeout=60)
        lines.append(rest)
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
    text = "".join(lines)
    name = signal.Signals(sig).name
    assert f"interrupted ({name}); stopping all nodes" in text, text[-3000:]
    assert launcher.returncode == 128 + sig                 # non-zero, the shell's convention
    assert f"hybrid-team launch: stopped by {name} at step" in text
    deadline = time.monotonic() + 10
    while _node_pids(str(tmp_path)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _node_pids(str(tmp_path)) == [], "nodes left running after the launcher stopped"
    from rosbags.highlevel import AnyReader

    from hybrid_team_sim.recording.bag import bag_info
    assert not bag_info(bag).truncated                     # closed, not cut
    with AnyReader([bag]) as reader:
        n = sum(1 for c, _, _ in reader.messages() if c.topic == "/team1/leader/state")
    assert n > 10
