"""Fixtures for tests that run real rclpy nodes.

* ``ros_context``: an in-process rclpy context on a reserved domain id, with discovery OFF so
  nothing leaves the process (nodes of one context still talk to each other).
* ``ros_domain``: a reserved domain id (``domain_coordinator`` binds a TCP port per id, so
  parallel test runs never share one) and ``ros_env``, the environment for child processes
  (built from ``os.environ``, discovery limited to localhost).
"""
from __future__ import annotations

import os
import subprocess
import sys

import pytest
import rclpy
from domain_coordinator import domain_id


@pytest.fixture
def ros_domain():
    with domain_id() as did:
        yield int(did)


@pytest.fixture
def ros_env(ros_domain):
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(ros_domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


@pytest.fixture
def ros_context(ros_domain, monkeypatch):
    """In-process context; ``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF`` keeps traffic in the process."""
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture
def peer_context(ros_domain, monkeypatch):
    """A context that discovers other processes on localhost (for multi-process tests)."""
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def pytest_sessionfinish(session, exitstatus):
    """Remove Fast DDS shared-memory segments left by killed processes."""
    fastdds = os.path.join(os.path.dirname(sys.executable), "fastdds")
    if os.path.exists(fastdds):
        subprocess.run([fastdds, "shm", "clean"], capture_output=True, check=False)
