"""The hand's MuJoCo model as both ends of the wire see it: joints, poses, servo targets, the observation.

One `ConstrainedRelocateEnv` model (gymnasium-robotics' Adroit relocate) on each side: the simulated robot
steps it, the bridge synchronises its copy to each received joint state and runs forward kinematics, so the
palm, the shield's dynamics and the hold action all come from the same model as in training.

The ball has three slide and three hinge joints (OBJTx/y/z, OBJRx/y/z) under a body with no rotation: its
world position is body_pos + slides, and its orientation the hinges in that order (intrinsic x-y-z).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np
from numpy.typing import NDArray

from service.bridge.wire import RobotSpec
from service.task.env import ACT_DIM, OBS_DIM, ConstrainedRelocateEnv

HAND_JOINTS = 30  # the hand's and arm's joints come first in qpos and qvel; the ball's six follow


class HandState(NamedTuple):
    """One measured state, in the model's joint order (the bridge reorders received joints into it)."""

    qpos: NDArray[np.float64]  # [30] hand and arm joint positions (rad, m)
    qvel: NDArray[np.float64]  # [30] their velocities
    ball_pos: NDArray[np.float64]  # [3] world
    ball_quat: NDArray[np.float64]  # [4] w, x, y, z (MuJoCo's order; ROS's is x, y, z, w)
    target_pos: NDArray[np.float64]  # [3] world


def joint_names(model: mujoco.MjModel) -> tuple[str, ...]:
    """The 30 hand joints in qpos order: the names JointState messages use."""
    return tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(HAND_JOINTS))


def actuated_joints(model: mujoco.MjModel) -> tuple[str, ...]:
    """The joint each actuator drives, in actuator order: the names of the command's positions."""
    return tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, int(j)) for j in model.actuator_trnid[:, 0])


def robot_spec(env: ConstrainedRelocateEnv, robot: str) -> RobotSpec:
    return RobotSpec(robot, OBS_DIM, ACT_DIM, joint_names(env.model), env.act_mean.copy(), env.act_rng.copy())


class ServoMap(NamedTuple):
    """Actuator ctrl <-> joint position target. Every actuator here is a position servo,
    force = gain·ctrl + bias1·q, which settles (unloaded) at q* = -gain/bias1 · ctrl: ctrl itself for the
    fingers (gain 1, bias1 -1), 2.5 ctrl for the arm (500, -200). The command carries q*, in rad or m, what a
    ROS 2 joint trajectory controller expects."""

    ratio: NDArray[np.float64]  # [30] q* / ctrl

    @classmethod
    def of(cls, model: mujoco.MjModel) -> ServoMap:
        gain, bias1 = model.actuator_gainprm[:, 0], model.actuator_biasprm[:, 1]
        if np.any(bias1 >= 0) or np.any(model.actuator_biasprm[:, 0] != 0) or np.any(model.actuator_biasprm[:, 2] != 0):
            raise ValueError("every actuator must be a position servo (bias = [0, -kp, 0]) to command joint targets")
        return cls(-gain / bias1)

    def targets(self, ctrl: NDArray[np.float64]) -> NDArray[np.float64]:
        return ctrl * self.ratio

    def ctrl(self, targets: NDArray[np.float64]) -> NDArray[np.float64]:
        return targets / self.ratio


class HandModel:
    """A `ConstrainedRelocateEnv`'s model, set to received states (the bridge) or read out (the robot)."""

    def __init__(self, env: ConstrainedRelocateEnv) -> None:
        self.env = env
        self.model, self.data = env.model, env.data
        self.joints = joint_names(self.model)
        self.servo = ServoMap.of(self.model)
        self._ball_body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "Object")
        self._target_site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "target")
        self._ball_qpos = slice(HAND_JOINTS, HAND_JOINTS + 6)
        m = self.model
        assert all(m.jnt_qposadr[HAND_JOINTS + k] == HAND_JOINTS + k for k in range(6)), "the ball's joints follow"

    # -- the robot: read the state out --------------------------------------------------------------------
    def measure(self) -> HandState:
        """The current state (kinematics recomputed at the current qpos: after mj_step, MuJoCo's positions
        are those of the last substep's start). Leaves the simulation's future unchanged."""
        mujoco.mj_kinematics(self.model, self.data)
        d = self.data
        return HandState(
            qpos=d.qpos[:HAND_JOINTS].copy(),
            qvel=d.qvel[:HAND_JOINTS].copy(),
            ball_pos=d.xpos[self._ball_body].copy(),
            ball_quat=d.xquat[self._ball_body].copy(),
            target_pos=self.env.target_pos,
        )

    # -- the bridge: set the model to a received state ---------------------------------------------------
    def initial_state(self, s: HandState) -> dict[str, NDArray[np.float64]]:
        """The `reset(options={"initial_state_dict": ...})` of a task that starts in state `s`: the ball's
        body is put where the ball is (slides zero), the target site where the target is."""
        qpos = np.concatenate([s.qpos, np.zeros(3), ball_hinges(s.ball_quat)])
        qvel = np.concatenate([s.qvel, np.zeros(6)])
        return {"qpos": qpos, "qvel": qvel, "obj_pos": s.ball_pos.copy(), "target_pos": s.target_pos.copy()}

    def sync(self, s: HandState, dynamics: bool = True) -> None:
        """Set qpos/qvel to `s` and run mj_forward: kinematics, inertia and contacts for the shield (with
        `dynamics` False only the kinematics, all the observation needs).

        The ball's velocity is not measured (a pose has none) and is set to zero; the shield predicts the arm,
        whose dynamics do not depend on it."""
        d = self.data
        d.qpos[:HAND_JOINTS] = s.qpos
        d.qpos[HAND_JOINTS : HAND_JOINTS + 3] = s.ball_pos - self.model.body_pos[self._ball_body]
        d.qpos[HAND_JOINTS + 3 : HAND_JOINTS + 6] = ball_hinges(s.ball_quat)
        d.qvel[:HAND_JOINTS] = s.qvel
        d.qvel[HAND_JOINTS:] = 0.0
        self.model.site_pos[self._target_site] = s.target_pos
        if dynamics:
            mujoco.mj_forward(self.model, self.data)
        else:
            mujoco.mj_kinematics(self.model, self.data)

    def observation(self, s: HandState) -> NDArray[np.float64]:
        """The policy's 39-D observation after `sync(s)`: joints, palm-ball, palm-target, ball-target."""
        palm = self.env.palm_pos
        return np.concatenate([s.qpos, palm - s.ball_pos, palm - s.target_pos, s.ball_pos - s.target_pos])


def ball_hinges(quat_wxyz: NDArray[np.float64]) -> NDArray[np.float64]:
    """The OBJRx, OBJRy, OBJRz angles a, b, c whose successive rotations Rx(a) Ry(b) Rz(c) give this unit
    quaternion. From the rotation matrix's entries: R02 = sin b, R12 = -sin a cos b, R22 = cos a cos b,
    R01 = -cos b sin c, R00 = cos b cos c (a tenth of scipy's Rotation call, on the control path)."""
    w, x, y, z = (float(v) for v in quat_wxyz)
    r02 = 2.0 * (x * z + w * y)
    r12 = 2.0 * (y * z - w * x)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    r01 = 2.0 * (x * y - w * z)
    r00 = 1.0 - 2.0 * (y * y + z * z)
    return np.array([math.atan2(-r12, r22), math.asin(min(max(r02, -1.0), 1.0)), math.atan2(-r01, r00)])
