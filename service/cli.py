"""`dexsafe`: the command line.

    dexsafe rollout [CONFIG] [--set key=value ...]    constrained roll-outs: violations and success
    dexsafe config  [CONFIG] [--set key=value ...]    print the resolved, validated configuration

CONFIG is a preset name from configs/ (`dexsafe config --list`) or a YAML file; `--set` overrides any key.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

import numpy as np

from service.config import CONFIG_DIR, ConfigError, RunConfig, config_to_yaml, load_config

Policy = Callable[[np.ndarray, np.random.Generator], np.ndarray]


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", nargs="?", default=None, help="preset name in configs/ or a YAML file")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one key, for example --set constraint.radius=0.03 (repeatable)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dexsafe", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("rollout", help="roll out a simple policy in the constrained task and report violations")
    _add_config_args(p)
    p.add_argument("--episodes", type=int, default=5, help="episodes to roll out (default 5)")
    p.add_argument(
        "--policy",
        choices=["random", "zero"],
        default="random",
        help="random: uniform actions in [-1, 1]; zero: the centre of every control range",
    )

    p = sub.add_parser("config", help="print the resolved configuration as YAML")
    _add_config_args(p)
    p.add_argument("--list", action="store_true", help="list the presets in configs/")
    return parser


def _policy(name: str) -> Policy:
    if name == "zero":
        return lambda obs, rng: np.zeros(30)
    return lambda obs, rng: rng.uniform(-1.0, 1.0, size=30)


def cmd_rollout(config: RunConfig, episodes: int, policy_name: str) -> int:
    from tqdm import tqdm

    from service.env import ConstrainedRelocateEnv

    if episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {episodes}")
    env = ConstrainedRelocateEnv(
        constraint=config.constraint, nonfinite_action=config.env.nonfinite_action, horizon=config.env.horizon
    )
    policy = _policy(policy_name)
    rng = np.random.default_rng(config.seed)
    c = config.constraint
    print(f"constraint: r={c.radius} m, t in [{c.t_min}, {c.t_max}] ({c.axial}), c={c.penalty}, active {c.active}")
    violations, successes, costs = [], [], []
    for k in tqdm(range(episodes), desc=f"rollout ({policy_name})", unit="ep", leave=False):
        obs, _ = env.reset(seed=config.seed + k)
        n_viol, cost, done, info = 0, 0.0, False, {}
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs, rng))
            n_viol += info["violations"] > 0
            cost += info["cost"]
            done = terminated or truncated
        violations.append(n_viol)
        costs.append(cost)
        successes.append(bool(info["episode_success"]))
        tqdm.write(f"episode {k}: violating steps {n_viol:3d}, cost {cost:.3f}, success {successes[-1]}")
    env.close()
    print(
        f"{episodes} episodes: mean violating steps per episode {np.mean(violations):.2f}, "
        f"mean cost {np.mean(costs):.3f}, success {100 * np.mean(successes):.0f} %"
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "config" and args.list:
            for path in sorted(CONFIG_DIR.glob("*.yaml")):
                print(path.stem)
            return 0
        config = load_config(args.config, args.overrides)
        if args.command == "config":
            print(config_to_yaml(config), end="")
            return 0
        if args.command == "rollout":
            return cmd_rollout(config, args.episodes, args.policy)
    except ConfigError as e:
        print(f"dexsafe: {e}", file=sys.stderr)
        return 2
    raise AssertionError(f"unhandled command {args.command}")


if __name__ == "__main__":
    sys.exit(main())
