"""The task's step compiled (`service.task.kernels`) against its numpy path (`compiled=False`), bit for bit.

np.array_equal, never allclose: a sweep's seeded trials compare with runs taken on the numpy path, so every value
must be the same double. First the distance (`hypot3` against `math.hypot` itself, edge values included), then
`TaskBatch` on random states built to reach every branch (the constraint active and not, t on both sides of
[t_min, t_max], the ball lifted, the goal's two reward bonuses, parked rows, every constraint option), then
`BatchedRelocateEnv` on real episodes (a scripted expert's that lift the ball, random ones), shield off and on,
with the plant option, parked rows and non-finite actions.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.task import batch, kernels
from service.task.batch import TaskBatch
from service.task.batched_env import BatchedRelocateEnv
from service.task.env import ConstrainedRelocateEnv
from service.task.expert import ScriptedExpert
from service.task.plant import PlantSpec
from shield.config import ConstraintConfig, ShieldConfig
from shield.geometry import CylinderGeometry

OPTIONS = [
    dict(axial=axial, far_end=far_end, active=active)
    for axial, far_end, active in itertools.product(
        ("normalized", "metres"), ("initial_ball", "current_ball"), ("until_lift", "while_on_table", "always")
    )
]
#: Every array a TaskBatch step writes or carries (outputs, inputs, episode state, tallies, flags).
TASK_ARRAYS = ("obs", "reward", "cost", "violations", "radial", "axial", "flags", "tallies", "lifted", "unit")


def same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal to the bit: the same values, NaN where NaN (np.array_equal's equal_nan), and the same zeros' signs."""
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.kind != "f":
        return np.array_equal(a, b)
    return np.array_equal(a, b, equal_nan=True) and np.array_equal(np.signbit(a), np.signbit(b))


@given(st.floats(), st.floats(), st.floats())
@settings(max_examples=3000, deadline=None)
def test_hypot3_is_math_hypot(x: float, y: float, z: float) -> None:
    """Any three doubles (hypothesis draws subnormals, huge values, zeros of both signs, inf and NaN)."""
    assert same(np.float64(kernels.hypot3(x, y, z)), np.float64(math.hypot(x, y, z)))


def test_hypot3_is_math_hypot_where_a_square_root_is_not() -> None:
    """200,000 random offsets at the task's scales (0.1 mm to 1 m, one component sometimes far smaller): every
    one equals math.hypot, where numpy's sqrt of the sum of squares differs in the last bit for many (so this
    test could tell the two apart)."""
    rng = np.random.default_rng(0)
    v = rng.normal(size=(200_000, 3)) * 10.0 ** rng.uniform(-4, 0, (200_000, 1))
    v[::7, 1] *= 1e-9
    want = np.array([math.hypot(*row) for row in v.tolist()])
    got = np.array([kernels.hypot3(*row) for row in v.tolist()])
    assert same(got, want)
    assert np.count_nonzero(np.sqrt((v * v).sum(axis=1)) != want) > 10_000


def random_episode_starts(rng: np.random.Generator, tasks: list[TaskBatch], c: ConstraintConfig) -> None:
    """Every row of every task starts the same episode: a cylinder from a palm to a ball 5-20 cm away."""
    for k in range(tasks[0].num_envs):
        x_h = rng.normal(0, 0.1, 3) + np.array([0.0, 0.0, 0.15])
        x_b = x_h + rng.normal(0, 1, 3) * rng.uniform(0.05, 0.2) / math.sqrt(3)
        geometry = CylinderGeometry(x_h=x_h, x_b=x_b, radius=c.radius, t_min=c.t_min, t_max=c.t_max, axial=c.axial)
        for task in tasks:
            task.start(k, geometry)


def random_inputs(rng: np.random.Generator, task: TaskBatch) -> dict[str, np.ndarray]:
    """A step's inputs for every row, near enough to its cylinder and its target that every branch is taken:
    the palm at t in [-0.6, 1.6] (outside [-0.1, 1.1] for about a third) and 0-2 radii off the axis, the ball
    on the table or lifted (around lift_height), the target within 0-15 cm of the ball (the 5 and 10 cm bonuses),
    now and then a ball back at x_h (a cylinder that follows it keeps the episode's axis)."""
    K, c = task.num_envs, task.constraint
    t = rng.uniform(-0.6, 1.6, K)
    side = rng.normal(size=(K, 3))
    side -= (side * task.unit).sum(axis=1, keepdims=True) * task.unit
    side *= (rng.uniform(0, 2 * c.radius, K) / np.maximum(np.linalg.norm(side, axis=1), 1e-12))[:, None]
    palm = task.x_h + (t * task.length)[:, None] * task.unit + side
    ball = task.x_b + rng.normal(0, 0.01, (K, 3))
    ball[:, 2] = rng.uniform(0.0, 2.5 * c.lift_height, K)
    at_x_h = rng.random(K) < 0.1
    ball[at_x_h] = task.x_h[at_x_h]
    target = ball + rng.normal(0, 1, (K, 3)) * rng.uniform(0, 0.15, (K, 1)) / math.sqrt(3)
    hand = rng.normal(0, 0.5, (K, 30))
    return {"hand": hand, "palm": palm, "ball": ball, "target": target}


