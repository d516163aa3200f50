"""Synthetic walking and a small motion database made from it: the embedded data of ``make demo``.

Motion
------
:func:`synthesize_walk` makes a smooth, periodic, walking-like motion of a body model (textbook
sagittal gait curves for hip, knee and ankle, pelvis tilt/list/rotation, trunk counter-rotation
and arm swing, the pelvis moving forward at a constant speed and its height chosen so that the
lower foot touches the floor). Speed, step length (``stride_scale``: stride length and the
sagittal swing amplitudes together) and the starting gait phase are parameters.

Ground-truth contact (a stand-in)
---------------------------------
The motion is kinematic: nothing makes it dynamically valid, so its contact has to be *made*
consistent with it. Here that is done the simplest way that keeps Eq. 3 exact:

1. **Contact labels** from the geometry (:func:`foot_contact`): a foot is in contact while one of
   its contact points is within :data:`CONTACT_HEIGHT_M` of the floor; the lower foot always is
   (walking has no flight), and bouts or gaps shorter than :data:`MIN_BOUT_FRAMES` are removed.
2. **Required wrench** (:func:`required_wrench`): the root rows of inverse dynamics without
   contact are the total external force and moment the motion asks of the ground (MuJoCo C on
   the host, no XLA compile).
3. **Split** between the feet (:func:`weight_transfer_share`, :func:`split_wrench`): single
   support carries the whole wrench (force, COP and free moment are then unique); in double
   support the load moves from the trailing to the leading foot along a smoothstep, and the COPs
   are the minimum-norm deviation from the leading foot's heel and the trailing foot's toe that
   reproduces the moment. This is deliberately *not* the Ko & Badler split (the force shared by
   the distances of the centre of mass from the ankles, COPs from the heel-toe midpoints), so that
   baseline is not scored against itself.
4. **Joint torques**: inverse dynamics with that contact on every coordinate; the root rows are
   then ~0 (round-off) in every frame.

What this is not: physically valid. The walk is kinematic (constant pelvis speed, whole-body
angular momentum not regulated), so in single support, where the contact is unique, the COP the
motion requires often lies well off the stance foot (:func:`cop_off_foot`; most loaded frames
more than 5 cm from the heel-toe segment, up to about 35 cm); the forces do stay inside the
friction cones (horizontal / vertical <= 0.3), but nothing enforces it. The stance foot also
slides a little, and the swing foot is not exactly on the floor at the start of stance. Issue 5 replaces this module's ground truth with a physically valid
generator (root residual ~0, forces in the cones, COP inside the support); until then scores on
these data measure how well a method recovers *this* split, nothing more.

Database
--------
:func:`write_synthetic_database` writes :data:`DEMO_WALKS` (four subjects of different height
and mass, two walks each) as a motion database (:mod:`ddid_jax.io.database`) with the derived
arrays ``ddid preprocess`` would write (``chi_aligned`` = ``chi_reconciled`` = the ground truth,
``tau``, ``reconciled``, ``measured_checked``, ``unmeasured_support``), so that
:class:`ddid_jax.prior.database.PriorDatabase` and every protocol read it like a real one.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jaxtyping import Bool, Float
from scipy.interpolate import CubicSpline

from ddid_jax.errors import InputError
from ddid_jax.io.database import SubjectRecord, TrialRecord, write_database
from ddid_jax.kinematics import derivatives
from ddid_jax.model.build import BodyModel
from ddid_jax.preprocess import host

# ------------------------------------------------------------------------------------------------
# Gait patterns: (percent of the gait cycle from right heel strike, angle in degrees) key points,
# after the mean adult curves of Winter (1991) and Perry (1992). Each becomes a periodic cubic
# spline truncated to GAIT_HARMONICS harmonics, so every curve is smooth and exactly periodic.
# ------------------------------------------------------------------------------------------------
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
STRIDE_SAMPLES = 128

DEMO_DURATION_S = 2.0
DEMO_FPS = 100.0
DEMO_SPEED_M_S = 1.2


def _periodic_curve(
    points: tuple[tuple[float, float], ...] | np.ndarray, harmonics: int = GAIT_HARMONICS, scale: float = 1.0
):
    """A smooth 1-periodic function of the gait phase through ``(percent, value)`` key points;
    ``scale`` multiplies its deviation from the mean (the swing amplitude)."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim == 2 and pts.shape[1] == 2:
        spline = CubicSpline(pts[:, 0] / 100.0, pts[:, 1], bc_type="periodic")
        samples = spline(np.arange(STRIDE_SAMPLES) / STRIDE_SAMPLES)
    else:
        samples = pts  # already STRIDE_SAMPLES samples over one stride
    coef = np.fft.rfft(samples) / samples.size
    coef[harmonics + 1 :] = 0.0
    coef[1:] *= scale

    def curve(phase: np.ndarray) -> np.ndarray:
        k = np.arange(harmonics + 1)
        arg = 2.0 * np.pi * np.outer(np.asarray(phase, float), k)
        w = np.where(k == 0, 1.0, 2.0)
        c = coef[: harmonics + 1]
        return (np.cos(arg) * (w * c.real) - np.sin(arg) * (w * c.imag)).sum(1)

    return curve


