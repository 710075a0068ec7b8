"""The run configuration: one typed, frozen, validated tree, YAML presets and `--set key=value` overrides.

Every invalid value is rejected before any work starts, by a `ConfigError` whose message names the key, the
value given and what is allowed. Unknown keys are errors: a typo is never silently ignored.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, Field, ValidationError

from learner.config import BCConfig, LearnerConfig
from shield.config import ConstraintConfig, Frozen, ShieldConfig

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


class ConfigError(ValueError):
    """A configuration value, key or file that dexsafe refuses, with what to change."""


class EnvConfig(Frozen):
    """The constrained relocate environment (the constraint itself is `constraint.*`)."""

    horizon: int = Field(200, ge=1, description="steps per episode (paper: 200)")
    nonfinite_action: Literal["raise", "hold"] = Field(
        "raise", description="NaN/inf action: raise an error, or replace it by the hold action and count it"
    )


class RolloutConfig(Frozen):
    """The Ray rollout service: how many episodes per iteration and who samples them."""

    episodes_per_iteration: int = Field(200, ge=1, description="complete episodes per iteration (paper: 200)")
    num_workers: int = Field(2, ge=1, description="rollout worker actors (one per core is usually best)")
    envs_per_worker: int = Field(8, ge=1, description="environments per worker, stepped with one batched policy")
    worker_cpus: float = Field(1.0, gt=0, description="num_cpus reserved by each worker actor")
    timeout_s: float = Field(600.0, gt=0, description="longest wait for one iteration's episodes, seconds")
    max_worker_failures: int = Field(
        10, ge=0, description="worker deaths tolerated per iteration before the run stops"
    )


class RunConfig(Frozen):
    """Everything one training run needs; logged in full as `config.yaml` in the run directory."""

    name: str = Field("run", description="run name, used for the run directory")
    seed: int = Field(123, description="run seed: episode k of iteration i is seeded from (seed, i, k)")
    iterations: int = Field(300, ge=0, description="policy updates after behaviour cloning")
    checkpoint_every: int = Field(10, ge=1, description="write a resumable checkpoint every k iterations")
    eval_episodes: int = Field(100, ge=1, description="episodes of `dexsafe eval` by default")
    constraint: ConstraintConfig = Field(default_factory=ConstraintConfig)  # type: ignore[arg-type]
    env: EnvConfig = Field(default_factory=EnvConfig)  # type: ignore[arg-type]
    learner: LearnerConfig = Field(default_factory=LearnerConfig)  # type: ignore[arg-type]
    bc: BCConfig = Field(default_factory=BCConfig)  # type: ignore[arg-type]
    shield: ShieldConfig = Field(default_factory=ShieldConfig)  # type: ignore[arg-type]
    rollout: RolloutConfig = Field(default_factory=RolloutConfig)  # type: ignore[arg-type]


# -- YAML --------------------------------------------------------------------------------------------------
class _Loader(yaml.SafeLoader):
    """SafeLoader that reads `1e-4` as a float (YAML 1.1 wants `1.0e-4`, which surprises everyone)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def parse_value(text: str) -> Any:
    """A `--set` value as YAML: `0.03` is a float, `true` a bool, `[64, 64]` a list, `cpo` a string."""
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as e:
        raise ConfigError(f"cannot parse value {text!r}: {e}") from e


def resolve_preset(preset: str | Path) -> Path:
    """A preset name (`cpo`, looked up in configs/) or a path to a YAML file."""
    path = Path(preset)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise ConfigError(f"config file {str(path)!r} does not exist")
        return path
    candidate = CONFIG_DIR / f"{preset}.yaml"
    if not candidate.is_file():
        names = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
        raise ConfigError(f"unknown preset {str(preset)!r}: choose one of {names} or give a YAML file path")
    return candidate


def load_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.load(path.read_text(), Loader=_Loader)
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from e
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config file must be a mapping of keys, got {type(data).__name__}")
    base = data.pop("extends", None)
    if base is not None:
        # A preset may build on another: `extends: cpo` then only the differences.
        return _merge(load_yaml(resolve_preset(base)), data)
    return data


def _merge(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def apply_override(tree: dict[str, Any], assignment: str) -> dict[str, Any]:
    """Apply one `a.b.c=value` to a nested dict (a copy); the key path is checked when validating."""
    key, sep, text = assignment.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"override {assignment!r} must look like key=value, for example constraint.radius=0.03")
    parts = key.strip().split(".")
    update: Any = parse_value(text)
    for part in reversed(parts):
        update = {part: update}
    return _merge(tree, update)


def build_config(tree: Mapping[str, Any]) -> RunConfig:
    try:
        return RunConfig.model_validate(dict(tree))
    except ValidationError as e:
        raise ConfigError(format_validation_error(e)) from None


def load_config(preset: str | Path | None = None, overrides: Sequence[str] = ()) -> RunConfig:
    """Defaults, then the preset (if any), then each `key=value` override, then validation of the whole."""
    tree: dict[str, Any] = load_yaml(resolve_preset(preset)) if preset is not None else {}
    for assignment in overrides:
        tree = apply_override(tree, assignment)
    return build_config(tree)


def config_to_yaml(config: BaseModel) -> str:
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)


# -- error messages ----------------------------------------------------------------------------------------
def _fields_at(model: type[BaseModel], loc: Sequence[Any]) -> list[str]:
    """The keys allowed at the parent of `loc` (for 'unknown key' messages)."""
    current: type[BaseModel] = model
    for part in loc[:-1]:
        field = current.model_fields.get(str(part))
        annotation = field.annotation if field is not None else None
        if not (isinstance(annotation, type) and issubclass(annotation, BaseModel)):
            return []
        current = annotation
    return list(current.model_fields)


def format_validation_error(error: ValidationError, model: type[BaseModel] = RunConfig) -> str:
    lines = []
    for err in error.errors():
        loc = [str(p) for p in err["loc"]]
        key = ".".join(loc) or "<config>"
        if err["type"] == "extra_forbidden":
            allowed = ", ".join(_fields_at(model, loc))
            lines.append(f"unknown key {key!r} (allowed here: {allowed})")
        else:
            msg = err["msg"].removeprefix("Value error, ")
            lines.append(f"{key} = {err.get('input')!r}: {msg}")
    return "invalid configuration:\n  " + "\n  ".join(lines)
