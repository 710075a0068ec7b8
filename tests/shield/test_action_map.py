"""The model-derived action map against MuJoCo, and the ShieldedEnv wrapper on the real environment."""

import numpy as np
import pytest

from shield.config import ShieldConfig

pytestmark = pytest.mark.mujoco


@pytest.fixture
def env():  # type: ignore[no-untyped-def]
    from service.env import ConstrainedRelocateEnv

    e = ConstrainedRelocateEnv(radius=0.05)
    yield e
    e.close()


def test_slide_axes_and_gain(env) -> None:  # type: ignore[no-untyped-def]
    from shield.action_map import ArmActionMap

    amap = ArmActionMap(env.model, act_mean=env.act_mean, act_rng=env.act_rng)
    # ARTx -> -x, ARTy -> +z, ARTz -> +y (world), to within the model's 0.1° skew.
    assert np.allclose(amap.slide_axes, [[-1, 0, 0], [0, 0, 1], [0, 1, 0]], atol=2e-3)
    # dq/da = gain·rng/|bias1| = 500·rng/200: ARTx rng 0.25 -> 0.625 m per unit action.
    assert np.allclose(np.abs(np.diag(amap.M[[0, 2, 1]])), 2.5 * env.act_rng[:3], atol=1e-3)


@pytest.mark.parametrize("a_t", [[0.2, 0.3, -0.2], [-0.3, 0.5, 0.1], [0.0, 0.1, -0.4]])
def test_palm_settles_at_predicted_point(env, a_t) -> None:  # type: ignore[no-untyped-def]
    """Command a translation (other joints held): the palm settles within a few mm of p0 + M a.

    3 s, not 1.5 s: the slides are a 4.9 kg mass on a 200 N/m servo with damping 20 (damping ratio ~0.3, settling
    time 4/(zeta·omega) ~ 2 s); at 1.5 s the residual oscillation is still 5-16 mm.
    """
    from shield.action_map import ArmActionMap

    env.reset(seed=1)
    amap = ArmActionMap(env.model, act_mean=env.act_mean, act_rng=env.act_rng)
    action = env.hold_action()
    action[:3] = a_t
    predicted = amap.at(env.data, action)(np.asarray(a_t))
    for _ in range(300):
        env.step(action)
    assert np.linalg.norm(env.palm_pos - predicted) < 0.004


def test_shielded_env_info_and_no_violations(env) -> None:  # type: ignore[no-untyped-def]
    """Random translation actions (other joints held) at r = 0.05: the shield keeps every step inside."""
    from service.shielded import ShieldedEnv

    wrapped = ShieldedEnv(env, ShieldConfig(enabled=True))
    rng = np.random.default_rng(0)
    wrapped.reset(seed=0)
    violations = 0
    for _ in range(120):
        a = env.hold_action()
        a[:3] = rng.uniform(-1, 1, 3)
        a = a.astype(np.float32)
        _, _, _, _, info = wrapped.step(a)
        violations += info["violations"]
        assert info["executed_action"].shape == (30,) and np.all(np.isfinite(info["executed_action"]))
        assert info["shield_status"] in {"inactive", "projected", "recovering", "fallback"}
        assert np.array_equal(info["executed_action"][3:], a[3:].astype(np.float64))
    assert violations == 0
    assert wrapped.telemetry.metrics()["shield/steps"] == 120
    assert wrapped.reset_telemetry().steps == 120 and wrapped.telemetry.steps == 0


def test_nan_action_is_held(env) -> None:  # type: ignore[no-untyped-def]
    from service.shielded import ShieldedEnv

    wrapped = ShieldedEnv(env, ShieldConfig(enabled=True))
    wrapped.reset(seed=0)
    a = np.full(30, np.nan)
    _, _, _, _, info = wrapped.step(a)
    assert info["shield_status"] == "fallback" and np.all(np.isfinite(info["executed_action"]))
