"""Constraints of the differential-IK QP, one class per file (see ``wbc.constraints.base``)."""

from wbc.constraints.base import Bounds, Constraint, Rows

__all__ = ["Bounds", "Constraint", "Rows"]
