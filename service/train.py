"""The training driver: behaviour cloning, then CPO / TRPO / TRPO-RP iterations on the Ray rollout service.

One iteration: broadcast the policy, collect exactly N episodes (seeded by (seed, iteration, index)), one
learner update, one metrics row. Every `checkpoint_every` iterations the learner's whole state is written, so
an interrupted run resumed with `dexsafe train --resume RUN_DIR` ends with the same metrics as an
uninterrupted one.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from learner.batch import Batch
from learner.learner import Learner
from service import runs
from service.config import ConfigError, RunConfig
from service.demos import DemoSet, save_demos
from service.env import ACT_DIM, OBS_DIM
from service.pool import IterationResult, RolloutPool

log = logging.getLogger(__name__)

#: Bump when the scripted expert changes, so cached demonstrations of an older expert are not reused.
EXPERT_DEMOS_VERSION = 1

#: What may change when resuming: the length of the run and how it is sampled, never what it learns.
RESUMABLE_OVERRIDES = ("iterations", "checkpoint_every", "eval_episodes", "rollout.")


def default_run_dir(config: RunConfig, root: Path = Path("runs")) -> Path:
    return root / f"{config.name}-{datetime.now().strftime('%Y%m%d-%H%M%S')}"


def rollout_metrics(result: IterationResult, config: RunConfig) -> dict[str, float]:
    """The paper's per-iteration numbers from one iteration's episodes (namespaced `rollout/`)."""
    recs = result.records
    n = len(recs)
    constrained = sum(r.constrained_steps for r in recs)
    violating = sum(r.violating_steps for r in recs)
    out = {
        "rollout/success_rate": 100.0 * sum(r.success for r in recs) / n,
        "rollout/violations_per_episode": sum(r.violations for r in recs) / n,
        "rollout/violating_steps_per_episode": violating / n,
        "rollout/violating_fraction_of_constrained": violating / constrained if constrained else 0.0,
        "rollout/cost_per_episode": sum(r.cost for r in recs) / n,
        "rollout/cost_limit": config.learner.cost_limit,
        "rollout/return": sum(r.ret for r in recs) / n,
        "rollout/episodes": n,
        "rollout/steps_per_s": result.steps / result.seconds if result.seconds > 0 else math.nan,
        "rollout/worker_failures": result.worker_failures,
        "rollout/episodes_rerun": result.episodes_rerun,
        "rollout/nonfinite_actions": sum(r.nonfinite_actions for r in recs),
    }
    if result.shield is not None:
        out.update(result.shield.metrics())
    return out


class TrainResult(NamedTuple):
    run_dir: Path
    iterations: int
    final_row: dict[str, Any]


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
    from tqdm import tqdm

    from service import cluster

    run_dir = Path(run_dir) if run_dir is not None else default_run_dir(config)
    if resume:
        completed, ckpt = runs.latest_checkpoint(run_dir)
        try:
            arrays, learner_meta, trainer_state = runs.load_checkpoint(ckpt)
        except runs.CheckpointError as e:
            earlier = [p.name for _, p in runs.list_checkpoints(run_dir)[:-1]]
            hint = f"; move it away to resume from {earlier[-1]}" if earlier else ""
            raise runs.CheckpointError(f"{e}{hint}") from None
    else:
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
        completed = 0
    print(
        f"dexsafe: run {run_dir} | {config.learner.algorithm} r={config.constraint.radius} "
        f"limit={config.learner.cost_limit} shield={'on' if config.shield.enabled else 'off'} | "
        f"resolved config in {run_dir / runs.CONFIG_FILE}",
        flush=True,
    )

    learner = Learner(OBS_DIM, ACT_DIM, config.learner, seed=config.seed)
    samples = 0
    if resume:
        learner.load_state_dict(arrays, learner_meta)
        samples = int(trainer_state["samples"])
        if trainer_state.get("config_digest") != _config_digest_for_resume(config):
            raise ConfigError(
                f"{run_dir / runs.CONFIG_FILE} no longer matches the run's checkpoints (was it "
                "edited?): only iterations, checkpoint_every, eval_episodes and rollout.* may change"
            )
        print(f"dexsafe: resuming after iteration {completed} from {ckpt.name}", flush=True)
    else:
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
        _checkpoint(run_dir, learner, 0, samples, config)

    metrics = runs.MetricsLog(run_dir, completed=completed)
    own_pool = pool is None
    if completed < config.iterations and pool is None:
        cluster.connect(address, num_cpus=num_cpus)
        pool = RolloutPool(config)
    row: dict[str, Any] = {}
    bar = tqdm(
        total=config.iterations,
        initial=completed,
        desc=config.name,
        unit="it",
        disable=not progress,
        dynamic_ncols=True,
    )
    try:
        for i in range(completed, config.iterations):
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
                "time/learner": t_learn,
                "time/iteration": t_sample + t_learn,
            }
            metrics.write(row)
            rate = row.get("shield/intervention_rate")
            summary = (
                f"samples {samples:,} | success {row['rollout/success_rate']:.0f}% | "
                f"viol/ep {row['rollout/violations_per_episode']:.1f} | cost {row['rollout/cost_per_episode']:.3f}"
                f"/{config.learner.cost_limit:g} | {'' if rate is None else f'shield {100 * rate:.0f}% | '}"
                f"{t_sample + t_learn:.1f} s/it"
            )
            bar.update(1)
            bar.set_postfix_str(summary)
            if not progress:  # logs (a Ray job, a file) get one plain line per iteration instead of a bar
                print(f"{config.name} iteration {i + 1}/{config.iterations} | {summary}", flush=True)
            if (i + 1) % config.checkpoint_every == 0 or i + 1 == config.iterations:
                _checkpoint(run_dir, learner, i + 1, samples, config)
            if on_iteration is not None:
                on_iteration(i, row)
    except KeyboardInterrupt:
        print(f"\ndexsafe: interrupted; continue with: dexsafe train --resume {run_dir}", flush=True)
        raise
    finally:
        bar.close()
        metrics.close()
        if own_pool and pool is not None:
            pool.shutdown()

    meta = learner.policy_metadata() | {
        "run": config.name,
        "seed": config.seed,
        "constraint": config.constraint.model_dump(mode="json"),
        "shield": config.shield.model_dump(mode="json"),
    }
    runs.save_final_policy(run_dir, learner.numpy_params(), meta)
    if (run_dir / runs.METRICS_FILE).is_file():
        try:
            from service.plots import plot_training_curves

            plot_training_curves(run_dir)
        except Exception as e:  # a figure must never cost a finished run
            log.warning("could not draw training curves: %s", e)
    print(
        f"dexsafe: done: policy in {run_dir / runs.POLICY_FILE}; evaluate with: dexsafe eval {run_dir}",
        flush=True,
    )
    return TrainResult(run_dir, config.iterations, row)


def cache_dir() -> Path:
    """Where generated demonstrations are kept between runs: $DEXSAFE_CACHE, else ~/.cache/dexsafe."""
    return Path(os.environ.get("DEXSAFE_CACHE", Path.home() / ".cache" / "dexsafe"))


def resolve_demos(config: RunConfig) -> DemoSet:
    """The run's demonstrations: a file, or the scripted expert's (generated once, then read from the cache)."""
    from service.demos import generate_demos, load_demos

    source = config.demos.source
    if source != "expert":
        path = Path(source)
        if not path.is_file():
            raise ConfigError(f"demos.source = {source!r}: no such file (or use 'expert')")
        demos = load_demos(path)
        print(f"dexsafe: {len(demos)} demonstrations from {path}", flush=True)
    else:
        d = config.demos
        noise = f"-noise{d.action_noise:g}" if d.action_noise > 0 else ""
        cached = cache_dir() / f"expert-v{EXPERT_DEMOS_VERSION}-n{d.episodes}-s{d.seed}{noise}.npz"
        try:
            demos = load_demos(cached)
            print(f"dexsafe: {len(demos)} scripted-expert demonstrations from the cache {cached}", flush=True)
        except (OSError, ValueError):
            print(
                f"dexsafe: generating {config.demos.episodes} scripted-expert demonstrations (once; cached in "
                f"{cached.parent})",
                flush=True,
            )
            demos = generate_demos(d.episodes, d.seed, progress=True, action_noise=d.action_noise)
            cached.parent.mkdir(parents=True, exist_ok=True)
            save_demos(cached, demos)
    return demos


def _config_digest_for_resume(config: RunConfig) -> str:
    """A digest of what the run learns (everything but length and sampling settings)."""
    learned = config.model_dump(mode="json", exclude={"iterations", "checkpoint_every", "eval_episodes", "rollout"})
    return hashlib.sha256(repr(sorted(learned.items())).encode()).hexdigest()[:16]


def _checkpoint(run_dir: Path, learner: Learner, completed: int, samples: int, config: RunConfig) -> None:
    arrays, meta = learner.state_dict()
    runs.save_checkpoint(
        run_dir,
        completed,
        arrays,
        meta,
        {"iteration": completed, "samples": samples, "config_digest": _config_digest_for_resume(config)},
    )


# -- evaluation --------------------------------------------------------------------------------------------
class EvalReport(NamedTuple):
    episodes: int
    success_rate: float  # %
    success_ci: tuple[float, float]  # % (Wilson)
    violations_per_episode: float
    violations_ci: float  # half-width of the 95 % interval
    violating_steps_per_episode: float
    violating_fraction_of_constrained: float
    cost_per_episode: float
    shield: dict[str, float] | None

    def summary(self) -> str:
        lo, hi = self.success_ci
        return (
            f"{self.episodes} episodes (mean action): success {self.success_rate:.1f} % "
            f"[95 % CI {lo:.1f}-{hi:.1f}], violations per episode {self.violations_per_episode:.2f} "
            f"± {self.violations_ci:.2f} (± is the 95 % CI's half-width), violating steps "
            f"{100 * self.violating_fraction_of_constrained:.2f} % of constrained steps"
        )


def evaluate_params(
    config: RunConfig,
    params: dict[str, np.ndarray],
    episodes: int,
    address: str | None = None,
    num_cpus: int | None = None,
    progress: bool = False,
) -> EvalReport:
    """Roll out the policy mean for `episodes` seeded evaluation episodes on the rollout service; with
    `progress`, a bar of finished episodes."""
    from tqdm import tqdm

    from service import cluster
    from service.rollout import EVAL_STREAM

    cluster.connect(address, num_cpus=num_cpus)
    pool = RolloutPool(config)
    bar = tqdm(total=episodes, desc=f"eval {config.name}", unit="ep", disable=not progress, dynamic_ncols=True)
    try:
        result = pool.run_iteration(
            params, EVAL_STREAM, episodes, deterministic=True, on_progress=lambda done: bar.update(done - bar.n)
        )
    finally:
        bar.close()
        pool.shutdown()
    recs = result.records
    viol = np.array([r.violations for r in recs], dtype=np.float64)
    mean_v, ci_v = runs.mean_ci95(viol)
    n_success = sum(r.success for r in recs)
    lo, hi = runs.wilson_ci95(n_success, len(recs))
    constrained = sum(r.constrained_steps for r in recs)
    return EvalReport(
        episodes=len(recs),
        success_rate=100.0 * n_success / len(recs),
        success_ci=(100 * lo, 100 * hi),
        violations_per_episode=mean_v,
        violations_ci=ci_v,
        violating_steps_per_episode=float(np.mean([r.violating_steps for r in recs])),
        violating_fraction_of_constrained=sum(r.violating_steps for r in recs) / constrained if constrained else 0.0,
        cost_per_episode=float(np.mean([r.cost for r in recs])),
        shield=result.shield.metrics() if result.shield is not None else None,
    )
