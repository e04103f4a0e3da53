"""The client side of an `exo serve` session: a Link whose board is the session.

SessionLink has Link's interface (requests, telemetry, events, counters), so exo.Arm,
the CLI, the GUI and a gaze streamer run on it unchanged. The session forwards every
frame the board sends, with the board's own seq and the time it arrived, so this
link's lost_frames counts exactly what this client did not receive; its requests
are carried out by the session's own Link (retries, stop-and-wait) and answered with
the board's reply. The session refuses motion requests while another client holds
control (NotInControl); STOP, HOLD and reading are open to every client.

Wire: msgpack objects on a Unix stream socket, one map each with an "op":
  client -> session: hello {pid, name}, req {id, name, fields, timeout, retries, version, goal}, release
  session -> client: welcome {info, port, session, notes, configured, client, goal}, f {v, t, s, p, h} (a
  board frame), reply {id, name, seq, fields}, nak {id, status, joint}, error {id, kind, text},
  note {text}, goal {goal, why} (exo.serve_goal), lost {text}

A motion request may carry "goal": what the client says the motion is for ({label, hand,
q, gaze}, see goal_meta); the session tells every client the resulting goal."""
from __future__ import annotations

import os
import socket
import sys
import threading
import time
from contextlib import contextmanager
from typing import Any, Callable, Iterator

import msgpack

from . import protocol as P
from .link import Link, LinkError, LinkLost, LinkTimeout, Nak, VersionMismatch
from .serve_goal import GOAL_REQUESTS

ANSWER_SLACK = 5.0     # wall s beyond the session's own retries before a request is given up


class SessionRefused(LinkError):
    """The session refused a request (nothing reached the board)."""
    refusal = True          # exo.Arm says it as Refused (exit status 2)


class NotInControl(SessionRefused):
    """Another client of the session controls the arm (the message names it)."""


class _NoPort:
    """Stands where Link keeps its serial port: the session owns the real one."""

    def close(self) -> None:
        pass


ERRORS = {"timeout": LinkTimeout, "control": NotInControl, "lost": LinkLost, "version": VersionMismatch,
          "refused": SessionRefused}


