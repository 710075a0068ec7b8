"""The batched environment's own per-step work, compiled against numpy (issue 36, item 3).

One rollout worker's `BatchedRelocateEnv` (8 environments by default) steps whole 200-step episodes with a policy's
sampled actions, once with the step compiled (`service.task.kernels`, the default) and once with the numpy path
(`compiled=False`, and the single environments' resets in numpy too), alternating round after round in this one
process. Both step the same episodes from the same seeds with the same noise: their observations are the same bits,
so their physics is the same work (checked: the script stops if any round's observations differ).

Timed per env step: `BatchedRelocateEnv.step` without its physics (`_physics_step`, the K `mj_step` calls, wrapped by
a timer, the same in both), i.e. the shield (when on), the controls, the copies out of the MjData and
`TaskBatch.evaluate`; in CPU time of this thread (`time.thread_time`: what the work costs whatever else runs) and in
wall time. On the numpy path the K copies of the controls into the MjData are inside `_physics_step` (the kernel
writes them before it), so its figure is a little low. The policy's forward pass and the resets are outside the
timer. Prints each round, then the medians and the ratio numpy / compiled.

    python benchmarks/bench_task_step.py [--rounds 6] [--episodes 2] [--envs 8] [--policies fresh[,bc]] [--shield]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from service.task import ACT_DIM, OBS_DIM, batch
from service.task.batched_env import BatchedRelocateEnv

_PHYSICS = {"cpu": 0.0, "wall": 0.0}
_PHYSICS_STEP = BatchedRelocateEnv._physics_step


def _timed_physics_step(*args, **kwargs):  # type: ignore[no-untyped-def]
    c0, w0 = time.thread_time(), time.perf_counter()
    _PHYSICS_STEP(*args, **kwargs)
    _PHYSICS["cpu"] += time.thread_time() - c0
    _PHYSICS["wall"] += time.perf_counter() - w0


def policy_params(name: str) -> dict[str, np.ndarray]:
    """`fresh`: a new learner's (seed 0); `bc`: the behaviour-cloned start of `dexsafe train trpo --set seed=123`
    (cloned here from the cached expert demos: a minute or so)."""
    if name == "fresh":
        from learner.config import LearnerConfig
        from learner.learner import Learner

        return Learner(OBS_DIM, ACT_DIM, LearnerConfig(), seed=0).numpy_params()
    if name == "bc":
        from service.config import load_config
        from service.rllib.bc import bc_start_params

        return bc_start_params(load_config("trpo", ["seed=123"]))
    raise SystemExit(f"--policies: {name!r} is not fresh or bc")


def make_env(compiled: bool, envs: int, shield: bool) -> BatchedRelocateEnv:
    from shield.config import ConstraintConfig, ShieldConfig

    saved, batch.COMPILED = batch.COMPILED, compiled  # the single environments' TaskBatches (their resets) too
    try:
        return BatchedRelocateEnv(envs, ConstraintConfig(), ShieldConfig(enabled=shield), compiled=compiled)
    finally:
        batch.COMPILED = saved


def run(env, policy, episodes: int, round_: int) -> tuple[dict[str, float], float]:  # type: ignore[no-untyped-def]
    """Seconds per env step outside the physics (cpu, wall) and inside it, over `episodes` episodes per environment,
    and a checksum of every observation (the same in both variants)."""
    K = env.num_envs
    rng = np.random.default_rng(round_)
    spent = {"cpu": 0.0, "wall": 0.0}
    _PHYSICS.update(cpu=0.0, wall=0.0)
    checksum, steps = 0.0, 0
    for e in range(episodes):
        for k in range(K):
            env.reset(k, 1000 * round_ + K * e + k)
        for _ in range(200):
            actions = policy.mean(env.obs) + rng.standard_normal((K, ACT_DIM)).astype(np.float32) * policy.std
            c0, w0 = time.thread_time(), time.perf_counter()
            env.step(actions)
            spent["cpu"] += time.thread_time() - c0
            spent["wall"] += time.perf_counter() - w0
            checksum += float(env.obs.sum())
            steps += K
    out = {key: (spent[key] - _PHYSICS[key]) / steps for key in spent}
    out |= {f"physics {key}": _PHYSICS[key] / steps for key in _PHYSICS}
    return out, checksum


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--episodes", type=int, default=2, help="episodes per environment per round and variant")
    parser.add_argument("--envs", type=int, default=8, help="environments of the one batched environment")
    parser.add_argument("--policies", default="fresh", help="fresh, bc or fresh,bc")
    parser.add_argument("--shield", action="store_true", help="the QP shield on (shield.enabled)")
    args = parser.parse_args()

    from learner.networks import NumpyPolicy
    from service.task import kernels

    kernels.load_kernels()
    BatchedRelocateEnv._physics_step = _timed_physics_step  # type: ignore[method-assign]
    print(f"load average {os.getloadavg()[0]:.1f}; {args.envs} environments, shield {'on' if args.shield else 'off'}")
    for name in args.policies.split(","):
        policy = NumpyPolicy(policy_params(name), compiled=True)
        envs = {"numpy": make_env(False, args.envs, args.shield), "compiled": make_env(True, args.envs, args.shield)}
        run(envs["compiled"], policy, 1, 0)  # warm-up: kernels loaded, caches filled
        run(envs["numpy"], policy, 1, 0)
        rows: dict[str, list[dict[str, float]]] = {variant: [] for variant in envs}
        for r in range(1, args.rounds + 1):
            order = list(envs) if r % 2 else list(reversed(envs))
            sums = {}
            for variant in order:
                result, sums[variant] = run(envs[variant], policy, args.episodes, r)
                rows[variant].append(result)
            if sums["numpy"] != sums["compiled"]:
                raise SystemExit(f"round {r}: the observations differ between the two paths")
            line = ", ".join(
                f"{v} {rows[v][-1]['cpu'] * 1e6:.2f} cpu / {rows[v][-1]['wall'] * 1e6:.2f} wall" for v in envs
            )
            print(f"{name} round {r} (load {os.getloadavg()[0]:.1f}), us per env step outside the physics: {line}")
        med = {v: {k: statistics.median(row[k] for row in rows[v]) * 1e6 for k in rows[v][0]} for v in envs}
        ratio = statistics.median(n["cpu"] / c["cpu"] for n, c in zip(rows["numpy"], rows["compiled"], strict=True))
        print(
            f"{name}: medians over {args.rounds} rounds, us per env step: outside the physics, numpy "
            f"{med['numpy']['cpu']:.2f} cpu ({med['numpy']['wall']:.2f} wall), compiled {med['compiled']['cpu']:.2f} "
            f"cpu ({med['compiled']['wall']:.2f} wall); ratio numpy / compiled (cpu, median of rounds) {ratio:.1f}; "
            f"physics {med['numpy']['physics cpu']:.1f} and {med['compiled']['physics cpu']:.1f} cpu"
        )
        for env in envs.values():
            env.close()


if __name__ == "__main__":
    main()
