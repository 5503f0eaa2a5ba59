"""Voice bench: recognition per condition, false accepts, threshold tuning, latency on the bus.

    python bench/bench_voice.py                  # all parts, writes bench/results/voice.{json,md}
    python bench/bench_voice.py --part compare   # keyword spotter beside the pocketsphinx baseline

compare (issue 16): the keyword spotter (palro_svc/voice/kws.py, trained on
espeak-ng and festival by bench/voice_build.py) and the baseline (the
pocketsphinx grammar with logistic confidence, as shipped) on the same
held-out-engine set (flite's voices, bench/voice_heldout.py), both through
the listener's levelling and segmenter; per condition, per phrase, false
accepts on confusable phrases and noises, decoding real-time factor.
adapt: a phrase never in the bench ("well done" as good) learned by
synthesis; enroll: a held-out flite speaker with 3 recordings per phrase.

The older parts:

recognition: the speech set of bench/speech_set.py through the listener's
segmenter and recogniser (the same code as `palro listen`). On the tune split
only: the confidence weights are fitted (logistic regression over the
recogniser's FEATURES) and the threshold chosen (the lowest that keeps false
accepts at or under 2 % there); every number is then measured on the
held-out split with them. The shipped CONF_WEIGHTS/CONF_BIAS/DEFAULT_THRESHOLD
of palro_svc/voice/recognizer.py are these fitted values (the bench says if
they differ).
latency: `palro listen --watch` as a service on a private router; files of
"good"/"bad" dropped into its spool directory are fed at real time; the time
from the end of speech (the sample's wall-clock time) to the Reward arriving
at a subscriber, p50/p95.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.speech_set import PHRASES, build  # noqa: E402
from palro_svc.voice import kws  # noqa: E402
from palro_svc.voice.audio import blocks_of  # noqa: E402
from palro_svc.voice.recognizer import (  # noqa: E402
    CONF_BIAS, CONF_WEIGHTS, DEFAULT_THRESHOLD, FEATURES, Recognizer, RecognizerConfig, Segmenter, Vocabulary,
    confidence,
)
from palro_svc.voice.assemble import make_recognizer  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
ONLY: list[str] = []   # --only: the recognisers to run in compare


def run_items(rec, items, vocab_phrases=None) -> list[dict]:
    """Each item through the listener's levelling and segmenter: what was accepted."""
    from palro_svc.voice.kws import level

    rows = []
    for it in items:
        seg = Segmenter(rec)
        t0 = time.perf_counter()
        res = []
        for b in blocks_of(level(it.audio)):
            res += seg.push(b)
        res += seg.flush()
        dt = time.perf_counter() - t0
        rows.append({"kind": it.kind, "text": it.text, "voice": it.voice, "condition": it.condition,
                     "accepted": [r.text for r in res if r.accepted], "cpu_s": dt, "audio_s": len(it.audio) / 16000,
                     # What each segment was heard as, at any confidence: the trade-off curve.
                     "cands": [(rec.vocab.canonical(r.heard), round(r.confidence, 4)) for r in res
                               if r.heard in rec.vocab.phrases()]})
    return rows


