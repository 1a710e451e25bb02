"""Teaching by demonstration (issue 45): the session, the page's server, the terminal.

What a keyframe records is checked against independent computations: the hand's pose in the
object frame with scipy's rotations (not the package's geometry), the motion a command asks for
against the poses the file holds. The browser page itself: tests/test_teach_browser.py.
"""

from __future__ import annotations

import http.client
import json
import logging
import math
import os
import pty
import re
import select
import socket
import subprocess
import sys
import threading
from io import StringIO
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from keyframe_lfd.dataset import load, save
from keyframe_lfd.environment import Demonstration, Execution, TeachableEnvironment
from keyframe_lfd.sim.skills import get_skill
from keyframe_lfd.sim.skills.close_box import QUAT_DOWN
from keyframe_lfd.sim.teacher import demo_keyframes
from keyframe_lfd.teach import (
    CollisionError,
    TeachingError,
    TeachingSession,
    UnreachableError,
)
from keyframe_lfd.teach.server import (
    MAX_BODY,
    Output,
    Refused,
    TeachingServer,
    parse_command,
    serve,
)
from keyframe_lfd.teach.terminal import Terminal, run_terminal

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------ independent geometry
def _rot(q) -> Rotation:
    q = np.asarray(q, dtype=float)
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])  # scipy: [x, y, z, w]


def object_frame(ee: np.ndarray, obj: np.ndarray) -> np.ndarray:
    """A robot-frame pose in the object's frame, with scipy (not keyframe_lfd.geometry)."""
    r = _rot(obj[3:])
    x, y, z, w = (r.inv() * _rot(ee[3:])).as_quat()
    return np.concatenate([r.inv().apply(ee[:3] - obj[:3]), [w, x, y, z]])


def robot_frame(kf: np.ndarray, obj: np.ndarray) -> np.ndarray:
    r = _rot(obj[3:])
    x, y, z, w = (r * _rot(kf[3:])).as_quat()
    return np.concatenate([obj[:3] + r.apply(kf[:3]), [w, x, y, z]])


def angle_deg(a, b) -> float:
    return math.degrees((_rot(a).inv() * _rot(b)).magnitude())


def assert_same_pose(a: np.ndarray, b: np.ndarray, mm: float = 1e-6, deg: float = 1e-5) -> None:
    assert np.linalg.norm(a[:3] - b[:3]) <= mm * 1e-3, (a, b)
    assert angle_deg(a[3:], b[3:]) <= deg, (a, b)


@pytest.fixture(scope="module")
def session():
    s = TeachingSession("close-box", seed=7)
    yield s
    s.close()


@pytest.fixture
def fresh(session):
    """The module's session with nothing in progress and a new placement."""
    session.discard()
    session.place()
    return session


# ---------------------------------------------------------------------------------- the session
def test_the_simulation_is_a_teachable_environment(session):
    env = session.env
    assert isinstance(env, TeachableEnvironment)
    assert np.array_equal(env.hand_pose(), env.ee_pose())
    z = env.observe()
    assert z.shape == (71,)
    want, _ = env.observe(env.render_overhead())  # the frame form is unchanged
    assert np.array_equal(z, want, equal_nan=True)
    assert env.table_contacts() == []


def test_a_keyframe_is_the_hand_in_the_object_frame_and_what_the_camera_sees(fresh):
    s = fresh
    obj = s.object_pose
    target = np.array([-0.165, 0.0, 0.165, *QUAT_DOWN])  # close the box's approach, box frame
    reached = s.move_hand(target[:3], target[3:], frame="object")
    assert np.linalg.norm(reached[:3] - target[:3]) < 2e-3  # the arm got there (IK, servos)
    assert angle_deg(reached[3:], target[3:]) < 1.0
    hand = s.env.ee_pose()  # the simulator's site pose
    assert_same_pose(s.hand_pose("object"), object_frame(hand, obj))
    assert s.save_keyframe() == 1
    kf = s.keyframes[0]
    assert_same_pose(kf.action, object_frame(hand, obj))
    assert_same_pose(kf.hand_pose, hand)
    assert np.array_equal(kf.goal, s.env.observe(), equal_nan=True)
    # the robot frame and the object frame are the same place
    s.move_hand(robot_frame(target, obj)[:3], robot_frame(target, obj)[3:], frame="robot")
    assert np.linalg.norm(s.hand_pose("object")[:3] - reached[:3]) < 1e-3


