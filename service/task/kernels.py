"""The relocate task's step compiled: `TaskBatch.evaluate`'s math and the batched environment's per-step copies
in numba kernels (issue 36, item 3), bit for bit the numpy path of `service.task.batch`.

Every kernel does a row's arithmetic in the order the numpy path does it, with numba's fastmath off (LLVM then
neither reorders nor fuses a multiply and an add), so that each value is the same double: the offsets, the
DAPG reward's terms one by one, the cylinder's (d, t) as `TaskBatch.evaluate_constraint` takes them. The
distances are `math.hypot`'s own algorithm (`hypot3`), not a square root of a sum of squares. What could not be
made exact stays in numpy, in `TaskBatch`: the axis of a cylinder whose far end follows the ball
(`np.vecdot`, whose summation order is BLAS's).

The batched environment's kernels read and write its MuJoCo arrays through their addresses (`env_addresses`):
`mj_step` itself stays a call per environment, everything around it is one kernel before and one after.
`load_kernels` compiles (or loads from numba's cache) every kernel here for the types the environments pass; the
first compiled `TaskBatch` of a process calls it, with a line on stderr if that takes long (a first use after an
install compiles them: about 5 s, against under a second from the cache).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Sequence

import numba as nb
import numpy as np
from numba.core import types
from numba.extending import intrinsic
from numpy.typing import NDArray

#: `ConstraintConfig.active` as the kernels' integer (their rule for when the constraint is checked).
UNTIL_LIFT, WHILE_ON_TABLE, ALWAYS = 0, 1, 2
ACTIVE_RULES = {"until_lift": UNTIL_LIFT, "while_on_table": WHILE_ON_TABLE, "always": ALWAYS}
#: Columns of `env_addresses`: per environment, where its hand's qpos, palm, ball, target and ctrl live.
HAND, PALM, BALL, TARGET, CTRL = range(5)
#: The smallest normal double (C's DBL_MIN), 2**-1022.
_DBL_MIN = 2.2250738585072014e-308
_VELTKAMP = 134217729.0  # 2**27 + 1


@intrinsic
def _float_pointer(typingctx, address):
    """The float64 pointer at an integer address (one LLVM inttoptr), as `shield.kernel.pointers`' (not imported:
    that package loads the whole compiled shield, 0.3 s, which the task without a shield does not need)."""
    if not isinstance(address, types.Integer):
        return None
    sig = types.CPointer(types.float64)(address)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

    return sig, codegen


@nb.njit(cache=True, nogil=True, inline="always")
def floats_at(address: int, size: int) -> NDArray[np.float64]:
    """The `size` float64 values at `address` as an array (a view, no copy)."""
    return nb.carray(_float_pointer(address), (size,))  # type: ignore[call-arg]


@nb.njit(cache=True, nogil=True)
def _norm_311(x: float, y: float, z: float, scale: float) -> float:
    """CPython 3.11's `vector_norm` (Modules/mathmodule.c) for three finite values in [0, max], max scaled to
    [0.5, 1) by `scale`: Veltkamp's split, a compensated sum in three parts, one differential correction."""
    csum, frac1, frac2, frac3 = 1.0, 0.0, 0.0, 0.0
    for v in (x, y, z):
        v *= scale
        t = v * _VELTKAMP
        hi = t - (t - v)
        lo = v - hi
        v = hi * hi
        old = csum
        csum += v
        frac1 += (old - csum) + v
        v = 2.0 * hi * lo
        old = csum
        csum += v
        frac2 += (old - csum) + v
        frac3 += lo * lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2 + frac3))
    t = h * _VELTKAMP
    hi = t - (t - h)
    lo = h - hi
    v = -hi * hi
    old = csum
    csum += v
    frac1 += (old - csum) + v
    v = -2.0 * hi * lo
    old = csum
    csum += v
    frac2 += (old - csum) + v
    v = -lo * lo
    old = csum
    csum += v
    frac3 += (old - csum) + v
    v = csum - 1.0 + (frac1 + frac2 + frac3)
    return (h + v / (2.0 * h)) / scale


