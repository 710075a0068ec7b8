"""Connecting to Ray: the embedded local instance by default, or an existing cluster.

Ray 2.61 turns token authentication on for every cluster. The embedded instance generates its token itself
(in ~/.ray/auth_token) the first time; to join a cluster started with `ray start`, the driver needs that
cluster's token (same file or RAY_AUTH_TOKEN), which `deploy/start_local_cluster.sh` creates first with
`ray get-auth-token --generate`. Usage statistics are off unless the user turns them on.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import tempfile
from collections.abc import Iterator
from typing import IO

log = logging.getLogger(__name__)


@contextlib.contextmanager
def _captured_output() -> Iterator[IO[bytes]]:
    """File descriptors 1 and 2 into a temporary file inside the block: Ray's C++ core writes there directly."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with tempfile.TemporaryFile(mode="w+b") as sink:
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        try:
            yield sink
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)


def ensure_auth_token_quietly() -> None:
    """Let Ray create its cluster token (~/.ray/auth_token) if there is none, without its "Generated new
    authentication token and saved to ..." line landing in dexsafe's output on a machine's first run. Ray's
    own messages are shown if it fails."""
    try:
        from ray._private.authentication.authentication_token_setup import ensure_token_if_auth_enabled
    except ImportError:  # another Ray version: ray.init does it, and says so
        return
    with _captured_output() as sink:
        try:
            ensure_token_if_auth_enabled(None, create_token_if_missing=True)
            failed = None
        except Exception as e:
            failed = e
        sink.seek(0)
        said = sink.read().decode(errors="replace").strip()
    if failed is not None:
        print(said, file=sys.stderr)
        raise failed
    if said:
        log.info("ray: %s", said)


def connect(address: str | None = None, num_cpus: int | None = None) -> str:
    """Initialise Ray once per process; return the address of the cluster joined.

    `address` (or RAY_ADDRESS) joins an existing cluster; otherwise a new local instance is started with
    `num_cpus` CPUs (default: all), no dashboard. It is started even when a `ray start` cluster runs on this
    machine: a bare `ray.init()` would join the latest such cluster instead.
    """
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    if ray.is_initialized():
        return str(ray.get_runtime_context().gcs_address)
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address:
        log.info("joining Ray cluster at %s", address)
        ray.init(address=address, logging_level=logging.WARNING, log_to_driver=True)
    else:
        ensure_auth_token_quietly()
        ray.init(
            address="local",
            num_cpus=num_cpus,
            include_dashboard=False,
            logging_level=logging.WARNING,
            log_to_driver=True,
            configure_logging=True,
        )
    return str(ray.get_runtime_context().gcs_address)


def shutdown() -> None:
    import ray

    if ray.is_initialized():
        ray.shutdown()
