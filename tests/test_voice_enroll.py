"""`palro listen enroll`: a synthesised "owner" (flite's awb, an engine and speaker never trained on)
enrols with 3 recordings per phrase; `palro listen --user` then uses the stored model (issue 16)."""

from __future__ import annotations

import json
import os
import subprocess

import numpy as np
import pytest

from palro_svc.voice import kws
from palro_svc.voice.audio import write_wav
from palro_svc.voice.synth import Voice, engine_available, speak
from tests.conftest import PALRO, ROOT, free_port

pytestmark = [pytest.mark.skipif(not engine_available("flite") or not engine_available("espeak-ng"),
                                 reason="flite and espeak-ng are needed"), pytest.mark.slow]

PHRASES = ["good", "bad", "shake a hand", "raise both hands", "clap your hands"]


def _env(tmp_path) -> dict:
    # No router: enrolment and reading files need none.
    return dict(os.environ, PALRO_DATA=str(tmp_path / "data"), PALRO_CONNECT=f"tcp/127.0.0.1:{free_port()}",
                PALRO_MODE="client")


def _palro(env, *args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run(PALRO + list(args), env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.mark.timeout(420)
def test_enrol_an_owner_from_files_and_listen_with_their_model(tmp_path):
    rec_dir = tmp_path / "owner"
    rec_dir.mkdir()
    for p in PHRASES:
        for i, speed in enumerate((140, 170, 190), 1):
            write_wav(rec_dir / f"{p.replace(' ', '-')}_{i}.wav", speak(p, Voice("awb", speed, engine="flite")))
    env = _env(tmp_path)
    r = _palro(env, "listen", "enroll", "--user", "owner", "--wav-dir", str(rec_dir))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "enrolled 'owner': 15 recordings of 5 phrases" in r.stdout
    stored = tmp_path / "data" / "voice" / "users" / "owner.pt"
    model = kws.KwsModel.load(stored)
    assert model.meta["enrolled"] == {p: 3 for p in PHRASES}

    # The owner's other utterances (another speed), through the listener with their model.
    test_dir = tmp_path / "test"
    test_dir.mkdir()
    rng = np.random.default_rng(0)
    for p in PHRASES:
        x = np.concatenate([np.zeros(6000, np.float32), speak(p, Voice("awb", 155, engine="flite")),
                            np.zeros(9000, np.float32)])
        write_wav(test_dir / f"{p.replace(' ', '-')}.wav", kws.condition(x, "snr20", rng))
    r = _palro(env, "listen", "--user", "owner", "--wav-dir", str(test_dir), "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    right = [d for d in lines if d["text"] == d["file"].removesuffix(".wav").replace("-", " ")]
    assert len(right) >= 4, lines


@pytest.mark.timeout(120)
def test_enrolment_refusals_are_one_line(tmp_path):
    env = _env(tmp_path)
    d = tmp_path / "few"
    d.mkdir()
    write_wav(d / "good_1.wav", speak("good", Voice("awb", 160, engine="flite")))
    r = _palro(env, "listen", "enroll", "--user", "me", "--wav-dir", str(d))
    assert r.returncode == 1 and "at least 3 recordings" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    write_wav(d / "hello_1.wav", speak("hello", Voice("awb", 160, engine="flite")))
    r = _palro(env, "listen", "enroll", "--user", "me", "--wav-dir", str(d))
    assert r.returncode == 1 and "PHRASE_N.wav" in r.stderr
    r = _palro(env, "listen", "enroll", "--user", "../x", "--wav-dir", str(d))
    assert r.returncode == 1
    r = _palro(env, "listen", "--user", "nobody", str(d / "good_1.wav"))
    assert r.returncode == 1 and "palro listen enroll --user nobody" in r.stderr