@pytest.mark.parametrize("option", OPTIONS, ids=lambda o: "-".join(o.values()))
def test_task_batch_compiled_equals_numpy(option: dict[str, str]) -> None:
    """40 seeds x 30 steps of 6 rows, episodes restarted every 10 steps (a horizon of 8: truncated), about a
    fifth of the rows parked each step: after every `evaluate` (and every lone `evaluate_constraint`, as a reset
    calls it) the compiled TaskBatch holds exactly the numpy one's arrays, and the steps reach every branch."""
    c = ConstraintConfig(radius=0.04, **option)  # type: ignore[arg-type]
    seen = np.zeros(7, dtype=np.int64)  # active, inactive, t outside, lifted, goal < 5 cm, parked, truncated
    for seed in range(40):
        rng = np.random.default_rng(seed)
        tasks = [TaskBatch(6, c, horizon=8, compiled=compiled) for compiled in (False, True)]
        for step in range(30):
            if step % 10 == 0:
                random_episode_starts(rng, tasks, c)
            inputs, live = random_inputs(rng, tasks[0]), rng.random(6) < 0.8
            for task in tasks:
                for name, value in inputs.items():
                    getattr(task, name)[:] = value
            lone = rng.random() < 0.2  # a reset's lone constraint evaluation, or a step
            for task in tasks:
                task.evaluate_constraint(live) if lone else task.evaluate(live)
            reference, compiled = tasks
            for name in TASK_ARRAYS:
                assert same(getattr(compiled, name), getattr(reference, name)), (seed, step, name)
            outside = (reference.axial < c.t_min) | (reference.axial > c.t_max)
            seen += [reference.active.sum(), (~reference.active).sum(), outside.sum(), reference.lifted.sum(),
                     0 if lone else (reference.reward > 20).sum(), (~live).sum(),
                     reference.truncated.sum()]  # fmt: skip
    assert (seen[[0, 2, 4, 5, 6]] > 0).all(), seen
    if c.active != "always":
        assert seen[1] > 0, seen
    if c.active == "until_lift":
        assert seen[3] > 0, seen


def test_task_batch_nonfinite_inputs() -> None:
    """A physics blow-up's NaN and inf positions: both paths give the same NaN and inf, zero violations where
    a comparison with NaN is false, as numpy's."""
    c = ConstraintConfig()
    tasks = [TaskBatch(4, c, horizon=10, compiled=compiled) for compiled in (False, True)]
    random_episode_starts(np.random.default_rng(1), tasks, c)
    live = np.ones(4, dtype=np.bool_)
    for task in tasks:
        task.palm[:] = [[np.nan, 0, 0], [np.inf, 0, 0], [0, -np.inf, np.nan], [0.0, -0.0, 0.1]]
        task.ball[:] = [[0, 0, 0.01], [0, 0, np.nan], [0, 0, 0.5], [0, 0, 0.0]]
        task.target[:] = [[0, 0, 0], [np.inf, 0, 0], [0, 0, 0.5], [-0.0, 0.0, 0.0]]
        task.evaluate(live)
    for name in TASK_ARRAYS:
        assert same(getattr(tasks[1], name), getattr(tasks[0], name)), name


def expert_actions(seed: int, steps: int) -> np.ndarray:
    """The scripted expert's actions from reset `seed`: it grasps, lifts the ball (the constraint's latch) and
    carries it to the target (success)."""
    env, expert = ConstrainedRelocateEnv(), ScriptedExpert()
    env.reset(seed=seed)
    expert.reset(env)
    actions = []
    for _ in range(steps):
        actions.append(expert.act(env))
        env.step(actions[-1])
    env.close()
    return np.array(actions)


@pytest.fixture(scope="module")
def expert_episodes() -> list[np.ndarray]:
    return [expert_actions(seed, 150) for seed in (0, 1)]


def numpy_env(monkeypatch: pytest.MonkeyPatch, *args, **kwargs) -> BatchedRelocateEnv:  # type: ignore[no-untyped-def]
    """The reference: the batched environment and its single environments' TaskBatches (their resets) in numpy."""
    with monkeypatch.context() as patch:
        patch.setattr(batch, "COMPILED", False)
        env = BatchedRelocateEnv(*args, compiled=False, **kwargs)
    assert not env.task.compiled and not env.envs[0].task.compiled
    return env


