"""A seeded batch of relocate episodes, recorded as numbers: `tests/task/fixtures/seeded_batch.json` holds the
numbers today's code (before the plant option, commit 63ee6c6) gave, and `test_plant.py` checks that the code with
the option off still gives them bit for bit.

    python tests/task/seeded_batch.py > tests/task/fixtures/seeded_batch.json
"""

from __future__ import annotations

import json

import numpy as np

from service.task.batched_env import BatchedRelocateEnv
from shield.config import ConstraintConfig, ShieldConfig

SEEDS = (11, 12, 13)
#: The shield as it was at 63ee6c6 (the default until 2026-12-24).
TODAYS_SHIELD = {
    "horizons": (1, 2, 3, 6, 9),
    "barrier_gamma": None,
    "knows_delay": False,
    "relinearize_recovery": "always",
}
STEPS = 40


def seeded_batch(shield: bool, **env_options: object) -> dict[str, list[float]]:
    """Three environments (reset seeds 11-13), 40 steps of uniform random actions (numpy seed 0): per step the
    sums of each environment's observation and executed action, its reward, cost, shield status and correction."""
    env = BatchedRelocateEnv(
        len(SEEDS),
        ConstraintConfig(radius=0.05),
        ShieldConfig(enabled=shield, **TODAYS_SHIELD),  # type: ignore[arg-type]
        **env_options,  # type: ignore[arg-type]
    )
    for k, seed in enumerate(SEEDS):
        env.reset(k, seed)
    rng = np.random.default_rng(0)
    out: dict[str, list[float]] = {key: [] for key in ("obs", "executed", "reward", "cost", "status", "correction")}
    for _ in range(STEPS):
        env.step(rng.uniform(-1, 1, (len(SEEDS), 30)))
        out["obs"] += env.obs.sum(axis=1).tolist()
        out["executed"] += env.executed.sum(axis=1).tolist()
        out["reward"] += env.task.reward.tolist()
        out["cost"] += env.task.cost.tolist()
        out["status"] += env.shield_codes.astype(float).tolist()
        out["correction"] += env.shield_corrections.tolist()
    env.close()
    return out


if __name__ == "__main__":
    print(json.dumps({"shield_off": seeded_batch(False), "shield_on": seeded_batch(True)}))