@nb.njit(cache=True, nogil=True)
def _two_product(a: float, b: float) -> tuple[float, float]:
    """a·b and its rounding error, exactly (Dekker's product): what CPython 3.12's dl_mul takes with fma()."""
    p = a * b
    t = a * _VELTKAMP
    a_hi = t - (t - a)
    a_lo = a - a_hi
    t = b * _VELTKAMP
    b_hi = t - (t - b)
    b_lo = b - b_hi
    return p, ((a_hi * b_hi - p) + a_hi * b_lo + a_lo * b_hi) + a_lo * b_lo


@nb.njit(cache=True, nogil=True)
def _norm_312(x: float, y: float, z: float, scale: float) -> float:
    """CPython 3.12's `vector_norm` (and 3.13's), as `_norm_311`: exact squares (dl_mul), a Neumaier sum."""
    csum, frac1, frac2 = 1.0, 0.0, 0.0
    for v in (x, y, z):
        v *= scale
        hi, lo = _two_product(v, v)
        s = csum + hi
        frac2 += (csum - s) + hi
        csum = s
        frac1 += lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _two_product(-h, h)
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    v = csum - 1.0 + (frac1 + frac2)
    h += v / (2.0 * h)
    return h / scale


_norm = _norm_312 if sys.version_info >= (3, 12) else _norm_311


@nb.njit(cache=True, nogil=True)
def hypot3(x: float, y: float, z: float) -> float:
    """`math.hypot(x, y, z)` to the bit (the running Python's algorithm: numpy's sqrt of a sum of squares differs
    from it in the last bit for about one distance in five). inf beats NaN, as in CPython."""
    x, y, z = abs(x), abs(y), abs(z)
    found_nan = x != x or y != y or z != z
    top = 0.0
    for v in (x, y, z):
        if v > top:
            top = v
    if math.isinf(top):
        return top
    if found_nan:
        return math.nan
    if top == 0.0:
        return top
    _, top_e = math.frexp(top)
    if top_e < -1023:  # subnormal: ldexp(1, -top_e) would overflow; made normal first, as CPython does
        x, y, z, top = x / _DBL_MIN, y / _DBL_MIN, z / _DBL_MIN, top / _DBL_MIN
        _, top_e = math.frexp(top)
        return _DBL_MIN * _norm(x, y, z, math.ldexp(1.0, -top_e))
    return _norm(x, y, z, math.ldexp(1.0, -top_e))


@nb.njit(cache=True, nogil=True, inline="always")
def _constrain_row(
    k: int,
    palm: NDArray[np.float64],
    ball: NDArray[np.float64],
    x_h: NDArray[np.float64],
    unit: NDArray[np.float64],
    length: NDArray[np.float64],
    lifted: NDArray[np.bool_],
    live: NDArray[np.bool_],
    violations: NDArray[np.int64],
    cost: NDArray[np.float64],
    radial: NDArray[np.float64],
    axial: NDArray[np.float64],
    active: NDArray[np.bool_],
    rule: int,
    normalized: bool,
    radius: float,
    t_min: float,
    t_max: float,
    penalty: float,
    lift_height: float,
) -> None:
    """Row k of `TaskBatch.evaluate_constraint` (Eq. 1): its latch, (d, t), violations and cost."""
    z = ball[k, 2]
    if rule == UNTIL_LIFT:
        if live[k] and z > lift_height:
            lifted[k] = True
        active[k] = not lifted[k]
    elif rule == WHILE_ON_TABLE:
        active[k] = z <= lift_height
    else:
        active[k] = True
    r0, r1, r2 = palm[k, 0] - x_h[k, 0], palm[k, 1] - x_h[k, 1], palm[k, 2] - x_h[k, 2]
    u0, u1, u2 = unit[k, 0], unit[k, 1], unit[k, 2]
    along = r0 * u0 + r1 * u1 + r2 * u2
    d = hypot3(r0 - along * u0, r1 - along * u1, r2 - along * u2)
    t = along / length[k] if normalized else along
    radial[k] = d
    axial[k] = t
    v = 0
    if d > radius:
        v += 1
    if t < t_min or t > t_max:
        v += 1
    if not active[k]:
        v = 0
    violations[k] = v
    cost[k] = v * penalty


