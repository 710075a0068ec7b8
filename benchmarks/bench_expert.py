"""Success rate, constraint violations and speed of the scripted expert (issue 5) over seeded episodes.

Usage: /work/venv/bin/python benchmarks/bench_expert.py [--episodes 100] [--first-seed 0]
Episode k resets with seed first_seed + k. Prints episode success (> 25 steps with |ball - target| < 0.1;
goal >= 80 %), violations per episode at r = 0.03 / 0.05 / 0.10 (the paper's cylinder, t in [-0.1, 1.1],
counted until the ball first rises above 0.04 m, from shield/geometry.py and cross-checked against the env's
own count at its configured radius), steps to lift-off, and wall time per episode (what one demo costs).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from service.demos import rollout_expert
from service.task.env import ConstrainedRelocateEnv
from service.task.expert import ScriptedExpert
from shield.geometry import cylinder_coordinates, violation_count

RADII = (0.03, 0.05, 0.10)
T_MIN, T_MAX, LIFT_HEIGHT = -0.1, 1.1, 0.04


def geometric_violations(palms: np.ndarray, x_h: np.ndarray, x_b: np.ndarray, radius: float) -> int:
    """Violated constraints summed over the steps before lift-off (palms [T, 3], one row per step)."""
    if len(palms) == 0:
        return 0
    d, t = cylinder_coordinates(palms, x_h, x_b)
    return int(violation_count(d, t, radius, T_MIN, T_MAX).sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=100, help="seeded episodes to run")
    parser.add_argument("--first-seed", type=int, default=0, help="seed of the first episode")
    args = parser.parse_args()

    env = ConstrainedRelocateEnv()  # default constraint (r = 0.05); the other radii come from the geometry
    expert = ScriptedExpert()
    # record the palm after every step while the ball has not been lifted, for the geometric count
    palms: list[np.ndarray] = []
    step = env.step

    def recording_step(action):
        out = step(action)
        if out[4]["constraint_active"]:
            palms.append(env.palm_pos)
        return out

    env.step = recording_step  # type: ignore[method-assign]
    act_seconds = [0.0]
    act = expert.act

    def timed_act(e):
        t0 = time.perf_counter()
        a = act(e)
        act_seconds[0] += time.perf_counter() - t0
        return a

    expert.act = timed_act  # type: ignore[method-assign]

    success, lift, success_steps, env_violations, regrasps = [], [], [], [], []
    violations = {r: [] for r in RADII}
    seconds = []
    for k in range(args.episodes):
        palms.clear()
        start = time.perf_counter()
        episode, stats = rollout_expert(env, expert, seed=args.first_seed + k)
        seconds.append(time.perf_counter() - start)
        x_h, x_b = env.geometry.x_h, env.geometry.x_b
        for r in RADII:
            violations[r].append(geometric_violations(np.array(palms), x_h, x_b, r))
        success.append(episode.success)
        lift.append(stats["lift_step"] if stats["lift_step"] is not None else np.nan)
        success_steps.append(stats["success_steps"])
        env_violations.append(stats["violations"])
        regrasps.append(expert.regrasps)

    success_arr = np.array(success)
    failed = np.flatnonzero(~success_arr) + args.first_seed
    print(f"episodes {args.episodes} (seeds {args.first_seed}..{args.first_seed + args.episodes - 1})")
    print(f"episode success        {100 * success_arr.mean():.1f} %   (goal >= 80 %)   failed seeds {failed.tolist()}")
    print("violations / episode   " + "   ".join(f"r={r:.2f}: {np.mean(violations[r]):.1f}" for r in RADII))
    print(f"  env's own count at r={env.constraint.radius:.2f}: {np.mean(env_violations):.1f}")
    print(f"steps to lift-off      mean {np.nanmean(lift):.1f}, max {np.nanmax(lift):.0f}")
    print(f"steps at the target    mean {np.mean(success_steps):.1f}, min {np.min(success_steps)}")
    print(f"re-grasps              {int(np.sum(regrasps))} in all")
    print(
        f"time per episode       {1000 * np.mean(seconds):.1f} ms ({200 / np.mean(seconds):.0f} env steps/s, "
        "expert included; the expert's own share "
        f"{1e6 * act_seconds[0] / (200 * args.episodes):.0f} us/step)"
    )


if __name__ == "__main__":
    main()
