"""The model-derived action map against MuJoCo, and the ShieldedEnv wrapper on the real environment."""

import numpy as np
import pytest

from shield.config import ShieldConfig

pytestmark = pytest.mark.mujoco


@pytest.fixture
def env():  # type: ignore[no-untyped-def]
    from service.task.env import ConstrainedRelocateEnv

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

    3 s, not 1.5 s: the slides are a 4.9 kg mass on a 200 N/m servo with damping 20 (damping ratio ~0.3,
    settling time 4/(zeta·omega) ~ 2 s); at 1.5 s the residual oscillation is still 5-16 mm.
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
    """Random translation actions (other joints held) at r = 0.05: the default shield keeps every step inside
    and changes only the palm chain's actions (the first eight: slides, arm hinges, wrist)."""
    from service.task.shielded import ShieldedEnv

    wrapped = ShieldedEnv(env, ShieldConfig(enabled=True))
    assert list(wrapped.action_map.decision) == list(range(8))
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
        assert np.array_equal(info["executed_action"][8:], a[8:].astype(np.float64))
    assert violations == 0
    assert wrapped.telemetry.metrics()["shield/steps"] == 120
    assert wrapped.reset_telemetry().steps == 120 and wrapped.telemetry.steps == 0


def test_nan_action_is_held(env) -> None:  # type: ignore[no-untyped-def]
    from service.task.shielded import ShieldedEnv

    wrapped = ShieldedEnv(env, ShieldConfig(enabled=True))
    wrapped.reset(seed=0)
    a = np.full(30, np.nan)
    _, _, _, _, info = wrapped.step(a)
    assert info["shield_status"] == "fallback" and np.all(np.isfinite(info["executed_action"]))


def test_arm_map_agrees_with_translation_map_and_linearises_hinges(env) -> None:  # type: ignore[no-untyped-def]
    """joints="arm": at the policy's own hinge command the 6-D map is the 3-D one; a 0.05 hinge change is
    predicted to first order (the exact steady state from the 3-D map at the changed command), within 3 mm."""
    from shield.action_map import ArmActionMap

    env.reset(seed=2)
    kw = {"act_mean": env.act_mean, "act_rng": env.act_rng}
    tr, arm = ArmActionMap(env.model, **kw), ArmActionMap(env.model, joints="arm", **kw)
    assert list(arm.decision) == [0, 1, 2, 3, 4, 5]
    action = env.hold_action()
    action[:6] = [0.1, 0.2, -0.1, 0.1, -0.1, 0.05]
    m3, m6 = tr.at(env.data, action), arm.at(env.data, action)
    assert m6.M.shape == (3, 6) and m6.lo.shape == (6,)
    assert np.allclose(m6(action[:6]), m3(action[:3]), atol=1e-9)
    for k in range(3):
        moved = action.copy()
        moved[3 + k] += 0.05
        tr.reset()
        exact = tr.at(env.data, moved)(moved[:3])
        assert np.linalg.norm(m6(moved[:6]) - exact) < 0.003


def test_arm_shield_on_random_actions(env) -> None:  # type: ignore[no-untyped-def]
    """Smoke (runs, finite, statuses valid, only the six arm components change) under random 30-D actions."""
    from service.task.shielded import ShieldedEnv

    wrapped = ShieldedEnv(env, ShieldConfig(enabled=True, joints="arm", predict="steady_state", solver="closed_form"))
    rng = np.random.default_rng(0)
    wrapped.reset(seed=0)
    active = 0
    for _ in range(40):
        a = rng.uniform(-1, 1, 30)
        active += wrapped._active  # telemetry counts the steps the constraint (and so the shield) was active
        _, _, _, _, info = wrapped.step(a)
        ex = info["executed_action"]
        assert np.all(np.isfinite(ex)) and np.all(np.abs(ex) <= 1)
        assert np.array_equal(ex[6:], a[6:])
    assert wrapped.telemetry.steps == active > 20


