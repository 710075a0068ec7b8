"""ROS 2 message helpers and the hand model's conversions, against hand-worked values and MuJoCo itself."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from service.bridge import ros
from service.bridge.hand import HandModel, ServoMap, actuated_joints, ball_hinges, joint_names
from service.task.env import ConstrainedRelocateEnv


def test_time_conversion_exact_values():
    t = ros.to_time(1.5)
    assert (t.sec, t.nanosec) == (1, 500_000_000)
    t = ros.to_time(1_700_000_000.000_000_25)  # rounds to the nearest ns the float can hold
    assert t.sec == 1_700_000_000 and 0 <= t.nanosec < 1000
    assert ros.from_time(ros.Time(sec=2, nanosec=250_000_000)) == 2.25
    assert ros.stamp_key(ros.Time(sec=3, nanosec=7)) == (3, 7)


def test_command_and_hold_round_trip():
    joints = [f"J{i}" for i in range(3)]
    stamp = ros.Time(sec=5, nanosec=6)
    cmd = ros.read_command(ros.command(stamp, joints, np.array([0.1, -0.2, 0.3]), 0.01))
    assert ros.stamp_key(cmd.stamp) == (5, 6) and cmd.joints == joints
    np.testing.assert_array_equal(cmd.targets, [0.1, -0.2, 0.3])
    hold = ros.read_command(ros.command(stamp, joints, None, 0.01))
    assert hold.targets is None and hold.joints == joints


def test_pose_round_trip_converts_quaternion_order():
    data = ros.pose_stamped(ros.Time(sec=1, nanosec=2), np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.5, -0.5, 0.5]))
    msg = ros.deserialize(data, ros.POSE_STAMPED)  # ROS order x, y, z, w on the wire
    q = msg.pose.orientation
    assert (q.x, q.y, q.z, q.w) == (0.5, -0.5, 0.5, 0.5)
    reading = ros.read_pose(data)
    np.testing.assert_array_equal(reading.quat_wxyz, [0.5, 0.5, -0.5, 0.5])
    np.testing.assert_array_equal(reading.position, [1.0, 2.0, 3.0])


@pytest.fixture(scope="module")
def env():
    e = ConstrainedRelocateEnv()
    e.reset(seed=0)
    return e


@pytest.mark.mujoco
def test_servo_ratio_worked_by_hand(env):
    """force = gain·ctrl + bias1·q is zero at q = -gain/bias1·ctrl: 500/200 = 2.5 for the arm, 1 for fingers."""
    servo = ServoMap.of(env.model)
    assert servo.ratio[:6].tolist() == [2.5] * 6
    assert servo.ratio[6:8].tolist() == [1.0, 1.0]  # wrist: 10 / 10
    assert servo.ratio[8:].tolist() == [1.0] * 22
    ctrl = np.linspace(-1, 1, 30)
    np.testing.assert_allclose(servo.ctrl(servo.targets(ctrl)), ctrl, rtol=0, atol=1e-15)


@pytest.mark.mujoco
def test_joint_order_is_the_models(env):
    names = joint_names(env.model)
    assert names[:3] == ("ARTx", "ARTy", "ARTz") and names[-1] == "THJ0" and len(names) == 30
    assert actuated_joints(env.model) == names  # one actuator per joint, same order here


@pytest.mark.mujoco
def test_ball_hinges_reproduce_mujocos_orientation(env):
    """The three hinge angles from a quaternion, checked by letting MuJoCo's kinematics rebuild it."""
    rng = np.random.default_rng(0)
    m, d = env.model, env.data
    for _ in range(20):
        angles = rng.uniform(-1.4, 1.4, 3)
        d.qpos[33:36] = angles
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(ball_hinges(d.xquat[28].copy()), angles, atol=1e-12)


@pytest.mark.mujoco
def test_sync_reproduces_the_measured_state_and_observation():
    """The bridge's copy, set from a measured state, has the robot's palm and observation."""
    robot = ConstrainedRelocateEnv()
    robot_hand = HandModel(robot)
    obs0, _ = robot.reset(seed=4)
    for _ in range(15):
        robot.step(robot.action_space.sample() * 0.3)
    state = robot_hand.measure()
    bridge_env = ConstrainedRelocateEnv()
    bridge_hand = HandModel(bridge_env)
    bridge_env.reset(options={"initial_state_dict": bridge_hand.initial_state(state)})
    bridge_hand.sync(state)
    np.testing.assert_allclose(bridge_env.palm_pos, robot.palm_pos, atol=1e-12)
    np.testing.assert_allclose(bridge_env.ball_pos, state.ball_pos, atol=1e-12)
    obs = bridge_hand.observation(state)
    np.testing.assert_allclose(obs[:30], robot.data.qpos[:30], atol=0)
    np.testing.assert_allclose(obs[30:33], robot.palm_pos - robot.ball_pos, atol=1e-12)
    # At a reset the measured observation is gymnasium-robotics' own (_get_obs): an independent oracle.
    robot.reset(seed=4)
    reset_state = robot_hand.measure()
    bridge_env.reset(options={"initial_state_dict": bridge_hand.initial_state(reset_state)})
    bridge_hand.sync(reset_state)
    np.testing.assert_allclose(bridge_hand.observation(reset_state), obs0, atol=1e-12)
