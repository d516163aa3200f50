"""Rendered pictures and clips of a motion with its ground reaction forces (``ddid render``).

MuJoCo's own renderer draws, headless, on the result's body model:

* the body as a stick figure: a capsule from each segment's joint centre to each child's (a
  segment without children, a torso or a toe, reaches twice its centre of mass's distance from
  its joint), a sphere at each joint, each foot's contact points;
* each foot's ground reaction force as an arrow from its centre of pressure along the force,
  ``force_scale`` metres per newton (default: one body weight is one metre), right foot red, left
  foot blue, drawn while the foot carries more than :data:`LOADED_N`;
* a tiled floor at the result's floor height (the tiles show a sliding foot).

The camera looks at the body from its right side (OpenSim's ground frame: x forward, y up, z to
the right), following the pelvis forward. :class:`Renderer` draws one frame (and
:meth:`Renderer.project` maps world points to its pixels); :func:`render_result` writes an mp4, a
GIF or a still PNG of a result file (:func:`ddid_jax.io.results.read_result`), optionally side by
side with a second one (the input and the edited motion).

The OpenGL backend is chosen automatically: ``MUJOCO_GL`` when set (``egl`` or ``osmesa``),
else EGL, else OSMesa, each probed in a short subprocess first (a failed import of one
PyOpenGL platform would block the other in this process). Without either, :func:`gl_backend`
raises an :class:`~ddid_jax.errors.InputError` that says what to install.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import os
import subprocess
import sys
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from jaxtyping import Float

from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel

__all__ = ["LOADED_N", "Renderer", "gl_backend", "render_frames", "render_motion", "render_result", "write_video"]

LOADED_N = 20.0
"""A foot's force arrow is drawn while its vertical force exceeds this, N."""

FOOT_RGBA = (np.array([0.9, 0.15, 0.1, 1.0]), np.array([0.1, 0.35, 0.95, 1.0]))
"""Arrow colours of the right and left foot."""

_SKY_RGB = np.array([236, 240, 245], np.uint8)
_BONE_RGBA = np.array([0.72, 0.72, 0.74, 1.0])
_JOINT_RGBA = np.array([0.35, 0.35, 0.38, 1.0])
_TILES = (np.array([0.93, 0.94, 0.95, 1.0]), np.array([0.80, 0.82, 0.85, 1.0]))
_TILE_M = 0.5
_ARROW_STRETCH = 2.0
_BACKENDS = ("egl", "osmesa")
_PROBE = "from mujoco.{0} import GLContext; c = GLContext(8, 8); c.make_current(); c.free()"


