"""`dexsafe`: the command line.

    dexsafe train   [CONFIG] [--set key=value ...]    behaviour cloning, then CPO / TRPO / TRPO-RP
    dexsafe train --resume RUN_DIR                    continue an interrupted run from its last checkpoint
    dexsafe eval    RUN_DIR [--episodes 500]          success and violations of the final policy, 95 % CIs, and
                                                      one episode with the shield off and on (eval_trace.png)
    dexsafe plot    RUN_DIR... [--paper-log NAME]     success and violations against samples, the cost limit and
                                                      the authors' log of the same settings (PNG; with the
                                                      shield, also its intervention rate)
    dexsafe demos   --episodes 25 --out FILE          scripted-expert demonstrations, seeded
    dexsafe rollout [CONFIG] [--set key=value ...]    constrained roll-outs of a simple policy
    dexsafe config  [CONFIG] [--set key=value ...]    print the resolved, validated configuration
    dexsafe stream  RUN_DIR --robot NAME [--follow]   publish the run's policies to a robot bridge (Zenoh)
    dexsafe bridge  --robot NAME --key FILE [--sim]   the robot-side bridge: policy + shield, ROS 2 messages
    dexsafe robot-sim --robot NAME                    the simulated robot (MuJoCo hand) the bridge drives
    dexsafe sweep   FILE [--dry-run] | --resume DIR   a sweep file's trainings on Ray Tune, each evaluated
    dexsafe sweep --status DIR...                     where (detached) sweeps stand, and the time still to go
    dexsafe report  SWEEP_DIR... [--paper-logs DIR]   the paper's figures and a table from sweeps

With no CONFIG, `dexsafe train` runs the `quickstart` preset (the README's quick start says how long it took).

CONFIG is a preset name from configs/ (`dexsafe config --list`) or a YAML file; `--set` overrides any key.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from service.bridge import commands as bridge_commands
from service.config import CONFIG_DIR, ConfigError, RunConfig, config_to_yaml, load_config, preset_names

Policy = Callable[[np.ndarray, np.random.Generator], np.ndarray]


def _add_set_arg(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help=help)


def _add_config_args(p: argparse.ArgumentParser, default: str | None = None) -> None:
    default_text = f" (default: {default})" if default else " (default: the built-in defaults)"
    p.add_argument("config", nargs="?", default=None, help=f"preset name or a YAML file{default_text}")
    _add_set_arg(p, "override one key, for example --set constraint.radius=0.03 (repeatable)")


_SENTENCE_END = re.compile(r"(?<=[.!?])\s")


def preset_summary(name: str) -> str:
    """The first sentence of the preset's leading comment, whole even where the comment wraps it over lines
    (every preset opens with a comment saying what it is for)."""
    lines = []
    for line in (CONFIG_DIR / f"{name}.yaml").read_text().splitlines():
        if not line.startswith("#"):
            break
        lines.append(line.lstrip("#").strip())
    text = " ".join(part for part in lines if part)
    return _SENTENCE_END.split(text, maxsplit=1)[0]


def _presets_help(indent: str = "  ") -> str:
    """The presets with their one-sentence descriptions, for `--help` and `dexsafe config --list`."""
    names = preset_names()
    width = max((len(n) for n in names), default=0)
    return "\n".join(f"{indent}{n:<{width}}  {preset_summary(n)}" for n in names)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dexsafe", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser(
        "train",
        help="train a policy (default preset: quickstart)",
        description="Behaviour cloning, then CPO / TRPO / TRPO-RP iterations. With no CONFIG: the quickstart preset.",
        epilog="presets (dexsafe config NAME prints one in full):\n" + _presets_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_config_args(p, default="quickstart")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR from its last checkpoint")
    p.add_argument("--run-dir", help="where the run goes (default runs/NAME-TIMESTAMP)")
    p.add_argument("--demos", help="demonstrations for behaviour cloning (.npz from `dexsafe demos`, DAPG .pickle)")
    _add_cluster_args(p)
    bridge_commands.add_train_args(p)

    p = sub.add_parser("eval", help="evaluate a run's final policy (mean action)")
    p.add_argument("run_dir", help="a run directory")
    p.add_argument("--episodes", type=int, default=None, help="episodes (default: the run's eval_episodes)")
    _add_set_arg(p, "evaluate under other settings, e.g. --set shield.enabled=true (repeatable)")
    p.add_argument(
        "--no-trace",
        action="store_true",
        help="skip eval_trace.png (the first evaluation episode with the shield off and on, run locally)",
    )
    _add_cluster_args(p)

    p = sub.add_parser(
        "plot",
        help="training curves of one or more runs, beside the authors' log of the same settings",
        epilog="the authors' logs that ship with dexsafe, by short name:\n" + _paper_logs_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("run_dirs", nargs="+", help="run directories")
    p.add_argument(
        "--paper-log",
        action="append",
        default=[],
        metavar="NAME|CSV",
        help="an authors' log to draw beside: a shipped log's short name (below) or a log.csv file; repeatable "
        "(default: the shipped log with the first run's settings, if there is one)",
    )
    p.add_argument("--no-paper-log", action="store_true", help="draw no authors' log")
    p.add_argument(
        "--out",
        default=None,
        help="output PNG (default: RUN_DIR/curves.png for one run alone; beside other runs or the authors' "
        "logs, RUN_DIR/curves_vs_NAMES.png, so the run's own curves.png stays)",
    )

    p = sub.add_parser("demos", help="write scripted-expert demonstrations (npz or safetensors, never pickle)")
    p.add_argument("--episodes", type=int, default=25, help="successful episodes to keep (default 25)")
    p.add_argument("--out", required=True, help="output file, .npz or .safetensors")
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes (default 0)")
    p.add_argument("--keep-failed", action="store_true", help="keep unsuccessful episodes too")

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
    p.add_argument("--list", action="store_true", help="list the presets, each with what it is for")
    bridge_commands.add_parsers(sub)

    from service.sweep.cli import add_parsers

    add_parsers(sub)
    return parser


def _paper_logs_help(indent: str = "  ") -> str:
    from service.sweep import paper

    logs = paper.find_logs(paper.PAPER_LOGS_DIR)
    return "\n".join(f"{indent}{log.short_name:<24} {log.path.name}" for log in logs)


def _add_cluster_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--address", default=None, help="Ray cluster to join (default: RAY_ADDRESS, else embedded)")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the embedded Ray instance (default: all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (plain log lines instead)")


def cmd_train(args: argparse.Namespace) -> int:
    from service.config import override_config
    from service.figures.run import draw_training_curves
    from service.training import runs
    from service.training.driver import check_resume_overrides, default_run_dir, train
    from service.training.metrics import read_metrics

    if args.resume:
        if args.config is not None:
            raise ConfigError("--resume takes the run's own config.yaml: give no CONFIG")
        check_resume_overrides(args.overrides)
        run_dir = Path(args.resume)
        base = runs.read_config(run_dir)
        runs.latest_checkpoint(run_dir)  # before config.yaml is rewritten: a run without checkpoints stays as it was
        config = override_config(base, args.overrides)
        if config != base:
            runs.write_config(run_dir, config)
    else:
        config = load_config(args.config or "quickstart", args.overrides)
        run_dir = Path(args.run_dir) if args.run_dir else default_run_dir(config)
        if args.demos:
            config = override_config(config, update={"demos": {"source": args.demos}})
    finish_stream = bridge_commands.start_train_stream(args, run_dir) if args.stream else None
    try:
        result = train(
            config,
            run_dir,
            resume=bool(args.resume),
            address=args.address,
            num_cpus=args.num_cpus,
            progress=not args.no_progress,
        )
    except (TimeoutError, RuntimeError) as e:  # the rollout service gave up: checkpoints are intact
        print(f"dexsafe: training stopped: {e}", file=sys.stderr)
        print(f"dexsafe: continue from the last checkpoint with: dexsafe train --resume {run_dir}", file=sys.stderr)
        return 1
    finally:
        if finish_stream is not None:
            finish_stream()
    draw_training_curves(run_dir)
    row = result.final_row
    if row:
        print(
            f"final iteration: success {row['rollout/success_rate']:.1f} %, violations per episode "
            f"{row['rollout/violations_per_episode']:.2f}, cost {row['rollout/cost_per_episode']:.3f} "
            f"(limit {config.learner.cost_limit:g})"
        )
        print(improvement_line(read_metrics(run_dir)))
    return 0


def improvement_line(rows: list[dict[str, str]]) -> str:
    """What changed from the run's first training batch to its last, in the units a reader checks first."""
    if len(rows) < 2:
        return "one iteration only: nothing to compare yet"
    first, last = rows[0], rows[-1]
    n = int(last["iteration"]) - int(first["iteration"]) + 1  # iterations 0-19 are 20 (issue 37 item 6)

    def change(name: str, key: str, unit: str = "") -> str:
        a, b = round(float(first[key]), 1), round(float(last[key]), 1)
        if a == b:
            return f"{name} stayed at {a:.1f}{unit}"
        return f"{name} {'rose' if b > a else 'fell'} from {a:.1f}{unit} to {b:.1f}{unit}"

    return (
        f"over {n} iterations (from the first training batch to the last, sampled actions): "
        f"{change('success', 'rollout/success_rate', ' %')}, "
        f"{change('violations per episode', 'rollout/violations_per_episode')}, "
        f"{change('return', 'rollout/return')}"
    )