def test_fewer_than_two_keyframes_is_refused_and_nothing_is_lost(fresh):
    s = fresh
    with pytest.raises(TeachingError, match="at least 2 keyframes, got 0"):
        s.finish_demonstration()
    s.save_keyframe()
    with pytest.raises(TeachingError, match="at least 2 keyframes, got 1"):
        s.finish_demonstration()
    assert len(s.keyframes) == 1  # kept
    with pytest.raises(TeachingError, match="in progress"):
        s.place()  # the keyframes belong to this placement
    n_before = len(s.demonstrations)
    s.move_hand(s.hand_pose()[:3] + [0.0, 0.0, -0.03])
    s.save_keyframe()
    demo = s.finish_demonstration()
    assert len(demo.action_keyframes) == 2 and len(s.demonstrations) == n_before + 1
    assert s.keyframes == ()
    with pytest.raises(TeachingError, match="place the object anew"):
        s.save_keyframe()  # a finished demonstration used the placement


def test_a_pose_out_of_reach_is_refused_and_the_arm_stays(fresh):
    s = fresh
    s.save_keyframe()
    before = s.hand_pose()
    with pytest.raises(UnreachableError, match="out of reach.*the arm stays"):
        s.move_hand([1.5, 0.0, 0.3])  # 1.5 m from the base: beyond the Panda's 0.85 m
    assert np.array_equal(s.hand_pose(), before)
    assert len(s.keyframes) == 1
    with pytest.raises(ValueError, match="frame"):
        s.move_hand([0.4, 0.0, 0.3], frame="camera")
    with pytest.raises(ValueError, match="position"):
        s.move_hand([0.4, np.nan, 0.3])


def test_a_keyframe_touching_the_table_needs_force(fresh, caplog):
    s = fresh
    pose = s.hand_pose()
    s.move_hand([0.40, 0.20, 0.035], pose[3:])  # the fingertips 1.5 cm into the table
    assert s.table_contacts(), "the fingers should rest on the table"
    with caplog.at_level(logging.WARNING, logger="keyframe_lfd.teach"):
        with pytest.raises(CollisionError, match="in collision with the table.*force"):
            s.save_keyframe()
    assert any("collision with the table" in r.getMessage() for r in caplog.records)
    assert s.keyframes == ()  # not recorded
    assert s.save_keyframe(force=True) == 1
    assert "table" in s.keyframes[0].warnings[0]
    s.move_hand(pose[:3], pose[3:])
    s.save_keyframe()
    demo = s.finish_demonstration()
    assert "table" in demo.info["warnings"][0][0] and demo.info["warnings"][1] == []


def test_grip_on_a_layout_without_a_gripper_says_so(session):
    with pytest.raises(TeachingError, match="no gripper"):
        session.grip(True)


def test_ten_taught_demonstrations_learn_a_skill_that_succeeds(tmp_path, capsys):
    """The scripted teacher's good keyframes (object frame), taught through the session at new
    placements, written, and learned by `keyframe-lfd evaluate --demos`."""
    from keyframe_lfd.cli import main

    out = tmp_path / "taught.h5"
    rng = np.random.default_rng(45)
    with TeachingSession("close-box", seed=45) as s:
        for i in range(10):
            if i:
                s.place()
            good, _ = demo_keyframes(get_skill("close-box"), "good", rng)
            for kf in good:
                s.move_hand(kf[:3], kf[3:], frame="object")
                s.save_keyframe()
            s.finish_demonstration()
        s.write(out)
    data = load(out)
    assert data.skill == "close-box" and data.kind == "person" and len(data.demos) == 10
    for d in data.demos:
        assert d.success, d.reason  # the oracle: the lid was closed
        for ee, action in zip(d.ee_poses, d.action_keyframes, strict=True):
            assert_same_pose(action, object_frame(ee, d.object_pose))
    assert (
        main(["evaluate", "--skill", "close-box", "--demos", str(out), "-n", "10", "--json"]) == 0
    )
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["n"] == 10
    assert result["oracle_success_rate"] >= 0.8, result


