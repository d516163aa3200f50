"""Foot-ground contact: contact states (motion primitives), contact labels from measured forces
or from kinematics alone, the friction-pyramid basis and the world positions of the contact
points.

Conventions
-----------
Feet are ordered ``FEET = ("r", "l")``; the ground frame is OpenSim's (+Y up, ``up_axis = 1``),
and per-foot ``chi`` is ``(fx, fy, fz, cop_x, cop_z, tau_y)`` (see :mod:`ddid_jax.io.database`).

Motion primitives (paper Sec. 5.2)
----------------------------------
The paper segments motions into four contact configurations: right foot contact, left foot
contact, double contact and flight. Here they are ``PRIMITIVES = ("flight", "right", "left",
"double")`` with integer codes 0..3, i.e. ``code = right + 2 * left`` for the two contact
booleans, so a code is also a 2-bit mask (bit 0 right, bit 1 left).

Contact labels
--------------
* :func:`labels_from_forces`: a foot is in contact when its vertical force exceeds 20 N
  (DESIGN.md; the paper gives no threshold).
* :func:`labels_from_kinematics`: contact from the motion alone (the paper does not say how an
  input motion without forces is segmented; it needs its contact states, Sec. 5.2). A foot is
  in contact when one of its contact points is *low* and *at rest on the support surface*; see
  :class:`KinematicContactOptions` for every threshold and why it is set the way it is.

Friction pyramid (paper Sec. 5.4, Eq. 20)
-----------------------------------------
:func:`friction_basis` gives the paper's 4 basis vectors per contact point. The paper only says
they "approximately span the friction cone"; here they are the 4 edges of the pyramid
*inscribed* in the Coulomb cone ``|F_horizontal| <= mu F_vertical``, along the +-X and +-Z
horizontal axes: every non-negative combination is inside the cone, and the pyramid touches the
cone along its 4 edges.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ddid_jax import dynamics
from ddid_jax.errors import InputError
from ddid_jax.kinematics import true_runs
from ddid_jax.model.build import BodyModel
from ddid_jax.constants import STANDARD_GRAVITY

__all__ = [
    "PRIMITIVES",
    "FLIGHT",
    "RIGHT",
    "LEFT",
    "DOUBLE",
    "DEFAULT_MU",
    "FORCE_THRESHOLD_N",
    "FloorEstimate",
    "KinematicContactOptions",
    "LAB_FLOOR_TOLERANCE",
    "SOLE_OFFSET",
    "KinematicContactDetail",
    "contact_from_codes",
    "contact_point_kinematics",
    "contact_points_world",
    "distance_outside_polygon",
    "project_onto_polygon",
    "floor_height_from_kinematics",
    "friction_basis",
    "kinematic_contact_detail",
    "label_agreement",
    "labels_from_forces",
    "labels_from_kinematics",
    "point_forces_wrench",
    "primitive_codes",
    "checked_surface_velocity",
    "support_surface_velocity",
    "TREADMILL_MIN_SPEED",
]

PRIMITIVES: tuple[str, str, str, str] = ("flight", "right", "left", "double")
"""Contact states (motion primitives of the paper's Sec. 5.2), indexed by their code 0..3."""
FLIGHT, RIGHT, LEFT, DOUBLE = 0, 1, 2, 3

DEFAULT_MU = 0.8
"""Friction coefficient of the data acquisition environment (paper Sec. 5.4)."""

FORCE_THRESHOLD_N = 20.0
"""Vertical force above which a foot counts as loaded (DESIGN.md), N."""

UP_AXIS = 1  # OpenSim ground frame, +Y up


# ------------------------------------------------------------------------------------------------
# Contact states
# ------------------------------------------------------------------------------------------------
def labels_from_forces(
    chi: Float[np.ndarray, "T 2 6"], threshold_n: float = FORCE_THRESHOLD_N
) -> Bool[np.ndarray, "T 2"]:
    """Contact per frame and foot from measured contact: vertical force ``fy > threshold_n``.

    Strictly greater, as the importer's ``contact`` labels. Works on numpy or JAX arrays
    (returns the same kind).
    """
    xp = jnp if isinstance(chi, jax.Array) else np
    chi = xp.asarray(chi)
    if chi.ndim != 3 or chi.shape[1:] != (2, 6):
        raise InputError(f"chi must be (T, 2, 6), got shape {tuple(chi.shape)}")
    return chi[..., UP_AXIS] > threshold_n


def primitive_codes(contact: Bool[np.ndarray, "T 2"]) -> Int[np.ndarray, " T"]:
    """Primitive code per frame: 0 flight, 1 right, 2 left, 3 double (``right + 2 * left``)."""
    xp = jnp if isinstance(contact, jax.Array) else np
    c = xp.asarray(contact)
    if c.ndim != 2 or c.shape[1] != 2:
        raise InputError(f"contact must be (T, 2), got shape {tuple(c.shape)}")
    c = c.astype(bool)
    return c[:, 0].astype(np.int32) + 2 * c[:, 1].astype(np.int32)


def contact_from_codes(codes: Int[np.ndarray, " T"]) -> Bool[np.ndarray, "T 2"]:
    """Inverse of :func:`primitive_codes`: (T,) codes 0..3 -> (T, 2) contact booleans."""
    xp = jnp if isinstance(codes, jax.Array) else np
    k = xp.asarray(codes)
    return xp.stack([(k & 1) != 0, (k & 2) != 0], axis=-1)


# ------------------------------------------------------------------------------------------------
# Contact points and the friction pyramid (pure JAX, one frame)
# ------------------------------------------------------------------------------------------------
def distance_outside_polygon(p: Float[np.ndarray, " 2"], pts: Float[np.ndarray, "M 2"]) -> float:
    """Distance (same unit as the points) of the 2-D point ``p`` outside the convex hull of
    ``pts`` (a foot's support polygon); 0 inside or on it. Collinear or coincident points make a
    segment or a point. Host numpy (scipy's Qhull); used by the synthetic library's and the
    editors' validity checks."""
    from scipy.spatial import ConvexHull, QhullError

    p, pts = np.asarray(p, np.float64), np.asarray(pts, np.float64)
    try:
        hull = ConvexHull(pts)
        if (hull.equations[:, :2] @ p + hull.equations[:, 2] <= 1e-12).all():
            return 0.0
        verts = pts[hull.vertices]
    except (QhullError, ValueError):  # degenerate hull: the distance to its edges is still right
        verts = pts
    a, b = verts, np.roll(verts, -1, axis=0)
    ab = b - a
    u = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-30), 0.0, 1.0)
    return float(np.min(np.linalg.norm(p - (a + u[:, None] * ab), axis=1)))


