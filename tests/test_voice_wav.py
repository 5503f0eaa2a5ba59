"""WAV files as recorders write them (issue 16), and `palro listen FILES` with and without a router."""

from __future__ import annotations

import json
import shutil
import struct
import subprocess

import numpy as np
import pytest

from palro_svc.errors import BadRequest
from palro_svc.voice.audio import RATE, decode_wav, read_wav
from tests.conftest import PALRO, ROOT, free_port

TONE_HZ = 440


def tone(rate: int, seconds: float = 0.5, amp: float = 0.5) -> np.ndarray:
    return amp * np.sin(2 * np.pi * TONE_HZ * np.arange(int(rate * seconds)) / rate)


def riff(fmt: bytes, data: bytes) -> bytes:
    body = b"WAVE" + b"fmt " + struct.pack("<I", len(fmt)) + fmt + b"data" + struct.pack("<I", len(data)) + data
    return b"RIFF" + struct.pack("<I", len(body)) + body


def fmt_chunk(tag: int, channels: int, rate: int, bits: int, extensible: bool = False) -> bytes:
    align = channels * bits // 8
    base = struct.pack("<HHIIHH", 0xFFFE if extensible else tag, channels, rate, rate * align, align, bits)
    if not extensible:
        return base
    guid_tail = bytes.fromhex("000000001000800000aa00389b71")
    return base + struct.pack("<HHI", 22, bits, 3 if channels == 2 else 4) + struct.pack("<H", tag) + guid_tail


def encode(x: np.ndarray, bits: int, is_float: bool) -> bytes:
    if is_float:
        return x.astype("<f4" if bits == 32 else "<f8").tobytes()
    if bits == 8:
        return np.clip(np.round(x * 127 + 128), 0, 255).astype(np.uint8).tobytes()
    if bits == 24:
        v = np.round(x * (2**23 - 1)).astype(np.int64) & 0xFFFFFF
        return np.stack([v & 0xFF, (v >> 8) & 0xFF, v >> 16], axis=1).astype(np.uint8).tobytes()
    return np.round(x * (2 ** (bits - 1) - 1)).astype("<i2" if bits == 16 else "<i4").tobytes()


def check_tone(y: np.ndarray, amp: float = 0.5, seconds: float = 0.5) -> None:
    assert abs(len(y) - int(RATE * seconds)) <= 1
    spec = np.abs(np.fft.rfft(y))
    assert abs(np.argmax(spec) * RATE / len(y) - TONE_HZ) < 4
    assert abs(np.max(np.abs(y)) - amp) < 0.03


@pytest.mark.timeout(30)
@pytest.mark.parametrize("rate", [8000, 11025, 22050, 44100, 48000])
@pytest.mark.parametrize("bits,is_float", [(8, False), (16, False), (24, False), (32, False), (32, True), (64, True)])
@pytest.mark.parametrize("extensible", [False, True])
def test_numpy_made_wav_of_every_format_reads_as_the_same_tone(tmp_path, rate, bits, is_float, extensible):
    x = tone(rate)
    stereo = np.stack([x, x], axis=1).reshape(-1)
    path = tmp_path / "t.wav"
    path.write_bytes(riff(fmt_chunk(3 if is_float else 1, 2, rate, bits, extensible), encode(stereo, bits, is_float)))
    check_tone(read_wav(path))


@pytest.mark.timeout(60)
@pytest.mark.skipif(shutil.which("sox") is None, reason="sox is not installed")
@pytest.mark.parametrize("args", [
    ["-b", "16", "-c", "2", "-r", "44100"],
    ["-b", "24", "-c", "1", "-r", "48000"],       # sox writes WAVE_FORMAT_EXTENSIBLE for 24 and 32 bits
    ["-b", "32", "-c", "2", "-r", "32000"],
    ["-e", "floating-point", "-b", "32", "-r", "8000"],
    ["-e", "floating-point", "-b", "64", "-c", "2", "-r", "22050"],
    ["-e", "unsigned-integer", "-b", "8", "-r", "11025"],
])
def test_sox_made_wav_reads_as_the_same_tone(tmp_path, args):
    path = tmp_path / "s.wav"
    subprocess.run(["sox", "-n", *args, str(path), "synth", "0.5", "sine", str(TONE_HZ), "vol", "0.5"],
                   check=True, capture_output=True, timeout=30)
    if args[1] in ("24", "32") and "floating-point" not in args:
        assert path.read_bytes()[20:22] == b"\xfe\xff"     # the header that stopped --wav-dir (issue 16)
    check_tone(read_wav(path))


