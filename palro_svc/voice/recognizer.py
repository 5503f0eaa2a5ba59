"""Segmentation and recognition: pocketsphinx 5, fully offline, with its bundled en-us model.

Design (docs/voice.md has the measurements behind it):

- Segmentation: pocketsphinx's `Endpointer` (a WebRTC-style VAD with a
  hysteresis window) cuts the stream into utterances. The decoder is fed each
  speech frame as it comes, so at the end of speech only `end_utt` is left:
  the latency from end of speech to a decision is the endpointer's window plus
  a few milliseconds.
- Decoding: a JSGF grammar of the active vocabulary (the rewards and the
  instructions), one alternative per phrase.
- A noise floor: digitally silent input (synthetic speech, a muted
  microphone) gives log-energies of −∞ that wreck the live cepstral mean
  normalisation; Gaussian noise about 50 dB under speech level (`floor`)
  keeps the features finite. Measured: 52/105 → 101/105 clean files right.
- Rejection: a closed grammar maps any sound to some phrase, so every result
  carries a confidence and is accepted only at or above a threshold. The
  confidence is a logistic function of seven measurements of the segment
  (`features`): the grammar's per-frame acoustic score; the likelihood ratio
  against a second decoder, pocketsphinx's phone loop (allphone search over
  the same frames: in-vocabulary speech scores close to the free phone
  sequence, other speech far below it); the word's duration per phone; the
  phones the loop finds inside the word and the speech it finds outside it;
  the phrase's length in phones; and the voiced frames outside the words
  (speech the grammar could only absorb as silence, the "night" of "good
  night"). The weights and the threshold are fitted on a tuning split of the
  speech set and measured on a held-out split (bench/bench_voice.py).
- More pronunciations of "good" and "bad" (`EXTRA_PRONUNCIATIONS`): espeak's
  and many speakers' vowels differ from the dictionary's; the rejection
  features, not the pronunciations, keep other speech out.
"""

from __future__ import annotations

import math
import os
import re
import threading
from dataclasses import dataclass, field

import numpy as np

from palro_svc.errors import BadRequest
from palro_svc.voice.audio import RATE, to_pcm16

# The confidence is sigmoid(CONF_BIAS + CONF_WEIGHTS . features): logistic
# regression fitted by bench/bench_voice.py on the tune split only (positives:
# the phrases heard right; negatives: other phrases, noises and wrong phrases),
# in the order of FEATURES. A positive weight: more of it, more confidence.
FEATURES = ("score", "ratio", "log_frames_per_phone", "phones_in_word", "loop_speech_outside",
            "log_phones", "voiced_outside")
CONF_WEIGHTS = (2.0055, 0.2117, -4.8973, -2.1188, -0.2011, -1.4652, -3.6482)
CONF_BIAS = 23.9587
DEFAULT_THRESHOLD = 0.6314  # set by bench/bench_voice.py on the tuning split (≤ 2 % false accepts); see docs/voice.md
# A frame is voiced 6 dB above the segment's quietest tenth (its noise floor).
VOICED_DB = 6.0
# Alternative vowels of the single-word rewards: espeak's voices (and many
# speakers) say "good" and "bad" with vowels the dictionary does not list.
EXTRA_PRONUNCIATIONS = {"good": ("G UW D", "G OW D", "G AH D"), "bad": ("B AA D", "B EH D", "B AH D")}
_FILLER_PHONES = {"SIL", "+NSN+", "+SPN+"}


def confidence(features, weights=None, bias: float | None = None) -> float:
    """The 0..1 confidence of one segment's `features` (a sequence in FEATURES order)."""
    w = CONF_WEIGHTS if weights is None else weights
    b = CONF_BIAS if bias is None else bias
    z = b + sum(wi * fi for wi, fi in zip(w, features))
    return 1.0 / (1.0 + math.exp(-max(-60.0, min(60.0, z))))


