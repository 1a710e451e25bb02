"""MuJoCo simulation of the paper's skills with a Franka Panda and an overhead RGB-D camera.

Rendering is offscreen: set ``MUJOCO_GL=egl`` (or ``osmesa``) in the environment before ``mujoco``
is first imported (the command line and the test suite do; importing this package sets nothing).

Main entry points
-----------------
``make_env(skill, **config) -> SimEnv``
    The :class:`keyframe_lfd.environment.Environment` of the simulation (``reset``, ``execute``).
``SKILLS``, ``register_skill(Skill(...))``
    The skills, as data (:mod:`keyframe_lfd.sim.skills`).
``generate_demos(skill, kind, n, rng) -> list[Demonstration]``
    Scripted kinesthetic demonstrations (:mod:`keyframe_lfd.sim.teacher`); save them with
    :func:`keyframe_lfd.dataset.save`, read them back with :func:`keyframe_lfd.dataset.load`.
``evaluate(env, action, goal, n, rng) -> Evaluation``
    Measure oracle / goal-model success and agreement.
``render_execution(env, keyframes_robot, fps) -> (frames, Execution)``, ``save_video``
    Side view next to the overhead view with the segmentation drawn, for a GIF/MP4.
"""

from .camera import Camera, RenderError, RGBDFrame, intrinsics
from .env import SimConfig, SimEnv, default_config, make_env
from .evaluate import Evaluation, evaluate
from .skills import SKILLS, OracleResult, Posture, Skill, get_skill, register_skill
from .teacher import TeacherConfig, demonstrate, generate_demos
from .video import render_execution, save_video

#: The simulated world's version: raised when a change of the objects, the arms, the physics or
#: the scripted teacher changes what a run computes. Every run records it (``config.json``), and
#: a finished run of another world is not reused (:func:`keyframe_lfd.run.run_one`), so that one
#: table never mixes two worlds. 1: the box with a sticky hinge and a lagging stiff arm (up to
#: 2026-12-21); 2: the physical box and arms (issue 24).
WORLD_VERSION = 2

__all__ = [
    "SKILLS",
    "WORLD_VERSION",
    "Camera",
    "Evaluation",
    "OracleResult",
    "Posture",
    "RGBDFrame",
    "RenderError",
    "SimConfig",
    "SimEnv",
    "Skill",
    "TeacherConfig",
    "default_config",
    "demonstrate",
    "evaluate",
    "generate_demos",
    "get_skill",
    "intrinsics",
    "make_env",
    "register_skill",
    "render_execution",
    "save_video",
]
