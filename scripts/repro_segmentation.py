"""Which renderer's creation or close leaves the overhead camera's robot mask wrong?

Each scenario runs in a fresh child process: it builds ``make_env("close-box",
self_filter=True)`` (``*_rgbd``: without the self-filter), draws another renderer, lets the
camera draw, closes or drops the other renderer, moves the arm and compares the camera's frame
(mask, colour, depth) with that of a camera made afterwards. A scenario prints ``ok``,
``WRONG`` (silently wrong) or the exception it raised.

The cause it isolates (MuJoCo 4.2.0, EGL): a ``mujoco.MjrContext`` destroyed after its OpenGL
context frees its objects (framebuffers, renderbuffers, textures, display lists) *by name in
whatever context is current*, and every context numbers its objects alike; the current one is
the last renderer that drew, so its offscreen framebuffer loses its attachments, ``glReadPixels``
fails (``GL_INVALID_FRAMEBUFFER_OPERATION``) and leaves the output buffer as it was. Before the
fix the camera's RGB-D pass (``_RGBDPass``) did exactly that when garbage-collected unclosed (its
``GLContext.__del__`` ran before the ``MjrContext``'s destructor), and ``mujoco.Renderer``
decodes its segmentation from an uninitialised ``np.empty`` buffer: leftover memory, decoded as
ids. Values past the scene's geoms raise ``IndexError`` inside ``Renderer.render`` (every run
here); small ones would be a wrong mask without an error. When the RGB-D pass is the one hit
(``env_gc_rgbd``), its colour and depth are silently the previous frame's.

Usage::

    MUJOCO_GL=egl .venv/bin/python scripts/repro_segmentation.py [SCENARIO ...]

Exits 1 if any scenario's mask was wrong or raised. Results: ``docs/decisions/perception.md``.
"""

from __future__ import annotations

import gc
import subprocess
import sys

import mujoco
import numpy as np

SCENARIOS = {
    "none": "nothing",
    "renderer_close": "a mujoco.Renderer drawn, closed",
    "renderer_gc": "a mujoco.Renderer drawn, dropped unclosed",
    "camera_close": "a Camera (RGB-D) drawn, closed",
    "camera_gc": "a Camera (RGB-D) drawn, dropped unclosed",
    "camera_rgb_gc": "a Camera (depth=False) drawn, dropped unclosed",
    "side": "the side camera drawn, then re-made at another size",
    "env_close": "another SimEnv (self-filter) built, closed",
    "env_gc": "another SimEnv (self-filter) built, dropped unclosed",
    "env_gc_rgbd": "as env_gc, the camera without self-filter (RGB-D drew last)",
    "foreign_leak": "a GLContext freed before its MjrContext (another library's leak)",
}


def _other(name: str, env):
    """Do the first half of scenario ``name``: draw another renderer; return what it keeps."""
    from keyframe_lfd.sim import make_env
    from keyframe_lfd.sim.camera import Camera

    m, d = env.model, env.data
    w, h = env.camera.width, env.camera.height
    if name.startswith("renderer"):
        r = mujoco.Renderer(m, 48, 64)
        r.update_scene(d)
        r.render()
        return r
    if name.startswith("camera"):
        c = Camera(m, "overhead", w, h, depth=name != "camera_rgb_gc")
        c.render(d)
        return c
    if name == "side":
        env.render_side()
        return None
    if name.startswith("env"):
        other = make_env("close-box", self_filter=True)
        other.render_overhead()
        return other
    if name == "foreign_leak":
        gl = mujoco.GLContext(64, 48)
        gl.make_current()
        ctx = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_150)
        gl.free()  # the OpenGL context goes, its MjrContext stays
        return ctx
    return None


def _finish(name: str, env, kept) -> None:
    """The second half, after ``env`` drew again: close ``kept`` or drop it unclosed."""
    name = name.removesuffix("_rgbd")
    if name == "side":
        env.render_side(160, 120)  # closes the side camera, makes a new one
    elif name.endswith("_close"):
        kept.close()


def child(name: str) -> int:
    """Run one scenario; print its verdict; 0 if the frame held."""
    from keyframe_lfd.sim import make_env
    from keyframe_lfd.sim.camera import Camera
    from keyframe_lfd.sim.env import robot_geoms
    from keyframe_lfd.sim.scene import OVERHEAD_GROUPS

    self_filter = not name.endswith("_rgbd")
    env = make_env("close-box", self_filter=self_filter)
    env.render_overhead()
    kept = _other(name.removesuffix("_rgbd"), env)
    env.render_overhead()  # the camera draws last (its context is current) ...
    _finish(name, env, kept)  # ... when the other renderer is closed or collected
    del kept
    gc.collect()
    env.data.qpos[:7] += 0.2  # move the arm: a stale image is not the new one
    mujoco.mj_forward(env.model, env.data)
    fresh = Camera(
        env.model,
        "overhead",
        env.camera.width,
        env.camera.height,
        groups=OVERHEAD_GROUPS,
        robot_geoms=robot_geoms(env.model),
    )
    ref = fresh.render(env.data)  # new contexts, made after the damage
    try:
        frame = env.render_overhead()
    except Exception as exc:  # noqa: BLE001 - the verdict names it
        print(f"raises {type(exc).__name__}: {str(exc)[:70]}")
        return 1
    rgb = "ok" if np.array_equal(frame.rgb, ref.rgb) else "WRONG"
    depth = "ok" if np.array_equal(frame.depth, ref.depth) else "WRONG"
    bad = 0
    mask = "-"
    if self_filter:
        bad = int((frame.robot_mask != ref.robot_mask).sum())
        mask = "ok" if bad == 0 else f"WRONG ({bad} of {int(ref.robot_mask.sum())} px)"
    print(f"mask {mask}; rgb {rgb}; depth {depth}")
    return int(bad > 0 or rgb != "ok" or depth != "ok")


def main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "--child":
        return child(argv[1])
    names = argv or list(SCENARIOS)
    unknown = sorted(set(names) - set(SCENARIOS))
    if unknown:
        raise SystemExit(f"expected scenarios among {sorted(SCENARIOS)}, got {unknown}")
    print(f"mujoco {mujoco.__version__}")
    failed = 0
    for name in names:
        run = subprocess.run(
            [sys.executable, __file__, "--child", name], capture_output=True, text=True
        )
        lines = run.stdout.strip().splitlines()
        verdict = lines[-1] if lines else f"crashed (exit {run.returncode})"
        failed += run.returncode != 0
        print(f"{name:15s} {SCENARIOS[name]:62s} {verdict}")
    return int(failed > 0)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
