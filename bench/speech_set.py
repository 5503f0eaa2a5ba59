"""The voice bench's speech set, synthesised at run time with espeak-ng (nothing committed).

    python bench/speech_set.py OUT_DIR     # writes OUT_DIR/*.wav and OUT_DIR/set.json

Two splits with nothing in common but the vocabulary: the "tune" split sets
the listener's threshold, the "held" split (other voices, speeds, pitches and
other non-vocabulary phrases) measures it. Every phrase and every other
phrase is clean and with pink noise at 20 and 10 dB SNR; the noises are
coughs, claps, knocks, hum, white and pink noise.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from palro_svc.voice.audio import write_wav  # noqa: E402
from palro_svc.voice.synth import NOISES, Voice, add_noise, noise, pad, speak  # noqa: E402

PHRASES = ["good", "bad", "shake a hand", "raise both hands", "clap your hands"]
OTHER = {
    # Near misses on purpose: a vocabulary word inside a longer phrase must not count.
    "tune": ["hello there", "turn to the left", "what time is it", "open the door", "thank you very much",
             "good morning", "that is bad luck", "shake it off", "hand me the cup", "raise the volume",
             "goodbye", "good luck", "bad weather", "raise your voice", "clap twice", "hands off"],
    "held": ["sit down please", "walk forward", "where is the ball", "look at me", "it is raining today",
             "good night", "not bad at all", "clap along", "wave your arms", "turn around slowly"],
}
VOICES = {
    # The tune split spans the speeds of the held-out one (and slower): the
    # word's duration is a rejection feature, fitted here. en-us at 120 wpm is
    # the simulated instructor's voice (palro_svc/voice/simulated.py).
    "tune": [Voice("en-us", 150, 50), Voice("en-gb+m3", 175, 40), Voice("en-us+f2", 140, 65),
             Voice("en-gb-x-rp+f4", 190, 55), Voice("en-us+m2", 115, 45), Voice("en-gb+f5", 215, 60),
             Voice("en-us", 120, 50)],
    "held": [Voice("en-gb-scotland+f3", 125, 70), Voice("en-029+m5", 200, 35), Voice("en-us-nyc+f1", 165, 80),
             Voice("en+m7", 220, 45)],
}
SNRS = [None, 20.0, 10.0]


@dataclass
class Item:
    name: str
    split: str
    kind: str            # "phrase", "other", "noise"
    text: str            # what was said (the noise's kind for a noise)
    voice: str
    snr: float | None
    audio: np.ndarray | None = None

    @property
    def condition(self) -> str:
        return "clean" if self.snr is None else f"snr{int(self.snr)}"


def build(seed: int = 0, splits=("tune", "held"), noises_per_kind: int = 3) -> list[Item]:
    rng = np.random.default_rng(seed)
    items: list[Item] = []
    for split in splits:
        for vi, voice in enumerate(VOICES[split]):
            for kind, texts in (("phrase", PHRASES), ("other", OTHER[split])):
                for text in texts:
                    x = pad(speak(text, voice))
                    for snr in SNRS:
                        name = f"{split}_v{vi}_{kind}_{text.replace(' ', '-')}_{'clean' if snr is None else int(snr)}"
                        items.append(Item(name, split, kind, text, voice.label, snr, add_noise(x, snr, rng)))
        for kind in NOISES:
            for i in range(noises_per_kind):
                x = pad(noise(kind, 0.6 + 0.6 * rng.random(), rng))
                items.append(Item(f"{split}_noise_{kind}_{i}", split, "noise", kind, "", None, x))
    return items


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    items = build(args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    meta = []
    for it in items:
        write_wav(args.out / f"{it.name}.wav", it.audio)
        d = asdict(it)
        d.pop("audio")
        meta.append(d)
    (args.out / "set.json").write_text(json.dumps(meta, indent=1))
    print(f"{len(items)} files in {args.out}")


if __name__ == "__main__":
    main()