def project_onto_polygon(p: Float[Array, " 2"], pts: Float[Array, "M 2"]) -> Float[Array, " 2"]:
    """The point of the convex hull of ``pts`` (a foot's support polygon) nearest the 2-D point
    ``p``: ``p`` itself inside or on it. Pure JAX (differentiable almost everywhere; vmap it).

    Inside: ``p`` lies in one of the triangles of three of the points (they cover the hull).
    Outside: the nearest point of the hull lies on one of its edges, and every segment between
    two of the points lies in the hull, so the nearest point over all those segments is it.
    """
    import itertools

    m = pts.shape[0]
    inside = jnp.zeros((), bool)
    for i, j, k in itertools.combinations(range(m), 3):
        a, b, c = pts[i], pts[j], pts[k]
        det = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        ok = jnp.abs(det) > 1e-12
        safe = jnp.where(ok, det, 1.0)
        l1 = ((b[0] - p[0]) * (c[1] - p[1]) - (b[1] - p[1]) * (c[0] - p[0])) / safe
        l2 = ((c[0] - p[0]) * (a[1] - p[1]) - (c[1] - p[1]) * (a[0] - p[0])) / safe
        l3 = 1.0 - l1 - l2
        inside = inside | (ok & (l1 >= 0) & (l2 >= 0) & (l3 >= 0))
    best = pts[0]
    best_d = jnp.sum((p - pts[0]) ** 2)
    for i, j in itertools.combinations(range(m), 2):
        a, ab = pts[i], pts[j] - pts[i]
        u = jnp.clip(jnp.dot(p - a, ab) / jnp.maximum(jnp.dot(ab, ab), 1e-30), 0.0, 1.0)
        x = a + u * ab
        d = jnp.sum((p - x) ** 2)
        best = jnp.where(d < best_d, x, best)
        best_d = jnp.minimum(d, best_d)
    return jnp.where(inside, p, best)


