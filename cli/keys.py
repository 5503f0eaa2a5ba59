"""Single key presses from the terminal, for `palro teach record` and `palro reward --keys`.

Works in a plain terminal and over SSH (termios cbreak: no desktop, no root,
no global keyboard hook) and from a pipe, so a script can drive it too.
Arrow keys arrive as escape sequences and are returned as "up", "down",
"left", "right"; the end of a pipe as "eof".
"""

from __future__ import annotations

import os
import select
import sys
import termios
import time
import tty

_ARROWS = {b"[A": "up", b"[B": "down", b"[C": "right", b"[D": "left", b"OA": "up", b"OB": "down",
           b"OC": "right", b"OD": "left"}


class TerminalKeys:
    """Single key presses from stdin: cbreak on a terminal, bytes from a pipe."""

    def __init__(self):
        self.fd = sys.stdin.fileno()
        self._saved = None
        self.eof = False

    def __enter__(self):
        if os.isatty(self.fd):
            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)  # keys arrive at once; Ctrl-C still signals
        return self

    def __exit__(self, *exc):
        if self._saved is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)

    def _ready(self, timeout: float) -> bool:
        return bool(select.select([self.fd], [], [], timeout)[0])

    def read(self, timeout: float) -> str | None:
        """The next key within `timeout` s, or None."""
        if self.eof:
            time.sleep(timeout)
            return None
        if not self._ready(timeout):
            return None
        ch = os.read(self.fd, 1)
        if not ch:
            self.eof = True
            return "eof"
        if ch == b"\x1b":  # an escape sequence follows at once, or it was the Esc key
            seq = b""
            while len(seq) < 2 and self._ready(0.02):
                seq += os.read(self.fd, 1)
            return _ARROWS.get(seq, "esc")
        return ch.decode("utf-8", "replace")
