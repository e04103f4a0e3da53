"""The gaze loop: samples from a source through the intent pipeline, each accepted
target handed to the arm's streamer (planned and sent as any stream target). If the
stream is lost, a moving arm is stopped smoothly and GazeLost says why."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

from .intent import GazeEvent, Intent
from .source import StreamLost

GAZE_LABEL = "gaze fixation"     # what a session's other clients (the GUI) are told a target is


class GazeLost(RuntimeError):
    """The gaze stream was lost; the arm was stopped if it moved."""
    exit_status = 1


@dataclass
class GazeRun:
    arm: Any                                   # exo.api.Arm
    source: Any                                # read(timeout) -> [GazeSample]; StreamLost
    intent: Intent
    streamer: Any                              # exo.api.Streamer
    on_event: Callable[[GazeEvent], None] | None = None
    events: list = field(default_factory=list)
    samples: int = 0
    dwell_done_at: list = field(default_factory=list)    # host monotonic time each target was handed over

    def step(self, timeout: float = 0.05) -> None:
        """Read what came, feed it, hand targets over. StreamLost -> stop, GazeLost."""
        try:
            batch = self.source.read(timeout)
        except StreamLost as e:
            self._lost(str(e))
        for s in batch:
            self.samples += 1
            for ev in self.intent.feed(s.t, s.p):
                self.events.append(ev)
                if ev.kind == "target":
                    self.dwell_done_at.append(time.monotonic())
                    label = GAZE_LABEL + (" (projected into reach)" if ev.projected else "")
                    self.streamer.target({"p": ev.p.tolist(), "label": label, "gaze": ev.gaze.tolist()})
                if self.on_event is not None:
                    self.on_event(ev)

    def run(self, duration: float | None = None) -> None:
        """Until `duration` wall s have passed (None: until the stream is lost or Ctrl-C)."""
        end = None if duration is None else time.monotonic() + duration
        if self.intent.current is None and self.arm.kin is not None:
            self.intent.current = self.arm.kin.fk(self.arm.q_ref)    # looking at the hand sends nothing
        while end is None or time.monotonic() < end:
            self.step()
            if self.streamer._error is not None:
                raise self.streamer._error

    def _lost(self, why: str) -> None:
        moving = self.arm._moving()
        self.streamer.__exit__(GazeLost, None, None)      # drop what has not been sent
        if moving:
            self.arm.stop()
            st = self.arm.status()
            raise GazeLost(f"gaze stream lost: {why}; the arm was stopped smoothly mid-move ({st.state})")
        raise GazeLost(f"gaze stream lost: {why}; the arm was at rest")
