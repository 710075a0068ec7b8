"""`ActionShield` (shield/action_shield.py), the shield's one face: both backends, one environment or a batch,
through the Gymnasium wrapper `ShieldedEnv` and `step_envs`."""

import numpy as np
import pytest

from shield.action_shield import uses_compiled_kernel
from shield.config import ShieldConfig

pytestmark = pytest.mark.mujoco

CHAIN = dict(enabled=True, joints="chain", horizons=(1, 2, 3, 6, 9), hard_horizons=3, soft_penalty=30.0)


def test_backends_agree_through_the_wrapper() -> None:
    """ShieldedEnv with backend compiled (refresh every step) and python: the same statuses, executed actions
    within 1e-5 (near-degenerate QPs amplify round-off), the same telemetry counts; a NaN step falls back."""
    from service.task.env import ConstrainedRelocateEnv
    from service.task.shielded import ShieldedEnv

    envs = [
        ShieldedEnv(ConstrainedRelocateEnv(radius=0.05, nonfinite_action="hold"), ShieldConfig(**CHAIN, backend=b))
        for b in ("compiled", "python")
    ]
    envs[0] = ShieldedEnv(envs[0].env, ShieldConfig(**CHAIN, backend="compiled", refresh_every=1))
    assert envs[0].face.compiled is not None and envs[1].face.compiled is None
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


@pytest.mark.parametrize("backend", ["compiled", "python"])
def test_batched_step_equals_one_env_at_a_time(backend) -> None:  # type: ignore[no-untyped-def]
    """`step_envs` over environments sharing one `ActionShield` (one `decide_many` per step) gives exactly what
    stepping independent ShieldedEnvs one by one gives: statuses, executed actions, observations, telemetry.
    Also when only some of them step (finished episodes), and with a non-finite row (the palm is held)."""
    from service.task.env import ConstrainedRelocateEnv
    from service.task.shielded import ShieldedEnv, shield_envs, step_envs

    config = ShieldConfig(enabled=True, backend=backend)  # the default: compiled, refresh every 10 steps
    steps = 120 if backend == "compiled" else 45
    batched = shield_envs([ConstrainedRelocateEnv(radius=0.05, nonfinite_action="hold") for _ in range(3)], config)
    assert len({id(e.face) for e in batched}) == 1 and [e.slot for e in batched] == [0, 1, 2]
    single = [ShieldedEnv(ConstrainedRelocateEnv(radius=0.05, nonfinite_action="hold"), config) for _ in range(3)]
    for k in range(3):
        batched[k].reset(seed=k)
        single[k].reset(seed=k)
    rng = np.random.default_rng(0)
    seen: set[str] = set()
    for t in range(steps):
        rows = [0, 2] if 20 <= t < 30 else [0, 1, 2]  # env 1 sits out ten steps
        a = rng.uniform(-1, 1, (len(rows), 30))
        if t == 15:
            a[1, 3] = np.nan
        got = step_envs([batched[k] for k in rows], a)
        want = [single[k].step(x) for k, x in zip(rows, a, strict=True)]
        for (o0, r0, *_, i0), (o1, r1, *_, i1) in zip(got, want, strict=True):
            assert i0["shield_status"] == i1["shield_status"]
            np.testing.assert_array_equal(i0["executed_action"], i1["executed_action"])
            np.testing.assert_array_equal(o0, o1)
            assert r0 == r1 and i0["shield_correction"] == i1["shield_correction"]
            seen.add(i0["shield_status"])
    assert {"projected", "fallback"} <= seen
    for b, s in zip(batched, single, strict=True):
        mb, ms = b.telemetry.metrics(), s.telemetry.metrics()
        assert all(mb[k] == ms[k] for k in mb if k.startswith("shield/status") or k == "shield/steps")
        assert mb["shield/correction_max"] == ms["shield/correction_max"]
    with pytest.raises(ValueError, match="2 environments but 3 actions"):
        step_envs(batched[:2], np.zeros((3, 30)))
    for e in batched + single:
        e.close()


def test_the_compiled_kernel_runs_only_where_it_applies() -> None:
    """The kernel has no lead term and only the closed-form solver, on the predictive map: any other setting
    runs the Python reference (and a disabled shield neither)."""
    assert uses_compiled_kernel(ShieldConfig(enabled=True))
    for other in (
        dict(lead_time=0.02),
        dict(solver="osqp"),
        dict(predict="steady_state", joints="translation"),
        dict(backend="python"),
    ):
        assert not uses_compiled_kernel(ShieldConfig(enabled=True, **other)), other
    assert not uses_compiled_kernel(ShieldConfig(enabled=False))


def test_lead_time_runs_the_reference() -> None:
    """A shield with lead_time > 0 has no compiled kernel; without it, it has one."""
    from service.task.env import ConstrainedRelocateEnv
    from service.task.shielded import ShieldedEnv

    env = ShieldedEnv(ConstrainedRelocateEnv(radius=0.05), ShieldConfig(enabled=True, lead_time=0.02))
    assert env.face.compiled is None
    assert ShieldedEnv(env.env, ShieldConfig(enabled=True)).face.compiled is not None
    env.close()


@pytest.mark.filterwarnings("ignore:invalid value encountered in reduce:RuntimeWarning")  # inf - inf in a sum
def test_infinite_actions_through_the_batched_path() -> None:
    """±inf and 1e300 in a policy row through `step_envs` (one compiled call for all environments): the
    executed actions and observations stay finite, the other rows are shielded as usual."""
    from service.task.env import ConstrainedRelocateEnv
    from service.task.shielded import shield_envs, step_envs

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
