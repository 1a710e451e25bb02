"""From one overhead RGB-D frame to the 71-D goal keyframe (paper, Sec. III-A).

Stages (each a public function, timed separately by ``benchmarks/bench_perception.py``):

1. :func:`~keyframe_lfd.perception.cloud.back_project_pixels`'s robot-frame points of a
   regular pixel sub-grid (about 20000 pixels) for the table, from the camera's rays
   (:func:`~keyframe_lfd.perception.cloud.camera_rays`, computed once per camera);
2. :func:`~keyframe_lfd.perception.plane.fit_table_plane` -- RANSAC table plane;
3. :func:`~keyframe_lfd.perception.segment.colour_match` (then the matching pixels are
   back-projected and those within ``table_tol`` of the table or below it removed),
   :func:`~keyframe_lfd.perception.segment.connected_components`,
   :func:`~keyframe_lfd.perception.segment.select_segment` -- colour segmentation;
4. :func:`~keyframe_lfd.perception.features.fit_box` -- rotated bounding box;
5. :func:`~keyframe_lfd.perception.features.generic_features` -- 26 generic features;
6. :func:`~keyframe_lfd.perception.cloud.estimate_normals` and
   :func:`~keyframe_lfd.perception.vfh.vfh` -- 45 VFH bins.

The goal keyframe is ``features = [generic (26), hist_f1 (15), hist_f2 (15), hist_f3 (15)]``.

The cloud stays organised without being built whole: only the table sub-grid and the
colour-matching pixels are back-projected, and a pixel -> point index image gives the 4-neighbour
structure the connected components and the normals need. (:func:`~keyframe_lfd.perception.cloud.
back_project` gives the whole organised cloud for other uses.)
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from . import _kernel
from ._arith import mean_rows
from ._checks import (
    check_depth_valid,
    check_extrinsics,
    check_intrinsics,
    check_rgb,
    check_target_rgb,
)
from .cloud import _normals as normals_of
from .cloud import back_project_rays, camera_rays, grid_rays
from .features import N_GENERIC, Box, fit_box
from .features import _generic as generic_of
from .occlusion import HIDDEN_WHEN_OCCLUDED, box_region, check_mask, visible_fraction
from .plane import Plane
from .plane import _fit_plane as fit_plane
from .segment import colour_table, grid_components, select_component, target_hue_saturation
from .vfh import N_BINS
from .vfh import _vfh as vfh_of

__all__ = [
    "N_FEATURES",
    "Percept",
    "PerceptionConfig",
    "goal_keyframe",
    "make_config",
    "perceive",
    "run_pipeline",
]

N_FEATURES = N_GENERIC + 3 * N_BINS  # 71

Columns = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


@dataclass(frozen=True)
class PerceptionConfig:
    """Thresholds of the pipeline; every field can be overridden by keyword in :func:`perceive`.

    Attributes
    ----------
    hue_tol : float
        Largest circular hue distance to the target hue, turns (0.06 ~ 22 deg).
    sat_min : float
        Smallest HSV saturation of a matching pixel (and of the target colour).
    val_min : float
        Smallest HSV value (max of R, G, B) of a matching pixel.
    table_tol : float
        Points less than this far above the table plane (or below it) are removed, metres.
    plane_threshold : float
        RANSAC inlier distance, metres.
    plane_iterations : int
        RANSAC hypotheses.
    max_tilt_deg : float
        Largest accepted tilt of the table normal from robot +z, degrees.
    max_neighbor_dist : float
        Largest 3-D distance between 4-neighbouring pixels of one segment, metres.
    min_points : int
        Smallest plausible segment, pixels.
    extent_range : (float, float)
        Plausible diagonal of the segment's footprint, metres.
    normal_radius : int
        Half-size of the pixel window for normals (2 -> 5x5).
    height_quantile : float
        Quantile of the point heights taken as the box height.
    fold_yaw : bool
        Feature 3 is the box yaw folded modulo pi/2 into (-pi/4, pi/4] (default), or the
        length axis's yaw in (-pi/2, pi/2] (``Percept.box_yaw``); see
        :mod:`keyframe_lfd.perception.features` for why.
    min_visible_fraction : float
        Below this visible fraction (:mod:`keyframe_lfd.perception.occlusion`) the features
        that depend on how much of the object is seen are hidden (``Percept.hidden``).
    seed : int
        RANSAC seed (the pipeline is deterministic for a given seed).
    compiled : bool
        Run the table plane's scores and sums, the colour test, the candidates' points, the
        components, the box's hull, the normals and the VFH's pair features in the compiled
        kernel (:mod:`~keyframe_lfd.perception._kernel`: the numpy stages' numbers, faster)
        when it can be built; False: the numpy stages, the reference implementation.
    """

    hue_tol: float = 0.06
    sat_min: float = 0.2
    val_min: float = 0.08
    table_tol: float = 0.01
    plane_threshold: float = 0.005
    plane_iterations: int = 128
    max_tilt_deg: float = 30.0
    max_neighbor_dist: float = 0.03
    min_points: int = 30
    extent_range: tuple[float, float] = (0.02, 0.6)
    normal_radius: int = 2
    height_quantile: float = 0.99
    fold_yaw: bool = True
    min_visible_fraction: float = 0.8
    seed: int = 0
    compiled: bool = True


def _readonly(a: NDArray) -> NDArray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Percept:
    """What :func:`perceive` saw in one frame. Arrays are read-only.

    Attributes
    ----------
    points : array, shape (N, 3)
        Segment points, robot frame, row-major pixel order of ``mask``.
    colors : array, shape (N, 3)
        Their colours in [0, 1].
    normals : array, shape (N, 3)
        Their unit normals (towards the camera); NaN where undefined.
    mask : array, shape (H, W), bool
        Pixels of the segment.
    box_center : array, shape (3,)
        Bounding-box centre, robot frame.
    box_yaw : float
        Yaw of the box's length axis, radians in (-pi/2, pi/2].
    box_size : array, shape (3,)
        Length >= width, height.
    box_axes : array, shape (3, 3)
        Box rotation (columns: length axis, width axis, table normal).
    plane_normal : array, shape (3,)
        Table normal (up).
    plane_offset : float
        Table plane ``plane_normal . p + plane_offset = 0``.
    features : array, shape (71,)
        The goal keyframe (order: see :mod:`keyframe_lfd.perception`).
    K : array, shape (3, 3)
        Intrinsics of the frame (for drawing).
    T_cam : array, shape (4, 4)
        Camera-to-robot transform of the frame (for drawing).
    visible_fraction : float
        The share of the object's expected image region that the robot (``exclude_mask``)
        leaves uncovered: 1 without a mask (see :mod:`keyframe_lfd.perception.occlusion`).
    hidden : array of bool, shape (71,)
        The features the robot's occlusion makes untrustworthy (all but the colour statistics,
        when ``visible_fraction < min_visible_fraction``); none without a mask.
    """

    points: NDArray[np.float64]
    colors: NDArray[np.float64]
    normals: NDArray[np.float64]
    mask: NDArray[np.bool_]
    box_center: NDArray[np.float64]
    box_yaw: float
    box_size: NDArray[np.float64]
    box_axes: NDArray[np.float64]
    plane_normal: NDArray[np.float64]
    plane_offset: float
    features: NDArray[np.float64]
    K: NDArray[np.float64] = field(repr=False)
    T_cam: NDArray[np.float64] = field(repr=False)
    visible_fraction: float = 1.0
    hidden: NDArray[np.bool_] = field(
        default_factory=lambda: np.zeros(N_FEATURES, dtype=bool), repr=False
    )

    @property
    def n_points(self) -> int:
        """Number of segment points N."""
        return int(self.points.shape[0])

    @property
    def vfh(self) -> NDArray[np.float64]:
        """The 45 VFH bins, shape (45,): f1, f2, f3 histograms of 15 bins."""
        return self.features[N_GENERIC:]

    @property
    def box_corners(self) -> NDArray[np.float64]:
        """Box corners, shape (8, 3): bottom face then top face."""
        return Box(self.box_center, self.box_yaw, self.box_size, self.box_axes).corners()

    @property
    def box(self) -> Box:
        """The fitted box."""
        return Box(self.box_center, self.box_yaw, self.box_size, self.box_axes)

    @property
    def pose(self) -> NDArray[np.float64]:
        """Object pose ``[x, y, z, qw, qx, qy, qz]``, shape (7,): box centre and rotation
        (``w >= 0``)."""
        quat = Rotation.from_matrix(self.box_axes).as_quat(canonical=True, scalar_first=True)
        return np.concatenate([self.box_center, quat])


def _grid_pixels(
    valid: NDArray[np.bool_], target: int = 20000
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Rows and columns of the valid pixels of a regular sub-grid of about ``target`` pixels."""
    step = max(1, int(np.ceil(np.sqrt(valid.size / target))))
    r, c = np.nonzero(valid[::step, ::step])
    if r.size < 3:
        return np.nonzero(valid)
    return r * step, c * step


