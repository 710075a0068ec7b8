"""The figure of docs/rllib.md: RLlib PPO from dexsafe's BC start beside dexsafe's TRPO, at the same samples.

    python examples/rllib_vs_trpo.py [--ppo docs/results/rllib/ppo_bc_seed123.csv]
                                     [--trpo "docs/results/repro/repro_learners/trials/trpo,seed=123/metrics.csv"]
                                     [--iterations 20] [--out docs/figures/rllib_ppo_vs_trpo.png]

Both CSVs carry `samples` (env steps trained on so far; a row's figures are those of the episodes sampled in that
iteration), `rollout/success_rate` (%) and `rollout/violations_per_episode`.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

ROOT = Path(__file__).parents[1]
PANELS = (
    ("rollout/success_rate", "success (% of episodes)"),
    ("rollout/violations_per_episode", "violations per episode"),
)


def read(path: Path, iterations: int) -> dict[str, list[float]]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))[:iterations]
    keys = ["samples", *(k for k, _ in PANELS)]
    return {k: [float(r[k]) for r in rows] for k in keys}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ppo", type=Path, default=ROOT / "docs/results/rllib/ppo_bc_seed123.csv")
    parser.add_argument(
        "--trpo", type=Path, default=ROOT / "docs/results/repro/repro_learners/trials/trpo,seed=123/metrics.csv"
    )
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--out", type=Path, default=ROOT / "docs/figures/rllib_ppo_vs_trpo.png")
    args = parser.parse_args()
    curves = {
        "RLlib PPO (BC start, seed 123)": read(args.ppo, args.iterations),
        "dexsafe TRPO (BC start, seed 123)": read(args.trpo, args.iterations),
    }
    fig, axes = plt.subplots(1, len(PANELS), figsize=(10, 3.6), constrained_layout=True)
    for ax, (key, label) in zip(axes, PANELS, strict=True):
        for name, curve in curves.items():
            ax.plot([s / 1e6 for s in curve["samples"]], curve[key], marker="o", markersize=3, label=name)
        ax.set_xlabel("env steps sampled (millions)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels), frameon=False)
    fig.suptitle("Constrained relocate, r = 0.05 m, no shield: each iteration's 40,000 sampled steps")
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
