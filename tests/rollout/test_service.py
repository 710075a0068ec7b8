"""The rollout service and the training driver on a 2-CPU embedded Ray: counts, seeding, faults, resume."""

import functools
import shutil
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import ray

from learner.config import LearnerConfig
from learner.learner import Learner
from service.cli.main import main
from service.config import ConfigError, load_config
from service.rollout.pool import RolloutPool, split_tasks
from service.rollout.runner import RolloutRunner, episode_seeds
from service.training import runs
from service.training.driver import train
from service.training.metrics import read_metrics
from service.training.stats import mean_ci95, wilson_ci95
from shield.telemetry import ShieldTelemetry

REPO = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.ray, pytest.mark.mujoco]

TINY = ["env.horizon=10", "rollout.envs_per_worker=3", "rollout.num_workers=2", "rollout.timeout_s=120"]


def _params(seed=0, log_std=-0.5):
    learner = Learner(39, 30, LearnerConfig(init_log_std=log_std), seed=seed)
    return learner.numpy_params()


def _same(records_a, records_b):
    """The same episodes, field by field: the learner's arrays and every tally the logs sum."""
    assert [r.index for r in records_a] == [r.index for r in records_b]
    for a, b in zip(records_a, records_b, strict=True):
        for field in ("obs", "actions", "rewards", "costs", "last_obs"):
            np.testing.assert_array_equal(getattr(a.episode, field), getattr(b.episode, field), err_msg=field)
        assert a.episode.terminated == b.episode.terminated
        assert a._replace(episode=None) == b._replace(episode=None)  # ret, cost, violations, success, ...


def _totals(result):
    """What an iteration adds up: a re-run counted twice would show here."""
    recs = result.records
    return (
        result.steps,
        sum(len(r.episode.obs) for r in recs),
        sum(r.violations for r in recs),
        sum(r.success for r in recs),
        sum(r.ret for r in recs),
    )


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
    # The time in MuJoCo's steps is part of each task's time: within a task, and within the iteration's wall
    # time on each worker (2 here).
    assert 0 < local.physics_seconds < local.seconds
    assert 0 < b.physics_seconds < 2 * b.seconds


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
    assert clean.steps == 12 * 10  # TINY: 10-step episodes
    assert _totals(hit) == _totals(clean) == _totals(after)  # the crashed task's partial steps are not counted
    assert after.worker_failures == 0 and after.episodes_rerun == 0


def test_more_worker_failures_than_allowed_stop_the_iteration(ray_cluster):
    config = load_config(None, [*TINY, "rollout.max_worker_failures=0"])
    pool = RolloutPool(config)
    try:
        ray.get(pool.workers[0].inject_crash.remote(after_steps=5))
        with pytest.raises(
            RuntimeError, match=r"1 rollout worker failures in iteration 4 \(rollout.max_worker_failures=0"
        ):
            pool.run_iteration(_params(), iteration=4, num_episodes=6)
    finally:
        pool.shutdown()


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
    assert result.worker_failures == 1 and result.episodes_rerun >= 1
    _same(result.records, reference.records)
    assert result.steps == 40 * 200 == reference.steps
    assert _totals(result) == _totals(reference)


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


