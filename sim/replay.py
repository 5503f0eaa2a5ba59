"""A recorded performance as an animated GIF (or MP4), rendered headless.

Kinematic replay: the joint angles are set directly (no physics) in a
private PyBullet DIRECT client, with the torso fixed at the standing height
of the HOME pose, so the feet of a standing performance are on the floor.
Leg motions that would move the torso (a squat, a turn on the hip yaws) show
the feet moving instead; pass `base_height` to lower the torso for a squat.

    from palro_svc.robot.palro import load_model
    from palro_sim.replay import render_animation, render_still

    model = load_model()
    render_animation(model, positions, times_s, "take.gif")  # (T, 20) rad, (T,) s
    render_still(model, model.home, "home.png")

Frames are sampled from the time series at `fps` (linear interpolation
between samples), drawn by the CPU tiny renderer from a fixed camera
(`palro_svc.robot.camera.Camera`, as the robot node's), and written atomically. A GIF
shares one palette over all frames and stores only what changed from the
frame before, so a 40 s take at 10 fps, 480x360 stays around a megabyte.
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
import pybullet as p
from PIL import Image

from palro_sim.scene import camera_rgb, joint_indices, load_urdf, make_ground
from palro_svc.robot.backend import RenderUnsupported
from palro_svc.robot.camera import Camera
from palro_svc.robot.model import RobotModel
from palro_svc.store_io import atomic_replace, atomic_write_bytes

# GIF delays are whole centiseconds and browsers slow anything under 2 cs
# down to 10 cs, so 50 fps is the ceiling.
MAX_FPS = 50.0
# Positions this far outside a joint's limits are taken for a unit mistake
# (degrees) rather than a servo overshoot (< 0.05 rad); nearer ones are clipped.
LIMIT_SLACK = 0.2  # rad
# Pillow keeps every GIF frame in memory until it writes the file; this caps
# that at ~1 GB (e.g. 5 min at 10 fps, 480x360).
MAX_PIXELS = 3000 * 480 * 360
# Frames spread over the take from which the shared GIF palette is built.
PALETTE_SAMPLES = 8
PALETTE_COLOURS = 255  # one index left free for "unchanged" (transparency)


def render_animation(
    model: RobotModel,
    positions: np.ndarray,
    times_s: np.ndarray,
    out_path: str | os.PathLike,
    fps: float = 10,
    width: int = 480,
    height: int = 360,
    yaw: float = 30,
    pitch: float = -15,
    distance: float = 1.0,
    base_height: float | None = None,
) -> Path:
    """Render the performance `positions` (T, N) rad at `times_s` (T,) s to
    `out_path`: `.gif` (Pillow), or `.mp4` when imageio-ffmpeg is installed.

    The camera is the robot node's (`Camera`): degrees, yaw 0 in front of
    the robot, +90 at its left; pitch < 0 looks down; `distance` m from a
    point 0.2 m above the floor. `base_height` is the torso centre's height above the
    floor, m (None: standing in HOME). Returns the path written.

    A GIF merges identical consecutive frames into one longer frame, so a
    take with pauses has fewer frames than `frame_times` but the same length.
    """
    out = Path(out_path)
    kind = _kind(out)
    camera = Camera(width, height, yaw, pitch, distance)
    q = _check_positions(model, positions)
    frames_t = frame_times(times_s, fps, len(q))
    if len(frames_t) * width * height > MAX_PIXELS:
        raise ValueError(
            f"{len(frames_t)} frames of {width}x{height} is too much for one animation: "
            "lower fps or the size, or cut the take"
        )
    poses = interpolate(q, np.asarray(times_s, dtype=float), frames_t)  # (F, N)
    with _Stage(model, base_height) as stage:
        def frames() -> Iterator[np.ndarray]:
            for pose in poses:
                yield stage.draw(pose, camera)

        if kind == "gif":
            sample = poses[np.unique(np.linspace(0, len(poses) - 1, PALETTE_SAMPLES).round().astype(int))]
            palette = _palette([stage.draw(x, camera) for x in sample])
            atomic_write_bytes(out, _gif(frames(), palette, _delays_ms(len(poses), fps)))
        else:
            _write_mp4(out, frames(), camera, fps)
    return out


def render_still(
    model: RobotModel,
    pose: Sequence[float],
    out_path: str | os.PathLike,
    width: int = 480,
    height: int = 360,
    yaw: float = 30,
    pitch: float = -15,
    distance: float = 1.0,
    base_height: float | None = None,
) -> Path:
    """One picture of the robot in `pose` (N,) rad, as PNG at `out_path`;
    the camera and `base_height` as in `render_animation`."""
    out = Path(out_path)
    if out.suffix.lower() != ".png":
        raise ValueError(f"a still is written as .png, not {out.suffix or 'no suffix'!r}")
    camera = Camera(width, height, yaw, pitch, distance)
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (model.n,):
        raise ValueError(f"a still takes one pose of {model.n} joint angles, got shape {pose.shape}")
    q = _check_positions(model, pose[None, :])
    with _Stage(model, base_height) as stage:
        rgb = stage.draw(q[0], camera)
    buf = io.BytesIO()
    Image.fromarray(rgb, "RGB").save(buf, format="PNG", optimize=True)
    atomic_write_bytes(out, buf.getvalue())
    return out


def standing_height(model: RobotModel) -> float:
    """The torso centre's height above the floor, m, at which the lowest
    point of the robot in HOME is on the floor: the default `base_height`."""
    with _Stage(model, None) as stage:
        return stage.base_height


# -- sampling -------------------------------------------------------------------

def frame_times(times_s: np.ndarray, fps: float, n_samples: int | None = None) -> np.ndarray:
    """(F,) s: the frame times of a take, every 1/fps from its first sample
    to its last (a single sample gives a single frame)."""
    t = np.asarray(times_s, dtype=float)
    if t.ndim != 1 or len(t) == 0:
        raise ValueError(f"times_s must be a non-empty 1-D array, got shape {t.shape}")
    if n_samples is not None and len(t) != n_samples:
        raise ValueError(f"times_s has {len(t)} values but positions has {n_samples} rows")
    if not np.all(np.isfinite(t)):
        raise ValueError("times_s holds NaN or infinite values")
    if np.any(np.diff(t) <= 0):
        raise ValueError("times_s must increase strictly")
    if not (math.isfinite(fps) and 0 < fps <= MAX_FPS):
        raise ValueError(f"fps must be within (0, {MAX_FPS:g}], got {fps}")
    count = int(math.floor((t[-1] - t[0]) * fps + 1e-9)) + 1
    return t[0] + np.arange(count) / fps


def interpolate(positions: np.ndarray, times_s: np.ndarray, at: np.ndarray) -> np.ndarray:
    """(F, N): `positions` (T, N) at `times_s` (T,), linearly interpolated at `at` (F,)."""
    if len(times_s) == 1:
        return np.repeat(positions, len(at), axis=0)
    # The sample interval of each frame time, and how far into it it lies.
    i = np.clip(np.searchsorted(times_s, at, side="right") - 1, 0, len(times_s) - 2)
    w = np.clip((at - times_s[i]) / (times_s[i + 1] - times_s[i]), 0.0, 1.0)[:, None]
    return (1.0 - w) * positions[i] + w * positions[i + 1]


# -- the stage: a private, physics-free PyBullet world ----------------------------

class _Stage:
    def __init__(self, model: RobotModel, base_height: float | None):
        if not model.urdf:
            raise ValueError("the robot model carries no URDF text to draw")
        if base_height is not None and not (math.isfinite(base_height) and base_height > 0):
            raise ValueError(f"base_height must be a positive height in m, got {base_height}")
        self._cid = p.connect(p.DIRECT)
        if self._cid < 0:
            raise RuntimeError("could not start a PyBullet client to render with")
        try:
            make_ground(self._cid)
            self._body = load_urdf(self._cid, model.urdf, fixed_base=True)
            self._joints = joint_indices(self._cid, self._body, model.names)
            z = self._standing_height(model.home) if base_height is None else float(base_height)
            p.resetBasePositionAndOrientation(self._body, [0, 0, z], [0, 0, 0, 1], physicsClientId=self._cid)
            self.base_height = z
        except BaseException:
            p.disconnect(physicsClientId=self._cid)
            raise

    def _standing_height(self, home: np.ndarray) -> float:
        """The torso height at which the lowest point of HOME is on the floor."""
        cid, body = self._cid, self._body
        self._pose(home)
        p.resetBasePositionAndOrientation(body, [0, 0, 1.0], [0, 0, 0, 1], physicsClientId=cid)
        lowest = min(
            p.getAABB(body, link, physicsClientId=cid)[0][2]
            for link in range(-1, p.getNumJoints(body, physicsClientId=cid))
        )
        return 1.0 - lowest

    def _pose(self, q: np.ndarray) -> None:
        for j, x in zip(self._joints, q):
            p.resetJointState(self._body, j, float(x), 0.0, physicsClientId=self._cid)

    def draw(self, q: np.ndarray, camera: Camera) -> np.ndarray:
        """(H, W, 3) uint8: the robot in pose `q`."""
        self._pose(q)
        return camera_rgb(self._cid, (0.0, 0.0), camera)

    def __enter__(self) -> "_Stage":
        return self

    def __exit__(self, *exc) -> None:
        p.disconnect(physicsClientId=self._cid)


# -- checks -----------------------------------------------------------------------

def _kind(out: Path) -> str:
    suffix = out.suffix.lower()
    if suffix == ".gif":
        return "gif"
    if suffix == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise RenderUnsupported(
                "writing MP4 needs imageio-ffmpeg (pip install imageio-ffmpeg); a .gif needs nothing more"
            ) from None
        return "mp4"
    raise ValueError(f"an animation is written as .gif or .mp4, not {out.suffix or 'no suffix'!r}")


def _check_positions(model: RobotModel, positions: np.ndarray) -> np.ndarray:
    """(T, N) float, clipped to the joint limits; a ValueError for the wrong
    shape, NaN or values far outside the limits."""
    q = np.asarray(positions, dtype=float)
    if q.ndim != 2 or q.shape[0] == 0 or q.shape[1] != model.n:
        raise ValueError(f"positions must be (T, {model.n}) joint angles in rad, got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        rows = np.flatnonzero(~np.all(np.isfinite(q), axis=1))
        raise ValueError(f"positions hold NaN or infinite values (first in row {rows[0]})")
    lo, hi = model.lower, model.upper
    over = np.maximum(q - hi, lo - q).max(axis=0)  # (N,) worst excursion per joint
    if np.any(over > LIMIT_SLACK):
        k = int(np.argmax(over))
        raise ValueError(
            f"{model.names[k]} goes {over[k]:.2f} rad outside its limits "
            f"[{lo[k]:g}, {hi[k]:g}]: are the positions in degrees?"
        )
    return np.clip(q, lo, hi)


# -- writers ------------------------------------------------------------------------

def _delays_ms(count: int, fps: float) -> list[int]:
    """Frame delays in whole centiseconds (as GIF stores them) whose running
    sum stays on the 1/fps clock, so a long take does not drift."""
    edges = np.round(np.arange(count + 1) * 100.0 / fps).astype(int)
    return [int(10 * max(d, 1)) for d in np.diff(edges)]


def _palette(samples: list[np.ndarray]) -> Image.Image:
    """One palette for the whole animation, from sample frames: a shared
    palette keeps colours steady and lets unchanged pixels stay unchanged."""
    strip = Image.fromarray(np.concatenate(samples, axis=0), "RGB")
    return strip.quantize(colors=PALETTE_COLOURS, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)


def _gif(frames: Iterator[np.ndarray], palette: Image.Image, delays_ms: list[int]) -> bytes:
    # No dithering: the renderer's flat shading quantises cleanly, and dither
    # noise would make every frame differ everywhere.
    images = [
        Image.fromarray(rgb, "RGB").quantize(palette=palette, dither=Image.Dither.NONE) for rgb in frames
    ]
    buf = io.BytesIO()
    images[0].save(
        buf, format="GIF", save_all=True, append_images=images[1:], duration=delays_ms,
        loop=0, optimize=True, disposal=1,
    )
    return buf.getvalue()


def _write_mp4(out: Path, frames: Iterator[np.ndarray], camera: Camera, fps: float) -> None:
    import imageio_ffmpeg

    with atomic_replace(out, suffix=".mp4") as tmp:
        # H.264 in yuv420p wants even sizes; a block of 2 pads at most a pixel.
        writer = imageio_ffmpeg.write_frames(
            str(tmp), (camera.width, camera.height), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
            macro_block_size=2, ffmpeg_log_level="error",
        )
        writer.send(None)
        try:
            for rgb in frames:
                writer.send(np.ascontiguousarray(rgb))
        finally:
            writer.close()


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m palro_sim.replay TAKE.npz OUT.gif`: render in a process of its own.

    TAKE.npz holds `positions` (T, N) rad, `times` (T,) s, and the robot's
    `urdf` text and joint `names`; a caller that must keep its own timing
    (the take, while the robot performs) hands the rendering over this way.
    """
    import argparse

    ap = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    ap.add_argument("take", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--height", type=int, default=360)
    args = ap.parse_args(argv)
    with np.load(args.take) as take:
        model = RobotModel.from_urdf(str(take["urdf"]), "replay", order=[str(n) for n in take["names"]])
        render_animation(model, take["positions"], take["times"], args.out, fps=args.fps,
                         width=args.width, height=args.height)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
