"""Shield overhead in the rollout service (issue 6): env steps/s with the shield on versus off, same run, same
worker and environment counts, iterations interleaved (off, on, off, on, ...) so machine load hits both alike.

    python benchmarks/bench_shield_overhead.py [--policies bc trained] [--policy-file RUN/policy.safetensors]
        [--episodes 64] [--rounds 6] [--radius 0.05] [--bc-params /tmp/bc.npz] [--set shield.KEY=VALUE]
        [--split-only] [--split-episodes 3]

Two RolloutPools (2 workers x 8 envs each, as `dexsafe train`) live side by side; only one samples at a time.
Actions are sampled as in training (policy mean + its std). Reported per policy: median steps/s off and on,
the slowdown (goal <= 5 %: the median over rounds of each round's back-to-back off/on ratio, and its range),
the measured violations (% of constrained steps with cost > 0, from the
environment), and the shield's telemetry (intervention rate, statuses, per-call time p50/p99). Policies:
`init` (a fresh learner's policy), `bc` (behaviour cloning on 25 scripted-expert demos, the paper's recipe, built
on first use and cached with --bc-params), `start` (the behaviour-cloned policy a default run starts RL from: 200
demos, std from the residuals), `trained` (--policy-file).

Then, in one process, what the slowdown is made of (`decompose`, on the workers' `BatchedRelocateEnv`): the
changed trajectory (the shielded hand stays near the ball: more contacts), which is not the shield's compute,
and the shield's cost on the same trajectory (goal <= 5 %), split into its compiled call and the rest.
"""

from __future__ import annotations

import argparse
import os
import statistics
from pathlib import Path

import numpy as np

from service.task import ACT_DIM, OBS_DIM

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")


def policy_params(name: str, policy_file: Path | None, bc_cache: Path | None) -> dict[str, np.ndarray]:
    from learner.config import BCConfig, LearnerConfig
    from learner.learner import Learner

    if name == "init":
        return dict(Learner(OBS_DIM, ACT_DIM, LearnerConfig(), seed=0).numpy_params())
    if name == "trained":
        from learner.policy_io import load_policy

        if policy_file is None:
            raise SystemExit("--policies trained needs --policy-file RUN_DIR/policy.safetensors")
        params, _ = load_policy(policy_file)
        return dict(params)
    if name == "start":  # what every default run starts RL from: its behaviour-cloned policy (the driver's way)
        from service.config import load_config
        from service.demos.cache import resolve_demos

        config = load_config(None)
        learner = Learner(OBS_DIM, ACT_DIM, config.learner, seed=config.seed)
        learner.behaviour_clone(*resolve_demos(config).flat(), config.bc)
        return dict(learner.numpy_params())
    if bc_cache is not None and bc_cache.exists():
        with np.load(bc_cache) as f:
            return {k: f[k] for k in f.files}
    from service.demos import generate_demos

    learner = Learner(OBS_DIM, ACT_DIM, LearnerConfig(), seed=0)
    learner.behaviour_clone(*generate_demos(25, seed=0).flat(), BCConfig())
    params = dict(learner.numpy_params())
    if bc_cache is not None:
        np.savez(bc_cache, **params)
    return params


