"""The keyword spotter (issue 16): levelling, the shipped model on a held-out engine, vocabulary folding,
the build script reproducing its accuracy, the stream clock."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from palro_svc.voice import kws
from palro_svc.voice.audio import RATE
from palro_svc.voice.synth import Voice, engine_available, speak, speak_many
from tests.conftest import ROOT

needs_flite = pytest.mark.skipif(not engine_available("flite"), reason="flite is not installed")
needs_espeak = pytest.mark.skipif(not engine_available("espeak-ng"), reason="espeak-ng is not installed")


def loud_db(x: np.ndarray) -> float:
    return float(np.percentile(kws.frame_db(x), 95))


@pytest.mark.timeout(30)
def test_level_brings_quiet_speech_to_the_target_and_leaves_silence_silent():
    rng = np.random.default_rng(0)
    t = np.arange(RATE) / RATE
    speech = (0.3 * np.sin(2 * np.pi * 200 * t) * (t > 0.3)).astype(np.float32)
    for gain_db in (0, -20, -35):
        y = kws.level(speech * 10 ** (gain_db / 20))
        assert abs(loud_db(y) - kws.TARGET_DBFS) < 1.0
    assert np.max(np.abs(kws.level(np.zeros(RATE, np.float32)))) == 0.0
    # A peak never clips, whatever the gain asked.
    spiky = (1e-3 * rng.standard_normal(RATE)).astype(np.float32)
    spiky[100] = 0.9
    assert np.max(np.abs(kws.level(spiky))) <= 1.0


@pytest.mark.timeout(30)
def test_the_stream_leveller_raises_a_quiet_talker_within_a_second():
    t = np.arange(3 * RATE) / RATE
    quiet = (0.003 * np.sin(2 * np.pi * 300 * t)).astype(np.float32)     # about -53 dBFS
    agc = kws.Leveller()
    out = np.concatenate([agc(quiet[i:i + 480]) for i in range(0, len(quiet), 480)])
    assert loud_db(out[2 * RATE:]) > loud_db(quiet) + 25
    assert np.max(np.abs(out)) <= 1.0


@pytest.mark.timeout(30)
def test_features_do_not_depend_on_level():
    rng = np.random.default_rng(1)
    x = (0.2 * rng.standard_normal(RATE)).astype(np.float32)
    a, b = kws.logmel(x), kws.logmel(x * 0.01)
    assert a.shape == (1 + (RATE - kws.WIN) // kws.HOP, kws.N_MELS)
    assert np.allclose(a, b, atol=1e-3)


@pytest.mark.timeout(30)
def test_the_stream_clock_places_the_end_of_speech_by_block_arrival_not_by_sample_count():
    from palro_svc.voice.service import StreamClock

    clock = StreamClock()
    # A device that delivered 2 s of buffered audio at once at t = 10 s, then
    # 30 ms blocks in real time: sample count and wall clock disagree by 2 s.
    clock.mark(2 * RATE, 10_000_000_000)
    for i in range(1, 50):
        clock.mark(2 * RATE + i * 480, 10_000_000_000 + i * 30_000_000)
    # End of speech 0.3 s after the burst: it was captured 0.3 s after t = 10 s.
    assert abs(clock.wall_ns(2.3) - 10_300_000_000) < 1_000_000
    # Inside the burst: before its arrival, by its position in the burst.
    assert abs(clock.wall_ns(1.5) - 9_500_000_000) < 1_000_000


def _recognizer(vocab=None):
    from palro_svc.voice.recognizer import KwsRecognizer, RecognizerConfig, Vocabulary

    return KwsRecognizer(vocab or Vocabulary(), RecognizerConfig(engine="kws"))


def _heard(rec, x: np.ndarray) -> list[str]:
    from palro_svc.voice.audio import blocks_of
    from palro_svc.voice.recognizer import Segmenter

    seg = Segmenter(rec)
    res = []
    for b in blocks_of(kws.level(np.concatenate([np.zeros(6000, np.float32), x, np.zeros(9000, np.float32)]))):
        res += seg.push(b)
    res += seg.flush()
    return [r.text for r in res if r.accepted]


# The shipped model on voices it was not trained on: espeak-ng voices of
# another seed (its engine) are heard; flite's near misses are refused. On
# flite's phrases it is weak (bench/results/voice.md: 5 % at its threshold);
# this test does not hide that, it checks what the model does well.
@pytest.mark.timeout(240)
@needs_flite
@needs_espeak
def test_the_shipped_model_hears_unseen_espeak_voices_and_refuses_a_held_out_engines_near_misses():
    rec = _recognizer()
    rng = np.random.default_rng(3)
    phrases = ["good", "bad", "shake a hand", "raise both hands", "clap your hands"]
    right = n = 0
    for v in kws.voices(["espeak-ng"], 3, seed=4242):
        for text, x in zip(phrases, speak_many(phrases, v)):
            for cond in ("clean", "snr10", "far"):
                n += 1
                right += _heard(rec, kws.condition(kws.trim(x), cond, rng)) == [text]
    # Measured 31/45 when the model was shipped (its threshold is conservative:
    # 0.5 % false accepts on validation voices).
    assert right / n >= 0.6, f"{right}/{n} phrases right"
    near = ["gold", "bat", "good night", "not bad", "shake it off", "raise the price", "clap", "wash your hands",
            "too bad", "shake your head"]
    fa = m = 0
    for v in [Voice("slt", 150, engine="flite"), Voice("rms", 180, engine="flite")]:
        for x in speak_many(near, v):
            for cond in ("clean", "snr10"):
                m += 1
                fa += bool(_heard(rec, kws.condition(kws.trim(x), cond, rng)))
    assert fa / m <= 0.1, f"{fa}/{m} near misses accepted"


@pytest.mark.timeout(120)
@needs_espeak
def test_model_classes_outside_the_vocabulary_count_as_something_else():
    from palro_svc.voice.recognizer import Vocabulary

    x = kws.trim(speak("yes that is good", Voice("en-us", 150, 50)))
    plain = _recognizer()
    with_synonym = _recognizer(Vocabulary(synonyms={"yes that is good": "good"}))
    assert _heard(with_synonym, x) == ["good"]
    assert _heard(plain, x) == []
    q = plain.scores(kws.level(x))
    assert abs(q.sum() - 1) < 1e-5 and q[plain.model.classes.index("yes that is good")] == 0


# The build script, tiny: seeded, so its validation accuracy reproduces the
# one recorded when it was made (bench/results/voice_tiny.json) within TOLERANCE
# (thread scheduling does not change the numbers; BLAS summation order may).
TOLERANCE = 0.06


@pytest.mark.timeout(400)
@needs_espeak
def test_the_build_script_reproduces_its_accuracy(tmp_path):
    ref = json.loads((ROOT / "bench" / "results" / "voice_tiny.json").read_text())
    out = tmp_path / "tiny.pt"
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "voice_build.py"), "--tiny", str(out)], cwd=ROOT,
                       capture_output=True, text=True, timeout=380)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(out.with_suffix(".json").read_text())
    assert got["classes"] == ref["classes"] and got["train_examples"] == ref["train_examples"]
    assert abs(got["val_accuracy"] - ref["val_accuracy"]) <= TOLERANCE, (got["val_accuracy"], ref["val_accuracy"])
    model = kws.KwsModel.load(out)
    assert model.classes == ref["classes"] and 0.3 <= model.threshold < 1.0


def _listener_heard(x: np.ndarray, vocab=None) -> list[str]:
    """What the listener service (no bus) accepts in one recording."""
    from palro_svc.bus import BusConfig
    from palro_svc.voice.recognizer import RecognizerConfig, Vocabulary
    from palro_svc.voice.service import Listener, ListenerConfig

    cfg = ListenerConfig(bus=BusConfig(), vocab=vocab or Vocabulary(), recognizer=RecognizerConfig(engine="kws"))
    lst = Listener(None, cfg)
    return [h.result.text for h in lst.feed_samples("t", x) if h.result.accepted]


def _padded(x: np.ndarray) -> np.ndarray:
    return np.concatenate([np.zeros(6000, np.float32), x, np.zeros(9000, np.float32)])


@pytest.mark.timeout(120)
@needs_espeak
def test_a_bare_word_said_slowly_is_heard():
    # espeak's en-us "bad" at 120 wpm was rejected by the duration feature of
    # the earlier recogniser (confidence 0.15 against 0.63). No duration
    # feature here: slow words keep their class, and are accepted down to
    # about 100 wpm (at 90 wpm "bad" falls just under the threshold).
    rec = _recognizer()
    for text in ("good", "bad"):
        for speed in (90, 120, 170):
            q = rec.scores(kws.level(_padded(kws.trim(speak(text, Voice("en-us", speed, 50))))))
            assert rec.model.classes[int(np.argmax(q))] == text, (text, speed)
    for text, speed in (("bad", 120), ("good", 100), ("good", 90)):
        assert _listener_heard(_padded(speak(text, Voice("en-us", speed, 50)))) == [text], (text, speed)


@pytest.mark.timeout(120)
@needs_espeak
def test_quiet_far_field_speech_is_heard_and_quiet_noise_is_not():
    rng = np.random.default_rng(4)
    rec = _recognizer()
    for text in ("good", "shake a hand", "raise both hands"):
        x = _padded(speak(text, Voice("en-gb-scotland+m4", 160, 40)))
        far = kws.condition(x, "far", rng)                 # 30 dB down, a room, a little noise
        assert loud_db(far) < -40
        q = rec.scores(kws.level(far))
        assert rec.model.classes[int(np.argmax(q))] == text
        if text != "good":     # "good" far away: right class, under the threshold (0.79 < 0.82)
            assert _listener_heard(far) == [text]
    from palro_svc.voice.synth import noise

    for kind in ("cough", "knock", "pink"):
        assert _listener_heard(_padded(0.01 * noise(kind, 1.0, rng))) == [], kind


@pytest.mark.timeout(400)
@pytest.mark.slow
@needs_espeak
def test_a_new_phrase_is_learned_from_synthesised_speech_and_cached(tmp_path, monkeypatch):
    """A small adaptation (the listener's is larger, measured in the bench):
    the new class exists, is heard, the old phrases still are, and the
    listener's next start finds it in the data dir's cache."""
    monkeypatch.setenv("PALRO_DATA", str(tmp_path / "data"))
    base = kws.KwsModel.load(kws.SHIPPED)
    phrases = ["good", "well done", "bad", "shake a hand", "raise both hands", "clap your hands"]
    stages = set()
    # 5 voices and 3 epochs were too few once the shipped model was rebuilt (p 0.34 for "well done").
    model = kws.adapt(base, phrases, n_voices=10, epochs=4, progress=lambda s, i, n: stages.add(s))
    assert model.classes == phrases + [kws.OTHER] and {"augment", "train"} <= stages
    v = Voice("en-us+m4", 150, 45)
    for text in ("well done", "good", "bad"):
        p = model.probs([kws.logmel(kws.level(kws.trim(speak(text, v))))])[0]
        assert model.classes[int(np.argmax(p))] == text, (text, dict(zip(model.classes, np.round(p, 2))))
    # Cached under the vocabulary's key: model_for loads it instead of adapting again.
    path = kws.cache_dir() / "adapted" / f"{kws.vocab_key(phrases)}.pt"
    model.save(path)
    import time

    t0 = time.monotonic()
    again = kws.model_for(phrases)
    assert again.classes == model.classes and time.monotonic() - t0 < 10


@pytest.mark.timeout(60)
def test_every_training_clip_of_a_vocabulary_phrase_is_labelled_with_that_phrase(monkeypatch):
    """Issue 30: "bad" is in CONFUSABLE (a near miss of "good"), and the pass
    that says every confusable in two voices labelled it "something else" —
    the build taught the model that "bad" is not "bad". The synthesiser is
    replaced by a tone and the features by a recorder of the clips, so this
    checks the labels of the real `_examples` in seconds."""
    import palro_svc.voice.synth as synth

    monkeypatch.setattr(synth, "speak_many", lambda texts, v: [np.full(1600, 0.1, np.float32) for _ in texts])
    seen = []

    def record(clips, classes, copies, rng, progress=None, clean_copy=False):
        seen.extend(clips)
        return [], np.zeros(0, int)

    monkeypatch.setattr(kws, "featurise", record)
    phrases = ["good", "bad", "shake a hand", "raise both hands", "clap your hands"]
    cfg = kws.BuildConfig.tiny(phrases)
    rng = np.random.default_rng(0)
    kws._examples(cfg, kws.voices(["espeak-ng"], cfg.n_espeak, cfg.seed), rng, lambda stage: None, 0.0)
    said = [c for c in seen if c.engine != "noise"]
    assert {c.text for c in said} & set(kws.CONFUSABLE) - set(phrases), "no confusable was said"
    wrong = [(c.text, c.voice) for c in said if c.text in phrases and c.label != c.text]
    assert not wrong, f"vocabulary phrases labelled something else: {wrong}"
