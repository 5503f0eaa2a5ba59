"""Shared by the learn/act tests: takes put into a recorder without waiting
for a real-time recording (the recorder's own tests cover recording)."""

from __future__ import annotations


import numpy as np

from palro_svc import bus
from palro_svc.robot.model import JOINT_NAMES
from tests.conftest import ROOT, wait_for


def put_choreo_takes(stack, names: list[str], seconds: float = 0.0, rate_hz: float = 100.0) -> None:
    """Sample shipped choreographies at `rate_hz` and store them as takes."""
    from palro_svc.recorder import choreo
    from palro_svc.recorder.client import TakesClient
    from palro_sim.humanoid import load_model

    model = load_model()
    with bus.open_session(stack.bus_config()) as s:
        client = TakesClient(s, "r1")
        for name in names:
            ch = choreo.load(ROOT / "choreo" / f"{name}.toml", home=model.home)
            duration = min(ch.duration, seconds) if seconds else ch.duration
            t = np.arange(0.0, duration, 1.0 / rate_hz)
            client.put_arrays(name, t, ch.sample_times(t), JOINT_NAMES, overwrite=True)


def start_learning_stack(stack, *commands: str) -> None:
    """Start services ("generator --rate 100") and wait until each is alive."""
    services = []
    for command in commands:
        args = command.split()
        stack.start(*args)
        services.append(args[0])
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: all(any(k.endswith(f"/alive/{svc}") for k in bus.alive_keys(s)) for svc in services),
                 60, 0.2, f"{services} alive")


def train(stack, takes, *extra, iterations: int = 200):
    r = stack.run("train", *takes, "--iterations", str(iterations), *extra, timeout=240)
    assert r.returncode == 0, r.stdout + r.stderr
    model_id = r.stdout.split("model ")[1].split(":")[0].split()[0]  # "model ID (NAME):"
    return model_id
