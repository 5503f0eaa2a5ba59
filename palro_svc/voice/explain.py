"""`palro listen --explain FILE`: what each recogniser heard in a recording, and why it was accepted or refused.

A person whose "good" the robot did not take needs to see which part said
no. The file goes through the listener's own path (levelling, endpointer,
the configured recogniser and its checks), and each utterance is also shown
to the recognisers that path did not consult: the pocketsphinx grammar with
its seven confidence features, the keyword spotter's probability of every
class, the reward check's two sums, and — with `--verify whisper` — Whisper's
score of each candidate text and its own transcription. Nothing is published.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from palro_svc.voice.audio import RATE, blocks_of, read_wav
from palro_svc.voice.assemble import make_recognizer
from palro_svc.voice.recognizer import (FEATURES, KwsRecognizer, Recognizer, RecognizerConfig, Result, Segmenter,
                                        Vocabulary)

REASONS = {
    "low confidence": "the recogniser's confidence is under its threshold",
    "something else": "the keyword spotter's likeliest class is 'something else'",
    "partial": "the grammar's search ended inside a phrase",
    "no phrase": "no phrase of the vocabulary fits",
    "opposite reward": "the keyword spotter finds the opposite reward likelier (the reward check)",
    "not verified": "Whisper scores another text above the reward's phrase (the verifier)",
    "too long": "longer than any phrase",
    "no speech": "the endpointer found no speech",
}


class _Tee:
    """The configured recogniser, keeping each utterance's audio (preroll apart) for the other recognisers."""

    def __init__(self, rec):
        self.rec = rec
        self.cfg, self.vocab, self.threshold = rec.cfg, rec.vocab, rec.threshold
        self.preroll_s = getattr(rec, "preroll_s", 0.0)
        self.describe = rec.describe
        self.audio: list[np.ndarray] = []

    def begin(self) -> None:
        self.rec.begin()
        self._buf: list[np.ndarray] = []

    def feed_preroll(self, x: np.ndarray) -> None:
        getattr(self.rec, "feed_preroll", self.rec.feed)(x)

    def feed(self, x: np.ndarray) -> None:
        self.rec.feed(x)
        self._buf.append(np.asarray(x, np.float32))

    def finish(self, start_s: float = 0.0, end_s: float = 0.0) -> Result:
        self.audio.append(np.concatenate(self._buf) if self._buf else np.zeros(0, np.float32))
        return self.rec.finish(start_s, end_s)


def _grammar(vocab: Vocabulary, x: np.ndarray) -> dict:
    g = Recognizer(vocab)
    r = g.recognize(x)
    return {"heard": r.heard or None, "confidence": round(r.confidence, 3), "threshold": round(g.threshold, 3),
            "accepted": r.accepted, "reason": r.reason or None,
            "features": {k: round(float(v), 3) for k, v in zip(FEATURES, r.features)}}


def _spotter(vocab: Vocabulary, x: np.ndarray) -> dict | None:
    from palro_svc.voice import kws

    model = kws.KwsModel.load(kws.SHIPPED)
    if not model.covers(vocab.good + vocab.bad + vocab.instructions):
        return None   # a vocabulary the shipped model does not know: adapting takes minutes, not shown here
    k = KwsRecognizer(vocab, RecognizerConfig(engine="kws"), model=model)
    r = k.recognize(x)
    q = k.scores(x) if len(x) >= kws.WIN else np.zeros(len(model.classes))
    return {"heard": r.heard or None, "confidence": round(r.confidence, 3), "threshold": round(k.threshold, 3),
            "accepted": r.accepted, "reason": r.reason or None,
            "probabilities": {c: round(float(p), 3) for c, p in sorted(zip(model.classes, q), key=lambda cp: -cp[1])}}


