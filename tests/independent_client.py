"""A robot client written only from proto/README.md and the .proto files.

It imports zenoh and bindings that protoc generated from the .proto files
into a directory of its own, and nothing from this repository. Run as
`python independent_client.py ENDPOINT BINDINGS_DIR`; prints one JSON line.
"""

import importlib.util
import json
import sys
import threading
import time

import zenoh

endpoint, bindings = sys.argv[1], sys.argv[2]


def load(name):
    spec = importlib.util.spec_from_file_location(name, f"{bindings}/palro/v1/{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


robot_pb2 = load("robot_pb2")
ENC = "application/protobuf;palro.v1."

conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")

report = {}
with zenoh.open(conf) as session:
    # 1. The description (empty query payload).
    replies = list(session.get("palro/r1/description", timeout=5))
    desc = robot_pb2.RobotDescription()
    desc.ParseFromString(replies[0].ok.payload.to_bytes())
    names = [j.name for j in desc.joints]
    lower = [j.lower for j in desc.joints]
    upper = [j.upper for j in desc.joints]
    report["joints"] = len(names)
    report["description_encoding"] = str(replies[0].ok.encoding)

    # 2. Watch the states.
    latest = {}
    cond = threading.Condition()

    def on_state(sample):
        msg = robot_pb2.JointState()
        msg.ParseFromString(sample.payload.to_bytes())
        with cond:
            latest["state"] = msg
            latest["count"] = latest.get("count", 0) + 1
            cond.notify_all()

    sub = session.declare_subscriber("palro/r1/joints/state", on_state)
    with cond:
        cond.wait_for(lambda: "state" in latest, timeout=5)
    start = list(latest["state"].position)

    def mode(value=None):
        # Setting is `mode/set` (a ModeRequest); reading is `mode/get` (no payload).
        if value is None:
            rep = list(session.get("palro/r1/mode/get", timeout=5))
        else:
            rep = list(session.get("palro/r1/mode/set", payload=robot_pb2.ModeRequest(mode=value).SerializeToString(),
                                   encoding=ENC + "ModeRequest", timeout=5))
        out = robot_pb2.ModeReply()
        out.ParseFromString(rep[0].ok.payload.to_bytes())
        return out.mode

    # 3. Follow, and move one arm joint.
    report["mode_set"] = mode(robot_pb2.MODE_FOLLOW)
    report["mode_read"] = mode()
    pub = session.declare_publisher("palro/r1/joints/target", encoding=ENC + "JointTarget",
                                    priority=zenoh.Priority.REAL_TIME,
                                    congestion_control=zenoh.CongestionControl.DROP, express=True)
    j = names.index("l_shoulder_pitch")
    goal = list(start)
    goal[j] = -1.2
    seq = 0

    def send(position):
        global seq
        seq += 1
        pub.put(robot_pb2.JointTarget(stamp_ns=time.time_ns(), seq=seq, position=position,
                                      source="independent").SerializeToString())

    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0:
        send(goal)
        time.sleep(0.02)
    report["arm_error"] = abs(latest["state"].position[j] - goal[j])

    # 4. Hostile targets: out of limits, NaN, wrong length, garbage bytes.
    beyond = list(goal)
    beyond[j] = lower[j] - 2.0
    k = names.index("head_pan")
    beyond[k] = upper[k] + 3.0
    worst_excess = 0.0
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.0:
        send(beyond)
        nan = list(goal)
        nan[k] = float("nan")
        send(nan)
        send(goal[:5])
        pub.put(b"\xff\x00garbage")
        pos = latest["state"].position
        worst_excess = max(worst_excess, max(max(lo - p, p - hi) for p, lo, hi in zip(pos, lower, upper)))
        time.sleep(0.02)
    report["worst_limit_excess"] = worst_excess
    report["head_pan_after_nan"] = latest["state"].position[k]
    report["head_pan_upper"] = upper[k]

    # 5. Targets stop: the pose holds.
    time.sleep(0.5)
    held = list(latest["state"].position)
    count_before = latest["count"]
    time.sleep(1.0)
    after = list(latest["state"].position)
    report["hold_drift"] = max(abs(a - b) for a, b in zip(held, after))
    report["still_streaming"] = latest["count"] - count_before
    sub.undeclare()

report["imported_project_code"] = sorted(
    m for m in sys.modules if m.split(".")[0] in ("palro", "palro_svc", "cli", "sim")
)
print(json.dumps(report))
