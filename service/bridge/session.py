"""Opening a Zenoh session from a config file plus the process's own endpoints.

Each process opens its own session and closes it before it exits (a session never crosses a fork). Large
payloads (policies) are put reliably with blocking congestion control, so a slow link delays them instead of
dropping them; the control loop's small messages drop rather than queue behind a stalled peer.
"""

from __future__ import annotations

import json
from typing import Any

import zenoh

from service.bridge.config import ZenohSettings


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    path = settings.config_file
    if not path.is_file():
        raise ValueError(f"Zenoh config file {path} does not exist")
    try:
        config = zenoh.Config.from_file(str(path))
        # Always set, even when empty: Zenoh's default for a peer is to listen on every interface.
        config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        config.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    except zenoh.ZError as e:
        raise ValueError(f"Zenoh config {path}: {e}") from None
    return config


def open_session(settings: ZenohSettings) -> zenoh.Session:
    config = zenoh_config(settings)
    try:
        return zenoh.open(config)
    except zenoh.ZError as e:
        raise OSError(f"cannot open a Zenoh session (listen {list(settings.listen)}): {e}") from None


#: Policies: never dropped, never reordered.
POLICY_QOS: dict[str, Any] = {
    "congestion_control": zenoh.CongestionControl.BLOCK,
    "reliability": zenoh.Reliability.RELIABLE,
}
#: Control traffic: a late command is worthless, so a full queue drops instead of stalling the loop.
CONTROL_QOS: dict[str, Any] = {
    "congestion_control": zenoh.CongestionControl.DROP,
    "priority": zenoh.Priority.REAL_TIME,
    "express": True,
}
#: A lockstep robot's inputs: it waits for each answer anyway, so they block rather than drop (a dropped
#: state or pose under load made two seeded runs differ).
LOCKSTEP_QOS: dict[str, Any] = {
    "congestion_control": zenoh.CongestionControl.BLOCK,
    "reliability": zenoh.Reliability.RELIABLE,
    "priority": zenoh.Priority.REAL_TIME,
}
