"""The bus layer over a real router: typed queries, publications, refusals."""

import threading
import time

import pytest

from palro.v1 import common_pb2, robot_pb2
from palro_svc import bus
from palro_svc.errors import BadRequest, BusError, NotFound, RemoteError


def test_config_defaults_to_client_of_the_local_router_with_multicast_off():
    cfg = bus.BusConfig()
    conf = cfg.zenoh_config()
    import json

    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == [bus.DEFAULT_ROUTER]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


def test_config_rejects_bad_endpoint_mode_and_missing_file(tmp_path):
    with pytest.raises(BadRequest, match="bad endpoint"):
        bus.BusConfig(connect=["localhost:7447"]).zenoh_config()
    with pytest.raises(BadRequest, match="unknown mode"):
        bus.BusConfig(mode="server").zenoh_config()
    with pytest.raises(BadRequest, match="not found"):
        bus.BusConfig(config_file=tmp_path / "none.json5").zenoh_config()


def test_config_file_is_zenohs_own_format_and_flags_override_it(tmp_path):
    import json

    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:9"] }, '
                 'scouting: { multicast: { enabled: false } } }')
    conf = bus.BusConfig(config_file=f).zenoh_config()
    assert json.loads(conf.get_json("mode")) == "peer"
    conf = bus.BusConfig(config_file=f, mode="client", connect=["tcp/127.0.0.1:10"]).zenoh_config()
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:10"]


def test_env_gives_defaults(monkeypatch):
    monkeypatch.setenv("PALRO_CONNECT", "tcp/127.0.0.1:1234,tcp/127.0.0.1:1235")
    monkeypatch.setenv("PALRO_ROBOT", "r7")
    cfg = bus.BusConfig.from_env()
    assert cfg.connect == ["tcp/127.0.0.1:1234", "tcp/127.0.0.1:1235"]
    assert cfg.robot == "r7"
    assert bus.BusConfig.from_env(robot="r9").robot == "r9"


@pytest.mark.timeout(30)
def test_client_without_router_fails_fast_with_one_line():
    from tests.conftest import free_port

    t0 = time.monotonic()
    with pytest.raises(BusError, match="cannot join the bus"):
        with bus.open_session(bus.BusConfig(connect=[f"tcp/127.0.0.1:{free_port()}"])):
            pass
    assert time.monotonic() - t0 < 10


@pytest.mark.timeout(60)
def test_typed_query_reply_error_and_refusal(stack):
    refusals = bus.Refusals(__import__("logging").getLogger("test"))

    def handler(req: robot_pb2.ModeRequest) -> robot_pb2.ModeReply:
        if req.mode == robot_pb2.MODE_TEACH:
            raise NotFound("no such thing")
        return robot_pb2.ModeReply(mode=req.mode, previous=robot_pb2.MODE_HOLD)

    with bus.open_session(stack.bus_config()) as a, bus.open_session(stack.bus_config()) as b:
        q = bus.serve(a, "test/q", robot_pb2.ModeRequest, handler, refusals)
        time.sleep(0.3)
        rep = bus.call(b, "test/q", robot_pb2.ModeRequest(mode=robot_pb2.MODE_FOLLOW), robot_pb2.ModeReply)
        assert rep.mode == robot_pb2.MODE_FOLLOW and rep.previous == robot_pb2.MODE_HOLD
        with pytest.raises(RemoteError) as e:
            bus.call(b, "test/q", robot_pb2.ModeRequest(mode=robot_pb2.MODE_TEACH), robot_pb2.ModeReply)
        assert e.value.code == "not_found" and "no such thing" in str(e.value)
        # A payload that is not a ModeRequest: refused with bad_request, counted.
        replies = list(b.get("test/q", payload=b"\xff\xff\xff", timeout=5))
        assert len(replies) == 1 and replies[0].err is not None
        err = bus.decode(replies[0].err.payload, common_pb2.Error)
        assert err.code == "bad_request"
        assert refusals.total == 1
        # ... and the queryable still serves.
        assert bus.call(b, "test/q", robot_pb2.ModeRequest(mode=1), robot_pb2.ModeReply).mode == 1
        with pytest.raises(BusError, match="no answer"):
            bus.call(b, "test/nobody", None, robot_pb2.ModeReply, timeout=0.5)
        q.undeclare()


@pytest.mark.timeout(60)
def test_publication_carries_protobuf_encoding_and_bad_samples_are_counted(stack):
    got = []
    encodings = []
    refusals = bus.Refusals(__import__("logging").getLogger("test"))
    with bus.open_session(stack.bus_config()) as a, bus.open_session(stack.bus_config()) as b:
        raw = a.declare_subscriber("test/s", lambda s: encodings.append(str(s.encoding)))
        sub = bus.subscribe(a, "test/s", robot_pb2.JointState, got.append, refusals)
        time.sleep(0.3)
        pub = bus.publisher(b, "test/s", robot_pb2.JointState)
        pub.put(robot_pb2.JointState(seq=7, position=[0.5]))
        b.put("test/s", b"\x0a\xff")  # truncated field: undecodable
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and (not got or refusals.total < 1):
            time.sleep(0.05)
        assert got and got[0].seq == 7 and list(got[0].position) == [0.5]
        assert refusals.total == 1
        assert "application/protobuf" in encodings[0] and "palro.v1.JointState" in encodings[0]
        with pytest.raises(TypeError):
            pub.put(robot_pb2.JointTarget())
        sub.undeclare()
        raw.undeclare()


def test_latest_keeps_only_the_newest():
    latest = bus.Latest()
    assert latest.take() is None
    for i in range(5):
        latest.offer(i)
    assert latest.take() == 4
    assert latest.take() is None
    threading.Timer(0.1, latest.offer, args=(9,)).start()
    assert latest.wait(2.0) == 9
    assert latest.wait(0.05) is None