@jax.jit
def friction_basis(mu: float = DEFAULT_MU) -> Float[Array, "4 3"]:
    """The 4 unit edge vectors of the friction pyramid inscribed in the cone of coefficient mu.

    Rows are ``(+-mu, 1, 0) / sqrt(1 + mu^2)`` and ``(0, 1, +-mu) / sqrt(1 + mu^2)`` in the
    ground frame (+Y up): edges along +X, +Z, -X, -Z, in that order. The paper's ``B_m`` (3 x 4)
    is the transpose. Differentiable in ``mu`` (motion editing changes it).
    """
    mu = jnp.asarray(mu, dtype=jnp.result_type(float))
    one = jnp.ones_like(mu)
    zero = jnp.zeros_like(mu)
    rows = jnp.stack(
        [
            jnp.stack([mu, one, zero]),
            jnp.stack([zero, one, mu]),
            jnp.stack([-mu, one, zero]),
            jnp.stack([zero, one, -mu]),
        ]
    )
    return rows / jnp.sqrt(1.0 + mu * mu)


def _foot_point_lists(model: BodyModel) -> tuple[tuple[tuple[int, tuple[float, float, float]], ...], int]:
    counts = {len(f.contact_points) for f in model.feet}
    if len(counts) != 1 or 0 in counts:
        raise InputError(
            f"model {model.name!r}: both feet need the same non-zero number of contact points, "
            f"got {[len(f.contact_points) for f in model.feet]}"
        )
    pts = tuple(p for f in model.feet for p in f.contact_points)
    return pts, counts.pop()


def contact_points_world(model: BodyModel, q: Float[Array, " nc"]) -> Float[Array, "2 M 3"]:
    """World positions of each foot's contact points, [foot (r, l), point, xyz] (one frame).

    The points are ``BodyModel.feet[k].contact_points`` (for OpenSim models: heel, medial and
    lateral MTP, toe tip, all fixed to the calcaneus). Pure JAX; vmap over frames.
    """
    pts, m = _foot_point_lists(model)
    return dynamics.body_points(model, q, pts).reshape(2, m, 3)


def contact_point_kinematics(
    model: BodyModel, q: Float[Array, " nc"], qd: Float[Array, " nc"]
) -> tuple[Float[Array, "2 M 3"], Float[Array, "2 M 3"]]:
    """Positions and velocities (``d/dt`` along ``qd``, by ``jax.jvp``) of the contact points."""
    return jax.jvp(lambda x: contact_points_world(model, x), (q,), (qd,))


def point_forces_wrench(
    points: Float[Array, "M 3"],
    forces: Float[Array, "M 3"],
    cop: Float[Array, " 3"],
    up_axis: int = UP_AXIS,
) -> tuple[Float[Array, " 3"], Float[Array, ""]]:
    """Net force and free moment of point forces at contact points, about the COP (Eq. 21).

    ``F = sum_m f_m`` and ``tau = (sum_m (pos_m - cop) x f_m)[up]``: the vertical component of
    the moment about the centre of pressure, the paper's ``tau_z`` (the horizontal components
    are what makes ``cop`` the centre of pressure and are not returned). With
    ``forces = w @ friction_basis(mu)`` per point this is the conversion of the paper's Eq. 21.
    """
    force = jnp.sum(forces, axis=0)
    moment = jnp.sum(jnp.cross(points - cop[None, :], forces), axis=0)
    return force, moment[up_axis]


