"""The teaching page: a small HTTP server of the standard library around one session.

``keyframe-lfd teach`` serves one page (``page.html``, next to this module) with real buttons
and keyboard shortcuts. The page sends each command as a small JSON object (``POST
/command``), polls the session's state (``GET /state``) and shows the rendered view
(``GET /frame.jpg``; a played execution's views are ``GET /play/<i>.jpg``). Why our own page
and not MuJoCo Studio's: docs/decisions/teaching.md.

One thread owns the session (a single-worker executor: the simulation's OpenGL contexts are
bound to the thread that made them); the request handlers only queue commands and read what the
worker left after the last one (the state and the JPEG of the view).

Security
--------
The server writes a file, so:

- it listens on 127.0.0.1 unless given another host (:func:`serve` prints a warning then); it
  answers only requests addressed to the host it serves (the ``Host`` header: no DNS
  rebinding) and commands only from its own page (an ``Origin``, if sent, must be its own,
  and a command must be ``application/json``, which a page of another site cannot send
  without the server's consent);
- nothing a request carries becomes a file path, a shell word or code: the paths served are a
  fixed set, a command is one of :data:`COMMANDS` with exactly its fields, each of a fixed
  type and range (:func:`parse_command`); the output file is the one given to
  :class:`Output`;
- a malformed or oversized request (more than :data:`MAX_BODY` bytes, a body that never comes)
  is refused with a logged reason (logger ``keyframe_lfd.teach.server``, level warning), and
  the session goes on.
"""

from __future__ import annotations

import http.server
import ipaddress
import json
import logging
import math
import re
import socket
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from keyframe_lfd.geometry import quat_from_axis_angle, quat_multiply
from keyframe_lfd.io import jsonable
from keyframe_lfd.teach.session import PlayResult, TeachingError, TeachingSession

__all__ = [
    "COMMANDS",
    "MAX_BODY",
    "Command",
    "CommandRunner",
    "Output",
    "TeachingServer",
    "parse_command",
    "serve",
]

logger = logging.getLogger(__name__)

#: The largest command body accepted, bytes (a command is a few dozen).
MAX_BODY = 4096
#: The longest translation and rotation of one step (m, rad), and of one drag (pixels).
MAX_STEP = 0.05
MAX_TURN = math.radians(30.0)
MAX_DRAG = 2000.0
#: Each command and its fields: name -> (type, check). A command has exactly these fields.
COMMANDS: dict[str, dict[str, tuple[type, Callable[[Any], bool]]]] = {
    "move": {
        "axis": (str, lambda v: v in ("x", "y", "z")),
        "step": (float, lambda v: abs(v) <= MAX_STEP),
    },
    "rotate": {
        "axis": (str, lambda v: v in ("x", "y", "z")),
        "step": (float, lambda v: abs(v) <= MAX_TURN),
    },
    "drag": {
        "dx": (float, lambda v: abs(v) <= MAX_DRAG),
        "dy": (float, lambda v: abs(v) <= MAX_DRAG),
    },
    "home": {},
    "keyframe": {"force": (bool, lambda v: True)},
    "finish": {},
    "discard": {},
    "place": {},
    "learn": {},
    "play": {"sample": (bool, lambda v: True)},
}
#: The fields a command may leave out, and their values.
DEFAULTS: dict[str, dict[str, Any]] = {"keyframe": {"force": False}, "play": {"sample": False}}
#: The side view's size in the page (the overhead camera's image is shown beside it).
VIEW_SIZE = (480, 360)
#: Views per second of simulated time kept of a played execution.
PLAY_FPS = 10.0
_PLAY_FRAME = re.compile(r"/play/(\d{1,4})\.jpg")


class Refused(ValueError):
    """A request refused before it reached the session: an HTTP status and the reason."""

    def __init__(self, status: int, reason: str) -> None:
        super().__init__(reason)
        self.status, self.reason = status, reason


@dataclass(frozen=True)
class Command:
    """One command of the page, checked.

    Attributes
    ----------
    name : str
        One of :data:`COMMANDS`.
    args : dict
        Its fields (defaults filled in), of the types :data:`COMMANDS` gives.
    """

    name: str
    args: dict[str, Any]


