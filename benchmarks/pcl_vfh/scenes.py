"""Segments of rendered frames for the VFH comparison with PCL.

Two objects of the simulation (:func:`keyframe_lfd.sim.make_env`), each at chosen yaws, seen by
the overhead camera and segmented by :func:`keyframe_lfd.perception.perceive`:

- ``box``: the close-the-box skill's box (the lid at its start angle, 110 deg open);
- ``cylinder``: the pour skill's bowl, a 24-sided cylindrical container (so its view repeats
  every 15 deg of yaw: the default yaws are distinct modulo 15 deg).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from keyframe_lfd.perception import Percept, perceive  # noqa: E402
from keyframe_lfd.sim import RGBDFrame, SimEnv, make_env  # noqa: E402

YAWS_DEG = (-10.0, 3.0, 12.0)
OBJECTS = {"box": "close-box", "cylinder": "pour"}


@dataclass(frozen=True)
class Segment:
    """One segmented object.

    Attributes
    ----------
    name : str
        ``"box"`` or ``"cylinder"``.
    yaw_deg : float
        The object's yaw about the vertical, degrees.
    percept : Percept
        What the pipeline saw (points, normals, ``vfh``).
    viewpoint : array, shape (3,)
        Camera centre, robot frame.
    """

    name: str
    yaw_deg: float
    percept: Percept
    viewpoint: NDArray[np.float64]


def _set_yaw(env: SimEnv, yaw: float) -> None:
    """Put the skill's object at the centre of its region, turned to ``yaw`` (rad)."""
    q = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    env.scene.reset(np.array(env.config.object_center), q)
    mujoco.mj_forward(env.model, env.data)


def frames(
    names: Sequence[str] = tuple(OBJECTS), yaws_deg: Sequence[float] = YAWS_DEG
) -> Iterator[tuple[str, float, RGBDFrame, NDArray[np.float64]]]:
    """Render each object at each yaw (one environment per object).

    Parameters
    ----------
    names : sequence of str
        Keys of :data:`OBJECTS`.
    yaws_deg : sequence of float
        Yaws, degrees.

    Yields
    ------
    (name, yaw_deg, frame, target_rgb)
        The overhead camera's :class:`~keyframe_lfd.sim.RGBDFrame` and the object's colour.
    """
    for name in names:
        env = make_env(OBJECTS[name])
        try:
            env.reset(np.random.default_rng(0))
            for yaw in yaws_deg:
                _set_yaw(env, math.radians(yaw))
                yield name, float(yaw), env.render_overhead(), np.array(env.target_rgb)
        finally:
            env.close()


def segments(
    names: Sequence[str] = tuple(OBJECTS), yaws_deg: Sequence[float] = YAWS_DEG
) -> Iterator[Segment]:
    """Render and segment each object at each yaw (:func:`frames`).

    Parameters
    ----------
    names : sequence of str
        Keys of :data:`OBJECTS`.
    yaws_deg : sequence of float
        Yaws, degrees.

    Yields
    ------
    Segment
    """
    for name, yaw, frame, target in frames(names, yaws_deg):
        p = perceive(frame.rgb, frame.depth, frame.K, frame.T_cam, target)
        yield Segment(name, yaw, p, np.array(frame.T_cam[:3, 3], dtype=float))
