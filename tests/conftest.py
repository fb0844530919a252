"""Fixtures shared by the test modules."""
import random

import pytest

from hybrid_team_control.transport import node as node_mod

_DOMAIN_IDS = random.sample(range(100, 201), 101)


def fresh_domain_id() -> int:
    """A DDS domain id (100-200) that no earlier test of this session used, in random order (so
    that two sessions on one host are unlikely to meet); the cycle starts again only after all 101.
    Reusing one within a session can fail: a test's raw cyclonedds participant that the garbage
    collector has not yet deleted keeps its domain alive in this process, and the domain cannot
    then be created again with the localhost-only settings (DDS_RETCODE_PRECONDITION_NOT_MET)."""
    did = _DOMAIN_IDS.pop(0)
    _DOMAIN_IDS.append(did)
    return did


@pytest.fixture
def domain(monkeypatch):
    """A fresh DDS domain id (`fresh_domain_id`), set (with localhost-only discovery and the native
    DDS backend) for this process and the node processes it starts."""
    did = fresh_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(did))
    monkeypatch.setenv("ROS_LOCALHOST_ONLY", "1")
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    monkeypatch.setenv(node_mod.ENV_BACKEND, "dds")
    return did
