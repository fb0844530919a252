"""One node set per ROS domain (issue 16 item 5, NOTES N35): a second node set started on a domain
where one runs is refused by its simulator, naming the cause, before its lock-step starts (its
controllers would otherwise answer the first set's states); the running set notices the foreign
/clock publisher and reports it in its summary, and finishes its run."""
import threading
import time
from pathlib import Path

import pytest
import yaml

from hybrid_team_control.runtime.scenario import load_scenario
from hybrid_team_sim.launcher import Launch, node_environment
from conftest import BACKENDS, fresh_domain_id

SMALL = Path("tests/data/scenario_small.yaml")
pytestmark = pytest.mark.slow


def _scenario(tmp_path, name, duration):
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["gains"]["dir"] = str(Path("design/gains").resolve())
    cfg["duration"] = duration
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


# (a native DDS set, then an rclpy simulator: not reliably detected, N35 - discovery, as in N31)
@pytest.mark.parametrize("first, second", [("dds", "dds"), ("rclpy", "dds")])
def test_a_second_node_set_on_the_same_domain_is_refused(tmp_path, first, second):
    domain = fresh_domain_id()
    a_file = _scenario(tmp_path, "a", 600.0)
    A = Launch(load_scenario(a_file), str(a_file), None, env=node_environment(True, domain, first), log=lambda m: None)
    out = {}
    th = threading.Thread(target=lambda: out.update(A.run()))
    th.start()
    try:
        end = time.monotonic() + 180
        while not any(line.startswith("plant_simulator: t =") for line in list(A.procs[0].lines)):
            assert th.is_alive() and time.monotonic() < end, "the first set did not start"
            time.sleep(0.2)
        b_file = _scenario(tmp_path, "b", 5.0)
        logs = []
        B = Launch(load_scenario(b_file), str(b_file), None, env=node_environment(True, domain, second), log=logs.append)
        with pytest.raises(RuntimeError, match="died before the start"):
            B.run()
        sim = [(name, code) for name, code in B.died if name.startswith("plant_simulator")]
        assert sim == [("plant_simulator", 4)], B.died
        text = "\n".join(logs)
        assert "another node set is running on this ROS domain" in text, text
        time.sleep(1.0)                      # the running set probes every 0.5 s
    finally:
        A.request_stop()
        th.join(120)
    assert not th.is_alive()
    assert out["interrupted"] and out["signal"] == "request_stop"
    assert out["summary"] is not None, out["output_tails"]
    assert out["summary"]["foreign_clock_publishers"] >= 1
