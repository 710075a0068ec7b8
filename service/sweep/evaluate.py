"""The final policy's evaluation (the paper's Fig. 4): seeded roll-outs of its mean action on the rollout service,
success and violations per episode with 95 % intervals, violations counted by Eq. 1 and by the authors' code.

Episode k is seeded from (run seed, EVAL_STREAM, k), as in `dexsafe eval`, so every trial of a seed meets the
same resets. A shielded policy is evaluated twice, shield on (as trained) and off, from those same resets; then
come the sweep file's `extra_evals` (the trial's config with overrides: a perturbed plant, say), from them too.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from service.config import RunConfig, override_config
from service.rollout.pool import RolloutPool
from service.rollout.runner import EVAL_STREAM, EpisodeRecord, RolloutRunner
from service.sweep.counting import COUNTS, Tally, count_constraints
from service.task.batch import TaskBatch
from service.training import runs
from service.training.stats import mean_ci95, wilson_ci95
from shield.geometry import CylinderGeometry

EVALUATION_FILE = "evaluation.json"


class CountedEpisode(NamedTuple):
    """What the evaluation keeps of one episode (no trajectories: 500 of those would cross the network)."""

    index: int  # type: ignore[assignment]  # shadows tuple.index, unused on these records
    success: bool
    ret: float
    env_violations: int  # as the run's own constraint counted them (the environment's `info["violations"]`)
    counts: dict[str, Tally]  # by `COUNTS` name


class CountingRunner(RolloutRunner):
    """A `RolloutRunner` whose evaluation episodes (`deterministic`: the policy's mean) also count their
    violations under Eq. 1 and the authors' variant, from the palm and ball after every step, whatever
    constraint (and shield) its environments run. Training episodes pass through as a `RolloutRunner`'s, so
    one pool serves a trial's training and then its evaluation.

    The counts use the environments' own rule: one `TaskBatch` per count, fed the batched environment's palm
    and ball rows after each step (`ConstraintCounter` does the same for one episode)."""

    def __init__(self, config: RunConfig, num_envs: int | None = None) -> None:
        super().__init__(config, num_envs)
        constraints = count_constraints(config.constraint)
        K = self.num_envs
        self._count_tasks = [TaskBatch(K, constraints[name], self.horizon) for name in COUNTS]
        self._tallies = np.zeros((len(COUNTS), K, 3), dtype=np.int64)  # violations, violating, constrained steps
        self._slot_pos = np.full(K, -1, dtype=np.int64)  # the task position of each slot's episode
        self._next_pos = 0
        self._done: dict[int, dict[str, Tally]] = {}
        self._counting = False
        env = self.env
        reset, step = env.reset, env.step

        def reset_and_start(k: int, seed: int, plant_seed: int | None = None) -> NDArray[np.float64]:
            obs = reset(k, seed, plant_seed)
            if self._counting:  # episodes start in task order: the j-th reset of a task is its j-th episode
                self._slot_pos[k], self._next_pos = self._next_pos, self._next_pos + 1
                x_h, x_b = env.task.x_h[k].copy(), env.task.x_b[k].copy()
                for task in self._count_tasks:
                    c = task.constraint
                    task.start(
                        k,
                        CylinderGeometry(
                            x_h=x_h, x_b=x_b, radius=c.radius, t_min=c.t_min, t_max=c.t_max, axial=c.axial
                        ),
                    )
                self._tallies[:, k] = 0
            return obs

        def step_and_count(actions: NDArray[np.floating]) -> None:
            live = env.live.copy()
            step(actions)
            if not self._counting:
                return
            for n, task in enumerate(self._count_tasks):
                task.palm[:], task.ball[:] = env.task.palm, env.task.ball
                task.evaluate_constraint(live)
                tallies = self._tallies[n]
                tallies[:, 0] += task.violations * live
                tallies[:, 1] += (task.violations > 0) & live
                tallies[:, 2] += task.active & live
            for k in np.flatnonzero(live & env.task.truncated).tolist():
                self._done[int(self._slot_pos[k])] = {
                    name: Tally(*self._tallies[n, k].tolist()) for n, name in enumerate(COUNTS)
                }

        env.reset = reset_and_start  # type: ignore[method-assign]
        env.step = step_and_count  # type: ignore[method-assign]

    def _run_task(  # type: ignore[override]
        self, iteration: int, indices: list[int], deterministic: bool
    ) -> tuple[list[CountedEpisode] | list[EpisodeRecord], int]:
        self._counting, self._next_pos, self._done = deterministic, 0, {}
        records, steps = super()._run_task(iteration, indices, deterministic)
        if not self._counting:
            return records, steps
        return [_counted(record, self._done[pos]) for pos, record in enumerate(records)], steps


def _counted(record: EpisodeRecord, tallies: dict[str, Tally]) -> CountedEpisode:
    return CountedEpisode(record.index, record.success, record.ret, record.violations, tallies)


def evaluate_policy(
    config: RunConfig,
    params: Mapping[str, NDArray[np.floating]],
    episodes: int,
    pool: RolloutPool | None = None,
) -> dict[str, Any]:
    """`episodes` evaluation roll-outs of the policy's mean under `config` (its shield setting included),
    on the rollout service (the Ray instance or cluster already connected); a JSON-ready summary.

    `pool`: `CountingRunner` workers built for this `config`, already running (left running); by default a
    pool is started and shut down here."""
    start = time.perf_counter()
    own = pool is None
    pool = pool or RolloutPool(config, runner=CountingRunner)
    try:
        result = pool.run_iteration(params, EVAL_STREAM, episodes, deterministic=True)
    finally:
        if own:
            pool.shutdown()
    summary = summarise(result.records)  # type: ignore[arg-type]
    summary["shield"] = config.shield.enabled
    summary["shield_metrics"] = result.shield.metrics() if result.shield is not None else None
    summary["seconds"] = time.perf_counter() - start
    return summary


def summarise(episodes: Sequence[CountedEpisode]) -> dict[str, Any]:
    """Success (Wilson 95 % interval) and, per count, violations per episode (mean, 95 % half-width), the
    violating share of constrained steps, and the per-episode values (so seeds can be pooled later)."""
    n = len(episodes)
    wins = sum(e.success for e in episodes)
    lo, hi = wilson_ci95(wins, n)
    out: dict[str, Any] = {
        "episodes": n,
        "success_rate": 100.0 * wins / n,
        "success_ci95": [100.0 * lo, 100.0 * hi],
        "return": float(np.mean([e.ret for e in episodes])),
        "violations": {},
        "per_episode": {"success": [int(e.success) for e in episodes]},
    }
    for name in COUNTS:
        tallies = [e.counts[name] for e in episodes]
        per_episode = np.array([t.violations for t in tallies], dtype=np.float64)
        mean, half = mean_ci95(per_episode)
        constrained = sum(t.constrained_steps for t in tallies)
        out["violations"][name] = {
            "per_episode": mean,
            "ci95": half if math.isfinite(half) else None,
            "violating_steps_per_episode": float(np.mean([t.violating_steps for t in tallies])),
            "violating_fraction_of_constrained": (
                sum(t.violating_steps for t in tallies) / constrained if constrained else 0.0
            ),
        }
        out["per_episode"][name] = [t.violations for t in tallies]
    return out


def evaluate_run(
    config: RunConfig,
    run_dir: Path,
    episodes: int,
    pool: RolloutPool | None = None,
    extra_evals: Mapping[str, Sequence[str]] | None = None,
) -> dict[str, Any]:
    """Evaluate the run's final policy (and, if it trained with the shield, also with the shield off), then under
    each of `extra_evals` (name -> `--set` overrides of `config`, the sweep file's `extra_evals`); write
    RUN_DIR/evaluation.json (atomically, once all are done: it marks the trial finished) and return what it holds.

    `pool`: running `CountingRunner` workers of `config` (see `evaluate_policy`). It is shut down after the first
    evaluation if another follows: its workers hold the trial's CPUs, which the next evaluation's workers need."""
    params, _ = runs.load_final_policy(run_dir)
    evaluations = {"as_trained": evaluate_policy(config, params, episodes, pool)}
    if config.shield.enabled:
        if pool is not None:
            pool.shutdown()
        evaluations["shield_off"] = evaluate_policy(override_config(config, ["shield.enabled=false"]), params, episodes)
    for name, overrides in (extra_evals or {}).items():
        if pool is not None:
            pool.shutdown()  # a second time does nothing
        evaluations[name] = evaluate_under(config, overrides, params, episodes)
    out = {"episodes": episodes, "seed": config.seed, "evaluations": evaluations}
    path = run_dir / EVALUATION_FILE
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(out, indent=1) + "\n")
    tmp.replace(path)
    return out


def evaluate_under(
    config: RunConfig, overrides: Sequence[str], params: Mapping[str, NDArray[np.floating]], episodes: int
) -> dict[str, Any]:
    """`evaluate_policy` under `config` with `overrides` (from the same resets: the run seed is kept), its
    summary with what it was evaluated under: the overrides and the plant (env.plant_*)."""
    under = override_config(config, overrides)
    summary = evaluate_policy(under, params, episodes)
    env = under.env
    summary["overrides"] = list(overrides)
    summary["plant"] = {"scale": env.plant_scale, "delay": env.plant_delay, "seed": env.plant_seed}
    return summary


def read_evaluation(run_dir: Path) -> dict[str, Any] | None:
    path = run_dir / EVALUATION_FILE
    if not path.is_file():
        return None
    return json.loads(path.read_text())


def one_line(evaluation: Mapping[str, Any], which: str = "as_trained") -> str:
    """`success 97.0 % [95.2-98.2], violations/ep 1.20 ± 0.31 (Eq. 1), 0.80 ± 0.22 (authors')`."""
    e = evaluation["evaluations"][which]
    lo, hi = e["success_ci95"]
    v = e["violations"]

    def count(name: str) -> str:
        ci = v[name]["ci95"]
        return f"{v[name]['per_episode']:.2f}" + (f" ± {ci:.2f}" if ci is not None else "")

    return (
        f"{e['episodes']} eval episodes: success {e['success_rate']:.1f} % [{lo:.1f}-{hi:.1f}], violations/ep "
        f"{count('eq1')} (Eq. 1), {count('authors')} (authors' count)"
    )
