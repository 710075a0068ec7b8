"""Shield benchmark: measured violations (from the environment's info, not the shield's prediction) with the
shield off and on, roll-out throughput off vs on, and per-solve times of every solver.

    python benchmarks/bench_shield.py [--episodes 3] [--radii 0.03 0.05 0.10]
        [--policies random random_translation expert bc] [--bc-params /tmp/bc.npz] [--set relinearize_tol=0.2]

Every shield setting runs in the same process on the same episode seeds, interleaved episode by episode (the
order rotates), so machine load hits all settings alike. Throughput is reported for the whole roll-out loop
(policy + step, what a worker does) and for `env.step` alone. When the shield changes what the policy does,
those ratios also measure a different trajectory (holding the ball means more contacts: slower physics), so the
shield's own time is measured too (`shield µs/st`, and `ovh`: its share of the loop on the same trajectory).

Policies: `random` (uniform 30-D actions), `random_translation` (random ARTx/y/z, every other joint held),
`expert` (`service.task.expert.ScriptedExpert`), `bc` (behaviour cloning on 25 expert demos, mean action; built on
first use, ~1 min, cached with --bc-params).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from service.config import apply_override
from service.task import ACT_DIM, OBS_DIM
from service.task.env import ConstrainedRelocateEnv
from service.task.shielded import ShieldedEnv
from shield.config import ShieldConfig
from shield.projection import INSIDE_TOL, QpData, bounds_as_rows, build_qp, make_solver

Act = Callable[[ConstrainedRelocateEnv, np.ndarray, np.random.Generator], np.ndarray]


@dataclass
class Policy:
    """`act(env, obs, rng) -> action [30]`; `reset(env)` after every env.reset (for stateful policies)."""

    act: Act
    reset: Callable[[ConstrainedRelocateEnv], None] = lambda env: None


def random_policy() -> Policy:
    return Policy(lambda env, obs, rng: rng.uniform(-1, 1, 30))


def random_translation() -> Policy:
    """Random translation actions, every other joint held where it is."""

    def act(env: ConstrainedRelocateEnv, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        a = env.hold_action()
        a[:3] = rng.uniform(-1, 1, 3)
        return a

    return Policy(act)


def expert_policy() -> Policy:
    from service.task.expert import ScriptedExpert

    expert = ScriptedExpert()
    return Policy(lambda env, obs, rng: expert.act(env), expert.reset)


def bc_policy(cache: Path | None = None) -> Policy:
    """Behaviour cloning on 25 scripted-expert demos (seed 0), executed as the policy's mean action."""
    from learner.networks import NumpyPolicy

    if cache is not None and cache.exists():
        with np.load(cache) as f:
            params = {k: f[k] for k in f.files}
    else:
        from learner.config import BCConfig, LearnerConfig
        from learner.learner import Learner
        from service.demos import generate_demos

        demos = generate_demos(25, seed=0)
        learner = Learner(OBS_DIM, ACT_DIM, LearnerConfig(), seed=0)
        learner.behaviour_clone(*demos.flat(), BCConfig())
        params = dict(learner.numpy_params())
        if cache is not None:
            np.savez(cache, **params)
    policy = NumpyPolicy(params)
    return Policy(lambda env, obs, rng: np.asarray(policy.mean(obs[None])[0], dtype=np.float64))


def trained_policy(path: Path) -> Policy:
    """A trained dexsafe policy (`RUN_DIR/policy.safetensors`), executed as its mean action."""
    from learner.networks import NumpyPolicy
    from learner.policy_io import load_policy

    params, _ = load_policy(path)
    policy = NumpyPolicy(params)
    return Policy(lambda env, obs, rng: np.asarray(policy.mean(obs[None])[0], dtype=np.float64))


POLICIES: dict[str, Callable[[], Policy]] = {
    "random": random_policy,
    "random_translation": random_translation,
    "expert": expert_policy,
    "bc": bc_policy,
}


