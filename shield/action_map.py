"""The affine map from the three translation actions to the palm position they command: p(a_t) = p0 + M a_t.

Derived from the MuJoCo model, not hard-coded (numbers below are what the relocate model gives; see
/work/shared/reference/relocate_facts.md):

- an arm actuator's force is gain·ctrl + bias1·q (gain 500, bias1 −200), so, with the generalised gravity force
  g(q) (`qfrc_bias` at rest), a joint settles where gain·ctrl + bias1·q = g(q):
      q_ss = (gain·ctrl − g) / (−bias1)   ≈ 2.5·ctrl − g/200, clipped to the joint range;
- ctrl = act_mean + a·act_rng per axis: the three axes have different ranges, so a circle in metres is an ellipse
  in action space, which is why M is not a multiple of the identity;
- the slides ARTx/y/z come before every hinge on the forearm body, so they translate the rest of the chain
  rigidly: palm(q) = palm(q_slides = 0, q_rest) + J_t q_slides exactly, with J_t the constant slide columns of the
  palm-site Jacobian (ARTx → −x world, ARTy → +z, ARTz → +y);
- gravity matters: the 4.9 kg arm sags on ARTy by ~12 cm of its 20 cm stroke at a mid command and pitches ARRx by
  ~0.08 rad, so g is computed at the predicted configuration (one fixed-point pass), not ignored.

The offset p0 holds everything the shield does not decide: the palm position with the slides at zero and every
other joint of the palm's chain (arm hinges ARRx/y/z, wrist WRJ1/0) at the steady state of the policy's own
commands, plus the slides' gravity offset. Only the three translation components are decision variables.

The map is exact at steady state inside the box [lo, hi] (the actions whose slide targets lie within the joint
range); outside it a slide saturates at its limit. Transients are not modelled here: the arm overshoots a step
command, which `shield.projection` covers with a margin and a velocity lead (see docs/shield.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: The translation actuators, in the model's order (indices 0, 1, 2 of the 30-dim action).
TRANSLATION_ACTUATORS = ("A_ARTx", "A_ARTy", "A_ARTz")
PALM_SITE = "S_grasp"


@dataclass(frozen=True)
class AffineMap:
    """p(a_t) = p0 + M a_t for the translation actions a_t in [lo, hi] (shapes: p0 [3], M [3, 3], lo/hi [3])."""

    p0: Array
    M: Array
    lo: Array
    hi: Array

    def __call__(self, a_t: Array) -> Array:
        """Commanded palm position(s) for a_t of shape [3] or [N, 3] (clipped to [lo, hi] first: saturation)."""
        return self.p0 + np.clip(a_t, self.lo, self.hi) @ self.M.T


class ArmActionMap:
    """Owns the model-derived constants and a scratch `MjData`; `at(data, action)` gives this step's AffineMap.

    `act_mean` / `act_rng` default to the midpoint and half-width of the control ranges (what the environment
    uses). Only joints in the palm site's kinematic chain enter p0; actuators on finger joints are ignored.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        site: str = PALM_SITE,
        act_mean: Array | None = None,
        act_rng: Array | None = None,
    ) -> None:
        self.model = model
        self._scratch = mujoco.MjData(model)
        self.site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        if self.site_id < 0:
            raise ValueError(f"model has no site named {site!r}")
        crange = model.actuator_ctrlrange
        self.act_mean = np.asarray((crange[:, 0] + crange[:, 1]) / 2 if act_mean is None else act_mean, float)
        self.act_rng = np.asarray((crange[:, 1] - crange[:, 0]) / 2 if act_rng is None else act_rng, float)

        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in TRANSLATION_ACTUATORS]
        if min(ids) < 0:
            raise ValueError(f"model lacks one of the translation actuators {TRANSLATION_ACTUATORS}")
        self.t_act = np.array(ids)
        # Every actuated 1-dof joint on the palm's chain (other than the slides) is part of the offset p0.
        chain = set()
        body = int(model.site_bodyid[self.site_id])
        while body > 0:
            chain.add(body)
            body = int(model.body_parentid[body])
        offset = [
            i
            for i in range(model.nu)
            if i not in ids
            and model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
            and int(model.jnt_bodyid[model.actuator_trnid[i, 0]]) in chain
        ]
        self.r_act = np.array(offset, dtype=int)
        for acts in (self.t_act, self.r_act):
            if np.any(model.actuator_biasprm[acts, 1] >= 0):
                raise ValueError("position-servo actuators (bias1 < 0) expected on the palm's chain")

        self._t_qpos = model.jnt_qposadr[model.actuator_trnid[self.t_act, 0]]
        self._t_dof = model.jnt_dofadr[model.actuator_trnid[self.t_act, 0]]
        self._r_qpos = model.jnt_qposadr[model.actuator_trnid[self.r_act, 0]]
        self._r_dof = model.jnt_dofadr[model.actuator_trnid[self.r_act, 0]]
        self._t_range = model.jnt_range[model.actuator_trnid[self.t_act, 0]].copy()
        self._r_range = model.jnt_range[model.actuator_trnid[self.r_act, 0]].copy()
        self._t_stiff = -model.actuator_biasprm[self.t_act, 1]  # 200: q_ss = (gain·ctrl − g) / stiff
        self._r_stiff = -model.actuator_biasprm[self.r_act, 1]
        self._t_gain = model.actuator_gainprm[self.t_act, 0]
        self._r_gain = model.actuator_gainprm[self.r_act, 0]

        # Slide columns of the palm-site Jacobian: constant, because slides precede every hinge.
        jacp = np.zeros((3, model.nv))
        mujoco.mj_kinematics(model, self._scratch)
        mujoco.mj_comPos(model, self._scratch)
        mujoco.mj_jacSite(model, self._scratch, jacp, None, self.site_id)
        self.slide_axes: Array = jacp[:, self._t_dof].copy()  # [3, 3]: world displacement per metre of slide
        # dq_ss / da per translation axis, and the linear part of the map.
        self._dq_da = self._t_gain * self.act_rng[self.t_act] / self._t_stiff
        self.M: Array = self.slide_axes * self._dq_da  # [3, 3]
        self._jacp = jacp

    def _gravity(self) -> Array:
        """Generalised gravity force (qfrc_bias with zero velocity) at the scratch configuration, shape [nv]."""
        s = self._scratch
        mujoco.mj_kinematics(self.model, s)
        mujoco.mj_comPos(self.model, s)
        s.qvel[:] = 0.0
        mujoco.mj_rne(self.model, s, 0, s.qfrc_bias)
        return s.qfrc_bias

    def palm_velocity(self, data: mujoco.MjData) -> Array:
        """World linear velocity of the palm site, [3] (site Jacobian times qvel)."""
        mujoco.mj_jacSite(self.model, data, self._jacp, None, self.site_id)
        return self._jacp @ data.qvel

    def at(self, data: mujoco.MjData, action: Array, lead_time: float = 0.0) -> AffineMap:
        """The affine map for this step: the policy's non-translation commands in `action` [nu] fixed.

        Shapes: action [nu] (normalised, in [-1, 1]); returns p0 [3], M [3, 3] and the box [lo, hi] [3] of
        translation actions whose slide targets lie within the joint range. lead_time > 0 adds
        lead_time·(palm velocity) to p0, so that a palm moving towards the boundary is braked early.
        """
        m, s = self.model, self._scratch
        ctrl_r = self.act_mean[self.r_act] + np.clip(action[self.r_act], -1.0, 1.0) * self.act_rng[self.r_act]
        s.qpos[:] = data.qpos
        s.qpos[self._t_qpos] = 0.0
        q_r = np.clip(self._r_gain * ctrl_r / self._r_stiff, self._r_range[:, 0], self._r_range[:, 1])
        for _ in range(2):  # fixed point of q = (gain·ctrl − g(q)) / stiff; g varies slowly with q
            s.qpos[self._r_qpos] = q_r
            g = self._gravity()
            q_r = np.clip(
                (self._r_gain * ctrl_r - g[self._r_dof]) / self._r_stiff,
                self._r_range[:, 0],
                self._r_range[:, 1],
            )
        s.qpos[self._r_qpos] = q_r
        mujoco.mj_kinematics(m, s)
        palm_rest = s.site_xpos[self.site_id]
        # Slide target q_t = c + k·a (unclipped); the box keeps it inside the joint range.
        c = (self._t_gain * self.act_mean[self.t_act] - g[self._t_dof]) / self._t_stiff
        lo = np.clip((self._t_range[:, 0] - c) / self._dq_da, -1.0, 1.0)
        hi = np.clip((self._t_range[:, 1] - c) / self._dq_da, -1.0, 1.0)
        p0 = palm_rest + self.slide_axes @ c
        if lead_time > 0:
            p0 = p0 + lead_time * self.palm_velocity(data)
        return AffineMap(p0=p0, M=self.M, lo=lo, hi=np.maximum(hi, lo))
