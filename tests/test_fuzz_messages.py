"""Generated messages into the nodes' logic (issue 16 item 4, N40): AgentState into the
controllers, AgentCommand into the simulator, FormationReference into the controllers — any
agent id, step, stamp, run id and content (NaN, Inf, wrong sizes, huge values). Each is used,
dropped and counted (malformed), or dropped and counted (another run); none raises, and the
lock-step goes on to complete its next steps on the in-memory bus."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

sys.path.insert(0, str(Path(__file__).parent))

RUN = 77
floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 1e308, -1e308, 5e-324]))
vectors = st.one_of(st.lists(floats, max_size=30), st.integers(0, 30).map(lambda n: [0.1] * n))
agent_ids = st.one_of(st.sampled_from(["team1/leader", "team1/follower1", "team2/follower2", "team9/leader"]),
                      st.text(max_size=12))
stamps = st.tuples(st.integers(-2 ** 31, 2 ** 31 - 1), st.integers(0, 2 ** 32 - 1))
runs = st.sampled_from([0, RUN, RUN + 1, 2 ** 32 - 1])
steps = st.one_of(st.integers(0, 40), st.integers(0, 2 ** 64 - 1))


@pytest.fixture(scope="module")
def node_set(tmp_path_factory):
    from test_lockstep_protocol import NodeSet, _scenario
    sc = _scenario(tmp_path_factory.mktemp("fuzz"), processes={"agents_per_process": 3})
    ns = NodeSet(sc, 10 ** 6, run_id=RUN)
    ns.run(3)
    return ns


def _time(f, sec, nsec):
    return f.Time(sec=sec, nanosec=nsec)


@settings(max_examples=300, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(kind=st.sampled_from(["state", "command", "reference"]), aid=agent_ids, step=steps, stamp=stamps,
       run=runs, vec=vectors, offsets=st.lists(st.tuples(agent_ids, vectors), max_size=3))
def test_generated_messages_are_used_or_dropped_and_counted_never_raised(node_set, kind, aid, step, stamp, run,
                                                                          vec, offsets):
    from hybrid_team_control.runtime.messages import Factory
    ns = node_set
    f = Factory(ns.host.node)
    header = f.Header(stamp=_time(f, *stamp), frame_id="world")
    hosts = ns.hosts
    before = (ns.host.run.foreign, sum(ns.host.dropped.values()),
              [(h.run.foreign, sum(c.dropped for c in h.ctrl.values())) for h in hosts])
    target = "team1/leader"
    if kind == "state":
        msg = f.State(header=header, run_id=run, agent_id=aid, team=1, index=0, role=0, step=step, state=vec)
        h = next(h for h in hosts if target in h.ctrl)
        h.state_in._on_one(target, msg)                          # as the subscription delivers it
        if h.pending:
            h.retry()
    elif kind == "command":
        msg = f.Command(header=header, run_id=run, agent_id=aid, step=step, torque=vec)
        ns.host.cmd_in._on_one(target, msg)
    else:
        msg = f.Ref(header=header, run_id=run, r01=vec,
                    offsets=[f.Offset(agent_id=a, offset=v) for a, v in offsets])
        for h in hosts:
            h.on_reference(msg)
    after = (ns.host.run.foreign, sum(ns.host.dropped.values()),
             [(h.run.foreign, sum(c.dropped for c in h.ctrl.values())) for h in hosts])
    (sf0, sd0, h0), (sf1, sd1, h1) = before, after
    i = next(k for k, h in enumerate(hosts) if target in h.ctrl)
    ok_vec = len(vec) == {"state": 6, "command": 2}.get(kind, 9) and all(math.isfinite(x) for x in vec)
    if kind == "state":                                      # the controller of team1/leader
        if run != RUN:
            assert h1[i][0] == h0[i][0] + 1 and h1[i][1] == h0[i][1]          # another run's
        elif aid != target or not ok_vec:
            assert h1[i][1] == h0[i][1] + 1 and h1[i][0] == h0[i][0]          # malformed
    elif kind == "command":                                  # the simulator
        if run != RUN:
            assert (sf1, sd1) == (sf0 + 1, sd0)
        elif aid != target or not ok_vec:
            assert (sf1, sd1) == (sf0, sd0 + 1)
    elif run not in (0, RUN):                                # every controller: another run's reference
        assert all(b[0] == a[0] + 1 for a, b in zip(h0, h1))
    ns.run(1)                                                # the lock-step goes on
    assert ns.sim.k >= 4
    assert all(math.isfinite(float(x)) for a in ns.sim.agents if a.agent_id not in ns.sim.failed
               for x in np.asarray(ns.sim.X[a.agent_id]))
