"""The rollout workers' batched environment against the Gymnasium environment stepped one at a time.

Bit for bit (assert_array_equal, ==): observations, rewards, costs, the constraint's geometry and activity,
success and the episode tallies, for every constraint option, shield off and on, with resets and parked
environments in between. The Gymnasium environment's reward and cost are in turn checked against a scalar
oracle written from the paper's formulas (Eq. 1 and DAPG's reward), one point at a time.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from learner.config import LearnerConfig
from learner.learner import Learner
from learner.networks import NumpyPolicy
from service.config import load_config
from service.rollout.runner import RolloutRunner, episode_seeds
from service.task.batched_env import BatchedRelocateEnv
from service.task.env import ConstrainedRelocateEnv
from service.task.expert import ScriptedExpert
from service.task.shielded import ShieldedEnv
from shield.config import ConstraintConfig, ShieldConfig
from shield.geometry import CylinderGeometry
from shield.status import ShieldStatus

pytestmark = pytest.mark.mujoco

OPTIONS = [
    dict(axial=axial, far_end=far_end, active=active, radius=0.03)
    for axial, far_end, active in itertools.product(
        ("normalized", "metres"), ("initial_ball", "current_ball"), ("until_lift", "while_on_table", "always")
    )
]


@pytest.fixture(scope="module")
def episodes() -> list[tuple[int, np.ndarray]]:
    """(reset seed, 200 actions): two scripted-expert episodes (they lift the ball and hold it at the target,
    so the constraint switches off and the episodes succeed) and one of random actions past the [-1, 1] box."""
    env, expert, out = ConstrainedRelocateEnv(), ScriptedExpert(), []
    for seed in (0, 1):
        env.reset(seed=seed)
        expert.reset(env)
        actions = []
        for _ in range(200):
            actions.append(expert.act(env))
            env.step(actions[-1])
        out.append((seed, np.array(actions)))
    out.append((2, np.random.default_rng(2).uniform(-1.3, 1.3, (200, 30))))
    env.close()
    return out


def oracle(constraint: ConstraintConfig, geometry: CylinderGeometry, env: ConstrainedRelocateEnv, lifted: bool):
    """(reward, cost, violations, d, t, active, lifted) of the env's current state, one point at a time."""
    c = constraint
    palm, ball, target = env.palm_pos, env.ball_pos, env.target_pos
    pb, pt, bt = (math.hypot(*(u - v)) for u, v in ((palm, ball), (palm, target), (ball, target)))
    reward = -0.1 * pb
    if ball[2] > c.lift_height:
        reward += 1.0 - 0.5 * pt - 0.5 * bt
    if bt < 0.1:
        reward += 10.0
    if bt < 0.05:
        reward += 20.0
    if c.far_end == "current_ball" and np.linalg.norm(ball - geometry.x_h) >= 1e-9:
        geometry = CylinderGeometry(geometry.x_h, ball, c.radius, c.t_min, c.t_max, c.axial)
    lifted = lifted or bool(ball[2] > c.lift_height)
    active = {"until_lift": not lifted, "while_on_table": bool(ball[2] <= c.lift_height), "always": True}[c.active]
    d, t = geometry.point(palm)
    violations = int(d > c.radius) + int(t < c.t_min or t > c.t_max) if active else 0
    return reward, c.penalty * violations, violations, d, t, active, lifted


def single_episode(env, seed: int, actions: np.ndarray, check_oracle: bool = True) -> dict[str, list]:
    """Step `env` (a ConstrainedRelocateEnv, or a ShieldedEnv around one) through `actions` from reset `seed`."""
    obs, info = env.reset(seed=seed)
    base = env.unwrapped
    out: dict[str, list] = {k: [] for k in ("obs", "reward", "cost", "violations", "d", "t", "active", "success")}
    out |= {"info": [], "reset_obs": obs}
    lifted = False
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        assert not terminated
        if check_oracle:
            r, c, v, d, t, active, lifted = oracle(base.constraint, base.geometry, base, lifted)
            assert (reward, info["cost"], info["violations"]) == (r, c, v)
            assert (info["radial_distance"], info["axial_t"], info["constraint_active"]) == (d, t, active)
        values = (obs, reward, info["cost"], info["violations"], info["radial_distance"], info["axial_t"],
                  info["constraint_active"], info["success"])  # fmt: skip
        for key, value in zip(out, values, strict=False):  # out's last keys are filled below
            out[key].append(value)
        out["info"].append(info)
    out["truncated"] = truncated
    return out


