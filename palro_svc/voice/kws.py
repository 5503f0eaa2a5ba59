"""The keyword spotter: a small CRNN on log-mel features, trained on synthesised speech (issue 16).

Design (docs/voice.md has the measurements):

- Input: one utterance as the segmenter cut it (pocketsphinx's endpointer),
  levelled (`level`), as 40 log-mel bands every 10 ms, shifted so that the
  utterance's loud frames sit at 0 (the level drops out; the spectral shape
  and the noise floor under the speech stay).
- Network (`KwsNet`): three convolution blocks over time × frequency, a
  bidirectional GRU over time, attention and max pooling over the whole
  utterance (any duration: no duration cliff), one linear layer. About 150 k
  weights, ~0.3 MB as float16.
- Classes: the phrases the model was trained for and one "something else"
  class, fed with phrases that share words or sounds with the vocabulary
  ("gold", "bat", "good night", "not bad", "shake it off", "raise the
  price", "clap" alone, ...), other speech, noises and babble.
- Training speech (`synthesise`): espeak-ng in many voices, variants,
  speeds and pitches, and festival's voices (speakers' recordings); flite is
  held out for measuring (bench/bench_voice.py). Augmented (`augment`):
  speed, gain, pink/white/babble/hum noise at 5-30 dB SNR, synthetic
  reverberation, telephone band, other sample rates, a quiet far-field mix.
- A phrase the model does not know (a configured vocabulary) is learned by
  synthesising speech for it and fine-tuning the shipped model (`adapt`,
  cached in the data dir); an owner's few recordings fine-tune it to that
  voice (`enroll`).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from palro_svc.errors import BadRequest, NotFound
from palro_svc.voice.audio import RATE, resample

OTHER = "<other>"
N_MELS = 40
WIN, HOP, NFFT = 400, 160, 512
TARGET_DBFS = -20.0
MAX_GAIN_DB = 40.0
SHIPPED = Path(__file__).resolve().parent / "models" / "kws.pt"

# ---------------------------------------------------------------------------
# Level and features
# ---------------------------------------------------------------------------


def frame_db(x: np.ndarray, hop: int = HOP) -> np.ndarray:
    n = len(x) // hop
    if n == 0:
        return np.full(1, -120.0)
    f = np.asarray(x[:n * hop], np.float64).reshape(n, hop)
    return 10 * np.log10(np.mean(f * f, axis=1) + 1e-12)


def level_gain_db(x: np.ndarray) -> float:
    """The gain that brings the loud part of `x` (its 95th-percentile 10 ms
    frame) to TARGET_DBFS: quiet far-field speech is heard as well as close
    speech. At most MAX_GAIN_DB up (digital silence stays silence), and never
    so much that the peak clips."""
    if len(x) == 0:
        return 0.0
    loud = float(np.percentile(frame_db(x), 95))
    peak = float(np.max(np.abs(x))) + 1e-9
    g = min(TARGET_DBFS - loud, MAX_GAIN_DB, -20 * math.log10(peak) - 0.5)
    return g


def level(x: np.ndarray) -> np.ndarray:
    """`x` levelled (see level_gain_db), float32."""
    return (np.asarray(x, np.float32) * np.float32(10 ** (level_gain_db(x) / 20))).astype(np.float32)


class Leveller:
    """A causal automatic gain for a live stream, so a quiet speaker far from
    the microphone reaches the endpointer and the recogniser at the level of
    a near one. The gain follows the loudest 10 ms frame: instantly down on a
    louder frame (no clipped onsets), held `hold_s` (the pauses between
    words), then back up at `recover_db_s`; at most `max_gain_db` up, so a
    silent room's hiss is not raised to speech level."""

    def __init__(self, hold_s: float = 1.5, recover_db_s: float = 15.0, max_gain_db: float = 30.0):
        self.peak_db = TARGET_DBFS
        self.hold = int(hold_s * RATE / HOP)
        self.recover = recover_db_s * HOP / RATE
        self.max_gain_db = max_gain_db
        self.since_peak = 0

    def __call__(self, block: np.ndarray) -> np.ndarray:
        out = np.empty(len(block), np.float32)
        for i in range(0, len(block), HOP):
            part = block[i:i + HOP]
            db = 10 * math.log10(float(np.mean(np.square(part, dtype=np.float64))) + 1e-12)
            if db >= self.peak_db:
                self.peak_db, self.since_peak = db, 0
            else:
                self.since_peak += 1
                if self.since_peak > self.hold:
                    self.peak_db = max(db, self.peak_db - self.recover)
            g = min(self.max_gain_db, max(0.0, TARGET_DBFS + 5 - self.peak_db))
            out[i:i + HOP] = part * np.float32(10 ** (g / 20))
        return np.clip(out, -1, 1)


