"""Several raylets on this machine (`ray.cluster_utils.Cluster`: a head and worker nodes, each its own raylet, on
loopback inside the network namespace CI runs in): rollout workers spread over the nodes and counted there, a node
killed mid-iteration and one joining, a driver killed then resumed, a sweep trial's node lost and the trial retried.

Every test starts its own cluster and removes every node of it; the embedded Ray of the other tests is shut down
meanwhile and started again after. Nodes are removed by killing their processes (no graceful shutdown), as a
machine that dies would."""

import contextlib
import csv
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import ray

from learner.config import LearnerConfig
from learner.learner import Learner
from service.config import load_config
from service.rollout import cluster as service_cluster
from service.rollout.pool import RolloutPool
from service.training import runs
from service.training.driver import train
from service.training.metrics import read_metrics

pytestmark = [pytest.mark.ray, pytest.mark.mujoco, pytest.mark.slow]

LIMIT_S = 600  # a bound on every wait: the shared machine can be slow, never unbounded
# A node is found dead after 5 missed health checks of 1 s (Ray's default waits 5 x 3 s).
HEALTH = {"health_check_period_ms": 500, "health_check_failure_threshold": 3, "health_check_initial_delay_ms": 1000}
NOT_COMPARABLE = ("time/", "rollout/steps_per_s", "cluster/")  # wall clock and placement: the only differences
ADDRESS_FILE = Path("/tmp/ray/ray_current_cluster")  # Cluster writes it and deletes it: another cluster's, maybe


@contextlib.contextmanager
def _cluster(head_cpus, *node_cpus):
    """A head of `head_cpus` CPUs and one worker node per `node_cpus`, this process its driver."""
    from ray.cluster_utils import Cluster

    embedded = ray.is_initialized()
    if embedded:
        ray.shutdown()
    saved_address = ADDRESS_FILE.read_bytes() if ADDRESS_FILE.is_file() else None
    c = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": head_cpus, "include_dashboard": False, "_system_config": HEALTH},
    )
    try:
        nodes = [c.add_node(num_cpus=n) for n in node_cpus]
        c.wait_for_nodes(timeout=120)
        ray.init(address=c.address, logging_level="WARNING")
        yield c, nodes
    finally:
        ray.shutdown()
        c.shutdown()
        if saved_address is not None:
            ADDRESS_FILE.write_bytes(saved_address)
        if embedded:
            service_cluster.connect(num_cpus=2)


def _params():
    return Learner(39, 30, LearnerConfig(init_log_std=-0.5), seed=0).numpy_params()


def _same(a, b):
    assert [r.index for r in a.records] == [r.index for r in b.records]
    for x, y in zip(a.records, b.records, strict=True):
        for field in ("obs", "actions", "rewards", "costs", "last_obs"):
            np.testing.assert_array_equal(getattr(x.episode, field), getattr(y.episode, field), err_msg=field)
        assert x._replace(episode=None) == y._replace(episode=None)
    assert a.steps == b.steps


def _kill_and_wait(pid: int) -> None:
    """SIGKILL `pid` if it runs, and wait (bounded) until it is gone or a zombie."""
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + LIMIT_S
    while True:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return
        if state in ("Z", "X"):
            return
        assert time.monotonic() < deadline, f"process {pid} still {state} after SIGKILL"
        time.sleep(0.01)


def _name(node) -> str:
    """How the pool names a node in its counts and logs."""
    return f"{node.node_ip_address}/{node.node_id[:8]}"


def test_workers_spread_over_two_nodes_and_the_metrics_count_their_episodes(tmp_path, capsys):
    with _cluster(1, 1) as (c, (second,)):
        config = load_config("smoke", ["iterations=2", "demos.episodes=2"])
        train(config, tmp_path / "run", progress=False)
        head = _name(c.head_node)
    rows = read_metrics(tmp_path / "run")
    assert [(r["cluster/nodes_alive"], r["cluster/nodes_used"], r["cluster/nodes_lost"]) for r in rows] == [
        ("2", "2", "0")
    ] * 2
    out = capsys.readouterr().out
    lines = re.findall(r"smoke iteration \d: episodes per node: (.*) \| 2 nodes alive\n", out)
    assert len(lines) == 2
    for line, row in zip(lines, rows, strict=True):
        counts = {name: int(k) for name, k in (item.rsplit(" ", 1) for item in line.split(", "))}
        assert set(counts) == {head, _name(second)}
        assert sum(counts.values()) == config.rollout.episodes_per_iteration  # 8, each counted once
        assert int(row["cluster/episodes_busiest_node"]) == max(counts.values())


