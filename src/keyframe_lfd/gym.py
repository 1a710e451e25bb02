"""Gymnasium environments over the simulation: one step is one whole keyframe execution.

The environments are *episodic*, like the movement-primitive environments of fancy_gym: an
episode is one trial. ``reset`` places the object (a new trial of
:meth:`keyframe_lfd.sim.SimEnv.reset`), ``step(action)`` runs the keyframes the action holds
through the quintic spline on the simulated Panda, and the episode terminates.

=================================  ===========================================================
id                                 skill
=================================  ===========================================================
``keyframe_lfd/CloseBox-v0``       ``close-box``: push the open lid over and press it shut
``keyframe_lfd/Pour-v0``           ``pour``: pour the pellets from the held cup into the bowl
=================================  ===========================================================

Registration, as Gymnasium 1.x expects of a package of environments (gymnasium-robotics does
the same): importing this module registers both ids, so ``import keyframe_lfd.gym`` (or
``gymnasium.register_envs(keyframe_lfd.gym)``, which says so to a linter), or the module named
in the id::

    import gymnasium
    env = gymnasium.make("keyframe_lfd.gym:keyframe_lfd/CloseBox-v0", robot="compliant")

The robot's conditions are the fields of :class:`keyframe_lfd.run.Conditions`, given as
keywords (``robot``, ``self_filter``, ``perceived_frame``; ``teacher_scale`` matters only to
:func:`teacher_goal_model`) or as one ``conditions=`` record.

The spaces, the reward and the info: :class:`KeyframeEnv` (Notes). ``render()`` with
``render_mode="rgb_array"`` returns the side view and the overhead view side by side
(:func:`keyframe_lfd.sim.video.compose_frame`), shape (360, 480 + 480, 3) uint8 by default.

The environments pass :func:`gymnasium.utils.env_checker.check_env` (``tests/test_gym.py``).
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from keyframe_lfd.environment import Execution
from keyframe_lfd.geometry import check_pose, check_poses, project_pose, to_robot_frame
from keyframe_lfd.models import GoalModel
from keyframe_lfd.perception import N_FEATURES
from keyframe_lfd.run import SIMULATION, Conditions

__all__ = [
    "ENV_IDS",
    "KeyframeEnv",
    "conditions_of",
    "goal_observations",
    "register_envs",
    "teacher_goal_model",
]

#: The registered ids and their skills.
ENV_IDS: dict[str, str] = {
    "keyframe_lfd/CloseBox-v0": "close-box",
    "keyframe_lfd/Pour-v0": "pour",
}

#: Half-width of the action box's position bounds, metres (object frame).
POSITION_BOUND = 0.5
#: Half-width of the observation box's position bounds, metres (robot frame).
POSE_BOUND = 2.0
OBS_MODES = ("pose", "rgbd")


def register_envs() -> None:
    """Register :data:`ENV_IDS` with Gymnasium (done when this module is imported).

    Idempotent: ids already registered are left as they are.
    """
    for env_id, skill in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="keyframe_lfd.gym:KeyframeEnv",
                kwargs={"skill": skill},
            )


def conditions_of(conditions: Conditions | None = None, **fields: Any) -> Conditions:
    """One :class:`~keyframe_lfd.run.Conditions` from a record and/or its fields as keywords
    (a field that is not one raises a ``ValueError`` naming the fields)."""
    return (conditions or SIMULATION).replace(**fields)


def teacher_goal_model(
    skill: str,
    n_demos: int = 10,
    seed: int = 0,
    conditions: Conditions | None = None,
    **condition_fields: Any,
) -> GoalModel:
    """A goal model learned from the scripted teacher's good demonstrations of a skill.

    Learned as ``keyframe-lfd improve --seed`` learns its own
    (:func:`keyframe_lfd.run.prepare_skill`), for ``KeyframeEnv(goal_model=...)``.

    Parameters
    ----------
    skill : str
    n_demos : int
    seed : int
    conditions : Conditions, optional
    **condition_fields
        Fields of :class:`~keyframe_lfd.run.Conditions` (``robot``, ``self_filter``,
        ``perceived_frame``, ``teacher_scale``): those of the environment the model will judge.

    Returns
    -------
    GoalModel
    """
    from keyframe_lfd.run import prepare_skill
    from keyframe_lfd.sim import make_env

    cond = conditions_of(conditions, **condition_fields)
    env = make_env(skill, **cond.env())
    try:
        return prepare_skill(skill, "good", n_demos, seed, env=env, conditions=cond).goal_model
    finally:
        env.close()


def goal_observations(info: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The goal model's input from a step's ``info``: the executed rows, with their NaNs back.

    Parameters
    ----------
    info : dict
        What :meth:`KeyframeEnv.step` returned.

    Returns
    -------
    Q : array, shape (n_keyframes, 71)
        NaN where the execution has no value: rows not observed (``observation_valid``) and the
        entries the robot hid (``hidden``), as in :attr:`Execution.observations`.
    hidden : array of bool, shape (n_keyframes, 71)

    Examples
    --------
    >>> goal.monitor(*goal_observations(info))  # doctest: +SKIP
    """
    n = int(info["n_keyframes"])
    Q = np.array(info["observations"][:n], dtype=float)
    hidden = np.array(info["hidden"][:n], dtype=bool)
    valid = np.asarray(info["observation_valid"][:n], dtype=bool)
    Q[~valid] = np.nan
    Q[hidden] = np.nan
    return Q, hidden


