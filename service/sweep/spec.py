"""The sweep file: a base preset, a grid of overrides, seeds; expanded into trials, each validated whole.

    name: exp1
    base: cpo                                  # a preset from configs/ or a YAML file
    set: [iterations=200]                      # `--set` overrides for every trial
    grid:                                      # the product of the axes; one axis's keys vary together
      - preset: [cpo, trpo, trpo_rp]
      - constraint.radius: [0.10, 0.05, 0.03]
      - [constraint.penalty=10 learner.cost_limit=250, ...]   # or points in `--set` syntax
    seeds: [123, 1, 2]
    extra_evals:                               # more evaluations of each final policy, after the usual ones
      plant_p0.2: [env.plant_scale=0.2]

Every trial's run config is built (defaults, preset, overrides) before anything starts, so a typo in a key or a
bad value anywhere in the grid stops the sweep with the trial and the key named, as `dexsafe train` does.
"""

from __future__ import annotations

import itertools
import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

from pydantic import Field, ValidationError, field_validator

from service.config import (
    ConfigError,
    RunConfig,
    apply_override,
    build_config,
    config_to_yaml,
    load_yaml,
    override_config,
    parse_value,
    resolve_preset,
)
from shield.config import Frozen

SWEEP_DIR = Path(__file__).resolve().parent.parent.parent / "configs" / "sweeps"

#: The grid key that picks a trial's preset instead of setting a config key.
PRESET = "preset"
#: Keys a grid or `--set` may not vary: the seeds are their own list, and a trial's name is its id.
RESERVED = ("seed", "name")
#: Short names in trial ids and labels: the paper's symbols where it has them.
SHORT_NAMES = {"constraint.radius": "r", "constraint.penalty": "c", "learner.cost_limit": "cl"}
#: Names of the evaluations every trial makes (service/sweep/evaluate.py): not names for `extra_evals`.
EVALUATIONS = ("as_trained", "shield_off")
#: The parts of a run config an extra evaluation may change: it rolls out the trained policy again, so the
#: learner's, behaviour cloning's and the demonstrations' settings have no say (the network's would not load).
EVAL_SECTIONS = ("env", "constraint", "shield", "rollout")
_EVAL_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_.-]*")

Point = tuple[tuple[str, Any], ...]


class SweepSpec(Frozen):
    """A sweep file: which runs to make (the grid times the seeds) and how to run and evaluate them."""

    name: str = Field(description="sweep name: the default sweep directory is runs/sweeps/NAME-TIMESTAMP")
    description: str = Field("", description="one line on what the sweep measures (shown by --dry-run)")
    base: str = Field("cpo", description="preset (configs/NAME.yaml) or YAML file every trial starts from")
    set: list[str] = Field(
        default_factory=list, description="`--set key=value` overrides for every trial, after its preset"
    )
    grid: list[dict[str, list[Any]] | list[str | list[str]]] = Field(
        default_factory=list,
        description=(
            "axes whose product gives the trials. An axis is a mapping of keys to equal-length lists (the keys "
            "vary together: the i-th values form a point) or a list of points in `--set` syntax (a point: one "
            "'key=value' string, several separated by spaces, or a list of them). The key 'preset' picks "
            "the trial's preset instead of `base`"
        ),
    )
    seeds: list[int] = Field([123, 1, 2], min_length=1, description="run seeds: every grid point runs once per seed")
    eval_episodes: int = Field(500, ge=1, description="seeded evaluation roll-outs of each final policy (paper: 500)")
    learner_cpus: float = Field(
        0.0,
        ge=0,
        description=(
            "CPUs each trial reserves for its learner besides its rollout workers' (rollout.num_workers x "
            "rollout.worker_cpus). 0: the learner uses the workers' CPUs, which idle while it updates (an "
            "iteration samples, then learns), so 2 workers of 1 CPU fill a 2-core machine with one trial"
        ),
    )
    max_failures: int = Field(2, ge=0, description="retries of a crashed trial, each from its last checkpoint")
    max_concurrent_trials: int = Field(0, ge=0, description="trials at once (0: as many as the CPUs hold)")
    extra_evals: dict[str, list[str]] = Field(
        default_factory=dict,
        description=(
            "more evaluations of each final policy, after the usual ones (as trained, and shield off for a shielded "
            "trial), from the same resets: NAME: [key=value, ...], `--set` overrides of the trial's env, "
            "constraint, shield and rollout settings, e.g. plant_p0.2: [env.plant_scale=0.2]. Each is stored "
            "under NAME in evaluation.json and reported in the section Other evaluations of `dexsafe report`"
        ),
    )

    @field_validator("extra_evals")
    @classmethod
    def _eval_names(cls, evals: dict[str, list[str]]) -> dict[str, list[str]]:
        for name, overrides in evals.items():
            if name in EVALUATIONS:
                raise ValueError(f"{name!r} is the name of an evaluation every trial makes: choose another")
            if not _EVAL_NAME.fullmatch(name):
                raise ValueError(f"{name!r}: a name is a letter, then letters, digits, '_', '.' or '-'")
            if not overrides:
                raise ValueError(f"{name}: give at least one key=value (without, it is the evaluation as trained)")
        return evals

    @field_validator("seeds")
    @classmethod
    def _distinct_seeds(cls, seeds: list[int]) -> list[int]:
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds must be distinct, got {seeds}")
        if any(s < 0 for s in seeds):
            raise ValueError(f"seeds must be >= 0, got {seeds}")
        return seeds


