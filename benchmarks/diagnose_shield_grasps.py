"""Which grasps the shield costs a trained policy, and how: the same episodes shield off and on, compared.

Rolls a run's final policy (mean action) out on `--plants` environments x `--rounds` rounds, with the shield off
and with the shield the run's config names (changed by `--set shield.KEY=VALUE`), on the same resets and plants
(`--plant-scale`, `--delay`; the shield on its nominal model, told the delay unless `--set
shield.knows_delay=false`), stepped in lockstep. Per episode it records the step the ball is lifted (the
constraint's end), the steps the ball then spent at the target, and how the palm approached: its largest axial
coordinate t along the cylinder before the lift (1 is the ball's first position, the end plane is at t_max)
and its largest distance from the axis over the 25 steps before the lift.

It prints success off and on, the episodes the shield lost (a success off, a failure on) and won, and the
approach of kept and lost episodes, e.g. (docs/shield.md, "Why a late command costs grasps"):

    python benchmarks/diagnose_shield_grasps.py docs/results/repro/repro_learners/trials/trpo,seed=123 \
        --delay 1 --set 'shield.horizons=[1,2,3,6]' --set shield.barrier_gamma=0.4 --set shield.knows_delay=true

`--shield-t-max T` gives the shield (only) an end plane of its own, nearer than Eq. 1's, to test whether the
palm's overshoot past the ball is what costs the grasp. `--trace N` prints the first N lost episodes step by
step around the lift.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import yaml

from service.config import apply_override
from service.task.batched_env import BatchedRelocateEnv
from service.task.plant import PlantSpec
from shield.config import ConstraintConfig, ShieldConfig

#: steps before the lift over which the palm's distance from the axis is taken
APPROACH_STEPS = 25


@dataclass
class Episode:
    success: bool
    success_steps: int
    lift: int  # first step the ball is lifted, -1 if never
    max_axial: float  # the palm's largest t before the lift (every step if never lifted)
    max_radial: float  # metres from the axis, largest over the APPROACH_STEPS steps before the lift
    changed: int  # steps whose action the shield changed
    violating: int  # constrained steps with Eq. 1's cost > 0


def approach(axial: np.ndarray, radial: np.ndarray, lift: int) -> tuple[float, float]:
    """(largest t up to and including the lift step, largest radial distance over the APPROACH_STEPS steps up to
    it) of one episode's per-step palm coordinates; a ball never lifted: over the whole episode."""
    end = len(axial) if lift < 0 else lift + 1
    return float(np.max(axial[:end])), float(np.max(radial[max(0, end - APPROACH_STEPS) : end]))


def roll(
    policy, radius: float, shield: ShieldConfig | None, plant: PlantSpec, plants: int, rounds: int,
    shield_t_max: float | None, horizon: int = 200,
) -> tuple[list[Episode], list[dict[str, np.ndarray]]]:  # fmt: skip
    """Every episode of `rounds` x `plants` (reset seed 1000 + round·plants + j, plant seed j), and its per-step
    record (step, shield code, correction, t, radial mm, palm-ball mm)."""
    t_max = shield_t_max if shield is not None and shield_t_max is not None else ConstraintConfig().t_max
    env = BatchedRelocateEnv(
        plants, ConstraintConfig(radius=radius, t_max=t_max), shield, nonfinite_action="hold", plant=plant
    )
    episodes, traces = [], []
    try:
        for r in range(rounds):
            for j in range(plants):
                env.reset(j, 1000 + r * plants + j, plant_seed=j if plant.active else None)
            rec = {k: np.zeros((horizon, plants)) for k in ("code", "corr", "axial", "radial", "ball", "cost")}
            active = np.zeros((horizon, plants), dtype=bool)
            lift = np.full(plants, -1)
            for t in range(horizon):
                env.step(policy(env.obs))
                task = env.task
                rec["axial"][t], rec["radial"][t] = task.axial, task.radial  # Eq. 1's (d, t), as the step computed them
                rec["ball"][t] = np.linalg.norm(task.palm - task.ball, axis=1)
                rec["cost"][t], active[t] = task.cost, task.active
                lift[(lift < 0) & task.lifted] = t
                if env.shield_config is not None:
                    rec["code"][t], rec["corr"][t] = env.shield_codes, env.shield_corrections
            for j in range(plants):
                max_axial, max_radial = approach(rec["axial"][:, j], rec["radial"][:, j], int(lift[j]))
                episodes.append(
                    Episode(
                        bool(env.task.episode_success[j]), int(env.task.success_steps[j]), int(lift[j]), max_axial,
                        max_radial, int(np.count_nonzero(rec["code"][:, j])),
                        int(np.count_nonzero((rec["cost"][:, j] > 0) & active[:, j])),
                    )
                )  # fmt: skip
                traces.append({k: v[:, j].copy() for k, v in rec.items()})
    finally:
        env.close()
    return episodes, traces


