"""`dexsafe sweep --status DIR...`: where detached sweeps stand, read from their files alone.

A sweep started with `setsid nohup ... &` (or by `deploy/reproduce.sh run`) has no terminal. Its trials.csv is rewritten
only at trial events, so it lags behind the training. This view reads every trial's own files instead. Nothing here
imports Ray or MuJoCo, and nothing is written, so it is safe beside a running sweep:
- its metrics.csv, one row per iteration done (each with `time/iteration`, seconds);
- its evaluation.json, written last, which marks the trial finished.

Only a sweep whose driver is alive runs anything. The driver's liveness is read from Ray Tune's experiment state, which
the driver rewrites every few seconds (`SWEEP_DIR/tune/run-N/experiment_state-*.json`); a sweep without one (copied or
cloned from published results, which leave Tune's state out) has no driver either, however new its files' times.

While the driver is alive, a trial is *running* while its metrics.csv changes, and *stopped* once the file is older than
`STALE_ITERATIONS` iterations at the trial's own pace (at least `MIN_STALE_S`). A trial at its planned iterations
without evaluation.json is *evaluating* (or waiting for a worker to), unless Tune's state names it as pending (a trial
trained elsewhere and adopted, waiting its turn): then it is *trained*. The evaluation writes nothing until it is done,
hence the driver's state. With no live driver, an unfinished trial is *stopped* and a trained one *trained* (the sweep
continues or evaluates them when resumed).

The time still to go is each unfinished trial's remaining iterations at its recent pace (the median of its last
`PACE_ROWS` iterations). A pending trial takes its sweep's median pace, or that of all the given sweeps. Evaluations are
not counted.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from service.config import ConfigError
from service.sweep.index import FAILED, FINISHED, INDEX_FILE, PENDING, RUNNING, read_index
from service.training.metrics import read_metrics
from service.training.runs import METRICS_FILE

EVALUATION_FILE = "evaluation.json"  # service.sweep.evaluate's, not imported: that module pulls in the rollouts
PACE_ROWS = 20
STALE_ITERATIONS = 5
MIN_STALE_S = 300.0
STOPPED, EVALUATING, TRAINED = "stopped", "evaluating", "trained"


@dataclass(frozen=True)
class TrialProgress:
    sweep: str
    trial: str
    state: str  # pending, running, evaluating, stopped, trained, failed or finished
    done: int
    planned: int
    pace_s: float | None  # seconds per iteration, the median of the last PACE_ROWS (None: no iteration yet)
    idle_s: float | None  # seconds since metrics.csv last changed
    success: float | None  # the last iteration's training success, %

    @property
    def left(self) -> int:
        return 0 if self.state == FINISHED else max(0, self.planned - self.done)


def _float(text: str | None) -> float | None:
    try:
        value = float(text) if text not in (None, "") else None
    except ValueError:
        return None
    return value if value is not None and math.isfinite(value) else None


def _metrics(run_dir: Path) -> list[dict[str, str]]:
    if not (run_dir / METRICS_FILE).is_file():
        return []
    # A row being appended as we read may be cut short (its missing fields read as None); blank lines are skipped.
    return [r for r in read_metrics(run_dir) if _float(r.get("iteration")) is not None]


def _run_dir(sweep_dir: Path, row: dict[str, str]) -> Path:
    """The trial's directory: where the index says, or, for a sweep copied elsewhere, its place under trials/."""
    recorded = Path(row.get("run_dir") or "")
    if row.get("run_dir") and recorded.is_dir():
        return recorded
    return sweep_dir / "trials" / row["trial"]


def _newest_experiment_state(sweep_dir: Path) -> Path | None:
    """The Tune experiment state the sweep's driver wrote last (None: it never ran one)."""
    states = list(sweep_dir.glob("tune/run-*/experiment_state-*.json"))
    return max(states, key=lambda p: p.stat().st_mtime) if states else None


def driver_idle_s(sweep_dir: Path, now: float) -> float | None:
    """Seconds since the sweep's Tune driver last wrote its experiment state (None: it never ran one)."""
    newest = _newest_experiment_state(sweep_dir)
    return now - newest.stat().st_mtime if newest is not None else None


def tune_statuses(sweep_dir: Path) -> dict[str, str]:
    """Each trial's status in the sweep's newest Tune experiment state (`RUNNING`, `PENDING`, `TERMINATED`, ...), by
    trial id (Tune's `custom_dirname`, which the sweep sets to it). A format Tune owns: anything unreadable is {}."""
    newest = _newest_experiment_state(sweep_dir)
    if newest is None:
        return {}
    try:
        data = json.loads(newest.read_text())
        trials = (json.loads(entry[0]) for entry in data["trial_data"])
        return {str(t["custom_dirname"]): str(t["status"]) for t in trials}
    except (OSError, ValueError, KeyError, TypeError, IndexError):
        return {}


