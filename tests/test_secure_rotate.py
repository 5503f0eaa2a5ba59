"""Rotating and revoking a role's key in the secure profile, for real.

A router, the robot (`palro sim`) and an operator stay up throughout, each
its own process or session; `palro secure rotate|revoke` changes one role's
key and the running router rereads its config. A client with the old key
still passes TLS but gets nothing through (no reply, no state), the new key
works, and the robot and the operator were never restarted.
"""

from __future__ import annotations

import shutil
import subprocess
import threading
import time

import pytest

from palro.v1 import common_pb2, robot_pb2
from palro_svc import bus
from palro_svc.bus import secure
from palro_svc.bus.keys import RobotKeys
from palro_svc.errors import BadRequest, BusError, NotFound
from tests.conftest import PALRO, ROOT, wait_for
from tests.test_secure import SecureStack

KEYS = RobotKeys("r1")


def _answers(config, timeout: float = 3.0) -> bool:
    """Whether a session with this config gets the robot's description."""
    with bus.open_session(bus.BusConfig(config_file=config, robot="r1")) as s:
        try:
            bus.call(s, KEYS.description, common_pb2.Empty(), robot_pb2.RobotDescription, timeout)
            return True
        except BusError:
            return False


def _hears_states(config, seconds: float = 2.0) -> int:
    got: list = []
    with bus.open_session(bus.BusConfig(config_file=config, robot="r1")) as s:
        sub = bus.subscribe(s, KEYS.state, robot_pb2.JointState, got.append)
        time.sleep(seconds)
        sub.undeclare()
    return len(got)


