"""`CompiledPredictiveShield` (shield/kernel/) against its Python reference, and its slots."""

import numpy as np
import pytest

from shield.config import ShieldConfig
from shield.kernel import CompiledPredictiveShield
from shield.status import ShieldStatus

pytestmark = pytest.mark.mujoco

CHAIN = dict(enabled=True, joints="chain", horizons=(1, 2, 3, 6, 9), hard_horizons=3, soft_penalty=30.0)


@pytest.mark.parametrize("joints", ["translation", "arm", "chain"])
def test_map_and_projection_equal_reference(relocate_env, joints) -> None:  # type: ignore[no-untyped-def]
    """Along a roll-out driven by the Python reference (random decision actions, the other joints held), the
    compiled map (refresh every step) equals PredictiveActionMap.at to round-off and the compiled projection
    equals Shield.project."""
    from service.task.shielded import ShieldedEnv

    env = relocate_env
    config = ShieldConfig(**{**CHAIN, "joints": joints}, backend="python")
    ref = ShieldedEnv(env, config)
    assert ref.face.compiled is None
    amap = ref.action_map
    fast = CompiledPredictiveShield(amap, ShieldConfig(**{**CHAIN, "joints": joints}, refresh_every=1))  # type: ignore[arg-type]
    rng = np.random.default_rng(1)
    ref.reset(seed=2)
    statuses = set()
    dec = amap.decision_index
    for _ in range(120):
        a = env.hold_action()
        a[dec] = rng.uniform(-1, 1, len(amap.decision))
        want = amap.at(env.data, np.clip(a, -1, 1))
        p0, M = fast.map(env.data, a)
        assert np.allclose(p0, want.p0, atol=1e-10) and np.allclose(M, want.M, atol=1e-10)
        if not ref._active:
            break
        executed, result = ref.shield_action(a)
        A, b = ref.face.one_horizon(ref.slot)
        out, code = fast.step(env.data, a, A, b, env.data.site_xpos[amap.site_id])
        assert ShieldStatus(code) is result.status
        assert np.allclose(out, executed[dec], atol=1e-6)
        statuses.add(result.status)
        ref.step(a)
    assert ShieldStatus.PROJECTED in statuses  # the solver ran (the inside path: test_action_shield.py)


def test_step_many_reads_the_bound_mjdata() -> None:
    """A slot reads the MjData it was last bound to (step_many holds their arrays' addresses): rebound to
    another environment's data, it gives what `step` gives on that data; an unbound slot is refused."""
    from service.task.env import ConstrainedRelocateEnv
    from service.task.shielded import ShieldedEnv, shield_envs

    envs = [ConstrainedRelocateEnv(radius=0.05) for _ in range(3)]
    config = ShieldConfig(enabled=True)
    shielded = shield_envs(envs[:2], config)
    compiled_shield = shielded[0].face.compiled
    assert compiled_shield is not None
    for k, e in enumerate(shielded):
        e.reset(seed=k)
        e.sync_polytope()
    envs[2].reset(seed=7)
    rng = np.random.default_rng(1)
    for _ in range(5):  # move the third environment's arm away from any reset state
        envs[2].step(rng.uniform(-1, 1, 30))
    action = rng.uniform(-1, 1, 30)
    reference = ShieldedEnv(envs[2], config)  # its own compiled shield on the same data
    reference._active = True
    reference.sync_polytope()
    compiled_shield.bind(1, envs[2].data)
    compiled_shield.set_polytope(1, *reference.face.one_horizon(0))
    compiled_shield.reset(1)
    rows = np.array([action], order="C")
    codes = compiled_shield.step_many(np.array([1], dtype=np.int64), rows)
    executed, result = reference.shield_action(action)
    assert codes[0] == ShieldStatus.PROJECTED and result.status is ShieldStatus.PROJECTED
    assert not np.array_equal(executed, action)
    np.testing.assert_array_equal(rows[0], executed)
    fresh = CompiledPredictiveShield(shielded[0].action_map, config, num_slots=2)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="bind"):
        fresh.step_many(np.array([1], dtype=np.int64), np.zeros((1, 30)))
    with pytest.raises(ValueError, match="C-ordered float64"):
        fresh.step_many(np.zeros(2, dtype=np.int64), np.zeros((2, 30), dtype=np.float32))
    for e in [*shielded, reference]:
        e.close()


def test_a_turned_hinge_asks_for_a_refresh() -> None:
    """With refresh_every too long to matter, a slot refreshes (re-reads the inertia, and the
    configuration it belongs to) exactly on the steps after one where a hinge of the palm's chain had turned by
    more than refresh_angle since the last refresh."""
    from service.task.env import ConstrainedRelocateEnv
    from service.task.shielded import shield_envs
    from shield.kernel.layout import cache_views

    env = ConstrainedRelocateEnv(radius=0.05)
    (shielded,) = shield_envs([env], ShieldConfig(enabled=True, refresh_every=10_000, refresh_angle=0.02))
    shield = shielded.face.compiled
    assert shield is not None
    kc = shield.constants
    shielded.reset(seed=0)
    shielded.sync_polytope()
    n, K = len(kc.dof), len(kc.multiples)
    views = cache_views(shield.caches[0], K, n, kc.nd)  # views of slot 0's cache
    hinge = np.array([env.model.jnt_type[env.model.dof_jntid[d]] == 3 for d in kc.dof])
    assert hinge.sum() == 5  # ARRx/y/z, WRJ1, WRJ0; the slides do not change the Jacobian
    action = env.hold_action()
    action[3:8] = 1.0  # swing the arm hinges and the wrist to one end
    flagged, refreshed = True, []  # the first step after a reset refreshes
    for _ in range(40):
        q = env.data.qpos[kc.qposadr].copy()
        shield.step_many(np.zeros(1, dtype=np.int64), action[None].copy())
        refreshed.append(bool(np.array_equal(views.q_read, q)))
        assert refreshed[-1] == flagged
        flagged = bool(views.flag[0] > 0)
        assert flagged == (np.abs(q - views.q_read)[hinge].max() > 0.02)
        env.step(action)
    assert 2 <= sum(refreshed) < 40
    shielded.close()
