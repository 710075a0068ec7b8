"""The rollout service and the training driver on a 2-CPU embedded Ray: counts, seeding, faults, resume."""

import threading
import time

import numpy as np
import pytest
import ray

from learner.config import LearnerConfig
from learner.learner import Learner
from service import runs
from service.cli import main
from service.config import ConfigError, load_config
from service.pool import RolloutPool
from service.rollout import RolloutRunner, episode_seeds
from service.train import train

pytestmark = [pytest.mark.ray, pytest.mark.mujoco]

TINY = ["env.horizon=10", "rollout.envs_per_worker=3", "rollout.num_workers=2", "rollout.timeout_s=120"]


def _params(seed=0, log_std=-0.5):
    learner = Learner(39, 30, LearnerConfig(init_log_std=log_std), seed=seed)
    return learner.numpy_params()


def _same(records_a, records_b):
    assert [r.index for r in records_a] == [r.index for r in records_b]
    for a, b in zip(records_a, records_b, strict=True):
        np.testing.assert_array_equal(a.episode.obs, b.episode.obs)
        np.testing.assert_array_equal(a.episode.actions, b.episode.actions)
        np.testing.assert_array_equal(a.episode.costs, b.episode.costs)


def test_episode_seeds_are_a_pure_function_of_seed_iteration_index():
    assert episode_seeds(1, 2, 3) == episode_seeds(1, 2, 3)
    seeds = {episode_seeds(1, i, k) for i in range(5) for k in range(50)}
    assert len(seeds) == 250  # no two episodes share a stream


def test_exact_episode_count(ray_cluster):
    config = load_config(None, TINY)
    pool = RolloutPool(config)
    try:
        result = pool.run_iteration(_params(), iteration=0, num_episodes=7)  # 7 = 3 + 3 + 1 episodes
    finally:
        pool.shutdown()
    assert [r.index for r in result.records] == list(range(7))
    assert result.steps == 7 * 10
    assert all(len(r.episode.obs) == 10 for r in result.records)
    assert result.worker_failures == 0 and result.episodes_rerun == 0


def test_results_do_not_depend_on_worker_count_or_batch_shape(ray_cluster):
    params = _params()
    results = []
    for workers, envs in ((1, 4), (2, 2)):
        pool = RolloutPool(
            load_config(None, [*TINY, f"rollout.num_workers={workers}", f"rollout.envs_per_worker={envs}"])
        )
        try:
            results.append(pool.run_iteration(params, iteration=3, num_episodes=6))
        finally:
            pool.shutdown()
    a, b = results
    _same(a.records, b.records)
    # And a plain in-process runner, no Ray at all, gives the same episodes.
    local = RolloutRunner(load_config(None, TINY), num_envs=5).run(params, 3, list(range(6)))
    _same(a.records, local.records)


def test_worker_os_exit_mid_iteration_loses_and_duplicates_nothing(ray_cluster):
    config = load_config(None, TINY)
    params = _params()
    pool = RolloutPool(config)
    try:
        clean = pool.run_iteration(params, iteration=1, num_episodes=12)
        ray.get(pool.workers[0].inject_crash.remote(after_steps=15))  # dies inside its first task
        hit = pool.run_iteration(params, iteration=1, num_episodes=12)
        after = pool.run_iteration(params, iteration=1, num_episodes=12)  # the replacement works
    finally:
        pool.shutdown()
    assert hit.worker_failures == 1 and hit.episodes_rerun >= 3
    _same(clean.records, hit.records)
    _same(clean.records, after.records)


def test_worker_ray_kill_mid_iteration(ray_cluster):
    # 40 episodes of 200 steps take > 1 s on 2 cores, so a kill after 0.3 s lands while both workers are busy.
    config = load_config(None, ["rollout.envs_per_worker=2", "rollout.num_workers=2", "rollout.timeout_s=120"])
    params = _params()
    pool = RolloutPool(config)
    holder = {}
    try:
        thread = threading.Thread(target=lambda: holder.update(r=pool.run_iteration(params, 0, num_episodes=40)))
        thread.start()
        time.sleep(0.3)
        ray.kill(pool.workers[1], no_restart=True)
        thread.join(timeout=120)
        assert not thread.is_alive()
        reference = RolloutRunner(config).run(params, 0, list(range(40)))
    finally:
        pool.shutdown()
    result = holder["r"]
    assert result.worker_failures == 1
    _same(result.records, reference.records)


