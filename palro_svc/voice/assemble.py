"""The listener's recogniser, assembled from its parts by RecognizerConfig:
the grammar or the keyword spotter, the reward check, and the verifier.

Here rather than in recognizer.py because the verifier (verify.py) builds on
the recogniser's types: the assembly sits above both, so neither imports the other's user.
"""

from __future__ import annotations

from palro_svc.errors import BadRequest
from palro_svc.voice.recognizer import (KwsRecognizer, Recognizer, RecognizerConfig, RewardChecked, Vocabulary,
                                        reward_checker)
from palro_svc.voice.verify import DEFAULT_MARGIN, Verified, Verifier


def make_recognizer(vocab: Vocabulary, cfg: RecognizerConfig | None = None, progress=None):
    """The recogniser `cfg.engine` names."""
    cfg = cfg or RecognizerConfig()
    if cfg.verify not in ("", "whisper"):
        raise BadRequest(f"unknown verifier {cfg.verify!r}: use whisper")
    if cfg.engine == "kws" or cfg.user:
        rec = KwsRecognizer(vocab, cfg, progress=progress)
    elif cfg.engine == "sphinx":
        rec = Recognizer(vocab, cfg)
        checker = reward_checker(rec.vocab) if cfg.reward_check else None
        rec = RewardChecked(rec, checker) if checker is not None else rec
    else:
        raise BadRequest(f"unknown recogniser {cfg.engine!r}: use kws or sphinx")
    if cfg.verify == "whisper":
        margin = DEFAULT_MARGIN if cfg.verify_margin is None else cfg.verify_margin
        rec = Verified(rec, Verifier(rec.vocab, cfg.verify_model, margin))
    return rec
