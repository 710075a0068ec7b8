"""RLlib's EnvRunners against dexsafe's roll-out pool on the same work, beside the physics limit (issue 36).

Both sample the constrained relocate task with the same policy (dexsafe's Gaussian MLP 32x32; in RLlib the default
PPO module with the weights loaded by `service.rllib.module`, the normaliser folded into its first layer, so that
one RLlib algorithm serves every policy; the exact connector would add one small numpy call per step), the same
number of processes (`--cores` Ray actors each) and environments per process (`--envs-per-worker`), the same number
of env steps per measurement (`--steps`, whole 200-step episodes), sampled actions, shield off and on:

    (a) the physics limit: raw mj_step replaying the policy's (unshielded) episodes, one process per core, as
        `bench_rollout.py` measures it
    (p) dexsafe's pool: `RolloutPool.run_iteration` (`rollout.num_workers=cores`, `rollout.envs_per_worker`)
    (r) RLlib: a PPO algorithm's EnvRunnerGroup (`num_env_runners=cores`, `num_envs_per_env_runner`), every remote
        EnvRunner's `sample(num_timesteps=steps / cores)` at once

for three policies: fresh (a new dexsafe learner's), the behaviour-cloned start (the trpo preset's, seed 123) and a
trained one (`--trained`, TRPO seed 123 of the reproduction). Every group lives in one Ray instance from the start
(logical CPUs enough for all; only one group steps at a time), and (a), (p) and (r) are measured in alternation,
round after round; each ratio is the median over the rounds of that round's ratio. Rates are env steps over the
driver's wall time of the call.

    python benchmarks/bench_rllib.py [--steps 20000] [--cores 2] [--envs-per-worker 8] [--rounds 3]
                                     [--policies fresh,bc,trained] [--trained PATH]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
sys.path.insert(0, str(Path(__file__).parent))

from bench_rollout import _POLICY_ENV, PhysicsLimit

TRAINED = Path(__file__).parents[1] / "docs/results/repro/repro_learners/trials/trpo,seed=123/policy.safetensors"


def policy_files(names: list[str], trained: Path, folder: Path) -> dict[str, Path]:
    """Each policy as a dexsafe policy file (what the physics processes read through DEXSAFE_BENCH_POLICY)."""
    from learner.config import LearnerConfig
    from learner.learner import Learner
    from learner.policy_io import save_policy
    from service.config import load_config
    from service.rllib.bc import bc_start_params
    from service.task import ACT_DIM, OBS_DIM

    fresh = Learner(OBS_DIM, ACT_DIM, LearnerConfig(), seed=0)  # bench_rollout.py's fresh policy
    out = {}
    for name in names:
        if name == "trained":
            out[name] = trained
            continue
        params = fresh.numpy_params() if name == "fresh" else bc_start_params(load_config("trpo", ["seed=123"]))
        out[name] = folder / f"{name}.safetensors"
        save_policy(out[name], params, fresh.policy_metadata())
    return out


def rllib_runners(cores: int, envs: int, shield: bool) -> Any:
    """A PPO algorithm whose EnvRunnerGroup samples the task (its learner is never used here)."""
    from ray.rllib.algorithms.ppo import PPOConfig

    from service.rllib.env import register
    from service.rllib.module import model_config

    config = (
        PPOConfig()
        .environment(register(), env_config={"shield": {"enabled": shield}})
        .env_runners(num_env_runners=cores, num_envs_per_env_runner=envs, num_cpus_per_env_runner=1)
        .learners(num_learners=0)
        .training(train_batch_size_per_learner=200 * cores * envs)
        .rl_module(model_config=model_config())
    )
    return config.build_algo()


def rllib_rate(algo: Any, steps: int, cores: int) -> float:
    """Env steps/s of every remote EnvRunner sampling steps / cores at once (the driver's wall time)."""
    per_runner = steps // cores

    def sample(runner: Any) -> int:
        return sum(len(e) for e in runner.sample(num_timesteps=per_runner, random_actions=False))

    t0 = time.perf_counter()
    counts = algo.env_runner_group.foreach_env_runner(sample, local_env_runner=False)
    return sum(counts) / (time.perf_counter() - t0)


def pool_rate(pool: Any, params: dict[str, Any], steps: int, iteration: int) -> float:
    t0 = time.perf_counter()
    result = pool.run_iteration(params, iteration, num_episodes=max(1, steps // 200))
    return result.steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="env steps per measurement")
    parser.add_argument("--cores", type=int, default=2, help="processes (Ray actors) of each sampler")
    parser.add_argument("--envs-per-worker", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--policies", default="fresh,bc,trained")
    parser.add_argument("--trained", type=Path, default=TRAINED)
    args = parser.parse_args()

    from learner.policy_io import load_policy
    from service.config import load_config
    from service.rllib.module import load_into_algorithm
    from service.rollout import cluster
    from service.rollout.pool import RolloutPool

    names = args.policies.split(",")
    cores, envs = args.cores, args.envs_per_worker
    # Logical CPUs for every group at once (2 pools, 2 RLlib groups, each `cores` actors of 1 CPU, and the
    # algorithms' local EnvRunners): only one group steps at a time, so they share the machine's real cores.
    cluster.connect(num_cpus=4 * cores + 2)
    folder = Path(tempfile.mkdtemp(prefix="bench_rllib_"))
    files = policy_files(names, args.trained, folder)
    params = {name: load_policy(path)[0] for name, path in files.items()}
    pools, algos = {}, {}
    for shield in (False, True):
        overrides = [f"rollout.num_workers={cores}", f"rollout.envs_per_worker={envs}", f"shield.enabled={shield}"]
        pools[shield] = RolloutPool(load_config(None, overrides))
        algos[shield] = rllib_runners(cores, envs, shield)
    print(f"# {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}, load average {os.getloadavg()}", flush=True)
    print(f"# {cores} processes x {envs} environments, {args.steps} env steps per measurement", flush=True)
    rows = []
    for name in names:
        os.environ[_POLICY_ENV] = str(files[name])  # the physics processes' policy (read when they start)
        physics = PhysicsLimit(args.steps, cores)
        rates: dict[str, list[float]] = {"physics": []}
        for shield in (False, True):
            load_into_algorithm(algos[shield], params[name], fold=True)
            pool_rate(pools[shield], params[name], 2 * cores * envs * 200, 0)  # warm-up
            rllib_rate(algos[shield], 2 * cores * envs * 200, cores)
        for r in range(args.rounds):
            rates["physics"].append(physics.measure())
            for shield in (False, True):
                tag = "on" if shield else "off"
                rates.setdefault(f"pool {tag}", []).append(pool_rate(pools[shield], params[name], args.steps, r + 1))
                rates.setdefault(f"rllib {tag}", []).append(rllib_rate(algos[shield], args.steps, cores))
            print(f"{name} round {r}: " + ", ".join(f"{k} {v[-1]:.0f}" for k, v in rates.items()), flush=True)
        physics.close()
        for tag in ("off", "on"):
            pool, rllib, phys = rates[f"pool {tag}"], rates[f"rllib {tag}"], rates["physics"]
            rows.append(
                (
                    name,
                    tag,
                    statistics.median(phys),
                    statistics.median(pool),
                    statistics.median(rllib),
                    statistics.median(p / q for p, q in zip(pool, rllib, strict=True)),
                    statistics.median(p / q for p, q in zip(pool, phys, strict=True)),
                    statistics.median(p / q for p, q in zip(rllib, phys, strict=True)),
                )
            )
    print("\n| policy | shield | physics (a) | dexsafe pool (p) | RLlib EnvRunners (r) | p / r | p / a | r / a |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for name, tag, a, p, r, pr, pa, ra in rows:
        print(f"| {name} | {tag} | {a:,.0f} | {p:,.0f} | {r:,.0f} | {pr:.2f} | {pa:.2f} | {ra:.2f} |")
    for shield in (False, True):
        pools[shield].shutdown()
        algos[shield].stop()


if __name__ == "__main__":
    main()
