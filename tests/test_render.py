"""Rendered frames (``ddid_jax.render``), judged from their pixels.

A physically valid walk of the embedded library (the 44-DOF body with its own contact) is drawn
at a frame where the right foot carries its weight: the red arrow of that foot starts at the
projection of its centre of pressure, ends near the projection of COP + force x scale, and gets
shorter and smaller when the force is halved; an unloaded foot has no arrow. Clips (mp4, GIF),
stills and side-by-side pictures of a result file are written and read back. Without an OpenGL
backend every entry point says so in one line. Needs EGL or OSMesa (skipped with the reason
otherwise).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import ddid_jax

ddid_jax.configure()

from ddid_jax import render  # noqa: E402
from ddid_jax.errors import InputError  # noqa: E402
from ddid_jax.model.skeleton import skeleton44  # noqa: E402
from ddid_jax.synth.library import load_library  # noqa: E402

pytestmark = [pytest.mark.xdist_group(name="skeleton44")]

TRIAL = "SyntheticValid/s2/walk_slow"
#: Pixels between the arrow's drawn ends and their projections (the head's point and the
#: shaft's round end are a few pixels from the geometric ends at 640 x 480).
END_PX = 12
TIP_PX = 30


def _backend_or_skip() -> str:
    try:
        return render.gl_backend()
    except InputError as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def walk():
    v, attrs = load_library()[TRIAL]
    model = skeleton44(float(attrs["height_m"]), float(attrs["mass_kg"]))
    chi = np.asarray(v.chi)
    cop = np.stack([chi[..., 3], np.zeros(chi.shape[:2]), chi[..., 4]], axis=-1)
    return model, np.asarray(v.q), chi[..., :3], cop


def _red(im: np.ndarray) -> np.ndarray:
    return (im[..., 0] > 120) & (im[..., 1] < 90) & (im[..., 2] < 90)


def test_force_arrow_is_drawn_at_the_foot_and_grows_with_the_force(walk):
    _backend_or_skip()
    model, q, force, cop = walk
    bw = model.body_weight
    t = int(np.argmax(np.where(force[:, 1, 1] < 1.0, force[:, 0, 1], 0.0)))  # right foot alone, most loaded
    assert force[t, 0, 1] > 0.8 * bw
    with render.Renderer(model, 640, 480) as r:
        full = r.frame(q[t], force[t], cop[t])
        base, tip = r.project(np.stack([cop[t, 0], cop[t, 0] + r.force_scale * force[t, 0]]))
        half = r.frame(q[t], 0.5 * force[t], cop[t])
        _, half_tip = r.project(np.stack([cop[t, 0], cop[t, 0] + r.force_scale * 0.5 * force[t, 0]]))
        none = r.frame(q[t], np.zeros((2, 3)), cop[t])
    assert full.shape == (480, 640, 3) and full.dtype == np.uint8
    rows, cols = np.nonzero(_red(full))
    assert rows.size > 200
    # the arrow leaves the floor at the COP (its lowest red pixels) ...
    low = rows >= rows.max() - 3
    assert abs(rows.max() - base[1]) <= END_PX and abs(cols[low].mean() - base[0]) <= END_PX, (rows.max(), base)
    # ... and reaches COP + force x scale
    assert abs(rows.min() - tip[1]) <= TIP_PX, (rows.min(), tip)
    hrows, _ = np.nonzero(_red(half))
    assert abs(hrows.min() - half_tip[1]) <= TIP_PX, (hrows.min(), half_tip)
    assert hrows.min() > rows.min() + 0.3 * (base[1] - tip[1])  # a shorter arrow
    assert 0 < hrows.size < 0.8 * rows.size
    assert not _red(none).any()  # no force, no arrow
    # the left foot's arrow is blue and absent here (the left foot is in swing)
    blue = (full[..., 2] > 150) & (full[..., 0] < 90)
    assert not blue.any()


def test_frames_follow_the_motion(walk):
    _backend_or_skip()
    model, q, force, cop = walk
    images = list(render.render_frames(model, q[:40:20], force[:40:20], cop[:40:20], width=160, height=120))
    assert len(images) == 2 and images[0].shape == (120, 160, 3)
    assert np.abs(images[0].astype(int) - images[1].astype(int)).sum() > 0


@pytest.fixture(scope="module")
def result_file(walk, tmp_path_factory):
    """The walk as a result file (its own contact and inverse dynamics), for the file-level
    entry points."""
    from ddid_jax.io.results import write_motion_result
    from ddid_jax.synth.library import load_library

    model, q, _, _ = walk
    v, _ = load_library()[TRIAL]
    return write_motion_result(tmp_path_factory.mktemp("render") / "walk.h5", model, np.arange(60) / 100.0, q[:60],
                               np.asarray(v.chi)[:60], trial=TRIAL)


def test_clips_stills_and_side_by_side(result_file, tmp_path):
    _backend_or_skip()
    import imageio_ffmpeg
    from PIL import Image

    done = []
    mp4 = render.render_result(result_file, tmp_path / "walk.mp4", width=160, height=120, fps=50,
                               on_frame=lambda k, n: done.append((k, n)))
    with warnings.catch_warnings():  # JAX warns at the fork of ffmpeg, which is exec'd at once
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
        reader = imageio_ffmpeg.read_frames(str(mp4))
        meta = next(reader)
        frames = sum(1 for _ in reader)
    assert tuple(meta["size"]) == (160, 120) and frames == 30 and done[-1] == (30, 30)
    gif = render.render_result(result_file, tmp_path / "walk.gif", gif=True, width=160, height=120, fps=25)
    with Image.open(gif) as im:
        assert im.n_frames == 15 and im.size == (160, 120)
    png = render.render_result(result_file, tmp_path / "walk.png", compare=result_file, still=0.3, width=160, height=120)
    with Image.open(png) as im:
        pair = np.asarray(im.convert("RGB"))
    assert pair.shape == (120, 320, 3)
    np.testing.assert_array_equal(pair[:, :160], pair[:, 160:])  # the same result twice, the same camera
    with pytest.raises(InputError, match="outside the clip"):
        render.render_result(result_file, tmp_path / "late.png", still=5.0)
    with pytest.raises(InputError, match="frame rate"):
        render.render_result(result_file, tmp_path / "fast.mp4", fps=500)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["walk.gif", "walk.mp4", "walk.png"]


def test_no_gl_backend_is_one_clear_error(result_file, tmp_path, monkeypatch, capsys):
    from ddid_jax import cli

    render.gl_backend.cache_clear()
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(render, "_PROBE", "raise SystemExit('no {0} here')")
    try:
        with pytest.raises(InputError, match="no headless OpenGL backend"):
            render.gl_backend()
        rc = cli.main(["render", "--result", str(result_file), "--out", str(tmp_path / "x.mp4")])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and "no headless OpenGL backend" in err and len(err.splitlines()) == 1, err
    finally:
        render.gl_backend.cache_clear()
    monkeypatch.setenv("MUJOCO_GL", "glx")
    try:
        rc = cli.main(["render", "--result", str(result_file), "--out", str(tmp_path / "x.mp4")])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and "MUJOCO_GL" in err and len(err.splitlines()) == 1, err
    finally:
        render.gl_backend.cache_clear()
    assert not list(tmp_path.iterdir())