@dataclass
class Vocabulary:
    """The phrases of the active tasks: rewards and instructions.

    `synonyms` maps another phrase to a canonical one ("well done" -> "good",
    "wave" -> "shake a hand"); what is published is the canonical phrase.
    """

    good: list[str] = field(default_factory=lambda: ["good"])
    bad: list[str] = field(default_factory=lambda: ["bad"])
    instructions: list[str] = field(default_factory=lambda: ["shake a hand", "raise both hands", "clap your hands"])
    synonyms: dict[str, str] = field(default_factory=dict)

    def normalised(self) -> "Vocabulary":
        def norm(p: str) -> str:
            return " ".join(p.lower().split())

        v = Vocabulary([norm(p) for p in self.good], [norm(p) for p in self.bad],
                       [norm(p) for p in self.instructions],
                       {norm(k): norm(c) for k, c in self.synonyms.items()})
        canon = v.good + v.bad + v.instructions
        if len(set(canon)) != len(canon):
            raise BadRequest("a phrase is both a reward and an instruction, or listed twice")
        for k, c in v.synonyms.items():
            if c not in canon:
                raise BadRequest(f"synonym {k!r} maps to {c!r}, which is not a reward or an instruction")
            if k in canon:
                raise BadRequest(f"synonym {k!r} is itself a phrase of the vocabulary")
        if not canon:
            raise BadRequest("the vocabulary is empty")
        return v

    def phrases(self) -> list[str]:
        return self.good + self.bad + self.instructions + list(self.synonyms)

    def canonical(self, phrase: str) -> str:
        return self.synonyms.get(phrase, phrase)

    def kind(self, phrase: str) -> str:
        """"good", "bad" or "instruction" for a phrase of the vocabulary."""
        c = self.canonical(phrase)
        if c in self.good:
            return "good"
        if c in self.bad:
            return "bad"
        if c in self.instructions:
            return "instruction"
        raise BadRequest(f"{phrase!r} is not in the vocabulary")


@dataclass
class RecognizerConfig:
    threshold: float | None = None
    """Confidence (0..1) at or above which a phrase is accepted (None: the recogniser's tuned value)."""
    engine: str = "sphinx"
    """"sphinx": the pocketsphinx grammar with logistic confidence; "kws":
    the keyword spotter (palro_svc/voice/kws.py). sphinx stays the default:
    on an engine neither was tuned on it hears far more (docs/voice.md);
    an enrolled user (`user`) always gets the keyword spotter."""
    user: str | None = None
    """Use this user's enrolled model (`palro listen enroll --user NAME`)."""
    floor: float = 0.003
    """RMS of the noise floor added before decoding (full scale 1.0): about 50 dB under speech."""
    vad_window: float = 0.24
    """Seconds of the endpointer's decision window: the wait for end of speech."""
    vad_ratio: float = 0.9
    vad_mode: int = 1
    """Aggressiveness of the VAD, 0 (loose) - 3."""
    max_utterance_s: float = 6.0
    """A longer stretch of sound is cut and rejected: no phrase is that long."""
    seed: int = 0
    weights: tuple[float, ...] | None = None
    """Confidence weights in FEATURES order (None: CONF_WEIGHTS); the bench fits them."""
    bias: float | None = None
    reward_check: bool = True
    """sphinx: refuse a reward the keyword spotter hears as the opposite
    reward (RewardChecked). On speech neither was tuned on the grammar gives
    rewards of the wrong sign, the spotter almost never does (docs/voice.md)."""
    verify: str = ""
    """"whisper": publish a reward only when Whisper, trained on recorded
    speech, scores its phrase above the near words (palro_svc/voice/verify.py;
    needs `pip install 'palro[whisper]'`). "": no verifier."""
    verify_model: str | None = None
    """The verifier's model: a CTranslate2 Whisper directory, or a name in the
    Hugging Face cache or downloadable (None: $PALRO_WHISPER_MODEL, else tiny.en)."""
    verify_margin: float | None = None
    """Nats by which the reward's phrase must beat the best competitor (None: the tuned value)."""


@dataclass
class Result:
    heard: str             # the decoder's best phrase ('' if none)
    text: str              # the canonical phrase when accepted, else ''
    kind: str              # "good", "bad", "instruction" or '' (rejected)
    confidence: float
    score: float           # per-frame log-likelihood relative to the best senone
    accepted: bool
    reason: str            # why rejected ('' when accepted)
    start_s: float         # position in the stream (s)
    end_s: float
    frames: int
    features: tuple[float, ...] = ()   # FEATURES of the segment (empty if nothing was heard)
    notes: dict = field(default_factory=dict)   # what each check saw: "reward_check", "verifier" (--explain)


def check_threshold(value: float | None, default: float) -> float:
    t = default if value is None else float(value)
    if not 0.0 <= t <= 1.0:
        raise BadRequest(f"threshold must be in [0, 1], not {t}")
    return t