@contextlib.contextmanager
def _exec_quietly():
    """JAX warns at every fork of its multithreaded process; a subprocess that is exec'd at once
    (the backend probe, ffmpeg) is not the deadlock it warns of."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
        yield


@functools.cache
def gl_backend() -> str:
    """The headless OpenGL backend this machine has (``"egl"`` or ``"osmesa"``; module docstring).

    Raises:
        InputError: ``MUJOCO_GL`` names another backend, or neither EGL nor OSMesa works.
    """
    forced = os.environ.get("MUJOCO_GL", "").strip().lower()
    if forced and forced not in _BACKENDS:
        raise InputError(f"MUJOCO_GL={forced!r}: headless rendering needs 'egl' or 'osmesa'")
    platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if platform:  # PyOpenGL in this process is bound to it: the only backend that can work here
        if platform not in _BACKENDS or (forced and forced != platform):
            raise InputError(f"PYOPENGL_PLATFORM={platform!r}" + (f" and MUJOCO_GL={forced!r}" if forced else "")
                             + ": headless rendering needs 'egl' or 'osmesa', the same in both")
        forced = platform
    tried = []
    for name in (forced,) if forced else _BACKENDS:
        env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
        try:
            with _exec_quietly():
                p = subprocess.run([sys.executable, "-c", _PROBE.format(name)], env=env, capture_output=True,
                                   text=True, timeout=60)
        except (OSError, subprocess.TimeoutExpired) as exc:  # pragma: no cover - the interpreter itself failed
            tried.append(f"{name}: {exc}")
            continue
        if p.returncode == 0:
            return name
        last = (p.stderr.strip().splitlines() or ["failed"])[-1]
        tried.append(f"{name}: {last[:160]}")
    raise InputError("no headless OpenGL backend for rendering (" + "; ".join(tried) + "): install EGL "
                     "(libegl1 with Mesa, or a GPU driver) or OSMesa (libosmesa6), or set MUJOCO_GL")


def _gl_context(width: int, height: int):
    name = gl_backend()
    os.environ.setdefault("PYOPENGL_PLATFORM", name)
    if name == "egl":
        from mujoco.egl import GLContext
    else:
        from mujoco.osmesa import GLContext
    return GLContext(width, height)


def _children(model: BodyModel) -> dict[int, list[int]]:
    parent = np.asarray(model.mj_model.body_parentid)
    kids: dict[int, list[int]] = {i: [] for i in range(model.mj_model.nbody)}
    for b in range(1, model.mj_model.nbody):
        kids[int(parent[b])].append(b)
    return kids


class Renderer:
    """Draws frames of ``model`` (module docstring) into ``width`` x ``height`` RGB images.

    Use as a context manager (or call :meth:`close`): it holds an OpenGL context.

    Args:
        model: the body (its host MuJoCo model is drawn; contact and constraints stay off).
        width: pixels (even numbers suit video encoders).
        height: pixels (even numbers suit video encoders).
        force_scale: arrow length per newton, m/N (default one body weight per metre).
        distance: the camera's distance from the pelvis, m.
    """

    def __init__(self, model: BodyModel, width: int = 640, height: int = 480, *, force_scale: float | None = None,
                 distance: float = 3.2):
        import mujoco

        if not (isinstance(width, int) and isinstance(height, int) and 16 <= width <= 4096 and 16 <= height <= 4096):
            raise InputError(f"image size must be whole numbers of pixels in 16..4096, got {width} x {height}")
        self.model = model
        self.width, self.height = width, height
        self.force_scale = 1.0 / float(model.body_weight) if force_scale is None else float(force_scale)
        if not (np.isfinite(self.force_scale) and self.force_scale > 0):
            raise InputError(f"force_scale must be a positive number, got {force_scale}")
        self.distance = float(distance)
        m = mujoco.MjModel.from_xml_string(model.mjcf)  # a private copy: its visual settings change
        m.vis.global_.offwidth = max(width, int(m.vis.global_.offwidth))
        m.vis.global_.offheight = max(height, int(m.vis.global_.offheight))
        m.vis.global_.fovy = 40.0
        m.stat.extent = 2.0
        m.vis.map.znear = 0.02
        m.vis.map.zfar = 30.0
        m.vis.headlight.ambient[:] = 0.45
        m.vis.headlight.diffuse[:] = 0.55
        self._m, self._d = m, mujoco.MjData(m)
        self._con = None
        self._ctx = _gl_context(width, height)
        try:
            self._ctx.make_current()
            self._con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        except Exception:
            self.close()
            raise
        self._scene = mujoco.MjvScene(m, maxgeom=2000)
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[:] = 0  # the model's own geoms (the floor, the COM spheres) are not drawn
        self._cam = mujoco.MjvCamera()
        self._pert = mujoco.MjvPerturb()
        self._kids = _children(model)
        self._up = int(model.up_axis)
        self._mujoco = mujoco
        self._camera: dict[str, np.ndarray] = {}

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Frees the OpenGL context."""
        if getattr(self, "_ctx", None) is not None:
            self._ctx.make_current()  # the GL objects freed are this context's
            if self._con is not None:
                self._con.free()
                self._con = None
            self._ctx.free()
            self._ctx = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - at interpreter exit the GL library may be gone
            pass

    # -- geometry --------------------------------------------------------------------------
    def _add(self, kind, size, pos, mat, rgba, emission: float = 0.0) -> None:
        mj, scn = self._mujoco, self._scene
        if scn.ngeom >= scn.maxgeom:
            return
        g = scn.geoms[scn.ngeom]
        mj.mjv_initGeom(g, kind, np.asarray(size, float), np.asarray(pos, float), np.asarray(mat, float).ravel(),
                        np.asarray(rgba, np.float32))
        g.emission = emission
        scn.ngeom += 1

    def _connect(self, kind, width, a, b, rgba) -> None:
        mj, scn = self._mujoco, self._scene
        if scn.ngeom >= scn.maxgeom or np.linalg.norm(np.asarray(b) - np.asarray(a)) < 1e-6:
            return
        g = scn.geoms[scn.ngeom]
        mj.mjv_initGeom(g, kind, np.zeros(3), np.zeros(3), np.eye(3).ravel(), np.asarray(rgba, np.float32))
        mj.mjv_connector(g, kind, float(width), np.asarray(a, float), np.asarray(b, float))
        scn.ngeom += 1

    def _body(self) -> None:
        mj, d = self._mujoco, self._d
        xpos, xipos = d.xpos, d.xipos
        for b in range(1, self._m.nbody):
            self._add(mj.mjtGeom.mjGEOM_SPHERE, (0.03, 0, 0), xpos[b], np.eye(3), _JOINT_RGBA)
            ends = [xpos[c] for c in self._kids[b]]
            if not ends and np.linalg.norm(xipos[b] - xpos[b]) > 0.02:
                ends = [xpos[b] + 2.0 * (xipos[b] - xpos[b])]
            for e in ends:
                self._connect(mj.mjtGeom.mjGEOM_CAPSULE, 0.022, xpos[b], e, _BONE_RGBA)

    def _floor(self, center: np.ndarray, height: float) -> None:
        mj = self._mujoco
        up = self._up
        axes = [a for a in range(3) if a != up]
        c = np.floor(center[axes] / _TILE_M).astype(int)
        mat = np.eye(3)
        half = np.full(3, _TILE_M / 2)
        half[up] = 0.005
        for i in range(c[0] - 8, c[0] + 9):
            for j in range(c[1] - 5, c[1] + 6):
                pos = np.zeros(3)
                pos[axes[0]], pos[axes[1]] = (i + 0.5) * _TILE_M, (j + 0.5) * _TILE_M
                pos[up] = height - 0.005
                self._add(mj.mjtGeom.mjGEOM_BOX, half, pos, mat, _TILES[(i + j) % 2], emission=0.55)

    def _arrows(self, force, cop) -> None:
        mj = self._mujoco
        for k in range(2):
            f = np.asarray(force[k], float)
            if not (np.isfinite(f).all() and np.isfinite(cop[k]).all()) or f[self._up] <= LOADED_N:
                continue
            # MuJoCo's renderer draws an ARROW geom half as long as the size mjv_connector gives it
            # (measured on this renderer: 27, 54, 109 px for arrows that project to 56, 111, 226 px);
            # the test of the arrow's tip against project() checks this
            tip = np.asarray(cop[k], float) + _ARROW_STRETCH * self.force_scale * f
            self._connect(mj.mjtGeom.mjGEOM_ARROW, 0.04, cop[k], tip, FOOT_RGBA[k])

    def _set_camera(self, target: np.ndarray) -> None:
        up = np.zeros(3)
        up[self._up] = 1.0
        side = np.array([0.0, 0.0, 1.0]) if self._up == 1 else np.array([0.0, -1.0, 0.0])  # the body's right
        look = np.asarray(target, float).copy()
        pos = look + self.distance * side + 0.15 * self.distance * up
        forward = look - pos
        forward /= np.linalg.norm(forward)
        cam_up = up - forward * forward.dot(up)
        cam_up /= np.linalg.norm(cam_up)
        for c in self._scene.camera:
            c.pos[:], c.forward[:], c.up[:] = pos, forward, cam_up
        c = self._scene.camera[0]
        self._camera = {"target": look, "pos": pos, "forward": forward, "up": cam_up, "center": float(c.frustum_center),
                        "width": float(c.frustum_width), "bottom": float(c.frustum_bottom),
                        "top": float(c.frustum_top), "near": float(c.frustum_near)}

    # -- frames ----------------------------------------------------------------------------
    def frame(
        self,
        q: Float[np.ndarray, " nc"],
        force: Float[np.ndarray, "2 3"] | None = None,
        cop: Float[np.ndarray, "2 3"] | None = None,
        *,
        floor_height: float = 0.0,
        target: Float[np.ndarray, " 3"] | None = None,
    ) -> np.ndarray:
        """One RGB image (height, width, 3) uint8 of the pose ``q`` with the forces ``force`` at
        the centres of pressure ``cop`` (per foot, right then left; ground frame). ``target``:
        the point the camera looks at (default the pelvis at a fixed height)."""
        mj = self._mujoco
        qq = np.asarray(q, np.float64)
        if qq.shape != (self.model.nc,) or not np.isfinite(qq).all():
            raise InputError(f"q must be {self.model.nc} finite coordinates, got shape {qq.shape}")
        self._d.qpos[:] = self.model.cmap.host_qpos(qq[None])[0]
        mj.mj_kinematics(self._m, self._d)
        if target is None:
            target = self._d.xpos[1].copy()
            target[self._up] = floor_height + 0.9
        mj.mjv_updateScene(self._m, self._d, self._opt, self._pert, self._cam, mj.mjtCatBit.mjCAT_ALL, self._scene)
        self._scene.ngeom = 0
        self._floor(np.asarray(target, float), floor_height)
        self._body()
        if force is not None and cop is not None:
            self._arrows(np.asarray(force, float), np.asarray(cop, float))
        self._set_camera(np.asarray(target, float))
        self._ctx.make_current()
        viewport = mj.MjrRect(0, 0, self.width, self.height)
        mj.mjr_render(viewport, self._scene, self._con)
        rgb = np.empty((self.height, self.width, 3), np.uint8)
        mj.mjr_readPixels(rgb, None, viewport, self._con)
        rgb = np.flipud(rgb).copy()
        rgb[(rgb == 0).all(axis=-1)] = _SKY_RGB  # nothing drawn there (every drawn surface is lit)
        return rgb

    def project(self, points: Float[np.ndarray, "N 3"]) -> np.ndarray:
        """Pixel coordinates (N, 2) ``(column, row)`` of world ``points`` in the last frame."""
        c = dict(self._camera)
        if not c:
            raise InputError("project() needs a frame drawn first")
        if c["width"] == 0.0:  # MuJoCo's "from the aspect ratio"
            c["width"] = 0.5 * (c["top"] - c["bottom"]) * self.width / self.height
        p = np.atleast_2d(np.asarray(points, float)) - c["pos"]
        right = np.cross(c["forward"], c["up"])
        depth = p @ c["forward"]
        x = (p @ right) * c["near"] / depth
        y = (p @ c["up"]) * c["near"] / depth
        u = (x - (c["center"] - c["width"])) / (2 * c["width"]) * self.width
        v = (c["top"] - y) / (c["top"] - c["bottom"]) * self.height
        return np.stack([u, v], axis=1)


