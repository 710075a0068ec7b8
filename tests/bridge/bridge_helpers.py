"""Shared helpers of the bridge tests: policies without training, free ports, child processes, waiting."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]
KEY = b"test-key-0123456789abcdef-not-secret"


def make_policy(seed: int = 0, shift: float = 0.0, obs_dim: int = 39) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """A fresh (untrained) policy of the task's shapes; `shift` moves the output bias so that two policies'
    commands differ visibly."""
    from learner.config import LearnerConfig
    from learner.learner import Learner

    learner = Learner(obs_dim, 30, LearnerConfig(), seed=seed)
    params = learner.numpy_params()
    last = max(int(k.split(".")[1]) for k in params if k.startswith("layers."))
    params[f"layers.{last}.bias"] = params[f"layers.{last}.bias"] + np.float32(shift)
    meta = learner.policy_metadata() | {"run": f"test{seed}", "constraint": {}, "shield": {}}
    return params, meta


def write_run(run_dir: Path, params: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """A run directory with a config and a final policy, as `dexsafe train` leaves it."""
    from service.config import RunConfig
    from service.training import runs

    run_dir.mkdir(parents=True, exist_ok=True)
    if not (run_dir / runs.CONFIG_FILE).is_file():
        runs.write_config(run_dir, RunConfig(name="test"))
    runs.save_final_policy(run_dir, params, meta)


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now (bind to port 0), so tests can run in parallel."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate: Callable[[], Any], timeout: float, what: str, interval: float = 0.02) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


class Child:
    """A `dexsafe` subprocess whose output is collected line by line (and kept in a log file)."""

    def __init__(self, args: list[str], log: Path, env: dict[str, str] | None = None) -> None:
        self.log_path = log
        self.lines: list[str] = []
        self._log = log.open("w")
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", *args],
            cwd=REPO,
            env=full_env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            self._log.write(line)
            self._log.flush()

    def wait_for_line(self, needle: str, timeout: float) -> str:
        def found() -> str | None:
            if self.proc.poll() is not None and not any(needle in x for x in self.lines):
                raise AssertionError(
                    f"process exited ({self.proc.returncode}) before printing {needle!r}:\n{self.tail()}"
                )
            return next((x for x in self.lines if needle in x), None)

        return wait_until(found, timeout, f"{needle!r} in {self.log_path.name}")

    def tail(self, n: int = 30) -> str:
        return "\n".join(self.lines[-n:])

    def stop(self, timeout: float = 20.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._reader.join(timeout=5)
        self._log.close()
        return self.proc.returncode