def _model_paths() -> tuple[str, str, str]:
    import pocketsphinx

    base = os.path.join(pocketsphinx.get_model_path(), "en-us")
    return (os.path.join(base, "en-us"), os.path.join(base, "cmudict-en-us.dict"),
            os.path.join(base, "en-us-phone.lm.bin"))


def _base_word(w: str) -> str:
    """"good(3)" -> "good": the decoder names alternative pronunciations so."""
    return re.sub(r"\(\d+\)$", "", w)


def _log(p: float) -> float:
    # The wrapper gives scores as probabilities (logmath.exp): back to logs.
    return math.log(max(p, 1e-320))


def jsgf(vocab: Vocabulary) -> str:
    alts = " | ".join(f"({p})" for p in vocab.phrases())
    return f"#JSGF V1.0;\ngrammar palro;\npublic <phrase> = {alts};\n"


class Recognizer:
    """One decoder for one audio stream; not thread-safe (one per listener)."""

    def __init__(self, vocab: Vocabulary, cfg: RecognizerConfig | None = None):
        import pocketsphinx

        self.cfg = cfg or RecognizerConfig()
        self.threshold = check_threshold(self.cfg.threshold, DEFAULT_THRESHOLD)
        self.vocab = vocab.normalised()
        self.describe = "pocketsphinx en-us, JSGF grammar of the vocabulary + phone-loop ratio and segment-feature rejection"
        if self.cfg.weights is not None and len(self.cfg.weights) != len(FEATURES):
            raise BadRequest(f"{len(FEATURES)} confidence weights expected, not {len(self.cfg.weights)}")
        hmm, dic, phone_lm = _model_paths()
        self.decoder = pocketsphinx.Decoder(hmm=hmm, dict=dic, lm=None, loglevel="FATAL")
        words = {w for p in self.vocab.phrases() for w in p.split()}
        missing = sorted(w for w in words if self.decoder.lookup_word(w) is None)
        if missing:
            raise BadRequest(f"not in the pronouncing dictionary: {', '.join(missing)}")
        for w in sorted(words & set(EXTRA_PRONUNCIATIONS)):
            for pron in EXTRA_PRONUNCIATIONS[w]:
                i = 2
                while self.decoder.lookup_word(f"{w}({i})") is not None:
                    i += 1
                self.decoder.add_word(f"{w}({i})", pron, False)
        self.decoder.add_jsgf_string("phrases", jsgf(self.vocab))
        self.decoder.activate_search("phrases")
        # The phone loop: the same model, free phone sequence (phone bigram
        # LM); one decoder reused for every utterance, fed the same frames.
        self.loop = pocketsphinx.Decoder(hmm=hmm, dict=dic, lm=None, allphone=phone_lm, loglevel="FATAL")
        self._nphones = {p: sum(len((self.decoder.lookup_word(w) or "").split()) for w in p.split())
                         for p in self.vocab.phrases()}
        self._words = words
        self.rng = np.random.default_rng(self.cfg.seed)
        self.version = pocketsphinx.__version__ if hasattr(pocketsphinx, "__version__") else "5"

    # -- one utterance, fed incrementally ----------------------------------
    def begin(self) -> None:
        self.decoder.start_utt()
        self.loop.start_utt()
        self._frames = 0
        self._energy: list[np.ndarray] = []
        self._tail = np.zeros(0, np.float32)

    def feed(self, x: np.ndarray) -> None:
        if len(x) == 0:
            return
        y = x + (self.cfg.floor * self.rng.standard_normal(len(x))).astype(np.float32)
        pcm = to_pcm16(y).tobytes()
        self.decoder.process_raw(pcm, False, False)
        self.loop.process_raw(pcm, False, False)
        self._frames += len(x)
        # Log-energy per 10 ms, the decoder's frame rate (what it sees: floor included).
        z = np.concatenate([self._tail, y])
        n = len(z) // 160
        self._tail = z[n * 160:]
        if n:
            self._energy.append(10 * np.log10(np.mean(np.square(z[:n * 160].reshape(n, 160), dtype=np.float64), axis=1) + 1e-12))

    def finish(self, start_s: float = 0.0, end_s: float = 0.0) -> Result:
        self.decoder.end_utt()
        self.loop.end_utt()
        hyp = self.decoder.hyp()
        heard = " ".join(_base_word(w) for w in hyp.hypstr.split()) if hyp is not None else ""
        phrases = self.vocab.phrases()
        if not heard:
            return Result("", "", "", 0.0, -99.0, False, "no phrase", start_s, end_s, self._frames)
        if heard not in phrases:
            # The search ended before a final state: a fragment of a phrase.
            return Result(heard, "", "", 0.0, -99.0, False, "partial", start_s, end_s, self._frames)
        f = self._features(heard)
        conf = confidence(f, self.cfg.weights, self.cfg.bias)
        if conf < self.threshold:
            return Result(heard, "", "", conf, f[0], False, "low confidence", start_s, end_s, self._frames, f)
        canon = self.vocab.canonical(heard)
        return Result(heard, canon, self.vocab.kind(heard), conf, f[0], True, "", start_s, end_s, self._frames, f)

    def _features(self, heard: str) -> tuple[float, ...]:
        """FEATURES of the utterance just ended (see the module docstring)."""
        segs = list(self.decoder.seg() or [])
        words = [s for s in segs if _base_word(s.word) in self._words]
        loop = list(self.loop.seg() or [])
        nall = sum(s.end_frame - s.start_frame + 1 for s in segs)
        nw = sum(s.end_frame - s.start_frame + 1 for s in words)
        # Two per-frame scores, the words' and the whole segment's: the second
        # catches a phrase said inside longer speech ("good morning"), whose
        # extra words the grammar can only absorb as ill-fitting silence.
        word_score = sum(_log(s.ascore) for s in words) / nw if nw else -99.0
        all_score = sum(_log(s.ascore) for s in segs) / nall if nall else -99.0
        # The allphone search reports its scores without the decoder's
        # SENSCR_SHIFT (10 bits): back to the FSG search's units.
        nloop = sum(s.end_frame - s.start_frame + 1 for s in loop)
        loop_score = 1024.0 * sum(_log(s.ascore) for s in loop) / nloop if nloop else all_score
        a, b = (words[0].start_frame, words[-1].end_frame) if words else (0, -1)
        inside = sum(1 for s in loop if s.word not in _FILLER_PHONES
                     and min(b, s.end_frame) - max(a, s.start_frame) + 1 >= 0.5 * (s.end_frame - s.start_frame + 1))
        outside = sum(max(0, s.end_frame - s.start_frame + 1 - max(0, min(b, s.end_frame) - max(a, s.start_frame) + 1))
                      for s in loop if s.word not in _FILLER_PHONES)
        e = np.concatenate(self._energy) if self._energy else np.zeros(0)
        voiced_out = 0
        if len(e):
            voiced = e > np.percentile(e, 10) + VOICED_DB
            mask = np.ones(len(e), bool)
            mask[max(0, a):b + 1] = False
            voiced_out = int(np.sum(voiced & mask))
        nph = max(1, self._nphones.get(heard, 1))
        return (min(word_score, all_score), all_score - loop_score, math.log(max(1, nw) / nph),
                inside / nph, outside / max(1, nw), math.log(nph), voiced_out / max(1, nw))

    def recognize(self, x: np.ndarray) -> Result:
        """A whole segment at once (the bench's tuning pass)."""
        self.begin()
        self.feed(x)
        return self.finish(0.0, len(x) / RATE)