def _palro_secure(stack, *args: str) -> subprocess.CompletedProcess:
    r = subprocess.run(PALRO + ["secure", *args], env=stack.env, cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    return r


class Arrivals:
    """When each joint state reached a session that stays open (the operator's)."""

    def __init__(self, session):
        self.times: list[float] = []
        self.lock = threading.Lock()
        self.sub = bus.subscribe(session, KEYS.state, robot_pb2.JointState, self._on)

    def _on(self, _msg) -> None:
        with self.lock:
            self.times.append(time.monotonic())

    def longest_gap_after(self, t0: float) -> float:
        with self.lock:
            ts = [t0] + [t for t in self.times if t >= t0]
        return max(b - a for a, b in zip(ts, ts[1:]))

    def count_after(self, t0: float) -> int:
        with self.lock:
            return sum(t > t0 for t in self.times)


def _reload(stack, arrivals, reloads_before: int, *args: str) -> float:
    """Run `palro secure ARGS`, wait for the router to restart and the
    operator's stream to resume; the operator's longest gap in states."""
    t0 = time.monotonic()
    _palro_secure(stack, *args)
    # One "listening" line at the start, one more after each reload.
    wait_for(lambda: stack.router.log.count("listening on") > reloads_before + 1, 30, 0.05,
             "the router restarts with its new config")
    t1 = time.monotonic()
    wait_for(lambda: arrivals.count_after(t1) > 3, 60, 0.05, "the operator's states resume")
    return arrivals.longest_gap_after(t0)


@pytest.mark.timeout(300)
def test_a_rotated_key_replaces_the_old_one_without_restarting_the_others(tmp_path):
    stack = SecureStack(tmp_path)
    try:
        sim = stack.start("sim")
        generator = stack.config("generator")
        old = tmp_path / "stolen-generator.json5"
        shutil.copy(generator, old)  # what a thief copied before the rotation
        with bus.open_session(stack.bus_config("operator")) as op, \
                bus.open_session(bus.BusConfig(config_file=old, robot="r1")) as thief:
            arrivals = Arrivals(op)
            wait_for(lambda: arrivals.count_after(0) > 10, 60, 0.2, "the robot streams")
            stolen: list = []
            stolen_sub = bus.subscribe(thief, KEYS.state, robot_pb2.JointState, stolen.append)
            assert _answers(old)  # the stolen key works as long as it is current
            wait_for(lambda: len(stolen) > 5, 10, 0.1, "the stolen session hears states")

            gap = _reload(stack, arrivals, 0, "rotate", str(stack.profile.dir), "generator")
            print(f"rotate: the operator heard no state for {gap:.2f} s")
            # The old key: refused, also in the session that was connected across the rotation.
            n = len(stolen)
            assert not _answers(old)
            assert _hears_states(old) == 0
            time.sleep(1.0)
            assert len(stolen) == n, "the old key's open session still hears states"
            # The new key (the role's rewritten config) works.
            assert _answers(generator) and _hears_states(generator) > 10
            own = secure.load_own_config(stack.profile.dir / "router.json5")["access_control"]
            assert {s["id"]: s["cert_common_names"] for s in own["subjects"]}["generator.r1"] == ["generator.r1#2"]

            # Revoke: no key of the role works until it is rotated again.
            gap2 = _reload(stack, arrivals, 1, "revoke", str(stack.profile.dir), "generator.r1")
            print(f"revoke: the operator heard no state for {gap2:.2f} s")
            assert not _answers(generator) and not _answers(old)
            rotated = tmp_path / "generator-2.json5"
            shutil.copy(generator, rotated)
            gap3 = _reload(stack, arrivals, 2, "rotate", str(stack.profile.dir), "generator", "--robot", "r1")
            print(f"rotate after revoke: the operator heard no state for {gap3:.2f} s")
            assert _answers(generator) and not _answers(rotated) and not _answers(old)
            stolen_sub.undeclare()
            arrivals.sub.undeclare()
            # The operator's session (opened before) and the robot were never restarted.
            assert max(gap, gap2, gap3) < 30, (gap, gap2, gap3)
        assert sim.proc.poll() is None and "Traceback" not in sim.log
        assert stack.router.proc.poll() is None and stack.router.log.count("changed: restarting the router") == 3
    finally:
        stack.close()


@pytest.mark.timeout(120)
def test_a_config_that_does_not_load_leaves_the_router_running(tmp_path):
    stack = SecureStack(tmp_path)
    try:
        router = stack.profile.dir / "router.json5"
        good = router.read_text()
        wait_for(lambda: _answers_alive(stack), 30, 0.5, "the router routes")
        router.write_text("{ this is not json5")
        wait_for(lambda: "does not load" in stack.router.log, 30, 0.1, "the router notices the bad file")
        assert stack.router.proc.poll() is None and _answers_alive(stack)
        assert stack.router.log.count("listening on") == 1
        router.write_text(good)
        wait_for(lambda: "changed: restarting the router" in stack.router.log, 30, 0.1, "the router reloads")
        wait_for(lambda: _answers_alive(stack), 30, 0.5, "the router routes again")
    finally:
        stack.close()


def _answers_alive(stack) -> bool:
    """The router routes; False while it cannot be joined (a reload under way)."""
    try:
        with bus.open_session(stack.bus_config("operator")) as s:
            return "palro/alive/router" in bus.alive_keys(s, "palro/alive/router", timeout=2.0)
    except BusError:
        return False


@pytest.mark.timeout(120)
def test_rotate_and_revoke_keep_the_ca_and_the_generations(tmp_path):
    d = tmp_path / "s"
    secure.init(d, robots=["r1", "r2"])
    ca = (d / "pki" / "ca.pem").read_bytes()
    before = (d / "coordinator.r2.json5").read_bytes()
    r = secure.rotate(d, "coordinator", robot="r2")
    assert (r.role_id, r.common_name, r.generation) == ("coordinator.r2", "coordinator.r2#2", 2)
    subject = subprocess.run(["openssl", "x509", "-in", str(d / "pki" / "coordinator.r2.pem"), "-noout", "-subject"],
                             capture_output=True, text=True).stdout
    assert "CN = coordinator.r2#2" in subject
    assert (d / "coordinator.r2.json5").read_bytes() != before
    assert (d / "coordinator.r2.json5").stat().st_mode & 0o077 == 0
    assert secure.rotate(d, "coordinator.r2").generation == 3
    secure.revoke(d, "viewer")
    names = {s["id"]: s["cert_common_names"]
             for s in secure.load_own_config(d / "router.json5")["access_control"]["subjects"]}
    assert names["coordinator.r2"] == ["coordinator.r2#3"] and names["coordinator.r1"] == ["coordinator.r1"]
    assert "viewer" not in names
    acl = secure.load_own_config(d / "router.json5")["access_control"]
    assert not any(r["id"].startswith("viewer:") for r in acl["rules"])
    # Renewing with init keeps the CA, the generations and the revocation.
    p = secure.init(d, robots=["r1", "r2"])
    assert p.reused_ca and (d / "pki" / "ca.pem").read_bytes() == ca
    names = {s["id"]: s["cert_common_names"]
             for s in secure.load_own_config(d / "router.json5")["access_control"]["subjects"]}
    assert names["coordinator.r2"] == ["coordinator.r2#3"] and "viewer" not in names
    # Rotating lifts the revocation; rotating the router keeps the names clients verify it by.
    secure.rotate(d, "viewer")
    secure.rotate(d, "router")
    san = subprocess.run(["openssl", "x509", "-in", str(d / "pki" / "router.pem"), "-noout", "-subject", "-ext",
                          "subjectAltName"], capture_output=True, text=True).stdout
    assert "CN = router#2" in san and "DNS:localhost" in san and "IP Address:127.0.0.1" in san
    # Bad input: clear errors, nothing changed.
    router = (d / "router.json5").read_bytes()
    with pytest.raises(BadRequest, match="unknown role"):
        secure.rotate(d, "nobody")
    with pytest.raises(BadRequest, match="belongs to one robot"):
        secure.rotate(d, "sim")  # two robots: name one
    with pytest.raises(NotFound, match="robot r3 is not in this profile"):
        secure.revoke(d, "sim", robot="r3")
    with pytest.raises(BadRequest, match="cannot be revoked"):
        secure.revoke(d, "router")
    with pytest.raises(NotFound, match="palro secure init"):
        secure.rotate(tmp_path / "none", "viewer")
    assert (d / "router.json5").read_bytes() == router


@pytest.mark.timeout(120)
def test_palro_secure_rotate_and_revoke_from_the_cli(tmp_path):
    d = tmp_path / "p"
    secure.init(d)
    r = subprocess.run(PALRO + ["secure", "rotate", str(d), "keys"], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and "keys.r1#2" in r.stdout, r.stdout + r.stderr
    r = subprocess.run(PALRO + ["secure", "revoke", str(d), "keys"], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and "revoked" in r.stdout, r.stdout + r.stderr
    r = subprocess.run(PALRO + ["secure", "rotate", str(d), "keys", "--robot", "r2"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "robot r2 is not in this profile" in r.stderr
