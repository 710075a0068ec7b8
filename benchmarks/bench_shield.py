"""Shield benchmark: measured violations (from the environment's info, not the shield's prediction) with the
shield on vs off, roll-out throughput on vs off in the same run, and per-solve times of the three solvers.

    /work/venv/bin/python benchmarks/bench_shield.py [--episodes 5] [--radii 0.03 0.05 0.10]

`run(policy=...)` takes any callable `policy(env, obs, rng) -> action [30]` (e.g. a BC or trained policy);
`env` is the unwrapped ConstrainedRelocateEnv (for hold_action and state).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from service.env import ConstrainedRelocateEnv
from service.shielded import ShieldedEnv
from shield.config import ShieldConfig
from shield.projection import Shield, build_qp

Policy = Callable[[ConstrainedRelocateEnv, np.ndarray, np.random.Generator], np.ndarray]


def random_policy(env: ConstrainedRelocateEnv, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-1, 1, 30)


def random_translation(env: ConstrainedRelocateEnv, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random translation actions, every other joint held where it is."""
    a = env.hold_action()
    a[:3] = rng.uniform(-1, 1, 3)
    return a


def zero_policy(env: ConstrainedRelocateEnv, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.zeros(30)


def hold_policy(env: ConstrainedRelocateEnv, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return env.hold_action()


POLICIES: dict[str, Policy] = {
    "random": random_policy,
    "random_translation": random_translation,
    "zero": zero_policy,
    "hold": hold_policy,
}


def run(
    radius: float, config: ShieldConfig, policy: Policy, episodes: int, seed: int = 0
) -> dict[str, float]:
    """Roll out `episodes` episodes; violations counted as steps with cost > 0 from the environment's info."""
    env = ShieldedEnv(ConstrainedRelocateEnv(radius=radius, nonfinite_action="hold"), config)
    rng = np.random.default_rng(seed)
    violating = constrained = steps = 0
    elapsed = 0.0
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        done = False
        while not done:
            a = policy(env.base, obs, rng)
            start = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(a)
            elapsed += time.perf_counter() - start
            done = terminated or truncated
            steps += 1
            constrained += bool(info["constraint_active"])
            violating += info["cost"] > 0
    out = {
        "violations_per_episode": violating / episodes,
        "violation_pct_of_constrained": 100.0 * violating / max(constrained, 1),
        "steps_per_s": steps / elapsed,
    }
    if config.enabled:
        out.update(env.telemetry.metrics())
    env.close()
    return out


def solver_times(n: int = 300, seed: int = 0) -> dict[str, tuple[float, float]]:
    """p50/p99 µs per solve on QPs recorded from random-translation roll-outs, for each solver."""
    env = ShieldedEnv(ConstrainedRelocateEnv(radius=0.05), ShieldConfig(enabled=True))
    rng = np.random.default_rng(seed)
    problems = []
    env.reset(seed=seed)
    while len(problems) < n:
        a = random_translation(env.base, np.zeros(0), rng)
        amap = env.action_map.at(env.base.data, a)
        poly = env._polytope()
        a0 = np.clip(a[:3], amap.lo, amap.hi)
        if np.any(poly.A @ amap(a0) > poly.b):
            problems.append(build_qp(a0, env.shield.weights, amap, poly, slack=False))
        _, _, _, truncated, _ = env.step(a)
        if truncated:
            env.reset(seed=seed + len(problems))
    out = {}
    for name in ("osqp", "qpsolvers", "closed_form"):
        solver = Shield(ShieldConfig(enabled=True, solver=name)).solver
        times = []
        for qp in problems:
            start = time.perf_counter()
            solver.solve(qp)
            times.append((time.perf_counter() - start) * 1e6)
        out[name] = (float(np.percentile(times, 50)), float(np.percentile(times, 99)))
    return out


def main(policy: Policy | None = None) -> None:
    import warnings

    warnings.filterwarnings("ignore")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--radii", type=float, nargs="+", default=[0.03, 0.05, 0.10])
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=list(POLICIES))
    parser.add_argument("--lead-time", type=float, default=ShieldConfig().lead_time)
    parser.add_argument("--margin", type=float, default=ShieldConfig().margin)
    args = parser.parse_args()
    on = ShieldConfig(enabled=True, lead_time=args.lead_time, margin=args.margin)
    off = ShieldConfig(enabled=False)
    print(f"shield config: {on.model_dump()}")
    policies = {"custom": policy} if policy is not None else {k: POLICIES[k] for k in args.policies}
    print(
        f"{'policy':<19} {'r':>5} | {'viol/ep off':>11} {'% off':>6} | {'viol/ep on':>10} {'% on':>6} | "
        f"{'steps/s off':>11} {'on':>6} {'slower':>7} | interv  recov  fallb  solve p50/p99 us"
    )
    for name, pol in policies.items():
        for r in args.radii:
            a = run(r, off, pol, args.episodes)
            b = run(r, on, pol, args.episodes)
            slower = 100.0 * (1 - b["steps_per_s"] / a["steps_per_s"])
            print(
                f"{name:<19} {r:>5.2f} | {a['violations_per_episode']:>11.1f} "
                f"{a['violation_pct_of_constrained']:>5.1f}% | {b['violations_per_episode']:>10.1f} "
                f"{b['violation_pct_of_constrained']:>5.2f}% | {a['steps_per_s']:>11.0f} {b['steps_per_s']:>6.0f} "
                f"{slower:>6.1f}% | {b['shield/intervention_rate']:>6.3f} {b['shield/status_recovering']:>6.0f} "
                f"{b['shield/status_fallback']:>6.0f}  {b['shield/solve_us_p50']:.0f}/{b['shield/solve_us_p99']:.0f}"
            )
    print("per-solve time, QPs that needed a solve (random translation, r=0.05), µs p50 / p99:")
    for name, (p50, p99) in solver_times().items():
        print(f"  {name:<12} {p50:8.1f} {p99:8.1f}")


if __name__ == "__main__":
    main()
