"""Backends: where a skill runs, registered once by name.

A backend makes everything of a skill that is not the method: its :class:`Environment`, the
scripted teacher's (or expert's) demonstrations, the layout of its action keyframes, the
topology of its models, its settings and what a run folder records of them, and its films. The
run layer, the command line and the experiments ask :func:`backend_of` and never test a skill's
name.

A skill is named ``"<backend>:<name>"`` (``"metaworld:box-close-v3"``); a name without a
backend is the simulation's (``"close-box"`` is ``"sim:close-box"`` written short), as
Gymnasium's ids take a namespace. Two backends are registered here: ``sim`` (our MuJoCo world,
:mod:`keyframe_lfd.backends.sim`) and ``metaworld`` (:mod:`keyframe_lfd.backends.metaworld`, the
optional ``metaworld`` extra). A third registers with :func:`register`, with no change anywhere
else::

    from keyframe_lfd.backends import register
    register("myrobot", "my_package.backend:MyRobotBackend")   # or an instance

Registration is lazy: an entry point ``"module:attribute"`` is imported on first use, so that
naming a backend costs nothing until one of its skills runs. An installed package registers its
backend for the command line too, through its metadata (:data:`ENTRY_POINTS`)::

    [project.entry-points."keyframe_lfd.backends"]
    myrobot = "my_package.backend:MyRobotBackend"
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from keyframe_lfd.environment import Environment, Execution
from keyframe_lfd.layout import KeyframeLayout

__all__ = [
    "DEFAULT",
    "Backend",
    "backend_of",
    "backends",
    "get_backend",
    "register",
    "split_skill",
    "unregister",
]

#: The backend of a skill named without one.
DEFAULT = "sim"
#: The entry-point group through which installed packages register backends.
ENTRY_POINTS = "keyframe_lfd.backends"


@runtime_checkable
class Backend(Protocol):
    """What a backend provides (see the module docstring).

    ``skill`` is always the whole name (``"metaworld:box-close-v3"``), ``conditions`` a
    :class:`keyframe_lfd.run.Conditions`, and ``settings`` what :meth:`settings` returned.
    """

    #: Its skills in words for the command line's help, e.g. ``"close-box, pour"``.
    skills_help: str
    #: The kinds of its skills' demonstrations in words, e.g. ``"pour: good, bad"``.
    kinds_help: str
    #: Its films' camera when none is asked for (None: the backend's own fixed views).
    camera: str | None
    #: Its environments can be recorded with rerun-sdk (:mod:`keyframe_lfd.recording`).
    rerun: bool

    def check_skill(self, skill: str) -> None:
        """Raise ``ValueError`` naming the known skills if ``skill`` is not one."""

    def kinds(self, skill: str) -> tuple[str, ...]:
        """The kinds of the scripted teacher's demonstrations (``good``, ``bad``, ...)."""

    def layout(self, skill: str) -> KeyframeLayout:
        """The layout of the skill's action keyframes."""

    def topology(self, skill: str) -> str:
        """The HMM transitions of its models (``"ergodic"``, ``"left-right"``)."""

    def settings(self, skill: str, changes: Mapping[str, Any] | None) -> Any:
        """Its settings with ``changes`` (field -> value) made; ``ValueError`` for a field or a
        value it does not have (a backend without settings refuses any change)."""

    def parse_settings(self, text: str) -> dict[str, Any]:
        """``"field=value,..."`` -> the changes :meth:`settings` takes."""

    def check_conditions(self, skill: str, conditions: Any) -> None:
        """Raise ``ValueError`` if its robot cannot run under ``conditions``."""

    def make_env(
        self, skill: str, conditions: Any, settings: Any, camera: str | None
    ) -> Environment:
        """The environment; it also has ``close()``, which frees its renderers."""

    def teacher_demos(
        self, skill: str, kind: str, n: int, rng: Any, env: Any, conditions: Any
    ) -> list[Any]:
        """``n`` scripted demonstrations (:class:`keyframe_lfd.dataset.Demonstration`)."""

    def outcome_bins(self, skill: str) -> Any:
        """How its oracle's measurement is binned in the experiments' verdicts-by-outcome
        table (a :class:`keyframe_lfd.sim.skills.OutcomeBins`), or None: no such table."""

    def record(self, skill: str, settings: Any) -> dict[str, Any]:
        """What a run folder's ``config.json`` keeps of the settings (merged into it)."""

    def recorded_changes(self, config: Mapping[str, Any]) -> dict[str, Any]:
        """The settings changes a run folder's ``config.json`` recorded (:meth:`record`)."""

    def record_rows(self, config: Mapping[str, Any]) -> list[tuple[str, str]]:
        """What a run's report says of the record (:meth:`record`) in its ``config.json``:
        (what, value) rows, none if it recorded nothing."""

    def film(self, env: Any, keyframes_robot: Any, path: Path, fps: float | None) -> Execution:
        """Execute keyframes (robot frame) in ``env`` and write the video ``path``; ``fps``
        None: the backend's own rate for a run's before/after films."""


_ENTRIES: dict[str, Backend | str] = {
    "sim": "keyframe_lfd.backends.sim:SimBackend",
    "metaworld": "keyframe_lfd.backends.metaworld.backend:MetaWorldBackend",
}


def register(name: str, backend: Backend | str) -> None:
    """Register a backend under ``name``: an instance, or an entry point ``"module:attribute"``
    (a class or a factory, called with no arguments on first use).

    Raises
    ------
    ValueError
        ``name`` is empty or holds a ``":"``, or is taken by another backend.
    """
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"name: expected a non-empty name without ':', got {name!r}")
    if name in _ENTRIES and _ENTRIES[name] is not backend:
        raise ValueError(f"a backend {name!r} is registered already")
    if isinstance(backend, str) and ":" not in backend:
        raise ValueError(f"backend: expected an entry point 'module:attribute', got {backend!r}")
    _ENTRIES[name] = backend


def unregister(name: str) -> None:
    """Remove a backend (a test's own, say); an unknown name is ignored."""
    if name != DEFAULT:
        _ENTRIES.pop(name, None)


def _installed() -> None:
    """Register the backends installed packages declare (:data:`ENTRY_POINTS`) and are not
    registered yet."""
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINTS):
        _ENTRIES.setdefault(ep.name, ep.value)


def backends() -> tuple[str, ...]:
    """The names registered, the default first."""
    _installed()
    return tuple(sorted(_ENTRIES, key=lambda n: (n != DEFAULT, n)))


def get_backend(name: str) -> Backend:
    """The backend registered as ``name`` (imported on first use).

    Raises
    ------
    ValueError
        No backend of that name (the registered ones named).
    """
    entry = _ENTRIES.get(name)
    if entry is None:
        _installed()
        entry = _ENTRIES.get(name)
    if entry is None:
        raise ValueError(f"expected one of the backends {list(backends())}, got {name!r}")
    if isinstance(entry, str):
        module, _, attribute = entry.partition(":")
        entry = getattr(importlib.import_module(module), attribute)()
        _ENTRIES[name] = entry
    return entry


def split_skill(skill: str) -> tuple[str, str]:
    """``"metaworld:box-close-v3"`` -> ``("metaworld", "box-close-v3")``; ``"close-box"`` ->
    ``("sim", "close-box")``."""
    if not isinstance(skill, str) or not skill:
        raise ValueError(f"skill: expected a name, got {skill!r}")
    name, sep, task = skill.partition(":")
    return (name, task) if sep else (DEFAULT, skill)


def backend_of(skill: str) -> Backend:
    """The backend a skill runs in (:func:`split_skill`)."""
    return get_backend(split_skill(skill)[0])