def model_height(model: BodyModel) -> float:
    """The model's stated height, else its standing hip height / 0.53, m."""
    if model.spec.height_m:
        return float(model.spec.height_m)
    try:  # hip height is about 0.53 of stature
        return float(model.spec.coordinate("pelvis_ty").default) / 0.53
    except KeyError:
        return 1.75


def _qpos(model: BodyModel, q: np.ndarray) -> np.ndarray:
    return np.asarray(host.lift(model, q, np.zeros_like(q), np.zeros_like(q)).qpos)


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
        _periodic_curve(p, scale=swing) for p in (HIP_FLEXION_DEG, KNEE_FLEXION_DEG, ANKLE_DORSIFLEXION_DEG)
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


def _fill(model: BodyModel, phase: np.ndarray, swing: float) -> np.ndarray:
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
    stride = STRIDE_LENGTH_PER_HEIGHT * model_height(model) * math.sqrt(speed / DEMO_SPEED_M_S) * stride_scale
    phase = phase0 + speed / stride * t
    ix = {n_: i for i, n_ in enumerate(model.coordinate_names)}

    # Pelvis height over one stride: lift the body so that the lowest contact point is on y = 0.
    grid = np.arange(STRIDE_SAMPLES) / STRIDE_SAMPLES
    q_grid = _fill(model, grid, stride_scale)
    heights = contact_heights(model, q_grid).reshape(grid.size, -1)
    tau = FLOOR_SOFTMIN_M
    low = heights.min(1)
    softmin = low - tau * np.log(np.exp(-(heights - low[:, None]) / tau).sum(1))
    ty = _periodic_curve(q_grid[:, ix["pelvis_ty"]] - softmin, PELVIS_HEIGHT_HARMONICS)

    q = _fill(model, phase, stride_scale)
    q[:, ix["pelvis_tx"]] = speed * t
    q[:, ix["pelvis_ty"]] = ty(phase)
    if "pelvis_tz" in ix:
        q[:, ix["pelvis_tz"]] = PELVIS_SWAY_M * np.sin(2 * np.pi * phase)
    return t, q


# ------------------------------------------------------------------------------------------------
# Contact labels from the geometry
# ------------------------------------------------------------------------------------------------
CONTACT_HEIGHT_M = 0.025
"""A foot is in contact while its lowest contact point is below this height above the floor
(the synthetic feet rest within about 2 cm of it in stance and swing clear by >= 5 cm)."""
MIN_BOUT_FRAMES = 4
"""Contact bouts and gaps shorter than this many frames are removed (edge chatter)."""


