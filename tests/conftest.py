import os

import pytest

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")


@pytest.fixture(scope="session")
def ray_cluster():
    """One embedded 2-CPU Ray instance for every `ray` test (starting Ray costs seconds); shut down at the end."""
    from service import cluster

    address = cluster.connect(num_cpus=2)
    yield address
    cluster.shutdown()