def _tb_scalars(run_dir, tag):
    """(step, value) of one TensorBoard tag as a reader sees it (purged events dropped)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    return [(e.step, e.value) for e in acc.Scalars(tag)]


@pytest.mark.slow
def test_resume_equals_uninterrupted(ray_cluster, tmp_path):
    """Interrupted between checkpoints (after iteration 3 of 4, checkpoints after 2 and 4): the resumed run
    restarts from the checkpoint after 2, so metrics.csv's third row and its TensorBoard events are cut back
    and written again, once."""
    config = load_config("smoke", [*SMOKE, "iterations=4", "checkpoint_every=2"])
    straight = train(config, tmp_path / "straight", progress=False)

    def interrupt(i, row):
        if i == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(config, tmp_path / "cut", progress=False, on_iteration=interrupt)
    assert len(read_metrics(tmp_path / "cut")) == 3  # one row more than the last checkpoint holds
    assert [n for n, _ in runs.list_checkpoints(tmp_path / "cut")] == [0, 2]
    # The same interrupted run as `deploy/reproduce.sh publish` keeps it (config, metrics and only the newest
    # checkpoint; no TensorBoard events, no demonstrations), copied before the original resumes.
    sweep = tmp_path / "sweeps" / "repro_learners"
    (sweep / "trials").mkdir(parents=True)
    shutil.copytree(tmp_path / "cut", sweep / "trials" / "t")
    subprocess.run(["bash", str(REPO / "deploy" / "reproduce.sh"), "publish", str(tmp_path / "sweeps"),
                    str(tmp_path / "published")], check=True, timeout=60)  # fmt: skip
    published = tmp_path / "published" / "repro_learners" / "trials" / "t"
    assert sorted(p.name for p in published.rglob("*") if p.is_file()) == [
        "ckpt_000002.safetensors", "config.yaml", "metrics.csv"]  # fmt: skip
    train(config, tmp_path / "cut", resume=True, progress=False)
    train(config, published, resume=True, progress=False)

    a, b = read_metrics(tmp_path / "straight"), read_metrics(tmp_path / "cut")
    assert [r["iteration"] for r in b] == ["0", "1", "2", "3"]
    assert _comparable(a) == _comparable(b) == _comparable(read_metrics(published))
    for tag in ("rollout/return", "rollout/violations_per_episode", "learner/kl"):
        tb_a, tb_b = _tb_scalars(tmp_path / "straight", tag), _tb_scalars(tmp_path / "cut", tag)
        assert [step for step, _ in tb_b] == [0, 1, 2, 3]  # step 2 once: the interrupted run's was purged
        assert tb_a == tb_b
    pa, _ = runs.load_final_policy(straight.run_dir)
    pb, _ = runs.load_final_policy(tmp_path / "cut")
    for key in pa:
        np.testing.assert_array_equal(pa[key], pb[key])


TINY_RUN = ["iterations=1", "env.horizon=5", "rollout.episodes_per_iteration=4", "demos.episodes=2"]


def test_resume_refuses_a_corrupt_checkpoint(ray_cluster, tmp_path):
    config = load_config("smoke", TINY_RUN)
    train(config, tmp_path / "run", progress=False)
    last = runs.latest_checkpoint(tmp_path / "run")[1]
    last.write_bytes(last.read_bytes()[:100])
    with pytest.raises(runs.CheckpointError, match=last.name):
        train(config, tmp_path / "run", resume=True, progress=False)
    with pytest.raises(ConfigError, match="not empty"):
        train(config, tmp_path / "run", progress=False)


def test_resume_refuses_learning_overrides_and_an_edited_config(ray_cluster, tmp_path, capsys):
    """On an intact run: a --set that changes what is learnt is refused, naming the key, and config.yaml is
    left as it was; a config.yaml edited by hand no longer matches the checkpoints' digest and is refused too."""
    run = tmp_path / "run"
    train(load_config("smoke", TINY_RUN), run, progress=False)
    config_file = run / runs.CONFIG_FILE
    before = config_file.read_text()
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--set", "learner.kl_delta=0.1"]) == 2
    err = capsys.readouterr().err
    assert "--set learner.kl_delta cannot change on resume" in err and "rollout.*" in err
    assert config_file.read_text() == before
    config_file.write_text(before.replace("kl_delta: 0.01", "kl_delta: 0.02"))
    assert config_file.read_text() != before
    assert main(["train", "--resume", str(run), "--set", "iterations=2", "--no-progress"]) == 2
    assert "no longer matches the run's checkpoints" in capsys.readouterr().err
    assert len(read_metrics(run)) == 1  # nothing was trained on the edited config


def test_a_leftover_temporary_checkpoint_is_ignored(tmp_path):
    """A crash between writing `ckpt_N.safetensors.tmp` and renaming it leaves the .tmp: resume never reads
    it, even when its number is the highest."""
    learner = Learner(39, 30, LearnerConfig(), seed=5)
    arrays, meta = learner.state_dict()
    good = runs.save_checkpoint(tmp_path, 3, arrays, meta, {"iteration": 3, "samples": 99})
    leftover = runs.checkpoint_path(tmp_path, 6).with_name("ckpt_000006.safetensors.tmp")
    leftover.write_bytes(good.read_bytes()[:50])  # half written
    assert runs.list_checkpoints(tmp_path) == [(3, good)]
    assert runs.latest_checkpoint(tmp_path) == (3, good)
    # The next save of that iteration replaces the leftover cleanly.
    runs.save_checkpoint(tmp_path, 6, arrays, meta, {"iteration": 6, "samples": 120})
    assert not leftover.exists() and runs.latest_checkpoint(tmp_path)[0] == 6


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
    captured = capsys.readouterr()
    out = captured.out
    assert "6 episodes (mean action)" in out and "95 % CI" in out
    assert "(± is the 95 % CI's half-width)" in out
    assert f"wrote {run_dir / 'eval.json'}" in out and str(run_dir / "eval.png") in out
    assert "eval smoke" in captured.err and "6/6" in captured.err  # the progress bar, episodes done
    assert (run_dir / "eval.json").is_file() and (run_dir / "eval.png").is_file()
    assert (run_dir / "eval_trace.png").is_file() and "shield off and on, first evaluation episode" in out
    assert main(["plot", str(run_dir), "--out", str(tmp_path / "curves.png")]) == 0
    assert (tmp_path / "curves.png").stat().st_size > 0
    assert main(["plot", str(tmp_path)]) == 2  # not a run directory: a message, not a traceback