class KwsRecognizer:
    """The keyword spotter (palro_svc/voice/kws.py) behind the same interface
    as Recognizer: the segmenter feeds each utterance's speech, `finish`
    classifies it. Classes of the model outside the vocabulary (the
    instructor's synonyms when they are not configured) count as
    "something else"."""

    def __init__(self, vocab: Vocabulary, cfg: RecognizerConfig | None = None, model=None, progress=None):
        import torch

        from palro_svc.voice import kws

        # One thread: on a loaded two-core machine a second thread makes a
        # 35 ms decision take 250 ms (measured), and the cores are shared.
        torch.set_num_threads(1)
        self.cfg = cfg or RecognizerConfig()
        self.vocab = vocab.normalised()
        self.model = model if model is not None else kws.model_for(self.vocab.phrases(), self.cfg.user, progress)
        self.threshold = check_threshold(self.cfg.threshold, self.model.threshold)
        phrases = set(self.vocab.phrases())
        self._active = np.array([c in phrases for c in self.model.classes])
        who = f", enrolled for {self.cfg.user}" if self.cfg.user else ""
        self.preroll_s = 0.15
        self.describe = (f"keyword CRNN on log-mel ({len(self.model.classes) - 1} phrases + something else{who}), "
                         "pocketsphinx endpointer")

    def begin(self) -> None:
        self._buf: list[np.ndarray] = []
        self._frames = 0

    def feed(self, x: np.ndarray) -> None:
        self._buf.append(np.asarray(x, np.float32))
        self._frames += len(x)

    def utterance(self) -> np.ndarray:
        """The audio fed since `begin`."""
        return np.concatenate(self._buf) if self._buf else np.zeros(0, np.float32)

    def scores(self, x: np.ndarray) -> np.ndarray:
        """Class probabilities of one utterance, inactive classes folded into "something else"."""
        from palro_svc.voice import kws

        p = self.model.probs([kws.logmel(kws.level(x))])[0]
        other = self.model.classes.index(kws.OTHER)
        q = np.where(self._active, p, 0.0)
        q[other] = p[~self._active].sum()   # OTHER is never a vocabulary phrase
        return q

    def finish(self, start_s: float = 0.0, end_s: float = 0.0) -> Result:
        from palro_svc.voice import kws

        x = self.utterance()
        if len(x) < kws.WIN:
            return Result("", "", "", 0.0, 0.0, False, "no phrase", start_s, end_s, self._frames)
        q = self.scores(x)
        i = int(np.argmax(q))
        conf = float(q[i])
        heard = self.model.classes[i]
        if heard == kws.OTHER:
            return Result("", "", "", conf, conf, False, "something else", start_s, end_s, self._frames, tuple(q))
        if conf < self.threshold:
            return Result(heard, "", "", conf, conf, False, "low confidence", start_s, end_s, self._frames, tuple(q))
        canon = self.vocab.canonical(heard)
        return Result(heard, canon, self.vocab.kind(heard), conf, conf, True, "", start_s, end_s, self._frames, tuple(q))

    def recognize(self, x: np.ndarray) -> Result:
        self.begin()
        self.feed(x)
        return self.finish(0.0, len(x) / RATE)


