"""Rollouts without Ray: the per-worker engine that steps many environments with one batched policy.

`RolloutRunner` is what a Ray worker actor holds (see `service/pool.py`), and is usable on its own in a plain
process (benchmarks, tests, `dexsafe eval --local`). Episode k of iteration i is seeded from
(run seed, i, k) alone, so an episode's data does not depend on which worker runs it, how many workers there
are, or whether it is re-run after a worker died.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import gymnasium
import numpy as np
from numpy.typing import NDArray

from learner.batch import Episode
from learner.networks import NumpyPolicy
from service.config import RunConfig
from service.env import ACT_DIM, OBS_DIM, ConstrainedRelocateEnv
from shield.telemetry import ShieldTelemetry

#: The "iteration" index of evaluation episodes: a seed stream no training iteration uses.
EVAL_STREAM = 2**31 - 1


def episode_seeds(run_seed: int, iteration: int, index: int) -> tuple[int, int]:
    """(environment reset seed, action-noise seed) of episode `index` of `iteration`: a pure function."""
    env_seed, noise_seed = np.random.SeedSequence([run_seed, iteration, index]).generate_state(2)
    return int(env_seed), int(noise_seed)


class EpisodeRecord(NamedTuple):
    """One finished episode: the learner's `Episode` plus what the logs report about it.

    violations: sum over steps of the number of violated constraints (cost / c: the paper's unit);
    violating_steps: steps with cost > 0; constrained_steps: steps at which the constraint was checked.
    """

    index: int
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


def make_envs(config: RunConfig, num_envs: int) -> list[gymnasium.Env]:
    """A worker's environments. With the shield enabled they share one compiled shield (a slot each), so that
    each step shields all their actions in one call (`service.shielded.step_envs`)."""
    envs: list[gymnasium.Env] = [
        ConstrainedRelocateEnv(
            constraint=config.constraint, nonfinite_action=config.env.nonfinite_action, horizon=config.env.horizon
        )
        for _ in range(num_envs)
    ]
    if config.shield.enabled:
        from service.shielded import shield_envs

        return list(shield_envs(envs, config.shield))
    return envs


class RolloutRunner:
    """Steps `num_envs` environments in lock-step; the policy sees all of them in one forward pass."""

    def __init__(self, config: RunConfig, num_envs: int | None = None) -> None:
        self.config = config
        self.num_envs = num_envs or config.rollout.envs_per_worker
        self.envs = make_envs(config, self.num_envs)
        if config.shield.enabled:
            from service.shielded import step_envs

            self._step_envs = step_envs
        self.horizon = config.env.horizon
        self._policy: NumpyPolicy | None = None
        self._policy_version: object = None
        self._crash_after_steps: int | None = None
        self._hang_s = 0.0

    # -- test hook ---------------------------------------------------------------------------------------
    def inject_crash(self, after_steps: int) -> None:
        """Make the process exit abruptly (os._exit) after `after_steps` more env steps: for fault tests."""
        self._crash_after_steps = after_steps

    def inject_hang(self, seconds: float) -> None:
        """Make the next `run` sleep `seconds` before it starts (a hung worker): for timeout tests."""
        self._hang_s = seconds

    @staticmethod
    def _step_envs(envs: list[gymnasium.Env], actions: NDArray) -> list[tuple]:
        """Step each environment with its row of actions (the shielded runner's replaces this: one shield call
        for all of them)."""
        return [env.step(a) for env, a in zip(envs, actions, strict=True)]

    def ping(self) -> int:
        return self.num_envs

    # -- rollouts ----------------------------------------------------------------------------------------
    def set_policy(self, params: Mapping[str, NDArray[np.floating]], version: object = None) -> None:
        if version is None or version != self._policy_version:
            self._policy = NumpyPolicy(params)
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
        its own noise generator. Episodes run in waves of `num_envs`.
        """
        self.set_policy(params, version)
        if self._hang_s:
            time.sleep(self._hang_s)
            self._hang_s = 0.0
        start = time.perf_counter()
        records: list[EpisodeRecord] = []
        steps = 0
        for wave in range(0, len(indices), self.num_envs):
            chunk = list(indices[wave : wave + self.num_envs])
            recs, n = self._run_wave(iteration, chunk, deterministic)
            records.extend(recs)
            steps += n
        return TaskResult(records, steps, time.perf_counter() - start, self._shield_telemetry())

    def _run_wave(self, iteration: int, indices: list[int], deterministic: bool) -> tuple[list[EpisodeRecord], int]:
        policy = self._policy
        assert policy is not None, "set_policy first"
        n, horizon = len(indices), self.horizon
        envs = self.envs[:n]
        obs_buf = np.zeros((n, horizon, OBS_DIM), dtype=np.float32)
        act_buf = np.zeros((n, horizon, ACT_DIM), dtype=np.float32)
        rew_buf = np.zeros((n, horizon))
        cost_buf = np.zeros((n, horizon))
        lengths = np.zeros(n, dtype=np.int64)
        last_obs = np.zeros((n, OBS_DIM), dtype=np.float32)

        current = np.zeros((n, OBS_DIM))
        noise = np.zeros((n, horizon, ACT_DIM), dtype=policy.dtype)
        for j, (env, k) in enumerate(zip(envs, indices, strict=True)):
            env_seed, noise_seed = episode_seeds(self.config.seed, iteration, k)
            current[j], _ = env.reset(seed=env_seed)
            if not deterministic:
                # The episode's whole noise sequence at once, from its own generator: one call, not 200.
                noise[j] = np.random.default_rng(noise_seed).standard_normal((horizon, ACT_DIM))
        # Per-episode tallies as Python lists: numpy scalar updates cost more than the arithmetic.
        viol, viol_steps, constrained = [0] * n, [0] * n, [0] * n
        success, terminated, nonfinite = [False] * n, [False] * n, [0] * n
        active = list(range(n))
        total_steps = 0
        t = 0
        while active:
            actions = policy.mean(current[active])
            if not deterministic:
                actions += noise[active, t] * policy.std
            still_active = []
            stepped = self._step_envs([envs[j] for j in active], actions)
            for row, j in enumerate(active):
                obs_buf[j, t] = current[j]
                obs, reward, term, trunc, info = stepped[row]
                executed = info.get("executed_action")  # the shield's action, when there is a shield
                act_buf[j, t] = actions[row] if executed is None else executed
                rew_buf[j, t] = reward
                cost_buf[j, t] = info["cost"]
                v = info["violations"]
                viol[j] += v
                viol_steps[j] += v > 0
                constrained[j] += info["constraint_active"]
                current[j] = obs
                if term or trunc or t + 1 >= horizon:
                    lengths[j] = t + 1
                    terminated[j] = term
                    success[j] = info["episode_success"]
                    nonfinite[j] = info["nonfinite_actions"]
                    last_obs[j] = obs
                else:
                    still_active.append(j)
            total_steps += len(active)
            t += 1
            if self._crash_after_steps is not None:
                self._crash_after_steps -= len(active)
                if self._crash_after_steps <= 0:
                    import os

                    os._exit(17)
            active = still_active

        records = []
        for j, k in enumerate(indices):
            length = int(lengths[j])
            episode = Episode(
                obs=obs_buf[j, :length],
                actions=act_buf[j, :length],
                rewards=rew_buf[j, :length],
                costs=cost_buf[j, :length],
                last_obs=last_obs[j],
                terminated=bool(terminated[j]),
            )
            records.append(
                EpisodeRecord(
                    index=k,
                    episode=episode,
                    ret=float(rew_buf[j, :length].sum()),
                    cost=float(cost_buf[j, :length].sum()),
                    violations=int(viol[j]),
                    violating_steps=int(viol_steps[j]),
                    constrained_steps=int(constrained[j]),
                    success=bool(success[j]),
                    nonfinite_actions=int(nonfinite[j]),
                )
            )
        return records, total_steps

    def _shield_telemetry(self) -> ShieldTelemetry | None:
        """Shield statistics since the last call, merged over this runner's environments (None: no shield)."""
        if not self.config.shield.enabled:
            return None
        parts = [env.reset_telemetry() for env in self.envs]  # type: ignore[attr-defined]
        merged = parts[0]
        for p in parts[1:]:
            merged = merged.merge(p)
        return merged