def test_a_node_lost_mid_iteration_then_a_node_joining(caplog):
    """Head and second node, one CPU each: a worker on each. The second node dies while the iteration runs: its
    worker's episodes are re-run on the head's, the iteration gives exactly its 24 episodes, and the node is
    logged and counted once. Its worker's replacement waits (no CPU free) while the head's worker carries the next
    iteration alone, and runs once a new node joins."""
    config = load_config(None, ["env.horizon=20", "rollout.envs_per_worker=2", "rollout.num_workers=2"])
    params = _params()
    caplog.set_level("WARNING", logger="service.rollout.pool")
    with _cluster(1, 1) as (c, (second,)):
        head = _name(c.head_node)
        pool = RolloutPool(config)
        try:
            assert sorted(pool.nodes) == sorted([c.head_node.node_id, second.node_id])  # spread: one each
            clean = pool.run_iteration(params, iteration=5, num_episodes=24)
            (on_second,) = [w for w, node in enumerate(pool.nodes) if node == second.node_id]
            pid = ray.get(pool.workers[on_second].__ray_call__.remote(lambda _: os.getpid()), timeout=LIMIT_S)
            killed = []

            def kill_second(done):
                # A task is done and more are queued. The node dies with its processes at once, as a machine would:
                # its raylet is killed, and its worker too, whose episodes (20 steps) could otherwise finish in the
                # moment before it sees its raylet gone (CI saw the whole iteration end before the loss, counted
                # then in the next one).
                if not killed and done < 24:
                    c.remove_node(second, allow_graceful=False)
                    _kill_and_wait(pid)
                    killed.append(done)

            hit = pool.run_iteration(params, iteration=5, num_episodes=24, on_progress=kill_second)
            lost = list(hit.nodes_lost)
            # The worker's loss is seen at once; the node's, when the GCS's health checks give up on it (HEALTH):
            # iterations go on meanwhile on the head's worker.
            deadline = time.monotonic() + LIMIT_S
            alone_failures = 0
            while True:
                alone = pool.run_iteration(params, iteration=6, num_episodes=8)
                lost += alone.nodes_lost
                alone_failures += alone.worker_failures
                if lost:
                    break
                assert time.monotonic() < deadline, "the lost node was never counted"
            assert pool.running_workers == 1  # the replacement waits for CPUs
            third = c.add_node(num_cpus=1)
            deadline = time.monotonic() + LIMIT_S
            back = None
            while back is None or _name(third) not in back.episodes_per_node:
                assert time.monotonic() < deadline, "the replacement worker never ran on the node that joined"
                back = pool.run_iteration(params, iteration=7, num_episodes=8)
        finally:
            pool.shutdown()
    assert killed
    _same(clean, hit)  # exactly the 24 episodes, each once, as if nothing had happened
    # One running worker lost; and its replacement, if SPREAD put it on the dying node before the GCS gave up on
    # that node, dies starting and is replaced once more: a second failure, logged as such (a race of Ray's),
    # counted in the iteration that finds it.
    logged = [r.getMessage() for r in caplog.records]
    died_starting = sum(re.search(r"rollout worker \d lost \(died starting: ", m) is not None for m in logged)
    assert died_starting <= 1 and hit.worker_failures + alone_failures == 1 + died_starting
    assert hit.worker_failures >= 1 and hit.episodes_rerun >= 1
    assert sum(hit.episodes_per_node.values()) == 24
    assert lost == [_name(second)]  # found dead once, and counted once
    assert dict(alone.episodes_per_node) == {head: 8}
    assert alone.nodes_alive == 1
    assert back.nodes_alive == 2 and sum(back.episodes_per_node.values()) == 8 and back.nodes_lost == ()
    assert sum(m.startswith(f"node {_name(second)} lost") for m in logged) == 1
    assert any(re.search(rf"rollout worker \d on node {_name(second)} lost \(", m) for m in logged)