def summarise(rows: list[dict]) -> dict:
    def acc(sub):
        ok = sum(r["accepted"] == [r["text"]] for r in sub)
        return {"right": ok, "n": len(sub), "rate": ok / max(1, len(sub)),
                "wrong": sum(bool(r["accepted"]) and r["accepted"] != [r["text"]] for r in sub)}

    def fa(sub):
        k = sum(bool(r["accepted"]) for r in sub)
        return {"accepts": k, "n": len(sub), "rate": k / max(1, len(sub)),
                "examples": sorted({f"{r['text']} ({r['condition']}) -> {r['accepted'][0]}" for r in sub if r["accepted"]})[:10]}

    ph = [r for r in rows if r["kind"] == "phrase"]
    out = {"phrases": acc(ph), "per_condition": {}, "per_phrase": {}, "per_voice": {}, "false_accepts": {}}
    # The worst error for Q-learning: a reward of the wrong sign.
    flip = {"good": "bad", "bad": "good"}
    out["wrong_sign"] = {"n": sum(r["text"] in flip for r in ph),
                         "count": sum(r["text"] in flip and flip[r["text"]] in r["accepted"] for r in ph)}
    for c in sorted({r["condition"] for r in rows}, key=lambda c: list(kws.CONDITIONS).index(c) if c in kws.CONDITIONS else 9):
        out["per_condition"][c] = {"phrases": acc([r for r in ph if r["condition"] == c]),
                                   "confusable": fa([r for r in rows if r["kind"].startswith("confusable") and r["condition"] == c]),
                                   "noise": fa([r for r in rows if r["kind"] == "noise" and r["condition"] == c])}
    for p in dict.fromkeys(r["text"] for r in ph):
        out["per_phrase"][p] = acc([r for r in ph if r["text"] == p])
    for v in dict.fromkeys(r["voice"] for r in ph):
        out["per_voice"][v] = acc([r for r in ph if r["voice"] == v])
    for k in ("confusable", "confusable_held", "speech", "noise"):
        out["false_accepts"][k] = fa([r for r in rows if r["kind"] == k])
    out["rtf"] = sum(r["cpu_s"] for r in rows) / max(1e-9, sum(r["audio_s"] for r in rows))
    if all("cands" in r for r in rows):
        curve = []
        for t in (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.82, 0.9):
            at = [dict(r, accepted=[h for h, c in r["cands"] if c >= t]) for r in rows]
            ph_t = [r for r in at if r["kind"] == "phrase"]
            ot = [r for r in at if r["kind"].startswith("confusable")]
            nz = [r for r in at if r["kind"] == "noise"]
            curve.append({"threshold": t, "right": sum(r["accepted"] == [r["text"]] for r in ph_t) / max(1, len(ph_t)),
                          "confusable_fa": sum(bool(r["accepted"]) for r in ot) / max(1, len(ot)),
                          "noise_fa": sum(bool(r["accepted"]) for r in nz) / max(1, len(nz))})
        out["curve"] = curve
    return out


def part_compare() -> dict:
    import torch

    from bench.voice_heldout import build as build_held
    from palro_svc.voice.recognizer import KwsRecognizer

    torch.set_num_threads(1)
    t0 = time.time()
    items = build_held()
    synth_s = time.time() - t0
    vocab = Vocabulary()
    model = kws.KwsModel.load(kws.SHIPPED)
    # "sphinx" is the baseline (the grammar as issue 12 left it); "checked" is
    # `palro listen`'s default since issue 16: the grammar with the reward check.
    recs = {"kws": KwsRecognizer(vocab, RecognizerConfig(engine="kws"), model=model),
            "sphinx": Recognizer(vocab, RecognizerConfig(engine="sphinx")),
            "checked": make_recognizer(vocab, RecognizerConfig(engine="sphinx"))}
    out = {"items": len(items), "synth_s": synth_s, "engine": "flite (" + ", ".join(kws.FLITE_VOICES) + ")",
           "model": {k: model.meta.get(k) for k in ("params", "train_s", "total_s", "synth_s", "train_examples",
                                                     "train_voices", "epochs", "engines", "val_accuracy")},
           "model_bytes": kws.SHIPPED.stat().st_size, "threshold": {"kws": recs["kws"].threshold,
                                                                     "sphinx": recs["sphinx"].threshold}}
    # The baseline's rows may come from an earlier invocation on the very
    # same clips (`--only sphinx`, then the rest): the clips' hash says so.
    digest = hashlib.sha256(b"".join(it.audio.tobytes() for it in items)).hexdigest()[:16]
    out["items_sha256"] = digest
    cache = Path(tempfile.gettempdir()) / "palro-voice-baseline-rows.json"
    for name, rec in recs.items():
        if ONLY and name not in ONLY:
            continue
        if name == "sphinx" and cache.exists() and json.loads(cache.read_text()).get("items_sha256") == digest:
            rows = json.loads(cache.read_text())["rows"]
            out["baseline_from_cache"] = True
        else:
            rows = run_items(rec, items)
            if name == "sphinx":
                cache.write_text(json.dumps({"items_sha256": digest, "rows": rows}))
        out[name] = summarise(rows)
        print(name, json.dumps(out[name]["phrases"]), json.dumps({k: v["rate"] for k, v in out[name]["false_accepts"].items()}),
              flush=True)
    from bench.voice_heldout import PIPER
    from palro_svc.voice.synth import engine_available

    if engine_available("piper"):
        t0 = time.time()
        p_items = build_held(seed=8, voices_=PIPER, noises_per_condition=0)
        out["piper"] = {"items": len(p_items), "synth_s": time.time() - t0,
                        "voices": [v.label for v in PIPER]}
        for name, rec in recs.items():
            if not ONLY or name in ONLY:
                out["piper"][name] = summarise(run_items(rec, p_items))
                print("piper", name, json.dumps(out["piper"][name]["phrases"]), flush=True)
    return out


