"""A take taught by hand, driven by key presses: the logic behind `palro teach record NAME`.

The robot is compliant (teach mode) while a person moves its limbs; keys
start, save, discard or quit. The CLI reads keys and renders; this class
decides what each key does to the recorder, so the same logic serves any
front end (a terminal, a pipe, a test).

    r / space   start; while recording: discard and start again (re-record)
    s / Enter   stop and save, then done
    d           discard the take, stay ready
    q / eof     quit (a take in progress is saved first, by `finish`)
"""

from __future__ import annotations

from palro.v1 import recorder_pb2
from palro_svc.recorder.client import RecorderClient

HELP = "r/space start (again: re-record)   s/Enter save   d discard   q quit"


class HandTake:
    def __init__(self, recorder: RecorderClient, name: str, *, notes: str = "", tags=(), overwrite: bool = False,
                 max_duration_s: float = 0.0, teach_mode: bool = True):
        self.rc = recorder
        self.name = name
        self._start_args = dict(method="kinesthetic", notes=notes, tags=list(tags), overwrite=overwrite,
                                max_duration_s=max_duration_s)
        self.recording = False
        self.saved: recorder_pb2.TakeMeta | None = None
        self.done = False
        self.message = "teach mode: move the limbs, then press r" if teach_mode else "press r to start"

    def on_key(self, key: str | None) -> None:
        """Act on one key (None: no key this tick)."""
        if key in ("r", " "):
            if self.recording:
                self.rc.stop(discard=True)
                self.message = "discarded; recording again"
            else:
                self.message = "recording"
            self.rc.start(self.name, **self._start_args)
            self.recording = True
        elif key in ("s", "\n", "\r") and self.recording:
            self.saved, self.recording, self.done = self.rc.stop().last, False, True
        elif key == "d" and self.recording:
            self.rc.stop(discard=True)
            self.recording, self.message = False, "discarded; press r to record again"
        elif key in ("q", "eof"):
            self.done = True

    def on_status(self, status: recorder_pb2.RecorderStatus | None) -> None:
        """The recorder's latest status: a take it ended itself (max duration) is saved."""
        if self.recording and status is not None and not status.recording and status.last.name == self.name \
                and status.last.created_ns:
            self.saved, self.recording, self.done = status.last, False, True

    def finish(self) -> recorder_pb2.TakeMeta | None:
        """Quit or Ctrl-C with a take in progress: keep it. Returns what was saved."""
        if self.recording:
            self.saved, self.recording = self.rc.stop().last, False
        return self.saved
