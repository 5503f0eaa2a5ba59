"""Audio input and the vocabulary: resampling, WAV formats, refusals."""

from __future__ import annotations

import wave

import numpy as np
import pytest

from palro_svc.errors import BadRequest, NotFound
from palro_svc.voice.audio import RATE, read_wav, resample, wav_files, write_wav
from palro_svc.voice.recognizer import CONF_WEIGHTS, FEATURES, Vocabulary, confidence


def test_resampling_keeps_a_tone_at_its_frequency():
    t = np.arange(44100) / 44100
    y = resample(np.sin(2 * np.pi * 440 * t).astype(np.float32), 44100, RATE)
    assert len(y) == RATE
    spec = np.abs(np.fft.rfft(y))
    assert abs(np.argmax(spec) - 440) <= 1          # 1 Hz bins over one second
    assert 0.9 < np.max(np.abs(y)) < 1.1


def test_a_stereo_24_bit_file_reads_as_16k_mono(tmp_path):
    path = tmp_path / "s.wav"
    n = 48000
    left = (np.sin(2 * np.pi * 300 * np.arange(n) / 48000) * 0.5 * (1 << 23)).astype(np.int32)
    frames = np.stack([left, left], axis=1).reshape(-1)
    raw = b"".join(int(v & 0xFFFFFF).to_bytes(3, "little") for v in frames)
    with wave.open(str(path), "wb") as w:
        w.setnchannels(2)
        w.setsampwidth(3)
        w.setframerate(48000)
        w.writeframes(raw)
    x = read_wav(path)
    assert len(x) == RATE and abs(np.max(np.abs(x)) - 0.5) < 0.02


def test_bad_files_are_refused_in_one_line(tmp_path):
    junk = tmp_path / "junk.wav"
    junk.write_bytes(b"not a wav at all")
    with pytest.raises(BadRequest, match="not a WAV"):
        read_wav(junk)
    with pytest.raises(NotFound):
        read_wav(tmp_path / "missing.wav")
    with pytest.raises(BadRequest):
        wav_files([], None)


def test_wav_dir_lists_files_in_name_order(tmp_path):
    for name in ("b.wav", "a.wav", "c.txt"):
        write_wav(tmp_path / name, np.zeros(160, np.float32)) if name.endswith(".wav") else (tmp_path / name).write_text("x")
    assert [p.name for p in wav_files([], tmp_path)] == ["a.wav", "b.wav"]


def test_vocabulary_maps_synonyms_and_refuses_conflicts():
    v = Vocabulary(synonyms={"Very  Good": "good"}).normalised()
    assert v.kind("very good") == "good" and v.canonical("very good") == "good"
    assert v.kind("raise both hands") == "instruction"
    with pytest.raises(BadRequest):
        Vocabulary(synonyms={"wave": "dance"}).normalised()
    with pytest.raises(BadRequest):
        Vocabulary(good=["good"], bad=["good"]).normalised()


def test_confidence_is_monotone_in_each_feature_by_its_weight():
    assert len(CONF_WEIGHTS) == len(FEATURES)
    # A better acoustic fit of the phrase can only raise the confidence.
    assert CONF_WEIGHTS[FEATURES.index("score")] > 0
    base = [0.0] * len(FEATURES)
    for i, w in enumerate(CONF_WEIGHTS):
        conf = []
        for v in np.linspace(-20, 20, 41):
            f = list(base)
            f[i] = v
            conf.append(confidence(f))
        assert all(0.0 <= c <= 1.0 for c in conf)
        steps = np.diff(conf)
        if w > 0:
            assert np.all(steps >= 0) and conf[-1] > conf[0]
        elif w < 0:
            assert np.all(steps <= 0) and conf[-1] < conf[0]
    s = FEATURES.index("score")
    lo, hi = list(base), list(base)
    lo[s], hi[s] = -99.0, 99.0
    assert confidence(lo) < 0.01 and confidence(hi) > 0.99


def test_confidence_weights_of_the_wrong_length_are_refused():
    from palro_svc.voice.recognizer import Recognizer, RecognizerConfig

    with pytest.raises(BadRequest, match="confidence weights"):
        Recognizer(Vocabulary(), RecognizerConfig(weights=(1.0, 2.0)))


def test_a_word_outside_the_pronouncing_dictionary_is_refused():
    from palro_svc.voice.recognizer import Recognizer

    with pytest.raises(BadRequest, match="pronouncing dictionary"):
        Recognizer(Vocabulary(instructions=["do the zzxqv"]))
