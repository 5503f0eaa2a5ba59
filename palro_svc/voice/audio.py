"""Audio in: WAV files at any rate (resampled to 16 kHz mono) and a microphone via sounddevice.

The recogniser's acoustic model is 16 kHz, 16-bit; every source hands it
float32 mono blocks at that rate.
"""

from __future__ import annotations

import queue
import time
import wave
from pathlib import Path
from typing import Iterator

import numpy as np

from palro_svc.errors import BadRequest, NotFound
from palro_svc.store_io import atomic_write_bytes

RATE = 16000
BLOCK = 480  # 30 ms: pocketsphinx's VAD frame at 16 kHz

NO_MIC_HINT = ("use `palro listen --wav FILE...` for recordings, or `palro reward --keys` "
               "to give rewards from the keyboard")


def resample(x: np.ndarray, rate_in: int, rate_out: int) -> np.ndarray:
    """Band-limited resampling of a whole signal (FFT method: the spectrum is
    cut or zero-padded to the new Nyquist frequency)."""
    if rate_in == rate_out or len(x) == 0:
        return np.asarray(x, dtype=np.float32)
    n_out = int(round(len(x) * rate_out / rate_in))
    spec = np.fft.rfft(np.asarray(x, dtype=np.float64))
    keep = n_out // 2 + 1
    if keep <= len(spec):
        spec = spec[:keep]
    else:
        spec = np.concatenate([spec, np.zeros(keep - len(spec), complex)])
    return (np.fft.irfft(spec, n_out) * (n_out / len(x))).astype(np.float32)


# WAVE format tags (mmreg.h): plain PCM, IEEE float, and the extensible
# header whose sub-format GUID starts with one of the two.
_WAVE_PCM, _WAVE_FLOAT, _WAVE_EXTENSIBLE = 0x0001, 0x0003, 0xFFFE


def _chunks(data: bytes):
    """(id, payload) of each RIFF chunk. A size past the end (a streaming
    writer's 0xFFFFFFFF, a recording cut short) is clamped to what is there."""
    pos = 12
    while pos + 8 <= len(data):
        cid, size = data[pos:pos + 4], int.from_bytes(data[pos + 4:pos + 8], "little")
        yield cid, data[pos + 8:min(len(data), pos + 8 + size)]
        pos += 8 + size + (size & 1)   # chunks are word-aligned


def decode_wav(data: bytes, name: str = "WAV") -> tuple[np.ndarray, int]:
    """The samples of a RIFF/WAVE file as float32 (frames, channels) in [-1, 1], and its rate.

    Integer PCM of 8 (unsigned), 16, 24 and 32 bits, IEEE float of 32 and 64
    bits, plain or WAVE_FORMAT_EXTENSIBLE headers, any rate and channels."""
    if len(data) < 12 or data[:4] not in (b"RIFF", b"RF64") or data[8:12] != b"WAVE":
        raise BadRequest(f"{name}: not a WAV file (no RIFF/WAVE header)")
    fmt = raw = None
    for cid, payload in _chunks(data):
        if cid == b"fmt " and fmt is None:
            fmt = payload
        elif cid == b"data" and raw is None:
            raw = payload
    if fmt is None or len(fmt) < 16:
        raise BadRequest(f"{name}: not a PCM WAV file (no format chunk)")
    if raw is None:
        raise BadRequest(f"{name}: not a PCM WAV file (no data chunk)")
    tag = int.from_bytes(fmt[0:2], "little")
    channels = int.from_bytes(fmt[2:4], "little")
    rate = int.from_bytes(fmt[4:8], "little")
    align = int.from_bytes(fmt[12:14], "little")
    bits = int.from_bytes(fmt[14:16], "little")
    if tag == _WAVE_EXTENSIBLE:
        if len(fmt) < 40:
            raise BadRequest(f"{name}: not a PCM WAV file (extensible header too short)")
        tag = int.from_bytes(fmt[24:26], "little")   # the sub-format GUID's first two bytes
    if tag not in (_WAVE_PCM, _WAVE_FLOAT):
        raise BadRequest(f"{name}: not a PCM WAV file (format {tag:#06x}: compressed audio is not read)")
    if channels < 1 or rate < 1000 or rate > 384000:
        raise BadRequest(f"{name}: not a usable WAV file ({channels} channels at {rate} Hz)")
    # The container's sample size is the block alignment per channel; `bits`
    # may be fewer (20-bit audio in 24-bit containers), left-justified.
    width = align // channels if align >= channels else (bits + 7) // 8
    n = len(raw) // (width * channels)
    raw = raw[:n * width * channels]
    if tag == _WAVE_FLOAT:
        if width not in (4, 8):
            raise BadRequest(f"{name}: {8 * width}-bit float samples are not supported")
        x = np.frombuffer(raw, "<f4" if width == 4 else "<f8").astype(np.float32)
        x = np.nan_to_num(np.clip(x, -1.0, 1.0))
    elif width == 1:
        x = (np.frombuffer(raw, np.uint8).astype(np.float32) - 128) / 128
    elif width == 2:
        x = np.frombuffer(raw, "<i2").astype(np.float32) / 32768
    elif width == 3:
        b = np.frombuffer(raw, np.uint8).reshape(-1, 3).astype(np.int32)
        v = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16)
        x = (np.where(v >= 1 << 23, v - (1 << 24), v) / float(1 << 23)).astype(np.float32)
    elif width == 4:
        x = (np.frombuffer(raw, "<i4").astype(np.float64) / 2**31).astype(np.float32)
    else:
        raise BadRequest(f"{name}: {8 * width}-bit samples are not supported")
    return x.reshape(-1, channels), rate