class RewardChecked:
    """The grammar's results, with one more refusal: a reward ("good" or
    "bad", or a synonym) that the keyword spotter finds more likely to be the
    opposite reward is refused ("opposite reward").

    The two fail differently on voices neither was tuned on: the grammar hears
    the words but confuses them (flite and Piper: 9 rewards of the wrong sign
    in 110), the spotter rarely accepts but ranks good against bad right (no
    reward of the wrong sign there). The check compares two of the spotter's
    probabilities, no threshold; it runs only on rewards, after the grammar
    has accepted one (7-35 ms)."""

    def __init__(self, primary: Recognizer, checker: KwsRecognizer):
        self.primary, self.checker = primary, checker
        self.cfg, self.vocab, self.threshold = primary.cfg, primary.vocab, primary.threshold
        # The spotter was trained on clips with silence before the speech;
        # the grammar's features were fitted without it: only the spotter
        # gets the segmenter's preroll.
        self.preroll_s = checker.preroll_s
        self.describe = primary.describe + "; a reward the keyword spotter hears as the opposite reward is refused"
        kinds = [self.vocab.kind(c) if c in self.vocab.phrases() else "" for c in checker.model.classes]
        self._good = np.array([k == "good" for k in kinds])
        self._bad = np.array([k == "bad" for k in kinds])

    def begin(self) -> None:
        self.primary.begin()
        self.checker.begin()

    def feed_preroll(self, x: np.ndarray) -> None:
        self.checker.feed(x)

    def feed(self, x: np.ndarray) -> None:
        self.primary.feed(x)
        self.checker.feed(x)

    def finish(self, start_s: float = 0.0, end_s: float = 0.0) -> Result:
        res = self.primary.finish(start_s, end_s)
        x = self.checker.utterance()
        if res.accepted and res.kind in ("good", "bad") and len(x):
            q = self.checker.scores(x)
            same, other = (self._good, self._bad) if res.kind == "good" else (self._bad, self._good)
            res.notes["reward_check"] = {"good": round(float(q[self._good].sum()), 4),
                                         "bad": round(float(q[self._bad].sum()), 4)}
            if q[other].sum() > q[same].sum():
                res.accepted, res.text, res.kind, res.reason = False, "", "", "opposite reward"
        return res

    def recognize(self, x: np.ndarray) -> Result:
        self.begin()
        self.feed(x)
        return self.finish(0.0, len(x) / RATE)


