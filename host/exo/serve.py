"""`exo serve`'s session: one process owns the port and shares the arm with every
client on a Unix domain socket (see exo.session_link for the wire).

- Every board frame goes to every client, in the board's order, with the board's seq:
  a client that falls more than CLIENT_BUFFER bytes behind misses frames, and its own
  link counts them from the seq gaps (nothing is dropped silently).
- One client controls at a time: the first motion request (MOVE, SEGMENT, REPLACE,
  START, RESUME, CLEAR, parameter changes) takes control, which is kept until the client
  releases it or disconnects; the others' motion requests are refused, naming the
  holder. STOP, HOLD, PARAM_GET and GET_STATS are open to every client.
- A controlling client that disconnects while the arm moves or holds: the session
  sends STOP, so the arm decelerates smoothly to rest.
- Every client is told the controller's current goal (exo.serve_goal): where a motion
  request the board accepted sends the arm, who sent it and why, until it ends.
- The session's own Arm keeps the board's host-silence watchdog fed (heartbeat),
  scales the simulator's host timeout once for everyone and puts it back on exit.

Transport: asyncio streams with msgpack. asyncio is in the standard library and one
ordered byte stream per client keeps each reply behind the frames the board sent
before it; msgpack is a small, well-kept binary serializer (bytes and floats exact,
no schema to keep in step). ZeroMQ would need a second socket for the fan-out, and
its PUB socket drops frames without saying which."""
from __future__ import annotations

import asyncio
import collections
import functools
import os
import socket
import struct
from pathlib import Path
from typing import Any, Callable

import msgpack

from . import protocol as P
from .link import LinkError, LinkLost, LinkTimeout, Nak, VersionMismatch
from .motion import HOLDING, MOVING
from .serve_goal import GOAL_REQUESTS, Goals
from .session import Arm

CLIENT_BUFFER = 8 << 20     # bytes a client may fall behind before it misses frames
CONTROL = {"MOVE", "SEGMENT", "REPLACE", "START", "RESUME", "CLEAR", "PARAM_SET", "PARAM_SAVE", "PARAM_DEFAULTS"}
OPEN = {"STOP", "HOLD", "PARAM_GET", "GET_STATS"}


def _pack(obj: dict[str, Any]) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


class Client:
    """One connected client: who it is and what it missed."""

    def __init__(self, number: int, writer: asyncio.StreamWriter) -> None:
        self.number = number
        self.writer = writer
        self.pid = _peer_pid(writer)
        self.name = "?"
        self.ready = False          # frames go out only after the welcome
        self.missed = 0

    def words(self) -> str:
        return f"client {self.number} ({self.name}, pid {self.pid})"

    def send(self, data: bytes) -> bool:
        """Queue bytes for the client; False (not sent) if it is too far behind."""
        if self.writer.is_closing():
            return True                     # leaving: nothing it could still miss
        if self.writer.transport.get_write_buffer_size() > CLIENT_BUFFER:
            return False
        self.writer.write(data)
        return True


def _peer_pid(writer: asyncio.StreamWriter) -> int:
    sock = writer.get_extra_info("socket")
    try:
        creds = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
        return struct.unpack("3i", creds)[0]
    except (OSError, AttributeError):
        return 0