def test_checkpoint_round_trip_and_corruption(tmp_path):
    learner = Learner(39, 30, LearnerConfig(), seed=5)
    arrays, meta = learner.state_dict()
    path = runs.save_checkpoint(tmp_path, 3, arrays, meta, {"iteration": 3, "samples": 99})
    got_arrays, got_meta, trainer = runs.load_checkpoint(path)
    assert trainer == {"iteration": 3, "samples": 99}
    clone = Learner(39, 30, LearnerConfig(), seed=6)
    clone.load_state_dict(got_arrays, got_meta)
    for key, value in learner.numpy_params().items():
        np.testing.assert_array_equal(value, clone.numpy_params()[key])

    blob = path.read_bytes()
    path.write_bytes(blob[: len(blob) // 2])  # truncated
    with pytest.raises(runs.CheckpointError, match="unreadable"):
        runs.load_checkpoint(path)
    flipped = bytearray(blob)
    flipped[-10] ^= 0xFF  # one byte of tensor data
    path.write_bytes(bytes(flipped))
    with pytest.raises(runs.CheckpointError, match="checksum"):
        runs.load_checkpoint(path)


SMOKE = ["iterations=3", "checkpoint_every=1", "env.horizon=10", "rollout.episodes_per_iteration=6"]
NOT_TIMING = ("time/", "rollout/steps_per_s")


def _comparable(rows):
    return [{k: v for k, v in r.items() if not k.startswith(NOT_TIMING)} for r in rows]


@pytest.mark.slow
def test_resume_equals_uninterrupted(ray_cluster, tmp_path):
    config = load_config("smoke", SMOKE)
    straight = train(config, tmp_path / "straight", progress=False)

    def interrupt(i, row):
        if i == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(config, tmp_path / "cut", progress=False, on_iteration=interrupt)
    assert len(runs.read_metrics(tmp_path / "cut")) == 2
    train(config, tmp_path / "cut", resume=True, progress=False)

    a, b = runs.read_metrics(tmp_path / "straight"), runs.read_metrics(tmp_path / "cut")
    assert len(a) == len(b) == 3
    assert _comparable(a) == _comparable(b)
    pa, _ = runs.load_final_policy(straight.run_dir)
    pb, _ = runs.load_final_policy(tmp_path / "cut")
    for key in pa:
        np.testing.assert_array_equal(pa[key], pb[key])


def test_resume_refuses_corrupt_checkpoint_and_learning_overrides(ray_cluster, tmp_path):
    config = load_config("smoke", ["iterations=1", "env.horizon=5", "rollout.episodes_per_iteration=4"])
    train(config, tmp_path / "run", progress=False)
    last = runs.latest_checkpoint(tmp_path / "run")[1]
    last.write_bytes(last.read_bytes()[:100])
    with pytest.raises(runs.CheckpointError, match=last.name):
        train(config, tmp_path / "run", resume=True, progress=False)
    assert main(["train", "--resume", str(tmp_path / "run"), "--set", "learner.kl_delta=0.1"]) == 2
    with pytest.raises(ConfigError, match="not empty"):
        train(config, tmp_path / "run", progress=False)


def test_cli_train_then_eval(ray_cluster, tmp_path, capsys):
    run_dir = tmp_path / "cli"
    overrides = ["iterations=1", "env.horizon=10", "rollout.episodes_per_iteration=4"]
    args = ["train", "smoke", "--run-dir", str(run_dir), "--no-progress"]
    for o in overrides:
        args += ["--set", o]
    assert main(args) == 0
    assert (run_dir / "policy.safetensors").is_file() and (run_dir / "metrics.csv").is_file()
    assert "smoke iteration 1/1 | samples 40 |" in capsys.readouterr().out  # --no-progress: a log line
    assert main(["eval", str(run_dir), "--episodes", "6"]) == 0
    out = capsys.readouterr().out
    assert "6 episodes (mean action)" in out and "95 % CI" in out
    assert (run_dir / "eval.json").is_file() and (run_dir / "eval.png").is_file()
    assert (run_dir / "eval_trace.png").is_file() and "shield off and on, first evaluation episode" in out
    assert main(["plot", str(run_dir), "--out", str(tmp_path / "curves.png")]) == 0
    assert (tmp_path / "curves.png").stat().st_size > 0
    assert main(["plot", str(tmp_path)]) == 2  # not a run directory: a message, not a traceback


def test_confidence_intervals_worked_by_hand():
    # values 1, 2, 3, 4: mean 2.5, sample std sqrt(5/3) = 1.29099, se = 0.645497, 1.96 se = 1.265174
    mean, half = runs.mean_ci95(np.array([1.0, 2.0, 3.0, 4.0]))
    assert mean == 2.5 and half == pytest.approx(1.265174, abs=1e-6)
    # Wilson, 8 of 10: centre (0.8 + 1.9208/10) / 1.38416 = 0.716736; half-width 0.22904 / 1.38416 ...
    low, high = runs.wilson_ci95(8, 10)
    assert (low, high) == pytest.approx((0.4902, 0.9433), abs=1e-4)


def test_learner_sees_the_shielded_action():
    """With the shield on, the batch holds the executed (projected) action, not the policy's sample."""
    params = _params(log_std=0.5)  # wide samples: the first commands leave the cylinder
    on = RolloutRunner(load_config(None, [*TINY, "shield.enabled=true"]), num_envs=4).run(params, 0, range(4))
    off = RolloutRunner(load_config(None, TINY), num_envs=4).run(params, 0, range(4))
    first_on = np.array([r.episode.actions[0] for r in on.records])
    first_off = np.array([r.episode.actions[0] for r in off.records])  # same reset, same noise: same sample
    np.testing.assert_array_equal(first_on[:, 8:], first_off[:, 8:])  # only the palm chain's 8 are touched
    assert np.abs(first_on[:, :8] - first_off[:, :8]).max() > 1e-3
    metrics = on.shield.metrics()
    assert metrics["shield/steps"] > 0 and 0 < metrics["shield/intervention_rate"] <= 1


def test_shielded_episodes_do_not_depend_on_batch_shape():
    """With the shield on, a worker's environments share one compiled shield (a slot each, stepped in one
    call): the episodes are the same with 1 or 3 environments per worker, waves and env reuse included."""
    params = _params(log_std=0.5)
    config = load_config(None, ["env.horizon=30", "shield.enabled=true"])
    one = RolloutRunner(config, num_envs=1).run(params, 0, range(4))
    three = RolloutRunner(config, num_envs=3).run(params, 0, range(4))
    _same(one.records, three.records)
    assert one.shield.status_counts == three.shield.status_counts
    assert three.shield.status_counts["projected"] > 0


def test_train_with_shield_logs_shield_metrics(ray_cluster, tmp_path, capsys):
    config = load_config(
        "cpo_shield",
        [
            "iterations=1",
            "env.horizon=10",
            "rollout.episodes_per_iteration=4",
            "rollout.envs_per_worker=2",
            "demos.episodes=2",
        ],
    )
    train(config, tmp_path / "shielded", progress=False)
    row = runs.read_metrics(tmp_path / "shielded")[0]
    assert float(row["shield/steps"]) > 0
    assert "shield/solve_us_p99" in row
    rate = 100 * float(row["shield/intervention_rate"])
    assert f"| shield {rate:.0f}% |" in capsys.readouterr().out  # the progress line shows it too


@pytest.mark.parametrize(("n", "workers", "size"), [(200, 2, 8), (7, 2, 3), (1, 2, 8), (13, 3, 2), (40, 2, 5)])
def test_split_tasks_covers_each_episode_once_in_shrinking_tasks(n, workers, size):
    from service.pool import split_tasks

    tasks = split_tasks(n, workers, size)
    assert [k for t in tasks for k in t] == list(range(n))
    sizes = [len(t) for t in tasks]
    assert max(sizes) <= size and sizes == sorted(sizes, reverse=True) and sizes[-1] == 1


def test_split_tasks_worked_by_hand():
    from service.pool import split_tasks

    # 40 episodes, 2 workers, 5 envs: ceil(r / 4) capped at 5 -> 5 x 5 (r = 40..20), then r = 15: 4, 11: 3,
    # 8: 2, 6: 2, 4: 1, 3: 1, 2: 1, 1: 1.
    assert [len(t) for t in split_tasks(40, 2, 5)] == [5, 5, 5, 5, 5, 4, 3, 2, 2, 1, 1, 1, 1]


def test_hung_worker_is_killed_and_its_episodes_rerun(ray_cluster):
    config = load_config(None, [*TINY, "rollout.task_timeout_s=3"])
    params = _params()
    pool = RolloutPool(config)
    try:
        clean = pool.run_iteration(params, iteration=2, num_episodes=8)
        ray.get(pool.workers[1].inject_hang.remote(60.0))  # far longer than the 3 s task timeout
        start = time.perf_counter()
        hung = pool.run_iteration(params, iteration=2, num_episodes=8)
        elapsed = time.perf_counter() - start
    finally:
        pool.shutdown()
    assert hung.worker_failures == 1
    assert elapsed < 30  # the pool did not wait for the hung worker
    _same(clean.records, hung.records)
