"""Tests of keyframe_lfd.perception on frames ray-cast from known geometry in numpy."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from keyframe_lfd.perception import (
    N_FEATURES,
    Percept,
    draw_percept,
    goal_keyframe,
    pair_features,
    perceive,
    vfh,
)
from keyframe_lfd.perception.features import fit_box, generic_features, min_area_rectangle
from keyframe_lfd.perception.plane import Plane

TABLE_Z = 0.02
TABLE_RGB = (0.50, 0.50, 0.52)
RED = (0.80, 0.15, 0.15)
BLUE = (0.15, 0.30, 0.80)
GREEN = (0.15, 0.70, 0.20)
LIGHT = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])


# --------------------------------------------------------------------------- a tiny ray caster
@dataclass(frozen=True)
class BoxObj:
    xy: tuple[float, float]
    size: tuple[float, float, float]  # length, width, height
    yaw: float
    rgb: tuple[float, float, float]


@dataclass(frozen=True)
class BowlObj:
    """A spherical shell of radius ``radius`` resting on the table, cut at ``rim`` height."""

    xy: tuple[float, float]
    radius: float
    rim: float
    rgb: tuple[float, float, float]


@dataclass(frozen=True)
class Frame:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W)
    K: np.ndarray
    T_cam: np.ndarray
    ids: np.ndarray  # (H, W) int: -1 table/nothing, k = object k
    points: np.ndarray  # (H, W, 3) noise-free hit points
    height: np.ndarray  # (H, W) noise-free height above the table


def make_camera(
    W: int = 320,
    H: int = 240,
    pos: tuple[float, float, float] = (0.03, -0.02, 1.0),
    tilt_deg: float = 6.0,
) -> tuple[np.ndarray, np.ndarray]:
    f = 300.0 * W / 320.0
    K = np.array([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]])
    down = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    a = math.radians(tilt_deg)
    c, s = math.cos(a), math.sin(a)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    T = np.eye(4)
    T[:3, :3] = rx @ down
    T[:3, 3] = pos
    return K, T


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def render(
    objects: list[BoxObj | BowlObj],
    W: int = 320,
    H: int = 240,
    depth_noise: float = 0.001,
    seed: int = 0,
    brightness: float = 1.0,
    camera: tuple[np.ndarray, np.ndarray] | None = None,
) -> Frame:
    K, T = make_camera(W, H) if camera is None else camera
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    d_cam = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T
    d = d_cam @ T[:3, :3].T  # robot-frame ray directions with z_cam = 1, so t = depth
    o = T[:3, 3]
    t_best = np.full((H, W), np.inf)
    n_best = np.zeros((H, W, 3))
    ids = np.full((H, W), -1)
    colour = np.zeros((H, W, 3))
    # table
    t_tab = (TABLE_Z - o[2]) / d[..., 2]
    hit = t_tab > 0
    t_best[hit] = t_tab[hit]
    n_best[hit] = (0.0, 0.0, 1.0)
    colour[hit] = TABLE_RGB
    for k, obj in enumerate(objects):
        if isinstance(obj, BoxObj):
            R = _rz(obj.yaw)
            c = np.array([obj.xy[0], obj.xy[1], TABLE_Z])
            ol = R.T @ (o - c)
            dl = d @ R  # = (R^T d^T)^T
            dl = np.where(np.abs(dl) < 1e-12, 1e-12, dl)
            lo = np.array([-obj.size[0] / 2, -obj.size[1] / 2, 0.0])
            hi = np.array([obj.size[0] / 2, obj.size[1] / 2, obj.size[2]])
            t1 = (lo - ol) / dl
            t2 = (hi - ol) / dl
            tlo = np.minimum(t1, t2)
            thi = np.maximum(t1, t2)
            t_near = tlo.max(axis=-1)
            t_far = thi.min(axis=-1)
            ax = tlo.argmax(axis=-1)
            ok = (t_near <= t_far) & (t_near > 0) & (t_near < t_best)
            nl = np.zeros((H, W, 3))
            np.put_along_axis(nl, ax[..., None], 1.0, axis=-1)
            nl *= -np.sign(np.take_along_axis(dl, ax[..., None], axis=-1))
            nrm = nl @ R.T
            t_best[ok] = t_near[ok]
            n_best[ok] = nrm[ok]
        else:
            c = np.array([obj.xy[0], obj.xy[1], TABLE_Z + obj.radius])
            oc = o - c
            a2 = np.einsum("...i,...i->...", d, d)
            b = 2 * d @ oc
            cc = oc @ oc - obj.radius**2
            disc = b * b - 4 * a2 * cc
            sq = np.sqrt(np.maximum(disc, 0.0))
            ok_any = disc > 0
            chosen = np.full((H, W), np.inf)
            inner = np.zeros((H, W), dtype=bool)
            for sign, is_inner in ((-1.0, False), (1.0, True)):
                t = (-b + sign * sq) / (2 * a2)
                z = o[2] + t * d[..., 2]
                okt = ok_any & (t > 0) & (z <= TABLE_Z + obj.rim) & (t < chosen)
                chosen[okt] = t[okt]
                inner[okt] = is_inner
            ok = np.isfinite(chosen) & (chosen < t_best)
            p = o + chosen[..., None] * d
            nrm = (p - c) / obj.radius
            nrm[inner] *= -1.0
            t_best[ok] = chosen[ok]
            n_best[ok] = nrm[ok]
        ids[ok] = k
        colour[ok] = obj.rgb
    valid = np.isfinite(t_best)
    shade = 0.3 + 0.7 * np.clip(n_best @ LIGHT, 0.0, None)
    img = colour * shade[..., None] * brightness + rng.normal(0.0, 0.01, size=(H, W, 3))
    rgb = np.clip(np.round(img * 255), 0, 255).astype(np.uint8)
    depth = np.where(valid, t_best, 0.0)
    points = o + np.where(valid, t_best, np.nan)[..., None] * d
    if depth_noise > 0:
        depth = np.where(valid, depth + rng.normal(0.0, depth_noise, size=(H, W)), 0.0)
    return Frame(rgb, depth, K, T, ids, points, points[..., 2] - TABLE_Z)


BOX = BoxObj(xy=(0.10, 0.06), size=(0.20, 0.12, 0.08), yaw=math.radians(25.0), rgb=RED)
BOWL = BowlObj(xy=(0.10, 0.06), radius=0.08, rim=0.06, rgb=BLUE)
DISTRACTOR = BoxObj(xy=(-0.15, -0.10), size=(0.08, 0.08, 0.10), yaw=0.3, rgb=GREEN)


@pytest.fixture(scope="module")
def box_frame() -> Frame:
    return render([BOX, DISTRACTOR])


@pytest.fixture(scope="module")
def box_percept(box_frame: Frame) -> Percept:
    f = box_frame
    return perceive(f.rgb, f.depth, f.K, f.T_cam, RED)


@pytest.fixture(scope="module")
def bowl_percept() -> Percept:
    f = render([BOWL, DISTRACTOR], seed=1)
    return perceive(f.rgb, f.depth, f.K, f.T_cam, BLUE)


def _yaw_err(a: float, b: float, period: float) -> float:
    d = (a - b) % period
    return min(d, period - d)


# --------------------------------------------------------------------------- known answers
def test_box_size_yaw_centre(box_percept: Percept) -> None:
    p = box_percept
    np.testing.assert_allclose(p.box_size, BOX.size, atol=0.005)
    assert math.degrees(_yaw_err(p.box_yaw, BOX.yaw, math.pi)) < 3.0
    true_centre = np.array([BOX.xy[0], BOX.xy[1], TABLE_Z + BOX.size[2] / 2])
    np.testing.assert_allclose(p.box_center, true_centre, atol=0.005)
    np.testing.assert_allclose(p.plane_normal, [0, 0, 1], atol=0.01)
    assert abs(-p.plane_offset - TABLE_Z) < 0.002


def test_centroid_matches_visible_surface(box_frame: Frame, box_percept: Percept) -> None:
    visible = (box_frame.ids == 0) & (box_frame.height > 0.01)
    true_centroid = box_frame.points[visible].mean(axis=0)
    np.testing.assert_allclose(box_percept.features[4:7], true_centroid, atol=0.005)


@pytest.mark.parametrize(
    ("yaw_deg", "W", "H"), [(-80.0, 320, 240), (0.0, 320, 240), (60.0, 640, 480), (135.0, 320, 240)]
)
def test_box_yaw_and_size_over_orientations(yaw_deg: float, W: int, H: int) -> None:
    box = BoxObj(xy=(-0.05, 0.08), size=(0.16, 0.09, 0.06), yaw=math.radians(yaw_deg), rgb=RED)
    f = render([box, DISTRACTOR], W=W, H=H, seed=3)
    p = perceive(f.rgb, f.depth, f.K, f.T_cam, RED)
    np.testing.assert_allclose(p.box_size, box.size, atol=0.005)
    assert math.degrees(_yaw_err(p.box_yaw, box.yaw, math.pi)) < 3.0
    assert -math.pi / 2 < p.box_yaw <= math.pi / 2


def test_segment_excludes_table_and_distractor(box_frame: Frame, box_percept: Percept) -> None:
    mask = box_percept.mask
    assert mask.shape == box_frame.depth.shape
    assert not np.any(mask & (box_frame.ids == -1)), "segment contains table pixels"
    assert not np.any(mask & (box_frame.ids == 1)), "segment contains distractor pixels"
    expected = int(((box_frame.ids == 0) & (box_frame.height > 0.01)).sum())
    assert abs(box_percept.n_points - expected) <= 0.03 * expected
    assert box_percept.points.shape == (box_percept.n_points, 3)
    assert box_percept.colors.shape == (box_percept.n_points, 3)
    # every segment point is above the table
    assert np.all(box_percept.points[:, 2] > TABLE_Z + 0.005)


def test_distractor_can_be_the_target(box_frame: Frame) -> None:
    f = box_frame
    p = perceive(f.rgb, f.depth, f.K, f.T_cam, GREEN)
    assert not np.any(p.mask & (f.ids != 1))
    np.testing.assert_allclose(p.box_size, DISTRACTOR.size, atol=0.006)


def test_robust_to_brightness() -> None:
    dark = render([BOX, DISTRACTOR], brightness=0.45)
    p = perceive(dark.rgb, dark.depth, dark.K, dark.T_cam, RED)
    np.testing.assert_allclose(p.box_size, BOX.size, atol=0.005)
    assert not np.any(p.mask & (dark.ids != 0))


def test_features_layout(box_percept: Percept) -> None:
    p = box_percept
    z = p.features
    assert z.shape == (N_FEATURES,) == (71,)
    assert np.all(np.isfinite(z))
    np.testing.assert_allclose(z[0:3], p.box_center)
    assert -math.pi / 4 < z[3] <= math.pi / 4
    assert math.degrees(_yaw_err(z[3], p.box_yaw, math.pi / 2)) < 1e-9
    np.testing.assert_allclose(z[4:7], p.points.mean(axis=0))
    np.testing.assert_allclose(z[7:10], p.points.min(axis=0))
    np.testing.assert_allclose(z[10:13], p.points.max(axis=0))
    np.testing.assert_allclose(z[13:16], p.colors.mean(axis=0))
    assert abs(z[16]) < 0.03  # red: mean hue near 0, written around the target hue (no wrap)
    assert z[17] == p.n_points
    np.testing.assert_allclose(z[18:21], p.box_size)
    length, width, height = p.box_size
    np.testing.assert_allclose(
        z[21:26],
        [
            length * width * height,
            length * width,
            length / width,
            1.0 / height,
            length * width * height / p.n_points,
        ],
    )
    assert length >= width


def test_orientation_feature_is_continuous_across_the_long_axis_wrap() -> None:
    # a box whose long side lies along robot y: yaw +-90 deg; the length-axis yaw jumps by pi
    # between +88 and -88 deg but the folded orientation feature stays near 0
    feats, yaws = [], []
    for deg in (88.0, 92.0):
        box = BoxObj(xy=(0.05, 0.05), size=(0.165, 0.108, 0.10), yaw=math.radians(deg), rgb=RED)
        f = render([box], seed=4)
        p = perceive(f.rgb, f.depth, f.K, f.T_cam, RED)
        feats.append(p.features[3])
        yaws.append(p.box_yaw)
    assert abs(yaws[0] - yaws[1]) > math.radians(170)
    assert abs(feats[0] - feats[1]) < math.radians(6)
    unfolded = perceive(f.rgb, f.depth, f.K, f.T_cam, RED, fold_yaw=False)
    assert unfolded.features[3] == unfolded.box_yaw


def test_goal_keyframe_is_features(box_frame: Frame, box_percept: Percept) -> None:
    f = box_frame
    z = goal_keyframe(f.rgb, f.depth, f.K, f.T_cam, RED)
    np.testing.assert_array_equal(z, box_percept.features)  # deterministic, bit for bit


def test_percept_is_frozen(box_percept: Percept) -> None:
    with pytest.raises(AttributeError):
        box_percept.box_yaw = 0.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        box_percept.features[0] = 1.0
    pose = box_percept.pose
    assert pose.shape == (7,)
    assert abs(np.linalg.norm(pose[3:]) - 1.0) < 1e-12
    # the quaternion is a rotation about z by the yaw
    assert abs(abs(2 * math.atan2(pose[6], pose[3])) - abs(box_percept.box_yaw)) < 1e-9


def test_float_rgb_and_float32_depth_give_the_same_result(
    box_frame: Frame, box_percept: Percept
) -> None:
    f = box_frame
    p = perceive(f.rgb / 255.0, f.depth.astype(np.float32), f.K, f.T_cam, RED)
    np.testing.assert_array_equal(p.mask, box_percept.mask)
    np.testing.assert_allclose(p.features, box_percept.features, rtol=1e-5, atol=1e-6)


def test_invalid_depth_pixels_dropped() -> None:
    f = render([BOX, DISTRACTOR])
    depth = f.depth.copy()
    rng = np.random.default_rng(5)
    holes = rng.random(depth.shape) < 0.05
    depth[holes] = np.nan
    depth[rng.random(depth.shape) < 0.02] = 0.0
    p = perceive(f.rgb, depth, f.K, f.T_cam, RED)
    assert not np.any(p.mask & holes)
    assert np.all(np.isfinite(p.points)) and np.all(np.isfinite(p.features))
    np.testing.assert_allclose(p.box_size, BOX.size, atol=0.006)


def test_open_lid_changes_the_goal_keyframe(box_percept: Percept) -> None:
    # a hinged lid standing open along one long edge: same colour, touching the box
    yaw = BOX.yaw
    edge = np.array(BOX.xy) + (BOX.size[1] / 2 + 0.004) * np.array([-math.sin(yaw), math.cos(yaw)])
    lid = BoxObj(
        xy=tuple(edge), size=(BOX.size[0], 0.008, BOX.size[2] + BOX.size[1]), yaw=yaw, rgb=RED
    )
    f = render([BOX, lid, DISTRACTOR])
    p = perceive(f.rgb, f.depth, f.K, f.T_cam, RED)
    assert np.any(p.mask & (f.ids == 1)), "the open lid belongs to the box's segment"
    assert p.box_size[2] == pytest.approx(BOX.size[2] + BOX.size[1], abs=0.006)
    assert p.box_size[2] > box_percept.box_size[2] + 0.1


def test_normals_of_a_tilted_plane() -> None:
    from keyframe_lfd.perception.cloud import back_project, estimate_normals

    K, T = make_camera()
    n_true = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    H, W = 240, 320
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    d = (np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T) @ T[:3, :3].T
    o = T[:3, 3]
    t = (0.1 - o @ n_true) / (d @ n_true)  # plane n . p = 0.1, depth = t (z_cam = 1)
    xyz, valid = back_project(t, K, T)
    mask = np.zeros((H, W), dtype=bool)
    mask[50:150, 60:200] = True
    normals, ok = estimate_normals(xyz[mask], mask, o)
    assert ok.all()
    np.testing.assert_allclose(normals, np.tile(n_true, (ok.size, 1)), atol=1e-9)


# --------------------------------------------------------------------------- VFH
def test_vfh_histograms_sum_to_one(box_percept: Percept, bowl_percept: Percept) -> None:
    for p in (box_percept, bowl_percept):
        h = p.vfh.reshape(3, 15)
        np.testing.assert_allclose(h.sum(axis=1), 1.0, atol=1e-12)
        assert np.all(h >= 0)


def test_vfh_translation_invariant(box_percept: Percept) -> None:
    p = box_percept
    h0 = vfh(p.points, p.normals)
    h1 = vfh(p.points + np.array([0.3, -0.2, 0.1]), p.normals)
    np.testing.assert_allclose(h1, h0, atol=1e-12)


def test_vfh_differs_box_vs_bowl(box_percept: Percept, bowl_percept: Percept) -> None:
    # a small shift of the object on the table changes the histogram far less than the shape
    moved = BoxObj(xy=(BOX.xy[0] + 0.03, BOX.xy[1] - 0.02), size=BOX.size, yaw=BOX.yaw, rgb=RED)
    f = render([moved, DISTRACTOR], seed=2)
    p_moved = perceive(f.rgb, f.depth, f.K, f.T_cam, RED)
    d_shift = np.abs(p_moved.vfh - box_percept.vfh).sum()
    d_shape = np.abs(bowl_percept.vfh - box_percept.vfh).sum()
    assert d_shape > 0.5
    assert d_shape > 2.0 * d_shift


def _pcl_pair_features_loop(p1, n1, p2, n2):  # noqa: ANN001, ANN202 - plain reference code
    """PCL's computePairFeatures, written out for one pair with Python floats."""
    dp = [p2[i] - p1[i] for i in range(3)]
    f4 = math.sqrt(sum(x * x for x in dp))
    if f4 == 0.0:
        return None
    a1 = sum(n1[i] * dp[i] for i in range(3)) / f4
    a2 = sum(n2[i] * dp[i] for i in range(3)) / f4
    if math.acos(min(abs(a1), 1.0)) > math.acos(min(abs(a2), 1.0)):
        u, other, dp, f3 = list(n2), list(n1), [-x for x in dp], -a2
    else:
        u, other, f3 = list(n1), list(n2), a1

    def cross(a, b):  # noqa: ANN001, ANN202
        return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]

    v = cross(dp, u)
    vn = math.sqrt(sum(x * x for x in v))
    if vn == 0.0:
        return None
    v = [x / vn for x in v]
    w = cross(u, v)
    f2 = sum(v[i] * other[i] for i in range(3))
    f1 = math.atan2(sum(w[i] * other[i] for i in range(3)), sum(u[i] * other[i] for i in range(3)))
    return f1, f2, f3, f4


