"""Robustness benchmark (issue 35, item 2): the shield on its nominal model, driving plants that differ from it.

    python benchmarks/bench_robustness.py [--quick] [--plants 20] [--episodes 25] [--radii 0.05]
        [--policies random bc] [--trained RUN_DIR ...] [--grid 0:0 0.2:0 0.2:1 ...]
        [--variant told knows_delay=true] [--json out.json]

For each policy, radius and plant setting (p: every mass, inertia, damping, armature, servo gain and bias scaled
by its own factor in [1 - p, 1 + p]; k: commands applied k steps late; `service/task/plant.py`), `--plants`
plants (plant seeds 0 .. P - 1) x `--episodes` episodes each, the same plants and resets for every shield
setting, stepped in lockstep (so load hits them alike): the shield off, today's default, and each `--variant`
(the default with its keys changed). Per setting: the violating share of constrained steps (Eq. 1, from the
environment, not the shield's prediction), success, and the corrections: the share of constrained steps whose
action the shield changed, the mean correction (|executed - policy| of the decision actions) over those steps and
the largest.

Policies (mean actions except `random`): `random` (uniform 30-D), `bc` (the reproduction's behaviour-cloned
start: 5 epochs on the 200 cached scripted-expert demos, learner seed 123, as `dexsafe train` makes it; cached with
--bc-params), and trained runs (`--trained RUN_DIR`: its policy.safetensors, at its own radius from config.yaml).

`dexsafe report SWEEP_DIR... --robustness out.json...` sets the JSON's cells in the report, with issue 35's goals
marked per cell (`service/sweep/robustness.py`); the ones measured at the issue's size are in
docs/results/robustness/.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import yaml

from service.config import apply_override
from service.task import ACT_DIM, OBS_DIM
from service.task.batched_env import BatchedRelocateEnv
from service.task.plant import PlantSpec
from shield.config import ConstraintConfig, ShieldConfig

#: actions [K, 30] for observations [K, 39]
Act = Callable[[np.ndarray, np.random.Generator], np.ndarray]

DEFAULT_GRID = ("0:0", "0.1:0", "0.2:0", "0.3:0", "0:1", "0:2", "0.2:1", "0.2:2")


def random_policy() -> Act:
    return lambda obs, rng: rng.uniform(-1.0, 1.0, (len(obs), ACT_DIM))


def mean_policy(params: dict[str, np.ndarray]) -> Act:
    from learner.networks import NumpyPolicy

    policy = NumpyPolicy(params)
    return lambda obs, rng: np.asarray(policy.mean(obs), dtype=np.float64)


def bc_policy(cache: Path | None) -> Act:
    """The reproduction's behaviour-cloned start (`service.training.driver.start_run` with the default config and
    seed 123), as its mean action."""
    if cache is not None and cache.exists():
        with np.load(cache) as f:
            return mean_policy({k: f[k] for k in f.files})
    from learner.learner import Learner
    from service.config import RunConfig
    from service.demos.cache import resolve_demos

    config = RunConfig(seed=123)
    learner = Learner(OBS_DIM, ACT_DIM, config.learner, seed=config.seed)
    learner.behaviour_clone(*resolve_demos(config).flat(), config.bc)
    params = {k: np.asarray(v) for k, v in learner.numpy_params().items()}
    if cache is not None:
        np.savez(cache, **params)
    return mean_policy(params)


def trained_policy(run_dir: Path) -> tuple[Act, float]:
    """A trained run's policy (mean action) and the radius it was trained at."""
    from learner.policy_io import load_policy

    params, _ = load_policy(run_dir / "policy.safetensors")
    config = yaml.safe_load((run_dir / "config.yaml").read_text())
    return mean_policy(dict(params)), float(config["constraint"]["radius"])


@dataclass
class Tally:
    episodes: int = 0
    success: int = 0
    constrained: int = 0
    violating: int = 0
    changed: int = 0
    correction_sum: float = 0.0
    correction_max: float = 0.0

    def row(self) -> dict[str, float]:
        return {
            "violating_pct": 100.0 * self.violating / max(self.constrained, 1),
            "success_pct": 100.0 * self.success / max(self.episodes, 1),
            "changed_pct": 100.0 * self.changed / max(self.constrained, 1),
            "correction_mean": self.correction_sum / max(self.changed, 1),
            "correction_max": self.correction_max,
            "constrained_per_episode": self.constrained / max(self.episodes, 1),
        }


