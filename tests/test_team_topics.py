"""processes.topics: per_team (NOTES N27): the reduced scenario launched as separate processes with
the agents' messages batched in one array per team and step gives bit-for-bit the same closed loop
as one topic per agent; the recording is read with rosbags (not our reader) and with load_run;
a malformed element of a state array is dropped and counted, the rest of the array is used."""
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from hybrid_team_sim.launcher import launch
from hybrid_team_sim.recording.bag import load_run
from conftest import fresh_domain_id

SMALL = Path("tests/data/scenario_small.yaml")
pytestmark = pytest.mark.slow

LEAF = {"states": "state", "commands": "command", "diagnostics": "diagnostics", "injected": "injected"}


def _scenario(tmp_path, name, topics, duration=2.0, agents_per_process=2, **processes) -> Path:
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["gains"]["dir"] = str(Path("design/gains").resolve())
    cfg["duration"] = duration
    cfg["processes"] = {"topics": topics, "agents_per_process": agents_per_process, **processes}
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


def _per_agent_view(path: Path) -> dict:
    """'/<agent>/<kind>' -> [message], array elements exploded here with rosbags' own decoding."""
    out = {}
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            m = reader.deserialize(raw, conn.msgtype)
            parts = conn.topic.strip("/").split("/")
            if conn.msgtype.endswith("Array"):
                for el in getattr(m, parts[1]):
                    out.setdefault(f"/{el.agent_id}/{LEAF[parts[1]]}", []).append(el)
            else:
                out.setdefault(conn.topic, []).append(m)
    return out


@pytest.fixture(scope="module")
def both_runs(tmp_path_factory, module_backend):
    d = tmp_path_factory.mktemp("team_topics")
    out = {}
    for topics in ("per_agent", "per_team"):
        bag = d / f"{topics}.mcap"
        res = launch(_scenario(d, topics, topics), record=str(bag), domain_id=fresh_domain_id(),
                     localhost=True, log=lambda m: None, backend=module_backend)
        out[topics] = (res, bag, _per_agent_view(bag))
    return out



def test_both_recordings_are_complete(both_runs):
    """What the comparisons below read is every sample published (launcher's check, N35/N38)."""
    for topics, (res, _, _) in both_runs.items():
        assert res["recording"]["complete"], (topics, res["recording"])