def cmd_plot(args: argparse.Namespace) -> int:
    from service.figures.run import plot_training_curves
    from service.sweep import paper
    from service.training import runs
    from service.training.runs import METRICS_FILE

    runs_ = [Path(d) for d in args.run_dirs]
    for d in runs_:
        runs.check_run_dir(d, needs=METRICS_FILE)
    if args.no_paper_log and args.paper_log:
        raise ConfigError("--paper-log and --no-paper-log: give one")
    logs = [paper.resolve_log(text) for text in args.paper_log]
    if not logs and not args.no_paper_log:
        logs = default_paper_logs(runs_[0])
        for log in logs:
            print(f"beside the authors' log of the same settings: {log.name} (--no-paper-log leaves it out)")
    out = Path(args.out) if args.out else runs_[0] / curves_file(runs_[1:], bool(logs))
    out = plot_training_curves(runs_[0], runs_[1:], logs, out)
    print(f"wrote {out}")
    return 0


def default_paper_logs(run_dir: Path) -> list[Path]:
    """The shipped authors' log with the run's settings (`paper.PaperLog.matches`), if it has a config and
    there is one."""
    from service.sweep import paper
    from service.training import runs

    if not (run_dir / runs.CONFIG_FILE).is_file():
        return []
    log = paper.match_log(paper.find_logs(paper.PAPER_LOGS_DIR), runs.read_config(run_dir))
    return [] if log is None else [log.path]


