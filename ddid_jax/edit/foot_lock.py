"""Foot skate: a seeded corruption of clean motion, and the kinematic foot-lock baseline.

Issue 13, item 4 (the paper's Section 6.2). The physics-based filter is judged against a clean
motion corrupted the way captured motion is (planted feet that slide, jittery joints), and beside
the kinematic baseline practitioners use (lock each planted foot and fix the leg by inverse
kinematics). This module holds both of those and one measure of skate:

* :func:`add_foot_skate`: each stance's planted foot drifts smoothly by 2-5 cm in a random
  horizontal direction (the pelvis stays; the leg's joint angles change), plus smooth
  low-amplitude pose noise on every joint;
* :func:`foot_lock`: each planted foot locked at its mean stance position on the floor, the leg
  solved per frame by :func:`solve_leg_ik`, the correction faded in and out around the stance;
* :func:`planted_slip_mm`: mean horizontal motion per frame of the planted contact points.

Leg IK is damped Gauss-Newton (Levenberg-Marquardt) on the leg's coordinates (hip, knee, ankle,
subtalar; :data:`LEG_COORDINATES`) with exact Jacobians by :func:`jax.jacfwd` through the MJX
forward kinematics, float64, vmapped over frames and jitted once per model topology (the model is
an argument of the jitted function; frames go in fixed chunks of :data:`IK_CHUNK`). Everything
else is host-side numpy.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ddid_jax.contact import checked_surface_velocity, contact_points_world
from ddid_jax.errors import InputError
from ddid_jax.kinematics import butterworth_filtfilt, true_runs
from ddid_jax.model.build import BodyModel

__all__ = [
    "BLEND_FRAMES",
    "IK_CHUNK",
    "IK_DAMPING",
    "IK_ITERATIONS",
    "IK_REGULARISATION",
    "LEG_COORDINATES",
    "PLANTED_HEIGHT_M",
    "POSE_NOISE_CUTOFF_HZ",
    "POSE_NOISE_DEG",
    "add_foot_skate",
    "contact_points_sequence",
    "foot_lock",
    "leg_indices",
    "planted_slip_mm",
    "solve_leg_ik",
]

LEG_COORDINATES = ("hip_flexion", "hip_adduction", "hip_rotation", "knee_angle", "ankle_angle", "subtalar_angle")
"""Coordinates (suffix ``_r`` / ``_l``) the leg IK moves, those the model has; the contact points
hang from the calcaneus, so these are all the joints between the pelvis and them."""

IK_ITERATIONS = 12
"""Levenberg-Marquardt iterations per frame (fixed: the solve is vmapped and jitted)."""

IK_REGULARISATION = 1e-3
"""Weight [m/rad] of ``q_leg - q_input_leg`` beside the point residuals [m]: picks the solution
nearest the input where the points leave freedom, and keeps unreachable targets well posed; on a
reachable target it moves the solution by far less than a millimetre."""

IK_DAMPING = 1e-4
"""Levenberg-Marquardt damping [m^2/rad^2] added to ``J^T J`` (whose eigenvalues are 0.01-5 for
a leg's contact points): it steadies steps near a straight knee and leaves well-posed ones alone.
The damping is fixed, without step rejection, so that each iteration costs one forward pass
with tangents (and the jitted solve compiles in a fraction of an adaptive one's time)."""

IK_MAX_STEP = 0.3
"""Largest Gauss-Newton step [rad, Euclidean over the leg's coordinates] per iteration."""

IK_CHUNK = 128
"""Frames per call of the jitted solve (the last chunk padded): one compilation per model."""

PLANTED_HEIGHT_M = 0.01
"""A contact point of a foot in contact is planted while it is within this height [m] of the floor
level (a rolling foot's lifted heel or toe is not)."""

BLEND_FRAMES = 5
"""Default number of frames over which :func:`foot_lock` fades a stance's correction in before
touch-down and out after lift-off."""

POSE_NOISE_DEG = 0.5
"""Default RMS [deg] of :func:`add_foot_skate`'s pose noise, per joint."""

POSE_NOISE_CUTOFF_HZ = 3.0
"""Cut-off of the low-pass that shapes :func:`add_foot_skate`'s pose noise (4th-order Butterworth,
zero phase): noise that wobbles like a marker set's soft tissue, not frame-to-frame jitter."""


# ------------------------------------------------------------------------------------------------
# host-side checks and helpers
# ------------------------------------------------------------------------------------------------


def leg_indices(model: BodyModel) -> Int[np.ndarray, "2 n"]:
    """Indices into ``model.coordinate_names`` of each leg's IK coordinates, rows (right, left)."""
    names = model.coordinate_names
    legs = [[names.index(f"{c}_{s}") for c in LEG_COORDINATES if f"{c}_{s}" in names] for s in "rl"]
    if len(legs[0]) != len(legs[1]) or not any(f"knee_angle_{s}" in names for s in "rl") or not legs[0]:
        raise InputError(
            f"model {model.name!r}: the leg IK needs the same coordinates on both legs, including "
            f"knee_angle_r/_l; found {[names[i] for i in legs[0]]} and {[names[i] for i in legs[1]]}"
        )
    return np.array(legs, dtype=np.int32)


def _check_motion(fn: str, model: BodyModel, q, contact) -> tuple[np.ndarray, np.ndarray]:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != model.nc:
        raise InputError(f"{fn}: q must be (T, {model.nc}) for model {model.name!r}, got shape {q.shape}")
    if q.shape[0] < 2:
        raise InputError(f"{fn}: q needs at least 2 frames, got {q.shape[0]}")
    if not np.isfinite(q).all():
        t = int(np.argmax(~np.isfinite(q).all(axis=1)))
        raise InputError(f"{fn}: q is not finite at frame {t}")
    c = np.asarray(contact)
    if c.shape != (q.shape[0], 2):
        raise InputError(f"{fn}: contact must be (T, 2) = ({q.shape[0]}, 2) booleans (feet right, left), got shape {c.shape}")
    if c.dtype != bool:
        if not np.isin(c, (0, 1)).all():
            raise InputError(f"{fn}: contact must hold booleans (or 0/1), got values other than 0 and 1")
        c = c.astype(bool)
    return q, c


def _check_fps(fn: str, fps: float) -> float:
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"{fn}: fps must be a positive number, got {fps}")
    return float(fps)


def smoothstep(u: np.ndarray) -> np.ndarray:
    """Cubic smoothstep ``3u^2 - 2u^3`` of ``u`` clipped to [0, 1]."""
    u = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _horizontal(model: BodyModel) -> list[int]:
    return [k for k in range(3) if k != model.up_axis]


# ------------------------------------------------------------------------------------------------
# traced: forward kinematics and leg IK
# ------------------------------------------------------------------------------------------------


@eqx.filter_jit
def _points_chunk(model: BodyModel, q: Float[Array, "B nc"]) -> Float[Array, "B 2 M 3"]:
    return jax.vmap(lambda x: contact_points_world(model, x))(q)


def _chunked(fn, n_rows: int, *arrays: np.ndarray):
    """Run ``fn(*chunk)`` over fixed chunks of IK_CHUNK rows (last padded by repetition); numpy out."""
    n = max(1, int(np.ceil(n_rows / IK_CHUNK))) * IK_CHUNK
    padded = [np.concatenate([a, np.repeat(a[-1:], n - n_rows, axis=0)]) if n > n_rows else a for a in arrays]
    outs = []
    for s in range(0, n, IK_CHUNK):
        res = fn(*(jnp.asarray(a[s:s + IK_CHUNK]) for a in padded))
        outs.append(jax.tree_util.tree_map(np.asarray, res))
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs)[:n_rows], *outs)