class Trial(NamedTuple):
    """One run of the sweep: `config` is the resolved, validated run config of `dexsafe train`."""

    id: str
    point: Point  # the grid values of this trial, axis by axis (('preset', 'cpo'), ('constraint.radius', 0.05))
    seed: int
    overrides: tuple[str, ...]  # every `--set` applied after the preset, in order
    preset: str
    config: RunConfig

    @property
    def settings(self) -> str:
        """The grid point in `--set` syntax: `preset=cpo constraint.radius=0.05`."""
        return " ".join(f"{k}={set_text(v)}" for k, v in self.point)

    @property
    def cpus(self) -> float:
        return self.config.rollout.num_workers * self.config.rollout.worker_cpus


def load_sweep(source: str | Path) -> SweepSpec:
    """A sweep file by path, or by name from configs/sweeps/ (`ci` is configs/sweeps/ci.yaml)."""
    path = Path(source)
    if not path.is_file():
        candidate = SWEEP_DIR / f"{source}.yaml"
        if path.suffix in (".yaml", ".yml") or not candidate.is_file():
            names = sorted(p.stem for p in SWEEP_DIR.glob("*.yaml"))
            raise ConfigError(f"sweep file {str(source)!r} does not exist (sweeps in configs/sweeps/: {names})")
        path = candidate
    return parse_sweep(load_yaml(path), str(path))


def parse_sweep(tree: dict[str, Any], source: str = "<sweep>") -> SweepSpec:
    try:
        return SweepSpec.model_validate(tree)
    except ValidationError as e:
        lines = []
        for err in e.errors():
            key = ".".join(str(p) for p in err["loc"]) or "<sweep>"
            if err["type"] == "extra_forbidden":
                lines.append(f"unknown key {key!r} (allowed: {', '.join(SweepSpec.model_fields)})")
            else:
                lines.append(f"{key} = {err.get('input')!r}: {err['msg'].removeprefix('Value error, ')}")
        raise ConfigError(f"{source}: invalid sweep: " + "; ".join(lines)) from None