def render_frames(
    model: BodyModel,
    q: Float[np.ndarray, "T nc"],
    force: Float[np.ndarray, "T 2 3"] | None = None,
    cop: Float[np.ndarray, "T 2 3"] | None = None,
    *,
    floor_height: float = 0.0,
    width: int = 640,
    height: int = 480,
    frames: np.ndarray | None = None,
    force_scale: float | None = None,
) -> Iterator[np.ndarray]:
    """The images of frames ``frames`` (default all) of a motion with its forces (one
    :class:`Renderer`)."""
    idx = np.arange(np.shape(q)[0]) if frames is None else np.asarray(frames, int)
    with Renderer(model, width, height, force_scale=force_scale) as r:
        for t in idx:
            yield r.frame(q[t], None if force is None else force[t], None if cop is None else cop[t],
                          floor_height=floor_height)


def _clip(result, of_input: bool = False) -> dict[str, Any]:
    if of_input and result.input_q is None:
        raise InputError(f"a {result.kind} result holds no input motion to compare with (edit and filter results do)",
                         result.path)
    est = result.input_estimate if of_input else result.estimate
    floor = float(np.mean(np.asarray(est.cop_height, float)))
    return {"model": result.model, "q": result.input_q if of_input else result.q, "force": np.asarray(est.force),
            "cop": np.asarray(est.cop), "floor": floor, "time": result.time}