def test_per_team_topics_are_arrays_on_the_wire(both_runs):
    _, bag, _ = both_runs["per_team"]
    with AnyReader([bag]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
    for i in (1, 2):
        assert topics[f"/team{i}/states"] == "hybrid_team_msgs/msg/AgentStateArray"
        assert topics[f"/team{i}/commands"] == "hybrid_team_msgs/msg/AgentCommandArray"
        assert topics[f"/team{i}/diagnostics"] == "hybrid_team_msgs/msg/ControllerDiagnosticsArray"
        assert topics[f"/team{i}/injected"] == "hybrid_team_msgs/msg/InjectedTermsArray"
    assert not any(t.endswith("/state") or t.endswith("/command") for t in topics)


def test_per_team_run_is_the_per_agent_run_bit_for_bit(both_runs):
    (ra, _, a), (rt, _, t) = both_runs["per_agent"], both_runs["per_team"]
    for res in (ra, rt):
        s = res["summary"]
        assert s["completed"] and res["died"] == [] and sum(s["misses"].values()) == 0
    assert rt["summary"]["topics"] == "per_team" and rt["summary"]["foreign_commands"] == 0
    n = ra["summary"]["steps"]
    agents = sorted({k.strip("/").rsplit("/", 1)[0] for k in a if k.endswith("/state")})
    assert len(agents) == 6
    for ag in agents:
        sa, st = a[f"/{ag}/state"], t[f"/{ag}/state"]
        assert [m.step for m in st] == list(range(n + 1))
        assert all(np.array_equal(x.state, y.state) for x, y in zip(sa, st)), ag        # identical loop
        ca = {m.step: m.torque for m in a[f"/{ag}/command"]}
        ct = {m.step: m.torque for m in t[f"/{ag}/command"]}
        assert ca.keys() == ct.keys() >= set(range(n))
        assert all(np.array_equal(ca[k], ct[k]) for k in ca), ag
        for view in (a, t):     # diagnostics and ground truth of every step (the recorder was matched first)
            assert {m.step for m in view[f"/{ag}/diagnostics"]} >= set(range(n)), ag
            assert [m.step for m in view[f"/{ag}/injected"]] == list(range(n)), ag


def test_load_run_reads_both_recordings_alike(both_runs):
    runs = {k: load_run(v[1]) for k, v in both_runs.items()}
    a, t = runs["per_agent"], runs["per_team"]
    assert a.agents.keys() == t.agents.keys()
    for aid in a.agents:
        x, y = a.agents[aid], t.agents[aid]
        assert np.array_equal(x.state, y.state) and np.array_equal(x.state_t, y.state_t), aid
        assert np.array_equal(x.torque, y.torque), aid
        assert np.array_equal(x.position_error, y.position_error), aid


def test_per_team_simulators_with_per_team_topics_agree_with_one_simulator(both_runs, tmp_path):
    """Two simulator processes (one per team) exchange the leaders' states on the leaders' own
    topics while the teams' messages are batched."""
    bag = tmp_path / "split.mcap"
    res = launch(_scenario(tmp_path, "split", "per_team", simulators="per_team"), record=str(bag),
                 domain_id=fresh_domain_id(), localhost=True, log=lambda m: None, backend=both_runs["per_agent"][0]["backend"])
    s = res["summary"]
    assert s["completed"] and res["died"] == [] and len(s["per_simulator"]) == 2
    assert sum(s["misses"].values()) == 0 and s["external_state_misses"] == 0
    split, one = _per_agent_view(bag), both_runs["per_agent"][2]
    for topic, msgs in one.items():
        if topic.endswith("/state"):
            a, b = {m.step: m.state for m in msgs}, {m.step: m.state for m in split[topic]}
            assert a.keys() == b.keys(), topic
            worst = max(np.abs(np.asarray(a[k]) - np.asarray(b[k])).max() for k in a)
            assert worst < 1e-9, (topic, worst)      # the tolerance of the per_agent split test


def test_node_set_groups_teams_per_simulator_and_counts_state_readers(tmp_path):
    from hybrid_team_sim.node_set import node_set, simulator_groups, state_readers
    from hybrid_team_control.runtime.scenario import load_scenario
    sc = load_scenario(_scenario(tmp_path, "g", "per_team", agents_per_process=2, simulators="per_team",
                                 teams_per_simulator=2))
    assert simulator_groups(sc) == [[1, 2]]
    # agents (t1L t1F1) (t1F2 t2L) (t2F1 t2F2): team 1 in 2 controller processes, team 2 in 2
    assert state_readers(sc, record=False) == "1=2,2=2" and state_readers(sc, record=True) == "1=3,2=3"
    names = [n.name for n in node_set(sc, "s.yaml", record="r.mcap")]
    assert names[0] == "plant_simulator_teams1_2" and "recorder" in names
    rec = next(n for n in node_set(sc, "s.yaml", record="r.mcap") if n.name == "recorder")
    assert rec.parameters["teams"] == "1,2" and "agents" not in rec.parameters
    one = load_scenario(_scenario(tmp_path, "h", "per_agent", simulators="per_team"))
    assert simulator_groups(one) == [[1], [2]] and state_readers(one, record=True) == "2"
    from hybrid_team_sim.nodes.plant_simulator import _readers      # what the simulator parses
    assert _readers("2") == 2 and _readers("1=3,2=3") == {1: 3, 2: 3}
    with pytest.raises(ValueError, match="--expected-readers '1=x'"):
        _readers("1=x")


def test_a_malformed_array_element_is_dropped_and_counted_the_others_are_used(tmp_path, backend):
    from hybrid_team_control.runtime.messages import Factory
    from hybrid_team_control.transport.node import create_node, shutdown

    dom = fresh_domain_id()
    bag = tmp_path / "bad.mcap"
    result = {}
    sc = _scenario(tmp_path, "bad", "per_team", duration=4.0, agents_per_process=3)
    th = threading.Thread(target=lambda: result.update(launch(sc, record=str(bag), domain_id=dom, localhost=True,
                                                              log=lambda m: None, backend=backend)))
    th.start()
    node = create_node("injector", domain_id=dom)
    f = Factory(node)
    Array = node.message_type("hybrid_team_msgs/msg/AgentStateArray")
    pub = node.create_publisher("hybrid_team_msgs/msg/AgentStateArray", "/team1/states")
    seen, run = [], []
    node.create_subscription("rosgraph_msgs/msg/Clock", "/clock", lambda m: seen.append(m.clock.sec))
    node.create_subscription("hybrid_team_msgs/msg/AgentStateArray", "/team1/states",
                             lambda m: run.extend(int(s.run_id) for s in m.states))
    assert node.wait_for(lambda: seen and seen[-1] >= 1 and run, 120.0)      # the run is going (t >= 1 s)
    rid = run[-1]                           # malformed elements of this run (N40: another's are foreign)
    bad = [f.State(header=f.header(1.0), run_id=rid, agent_id="team1/follower1", team=1, index=1, role=1,
                   step=10 ** 6, state=[float("nan")] * 27),
           f.State(header=f.header(1.0), run_id=rid, agent_id="team1/follower2", team=1, index=2, role=1,
                   step=10 ** 6, state=[0.0] * 5)]
    pub.publish(Array(header=f.header(1.0), states=bad))
    th.join(120)
    node.destroy()
    shutdown()
    assert result["summary"]["completed"] and result["died"] == []
    assert sum(result["summary"]["misses"].values()) == 0
    view = _per_agent_view(bag)
    for aid in ("team1/follower1", "team1/follower2"):
        diag = view[f"/{aid}/diagnostics"]
        assert diag[-1].dropped_inputs >= 1, aid                     # each bad element counted
        assert diag[-1].step >= 399, aid                             # and it kept controlling
    assert view["/team1/leader/diagnostics"][-1].dropped_inputs == 0  # the rest of the team unaffected


def test_inbox_and_outbox_batch_per_team_and_pass_per_agent_messages_through():
    """runtime.agent_topics without DDS (a recording fake node): per_team, the Outbox collects one
    array per team until flush (stamped like its last element); the Inbox hands each element of a
    team's array to the per-agent callback, counting elements of agents not hosted here or on the
    wrong team's topic as foreign, then after_batch once; per_agent both pass messages through."""
    from types import SimpleNamespace as NS
    from hybrid_team_control.runtime.agent_topics import Inbox, Outbox, team_of, topic_of

    class FakeNode:
        backend = "fake"

        def __init__(self):
            self.pubs, self.subs = {}, {}

        def message_type(self, type_name):
            return lambda **kw: NS(type=type_name, **kw)

        def create_publisher(self, type_name, topic, qos):
            sent = []
            self.pubs[topic] = sent
            return NS(publish=sent.append, matched_count=lambda: 1)

        def create_subscription(self, type_name, topic, callback, qos):
            self.subs[topic] = callback
            return NS(matched_count=lambda: 1)

    node = FakeNode()
    ids = ["team1/leader", "team1/follower1", "team2/follower1"]
    out = Outbox(node, "command", ids, True, None)
    assert sorted(node.pubs) == ["/team1/commands", "/team2/commands"]
    for k, aid in enumerate(ids):
        out.put(aid, NS(agent_id=aid, header=f"h{k}"))
    assert not any(node.pubs.values()) and out.flush() == 2 and out.flush() == 0
    (a1,), (a2,) = node.pubs["/team1/commands"], node.pubs["/team2/commands"]
    assert [m.agent_id for m in a1.commands] == ids[:2] and a1.header == "h1" and a2.header == "h2"
    got, batches = [], []
    inbox = Inbox(node, "state", ["team1/follower1", "team2/follower1"], True, None,
                  lambda aid, m: got.append((aid, m.step)), after_batch=lambda: batches.append(len(got)))
    node.subs["/team1/states"](NS(states=[NS(agent_id="team1/leader", step=3), NS(agent_id="team1/follower1", step=3),
                                          NS(agent_id="team2/follower1", step=3)]))   # the last on the wrong topic
    assert got == [("team1/follower1", 3)] and batches == [1] and inbox.foreign == 2
    flat = Outbox(node, "command", ["team1/leader"], False, None)
    flat.put("team1/leader", NS(agent_id="team1/leader"))
    assert len(node.pubs["/team1/leader/command"]) == 1 and flat.flush() == 0
    assert team_of("team12/follower3") == 12 and topic_of("diagnostics", "team2/leader", True) == "/team2/diagnostics"
    with pytest.raises(ValueError, match="team<i>"):
        team_of("robot7")
