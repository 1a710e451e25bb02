"""Slugs: the names of run folders on disk, made from the display names of an experiment's lines.

A display name (``"pour adaptive, true object frame"``, ``"bad a=0.5 w=10"``) stays in the
summaries, tables and ``config.json``; on disk it becomes :func:`slug`'s
``pour-adaptive-true-object-frame`` and ``bad-a0.5-w10``, so that no shell user has to quote it.
"""

from __future__ import annotations

import re

__all__ = ["slug"]


def slug(name: str) -> str:
    """A display name as a run folder's name: lowercase, ``=`` dropped, every run of other
    characters outside ``[a-z0-9.]`` one ``-``, no ``-`` or ``.`` at either end.

    ``"pour adaptive, true object frame"`` -> ``"pour-adaptive-true-object-frame"``,
    ``"bad a=0.5 w=10"`` -> ``"bad-a0.5-w10"``, ``"fig8 pour, cma-es clipped"`` ->
    ``"fig8-pour-cma-es-clipped"``; ``""`` (a run of its own) stays ``""``.

    Raises
    ------
    ValueError
        A non-empty name with nothing left of it (``", "``).
    """
    s = re.sub(r"[^a-z0-9.]+", "-", name.lower().replace("=", "")).strip("-.")
    if name and not s:
        raise ValueError(f"name: expected letters or digits to name a folder by, got {name!r}")
    return s
