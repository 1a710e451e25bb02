"""The teaching page in headless Chromium (issue 45): demonstrations recorded by acting on the
page alone -- its buttons and keys, no call into the session -- read back from the file.

The server runs as a person starts it (``keyframe-lfd teach``, tests/teaching.py); Chromium is
tests/browser.py's, each page closed at the end of its test (an open page keeps Chromium busy).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from keyframe_lfd.dataset import load
from teaching import teach_server

expect = pytest.importorskip("playwright.sync_api").expect
pytestmark = pytest.mark.slow


def _rot(q: np.ndarray) -> Rotation:
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])  # scipy: [x, y, z, w]


def _object_frame(ee: np.ndarray, obj: np.ndarray) -> np.ndarray:
    """A robot-frame pose in the object's frame, with scipy (not the package's geometry)."""
    r_obj = _rot(obj[3:])
    pos = r_obj.inv().apply(ee[:3] - obj[:3])
    x, y, z, w = (r_obj.inv() * _rot(ee[3:])).as_quat()
    q = np.array([w, x, y, z])
    return np.concatenate([pos, q if q[0] >= 0 else -q])


def _same_rotation(a: np.ndarray, b: np.ndarray, tol_deg: float = 0.1) -> bool:
    return math.degrees((_rot(a).inv() * _rot(b)).magnitude()) < tol_deg


def side_camera() -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The side camera of the close-the-box scene: position, image x axis, viewing direction
    (robot frame) and vertical field of view (rad), from a model of the scene."""
    import mujoco

    from keyframe_lfd.sim.scene import build_model
    from keyframe_lfd.sim.skills import get_skill

    model = build_model(get_skill("close-box"))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)  # the cameras' poses too
    cam = model.camera("side").id
    R = data.cam_xmat[cam].reshape(3, 3)
    return data.cam_xpos[cam].copy(), R[:, 0].copy(), -R[:, 2], math.radians(model.cam_fovy[cam])


def _open(context, url: str):
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("console", lambda m: m.type == "error" and errors.append(m.text))
    page.goto(url)
    expect(page.locator("#connection")).to_have_text("connected")
    return page, errors


def _status(page) -> str:
    return page.locator("#status").inner_text()


def _wait_status(page, text: str) -> None:
    # locator assertions, not wait_for_function: the page's CSP allows no eval
    expect(page.locator("#status")).to_contain_text(text)
    expect(page.locator("#btn-keyframe")).to_be_enabled()


def _table(page) -> list[list[float]]:
    rows = page.locator("#keyframes tr")
    return [
        [float(c) for c in rows.nth(i).locator("td").all_inner_texts()[1:]]
        for i in range(rows.count())
    ]