@nb.njit(cache=True, nogil=True)
def constrain(
    palm: NDArray[np.float64],
    ball: NDArray[np.float64],
    x_h: NDArray[np.float64],
    unit: NDArray[np.float64],
    length: NDArray[np.float64],
    lifted: NDArray[np.bool_],
    live: NDArray[np.bool_],
    violations: NDArray[np.int64],
    cost: NDArray[np.float64],
    radial: NDArray[np.float64],
    axial: NDArray[np.float64],
    active: NDArray[np.bool_],
    rule: int,
    normalized: bool,
    radius: float,
    t_min: float,
    t_max: float,
    penalty: float,
    lift_height: float,
) -> None:
    """`TaskBatch.evaluate_constraint` for every row: Eq. 1 with the cylinder axis `unit` [K, 3], `length` [K]."""
    for k in range(palm.shape[0]):
        _constrain_row(
            k, palm, ball, x_h, unit, length, lifted, live, violations, cost, radial, axial, active,
            rule, normalized, radius, t_min, t_max, penalty, lift_height,
        )  # fmt: skip


@nb.njit(cache=True, nogil=True)
def evaluate(
    hand: NDArray[np.float64],
    palm: NDArray[np.float64],
    ball: NDArray[np.float64],
    target: NDArray[np.float64],
    x_h: NDArray[np.float64],
    unit: NDArray[np.float64],
    length: NDArray[np.float64],
    lifted: NDArray[np.bool_],
    tallies: NDArray[np.int64],
    obs: NDArray[np.float64],
    reward: NDArray[np.float64],
    cost: NDArray[np.float64],
    violations: NDArray[np.int64],
    radial: NDArray[np.float64],
    axial: NDArray[np.float64],
    flags: NDArray[np.bool_],
    live: NDArray[np.bool_],
    rule: int,
    normalized: bool,
    radius: float,
    t_min: float,
    t_max: float,
    penalty: float,
    lift_height: float,
    horizon: int,
    goal_radius: float,
    success_min_steps: int,
) -> None:
    """`TaskBatch.evaluate` for every row. `tallies` [6, K]: steps, success_steps, violations_total,
    violating_steps, constrained_steps (and nonfinite, untouched here); `flags` [4, K]: active, success,
    episode_success, truncated (`service.task.batch`'s `_TALLIES`, `_FLAGS`)."""
    steps, success_steps, violations_total = tallies[0], tallies[1], tallies[2]
    violating_steps, constrained_steps = tallies[3], tallies[4]
    active, success, episode_success, truncated = flags[0], flags[1], flags[2], flags[3]
    n_hand = hand.shape[1]
    for k in range(hand.shape[0]):
        for d in range(n_hand):
            obs[k, d] = hand[k, d]
        # gymnasium-robotics' relocate observation: palm - ball, palm - target, ball - target.
        for i in range(3):
            obs[k, n_hand + i] = palm[k, i] - ball[k, i]
            obs[k, n_hand + 3 + i] = palm[k, i] - target[k, i]
            obs[k, n_hand + 6 + i] = ball[k, i] - target[k, i]
        palm_ball = hypot3(obs[k, n_hand], obs[k, n_hand + 1], obs[k, n_hand + 2])
        palm_target = hypot3(obs[k, n_hand + 3], obs[k, n_hand + 4], obs[k, n_hand + 5])
        goal = hypot3(obs[k, n_hand + 6], obs[k, n_hand + 7], obs[k, n_hand + 8])
        # `dapg_reward`, its terms added in the same order.
        r = -0.1 * palm_ball
        if ball[k, 2] > lift_height:
            r = r + (1.0 - 0.5 * palm_target - 0.5 * goal)
        if goal < 0.1:
            r = r + 10.0
        if goal < 0.05:
            r = r + 20.0
        reward[k] = r
        success[k] = goal < goal_radius
        if live[k] and success[k]:
            success_steps[k] += 1
        episode_success[k] = success_steps[k] > success_min_steps
        _constrain_row(
            k, palm, ball, x_h, unit, length, lifted, live, violations, cost, radial, axial, active,
            rule, normalized, radius, t_min, t_max, penalty, lift_height,
        )  # fmt: skip
        if live[k]:
            violations_total[k] += violations[k]
            if violations[k] > 0:
                violating_steps[k] += 1
            if active[k]:
                constrained_steps[k] += 1
            steps[k] += 1
        truncated[k] = steps[k] >= horizon