def decompose(params: dict[str, np.ndarray], radius: float, episodes: int = 3, num_envs: int = 8) -> dict[str, float]:
    """Where the slowdown comes from, in one process, as a worker steps (µs per env step): three batched
    environments of `num_envs` (`BatchedRelocateEnv`, what a worker runs), stepped in turn at every step (the
    order rotates), so machine load hits all alike: `off` (no shield, its own trajectory), `shielded` (the
    shield in one compiled call for all) and `replay` (no shield, executing the shielded set's actions of the
    same step, so always after `shielded`: the shielded trajectory, checked bit for bit). So replay / off is
    what the changed trajectory costs (more contacts when the hand stays near the ball: not the shield's
    compute) and shielded / replay the shield's cost on the same trajectory; of that, `call` is the compiled
    call itself (`CompiledPredictiveShield.decide_many`: the refreshes' mj_solveM, every row, the tally),
    `shield` the batched environment's whole shield part of the step (`BatchedRelocateEnv._shield`: the call and
    the Python around it), and what is left of the difference is the rest of the step run slower (the physics
    and the copies out of MjData on caches the shield's code and data took; `physics_*`: each set's time in
    `mj_step`, so physics_shielded − physics_replay is the physics' part of it). `niter_off` / `niter_on`:
    MuJoCo's constraint-solver iterations (the last substep's `solver_niter`) per env step on the unshielded and
    on the shielded trajectory, which is where a changed trajectory costs time."""
    import time

    from learner.networks import NumpyPolicy
    from service.task.batched_env import BatchedRelocateEnv
    from shield.config import ConstraintConfig, ShieldConfig

    policy = NumpyPolicy(params)
    constraint = ConstraintConfig(radius=radius)
    sets = {
        "off": BatchedRelocateEnv(num_envs, constraint),
        "shielded": BatchedRelocateEnv(num_envs, constraint, shield=ShieldConfig(enabled=True)),
        "replay": BatchedRelocateEnv(num_envs, constraint),
    }
    compiled = sets["shielded"].compiled
    assert compiled is not None
    inner = compiled.decide_many  # the one compiled call of a step (`shield_step`: refreshes, rows, tally)
    spent = {"off": 0.0, "shielded": 0.0, "replay": 0.0, "call": 0.0, "shield": 0.0}
    niter = {"off": 0, "replay": 0}

    def timed_call(*args):  # type: ignore[no-untyped-def]
        t0 = time.perf_counter()
        codes = inner(*args)
        spent["call"] += time.perf_counter() - t0
        return codes

    compiled.decide_many = timed_call  # type: ignore[method-assign]
    whole = sets["shielded"]._shield  # the batched environment's whole shield part of a step, the call included

    def timed_shield(executed):  # type: ignore[no-untyped-def]
        t0 = time.perf_counter()
        whole(executed)
        spent["shield"] += time.perf_counter() - t0

    sets["shielded"]._shield = timed_shield  # type: ignore[method-assign]
    # the order rotates; `replay` needs this step's shielded actions, so it always comes after `shielded`
    orders = [("off", "shielded", "replay"), ("shielded", "replay", "off"), ("shielded", "off", "replay")]
    steps = 0
    for e in range(episodes):
        for env in sets.values():
            for k in range(num_envs):
                env.reset(k, 1000 * e + k)
        rng = np.random.default_rng(e)
        for t in range(200):  # the horizon; these episodes do not terminate early
            noise = rng.standard_normal((num_envs, 30)).astype(np.float32) * policy.std
            actions = {key: policy.mean(sets[key].obs) + noise for key in ("off", "shielded")}
            for key in orders[t % 3]:
                env = sets[key]
                t0 = time.perf_counter()
                env.step(sets["shielded"].executed if key == "replay" else actions[key])
                spent[key] += time.perf_counter() - t0
                if key in niter:
                    niter[key] += sum(int(x.data.solver_niter[0]) for x in env.envs)
            if not np.array_equal(sets["replay"].obs, sets["shielded"].obs):
                raise RuntimeError(f"decompose: the replay left the shielded trajectory (episode {e}, step {t})")
            steps += num_envs
    out = {k: 1e6 * v / steps for k, v in spent.items()}
    physics = {f"physics_{k}": 1e6 * env.take_physics_seconds() / steps for k, env in sets.items()}
    return out | physics | {"niter_off": niter["off"] / steps, "niter_on": niter["replay"] / steps}


