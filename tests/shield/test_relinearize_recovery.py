"""`ShieldConfig.relinearize_recovery`: off, a RECOVERING projection is executed as the first QP gave it (no
re-linearisation pass); every other decision is the default's. Checked on the states of a palm that random
actions, unshielded every other ten steps, drive in and out of a narrow cylinder, for the Python reference and
the compiled kernel."""

import numpy as np
import pytest

from shield.config import ShieldConfig
from shield.status import ShieldStatus


def test_default_is_on_and_the_kernel_is_told() -> None:
    assert ShieldConfig().relinearize_recovery is True
    from shield.kernel.constants import KernelConstants

    assert KernelConstants._fields[-1] == "relinearize_recovery"


@pytest.mark.mujoco
def test_a_recovery_keeps_the_first_qp_and_the_rest_is_unchanged() -> None:
    from service.task.env import ConstrainedRelocateEnv
    from service.task.shielded import ShieldedEnv
    from shield.action_shield import ActionShield

    base = dict(enabled=True, refresh_every=1)
    env = ConstrainedRelocateEnv(radius=0.03)
    driver = ShieldedEnv(env, ShieldConfig(**base))  # type: ignore[arg-type]

    def face(**update: object) -> ActionShield:
        shield = ActionShield(ShieldConfig(**{**base, **update}), env.act_mean, env.act_rng, env.frame_skip)  # type: ignore[arg-type]
        shield.bind(0, env.model, env.data)
        return shield

    default = face(backend="python")
    off = face(backend="python", relinearize_recovery=False)
    one_pass = face(backend="python", relinearize=0)
    compiled_off = face(relinearize_recovery=False)
    faces = (default, off, one_pass, compiled_off)
    assert compiled_off.compiled is not None and off.compiled is None
    rng = np.random.default_rng(11)
    dec = driver.action_map.decision_index
    recoveries = changed = projected = 0
    for seed in (3, 4):
        _, info = driver.reset(seed=seed)
        for f in faces:
            f.reset(0)
        for t in range(80):
            a = env.hold_action()
            a[dec] = rng.uniform(-1, 1, 8)
            if info["constraint_active"]:
                for f in faces:
                    f.set_geometry(0, env.geometry)  # type: ignore[arg-type]
                got = {id(f): f.decide(0, a.copy(), env.hold_action) for f in faces}
                (d_act, d), (o_act, o), (p_act, p), (c_act, c) = (got[id(f)] for f in faces)
                if p.status is ShieldStatus.RECOVERING:  # the first QP's answer, bit for bit
                    recoveries += 1
                    assert o.status is ShieldStatus.RECOVERING and np.array_equal(o_act, p_act)
                    changed += not np.array_equal(o_act, d_act)
                else:  # the default's decision, bit for bit
                    projected += p.status is ShieldStatus.PROJECTED
                    assert o.status is d.status and np.array_equal(o_act, d_act)
                assert c.status is o.status  # the kernel is the reference to round-off
                np.testing.assert_allclose(c_act, o_act, rtol=0, atol=1e-7)
            # Unshielded in every other block of 10 steps: the palm leaves the cylinder, and the shield recovers.
            _, _, _, _, info = (driver if t // 10 % 2 else env).step(a)
    # The palm recovers often (85 of 160 decisions here), and re-linearising changes most of those recoveries (82).
    assert recoveries >= 40 and changed >= 30 and projected >= 20, (recoveries, changed, projected)
    env.close()