# ------------------------------------------------------------------------------------------------
# Contact from kinematics
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class KinematicContactOptions:
    """Thresholds of :func:`labels_from_kinematics`, relative to the body.

    Lengths are fractions of the model's leg length ``L``
    (:func:`ddid_jax.preprocess.reconcile.leg_length`, the paper's ``len`` of Eq. 17, about 1 m
    for an adult OpenSim model); speeds are fractions of ``sqrt(g L)``, the speed scale of legged
    locomotion (Froude number 1, about 3 m/s), so one set of options fits any body size and any
    gait from walking to sprinting. The values were chosen from these scales and checked, not
    fitted, on the 10 development trials (per-frame agreement with the 20 N force labels 0.93 to
    0.99 on the scored frames, walking, running, sprinting and drop jumps alike).

    Attributes:
        height_on: a contact point is low enough to *enter* contact below this height above its
            own reference height (fraction of L; 0.03 L ~ 3 cm: heel pad and sole compression
            plus IK noise).
        height_off: ... and stays in contact below this height. Equal to ``height_on`` by
            default: the height of a point resting on the floor is smooth, only its speed
            chatters, so the hysteresis is in speed.
        speed_on: speed relative to the support surface below which a low point enters
            contact (fraction of sqrt(g L); 0.1 ~ 0.3 m/s: a foot at rest, up to filter noise).
        speed_off: ... and below which it stays in contact (0.5 ~ 1.5 m/s). Loose because
            low-pass filtered kinematics (6-12 Hz) spread the foot's deceleration at touch-down
            and its acceleration at lift-off over several frames, while the plates see the load
            at once.
        min_contact_s: contact bouts shorter than this are dropped, s (0.03 s = 3 frames at
            100 Hz; a sprint stance lasts ~0.1 s).
        min_gap_s: gaps between contact bouts shorter than this are filled, s (running flight
            lasts ~0.1 s).
        reference_quantile: each contact point's reference ("on the ground") height is this
            quantile of its height over the trial. The points (calcaneus origin, MTP joint
            centres) sit a model- and calibration-dependent distance above the sole, so the
            floor itself (``cop_height``) is not a usable reference; in every trial with ground
            contact a point is at its lowest during stance. (A trial that never touches the
            floor, or starts on a box for most of its frames, needs another reference.)
    """

    height_on: float = 0.03
    height_off: float = 0.03
    speed_on: float = 0.1
    speed_off: float = 0.5
    min_contact_s: float = 0.03
    min_gap_s: float = 0.03
    reference_quantile: float = 0.02

    def __post_init__(self) -> None:
        if not 0 < self.height_on <= self.height_off:
            raise InputError(f"need 0 < height_on <= height_off, got {self.height_on}, {self.height_off}")
        if not 0 < self.speed_on <= self.speed_off:
            raise InputError(f"need 0 < speed_on <= speed_off, got {self.speed_on}, {self.speed_off}")
        if self.min_contact_s < 0 or self.min_gap_s < 0:
            raise InputError("min_contact_s and min_gap_s must be >= 0")
        if not 0 <= self.reference_quantile < 0.5:
            raise InputError(f"reference_quantile must be in [0, 0.5), got {self.reference_quantile}")