def make_config(config: PerceptionConfig | None = None, **overrides: object) -> PerceptionConfig:
    """A :class:`PerceptionConfig` with ``overrides`` applied; unknown names raise ValueError."""
    cfg = PerceptionConfig() if config is None else config
    if not overrides:
        return cfg
    names = {f.name for f in dataclasses.fields(PerceptionConfig)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"perceive: unknown option(s) {unknown}; expected some of {sorted(names)}")
    return dataclasses.replace(cfg, **overrides)  # type: ignore[arg-type]


def perceive(
    rgb: ArrayLike,
    depth: ArrayLike,
    K: ArrayLike,
    T_cam: ArrayLike,
    target_rgb: ArrayLike,
    config: PerceptionConfig | None = None,
    *,
    exclude_mask: ArrayLike | None = None,
    reference: Box | None = None,
    **overrides: object,
) -> Percept:
    """Segment the target object in one overhead RGB-D frame and compute its goal keyframe.

    Uses pixels and depth only. Colour rule (see :mod:`keyframe_lfd.perception.segment`): a
    pixel matches when its HSV saturation >= ``sat_min`` (0.2), value >= ``val_min`` (0.08) and
    its hue is within ``hue_tol`` (0.06 turn ~ 22 deg) of the target's hue -- invariant to the
    brightness changes of shading. Matching pixels more than ``table_tol`` (1 cm) above the
    RANSAC table plane are grouped into connected components (4-neighbours closer than
    ``max_neighbor_dist``, 3 cm, in 3-D); the largest component with >= ``min_points`` pixels
    and a footprint diagonal within ``extent_range`` is the target.

    Parameters
    ----------
    rgb : array, shape (H, W, 3)
        ``uint8`` colour image (floats in [0, 1] are accepted too).
    depth : array, shape (H, W)
        Metres along the optical axis; 0, negative, NaN or inf = no return.
    K : array, shape (3, 3)
        Pinhole intrinsics ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.
    T_cam : array, shape (4, 4)
        Camera-to-robot transform, OpenCV camera axes (x right, y down, z forward).
    target_rgb : array, shape (3,)
        Nominal colour of the target in [0, 1].
    config : PerceptionConfig, optional
        Thresholds; defaults as documented in :class:`PerceptionConfig`.
    exclude_mask : array of bool, shape (H, W), optional
        Pixels that show the robot (its self-filter): dropped before the table plane is fitted
        and the object segmented, and used to tell how much of the object they hide
        (``Percept.visible_fraction``, ``Percept.hidden``).
    reference : Box, optional
        Where the object is expected: its box as seen with the robot out of the way (the
        trial's first frame). Without it the box fitted in this frame is used, which cannot
        know what is hidden beyond it.
    **overrides
        Any :class:`PerceptionConfig` field, e.g. ``hue_tol=0.04``.

    Returns
    -------
    Percept

    Raises
    ------
    ValueError
        Bad input (names the argument: shapes, dtypes, non-finite K/T_cam, mismatched image
        sizes, all-invalid depth, grey target colour, an ``exclude_mask`` of the wrong shape or
        dtype), no table plane, or no plausible object of the target colour.
    """
    return run_pipeline(
        rgb,
        depth,
        K,
        T_cam,
        target_rgb,
        make_config(config, **overrides),
        exclude_mask=exclude_mask,
        reference=reference,
    )