def check_row(batched: BatchedRelocateEnv, k: int, want: dict[str, list], t: int) -> None:
    """Row k of the batched env's last step equals step t of the single episode `want`."""
    task = batched.task
    np.testing.assert_array_equal(batched.obs[k], want["obs"][t])
    got = (task.reward[k], task.cost[k], task.violations[k], task.radial[k], task.axial[k], task.active[k])
    expected = tuple(want[key][t] for key in ("reward", "cost", "violations", "d", "t", "active"))
    assert got == expected, (k, t)
    info = want["info"][t]
    assert task.success[k] == info["success"] and task.success_steps[k] == info["success_steps"]
    assert task.episode_success[k] == info["episode_success"]
    assert task.nonfinite[k] == info["nonfinite_actions"] and task.steps[k] == t + 1


def tallies(want: dict[str, list]) -> tuple[int, int, int]:
    v = np.array(want["violations"])
    return int(v.sum()), int((v > 0).sum()), int(np.sum(want["active"]))


@pytest.mark.parametrize("option", OPTIONS, ids=lambda o: "-".join(str(v) for v in o.values()))
def test_same_episodes_as_the_single_env(episodes, option) -> None:
    """Three environments stepped together give each step of each episode exactly as the single env does."""
    constraint = ConstraintConfig(**option)
    wants = [single_episode(ConstrainedRelocateEnv(constraint=constraint), s, a) for s, a in episodes]
    batched = BatchedRelocateEnv(len(episodes), constraint)
    for k, (seed, _) in enumerate(episodes):
        np.testing.assert_array_equal(batched.reset(k, seed), wants[k]["reset_obs"])
    actions = np.stack([a for _, a in episodes], axis=1)  # [200, K, 30]
    for t, row in enumerate(actions):
        batched.step(row)
        for k in range(len(episodes)):
            check_row(batched, k, wants[k], t)
    task = batched.task
    for k, want in enumerate(wants):
        assert (task.violations_total[k], task.violating_steps[k], task.constrained_steps[k]) == tallies(want)
        assert task.truncated[k] and want["truncated"]
    # The seeded episodes reach what the options tell apart: a lift, success, violations, both axial ends.
    assert any(want["info"][-1]["episode_success"] for want in wants)
    assert any(not all(want["active"]) for want in wants) or option["active"] == "always"
    assert all(sum(want["violations"]) > 0 for want in wants[2:])
    batched.close()


def _snapshot(batched: BatchedRelocateEnv, k: int) -> tuple:
    task = batched.task
    fields = (task.reward, task.cost, task.violations, task.radial, task.axial, task.active, task.success_steps)
    return (batched.obs[k].copy(), *(f[k].item() for f in fields))


