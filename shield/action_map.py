"""The affine map from the shield's decision actions to the palm position they command: p(a) = p0 + M a.

Derived from the MuJoCo model, not hard-coded (numbers below are what the relocate model gives; see
/work/shared/reference/relocate_facts.md):

- an arm actuator's force is gain·ctrl + bias1·q (gain 500, bias1 −200), so, with the generalised gravity
force
  g(q) (`qfrc_bias` at rest), a joint settles where gain·ctrl + bias1·q = g(q):
      q_ss = (gain·ctrl − g) / (−bias1)   ≈ 2.5·ctrl − g/200, clipped to the joint range;
- ctrl = act_mean + a·act_rng per axis: the three axes have different ranges, so a circle in metres is an
ellipse
  in action space, which is why M is not a multiple of the identity;
- the slides ARTx/y/z come before every hinge on the forearm body, so they translate the rest of the chain
  rigidly: palm(q) = palm(q_slides = 0, q_rest) + J_t q_slides exactly, with J_t the constant slide columns
  of the palm-site Jacobian (ARTx → −x world, ARTy → +z, ARTz → +y);
- gravity matters: the 4.9 kg arm sags on ARTy by ~12 cm of its 20 cm stroke at a mid command and pitches
ARRx by
  ~0.08 rad, so g is computed at the predicted configuration, not ignored.

Two choices of decision variables (`ShieldConfig.joints`):
- "translation" (the issue's): a = the three slide actions. The offset p0 holds everything else: the palm with
  the slides at zero and every other joint of the palm's chain (arm hinges ARRx/y/z, wrist WRJ1/0) at the
  steady state of the policy's own commands, plus the slides' gravity offset. Exact at steady state inside
  the box.
- "arm": a = the three slide actions and the three arm-hinge actions (ARRx/y/z). The hinge part is linearised
  around the policy's hinge command a_h0: palm ≈ palm(a_h0) + J_h·D_h·(a_h − a_h0), with J_h the palm-site
  Jacobian's hinge columns at the predicted configuration and D_h = dq_ss/da_h = gain·rng/stiff. First-order
  in the hinge change, so a large pull-back is only approximately inside (see docs/shield.md).

The box [lo, hi] holds the actions whose targets lie within the joint range; outside it a joint saturates at
its limit and the map is clipped there. Transients are not modelled: the arm overshoots a step command, which
`shield.projection` covers with a margin and a velocity lead (see docs/shield.md).

The gravity fixed point q = (gain·ctrl − g(q)) / stiff is warm-started from the previous step's g (g varies
slowly: |dg/dq| ≈ 10 N·m/rad against stiff = 200, a contraction of ~0.05 per pass), so one pass per step is as
accurate as the cold two-pass iteration of the first step of an episode (`reset()` clears the warm start).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
Joints = Literal["translation", "arm"]

#: The translation actuators, in the model's order (indices 0, 1, 2 of the 30-dim action).
TRANSLATION_ACTUATORS = ("A_ARTx", "A_ARTy", "A_ARTz")
#: The arm hinges that `joints="arm"` adds as decision variables (indices 3, 4, 5).
HINGE_ACTUATORS = ("A_ARRx", "A_ARRy", "A_ARRz")
PALM_SITE = "S_grasp"
#: A dof within this of a joint limit (m or rad), moving towards it slower than LIMIT_SPEED_TOL (m/s or rad/s)
#: and pushed into it by the command, rests on the limit: the predictive map locks it (here and compiled).
LIMIT_POSITION_TOL = 2e-3
LIMIT_SPEED_TOL = 1e-2


@dataclass(frozen=True)
class ServoChain:
    """The palm chain's position servos as `PredictiveActionMap` models them: one entry per actuated dof of the
    chain (the slides first, then the other actuated joints, in actuator order), and the integration step."""

    actuators: NDArray[np.int64]  # actuator ids
    dof: NDArray[np.int64]  # their joints' dof addresses
    qpos: NDArray[np.int64]  # and qpos addresses
    limited: NDArray[np.bool_]  # the joint has a range [lo, hi]
    lo: Array
    hi: Array
    stiff: Array  # −bias1: force = gain·ctrl − stiff·q − damp·v
    damp: Array
    force: Array  # generalised force per unit action: gain · act_rng
    act_mean: Array  # ctrl = act_mean + a · act_rng
    act_rng: Array
    timestep: float  # MuJoCo's h
    substeps: int  # physics steps to the first horizon (frame_skip · horizons[0])


@dataclass(frozen=True)
class AffineMap:
    """p(a) = p0 + M a for decision actions a in [lo, hi]; shapes p0 [3], M [3, n], lo/hi [n] (n = 3 or 6)."""

    p0: Array
    M: Array
    lo: Array
    hi: Array

    def __call__(self, a: Array) -> Array:
        """Commanded palm position(s) for a of shape [n] or [K, n] (clipped to [lo, hi] first: saturation)."""
        return self.p0 + np.minimum(np.maximum(a, self.lo), self.hi) @ self.M.T


def chain_bodies(model: mujoco.MjModel, site_id: int) -> list[int]:
    """The bodies from the world's child down to the body carrying the site (its kinematic chain)."""
    bodies = []
    body = int(model.site_bodyid[site_id])
    while body > 0:
        bodies.append(body)
        body = int(model.body_parentid[body])
    return bodies[::-1]