def _vfh_loop(points: np.ndarray, normals: np.ndarray, bins: int = 15) -> np.ndarray:
    """Brute-force VFH (no viewpoint, no distance), PCL definitions, one point at a time."""
    n = len(points)
    c = [sum(points[i][k] for i in range(n)) / n for k in range(3)]
    good = [i for i in range(n) if all(math.isfinite(x) for x in normals[i])]
    nc = [sum(normals[i][k] for i in good) / len(good) for k in range(3)]
    hist = [[0.0] * bins for _ in range(3)]
    count = 0
    for i in good:
        r = _pcl_pair_features_loop(c, nc, list(points[i]), list(normals[i]))
        if r is None:
            continue
        count += 1
        f1, f2, f3, _ = r
        for k, (val, lo, hi) in enumerate(((f1, -math.pi, math.pi), (f2, -1, 1), (f3, -1, 1))):
            b = int(math.floor(bins * (val - lo) / (hi - lo)))
            hist[k][min(max(b, 0), bins - 1)] += 1.0
    return np.array([x / count for row in hist for x in row])


def test_vfh_matches_bruteforce_on_segment(box_percept: Percept, bowl_percept: Percept) -> None:
    for p in (box_percept, bowl_percept):
        np.testing.assert_allclose(p.vfh, _vfh_loop(p.points, p.normals), atol=1e-12)


