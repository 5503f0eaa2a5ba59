"""The load bench's clients (bench/load.py) against a real stack: five
client processes, each its own session, querying takes, models, the
coordinator's state, the robot's mode and description for a few seconds.
Every query must come back answered or refused busy, none lost, and a round
of no clients has no query at all. No speed is asserted (the machine is
shared): only that nothing is lost."""

from __future__ import annotations

import sys
import time

import pytest

from tests.conftest import ROOT
from tests.learn_helpers import start_learning_stack

sys.path.insert(0, str(ROOT / "bench"))

from load import KINDS, Clients  # noqa: E402


@pytest.mark.timeout(180)
def test_five_clients_get_every_query_answered_or_refused_busy(stack):
    start_learning_stack(stack, "sim", "recorder", "trainer", "coordinator")
    with Clients(stack.endpoint, 5, sessions=1, rate=10.0, timeout=20.0, env=stack.env) as clients:
        idle = clients.stop(clients.go(0))
        assert idle["clients"] == 0 and idle["sent"] == 0
        active = clients.go(5)
        time.sleep(4.0)
        q = clients.stop(active)
    assert q["clients"] == 5 and q["processes"] == 5 and q["hung"] == 0
    assert q["lost"] == 0 and q["errors"] == 0 and q["timeouts"] == 0, q["problems"]
    assert q["answered"] + q["busy"] == q["sent"]
    for kind in KINDS:
        assert q["kinds"][kind]["answered"] > 0, (kind, q["kinds"][kind])
