"""Rendering a recorded performance to a GIF (sim/replay.py), headless.

They protect what a person looking at a take relies on: one frame per 1/fps
of the take at the size asked for, a picture that moves when the robot
does, a file that is either whole or absent, and a clear error instead of a
strange animation when the input is wrong.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from PIL import Image, ImageSequence

from palro_svc.robot.backend import RenderUnsupported
from palro_sim import humanoid
from palro_sim.replay import frame_times, interpolate, render_animation, render_still, standing_height

W, H = 160, 120  # small frames keep the tests quick; the code path is the same
HAS_FFMPEG = importlib.util.find_spec("imageio_ffmpeg") is not None


@pytest.fixture(scope="module")
def model():
    return humanoid.load_model()


def waving(model, seconds=2.0, rate_hz=100.0):
    """A take at `rate_hz`: the left arm swings forward and up and back."""
    t = np.arange(int(round(seconds * rate_hz)) + 1) / rate_hz
    q = np.tile(model.home, (len(t), 1))
    q[:, model.index("l_shoulder_pitch")] = -1.4 + 1.4 * np.cos(2 * np.pi * 0.5 * t)
    return q, t


def frames_of(path):
    with Image.open(path) as im:
        return [
            (np.asarray(f.convert("RGB"), dtype=np.int16), f.info["duration"])
            for f in ImageSequence.Iterator(im)
        ]


@pytest.mark.timeout(30)
def test_gif_has_one_frame_per_tick_of_the_take_at_the_requested_size(model, tmp_path):
    q, t = waving(model, seconds=2.0)
    out = render_animation(model, q, t, tmp_path / "take.gif", fps=10, width=W, height=H)
    assert out == tmp_path / "take.gif"
    with Image.open(out) as im:
        assert im.format == "GIF" and im.size == (W, H)
        assert im.n_frames == 21  # 0.0, 0.1, ... 2.0 s
    frames = frames_of(out)
    assert sum(d for _, d in frames) == 21 * 100  # ms: the take's length, one tick per frame
    assert [p.name for p in tmp_path.iterdir()] == ["take.gif"], "a temporary file was left behind"


@pytest.mark.timeout(30)
def test_frames_change_where_the_arm_moves_and_match_a_still_of_the_same_pose(model, tmp_path):
    q, t = waving(model, seconds=1.0)
    out = render_animation(model, q, t, tmp_path / "take.gif", fps=10, width=W, height=H)
    frames = [f for f, _ in frames_of(out)]
    moved = [np.abs(b - a).max(axis=2) > 30 for a, b in zip(frames, frames[1:])]
    assert all(m.sum() > 0 for m in moved), "consecutive frames should differ while the arm swings"
    assert max(m.sum() for m in moved) > 100
    # The change is the arm, not the whole picture (the camera is fixed).
    assert max(m.mean() for m in moved) < 0.2
    # Palette quantisation leaves the picture as the renderer drew it.
    pose = interpolate(q, t, frame_times(t, 10))[5]
    still = np.asarray(Image.open(render_still(model, pose, tmp_path / "f5.png", width=W, height=H)), np.int16)
    assert np.abs(frames[5] - still[..., :3]).mean() < 1.0


@pytest.mark.timeout(30)
def test_a_robot_standing_still_is_one_long_frame(model, tmp_path):
    t = np.array([0.0, 1.5])
    q = np.tile(model.home, (2, 1))
    out = render_animation(model, q, t, tmp_path / "still.gif", fps=10, width=W, height=H)
    frames = frames_of(out)
    assert len(frames) == 1 and frames[0][1] == 1600  # 16 ticks merged, length kept


@pytest.mark.timeout(30)
def test_frames_sample_the_take_at_fps_between_its_samples():
    t = np.array([1.0, 1.5, 3.0])
    assert frame_times(t, 4) == pytest.approx(1.0 + np.arange(9) * 0.25)
    q = np.array([[0.0], [1.0], [4.0]])
    got = interpolate(q, t, np.array([1.0, 1.25, 1.5, 2.25, 3.0]))
    assert got[:, 0] == pytest.approx([0.0, 0.5, 1.0, 2.5, 4.0])


@pytest.mark.timeout(30)
def test_the_feet_stand_on_the_floor_unless_base_height_says_otherwise(model, tmp_path):
    """Seen from the side at hip height: 2 cm higher the soles float above
    the floor, 2 cm lower the floor hides them."""
    def rows(name, **kw):
        png = render_still(model, model.home, tmp_path / f"{name}.png", yaw=90.0, pitch=0.0, **kw)
        rgb = np.asarray(Image.open(png).convert("RGB"), dtype=float)
        r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
        limbs = ((b > r + 60) & (b > g + 30)) | ((r > g + 60) & (r > b + 60))  # blue or red
        found = np.flatnonzero(limbs.any(axis=1))
        return found.min(), found.max()  # top and bottom of the coloured limbs

    z = standing_height(model)
    assert 0.2 < z < 0.3
    top, bottom = rows("standing")
    assert rows("explicit", base_height=z) == (top, bottom)
    float_top, float_bottom = rows("floating", base_height=z + 0.02)
    sunk_top, sunk_bottom = rows("sunk", base_height=z - 0.02)
    assert float_bottom < bottom - 5 and float_top < top - 5  # lifted whole
    # Lowered: the head comes down, yet the lowest colour seen goes up, as
    # the floor in front hides the feet.
    assert sunk_top > top + 5 and sunk_bottom < bottom


@pytest.mark.timeout(30)
def test_still_is_a_png_of_the_requested_size_with_both_sides_in_view(model, tmp_path):
    out = render_still(model, model.home, tmp_path / "home.png", width=W, height=H)
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size == (W, H)
        rgb = np.asarray(im.convert("RGB"), dtype=float)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    assert np.sum((b > r + 60) & (b > g + 30)) > 20  # left limbs, blue
    assert np.sum((r > g + 60) & (r > b + 60)) > 20  # right limbs, red


def _bad_inputs(model):
    q, t = waving(model, seconds=0.5)
    nan_q = q.copy()
    nan_q[7, 3] = np.nan
    nan_t = t.copy()
    nan_t[2] = np.nan
    degrees = np.degrees(q)
    return {
        "positions 1-D": (q[:, 0], t, {}, "positions must be"),
        "positions with 19 joints": (q[:, :19], t, {}, r"\(T, 20\)"),
        "no samples": (q[:0], t[:0], {}, "positions must be"),
        "times of another length": (q, t[:-1], {}, "rows"),
        "times 2-D": (q, t[:, None], {}, "1-D"),
        "NaN position": (nan_q, t, {}, "NaN"),
        "NaN time": (q, nan_t, {}, "NaN"),
        "times going back": (q, t[::-1].copy(), {}, "increase"),
        "degrees": (degrees, t, {}, "degrees"),
        "fps 0": (q, t, {"fps": 0}, "fps"),
        "fps NaN": (q, t, {"fps": float("nan")}, "fps"),
        "tiny picture": (q, t, {"width": 8}, "size"),
        "distance 0": (q, t, {"distance": 0.0}, "distance"),
        "base under the floor": (q, t, {"base_height": -0.1}, "base_height"),
    }


@pytest.mark.timeout(30)
@pytest.mark.parametrize("case", list(_bad_inputs(humanoid.load_model())))
def test_bad_input_is_a_value_error_and_writes_nothing(model, tmp_path, case):
    q, t, kw, match = _bad_inputs(model)[case]
    kw = {"width": W, "height": H, **kw}
    with pytest.raises(ValueError, match=match):
        render_animation(model, q, t, tmp_path / "take.gif", **kw)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.timeout(30)
def test_bad_still_pose_or_file_kind_is_a_value_error(model, tmp_path):
    with pytest.raises(ValueError, match="one pose of 20"):
        render_still(model, model.home[:5], tmp_path / "x.png")
    with pytest.raises(ValueError, match="NaN"):
        render_still(model, np.full(model.n, np.nan), tmp_path / "x.png")
    with pytest.raises(ValueError, match=".png"):
        render_still(model, model.home, tmp_path / "x.jpg")
    q, t = waving(model, seconds=0.2)
    with pytest.raises(ValueError, match=".gif or .mp4"):
        render_animation(model, q, t, tmp_path / "take.avi", width=W, height=H)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.timeout(30)
@pytest.mark.skipif(HAS_FFMPEG, reason="imageio-ffmpeg is installed")
def test_mp4_without_imageio_ffmpeg_says_what_to_install(model, tmp_path):
    q, t = waving(model, seconds=0.2)
    with pytest.raises(RenderUnsupported, match="imageio-ffmpeg"):
        render_animation(model, q, t, tmp_path / "take.mp4", width=W, height=H)


@pytest.mark.timeout(60)
@pytest.mark.skipif(not HAS_FFMPEG, reason="imageio-ffmpeg is not installed")
def test_mp4_has_the_frames_of_the_take(model, tmp_path):
    import imageio_ffmpeg

    q, t = waving(model, seconds=1.0)
    out = render_animation(model, q, t, tmp_path / "take.mp4", fps=10, width=W, height=H)
    frames, _secs = imageio_ffmpeg.count_frames_and_secs(str(out))
    assert frames == 11
    assert [p.name for p in tmp_path.iterdir()] == ["take.mp4"]
