"""Several environments' shield steps in one compiled call: what a roll-out worker runs every step (the Python
wrapper and numba's dispatch are paid once for all its environments, and the kernel's code and constants stay
in cache)."""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

from shield.telemetry import tally_rows

from .constants import KernelConstants, constants_at
from .layout import KernelWork, kernel_work
from .pointers import bools1, bools2, floats2, floats3, floats_at, ints1, ints2, solve_m, unowned
from .qp import FALLBACK, INACTIVE, PROJECTED, RECOVERING, QpWork
from .step import shield_kernel

Array = NDArray[np.float64]


@nb.njit(cache=True)
def _unowned_constants(kc: KernelConstants) -> KernelConstants:
    """`kc` with every array `unowned` (the caller holds the originals)."""
    return KernelConstants(  # positionally, in the fields' order
        unowned(kc.limited),
        unowned(kc.fk_index),
        unowned(kc.dof),
        unowned(kc.qposadr),
        unowned(kc.actuator),
        unowned(kc.stiff),
        unowned(kc.damp),
        unowned(kc.force),
        unowned(kc.lo),
        unowned(kc.hi),
        unowned(kc.act_mean),
        unowned(kc.act_rng),
        unowned(kc.fk_qposadr),
        unowned(kc.decision),
        unowned(kc.body_pos),
        unowned(kc.body_mat),
        unowned(kc.jnt_body),
        unowned(kc.jnt_type),
        unowned(kc.jnt_axis),
        unowned(kc.jnt_pos),
        unowned(kc.site_pos),
        unowned(kc.multiples),
        kc.timestep,
        kc.substeps,
        unowned(kc.weights),
        kc.nd,
        kc.k_hard,
        kc.soft_penalty,
        kc.slack_penalty,
        kc.slack_quadratic,
        kc.inside_tol,
        kc.relinearize,
        kc.relinearize_tol,
        kc.refresh_angle,
        unowned(kc.barrier_rho),
        kc.relinearize_recovery,
    )


@nb.njit(cache=True)
def _unowned_work(w: KernelWork) -> KernelWork:
    """`w` with every array `unowned` (the caller holds the originals)."""
    q = w.qp
    qp = QpWork(
        unowned(q.Gz), unowned(q.h), unowned(q.inv_norm), unowned(q.sq), unowned(q.inv_sq), unowned(q.z),
        unowned(q.d), unowned(q.gp), unowned(q.u), unowned(q.rs), unowned(q.NN), unowned(q.Ng), unowned(q.active),
    )  # fmt: skip
    return KernelWork(qp, unowned(w.floats), unowned(w.flags))


@nb.njit(cache=True)
def shield_batch(
    slots: NDArray[np.int64],
    actions: Array,
    state: NDArray[np.int64],
    sizes: NDArray[np.int64],
    minv_full: Array,
    do_refresh: NDArray[np.bool_],
    A: Array,
    b: Array,
    out: Array,
    codes: NDArray[np.int64],
    packed: tuple,
    cache: Array,
    LK: NDArray[np.bool_],
) -> None:
    """`shield_kernel` for several environments in one call: row r of `actions` [k, nu] belongs to slot
    slots[r] (-1: skip the row, status INACTIVE), whose state is read from the slot's MjData arrays and whose
    caches are row slots[r] of the stacked arrays (out, cache, LK, minv_full, A [S, F, 3], b [S, F],
    do_refresh). state [S, 5]: the addresses of each slot's qpos, qvel, qacc, ctrl and palm site position
    (float64, C order, of sizes [5]), which the caller keeps alive: numba unboxes an int64 array in ~0.1 µs, a
    typed list of arrays in ~2 µs, per argument and call. packed: tuple(KernelConstants) (see `shield_one`).
    A projected (or recovering) row gets its decision actions written back in place; codes[r] is the status
    (a `ShieldStatus` value). A non-finite row is left alone with FALLBACK: the caller holds the palm (as the
    reference)."""
    kc = _unowned_constants(KernelConstants(*packed))
    _batch_rows(slots, actions, state, sizes, minv_full, do_refresh, A, b, out, codes, kc, cache, LK)


