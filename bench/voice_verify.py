"""The verifier's bench (issue 30): the default listener with and without Whisper's check, per engine.

    python bench/voice_verify.py [--model DIR] [--quick]   # writes bench/results/voice_verify.{json,md}

Engines and what each is for:

- tune: espeak-ng voices (other than the bench's) and festival's three —
  the training engines of the keyword spotter. The verifier's margin is
  chosen here and only here.
- flite and Piper: held out, never tuned on (the margin is read off the
  tune split and applied unchanged).

Every vocabulary phrase in the five conditions (clean, 20 and 10 dB SNR,
reverberant, quiet far-field); near words (trained confusables said by the
engine, and the held-out ones, CONFUSABLE_HELD, which no part of palro has
seen) and other speech clean, at 10 dB, reverberant and far-field; noises.
Each clip goes through the listener's levelling, endpointer and default
recogniser (the grammar with the reward check); each reward it accepts is
scored once by Whisper, so every margin (and the free-transcription rule)
is evaluated on the same scores.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from bench.voice_heldout import PIPER, SPEEDS, build  # noqa: E402
from palro_svc.voice import kws  # noqa: E402
from palro_svc.voice.audio import blocks_of  # noqa: E402
from palro_svc.voice.assemble import make_recognizer  # noqa: E402
from palro_svc.voice.recognizer import RecognizerConfig, Segmenter, Vocabulary  # noqa: E402
from palro_svc.voice.synth import Voice, engine_available  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
OTHER_CONDITIONS = ("clean", "snr10", "reverb", "far")
# CONFUSABLE_HELD's near words of "good" and "bad" (the --quick set).
REWARD_HELD = ["goods", "god", "good game", "gud", "bald", "bass", "bid", "bad dog", "too bad"]
MARGINS = (-4.0, -3.0, -2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0)


def engines(quick: bool) -> dict:
    from palro_svc.voice.kws import FESTIVAL_VOICES, FLITE_VOICES, voices

    tune = voices(["espeak-ng"], 2 if quick else 6, seed=4242) + [
        Voice(v, s, engine="festival") for v in FESTIVAL_VOICES for s in ((150,) if quick else (120, 180))]
    # The held-out engines first: on a shared machine a run may be stopped before the end.
    out = {}
    if engine_available("flite"):
        out["flite"] = ([Voice(v, s, engine="flite") for v in FLITE_VOICES for s in ((150,) if quick else SPEEDS)], 7)
    if engine_available("piper"):
        out["piper"] = (PIPER[::2] if quick else PIPER, 8)
    out["tune"] = (tune, 11)
    return out


def run(rec, items) -> list[dict]:
    rows = []
    for it in items:
        seg = Segmenter(rec)
        res = []
        t0 = time.perf_counter()
        for b in blocks_of(kws.level(it.audio)):
            res += seg.push(b)
        res += seg.flush()
        rows.append({"kind": it.kind, "text": it.text, "voice": it.voice, "condition": it.condition,
                     "cpu_s": time.perf_counter() - t0,
                     "segs": [{"text": r.text, "kind": r.kind, "accepted": r.accepted, "reason": r.reason,
                               "verifier": r.notes.get("verifier")} for r in res]})
    return rows


def norm(t: str) -> str:
    return " ".join("".join(ch for ch in t.lower() if ch.isalnum() or ch.isspace()).split())


def decide(row: dict, rule: str, m: float) -> list[str]:
    """What the listener publishes for this clip under a rule: "none" (today's
    default), "score" (forced scores, margin m), "free" (Whisper's
    transcription must be the phrase), "score+free" (the transcription is one
    more competitor, margin m)."""
    out = []
    for s in row["segs"]:
        if not s["accepted"]:
            continue
        v = s["verifier"]
        if rule == "none" or v is None:
            out.append(s["text"])
            continue
        if rule == "score":
            ok = v["margin"] >= m
        elif rule == "words":
            # The same scores without the empty text (nothing said) among the competitors.
            rest = [lp for k, lp in v["scores"].items() if k not in (s["text"], "(nothing)")]
            ok = v["scores"][v["best"]] - max(rest) >= m
        elif rule == "free":
            ok = norm(v["whisper_heard"]) == norm(v["best"]) or norm(v["whisper_heard"]) in map(norm, [s["text"]])
        else:
            heard = norm(v["whisper_heard"])
            own = heard in {norm(k) for k in v["scores"] if k == v["best"]} or heard == norm(s["text"])
            free_lp = v["whisper_heard_logp"] if not own else -np.inf
            best_t = v["scores"][v["best"]]
            ok = v["margin"] >= m and best_t - free_lp >= m
        if ok:
            out.append(s["text"])
    return out


def summarise(rows: list[dict], rule: str, m: float) -> dict:
    flip = {"good": "bad", "bad": "good"}
    ph = [r for r in rows if r["kind"] == "phrase"]
    acc = [decide(r, rule, m) for r in ph]
    right = sum(a == [r["text"]] for a, r in zip(acc, ph))
    rewards = [(a, r) for a, r in zip(acc, ph) if r["text"] in flip]
    out = {"phrases": [right, len(ph)], "rewards": [sum(a == [r["text"]] for a, r in rewards), len(rewards)],
           "wrong_sign": sum(flip[r["text"]] in a for a, r in rewards)}
    for k in ("confusable", "confusable_held", "speech", "noise"):
        sub = [r for r in rows if r["kind"] == k]
        out[k] = [sum(bool(decide(r, rule, m)) for r in sub), len(sub)]
    near = [r for r in rows if r["kind"] in ("confusable", "confusable_held", "speech")]
    out["near_by_condition"] = {c: [sum(bool(decide(r, rule, m)) for r in near if r["condition"] == c),
                                    sum(r["condition"] == c for r in near)] for c in OTHER_CONDITIONS}
    out["near"] = [sum(bool(decide(r, rule, m)) for r in near), len(near)]
    # The harm of issue 30: a near word that becomes a reward (an instruction is never verified).
    out["near_reward"] = [sum(any(t in flip for t in decide(r, rule, m)) for r in near), len(near)]
    out["examples"] = sorted({f"{r['text']} ({r['condition']})" for r in near if decide(r, rule, m)})[:12]
    return out


LABEL = {"none": "default (grammar + reward check), no verifier"}


def label(k: str) -> str:
    if k in LABEL:
        return LABEL[k]
    rule, m = ("words", k[5:]) if k.startswith("words") else ("score", k[5:])
    what = "phrase vs near words" if rule == "words" else "phrase vs near words and silence"
    return f"+ Whisper, {what}, margin {m}" + (" (shipped rule)" if rule == "words" and float(m) == -2 else "")


def pc(a: list[int]) -> str:
    return f"{a[0]}/{a[1]} ({100 * a[0] / max(1, a[1]):.1f} %)"


def render(res: dict) -> str:
    lines = ["# The verifier: Whisper's second opinion on each reward (issue 30)", "",
             "Made by `python bench/voice_verify.py" + (" --quick" if res.get("quick") else "") + "`. "
             "The machine was shared with five other engineers' tests and benches (load averages below); "
             "times are from that machine, not a quiet one.", "",
             "Near words: the engine's near words of \"good\" and \"bad\" (trained confusables said by "
             "this engine, and CONFUSABLE_HELD's, never seen by any part of palro) and other speech, each clean, "
             "at 10 dB SNR, reverberant and far-field. Rewards: \"good\" and \"bad\" in the five conditions. "
             "The margin was chosen on the tune split only (espeak-ng and festival): the one with the fewest near "
             "words accepted that keeps 90 % of the rewards the default hears right there. "
             "The tables above this section in voice.md were measured with the keyword spotter before its rebuild "
             "(issue 16); this section with the rebuilt one.", ""]
    for name, t in res["table"].items():
        e = res["engines"][name]
        ms = e.get("verifier_ms", {})
        lines += [f"## {name} ({', '.join(e['voices'])}; {e['items']} clips; load {', '.join(f'{x:.0f}' for x in e['load'])})",
                  "", "| rule | rewards right | wrong sign | near words accepted | as a reward | clean | 10 dB | reverb | far |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for k, v in t.items():
            c = v["near_by_condition"]
            lines.append(f"| {label(k)} | {pc(v['rewards'])} | {v['wrong_sign']} | {pc(v['near'])} | "
                         f"{pc(v['near_reward'])} | "
                         + " | ".join(pc(c[x]) for x in OTHER_CONDITIONS) + " |")
        if ms.get("n"):
            lines += ["", "Verifier time per reward (the encoder on at least 3 s, every candidate text and a "
                          f"free transcription, one thread, on the loaded machine): p50 {ms['p50']:.0f} ms, "
                          f"p95 {ms['p95']:.0f} ms over {ms['n']} rewards."]
        ex = t.get("words-2", {}).get("examples")
        if ex:
            lines += ["", "Near words still accepted by the shipped rule: " + ", ".join(ex) + "."]
        lines.append("")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="the Whisper model (directory or name)")
    ap.add_argument("--quick", action="store_true", help="fewer voices (a smoke run)")
    ap.add_argument("--out", type=Path, default=RESULTS / "voice_verify.json")
    ap.add_argument("--engines", default="", help="only these engines (flite,piper,tune)")
    ap.add_argument("--rescore", action="store_true", help="recompute the tables from --out's rows (no decoding)")
    args = ap.parse_args()
    if args.rescore:
        res = json.loads(args.out.read_text())
    else:
        res = measure(args)
    tables(res, args.out)


def measure(args) -> dict:
    vocab = Vocabulary()
    rec = make_recognizer(vocab, RecognizerConfig(verify="whisper", verify_model=args.model, verify_margin=-1e9))
    # The empty text is scored too, so that the rule with it ("score") and without it ("words") are compared.
    rec.verifier.others.append("(nothing)")
    rec.verifier.transcribe = True   # the free-transcription rules
    res: dict = {"load_before": os.getloadavg(), "describe": rec.describe, "quick": args.quick, "engines": {}}
    for name, (vs, seed) in engines(args.quick).items():
        if args.engines and name not in args.engines.split(","):
            continue
        t0 = time.time()
        if args.quick:
            # The rewards and the near words of the reward words only: instructions are never
            # verified, so the verifier cannot change what is heard of them.
            items = build(seed=seed, voices_=vs, phrases=["good", "bad"], other_conditions=OTHER_CONDITIONS,
                          n_trained_confusables=6, held_confusables=REWARD_HELD, speech=kws.HELD_SPEECH[:1],
                          noises_per_condition=4 if name == "tune" else 0)
        else:
            items = build(seed=seed, voices_=vs, other_conditions=OTHER_CONDITIONS,
                          noises_per_condition=20 if name == "tune" else 0)
        t1 = time.time()
        rows = run(rec, items)
        ms = [s["verifier"]["ms"] for r in rows for s in r["segs"] if s.get("verifier")]
        res["engines"][name] = {"voices": [v.label for v in vs], "items": len(items), "synth_s": round(t1 - t0, 1),
                                "run_s": round(time.time() - t1, 1), "load": os.getloadavg(),
                                "verifier_ms": {"n": len(ms), "p50": float(np.percentile(ms, 50)) if ms else None,
                                                "p95": float(np.percentile(ms, 95)) if ms else None},
                                "rows": rows}
        print(name, len(items), "items", round(time.time() - t0), "s", flush=True)
        args.out.write_text(json.dumps(res))   # an engine's rows survive a stop
    return res


def tables(res: dict, out: Path) -> None:
    table = {}
    for name, e in res["engines"].items():
        table[name] = {"none": summarise(e["rows"], "none", 0.0)}
        for m in MARGINS:
            table[name][f"words{m:+g}"] = summarise(e["rows"], "words", m)
            table[name][f"score{m:+g}"] = summarise(e["rows"], "score", m)
    res["table"] = table
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res))
    out.with_suffix(".md").write_text(render(res))
    for name, t in table.items():
        print(name)
        for k, v in t.items():
            print(f"  {k:16s} phrases {v['phrases']} rewards {v['rewards']} wrong {v['wrong_sign']} "
                  f"near {v['near']} noise {v['noise']}")


if __name__ == "__main__":
    main()
