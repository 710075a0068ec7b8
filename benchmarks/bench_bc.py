"""Behaviour cloning from the scripted expert (issue 5): success and violations of the BC policy.

25 scripted demonstrations (seed 0) -> behaviour cloning with the paper's settings (5 epochs, batch 32,
Adam 1e-3) -> 100 evaluation episodes with the policy mean, at r = 0.03, 0.05 and 0.10 (the BC policy and
its episodes are the same for every radius: only the cost differs). Single process, no Ray.

    python benchmarks/bench_bc.py [--demos 25] [--episodes 100] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from learner.config import BCConfig, LearnerConfig
from learner.learner import Learner
from service.config import load_config
from service.demos import generate_demos
from service.rollout import EVAL_STREAM, RolloutRunner
from service.runs import mean_ci95, wilson_ci95


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--demos", type=int, default=25)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()

    t0 = time.perf_counter()
    demos = generate_demos(args.demos, seed=args.seed)
    t_demos = time.perf_counter() - t0
    learner = Learner(39, 30, LearnerConfig(), seed=args.seed)
    bc = learner.behaviour_clone(*demos.flat(), BCConfig())
    print(
        f"{len(demos)} demos ({demos.num_steps} steps, {demos.metadata['attempts']} attempts) in {t_demos:.1f} s; "
        f"BC MSE {bc.epoch_losses[0]:.4f} -> {bc.epoch_losses[-1]:.4f} in {bc.seconds:.1f} s"
    )
    params = learner.numpy_params()
    print("radius | success (mean action)      | violations / episode | violating steps / constrained steps")
    for radius in (0.03, 0.05, 0.10):
        config = load_config(None, [f"constraint.radius={radius}", f"seed={args.seed}"])
        runner = RolloutRunner(config, num_envs=10)
        result = runner.run(params, EVAL_STREAM, range(args.episodes), deterministic=True)
        recs = result.records
        wins = sum(r.success for r in recs)
        lo, hi = wilson_ci95(wins, len(recs))
        v, ci = mean_ci95(np.array([r.violations for r in recs], dtype=float))
        frac = sum(r.violating_steps for r in recs) / max(1, sum(r.constrained_steps for r in recs))
        print(
            f"  {radius:.2f} | {100 * wins / len(recs):5.1f} % [95 % CI {100 * lo:4.1f}-{100 * hi:5.1f}] | "
            f"{v:6.2f} ± {ci:5.2f}        | {100 * frac:5.1f} %"
        )


if __name__ == "__main__":
    main()
