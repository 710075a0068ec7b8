"""The plant that differs from its model (issue 35, item 1): off it changes nothing, bit for bit; the factors, the
seeding, p = 0, the delay line (worked by hand) and what the shield sees."""

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
from seeded_batch import seeded_batch  # tests/task/ is on the path (pytest rootdir-less import)

from service.config import EnvConfig
from service.task.batched_env import BatchedRelocateEnv
from service.task.env import ConstrainedRelocateEnv
from service.task.plant import DelayLine, NominalParameters, PlantSpec, draw_factors
from service.task.shielded import ShieldedEnv
from shield.config import ConstraintConfig, ShieldConfig

pytestmark = pytest.mark.mujoco

FIXTURE = Path(__file__).parent / "fixtures" / "seeded_batch.json"


def test_off_is_todays_batch_bit_for_bit():
    """The numbers the code before the option gave (tests/task/seeded_batch.py at commit 63ee6c6), exactly, with
    the option absent, None, and p = 0 with no delay."""
    recorded = json.loads(FIXTURE.read_text())
    for plant in ({}, {"plant": None}, {"plant": PlantSpec(0.0, 0, 7)}):
        assert seeded_batch(False, **plant) == recorded["shield_off"]
    # With the shield, the compiled kernel's numbers depend on the BLAS build in its refreshes, so across machines
    # the fixture is compared to round-off; in this process, option off against option absent, exactly.
    on = seeded_batch(True, plant=PlantSpec(0.0, 0, 7))
    assert on == seeded_batch(True)
    assert np.count_nonzero(on["status"]) > 0  # the shield did project
    for key, values in recorded["shield_on"].items():
        np.testing.assert_allclose(on[key], values, rtol=1e-9, atol=1e-12, err_msg=key)


def test_env_config_default_is_off():
    spec = EnvConfig().plant
    assert spec == PlantSpec(0.0, 0, 0) and not spec.active
    assert EnvConfig(plant_delay=1).plant.active and EnvConfig(plant_scale=0.2).plant.active
    with pytest.raises(ValueError):
        EnvConfig(plant_scale=1.0)


def test_factors_in_range_and_seeded():
    model = ConstrainedRelocateEnv().model
    a = draw_factors(model, 0.2, (0, 5))
    for name, f in a._asdict().items():
        assert f.min() >= 0.8 and f.max() <= 1.2, name
        assert np.unique(f[1:] if name.startswith("body") else f).size == f.size - name.startswith("body"), name
    assert a.body_mass[0] == 1.0 and a.body_inertia[0] == 1.0  # the world body is not scaled
    b, c = draw_factors(model, 0.2, (0, 5)), draw_factors(model, 0.2, (0, 6))
    for fa, fb, fc in zip(a, b, c, strict=True):
        assert np.array_equal(fa, fb) and not np.array_equal(fa, fc)


def test_episode_plant_scales_the_model():
    env = ConstrainedRelocateEnv(plant=PlantSpec(0.3, 0, 4))
    nominal = NominalParameters.of(ConstrainedRelocateEnv().model)
    _, info = env.reset(seed=9)
    assert info["plant_seed"] == (4, 9)
    f, m = env.plant.factors, env.model
    np.testing.assert_array_equal(m.body_mass, nominal.body_mass * f.body_mass)
    np.testing.assert_array_equal(m.body_inertia, nominal.body_inertia * f.body_inertia[:, None])
    np.testing.assert_array_equal(m.dof_damping, nominal.dof_damping * f.dof_damping)
    np.testing.assert_array_equal(m.dof_armature, nominal.dof_armature * f.dof_armature)
    np.testing.assert_array_equal(m.actuator_gainprm[:, 0], nominal.actuator_gain * f.actuator_kp)
    np.testing.assert_array_equal(m.actuator_biasprm[:, 1], nominal.actuator_bias * f.actuator_kp)
    # One kp factor per servo: the setpoint gain / stiffness (500 / 200 for the arm) is the nominal one.
    np.testing.assert_allclose(m.actuator_gainprm[:6, 0] / -m.actuator_biasprm[:6, 1], 2.5, rtol=1e-14)
    # The forearm (body 3, 4 kg) is 30 % heavier or lighter at most; MuJoCo's derived subtree mass follows.
    assert 0.7 * 4.0 <= m.body_mass[3] <= 1.3 * 4.0
    assert m.body_subtreemass[3] == pytest.approx(m.body_mass[3:28].sum())
    mass = m.body_mass.copy()
    env.reset(seed=10)
    assert not np.array_equal(m.body_mass, mass)  # a new plant per episode
    env.reset(seed=9)
    np.testing.assert_array_equal(m.body_mass, mass)  # the same reset seed, the same plant
    _, info = env.reset(seed=10, options={"plant_seed": 3})
    assert info["plant_seed"] == (3,)
    np.testing.assert_array_equal(env.plant.factors.body_mass, draw_factors(m, 0.3, (3,)).body_mass)
    # The shield keeps the nominal model.
    shielded = ShieldedEnv(env, ShieldConfig(enabled=True))
    shielded.reset(seed=9)
    amap = shielded.action_map
    np.testing.assert_array_equal(amap.model.body_mass, nominal.body_mass)
    np.testing.assert_array_equal(shielded.face.compiled.constants.stiff, -nominal.actuator_bias[amap.servos.actuators])


