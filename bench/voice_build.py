"""Make the shipped keyword model: synthesise, augment, train, pick the threshold (seeded).

    python bench/voice_build.py                 # writes palro_svc/voice/models/kws.pt and kws.json
    python bench/voice_build.py --tiny OUT.pt   # the test's few-minute version

Training speech is espeak-ng and festival only; flite is the held-out
engine that bench/bench_voice.py reports on. torch runs on one thread.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
# One BLAS thread, as torch gets one: the cores are shared.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from palro_svc.voice import kws  # noqa: E402

# The default vocabulary and the simulated instructor's synonyms (Experiment II).
PHRASES = ["good", "bad", "shake a hand", "raise both hands", "clap your hands", "yes that is good", "no that is bad"]
FULL = dict(n_espeak=60, val_espeak=12, others_per_voice=16, copies=2, noises=300, epochs=6)


def progress_printer():
    last: dict = {}
    t0 = time.time()

    def show(stage: str, i: int, n: int) -> None:
        if i == n or time.time() - last.get(stage, 0) > 10:
            last[stage] = time.time()
            print(f"{time.time() - t0:7.1f} s  {stage} {i}/{n}", file=sys.stderr, flush=True)

    return show


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", type=Path, help="build the tiny test model into this file instead")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", type=Path, help="keep the features in this .npz (a rebuild skips the synthesis)")
    args = ap.parse_args()
    cfg = kws.BuildConfig.tiny(PHRASES) if args.tiny else kws.BuildConfig(PHRASES, **FULL)
    cfg.seed = args.seed
    model = kws.build(cfg, progress_printer(), args.cache)
    out = args.tiny or kws.SHIPPED
    model.save(out)
    meta = dict(model.meta, threshold=model.threshold, classes=model.classes,
                size_bytes=Path(out).stat().st_size)
    Path(out).with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
    print(json.dumps(meta, indent=1))


if __name__ == "__main__":
    main()
