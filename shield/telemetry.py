"""Per-iteration shield telemetry: intervention rate, corrections, status counts and solve times.

Mergeable across roll-out workers: each worker keeps a `ShieldTelemetry`, the driver `merge`s them and logs
`metrics()`. Solve times are kept as raw samples (one float per solve; an iteration is ~40,000 steps, so at
most a few hundred kB), because percentiles of merged percentiles are wrong.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shield.projection import Projection
from shield.status import ShieldStatus

_INACTIVE = ShieldStatus.INACTIVE.label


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
