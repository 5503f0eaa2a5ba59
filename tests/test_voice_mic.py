"""The microphone path (issue 16): pulseaudio's null sink is a virtual microphone that PortAudio
sees; another process speaks into it with paplay; the rewards and the instruction arrive on the
bus, and the latency `palro listen` reports agrees with one measured outside it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import threading
import time

import numpy as np
import pytest

from palro.v1 import coordinator_pb2, voice_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from palro_svc.voice.audio import write_wav
from palro_svc.voice.synth import Voice, espeak_available, speak
from tests.conftest import wait_for

pytestmark = pytest.mark.skipif(
    not (shutil.which("pulseaudio") and shutil.which("paplay") and shutil.which("pactl") and espeak_available()),
    reason="pulseaudio, pulseaudio-utils and espeak-ng are needed")

LEAD_S, TRAIL_S = 0.3, 1.2
VOICE = Voice("en-gb+m3", 175, 40)
# The microphone path is what this tests; the keyword spotter on its own engine.
EXTRA = ["--engine", "kws"]


@pytest.fixture
def vmic(tmp_path):
    """A private pulseaudio daemon with a null sink "vmic" whose monitor is the default source."""
    base = tmp_path / "pa"
    base.mkdir()
    env = dict(os.environ, PULSE_RUNTIME_PATH=str(base / "run"), PULSE_STATE_PATH=str(base / "state"),
               HOME=str(base))
    env.pop("PULSE_SERVER", None)
    log = open(base / "pulseaudio.log", "wb")
    proc = subprocess.Popen(["pulseaudio", "-n", "--daemonize=no", "--exit-idle-time=-1", "--disallow-exit",
                             "--load=module-native-protocol-unix", "--load=module-null-sink sink_name=vmic"],
                            env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for(lambda: subprocess.run(["pactl", "info"], env=env, capture_output=True).returncode == 0,
                 20, 0.2, "pulseaudio to answer")
        subprocess.run(["pactl", "set-default-source", "vmic.monitor"], env=env, check=True, timeout=10)
        yield env
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        log.close()


@pytest.mark.timeout(180)
def test_speech_into_a_virtual_microphone_becomes_rewards_and_an_instruction(stack, vmic, tmp_path):
    for k in ("PULSE_RUNTIME_PATH", "PULSE_STATE_PATH", "HOME"):
        stack.env[k] = vmic[k]
    keys = RobotKeys("r1")
    listener = stack.start("listen", "--device", "pulse", "--json", "--synonym", "yes that is good=good", *EXTRA,
                           name="listener")
    arrivals: list[tuple[str, int]] = []
    lock = threading.Lock()

    def got(what):
        def cb(m):
            with lock:
                arrivals.append((what(m), time.time_ns()))
        return cb

    clips = {}
    for text in ("yes that is good", "raise both hands", "bad"):
        f = tmp_path / f"{text.replace(' ', '-')}.wav"
        x = speak(text, VOICE)
        write_wav(f, np.concatenate([np.zeros(int(LEAD_S * 16000), np.float32), x,
                                     np.zeros(int(TRAIL_S * 16000), np.float32)]))
        clips[text] = f
    with bus.open_session(stack.bus_config()) as s:
        bus.subscribe(s, keys.reward, coordinator_pb2.Reward, got(lambda m: f"reward {m.value:+g}"))
        bus.subscribe(s, keys.voice("instruction"), voice_pb2.Instruction, got(lambda m: f"instruction {m.text}"))
        wait_for(lambda: bus.alive_keys(s, keys.alive("listener")), 60, 0.1, "the listener's token")
        # The token comes before the recogniser is loaded and the stream opened.
        wait_for(lambda: "listening on" in listener.log, 60, 0.1, "the microphone to open")
        time.sleep(1.0)   # the stream running
        outside = []
        for text, f in clips.items():
            n0 = len(arrivals)
            subprocess.run(["paplay", "--device=vmic", str(f)], env=vmic, check=True, timeout=30)
            played_ns = time.time_ns()
            wait_for(lambda: len(arrivals) > n0, 10, 0.02, f"what {text!r} publishes")
            # paplay returns when the last sample has been played: the speech
            # ended TRAIL_S before. The reward may arrive before paplay returns.
            with lock:
                what, at = arrivals[n0]
            outside.append((what, (at - (played_ns - int(TRAIL_S * 1e9))) / 1e6))
            time.sleep(0.3)
    listener.stop()
    assert [w for w, _ in outside] == ["reward +0.1", "instruction raise both hands", "reward -0.1"], listener.log
    reported = [json.loads(line) for line in listener.log.splitlines() if line.startswith("{")]
    reported = [d for d in reported if d["published"]]
    assert [d["published"] for d in reported] == [w for w, _ in outside]
    for (what, lat_out), d in zip(outside, reported):
        # Outside, paplay's own drain (tens of ms) counts in: generous margins.
        assert -200 < lat_out < 1500, (what, lat_out)
        assert abs(d["latency_ms"] - lat_out) < 400, (what, d["latency_ms"], lat_out)
