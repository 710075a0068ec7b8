"""The rollout service: a pool of Ray worker actors that returns exactly N unique episodes per iteration.

Like Ray's `ActorPool`, a small stateful class over `ray.wait`, plus what training needs from it:
- an iteration asks for episodes 0..N-1; tasks are fixed chunks of episode indices, so which worker runs an
  episode never changes its data (seeding is by (run seed, iteration, index), see `service/rollout/runner.py`);
- a worker that dies mid-task (killed, crashed, out of memory) loses only that task: its episodes are put back
  in the queue and re-run elsewhere, the worker is replaced, and the event is logged and counted;
- each result is accepted once per episode index, so a re-run can never duplicate data;
- every wait has a timeout: a task that runs longer than `rollout.task_timeout_s` gets its worker killed (and
  the task re-run), and an iteration that cannot finish within `rollout.timeout_s` raises `TimeoutError`;
- on a cluster, workers are spread over the nodes (unless a placement group, a sweep trial's, places them), each
  episode is counted on the node that ran it, and a node that dies is logged and counted once. A replacement
  worker gets tasks only once it runs: while it waits for a node with free CPUs (until one joins), the other
  workers carry the iteration.
"""

from __future__ import annotations

import functools
import logging
import time
from collections import deque
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np
import ray
from numpy.typing import NDArray
from ray.exceptions import GetTimeoutError, RayActorError, RayError

from service.config import RunConfig
from service.rollout import buffers
from service.rollout.runner import EpisodeRecord, RolloutRunner, TaskResult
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
    episodes_per_node: Mapping[str, int] = MappingProxyType({})  # node name (ip/id) -> episodes it ran (kept)
    nodes_alive: int = 0  # nodes of the cluster alive when the iteration ended
    nodes_lost: tuple[str, ...] = ()  # nodes with workers of this pool found dead during the iteration
    physics_seconds: float = 0.0  # wall time inside mj_step, summed over the tasks kept (s)
    busy_seconds: float = 0.0  # the tasks that returned, their wall time in the workers summed (s): against workers x
    # seconds, what the iteration's tail and the task hand-offs leave idle


class NodeWatch:
    """Which of the nodes this pool's workers ran on are dead, each counted once.

    A worker's loss is seen at once, its node's only when the GCS's health checks give up on it, which can be
    iterations later, when the worker's replacement no longer records where the lost worker ran. So a node whose
    worker was lost is watched until it is found dead (or stays watched, harmlessly, if it lives on)."""

    def __init__(self) -> None:
        self.lost: set[str] = set()
        self._watched: set[str] = set()

    def worker_lost(self, node: str | None) -> None:
        if node is not None and node not in self.lost:
            self._watched.add(node)

    def newly_dead(self, used: set[str], alive: set[str]) -> list[str]:
        """The nodes among `used` (where workers run now) and the watched ones not in `alive`, not counted
        before; from now on counted."""
        dead = sorted((used | self._watched) - alive - self.lost)
        self.lost.update(dead)
        self._watched.difference_update(dead)
        return dead


class _Task(NamedTuple):
    indices: tuple[int, ...]
    worker: int
    actor: Any
    started: float
    node: str | None  # the node of its worker


