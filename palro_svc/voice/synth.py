"""Synthetic speech and noise: the simulated instructor's voice and the bench's speech set.

Speech comes from the espeak-ng program (apt-get install espeak-ng; CI and
the Docker image install it), so no recording is committed and a fresh
machine can make the same set. The pip-installable eSpeak NG library
(`espeakng-loader`) is not wired in yet.
"""

from __future__ import annotations

import io
import shutil
import subprocess
import wave
from dataclasses import dataclass

import numpy as np

from palro_svc.errors import BadRequest, NotFound
from palro_svc.voice.audio import RATE, resample

# A voice of the set: espeak-ng voice name (with an optional +variant), words
# per minute, pitch 0-99.
@dataclass(frozen=True)
class Voice:
    name: str
    speed: int = 160
    pitch: int = 50

    @property
    def label(self) -> str:
        return f"{self.name}-s{self.speed}-p{self.pitch}"


def espeak_available() -> bool:
    return shutil.which("espeak-ng") is not None


def speak(text: str, voice: Voice = Voice("en-us")) -> np.ndarray:
    """`text` spoken by espeak-ng, as float32 samples at 16 kHz in [-1, 1]."""
    exe = shutil.which("espeak-ng")
    if exe is None:
        raise NotFound("espeak-ng is not installed (apt-get install espeak-ng): it synthesises the test speech")
    if not text.strip():
        raise BadRequest("nothing to say")
    proc = subprocess.run(
        [exe, "-v", voice.name, "-s", str(voice.speed), "-p", str(voice.pitch), "--stdout", text],
        capture_output=True, timeout=30,
    )
    if proc.returncode != 0 or not proc.stdout:
        raise BadRequest(f"espeak-ng failed for voice {voice.name!r}: {proc.stderr.decode(errors='replace').strip()}")
    with wave.open(io.BytesIO(_fix_stream_header(proc.stdout))) as w:
        rate = w.getframerate()
        pcm = np.frombuffer(w.readframes(w.getnframes()), dtype="<i2")
    return resample(pcm.astype(np.float32) / 32768.0, rate, RATE)


def _fix_stream_header(data: bytes) -> bytes:
    """espeak-ng writes a streaming WAV to a pipe: its RIFF and data sizes are
    0xFFFFFFFF (unknown). Patch them so the wave module reads exactly the data."""
    if data[:4] != b"RIFF" or len(data) < 44:
        return data
    buf = bytearray(data)
    buf[4:8] = (len(buf) - 8).to_bytes(4, "little")
    pos = 12
    while pos + 8 <= len(buf):
        cid, size = bytes(buf[pos:pos + 4]), int.from_bytes(buf[pos + 4:pos + 8], "little")
        if cid == b"data":
            buf[pos + 4:pos + 8] = (len(buf) - pos - 8).to_bytes(4, "little")
            break
        pos += 8 + size
    return bytes(buf)


# ---------------------------------------------------------------------------
# Noises and mixing
# ---------------------------------------------------------------------------


def _envelope(n: int, attack: float, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(n) / RATE
    return np.minimum(1.0, t / attack) * np.exp(-t / max(1e-3, n / RATE / 3)) * (0.8 + 0.4 * rng.random())


def _coloured(n: int, rng: np.random.Generator, tilt: float) -> np.ndarray:
    """Noise whose power falls as f^-tilt (0 white, 1 pink, 2 brown)."""
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1 / RATE)
    f[0] = f[1]
    spec *= f ** (-tilt / 2)
    x = np.fft.irfft(spec, n)
    return x / (np.max(np.abs(x)) + 1e-9)


def noise(kind: str, seconds: float, rng: np.random.Generator) -> np.ndarray:
    """A non-speech sound the listener must ignore, float32 at 16 kHz, peak ~0.5."""
    n = int(seconds * RATE)
    if kind == "white":
        x = _coloured(n, rng, 0.0)
    elif kind == "pink":
        x = _coloured(n, rng, 1.0)
    elif kind == "cough":
        # Two bursts of band-limited noise with a fast attack: the shape of a cough.
        x = np.zeros(n)
        for start in (0.05, 0.35):
            m = int(0.22 * RATE)
            s = int(start * RATE)
            burst = _coloured(m, rng, 0.7) * _envelope(m, 0.01, rng)
            x[s:s + m] += burst[: max(0, min(m, n - s))]
    elif kind == "clap":
        x = np.zeros(n)
        for start in np.arange(0.05, seconds - 0.1, 0.3):
            m = int(0.06 * RATE)
            s = int(start * RATE)
            x[s:s + m] += _coloured(m, rng, 0.2) * np.exp(-np.arange(m) / (0.008 * RATE))
    elif kind == "hum":
        t = np.arange(n) / RATE
        x = sum(np.sin(2 * np.pi * 100 * k * t + rng.random() * 6) / k for k in (1, 2, 3, 5))
    elif kind == "knock":
        x = np.zeros(n)
        t = np.arange(int(0.08 * RATE)) / RATE
        for start in (0.1, 0.35, 0.6):
            s = int(start * RATE)
            tone = np.sin(2 * np.pi * (180 + 60 * rng.random()) * t) * np.exp(-t / 0.02)
            x[s:s + len(t)] += tone[: max(0, min(len(t), n - s))]
    else:
        raise BadRequest(f"unknown noise {kind!r}: use one of {', '.join(NOISES)}")
    x = np.asarray(x, dtype=np.float64)
    return (0.5 * x / (np.max(np.abs(x)) + 1e-9)).astype(np.float32)


NOISES = ("white", "pink", "cough", "clap", "hum", "knock")


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x, dtype=np.float64)) + 1e-20))


def pad(x: np.ndarray, before: float = 0.4, after: float = 0.6) -> np.ndarray:
    """Silence around an utterance, as a recording has it."""
    return np.concatenate([np.zeros(int(before * RATE), np.float32), x, np.zeros(int(after * RATE), np.float32)])


def add_noise(x: np.ndarray, snr_db: float | None, rng: np.random.Generator, kind: str = "pink") -> np.ndarray:
    """Background noise at `snr_db` below the speech's RMS (None: clean)."""
    if snr_db is None:
        return x
    n = _coloured(len(x), rng, 1.0 if kind == "pink" else 0.0)
    speech = x[np.abs(x) > 0.02 * np.max(np.abs(x))]
    scale = rms(speech if len(speech) else x) / rms(n) * 10 ** (-snr_db / 20)
    return np.clip(x + scale * n, -1, 1).astype(np.float32)
