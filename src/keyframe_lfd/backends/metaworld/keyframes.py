"""A Meta-World task's keyframes: what one is, and how they are found in an expert's recording.

The Sawyer's gripper keeps one orientation (Meta-World's action has none), so a keyframe
(:data:`LAYOUT`) is a position, a frame weight and a gripper command: ``[x, y, z, w_goal,
gripper]``. Its frame is the object's moved towards the task's goal by ``w_goal``
(:class:`keyframe_lfd.layout.KeyframeLayout`): a task such as ``box-close`` places the lid and
the box independently, and a keyframe that carries the lid is fixed relative to the box, not to
the lid's start. The weight is the keyframe's inverse-distance blend of the two
(:func:`frame_weights`; its ``"contact"`` rule, an option, puts the approach in the object's
frame alone).

An expert's recording becomes keyframes where its gripper command changes (its chatter removed
first: :func:`debounce`), where its hand rests and where its path turns
(:func:`extract_keyframes`); optionally
(``keyframes="aligned"``) one demonstration's keyframes are carried to all by dynamic time
warping (:func:`align_keyframes`, :func:`dtw_first_match`). The settings are
:class:`~keyframe_lfd.backends.metaworld.ExtractionSettings`.
"""

from __future__ import annotations

import numpy as np

from keyframe_lfd.backends.metaworld.settings import FRAME_RULES, MetaWorldConfig
from keyframe_lfd.layout import KeyframeLayout

__all__ = [
    "LAYOUT",
    "TOPOLOGY",
    "align_keyframes",
    "debounce",
    "dtw_first_match",
    "extract_keyframes",
    "frame_weights",
]

#: Positions, the goal frame's weight and Meta-World's gripper command; no orientation.
LAYOUT = KeyframeLayout(orientation=False, frames=("object", "goal"), extra=("gripper",))
#: The models' HMM transitions for every task (docs/decisions/metaworld.md, "Meta-World:
#: left-right models"): an expert goes down to a handle and back up through the same place.
TOPOLOGY = "left-right"


def debounce(grip: np.ndarray, min_run: int, tolerance: float = 0.2) -> np.ndarray:
    """A gripper command without its chatter: every run of one command (changes within
    ``tolerance``) shorter than ``min_run`` steps, but the first, takes the command before it.

    The box-close expert, for one, loosens its grip for a few steps whenever the lid slides in
    it (docs/decisions/metaworld.md, "Meta-World: keyframes where the gripper changes and the
    path turns").

    Parameters
    ----------
    grip : array, shape (T,)
    min_run : int
    tolerance : float

    Returns
    -------
    array, shape (T,)
    """
    g = np.array(grip, dtype=float)
    start = 0
    while start < len(g):
        end = start + 1
        while end < len(g) and abs(g[end] - g[start]) <= tolerance:
            end += 1
        if start > 0 and end - start < min_run:
            g[start:end] = g[start - 1]
        start = end
    return g