class RolloutPool:
    """`num_workers` `RolloutRunner` actors, each reserving `rollout.worker_cpus` CPUs."""

    def __init__(
        self,
        config: RunConfig,
        num_workers: int | None = None,
        runner: type[RolloutRunner] = RolloutRunner,
        pin_cores: bool = False,
    ) -> None:
        """`runner`: the workers' class, a `RolloutRunner` or a subclass (the sweep's evaluation counts more).
        `pin_cores`: pin worker w's rollouts to its node's w-th core (`RolloutRunner.pin`), replacements too;
        an experiment, off by default (on a machine shared with other work, a pinned worker cannot move away
        from a busy core)."""
        self.config = config
        self.pin_cores = pin_cores
        self.num_workers = num_workers or config.rollout.num_workers
        options: dict[str, Any] = {
            "num_cpus": config.rollout.worker_cpus,
            "max_restarts": 0,  # replaced explicitly by the pool, which knows which episodes were lost
            "max_concurrency": 1,
        }
        if ray.util.get_current_placement_group() is None:
            # Over the nodes, not packed onto the first: and a replacement goes wherever CPUs are free. (Inside a
            # placement group the group decides, and an explicit strategy would take the workers out of it.)
            options["scheduling_strategy"] = "SPREAD"
        self._actor_cls = ray.remote(runner).options(**options)
        buffers.load_kernels()  # the workers' compiled steps, compiled once here (a first use after an install)
        if config.shield.enabled:
            from service.task.shielded import load_kernels

            load_kernels(config.shield)  # once here, not in every worker at once (first use after an install)
        self.workers: list[Any] = [self._spawn() for _ in range(self.num_workers)]
        self.nodes: list[str | None] = [None] * self.num_workers  # each worker's node id, once it runs
        self._starting: dict[int, Any] = {}  # worker -> its node_id() call, for replacements not yet running
        self._names: dict[str, str] = {}  # node id -> "ip/id" as logged
        self._node_watch = NodeWatch()  # the nodes this pool had workers on, found dead
        self.total_failures = 0
        self._version = 0
        # Wait for every actor to have built its environments, so timeouts below measure rollouts only.
        try:
            nodes = ray.get([w.node_id.remote() for w in self.workers], timeout=config.rollout.start_timeout_s)
        except GetTimeoutError:
            self.shutdown()
            cpus, free = ray.cluster_resources().get("CPU", 0), ray.available_resources().get("CPU", 0)
            raise TimeoutError(
                f"{self.num_workers} rollout workers of {config.rollout.worker_cpus} CPU each did not start within "
                f"{config.rollout.start_timeout_s:.0f} s (rollout.start_timeout_s); the cluster has {cpus:g} CPUs "
                f"({free:g} free): lower rollout.num_workers or rollout.worker_cpus, or add nodes"
            ) from None
        self.nodes = list(nodes)
        if pin_cores:
            ray.get([w.pin.remote(i) for i, w in enumerate(self.workers)], timeout=config.rollout.start_timeout_s)

    def _spawn(self) -> Any:
        return self._actor_cls.remote(self.config)

    def _replace(self, worker: int, dead: Any, reason: str) -> bool:
        """Replace a dead actor; False if it was already replaced (another of its tasks failed first)."""
        if self.workers[worker] is not dead:
            return False
        node = self.nodes[worker]
        where = f" on node {self.node_name(node)}" if node is not None else ""
        log.warning("rollout worker %d%s lost (%s): replacing it and re-running its episodes", worker, where, reason)
        try:
            ray.kill(dead, no_restart=True)
        except RayError:
            pass
        self._node_watch.worker_lost(node)
        self.workers[worker] = self._spawn()
        self.nodes[worker] = None
        self._starting[worker] = self.workers[worker].node_id.remote()
        return True

    def _poll_starting(self, timeout: float = 0.0) -> int:
        """Replacements that now run join the pool; one that died before it ran is replaced again (the number
        of those is returned: they count as failures)."""
        if not self._starting:
            return 0
        refs = {ref: w for w, ref in self._starting.items()}
        ready, _ = ray.wait(list(refs), num_returns=len(refs), timeout=timeout)
        died = 0
        for ref in ready:
            w = refs[ref]
            del self._starting[w]
            try:
                self.nodes[w] = ray.get(ref)
                if self.pin_cores:
                    self.workers[w].pin.remote(w)  # before its first task (an actor runs its calls in order)
            except RayError as e:
                died += self._replace(w, self.workers[w], f"died starting: {type(e).__name__}")
        return died

    def node_name(self, node: str | None) -> str:
        """The node as logged: ip/its id's first 8 hex digits (nodes of one machine share an ip)."""
        if node is None:
            return "?"
        if node not in self._names:
            self._refresh_nodes()
        return self._names.get(node, node[:8])

    def _refresh_nodes(self) -> set[str]:
        """The ids of the nodes alive now (and the names of all the cluster has seen)."""
        alive = set()
        for n in ray.nodes():
            self._names[n["NodeID"]] = f"{n.get('NodeManagerAddress', '?')}/{n['NodeID'][:8]}"
            if n.get("Alive"):
                alive.add(n["NodeID"])
        return alive

    def _check_nodes(self, had: set[str]) -> tuple[int, tuple[str, ...]]:
        """(nodes alive, the nodes newly found dead: among `had`, where workers ran this iteration, and those
        whose workers were lost before)."""
        alive = self._refresh_nodes()
        lost = self._node_watch.newly_dead(had, alive)
        for node in lost:
            log.warning("node %s lost: its rollout workers are replaced on the nodes alive", self.node_name(node))
        return len(alive), tuple(self.node_name(n) for n in lost)

    @property
    def running_workers(self) -> int:
        """Workers that take tasks (replacements still waiting for a node are not counted)."""
        return self.num_workers - len(self._starting)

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
        physics = busy = 0.0
        shields: dict[int, ShieldTelemetry] = {}  # by the task's first episode: merged in that order, below
        start = time.perf_counter()
        deadline = start + cfg.timeout_s

        per_node: dict[str, int] = {}
        had = {node for node in self.nodes if node is not None}

        def fail(count: int, error: Exception | None) -> None:
            nonlocal failures
            failures += count
            if failures > cfg.max_worker_failures:
                raise RuntimeError(
                    f"{failures} rollout worker failures in iteration {iteration} "
                    f"(rollout.max_worker_failures={cfg.max_worker_failures}); last: {error}"
                ) from error

        while len(done) < n:
            fail(self._poll_starting(), None)
            # Keep every running worker TASKS_PER_WORKER deep.
            for w, actor in enumerate(self.workers):
                if w in self._starting:
                    continue
                load = sum(1 for t in in_flight.values() if t.actor is actor)
                while queue and load < TASKS_PER_WORKER:
                    indices = queue.popleft()
                    ref = actor.run.remote(params_ref, iteration, indices, deterministic, version)
                    in_flight[ref] = _Task(indices, w, actor, time.perf_counter(), self.nodes[w])
                    load += 1
            if not in_flight and not self._starting:
                raise RuntimeError(f"rollout pool stalled with {n - len(done)} episodes missing")  # invariant
            if in_flight:
                ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=1.0)
            else:  # every worker is a replacement waiting for a node: wait for one to run
                ready = []
                fail(self._poll_starting(timeout=1.0), None)
            for ref in ready:
                task = in_flight.pop(ref)
                # The task queued behind it on the same actor starts running now: its clock starts now.
                for other, t in in_flight.items():
                    if t.actor is task.actor:
                        in_flight[other] = t._replace(started=max(t.started, time.perf_counter()))
                try:
                    result: TaskResult = ray.get(ref, timeout=cfg.task_timeout_s)
                except (RayActorError, GetTimeoutError, RayError) as e:
                    rerun += len(task.indices)
                    queue.appendleft(task.indices)
                    fail(self._replace(task.worker, task.actor, type(e).__name__), e)
                    continue
                name = self.node_name(task.node)
                for record in result.records:
                    if record.index not in done:
                        done[record.index] = record
                        per_node[name] = per_node.get(name, 0) + 1
                steps += result.steps
                physics += result.physics_seconds
                busy += result.seconds
                if result.shield is not None:
                    shields[task.indices[0]] = result.shield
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
                    f"(rollout.timeout_s); {self.running_workers} of {self.num_workers} workers running: are the "
                    "workers alive and the cluster big enough?"
                )

        self.total_failures += failures
        records = [done[k] for k in range(n)]
        seconds = time.perf_counter() - start
        alive, lost = self._check_nodes(had | {node for node in self.nodes if node is not None})
        # Merged in episode order, not in the order results arrived: the float sums repeat to the last bit.
        shield = functools.reduce(ShieldTelemetry.merge, [shields[k] for k in sorted(shields)]) if shields else None
        return IterationResult(records, steps, seconds, failures, rerun, shield, per_node, alive, lost, physics, busy)

    def shutdown(self) -> None:
        for w in self.workers:
            try:
                ray.kill(w, no_restart=True)
            except RayError:
                pass
        self.workers = []