def test_learn_and_play_judge_the_learned_skill(tmp_path):
    with TeachingSession("close-box", seed=3) as s:
        with pytest.raises(TeachingError, match="learn the models first"):
            s.play()
        with pytest.raises(TeachingError, match="at least 2 demonstrations"):
            s.learn()
        rng = np.random.default_rng(3)
        for i in range(3):
            if i:
                s.place()
            for kf in demo_keyframes(get_skill("close-box"), "good", rng)[0]:
                s.move_hand(kf[:3], kf[3:], frame="object")
                s.save_keyframe()
            s.finish_demonstration()
        action, goal = s.learn()
        result = s.play(video_fps=5.0, video_size=(160, 120))
        assert result.oracle is not None and isinstance(result.accepted, bool)
        assert result.threshold == goal.threshold
        assert np.allclose(result.keyframes, action.mean_keyframes())
        assert result.frames and result.frames[0].shape == (120, 160 + 160, 3)
        assert s.placement_used  # the next demonstration needs a new placement


# ------------------------------------------------------------------- a robot the person moves
class FakeRobot:
    """A teachable environment with no simulation: the person moves ``pose``."""

    skill = "press-button"

    def __init__(self) -> None:
        self.pose = np.array([0.4, 0.0, 0.3, 0.0, 1.0, 0.0, 0.0])
        self.obj = np.array([0.5, 0.1, 0.0, math.cos(0.2), 0.0, 0.0, math.sin(0.2)])

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        return self.obj.copy()

    def execute(self, keyframes_robot: np.ndarray) -> Execution:
        return Execution(np.zeros((len(keyframes_robot), 4)), keyframes_robot)

    def hand_pose(self) -> np.ndarray:
        return self.pose.copy()

    def observe(self) -> np.ndarray:
        return np.array([*self.pose[:3], 1.0])


def test_any_teachable_environment_records_demonstrations(tmp_path):
    robot = FakeRobot()
    s = TeachingSession(env=robot)
    assert s.skill == "press-button"
    with pytest.raises(TeachingError, match="moved by the person"):
        s.move_hand([0.4, 0.0, 0.2])
    for z in (0.3, 0.2, 0.1):
        robot.pose[2] = z  # the person guides the arm
        s.save_keyframe()
    demo = s.finish_demonstration()
    assert demo.success and "person" in demo.reason  # no oracle: the teacher's word
    for ee, action in zip(demo.ee_poses, demo.action_keyframes, strict=True):
        assert_same_pose(action, object_frame(ee, robot.obj))
    assert np.allclose(demo.goal_keyframes[:, 2], [0.3, 0.2, 0.1])
    with pytest.raises(TeachingError, match="renders no image"):
        s.frame()
    path = s.write(tmp_path / "robot.h5")
    assert load(path).demos[0].rgb.shape[0] == 0
    with pytest.raises(ValueError, match="skill"):
        TeachingSession("close-box", env=robot)
    with pytest.raises(ValueError, match="TeachableEnvironment"):
        TeachingSession(env=object())


