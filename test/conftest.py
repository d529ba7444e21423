"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def local_ray():
    """A private local Ray for the module (2 CPUs), shut down after it unless one ran
    already."""
    ray = pytest.importorskip("ray")
    from intent_decision.distributed.executor import ClusterOptions, start_ray

    started = start_ray(ClusterOptions(num_cpus=2))
    yield ray
    if started:
        ray.shutdown()