def contact_points_sequence(model: BodyModel, q: Float[np.ndarray, "T nc"]) -> Float[np.ndarray, "T 2 M 3"]:
    """World positions of both feet's contact points over a clip, (T, 2, M, 3), as numpy."""
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != model.nc or q.shape[0] == 0:
        raise InputError(f"q must be (T, {model.nc}) for model {model.name!r}, got shape {q.shape}")
    return _chunked(lambda x: _points_chunk(model, x), q.shape[0], q)


def _ik_frame(
    model: BodyModel,
    q_ref: Float[Array, " nc"],
    leg: Int[Array, " n"],
    foot: Int[Array, ""],
    target: Float[Array, "M 3"],
    weight: Float[Array, " M"],
) -> tuple[Float[Array, " nc"], Float[Array, ""]]:
    """One frame's leg IK: (solved q, largest contact-point distance to its target [m])."""
    x_ref = q_ref[leg]

    def points(x):
        return jnp.take(contact_points_world(model, q_ref.at[leg].set(x)), foot, axis=0)

    def residual(x):
        r = (weight[:, None] * (points(x) - target)).ravel()
        return jnp.concatenate([r, IK_REGULARISATION * (x - x_ref)])

    def with_value(x):
        r = residual(x)
        return r, r

    def iteration(x, _):
        jac, r = jax.jacfwd(with_value, has_aux=True)(x)
        a = jac.T @ jac + IK_DAMPING * jnp.eye(x.shape[0])
        dx = -jnp.linalg.solve(a, jac.T @ r)
        dx = dx * jnp.minimum(1.0, IK_MAX_STEP / jnp.maximum(jnp.linalg.norm(dx), 1e-12))
        return x + dx, None

    x, _ = jax.lax.scan(iteration, x_ref, None, length=IK_ITERATIONS)
    err = jnp.max(jnp.where(weight > 0, jnp.linalg.norm(points(x) - target, axis=-1), 0.0))
    return q_ref.at[leg].set(x), err