def trial_progress(
    sweep_dir: Path, row: dict[str, str], now: float, driver_alive: bool = False, tune_status: str | None = None
) -> TrialProgress:
    run_dir = _run_dir(sweep_dir, row)
    rows = _metrics(run_dir)
    planned = int(row.get("iterations") or 0)
    paces = [p for p in (_float(r.get("time/iteration")) for r in rows[-PACE_ROWS:]) if p is not None]
    pace = statistics.median(paces) if paces else None
    idle = now - (run_dir / METRICS_FILE).stat().st_mtime if rows else None
    success = _float(rows[-1].get("rollout/success_rate")) if rows else None
    if (run_dir / EVALUATION_FILE).is_file():
        state = FINISHED
    elif not rows:
        state = FAILED if row.get("status") == FAILED else PENDING
    else:
        assert idle is not None
        fresh = driver_alive and idle <= max(MIN_STALE_S, STALE_ITERATIONS * (pace or 0.0))
        trained = len(rows) >= planned
        if fresh and not trained:
            state = RUNNING
        elif row.get("status") == FAILED and not fresh:
            state = FAILED
        elif trained and driver_alive:
            # Evaluating, unless Tune says the trial has not started yet.
            state = EVALUATING if tune_status in (None, "RUNNING") else TRAINED
        else:
            state = TRAINED if trained else STOPPED
    return TrialProgress(str(sweep_dir.name), row["trial"], state, len(rows), planned, pace, idle, success)


def sweep_dirs(paths: Iterable[str | Path]) -> list[Path]:
    """Each path is a sweep directory (it has trials.csv), or a directory of them (e.g. reproduce.sh's SWEEPS_DIR)."""
    found: list[Path] = []
    for p in map(Path, paths):
        if (p / INDEX_FILE).is_file():
            found.append(p)
            continue
        inner = sorted(d for d in p.iterdir() if (d / INDEX_FILE).is_file()) if p.is_dir() else []
        if not inner:
            raise ConfigError(f"{p} is not a sweep directory (no {INDEX_FILE}) and holds none")
        found += inner
    return found


def driver_alive(sweep_dir: Path, now: float) -> bool:
    idle = driver_idle_s(sweep_dir, now)
    return idle is not None and idle <= MIN_STALE_S


def sweep_status(paths: Iterable[str | Path], now: float | None = None) -> list[TrialProgress]:
    now = time.time() if now is None else now
    out = []
    for d in sweep_dirs(paths):
        alive, statuses = driver_alive(d, now), tune_statuses(d)
        out += [trial_progress(d, row, now, alive, statuses.get(row["trial"])) for row in read_index(d / INDEX_FILE)]
    return out


def _duration(seconds: float) -> str:
    minutes = seconds / 60
    return f"{minutes:.0f} min" if minutes < 90 else f"{minutes / 60:.1f} h"


def _trials(n: int) -> str:
    return f"{n} trial" if n == 1 else f"{n} trials"


def seconds_to_go(progress: Sequence[TrialProgress]) -> tuple[float, int]:
    """The training time still to go at the recent pace, and how many unfinished trials had no pace to go by."""
    known = [p.pace_s for p in progress if p.pace_s is not None]
    overall = statistics.median(known) if known else None
    per_sweep = {
        s: statistics.median(v)
        for s in {p.sweep for p in progress}
        if (v := [p.pace_s for p in progress if p.sweep == s and p.pace_s is not None])
    }
    total, unknown = 0.0, 0
    for p in progress:
        if not p.left:
            continue
        pace = p.pace_s if p.pace_s is not None else per_sweep.get(p.sweep, overall)
        if pace is None:
            unknown += 1
        else:
            total += p.left * pace
    return total, unknown


def status_text(progress: Sequence[TrialProgress]) -> str:
    lines: list[str] = []
    width = max([len("trial"), *(len(p.trial) for p in progress)])
    for sweep in dict.fromkeys(p.sweep for p in progress):
        rows = [p for p in progress if p.sweep == sweep]
        finished = sum(p.state == FINISHED for p in rows)
        lines.append(f"sweep {sweep}: {finished}/{len(rows)} trials finished")
        lines.append(f"  {'trial':<{width}}  {'state':<10}  {'iterations':>10}  {'s/it':>6}  {'success':>7}  last row")
        for p in rows:
            pace = f"{p.pace_s:6.1f}" if p.pace_s is not None else f"{'':>6}"
            success = f"{p.success:6.1f}%" if p.success is not None else f"{'':>7}"
            ago = f"{_duration(p.idle_s)} ago" if p.idle_s is not None and p.state != FINISHED else ""
            lines.append(
                f"  {p.trial:<{width}}  {p.state:<10}  {f'{p.done}/{p.planned}':>10}  {pace}  {success}  {ago}"
            )
    total, unknown = seconds_to_go(progress)
    left = sum(p.left for p in progress)
    trials_left = sum(p.state != FINISHED for p in progress)
    summary = f"to go: {trials_left} of {len(progress)} trials, {left:,} iterations"
    if left:
        summary += f", about {_duration(total)} of training at their recent pace (evaluations not counted)"
        if unknown:
            summary += f"; {_trials(unknown)} with no pace yet {'is' if unknown == 1 else 'are'} not in that"
    lines.append(summary)
    stopped = [p for p in progress if p.state in (STOPPED, TRAINED, FAILED)]
    if stopped:
        names = sorted({p.sweep for p in stopped})
        lines.append(
            f"{_trials(len(stopped))} stopped, failed or not yet evaluated: `dexsafe sweep --resume DIR` continues "
            f"{'it' if len(stopped) == 1 else 'them'} from the last checkpoint ({', '.join(names)})"
        )
    return "\n".join(lines)


__all__ = [
    "EVALUATING",
    "FAILED",
    "FINISHED",
    "PENDING",
    "RUNNING",
    "STOPPED",
    "TRAINED",
    "TrialProgress",
    "seconds_to_go",
    "status_text",
    "sweep_dirs",
    "sweep_status",
    "trial_progress",
]
