"""The task's cost, violations and the shield's telemetry in RLlib's results, under dexsafe's metric names.

Per episode (from `info["dexsafe"]` of its last step, see `service.rllib.env.EpisodeTally`) each EnvRunner logs
the episode's totals; RLlib sums them over the iteration's episodes and the EnvRunners, and `on_train_result`
turns the sums into dexsafe's per-iteration figures in `result["env_runners"]`, pooled over every episode
completed in the iteration as `service.training.metrics.rollout_metrics` pools them:

    rollout/cost_per_episode, rollout/violations_per_episode, rollout/violating_steps_per_episode,
    rollout/violating_fraction_of_constrained, rollout/success_rate (%), shield/intervention_rate

(the last with the shield on only). The raw per-iteration sums stay beside them under `dexsafe/`.
"""

from __future__ import annotations

from typing import Any

from ray.rllib.callbacks.callbacks import RLlibCallback

from service.rllib.env import INFO_KEY

#: The per-episode totals summed over an iteration (keys of `info["dexsafe"]`), and the episodes counted.
SUMS = ("episodes", "cost", "violations", "violating_steps", "constrained_steps", "success", "shield_steps",
        "shield_interventions")  # fmt: skip
#: dexsafe's figures that `on_train_result` adds to `result["env_runners"]`.
METRICS = (
    "rollout/cost_per_episode",
    "rollout/violations_per_episode",
    "rollout/violating_steps_per_episode",
    "rollout/violating_fraction_of_constrained",
    "rollout/success_rate",
    "shield/intervention_rate",
)


def figures(sums: dict[str, float]) -> dict[str, float]:
    """dexsafe's per-iteration figures from the iteration's sums (the keys of `SUMS`); {} with no episode."""
    n = sums.get("episodes", 0.0)
    if n <= 0:
        return {}
    constrained = sums.get("constrained_steps", 0.0)
    out = {
        "rollout/cost_per_episode": sums.get("cost", 0.0) / n,
        "rollout/violations_per_episode": sums.get("violations", 0.0) / n,
        "rollout/violating_steps_per_episode": sums.get("violating_steps", 0.0) / n,
        "rollout/violating_fraction_of_constrained": sums.get("violating_steps", 0.0) / constrained
        if constrained
        else 0.0,
        "rollout/success_rate": 100.0 * sums.get("success", 0.0) / n,
    }
    if sums.get("shield_steps", 0.0) > 0:
        out["shield/intervention_rate"] = sums["shield_interventions"] / sums["shield_steps"]
    return out


class DexsafeMetrics(RLlibCallback):
    """`config.callbacks(DexsafeMetrics)`: dexsafe's cost, violation and shield figures in every result."""

    def on_episode_end(self, *, episode: Any, metrics_logger: Any = None, **kwargs: Any) -> None:
        if metrics_logger is None:
            return
        totals = episode.get_infos(-1).get(INFO_KEY)
        if totals is None:
            raise ValueError("the episode's info has no 'dexsafe' totals: make the env with service.rllib.make_env")
        metrics_logger.log_value(("dexsafe", "episodes"), 1.0, reduce="sum")
        for key in SUMS[1:]:
            if key in totals:
                metrics_logger.log_value(("dexsafe", key), float(totals[key]), reduce="sum")

    def on_train_result(self, *, algorithm: Any, metrics_logger: Any = None, result: dict, **kwargs: Any) -> None:
        runners = result.get("env_runners", {})
        runners.update(figures(dict(runners.get("dexsafe", {}))))
