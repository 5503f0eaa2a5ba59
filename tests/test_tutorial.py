"""The tutorial is executed: docs/tutorial.md's ```sh blocks, in order, on a
private stack, so that the page and this test are the same text.

Every ```sh block is run unless the line after it is a `<!-- not run: why -->`
comment. A command ending in `&` is started in the background, as a person's
shell would, and is waited for until its services are alive on the bus; the
others must exit 0. Two things differ from a person's terminal, and only
these: `palro up` gets this test's free port (every other command reaches it
through PALRO_CONNECT, multicast off), and `palro sim` runs without `--gui`,
since no display is here. The person's hand, which moves the arm in the
emulator's window while `palro teach record` runs, is this test publishing on
the emulator's teach/guide key. The simulated instructor answers where a
person says good and bad; the tutorial says so.
"""

from __future__ import annotations

import math
import re
import shlex
import subprocess
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from palro.v1 import robot_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from palro_svc.jobs.stack import TOKEN_OF
from palro_svc.robot.model import JOINT_NAMES
from tests.conftest import PALRO, ROOT, free_port, spawn, stack_env, stop_processes, wait_for, wait_port

TUTORIAL = ROOT / "docs" / "tutorial.md"


def tutorial_commands(text: str) -> list[list[str]]:
    """The argv of every command of the run blocks, in order (a trailing "&"
    kept as the last word)."""
    commands, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        if lines[i].strip() != "```sh":
            i += 1
            continue
        end = lines.index("```", i + 1)
        after = next((ln for ln in lines[end + 1:] if ln.strip()), "")
        if not after.startswith("<!-- not run"):
            for ln in lines[i + 1:end]:
                words = shlex.split(ln, comments=True)
                if words:
                    commands.append(words)
        i = end + 1
    return commands


def test_the_tutorials_run_blocks_are_found_and_the_person_only_blocks_are_not():
    cmds = tutorial_commands(TUTORIAL.read_text())
    assert cmds[0][:2] == ["palro", "up"] and cmds[0][-1] == "&", cmds[0]
    assert all(c[0] == "palro" for c in cmds), [c for c in cmds if c[0] != "palro"]
    flat = [" ".join(c) for c in cmds]
    assert not any("reward --keys" in c or c.startswith("make") or c.startswith("kill") for c in flat), flat
    for step in ("teach record wave", "train", "act", "recognize wave", "compose learn", "compose play", "view"):
        assert any(step in c for c in flat), step


class Hand:
    """The demonstrator's hand: waves the left arm through the emulator's
    teach/guide key while a take is taught."""

    def __init__(self, session):
        from palro_svc.robot.client import RobotClient

        self.robot = RobotClient(session, "r1", "tutorial-hand")
        self.guide = bus.publisher(session, RobotKeys("r1").teach_guide, robot_pb2.JointTarget, bus.CONTROL)

    def teach(self, proc: subprocess.Popen) -> None:
        wait_for(lambda: self.robot.mode() == "teach", 30, 0.1, "teach mode")
        start = np.array(self.robot.wait_state().position)
        proc.stdin.write(b"r")  # the tutorial's "press r"
        proc.stdin.flush()
        j = JOINT_NAMES.index("l_shoulder_pitch")
        t0 = time.monotonic()
        while proc.poll() is None and time.monotonic() - t0 < 30:
            pose = start.copy()
            pose[j] = -1.2 + 0.8 * math.sin(2 * math.pi * 0.5 * (time.monotonic() - t0))
            self.guide.put(robot_pb2.JointTarget(position=pose.tolist(), source="hand"))
            time.sleep(0.02)

    def close(self) -> None:
        self.guide.undeclare()
        self.robot.close()


def services_of(argv: list[str]) -> list[str]:
    """The liveliness tokens a background command brings up."""
    if argv[1] == "up":
        i = argv.index("--services") if "--services" in argv else -1
        return argv[i + 1].split(",") if i >= 0 else ["sim", "recorder", "trainer", "generator"]
    return [TOKEN_OF.get(argv[1], argv[1])]


