"""Rendering: the pictures show what the frame says (waiting robots highlighted, people,
regions), GIF frame counts follow fps and speed, MP4 needs imageio-ffmpeg and says so."""

from __future__ import annotations

import builtins
import math

import numpy as np
import pytest

pytest.importorskip("pymunk")
pytest.importorskip("matplotlib")
PIL = pytest.importorskip("PIL")

from PIL import Image

from cpad._deps import MissingDependency
from sim2d import render
from sim2d.render import FrameRenderer, checkpoint_points, render_gif, render_mp4, render_png
from sim2d.world import World

COORD = {"regions": [{"id": 0, "a": "A1", "b": "A2", "on_a": [8.0, 12.0], "on_b": [8.0, 12.0],
                      "kind": "head_on", "obstacle": False}],
         "checkpoints": [{"robot": "A1", "s": 6.0, "section": 0, "regions": [0], "kind": "soft"}]}


def run_world(steps: int = 120):
    w = World((0, 0, 24, 12), dt=0.05, seed=0)
    w.add_boundary()
    w.add_obstacle([(10, 0.5), (14, 0.5), (14, 3), (10, 3)], name="block")
    a = w.add_robot("A1", (2, 6, 0.0), 0.6, kind="diff")
    b = w.add_robot("A2", (22, 6, math.pi), 0.6, kind="diff")
    a.follow([(2, 6), (22, 6)], 1.5)
    b.follow([(22, 6), (2, 6)], 1.0)
    a.hold(4.0)   # A1 waits at its checkpoint
    w.add_person(trajectory=_still((6.0, 10.0)), radius=0.4)
    frames = []
    for _ in range(steps):
        w.step()
        frames.append(w.snapshot())
    return w, frames


def _still(p):
    from sim2d.people import Trajectory

    return Trajectory([0.0, 1000.0], [p, p])


def _pixel(r: FrameRenderer, x: float, y: float, img: np.ndarray) -> np.ndarray:
    px, py = r.ax.transData.transform((x, y))
    h = img.shape[0]
    return img[int(round(h - py)), int(round(px))].astype(int)


def _hex(c: str) -> np.ndarray:
    return np.array([int(c[i:i + 2], 16) for i in (1, 3, 5)])


def test_picture_shows_waiting_robot_person_and_obstacle():
    w, frames = run_world()
    f = frames[-1]
    assert f.robot("A1").state == "holding" and f.robot("A2").state == "moving"
    r = FrameRenderer(w.static(), COORD, size=8.0, dpi=100)
    r.draw(f)
    img = r.rgb()
    a1, a2 = f.robot("A1"), f.robot("A2")
    # sample just beside the centre (the heading line is drawn through it)
    wait = _pixel(r, a1.x - 0.3, a1.y - 0.2, img)
    moving = _pixel(r, a2.x + 0.3, a2.y - 0.2, img)
    assert np.abs(wait - _hex(render._WAIT_FILL)).max() < 40      # orange: waiting
    assert np.abs(moving - _hex(render._PALETTE[1])).max() < 40   # its own colour
    person = _pixel(r, 6.0, 10.0, img)
    assert np.abs(person - _hex(render._PERSON_FILL)).max() < 40
    block = _pixel(r, 12.0, 1.7, img)
    assert np.abs(block - _hex("#555555")).max() < 20
    # the region is shaded on the paths, free floor stays white
    shaded = _pixel(r, 10.0, 6.0 - 0.45, img)
    assert not np.array_equal(shaded, [255, 255, 255])
    assert np.array_equal(_pixel(r, 18.0, 9.5, img), [255, 255, 255])


def test_checkpoint_points_lie_on_the_path():
    w, _ = run_world(5)
    ((x, y, robot),) = checkpoint_points(COORD, w.static())
    assert robot == "A1" and (x, y) == pytest.approx((8.0, 6.0))


def test_render_png_writes_a_picture(tmp_path):
    w, frames = run_world(40)
    p = render_png(tmp_path / "f.png", frames[-1], w.static(), COORD, size=6.0, dpi=80)
    im = Image.open(p)
    assert im.format == "PNG" and im.size[0] == 480


def test_render_frame_on_a_given_axes():
    from matplotlib.figure import Figure

    w, frames = run_world(20)
    fig = Figure()
    ax = fig.add_subplot()
    render.render_frame(ax, frames[-1], w.static(), COORD, title="corridor")
    assert ax.get_title() == "corridor"
    assert len(ax.patches) >= 3   # two robots and a person


def test_gif_frame_count_follows_fps_and_speed(tmp_path):
    w, frames = run_world(120)   # 6 s of frames
    p = render_gif(tmp_path / "run.gif", frames, w.static(), COORD, fps=5, speed=2.0, size=4.0,
                   dpi=50)
    im = Image.open(p)
    assert im.n_frames == 16     # one picture per 0.4 s of sim time over 0.05..6.0, plus the last
    assert im.info["duration"] == 200


def test_mp4_or_a_clear_missing_dependency(tmp_path, monkeypatch):
    w, frames = run_world(40)
    try:
        import imageio_ffmpeg
    except ImportError:
        imageio_ffmpeg = None
    if imageio_ffmpeg is not None:
        p = render_mp4(tmp_path / "run.mp4", frames, w.static(), fps=10, size=4.0, dpi=50)
        n, secs = imageio_ffmpeg.count_frames_and_secs(str(p))
        assert n == 21 and secs == pytest.approx(2.1, abs=0.15)
    real_import = builtins.__import__

    def no_ffmpeg(name, *a, **k):
        if name == "imageio_ffmpeg":
            raise ImportError("No module named 'imageio_ffmpeg'")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ffmpeg)
    with pytest.raises(MissingDependency, match="pip install imageio-ffmpeg"):
        render_mp4(tmp_path / "x.mp4", frames, w.static())


def test_no_frames_is_an_error(tmp_path):
    w, _ = run_world(2)
    with pytest.raises(ValueError, match="no frames"):
        render_gif(tmp_path / "x.gif", [], w.static())
