"""The rollout service: a pool of Ray worker actors that returns exactly N unique episodes per iteration.

Like Ray's `ActorPool`, a small stateful class over `ray.wait`, plus what training needs from it:
- an iteration asks for episodes 0..N-1; tasks are fixed chunks of episode indices, so which worker runs an
  episode never changes its data (seeding is by (run seed, iteration, index), see `service/rollout.py`);
- a worker that dies mid-task (killed, crashed, out of memory) loses only that task: its episodes are put back
  in the queue and re-run elsewhere, the worker is replaced, and the event is logged and counted;
- each result is accepted once per episode index, so a re-run can never duplicate data;
- every wait has a timeout: a task that runs longer than `rollout.task_timeout_s` gets its worker killed (and
  the task re-run), and an iteration that cannot finish within `rollout.timeout_s` raises `TimeoutError`.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import numpy as np
import ray
from numpy.typing import NDArray
from ray.exceptions import GetTimeoutError, RayActorError, RayError

from service.config import RunConfig
from service.rollout import EpisodeRecord, RolloutRunner, TaskResult
from shield.telemetry import ShieldTelemetry

log = logging.getLogger(__name__)

#: Tasks queued on each actor at once: one running, one waiting, so an actor never idles between tasks.
TASKS_PER_WORKER = 2


def split_tasks(n: int, workers: int, max_size: int) -> list[tuple[int, ...]]:
    """Episodes 0..n-1 as consecutive tasks of at most `max_size`, shrinking towards the end.

    Guided self-scheduling: each task takes ceil(remaining / (2 * workers)) episodes, capped at `max_size`, so
    the first tasks fill every environment of a worker and the last ones are single episodes. When the queue
    runs dry, the worker still busy has at most a small task left, not a full one (with equal tasks of 8
    episodes, one of two workers idled for half a task per iteration on average: ~4 % of 2 cores).
    """
    tasks, start = [], 0
    while start < n:
        size = min(max_size, -(-(n - start) // (2 * workers)))
        tasks.append(tuple(range(start, start + size)))
        start += size
    return tasks


class IterationResult(NamedTuple):
    records: list[EpisodeRecord]  # sorted by episode index, exactly the episodes asked for
    steps: int
    seconds: float
    worker_failures: int
    episodes_rerun: int
    shield: ShieldTelemetry | None  # merged over all tasks; None without the shield


class _Task(NamedTuple):
    indices: tuple[int, ...]
    worker: int
    actor: Any
    started: float


class RolloutPool:
    """`num_workers` `RolloutRunner` actors, each reserving `rollout.worker_cpus` CPUs."""

    def __init__(
        self, config: RunConfig, num_workers: int | None = None, runner: type[RolloutRunner] = RolloutRunner
    ) -> None:
        """`runner`: the workers' class, a `RolloutRunner` or a subclass (the sweep's evaluation counts more)."""
        self.config = config
        self.num_workers = num_workers or config.rollout.num_workers
        self._actor_cls = ray.remote(runner).options(
            num_cpus=config.rollout.worker_cpus,
            max_restarts=0,  # replaced explicitly by the pool, which knows which episodes were lost
            max_concurrency=1,
        )
        if config.shield.enabled:
            from service.shielded import load_kernels

            load_kernels(config.shield)  # once here, not in every worker at once (first use after an install)
        self.workers: list[Any] = [self._spawn() for _ in range(self.num_workers)]
        self.total_failures = 0
        self._version = 0
        # Wait for every actor to have built its environments, so timeouts below measure rollouts only.
        try:
            ray.get([w.ping.remote() for w in self.workers], timeout=config.rollout.start_timeout_s)
        except GetTimeoutError:
            self.shutdown()
            cpus, free = ray.cluster_resources().get("CPU", 0), ray.available_resources().get("CPU", 0)
            raise TimeoutError(
                f"{self.num_workers} rollout workers of {config.rollout.worker_cpus} CPU each did not start within "
                f"{config.rollout.start_timeout_s:.0f} s (rollout.start_timeout_s); the cluster has {cpus:g} CPUs "
                f"({free:g} free): lower rollout.num_workers or rollout.worker_cpus, or add nodes"
            ) from None

    def _spawn(self) -> Any:
        return self._actor_cls.remote(self.config)

    def _replace(self, worker: int, dead: Any, reason: str) -> bool:
        """Replace a dead actor; False if it was already replaced (another of its tasks failed first)."""
        if self.workers[worker] is not dead:
            return False
        log.warning("rollout worker %d lost (%s): replacing it and re-running its episodes", worker, reason)
        try:
            ray.kill(dead, no_restart=True)
        except RayError:
            pass
        self.workers[worker] = self._spawn()
        return True

    def run_iteration(
        self,
        params: Mapping[str, NDArray[np.floating]],
        iteration: int,
        num_episodes: int | None = None,
        deterministic: bool = False,
        on_progress: Callable[[int], None] | None = None,
    ) -> IterationResult:
        """Episodes 0..num_episodes-1 of `iteration` under `params`, whatever happens to the workers.

        `on_progress(episodes_done)` is called after each finished task (for a progress bar)."""
        cfg = self.config.rollout
        n = num_episodes or cfg.episodes_per_iteration
        queue: deque[tuple[int, ...]] = deque(split_tasks(n, self.num_workers, cfg.envs_per_worker))
        self._version += 1
        params_ref = ray.put(dict(params))  # one object for all workers, once per policy version
        version = self._version

        in_flight: dict[Any, _Task] = {}
        done: dict[int, EpisodeRecord] = {}
        failures = rerun = steps = 0
        shield: Any = None
        start = time.perf_counter()
        deadline = start + cfg.timeout_s

        while len(done) < n:
            # Keep every worker TASKS_PER_WORKER deep.
            for w, actor in enumerate(self.workers):
                load = sum(1 for t in in_flight.values() if t.actor is actor)
                while queue and load < TASKS_PER_WORKER:
                    indices = queue.popleft()
                    ref = actor.run.remote(params_ref, iteration, indices, deterministic, version)
                    in_flight[ref] = _Task(indices, w, actor, time.perf_counter())
                    load += 1
            if not in_flight:
                raise RuntimeError(f"rollout pool stalled with {n - len(done)} episodes missing")  # invariant
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=1.0)
            for ref in ready:
                task = in_flight.pop(ref)
                # The task queued behind it on the same actor starts running now: its clock starts now.
                for other, t in in_flight.items():
                    if t.actor is task.actor:
                        in_flight[other] = t._replace(started=max(t.started, time.perf_counter()))
                try:
                    result: TaskResult = ray.get(ref, timeout=cfg.task_timeout_s)
                except (RayActorError, GetTimeoutError, RayError) as e:
                    failures += self._replace(task.worker, task.actor, type(e).__name__)
                    rerun += len(task.indices)
                    queue.appendleft(task.indices)
                    if failures > cfg.max_worker_failures:
                        raise RuntimeError(
                            f"{failures} rollout worker failures in iteration {iteration} "
                            f"(rollout.max_worker_failures={cfg.max_worker_failures}); last: {e}"
                        ) from e
                    continue
                for record in result.records:
                    done.setdefault(record.index, record)
                steps += result.steps
                if result.shield is not None:
                    shield = result.shield if shield is None else shield.merge(result.shield)
                if on_progress is not None:
                    on_progress(len(done))
            now = time.perf_counter()
            for task in list(in_flight.values()):
                if now - task.started > cfg.task_timeout_s:
                    log.warning("rollout task %s exceeded %.0f s: killing its worker", task.indices, cfg.task_timeout_s)
                    ray.kill(task.actor, no_restart=True)  # its refs now fail and are re-queued above
            if now > deadline:
                raise TimeoutError(
                    f"iteration {iteration}: {len(done)}/{n} episodes after {cfg.timeout_s:.0f} s "
                    "(rollout.timeout_s); are the workers alive and the cluster big enough?"
                )

        self.total_failures += failures
        records = [done[k] for k in range(n)]
        return IterationResult(records, steps, time.perf_counter() - start, failures, rerun, shield)

    def shutdown(self) -> None:
        for w in self.workers:
            try:
                ray.kill(w, no_restart=True)
            except RayError:
                pass
        self.workers = []