def write_video(path: str | Path, images: Iterator[np.ndarray], fps: float, gif: bool = False) -> Path:
    """Frames (equal-size RGB uint8 arrays, e.g. of :func:`render_frames`) as an mp4 (H.264,
    imageio-ffmpeg's own ffmpeg) or, with ``gif``, an animated GIF, written atomically."""
    path = Path(path)
    images = iter(images)
    first = next(images, None)
    if first is None:
        raise InputError("no frames to write")
    _write_video(path, itertools.chain([first], images), float(fps), gif, (first.shape[1], first.shape[0]))
    return path


GIF_MAX_FPS = 50.0
"""A GIF's frame delay is counted in hundredths of a second and players treat 1/100 s as 1/10:
GIFs are written at 50 frames per second at most (``render_result`` keeps every n-th frame)."""


def _write_video(path: Path, images: Iterator[np.ndarray], fps: float, gif: bool, size: tuple[int, int]) -> None:
    from ddid_jax.io.database import temporary_sibling

    tmp = temporary_sibling(path)
    try:
        if gif:
            from PIL import Image

            delay = 10 * max(2, round(100.0 / fps))  # whole hundredths of a second, at least 2
            frames = iter(images)
            first = Image.fromarray(next(frames))
            first.save(tmp, format="GIF", save_all=True, append_images=(Image.fromarray(im) for im in frames),
                       duration=delay, loop=0)
        else:
            import imageio_ffmpeg

            w = imageio_ffmpeg.write_frames(str(tmp), size, fps=fps, codec="libx264", pix_fmt_out="yuv420p",
                                            output_params=["-f", "mp4"], macro_block_size=2, ffmpeg_log_level="error")
            try:
                with _exec_quietly():
                    w.send(None)
                for im in images:
                    w.send(np.ascontiguousarray(im))
            finally:
                w.close()
            frames, _ = imageio_ffmpeg.count_frames_and_secs(str(tmp))  # ffmpeg's exit status is not checked
            if frames < 1:
                raise InputError("ffmpeg wrote no frames", path)
        os.replace(tmp, path)
    except (OSError, RuntimeError) as exc:
        raise InputError(f"the clip could not be written ({type(exc).__name__}: {exc})", path) from None
    finally:
        if tmp.exists():
            tmp.unlink()