def test_vfh_matches_bruteforce_random() -> None:
    rng = np.random.default_rng(7)
    pts = rng.normal(size=(300, 3))
    nrm = rng.normal(size=(300, 3)) + np.array([0.0, 0.0, 1.5])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm[5] = np.nan  # an undefined normal is left out
    np.testing.assert_allclose(vfh(pts, nrm), _vfh_loop(pts, nrm), atol=1e-12)
    # and the vectorised pair features agree pair by pair
    c = pts.mean(axis=0)
    nc = np.nanmean(nrm, axis=0)
    f1, f2, f3, f4, ok = pair_features(c, nc, pts[:20], nrm[:20])
    for i in range(20):
        r = _pcl_pair_features_loop(list(c), list(nc), list(pts[i]), list(nrm[i]))
        if r is None or not ok[i]:
            continue
        np.testing.assert_allclose([f1[i], f2[i], f3[i], f4[i]], r, atol=1e-12)


def test_pair_features_known_values() -> None:
    # point straight "ahead" of p1 along n1, with n2 = n1: no rotation, f1 = 0, f3 = 1
    f1, f2, f3, f4, ok = pair_features(
        np.zeros(3),
        np.array([0.0, 0.0, 1.0]),
        np.array([1.0, 0.0, 1.0]),
        np.array([0.0, 0.0, 1.0]),
    )
    assert ok[0]
    np.testing.assert_allclose([f1[0], f2[0], f4[0]], [0.0, 0.0, math.sqrt(2)], atol=1e-12)
    assert abs(f3[0]) == pytest.approx(1 / math.sqrt(2))
    # coincident points are skipped, as in PCL
    *_, ok = pair_features(np.zeros(3), np.array([0, 0, 1.0]), np.zeros(3), np.array([0, 0, 1.0]))
    assert not ok[0]


