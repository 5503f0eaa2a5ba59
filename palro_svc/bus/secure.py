"""The secure profile: a CA, one certificate per role, zenoh configs with
mutual TLS and a default-deny access control list keyed by certificate.

`palro secure init DIR` calls `init(...)`; `palro up --secure DIR` and any
`palro ... --zenoh-config DIR/<role>.json5` use what it wrote:

    DIR/router.json5          the router: TLS listener, client certificates
                              required (mTLS), the access control list
    DIR/operator.json5        everything (the person at the CLI)
    DIR/viewer.json5          reads states, status, takes, models; moves nothing
    DIR/trainer.json5         services not tied to one robot
    DIR/<service>.<robot>.json5   services of one robot (sim, recorder, ...)
    DIR/pki/                  the CA (ca.key: keep it offline) and each role's
                              certificate and key as PEM files; issued.json,
                              each role's key generation (see rotation below)

Each role config is one self-contained file (the CA, the role's certificate
and key inlined as base64), so deploying a role to a machine is copying one
file. Files holding a private key are readable by their owner only.

Why the openssl command and not a Python package: `palro secure init` runs
once per site, openssl is on every host that has a CA bundle (Debian's
ca-certificates depends on it, so python:3.11-slim has it), and the project
gains no compiled dependency for it. Why a session failed to join is told
by `join_probe`.

How zenoh enforces it (zenoh 1.10, checked by tests/test_secure.py): the
router's access control sees each client's certificate common name (CN);
a rule allows messages (put, declare_subscriber, query, reply, ...) on key
expressions in one direction: `ingress` is what a client sends to the
router, `egress` what the router forwards to it. So publishing needs
ingress `put` (and egress `declare_subscriber`, or the publisher never
learns that anyone listens), subscribing needs ingress `declare_subscriber`
and egress `put`, serving needs ingress `declare_queryable` and `reply` and
egress `query`, querying needs ingress `query` and egress `reply`. Anything
not allowed is dropped by the router: a refused put never reaches the
robot; a refused query gets no reply at all.

Rotation and revocation (`palro secure rotate|revoke ROLE`): zenoh 1.10's
TLS takes no certificate revocation list and its router cannot change its
access control while it runs, so a role's identity carries a generation:
the first certificate's common name is the role id (`coordinator.r1`), a
rotated one's `coordinator.r1#2`, `#3`, ... The router's ACL names only
each role's current generation (and not a revoked role at all), so an old
key still passes TLS but may do nothing: the router drops all it sends
and forwards nothing to it. `rotate` writes a new key and certificate
into the role's config and a new router.json5; `palro router` rereads
its config file when it changes (bus/router.py), and every client
reconnects by itself. pki/issued.json keeps each role's generation.
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import socket
import subprocess
from dataclasses import dataclass
from pathlib import Path

from palro_svc.bus.keys import ROOT, check_chunk
from palro_svc.bus.registry import SERVICES
from palro_svc.errors import BadRequest, NotFound, PalroError
from palro_svc.store_io import atomic_write_text

DEFAULT_PORT = 7447
DEFAULT_DAYS = 825  # the longest validity browsers accept; renew with init

ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


# ---------------------------------------------------------------------------
# The roles and their rights
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Role:
    """What one kind of process may do on the bus.

    Keys are relative to `palro/`; `{r}` stands for the robot: the robot's
    id for a robot-bound role (one certificate per robot, so a service of r1
    cannot touch r2), `*` for the others.
    """

    name: str
    about: str
    robot_bound: bool = False
    everything: bool = False
    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    serve: tuple[str, ...] = ()
    query: tuple[str, ...] = ()
    alive: tuple[str, ...] = ()  # liveliness tokens it declares


_MODELS = ("models/list", "models/info", "models/get")
# The coordinator's queries that change nothing (learn, play, stop do).
_COORDINATOR_READ = ("{r}/coordinator/state", "{r}/coordinator/show", "{r}/coordinator/tasks")

# What anyone may read: every stream, and every query that changes nothing.
# Targets and rewards are streams too, but reading them is harmless.
_READ_STREAMS = (
    "{r}/joints/state", "{r}/status", "{r}/recorder/progress", "{r}/generator/status",
    "trainer/progress", "{r}/reward", "{r}/coordinator/**", "{r}/voice/**",
)
_READ_QUERIES = (
    "{r}/description", "{r}/mode/get", "{r}/render", "{r}/takes/list", "{r}/takes/get",
    "{r}/recorder/status", "{r}/generator/state", "trainer/job", "trainer/jobs",
    "models/list", "models/info", "models/get", "{r}/voice/vocabulary", *_COORDINATOR_READ,
)

ROLES: dict[str, Role] = {r.name: r for r in (
    Role("operator", "everything: the person at the CLI (play, train, delete, change modes)", everything=True),
    Role("viewer", "watch: states, status, takes and models; nothing that moves, changes or deletes",
         # `palro view` also draws the joint targets (its ghost) and says it is alive.
         subscribe=(*_READ_STREAMS, "{r}/joints/target"), query=_READ_QUERIES, alive=("{r}/alive/viewer",)),
    Role("router", "another site's router (it forwards for clients its own ACL admitted)", everything=True),
    Role("sim", "the robot: the emulator or a hardware adapter", robot_bound=True,
         publish=("{r}/joints/state", "{r}/status"),
         subscribe=("{r}/joints/target", "{r}/teach/guide"),
         serve=("{r}/description", "{r}/mode/get", "{r}/mode/set", "{r}/render", "{r}/estop"),
         alive=("{r}/alive/sim",)),
    Role("recorder", "records joint states into takes and serves the take store", robot_bound=True,
         publish=("{r}/recorder/progress",),
         subscribe=("{r}/joints/state",),
         serve=("{r}/recorder/start", "{r}/recorder/stop", "{r}/recorder/status", "{r}/takes/list",
                "{r}/takes/get", "{r}/takes/delete", "{r}/takes/rename", "{r}/takes/put"),
         query=("{r}/description",),
         alive=("{r}/alive/recorder",)),
    Role("trainer", "trains RNNPB models from takes and serves the model store",
         publish=("trainer/progress",),
         serve=("trainer/train", "trainer/cancel", "trainer/job", "trainer/jobs", *_MODELS),
         query=("{r}/takes/get", "{r}/takes/list", "{r}/description"),
         alive=("alive/trainer",)),
    Role("generator", "plays primitives: the joint-target stream", robot_bound=True,
         publish=("{r}/joints/target", "{r}/generator/status"),
         subscribe=("{r}/joints/state", "{r}/status"),
         serve=("{r}/generator/play", "{r}/generator/stop", "{r}/generator/state"),
         query=("{r}/description", "{r}/mode/get", "{r}/mode/set", "{r}/takes/get", *_MODELS),
         alive=("{r}/alive/generator",)),
    Role("choreo", "the choreography player: plays choreographies and records them as takes", robot_bound=True,
         publish=("{r}/joints/target",),
         subscribe=("{r}/joints/state", "{r}/status", "{r}/recorder/progress"),
         query=("{r}/description", "{r}/mode/get", "{r}/mode/set", "{r}/recorder/start",
                "{r}/recorder/stop", "{r}/recorder/status", "{r}/takes/list"),
         # The recorder ends a take whose requester's token goes.
         alive=("{r}/recorder/requester/*",)),
    Role("coordinator", "Q-learning over primitives: asks the generator to play, learns from rewards",
         robot_bound=True,
         publish=("{r}/coordinator/step", "{r}/coordinator/trial"),
         subscribe=("{r}/reward", "{r}/voice/**", "{r}/generator/status", "{r}/joints/state", "{r}/status"),
         serve=("{r}/coordinator/learn", "{r}/coordinator/stop", "{r}/coordinator/play", *_COORDINATOR_READ),
         query=("{r}/generator/play", "{r}/generator/stop", "{r}/generator/state", "{r}/description", *_MODELS),
         alive=("{r}/alive/coordinator",)),
    Role("listener", "the voice listener: utterances, instructions and spoken rewards", robot_bound=True,
         publish=("{r}/reward", "{r}/voice/utterance", "{r}/voice/instruction"),
         subscribe=("{r}/coordinator/**",),
         serve=("{r}/voice/vocabulary",),
         query=_COORDINATOR_READ,
         alive=("{r}/alive/listener",)),
    Role("keys", "the key reward (`palro reward --keys`): good/bad from a terminal", robot_bound=True,
         publish=("{r}/reward",),
         subscribe=("{r}/coordinator/**", "{r}/generator/status", "{r}/status"),
         query=_COORDINATOR_READ),
    Role("instructor", "the simulated instructor: watches the robot, sends good/bad", robot_bound=True,
         publish=("{r}/reward",),
         subscribe=("{r}/joints/state", "{r}/status", "{r}/generator/status", "{r}/coordinator/**"),
         query=("{r}/takes/get", "{r}/takes/list", "{r}/description", "models/info", *_COORDINATOR_READ),
         alive=("{r}/alive/instructor",)),
)}

# Who may start which role's process under `palro up --secure`: each
# service of the registry runs as the role of its name.
SERVICE_ROLES = tuple(SERVICES)


def role_id(role: str, robot: str | None = None) -> str:
    """The certificate common name (and file stem) of a role: `viewer`,
    `generator.r1`. A robot id has no '.', so the name is unambiguous."""
    spec = ROLES.get(role)
    if spec is None:
        raise BadRequest(f"unknown role {role!r}: one of {', '.join(ROLES)}")
    if spec.robot_bound:
        if not robot:
            raise BadRequest(f"role {role} belongs to one robot: name it")
        return f"{role}.{check_chunk(robot)}"
    return role


def _expand(patterns: tuple[str, ...], robot: str) -> list[str]:
    return [f"{ROOT}/{p.format(r=robot)}" for p in patterns]


def _rules_of(spec: Role, robot: str, rid: str) -> list[dict]:
    """The ACL rules of one subject. See the module docstring for why each
    right needs a message in each direction."""

    def rule(kind: str, messages: list[str], flow: str, keys: list[str]) -> dict:
        return {"id": f"{rid}:{kind}:{flow}", "messages": messages, "flows": [flow],
                "permission": "allow", "key_exprs": keys}

    if spec.everything:
        return [{"id": f"{rid}:all", "messages": ALL_MESSAGES, "flows": ["ingress", "egress"],
                 "permission": "allow", "key_exprs": [f"{ROOT}/**"]}]
    out = [
        # Everyone may see who is alive (`palro status`, `palro up`).
        rule("see-alive", ["liveliness_query", "declare_liveliness_subscriber"], "ingress", [f"{ROOT}/**"]),
        rule("see-alive", ["liveliness_token"], "egress", [f"{ROOT}/**"]),
    ]
    grants = [
        ("publish", spec.publish, [("ingress", ["put"]), ("egress", ["declare_subscriber"])]),
        ("subscribe", spec.subscribe, [("ingress", ["declare_subscriber"]), ("egress", ["put", "delete"])]),
        ("serve", spec.serve, [("ingress", ["declare_queryable", "reply"]), ("egress", ["query"])]),
        ("query", spec.query, [("ingress", ["query"]), ("egress", ["reply", "declare_queryable"])]),
        ("alive", spec.alive, [("ingress", ["liveliness_token"])]),
    ]
    for kind, patterns, flows in grants:
        if patterns:
            keys = _expand(patterns, robot)
            out += [rule(kind, messages, flow, keys) for flow, messages in flows]
    return out


def common_name(rid: str, generation: int = 1) -> str:
    """The certificate common name of a role id's `generation`-th key."""
    return rid if generation == 1 else f"{rid}#{generation}"