def read_wav(path: Path) -> np.ndarray:
    """A WAV file (see `decode_wav`) as float32 mono at 16 kHz."""
    path = Path(path)
    if not path.is_file():
        raise NotFound(f"no such file: {path}")
    x, rate = decode_wav(path.read_bytes(), str(path))
    return resample(x.mean(axis=1), rate, RATE)


def wav_bytes(x: np.ndarray, rate: int = RATE) -> bytes:
    import io

    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(to_pcm16(x).tobytes())
    return buf.getvalue()


def write_wav(path: Path, x: np.ndarray, rate: int = RATE) -> None:
    atomic_write_bytes(Path(path), wav_bytes(x, rate))


def to_pcm16(x: np.ndarray) -> np.ndarray:
    return (np.clip(x, -1.0, 1.0) * 32767).astype("<i2")


def wav_files(files: list[Path], directory: Path | None) -> list[Path]:
    """The files given, then the directory's *.wav in name order."""
    out = [Path(f) for f in files]
    if directory is not None:
        directory = Path(directory)
        if not directory.is_dir():
            raise NotFound(f"no such directory: {directory}")
        out += sorted(directory.glob("*.wav"))
    if not out:
        raise BadRequest("no WAV files given")
    return out


# ---------------------------------------------------------------------------
# Microphone
# ---------------------------------------------------------------------------


def _sounddevice():
    """sounddevice, or NotFound with the alternatives when PortAudio is missing."""
    try:
        import sounddevice
    except (ImportError, OSError) as exc:
        raise NotFound(f"no audio input: PortAudio is missing ({exc}); {NO_MIC_HINT}") from None
    return sounddevice


def list_devices() -> list[dict]:
    """The input devices: index, name, channels, default rate, default flag."""
    sd = _sounddevice()
    try:
        devices = sd.query_devices()
        default_in = sd.default.device[0]
    except Exception as exc:  # PortAudio errors are plain Exceptions
        raise NotFound(f"no audio input: {exc}; {NO_MIC_HINT}") from None
    return [
        {"index": i, "name": d["name"], "channels": d["max_input_channels"],
         "rate": d["default_samplerate"], "default": i == default_in}
        for i, d in enumerate(devices) if d["max_input_channels"] > 0
    ]


class Microphone:
    """16 kHz mono float32 blocks from an input device, in a `with` block."""

    def __init__(self, device: str | int | None = None, block: int = BLOCK):
        self.sd = _sounddevice()
        if isinstance(device, str) and device.isdigit():
            device = int(device)
        try:
            inputs = [d for d in self.sd.query_devices() if d["max_input_channels"] > 0]
        except Exception as exc:
            raise NotFound(f"no audio input: {exc}; {NO_MIC_HINT}") from None
        if not inputs:
            raise NotFound(f"no microphone found; {NO_MIC_HINT}")
        self.device, self.block = device, block
        self.blocks: queue.Queue[tuple[np.ndarray, int]] = queue.Queue(maxsize=1000)
        self.stream = None
        self.overruns = 0

    def __enter__(self) -> "Microphone":
        def callback(data, frames, time_info, status):
            if status:
                self.overruns += 1
            try:
                # Stamped on arrival, in the wall clock: the stream's own
                # clock (sample count, ADC time) is another clock.
                self.blocks.put_nowait((data[:, 0].copy(), time.time_ns()))
            except queue.Full:
                self.overruns += 1

        try:
            self.stream = self.sd.InputStream(samplerate=RATE, channels=1, dtype="float32",
                                              blocksize=self.block, device=self.device, callback=callback)
            self.stream.start()
        except Exception as exc:
            raise NotFound(f"cannot open the microphone {self.device!r}: {exc}; {NO_MIC_HINT}") from None
        return self

    def __exit__(self, *exc) -> None:
        if self.stream is not None:
            self.stream.stop()
            self.stream.close()

    def read(self, timeout: float = 0.5) -> tuple[np.ndarray, int] | None:
        """The next block and the wall time (ns) it arrived, or None."""
        try:
            return self.blocks.get(timeout=timeout)
        except queue.Empty:
            return None


def blocks_of(x: np.ndarray, block: int = BLOCK) -> Iterator[np.ndarray]:
    for i in range(0, len(x), block):
        yield x[i:i + block]