@pytest.mark.timeout(900)
def test_the_tutorial_runs_as_written_on_a_private_stack(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    env = stack_env(endpoint)
    env["PALRO_DATA"] = str(tmp_path / "data")
    # The view's ports are free ones here; a person gets 9090 and 9876.
    web = free_port()
    env.update(PALRO_VIEW_PORT=str(web), PALRO_VIEW_GRPC_PORT=str(free_port()), PALRO_VIEW_HOST="127.0.0.1")
    for k in ("PALRO_ROBOT", "PALRO_MULTICAST"):
        env.pop(k, None)
    work = tmp_path / "work"  # the person's working directory: figs/ lands here
    work.mkdir()
    background: list[tuple[str, subprocess.Popen]] = []
    outputs: dict[str, str] = {}
    timings: list[tuple[str, float]] = []
    session_cm = session = hand = None
    try:
        for argv in tutorial_commands(TUTORIAL.read_text()):
            line = " ".join(argv)
            t0 = time.monotonic()
            words = [w for w in argv[1:] if w not in ("&", "--gui")]
            if argv[-1] == "&":
                if words[0] == "up":
                    words += ["--port", str(port)]
                log = tmp_path / f"bg-{len(background)}-{words[0]}.log"
                proc = spawn(words, env, log, cwd=work)
                background.append((line, proc))
                if words[0] == "up":
                    wait_port(port, 60)
                    session_cm = bus.open_session(bus.BusConfig(mode="client", connect=[endpoint]))
                    session = session_cm.__enter__()
                missing = services_of(argv)
                def alive():
                    assert proc.poll() is None, f"{line} exited {proc.returncode}:\n{log.read_text()}"
                    keys = bus.alive_keys(session, timeout=0.5)
                    return all(any(k.endswith(f"/alive/{s}") for k in keys) for s in missing)
                wait_for(alive, 120, 0.2, f"{line}: {missing} alive")
                if words[0] == "view":
                    url = wait_for(lambda: re.search(r"http://\S+", log.read_text()), 60, 0.2, "the view's address")
                    with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as page:
                        assert page.status == 200
                    outputs["view"] = url.group(0)
            elif words[:2] == ["teach", "record"] and "--choreo" not in words:
                hand = hand or Hand(session)
                proc = subprocess.Popen(PALRO + words, env=env, cwd=work, stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
                try:
                    hand.teach(proc)
                    out, err = proc.communicate(timeout=30)
                finally:
                    if proc.poll() is None:
                        proc.kill()
                        proc.wait(5)
                assert proc.returncode == 0, f"{line}:\n{err.decode()}"
                outputs[line] = out.decode()
            else:
                r = subprocess.run(PALRO + words, env=env, cwd=work, capture_output=True, text=True, timeout=300)
                assert r.returncode == 0, f"{line} exited {r.returncode}:\n{r.stdout}\n{r.stderr}"
                outputs[line] = r.stdout
            timings.append((line, time.monotonic() - t0))
        for line, proc in background:
            assert proc.poll() is None, f"{line} died during the tutorial (exit {proc.returncode})"
    finally:
        if hand is not None:
            hand.close()
        if session_cm is not None:
            session_cm.__exit__(None, None, None)
        stop_processes([(line, proc) for line, proc in background], 10)
        print("\n".join(f"{s:6.1f} s  {line}" for line, s in timings))

    # What the tutorial promises the reader, beyond every command succeeding.
    taught = next(out for line, out in outputs.items() if line.startswith("palro teach record wave"))
    assert "saved wave" in taught, taught
    assert re.search(r"\bwave\b", outputs["palro recognize wave"]), outputs["palro recognize wave"]
    assert sorted(p.suffix for p in (work / "figs").iterdir()).count(".png") >= 2
    assert outputs["view"].startswith("http://")
