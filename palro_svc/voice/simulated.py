"""The simulated instructor of Experiment II, by voice: it speaks each
instruction and its good/bad into the listener's spool directory (`palro
listen --watch DIR`), synthesised with espeak-ng, so the whole loop runs by
voice with nobody there. What it means by each instruction is
coordinator/instructions.py's INTENDED; the learner is there too.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

# The simulated instructor's praise and blame. The single words "good" and
# "bad" are the weakest phrases of the recogniser on synthetic speech
# (docs/voice.md); these longer synonyms are configured in the listener.
SIM_GOOD = "yes that is good"
SIM_BAD = "no that is bad"
LISTENER_SYNONYMS = [f"{SIM_GOOD}=good", f"{SIM_BAD}=bad"]


class SimulatedInstructor:
    """Speaks instructions and judgements into the listener's spool directory."""

    def __init__(self, spool: Path, instructions: list[str], intended: dict[str, str], seed: int = 0,
                 voice=None):
        from palro_svc.voice.synth import Voice

        self.spool = Path(spool)
        self.spool.mkdir(parents=True, exist_ok=True)
        self.instructions = list(instructions)
        self.intended = intended
        self.rng = np.random.default_rng(seed)
        self.voice = voice or Voice("en-us", 120, 50)
        self.n = 0
        self.cache: dict[str, np.ndarray] = {}

    def say(self, text: str) -> None:
        from palro_svc.voice.audio import write_wav
        from palro_svc.voice.synth import pad, speak

        if text not in self.cache:
            self.cache[text] = pad(speak(text, self.voice), 0.3, 0.5)
        self.n += 1
        tmp = self.spool / f".{self.n:06d}.part"
        write_wav(tmp, self.cache[text])
        os.replace(tmp, self.spool / f"{self.n:06d}.wav")

    def next_instruction(self) -> str:
        return self.instructions[int(self.rng.integers(len(self.instructions)))]

    def ask(self) -> str:
        """Say an instruction; returns what was asked."""
        said = self.next_instruction()
        self.say(said)
        return said

    def judge(self, instruction: str, primitive: str) -> bool:
        return self.intended.get(instruction) == primitive

    def answer(self, instruction: str, primitive: str) -> bool:
        """Say good or bad for `primitive` played after `instruction`; returns the judgement."""
        ok = self.judge(instruction, primitive)
        self.say(SIM_GOOD if ok else SIM_BAD)
        return ok
