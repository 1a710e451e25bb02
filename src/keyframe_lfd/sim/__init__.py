"""MuJoCo simulation of the paper's two skills with a Franka Panda and an overhead RGB-D camera.

Importing this package sets ``MUJOCO_GL=egl`` (offscreen rendering) unless it is already set; import
it before ``mujoco`` itself if you render.

Main entry points
-----------------
``make_env(skill)``
    A :class:`SimEnv` (the :class:`keyframe_lfd.improve.Environment` of the simulation).
``keyframe_lfd.sim.teacher``
    Scripted kinesthetic demonstrations (``demonstrate``/``generate_demos``).
``keyframe_lfd.sim.video``
    Side-view and overhead frames of one execution, for a GIF/MP4.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from .camera import Camera, RGBDFrame, intrinsics  # noqa: E402
from .env import GOAL_DIM, SKILLS, SimConfig, SimEnv, default_config, make_env  # noqa: E402
from .oracles import OracleResult, close_box_oracle, pour_oracle  # noqa: E402

__all__ = [
    "GOAL_DIM",
    "SKILLS",
    "Camera",
    "OracleResult",
    "RGBDFrame",
    "SimConfig",
    "SimEnv",
    "close_box_oracle",
    "default_config",
    "intrinsics",
    "make_env",
    "pour_oracle",
]