CASES = {
    "default": dict(constraint=dict(radius=0.03)),
    "shield": dict(constraint=dict(radius=0.03), shield=True),
    "follow-ball-shield": dict(
        constraint=dict(radius=0.05, far_end="current_ball", axial="metres", active="while_on_table"), shield=True
    ),
    "plant-shield": dict(constraint=dict(radius=0.05), shield=True, plant=PlantSpec(scale=0.2, delay=2, seed=3)),
    "plant-always": dict(constraint=dict(radius=0.03, active="always"), plant=PlantSpec(scale=0.1, delay=1)),
}


@pytest.mark.parametrize("case", CASES)
def test_batched_env_compiled_equals_numpy(case: str, expert_episodes, monkeypatch) -> None:
    """Four environments (two scripted-expert episodes, two of random actions past [-1, 1]), 150 steps with a
    horizon of 60 (each episode restarted when truncated), one environment parked for a while, NaN actions in a
    live and a parked row under nonfinite_action="hold": after every step the compiled environment's
    observations, executed actions, controls, shield outputs and every task array equal the numpy one's."""
    spec = CASES[case]
    constraint = ConstraintConfig(**spec["constraint"])  # type: ignore[arg-type]
    options = dict(
        shield=ShieldConfig(enabled=bool(spec.get("shield"))),
        nonfinite_action="hold",
        horizon=60,
        plant=spec.get("plant"),
    )
    envs = [numpy_env(monkeypatch, 4, constraint, **options), BatchedRelocateEnv(4, constraint, **options)]
    assert envs[1].compiled_step and envs[1].task.compiled and envs[1].envs[0].task.compiled
    rng = np.random.default_rng(7)
    random = rng.uniform(-1.3, 1.3, (150, 2, 30))
    actions = np.concatenate([np.stack(expert_episodes, axis=1), random], axis=1)  # [150, 4, 30]
    actions[[40, 120, 130], [2, 0, 1], 25] = np.nan  # live rows, a finger, the ball on the table and lifted: held
    actions[70:90, 3] = np.nan  # parked below: ignored
    seeds = iter(range(100, 200))
    codes: set[int] = set()
    seen = np.zeros(4, dtype=np.int64)  # held actions, inactive constraint, violations, lifted balls
    for env in envs:
        for k in range(4):
            env.reset(k, k)
    for t, row in enumerate(actions):
        if t == 70:
            for env in envs:
                env.park(3)
        for env in envs:
            env.step(row.astype(np.float32) if t % 2 else row)
        reference, compiled = envs
        codes |= set(reference.shield_codes.tolist())
        r = reference.task
        seen += [r.nonfinite.sum(), (~r.active & reference.live).sum(), r.violations.sum(), r.lifted.sum()]
        for name in ("obs", "executed", "_ctrl", "shield_codes", "shield_corrections", "shield_active", "live"):
            assert same(getattr(compiled, name), getattr(reference, name)), (t, name)
        for name in (*TASK_ARRAYS, "hand", "palm", "ball", "target", "x_h", "length"):
            assert same(getattr(compiled.task, name), getattr(reference.task, name)), (t, name)
        for k in np.flatnonzero(reference.task.truncated & reference.live).tolist() + ([3] if t == 90 else []):
            seed = next(seeds)
            for env in envs:
                env.reset(k, seed)
    assert (seen[1] > 0 or constraint.active == "always") and (seen[3] > 0 or constraint.active != "until_lift"), seen
    # The shield may keep every step inside, and replace an active row's NaN action by its fallback.
    assert (seen[0] > 0 and seen[2] > 0) or spec.get("shield"), seen
    assert len(codes) > 1 if spec.get("shield") else codes == {0}  # the shield off: every row inactive
    for env in envs:
        env.close()


def test_batched_env_raises_on_nonfinite_as_numpy(monkeypatch) -> None:
    """Under nonfinite_action="raise", a NaN in a live row raises the same error in both paths, and a NaN in a
    parked row does not."""
    constraint = ConstraintConfig()
    for env in (numpy_env(monkeypatch, 2, constraint), BatchedRelocateEnv(2, constraint)):
        env.reset(0, 0)
        actions = np.zeros((2, 30))
        actions[1, 3] = np.nan  # row 1 never started: parked
        env.step(actions)
        actions[0, 4] = np.inf
        with pytest.raises(ValueError, match=r"non-finite action components at indices \[4\]"):
            env.step(actions)
        env.close()