def access_control(robots: list[str], issued: dict[str, dict] | None = None) -> dict:
    """zenoh's `access_control` section: default deny, one subject per
    certificate common name, each allowed only its role's keys. `issued`
    (role id -> {"generation", "revoked"}) names each role's current
    certificate; a revoked role has no subject, so nothing is allowed."""
    issued = issued or {}
    rules, subjects, policies = [], [], []
    for name, spec in ROLES.items():
        for robot in (robots if spec.robot_bound else [None]):
            rid = role_id(name, robot)
            state = issued.get(rid, {})
            if state.get("revoked"):
                continue
            own = _rules_of(spec, robot or "*", rid)
            rules += own
            subjects.append({"id": rid, "cert_common_names": [common_name(rid, state.get("generation", 1))]})
            policies.append({"id": rid, "rules": [r["id"] for r in own], "subjects": [rid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def rights_of(role: str, robot: str = "*") -> dict[str, list[str]]:
    """A role's rights as key expressions, for people (`palro secure init`'s
    table, the README)."""
    spec = ROLES[role]
    if spec.everything:
        return {"everything": [f"{ROOT}/**"]}
    return {kind: _expand(getattr(spec, kind), robot)
            for kind in ("publish", "subscribe", "serve", "query", "alive") if getattr(spec, kind)}


# ---------------------------------------------------------------------------
# Certificates (openssl)
# ---------------------------------------------------------------------------


def _openssl(*args: str, cwd: Path) -> str:
    exe = shutil.which("openssl")
    if exe is None:
        raise PalroError("openssl not found: install it (Debian: apt-get install openssl) to make certificates")
    r = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise PalroError(f"openssl {args[0]} failed: {last}")
    return r.stdout


def _san(hosts: list[str]) -> str:
    items = []
    for h in hosts:
        try:
            socket.inet_pton(socket.AF_INET6 if ":" in h else socket.AF_INET, h)
            items.append(f"IP:{h}")
        except OSError:
            items.append(f"DNS:{h}")
    return ",".join(dict.fromkeys(items))


def _make_ca(pki: Path, days: int) -> None:
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
             "-keyout", "ca.key", "-out", "ca.pem", "-days", str(days * 2), "-subj", "/O=palro/CN=palro CA",
             "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign",
             cwd=pki)
    os.chmod(pki / "ca.key", 0o600)


def _make_cert(pki: Path, rid: str, hosts: list[str], days: int, generation: int = 1) -> None:
    """A P-256 key and a certificate signed by the CA, as pki/<rid>.key and
    .pem, named common_name(rid, generation). Every certificate may serve
    and connect (a site's router connects to another's), and names its
    hosts so that a client verifies the router it connects to."""
    cn, name = rid, common_name(rid, generation)
    _openssl("genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", f"{cn}.key", cwd=pki)
    os.chmod(pki / f"{cn}.key", 0o600)
    _openssl("req", "-new", "-key", f"{cn}.key", "-subj", f"/O=palro/CN={name}", "-out", f"{cn}.csr", cwd=pki)
    ext = pki / f"{cn}.ext"
    ext.write_text("basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
                   "extendedKeyUsage=serverAuth,clientAuth\n" + f"subjectAltName={_san([cn, *hosts])}\n")
    serial = "0x" + os.urandom(16).hex()
    _openssl("x509", "-req", "-in", f"{cn}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-set_serial", serial,
             "-days", str(days), "-extfile", ext.name, "-out", f"{cn}.pem", cwd=pki)
    (pki / f"{cn}.csr").unlink()
    ext.unlink()


def _b64(path: Path) -> str:
    return base64.b64encode(path.read_bytes()).decode("ascii")


# ---------------------------------------------------------------------------
# zenoh configs
# ---------------------------------------------------------------------------


# Same as BusConfig's for a session without a file (see bus.TX_QUEUE_BATCHES):
# a config file replaces those defaults, so it must carry them itself.
_TX_QUEUE = {"size": {"real_time": 16, "data_high": 16}}


def _tls(pki: Path, cn: str, listen: bool) -> dict:
    tls = {"root_ca_certificate_base64": _b64(pki / "ca.pem"), "enable_mtls": True,
           "connect_private_key_base64": _b64(pki / f"{cn}.key"),
           "connect_certificate_base64": _b64(pki / f"{cn}.pem")}
    if listen:
        tls["listen_private_key_base64"] = tls["connect_private_key_base64"]
        tls["listen_certificate_base64"] = tls["connect_certificate_base64"]
    return tls


def _write_config(path: Path, header: list[str], conf: dict) -> None:
    # JSON is JSON5; full-line comments keep it readable by `load_own_config`.
    text = "".join(f"// {line}\n" for line in header) + json.dumps(conf, indent=2) + "\n"
    atomic_write_text(path, text)  # created 0600: the file holds a private key


def load_own_config(path: Path) -> dict | None:
    """A config this module wrote, as a dict (None for any other JSON5)."""
    try:
        text = Path(path).read_text()
        return json.loads("\n".join(line for line in text.splitlines() if not line.lstrip().startswith("//")))
    except (OSError, ValueError):
        return None


@dataclass
class Profile:
    """What `init` wrote."""

    dir: Path
    endpoint: str          # what clients connect to
    listen: str            # what the router listens on
    robots: list[str]
    roles: list[str]       # role ids (= certificate common names)
    reused_ca: bool

    def config(self, role: str, robot: str | None = None) -> Path:
        return config_path(self.dir, role, robot)


def config_path(directory: Path, role: str, robot: str | None = None) -> Path:
    """DIR/<role id>.json5; NotFound (with the command that makes it) if absent."""
    rid = "router" if role == "router" else role_id(role, robot)
    path = Path(directory) / f"{rid}.json5"
    if not path.is_file():
        hint = f" --robot {robot}" if robot else ""
        raise NotFound(f"no secure config {path}: run `palro secure init {directory}{hint}`")
    return path


def endpoint_host_port(endpoint: str) -> tuple[str, int] | None:
    m = re.match(r"^(?:tcp|tls)/\[?([^\]]+?)\]?:(\d+)(?:#.*)?$", endpoint)
    return (m.group(1), int(m.group(2))) if m else None


def router_listen(directory: Path, port: int | None = None) -> tuple[str, int]:
    """The router's endpoint from DIR/router.json5, on `port` if given."""
    path = config_path(directory, "router")
    own = load_own_config(path)
    try:
        listen = own["listen"]["endpoints"][0]
    except (TypeError, KeyError, IndexError):
        raise BadRequest(f"{path} has no listen endpoint: rerun `palro secure init {directory}`") from None
    hp = endpoint_host_port(listen)
    if hp is None:
        raise BadRequest(f"{path}: cannot read the port of {listen!r}")
    if port:
        listen = re.sub(r":\d+$", f":{port}", listen)
        return listen, port
    return listen, hp[1]


def _is_loopback(host: str) -> bool:
    return host in ("localhost", "::1") or host.startswith("127.")


def init(directory: Path, robots: list[str] | None = None, hosts: list[str] | None = None,
         port: int = DEFAULT_PORT, listen: str | None = None, days: int = DEFAULT_DAYS) -> Profile:
    """Write (or renew) the secure profile in `directory`.

    An existing CA is kept, so certificates made earlier stay valid and a
    robot can be added later; every role's certificate and config is
    written anew. `hosts` are the names and addresses clients use to reach
    the router (its certificate names them all; the first goes into the
    clients' configs); `listen` is the router's own endpoint.
    """
    robots = [check_chunk(r) for r in (robots or ["r1"])]
    hosts = list(dict.fromkeys(hosts or ["localhost"]))
    if not 0 < port < 65536:
        raise BadRequest(f"port {port} is not in 1..65535")
    if days < 1:
        raise BadRequest("certificates must be valid for at least 1 day")
    for h in hosts:
        if not re.match(r"^[A-Za-z0-9.\-:]{1,253}$", h):
            raise BadRequest(f"bad host {h!r}: a DNS name or an IP address")
    if listen is None:
        listen = f"tls/127.0.0.1:{port}" if all(_is_loopback(h) for h in hosts) else f"tls/0.0.0.0:{port}"
    if not listen.startswith("tls/"):
        raise BadRequest(f"the secure router listens on tls/ only, not {listen!r}")
    first = hosts[0]
    endpoint = f"tls/{'[' + first + ']' if ':' in first else first}:{port}"
    # Loopback names are always in the router's certificate: a client on the
    # router's machine can use them whatever --host says.
    cert_hosts = list(dict.fromkeys([*hosts, "localhost", "127.0.0.1"]))

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    pki = directory / "pki"
    pki.mkdir(exist_ok=True)
    os.chmod(pki, 0o700)
    reused = (pki / "ca.pem").is_file() and (pki / "ca.key").is_file()
    if not reused:
        _make_ca(pki, days)

    ids = ["router"] + [role_id(n, r) for n, s in ROLES.items() if n != "router"
                        for r in (robots if s.robot_bound else [None])]
    # Renewing keeps each role's generation (and a revocation): a key
    # rotated away does not come back by rerunning init.
    before = _issued(pki)
    issued = {rid: before.get(rid, {"generation": 1, "revoked": False}) for rid in ids}
    for rid in ids:
        _make_cert(pki, rid, cert_hosts if rid == "router" else [], days, issued[rid]["generation"])

    _write_router(directory, {"listen": {"endpoints": [listen]}}, robots, issued)
    for rid in ids[1:]:
        _write_role(directory, rid, endpoint)
    _save_issued(pki, robots, issued)
    os.chmod(pki / "ca.pem", 0o644)
    return Profile(directory, endpoint, listen, robots, ids, reused)


def _write_router(directory: Path, old: dict, robots: list[str], issued: dict[str, dict]) -> None:
    """router.json5 with the router's certificate and the ACL of `issued`;
    `old` is the router config it replaces (its listen endpoints are kept)."""
    _write_config(directory / "router.json5", [
        "palro secure profile: the router. Mutual TLS: clients without a certificate",
        "of this CA cannot join; default-deny access control by certificate common name.",
        f"Robots: {', '.join(robots)}. Made by `palro secure init`; rerun it to renew or add a robot,",
        "`palro secure rotate|revoke ROLE` to replace or refuse a role's key (`palro router` rereads it).",
    ], {
        "mode": "router",
        "listen": old["listen"],
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tls": _tls(directory / "pki", "router", listen=True), "tx": {"queue": _TX_QUEUE}}},
        "access_control": access_control(robots, issued),
    })


def _write_role(directory: Path, rid: str, endpoint: str) -> None:
    role = rid.split(".")[0]
    _write_config(directory / f"{rid}.json5", [
        f"palro secure profile: role {rid} ({ROLES[role].about}).",
        f"Use it with --zenoh-config (or PALRO_ZENOH_CONFIG); it connects to {endpoint}.",
    ], {
        "mode": "client",
        "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tls": _tls(directory / "pki", rid, listen=False), "tx": {"queue": _TX_QUEUE}}},
    })


