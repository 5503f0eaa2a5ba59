"""Every queryable of the contract, fuzzed: no reply is ever `internal`.

The queryables and their request messages are read from proto/README.md's
key tables (so a key added there is fuzzed too, and a table naming a message
that does not exist fails here). A whole stack (router, sim, recorder,
trainer, generator, coordinator, listener, with takes and a model) gets, on
each key: payloads that do not decode, random bytes up to 1 MB, and valid
messages with extreme values (huge and odd strings, NaN and ±inf, negative
and huge numbers, unknown enum values, long repeated fields), one field at
a time. A malformed request is the client's fault: `bad_request` (or
another code of the contract), never `internal`, never silence; and every
service is alive afterwards and answers a valid request.
"""

from __future__ import annotations

import importlib
import math
import re

import numpy as np
import pytest
from google.protobuf.descriptor import FieldDescriptor as FD

from palro.v1 import common_pb2
from palro_svc import bus
from palro_svc.errors import ERROR_CODES
from tests.conftest import ROOT, Stack, wait_for
from tests.learn_helpers import put_choreo_takes, start_learning_stack, train

ROBOT = "r1"
TAKES = ["exp1_a_turn_left_shake_hands", "exp1_d_raise_left_hand_pose"]
PB2 = [importlib.import_module(f"palro.v1.{m}_pb2")
       for m in ("common", "robot", "recorder", "trainer", "generator", "coordinator", "voice")]
_ROW = re.compile(r"^\|\s*`(palro/[^`]+)`\s*\|\s*queryable\s*\|(.*)$")


def message_class(name: str):
    for mod in PB2:
        if name in mod.DESCRIPTOR.message_types_by_name:
            return getattr(mod, name)
    return None


def contract_queryables() -> dict[str, type | None]:
    """key (with <robot> = r1) -> request message class, from proto/README.md;
    None where the contract says the payload is ignored."""
    out = {}
    for line in (ROOT / "proto" / "README.md").read_text().splitlines():
        m = _ROW.match(line)
        if not m:
            continue
        key = m.group(1).replace("<robot>", ROBOT)
        messages = re.search(r"`?([^`|]*?)`?\s*→\s*`(\w+)`", m.group(2))
        assert messages, f"no `Request` → `Reply` in the row of {key}"
        req, rep = messages.group(1).strip(), messages.group(2)
        assert message_class(rep) is not None, f"{key}: the reply {rep} is no palro.v1 message"
        if req.startswith("any payload"):
            out[key] = None
            continue
        cls = message_class(req)
        assert cls is not None, f"{key}: the request {req} is no palro.v1 message"
        out[key] = cls
    return out


def test_the_contract_names_a_real_message_for_every_queryable():
    q = contract_queryables()
    assert len(q) >= 29
    assert q[f"palro/{ROBOT}/mode/get"] is None  # any payload is ignored
    assert q[f"palro/{ROBOT}/takes/get"].__name__ == "TakeRef"


# -- payloads -----------------------------------------------------------------

UNDECODABLE = {
    "0xff": b"\xff",
    "truncated varint": b"\x08\xff",
    "length past the end": b"\x12\x05ab",
    "wire type 7": b"\x0f\x01",
    "field number 0": b"\x00\x01",
    "unclosed group": b"\x0b",
    "a string of invalid UTF-8": b"\x0a\x02\xc3\x28",
}

HUGE = 100_000
STRINGS = {"empty": "", "huge": "x" * HUGE, "9x5000": "9" * 5000, "superscript two": "²",
           "slashes": "../../etc", "nul": "a\0b", "wildcard": "**", "latest": "latest", "-1": "-1",
           "zero": "0", "emoji": "🤖" * 100}
DOUBLES = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf, "-1e308": -1e308, "1e308": 1e308, "-1": -1.0,
           "tiny": 5e-324}