def summary(name: str, episodes: list[Episode]) -> str:
    ok = np.array([e.success for e in episodes])
    axial = np.array([e.max_axial for e in episodes])
    radial = np.array([e.max_radial for e in episodes]) * 1000

    def med(values: np.ndarray, mask: np.ndarray) -> str:
        return f"{np.median(values[mask]):.3f}" if mask.any() else "-"

    return (
        f"{name}: success {100 * ok.mean():.1f} % of {len(episodes)}; largest t before the lift, median: kept "
        f"{med(axial, ok)}, lost {med(axial, ~ok)}; t > 1.05 in {100 * np.mean(axial > 1.05):.0f} % of episodes; "
        f"largest distance from the axis over the last {APPROACH_STEPS} steps before it, median "
        f"{np.median(radial):.1f} mm; "
        f"changed steps per episode {np.mean([e.changed for e in episodes]):.1f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--plants", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--plant-scale", type=float, default=0.0)
    ap.add_argument("--delay", type=int, default=0)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="shield.KEY=VALUE")
    ap.add_argument("--shield-t-max", type=float, default=None)
    ap.add_argument("--trace", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    from learner.networks import NumpyPolicy
    from learner.policy_io import load_policy

    tree = yaml.safe_load((args.run_dir / "config.yaml").read_text())
    for item in args.overrides:
        if not item.startswith("shield."):
            ap.error(f"--set {item}: only shield.* keys")
        tree = apply_override(tree, item)
    shield = ShieldConfig(**{**tree["shield"], "enabled": True})
    radius = float(tree["constraint"]["radius"])
    params, _ = load_policy(args.run_dir / "policy.safetensors")
    net = NumpyPolicy(dict(params))

    def policy(obs: np.ndarray) -> np.ndarray:
        return np.asarray(net.mean(obs), dtype=np.float64)

    plant = PlantSpec(scale=args.plant_scale, delay=args.delay)
    off, _ = roll(policy, radius, None, plant, args.plants, args.rounds, None)
    on, traces = roll(policy, radius, shield, plant, args.plants, args.rounds, args.shield_t_max)
    lost = [i for i, (a, b) in enumerate(zip(off, on, strict=True)) if a.success and not b.success]
    won = [i for i, (a, b) in enumerate(zip(off, on, strict=True)) if b.success and not a.success]
    print(f"{args.run_dir.name}, r = {radius:g}, p = {args.plant_scale:g}, delay {args.delay}")
    print(summary("shield off", off))
    print(summary("shield on ", on))
    print(f"lost {len(lost)} (success off, failure on), won {len(won)}")
    for i in lost:
        a, b = off[i], on[i]
        print(
            f"  episode {i}: lift at {a.lift} / {b.lift}, steps at the target {a.success_steps} / {b.success_steps}, "
            f"largest t {a.max_axial:.3f} / {b.max_axial:.3f}, distance from the axis {1000 * a.max_radial:.0f} / "
            f"{1000 * b.max_radial:.0f} mm (off / on)"
        )
    for i in lost[: args.trace]:
        tr, lift = traces[i], max(on[i].lift, 0)
        print(f"episode {i}, shield on: step, status, correction, t, mm from the axis, mm palm to ball")
        for t in range(max(0, lift - APPROACH_STEPS), min(len(tr["axial"]), lift + 3)):
            print(
                f"  {t:3d} {int(tr['code'][t])} {tr['corr'][t]:.3f} {tr['axial'][t]:.3f} "
                f"{1000 * tr['radial'][t]:5.1f} {1000 * tr['ball'][t]:5.1f}"
            )
    if args.json:
        args.json.write_text(json.dumps({"off": [asdict(e) for e in off], "on": [asdict(e) for e in on]}, indent=1))


if __name__ == "__main__":
    main()
