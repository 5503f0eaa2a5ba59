"""The held-out-engine speech set: flite's voices, never used in training or tuning (issue 16).

Every vocabulary phrase in the bench's conditions (clean, pink noise at 20
and 10 dB SNR, a reverberant room, quiet far-field); the confusable phrases
(some the "something else" class was trained on, said by another engine, and
all of CONFUSABLE_HELD, never trained on) and other speech clean, at 10 dB
and far-field; noises in every condition.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from palro_svc.voice import kws  # noqa: E402
from palro_svc.voice.synth import NOISES, Voice, noise, speak_many  # noqa: E402

PHRASES = ["good", "bad", "shake a hand", "raise both hands", "clap your hands"]
SPEEDS = (125, 190)
# The second held-out engine: a Piper voice (neural, trained on one person's
# recordings), never used in training or tuning either; its speeds span both
# of flite's. Noises are the same for every engine and are measured once.
PIPER = [Voice("joe", s, engine="piper") for s in (125, 160, 190)]
# The phrases in every condition; the near misses in three (the machine the
# bench runs on is small, and the baseline decodes each clip twice).
OTHER_CONDITIONS = ("clean", "snr10", "far")


@dataclass
class Item:
    kind: str           # "phrase", "confusable", "confusable_held", "speech", "noise"
    text: str
    voice: str
    condition: str
    audio: np.ndarray


def around(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Silence before and after, as a recording has it (the endpointer needs some)."""
    z = np.zeros
    return np.concatenate([z(int(rng.uniform(0.3, 0.6) * 16000), np.float32), x,
                           z(int(rng.uniform(0.5, 0.8) * 16000), np.float32)])


def build(seed: int = 7, phrases=PHRASES, n_trained_confusables: int = 8, noises_per_condition: int = 30,
          voices_=None, conditions=kws.CONDITIONS, other_conditions=OTHER_CONDITIONS,
          held_confusables=None, speech=None) -> list[Item]:
    rng = np.random.default_rng(seed)
    items: list[Item] = []
    vs = voices_ or [Voice(v, s, engine="flite") for v in kws.FLITE_VOICES for s in SPEEDS]
    held = kws.CONFUSABLE_HELD if held_confusables is None else held_confusables
    speech = kws.HELD_SPEECH[:4] if speech is None else speech
    for v in vs:
        conf = [kws.CONFUSABLE[i] for i in rng.choice(len(kws.CONFUSABLE), n_trained_confusables, replace=False)
                if kws.CONFUSABLE[i] not in phrases]
        texts = list(phrases) + conf + list(held) + list(speech)
        kinds = (["phrase"] * len(phrases) + ["confusable"] * len(conf) + ["confusable_held"] * len(held)
                 + ["speech"] * len(speech))
        for kind, text, x in zip(kinds, texts, speak_many(texts, v)):
            x = kws.trim(x)
            for cond in (conditions if kind == "phrase" else other_conditions):
                items.append(Item(kind, text, v.label, cond, kws.condition(around(x, rng), cond, rng)))
    for cond in conditions:
        for i in range(noises_per_condition):
            kind = NOISES[i % len(NOISES)]
            x = noise(kind, 0.4 + 1.2 * rng.random(), rng)
            items.append(Item("noise", kind, "", cond, kws.condition(around(x, rng), cond, rng)))
    return items
