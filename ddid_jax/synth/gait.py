"""Walking gait curves shared by the generators, and the plain periodic walk made of them.

The sagittal curves of hip, knee and ankle are key points ``(percent of the gait cycle from
right heel strike, degrees)`` after the mean adult curves of Winter (1991) and Perry (1992); each
becomes a periodic curve truncated to :data:`GAIT_HARMONICS` harmonics
(:func:`ddid_jax.synth.curves.periodic_curve`), so every curve is smooth and exactly periodic.
Pelvis tilt / list / rotation, trunk counter-rotation, arm swing and the pelvis's lateral sway
follow the gait phase with the amplitudes below; :func:`gait_pose` puts them all in a model's
coordinates. The walk and turn generators (:mod:`ddid_jax.synth.walking`) start from these
curves.

:func:`synthesize_walk` is the simplest walk made of them: the curves, the pelvis moving forward
at a constant speed and its height chosen so that the lower foot touches the floor. It is
kinematic and not physically valid (the ``make demo`` inverse dynamics of one walk uses it to
show the wrench such a motion asks of the ground).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from jaxtyping import Float

from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel
from ddid_jax.synth.body import model_height
from ddid_jax.synth.curves import STRIDE_SAMPLES, periodic_curve

HIP_FLEXION_DEG = ((0, 30), (10, 27), (30, 8), (50, -10), (60, -2), (75, 22), (87, 32), (100, 30))
KNEE_FLEXION_DEG = ((0, 5), (15, 18), (40, 4), (60, 38), (72, 62), (85, 35), (97, 4), (100, 5))
ANKLE_DORSIFLEXION_DEG = ((0, 0), (7, -6), (30, 5), (45, 10), (62, -18), (72, -6), (85, 1), (100, 0))
GAIT_HARMONICS = 6
"""Harmonics kept in every periodic curve (6 at 0.9 strides/s: content up to about 5.5 Hz)."""

HIP_ADDUCTION_AMPLITUDE_DEG = 4.0
PELVIS_TILT_AMPLITUDE_DEG = 2.0  # twice per stride
PELVIS_LIST_AMPLITUDE_DEG = 4.0  # swing side drops
PELVIS_ROTATION_AMPLITUDE_DEG = 5.0  # the leading leg's side forward
TRUNK_COUNTER_ROTATION = 0.6  # lumbar_rotation = -0.6 pelvis_rotation
TRUNK_LIST_COMPENSATION = 0.7  # lumbar_bending = -0.7 pelvis_list
ARM_SWING_AMPLITUDE_DEG = 18.0
ARM_ABDUCTION_DEG = 6.0  # keeps the hands clear of the thighs
ELBOW_FLEXION_DEG = (20.0, 8.0)  # mean, swing amplitude (more flexed with the arm forward)
PELVIS_SWAY_M = 0.02  # lateral sway of the pelvis towards the stance leg
STRIDE_LENGTH_PER_HEIGHT = 0.78
"""Stride length / body height at 1.2 m/s; it grows as sqrt(speed / 1.2)."""
FLOOR_SOFTMIN_M = 0.004
"""Temperature of the soft minimum over the feet's contact-point heights (pelvis height)."""
PELVIS_HEIGHT_HARMONICS = 2
"""Harmonics kept in the pelvis height: the mean and the step-frequency oscillation (the 2nd
stride harmonic). Higher ones, from the corners of the lowest-foot envelope, would ask for
vertical forces far from walking's; without them the lower foot stays within about 2 cm of the
floor."""

DEMO_DURATION_S = 2.0
DEMO_FPS = 100.0
DEMO_SPEED_M_S = 1.2


def stride_length(model: BodyModel, speed: float, stride_scale: float = 1.0) -> float:
    """Stride length [m] of a walk at ``speed`` [m/s]: ``STRIDE_LENGTH_PER_HEIGHT * height *
    sqrt(speed / 1.2) * stride_scale``."""
    return STRIDE_LENGTH_PER_HEIGHT * model_height(model) * math.sqrt(speed / DEMO_SPEED_M_S) * stride_scale


def _qpos(model: BodyModel, q: np.ndarray) -> np.ndarray:
    return model.cmap.host_qpos(q)


def contact_heights(model: BodyModel, q: np.ndarray) -> Float[np.ndarray, "T 2 P"]:
    """Heights (world y) of every foot's contact points, ``(T, 2, P)``, by MuJoCo's C kinematics."""
    qpos = _qpos(model, q)
    mj = model.mj_model
    data = mujoco.MjData(mj)
    pts = [list(f.contact_points or (f.heel, f.toe)) for f in model.feet]
    n = max(len(p) for p in pts)
    pts = [p + [p[-1]] * (n - len(p)) for p in pts]  # pad a foot with fewer points
    up = model.up_axis
    out = np.empty((q.shape[0], 2, n))
    for i in range(q.shape[0]):
        data.qpos[:] = qpos[i]
        mujoco.mj_kinematics(mj, data)
        for k in range(2):
            for j, (bid, p) in enumerate(pts[k]):
                out[i, k, j] = data.xpos[bid][up] + data.xmat[bid].reshape(3, 3)[up] @ np.asarray(p)
    return out


