"""Roll-out throughput, side by side in one run (issue 4), and the sampling / learner split of an iteration.

    (a) physics limit: raw mujoco.mj_step x frame_skip on the relocate model, one process per core, replaying
        the controls of the same kind of episodes as (d) (same policy, same reset distribution)
    (b) a plain single-process gymnasium loop (dexsafe env, numpy policy in the loop)
    (c) gymnasium's AsyncVectorEnv, one process per core (numpy policy in the main process)
    (d) the dexsafe rollout service: one Ray worker per core, each stepping a `BatchedRelocateEnv` of
        envs_per_worker environments with its batched numpy policy

(a) and (d) are measured in alternation, round after round, and d/a is the median of the rounds' ratios: a shared
machine's speed drifts by tens of per cent within minutes, and a few seconds apart both see the same machine.
`--envs-per-worker 8,16,32` compares the service at several batch sizes in the same rounds, and `--policies
fresh,bc,trained` several policies (a fresh learner's, the behaviour-cloned start of a TRPO run, a trained TRPO
policy; or policy files): each has its own (a), replaying its own episodes, and its own d/a.

Prints env steps per second for each and the ratios d/a and d/c (goals, issue 36: d/a >= 0.90 for a fresh
policy and the BC start, >= 0.95 for a trained one, shield off; d/c >= 1.3 on 2 cores). d/a is the service's
throughput as a share of the physics limit, the unit to compare with other simulators' batched environments
(issue 18: EnvPool's C++ Adroit reaches about 0.70 of the same limit on this machine). Then (e), where one
worker's CPU time goes, in this process: the physics, the policy, the batched environment's vectorised pass, the
resets, the runner's copies and the rest (the runner's loop, controls, the environment's copies). Then one full
training iteration of 40,000 steps (200 episodes x 200 steps): sampling vs learner.

    python benchmarks/bench_rollout.py [--steps 20000] [--cores 2] [--rounds 3] [--envs-per-worker 8[,16,...]]
                                       [--policies fresh[,bc,trained,RUN/policy.safetensors]]
                                       [--skip-iteration] [--skip-split] [--policy-file RUN/policy.safetensors]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from service.task import ACT_DIM, OBS_DIM

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")


# A physics process's state: its environment and the recorded controls of its episodes.
_ENV = None
_CONTROLS: list[np.ndarray] = []


def _record_controls(steps: int) -> int:
    """In a physics process: play `steps` env steps' worth of episodes once with the same policy as (d) (sampled
    actions) and keep their controls, so that replays pay for the same physics as (d)."""
    from service.task.env import ConstrainedRelocateEnv

    global _ENV
    _, policy = _policy()
    _ENV = env = ConstrainedRelocateEnv()
    rng = np.random.default_rng(0)
    _CONTROLS.clear()
    for e in range(max(1, steps // 200)):
        obs, _ = env.reset(seed=e)
        ctrl = np.zeros((200, env.model.nu))
        for t in range(200):
            action = policy.mean(obs[None])[0] + rng.standard_normal(30).astype(np.float32) * policy.std
            obs, *_ = env.step(action)
            ctrl[t] = env.data.ctrl
        _CONTROLS.append(ctrl)
    return len(_CONTROLS) * 200


def _replay(_: int) -> tuple[int, float]:
    """In a physics process: (steps, seconds of raw mj_step) replaying the recorded episodes from the same resets.
    Replaying the recorded controls reproduces the trajectories exactly; only `mj_step` is on the clock."""
    import mujoco

    env = _ENV
    model, data = env.model, env.data
    seconds = 0.0
    for e, controls in enumerate(_CONTROLS):
        env.reset(seed=e)
        for c in controls:
            data.ctrl[:] = c
            start = time.perf_counter()
            mujoco.mj_step(model, data, nstep=env.frame_skip)
            seconds += time.perf_counter() - start
    return len(_CONTROLS) * 200, seconds


def _use_policy_file(path: str) -> None:
    """A physics process's initializer: its policy is the file `path` (see `_policy`)."""
    os.environ[_POLICY_ENV] = path


