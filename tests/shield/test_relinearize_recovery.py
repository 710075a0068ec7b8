"""`ShieldConfig.relinearize_recovery` after a RECOVERING projection: 'never' (the default) executes the first
QP's answer (no re-linearisation pass), 'best' the first or the re-linearised answer, whichever the shield predicts
(each under its own map) less far outside at the hard horizons; every other decision is that of 'always' (the
default until 2026-12-24). Checked on the states of a palm that random actions, unshielded every other ten steps,
drive in and out of a narrow cylinder, for the Python reference and the compiled kernel."""

import numpy as np
import pytest

from shield.config import ShieldConfig
from shield.status import ShieldStatus


def test_default_is_never_and_the_kernel_is_told() -> None:
    from shield.kernel.constants import RELINEARIZE_RECOVERY, KernelConstants

    assert ShieldConfig().relinearize_recovery == "never"
    assert KernelConstants._fields[-1] == "relinearize_recovery"
    assert sorted(RELINEARIZE_RECOVERY.values()) == [0, 1, 2]
    with pytest.raises(ValueError):
        ShieldConfig(relinearize_recovery="sometimes")  # type: ignore[arg-type]


@pytest.mark.mujoco
def test_recoveries_keep_the_first_or_the_better_answer_and_the_rest_is_unchanged() -> None:
    from service.task.env import ConstrainedRelocateEnv
    from service.task.shielded import ShieldedEnv
    from shield.action_shield import ActionShield

    base = dict(enabled=True, refresh_every=1, relinearize_recovery="always")
    env = ConstrainedRelocateEnv(radius=0.03)
    driver = ShieldedEnv(env, ShieldConfig(**base))  # type: ignore[arg-type]

    def face(**update: object) -> ActionShield:
        config = ShieldConfig(**{**base, **update})  # type: ignore[arg-type]
        shield = ActionShield(config, env.act_mean, env.act_rng, env.frame_skip)
        shield.bind(0, env.model, env.data)
        return shield

    faces = {
        "always": face(backend="python"),
        "one_pass": face(backend="python", relinearize=0),
        "never": face(backend="python", relinearize_recovery="never"),
        "best": face(backend="python", relinearize_recovery="best"),
        "never_compiled": face(relinearize_recovery="never"),
        "best_compiled": face(relinearize_recovery="best"),
    }
    assert faces["best_compiled"].compiled is not None and faces["best"].compiled is None
    rng = np.random.default_rng(11)
    dec = driver.action_map.decision_index
    recoveries = changed = projected = best_first = best_second = 0
    for seed in (3, 4):
        _, info = driver.reset(seed=seed)
        for f in faces.values():
            f.reset(0)
        for t in range(80):
            a = env.hold_action()
            a[dec] = rng.uniform(-1, 1, 8)
            if info["constraint_active"]:
                got = {}
                for name, f in faces.items():
                    f.set_geometry(0, env.geometry)  # type: ignore[arg-type]
                    got[name] = f.decide(0, a.copy(), env.hold_action)
                act = {name: g[0] for name, g in got.items()}
                status = {name: g[1].status for name, g in got.items()}
                if status["one_pass"] is ShieldStatus.RECOVERING:
                    recoveries += 1
                    # never: the first QP's answer, bit for bit; best: the first or the re-linearised one
                    assert status["never"] is ShieldStatus.RECOVERING and np.array_equal(act["never"], act["one_pass"])
                    changed += not np.array_equal(act["never"], act["always"])
                    if not np.array_equal(act["always"], act["one_pass"]):
                        first = np.array_equal(act["best"], act["one_pass"])
                        assert first or np.array_equal(act["best"], act["always"])
                        best_first += first
                        best_second += not first
                else:  # the default's decision, bit for bit
                    projected += status["one_pass"] is ShieldStatus.PROJECTED
                    for name in ("never", "best"):
                        assert status[name] is status["always"] and np.array_equal(act[name], act["always"])
                for name in ("never", "best"):  # the kernel is the reference to round-off
                    assert status[f"{name}_compiled"] is status[name]
                    np.testing.assert_allclose(act[f"{name}_compiled"], act[name], rtol=0, atol=1e-7)
            # Unshielded in every other block of 10 steps: the palm leaves the cylinder, and the shield recovers.
            _, _, _, _, info = (driver if t // 10 % 2 else env).step(a)
    # The palm recovers often (85 of 160 decisions here), re-linearising changes most of those recoveries (82), and
    # 'best' keeps either answer (the first 42 times, the re-linearised 40).
    assert recoveries >= 40 and changed >= 30 and projected >= 20, (recoveries, changed, projected)
    assert best_first >= 20 and best_second >= 20, (best_first, best_second)
    env.close()
