"""The overhead camera's robot mask is right, or the frame is refused (sim/camera.py).

The mask is checked against the geometry, independently of the segmentation: a pixel shows the
robot iff a depth render of the robot's geoms alone (every other geom and site hidden) sees
something there at the same depth as the full scene (both by fresh ``mujoco.Renderer`` depth
passes, not the camera's own passes).
"""

from __future__ import annotations

import copy
import gc

import mujoco
import numpy as np
import pytest
from numpy.testing import assert_array_equal

from keyframe_lfd.sim import make_env
from keyframe_lfd.sim.camera import Camera, RenderError
from keyframe_lfd.sim.env import robot_geoms
from keyframe_lfd.sim.scene import OVERHEAD_GROUPS, SIDE_GROUPS

HIDDEN = 5  # a geom and site group that no camera here draws


def overhead_option() -> mujoco.MjvOption:
    """The overhead camera's visibility (its geom groups)."""
    option = mujoco.MjvOption()
    option.geomgroup[:] = 0
    for g in OVERHEAD_GROUPS:
        option.geomgroup[g] = 1
    return option


class GeometryCheck:
    """The robot mask and the depth a model's overhead camera should give, by two
    ``mujoco.Renderer`` depth passes: the full scene and the robot's geoms alone."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        robot_only = copy.deepcopy(model)
        keep = np.zeros(model.ngeom, dtype=bool)
        keep[robot_geoms(model)] = True
        robot_only.geom_group[~keep] = HIDDEN
        robot_only.site_group[:] = HIDDEN
        self.far = model.vis.map.zfar * model.stat.extent
        self.cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "overhead")
        self.option = overhead_option()
        self.renderers = [mujoco.Renderer(m, height, width) for m in (model, robot_only)]
        for r in self.renderers:
            r.enable_depth_rendering()

    def __call__(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """``mask`` (H, W) bool and ``depth`` (H, W) float32 (0 where nothing is seen)."""
        full, robot = [], []
        for r, out in zip(self.renderers, (full, robot), strict=True):
            r.update_scene(data, camera=self.cam, scene_option=self.option)
            d = r.render()
            d[d >= 0.999 * self.far] = 0.0
            out.append(d)
        return (robot[0] > 0) & (full[0] == robot[0]), full[0]

    def close(self) -> None:
        for r in self.renderers:
            r.close()


def arm_over_object(env, rng: np.random.Generator) -> None:
    """Put the gripper (IK) somewhere above the object, where the arm hides some of it."""
    offset = np.array([0.0, 0.0, rng.uniform(0.03, 0.25)]) + rng.normal(0.0, 0.05, 3)
    res = env.ik.solve(env.true_object_pose[:3] + offset, env.ee_pose()[3:], env.q_home)
    env.data.qpos[env._arm_qadr] = res.q
    mujoco.mj_forward(env.model, env.data)


def states(env, n: int, seed: int = 0):
    """``n`` states: the first at home after a reset, the others with the arm over the object."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        env.reset(rng)
        if k:
            arm_over_object(env, rng)
        yield k


@pytest.fixture(scope="module", params=["close-box", "pour"])
def env(request):
    env = make_env(request.param, self_filter=True)
    yield env
    env.close()


def test_mask_is_what_mujoco_renderers_segmentation_gave(env):
    """Pixel for pixel the mask of before (``mujoco.Renderer``'s segmentation, here fresh for
    each state), and the segmentation itself is the same."""
    cam, option = env.camera, overhead_option()
    geoms = np.zeros(env.model.ngeom, dtype=bool)
    geoms[robot_geoms(env.model)] = True
    robot_px = []
    for _ in states(env, 4):
        with mujoco.Renderer(env.model, cam.height, cam.width) as r:
            r.enable_segmentation_rendering()
            r.update_scene(env.data, camera=cam.cam_id, scene_option=option)
            seg = r.render()
        is_geom = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
        before = is_geom & geoms[np.where(is_geom, seg[..., 0], 0)]
        frame = env.render_overhead()
        assert_array_equal(frame.robot_mask, before)
        values, objects = cam._seg.render(env.data, cam.cam_id, option)
        assert_array_equal(objects[values], seg)
        robot_px.append(int(before.sum()))
    assert min(robot_px[1:]) > 1000  # the arm is in view: the comparison is not of empty masks