@dataclasses.dataclass(frozen=True)
class KinematicContactDetail:
    """What :func:`kinematic_contact_detail` computed (per frame, foot and contact point).

    Attributes:
        contact: (T, 2) the labels.
        height: (T, 2, M) height of each contact point above its reference height, m.
        speed: (T, 2, M) speed of each point relative to the support surface, m/s.
        reference_height: (2, M) each point's reference height (world up coordinate), m.
        surface_velocity: (3,) velocity of the support surface (a treadmill belt), m/s.
        leg_length: the model's leg length L, m.
        enter, stay: (T, 2) the two hysteresis conditions before the bout-length filter.
    """

    contact: Bool[np.ndarray, "T 2"]
    height: Float[np.ndarray, "T 2 M"]
    speed: Float[np.ndarray, "T 2 M"]
    reference_height: Float[np.ndarray, "2 M"]
    surface_velocity: Float[np.ndarray, " 3"]
    leg_length: float
    enter: Bool[np.ndarray, "T 2"]
    stay: Bool[np.ndarray, "T 2"]


def _hysteresis(enter: np.ndarray, stay: np.ndarray, min_contact: int, min_gap: int) -> np.ndarray:
    """Runs of ``stay | enter`` that contain an ``enter`` frame; short gaps filled, short bouts
    dropped (gaps touching either end of the trial are never filled)."""
    T = enter.shape[0]
    c = np.zeros(T, dtype=bool)
    for a, b in true_runs(stay | enter):
        if enter[a:b].any():
            c[a:b] = True
    for a, b in true_runs(~c):
        if b - a < min_gap and a > 0 and b < T:
            c[a:b] = True
    for a, b in true_runs(c):
        if b - a < min_contact:
            c[a:b] = False
    return c


_LAST_POINTS: list = []  # [(model, digest of q and qd, (positions, velocities))], the last clip asked


