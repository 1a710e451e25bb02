"""One run, the same way for every command and every method.

Every self-improvement run starts here: ``keyframe-lfd improve``, each run of ``keyframe-lfd
experiment``, and (through :func:`prepare_skill`) ``demo``, ``evaluate``, ``render`` and the
Gymnasium environments' goal models.

- :class:`Conditions` (with :data:`SIMULATION` and :data:`ROBOT`): what the robot knows and how
  it moves. The simulator's options (:meth:`Conditions.env`), the command line's flags and the
  Gymnasium environments' arguments are all made from its fields.
- :class:`RunSpec`: what one run is (skill, kind of demonstrations, seed, method and its
  settings, conditions).
- :func:`seed_streams`: what a seed means (:class:`SeedStreams`).
- :func:`prepare_skill`: the demonstrations and the two models learned from them.
- :func:`run_one`: a spec run into its :class:`RunFolder` (started, resumed, or reused when done).
- :func:`make_skill_env`: the environment of a skill, made by the skill's backend
  (:mod:`keyframe_lfd.backends`: our simulation's, or a Meta-World task's for
  ``"metaworld:<task>"``), which also says who the teacher is.

The methods (:data:`METHODS`): the paper's Algorithm 1 (``alg1``), Algorithm 1 that learns from
its failures (``failure-aware``), our MAP variant (``map``, :mod:`keyframe_lfd.map_update`),
and the black-box searches of :mod:`keyframe_lfd.baselines`
(``cma-es``, ``pi-bb``, ``power``), rewarded by the goal model alone. Each writes the same run
folder, resumes the same way and is counted in the same budget: ``n_r`` executions per episode
(an update, for a search), after each of which the model is evaluated with ``n_eval`` executions
that do not count.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from keyframe_lfd import baselines, improve
from keyframe_lfd.backends import Backend, backend_of
from keyframe_lfd.baselines import METHODS as SEARCHES
from keyframe_lfd.baselines import BaselineConfig, params_to_keyframes, run_baseline
from keyframe_lfd.environment import Environment
from keyframe_lfd.improve import ImproveConfig, self_improve
from keyframe_lfd.layout import KeyframeLayout
from keyframe_lfd.models import TOL_PER_OBSERVATION, ActionModel, GoalModel, learn_models
from keyframe_lfd.runfolder import CONFIG, STATE, RunFolder
from keyframe_lfd.settings import parse_fields
from keyframe_lfd.slug import slug

__all__ = [
    "ALG1_METHODS",
    "METHODS",
    "METHOD_DEFAULTS",
    "ROBOT",
    "SIMULATION",
    "Conditions",
    "RunFolder",
    "RunSpec",
    "SeedStreams",
    "Setup",
    "check_skill",
    "final_keyframes",
    "make_skill_env",
    "method_config",
    "prepare_skill",
    "run_one",
    "seed_streams",
    "skill_layout",
    "teacher_demos",
]

#: Every method a run can improve its skill with: Algorithm 1, Algorithm 1 learning from its
#: failures, and the black-box searches.
METHODS = ("alg1", "failure-aware", "map", *SEARCHES)

#: The methods whose settings are an ImproveConfig (Algorithm 1 and its variants), and what each
#: sets in it.
ALG1_METHODS = {
    "alg1": {},
    "failure-aware": {"use_failures": True},
    "map": {"update": "map"},
}

#: The settings a method takes unless told otherwise: the MAP variant doubles lambda every 3
#: samples rejected in a row (docs/decisions/map-update.md).
METHOD_DEFAULTS: dict[str, dict[str, Any]] = {"map": {"lambda_doubling": 3}}


# ------------------------------------------------------------------------------------ conditions
@dataclass(frozen=True)
class Conditions:
    """Under which conditions a run's robot works.

    Each field's ``help`` (``dataclasses.fields(Conditions)[i].metadata``) is what the command
    line says of it; the fields marked ``sim`` are :class:`keyframe_lfd.sim.SimConfig` options of
    the same name (:meth:`env`), ``teacher_scale`` sets the scripted teacher (:meth:`teacher`).

    Attributes
    ----------
    robot : str
        ``"stiff"`` (position-controlled) or ``"compliant"`` (Cartesian impedance, soft pads).
    self_filter : bool
        The camera knows the robot's pixels; the goal model integrates out what it hides.
    perceived_frame : bool
        The object frame comes from perception at reset, not from the simulator.
    teacher_scale : float
        Multiplies the scripted teacher's variation (:class:`keyframe_lfd.sim.TeacherConfig`).
    """

    robot: str = field(
        default="stiff",
        metadata={
            "sim": True,
            "help": "the arm: stiff (position-controlled) or compliant (Cartesian impedance, "
            "soft fingertip pads)",
        },
    )
    self_filter: bool = field(
        default=False,
        metadata={
            "sim": True,
            "help": "the camera knows the robot's pixels; the features it hides are integrated out",
        },
    )
    perceived_frame: bool = field(
        default=False,
        metadata={
            "sim": True,
            "help": "the object frame comes from perception at reset, not from the simulator",
        },
    )
    teacher_scale: float = field(
        default=1.0, metadata={"help": "multiply the scripted teacher's variation"}
    )

    def __post_init__(self) -> None:
        if not isinstance(self.robot, str):
            raise ValueError(f"robot: expected a string, got {self.robot!r}")
        for name in ("self_filter", "perceived_frame"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: expected true or false, got {getattr(self, name)!r}")
        ts = self.teacher_scale
        if isinstance(ts, bool) or not isinstance(ts, int | float) or not 0 < ts < math.inf:
            raise ValueError(f"teacher_scale: expected a finite number > 0, got {ts!r}")

    def env(self) -> dict[str, Any]:
        """The :func:`keyframe_lfd.sim.make_env` options of these conditions."""
        return {
            f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.metadata.get("sim")
        }

    def teacher(self) -> Any:
        """The scripted teacher of these conditions (a :class:`keyframe_lfd.sim.TeacherConfig`)."""
        from keyframe_lfd.sim.teacher import TeacherConfig

        return TeacherConfig(scale=self.teacher_scale)

    def replace(self, **changes: Any) -> Conditions:
        """These conditions with some changed; an unknown name or a robot that is not one of
        the simulation's arms raises a ``ValueError`` naming the valid ones."""
        names = [f.name for f in dataclasses.fields(self)]
        unknown = sorted(set(changes) - set(names))
        if unknown:
            raise ValueError(f"conditions: unknown {unknown}; expected some of {names}")
        if "robot" in changes:
            from keyframe_lfd.sim.control import ROBOTS

            if changes["robot"] not in ROBOTS:
                raise ValueError(f"robot: expected one of {ROBOTS}, got {changes['robot']!r}")
        return dataclasses.replace(self, **changes)

    @staticmethod
    def parse(text: str) -> dict[str, Any]:
        """``"robot=compliant,teacher_scale=2"`` -> ``{"robot": "compliant", "teacher_scale":
        2.0}``, each value converted to its field's type (booleans: ``true`` / ``false``)."""
        return parse_fields(text, Conditions, "conditions")

    def changes(self) -> dict[str, Conditions]:
        """These conditions with one changed at a time, by what is changed: each condition that
        differs from the simulation's switched back, and the other arm (the ablation table)."""
        out = {}
        other = "stiff" if self.robot == "compliant" else "compliant"
        out[f"{other} arm"] = dataclasses.replace(self, robot=other)
        if self.self_filter:
            out["no self-filter"] = dataclasses.replace(self, self_filter=False)
        if self.perceived_frame:
            out["true object frame"] = dataclasses.replace(self, perceived_frame=False)
        if self.teacher_scale != 1.0:
            out["teacher variation x1"] = dataclasses.replace(self, teacher_scale=1.0)
        return out

    def describe(self) -> str:
        """In words, e.g. ``"stiff arm, self-filter, perceived object frame"``."""
        parts = [f"{self.robot} arm"]
        parts.append("self-filter" if self.self_filter else "no self-filter")
        parts.append("perceived object frame" if self.perceived_frame else "true object frame")
        if self.teacher_scale != 1.0:
            parts.append(f"teacher variation x{self.teacher_scale:g}")
        return ", ".join(parts)