def render_result(
    result: str | Path,
    out: str | Path,
    *,
    compare: str | Path | None = None,
    compare_input: bool = False,
    gif: bool = False,
    still: float | None = None,
    width: int = 640,
    height: int = 480,
    fps: float | None = None,
    on_frame: Callable[[int, int], None] | None = None,
) -> Path:
    """Render a result file (``ddid render``): an mp4 (default), a GIF (``gif``) or, with
    ``still`` (seconds from the first frame), one PNG; with ``compare``, a second result side by
    side (same camera, following the first result's pelvis; the frames are matched by time).

    Args:
        result: a result of ``ddid solve``, ``estimate``, ``edit`` or ``filter``.
        out: the file to write (written atomically).
        compare: another result of the same clip (e.g. the input's solve beside an edit).
        compare_input: an edit's or filter's own input motion (with its data-driven contact
            under the edited physics) beside the result (instead of ``compare``).
        gif: write a GIF instead of an mp4.
        still: write one still PNG at this time (seconds from the first frame) instead.
        width: pixels.
        height: pixels.
        fps: the clip's frame rate (default the result's, a GIF's at most :data:`GIF_MAX_FPS`;
            lower skips frames, never resamples).
        on_frame: called with ``(done, total)`` after each frame (progress).

    Raises:
        InputError: an unreadable result, an output that cannot be written, a ``still`` time
            outside the clip, no OpenGL backend.
    """
    from ddid_jax.io.results import read_result

    path, kind = _checked_output(out, gif, still, width, height)
    if compare is not None and compare_input:
        raise InputError("give compare or compare_input, not both")
    stored = read_result(result)
    a = _clip(stored)
    b = _clip(stored, of_input=True) if compare_input else (None if compare is None else _clip(read_result(compare)))
    return _render(a, b, path, kind, gif=gif, still=still, width=width, height=height, fps=fps, on_frame=on_frame)