def run_interleaved(
    radius: float, configs: dict[str, ShieldConfig], policy: Policy, episodes: int, seed: int = 0
) -> dict[str, dict[str, float]]:
    """Roll out `episodes` episodes per setting, interleaved; violations: steps with cost > 0 (env info)."""
    envs = {
        k: ShieldedEnv(ConstrainedRelocateEnv(radius=radius, nonfinite_action="hold"), c) for k, c in configs.items()
    }
    shield_time = dict.fromkeys(envs, 0.0)
    for name, env in envs.items():  # time the shield's own work inside step(): robust to changed trajectories
        env.shield_action = _timed(env.shield_action, shield_time, name)  # type: ignore[method-assign]
    stats = {
        k: dict.fromkeys(("violating", "constrained", "steps", "success", "t_policy", "t_step"), 0.0) for k in envs
    }
    names = list(envs)
    for episode in range(episodes):
        order = names[episode % len(names) :] + names[: episode % len(names)]
        for name in order:
            env, s = envs[name], stats[name]
            rng = np.random.default_rng(seed + episode)  # the same random actions for every setting
            obs, _ = env.reset(seed=seed + episode)
            policy.reset(env.base)
            done = False
            info: dict[str, Any] = {}
            while not done:
                t0 = time.perf_counter()
                a = policy.act(env.base, obs, rng)
                t1 = time.perf_counter()
                obs, _, terminated, truncated, info = env.step(a)
                t2 = time.perf_counter()
                s["t_policy"] += t1 - t0
                s["t_step"] += t2 - t1
                done = terminated or truncated
                s["steps"] += 1
                s["constrained"] += bool(info["constraint_active"])
                s["violating"] += info["cost"] > 0
            s["success"] += bool(info["episode_success"])
    out = {}
    for name, s in stats.items():
        row = {
            "violations_per_episode": s["violating"] / episodes,
            "violation_pct_of_constrained": 100.0 * s["violating"] / max(s["constrained"], 1),
            "constrained_per_episode": s["constrained"] / episodes,
            "success": s["success"] / episodes,
            "loop_steps_per_s": s["steps"] / (s["t_policy"] + s["t_step"]),
            "env_steps_per_s": s["steps"] / s["t_step"],
            "shield_us_per_step": 1e6 * shield_time[name] / s["steps"],
            # the shield's share of the loop, measured on this setting's own trajectory
            "shield_overhead_pct": 100 * shield_time[name] / (s["t_policy"] + s["t_step"] - shield_time[name]),
        }
        if configs[name].enabled:
            row.update(envs[name].telemetry.metrics())
        out[name] = row
        envs[name].close()
    return out


def _timed(fn: Callable[..., Any], acc: dict[str, float], key: str) -> Callable[..., Any]:
    def wrapper(*args: Any) -> Any:
        start = time.perf_counter()
        out = fn(*args)
        acc[key] += time.perf_counter() - start
        return out

    return wrapper


def record_qps(policy: Policy, config: ShieldConfig, n: int = 200, radius: float = 0.05, seed: int = 0) -> list[QpData]:
    """The default shield's first QP (8 decisions, hard horizons 1-3, soft 6 and 9) wherever the commanded
    prediction is outside, along `policy`'s roll-outs with the shield on: the problems the solvers really meet."""
    env = ShieldedEnv(ConstrainedRelocateEnv(radius=radius), config.model_copy(update={"backend": "python"}))
    shield = env.shield
    rows = config.sides + 2
    rng = np.random.default_rng(seed)
    problems: list[QpData] = []
    episode = 0
    while len(problems) < n and episode < 50:
        obs, _ = env.reset(seed=seed + episode)
        policy.reset(env.base)
        episode += 1
        for _ in range(200):
            a = np.clip(policy.act(env.base, obs, rng), -1, 1)
            amap = env.action_map.at(env.base.data, a)
            env.sync_polytope()
            poly = env.face.polytope(env.slot)
            a0 = a[env._dec]
            if np.max(poly.A @ amap(a0) - poly.b) > INSIDE_TOL:
                hard = config.hard_horizons or shield.k
                soft_rows = rows * (shield.k - hard) if hard < shield.k else 0
                problems.append(
                    build_qp(
                        a0,
                        shield.weights,
                        amap,
                        poly,
                        slack=False,
                        soft_rows=soft_rows,
                        soft_penalty=config.soft_penalty,
                    )
                )
            obs, _, term, trunc, info = env.step(a)
            if term or trunc or not info["constraint_active"] or len(problems) >= n:
                break
    env.close()
    return problems


def solver_times(problems: list[QpData], config: ShieldConfig, passes: int = 5) -> dict[str, tuple[float, float]]:
    """p50/p99 µs per solve for each solver: per problem the median over `passes` in-order sweeps (OSQP warm-
    starts from the previous problem, as in a roll-out). `compiled` is shield/kernel/qp.py's active-set method
    called from Python (its dispatch included); inside a roll-out it runs within one compiled call per step."""
    from shield.kernel import qp as compiled

    n = problems[0].P.shape[0] - 1
    m = problems[0].G.shape[0]
    out = {}
    for name in ("osqp", "closed_form", "compiled", "qpsolvers"):
        if name == "compiled":

            def solve(qp: QpData) -> None:
                G, h = bounds_as_rows(qp)
                compiled.active_set_qp(qp.P, qp.q, G, h)

        else:
            solver = make_solver(config.model_copy(update={"solver": name}), m, n)
            solve = solver.solve  # type: ignore[assignment]
        times = np.zeros((passes, len(problems)))
        for k in range(passes):
            for i, qp in enumerate(problems):
                start = time.perf_counter()
                solve(qp)
                times[k, i] = (time.perf_counter() - start) * 1e6
        per_problem = np.median(times, axis=0)
        out[name] = (float(np.percentile(per_problem, 50)), float(np.percentile(per_problem, 99)))
    return out