def explain(path: Path, vocab: Vocabulary, cfg: RecognizerConfig) -> list[dict]:
    """One dict per utterance of the file: the decision and every recogniser's view."""
    from palro_svc.voice.kws import level

    vocab = vocab.normalised()
    tee = _Tee(make_recognizer(vocab, cfg))
    if hasattr(tee.rec, "verifier"):
        tee.rec.verifier.transcribe = True   # what Whisper itself writes, for the person reading
    seg = Segmenter(tee)
    results: list[Result] = []
    for b in blocks_of(level(read_wav(path))):
        results += seg.push(b)
    results += seg.flush()
    if not results:
        return [{"file": str(path), "utterance": None, "accepted": False, "reason": "no speech",
                 "why": REASONS["no speech"], "recognizer": tee.describe}]
    out = []
    for i, (r, x) in enumerate(zip(results, tee.audio)):
        d = {"file": str(path), "utterance": i + 1, "start_s": round(r.start_s, 3), "end_s": round(r.end_s, 3),
             "recognizer": tee.rec.describe, "accepted": r.accepted, "text": r.text or None, "kind": r.kind or None,
             "heard": r.heard or None, "confidence": round(r.confidence, 3), "threshold": round(tee.threshold, 3),
             "reason": r.reason or None,
             "why": (f"accepted: {r.heard!r} at confidence {r.confidence:.2f} >= {tee.threshold:.2f}"
                     + ("".join(f", {k.replace('_', ' ')} agreed" for k in r.notes))
                     if r.accepted else REASONS.get(r.reason, r.reason)),
             "seconds": round(len(x) / RATE, 2)}
        d["grammar"] = _grammar(vocab, x) if len(x) else None
        d["keyword_spotter"] = _spotter(vocab, x) if len(x) else None
        d.update({k: v for k, v in r.notes.items()})
        out.append(d)
    return out


def render(rows: list[dict], console) -> None:
    """The rich view of `explain`'s rows."""
    from rich.table import Table

    for d in rows:
        if d["utterance"] is None:
            console.print(f"[bold]{d['file']}[/bold]: nothing heard ({d['why']})", highlight=False)
            continue
        verdict = "[green]accepted[/green]" if d["accepted"] else f"[red]refused[/red] ({d['reason']})"
        console.print(f"[bold]{d['file']}[/bold] utterance {d['utterance']} ({d['start_s']:.2f}-{d['end_s']:.2f} s): "
                      f"{verdict} — {d['why']}", highlight=False)
        t = Table(show_header=True, header_style="bold")
        t.add_column("recogniser")
        t.add_column("heard")
        t.add_column("score")
        t.add_column("alone it would")
        g = d.get("grammar")
        if g:
            t.add_row("pocketsphinx grammar", str(g["heard"]), f"{g['confidence']:.2f} (threshold {g['threshold']:.2f})",
                      "accept" if g["accepted"] else f"refuse: {g['reason']}")
            t.add_row("  its features", "", ", ".join(f"{k} {v:g}" for k, v in g["features"].items()), "")
        k = d.get("keyword_spotter")
        if k:
            top = ", ".join(f"{c} {p:.2f}" for c, p in list(k["probabilities"].items())[:4])
            t.add_row("keyword spotter", str(k["heard"]), f"{top} (threshold {k['threshold']:.2f})",
                      "accept" if k["accepted"] else f"refuse: {k['reason']}")
        rc = d.get("reward_check")
        if rc:
            t.add_row("reward check", "", f"good {rc['good']:.2f}, bad {rc['bad']:.2f}",
                      "refuse" if d["reason"] == "opposite reward" else "agree")
        v = d.get("verifier")
        if v:
            top = ", ".join(f"{c!s} {s:.1f}" for c, s in list(v["scores"].items())[:5])
            t.add_row("Whisper verifier", repr(v["whisper_heard"]),
                      f"{v['best']!r} vs {v['competitor']!r}: margin {v['margin']:+.2f} nats; {top}",
                      "agree" if v["agreed"] else "refuse")
        console.print(t)