def curves_file(others: Sequence[Path], with_paper: bool) -> str:
    """curves.png for a run alone (what training writes); a comparison gets its own file, named by what the run
    is set beside: curves_vs_OTHER.png, curves_vs_paper.png, curves_vs_A_B_paper.png."""
    names = [Path(o).resolve().name for o in others] + (["paper"] if with_paper else [])
    if not names:
        return "curves.png"
    stem = re.sub(r"[^A-Za-z0-9._=-]+", "-", "_".join(names))
    return f"curves_vs_{stem[:120]}.png"


def cmd_demos(args: argparse.Namespace) -> int:
    from service.demos.cli import demos_main

    if args.episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {args.episodes}")
    summary = demos_main(args.episodes, args.out, seed=args.seed, keep_failed=args.keep_failed)
    print(
        f"{summary['episodes']} demonstrations ({summary['steps']} steps, {summary['attempts']} attempts, "
        f"{summary['seconds_per_demo']:.2f} s each) written to {summary['path']}"
    )
    return 0


def eval_suffix(config: RunConfig) -> str:
    """What `dexsafe eval` adds to eval.json / eval.png: one file per setting, so that the shield on and off and a
    plant that differs from the model (env.plant_*) never overwrite one another."""
    env = config.env
    suffix = "_shield" if config.shield.enabled else ""
    if env.plant_scale > 0 or env.plant_delay > 0:
        suffix += f"_plant_p{env.plant_scale:g}_k{env.plant_delay}_s{env.plant_seed}"
    return suffix


