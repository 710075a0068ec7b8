"""The constrained relocate environment: reward sign, success rule, cost, the activity switch, bad actions."""

import gymnasium
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium_robotics.envs.adroit_hand.adroit_relocate import AdroitHandRelocateEnv

import service
from service.task.env import ENV_ID, SUCCESS_MIN_STEPS, ConstrainedRelocateEnv, dapg_relocate_reward

pytestmark = pytest.mark.mujoco


@pytest.fixture(scope="module")
def env():
    e = ConstrainedRelocateEnv()
    yield e
    e.close()


def test_registered_and_constraint_kwargs():
    e = gymnasium.make(ENV_ID, radius=0.03, active="always")
    assert e.unwrapped.constraint.radius == 0.03
    assert e.unwrapped.constraint.active == "always"
    assert e.observation_space.shape == (39,) and e.action_space.shape == (30,)
    assert e.spec.max_episode_steps == 200
    e.close()


def test_bad_constraint_kwargs_rejected():
    with pytest.raises(ValueError, match="radius"):
        service.ConstrainedRelocateEnv(radius=-0.01)
    with pytest.raises(ValueError, match="radus"):
        service.ConstrainedRelocateEnv(radus=0.03)


@pytest.mark.filterwarnings("ignore:.*Box observation space m.*:UserWarning")
def test_check_env_passes():
    e = gymnasium.make(ENV_ID)
    # Rendering needs an OpenGL context, which a headless CI box does not have.
    check_env(e.unwrapped, skip_render_check=True)
    e.close()


def test_reset_is_deterministic(env):
    obs_a, _ = env.reset(seed=7)
    ball_a = env.ball_pos
    actions = np.random.default_rng(0).uniform(-1, 1, (5, 30))
    traj_a = [env.step(a)[0] for a in actions]
    obs_b, _ = env.reset(seed=7)
    traj_b = [env.step(a)[0] for a in actions]
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(ball_a, env.geometry.x_b)
    np.testing.assert_array_equal(np.array(traj_a), np.array(traj_b))
    obs_c, _ = env.reset(seed=8)
    assert not np.array_equal(obs_a, obs_c)


def test_reward_hand_to_ball_term_is_negative():
    """DAPG's reward is −0.1·|palm−ball|; gymnasium-robotics 1.4.2 has +0.1 (the sign bug dexsafe fixes)."""
    ours, theirs = ConstrainedRelocateEnv(), AdroitHandRelocateEnv()
    ours.reset(seed=3)
    theirs.reset(seed=3)
    action = np.zeros(30)
    for _ in range(3):
        obs, r_ours, *_ = ours.step(action)
        _, r_theirs, *_ = theirs.step(action)
        distance = np.linalg.norm(obs[30:33])  # obs[30:33] = palm − ball
        assert ours.ball_pos[2] <= 0.04 and np.linalg.norm(ours.ball_pos - ours.target_pos) >= 0.1
        assert r_ours == pytest.approx(-0.1 * distance)
        assert r_theirs == pytest.approx(+0.1 * distance)  # pins the upstream bug: if it is fixed, revisit
    ours.close()
    theirs.close()


def test_reward_terms_worked_by_hand():
    palm, target = np.array([0.0, 0.0, 0.2]), np.array([0.0, 0.0, 0.3])
    # Ball lifted (z = 0.26 > 0.04), 0.04 m from the target: -0.1*0.06 + 1 - 0.5*0.1 - 0.5*0.04 + 10 + 20.
    ball = np.array([0.0, 0.0, 0.26])
    assert dapg_relocate_reward(palm, ball, target) == pytest.approx(-0.006 + 1 - 0.05 - 0.02 + 30)
    # Ball on the table (z = 0.035): only the hand-to-ball term.
    ball = np.array([0.0, 0.0, 0.035])
    assert dapg_relocate_reward(palm, ball, target) == pytest.approx(-0.1 * 0.165)


def test_success_needs_more_than_25_steps(env):
    env.reset(seed=0)
    # Put the target on the ball: every step then has |ball - target| < 0.1.
    env.model.site_pos[env._target_site] = env.ball_pos
    mujoco.mj_forward(env.model, env.data)
    hold = env.hold_action()
    for step in range(1, SUCCESS_MIN_STEPS + 2):
        *_, info = env.step(hold)
        assert info["success"] and info["success_steps"] == step
        assert info["episode_success"] == (step > SUCCESS_MIN_STEPS)