def _gait_angles(phase: np.ndarray, swing: float = 1.0) -> dict[str, np.ndarray]:
    """Joint angles [rad] of one gait phase array (0 = right heel strike), by coordinate name;
    ``swing`` scales the sagittal amplitudes (hip, knee, ankle, arms) about their means."""
    hip, knee, ankle = (
        periodic_curve(p, GAIT_HARMONICS, scale=swing) for p in (HIP_FLEXION_DEG, KNEE_FLEXION_DEG, ANKLE_DORSIFLEXION_DEG)
    )
    rad = math.radians
    c, s = np.cos(2 * np.pi * phase), np.sin(2 * np.pi * phase)
    out: dict[str, np.ndarray] = {}
    for side, ph, sign in (("r", phase, 1.0), ("l", phase + 0.5, -1.0)):
        out[f"hip_flexion_{side}"] = np.deg2rad(hip(ph))
        out[f"knee_angle_{side}"] = np.deg2rad(knee(ph))
        out[f"ankle_angle_{side}"] = np.deg2rad(ankle(ph))
        out[f"hip_adduction_{side}"] = rad(HIP_ADDUCTION_AMPLITUDE_DEG) * sign * s
        out[f"arm_flex_{side}"] = -rad(ARM_SWING_AMPLITUDE_DEG) * swing * sign * c
        out[f"arm_add_{side}"] = np.full_like(phase, -rad(ARM_ABDUCTION_DEG))
        out[f"elbow_flex_{side}"] = rad(ELBOW_FLEXION_DEG[0]) - rad(ELBOW_FLEXION_DEG[1]) * sign * c
    out["pelvis_tilt"] = rad(PELVIS_TILT_AMPLITUDE_DEG) * np.cos(4 * np.pi * phase)
    out["pelvis_list"] = -rad(PELVIS_LIST_AMPLITUDE_DEG) * s
    out["pelvis_rotation"] = rad(PELVIS_ROTATION_AMPLITUDE_DEG) * c
    out["lumbar_rotation"] = -TRUNK_COUNTER_ROTATION * out["pelvis_rotation"]
    out["lumbar_bending"] = -TRUNK_LIST_COMPENSATION * out["pelvis_list"]
    return out


def gait_pose(model: BodyModel, phase: np.ndarray, swing: float) -> np.ndarray:
    """``(T, nc)``: the model's default pose with the gait curves at ``phase`` (0 = right heel
    strike) on every coordinate it has; ``swing`` scales the sagittal amplitudes."""
    q = np.tile(model.default_q(), (phase.size, 1))
    lookup = {n: i for i, n in enumerate(model.coordinate_names)}
    for name, values in _gait_angles(phase, swing).items():
        if name in lookup:
            q[:, lookup[name]] = values
    return q


def synthesize_walk(
    model: BodyModel,
    duration_s: float = DEMO_DURATION_S,
    fps: float = DEMO_FPS,
    speed: float = DEMO_SPEED_M_S,
    *,
    stride_scale: float = 1.0,
    phase0: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A smooth, periodic walking-like motion of ``model``: ``(time (T,), q (T, nc))``.

    Rotations in radians, in the order of ``model.coordinate_names``; coordinates the model
    lacks are skipped and the others stay at their defaults. The pelvis moves along +X at
    ``speed`` [m/s] with a stride length ``STRIDE_LENGTH_PER_HEIGHT * height * sqrt(speed / 1.2)
    * stride_scale`` (``stride_scale`` also scales the sagittal swing amplitudes: longer steps,
    larger hip, knee and ankle excursions); the gait phase starts at ``phase0`` (0 = the start of
    the right leg's gait curves). The pelvis height is the standing height minus a soft minimum
    (:data:`FLOOR_SOFTMIN_M`) of the contact points' heights over one stride, truncated to
    :data:`PELVIS_HEIGHT_HARMONICS` harmonics, so the lower foot stays near the floor and every
    coordinate is a smooth periodic function of time.
    """
    for what, v in (("duration_s", duration_s), ("fps", fps), ("speed", speed), ("stride_scale", stride_scale)):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"synthesize_walk: {what} must be a positive number, got {v}")
    if not np.isfinite(phase0):
        raise InputError(f"synthesize_walk: phase0 must be finite, got {phase0}")
    n = int(round(duration_s * fps))
    if n < 6:
        raise InputError(f"synthesize_walk: {duration_s} s at {fps} fps gives {n} frames; need at least 6")
    for needed in ("pelvis_tx", "pelvis_ty"):
        if needed not in model.coordinate_names:
            raise InputError(f"synthesize_walk: model {model.name!r} has no coordinate {needed!r}")
    t = np.arange(n) / fps
    stride = stride_length(model, speed, stride_scale)
    phase = phase0 + speed / stride * t
    ix = {n_: i for i, n_ in enumerate(model.coordinate_names)}

    # Pelvis height over one stride: lift the body so that the lowest contact point is on y = 0.
    grid = np.arange(STRIDE_SAMPLES) / STRIDE_SAMPLES
    q_grid = gait_pose(model, grid, stride_scale)
    heights = contact_heights(model, q_grid).reshape(grid.size, -1)
    tau = FLOOR_SOFTMIN_M
    low = heights.min(1)
    softmin = low - tau * np.log(np.exp(-(heights - low[:, None]) / tau).sum(1))
    ty = periodic_curve(q_grid[:, ix["pelvis_ty"]] - softmin, PELVIS_HEIGHT_HARMONICS)

    q = gait_pose(model, phase, stride_scale)
    q[:, ix["pelvis_tx"]] = speed * t
    q[:, ix["pelvis_ty"]] = ty(phase)
    if "pelvis_tz" in ix:
        q[:, ix["pelvis_tz"]] = PELVIS_SWAY_M * np.sin(2 * np.pi * phase)
    return t, q


__all__ = [
    "DEMO_DURATION_S",
    "DEMO_FPS",
    "DEMO_SPEED_M_S",
    "GAIT_HARMONICS",
    "PELVIS_SWAY_M",
    "STRIDE_LENGTH_PER_HEIGHT",
    "contact_heights",
    "gait_pose",
    "stride_length",
    "synthesize_walk",
]