# ---------------------------------------------------------------------------
# Rotation and revocation
# ---------------------------------------------------------------------------


ISSUED = "issued.json"


def _issued(pki: Path) -> dict[str, dict]:
    """pki/issued.json's roles; {} for a profile made before rotation
    existed (every certificate is then generation 1)."""
    try:
        return json.loads((pki / ISSUED).read_text())["roles"]
    except FileNotFoundError:
        return {}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise BadRequest(f"{pki / ISSUED} is damaged ({e}): rerun `palro secure init`") from None


def _save_issued(pki: Path, robots: list[str], issued: dict[str, dict]) -> None:
    atomic_write_text(pki / ISSUED, json.dumps({"robots": robots, "roles": issued}, indent=2, sort_keys=True) + "\n")


@dataclass
class Issued:
    """What `rotate` or `revoke` changed."""

    role_id: str
    common_name: str   # the certificate the router now admits ("" if revoked)
    generation: int
    config: Path       # the role's config (rotate wrote a new key into it)
    router_config: Path


def _profile_state(directory: Path) -> tuple[dict, list[str], dict[str, dict]]:
    """(router.json5 as a dict, the robots, issued) of an existing profile."""
    directory = Path(directory)
    router = load_own_config(config_path(directory, "router"))
    if router is None or "listen" not in router or "access_control" not in router:
        raise BadRequest(f"{directory / 'router.json5'} was not made by `palro secure init`: rerun it")
    pki = directory / "pki"
    if not ((pki / "ca.pem").is_file() and (pki / "ca.key").is_file()):
        raise NotFound(f"no CA in {pki}: rotating needs the profile's CA key (run it where `palro secure init` ran)")
    issued = _issued(pki)
    try:
        robots = json.loads((pki / ISSUED).read_text())["robots"]
    except (OSError, ValueError, KeyError):
        # A profile from before rotation: its robots are in the ACL's subjects.
        robots = sorted({s["id"].split(".", 1)[1] for s in router["access_control"]["subjects"] if "." in s["id"]})
    return router, robots, issued


