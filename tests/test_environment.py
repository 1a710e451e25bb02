"""Tests of keyframe_lfd.environment: the contract a robot driver imports, and only it."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from keyframe_lfd.environment import Execution, execute_keyframes
from keyframe_lfd.geometry import to_robot_frame


def test_a_driver_that_imports_the_contract_loads_nothing_else_of_the_package():
    code = (
        "import sys, keyframe_lfd.environment\n"
        "print(' '.join(sorted(m for m in sys.modules if m.startswith('keyframe_lfd'))))\n"
        "print(' '.join(m for m in ('mujoco', 'scipy', 'h5py') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    ours, heavy = (out.stdout.splitlines() + [""])[:2]
    assert ours.split() == ["keyframe_lfd", "keyframe_lfd.environment"]
    assert heavy == ""


class _Recorder:
    """An environment that records the keyframes it is asked to execute."""

    def __init__(self, pose):
        self.pose, self.seen = np.asarray(pose, dtype=float), []

    def reset(self, rng):
        return self.pose

    def execute(self, keyframes_robot):
        self.seen.append(np.array(keyframes_robot))
        return Execution(np.zeros((len(keyframes_robot), 3)), np.zeros((0, 7)), True, "ok")


def test_execute_keyframes_hands_the_environment_robot_frame_keyframes():
    yaw = 0.3
    pose = [0.5, -0.1, 0.05, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    X = np.array([[0.1, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0], [0.0, 0.1, 0.1, 0.0, 1.0, 0.0, 0.0]])
    env = _Recorder(pose)
    a = execute_keyframes(X, None, env, np.random.default_rng(0))
    assert a.oracle is True and a.g is None
    np.testing.assert_allclose(env.seen[0], to_robot_frame(X, np.array(pose)), atol=1e-12)
    # the position of the first keyframe by hand: rotate by the yaw, translate
    c, s = np.cos(yaw), np.sin(yaw)
    np.testing.assert_allclose(env.seen[0][0, :3], [0.5 + 0.1 * c, -0.1 + 0.1 * s, 0.25])
    bad = execute_keyframes(np.zeros((2, 7)), None, env, np.random.default_rng(0))
    assert bad.oracle is False and bad.reason.startswith("error: ValueError")