class _Laps:
    """Stage stopwatch: ``lap(name)`` books the time since the previous lap (ms) under name."""

    def __init__(self, out: dict[str, float] | None) -> None:
        self.out = out
        self.t = time.perf_counter()

    def lap(self, name: str) -> None:
        if self.out is not None:
            now = time.perf_counter()
            self.out[name] = self.out.get(name, 0.0) + (now - self.t) * 1e3
            self.t = now


def run_pipeline(
    rgb: ArrayLike,
    depth: ArrayLike,
    K: ArrayLike,
    T_cam: ArrayLike,
    target_rgb: ArrayLike,
    cfg: PerceptionConfig,
    timings: dict[str, float] | None = None,
    exclude_mask: ArrayLike | None = None,
    reference: Box | None = None,
) -> Percept:
    """:func:`perceive` with an explicit config; fills ``timings`` (ms per stage) if given."""
    laps = _Laps(timings)
    rgb_f = check_rgb(rgb)
    depth_f, valid = check_depth_valid(depth, rgb_f.shape[:2])
    robot = None if exclude_mask is None else check_mask(exclude_mask, rgb_f.shape[:2])
    K_f = check_intrinsics(K)
    T_f = check_extrinsics(T_cam)
    target = check_target_rgb(target_rgb)
    viewpoint = T_f[:3, 3]
    laps.lap("checks")

    valid = _valid_pixels(depth_f, robot, valid)
    rays = camera_rays(K_f, T_f, valid.shape)
    table_pts = _table_points(depth_f, valid, rays, K_f, T_f)
    laps.lap("back_project")
    plane = fit_plane(
        table_pts,
        viewpoint,
        threshold=cfg.plane_threshold,
        n_iter=cfg.plane_iterations,
        n_sample=1000,
        up=None,
        max_tilt=np.deg2rad(cfg.max_tilt_deg),
        seed=cfg.seed,
        compiled=cfg.compiled,
    )  # fit_table_plane of the columns
    laps.lap("table_plane")
    flat, key, xyz, (table_rgb, table_hue) = _candidates(
        rgb_f, depth_f, rays, viewpoint, target, valid, plane, cfg
    )
    laps.lap("colour_match")
    labels, n = grid_components(flat, valid.shape[1], xyz, cfg.max_neighbor_dist, cfg.compiled)
    laps.lap("components")
    segment = select_component(
        labels, n, xyz, plane, min_points=cfg.min_points, extent_range=cfg.extent_range
    )
    if n > 1:
        chosen = labels == segment.label
        flat, key, xyz = flat[chosen], key[chosen], tuple(c[chosen] for c in xyz)
    points = np.empty((flat.size, 3), dtype=np.float64)  # row-major pixel order
    for i, c in enumerate(xyz):
        points[:, i] = c
    mask = np.zeros(valid.shape, dtype=bool)
    mask.ravel()[flat] = True
    colors = table_rgb[key]  # rgb_f's colours of the pixels, in [0, 1]
    laps.lap("select")
    z = depth_f.ravel()[flat].astype(np.float64)
    pixel_size = float(np.median(z)) / float(np.sqrt(K_f[0, 0] * K_f[1, 1]))
    box = fit_box(
        points,
        plane,
        pixel_size=pixel_size,
        height_quantile=cfg.height_quantile,
        compiled=cfg.compiled,
    )
    laps.lap("box_fit")
    centroid = mean_rows(points)
    normals, _ = normals_of(
        points, mask, viewpoint, cfg.normal_radius, centroid, flat, cfg.compiled
    )
    laps.lap("normals")
    target_hue = target_hue_saturation(target)[0]
    means = np.concatenate([centroid, mean_rows(colors)])
    angle = 2.0 * np.pi * table_hue  # once per colour
    trig = np.cos(angle)[key], np.sin(angle)[key]
    generic = generic_of(points, colors, box, target_hue, cfg.fold_yaw, trig, means)
    laps.lap("generic_26")
    hist = vfh_of(points, normals, N_BINS, centroid, cfg.compiled)
    laps.lap("vfh_45")
    features = np.concatenate([generic, hist])
    if not np.all(np.isfinite(features)):  # pragma: no cover - guarded by construction
        raise ValueError("perceive: internal error, non-finite features")
    visible, hidden = _occlusion(robot, reference, box, K_f, T_f, cfg)
    percept = Percept(
        points=_readonly(points),
        colors=_readonly(colors),
        normals=_readonly(normals),
        mask=_readonly(mask),
        box_center=_readonly(box.center),
        box_yaw=float(box.yaw),
        box_size=_readonly(box.size),
        box_axes=_readonly(box.axes),
        plane_normal=_readonly(plane.normal),
        plane_offset=float(plane.offset),
        features=_readonly(features),
        K=_readonly(K_f),
        T_cam=_readonly(T_f),
        visible_fraction=float(visible),
        hidden=_readonly(hidden),
    )
    laps.lap("result")
    return percept


