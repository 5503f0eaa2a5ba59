"""Voice bench: recognition per condition, false accepts, threshold tuning, latency on the bus.

    python bench/bench_voice.py                  # all parts, writes bench/results/voice.{json,md}
    python bench/bench_voice.py --part recognition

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
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.speech_set import PHRASES, build  # noqa: E402
from palro_svc.voice.audio import blocks_of  # noqa: E402
from palro_svc.voice.recognizer import (  # noqa: E402
    CONF_BIAS, CONF_WEIGHTS, DEFAULT_THRESHOLD, FEATURES, Recognizer, RecognizerConfig, Segmenter, Vocabulary,
    confidence,
)

RESULTS = Path(__file__).resolve().parent / "results"


def decode_set(items) -> list[dict]:
    rec = Recognizer(Vocabulary(), RecognizerConfig(threshold=0.0))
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


def render(res: dict) -> str:
    lines = ["# Voice bench", "", "Made by `python bench/bench_voice.py`; speech synthesised at run time by "
             "espeak-ng (bench/speech_set.py). See docs/voice.md.", ""]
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
    lat = res.get("latency")
    if lat:
        lines += ["## Latency: end of speech → Reward on the bus", "",
                  f"{lat['n']} utterances fed at real time to `palro listen --watch` on a private router: "
                  f"p50 {lat['p50_ms']:.0f} ms, p95 {lat['p95_ms']:.0f} ms, max {lat['max_ms']:.0f} ms "
                  f"(endpointer window {lat['vad_window_s']} s included); {lat['received']}/{lat['n']} rewards received "
                  "(the clips: good, bad, yes that is good, no that is bad in 3 voices; a rejected clip gives no reward "
                  "and no latency).", ""]
    ex = res.get("exp2")
    if ex:
        lines += ["## Experiment II by voice", "", ex.get("summary", ""), ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=["recognition", "latency", "exp2", "all"], default="all")
    args = ap.parse_args()
    path = RESULTS / "voice.json"
    res = json.loads(path.read_text()) if path.exists() else {}
    if args.part in ("recognition", "all"):
        res["recognition"] = part_recognition()
        print(json.dumps({k: res["recognition"][k] for k in ("threshold", "tune", "held", "per_condition")}, indent=1))
    if args.part in ("latency", "all"):
        res["latency"] = part_latency()
        print(json.dumps(res["latency"], indent=1))
    if args.part in ("exp2", "all"):
        from bench.voice_exp2 import run as run_exp2

        res["exp2"] = run_exp2()
        print(json.dumps(res["exp2"], indent=1))
    RESULTS.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=1))
    (RESULTS / "voice.md").write_text(render(res))


if __name__ == "__main__":
    main()