@eqx.filter_jit
def _ik_chunk(model, q_ref, leg, foot, target, weight):
    return jax.vmap(lambda a, b, c, d, e: _ik_frame(model, a, b, c, d, e))(q_ref, leg, foot, target, weight)


def solve_leg_ik(
    model: BodyModel,
    q: Float[np.ndarray, "N nc"],
    feet: Int[np.ndarray, " N"],
    targets: Float[np.ndarray, "N M 3"],
    weights: Float[np.ndarray, "N M"] | None = None,
) -> tuple[Float[np.ndarray, "N nc"], Float[np.ndarray, " N"]]:
    """Per row, move one leg so that its foot's contact points reach their targets.

    Row ``i`` changes only the coordinates of leg ``feet[i]`` (0 right, 1 left;
    :func:`leg_indices`) of ``q[i]``, minimising ``sum_j w_ij^2 |p_j(q) - targets[i, j]|^2 +
    IK_REGULARISATION^2 |q_leg - q[i]_leg|^2`` over the contact points ``p_j``
    (:func:`ddid_jax.contact.contact_points_world`) by :data:`IK_ITERATIONS` damped Gauss-Newton
    (Levenberg-Marquardt, damping :data:`IK_DAMPING`, steps capped at :data:`IK_MAX_STEP`)
    iterations from ``q[i]``, the Jacobian by ``jax.jacfwd``. Rows are independent frames;
    ``weights`` (default 1) weigh each point, 0 leaving it free.

    Returns the solved coordinates and, per row, the largest distance [m] of a contact point
    from its target among the weighted ones (the IK's reach: small on a reachable target, the
    shortfall otherwise).
    """
    q = np.asarray(q, dtype=np.float64)
    feet = np.asarray(feet)
    targets = np.asarray(targets, dtype=np.float64)
    m = len(model.feet[0].contact_points)
    n = q.shape[0] if q.ndim == 2 else -1
    if q.ndim != 2 or q.shape[1] != model.nc or n == 0:
        raise InputError(f"solve_leg_ik: q must be (N, {model.nc}) with N >= 1, got shape {q.shape}")
    if feet.shape != (n,) or not np.isin(feet, (0, 1)).all():
        raise InputError(f"solve_leg_ik: feet must be ({n},) of 0 (right) or 1 (left), got shape {feet.shape}")
    if targets.shape != (n, m, 3):
        raise InputError(f"solve_leg_ik: targets must be ({n}, {m}, 3), got shape {targets.shape}")
    weights = np.ones((n, m)) if weights is None else np.asarray(weights, dtype=np.float64)
    if weights.shape != (n, m) or not (np.isfinite(weights).all() and (weights >= 0).all()):
        raise InputError(f"solve_leg_ik: weights must be ({n}, {m}) non-negative numbers, got shape {weights.shape}")
    if not (np.isfinite(q).all() and np.isfinite(targets).all()):
        raise InputError("solve_leg_ik: q and targets must be finite")
    legs = leg_indices(model)[feet.astype(np.int64)]
    return _chunked(
        lambda a, b, c, d, e: _ik_chunk(model, a, b, c, d, e),
        n, q, legs, feet.astype(np.int32), targets, weights,
    )