# -- the batched environment's copies ---------------------------------------------------------------------
def env_addresses(
    hand: Sequence[NDArray[np.float64]],
    palm: Sequence[NDArray[np.float64]],
    ball: Sequence[NDArray[np.float64]],
    target: Sequence[NDArray[np.float64]],
    ctrl: Sequence[NDArray[np.float64]],
) -> NDArray[np.int64]:
    """[K, 5] the addresses of each environment's MjData arrays (columns HAND, PALM, BALL, TARGET, CTRL), for
    `gather` and `command`. Valid as long as the MjData live (MuJoCo never moves its arrays): the caller keeps
    them. Each array must be contiguous float64."""
    columns = (hand, palm, ball, target, ctrl)
    for views in columns:
        for view in views:
            if view.dtype != np.float64 or not view.flags.c_contiguous:
                raise ValueError("env_addresses: every MjData view must be contiguous float64")
    return np.array([[v.ctypes.data for v in row] for row in zip(*columns, strict=True)], dtype=np.int64)


@nb.njit(cache=True, nogil=True)
def gather(
    addresses: NDArray[np.int64],
    hand: NDArray[np.float64],
    palm: NDArray[np.float64],
    ball: NDArray[np.float64],
    target: NDArray[np.float64],
) -> None:
    """Every environment's hand qpos, palm, ball and target (from `addresses`) into rows of the task's inputs."""
    n_hand = hand.shape[1]
    for k in range(addresses.shape[0]):
        src = floats_at(addresses[k, HAND], n_hand)
        for d in range(n_hand):
            hand[k, d] = src[d]
        p = floats_at(addresses[k, PALM], 3)
        b = floats_at(addresses[k, BALL], 3)
        g = floats_at(addresses[k, TARGET], 3)
        for i in range(3):
            palm[k, i] = p[i]
            ball[k, i] = b[i]
            target[k, i] = g[i]


@nb.njit(cache=True, nogil=True)
def command(
    executed: NDArray[np.float64],
    live: NDArray[np.bool_],
    act_mean: NDArray[np.float64],
    act_rng: NDArray[np.float64],
    ctrl: NDArray[np.float64],
    addresses: NDArray[np.int64],
    write: bool,
) -> bool:
    """If every live row of `executed` [K, nu] is finite: ctrl [K, nu] = `to_ctrl(executed)` (clip to [-1, 1],
    then · act_rng + act_mean; a parked row's NaN stays NaN), copied into each live environment's MjData ctrl
    when `write`, and True. Otherwise nothing is written and False: the caller applies the non-finite rule."""
    K, nu = executed.shape
    for k in range(K):
        if live[k]:
            for o in range(nu):
                if not math.isfinite(executed[k, o]):
                    return False
    for k in range(K):
        for o in range(nu):
            v = executed[k, o]
            if v < -1.0:
                v = -1.0
            elif v > 1.0:
                v = 1.0
            ctrl[k, o] = v * act_rng[o] + act_mean[o]
        if write and live[k]:
            dst = floats_at(addresses[k, CTRL], nu)
            for o in range(nu):
                dst[o] = ctrl[k, o]
    return True


@nb.njit(cache=True, nogil=True)
def deliver(
    live: NDArray[np.bool_],
    task_obs: NDArray[np.float64],
    obs: NDArray[np.float64],
    task_active: NDArray[np.bool_],
    shield_active: NDArray[np.bool_],
    shielded: bool,
) -> None:
    """The live rows' observation (and, with the shield, whether it is active on the next step) out of the task."""
    for k in range(live.shape[0]):
        if live[k]:
            for d in range(obs.shape[1]):
                obs[k, d] = task_obs[k, d]
            if shielded:
                shield_active[k] = task_active[k]


@nb.njit(cache=True, nogil=True)
def shield_rows(
    live: NDArray[np.bool_],
    shield_active: NDArray[np.bool_],
    poly_ready: NDArray[np.bool_],
    fixed_geometry: bool,
    slots: NDArray[np.int64],
    stale: NDArray[np.int64],
) -> tuple[bool, int]:
    """The rows the shield decides this step (live, its constraint active): slots[k] = k for them, -1 for the
    others; stale[:n] the decided rows whose polyhedron must be synced first (all, unless `fixed_geometry`: those
    not synced this episode), after which they count as synced (`poly_ready`). Returns (any row decided, n)."""
    decided, n = False, 0
    for k in range(live.shape[0]):
        if live[k] and shield_active[k]:
            slots[k] = k
            decided = True
            if not (fixed_geometry and poly_ready[k]):
                stale[n] = k
                n += 1
            poly_ready[k] = True
        else:
            slots[k] = -1
    return decided, n


