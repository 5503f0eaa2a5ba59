"""The secure profile: mutual TLS and default-deny access control, for real.

A `palro secure init` folder, a router started with its router.json5, and
each service as a separate process with its own role's certificate. Every
refused attempt is tried for real and checked where it would have landed:
the robot did not move, the mode did not change, no reward arrived, the take
is still there.
"""

from __future__ import annotations

import json
import os
import subprocess
import time

import numpy as np
import pytest
import zenoh

from palro.v1 import coordinator_pb2, generator_pb2, recorder_pb2, robot_pb2, trainer_pb2
from palro_svc import bus
from palro_svc.bus import secure
from palro_svc.bus.keys import TRAINER_TRAIN, RobotKeys
from palro_svc.errors import BusError
from palro_svc.recorder.client import TakesClient
from palro_svc.robot.client import RobotClient
from tests.conftest import PALRO, ROOT, Service, free_port, wait_for, wait_port
from tests.learn_helpers import put_choreo_takes, start_learning_stack, train

KEYS = RobotKeys("r1")
TAKE = "exp1_d_raise_left_hand_pose"


class SecureStack:
    """Like conftest's Stack, but every process joins with a role's config."""

    def __init__(self, tmp, robots=("r1",)):
        self.tmp = tmp
        self.port = free_port()
        self.profile = secure.init(tmp / "secure", robots=list(robots), port=self.port)
        self.endpoint = f"tls/127.0.0.1:{self.port}"
        self.env = dict(os.environ, PALRO_DATA=str(tmp / "data"), PYTHONUNBUFFERED="1")
        for k in ("PALRO_CONNECT", "PALRO_MODE", "PALRO_LISTEN", "PALRO_ZENOH_CONFIG", "PALRO_ROBOT",
                  "PALRO_MULTICAST"):
            self.env.pop(k, None)
        self.services: list[Service] = []
        self.router = self.start("router", role="router")
        wait_port(self.port)

    def config(self, role: str, robot: str = "r1"):
        bound = role in secure.ROLES and secure.ROLES[role].robot_bound
        return secure.config_path(self.profile.dir, role, robot if bound else None)

    def role_env(self, role: str, robot: str = "r1") -> dict:
        return dict(self.env, PALRO_ZENOH_CONFIG=str(self.config(role, robot)))

    def start(self, *args: str, role: str | None = None, robot: str = "r1") -> Service:
        role = role or args[0]
        svc = Service([*args, "--robot", robot] if role != "router" else list(args), self.role_env(role, robot),
                      self.tmp / f"{role}-{robot}-{len(self.services)}.log")
        self.services.append(svc)
        return svc

    def run(self, *args: str, role: str = "operator", env: dict | None = None, timeout: float = 60.0):
        return subprocess.run(PALRO + list(args), env=env or self.role_env(role), cwd=ROOT, capture_output=True,
                              text=True, timeout=timeout)

    def bus_config(self, role: str = "operator", robot: str = "r1") -> bus.BusConfig:
        return bus.BusConfig(config_file=self.config(role, robot), robot=robot)

    def close(self) -> None:
        for svc in reversed(self.services):
            svc.stop()


@pytest.fixture(scope="module")
def sstack(tmp_path_factory):
    """A secure stack with a take and a trained model, for the module."""
    stack = SecureStack(tmp_path_factory.mktemp("secure"))
    try:
        start_learning_stack(stack, "sim --fixed-base", "recorder", "trainer", "generator")
        put_choreo_takes(stack, [TAKE], seconds=3.0)
        stack.model = train(stack, [TAKE], iterations=150)
        yield stack
    finally:
        stack.close()


# ---------------------------------------------------------------------------
# The policy itself (no processes)
# ---------------------------------------------------------------------------


