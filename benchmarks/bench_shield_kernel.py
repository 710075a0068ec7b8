"""The compiled shield's kernel against an earlier version of itself, on the same live states.

    python benchmarks/bench_shield_kernel.py [--against HEAD] [--episodes 3] [--envs 8] [--radius 0.05]
        [--policy random|init|bc|trained] [--policy-file RUN/policy.safetensors] [--bc-params /tmp/bc.npz]
        [--cached-tree]

The `shield/kernel/` package at git revision --against is loaded as a second package next to the working
tree's (its modules import each other relatively), and so is a copy of the working tree's: both are compiled in
this process, the same way. numba's machine code loaded from its cache once ran 22 % slower than the same code
compiled in the process (byte-identical object code) in a warm loop over 2,904 recorded states (13.9 against
11.3 µs per shielded row, 2026-12-24, morning), and here, in situ, the imported working tree measured 1.09 of
the same code compiled, against 0.92-1.03 for two compiled copies (one run each, load average 4-7); later that
day it did not reproduce (cached / compiled 0.92 and 1.05 here, 0.94-0.96 in the warm loop: docs/shield.md,
"Overhead"). --cached-tree: the working tree as imported (as the workers load it). Eight
environments run a policy's actions through `service.task.shielded.step_envs` (random 30-D actions, or a learner's
policy as `bench_shield_overhead.py` samples it: mean + std noise); at every step with a shielded env,
both versions' `shield_batch` run on that state (the same refresh flags, the order alternating), and their
outputs are compared bit for bit. Printed: µs per shielded env step for each version, called first after the
physics (cold caches) and second, their ratio, how many steps differed and by how much. For kernel work whose
result must not change (or only by round-off). Both versions must share `shield_batch`'s signature,
`KernelConstants` and the caches' layout (since the commit that split shield/compiled.py into shield/kernel/).
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numpy as np

import shield.kernel as current
from service.task.env import ConstrainedRelocateEnv
from service.task.shielded import shield_envs, step_envs
from shield.config import ShieldConfig

ROOT = Path(__file__).resolve().parents[1]


def load_revision(rev: str, where: Path) -> ModuleType:
    """The `shield/kernel/` package as it was at `rev`, imported as its own package (numba caches it under
    `where`)."""
    where.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "archive", rev, "shield/kernel"], cwd=ROOT, check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(where)], input=archive.stdout, check=True)
    package = where / "shield" / "kernel"
    spec = importlib.util.spec_from_file_location(
        "kernel_at_revision", package / "__init__.py", submodule_search_locations=[str(package)]
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its modules' relative imports look the package up here
    spec.loader.exec_module(module)
    return module


def load_directory(source: Path, where: Path, name: str) -> ModuleType:
    """A copy of the `shield/kernel/` package at `source`, imported as the package `name` (compiled afresh: its
    numba cache is under `where`)."""
    import shutil

    package = where / "shield" / "kernel"
    shutil.copytree(source, package, ignore=shutil.ignore_patterns("__pycache__"))
    spec = importlib.util.spec_from_file_location(
        name, package / "__init__.py", submodule_search_locations=[str(package)]
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--against", default="HEAD", help="git revision of the baseline (default HEAD)")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--envs", type=int, default=8)
    parser.add_argument("--radius", type=float, default=0.05)
    parser.add_argument("--policy", default="random", choices=["random", "init", "bc", "trained"])
    parser.add_argument("--policy-file", type=Path, default=None, help="policy.safetensors for --policy trained")
    parser.add_argument("--bc-params", type=Path, default=None, help="cache (.npz) of the BC policy")
    parser.add_argument(
        "--cached-tree", action="store_true", help="the working tree's kernel as imported (numba's cache), not a copy"
    )
    args = parser.parse_args()
    policy = None
    if args.policy != "random":
        from bench_shield_overhead import policy_params

        from learner.networks import NumpyPolicy

        policy = NumpyPolicy(policy_params(args.policy, args.policy_file, args.bc_params))

    with tempfile.TemporaryDirectory() as tmp:
        revision = load_revision(args.against, Path(tmp) / "revision")
        tree = (
            current
            if args.cached_tree
            else load_directory(ROOT / "shield" / "kernel", Path(tmp) / "tree", "kernel_tree")
        )
        versions = {args.against: revision, "working tree": tree}
        envs = shield_envs(
            [ConstrainedRelocateEnv(radius=args.radius) for _ in range(args.envs)], ShieldConfig(enabled=True)
        )
        shield = envs[0].face.compiled
        assert shield is not None

        def call(name: str, slots: np.ndarray, actions: np.ndarray, refresh: np.ndarray) -> np.ndarray:
            codes = np.empty(len(slots), dtype=np.int64)
            versions[name].shield_batch(
                slots, actions, shield._addr, shield._sizes, shield._minv, refresh, shield.A, shield.b, shield.outs,
                codes, shield._packed, shield.caches, shield.locks,
            )  # fmt: skip
            return codes

        for e in envs:
            e.reset(seed=0)
            e.sync_polytope()
        everyone = np.arange(args.envs, dtype=np.int64)
        for name in versions:  # compile (or load) both before timing
            call(name, everyone, np.zeros((args.envs, 30)), np.ones(args.envs, dtype=np.bool_))

        names = list(versions)
        seconds = {(name, pos): 0.0 for name in names for pos in (0, 1)}
        counts = dict.fromkeys(seconds, 0)  # shielded env steps each version ran first / second on
        shielded = differing = 0
        largest = 0.0  # the largest difference of an executed action between the versions (clipped)
        rng = np.random.default_rng(0)
        for episode in range(args.episodes):
            obs = np.stack([e.reset(seed=1000 * episode + i)[0] for i, e in enumerate(envs)])
            for t in range(200):
                if policy is None:
                    actions = rng.uniform(-1.0, 1.0, (args.envs, 30))
                else:
                    noise = rng.standard_normal((args.envs, 30)).astype(np.float32) * policy.std
                    actions = (policy.mean(obs) + noise).astype(np.float64)
                slots = np.array([e.slot if e._active else -1 for e in envs], dtype=np.int64)
                live = slots[slots >= 0]
                if len(live):
                    for e in envs:
                        if e._active:
                            e.sync_polytope()
                    shield._due_many(slots)  # the refresh flags (and inverse inertias) step_many would use
                    refresh = shield._refresh.copy()
                    results = {}
                    for pos, name in enumerate(names if t % 2 else names[::-1]):
                        rows = np.array(actions, order="C")
                        start = time.perf_counter()
                        codes = call(name, slots, rows, refresh)
                        seconds[name, pos] += time.perf_counter() - start
                        counts[name, pos] += len(live)
                        results[name] = (codes, rows)
                    (c0, r0), (c1, r1) = results.values()
                    differing += not (np.array_equal(c0, c1) and np.array_equal(r0, r1))
                    # as executed (the environment clips; a raw action beyond the box is kept where the shield's
                    # answer is on the box's face, which round-off can decide either way)
                    largest = max(largest, float(np.max(np.abs(np.clip(r0, -1, 1) - np.clip(r1, -1, 1)))))
                    shielded += len(live)
                obs = np.stack([out[0] for out in step_envs(envs, actions)])
        for e in envs:
            e.close()

    print(
        f"{args.policy}: {shielded} shielded env steps, {args.envs} envs, r = {args.radius}; µs per shielded env step:"
    )
    for name in names:
        first, second = (1e6 * seconds[name, pos] / max(counts[name, pos], 1) for pos in (0, 1))
        print(f"  {name:<14} called first {first:7.2f}   called second {second:7.2f}")
    base, new = names
    total = {name: seconds[name, 0] + seconds[name, 1] for name in names}
    print(
        f"working tree / {base}: {total[new] / total[base]:.3f} of the time; steps whose results differ: {differing}"
        f" (largest difference of an action: {largest:.1e})"
    )


if __name__ == "__main__":
    main()