def part_adapt() -> dict:
    """A phrase never in the bench: "well done" as good. Adaptation time, then
    flite's "well done" and its near misses."""
    import torch

    from bench.voice_heldout import build as build_held
    from palro_svc.voice.recognizer import KwsRecognizer

    torch.set_num_threads(1)
    vocab = Vocabulary(good=["good", "well done"]).normalised()
    base = kws.KwsModel.load(kws.SHIPPED)
    t0 = time.time()
    model = kws.adapt(base, vocab.phrases())
    adapt_s = time.time() - t0
    rec = KwsRecognizer(vocab, RecognizerConfig(engine="kws"), model=model)
    items = build_held(seed=11, phrases=["well done", "good", "bad"], n_trained_confusables=0, noises_per_condition=10)
    near = ["well", "done", "well then", "all done", "well known", "fun"]
    from bench.voice_heldout import Item, around
    from palro_svc.voice.synth import Voice, speak_many

    rng = np.random.default_rng(5)
    for v in [Voice(n, s, engine="flite") for n in kws.FLITE_VOICES for s in (125, 160, 200)]:
        for t, x in zip(near, speak_many(near, v)):
            for c in ("clean", "snr10"):
                items.append(Item("confusable_held", t, v.label, c, kws.condition(around(kws.trim(x), rng), c, rng)))
    s = summarise(run_items(rec, items))
    return {"adapt_s": adapt_s, "phrase": "well done", **s}


def part_enroll() -> dict:
    """A held-out speaker (flite's awb, an engine and speaker never trained on):
    3 recordings per phrase enrol; the speaker's other utterances are measured
    with and without the enrolment."""
    import torch

    from bench.voice_heldout import build as build_held
    from palro_svc.voice.recognizer import KwsRecognizer
    from palro_svc.voice.synth import Voice, speak

    torch.set_num_threads(1)
    vocab = Vocabulary()
    base = kws.KwsModel.load(kws.SHIPPED)
    owner = "awb"
    rec_speeds = (140, 170, 190)
    recordings = {p: [speak(p, Voice(owner, s, engine="flite")) for s in rec_speeds] for p in vocab.phrases()}
    t0 = time.time()
    enrolled = kws.enroll(base, recordings)
    enroll_s = time.time() - t0
    test_voices = [Voice(owner, s, engine="flite") for s in (120, 155, 210)]
    items = build_held(seed=13, voices_=test_voices, n_trained_confusables=10, noises_per_condition=10)
    out = {"owner": f"flite {owner}", "recordings_per_phrase": len(rec_speeds), "enroll_s": enroll_s}
    for name, m in (("without", base), ("with", enrolled)):
        out[name] = summarise(run_items(KwsRecognizer(vocab, RecognizerConfig(engine="kws"), model=m), items))
    return out


def decode_set(items) -> list[dict]:
    rec = Recognizer(Vocabulary(), RecognizerConfig(threshold=0.0, engine="sphinx"))
    rows = []
    for it in items:
        seg = Segmenter(rec)
        res = []
        t0 = time.perf_counter()
        for b in blocks_of(it.audio):
            res += seg.push(b)
        res += seg.flush()
        dt = time.perf_counter() - t0
        # Every segment the grammar heard as a whole phrase, with its features:
        # the confidence is computed from them for whatever weights are judged.
        cands = [(list(r.features), r.heard) for r in res
                 if r.heard in rec.vocab.phrases() and r.features and r.reason != "too long"]
        rows.append({"name": it.name, "split": it.split, "kind": it.kind, "text": it.text, "voice": it.voice,
                     "condition": it.condition, "segments": len(res), "cands": cands,
                     "cpu_s": dt, "audio_s": len(it.audio) / 16000})
    return rows


# The confidence model being judged: (weights, bias); set by part_recognition.
MODEL: list = [CONF_WEIGHTS, CONF_BIAS]


def accepted(row: dict, threshold: float) -> list[str]:
    return [h for f, h in row["cands"] if confidence(f, *MODEL) >= threshold]


def judge(row: dict, threshold: float) -> str:
    """"right", "wrong", "missed" for a phrase; "rejected", "false_accept" otherwise."""
    acc = accepted(row, threshold)
    if row["kind"] == "phrase":
        if acc == [row["text"]]:
            return "right"
        return "missed" if not acc else "wrong"
    return "false_accept" if acc else "rejected"