def _valid_pixels(
    depth: NDArray, robot: NDArray[np.bool_] | None, valid: NDArray[np.bool_] | None = None
) -> NDArray[np.bool_]:
    """The pixels with a depth return (``valid`` if given) that do not show the robot.

    Raises
    ------
    ValueError
        Every pixel with a depth shows the robot.
    """
    if valid is None:
        valid = np.isfinite(depth) & (depth > 0.0)
    if robot is not None:
        valid &= ~robot
        if not valid.any():
            raise ValueError("perceive: every pixel with a depth shows the robot (exclude_mask)")
    return valid


def _table_points(
    depth: NDArray,
    valid: NDArray[np.bool_],
    rays: NDArray[np.float64],
    K: NDArray[np.float64],
    T_cam: NDArray[np.float64],
) -> Columns:
    """Stage 1: the robot-frame points of the valid pixels of :func:`_grid_pixels`'s sub-grid,
    in its order, as contiguous coordinate columns (the sub-grid's rays are kept per camera)."""
    t = T_cam[:3, 3]
    step = max(1, int(np.ceil(np.sqrt(valid.size / 20000))))
    grid = valid[::step, ::step]
    n = int(np.count_nonzero(grid))
    if n < 3:
        pts = back_project_rays(rays, t, depth, valid)
        return tuple(np.ascontiguousarray(pts[:, i]) for i in range(3))  # type: ignore[return-value]
    sub_rays = grid_rays(K, T_cam, valid.shape, step)
    if n == grid.size:  # every pixel of the sub-grid: no gathers
        z = depth[::step, ::step].astype(np.float64).ravel()
        cols = [np.multiply(sub_rays[i].ravel(), z) for i in range(3)]
    else:
        z = depth[::step, ::step][grid].astype(np.float64)
        cols = [np.multiply(sub_rays[i][grid], z) for i in range(3)]
    for i, c in enumerate(cols):
        c += t[i]
    return tuple(cols)  # type: ignore[return-value]