def test_mask_is_where_the_robot_is_in_front(env):
    check = GeometryCheck(env.model, env.camera.width, env.camera.height)
    try:
        for _ in states(env, 4, seed=1):
            frame = env.render_overhead()
            mask, depth = check(env.data)
            assert_array_equal(frame.robot_mask, mask)
            assert_array_equal(frame.depth, depth)
            # what hides the robot is in front: the end-effector site, the box, the bowl
            assert frame.robot_mask.sum() < (mask | (depth > 0)).sum()
    finally:
        check.close()


def test_interleaved_renderers_never_leave_a_wrong_frame():
    """Renderers of every kind made, drawn, closed and dropped unclosed in a seeded random
    order; after each step every live camera with a mask, at a new arm posture, gives the mask
    and depth of the geometry. (Before the fix a dropped camera's RGB-D pass freed the
    framebuffer of whichever renderer drew last: an ``IndexError`` in ``mujoco.Renderer``, or
    a stale colour and depth image.)"""
    rng = np.random.default_rng(25)
    base = make_env("close-box", self_filter=True)
    w, h = base.camera.width, base.camera.height
    checks = {id(base): GeometryCheck(base.model, w, h)}
    envs = [base]  # checked each step (base is never dropped)
    others: list = []  # (kind, object): drawn, closed or dropped at random
    made_envs = 0
    kinds = ["camera", "camera_mask", "renderer", "side", "env", "draw", "close", "drop"]
    steps = []
    try:
        for _ in range(30):
            kind = str(rng.choice(kinds))
            if kind == "env" and made_envs >= 2:
                kind = "camera_mask"
            if kind in ("close", "drop", "draw") and not others:
                kind = "renderer"
            steps.append(kind)
            if kind in ("camera", "camera_mask"):
                geoms = robot_geoms(base.model) if kind == "camera_mask" else None
                c = Camera(base.model, "overhead", w, h, groups=OVERHEAD_GROUPS, robot_geoms=geoms)
                c.render(base.data)
                others.append((kind, c))
            elif kind == "renderer":
                r = mujoco.Renderer(base.model, 120, 160)
                [lambda: None, r.enable_depth_rendering, r.enable_segmentation_rendering][
                    int(rng.integers(3))
                ]()
                r.update_scene(base.data, camera="side")
                r.render()
                others.append((kind, r))
            elif kind == "side":
                base.render_side(*[(480, 360), (160, 120)][int(rng.integers(2))])
            elif kind == "env":
                e = make_env("close-box", self_filter=True)
                checks[id(e)] = GeometryCheck(e.model, w, h)
                envs.append(e)
                others.append((kind, e))
                made_envs += 1
            elif kind == "draw":
                _, obj = others[int(rng.integers(len(others)))]
                if isinstance(obj, mujoco.Renderer):
                    obj.update_scene(base.data, camera="side")
                    obj.render()
                elif isinstance(obj, Camera):
                    obj.render(base.data)
                else:
                    obj.render_overhead()
            else:  # close or drop one
                gone, obj = others.pop(int(rng.integers(len(others))))
                if gone == "env":
                    envs.remove(obj)
                    checks.pop(id(obj)).close()
                if kind == "close":
                    obj.close()
                del obj
                gc.collect()
            # every live camera with a mask, at a new posture: the geometry's mask and depth
            for e in envs:
                e.data.qpos[e._arm_qadr] = e.q_home + rng.normal(0.0, 0.3, 7)
                mujoco.mj_forward(e.model, e.data)
                frame = e.render_overhead()
                mask, depth = checks[id(e)](e.data)
                assert_array_equal(frame.depth, depth, err_msg=f"steps {steps}")
                assert_array_equal(frame.robot_mask, mask, err_msg=f"steps {steps}")
            for kind_, obj in others:
                if kind_ == "camera_mask":
                    mask, depth = checks[id(base)](base.data)
                    assert_array_equal(obj.render(base.data).robot_mask, mask, f"steps {steps}")
    finally:
        for _, obj in others:
            obj.close()
        for c in checks.values():
            c.close()
        base.close()
    assert {"env", "drop", "close"} <= set(steps)


