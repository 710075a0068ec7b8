"""Scaling of the rollout service with workers and raylets on this machine, and what k nodes would give (issue 21).

Side by side in one run, every Ray configuration a `ray.cluster_utils.Cluster` of separate raylets on loopback:

    (a) the physics limit: raw mj_step, 1 and 2 processes (bench_rollout.physics_limit)
    (b) 1 worker on 1 raylet, (c) 2 workers on 1 raylet (2 CPUs), (d) 2 workers on 2 raylets (1 CPU each): the
        rollout service's env steps per second, best of 3 iterations

and one learner update on an iteration's batch (the learner is serial: it waits for all episodes, and the workers
wait for it). From the per-worker rate of (d) and the learner's time, a projection for a cluster of k nodes of
--cores-per-node cores each: seconds per iteration, hours for --iterations iterations, speed-up over one node, and
the ceiling the learner puts on it (Amdahl: sampling shrinks as 1/k, the learner does not).

Run it on a quiet machine, in a network namespace with loopback only, as CI runs the tests:

    unshare -n sh -c 'ip link set lo up && python benchmarks/bench_scaling.py'
    python benchmarks/bench_scaling.py --steps 400 --horizon 20 --learner-episodes 8 --nodes 1,2   # a quick check
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_rollout import physics_limit

from service.task import ACT_DIM, OBS_DIM

ADDRESS_FILE = Path("/tmp/ray/ray_current_cluster")  # Cluster writes then deletes it: keep another cluster's


@contextlib.contextmanager
def raylets(*cpus: int) -> Iterator[None]:
    """A cluster of one raylet per entry of `cpus` (the first the head), this process its driver."""
    import ray
    from ray.cluster_utils import Cluster

    saved = ADDRESS_FILE.read_bytes() if ADDRESS_FILE.is_file() else None
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": cpus[0], "include_dashboard": False})
    try:
        for n in cpus[1:]:
            cluster.add_node(num_cpus=n)
        cluster.wait_for_nodes(timeout=120)
        ray.init(address=cluster.address, logging_level="WARNING")
        yield
    finally:
        ray.shutdown()
        cluster.shutdown()
        if saved is not None:
            ADDRESS_FILE.write_bytes(saved)


def _config(workers: int, args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from service.config import load_config

    return load_config(
        None,
        [
            f"rollout.num_workers={workers}",
            f"rollout.envs_per_worker={args.envs_per_worker}",
            f"env.horizon={args.horizon}",
            "rollout.timeout_s=3600",
        ],
    )


def _params():  # type: ignore[no-untyped-def]
    from learner.config import LearnerConfig
    from learner.learner import Learner

    return Learner(OBS_DIM, ACT_DIM, LearnerConfig(), seed=0).numpy_params()


def service_rate(workers: int, cpus: tuple[int, ...], args: argparse.Namespace) -> tuple[float, set[str]]:
    """Best of 3 iterations' env steps per second of `workers` workers on raylets of `cpus` CPUs; the nodes used."""
    from service.rollout.pool import RolloutPool

    with raylets(*cpus):
        pool = RolloutPool(_config(workers, args))
        try:
            params = _params()
            pool.run_iteration(params, 0, num_episodes=2 * workers * args.envs_per_worker)  # warm-up
            episodes = max(workers, args.steps // args.horizon)
            results = [pool.run_iteration(params, i, num_episodes=episodes) for i in (1, 2, 3)]
        finally:
            pool.shutdown()
    return max(r.steps / r.seconds for r in results), set().union(*(r.episodes_per_node for r in results))


def learner_seconds(args: argparse.Namespace) -> tuple[float, int]:
    """One learner update on an iteration of --learner-episodes episodes (sampled on 2 workers, 1 raylet)."""
    from learner.batch import Batch
    from learner.learner import Learner
    from service.rollout.pool import RolloutPool

    config = _config(2, args)
    learner = Learner(OBS_DIM, ACT_DIM, config.learner, seed=0)
    with raylets(2):
        pool = RolloutPool(config)
        try:
            result = pool.run_iteration(learner.numpy_params(), 0, num_episodes=args.learner_episodes)
        finally:
            pool.shutdown()
    batch = Batch.from_episodes([r.episode for r in result.records])
    t0 = time.perf_counter()
    learner.update(batch)
    return time.perf_counter() - t0, batch.num_steps


def projection(
    per_worker: float, learner_s: float, steps: int, args: argparse.Namespace
) -> list[tuple[int, int, float, float, float]]:
    """(nodes, workers, s/iteration, hours for --iterations, speed-up over 1 node) for each --nodes.

    Sampling an iteration takes steps / (workers x per-worker rate), with at most one worker per task of
    envs_per_worker episodes (more would idle, or step fewer environments per batch); the learner's time is
    fixed. Broadcasting the policy (~100 KB) and the episodes' return trip are small against both and ignored."""
    episodes = steps // args.horizon
    useful = max(1, -(-episodes // args.envs_per_worker))
    rows = []
    base = None
    for k in args.nodes:
        workers = min(k * args.cores_per_node, useful)
        iteration = steps / (workers * per_worker) + learner_s
        base = base or iteration
        rows.append((k, workers, iteration, iteration * args.iterations / 3600, base / iteration))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--steps", type=int, default=20000, help="env steps per measured iteration")
    parser.add_argument("--horizon", type=int, default=200, help="steps per episode (paper: 200)")
    parser.add_argument("--envs-per-worker", type=int, default=8)
    parser.add_argument("--learner-episodes", type=int, default=200, help="episodes of the learner's batch (200)")
    parser.add_argument("--iterations", type=int, default=200, help="iterations of the projected run (paper: 200)")
    parser.add_argument("--cores-per-node", type=int, default=2, help="rollout workers per projected node")
    parser.add_argument(
        "--nodes", type=lambda s: [int(x) for x in s.split(",")], default=[1, 2, 4, 8, 16], help="k to project"
    )
    args = parser.parse_args()

    print(f"{args.steps} env steps per measurement, {args.horizon}-step episodes, {args.envs_per_worker} envs/worker")
    a1 = physics_limit(args.steps, 1)
    a2 = physics_limit(args.steps, 2)
    print(f"(a) physics limit, raw mj_step:  1 process {a1:8.0f} steps/s   2 processes {a2:8.0f} steps/s")
    b, _ = service_rate(1, (2,), args)
    c, _ = service_rate(2, (2,), args)
    d, nodes = service_rate(2, (1, 1), args)
    assert len(nodes) == 2, f"the 2 workers did not spread over the 2 raylets: {nodes}"
    print(f"(b) 1 worker,  1 raylet:          {b:8.0f} steps/s   b/a1 = {b / a1:.2f}")
    print(f"(c) 2 workers, 1 raylet:          {c:8.0f} steps/s   c/a2 = {c / a2:.2f}   c/b = {c / b:.2f}")
    print(f"(d) 2 workers, 2 raylets:         {d:8.0f} steps/s   d/a2 = {d / a2:.2f}   d/c = {d / c:.2f}")

    learner_s, steps = learner_seconds(args)
    per_worker = d / 2
    sample_1 = steps / (args.cores_per_node * per_worker)
    share = learner_s / (sample_1 + learner_s)
    print(
        f"learner: {learner_s:.2f} s per update on {steps} steps; on one node of {args.cores_per_node} workers "
        f"sampling takes {sample_1:.2f} s: the learner is {100 * share:.0f} % of an iteration"
    )
    print(
        f"projection, {args.iterations} iterations of {steps} steps, {per_worker:.0f} steps/s per worker (d), "
        f"{args.cores_per_node} workers per node:"
    )
    print(f"  {'nodes':>5}  {'workers':>7}  {'s/iteration':>11}  {'hours':>7}  {'speed-up':>8}")
    for k, workers, iteration, hours, speedup in projection(per_worker, learner_s, steps, args):
        print(f"  {k:>5}  {workers:>7}  {iteration:>11.2f}  {hours:>7.2f}  {speedup:>7.2f}x")
    print(
        f"  ceiling (Amdahl, sampling free): {1 / share:.2f}x over one node, {learner_s * args.iterations / 3600:.2f} "
        "h of learner updates alone"
    )


if __name__ == "__main__":
    main()
