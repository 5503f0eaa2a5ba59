"""Test isolation: every test that needs the bus gets its own router.

Each router listens on a free loopback port with multicast scouting off, so
tests never see each other (or anything else on the machine). Services run as
real `palro ...` subprocesses in their own process group, started and stopped
the way `palro up` does it (palro_svc/jobs/stack.py), and are stopped by
signal at teardown; a hang fails the test through pytest-timeout.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest

# PALRO and free_port: the tests import them from here.
from palro_svc.jobs.stack import (PALRO, free_port, signal_group, spawn, stack_env,  # noqa: F401
                                  stop_processes, wait_listening)

ROOT = Path(__file__).resolve().parent.parent


# `make test-fast` runs `-m "not slow and not process and not netns and not
# docker"`; `make test` runs everything. Tests mark themselves; these whole
# files (or single tests, "file::test") are marked here, by what they cost.
MARKS_BY_FILE = {
    "test_compose.py": "docker",
    "test_compose_secure.py": "docker",
    "test_netns.py": "netns",
    "test_demo.py": "slow",
    "test_dynamixel_demo.py": "slow",
    "test_tutorial.py::test_the_tutorial_runs_as_written_on_a_private_stack": "slow",
    # Each trains a network (a keyword spotter; a model then a primitive added to it): minutes under load.
    "test_voice_kws.py::test_the_build_script_reproduces_its_accuracy": "slow",
    "test_teach_to_play.py::test_teach_record_learn_adds_the_take_to_the_model_and_the_robot_plays_it": "slow",
    "test_hardening_demo.py": "slow",
    "test_install.py": "slow",
    "test_generate_cli.py": "slow",
    "test_two_robots.py": "slow",
    "test_voice_exp2.py": "slow",
    "test_recognize_and_figures.py": "slow",
    "test_rnnpb_behaviour.py": "slow",
    "test_generator_service.py": "slow",
    "test_coordinator_service.py": "slow",
    "test_secure.py::test_the_operator_runs_the_demo_on_a_secure_stack_from_palro_up": "slow",
    "test_trainer_service.py::test_kill_9_mid_training_resumes_from_the_last_checkpoint": "slow",
    "test_trainer_service.py::test_experiment_ii_preset_models_the_eight_upper_body_joints": "slow",
    "test_trainer_service.py::test_train_from_the_cli_and_get_the_model_from_another_process": "slow",
    "test_scale.py": "slow",
    "test_train_incremental.py": "slow",
    "test_voice_mic.py": "slow",
    "test_recorder.py::test_each_shipped_choreography_records_all_20_joints_at_the_state_rate": "slow",
    "test_choreo.py::test_shipped_choreography_keeps_the_robot_upright_and_is_tracked": "slow",
    "test_process_lifetime.py::test_instructor_started_first_waits_for_trainer_robot_and_model": "slow",
    # The secure stack with a trained model (its policy is checked without processes).
    "test_secure.py::test_a_client_without_a_certificate_cannot_join": "slow",
    "test_secure.py::test_a_viewer_watches_but_cannot_move_change_reward_or_delete": "slow",
    "test_secure.py::test_the_operator_plays_a_learned_primitive_through_every_service": "slow",
    "test_secure.py::test_reading_the_mode_never_sets_it": "slow",
}


# Under pytest-xdist (`make test`: `-n`, `--dist loadgroup`) a file runs on
# one worker, so its module-scoped stack or trained model is made once; files
# that must not run at the same time share a group. Both Compose files build
# the same image (and the stand-in base, with debootstrap, into one folder).
GROUP_BY_FILE = {"test_compose.py": "docker", "test_compose_secure.py": "docker"}

# A file's expected cost from its marks, in seconds: the markers' own
# definitions ("slow: a minute or more"). Files are handed to the workers
# most expensive first, so that no long file starts last and runs alone.
COST_BY_MARK = {"docker": 600, "netns": 120, "slow": 60, "process": 10}


def _file(item) -> str:
    return item.nodeid.split("/")[-1].split("::")[0]


def pytest_collection_modifyitems(config, items):
    cost: dict[str, float] = {}
    for item in items:
        name = item.nodeid.split("/")[-1].split("[")[0]
        for key in (_file(item), name):
            if key in MARKS_BY_FILE:
                item.add_marker(getattr(pytest.mark, MARKS_BY_FILE[key]))
        group = GROUP_BY_FILE.get(_file(item), _file(item))
        item.add_marker(pytest.mark.xdist_group(group))
        marks = [COST_BY_MARK[m] for m in COST_BY_MARK if item.get_closest_marker(m)]
        cost[group] = cost.get(group, 0.0) + (max(marks) if marks else 1.0)
    # A stable sort by group keeps each file's tests together and in order.
    items.sort(key=lambda it: -cost[GROUP_BY_FILE.get(_file(it), _file(it))])


def wait_port(port: int, timeout: float = 10.0) -> None:
    if not wait_listening(port, timeout):
        raise TimeoutError(f"nothing listens on port {port}")


class Service:
    """A `palro ...` subprocess with its output in a log file."""

    def __init__(self, args: list[str], env: dict, log_path: Path):
        self.args = args
        self.log_path = log_path
        self.proc = spawn(args, env, log_path, cwd=ROOT)

    @property
    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def signal(self, sig: int) -> None:
        signal_group(self.proc, sig)

    def stop(self, timeout: float = 8.0) -> int:
        """SIGINT, then SIGKILL if it does not exit in time. Returns the code."""
        stop_processes([(self.args[0], self.proc)], timeout)
        return self.proc.returncode


class Stack:
    """A private bus: one router plus whatever services a test starts."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        # Clients of this router only; services die with this pytest process
        # even if it is killed (PALRO_PARENT_PID, palro_svc.lifecycle.watch_parent).
        self.env = stack_env(self.endpoint)
        self.env["PALRO_DATA"] = str(tmp / "data")
        for k in ("PALRO_ROBOT", "PALRO_MULTICAST"):
            self.env.pop(k, None)
        self.services: list[Service] = []
        self.router = self.start("router", "--listen", self.endpoint, name="router")
        wait_port(self.port)

    def start(self, *args: str, name: str | None = None) -> Service:
        name = name or args[0]
        svc = Service(list(args), self.env, self.tmp / f"{name}-{len(self.services)}.log")
        self.services.append(svc)
        return svc

    def run(self, *args: str, timeout: float = 60.0, input: str | None = None) -> subprocess.CompletedProcess:
        """Run a `palro ...` command to completion."""
        return subprocess.run(
            PALRO + list(args), env=self.env, cwd=ROOT, capture_output=True, text=True,
            timeout=timeout, input=input,
        )

    def bus_config(self, **kw):
        from palro_svc.bus import BusConfig

        return BusConfig(mode="client", connect=[self.endpoint], **kw)

    def close(self) -> None:
        for svc in reversed(self.services):
            svc.stop()


@pytest.fixture
def stack(tmp_path):
    s = Stack(tmp_path)
    try:
        yield s
    finally:
        s.close()


def wait_for(predicate, timeout: float = 10.0, interval: float = 0.05, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout}s waiting for {what}")