def test_confidence_intervals_worked_by_hand():
    # values 1, 2, 3, 4: mean 2.5, sample std sqrt(5/3) = 1.29099, se = 0.645497, 1.96 se = 1.265174
    mean, half = mean_ci95(np.array([1.0, 2.0, 3.0, 4.0]))
    assert mean == 2.5 and half == pytest.approx(1.265174, abs=1e-6)
    # Wilson, 8 of 10: centre (0.8 + 1.9208/10) / 1.38416 = 0.716736; half-width 0.22904 / 1.38416 ...
    low, high = wilson_ci95(8, 10)
    assert (low, high) == pytest.approx((0.4902, 0.9433), abs=1e-4)


def test_learner_sees_the_shielded_action():
    """With the shield on and learner_action=executed, the batch holds the projected action, not the policy's
    sample."""
    params = _params(log_std=0.5)  # wide samples: the first commands leave the cylinder
    executed = [*TINY, "shield.enabled=true", "shield.learner_action=executed"]
    on = RolloutRunner(load_config(None, executed), num_envs=4).run(params, 0, range(4))
    off = RolloutRunner(load_config(None, TINY), num_envs=4).run(params, 0, range(4))
    first_on = np.array([r.episode.actions[0] for r in on.records])
    first_off = np.array([r.episode.actions[0] for r in off.records])  # same reset, same noise: same sample
    np.testing.assert_array_equal(first_on[:, 8:], first_off[:, 8:])  # only the palm chain's 8 are touched
    assert np.abs(first_on[:, :8] - first_off[:, :8]).max() > 1e-3
    metrics = on.shield.metrics()
    assert metrics["shield/steps"] > 0 and 0 < metrics["shield/intervention_rate"] <= 1


def test_learner_action_proposed_gives_the_learner_the_policy_sample():
    """shield.learner_action=proposed (the default): the batch holds the policy's own samples (the same as
    unshielded from the same reset and noise at the first step), while the environment still ran the shield's
    actions; with 'executed' it holds those."""
    params = _params(log_std=0.5)
    shielded = [*TINY, "shield.enabled=true"]
    on = RolloutRunner(load_config(None, shielded), num_envs=4).run(params, 0, range(4))
    executed = RolloutRunner(load_config(None, [*shielded, "shield.learner_action=executed"]), num_envs=4)
    executed = executed.run(params, 0, range(4))
    off = RolloutRunner(load_config(None, TINY), num_envs=4).run(params, 0, range(4))
    first = [np.array([r.episode.actions[0] for r in run.records]) for run in (on, executed, off)]
    np.testing.assert_array_equal(first[0], first[2])  # the sample itself
    assert np.abs(first[1][:, :8] - first[0][:, :8]).max() > 1e-3  # what the shield made of it
    for a, b in zip(on.records, executed.records, strict=True):  # the same shielded trajectories
        np.testing.assert_array_equal(a.episode.obs, b.episode.obs)
        np.testing.assert_array_equal(a.episode.costs, b.episode.costs)
    assert any(not np.array_equal(a.episode.obs, b.episode.obs) for a, b in zip(on.records, off.records, strict=True))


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


