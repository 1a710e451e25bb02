"""A person's demonstrations: a teaching session, and the page, terminal and viewer around it.

::

    from keyframe_lfd.teach import TeachingSession
    s = TeachingSession(skill="close-box", seed=0)   # or TeachingSession(env=teachable_env)
    s.place()                                        # new placement, robot at home
    s.move_hand([0.4, 0.0, 0.3], frame="robot")      # the arm goes there (physics running)
    s.save_keyframe()                                # hand pose (object frame) + goal features
    ...
    s.finish_demonstration(); s.write("demos/mine.h5")

- :mod:`~keyframe_lfd.teach.session`: :class:`TeachingSession`, what every front end drives;
- :mod:`~keyframe_lfd.teach.server`: the browser page (``keyframe-lfd teach``), a small HTTP
  server of the standard library streaming rendered frames (docs/decisions/teaching.md says
  why not MuJoCo Studio);
- :mod:`~keyframe_lfd.teach.terminal`: ``keyframe-lfd teach --terminal``, keys in a terminal
  beside a real robot (or the simulation);
- :mod:`~keyframe_lfd.teach.native`: ``keyframe-lfd teach --viewer native``, MuJoCo's desktop
  viewer where a display exists.

The front ends share one rule for the output file (:class:`~keyframe_lfd.teach.server.Output`):
an existing file is appended to after checking it holds the same skill, and every finished
demonstration is written at once, atomically.
"""

from keyframe_lfd.teach.server import Output, TeachingServer, serve
from keyframe_lfd.teach.session import (
    FRAMES,
    KIND,
    CollisionError,
    Keyframe,
    PlayResult,
    TeachingError,
    TeachingSession,
    UnreachableError,
)
from keyframe_lfd.teach.terminal import run_terminal

__all__ = [
    "FRAMES",
    "KIND",
    "CollisionError",
    "Keyframe",
    "Output",
    "PlayResult",
    "TeachingError",
    "TeachingServer",
    "TeachingSession",
    "UnreachableError",
    "run_terminal",
    "serve",
]
