"""`palro demo --voice`: Experiment II by voice, on the demo's stack (section 3.2, Table 3).

The three shipped Experiment II behaviours (shake a hand, raise both hands,
a handclap; 8 joints) are recorded on the robot and trained with the Table 3
preset; the listener runs as its own process on a spool folder; the simulated
instructor speaks each instruction and its good/bad into that folder
(espeak-ng), so the whole loop runs by voice with nobody there; Q-learning
(palro_svc/coordinator/instructions.py, Table 2) maps instruction → primitive while
every tried behaviour is played on the robot. Afterwards each instruction is
asked once more and answered with the learned mapping.

It is an option and not part of the default demo because it adds about two
minutes: the default demo must stay within five. A stage like
jobs/compose_stage.py (`run_stage(run)`, jobs/demo_run.py).
"""

from __future__ import annotations

import threading
import time

from palro_svc import bus
from palro_svc.jobs.demo_run import DemoRun
from palro_svc.recorder import choreo
from palro_svc.store_io import atomic_write_text

INSTRUCTION_TRIALS = 40  # a bound; learning stops once every instruction is answered right


def run_stage(run: DemoRun) -> dict:
    """Returns the facts of the stage (also `run.report.facts["voice"]` and voice.md)."""
    from palro_svc.coordinator import instructions as instruct
    from palro_svc.coordinator.qlearning import QConfig
    from palro_svc.voice.simulated import LISTENER_SYNONYMS, SimulatedInstructor

    session, stack, config, report, out = run.session, run.stack, run.config, run.report, run.out
    t0 = time.monotonic()
    names = [p.stem for p in choreo.shipped("exp2_*.toml")]
    takes = run.record(names, config.seconds_per_take)
    job = run.train(takes, "exp2", config.voice_iterations)
    spool = out / "logs" / "voice-spool"
    syn = [a for s in LISTENER_SYNONYMS for a in ("--synonym", s)]
    stack.start("listen", "--robot", config.robot, "--watch", str(spool), *syn, name="listener")
    stack.wait_alive(session, ["listener"])
    report.say("listener up: the simulated instructor speaks into its spool folder")
    cfg = instruct.InstructConfig(bus=bus.BusConfig(robot=config.robot), actions=list(takes), model_id=job.model_id,
                                  q=QConfig(seed=config.seed), trials=INSTRUCTION_TRIALS,
                                  table=out / "instruct_table.json")
    speaker = SimulatedInstructor(spool, cfg.instructions, instruct.INTENDED, seed=config.seed)
    q, history = instruct.learn(session, cfg, threading.Event(), speaker)
    mapping = instruct.greedy_mapping(q, cfg.actions, cfg.instructions)
    right = {ins: instruct.INTENDED[ins] == prim for ins, prim in mapping.items()}
    first_right = next((i + 1 for i, h in enumerate(history) if h.greedy_right), None)
    facts = {"model": job.model_id, "trials": len(history), "first_all_right": first_right,
             "mapping": mapping, "all_right": all(right.values()), "stage_s": time.monotonic() - t0,
             "bad_rewards": sum(1 for h in history if h.reward is not None and h.reward < 0),
             "missed_rewards": sum(1 for h in history if h.reward is None)}
    report.say(f"Experiment II by voice: every instruction answered right from trial {first_right} "
               f"of {len(history)} ({facts['stage_s']:.0f} s)" if facts["all_right"] else
               f"Experiment II by voice: NOT learned in {len(history)} trials")
    lines = [
        "# Experiment II by voice",
        "",
        f"Model `{job.model_id}` (preset exp2, Table 3) on the three Experiment II takes; the simulated "
        "instructor spoke every instruction and every good/bad (espeak-ng → the listener's spool → the bus); "
        f"Q-learning with Table 2. Trials: {len(history)}; every instruction right from trial {first_right}; "
        f"bad rewards {facts['bad_rewards']}, judgements the listener missed {facts['missed_rewards']}; "
        f"{facts['stage_s']:.0f} s.",
        "",
        "| instruction | learned behaviour | right |",
        "|---|---|---|",
        *(f"| {ins} | {prim} | {'yes' if right[ins] else 'NO'} |" for ins, prim in mapping.items()),
    ]
    atomic_write_text(out / "voice.md", "\n".join(lines) + "\n")
    report.facts["voice"] = facts
    return facts
