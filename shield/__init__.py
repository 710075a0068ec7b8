"""Constraint geometry (Eq. 1 of the paper) and the QP action shield. Pure numpy: no ray, no zenoh."""

from shield.config import ConstraintConfig, ShieldConfig
from shield.geometry import CylinderGeometry, cylinder_coordinates, step_cost, violation_count

__all__ = [
    "ConstraintConfig",
    "CylinderGeometry",
    "ShieldConfig",
    "cylinder_coordinates",
    "step_cost",
    "violation_count",
]
