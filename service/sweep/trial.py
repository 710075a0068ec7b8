"""One trial of a sweep, as a Ray Tune function trainable: `dexsafe train` in the trial's run directory, then
the evaluation. Its run directory is its state: a trial started again (Tune retrying a crash, or `dexsafe
sweep --resume` after the driver died) continues from its last checkpoint through `train(resume=True)`, the
exact resume, and a finished trial (evaluation.json written) only reports its results: one finished before the
sweep file had `extra_evals` is not evaluated again.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from service.config import build_config
from service.sweep.evaluate import EVALUATION_FILE, CountingRunner, evaluate_run, one_line, read_evaluation
from service.training import runs
from service.training.metrics import read_metrics


class RunState(NamedTuple):
    """What a run directory holds: iterations kept (its last checkpoint's), and whether it is evaluated."""

    iterations_done: int
    has_checkpoint: bool
    finished: bool
    last_row: dict[str, str] | None


def run_state(run_dir: Path) -> RunState:
    found = runs.list_checkpoints(run_dir) if run_dir.is_dir() else []
    finished = (run_dir / EVALUATION_FILE).is_file()
    done = found[-1][0] if found else 0
    last = None
    if (run_dir / runs.METRICS_FILE).is_file():
        rows = read_metrics(run_dir)
        if finished and not found:
            # A finished run published without its checkpoints (deploy/reproduce.sh publish): its metrics say
            # how far it went.
            done = len(rows)
        rows = [r for r in rows if int(r["iteration"]) < done]
        last = rows[-1] if rows else None
    return RunState(done, bool(found), finished, last)


def _numbers(row: dict[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in row.items() if isinstance(v, int | float) and math.isfinite(float(v))}


def final_result(evaluation: dict[str, Any]) -> dict[str, float]:
    """The numbers a finished trial reports last (and trials.csv shows)."""
    e = evaluation["evaluations"]["as_trained"]
    return {
        "eval/success_rate": e["success_rate"],
        "eval/violations_eq1": e["violations"]["eq1"]["per_episode"],
        "eval/violations_authors": e["violations"]["authors"]["per_episode"],
        "sweep/finished": 1.0,
    }


def run_trial(param: dict[str, Any]) -> None:
    """Tune's function trainable: `param["trial"]` is the payload `service.sweep.tune.payload` builds."""
    from ray import tune

    execute_trial(param["trial"], tune.report)


def execute_trial(payload: dict[str, Any], report: Callable[[dict[str, float]], None]) -> dict[str, Any]:
    """Train (or resume, or skip if finished) and evaluate one trial in its run directory, on the Ray instance
    this process is connected to; `report` gets each iteration's numbers, then the final ones. Returns the
    evaluation."""
    run_dir, log_path = Path(payload["run_dir"]), Path(payload["log"])
    config = build_config(payload["config"])
    os.environ["DEXSAFE_CACHE"] = payload["demo_cache"]  # the driver generated the demonstrations there

    state = run_state(run_dir)
    if state.finished:
        evaluation = read_evaluation(run_dir)
        assert evaluation is not None
        report(final_result(evaluation))
        return evaluation
    if run_dir.exists() and not state.has_checkpoint:
        # Stopped before its first checkpoint (behaviour cloning's): nothing to keep, start it afresh.
        shutil.rmtree(run_dir)

    def on_iteration(i: int, row: dict[str, Any]) -> None:
        report({**_numbers(row), "sweep/iterations_done": float(i + 1), "sweep/finished": 0.0})

    log_path.parent.mkdir(parents=True, exist_ok=True)
    import torch

    from service.figures.run import draw_training_curves
    from service.rollout.pool import RolloutPool
    from service.training.driver import train

    if config.learner.num_threads == 0:
        # The learner updates while the workers wait for the next iteration, so it may use their CPUs; fixed, so
        # that a resumed trial runs with the same threads, and the same round-off, as an uninterrupted one.
        torch.set_num_threads(payload["threads"])
    with log_path.open("a") as log, contextlib.redirect_stdout(log):
        # One pool of workers in the trial's placement group for the training and then the evaluation: workers
        # take seconds to start (imports, environments).
        pool = RolloutPool(config, runner=CountingRunner)
        try:
            train(config, run_dir, resume=state.has_checkpoint, progress=False, on_iteration=on_iteration, pool=pool)
            draw_training_curves(run_dir)
            extra = payload.get("extra_evals", {})  # name -> overrides: the sweep file's extra_evals
            evaluation = evaluate_run(config, run_dir, payload["eval_episodes"], pool, extra)
        finally:
            pool.shutdown()
        print(f"dexsafe: {one_line(evaluation)}", flush=True)
        for name in extra:
            print(f"dexsafe: {name}: {one_line(evaluation, name)}", flush=True)
    report(final_result(evaluation))
    return evaluation
