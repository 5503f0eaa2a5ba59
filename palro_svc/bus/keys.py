"""Every key expression of the palro bus, in one place.

proto/README.md documents each; no service writes a key string by hand.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from palro_svc.errors import BadRequest

ROOT = "palro"
DEFAULT_ROBOT = "r1"

# A robot id or a service name becomes one chunk of a key expression, so it
# must not contain '/', '*', '$', '?', '#' or whitespace.
_CHUNK = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def check_chunk(value: str, what: str = "robot id") -> str:
    if not _CHUNK.match(value or ""):
        raise BadRequest(
            f"invalid {what} {value!r}: use 1-64 letters, digits, '_' or '-'"
        )
    return value


@dataclass(frozen=True)
class RobotKeys:
    """The keys of one robot, `palro/<robot>/...`."""

    robot: str

    def __post_init__(self):
        check_chunk(self.robot)

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.robot}"

    # -- the robot (emulator or hardware adapter) --------------------------
    @property
    def description(self) -> str:
        return f"{self.prefix}/description"

    @property
    def state(self) -> str:
        return f"{self.prefix}/joints/state"

    @property
    def target(self) -> str:
        return f"{self.prefix}/joints/target"

    # Reading the mode and setting it are two keys, so that access control
    # can let a viewer read it and only the roles that move the robot set it.
    @property
    def mode_get(self) -> str:
        return f"{self.prefix}/mode/get"

    @property
    def mode_set(self) -> str:
        return f"{self.prefix}/mode/set"

    @property
    def status(self) -> str:
        return f"{self.prefix}/status"

    @property
    def render(self) -> str:
        return f"{self.prefix}/render"

    @property
    def estop(self) -> str:
        """Emergency stop: every servo's torque off, latched until mode/set."""
        return f"{self.prefix}/estop"

    @property
    def teach_guide(self) -> str:
        """Emulator only: the virtual demonstrator's hand in teach mode."""
        return f"{self.prefix}/teach/guide"

    # -- the recorder and its demonstration store ---------------------------
    @property
    def recorder_start(self) -> str:
        return f"{self.prefix}/recorder/start"

    @property
    def recorder_stop(self) -> str:
        return f"{self.prefix}/recorder/stop"

    @property
    def recorder_status(self) -> str:
        return f"{self.prefix}/recorder/status"

    @property
    def recorder_progress(self) -> str:
        return f"{self.prefix}/recorder/progress"

    def recorder_requester(self, take: str = "*") -> str:
        """Liveliness token of whoever started take `take`: while it lives the
        take may go on; when it goes (the requester died) the recorder ends
        the take."""
        return f"{self.prefix}/recorder/requester/{take}"

    def takes(self, verb: str) -> str:
        """`list`, `get`, `delete`, `rename`, `put`."""
        return f"{self.prefix}/takes/{verb}"

    # -- the generator ---------------------------------------------------------
    def generator(self, verb: str) -> str:
        """`play`, `stop`, `state` (queries) and `status` (publication)."""
        return f"{self.prefix}/generator/{verb}"

    # -- the coordinator and its rewards ------------------------------------------
    @property
    def reward(self) -> str:
        """Rewards (good/bad) from keys, voice, the instructor or the CLI."""
        return f"{self.prefix}/reward"

    def coordinator(self, verb: str) -> str:
        """`learn`, `stop`, `play`, `state`, `show`, `tasks` (queries); `step`,
        `trial` (publications)."""
        return f"{self.prefix}/coordinator/{verb}"

    # -- the voice listener ---------------------------------------------------------
    def voice(self, verb: str) -> str:
        """`utterance`, `instruction` (publications), `vocabulary` (query)."""
        return f"{self.prefix}/voice/{verb}"

    # -- liveliness ----------------------------------------------------------
    def alive(self, service: str) -> str:
        return f"{self.prefix}/alive/{check_chunk(service, 'service name')}"


# -- services not tied to one robot ---------------------------------------------
TRAINER_TRAIN = f"{ROOT}/trainer/train"
TRAINER_CANCEL = f"{ROOT}/trainer/cancel"
TRAINER_JOB = f"{ROOT}/trainer/job"
TRAINER_JOBS = f"{ROOT}/trainer/jobs"
TRAINER_PROGRESS = f"{ROOT}/trainer/progress"
MODELS_LIST = f"{ROOT}/models/list"
MODELS_GET = f"{ROOT}/models/get"
MODELS_INFO = f"{ROOT}/models/info"


def alive_global(service: str) -> str:
    """Liveliness token of a service not tied to one robot."""
    return f"{ROOT}/alive/{check_chunk(service, 'service name')}"


# Every liveliness token on the bus: `palro/alive/*` and `palro/*/alive/*`.
ALIVE_ALL = f"{ROOT}/**"


def service_from_alive_key(key: str) -> tuple[str | None, str] | None:
    """`palro/r1/alive/sim` -> ("r1", "sim"); `palro/alive/x` -> (None, "x")."""
    parts = key.split("/")
    if len(parts) == 3 and parts[0] == ROOT and parts[1] == "alive":
        return None, parts[2]
    if len(parts) == 4 and parts[0] == ROOT and parts[2] == "alive":
        return parts[1], parts[3]
    return None
