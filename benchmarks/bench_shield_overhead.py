"""Shield overhead in the rollout service (issue 6): env steps/s with the shield on versus off, same run, same
worker and environment counts, iterations interleaved (off, on, off, on, ...) so machine load hits both alike.

    python benchmarks/bench_shield_overhead.py [--policies bc trained] [--policy-file RUN/policy.safetensors]
        [--episodes 64] [--rounds 3] [--radius 0.05] [--bc-params /tmp/bc.npz] [--set shield.KEY=VALUE]

Two RolloutPools (2 workers x 8 envs each, as `dexsafe train`) live side by side; only one samples at a time.
Actions are sampled as in training (policy mean + its std). Reported per policy: median steps/s off and on,
the slowdown (goal <= 5 %), the measured violations (% of constrained steps with cost > 0, from the
environment), and the shield's telemetry (intervention rate, statuses, per-call time p50/p99). Policies:
`init` (a fresh learner's policy), `bc` (behaviour cloning on 25 scripted-expert demos, built on first use and
cached with --bc-params), `trained` (--policy-file).
"""

from __future__ import annotations

import argparse
import os
import statistics
from pathlib import Path

import numpy as np

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")


def policy_params(name: str, policy_file: Path | None, bc_cache: Path | None) -> dict[str, np.ndarray]:
    from learner.config import BCConfig, LearnerConfig
    from learner.learner import Learner

    if name == "init":
        return dict(Learner(39, 30, LearnerConfig(), seed=0).numpy_params())
    if name == "trained":
        from learner.policy_io import load_policy

        if policy_file is None:
            raise SystemExit("--policies trained needs --policy-file RUN_DIR/policy.safetensors")
        params, _ = load_policy(policy_file)
        return dict(params)
    if bc_cache is not None and bc_cache.exists():
        with np.load(bc_cache) as f:
            return {k: f[k] for k in f.files}
    from service.demos import generate_demos

    learner = Learner(39, 30, LearnerConfig(), seed=0)
    learner.behaviour_clone(*generate_demos(25, seed=0).flat(), BCConfig())
    params = dict(learner.numpy_params())
    if bc_cache is not None:
        np.savez(bc_cache, **params)
    return params


def violation_pct(result) -> float:  # type: ignore[no-untyped-def]
    violating = sum(r.violating_steps for r in result.records)
    constrained = sum(r.constrained_steps for r in result.records)
    return 100.0 * violating / max(constrained, 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--policies", nargs="+", default=["init", "bc"], choices=["init", "bc", "trained"])
    parser.add_argument("--policy-file", type=Path, default=None)
    parser.add_argument("--bc-params", type=Path, default=None)
    parser.add_argument("--episodes", type=int, default=64, help="episodes per measured iteration")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved (off, on) iteration pairs")
    parser.add_argument("--radius", type=float, default=0.05)
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override of the 'on' run")
    args = parser.parse_args()

    from service import cluster
    from service.config import load_config
    from service.pool import RolloutPool

    # Both pools' actors exist at once (one idles while the other samples): logical CPUs for both.
    cluster.connect(num_cpus=2 * args.cores)
    common = [f"rollout.num_workers={args.cores}", "rollout.envs_per_worker=8", f"constraint.radius={args.radius}"]
    configs = {
        "off": load_config(None, [*common, "shield.enabled=false"]),
        "on": load_config(None, [*common, "shield.enabled=true", *args.set]),
    }
    pools = {k: RolloutPool(c) for k, c in configs.items()}
    print(f"shield (on): {configs['on'].shield.model_dump()}")
    print(
        f"{'policy':<8} {'off st/s':>9} {'on st/s':>9} {'slower':>7} | {'viol% off':>9} {'viol% on':>8} | "
        "interv  proj  recov fallb  call µs p50/p99"
    )
    iteration = 0
    for name in args.policies:
        params = policy_params(name, args.policy_file, args.bc_params)
        for pool in pools.values():  # warm-up: actor start, numba cache load
            pool.run_iteration(params, iteration, num_episodes=16)
        rates: dict[str, list[float]] = {"off": [], "on": []}
        viol: dict[str, list[float]] = {"off": [], "on": []}
        tele = None
        for r in range(args.rounds):
            order = ("off", "on") if r % 2 == 0 else ("on", "off")
            iteration += 1
            for key in order:  # the same episode seeds for both settings
                result = pools[key].run_iteration(params, iteration, num_episodes=args.episodes)
                rates[key].append(result.steps / result.seconds)
                viol[key].append(violation_pct(result))
                if key == "on" and result.shield is not None:
                    tele = result.shield if tele is None else tele.merge(result.shield)
        off, on = statistics.median(rates["off"]), statistics.median(rates["on"])
        m = tele.metrics() if tele is not None else {}
        print(
            f"{name:<8} {off:>9.0f} {on:>9.0f} {100 * (1 - on / off):>6.1f}% | {statistics.mean(viol['off']):>8.2f}% "
            f"{statistics.mean(viol['on']):>7.2f}% | {m.get('shield/intervention_rate', 0):>6.3f} "
            f"{m.get('shield/status_projected', 0):>5.0f} {m.get('shield/status_recovering', 0):>6.0f} "
            f"{m.get('shield/status_fallback', 0):>5.0f}  {m.get('shield/solve_us_p50', 0):.0f}/"
            f"{m.get('shield/solve_us_p99', 0):.0f}"
        )
    for pool in pools.values():
        pool.shutdown()
    cluster.shutdown()


if __name__ == "__main__":
    main()