def _may(acl: dict, subject: str, message: str, flow: str, key: str) -> bool:
    rule_ids = {r for p in acl["policies"] if subject in p["subjects"] for r in p["rules"]}
    for rule in acl["rules"]:
        if rule["id"] in rule_ids and message in rule["messages"] and flow in rule["flows"]:
            if any(zenoh.KeyExpr(ke).includes(zenoh.KeyExpr(key)) for ke in rule["key_exprs"]):
                return True
    return False


def _senders(acl: dict, key: str) -> set[str]:
    return {s["id"] for s in acl["subjects"] if _may(acl, s["id"], "put", "ingress", key)}


def test_the_policy_lets_only_the_named_roles_move_reward_or_change():
    acl = secure.access_control(["r1", "r2"])
    assert acl["enabled"] and acl["default_permission"] == "deny"
    # Joint targets: the generator, the CLI (operator) and the choreography player.
    assert _senders(acl, KEYS.target) == {"operator", "router", "generator.r1", "choreo.r1"}
    # Rewards: the listener, the key reward and the instructor.
    assert _senders(acl, KEYS.reward) == {"operator", "router", "listener.r1", "keys.r1", "instructor.r1"}
    # Instructions heard by voice: the listener.
    assert _senders(acl, f"{KEYS.prefix}/voice/instruction") == {"operator", "router", "listener.r1"}
    # Each robot's services only on their own robot's keys.
    assert not _may(acl, "generator.r2", "put", "ingress", KEYS.target)
    assert not _may(acl, "sim.r2", "declare_subscriber", "ingress", KEYS.target)
    # The viewer reads and changes nothing.
    for key in (KEYS.state, KEYS.status, KEYS.recorder_progress, KEYS.generator("status")):
        assert _may(acl, "viewer", "declare_subscriber", "ingress", key), key
    for key in (KEYS.description, KEYS.mode_get, KEYS.takes("list"), KEYS.recorder_status):
        assert _may(acl, "viewer", "query", "ingress", key), key
    for key in (KEYS.mode_set, KEYS.takes("delete"), KEYS.takes("rename"), KEYS.takes("put"),
                KEYS.recorder_start, KEYS.recorder_stop, KEYS.generator("play"), KEYS.generator("stop"),
                TRAINER_TRAIN, KEYS.coordinator("learn"), KEYS.coordinator("play")):
        assert not _may(acl, "viewer", "query", "ingress", key), key
    viewer_rules = {r for p in acl["policies"] if p["subjects"] == ["viewer"] for r in p["rules"]}
    for rule in acl["rules"]:
        if rule["id"] in viewer_rules and "ingress" in rule["flows"]:
            assert not {"put", "delete", "declare_queryable", "reply"} & set(rule["messages"]), rule
    # Each queryable of the contract has exactly the service that serves it.
    for key, server in ((KEYS.mode_set, "sim.r1"), (KEYS.takes("delete"), "recorder.r1"),
                        (TRAINER_TRAIN, "trainer"), (KEYS.generator("play"), "generator.r1"),
                        (KEYS.coordinator("learn"), "coordinator.r1")):
        servers = {s["id"] for s in acl["subjects"] if _may(acl, s["id"], "declare_queryable", "ingress", key)}
        assert servers == {"operator", "router", server}, (key, servers)


# ---------------------------------------------------------------------------
# Joining
# ---------------------------------------------------------------------------


def _one_line_error(r) -> str:
    assert r.returncode == 1, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


