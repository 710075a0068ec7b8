"""The compiled shield (shield/compiled.py) against its Python reference and against MuJoCo."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield import compiled
from shield.config import ShieldConfig
from shield.projection import active_set_qp as reference_qp
from shield.projection import enumerate_qp

pytestmark = pytest.mark.mujoco

CHAIN = dict(enabled=True, joints="chain", horizons=(1, 2, 3, 6, 9), hard_horizons=3, soft_penalty=30.0)


@pytest.fixture(scope="module")
def env():  # type: ignore[no-untyped-def]
    from service.env import ConstrainedRelocateEnv

    e = ConstrainedRelocateEnv(radius=0.05, nonfinite_action="hold")
    yield e
    e.close()


def test_chain_fk_matches_mujoco(env) -> None:  # type: ignore[no-untyped-def]
    """The compiled forward kinematics of the palm's chain equals mj_kinematics at random configurations, and
    its Jacobian equals mj_jacSite's columns of the chain's joints there."""
    import mujoco

    from service.shielded import ShieldedEnv

    shielded = ShieldedEnv(env, ShieldConfig(**CHAIN))
    cs = shielded._compiled
    assert cs is not None
    m, d = env.model, mujoco.MjData(env.model)
    nfk = cs.fki[1]
    qadr = cs.ci[5 * 8 : 5 * 8 + nfk]
    rng = np.random.default_rng(0)
    out, jac, anchors, none = np.empty(3), np.empty((3, nfk)), np.empty((3, nfk)), np.empty((3, 0))
    jac_full = np.zeros((3, m.nv))
    dofs = [int(m.jnt_dofadr[np.flatnonzero(m.jnt_qposadr == a)[0]]) for a in qadr]
    for _ in range(50):
        d.qpos[:] = m.qpos0
        lo, hi = m.jnt_range[:, 0], m.jnt_range[:, 1]
        jnts = [int(np.flatnonzero(m.jnt_qposadr == a)[0]) for a in qadr]
        d.qpos[qadr] = rng.uniform(lo[jnts] - 0.3, hi[jnts] + 0.3)  # beyond the ranges too: FK does not clip
        mujoco.mj_kinematics(m, d)
        compiled.chain_fk(d.qpos[qadr].copy(), cs.fkf, cs.fki, out, none, anchors)
        assert np.allclose(out, d.site_xpos[shielded._palm_site], atol=1e-12)
        compiled.chain_fk(d.qpos[qadr].copy(), cs.fkf, cs.fki, out, jac, anchors)
        assert np.allclose(out, d.site_xpos[shielded._palm_site], atol=1e-12)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jac_full, None, shielded._palm_site)
        assert np.allclose(jac, jac_full[:, dofs], atol=1e-12)
        assert np.abs(jac[:, 3:]).max() > 0.05  # the hinges' columns are not trivially zero


@pytest.mark.parametrize("joints", ["translation", "arm", "chain"])
def test_map_and_projection_equal_reference(env, joints) -> None:  # type: ignore[no-untyped-def]
    """Along a roll-out driven by the Python reference (random decision actions, the other joints held), the
    compiled map (refresh every step) equals PredictiveActionMap.at to round-off and the compiled projection
    equals Shield.project."""
    from service.shielded import ShieldedEnv

    config = ShieldConfig(**{**CHAIN, "joints": joints}, backend="python")
    ref = ShieldedEnv(env, config)
    fast = compiled.CompiledPredictiveShield(
        ref.action_map,
        ref.shield.weights,
        config.hard_horizons,
        config.soft_penalty,
        1,
        config.relinearize,
        config.relinearize_tol,
    )
    rng = np.random.default_rng(1)
    ref.reset(seed=2)
    statuses = set()
    for _ in range(120):
        a = env.hold_action()
        a[ref._dec] = rng.uniform(-1, 1, len(ref.action_map.decision))
        amap = ref.action_map.at(env.data, np.clip(a, -1, 1))
        p0, M = fast.map(env.data, a)
        assert np.allclose(p0, amap.p0, atol=1e-10) and np.allclose(M, amap.M, atol=1e-10)
        if not ref._active:
            break
        executed, result = ref.shield_action(a)
        A, b = ref._one_horizon()
        out, code = fast.step(env.data, a, A, b, ref._palm_view)
        names = {compiled.INSIDE: "inactive", compiled.PROJECTED: "projected", compiled.RECOVERING: "recovering"}
        assert names.get(code, "fallback") == result.status.value
        assert np.allclose(out, executed[ref._dec], atol=1e-6)
        statuses.add(result.status.value)
        ref.step(a)
    assert "projected" in statuses  # the solver ran (the inside path: test_backends_agree_through_the_wrapper)


def test_backends_agree_through_the_wrapper(env) -> None:  # type: ignore[no-untyped-def]
    """ShieldedEnv with backend compiled (refresh every step) and python: the same statuses, executed actions
    within 1e-5 (near-degenerate QPs amplify round-off), the same telemetry counts; a NaN step falls back."""
    from service.env import ConstrainedRelocateEnv
    from service.shielded import ShieldedEnv

    envs = [
        ShieldedEnv(ConstrainedRelocateEnv(radius=0.05, nonfinite_action="hold"), ShieldConfig(**CHAIN, backend=b))
        for b in ("compiled", "python")
    ]
    envs[0] = ShieldedEnv(envs[0].env, ShieldConfig(**CHAIN, backend="compiled", refresh_every=1))
    rng = np.random.default_rng(0)
    for e in envs:
        e.reset(seed=3)
    seen = set()
    for t in range(150):
        a = rng.uniform(-1, 1, 30)
        if t == 20:
            a[4] = np.nan
        (_, _, term, trunc, i0), (_, _, _, _, i1) = (e.step(a) for e in envs)
        assert i0["shield_status"] == i1["shield_status"]
        assert np.allclose(i0["executed_action"], i1["executed_action"], atol=1e-5)
        assert np.all(np.isfinite(i0["executed_action"]))
        seen.add(i0["shield_status"])
        if term or trunc:
            break
    assert "fallback" in seen and "projected" in seen
    m0, m1 = envs[0].telemetry.metrics(), envs[1].telemetry.metrics()
    for key in ("shield/steps", "shield/status_projected", "shield/status_recovering", "shield/status_fallback"):
        assert m0[key] == m1[key]
    for e in envs:
        e.close()


def test_batched_step_equals_one_env_at_a_time() -> None:
    """`step_envs` over environments sharing one compiled shield (one call per step) gives exactly what
    stepping independent ShieldedEnvs one by one gives: statuses, executed actions, observations, telemetry.
    Also when only some of them step (finished episodes), and with a non-finite row (the palm is held)."""
    from service.env import ConstrainedRelocateEnv
    from service.shielded import ShieldedEnv, shield_envs, step_envs

    config = ShieldConfig(enabled=True)  # the default: compiled, refresh every 10 steps
    batched = shield_envs([ConstrainedRelocateEnv(radius=0.05, nonfinite_action="hold") for _ in range(3)], config)
    assert len({id(e._compiled) for e in batched}) == 1 and [e._slot for e in batched] == [0, 1, 2]
    single = [ShieldedEnv(ConstrainedRelocateEnv(radius=0.05, nonfinite_action="hold"), config) for _ in range(3)]
    for k in range(3):
        batched[k].reset(seed=k)
        single[k].reset(seed=k)
    rng = np.random.default_rng(0)
    seen: set[str] = set()
    for t in range(120):
        rows = [0, 2] if 40 <= t < 50 else [0, 1, 2]  # env 1 sits out ten steps
        a = rng.uniform(-1, 1, (len(rows), 30))
        if t == 30:
            a[1, 3] = np.nan
        got = step_envs([batched[k] for k in rows], a)
        want = [single[k].step(x) for k, x in zip(rows, a, strict=True)]
        for (o0, r0, *_, i0), (o1, r1, *_, i1) in zip(got, want, strict=True):
            assert i0["shield_status"] == i1["shield_status"]
            np.testing.assert_array_equal(i0["executed_action"], i1["executed_action"])
            np.testing.assert_array_equal(o0, o1)
            assert r0 == r1
            seen.add(i0["shield_status"])
    assert {"projected", "fallback", "inactive"} <= seen
    for b, s in zip(batched, single, strict=True):
        mb, ms = b.telemetry.metrics(), s.telemetry.metrics()
        assert all(mb[k] == ms[k] for k in mb if k.startswith("shield/status") or k == "shield/steps")
    with pytest.raises(ValueError, match="2 environments but 3 actions"):
        step_envs(batched[:2], np.zeros((3, 30)))
    with pytest.raises(ValueError, match="C-ordered float64"):
        batched[0]._compiled.step_many(np.zeros(2, dtype=np.int64), np.zeros((2, 30), dtype=np.float32))
    for e in batched + single:
        e.close()


def test_step_many_reads_the_bound_mjdata() -> None:
    """A slot reads the MjData it was last bound to (step_many holds their arrays' addresses): rebound to
    another environment's data, it gives what `step` gives on that data; an unbound slot is refused."""
    from service.env import ConstrainedRelocateEnv
    from service.shielded import ShieldedEnv, shield_envs

    envs = [ConstrainedRelocateEnv(radius=0.05) for _ in range(3)]
    shielded = shield_envs(envs[:2], ShieldConfig(enabled=True))
    compiled_shield = shielded[0]._compiled
    assert compiled_shield is not None
    for k, e in enumerate(shielded):
        e.reset(seed=k)
        e._one_horizon()
    envs[2].reset(seed=7)
    rng = np.random.default_rng(1)
    for _ in range(5):  # move the third environment's arm away from any reset state
        envs[2].step(rng.uniform(-1, 1, 30))
    action = rng.uniform(-1, 1, 30)
    reference = ShieldedEnv(envs[2], ShieldConfig(enabled=True))  # its own compiled shield on the same data
    reference._active = True
    compiled_shield.bind(1, envs[2].data)
    compiled_shield.set_polytope(1, *reference._one_horizon())
    compiled_shield.reset(1)
    rows = np.array([action], order="C")
    codes = compiled_shield.step_many(np.array([1], dtype=np.int64), rows)
    executed, result = reference.shield_action(action)
    assert codes[0] == compiled.PROJECTED and result.status.value == "projected"
    assert not np.array_equal(executed, action)
    np.testing.assert_array_equal(rows[0], executed)
    fresh = compiled.CompiledPredictiveShield(
        shielded[0].action_map, shielded[0].shield.weights, 3, 30.0, 10, 1, 0.05, num_slots=2, faces=18
    )
    with pytest.raises(ValueError, match="bind"):
        fresh.step_many(np.array([1], dtype=np.int64), np.zeros((1, 30)))
    for e in [*shielded, reference]:
        e.close()


def test_a_turned_hinge_asks_for_a_refresh() -> None:
    """With refresh_every too long to matter, a slot refreshes (re-reads the inertia, and the
    configuration it belongs to) exactly on the steps after one where a hinge of the palm's chain had turned by
    more than refresh_angle since the last refresh."""
    from service.env import ConstrainedRelocateEnv
    from service.shielded import shield_envs

    env = ConstrainedRelocateEnv(radius=0.05)
    (shielded,) = shield_envs([env], ShieldConfig(enabled=True, refresh_every=10_000, refresh_angle=0.02))
    shield = shielded._compiled
    assert shield is not None
    shielded.reset(seed=0)
    shielded._one_horizon()
    n = shield.locks.shape[1]
    dofs, qadr = shield.ci[2 * n : 3 * n], shield.ci[3 * n : 4 * n]
    hinge = np.array([env.model.jnt_type[env.model.dof_jntid[d]] == 3 for d in dofs])
    assert hinge.sum() == 5  # ARRx/y/z, WRJ1, WRJ0; the slides do not change the Jacobian
    action = env.hold_action()
    action[3:8] = 1.0  # swing the arm hinges and the wrist to one end
    flagged, refreshed = True, []  # the first step after a reset refreshes
    for _ in range(40):
        q = env.data.qpos[qadr].copy()
        shield.step_many(np.zeros(1, dtype=np.int64), action[None].copy())
        q_read = shield.caches[0, -1 - n : -1]
        refreshed.append(bool(np.array_equal(q_read, q)))
        assert refreshed[-1] == flagged
        flagged = bool(shield.caches[0, -1] > 0)
        assert flagged == (np.abs(q - q_read)[hinge].max() > 0.02)
        env.step(action)
    assert 2 <= sum(refreshed) < 40
    shielded.close()


def test_lead_time_runs_the_reference() -> None:
    """The compiled kernel has no lead term: a shield with lead_time > 0 runs the Python reference."""
    from service.env import ConstrainedRelocateEnv
    from service.shielded import ShieldedEnv

    env = ShieldedEnv(ConstrainedRelocateEnv(radius=0.05), ShieldConfig(enabled=True, lead_time=0.02))
    assert env._compiled is None
    assert ShieldedEnv(env.env, ShieldConfig(enabled=True))._compiled is not None
    env.close()


def test_nonfinite_map_gives_failed() -> None:
    """A non-finite prediction reaches `project` as FAILED (the wrapper then holds the palm), never NaN."""
    A = np.array([[1.0, 0.0, 0.0]])
    p0 = np.array([np.nan, 0.0, 0.0])
    out, code = compiled.project(
        np.zeros(3),
        p0,
        np.eye(3),
        A,
        np.ones(1),
        np.zeros(3),
        np.ones(3),
        0,
        30.0,
        100.0,
        1.0,
        1e-9,
        compiled.qp_work(1 + 2 * 3 + 1, 3 + 1),
    )
    assert code == compiled.FAILED and np.all(np.isfinite(out))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 8), m=st.integers(1, 30))
