"""The training driver: behaviour cloning, then CPO / TRPO / TRPO-RP iterations on the Ray rollout service.

One iteration: broadcast the policy, collect exactly N episodes (seeded by (seed, iteration, index)), one
learner update, one metrics row. Every `checkpoint_every` iterations the learner's whole state is written, so
an interrupted run resumed with `dexsafe train --resume RUN_DIR` ends with the same metrics as an
uninterrupted one.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from learner.batch import Batch
from learner.learner import Learner
from service.config import ConfigError, RunConfig
from service.demos import save_demos
from service.demos.cache import resolve_demos
from service.rollout.pool import RolloutPool
from service.task import ACT_DIM, OBS_DIM
from service.training import runs
from service.training.metrics import MetricsLog, nodes_line, rollout_metrics

#: What may change when resuming: the length of the run and how it is sampled, never what it learns.
RESUMABLE_OVERRIDES = ("iterations", "checkpoint_every", "eval_episodes", "rollout.")


def default_run_dir(config: RunConfig, root: Path = Path("runs")) -> Path:
    return root / f"{config.name}-{datetime.now().strftime('%Y%m%d-%H%M%S')}"


class TrainResult(NamedTuple):
    run_dir: Path
    iterations: int
    final_row: dict[str, Any]


class Start(NamedTuple):
    """Where the iterations start: the learner (cloned, or restored from the last checkpoint), the
    iterations already done and the environment steps trained on so far."""

    learner: Learner
    completed: int
    samples: int


def check_resume_overrides(overrides: Sequence[str]) -> None:
    for item in overrides:
        key = item.partition("=")[0].strip()
        if not any(key == k or (k.endswith(".") and key.startswith(k)) for k in RESUMABLE_OVERRIDES):
            raise ConfigError(
                f"--set {key} cannot change on resume (it would change what the run learns); allowed: "
                "iterations, checkpoint_every, eval_episodes, rollout.*"
            )


def train(
    config: RunConfig,
    run_dir: Path | None = None,
    *,
    demos: tuple[np.ndarray, np.ndarray] | None = None,
    resume: bool = False,
    address: str | None = None,
    num_cpus: int | None = None,
    progress: bool = True,
    on_iteration: Callable[[int, dict[str, Any]], None] | None = None,
    pool: RolloutPool | None = None,
) -> TrainResult:
    """Train `config` into `run_dir` (or resume the run there); return where it went and its last metrics.

    `demos` = (observations [N, 39], actions [N, 30]) for behaviour cloning before the first iteration;
    by default they come from `config.demos` (the scripted expert's, generated once and cached).
    `on_iteration(i, row)` is called after each iteration's row is logged (tests use it to interrupt a run).
    `pool`: roll out on these running workers, and leave them running (a sweep evaluates on them next).
    """
    from service.rollout import cluster

    run_dir = Path(run_dir) if run_dir is not None else default_run_dir(config)
    start = resume_run(config, run_dir) if resume else start_run(config, run_dir, demos)
    metrics = MetricsLog(run_dir, completed=start.completed)
    own_pool = pool is None
    if start.completed < config.iterations and pool is None:
        cluster.connect(address, num_cpus=num_cpus)
        pool = RolloutPool(config)
    try:
        row = run_iterations(config, run_dir, start, pool, metrics, progress=progress, on_iteration=on_iteration)
    except KeyboardInterrupt:
        print(f"\ndexsafe: interrupted; continue with: dexsafe train --resume {run_dir}", flush=True)
        raise
    finally:
        metrics.close()
        if own_pool and pool is not None:
            pool.shutdown()
    finish_run(config, run_dir, start.learner)
    return TrainResult(run_dir, config.iterations, row)


def start_run(config: RunConfig, run_dir: Path, demos: tuple[np.ndarray, np.ndarray] | None = None) -> Start:
    """A new run in the new or empty `run_dir`: its config written, behaviour cloning done, checkpoint 0."""
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"--run-dir {run_dir} is a file: choose a new or empty directory")
    if run_dir.exists() and any(run_dir.iterdir()):
        raise ConfigError(
            f"run directory {run_dir} exists and is not empty: resume it with --resume or choose another --run-dir"
        )
    demo_set = None
    if config.bc.enabled and demos is None:
        # Before the run directory exists: a missing or unreadable demo file stops here, leaving nothing.
        demo_set = resolve_demos(config)
    run_dir.mkdir(parents=True, exist_ok=True)
    runs.write_config(run_dir, config)
    _announce(config, run_dir)
    learner = Learner(OBS_DIM, ACT_DIM, config.learner, seed=config.seed)
    if config.bc.enabled:
        if demo_set is not None:
            save_demos(run_dir / "demos.npz", demo_set)  # the run keeps what it was cloned from
            demos = demo_set.flat()
        assert demos is not None
        obs, actions = demos
        bc = learner.behaviour_clone(obs, actions, config.bc)
        print(
            f"dexsafe: behaviour cloning on {len(obs)} demo steps: MSE {bc.epoch_losses[0]:.4f} -> "
            f"{bc.epoch_losses[-1]:.4f} in {bc.seconds:.1f} s",
            flush=True,
        )
    _checkpoint(run_dir, learner, 0, 0, config)
    return Start(learner, 0, 0)


def resume_run(config: RunConfig, run_dir: Path) -> Start:
    """The run in `run_dir` as its last checkpoint left it; ConfigError if its config changed what it learns."""
    completed, ckpt = runs.latest_checkpoint(run_dir)
    try:
        arrays, learner_meta, trainer_state = runs.load_checkpoint(ckpt)
    except runs.CheckpointError as e:
        earlier = [p.name for _, p in runs.list_checkpoints(run_dir)[:-1]]
        hint = f"; move it away to resume from {earlier[-1]}" if earlier else ""
        raise runs.CheckpointError(f"{e}{hint}") from None
    _announce(config, run_dir)
    learner = Learner(OBS_DIM, ACT_DIM, config.learner, seed=config.seed)
    learner.load_state_dict(arrays, learner_meta)
    if not _digest_matches(trainer_state.get("config_digest"), config):
        raise ConfigError(
            f"{run_dir / runs.CONFIG_FILE} no longer matches the run's checkpoints (was it "
            "edited?): only iterations, checkpoint_every, eval_episodes and rollout.* may change"
        )
    print(f"dexsafe: resuming with {completed} of {config.iterations} iterations done, from {ckpt.name}", flush=True)
    return Start(learner, completed, int(trainer_state["samples"]))


def _announce(config: RunConfig, run_dir: Path) -> None:
    print(
        f"dexsafe: run {run_dir} | {config.learner.algorithm} r={config.constraint.radius} "
        f"limit={config.learner.cost_limit} shield={'on' if config.shield.enabled else 'off'} | "
        f"resolved config in {run_dir / runs.CONFIG_FILE}",
        flush=True,
    )


def run_iterations(
    config: RunConfig,
    run_dir: Path,
    start: Start,
    pool: RolloutPool | None,
    metrics: MetricsLog,
    *,
    progress: bool = True,
    on_iteration: Callable[[int, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Iterations `start.completed`..`config.iterations - 1` on `pool`: roll out, update, log a row, checkpoint
    every `checkpoint_every`; returns the last row (empty if there was nothing left to do)."""
    from tqdm import tqdm

    learner, samples = start.learner, start.samples
    row: dict[str, Any] = {}
    bar = tqdm(
        total=config.iterations,
        initial=start.completed,
        desc=config.name,
        unit="it",
        disable=not progress,
        dynamic_ncols=True,
    )
    try:
        for i in range(start.completed, config.iterations):
            assert pool is not None
            t0 = time.perf_counter()
            result = pool.run_iteration(learner.numpy_params(), i)
            t_sample = time.perf_counter() - t0
            batch = Batch.from_episodes([r.episode for r in result.records])
            update = learner.update(batch)
            t_learn = time.perf_counter() - t0 - t_sample
            samples += batch.num_steps
            row = {
                "iteration": i,
                "samples": samples,
                **rollout_metrics(result, config),
                **update.to_log_dict(),
                "time/sampling": t_sample,
                "time/physics": result.physics_seconds,
                "time/learner": t_learn,
                "time/iteration": t_sample + t_learn,
            }
            metrics.write(row)
            summary = _summary(row, config)
            bar.update(1)
            bar.set_postfix_str(summary)
            if not progress:  # logs (a Ray job, a file) get one plain line per iteration instead of a bar
                print(f"{config.name} iteration {i + 1}/{config.iterations} | {summary}", flush=True)
            if len(result.episodes_per_node) > 1 or result.nodes_lost:
                tqdm.write(f"{config.name} iteration {i + 1}: {nodes_line(result)}")
            if (i + 1) % config.checkpoint_every == 0 or i + 1 == config.iterations:
                _checkpoint(run_dir, learner, i + 1, samples, config)
            if on_iteration is not None:
                on_iteration(i, row)
    finally:
        bar.close()
    return row


def _summary(row: dict[str, Any], config: RunConfig) -> str:
    """One iteration in a line: the headline numbers and its time."""
    rate = row.get("shield/intervention_rate")
    # The limit bounds the learner's cost: Eq. 1's, or (shield.learner_cost=intervention) c per shield intervention.
    on_interventions = config.shield.enabled and config.shield.learner_cost == "intervention"
    cost = (
        f"interventions' cost {row['cpo/j_c']:.3f}"
        if on_interventions
        else f"cost {row['rollout/cost_per_episode']:.3f}"
    )
    return (
        f"samples {row['samples']:,} | success {row['rollout/success_rate']:.0f}% | "
        f"viol/ep {row['rollout/violations_per_episode']:.1f} | {cost}"
        f"/{config.learner.cost_limit:g} | {'' if rate is None else f'shield {100 * rate:.0f}% | '}"
        f"{row['time/iteration']:.1f} s/it"
    )


def finish_run(config: RunConfig, run_dir: Path, learner: Learner) -> None:
    """The final policy (safetensors + its JSON header), next to the checkpoints."""
    meta = learner.policy_metadata() | {
        "run": config.name,
        "seed": config.seed,
        "constraint": config.constraint.model_dump(mode="json"),
        "shield": config.shield.model_dump(mode="json"),
    }
    runs.save_final_policy(run_dir, learner.numpy_params(), meta)
    print(
        f"dexsafe: done: policy in {run_dir / runs.POLICY_FILE}; evaluate with: dexsafe eval {run_dir}",
        flush=True,
    )


def _config_digest_for_resume(
    config: RunConfig,
    *,
    inert_kept: bool = False,
    name_kept: bool = False,
    inert_rules: tuple[tuple[str, str, str], ...] = runs.ACTS_ONLY_WITH,
) -> str:
    """A digest of what the run learns: everything except its name, length and sampling settings and settings that
    do not act (`inert_rules`, today's `runs.ACTS_ONLY_WITH`). Checkpoints written before commit e9d1f2a kept those
    (`inert_kept`), and before the name was left out (2026-12-24) they kept the name (`name_kept`): a run renamed,
    e.g. a probe that becomes a sweep's trial, is the same run. Until 2026-12-25 the inert settings were fewer
    (`runs.ACTS_ONLY_WITH_UNTIL_2026_12_25`)."""
    exclude = {"iterations", "checkpoint_every", "eval_episodes", "rollout"} | (set() if name_kept else {"name"})
    learned = config.model_dump(mode="json", exclude=exclude)
    # A setting added later counts only away from the value older runs implied: they still resume.
    for section, key, implied in runs.ADDED_LATER:
        if learned[section][key] == implied:
            del learned[section][key]
    if not inert_kept:
        learned = runs.without_inert(learned, inert_rules)
    return hashlib.sha256(repr(sorted(learned.items())).encode()).hexdigest()[:16]


def _digest_matches(digest: object, config: RunConfig) -> bool:
    """Whether a checkpoint's digest is `config`'s, by today's rule or one it may have been written under."""
    return digest in {
        _config_digest_for_resume(config, name_kept=name_kept, inert_rules=rules)
        for name_kept in (False, True)
        for rules in (runs.ACTS_ONLY_WITH, runs.ACTS_ONLY_WITH_UNTIL_2026_12_25)
    } | {_config_digest_for_resume(config, inert_kept=True, name_kept=True)}


def _checkpoint(run_dir: Path, learner: Learner, completed: int, samples: int, config: RunConfig) -> None:
    arrays, meta = learner.state_dict()
    runs.save_checkpoint(
        run_dir,
        completed,
        arrays,
        meta,
        {"iteration": completed, "samples": samples, "config_digest": _config_digest_for_resume(config)},
    )
