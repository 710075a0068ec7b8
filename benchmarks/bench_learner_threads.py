"""The learner's update with 1 and 2 torch threads, on an idle machine and beside CPU-bound competitors.

Usage: .venv/bin/python benchmarks/bench_learner_threads.py [--episodes 100] [--rounds 3] [--competitors 0 1 2]

For each load (0, 1, 2 busy processes, each spinning one core in pure Python, like another job's rollout
workers), the thread settings are timed in alternating rounds on the same synthetic relocate-sized batch
(`bench_learner.synthetic_batch`). Prints the median seconds per update, the slowdown of each setting under
load against its own idle time, and the 2-thread / 1-thread ratio at each load. Why this matters: issue 16
saw the learner's part of an iteration go from 0.4 s to 18.6 s on a shared 2-core machine with torch's
default thread count (`learner.num_threads`).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import time

import bench_learner
import numpy as np
import torch
from bench_learner import ACT_DIM, OBS_DIM, synthetic_batch

from learner import Learner, LearnerConfig


def _spin(stop: mp.synchronize.Event) -> None:
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x += 1


def _time_update(threads: int, batch: object, seed: int) -> float:
    learner = Learner(OBS_DIM, ACT_DIM, LearnerConfig(num_threads=threads), seed=seed)
    start = time.perf_counter()
    learner.update(batch)  # type: ignore[arg-type]
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=100, help="episodes of 200 steps in the batch")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds per load (median reported)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts to compare")
    parser.add_argument("--competitors", type=int, nargs="+", default=[0, 1, 2], help="busy processes per load")
    args = parser.parse_args()

    bench_learner.EPISODES = args.episodes  # read by synthetic_batch
    probe = Learner(OBS_DIM, ACT_DIM, LearnerConfig(), seed=0)
    batch = synthetic_batch(np.random.default_rng(0), probe)
    print(
        f"batch: {batch.num_steps} steps; torch {torch.__version__}, default threads {torch.get_num_threads()}, "
        f"{mp.cpu_count()} CPUs"
    )
    _time_update(1, batch, seed=0)  # warm-up: first-call allocations and lazy imports
    medians: dict[tuple[int, int], float] = {}
    for n_busy in args.competitors:
        stop = mp.Event()
        busy = [mp.Process(target=_spin, args=(stop,), daemon=True) for _ in range(n_busy)]
        for p in busy:
            p.start()
        try:
            time.sleep(1.0 if n_busy else 0.0)
            times: dict[int, list[float]] = {t: [] for t in args.threads}
            for r in range(args.rounds):
                order = args.threads if r % 2 == 0 else list(reversed(args.threads))
                for t in order:
                    times[t].append(_time_update(t, batch, seed=r))
        finally:
            stop.set()
            for p in busy:
                p.join(timeout=10)
                if p.is_alive():
                    p.terminate()
        for t in args.threads:
            medians[(n_busy, t)] = statistics.median(times[t])
            spread = f"{min(times[t]):.2f}-{max(times[t]):.2f}"
            print(f"{n_busy} competitors, {t} threads: {medians[(n_busy, t)]:.2f} s per update (range {spread})")

    print("\nslowdown against the same setting idle, and threads against 1 thread at the same load:")
    base = args.threads[0]
    for n_busy in args.competitors:
        parts = []
        for t in args.threads:
            idle = medians.get((args.competitors[0], t), float("nan"))
            parts.append(f"{t} threads x{medians[(n_busy, t)] / idle:.2f}")
        ratios = ", ".join(
            f"{t}/{base} threads = {medians[(n_busy, t)] / medians[(n_busy, base)]:.2f}" for t in args.threads[1:]
        )
        print(f"  {n_busy} competitors: {'; '.join(parts)} | {ratios}")


if __name__ == "__main__":
    main()