def test_active_set_qp_matches_reference(seed: int, n: int, m: int) -> None:
    """The compiled dual active-set method against the Python one and the enumeration oracle (n <= 3): same
    optimum to 1e-8, same infeasibility verdict."""
    rng = np.random.default_rng(seed)
    P = rng.uniform(0.5, 4.0, n)
    q = rng.normal(size=n) * 3
    G = rng.normal(size=(m, n))
    h = rng.normal(size=m)
    if seed % 3:  # mostly feasible: a known interior point
        h = G @ rng.normal(size=n) * 0.3 + np.abs(h)
    x, code = compiled.active_set_qp(P, q, G, h)
    ref = reference_qp(P, q, G, h)
    if ref is None:
        assert code == compiled.INFEASIBLE
        return
    assert code == compiled.OPTIMAL
    assert np.allclose(x, ref, atol=1e-8)
    if n <= 3:
        oracle = enumerate_qp(P, q, G, h)
        assert oracle is not None and np.allclose(x, oracle, atol=1e-7)
    assert np.all(G @ x <= h + 1e-9 * max(1.0, math.sqrt(float(q @ q))))


def test_unowned_views_share_the_owners_memory() -> None:
    """`_unowned` (the kernel's arrays without reference counts) is the same memory, shape and strides: a write
    through it, or through a view of it, lands in the owner (here a column of a 2-D array: strided)."""
    import numba as nb

    @nb.njit
    def touch(owner):  # type: ignore[no-untyped-def]
        bare = compiled._unowned(owner[:, 1])
        bare[2] = 7.0
        bare[1:][0] += 1.0
        return bare.shape[0], bare.strides[0], bare.sum()

    owner = np.arange(12.0).reshape(4, 3)
    size, stride, total = touch(owner)
    assert (size, stride) == (4, 24)
    np.testing.assert_array_equal(owner[:, 1], [1.0, 5.0, 7.0, 10.0])  # 4 + 1 and 7 written through the view
    assert total == 23.0
    np.testing.assert_array_equal(owner[:, [0, 2]], np.arange(12.0).reshape(4, 3)[:, [0, 2]])  # the rest intact


