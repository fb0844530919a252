"""Per-team topics (processes.topics: per_team): /team<i>/states, injected, commands, diagnostics
carry arrays of the per-agent messages. Recording them (topic types, the recorder node's topic
selection) and loading them: `load_run` explodes the arrays, so a per-team recording gives the same
RunData as the equivalent per-agent one, with both decoders, column-wise or message by message."""
import threading
from types import SimpleNamespace

import numpy as np
import pytest

from hybrid_team_sim.recording import bag, codec_decoder
from hybrid_team_sim.recording.bag import load_run
from hybrid_team_sim.recording.mcap_writer import BagWriter
from hybrid_team_sim.recording.recorder import (TEAM_TOPIC_TYPES, run_topics, team_topic_kind,
                                                team_topics, topic_type)
from hybrid_team_sim.nodes import recorder as recorder_node

from test_bag_loader import assert_same
from test_recording import SCENARIO, T0

STEPS = 50
DT_NS = 10_000_000
TEAMS = {1: ["team1/leader", "team1/follower1", "team1/follower2"],
         2: ["team2/leader", "team2/follower1", "team2/follower2"]}
AGENTS = [a for ids in TEAMS.values() for a in ids]
ARRAY = {"state": ("states", "hybrid_team_msgs/msg/AgentStateArray"),
         "injected": ("injected", "hybrid_team_msgs/msg/InjectedTermsArray"),
         "command": ("commands", "hybrid_team_msgs/msg/AgentCommandArray"),
         "diagnostics": ("diagnostics", "hybrid_team_msgs/msg/ControllerDiagnosticsArray")}
PER_AGENT_TYPE = {"state": "hybrid_team_msgs/msg/AgentState",
                  "injected": "hybrid_team_msgs/msg/InjectedTerms",
                  "command": "hybrid_team_msgs/msg/AgentCommand",
                  "diagnostics": "hybrid_team_msgs/msg/ControllerDiagnostics"}


def stamp(k):
    ns = k * DT_NS
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def hdr(k):
    return {"stamp": stamp(k), "frame_id": "world"}


def dims(aid):
    """(state n, torque nu, error state ne) of an agent: leader 6/2/15, follower 27/12/36."""
    return (6, 2, 15) if aid.endswith("leader") else (27, 12, 36)


