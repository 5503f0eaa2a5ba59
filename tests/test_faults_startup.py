"""Services started before their router wait for it, saying so, and join
once it starts (a compose file or a script easily starts them in any order);
stopped while waiting, they end at once.
"""

from __future__ import annotations

import time

import pytest

from palro.v1 import common_pb2, recorder_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from tests.conftest import Stack, wait_for, wait_port

KEYS = RobotKeys("r1")


@pytest.fixture
def no_router(tmp_path):
    """A private bus whose router is not running (yet)."""
    stack = Stack(tmp_path)
    try:
        stack.router.stop()
        yield stack
    finally:
        stack.close()


def waiting(svc) -> bool:
    return "waiting for the router at" in svc.log


@pytest.mark.timeout(120)
def test_services_started_before_the_router_join_once_it_starts(no_router):
    stack = no_router
    sim = stack.start("sim", "--fixed-base")
    recorder = stack.start("recorder")
    wait_for(lambda: waiting(sim) and waiting(recorder), 30, 0.2, "both saying they wait for the router")
    assert stack.endpoint in sim.log, sim.log
    time.sleep(2.0)  # a few retries: still waiting, not gone
    assert sim.proc.poll() is None and recorder.proc.poll() is None, sim.log + recorder.log

    t0 = time.monotonic()
    stack.start("router", "--listen", stack.endpoint, name="router-late")
    wait_port(stack.port)
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: {"sim", "recorder"} <= {k.rsplit("/", 1)[-1] for k in bus.alive_keys(s)}, 60, 0.2,
                 "sim and recorder alive")
        joined = time.monotonic() - t0
        print(f"joined {joined:.1f} s after the router started")
        # They work: the recorder hears the robot's states.
        st = bus.call(s, KEYS.recorder_start, recorder_pb2.StartRecording(name="late"), recorder_pb2.RecorderStatus,
                      10)
        assert st.recording
        time.sleep(0.5)
        done = bus.call(s, KEYS.recorder_stop, recorder_pb2.StopRecording(), recorder_pb2.RecorderStatus, 15)
        assert done.last.samples > 20
        assert bus.call(s, KEYS.recorder_status, common_pb2.Empty(), recorder_pb2.RecorderStatus, 10).last.name == \
            "late"
    assert joined < 15, joined
    for svc in (sim, recorder):
        assert "Traceback" not in svc.log, svc.log


@pytest.mark.timeout(60)
def test_a_service_waiting_for_the_router_stops_at_once(no_router):
    svc = no_router.start("recorder")
    wait_for(lambda: waiting(svc), 30, 0.2, "the recorder saying it waits")
    t0 = time.monotonic()
    code = svc.stop()
    took = time.monotonic() - t0
    print(f"stopped while waiting in {took:.2f} s, code {code}")
    assert took < 3.0 and code == 0, (took, code, svc.log)
    assert "Traceback" not in svc.log, svc.log