INT_LIMITS = {
    FD.TYPE_INT32: (-2**31, 2**31 - 1), FD.TYPE_SINT32: (-2**31, 2**31 - 1), FD.TYPE_SFIXED32: (-2**31, 2**31 - 1),
    FD.TYPE_INT64: (-2**63, 2**63 - 1), FD.TYPE_SINT64: (-2**63, 2**63 - 1), FD.TYPE_SFIXED64: (-2**63, 2**63 - 1),
    FD.TYPE_UINT32: (0, 2**32 - 1), FD.TYPE_FIXED32: (0, 2**32 - 1),
    FD.TYPE_UINT64: (0, 2**64 - 1), FD.TYPE_FIXED64: (0, 2**64 - 1),
}


def scalar_values(field) -> dict[str, object]:
    t = field.type
    if t == FD.TYPE_STRING:
        return STRINGS
    if t == FD.TYPE_BYTES:
        return {"empty": b"", "huge": b"\0" * HUGE}
    if t in (FD.TYPE_DOUBLE, FD.TYPE_FLOAT):
        return DOUBLES if t == FD.TYPE_DOUBLE else {k: v for k, v in DOUBLES.items() if abs(v) < 1e38 or
                                                    not math.isfinite(v)}
    if t == FD.TYPE_BOOL:
        return {"true": True}
    if t == FD.TYPE_ENUM:
        top = max(v.number for v in field.enum_type.values)
        return {"unknown enum": top + 1000, "negative enum": -1}
    lo, hi = INT_LIMITS[t]
    vals = {"max": hi, "min": lo, "one": 1}
    if lo < 0:
        vals["-1"] = -1
    return vals


def extreme_messages(cls, base=None):
    """(description, message): the base message with one field set to an
    extreme value, for every field; nested messages filled the same way."""
    base = base if base is not None else cls()
    for field in cls.DESCRIPTOR.fields:
        if field.type == FD.TYPE_MESSAGE:
            sub = message_class(field.message_type.name)
            if sub is None:
                continue
            for desc, inner in extreme_messages(sub):
                msg = cls()
                msg.CopyFrom(base)
                target = getattr(msg, field.name)
                (target.add() if field.is_repeated else target).CopyFrom(inner)
                yield f"{field.name}.{desc}", msg
            continue
        for desc, value in scalar_values(field).items():
            msg = cls()
            msg.CopyFrom(base)
            if field.is_repeated:
                getattr(msg, field.name).extend([value] * (1 if isinstance(value, (str, bytes)) else 10_000))
            else:
                setattr(msg, field.name, value)
            yield f"{field.name}={desc}", msg


def payloads(cls, base=None):
    """(description, bytes) for one key."""
    for desc, raw in UNDECODABLE.items():
        yield f"undecodable: {desc}", raw
    rng = np.random.default_rng(20)
    for n in (1, 7, 64, 4096, 1 << 20):
        yield f"random {n} bytes", rng.bytes(n)
    if cls is not None:
        for desc, msg in extreme_messages(cls, base):
            yield desc, msg.SerializeToString()


# -- the stack ------------------------------------------------------------------

