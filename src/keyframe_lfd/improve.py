"""Self-improvement of a learned action model guided by a learned goal model.

Implements Sec. IV of Akgun & Thomaz: the adaptive step size (Eq. 1), Algorithm 1, the forgetting of
the user's demonstrations, and the run log. This module depends only on the :class:`Environment`
protocol defined here, never on the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True)
class Execution:
    """What one execution of a keyframe sequence produced.

    Attributes
    ----------
    observations : array, shape (m, 71)
        The goal keyframes Q, one per execution keyframe reached, in the order reached.
    trajectory : array, shape (T, 7)
        The commanded end-effector poses that ran, robot frame.
    success : bool or None
        Ground-truth outcome where the environment knows it (simulation's oracle), else None.
    reason : str
        Why the oracle decided as it did, or why the execution was aborted.
    info : dict
        Anything else the environment wants to report (measured quantities, timings).
    """

    observations: np.ndarray
    trajectory: np.ndarray
    success: bool | None = None
    reason: str = ""
    info: dict[str, Any] = field(default_factory=dict)


class Environment(Protocol):
    """Where an action model is executed: a simulation or a real robot."""

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """Start a new trial; return the target object's pose (7,) in the robot frame."""
        ...

    def execute(self, keyframes_robot: np.ndarray) -> Execution:
        """Run a trajectory through the execution keyframes (m, 7), robot frame."""
        ...
