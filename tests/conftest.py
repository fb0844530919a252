"""Fixtures shared by the test modules."""
import os
import random

import pytest

from hybrid_team_control.transport import node as node_mod

# DDS domain ids 1-100: their RTPS ports (7400 + 250 d + ...) stay below Linux's ephemeral port
# range (32768-60999), where an outgoing socket of anything else on the host could hold one (ids
# 101-214 fall inside it); 0 is the default every other ROS 2 program on the host uses
def _pool():
    """Domain ids 1-100 (RTPS ports below Linux's ephemeral range), or $HYBRID_TEAM_TEST_DOMAINS
    ("LO-HI") for a second session on the same host (e.g. experiments beside a CI run)."""
    spec = os.environ.get("HYBRID_TEAM_TEST_DOMAINS", "1-100")
    try:
        lo, hi = (int(x) for x in spec.split("-"))
        assert 0 <= lo <= hi <= 232
    except (ValueError, AssertionError):
        raise RuntimeError(f"HYBRID_TEAM_TEST_DOMAINS={spec!r}: expected LO-HI within 0-232") from None
    return range(lo, hi + 1)


_POOL = _pool()
_DOMAIN_IDS = random.sample(_POOL, len(_POOL))
_DRAWN = [0]


def fresh_domain_id() -> int:
    """A DDS domain id (of _POOL: 1-100) that no earlier test of this session used, in random order (so
    that two sessions on one host are unlikely to meet); the cycle starts again only after all of them
    (the session summary says how many were drawn). Reusing one within a session can fail: a test's
    raw cyclonedds participant that the garbage collector has not yet deleted keeps its domain alive
    in this process, and the domain cannot then be created again with the localhost-only settings
    (DDS_RETCODE_PRECONDITION_NOT_MET)."""
    did = _DOMAIN_IDS.pop(0)
    _DOMAIN_IDS.append(did)
    _DRAWN[0] += 1
    return did


# every process this session starts inherits this mark (the leftover check below counts only those)
os.environ["HYBRID_TEAM_TEST_SESSION"] = f"{os.getpid()}-{random.random()}"
_SESSION_MARK = ("HYBRID_TEAM_TEST_SESSION=" + os.environ["HYBRID_TEAM_TEST_SESSION"]).encode()


def _ours(pid: str) -> bool:
    try:
        with open(f"/proc/{pid}/environ", "rb") as fh:
            return _SESSION_MARK in fh.read().split(b"\0")
    except OSError:
        return False


def pytest_terminal_summary(terminalreporter):
    """How many domain ids the session drew, and node processes it left running (there should be
    none: a leftover node on a reused domain would talk to a later test's node set)."""
    import subprocess
    n = _DRAWN[0]
    terminalreporter.write_line(f"DDS domain ids drawn: {n} (pool of {len(_POOL)}"
                                + (", some reused)" if n > len(_POOL) else ")"))
    out = subprocess.run(["pgrep", "-af", r"hybrid_team_(control|sim)\.nodes\."], capture_output=True, text=True)
    left = [line for line in out.stdout.splitlines() if line.strip() and _ours(line.split()[0])]
    if left:
        terminalreporter.write_line(f"WARNING: {len(left)} node processes still running after the session:")
        for line in left[:20]:
            terminalreporter.write_line("  " + line[:200])


# the transport backends every multi-process test runs on (issue 13): the native Cyclone DDS nodes
# and the rclpy nodes (rmw_fastrtps_cpp from the ROS 2 wheels)
BACKENDS = ("dds", "rclpy")


def _set_domain(monkeypatch, backend: str) -> int:
    did = fresh_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(did))
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv(node_mod.ENV_BACKEND, backend)
    return did


@pytest.fixture
def domain(monkeypatch):
    """A fresh DDS domain id (`fresh_domain_id`), set (with localhost discovery and the native DDS
    backend) for this process and the node processes it starts: for what only the native backend
    has (raw cyclonedds participants, its codec on the wire)."""
    return _set_domain(monkeypatch, "dds")


@pytest.fixture(params=BACKENDS)
def backend(request, monkeypatch):
    """Each backend in turn, with a fresh domain (as `domain`) for this process and its children."""
    _set_domain(monkeypatch, request.param)
    return request.param


@pytest.fixture(scope="module", params=BACKENDS)
def module_backend(request):
    """`backend` for module-scoped fixtures (a launched run shared by several tests): each
    backend in turn, set in os.environ for the run's node processes."""
    with pytest.MonkeyPatch.context() as mp:
        _set_domain(mp, request.param)
        yield request.param


# The multi-process runs (launched node sets, interop peers) retried once on failure
# (pytest-rerunfailures): on this shared 2-core machine a run that is slowed several times over can
# miss a timing margin. A retry is reported in the summary ("rerun"); a test that fails twice still
# fails. The flakes seen are listed in the session notes, to be understood, not hidden.
MULTI_PROCESS_MODULES = {"test_closed_loop", "test_faults", "test_team_topics", "test_interop",
                         "test_launcher_signals", "test_replay", "test_install", "test_paper_scenario",
                         "test_transport", "test_cdr", "test_plant", "test_visualization_run", "test_foxglove_view",
                         "test_one_set_per_domain"}


# not in `./run test --quick` (which CI does not use: CI runs everything): launched node sets,
# DDS in this process, interop peers, builds and installs
NOT_QUICK_MODULES = MULTI_PROCESS_MODULES | {"test_packaging", "test_one_set_per_domain", "test_recording_check",
                                            "test_launch_files", "test_cli"}


def pytest_addoption(parser):
    parser.addoption("--quick", action="store_true",
                     help="the unit tests only (no launched nodes, DDS, builds or slow checks): a few minutes")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--quick"):
        keep, drop = [], []
        for item in items:
            module = item.module.__name__.rsplit(".", 1)[-1]
            (drop if item.get_closest_marker("slow") or module in NOT_QUICK_MODULES else keep).append(item)
        items[:] = keep
        config.hook.pytest_deselected(items=drop)
    for item in items:
        if item.module.__name__.rsplit(".", 1)[-1] in MULTI_PROCESS_MODULES and item.get_closest_marker("flaky") is None:
            item.add_marker(pytest.mark.flaky(reruns=1, reruns_delay=2))
