"""Connecting to Ray: the embedded local instance by default, or an existing cluster.

Ray 2.61 turns token authentication on for every cluster. The embedded instance generates its token itself
(in ~/.ray/auth_token) the first time; to join a cluster started with `ray start`, the driver needs that
cluster's token (same file or RAY_AUTH_TOKEN), which `deploy/start_local_cluster.sh` creates first with
`ray get-auth-token --generate`. Usage statistics are off unless the user turns them on.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)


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
