"""Roll-out throughput, side by side in one run (issue 4), and the sampling / learner split of an iteration.

    (a) physics limit: raw mujoco.mj_step x frame_skip on the relocate model, one process per core, replaying
        the controls of the same kind of episodes as (d) (same policy, same reset distribution)
    (b) a plain single-process gymnasium loop (dexsafe env, numpy policy in the loop)
    (c) gymnasium's AsyncVectorEnv, one process per core (numpy policy in the main process)
    (d) the dexsafe rollout service: one Ray worker per core, each stepping a `BatchedRelocateEnv` of
        envs_per_worker environments with its batched numpy policy

Prints env steps per second for each and the ratios d/a and d/c (goals: d/a >= 0.90 with the policy in the
loop, shield off; d/c >= 1.3 on 2 cores). d/a is the service's throughput as a share of the physics limit, the
unit to compare with other simulators' batched environments (issue 18: EnvPool's C++ Adroit reaches about
0.70 of the same limit on this machine). Then (e), where one worker's time goes, in this process: the physics,
the policy, the batched environment's vectorised pass, the resets, and the rest (the runner's bookkeeping,
controls, copies). Then one full training iteration of 40,000 steps (200 episodes x 200 steps): sampling vs
learner.

    python benchmarks/bench_rollout.py [--steps 20000] [--cores 2] [--skip-iteration] [--skip-split]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time

import numpy as np

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")


def _raw_worker(steps: int) -> float:
    """Seconds of raw mj_step for `steps` env steps of the same kind of episodes the service runs.

    The episodes are first played once with the same policy as (d) (fresh learner, sampled actions) to record
    their controls; then they are replayed from the same resets with only `mj_step` on the clock. Replaying
    the recorded controls reproduces the trajectories exactly, so (a) and (d) pay for the same physics.
    """
    import mujoco

    from service.env import ConstrainedRelocateEnv

    _, policy = _policy()
    env = ConstrainedRelocateEnv()
    model, data = env.model, env.data
    rng = np.random.default_rng(0)
    episodes = max(1, steps // 200)
    controls = []
    for e in range(episodes):
        obs, _ = env.reset(seed=e)
        ctrl = np.zeros((200, model.nu))
        for t in range(200):
            action = policy.mean(obs[None])[0] + rng.standard_normal(30).astype(np.float32) * policy.std
            obs, *_ = env.step(action)
            ctrl[t] = data.ctrl
        controls.append(ctrl)
    best = float("inf")
    for _ in range(3):  # best of three replays, as (d) is the best of three iterations
        seconds = 0.0
        for e in range(episodes):
            env.reset(seed=e)
            for c in controls[e]:
                data.ctrl[:] = c
                start = time.perf_counter()
                mujoco.mj_step(model, data, nstep=env.frame_skip)
                seconds += time.perf_counter() - start
        best = min(best, seconds)
    return best


def physics_limit(steps: int, cores: int) -> float:
    # Each process times its own stepping loop (not its start-up and imports); the limit is the sum of rates.
    per_process = steps // cores
    with mp.get_context("spawn").Pool(cores) as pool:
        seconds = pool.map(_raw_worker, [per_process] * cores)
    return sum(per_process / s for s in seconds)


def _policy():
    from learner.config import LearnerConfig
    from learner.learner import Learner
    from learner.networks import NumpyPolicy

    learner = Learner(39, 30, LearnerConfig(), seed=0)
    return learner.numpy_params(), NumpyPolicy(learner.numpy_params())


def plain_loop(steps: int) -> float:
    import gymnasium

    import service  # noqa: F401  (registers the env)

    _, policy = _policy()
    env = gymnasium.make("dexsafe/ConstrainedRelocate-v0")
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        action = policy.mean(obs[None])[0] + rng.standard_normal(30).astype(np.float32) * policy.std
        obs, _, term, trunc, _ = env.step(action)
        if term or trunc:
            obs, _ = env.reset()
    return steps / (time.perf_counter() - start)


def _make_env():
    from service.env import ConstrainedRelocateEnv

    return ConstrainedRelocateEnv()


def async_vector(steps: int, cores: int) -> float:
    import gymnasium

    _, policy = _policy()
    envs = gymnasium.vector.AsyncVectorEnv([_make_env for _ in range(cores)], context="spawn")
    rng = np.random.default_rng(0)
    obs, _ = envs.reset(seed=0)
    calls = steps // cores
    start = time.perf_counter()
    for _ in range(calls):
        actions = policy.mean(obs) + rng.standard_normal((cores, 30)).astype(np.float32) * policy.std
        obs, *_ = envs.step(actions)
    wall = time.perf_counter() - start
    envs.close()
    return calls * cores / wall


def rollout_service(steps: int, cores: int, envs_per_worker: int) -> tuple[float, object]:
    from service import cluster
    from service.config import load_config
    from service.pool import RolloutPool

    cluster.connect(num_cpus=cores)
    config = load_config(None, [f"rollout.num_workers={cores}", f"rollout.envs_per_worker={envs_per_worker}"])
    params, _ = _policy()
    pool = RolloutPool(config)
    pool.run_iteration(params, 0, num_episodes=2 * cores * envs_per_worker)  # warm-up
    episodes = max(1, steps // 200)
    # Best of three iterations: one iteration is a few seconds, and a shared machine's hiccups land on one.
    rates = [r.steps / r.seconds for r in (pool.run_iteration(params, i, num_episodes=episodes) for i in (1, 2, 3))]
    return max(rates), pool


def worker_split(steps: int, envs_per_worker: int) -> dict[str, float]:
    """Seconds per env step of one `RolloutRunner` in this process, by part (timers wrapped around mj_step,
    the policy's forward pass, `TaskBatch.evaluate` and the resets; each wrapper adds ~0.3 µs per call)."""
    import mujoco

    from learner.networks import NumpyPolicy
    from service.batched_env import BatchedRelocateEnv
    from service.config import load_config
    from service.rollout import RolloutRunner
    from service.task import TaskBatch

    spent = {"physics": 0.0, "policy": 0.0, "env pass": 0.0, "resets": 0.0}
    patched = [(mujoco, "mj_step", "physics"), (NumpyPolicy, "mean", "policy"), (TaskBatch, "evaluate", "env pass"),
               (BatchedRelocateEnv, "reset", "resets")]  # fmt: skip
    originals = [getattr(owner, name) for owner, name, _ in patched]

    def timer(fn, key):  # type: ignore[no-untyped-def]
        def timed(*args, **kwargs):  # type: ignore[no-untyped-def]
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            spent[key] += time.perf_counter() - t0
            return out

        return timed

    params, _ = _policy()
    runner = RolloutRunner(load_config(None, [f"rollout.envs_per_worker={envs_per_worker}"]))
    runner.run(params, 0, list(range(envs_per_worker)))  # warm-up
    for (owner, name, key), fn in zip(patched, originals, strict=True):
        setattr(owner, name, timer(fn, key))
    try:
        t0 = time.perf_counter()
        result = runner.run(params, 1, list(range(max(envs_per_worker, steps // 200))))
        wall = time.perf_counter() - t0
    finally:
        for (owner, name, _), fn in zip(patched, originals, strict=True):
            setattr(owner, name, fn)
    out = {k: v / result.steps for k, v in spent.items()}
    return out | {"rest": wall / result.steps - sum(out.values()), "total": wall / result.steps}


def training_iteration(pool, config_overrides=()) -> dict[str, float]:
    from learner.batch import Batch
    from learner.learner import Learner
    from service.config import load_config

    config = load_config(None, list(config_overrides))
    learner = Learner(39, 30, config.learner, seed=0)
    t0 = time.perf_counter()
    result = pool.run_iteration(learner.numpy_params(), 4, num_episodes=200)
    t_sample = time.perf_counter() - t0
    batch = Batch.from_episodes([r.episode for r in result.records])
    update = learner.update(batch)
    t_learn = time.perf_counter() - t0 - t_sample
    return {
        "steps": batch.num_steps,
        "sampling_s": t_sample,
        "learner_s": t_learn,
        "policy_step_s": update.time_policy_step,
        "value_fit_s": update.time_value_fit,
        "cost_value_fit_s": update.time_cost_value_fit,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--steps", type=int, default=20000, help="env steps per measurement")
    parser.add_argument("--cores", type=int, default=os.cpu_count() or 2)
    parser.add_argument("--envs-per-worker", type=int, default=8)
    parser.add_argument("--skip-iteration", action="store_true")
    parser.add_argument("--skip-split", action="store_true", help="skip (e), the split of one worker's time")
    args = parser.parse_args()

    print(f"{args.steps} env steps per measurement, {args.cores} cores")
    a = physics_limit(args.steps, args.cores)
    print(f"(a) physics limit, raw mj_step, {args.cores} processes: {a:8.0f} steps/s (replayed episodes, best of 3)")
    b = plain_loop(args.steps // args.cores)
    print(f"(b) plain gymnasium loop, 1 process:            {b:8.0f} steps/s")
    c = async_vector(args.steps, args.cores)
    print(f"(c) gymnasium AsyncVectorEnv, {args.cores} processes:     {c:8.0f} steps/s")
    d, pool = rollout_service(args.steps, args.cores, args.envs_per_worker)
    print(f"(d) dexsafe rollout service, {args.cores} Ray workers:   {d:8.0f} steps/s (best of 3 iterations)")
    print(
        f"d/a = {d / a:.2f} (goal >= 0.90; EnvPool's C++ Adroit: about 0.70)   d/c = {d / c:.2f} (goal >= 1.3)   "
        f"d/b = {d / b:.2f}"
    )
    if not args.skip_split:
        split = worker_split(args.steps // args.cores, args.envs_per_worker)
        total = split.pop("total")
        parts = ", ".join(f"{k} {1e6 * v:.1f} ({100 * v / total:.0f} %)" for k, v in split.items())
        print(f"(e) one worker in this process, µs per env step: {1e6 * total:.1f} = {parts}")
    if not args.skip_iteration:
        it = training_iteration(pool)
        total = it["sampling_s"] + it["learner_s"]
        print(
            f"one CPO iteration of {it['steps']} steps: {total:.2f} s = sampling {it['sampling_s']:.2f} s + "
            f"learner {it['learner_s']:.2f} s ({100 * it['learner_s'] / total:.0f} % in the learner; policy "
            f"step {it['policy_step_s']:.2f} s, value fit {it['value_fit_s']:.2f} s, cost value fit "
            f"{it['cost_value_fit_s']:.2f} s). Authors' code: 18-34 s per iteration, 30-45 % in the learner."
        )
    pool.shutdown()


if __name__ == "__main__":
    main()