def _mel_filters() -> np.ndarray:
    def mel(f):
        return 2595 * np.log10(1 + f / 700)

    def hz(m):
        return 700 * (10 ** (m / 2595) - 1)

    pts = hz(np.linspace(mel(60), mel(7600), N_MELS + 2))
    bins = np.fft.rfftfreq(NFFT, 1 / RATE)
    fb = np.zeros((N_MELS, len(bins)))
    for i in range(N_MELS):
        lo, c, hi = pts[i], pts[i + 1], pts[i + 2]
        fb[i] = np.clip(np.minimum((bins - lo) / (c - lo), (hi - bins) / (hi - c)), 0, None)
    return fb


_FB = _mel_filters()
_WINDOW = np.hanning(WIN)


def logmel(x: np.ndarray) -> np.ndarray:
    """(frames, N_MELS) log-mel energies of a 16 kHz signal, level-free: the
    loud frames of the utterance sit at 0."""
    x = np.asarray(x, np.float64)
    if len(x) < WIN:
        x = np.pad(x, (0, WIN - len(x)))
    n = 1 + (len(x) - WIN) // HOP
    idx = np.arange(WIN)[None, :] + HOP * np.arange(n)[:, None]
    spec = np.abs(np.fft.rfft(x[idx] * _WINDOW, NFFT)) ** 2
    # einsum, not a matrix product: numpy's BLAS would start threads, and on a
    # shared two-core machine that made this 7 times slower (measured).
    m = np.log(np.einsum("tf,mf->tm", spec, _FB) + 1e-9)
    ref = np.percentile(m.max(axis=1), 90)
    return np.maximum(m - ref, -16.0).astype(np.float32)


# ---------------------------------------------------------------------------
# The network
# ---------------------------------------------------------------------------


def _torch():
    import torch

    return torch


def build_net(n_classes: int, width: int = 1):
    torch = _torch()
    nn = torch.nn

    class KwsNet(nn.Module):
        def __init__(self):
            super().__init__()
            c1, c2, c3, h = 16 * width, 32 * width, 48 * width, 64 * width

            def block(i, o, pool):
                return nn.Sequential(nn.Conv2d(i, o, 3, padding=1, bias=False), nn.BatchNorm2d(o), nn.ReLU(),
                                     nn.MaxPool2d(pool))

            self.conv = nn.Sequential(block(1, c1, (2, 2)), block(c1, c2, (2, 2)), block(c2, c3, (1, 2)))
            self.gru = nn.GRU(c3 * (N_MELS // 8), h, batch_first=True, bidirectional=True)
            self.att = nn.Linear(2 * h, 1)
            self.drop = nn.Dropout(0.2)
            self.out = nn.Linear(4 * h, n_classes)

        def embed(self, x):                          # x: (B, T, N_MELS)
            z = self.conv(x.unsqueeze(1))            # (B, C, T/4, N_MELS/8)
            z = z.permute(0, 2, 1, 3).flatten(2)     # (B, T/4, C·N_MELS/8)
            z, _ = self.gru(z)
            a = torch.softmax(self.att(z).squeeze(-1), dim=1)
            return torch.cat([(a.unsqueeze(-1) * z).sum(1), z.max(1).values], dim=1)

        def forward(self, x):
            return self.out(self.drop(self.embed(x)))

    return KwsNet()


def batch(feats: list[np.ndarray]):
    """Pad to the longest utterance with the silence value (-16), as a tensor."""
    torch = _torch()
    t = max(8, max(len(f) for f in feats))
    t += (-t) % 4
    out = np.full((len(feats), t, N_MELS), -16.0, np.float32)
    for i, f in enumerate(feats):
        out[i, :len(f)] = f
    return torch.from_numpy(out)


@dataclass
class KwsModel:
    """A trained network and what it knows: its classes, threshold, provenance."""

    classes: list[str]
    net: object
    threshold: float = 0.5
    meta: dict = field(default_factory=dict)
    width: int = 1

    def probs(self, feats: list[np.ndarray]) -> np.ndarray:
        torch = _torch()
        self.net.eval()
        with torch.no_grad():
            return torch.softmax(self.net(batch(feats)), dim=1).numpy()

    def probs_batched(self, xs: list[np.ndarray], size: int = 64) -> np.ndarray:
        """probs of many utterances, in batches of similar length."""
        order = np.argsort([len(x) for x in xs])
        out = np.zeros((len(xs), len(self.classes)), np.float32)
        for i in range(0, len(xs), size):
            ch = order[i:i + size]
            out[ch] = self.probs([xs[j] for j in ch])
        return out

    def embed(self, feats: list[np.ndarray]) -> np.ndarray:
        torch = _torch()
        self.net.eval()
        with torch.no_grad():
            return self.net.embed(batch(feats)).numpy()

    def save(self, path: Path) -> None:
        torch = _torch()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        state = {k: v.half() if v.is_floating_point() else v for k, v in self.net.state_dict().items()}
        tmp = path.with_suffix(".part")
        torch.save({"classes": self.classes, "threshold": self.threshold, "meta": self.meta,
                    "width": self.width, "state": state}, tmp)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> "KwsModel":
        torch = _torch()
        path = Path(path)
        if not path.is_file():
            raise NotFound(f"no keyword model at {path}")
        try:
            d = torch.load(path, map_location="cpu", weights_only=True)
            net = build_net(len(d["classes"]), d.get("width", 1))
            net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in d["state"].items()})
        except Exception as exc:
            raise BadRequest(f"{path}: not a keyword model ({exc})") from None
        net.eval()
        return cls(list(d["classes"]), net, float(d["threshold"]), dict(d.get("meta", {})), d.get("width", 1))

    def covers(self, phrases: Iterable[str]) -> bool:
        return set(phrases) <= set(self.classes)