def _candidates(
    rgb: NDArray,
    depth: NDArray,
    rays: NDArray[np.float64],
    t: NDArray[np.float64],
    target: NDArray,
    valid: NDArray[np.bool_],
    plane: Plane,
    cfg: PerceptionConfig,
) -> tuple[NDArray[np.intp], NDArray[np.intp], Columns, tuple[NDArray, NDArray]]:
    """Stage 3's candidates: the flat (row-major) indices, colour keys and robot-frame points
    (by coordinate columns) of the valid pixels of the target's colour more than ``table_tol``
    above the table, in row-major pixel order, and the colour table the keys index
    (:func:`~keyframe_lfd.perception.segment.colour_table`: colours, hues)."""
    compiled = cfg.compiled and _kernel.available()
    flat, key, table_rgb, table_hue = colour_table(
        rgb,
        target,
        hue_tol=cfg.hue_tol,
        sat_min=cfg.sat_min,
        val_min=cfg.val_min,
        where=valid,
        compiled=compiled,
    )
    if compiled and depth.dtype in (np.float32, np.float64):
        flat, key, columns = _kernel.candidates(
            flat, key, depth, rays, t, plane.normal, plane.offset, cfg.table_tol
        )
        return flat, key, columns, (table_rgb, table_hue)
    z = depth.ravel()[flat].astype(np.float64)
    xyz = tuple(rays[i].ravel()[flat] * z + t[i] for i in range(3))
    n = plane.normal
    dist = xyz[0] * n[0]
    dist += xyz[1] * n[1]
    dist += xyz[2] * n[2]
    dist += plane.offset
    above = dist > cfg.table_tol  # on or below the table: removed
    columns = tuple(c[above] for c in xyz)
    return flat[above], key[above], columns, (table_rgb, table_hue)  # type: ignore[return-value]


def _occlusion(
    robot: NDArray[np.bool_] | None,
    reference: Box | None,
    box: Box,
    K: NDArray,
    T_cam: NDArray,
    cfg: PerceptionConfig,
) -> tuple[float, NDArray[np.bool_]]:
    """``Percept.visible_fraction`` and ``Percept.hidden``: how much of the object's region
    (``reference``, else ``box``) the robot leaves visible, and the features it hides when
    less than ``min_visible_fraction`` is; without a robot mask all visible, nothing hidden."""
    visible, hidden = 1.0, np.zeros(N_FEATURES, dtype=bool)
    if robot is not None:
        region = box_region(reference or box, K, T_cam, robot.shape)
        visible = visible_fraction(robot, region)
        if visible < cfg.min_visible_fraction:
            hidden = HIDDEN_WHEN_OCCLUDED.copy()
    return visible, hidden


def goal_keyframe(
    rgb: ArrayLike,
    depth: ArrayLike,
    K: ArrayLike,
    T_cam: ArrayLike,
    target_rgb: ArrayLike,
    config: PerceptionConfig | None = None,
    **overrides: object,
) -> NDArray[np.float64]:
    """The goal keyframe z of one frame, shape (71,): ``perceive(...).features``."""
    return perceive(rgb, depth, K, T_cam, target_rgb, config, **overrides).features