def test_the_terminal_records_from_a_robot_the_person_moves(tmp_path):
    robot = FakeRobot()
    s = TeachingSession(env=robot)
    out = Output(tmp_path / "robot.h5", s)
    lines = []
    term = Terminal(s, out, lines.append)
    assert term.line("m 0.4 0 0.2")  # refused: this robot is moved by hand
    assert "moved by the person" in lines[-1]
    assert term.line("")
    robot.pose[:3] = [0.45, 0.05, 0.2]
    assert term.line("")
    assert term.line("d")
    assert load(out.path).demos[0].action_keyframes.shape == (2, 7)
    assert term.line("")
    assert term.line("q")  # a demonstration in progress: asks again
    assert "q again" in lines[-1]
    assert not term.line("q")
    # the same through run_terminal, from a pipe (one command a line)
    stdin, stdout = StringIO("\n\nx\n\n\nd\nq\n"), StringIO()
    assert run_terminal(s, out, stdin=stdin, stdout=stdout) == 2
    assert "discarded" in stdout.getvalue()


# ----------------------------------------------------------------------------- the output file
def _pour_file(path: Path) -> Path:
    demo = Demonstration(
        skill="pour",
        kind="good",
        action_keyframes=np.array([[0, 0, 0.1, 1, 0, 0, 0], [0, 0, 0.2, 1, 0, 0, 0.0]]),
        ee_poses=np.array([[0.5, 0, 0.1, 1, 0, 0, 0], [0.5, 0, 0.2, 1, 0, 0, 0.0]]),
        goal_keyframes=np.zeros((2, 71)),
        object_pose=np.array([0.5, 0, 0, 1, 0, 0, 0.0]),
        rgb=np.zeros((0, 1, 1, 3), np.uint8),
        depth=np.zeros((0, 1, 1), np.float32),
        K=np.eye(3),
        T_cam=np.eye(4),
        success=True,
    )
    return save(path, [demo])


def test_an_existing_output_of_the_same_skill_is_appended_to(tmp_path):
    path = tmp_path / "mine.h5"
    with TeachingSession("close-box", seed=0) as s:
        for _ in range(2):
            s.save_keyframe()
            s.move_hand(s.hand_pose()[:3] + [0.02, 0.0, -0.02])
            s.save_keyframe()
            s.finish_demonstration()
            s.place()
        s.write(path)
    before = load(path).demos
    with TeachingSession("close-box", seed=1) as other:
        out = Output(path, other)
        assert out.n_existing == 2
        other.save_keyframe()
        other.move_hand(other.hand_pose()[:3] + [0.0, 0.03, 0.0])
        other.save_keyframe()
        other.finish_demonstration()
        assert out.write() == 3
    after = load(path).demos
    assert len(after) == 3
    for a, b in zip(before, after[:2], strict=True):  # the old ones unchanged, first
        assert np.array_equal(a.action_keyframes, b.action_keyframes)
        assert np.array_equal(a.goal_keyframes, b.goal_keyframes)