@pytest.mark.parametrize(
    ("case", "p0", "M"),
    [
        ("near_singular", np.array([0.0, 0.0, 0.5]), np.outer([1.0, 2.0, -1.0], [1.0, 2.0, -1.0]) + 1e-12 * np.eye(3)),
        ("huge_offset", np.array([1e8, -1e8, 1e8]), np.eye(3)),
        ("tiny_scale", np.array([0.0, 0.0, 5.0]), 1e-150 * np.eye(3)),
    ],
)
def test_compiled_project_is_finite_on_finite_extremes(case, p0, M) -> None:  # type: ignore[no-untyped-def]
    """Finite extremes, not NaN: a near-singular map, an offset of 1e8 m, a map that barely moves the point.
    The compiled projection returns finite actions inside the box (or FAILED, which the wrapper holds)."""
    A = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    b = np.array([0.1, 0.1, 0.1])
    out, code = compiled.project(
        np.full(3, 0.9),
        p0,
        M,
        A,
        b,
        -np.ones(3),
        np.ones(3),
        0,
        30.0,
        100.0,
        1.0,
        1e-9,
        compiled.qp_work(3 + 2 * 3 + 1, 3 + 1),
    )
    assert np.all(np.isfinite(out)), (case, code)
    if code != compiled.FAILED:
        assert np.all(np.abs(out[:3]) <= 1 + 1e-9)


