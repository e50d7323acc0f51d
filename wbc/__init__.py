"""wbc: a manipulability-aware whole-body controller for dual-arm humanoid robots.

Layers (imports point down only): ``wbc.analysis`` (the paper's maths) and ``wbc.robot`` (the model) at
the bottom, tasks and constraints above them, the controller above those, backends and scenarios on top.
"""

from wbc.errors import ConfigError, InputError, WbcError
from wbc.robot import Chain, RobotDescription, RobotModel

__all__ = ["Chain", "ConfigError", "InputError", "RobotDescription", "RobotModel", "WbcError"]
__version__ = "0.1.0"