def test_an_existing_output_of_another_skill_is_refused(session, tmp_path):
    path = _pour_file(tmp_path / "pour.h5")
    size = path.stat().st_size
    with pytest.raises(TeachingError, match="pour, not close-box"):
        Output(path, session)
    assert path.stat().st_size == size  # untouched
    # the command line says so, before anything is served
    run = subprocess.run(
        [sys.executable, "-m", "keyframe_lfd.cli", "teach", "--skill", "close-box"]
        + ["--out", str(path), "--terminal"],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert run.returncode == 2, run.stderr
    assert "error:" in run.stderr and "pour, not close-box" in run.stderr


# ----------------------------------------------------------------------------- the server
class Client:
    """Requests to a running server, with the headers its page sends."""

    def __init__(self, server: TeachingServer) -> None:
        self.host, self.port = "127.0.0.1", server.port

    def request(self, method: str, path: str, body: bytes | None = None, **headers: str):
        conn = http.client.HTTPConnection(self.host, self.port, timeout=60)
        try:
            conn.request(method, path, body=body, headers=headers)
            r = conn.getresponse()
            return r.status, r.read()
        finally:
            conn.close()

    def command(self, **cmd) -> dict:
        status, body = self.request(
            "POST", "/command", json.dumps(cmd).encode(), **{"Content-Type": "application/json"}
        )
        assert status == 200, body
        return json.loads(body)


@pytest.fixture
def served(tmp_path, monkeypatch):
    """A server in this process, in a fresh working folder; its output demos/mine.h5."""
    monkeypatch.chdir(tmp_path)
    server = TeachingServer(lambda: TeachingSession("close-box", seed=2), "demos/mine.h5", port=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server, Client(server)
    finally:
        server.shutdown()
        thread.join(10)
        server.close()


def files_under(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


def test_the_server_listens_on_this_machine_only_by_default(served):
    server, client = served
    assert server.http.server_address[0] == "127.0.0.1"
    status, page = client.request("GET", "/")
    assert status == 200 and b"Save keyframe" in page
    status, frame = client.request("GET", "/frame.jpg")
    assert status == 200 and frame[:2] == b"\xff\xd8"  # a JPEG


def test_another_host_only_when_asked_and_with_a_warning(tmp_path):
    printed = []
    n = serve(
        lambda: TeachingSession("close-box", seed=0),
        tmp_path / "x.h5",
        host="0.0.0.0",
        port=0,
        ready=lambda server: threading.Thread(target=server.shutdown).start(),
        echo=printed.append,
    )
    assert n == 0
    assert printed[0].startswith("warning: listening on 0.0.0.0, not only on this machine")
    assert any("open http://0.0.0.0:" in line for line in printed)


def test_malformed_and_oversized_messages_are_refused_and_logged(served, tmp_path, caplog):
    server, client = served
    json_type = {"Content-Type": "application/json"}
    refused = [
        (b"not json", 400, "not a JSON command"),
        (b"[1, 2]", 400, "expected a JSON object"),
        (b'{"cmd": "rm -rf /"}', 400, "unknown command"),
        (b'{"cmd": "keyframe", "path": "/tmp/evil.h5"}', 400, "unknown fields"),
        (b'{"cmd": "move", "axis": "x", "step": "0.01"}', 400, "must be a number"),
        (b'{"cmd": "move", "axis": "x", "step": true}', 400, "must be a number"),
        (b'{"cmd": "move", "axis": "x", "step": NaN}', 400, "not a JSON command"),
        (b'{"cmd": "move", "axis": "x", "step": 1e400}', 400, "must be finite"),
        (b'{"cmd": "move", "axis": "x", "step": 0.5}', 400, "out of range"),
        (b'{"cmd": "move", "axis": "w", "step": 0.01}', 400, "out of range"),
        (b'{"cmd": "move", "axis": "x"}', 400, "missing field"),
        (b'{"cmd": "keyframe", "force": 1}', 400, "must be a bool"),
        (b'{"cmd": "__import__(\\"os\\")"}', 400, "unknown command"),
        (b"\xff\xfe", 400, "not a JSON command"),
        (b"[" * 4000, 400, "not a JSON command"),
        (b" " * (MAX_BODY + 1), 413, "at most"),
    ]
    with caplog.at_level(logging.WARNING, logger="keyframe_lfd.teach.server"):
        for body, status, reason in refused:
            got, reply = client.request("POST", "/command", body, **json_type)
            assert got == status, (body, reply)
            assert reason in json.loads(reply)["error"], (body, reply)
        others = [
            ("POST", "/command", b'{"cmd": "place"}', {"Content-Type": "text/plain"}, 415),
            ("POST", "/state", b'{"cmd": "place"}', json_type, 404),
            ("GET", "/../../etc/passwd", None, {}, 404),
            ("GET", "/demos/mine.h5", None, {}, 404),
            ("GET", "/play/99.jpg", None, {}, 404),
            ("GET", "/state", None, {"Host": "evil.example:80"}, 421),
            ("POST", "/command", b'{"cmd": "place"}', {**json_type, "Origin": "http://evil"}, 403),
            ("POST", "/command", b"x" * 10, {**json_type, "Content-Length": "-5"}, 413),
        ]
        for method, path, body, headers, status in others:
            got, _ = client.request(method, path, body, **headers)
            assert got == status, (method, path, headers)
    warned = [r.getMessage() for r in caplog.records if r.name == "keyframe_lfd.teach.server"]
    assert len(warned) >= len(refused) + len(others)
    assert all("refused" in m for m in warned)
    # a body that never comes, a dropped connection: logged, and the session goes on
    with socket.create_connection(("127.0.0.1", server.port)) as sock:
        sock.sendall(
            b"POST /command HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nContent-Type: application/json"
            b'\r\nContent-Length: 100\r\n\r\n{"cmd": ' % server.port
        )
    # the session is fine and nothing was recorded by any of it
    reply = client.command(cmd="keyframe")
    assert reply["ok"] and reply["message"] == "keyframe 1 saved"
    assert files_under(tmp_path) == set()  # nothing written anywhere
    client.command(cmd="move", axis="z", step=-0.03)
    client.command(cmd="keyframe")
    assert client.command(cmd="finish")["ok"]
    assert files_under(tmp_path) == {"demos/mine.h5"}  # only --out


@given(st.binary(max_size=200))
def test_parse_command_refuses_anything_but_a_command(body):
    try:
        command = parse_command(body)
    except Refused as exc:
        assert exc.status in (400, 413) and exc.reason
    else:  # the rare bytes that are a command are exactly one
        assert command.name in json.loads(body)["cmd"]


def test_a_dropped_connection_loses_nothing(served):
    server, client = served
    client.command(cmd="keyframe")
    client.command(cmd="move", axis="x", step=0.02)
    # a client gone in the middle of a request
    sock = socket.create_connection(("127.0.0.1", server.port))
    sock.sendall(b"POST /command HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n" % server.port)
    sock.close()
    state = json.loads(client.request("GET", "/state")[1])
    assert [k["n"] for k in state["keyframes"]] == [1]  # still there
    reply = client.command(cmd="keyframe")
    assert reply["message"] == "keyframe 2 saved"
    reply = client.command(cmd="finish")
    assert reply["ok"] and reply["state"]["written"] == 1
    demo = load(Path("demos/mine.h5")).demos[0]
    assert np.allclose(demo.ee_poses[1, :3] - demo.ee_poses[0, :3], [0.02, 0, 0], atol=2e-3)


def test_the_server_tells_a_refusal_and_offers_force(served):
    _, client = served
    for _ in range(9):
        client.command(cmd="move", axis="z", step=-0.03)
    reply = client.command(cmd="keyframe")
    assert not reply["ok"] and reply["forceable"] and "table" in reply["message"]
    assert reply["state"]["keyframes"] == []
    reply = client.command(cmd="keyframe", force=True)
    assert reply["ok"] and reply["state"]["keyframes"][0]["warnings"]
    reply = client.command(cmd="finish")
    assert not reply["ok"] and "at least 2 keyframes" in reply["message"]
    assert len(reply["state"]["keyframes"]) == 1


@pytest.mark.slow
def test_learn_and_play_from_the_page(served):
    _, client = served
    for _ in range(2):
        for _ in range(2):
            client.command(cmd="keyframe")
            client.command(cmd="move", axis="z", step=-0.03)
        client.command(cmd="finish")
    reply = client.command(cmd="play")
    play = reply["state"]["play"]
    assert reply["ok"], reply["message"]
    assert play["frames"] > 0 and play["oracle"] in (True, False)
    status, frame = client.request("GET", "/play/0.jpg")
    assert status == 200 and frame[:2] == b"\xff\xd8"
    assert reply["state"]["models"]["action_states"] >= 1


# ----------------------------------------------------------------------------- the terminal
class PseudoTerminal:
    """What a pseudo-terminal printed, read up to each awaited line in turn (what came after
    a match waits for the next call)."""

    def __init__(self, fd: int) -> None:
        self.fd, self.text, self.pos = fd, "", 0

    def expect(self, pattern: str, timeout: float = 180.0) -> str:
        """The text from the last match to the end of this one; ``timeout`` seconds without
        output is a hang (a guard, not a measurement)."""
        regex = re.compile(pattern)
        while (m := regex.search(self.text, self.pos)) is None:
            ready, _, _ = select.select([self.fd], [], [], timeout)
            if not ready:
                raise AssertionError(f"no {pattern!r} in:\n{self.text}")
            try:
                chunk = os.read(self.fd, 4096).decode(errors="replace")
            except OSError:  # the child closed the terminal
                chunk = ""
            if not chunk:
                raise AssertionError(f"ended without {pattern!r}:\n{self.text}")
            self.text += chunk
        seen, self.pos = self.text[self.pos : m.end()], m.end()
        return seen


@pytest.mark.slow
def test_the_terminal_through_a_pseudo_terminal(tmp_path):
    """``keyframe-lfd teach --terminal`` in a pseudo-terminal, the simulation standing in for
    the robot: keys at once (cbreak), ``o X Y Z Q`` lines move the hand."""
    out = tmp_path / "terminal.h5"
    master, slave = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "keyframe_lfd.cli", "teach", "--terminal"]
        + ["--skill", "close-box", "--out", str(out), "--seed", "4"],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        cwd=tmp_path,
        env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
        close_fds=True,
    )
    os.close(slave)
    term = PseudoTerminal(master)
    try:
        term.expect(r"keys: Enter keyframe")
        good = get_skill("close-box").script("good")
        for kf in good:  # the teacher's good keyframes, object frame
            os.write(master, ("o " + " ".join(f"{v:.6f}" for v in kf) + "\r").encode())
            term.expect(r"(?m)^hand at .*\(object frame\)")
            os.write(master, b"\r")
            term.expect(r"keyframe \d saved.*\n")
        os.write(master, b"d")  # at once, no Enter
        text = term.expect(r"new placement")
        assert "demonstration finished (4 keyframes; success" in text
        os.write(master, b"\r")
        term.expect(r"keyframe 1 saved.*\n")
        os.write(master, b"x")
        term.expect(r"discarded .* \(1 keyframes\)")
        os.write(master, b"\ro 0 0 0.3\r")  # a keyframe at home, then 30 cm above the box
        term.expect(r"keyframe 1 saved.*\n")
        term.expect(r"(?m)^hand at .*\(object frame\)")
        os.write(master, b"\rd")
        term.expect(r"holds 2")
        os.write(master, b"\r")
        term.expect(r"keyframe 1 saved")
        os.write(master, b"q")
        term.expect(r"q again")
        os.write(master, b"q")
        term.expect(r"terminal.h5: 2 demonstrations")
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
    data = load(out)
    assert len(data.demos) == 2
    first, second = data.demos
    assert first.success
    assert first.action_keyframes.shape == (4, 7) and second.action_keyframes.shape == (2, 7)
    for kf, got in zip(good, first.action_keyframes, strict=True):
        # where the hand got to: the press keyframe is 5 mm into the lid (it stops on it)
        assert np.linalg.norm(kf[:3] - got[:3]) < 0.012 and angle_deg(kf[3:], got[3:]) < 3.0
    for d in data.demos:
        for ee, action in zip(d.ee_poses, d.action_keyframes, strict=True):
            assert_same_pose(action, object_frame(ee, d.object_pose))
    assert np.allclose(second.action_keyframes[1, :3], [0, 0, 0.3], atol=2e-3)


# ------------------------------------------------------------------ the command line, the viewer
def test_the_native_viewer_needs_a_display(tmp_path, monkeypatch, capsys):
    from keyframe_lfd.cli import main
    from keyframe_lfd.teach.native import KEYS, command_for_key

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    code = main(
        ["teach", "--skill", "close-box", "--out", str(tmp_path / "x.h5")] + ["--viewer", "native"]
    )
    assert code == 2
    assert "needs a display" in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()
    assert command_for_key(257).name == "keyframe" and command_for_key(999) is None
    for name, args in KEYS.values():  # every key is a command the page could send
        parse_command(json.dumps({"cmd": name, **args}).encode())