def rates(rows: list[dict], threshold: float) -> dict:
    ph = [r for r in rows if r["kind"] == "phrase"]
    ot = [r for r in rows if r["kind"] != "phrase"]
    j = [judge(r, threshold) for r in ph]
    f = [judge(r, threshold) for r in ot]
    return {"phrases": len(ph), "right": j.count("right"), "wrong": j.count("wrong"), "missed": j.count("missed"),
            "accuracy": j.count("right") / max(1, len(ph)),
            "others": len(ot), "false_accepts": f.count("false_accept"),
            "false_accept_rate": f.count("false_accept") / max(1, len(ot))}


def fit(rows: list[dict], l2: float = 1.0, steps: int = 4000) -> tuple[tuple[float, ...], float]:
    """Logistic regression of "this segment is the phrase said" on the
    features, over every candidate segment of `rows` (the tune split):
    positives are phrases heard as themselves, negatives everything else.
    Standardised for the fit, then folded back into raw-feature weights."""
    x, y = [], []
    for r in rows:
        for f, h in r["cands"]:
            x.append(f)
            y.append(1.0 if r["kind"] == "phrase" and h == r["text"] else 0.0)
    x, y = np.array(x, float), np.array(y)
    mu, sd = x.mean(0), x.std(0) + 1e-9
    z = np.c_[(x - mu) / sd, np.ones(len(x))]
    w = np.zeros(z.shape[1])
    for _ in range(steps):
        p = 1.0 / (1.0 + np.exp(-z @ w))
        w -= 0.5 * (z.T @ (p - y) / len(y) + l2 * np.r_[w[:-1], 0.0] / len(y))
    weights = w[:-1] / sd
    return tuple(round(float(v), 4) for v in weights), round(float(w[-1] - np.sum(weights * mu)), 4)


def tune(rows: list[dict], max_fa: float = 0.02) -> float:
    """The lowest threshold with at most `max_fa` false accepts on these rows
    (the goal: 2 %), over the confidences that occur there."""
    confs = sorted({round(confidence(f, *MODEL), 4) for r in rows for f, _ in r["cands"]})
    for t in [0.0] + [c for c in confs if c > 0]:
        if rates(rows, t)["false_accept_rate"] <= max_fa:
            return float(t)
    return 1.0


def part_recognition() -> dict:
    t0 = time.time()
    items = build()
    rows = decode_set(items)
    tune_rows = [r for r in rows if r["split"] == "tune"]
    held = [r for r in rows if r["split"] == "held"]
    weights, bias = fit(tune_rows)
    MODEL[:] = [weights, bias]
    th = tune(tune_rows)
    shipped = (tuple(CONF_WEIGHTS), CONF_BIAS, DEFAULT_THRESHOLD)
    out = {"threshold": th, "weights": dict(zip(FEATURES, weights)), "bias": bias,
           "shipped_matches_fit": bool(np.allclose(shipped[0], weights, atol=1e-3) and abs(shipped[1] - bias) < 1e-3
                                       and abs(shipped[2] - th) < 1e-3),
           "synth_and_decode_s": time.time() - t0,
           "tune": rates(tune_rows, th), "held": rates(held, th),
           "held_no_rejection": rates(held, 0.0),
           "per_condition": {}, "per_voice": {}, "per_phrase": {}, "false_accepts_by_kind": {},
           "tune_curve": [{"threshold": float(t), **{k: v for k, v in rates(tune_rows, t).items() if k in ("accuracy", "false_accept_rate")}} for t in np.round(np.arange(0.0, 1.0001, 0.05), 2)],
           "curve": [{"threshold": float(t), **{k: v for k, v in rates(held, t).items()
                                                 if k in ("accuracy", "false_accept_rate")}}
                     for t in np.round(np.arange(0.0, 1.0001, 0.05), 2)],
           "rtf": sum(r["cpu_s"] for r in rows) / sum(r["audio_s"] for r in rows)}
    for cond in ("clean", "snr20", "snr10"):
        out["per_condition"][cond] = rates([r for r in held if r["condition"] == cond or r["kind"] == "noise" and cond == "clean"], th)
    for v in sorted({r["voice"] for r in held if r["voice"]}):
        out["per_voice"][v] = rates([r for r in held if r["voice"] == v], th)
    for p in PHRASES:
        out["per_phrase"][p] = rates([r for r in held if r["text"] == p], th)["accuracy"]
    for kind in ("other", "noise"):
        sub = [r for r in held if r["kind"] == kind]
        out["false_accepts_by_kind"][kind] = {
            "n": len(sub), "false_accepts": sum(judge(r, th) == "false_accept" for r in sub),
            "examples": [f"{r['text']} ({r['condition']}) -> {accepted(r, th)[0]}"
                         for r in sub if judge(r, th) == "false_accept"][:12]}
    out["per_phrase_tune"] = {p: rates([r for r in tune_rows if r["text"] == p], th)["accuracy"] for p in PHRASES}
    out["per_condition_tune"] = {
        cond: rates([r for r in tune_rows if r["condition"] == cond or r["kind"] == "noise" and cond == "clean"], th)
        for cond in ("clean", "snr20", "snr10")}
    return out