@pytest.mark.timeout(120)
def test_a_client_without_a_certificate_cannot_join(sstack, tmp_path):
    plain = dict(sstack.env)
    # TLS to the router, but no certificate of its CA.
    line = _one_line_error(sstack.run("status", "--once", "--connect", sstack.endpoint, env=plain))
    assert "authentication failed" in line and "palro router` running" not in line, line
    # Plain TCP to the TLS port.
    line = _one_line_error(sstack.run("status", "--once", "--connect", f"tcp/127.0.0.1:{sstack.port}", env=plain))
    assert "authentication failed" in line and "requires TLS" in line, line
    # A certificate of another CA (another `palro secure init`).
    other = secure.init(tmp_path / "other", port=sstack.port)
    line = _one_line_error(sstack.run("status", "--once", env=dict(plain, PALRO_ZENOH_CONFIG=str(
        other.config("operator")))))
    assert "authentication failed" in line, line
    # The router's CA but no client certificate: mutual TLS refuses it.
    own = secure.load_own_config(sstack.config("viewer"))
    tls = own["transport"]["link"]["tls"]
    for k in ("connect_private_key_base64", "connect_certificate_base64"):
        del tls[k]
    nocert = tmp_path / "nocert.json5"
    nocert.write_text(json.dumps(own))
    with pytest.raises(BusError, match="authentication failed.*requires a client certificate"):
        with bus.open_session(bus.BusConfig(config_file=nocert)):
            pass
    # Nothing listening is not an authentication failure.
    line = _one_line_error(sstack.run("status", "--once", "--connect", f"tls/127.0.0.1:{free_port()}", env=plain))
    assert "authentication failed" not in line and "palro router` running" in line, line


# ---------------------------------------------------------------------------
# The viewer
# ---------------------------------------------------------------------------


@pytest.mark.timeout(180)
def test_a_viewer_watches_but_cannot_move_change_reward_or_delete(sstack):
    with bus.open_session(sstack.bus_config("operator")) as op_s, RobotClient(op_s, "r1", "test") as op, \
            bus.open_session(sstack.bus_config("viewer")) as vw_s, RobotClient(vw_s, "r1", "viewer") as vw:
        # Watching works: states, status, the description, the mode, the takes.
        assert vw.wait_state(5).position
        statuses, sub = bus.subscribe_latest(vw_s, KEYS.status, robot_pb2.RobotStatus)
        assert statuses.wait(3) is not None
        model = vw.model()
        assert vw.mode() == "hold"
        assert TAKE in [t.name for t in TakesClient(vw_s, "r1").list()]
        sub.undeclare()

        op_status, op_sub = bus.subscribe_latest(op_s, KEYS.status, robot_pb2.RobotStatus)
        rewards: list = []
        reward_sub = bus.subscribe(op_s, KEYS.reward, coordinator_pb2.Reward, rewards.append)
        op.mode("follow")  # targets would act now
        time.sleep(0.5)
        j = model.index("l_shoulder_pitch")
        start = np.array(op.wait_state().position)
        accepted = op_status.wait(2).targets_accepted
        goal = start.copy()
        goal[j] = start[j] - 1.0

        # 1. Move the robot: the targets never reach it.
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:
            vw.send_target(goal)
            time.sleep(0.02)
        time.sleep(0.3)
        assert abs(op.wait_state().position[j] - start[j]) < 0.02
        assert op_status.wait(2).targets_accepted == accepted
        # 2. Change the mode: refused, the mode unchanged.
        with pytest.raises(BusError, match="may this certificate's role use it"):
            vw.mode("teach", timeout=2)
        assert op.mode() == "follow"
        # 3. Send a reward: nobody receives it.
        pub = bus.publisher(vw_s, KEYS.reward, coordinator_pb2.Reward, bus.EVENT)
        for _ in range(5):
            pub.put(coordinator_pb2.Reward(stamp_ns=time.time_ns(), value=0.1, source="cli"))
        # 4. Delete, rename or overwrite a take: refused, the take still there.
        takes = TakesClient(vw_s, "r1", timeout=2.0)
        with pytest.raises(BusError):
            takes.delete(TAKE)
        with pytest.raises(BusError):
            takes.rename(TAKE, "stolen")
        # 5. Play, record, train: refused.
        for key, req, rep in (
                (KEYS.generator("play"), generator_pb2.PlayRequest(model_id=sstack.model, primitives=[TAKE]),
                 generator_pb2.PlayReply),
                (KEYS.recorder_start, recorder_pb2.StartRecording(name="viewer_take"), recorder_pb2.RecorderStatus),
                (TRAINER_TRAIN, trainer_pb2.TrainRequest(takes=[TAKE]), trainer_pb2.JobStatus)):
            with pytest.raises(BusError):
                bus.call(vw_s, key, req, rep, timeout=2)
        time.sleep(0.5)
        assert rewards == []
        assert [t.name for t in TakesClient(op_s, "r1").list()].count(TAKE) == 1
        assert abs(op.wait_state().position[j] - start[j]) < 0.02
        assert op_status.wait(2).targets_accepted == accepted
        pub.undeclare()

        # The same attempts from the operator do act: the test can tell.
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:
            op.send_target(goal)
            time.sleep(0.02)
        assert op.wait_state().position[j] < start[j] - 0.5
        op.mode("hold")
        reward_sub.undeclare()
        op_sub.undeclare()

    # The CLI as viewer: one line, exit 1.
    line = _one_line_error(sstack.run("robot", "mode", "follow", role="viewer", timeout=30))
    assert "mode/set" in line, line


