"""Rerun recordings (``.rrd``) of executions and of self-improvement runs.

``keyframe-lfd improve --rerun FILE.rrd`` and ``keyframe-lfd render --rerun FILE.rrd`` write one;
open it with the Rerun viewer (``rerun FILE.rrd``). Needs the ``rerun`` extra (``rerun-sdk``). A
:class:`Recorder` writes the file; a :class:`RecordingEnv` wraps an
:class:`~keyframe_lfd.environment.Environment` and hands every execution to it, and
:meth:`Recorder.progress` is a :func:`~keyframe_lfd.improve.self_improve` progress callback that
adds each iteration's verdict and lambda. Recording changes nothing of a run: the wrapper asks the
simulation to keep the overhead frames it renders anyway (``record_frames``) and runs the perception
once more on them, outside the simulation, drawing no random numbers.

What is logged (robot frame, metres):

=================================  ===========================================================
entity                             content
=================================  ===========================================================
``world/object``                   the object frame the keyframes are in (axes)
``world/object_true``              the simulator's object pose, where it differs
``world/keyframes``                the execution keyframes (points, numbered) and the line
                                   through them; ``world/keyframes/approach`` the gripper's
                                   approach axis at each
``world/trajectory``               the commanded end-effector path that ran
``world/reached``                  the end-effector pose reached at each keyframe
``world/camera``                   the overhead camera (pose and pinhole); ``rgb`` (JPEG),
                                   ``depth`` (metres) and ``robot_mask`` (the self-filter's
                                   pixels, when it is on) at each keyframe
``world/cloud``, ``world/box``     the object's points (the robot's pixels left out) and the
                                   fitted box, at each keyframe
``execution/oracle``               1 / 0: the oracle's verdict on each execution
``improve/g``, ``improve/oracle``  each iteration's goal-model verdict and oracle (1 / 0),
``improve/lambda``, ``improve/r``  its step size and success ratio, ``improve/log_likelihood``
``episode/*``                      each episode's evaluation: goal acceptance, oracle success
``side``                           the side view (the ``render`` command's video frames)
``log``                            one line per execution and per iteration
=================================  ===========================================================

Timelines: ``execution`` (every execution, samples and evaluations, from 1), ``frame`` (every
keyframe observation, from 1), ``iteration`` (the sampled executions of a run, from 1 in each
recording), ``episode`` and ``sim_time`` (the video frames of one execution).
"""

from __future__ import annotations

import contextlib
import inspect
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from keyframe_lfd.environment import Environment, Execution
from keyframe_lfd.geometry import rotation
from keyframe_lfd.io import atomic_path

__all__ = ["Recorder", "RecordingEnv", "require_rerun"]

APPLICATION_ID = "keyframe_lfd"
#: Timelines the recorder sets.
TIMELINES = ("execution", "frame", "iteration", "episode", "sim_time")


def require_rerun() -> Any:
    """Import ``rerun`` (the ``rerun-sdk`` package) or say how to install it.

    Raises
    ------
    ImportError
        If it is not installed.
    """
    try:
        import rerun
    except ImportError as exc:
        raise ImportError(
            "Rerun recordings need the rerun-sdk package: pip install 'keyframe_lfd[rerun]'"
        ) from exc
    return rerun


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """Scalar-first quaternions (..., 4) as Rerun's scalar-last ones."""
    q = np.asarray(q_wxyz, dtype=float)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def _scalar(value: Any) -> float | None:
    """A finite float, or None (Rerun plots no infinities)."""
    if value is None or isinstance(value, str):
        return None
    v = float(value)
    return v if math.isfinite(v) else None