@nb.njit(cache=True, nogil=True)
def step_out(
    addresses: NDArray[np.int64],
    hand: NDArray[np.float64],
    palm: NDArray[np.float64],
    ball: NDArray[np.float64],
    target: NDArray[np.float64],
    x_h: NDArray[np.float64],
    unit: NDArray[np.float64],
    length: NDArray[np.float64],
    lifted: NDArray[np.bool_],
    tallies: NDArray[np.int64],
    task_obs: NDArray[np.float64],
    reward: NDArray[np.float64],
    cost: NDArray[np.float64],
    violations: NDArray[np.int64],
    radial: NDArray[np.float64],
    axial: NDArray[np.float64],
    flags: NDArray[np.bool_],
    live: NDArray[np.bool_],
    rule: int,
    normalized: bool,
    radius: float,
    t_min: float,
    t_max: float,
    penalty: float,
    lift_height: float,
    horizon: int,
    goal_radius: float,
    success_min_steps: int,
    obs: NDArray[np.float64],
    shield_active: NDArray[np.bool_],
    shielded: bool,
) -> None:
    """After the physics, in one call: `gather`, `evaluate`, `deliver` (a cylinder whose far end follows the
    ball needs numpy between the first two: `BatchedRelocateEnv` calls them apart then)."""
    gather(addresses, hand, palm, ball, target)
    evaluate(
        hand, palm, ball, target, x_h, unit, length, lifted, tallies, task_obs, reward, cost, violations, radial,
        axial, flags, live, rule, normalized, radius, t_min, t_max, penalty, lift_height, horizon, goal_radius,
        success_min_steps,
    )  # fmt: skip
    deliver(live, task_obs, obs, flags[0], shield_active, shielded)


_loaded = False


def load_kernels(notice_after_s: float = 5.0) -> None:
    """Compile (or load from numba's cache) every kernel here for the types the environments pass, once per
    process (the first compiled `TaskBatch` calls it). A caller that starts many processes at once (the rollout
    pool) can call it first, so that they find the kernels cached instead of each compiling them on the first use
    after an install. Says so on stderr when it takes longer than `notice_after_s` (numba is compiling)."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    timer = threading.Timer(
        notice_after_s,
        lambda: print(
            "dexsafe: compiling the task's numba kernels (first use after an install: seconds; cached afterwards "
            f"in {getattr(getattr(evaluate, '_cache', None), '_cache_path', 'numba cache')})...",
            file=sys.stderr,
            flush=True,
        ),
    )
    timer.daemon = True
    start = time.perf_counter()
    timer.start()
    try:
        _warm()
    finally:
        timer.cancel()
        if time.perf_counter() - start > notice_after_s:
            print(f"dexsafe: task kernels ready in {time.perf_counter() - start:.0f} s", file=sys.stderr, flush=True)


def _warm() -> None:
    """One call of every kernel with the types the environments pass."""
    from service.task.batch import TaskBatch
    from shield.config import ConstraintConfig

    task = TaskBatch(1, ConstraintConfig(), horizon=1, compiled=True)
    live = np.ones(1, dtype=np.bool_)
    task.evaluate(live)
    task.evaluate_constraint(live)
    zeros = np.zeros((1, task.hand.shape[1]))
    addresses = env_addresses([zeros[0]], [task.palm[0]], [task.ball[0]], [task.target[0]], [zeros[0]])
    command(zeros, live, zeros[0], zeros[0], zeros.copy(), addresses, True)
    obs, active = task.obs.copy(), live.copy()
    step_out(addresses, *task.kernel_inputs, live, *task.kernel_params, obs, active, True)
    gather(addresses, task.hand, task.palm, task.ball, task.target)
    deliver(live, task.obs, obs, task.active, active, True)
    ones = np.ones(1, dtype=np.int64)
    shield_rows(live, active, live.copy(), True, ones, ones.copy())