class KeyframeEnv(gymnasium.Env):
    """One skill of the simulation as an episodic Gymnasium environment.

    The spaces, the reward and the info are under Notes.

    Parameters
    ----------
    skill : str
        A registered skill (:data:`keyframe_lfd.sim.skills.SKILLS`).
    max_keyframes : int
        Keyframes the action holds (its size is ``7 * max_keyframes``).
    n_keyframes : int, optional
        Keyframes executed (the first ones); default: the length of the skill's script (4
        for both skills).
    obs_mode : {"pose", "rgbd"}
        The observation: the object pose, or also the overhead RGB-D frame.
    goal_model : GoalModel or path, optional
        Rewards an execution by its verdict; a path is a model saved by
        :meth:`GoalModel.save` (``runs/.../models/goal.json``). None: the oracle rewards.
        :func:`teacher_goal_model` learns one from the scripted teacher.
    render_mode : {"rgb_array"}, optional
    render_size : (int, int)
        Width and height of the side view in :meth:`render`.
    sim_config : mapping, optional
        Other :class:`~keyframe_lfd.sim.SimConfig` fields (``width``, ``height``,
        ``position_range``, ...).
    conditions : Conditions, optional
        The robot's conditions (default: the simulation's), changed by ``**condition_fields``
        (``robot="compliant"``, ``self_filter=True``, ...).

    Attributes
    ----------
    sim : keyframe_lfd.sim.SimEnv
        The simulation.
    goal_model : GoalModel or None
    last_execution : Execution or None
        What the last step's execution returned, whole (NaN observations, the trajectory that
        ran, timings): what ``info`` leaves out.

    Notes
    -----
    action : ``Box(-b, b, (max_keyframes * 7,), float64)``
        ``max_keyframes`` keyframes ``[x, y, z, qw, qx, qy, qz]`` in the object's frame (metres,
        MuJoCo's quaternion order), flattened row by row; ``b`` is 0.5 m for the positions (where
        the keyframes of both skills lie: within 0.3 m of the object) and 1 for the quaternions.
        Only the first ``n_keyframes`` are executed; the rows beyond are ignored (a fixed count,
        set at construction and changed for one episode with ``reset(options={"n_keyframes": k})``:
        a flat box is what CMA-ES and the usual RL libraries handle, a ``Dict`` with a ``Discrete``
        count is not). An action of shape ``(max_keyframes, 7)`` is accepted too; any other shape
        raises a ``ValueError`` naming the expected one, and so does a NaN or infinite value
        anywhere in the action (it is in no box: refused, nothing executed, the trial still in
        progress), as Gymnasium users expect of an action outside the space. Quaternions are
        normalised; a zero quaternion (an action of the space that no robot can execute) is a
        failed execution (reward 0, ``info["reason"]`` ``"invalid keyframes: ..."``), not an error.
        Finite values outside the bounds are executed as given (the inverse kinematics decides what
        is reachable; an optimiser need not clip). float64, so that keyframes (an action model's
        sample) run bit for bit as in :func:`keyframe_lfd.environment.attempt`: the contact
        simulation turns a float32 rounding into another outcome now and then
        (docs/decisions/reproducibility.md, "Own quaternion arithmetic on the execution path").
    observation : ``Box((7,), float64)``, the object's pose, robot frame
        The perceived pose with ``perceived_frame=True`` (the frame the robot knows), else the
        simulator's. With ``obs_mode="rgbd"`` a ``Dict`` of ``pose`` (7,), ``rgb`` (H, W, 3) uint8
        and ``depth`` (H, W) float32 (metres; 0: nothing seen): the overhead camera's frame, at the
        start of the trial after ``reset`` and at the end of the execution after ``step``. The pose
        after ``step`` is the one the keyframes were expressed in.
    reward : 1.0 or 0.0
        The goal model's verdict (:meth:`keyframe_lfd.models.GoalModel.monitor`) when the
        environment has one (``goal_model=``), else the simulator's oracle.
    info (after ``step``)
        ``success`` / ``is_success`` (bool, the oracle's ground truth), ``reason`` (str),
        ``goal_accepted`` (bool or None) and ``log_likelihood`` (float or None, ``-inf`` when
        unscorable) of the goal model, ``observations`` (k, 71) float64 (the goal keyframes Q),
        ``hidden`` (k, 71) bool, ``observation_valid`` (k,) bool, ``keyframes`` (k, 7) (object
        frame, as executed: quaternions normalised), ``keyframes_robot`` (k, 7), ``n_keyframes``,
        ``object_pose`` (7,) (the robot's object frame), ``true_object_pose`` (7,) and ``oracle``
        (the oracle's measurements).

        Every array has ``k = max_keyframes`` rows, of which the first ``n_keyframes`` are the
        execution's (the rest are 0 and not valid), and every value is finite: 0 where the
        execution has no value (NaN in :class:`~keyframe_lfd.environment.Execution`). So infos
        stack in a vector environment, and two equal executions give equal infos (Gymnasium's
        determinism check compares them with ``allclose``, for which NaN differs from NaN).
        :func:`goal_observations` gives back the goal model's input ``(Q, hidden)``, NaNs and all;
        :attr:`KeyframeEnv.last_execution` is the whole execution (the trajectory that ran,
        timings). Nothing in ``info`` depends on wall time.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        skill: str = "close-box",
        max_keyframes: int = 6,
        n_keyframes: int | None = None,
        obs_mode: str = "pose",
        goal_model: GoalModel | str | os.PathLike | None = None,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (480, 360),
        sim_config: Mapping[str, Any] | None = None,
        conditions: Conditions | None = None,
        **condition_fields: Any,
    ) -> None:
        from keyframe_lfd.sim import get_skill, make_env

        if int(max_keyframes) != max_keyframes or max_keyframes < 1:
            raise ValueError(f"max_keyframes: expected a positive integer, got {max_keyframes!r}")
        self.max_keyframes = int(max_keyframes)
        if n_keyframes is None:
            n_keyframes = min(len(get_skill(skill).script("good", 0.0)), self.max_keyframes)
        self.default_n_keyframes = self._check_count(n_keyframes)
        self.n_keyframes = self.default_n_keyframes
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode: expected one of {OBS_MODES}, got {obs_mode!r}")
        self.obs_mode = obs_mode
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: expected one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.render_size = (int(render_size[0]), int(render_size[1]))
        if goal_model is not None and not isinstance(goal_model, GoalModel):
            goal_model = GoalModel.load(goal_model)
        self.goal_model: GoalModel | None = goal_model
        self.conditions = conditions_of(conditions, **condition_fields)
        self.sim = make_env(skill, **{**dict(sim_config or {}), **self.conditions.env()})
        self.skill = self.sim.skill
        cfg = self.sim.config

        high = np.tile(np.r_[np.full(3, POSITION_BOUND), np.ones(4)], self.max_keyframes)
        self.action_space = spaces.Box(-high, high, dtype=np.float64)
        high = np.r_[np.full(3, POSE_BOUND), np.ones(4)]
        pose_space = spaces.Box(-high, high, dtype=np.float64)
        f32 = np.float32
        if obs_mode == "pose":
            self.observation_space: spaces.Space = pose_space
        else:
            far = float(self.sim.model.vis.map.zfar * self.sim.model.stat.extent)
            self.observation_space = spaces.Dict(
                {
                    "pose": pose_space,
                    "rgb": spaces.Box(0, 255, (cfg.height, cfg.width, 3), dtype=np.uint8),
                    "depth": spaces.Box(f32(0), f32(far), (cfg.height, cfg.width), dtype=f32),
                }
            )
        self.last_execution: Execution | None = None
        self._object_pose: np.ndarray | None = None  # robot frame, float64; None: no trial
        self._closed = False

    # ------------------------------------------------------------------------------ actions
    @property
    def action_shape(self) -> tuple[int]:
        """The action's shape, ``(7 * max_keyframes,)``."""
        return (7 * self.max_keyframes,)

    def keyframes_to_action(self, keyframes: np.ndarray) -> np.ndarray:
        """Object-frame keyframes as an action: flattened, padded to ``max_keyframes`` rows.

        Parameters
        ----------
        keyframes : array, shape (m, 7)
            ``m <= max_keyframes``; padded with copies of the last row (ignored when
            ``n_keyframes = m``).

        Returns
        -------
        array, shape (7 * max_keyframes,), float64
        """
        X = check_poses(keyframes, "keyframes")
        if len(X) > self.max_keyframes:
            raise ValueError(
                f"keyframes: expected at most max_keyframes={self.max_keyframes} rows, got {len(X)}"
            )
        pad = np.repeat(X[-1:], self.max_keyframes - len(X), axis=0)
        return np.vstack([X, pad]).ravel()

    def action_to_keyframes(self, action: np.ndarray) -> np.ndarray:
        """The keyframes an action executes: its first ``n_keyframes`` rows, unchecked.

        Parameters
        ----------
        action : array, shape (7 * max_keyframes,) or (max_keyframes, 7)

        Returns
        -------
        array, shape (n_keyframes, 7), float64

        Raises
        ------
        ValueError
            If the action has another shape (the message names the expected one).
        """
        try:
            a = np.asarray(action, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"action: expected a numeric array of shape {self.action_shape}, got "
                f"{type(action).__name__} ({exc})"
            ) from exc
        if a.shape not in (self.action_shape, (self.max_keyframes, 7)):
            raise ValueError(
                f"action: expected shape {self.action_shape} (max_keyframes={self.max_keyframes}"
                f" keyframes [x, y, z, qw, qx, qy, qz], object frame, flattened) or "
                f"({self.max_keyframes}, 7), got shape {a.shape}"
            )
        return a.reshape(self.max_keyframes, 7)[: self.n_keyframes].copy()

    def _refuse_non_finite(self, action: np.ndarray) -> None:
        """A ``ValueError`` naming the first NaN or infinite value of an action (of a valid
        shape), with where it is: which keyframe, which of ``x, y, z, qw, qx, qy, qz``."""
        a = np.asarray(action, dtype=float).reshape(self.max_keyframes, 7)
        bad = ~np.isfinite(a)
        if bad.any():
            row, col = (int(i) for i in np.argwhere(bad)[0])
            name = ("x", "y", "z", "qw", "qx", "qy", "qz")[col]
            raise ValueError(
                f"action: expected finite values (the action space is a box), got "
                f"{a[row, col]} at keyframe {row} {name} (flat index {7 * row + col}; "
                f"{int(bad.sum())} non-finite value(s)); nothing was executed"
            )

    def _check_count(self, n: Any) -> int:
        if isinstance(n, bool) or int(n) != n or not 1 <= n <= self.max_keyframes:
            raise ValueError(
                f"n_keyframes: expected an integer in [1, max_keyframes={self.max_keyframes}], "
                f"got {n!r}"
            )
        return int(n)

    # ------------------------------------------------------------------------------ episodes
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start a trial: the robot at home, the object at a new random pose.

        Parameters
        ----------
        seed : int, optional
            Seeds :attr:`np_random`, which draws the object pose.
        options : dict, optional
            ``{"n_keyframes": k}``: execute ``k`` keyframes in this episode (default: the
            constructor's ``n_keyframes``).

        Returns
        -------
        observation
        info : dict
            ``object_pose`` (7,) and ``true_object_pose`` (7,) float64, ``n_keyframes``.
        """
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"n_keyframes"}
        if unknown:
            raise ValueError(f"options: expected only 'n_keyframes', got {sorted(unknown)}")
        self.n_keyframes = self._check_count(options.get("n_keyframes", self.default_n_keyframes))
        self._object_pose = np.asarray(self.sim.reset(self.np_random), dtype=float)
        info = {
            "object_pose": self._object_pose.copy(),
            "true_object_pose": self.sim.true_object_pose,
            "n_keyframes": self.n_keyframes,
        }
        return self._observation(), info

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Execute the action's keyframes; the episode terminates.

        Parameters
        ----------
        action : array, shape (7 * max_keyframes,) or (max_keyframes, 7)

        Returns
        -------
        observation, reward, terminated (True), truncated (False), info

        Raises
        ------
        ValueError
            If the action has the wrong shape or a NaN or infinite value (nothing is executed;
            the trial stays in progress).
        RuntimeError
            If no trial is in progress (call :meth:`reset` first, and after every step).
        """
        keyframes = self.action_to_keyframes(action)
        self._refuse_non_finite(action)
        if self._object_pose is None:
            raise RuntimeError(
                "step: no trial in progress; call reset() first (an episode is one step)"
            )
        pose = self._object_pose
        try:
            # the arithmetic of environment.attempt (ActionModel.to_robot_frame), bit for bit:
            # an action model's sample executes here exactly as in a run
            X_robot = to_robot_frame(check_poses(keyframes, "keyframes"), check_pose(pose, "pose"))
            X = project_pose(keyframes)
        except ValueError as exc:  # a zero quaternion, NaN: a failed execution, as in SimEnv
            n = len(keyframes)
            ex = Execution(
                np.full((n, N_FEATURES), np.nan),
                np.zeros((0, 7)),
                False,
                f"invalid keyframes: {exc}",
                {"observation_valid": np.zeros(n, dtype=bool)},
            )
            X, X_robot = keyframes, np.full_like(keyframes, np.nan)
        else:
            ex = self.sim.execute(X_robot)
        self.last_execution = ex
        accepted: bool | None = None
        ll: float | None = None
        if self.goal_model is not None:
            accepted, ll = False, -np.inf
            try:
                verdict, ll = self.goal_model.monitor(
                    ex.observations, ex.hidden, return_log_likelihood=True
                )
                accepted = bool(verdict)
            except ValueError:  # observations the model cannot score (another skill's model)
                pass
            reward = float(accepted)
        else:
            reward = float(bool(ex.success))
        self._object_pose = None  # the episode is over
        obs = self._observation(pose)
        info = self._step_info(ex, X, X_robot, pose, accepted, ll)
        return obs, reward, True, False, info

    def _step_info(
        self,
        ex: Execution,
        keyframes: np.ndarray,
        keyframes_robot: np.ndarray,
        pose: np.ndarray,
        accepted: bool | None,
        ll: float | None,
    ) -> dict[str, Any]:
        """The step's info: finite, and of shapes that do not change from step to step."""
        n, k = len(keyframes), self.max_keyframes

        def padded(a: np.ndarray, dtype: type) -> np.ndarray:
            """``a``'s ``n`` rows then zeros, ``k`` rows in all; 0 for NaN and inf."""
            a = np.asarray(a, dtype=dtype)
            out = np.zeros((k, *a.shape[1:]), dtype=dtype)
            out[:n] = np.where(np.isfinite(a), a, 0) if dtype is float else a
            return out

        valid = ex.info.get("observation_valid", np.zeros(n, dtype=bool))
        hidden = np.zeros((n, N_FEATURES), dtype=bool) if ex.hidden is None else ex.hidden
        success = bool(ex.success)
        return {
            "success": success,
            "is_success": success,
            "reason": ex.reason,
            "goal_accepted": accepted,
            "log_likelihood": None if ll is None else float(ll),
            "observations": padded(ex.observations, float),
            "hidden": padded(hidden, bool),
            "observation_valid": padded(valid, bool),
            "keyframes": padded(keyframes, float),
            "keyframes_robot": padded(keyframes_robot, float),
            "n_keyframes": n,
            "object_pose": pose.copy(),
            "true_object_pose": self.sim.true_object_pose,
            "oracle": copy.deepcopy(ex.info.get("oracle", {})),
        }

    def _observation(self, pose: np.ndarray | None = None) -> Any:
        p = (self._object_pose if pose is None else pose).copy()
        if self.obs_mode == "pose":
            return p
        frame = self.sim.render_overhead()
        return {
            "pose": p,
            "rgb": np.array(frame.rgb, dtype=np.uint8),
            "depth": np.array(frame.depth, dtype=np.float32),
        }

    # ------------------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        """The side view next to the overhead view at the present state.

        Returns
        -------
        array, shape (h, w + w', 3), uint8, or None
            With ``render_mode="rgb_array"``: ``h, w`` = ``render_size`` (height, width), the
            overhead view scaled to height ``h``. None without a render mode.
        """
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() without a render_mode returns nothing; make the environment with "
                'render_mode="rgb_array"'
            )
            return None
        from keyframe_lfd.sim.video import compose_frame

        side = self.sim.render_side(*self.render_size)
        return compose_frame(side, self.sim.render_overhead().rgb)

    def close(self) -> None:
        """Free the renderers (a second call does nothing)."""
        if not self._closed:
            self.sim.close()
            self._closed = True


register_envs()
