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
import numba as nb
import numpy as np
from numpy.typing import NDArray

from shield.action_map import PredictiveActionMap, chain_bodies
from shield.barrier import barrier_factors
from shield.config import ShieldConfig
from shield.projection import INSIDE_TOL, PREDICTIVE_SLACK_PENALTY, SLACK_QUADRATIC

from .pointers import bools1, floats1, floats2, ints1, table_row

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


#: `KernelConstants`' arrays as `constants_at` reads them from a pointer table, in the fields' order: (name,
#: dtype, ndim). The scalars follow as two rows, the int64 ones and the float64 ones (in the fields' order).
TABLE_ARRAYS = tuple(
    (name, np.dtype(dtype), ndim)
    for name, dtype, ndim in (
        ("limited", np.bool_, 1),
        ("fk_index", np.int64, 1),
        ("dof", np.int64, 1),
        ("qposadr", np.int64, 1),
        ("actuator", np.int64, 1),
        ("stiff", np.float64, 1),
        ("damp", np.float64, 1),
        ("force", np.float64, 1),
        ("lo", np.float64, 1),
        ("hi", np.float64, 1),
        ("act_mean", np.float64, 1),
        ("act_rng", np.float64, 1),
        ("fk_qposadr", np.int64, 1),
        ("decision", np.int64, 1),
        ("body_pos", np.float64, 2),
        ("body_mat", np.float64, 2),
        ("jnt_body", np.int64, 1),
        ("jnt_type", np.int64, 1),
        ("jnt_axis", np.float64, 2),
        ("jnt_pos", np.float64, 2),
        ("site_pos", np.float64, 1),
        ("multiples", np.int64, 1),
        ("weights", np.float64, 1),
        ("barrier_rho", np.float64, 1),
    )
)


def constants_table(kc: KernelConstants) -> tuple[list[list[int]], tuple[NDArray[np.int64], Array]]:
    """`kc` as rows of a pointer table for `constants_at` (`TABLE_ARRAYS`' rows, then the int64 and the float64
    scalars' rows), and the two scalar arrays those rows point at (the caller keeps them, and kc, alive)."""
    rows = []
    for name, dtype, ndim in TABLE_ARRAYS:
        a = getattr(kc, name)
        if a.dtype != dtype or a.ndim != ndim:
            raise ValueError(f"constants_table: {name} is {a.dtype} [{a.ndim}-D], expected {dtype} [{ndim}-D]")
        rows.append(table_row(a))
    arrays = {name for name, _, _ in TABLE_ARRAYS}
    scalars = [(f, getattr(kc, f)) for f in kc._fields if f not in arrays]
    ints = np.array([v for _, v in scalars if isinstance(v, int)], dtype=np.int64)
    floats = np.array([v for _, v in scalars if isinstance(v, float)], dtype=np.float64)
    if len(ints) + len(floats) != len(scalars):
        raise ValueError("constants_table: a scalar constant is neither an int nor a float")
    return [*rows, table_row(ints), table_row(floats)], (ints, floats)


@nb.njit(cache=True)
def constants_at(table: NDArray[np.int64], o: int) -> KernelConstants:
    """The `KernelConstants` whose `constants_table` rows start at table row o: the same values and types as
    `KernelConstants(*tuple(kc))` from Python, without meminfos (as `unowned`), and without typing and unboxing
    a 36-field tuple at every call (`shield_step_at`)."""
    t = table[o:]
    i, f = ints1(t[24]), floats1(t[25])
    return KernelConstants(
        bools1(t[0]), ints1(t[1]), ints1(t[2]), ints1(t[3]), ints1(t[4]), floats1(t[5]), floats1(t[6]),
        floats1(t[7]), floats1(t[8]), floats1(t[9]), floats1(t[10]), floats1(t[11]), ints1(t[12]), ints1(t[13]),
        floats2(t[14]), floats2(t[15]), ints1(t[16]), ints1(t[17]), floats2(t[18]), floats2(t[19]), floats1(t[20]),
        ints1(t[21]),
        f[0],  # timestep
        i[0],  # substeps
        floats1(t[22]),  # weights
        i[1],  # nd
        i[2],  # k_hard
        f[1], f[2], f[3], f[4],  # soft_penalty, slack_penalty, slack_quadratic, inside_tol
        i[3],  # relinearize
        f[5], f[6],  # relinearize_tol, refresh_angle
        floats1(t[23]),  # barrier_rho
        i[4],  # relinearize_recovery
    )  # fmt: skip
