"""The camera a robot is drawn from: one value, from the render request to the renderer."""

from __future__ import annotations

import math
from dataclasses import dataclass

from palro.v1 import robot_pb2

# Pixels: below this a picture shows nothing; above it one frame costs seconds.
MIN_SIZE = 16
MAX_SIZE = (1920, 1080)


@dataclass(frozen=True)
class Camera:
    """A camera orbiting the point 0.2 m above the floor under the torso
    (mid-height of the standing robot), looking at it.

    Degrees: yaw 0 looks at the robot from the front of its starting heading
    (+x), +90 from its left side, -90 from its right; pitch < 0 looks down
    from above. `distance` in m, `width` x `height` in pixels. A value out of
    range is a ValueError when the camera is made."""

    width: int = 640
    height: int = 480
    yaw: float = 30.0
    pitch: float = -15.0
    distance: float = 1.0

    def __post_init__(self):
        w, h = self.width, self.height
        if int(w) != w or int(h) != h:
            raise ValueError(f"render size {w}x{h}: width and height must be whole pixels")
        if not (MIN_SIZE <= w <= MAX_SIZE[0] and MIN_SIZE <= h <= MAX_SIZE[1]):
            raise ValueError(f"render size {w}x{h}: at least {MIN_SIZE}x{MIN_SIZE} and at most "
                             f"{MAX_SIZE[0]}x{MAX_SIZE[1]}")
        if not all(math.isfinite(v) for v in (self.yaw, self.pitch, self.distance)) or self.distance <= 0:
            raise ValueError("yaw and pitch must be finite degrees and distance a positive length")
        # Whole pixels as int, so that a 640.0 from a float field sizes arrays.
        object.__setattr__(self, "width", int(w))
        object.__setattr__(self, "height", int(h))

    @classmethod
    def from_request(cls, req: robot_pb2.RenderRequest) -> "Camera":
        """The camera a RenderRequest asks for; a field left out keeps its
        default (yaw and pitch may be 0, so they are set only when present)."""
        d = cls.__dataclass_fields__
        return cls(
            width=req.width or d["width"].default,
            height=req.height or d["height"].default,
            yaw=req.yaw if req.HasField("yaw") else d["yaw"].default,
            pitch=req.pitch if req.HasField("pitch") else d["pitch"].default,
            distance=req.distance or d["distance"].default,
        )