def render_motion(
    model: BodyModel,
    time: Float[np.ndarray, " T"],
    q: Float[np.ndarray, "T nc"],
    out: str | Path,
    *,
    force: Float[np.ndarray, "T 2 3"] | None = None,
    cop: Float[np.ndarray, "T 2 3"] | None = None,
    floor_height: float = 0.0,
    gif: bool = False,
    still: float | None = None,
    width: int = 640,
    height: int = 480,
    fps: float | None = None,
    on_frame: Callable[[int, int], None] | None = None,
) -> Path:
    """Render a motion, with each foot's force drawn as an arrow at its centre of pressure, as
    :func:`render_result` renders a result file (host code: MuJoCo's OpenGL renderer).

    Args:
        model: the body whose coordinates ``q`` are.
        time: (T,) s, uniform.
        q: (T, nc) coordinates on ``model.coordinate_names``.
        out: the ``.mp4`` (default), ``.gif`` (``gif``) or ``.png`` (``still``) to write.
        force: (T, 2, 3) N per foot (right, left), ground frame; None draws no arrows.
        cop: (T, 2, 3) m, where each force acts (needed with ``force``).
        floor_height: the floor's height (ground-frame y), m.
        gif: write a GIF instead of an mp4.
        still: write one still PNG at this time (seconds from the first frame) instead.
        width: pixels.
        height: pixels.
        fps: the clip's frame rate (default the motion's, a GIF's at most :data:`GIF_MAX_FPS`;
            lower skips frames, never resamples).
        on_frame: called with ``(done, total)`` after each frame (progress).

    Raises:
        InputError: arrays of the wrong shape, an output that cannot be written, a ``still``
            time outside the clip, no OpenGL backend.
    """
    path, kind = _checked_output(out, gif, still, width, height)
    qs = np.asarray(q, float)
    ts = np.asarray(time, float)
    nc = len(model.coordinate_names)
    if qs.ndim != 2 or qs.shape[1] != nc or qs.shape[0] < 2 or not np.isfinite(qs).all():
        raise InputError(f"q must be (T, {nc}) finite coordinates of the model, T >= 2 frames, got {qs.shape}")
    if ts.shape != (qs.shape[0],) or not np.isfinite(ts).all() or (qs.shape[0] > 1 and not (np.diff(ts) > 0).all()):
        raise InputError(f"time must be ({qs.shape[0]},) increasing seconds, got {ts.shape}")
    if (force is None) != (cop is None):
        raise InputError("give force and cop together (the arrows are drawn at the centre of pressure)")
    if force is None:
        f = np.zeros((qs.shape[0], 2, 3))
        c = np.zeros((qs.shape[0], 2, 3))
    else:
        f, c = np.asarray(force, float), np.asarray(cop, float)
        for name, x in (("force", f), ("cop", c)):
            if x.shape != (qs.shape[0], 2, 3):
                raise InputError(f"{name} must be ({qs.shape[0]}, 2, 3), got {x.shape}")
    clip = {"model": model, "q": qs, "force": f, "cop": c, "floor": float(floor_height), "time": ts}
    return _render(clip, None, path, kind, gif=gif, still=still, width=width, height=height, fps=fps, on_frame=on_frame)