class Server:
    """Shares `arm` (a session on the port itself) on the Unix socket at sock_path."""

    def __init__(self, arm: Arm, sock_path: Path, name: str, say: Callable[[str], None] = print) -> None:
        self.arm = arm
        self.link = arm.link
        self.sock_path = Path(sock_path)
        self.name = name
        self.say = say
        self.clients: list[Client] = []
        self.controller: Client | None = None
        self.lost: str | None = None
        self._count = 0
        self._frames: collections.deque = collections.deque()
        self._flush_due = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._done: asyncio.Future | None = None
        self.goals = Goals(arm.kin, arm.n)

    # -- running
    async def run(self, ready: Callable[[], None] | None = None) -> None:
        """Serve until stop() or until the link is lost (then self.lost says how)."""
        self._loop = asyncio.get_running_loop()
        self._done = self._loop.create_future()
        unhook = self.link.on_frame(self._on_frame)
        unsubscribe = self.link.subscribe(self.goals.on_telemetry)
        old = os.umask(0o177)               # the socket is born 0600: only this user reaches the arm
        try:
            server = await asyncio.start_unix_server(self._serve_client, path=str(self.sock_path))
        finally:
            os.umask(old)
        os.chmod(self.sock_path, 0o600)
        try:
            if ready is not None:
                ready()
            if self.link.lost is not None:
                self._on_lost()
            await self._done
        finally:
            unhook()
            unsubscribe()
            server.close()
            for c in list(self.clients):
                c.writer.close()
            await server.wait_closed()

    def stop(self) -> None:
        """From any thread: end run()."""
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._finish)

    def _finish(self) -> None:
        if self._done is not None and not self._done.done():
            self._done.set_result(None)

    # -- board frames (reader thread -> event loop, in order, in batches)
    def _on_frame(self, fr: P.Frame | None, host_time: float) -> None:
        self._frames.append((fr, host_time))
        if not self._flush_due and self._loop is not None:
            self._flush_due = True
            self._loop.call_soon_threadsafe(self._flush)

    def _flush(self) -> None:
        self._flush_due = False
        batch: list[bytes] = []
        lost = False
        while self._frames:
            fr, h = self._frames.popleft()
            if fr is None:
                lost = True
                break
            batch.append(_pack({"op": "f", "v": fr.version, "t": fr.type, "s": fr.seq, "p": fr.payload, "h": h}))
        if batch:
            data = b"".join(batch)          # one write per client for all the frames that came meanwhile
            for c in self.clients:
                if c.ready and not c.send(data):
                    c.missed += len(batch)
        self._tell_goal(self.goals.check())
        if lost:
            self._on_lost()

    def _on_lost(self) -> None:
        self.lost = str(self.link.lost)
        data = _pack({"op": "lost", "text": self.lost})
        for c in self.clients:
            c.send(data)
        self._finish()

    def _note(self, text: str, request: str = "") -> None:
        """Said on stderr and to every client (request: the request it is about)."""
        self.say(f"exo serve: {text}")
        self._to_all(_pack({"op": "note", "text": text, "request": request}))

    def _tell_goal(self, notice: dict[str, Any] | None) -> None:
        """A goal notice (exo.serve_goal) to every client."""
        if notice is not None:
            self._to_all(_pack(notice))

    def _to_all(self, data: bytes) -> None:
        for c in self.clients:
            if c.ready:
                c.send(data)

    # -- clients
    async def _serve_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._count += 1
        c = Client(self._count, writer)
        self.clients.append(c)
        unpacker = msgpack.Unpacker(raw=False)
        tasks: set[asyncio.Task] = set()
        try:
            while True:
                data = await reader.read(1 << 16)
                if not data:
                    break
                unpacker.feed(data)
                for m in unpacker:
                    op = m.get("op") if isinstance(m, dict) else None
                    if op == "hello":
                        self._welcome(c, m)
                    elif op == "req":
                        t = asyncio.ensure_future(self._request(c, m))   # a STOP need not wait behind a MOVE
                        tasks.add(t)
                        t.add_done_callback(tasks.discard)
                    elif op == "stats":
                        c.send(_pack({"op": "reply", "id": m.get("id"), "name": "SESSION_STATS", "seq": 0,
                                      "fields": self.stats(c)}))
                    elif op == "release" and self.controller is c:
                        self.controller = None
                        self.say(f"exo serve: {c.words()} released control")
        except (ConnectionError, OSError):
            pass
        except Exception as e:            # not the session's wire (msgpack refused it): drop that client
            self.say(f"exo serve: {c.words()} sent what is not the session's protocol ({type(e).__name__}: {e}); "
                     "disconnected")
        finally:
            self.clients.remove(c)
            await self._gone(c)
            writer.close()

    def stats(self, c: Client) -> dict[str, Any]:
        """The session's own counts: frames from the board and lost on the port, and what
        this client missed because it fell behind."""
        return {"frames_received": self.link.frames_received, "lost_frames": self.link.lost_frames,
                "telemetry_dropped": self.link.telemetry_dropped, "clients": len(self.clients),
                "client_missed": c.missed, "controller": self.controller.words() if self.controller else None}

    def _welcome(self, c: Client, m: dict[str, Any]) -> None:
        c.name, c.pid = str(m.get("name", "?")), c.pid or int(m.get("pid", 0))
        configured = {name: value for name, value in self.arm.configured.items()}
        c.send(_pack({"op": "welcome", "info": _plain(self.arm.info), "port": self.link.device,
                      "session": self.name, "client": c.number, "notes": list(self.arm.notes),
                      "configured": configured, "controller": self.controller.words() if self.controller else None,
                      "goal": self.goals.current}))
        c.ready = True

    async def _request(self, c: Client, m: dict[str, Any]) -> None:
        rid, name = m.get("id"), str(m.get("name"))
        if name in CONTROL:
            if self.controller is None:
                self.controller = c
                self.say(f"exo serve: {c.words()} has control")
            elif self.controller is not c:
                c.send(_pack({"op": "error", "id": rid, "kind": "control",
                              "text": f"{name} refused: {self.controller.words()} controls the arm (any client "
                                      "may stop or hold it; motion waits until that client ends or releases "
                                      "control)"}))
                return
        elif name not in OPEN:
            c.send(_pack({"op": "error", "id": rid, "kind": "refused",
                          "text": f"{name} is not a request a session client can make"}))
            return
        if name in ("STOP", "HOLD") and c is not self.controller:
            self._note(f"{c.words()} sent {name}", name)
        call = functools.partial(self.link.request, name, timeout=m.get("timeout"), retries=m.get("retries"),
                                 version=m.get("version", P.VERSION), **(m.get("fields") or {}))
        notice = None
        try:
            msg = await asyncio.get_running_loop().run_in_executor(None, call)
            out = {"op": "reply", "id": rid, "name": msg.name, "seq": msg.seq, "fields": _plain(msg.fields)}
            if name in ("PARAM_SET", "PARAM_DEFAULTS") and msg.name == "ACK":
                changed = P.PARAMS_BY_ID.get((m.get("fields") or {}).get("param"), {}).get("name") \
                    if name == "PARAM_SET" else None
                if name == "PARAM_DEFAULTS" or changed is not None:
                    await asyncio.get_running_loop().run_in_executor(None, self.arm.params_changed, changed)
            if msg.name == "ACK":
                notice = self._goal_change(c, name, m, msg.seq)
        except Nak as e:
            out = {"op": "nak", "id": rid, "status": e.status, "joint": e.joint}
        except LinkLost as e:
            out = {"op": "error", "id": rid, "kind": "lost", "text": str(e)}
        except LinkTimeout as e:
            out = {"op": "error", "id": rid, "kind": "timeout", "text": str(e)}
        except VersionMismatch as e:
            out = {"op": "error", "id": rid, "kind": "version", "text": str(e)}
        except (LinkError, ValueError, TypeError, KeyError) as e:
            out = {"op": "error", "id": rid, "kind": "refused", "text": f"{name}: {e}"}
        c.send(_pack(out))
        if notice is not None:
            self._tell_goal(notice)

    def _goal_change(self, c: Client, name: str, m: dict[str, Any], seq: int) -> dict[str, Any] | None:
        """What an accepted request does to the goal: its notice, or None."""
        if name in GOAL_REQUESTS:
            t = self.link.last_telemetry
            return self.goals.accepted(name, m.get("fields") or {}, m.get("goal"), c.number, c.words(), seq,
                                       None if t is None else t["state"])
        if name in ("STOP", "CLEAR"):
            return self.goals.cleared(f"{c.words()} sent {name}")
        return None

    async def _gone(self, c: Client) -> None:
        if c.missed:
            self.say(f"exo serve: {c.words()} left; it missed {c.missed} frames (it fell behind)")
        if self.controller is not c:
            return
        self.controller = None
        t = self.link.last_telemetry
        if t is not None and t["state"] in (MOVING, HOLDING) and self.link.lost is None:
            self._note(f"{c.words()} left while the arm was {P.state_name(t['state'])}: stopping it", "STOP")
            try:
                await asyncio.get_running_loop().run_in_executor(None, self.link.stop)
            except LinkError as e:
                self.say(f"exo serve: the stop failed: {e}")
                return
            self._tell_goal(self.goals.cleared(f"{c.words()} left: the session stopped the arm"))


def _plain(x: Any) -> Any:
    """Numbers, strings, lists and dicts only (what msgpack carries)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if hasattr(x, "tolist"):
        return x.tolist()
    return x
