"""The PyBullet scene shared by the emulator, its render worker and the replay:
the floor, the robot loaded from its URDF text, its joints by name, and a
camera picture. Every call names its physics client (`cid`)."""

from __future__ import annotations

import os
import tempfile
from typing import Sequence

import numpy as np
import pybullet as p

from palro_svc.robot.camera import Camera

# The camera looks at this height above the floor: mid-height of the standing robot, m.
CAMERA_TARGET_Z = 0.2


def make_ground(cid: int) -> int:
    """The floor: a true plane for contact (no edges to fall off), drawn as a
    thin box because the tiny renderer draws boxes reliably."""
    col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
    vis = p.createVisualShape(
        p.GEOM_BOX, halfExtents=[3.0, 3.0, 0.001], rgbaColor=[0.55, 0.6, 0.55, 1.0],
        visualFramePosition=[0, 0, -0.001], physicsClientId=cid,
    )
    return p.createMultiBody(0, col, vis, [0, 0, 0], physicsClientId=cid)


def load_urdf(cid: int, urdf: str, *, fixed_base: bool) -> int:
    """Load a robot from its URDF text, 1 m up; returns the body id."""
    # loadURDF wants a file; the model's text is the truth (it may have
    # come over the bus), so write it out rather than trusting a path.
    fd, path = tempfile.mkstemp(suffix=".urdf", prefix="palro_")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(urdf)
        # Inertia from the file: otherwise PyBullet recomputes it from the
        # collision shapes and ignores the servo-inertia floor.
        flags = p.URDF_USE_INERTIA_FROM_FILE | p.URDF_MAINTAIN_LINK_ORDER
        body = p.loadURDF(
            path, [0, 0, 1.0], [0, 0, 0, 1], useFixedBase=fixed_base,
            flags=flags, physicsClientId=cid,
        )
    finally:
        os.unlink(path)
    if body < 0:
        raise RuntimeError("PyBullet could not load the robot URDF")
    return body


def joint_indices(cid: int, body: int, names: Sequence[str]) -> list[int]:
    """PyBullet's joint index of each name, in the order given."""
    by_name = {}
    for i in range(p.getNumJoints(body, physicsClientId=cid)):
        by_name[p.getJointInfo(body, i, physicsClientId=cid)[1].decode()] = i
    missing = [n for n in names if n not in by_name]
    if missing:
        raise ValueError(f"URDF lacks joints: {', '.join(missing)}")
    return [by_name[n] for n in names]


def camera_rgb(cid: int, xy: Sequence[float], camera: Camera) -> np.ndarray:
    """(H, W, 3) uint8: `camera` orbiting the point (x, y, CAMERA_TARGET_Z),
    drawn by the CPU tiny renderer."""
    width, height = camera.width, camera.height
    view = p.computeViewMatrixFromYawPitchRoll(
        # PyBullet's yaw 0 sits on -y (the robot's right side).
        cameraTargetPosition=[float(xy[0]), float(xy[1]), CAMERA_TARGET_Z], distance=float(camera.distance),
        yaw=float(camera.yaw) + 90.0, pitch=float(camera.pitch), roll=0.0, upAxisIndex=2, physicsClientId=cid,
    )
    proj = p.computeProjectionMatrixFOV(
        fov=45.0, aspect=width / height, nearVal=0.01, farVal=20.0, physicsClientId=cid,
    )
    _, _, rgba, _, _ = p.getCameraImage(
        width, height, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=cid,
    )
    return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]
