"""How much of a learner's predicted change of J_C does the next batch see? One step, measured with common
random numbers (issue 34).

For each checkpoint of a run: re-sample the batch that iteration trained on (episodes are seeded by
(seed, iteration, index), so it is the same batch), make one update with each learner variant from the same
state, then roll out the old and the new policy on the same fresh seeds (iteration 100000 + k: the same
resets and the same action noise for both) and compare. The difference of the two J_C is the step's realized
change with the batch-to-batch noise of the resets and the noise removed; `predicted` is the learner's own
(`cpo/cost_surrogate_predicted`). Prints one row per (checkpoint, variant).

    python benchmarks/probe_cost_step.py RUN_DIR --checkpoints 10,20 \
        --variant base: --variant lam09:learner.cost_gae_lambda=0.9
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from learner.algorithms import Direction
from learner.algorithms.cpo import Cpo
from learner.batch import Batch
from learner.cpo import CpoCase
from learner.learner import Learner
from learner.trust_region import conjugate_gradient
from service.config import override_config
from service.rollout import cluster
from service.rollout.pool import RolloutPool
from service.task import ACT_DIM, OBS_DIM
from service.training import runs

FRESH = 100_000  # iteration offset of the evaluation seeds: never a training iteration
#: a variant's pseudo-override: step straight down the cost gradient (CPO's infeasible-recovery step) whatever c is
PURE_COST = "pure_cost"


class PureCostDescent(Cpo):
    """CPO's infeasible-recovery step x = -sqrt(2 delta / s) H^-1 b at every iteration: what the cost gradient alone
    achieves within the trust region, accepted at any decrease of the cost surrogate."""

    def direction(self, g, b, c, fvp):  # type: ignore[no-untyped-def]
        w = conjugate_gradient(fvp, b, self.config.cg_iters)
        step = -np.sqrt(2 * self.config.kl_delta / max(float(b @ w), 1e-12)) * w
        return Direction(step, CpoCase.INFEASIBLE_RECOVERY, float("nan"), float("nan"))


def batch_stats(records: list) -> tuple[float, float, float]:
    """(J_C, success %, return) of one iteration's episodes."""
    cost = np.array([r.cost for r in records])
    return (
        float(cost.mean()),
        100.0 * float(np.mean([r.success for r in records])),
        float(np.mean([r.ret for r in records])),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--checkpoints", default="10", help="comma-separated checkpoint iterations")
    ap.add_argument(
        "--variant", action="append", default=[], help=f"NAME:key=value,... (config overrides; {PURE_COST}: see below)"
    )
    ap.add_argument("--episodes", type=int, default=200, help="episodes of each evaluation roll-out")
    ap.add_argument("--fresh", type=int, default=FRESH, help="iteration offset of the evaluation seeds")
    ap.add_argument("--out", type=Path, help="append JSON lines here")
    args = ap.parse_args()

    config = runs.read_config(args.run_dir)
    variants = [(v.partition(":")[0], [s for s in v.partition(":")[2].split(",") if s]) for v in args.variant]
    variants = variants or [("base", [])]
    cluster.connect(None)
    pool = RolloutPool(config)
    try:
        for k in (int(s) for s in args.checkpoints.split(",")):
            arrays, meta, _ = runs.load_checkpoint(runs.checkpoint_path(args.run_dir, k))
            base = Learner(OBS_DIM, ACT_DIM, config.learner, seed=config.seed)
            base.load_state_dict(arrays, meta)
            old_params = base.numpy_params()
            batch = Batch.from_episodes([r.episode for r in pool.run_iteration(old_params, k).records])
            old = batch_stats(pool.run_iteration(old_params, args.fresh + k, num_episodes=args.episodes).records)
            for name, overrides in variants:
                pure_cost = PURE_COST in overrides
                overrides = [o for o in overrides if o != PURE_COST]
                cfg = override_config(config, overrides) if overrides else config
                learner = Learner(OBS_DIM, ACT_DIM, cfg.learner, seed=cfg.seed)
                learner.load_state_dict(arrays, meta)
                if pure_cost:
                    learner.algorithm = PureCostDescent(cfg.learner)  # type: ignore[assignment]
                t0 = time.perf_counter()
                m = learner.update(batch).to_log_dict()
                t_update = time.perf_counter() - t0
                new = batch_stats(
                    pool.run_iteration(learner.numpy_params(), args.fresh + k, num_episodes=args.episodes).records
                )
                row = {
                    "checkpoint": k,
                    "fresh": args.fresh,
                    "variant": name,
                    "j_c": m["cpo/j_c"],
                    "case": m["cpo/case"],
                    "kl": m["learner/kl"],
                    "predicted": m["cpo/cost_surrogate_predicted"],
                    "surrogate_actual": m["cpo/cost_surrogate_actual"],
                    "realized": new[0] - old[0],
                    "success_change": new[1] - old[1],
                    "return_change": new[2] - old[2],
                    "old_j_c_fresh": old[0],
                    "update_s": t_update,
                    "cost_gradient_scale": m["cpo/cost_gradient_scale"],
                    **{key: m[key] for key in m if key.startswith(("lagrangian/", "diag/"))},
                }
                print(
                    f"ckpt {k:3d} {name:>12s} | J_C {row['j_c']:.3f} {row['case']:>22s} kl {row['kl']:.4f} | "
                    f"predicted {row['predicted']:+.4f} realized {row['realized']:+.4f} | "
                    f"success {row['success_change']:+5.1f} return {row['return_change']:+7.1f}",
                    flush=True,
                )
                if args.out:
                    with args.out.open("a") as f:
                        f.write(json.dumps(row) + "\n")
    finally:
        pool.shutdown()


if __name__ == "__main__":
    main()