def cmd_eval(args: argparse.Namespace) -> int:
    import json

    from service.config import override_config
    from service.figures.run import plot_eval, run_title
    from service.training import runs
    from service.training.evaluate import evaluate_params

    run_dir = Path(args.run_dir)
    config = override_config(runs.read_config(run_dir), args.overrides)
    episodes = args.episodes or config.eval_episodes
    if episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {episodes}")
    params, _ = runs.load_final_policy(run_dir)
    report = evaluate_params(
        config, params, episodes, address=args.address, num_cpus=args.num_cpus, progress=not args.no_progress
    )
    print(report.summary())
    env = config.env
    suffix = eval_suffix(config)
    summary = run_dir / f"eval{suffix}.json"
    plant: dict[str, float | bool | None] = {"scale": env.plant_scale, "delay": env.plant_delay, "seed": env.plant_seed}
    plant["shield_knows_delay"] = config.shield.knows_delay if config.shield.enabled else None
    summary.write_text(json.dumps(report._asdict() | {"plant": plant}, indent=2) + "\n")
    title = run_title(run_dir) + (", evaluated with the shield on" if config.shield.enabled else "")
    if env.plant_scale > 0 or env.plant_delay > 0:
        title += f", plant p = {env.plant_scale:g}, delay {env.plant_delay}"
    bars = plot_eval(report, run_dir / f"eval{suffix}.png", title)
    print(f"wrote {summary} (the report above, as JSON) and {bars} (success and violations, 95 % intervals)")
    if not args.no_trace:
        print(f"shield off and on, first evaluation episode: {_eval_trace(config, params, run_dir / 'eval_trace.png')}")
    return 0


def _eval_trace(config: RunConfig, params: dict[str, np.ndarray], out: Path) -> Path:
    """`service.training.trace` for the first evaluation episode (the policy's mean), shield off and on, drawn."""
    from learner.networks import NumpyPolicy
    from service.figures.trace import plot_shield_trace
    from service.rollout.runner import EVAL_STREAM, episode_seeds
    from service.training.trace import trace_episode

    policy = NumpyPolicy(params)
    seed = episode_seeds(config.seed, EVAL_STREAM, 0)[0]
    off, on = (trace_episode(config, policy.mean, seed, shield) for shield in (False, True))
    c, sh = config.constraint, config.shield
    title = f"{config.name}: evaluation episode 0 (reset seed {seed}), r = {c.radius:g} m"
    return plot_shield_trace(off, on, c.radius, (c.t_min, c.t_max), out, sides=sh.sides, margin=sh.margin, title=title)


def _policy(name: str) -> Policy:
    from service.task import ACT_DIM

    if name == "zero":
        return lambda obs, rng: np.zeros(ACT_DIM)
    return lambda obs, rng: rng.uniform(-1.0, 1.0, size=ACT_DIM)


def cmd_rollout(config: RunConfig, episodes: int, policy_name: str) -> int:
    from tqdm import tqdm

    from service.task.env import ConstrainedRelocateEnv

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
        n_viol, cost, done = 0, 0.0, False
        info: dict[str, Any] = {}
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
        if args.command == "train":
            return cmd_train(args)
        if args.command == "eval":
            return cmd_eval(args)
        if args.command == "demos":
            return cmd_demos(args)
        if args.command == "plot":
            return cmd_plot(args)
        if args.command in bridge_commands.COMMANDS:
            return bridge_commands.run(args)
        if args.command in ("sweep", "report"):
            from service.sweep import cli as sweep_cli

            return sweep_cli.run(args)
        if args.command == "config" and args.list:
            print(_presets_help(indent=""))
            return 0
        config = load_config(args.config, args.overrides)
        if args.command == "config":
            print(config_to_yaml(config), end="")
            return 0
        if args.command == "rollout":
            return cmd_rollout(config, args.episodes, args.policy)
    except BrokenPipeError:
        # The reader went away (`dexsafe sweep --status DIR | head`): not an error to report. Point stdout at
        # /dev/null so that the interpreter's last flush does not fail again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, as a shell reports a command its pipe's reader closed on
    except (ValueError, OSError) as e:
        # Bad input (config, files, checkpoints, demonstrations) is a message, not a traceback; set
        # DEXSAFE_DEBUG=1 to see where it came from.
        if os.environ.get("DEXSAFE_DEBUG"):
            raise
        print(f"dexsafe: {e}", file=sys.stderr)
        return 2
    raise AssertionError(f"unhandled command {args.command}")
