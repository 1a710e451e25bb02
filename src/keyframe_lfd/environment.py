"""The environment contract: where an action model is executed, a simulation or a real robot.

A driver for a real robot implements :class:`Environment` (``reset``, ``execute``), and, for a
person to teach it, :class:`TeachableEnvironment` (also ``hand_pose``, ``observe``), and imports
only this module, which imports nothing else of the package; Algorithm 1
(:mod:`keyframe_lfd.improve`) and the simulation (:mod:`keyframe_lfd.sim`) both build on it.
What crosses the contract is recorded in two records: a :class:`Demonstration` (what a teacher
showed, stored by :mod:`keyframe_lfd.dataset`) and an :class:`Execution` (what running a
sample produced).

:func:`attempt` is lines 7-9 of Algorithm 1 -- sample, execute, monitor -- the one place where a
sample of an action model meets an environment and the goal model judges what happened. Its
lines 8-9 alone are :func:`execute_keyframes`, for keyframes that come from elsewhere (the
black-box baselines of :mod:`keyframe_lfd.baselines`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover - a driver that imports this module loads nothing else
    from keyframe_lfd.models import ActionModel, GoalModel

__all__ = [
    "Attempt",
    "Demonstration",
    "Environment",
    "Execution",
    "TeachableEnvironment",
    "attempt",
    "execute_keyframes",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Demonstration:
    """One recorded keyframe demonstration.

    Attributes
    ----------
    skill : str
        E.g. ``"close-box"``, ``"pour"``.
    kind : str
        ``good``, ``bad``, ``bad-robot`` (how the teacher made it).
    action_keyframes : array, shape (m, D)
        End-effector poses in the object frame (the action demonstration X^d); D = 7, or the
        environment's layout (:class:`keyframe_lfd.layout.KeyframeLayout`).
    ee_poses : array, shape (m, D)
        The same keyframes in the robot frame.
    goal_keyframes : array, shape (k, D)
        Goal keyframes recorded at the keyframes (the goal demonstration Z^d).
    object_pose : array, shape (7,)
        The object's pose at the start, robot frame.
    rgb : array, shape (k, H, W, 3), uint8
        Overhead frames at the recorded keyframes (may be empty, ``k = 0`` frames).
    depth : array, shape (k, H, W), float32
    K : array, shape (3, 3)
    T_cam : array, shape (4, 4)
    success : bool
        Outcome of the recorded execution (the simulator's oracle, or the teacher's word).
    reason : str
    action_kind : str
        Which script the action keyframes follow (``kind``).
    goal_kind : str
        Which script's execution gave the goal keyframes and frames: ``good`` also for bad
        demonstrations, whose goal keyframes come from the good demonstration they modify
        (the paper shares one goal model between good and bad action models).
    bad_success : bool or None
        If the modified (bad) demonstration was executed too: its outcome. Not saved.
    bad_reason : str
        Not saved.
    info : dict
        Anything else (timings); not saved.
    """

    skill: str
    kind: str
    action_keyframes: np.ndarray
    ee_poses: np.ndarray
    goal_keyframes: np.ndarray
    object_pose: np.ndarray
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_cam: np.ndarray
    success: bool
    reason: str = ""
    action_kind: str = "good"
    goal_kind: str = "good"
    bad_success: bool | None = None
    bad_reason: str = ""
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Execution:
    """What one execution of a keyframe sequence produced.

    Attributes
    ----------
    observations : array, shape (m, D)
        The goal keyframes Q, one per execution keyframe (D = 71 from the perception). A row the
        execution did not produce (keyframe not reached, object not perceived) is NaN; so are
        the entries the robot hid from the camera (``hidden``).
    trajectory : array, shape (T, 7)
        The commanded end-effector poses that ran, robot frame (or the environment's own
        commands, e.g. positions and a gripper command).
    success : bool or None
        The ground-truth outcome where the environment knows it (the simulation's oracle), else
        None. Only the oracle's truth is called success; the goal model gives a verdict.
    reason : str
        Why the oracle decided as it did, or why the execution was aborted.
    info : dict
        Anything else the environment reports (measured quantities, timings).
    hidden : array of bool, shape (m, D), or None
        The entries of ``observations`` that are NaN because the robot's own body hid the
        object from the camera (the goal model integrates them out); other NaN entries mean the
        object was not seen. None: nothing hidden.
    """

    observations: np.ndarray
    trajectory: np.ndarray
    success: bool | None = None
    reason: str = ""
    info: dict[str, Any] = field(default_factory=dict)
    hidden: np.ndarray | None = None


class Environment(Protocol):
    """Where an action model is executed: a simulation or a real robot.

    An environment whose keyframes are not 7-D poses of one object frame declares their layout
    in an attribute ``layout`` (a :class:`keyframe_lfd.layout.KeyframeLayout`); without one they
    are 7-D poses. With a layout of several frames ``reset`` returns their poses,
    ``(n_frames, 7)``.
    """

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """Start a new trial; return the target object's pose ``rho_obj`` (7,), robot frame."""
        ...

    def execute(self, keyframes_robot: np.ndarray) -> Execution:
        """Run a trajectory through the execution keyframes (m, D), robot frame (D = 7 for
        poses)."""
        ...


@runtime_checkable
class TeachableEnvironment(Environment, Protocol):
    """An :class:`Environment` a person can teach: a robot whose hand they guide.

    A keyframe of a person's demonstration is what :class:`keyframe_lfd.teach.TeachingSession`
    reads from these two at the moment the person says "keyframe": where the hand is and what
    the robot sees of the object. On a real arm the person moves the hand (gravity
    compensation, kinesthetic teaching); in the simulation ``move_hand`` does
    (:class:`keyframe_lfd.sim.SimEnv`).

    Optional, found by name where an environment has them: ``move_hand(pose (7,))`` (the arm
    goes there), ``table_contacts() -> list of str`` (what of the robot touches the table:
    a keyframe there needs ``force``), ``render_overhead()`` (a frame with ``rgb``, ``depth``,
    ``K``, ``T_cam``, kept in the demonstration), ``render_side(width, height)`` (an RGB view for
    the page), ``judge()`` (the outcome, with ``success`` and ``reason``) and ``layout``.
    """

    def hand_pose(self) -> np.ndarray:
        """The hand's (end effector's) pose now, robot frame, ``[x, y, z, qw, qx, qy, qz]``,
        shape (7,)."""
        ...

    def observe(self) -> np.ndarray:
        """The goal features the robot sees now, shape (71,) (NaN: hidden by the robot)."""
        ...


@dataclass(frozen=True)
class Attempt:
    """One pass through lines 7-9 of Algorithm 1.

    Attributes
    ----------
    sample : array, shape (m, D)
        ``T``, the sampled keyframes, object frame.
    object_pose : array, shape (7,), or (n_frames, 7)
        ``rho_obj``, where the environment put the object (and the other frames of its
        layout), robot frame.
    g : int or None
        The goal model's verdict (1 accepted, 0 rejected); None when not monitored.
    log_likelihood : float or None
        ``log p(Q; theta_G)``; ``-inf`` when the observations cannot be scored.
    oracle : bool or None
        The environment's ground truth (:attr:`Execution.success`).
    reason : str
    execution : Execution or None
        None if the execution raised.
    measured : dict
        JSON-able facts the environment reports of the execution for the log
        (``Execution.info["record"]``: the oracle's measurements, ...).
    """

    sample: np.ndarray
    object_pose: np.ndarray
    g: int | None
    log_likelihood: float | None
    oracle: bool | None
    reason: str
    execution: Execution | None = field(default=None, repr=False)
    measured: dict[str, Any] = field(default_factory=dict)

    def record(self) -> dict[str, Any]:
        """The fields of a run log's record (JSON-able)."""
        rec = {
            "sample": self.sample.tolist(),
            "object_pose": self.object_pose.tolist(),
            "log_likelihood": self.log_likelihood,
            "g": self.g,
            "oracle": self.oracle,
            "reason": self.reason,
        }
        if self.measured:
            rec["measured"] = self.measured
        return rec


def attempt(
    action: ActionModel,
    goal: GoalModel | None,
    env: Environment,
    lam: float,
    rng: np.random.Generator,
) -> Attempt:
    """Lines 7-9 of Algorithm 1: ``T = sample(theta_A, lambda)``, ``Q = execute(T, rho_obj)``,
    ``g = monitor(theta_G, Q)``.

    The random draws, in order: the sample (``action.sample(lam, rng)``), then the object pose
    (``env.reset(rng)``, in :func:`execute_keyframes`, which does lines 8-9). A reset or an
    execution that raises is a failure with the error as its reason (one bad sample never ends a
    run); so is a goal model that cannot score the observations (a wrong shape), which keeps the
    environment's own reason.

    Parameters
    ----------
    action : ActionModel
    goal : GoalModel or None
        None: not monitored (``g`` and ``log_likelihood`` are None).
    env : Environment
    lam : float
        The step size lambda (Eq. 1), the covariance scale of :meth:`ActionModel.sample`.
    rng : numpy.random.Generator

    Returns
    -------
    Attempt
    """
    sample = action.sample(lam, rng)
    return execute_keyframes(sample, goal, env, rng)


def execute_keyframes(
    keyframes: np.ndarray,
    goal: GoalModel | None,
    env: Environment,
    rng: np.random.Generator,
) -> Attempt:
    """Lines 8-9 of Algorithm 1 for given keyframes: ``Q = execute(T, rho_obj)``,
    ``g = monitor(theta_G, Q)``.

    :func:`attempt` calls it after drawing its sample; the baselines
    (:mod:`keyframe_lfd.baselines`) call it with the keyframes their optimiser proposes. The one
    random draw is the object pose (``env.reset(rng)``). A reset or an execution that raises
    (keyframes that are not poses included) is a failure with the error as its reason, never an
    exception; so is a goal model that cannot score the observations (a wrong shape), which keeps
    the environment's own reason.

    Parameters
    ----------
    keyframes : array, shape (m, D)
        ``T``, object frame, in the environment's layout (``env.layout``; 7-D poses without
        one).
    goal : GoalModel or None
        None: not monitored (``g`` and ``log_likelihood`` are None).
    env : Environment
    rng : numpy.random.Generator

    Returns
    -------
    Attempt
        With ``sample = keyframes``.
    """
    sample = keyframes
    object_pose = np.full(7, np.nan)
    execution: Execution | None = None
    try:
        object_pose = np.asarray(env.reset(rng), dtype=float)
        execution = env.execute(_to_robot_frame(sample, object_pose, getattr(env, "layout", None)))
        reason, oracle = execution.reason, execution.success
    except Exception as exc:
        logger.warning("execution failed: %s", exc)
        reason, oracle = f"error: {type(exc).__name__}: {exc}", False
    ll: float | None = None
    g: int | None = None
    if goal is not None:
        g, ll = 0, -math.inf
        if execution is not None:
            try:
                verdict, ll = goal.monitor(
                    execution.observations, execution.hidden, return_log_likelihood=True
                )
                g = int(verdict)
            except ValueError as exc:
                logger.warning("goal model could not score the observations: %s", exc)
    return Attempt(
        sample=np.asarray(sample),
        object_pose=object_pose,
        g=g,
        log_likelihood=None if ll is None else float(ll),
        oracle=None if oracle is None else bool(oracle),
        reason=reason,
        execution=execution,
        measured=dict(execution.info.get("record", {})) if execution is not None else {},
    )


def _to_robot_frame(keyframes: np.ndarray, object_pose: np.ndarray, layout: Any) -> np.ndarray:
    """Object-frame keyframes (m, D) in the robot frame, both checked (the keyframes may come
    from anywhere), through ``layout`` (None: 7-D poses); imported when first needed, so that a
    driver loads only this module."""
    if layout is None:
        from keyframe_lfd.geometry import check_pose, check_poses, to_robot_frame

        return to_robot_frame(
            check_poses(keyframes, "keyframes"), check_pose(object_pose, "object_pose")
        )
    return layout.to_robot_frame(
        layout.check(keyframes, "keyframes"), layout.check_frames(object_pose, "object_pose")
    )
