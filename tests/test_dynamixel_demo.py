"""The whole `palro demo --no-gif` on a stack whose robot is the dynamixel
backend driving the emulated chain of 20 X-series servos (OP3 id order)
through ROBOTIS' dynamixel_sdk on a pseudo-terminal: recording, training,
generation, Q-learning and acting all go through Sync Reads and Sync Writes.
A servo bus has no IMU and no renderer: the report says upright unknown and
draws no robot.png, as for the skeleton.
"""

from __future__ import annotations

import json
import time

import pytest

from palro_sim.dynamixel_chain import EmulatedChain, ServoSpec
from tests.conftest import wait_for


@pytest.mark.timeout(900)
def test_the_whole_demo_runs_on_the_dynamixel_backend_and_the_emulated_chain(stack, tmp_path):
    from palro_svc import bus

    chain = EmulatedChain([ServoSpec(id=i, return_delay_us=0) for i in range(1, 21)],
                          link=tmp_path / "ttyDXL").start()
    try:
        sim = stack.start("sim", "--backend", "dynamixel", "-O", f"port={chain.path}", "--physics-hz", "100",
                          name="sim-dxl")
        for service in ("recorder", "trainer", "generator"):
            stack.start(service)
        with bus.open_session(stack.bus_config()) as s:
            wait_for(lambda: all(any(k.endswith(f"/alive/{n}") for k in bus.alive_keys(s))
                                 for n in ("sim", "recorder", "trainer", "generator")), 90, 0.3, "the stack")
        writes = chain.stats.packets
        t0 = time.monotonic()
        out = tmp_path / "report"
        r = stack.run("demo", "--out", str(out), "--no-gif", "--iterations", "150", "--seconds-per-take", "2",
                      timeout=840)
        wall = time.monotonic() - t0
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:] + sim.log[-3000:]
        print(f"demo on the dynamixel backend: {wall:.0f} s")
        assert "no robot.png: this robot has no renderer" in r.stdout
        summary = json.loads((out / "summary.json").read_text())
        assert summary["facts"]["dance_upright"] is None
        md = (out / "summary.md").read_text()
        assert "FELL" not in md and "upright unknown" in md
        # The robot followed the played primitives through the servos (tracking RMSE, rad): within 0.35 rad
        # (20°) — the emulated XM430s lag (τ 0.05 s) and their velocity limit (4.8 rad/s) is below the URDF's 6.
        tracked = [row.get("track_r0") for row in summary["rows"]]
        print("tracking RMSE at r = 0 (rad):", tracked)
        assert len(tracked) == 4 and all(t is not None and t < 0.35 for t in tracked), summary["rows"]
        assert chain.stats.packets - writes > 10_000  # the demo drove the bus, not a stand-in
        assert "not answering" not in sim.log and "went away" not in sim.log, sim.log[-3000:]
        assert sim.proc.poll() is None
    finally:
        chain.close()