#: The paper's simulation (fig7): a stiff arm, the true object frame, a camera that does not
#: know the robot (docs/decisions/robot-conditions.md, "The robot conditions").
SIMULATION = Conditions()
#: The paper's robot (fig8): compliant with soft fingers, perceiving the object frame and
#: filtering itself out of the camera image; the teacher varies as in the simulation
#: (docs/decisions/robot-conditions.md, "The robot conditions").
ROBOT = Conditions(robot="compliant", self_filter=True, perceived_frame=True)


# ----------------------------------------------------------------------------------------- seeds
class SeedStreams(NamedTuple):
    """What one seed means: four independent generators, ``SeedSequence(seed)``'s children.

    Attributes
    ----------
    teacher : numpy.random.Generator
        Child 0: the scripted teacher's demonstrations (``demo --seed N`` writes exactly those
        that ``improve --seed N`` learns from).
    algorithm : numpy.random.Generator
        Child 1: every draw of the run (samples, object poses, relearning seeds, a search's own
        generator).
    view : numpy.random.Generator
        Child 2: what is shown of the run and not part of it (``render``, the before/after
        videos' object pose).
    evaluation : numpy.random.Generator
        Child 3: the episodes' evaluations (their object poses and samples), apart from the
        run's draws: a run does the same whatever its evaluation, and every method of a seed is
        evaluated at the same object poses.

    The models are learned with ``random_state=seed`` itself (:func:`prepare_skill`).
    """

    teacher: np.random.Generator
    algorithm: np.random.Generator
    view: np.random.Generator
    evaluation: np.random.Generator


