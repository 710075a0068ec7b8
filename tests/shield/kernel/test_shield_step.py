"""`shield_step` (shield/kernel/batch.py): a worker's whole shield step in one compiled call, against the functions
it replaces called one by one from Python as `decide_many` called them before (`schedule`, `mujoco.mj_solveM` per
due slot, `shield_batch`, `settle_batch`, `tally_rows`): the same actions, statuses, corrections, caches and
tallies, bit for bit."""

import mujoco
import numpy as np
import pytest

from shield.config import ShieldConfig
from shield.kernel.batch import schedule, settle_batch, shield_batch
from shield.kernel.pointers import solve_m, solve_m_address
from shield.telemetry import BatchTally, tally_rows

pytestmark = pytest.mark.mujoco


def test_solve_m_is_mujocos_mj_solve_m() -> None:
    """`solve_m` through the library's address gives exactly what `mujoco.mj_solveM` gives, for rows of the unit
    matrix (the rows of M⁻¹, as the shield asks) and for a dense right-hand side, on a moving arm."""
    import numba as nb

    from service.task.env import ConstrainedRelocateEnv

    @nb.njit
    def call(address, model, data, x, y):  # type: ignore[no-untyped-def]
        solve_m(address, model, data, x, y)

    env = ConstrainedRelocateEnv(radius=0.05)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    address = solve_m_address()
    assert address != 0
    nv = env.model.nv
    unit = np.zeros((7, nv))
    unit[np.arange(7), np.arange(7) * 3 % nv] = 1.0
    dense = rng.standard_normal((4, nv))
    for _ in range(5):
        env.step(rng.uniform(-1, 1, 30))
        for y in (unit, dense):
            want, got = np.zeros_like(y), np.full_like(y, np.nan)
            mujoco.mj_solveM(env.model, env.data, want, y)
            call(address, env.model._address, env.data._address, got, y)
            np.testing.assert_array_equal(got, want)
            assert np.abs(want).max() > 1.0  # not a zero answer
    env.close()


def _state(c):  # type: ignore[no-untyped-def]
    """Copies of everything a step of the compiled shield `c` writes."""
    return [a.copy() for a in (c.caches, c.locks, c._minv, c._refresh, c.outs, c._age)]


def _restore(c, saved) -> None:  # type: ignore[no-untyped-def]
    for a, s in zip((c.caches, c.locks, c._minv, c._refresh, c.outs, c._age), saved, strict=True):
        a[...] = s


def _by_parts(c, slots, actions, tally):  # type: ignore[no-untyped-def]
    """What `decide_many` did before `shield_step`: each function from Python."""
    for slot in schedule(slots, c._age, c.caches, c.refresh_every, c._bound, c._refresh).tolist():
        mujoco.mj_solveM(c._models[slot], c._data[slot], c._minv[slot], c._unit)
    codes = np.empty(len(slots), dtype=np.int64)
    shield_batch(
        slots, actions, c._addr, c._sizes, c._minv, c._refresh, c.A, c.b, c.outs, codes, c._packed, c.caches,
        c.locks,
    )  # fmt: skip
    corrections = np.zeros(len(slots))
    fallbacks = settle_batch(slots, codes, c.outs, corrections)
    counted = 0 if fallbacks else tally_rows(slots, codes, corrections, *tally.arrays)
    return codes, corrections, fallbacks, counted


