"""Constraints of the differential-IK QP, one class per file (see ``wbc.constraints.constraint``)."""

from wbc.constraints.constraint import Bounds, Constraint, Rows
from wbc.constraints.joint_limits import JointLimitConstraint
from wbc.constraints.nonholonomic import NonHolonomicBase
from wbc.constraints.obstacles import ObstacleConstraint
from wbc.constraints.velocity import AccelerationLimit, VelocityLimit

__all__ = ["AccelerationLimit", "Bounds", "Constraint", "JointLimitConstraint", "NonHolonomicBase",
           "ObstacleConstraint", "Rows", "VelocityLimit"]
