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
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from palro_svc.voice.audio import BLOCK, RATE, Microphone, blocks_of, read_wav
from palro_svc.voice.recognizer import Recognizer, RecognizerConfig, Result, Segmenter, Vocabulary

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


class Listener:
    """Owns the recogniser and the publishers; `feed_*` push audio through."""

    def __init__(self, session, cfg: ListenerConfig, on_heard: Callable[[Heard], None] | None = None):
        self.cfg = cfg
        self.keys = RobotKeys(cfg.bus.robot)
        self.rec = Recognizer(cfg.vocab, cfg.recognizer)
        self.on_heard = on_heard
        self.seq = 0
        self.pub_utt = bus.publisher(session, self.keys.voice("utterance"), voice_pb2.Utterance, bus.EVENT)
        self.pub_ins = bus.publisher(session, self.keys.voice("instruction"), voice_pb2.Instruction, bus.EVENT)
        self.pub_rew = bus.publisher(session, self.keys.reward, coordinator_pb2.Reward, bus.EVENT)
        self.served = bus.serve(session, self.keys.voice("vocabulary"), voice_pb2.VocabularyRequest, self._vocabulary)

    def _vocabulary(self, _req) -> voice_pb2.VocabularyReply:
        v = self.rec.vocab
        return voice_pb2.VocabularyReply(
            rewards_good=v.good, rewards_bad=v.bad, instructions=v.instructions,
            synonyms=[f"{k}={c}" for k, c in v.synonyms.items()], threshold=self.rec.cfg.threshold,
            recognizer="pocketsphinx en-us, JSGF grammar of the vocabulary + phone-loop ratio and segment-feature rejection")

    def close(self) -> None:
        self.served.undeclare()

    # -- publishing ---------------------------------------------------------
    def publish(self, source: str, res: Result, t0_ns: int, fed_ns: int | None = None) -> Heard:
        """`t0_ns`: wall time of the stream's sample 0 (so end of speech is
        t0 + end_s); `fed_ns`: when the audio was pushed, if not real time."""
        end_ns = fed_ns if fed_ns is not None else t0_ns + int(res.end_s * 1e9)
        start_ns = t0_ns + int(res.start_s * 1e9)
        published = ""
        now = time.time_ns()
        if res.accepted and res.kind in ("good", "bad"):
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
        self.pub_utt.put(voice_pb2.Utterance(
            stamp_ns=time.time_ns(), start_ns=start_ns, end_ns=end_ns, text=res.text,
            confidence=res.confidence, accepted=res.accepted, kind=res.kind if res.kind != "good" and res.kind != "bad" else "reward",
            source=source, heard=res.heard, reason=res.reason, threshold=self.rec.cfg.threshold, seq=self.seq))
        log.info("%s: heard %r conf %.2f -> %s", source, res.heard, res.confidence, published or f"nothing ({res.reason})")
        heard = Heard(source, res, published, latency, end_ns)
        if self.on_heard is not None:
            self.on_heard(heard)
        return heard

    # -- sources ------------------------------------------------------------
    def feed_samples(self, source: str, x: np.ndarray, stop: threading.Event | None = None) -> list[Heard]:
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
        return self.feed_samples(f"wav:{Path(path).name}", read_wav(path), stop)

    def watch(self, directory: Path, stop: threading.Event) -> None:
        """The virtual input: read each *.wav that appears, in name order, then delete it.
        Writers must create files atomically (write elsewhere, rename in)."""
        directory.mkdir(parents=True, exist_ok=True)
        while not stop.is_set():
            files = sorted(p for p in directory.glob("*.wav") if not p.name.startswith("."))
            for p in files:
                try:
                    self.feed_file(p, stop)
                except Exception as exc:  # a bad file must not stop the listener
                    log.warning("skipped %s: %s", p.name, exc)
                p.unlink(missing_ok=True)
            stop.wait(0.02)

    def microphone(self, device: str | None, stop: threading.Event) -> None:
        with Microphone(device) as mic:
            seg = Segmenter(self.rec)
            t0 = time.time_ns()
            log.info("listening on %s", device if device is not None else "the default input")
            while not stop.is_set():
                block = mic.read(0.2)
                if block is None:
                    continue
                for res in seg.push(block):
                    # Microphone: sample n was captured about t0 + n/RATE.
                    self.publish(f"mic:{device or 'default'}", res, t0)


def run(cfg: ListenerConfig, stop: threading.Event, on_heard: Callable[[Heard], None] | None = None) -> list[Heard]:
    """Serve until `stop` (microphone, --watch) or until the files are read."""
    heard: list[Heard] = []
    with bus.open_session(cfg.bus) as session:
        token = bus.declare_alive(session, RobotKeys(cfg.bus.robot).alive(SERVICE))
        listener = Listener(session, cfg, on_heard)
        try:
            if cfg.wav:
                for path in cfg.wav:
                    if stop.is_set():
                        break
                    heard += listener.feed_file(path, stop)
                # Let the last publications leave before the session closes.
                time.sleep(0.2)
            elif cfg.watch is not None:
                listener.watch(Path(cfg.watch), stop)
            else:
                listener.microphone(cfg.device, stop)
        finally:
            listener.close()
            token.undeclare()
    return heard