def reward_checker(vocab: Vocabulary) -> KwsRecognizer | None:
    """The shipped keyword spotter, when it knows every reward phrase of the
    vocabulary and both kinds are there to compare (else no check: adapting
    the spotter to a new reward phrase takes minutes, `--engine kws` does it)."""
    from palro_svc.voice import kws

    if not vocab.good or not vocab.bad:
        return None
    rewards = vocab.good + vocab.bad + [k for k, c in vocab.synonyms.items() if c in vocab.good + vocab.bad]
    model = kws.KwsModel.load(kws.SHIPPED)
    if not model.covers(rewards):
        return None
    return KwsRecognizer(vocab, RecognizerConfig(engine="kws", threshold=0.0), model=model)


class Segmenter:
    """Cuts a 16 kHz stream into utterances and decodes each as it goes.

    `push(block)` returns the Results of the utterances that ended in it.
    """

    def __init__(self, recognizer: Recognizer):
        import pocketsphinx

        self.rec = recognizer
        cfg = recognizer.cfg
        self.ep = pocketsphinx.Endpointer(window=cfg.vad_window, ratio=cfg.vad_ratio,
                                          vad_mode=cfg.vad_mode, sample_rate=RATE)
        self.frame = self.ep.frame_bytes // 2
        self._pending = np.zeros(0, np.float32)
        self._in_utt = False
        self._start = 0.0
        self._utt_samples = 0
        self.fed = 0          # samples pushed so far
        # The last 2 s of input: the endpointer starts an utterance at its
        # first speech frame, and a recogniser with `preroll_s` (the keyword
        # spotter, trained on clips with silence before the speech) gets that
        # much of what came before it too.
        self._history: list[np.ndarray] = []
        self._keep = int(2.0 * RATE / self.frame)
        self._lock = threading.Lock()

    @property
    def pushed(self) -> int:
        """Samples pushed so far, the part frame not yet processed included."""
        return self.fed + len(self._pending)

    def _feed_preroll(self) -> None:
        pre = int(getattr(self.rec, "preroll_s", 0.0) * RATE)
        if pre <= 0 or not self._history:
            return
        hist = np.concatenate(self._history)
        first = self.fed - len(hist)                 # stream index of hist[0]
        s0 = int(round(self._start * RATE)) - first
        lo = max(0, s0 - pre)
        if 0 < s0 <= len(hist):
            getattr(self.rec, "feed_preroll", self.rec.feed)(hist[lo:s0])

    def _pcm(self, x: np.ndarray) -> bytes:
        return to_pcm16(x).tobytes()

    def push(self, block: np.ndarray) -> list[Result]:
        out: list[Result] = []
        x = np.concatenate([self._pending, np.asarray(block, np.float32)])
        n = len(x) // self.frame * self.frame
        self._pending = x[n:]
        for i in range(0, n, self.frame):
            frame = x[i:i + self.frame]
            self.fed += len(frame)
            self._history.append(frame)
            if len(self._history) > self._keep:
                del self._history[0]
            speech = self.ep.process(self._pcm(frame))
            out += self._after(speech)
        return out

    def _after(self, speech: bytes | None) -> list[Result]:
        out = []
        if speech is not None:
            if not self._in_utt:
                self._in_utt = True
                self._start = self.ep.speech_start
                self._utt_samples = 0
                self.rec.begin()
                self._feed_preroll()
            samples = np.frombuffer(speech, "<i2").astype(np.float32) / 32768.0
            self.rec.feed(samples)
            self._utt_samples += len(samples)
            if self._utt_samples > self.rec.cfg.max_utterance_s * RATE:
                res = self.rec.finish(self._start, self.fed / RATE)
                res.accepted, res.text, res.kind, res.reason = False, "", "", "too long"
                out.append(res)
                # Stay "in speech" but without a decoder until the endpointer says it ended.
                self._in_utt = None
        if self._in_utt is not False and not self.ep.in_speech:
            if self._in_utt:
                out.append(self.rec.finish(self._start, self.ep.speech_end))
            self._in_utt = False
        return out

    def flush(self) -> list[Result]:
        """End of the stream: decode what is left."""
        out = []
        if len(self._pending):
            tail = self._pending
            self._pending = np.zeros(0, np.float32)
            self.fed += len(tail)
            if self.ep.in_speech:
                speech = self.ep.end_stream(self._pcm(tail))
                if speech is not None and self._in_utt is False:
                    self._in_utt = True
                    self._start = self.ep.speech_start
                    self.rec.begin()
                if speech is not None and self._in_utt:
                    self.rec.feed(np.frombuffer(speech, "<i2").astype(np.float32) / 32768.0)
        if self._in_utt:
            out.append(self.rec.finish(self._start, self.fed / RATE))
        self._in_utt = False
        return out
