"""Playing learned primitives on the robot (issue 5): tracking RMSE and upright.

    python bench/bench_act.py [--iterations N]

A private stack (router, free-standing emulator, recorder, trainer,
generator at its default 50 Hz), everything through the bus:

1. every shipped Experiment I choreography (choreo/exp1_*.toml) is recorded
   for real: `palro teach record NAME --choreo FILE` as a subprocess;
2. the exp1 preset is trained on them with the trainer's default length for
   the preset (what `palro demo` uses), unless --iterations is given;
3. the generation RMSE of the network alone (palro_svc.jobs.evaluation.evaluate,
   scaled units, and the same in radians) at r = 0.3 and r = 0;
4. each primitive is played on its own at r = 0.3 and at r = 0 with
   palro_svc.generator.client.play_and_compare (what `palro act N --r R --compare` does):
   RMSE between the joint angles the robot reached (recorded by the recorder)
   and the teacher take, over the model's joints, and whether the robot
   stayed upright (with its largest torso tilt).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.bench_generator import train, wait_alive  # noqa: E402
from bench.common import PALRO, ROOT, Stack, write_results  # noqa: E402

RS = (0.3, 0.0)


def record(stack: Stack, name: str) -> str:
    r = subprocess.run([*PALRO, "teach", "record", name, "--choreo", f"choreo/{name}.toml", "--overwrite",
                        "--notes", "bench/bench_act.py"], env=stack.env, cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    if r.returncode != 0:
        raise RuntimeError(f"recording {name} failed:\n{r.stdout}\n{r.stderr}")
    return [line for line in r.stdout.splitlines() if line.startswith("saved")][-1]


def best_shift(session, take_name: str, model, timeline, steps: int) -> tuple[float, float]:
    """Diagnostic: the tracking RMSE (rad) with the measured angles shifted in
    time by the best offset within ±0.3 s (10 ms grid), and that offset (s).

    play_and_compare starts a primitive's measured segment at the generator's
    own stamp of that segment's start; the shift left over is the robot's
    lag behind its targets. This separates timing from shape."""
    from palro_svc.recorder.client import TakesClient
    from palro_svc.trainer.models import teacher_signal

    take = TakesClient(session, "r1").get(take_name)
    t = take.stamps_ns.astype(np.int64)
    x = take.joints(model.joint_names)
    t0, _, name = sorted(timeline.spans.items())[0][1]
    teacher = teacher_signal(session, model, model.primitive(name))[:steps]
    n = len(teacher)
    best = (float("inf"), 0.0)
    step = model.step_s
    for shift_ms in range(-300, 301, 10):
        grid = t0 + shift_ms * 1_000_000 + (np.arange(n) * step * 1e9).astype(np.int64)
        if grid[0] < t[0] or grid[-1] > t[-1]:
            continue
        g, tt = (grid - t[0]).astype(float), (t - t[0]).astype(float)
        seg = np.stack([np.interp(g, tt, x[:, j]) for j in range(x.shape[1])], axis=1)
        rmse = float(np.sqrt(np.mean((seg - teacher) ** 2)))
        if rmse < best[0]:
            best = (rmse, shift_ms / 1000.0)
    return best


def main() -> None:
    from palro.v1 import generator_pb2
    from palro_svc import bus
    from palro_svc.generator.client import play_and_compare
    from palro_svc.jobs.evaluation import evaluate
    from palro_svc.trainer.models import fetch_model
    from palro_svc.rnnpb.config import config_from_preset

    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=0, help="0: the trainer's default for the exp1 preset")
    args = ap.parse_args()
    iterations = args.iterations or config_from_preset("exp1").max_iters
    names = sorted(p.stem for p in (ROOT / "choreo").glob("exp1_*.toml"))
    t_start = time.monotonic()
    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="palro-bench-act-") as tmpd, Stack() as stack:
        stack.env["PALRO_DATA"] = str(Path(tmpd) / "data")
        for k in ("PALRO_LISTEN", "PALRO_ZENOH_CONFIG", "PALRO_ROBOT", "PALRO_MULTICAST"):
            stack.env.pop(k, None)
        for svc in ("sim", "recorder", "trainer", "generator"):
            stack.start(svc, "--robot", "r1")
        wait_alive(stack, "sim", "recorder", "trainer", "generator")
        t0 = time.monotonic()
        for name in names:
            line = record(stack, name)
            rows[name] = {"recorded": line}
            print(line, flush=True)
        record_s = time.monotonic() - t0
        t0 = time.monotonic()
        model_id = train(stack, names, "--preset", "exp1", "--iterations", str(iterations))
        train_s = time.monotonic() - t0
        print(f"trained {model_id} ({iterations} iterations) in {train_s:.1f} s", flush=True)
        with bus.open_session(stack.bus_config()) as s:
            model = fetch_model(s, model_id)
            train_rmse = {p.name: p.train_rmse for p in model.info.primitives}
            gen = evaluate(s, model, rs=RS)
            for name, by_r in gen.items():
                row = rows.setdefault(name, {})
                row["train_rmse_scaled"] = train_rmse[name]
                for r, rep in by_r.items():
                    row[f"gen_r{r:g}_scaled"] = rep.rmse
                    row[f"gen_r{r:g}_rad"] = float(np.sqrt(np.mean((rep.generated[1:] - rep.teacher[1:]) ** 2)))
            t0 = time.monotonic()
            for name in model.order:
                for r in RS:
                    req = generator_pb2.PlayRequest(model_id=model_id, primitives=[name], teacher_ratio=r,
                                                    tag="bench_act")
                    take_name = f"bench-act-{name}-r{r:g}".replace(".", "_")
                    results, timeline = play_and_compare(s, "r1", req, take_name)
                    row = rows[name]
                    if not results:
                        row[f"track_r{r:g}_rad"] = float("nan")
                    for t in results:
                        row[f"track_r{r:g}_rad"] = t.rmse_rad
                        row[f"track_r{r:g}_scaled"] = t.rmse_scaled
                        row[f"track_r{r:g}_steps"] = t.steps
                        rmse, shift = best_shift(s, take_name, model, timeline, t.steps)
                        row[f"track_r{r:g}_best_shift_rad"] = rmse
                        row[f"track_r{r:g}_best_shift_s"] = shift
                    row[f"upright_r{r:g}"] = bool(timeline.upright_always)
                    row[f"max_tilt_r{r:g}"] = float(timeline.max_tilt)
                    print(f"{name} r={r:g}: tracking {row[f'track_r{r:g}_rad']:.4f} rad "
                          f"({row.get(f'track_r{r:g}_best_shift_rad', float('nan')):.4f} at the best shift "
                          f"{row.get(f'track_r{r:g}_best_shift_s', float('nan')):+.2f} s), "
                          f"{'upright' if timeline.upright_always else 'FELL'} (max tilt {timeline.max_tilt:.3f})",
                          flush=True)
            play_s = time.monotonic() - t0
    wall = time.monotonic() - t_start
    data = {"model": model_id, "preset": "exp1", "iterations": iterations, "final_rmse": model.info.final_rmse,
            "generator_rate_hz": 50.0, "record_s": record_s, "train_s": train_s, "play_s": play_s, "wall_s": wall,
            "primitives": rows}
    lines = [
        "# Playing learned primitives on the robot (issue 5)",
        "",
        f"Free-standing emulator; takes recorded for real with `palro teach record NAME --choreo FILE`; "
        f"model `{model_id}` (preset exp1, {iterations} iterations = the trainer's default, "
        f"final training RMSE {model.info.final_rmse:.4f}, {train_s:.0f} s); each primitive played on its own "
        "by `palro generator` (50 Hz) through `play_and_compare` (= `palro act N --r R --compare`).",
        "Tracking RMSE: measured joint angles (recorder, resampled to the 0.1 s step) vs the teacher take, "
        "over the 20 joints, radians. Generation RMSE: the network alone (`evaluation.evaluate`), "
        "scaled units (fraction of each joint's range) and radians.",
        "",
        "Best shift (diagnostic): the tracking RMSE with the measured angles moved in time by the offset "
        "(within ±0.3 s) that fits the teacher best; play_and_compare windows a primitive by the generator's "
        "own stamp of its start, so what shift remains is the robot's lag behind its targets.",
        "",
        "| # | primitive | tracking r=0.3 (rad) | tracking r=0 (rad) | best shift r=0.3 / r=0: rad (s) "
        "| upright r=0.3 / r=0 (max tilt rad) "
        "| generation r=0.3 scaled / rad | generation r=0 scaled / rad | training RMSE |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for i, name in enumerate(model.order, 1):
        row = rows[name]
        up = " / ".join(f"{'yes' if row[f'upright_r{r:g}'] else 'NO'} ({row[f'max_tilt_r{r:g}']:.3f})" for r in RS)
        shifted = " / ".join(f"{row.get(f'track_r{r:g}_best_shift_rad', float('nan')):.4f} "
                             f"({row.get(f'track_r{r:g}_best_shift_s', float('nan')):+.2f})" for r in RS)
        lines.append(
            f"| {i} | {name} | {row['track_r0.3_rad']:.4f} | {row['track_r0_rad']:.4f} | {shifted} | {up} | "
            f"{row['gen_r0.3_scaled']:.4f} / {row['gen_r0.3_rad']:.4f} | "
            f"{row['gen_r0_scaled']:.4f} / {row['gen_r0_rad']:.4f} | {row['train_rmse_scaled']:.4f} |")
    lines += ["", f"Wall time {wall:.0f} s (recording {record_s:.0f} s, training {train_s:.0f} s, "
                  f"playing {play_s:.0f} s)."]
    write_results("act", data, "\n".join(lines))


if __name__ == "__main__":
    main()