def test_predictive_map_matches_mujoco_rollouts(env) -> None:  # type: ignore[no-untyped-def]
    """predict='dynamics': the palm predicted 3 / 6 steps ahead under a held action agrees with MuJoCo's own roll-out
    (a copy of the state stepped forward), at the policy's command and after changing the translation command
    (the map's linear part). Scripted-expert states: measured p50 0.2 / 1 mm, p90 1.6 / 10 mm."""
    import mujoco

    from service.task.expert import ScriptedExpert
    from shield.action_map import PredictiveActionMap

    pm = PredictiveActionMap(env.model, env.act_mean, env.act_rng, horizons=(3, 6))
    expert = ScriptedExpert()
    env.reset(seed=0)
    expert.reset(env)
    scratch = mujoco.MjData(env.model)
    errors = []
    for t in range(40):
        action = expert.act(env)
        if t % 4 == 1:
            amap = pm.at(env.data, action)
            assert amap.p0.shape == (6,) and amap.M.shape == (6, 3)
            for a_t in (action[:3], np.clip(action[:3] + np.array([0.3, 0.0, -0.3]), -1, 1)):
                mujoco.mj_copyData(scratch, env.model, env.data)
                a = action.copy()
                a[:3] = a_t
                scratch.ctrl[:] = env.act_mean + a * env.act_rng
                truth = []
                for k in range(1, 7):
                    mujoco.mj_step(env.model, scratch, nstep=env.frame_skip)
                    if k in (3, 6):
                        truth.append(scratch.site_xpos[pm.site_id].copy())
                errors.append(np.abs(amap(a_t) - np.concatenate(truth)).reshape(2, 3).max(axis=1))
        env.step(action)
    errors_mm = 1e3 * np.array(errors)
    assert np.median(errors_mm[:, 0]) < 1.0 and np.median(errors_mm[:, 1]) < 3.0
    assert np.max(errors_mm[:, 0]) < 8.0


def test_predictive_map_is_the_derivative_of_its_prediction(env) -> None:  # type: ignore[no-untyped-def]
    """joints='chain': M is the derivative of the map's own (non-linear) prediction with respect to the decision
    actions, at every horizon: central differences of p(a) = at(data, a)(a) agree with at(data, a).M. This holds
    only with the Jacobian at each horizon's predicted configuration; with the current configuration's (the map
    before 2026-12-14), the hinge columns at horizon 9 are off by far more than the tolerance."""
    from shield.action_map import PredictiveActionMap

    pm = PredictiveActionMap(env.model, env.act_mean, env.act_rng, horizons=(1, 3, 9), joints="chain")
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(15):  # get the arm and wrist moving, away from the reset's resting limit
        env.step(rng.uniform(-0.6, 0.6, 30))
    action = rng.uniform(-0.4, 0.4, 30)
    dec = pm.decision

    def predicted(a: np.ndarray) -> np.ndarray:
        full = action.copy()
        full[dec] = a
        amap = pm.at(env.data, full)
        return amap(a)

    M = pm.at(env.data, action).M
    eps = 1e-6
    numeric = np.empty_like(M)
    for j in range(len(dec)):
        step = np.zeros(len(dec))
        step[j] = eps
        numeric[:, j] = (predicted(action[dec] + step) - predicted(action[dec] - step)) / (2 * eps)
    assert np.abs(M[-3:, 3:]).max() > 1e-3  # the far horizon's hinge columns are not trivially small
    np.testing.assert_allclose(M, numeric, atol=1e-7)


def test_predictive_shield_keeps_the_expert_inside(env) -> None:  # type: ignore[no-untyped-def]
    """ShieldedEnv with predict='dynamics' (translation-only decisions) on the scripted expert at r = 0.05:
    only ARTx/y/z change, no measured violation (the expert alone: ~0-5 % of constrained steps)."""
    from service.task.expert import ScriptedExpert
    from service.task.shielded import ShieldedEnv

    wrapped = ShieldedEnv(env, ShieldConfig(enabled=True, joints="translation"))
    expert = ScriptedExpert()
    wrapped.reset(seed=1)
    expert.reset(env)
    violations = 0
    for _ in range(60):
        a = expert.act(env)
        _, _, _, _, info = wrapped.step(a)
        violations += info["violations"]
        assert np.array_equal(info["executed_action"][3:], a[3:])
    assert violations == 0


def test_predictive_config_is_checked() -> None:
    import pydantic

    with pytest.raises(pydantic.ValidationError, match="chain"):
        ShieldConfig(predict="steady_state", joints="chain")
    with pytest.raises(pydantic.ValidationError, match="multiples"):
        ShieldConfig(predict="dynamics", horizons=(3, 5))