@nb.njit(cache=True)
def _batch_rows(
    slots: NDArray[np.int64],
    actions: Array,
    state: NDArray[np.int64],
    sizes: NDArray[np.int64],
    minv_full: Array,
    do_refresh: NDArray[np.bool_],
    A: Array,
    b: Array,
    out: Array,
    codes: NDArray[np.int64],
    kc: KernelConstants,
    cache: Array,
    LK: NDArray[np.bool_],
) -> None:
    """`shield_batch` with its constants named and without meminfos (`_unowned_constants`, `constants_at`)."""
    nd = kc.nd
    n, K = LK.shape[1], kc.multiples.shape[0]
    owned = kernel_work(A.shape[1] * K + 2 * nd + 1, nd + 1, n, nd, K, kc.fk_qposadr.shape[0])  # for every row
    # Everything the rows touch, without reference counts (`unowned`): the caller holds the arguments, and
    # `owned` is used again after the loop, so numba keeps it alive until then.
    work = _unowned_work(owned)
    dec = kc.decision
    actions, minv_full, do_refresh, A, b, out = (
        unowned(actions), unowned(minv_full), unowned(do_refresh), unowned(A), unowned(b), unowned(out),
    )  # fmt: skip
    cache, LK = unowned(cache), unowned(LK)
    for r in range(slots.shape[0]):
        e = slots[r]
        row = actions[r]
        if e < 0:
            codes[r] = INACTIVE
            continue
        code = shield_kernel(
            floats_at(state[e, 0], sizes[0]),
            floats_at(state[e, 1], sizes[1]),
            floats_at(state[e, 2], sizes[2]),
            floats_at(state[e, 3], sizes[3]),
            row,
            minv_full[e],
            do_refresh[e],
            A[e],
            b[e],
            floats_at(state[e, 4], sizes[4]),
            out[e],
            kc,
            cache[e],
            LK[e],
            work,
        )
        codes[r] = code
        if code == PROJECTED or code == RECOVERING:
            for j in range(nd):
                row[dec[j]] = out[e, j]
    owned.floats[0] = 0.0  # the owner's last use: its buffers outlive the loop (the value is scratch)


@nb.njit(cache=True)
def schedule(
    slots: NDArray[np.int64],
    age: NDArray[np.int64],
    cache: Array,
    refresh_every: int,
    bound: NDArray[np.bool_],
    do_refresh: NDArray[np.bool_],
) -> NDArray[np.int64]:
    """Which of `slots` (-1: skipped) refresh their caches this step: those whose last refresh is refresh_every
    steps old or whose kernel flagged a turned hinge (the cache's flag, its last entry) on the step before. Sets
    do_refresh and the slots' ages, and returns the due slots (the caller computes their inverse inertia). One
    compiled call: the same few numpy operations cost ~25 µs per step just after the physics (cold caches)."""
    due = np.empty(slots.shape[0], dtype=np.int64)
    k = 0
    flag = cache.shape[1] - 1
    for r in range(slots.shape[0]):
        e = slots[r]
        if e < 0:
            continue
        if not bound[e]:
            raise ValueError("step_many: bind() every slot it shields first")
        due_now = age[e] >= refresh_every or cache[e, flag] > 0.0
        do_refresh[e] = due_now
        if due_now:
            age[e] = 1
            due[k] = e
            k += 1
        else:
            age[e] += 1
    return due[:k]


@nb.njit(cache=True)
def settle_batch(slots: NDArray[np.int64], codes: NDArray[np.int64], out: Array, corrections: Array) -> int:
    """After `shield_batch`: each row's correction, |executed − policy| of its decision actions (out[slot, -1] of
    a projected or recovering row, else 0), into corrections [k]. Returns how many rows fell back (FALLBACK:
    the caller holds their palms and sets their corrections)."""
    fallbacks = 0
    last = out.shape[1] - 1
    for r in range(slots.shape[0]):
        code = codes[r]
        corrections[r] = out[slots[r], last] if slots[r] >= 0 and (code == PROJECTED or code == RECOVERING) else 0.0
        fallbacks += code == FALLBACK
    return fallbacks


