"""The overhead RGB-D camera: offscreen rendering, intrinsics, and the camera-to-robot transform.

Conventions
-----------
* ``rgb`` is ``(H, W, 3) uint8``; ``depth`` is ``(H, W) float32`` metres **along the optical axis**
  (MuJoCo's depth buffer, linearised, is already the planar depth, not the ray length). Pixels
  that see nothing (beyond the far plane) have depth 0 (no measurement, as a real sensor reports).
* ``K`` is the pinhole intrinsic matrix for pixel *indices* (column ``u``, row ``v``) with the
  principal point at the image centre ``((W - 1) / 2, (H - 1) / 2)`` and square pixels,
  ``f = (H / 2) / tan(fovy / 2)``: a point ``(x, y, z)`` in the optical frame lands at
  ``u = f x / z + cx``, ``v = f y / z + cy``.
* ``T_cam`` is the 4x4 transform from the camera's **OpenCV optical frame** (x right, y down,
  z forward) to the robot (world) frame. A MuJoCo camera looks along its -z axis with +y up, so the
  optical frame is the MuJoCo camera frame with y and z flipped.
* ``robot_mask`` is ``(H, W) bool``: the pixels that show the robot (and what it holds), from
  MuJoCo's segmentation rendering of the geoms the camera was told are the robot's. It is the
  simulation's equivalent of a real robot's self-filter (its own model rendered at its joint
  angles); it never says where the object is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

__all__ = ["RGBDFrame", "Camera", "intrinsics"]


@dataclass(frozen=True)
class RGBDFrame:
    """One RGB-D image with its calibration.

    Attributes
    ----------
    rgb : array, shape (H, W, 3), uint8
    depth : array, shape (H, W), float32
        Metres along the optical axis; 0 where nothing was seen.
    K : array, shape (3, 3)
        Intrinsics.
    T_cam : array, shape (4, 4)
        Camera (OpenCV optical frame) to robot frame.
    robot_mask : array, shape (H, W), bool, or None
        Pixels that show the robot; None if the camera was not given the robot's geoms.
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_cam: np.ndarray
    robot_mask: np.ndarray | None = None


