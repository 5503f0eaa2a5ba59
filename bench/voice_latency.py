"""End of speech → Reward on the bus, with `palro listen --watch --realtime` as a service.

The listener paces each file at the speed of speech, so the end of speech has
a wall-clock time (Utterance.end_ns); a subscriber in this process stamps the
Reward's arrival. Same machine, same clock.
"""

from __future__ import annotations

import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import Stack  # noqa: E402
from palro.v1 import coordinator_pb2, voice_pb2  # noqa: E402
from palro_svc import bus  # noqa: E402
from palro_svc.bus.keys import RobotKeys  # noqa: E402
from palro_svc.voice.audio import write_wav  # noqa: E402
from palro_svc.voice.recognizer import RecognizerConfig  # noqa: E402
from palro_svc.voice.synth import Voice, pad, speak  # noqa: E402

VOICES = [Voice("en-us", 150, 50), Voice("en-us+f2", 140, 65), Voice("en-gb+m3", 175, 40)]


def measure(n: int = 48, extra: tuple[str, ...] = ()) -> dict:
    """`extra`: more `palro listen` options (e.g. --engine kws)."""
    keys = RobotKeys("r1")
    spool = Path(tempfile.mkdtemp(prefix="palro-voice-"))
    stack = Stack()
    lock = threading.Lock()
    rewards: list[int] = []
    ends: list[int] = []
    try:
        from palro_svc.voice.simulated import LISTENER_SYNONYMS

        syn = [a for x in LISTENER_SYNONYMS for a in ("--synonym", x)]
        stack.start("listen", "--watch", str(spool), "--realtime", *syn, *extra)
        with bus.open_session(stack.bus_config()) as s:
            bus.subscribe(s, keys.reward, coordinator_pb2.Reward,
                          lambda m: (lock.acquire(), rewards.append(time.time_ns()), lock.release()))

            def on_utt(u):
                if u.accepted and u.kind == "reward":
                    with lock:
                        ends.append(u.end_ns)

            bus.subscribe(s, keys.voice("utterance"), voice_pb2.Utterance, on_utt)
            deadline = time.monotonic() + 30
            while not bus.alive_keys(s, keys.alive("listener")) and time.monotonic() < deadline:
                time.sleep(0.1)
            # The paper's words and the simulated instructor's synonyms ("yes that is good", ...).
            clips = [pad(speak(w, v), 0.3, 0.6) for v in VOICES
                     for w in ("good", "bad", "yes that is good", "no that is bad")]
            for i in range(n):
                tmp = spool / f".{i:03d}.part"
                write_wav(tmp, clips[i % len(clips)])
                os.replace(tmp, spool / f"{i:03d}.wav")
                # One at a time, as an instructor speaks: wait for the file to be read.
                t_end = time.monotonic() + 10
                while (spool / f"{i:03d}.wav").exists() and time.monotonic() < t_end:
                    time.sleep(0.01)
            time.sleep(1.0)
        with lock:
            pairs = list(zip(ends, rewards))
        lat = np.array([(r - e) / 1e6 for e, r in pairs])
        return {"n": n, "received": len(rewards), "paired": len(pairs),
                "p50_ms": float(np.percentile(lat, 50)) if len(lat) else float("nan"),
                "p95_ms": float(np.percentile(lat, 95)) if len(lat) else float("nan"),
                "max_ms": float(lat.max()) if len(lat) else float("nan"),
                "vad_window_s": RecognizerConfig().vad_window, "options": list(extra)}
    finally:
        stack.close()


if __name__ == "__main__":
    print(measure())