@pytest.mark.timeout(30)
def test_a_streaming_header_and_an_odd_chunk_are_read():
    x = tone(16000)
    data = encode(x, 16, False)
    wav = bytearray(riff(fmt_chunk(1, 1, 16000, 16), data))
    # A LIST chunk of odd size (padded) before the data, and the sizes of a
    # writer that did not know them (0xFFFFFFFF), as espeak-ng's pipe output.
    fmt_end = 12 + 8 + 16
    wav[fmt_end:fmt_end] = b"LIST" + struct.pack("<I", 3) + b"abc\x00"
    wav[4:8] = b"\xff\xff\xff\xff"
    data_at = wav.index(b"data")
    wav[data_at + 4:data_at + 8] = b"\xff\xff\xff\xff"
    y, rate = decode_wav(bytes(wav))
    assert rate == 16000 and y.shape == (len(x), 1)


@pytest.mark.timeout(30)
def test_compressed_and_broken_files_are_refused_with_the_reason():
    with pytest.raises(BadRequest, match="format 0x0055"):   # MP3 in a WAV container
        decode_wav(riff(fmt_chunk(0x55, 1, 16000, 16), b"\x00" * 100), "x.wav")
    with pytest.raises(BadRequest, match="no data chunk"):
        decode_wav(riff(fmt_chunk(1, 1, 16000, 16), b"")[:-8], "x.wav")
    with pytest.raises(BadRequest, match="no RIFF"):
        decode_wav(b"ID3\x03 an mp3", "x.mp3")


def _listen(env: dict, *args: str, timeout: float = 90) -> subprocess.CompletedProcess:
    return subprocess.run(PALRO + ["listen", *args], env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def _files(tmp_path):
    from palro_svc.voice.audio import write_wav
    from palro_svc.voice.synth import Voice, espeak_available, pad, speak

    if not espeak_available():
        pytest.skip("espeak-ng is not installed")
    a = tmp_path / "a_bad.wav"
    write_wav(a, pad(speak("bad", Voice("en-gb+m3", 175, 40))))
    broken = tmp_path / "b_broken.wav"
    broken.write_bytes(b"RIFF\x10\x00\x00\x00WAVEjunk")
    c = tmp_path / "c_raise.wav"
    write_wav(c, pad(speak("raise both hands", Voice("en-gb+m3", 175, 40))))
    return a, broken, c


@pytest.mark.timeout(120)
def test_listen_files_without_a_router_prints_a_line_per_file_and_publishes_nothing(tmp_path):
    import os

    a, broken, c = _files(tmp_path)
    env = dict(os.environ, PALRO_CONNECT=f"tcp/127.0.0.1:{free_port()}", PALRO_MODE="client",
               PALRO_DATA=str(tmp_path / "data"))
    r = _listen(env, "--wav", str(a), str(broken), str(c), "--json")
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    assert [d["file"] for d in lines] == ["a_bad.wav", "b_broken.wav", "c_raise.wav"]
    assert lines[0]["text"] == "bad" and lines[0]["kind"] == "bad"
    assert lines[1]["reason"] == "unreadable" and "no format chunk" in lines[1]["error"]
    assert lines[2]["text"] == "raise both hands"
    assert all(d["published"] is None for d in lines)
    assert "without publishing" in r.stderr


@pytest.mark.timeout(120)
def test_listen_files_with_a_router_also_publishes(stack, tmp_path):
    import threading

    from palro.v1 import coordinator_pb2, voice_pb2
    from palro_svc import bus
    from palro_svc.bus.keys import RobotKeys

    a, broken, c = _files(tmp_path)
    keys = RobotKeys("r1")
    got: list = []
    lock = threading.Lock()
    with bus.open_session(stack.bus_config()) as s:
        bus.subscribe(s, keys.reward, coordinator_pb2.Reward, lambda m: (lock.acquire(), got.append(m.value), lock.release()))
        bus.subscribe(s, keys.voice("instruction"), voice_pb2.Instruction,
                      lambda m: (lock.acquire(), got.append(m.text), lock.release()))
        r = stack.run("listen", str(a), str(broken), str(c), "--json", timeout=90)
        from tests.conftest import wait_for

        wait_for(lambda: len(got) >= 2, 10, 0.05, "the reward and the instruction")
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    assert [d["published"] for d in lines] == ["reward -0.1", None, "instruction raise both hands"]
    assert sorted(map(str, got)) == ["-0.1", "raise both hands"]