def part_latency(n: int = 48) -> dict:
    from bench.voice_latency import measure

    return measure(n)


def pct(x: dict, key: str = "right") -> str:
    if not x["n"]:
        return "—"
    return f"{x[key]}/{x['n']} ({100 * x['rate']:.1f} %)"


def render_compare(c: dict) -> list[str]:
    k, b = c["kws"], c["sphinx"]
    m = c["model"]
    lines = [f"## Keyword spotter beside the baseline, on a held-out engine: {c['engine']}", "",
             f"{c['items']} clips synthesised by flite (4 voices × 125 and 190 wpm; never used in training or "
             "tuning: the model learned from espeak-ng and festival, its threshold was picked on other espeak-ng "
             "voices); the phrases and the noises in five conditions, the confusables and other speech clean, at "
             f"10 dB and far-field. Thresholds: keyword spotter {c['threshold']['kws']:.2f}, "
             f"baseline {c['threshold']['sphinx']:.2f} (both as shipped). Both run through the listener's levelling "
             "and endpointer.", "",
             "| held out (flite) | keyword spotter | baseline (pocketsphinx grammar + logistic confidence) |",
             "|---|---|---|",
             f"| phrases right | {pct(k['phrases'])} | {pct(b['phrases'])} |",
             f"| phrases heard as another phrase | {k['phrases']['wrong']} | {b['phrases']['wrong']} |",
             f"| rewards of the wrong sign (good heard as bad, bad as good) | {k['wrong_sign']['count']}/{k['wrong_sign']['n']} "
             f"| {b['wrong_sign']['count']}/{b['wrong_sign']['n']} |"]
    for key, label in (("confusable", "false accepts, confusables the model was trained on (said by flite)"),
                       ("confusable_held", "false accepts, confusables never trained on"),
                       ("speech", "false accepts, other speech"), ("noise", "false accepts, noises and coughs")):
        lines.append(f"| {label} | {pct(k['false_accepts'][key], 'accepts')} | {pct(b['false_accepts'][key], 'accepts')} |")
    lines.append(f"| decoding real-time factor (one thread) | {k['rtf']:.3f} | {b['rtf']:.3f} |")
    lines += ["", "| condition | phrases right: kws | baseline | confusables accepted: kws | baseline | noises accepted: kws | baseline |",
              "|---|---|---|---|---|---|---|"]
    for cond in k["per_condition"]:
        x, y = k["per_condition"][cond], b["per_condition"][cond]
        lines.append(f"| {cond} | {pct(x['phrases'])} | {pct(y['phrases'])} | {pct(x['confusable'], 'accepts')} "
                     f"| {pct(y['confusable'], 'accepts')} | {pct(x['noise'], 'accepts')} | {pct(y['noise'], 'accepts')} |")
    lines += ["", "| phrase | kws | baseline |", "|---|---|---|"]
    for p in k["per_phrase"]:
        lines.append(f"| {p} | {pct(k['per_phrase'][p])} | {pct(b['per_phrase'][p])} |")
    lines += ["", "| flite voice | kws | baseline |", "|---|---|---|"]
    for v in k["per_voice"]:
        lines.append(f"| {v} | {pct(k['per_voice'][v])} | {pct(b['per_voice'][v])} |")
    lines += [""]
    for name, x in (("keyword spotter", k), ("baseline", b)):
        ex = [e for key in ("confusable", "confusable_held", "speech", "noise") for e in x["false_accepts"][key]["examples"]]
        lines.append(f"- {name}, false accepts (examples): " + ("; ".join(ex[:14]) or "none"))
    if k.get("curve"):
        lines += ["", "Keyword spotter, trade-off on the held-out engine (threshold: phrases right / confusables "
                  "accepted / noises accepted; NOT used to choose the shipped threshold): " +
                  ", ".join(f"{c['threshold']:.2f}: {100 * c['right']:.0f}/{100 * c['confusable_fa']:.1f}/"
                            f"{100 * c['noise_fa']:.1f} %" for c in k["curve"])]
    if c.get("piper") and "kws" in c["piper"] and "sphinx" in c["piper"]:
        lines += render_second_engine(c["piper"], c["threshold"])
    if "checked" in c:
        lines += render_checked(c)
    lines += ["", f"Model: {m.get('params')} weights, {c['model_bytes'] / 1024:.0f} KB on disk (float16); "
              f"trained on {m.get('train_examples')} augmented examples from {m.get('train_voices')} voices "
              f"({', '.join(m.get('engines') or [])}), {m.get('epochs')} epochs; build time {m.get('total_s')} s "
              f"(synthesis {m.get('synth_s')} s, training {m.get('train_s')} s) on one thread of a loaded 2-core machine.", ""]
    return lines