def test_pair_features_do_not_depend_on_pair_order() -> None:
    # computePairFeatures orders the pair itself (the swap rule), so PCL's VFH order
    # (centroid first) and the reverse give the same features
    rng = np.random.default_rng(3)
    p1, p2 = rng.normal(size=(2, 200, 3))
    n1, n2 = rng.normal(size=(2, 200, 3))
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
    forward = pair_features(p1, n1, p2, n2)
    backward = pair_features(p2, n2, p1, n1)
    for a, b in zip(forward, backward, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)


def test_vfh_bins_cosines_over_minus_one_to_one() -> None:
    # Two points either side of the centroid along d = (sin t, 0, cos t), both normals +z:
    # no swap (equal angles), u = +z, so f1 = 0, f2 = 0 and f3 = +-cos t. With cos t = 0.95,
    # f3 falls in bins floor(15 * 1.95 / 2) = 14 and floor(15 * 0.05 / 2) = 0 over [-1, 1]
    # (PCL 1.13's VFHEstimation formula, floor(15 (f + pi) / (2 pi)), would give 9 and 5).
    cos_t = 0.95
    d = np.array([math.sqrt(1 - cos_t**2), 0.0, cos_t])
    c = np.array([0.3, -0.1, 0.2])
    pts = np.stack([c + 0.05 * d, c - 0.05 * d])
    nrm = np.tile([0.0, 0.0, 1.0], (2, 1))
    f1, f2, f3, _, ok = pair_features(c, nrm[0], pts, nrm)
    assert ok.all()
    np.testing.assert_allclose(f1, 0.0, atol=1e-12)
    np.testing.assert_allclose(f2, 0.0, atol=1e-12)
    np.testing.assert_allclose(f3, [cos_t, -cos_t], atol=1e-12)
    h = vfh(pts, nrm).reshape(3, 15)
    expected = np.zeros((3, 15))
    expected[0, 7] = expected[1, 7] = 1.0  # f1 = 0 and f2 = 0: the middle bins
    expected[2, [0, 14]] = 0.5
    np.testing.assert_allclose(h, expected, atol=1e-12)


