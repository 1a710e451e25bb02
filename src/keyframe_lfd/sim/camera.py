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
* Every pass has its own OpenGL context, current only while the pass draws or frees (an idle
  context without objects is current otherwise), and frees its ``MjrContext`` in that context,
  even when garbage-collected unclosed. A pass whose read did not happen, or whose segmentation
  holds a value that is no object id, raises :class:`RenderError`: the frame is refused, never
  returned wrong (``docs/decisions/perception.md``, "The robot mask is right or the frame is
  refused").
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import math
import sys
import threading
from dataclasses import dataclass

import mujoco
import numpy as np

__all__ = ["RGBDFrame", "Camera", "RenderError", "intrinsics"]


class RenderError(RuntimeError):
    """A render pass returned what cannot be its image (a read that did not happen, a
    segmentation value that is no object id): the frame is refused.

    A ``RuntimeError``, not a ``ValueError``: the caller's input is fine, the renderer is not;
    and the handlers that take a ``ValueError`` for "the perception found nothing" must not
    swallow it.
    """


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
        Whether :meth:`render` returns depth (else zeros).
    groups : sequence of int, optional
        Geom groups to draw (default: MuJoCo's default visibility).
    robot_geoms : sequence of int, optional
        Ids of the geoms that belong to the robot: :meth:`render` then also renders the
        segmentation and returns ``robot_mask`` (a second pass).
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
        self._depth = bool(depth)
        self._option = mujoco.MjvOption()
        if groups is not None:
            self._option.geomgroup[:] = 0
            for g in groups:
                self._option.geomgroup[g] = 1
        self.K = intrinsics(float(model.cam_fovy[self.cam_id]), self.width, self.height)
        self._rgbd = _RGBDPass(model, self.width, self.height, name)
        self._seg: _SegmentationPass | None = None
        self._robot = None
        if robot_geoms is not None:
            self._seg = _SegmentationPass(model, self.width, self.height, name)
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
        return self._pass(self._rgbd).render(data, self.cam_id, self._option)[0]

    def render(self, data: mujoco.MjData) -> RGBDFrame:
        """RGB-D frame with calibration at the current state (``mj_forward`` must be current).

        Colour and depth come from one render pass (both buffers are read after it): the
        same pixels as a colour pass and a separate depth pass, bit for bit, at half the cost.

        Raises
        ------
        RenderError
            If a pass's read did not happen or the segmentation holds a value that is no
            object id (the frame is refused).
        """
        rgb, depth = self._pass(self._rgbd).render(data, self.cam_id, self._option)
        if self._depth:
            far = self.model.vis.map.zfar * self.model.stat.extent
            depth[depth >= 0.999 * far] = 0.0
        else:
            depth = np.zeros(rgb.shape[:2], dtype=np.float32)
        robot_mask = None
        if self._seg is not None:
            values, objects = self._pass(self._seg).render(data, self.cam_id, self._option)
            # which values are robot geoms, then which pixels: objects[values] is the
            # (object id, object type) segmentation of each pixel
            is_geom = objects[:, 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
            robot = is_geom & self._robot[np.where(is_geom, objects[:, 0], 0)]
            robot_mask = robot[values]
        return RGBDFrame(
            rgb=rgb, depth=depth, K=self.K.copy(), T_cam=self.T_cam(data), robot_mask=robot_mask
        )

    def _pass(self, p):
        if p is None or p.closed:
            raise RuntimeError(f"camera {self.name!r}: render after close")
        return p

    def close(self) -> None:
        """Free the OpenGL contexts (idempotent; also done when the camera is collected)."""
        for p in (self._rgbd, self._seg):
            if p is not None:
                p.close()


@functools.cache
def _owned_gl_context_class() -> type:
    """The platform's ``mujoco.GLContext`` without a finalizer of its own.

    A collected pass must free its ``MjrContext`` while its OpenGL context still exists, but
    the garbage collector finalizes the objects of a reference cycle in no set order; so the
    pass alone frees its context (:meth:`_Pass.close`, called by its ``__del__``).
    """
    base = mujoco.GLContext
    if base is None:  # pragma: no cover - MUJOCO_GL names no available backend
        raise RuntimeError("no OpenGL backend: set MUJOCO_GL to egl, osmesa or glfw")
    _import_triton_first()
    return type("_OwnedGLContext", (base,), {"__del__": lambda self: None})


def _import_triton_first() -> None:
    """Import triton (torch's compiler), if it is installed and not imported yet, before this
    process's first OpenGL context.

    Mesa loads its renderer, and with llvmpipe its LLVM, into the process's global symbol scope;
    triton carries an LLVM of its own whose symbols, when it is imported after, bind to Mesa's,
    and its static constructors crash (a segmentation fault in ``import torchvision`` or
    LeRobot). Imported first, triton keeps its own. It costs about 0.2 s, once, where triton is
    installed (docs/decisions/reproducibility.md, "torch beside an EGL context").
    """
    if "triton" in sys.modules or importlib.util.find_spec("triton") is None:
        return
    try:
        import triton  # noqa: F401
    except Exception:  # a broken triton is the user's to see when they import it
        pass


_THREAD = threading.local()  # per thread: the pass whose context is current, the idle context


def _idle_context():
    """This thread's idle OpenGL context, current whenever no pass draws or frees.

    It holds no objects, so an ``MjrContext`` freed without its own context current (another
    library's, or ``mujoco.Renderer.close`` in MuJoCo 3.17) deletes nothing there.
    """
    gl = getattr(_THREAD, "idle", None)
    if gl is None:
        gl = _THREAD.idle = _owned_gl_context_class()(1, 1)
    return gl


class _Pass:
    """One offscreen render pass of a fixed camera, with its own OpenGL and MuJoCo contexts.

    Why not ``mujoco.Renderer``: an ``MjrContext`` frees its OpenGL objects by name in whatever
    context is current, and every context numbers its objects alike. Freed after its own
    context (``_RGBDPass`` collected unclosed, before) or without making it current
    (``Renderer.close`` in MuJoCo 3.17), it deletes the framebuffer of the renderer that drew
    last, whose reads then fail and leave the output buffer as it was. A pass here is current
    only inside :meth:`_current` (an idle context, or the pass it interrupted, after), frees its
    ``MjrContext`` in its own context, and reads into buffers filled with values no read
    leaves, checked after each read.
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int, label: str) -> None:
        vis = model.vis.global_
        if width > vis.offwidth or height > vis.offheight:
            raise ValueError(
                f"expected an image within the offscreen buffer {vis.offwidth}x{vis.offheight}, "
                f"got {width}x{height}"
            )
        self.model = model
        self.width, self.height = width, height
        self.label = label
        self._ctx: mujoco.MjrContext | None = None
        _idle_context()
        self._gl = _owned_gl_context_class()(width, height)
        with self._current():
            self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
            self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=10000)
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED

    @property
    def closed(self) -> bool:
        return self._gl is None

    @contextlib.contextmanager
    def _current(self):
        """This pass's context current inside; after, the pass that was current before (a
        collection in between can close another pass), else this thread's idle context."""
        before = getattr(_THREAD, "current", None)
        self._gl.make_current()
        _THREAD.current = self
        try:
            yield
        finally:
            if before is not None and not before.closed:
                before._gl.make_current()
                _THREAD.current = before
            else:
                _idle_context().make_current()
                _THREAD.current = None

    def _draw(self, data: mujoco.MjData, cam_id: int, option: mujoco.MjvOption) -> None:
        """Update the scene and draw it into the offscreen buffer (context current)."""
        self._cam.fixedcamid = cam_id
        mujoco.mjv_updateScene(
            self.model, data, option, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        self._set_flags()
        mujoco.mjr_render(self._rect, self._scene, self._ctx)

    def _set_flags(self) -> None:
        """Scene flags for this pass (set before every draw)."""

    def _refuse(self, data: mujoco.MjData, what: str) -> RenderError:
        return RenderError(
            f"camera {self.label!r}, frame at t={data.time:.4f} s: {what}; the frame is refused "
            "(an OpenGL context freed out of order? see docs/decisions/perception.md)"
        )

    def close(self) -> None:
        """Free the MuJoCo context in its own OpenGL context, then that context (idempotent)."""
        if self._gl is None:
            return
        if self._ctx is not None:
            with self._current():
                self._ctx.free()
            self._ctx = None
        self._gl.free()
        self._gl = None

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # at interpreter exit the backend may be gone
            self.close()


class _RGBDPass(_Pass):
    """Colour and depth buffers of one draw, both read.

    :class:`mujoco.Renderer` reads one buffer per pass, so colour and depth took two passes.
    Depth is converted from the reversed-z buffer (MuJoCo's ``mjDEPTH_ZEROFAR``) to metres
    along the optical axis in the same float32 / float64 steps as ``mujoco.Renderer``'s depth
    mode, so the images are identical to those of the two-pass rendering
    (``tests/test_sim.py`` checks it). The depth buffer is filled with NaN before each
    read: NaN left after it means the read did not happen.
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int, label: str) -> None:
        super().__init__(model, width, height, label)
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
        """``rgb`` (H, W, 3) uint8 and ``depth`` (H, W) float32 metres, top row first.

        Raises
        ------
        RenderError
            If the read did not happen.
        """
        self._z.fill(np.nan)
        with self._current():
            self._draw(data, cam_id, option)
            mujoco.mjr_readPixels(self._rgb, self._z, self._rect, self._ctx)
        if np.isnan(self._z).any():
            raise self._refuse(data, "the colour and depth buffers were not read")
        depth = (self._d / (self._z.astype(np.float64) + self._c)).astype(np.float32)
        return np.flipud(self._rgb).copy(), np.flipud(depth).copy()


class _SegmentationPass(_Pass):
    """The segmentation: which object each pixel shows, decoded from MuJoCo's id colours.

    With the scene flags ``mjRND_SEGMENT`` and ``mjRND_IDCOLOR`` (set before every draw)
    MuJoCo draws scene geom ``i`` in the colour value ``i + 1`` (red + 256 green + 65536
    blue) and the background in 0, which ``mujoco.Renderer``'s segmentation mode decodes to
    ``(object id, object type)``; this pass decodes alike (``tests/test_camera.py`` compares
    the two). The colour buffer is filled with 0xFFFFFF before each read, a value past any
    scene's geoms, and every pixel must decode to the background or to a drawn object of a
    known type whose id is within the model's count of that type.
    """

    #: Object types a scene geom can stand for, and the model's count of each.
    _COUNTS = {
        mujoco.mjtObj.mjOBJ_UNKNOWN: None,  # decoration (contacts, frames): id -1
        mujoco.mjtObj.mjOBJ_BODY: "nbody",
        mujoco.mjtObj.mjOBJ_JOINT: "njnt",
        mujoco.mjtObj.mjOBJ_GEOM: "ngeom",
        mujoco.mjtObj.mjOBJ_SITE: "nsite",
        mujoco.mjtObj.mjOBJ_CAMERA: "ncam",
        mujoco.mjtObj.mjOBJ_LIGHT: "nlight",
        mujoco.mjtObj.mjOBJ_FLEX: "nflex",
        mujoco.mjtObj.mjOBJ_SKIN: "nskin",
        mujoco.mjtObj.mjOBJ_TENDON: "ntendon",
        mujoco.mjtObj.mjOBJ_ACTUATOR: "nu",
    }

    def __init__(self, model: mujoco.MjModel, width: int, height: int, label: str) -> None:
        super().__init__(model, width, height, label)
        # one spare byte: pixel k's value is the little-endian uint32 at byte 3k, masked
        self._raw = np.empty(height * width * 3 + 1, dtype=np.uint8)
        self._colour = self._raw[:-1].reshape(height, width, 3)
        self._count = {
            int(t): None if n is None else int(getattr(model, n, 0))
            for t, n in self._COUNTS.items()
        }

    def _set_flags(self) -> None:
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1

    def _objects(self) -> tuple[np.ndarray, np.ndarray]:
        """``(object id, object type)`` of each colour value ``0 .. n + 1`` for the ``n``
        geoms of the last scene, shape (n + 2, 2) int32 ((-1, -1) for the background), and
        which values are valid, shape (n + 2,) bool; value ``n + 1`` stands for every value
        past the scene's geoms."""
        n = self._scene.ngeom
        objects = np.full((n + 2, 2), -1, dtype=np.int32)
        valid = np.zeros(n + 2, dtype=bool)
        valid[0] = True  # background
        for g in self._scene.geoms[:n]:
            if not 0 <= g.segid < n:
                continue
            t, i = int(g.objtype), int(g.objid)
            if t not in self._count:
                continue
            count = self._count[t]
            if (i == -1) if count is None else (0 <= i < count):
                objects[g.segid + 1] = (i, t)
                valid[g.segid + 1] = True
        return objects, valid

    def render(
        self, data: mujoco.MjData, cam_id: int, option: mujoco.MjvOption
    ) -> tuple[np.ndarray, np.ndarray]:
        """The colour value of each pixel and the object each value stands for.

        Returns
        -------
        values : array, shape (H, W), uint32
            Top row first: 0 for the background, ``i + 1`` for scene geom ``i``; a view.
        objects : array, shape (n + 2, 2), int32
            ``(object id, object type)`` of each value (``objects[values]`` is what
            ``mujoco.Renderer``'s segmentation returns).

        Raises
        ------
        RenderError
            If a pixel's value is no drawn object's (the read did not happen, or it read
            something else than id colours).
        """
        self._colour.fill(255)
        with self._current():
            self._draw(data, cam_id, option)
            mujoco.mjr_readPixels(self._colour, None, self._rect, self._ctx)
        h, w = self.height, self.width
        packed = np.ndarray((h, w), dtype="<u4", buffer=self._raw, strides=(3 * w, 3))
        objects, valid = self._objects()
        values = np.minimum(packed & 0xFFFFFF, len(objects) - 1)
        bad = ~valid[values]
        if bad.any():
            k = int(np.argmax(bad))
            raise self._refuse(
                data,
                f"{int(bad.sum())} of {bad.size} segmentation pixels are no object id (e.g. "
                f"colour value {int(packed.flat[k] & 0xFFFFFF)} at row {h - 1 - k // w}, "
                f"column {k % w}, for {self._scene.ngeom} drawn geoms)",
            )
        return np.flipud(values), objects