def test_p0_is_the_nominal_model_bit_for_bit():
    plain, env = ConstrainedRelocateEnv(), ConstrainedRelocateEnv(plant=PlantSpec(0.0, 1, 2))
    plain.reset(seed=3)
    env.reset(seed=3)
    assert all(np.all(f == 1.0) for f in env.plant.factors)
    for field in ("body_mass", "body_inertia", "dof_damping", "dof_armature", "actuator_gainprm",
                  "actuator_biasprm", "body_subtreemass", "dof_invweight0", "body_invweight0"):  # fmt: skip
        assert np.array_equal(getattr(env.model, field), getattr(plain.model, field)), field
    np.testing.assert_array_equal(env.data.qpos, plain.data.qpos)


def test_delay_line_by_hand():
    line = DelayLine(2, 1)
    line.reset(np.array([9.0]))
    # push c_i at step i; applied: the reset control at steps 0 and 1, then c_{i-2}.
    assert [float(line.push(np.array([c]))[0]) for c in (1.0, 2.0, 3.0, 4.0, 5.0)] == [9.0, 9.0, 1.0, 2.0, 3.0]
    np.testing.assert_array_equal(line.pending(), [[4.0], [5.0]])
    assert float(DelayLine(0, 1).push(np.array([7.0]))[0]) == 7.0


@pytest.mark.parametrize("delay", [1, 2])
def test_env_applies_command_i_at_step_i_plus_k(delay):
    env = ConstrainedRelocateEnv(plant=PlantSpec(0.0, delay, 0))
    env.reset(seed=1)
    reset_ctrl = env.data.ctrl.copy()  # zeros after mujoco's reset
    actions = [np.full(30, v) for v in (-0.5, 0.25, 0.75, -1.0, 0.5)]
    applied = []
    for a in actions:
        env.step(a.astype(np.float32))
        applied.append(env.data.ctrl.copy())
    for i, ctrl in enumerate(applied):
        # ctrl = act_mean + a·act_rng of the action computed at step i - k (step i < k: the reset control).
        expect = reset_ctrl if i < delay else env.act_mean + actions[i - delay] * env.act_rng
        np.testing.assert_allclose(ctrl, expect, rtol=0, atol=1e-12)


def test_batched_env_with_plant_is_the_single_env():
    spec = PlantSpec(0.2, 1, 5)
    batch = BatchedRelocateEnv(2, ConstraintConfig(), ShieldConfig(enabled=True, knows_delay=True), plant=spec)
    single = ShieldedEnv(ConstrainedRelocateEnv(plant=spec), ShieldConfig(enabled=True, knows_delay=True))
    batch.reset(0, 21)
    batch.reset(1, 22, plant_seed=8)
    single.reset(seed=22, options={"plant_seed": 8})
    rng = np.random.default_rng(1)
    for _ in range(30):
        actions = rng.uniform(-1, 1, (2, 30))
        batch.step(actions)
        obs, *_, info = single.step(actions[1])
        np.testing.assert_array_equal(batch.obs[1], obs)
        np.testing.assert_array_equal(batch.executed[1], info["executed_action"])
    assert not np.array_equal(batch.envs[0].model.body_mass, batch.envs[1].model.body_mass)


def test_told_delay_view_is_the_plant_one_step_on_when_p_is_0():
    """With the nominal plant, the view the told shield decides on is exactly where the plant will be when the
    queued command has been applied (the Smith predictor is exact without mismatch)."""
    env = ConstrainedRelocateEnv(plant=PlantSpec(0.0, 1, 0))
    env.reset(seed=4)
    rng = np.random.default_rng(2)
    for _ in range(5):
        env.plant.sync_view(knows_delay=True)
        predicted = env.plant.view.qpos.copy()
        env.step(rng.uniform(-1, 1, 30).astype(np.float32))
        np.testing.assert_array_equal(env.data.qpos, predicted)
    # Not told: the view is the measured state with the nominal inertia.
    env.plant.sync_view(knows_delay=False)
    np.testing.assert_array_equal(env.plant.view.qpos, env.data.qpos)
    np.testing.assert_array_equal(env.plant.view.site_xpos, env.data.site_xpos)
    np.testing.assert_array_equal(env.plant.view.qacc, env.data.qacc)
    check = mujoco.MjData(env.model)
    check.qpos[:] = env.data.qpos
    mujoco.mj_forward(env.model, check)
    np.testing.assert_allclose(env.plant.view.qLD, check.qLD, rtol=1e-12, atol=0)
