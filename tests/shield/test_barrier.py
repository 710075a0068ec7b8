"""The far horizons as a discrete-time barrier (`shield.barrier`, `ShieldConfig.barrier_gamma`): the factors and
rows worked by hand, the rows' equivalence with the barrier condition, the compiled kernel against the reference."""

import numpy as np
import pytest

from shield.action_map import AffineMap
from shield.barrier import barrier_factors, barrier_map
from shield.config import ShieldConfig
from shield.status import ShieldStatus


def test_factors_by_hand():
    today = ShieldConfig(horizons=(1, 2, 3, 6, 9), barrier_gamma=None)
    assert np.array_equal(barrier_factors(today), np.zeros(5))
    # horizons (1, 2, 3, 6, 9), hard 3: rho = (1 - 0.5)^(6 - 3) = 0.125 at 6 and (1 - 0.5)^(9 - 6) = 0.125 at 9.
    assert np.array_equal(barrier_factors(today.model_copy(update={"barrier_gamma": 0.5})), [0, 0, 0, 0.125, 0.125])
    # horizons (1, 2, 3, 4), hard 3: rho = 0.8^1 at 4.
    c = ShieldConfig(horizons=(1, 2, 3, 4), barrier_gamma=0.2)
    np.testing.assert_allclose(barrier_factors(c), [0, 0, 0, 0.8], rtol=0, atol=1e-15)
    # The default (since 2026-12-24): horizons (1, 2, 3, 6), hard 3, gamma 0.4: rho = 0.6^3 = 0.216 at 6.
    np.testing.assert_allclose(barrier_factors(ShieldConfig()), [0, 0, 0, 0.216], rtol=0, atol=1e-15)


def test_no_barrier_rows_without_soft_horizons():
    for config in (ShieldConfig(horizons=(1, 2, 3), hard_horizons=3), ShieldConfig(hard_horizons=0)):
        assert config.barrier_gamma == 0.4 and not np.any(barrier_factors(config))
    with pytest.raises(ValueError):
        ShieldConfig(barrier_gamma=1.0)


def test_rows_by_hand():
    # Two horizons, one decision: p_0(a) = (0, 0, 0) + (1, 0, 0) a, p_1(a) = (2, 0, 0) + (3, 0, 0) a; rho_1 = 0.5:
    # q_1 = (p_1 - 0.5 p_0) / 0.5 = (4, 0, 0) + (5, 0, 0) a.
    amap = AffineMap(p0=np.array([0.0, 0, 0, 2, 0, 0]), M=np.array([[1.0], [0], [0], [3], [0], [0]]), lo=-np.ones(1),
                     hi=np.ones(1))  # fmt: skip
    out = barrier_map(amap, np.array([0.0, 0.5]))
    np.testing.assert_array_equal(out.p0, [0, 0, 0, 4, 0, 0])
    np.testing.assert_array_equal(out.M[:, 0], [1, 0, 0, 5, 0, 0])
    assert barrier_map(amap, np.zeros(2)) is amap


def test_rows_are_the_barrier_condition():
    """A q_k <= b row by row exactly when h(p_k) >= rho_k h(p_{k-1}) (h = b - A p), on random faces and points."""
    rng = np.random.default_rng(0)
    rho = np.array([0.0, 0.0, 0.3, 0.6])
    for _ in range(200):
        A, b = rng.normal(size=(6, 3)), rng.normal(size=6)
        amap = AffineMap(p0=rng.normal(size=12), M=rng.normal(size=(12, 2)), lo=-np.ones(2), hi=np.ones(2))
        a = rng.uniform(-1, 1, 2)
        p, q = (amap.p0 + amap.M @ a).reshape(4, 3), barrier_map(amap, rho)(a).reshape(4, 3)
        for k in range(4):
            h, h_prev = b - A @ p[k], b - A @ p[k - 1]
            holds = h >= rho[k] * h_prev if rho[k] > 0 else h >= 0
            margin = np.abs(h - rho[k] * h_prev) > 1e-9  # away from the boundary, where round-off decides
            assert np.array_equal((A @ q[k] <= b)[margin], holds[margin])


@pytest.mark.mujoco
def test_compiled_equals_reference_with_a_barrier():
    """Random decision actions, the other joints held: the compiled shield (refresh every step) and the Python
    reference take the same decisions with the barrier; and the barrier changes some of them."""
    from service.task.env import ConstrainedRelocateEnv
    from service.task.shielded import ShieldedEnv

    base = dict(enabled=True, horizons=(1, 2, 3, 6, 9), hard_horizons=3, barrier_gamma=0.3, refresh_every=1,
                knows_delay=False)  # fmt: skip
    envs = [ConstrainedRelocateEnv(radius=0.05) for _ in range(3)]
    ref = ShieldedEnv(envs[0], ShieldConfig(**base, backend="python"))  # type: ignore[arg-type]
    fast = ShieldedEnv(envs[1], ShieldConfig(**base))  # type: ignore[arg-type]
    plain = ShieldedEnv(envs[2], ShieldConfig(**{**base, "barrier_gamma": None}))  # type: ignore[arg-type]
    assert ref.face.compiled is None and fast.face.compiled is not None
    rng = np.random.default_rng(3)
    for env in (ref, fast, plain):
        env.reset(seed=5)
    dec = ref.action_map.decision_index
    statuses, differs = set(), 0
    for _ in range(60):
        a = envs[0].hold_action()
        a[dec] = rng.uniform(-1, 1, 8)
        want, r1 = ref.shield_action(a)
        got, r2 = fast.shield_action(a)
        other, _ = plain.shield_action(a)
        assert r1.status is r2.status
        np.testing.assert_allclose(got, want, atol=1e-6)
        differs += not np.allclose(other, want, atol=1e-6)
        statuses.add(r1.status)
        for env in (ref, fast, plain):  # the same trajectory for all three: the reference's action, unshielded
            env._active = env.env.step(want)[4]["constraint_active"]
        if not ref._active:
            break
    assert ShieldStatus.PROJECTED in statuses and differs > 0


def test_the_brake_sweep_runs_the_braking_shield_and_differs_from_the_learner_action_sweep_in_the_shield_alone():
    """shield_brake: the default (braking) shield with recoveries executed as the QP gave them (the training
    leak's fix, docs/shield.md), trained on the proposed action; otherwise shield_learner_action's trials."""
    from service.sweep.spec import expand, load_sweep

    brake = expand(load_sweep("shield_brake"))
    today = {t.id: t.config for t in expand(load_sweep("shield_learner_action"))}
    assert len(brake) == len(today) == 6
    for t in brake:
        assert t.config.shield == ShieldConfig(enabled=True, learner_action="proposed", relinearize_recovery="never")
        twin = today[t.id]
        assert (twin.shield.horizons, twin.shield.barrier_gamma, twin.shield.knows_delay) == (
            (1, 2, 3, 6, 9),
            None,
            False,
        )
        assert t.config == twin.model_copy(update={"shield": t.config.shield})
