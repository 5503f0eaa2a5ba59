"""The registry of services (palro_svc.bus.SERVICES) is the one list: each
entry has its role in the secure profile, a `palro` command, its place in
docker-compose.yml and `palro up`; the stack's services come up alive under
the names it gives; and the runner refuses a key the role does not allow and
says "alive" only once the setup is done."""

from __future__ import annotations

import subprocess
import threading

import pytest
import yaml
import zenoh

from palro.v1 import common_pb2
from palro_svc import bus
from palro_svc.bus import secure
from palro_svc.bus.keys import RobotKeys
from tests.conftest import PALRO, ROOT, wait_for

ROBOT = "r1"


def _allows(role: secure.Role, patterns: tuple[str, ...], key: str) -> bool:
    """As the profile reads a role's keys: `{r}` is the robot of a
    robot-bound role (one certificate per robot), any robot for the others."""
    r = ROBOT if role.robot_bound else "*"
    return any(zenoh.KeyExpr(f"palro/{p.replace('{r}', r)}").includes(zenoh.KeyExpr(key)) for p in patterns)


@pytest.mark.timeout(30)
def test_each_service_has_a_role_that_lets_it_say_it_is_alive():
    assert bus.SERVICES
    for spec in bus.SERVICES.values():
        role = secure.ROLES.get(spec.name)
        assert role is not None, f"{spec.name}: no role in bus/secure.py ROLES"
        # A certificate of one robot cannot run a bus-wide service (the viewer's
        # role is not robot-bound: one certificate watches any robot).
        assert spec.robot_bound or not role.robot_bound, spec.name
        key = spec.alive_key(ROBOT)
        assert key.endswith(f"/alive/{spec.name}")
        assert key.startswith(f"palro/{ROBOT}/") == spec.robot_bound, key
        assert _allows(role, role.alive, key), f"{spec.name}: its role may not declare {key}"


@pytest.mark.timeout(240)
def test_each_service_command_exists():
    # In this process: a fresh `palro` per service cost a Python start each;
    # the stack services run as real processes in the tests below.
    from typer.testing import CliRunner

    from palro_cli.main import app

    for spec in bus.SERVICES.values():
        r = CliRunner().invoke(app, [spec.cli, "--help"])
        assert r.exit_code == 0, (spec.cli, r.output)


@pytest.mark.timeout(30)
def test_docker_compose_runs_each_stack_service_under_its_name():
    services = yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"]
    for spec in bus.SERVICES.values():
        if spec.in_stack:
            assert spec.name in services, f"{spec.name} is not in docker-compose.yml"
        if spec.name in services:  # named as the registry names it, running its command
            assert services[spec.name]["command"][0] == spec.cli, (spec.name, services[spec.name]["command"])


@pytest.mark.timeout(60)
def test_palro_up_knows_each_stack_service():
    r = subprocess.run(PALRO + ["up", "--services", "nosuch"], capture_output=True, text=True, timeout=50, cwd=ROOT)
    assert r.returncode == 1, r.stdout + r.stderr
    err = r.stdout + r.stderr
    assert "unknown service(s): nosuch" in err
    known = err.split("one of ", 1)[1].split(")")[0].split(", ")
    assert known[:len(bus.stack_services())] == [bus.SERVICES[s].cli for s in bus.stack_services()]


@pytest.mark.timeout(180)
def test_the_stack_services_come_up_alive_as_the_registry_names_them(stack):
    extra = {"sim": ["--backend", "skeleton"]}
    for name in bus.stack_services():
        stack.start(bus.SERVICES[name].cli, "--robot", ROBOT, *extra.get(name, []))
    want = {bus.SERVICES[n].alive_key(ROBOT) for n in bus.stack_services()}
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: want <= set(bus.alive_keys(s)), 120, 0.3, f"{sorted(want)} alive")
    for svc in stack.services:
        assert svc.proc.poll() is None, svc.log


def _run_in_thread(stack, setup, stop):
    errors: list[BaseException] = []

    def target():
        try:
            bus.run_service("recorder", stack.bus_config(robot=ROBOT), setup, stop)
        except BaseException as exc:  # handed to the test
            errors.append(exc)

    t = threading.Thread(target=target, daemon=True)
    t.start()
    return t, errors


@pytest.mark.timeout(60)
def test_a_key_outside_the_role_fails_the_start_and_nothing_says_alive(stack):
    stop = threading.Event()

    def setup(ctx):
        ctx.serve(ctx.keys.recorder_status, common_pb2.Empty, lambda _req: common_pb2.Empty())
        ctx.serve(ctx.keys.generator("play"), common_pb2.Empty, lambda _req: common_pb2.Empty())  # not the recorder's

    t, errors = _run_in_thread(stack, setup, stop)
    t.join(30)
    assert not t.is_alive()
    assert len(errors) == 1 and "does not allow" in str(errors[0]), errors
    with bus.open_session(stack.bus_config()) as s:
        assert not bus.alive_keys(s, bus.SERVICES["recorder"].alive_key(ROBOT), timeout=1.0)


@pytest.mark.timeout(60)
def test_alive_only_once_set_up_and_not_after_stop(stack):
    stop, release = threading.Event(), threading.Event()
    key = bus.SERVICES["recorder"].alive_key(ROBOT)
    closed: list[str] = []

    def setup(ctx):
        ctx.serve(ctx.keys.recorder_status, common_pb2.Empty, lambda _req: common_pb2.Empty())
        ctx.on_close(lambda: closed.append("declarations"))
        release.wait(20)  # a slow setup (a model loading, a wait for the trainer)

    t, errors = _run_in_thread(stack, setup, stop)
    with bus.open_session(stack.bus_config()) as s:
        assert not bus.alive_keys(s, key, timeout=1.5), "alive before its setup was done"
        release.set()
        wait_for(lambda: bus.alive_keys(s, key, timeout=0.5), 20, 0.1, "the token")
        bus.call(s, RobotKeys(ROBOT).recorder_status, common_pb2.Empty(), common_pb2.Empty, 5.0)
        stop.set()
        t.join(20)
        assert not t.is_alive() and not errors, errors
        assert closed == ["declarations"]
        assert not bus.alive_keys(s, key, timeout=1.0)