def _point_kinematics_sequence(model: BodyModel, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 2, M, 3) positions and velocities of the contact points, as numpy (the last clip's
    are kept: the floor estimate and the labels of one recording ask for the same ones)."""
    import hashlib

    q, qd = np.asarray(q, np.float64), np.asarray(qd, np.float64)
    digest = hashlib.sha1(np.ascontiguousarray(q).tobytes() + np.ascontiguousarray(qd).tobytes() + str(q.shape).encode()).hexdigest()
    if _LAST_POINTS and _LAST_POINTS[0][0] is model and _LAST_POINTS[0][1] == digest:
        p, v = _LAST_POINTS[0][2]
        return p.copy(), v.copy()
    from ddid_jax.dynamics import host

    pts, m = _foot_point_lists(model)
    p, v = host.point_kinematics(model, q, qd, pts)  # MuJoCo C: no MJX program to load or compile
    p, v = p.reshape(q.shape[0], 2, m, 3), v.reshape(q.shape[0], 2, m, 3)
    _LAST_POINTS[:] = [(model, digest, (p, v))]
    return p.copy(), v.copy()


def kinematic_contact_detail(
    model: BodyModel,
    q: Float[np.ndarray, "T nc"],
    qd: Float[np.ndarray, "T nc"],
    fps: float,
    options: KinematicContactOptions = KinematicContactOptions(),
    *,
    surface_velocity: Sequence[float] | None = None,
) -> KinematicContactDetail:
    """Contact of each foot inferred from the kinematics alone, with the quantities behind it.

    A foot is in contact when one of its contact points is low and at rest on the support
    surface. Per point (world frame, from :func:`contact_point_kinematics`, jitted and vmapped):

    * ``height = y - reference`` with ``reference`` the ``options.reference_quantile`` of the
      point's height over the trial (see :class:`KinematicContactOptions`);
    * ``speed = || v - surface_velocity ||`` (3-D: a point still descending onto the floor or
      rising off it is not at rest). The support surface moves on a treadmill; unless given,
      its velocity is estimated as the median horizontal velocity of all points while they
      are below ``height_on`` (the belt speed on a treadmill, ~0 overground), vertical 0.

    ``enter = any point with height < height_on L and speed < speed_on sqrt(g L)``,
    ``stay = any point with height < height_off L and speed < speed_off sqrt(g L)``; a contact
    bout is a run of ``stay`` frames containing at least one ``enter`` frame (hysteresis
    symmetric in time, so touch-down and lift-off are treated alike). ``stay`` is loose in
    speed because low-pass filtered kinematics spread the foot's deceleration at touch-down
    (and its acceleration at lift-off) over several frames. Finally gaps shorter than
    ``min_gap_s`` are filled and bouts shorter than ``min_contact_s`` dropped.

    Host-side arrays in, numpy out. ``fps`` is the frame rate of ``q`` (Hz).
    """
    from ddid_jax.preprocess.reconcile import leg_length

    q = np.asarray(q, dtype=np.float64)
    qd = np.asarray(qd, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != model.nc or q.shape != qd.shape:
        raise InputError(
            f"q and qd must both be (T, {model.nc}) for model {model.name!r}; got {q.shape}, {qd.shape}"
        )
    if q.shape[0] < 2:
        raise InputError(f"contact labels need at least 2 frames, got {q.shape[0]}")
    if not np.isfinite(q).all() or not np.isfinite(qd).all():
        raise InputError("q and qd must be finite")
    if not fps > 0:
        raise InputError(f"fps must be positive, got {fps}")
    up = model.up_axis
    horiz = [k for k in range(3) if k != up]
    g = float(np.linalg.norm(model.gravity)) or STANDARD_GRAVITY
    L = float(leg_length(model))
    vscale = np.sqrt(g * L)

    pos, vel = _point_kinematics_sequence(model, q, qd)  # (T, 2, M, 3)
    ref = np.quantile(pos[..., up], options.reference_quantile, axis=0)  # (2, M)
    height = pos[..., up] - ref[None]
    if surface_velocity is None:
        low = height < options.height_on * L
        sv = np.zeros(3)
        if low.any():
            sv[horiz] = np.median(vel[low][:, horiz], axis=0)
    else:
        sv = np.asarray(surface_velocity, dtype=np.float64).reshape(3)
    speed = np.linalg.norm(vel - sv, axis=-1)
    enter = ((height < options.height_on * L) & (speed < options.speed_on * vscale)).any(axis=-1)
    stay = ((height < options.height_off * L) & (speed < options.speed_off * vscale)).any(axis=-1)
    min_c = int(round(options.min_contact_s * fps))
    min_g = int(round(options.min_gap_s * fps))
    contact = np.stack([_hysteresis(enter[:, f], stay[:, f], min_c, min_g) for f in range(2)], axis=1)
    return KinematicContactDetail(
        contact=contact,
        height=height,
        speed=speed,
        reference_height=ref,
        surface_velocity=sv,
        leg_length=L,
        enter=enter,
        stay=stay,
    )


def labels_from_kinematics(
    model: BodyModel,
    q: Float[np.ndarray, "T nc"],
    qd: Float[np.ndarray, "T nc"],
    fps: float,
    options: KinematicContactOptions = KinematicContactOptions(),
    *,
    surface_velocity: Sequence[float] | None = None,
) -> Bool[np.ndarray, "T 2"]:
    """(T, 2) contact labels from kinematics alone (see :func:`kinematic_contact_detail`)."""
    return kinematic_contact_detail(
        model, q, qd, fps, options, surface_velocity=surface_velocity
    ).contact


TREADMILL_MIN_SPEED = 0.2
"""m/s: an estimated support-surface speed below this is overground (0): walking on a belt runs
at 0.5 m/s and more, while a standing foot's own creep, marker noise or foot skate over a stance
(a few cm in half a second) stays well below it."""


def checked_surface_velocity(v: Sequence[float] | None, model: BodyModel, what: str = "surface_velocity") -> Float[np.ndarray, " 3"]:
    """(3,) m/s support-surface velocity ``v`` with its vertical part removed (0 for None), or an
    :class:`~ddid_jax.errors.InputError` naming ``what`` when it is not 3 finite numbers."""
    if v is None:
        return np.zeros(3)
    try:
        a = np.asarray(v, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be 3 numbers (m/s), got {v!r}") from None
    if not np.isfinite(a).all():
        raise InputError(f"{what} must be finite, got {a.tolist()}")
    a = a.copy()
    a[model.up_axis] = 0.0
    return a


def support_surface_velocity(
    model: BodyModel,
    q: Float[np.ndarray, "T nc"],
    qd: Float[np.ndarray, "T nc"],
    fps: float,
    *,
    min_speed: float = TREADMILL_MIN_SPEED,
) -> Float[np.ndarray, " 3"]:
    """(3,) m/s velocity of the support surface under the feet: a treadmill belt's, or 0.

    The estimate of :func:`kinematic_contact_detail` (the median horizontal velocity of the
    contact points while they are low), set to 0 when its speed is below ``min_speed``
    (:data:`TREADMILL_MIN_SPEED`): overground the feet rest on a floor that does not move. On a
    belt of constant speed the physics are those of overground walking in the belt's frame
    (Galilean invariance); only "a planted foot does not slide" is relative to the belt."""
    sv = np.asarray(kinematic_contact_detail(model, q, qd, fps).surface_velocity, float)
    return sv if float(np.linalg.norm(sv)) >= float(min_speed) else np.zeros(3)


def label_agreement(
    a: Bool[np.ndarray, "T 2"], b: Bool[np.ndarray, "T 2"], mask: Bool[np.ndarray, "T 2"] | None = None
) -> float:
    """Fraction of foot-frames (inside ``mask``, default all) where two label arrays agree."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise InputError(f"label arrays differ in shape: {a.shape} vs {b.shape}")
    m = np.ones_like(a) if mask is None else np.asarray(mask, bool)
    n = int(m.sum())
    return float(((a == b) & m).sum() / n) if n else float("nan")


