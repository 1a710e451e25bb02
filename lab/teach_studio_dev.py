"""MuJoCo Studio's web viewer as the teaching page (issue 45): what a browser test can drive.

Serves the close-the-box scene with ``mujoco.studio.launch_web`` (the App and the simulation
plugins, no custom plugin), opens it in headless Chromium (SwiftShader WebGL2, the issue's
flags) and measures: the seconds until the page has loaded, until its canvas shows a frame
(a pixel that is not the clear colour), the DOM buttons and inputs a test could click, and the
CPU the page costs while idle (Chromium's and the server's, over 10 s). With ``--own`` the same
of our page (``keyframe-lfd teach``; its first frame: the view's image decoded).

Backs docs/decisions/teaching.md, "The teaching page: our own, not MuJoCo Studio".

    python lab/teach_studio_dev.py [--own] [--port 8765] [--timeout 120]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import textwrap
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import imageio.v3 as iio  # noqa: E402
import numpy as np  # noqa: E402

SERVER = textwrap.dedent(
    """
    import sys
    from mujoco.studio import launch_web, viewer_protocol
    from mujoco.studio import app as studio_app
    from keyframe_lfd.sim import make_env
    env = make_env("close-box")
    cfg = viewer_protocol.ViewerConfig(gfx="web", http_port=int(sys.argv[1]), private=True,
                                       width=800, height=600)
    launch_web.run(cfg, model=env.model, data=env.data,
                   plugins=[studio_app.App(), *studio_app.SIM_PLUGINS])
    """
)

ARGS = [
    "--headless",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
]


def _wait_port(port: int, timeout: float) -> float:
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return time.perf_counter() - t0
        except OSError:
            time.sleep(0.2)
    raise TimeoutError(f"no server on port {port} after {timeout} s")


def _cpu(pids: list[int]) -> float:
    """User + system CPU seconds of these processes (from /proc)."""
    total = 0.0
    tick = os.sysconf("SC_CLK_TCK")
    for p in set(pids):
        try:
            fields = open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick
        except OSError:
            pass
    return total


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    kids = [int(s) for s in out.stdout.split()]
    return kids + [g for k in kids for g in _children(k)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=8765)
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--own", action="store_true", help="our page instead of Studio's")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    if args.own:
        import tempfile

        out = os.path.join(tempfile.mkdtemp(), "d.h5")
        cmd = ["-m", "keyframe_lfd.cli", "teach", "--skill", "close-box", "--out", out]
        server = subprocess.Popen([sys.executable, *cmd, "--port", str(args.port)])
    else:
        server = subprocess.Popen([sys.executable, "-c", SERVER, str(args.port)])
    result: dict = {}
    try:
        result["server_up_s"] = round(_wait_port(args.port, args.timeout), 1)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
            page = browser.new_page(viewport={"width": 800, "height": 600})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            t0 = time.perf_counter()
            page.goto(f"http://127.0.0.1:{args.port}/")
            page.wait_for_load_state("load")
            result["page_load_s"] = round(time.perf_counter() - t0, 1)
            painted = None
            blank = None
            while args.own and time.perf_counter() - t0 < args.timeout:
                if page.evaluate("document.getElementById('view').naturalWidth") > 0:
                    painted = time.perf_counter() - t0
                    break
                page.wait_for_timeout(100)
            while not args.own and time.perf_counter() - t0 < args.timeout:
                shot = iio.imread(page.screenshot(), extension=".png")[..., :3].astype(int)
                blank = shot[0, 0] if blank is None else blank
                # a frame: many pixels unlike the first screenshot's corner (the clear colour)
                if (np.abs(shot - blank).sum(axis=-1) > 60).mean() > 0.05:
                    painted = time.perf_counter() - t0
                    break
                page.wait_for_timeout(250)
            result["first_frame_s"] = None if painted is None else round(painted, 1)
            result["dom_buttons"] = page.locator("button").count()
            result["dom_inputs"] = page.locator("input").count()
            result["canvases"] = page.locator("canvas").count()
            result["page_errors"] = errors[:3]
            own = [server.pid, *_children(server.pid)]
            chrome = [k for k in _children(os.getpid()) if k not in own]
            c0, b0 = _cpu(own), _cpu(chrome)
            time.sleep(10)
            result["idle_cores_chromium"] = round((_cpu(chrome) - b0) / 10, 2)
            result["idle_cores_server"] = round((_cpu(own) - c0) / 10, 2)
            page.screenshot(path=f"/tmp/teach_{'own' if args.own else 'studio'}_dev.png")
            browser.close()
    finally:
        server.send_signal(2)
        server.wait(10)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