#: The rows of `shield_step_at`'s pointer table (`CompiledPredictiveShield._table`): the shield's own arrays, then
#: its scalars, then its constants from row CONSTANTS on (`constants_table`).
STATE, SIZES, MINV, REFRESH, A_ROW, B_ROW, OUT, CACHE, LOCKS, AGE, BOUND, MUJOCO, UNIT, SCALARS, CONSTANTS = range(15)


@nb.njit(cache=True)
def shield_step_at(
    slots: NDArray[np.int64],
    actions: Array,
    codes: NDArray[np.int64],
    corrections: Array,
    solved: Array,
    table: NDArray[np.int64],
    tally: bool,
    counts: NDArray[np.int64],
    corrections_sum: Array,
    correction_max: Array,
) -> tuple[int, int, int]:
    """A worker's whole shield step in one compiled call: `schedule`, the due slots' inverse inertia
    (`mj_solveM` through its address, on the slot's mjModel and mjData), `shield_batch`, `settle_batch` (into
    corrections [k]), solved[r] = 1.0 where the row's status is not INACTIVE (else 0.0; the caller scales it by
    the call's time) and, if `tally` and no row fell back, `tally_rows` into (counts, corrections_sum,
    correction_max). Returns (rows shielded, rows that fell back, rows counted by the tally as solved). The same
    numbers as those functions called one by one from Python (tested), which cost a few µs each on the caches
    the physics left. With no row shielded only codes, corrections and solved are written (INACTIVE, 0, 0).

    The shield's own arrays, scalars and constants come as one pointer table (rows `STATE` ... `CONSTANTS`, see
    `CompiledPredictiveShield`): one int64 array to type and unbox per call instead of some 50 arguments."""
    bound = bools1(table[BOUND])
    shielded = 0
    for r in range(slots.shape[0]):
        e = slots[r]
        if e >= 0:
            shielded += 1
            if not bound[e]:
                raise ValueError("step_many: bind() every slot it shields first")
    if shielded == 0:
        for r in range(slots.shape[0]):
            codes[r] = INACTIVE
            corrections[r] = 0.0
            solved[r] = 0.0
        return 0, 0, 0
    scalars = ints1(table[SCALARS])
    refresh_every, solve_address = scalars[0], scalars[1]
    age, cache, do_refresh = ints1(table[AGE]), floats2(table[CACHE]), bools1(table[REFRESH])
    minv_full, mujoco, unit = floats3(table[MINV]), ints2(table[MUJOCO]), floats2(table[UNIT])
    flag = cache.shape[1] - 1
    for r in range(slots.shape[0]):  # `schedule`, each due slot's inverse inertia at once
        e = slots[r]
        if e < 0:
            continue
        due_now = age[e] >= refresh_every or cache[e, flag] > 0.0
        do_refresh[e] = due_now
        if due_now:
            age[e] = 1
            solve_m(solve_address, mujoco[e, 0], mujoco[e, 1], minv_full[e], unit)
        else:
            age[e] += 1
    out = floats2(table[OUT])
    _batch_rows(
        slots, actions, ints2(table[STATE]), ints1(table[SIZES]), minv_full, do_refresh, floats3(table[A_ROW]),
        floats2(table[B_ROW]), out, codes, constants_at(table, CONSTANTS), cache, bools2(table[LOCKS]),
    )  # fmt: skip
    fallbacks = settle_batch(slots, codes, out, corrections)
    for r in range(slots.shape[0]):
        solved[r] = 1.0 if codes[r] != INACTIVE else 0.0
    counted = 0
    if tally and fallbacks == 0:
        counted = tally_rows(slots, codes, corrections, counts, corrections_sum, correction_max)
    return shielded, fallbacks, counted