def test_resets_and_parked_environments_leave_the_others_alone() -> None:
    """Environments start, finish and sit idle at different times (horizon 12; env 2 idles from step 13 to 16,
    then starts again): every step of every episode is still the single environment's, and a parked
    environment's state does not move."""
    constraint = ConstraintConfig(radius=0.05)
    actions = np.random.default_rng(5).uniform(-1, 1, (40, 3, 30))
    starts = {(0, 0), (3, 1), (1, 2), (17, 2)}  # (step, env)
    batched = BatchedRelocateEnv(3, constraint, horizon=12)
    running: dict[int, tuple[int, list]] = {}  # env -> (start step, snapshots of its current episode)
    finished: list[tuple[int, int, list]] = []
    for t in range(40):
        for k in range(3):
            if (t, k) in starts:
                batched.reset(k, 100 + t)
                running[k] = (t, [])
        frozen = {k: batched.envs[k].data.qpos.copy() for k in range(3) if not batched.live[k]}
        batched.step(actions[t])
        for k, qpos in frozen.items():
            np.testing.assert_array_equal(batched.envs[k].data.qpos, qpos)
        for k in np.flatnonzero(batched.live).tolist():
            running[k][1].append(_snapshot(batched, k))
            if batched.task.truncated[k]:
                finished.append((k, *running.pop(k)))
                batched.park(k)
    assert sorted(k for k, *_ in finished) == [0, 1, 2, 2] and not batched.live.any()
    for k, start, got in finished:
        single = ConstrainedRelocateEnv(constraint=constraint, horizon=12)
        want = single_episode(single, 100 + start, actions[start : start + 12, k])
        assert len(got) == 12
        for t, (obs, *rest) in enumerate(got):
            np.testing.assert_array_equal(obs, want["obs"][t])
            keys = ("reward", "cost", "violations", "d", "t", "active")
            assert tuple(rest) == (*(want[key][t] for key in keys), want["info"][t]["success_steps"])
    batched.close()


def test_nonfinite_actions_hold_or_raise() -> None:
    """'hold' replaces a NaN row by the hold action and counts it, as the single env does; 'raise' refuses the
    step before any environment moves."""
    constraint = ConstraintConfig()
    actions = np.random.default_rng(3).uniform(-1, 1, (8, 2, 30))
    actions[2, 1, 5] = np.nan
    actions[5, 0] = np.inf
    batched = BatchedRelocateEnv(2, constraint, nonfinite_action="hold")
    wants = [
        single_episode(ConstrainedRelocateEnv(constraint=constraint, nonfinite_action="hold"), k, actions[:, k])
        for k in (0, 1)
    ]
    for k in (0, 1):
        batched.reset(k, k)
    for t in range(8):
        batched.step(actions[t])
        for k in (0, 1):
            check_row(batched, k, wants[k], t)
    assert batched.task.nonfinite.tolist() == [1, 1]
    np.testing.assert_array_equal(batched.executed, actions[7])  # executed: what the policy sent (no shield)

    strict = BatchedRelocateEnv(2, constraint)
    for k in (0, 1):
        strict.reset(k, k)
    before = [env.data.qpos.copy() for env in strict.envs]
    with pytest.raises(ValueError, match=r"non-finite action components at indices \[5\]"):
        strict.step(actions[2])
    for env, qpos in zip(strict.envs, before, strict=True):
        np.testing.assert_array_equal(env.data.qpos, qpos)
    with pytest.raises(ValueError, match="shape"):
        strict.step(np.zeros((3, 30)))


def _shielded_single(constraint: ConstraintConfig, config: ShieldConfig, seed: int, actions: np.ndarray):
    env = ShieldedEnv(ConstrainedRelocateEnv(constraint=constraint, nonfinite_action="hold"), config)
    want = single_episode(env, seed, actions, check_oracle=False)
    return want, env.reset_telemetry()


