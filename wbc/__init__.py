"""wbc: a manipulability-aware whole-body controller for dual-arm humanoid robots.

Layers (imports point down only): ``wbc.analysis`` (the paper's maths) and ``wbc.robot`` (the model) at
the bottom, tasks and constraints above them, the controller above those, backends and scenarios on top.
"""

import os as _os
import sys as _sys

# Headless rendering (wbc.video): MuJoCo picks its OpenGL backend from MUJOCO_GL when it is first imported.
# Without a display GLFW cannot work, so EGL is the default there; a display keeps MuJoCo's own default.
if _sys.platform.startswith("linux") and not (_os.environ.get("DISPLAY") or _os.environ.get("WAYLAND_DISPLAY")):
    _os.environ.setdefault("MUJOCO_GL", "egl")

from wbc.errors import ConfigError, InputError, WbcError
from wbc.robot import Chain, RobotDescription, RobotModel

__all__ = ["Chain", "ConfigError", "InputError", "RobotDescription", "RobotModel", "WbcError"]
__version__ = "0.1.0"
