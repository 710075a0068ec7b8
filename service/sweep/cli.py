"""`dexsafe sweep` and `dexsafe report`: their arguments and what they run (service/cli/main.py dispatches here)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path

from service.config import ConfigError, load_yaml
from service.sweep.spec import SweepSpec, Trial, expand, load_sweep, parse_sweep, resolved_sweep_yaml

SWEEP_FILE = "sweep.yaml"


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="run a sweep file's grid of trainings on Ray Tune, each evaluated")
    p.add_argument("file", nargs="?", default=None, help="sweep file, or a name in configs/sweeps/ (exp1, ci, ...)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a key the grid does not vary, in every trial (repeatable)",
    )
    p.add_argument(
        "--seeds",
        default=None,
        help="comma-separated seeds instead of the file's, e.g. 123,1,2; with --resume, the sweep's seeds and more",
    )
    p.add_argument(
        "--resume",
        metavar="SWEEP_DIR",
        help="continue an interrupted sweep: finished trials are kept (--seeds adds seeds to it)",
    )
    p.add_argument("--out", metavar="SWEEP_DIR", help="the sweep directory (default runs/sweeps/NAME-TIMESTAMP)")
    p.add_argument("--dry-run", action="store_true", help="print the trials and their resources, run nothing")
    p.add_argument("--address", default=None, help="Ray cluster to join (default: RAY_ADDRESS, else embedded)")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the embedded Ray instance (default: all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar: a line every 10 %% instead")
    p.add_argument(
        "--status",
        nargs="+",
        metavar="SWEEP_DIR",
        help="where sweeps stand (e.g. detached ones), from their files: each trial's state, iterations, pace, and "
        "the time still to go; a directory of sweep directories counts as all of them; runs nothing",
    )

    p = sub.add_parser("report", help="figures (the paper's Fig. 3-5, the shield) and a table from sweeps")
    p.add_argument("sweep_dirs", nargs="+", metavar="SWEEP_DIR", help="one or more sweep directories")
    p.add_argument(
        "--paper-logs",
        metavar="DIR",
        help="the authors' logs to overlay (default: the ones shipped in service/sweep/paper_logs/)",
    )
    p.add_argument("--out", metavar="DIR", help="where to write (default SWEEP_DIR/report of the first)")
    p.add_argument(
        "--robustness",
        nargs="+",
        default=[],
        metavar="JSON",
        help="benchmarks/bench_robustness.py --json files, or directories of them: a table and a figure of the "
        "shield on perturbed plants",
    )


def _seeds(text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        return [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ConfigError(f"--seeds must be comma-separated integers, e.g. 123,1,2; got {text!r}") from None


def _added_seeds(spec: SweepSpec, seeds: list[int] | None) -> list[int]:
    """The seeds `--resume --seeds` adds to the sweep: all it has must stay (its trials are on disk)."""
    if seeds is None:
        return []
    kept = set(seeds)
    dropped = [s for s in spec.seeds if s not in kept]
    if dropped:
        raise ConfigError(
            f"--seeds with --resume adds seeds to the sweep; it must keep the sweep's seeds {spec.seeds} "
            f"(missing: {', '.join(map(str, dropped))})"
        )
    return [s for s in seeds if s not in spec.seeds]


def dry_run_text(spec: SweepSpec, trials: Sequence[Trial], sweep_dir: Path) -> str:
    """The trials, their settings and resources, and the sweep's totals, as `--dry-run` prints them."""
    width = max(len("trial"), *(len(t.id) for t in trials))
    swidth = max(len("settings"), *(len(t.settings) for t in trials))
    lines = [
        f"sweep {spec.name}: {len(trials)} trials into {sweep_dir}"
        + (f" ({spec.description})" if spec.description else ""),
        f"  {'trial':<{width}}  {'settings':<{swidth}}  {'seed':>5}  {'iterations':>10}  {'episodes/it':>11}  "
        f"{'steps/ep':>8}  {'CPUs':>4}",
    ]
    iterations = episodes = steps = 0
    for t in trials:
        c = t.config
        cpus = spec.learner_cpus + t.cpus
        lines.append(
            f"  {t.id:<{width}}  {t.settings:<{swidth}}  {t.seed:>5}  {c.iterations:>10}  "
            f"{c.rollout.episodes_per_iteration:>11}  {c.env.horizon:>8}  {cpus:>4g}"
        )
        iterations += c.iterations
        episodes += c.iterations * c.rollout.episodes_per_iteration
        steps += c.iterations * c.rollout.episodes_per_iteration * c.env.horizon
    evals = len(trials) * spec.eval_episodes
    shielded = sum(t.config.shield.enabled for t in trials)
    extra = len(spec.extra_evals)
    lines.append(
        f"total: {iterations:,} iterations, {episodes:,} training episodes ({steps:,} steps); "
        f"{evals * (1 + extra) + shielded * spec.eval_episodes:,} evaluation episodes ({spec.eval_episodes} per "
        "trial"
        + (f", twice for the {shielded} shielded: shield on and off" if shielded else "")
        + (f", and once more in each of {extra} other evaluations ({', '.join(spec.extra_evals)})" if extra else "")
        + f"); each trial retried up to {spec.max_failures} times"
    )
    return "\n".join(lines)


