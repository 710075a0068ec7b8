"""Rollouts without Ray: the per-worker engine that steps many environments with one batched policy.

`RolloutRunner` is what a Ray worker actor holds (see `service/rollout/pool.py`), and is usable on its own in a plain
process (benchmarks, tests). Episode k of iteration i is seeded from (run seed, i, k) alone, so an episode's
data does not depend on which worker runs it, how many workers there are, or whether it is re-run after a
worker died. With the shield, every environment's action goes through one `shield.action_shield.ActionShield`
(`BatchedRelocateEnv`, or `make_envs`' wrappers).
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import gymnasium
import numpy as np
from numpy.typing import NDArray

from learner.batch import Episode
from learner.networks import NumpyPolicy
from service.config import RunConfig
from service.rollout import buffers
from service.task.batched_env import BatchedRelocateEnv
from service.task.env import ACT_DIM, OBS_DIM, ConstrainedRelocateEnv
from shield.status import ShieldStatus
from shield.telemetry import ShieldTelemetry

#: The "iteration" index of evaluation episodes: a seed stream no training iteration uses.
EVAL_STREAM = 2**31 - 1


def episode_seeds(run_seed: int, iteration: int, index: int) -> tuple[int, int]:
    """(environment reset seed, action-noise seed) of episode `index` of `iteration`: a pure function."""
    env_seed, noise_seed = np.random.SeedSequence([run_seed, iteration, index]).generate_state(2)
    return int(env_seed), int(noise_seed)


class EpisodeRecord(NamedTuple):
    """One finished episode: the learner's `Episode` plus what the logs report about it.

    cost: Eq. 1's cost summed over the episode (with shield.learner_cost='intervention' the learner's
    `episode.costs` are the shield's intervention cost instead); violations: sum over steps of the number of
    violated constraints (cost / c: the paper's unit); violating_steps: steps with cost > 0; constrained_steps:
    steps at which the constraint was checked.
    """

    index: int  # type: ignore[assignment]  # shadows tuple.index, unused on these records
    episode: Episode
    ret: float
    cost: float
    violations: int
    violating_steps: int
    constrained_steps: int
    success: bool
    nonfinite_actions: int


class TaskResult(NamedTuple):
    records: list[EpisodeRecord]
    steps: int
    seconds: float
    shield: ShieldTelemetry | None  # merged over the runner's environments; None without the shield
    physics_seconds: float = 0.0  # of `seconds`, the time in MuJoCo's steps


def make_envs(config: RunConfig, num_envs: int) -> list[gymnasium.Env]:
    """`num_envs` single Gymnasium environments of `config` (wrapped with the shield when it is enabled; they then
    share one `ActionShield`, a slot each, for `service.task.shielded.step_envs`). The workers step a
    `BatchedRelocateEnv` instead."""
    envs: list[gymnasium.Env] = [
        ConstrainedRelocateEnv(
            constraint=config.constraint,
            nonfinite_action=config.env.nonfinite_action,
            horizon=config.env.horizon,
            plant=config.env.plant,
        )
        for _ in range(num_envs)
    ]
    if config.shield.enabled:
        from service.task.shielded import shield_envs

        return list(shield_envs(envs, config.shield))
    return envs


class RolloutRunner:
    """Steps `num_envs` environments as one batch (`BatchedRelocateEnv`); the policy sees all of them in one
    forward pass. An environment whose episode ends starts the task's next episode, or is parked."""

    def __init__(self, config: RunConfig, num_envs: int | None = None) -> None:
        self.config = config
        self.num_envs = num_envs or config.rollout.envs_per_worker
        self.env = BatchedRelocateEnv(
            self.num_envs,
            config.constraint,
            config.shield,
            nonfinite_action=config.env.nonfinite_action,
            horizon=config.env.horizon,
            plant=config.env.plant,
        )
        self.horizon = config.env.horizon
        self._policy: NumpyPolicy | None = None
        self._policy_version: object = None
        self._crash_after_steps: int | None = None
        self._hang_s = 0.0
        self._cpu: int | None = None  # the core this runner's rollouts are pinned to (`pin`)

    # -- test hook ---------------------------------------------------------------------------------------
    def inject_crash(self, after_steps: int) -> None:
        """Make the process exit abruptly (os._exit) after `after_steps` more env steps: for fault tests."""
        self._crash_after_steps = after_steps

    def inject_hang(self, seconds: float) -> None:
        """Make the next `run` sleep `seconds` before it starts (a hung worker): for timeout tests."""
        self._hang_s = seconds

    def ping(self) -> int:
        return self.num_envs

    def node_id(self) -> str:
        """The Ray node this runner's process is on ("local" outside Ray): the pool counts episodes per node."""
        import ray

        return str(ray.get_runtime_context().get_node_id()) if ray.is_initialized() else "local"

    def pin(self, rank: int) -> int:
        """Pin this runner's rollouts to one core: the `rank`-th (modulo their number) of the cores this process
        may run on; returns it. Set on the thread that runs each task, at its start (Ray's own threads stay
        free to run elsewhere). `RolloutPool(pin_cores=True)` pins worker w to rank w."""
        allowed = sorted(os.sched_getaffinity(0))
        self._cpu = allowed[rank % len(allowed)]
        os.sched_setaffinity(0, {self._cpu})
        return self._cpu

    # -- rollouts ----------------------------------------------------------------------------------------
    def set_policy(self, params: Mapping[str, NDArray[np.floating]], version: object = None) -> None:
        if version is None or version != self._policy_version:
            self._policy = NumpyPolicy(params, compiled=True)  # bit for bit the numpy pass, a third of its time
            self._policy_version = version

    def run(
        self,
        params: Mapping[str, NDArray[np.floating]],
        iteration: int,
        indices: Sequence[int],
        deterministic: bool = False,
        version: object = None,
    ) -> TaskResult:
        """Run the episodes `indices` of `iteration` to completion; return them in the order given.

        `deterministic` uses the policy mean (evaluation); otherwise actions are sampled, each episode from
        its own noise generator.
        """
        self.set_policy(params, version)
        if self._cpu is not None:
            os.sched_setaffinity(0, {self._cpu})
        if self._hang_s:
            time.sleep(self._hang_s)
            self._hang_s = 0.0
        start = time.perf_counter()
        self.env.take_physics_seconds()
        records, steps = self._run_task(iteration, list(indices), deterministic)
        seconds = time.perf_counter() - start
        return TaskResult(records, steps, seconds, self.env.reset_telemetry(), self.env.take_physics_seconds())

    def _run_task(self, iteration: int, indices: list[int], deterministic: bool) -> tuple[list[EpisodeRecord], int]:
        policy = self._policy
        assert policy is not None, "set_policy first"
        env, task, K, horizon, n = self.env, self.env.task, self.num_envs, self.horizon, len(indices)
        obs_buf = np.zeros((n, horizon, OBS_DIM), dtype=np.float32)
        act_buf = np.zeros((n, horizon, ACT_DIM), dtype=np.float32)
        rew_buf = np.zeros((n, horizon))
        cost_buf = np.zeros((n, horizon))
        last_obs = np.zeros((n, OBS_DIM), dtype=np.float32)
        # per episode of the task: length, success, non-finite actions, violations, violating and constrained steps
        tallies = np.zeros((n, 6), dtype=np.int64)
        noise = np.zeros((K, horizon, ACT_DIM), dtype=policy.dtype)
        actions = np.zeros((K, ACT_DIM), dtype=policy.dtype)
        episode = np.full(K, -1, dtype=np.int64)  # the task position of each environment's episode
        queue = iter(range(n))
        # What the learner is given: the shield's output, or the policy's own sample (the shield as environment).
        learn_executed = env.shield_config is not None and env.shield_config.learner_action == "executed"
        # The learner's cost: Eq. 1's (the task's), or c at each step whose action the shield changed (status not
        # INACTIVE: the steps shield/intervention_rate counts); the records keep Eq. 1's cost either way.
        cost_intervention = env.shield_config is not None and env.shield_config.learner_cost == "intervention"
        if cost_intervention:
            penalty = self.config.constraint.penalty
            learned_cost = np.zeros(K)
            eq1_buf = np.zeros((n, horizon))

        def begin(k: int) -> None:
            pos = next(queue, None)
            if pos is None:
                env.park(k)
                return
            env_seed, noise_seed = episode_seeds(self.config.seed, iteration, indices[pos])
            env.reset(k, env_seed)
            if not deterministic:
                # The episode's whole noise sequence at once, from its own generator: one call, not 200.
                noise[k] = np.random.default_rng(noise_seed).standard_normal((horizon, ACT_DIM))
            episode[k] = pos

        for k in range(K):
            begin(k)
        total_steps = 0
        x = np.zeros((K, OBS_DIM), dtype=np.float32)  # the live rows' observations, the policy's input
        where = np.zeros((K, 2), dtype=np.int64)  # the live rows' (task position, step)
        ended = np.zeros(K, dtype=np.int64)
        while env.live.any():
            rows = np.flatnonzero(env.live)
            live = len(rows)
            buffers.observe(env.obs, rows, episode, task.steps, obs_buf, x, where)
            a = policy.mean(x[:live])
            buffers.act(a, noise, policy.std, rows, where, not deterministic, actions)
            env.step(actions)
            learned = env.executed if learn_executed else a
            step_cost = task.cost
            if cost_intervention:
                np.multiply(env.shield_codes != ShieldStatus.INACTIVE, penalty, out=learned_cost)
                step_cost = learned_cost
                eq1_buf[where[:live, 0], where[:live, 1]] = task.cost[rows]
            n_ended = buffers.record(
                rows, where, learned, learn_executed, task.reward, step_cost, task.truncated, act_buf, rew_buf,
                cost_buf, ended,
            )  # fmt: skip
            total_steps += live
            if self._crash_after_steps is not None:
                self._crash_after_steps -= live
                if self._crash_after_steps <= 0:
                    os._exit(17)
            for k in ended[:n_ended].tolist():  # the task has no terminal states, only the horizon
                pos = episode[k]
                last_obs[pos] = env.obs[k]
                tallies[pos] = (
                    task.steps[k],
                    task.episode_success[k],
                    task.nonfinite[k],
                    task.violations_total[k],
                    task.violating_steps[k],
                    task.constrained_steps[k],
                )
                begin(k)

        records = []
        for pos, k in enumerate(indices):
            length, success, nonfinite, violations, violating, constrained = tallies[pos].tolist()
            episode_data = Episode(
                obs=obs_buf[pos, :length],
                actions=act_buf[pos, :length],
                rewards=rew_buf[pos, :length],
                costs=cost_buf[pos, :length],
                last_obs=last_obs[pos],
                terminated=False,
            )
            records.append(
                EpisodeRecord(
                    index=k,
                    episode=episode_data,
                    ret=float(rew_buf[pos, :length].sum()),
                    cost=float((eq1_buf if cost_intervention else cost_buf)[pos, :length].sum()),
                    violations=violations,
                    violating_steps=violating,
                    constrained_steps=constrained,
                    success=bool(success),
                    nonfinite_actions=nonfinite,
                )
            )
        return records, total_steps
