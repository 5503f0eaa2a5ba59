"""`palro listen`: the listener service — the instructor's voice on the bus.

Audio (a microphone, WAV files, or a spool directory that the simulated
instructor drops WAV files into) → segmenter and recogniser → on the bus:

- every utterance, accepted or not: `palro/<robot>/voice/utterance` (Utterance);
- an accepted "good"/"bad": `palro/<robot>/reward` (Reward, source "voice",
  value R of Table 2: +0.1 / −0.1);
- an accepted instruction: `palro/<robot>/voice/instruction` (Instruction).

Rejected speech and noise publish only the (rejected) Utterance: no reward,
no instruction.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from palro.v1 import coordinator_pb2, voice_pb2
from palro_svc import bus, realtime
from palro_svc.bus.keys import RobotKeys
from palro_svc.errors import BusError, PalroError
from palro_svc.voice.audio import BLOCK, RATE, Microphone, blocks_of, read_wav
from palro_svc.voice.kws import Leveller, level
from palro_svc.voice.assemble import make_recognizer
from palro_svc.voice.recognizer import RecognizerConfig, Result, Segmenter, Vocabulary

log = logging.getLogger("palro.listener")

SERVICE = "listener"
# Table 2: "Good" is R = 0.1, "Bad" is R = -0.1.
REWARD_GOOD = 0.1
REWARD_BAD = -0.1


@dataclass
class ListenerConfig:
    bus: bus.BusConfig
    vocab: Vocabulary = field(default_factory=Vocabulary)
    recognizer: RecognizerConfig = field(default_factory=RecognizerConfig)
    wav: list[Path] = field(default_factory=list)
    """Files to read, in order; the service ends after the last (unless `watch`)."""
    watch: Path | None = None
    """A spool directory: every new *.wav in it is read (then deleted), until stopped."""
    device: str | None = None
    """Microphone device (index or name); used when neither `wav` nor `watch` is given."""
    realtime: bool = False
    """Feed files at the speed of speech (as a microphone would), not as fast as possible."""
    task: str = ""
    """Put into each Reward and Instruction (empty: the active task)."""
    reward_good: float = REWARD_GOOD
    reward_bad: float = REWARD_BAD


@dataclass
class Heard:
    """One utterance and what the listener did with it (the --json line)."""

    source: str
    result: Result
    published: str          # "reward +0.1", "instruction shake a hand", "" (nothing)
    latency_ms: float       # end of speech (as fed) -> published
    end_ns: int
    error: str = ""         # the file could not be read: why (nothing was heard)


class Listener:
    """Owns the recogniser and the publishers; `feed_*` push audio through."""

    def __init__(self, ctx: bus.ServiceContext | None, cfg: ListenerConfig,
                 on_heard: Callable[[Heard], None] | None = None, progress=None):
        """`ctx` None: no bus (files checked offline); what is heard is
        only reported to `on_heard`, nothing is published."""
        self.cfg = cfg
        self.keys = RobotKeys(cfg.bus.robot)
        self.rec = make_recognizer(cfg.vocab, cfg.recognizer, progress)
        self.on_heard = on_heard
        self.seq = 0
        self.session = None if ctx is None else ctx.session
        if ctx is None:
            return
        self.pub_utt = ctx.publisher(self.keys.voice("utterance"), voice_pb2.Utterance, bus.EVENT)
        self.pub_ins = ctx.publisher(self.keys.voice("instruction"), voice_pb2.Instruction, bus.EVENT)
        self.pub_rew = ctx.publisher(self.keys.reward, coordinator_pb2.Reward, bus.EVENT)
        ctx.serve(self.keys.voice("vocabulary"), voice_pb2.VocabularyRequest, self._vocabulary)

    def _vocabulary(self, _req) -> voice_pb2.VocabularyReply:
        v = self.rec.vocab
        return voice_pb2.VocabularyReply(
            rewards_good=v.good, rewards_bad=v.bad, instructions=v.instructions,
            synonyms=[f"{k}={c}" for k, c in v.synonyms.items()], threshold=self.rec.threshold,
            recognizer=self.rec.describe)

    # -- publishing ---------------------------------------------------------
    def publish(self, source: str, res: Result, t0_ns: int, fed_ns: int | None = None,
                start_ns: int | None = None) -> Heard:
        """`t0_ns`: wall time of the stream's sample 0 (so end of speech is
        t0 + end_s); `fed_ns`: the end of speech's wall time when it is known
        otherwise (when the audio was pushed, if not real time; a live
        input's arrival clock); `start_ns` likewise for the start."""
        end_ns = fed_ns if fed_ns is not None else t0_ns + int(res.end_s * 1e9)
        start_ns = start_ns if start_ns is not None else t0_ns + int(res.start_s * 1e9)
        published = ""
        now = time.time_ns()
        if self.session is None:
            pass
        elif res.accepted and res.kind in ("good", "bad"):
            value = self.cfg.reward_good if res.kind == "good" else self.cfg.reward_bad
            self.pub_rew.put(coordinator_pb2.Reward(
                stamp_ns=now, value=value, source="voice", utterance=res.heard,
                confidence=res.confidence, task=self.cfg.task))
            published = f"reward {value:+g}"
        elif res.accepted and res.kind == "instruction":
            self.pub_ins.put(voice_pb2.Instruction(
                stamp_ns=now, text=res.text, heard=res.heard, confidence=res.confidence,
                source="voice", end_ns=end_ns, task=self.cfg.task))
            published = f"instruction {res.text}"
        latency = (time.time_ns() - end_ns) / 1e6
        self.seq += 1
        if self.session is not None:
            self.pub_utt.put(voice_pb2.Utterance(
                stamp_ns=time.time_ns(), start_ns=start_ns, end_ns=end_ns, text=res.text,
                confidence=res.confidence, accepted=res.accepted, kind=res.kind if res.kind != "good" and res.kind != "bad" else "reward",
                source=source, heard=res.heard, reason=res.reason, threshold=self.rec.threshold, seq=self.seq))
        log.info("%s: heard %r conf %.2f -> %s", source, res.heard, res.confidence, published or f"nothing ({res.reason})")
        heard = Heard(source, res, published, latency, end_ns)
        if self.on_heard is not None:
            self.on_heard(heard)
        return heard

    # -- sources ------------------------------------------------------------
    def feed_samples(self, source: str, x: np.ndarray, stop: threading.Event | None = None) -> list[Heard]:
        # A whole file is levelled at once (its loud part to -20 dBFS) before
        # the endpointer, which depends on level: quiet far-field speech is cut
        # as speech, and the recognisers see one level.
        x = level(x)
        seg = Segmenter(self.rec)
        out: list[Heard] = []
        t0 = time.time_ns()
        for i, block in enumerate(blocks_of(x, BLOCK)):
            if stop is not None and stop.is_set():
                break
            if self.cfg.realtime:
                # Pace to the speech: block i ends at t0 + (i+1)·BLOCK/RATE.
                due = t0 + int((i + 1) * BLOCK / RATE * 1e9)
                delay = (due - time.time_ns()) / 1e9
                if delay > 0:
                    time.sleep(delay)
            fed = time.time_ns()
            for res in seg.push(block):
                out.append(self.publish(source, res, t0, None if self.cfg.realtime else fed))
        fed = time.time_ns()
        for res in seg.flush():
            out.append(self.publish(source, res, t0, None if self.cfg.realtime else fed))
        return out

    def feed_file(self, path: Path, stop: threading.Event | None = None) -> list[Heard]:
        """A file's utterances; a file that cannot be read gives one Heard with
        its `error` (a batch goes on with the next file)."""
        source = f"wav:{Path(path).name}"
        try:
            x = read_wav(path)
        except PalroError as exc:
            log.warning("skipped %s: %s", Path(path).name, exc)
            h = Heard(source, Result("", "", "", 0.0, -99.0, False, "unreadable", 0.0, 0.0, 0), "",
                      float("nan"), 0, str(exc))
            if self.on_heard is not None:
                self.on_heard(h)
            return [h]
        heard = self.feed_samples(source, x, stop)
        if not heard:
            # Nothing at all was heard: the file still gets its report (not published).
            h = Heard(source, Result("", "", "", 0.0, -99.0, False, "no speech", 0.0, 0.0, 0), "", float("nan"), 0)
            if self.on_heard is not None:
                self.on_heard(h)
            heard = [h]
        return heard

    def watch(self, directory: Path, stop: threading.Event) -> None:
        """The virtual input: read each *.wav that appears, in name order, then delete it.
        Writers must create files atomically (write elsewhere, rename in)."""
        directory.mkdir(parents=True, exist_ok=True)
        while not stop.is_set():
            files = sorted(p for p in directory.glob("*.wav") if not p.name.startswith("."))
            for p in files:
                self.feed_file(p, stop)   # an unreadable file is reported, not raised
                p.unlink(missing_ok=True)
            stop.wait(0.02)

    def microphone(self, mic: Microphone, device: str | None, stop: threading.Event) -> None:
        """Listen on `mic` (open, `device` as given) until `stop`."""
        seg = Segmenter(self.rec)
        clock = StreamClock()
        agc = Leveller()
        log.info("listening on %s", device if device is not None else "the default input")
        while not stop.is_set():
            got = mic.read(0.2)
            if got is None:
                continue
            block, arrived_ns = got
            results = seg.push(agc(block))
            clock.mark(seg.pushed, arrived_ns)
            for res in results:
                self.publish(f"mic:{device or 'default'}", res, 0, clock.wall_ns(res.end_s),
                             clock.wall_ns(res.start_s))


class StreamClock:
    """Stream time → wall time for a live input, from when each block arrived.

    A device's sample count is not a wall clock: PortAudio (and pulseaudio
    behind it) hands over buffered audio in bursts, so "sample n was captured
    at t0 + n/RATE" drifts by seconds (issue 16: latency_ms ≈ 2200 for a
    reward that arrived before the playback ended). Each block's last sample
    was captured about when the block arrived; the end of speech is placed
    relative to the block that contained it, in the wall clock only."""

    def __init__(self, keep: int = 2000):
        self.marks: list[tuple[int, int]] = []   # (samples up to the block's end, arrival ns)
        self.keep = keep

    def mark(self, samples: int, arrived_ns: int) -> None:
        self.marks.append((samples, arrived_ns))
        if len(self.marks) > self.keep:
            del self.marks[: len(self.marks) - self.keep]

    def wall_ns(self, stream_s: float) -> int:
        n = stream_s * RATE
        for samples, ns in self.marks:
            if samples >= n:
                return ns - int((samples - n) / RATE * 1e9)
        samples, ns = self.marks[-1]
        return ns - int((samples - n) / RATE * 1e9)


def read_files(listener: Listener, files: list[Path], stop: threading.Event) -> list[Heard]:
    heard: list[Heard] = []
    for path in files:
        if stop.is_set():
            break
        heard += listener.feed_file(path, stop)
    return heard


def run(cfg: ListenerConfig, stop: threading.Event, on_heard: Callable[[Heard], None] | None = None,
        progress=None) -> list[Heard]:
    """Serve until `stop` (microphone, --watch) or until the files are read.
    `progress(stage, i, n)` is told how a vocabulary's adaptation goes.

    Files need no bus: with no router to join they are still read and
    reported to `on_heard`, and nothing is published (a person checks their
    own recordings without a stack)."""
    heard: list[Heard] = []
    joined = threading.Event()  # the session opened: a bus error from now on is the service's

    def setup(ctx: bus.ServiceContext) -> bus.service.Body:
        joined.set()
        # The recogniser is made (a vocabulary adapted) before the listener
        # says it is alive: alive means its vocabulary answers.
        listener = Listener(ctx, cfg, on_heard, progress)
        mic = None
        if not cfg.wav and cfg.watch is None:  # and the microphone opens: no microphone, not alive
            mic = Microphone(cfg.device).__enter__()
            ctx.on_close(mic.__exit__)

        def listen(stop: threading.Event) -> None:
            if cfg.wav:
                heard.extend(read_files(listener, cfg.wav, stop))
                # Let the last publications leave before the session closes.
                time.sleep(0.2)
            elif mic is None:
                listener.watch(Path(cfg.watch), stop)
            else:
                listener.microphone(mic, cfg.device, stop)
        return listen

    # A launcher's priority before any thread starts (docs/realtime.md); the
    # recogniser caps torch's threads itself when it loads torch (recognizer.py).
    realtime.apply_env()
    try:
        # Files are read without a router: do not wait for one.
        bus.run_service(SERVICE, cfg.bus, setup, stop, wait_for_router=not cfg.wav)
    except BusError as exc:
        if joined.is_set() or not cfg.wav:
            raise
        log.warning("%s; reading the files without publishing", exc)
        return read_files(Listener(None, cfg, on_heard, progress), cfg.wav, stop)
    return heard
