"""MuJoCo simulation of the paper's two skills with a Franka Panda and an overhead RGB-D camera.

Importing this package sets ``MUJOCO_GL=egl`` (offscreen rendering) unless it is already set; import
it before ``mujoco`` itself if you render.

Main entry points
-----------------
``make_env(skill, **config) -> SimEnv``
    The :class:`keyframe_lfd.improve.Environment` of the simulation (``reset``, ``execute``).
``generate_demos(skill, kind, n, rng) -> list[Demonstration]``
    Scripted kinesthetic demonstrations (:mod:`keyframe_lfd.sim.teacher`); save them with
    :func:`keyframe_lfd.dataset.save`, read them back with :func:`keyframe_lfd.dataset.load`.
``learn_models(demos)``, ``evaluate(env, action, goal, n, rng) -> Evaluation``
    Learn the action and goal models and measure oracle / goal-model success and agreement.
``render_execution(env, keyframes_robot, fps) -> (frames, Execution)``, ``save_video``
    Side view next to the overhead view with the segmentation drawn, for a GIF/MP4.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from .camera import Camera, RGBDFrame, intrinsics  # noqa: E402
from .env import GOAL_DIM, SKILLS, SimConfig, SimEnv, default_config, make_env  # noqa: E402
from .evaluate import Evaluation, evaluate, learn_models  # noqa: E402
from .oracles import OracleResult, close_box_oracle, pour_oracle  # noqa: E402
from .teacher import KINDS, TeacherConfig, demonstrate, generate_demos  # noqa: E402
from .video import render_execution, save_video  # noqa: E402

__all__ = [
    "GOAL_DIM",
    "KINDS",
    "SKILLS",
    "Camera",
    "Evaluation",
    "OracleResult",
    "RGBDFrame",
    "SimConfig",
    "SimEnv",
    "TeacherConfig",
    "close_box_oracle",
    "default_config",
    "demonstrate",
    "evaluate",
    "generate_demos",
    "intrinsics",
    "learn_models",
    "make_env",
    "pour_oracle",
    "render_execution",
    "save_video",
]
