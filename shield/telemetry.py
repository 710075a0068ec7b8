"""Per-iteration shield telemetry: intervention rate, corrections, status counts and solve times.

Mergeable across roll-out workers: each worker keeps a `ShieldTelemetry`, the driver `merge`s them and logs
`metrics()`. Solve times are kept as raw samples (one float per solve; an iteration is ~40,000 steps, so at
most a few hundred kB), because percentiles of merged percentiles are wrong. A worker's batched environment
counts its rows in a `BatchTally` (arrays, one compiled update per step) and hands on its `ShieldTelemetry`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba as nb
import numpy as np
from numpy.typing import NDArray

from shield.projection import Projection
from shield.status import ShieldStatus

_INACTIVE = ShieldStatus.INACTIVE.label
_INACTIVE_CODE = int(ShieldStatus.INACTIVE)


@dataclass
class ShieldTelemetry:
    """Counts and samples of one worker's steps since the last reset; `status_counts` by `ShieldStatus` label."""

    steps: int = 0
    corrections_sum: float = 0.0
    correction_max: float = 0.0
    status_counts: dict[str, int] = field(default_factory=lambda: {s.label: 0 for s in ShieldStatus})
    solve_us: list[float] = field(default_factory=list)

    def record(self, result: Projection) -> None:
        self.count(result.status, result.correction, result.solve_us)

    def count(self, status: ShieldStatus | int | str, correction: float, solve_us: float) -> None:
        """`record` from the parts (status: a `ShieldStatus`, its value or its label): what the roll-out loop
        calls per step."""
        label = ShieldStatus(status).label  # type: ignore[arg-type]  # a label is found by _missing_
        self.steps += 1
        self.status_counts[label] += 1
        if label != _INACTIVE:
            self.corrections_sum += correction
            if correction > self.correction_max:
                self.correction_max = correction
        if solve_us > 0:
            self.solve_us.append(solve_us)

    @property
    def interventions(self) -> int:
        return self.steps - self.status_counts[_INACTIVE]

    def merge(self, other: ShieldTelemetry) -> ShieldTelemetry:
        """A new telemetry holding both workers' steps (neither input is changed)."""
        counts = {k: self.status_counts.get(k, 0) + other.status_counts.get(k, 0) for k in self.status_counts}
        return ShieldTelemetry(
            steps=self.steps + other.steps,
            corrections_sum=self.corrections_sum + other.corrections_sum,
            correction_max=max(self.correction_max, other.correction_max),
            status_counts=counts,
            solve_us=self.solve_us + other.solve_us,
        )

    def metrics(self) -> dict[str, float]:
        """Namespaced scalars: shield/intervention_rate, shield/correction_mean (per intervention), ...,
        shield/status_<label> per `ShieldStatus`."""
        n = max(self.steps, 1)
        solves = np.asarray(self.solve_us) if self.solve_us else np.zeros(1)
        out = {
            "shield/steps": float(self.steps),
            "shield/intervention_rate": self.interventions / n,
            "shield/correction_mean": self.corrections_sum / max(self.interventions, 1),
            "shield/correction_max": self.correction_max,
            "shield/solve_us_p50": float(np.percentile(solves, 50)),
            "shield/solve_us_p99": float(np.percentile(solves, 99)),
            "shield/solve_us_max": float(np.max(solves)),
        }
        for status, count in self.status_counts.items():
            out[f"shield/status_{status}"] = float(count)
        return out


@nb.njit(cache=True)
def tally_rows(
    slots: NDArray[np.int64],
    codes: NDArray[np.int64],
    corrections: NDArray[np.float64],
    counts: NDArray[np.int64],
    corrections_sum: NDArray[np.float64],
    correction_max: NDArray[np.float64],
) -> int:
    """Count each shielded row's decision (slots[r] >= 0) in its row of the telemetry arrays: counts [k, statuses]
    by status, corrections_sum [k] and correction_max [k]. Returns how many were not INACTIVE (each has a solve
    time). One compiled call per step, in place of a handful of fancy-indexed numpy updates."""
    solved = 0
    for r in range(slots.shape[0]):
        if slots[r] < 0:
            continue
        code = codes[r]
        counts[r, code] += 1
        corrections_sum[r] += corrections[r]  # 0 where the shield left the action alone
        if corrections[r] > correction_max[r]:
            correction_max[r] = corrections[r]
        solved += code != _INACTIVE_CODE
    return solved


class BatchTally:
    """The telemetry of `rows` environments' shield decisions, one row each, kept in arrays that one compiled call
    per step updates (`add`); `take` gives a `ShieldTelemetry`, the rows' merged in row order, as the rows' own
    telemetries merged would be."""

    def __init__(self, rows: int) -> None:
        self.rows = rows
        self.counts = np.zeros((rows, len(ShieldStatus)), dtype=np.int64)
        self.corrections_sum = np.zeros(rows)
        self.correction_max = np.zeros(rows)
        self._solves: list[tuple[float, int]] = []  # per step: (each solve's time in µs, how many rows solved)

    def add(
        self,
        slots: NDArray[np.int64],
        statuses: NDArray[np.int64],
        corrections: NDArray[np.float64],
        solve_us: float | NDArray[np.float64],
    ) -> None:
        """One step's decisions: row r was shielded when slots[r] >= 0, with statuses[r] (`ShieldStatus` values)
        and corrections[r]. solve_us: each row's solve time (µs; 0: none), or one time that each row not INACTIVE
        took (a compiled batch's, shared)."""
        solved = tally_rows(slots, statuses, corrections, self.counts, self.corrections_sum, self.correction_max)
        if isinstance(solve_us, np.ndarray):
            self._solves.extend((float(us), 1) for us in solve_us[solve_us > 0])
        else:
            self.add_solves(solve_us, solved)

    @property
    def arrays(self) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        """(counts, corrections_sum, correction_max): what `tally_rows` updates (a compiled caller's)."""
        return self.counts, self.corrections_sum, self.correction_max

    def add_solves(self, solve_us: float, solved: int) -> None:
        """`add`'s solve times for a step whose rows a compiled caller has already counted (`tally_rows`):
        `solved` rows (tally_rows's count) each took `solve_us`."""
        if solved and solve_us > 0:
            self._solves.append((solve_us, solved))

    def take(self) -> ShieldTelemetry:
        """The telemetry since the last call (and start counting again)."""
        merged: ShieldTelemetry | None = None
        for r in range(self.rows):
            counts = self.counts[r].tolist()
            part = ShieldTelemetry(
                steps=sum(counts),
                corrections_sum=float(self.corrections_sum[r]),
                correction_max=float(self.correction_max[r]),
                status_counts={s.label: c for s, c in zip(ShieldStatus, counts, strict=True)},
            )
            merged = part if merged is None else merged.merge(part)
        assert merged is not None
        merged.solve_us = [us for us, n in self._solves for _ in range(n)]
        self.counts[:] = 0
        self.corrections_sum[:] = 0.0
        self.correction_max[:] = 0.0
        self._solves = []
        return merged