def _segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of ``points`` (n, 3) to the segment from ``a`` to ``b``, (n,)."""
    ab = b - a
    denom = float(ab @ ab)
    t = np.zeros(len(points)) if denom == 0.0 else np.clip((points - a) @ ab / denom, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def _simplify(path: np.ndarray, tolerance: float) -> list[int]:
    """Ramer-Douglas-Peucker: indices of the points whose straight segments stay within
    ``tolerance`` of ``path`` (n, 3), the first and the last included."""
    keep = {0, len(path) - 1}
    stack = [(0, len(path) - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        d = _segment_distances(path[i + 1 : j], path[i], path[j])
        k = int(np.argmax(d))
        if d[k] > tolerance:
            keep.add(i + 1 + k)
            stack += [(i, i + 1 + k), (i + 1 + k, j)]
    return sorted(keep)


def extract_keyframes(
    hand: np.ndarray, grip: np.ndarray, config: MetaWorldConfig | None = None
) -> tuple[list[int], np.ndarray]:
    """The keyframes of a recorded trajectory: where the hand comes to rest, where its path
    turns, where the gripper acts, and the end.

    * A rest: a run of steps in which the hand moves less than ``rest_speed``; its keyframe is
      the run's last step, where the hand leaves (the rest before the first move is the start).
    * A turn: the path between rests is simplified by Ramer-Douglas-Peucker, the fewest points
      whose straight segments stay within ``path_tolerance`` of it (the execution moves in
      straight segments between keyframes).
    * A gripper change acts where the hand is at rest at it, or where it next comes to rest
      within ``max_grip_wait`` steps, else at the step of the change: a keyframe's command is
      given on arrival and the hand waits for the gripper, so an expert that changes its
      command on the way and then waits makes the same demonstration.

    Keyframes fewer than ``min_gap`` steps apart are merged into the later
    (docs/decisions/metaworld.md, "Meta-World: keyframes where the gripper changes and the path
    turns").

    Parameters
    ----------
    hand : array, shape (T + 1, 3)
        The hand's positions, before each step and after the last.
    grip : array, shape (T,)
        The gripper command of each step (:func:`debounce` it first).
    config : MetaWorldConfig, optional

    Returns
    -------
    keys : list of int
        Indices into ``hand``, increasing, without the start 0, the last ``T``.
    commands : array, shape (len(keys),)
        The gripper command given at each keyframe and held on the way to the next: the
        expert's, each change delayed to where it acts.
    """
    cfg = config or MetaWorldConfig()
    ext = cfg.extraction
    hand = np.asarray(hand, dtype=float)
    grip = np.asarray(grip, dtype=float)
    if hand.ndim != 2 or hand.shape[1] != 3 or len(hand) != len(grip) + 1 or len(grip) < 1:
        raise ValueError(
            f"hand, grip: expected shapes (T + 1, 3) and (T,) with T >= 1, got {hand.shape} "
            f"and {grip.shape}"
        )
    n = len(grip)
    # still[t]: the hand at rest during step t
    still = np.linalg.norm(np.diff(hand, axis=0), axis=1) < cfg.execution.rest_speed
    rests: list[tuple[int, int]] = []  # (first, last) hand index of each rest
    t = 0
    while t < n:
        if not still[t]:
            t += 1
            continue
        u = t
        while u < n and still[u]:
            u += 1
        if t > 0:
            rests.append((t, u))
        t = u
    keys = {last for _, last in rests if last < n} | {n}
    bounds = [0, *sorted({b for r in rests for b in r if b <= n}), n]
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        if b - a >= 2:
            keys |= {a + i for i in _simplify(hand[a : b + 1], ext.path_tolerance)}
    acting = grip.copy()
    for c in (t for t in range(1, n) if abs(grip[t] - grip[t - 1]) > ext.grip_change):
        wait = [first for first, last in rests if last >= c and first <= c + ext.max_grip_wait]
        at = max(wait[0], c) if wait else c
        acting[c:at] = grip[c - 1]
        keys.add(at)
    keys.discard(0)
    merged: list[int] = []
    for k in sorted(keys):
        if merged and k - merged[-1] < ext.min_gap:
            merged[-1] = k
        else:
            merged.append(k)
    return merged, acting[np.minimum(merged, n - 1)]


def dtw_first_match(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dynamic time warping of two sequences: for each row of ``a`` (n, d), the first row of
    ``b`` (m, d) the optimal warping path matches it to, (n,) int.

    The path runs from (0, 0) to (n - 1, m - 1) in steps of one row of either or both, and
    minimises the sum of the Euclidean distances of the rows it matches.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or not len(a) or not len(b):
        raise ValueError(
            f"a, b: expected shapes (n, d) and (m, d), n, m >= 1, got {a.shape} and {b.shape}"
        )
    n, m = len(a), len(b)
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        # from above or the diagonal, for every column at once; then from the left, in order
        row = np.minimum(acc[i - 1, 1:], acc[i - 1, :-1]) + cost[i - 1]
        out = acc[i]
        left = np.inf
        for j in range(m):
            left = min(row[j], left + cost[i - 1, j])
            out[j + 1] = left
    first = np.full(n, m, dtype=int)
    i, j = n, m
    while i > 0 and j > 0:
        first[i - 1] = min(first[i - 1], j - 1)
        step = int(np.argmin([acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1]]))
        i, j = (i - 1, j - 1) if step == 0 else ((i - 1, j) if step == 1 else (i, j - 1))
    return first


def align_keyframes(
    tracks: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    config: MetaWorldConfig | None = None,
) -> list[tuple[list[int], np.ndarray]]:
    """Keyframes that mean the same in every demonstration: one demonstration's keyframes
    carried to the others.

    Each demonstration's own keyframes (:func:`extract_keyframes`) vary in number: a turn or a
    rest near its threshold is kept in some demonstrations and not in others, and an action
    model's state then mixes two kinds of keyframe (docs/decisions/metaworld.md, "Meta-World:
    keyframes aligned across demonstrations"). Here the
    reference is the demonstration with the median number of its own keyframes (the first
    such). Each other one gets the reference's keyframes at the steps that a dynamic time warping
    (:func:`dtw_first_match`) matches to them. The warping is over the hand's path relative to
    the object's start and the gripper command, weighted by ``align_grip_scale`` metres per
    unit. A carried keyframe lands on the first matched step, one step after the keyframe
    before it at least, and the last keyframe on the demonstration's end. The gripper commands
    are the reference's.

    Parameters
    ----------
    tracks : list of (hand, grip, object)
        Per demonstration: the hand's positions (T + 1, 3), the gripper command (T,)
        (:func:`debounce` it first) and the object's start position (3,).
    config : MetaWorldConfig, optional

    Returns
    -------
    list of (keys, commands)
        As :func:`extract_keyframes` returns them, one per demonstration, in order, each with
        the reference's number of keyframes.
    """
    cfg = config or MetaWorldConfig()
    own = [extract_keyframes(hand, grip, cfg) for hand, grip, _ in tracks]
    if len(own) < 2:
        return own
    counts = [len(keys) for keys, _ in own]
    ref = int(np.flatnonzero(np.array(counts) == int(np.sort(counts)[len(counts) // 2]))[0])

    def features(hand: np.ndarray, grip: np.ndarray, obj: np.ndarray) -> np.ndarray:
        g = (
            np.concatenate([grip[:1], grip]) * cfg.extraction.align_grip_scale
        )  # one per hand position
        return np.column_stack([np.asarray(hand, dtype=float) - obj, g])

    ref_keys, ref_commands = own[ref]
    ref_features = features(*tracks[ref])
    out = []
    for d, (hand, grip, obj) in enumerate(tracks):
        if d == ref:
            out.append((list(ref_keys), ref_commands.copy()))
            continue
        match = dtw_first_match(ref_features, features(hand, grip, obj))
        end = len(grip)
        keys = []
        for k in ref_keys[:-1]:
            keys.append(min(max(int(match[k]), keys[-1] + 1 if keys else 1), end))
        keys.append(end)
        out.append((keys, ref_commands.copy()))
    return out


def frame_weights(
    positions: np.ndarray, frames: np.ndarray, rule: str = "distance", radius: float = 0.01
) -> np.ndarray:
    """How much each keyframe of one demonstration follows the goal (0: the object, 1: the goal).

    ``"distance"``: inverse-distance weights of the two frames, ``w = d_o^2 / (d_o^2 + d_g^2)``
    (Shepard's weights, power 2), ``d_o``, ``d_g`` the distances from the keyframe's position to
    the object's and to the goal's (docs/decisions/metaworld.md, "Meta-World: a keyframe's frame
    follows the nearer of object and goal").

    ``"contact"``: the same between the object and the goal, but the approach follows the object
    alone (w = 0 up to the last keyframe within ``radius`` of the hand's nearest approach to the
    object) and what comes after the goal is reached follows the goal alone (w = 1 from the first
    keyframe within ``radius`` of the nearest approach to the goal, when that comes later). A
    keyframe high over the object is about as far from both frames, and by distance it would
    move with part of how the goal's offset from the object changes between placements
    (docs/decisions/metaworld.md, "Meta-World: the approach in the object's frame").

    Parameters
    ----------
    positions : array, shape (m, 3)
        Robot frame, in the demonstration's order.
    frames : array, shape (2, 7)
    rule : {"distance", "contact"}
    radius : float
        Metres (``"contact"``).

    Returns
    -------
    array, shape (m,)
    """
    if rule not in FRAME_RULES:
        raise ValueError(f"rule: expected one of {FRAME_RULES}, got {rule!r}")
    p = np.asarray(positions, dtype=float)
    d_o = np.sum((p - frames[0, :3]) ** 2, axis=1)
    d_g = np.sum((p - frames[1, :3]) ** 2, axis=1)
    total = d_o + d_g
    w = np.divide(d_o, total, out=np.zeros_like(total), where=total > 0)
    if rule == "contact" and len(p):
        r_o, r_g = np.sqrt(d_o), np.sqrt(d_g)
        last_at_object = int(np.flatnonzero(r_o <= r_o.min() + radius)[-1])
        first_at_goal = int(np.flatnonzero(r_g <= r_g.min() + radius)[0])
        w[: last_at_object + 1] = 0.0
        if first_at_goal > last_at_object:
            w[first_at_goal:] = 1.0
    return w