@pytest.fixture(scope="module")
def full(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fuzz")
    stack = Stack(tmp)
    try:
        start_learning_stack(stack, "sim", "recorder", "trainer")
        put_choreo_takes(stack, TAKES, seconds=2.0)
        stack.model = train(stack, TAKES, iterations=20)
        spool = tmp / "spool"
        spool.mkdir()
        stack.start("listen", "--watch", str(spool), name="listener")
        start_learning_stack(stack, "generator", "coordinator")
        with bus.open_session(stack.bus_config()) as s:
            wait_for(lambda: bus.alive_keys(s, f"palro/{ROBOT}/alive/listener"), 60, 0.2, "the listener")
        yield stack
    finally:
        stack.close()


def ask(session, key: str, payload: bytes, timeout: float = 30.0) -> tuple[str, str]:
    """("ok", "") or (error code, message) or ("no answer", "")."""
    for reply in session.get(key, payload=payload, timeout=timeout):
        if reply.ok is not None:
            return "ok", ""
        raw = reply.err.payload.to_bytes()
        err = common_pb2.Error()
        try:
            err.ParseFromString(raw)
        except Exception:
            return "undecodable error", raw[:200].decode("utf-8", "replace")
        return err.code, err.message
    return "no answer", ""


VALID = {  # a request every service must still answer afterwards
    f"palro/{ROBOT}/description": common_pb2.Empty(),
    f"palro/{ROBOT}/mode/get": common_pb2.Empty(),
    f"palro/{ROBOT}/recorder/status": common_pb2.Empty(),
    f"palro/{ROBOT}/takes/list": common_pb2.Empty(),
    "palro/trainer/jobs": common_pb2.Empty(),
    "palro/models/list": common_pb2.Empty(),
    f"palro/{ROBOT}/generator/state": common_pb2.Empty(),
    f"palro/{ROBOT}/coordinator/tasks": common_pb2.Empty(),
    f"palro/{ROBOT}/voice/vocabulary": common_pb2.Empty(),
}


def bases(stack) -> dict:
    """Valid requests to mutate, so the extremes get past the first check,
    for keys where a valid request changes nothing that matters here."""
    from palro.v1 import generator_pb2, recorder_pb2, trainer_pb2

    return {
        f"palro/{ROBOT}/generator/play": generator_pb2.PlayRequest(model_id=stack.model, primitives=["1"]),
        f"palro/{ROBOT}/takes/get": recorder_pb2.TakeRef(name=TAKES[0]),
        "palro/models/info": trainer_pb2.ModelRef(model_id=stack.model),
        "palro/trainer/job": trainer_pb2.JobRef(),
    }


@pytest.mark.timeout(900)
def test_no_payload_gets_an_internal_error_and_every_service_survives(full):
    queryables = contract_queryables()
    base = bases(full)
    bad: list[str] = []
    counts: dict[str, int] = {}
    with bus.open_session(full.bus_config()) as s:
        for key, cls in queryables.items():
            for desc, raw in payloads(cls, base.get(key)):
                code, message = ask(s, key, raw)
                counts[code] = counts.get(code, 0) + 1
                if code == "ok" or code in ERROR_CODES and code != "internal":
                    if key.endswith("/mode/get") and code != "ok":
                        bad.append(f"{key} [{desc}]: {code} {message} (mode/get ignores any payload)")
                    continue
                bad.append(f"{key} [{desc}]: {code} {message[:200]}")
        # Whatever the fuzz started ends here.
        for key in (f"palro/{ROBOT}/recorder/stop", f"palro/{ROBOT}/coordinator/stop",
                    f"palro/{ROBOT}/generator/stop"):
            ask(s, key, b"")
        for svc in full.services:
            assert svc.proc.poll() is None, f"{svc.args[0]} died:\n{svc.log[-3000:]}"
        for key, req in VALID.items():
            code, message = ask(s, key, req.SerializeToString(), timeout=10)
            assert code == "ok", f"{key} after the fuzz: {code} {message}"
    print("replies by code:", counts)
    assert not bad, f"{len(bad)} bad replies:\n" + "\n".join(bad[:60])


def role_rows() -> list[str]:
    """The rights of every certificate identity as proto/README.md's rows,
    from the table the router's access control is generated from."""
    from palro_svc.bus import secure

    def cell(keys):
        return ", ".join(f"`{k.removeprefix('palro/')}`" for k in keys) or "—"

    rows = []
    for name, spec in secure.ROLES.items():
        cn = f"{name}.<robot>" if spec.robot_bound else name
        rights = secure.rights_of(name, "<robot>")
        if "everything" in rights:
            rows.append(f"| `{cn}` | everything on `palro/**` | | | | |")
            continue
        rows.append(f"| `{cn}` | " + " | ".join(cell(rights.get(kind, []))
                                               for kind in ("publish", "subscribe", "serve", "query", "alive")) + " |")
    return rows


def test_the_contract_lists_every_identitys_rights_as_the_router_enforces_them():
    page = (ROOT / "proto" / "README.md").read_text().splitlines()
    missing = [row for row in role_rows() if row not in page]
    assert not missing, "proto/README.md's role table differs from palro_svc.bus.secure.ROLES:\n" + "\n".join(missing)
