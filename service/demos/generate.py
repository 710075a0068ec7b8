"""Demonstrations from the scripted expert: seeded episodes, kept when successful, until enough are collected."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import numpy as np

from service.demos.episodes import STATE_KEYS, DemoEpisode, DemoSet, make_episode
from service.task.batch import SUCCESS_MIN_STEPS
from service.task.expert import ExpertGains, ScriptedExpert


def episode_seed(seed: int, k: int) -> int:
    """Reset seed of attempt k of a run seeded `seed` (independent streams via numpy's SeedSequence)."""
    return int(np.random.SeedSequence([seed, k]).generate_state(1, dtype=np.uint32)[0])


def rollout_expert(
    env: Any, expert: ScriptedExpert, seed: int, action_noise: float = 0.0
) -> tuple[DemoEpisode, dict[str, Any]]:
    """One seeded episode of the expert in `env`; returns the episode and stats (violations, lift step).

    With `action_noise` = sigma > 0 the environment executes clip(a + sigma * N(0, I), -1, 1) while the episode
    records the expert's own action a (DART, Laskey et al. 2017): the expert then demonstrates how to recover
    from the perturbed states a noisy learner will visit, instead of only its own narrow path. The noise is
    seeded from (seed, 1), so the same arguments give the same episode.
    """
    if not action_noise >= 0:
        raise ValueError(f"action_noise must be >= 0, got {action_noise}")
    noise_rng = np.random.default_rng([seed, 1])
    obs, _ = env.reset(seed=seed)
    full = env.get_env_state()
    state = {k: np.asarray(full[k], dtype=np.float64).copy() for k in STATE_KEYS}
    expert.reset(env)
    observations, actions, rewards = [], [], []
    violations, lift_step, success_steps = 0, None, 0
    for t in range(env.horizon):
        action = expert.act(env)
        observations.append(obs)
        actions.append(action)
        if action_noise > 0:
            action = np.clip(action + action_noise * noise_rng.standard_normal(action.shape), -1.0, 1.0)
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        violations += info["violations"]
        success_steps += bool(info["success"])
        if lift_step is None and env.ball_pos[2] > env.constraint.lift_height:
            lift_step = t
        if terminated or truncated:
            break
    episode = make_episode(observations, actions, rewards, state, success_steps > SUCCESS_MIN_STEPS, seed)
    stats = {"violations": violations, "lift_step": lift_step, "success_steps": success_steps}
    return episode, stats


def _default_env() -> Any:
    from service.task.env import ConstrainedRelocateEnv

    return ConstrainedRelocateEnv()


def generate_demos(
    episodes: int,
    seed: int = 0,
    only_successful: bool = True,
    max_attempts: int | None = None,
    gains: ExpertGains | None = None,
    env_factory: Callable[[], Any] | None = None,
    progress: bool = False,
    action_noise: float = 0.0,
) -> DemoSet:
    """Roll out the scripted expert until `episodes` demos are collected (only successful ones by default).

    `action_noise` perturbs the executed actions, not the recorded ones (see `rollout_expert`).

    Attempt k resets with `episode_seed(seed, k)`, so the same arguments give identical demos. With
    `only_successful`, failed attempts are skipped, up to `max_attempts` attempts in all (default
    2 * episodes + 10); running out raises a RuntimeError.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    limit = max_attempts if max_attempts is not None else 2 * episodes + 10
    if limit < episodes:
        raise ValueError(f"max_attempts ({limit}) must be >= episodes ({episodes})")
    env = (env_factory or _default_env)()
    expert = ScriptedExpert(gains)
    kept: list[DemoEpisode] = []
    attempts = 0
    bar = _progress(episodes, progress)
    try:
        while len(kept) < episodes:
            if attempts >= limit:
                raise RuntimeError(
                    f"collected {len(kept)} of {episodes} successful demos in {attempts} attempts "
                    f"(max_attempts={limit}); raise max_attempts or pass only_successful=False"
                )
            episode, _ = rollout_expert(env, expert, episode_seed(seed, attempts), action_noise)
            attempts += 1
            bar.set_postfix(attempts=attempts, refresh=False)
            if episode.success or not only_successful:
                kept.append(episode)
                bar.update(1)
    finally:
        bar.close()
        env.close()
    metadata = {
        "generator": f"{ScriptedExpert.__module__}.{ScriptedExpert.__qualname__}",
        "gains": asdict(expert.gains),
        "seed": seed,
        "env_id": _env_id(env),
        "attempts": attempts,
        "only_successful": only_successful,
        "action_noise": action_noise,
        "seed_rule": "attempt k resets with SeedSequence([seed, k]).generate_state(1, uint32)[0]",
    }
    return DemoSet(kept, metadata)


def _env_id(env: Any) -> str | None:
    spec = getattr(env, "spec", None)
    if spec is not None:
        return str(spec.id)
    from service.task.env import ENV_ID, ConstrainedRelocateEnv

    return ENV_ID if isinstance(env, ConstrainedRelocateEnv) else type(env).__qualname__


def _progress(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    # disable=None: tqdm draws only on a terminal, so a log file gets no carriage-return bar.
    return tqdm(total=total, desc="demos", unit="ep", disable=None if enabled else True)
