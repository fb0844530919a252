"""Fixtures shared by the test modules."""
import random

import pytest

from hybrid_team_control.transport import node as node_mod


@pytest.fixture
def domain(monkeypatch):
    """A fresh DDS domain id, set (with localhost-only discovery and the native DDS backend) for
    this process and the node processes it starts."""
    did = random.randint(100, 200)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(did))
    monkeypatch.setenv("ROS_LOCALHOST_ONLY", "1")
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    monkeypatch.setenv(node_mod.ENV_BACKEND, "dds")
    return did