def _messages(rng):
    """The content of the synthetic run: [(log_time, kind, team, process, [element dicts])] per
    array message (the per-agent file writes every element on its own topic at the same log time).
    Team 1's commands and diagnostics come from two controller processes per step (leader +
    follower1, and follower2); step 20 has no array from the second process, step 30 a command
    array of the first process with the leader only, step 35 a diagnostics array in another
    element order. Diagnostics come one step late, in blocks with steps out of order."""
    out = []
    team_of = {a: i for i, ids in TEAMS.items() for a in ids}
    for k in range(STEPS):
        t = T0 + k * DT_NS
        for i, ids in TEAMS.items():
            states, inj = [], []
            for a in ids:
                n, nu, ne = dims(a)
                states.append({"header": hdr(k), "agent_id": a, "team": i, "index": ids.index(a),
                               "role": 0 if ids.index(a) == 0 else 1, "step": k,
                               "state": rng.normal(size=n)})
                inj.append({"header": hdr(k), "agent_id": a, "step": k,
                            "disturbance": rng.normal(size=n) * 0.01, "coupling": rng.normal(size=n)})
            out.append((t + 100 + i, "state", i, 0, states))
            out.append((t + 200 + i, "injected", i, 0, inj))
        procs = [(1, 0, ["team1/leader", "team1/follower1"]), (1, 1, ["team1/follower2"]),
                 (2, 0, TEAMS[2])]
        for i, proc, ids in procs:
            if k == 20 and (i, proc) == (1, 1):
                continue
            cmd_ids = ["team1/leader"] if k == 30 and (i, proc) == (1, 0) else ids
            cmds = [{"header": hdr(k), "agent_id": a, "step": k, "torque": rng.normal(size=dims(a)[1])}
                    for a in cmd_ids]
            out.append((t + 2_000_000 + 10 * i + proc, "command", i, proc, cmds))
            dk = k - 1 if k % 5 else k + 1              # steps out of order in pairs
            if 0 <= dk < STEPS:
                diag_ids = list(reversed(ids)) if k == 35 else ids
                diags = []
                for a in diag_ids:
                    n, nu, ne = dims(a)
                    diags.append({
                        "header": hdr(dk), "agent_id": a, "step": dk,
                        "tracking_error": rng.normal(size=n), "position_error": float(rng.random()),
                        "reference_state": rng.normal(size=9), "error_state": rng.normal(size=ne),
                        "feedback": rng.normal(size=nu), "compute_time_us": float(rng.random() * 50),
                        "compute_cpu_us": float(rng.random() * 40), "dropped_inputs": int(k // 10),
                        "lost_inputs": 0, "stale_reference_steps": int(k % 3 == 0 and team_of[a] == 2)})
                out.append((t + 3_000_000 + 10 * i + proc, "diagnostics", i, proc, diags))
    return out


def _write(path, msgs, per_team: bool, chunk_size=8 * 1024):
    """The run as a per-agent file (every element on /<agent_id>/<kind> at its array's log time)
    or a per-team file (the arrays on /team<i>/<states|injected|commands|diagnostics>), with the
    same /clock, /formation/reference and scenario metadata."""
    w = BagWriter(path, chunk_size=chunk_size, flush_interval_s=None)
    w.add_scenario(SCENARIO)
    for topic, typ in (run_topics(teams=sorted(TEAMS)) if per_team else run_topics(AGENTS)):
        w.add_topic(topic, typ)
    rows = []                                         # (log time, order, topic, message)
    for k in range(STEPS):
        t = T0 + k * DT_NS
        rows.append((t, len(rows), "/clock", {"clock": stamp(k)}))
        if k % 10 == 0:
            rows.append((t + 10, len(rows), "/formation/reference", {
                "header": hdr(k), "r01": np.arange(9.0) + k,
                "offsets": [{"agent_id": a, "offset": np.full(9, j + k / 10)} for j, a in enumerate(AGENTS)]}))
    for t, kind, i, _, els in msgs:
        if per_team:
            field, _ = ARRAY[kind]
            rows.append((t, len(rows), f"/team{i}/{field}", {"header": hdr(int(els[0]["step"])), field: els}))
        else:
            rows += [(t, len(rows) + j, f"/{el['agent_id']}/{kind}", el) for j, el in enumerate(els)]
    for t, _, topic, msg in sorted(rows, key=lambda r: (r[0], r[1])):
        w.write(topic, msg, t)
    w.close()
    return w


def same_run(a, b):
    """Equal RunData apart from the file (path) and the per-topic message counts."""
    assert_same(a.agents, b.agents, "agents")
    for name in ("reference_t", "r01", "offsets", "clock", "metadata", "truncated", "dropped"):
        assert_same(getattr(a, name), getattr(b, name), name)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("team_topics")
    msgs = _messages(np.random.default_rng(7))
    _write(d / "per_agent.mcap", msgs, per_team=False)
    _write(d / "per_team.mcap", msgs, per_team=True)
    return d / "per_agent.mcap", d / "per_team.mcap", msgs


@pytest.fixture()
def tables(monkeypatch):
    """Which kind of table each per-agent channel / element position got."""
    seen = []
    orig_table, orig_explode = bag._table, bag._explode

    def spy_table(codec, datas, decode_all):
        tab = orig_table(codec, datas, decode_all)
        seen.append(type(tab).__name__)
        return tab

    def spy_explode(dec, cid, t, orders, datas, field, out):
        before = {aid: len(v) for aid, v in out.items()}
        orig_explode(dec, cid, t, orders, datas, field, out)
        for aid, v in out.items():
            seen.extend(f"team:{type(x[0]).__name__}" for x in v[before.get(aid, 0):])
    monkeypatch.setattr(bag, "_table", spy_table)
    monkeypatch.setattr(bag, "_explode", spy_explode)
    return seen


# ------------------------------------------------------------------------------------------
# Topic names and types
# ------------------------------------------------------------------------------------------
def test_topic_type_and_team_topics():
    assert team_topics([1, 3]) == [
        ("/team1/states", "hybrid_team_msgs/msg/AgentStateArray"),
        ("/team1/injected", "hybrid_team_msgs/msg/InjectedTermsArray"),
        ("/team1/commands", "hybrid_team_msgs/msg/AgentCommandArray"),
        ("/team1/diagnostics", "hybrid_team_msgs/msg/ControllerDiagnosticsArray"),
        ("/team3/states", "hybrid_team_msgs/msg/AgentStateArray"),
        ("/team3/injected", "hybrid_team_msgs/msg/InjectedTermsArray"),
        ("/team3/commands", "hybrid_team_msgs/msg/AgentCommandArray"),
        ("/team3/diagnostics", "hybrid_team_msgs/msg/ControllerDiagnosticsArray")]
    assert team_topics([]) == []
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError):
            team_topics([bad])
    for topic, typ in team_topics([2, 12]):
        assert topic_type(topic) == typ
    # the per-team names that look like per-agent ones get the array types
    assert topic_type("/team1/diagnostics") == "hybrid_team_msgs/msg/ControllerDiagnosticsArray"
    assert topic_type("/team1/injected") == "hybrid_team_msgs/msg/InjectedTermsArray"
    # per-agent and global topics unchanged, other names unknown
    assert topic_type("/team1/leader/state") == "hybrid_team_msgs/msg/AgentState"
    assert topic_type("/team1/follower2/diagnostics") == "hybrid_team_msgs/msg/ControllerDiagnostics"
    assert topic_type("/team1/leader/injected") == "hybrid_team_msgs/msg/InjectedTerms"
    assert topic_type("/clock") == "rosgraph_msgs/msg/Clock"
    assert topic_type("/formation/reference") == "hybrid_team_msgs/msg/FormationReference"
    for other in ("/teamx/states", "/x/team1/states", "/team1/states/extra"):
        assert topic_type(other) is None, other
    assert team_topic_kind("/team2/commands") == (2, "commands", "command")
    assert team_topic_kind("/team2/leader/command") is None
    assert run_topics(["team1/leader"], teams=[2])[-4:] == team_topics([2])
    assert run_topics(["team1/leader"]) == run_topics(["team1/leader"], teams=())
    # the types exist as .msg files and their array field is named like the topic
    from hybrid_team_control.transport import msg_defs
    for suffix, typ in TEAM_TOPIC_TYPES.items():
        fields = [f.name for f in msg_defs.load(typ).fields]
        assert fields == ["header", suffix], typ