def _runs(b: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of every run of True in a 1-D bool array."""
    d = np.diff(np.concatenate([[0], b.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _drop_short(b: np.ndarray, n: int, value: bool) -> np.ndarray:
    """Sets runs equal to ``value`` shorter than ``n`` frames (not touching an end) to ``not value``."""
    out = b.copy()
    for a, e in _runs(b == value):
        if e - a < n and a > 0 and e < b.size:
            out[a:e] = not value
    return out


def foot_contact(
    model: BodyModel, q: np.ndarray, threshold_m: float = CONTACT_HEIGHT_M, min_frames: int = MIN_BOUT_FRAMES
) -> Bool[np.ndarray, "T 2"]:
    """``(T, 2)`` contact labels of a synthetic walk from its foot heights (module docstring, 1)."""
    low = contact_heights(model, q).min(-1)  # (T, 2)
    c = low < threshold_m
    for k in range(2):
        c[:, k] = _drop_short(_drop_short(c[:, k], min_frames, False), min_frames, True)
    lower = np.argmin(low, axis=1)
    none = ~c.any(1)
    c[none, lower[none]] = True  # walking: never in flight
    return c


# ------------------------------------------------------------------------------------------------
# Ground-truth contact: the required wrench, split between the feet
# ------------------------------------------------------------------------------------------------
DOUBLE_SUPPORT_MIN_SHARE = 0.05
"""Share of the total force the unloading (loading) foot keeps at the end (start) of double
support, so that every labelled contact frame carries well over the 20 N contact threshold."""


COP_OFF_FOOT_M = 0.05
"""A COP farther than this from its foot's heel-toe segment is counted as off the foot (about the
half-width of a shoe sole)."""


class RequiredWrench(NamedTuple):
    """What the motion asks of the ground, per frame (world frame)."""

    force: Float[np.ndarray, "T 3"]  # N
    moment: Float[np.ndarray, "T 3"]  # N m, about the whole-body centre of mass
    com: Float[np.ndarray, "T 3"]  # m
    feet: Float[np.ndarray, "T 2 2 3"]  # heel and toe points per foot, m


def _com_sequence(model: BodyModel, qpos: np.ndarray) -> np.ndarray:
    m = host.c_model(model)
    d = mujoco.MjData(m)
    out = np.empty((qpos.shape[0], 3))
    for t in range(qpos.shape[0]):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        out[t] = d.subtree_com[0]
    return out


def required_wrench(model: BodyModel, q, qd, qdd, lifted: host.Lifted | None = None) -> RequiredWrench:
    """Total external wrench the motion requires: the root rows of inverse dynamics without
    contact are ``B w`` for a world wrench ``w = (force, moment about the COM)``, solved for ``w``
    (MuJoCo C on the host)."""
    lifted = host.lift(model, q, qd, qdd) if lifted is None else lifted
    com = _com_sequence(model, lifted.qpos)
    fd = host.frame_dynamics(model, q, qd, qdd, points=np.stack([com, com], 1), lifted=lifted)
    root = list(model.root_index)
    B = np.concatenate([fd.jac_force[:, 0][:, root], fd.jac_rot[:, 0][:, root]], axis=-1)  # (T, 6, 6)
    w = np.linalg.solve(B, fd.bias[:, root][..., None])[..., 0]
    return RequiredWrench(force=w[:, :3], moment=w[:, 3:], com=com, feet=fd.feet)


def _smoothstep(u: np.ndarray) -> np.ndarray:
    return u * u * (3.0 - 2.0 * u)


def _leading_foot(contact: np.ndarray, start: int, stop: int) -> int | None:
    """The foot that touched down at the start of the double-support run ``[start, stop)``."""
    if start > 0 and contact[start - 1].sum() == 1:
        return int(np.flatnonzero(~contact[start - 1])[0])
    if stop < contact.shape[0] and contact[stop].sum() == 1:
        return int(np.flatnonzero(contact[stop])[0])
    return None


def weight_transfer_share(
    contact: Bool[np.ndarray, "T 2"], min_share: float = DOUBLE_SUPPORT_MIN_SHARE
) -> Float[np.ndarray, "T 2"]:
    """Fraction of the total force on each foot: 1 in single support; in double support the
    leading foot's share rises from ``min_share`` to ``1 - min_share`` along a smoothstep (half
    each in a run whose leading foot cannot be told)."""
    c = np.asarray(contact, bool)
    share = c.astype(float)
    for a, e in _runs(c.all(1)):
        lead = _leading_foot(c, a, e)
        if lead is None:
            share[a:e] = 0.5
            continue
        u = (np.arange(a, e) - a + 0.5) / (e - a)
        s = min_share + (1.0 - 2.0 * min_share) * _smoothstep(u)
        share[a:e, lead] = s
        share[a:e, 1 - lead] = 1.0 - s
    return share


def split_wrench(
    wrench: RequiredWrench,
    contact: Bool[np.ndarray, "T 2"],
    share: Float[np.ndarray, "T 2"],
    cop_height: Float[np.ndarray, " 2"],
) -> Float[np.ndarray, "T 2 6"]:
    """Per-foot contact ``chi`` (T, 2, 6) that reproduces ``wrench`` exactly in contact frames.

    Forces ``share * force``; COPs on the floor planes, the minimum-norm deviation (weighted by
    vertical force, as in :mod:`ddid_jax.baselines.ko_badler`) from nominal points that satisfies
    the horizontal moment rows: the leading foot's heel and the trailing foot's toe in double
    support (unique in single support); free moments split like the force. Unloaded feet: zero.
    """
    c = np.asarray(contact, bool)
    f, n, com = wrench.force, wrench.moment, wrench.com
    force = share[..., None] * f[:, None, :]  # (T, 2, 3)
    heel, toe = wrench.feet[:, :, 0], wrench.feet[:, :, 1]
    # nominal point: heel for the foot taking load (share rising), toe for the other one
    rising = np.gradient(share, axis=0) > 0
    nominal = np.where(rising[..., None], heel, toe)
    uy = np.asarray(cop_height)[None, :] - com[:, 1:2]  # (T, 2)
    u0x, u0z = nominal[..., 0] - com[:, 0:1], nominal[..., 2] - com[:, 2:3]
    a = force[..., 1]
    bx = n[:, 2] + (uy * force[..., 0]).sum(1)
    bz = (uy * force[..., 2]).sum(1) - n[:, 0]
    denom = (a * a).sum(1)
    safe = np.where(denom > 0, denom, 1.0)[:, None]
    ux = u0x + a * (bx - (a * u0x).sum(1))[:, None] / safe
    uz = u0z + a * (bz - (a * u0z).sum(1))[:, None] / safe
    rest = n[:, 1] - (uz * force[..., 0] - ux * force[..., 2]).sum(1)
    chi = np.concatenate(
        [force, (com[:, 0:1] + ux)[..., None], (com[:, 2:3] + uz)[..., None], (share * rest[:, None])[..., None]],
        axis=-1,
    )
    return np.where(c[..., None], chi, 0.0)


class GroundTruth(NamedTuple):
    """Ground-truth contact and generalized forces of a synthetic clip."""

    contact: Bool[np.ndarray, "T 2"]
    chi: Float[np.ndarray, "T 2 6"]
    generalized: Float[np.ndarray, "T C"]  # inverse dynamics with chi; root rows ~ 0
    cop_off_foot_m: Float[np.ndarray, "T 2"]  # COP's floor distance from the heel-toe segment (0 unloaded)


def cop_off_foot(chi: np.ndarray, feet: np.ndarray, contact: np.ndarray) -> Float[np.ndarray, "T 2"]:
    """Horizontal distance of each loaded foot's COP from its heel-toe segment, m (0 unloaded).

    Nothing in :func:`split_wrench` keeps the COP under the foot (module docstring); this says
    how far off it is."""
    p = chi[..., [3, 4]]
    a, b = feet[:, :, 0][..., [0, 2]], feet[:, :, 1][..., [0, 2]]
    ab = b - a
    s = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    d = np.linalg.norm(p - (a + s[..., None] * ab), axis=-1)
    return np.where(contact, d, 0.0)


def ground_truth(model: BodyModel, q, qd, qdd, contact: np.ndarray, cop_height=None) -> GroundTruth:
    """The module docstring's steps 2-4 for one clip (MuJoCo C on the host); the floor is at
    ``cop_height`` (2,) under each foot, default 0."""
    cop_height = np.zeros(2) if cop_height is None else np.asarray(cop_height, float)
    lifted = host.lift(model, q, qd, qdd)
    w = required_wrench(model, q, qd, qdd, lifted)
    chi = split_wrench(w, contact, weight_transfer_share(contact), cop_height)
    cop3 = np.stack([chi[..., 3], np.broadcast_to(cop_height, chi.shape[:2]), chi[..., 4]], -1)
    gen = host.generalized_forces(model, q, qd, qdd, chi[..., :3], cop3, chi[..., 5], lifted=lifted)
    c = np.asarray(contact, bool)
    return GroundTruth(contact=c, chi=chi, generalized=gen, cop_off_foot_m=cop_off_foot(chi, w.feet, c))


# ------------------------------------------------------------------------------------------------
# The demo database
# ------------------------------------------------------------------------------------------------
DATASET = "SyntheticWalk"


@dataclasses.dataclass(frozen=True)
class WalkSpec:
    """One synthetic walk: subject body, gait parameters and the trial's name."""

    subject: str
    trial: str
    height_m: float
    mass_kg: float
    speed_m_s: float
    stride_scale: float = 1.0
    phase0: float = 0.0

    @property
    def subject_key(self) -> str:
        return f"{DATASET}/{self.subject}"

    @property
    def name(self) -> str:
        return f"{DATASET}/{self.subject}/{self.trial}"