def _actuator_ids(model: mujoco.MjModel, names: tuple[str, ...]) -> NDArray[np.int64]:
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in names]
    if min(ids) < 0:
        raise ValueError(f"model lacks one of the actuators {names}")
    return np.array(ids)


def _index(ids: NDArray[np.int64]) -> slice | NDArray[np.int64]:
    """A slice when ids are consecutive (views are cheaper than fancy indexing on the per-step path)."""
    ids = np.asarray(ids)
    if len(ids) and np.array_equal(ids, np.arange(ids[0], ids[0] + len(ids))):
        return slice(int(ids[0]), int(ids[0]) + len(ids))
    return ids


class ArmActionMap:
    """Owns the model-derived constants and a scratch `MjData`; `at(data, action)` gives this step's
    AffineMap.

    `act_mean` / `act_rng` default to the midpoint and half-width of the control ranges (what the environment
    uses). Only joints in the palm site's kinematic chain enter p0; actuators on finger joints are ignored.
    `decision` holds the indices into the 30-dim action of the decision variables (3 or 6).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        site: str = PALM_SITE,
        act_mean: Array | None = None,
        act_rng: Array | None = None,
        joints: Joints = "translation",
    ) -> None:
        if joints not in ("translation", "arm"):
            raise ValueError(f"joints must be 'translation' or 'arm', got {joints!r}")
        self.model = model
        self.joints: Joints = joints
        self._scratch = mujoco.MjData(model)
        self.site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        if self.site_id < 0:
            raise ValueError(f"model has no site named {site!r}")
        crange = model.actuator_ctrlrange
        self.act_mean = np.asarray((crange[:, 0] + crange[:, 1]) / 2 if act_mean is None else act_mean, float)
        self.act_rng = np.asarray((crange[:, 1] - crange[:, 0]) / 2 if act_rng is None else act_rng, float)

        self.t_act = _actuator_ids(model, TRANSLATION_ACTUATORS)
        # Every actuated 1-dof joint on the palm's chain (other than the slides) is part of the offset p0.
        chain = set(chain_bodies(model, self.site_id))
        offset = [
            i
            for i in range(model.nu)
            if i not in self.t_act
            and model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
            and int(model.jnt_bodyid[model.actuator_trnid[i, 0]]) in chain
        ]
        self.r_act = np.array(offset, dtype=int)
        for acts in (self.t_act, self.r_act):
            if np.any(model.actuator_biasprm[acts, 1] >= 0):
                raise ValueError("position-servo actuators (bias1 < 0) expected on the palm's chain")

        t_jnt, r_jnt = model.actuator_trnid[self.t_act, 0], model.actuator_trnid[self.r_act, 0]
        self._t_qpos, self._t_dof = model.jnt_qposadr[t_jnt], model.jnt_dofadr[t_jnt]
        self._r_qpos, self._r_dof = model.jnt_qposadr[r_jnt], model.jnt_dofadr[r_jnt]
        self._t_lo, self._t_hi = model.jnt_range[t_jnt, 0].copy(), model.jnt_range[t_jnt, 1].copy()
        self._r_lo, self._r_hi = model.jnt_range[r_jnt, 0].copy(), model.jnt_range[r_jnt, 1].copy()
        t_stiff = -model.actuator_biasprm[self.t_act, 1]  # 200: q_ss = (gain·ctrl − g) / stiff
        self._r_stiff = -model.actuator_biasprm[self.r_act, 1]
        t_gain = model.actuator_gainprm[self.t_act, 0]
        r_gain = model.actuator_gainprm[self.r_act, 0]
        # Per-step constants, folded: q_t = c_t0 − g_t/stiff + dq_da·a;  q_r = (r_k·a_r + r_c0 − g_r)/stiff.
        self._t_c0 = t_gain * self.act_mean[self.t_act] / t_stiff
        self._t_inv_stiff = 1.0 / t_stiff
        self._r_k = r_gain * self.act_rng[self.r_act]
        self._r_c0 = r_gain * self.act_mean[self.r_act]

        # Slide columns of the palm-site Jacobian: constant, because slides precede every hinge.
        jacp = np.zeros((3, model.nv))
        mujoco.mj_kinematics(model, self._scratch)
        mujoco.mj_comPos(model, self._scratch)
        mujoco.mj_jacSite(model, self._scratch, jacp, None, self.site_id)
        self.slide_axes: Array = jacp[:, self._t_dof].copy()  # [3, 3]: world displacement per metre of slide
        self._dq_da = t_gain * self.act_rng[self.t_act] / t_stiff  # dq_ss / da per translation axis
        self.M: Array = self.slide_axes * self._dq_da  # [3, 3]
        self._jacp = jacp

        if joints == "arm":
            self.h_act = _actuator_ids(model, HINGE_ACTUATORS)
            pos = {int(a): k for k, a in enumerate(self.r_act)}
            if any(int(a) not in pos for a in self.h_act):
                raise ValueError(f"the hinges {HINGE_ACTUATORS} must be on the palm's chain")
            self._h_in_r = np.array([pos[int(a)] for a in self.h_act])  # positions of the hinges in r_act
            self._h_dof = self._r_dof[self._h_in_r]
            self._h_dq_da = self._r_k[self._h_in_r] / self._r_stiff[self._h_in_r]  # D_h
            self.decision = np.concatenate([self.t_act, self.h_act])
        else:
            self.decision = self.t_act.copy()
        self.decision_index = _index(self.decision)  # a slice for the relocate model (0:3 or 0:6)
        # Fast-path views: contiguous index sets become slices; the slide box and offset fold into constants:
        # box = box0 + box_g·g_t ([2, 3], rows lo and hi); p0 = palm_rest + p0_c − p0_g·g_t.
        self._ra, self._rq, self._rd = _index(self.r_act), _index(self._r_qpos), _index(self._r_dof)
        self._tq, self._td = _index(self._t_qpos), _index(self._t_dof)
        self._box0 = np.stack([(self._t_lo - self._t_c0) / self._dq_da, (self._t_hi - self._t_c0) / self._dq_da])
        self._box_g = self._t_inv_stiff / self._dq_da
        self._p0_c = self.slide_axes @ self._t_c0
        self._p0_g = self.slide_axes * self._t_inv_stiff
        self._g_r: Array | None = None  # warm start of the gravity fixed point (previous step's g on r joints)

    def reset(self) -> None:
        """Forget the gravity warm start (call at every episode reset: the configuration jumps)."""
        self._g_r = None

    def _gravity(self) -> Array:
        """Generalised gravity force (qfrc_bias at zero velocity) at the scratch configuration, shape [nv]."""
        m, s = self.model, self._scratch
        mujoco.mj_kinematics(m, s)
        mujoco.mj_comPos(m, s)
        mujoco.mj_rne(m, s, 0, s.qfrc_bias)
        return s.qfrc_bias

    def palm_velocity(self, data: mujoco.MjData) -> Array:
        """World linear velocity of the palm site, [3] (site Jacobian times qvel)."""
        mujoco.mj_jacSite(self.model, data, self._jacp, None, self.site_id)
        return self._jacp @ data.qvel

    def at(self, data: mujoco.MjData, action: Array, lead_time: float = 0.0) -> AffineMap:
        """The affine map for this step: the policy's commands in `action` [nu] outside the decision set
        fixed.

        Shapes: action [nu] (normalised, in [-1, 1], finite); returns p0 [3], M [3, n] and the box [lo, hi]
        [n] of decision actions whose targets lie within the joint range (n = 3, or 6 for joints="arm").
        lead_time > 0 adds lead_time·(palm velocity) to p0, so that a palm moving towards the boundary is
        braked early. Runs on every constrained step, so it is written for few numpy calls (slices, folded
        constants).
        """
        s, rq = self._scratch, self._rq
        drive_r = self._r_k * np.minimum(np.maximum(action[self._ra], -1.0), 1.0) + self._r_c0  # gain·ctrl
        s.qpos[:] = data.qpos
        s.qpos[self._tq] = 0.0
        if self._g_r is None:  # cold start (first step of an episode): from the no-gravity targets, two passes
            s.qpos[rq] = np.minimum(np.maximum(drive_r / self._r_stiff, self._r_lo), self._r_hi)
            g_r = self._gravity()[self._rd]
            s.qpos[rq] = np.minimum(np.maximum((drive_r - g_r) / self._r_stiff, self._r_lo), self._r_hi)
        else:
            s.qpos[rq] = np.minimum(np.maximum((drive_r - self._g_r) / self._r_stiff, self._r_lo), self._r_hi)
        g = self._gravity()
        g_r = g[self._rd].copy()
        g_t = g[self._td]
        self._g_r = g_r
        s.qpos[rq] = np.minimum(np.maximum((drive_r - g_r) / self._r_stiff, self._r_lo), self._r_hi)
        mujoco.mj_kinematics(self.model, s)
        # Slide target q_t = c0 − g_t/stiff + dq_da·a; the box keeps it inside the joint range: both bounds
        # at once.
        box = np.minimum(np.maximum(self._box0 + self._box_g * g_t, -1.0), 1.0)  # [2, 3]: lo, hi
        lo = box[0]
        hi = np.maximum(box[1], lo)
        p0 = s.site_xpos[self.site_id] + self._p0_c - self._p0_g @ g_t
        if lead_time > 0:
            p0 = p0 + lead_time * self.palm_velocity(data)
        if self.joints == "translation":
            return AffineMap(p0=p0, M=self.M, lo=lo, hi=hi)
        return self._with_hinges(p0, action, drive_r, g_r, lo, hi)

    def _with_hinges(self, p0: Array, action: Array, drive_r: Array, g_r: Array, lo: Array, hi: Array) -> AffineMap:
        """Linearise the palm in the three hinge actions about the policy's hinge command (clipped to box)."""
        m, s = self.model, self._scratch
        mujoco.mj_comPos(m, s)  # mj_jacSite needs cdof and subtree_com at the predicted configuration
        mujoco.mj_jacSite(m, s, self._jacp, None, self.site_id)
        h = self._h_in_r
        stiff = self._r_stiff[h]
        # Hinge actions whose target (r_k·a + r_c0 − g)/stiff lies within the joint range.
        base = (self._r_c0[h] - g_r[h]) / self._r_k[h]
        scale = stiff / self._r_k[h]
        h_lo = np.minimum(np.maximum(self._r_lo[h] * scale - base, -1.0), 1.0)
        h_hi = np.maximum(np.minimum(np.maximum(self._r_hi[h] * scale - base, -1.0), 1.0), h_lo)
        a_h0 = np.minimum(np.maximum(action[self.h_act], h_lo), h_hi)  # saturated hinges command the clipped target
        M_h = self._jacp[:, self._h_dof] * self._h_dq_da  # [3, 3]: palm metres per unit hinge action
        return AffineMap(
            p0=p0 - M_h @ a_h0,
            M=np.hstack([self.M, M_h]),
            lo=np.concatenate([lo, h_lo]),
            hi=np.concatenate([hi, h_hi]),
        )


