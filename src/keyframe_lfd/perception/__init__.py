"""Perception: one overhead RGB-D frame -> the target object's 71-D goal keyframe.

Pixels and depth only (no simulator knowledge): back-projection to an organised cloud, RANSAC
table plane, segmentation of the target by its known colour (connected components of matching
pixels; the paper uses Trevor et al. 2013 instead, see :mod:`.segment`), a rotated bounding box on
the table, 26 generic features and the 45-bin VFH (Rusu et al. 2010, viewpoint component
removed), as in Akgun & Thomaz, Sec. III-A.

Goal keyframe layout, ``features`` of shape (71,)
-------------------------------------------------
======  =================================================================================
0-2     bounding-box centre x, y, z (robot frame, m)
3       bounding-box orientation (rad, (-pi/4, pi/4]: the box yaw folded modulo pi/2)
4-6     cluster centroid x, y, z
7-9     min x, y, z of the segment points
10-12   max x, y, z of the segment points
13-15   mean R, G, B in [0, 1]
16      mean hue (turns, circular mean, in [h_target - 1/2, h_target + 1/2))
17      point count N
18-20   box size: length >= width, height (m)
21      volume (m^3)
22      area = length * width (m^2)
23      aspect ratio = length / width
24      area / volume (1/m)
25      volume / N (m^3)
26-40   VFH f1 histogram (15 bins over [-pi, pi], sums to 1)
41-55   VFH f2 histogram (15 bins over [-1, 1], sums to 1)
56-70   VFH f3 histogram (15 bins over [-1, 1], sums to 1)
======  =================================================================================

Examples
--------
>>> from keyframe_lfd.perception import perceive, goal_keyframe, draw_percept
>>> p = perceive(rgb, depth, K, T_cam, target_rgb=(0.8, 0.15, 0.15))  # doctest: +SKIP
>>> p.box_size, p.box_yaw, p.features.shape  # doctest: +SKIP
"""

from .draw import draw_percept, project_points
from .features import (
    N_GENERIC,
    Box,
    fit_box,
    fold_yaw,
    generic_features,
    min_area_rectangle,
)
from .occlusion import COLOUR_FEATURES, HIDDEN_WHEN_OCCLUDED, box_region, visible_fraction
from .pipeline import N_FEATURES, Percept, PerceptionConfig, goal_keyframe, perceive
from .vfh import N_BINS, pair_features, vfh

__all__ = [
    "COLOUR_FEATURES",
    "HIDDEN_WHEN_OCCLUDED",
    "N_BINS",
    "N_FEATURES",
    "N_GENERIC",
    "Box",
    "box_region",
    "Percept",
    "PerceptionConfig",
    "draw_percept",
    "fit_box",
    "fold_yaw",
    "generic_features",
    "goal_keyframe",
    "min_area_rectangle",
    "pair_features",
    "perceive",
    "project_points",
    "vfh",
    "visible_fraction",
]
