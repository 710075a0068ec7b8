"""What the shield did to one step's action: one type from the compiled kernel to the telemetry."""

from __future__ import annotations

import enum


class ShieldStatus(enum.IntEnum):
    """The shield's verdict on one step. The integer values are what the compiled kernel returns and what the
    batched environment's status arrays hold; `label` is the name in `info["shield_status"]` and in the metric
    keys (`shield/status_projected`, ...)."""

    INACTIVE = 0  # constraint not active, or the commanded point already inside: action unchanged
    PROJECTED = 1  # the command was moved onto the polyhedron (hard constraints met)
    RECOVERING = 2  # the palm is outside, or no reachable command is inside: worst violation minimised
    FALLBACK = 3  # solver failure or non-finite input: hold the palm where it is

    @property
    def label(self) -> str:
        """ "inactive", "projected", "recovering" or "fallback"."""
        return self.name.lower()

    @classmethod
    def _missing_(cls, value: object) -> ShieldStatus | None:
        """A label also names its status: ShieldStatus("projected") is PROJECTED."""
        if isinstance(value, str):
            return cls.__members__.get(value.upper())
        return None