def main() -> None:
    import warnings

    warnings.filterwarnings("ignore")
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--radii", type=float, nargs="+", default=[0.03, 0.05, 0.10])
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=[*POLICIES, "trained"])
    parser.add_argument("--policy-file", type=Path, default=None, help="policy.safetensors for --policies trained")
    parser.add_argument(
        "--settings",
        nargs="+",
        default=["off", "default"],
        choices=["off", "default", "python", "translation", "no_relinearize", "steady", "steady_osqp"],
    )
    parser.add_argument("--lead-time", type=float, default=ShieldConfig().lead_time)
    parser.add_argument("--margin", type=float, default=ShieldConfig().margin)
    parser.add_argument("--bc-params", type=Path, default=None, help="cache file (.npz) for the BC policy")
    parser.add_argument("--no-solver-times", action="store_true")
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="shield key of every shielded setting"
    )
    args = parser.parse_args()
    tree = ShieldConfig(enabled=True, lead_time=args.lead_time, margin=args.margin).model_dump(mode="json")
    for assignment in args.set:
        tree = apply_override(tree, assignment)
    try:
        on = ShieldConfig.model_validate(tree)
    except ValidationError as e:
        parser.error(f"--set: {e}")
    steady = {"predict": "steady_state", "joints": "translation", "solver": "closed_form"}
    all_settings = {
        "off": ShieldConfig(enabled=False),
        # the default: palm chain (8 decisions), dynamics prediction, compiled
        "default": on,
        "python": on.model_copy(update={"backend": "python"}),  # the reference implementation
        "translation": on.model_copy(update={"joints": "translation"}),  # the three slides only
        "no_relinearize": on.model_copy(update={"relinearize": 0}),
        "steady": on.model_copy(update=steady),  # issue 6's steady-state map
        "steady_osqp": on.model_copy(update={**steady, "solver": "osqp"}),
    }
    configs = {k: all_settings[k] for k in args.settings}
    print(f"shield config (on): {on.model_dump()}")
    print(
        f"{'policy':<18} {'r':>4} {'setting':<11} | {'viol/ep':>7} {'% constr':>8} {'constr/ep':>9} "
        f"{'succ':>4} | {'loop st/s':>9} {'slower':>6} {'env st/s':>8} {'slower':>6} | "
        "shield µs/st ovh | interv  recov fallb  solve p50/p99 µs"
    )
    for pname in args.policies:
        if pname == "trained":
            if args.policy_file is None:
                parser.error("--policies trained needs --policy-file RUN_DIR/policy.safetensors")
            policy = trained_policy(args.policy_file)
        else:
            policy = bc_policy(args.bc_params) if pname == "bc" else POLICIES[pname]()
        for r in args.radii:
            rows = run_interleaved(r, configs, policy, args.episodes)
            base = rows.get("off")
            for name, row in rows.items():
                slow_loop = 100 * (1 - row["loop_steps_per_s"] / base["loop_steps_per_s"]) if base else 0.0
                slow_env = 100 * (1 - row["env_steps_per_s"] / base["env_steps_per_s"]) if base else 0.0
                tele = (
                    f"{row['shield/intervention_rate']:>6.3f} {row['shield/status_recovering']:>6.0f} "
                    f"{row['shield/status_fallback']:>5.0f}  {row['shield/solve_us_p50']:.0f}/"
                    f"{row['shield/solve_us_p99']:.0f}"
                    if "shield/steps" in row
                    else ""
                )
                print(
                    f"{pname:<18} {r:>4.2f} {name:<11} | {row['violations_per_episode']:>7.1f} "
                    f"{row['violation_pct_of_constrained']:>7.2f}% {row['constrained_per_episode']:>9.1f} "
                    f"{row['success']:>4.2f} | {row['loop_steps_per_s']:>9.0f} {slow_loop:>5.1f}% "
                    f"{row['env_steps_per_s']:>8.0f} {slow_env:>5.1f}% | {row['shield_us_per_step']:>9.1f} "
                    f"{row['shield_overhead_pct']:>4.1f}% | {tele}"
                )
    if args.no_solver_times:
        return
    print("per-solve time on the default shield's QPs met in roll-outs (r = 0.05, shield on), µs p50 / p99:")
    for label, pol in (("bc", bc_policy(args.bc_params)), ("random", random_policy())):
        problems = record_qps(pol, on)
        for name, (p50, p99) in solver_times(problems, on).items():
            print(f"  {label:<8} {name:<12} {p50:8.1f} {p99:8.1f}  (n={len(problems)})")


if __name__ == "__main__":
    main()
