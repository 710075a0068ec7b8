"""Behaviour cloning from the scripted expert: success and violations of the BC policy, mean and sampled.

For each demonstration count and each way of setting the policy's initial std (`bc.std_source`), clone the
scripted expert's demonstrations (seed 0) with the paper's settings (5 epochs, batch 32, Adam 1e-3), then roll
out the clone on seeded evaluation episodes at r = 0.05 twice: with the policy mean (what `dexsafe eval`
reports) and with actions sampled from the Gaussian policy (what RL's first iteration collects: its training
success). Single process, no Ray; seeded, so the numbers do not depend on the machine's load.

    python benchmarks/bench_bc.py [--demos 25 200] [--std-source actions residuals] [--min-std 0.02]
                                  [--episodes 100]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from learner.config import BCConfig, LearnerConfig
from learner.learner import Learner
from service.config import load_config
from service.demos import generate_demos
from service.rollout.runner import EVAL_STREAM, RolloutRunner
from service.task import ACT_DIM, OBS_DIM
from service.training.stats import mean_ci95, wilson_ci95


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--demos", type=int, nargs="+", default=[25, 200])
    p.add_argument("--std-source", nargs="+", default=["actions", "residuals"], choices=["actions", "residuals"])
    p.add_argument("--min-std", type=float, default=None, help="bc.min_std (default: the config's)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--radius", type=float, default=0.05)
    args = p.parse_args()

    config = load_config(None, [f"constraint.radius={args.radius}"])
    print(f"r = {args.radius}, {args.episodes} evaluation episodes each; violations per episode: mean ± 95 % CI")
    print("demos | std source | mean std (arm hinges) | actions | success [95 % CI]      | violations / episode")
    for n in args.demos:
        t0 = time.perf_counter()
        demos = generate_demos(n, seed=0)
        t_demos = time.perf_counter() - t0
        for source in args.std_source:
            bc_config = BCConfig(std_source=source, **({"min_std": args.min_std} if args.min_std else {}))
            learner = Learner(OBS_DIM, ACT_DIM, LearnerConfig(), seed=0)
            learner.behaviour_clone(*demos.flat(), bc_config)
            params = learner.numpy_params()
            std = np.exp(params["log_std"])
            runner = RolloutRunner(config, num_envs=10)
            for deterministic in (True, False):
                recs = runner.run(params, EVAL_STREAM, range(args.episodes), deterministic=deterministic).records
                wins = sum(r.success for r in recs)
                lo, hi = wilson_ci95(wins, len(recs))
                v, ci = mean_ci95(np.array([r.violations for r in recs], dtype=float))
                print(
                    f"{n:5d} | {source:10s} | {std.mean():.3f} ({std[3]:.3f} {std[4]:.3f} {std[5]:.3f}) | "
                    f"{'mean   ' if deterministic else 'sampled'} | {100 * wins / len(recs):5.1f} % "
                    f"[{100 * lo:4.1f}-{100 * hi:5.1f}] | {v:6.2f} ± {ci:5.2f}"
                )
        print(f"      ({n} demos generated in {t_demos:.0f} s)")


if __name__ == "__main__":
    main()
