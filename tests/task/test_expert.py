"""The scripted expert: it grasps and relocates the ball, deterministically, on both env front-ends."""

from __future__ import annotations

import contextlib
import io

import numpy as np
import pytest

from service.task.env import ConstrainedRelocateEnv
from service.task.expert import ExpertGains, Phase, ScriptedExpert

pytestmark = pytest.mark.mujoco


def run_episode(env, expert: ScriptedExpert, seed: int) -> tuple[int, list[np.ndarray], set[Phase]]:
    """Steps with the ball within 0.1 m of the target, the actions, and the phases visited."""
    env.reset(seed=seed)
    expert.reset(env)
    success_steps, actions, phases = 0, [], set()
    for _ in range(200):
        a = expert.act(env)
        actions.append(a)
        phases.add(expert.phase)
        _, _, _, _, info = env.step(a)
        success_steps += bool(info["success"])
    return success_steps, actions, phases


def test_expert_succeeds_on_most_seeded_episodes() -> None:
    """3 seeded episodes, at least 2 successes (> 25 steps at the target); the 100-episode figure is in
    benchmarks/bench_expert.py."""
    env = ConstrainedRelocateEnv()
    expert = ScriptedExpert()
    results = [run_episode(env, expert, seed) for seed in (0, 1, 2)]
    assert sum(steps > 25 for steps, _, _ in results) >= 2
    assert all(Phase.CARRY in phases for _, _, phases in results)


def test_actions_are_in_range_and_deterministic() -> None:
    env = ConstrainedRelocateEnv()
    _, first, _ = run_episode(env, ScriptedExpert(), seed=7)
    _, second, _ = run_episode(env, ScriptedExpert(), seed=7)
    a = np.array(first)
    assert a.shape == (200, 30)
    assert np.all(np.abs(a) <= 1.0)
    np.testing.assert_array_equal(a, np.array(second))


def test_works_on_gymnasium_robotics_env() -> None:
    """Smoke test: the expert only needs model, data, act_mean, act_rng, so the raw env runs it."""
    with contextlib.redirect_stderr(io.StringIO()):
        from gymnasium_robotics.envs.adroit_hand.adroit_relocate import AdroitHandRelocateEnv
    env = AdroitHandRelocateEnv().unwrapped
    steps, _, _ = run_episode(env, ScriptedExpert(), seed=0)
    assert steps > 25


def test_act_before_reset_is_an_error() -> None:
    env = ConstrainedRelocateEnv()
    env.reset(seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        ScriptedExpert().act(env)


def test_gains_are_frozen() -> None:
    gains = ExpertGains()
    with pytest.raises(AttributeError):
        gains.natural_freq = 1.0  # type: ignore[misc]


def test_a_slipped_ball_is_grasped_again() -> None:
    """Knock the ball out of the hand during CARRY: the expert goes back to APPROACH and counts a re-grasp."""
    import mujoco

    env = ConstrainedRelocateEnv()
    expert = ScriptedExpert()
    env.reset(seed=0)
    expert.reset(env)
    for _ in range(200):
        env.step(expert.act(env))
        if expert.phase is Phase.CARRY:
            break
    assert expert.phase is Phase.CARRY
    ball_x = env.model.joint("OBJTx").qposadr[0]
    env.data.qpos[ball_x] += 0.2  # 20 cm sideways, out of the hand
    mujoco.mj_forward(env.model, env.data)
    expert.act(env)
    assert expert.phase is Phase.APPROACH
    assert expert.regrasps == 1