def render_checked(c: dict) -> list[str]:
    """`palro listen`'s default (the grammar with the reward check) beside the grammar alone, on both held-out engines."""
    lines = ["", "## The default: the grammar with the reward check, beside the grammar alone", "",
             "A reward the grammar accepts is refused when the shipped keyword spotter finds the opposite reward "
             "more likely (palro_svc/voice/recognizer.py, RewardChecked). Same clips as above.", "",
             "| held out | phrases right: grammar alone | with the check | wrong-sign rewards: alone | with | "
             "\"good\" right: alone | with | \"bad\" right: alone | with | confusables accepted: alone | with | "
             "noises accepted: alone | with |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, part in (("flite", c), ("Piper", c.get("piper") or {})):
        if "checked" not in part:
            continue
        b, k = part["sphinx"], part["checked"]
        def conf_pct(x: dict) -> str:
            fa = [x["false_accepts"][key] for key in ("confusable", "confusable_held")]
            n, k = sum(f["n"] for f in fa), sum(f["accepts"] for f in fa)
            return pct({"accepts": k, "n": n, "rate": k / max(1, n)}, "accepts")

        noise = lambda x: pct(x["false_accepts"]["noise"], "accepts") if x["false_accepts"]["noise"]["n"] else "—"  # noqa: E731
        lines.append(f"| {name} | {pct(b['phrases'])} | {pct(k['phrases'])} | {b['wrong_sign']['count']}/{b['wrong_sign']['n']} "
                     f"| {k['wrong_sign']['count']}/{k['wrong_sign']['n']} | {pct(b['per_phrase']['good'])} "
                     f"| {pct(k['per_phrase']['good'])} | {pct(b['per_phrase']['bad'])} | {pct(k['per_phrase']['bad'])} "
                     f"| {conf_pct(b)} | {conf_pct(k)} | {noise(b)} | {noise(k)} |")
    return lines + [""]


def render_second_engine(p: dict, threshold: dict) -> list[str]:
    """The second held-out engine (Piper) beside the first, same recognisers, same thresholds."""
    k, b = p["kws"], p["sphinx"]
    lines = ["", f"## The second held-out engine: Piper ({', '.join(p['voices'])})", "",
             f"{p['items']} clips of a Piper voice (a neural voice trained on one person's recordings; never used in "
             "training or tuning) at three speeds; the phrases in five conditions, the confusables and other speech "
             f"clean, at 10 dB and far-field. Thresholds as above (kws {threshold['kws']:.2f}, baseline "
             f"{threshold['sphinx']:.2f}).", "",
             "| held out (Piper) | keyword spotter | baseline |", "|---|---|---|",
             f"| phrases right | {pct(k['phrases'])} | {pct(b['phrases'])} |",
             f"| rewards of the wrong sign (good heard as bad, bad as good) | {k['wrong_sign']['count']}/{k['wrong_sign']['n']} "
             f"| {b['wrong_sign']['count']}/{b['wrong_sign']['n']} |"]
    for key, label in (("confusable", "false accepts, confusables the model was trained on (said by Piper)"),
                       ("confusable_held", "false accepts, confusables never trained on"),
                       ("speech", "false accepts, other speech")):
        lines.append(f"| {label} | {pct(k['false_accepts'][key], 'accepts')} | {pct(b['false_accepts'][key], 'accepts')} |")
    for ph in k["per_phrase"]:
        lines.append(f"| \"{ph}\" right | {pct(k['per_phrase'][ph])} | {pct(b['per_phrase'][ph])} |")
    for cond in k["per_condition"]:
        lines.append(f"| {cond}: phrases right | {pct(k['per_condition'][cond]['phrases'])} "
                     f"| {pct(b['per_condition'][cond]['phrases'])} |")
    for name, x in (("keyword spotter", k), ("baseline", b)):
        ex = [e for key in ("confusable", "confusable_held", "speech") for e in x["false_accepts"][key]["examples"]]
        lines.append("")
        lines.append(f"- {name}, false accepts on Piper (examples): " + ("; ".join(ex[:12]) or "none"))
    return lines


def render(res: dict) -> str:
    lines = ["# Voice bench", "", "Made by `python bench/bench_voice.py`; speech synthesised at run time by "
             "espeak-ng, festival and flite (bench/voice_heldout.py, palro_svc/voice/kws.py). See docs/voice.md.", ""]
    if res.get("compare"):
        lines += render_compare(res["compare"])
    a = res.get("adapt")
    if a:
        lines += ["## A phrase never in the bench: `--good \"good,well done\"`", "",
                  f"Adaptation (speech synthesised for every phrase, the shipped model fine-tuned): {a['adapt_s']:.0f} s. "
                  f"Held out (flite): phrases right {pct(a['phrases'])}; " +
                  ", ".join(f"{p} {pct(x)}" for p, x in a["per_phrase"].items()) +
                  f"; false accepts on near misses (well, done, well then, all done, well known, fun, and the held-out "
                  f"confusables) {pct(a['false_accepts']['confusable_held'], 'accepts')}, noises "
                  f"{pct(a['false_accepts']['noise'], 'accepts')}.", ""]
    e = res.get("enroll")
    if e:
        lines += [f"## Enrolment: a held-out speaker ({e['owner']})", "",
                  f"{e['recordings_per_phrase']} recordings per phrase (clean), enrolment {e['enroll_s']:.0f} s; "
                  "measured on the same speaker's other utterances (other speeds, five conditions).", "",
                  "| | phrases right | confusables accepted | noises accepted |", "|---|---|---|---|"]
        for name in ("without", "with"):
            x = e[name]
            conf = {"accepts": x["false_accepts"]["confusable"]["accepts"] + x["false_accepts"]["confusable_held"]["accepts"],
                    "n": x["false_accepts"]["confusable"]["n"] + x["false_accepts"]["confusable_held"]["n"]}
            conf["rate"] = conf["accepts"] / max(1, conf["n"])
            lines.append(f"| {name} enrolment | {pct(x['phrases'])} | {pct(conf, 'accepts')} | {pct(x['false_accepts']['noise'], 'accepts')} |")
        lines += [""]
    r = res.get("recognition")
    if r:
        lines += [f"## Recognition (weights and threshold {r['threshold']:.3f} fitted on the tune split; numbers on the held-out split)", "",
                  "Confidence = sigmoid(bias + weights . features), bias " + f"{r['bias']:.3f}, weights: " +
                  ", ".join(f"{k} {v:+.3f}" for k, v in r["weights"].items()) +
                  ("" if r.get("shipped_matches_fit") else " (NOT the values shipped in recognizer.py)"), "",
                  "| split | phrases right | wrong | missed | false accepts (other phrases + noises) |", "|---|---|---|---|---|"]
        for name in ("tune", "held", "held_no_rejection"):
            x = r[name]
            lines.append(f"| {name} | {x['right']}/{x['phrases']} ({100 * x['accuracy']:.1f} %) | {x['wrong']} | {x['missed']} "
                         f"| {x['false_accepts']}/{x['others']} ({100 * x['false_accept_rate']:.1f} %) |")
        lines += ["", "| held-out condition | phrases right | false accepts |", "|---|---|---|"]
        for cond, x in r["per_condition"].items():
            lines.append(f"| {cond} | {x['right']}/{x['phrases']} ({100 * x['accuracy']:.1f} %) "
                         f"| {x['false_accepts']}/{x['others']} ({100 * x['false_accept_rate']:.1f} %) |")
        lines += ["", "| held-out voice | phrases right | false accepts |", "|---|---|---|"]
        for v, x in r["per_voice"].items():
            lines.append(f"| {v} | {x['right']}/{x['phrases']} | {x['false_accepts']}/{x['others']} |")
        lines += ["", "| tune condition | phrases right | false accepts |", "|---|---|---|"]
        for cond, x in r.get("per_condition_tune", {}).items():
            lines.append(f"| {cond} | {x['right']}/{x['phrases']} ({100 * x['accuracy']:.1f} %) "
                         f"| {x['false_accepts']}/{x['others']} ({100 * x['false_accept_rate']:.1f} %) |")
        lines += ["", "Per phrase (held-out accuracy): " + ", ".join(f"{p} {100 * a:.0f} %" for p, a in r["per_phrase"].items()),
                  "", "Per phrase (tune accuracy): " + ", ".join(f"{p} {100 * a:.0f} %" for p, a in r.get("per_phrase_tune", {}).items()), ""]
        for kind, x in r["false_accepts_by_kind"].items():
            lines.append(f"- false accepts on {kind}: {x['false_accepts']}/{x['n']}" +
                         (": " + "; ".join(x["examples"]) if x["examples"] else ""))
        lines += ["", "Held-out trade-off (threshold: accuracy / false accepts): " +
                  ", ".join(f"{c['threshold']:.2f}: {100 * c['accuracy']:.0f}/{100 * c['false_accept_rate']:.0f} %" for c in r["curve"]),
                  "", f"Decoding real-time factor: {r['rtf']:.3f}.", ""]
    for key, who in (("latency", "the default recogniser (sphinx)"), ("latency_kws", "the keyword spotter (--engine kws)")):
        lat = res.get(key)
        if not lat:
            continue
        lines += [f"## Latency: end of speech → Reward on the bus, {who}", "",
                  f"{lat['n']} utterances fed at real time to `palro listen --watch` on a private router: "
                  f"p50 {lat['p50_ms']:.0f} ms, p95 {lat['p95_ms']:.0f} ms, max {lat['max_ms']:.0f} ms "
                  f"(endpointer window {lat['vad_window_s']} s included); {lat['received']}/{lat['n']} rewards received "
                  "(the clips: good, bad, yes that is good, no that is bad in 3 voices; a rejected clip gives no reward "
                  "and no latency).", ""]
    ex = res.get("exp2")
    if ex:
        lines += ["## Experiment II by voice", "", ex.get("summary", ""), ""]
    # The verifier's tables (issue 30) are made by bench/voice_verify.py; this page carries them too.
    verify = RESULTS / "voice_verify.md"
    if verify.exists():
        lines += ["", "#" + verify.read_text().split("\n", 1)[0], verify.read_text().split("\n", 1)[1].replace("\n## ", "\n### ")]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=["compare", "adapt", "enroll", "recognition", "latency", "latency-kws", "exp2",
                                       "all"],
                    default="all")
    ap.add_argument("--only", default="", help="compare: only these recognisers (kws,sphinx)")
    args = ap.parse_args()
    ONLY[:] = [x for x in args.only.split(",") if x]
    path = RESULTS / "voice.json"
    res = json.loads(path.read_text()) if path.exists() else {}
    if args.part in ("compare", "all"):
        # The older fit on espeak-ng's set (issue 12) is not rerun with the
        # comparison: its numbers would be from another run.
        res.pop("recognition", None)
    for part, fn in (("compare", part_compare), ("adapt", part_adapt), ("enroll", part_enroll)):
        if args.part in (part, "all"):
            res[part] = fn()
            path.write_text(json.dumps(res, indent=1))
    if args.part == "recognition":
        res["recognition"] = part_recognition()
        print(json.dumps({k: res["recognition"][k] for k in ("threshold", "tune", "held", "per_condition")}, indent=1))
    if args.part in ("latency", "all"):
        res["latency"] = part_latency()
        print(json.dumps(res["latency"], indent=1))
    if args.part in ("latency-kws", "all"):
        from bench.voice_latency import measure

        res["latency_kws"] = measure(48, ("--engine", "kws"))
        print(json.dumps(res["latency_kws"], indent=1))
    if args.part in ("exp2", "all"):
        from bench.voice_exp2 import run as run_exp2

        res["exp2"] = run_exp2()
        print(json.dumps(res["exp2"], indent=1))
    RESULTS.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=1))
    (RESULTS / "voice.md").write_text(render(res))


if __name__ == "__main__":
    main()