# ---------------------------------------------------------------------------
# Training speech
# ---------------------------------------------------------------------------

# Phrases that share words or sounds with the default vocabulary: the
# "something else" class learns them (LLM-Synth4KWS's confusables). The
# bench measures false accepts on these and on CONFUSABLE_HELD, never trained.
CONFUSABLE = [
    "gold", "hood", "good night", "good morning", "goodbye", "good luck", "could", "wood", "goose", "get",
    "bat", "bed", "bad", "not bad", "bad luck", "bag", "bath", "back", "ban", "dad", "bud",
    "shake it off", "shake a leg", "shake", "take a hand", "make a hand", "shake the bed", "hand",
    "raise the price", "raise the volume", "raise your voice", "raise", "both", "rose both hands",
    "clap", "clap for them", "clap along", "clap twice", "wash your hands", "hands off", "hands",
    "clear your hands", "yes that is", "no that is", "that is", "yes", "no",
]
CONFUSABLE_HELD = [
    "goods", "god", "good game", "gud", "bald", "bass", "bid", "bad dog", "too bad",
    "shake hands", "shake your head", "break a hand", "raise a flag", "raise both arms",
    "clap your feet", "wash my hands", "slap your hands", "clap it out", "yes that is fine", "no that is sad",
]
SPEECH = [
    "hello there", "turn to the left", "what time is it", "open the door", "thank you very much",
    "sit down please", "walk forward", "where is the ball", "look at me", "it is raining today",
    "wave your arms", "turn around slowly", "how are you", "please stop", "come here", "let us go",
    "the weather is nice", "I am hungry", "see you later", "can you hear me", "one two three",
    "pick it up", "put it down", "that was fun", "try again", "very nice", "what is your name",
    "the cat sat on the mat", "robots are cool", "where are we going", "I do not know", "maybe later",
    "this is a test", "close the window", "listen to me", "stand up", "jump", "dance for me",
    "move your head", "bring me water", "switch off the light", "music", "seven", "okay",
]
HELD_SPEECH = ["good evening everyone", "bring the red box", "it is cold outside", "lift your leg",
               "what a lovely day", "say something", "nod your head", "the bus is late"]

ESPEAK_BASES = ["en-us", "en-gb", "en-gb-x-rp", "en-gb-scotland", "en-gb-x-gbclan", "en-gb-x-gbcwmd",
                "en-029", "en-us-nyc", "en"]
ESPEAK_VARIANTS = ["", "m1", "m2", "m3", "m4", "m5", "m6", "m7", "m8", "f1", "f2", "f3", "f4", "f5",
                   "klatt", "klatt2", "klatt3", "klatt4", "Alex", "Annie", "Andy", "Gene", "Jacky", "Lee",
                   "Michael", "Mike", "Storm", "adam", "anika", "aunty", "belinda", "benjamin", "boris",
                   "caleb", "david", "ed", "edward", "grandma", "grandpa", "john", "linda", "max", "norbert",
                   "paul", "quincy", "rob", "robert", "steph", "travis", "victor", "zac", "whisper"]
FESTIVAL_VOICES = ["kal_diphone", "ked_diphone", "cmu_us_slt_arctic_hts"]
FLITE_VOICES = ["kal", "awb", "rms", "slt"]