def _resolve(role: str, robot: str | None, robots: list[str]) -> str:
    """ROLE (`coordinator`, or the id `coordinator.r1`) and --robot as a role
    id of this profile; a robot-bound role defaults to the only robot."""
    if "." in role and robot is None:
        role, robot = role.split(".", 1)
    spec = ROLES.get(role)
    if spec is not None and spec.robot_bound and robot is None and len(robots) == 1:
        robot = robots[0]
    rid = role_id(role, robot)
    if spec.robot_bound and robot not in robots:
        raise NotFound(f"robot {robot} is not in this profile ({', '.join(robots)}): "
                       f"add it with `palro secure init DIR --robot {robot}` and its other robots")
    return rid


def rotate(directory: Path, role: str, robot: str | None = None, days: int = DEFAULT_DAYS) -> Issued:
    """A new key and certificate for one role (the next generation), written
    into its config; router.json5 then admits only the new one. A revoked
    role is admitted again, with the new key."""
    directory = Path(directory)
    router, robots, issued = _profile_state(directory)
    rid = _resolve(role, robot, robots)
    config = directory / f"{rid}.json5"
    if rid != "router":
        own = load_own_config(config_path(directory, *rid.split(".", 1)))
        try:
            endpoint = own["connect"]["endpoints"][0]
        except (TypeError, KeyError, IndexError):
            raise BadRequest(f"{config} was not made by `palro secure init`: rerun it") from None
    if days < 1:
        raise BadRequest("certificates must be valid for at least 1 day")
    generation = issued.get(rid, {}).get("generation", 1) + 1
    pki = directory / "pki"
    hosts = []
    if rid == "router":  # the router keeps the names clients verify it by
        hosts = _cert_hosts(pki / "router.pem")
    _make_cert(pki, rid, hosts, days, generation)
    issued[rid] = {"generation": generation, "revoked": False}
    if rid != "router":
        _write_role(directory, rid, endpoint)
    _write_router(directory, router, robots, issued)
    _save_issued(pki, robots, issued)
    return Issued(rid, common_name(rid, generation), generation, config, directory / "router.json5")


def revoke(directory: Path, role: str, robot: str | None = None) -> Issued:
    """Refuse a role's certificate (every key it had) until it is rotated:
    router.json5's ACL no longer names it."""
    directory = Path(directory)
    router, robots, issued = _profile_state(directory)
    rid = _resolve(role, robot, robots)
    if rid == "router":
        raise BadRequest("the router's own certificate cannot be revoked: rotate it")
    state = issued.get(rid, {"generation": 1})
    issued[rid] = {"generation": state["generation"], "revoked": True}
    _write_router(directory, router, robots, issued)
    _save_issued(directory / "pki", robots, issued)
    return Issued(rid, "", state["generation"], directory / f"{rid}.json5", directory / "router.json5")


def _cert_hosts(pem: Path) -> list[str]:
    """The DNS names and addresses a certificate names (its SAN)."""
    out = _openssl("x509", "-in", pem.name, "-noout", "-ext", "subjectAltName", cwd=pem.parent)
    return [item.split(":", 1)[1].strip() for item in re.split(r",\s*", out.split("\n", 1)[-1].strip())
            if item.startswith(("DNS:", "IP Address:"))]