@pytest.mark.parametrize("refresh_every", [1, 10])
def test_shield_step_equals_its_parts(refresh_every: int) -> None:
    """Four environments sharing one shield, random actions (a row holding the palm now and then, one NaN: a
    fallback), some rows skipped: every step by `shield_step` (through `CompiledPredictiveShield.decide_many`) and
    by its parts from the same state give the same rows, statuses, corrections, caches, refresh flags and tallies,
    bit for bit."""
    from service.task.env import ConstrainedRelocateEnv
    from service.task.shielded import shield_envs
    from shield.status import ShieldStatus

    envs = [ConstrainedRelocateEnv(radius=0.03) for _ in range(4)]
    wrappers = shield_envs(envs, ShieldConfig(enabled=True, refresh_every=refresh_every))
    c = wrappers[0].face.compiled
    assert c is not None
    for k, w in enumerate(wrappers):
        w.reset(seed=40 + k)
        w.sync_polytope()
    rng = np.random.default_rng(5)
    tally_a, tally_b = BatchTally(4), BatchTally(4)
    seen: set[int] = set()
    for t in range(60):
        slots = np.where(rng.random(4) < 0.8, np.arange(4), -1).astype(np.int64)
        actions = rng.uniform(-1.5, 1.5, (4, 30))
        if t % 3 == 0:  # a row that holds the palm: inside, INACTIVE
            actions[(t // 3) % 4] = envs[(t // 3) % 4].hold_action()
        if t % 17 == 5:
            actions[t % 4, 4] = np.nan
        saved = _state(c)
        a_parts = actions.copy()
        codes, corrections, fallbacks, counted = _by_parts(c, slots, a_parts, tally_a)
        after = _state(c)
        _restore(c, saved)
        a_step = actions.copy()
        got_codes, got_corr, solved = np.empty(4, dtype=np.int64), np.empty(4), np.empty(4)
        got = c.decide_many(slots, a_step, got_codes, got_corr, solved, tally_b)
        shielded = int(np.count_nonzero(slots >= 0))
        if shielded:
            assert got == (shielded, fallbacks, counted)
            np.testing.assert_array_equal(got_codes, codes)
            np.testing.assert_array_equal(got_corr, corrections)
            np.testing.assert_array_equal(solved, (codes != ShieldStatus.INACTIVE).astype(float))
        else:  # nothing shielded: nothing run, every row INACTIVE
            assert got == (0, 0, 0)
            assert (got_codes == ShieldStatus.INACTIVE).all() and not got_corr.any() and not solved.any()
            _restore(c, after)  # the parts' `shield_batch` ran over skipped rows only: nothing changed
        np.testing.assert_array_equal(a_step, a_parts, strict=True)
        for x, y in zip(_state(c), after, strict=True):
            np.testing.assert_array_equal(x, y)
        for x, y in zip(tally_b.arrays, tally_a.arrays, strict=True):
            np.testing.assert_array_equal(x, y)
        seen.update(codes[slots >= 0].tolist())
        for k, env in enumerate(envs):
            env.step(np.nan_to_num(a_parts[k]))
            if not wrappers[k]._active:
                wrappers[k].reset(seed=100 + t + k)
                wrappers[k].sync_polytope()
    assert {ShieldStatus.PROJECTED, ShieldStatus.FALLBACK, ShieldStatus.INACTIVE} <= seen
    assert tally_a.counts.sum() > 100
    for w in wrappers:
        w.close()


def test_constants_at_rebuilds_the_constants() -> None:
    """`constants_at` over a shield's pointer table gives its `KernelConstants` field by field: the same values,
    dtypes and shapes, and scalars of the same Python types (so the kernels see the same numba types as from
    Python's tuple)."""
    import numba as nb

    from service.task.env import ConstrainedRelocateEnv
    from service.task.shielded import shield_envs
    from shield.kernel.batch import CONSTANTS
    from shield.kernel.constants import constants_at

    @nb.njit
    def rebuilt(table):  # type: ignore[no-untyped-def]
        return constants_at(table, CONSTANTS)  # boxed back to Python for the comparison

    (wrapper,) = shield_envs([ConstrainedRelocateEnv(radius=0.05)], ShieldConfig(enabled=True, refresh_angle=0.1))
    c = wrapper.face.compiled
    assert c is not None
    got = rebuilt(c._table)
    want = c.constants
    assert got._fields == want._fields
    for name, a, b in zip(want._fields, got, want, strict=True):
        if isinstance(b, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape, name
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:
            assert type(a) is type(b) and a == b, name
    assert got.refresh_angle == 0.1 and got.nd == 8
    wrapper.close()