def test_two_demonstrations_from_the_page_alone(browser_page, tmp_path):
    out = tmp_path / "demos" / "mine.h5"
    with teach_server(tmp_path, "--skill", "close-box", "--out", "demos/mine.h5") as served:
        page, errors = _open(browser_page, served.url)
        try:
            assert page.locator("#skill").inner_text() == "close-box"
            assert page.locator("#demos").inner_text() == "0"
            # the view is an image of the scene: side view and overhead camera
            # the side view (480 x 360) beside the overhead camera's, scaled to its height
            expect(page.locator("#view")).to_have_js_property("naturalWidth", 960)

            # demonstration 1 with the buttons: keyframe, 3 x 2 cm down, keyframe, yaw +5 deg,
            # keyframe, finish
            page.click("#btn-keyframe")
            _wait_status(page, "keyframe 1 saved")
            page.select_option("#step", "0.02")
            for _ in range(3):
                page.click("#move-z-minus")
                _wait_status(page, "hand moved -20 mm along z")
            page.click("#btn-keyframe")
            _wait_status(page, "keyframe 2 saved")
            page.click("#turn-z-plus")  # 5 deg (the default turn)
            _wait_status(page, "hand turned +5 deg about z")
            page.click("#btn-keyframe")
            _wait_status(page, "keyframe 3 saved")
            shown_1 = _table(page)
            assert len(shown_1) == 3
            page.click("#btn-finish")
            _wait_status(page, "demonstration 1 finished")
            assert page.locator("#demos").inner_text() == "1"
            assert page.locator("#written").inner_text() == "1"
            assert page.locator("#keyframes tr").count() == 0
            assert out.is_file()  # written at once

            # demonstration 2 with the keys: Enter, 2 x ArrowRight (1 cm), Enter, ...
            page.select_option("#step", "0.01")
            page.locator("body").click(position={"x": 5, "y": 5})  # the focus off the select
            page.keyboard.press("Enter")
            _wait_status(page, "keyframe 1 saved")
            for _ in range(2):
                page.keyboard.press("ArrowRight")
                _wait_status(page, "hand moved +10 mm along x")
            page.keyboard.press("Enter")
            _wait_status(page, "keyframe 2 saved")
            shown_2 = _table(page)
        finally:
            page.close()  # the connection drops in the middle of demonstration 2

        # a new page: the demonstration in progress is still there, nothing was lost
        page, errors_2 = _open(browser_page, served.url)
        try:
            expect(page.locator("#keyframes tr")).to_have_count(2)
            assert _table(page) == shown_2
            page.locator("body").click(position={"x": 5, "y": 5})
            page.keyboard.press("PageUp")  # +1 cm along y
            _wait_status(page, "hand moved +10 mm along y")
            page.keyboard.press("Enter")
            _wait_status(page, "keyframe 3 saved")
            # a drag of 20 pixels to the right in the side view (the hand follows it), a keyframe
            box = page.locator("#view").bounding_box()
            scale = 960 / page.locator("#view").evaluate("img => img.clientWidth")  # image px
            page.mouse.move(box["x"] + 200, box["y"] + 150)
            page.mouse.down()
            page.mouse.move(box["x"] + 210, box["y"] + 150)
            page.mouse.move(box["x"] + 220, box["y"] + 150)
            page.mouse.up()
            _wait_status(page, "hand dragged")
            page.keyboard.press("Enter")
            _wait_status(page, "keyframe 4 saved")
            shown_2 = _table(page)
            page.keyboard.press("d")
            _wait_status(page, "demonstration 2 finished")
            assert page.locator("#demos").inner_text() == "2"
        finally:
            page.close()
        assert errors == [] and errors_2 == []
    assert "refused" not in served.output

    data = load(out)
    assert data.skill == "close-box" and len(data.demos) == 2
    first, second = data.demos
    assert [len(d.action_keyframes) for d in data.demos] == [3, 4]
    for d in data.demos:
        assert d.kind == "person" and d.rgb.shape == (len(d.action_keyframes), 240, 320, 3)
        # the action keyframes are the hand's poses in the object frame (independently)
        for ee, action in zip(d.ee_poses, d.action_keyframes, strict=True):
            want = _object_frame(ee, d.object_pose)
            assert np.allclose(action[:3], want[:3], atol=1e-9)
            assert _same_rotation(action[3:], want[3:], 1e-6)
    # what the buttons and keys asked for, in the robot frame (the arm reaches within 3 mm)
    ee = first.ee_poses
    assert np.allclose(ee[1, :3] - ee[0, :3], [0, 0, -0.06], atol=3e-3)
    turn = _rot(ee[2, 3:]) * _rot(ee[1, 3:]).inv()
    assert math.isclose(math.degrees(turn.magnitude()), 5.0, abs_tol=0.5)
    assert abs(turn.as_rotvec()[2]) > 0.99 * turn.magnitude()  # about z
    ee = second.ee_poses
    assert np.allclose(ee[1, :3] - ee[0, :3], [0.02, 0, 0], atol=3e-3)
    assert np.allclose(ee[2, :3] - ee[1, :3], [0, 0.01, 0], atol=3e-3)
    # the drag: along the side camera's image x, at the hand's depth (the camera from the scene)
    pos, right, forward, fovy = side_camera()
    depth = (ee[2, :3] - pos) @ forward
    want = 20 * scale * 2 * depth * math.tan(fovy / 2) / 360 * right  # the view is 360 high
    assert np.allclose(ee[3, :3] - ee[2, :3], want, atol=3e-3), (ee[3] - ee[2], want)
    # the page showed what was recorded (mm and 3 decimals)
    for shown, d in ((shown_1, first), (shown_2, second)):
        got = np.array(shown)
        assert np.allclose(got[:, :3], 1000 * d.action_keyframes[:, :3], atol=0.51)
        assert np.allclose(np.abs(got[:, 3:]), np.abs(d.action_keyframes[:, 3:]), atol=6e-4)
