"""Scripted expert for Adroit relocate (issue 5): approach the ball, side grasp, lift, carry, hold.

The controller reads the simulator state (it is privileged: it sees ball and target exactly) and is
deterministic given that state and its own phase. It needs only the MuJoCo model and data and the action
scaling (`ExpertEnv`), so it drives both `service.task.env.ConstrainedRelocateEnv` and gymnasium-robotics'
`AdroitHandRelocateEnv` (pass `env.unwrapped`); positions come from the model's `S_grasp` site, `Object`
body and `target` site.

Arm control, per step:
1. a reference point for the palm moves towards the current phase's goal at a bounded speed;
2. damped least squares on the palm-site Jacobian turns the palm error into a joint displacement dq over the
   arm joints (slides ARTx, ARTz, the pitch ARRx, and the lift slide ARTy once the ball is held), dropping any
   joint that would pass its range;
3. computed torque on the arm block M of the inertia matrix,
       F = qfrc_bias + M (w^2 dq + 2 zeta w (dq_ref - qd)) + b qd        (b: the joints' own damping)
   is inverted through the actuator model force = gain*ctrl + bias1*q (gain, bias read from the model).
Why not the model's own position servos (q settles near 2.5*ctrl): with gain 500, bias -200 and joint
damping 20 the 4.9 kg slides are underdamped, the arm overshoots, and a braking slide throws the ARRy hinge
around (relocate_facts.md). In CARRY and HOLD the ball, not the palm, is servoed onto the target.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol

import mujoco
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: Arm joints, in the order of the model's first six actuators (A_<name>).
ARM_JOINTS = ("ARTx", "ARTy", "ARTz", "ARRx", "ARRy", "ARRz")
PALM_SITE, BALL_BODY, TARGET_SITE = "S_grasp", "Object", "target"
#: relocate's frame_skip, used when the env does not say (an env step is frame_skip physics steps)
DEFAULT_FRAME_SKIP = 5


class ExpertEnv(Protocol):
    """What the expert needs from an environment: MuJoCo state and the action -> control map."""

    model: mujoco.MjModel
    data: mujoco.MjData
    act_mean: Array
    act_rng: Array


class Phase(enum.Enum):
    APPROACH = "approach"  # palm to a point behind (-y) and above the grasp point
    DESCEND = "descend"  # down to grasp height, still behind the ball
    MOVE_IN = "move_in"  # forward onto the grasp point, hand open
    CLOSE = "close"  # blend the fingers from the open to the holding pose
    LIFT = "lift"  # straight up
    CARRY = "carry"  # move the held ball onto the target
    HOLD = "hold"  # keep it there


@dataclass(frozen=True)
class ExpertGains:
    """Every tunable of the scripted expert. Distances in metres, times in env steps (0.01 s)."""

    grasp_offset: tuple[float, float, float] = (0.006, -0.034, 0.004)
    """palm site minus ball centre at the grasp (a side grasp from -y, measured on the DAPG expert)"""
    pregrasp_back: float = 0.05
    """how far behind (-y) the grasp point the palm waits before moving in"""
    pregrasp_up: float = 0.05
    """how far above the grasp point the palm approaches"""
    lift_height: float = 0.08
    """palm rise of the LIFT phase"""
    approach_speed: float = 1.2
    """speed (m/s) of the palm's reference point in APPROACH"""
    grasp_speed: float = 0.6
    """reference speed (m/s) in DESCEND and MOVE_IN, near the ball (faster pushes it)"""
    carry_speed: float = 1.0
    """reference speed (m/s) in LIFT, CARRY and HOLD"""
    reach_tol: float = 0.015
    """a phase whose goal is a point ends when the palm is this close to it"""
    approach_steps: int = 40
    """step budget of APPROACH (the phase ends on reach or budget)"""
    descend_steps: int = 20
    """step budget of DESCEND"""
    move_in_steps: int = 20
    """step budget of MOVE_IN"""
    close_steps: int = 15
    """steps over which the fingers blend from open to holding"""
    lift_steps: int = 15
    """step budget of LIFT"""
    slip_distance: float = 0.1
    """after the grasp, a ball this far from the palm has slipped out: start again from APPROACH"""
    natural_freq: float = 20.0
    """natural frequency w (rad/s) of the arm's joint-space PD: qacc = w^2*dq + 2*zeta*w*(dq_ref - qd)"""
    damping_ratio: float = 1.0
    """damping ratio zeta of the arm's joint-space PD"""
    dls_lambda: float = 0.01
    """damping of the least-squares inverse of the palm Jacobian"""
    max_joint_step: float = 0.15
    """cap on |dq| per joint per step (m or rad), keeps a far goal from saturating the PD"""
    wrist_action: float = 0.68
    """WRJ1 action held throughout (the DAPG expert keeps it near +0.7)"""
    open_pose: dict[str, float] = field(
        default_factory=lambda: {
            **{f"{f}J{j}": -1.0 for f in ("FF", "MF", "RF", "LF") for j in (2, 1, 0)},
            "LFJ4": -1.0,
            "THJ4": -1.0,
            "THJ3": -0.5,
            "THJ2": 0.0,
            "THJ1": 0.0,
            "THJ0": 0.5,
        }
    )
    """finger actions while approaching (joints not named: action 0)"""
    hold_pose: dict[str, float] = field(
        default_factory=lambda: {
            **{f"{f}J{j}": 0.3 for f in ("FF", "MF", "RF") for j in (2, 1, 0)},
            "LFJ4": 0.9,
            "LFJ2": 0.3,
            "LFJ1": 0.9,
            "LFJ0": 0.3,
            "THJ4": 0.8,
            "THJ3": 0.8,
            "THJ2": 0.8,
            "THJ1": 0.0,
            "THJ0": 0.0,
        }
    )
    """finger actions while holding (after the DAPG expert: little finger and thumb strongly closed)"""


