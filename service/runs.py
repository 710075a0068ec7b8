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

import csv
import json
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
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


def read_config(run_dir: Path) -> RunConfig:
    check_run_dir(run_dir)
    return build_config(load_yaml(run_dir / CONFIG_FILE))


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


# -- metrics -----------------------------------------------------------------------------------------------
class MetricsLog:
    """metrics.csv plus TensorBoard events. Resuming after `completed` iterations keeps the rows of iterations
    0..completed-1 and drops what an interrupted run wrote after its last checkpoint, in both."""

    def __init__(self, run_dir: Path, completed: int | None = None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.path = run_dir / METRICS_FILE
        self.columns: list[str] | None = None
        if completed is not None and self.path.is_file():
            try:
                with self.path.open(newline="") as f:
                    rows = [r for r in csv.DictReader(f) if int(r["iteration"]) < completed]
            except (KeyError, ValueError, TypeError, csv.Error) as e:
                raise CheckpointError(
                    f"{self.path} is not a dexsafe metrics file ({type(e).__name__}: {e}); move it away to resume"
                ) from None
            if rows:
                self.columns = list(rows[0])
                self._rewrite(rows)
            else:
                self.path.unlink()
        elif self.path.exists():
            self.path.unlink()
        # purge_step: TensorBoard drops the events the interrupted run wrote after the checkpoint.
        self.tb = SummaryWriter(str(run_dir / "tb"), purge_step=completed)

    def _rewrite(self, rows: list[dict[str, Any]]) -> None:
        assert self.columns is not None
        tmp = self.path.with_name(self.path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.columns)
            w.writeheader()
            w.writerows(rows)
        tmp.replace(self.path)

    def write(self, row: Mapping[str, Any]) -> None:
        row = dict(row)
        if self.columns is None:
            self.columns = list(row)
            with self.path.open("w", newline="") as f:
                csv.DictWriter(f, fieldnames=self.columns).writeheader()
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore").writerow(row)
        step = int(row["iteration"])
        for key, value in row.items():
            if key != "iteration" and isinstance(value, int | float) and math.isfinite(float(value)):
                self.tb.add_scalar(key, value, step)
        self.tb.flush()

    def close(self) -> None:
        self.tb.close()


def read_metrics(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / METRICS_FILE).open(newline="") as f:
        return list(csv.DictReader(f))


def mean_ci95(values: NDArray[np.floating]) -> tuple[float, float]:
    """Mean and the half-width of its normal-approximation 95 % confidence interval (1.96 standard errors)."""
    v = np.asarray(values, dtype=np.float64)
    if v.size < 2:
        return float(v.mean()) if v.size else math.nan, math.nan
    return float(v.mean()), float(1.96 * v.std(ddof=1) / math.sqrt(v.size))


def wilson_ci95(successes: int, n: int) -> tuple[float, float]:
    """Wilson score 95 % interval (low, high) of a success rate: honest near 0 % and 100 %."""
    if n == 0:
        return math.nan, math.nan
    z, p = 1.96, successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)