def seed_streams(seed: int) -> SeedStreams:
    """The generators of a seed (:class:`SeedStreams`)."""
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    return SeedStreams(
        *(np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(4))
    )


# ------------------------------------------------------------------------------------------ specs
def method_config(method: str, **settings: Any) -> ImproveConfig | BaselineConfig:
    """The settings of a method: an :class:`~keyframe_lfd.improve.ImproveConfig` for
    ``alg1``, ``failure-aware`` and ``map``, a :class:`~keyframe_lfd.baselines.BaselineConfig`
    for a search, whose budget is given as Algorithm 1's (``n_episodes`` updates of ``n_iterations``
    executions; ``n_updates`` / ``n_rollouts`` are accepted too).

    Raises
    ------
    ValueError
        An unknown method, or a setting the method does not have (named).
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if method in ALG1_METHODS:
        names = {f.name for f in dataclasses.fields(ImproveConfig)}
        unknown = sorted(set(settings) - names)
        if unknown:
            raise ValueError(f"{unknown}: not settings of Algorithm 1 (method {method})")
        fixed = {"use_failures": False, "update": "relearn", **ALG1_METHODS[method]}
        return ImproveConfig(**{**METHOD_DEFAULTS.get(method, {}), **settings, **fixed})
    s = dict(settings)
    s.setdefault("n_updates", s.pop("n_episodes", ImproveConfig().n_episodes))
    s.setdefault("n_rollouts", s.pop("n_iterations", ImproveConfig().n_iterations))
    names = {f.name for f in dataclasses.fields(BaselineConfig)}
    unknown = sorted(set(s) - names)
    if unknown:
        raise ValueError(f"{unknown}: not settings of the search {method}")
    return BaselineConfig(method=method, **s)


@dataclass(frozen=True)
class RunSpec:
    """One run: what improves which initial model of a skill, from which seed.

    Attributes
    ----------
    skill : str
        A registered skill (``"close-box"``, ``"pour"``) or a Meta-World task
        (``"metaworld:box-close-v3"``).
    kind : str
        The kind of the scripted teacher's demonstrations (``good``, ``bad``, ``bad-robot``);
        ignored with ``demos``.
    seed : int
        See :class:`SeedStreams`.
    config : ImproveConfig or BaselineConfig
        The method and its settings (:func:`method_config`).
    conditions : Conditions
    n_demos : int
        Demonstrations of the scripted teacher.
    demos : str or None
        An HDF5 file of the user's own demonstrations (:mod:`keyframe_lfd.dataset`) instead.
    threshold : float or None
        An explicit goal threshold ``tau_s``; calibrated from the demonstrations if None.
    experiment, variant : str
        The experiment and the line of it the run belongs to ("" for a run of its own).
    settings : mapping
        The skill's backend's settings changed from their defaults (a Meta-World task's
        :class:`~keyframe_lfd.backends.metaworld.MetaWorldConfig` fields, e.g.
        ``{"frame_rule": "contact"}``); empty for our own skills, which have none.
    """

    skill: str
    kind: str = "bad"
    seed: int = 0
    config: ImproveConfig | BaselineConfig = field(default_factory=ImproveConfig)
    conditions: Conditions = SIMULATION
    n_demos: int = 10
    demos: str | None = None
    threshold: float | None = None
    experiment: str = ""
    variant: str = ""
    settings: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_skill(self.skill)
        self.backend.settings(self.skill, self.settings)  # validates the settings
        self.backend.check_conditions(self.skill, self.conditions)
        if not isinstance(self.config, ImproveConfig | BaselineConfig):
            raise ValueError(
                f"config: expected an ImproveConfig or a BaselineConfig, got {self.config!r}"
            )
        seed_streams(self.seed)  # validates the seed
        if isinstance(self.n_demos, bool) or int(self.n_demos) != self.n_demos or self.n_demos < 1:
            raise ValueError(f"n_demos: expected a positive integer, got {self.n_demos!r}")

    @property
    def backend(self) -> Backend:
        """The backend the skill runs in (:func:`keyframe_lfd.backends.backend_of`)."""
        return backend_of(self.skill)

    def backend_settings(self) -> Any:
        """The backend's settings with :attr:`settings` changed (None: it has none)."""
        return self.backend.settings(self.skill, self.settings)

    def make_env(self, camera: str | None = None) -> Any:
        """The run's environment (:func:`make_skill_env`)."""
        if camera is None:
            return make_skill_env(self.skill, self.conditions, self.settings)
        return make_skill_env(self.skill, self.conditions, self.settings, camera)

    @property
    def method(self) -> str:
        """One of :data:`METHODS`."""
        if isinstance(self.config, BaselineConfig):
            return self.config.method.lower()
        if self.config.update == "map":
            return "map"
        return "failure-aware" if self.config.use_failures else "alg1"

    @property
    def name(self) -> str:
        """``<slug of the variant>/seed_NNN``: the run's folder within an experiment
        (:func:`keyframe_lfd.slug.slug`: ``"bad a=0.5 w=10"`` -> ``bad-a0.5-w10/seed_000``)."""
        return f"{slug(self.variant)}/seed_{self.seed:03d}"

    @property
    def n_episodes(self) -> int:
        """Episodes (Algorithm 1) or updates (a search) the run has."""
        c = self.config
        return c.n_episodes if isinstance(c, ImproveConfig) else c.n_updates

    @property
    def n_per_episode(self) -> int:
        """Executions per episode (Algorithm 1's ``n_r``) or per update (a search)."""
        c = self.config
        return c.n_iterations if isinstance(c, ImproveConfig) else c.n_rollouts

    def metadata(self) -> dict[str, Any]:
        """What the run folder's ``config.json`` and ``summary.json`` say of the run beside the
        method's settings (:meth:`from_config` reads it back)."""
        return {
            "skill": self.skill,
            "kind": self.kind,
            "seed": self.seed,
            "method": self.method,
            "demos": self.demos if self.demos is not None else f"teacher:{self.kind}",
            "n_demos": self.n_demos,
            "threshold": self.threshold,
            "experiment": self.experiment,
            "variant": self.variant,
            "conditions": dataclasses.asdict(self.conditions),
            "world": _world(),
            **self.backend.record(self.skill, self.backend_settings()),
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-able, with the run's ``name``."""
        return {**self.metadata(), "config": self.config.to_dict(), "name": self.name}

    @classmethod
    def from_config(cls, config: Mapping[str, Any], where: str = "config.json") -> RunSpec:
        """The spec of a run from its folder's ``config.json`` (``where`` names it in errors).

        Raises
        ------
        ValueError
            A field missing or of the wrong type, or settings of no method.
        """
        if not isinstance(config, Mapping):
            raise ValueError(f"{where}: expected a JSON object, got {type(config).__name__}")
        for name, want in (("skill", str), ("kind", str), ("seed", int)):
            if not isinstance(config.get(name), want) or isinstance(config.get(name), bool):
                got = "none" if name not in config else repr(config[name])
                raise ValueError(f"{where}: expected {name} of type {want.__name__}, got {got}")
        try:
            if isinstance(config.get("improve"), Mapping):
                method_settings: ImproveConfig | BaselineConfig = ImproveConfig(**config["improve"])
            elif isinstance(config.get("baseline"), Mapping):
                method_settings = BaselineConfig(**config["baseline"])
            else:
                raise ValueError("expected the settings of a method ('improve' or 'baseline')")
            demos = config.get("demos")
            return cls(
                skill=config["skill"],
                kind=config["kind"],
                seed=config["seed"],
                config=method_settings,
                conditions=Conditions(**config.get("conditions", {})),
                n_demos=int(config.get("n_demos", 10)),
                demos=None if demos is None or str(demos).startswith("teacher:") else str(demos),
                threshold=config.get("threshold"),
                experiment=str(config.get("experiment", "")),
                variant=str(config.get("variant", "")),
                settings=backend_of(config["skill"]).recorded_changes(config),
            )
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: {exc}") from None


# ---------------------------------------------------------------------------------------- skills
def check_skill(skill: str) -> None:
    """A skill its backend does not know raises ``ValueError`` naming the known ones (an
    unknown backend: the registered ones)."""
    backend_of(skill).check_skill(skill)


def make_skill_env(
    skill: str,
    conditions: Conditions = SIMULATION,
    settings: Mapping[str, Any] | None = None,
    camera: str | None = None,
) -> Any:
    """The environment a skill runs in, made by its backend (:mod:`keyframe_lfd.backends`)
    under ``conditions``, with ``settings``, the backend's settings changed, filming from
    ``camera`` if one is given. A backend whose robot cannot run under ``conditions``, whose
    settings have no such field, or that films only its own views raises ``ValueError``."""
    backend = backend_of(skill)
    config = backend.settings(skill, settings)
    backend.check_conditions(skill, conditions)
    return backend.make_env(skill, conditions, config, camera)


def skill_layout(skill: str) -> KeyframeLayout:
    """The layout of a skill's action keyframes."""
    return backend_of(skill).layout(skill)


# ---------------------------------------------------------------------------------------- set-up
@dataclass(frozen=True)
class Setup:
    """Everything a self-improvement run starts from."""

    skill: str
    kind: str
    action_demos: list[np.ndarray]
    goal_demos: list[np.ndarray]
    action_model: ActionModel
    goal_model: GoalModel
    demos: list[Any] = field(repr=False, default_factory=list)


def teacher_demos(
    skill: str,
    kind: str,
    n: int,
    seed: int,
    env: Any | None = None,
    conditions: Conditions = SIMULATION,
) -> list[Any]:
    """The scripted teacher's demonstrations of seed ``seed`` (its :attr:`SeedStreams.teacher`),
    under ``conditions`` (the simulation and the teacher's variation); ``env``, a simulation of
    these conditions, is reused if given. The skill's backend says who the teacher is (for a
    Meta-World task, its scripted expert)."""
    own = env is None
    env = make_skill_env(skill, conditions) if own else env
    try:
        rng = seed_streams(seed).teacher
        return backend_of(skill).teacher_demos(skill, kind, n, rng, env, conditions)
    finally:
        if own:
            env.close()


def prepare_skill(
    skill: str,
    kind: str = "bad",
    n_demos: int = 10,
    seed: int = 0,
    env: Any | None = None,
    demos_path: str | os.PathLike | None = None,
    threshold: float | None = None,
    conditions: Conditions = SIMULATION,
    tol_per_observation: float | None = TOL_PER_OBSERVATION,
) -> Setup:
    """Demonstrations (the scripted teacher's, or a file) and the two models learned from them.

    Parameters
    ----------
    skill, kind : str
        ``kind``: of the teacher's demonstrations when ``demos_path`` is None.
    n_demos : int
    seed : int
        The teacher's stream (:func:`teacher_demos`) and ``random_state`` of the learning.
    env : SimEnv, optional
        Reused by the teacher.
    demos_path : path, optional
        An HDF5 file of :mod:`keyframe_lfd.dataset` (the user's own demonstrations); it must
        hold demonstrations of ``skill``.
    threshold : float, optional
        Explicit goal threshold ``tau_s``; calibrated from the demonstrations if None.
    conditions : Conditions
        The teacher's variation (``teacher_scale``).
    tol_per_observation : float, optional
        Baum-Welch convergence per observation (:func:`keyframe_lfd.models.learn_models`).
    """
    if demos_path is not None:
        from keyframe_lfd.dataset import load

        dataset = load(demos_path)
        demos = dataset.demos
        if not demos:
            raise ValueError(f"{demos_path}: expected demonstrations, got none")
        other = sorted({d.skill for d in demos} - {skill})
        if other:
            raise ValueError(
                f"{demos_path}: expected demonstrations of {skill}, got {', '.join(other)}"
            )
        if dataset.layout != skill_layout(skill):
            raise ValueError(
                f"{demos_path}: expected keyframes of {', '.join(skill_layout(skill).names)} "
                f"({skill}), got {', '.join(dataset.layout.names)}"
            )
    else:
        demos = teacher_demos(skill, kind, n_demos, seed, env, conditions)
    action, goal = learn_models(
        demos,
        random_state=seed,
        threshold=threshold,
        tol_per_observation=tol_per_observation,
        layout=skill_layout(skill),
        topology=backend_of(skill).topology(skill),
    )
    action_demos = [np.asarray(d.action_keyframes) for d in demos]
    goal_demos = [np.asarray(d.goal_keyframes) for d in demos]
    return Setup(skill, kind, action_demos, goal_demos, action, goal, list(demos))


# -------------------------------------------------------------------------------------------- run
Progress = Callable[[str, dict[str, Any]], None]


def run_one(
    spec: RunSpec,
    out: str | os.PathLike,
    resume: bool | None = None,
    progress: Progress | None = None,
    wrap_env: Callable[[Environment], Environment] | None = None,
) -> dict[str, Any]:
    """Run ``spec`` into the run folder ``out``: start it, continue it, or reuse it when done.

    The demonstrations and models come from :func:`prepare_skill` (a resumed run reads them
    from its folder); the method draws from ``seed_streams(spec.seed).algorithm``. Alg. 1 and
    the searches write the same folder (:class:`RunFolder`).

    Parameters
    ----------
    spec : RunSpec
    out : path
        The run folder.
    resume : bool or None
        None: continue the run in ``out`` if there is one (a finished one is returned as it is,
        ``"reused": True``), else start it. True: there must be a run to continue. False: there
        must be none.
    progress : callable(kind, record), optional
        Called with ``("prepared", {...})`` once the models are learned (their state counts and
        ``tau_s``), then as :func:`keyframe_lfd.improve.self_improve` calls it.
    wrap_env : callable, optional
        Wraps the simulation the method executes in (a recorder).

    Returns
    -------
    dict
        The run's summary (``summary.json``) with ``wall_time_s``, the wall time of this call.

    Raises
    ------
    ValueError
        ``resume`` and the folder disagree, or the saved run is not ``spec``'s (named).
    """
    folder = RunFolder(out)
    t0 = time.perf_counter()
    folder.check_format()  # a folder of another version is refused, and left as it is
    started = folder.has_state()
    if started or folder.is_done():
        _check_world(folder)
        _check_settings(folder, spec)
    if resume is None and folder.is_done():
        return {**folder.summary(), "reused": True}
    if resume is True and not started:
        raise ValueError(f"--resume: no run to resume in {folder.path} (no state.json)")
    if resume is False and folder.is_done():  # a published run keeps no state.json
        raise ValueError(f"{folder.path} holds a finished run; choose another --out")
    if resume is False and started:
        raise ValueError(f"{folder.path} holds an unfinished run; add --resume to continue it")
    setup: Setup | None = None
    if started:
        goal, action, env = _continued(spec, folder)
    else:
        setup, env = _started(spec, progress)
        goal, action = setup.goal_model, setup.action_model
    try:
        run_env = env if wrap_env is None else wrap_env(env)
        streams = seed_streams(spec.seed)
        common = {
            "rng": streams.algorithm,
            "eval_rng": streams.evaluation,
            "out_dir": folder.path,
            "resume": started,
            "progress": progress,
            "metadata": spec.metadata(),
        }
        if isinstance(spec.config, BaselineConfig):
            run_baseline(goal, None if started else action, run_env, spec.config, **common)
        else:
            demos = None if setup is None else setup.action_demos
            self_improve(goal, action, demos, run_env, spec.config, **common)
    finally:
        close = getattr(env, "close", None)  # the simulation's renderers (not in the protocol)
        if close is not None:
            close()
    summary = folder.summary()
    summary["wall_time_s"] = time.perf_counter() - t0
    folder.write_summary(summary)  # kept for a later invocation that reuses the run
    return summary


def _world() -> int:
    from keyframe_lfd.sim import WORLD_VERSION

    return WORLD_VERSION


def _check_world(folder: RunFolder) -> None:
    """A run made in another simulated world (:data:`keyframe_lfd.sim.WORLD_VERSION`; a folder
    that does not say is of world 1) is neither reused nor continued."""
    saved = folder.config().get("world", 1) if folder.has(CONFIG) else _world()
    if saved != _world():
        raise ValueError(
            f"{folder.where(CONFIG)}: a run of simulated world {saved}, not of this one "
            f"({_world()}); its results would mix two worlds: delete the run folder to run it again"
        )


def _check_settings(folder: RunFolder, spec: RunSpec) -> None:
    """A run made with other backend settings (:attr:`RunSpec.settings`) is neither reused
    nor continued: its results are not ``spec``'s."""
    if not folder.has(CONFIG):
        return
    backend = spec.backend
    saved = backend.recorded_changes(folder.config())
    wanted = backend.recorded_changes(backend.record(spec.skill, spec.backend_settings()))
    if saved != wanted:
        raise ValueError(
            f"{folder.where(CONFIG)}: a run with the {spec.skill} settings {saved}, not "
            f"{wanted}; choose another --out, or delete the run folder to run it again"
        )


def _continued(spec: RunSpec, folder: RunFolder) -> tuple[GoalModel, ActionModel, Any]:
    """The saved models of a run to continue, and its environment: the saved spec must be
    ``spec``'s, and the saved state and log are checked (the log cut back) before the
    simulation starts."""
    saved = RunSpec.from_config(folder.config(), str(folder.file(CONFIG)))
    if (saved.skill, saved.kind, saved.seed) != (spec.skill, spec.kind, spec.seed):
        raise ValueError(
            f"resume: the run in {folder.path} is {saved.skill} {saved.kind} seed "
            f"{saved.seed}, not {spec.skill} {spec.kind} seed {spec.seed}"
        )
    goal = folder.load_model(GoalModel, "goal")
    action = folder.load_model(ActionModel, "action_initial")
    resume = baselines.resume_state if isinstance(spec.config, BaselineConfig) else None
    (resume or improve.resume_state)(folder.path, spec.config)
    return goal, action, spec.make_env()


def _started(spec: RunSpec, progress: Progress | None) -> tuple[Setup, Any]:
    """The demonstrations and models of a new run, and its environment (a file of
    demonstrations is read, and checked, before the simulation starts)."""
    setup = _prepare(spec, None) if spec.demos is not None else None
    env = spec.make_env()
    setup = setup or _prepare(spec, env)
    if progress:
        goal, action = setup.goal_model, setup.action_model
        progress(
            "prepared",
            {
                "action_states": action.n_states,
                "goal_states": goal.hmm.n_states,
                "threshold": goal.threshold,
            },
        )
    return setup, env


def _prepare(spec: RunSpec, env: Any | None) -> Setup:
    # a search starts from the models Algorithm 1 starts from: the same learning
    tol = getattr(spec.config, "tol_per_observation", TOL_PER_OBSERVATION)
    return prepare_skill(
        spec.skill,
        spec.kind,
        spec.n_demos,
        spec.seed,
        env=env,
        demos_path=spec.demos,
        threshold=spec.threshold,
        conditions=spec.conditions,
        tol_per_observation=tol,
    )


def final_keyframes(out: str | os.PathLike, which: str = "final") -> np.ndarray:
    """The keyframes a run's model (``which``: ``"initial"`` or ``"final"``) executes when it
    is shown: Alg. 1's model's mean path (optimalPath), a search's mean; shape (m, D) (7 for
    poses), object frame."""
    folder = RunFolder(out)
    if which not in ("initial", "final"):
        raise ValueError(f"which: expected 'initial' or 'final', got {which!r}")
    if which == "final" and "baseline" in folder.config():
        s = folder.state()
        try:
            quats = np.asarray(s["start"]["reference_quats"], dtype=float)
            layout = KeyframeLayout.from_dict(s["start"].get("layout"))
            mean = np.asarray(s["means"][-1], dtype=float)
        except (KeyError, IndexError, TypeError, AttributeError, ValueError) as exc:
            what = f"field {exc.args[0]!r} missing" if isinstance(exc, KeyError) else str(exc)
            raise ValueError(
                f"{folder.file(STATE)}: expected a search's state (its start and means), got {what}"
            ) from None
        return params_to_keyframes(mean, quats, layout)
    return folder.load_model(ActionModel, f"action_{which}").mean_keyframes()