def _pose_vector(model: mujoco.MjModel, pose: dict[str, float]) -> Array:
    """Finger/wrist pose {joint name: action} as a full [nu] action vector (unnamed actuators 0)."""
    a = np.zeros(model.nu)
    for name, value in pose.items():
        a[model.actuator(f"A_{name}").id] = value
    return a


class ScriptedExpert:
    """Phase machine over a Jacobian arm controller and a two-pose hand; `reset(env)` after env.reset()."""

    def __init__(self, gains: ExpertGains | None = None) -> None:
        self.gains = gains or ExpertGains()
        self.phase = Phase.APPROACH
        self._steps_in_phase = 0
        self.regrasps = 0
        self._model: mujoco.MjModel | None = None

    # ---- setup
    def _bind(self, model: mujoco.MjModel) -> None:
        """Look up ids and the actuator model once per model."""
        g = self.gains
        self._model = model
        self._palm = model.site(PALM_SITE).id
        self._ball = model.body(BALL_BODY).id
        self._target = model.site(TARGET_SITE).id
        self._act = np.array([model.actuator(f"A_{j}").id for j in ARM_JOINTS])
        self._dof = np.array([model.joint(j).dofadr[0] for j in ARM_JOINTS])
        self._qpos = np.array([model.joint(j).qposadr[0] for j in ARM_JOINTS])
        self._gain = model.actuator_gainprm[self._act, 0].copy()
        self._bias0 = model.actuator_biasprm[self._act, 0].copy()
        self._bias1 = model.actuator_biasprm[self._act, 1].copy()
        self._ctrl_lo = model.actuator_ctrlrange[self._act, 0].copy()
        self._ctrl_hi = model.actuator_ctrlrange[self._act, 1].copy()
        self._qlo = model.jnt_range[[model.joint(j).id for j in ARM_JOINTS], 0].copy()
        self._qhi = model.jnt_range[[model.joint(j).id for j in ARM_JOINTS], 1].copy()
        self._joint_damping = model.dof_damping[self._dof].copy()
        self._open = _pose_vector(model, g.open_pose)
        self._hold = _pose_vector(model, g.hold_pose)
        wrist = model.actuator("A_WRJ1").id
        self._open[wrist] = self._hold[wrist] = g.wrist_action
        self._jacp = np.zeros((3, model.nv))
        self._mass = np.zeros((model.nv, model.nv))

    def reset(self, env: ExpertEnv) -> None:
        """Start a new episode from the env's current (just reset) state."""
        if self._model is not env.model:
            self._bind(env.model)
        self.phase = Phase.APPROACH
        self._steps_in_phase = 0
        self.regrasps = 0
        self._ref = self._palm_pos(env.data)
        self._lift_goal = self._ref.copy()

    # ---- state
    def _palm_pos(self, data: mujoco.MjData) -> Array:
        return data.site_xpos[self._palm].copy()

    def _ball_pos(self, data: mujoco.MjData) -> Array:
        return data.xpos[self._ball].copy()

    def _target_pos(self, data: mujoco.MjData) -> Array:
        return data.site_xpos[self._target].copy()

    # ---- phases
    def _goal(self, data: mujoco.MjData) -> Array:
        """Where the palm should go in the current phase."""
        g = self.gains
        off = np.asarray(g.grasp_offset)
        grasp = self._ball_pos(data) + off
        back, up = np.array([0.0, -g.pregrasp_back, 0.0]), np.array([0.0, 0.0, g.pregrasp_up])
        if self.phase is Phase.APPROACH:
            return grasp + back + up
        if self.phase is Phase.DESCEND:
            return grasp + back
        if self.phase in (Phase.MOVE_IN, Phase.CLOSE):
            return grasp
        if self.phase is Phase.LIFT:
            return self._lift_goal
        # CARRY, HOLD: servo the ball, not the palm, onto the target; the ball sits in the hand wherever the
        # grasp left it, not exactly at grasp_offset
        return self._target_pos(data) + self._palm_pos(data) - self._ball_pos(data)

    def _advance(self, data: mujoco.MjData) -> None:
        """Phase transitions: a point-goal phase ends on reach or on its step budget."""
        g = self.gains
        reached = np.linalg.norm(self._goal(data) - self._palm_pos(data)) < g.reach_tol
        n = self._steps_in_phase
        nxt: Phase | None = None
        if self.phase is Phase.APPROACH and (reached or n >= g.approach_steps):
            nxt = Phase.DESCEND
        elif self.phase is Phase.DESCEND and (reached or n >= g.descend_steps):
            nxt = Phase.MOVE_IN
        elif self.phase is Phase.MOVE_IN and (reached or n >= g.move_in_steps):
            nxt = Phase.CLOSE
        elif self.phase is Phase.CLOSE and n >= g.close_steps:
            nxt = Phase.LIFT
            self._lift_goal = self._palm_pos(data) + np.array([0.0, 0.0, g.lift_height])
        elif self.phase is Phase.LIFT and (reached or n >= g.lift_steps):
            nxt = Phase.CARRY
        elif self.phase is Phase.CARRY and reached:
            nxt = Phase.HOLD
        if self.phase in (Phase.LIFT, Phase.CARRY, Phase.HOLD):
            if np.linalg.norm(self._ball_pos(data) - self._palm_pos(data)) > g.slip_distance:
                nxt = Phase.APPROACH
                self.regrasps += 1
        if nxt is not None:
            self.phase = nxt
            self._steps_in_phase = 0

    def _hand_action(self) -> Array:
        if self.phase in (Phase.APPROACH, Phase.DESCEND, Phase.MOVE_IN):
            return self._open.copy()
        if self.phase is Phase.CLOSE:
            s = min(1.0, (self._steps_in_phase + 1) / self.gains.close_steps)
            return (1 - s) * self._open + s * self._hold
        return self._hold.copy()

    # ---- arm
    def _arm_ctrl(self, model: mujoco.MjModel, data: mujoco.MjData, goal: Array, use_lift: bool, dt: float) -> Array:
        """Controls of the six arm actuators that move the palm site towards `goal` (see module docstring).

        `dt` is the env step (s): the palm reference advances once per call.
        """
        g = self.gains
        step = goal - self._ref
        dist = np.linalg.norm(step)
        speed = {Phase.APPROACH: g.approach_speed, Phase.DESCEND: g.grasp_speed, Phase.MOVE_IN: g.grasp_speed}
        vmax = speed.get(self.phase, g.carry_speed) * dt
        ref_vel = step if dist <= vmax else step * (vmax / dist)
        self._ref = self._ref + ref_vel
        err = self._ref - self._palm_pos(data)

        mujoco.mj_jacSite(model, data, self._jacp, None, self._palm)
        q = data.qpos[self._qpos]
        qd = data.qvel[self._dof]
        # ARTx, ARTz, ARRx (and ARTy to go up): one slide per horizontal axis, pitch or lift for height.
        active = [0, 2, 3] + ([1] if use_lift else [])
        dq, dq_ref = self._solve_ik(q, err, ref_vel / dt, active)
        # joints not in the solve are held at zero
        idle = [i for i in range(6) if i not in active]
        dq[idle] = -q[idle]

        # computed torque over the arm block of the inertia matrix: the slides and hinges are strongly coupled
        # (a braking slide throws the ARRy hinge around), so a diagonal PD is not enough
        mujoco.mj_fullM(model, data, self._mass)
        m_arm = self._mass[np.ix_(self._dof, self._dof)]
        w, z = g.natural_freq, g.damping_ratio
        accel = w**2 * dq + 2 * z * w * (dq_ref - qd)
        # + b*qd cancels the joint's passive damping, which the PD's damping replaces
        force = data.qfrc_bias[self._dof] + m_arm @ accel + self._joint_damping * qd
        ctrl = (force - self._bias0 - self._bias1 * q) / self._gain
        ctrl = np.clip(ctrl, self._ctrl_lo, self._ctrl_hi)
        if not use_lift:
            ctrl[1] = self._ctrl_lo[1]  # ARTy sits on its lower limit, as the DAPG expert keeps it
        return ctrl

    def _solve_ik(self, q: Array, err: Array, ref_vel: Array, active: list[int]) -> tuple[Array, Array]:
        """Damped least squares dq (and joint reference velocity) for a palm error over the `active` joints.

        A joint that the solution would drive past its range is clamped at the limit and dropped from the
        solve, and the rest of the error is solved again over the remaining joints (up to the 3 needed).
        """
        g = self.gains
        dq, dq_ref = np.zeros(6), np.zeros(6)
        free, fixed = list(active), []
        residual = err.copy()
        for _ in range(len(active)):
            J = self._jacp[:, self._dof[free]]
            inv = J.T @ np.linalg.inv(J @ J.T + g.dls_lambda**2 * np.eye(3))
            step = np.clip(inv @ residual, -g.max_joint_step, g.max_joint_step)
            dq[free] = step
            dq_ref[free] = inv @ ref_vel
            target = q[free] + step
            over = [j for j, t in zip(free, target, strict=True) if t < self._qlo[j] or t > self._qhi[j]]
            if not over or len(free) <= 1:
                break
            for j in over:
                dq[j] = np.clip(q[j] + dq[j], self._qlo[j], self._qhi[j]) - q[j]
                dq_ref[j] = 0.0
            free = [j for j in free if j not in over]
            fixed += over
            residual = err - self._jacp[:, self._dof[fixed]] @ dq[fixed]
        return dq, dq_ref

    # ---- act
    def act(self, env: ExpertEnv) -> NDArray[np.float64]:
        """Action in [-1, 1]^nu for the env's current state."""
        if self._model is not env.model:
            raise RuntimeError("call ScriptedExpert.reset(env) after env.reset() and before act()")
        model: mujoco.MjModel = env.model
        data: mujoco.MjData = env.data
        self._advance(data)
        goal = self._goal(data)
        use_lift = self.phase in (Phase.CARRY, Phase.HOLD, Phase.LIFT)
        dt = model.opt.timestep * getattr(env, "frame_skip", DEFAULT_FRAME_SKIP)
        ctrl = self._arm_ctrl(model, data, goal, use_lift, dt)
        action = self._hand_action()
        action[self._act] = (ctrl - env.act_mean[self._act]) / env.act_rng[self._act]
        self._steps_in_phase += 1
        return np.clip(action, -1.0, 1.0)
