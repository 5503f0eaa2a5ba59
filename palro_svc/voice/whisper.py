"""Whisper as a scorer of candidate texts: the verifier's model (issue 30).

Whisper tiny.en (OpenAI; trained on 680 000 hours of recorded speech from
many speakers) run by CTranslate2, the engine faster-whisper uses. It is not
asked to transcribe freely — measured there, it wrote only 44-63 % of the
true phrases ("bad" -> "Bob", "That") — but to score given texts: the
decoder's log-likelihood of each candidate (a vocabulary phrase, a near word)
given the audio, the forced-decoding score of keyword verification.

Two measured choices keep it cheap (docs/voice.md):

- The encoder reads the utterance, not 30 s. CTranslate2 accepts a shorter
  mel (its positional table is sliced): 3 s of frames cost 25-110 ms on one
  thread here against 1.2-3 s for the 30 s window.
- All candidates go through the decoder as one batch of forced prompts
  (`generate` with the candidate as the prompt's tail and
  `return_logits_vocab`): the log-probability of every forced token and of
  the end of text after it, in one call. `align` gives the same token
  probabilities but runs a DTW per candidate (1-3 s for 47 candidates).

The model: a CTranslate2 Whisper directory (model.bin, config.json,
tokenizer.json), a name faster-whisper knows ("tiny.en") found in the Hugging
Face cache or downloaded there on a machine that can, or a Hugging Face repo
id. `pip install 'palro[whisper]'` installs faster-whisper.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from palro_svc.errors import BadRequest, Unsupported
from palro_svc.voice.audio import RATE

DEFAULT_MODEL = "tiny.en"
MODEL_ENV = "PALRO_WHISPER_MODEL"
# The shortest input the encoder reads: a bare "good" is 0.3 s, and the
# encoder, trained on 30 s windows, ranks words worse on very short inputs
# (measured: 1 s of frames put flite's "bat" under "bad" more often than 3 s).
MIN_SECONDS = 3.0
HOP = 160   # Whisper's mel hop at 16 kHz: 100 frames per second


def resolve_model(spec: str | None = None) -> Path:
    """The model directory for `spec` (a directory, a model name or a repo
    id; None: $PALRO_WHISPER_MODEL, else tiny.en). Raises Unsupported with
    one line a person can act on when it cannot be had here."""
    spec = spec or os.environ.get(MODEL_ENV) or DEFAULT_MODEL
    p = Path(spec).expanduser()
    if p.is_dir():
        if not (p / "model.bin").is_file():
            raise BadRequest(f"{p} is not a CTranslate2 Whisper model directory (no model.bin)")
        return p
    try:
        from faster_whisper.utils import download_model
    except ImportError:
        raise Unsupported("the Whisper verifier needs faster-whisper: pip install 'palro[whisper]'") from None
    try:
        return Path(download_model(spec, local_files_only=True))
    except Exception:   # not in the cache (huggingface_hub raises several kinds): try the network
        pass
    # A machine without a network would otherwise wait on the hub's retries.
    os.environ.setdefault("HF_HUB_ETAG_TIMEOUT", "5")
    os.environ.setdefault("HF_HUB_DOWNLOAD_TIMEOUT", "10")
    try:
        return Path(download_model(spec))
    except Exception as exc:
        if os.environ.get("HF_HUB_OFFLINE", "").lower() in ("1", "true", "yes", "on"):
            why = "HF_HUB_OFFLINE is set"
        else:
            msg = str(exc).splitlines()[0] if str(exc) else ""
            why = type(exc).__name__ + (f": {msg[:100]}" + ("..." if len(msg) > 100 else "") if msg else "")
        raise Unsupported(f"Whisper model {spec!r} is not in the Hugging Face cache and cannot be downloaded "
                          f"here ({why}); give a model directory: --verify-model DIR or ${MODEL_ENV}") from None


def whisper_text(phrase: str) -> str:
    """A phrase as Whisper writes a short utterance: " Good.", " Yes, that is good."."""
    words = phrase.strip().split()
    if not words:
        return ""
    if words[0] in ("yes", "no") and len(words) > 1:
        words[0] += ","
    s = " ".join(words)
    return " " + s[0].upper() + s[1:] + "."


CONTRACTIONS = {"that is": "that's", "it is": "it's", "do not": "don't", "i am": "I'm", "you are": "you're"}


def whisper_texts(phrase: str) -> list[str]:
    """The ways Whisper may write a phrase: as said, and with the contractions
    it prefers ("yes that is good" -> " Yes, that's good."; measured: without
    the contracted form the synonym scored 6 nats under its own word "good")."""
    out = [whisper_text(phrase)]
    if "," in out[0]:
        out.append(out[0].replace(",", "", 1))   # "Yes that is good.": measured, Whisper leaves the comma out
    p = " " + phrase.strip().lower() + " "
    for a, b in CONTRACTIONS.items():
        if f" {a} " in p:
            p = p.replace(f" {a} ", f" {b} ")
    if p.strip() != phrase.strip().lower():
        out.append(whisper_text(p.strip()))
    return out


@dataclass
class Scored:
    texts: list[str]
    logp: np.ndarray          # (len(texts),) log-likelihood of each text and the end after it
    free: str                 # the greedy transcription
    free_logp: float
    encode_ms: float
    score_ms: float


class WhisperScorer:
    """One loaded model; `score(x, texts)` for one utterance. Not thread-safe."""

    def __init__(self, model: str | Path | None = None, threads: int = 1, compute_type: str = "int8",
                 min_seconds: float = MIN_SECONDS):
        try:
            import ctranslate2
            import tokenizers
            from faster_whisper.feature_extractor import FeatureExtractor
            from faster_whisper.tokenizer import Tokenizer
        except ImportError:
            raise Unsupported("the Whisper verifier needs faster-whisper: pip install 'palro[whisper]'") from None
        self.path = resolve_model(str(model) if model else None)
        self._ct2 = ctranslate2
        # One thread: the cores are shared with the recogniser and the robot.
        self.model = ctranslate2.models.Whisper(str(self.path), device="cpu", compute_type=compute_type,
                                                intra_threads=threads, inter_threads=1)
        if self.model.is_multilingual:
            raise BadRequest(f"{self.path} is a multilingual Whisper: the verifier uses an English-only one (tiny.en)")
        self.tok = Tokenizer(tokenizers.Tokenizer.from_file(str(self.path / "tokenizer.json")), multilingual=False,
                             task="transcribe", language="en")
        self.fe = FeatureExtractor(feature_size=self.model.n_mels)
        self.sot = list(self.tok.sot_sequence) + [self.tok.no_timestamps]
        self.min_seconds = min_seconds
        self._tokens: dict[str, list[int]] = {}

    def encode(self, x: np.ndarray):
        """The encoder's output for one utterance (16 kHz), read at its own
        length (at least `min_seconds`) rather than Whisper's 30 s."""
        n = max(len(x), int(self.min_seconds * RATE))
        frames = -(-n // HOP)
        frames += frames % 2                       # the encoder's stride is 2
        feat = self.fe(np.asarray(x, np.float32), padding=frames * HOP)[:, :frames]
        return self.model.encode(self._ct2.StorageView.from_array(np.ascontiguousarray(feat[None])), to_cpu=True)

    def tokens(self, text: str) -> list[int]:
        if text not in self._tokens:
            self._tokens[text] = self.tok.encode(text) if text else []
        return self._tokens[text]

    def logp(self, enc, texts: list[str]) -> np.ndarray:
        """log P(text, then the end of text | audio) for each text, one batch.

        Each text is the forced tail of its prompt; the decoder's distribution
        at each step (`return_logits_vocab`) gives the forced token's
        log-probability, and the step after the last one the end's."""
        toks = [self.tokens(t) for t in texts]
        n = max(len(t) for t in toks)
        enc_np = np.asarray(enc)
        batch = self._ct2.StorageView.from_array(np.ascontiguousarray(np.repeat(enc_np, len(texts), 0)))
        # n forced steps and one free step are needed. CTranslate2 4.9 returns
        # fewer steps than max_length - len(sot) when the prompt has a forced
        # tail (measured: 4 steps for max_length 9 and a 6-token tail), so the
        # bound is generous; a candidate still cut short scores -inf below.
        res = self.model.generate(batch, [self.sot + t for t in toks], max_length=2 * (len(self.sot) + n + 1),
                                  beam_size=1, return_logits_vocab=True, suppress_blank=False, suppress_tokens=[])
        out = np.empty(len(texts))
        for i, (t, r) in enumerate(zip(toks, res)):
            steps = r.logits[0]
            total = 0.0
            for k, want in enumerate(t + [self.tok.eot]):
                if k >= len(steps):    # the decoder stopped early: the rest is impossible
                    total = -np.inf
                    break
                z = np.asarray(steps[k], np.float64)
                z = z - z.max()
                total += float(z[want] - np.log(np.exp(z).sum()))
            out[i] = total
        return out

    def transcribe(self, enc, max_tokens: int = 16) -> str:
        r = self.model.generate(enc, [self.sot], beam_size=1, max_length=len(self.sot) + max_tokens)
        return self.tok.decode(r[0].sequences_ids[0])

    def score(self, x: np.ndarray, texts: list[str], free: bool = True) -> Scored:
        import time

        t0 = time.perf_counter()
        enc = self.encode(x)
        t1 = time.perf_counter()
        lp = self.logp(enc, texts)
        said = self.transcribe(enc) if free else ""
        said_lp = float(self.logp(enc, [said])[0]) if said else float("nan")
        t2 = time.perf_counter()
        return Scored(list(texts), lp, said, said_lp, (t1 - t0) * 1e3, (t2 - t1) * 1e3)
