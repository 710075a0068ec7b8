"""Time one learner update on a synthetic relocate-sized batch: 200 episodes x 200 steps, obs 39, act 30.

Usage: /work/venv/bin/python benchmarks/bench_learner.py [--threads 2] [--repeats 3] [--algorithm cpo]
Prints seconds for the policy step and each value fit, for the default config and for fvp_subsample=1.0.
Target: the learner under ~15 % of an iteration whose sampling takes ~5 s, i.e. <~0.9 s per update.
"""

from __future__ import annotations

import argparse

import numpy as np

from learner import Batch, Episode, Learner, LearnerConfig
from service.task import ACT_DIM, OBS_DIM

EPISODES, HORIZON = 200, 200


def synthetic_batch(rng: np.random.Generator, learner: Learner) -> Batch:
    """Episodes sampled from the learner's own policy on random observations, with structured rewards/costs
    (so advantages and gradients are not degenerate)."""
    from learner.networks import NumpyPolicy

    policy = NumpyPolicy(learner.numpy_params())
    episodes = []
    for _ in range(EPISODES):
        obs = rng.normal(size=(HORIZON, OBS_DIM)).astype(np.float32)
        actions = policy.sample(obs, rng).actions
        rewards = -np.sum((actions[:, :3] - obs[:, :3]) ** 2, axis=1)
        costs = 0.01 * (np.abs(actions[:, 0]) > 1.0)
        episodes.append(Episode(obs, actions, rewards, costs, rng.normal(size=OBS_DIM).astype(np.float32), False))
    return Batch.from_episodes(episodes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads during the update")
    parser.add_argument("--repeats", type=int, default=3, help="updates per setting (first one warms up)")
    parser.add_argument("--algorithm", default="cpo", choices=["cpo", "trpo", "trpo_rp"])
    args = parser.parse_args()
    for label, overrides in (("default", {}), ("fvp_subsample=1.0", {"fvp_subsample": 1.0})):
        config = LearnerConfig(algorithm=args.algorithm, num_threads=args.threads, **overrides)
        learner = Learner(OBS_DIM, ACT_DIM, config, seed=0)
        batch = synthetic_batch(np.random.default_rng(0), learner)
        rows = []
        for _ in range(args.repeats):
            m = learner.update(batch)
            rows.append((m.time_policy_step, m.time_value_fit, m.time_cost_value_fit, m.time_total))
        best = np.min(np.array(rows), axis=0)
        print(
            f"{label:>18} ({args.algorithm}, {args.threads} threads, best of {args.repeats}): "
            f"policy step {best[0]:.3f} s, value fit {best[1]:.3f} s, cost value fit {best[2]:.3f} s, "
            f"total update {best[3]:.3f} s   [case {m.cpo_case.value if m.cpo_case else '-'}, "
            f"kl {m.kl:.4f}, ls steps {m.line_search_steps}]"
        )


if __name__ == "__main__":
    main()