@pytest.mark.filterwarnings("ignore:invalid value encountered in reduce:RuntimeWarning")  # inf - inf in a sum
def test_infinite_actions_through_the_batched_path() -> None:
    """±inf and 1e300 in a policy row through `step_envs` (one compiled call for all environments): the
    executed actions and observations stay finite, the other rows are shielded as usual."""
    from service.env import ConstrainedRelocateEnv
    from service.shielded import shield_envs, step_envs

    envs = shield_envs(
        [ConstrainedRelocateEnv(radius=0.05, nonfinite_action="hold") for _ in range(3)], ShieldConfig(enabled=True)
    )
    for k, e in enumerate(envs):
        e.reset(seed=k)
    rng = np.random.default_rng(3)
    statuses = []
    for t in range(30):
        a = rng.uniform(-1, 1, (3, 30))
        a[0, :8] = [np.inf, -np.inf, np.inf, 1e300, -1e300, np.inf, 0.0, 1e300]
        a[1, 3] = 1e300 if t % 2 else -np.inf
        for obs, _, _, _, info in step_envs(envs, a):
            assert np.all(np.isfinite(info["executed_action"])) and np.all(np.isfinite(obs))
            statuses.append(info["shield_status"])
    assert "fallback" in statuses and "projected" in statuses
    for e in envs:
        e.close()