# ------------------------------------------------------------------------------------------------
# stance-wise corrections
# ------------------------------------------------------------------------------------------------


def _stances(contact: np.ndarray) -> list[tuple[int, int, int]]:
    """Every stance as ``(foot, start, stop)`` (half-open), feet right then left."""
    return [(k, a, b) for k in range(2) for a, b in true_runs(contact[:, k])]


def _corrected(
    model: BodyModel,
    q: np.ndarray,
    contact: np.ndarray,
    targets: dict[tuple[int, int, int], tuple[np.ndarray, np.ndarray]],
    blend_frames: int,
) -> np.ndarray:
    """``q`` with each stance's leg solved to its targets, the stance-end corrections faded out.

    Inside a stance the leg is the IK solution; over the ``blend_frames`` frames before its
    touch-down and after its lift-off (those where that foot is not in contact) the correction of
    the stance's first (last) frame is added, weighted by a smoothstep that falls from 1 next to
    the stance to 0, so the swing joins the locked stance without a jump.
    """
    stances = list(targets)
    if not stances:
        return q.copy()
    rows = np.concatenate([np.arange(a, b) for _, a, b in stances])
    feet = np.concatenate([np.full(b - a, k) for k, a, b in stances])
    tg = np.concatenate([targets[s][0] for s in stances])
    wt = np.concatenate([targets[s][1] for s in stances])
    solved, _ = solve_leg_ik(model, q[rows], feet, tg, wt)
    legs = leg_indices(model)
    dq = np.zeros_like(q)
    i = 0
    T = q.shape[0]
    fade = smoothstep(1.0 - np.arange(1, blend_frames + 1) / (blend_frames + 1.0))
    for k, a, b in stances:
        d = solved[i:i + b - a] - q[a:b]
        i += b - a
        cols = legs[k]
        dq[a:b, cols] = d[:, cols]
        for j, w in enumerate(fade, start=1):
            for t, edge in ((a - j, 0), (b - 1 + j, -1)):
                if 0 <= t < T and not contact[t, k]:
                    dq[t, cols] += w * d[edge, cols]
    return q + dq


# ------------------------------------------------------------------------------------------------
# public: corruption, baseline, measure
# ------------------------------------------------------------------------------------------------


