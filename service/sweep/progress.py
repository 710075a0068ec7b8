"""The sweep's progress view, as a Ray Tune callback in the driver: one line per trial start, finish, failure
and retry, an overall bar of iterations done (a plain line every 10 % when there is no terminal, as in a Ray
job's log), and trials.csv rewritten at each of those events."""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ray.tune import Callback

from service.sweep.index import FAILED, FINISHED, RETRYING, RUNNING, TrialStatus, write_index


class SweepProgress(Callback):
    def __init__(
        self, name: str, statuses: Sequence[TrialStatus], index_path: Path, max_failures: int, bar: bool
    ) -> None:
        from tqdm import tqdm

        self.name = name
        self.statuses = {s.trial.id: s for s in statuses}
        self.index_path = index_path
        self.max_failures = max_failures
        self.total = sum(s.trial.config.iterations for s in statuses)
        self._started: dict[str, float] = {}
        self._tenth = self._done() * 10 // max(1, self.total)
        self.bar = tqdm(
            total=self.total,
            initial=self._done(),
            desc=f"sweep {name}",
            unit="it",
            disable=not bar,
            dynamic_ncols=True,
            file=sys.stderr,
        )
        write_index(index_path, list(self.statuses.values()))

    def _done(self) -> int:
        return sum(s.iterations_done for s in self.statuses.values())

    def _status(self, trial: Any) -> TrialStatus:
        return self.statuses[trial.config["trial"]["id"]]

    def _line(self, text: str) -> None:
        self.bar.write(f"dexsafe sweep: {text}", file=sys.stdout)
        sys.stdout.flush()

    def _update(self) -> None:
        done = self._done()
        self.bar.n = done
        self.bar.refresh()
        tenth = done * 10 // max(1, self.total)
        if self.bar.disable and tenth > self._tenth:
            self._line(f"{done}/{self.total} iterations ({100 * done / max(1, self.total):.0f} %)")
        self._tenth = tenth
        write_index(self.index_path, list(self.statuses.values()))

    def _counts(self) -> str:
        states = [s.status for s in self.statuses.values()]
        return f"{states.count(FINISHED)}/{len(states)} finished, {states.count(RUNNING)} running"

    # -- Tune's hooks --------------------------------------------------------------------------------------
    def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        s = self._status(trial)
        s.status = RUNNING
        self._started[s.trial.id] = time.monotonic()
        c = s.trial.config
        where = f"from iteration {s.iterations_done}" if s.iterations_done else "from the start"
        self._line(
            f"trial {s.trial.id} started {where} ({c.learner.algorithm}, r={c.constraint.radius:g}, "
            f"{c.iterations} iterations) | {self._counts()}"
        )
        self._update()

    def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info: Any) -> None:
        s = self._status(trial)
        if "sweep/iterations_done" in result:
            s.iterations_done = int(result["sweep/iterations_done"])
        if "rollout/success_rate" in result:
            s.train_success = result["rollout/success_rate"]
            s.train_violations = result["rollout/violations_per_episode"]
        if result.get("sweep/finished"):
            s.iterations_done = s.trial.config.iterations
            s.eval_success = result["eval/success_rate"]
            s.eval_violations_eq1 = result["eval/violations_eq1"]
            s.eval_violations_authors = result["eval/violations_authors"]
        self._update()

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        s = self._status(trial)
        s.status = FINISHED
        minutes = (time.monotonic() - self._started.get(s.trial.id, time.monotonic())) / 60
        numbers = (
            f"eval success {s.eval_success:.1f} %, violations/ep {s.eval_violations_eq1:.2f} (Eq. 1) / "
            f"{s.eval_violations_authors:.2f} (authors')"
            if s.eval_success is not None and s.eval_violations_eq1 is not None
            else "no evaluation reported"
        )
        self._line(f"trial {s.trial.id} finished in {minutes:.1f} min: {numbers} | {self._counts()}")
        self._update()

    def on_trial_recover(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        s = self._status(trial)
        s.status = RETRYING
        s.failures += 1
        self._line(
            f"trial {s.trial.id} failed (retry {s.failures} of {self.max_failures}): {_error(trial)}; "
            "retrying from its last checkpoint"
        )
        self._update()

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        s = self._status(trial)
        s.status = FAILED
        s.failures += 1
        self._line(f"trial {s.trial.id} FAILED for good: {_error(trial)} | {self._counts()}")
        self._update()

    def close(self) -> None:
        self.bar.close()


def _error(trial: Any) -> str:
    """The last line of the trial's error (Tune keeps the traceback in its error file)."""
    try:
        text = Path(trial.error_file).read_text() if trial.error_file else ""
    except OSError:
        text = ""
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    return lines[-1][:200] if lines else "unknown error (see the trial's log)"
