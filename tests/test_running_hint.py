"""When nobody answers, the message says how to start who should: the hint
comes from the service registry through `bus.call(..., service=NAME)`, never retyped."""

from __future__ import annotations

import pytest

from palro.v1 import common_pb2
from palro_svc import bus
from palro_svc.errors import BusError
from palro_svc.robot.client import RobotClient


@pytest.mark.timeout(60)
def test_a_silent_service_is_named_with_the_command_that_starts_it(stack):
    with bus.open_session(stack.bus_config()) as session:
        with pytest.raises(BusError, match=r"^the listener does not answer on palro/x within 0.3s: "
                                           r"is `palro listen` running\?$"):
            bus.call(session, "palro/x", common_pb2.Empty(), common_pb2.Empty, 0.3, service="listener")
        with pytest.raises(BusError, match=r"^no answer on palro/x within 0.3s: is the service running\?$"):
            bus.call(session, "palro/x", common_pb2.Empty(), common_pb2.Empty, 0.3)
        # A client names its service.
        with pytest.raises(BusError, match=r"the sim does not answer on palro/r9/description .*`palro sim`"):
            RobotClient(session, "r9").model(timeout=0.3)