class SessionLink(Link):
    """A Link to the board through a running session (see exo.sessions.find)."""

    shared = True

    def __init__(self, session: dict[str, Any], *, timeout: float = 0.25, retries: int = 4,
                 handshake_timeout: float = 5.0, client_name: str | None = None) -> None:
        self.session = session
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self._sock.connect(session["socket"])
        except OSError as e:
            self._sock.close()
            raise LinkError(f"cannot reach the session {session.get('name')} at {session['socket']}: {e}; "
                            "is `exo serve` still running?") from None
        self._unpacker = msgpack.Unpacker(raw=False)
        self._send_lock = threading.Lock()
        self._answers: dict[int, tuple[threading.Event, list]] = {}
        self._next_id = 0
        self._welcomed = threading.Event()
        self.welcome: dict[str, Any] = {}
        self.session_notes: list[tuple[float, str, str]] = []   # (host time, request or "", text)
        self._note_cbs: list = []
        self.goal: dict[str, Any] | None = None    # the controller's current goal (exo.serve_goal), None: none
        self._goal_cbs: list = []
        self._goal_meta = threading.local()
        super().__init__(session["port"], timeout=timeout, retries=retries, heartbeat=None, handshake=False,
                         serial_port=_NoPort())
        self.device = session["port"]
        try:
            self._send({"op": "hello", "pid": os.getpid(), "name": client_name or _command_line()})
            if not self._welcomed.wait(handshake_timeout):
                raise LinkTimeout(f"the session at {session['socket']} did not answer within "
                                  f"{handshake_timeout:g} s")
            if self.lost is not None:
                raise self.lost
            info = dict(self.welcome["info"])
            self.n_joints = int(info["n_joints"])
            self._info = info
        except BaseException:
            self.close()
            raise

    # -- the socket
    def _send(self, obj: dict[str, Any]) -> None:
        data = msgpack.packb(obj, use_bin_type=True)
        with self._send_lock:
            try:
                self._sock.sendall(data)
            except OSError as e:
                self._lose(ConnectionError(f"the session stopped ({e})"))
                raise self.lost from None

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(1 << 16)
            except OSError as e:
                if not self._stop.is_set():
                    self._lose(ConnectionError(f"the session stopped ({e})"))
                return
            if not data:
                if not self._stop.is_set():
                    self._lose(ConnectionError(f"the session {self.session.get('name')} "
                                               f"(pid {self.session.get('pid')}) ended"))
                return
            self._unpacker.feed(data)
            for m in self._unpacker:
                self._on_message(m)

    def _on_message(self, m: dict[str, Any]) -> None:
        op = m.get("op")
        if op == "f":
            self._on_frame(P.Frame(m["v"], m["t"], m["s"], m["p"]), m["h"])
        elif op in ("reply", "nak", "error"):
            waiter = self._answers.get(m.get("id"))
            if waiter is not None:
                waiter[1].append(m)
                waiter[0].set()
        elif op == "welcome":
            self.welcome = m
            self.goal = m.get("goal")
            self._welcomed.set()
        elif op == "goal":
            self.goal = m.get("goal")
            self._call(self._goal_cbs, {"goal": self.goal, "why": str(m.get("why", ""))})
        elif op == "note":
            self.session_notes.append((time.monotonic(), str(m.get("request", "")), m["text"]))
            del self.session_notes[:-100]
            self._call(self._note_cbs, m["text"])
        elif op == "lost":
            self._lose(LinkError(m["text"]))
            self._welcomed.set()

    def _lose(self, e: BaseException) -> None:
        super()._lose(e)
        for ev, box in list(self._answers.values()):
            if not ev.is_set():
                box.append({"op": "error", "kind": "lost", "text": str(self.lost)})
                ev.set()

    def _deliver(self, req_seq: int, reply: Any) -> None:
        """Replies reach the requester as 'reply' messages; the copies every client sees are ignored."""

    def close(self) -> None:
        self._stop.set()
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        super().close()
        self._sock.close()

    # -- requests, carried out by the session
    def request(self, name: str, *, timeout: float | None = None, retries: int | None = None,
                version: int = P.VERSION, **fields: Any) -> P.Message:
        spec = P.MESSAGES[name]
        if spec.dir != "host":
            raise LinkError(f"{name} is a board message, not a request")
        if self.lost is not None:
            raise self.lost
        timeout = self.timeout if timeout is None else timeout
        retries = self.retries if retries is None else retries
        ev, box = threading.Event(), []
        with self._send_lock:
            rid = self._next_id
            self._next_id += 1
        self._answers[rid] = (ev, box)
        req = {"op": "req", "id": rid, "name": name, "fields": fields, "timeout": timeout, "retries": retries,
               "version": version}
        meta = getattr(self._goal_meta, "meta", None)
        if meta is not None and name in GOAL_REQUESTS:
            req["goal"] = meta
        try:
            self._send(req)
            if not ev.wait(timeout * (retries + 1) + ANSWER_SLACK):
                raise LinkTimeout(f"the session did not answer {name} in time: is `exo serve` stuck?")
        finally:
            self._answers.pop(rid, None)
        m = box[0]
        if m["op"] == "reply":
            return P.Message(m["name"], m["seq"], m["fields"])
        if m["op"] == "nak":
            raise Nak(name, m["status"], m["joint"])
        raise ERRORS.get(m.get("kind"), LinkError)(m["text"])

    def session_stats(self) -> dict[str, Any]:
        """The session's counts (frames it received from the board, lost on the port, what
        this client missed by falling behind, who controls)."""
        ev, box = threading.Event(), []
        with self._send_lock:
            rid = self._next_id
            self._next_id += 1
        self._answers[rid] = (ev, box)
        try:
            self._send({"op": "stats", "id": rid})
            if not ev.wait(5.0):
                raise LinkTimeout("the session did not answer a stats request")
        finally:
            self._answers.pop(rid, None)
        if box[0]["op"] != "reply":
            raise LinkError(box[0].get("text", "session stats failed"))
        return dict(box[0]["fields"])

    def on_note(self, callback) -> Any:
        """callback(text) for each note of the session (another client's STOP or HOLD...)."""
        self._note_cbs.append(callback)
        return lambda: self._note_cbs.remove(callback)

    def on_goal(self, callback: Callable[[dict], None]) -> Callable[[], None]:
        """callback({"goal": goal or None, "why": text}) whenever the session's goal changes
        (from the reader thread); self.goal is the current one."""
        self._goal_cbs.append(callback)
        return lambda: self._goal_cbs.remove(callback)

    @contextmanager
    def goal_meta(self, label: str | None = None, hand: Any = None, q: Any = None,
                  gaze: Any = None) -> Iterator[None]:
        """Within the block, this thread's motion requests tell the session what they are for:
        a label ("gaze fixation"), the hand target (m), the final joint target (rad; a
        replan's first segment ends short of it) and the gaze point (m) behind it."""
        meta = {k: _plain_list(v) for k, v in (("label", label), ("hand", hand), ("q", q), ("gaze", gaze))
                if v is not None}
        old = getattr(self._goal_meta, "meta", None)
        self._goal_meta.meta = meta
        try:
            yield
        finally:
            self._goal_meta.meta = old

    def release_control(self) -> None:
        """Let another client of the session move the arm (control is taken by the first
        motion request and otherwise kept until this client disconnects)."""
        self._send({"op": "release"})

    def send_raw(self, wire: bytes) -> None:
        raise LinkError("raw bytes cannot go through a session: stop `exo serve` to use the port directly")

    def _beat_loop(self) -> None:
        """The session heartbeats the board."""


def _plain_list(v: Any) -> Any:
    """A numpy array or sequence as a list of floats (msgpack carries no arrays); text as it is."""
    if isinstance(v, str):
        return v
    return [float(x) for x in v]


def _command_line() -> str:
    """What this client is, for the others' messages: 'exo move 10 20 30', 'gaze.py'."""
    argv = list(sys.argv) or ["python"]
    head = os.path.basename(argv[0])
    if head in ("exo", "cli.py", "__main__.py", "-m", "-c"):
        head = "exo" if head != "-c" else "python -c"
    return " ".join([head, *argv[1:]])[:120]
