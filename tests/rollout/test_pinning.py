"""`RolloutPool(pin_cores=True)`: worker w's rollouts pinned to a core; the episodes stay the same."""

import os

import pytest

from learner.config import LearnerConfig
from learner.learner import Learner
from service.config import load_config
from service.rollout.pool import RolloutPool
from service.rollout.runner import RolloutRunner

pytestmark = pytest.mark.mujoco

TINY = ["env.horizon=10", "rollout.envs_per_worker=3", "rollout.num_workers=2", "rollout.timeout_s=120"]


def _same(a, b):
    assert [r.index for r in a] == [r.index for r in b]
    for x, y in zip(a, b, strict=True):
        assert x.ret == y.ret and x.cost == y.cost and (x.episode.actions == y.episode.actions).all()


def test_pin_takes_the_rank_th_allowed_core_and_the_run_keeps_to_it():
    allowed = sorted(os.sched_getaffinity(0))
    params = Learner(39, 30, LearnerConfig(), seed=0).numpy_params()
    runner = RolloutRunner(load_config(None, TINY))
    free = runner.run(params, 0, range(4))
    try:
        assert runner.pin(len(allowed) + 1) == allowed[1 % len(allowed)]  # modulo the cores allowed
        pinned = runner.run(params, 0, range(4))
        assert os.sched_getaffinity(0) == {allowed[1 % len(allowed)]}
    finally:
        os.sched_setaffinity(0, allowed)  # this test's process, as it was
    _same(free.records, pinned.records)


@pytest.mark.ray
def test_pinned_pool_gives_the_same_episodes(ray_cluster):
    config = load_config(None, TINY)
    params = Learner(39, 30, LearnerConfig(), seed=1).numpy_params()
    pool = RolloutPool(config, pin_cores=True)
    try:
        result = pool.run_iteration(params, 2, num_episodes=7)
    finally:
        pool.shutdown()
    expected = RolloutRunner(config).run(params, 2, range(7))
    _same(result.records, expected.records)
    assert 0 < result.busy_seconds <= 2 * result.seconds