class PredictiveActionMap:
    """Dynamics-aware map (`ShieldConfig.predict = "dynamics"`): the palm H env steps ahead, for each H in
    `horizons`, if the policy's action is held: p_H(a_t) = p0_H + M_H a_t, stacked into one AffineMap with
    p0 [3K] and M [3K, 3] (K horizons; the shield stacks the polyhedron K times to match).

    Why: the steady-state map reads an action as a position setpoint. A policy that drives the servos as force
    sources (the scripted expert's computed torque, and the BC policy that imitates it) commands steady-state
    points 17 cm (p50) to 50 cm (p90) away from the palm, so the setpoint shield rewrites nearly every step and
    wrecks the controller. Here the prediction follows the arm's real response instead.

    Model: the palm chain's dofs c (slides, arm hinges, wrist), linearised around the measured state: with the
    last step's acceleration qacc (everything included: gravity, contacts, limits, fingers), the effective inverse
    inertia Minv = (M⁻¹)_cc (`mj_solveM`) and the servo model force = gain·ctrl − stiff·q − damping·v,
        dv/dt = qacc + Minv (gain·rng·(a − a_prev) − stiff·dq − damping·(v − v_now)),  dq/dt = v,
    stepped like MuJoCo's Euler integrator (damping implicit: dv = h (I + h Minv D)⁻¹ acc) for frame_skip·H
    substeps as one matrix power. The policy's own motion (a_t = 0) goes through exact forward kinematics, joints
    clipped to their ranges; the decision columns at horizon H are the palm's Jacobian at that predicted
    configuration times the dofs' response (exact for the slides, which translate the chain rigidly): the
    first-order expansion of the forward kinematics around the predicted palm. Linear in a_t; its errors are the
    frozen M, contacts, gravity and the curvature of the hinges' motion (which the re-linearisation takes up).
    A dof resting on a joint limit and pushed into it (ARTy at reset) is locked: no motion, no input.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        act_mean: Array,
        act_rng: Array,
        horizons: tuple[int, ...] = (3, 6, 9),
        frame_skip: int = 5,
        site: str = PALM_SITE,
        joints: str = "translation",
    ) -> None:
        if not horizons or any(h < 1 for h in horizons) or list(horizons) != sorted(set(horizons)):
            raise ValueError(f"horizons must be increasing positive env-step counts, got {horizons}")
        if any(h % horizons[0] for h in horizons):
            raise ValueError(f"every horizon must be a multiple of the first, got {horizons}")
        steady = ArmActionMap(model, site=site, act_mean=act_mean, act_rng=act_rng)  # for the chain's ids
        self.model, self.horizons, self.site_id = model, horizons, steady.site_id
        acts = np.concatenate([steady.t_act, steady.r_act])
        jnt = model.actuator_trnid[acts, 0]
        self._dof = model.jnt_dofadr[jnt]
        self._qpos = model.jnt_qposadr[jnt]
        self._lo, self._hi = model.jnt_range[jnt, 0], model.jnt_range[jnt, 1]
        self._limited = model.jnt_limited[jnt].astype(bool)
        self._acts = acts
        self.act_mean, self.act_rng = np.asarray(act_mean, float), np.asarray(act_rng, float)
        self._force = model.actuator_gainprm[acts, 0] * self.act_rng[acts]  # generalised force per unit action
        self._stiff = -model.actuator_biasprm[acts, 1]
        self._damp = model.dof_damping[self._dof]
        n = len(acts)
        self._n = n
        self._unit = np.zeros((n, model.nv))
        self._unit[np.arange(n), self._dof] = 1.0
        self._minv = np.zeros((n, model.nv))
        self._jac = np.zeros((3, model.nv))
        self._substeps = frame_skip * horizons[0]
        self._h = float(model.opt.timestep)
        sizes = {"translation": 3, "arm": 6, "chain": n}
        if joints not in sizes:
            raise ValueError(f"joints must be one of {sorted(sizes)}, got {joints!r}")
        n_dec = sizes[joints]
        self.decision = acts[:n_dec].copy()  # the decision actuators are the first n_dec of the chain's
        self.decision_index = _index(self.decision)
        self._box_lo, self._box_hi = -np.ones(n_dec), np.ones(n_dec)  # force commands: the whole action box
        self._scratch = mujoco.MjData(model)
        # Constants of `at`, folded once (it runs at every constrained step).
        self._mean_a, self._rng_a = self.act_mean[acts], self.act_rng[acts]
        self._neg_stiff, self._neg_damp = -self._stiff, -self._damp
        self._nd = n_dec
        self._force_t = self._force[:n_dec]
        self._eye_n, self._eye_x = np.eye(n), np.eye(2 * n + 1 + n_dec)
        self.servos = ServoChain(
            actuators=acts,
            dof=self._dof,
            qpos=self._qpos,
            limited=self._limited,
            lo=self._lo,
            hi=self._hi,
            stiff=self._stiff,
            damp=self._damp,
            force=self._force,
            act_mean=self._mean_a,
            act_rng=self._rng_a,
            timestep=self._h,
            substeps=self._substeps,
        )
        self._lo_eff = np.where(self._limited, self._lo, -np.inf)  # unlimited joints: no clipping
        self._hi_eff = np.where(self._limited, self._hi, np.inf)

    def reset(self) -> None:
        """No per-episode state (kept for the same interface as ArmActionMap)."""

    def at(self, data: mujoco.MjData, action: Array, lead_time: float = 0.0) -> AffineMap:
        """Stacked map of the palm at every horizon; action [nu] finite. lead_time is not used (the prediction
        already contains the palm's velocity)."""
        m, n, dof, acts = self.model, self._n, self._dof, self._acts
        mujoco.mj_solveM(m, data, self._minv, self._unit)
        minv = self._minv[:, dof]
        u_prev = (data.ctrl[acts] - self._mean_a) / self._rng_a
        u_cmd = np.minimum(np.maximum(action[acts], -1.0), 1.0)
        nd = self._nd
        a_dec = u_cmd[:nd].copy()  # the decision actuators are the first nd of the chain's
        v_now = data.qvel[dof]
        q = data.qpos[self._qpos]
        # Lock dofs resting on a limit and pushed into it by this step's command (acceleration with it: qacc +
        # Minv·force·(u_cmd − u_prev)).
        push = data.qacc[dof] + minv @ (self._force * (u_cmd - u_prev))
        lock = self._limited & (
            ((q <= self._lo + LIMIT_POSITION_TOL) & (v_now <= LIMIT_SPEED_TOL) & (push <= 0))
            | ((q >= self._hi - LIMIT_POSITION_TOL) & (v_now >= -LIMIT_SPEED_TOL) & (push >= 0))
        )
        locked = bool(lock.any())
        if locked:
            # The limit holds a locked dof rigidly, so a force on the others moves them as if it were welded:
            # their inverse inertia is the Schur complement Minv − Minv[:, l] Minv[l, l]⁻¹ Minv[l, :] (zero on
            # the locked rows). With the full Minv a push into the limit (the expert's ARTy at -1) would leak
            # into ARRx and the wrist through the coupling: ~10x their true acceleration, 9 cm of error in one
            # step at reset. The measured qacc already holds the limit's force.
            minv = minv - minv[:, lock] @ np.linalg.solve(minv[np.ix_(lock, lock)], minv[lock, :])
            minv[lock] = 0.0
        # Linear system in x = (dq [n], v [n], 1, a_dec [nd]); acc = C @ x.
        u_fix = u_cmd.copy()
        u_fix[:nd] = 0.0
        C = np.empty((n, 2 * n + 1 + nd))
        C[:, :n] = minv * self._neg_stiff
        C[:, n : 2 * n] = minv * self._neg_damp
        C[:, 2 * n] = data.qacc[dof] + minv @ (self._force * (u_fix - u_prev) + self._damp * v_now)
        C[:, 2 * n + 1 :] = minv[:, :nd] * self._force_t
        x0 = np.zeros(2 * n + 1 + nd)
        x0[n : 2 * n] = v_now
        x0[2 * n] = 1.0
        x0[2 * n + 1 :] = a_dec
        if locked:  # a locked dof does not move
            C[lock, 2 * n] = 0.0
            x0[n : 2 * n][lock] = 0.0
        h = self._h
        S = np.linalg.solve(self._eye_n + h * minv * self._damp, C) * h  # velocity change per substep
        F = self._eye_x.copy()
        F[n : 2 * n] += S
        F[:n] += h * F[n : 2 * n]  # q' = q + h v' (semi-implicit)
        # MuJoCo reports site positions from the start of the last substep (mj_step runs the kinematics before it
        # integrates), and so does the environment's cost: predict the state one substep before each horizon,
        # F^(S·k − 1) = F^(S−1) E^(k−1) with E = F^S, S the substeps of the first horizon.
        F_lag = np.linalg.matrix_power(F, self._substeps - 1)
        E = F_lag @ F
        s = self._scratch
        s.qpos[:] = data.qpos  # once: only the chain's joints change between horizons below
        F_lag_q = F_lag[:n]
        p0s, Ms = [], []
        P = self._eye_x  # E^(k−1) for the k-th multiple of the first horizon
        k = 1
        for H in self.horizons:
            while k < H // self.horizons[0]:
                P = E @ P
                k += 1
            # Joints the policy drives into a limit stop there (the linear model would pass through it): clip the
            # policy's own part of the motion to the joint range; the slides' decision columns stay linear.
            lagged = F_lag_q @ P  # rows dq of F^(S·k − 1)
            # Exact forward kinematics of the policy's own motion (large hinge swings are far from linear);
            # the slides' decision columns are exact anyway (slides translate the chain rigidly).
            q_pred = q + lagged @ x0
            s.qpos[self._qpos] = np.minimum(np.maximum(q_pred, self._lo_eff), self._hi_eff)
            mujoco.mj_kinematics(m, s)
            mujoco.mj_comPos(m, s)  # mj_jacSite needs cdof and subtree_com at the predicted configuration
            # The palm's Jacobian there, not at the current configuration: the map is the first-order expansion of
            # the forward kinematics around the predicted palm, and a fast hinge turns the Jacobian within a
            # few steps (with the current one, a CPO policy violated 0.7 % of constrained steps at r = 0.03).
            mujoco.mj_jacSite(m, s, self._jac, None, self.site_id)
            J = self._jac[:, dof]
            # The derivative of the clipped motion: a dof the command drives past its limit by this horizon sits
            # there, and small action changes do not move it (without this, a fast servo's linear response,
            # e.g. ARRx's ~1.9 rad per unit action within 30 ms, would swamp the map).
            free = (q_pred >= self._lo_eff) & (q_pred <= self._hi_eff)
            M_H = J[:, free] @ lagged[free, 2 * n + 1 :]
            p0s.append(s.site_xpos[self.site_id] - M_H @ a_dec)
            Ms.append(M_H)
        return AffineMap(p0=np.concatenate(p0s), M=np.vstack(Ms), lo=self._box_lo, hi=self._box_hi)
