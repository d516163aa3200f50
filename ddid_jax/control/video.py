"""The clip of a tracked motion: the simulated body (left) beside its reference (right).

Both are drawn by :class:`ddid_jax.render.Renderer` (MuJoCo's offscreen renderer, headless), at
the reference's frame rate, each with its floor forces as arrows: the simulation's contact forces
at the centre of its foot's contact spheres, the reference's without arrows (kinematics only).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ddid_jax.control.run import ControlResult

__all__ = ["write_control_video"]


def _foot_centres(c: ControlResult) -> np.ndarray:
    """(K, 2, 3) the mean of each foot's contact points in the world, per reference frame."""
    from ddid_jax.contact import _point_kinematics_sequence

    q = np.asarray(c.frame_q, float)
    return _point_kinematics_sequence(c.sim.model, q, np.zeros_like(q))[0].mean(axis=2)


def write_control_video(path: str | os.PathLike, c: ControlResult, *, width: int = 480, height: int = 400) -> Path:
    """An mp4 (or, for a ``.gif`` path, a GIF) of ``c``: simulation left, reference right."""
    from ddid_jax.render import GIF_MAX_FPS, Renderer, write_video

    path = Path(path)
    gif = path.suffix.lower() == ".gif"
    K = c.frame_q.shape[0]
    fps = 1.0 / float(np.median(np.diff(c.reference.time)))
    step = max(1, int(np.ceil(fps / GIF_MAX_FPS))) if gif else 1
    frames = np.arange(0, K, step)
    cop = _foot_centres(c)
    cop[..., c.sim.model.up_axis] = c.sim.floor_height

    def images():
        with Renderer(c.sim.model, width, height) as left, Renderer(c.sim.model, width, height) as right:
            for k in frames:
                a = left.frame(c.frame_q[k], c.frame_forces[k], cop[k], floor_height=c.sim.floor_height)
                b = right.frame(c.reference.q[k], None, None, floor_height=c.sim.floor_height)
                yield np.concatenate([a, b], axis=1)

    return write_video(path, images(), fps / step, gif=gif)
