"""The teaching page's screenshot for the documentation (docs/site/teach_screenshot.png).

Serves ``keyframe-lfd teach`` for close the box in this process (an output file in a temporary
folder), opens the page in headless Chromium (Debian's ``chromium``, as tests/browser.py),
teaches part of a demonstration with the page's buttons (two keyframes on the way to the lid)
and saves the page, reduced to a palette PNG.

    python scripts/teach_screenshot.py [--out docs/site/teach_screenshot.png]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs/site/teach_screenshot.png")
    args = ap.parse_args()
    from PIL import Image
    from playwright.sync_api import expect, sync_playwright

    from keyframe_lfd.teach import TeachingSession
    from keyframe_lfd.teach.server import TeachingServer

    with tempfile.TemporaryDirectory() as tmp:
        server = TeachingServer(
            lambda: TeachingSession("close-box", seed=3), Path(tmp) / "d.h5", port=0
        )
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(
                    executable_path="/usr/bin/chromium", args=["--no-sandbox", "--headless"]
                )
                page = browser.new_page(viewport={"width": 1360, "height": 760})
                page.goto(server.url)
                expect(page.locator("#connection")).to_have_text("connected")

                def click(selector: str, status: str) -> None:
                    page.click(selector)
                    expect(page.locator("#status")).to_contain_text(status)
                    expect(page.locator("#btn-keyframe")).to_be_enabled()

                page.select_option("#step", "0.05")
                click("#move-x-plus", "along x")
                click("#move-z-minus", "along z")
                click("#btn-keyframe", "keyframe 1")
                click("#move-x-plus", "along x")
                click("#move-z-minus", "along z")
                click("#btn-keyframe", "keyframe 2")
                expect(page.locator("#view")).to_have_js_property("naturalWidth", 960)
                shot = Path(tmp) / "page.png"
                page.screenshot(path=str(shot), full_page=True)
                browser.close()
        finally:
            server.shutdown()
            thread.join(10)
            server.close()
        image = Image.open(shot).convert("RGB")
        image = image.resize((image.width * 3 // 4, image.height * 3 // 4), Image.LANCZOS)
        image.quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(args.out, optimize=True)
    print(f"wrote {args.out} ({args.out.stat().st_size // 1024} KiB)")


if __name__ == "__main__":
    main()
