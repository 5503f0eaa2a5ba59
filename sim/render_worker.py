"""Renders the emulated robot in a process of its own.

PyBullet holds the GIL for the whole of `getCameraImage` (a 1920×1080 frame
by the CPU tiny renderer takes ~0.6 s), so a render on any thread of the
emulator's process stops its control loop and its state stream for that
long. The emulator therefore hands a snapshot of the robot (joint angles and
the torso's pose) to this worker, which keeps its own PyBullet client with
the same URDF, poses it and draws it.

Protocol on stdin/stdout, one frame each way per request: a 4-byte
big-endian length, then that many bytes. The first frame to the worker is a
JSON object `{"urdf": ..., "names": [...], "fixed_base": bool}`; every later
one is a JSON request `{"q": [...], "base": [x, y, z], "orn": [x, y, z, w],
"camera": {the fields of palro_svc.robot.camera.Camera}}`. Each reply is a JSON header
frame `{"ok": true}` or `{"ok": false, "error": "..."}`, followed on success
by a frame holding the PNG.
"""

from __future__ import annotations

import io
import json
import sys

from palro_sim.render_process import read_frame, write_frame
from palro_svc.robot.camera import Camera


def main() -> int:
    from palro_svc.realtime import BACKGROUND_NICE, lower_priority

    # Work that can wait: the robot's control loop and its clients first.
    lower_priority(BACKGROUND_NICE)
    import pybullet as p
    from PIL import Image

    from palro_sim.scene import camera_rgb, joint_indices, load_urdf, make_ground

    inp, out = sys.stdin.buffer, sys.stdout.buffer
    first = read_frame(inp)
    if first is None:
        return 1
    setup = json.loads(first)
    cid = p.connect(p.DIRECT)
    make_ground(cid)
    body = load_urdf(cid, setup["urdf"], fixed_base=bool(setup.get("fixed_base")))
    joints = joint_indices(cid, body, setup["names"])
    while (frame := read_frame(inp)) is not None:
        try:
            req = json.loads(frame)
            for j, q in zip(joints, req["q"]):
                p.resetJointState(body, j, float(q), 0.0, physicsClientId=cid)
            p.resetBasePositionAndOrientation(body, req["base"], req["orn"], physicsClientId=cid)
            rgb = camera_rgb(cid, req["base"][:2], Camera(**req["camera"]))
            buf = io.BytesIO()
            Image.fromarray(rgb, "RGB").save(buf, format="PNG")
        except Exception as exc:  # reported to the emulator, which answers the query with it
            write_frame(out, json.dumps({"ok": False, "error": f"{type(exc).__name__}: {exc}"}).encode())
            continue
        write_frame(out, b'{"ok": true}')
        write_frame(out, buf.getvalue())
    p.disconnect(physicsClientId=cid)
    return 0


if __name__ == "__main__":
    sys.exit(main())