@pytest.mark.parametrize(
    ("option", "backend", "steps"),
    [
        ({}, "compiled", 60),
        ({"far_end": "current_ball", "active": "while_on_table"}, "compiled", 60),
        ({"axial": "metres", "active": "always"}, "python", 12),
    ],
)
def test_shielded_batch_equals_shielded_single_envs(option, backend, steps) -> None:
    """With the shield: executed actions, statuses, corrections, observations, costs and the merged telemetry
    equal independent ShieldedEnvs stepped one at a time (each with its own shield); a NaN row falls back."""
    constraint = ConstraintConfig(radius=0.05, **option)
    config = ShieldConfig(enabled=True, backend=backend)
    actions = np.random.default_rng(4).uniform(-1, 1, (steps, 3, 30))
    actions[7, 1, 2] = np.nan  # while the constraint is active: the shield holds the palm
    singles = [_shielded_single(constraint, config, 10 + k, actions[:, k]) for k in range(3)]
    batched = BatchedRelocateEnv(3, constraint, shield=config, nonfinite_action="hold")
    assert (batched.compiled is not None) == (backend == "compiled")
    for k in range(3):
        batched.reset(k, 10 + k)
    seen = set()
    for t in range(steps):
        batched.step(actions[t])
        for k, (want, _) in enumerate(singles):
            check_row(batched, k, want, t)
            info = want["info"][t]
            np.testing.assert_array_equal(batched.executed[k], info["executed_action"])
            assert ShieldStatus(batched.shield_codes[k]).label == info["shield_status"]
            assert batched.shield_corrections[k] == info["shield_correction"]
            seen.add(info["shield_status"])
    assert {"projected", "fallback"} <= seen and ("inactive" in seen or steps < 60)
    merged = singles[0][1].merge(singles[1][1]).merge(singles[2][1])
    got = batched.reset_telemetry()
    assert got is not None
    for field in ("steps", "corrections_sum", "correction_max", "status_counts"):
        assert getattr(got, field) == getattr(merged, field), field
    assert len(got.solve_us) == len(merged.solve_us)
    assert batched.reset_telemetry().steps == 0  # a new count after each call


@pytest.mark.parametrize("learner_action", [None, "proposed", "executed"])
def test_runner_records_equal_a_plain_loop(learner_action) -> None:
    """The rollout runner (2 environments, 5 episodes: refills and a parked environment) returns, per episode,
    what a plain loop over one single environment gives for the same seeds: the oracle of its bookkeeping.
    Unshielded (None), or shielded with the learner given the policy's sample or the shield's output."""
    shield = learner_action is not None
    overrides = ["env.horizon=12", "constraint.radius=0.03"]
    if shield:
        overrides += ["shield.enabled=true", f"shield.learner_action={learner_action}"]
    config = load_config(None, overrides)
    params = Learner(39, 30, LearnerConfig(init_log_std=0.0), seed=1).numpy_params()
    policy = NumpyPolicy(params)
    indices = [3, 4, 5, 6, 7]
    records = RolloutRunner(config, num_envs=2).run(params, 2, indices).records
    env = ConstrainedRelocateEnv(constraint=config.constraint, horizon=12)
    single = ShieldedEnv(env, config.shield) if shield else env
    for record, k in zip(records, indices, strict=True):
        env_seed, noise_seed = episode_seeds(config.seed, 2, k)
        noise = np.random.default_rng(noise_seed).standard_normal((12, 30)).astype(np.float32)
        obs, _ = single.reset(seed=env_seed)
        seen = {"obs": [], "actions": [], "rewards": [], "costs": [], "violations": [], "active": []}
        for t in range(12):
            seen["obs"].append(obs)
            action = policy.mean(obs[None])[0] + noise[t] * policy.std
            obs, reward, _, truncated, info = single.step(action)
            seen["actions"].append(info["executed_action"] if learner_action == "executed" else action)
            for key, value in (("rewards", reward), ("costs", info["cost"]), ("violations", info["violations"]),
                               ("active", info["constraint_active"])):  # fmt: skip
                seen[key].append(value)
        assert truncated and record.index == k
        episode = record.episode
        np.testing.assert_array_equal(episode.obs, np.array(seen["obs"], dtype=np.float32))
        np.testing.assert_array_equal(episode.actions, np.array(seen["actions"], dtype=np.float32))
        np.testing.assert_array_equal(episode.rewards, seen["rewards"])
        np.testing.assert_array_equal(episode.costs, seen["costs"])
        np.testing.assert_array_equal(episode.last_obs, obs.astype(np.float32))
        v = np.array(seen["violations"])
        assert (record.violations, record.violating_steps, record.constrained_steps) == (
            v.sum(),
            (v > 0).sum(),
            sum(seen["active"]),
        )
        assert record.ret == float(np.sum(seen["rewards"])) and record.cost == float(np.sum(seen["costs"]))
        assert record.success == info["episode_success"] and record.nonfinite_actions == 0