def test_vfh_degenerate_is_uniform() -> None:
    u = np.full(45, 1 / 15)
    np.testing.assert_allclose(vfh(np.zeros((0, 3)), np.zeros((0, 3))), u)
    np.testing.assert_allclose(vfh(np.ones((1, 3)), np.array([[0, 0, 1.0]])), u)
    np.testing.assert_allclose(vfh(np.ones((3, 3)), np.full((3, 3), np.nan)), u)


# --------------------------------------------------------------------------- degenerate segments
def test_flat_segment_features_finite() -> None:
    plane = Plane(normal=np.array([0.0, 0.0, 1.0]), offset=0.0, inlier_fraction=1.0)
    pts = np.column_stack([np.linspace(0, 0.1, 5), np.zeros(5), np.zeros(5)])  # collinear, h=0
    box = fit_box(pts, plane)
    assert box.size[1] == 0.0 and box.size[2] == 0.0
    f = generic_features(pts, np.tile([[0.8, 0.1, 0.1]], (5, 1)), box, 0.0)
    assert np.all(np.isfinite(f))
    single = fit_box(pts[:1], plane, pixel_size=0.003)
    np.testing.assert_allclose(single.size, [0.003, 0.003, 0.0])
    f = generic_features(pts[:1], np.array([[0.8, 0.1, 0.1]]), single, 0.0)
    assert np.all(np.isfinite(f))