# ------------------------------------------------------------------------------------------
# load_run: per-team == per-agent
# ------------------------------------------------------------------------------------------
def test_per_team_run_loads_like_the_per_agent_run(files, tables):
    per_agent, per_team, msgs = files
    ref = load_run(per_agent)
    assert set(tables) == {"_ColTable"}
    tables.clear()
    runs = {"per_agent rosbags": load_run(per_agent, decoder="rosbags"),
            "per_team codec": load_run(per_team),
            "per_team rosbags": load_run(per_team, decoder="rosbags")}
    # column-wise for the regular arrays, message by message for the odd ones out (steps 20/30/35)
    assert "team:_ColTable" in tables and "team:_ObjTable" in tables
    for name, run in runs.items():
        same_run(ref, run)
    assert list(ref.agents) == AGENTS and ref.dropped == {}
    # what the synthetic run holds, per agent
    for aid in AGENTS:
        a = ref.agents[aid]
        n, nu, ne = dims(aid)
        assert a.state.shape == (STEPS, n) and a.disturbance.shape == (STEPS, n)
        assert a.role == ("leader" if aid.endswith("leader") else "follower")
        assert a.team == int(aid[4]) and a.index == TEAMS[a.team].index(aid)
        n_cmd = STEPS - (aid == "team1/follower2") - (aid == "team1/follower1")
        assert a.torque.shape == (n_cmd, nu)
        assert np.all(np.diff(a.diag_step) >= 0) and a.error_state.shape[1] == ne
        want = [el["state"] for _, kind, _, _, els in msgs if kind == "state" for el in els
                if el["agent_id"] == aid]
        np.testing.assert_array_equal(a.state, np.array(want))
    np.testing.assert_array_equal(ref.agents["team1/follower2"].command_step,
                                  [k for k in range(STEPS) if k != 20])
    # message counts: the topics of each file
    team_counts = runs["per_team codec"].message_counts
    assert team_counts == runs["per_team rosbags"].message_counts
    assert team_counts["/team1/commands"] == 2 * STEPS - 1 and team_counts["/team2/states"] == STEPS
    assert not any(t.endswith("/state") for t in team_counts)
    assert ref.message_counts["/team1/follower1/command"] == STEPS - 1