def _checked_output(out, gif: bool, still, width, height) -> tuple[Path, str]:
    from ddid_jax.estimate import check_output_path

    path = check_output_path(out, "render")
    kind = "png" if still is not None else ("gif" if gif else "mp4")
    if path.suffix.lower() != f".{kind}":
        raise InputError(f"{'a still' if kind == 'png' else 'a GIF' if kind == 'gif' else 'a clip'} is written as "
                         f".{kind}: name the output *.{kind}" + ("" if kind != "mp4" else " (or give --gif / --still)"), path)
    if not (isinstance(width, int) and isinstance(height, int) and 16 <= width <= 4096 and 16 <= height <= 4096):
        raise InputError(f"image size must be whole numbers of pixels in 16..4096, got {width} x {height}")
    return path, kind


def _render(a: dict[str, Any], b: dict[str, Any] | None, path: Path, kind: str, *, gif: bool, still, width: int,
            height: int, fps, on_frame) -> Path:
    """The images of clip ``a`` (and ``b`` beside it) written to ``path`` as ``kind``."""
    t = a["time"]
    rate = 1.0 / float(np.median(np.diff(t)))
    if fps is None:
        fps = min(rate, GIF_MAX_FPS) if gif else rate
    fps = float(fps)
    if not (np.isfinite(fps) and 0 < fps <= rate + 1e-9):
        raise InputError(f"fps must be positive and at most the result's frame rate {rate:g}, got {fps}")
    if gif and fps > GIF_MAX_FPS:
        raise InputError(f"a GIF plays at most {GIF_MAX_FPS:g} frames per second (its delays are hundredths of a "
                         f"second), got --fps {fps:g}")
    if still is not None:
        if not (np.isfinite(still) and t[0] - 1e-9 <= t[0] + still <= t[-1] + 1e-9):
            raise InputError(f"still time {still} s is outside the clip (0 .. {t[-1] - t[0]:.3f} s)")
        idx = np.array([int(np.argmin(np.abs(t - (t[0] + still))))])
    else:
        idx = np.unique(np.round(np.arange(0.0, t[-1] - t[0] + 1e-9, 1.0 / fps) * rate).astype(int))
        idx = idx[idx < t.size]
    if b is not None:
        other = np.array([int(np.argmin(np.abs(b["time"] - t[i]))) for i in idx])
    gl_backend()  # one clear error before anything is set up

    def images() -> Iterator[np.ndarray]:
        ra = rb = None
        try:
            ra = Renderer(a["model"], width, height)
            rb = None if b is None else Renderer(b["model"], width, height, force_scale=ra.force_scale)
            for n, i in enumerate(idx):
                im = ra.frame(a["q"][i], a["force"][i], a["cop"][i], floor_height=a["floor"])
                if rb is not None:
                    im = np.concatenate([im, rb.frame(b["q"][other[n]], b["force"][other[n]], b["cop"][other[n]],
                                                      floor_height=b["floor"], target=ra._camera["target"])], axis=1)
                if on_frame:
                    on_frame(n + 1, len(idx))
                yield im
        finally:
            for r in (rb, ra):
                if r is not None:
                    r.close()

    size = (width * (1 if b is None else 2), height)
    if still is not None:
        from PIL import Image

        from ddid_jax.io.database import temporary_sibling

        im = next(images())
        tmp = temporary_sibling(path)
        try:
            Image.fromarray(im).save(tmp, format="PNG")
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
        return path
    _write_video(path, images(), fps, gif, size)
    return path