DEMO_WALKS: tuple[WalkSpec, ...] = (
    WalkSpec("s1", "walk1", 1.60, 55.0, 1.00, 0.95, 0.10),
    WalkSpec("s1", "walk2", 1.60, 55.0, 1.30, 1.05, 0.60),
    WalkSpec("s2", "walk1", 1.70, 65.0, 1.10, 1.00, 0.30),
    WalkSpec("s2", "walk2", 1.70, 65.0, 1.40, 0.95, 0.80),
    WalkSpec("s3", "walk1", 1.78, 75.0, 1.20, 1.00, 0.00),
    WalkSpec("s3", "walk2", 1.78, 75.0, 1.50, 1.05, 0.45),
    WalkSpec("s4", "walk1", 1.88, 88.0, 1.15, 1.05, 0.20),
    WalkSpec("s4", "walk2", 1.88, 88.0, 1.35, 0.95, 0.70),
)
"""The demo database: four subjects (1.60-1.88 m, 55-88 kg), two walks each at 1.0-1.5 m/s with
step lengths 0.95-1.05 of the nominal one and different starting phases."""
DEMO_CLIP_S = 2.5
"""Clip length of the demo database (250 frames at 100 fps: about two strides)."""


def subject_record(key: str, model: BodyModel, height_m: float, mass_kg: float) -> SubjectRecord:
    """A database subject for a skeleton44 body (model spec stored, so it is rebuilt exactly)."""
    from ddid_jax.model.spec import spec_to_json

    return SubjectRecord(
        key=key, mass_kg=float(mass_kg), height_m=float(height_m), model_mjcf=model.mjcf,
        model_source="skeleton44", coordinate_names=tuple(model.coordinate_names),
        model_spec=spec_to_json(model.spec),
    )