def test_per_team_message_by_message_path_too(files, monkeypatch, tables):
    per_agent, per_team, _ = files

    def no_columns(*a, **k):
        raise ValueError("disabled")
    monkeypatch.setattr(codec_decoder, "_Columns", no_columns)
    same_run(load_run(per_agent, decoder="rosbags"), load_run(per_team))
    assert "team:_ColTable" not in tables and "team:_ObjTable" in tables


def test_truncated_per_team_file_loads_like_rosbags(files, tmp_path):
    from mcap.reader import make_reader
    _, per_team, _ = files
    with open(per_team, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    c = chunks[len(chunks) // 2]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(per_team.read_bytes()[:c.chunk_start_offset + c.chunk_length // 2])
    fast, ref = load_run(cut), load_run(cut, decoder="rosbags")
    assert fast.truncated and 0 < len(fast.agents["team2/follower2"].state_step) < STEPS
    assert_same(fast, ref)


def test_rosbags_library_reads_the_per_team_file(files):
    from rosbags.highlevel import AnyReader
    _, per_team, msgs = files
    with AnyReader([per_team]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in conns.items() if t.startswith("/team")} == dict(team_topics([1, 2]))
        conn = conns["/team2/states"]
        _, _, raw = next(iter(reader.messages(connections=[conn])))
        arr = reader.deserialize(raw, conn.msgtype)
        assert reader.typestore.serialize_cdr(arr, conn.msgtype) == raw    # our CDR, byte for byte
        cmd_conn = conns["/team1/commands"]
        cmds = [reader.deserialize(r, cmd_conn.msgtype) for _, _, r in reader.messages(connections=[cmd_conn])]
    assert [s.agent_id for s in arr.states] == TEAMS[2]
    assert arr.header.stamp.sec == 0 and arr.states[1].role == 1 and arr.states[1].index == 1
    want = next(els for _, kind, i, _, els in msgs if kind == "state" and i == 2)
    for s, w in zip(arr.states, want):
        np.testing.assert_array_equal(s.state, w["state"])
        assert s.state.shape == (dims(s.agent_id)[0],)
    assert [[c.agent_id for c in m.commands] for m in cmds[:2]] == [
        ["team1/leader", "team1/follower1"], ["team1/follower2"]]
    assert len(cmds) == 2 * STEPS - 1


def test_unknown_agent_ids_in_arrays_are_handled_like_unknown_agent_topics(tmp_path):
    """An element for an agent id outside the team naming ("observer") or of another team: an
    agent of its own, as a per-agent topic /<that id>/<kind> gives it; the same in both decoders."""
    pa, pt = tmp_path / "a.mcap", tmp_path / "t.mcap"
    wa = BagWriter(pa, flush_interval_s=None)
    wt = BagWriter(pt, flush_interval_s=None)
    ids = ["team1/leader", "observer", "team9/follower4"]
    for a in ids:
        wa.add_topic(f"/{a}/state", PER_AGENT_TYPE["state"])
        wa.add_topic(f"/{a}/command", PER_AGENT_TYPE["command"])
    wt.add_topic("/team1/states", ARRAY["state"][1])
    wt.add_topic("/team1/commands", ARRAY["command"][1])
    for k in range(12):
        t = T0 + k * DT_NS
        els = [{"header": hdr(k), "agent_id": a, "team": 1, "index": j, "role": min(j, 1), "step": k,
                "state": np.full(6 if j == 0 else 27, k + j / 10)} for j, a in enumerate(ids)
               if a != "observer" or k % 3 == 0]
        cmds = [{"header": hdr(k), "agent_id": a, "step": k, "torque": np.full(2, k * 1.0)} for a in ids[:2]]
        for el in els:
            wa.write(f"/{el['agent_id']}/state", el, t)
        for el in cmds:
            wa.write(f"/{el['agent_id']}/command", el, t + 5)
        wt.write("/team1/states", {"header": hdr(k), "states": els}, t)
        wt.write("/team1/commands", {"header": hdr(k), "commands": cmds}, t + 5)
    wa.close()
    wt.close()
    ref = load_run(pa)
    for run in (load_run(pa, decoder="rosbags"), load_run(pt), load_run(pt, decoder="rosbags")):
        same_run(ref, run)
    assert set(ref.agents) == set(ids)
    assert ref.agents["observer"].state.shape == (4, 27)
    assert ref.agents["observer"].team == 1 and ref.agents["observer"].index == 1


# ------------------------------------------------------------------------------------------
# Recorder node: what it records in per_team mode
# ------------------------------------------------------------------------------------------
def _scenario_file(tmp_path, topics_mode=None):
    from pathlib import Path
    text = (Path(__file__).parent / "data" / "scenario_small.yaml").read_text()
    if topics_mode is not None:
        text += f"processes:\n  topics: {topics_mode}\n"
    path = tmp_path / f"scenario_{topics_mode}.yaml"
    path.write_text(text)
    return path


def test_recorder_selects_team_topics_in_per_team_mode(tmp_path):
    from hybrid_team_control.runtime.scenario import load_scenario
    glob = [("/clock", "rosgraph_msgs/msg/Clock"),
            ("/formation/reference", "hybrid_team_msgs/msg/FormationReference")]
    sc_team = load_scenario(_scenario_file(tmp_path, "per_team"), check_gain_files=False)
    assert recorder_node.select_topics(scenario=sc_team) == glob + team_topics([1, 2])
    for mode in (None, "per_agent"):
        sc = load_scenario(_scenario_file(tmp_path, mode), check_gain_files=False)
        assert recorder_node.select_topics(scenario=sc) == run_topics(sc.agent_ids)
    # any object with the Scenario's per_team_topics, agents and agent_ids
    fake = SimpleNamespace(per_team_topics=False, agents=[SimpleNamespace(team=2), SimpleNamespace(team=1)],
                           agent_ids=["team1/leader"])
    assert recorder_node.select_topics(scenario=fake) == run_topics(["team1/leader"])
    fake.per_team_topics = True
    assert recorder_node.select_topics(scenario=fake) == glob + team_topics([1, 2])
    # explicit --teams (ints or the strings of a ROS parameter), with --agents / --topics
    assert recorder_node.select_topics(teams=[2]) == glob + team_topics([2])
    assert recorder_node.select_topics(teams=["1", "2"], scenario=None) == glob + team_topics([1, 2])
    assert recorder_node.select_topics(agents=["team1/leader"], teams=[1], topics=["/team1/states", "/x:std_msgs/msg/Header"]) \
        == run_topics(["team1/leader"]) + team_topics([1]) + [("/x", "std_msgs/msg/Header")]
    assert recorder_node.select_topics(topics=["/team3/diagnostics"]) == \
        glob + [("/team3/diagnostics", "hybrid_team_msgs/msg/ControllerDiagnosticsArray")]
    with pytest.raises(ValueError, match="nothing to record"):
        recorder_node.select_topics()
    assert recorder_node.build_parser().parse_args(["-o", "x", "--teams", "1", "2"]).teams == [1, 2]


class _Sub:
    def __init__(self, topic, cb):
        self.topic, self.cb, self.matched = topic, cb, 0

    def matched_count(self):
        return self.matched


class _Node:
    """Delivers raw CDR to the recorder's subscriptions: every topic gets a publisher (READY),
    then one message per topic per spin for `rounds` spins, then nothing (spin_once returns the
    callbacks run, as the nodes' does)."""

    def __init__(self, payload: dict, rounds: int):
        self.subs, self.payload, self.rounds, self.spins = {}, payload, rounds, 0
        self.done = threading.Event()

    def create_subscription(self, typ, topic, cb, qos, raw=False):
        assert raw
        self.subs[topic] = _Sub(topic, cb)
        return self.subs[topic]

    def spin_once(self, timeout):
        self.spins += 1
        if self.spins == 1:
            for s in self.subs.values():
                s.matched = 1
            return 0
        if self.spins - 1 > self.rounds:      # all delivered: nothing more arrives (the drain ends)
            return 0
        for topic, make in self.payload.items():
            self.subs[topic].cb(make(self.spins - 2))
        if self.spins - 1 >= self.rounds:
            self.done.set()
        return len(self.payload)

    def destroy(self):
        pass

    def ok(self):
        return True


def test_recorder_node_records_the_team_arrays_of_a_per_team_scenario(tmp_path, capsys):
    from hybrid_team_sim.recording.mcap_writer import serialize_cdr
    path = _scenario_file(tmp_path, "per_team")

    def states(team):
        def make(k):
            ids = TEAMS[team]
            return serialize_cdr(ARRAY["state"][1], {"header": hdr(k), "states": [
                {"header": hdr(k), "agent_id": a, "team": team, "index": j, "role": min(j, 1), "step": k,
                 "state": np.full(dims(a)[0], k + j / 10)} for j, a in enumerate(ids)]})
        return make

    def commands(team):
        def make(k):
            return serialize_cdr(ARRAY["command"][1], {"header": hdr(k), "commands": [
                {"header": hdr(k), "agent_id": a, "step": k, "torque": np.full(dims(a)[1], -k * 1.0)}
                for a in TEAMS[team]]})
        return make
    payload = {"/team1/states": states(1), "/team2/states": states(2), "/team1/commands": commands(1)}
    node = _Node(payload, rounds=8)
    out = tmp_path / "rec.mcap"
    summary = recorder_node.run_recorder(out, scenario=str(path), node=node, stop=node.done,
                                         log=lambda s: None)
    assert summary["ok"], summary["error"]
    assert set(node.subs) == {t for t, _ in recorder_node.select_topics(teams=[1, 2])}
    assert capsys.readouterr().out.count("READY recorder") == 1
    assert summary["written"]["/team1/states"] == 8 and summary["total_failed"] == 0
    for decoder in bag.DECODERS:
        run = load_run(out, decoder=decoder)
        assert list(run.agents) == AGENTS
        assert run.metadata["hybrid_team"]["scenario_yaml"] == path.read_text()
        np.testing.assert_array_equal(run.agents["team2/follower2"].state_step, np.arange(8))
        assert run.agents["team2/follower2"].state.shape == (8, 27)
        assert run.agents["team1/follower1"].torque.shape == (8, 12)
        assert run.agents["team2/leader"].torque.shape == (0, 0)