def cmd_sweep(args: argparse.Namespace) -> int:
    from service.sweep.index import FINISHED, INDEX_FILE
    from service.sweep.tune import run_sweep

    if args.status:
        if args.file or args.resume or args.overrides or args.out or args.seeds or args.dry_run:
            raise ConfigError(
                "--status only reads sweep directories: give no FILE, --resume, --set, --seeds, --out or --dry-run"
            )
        from service.sweep.status import status_text, sweep_status

        print(status_text(sweep_status(args.status)))
        return 0
    if args.resume:
        if args.file or args.overrides or args.out:
            raise ConfigError("--resume runs the sweep as it started: give no FILE, --set or --out")
        sweep_dir = Path(args.resume)
        if not (sweep_dir / SWEEP_FILE).is_file():
            raise ConfigError(f"{sweep_dir} is not a sweep directory (no {SWEEP_FILE})")
        source = str(sweep_dir / SWEEP_FILE)
        spec = parse_sweep(load_yaml(sweep_dir / SWEEP_FILE), source)
        added = _added_seeds(spec, _seeds(args.seeds))
        if added:
            spec = parse_sweep(spec.model_dump(mode="json") | {"seeds": [*spec.seeds, *added]}, "--seeds")
        trials = expand(spec, source=source)
        if added and not args.dry_run:
            (sweep_dir / SWEEP_FILE).write_text(resolved_sweep_yaml(spec, [], None))
            print(f"dexsafe sweep: seeds {', '.join(map(str, added))} added to {spec.name}", flush=True)
    else:
        if args.file is None:
            raise ConfigError("give a sweep file (e.g. configs/sweeps/ci.yaml, or its name: ci) or --resume SWEEP_DIR")
        spec = load_sweep(args.file)
        seeds = _seeds(args.seeds)
        trials = expand(spec, args.overrides, seeds, source=str(args.file))
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        sweep_dir = Path(args.out) if args.out else Path("runs") / "sweeps" / f"{spec.name}-{stamp}"
        if args.dry_run:
            print(dry_run_text(spec, trials, sweep_dir))
            return 0
        if sweep_dir.exists() and any(sweep_dir.iterdir()):
            raise ConfigError(f"sweep directory {sweep_dir} exists and is not empty: continue it with --resume")
        sweep_dir.mkdir(parents=True, exist_ok=True)
        (sweep_dir / SWEEP_FILE).write_text(resolved_sweep_yaml(spec, args.overrides, seeds))
    if args.dry_run:
        print(dry_run_text(spec, trials, sweep_dir))
        return 0
    sweep_dir = sweep_dir.resolve()
    print(f"dexsafe sweep: {spec.name}, {len(trials)} trials, in {sweep_dir}", flush=True)
    try:
        statuses = run_sweep(
            spec, trials, sweep_dir, address=args.address, num_cpus=args.num_cpus, progress=not args.no_progress
        )
    except KeyboardInterrupt:
        print(f"\ndexsafe: sweep interrupted; continue with: dexsafe sweep --resume {sweep_dir}", file=sys.stderr)
        return 130
    done = sum(s.status == FINISHED for s in statuses)
    print(f"dexsafe sweep: {done}/{len(statuses)} trials finished; index in {sweep_dir / INDEX_FILE}", flush=True)
    if done < len(statuses):
        failed = [s.trial.id for s in statuses if s.status != FINISHED]
        print(
            f"dexsafe: {len(failed)} trials did not finish ({', '.join(failed)}): logs in {sweep_dir / 'logs'}; "
            f"continue with: dexsafe sweep --resume {sweep_dir}",
            file=sys.stderr,
        )
        return 1
    print(f"dexsafe sweep: report with: dexsafe report {sweep_dir}", flush=True)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from service.sweep.report import write_report
    from service.sweep.robustness import load_cells

    dirs = [Path(d) for d in args.sweep_dirs]
    for d in dirs:
        if not (d / SWEEP_FILE).is_file():
            raise ConfigError(f"{d} is not a sweep directory (no {SWEEP_FILE})")
    paper = Path(args.paper_logs) if args.paper_logs else None
    if paper is not None and not paper.is_dir():
        raise ConfigError(f"--paper-logs {paper}: no such directory")
    out = Path(args.out) if args.out else dirs[0] / "report"
    try:
        cells = load_cells([Path(p) for p in args.robustness]) if args.robustness else []
    except ValueError as e:
        raise ConfigError(f"--robustness: {e}") from None
    written = write_report(dirs, out, paper, cells)
    for path in written:
        print(f"wrote {path}")
    return 0


def run(args: argparse.Namespace) -> int:
    return cmd_sweep(args) if args.command == "sweep" else cmd_report(args)