def test_the_iterations_shield_telemetry_is_merged_in_episode_order(ray_cluster):
    """The pool's shield tallies are the tasks' merged in episode order, whatever order the workers' results
    arrive in: float sums that repeat to the last bit (merged as they arrived, the 17th digit of
    shield/correction_mean differed between two runs). The oracle: the same tasks run one after the other here."""
    params = _params(log_std=0.5)
    config = load_config(None, [*TINY, "env.horizon=30", "shield.enabled=true"])
    pool = RolloutPool(config)
    try:
        got = pool.run_iteration(params, iteration=3, num_episodes=12).shield
    finally:
        pool.shutdown()
    runner = RolloutRunner(config)
    tasks = split_tasks(12, config.rollout.num_workers, config.rollout.envs_per_worker)
    want = functools.reduce(ShieldTelemetry.merge, [runner.run(params, 3, task).shield for task in tasks])
    assert (got.steps, got.corrections_sum, got.correction_max) == (
        want.steps,
        want.corrections_sum,
        want.correction_max,
    )
    assert got.status_counts == want.status_counts and got.interventions > 0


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
    row = read_metrics(tmp_path / "shielded")[0]
    assert float(row["shield/steps"]) > 0
    assert "shield/solve_us_p99" in row
    rate = 100 * float(row["shield/intervention_rate"])
    assert f"| shield {rate:.0f}% |" in capsys.readouterr().out  # the progress line shows it too


@pytest.mark.parametrize(("n", "workers", "size"), [(200, 2, 8), (7, 2, 3), (1, 2, 8), (13, 3, 2), (40, 2, 5)])
def test_split_tasks_covers_each_episode_once_in_shrinking_tasks(n, workers, size):
    from service.rollout.pool import split_tasks

    tasks = split_tasks(n, workers, size)
    assert [k for t in tasks for k in t] == list(range(n))
    sizes = [len(t) for t in tasks]
    assert max(sizes) <= size and sizes == sorted(sizes, reverse=True) and sizes[-1] == 1


def test_split_tasks_worked_by_hand():
    from service.rollout.pool import split_tasks

    # 40 episodes, 2 workers, 5 envs: ceil(r / 4) capped at 5 -> 5 x 5 (r = 40..20), then r = 15: 4, 11: 3,
    # 8: 2, 6: 2, 4: 1, 3: 1, 2: 1, 1: 1.
    assert [len(t) for t in split_tasks(40, 2, 5)] == [5, 5, 5, 5, 5, 4, 3, 2, 2, 1, 1, 1, 1]


def test_a_node_declared_dead_iterations_after_its_worker_was_lost_is_counted_once():
    """The GCS can declare a node dead iterations after its worker's loss was seen, when no worker of the pool
    runs there any more: it is still counted, once; a node whose worker crashed but which lives on is not."""
    from service.rollout.pool import NodeWatch

    watch = NodeWatch()
    assert watch.newly_dead({"a", "b"}, alive={"a", "b"}) == []
    watch.worker_lost("b")  # its replacement waits for a node: workers run on "a" only now
    watch.worker_lost(None)  # a replacement lost before it ran: where is unknown, nothing to watch
    assert watch.newly_dead({"a"}, alive={"a", "b"}) == []  # the GCS has not given up on "b" yet
    assert watch.newly_dead({"a"}, alive={"a"}) == ["b"]
    assert watch.newly_dead({"a"}, alive={"a"}) == []  # counted once
    watch.worker_lost("a")  # a crash; "a" lives on
    assert watch.newly_dead({"c"}, alive={"a", "c"}) == []
    assert watch.newly_dead({"c"}, alive={"c"}) == ["a"] and watch.lost == {"a", "b"}


def test_hung_worker_is_killed_and_its_episodes_rerun(ray_cluster):
    """8 episodes in tasks [0 1] [2 3] [4] [5] [6] [7]; worker 1 holds [4] and [5] when it hangs for 600 s. Its
    task times out after 3 s: it is killed (one failure) and replaced, and exactly its two queued episodes are
    re-run, once. Had the pool waited for the hang instead, no worker would have failed."""
    config = load_config(None, [*TINY, "rollout.task_timeout_s=3"])
    params = _params()
    pool = RolloutPool(config)
    try:
        clean = pool.run_iteration(params, iteration=2, num_episodes=8)
        hung_actor = pool.workers[1]
        ray.get(hung_actor.inject_hang.remote(600.0))  # far longer than the 3 s task timeout
        hung = pool.run_iteration(params, iteration=2, num_episodes=8)
        replaced = pool.workers[1] is not hung_actor
        assert ray.get(pool.workers[1].ping.remote(), timeout=60) == config.rollout.envs_per_worker  # it works
    finally:
        pool.shutdown()
    assert hung.worker_failures == 1 and replaced
    assert hung.episodes_rerun == 2
    assert hung.steps == 8 * 10
    _same(clean.records, hung.records)
    assert _totals(hung) == _totals(clean)
