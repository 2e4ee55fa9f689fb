"""Settings of the whole suite: how many xdist workers ``-n auto`` starts."""

from __future__ import annotations

import os

import pytest


@pytest.hookimpl(tryfirst=True)
def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """One worker per CPU this run may use (``swarm_common.cpus.usable_cpus``: the affinity
    mask capped by a cgroup CPU quota, where xdist's own count would take the host's cores);
    ``PYTEST_XDIST_AUTO_NUM_WORKERS`` still decides where it is set."""
    env = os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS")
    if env:
        return int(env)
    from swarm_common.cpus import usable_cpus

    return usable_cpus()
