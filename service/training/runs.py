"""The run directory: resolved config, metrics (CSV + TensorBoard), checkpoints and the final policy.

RUN_DIR/
  config.yaml                    the resolved config, written first
  metrics.csv                    one row per iteration
  tb/                            TensorBoard events (same scalars)
  checkpoints/ckpt_000010.safetensors   learner state + trainer state, checksummed, never pickle
  policy.safetensors, policy.json        the final policy (safetensors + its JSON header, readable)
  demos.npz                      the demonstrations behaviour cloning used (when generated)
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from numpy.typing import NDArray

from learner.policy_io import learner_state_from_bytes, learner_state_to_bytes, load_policy, save_policy
from service.config import RunConfig, build_config, config_to_yaml, load_yaml

CONFIG_FILE = "config.yaml"
METRICS_FILE = "metrics.csv"
POLICY_FILE = "policy.safetensors"
CHECKPOINT_DIR = "checkpoints"
_CKPT = re.compile(r"ckpt_(\d{6})\.safetensors$")


class CheckpointError(ValueError):
    """A checkpoint or run directory that cannot be used, and what to do about it."""


def write_config(run_dir: Path, config: RunConfig) -> None:
    (run_dir / CONFIG_FILE).write_text(config_to_yaml(config))


def check_run_dir(run_dir: Path, needs: str = CONFIG_FILE) -> None:
    """CheckpointError unless `run_dir` is a directory holding `needs`, saying which of the two it is not."""
    if not run_dir.exists():
        raise CheckpointError(f"run directory {run_dir} does not exist")
    if not run_dir.is_dir():
        raise CheckpointError(f"{run_dir} is a file, not a run directory")
    if not (run_dir / needs).is_file():
        raise CheckpointError(f"{run_dir} is not a dexsafe run directory (no {needs})")


#: Settings added after runs were written, with the value those runs implied (not necessarily today's default):
#: an older run's config.yaml without one reads as that value, and its checkpoints' digest leaves it out there.
ADDED_LATER: tuple[tuple[str, str, Any], ...] = (
    ("shield", "learner_action", "executed"),
    # After 63ee6c6 (issues 34 and 35): the Lagrangian learners, CPO's options, the plant, the barrier shield.
    ("learner", "cost_limit_margin", 0.0),
    ("learner", "cost_gradient_folds", 0),
    ("learner", "cost_gradient_min_scale", 0.01),
    ("learner", "line_search_max_ratio", 0.0),
    ("learner", "recovery_kl_delta", None),
    ("learner", "lambda_init", 0.0),
    ("learner", "lagrangian_lr", 10.0),
    ("learner", "pid_kp", 10.0),
    ("learner", "pid_ki", 1.0),
    ("learner", "pid_kd", 10.0),
    ("learner", "pid_smoothing", 0.9),
    ("learner", "lambda_max", 100.0),
    ("env", "plant_scale", 0.0),
    ("env", "plant_delay", 0),
    ("env", "plant_seed", 0),
    ("shield", "barrier_gamma", None),
    ("shield", "knows_delay", False),
    ("shield", "learner_cost", "violation"),
    ("shield", "relinearize_recovery", "always"),
    ("learner", "cost_limit_margin_sigmas", 0.0),
    ("learner", "recovery_cost_fraction", 1.0),
    ("learner", "cost_prediction_window", 0),
    ("learner", "cost_prediction_min_scale", 0.05),
)

#: Settings that act only while another is on (section, key, switch): a run with the switch off is the same run
#: whatever they say, so its checkpoints' digest leaves them out, and it resumes under a default changed since.
ACTS_ONLY_WITH = (
    ("shield", "learner_action", "enabled"),
    ("shield", "learner_cost", "enabled"),
    ("shield", "relinearize_recovery", "enabled"),
)
#: The rule checkpoints were written under until relinearize_recovery joined it (2026-12-25): an unshielded run
#: that wrote `never` into its digest still resumes.
ACTS_ONLY_WITH_UNTIL_2026_12_25 = ACTS_ONLY_WITH[:2]


def without_inert(dumped: dict[str, Any], rules: tuple[tuple[str, str, str], ...] = ACTS_ONLY_WITH) -> dict[str, Any]:
    """A config's `model_dump` without the settings that do not act in it (`rules`, by default `ACTS_ONLY_WITH`):
    two configs that differ only there run the same way."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in dumped.items()}
    for section, key, switch in rules:
        if isinstance(out.get(section), dict) and not out[section].get(switch, True):
            out[section].pop(key, None)
    return out


def read_config(run_dir: Path) -> RunConfig:
    """The run's resolved config.yaml, a setting it predates read as the value it ran with (`ADDED_LATER`)."""
    check_run_dir(run_dir)
    tree = load_yaml(run_dir / CONFIG_FILE)
    for section, key, implied in ADDED_LATER:
        if isinstance(tree.get(section), dict):
            tree[section].setdefault(key, implied)
    return build_config(tree)


# -- checkpoints -------------------------------------------------------------------------------------------
def checkpoint_path(run_dir: Path, iteration: int) -> Path:
    return run_dir / CHECKPOINT_DIR / f"ckpt_{iteration:06d}.safetensors"


def save_checkpoint(
    run_dir: Path,
    iteration: int,
    arrays: Mapping[str, NDArray[Any]],
    metadata: Mapping[str, Any],
    trainer: Mapping[str, Any],
) -> Path:
    """Write atomically (temporary file, then rename): a crash mid-write never leaves a half checkpoint."""
    path = checkpoint_path(run_dir, iteration)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = learner_state_to_bytes(arrays, {"learner": dict(metadata), "trainer": dict(trainer)})
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(blob)
    tmp.replace(path)
    return path


def list_checkpoints(run_dir: Path) -> list[tuple[int, Path]]:
    folder = run_dir / CHECKPOINT_DIR
    found = [(int(m.group(1)), p) for p in folder.glob("ckpt_*.safetensors") if (m := _CKPT.search(p.name))]
    return sorted(found)


def load_checkpoint(path: Path) -> tuple[dict[str, NDArray[Any]], dict[str, Any], dict[str, Any]]:
    """(learner arrays, learner metadata, trainer state); CheckpointError if truncated or corrupted."""
    try:
        arrays, meta = learner_state_from_bytes(path.read_bytes())
        return arrays, meta["learner"], meta["trainer"]
    except (ValueError, KeyError, OSError) as e:
        raise CheckpointError(f"checkpoint {path} is unreadable: {e}") from None


def latest_checkpoint(run_dir: Path) -> tuple[int, Path]:
    found = list_checkpoints(run_dir)
    if not found:
        raise CheckpointError(f"no checkpoint in {run_dir / CHECKPOINT_DIR}: nothing to resume from")
    return found[-1]


# -- the final policy --------------------------------------------------------------------------------------
def save_final_policy(run_dir: Path, params: Mapping[str, NDArray[Any]], metadata: Mapping[str, Any]) -> Path:
    path = run_dir / POLICY_FILE
    save_policy(path, params, metadata)
    (run_dir / "policy.json").write_text(json.dumps(dict(metadata), indent=2, default=str) + "\n")
    return path


def load_final_policy(run_dir: Path) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
    path = run_dir / POLICY_FILE if run_dir.is_dir() else run_dir
    if not path.is_file():
        raise CheckpointError(f"no final policy at {path}: has the run finished? (`dexsafe train --resume`)")
    try:
        return load_policy(path)
    except ValueError as e:
        raise CheckpointError(f"policy file {path} is unreadable: {e}") from None