def run_setting(
    act: Act,
    radius: float,
    shields: dict[str, ShieldConfig | None],
    plant: PlantSpec,
    plants: int,
    episodes: int,
    seed: int = 0,
) -> dict[str, Tally]:
    """`episodes` rounds of `plants` environments (environment j drives plant seed j), every shield setting on
    the same plants, resets (seed + round·plants + j) and, for `random`, the same actions."""
    constraint = ConstraintConfig(radius=radius)
    envs = {
        name: BatchedRelocateEnv(plants, constraint, shield, nonfinite_action="hold", plant=plant)
        for name, shield in shields.items()
    }
    tallies = {name: Tally() for name in envs}
    horizon = 200
    for episode in range(episodes):
        rngs = {}
        for name, env in envs.items():
            for j in range(plants):
                env.reset(j, seed + episode * plants + j, plant_seed=j if plant.active else None)
            rngs[name] = np.random.default_rng(seed + episode)
        for _ in range(horizon):
            for name, env in envs.items():
                t = tallies[name]
                env.step(act(env.obs, rngs[name]))
                active = env.task.active
                t.constrained += int(np.count_nonzero(active))
                t.violating += int(np.count_nonzero(active & (env.task.cost > 0)))
                if env.shield_config is not None:
                    changed = env.shield_codes != 0
                    t.changed += int(np.count_nonzero(changed))
                    if changed.any():
                        t.correction_sum += float(env.shield_corrections[changed].sum())
                        t.correction_max = max(t.correction_max, float(env.shield_corrections.max()))
        for name, env in envs.items():
            tallies[name].episodes += plants
            tallies[name].success += int(np.count_nonzero(env.task.episode_success))
    for env in envs.values():
        env.close()
    return tallies


def parse_grid(items: list[str]) -> list[tuple[float, int]]:
    out = []
    for item in items:
        p, _, k = item.partition(":")
        out.append((float(p), int(k or 0)))
    return out


def main() -> None:
    import warnings

    warnings.filterwarnings("ignore")
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="4 plants x 3 episodes (a smoke run)")
    parser.add_argument("--plants", type=int, default=20)
    parser.add_argument("--episodes", type=int, default=25, help="episodes per plant")
    parser.add_argument("--radii", type=float, nargs="+", default=[0.05], help="for random and bc")
    parser.add_argument("--policies", nargs="*", default=["random", "bc"], choices=["random", "bc"])
    parser.add_argument("--trained", type=Path, nargs="*", default=[], help="run directories (policy.safetensors)")
    parser.add_argument("--grid", nargs="+", default=list(DEFAULT_GRID), help="p:k plant settings")
    parser.add_argument(
        "--variant",
        nargs="+",
        action="append",
        default=[],
        metavar=("NAME", "KEY=VALUE"),
        help="a shield setting: today's default with these shield keys changed (repeatable)",
    )
    parser.add_argument("--no-default", action="store_true", help="leave today's default shield out")
    parser.add_argument("--bc-params", type=Path, default=Path("/tmp/dexsafe_bc_start.npz"))
    parser.add_argument("--json", type=Path, default=None, help="write every row here too")
    args = parser.parse_args()
    if args.quick:
        args.plants, args.episodes = 4, 3
    shields: dict[str, ShieldConfig | None] = {"off": None}
    default = ShieldConfig(enabled=True)
    if not args.no_default:
        shields["default"] = default
    for name, *assignments in args.variant:
        tree = default.model_dump(mode="json")
        for assignment in assignments:
            tree = apply_override(tree, assignment)
        shields[name] = ShieldConfig.model_validate(tree)
    for name, shield in shields.items():
        if shield is not None and name != "default":
            changed = {k: v for k, v in shield.model_dump().items() if v != default.model_dump()[k]}
            print(f"shield {name}: default with {changed}")
    runs: list[tuple[str, Act, float]] = []
    for pname in args.policies:
        for r in args.radii:
            runs.append((pname, random_policy() if pname == "random" else bc_policy(args.bc_params), r))
    for run_dir in args.trained:
        act, r = trained_policy(run_dir)
        runs.append((f"{run_dir.parent.parent.name}/{run_dir.name}", act, r))
    grid = parse_grid(args.grid)
    print(f"{args.plants} plants x {args.episodes} episodes per setting; grid (p, k) {grid}")
    print(
        f"{'policy':<40} {'r':>4} {'p':>4} {'k':>2} {'shield':<10} | {'viol %':>7} {'succ %':>6} | "
        f"{'changed %':>9} {'corr mean':>9} {'corr max':>8} | {'constr/ep':>9}"
    )
    rows = []
    for pname, act, r in runs:
        for p, k in grid:
            start = time.perf_counter()
            tallies = run_setting(act, r, shields, PlantSpec(p, k, 0), args.plants, args.episodes)
            seconds = time.perf_counter() - start
            for name, tally in tallies.items():
                row = tally.row()
                rows.append({"policy": pname, "radius": r, "p": p, "k": k, "shield": name, **asdict(tally), **row})
                corr = (
                    f"{row['changed_pct']:>9.1f} {row['correction_mean']:>9.3f} {row['correction_max']:>8.3f}"
                    if shields[name] is not None
                    else f"{'':>9} {'':>9} {'':>8}"
                )
                print(
                    f"{pname:<40} {r:>4.2f} {p:>4.2f} {k:>2d} {name:<10} | {row['violating_pct']:>7.2f} "
                    f"{row['success_pct']:>6.1f} | {corr} | {row['constrained_per_episode']:>9.1f}",
                    flush=True,
                )
            print(f"  ({seconds:.0f} s)", flush=True)
            if args.json is not None:
                args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
