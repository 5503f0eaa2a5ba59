"""The synthesisers behind the bench's speech sets: Piper, the second held-out engine (issue 16)."""

import numpy as np
import pytest

from palro_svc.errors import BadRequest
from palro_svc.voice.audio import RATE
from palro_svc.voice.kws import level
from palro_svc.voice.recognizer import Recognizer, Vocabulary
from palro_svc.voice.synth import Voice, engine_available, pad, speak, speak_many

JOE = Voice("joe", 160, engine="piper")


@pytest.mark.timeout(120)
def test_piper_says_each_text_in_order_at_the_asked_pace():
    assert engine_available("piper")   # installed with the test extra (pyproject.toml)
    texts = ["good", "raise both hands", "bad", "no that is bad"]
    xs = speak_many(texts, JOE)
    assert len(xs) == len(texts) and all(x.dtype == np.float32 and np.abs(x).max() > 0.05 for x in xs)
    dur = [len(x) / RATE for x in xs]
    # One process for all four: the files come back in the lines' order.
    assert dur[0] < dur[1] and dur[2] < dur[3], dur
    slow = speak("raise both hands", Voice("joe", 110, engine="piper"))
    assert len(slow) / RATE > 1.2 * dur[1]


@pytest.mark.timeout(120)
def test_the_grammar_hears_a_piper_phrase():
    rec = Recognizer(Vocabulary())
    for text in ("raise both hands", "clap your hands"):
        assert rec.recognize(level(pad(speak(text, JOE)))).heard == text


def test_piper_refuses_an_unknown_voice_and_a_text_of_two_lines():
    with pytest.raises(BadRequest, match="unknown piper voice"):
        speak("good", Voice("nobody", engine="piper"))
    with pytest.raises(BadRequest, match="one non-empty line"):
        speak_many(["good\nbad"], JOE)
