"""`CompiledPredictiveShield`: the compiled kernels' owner in Python, for several environments (slots) of one
model: their caches, their MjData arrays' addresses, their polyhedra and the schedule of refreshes."""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from shield.action_map import PredictiveActionMap
from shield.config import ShieldConfig
from shield.notice import compile_notice
from shield.telemetry import BatchTally

from .batch import schedule, settle_batch, shield_batch, shield_step_at
from .constants import constants_table, kernel_constants
from .dynamics import decision_columns
from .layout import cache_size, kernel_work, scratch_size
from .pointers import solve_m_address, table_row
from .step import prepare, shield_one

Array = NDArray[np.float64]


class CompiledPredictiveShield:
    """`PredictiveActionMap.at` + `Shield.project` (predict="dynamics", solver="closed_form") compiled, for
    `num_slots` environments of the same model, each with its own caches (a slot).

    - `step(data, action, A, b, palm, slot)`: one environment, one call: (decision actions [nd], status);
      A, b: one horizon's polyhedron.
    - `step_many(slots, actions)`: several environments' actions in one call (what a roll-out worker uses).
      Each slot must be `bind`-ed to its MjData and given its polyhedron (`set_polytope`) first.

    The constants (`kernel_constants`) come from the reference map `amap` and `config`, so both read the model
    the same way; the chain's forward-kinematics constants are read from the model there.

    refresh_every = 1 recomputes the inverse inertia and every matrix power each step: the reference's numbers
    to round-off (tested). refresh_every = R > 1 reuses them for R steps (they follow the arm's inertia, which
    changes little in R·10 ms) and recomputes only the state-dependent part (drift, velocity, forward
    kinematics and Jacobian of the predicted configurations) every step, and a changed lock pattern (a joint
    reaching or leaving a limit) always refreshes. So does a hinge of the chain that has turned by more than
    refresh_angle (rad) since the last refresh, on the step after (off by default).
    """

    def __init__(
        self, amap: PredictiveActionMap, config: ShieldConfig, num_slots: int = 1, faces: int | None = None
    ) -> None:
        faces = config.sides + 2 if faces is None else faces
        if num_slots < 1 or faces < 1:
            raise ValueError(f"num_slots and faces must be >= 1, got {num_slots}, {faces}")
        m = amap.model
        self.model, self.amap, self.refresh_every = m, amap, int(config.refresh_every)
        self.constants = kernel_constants(amap, config)
        self._packed = tuple(self.constants)  # what the compiled entry points take (see `shield_one`)
        n, nd, K = len(self.constants.dof), self.constants.nd, len(self.constants.multiples)
        self.nd = nd
        S = self.num_slots = int(num_slots)
        self.caches = np.zeros((S, cache_size(K, n, nd)))
        self.locks = np.zeros((S, n), dtype=np.bool_)
        self._minv = np.zeros((S, n, m.nv))
        self._unit = np.zeros((n, m.nv))  # mj_solveM's right-hand side: the rows of M⁻¹ of the chain's dofs
        self._unit[np.arange(n), self.constants.dof] = 1.0
        self._refresh = np.zeros(S, dtype=np.bool_)
        self._bound = np.zeros(S, dtype=np.bool_)
        self.outs = np.zeros((S, nd + 1))  # per slot: the decision actions, then the correction
        self.A = np.zeros((S, faces, 3))  # per slot: one horizon's polyhedron, for step_many
        self.b = np.full((S, faces), np.inf)
        self._age = np.full(S, self.refresh_every, dtype=np.int64)  # forces a refresh on each slot's first step
        self._data: list[mujoco.MjData | None] = [None] * S
        self._models: list[mujoco.MjModel] = [m] * S
        self._state: list[tuple[Array, ...]] = [()] * S  # (qpos, qvel, qacc, ctrl) of the bound MjData
        # The addresses of the slots' MjData arrays (qpos, qvel, qacc, ctrl, palm site) for shield_batch: valid as
        # long as the MjData, which self._data keeps (MuJoCo never moves its arrays); unbound slots point at zeros.
        self._sizes = np.array([m.nq, m.nv, m.nv, m.nu, 3], dtype=np.int64)
        self._unbound = np.zeros(int(self._sizes.max()))
        self._addr = np.full((S, 5), self._unbound.ctypes.data, dtype=np.int64)
        # And of each slot's mjModel and mjData, for `mj_solveM` inside `shield_step` (at `_solve_m`).
        self._mujoco = np.zeros((S, 2), dtype=np.int64)
        self._solve_m = solve_m_address()
        # `shield_step`'s tally arrays when there is no tally (never written: its tally flag is off).
        self._no_tally = (np.zeros((0, 1), dtype=np.int64), np.zeros(0), np.zeros(0))
        self._slot_views = [(self._minv[s], self.outs[s], self.caches[s], self.locks[s]) for s in range(S)]
        self._works: dict[int, tuple] = {}  # `_work`
        # `shield_step_at`'s pointer table (rows `batch.STATE` ... `batch.CONSTANTS`): the arrays above (never
        # replaced, only written in place), the scalars and the constants, which this object keeps alive.
        self._scalars = np.array([self.refresh_every, self._solve_m], dtype=np.int64)
        constants, self._constant_scalars = constants_table(self.constants)
        own = (
            self._addr, self._sizes, self._minv, self._refresh, self.A, self.b, self.outs, self.caches, self.locks,
            self._age, self._bound, self._mujoco, self._unit, self._scalars,
        )  # fmt: skip
        self._table = np.array([*(table_row(a) for a in own), *constants], dtype=np.int64)
        # Load (or compile) the machine code now, not inside the first timed roll-out step.
        scratch = mujoco.MjData(m)
        mujoco.mj_forward(m, scratch)
        with compile_notice(getattr(getattr(shield_batch, "_cache", None), "_cache_path", "numba's cache")):
            self.step(scratch, np.zeros(m.nu), np.array([[1.0, 0.0, 0.0]]), np.array([1.0]), np.zeros(3))
            self.bind(0, scratch)
            slots, corrections = np.zeros(1, dtype=np.int64), np.zeros(1)
            codes = self.step_many(slots, np.zeros((1, m.nu)))
            settle_batch(slots, codes, self.outs, corrections)
            tally = BatchTally(1)
            tally.add(slots, codes, corrections, 1.0)  # and what decide_many calls after a fallback
            self.decide_many(slots, np.zeros((1, m.nu)), codes, corrections, np.zeros(1), tally)
        for s in range(S):
            self.reset(s)
            self._data[s] = None
        self._bound[:] = False
        self._addr[:] = self._unbound.ctypes.data  # the scratch MjData dies with this call
        self._mujoco[:] = 0

    def bind(self, slot: int, data: mujoco.MjData, model: mujoco.MjModel | None = None) -> None:
        """Make `slot` read the state of `data` (of `model`: an identical copy of the shield's by default)."""
        model = self.model if model is None else model
        if model.nv != self.model.nv or model.nu != self.model.nu or model.nq != self.model.nq:
            raise ValueError("bind: the model's sizes differ from the shield's model")
        site = self.amap.site_id
        arrays = (data.qpos, data.qvel, data.qacc, data.ctrl, data.site_xpos[site])
        assert all(a.dtype == np.float64 and a.flags.c_contiguous for a in arrays)
        self._addr[slot] = [a.ctypes.data for a in arrays]
        self._mujoco[slot] = model._address, data._address
        self._data[slot], self._models[slot], self._state[slot] = data, model, arrays[:4]
        self._bound[slot] = True

    def set_polytope(self, slot: int, A: Array, b: Array) -> None:
        """One horizon's polyhedron A p <= b for `slot` (used by `step_many`)."""
        if A.shape != self.A.shape[1:]:
            raise ValueError(f"set_polytope: A must be {self.A.shape[1:]}, got {A.shape}")
        self.A[slot], self.b[slot] = A, b

    def reset(self, slot: int = 0) -> None:
        """Refresh on the slot's next step (call at every episode reset: the configuration jumps)."""
        self._age[slot] = self.refresh_every

    def _due(self, slot: int) -> bool:
        """Whether this step refreshes the slot's caches (`_due_many` for one slot)."""
        self._due_many(np.array([slot], dtype=np.int64))
        return bool(self._refresh[slot])

    def _due_many(self, slots: NDArray[np.int64]) -> None:
        """Decide which of `slots` (-1: skipped) refresh their caches this step (`schedule`: into
        self._refresh) and compute the inverse inertia of those (mj_solveM)."""
        for slot in schedule(slots, self._age, self.caches, self.refresh_every, self._bound, self._refresh).tolist():
            data, model = self._data[slot], self._models[slot]
            mujoco.mj_solveM(model, data, self._minv[slot], self._unit)

    def step(
        self, data: mujoco.MjData, action: Array, A: Array, b: Array, palm: Array, slot: int = 0
    ) -> tuple[Array, int]:
        """(decision actions to execute [nd], status: a `ShieldStatus` value) for `action` [nu] in the current
        state of `data`; `correction(slot)` then holds |executed − policy| of the decision part. The returned
        array is reused by the next call: copy it to keep it."""
        if self._data[slot] is not data:
            self.bind(slot, data)
        minv, out, cache, lock = self._slot_views[slot]
        qpos, qvel, qacc, ctrl = self._state[slot]
        status = shield_one(
            qpos, qvel, qacc, ctrl, action, minv, self._due(slot), A, b, palm, out, self._packed, cache, lock,
            self._work(len(A)),
        )  # fmt: skip
        return out[: self.nd], status

    def _work(self, faces: int) -> tuple:
        """`kernel_work` for `step` with a polyhedron of `faces` rows, made once per face count, as the plain
        tuple `shield_one` takes."""
        work = self._works.get(faces)
        if work is None:
            c = self.constants
            n, nd, K, nfk = len(c.dof), c.nd, len(c.multiples), len(c.fk_qposadr)
            named = kernel_work(faces * K + 2 * nd + 1, nd + 1, n, nd, K, nfk)
            work = self._works[faces] = (tuple(named.qp), named.floats, named.flags)
        return work

    def step_many(self, slots: NDArray[np.int64], actions: Array) -> NDArray[np.int64]:
        """Shield row r of `actions` [k, nu] (float64, C order) for slot slots[r] (-1: skip it), in place:
        projected rows get their decision actions replaced. Returns the statuses [k] (`ShieldStatus` values); a
        non-finite row is FALLBACK and left unchanged (the caller holds the palm)."""
        k = len(slots)
        codes = np.empty(k, dtype=np.int64)
        self.decide_many(slots, actions, codes, np.empty(k), np.empty(k), None)
        return codes

    def decide_many(
        self,
        slots: NDArray[np.int64],
        actions: Array,
        codes: NDArray[np.int64],
        corrections: Array,
        solved: Array,
        tally: BatchTally | None,
    ) -> tuple[int, int, int]:
        """`step_many` into codes [k], and in the same compiled call (`shield_step`) each row's correction
        (corrections [k], 0 for a row that fell back: the caller holds its palm), solved [k] (1.0 where the
        status is not INACTIVE, else 0.0) and, unless a row fell back, the rows counted into `tally` (one call of
        `shield_step_at` with this shield's pointer table). Returns
        (rows shielded, rows that fell back, rows the tally counted as solved)."""
        if actions.dtype != np.float64 or not actions.flags.c_contiguous or len(actions) != len(slots):
            raise ValueError("step_many: actions must be C-ordered float64 [len(slots), nu]")
        counts, sums, maxima = self._no_tally if tally is None else tally.arrays
        return shield_step_at(
            slots, actions, codes, corrections, solved, self._table, tally is not None, counts, sums, maxima
        )

    def correction(self, slot: int = 0) -> float:
        """|executed − policy| of the decision actions at the slot's last step."""
        return float(self.outs[slot, -1])

    def map(self, data: mujoco.MjData, action: Array, slot: int = 0) -> tuple[Array, Array]:
        """The stacked map (p0 [3K], M [3K, nd]) for this step, refreshed now: `PredictiveActionMap.at`'s
        numbers (for tests)."""
        minv, _, cache, lock = self._slot_views[slot]
        mujoco.mj_solveM(self.model, data, minv, self._unit)
        c = self.constants
        n, nd, K = len(c.dof), c.nd, len(c.multiples)
        floats, flags = scratch_size(n, nd, K, len(c.fk_qposadr))
        s, cv, free, _ = prepare(
            data.qpos, data.qvel, data.qacc, data.ctrl, np.asarray(action, dtype=np.float64), minv, True, c,
            cache, lock, np.empty(floats), np.empty(flags, dtype=np.bool_),
        )  # fmt: skip
        M = np.empty((3 * K, nd))
        decision_columns(cv.MK, s.JK, free, s.u_cmd, s.p0, M)
        return s.p0.copy(), M
