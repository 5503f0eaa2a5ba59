"""Enrolment input: a user's recordings of each phrase, from files or the microphone (issue 16).

The recordings fine-tune the keyword model (`kws.enroll`); the result is
stored under the data dir (`kws.user_path`) and used by `palro listen --user NAME`.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Callable

import numpy as np

from palro_svc.errors import BadRequest, NotFound
from palro_svc.voice.audio import Microphone, read_wav

MIN_PER_PHRASE = 3


def _phrase_of_name(name: str, phrases: list[str]) -> str | None:
    """"raise-both-hands_2.wav" / "raise_both_hands-2.wav" -> "raise both hands"."""
    stem = re.sub(r"[-_ ]*\d+$", "", Path(name).stem)
    words = " ".join(re.split(r"[-_ ]+", stem.lower())).strip()
    return words if words in phrases else None


def collect_files(phrases: list[str], given: list[Path], directory: Path | None) -> dict[str, list[np.ndarray]]:
    """PHRASE=FILE items and/or a directory of PHRASE_N.wav files, at least
    MIN_PER_PHRASE per phrase of the vocabulary."""
    out: dict[str, list[np.ndarray]] = {p: [] for p in phrases}
    for item in given:
        text = str(item)
        if "=" not in text:
            raise BadRequest(f"enroll: {text!r}: give PHRASE=FILE, e.g. --wav 'good=good1.wav'")
        phrase, file = text.split("=", 1)
        phrase = " ".join(phrase.lower().split())
        if phrase not in out:
            raise BadRequest(f"enroll: {phrase!r} is not a phrase of the vocabulary ({', '.join(phrases)})")
        out[phrase].append(read_wav(Path(file)))
    if directory is not None:
        directory = Path(directory)
        if not directory.is_dir():
            raise NotFound(f"no such directory: {directory}")
        for f in sorted(directory.glob("*.wav")):
            phrase = _phrase_of_name(f.name, phrases)
            if phrase is None:
                raise BadRequest(f"enroll: {f.name}: name the files PHRASE_N.wav, one of: "
                                 + ", ".join(p.replace(" ", "-") for p in phrases))
            out[phrase].append(read_wav(f))
    short = [f"{p!r} ({len(v)})" for p, v in out.items() if len(v) < MIN_PER_PHRASE]
    if short:
        raise BadRequest(f"enroll: at least {MIN_PER_PHRASE} recordings of each phrase are needed; "
                         f"too few of {', '.join(short)}")
    return out


class _Capture:
    """Stands in for a recogniser in the segmenter: keeps each utterance's audio."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.done: list[np.ndarray] = []

    def begin(self) -> None:
        self._buf: list[np.ndarray] = []

    def feed(self, x: np.ndarray) -> None:
        self._buf.append(np.asarray(x, np.float32))

    def finish(self, start_s: float = 0.0, end_s: float = 0.0):
        from palro_svc.voice.recognizer import Result

        self.done.append(np.concatenate(self._buf) if self._buf else np.zeros(0, np.float32))
        return Result("", "", "", 0.0, 0.0, False, "captured", start_s, end_s, 0)


def record_phrases(phrases: list[str], repeats: int, device: str | None,
                   prompt: Callable[[str, int], None], timeout_s: float = 15.0) -> dict[str, list[np.ndarray]]:
    """Ask for each phrase `repeats` times and cut each answer from the microphone."""
    from palro_svc.voice.kws import Leveller
    from palro_svc.voice.recognizer import RecognizerConfig, Segmenter

    cap = _Capture(RecognizerConfig())
    out: dict[str, list[np.ndarray]] = {p: [] for p in phrases}
    with Microphone(device) as mic:
        agc = Leveller()
        for p in phrases:
            for i in range(1, repeats + 1):
                prompt(p, i)
                seg = Segmenter(cap)
                n0 = len(cap.done)
                deadline = time.monotonic() + timeout_s
                while len(cap.done) == n0:
                    if time.monotonic() > deadline:
                        raise BadRequest(f"enroll: nothing heard for {p!r} in {timeout_s:.0f} s")
                    got = mic.read(0.2)
                    if got is not None:
                        seg.push(agc(got[0]))
                out[p].append(cap.done[-1])
    return out