def test_a_segmentation_drawn_in_colours_is_refused(monkeypatch):
    """Without the id-colour flags the segmentation pass draws the scene's colours: refused,
    by name, and not taken for a failed perception (``reset`` raises, a ``RuntimeError``)."""
    env = make_env("close-box", self_filter=True)
    try:

        def colours(self):
            self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 0
            self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0

        monkeypatch.setattr(type(env.camera._seg), "_set_flags", colours)
        with pytest.raises(RenderError, match=r"camera 'overhead', frame at t=.*no object id"):
            env.render_overhead()
        with pytest.raises(RuntimeError, match="no object id"):
            env.reset(np.random.default_rng(0))
    finally:
        env.close()


@pytest.mark.parametrize(("which", "what"), [("_rgbd", "not read"), ("_seg", "no object id")])
def test_a_pass_whose_framebuffer_was_freed_under_it_refuses_the_frame(which, what):
    """The fault itself, made on purpose: an ``MjrContext`` that outlived its OpenGL context is
    destroyed while the pass's context is current, and deletes the pass's framebuffer
    attachments (it numbers its objects alike). The pass's next read does not happen."""
    env = make_env("close-box", self_filter=True)
    try:
        before = env.render_overhead()
        gl = mujoco.GLContext(64, 48)
        gl.make_current()
        leaked = mujoco.MjrContext(env.model, mujoco.mjtFontScale.mjFONTSCALE_150)
        gl.free()
        with getattr(env.camera, which)._current():
            del leaked
            gc.collect()
        with pytest.raises(RenderError, match=what):
            env.render_overhead()
        assert before.robot_mask.sum() > 0
    finally:
        env.close()


def test_an_mjrcontext_freed_out_of_order_after_the_camera_drew_deletes_nothing_of_its():
    """Another library's ``MjrContext`` that outlives its OpenGL context and is destroyed after
    the camera drew frees its objects in the idle context, not in the camera's."""
    env = make_env("close-box", self_filter=True)
    try:
        gl = mujoco.GLContext(64, 48)
        gl.make_current()
        leaked = mujoco.MjrContext(env.model, mujoco.mjtFontScale.mjFONTSCALE_150)
        gl.free()
        ref = env.render_overhead()
        del leaked
        gc.collect()
        frame = env.render_overhead()
        assert_array_equal(frame.robot_mask, ref.robot_mask)
        assert_array_equal(frame.depth, ref.depth)
        assert ref.robot_mask.sum() > 0
    finally:
        env.close()


def test_closed_and_collected_cameras_leave_the_others_right():
    """A camera closes idempotently, refuses to draw after, and one dropped unclosed frees
    its contexts in its own: the one that drew last keeps its frame."""
    env = make_env("close-box", self_filter=True)
    side = Camera(env.model, "side", 160, 120, depth=False, groups=SIDE_GROUPS)
    try:
        ref = env.render_overhead()
        side.close()
        side.close()
        with pytest.raises(RuntimeError, match="after close"):
            side.render_rgb(env.data)
        dropped = Camera(env.model, "overhead", 320, 240, robot_geoms=robot_geoms(env.model))
        dropped.render(env.data)
        env.render_overhead()  # current when the other is collected
        del dropped
        gc.collect()
        frame = env.render_overhead()
        assert_array_equal(frame.robot_mask, ref.robot_mask)
        assert_array_equal(frame.rgb, ref.rgb)
    finally:
        env.close()


def test_triton_is_imported_before_the_first_opengl_context(tmp_path):
    """Where triton (torch's compiler, with an LLVM of its own) is installed, the camera imports
    it before this process's first OpenGL context, so that Mesa's LLVM cannot take its symbols
    (a fake triton records when it was imported; the real one crashed otherwise)."""
    import os
    import subprocess
    import sys

    fake = tmp_path / "triton"
    fake.mkdir()
    (fake / "__init__.py").write_text(
        "import sys\n"
        "camera = sys.modules.get('keyframe_lfd.sim.camera')\n"
        "BEFORE_ANY_CONTEXT = camera is None or not hasattr(camera._THREAD, 'idle')\n"
    )
    code = (
        "import os, sys\n"
        "os.environ.setdefault('MUJOCO_GL', 'egl')\n"
        "from keyframe_lfd.sim import make_env\n"
        "assert 'triton' not in sys.modules\n"
        "env = make_env('close-box')\n"
        "import triton\n"
        "print(triton.BEFORE_ANY_CONTEXT)\n"
        "env.close()\n"
    )
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert out.stdout.strip() == "True"