def test_min_area_rectangle_known() -> None:
    rng = np.random.default_rng(0)
    a = math.radians(-70)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    uv = (rng.uniform(-1, 1, size=(500, 2)) * [0.3, 0.1]) @ R.T + [1.0, 2.0]
    corners = np.array([[0.3, 0.1], [-0.3, 0.1], [-0.3, -0.1], [0.3, -0.1]]) @ R.T + [1.0, 2.0]
    centre, size, angle = min_area_rectangle(np.vstack([uv, corners]))
    np.testing.assert_allclose(centre, [1.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(size, [0.6, 0.2], atol=1e-9)
    assert abs(angle - a) < 1e-9


def test_thin_segment_features_finite() -> None:
    sheet = BoxObj(xy=(0.0, 0.05), size=(0.10, 0.06, 0.012), yaw=0.2, rgb=RED)
    f = render([sheet], depth_noise=0.0)
    p = perceive(f.rgb, f.depth, f.K, f.T_cam, RED)
    assert np.all(np.isfinite(p.features))


# --------------------------------------------------------------------------- bad input
def test_bad_inputs_name_the_problem(box_frame: Frame) -> None:
    f = box_frame
    with pytest.raises(ValueError, match="image sizes differ"):
        perceive(f.rgb[:-1], f.depth, f.K, f.T_cam, RED)
    with pytest.raises(ValueError, match="all-invalid depth"):
        perceive(f.rgb, np.zeros_like(f.depth), f.K, f.T_cam, RED)
    with pytest.raises(ValueError, match="all-invalid depth"):
        perceive(f.rgb, np.full_like(f.depth, np.nan), f.K, f.T_cam, RED)
    with pytest.raises(ValueError, match="no object of the target colour"):
        perceive(f.rgb, f.depth, f.K, f.T_cam, (0.9, 0.9, 0.1))  # yellow: not in the scene
    with pytest.raises(ValueError, match="K: expected shape"):
        perceive(f.rgb, f.depth, f.K[:2], f.T_cam, RED)
    with pytest.raises(ValueError, match="T_cam"):
        perceive(f.rgb, f.depth, f.K, 2 * f.T_cam, RED)
    with pytest.raises(ValueError, match="target_rgb"):
        perceive(f.rgb, f.depth, f.K, f.T_cam, (200, 30, 30))
    with pytest.raises(ValueError, match="target_rgb.*saturation"):
        perceive(f.rgb, f.depth, f.K, f.T_cam, (0.5, 0.5, 0.5))
    with pytest.raises(ValueError, match="rgb: expected shape"):
        perceive(f.rgb[..., 0], f.depth, f.K, f.T_cam, RED)
    with pytest.raises(ValueError, match="rgb: expected dtype"):
        perceive(f.rgb.astype(np.int32), f.depth, f.K, f.T_cam, RED)
    with pytest.raises(ValueError, match="depth: expected floating-point metres"):
        perceive(f.rgb, (f.depth * 1000).astype(np.uint16), f.K, f.T_cam, RED)
    with pytest.raises(ValueError, match="depth: expected shape"):
        perceive(f.rgb, f.depth[..., None], f.K, f.T_cam, RED)
    with pytest.raises(ValueError, match="unknown option"):
        perceive(f.rgb, f.depth, f.K, f.T_cam, RED, hue_tolerance=0.1)


def test_implausible_segment_is_rejected(box_frame: Frame) -> None:
    f = box_frame
    with pytest.raises(ValueError, match="no plausible object"):
        perceive(f.rgb, f.depth, f.K, f.T_cam, RED, extent_range=(0.5, 1.0))


def test_options_override(box_frame: Frame, box_percept: Percept) -> None:
    import colorsys

    f = box_frame
    strict = perceive(f.rgb, f.depth, f.K, f.T_cam, RED, hue_tol=0.006)
    # hue distance of every pixel to the target's, by colorsys (not the pipeline's own HSV)
    target_hue = colorsys.rgb_to_hsv(*RED)[0]
    hue = np.vectorize(lambda r, g, b: colorsys.rgb_to_hsv(r, g, b)[0])(*np.moveaxis(f.rgb, -1, 0))
    dist = np.abs(hue - target_hue)
    dist = np.minimum(dist, 1.0 - dist)
    assert not (strict.mask & ~box_percept.mask).any()  # a subset of the default segment
    assert dist[strict.mask].max() <= 0.006 + 1e-9
    wide = box_percept.mask & (dist > 0.0061)  # pixels the default keeps and 0.006 must drop
    assert wide.sum() > 200 and not (strict.mask & wide).any()
    assert strict.n_points <= box_percept.n_points - wide.sum()
    # another option: a table tolerance above the box's height leaves nothing to segment
    with pytest.raises(ValueError, match="no object of the target colour"):
        perceive(f.rgb, f.depth, f.K, f.T_cam, RED, table_tol=BOX.size[2] + 0.01)


# --------------------------------------------------------------------------- drawing
def test_draw_percept(box_frame: Frame, box_percept: Percept) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    out = draw_percept(box_frame.rgb, box_percept, ax=ax)
    assert out is ax
    assert len(ax.lines) >= 12  # the box's 12 edges (plus the yaw arrow)
    plt.close(fig)


# ------------------------------------------------------------------- the robot's self-filter
from keyframe_lfd.perception import HIDDEN_WHEN_OCCLUDED, box_region, visible_fraction  # noqa: E402

GREY = (0.85, 0.85, 0.83)  # the arm's colour: unsaturated
ARM = BoxObj(xy=(0.10, 0.06), size=(0.06, 0.16, 0.05), yaw=0.3, rgb=GREY)


def _lifted(obj: BoxObj, dz: float) -> BoxObj:
    """A box floating ``dz`` above the table: the ray caster puts boxes on the table, so the
    arm is drawn with its height extended from the table up (it hides what is beneath)."""
    return BoxObj(obj.xy, (obj.size[0], obj.size[1], obj.size[2] + dz), obj.yaw, obj.rgb)


def test_box_region_is_the_projected_hull(box_frame: Frame, box_percept: Percept) -> None:
    from matplotlib.path import Path as MplPath
    from scipy.spatial import ConvexHull

    f = box_frame
    region = box_region(box_percept.box, f.K, f.T_cam, f.rgb.shape[:2])
    # independently: project the corners, hull them, test every pixel centre
    R, t = f.T_cam[:3, :3], f.T_cam[:3, 3]
    cam = (box_percept.box_corners - t) @ R
    uv = (cam @ f.K.T)[:, :2] / cam[:, 2:3]
    hull = MplPath(uv[ConvexHull(uv).vertices])
    H, W = region.shape
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    expected = hull.contains_points(np.c_[u.ravel(), v.ravel()]).reshape(H, W)
    assert (region != expected).sum() <= 0.01 * expected.sum()  # pixels on the hull's edges
    # the object's pixels lie in its box's image
    obj = f.ids == 0
    assert (obj & region).sum() >= 0.98 * obj.sum()


def test_visible_fraction_and_hidden_features(box_percept: Percept) -> None:
    f = render([BOX, _lifted(ARM, 0.06)], seed=2)
    robot = f.ids == 1
    p = perceive(f.rgb, f.depth, f.K, f.T_cam, RED, exclude_mask=robot, reference=box_percept.box)
    region = box_region(box_percept.box, f.K, f.T_cam, robot.shape)
    assert p.visible_fraction == pytest.approx(1 - (robot & region).sum() / region.sum())
    assert p.visible_fraction < 0.8
    assert np.array_equal(p.hidden, HIDDEN_WHEN_OCCLUDED)
    assert not p.hidden[13:17].any() and p.hidden[:13].all() and p.hidden[17:].all()
    # the same arm off to the side hides nothing
    aside = BoxObj((-0.2, 0.2), ARM.size, ARM.yaw, GREY)
    g = render([BOX, _lifted(aside, 0.06)], seed=2)
    q = perceive(
        g.rgb, g.depth, g.K, g.T_cam, RED, exclude_mask=g.ids == 1, reference=box_percept.box
    )
    assert q.visible_fraction == 1.0 and not q.hidden.any()
    # without a mask: nothing is known to be hidden
    assert perceive(f.rgb, f.depth, f.K, f.T_cam, RED).visible_fraction == 1.0
    assert visible_fraction(np.zeros((2, 2), bool), np.zeros((2, 2), bool)) == 1.0


def test_robot_pixels_never_join_the_segment() -> None:
    red_arm = BoxObj((0.10, 0.06), (0.05, 0.05, 0.14), 0.0, RED)  # red like the target
    f = render([BOX, red_arm], seed=3)
    robot = f.ids == 1
    p = perceive(f.rgb, f.depth, f.K, f.T_cam, RED, exclude_mask=robot)
    assert not (p.mask & robot).any()
    assert p.mask.sum() <= (f.ids == 0).sum()


@pytest.mark.parametrize(
    "mask, match",
    [
        (np.zeros((240, 320), dtype=np.uint8), "exclude_mask: expected a boolean mask"),
        (np.zeros((240, 321), dtype=bool), r"exclude_mask: expected shape \(240, 320\)"),
    ],
)
def test_exclude_mask_is_checked(box_frame: Frame, mask: np.ndarray, match: str) -> None:
    f = box_frame
    with pytest.raises(ValueError, match=match):
        perceive(f.rgb, f.depth, f.K, f.T_cam, RED, exclude_mask=mask)


# ------------------------------------------------------------------------- property tests
from hypothesis import HealthCheck, event, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

PERCEPTION = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
#: What perceive may answer with a ValueError instead of a Percept, and nothing else.
REFUSALS = ("no table plane", "table plane", "no object of the target colour", "no plausible")
REFUSALS += ("all-invalid depth",)


def check_percept(p: Percept, depth: np.ndarray) -> None:
    """The documented result: 71 finite features, a segment of valid pixels, finite points."""
    event("a percept")
    assert p.features.shape == (N_FEATURES,) and np.all(np.isfinite(p.features))
    assert p.mask.shape == depth.shape and p.n_points == p.mask.sum() >= 30
    assert np.all(np.isfinite(depth[p.mask]) & (depth[p.mask] > 0))
    assert np.all(np.isfinite(p.points)) and p.points.shape == (p.n_points, 3)
    np.testing.assert_allclose(p.vfh.reshape(3, 15).sum(axis=1), 1.0, atol=1e-9)


def refused(exc: ValueError) -> bool:
    event(f"refused: {str(exc).split(':')[0]}")
    return any(r in str(exc) for r in REFUSALS)


@PERCEPTION
@given(
    shape=st.tuples(st.integers(2, 40), st.integers(2, 40)),
    data=st.data(),
    target=st.sampled_from([RED, BLUE, GREEN]),
)
def test_random_frames_give_a_percept_or_a_value_error(shape, data, target):
    rgb = data.draw(hnp.arrays(np.uint8, (*shape, 3)), label="rgb")
    no_return = st.sampled_from([0.0, -1.0, np.nan, np.inf])
    depth = data.draw(
        hnp.arrays(np.float32, shape, elements=st.floats(0.25, 2.0, width=32) | no_return),
        label="depth",
    )
    K, T = make_camera(W=shape[1], H=shape[0])
    try:
        p = perceive(rgb, depth, K, T, target)
    except ValueError as exc:
        assert refused(exc), exc
    else:
        check_percept(p, depth)


@pytest.fixture(scope="module")
def small_box_frame() -> Frame:
    box = BoxObj(xy=(0.0, 0.0), size=(0.20, 0.12, 0.08), yaw=0.4, rgb=RED)
    return render([box, DISTRACTOR], W=160, H=120)


@PERCEPTION
@given(
    patches=st.lists(
        st.tuples(st.integers(0, 119), st.integers(0, 159), st.integers(1, 60), st.integers(1, 60)),
        min_size=1,
        max_size=4,
    ),
    value=st.sampled_from([np.nan, 0.0, -1.0, np.inf]),
)
def test_invalid_depth_patches_are_never_part_of_the_segment(small_box_frame, patches, value):
    f = small_box_frame
    depth = f.depth.copy()
    holes = np.zeros(depth.shape, dtype=bool)
    for r, c, h, w in patches:
        holes[r : r + h, c : c + w] = True
    depth[holes] = value
    try:
        p = perceive(f.rgb, depth, f.K, f.T_cam, RED)
    except ValueError as exc:
        assert refused(exc), exc
        # refused only when the patches left too little of the box (or of the table)
        assert (f.ids == 0)[~holes].sum() < 400 or holes.mean() > 0.5, exc
    else:
        check_percept(p, depth)
        assert not (p.mask & holes).any()
        assert np.all(f.ids[p.mask] == 0)  # still the box, never the table or the distractor


@PERCEPTION
@given(
    hue=st.floats(0.0, 1.0),
    tilt=st.floats(0.0, 20.0),
    seed=st.integers(0, 2**16),
    brightness=st.floats(0.3, 1.5),
)
def test_frames_without_the_object_are_refused(hue, tilt, seed, brightness):
    import colorsys

    camera = make_camera(W=80, H=60, tilt_deg=tilt)
    f = render([], W=80, H=60, seed=seed, brightness=brightness, camera=camera)
    target = colorsys.hsv_to_rgb(hue, 0.8, 0.8)  # saturated: the grey table never matches
    with pytest.raises(ValueError, match="no object of the target colour|no plausible object"):
        perceive(f.rgb, f.depth, f.K, f.T_cam, target)


broken_K = st.one_of(
    st.tuples(st.just("shape"), hnp.array_shapes(max_dims=3, max_side=4)),
    st.tuples(st.just("last row"), st.floats(0.01, 5.0).filter(lambda v: abs(v - 1) > 1e-3)),
    st.tuples(st.just("focal"), st.floats(-300.0, 0.0)),
    st.tuples(st.just("skew row"), st.floats(0.01, 10.0)),
    st.tuples(st.just("nan"), st.integers(0, 8)),
)
broken_T = st.one_of(
    st.tuples(st.just("shape"), hnp.array_shapes(max_dims=3, max_side=5)),
    st.tuples(st.just("scale"), st.floats(0.5, 2.0).filter(lambda v: abs(v - 1) > 1e-3)),
    st.tuples(st.just("reflection"), st.integers(0, 2)),
    st.tuples(st.just("last row"), st.integers(0, 2), st.floats(0.01, 1.0)),
    st.tuples(st.just("nan"), st.integers(0, 15)),
)


@PERCEPTION
@given(bad_K=broken_K, bad_T=broken_T, which=st.sampled_from(["K", "T_cam"]))
def test_a_wrong_K_or_T_cam_is_a_value_error_naming_it(small_box_frame, bad_K, bad_T, which):
    f = small_box_frame
    K, T = f.K.copy(), f.T_cam.copy()
    kind, *arg = bad_K if which == "K" else bad_T
    M = K if which == "K" else T
    if kind == "shape":
        M = np.ones(arg[0]) if arg[0] != M.shape else np.ones((*arg[0], 1))
    elif kind == "nan":
        M.flat[arg[0]] = np.nan
    elif which == "K" and kind == "last row":
        M[2, 2] = arg[0]
    elif kind == "focal":
        M[0, 0] = arg[0]
    elif kind == "skew row":
        M[1, 0] = arg[0]
    elif kind == "scale":
        M[:3, :3] *= arg[0]
    elif kind == "reflection":
        M[:3, arg[0]] *= -1.0
    elif kind == "last row":
        M[3, arg[0]] = arg[1]
    K, T = (M, T) if which == "K" else (K, M)
    with pytest.raises(ValueError, match=f"^{which}: expected"):
        perceive(f.rgb, f.depth, K, T, RED)


@PERCEPTION
@given(
    rotvec=hnp.arrays(float, 3, elements=st.floats(-np.pi, np.pi)),
    shift=hnp.arrays(float, 3, elements=st.floats(-0.5, 0.5)),
    focal=st.floats(0.5, 2.0),
)
def test_a_valid_but_wrong_camera_gives_a_percept_or_a_value_error(
    small_box_frame, rotvec, shift, focal
):
    from scipy.spatial.transform import Rotation

    f = small_box_frame
    T = f.T_cam.copy()
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix() @ T[:3, :3]
    T[:3, 3] += shift
    K = f.K.copy()
    K[:2, :2] *= focal
    try:
        p = perceive(f.rgb, f.depth, K, T, RED)
    except ValueError as exc:
        assert refused(exc), exc
    else:
        check_percept(p, f.depth)


def test_rgb_to_hue_is_colorsys_hue_and_rgb_to_hsv_hue() -> None:
    import colorsys

    from keyframe_lfd.perception.segment import rgb_to_hsv, rgb_to_hue

    rng = np.random.default_rng(0)
    rgb = rng.random((500, 3))
    rgb[:20] = rgb[:20, :1]  # greys: hue 0
    rgb[20:40, 1] = rgb[20:40, 0]  # ties between channels
    hue = rgb_to_hue(rgb)
    np.testing.assert_array_equal(hue, rgb_to_hsv(rgb)[0])
    expected = np.array([colorsys.rgb_to_hsv(*c)[0] for c in rgb])
    np.testing.assert_allclose(hue, expected, atol=1e-12)


def test_vfh_cross_is_numpy_cross_bit_for_bit() -> None:
    from keyframe_lfd.perception.vfh import _cross

    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 1000, 3)) * np.logspace(-3, 3, 1000)[:, None]
    np.testing.assert_array_equal(_cross(a, b), np.cross(a, b))


def test_select_segment_extents_are_per_component_bounds() -> None:
    from keyframe_lfd.perception.segment import select_segment

    rng = np.random.default_rng(2)
    plane = Plane(normal=np.array([0.0, 0.0, 1.0]), offset=0.0, inlier_fraction=1.0)
    labels = rng.integers(0, 4, size=400)
    labels[:4] = np.arange(4)  # every component has a point
    # component k spans k * 10 cm along x: only components 1 and 2 are within 2-25 cm
    points = np.column_stack([rng.random(400) * labels * 0.1, np.zeros(400), np.zeros(400)])
    seg = select_segment(labels, 4, points, plane, min_points=1, extent_range=(0.02, 0.25))
    spans = [np.ptp(points[labels == k, 0]) for k in range(4)]  # brute force, per label
    plausible = [k for k in range(4) if 0.02 <= spans[k] <= 0.25]
    counts = np.bincount(labels)
    assert seg.label == max(plausible, key=lambda k: counts[k])
    assert seg.sizes == tuple(sorted(counts, reverse=True))