def _driver(args, log):
    env = dict(os.environ)
    env.pop("RAY_ADDRESS", None)
    return subprocess.Popen(
        [sys.executable, "-m", "service.cli", *args],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def _rows(path: Path) -> int:
    try:
        return max(0, len(path.read_text().splitlines()) - 1)
    except OSError:
        return 0


def _comparable(run_dir):
    return [{k: v for k, v in r.items() if not k.startswith(NOT_COMPARABLE)} for r in read_metrics(run_dir)]


def test_driver_killed_then_resumed_on_two_nodes_ends_as_uninterrupted(tmp_path):
    overrides = ["iterations=4", "checkpoint_every=2", "demos.episodes=2"]
    with _cluster(1, 1) as (c, _):
        straight = train(load_config("smoke", overrides), tmp_path / "straight", progress=False)
        sets = [a for o in overrides for a in ("--set", o)]
        log_path = tmp_path / "driver.log"
        with log_path.open("w") as log:
            proc = _driver(
                ["train", "smoke", *sets, "--run-dir", str(tmp_path / "cut"), "--address", c.address, "--no-progress"],
                log,
            )
            try:
                deadline = time.monotonic() + LIMIT_S
                while _rows(tmp_path / "cut" / runs.METRICS_FILE) < 3:  # past the checkpoint after 2
                    assert proc.poll() is None, log_path.read_text()
                    assert time.monotonic() < deadline, "the driver did not get to its third iteration"
                    time.sleep(0.02)
            finally:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=60)
        with log_path.open("a") as log:
            resumed = _driver(
                ["train", "--resume", str(tmp_path / "cut"), "--address", c.address, "--no-progress"], log
            )
            assert resumed.wait(timeout=LIMIT_S) == 0, log_path.read_text()
    assert "resuming with 2 of 4 iterations done, from ckpt_000002" in log_path.read_text()
    a, b = _comparable(straight.run_dir), _comparable(tmp_path / "cut")
    assert [r["iteration"] for r in b] == ["0", "1", "2", "3"]
    assert a == b
    pa, _ = runs.load_final_policy(straight.run_dir)
    pb, _ = runs.load_final_policy(tmp_path / "cut")
    for key in pa:
        np.testing.assert_array_equal(pa[key], pb[key])


def test_a_sweep_trial_whose_node_dies_is_retried_from_its_checkpoint(tmp_path):
    """The head schedules nothing (0 CPUs, as on Kubernetes); one 2-CPU node runs the trials. It dies after the
    first trial's first iteration, another joins (the autoscaler's part), and Tune retries the trial there."""
    out = tmp_path / "sweep"
    with _cluster(0, 2) as (c, (first,)):
        log_path = tmp_path / "sweep.log"
        with log_path.open("w") as log:
            proc = _driver(
                ["sweep", "ci", "--set", "iterations=5", "--out", str(out), "--address", c.address, "--no-progress"],
                log,
            )
            try:
                deadline = time.monotonic() + LIMIT_S
                while not any(_rows(p) >= 1 for p in out.glob("trials/*/metrics.csv")):
                    assert proc.poll() is None, log_path.read_text()
                    assert time.monotonic() < deadline, "the sweep did not get to its first iteration"
                    time.sleep(0.02)
                c.remove_node(first, allow_graceful=False)
                c.add_node(num_cpus=2)
                code = proc.wait(timeout=LIMIT_S)
            finally:
                if proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait(timeout=60)
    text = log_path.read_text()
    assert code == 0, text
    assert re.search(r"trial \S+ failed \(retry 1 of 2\)", text), text
    assert "2/2 trials finished" in text
    with (out / "trials.csv").open(newline="") as f:
        index = list(csv.DictReader(f))
    assert [r["status"] for r in index] == ["finished", "finished"]
    for row in index:
        run_dir = out / "trials" / row["trial"]
        assert [r["iteration"] for r in read_metrics(run_dir)] == ["0", "1", "2", "3", "4"]  # each once
        assert (run_dir / "evaluation.json").is_file()