def violation_pct(result) -> float:  # type: ignore[no-untyped-def]
    violating = sum(r.violating_steps for r in result.records)
    constrained = sum(r.constrained_steps for r in result.records)
    return 100.0 * violating / max(constrained, 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--policies", nargs="+", default=["init", "bc"], choices=["init", "bc", "start", "trained"])
    parser.add_argument("--policy-file", type=Path, default=None)
    parser.add_argument("--bc-params", type=Path, default=None)
    parser.add_argument("--episodes", type=int, default=64, help="episodes per measured iteration")
    parser.add_argument("--rounds", type=int, default=6, help="interleaved (off, on) iteration pairs")
    parser.add_argument("--radius", type=float, default=0.05)
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override of the 'on' run")
    parser.add_argument("--split-only", action="store_true", help="only the one-process split (no Ray pools)")
    parser.add_argument("--split-episodes", type=int, default=3, help="episodes of 8 environments in the split")
    args = parser.parse_args()
    if not args.split_only:
        pooled(args)
    split(args)


def pooled(args: argparse.Namespace) -> None:
    """The slowdown in the rollout service: two pools, off and on, iterations interleaved."""

    from service.config import load_config
    from service.rollout import cluster
    from service.rollout.pool import RolloutPool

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
        f"{'policy':<8} {'off st/s':>9} {'on st/s':>9} {'slower: median of rounds (range)':>7} | "
        f"{'viol% off':>9} {'viol% on':>8} | "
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
        # per round, off and on ran back to back: their ratio cancels the machine's slow drifts, which the
        # ratio of the two medians does not (this machine's physics speed wanders by 2x within minutes)
        paired = sorted(100 * (1 - b / a) for a, b in zip(rates["off"], rates["on"], strict=True))
        m = tele.metrics() if tele is not None else {}
        print(
            f"{name:<8} {off:>9.0f} {on:>9.0f} {statistics.median(paired):>6.1f}% "
            f"({paired[0]:.1f} to {paired[-1]:.1f}) | {statistics.mean(viol['off']):>8.2f}% "
            f"{statistics.mean(viol['on']):>7.2f}% | {m.get('shield/intervention_rate', 0):>6.3f} "
            f"{m.get('shield/status_projected', 0):>5.0f} {m.get('shield/status_recovering', 0):>6.0f} "
            f"{m.get('shield/status_fallback', 0):>5.0f}  {m.get('shield/solve_us_p50', 0):.0f}/"
            f"{m.get('shield/solve_us_p99', 0):.0f}"
        )
    for pool in pools.values():
        pool.shutdown()
    cluster.shutdown()


def split(args: argparse.Namespace) -> None:
    """The replay-matched split in one process (`decompose`)."""
    print("\nin one process, batched environments of 8 (µs per env step): what the slowdown is made of")
    print(
        f"{'policy':<8} {'off':>7} {'replay':>7} {'shielded':>8} {'call':>6} | trajectory (replay/off)  "
        "shield on the same trajectory (shielded/replay; goal <= 5 %): total = the compiled call + the Python "
        "around it (the batched env's shield part) + the rest of the step slower (colder caches; [of which the "
        "physics]) | solver iterations off -> on"
    )
    for name in args.policies:
        d = decompose(policy_params(name, args.policy_file, args.bc_params), args.radius, args.split_episodes)
        total, call = 100 * (d["shielded"] / d["replay"] - 1), 100 * d["call"] / d["replay"]
        around = 100 * (d["shield"] - d["call"]) / d["replay"]
        physics = 100 * (d["physics_shielded"] - d["physics_replay"]) / d["replay"]
        print(
            f"{name:<8} {d['off']:>7.1f} {d['replay']:>7.1f} {d['shielded']:>8.1f} {d['call']:>6.1f} | "
            f"{100 * (d['replay'] / d['off'] - 1):>+22.1f}%  {total:>+10.1f}% = {call:.1f}% + {around:.1f}% + "
            f"{total - call - around:.1f}% [{physics:+.1f}%] | {d['niter_off']:.2f} -> {d['niter_on']:.2f}"
        )


if __name__ == "__main__":
    main()