class PhysicsLimit:
    """(a): one process per core, each replaying its recorded episodes; the limit is the sum of their rates
    (each process times its own stepping loop, not its start-up). `policy_file`: the policy whose episodes are
    replayed (default: the one `_policy` gives in this process's environment)."""

    def __init__(self, steps: int, cores: int, policy_file: Path | None = None) -> None:
        self.cores = cores
        init = (_use_policy_file, (str(policy_file),)) if policy_file is not None else (None, ())
        self.pool = mp.get_context("spawn").Pool(cores, initializer=init[0], initargs=init[1])
        self.pool.map(_record_controls, [steps // cores] * cores, chunksize=1)

    def measure(self) -> float:
        return sum(n / s for n, s in self.pool.map(_replay, range(self.cores), chunksize=1))

    def close(self) -> None:
        self.pool.close()
        self.pool.join()


def physics_limit(steps: int, cores: int) -> float:
    """The physics limit in env steps/s, best of three replays (for scripts that need only this number)."""
    physics = PhysicsLimit(steps, cores)
    try:
        return max(physics.measure() for _ in range(3))
    finally:
        physics.close()


#: With --policy-file, every measurement's policy (read from the environment, so the physics processes see it).
_POLICY_ENV = "DEXSAFE_BENCH_POLICY"
#: `--policies trained`: TRPO seed 123's final policy from the reproduction (as benchmarks/bench_rllib.py).
TRAINED = Path(__file__).parents[1] / "docs/results/repro/repro_learners/trials/trpo,seed=123/policy.safetensors"


def policy_file(name: str, folder: Path) -> Path:
    """`--policies`' `name` as a policy file (what the physics processes read): `fresh` (a fresh learner, seed 0),
    `bc` (the behaviour-cloned start of `dexsafe train trpo --set seed=123`, from the cached expert demos),
    `trained` (`TRAINED`), or a path."""
    from learner.config import LearnerConfig
    from learner.learner import Learner
    from learner.policy_io import save_policy

    if name not in ("fresh", "bc"):
        path = TRAINED if name == "trained" else Path(name)
        if not path.is_file():
            raise SystemExit(f"--policies: {name!r} is not fresh, bc, trained or a policy file")
        return path
    fresh = Learner(OBS_DIM, ACT_DIM, LearnerConfig(), seed=0)
    if name == "fresh":
        params = fresh.numpy_params()
    else:
        from service.config import load_config
        from service.rllib.bc import bc_start_params

        params = bc_start_params(load_config("trpo", ["seed=123"]))
    out = folder / f"{name}.safetensors"
    save_policy(out, params, fresh.policy_metadata())
    return out


def _policy():
    """The policy of every measurement: a fresh learner's, or the one --policy-file names (a trained policy's
    episodes grasp and carry the ball: more contacts, dearer physics)."""
    from learner.config import LearnerConfig
    from learner.learner import Learner
    from learner.networks import NumpyPolicy

    if os.environ.get(_POLICY_ENV):
        from learner.policy_io import load_policy

        params, _ = load_policy(Path(os.environ[_POLICY_ENV]))
    else:
        params = Learner(OBS_DIM, ACT_DIM, LearnerConfig(), seed=0).numpy_params()
    return params, NumpyPolicy(params)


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
    from service.task.env import ConstrainedRelocateEnv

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


def service_pool(cores: int, envs_per_worker: int, pin_cores: bool = False):  # type: ignore[no-untyped-def]
    """(d)'s pool: one Ray worker per core, each stepping `envs_per_worker` environments, warmed up; `pin_cores`:
    worker w pinned to core w (`RolloutPool(pin_cores=True)`)."""
    from service.config import load_config
    from service.rollout.pool import RolloutPool

    config = load_config(None, [f"rollout.num_workers={cores}", f"rollout.envs_per_worker={envs_per_worker}"])
    pool = RolloutPool(config, pin_cores=pin_cores)
    pool.run_iteration(_policy()[0], 0, num_episodes=2 * cores * envs_per_worker)  # warm-up
    return pool


def service_rate(pool, steps: int, iteration: int, params=None) -> tuple[float, float, float]:  # type: ignore[no-untyped-def]
    """(env steps/s, the physics' share of the workers' wall time: `time/physics` over workers x wall, the tasks'
    share of it: busy workers over workers x wall), with the policy `params` (default `_policy()`'s)."""
    r = pool.run_iteration(params or _policy()[0], iteration, num_episodes=max(1, steps // 200))
    wall = pool.num_workers * r.seconds
    return r.steps / r.seconds, r.physics_seconds / wall, r.busy_seconds / wall


def worker_split(steps: int, envs_per_worker: int, params=None) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """CPU seconds per env step of one `RolloutRunner` in this process, by part (timers wrapped around mj_step,
    the policy's forward pass, `TaskBatch.evaluate` or the compiled `kernels.step_out`, the resets and the
    runner's copies, `service.rollout.buffers`; each wrapper adds ~0.3 µs per call). CPU time of this thread
    (`time.thread_time`), not wall time: what the work costs, whatever else runs on the machine (which still slows
    it through the caches it shares)."""
    import mujoco

    from learner.networks import NumpyPolicy
    from service.config import load_config
    from service.rollout import buffers
    from service.rollout.runner import RolloutRunner
    from service.task import kernels
    from service.task.batch import TaskBatch
    from service.task.batched_env import BatchedRelocateEnv

    spent = {"physics": 0.0, "policy": 0.0, "env pass": 0.0, "resets": 0.0, "runner copies": 0.0}
    # The compiled environment (service.task.kernels) does TaskBatch.evaluate's work inside `step_out`, with the
    # copies out of the MjData: "env pass" times whichever of the two runs.
    patched = [(mujoco, "mj_step", "physics"), (NumpyPolicy, "mean", "policy"), (TaskBatch, "evaluate", "env pass"),
               (kernels, "step_out", "env pass"), (BatchedRelocateEnv, "reset", "resets"),
               (buffers, "observe", "runner copies"), (buffers, "act", "runner copies"),
               (buffers, "record", "runner copies")]  # fmt: skip
    originals = [getattr(owner, name) for owner, name, _ in patched]

    def timer(fn, key):  # type: ignore[no-untyped-def]
        def timed(*args, **kwargs):  # type: ignore[no-untyped-def]
            t0 = time.thread_time()
            out = fn(*args, **kwargs)
            spent[key] += time.thread_time() - t0
            return out

        return timed

    params = params or _policy()[0]
    runner = RolloutRunner(load_config(None, [f"rollout.envs_per_worker={envs_per_worker}"]))
    runner.run(params, 0, list(range(envs_per_worker)))  # warm-up
    for (owner, name, key), fn in zip(patched, originals, strict=True):
        setattr(owner, name, timer(fn, key))
    try:
        t0 = time.thread_time()
        result = runner.run(params, 1, list(range(max(envs_per_worker, steps // 200))))
        wall = time.thread_time() - t0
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
    learner = Learner(OBS_DIM, ACT_DIM, config.learner, seed=0)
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
    parser.add_argument("--envs-per-worker", default="8", help="environments per worker; a list compares, e.g. 8,16,32")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved (a), (d) measurement rounds")
    parser.add_argument(
        "--policies",
        default="fresh",
        help="policies measured side by side in the same rounds: fresh, bc, trained or policy files, e.g. "
        "fresh,bc,trained",
    )
    parser.add_argument(
        "--pin-cores",
        action="store_true",
        help="also measure (d) with worker w pinned to core w (RolloutPool(pin_cores=True)), in the same rounds",
    )
    parser.add_argument("--skip-iteration", action="store_true")
    parser.add_argument("--skip-split", action="store_true", help="skip (e), the split of one worker's time")
    parser.add_argument(
        "--policy-file",
        type=Path,
        help="measure (a)-(e) with this policy (RUN/policy.safetensors) instead of a fresh learner's (the same as "
        "--policies FILE, and (b), (c) with it too); the iteration keeps a fresh learner",
    )
    args = parser.parse_args()
    names = [str(args.policy_file)] if args.policy_file is not None else args.policies.split(",")
    if args.policy_file is not None:
        os.environ[_POLICY_ENV] = str(args.policy_file.resolve())
        _policy()  # a bad file fails here, before any process starts
    from learner.policy_io import load_policy

    folder = Path(tempfile.mkdtemp(prefix="bench_rollout_"))
    files = {name: policy_file(name, folder) for name in names}
    params = {name: load_policy(path)[0] for name, path in files.items()}

    ks = [int(k) for k in args.envs_per_worker.split(",")]
    print(f"{args.steps} env steps per measurement, {args.cores} cores, {args.rounds} interleaved rounds, "
          f"policies {', '.join(names)}")  # fmt: skip
    from service.rollout import cluster

    # Idle pools cost nothing, and only one runs at a time: a logical CPU count that lets all of them exist.
    pinnings = [False, True] if args.pin_cores else [False]
    cluster.connect(num_cpus=args.cores * len(ks) * len(pinnings))
    pools = {(k, pin): service_pool(args.cores, k, pin) for k in ks for pin in pinnings}
    physics = {name: PhysicsLimit(args.steps, args.cores, files[name]) for name in names}
    # A shared machine's speed drifts by tens of per cent within minutes: (a) and (d) are measured in alternation,
    # a few seconds apart, and each round gives its own ratio.
    cases = [(name, k, pin) for name in names for k in ks for pin in pinnings]
    a_rates: dict[str, list[float]] = {name: [] for name in names}
    d_rates: dict[tuple[str, int, bool], list[float]] = {c: [] for c in cases}
    ratios: dict[tuple[str, int, bool], list[float]] = {c: [] for c in cases}
    shares: dict[tuple[str, int, bool], list[float]] = {c: [] for c in cases}  # physics' share of the workers' time
    busy: dict[tuple[str, int, bool], list[float]] = {c: [] for c in cases}  # the tasks' share of the workers' time
    for i in range(args.rounds):
        for name, k, pin in cases:
            a_rates[name].append(physics[name].measure())
            rate, share, in_tasks = service_rate(pools[k, pin], args.steps, 1 + i, params[name])
            d_rates[name, k, pin].append(rate)
            shares[name, k, pin].append(share)
            busy[name, k, pin].append(in_tasks)
            ratios[name, k, pin].append(rate / a_rates[name][-1])
    for p in physics.values():
        p.close()
    b = plain_loop(args.steps // args.cores)
    print(f"(b) plain gymnasium loop, 1 process:            {b:8.0f} steps/s")
    c = async_vector(args.steps, args.cores)
    print(f"(c) gymnasium AsyncVectorEnv, {args.cores} processes:     {c:8.0f} steps/s")
    for name in names:
        a = float(np.median(a_rates[name]))
        print(f"policy {name}:")
        print(f"(a) physics limit, raw mj_step, {args.cores} processes: {a:8.0f} steps/s (median of "
              f"{len(a_rates[name])}; {min(a_rates[name]):.0f}-{max(a_rates[name]):.0f})")  # fmt: skip
        for case in [(name, k, pin) for k in ks for pin in pinnings]:
            k, pin = case[1:]
            d = float(np.median(d_rates[case]))
            r = ratios[case]
            pinned = ", pinned" if pin else ""
            print(f"(d) dexsafe rollout service, {args.cores} Ray workers x {k:2d} envs{pinned}: {d:8.0f} steps/s   "
                  f"d/a = {np.median(r):.2f} (rounds {min(r):.2f}-{max(r):.2f})   "
                  f"d/c = {d / c:.2f}   d/b = {d / b:.2f}")  # fmt: skip
            # Where (d)'s gap goes: the physics inside its workers per env step against (a)'s (the physics itself
            # slower there: contention), and the physics' share of the workers' wall time (the rest: the service).
            share, in_tasks = float(np.median(shares[case])), float(np.median(busy[case]))
            inside, alone = 1e6 * share * args.cores / d, 1e6 * args.cores / a
            print(f"    inside (d)'s workers: physics {inside:.1f} µs per env step against (a)'s {alone:.1f}; "
                  f"workers' wall time: physics {100 * share:.1f} %, in tasks {100 * in_tasks:.1f} %")  # fmt: skip
    print("goals: d/a >= 0.90 for a fresh policy and the BC start, >= 0.95 for a trained one (EnvPool's C++ "
          "Adroit: about 0.70); d/c >= 1.3")  # fmt: skip
    pool = pools[ks[0], False]
    for key, other in pools.items():
        if key != (ks[0], False):
            other.shutdown()
    if not args.skip_split:
        for name in names:
            split = worker_split(args.steps // args.cores, ks[0], params[name])
            total = split.pop("total")
            parts = ", ".join(f"{k} {1e6 * v:.1f} ({100 * v / total:.0f} %)" for k, v in split.items())
            print(f"(e) one worker in this process, policy {name}, CPU µs per env step: {1e6 * total:.1f} = {parts}")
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