def intrinsics(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """Pinhole intrinsics of a MuJoCo camera.

    Parameters
    ----------
    fovy_deg : float
        Vertical field of view, degrees.
    width, height : int
        Image size, pixels.

    Returns
    -------
    K : array, shape (3, 3)
    """
    if not (0 < fovy_deg < 180) or width <= 0 or height <= 0:
        raise ValueError(
            f"expected 0 < fovy < 180 and a positive image size, got fovy={fovy_deg}, "
            f"{width}x{height}"
        )
    f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


class Camera:
    """Renders one named MuJoCo camera (RGB and depth) offscreen.

    Parameters
    ----------
    model : mujoco.MjModel
    name : str
        Camera name in the model.
    width, height : int
        Image size.
    depth : bool
        Whether :meth:`render` also renders depth (two passes).
    groups : sequence of int, optional
        Geom groups to draw (default: MuJoCo's default visibility).
    robot_geoms : sequence of int, optional
        Ids of the geoms that belong to the robot: :meth:`render` then also renders the
        segmentation and returns ``robot_mask`` (a third pass).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        name: str,
        width: int,
        height: int,
        depth: bool = True,
        groups=None,
        robot_geoms=None,
    ) -> None:
        self.model = model
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
        if self.cam_id < 0:
            raise ValueError(f"expected a camera named {name!r} in the model, got none")
        self.name = name
        self.width, self.height = int(width), int(height)
        self._rgb = mujoco.Renderer(model, self.height, self.width)
        self._depth: _RGBDPass | None = _RGBDPass(model, self.width, self.height) if depth else None
        self._option = mujoco.MjvOption()
        if groups is not None:
            self._option.geomgroup[:] = 0
            for g in groups:
                self._option.geomgroup[g] = 1
        self.K = intrinsics(float(model.cam_fovy[self.cam_id]), self.width, self.height)
        self._seg: mujoco.Renderer | None = None
        self._robot = None
        if robot_geoms is not None:
            self._seg = mujoco.Renderer(model, self.height, self.width)
            self._seg.enable_segmentation_rendering()
            self._robot = np.zeros(model.ngeom, dtype=bool)
            self._robot[np.asarray(robot_geoms, dtype=int)] = True

    def T_cam(self, data: mujoco.MjData) -> np.ndarray:
        """Camera (OpenCV optical frame) to robot frame, shape (4, 4), at the current state."""
        T = np.eye(4)
        R = data.cam_xmat[self.cam_id].reshape(3, 3)
        T[:3, :3] = R * np.array([1.0, -1.0, -1.0])  # flip the y and z columns
        T[:3, 3] = data.cam_xpos[self.cam_id]
        return T

    def render_rgb(self, data: mujoco.MjData) -> np.ndarray:
        """RGB image, shape (H, W, 3) uint8."""
        self._rgb.update_scene(data, camera=self.cam_id, scene_option=self._option)
        return self._rgb.render().copy()

    def render(self, data: mujoco.MjData) -> RGBDFrame:
        """RGB-D frame with calibration at the current state (``mj_forward`` must be current).

        Colour and depth come from one render pass (both buffers are read after it): the
        same pixels as a colour pass and a separate depth pass, bit for bit, at half the cost.
        """
        if self._depth is None:
            rgb = self.render_rgb(data)
            depth = np.zeros(rgb.shape[:2], dtype=np.float32)
        else:
            rgb, depth = self._depth.render(data, self.cam_id, self._option)
            far = self.model.vis.map.zfar * self.model.stat.extent
            depth[depth >= 0.999 * far] = 0.0
        robot_mask = None
        if self._seg is not None:
            self._seg.update_scene(data, camera=self.cam_id, scene_option=self._option)
            seg = self._seg.render()  # (H, W, 2): object id, object type
            is_geom = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
            ids = np.where(is_geom, seg[..., 0], 0)
            robot_mask = is_geom & self._robot[ids]
        return RGBDFrame(
            rgb=rgb, depth=depth, K=self.K.copy(), T_cam=self.T_cam(data), robot_mask=robot_mask
        )

    def close(self) -> None:
        """Free the OpenGL contexts."""
        self._rgb.close()
        for r in (self._depth, self._seg):  # type: ignore[assignment]
            if r is not None:
                r.close()


class _RGBDPass:
    """One offscreen render pass of a fixed camera whose colour and depth buffers are both read.

    :class:`mujoco.Renderer` reads one buffer per pass, so colour and depth took two passes.
    Depth is converted from the reversed-z buffer (MuJoCo's ``mjDEPTH_ZEROFAR``) to metres
    along the optical axis in the same float32 / float64 steps as ``mujoco.Renderer``'s depth
    mode, so the images are identical to those of the two-pass rendering
    (``tests/test_sim.py`` checks it).
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        vis = model.vis.global_
        if width > vis.offwidth or height > vis.offheight:
            raise ValueError(
                f"expected an image within the offscreen buffer {vis.offwidth}x{vis.offheight}, "
                f"got {width}x{height}"
            )
        self.model = model
        self.width, self.height = width, height
        self._gl = mujoco.GLContext(width, height)
        self._gl.make_current()
        self._scene = mujoco.MjvScene(model, maxgeom=10000)
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._z = np.empty((height, width), dtype=np.float32)
        # reversed z: window depth w = (d / z + c) maps to metres z = d / (w - c), float32
        # coefficients of the OpenGL projection as glFrustum computes them
        near = np.float32(model.vis.map.znear * model.stat.extent)
        far = np.float32(model.vis.map.zfar * model.stat.extent)
        c = -(far + near) / (far - near)
        d = -(np.float32(2) * far * near) / (far - near)
        self._c = np.float32(-0.5) * c - np.float32(0.5)
        self._d = np.float32(-0.5) * d

    def render(
        self, data: mujoco.MjData, cam_id: int, option: mujoco.MjvOption
    ) -> tuple[np.ndarray, np.ndarray]:
        """``rgb`` (H, W, 3) uint8 and ``depth`` (H, W) float32 metres, top row first."""
        self._cam.fixedcamid = cam_id
        mujoco.mjv_updateScene(
            self.model, data, option, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        self._gl.make_current()
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(self._rgb, self._z, self._rect, self._ctx)
        depth = (self._d / (self._z.astype(np.float64) + self._c)).astype(np.float32)
        return np.flipud(self._rgb).copy(), np.flipud(depth).copy()

    def close(self) -> None:
        """Free the OpenGL context."""
        if self._gl is None:
            return
        self._gl.make_current()
        self._ctx.free()
        self._gl.free()
        self._gl = None
