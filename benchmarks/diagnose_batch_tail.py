"""Which episodes carry a training batch's violations (issue 34): a run's training iterations rolled out again.

From checkpoint N, `RolloutRunner` rolls out iteration N's episodes with the run's own seeds and sampled actions,
so each roll-out is that training iteration itself (checked against the run's metrics row). For each iteration it
prints the batch's violations per episode (Eq. 1), its worst episodes, the batch without its worst one, and what
the worst episodes did: success, violating and constrained steps, the first violating step, how far the ball
moved from where it started (and where it ended, a metre down if it fell off the table), and how near the palm
came to it. At a binding limit of 2 per episode, every batch over the limit measured held one episode with
217-308 violations: a failed grasp that never lifts the ball, so Eq. 1 stays active for all its steps
(docs/learning.md, "What puts a batch over the limit").

Usage (about a minute per iteration of 200 episodes on this machine):

    python benchmarks/diagnose_batch_tail.py RUN_DIR --iterations 50 60 [--worst 3] [--json out.json]
        [--set shield.enabled=false ...]

`--set` rolls the same iterations out under a changed config, on the same resets and noise seeds: e.g. what the
shield costs a shielded run's own batches (docs/shield.md, "What the shield costs a shielded learner's own
batches").
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parent))
from diagnose_shield_leaks import load_config, load_params

from service.rollout.runner import RolloutRunner
from service.training import runs


def tail_summary(violations: NDArray[np.integer], success: NDArray[np.bool_], worst: int = 3) -> dict[str, Any]:
    """The batch's violations per episode, its `worst` episodes' violations (largest first), the batch without its
    worst episode, and the share of the violations in failed episodes."""
    v = np.asarray(violations, dtype=np.int64)
    ok = np.asarray(success, dtype=bool)
    order = np.sort(v)[::-1]
    total = int(v.sum())
    return {
        "episodes": int(v.size),
        "violations_per_episode": float(v.mean()),
        "worst": order[:worst].tolist(),
        "without_worst": float((total - order[0]) / (v.size - 1)) if v.size > 1 else float("nan"),
        "failed_share": float(v[~ok].sum() / total) if total else 0.0,
        "episodes_without_violations": int((v == 0).sum()),
    }


def episode_story(obs: NDArray[np.floating], costs: NDArray[np.floating]) -> dict[str, float]:
    """What one episode did, from its observations (the relocate task's last nine: palm - ball, palm - target,
    ball - target) and its per-step Eq. 1 costs: the first violating step (-1: none), the ball's largest and final
    distance from where it started and its final height change, and the palm's nearest approach to the ball (mm)."""
    o = np.asarray(obs, dtype=np.float64)
    c = np.asarray(costs, dtype=np.float64)
    palm_ball, ball_target = o[:, -9:-6], o[:, -3:]
    ball = ball_target - ball_target[0]  # the target is fixed within an episode
    moved = np.linalg.norm(ball, axis=1)
    near = np.linalg.norm(palm_ball, axis=1)
    return {
        "first_violating_step": int(np.argmax(c > 0)) if (c > 0).any() else -1,
        "violating_steps": int((c > 0).sum()),
        "ball_moved_max_mm": float(1000 * moved.max()),
        "ball_moved_end_mm": float(1000 * moved[-1]),
        "ball_height_change_end_mm": float(1000 * ball[-1, 2]),
        "palm_ball_min_mm": float(1000 * near.min()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--iterations", type=int, nargs="+", required=True, help="checkpoint iterations to roll out")
    ap.add_argument("--worst", type=int, default=3, help="how many of the worst episodes to describe")
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="roll out under a changed config (e.g. shield.enabled=false, shield.barrier_gamma=0.8): the same "
        "resets and noise seeds, so paired with the run's own iteration",
    )
    args = ap.parse_args(argv)

    config = load_config(args.run_dir, args.overrides)
    rows = {int(r["iteration"]): r for r in csv.DictReader((args.run_dir / runs.METRICS_FILE).open(newline=""))}
    runner = RolloutRunner(config, num_envs=args.envs)
    out: dict[int, Any] = {}
    for it in args.iterations:
        params = load_params(args.run_dir, config, it)
        result = runner.run(params, it, list(range(config.rollout.episodes_per_iteration)))
        recs = result.records
        summary = tail_summary(np.array([r.violations for r in recs]), np.array([r.success for r in recs]), args.worst)
        if it in rows:
            summary["metrics_violations_per_episode"] = float(rows[it]["rollout/violations_per_episode"])
        worst = sorted(recs, key=lambda r: -r.violations)[: args.worst]
        summary["worst_episodes"] = [
            {"episode": r.index, "violations": r.violations, "success": bool(r.success),
             "constrained_steps": r.constrained_steps, **episode_story(r.episode.obs, r.episode.costs)}
            for r in worst
        ]  # fmt: skip
        summary["success_pct"] = 100 * float(np.mean([r.success for r in recs]))
        summary["violating_pct"] = (
            100 * sum(r.violating_steps for r in recs) / max(sum(r.constrained_steps for r in recs), 1)
        )
        out[it] = summary
        same = summary.get("metrics_violations_per_episode")
        check = "" if same is None or args.overrides else f" (the metrics row: {same:.3f})"
        print(
            f"iteration {it}: success {summary['success_pct']:.1f} %, {summary['violating_pct']:.3f} % of "
            f"constrained steps violating; {summary['violations_per_episode']:.3f} violations per episode{check}; "
            f"worst {summary['worst']}; without the worst {summary['without_worst']:.3f}; "
            f"{100 * summary['failed_share']:.0f} % of them in failed episodes",
            flush=True,
        )
        for w in summary["worst_episodes"]:
            print(
                f"  episode {w['episode']}: {w['violations']} violations, {w['violating_steps']} violating steps, "
                f"{w['constrained_steps']} constrained, success {w['success']}, first violating step "
                f"{w['first_violating_step']}; ball moved up to {w['ball_moved_max_mm']:.0f} mm (end "
                f"{w['ball_moved_end_mm']:.0f}, height {w['ball_height_change_end_mm']:+.0f}); palm within "
                f"{w['palm_ball_min_mm']:.0f} mm of it",
                flush=True,
            )
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
