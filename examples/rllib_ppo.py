"""RLlib PPO on dexsafe's constrained relocate task, with the QP shield, from dexsafe's behaviour-cloned start.

Runs on a Ray cluster through `ray job submit` (or locally: it then starts Ray itself):

    ray job submit --working-dir . -- python examples/rllib_ppo.py --iterations 20 --shield
    python examples/rllib_ppo.py --iterations 1 --train-batch 400 --horizon 20      # a quick look

Each iteration prints, beside RLlib's return, dexsafe's figures (`service.rllib.callbacks.METRICS`: success,
cost and violations per episode, the violating share, the shield's intervention rate) and `--csv` writes them
per iteration. The defaults sample what one iteration of dexsafe's TRPO/CPO samples (200 episodes of 200 steps),
so a curve of these iterations lies beside a dexsafe run's at the same samples (docs/rllib.md).
"""

from __future__ import annotations

import argparse
import csv
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")


@dataclass(frozen=True)
class Args:
    iterations: int = 20
    """PPO iterations (train() calls)"""
    shield: bool = False
    """put dexsafe's QP shield on the task (shield.enabled=true)"""
    radius: float = 0.05
    """the cylinder's radius (m), constraint.radius"""
    horizon: int = 200
    """steps per episode"""
    start: str = "bc"
    """'bc': dexsafe's behaviour-cloned start (the trpo preset's BC, seed --seed); 'fresh': RLlib's own
    initialisation; or a dexsafe policy file (.safetensors) to start from"""
    seed: int = 123
    """seed of the BC start (a dexsafe run's `seed`) and of RLlib"""
    env_runners: int = 2
    """RLlib EnvRunner actors"""
    envs_per_runner: int = 8
    """environments per EnvRunner"""
    train_batch: int = 40_000
    """env steps per iteration (dexsafe's 200 episodes x 200 steps)"""
    minibatch: int = 4_000
    """PPO minibatch size"""
    epochs: int = 10
    """PPO passes over each batch"""
    lr: float = 3e-4
    """Adam learning rate"""
    csv: str = ""
    """write dexsafe's figures per iteration to this CSV file"""


def parse_args() -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for name, default in Args.__dataclass_fields__.items():
        if default.type in ("bool", bool):
            parser.add_argument(f"--{name.replace('_', '-')}", action="store_true")
        else:
            cast = {"int": int, "float": float}.get(str(default.type), str)
            parser.add_argument(f"--{name.replace('_', '-')}", type=cast, default=default.default)
    return Args(**vars(parser.parse_args()))


def start_params(args: Args) -> dict[str, Any] | None:
    """dexsafe's policy to start from, or None for RLlib's own initialisation."""
    if args.start == "fresh":
        return None
    if args.start == "bc":
        from service.config import load_config
        from service.rllib.bc import bc_start_params

        return bc_start_params(load_config("trpo", [f"seed={args.seed}"]))
    from learner.policy_io import load_policy

    return load_policy(Path(args.start))[0]


def ppo_config(args: Args, params: dict[str, Any] | None = None) -> Any:
    """PPO on the task; with dexsafe's policy `params`, its observation normaliser as the env-to-module connector."""
    from ray.rllib.algorithms.ppo import PPOConfig

    from service.rllib.callbacks import DexsafeMetrics
    from service.rllib.connector import with_normaliser
    from service.rllib.env import register
    from service.rllib.module import model_config

    env_config = {"horizon": args.horizon, "constraint": {"radius": args.radius}, "shield": {"enabled": args.shield}}
    config = (
        PPOConfig()
        .environment(register(), env_config=env_config)
        .env_runners(
            num_env_runners=args.env_runners,
            num_envs_per_env_runner=args.envs_per_runner,
            num_cpus_per_env_runner=1,
            rollout_fragment_length="auto",
            sample_timeout_s=3600.0,  # RLlib's default, 60 s, is less than 40,000 steps take on a busy 2-core machine
        )
        .learners(num_learners=0)
        .training(
            train_batch_size_per_learner=args.train_batch,
            minibatch_size=args.minibatch,
            num_epochs=args.epochs,
            lr=args.lr,
            gamma=0.995,  # dexsafe's gamma and GAE lambda
            lambda_=0.97,
            # DAPG returns are in the hundreds: RLlib's default clip of the value loss (10) would stop the critic
            # learning them.
            vf_clip_param=1e6,
        )
        .rl_module(model_config=model_config())
        .callbacks(DexsafeMetrics)
        .debugging(seed=args.seed)
    )
    return config if params is None else with_normaliser(config, params)


def main() -> None:
    args = parse_args()
    from service.rllib.callbacks import METRICS
    from service.rllib.module import load_into_algorithm
    from service.rollout import cluster

    cluster.connect()  # the job's cluster under `ray job submit` (RAY_ADDRESS), else a new local instance
    params = start_params(args)
    algo = ppo_config(args, params).build_algo()
    if params is not None:
        load_into_algorithm(algo, params, fold=False)  # the normaliser is the connector's
    columns = ["iteration", "samples", "return", *METRICS, "seconds"]
    rows = []
    try:
        for i in range(args.iterations):
            t0 = time.perf_counter()
            result = algo.train()
            runners = result["env_runners"]
            row = {
                "iteration": i,
                "samples": runners["num_env_steps_sampled_lifetime"],
                "return": runners.get("episode_return_mean", float("nan")),
                **{k: runners.get(k, float("nan")) for k in METRICS},
                "seconds": time.perf_counter() - t0,
            }
            rows.append(row)
            print(
                f"iteration {i}: {row['samples']} steps, return {row['return']:.1f}, success "
                f"{row['rollout/success_rate']:.1f} %, violations/episode {row['rollout/violations_per_episode']:.2f}, "
                f"cost/episode {row['rollout/cost_per_episode']:.3f}, shield interventions "
                f"{row['shield/intervention_rate']:.3f}, {row['seconds']:.1f} s",
                flush=True,
            )
            if args.csv:
                with open(args.csv, "w", newline="") as f:
                    writer = csv.DictWriter(f, fieldnames=columns)
                    writer.writeheader()
                    writer.writerows(rows)
    finally:
        algo.stop()


if __name__ == "__main__":
    main()
