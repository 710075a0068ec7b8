import os

import pytest

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")


@pytest.fixture(scope="session", autouse=True)
def _demo_cache(tmp_path_factory):
    """Generated demonstrations go to a temporary cache, never the user's ~/.cache."""
    os.environ["DEXSAFE_CACHE"] = str(tmp_path_factory.mktemp("dexsafe-cache"))


@pytest.fixture(scope="session")
def ray_cluster():
    """One embedded 2-CPU Ray instance for every `ray` test (starting Ray costs seconds); shut down at the end."""
    from service.rollout import cluster

    address = cluster.connect(num_cpus=2)
    yield address
    cluster.shutdown()
