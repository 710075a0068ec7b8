"""The compiled shield's constants: one named structure, built once from the predictive map and the config.

Every kernel reads its model data, servo parameters and solver settings from one `KernelConstants`. Python
hands it to the compiled entry points as a plain tuple (`tuple(constants)`; numba types a plain tuple of
arrays in C, a named one in Python at several µs per call) and they rebuild the named tuple inside
(`KernelConstants(*packed)`), so the kernels below the entry points see names, not offsets.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np
from numpy.typing import NDArray

from shield.action_map import PredictiveActionMap, chain_bodies
from shield.barrier import barrier_factors
from shield.config import ShieldConfig
from shield.projection import INSIDE_TOL, PREDICTIVE_SLACK_PENALTY, SLACK_QUADRATIC

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: `ShieldConfig.relinearize_recovery` as the kernel's integer.
RELINEARIZE_ALWAYS, RELINEARIZE_NEVER, RELINEARIZE_BEST = 0, 1, 2
RELINEARIZE_RECOVERY = {"always": RELINEARIZE_ALWAYS, "never": RELINEARIZE_NEVER, "best": RELINEARIZE_BEST}

SLIDE, HINGE = int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE)


class KernelConstants(NamedTuple):
    """What the kernels know of the model, the servos and the solver. Shapes: n actuated dofs of the palm's
    chain (slides first, the decision actuators are the first nd of them), nfk joints of the chain (model
    order), B bodies of the chain (from the world down), K horizons."""

    # the actuated dofs [n]
    limited: NDArray[np.bool_]  # the joint has a range
    fk_index: Index  # the dof's position among the chain's joints (`fk_qposadr`)
    dof: Index  # dof address
    qposadr: Index  # qpos address
    actuator: Index  # actuator id
    stiff: Array  # −bias1: the servo's stiffness
    damp: Array  # joint damping
    force: Array  # generalised force per unit action: gain · act_rng
    lo: Array  # joint range
    hi: Array
    act_mean: Array  # ctrl = act_mean + a · act_rng
    act_rng: Array
    fk_qposadr: Index  # [nfk] the chain's joints' qpos addresses
    decision: Index  # [nd] the decision actuators (indices into the action)
    # the chain's kinematics (`chain_fk`), read from the model
    body_pos: Array  # [B, 3] each body's offset in its parent's frame
    body_mat: Array  # [B, 9] and its rotation, row-major
    jnt_body: Index  # [nfk] the joint's body (index into the chain's bodies)
    jnt_type: Index  # [nfk] SLIDE or HINGE
    jnt_axis: Array  # [nfk, 3] in the body's frame
    jnt_pos: Array  # [nfk, 3] anchor in the body's frame
    site_pos: Array  # [3] the palm site in the last body's frame
    # the prediction
    multiples: Index  # [K] horizons in units of the first
    timestep: float  # MuJoCo's h
    substeps: int  # physics steps to the first horizon
    # the QP
    weights: Array  # [nd] of the squared action change
    nd: int
    k_hard: int  # hard horizons (0: all)
    soft_penalty: float
    slack_penalty: float
    slack_quadratic: float
    inside_tol: float
    relinearize: int
    relinearize_tol: float
    refresh_angle: float  # rad; inf: off
    barrier_rho: Array  # [K] the barrier's rho per horizon (`shield.barrier`); all 0: no barrier
    relinearize_recovery: int  # after a RECOVERING projection: RELINEARIZE_ALWAYS, _NEVER or _BEST


def kernel_constants(amap: PredictiveActionMap, config: ShieldConfig) -> KernelConstants:
    """The constants of the compiled twin of `amap` (and of `Shield(config).project`)."""
    m, servos = amap.model, amap.servos
    bodies = chain_bodies(m, amap.site_id)
    joints = [j for b in bodies for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])]
    if any(m.jnt_type[j] not in (SLIDE, HINGE) for j in joints):
        raise ValueError("the compiled shield needs a chain of slide and hinge joints to the palm site")
    mats = np.zeros((len(bodies), 9))
    for k, b in enumerate(bodies):
        mujoco.mju_quat2Mat(mats[k], m.body_quat[b])
    local = {b: k for k, b in enumerate(bodies)}
    pos = {int(j): k for k, j in enumerate(joints)}

    def ints(values: object) -> Index:
        return np.array(values, dtype=np.int64)

    def floats(values: object) -> Array:
        return np.array(values, dtype=np.float64)

    return KernelConstants(
        limited=np.array(servos.limited, dtype=np.bool_),
        fk_index=ints([pos[int(j)] for j in m.actuator_trnid[servos.actuators, 0]]),
        dof=ints(servos.dof),
        qposadr=ints(servos.qpos),
        actuator=ints(servos.actuators),
        stiff=floats(servos.stiff),
        damp=floats(servos.damp),
        force=floats(servos.force),
        lo=floats(servos.lo),
        hi=floats(servos.hi),
        act_mean=floats(servos.act_mean),
        act_rng=floats(servos.act_rng),
        fk_qposadr=ints([m.jnt_qposadr[j] for j in joints]),
        decision=ints(amap.decision),
        body_pos=floats(m.body_pos[bodies]),
        body_mat=mats,
        jnt_body=ints([local[int(m.jnt_bodyid[j])] for j in joints]),
        jnt_type=ints([int(m.jnt_type[j]) for j in joints]),
        jnt_axis=floats(m.jnt_axis[joints]),
        jnt_pos=floats(m.jnt_pos[joints]),
        site_pos=floats(m.site_pos[amap.site_id]),
        multiples=ints([h // amap.horizons[0] for h in amap.horizons]),
        timestep=float(servos.timestep),
        substeps=int(servos.substeps),
        weights=floats(config.decision_weights),
        nd=len(amap.decision),
        k_hard=int(config.hard_horizons),
        soft_penalty=float(config.soft_penalty),
        slack_penalty=float(PREDICTIVE_SLACK_PENALTY),
        slack_quadratic=float(SLACK_QUADRATIC),
        inside_tol=float(INSIDE_TOL),
        relinearize=int(config.relinearize),
        relinearize_tol=float(config.relinearize_tol),
        refresh_angle=math.inf if config.refresh_angle is None else float(config.refresh_angle),
        barrier_rho=floats(barrier_factors(config)),
        relinearize_recovery=RELINEARIZE_RECOVERY[config.relinearize_recovery],
    )
