"""The verifier: a reward the listener accepted is published only when
Whisper, a model trained on recorded speech of many speakers, agrees (issue 30).

The grammar hears near words as rewards ("bed", "hood", "bat", "not bad";
issue 30: 15 of 36 on an engine no bench uses). The verifier scores, under
Whisper (palro_svc/voice/whisper.py), the texts the utterance could be:

- the vocabulary's phrases of the accepted reward's kind (the targets);
- the competitors: the opposite reward's phrases, the instructions, near
  words of each reward word (`near_words`: the keyword spotter's trained
  confusables that share a word or a sound with it — never the bench's
  held-out confusables); optionally the empty text (nothing was said);

and accepts when the best target is at most `-margin` nats below the best
competitor (margin −2: a near word must be clearly likelier to refuse). Instructions are not verified: a wrong instruction costs a
trial, a wrong reward is written into the Q table.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from palro_svc.voice.audio import RATE
from palro_svc.voice.recognizer import Result, Vocabulary

# Set on the tuning speech (espeak-ng and festival voices), never on a held-out engine
# (bench/voice_verify.py): the margin with the fewest near words accepted that keeps
# 90 % of the rewards the listener hears right without the verifier (21 of 23 there).
DEFAULT_MARGIN = -2.0


def _phones(words: set[str]) -> dict[str, list[str]]:
    """The pronouncing dictionary's first pronunciation of each word (pocketsphinx's cmudict)."""
    from palro_svc.voice.recognizer import _model_paths

    out: dict[str, list[str]] = {}
    with open(_model_paths()[1], encoding="utf-8") as f:
        for line in f:
            w, _, pron = line.partition(" ")
            if w in words and w not in out:
                out[w] = pron.split()
    return out


def _edits(a: list[str], b: list[str]) -> int:
    d = list(range(len(b) + 1))
    for i, x in enumerate(a, 1):
        prev, d[0] = d[0], i
        for j, y in enumerate(b, 1):
            prev, d[j] = d[j], min(d[j] + 1, d[j - 1] + 1, prev + (x != y))
    return d[-1]


def near_words(vocab: Vocabulary, max_edits: int = 2) -> list[str]:
    """Near words of the reward phrases, from the keyword spotter's trained
    confusables (kws.CONFUSABLE; never the bench's held-out ones): those that
    share a word with a reward phrase ("good night", "not bad") and single
    words at most `max_edits` phones from a reward word ("hood", "could",
    "bed", "bat": one; "gold", "goose", "get": two)."""
    from palro_svc.voice.kws import CONFUSABLE

    rewards = vocab.good + vocab.bad + [k for k, c in vocab.synonyms.items() if c in vocab.good + vocab.bad]
    words = {w for p in rewards for w in p.split()}
    own = set(vocab.phrases())
    single = [c for c in CONFUSABLE if " " not in c and c not in own]
    pron = _phones(words | set(single))
    out = []
    for c in CONFUSABLE:
        if c in own:
            continue
        if " " in c:
            if set(c.split()) & words:
                out.append(c)
        elif c in pron and any(w in pron and _edits(pron[c], pron[w]) <= max_edits for w in words):
            out.append(c)
    return out


@dataclass
class Verdict:
    agreed: bool
    kind: str                       # the kind that was verified ("good" / "bad")
    best_target: str
    best_competitor: str
    margin: float                   # best target − best competitor (nats)
    said: str                       # Whisper's own transcription
    said_logp: float
    scores: dict[str, float] = field(default_factory=dict)   # text -> log-likelihood
    ms: float = 0.0


class Verifier:
    """Whisper's check of one reward utterance."""

    def __init__(self, vocab: Vocabulary, model: str | None = None, margin: float = DEFAULT_MARGIN,
                 threads: int = 1, scorer=None, silence: bool = False):
        """`silence`: the empty text (nothing said) competes too. Off: on short
        clips Whisper finds it likeliest for true rewards as well (Piper's
        "bad" by 11 nats, bench/results/voice_verify.md), and noises are the
        grammar's and the reward check's to refuse (0 of flite's 150 pass)."""
        from palro_svc.voice.whisper import WhisperScorer, whisper_texts

        self.vocab = vocab.normalised()
        self.margin = margin
        # Whisper's own transcription costs a greedy decode (up to 16 steps); the
        # decision does not use it, --explain and the bench show it.
        self.transcribe = False
        self.scorer = scorer if scorer is not None else WhisperScorer(model, threads=threads)
        v = self.vocab
        syn = v.synonyms

        def of(kind: list[str]) -> list[str]:
            return kind + [k for k, c in syn.items() if c in kind]

        self.phrases = {"good": of(v.good), "bad": of(v.bad)}
        others = of(v.instructions) + near_words(v)
        self._text = {p: whisper_texts(p) for p in self.phrases["good"] + self.phrases["bad"] + others}
        self._text["(nothing)"] = [""]
        self.others = others + (["(nothing)"] if silence else [])
        self.describe = (f"Whisper {self.scorer.path.name} scores {len(self._text)} texts; a reward is published "
                         f"when its phrase beats the opposite reward, the instructions, {len(near_words(v))} "
                         f"near words{' and silence' if silence else ''} by {margin:g} nats")

    def candidates(self, kind: str) -> tuple[list[str], list[str]]:
        opposite = "bad" if kind == "good" else "good"
        return self.phrases[kind], self.phrases[opposite] + self.others

    def check(self, kind: str, x: np.ndarray) -> Verdict:
        targets, competitors = self.candidates(kind)
        names = targets + competitors
        flat = [(n, t) for n in names for t in self._text[n]]
        s = self.scorer.score(x, [t for _, t in flat], free=self.transcribe)
        lp: dict[str, float] = {}
        for (n, _), v in zip(flat, s.logp):   # a phrase scores as its likeliest written form
            lp[n] = max(lp.get(n, -np.inf), float(v))
        bt = max(targets, key=lp.__getitem__)
        bc = max(competitors, key=lp.__getitem__)
        m = lp[bt] - lp[bc]
        return Verdict(bool(m >= self.margin), kind, bt, bc, m, s.free.strip(), s.free_logp, lp,
                       s.encode_ms + s.score_ms)


class Verified:
    """A recogniser's results with Whisper's check of every accepted reward:
    refused as "not verified" when Whisper finds another text likelier."""

    def __init__(self, inner, verifier: Verifier):
        self.inner, self.verifier = inner, verifier
        self.cfg, self.vocab, self.threshold = inner.cfg, inner.vocab, inner.threshold
        self.preroll_s = getattr(inner, "preroll_s", 0.0)
        self.describe = inner.describe + "; " + verifier.describe
        self.last: Verdict | None = None

    def begin(self) -> None:
        self.inner.begin()
        self._buf: list[np.ndarray] = []
        self.last = None

    def feed_preroll(self, x: np.ndarray) -> None:
        getattr(self.inner, "feed_preroll", self.inner.feed)(x)

    def feed(self, x: np.ndarray) -> None:
        self.inner.feed(x)
        self._buf.append(np.asarray(x, np.float32))

    def finish(self, start_s: float = 0.0, end_s: float = 0.0) -> Result:
        res = self.inner.finish(start_s, end_s)
        if res.accepted and res.kind in ("good", "bad") and self._buf:
            # The endpointer cuts onsets: a little silence on each side, as Whisper's training clips have.
            pad = np.zeros(int(0.1 * RATE), np.float32)
            v = self.verifier.check(res.kind, np.concatenate([pad, *self._buf, pad]))
            self.last = v
            res.notes["verifier"] = {"agreed": v.agreed, "margin": round(v.margin, 2), "best": v.best_target,
                                     "competitor": v.best_competitor, "whisper_heard": v.said,
                                     "whisper_heard_logp": round(v.said_logp, 2),
                                     "ms": round(v.ms, 1),
                                     "scores": {k: round(s, 2) for k, s in sorted(v.scores.items(), key=lambda kv: -kv[1])}}
            if not v.agreed:
                res.accepted, res.text, res.kind, res.reason = False, "", "", "not verified"
        return res

    def recognize(self, x: np.ndarray) -> Result:
        self.begin()
        self.feed(x)
        return self.finish(0.0, len(x) / RATE)