def voices(engines: Iterable[str], n_espeak: int, seed: int, speeds=(95, 240), festival_speeds=(110, 160, 210)):
    """Seeded voice configurations: espeak-ng voices × variants × speeds × pitches, festival's voices × speeds."""
    from palro_svc.voice.synth import Voice, engine_available

    rng = np.random.default_rng(seed)
    out = []
    engines = list(engines)
    if "espeak-ng" in engines:
        for _ in range(n_espeak):
            base = ESPEAK_BASES[rng.integers(len(ESPEAK_BASES))]
            var = ESPEAK_VARIANTS[rng.integers(len(ESPEAK_VARIANTS))]
            out.append(Voice(base + (f"+{var}" if var else ""), int(rng.integers(*speeds)), int(rng.integers(15, 95))))
    if "festival" in engines and engine_available("festival"):
        out += [Voice(v, s, engine="festival") for v in FESTIVAL_VOICES for s in festival_speeds]
    if "flite" in engines and engine_available("flite"):
        out += [Voice(v, s, engine="flite") for v in FLITE_VOICES for s in festival_speeds]
    return out


def trim(x: np.ndarray, margin_s: float = 0.05) -> np.ndarray:
    """The speech of a clean synthesised clip, without its silences."""
    db = frame_db(x)
    on = np.nonzero(db > db.max() - 40)[0]
    if len(on) == 0:
        return x
    a = max(0, on[0] * HOP - int(margin_s * RATE))
    b = min(len(x), (on[-1] + 1) * HOP + int(margin_s * RATE))
    return x[a:b]


@dataclass
class Clip:
    audio: np.ndarray
    label: str          # a phrase, or OTHER
    text: str           # what was said (the noise's kind for a noise)
    voice: str
    engine: str


def synthesise(phrases: list[str], others: list[str], voice_list, rng: np.random.Generator,
               others_per_voice: int = 14, progress: Callable[[int, int], None] | None = None) -> list[Clip]:
    """Each phrase in each voice, and `others_per_voice` of `others` drawn per voice."""
    from palro_svc.voice.synth import speak_many

    clips = []
    for i, v in enumerate(voice_list):
        extra = [others[j] for j in rng.choice(len(others), min(len(others), others_per_voice), replace=False)]
        texts = list(phrases) + extra
        try:
            audio = speak_many(texts, v)
        except BadRequest:
            continue   # a variant this espeak-ng lacks: the others are enough
        for t, x in zip(texts, audio):
            clips.append(Clip(trim(x), t if t in phrases else OTHER, t, v.label, v.engine))
        if progress:
            progress(i + 1, len(voice_list))
    return clips


def noise_clips(n: int, rng: np.random.Generator, speech_pool: list[np.ndarray] | None = None) -> list[Clip]:
    """Non-speech for the "something else" class: the bench's noise kinds,
    tones, and babble (overlapped reversed speech: speech-like, no words)."""
    from palro_svc.voice.synth import NOISES, noise

    out = []
    for i in range(n):
        kind = (list(NOISES) + ["tones", "babble"])[i % (len(NOISES) + 2)]
        sec = 0.3 + 1.5 * rng.random()
        if kind == "tones":
            t = np.arange(int(sec * RATE)) / RATE
            f = 150 + 900 * rng.random(3)
            x = sum(np.sin(2 * np.pi * fi * t) for fi in f) * np.exp(-t * rng.random() * 3)
        elif kind == "babble" and speech_pool:
            m = int(sec * RATE)
            x = np.zeros(m)
            for _ in range(3):
                s = speech_pool[rng.integers(len(speech_pool))][::-1]
                s = np.resize(s, m)
                x += s * (0.5 + rng.random())
        else:
            x = noise(kind if kind != "babble" else "pink", sec, rng)
        x = np.asarray(x, np.float32)
        x = 0.5 * x / (np.max(np.abs(x)) + 1e-9)
        out.append(Clip(x.astype(np.float32), OTHER, kind, "", "noise"))
    return out


# ---------------------------------------------------------------------------
# Augmentation: the conditions a robot's microphone hears
# ---------------------------------------------------------------------------


def _pink(n: int, rng: np.random.Generator, tilt: float = 1.0) -> np.ndarray:
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1 / RATE)
    f[0] = f[1]
    x = np.fft.irfft(spec * f ** (-tilt / 2), n)
    return x / (np.std(x) + 1e-9)


def add_noise_snr(x: np.ndarray, snr_db: float, rng: np.random.Generator, kind: str = "pink") -> np.ndarray:
    """Noise `snr_db` under the speech's loud frames (as bench/speech_set.py measures SNR)."""
    n = len(x)
    if kind == "hum":
        t = np.arange(n) / RATE
        z = sum(np.sin(2 * np.pi * 50 * k * t + rng.random() * 6) / k for k in (1, 2, 3, 4))
        z = z / (np.std(z) + 1e-9)
    else:
        z = _pink(n, rng, {"pink": 1.0, "white": 0.0, "brown": 2.0}.get(kind, 1.0))
    speech = x[np.abs(x) > 0.02 * (np.max(np.abs(x)) + 1e-9)]
    s = float(np.sqrt(np.mean(np.square(speech if len(speech) else x, dtype=np.float64)) + 1e-12))
    return (x + z * s * 10 ** (-snr_db / 20)).astype(np.float32)