def add_foot_skate(
    model: BodyModel,
    q: Float[np.ndarray, "T nc"],
    contact: Bool[np.ndarray, "T 2"],
    *,
    seed: int,
    drift_m: tuple[float, float] = (0.02, 0.05),
    pose_noise_deg: float = POSE_NOISE_DEG,
    fps: float,
    blend_frames: int = BLEND_FRAMES,
) -> Float[np.ndarray, "T nc"]:
    """Clean motion with foot skate and pose noise added, deterministic for ``seed``.

    Skate: in each stance (a run of True in ``contact[:, k]``, feet right then left) the planted
    foot's contact points are displaced by ``D u (s(tau) - 1/2)``, with ``D`` drawn uniformly in
    ``drift_m`` [m], ``u`` a uniformly random horizontal direction, ``s`` the cubic smoothstep and
    ``tau`` running from 0 at the stance's first frame to 1 at its last: the foot slides smoothly
    by ``D`` over the stance and its mean stance position is the clean one. The displacement is
    realised by that leg's joint angles (:func:`solve_leg_ik` from the clean pose; the pelvis and
    every other coordinate stay) and faded out over ``blend_frames`` swing frames on both sides,
    as :func:`foot_lock` fades its correction.

    Pose noise: every coordinate but the root's (``model.root_index``) gets independent Gaussian
    noise, low-passed at :data:`POSE_NOISE_CUTOFF_HZ` (4th-order Butterworth, zero phase: a flat
    spectrum below the cut-off, falling 80 dB per decade above it) and scaled to an RMS of exactly
    ``pose_noise_deg`` [deg] over the clip; 0 turns it off.

    Host arrays in, a new (T, nc) array out; ``fps`` is the frame rate [Hz].
    """
    fn = "add_foot_skate"
    q, contact = _check_motion(fn, model, q, contact)
    fps = _check_fps(fn, fps)
    lo, hi = (float(v) for v in np.asarray(drift_m, dtype=np.float64).reshape(2))
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo <= hi):
        raise InputError(f"{fn}: drift_m must be (low, high) with 0 <= low <= high metres, got {tuple(drift_m)}")
    if not (np.isfinite(pose_noise_deg) and pose_noise_deg >= 0):
        raise InputError(f"{fn}: pose_noise_deg must be a non-negative number, got {pose_noise_deg}")
    if int(blend_frames) != blend_frames or blend_frames < 0:
        raise InputError(f"{fn}: blend_frames must be a non-negative integer, got {blend_frames}")
    rng = np.random.default_rng(seed)
    horiz = _horizontal(model)
    stances = _stances(contact)
    pts = contact_points_sequence(model, q) if stances else None
    targets = {}
    for k, a, b in stances:
        D = rng.uniform(lo, hi)
        phi = rng.uniform(0.0, 2.0 * np.pi)
        u = np.zeros(3)
        u[horiz] = (np.cos(phi), np.sin(phi))
        tau = np.arange(b - a) / max(b - a - 1, 1)
        shift = D * (smoothstep(tau) - 0.5)[:, None] * u[None]  # (n, 3)
        p = pts[a:b, k] + shift[:, None, :]
        targets[(k, a, b)] = (p, np.ones(p.shape[:2]))
    out = _corrected(model, q, contact, targets, int(blend_frames))
    if pose_noise_deg > 0:
        cols = np.array([i for i in range(model.nc) if i not in set(model.root_index)], dtype=np.int64)
        white = rng.standard_normal((q.shape[0], cols.size))
        shaped = butterworth_filtfilt(white, fps, min(POSE_NOISE_CUTOFF_HZ, 0.45 * fps))
        shaped /= np.sqrt(np.mean(shaped**2, axis=0, keepdims=True))
        out[:, cols] += np.deg2rad(pose_noise_deg) * shaped
    return out


