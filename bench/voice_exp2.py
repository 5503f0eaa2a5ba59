"""Experiment II by voice, 10 runs: trials until every instruction is answered right.

A listener (`palro listen --watch`) on a private router; the simulated
instructor speaks the instructions and its good/bad into the listener's
spool; the learner gets them from the bus. The tried primitive is not
played on the robot here (`play=False`) so that 10 runs take a minute; the
test tests/test_voice_exp2.py runs the loop with the robot playing.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import Stack  # noqa: E402
from palro_svc import bus  # noqa: E402
from palro_svc.bus.keys import RobotKeys  # noqa: E402
from palro_svc.coordinator.qlearning import QConfig  # noqa: E402
from palro_svc.coordinator import instructions as instruct  # noqa: E402
from palro_svc.voice.simulated import LISTENER_SYNONYMS, SimulatedInstructor  # noqa: E402


def run(runs: int = 10, max_trials: int = 60) -> dict:
    spool = Path(tempfile.mkdtemp(prefix="palro-exp2-"))
    stack = Stack()
    actions = [instruct.INTENDED[i] for i in instruct.INSTRUCTIONS]
    per_run, final_right, said, heard_instr = [], [], 0, 0
    t0 = time.time()
    try:
        syn = [a for s in LISTENER_SYNONYMS for a in ("--synonym", s)]
        stack.start("listen", "--watch", str(spool), *syn)
        with bus.open_session(stack.bus_config()) as s:
            deadline = time.monotonic() + 30
            while not bus.alive_keys(s, RobotKeys("r1").alive("listener")) and time.monotonic() < deadline:
                time.sleep(0.1)
            for r in range(runs):
                # Actions in a different order each run: the mapping is learned, not given.
                order = list(np.random.default_rng(100 + r).permutation(actions))
                cfg = instruct.InstructConfig(bus=stack.bus_config(), actions=order, q=QConfig(seed=r),
                                              trials=max_trials, play=False, reward_timeout_s=10.0)
                sim = SimulatedInstructor(spool, instruct.INSTRUCTIONS, instruct.INTENDED, seed=r)
                q, hist = instruct.learn(s, cfg, threading.Event(), sim)
                said += sim.n
                learned_at = next((i + 1 for i, h in enumerate(hist) if h.greedy_right), None)
                per_run.append(learned_at)
                mapping = instruct.greedy_mapping(q, order, instruct.INSTRUCTIONS)
                final_right.append(sum(sim.judge(k, v) for k, v in mapping.items()) / len(mapping))
                heard_instr += len(hist)
        ok = [x for x in per_run if x is not None]
        return {"runs": runs, "trials_to_all_right": per_run,
                "mean": float(np.mean(ok)) if ok else None, "max": max(ok) if ok else None,
                "after_learning_right": final_right, "wav_files_spoken": said, "seconds": time.time() - t0,
                "summary": (f"{runs} runs, simulated instructor by voice through `palro listen --watch`: "
                            f"trials until the greedy mapping answers all 3 instructions right: {per_run} "
                            f"(mean {np.mean(ok):.1f}, max {max(ok)}); after learning "
                            f"{100 * np.mean(final_right):.0f} % right. The instructor spoke {said} clips "
                            f"(repeats included: a clip the listener rejects is said again).")
                if ok else "no run learned"}
    finally:
        stack.close()
        shutil.rmtree(spool, ignore_errors=True)


if __name__ == "__main__":
    print(run())