def synthetic_trial(
    spec: WalkSpec, model: BodyModel, duration_s: float = DEMO_CLIP_S, fps: float = DEMO_FPS
) -> TrialRecord:
    """One walk of ``spec`` on ``model`` with its ground truth, as a database trial."""
    t, q = synthesize_walk(model, duration_s, fps, spec.speed_m_s, stride_scale=spec.stride_scale, phase0=spec.phase0)
    qd, qdd = derivatives(t, q, method="spline")
    contact = foot_contact(model, q)
    cop_height = np.zeros(2)
    gt = ground_truth(model, q, qd, qdd, contact, cop_height)
    T = t.size
    return TrialRecord(
        name=spec.name, subject=spec.subject_key, category="walk", time=t, fps=float(fps),
        coordinate_names=tuple(model.coordinate_names), q=q, qd=qd, qdd=qdd, chi=gt.chi,
        cop_height=cop_height, contact=gt.contact, measured=np.ones((T, 2), bool),
        sources={"generator": "ddid_jax.synthetic"},
        derived={
            "chi_aligned": gt.chi, "chi_reconciled": gt.chi, "tau": gt.generalized,
            "reconciled": np.ones(T, bool), "measured_checked": np.ones((T, 2), bool),
            "unmeasured_support": np.zeros(T, bool),
        },
        attrs={"speed_m_s": spec.speed_m_s, "stride_scale": spec.stride_scale, "phase0": spec.phase0,
               "ground_truth": "required wrench split by weight transfer (ddid_jax.synthetic)",
               "gt_cop_off_foot_max_m": float(gt.cop_off_foot_m.max()),
               "gt_cop_off_foot_frac": float((gt.cop_off_foot_m[gt.contact] > COP_OFF_FOOT_M).mean())},
    )


def write_synthetic_database(
    path: str | Path,
    walks: tuple[WalkSpec, ...] = DEMO_WALKS,
    *,
    duration_s: float = DEMO_CLIP_S,
    fps: float = DEMO_FPS,
    overwrite: bool = True,
    on_trial: Callable[[str], None] | None = None,
) -> dict[str, BodyModel]:
    """Writes ``walks`` with their ground truth as a motion database at ``path``.

    Returns the body model of every subject (keyed ``DATASET/SUBJECT``), built once each.
    """
    from ddid_jax.model.skeleton import skeleton44

    models: dict[str, BodyModel] = {}
    subjects, trials = [], []
    for spec in walks:
        if spec.subject_key not in models:
            models[spec.subject_key] = skeleton44(spec.height_m, spec.mass_kg)
            subjects.append(subject_record(spec.subject_key, models[spec.subject_key], spec.height_m, spec.mass_kg))
        if on_trial:
            on_trial(spec.name)
        trials.append(synthetic_trial(spec, models[spec.subject_key], duration_s, fps))
    write_database(path, subjects, trials, overwrite=overwrite)
    return models


__all__ = [
    "CONTACT_HEIGHT_M",
    "COP_OFF_FOOT_M",
    "DATASET",
    "DEMO_CLIP_S",
    "DEMO_WALKS",
    "DOUBLE_SUPPORT_MIN_SHARE",
    "GroundTruth",
    "RequiredWrench",
    "WalkSpec",
    "contact_heights",
    "cop_off_foot",
    "foot_contact",
    "ground_truth",
    "model_height",
    "required_wrench",
    "split_wrench",
    "subject_record",
    "synthesize_walk",
    "synthetic_trial",
    "weight_transfer_share",
    "write_synthetic_database",
]
