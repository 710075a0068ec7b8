"""Running a sweep's trials with Ray Tune: one `Tuner` over the trials not yet finished.

Each trial's resources are one placement group: a bundle for its learner (`learner_cpus`, empty by default)
and one per rollout worker. Tune starts a trial only when its whole group fits, so on 2 cores trials queue
instead of oversubscribing, and on a cluster they spread over the nodes. The trial's rollout workers land in
its group because Tune schedules the trainable with `placement_group_capture_child_tasks`.

Tune's own storage goes to SWEEP_DIR/tune/ (never ~/ray_results). A crashed trial is retried
(`FailureConfig`); the trial resumes from its run directory, so Tune's checkpoints are not needed. On a
cluster of several machines SWEEP_DIR must be on a file system every node mounts: trials write there.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from service.config import ConfigError
from service.sweep.index import FAILED, FINISHED, INDEX_FILE, PENDING, TrialStatus, write_index
from service.sweep.spec import SweepSpec, Trial
from service.sweep.trial import final_result, run_state

TRIALS_DIR, LOGS_DIR, TUNE_DIR = "trials", "logs", "tune"


def trial_statuses(trials: Sequence[Trial], sweep_dir: Path) -> list[TrialStatus]:
    """Each trial's status read from its run directory (what a resumed sweep starts from)."""
    from service.sweep.evaluate import read_evaluation

    statuses = []
    for trial in trials:
        s = TrialStatus(trial, sweep_dir / TRIALS_DIR / trial.id)
        state = run_state(s.run_dir)
        s.iterations_done = state.iterations_done
        if state.last_row is not None:
            s.train_success = float(state.last_row["rollout/success_rate"])
            s.train_violations = float(state.last_row["rollout/violations_per_episode"])
        if state.finished:
            evaluation = read_evaluation(s.run_dir)
            assert evaluation is not None
            result = final_result(evaluation)
            s.status = FINISHED
            s.eval_success = result["eval/success_rate"]
            s.eval_violations_eq1 = result["eval/violations_eq1"]
            s.eval_violations_authors = result["eval/violations_authors"]
        else:
            s.status = PENDING
        statuses.append(s)
    return statuses


def bundles(trial: Trial, learner_cpus: float) -> list[dict[str, float]]:
    """The trial's placement group: the learner's bundle first (the trainable runs there), then the workers'."""
    r = trial.config.rollout
    return [{"CPU": learner_cpus}] + [{"CPU": r.worker_cpus} for _ in range(r.num_workers)]


def check_fits(trials: Sequence[Trial], spec: SweepSpec) -> None:
    """Refuse a trial that no node could hold (it would wait for ever), naming what to lower."""
    import ray

    cpus = ray.cluster_resources().get("CPU", 0.0)
    for trial in trials:
        need = spec.learner_cpus + trial.cpus
        if need > cpus + 1e-9:
            r = trial.config.rollout
            raise ConfigError(
                f"trial {trial.id} needs {need:g} CPUs ({r.num_workers} rollout workers x {r.worker_cpus:g} + "
                f"learner_cpus {spec.learner_cpus:g}) but the cluster has {cpus:g}: lower rollout.num_workers "
                "(--set rollout.num_workers=...) or the sweep's learner_cpus, or add nodes"
            )


def _prepare_demos(trials: Sequence[Trial]) -> None:
    """Generate each distinct set of expert demonstrations once, here, so that trials only read the cache
    (two trials generating the same file at once could read each other's half-written one)."""
    from service.demos.cache import resolve_demos

    seen = set()
    for trial in trials:
        c = trial.config
        key = (c.demos.source, c.demos.episodes, c.demos.seed)
        if c.bc.enabled and key not in seen:
            seen.add(key)
            resolve_demos(c)


def payload(trial: Trial, sweep_dir: Path, spec: SweepSpec) -> dict[str, Any]:
    """What a trial's process needs (Tune's param space holds it): paths, the resolved config, settings."""
    from service.demos.cache import cache_dir

    return {
        "id": trial.id,
        "run_dir": str(sweep_dir / TRIALS_DIR / trial.id),
        "log": str(sweep_dir / LOGS_DIR / f"{trial.id}.log"),
        "config": trial.config.model_dump(mode="json"),
        "eval_episodes": spec.eval_episodes,
        "extra_evals": {name: list(overrides) for name, overrides in spec.extra_evals.items()},
        "threads": max(1, round(spec.learner_cpus + trial.cpus)),
        "demo_cache": str(cache_dir().resolve()),
    }


def run_sweep(
    spec: SweepSpec,
    trials: Sequence[Trial],
    sweep_dir: Path,
    *,
    address: str | None = None,
    num_cpus: int | None = None,
    progress: bool = True,
) -> list[TrialStatus]:
    """Run every unfinished trial of the sweep into `sweep_dir` (absolute); return each trial's final status."""
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # our progress view replaces Tune's tables
    from ray import tune

    from service.rollout import cluster
    from service.sweep.progress import SweepProgress
    from service.sweep.trial import run_trial

    sweep_dir = sweep_dir.resolve()
    statuses = trial_statuses(trials, sweep_dir)
    pending = [s.trial for s in statuses if s.status != FINISHED]
    if not pending:
        write_index(sweep_dir / INDEX_FILE, statuses)
        return statuses
    cluster.connect(address, num_cpus=num_cpus)
    check_fits(pending, spec)
    _prepare_demos(pending)

    learner_cpus = spec.learner_cpus
    by_id = {t.id: t for t in pending}

    def resources(param: dict[str, Any]) -> tune.PlacementGroupFactory:
        return tune.PlacementGroupFactory(bundles(by_id[param["trial"]["id"]], learner_cpus))

    tune_dir = sweep_dir / TUNE_DIR
    attempt = 1 + sum(1 for p in tune_dir.glob("run-*")) if tune_dir.is_dir() else 1
    view = SweepProgress(spec.name, statuses, sweep_dir / INDEX_FILE, spec.max_failures, bar=progress)
    tuner = tune.Tuner(
        tune.with_resources(run_trial, resources),
        param_space={"trial": tune.grid_search([payload(t, sweep_dir, spec) for t in pending])},
        tune_config=tune.TuneConfig(
            max_concurrent_trials=spec.max_concurrent_trials or None,
            trial_name_creator=lambda t: t.config["trial"]["id"],
            trial_dirname_creator=lambda t: t.config["trial"]["id"],
            reuse_actors=False,
        ),
        run_config=tune.RunConfig(
            name=f"run-{attempt}",
            storage_path=str(tune_dir),
            failure_config=tune.FailureConfig(max_failures=spec.max_failures),
            callbacks=[view],
            verbose=0,
        ),
    )
    try:
        tuner.fit()
    finally:
        view.close()
    # Tune's view and the run directories agree unless a trial stopped between the two: the directories win.
    final = trial_statuses(trials, sweep_dir)
    for s, seen in zip(final, statuses, strict=True):
        s.failures = seen.failures
        if s.status != FINISHED and seen.status == FAILED:
            s.status = FAILED
    write_index(sweep_dir / INDEX_FILE, final)
    return final