def foot_lock(
    model: BodyModel,
    q: Float[np.ndarray, "T nc"],
    contact: Bool[np.ndarray, "T 2"],
    *,
    fps: float,
    blend_frames: int = BLEND_FRAMES,
    surface_velocity: Float[np.ndarray, " 3"] | None = None,
) -> Float[np.ndarray, "T nc"]:
    """The kinematic foot-skate baseline: lock each planted foot by leg IK, blend at the ends.

    For each stance (a run of True in ``contact[:, k]``) the floor level is the median over the
    stance frames of the foot's lowest contact point's height, and a contact point is planted in
    the frames where it is within :data:`PLANTED_HEIGHT_M` of it (a rolling foot plants its heel
    first, then the whole sole, then its toe). Each point is locked, in the frames where it is
    planted, at its mean horizontal position over those frames and at the floor level; unplanted
    points are left free. :func:`solve_leg_ik` solves the leg's coordinates per frame for those
    targets; only that leg's coordinates (:func:`leg_indices`) change. The
    correction of the stance's first and last frames is faded in over the ``blend_frames`` swing
    frames before touch-down and out over those after lift-off by a smoothstep, so the whole
    stance stays locked and the swing joins it smoothly.

    On a treadmill (``surface_velocity``, m/s, :func:`ddid_jax.contact.support_surface_velocity`)
    a planted point is locked to the belt: its target moves with it, from its mean position
    relative to the belt.

    ``fps`` [Hz] is checked and names the clip's rate (the blend is in frames). Host arrays in, a
    new (T, nc) array out.
    """
    fn = "foot_lock"
    belt = checked_surface_velocity(surface_velocity, model, f"{fn}: surface_velocity")
    q, contact = _check_motion(fn, model, q, contact)
    _check_fps(fn, fps)
    if int(blend_frames) != blend_frames or blend_frames < 0:
        raise InputError(f"{fn}: blend_frames must be a non-negative integer, got {blend_frames}")
    stances = _stances(contact)
    if not stances:
        return q.copy()
    up = model.up_axis
    pts = contact_points_sequence(model, q)
    targets = {}
    for k, a, b in stances:
        p = pts[a:b, k]  # (n, M, 3)
        floor = np.median(p[..., up].min(axis=1))
        planted = p[..., up] <= floor + PLANTED_HEIGHT_M  # (n, M)
        w = planted.astype(np.float64)
        carried = np.arange(b - a)[:, None, None] / float(fps) * belt  # (n, 1, 3) the belt's travel
        locked = (w[..., None] * (p - carried)).sum(axis=0) / np.maximum(w.sum(axis=0), 1.0)[:, None]
        locked[:, up] = floor
        target = locked[None] + carried
        target[..., up] = floor
        targets[(k, a, b)] = (target, w)
    return _corrected(model, q, contact, targets, int(blend_frames))


def planted_slip_mm(
    model: BodyModel,
    q: Float[np.ndarray, "T nc"],
    contact: Bool[np.ndarray, "T 2"],
    *,
    fps: float | None = None,
    surface_velocity: Float[np.ndarray, " 3"] | None = None,
) -> float:
    """Mean horizontal motion [mm per frame] of the planted contact points (relative to the
    support surface: ``surface_velocity`` m/s, a treadmill belt, with the clip's ``fps``).

    Over every pair of consecutive frames in which a foot is in contact (``contact[t, k]`` and
    ``contact[t + 1, k]``), the horizontal displacement of each of that foot's contact points that
    is planted in both frames (within :data:`PLANTED_HEIGHT_M` of the floor level: the median of
    the lowest contact point's height over the contact frames), averaged over those points and
    frame pairs; 0 when none is.
    """
    q, contact = _check_motion("planted_slip_mm", model, q, contact)
    belt = checked_surface_velocity(surface_velocity, model, "planted_slip_mm: surface_velocity")
    if belt.any():
        belt = belt / _check_fps("planted_slip_mm", fps if fps is not None else float("nan"))
    both = contact[1:] & contact[:-1]  # (T-1, 2)
    if not both.any():
        return 0.0
    horiz = _horizontal(model)
    pts = contact_points_sequence(model, q)  # (T, 2, M, 3)
    h = pts[..., model.up_axis]
    floor = np.median(h.min(axis=2)[contact])
    low = h <= floor + PLANTED_HEIGHT_M  # (T, 2, M)
    planted = both[..., None] & low[1:] & low[:-1]
    if not planted.any():
        return 0.0
    step = np.linalg.norm(np.diff(pts[..., horiz], axis=0) - belt[horiz], axis=-1)  # (T-1, 2, M)
    return float(1e3 * step[planted].mean())