def parse_command(body: bytes) -> Command:
    """Check a command's body: a JSON object ``{"cmd": NAME, ...fields}`` (:data:`COMMANDS`).

    Parameters
    ----------
    body : bytes
        At most :data:`MAX_BODY` bytes of UTF-8 JSON.

    Returns
    -------
    Command

    Raises
    ------
    Refused
        Status 413 for a body too long, 400 for anything else that is not exactly a command:
        not UTF-8 JSON, not an object, an unknown command, a missing, unknown or ill-typed
        field, a number that is not finite or out of range. The reason names what was wrong.
    """
    if len(body) > MAX_BODY:
        raise Refused(413, f"a command of {len(body)} bytes, more than {MAX_BODY}")
    try:
        text = body.decode("utf-8")
        message = json.loads(text, parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # RecursionError: [[[[...
        raise Refused(400, f"not a JSON command: {_short(exc)}") from None
    if not isinstance(message, dict):
        raise Refused(400, f"expected a JSON object, got {type(message).__name__}")
    name = message.get("cmd")
    if not isinstance(name, str) or name not in COMMANDS:
        raise Refused(400, f"unknown command {_short(name)}; expected one of {sorted(COMMANDS)}")
    spec = COMMANDS[name]
    args = dict(DEFAULTS.get(name, {}))
    unknown = sorted(set(message) - {"cmd", *spec})
    if unknown:
        raise Refused(400, f"{name}: unknown fields {[_short(k) for k in unknown]}")
    for key, (kind, ok) in spec.items():
        if key not in message:
            if key in args:
                continue
            raise Refused(400, f"{name}: missing field {key!r}")
        value = message[key]
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise Refused(400, f"{name}: {key} must be a number, got {_short(value)}")
            value = float(value)
            if not math.isfinite(value):
                raise Refused(400, f"{name}: {key} must be finite, got {value}")
        elif type(value) is not kind:
            raise Refused(400, f"{name}: {key} must be a {kind.__name__}, got {_short(value)}")
        if not ok(value):
            raise Refused(400, f"{name}: {key} out of range: {_short(value)}")
        args[key] = value
    return Command(name, args)


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number JSON allows")


def _short(value: object, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class Output:
    """The file a session's demonstrations go to: named once (the command line), written
    after every finished demonstration, atomically.

    An existing file is appended to: its demonstrations are read into the session
    (:meth:`TeachingSession.load`) after checking they are of the session's skill.

    Parameters
    ----------
    path : str or PathLike
        Its folder is made if missing.
    session : TeachingSession

    Raises
    ------
    TeachingError
        A file of another skill or layout.
    ValueError
        A file that is not a dataset, or a path that is a folder.
    """

    def __init__(self, path: str | Path, session: TeachingSession) -> None:
        self.path = Path(path)
        self.session = session
        if self.path.is_dir():
            raise ValueError(f"--out {self.path}: a folder, expected a file")
        self.n_existing = session.load(self.path) if self.path.exists() else 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        #: Demonstrations in the file now (as the last write left it).
        self.n_written = self.n_existing

    def write(self) -> int:
        """Write every demonstration of the session; return how many the file holds."""
        self.session.write(self.path)
        self.n_written = len(self.session.demonstrations)
        return self.n_written


class CommandRunner:
    """The page's (and the native viewer's) commands over one session and its output file.

    Parameters
    ----------
    session : TeachingSession
    output : Output
        Written after every finished demonstration.

    Attributes
    ----------
    home : array, shape (7,)
        The hand's pose at the last placement (``home`` goes back there).
    last_play : PlayResult or None
        The last ``play``'s result.
    """

    def __init__(self, session: TeachingSession, output: Output) -> None:
        self.session, self.output = session, output
        self.home = session.hand_pose()
        self.last_play: PlayResult | None = None
        self._learned_from = -1  # how many demonstrations the models were learned from

    def run(self, command: Command) -> str:
        """Execute a command; what it did, in words.

        Raises
        ------
        TeachingError
            The session's refusals (the message says what to do).
        """
        s, a = self.session, command.args
        if command.name == "move":
            target = s.hand_pose()
            target[{"x": 0, "y": 1, "z": 2}[a["axis"]]] += a["step"]
            s.move_hand(target[:3], target[3:])
            return f"hand moved {a['step'] * 1000:+.0f} mm along {a['axis']}"
        if command.name == "rotate":
            pose = s.hand_pose()
            axis = np.eye(3)[{"x": 0, "y": 1, "z": 2}[a["axis"]]]
            quat = quat_multiply(quat_from_axis_angle(axis, a["step"]), pose[3:])
            s.move_hand(pose[:3], quat)
            return f"hand turned {math.degrees(a['step']):+.0f} deg about {a['axis']}"
        if command.name == "drag":
            pose = s.hand_pose()
            s.move_hand(pose[:3] + view_delta(s.env, pose[:3], a["dx"], a["dy"]), pose[3:])
            return "hand dragged"
        if command.name == "home":
            s.move_hand(self.home[:3], self.home[3:])
            return "hand back at its start"
        if command.name == "keyframe":
            n = s.save_keyframe(force=a["force"])
            return f"keyframe {n} saved" + (" (forced)" if a["force"] else "")
        if command.name == "finish":
            demo = s.finish_demonstration()
            n = self.output.write()
            verdict = "success" if demo.success else "failure"
            self.place()
            return (
                f"demonstration {n} finished ({len(demo.action_keyframes)} keyframes; oracle: "
                f"{verdict}, {demo.reason}) and written to {self.output.path.name}; new placement"
            )
        if command.name == "discard":
            n = s.discard()
            self.place()
            return f"discarded the demonstration in progress ({n} keyframes); new placement"
        if command.name == "place":
            self.place()
            return "new placement"
        if command.name == "learn":
            action, goal = s.learn()
            self._learned_from = len(s.demonstrations)
            return (
                f"learned from {len(s.demonstrations)} demonstrations: action model of "
                f"{action.n_states} states, goal model of {goal.hmm.n_states} (tau_s "
                f"{goal.threshold:.1f})"
            )
        if command.name == "play":
            if s.keyframes:
                s.play()  # refuses, with the reason
            if s.action_model is None or self._learned_from != len(s.demonstrations):
                s.learn()  # from every demonstration so far
                self._learned_from = len(s.demonstrations)
            result = s.play(rng=None, sample=a["sample"], video_fps=PLAY_FPS, video_size=VIEW_SIZE)
            self.last_play = result
            oracle = {True: "success", False: "failure", None: "no oracle"}[result.oracle]
            goal = "accepts" if result.accepted else "rejects"
            return (
                f"played the learned skill: oracle {oracle} ({result.reason}); the goal model "
                f"{goal} it (log-likelihood {result.log_likelihood:.1f}, tau_s "
                f"{result.threshold:.1f})"
            )
        raise AssertionError(command.name)  # parse_command admits no other

    def place(self) -> None:
        """A new placement; the hand's pose there is where ``home`` returns to."""
        self.session.place()
        self.home = self.session.hand_pose()


# ------------------------------------------------------------------------------- the worker
class TeachingServer:
    """The page's server: one session, its output file, and the HTTP server in front.

    Parameters
    ----------
    make_session : callable
        ``make_session() -> TeachingSession``, called in the worker thread (which then owns
        the session and its renderers).
    out : path
        The output file (:class:`Output`).
    host : str
        The interface to listen on (default the loopback).
    port : int
        0: a free port.
    """

    def __init__(
        self,
        make_session: Callable[[], TeachingSession],
        out: str | Path,
        host: str = "127.0.0.1",
        port: int = 8000,
    ) -> None:
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="teaching-session")
        self._lock = threading.Lock()
        self._state: dict[str, Any] = {}
        self._frame = b""
        self._play: list[bytes] = []
        self._version = 0
        self._log: list[str] = []
        try:
            self.runner: CommandRunner = self._worker.submit(
                self._start, make_session, out
            ).result()
        except BaseException:
            self._worker.shutdown(wait=True)
            raise
        self.session, self.output = self.runner.session, self.runner.output
        try:
            self.http = _HTTPServer((host, port), _Handler, self)
        except BaseException:
            self._worker.submit(self.session.close).result()
            self._worker.shutdown(wait=True)
            raise
        self.host, self.port = host, int(self.http.server_address[1])

    @property
    def url(self) -> str:
        """Where the page is."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    # the worker thread ------------------------------------------------------------------
    def _start(self, make_session: Callable[[], TeachingSession], out: str | Path):
        session = make_session()
        try:
            output = Output(out, session)
        except BaseException:
            session.close()
            raise
        self.runner = CommandRunner(session, output)
        if output.n_existing:
            self._note(f"appending to {output.path.name}: {output.n_existing} demonstrations")
        self._refresh()
        return self.runner

    def _note(self, message: str) -> None:
        self._log = [*self._log[-9:], message]

    def _run(self, command: Command) -> dict[str, Any]:
        """Execute one command in the worker; the reply (``ok``, ``message``, ``state``)."""
        try:
            message = self.runner.run(command)
            ok, forceable = True, False
        except ValueError as exc:  # a refusal the person can act on (TeachingError)
            message, ok = str(exc), False
            forceable = command.name == "keyframe" and "force" in message
            logger.info("%s refused: %s", command.name, message)
        self._note(message)
        if command.name == "play" and ok and self.runner.last_play is not None:
            self._play = [_jpeg(f) for f in self.runner.last_play.frames]
        self._refresh()
        with self._lock:
            return {"ok": ok, "message": message, "forceable": forceable, "state": self._state}

    def _refresh(self) -> None:
        """The state and the view after a command (in the worker)."""
        s = self.runner.session
        try:
            image = mark_keyframes(s.frame(*VIEW_SIZE), s, VIEW_SIZE)
            frame = _jpeg(image)
        except TeachingError:
            frame = b""
        play = self.runner.last_play
        models = None
        if s.action_model is not None:
            models = {
                "action_states": s.action_model.n_states,
                "goal_states": s.goal_model.hmm.n_states,
                "threshold": s.goal_model.threshold,
            }
        state = {
            "skill": s.skill,
            "out": self.runner.output.path.name,
            "demonstrations": len(s.demonstrations),
            "written": self.runner.output.n_written,
            "keyframes": [
                {"n": i + 1, "pose": k.action.tolist(), "warnings": list(k.warnings)}
                for i, k in enumerate(s.keyframes)
            ],
            "hand": {"robot": s.hand_pose().tolist(), "object": s.hand_pose("object").tolist()},
            "object_pose": s.object_pose.tolist(),
            "table_contacts": s.table_contacts(),
            "placement_used": s.placement_used,
            "models": models,
            "play": None
            if play is None
            else {
                "oracle": play.oracle,
                "reason": play.reason,
                "accepted": play.accepted,
                "log_likelihood": play.log_likelihood,
                "threshold": play.threshold,
                "frames": len(self._play),
                "fps": PLAY_FPS,
            },
            "log": list(self._log),
        }
        with self._lock:
            self._version += 1
            state["version"] = self._version
            self._state = jsonable(state)  # type: ignore[assignment]
            self._frame = frame

    # the handlers' side -----------------------------------------------------------------
    def command(self, command: Command, timeout: float = 600.0) -> dict[str, Any]:
        """Run a command in the worker and wait for its reply."""
        return self._worker.submit(self._run, command).result(timeout=timeout)

    def state(self) -> dict[str, Any]:
        with self._lock:
            return self._state

    def frame(self) -> bytes:
        with self._lock:
            return self._frame

    def play_frame(self, i: int) -> bytes | None:
        with self._lock:
            return self._play[i] if 0 <= i < len(self._play) else None

    # life ------------------------------------------------------------------------------
    def serve_forever(self) -> None:
        """Answer requests until :meth:`shutdown` (or Ctrl-C in the calling thread)."""
        self.http.serve_forever(poll_interval=0.2)

    def shutdown(self) -> None:
        """Stop answering (from another thread than :meth:`serve_forever`'s)."""
        self.http.shutdown()

    def close(self) -> None:
        """Close the socket and the session (its renderers, in the worker)."""
        self.http.server_close()
        self._worker.submit(self.session.close).result()
        self._worker.shutdown(wait=True)


def _jpeg(image: np.ndarray) -> bytes:
    import imageio.v3 as iio

    return iio.imwrite("<bytes>", np.ascontiguousarray(image), extension=".jpg", quality=85)


# ---------------------------------------------------------------------------- the side view
def _side_camera(env: Any) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The side camera's position (3,), rotation (3, 3) (columns: its x, y, z axes; it looks
    along -z) and vertical field of view (rad), or None without one."""
    model, data = getattr(env, "model", None), getattr(env, "data", None)
    if model is None or data is None:
        return None
    try:
        cam = model.camera("side")
    except KeyError:
        return None
    i = cam.id
    return (
        np.array(data.cam_xpos[i]),
        np.array(data.cam_xmat[i]).reshape(3, 3),
        math.radians(float(model.cam_fovy[i])),
    )


def view_delta(env: Any, at: np.ndarray, dx: float, dy: float, height: int = VIEW_SIZE[1]):
    """The translation (3,), robot frame, of a drag of ``(dx, dy)`` pixels in the side view
    (``height`` pixels high) of a point at ``at``: in the camera's image plane, at that
    point's depth.

    Raises
    ------
    TeachingError
        An environment without the simulation's side camera.
    """
    cam = _side_camera(env)
    if cam is None:
        raise TeachingError("dragging moves the hand in the simulation's side view; use the keys")
    pos, R, fovy = cam
    depth = max(0.05, float((np.asarray(at) - pos) @ -R[:, 2]))
    per_pixel = 2.0 * depth * math.tan(fovy / 2) / height
    return per_pixel * (dx * R[:, 0] - dy * R[:, 1])


def mark_keyframes(image: np.ndarray, session: TeachingSession, size: tuple[int, int]):
    """The view with the keyframes of the demonstration in progress marked on its side view
    (yellow squares), where the environment has the side camera."""
    cam = _side_camera(session.env)
    if cam is None or not session.keyframes:
        return image
    pos, R, fovy = cam
    w, h = size
    f = (h / 2) / math.tan(fovy / 2)
    out = np.array(image, copy=True)
    for k in session.keyframes:
        p = R.T @ (k.hand_pose[:3] - pos)
        if p[2] >= -1e-3:
            continue
        u, v = int(round(w / 2 + f * p[0] / -p[2])), int(round(h / 2 - f * p[1] / -p[2]))
        for r, colour in ((6, (40, 40, 40)), (4, (255, 220, 0))):
            rows = slice(min(h, max(0, v - r)), min(h, max(0, v + r + 1)))
            out[rows, min(w, max(0, u - r)) : min(w, max(0, u + r + 1))] = colour
    return out


# ------------------------------------------------------------------------------ HTTP
class _HTTPServer(http.server.ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, address: tuple[str, int], handler: type, app: TeachingServer) -> None:
        self.app = app
        self.address_family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
        super().__init__(address, handler)


def _page() -> bytes:
    return resources.files("keyframe_lfd.teach").joinpath("page.html").read_bytes()


class _Handler(http.server.BaseHTTPRequestHandler):
    """The fixed routes; every refusal is logged with its reason."""

    server: _HTTPServer
    timeout = 10.0  # seconds a request may take to arrive (a stalled client is dropped)
    protocol_version = "HTTP/1.1"
    server_version = "keyframe-lfd-teach"
    sys_version = ""

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the base's name
        logger.debug("%s %s", self.address_string(), format % args)

    def log_error(self, format: str, *args: Any) -> None:  # noqa: A002
        text = format % args
        if text.startswith("Request timed out"):  # an idle kept-alive connection, closed
            logger.debug("closed an idle connection from %s", self.address_string())
            return
        logger.warning("refused a request from %s: %s", self.address_string(), text)

    # helpers
    def _send(self, status: int, body: bytes, content_type: str, cache: bool = False) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "max-age=3600" if cache else "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("X-Frame-Options", "DENY")
        self.send_header(
            "Content-Security-Policy",
            "default-src 'none'; img-src 'self'; script-src 'unsafe-inline'; "
            "style-src 'unsafe-inline'; connect-src 'self'; base-uri 'none'; form-action 'none'",
        )
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, obj: Any) -> None:
        self._send(status, json.dumps(obj).encode(), "application/json")

    def _refuse(self, status: int, reason: str, close: bool = False) -> None:
        logger.warning("refused a request from %s: %s", self.client_address[0], reason)
        if close:
            self.close_connection = True
        try:
            self._json(status, {"ok": False, "error": reason})
        except OSError:  # the client is gone
            pass

    def _check_host(self) -> bool:
        """Only requests addressed to this server (DNS rebinding is refused)."""
        app = self.server.app
        host = (self.headers.get("Host") or "").strip().lower()
        allowed = {f"{h}:{app.port}" for h in _host_names(app.host)}
        if host not in allowed:
            self._refuse(421, f"a request for host {_short(host)}, not this server", close=True)
            return False
        origin = self.headers.get("Origin")
        if origin is not None and origin.lower() != f"http://{host}":
            self._refuse(403, f"a request from the page of {_short(origin)}", close=True)
            return False
        return True

    # routes
    def do_GET(self) -> None:  # noqa: N802 - the base's name
        if not self._check_host():
            return
        app = self.server.app
        path = urlsplit(self.path).path
        if path in ("/", "/index.html"):
            self._send(200, _page(), "text/html; charset=utf-8")
        elif path == "/state":
            self._json(200, app.state())
        elif path == "/frame.jpg":
            frame = app.frame()
            if frame:
                self._send(200, frame, "image/jpeg")
            else:
                self._refuse(404, "this environment renders no view")
        elif (match := _PLAY_FRAME.fullmatch(path)) is not None:
            frame = app.play_frame(int(match.group(1)))
            if frame is None:
                self._refuse(404, f"no view {match.group(1)} of the last play")
            else:
                self._send(200, frame, "image/jpeg", cache=False)
        elif path == "/favicon.ico":
            self._send(204, b"", "image/x-icon")
        else:
            self._refuse(404, f"no page {_short(path)}")

    do_HEAD = do_GET

    def do_POST(self) -> None:  # noqa: N802
        if not self._check_host():
            return
        if urlsplit(self.path).path != "/command":
            self._refuse(404, f"no command at {_short(self.path)}", close=True)
            return
        kind = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
        if kind != "application/json":
            self._refuse(415, f"a command of type {_short(kind)}, expected application/json", True)
            return
        try:
            length = int(self.headers.get("Content-Length", ""))
        except ValueError:
            self._refuse(411, "a command without a valid Content-Length", close=True)
            return
        if length < 0 or length > MAX_BODY:
            # not read: the connection is closed instead
            self._refuse(413, f"a command of {length} bytes, at most {MAX_BODY}", close=True)
            return
        try:
            body = self.rfile.read(length)
        except (TimeoutError, OSError) as exc:
            logger.warning("dropped a request from %s: %s", self.client_address[0], exc)
            self.close_connection = True
            return
        if len(body) < length:
            logger.warning(
                "dropped a request from %s: %d of %d bytes came",
                self.client_address[0],
                len(body),
                length,
            )
            self.close_connection = True
            return
        try:
            command = parse_command(body)
        except Refused as exc:
            self._refuse(exc.status, exc.reason)
            return
        try:
            reply = self.server.app.command(command)
        except Exception as exc:  # a fault of the session: reported, the server goes on
            logger.exception("command %s failed", command.name)
            reply = {"ok": False, "message": f"{type(exc).__name__}: {exc}", "state": None}
        self._json(200, reply)

    def handle_one_request(self) -> None:
        try:
            super().handle_one_request()
        except (TimeoutError, ConnectionError) as exc:
            logger.warning("dropped a connection from %s: %s", self.client_address[0], exc)
            self.close_connection = True


def _host_names(host: str) -> set[str]:
    """The names a browser may put in ``Host`` for a server bound to ``host``."""
    names = {host.lower(), f"[{host.lower()}]"}
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        return names
    if ip.is_loopback:
        names |= {"localhost", "127.0.0.1", "[::1]"}
    if ip.is_unspecified:  # every interface: any name of this machine
        names |= {"localhost", "127.0.0.1", "[::1]", socket.gethostname().lower()}
        try:
            names |= {a[4][0] for a in socket.getaddrinfo(socket.gethostname(), None)}
        except OSError:
            pass
    return names


def is_loopback(host: str) -> bool:
    """Whether ``host`` is this machine only (127.0.0.0/8, ::1, ``localhost``)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def serve(
    make_session: Callable[[], TeachingSession],
    out: str | Path,
    host: str = "127.0.0.1",
    port: int = 8000,
    ready: Callable[[TeachingServer], None] | None = None,
    echo: Callable[[str], None] = print,
) -> int:
    """Serve the teaching page until Ctrl-C; return how many demonstrations the file holds.

    Prints the page's URL (and, for a host other than the loopback, a warning); every
    finished demonstration is written to ``out`` at once.

    Parameters
    ----------
    make_session : callable
        Makes the session (in the worker thread).
    out : path
    host, port : str, int
    ready : callable, optional
        Called with the server once it listens.
    echo : callable
        Where the URL and the warning are printed.
    """
    server = TeachingServer(make_session, out, host=host, port=port)
    try:
        if not is_loopback(host):
            echo(
                f"warning: listening on {host}, not only on this machine: anyone who can reach "
                f"port {server.port} can move the robot and write demonstrations to {out}"
            )
        echo(f"teaching {server.session.skill}: open {server.url} (Ctrl-C to stop)")
        if ready is not None:
            ready(server)
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            pass
        n = server.output.n_written
        echo(f"{out}: {n} demonstrations")
        return n
    finally:
        server.close()