# ------------------------------------------------------------------------------------------------
# Floor height from the feet
# ------------------------------------------------------------------------------------------------
LAB_FLOOR_TOLERANCE = 0.08
"""When the feet's floor (:func:`floor_height_from_kinematics`) lies within this many metres of
ground-frame y = 0, the floor is taken to be y = 0: the convention of OpenSim, C3D force plates
and every lab in the development data (plate surfaces at -0.75 to +0.6 cm). The feet cannot place
the floor more tightly than that: in the 10 development trials the lowest contact point during
stance sits -1 to +6.5 cm above the plate surface (shoe soles, marker offsets and scaling put the
model's foot bones where they are), so a floor from the feet alone is good to a few cm only."""

SOLE_OFFSET = 0.025
"""Height of the lowest foot contact point above the floor during stance, m: the median over the
development trials (range -1 to +6.5 cm). Subtracted from the feet's height when the floor is
not the ground frame's y = 0 (a raised walkway, a lab with its origin elsewhere)."""


@dataclasses.dataclass(frozen=True)
class FloorEstimate:
    """The floor height :func:`floor_height_from_kinematics` chose and what it saw.

    Attributes:
        height_m: the floor (ground-frame y) used for both feet, m.
        feet_height_m: median height of the lowest contact point over the contact frames, m.
        per_foot_m: (2,) the same per foot (NaN for a foot never in contact), m.
        source: ``"ground-plane"`` (the feet agree with y = 0 within
            :data:`LAB_FLOOR_TOLERANCE`), ``"feet"`` (``feet_height_m - SOLE_OFFSET``) or
            ``"given"`` (the caller's value).
        contact_frames: number of foot-frames in contact behind the estimate.
    """

    height_m: float
    feet_height_m: float
    per_foot_m: tuple[float, float]
    source: str
    contact_frames: int

    def to_attrs(self) -> dict[str, object]:
        """The estimate as a trial record's attributes (HDF5-safe scalars)."""
        return {
            "floor_source": self.source, "floor_height_m": self.height_m, "floor_feet_height_m": self.feet_height_m,
            "floor_feet_height_r_m": self.per_foot_m[0], "floor_feet_height_l_m": self.per_foot_m[1],
            "floor_contact_frames": self.contact_frames,
        }

    @classmethod
    def from_attrs(cls, attrs: dict) -> "FloorEstimate | None":
        """The estimate :meth:`to_attrs` stored, or None when the record has none (plates)."""
        if "floor_source" not in attrs:
            return None
        return cls(
            float(attrs["floor_height_m"]), float(attrs["floor_feet_height_m"]),
            (float(attrs["floor_feet_height_r_m"]), float(attrs["floor_feet_height_l_m"])),
            str(attrs["floor_source"]), int(attrs["floor_contact_frames"]),
        )

    def describe(self) -> str:
        """One sentence on how the floor height was found."""
        feet = f"the lowest foot points rest at y = {100 * self.feet_height_m:.1f} cm over {self.contact_frames} contact foot-frames"
        if self.source == "ground-plane":
            return f"floor at the ground plane y = 0 ({feet}, within {100 * LAB_FLOOR_TOLERANCE:.0f} cm of it)"
        if self.source == "feet":
            return f"floor at y = {100 * self.height_m:.1f} cm from the feet ({feet}, less the sole offset {100 * SOLE_OFFSET:.1f} cm)"
        return f"floor at y = {100 * self.height_m:.1f} cm as given ({feet})"