def reverb(x: np.ndarray, rng: np.random.Generator, rt60: float | None = None, direct: float | None = None) -> np.ndarray:
    """A synthetic room: direct sound, then exponentially decaying noise (RT60 0.2-0.9 s)."""
    rt60 = rt60 if rt60 is not None else 0.2 + 0.7 * rng.random()
    n = int(rt60 * RATE)
    t = np.arange(n) / RATE
    h = rng.standard_normal(n) * np.exp(-6.9 * t / rt60)
    h[: int(0.002 * RATE)] = 0
    h /= np.sqrt(np.sum(h * h)) + 1e-9
    d = direct if direct is not None else 0.5 + 1.5 * rng.random()   # direct-to-reverberant ratio (linear)
    h *= 1.0 / d
    h[0] = 1.0
    m = len(x) + n - 1
    y = np.fft.irfft(np.fft.rfft(x, m) * np.fft.rfft(h, m), m)
    return (y / (np.max(np.abs(y)) + 1e-9) * np.max(np.abs(x))).astype(np.float32)


def band(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    spec = np.fft.rfft(x)
    f = np.fft.rfftfreq(len(x), 1 / RATE)
    spec[(f < lo) | (f > hi)] = 0
    return np.fft.irfft(spec, len(x)).astype(np.float32)


def condition(x: np.ndarray, name: str, rng: np.random.Generator) -> np.ndarray:
    """One of the bench's named conditions (what a robot hears)."""
    if name == "clean":
        return x
    if name == "snr20":
        return add_noise_snr(x, 20, rng)
    if name == "snr10":
        return add_noise_snr(x, 10, rng)
    if name == "reverb":
        return reverb(x, rng, rt60=0.6, direct=0.7)
    if name == "far":
        # A metre or two away: 30 dB quieter, a little room and a little noise.
        y = reverb(x, rng, rt60=0.4, direct=1.0)
        return (add_noise_snr(y, 15, rng) * 10 ** (-30 / 20)).astype(np.float32)
    if name == "phone":
        return band(resample(resample(x, RATE, 8000), 8000, RATE), 300, 3400)
    raise BadRequest(f"unknown condition {name!r}")


CONDITIONS = ("clean", "snr20", "snr10", "reverb", "far")


def augment(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random rendering of a clean clip: speed, band, room, noise, gain, silence around it."""
    y = np.asarray(x, np.float32)
    r = rng.random()
    if r < 0.7:                       # speed (pitch and tempo together)
        y = resample(y, RATE, int(RATE * (0.85 + 0.3 * rng.random())))
    if rng.random() < 0.15:           # another recorder's sample rate
        sr = int(rng.choice([8000, 11025, 22050]))
        y = resample(resample(y, RATE, sr), sr, RATE)
    if rng.random() < 0.1:            # telephone
        y = band(y, 300, 3400)
    # Silence before and after, as the endpointer cuts it.
    y = np.concatenate([np.zeros(int(rng.uniform(0.02, 0.3) * RATE), np.float32), y,
                        np.zeros(int(rng.uniform(0.1, 0.35) * RATE), np.float32)])
    if rng.random() < 0.35:
        y = reverb(y, rng)
    p = rng.random()
    if p < 0.7:
        kind = str(rng.choice(["pink", "pink", "white", "brown", "hum"]))
        y = add_noise_snr(y, float(rng.choice([30, 20, 15, 10, 5])), rng, kind)
    y = y + (1e-4 * rng.standard_normal(len(y))).astype(np.float32)   # a recorder's floor
    y = y * np.float32(10 ** (rng.uniform(-35, 0) / 20))
    return level(y)


# ---------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------


def featurise(clips: list[Clip], classes: list[str], copies: int, rng: np.random.Generator,
              progress: Callable[[int, int], None] | None = None, clean_copy: bool = True):
    """Each clip as `copies` augmented feature matrices (plus a clean one)."""
    idx = {c: i for i, c in enumerate(classes)}
    xs, ys = [], []
    for i, c in enumerate(clips):
        y = idx.get(c.label, idx[OTHER])
        if clean_copy:
            xs.append(logmel(level(np.concatenate([np.zeros(1600, np.float32), c.audio, np.zeros(3200, np.float32)]))))
            ys.append(y)
        for _ in range(copies):
            xs.append(logmel(augment(c.audio, rng)))
            ys.append(y)
        if progress and (i % 50 == 0 or i == len(clips) - 1):
            progress(i + 1, len(clips))
    return xs, np.array(ys, np.int64)


def train_net(xs, ys, classes: list[str], epochs: int, seed: int, net=None, lr: float = 3e-3, width: int = 1,
              batch_size: int = 48, progress: Callable[[int, int], None] | None = None, freeze_conv: bool = False):
    """Adam on cross-entropy, classes weighted by their inverse frequency;
    SpecAugment-style time and band masks on the features."""
    torch = _torch()
    torch.manual_seed(seed)
    gen = np.random.default_rng(seed)
    net = net if net is not None else build_net(len(classes), width)
    counts = np.bincount(ys, minlength=len(classes)).astype(np.float64)
    w = torch.tensor((counts.sum() / np.maximum(counts, 1) / len(classes)) ** 0.5, dtype=torch.float32)
    params = [p for n, p in net.named_parameters() if not (freeze_conv and n.startswith("conv."))]
    opt = torch.optim.Adam(params, lr=lr, weight_decay=1e-4)
    steps = epochs * math.ceil(len(xs) / batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=max(1, steps))
    lossf = torch.nn.CrossEntropyLoss(weight=w, label_smoothing=0.05)
    # Similar lengths in a batch: less padding, faster.
    order_by_len = np.argsort([len(x) for x in xs])
    done = 0
    for ep in range(epochs):
        net.train()
        chunks = [order_by_len[i:i + batch_size] for i in range(0, len(xs), batch_size)]
        gen.shuffle(chunks)
        for ch in chunks:
            feats = []
            for j in ch:
                f = xs[j].copy()
                if gen.random() < 0.5:
                    a = gen.integers(0, N_MELS - 6)
                    f[:, a:a + gen.integers(1, 6)] = -16.0
                if gen.random() < 0.3 and len(f) > 20:
                    a = gen.integers(0, len(f) - 5)
                    f[a:a + gen.integers(1, 5)] = -16.0
                feats.append(f)
            xb, yb = batch(feats), torch.from_numpy(ys[ch])
            opt.zero_grad()
            loss = lossf(net(xb), yb)
            loss.backward()
            opt.step()
            sched.step()
            done += 1
            if progress:
                progress(done, steps)
    net.eval()
    return net


def pick_threshold(model: KwsModel, xs, ys, max_fa: float = 0.005) -> float:
    """The lowest confidence threshold with at most `max_fa` false accepts on
    these (validation) examples: a conservative operating point."""
    p = model.probs_batched(xs)
    other = model.classes.index(OTHER)
    top = p.argmax(1)
    conf = p.max(1)
    neg = ys == other
    for t in np.round(np.arange(0.3, 0.995, 0.01), 3):
        fa = np.mean((top[neg] != other) & (conf[neg] >= t)) if neg.any() else 0.0
        if fa <= max_fa:
            return float(t)
    return 0.99


@dataclass
class BuildConfig:
    """What `build` makes; `tiny` is the test's few-minute version."""

    phrases: list[str]
    n_espeak: int = 90
    val_espeak: int = 12
    others_per_voice: int = 16
    copies: int = 3
    noises: int = 400
    epochs: int = 14
    seed: int = 0
    width: int = 1

    @classmethod
    def tiny(cls, phrases: list[str]) -> "BuildConfig":
        return cls(phrases, n_espeak=10, val_espeak=3, others_per_voice=8, copies=1, noises=40, epochs=4)


def build(cfg: BuildConfig, progress: Callable[[str, int, int], None] | None = None,
          cache: Path | None = None) -> KwsModel:
    """Synthesise, augment, train and pick the threshold: the whole model, from a seed.

    Training voices: espeak-ng and festival. Validation (threshold): other
    espeak-ng voices. flite is never used here: the bench reports on it.
    `cache`: a file that keeps the features of this configuration, so that
    a second build (another training) skips the synthesis."""
    torch = _torch()
    torch.set_num_threads(1)
    t0 = time.time()
    rng = np.random.default_rng(cfg.seed)
    classes = list(cfg.phrases) + [OTHER]
    pr = (lambda stage: (lambda i, n: progress(stage, i, n))) if progress else (lambda stage: None)
    train_voices = voices(["espeak-ng", "festival"], cfg.n_espeak, cfg.seed)
    # The examples depend on everything but the training's length.
    key = hashlib.sha256(repr(sorted((k, v) for k, v in vars(cfg).items() if k != "epochs")).encode()).hexdigest()[:12]
    if cache is not None and Path(cache).is_file() and np.load(cache, allow_pickle=False)["key"] == key:
        z = np.load(cache, allow_pickle=False)
        cut = lambda flat, lens: np.split(flat, np.cumsum(lens)[:-1])  # noqa: E731
        xs, ys = cut(z["x"], z["xl"]), z["y"]
        vx, vy = cut(z["vx"], z["vxl"]), z["vy"]
        n_clips, t_synth = int(z["n_clips"]), 0.0
    else:
        xs, ys, vx, vy, n_clips, t_synth = _examples(cfg, train_voices, rng, pr, t0)
        if cache is not None:
            np.savez(cache, key=key, x=np.concatenate(xs), xl=[len(x) for x in xs], y=ys,
                     vx=np.concatenate(vx), vxl=[len(x) for x in vx], vy=vy, n_clips=n_clips)
    t1 = time.time()
    net = train_net(xs, ys, classes, cfg.epochs, cfg.seed, width=cfg.width, progress=pr("train"))
    model = KwsModel(classes, net, 0.5, width=cfg.width)
    model.threshold = pick_threshold(model, vx, vy)
    pv = model.probs_batched(vx)
    model.meta = {
        "seed": cfg.seed, "phrases": list(cfg.phrases), "train_voices": len(train_voices),
        "train_examples": len(xs), "clips": n_clips, "epochs": cfg.epochs, "copies": cfg.copies,
        "synth_s": round(t_synth, 1), "train_s": round(time.time() - t1, 1), "total_s": round(time.time() - t0, 1),
        "val_accuracy": float(np.mean(pv.argmax(1) == vy)),
        "params": int(sum(p.numel() for p in net.parameters())),
        "engines": ["espeak-ng", "festival"], "held_out_engine": "flite",
    }
    return model


def confusables_for(phrases: Iterable[str]) -> list[str]:
    """CONFUSABLE without the vocabulary's own phrases: "bad" is a near miss
    of "good" but a phrase of the default vocabulary, and said with no
    phrases to label it (the every-confusable pass below) it was labelled
    "something else" (issue 30)."""
    phrases = set(phrases)
    return [t for t in CONFUSABLE if t not in phrases]


def _examples(cfg: BuildConfig, train_voices, rng, pr, t0):
    """The training and validation features of `build`."""
    classes = list(cfg.phrases) + [OTHER]
    val_voices = voices(["espeak-ng"], cfg.val_espeak, cfg.seed + 1000)
    confusable = confusables_for(cfg.phrases)
    others = confusable + SPEECH
    clips = synthesise(cfg.phrases, others, train_voices, rng, cfg.others_per_voice, pr("synthesise"))
    # Every confusable in some voice even with few voices.
    clips += synthesise([], confusable, train_voices[:2], rng, len(confusable))
    val = synthesise(cfg.phrases, others, val_voices, rng, cfg.others_per_voice)
    pool = [c.audio for c in clips if c.label == OTHER][:200]
    clips += noise_clips(cfg.noises, rng, pool)
    val += noise_clips(max(20, cfg.noises // 5), rng, pool)
    t_synth = time.time() - t0
    xs, ys = featurise(clips, classes, cfg.copies, rng, pr("augment"))
    vx, vy = featurise(val, classes, 1, rng, clean_copy=True)
    return xs, ys, vx, vy, len(clips), t_synth


# ---------------------------------------------------------------------------
# Adapting: a new phrase, an owner's voice
# ---------------------------------------------------------------------------


def vocab_key(phrases: Iterable[str]) -> str:
    return hashlib.sha256("\n".join(sorted(phrases)).encode()).hexdigest()[:12]


def _replay(model_phrases: list[str], new: list[str], rng: np.random.Generator, n_voices: int, seed: int):
    """Synthesised speech for an adapted model: every phrase (old and new) and
    the "something else" phrases, in fresh voices of the training engines."""
    vs = voices(["espeak-ng", "festival"], n_voices, seed, festival_speeds=(150,))
    return synthesise(list(dict.fromkeys(model_phrases + new)), CONFUSABLE + SPEECH, vs, rng, 8)


def adapt(base: KwsModel, phrases: list[str], seed: int = 0, n_voices: int = 20, epochs: int = 4,
          progress: Callable[[str, int, int], None] | None = None) -> KwsModel:
    """A model for a vocabulary with phrases `base` was not trained on: speech
    for every phrase is synthesised and the network fine-tuned from `base`
    (its convolutions and GRU kept, a new output layer for the new classes)."""
    torch = _torch()
    torch.set_num_threads(1)
    t0 = time.time()
    rng = np.random.default_rng(seed)
    classes = list(phrases) + [OTHER]
    pr = (lambda stage: (lambda i, n: progress(stage, i, n))) if progress else (lambda stage: None)
    clips = _replay([], list(phrases), rng, n_voices, seed + 17)
    if progress:
        progress("synthesise", 1, 1)
    pool = [c.audio for c in clips if c.label == OTHER][:100]
    clips += noise_clips(80, rng, pool)
    # The new phrase's own confusables: its words alone and in other phrases.
    new = [p for p in phrases if p not in base.classes]
    confus = sorted({w for p in new for w in p.split() if w not in phrases and len(w) > 2})
    if confus:
        clips += synthesise([], confus, voices(["espeak-ng"], 6, seed + 29), rng, len(confus))
    xs, ys = featurise(clips, classes, 2, rng, pr("augment"))
    net = build_net(len(classes), base.width)
    state = {k: v for k, v in base.net.state_dict().items() if not k.startswith("out.")}
    net.load_state_dict(state, strict=False)
    # The old phrases keep their output rows: a warm start for them.
    with torch.no_grad():
        for i, c in enumerate(classes):
            if c in base.classes:
                j = base.classes.index(c)
                net.out.weight[i] = base.net.out.weight[j]
                net.out.bias[i] = base.net.out.bias[j]
    net = train_net(xs, ys, classes, epochs, seed, net=net, lr=2e-3, progress=pr("train"))
    meta = dict(base.meta, adapted_from=base.meta.get("phrases"), phrases=list(phrases),
                adapt_s=round(time.time() - t0, 1), adapt_examples=len(xs))
    return KwsModel(classes, net, base.threshold, meta, base.width)


def enroll(base: KwsModel, recordings: dict[str, list[np.ndarray]], seed: int = 0, copies: int = 12,
           epochs: int = 4, progress: Callable[[str, int, int], None] | None = None) -> KwsModel:
    """Fine-tune `base` to one speaker: their 3-5 recordings of each phrase,
    each augmented `copies` times, mixed with synthesised speech (all
    phrases and the "something else" class) so nothing else is forgotten."""
    torch = _torch()
    torch.set_num_threads(1)
    missing = [p for p in recordings if p not in base.classes]
    if missing:
        raise BadRequest(f"the model does not know {', '.join(map(repr, missing))}: adapt the vocabulary first")
    rng = np.random.default_rng(seed)
    own = [Clip(trim(level(x)), p, p, "owner", "owner") for p, xs in recordings.items() for x in xs]
    replay = _replay([c for c in base.classes if c != OTHER], [], rng, 10, seed + 41)
    replay += noise_clips(40, rng, [c.audio for c in replay if c.label == OTHER][:50])
    xs, ys = featurise(own, base.classes, copies, rng)
    rx, ry = featurise(replay, base.classes, 1, rng)
    net = build_net(len(base.classes), base.width)
    net.load_state_dict(base.net.state_dict())
    net = train_net(xs + rx, np.concatenate([ys, ry]), base.classes, epochs, seed, net=net, lr=1e-3,
                    progress=(lambda i, n: progress("train", i, n)) if progress else None)
    meta = dict(base.meta, enrolled={p: len(v) for p, v in recordings.items()})
    return KwsModel(list(base.classes), net, base.threshold, meta, base.width)


# ---------------------------------------------------------------------------
# Where models live
# ---------------------------------------------------------------------------


def cache_dir() -> Path:
    from palro_svc.paths import data_dir

    return data_dir() / "voice"


def user_path(user: str) -> Path:
    import re

    if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", user or ""):
        raise BadRequest(f"invalid user name {user!r}: use 1-64 letters, digits, '_' or '-'")
    return cache_dir() / "users" / f"{user}.pt"


def model_for(phrases: list[str], user: str | None = None,
              progress: Callable[[str, int, int], None] | None = None) -> KwsModel:
    """The model for this vocabulary: the user's enrolled one, the shipped
    one, a cached adaptation, or a new adaptation (cached)."""
    if user:
        path = user_path(user)
        if not path.is_file():
            raise NotFound(f"no enrolment for user {user!r}: run `palro listen enroll --user {user}`")
        m = KwsModel.load(path)
        if not m.covers(phrases):
            raise BadRequest(f"user {user!r} was enrolled for {', '.join(c for c in m.classes if c != OTHER)}; "
                             "enrol again for this vocabulary")
        return m
    base = KwsModel.load(SHIPPED)
    if base.covers(phrases):
        return base
    path = cache_dir() / "adapted" / f"{vocab_key(phrases)}.pt"
    if path.is_file():
        m = KwsModel.load(path)
        if m.covers(phrases):
            return m
    m = adapt(base, list(phrases), progress=progress)
    m.save(path)
    (path.with_suffix(".json")).write_text(json.dumps(m.meta, indent=1))
    return m