# ---------------------------------------------------------------------------
# The operator
# ---------------------------------------------------------------------------


@pytest.mark.timeout(180)
def test_the_operator_plays_a_learned_primitive_through_every_service(sstack):
    """The take went in through the recorder, the trainer fetched it and the
    robot's limits over the bus, and now the generator plays the model: each
    service used only its own certificate's rights."""
    with bus.open_session(sstack.bus_config("operator")) as s, RobotClient(s, "r1", "test") as robot:
        j = robot.model().index("l_shoulder_pitch")
        start = robot.wait_state().position[j]
    r = sstack.run("act", TAKE, "--model", sstack.model, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    with bus.open_session(sstack.bus_config("viewer")) as s, RobotClient(s, "r1", "viewer") as robot:
        # The left hand went up, as in the take; the generator left it in hold.
        assert robot.wait_state().position[j] < start - 1.0
        assert robot.mode() == "hold"


def test_secure_init_keeps_the_ca_and_keys_private(tmp_path):
    p1 = secure.init(tmp_path / "s", robots=["r1"], hosts=["robot-lab.example", "10.213.0.1"])
    ca = (tmp_path / "s" / "pki" / "ca.pem").read_bytes()
    text = subprocess.run(["openssl", "x509", "-in", str(tmp_path / "s" / "pki" / "router.pem"), "-noout",
                           "-text"], capture_output=True, text=True).stdout
    # The router's certificate names every way clients reach it.
    assert "DNS:robot-lab.example" in text and "IP Address:10.213.0.1" in text and "IP Address:127.0.0.1" in text
    # Rerun to add a robot: the CA stays, so deployed certificates stay valid.
    p2 = secure.init(tmp_path / "s", robots=["r1", "r2"])
    assert not p1.reused_ca and p2.reused_ca and (tmp_path / "s" / "pki" / "ca.pem").read_bytes() == ca
    assert "sim.r2" in p2.roles and p1.endpoint == "tls/robot-lab.example:7447"
    for path in (tmp_path / "s").glob("*.json5"):
        assert path.stat().st_mode & 0o077 == 0, path
    assert (tmp_path / "s" / "pki" / "ca.key").stat().st_mode & 0o077 == 0
    from palro_svc.errors import BadRequest

    with pytest.raises(BadRequest):
        secure.init(tmp_path / "t", robots=["r/1"])
    with pytest.raises(BadRequest):
        secure.init(tmp_path / "t", listen="tcp/0.0.0.0:7447")


@pytest.mark.timeout(480)
def test_the_operator_runs_the_demo_on_a_secure_stack_from_palro_up(tmp_path):
    """`palro up --secure DIR` starts each service with its own certificate;
    `palro demo` joins it as the operator and runs to the end."""
    import signal

    port = free_port()
    profile = secure.init(tmp_path / "secure", port=port)
    env = dict(os.environ, PALRO_DATA=str(tmp_path / "data"), PYTHONUNBUFFERED="1")
    for k in ("PALRO_CONNECT", "PALRO_MODE", "PALRO_LISTEN", "PALRO_ZENOH_CONFIG", "PALRO_ROBOT"):
        env.pop(k, None)
    log = open(tmp_path / "up.log", "wb")
    up = subprocess.Popen(PALRO + ["up", "--secure", str(profile.dir)], env=env, cwd=ROOT, stdout=log,
                          stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for(lambda: "PALRO_ZENOH_CONFIG" in (tmp_path / "up.log").read_text() or up.poll() is not None,
                 120, 0.5, "palro up --secure")
        assert up.poll() is None, (tmp_path / "up.log").read_text()
        out = tmp_path / "report"
        r = subprocess.run(PALRO + ["demo", "--zenoh-config", str(profile.config("operator")), "--out", str(out),
                                    "--iterations", "100", "--seconds-per-take", "2", "--no-gif"],
                           env=env, cwd=ROOT, capture_output=True, text=True, timeout=420)
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        assert "Dance 3-1-2-3-4" in (out / "summary.md").read_text()
        # Each service ran as its own role, not as the operator.
        environs = {}
        for line in (tmp_path / "data" / "logs" / "pids.txt").read_text().splitlines():
            name, pid = line.split()
            environ = f"/proc/{pid}/environ"
            if os.path.exists(environ):
                environs[name] = dict(v.split("=", 1) for v in open(environ).read().split("\0") if "=" in v)
        assert environs["sim"]["PALRO_ZENOH_CONFIG"].endswith("sim.r1.json5")
        assert environs["trainer"]["PALRO_ZENOH_CONFIG"].endswith("trainer.json5")
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGTERM)
            up.wait(30)
        log.close()


def test_palro_secure_init_from_the_cli(tmp_path):
    env = dict(os.environ)
    r = subprocess.run(PALRO + ["secure", "init", str(tmp_path / "p"), "--robot", "r1", "--robot", "r2", "--port", "7500"],
                       env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "tls/localhost:7500" in r.stdout and "palro up --secure" in r.stdout
    names = {p.name for p in (tmp_path / "p").glob("*.json5")}
    assert {"router.json5", "operator.json5", "viewer.json5", "trainer.json5", "sim.r1.json5", "sim.r2.json5",
            "generator.r2.json5", "choreo.r1.json5", "listener.r1.json5", "keys.r1.json5"} <= names
    router = secure.load_own_config(tmp_path / "p" / "router.json5")
    assert router["listen"]["endpoints"] == ["tls/127.0.0.1:7500"]
    assert router["transport"]["link"]["tls"]["enable_mtls"] is True
    # Bad input: one line, exit 1.
    r = subprocess.run(PALRO + ["secure", "init", str(tmp_path / "q"), "--robot", "r/1"], env=env, cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert "invalid robot id" in _one_line_error(r)


@pytest.mark.timeout(60)
def test_reading_the_mode_never_sets_it(sstack):
    """The mode split: `mode/get` only reads (whatever its payload), `mode/set`
    needs a mode."""
    from palro_svc.errors import BadRequest

    with bus.open_session(sstack.bus_config("operator")) as s:
        before = bus.call(s, KEYS.mode_get, None, robot_pb2.ModeReply).mode
        # An old client's "set" sent to the read key reads, and changes nothing.
        rep = bus.call(s, KEYS.mode_get, robot_pb2.ModeRequest(mode=robot_pb2.MODE_TEACH), robot_pb2.ModeReply)
        assert rep.mode == before != robot_pb2.MODE_TEACH
        with pytest.raises(BadRequest, match="mode/set needs a mode"):
            bus.call(s, KEYS.mode_set, robot_pb2.ModeRequest(), robot_pb2.ModeReply)
        assert bus.call(s, KEYS.mode_get, None, robot_pb2.ModeReply).mode == before