def floor_height_from_kinematics(
    model: BodyModel,
    q: Float[np.ndarray, "T nc"],
    qd: Float[np.ndarray, "T nc"],
    fps: float,
    contact: Bool[np.ndarray, "T 2"] | None = None,
    *,
    given: float | None = None,
) -> FloorEstimate:
    """The floor's height (ground-frame y, m) from where the feet rest while in contact.

    Per contact frame of a foot (``contact``, default :func:`labels_from_kinematics`), the
    height of its lowest contact point; their median over all contact foot-frames is the feet's
    floor. If it lies within :data:`LAB_FLOOR_TOLERANCE` of y = 0, the floor is y = 0 (the
    ground frame's floor, as recorded by nearly every lab; the feet cannot do better, see
    there); else it is the feet's floor less :data:`SOLE_OFFSET`. ``given`` overrides the choice
    (the feet are still measured and reported).

    Raises:
        InputError: no foot is in contact in any frame (nothing says where the floor is).
    """
    if given is not None and not np.isfinite(given):
        raise InputError(f"floor height must be finite, got {given!r}")
    q = np.asarray(q, dtype=np.float64)
    qd = np.asarray(qd, dtype=np.float64)
    if contact is None:  # the labels and the points' heights from one pass over the kinematics
        detail = kinematic_contact_detail(model, q, qd, fps)
        contact, y = detail.contact, detail.height + detail.reference_height[None]
    else:
        y = _point_kinematics_sequence(model, q, qd)[0][..., model.up_axis]
    contact = np.asarray(contact, bool)
    if contact.shape != (q.shape[0], 2):
        raise InputError(f"contact must be ({q.shape[0]}, 2), got {contact.shape}")
    if not contact.any():
        if given is not None:
            return FloorEstimate(float(given), float("nan"), (float("nan"), float("nan")), "given", 0)
        raise InputError(
            "no foot contact was detected in any frame (no contact point of either foot is ever low and at rest), "
            "so neither the floor nor the contact states can be inferred; is this ground-contact motion?"
        )
    lowest = y.min(axis=-1)  # (T, 2) the lowest contact point of each foot
    per_foot = tuple(float(np.median(lowest[contact[:, f], f])) if contact[:, f].any() else float("nan") for f in range(2))
    feet = float(np.median(lowest[contact]))
    if given is not None:
        height, source = float(given), "given"
    elif abs(feet) <= LAB_FLOOR_TOLERANCE:
        height, source = 0.0, "ground-plane"
    else:
        height, source = feet - SOLE_OFFSET, "feet"
    return FloorEstimate(height, feet, per_foot, source, int(contact.sum()))  # type: ignore[arg-type]
