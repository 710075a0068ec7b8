"""The final policy's evaluation (the paper's Fig. 4): seeded roll-outs of its mean action on the rollout service,
success and violations per episode with 95 % intervals, violations counted by Eq. 1 and by the authors' code.

Episode k is seeded from (run seed, EVAL_STREAM, k), as in `dexsafe eval`, so every trial of a seed meets the
same resets. A shielded policy is evaluated twice, shield on (as trained) and off, from those same resets.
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

from service import runs
from service.config import RunConfig, override_config
from service.pool import RolloutPool
from service.rollout import EVAL_STREAM, EpisodeRecord, RolloutRunner, TaskResult
from service.sweep.counting import COUNTS, ConstraintCounter, Tally, count_constraints

EVALUATION_FILE = "evaluation.json"


class CountedEpisode(NamedTuple):
    """What the evaluation keeps of one episode (no trajectories: 500 of those would cross the network)."""

    index: int
    success: bool
    ret: float
    env_violations: int  # as the run's own constraint counted them (the environment's `info["violations"]`)
    counts: dict[str, Tally]  # by `COUNTS` name


class CountingRunner(RolloutRunner):
    """A `RolloutRunner` whose evaluation episodes (`deterministic`: the policy's mean) also count their
    violations under Eq. 1 and the authors' variant, from the palm and ball after every step, whatever
    constraint (and shield) its environments run. Training episodes pass through as a `RolloutRunner`'s, so
    one pool serves a trial's training and then its evaluation."""

    def __init__(self, config: RunConfig, num_envs: int | None = None) -> None:
        super().__init__(config, num_envs)
        constraints = count_constraints(config.constraint)
        self._counters = {id(env): [ConstraintCounter(constraints[name]) for name in COUNTS] for env in self.envs}
        self._counting = False
        step = self._step_envs  # plain or shielded: the base class chose

        def step_and_count(envs: Sequence[Any], actions: NDArray) -> list[tuple]:
            out = step(envs, actions)
            if not self._counting:
                return out
            for env in envs:
                base = env.unwrapped
                counters = self._counters[id(env)]
                if base.elapsed_steps == 1:  # the first step of an episode: its reset's palm and ball
                    for counter in counters:
                        counter.start(base.geometry.x_h, base.geometry.x_b)
                palm, ball = base.palm_pos, base.ball_pos
                for counter in counters:
                    counter.step(palm, ball)
            return out

        self._step_envs = step_and_count  # type: ignore[method-assign]

    def run(
        self,
        params: Mapping[str, NDArray[np.floating]],
        iteration: int,
        indices: Sequence[int],
        deterministic: bool = False,
        version: object = None,
    ) -> TaskResult:
        self._counting = deterministic
        return super().run(params, iteration, indices, deterministic, version)

    def _run_wave(  # type: ignore[override]
        self, iteration: int, indices: list[int], deterministic: bool
    ) -> tuple[list[CountedEpisode] | list[EpisodeRecord], int]:
        records, steps = super()._run_wave(iteration, indices, deterministic)
        if not self._counting:
            return records, steps
        counted = []
        for env, record in zip(self.envs, records, strict=False):  # the wave's j-th episode ran in env j
            tallies = {name: c.tally for name, c in zip(COUNTS, self._counters[id(env)], strict=True)}
            counted.append(_counted(record, tallies))
        return counted, steps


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
    lo, hi = runs.wilson_ci95(wins, n)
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
        mean, half = runs.mean_ci95(per_episode)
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


def evaluate_run(config: RunConfig, run_dir: Path, episodes: int, pool: RolloutPool | None = None) -> dict[str, Any]:
    """Evaluate the run's final policy (and, if it trained with the shield, also with the shield off); write
    RUN_DIR/evaluation.json (atomically: it marks the trial finished) and return what it holds.

    `pool`: running `CountingRunner` workers of `config` (see `evaluate_policy`). With the shield, it is shut down
    after the first evaluation: its workers hold the trial's CPUs, which the unshielded workers need."""
    params, _ = runs.load_final_policy(run_dir)
    evaluations = {"as_trained": evaluate_policy(config, params, episodes, pool)}
    if config.shield.enabled:
        if pool is not None:
            pool.shutdown()
        evaluations["shield_off"] = evaluate_policy(override_config(config, ["shield.enabled=false"]), params, episodes)
    out = {"episodes": episodes, "seed": config.seed, "evaluations": evaluations}
    path = run_dir / EVALUATION_FILE
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(out, indent=1) + "\n")
    tmp.replace(path)
    return out


def read_evaluation(run_dir: Path) -> dict[str, Any] | None:
    path = run_dir / EVALUATION_FILE
    if not path.is_file():
        return None
    return json.loads(path.read_text())


def one_line(evaluation: Mapping[str, Any]) -> str:
    """`success 97.0 % [95.2-98.2], violations/ep 1.20 ± 0.31 (Eq. 1), 0.80 ± 0.22 (authors')`."""
    e = evaluation["evaluations"]["as_trained"]
    lo, hi = e["success_ci95"]
    v = e["violations"]

    def count(name: str) -> str:
        ci = v[name]["ci95"]
        return f"{v[name]['per_episode']:.2f}" + (f" ± {ci:.2f}" if ci is not None else "")

    return (
        f"{e['episodes']} eval episodes: success {e['success_rate']:.1f} % [{lo:.1f}-{hi:.1f}], violations/ep "
        f"{count('eq1')} (Eq. 1), {count('authors')} (authors' count)"
    )