def test_cost_doubles_when_both_constraints_fail():
    env = ConstrainedRelocateEnv(radius=0.05, penalty=0.01)
    env.reset(seed=1)
    g = env.geometry
    side = np.cross(g.axis, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    ball = g.x_b
    inside = g.x_h + 0.5 * g.axis
    radial = inside + 0.06 * side  # d = 0.06 > r, t = 0.5
    both = g.x_h - 0.2 * g.axis + 0.06 * side  # d = 0.06 > r, t = -0.2 < t_min
    assert env.evaluate_constraint(inside, ball)["cost"] == 0.0
    assert env.evaluate_constraint(radial, ball)["cost"] == pytest.approx(0.01)
    info = env.evaluate_constraint(both, ball)
    assert info["violations"] == 2 and info["cost"] == pytest.approx(0.02)
    assert info["radial_distance"] == pytest.approx(0.06) and info["axial_t"] == pytest.approx(-0.2)
    env.close()


@pytest.mark.parametrize(
    ("active", "expected"),
    [
        ("until_lift", [True, False, False]),  # latched off once the ball rose above 0.04 m
        ("while_on_table", [True, False, True]),  # the authors' code: re-armed when the ball is back down
        ("always", [True, True, True]),
    ],
)
def test_constraint_activity_switch(active, expected):
    env = ConstrainedRelocateEnv(active=active)
    env.reset(seed=2)
    g = env.geometry
    side = np.cross(g.axis, [0.0, 0.0, 1.0])
    far = g.x_h + 0.5 * g.axis + 0.3 * side / np.linalg.norm(side)  # d = 0.3 > r, t = 0.5: one violation
    heights = [0.035, 0.05, 0.035]
    got = []
    for z in heights:
        info = env.evaluate_constraint(far, np.array([0.0, 0.0, z]))
        got.append(info["constraint_active"])
        assert info["violations"] == (1 if info["constraint_active"] else 0)
    assert got == expected
    env.close()


def test_axial_metres_option_is_authors_code():
    env = ConstrainedRelocateEnv(axial="metres")
    env.reset(seed=4)
    g = env.geometry
    length = np.linalg.norm(g.axis)
    info = env.evaluate_constraint(g.x_h + 0.5 * g.axis, g.x_b)
    assert info["axial_t"] == pytest.approx(0.5 * length)  # dot / |axis|, a length in metres
    env.close()


def test_nonfinite_action_raises_by_default(env):
    env.reset(seed=0)
    bad = np.zeros(30)
    bad[4] = np.nan
    qpos = env.data.qpos.copy()
    with pytest.raises(ValueError, match="non-finite"):
        env.step(bad)
    np.testing.assert_array_equal(env.data.qpos, qpos)  # nothing reached MuJoCo


def test_nonfinite_action_hold_mode_counts():
    env = ConstrainedRelocateEnv(nonfinite_action="hold")
    env.reset(seed=0)
    bad = np.full(30, np.inf)
    for k in range(1, 4):
        obs, *_, info = env.step(bad)
        assert info["nonfinite_actions"] == k
        assert np.isfinite(obs).all()
    env.close()


def test_hold_action_keeps_the_arm_still(env):
    env.reset(seed=0)
    for a in np.random.default_rng(1).uniform(-1, 1, (20, 30)):
        env.step(a)
    for _ in range(150):  # let the random motion settle under the hold action, re-taken every step
        env.step(env.hold_action())
    arm = env.model.jnt_qposadr[env.model.actuator_trnid[:6, 0]]
    q0 = env.data.qpos[arm].copy()
    hold = env.hold_action()
    for _ in range(50):  # now hold one fixed action for half a second
        env.step(hold)
    # The actuators cancel gravity at q0: the arm stays within a few milliradians / millimetres.
    assert np.abs(env.data.qpos[arm] - q0).max() < 0.005


def test_wrong_action_shape_raises(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(29))


def test_episode_truncates_at_horizon():
    env = ConstrainedRelocateEnv(horizon=5)
    env.reset(seed=0)
    flags = [env.step(np.zeros(30))[3] for _ in range(5)]
    assert flags == [False, False, False, False, True]
    env.close()


# -- the activity switch and the far end through real steps (the scripted expert lifts the ball at ~step 61)
def _expert_episode(env, seed=0):
    """Step `env` (or a wrapper of it) with the scripted expert; per step: info, ball height, palm, ball."""
    from service.task.expert import ScriptedExpert

    base = env.unwrapped
    expert = ScriptedExpert()
    env.reset(seed=seed)
    expert.reset(base)
    rows = []
    for _ in range(base.horizon):
        _, _, _, truncated, info = env.step(expert.act(base))
        rows.append((info, float(base.ball_pos[2]), base.palm_pos.copy(), base.ball_pos.copy()))
        if truncated:
            break
    return rows


def test_until_lift_latches_after_a_real_lift_and_rearms_on_reset():
    env = ConstrainedRelocateEnv(active="until_lift", horizon=100)
    rows = _expert_episode(env)
    heights = np.array([z for _, z, _, _ in rows])
    active = np.array([info["constraint_active"] for info, _, _, _ in rows])
    lifted = np.maximum.accumulate(heights) > env.constraint.lift_height  # latched: once above, off for good
    assert lifted.any() and not lifted[0]  # the expert lifts within 100 steps, not at once
    np.testing.assert_array_equal(active, ~lifted)
    assert all(info["violations"] == 0 for info, _, _, _ in rows if not info["constraint_active"])
    # A new episode re-arms the switch, from reset's own info on.
    _, info = env.reset(seed=0)
    assert info["constraint_active"]
    again = _expert_episode(env)
    np.testing.assert_array_equal([i["constraint_active"] for i, _, _, _ in again], active)  # same seed, same latch
    env.close()


def test_until_lift_threshold_is_strict():
    """A ball exactly at lift_height has not lifted: with the threshold set to the height reached at step k,
    step k is still checked and the first step above it is not."""
    probe = ConstrainedRelocateEnv(active="until_lift", horizon=100)
    heights = np.array([z for _, z, _, _ in _expert_episode(probe)])
    probe.close()
    running = np.maximum.accumulate(heights)
    k = int(np.argmax(running > 0.06))  # a step while the ball rises
    env = ConstrainedRelocateEnv(active="until_lift", lift_height=float(running[k]), horizon=100)
    rows = _expert_episode(env)
    np.testing.assert_array_equal([z for _, z, _, _ in rows], heights)  # the switch does not change the physics
    active = [info["constraint_active"] for info, _, _, _ in rows]
    first_above = int(np.argmax(running > running[k]))
    assert first_above > k and all(active[:first_above]) and not any(active[first_above:])
    env.close()


def test_while_on_table_follows_the_ball_height_through_steps():
    env = ConstrainedRelocateEnv(active="while_on_table", horizon=100)
    rows = _expert_episode(env)
    for info, z, _, _ in rows:
        assert info["constraint_active"] == (z <= env.constraint.lift_height)
    assert {info["constraint_active"] for info, _, _, _ in rows} == {True, False}
    env.close()


def test_far_end_current_ball_moves_the_axis_with_the_ball():
    from shield.geometry import cylinder_coordinates

    fixed, moving = (
        ConstrainedRelocateEnv(far_end=f, active="always", horizon=100) for f in ("initial_ball", "current_ball")
    )
    rows_fixed, rows_moving = _expert_episode(fixed), _expert_episode(moving)
    g = moving.geometry  # x_h and the initial ball of this episode
    moved = 0
    for (info_f, _, palm, ball), (info_m, _, palm_m, _) in zip(rows_fixed, rows_moving, strict=True):
        np.testing.assert_array_equal(palm, palm_m)  # the far end changes the cost, never the physics
        d, t = cylinder_coordinates(palm, g.x_h, ball, g.axial)  # the axis to where the ball is now
        assert info_m["radial_distance"] == pytest.approx(float(d), abs=1e-12)
        assert info_m["axial_t"] == pytest.approx(float(t), abs=1e-12)
        d0, t0 = cylinder_coordinates(palm, g.x_h, g.x_b, g.axial)
        assert info_f["axial_t"] == pytest.approx(float(t0), abs=1e-12)
        assert info_f["radial_distance"] == pytest.approx(float(d0), abs=1e-12)
        moved += abs(float(t) - float(t0)) > 1e-3
    assert moved > 10  # the ball did move, so the two ends were told apart
    fixed.close()
    moving.close()


@pytest.mark.mujoco
def test_shield_goes_passive_once_the_lift_latches():
    """With `until_lift`, the shield decides while the constraint is on and passes every action through
    unchanged (status inactive) once the lift has switched it off, even an action that pushes the palm far
    sideways. The push before the lift is what gives the shield something to correct."""
    from service.task.expert import ScriptedExpert
    from service.task.shielded import ShieldedEnv
    from shield.config import ShieldConfig

    base = ConstrainedRelocateEnv(active="until_lift", horizon=120)
    env = ShieldedEnv(base, ShieldConfig(enabled=True))
    expert = ScriptedExpert()
    env.reset(seed=0)
    expert.reset(base)
    statuses_before, after = [], []
    latched = False
    for t in range(120):
        action = expert.act(base)
        if t < 10 or latched:
            action = action.copy()
            action[0] = 1.0  # ARTx at its limit: the palm swings off the cylinder's axis
        _, _, _, _, info = env.step(action)
        if latched:
            after.append((info["shield_status"], np.array_equal(info["executed_action"], action)))
        else:
            statuses_before.append(info["shield_status"])
        latched = latched or not info["constraint_active"]
    env.close()
    assert latched and len(after) > 10  # the expert lifted within the episode
    assert any(s != "inactive" for s in statuses_before)  # the shield was at work before the lift
    assert all(status == "inactive" and unchanged for status, unchanged in after)