class Recorder:
    """Writes a Rerun recording of executions and of a self-improvement run.

    The file is written to a temporary name beside ``path`` and renamed onto it by
    :meth:`close` (also on leaving a ``with`` block, even by an exception: what was recorded
    until then is kept).

    Parameters
    ----------
    path : path
        The ``.rrd`` file. Its folder is created.
    name : str, optional
        The recording's name in the viewer.
    recording_id : str, optional
        Default: a random one (Rerun's).
    images : bool
        Log the overhead RGB-D frames (most of the file's size: about 0.1 MB a keyframe).
    jpeg_quality : int or None
        Compress the RGB frames as JPEG of this quality; None: raw.

    Raises
    ------
    ImportError
        Without ``rerun-sdk``.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        name: str | None = None,
        recording_id: str | None = None,
        images: bool = True,
        jpeg_quality: int | None = 90,
    ) -> None:
        rr = require_rerun()
        self._rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.images = bool(images)
        self.jpeg_quality = jpeg_quality
        self._stack = contextlib.ExitStack()
        tmp = self._stack.enter_context(atomic_path(self.path, keep_suffix=True))
        self._rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        self._rec.save(tmp, default_blueprint=self._blueprint())
        if name:
            self._rec.send_recording_name(name)
        self._rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._rec.log(
            "world/camera/robot_mask",
            rr.AnnotationContext([(0, "background", (0, 0, 0, 0)), (1, "robot", (255, 0, 255))]),
            static=True,
        )
        self.n_executions = 0
        self.n_frames = 0
        self.n_iterations = 0
        self._frame_start = 0  # the first frame of the last execution
        self._closed = False

    # ------------------------------------------------------------------------------ layout
    def _blueprint(self) -> Any:
        rrb = self._rr.blueprint
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="world", name="scene (robot frame)"),
                rrb.Vertical(
                    rrb.Spatial2DView(
                        origin="world/camera",
                        contents=["$origin/rgb", "$origin/robot_mask"],
                        name="overhead RGB",
                    ),
                    rrb.Spatial2DView(
                        origin="world/camera", contents="$origin/depth", name="overhead depth"
                    ),
                    rrb.Spatial2DView(origin="side", name="side view"),
                ),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="improve", name="iterations: g, oracle, lambda"),
                    rrb.TimeSeriesView(origin="episode", name="episodes"),
                    rrb.TextLogView(origin="log", name="log"),
                ),
                column_shares=[3, 2, 2],
            ),
            collapse_panels=False,
        )

    def _set_time(self, **times: int | float | None) -> None:
        """Reset the stream's times, then set ``execution``, ``frame`` and the given ones."""
        rec = self._rec
        rec.reset_time()
        times = {"execution": self.n_executions, "frame": self._frame_start, **times}
        for timeline, value in times.items():
            if value is None:
                continue
            if timeline == "sim_time":
                rec.set_time(timeline, duration=float(value))
            else:
                rec.set_time(timeline, sequence=int(value))

    # ------------------------------------------------------------------------------ logging
    def log_execution(
        self,
        execution: Execution,
        keyframes_robot: np.ndarray,
        object_pose: np.ndarray | None = None,
        target_rgb: Sequence[float] | None = None,
        frames: Sequence[Any] = (),
        true_object_pose: np.ndarray | None = None,
        video: Sequence[tuple[np.ndarray, Any]] = (),
        video_fps: float | None = None,
    ) -> int:
        """Log one execution: its keyframes, trajectory, frames, cloud and box, and outcome.

        Parameters
        ----------
        execution : Execution
        keyframes_robot : array, shape (m, 7)
            The execution keyframes, robot frame.
        object_pose : array, shape (7,), optional
            The object frame the keyframes were made in (what ``reset`` returned).
        target_rgb : sequence of 3 float, optional
            The object's colour, for the perception; without it no cloud or box is logged.
        frames : sequence of RGBDFrame
            The overhead frames of the keyframes (``SimEnv.execute(record_frames=True)``).
        true_object_pose : array, shape (7,), optional
            The simulator's pose, logged where it differs from ``object_pose``.
        video : sequence of (side (h, w, 3) uint8, RGBDFrame)
            Video frames (``SimEnv.execute(video_fps=...)``): the side views are logged.
        video_fps : float, optional
            Their rate, simulated time.

        Returns
        -------
        int
            The execution's number on the ``execution`` timeline (from 1).
        """
        rr = self._rr
        rec = self._rec
        self.n_executions += 1
        self._frame_start = self.n_frames + 1
        self._set_time()
        if object_pose is not None and np.all(np.isfinite(object_pose)):
            pose = np.asarray(object_pose, dtype=float)
            rec.log(
                "world/object",
                rr.Transform3D(translation=pose[:3], quaternion=_xyzw(pose[3:])),
                rr.TransformAxes3D(axis_length=0.08),
            )
            if true_object_pose is not None and not np.allclose(true_object_pose, pose):
                true = np.asarray(true_object_pose, dtype=float)
                rec.log(
                    "world/object_true",
                    rr.Transform3D(translation=true[:3], quaternion=_xyzw(true[3:])),
                    rr.TransformAxes3D(axis_length=0.05),
                )
        X = np.asarray(keyframes_robot, dtype=float).reshape(-1, 7)
        if len(X) and np.all(np.isfinite(X)):
            approach = rotation(X[:, 3:]).as_matrix()[:, :, 2]  # the gripper's z axis
            rec.log(
                "world/keyframes",
                rr.Points3D(
                    X[:, :3],
                    radii=0.008,
                    colors=(255, 200, 0),
                    labels=[str(i + 1) for i in range(len(X))],
                ),
                rr.LineStrips3D([X[:, :3]], radii=0.002, colors=(255, 200, 0)),
            )
            rec.log(
                "world/keyframes/approach",
                rr.Arrows3D(vectors=0.05 * approach, origins=X[:, :3], colors=(0, 160, 255)),
            )
        traj = np.asarray(execution.trajectory, dtype=float).reshape(-1, 7)
        rec.log(
            "world/trajectory",
            rr.LineStrips3D([traj[:, :3]] if len(traj) else [], radii=0.003, colors=(0, 200, 80)),
        )
        reached = np.asarray(execution.info.get("ee_poses", np.zeros((0, 7)))).reshape(-1, 7)
        rec.log("world/reached", rr.Points3D(reached[:, :3], radii=0.01, colors=(0, 200, 80)))
        for frame in frames:
            self.n_frames += 1
            self._set_time(frame=self.n_frames)
            self._log_frame(frame, target_rgb)
        self._set_time()
        if execution.success is not None:
            rec.log("execution/oracle", rr.Scalars(float(bool(execution.success))))
        outcome = {None: "", True: "success ", False: "failure "}[execution.success]
        rec.log(
            "log",
            rr.TextLog(
                f"execution {self.n_executions}: {outcome}({execution.reason})", level="INFO"
            ),
        )
        for i, (side, _) in enumerate(video):
            if video_fps:
                self._set_time(sim_time=(i + 1) / video_fps)
                rec.log("side", self._image(side))
        return self.n_executions

    def _image(self, rgb: np.ndarray) -> Any:
        img = self._rr.Image(np.ascontiguousarray(rgb, dtype=np.uint8))
        return img if self.jpeg_quality is None else img.compress(jpeg_quality=self.jpeg_quality)

    def _log_frame(self, frame: Any, target_rgb: Sequence[float] | None) -> None:
        """One overhead frame: camera, images, and the perception's cloud and box."""
        rr = self._rr
        rec = self._rec
        T = np.asarray(frame.T_cam, dtype=float)
        h, w = frame.depth.shape
        rec.log(
            "world/camera",
            rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
            rr.Pinhole(
                image_from_camera=frame.K, resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF
            ),
        )
        if self.images:
            rec.log("world/camera/rgb", self._image(frame.rgb))
            rec.log(
                "world/camera/depth",
                rr.DepthImage(np.asarray(frame.depth, dtype=np.float32), meter=1.0),
            )
            if frame.robot_mask is not None:
                mask = np.asarray(frame.robot_mask, dtype=np.uint8)
                rec.log("world/camera/robot_mask", rr.SegmentationImage(mask, opacity=0.4))
        if target_rgb is None:
            return
        from keyframe_lfd.perception import perceive

        try:
            p = perceive(
                frame.rgb,
                frame.depth,
                frame.K,
                frame.T_cam,
                target_rgb,
                exclude_mask=frame.robot_mask,
            )
        except ValueError as exc:
            rec.log("world/cloud", rr.Clear(recursive=False))
            rec.log("world/box", rr.Clear(recursive=False))
            rec.log("log", rr.TextLog(f"frame {self.n_frames}: not perceived: {exc}", level="WARN"))
            return
        colors = np.clip(np.asarray(p.colors) * 255.0, 0, 255).astype(np.uint8)
        rec.log("world/cloud", rr.Points3D(p.points, colors=colors, radii=0.002))
        from scipy.spatial.transform import Rotation

        axes = np.asarray(p.box_axes, dtype=float)
        if np.linalg.det(axes) < 0:  # a proper rotation for the quaternion
            axes = axes * np.array([1.0, 1.0, -1.0])
        rec.log(
            "world/box",
            rr.Boxes3D(
                centers=[p.box_center],
                half_sizes=[0.5 * np.asarray(p.box_size)],
                quaternions=[Rotation.from_matrix(axes).as_quat()],
                colors=(255, 255, 0),
            ),
        )

    def log_iteration(self, record: dict[str, Any]) -> None:
        """One iteration of Algorithm 1 (a record of :func:`~keyframe_lfd.improve.self_improve`):
        its verdict ``g``, the oracle, ``lambda``, ``r`` and the log-likelihood, at the time of the
        execution just logged."""
        rr = self._rr
        self.n_iterations += 1
        self._set_time(iteration=self.n_iterations, episode=record.get("episode"))
        for key, entity in (
            ("g", "improve/g"),
            ("oracle", "improve/oracle"),
            ("lambda", "improve/lambda"),
            ("r", "improve/r"),
            ("log_likelihood", "improve/log_likelihood"),
            ("coverage", "improve/coverage"),
        ):
            value = record.get(key)
            if isinstance(value, bool):
                value = float(value)
            v = _scalar(value)
            if v is not None:
                self._rec.log(entity, rr.Scalars(v))
        self._rec.log(
            "log",
            rr.TextLog(
                f"episode {record.get('episode')} iteration {record.get('iteration')}: "
                f"lambda {record.get('lambda', float('nan')):.3f}, g {record.get('g')}, "
                f"oracle {record.get('oracle')} ({record.get('reason', '')})",
                level="INFO",
            ),
        )

    def log_episode(self, record: dict[str, Any]) -> None:
        """One episode's record (the evaluation of its model) on the ``episode`` timeline."""
        rr = self._rr
        self._set_time(episode=record.get("episode"))
        for key in (
            "goal_acceptance_rate",
            "oracle_success_rate",
            "sample_acceptance_rate",
            "mean_lambda",
            "accepted_samples",
        ):
            v = _scalar(record.get(key))
            if v is not None:
                self._rec.log(f"episode/{key}", rr.Scalars(v))

    def log_verdict(
        self,
        g: int | bool | None = None,
        log_likelihood: float | None = None,
        lam: float | None = None,
    ) -> None:
        """The goal model's verdict (and the step size) on the execution just logged, for an
        execution outside a run (``keyframe-lfd render``)."""
        rr = self._rr
        self._set_time()
        for key, value in (
            ("g", None if g is None else int(g)),
            ("log_likelihood", log_likelihood),
            ("lambda", lam),
        ):
            v = _scalar(value)
            if v is not None:
                self._rec.log(f"improve/{key}", rr.Scalars(v))

    def progress(self, kind: str, record: dict[str, Any]) -> None:
        """A :func:`~keyframe_lfd.improve.self_improve` progress callback."""
        if kind == "iteration":
            self.log_iteration(record)
        elif kind == "episode":
            self.log_episode(record)

    # ------------------------------------------------------------------------------ closing
    def close(self) -> Path:
        """Finish the file and move it to :attr:`path` (a second call does nothing)."""
        if not self._closed:
            self._closed = True
            self._rec.flush()
            self._rec.disconnect()
            self._stack.close()
        return self.path

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RecordingEnv:
    """An :class:`~keyframe_lfd.environment.Environment` that logs every execution.

    Forwards ``reset`` and ``execute`` to ``env`` (and any other attribute); each execution is
    handed to the recorder with the object pose of the last reset. A
    :class:`~keyframe_lfd.sim.SimEnv` is asked to keep its overhead frames
    (``record_frames=True``), which changes nothing of the execution; they are dropped from the
    returned execution's ``info`` unless the caller asked for them.

    Parameters
    ----------
    env : Environment
    recorder : Recorder
    """

    def __init__(self, env: Environment, recorder: Recorder) -> None:
        self.env = env
        self.recorder = recorder
        self._object_pose: np.ndarray | None = None
        params = inspect.signature(env.execute).parameters
        self._can_record = "record_frames" in params or any(
            p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()
        )

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """``env.reset(rng)``; the pose is kept for the next execution's log."""
        pose = self.env.reset(rng)
        self._object_pose = np.array(pose, dtype=float)
        return pose

    def execute(self, keyframes_robot: np.ndarray, **kwargs: Any) -> Execution:
        """``env.execute(keyframes_robot, **kwargs)``, then log it."""
        asked = bool(kwargs.get("record_frames", False))
        if self._can_record:
            kwargs["record_frames"] = True
        ex = self.env.execute(keyframes_robot, **kwargs)
        frames = ex.info.get("frames", []) if asked else ex.info.pop("frames", [])
        true_pose = getattr(self.env, "true_object_pose", None)
        self.recorder.log_execution(
            ex,
            keyframes_robot,
            self._object_pose,
            target_rgb=getattr(self.env, "target_rgb", None),
            frames=frames,
            true_object_pose=None if true_pose is None else np.asarray(true_pose),
            video=ex.info.get("video", ()),
            video_fps=kwargs.get("video_fps"),
        )
        return ex

    def __getattr__(self, name: str) -> Any:
        if name in ("env", "recorder"):  # not set yet (copying, unpickling)
            raise AttributeError(name)
        return getattr(self.env, name)