def set_text(value: Any) -> str:
    """A value as the text of `--set key=TEXT` (YAML flow syntax), so that `parse_value(TEXT) == value`."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return value
    return json.dumps(value)


def _axis_points(axis: dict[str, list[Any]] | list[str | list[str]], where: str) -> list[Point]:
    if isinstance(axis, dict):
        if not axis:
            raise ConfigError(f"{where}: an axis needs at least one key")
        lengths = {key: len(values) for key, values in axis.items()}
        if len(set(lengths.values())) != 1 or 0 in lengths.values():
            raise ConfigError(f"{where}: the keys of one axis vary together and need equal, non-empty lists: {lengths}")
        n = next(iter(lengths.values()))
        return [tuple((key, values[i]) for key, values in axis.items()) for i in range(n)]
    if not axis:
        raise ConfigError(f"{where}: an axis needs at least one point")
    points = []
    for item in axis:
        assignments = item.split() if isinstance(item, str) else item
        point = []
        for text in assignments:
            key, sep, value = text.partition("=")
            if not sep or not key.strip():
                raise ConfigError(f"{where}: {text!r} must look like key=value, for example constraint.radius=0.03")
            point.append((key.strip(), parse_value(value)))
        points.append(tuple(point))
    return points


def _short(key: str, keys: Sequence[str]) -> str:
    name = SHORT_NAMES.get(key, key.rsplit(".", 1)[-1])
    clashes = [k for k in keys if k != key and SHORT_NAMES.get(k, k.rsplit(".", 1)[-1]) == name]
    return key if clashes else name


def _trial_id(point: Point, seed: int, keys: Sequence[str]) -> str:
    parts = [Path(str(v)).stem if k == PRESET else f"{_short(k, keys)}={set_text(v)}" for k, v in point]
    # Directory names: anything but letters, digits and . = + - becomes _ (a list value's brackets, a path's /).
    return ",".join(re.sub(r"[^\w.=+-]", "_", part) for part in [*parts, f"seed={seed}"])


def expand(
    spec: SweepSpec,
    overrides: Sequence[str] = (),
    seeds: Sequence[int] | None = None,
    source: str = "<sweep>",
) -> list[Trial]:
    """Every trial of the sweep, its run config validated: base preset (or the point's), the sweep's `set`, the
    grid point, then `overrides` (the command line's `--set`), the seed and the trial's id as its name."""
    axes = [_axis_points(axis, f"{source}: grid axis {i + 1}") for i, axis in enumerate(spec.grid)]
    keys = [key for axis in axes for key, _ in axis[0]]
    for key in keys:
        if keys.count(key) > 1:
            raise ConfigError(f"{source}: grid key {key!r} is in more than one axis")
        if key in RESERVED:
            raise ConfigError(f"{source}: grid key {key!r} cannot vary in a grid (seeds: `seeds`; names: trial ids)")
    for axis_index, axis in enumerate(axes):
        for point in axis:
            if [k for k, _ in point] != [k for k, _ in axis[0]]:
                raise ConfigError(f"{source}: grid axis {axis_index + 1}: every point must set the same keys")
    for item in [*spec.set, *overrides]:
        key = item.partition("=")[0].strip()
        if key in RESERVED or key == PRESET:
            what = "--seeds" if key == "seed" else "the grid" if key == PRESET else "nothing (a trial's name is its id)"
            raise ConfigError(f"{source}: --set {key} is not allowed in a sweep: use {what}")
        if item in overrides and key in keys:
            raise ConfigError(f"{source}: --set {key}: the grid varies {key}; change the sweep file instead")
    seed_list = list(seeds) if seeds is not None else spec.seeds
    if len(set(seed_list)) != len(seed_list) or not seed_list:
        raise ConfigError(f"--seeds must be distinct and not empty, got {seed_list}")

    points: list[Point] = [
        tuple(pair for axis_point in combo for pair in axis_point) for combo in itertools.product(*axes)
    ]
    trials: list[Trial] = []
    # Seed by seed: trials start in this order, so a sweep stopped part way has every grid point on its first
    # seeds, a comparison already, rather than a few points on every seed.
    for seed in seed_list:
        for point in points:
            preset = str(dict(point).get(PRESET, spec.base))
            grid_sets = [f"{k}={set_text(v)}" for k, v in point if k != PRESET]
            trial_id = _trial_id(point, seed, keys)
            sets = (*spec.set, *grid_sets, *overrides, f"seed={seed}", f"name={trial_id}")
            try:
                tree = load_yaml(resolve_preset(preset))
                for assignment in sets:
                    tree = apply_override(tree, assignment)
                config = build_config(tree)
            except ConfigError as e:
                head, *rest = str(e).splitlines()
                detail = " ".join([head, "; ".join(line.strip() for line in rest)]).strip()
                raise ConfigError(f"{source}: trial {trial_id}: {detail}") from None
            trials.append(Trial(trial_id, point, seed, sets, preset, config))
    ids = [t.id for t in trials]
    duplicates = sorted({i for i in ids if ids.count(i) > 1})
    if duplicates:
        raise ConfigError(f"{source}: trials with the same id {duplicates}: two grid points give the same values")
    for name, eval_overrides in spec.extra_evals.items():
        check_extra_eval(name, eval_overrides, trials, source)
    return trials


def check_extra_eval(name: str, overrides: Sequence[str], trials: Sequence[Trial], source: str = "<sweep>") -> None:
    """Refuse an extra evaluation that could not run: a key outside `EVAL_SECTIONS`, a bad key or value (the
    first trial's config overridden, validated), or rollout workers the trial's placement group cannot hold
    (they would wait for CPUs that never free)."""
    where = f"{source}: extra_evals.{name}"
    for item in overrides:
        key, sep, _ = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{where}: {item!r} must look like key=value, for example env.plant_scale=0.2")
        if key.strip().split(".", 1)[0] not in EVAL_SECTIONS:
            raise ConfigError(
                f"{where}: {key.strip()} cannot change in an evaluation of the trained policy: only "
                f"{', '.join(s + '.*' for s in EVAL_SECTIONS)} keys can"
            )
    if not trials:
        return
    try:
        override_config(trials[0].config, overrides)
    except ConfigError as e:
        head, *rest = str(e).splitlines()
        detail = " ".join([head, "; ".join(line.strip() for line in rest)]).strip()
        raise ConfigError(f"{where}: {detail}") from None
    if not any(item.startswith("rollout.") for item in overrides):
        return
    for trial in trials:
        r, t = override_config(trial.config, overrides).rollout, trial.config.rollout
        if r.worker_cpus > t.worker_cpus or r.num_workers > t.num_workers:
            raise ConfigError(
                f"{where}: {r.num_workers} rollout workers x {r.worker_cpus:g} CPU do not fit in trial {trial.id}'s "
                f"{t.num_workers} x {t.worker_cpus:g} (an evaluation runs in the trial's CPUs)"
            )


def resolved_sweep_yaml(spec: SweepSpec, overrides: Sequence[str], seeds: Sequence[int] | None) -> str:
    """The sweep as run: the file's spec with the command line's `--set` appended and `--seeds` applied.
    `--resume` rebuilds exactly these trials from it."""
    resolved = spec.model_copy(update={"set": [*spec.set, *overrides], "seeds": list(seeds or spec.seeds)})
    return config_to_yaml(resolved)
