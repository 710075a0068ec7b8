"""trials.csv: one row per trial of the sweep, rewritten (atomically) at every trial event.

Columns: trial id, each grid key, seed, status, iterations done and planned, the last training iteration's
success and violations, the evaluation's success and violations (both counts), and the run directory.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from service.sweep.spec import Trial, set_text

INDEX_FILE = "trials.csv"
#: A trial's status in the index.
PENDING, RUNNING, RETRYING, FINISHED, FAILED = "pending", "running", "retrying", "finished", "failed"


class TrialStatus:
    """What the index says of one trial; the sweep's progress view updates it."""

    def __init__(self, trial: Trial, run_dir: Path) -> None:
        self.trial = trial
        self.run_dir = run_dir
        self.status = PENDING
        self.iterations_done = 0
        self.train_success: float | None = None
        self.train_violations: float | None = None
        self.eval_success: float | None = None
        self.eval_violations_eq1: float | None = None
        self.eval_violations_authors: float | None = None
        self.failures = 0

    def row(self) -> dict[str, Any]:
        def num(v: float | None) -> str:
            return "" if v is None else f"{v:.6g}"

        return {
            "trial": self.trial.id,
            **{key: set_text(value) for key, value in self.trial.point},
            "seed": self.trial.seed,
            "status": self.status,
            "iterations_done": self.iterations_done,
            "iterations": self.trial.config.iterations,
            "train_success_rate": num(self.train_success),
            "train_violations_per_episode": num(self.train_violations),
            "eval_success_rate": num(self.eval_success),
            "eval_violations_eq1": num(self.eval_violations_eq1),
            "eval_violations_authors": num(self.eval_violations_authors),
            "failures": self.failures,
            "run_dir": str(self.run_dir),
        }


def write_index(path: Path, statuses: Sequence[TrialStatus]) -> None:
    rows = [s.row() for s in statuses]
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, restval="")
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


def read_index(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))
