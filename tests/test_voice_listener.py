"""The listener as a separate process on synthesised speech: what reaches the bus.

The speech is made at test time with espeak-ng (CI installs it); no audio is
committed.
"""

from __future__ import annotations

import json
import os
import threading
import time

import numpy as np
import pytest

from palro.v1 import coordinator_pb2, voice_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from palro_svc.voice.audio import write_wav
from palro_svc.voice.synth import Voice, espeak_available, noise, pad, speak
from tests.conftest import wait_for

pytestmark = pytest.mark.skipif(not espeak_available(), reason="espeak-ng is not installed")

KEYS = RobotKeys("r1")
# An espeak-ng voice at an ordinary pace: this test checks what reaches the
# bus; accuracy on an engine never trained on is bench/bench_voice.py's
# (docs/voice.md). The instructor's "yes that is good" is configured as a synonym.
VOICE = Voice("en-gb+m3", 175, 40)
SYNONYMS = ["--synonym", "yes that is good=good"]


class BusLog:
    def __init__(self, s):
        self.lock = threading.Lock()
        self.rewards: list[coordinator_pb2.Reward] = []
        self.instructions: list[voice_pb2.Instruction] = []
        self.utterances: list[voice_pb2.Utterance] = []
        self.subs = [
            bus.subscribe(s, KEYS.reward, coordinator_pb2.Reward, self._add(self.rewards)),
            bus.subscribe(s, KEYS.voice("instruction"), voice_pb2.Instruction, self._add(self.instructions)),
            bus.subscribe(s, KEYS.voice("utterance"), voice_pb2.Utterance, self._add(self.utterances)),
        ]

    def _add(self, into):
        def cb(m):
            with self.lock:
                into.append(m)
        return cb


def drop(spool, name: str, x: np.ndarray) -> None:
    """Atomic, as the listener's spool expects: written under a dot name, renamed in."""
    tmp = spool / f".{name}.part"
    write_wav(tmp, x)
    os.replace(tmp, spool / f"{name}.wav")


@pytest.mark.timeout(120)
def test_spoken_rewards_and_instructions_reach_the_bus_and_other_sounds_do_not(stack, tmp_path):
    spool = tmp_path / "spool"
    spool.mkdir()
    listener = stack.start("listen", "--watch", str(spool), *SYNONYMS, name="listener")
    with bus.open_session(stack.bus_config()) as s:
        log = BusLog(s)
        wait_for(lambda: bus.alive_keys(s, KEYS.alive("listener")), 30, 0.1, "the listener's token")
        rng = np.random.default_rng(3)
        drop(spool, "a_good", pad(speak("yes that is good", VOICE)))
        wait_for(lambda: len(log.utterances) >= 1, 20, 0.05, "the first utterance")
        drop(spool, "b_other", pad(speak("what time is it", VOICE)))
        drop(spool, "c_noise", pad(noise("cough", 0.8, rng)))
        drop(spool, "d_instruction", pad(speak("raise both hands", VOICE)))
        drop(spool, "e_bad", pad(speak("bad", VOICE)))
        wait_for(lambda: not list(spool.glob("*.wav")), 30, 0.05, "the spool to be read")
        wait_for(lambda: len(log.instructions) >= 1, 10, 0.05, "the instruction")
        time.sleep(0.5)
        with log.lock:
            rewards = [(r.value, r.source, r.utterance) for r in log.rewards]
            instructions = [(i.text, i.source) for i in log.instructions]
            accepted = [u.text for u in log.utterances if u.accepted]
            rejected = [u for u in log.utterances if not u.accepted]
    assert instructions == [("raise both hands", "voice")]
    assert (0.1, "voice", "yes that is good") in rewards and (-0.1, "voice", "bad") in rewards
    # Nothing but the vocabulary was accepted: the question and the cough gave no reward.
    assert all(v in (0.1, -0.1) and src == "voice" for v, src, _ in rewards)
    assert set(accepted) <= {"good", "bad", "raise both hands"}  # canonical: "yes that is good" is published as good
    assert len(rewards) == len([a for a in accepted if a in ("good", "bad")])
    assert "what time is it" not in accepted and rejected, "the other speech must be heard and rejected"
    assert all(u.reason for u in rejected)
    assert listener.stop() == 0


@pytest.mark.timeout(120)
def test_listen_wav_json_reports_each_file(stack, tmp_path):
    good = tmp_path / "bad.wav"
    # 44.1 kHz: the listener resamples.
    from palro_svc.voice.audio import resample

    write_wav(good, resample(pad(speak("bad", VOICE)), 16000, 44100), rate=44100)
    silence = tmp_path / "silence.wav"
    write_wav(silence, np.zeros(16000, np.float32))
    r = stack.run("listen", "--wav", str(good), "--wav", str(silence), "--json", timeout=60)
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    by_file = {d["file"]: d for d in lines}
    assert by_file["bad.wav"]["text"] == "bad" and by_file["bad.wav"]["published"] == "reward -0.1"
    assert by_file["silence.wav"]["text"] is None and by_file["silence.wav"]["published"] is None
    assert by_file["bad.wav"]["latency_ms"] < 300


def test_no_microphone_says_so_in_one_line_with_the_alternatives(stack):
    r = stack.run("listen", "--device", "99999", timeout=60)
    assert r.returncode == 1
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "--wav" in err[0] and "palro reward --keys" in err[0]


def test_say_refuses_what_is_not_in_the_vocabulary(stack):
    r = stack.run("say", "dance please", timeout=30)
    assert r.returncode == 1 and "not an instruction" in r.stderr
