"""Kinematic motion generators (walk, turn, run, jump, hop) that are as close to physically
valid as kinematics alone can make them.

Every generator returns a :class:`Motion` (time, coordinates in ``model.coordinate_names``
order, (right, left) contact labels) for the 44-DOF skeleton (:func:`ddid_jax.model.skeleton.
skeleton44`) or any model with the same coordinate names, signs and ground frame (+Y up, +X the
direction of travel, +Z to the subject's right, gravity -9.80665 m/s^2 along Y). The motions are
meant as *starting points* for a spacetime optimiser that corrects them until they are
dynamically valid, so each one is built to need as small a correction as possible:

* **Smooth**: every coordinate is C2 in time (positions, velocities, accelerations continuous).
  Curves are truncated Fourier series (periodic motions), quintic Hermite pieces (the jump, the
  feet's rolls) or C2 blends of those (quintic smootherstep ``6u^5 - 15u^4 + 10u^3``, whose
  first and second derivatives vanish at both ends); everything is a function of continuous
  time, sampled at ``fps``.
* **Planted feet do not slide**: a stance foot is a rigid body that only rolls on the floor. Its
  pose is a *footprint* (heel position and yaw, fixed for the stance) and a pitch angle: pitched
  up (heel strike) it rotates about its rearmost contact points, pitched down (heel rise, push
  off) about its foremost one, flat in between; the pivot stays where it is and the lowest
  contact point is on the floor (y = 0; to ~0.03 mm, the IK's regularisation). The leg
  coordinates (hip flexion / adduction / rotation, knee, ankle, subtalar, foot rotation) are
  solved for that pose by Gauss-Newton inverse kinematics on all contact points (MuJoCo C on
  the host), regularised towards the reference curves (this picks the one redundant direction,
  the knee's swivel). The pelvis is placed (height for walk and turn, the COM design's mean
  height for run and hop, take-off and landing heights for the jump) so that the planted legs
  reach their feet with the knees at least as flexed as the reference curves.
* **Swing / flight legs** follow the reference curves plus an offset ``Delta = q_IK - q_ref``
  carried over from the planted leg: across a swing it is a straight line between the lift-off
  and touch-down values plus, in a window after lift-off and before touch-down, the planted
  offset's value, velocity and acceleration at the event, each faded by a smootherstep
  (:func:`_blend`; the jets come from IK at four sub-frame samples at each event). So position,
  velocity and acceleration are continuous at every contact event. Where the blend would let a
  swing foot graze the floor, a C2 bump on hip, knee or ankle flexion lifts it clear
  (:data:`SWING_CLEARANCE_M`).
* **Ballistic flight**: for run, jump and hop the whole-body centre of mass is *designed*
  (from a ground-reaction-force model, or from Hermite knots for the jump) with exactly
  ``-g`` vertical and zero horizontal acceleration whenever no foot is on the floor; the
  pelvis translation is then ``com_design - (com - pelvis)`` of the current posture,
  iterated with the leg IK to a fixed point (the COM depends on the legs, the stance legs on
  the pelvis), so the host COM follows the design to ~0.05 mm. In the flights of jump and hop
  the pelvis tilt is also corrected so that the sagittal angular momentum about the COM stays
  at its take-off value (:func:`_flight_tilt_correction`; the correction returns to zero within
  the landing stance; not for run, see :data:`RUN_CONSERVE_FLIGHT`). Walk and turn design the COM's motion along the path only (constant speed plus the
  walking fluctuation), which keeps their fore-aft forces walking-sized.
* **Contact labels** are the stance schedule the motion was built from (a foot is in contact
  exactly while it is planted, whose lowest point is then on the floor by construction);
  flight (no foot in contact) is allowed for run, jump and hop. Swing feet approach and leave
  the floor tangentially (zero velocity at touch-down and lift-off), so a height threshold would
  label a few swing frames near the floor as contact; the schedule does not.

What kinematics cannot do (measured on skeleton44(1.75, 70), the standard set): the centre of
pressure the motion requires is not placed under the stance foot (single support: median 6-7
cm off the heel-toe segment for walk and turn, 90th percentile 13-21 cm; run and hop similar in
mid-stance but unbounded near touch-down and lift-off, where the vertical force vanishes); the
frontal and transverse angular momentum is not regulated at all, the sagittal one only in the
flights of jump and hop (residual change over a flight ~2 kg m^2/s; a running flight changes it
by ~16 kg m^2/s, a few degrees of trunk tilt); walk and turn do not regulate the COM's height
(their vertical force is 0.4-1.7 body weight). Those are the spacetime optimiser's job.
The foot is rigid: with the heel up it rests on its toe point only (the model has no toe
joint), so the support is a point there.

Sources of the curves
---------------------
* Walking: Winter (1991) / Perry (1992) sagittal curves and the pelvis, trunk and arm patterns
  of :mod:`ddid_jax.synthetic` (reused, not copied); stance timing after Perry (1992) (toe-off
  at 61 %, foot flat at 10 %); COM speed fluctuation ~+-6 % (inverted pendulum, fastest in
  double support).
* Running: hip, knee, ankle after Novacheck (1998) "The biomechanics of running", Gait Posture
  7:77-95, Fig. 6-8 (about 3.2 m/s: hip -10..+40 deg, knee 15-40 in stance and up to ~95 in
  swing, ankle -20..+20); stride frequency and duty factor after Cavanagh & Kram (1989) and
  Novacheck (1998) (stride frequency ~1.4 Hz at 3 m/s, contact ~35 % of the stride);
  vertical ground-reaction force a half-sine (the spring-mass model, Blickhan 1989),
  horizontal a braking/propulsion pair.
* Jump: countermovement jump phases after Linthorne (2001) "Analysis of standing vertical
  jumps using a force platform", Am. J. Phys. 69:1198 (unweighting, braking, propulsion,
  flight ~0.45 s, landing); countermovement depth ~0.25 m and arm swing after Lees, Vanrenterghem
  & De Clercq (2004).
* Hop: single-leg hopping at ~2.2 Hz with ~0.2 s flight after Farley et al. (1991) and
  Hobara et al. (2009); the spring-mass half-sine force as for running.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple, Sequence

import mujoco
import numpy as np
from jaxtyping import Bool, Float
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel
from ddid_jax.dynamics import host
from ddid_jax.synthetic import (
    DEMO_SPEED_M_S,
    STRIDE_LENGTH_PER_HEIGHT,
    PELVIS_SWAY_M,
    _fill,
    _periodic_curve,
    model_height,
)

G = 9.80665
"""Standard gravity, m/s^2 (the models' gravity is (0, -G, 0))."""

CATEGORIES = ("walk", "turn", "run", "jump", "hop")
PELVIS = ("pelvis_tilt", "pelvis_list", "pelvis_rotation", "pelvis_tx", "pelvis_ty", "pelvis_tz")
LEG_COORDINATES = (
    "hip_flexion", "hip_adduction", "hip_rotation", "knee_angle", "ankle_angle", "subtalar_angle", "foot_rotation",
)
"""Coordinates (with suffix ``_r`` / ``_l``) the leg inverse kinematics may move."""
REQUIRED_LEG = ("hip_flexion", "knee_angle", "ankle_angle")

IK_TOLERANCE_M = 1e-4
"""A stance foot whose IK misses its pose by more than this [m] makes the motion unreachable
(:class:`InputError`)."""
COM_TOLERANCE_M = 5e-5
"""The pelvis-COM fixed point stops when the COM is this close to its design [m]."""
IK_KNEE_MIN = 0.0
"""The IK keeps knees at or above this flexion [rad] (straight): beyond it Gauss-Newton would
flip between the two sides of the singularity instead of converging."""
IK_REGULARISATION = 3e-3
"""Weight [m/rad] of ``q_leg - q_ref_leg`` in the IK least squares (picks the knee swivel)."""
BLEND_WINDOW_S = 0.12
"""Longest window after lift-off / before touch-down over which a swing leg's offset from its
reference fades from the planted value to the straight line across the swing (at most 45 % of
the swing)."""
BLEND_VELOCITY = 0.6
BLEND_ACCELERATION = 0.3
"""The offset's velocity and acceleration terms at lift-off / touch-down fade over these
fractions of the blend window (each term ``x tau^k / k!`` times ``1 - smootherstep``: the jet
is kept to second order at the event, and a large planted acceleration cannot throw the swing
leg far)."""


class Motion(NamedTuple):
    """A generated motion: ``q`` (T, nc) in ``model.coordinate_names`` order, radians and metres;
    ``contact`` (T, 2) bool, feet (right, left)."""

    name: str
    category: str
    time: Float[np.ndarray, " T"]
    q: Float[np.ndarray, "T nc"]
    contact: Bool[np.ndarray, "T 2"]
    fps: float


# ------------------------------------------------------------------------------------------------
# Small smooth building blocks
# ------------------------------------------------------------------------------------------------
def smootherstep(u):
    """Quintic smootherstep ``6u^5 - 15u^4 + 10u^3`` of ``u`` clipped to [0, 1] (C2)."""
    u = np.clip(np.asarray(u, float), 0.0, 1.0)
    return u * u * u * (u * (6.0 * u - 15.0) + 10.0)


def hermite_path(knots: Sequence[tuple[float, float, float, float]]) -> Callable[[np.ndarray], np.ndarray]:
    """C2 piecewise-quintic curve through ``(time, value, velocity, acceleration)`` knots.

    Between consecutive knots the unique quintic matching both ends; before the first knot and
    after the last the curve continues as the quadratic of that knot (constant when velocity and
    acceleration are zero)."""
    k = np.asarray(knots, float)
    if k.ndim != 2 or k.shape[1] != 4 or k.shape[0] < 1 or np.any(np.diff(k[:, 0]) <= 0):
        raise InputError("hermite_path: knots must be (time, value, velocity, acceleration) with increasing times")
    coefs = []
    for (t0, p0, v0, a0), (t1, p1, v1, a1) in zip(k[:-1], k[1:]):
        h = t1 - t0
        # quintic in s = (t - t0): c0..c5 with c0=p0, c1=v0, c2=a0/2
        A = np.array([[h**3, h**4, h**5], [3 * h**2, 4 * h**3, 5 * h**4], [6 * h, 12 * h**2, 20 * h**3]])
        b = np.array([p1 - p0 - v0 * h - 0.5 * a0 * h * h, v1 - v0 - a0 * h, a1 - a0])
        c3, c4, c5 = np.linalg.solve(A, b)
        coefs.append((t0, np.array([p0, v0, 0.5 * a0, c3, c4, c5])))

    def f(t):
        t = np.asarray(t, float)
        out = np.empty_like(t)
        t0, p0, v0, a0 = k[0]
        m = t <= t0
        out[m] = p0 + v0 * (t[m] - t0) + 0.5 * a0 * (t[m] - t0) ** 2
        for i, (ta, c) in enumerate(coefs):
            tb = k[i + 1, 0]
            m = (t > ta) & (t <= tb)
            s = t[m] - ta
            out[m] = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
        t1, p1, v1, a1 = k[-1]
        m = t > t1
        out[m] = p1 + v1 * (t[m] - t1) + 0.5 * a1 * (t[m] - t1) ** 2
        return out

    return f


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _positive(fn: str, **values) -> None:
    for k, v in values.items():
        if not (isinstance(v, (int, float, np.floating, np.integer)) and np.isfinite(v) and v > 0):
            raise InputError(f"{fn}: {k} must be a positive number, got {v!r}")


def _finite(fn: str, **values) -> None:
    for k, v in values.items():
        if not (isinstance(v, (int, float, np.floating, np.integer)) and np.isfinite(v)):
            raise InputError(f"{fn}: {k} must be a finite number, got {v!r}")


def _frames(fn: str, duration_s: float, fps: float, min_s: float) -> int:
    _positive(fn, duration_s=duration_s, fps=fps)
    if duration_s < min_s:
        raise InputError(f"{fn}: duration_s = {duration_s} s is too short; need at least {min_s} s")
    n = int(round(duration_s * fps))
    if n < 10:
        raise InputError(f"{fn}: {duration_s} s at {fps} fps gives {n} frames; need at least 10")
    return n


# ------------------------------------------------------------------------------------------------
# Host kinematics of the model (MuJoCo C, no XLA compile beyond host.lift's small map)
# ------------------------------------------------------------------------------------------------
class _Body:
    """What the generators need of a model: coordinate indices, foot geometry, FK, COM, IK."""

    def __init__(self, model: BodyModel, fn: str):
        names = model.coordinate_names
        missing = [c for c in PELVIS if c not in names]
        missing += [f"{c}_{s}" for s in "rl" for c in REQUIRED_LEG if f"{c}_{s}" not in names]
        if missing:
            raise InputError(f"{fn}: model {model.name!r} lacks coordinate(s) {missing}")
        if len(model.feet) != 2 or [f.side for f in model.feet] != ["r", "l"]:
            raise InputError(f"{fn}: model {model.name!r} needs two feet ordered (right, left)")
        if model.up_axis != 1:
            raise InputError(f"{fn}: model {model.name!r} must have +Y up")
        self.model = model
        self.ix = {n: i for i, n in enumerate(names)}
        self.nc = len(names)
        self.pelvis_t = np.array([self.ix[c] for c in ("pelvis_tx", "pelvis_ty", "pelvis_tz")])
        self.legs = [np.array([self.ix[f"{c}_{s}"] for c in LEG_COORDINATES if f"{c}_{s}" in self.ix]) for s in "rl"]
        self.knee_pos = [int(np.flatnonzero(self.legs[k] == self.ix[f"knee_angle_{s}"])[0]) for k, s in enumerate("rl")]
        self.m = host.c_model(model)
        self.d = mujoco.MjData(self.m)
        self.mass = float(self.m.body_mass.sum())
        self._affine = None
        self.q_default = model.default_q()
        self._probe_linear_map()
        self.foot_body = [f.body_id for f in model.feet]
        self.points = [list(f.contact_points or (f.heel, f.toe)) for f in model.feet]
        self.heel = [f.heel for f in model.feet]
        # flat foot geometry at the default pose (pelvis at the origin, all angles zero)
        q0 = model.default_q()
        q0[self.pelvis_t[[0, 2]]] = 0.0
        self.q_default = q0
        P, R, H = self.feet(q0[None])
        self.R0 = R[0]  # (2, 3, 3)
        self.u = []  # contact points relative to the heel point, flat attitude (world axes)
        self.flat_y = []  # heel height above the floor when the foot lies flat
        self.heel_group, self.toe_group = [], []
        for k in range(2):
            u = P[0, k] - H[0, k]
            self.u.append(u)
            self.flat_y.append(-u[:, 1].min())
            x = u[:, 0]
            self.heel_group.append(x <= x.min() + 2e-3)
            self.toe_group.append(x >= x.max() - 2e-3)
        self.foot_length = float(max(np.ptp(u[:, 0]) for u in self.u))
        # hip and ankle joint centres (anchors of the joints driven by hip_flexion / ankle_angle)
        jn = [mujoco.mj_id2name(self.m, mujoco.mjtObj.mjOBJ_JOINT, j) or "" for j in range(self.m.njnt)]

        def joint_of(coord: str) -> int:
            hits = [j for j, n in enumerate(jn) if n.split(":")[1:2] == [coord]]
            if not hits:
                raise InputError(f"{fn}: model {model.name!r} has no joint driven by {coord!r}")
            return hits[0]

        self.hip_jnt = [joint_of(f"hip_flexion_{s}") for s in "rl"]
        self.ankle_jnt = [joint_of(f"ankle_angle_{s}") for s in "rl"]
        A = self.anchors(q0[None])
        self.ankle_u = [A[0, k, 1] - H[0, k] for k in range(2)]  # ankle centre from the heel, flat
        # hip-ankle distance as a function of knee flexion (tabulated, both legs alike)
        self.knee_grid = np.deg2rad(np.linspace(-10.0, 150.0, 161))
        qk = np.tile(q0, (self.knee_grid.size, 1))
        qk[:, self.ix["knee_angle_r"]] = self.knee_grid
        Ak = self.anchors(qk)
        self.leg_span = np.linalg.norm(Ak[:, 0, 0] - Ak[:, 0, 1], axis=-1)

    def anchors(self, q: np.ndarray) -> np.ndarray:
        """Hip and ankle joint centres (T, 2 feet, 2 (hip, ankle), 3)."""
        lifted = self.qpos(q)
        m, d = self.m, self.d
        out = np.empty((q.shape[0], 2, 2, 3))
        for t in range(q.shape[0]):
            d.qpos[:] = lifted.qpos[t]
            mujoco.mj_kinematics(m, d)
            for k in range(2):
                out[t, k, 0] = d.xanchor[self.hip_jnt[k]]
                out[t, k, 1] = d.xanchor[self.ankle_jnt[k]]
        return out

    def span(self, knee: np.ndarray) -> np.ndarray:
        """Hip-ankle distance [m] at knee flexion ``knee`` [rad]."""
        return np.interp(knee, self.knee_grid, self.leg_span)

    # -- forward kinematics ----------------------------------------------------------------------
    def _probe_linear_map(self) -> None:
        """Uses ``qpos = J q + c`` in numpy when the coordinate map is affine (skeleton44: a
        permutation), else :func:`ddid_jax.dynamics.host.lift` (jitted) on every call."""
        rng = np.random.default_rng(0)
        q = self.q_default + rng.uniform(-0.5, 0.5, (3, self.nc))
        z = np.zeros_like(q)
        L = host.lift(self.model, q, z, z)
        J = L.jac[0]
        c = L.qpos[0] - J @ q[0]
        if np.allclose(L.jac, J[None], atol=1e-12) and np.allclose(L.qpos, q @ J.T + c, atol=1e-12):
            self._affine = (J, c)

    def qpos(self, q: np.ndarray) -> host.Lifted:
        q = np.asarray(q, float)
        if getattr(self, "_affine", None) is not None:
            J, c = self._affine
            qpos = q @ J.T + c
            zero = np.zeros_like(qpos)
            return host.Lifted(qpos, zero, zero, np.broadcast_to(J, (q.shape[0],) + J.shape))
        z = np.zeros_like(q)
        return host.lift(self.model, q, z, z)

    def feet(self, q: np.ndarray, lifted: host.Lifted | None = None):
        """Contact points (T, 2, P, 3), foot rotations (T, 2, 3, 3) and heel points (T, 2, 3)."""
        lifted = self.qpos(q) if lifted is None else lifted
        m, d = self.m, self.d
        T = q.shape[0]
        n = max(len(p) for p in self.points)
        P = np.empty((T, 2, n, 3))
        R = np.empty((T, 2, 3, 3))
        H = np.empty((T, 2, 3))
        for t in range(T):
            d.qpos[:] = lifted.qpos[t]
            mujoco.mj_kinematics(m, d)
            for k in range(2):
                for j in range(n):
                    b, p = self.points[k][min(j, len(self.points[k]) - 1)]
                    P[t, k, j] = d.xpos[b] + d.xmat[b].reshape(3, 3) @ np.asarray(p)
                b, p = self.heel[k]
                H[t, k] = d.xpos[b] + d.xmat[b].reshape(3, 3) @ np.asarray(p)
                R[t, k] = d.xmat[self.foot_body[k]].reshape(3, 3)
        return P, R, H

    def com(self, q: np.ndarray) -> np.ndarray:
        """Whole-body centre of mass (T, 3), MuJoCo C."""
        lifted = self.qpos(q)
        m, d = self.m, self.d
        out = np.empty((q.shape[0], 3))
        for t in range(q.shape[0]):
            d.qpos[:] = lifted.qpos[t]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            out[t] = d.subtree_com[0]
        return out

    def attitude(self, R: np.ndarray) -> np.ndarray:
        """(yaw, pitch, roll) (T, 2, 3) of the feet relative to their flat default attitude:
        ``R R0^T = Ry(yaw) Rz(pitch) Rx(roll)``."""
        A = np.einsum("tkij,klj->tkil", R, self.R0)
        e = Rotation.from_matrix(A.reshape(-1, 3, 3)).as_euler("YZX")
        return e.reshape(R.shape[0], 2, 3)

    # -- stance pose ------------------------------------------------------------------------------
    def pose_points(self, k: int, heel_xz: np.ndarray, yaw: float, pitch: np.ndarray, u=None) -> np.ndarray:
        """World positions (T, P, 3) of foot ``k``'s contact points (or of the flat-pose offsets
        ``u`` from the heel) as it rolls on its footprint at ``pitch`` (T,)."""
        u = self.u[k] if u is None else np.atleast_2d(u)
        pitch = np.atleast_1d(np.asarray(pitch, float))
        Ry = _rot_y(yaw)
        F = np.array([heel_xz[0], self.flat_y[k], heel_xz[1]])
        ch = self.u[k][self.heel_group[k]].mean(0)
        ct = self.u[k][self.toe_group[k]].mean(0)
        c = np.where((pitch >= 0.0)[:, None], ch[None], ct[None])  # pivot (T, 3), flat-pose offsets
        cz, sz = np.cos(pitch), np.sin(pitch)
        Rz = np.zeros((pitch.size, 3, 3))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = cz, -sz, sz, cz, 1.0
        A = Ry[None] @ Rz  # (T, 3, 3)
        rel = u[None] - c[:, None]  # (T, P, 3)
        return F + (c @ Ry.T)[:, None] + np.einsum("tij,tpj->tpi", A, rel)

    # -- inverse kinematics ------------------------------------------------------------------------
    def solve_legs(self, q: np.ndarray, q_ref: np.ndarray, targets: list[dict[int, np.ndarray]],
                   max_iter: int = 40, tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
        """Leg coordinates that put the contact points of every foot ``k`` in ``targets[t][k]``
        (P, 3) in frame ``t``; other coordinates as in ``q``. Gauss-Newton on
        ``[point residuals; IK_REGULARISATION * (q_leg - q_ref_leg)]`` (steps capped at 0.3 rad),
        frame by frame until the step is below ``tol``. Returns ``q`` and the largest point
        residual per frame and foot (T, 2), m."""
        q = np.array(q, float)
        m, d = self.m, self.d
        resid = np.zeros((q.shape[0], 2))
        active = np.array([t for t in range(q.shape[0]) if targets[t]], int)
        jacp = np.empty((3, m.nv))
        jacr = np.empty((3, m.nv))
        w2 = IK_REGULARISATION**2
        local = [np.array([p for _, p in self.points[k]]) for k in range(2)]
        bodies = [np.array([b for b, _ in self.points[k]]) for k in range(2)]
        groups = [[(int(b), bodies[k] == b) for b in np.unique(bodies[k])] for k in range(2)]
        damp = [(w2 + 1e-9) * np.eye(c.size) for c in self.legs]
        for _ in range(max_iter):
            if active.size == 0:
                break
            lifted = self.qpos(q[active])
            still = []
            for i, t in enumerate(active):
                d.qpos[:] = lifted.qpos[i]
                mujoco.mj_kinematics(m, d)
                mujoco.mj_comPos(m, d)
                J = lifted.jac[i]
                worst = 0.0
                for k, tgt in targets[t].items():
                    cols = self.legs[k]
                    rows = []
                    pts = np.empty((len(local[k]), 3))
                    for b, sel in groups[k]:
                        R = d.xmat[b].reshape(3, 3)
                        o = d.xpos[b]
                        mujoco.mj_jac(m, d, jacp, jacr, o, b)
                        r = local[k][sel] @ R.T  # (n, 3) offsets from the body origin, world
                        pts[sel] = o + r
                        Jc = jacp @ J[:, cols]
                        Jr = jacr @ J[:, cols]
                        # v_p = v_o + w x r = v_o - r x w
                        skew = np.zeros((r.shape[0], 3, 3))
                        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -r[:, 2], r[:, 1], -r[:, 0]
                        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = r[:, 2], -r[:, 1], r[:, 0]
                        rows.append((Jc[None] - skew @ Jr, sel))
                    A = np.empty((len(local[k]), 3, cols.size))
                    for blk, sel in rows:
                        A[sel] = blk
                    A = A.reshape(-1, cols.size)
                    res = (pts - tgt).reshape(-1)
                    resid[t, k] = np.abs(res).max()
                    reg = q[t, cols] - q_ref[t, cols]
                    H = A.T @ A + damp[k]
                    g = A.T @ res + w2 * reg
                    step = -np.linalg.solve(H, g)
                    kj = self.knee_pos[k]  # the knee may not pass through straight (GN would flip):
                    if q[t, cols[kj]] + step[kj] < IK_KNEE_MIN:  # hold it there, solve for the rest
                        free = np.arange(cols.size) != kj
                        step = np.zeros(cols.size)
                        step[kj] = IK_KNEE_MIN - q[t, cols[kj]]
                        g2 = g[free] + H[np.ix_(free, [kj])][:, 0] * step[kj]
                        step[free] = -np.linalg.solve(H[np.ix_(free, free)], g2)
                    sz = np.abs(step).max()
                    if sz > 0.3:
                        step *= 0.3 / sz
                    q[t, cols] += step
                    worst = max(worst, min(sz, 0.3))
                if worst >= tol:
                    still.append(t)
            active = np.array(still, int)
        return q, resid


# ------------------------------------------------------------------------------------------------
# Stances and the realisation of a reference motion
# ------------------------------------------------------------------------------------------------
@dataclass
class _Stance:
    """One planted foot over ``[t_on, t_off]``.

    Pitch (toes up positive): ``pitch_on`` at touch-down (with rate and acceleration
    ``rate_on``, ``acc_on``) rolling to flat over ``d_on`` (quintic Hermite), flat, then from the
    last ``d_off`` to ``pitch_off`` (``rate_off``, ``acc_off``) at lift-off. Rates that would make
    a roll overshoot through flat are scaled down until it does not (the pivot may only change
    while the foot is flat). Footprint: heel (x, z) and yaw, estimated from the reference when
    ``None``."""

    foot: int
    t_on: float
    t_off: float
    pitch_on: float = 0.0
    pitch_off: float = 0.0
    d_on: float = 0.1
    d_off: float = 0.1
    heel_xz: np.ndarray | None = None
    yaw: float | None = None
    rate_on: float = 0.0
    acc_on: float = 0.0
    rate_off: float = 0.0
    acc_off: float = 0.0

    def _rolls(self):
        if getattr(self, "_cache", None) is None:
            def roll(t0, jet0, t1, jet1, value):
                for scale in (1.0, 0.7, 0.5, 0.3, 0.15, 0.0):
                    j0 = (jet0[0], jet0[1] * scale, jet0[2] * scale)
                    j1 = (jet1[0], jet1[1] * scale, jet1[2] * scale)
                    f = hermite_path([(t0, *j0), (t1, *j1)])
                    x = f(np.linspace(t0, t1, 101))
                    if np.all(x * value >= -1e-12):
                        return f
                return f

            on = roll(self.t_on, (self.pitch_on, self.rate_on, self.acc_on), self.t_on + self.d_on, (0, 0, 0),
                      self.pitch_on) if self.d_on > 0 and self.pitch_on else None
            off = roll(self.t_off - self.d_off, (0, 0, 0), self.t_off, (self.pitch_off, self.rate_off, self.acc_off),
                       self.pitch_off) if self.d_off > 0 and self.pitch_off else None
            object.__setattr__(self, "_cache", (on, off))
        return self._cache

    def pitch(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        on, off = self._rolls()
        out = np.zeros_like(t)
        if on is not None:
            m = t < self.t_on + self.d_on
            out[m] += on(t[m])
        if off is not None:
            m = t > self.t_off - self.d_off
            out[m] += off(t[m])
        return out

    def flat_window(self) -> tuple[float, float]:
        a, b = self.t_on + self.d_on, self.t_off - self.d_off
        if b <= a:
            mid = 0.5 * (self.t_on + self.t_off)
            return mid, mid
        return a, b


DERIVATIVE_STEP_S = 5e-4
"""Step of the one-sided differences that give the IK offset's velocity and acceleration at a
stance's ends (4 samples, errors O(h^3) and O(h^2))."""


def _check_stances(stances: list[_Stance]) -> None:
    for k in range(2):
        ss = sorted([s for s in stances if s.foot == k], key=lambda s: s.t_on)
        for s in ss:
            if s.t_off - s.t_on < 4 * DERIVATIVE_STEP_S:
                raise InputError(f"internal: stance too short {s}")
            if s.pitch_on > 0 and s.pitch_off < 0 and s.d_on + s.d_off > s.t_off - s.t_on:
                raise InputError("stance too short for its heel-strike and push-off roll; lower the speed or the cadence")
        for a, b in zip(ss[:-1], ss[1:]):
            if b.t_on <= a.t_off:
                raise InputError("internal: overlapping stances of one foot")


def _footprints(body: _Body, reference: Callable[[np.ndarray], np.ndarray], stances: list[_Stance]) -> None:
    """Fills the missing footprints from the reference foot poses in the stance's flat window
    (yaw: circular mean; heel: least-squares flat placement of all contact points)."""
    need = [s for s in stances if s.heel_xz is None or s.yaw is None]
    if not need:
        return
    times = np.concatenate([np.linspace(*s.flat_window(), 9) for s in need])
    P, R, _ = body.feet(reference(times))
    att = body.attitude(R)
    for i, s in enumerate(need):
        sel = slice(9 * i, 9 * i + 9)
        k = s.foot
        if s.yaw is None:
            yaw = att[sel, k, 0]
            s.yaw = float(math.atan2(np.sin(yaw).mean(), np.cos(yaw).mean()))
        if s.heel_xz is None:
            F = (P[sel, k] - (body.u[k] @ _rot_y(s.yaw).T)[None]).reshape(-1, 3)
            s.heel_xz = np.array([F[:, 0].mean(), F[:, 2].mean()])


def _contact(t: np.ndarray, stances: list[_Stance]) -> np.ndarray:
    c = np.zeros((t.size, 2), bool)
    for s in stances:
        c[(t >= s.t_on) & (t <= s.t_off), s.foot] = True
    return c


class _Samples(NamedTuple):
    """The frames plus, per stance, 4 samples at each end (for the offset's derivatives)."""

    t: np.ndarray  # all sample times
    frames: np.ndarray  # indices of the output frames in t
    ends: dict  # id(stance) -> (indices at t_on + i h, indices at t_off - i h), i = 0..3


def _samples(t_frames: np.ndarray, stances: list[_Stance]) -> _Samples:
    h = DERIVATIVE_STEP_S
    extra, keys = [], []
    for s in stances:
        extra += [s.t_on + i * h for i in range(4)] + [s.t_off - i * h for i in range(4)]
        keys.append(id(s))
    t_all = np.concatenate([t_frames, np.asarray(extra, float)])
    n = t_frames.size
    ends = {}
    for j, key in enumerate(keys):
        base = n + 8 * j
        ends[key] = (np.arange(base, base + 4), np.arange(base + 4, base + 8))
    return _Samples(t_all, np.arange(n), ends)


def _ik_targets(body: _Body, t: np.ndarray, stances: list[_Stance]) -> list[dict[int, np.ndarray]]:
    targets: list[dict[int, np.ndarray]] = [dict() for _ in t]
    for s in stances:
        sel = np.flatnonzero((t >= s.t_on - 1e-12) & (t <= s.t_off + 1e-12))
        if sel.size == 0:
            continue
        pts = body.pose_points(s.foot, s.heel_xz, s.yaw, s.pitch(t[sel]))
        for i, p in zip(sel, pts):
            targets[i][s.foot] = p
    return targets


def _end_jet(delta: np.ndarray, idx: np.ndarray, sign: float) -> np.ndarray:
    """(value, velocity, acceleration) of ``delta`` at a stance end from 4 one-sided samples
    ``idx`` at ``end + sign * i * h`` (sign +1 at touch-down, -1 at lift-off)."""
    h = DERIVATIVE_STEP_S
    d0, d1, d2, d3 = delta[idx]
    v = (-11 * d0 + 18 * d1 - 9 * d2 + 2 * d3) / (6 * h) * sign
    a = (2 * d0 - 5 * d1 + 4 * d2 - d3) / h**2
    return np.stack([d0, v, a])


def _blend(smp: _Samples, q_ik: np.ndarray, q_ref: np.ndarray, body: _Body, stances: list[_Stance],
           window_s: float) -> np.ndarray:
    """``q_ref`` with the leg offsets ``q_ik - q_ref`` of the planted legs; across every swing
    the offset is a straight line ``M`` between its lift-off and touch-down values plus, in a
    window of up to ``window_s`` after lift-off (before touch-down), the planted offset's
    second-order jet there with each term faded by a smootherstep:
    ``M + (1 - S_0)(d0 - M) + (1 - S_1) d1 tau + (1 - S_2) d2 tau^2 / 2``. Since ``S`` has zero
    first and second derivatives at 0, value, velocity and acceleration are continuous (C2)."""
    t = smp.t
    q = q_ref.copy()
    for k in range(2):
        cols = body.legs[k]
        delta = q_ik[:, cols] - q_ref[:, cols]
        ss = sorted([s for s in stances if s.foot == k], key=lambda s: s.t_on)
        out = np.zeros_like(delta)
        on = np.zeros(t.size, bool)
        jets = {id(s): (_end_jet(delta, smp.ends[id(s)][0], 1.0), _end_jet(delta, smp.ends[id(s)][1], -1.0))
                for s in ss}
        for s in ss:
            m = (t >= s.t_on - 1e-12) & (t <= s.t_off + 1e-12)
            out[m] = delta[m]
            on |= m
        # swings: before the first stance, between stances, after the last
        bounds = [None] + ss + [None]
        for a, b in zip(bounds[:-1], bounds[1:]):
            lo = -np.inf if a is None else a.t_off
            hi = np.inf if b is None else b.t_on
            m = (t > lo) & (t < hi) & ~on
            if not m.any():
                continue
            tt = t[m]
            ja = jets[id(a)][1] if a is not None else None
            jb = jets[id(b)][0] if b is not None else None
            if ja is not None and jb is not None:
                u = ((tt - lo) / (hi - lo))[:, None]
                M = (1 - u) * ja[0] + u * jb[0]
                w = min(window_s, 0.45 * (hi - lo))
            elif ja is not None:
                M = np.broadcast_to(ja[0], (tt.size, cols.size)).copy()
                w = window_s
            elif jb is not None:
                M = np.broadcast_to(jb[0], (tt.size, cols.size)).copy()
                w = window_s
            else:
                continue
            D = M.copy()
            for jet, tau in ((ja, tt - lo), (jb, hi - tt)):
                if jet is None:
                    continue
                tau = tau[:, None]
                sgn = 1.0 if jet is ja else -1.0
                D += (1.0 - smootherstep(tau / w)) * (jet[0] - M)
                D += (1.0 - smootherstep(tau / (w * BLEND_VELOCITY))) * jet[1] * sgn * tau
                D += (1.0 - smootherstep(tau / (w * BLEND_ACCELERATION))) * 0.5 * jet[2] * tau**2
            out[m] = D
        q[:, cols] = q_ref[:, cols] + out
    return q


SWING_CLEARANCE_M = 0.01
"""Lowest contact point of a swing foot at least this high in mid-swing (rising from 0 at lift-off
and to 0 at touch-down over :data:`SWING_CLEARANCE_RAMP` of the swing)."""
SWING_CLEARANCE_RAMP = 0.3


def _swing_bump(u: np.ndarray) -> np.ndarray:
    r = SWING_CLEARANCE_RAMP
    return smootherstep(u / r) * smootherstep((1.0 - u) / r)


def _clear_swings(body: _Body, t: np.ndarray, q: np.ndarray, stances: list[_Stance]) -> np.ndarray:
    """Lifts swing feet that dip under the clearance profile by a C2 bump (zero with its first
    two derivatives at lift-off and touch-down) on hip flexion, knee flexion or ankle
    dorsiflexion of that leg, whichever needs the smallest amplitude."""
    q = q.copy()
    for k in range(2):
        s_ = "rl"[k]
        ss = sorted([s for s in stances if s.foot == k], key=lambda s: s.t_on)
        for a, b in zip(ss[:-1], ss[1:]):
            m = np.flatnonzero((t > a.t_off) & (t < b.t_on))
            if m.size < 3:
                continue
            u = (t[m] - a.t_off) / (b.t_on - a.t_off)
            bump = _swing_bump(u)
            need = SWING_CLEARANCE_M * bump
            for _ in range(3):
                h = body.feet(q[m])[0][:, k, :, 1].min(-1)
                short = need - h
                if short.max() <= 1e-4:
                    break
                best = None
                dirs = {"hip": {f"hip_flexion_{s_}": 1.0}, "knee": {f"knee_angle_{s_}": 1.0},
                        "ankle": {f"ankle_angle_{s_}": 1.0},
                        "hip+knee": {f"hip_flexion_{s_}": 0.5, f"knee_angle_{s_}": 1.0}}
                for d in dirs.values():
                    trial = q[m].copy()
                    for c, w in d.items():
                        trial[:, body.ix[c]] += 0.05 * w * bump
                    sens = (body.feet(trial)[0][:, k, :, 1].min(-1) - h) / 0.05
                    bad = short > 1e-4
                    if np.any(sens[bad] <= 1e-4):
                        continue
                    amp = float(np.max(short[bad] / sens[bad]))
                    if best is None or amp < best[0]:
                        best = (amp, d)
                if best is None:
                    break
                amp = min(best[0] * 1.1, 0.5)
                for c, w in best[1].items():
                    q[m, body.ix[c]] += amp * w * bump
    return q


def _realise(
    body: _Body,
    t_frames: np.ndarray,
    reference: Callable[[np.ndarray], np.ndarray],
    stances: list[_Stance],
    com_design: Callable[[np.ndarray], np.ndarray] | None = None,
    iterations: int = 8,
    fn: str = "motion",
    free_offset: bool = False,
) -> np.ndarray:
    """The motion at ``t_frames``: leg IK on the stances, C2 swing blends, and (with
    ``com_design(t) -> (T, 3)``, NaN on axes left free) the pelvis translation that puts the
    whole-body COM on the design (fixed-point iteration with the IK; with ``free_offset`` up to
    a constant offset, i.e. only the design's motion is imposed). Footprints must be set."""
    _check_stances(stances)
    smp = _samples(t_frames, stances)
    q_ref = reference(smp.t)
    C = None
    if com_design is not None:  # first guess of the pelvis from the reference posture
        C = com_design(smp.t)
        q_ref[:, body.pelvis_t] += np.nan_to_num(C - body.com(q_ref))
    targets = _ik_targets(body, smp.t, stances)
    q_ik = q_ref.copy()
    for _ in range(iterations if C is not None else 1):
        q_ik[:, body.pelvis_t] = q_ref[:, body.pelvis_t]
        q_ik, resid = body.solve_legs(q_ik, q_ref, targets)
        q = _clear_swings(body, smp.t, _blend(smp, q_ik, q_ref, body, stances, BLEND_WINDOW_S), stances)
        if C is None:
            break
        err = np.nan_to_num(C - body.com(q))  # NaN: an axis the design leaves free
        if free_offset:
            err -= err[smp.frames].mean(0)
        q_ref[:, body.pelvis_t] += err
        if np.abs(err).max() < COM_TOLERANCE_M:
            break
    if C is not None:
        q[:, body.pelvis_t] += err
    stance_resid = max((resid[i, k] for i in range(smp.t.size) for k in targets[i]), default=0.0)
    if stance_resid > IK_TOLERANCE_M:
        raise _Unreachable(
            f"{fn}: the legs cannot reach the planted feet (IK misses by {stance_resid * 1000:.1f} mm); "
            "use a lower speed / stride_scale or a shorter jump", stance_resid
        )
    return q[smp.frames]


class _Unreachable(InputError):
    def __init__(self, message: str, miss_m: float):
        super().__init__(message)
        self.miss_m = miss_m


def _reach(body: _Body, t: np.ndarray, q_ref: np.ndarray, stances: list[_Stance], knee: np.ndarray,
           hip0: np.ndarray | None = None) -> np.ndarray:
    """(T, 2): the pelvis height at which each planted leg reaches its ankle centre with knee
    flexion ``knee`` (T, 2) [rad], the other coordinates as in ``q_ref``; NaN where the foot is
    not planted. ``hip0``: the hip centres (T, 2, 3) at pelvis height 0, if known."""
    if hip0 is None:
        q0 = q_ref.copy()
        q0[:, body.ix["pelvis_ty"]] = 0.0
        hip0 = body.anchors(q0)[:, :, 0]
    out = np.full((t.size, 2), np.nan)
    for s in stances:
        sel = np.flatnonzero((t >= s.t_on) & (t <= s.t_off))
        if sel.size == 0:
            continue
        k = s.foot
        ankle = body.pose_points(k, s.heel_xz, s.yaw, s.pitch(t[sel]), u=body.ankle_u[k])[:, 0]
        d = ankle - hip0[sel, k]
        D = body.span(knee[sel, k])
        out[sel, k] = d[:, 1] + np.sqrt(np.maximum(D**2 - d[:, 0] ** 2 - d[:, 2] ** 2, 0.0))
    return out


# ------------------------------------------------------------------------------------------------
# Walking
# ------------------------------------------------------------------------------------------------
WALK_TOE_OFF = 0.61
"""Toe-off of each foot, fraction of the gait cycle from its heel strike (Perry 1992: 60-62 %)."""
WALK_FOOT_FLAT = 0.10
"""Heel strike to foot flat, fraction of the cycle (Perry 1992: loading response, 0-10 %)."""
WALK_FOOT_SLAP = 2.0
"""Pitch rate right after heel strike, in units of the mean rate ``pitch_on / foot-flat time``
(at least; the reference's if faster):
the foot rolling down about the heel lowers and advances the ankle, which keeps the nearly
straight leading leg from having to flex at singular rates."""
WALK_HEEL_RISE = 0.22
"""Heel rise to toe-off, fraction of the cycle (Perry 1992: heel rise at ~ 35-40 %)."""
WALK_SPEED_FLUCTUATION = 0.06
"""Amplitude of the COM's forward speed fluctuation, fraction of the mean speed: fastest at the
middle of double support, slowest at mid-stance (the inverted pendulum), twice per stride;
peak fore-aft force ``0.06 v 4 pi f m`` (0.1 BW at 1.2 m/s)."""
WALK_DOUBLE_SUPPORT_CENTRE = 0.5 * (WALK_TOE_OFF - 0.5)
WALK_KNEE_MIN_DEG = 10.0
"""Stance knees are kept at least this flexed when the pelvis height is chosen (Winter's curve
has 4-5 deg at heel strike and in terminal stance, where the leg is then so close to straight
that the few millimetres the COM design moves the pelvis would put the foot out of reach)."""

def _stride_length(model: BodyModel, speed: float, stride_scale: float) -> float:
    return STRIDE_LENGTH_PER_HEIGHT * model_height(model) * math.sqrt(speed / DEMO_SPEED_M_S) * stride_scale


def _walk_schedule(body: _Body, reference, t: np.ndarray, phase0: float, f: float) -> list[_Stance]:
    """Stances of both feet (right heel strike at integer phase, left at half) covering ``t``;
    pitch at heel strike and toe-off from the reference."""
    stances = []
    p_lo, p_hi = phase0 + f * t[0], phase0 + f * t[-1]
    for k, off in ((0, 0.0), (1, 0.5)):
        for n in range(math.floor(p_lo) - 2, math.ceil(p_hi) + 2):
            p_on, p_off = n + off, n + off + WALK_TOE_OFF
            if p_off < p_lo or p_on > p_hi:
                continue
            stances.append(_Stance(foot=k, t_on=(p_on - phase0) / f, t_off=(p_off - phase0) / f,
                                   d_on=WALK_FOOT_FLAT / f, d_off=WALK_HEEL_RISE / f))
    _reference_rolls(body, reference, stances)
    for s in stances:  # foot slap: roll down at least 1.5 x the mean rate right after heel strike
        s.rate_on = min(s.rate_on, -WALK_FOOT_SLAP * s.pitch_on / s.d_on)
        s.acc_on = 0.0
    return stances


def _reference_rolls(body: _Body, reference, stances: list[_Stance], h: float = 2e-3) -> None:
    """Pitch, pitch rate and acceleration at touch-down and lift-off from the reference foot."""
    off = np.array([-2, -1, 0, 1, 2]) * h
    times = np.array([x + o for s in stances for x in (s.t_on, s.t_off) for o in off])
    att = body.attitude(body.feet(reference(times))[1])[:, :, 1]
    for i, s in enumerate(stances):
        for j, end in enumerate(("on", "off")):
            p = att[10 * i + 5 * j: 10 * i + 5 * j + 5, s.foot]
            setattr(s, f"pitch_{end}", float(p[2]))
            setattr(s, f"rate_{end}", float((p[0] - 8 * p[1] + 8 * p[3] - p[4]) / (12 * h)))
            setattr(s, f"acc_{end}", float((-p[0] + 16 * p[1] - 30 * p[2] + 16 * p[3] - p[4]) / (12 * h * h)))


WALK_GRID = 256
"""Samples per stride of the walking geometry analysis (pelvis height, footprint offset)."""
WALK_ENVELOPE_WINDOW = 0.05
"""Half-width (fraction of the stride) of the running minimum under the legs' reach envelope;
the pelvis height is that minimum smoothed by a Gaussian of a third of it."""


def _periodic_lower(y: np.ndarray, window: float, harmonics: int = 16) -> Callable[[np.ndarray], np.ndarray]:
    """A smooth 1-periodic function below the periodic samples ``y`` (uniform phase grid):
    running minimum over +-``window``, Gaussian smoothing (sigma = window / 3), truncated
    Fourier series, lowered by its largest excess over ``y``."""
    n = y.size
    w = max(1, int(round(window * n)))
    ero = np.min(np.stack([np.roll(y, s) for s in range(-w, w + 1)]), axis=0)
    sig = w / 3.0
    kern = np.exp(-0.5 * (np.arange(-3 * w, 3 * w + 1) / sig) ** 2)
    kern /= kern.sum()
    sm = np.sum(np.stack([kern[i] * np.roll(ero, s) for i, s in enumerate(range(-3 * w, 3 * w + 1))]), axis=0)
    coef = np.fft.rfft(sm) / n
    coef[harmonics + 1:] = 0.0

    def f(p):
        p = np.asarray(p, float)
        k = np.arange(harmonics + 1)
        arg = 2 * np.pi * np.multiply.outer(p, k)
        wk = np.where(k == 0, 1.0, 2.0)
        return (np.cos(arg) * (wk * coef[: harmonics + 1].real) - np.sin(arg) * (wk * coef[: harmonics + 1].imag)).sum(-1)

    drop = max(0.0, float((f(np.arange(n) / n) - y).max()))
    return lambda p: f(p) - drop


def _walk_functions(body: _Body, speed: float, stride_scale: float, phase0: float, f: float, height, turn=None,
                    along_mean: float | None = None):
    """``(reference(t) -> q, design(t) -> COM, along_mean)`` of a walk.

    The reference is the gait curves (:func:`ddid_jax.synthetic._fill`), the pelvis height
    ``height(phase)``, lateral sway, forward at ``speed`` (bent onto the arc by ``turn``), with
    the pelvis moved along the path so that the COM's along-path motion is the design's: a
    constant speed plus :data:`WALK_SPEED_FLUCTUATION` (fastest in double support, slowest at
    mid-stance, as the inverted pendulum), at the mean offset ``along_mean`` from the pelvis
    path (that of the uncorrected reference over one stride when ``None``). The design leaves the
    COM's height free (NaN) and keeps the reference's lateral motion."""
    model = body.model
    ix = body.ix
    omega = turn.omega if turn is not None else 0.0
    dv = WALK_SPEED_FLUCTUATION * speed

    def base(tt):
        phase = phase0 + f * tt
        q = _fill(model, phase, stride_scale)
        q[:, ix["pelvis_tx"]] = speed * tt
        q[:, ix["pelvis_ty"]] = height(phase % 1.0)
        q[:, ix["pelvis_tz"]] = PELVIS_SWAY_M * np.sin(2 * np.pi * phase)
        return q if turn is None else turn(tt, q)

    def along(tt, C):
        psi = omega * tt
        if omega:
            arc = np.stack([speed / omega * np.sin(psi), -speed / omega * (1.0 - np.cos(psi))], 1)
        else:
            arc = np.stack([speed * tt, 0.0 * tt], 1)
        d = np.stack([np.cos(psi), -np.sin(psi)], 1)
        return ((C[:, [0, 2]] - arc) * d).sum(1), d

    if along_mean is None:
        tt = (np.arange(WALK_GRID) / WALK_GRID) / f
        along_mean = float(along(tt, body.com(base(tt)))[0].mean())

    def design_from(tt, q):
        C = body.com(q)
        a, d = along(tt, C)
        s_osc = dv / (4 * np.pi * f) * np.sin(4 * np.pi * (phase0 + f * tt - WALK_DOUBLE_SUPPORT_CENTRE))
        C[:, [0, 2]] -= d * (a - along_mean - s_osc)[:, None]
        C[:, 1] = np.nan
        return C, body.com(q)

    def reference(tt):
        q = base(tt)
        C, C0 = design_from(tt, q)
        q[:, body.pelvis_t] += np.nan_to_num(C - C0)
        return q

    def design(tt):
        return design_from(tt, base(tt))[0]

    return reference, design, along_mean


def _walk_geometry(body: _Body, speed: float, stride_scale: float):
    """Footprint shift along the heading, pelvis height (a function of the gait phase) and the
    COM's mean offset along the path of a straight walk: the shift maximises the lowest pelvis
    height at which the planted legs reach their feet with the reference knee flexion; the
    height is a smooth periodic curve just under that reach envelope (:func:`_periodic_lower`)."""
    model = body.model
    f = speed / _stride_length(model, speed, stride_scale)
    ix = body.ix
    t = (np.arange(WALK_GRID) / WALK_GRID) / f
    stand = model.default_q()[ix["pelvis_ty"]]
    reference, _, along_mean = _walk_functions(body, speed, stride_scale, 0.0, f, lambda p: np.full(np.shape(p), stand))
    stances = _walk_schedule(body, reference, t, 0.0, f)
    _footprints(body, reference, stances)
    q_ref = reference(t)
    knee = np.maximum(q_ref[:, [ix["knee_angle_r"], ix["knee_angle_l"]]], math.radians(WALK_KNEE_MIN_DEG))
    base = [s.heel_xz.copy() for s in stances]
    q0 = q_ref.copy()
    q0[:, ix["pelvis_ty"]] = 0.0
    hip0 = body.anchors(q0)[:, :, 0]

    def envelope(shift):
        for s, h in zip(stances, base):
            s.heel_xz = h + np.array([shift, 0.0])
        r = _reach(body, t, q_ref, stances, knee, hip0)
        return np.nanmin(np.where(np.isnan(r), np.inf, r), axis=1)

    grid = np.linspace(-0.25, 0.1, 36)
    lows = [envelope(x).min() for x in grid]
    i = int(np.argmax(lows))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    for _ in range(20):  # golden-section refinement of the best shift
        m1, m2 = lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo)
        if envelope(m1).min() > envelope(m2).min():
            hi = m2
        else:
            lo = m1
    shift = 0.5 * (lo + hi)
    env = envelope(shift)
    if not np.all(np.isfinite(env)):
        raise InputError("walk: the schedule leaves frames without a planted foot (internal)")
    return shift, _periodic_lower(env, WALK_ENVELOPE_WINDOW), along_mean


def walk(
    model: BodyModel,
    speed: float = 1.2,
    stride_scale: float = 1.0,
    duration_s: float = 2.0,
    fps: float = 100.0,
    phase0: float = 0.0,
    *,
    name: str | None = None,
) -> Motion:
    """Straight walking along +X at ``speed`` [m/s].

    Joint curves, pelvis rotations, trunk and arms, lateral sway, stride length
    (``STRIDE_LENGTH_PER_HEIGHT * height * sqrt(speed / 1.2) * stride_scale``; ``stride_scale``
    also scales the sagittal swing amplitudes) and the starting phase ``phase0`` (0 = right heel
    strike) are those of :func:`ddid_jax.synthetic.synthesize_walk` (Winter 1991, Perry 1992;
    the curves come from its :func:`~ddid_jax.synthetic._fill`). On top of them (module
    docstring):

    * stances: each foot from heel strike to toe-off at :data:`WALK_TOE_OFF` of the cycle (double
      support 2 x 11 %); the foot rolls down about the heel over :data:`WALK_FOOT_FLAT` (starting
      at :data:`WALK_FOOT_SLAP` x its mean rate), lies flat, and rolls up about the toe over the
      last :data:`WALK_HEEL_RISE`, with the reference curves' foot pitch (and pitch rate at
      toe-off) at both events; footprints where the reference puts the foot in its flat phase,
      all shifted along the path by the amount that lets the pelvis be highest;
    * pelvis height: not the reference's (Winter's curves put it too high for the leading foot at
      heel strike by ~10 cm on this skeleton) but a smooth periodic curve just under the height
      at which the planted legs reach their feet with the knees at least as flexed as the
      reference curve and :data:`WALK_KNEE_MIN_DEG` (:func:`_walk_geometry`);
    * pelvis along the path: such that the whole-body COM moves at ``speed`` plus the walking
      fluctuation :data:`WALK_SPEED_FLUCTUATION` (iterated with the IK; fore-aft forces stay
      within 0.1-0.15 body weight instead of the ~1 body weight a constant-speed pelvis would
      ask for); its height and lateral motion are not regulated;
    * planted legs by IK (no sliding, lowest point on the floor), swing legs blended, swing feet
      lifted clear of the floor where the blend would graze it (:func:`_clear_swings`).
    """
    fn = "walk"
    n = _frames(fn, duration_s, fps, 0.5)
    _positive(fn, speed=speed, stride_scale=stride_scale)
    _finite(fn, phase0=phase0)
    if speed > 2.5:
        raise InputError(f"{fn}: speed = {speed} m/s is a run, not a walk (at most 2.5 m/s)")
    body = _Body(model, fn)
    return _walk_like(body, fn, "walk", name or f"walk_{speed:g}ms", n, fps, speed, stride_scale, phase0, 0.0)


def _walk_like(body: _Body, fn, category, name, n, fps, speed, stride_scale, phase0, turn_rad) -> Motion:
    model = body.model
    ix = body.ix
    f = speed / _stride_length(model, speed, stride_scale)
    pad = int(math.ceil((0.45 / f + 0.05) * fps))
    t = (np.arange(n + 2 * pad) - pad) / fps
    shift, height0, along_mean = _walk_geometry(body, speed, stride_scale)
    turn = _turn_path(body, speed, turn_rad, phase0, f, stride_scale, (n - 1) / fps) if turn_rad else None
    drop = [0.0]  # lowered below the clip's own envelope where it is lower (turning, leaning)

    def height(p):
        return height0(p) - drop[0]

    reference, design, _ = _walk_functions(body, speed, stride_scale, phase0, f, height, turn, along_mean)
    stances = _walk_schedule(body, reference, t, phase0, f)
    _footprints(body, reference, stances)
    for s in stances:  # the footprint shift along the heading at the stance
        s.heel_xz = s.heel_xz + shift * np.array([math.cos(s.yaw), -math.sin(s.yaw)])
    ts = _samples(t, stances).t
    q0 = reference(ts)
    knee = np.maximum(q0[:, [ix["knee_angle_r"], ix["knee_angle_l"]]], math.radians(WALK_KNEE_MIN_DEG))
    env = np.nanmin(np.where(np.isnan(r := _reach(body, ts, q0, stances, knee)), np.inf, r), axis=1)
    ok = np.isfinite(env)
    drop[0] = max(0.0, float((q0[ok, ix["pelvis_ty"]] - env[ok]).max()))
    for attempt in range(4):  # the IK'd legs move the COM a little: lower the pelvis if they miss
        try:
            # the COM follows the design's motion up to a constant offset (the IK'd legs carry
            # it ~1 cm from the reference posture's; the pelvis keeps that offset, so the nearly
            # straight leading leg at heel strike keeps its reach)
            q = _realise(body, t, reference, stances, com_design=design, fn=fn, free_offset=True)
            break
        except _Unreachable as e:
            if attempt == 3:
                raise
            drop[0] += 1.5 * e.miss_m + 2e-3
    clip = slice(pad, pad + n)
    return Motion(name, category, t[clip] - t[pad], q[clip], _contact(t, stances)[clip], float(fps))


# ------------------------------------------------------------------------------------------------
# Turning
# ------------------------------------------------------------------------------------------------
TURN_MAX_RATE_DEG_S = 120.0
"""Fastest heading change accepted [deg/s] (a 90-degree turn in 0.75 s)."""


def _turn_path(body: _Body, speed: float, turn_rad: float, phase0: float, f: float, stride_scale: float,
               clip_s: float):
    """``turn(t, q_straight) -> q``: the straight walk bent onto a circular arc.

    Heading ``psi(t) = omega t`` (constant rate: the path is a circle of radius
    ``speed / omega``); the pelvis follows the arc with its lateral sway along the path normal,
    the whole body leans into the turn by ``atan(speed * omega / g)`` (the lean that points the
    resultant of gravity and the centripetal acceleration along the body), and the pelvis
    rotations are ``Ry(psi) Rx(lean) R_straight`` written back as OpenSim's Z-X-Y
    (tilt, list, rotation). ``omega`` is set so that ``pelvis_rotation`` changes by exactly
    ``turn_rad`` between the clip's first and last frames.
    """
    ix = body.ix
    it, il, ir = ix["pelvis_tilt"], ix["pelvis_list"], ix["pelvis_rotation"]
    tx, tz = ix["pelvis_tx"], ix["pelvis_tz"]

    def bend(tt, q, omega):
        q = q.copy()
        psi = omega * tt
        lean = -math.atan(speed * omega / G)
        R_loc = Rotation.from_euler("ZXY", q[:, [it, il, ir]])
        R = Rotation.from_euler("YX", np.stack([psi, np.full_like(psi, lean)], 1)) * R_loc
        e = R.as_euler("ZXY")
        q[:, it], q[:, il] = e[:, 0], e[:, 1]
        rot = e[:, 2]
        # unwrap continuously around the intended heading
        q[:, ir] = rot + 2 * np.pi * np.round((psi + q[:, ir] * 0 - rot) / (2 * np.pi))
        sway = q[:, tz]
        if abs(omega) > 1e-12:
            ax = speed / omega * np.sin(psi)
            az = -speed / omega * (1.0 - np.cos(psi))
        else:
            ax, az = speed * tt, 0.0 * tt
        q[:, tx] = ax + sway * np.sin(psi)
        q[:, tz] = az + sway * np.cos(psi)
        return q

    model = body.model
    ends = np.array([0.0, clip_s])

    def straight(tt):
        q = _fill(model, phase0 + f * tt, stride_scale)
        q[:, tz] = PELVIS_SWAY_M * np.sin(2 * np.pi * (phase0 + f * tt))
        return q

    q_ends = straight(ends)
    omega = turn_rad / clip_s
    for _ in range(4):
        qe = bend(ends, q_ends, omega)
        err = turn_rad - (qe[1, ir] - qe[0, ir])
        omega += err / clip_s
    if abs(math.degrees(omega)) > TURN_MAX_RATE_DEG_S:
        raise InputError(
            f"turn: {math.degrees(turn_rad):g} deg in {clip_s:g} s is faster than {TURN_MAX_RATE_DEG_S:g} deg/s; "
            "use a longer duration_s or a smaller turn_deg")
    fn = lambda tt, q: bend(tt, q, omega)  # noqa: E731
    fn.omega = omega
    return fn


def turn(
    model: BodyModel,
    speed: float = 1.2,
    turn_deg: float = 90.0,
    duration_s: float = 2.5,
    fps: float = 100.0,
    phase0: float = 0.0,
    *,
    stride_scale: float = 1.0,
    name: str | None = None,
) -> Motion:
    """Walking along a circular arc: the heading (``pelvis_rotation``; positive turns left,
    from +X towards -Z) changes by ``turn_deg`` over the clip at a constant rate, the path
    curves accordingly (radius ``speed / rate``), the body leans into the turn, and the legs keep
    walking with the gait of :func:`walk` (same curves, stances, COM speed along the path;
    footprints where the turning reference puts each foot, so the outer steps are longer, and
    each planted foot keeps its yaw while the body turns over it: hip rotation, subtalar and foot
    rotation take it up). The pelvis is lowered below :func:`walk`'s height by whatever this
    clip's leaning, turning legs need to reach their feet. See :func:`_turn_path`."""
    fn = "turn"
    n = _frames(fn, duration_s, fps, 0.5)
    _positive(fn, speed=speed, stride_scale=stride_scale)
    _finite(fn, turn_deg=turn_deg, phase0=phase0)
    if speed > 2.5:
        raise InputError(f"{fn}: speed = {speed} m/s is a run, not a walk (at most 2.5 m/s)")
    if turn_deg == 0:
        raise InputError(f"{fn}: turn_deg must not be 0 (use walk)")
    body = _Body(model, fn)
    return _walk_like(body, fn, "turn", name or f"turn_{turn_deg:g}deg", n, fps, speed, stride_scale, phase0,
                      math.radians(turn_deg))


# ------------------------------------------------------------------------------------------------
# Centre-of-mass designs from ground-reaction-force shapes
# ------------------------------------------------------------------------------------------------
def _periodic_integral(accel: Callable[[np.ndarray], np.ndarray], period: float, n: int = 4096):
    """``x(t)``: the zero-mean periodic double integral of the zero-mean periodic acceleration
    ``accel`` (numerically on ``n`` samples per period, then a periodic cubic spline)."""
    tau = np.arange(n + 1) * (period / n)
    a = accel(tau[:-1])
    a = np.append(a - a.mean(), 0.0)
    a[-1] = a[0]
    v = np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * (period / n))])
    v -= np.trapezoid(v, tau) / period
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * (period / n))])
    x -= np.trapezoid(x, tau) / period
    x[-1] = x[0]
    spline = CubicSpline(tau, x, bc_type="periodic")
    return lambda t: spline(np.mod(np.asarray(t, float), period))


def _stance_bump(tau: np.ndarray, t_on: float, tc: float, period: float, shape: str) -> np.ndarray:
    """A unit force shape on the periodic stance ``[t_on, t_on + tc)`` (mod ``period``):
    ``"half_sine"`` sin(pi u); ``"brake_push"`` sin(pi u) sin(2 pi u) (braking then propulsion,
    zero net impulse, never more than the half-sine)."""
    u = np.mod(tau - t_on, period) / tc
    on = u < 1.0
    out = np.zeros_like(u)
    if shape == "half_sine":
        out[on] = np.sin(np.pi * u[on])
    else:
        out[on] = -np.sin(np.pi * u[on]) * np.sin(2 * np.pi * u[on])
    return out


# ------------------------------------------------------------------------------------------------
# Running
# ------------------------------------------------------------------------------------------------
RUN_TOE_OFF = 0.365
"""Toe-off in the key points below, fraction of the cycle (Novacheck 1998, ~3.2 m/s)."""
RUN_HIP_FLEXION_DEG = ((0, 32), (10, 26), (25, 8), (36.5, -8), (45, -6), (60, 16), (75, 36), (87, 40), (100, 32))
RUN_KNEE_FLEXION_DEG = ((0, 20), (12, 38), (24, 30), (36.5, 18), (48, 45), (60, 80), (70, 95), (82, 70), (93, 28),
                        (100, 20))
RUN_ANKLE_DORSIFLEXION_DEG = ((0, 4), (10, 16), (20, 18), (30, 5), (36.5, -16), (46, -14), (58, 2), (72, 8), (88, 8),
                              (100, 4))
"""Sagittal running curves (percent of the cycle from right foot strike, degrees), read off
Novacheck (1998) Fig. 6-8 at jogging/running speed: hip -8..+40, knee 18-38 in stance and 95
in swing, ankle -16..+18 (rear-foot strike)."""
RUN_HARMONICS = 8
RUN_PELVIS_TILT_DEG = (-8.0, 3.0)  # mean (anterior), amplitude twice per stride
RUN_PELVIS_LIST_DEG = 5.0
RUN_PELVIS_ROTATION_DEG = 6.0
RUN_LUMBAR_EXTENSION_DEG = 3.0  # trunk 5 deg forward overall
RUN_HIP_ADDUCTION_DEG = (3.0, 4.0)  # mean (narrow base), amplitude
RUN_ARM_SWING_DEG = (-5.0, 30.0)  # mean, amplitude of arm_flex
RUN_ELBOW_FLEXION_DEG = (85.0, 15.0)
RUN_ARM_ABDUCTION_DEG = 10.0
RUN_BRAKING = 0.15
"""Peak horizontal / vertical force of the braking-propulsion shape (Cavanagh & Lafortune 1980:
~0.3-0.5 BW braking peaks under ~2.5 BW)."""
RUN_LATERAL = 0.03
"""Peak lateral / vertical force (towards the other side, alternating)."""
RUN_FOOT_UNDER_COM = None
"""``None``: footprints where the reference curves put the feet in mid-stance. A fraction
``x``: each footprint moved so that the COM at mid-stance is over ``x`` of the heel-toe length
instead (the spring-mass symmetric stance); with the 0.25 s contact that puts the foot ~0.3 m
ahead at touch-down and asks for a much more crouched stance, so it is off."""
RUN_CONSERVE_FLIGHT = False
"""Whether to hold the sagittal angular momentum constant in the running flights as for hop and
jump. Off: the correction (~3 deg of pelvis tilt per flight) has to be undone within the 0.25 s
stance, which moves the centre of pressure the stance asks for from ~6 cm to ~25 cm (median)
off the foot; left in, each flight changes the angular momentum by ~16 kg m^2/s, which the
spacetime optimiser can remove with a few degrees of trunk motion."""
RUN_FOOT_FLAT = 0.2
RUN_HEEL_RISE = 0.5
"""Foot flat and heel rise, fractions of the stance (rear-foot strike)."""
RUN_FOOT_SLAP = 2.0
"""As :data:`WALK_FOOT_SLAP`, for the foot strike."""
RUN_PUSH_OFF = 2.0
"""The foot's pitch rate at toe-off, in units of the reference curves' (the foot plantarflexing
fast as it leaves gives the leg the length the rising, advancing COM asks for, so the stance
knee has stopped extending at toe-off as in Novacheck's curves)."""


def run_cadence(model: BodyModel, speed: float) -> tuple[float, float]:
    """``(stride frequency [Hz], duty factor)`` at ``speed`` [m/s]: stride frequency
    ``(1.27 + 0.05 v) sqrt(1.75 / height)`` (1.42 Hz, 170 steps/min, at 3 m/s; Cavanagh & Kram
    1989, Weyand et al. 2000), duty factor ``0.35 - 0.04 (v - 3)`` clipped to [0.25, 0.45]
    (contact ~0.25 s at 3 m/s, ~0.21 s at 4 m/s)."""
    f = (1.27 + 0.05 * speed) * math.sqrt(1.75 / model_height(model))
    duty = float(np.clip(0.35 - 0.04 * (speed - 3.0), 0.25, 0.45))
    return f, duty


def _warp(phase: np.ndarray, duty: float) -> np.ndarray:
    """Smooth monotone phase warp mapping ``duty`` onto the curves' toe-off ``RUN_TOE_OFF``."""
    k = (RUN_TOE_OFF - duty) * 2 * np.pi / math.sin(2 * np.pi * duty)
    k = float(np.clip(k, -0.8, 0.8))
    return phase + k * np.sin(2 * np.pi * phase) / (2 * np.pi)


def _run_angles(model: BodyModel, phase: np.ndarray, duty: float) -> np.ndarray:
    rad = np.deg2rad
    hip, knee, ankle = (_periodic_curve(p, RUN_HARMONICS) for p in
                        (RUN_HIP_FLEXION_DEG, RUN_KNEE_FLEXION_DEG, RUN_ANKLE_DORSIFLEXION_DEG))
    q = np.tile(model.default_q(), (phase.size, 1))
    ix = {n: i for i, n in enumerate(model.coordinate_names)}
    c, s = np.cos(2 * np.pi * phase), np.sin(2 * np.pi * phase)
    vals = {}
    for side, off, sign in (("r", 0.0, 1.0), ("l", 0.5, -1.0)):
        w = _warp((phase + off) % 1.0, duty)
        vals[f"hip_flexion_{side}"] = rad(hip(w))
        vals[f"knee_angle_{side}"] = rad(knee(w))
        vals[f"ankle_angle_{side}"] = rad(ankle(w))
        vals[f"hip_adduction_{side}"] = rad(RUN_HIP_ADDUCTION_DEG[0]) + rad(RUN_HIP_ADDUCTION_DEG[1]) * sign * s
        vals[f"arm_flex_{side}"] = rad(RUN_ARM_SWING_DEG[0]) - rad(RUN_ARM_SWING_DEG[1]) * sign * c
        vals[f"arm_add_{side}"] = np.full_like(phase, -rad(RUN_ARM_ABDUCTION_DEG))
        vals[f"elbow_flex_{side}"] = rad(RUN_ELBOW_FLEXION_DEG[0]) - rad(RUN_ELBOW_FLEXION_DEG[1]) * sign * c
    vals["pelvis_tilt"] = rad(RUN_PELVIS_TILT_DEG[0]) + rad(RUN_PELVIS_TILT_DEG[1]) * np.cos(4 * np.pi * phase)
    vals["pelvis_list"] = -rad(RUN_PELVIS_LIST_DEG) * s
    vals["pelvis_rotation"] = rad(RUN_PELVIS_ROTATION_DEG) * c
    vals["lumbar_extension"] = np.full_like(phase, rad(RUN_LUMBAR_EXTENSION_DEG))
    vals["lumbar_rotation"] = -0.8 * vals["pelvis_rotation"]
    vals["lumbar_bending"] = -0.7 * vals["pelvis_list"]
    for name, v in vals.items():
        if name in ix:
            q[:, ix[name]] = v
    return q


FLIGHT_MOMENTUM_PASSES = 2
"""Passes of the flight angular-momentum correction (:func:`_flight_tilt_correction`)."""
MOMENTUM_FADE_S = 0.15
"""Longest window after landing over which the correction's tilt rate fades."""
MOMENTUM_RETURN_S = 0.4
"""Longest time after landing over which the accumulated tilt correction returns to zero."""
MOMENTUM_ONSET_S = 0.04
"""The correction's tilt rate is switched on over this much of each flight's start."""


def _centroidal_momentum(body: _Body, t: np.ndarray, q: np.ndarray):
    """Whole-body angular momentum about the COM ``L`` (T, 3) of the uniformly sampled motion
    ``q`` (spline velocities), and ``I`` (T,): the z angular momentum per unit pelvis-tilt rate."""
    from ddid_jax.kinematics import derivatives

    qd, _ = derivatives(t, q, method="spline")
    lifted = body.qpos(q)
    m, d = body.m, body.d
    it = body.ix["pelvis_tilt"]
    L = np.empty((t.size, 3))
    I = np.empty(t.size)
    for i in range(t.size):
        d.qpos[:] = lifted.qpos[i]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        for vel, store in ((lifted.jac[i] @ qd[i], "L"), (lifted.jac[i][:, it], "I")):
            d.qvel[:] = vel
            mujoco.mj_comVel(m, d)
            mujoco.mj_subtreeVel(m, d)
            if store == "L":
                L[i] = d.subtree_angmom[0]
            else:
                I[i] = d.subtree_angmom[0][2]
    return L, I


def _flight_tilt_correction(body: _Body, t: np.ndarray, q: np.ndarray, contact: np.ndarray,
                            zero_net: bool = False) -> np.ndarray:
    """Pelvis-tilt increment (T,) that keeps the sagittal (z) angular momentum about the COM at
    its take-off value through every flight: in flight the tilt rate is raised by
    ``(L_z(take-off) - L_z) / I`` (switched on by a smootherstep over the first
    :data:`MOMENTUM_ONSET_S`, so the take-off is untouched and C2); after landing the rate's jet
    fades (like :func:`_blend`) and the accumulated tilt returns to zero by a smootherstep, both
    within the landing stance (the ground may exert moments there). Exact only to first order
    (the motion's other parts respond to the tilt), hence :data:`FLIGHT_MOMENTUM_PASSES`. With
    ``zero_net`` the held momentum is instead the one that leaves no net tilt over the flight
    (tried for running: it halves the flight's error but doubles the stance's)."""
    flight = ~contact.any(1)
    runs = [(a, b) for a, b in _runs_of(flight) if a > 1 and b < t.size - 2 and b - a >= 3]
    if not runs:
        return np.zeros(t.size)
    L, I = _centroidal_momentum(body, t, q)
    dt = t[1] - t[0]
    total = np.zeros(t.size)
    starts = [a for a, _ in runs[1:]] + [t.size]
    for (a, b), nxt in zip(runs, starts):
        r = np.zeros(t.size)
        on = smootherstep((t[a:b] - t[a - 1]) / MOMENTUM_ONSET_S)
        if zero_net:  # the constant momentum that leaves no net tilt over the flight
            target = float((on * L[a:b, 2] / I[a:b]).sum() / (on / I[a:b]).sum())
        else:
            target = L[a - 1, 2]
        r[a:b] = on * (target - L[a:b, 2]) / I[a:b]
        stop = next((i for i in range(b, t.size) if not contact[i].any()), t.size)  # end of landing stance
        stop = min(stop, nxt)
        room = (stop - b) * dt
        v0, v1 = r[b - 1], (r[b - 1] - r[b - 2]) / dt
        w = min(MOMENTUM_FADE_S, 0.4 * room)
        idx = np.arange(b, stop)
        tau = t[idx] - t[b - 1]
        if w > 0:
            r[idx] = (1 - smootherstep(tau / w)) * v0 + (1 - smootherstep(tau / (0.6 * w))) * v1 * tau
        delta = np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * dt)])
        span = min(0.9 * room, MOMENTUM_RETURN_S)
        if span > 0:
            delta -= delta[-1] * smootherstep((t - t[b - 1]) / span)
        else:
            delta -= delta[-1] * (t > t[b - 1])
        total += delta
    return total


def _runs_of(b: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate([[0], b.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _conserving_flight(body: _Body, t: np.ndarray, stances: list[_Stance], realise_with,
                       zero_net: bool = False) -> np.ndarray:
    """``realise_with(tilt_increment(t))`` repeated with the flight angular-momentum correction
    (:func:`_flight_tilt_correction`) accumulated :data:`FLIGHT_MOMENTUM_PASSES` times. A pass
    whose correction puts a planted foot out of reach (the tilt moves the hips at landing) is
    retried at half and a quarter of its size, then dropped: the motion is never worse than
    without."""
    contact = _contact(t, stances)
    corr = np.zeros(t.size)
    q = realise_with(lambda tt: np.zeros(np.size(tt)))
    for _ in range(FLIGHT_MOMENTUM_PASSES):
        step = _flight_tilt_correction(body, t, q, contact, zero_net)
        if not np.any(step):
            break
        for scale in (1.0, 0.5, 0.25):
            trial = corr + scale * step
            spline = CubicSpline(t, trial, bc_type="natural")  # held constant outside the grid
            try:
                q = realise_with(lambda tt, f=spline: f(np.clip(np.asarray(tt, float), t[0], t[-1])))
            except _Unreachable:
                continue
            corr = trial
            break
        else:
            spline = CubicSpline(t, corr, bc_type="natural")
            q = realise_with(lambda tt, f=spline: f(np.clip(np.asarray(tt, float), t[0], t[-1])))
            break
    return q


def _com_driven(body: _Body, angles: Callable[[np.ndarray], np.ndarray], com_osc: Callable[[np.ndarray], np.ndarray],
                stances: list[_Stance], t: np.ndarray, knee_ref: Callable[[np.ndarray], np.ndarray], fn: str,
                margin: float = 3e-3, under_com: float | None = None, conserve_flight: bool = True) -> np.ndarray:
    """Realises a motion whose COM is ``com_osc(t) + (0, y_mean, 0)``: the pelvis follows the
    COM design; ``y_mean`` is the highest that keeps every planted knee flexed at least as
    much as ``knee_ref(t) (T, 2)`` (minus ``margin`` [m]). Footprints missing are taken from
    the reference; with ``under_com`` each is then moved along its heading so that the COM at
    mid-stance is over that fraction of the heel-toe length (the spring-mass leg is symmetric
    about mid-stance, where the force points at the COM). With ``conserve_flight`` the
    sagittal angular momentum is held constant through every flight
    (:func:`_conserving_flight`)."""
    ix = body.ix
    y_mean = [0.0]
    tilt = [lambda tt: np.zeros(np.size(tt))]

    def design(tt):
        c = com_osc(tt)
        c[:, 1] += y_mean[0]
        return c

    def reference(tt):
        q = angles(tt)
        q[:, ix["pelvis_tilt"]] += tilt[0](tt)
        q[:, body.pelvis_t] += design(tt) - body.com(q)
        return q

    _footprints(body, reference, stances)
    if under_com is not None:  # put the foot under the COM at mid-stance, along the footprint's yaw
        for s in stances:
            c = design(np.array([0.5 * (s.t_on + s.t_off)]))[0]
            d = np.array([math.cos(s.yaw), -math.sin(s.yaw)])
            along = float((np.array([c[0], c[2]]) - s.heel_xz) @ d) - under_com * body.foot_length
            s.heel_xz = s.heel_xz + along * d
    ts = _samples(t, stances).t  # frames and the stance-end samples
    q0 = reference(ts)
    env = _reach(body, ts, q0, stances, knee_ref(ts))
    env = np.nanmin(np.where(np.isnan(env), np.inf, env), axis=1)
    ok = np.isfinite(env)
    if not ok.any():
        raise InputError(f"{fn}: no planted foot in the clip (internal)")
    y_mean[0] = float((env[ok] - q0[ok, ix["pelvis_ty"]]).min()) - margin

    def realise_with(tilt_increment):
        tilt[0] = tilt_increment
        for attempt in range(4):  # the IK'd legs move the COM a little: lower the design if they miss
            try:
                return _realise(body, t, reference, stances, com_design=design, fn=fn)
            except _Unreachable as e:
                if attempt == 3:
                    raise
                y_mean[0] -= 1.5 * e.miss_m + 2e-3
        raise AssertionError("unreachable")

    if not conserve_flight:
        return realise_with(lambda tt: np.zeros(np.size(tt)))
    return _conserving_flight(body, t, stances, realise_with)


def run(
    model: BodyModel,
    speed: float = 3.0,
    duration_s: float = 2.0,
    fps: float = 100.0,
    phase0: float = 0.0,
    *,
    name: str | None = None,
) -> Motion:
    """Running along +X at ``speed`` [m/s] with a flight phase in every step.

    * Cadence and duty factor from :func:`run_cadence`; stances: each foot from its strike
      (phase 0 right, 0.5 left) for ``duty`` of the cycle (rear-foot strike, flat after
      :data:`RUN_FOOT_FLAT` and heel rise over the last :data:`RUN_HEEL_RISE` of the stance,
      pitch at strike and toe-off from the reference curves); flight ``0.5 - duty`` per step.
    * Reference curves after Novacheck (1998) (:data:`RUN_HIP_FLEXION_DEG` etc., smoothly
      warped so their toe-off falls at ``duty``), pelvis, trunk and arm patterns as listed in
      the module constants.
    * COM designed from ground-reaction-force shapes (:func:`_stance_bump`): vertical a
      half-sine per stance (impulse = body weight x step time; peak ``pi / (4 duty)`` BW,
      2.2 BW at 3 m/s), horizontal braking then propulsion (:data:`RUN_BRAKING`), lateral
      towards the other side (:data:`RUN_LATERAL`); ballistic (-g, constant horizontal velocity)
      in flight. Its mean height is the highest that keeps the stance knees at least as flexed
      as the reference curve; the pelvis follows from the COM.
    * The flight's angular momentum is not corrected (:data:`RUN_CONSERVE_FLIGHT`).
    """
    fn = "run"
    n = _frames(fn, duration_s, fps, 0.5)
    _positive(fn, speed=speed)
    _finite(fn, phase0=phase0)
    if not 1.8 <= speed <= 6.0:
        raise InputError(f"{fn}: speed = {speed} m/s is outside the 1.8-6 m/s this running model covers")
    body = _Body(model, fn)
    f, duty = run_cadence(model, speed)
    T, tc = 1.0 / f, duty / f
    pad = int(math.ceil((T * (1 - duty) + 0.05) * fps))
    t = (np.arange(n + 2 * pad) - pad) / fps
    m, g = body.mass, G
    peak = g * (0.5 * T) * math.pi / (2.0 * tc)  # half-sine vertical acceleration peak (per kg)
    t_r = -phase0 * T  # a right-foot strike
    ay = lambda tau: peak * (_stance_bump(tau, t_r, tc, T, "half_sine")
                             + _stance_bump(tau, t_r + 0.5 * T, tc, T, "half_sine")) - g
    ax = lambda tau: RUN_BRAKING * peak * (_stance_bump(tau, t_r, tc, T, "brake_push")
                                           + _stance_bump(tau, t_r + 0.5 * T, tc, T, "brake_push"))
    az = lambda tau: RUN_LATERAL * peak * (-_stance_bump(tau, t_r, tc, T, "half_sine")
                                           + _stance_bump(tau, t_r + 0.5 * T, tc, T, "half_sine"))
    X, Y, Z = (_periodic_integral(a, T) for a in (ax, ay, az))
    del m

    def com_osc(tt):
        return np.stack([speed * tt + X(tt), Y(tt), Z(tt)], axis=1)

    def angles(tt):
        return _run_angles(model, phase0 + f * tt, duty)

    stances = []
    p_lo, p_hi = phase0 + f * t[0], phase0 + f * t[-1]
    for k, off in ((0, 0.0), (1, 0.5)):
        for j in range(math.floor(p_lo) - 2, math.ceil(p_hi) + 2):
            p_on, p_off = j + off, j + off + duty
            if p_off < p_lo or p_on > p_hi:
                continue
            stances.append(_Stance(foot=k, t_on=(p_on - phase0) / f, t_off=(p_off - phase0) / f,
                                   d_on=RUN_FOOT_FLAT * tc, d_off=RUN_HEEL_RISE * tc))
    _reference_rolls(body, angles, stances)
    for s in stances:
        if s.pitch_on > 0:  # foot slap as for walking
            s.rate_on = min(s.rate_on, -RUN_FOOT_SLAP * s.pitch_on / s.d_on)
            s.acc_on = 0.0
        s.rate_off *= RUN_PUSH_OFF
        s.acc_off = 0.0
    kr, kl = body.ix["knee_angle_r"], body.ix["knee_angle_l"]
    q = _com_driven(body, angles, com_osc, stances, t, lambda tt: angles(tt)[:, [kr, kl]], fn,
                    under_com=RUN_FOOT_UNDER_COM, conserve_flight=RUN_CONSERVE_FLIGHT)
    clip = slice(pad, pad + n)
    return Motion(name or f"run_{speed:g}ms", "run", t[clip] - t[pad], q[clip], _contact(t, stances)[clip], float(fps))


# ------------------------------------------------------------------------------------------------
# Countermovement jump
# ------------------------------------------------------------------------------------------------
def _knot_curves(model: BodyModel, curves: dict[str, Sequence[tuple[float, float]]]):
    """``angles(t) -> q``: the default pose with every named coordinate following a C2 curve
    through its ``(time, degrees)`` knots, at rest at every knot (extremes and holds)."""
    ix = {n: i for i, n in enumerate(model.coordinate_names)}
    paths = {ix[c]: hermite_path([(tk, math.radians(v), 0.0, 0.0) for tk, v in pts])
             for c, pts in curves.items() if c in ix}
    q0 = model.default_q()

    def angles(tt):
        q = np.tile(q0, (np.size(tt), 1))
        for i, f in paths.items():
            q[:, i] = f(tt)
        return q

    return angles


JUMP_DEPTH_PER_HEIGHT = 0.15
"""Countermovement depth of the COM / body height (0.26 m at 1.75 m; Linthorne 2001: 0.2-0.4 m)."""
JUMP_TAKEOFF_PITCH_DEG = -35.0
JUMP_LANDING_PITCH_DEG = -20.0
JUMP_FOOT_RATE = 8.0
"""Foot pitch rate at take-off (plantarflexing) and landing (heel coming down), rad/s: the feet
rolling on their toes give the COM much of its take-off / landing velocity, so the knees need
not extend / flex at singular rates near full extension."""
JUMP_STANCE_DEG = (3.0, 6.0, 3.0)
"""Hip flexion, knee flexion and ankle dorsiflexion of the quiet stance before and after the jump
(soft knees, as people stand; with straight knees the standing legs would sit on the IK's
singularity and any millimetre of COM adjustment would put the feet out of reach)."""
JUMP_REACH_MARGIN_M = 0.015
"""Take-off and landing COM heights this far below the legs' reach (room for the IK'd legs'
own COM shift and the flight's tilt correction)."""
JUMP_BOTTOM_ACCEL = 1.0
"""COM acceleration at the bottom of the countermovement, g (force 2 BW)."""


def jump(
    model: BodyModel,
    flight_s: float = 0.42,
    duration_s: float = 2.5,
    fps: float = 100.0,
    *,
    forward_m: float = 0.0,
    depth_m: float | None = None,
    name: str | None = None,
) -> Motion:
    """A two-footed countermovement jump: quiet stance, countermovement, push-off, flight of
    ``flight_s`` seconds (jump height ``g flight_s^2 / 8``, 0.22 m by default), landing and
    recovery to quiet stance; vertical, or ``forward_m`` forward (landing footprints that far
    ahead).

    Timeline (s): quiet stance 0.3 (soft knees, :data:`JUMP_STANCE_DEG`), countermovement
    (unweighting and braking) 0.45 to the lowest point
    (COM ``depth_m`` below standing, default :data:`JUMP_DEPTH_PER_HEIGHT` x height), propulsion
    0.28, flight, landing absorption 0.25 to 0.6 x depth, recovery 0.5, then quiet stance to
    ``duration_s`` (phases after Linthorne 2001). The COM's vertical path is a C2 chain of quintic
    Hermite pieces through those events (at rest when standing and at the low points, ``-g`` at
    take-off and landing and ballistic in between; the COM height at take-off and landing is the
    highest the legs reach with the feet pitched :data:`JUMP_TAKEOFF_PITCH_DEG` /
    :data:`JUMP_LANDING_PITCH_DEG` on their toes and the knees at 15 / 25 degrees); horizontally it
    stays over the feet (or moves ``forward_m``, 20 % of it before take-off, 60 % in flight,
    20 % after landing). Feet flat until the heels rise over the last 0.15 s of the push-off;
    landing on the toes, heels down in 0.1 s. Trunk lean, arm swing (back in the
    countermovement, up at take-off) and the flight's leg tuck are knot curves
    (:func:`_knot_curves`); the planted legs are IK, the flight legs blended, and in flight the
    pelvis tilt keeps the sagittal angular momentum at its take-off value
    (:func:`_flight_tilt_correction`; undone during the landing).
    """
    fn = "jump"
    _positive(fn, flight_s=flight_s)
    _finite(fn, forward_m=forward_m)
    if not 0.25 <= flight_s <= 0.45:
        raise InputError(f"{fn}: flight_s = {flight_s} s is outside the 0.25-0.45 s this jump covers")
    if not 0.0 <= forward_m <= 0.3:
        raise InputError(f"{fn}: forward_m = {forward_m} m is outside the 0-0.3 m this jump covers")
    body = _Body(model, fn)
    H = model_height(model)
    depth = JUMP_DEPTH_PER_HEIGHT * H if depth_m is None else depth_m
    _positive(fn, depth_m=depth)
    t_cm, t_bot = 0.3, 0.75
    t_to = t_bot + 0.28
    t_land = t_to + flight_s
    t_lb = t_land + 0.25
    t_st = t_lb + 0.5
    n = _frames(fn, duration_s, fps, t_st + 0.05)
    ix = body.ix
    heel_r = 0.15
    sh, sk, sa = JUMP_STANCE_DEG  # quiet stance: knees soft, so the planted legs are never straight
    curves = {
        "pelvis_tilt": [(t_cm, 0), (t_bot, -35), (t_to, 3), (t_lb, -25), (t_st, 0)],
        "lumbar_extension": [(t_cm, 0), (t_bot, -10), (t_to, 5), (t_lb, -8), (t_st, 0)],
        "neck_extension": [(t_cm, 0), (t_bot, 20), (t_to, -4), (t_lb, 15), (t_st, 0)],
        "hip_flexion_r": [(t_cm, sh), (t_bot, 80), (t_to, 0), (t_to + 0.5 * flight_s, 30), (t_land, 15), (t_lb, 60),
                          (t_st, sh)],
        "knee_angle_r": [(t_cm, sk), (t_bot, 90), (t_to, 15), (t_to + 0.5 * flight_s, 40), (t_land, 25), (t_lb, 70),
                         (t_st, sk)],
        "ankle_angle_r": [(t_cm, sa), (t_bot, 25), (t_to, -35), (t_to + 0.5 * flight_s, -15), (t_land, -20),
                          (t_lb, 20), (t_st, sa)],
        "arm_flex_r": [(t_cm, 0), (t_bot, -50), (t_to, 140), (t_lb, 25), (t_st, 0)],
        "elbow_flex_r": [(t_cm, 10), (t_bot, 30), (t_to, 20), (t_land, 30), (t_st, 10)],
        "arm_add_r": [(t_cm, -5), (t_to, -15), (t_land, -15), (t_st, -5)],
    }
    for c in list(curves):
        if c.endswith("_r"):
            curves[c[:-2] + "_l"] = curves[c]
    angles = _knot_curves(model, curves)
    # footprints: where the standing pose puts the feet; landing ones forward_m ahead
    q_stand = angles(np.array([0.0]))
    q_stand[:, body.pelvis_t[[0, 2]]] = 0.0
    q_stand[:, ix["pelvis_ty"]] -= body.feet(q_stand)[0][0, :, :, 1].min()  # soles on the floor
    P, R, _ = body.feet(q_stand)
    yaw = body.attitude(R)[0, :, 0]
    rad = math.radians
    stances = []
    for k in range(2):
        F = P[0, k] - body.u[k] @ _rot_y(yaw[k]).T
        xz = np.array([F[:, 0].mean(), F[:, 2].mean()])
        stances.append(_Stance(k, -10.0, t_to, 0.0, rad(JUMP_TAKEOFF_PITCH_DEG), 0.0, heel_r, xz, float(yaw[k]),
                               rate_off=-JUMP_FOOT_RATE))
        stances.append(_Stance(k, t_land, duration_s + 10.0, rad(JUMP_LANDING_PITCH_DEG), 0.0, 0.12, 0.0,
                               xz + np.array([forward_m, 0.0]), float(yaw[k]), rate_on=JUMP_FOOT_RATE))
    # COM heights: standing, and the highest the legs reach at take-off / landing
    com_stand = body.com(q_stand)[0]
    y_s, x_s, z_s = com_stand[1], com_stand[0], com_stand[2]
    ev = np.array([t_to, t_land])
    q_ev = angles(ev)
    q_ev[:, ix["pelvis_tx"]] = x_s - (body.com(q_ev)[:, 0] - q_ev[:, ix["pelvis_tx"]]) + np.array([0.2, 0.8]) * forward_m
    knee = np.radians([[15.0, 15.0], [25.0, 25.0]])
    reach = _reach(body, ev, q_ev, stances, knee).min(1)
    c_y = body.com(q_ev)[:, 1] - q_ev[:, ix["pelvis_ty"]]
    y_to, y_land = reach + c_y - JUMP_REACH_MARGIN_M
    v_to = (y_land - y_to) / flight_s + 0.5 * G * flight_s
    Y = hermite_path([(0.0, y_s, 0, 0), (t_cm, y_s, 0, 0), (t_bot, y_s - depth, 0, JUMP_BOTTOM_ACCEL * G),
                      (t_to, y_to, v_to, -G), (t_land, y_land, v_to - G * flight_s, -G),
                      (t_lb, y_s - 0.6 * depth, 0, JUMP_BOTTOM_ACCEL * G), (t_st, y_s, 0, 0)])
    vx = 0.6 * forward_m / flight_s
    Xc = hermite_path([(t_cm, x_s, 0, 0), (t_to, x_s + 0.2 * forward_m, vx, 0),
                       (t_land, x_s + 0.8 * forward_m, vx, 0), (t_st, x_s + forward_m, 0, 0)])

    def design(tt):
        return np.stack([Xc(tt), Y(tt), np.full(np.size(tt), z_s)], axis=1)

    tilt = [lambda tt: np.zeros(np.size(tt))]

    def reference(tt):
        q = angles(tt)
        q[:, ix["pelvis_tilt"]] += tilt[0](tt)
        q[:, body.pelvis_t] += design(tt) - body.com(q)
        return q

    def realise_with(tilt_increment):
        tilt[0] = tilt_increment
        return _realise(body, t, reference, stances, com_design=design, fn=fn)

    t = np.arange(n) / fps
    q = _conserving_flight(body, t, stances, realise_with)
    return Motion(name or "jump", "jump", t, q, _contact(t, stances), float(fps))


# ------------------------------------------------------------------------------------------------
# Single-leg hopping
# ------------------------------------------------------------------------------------------------
HOP_HIP_FLEXION_DEG = ((0, 18), (25, 28), (50, 22), (60, 12), (80, 14), (100, 18))
HOP_KNEE_FLEXION_DEG = ((0, 18), (28, 45), (55, 15), (70, 12), (88, 14), (100, 18))
HOP_ANKLE_DORSIFLEXION_DEG = ((0, -18), (28, 15), (55, -28), (75, -25), (100, -18))
"""Hopping leg (percent of the hop cycle from touch-down, degrees), after Farley et al. (1991)
and Hobara et al. (2009): landing on the forefoot with the knee ~20 deg, mid-stance knee ~45 deg
and ankle ~15 deg dorsiflexion, push-off into ~30 deg plantarflexion."""
HOP_HARMONICS = 5
HOP_FREE_LEG_DEG = (45.0, 95.0, 5.0)
"""Held leg: hip flexion, knee flexion, ankle (foot off the floor behind the standing one)."""
HOP_ARM_ABDUCTION_DEG = 25.0
HOP_TRUNK_LEAN_DEG = 5.0
"""Trunk bending towards the stance leg (lumbar_bending)."""
HOP_FOOT_UNDER_COM = 0.45
"""The COM is over this fraction of the heel-toe length from the heel at mid-stance."""
HOP_FOOT_LATERAL_M = 0.04
"""Stance foot centre line to the right of the clip's mid-plane (the COM is over it)."""


def hop(
    model: BodyModel,
    speed: float = 0.0,
    hop_hz: float = 2.2,
    contact_s: float = 0.25,
    duration_s: float = 2.0,
    fps: float = 100.0,
    phase0: float = 0.0,
    *,
    name: str | None = None,
) -> Motion:
    """Repeated hopping on the right leg, in place (``speed`` 0) or forward, the left leg held
    flexed off the floor; ``hop_hz`` hops per second with ``contact_s`` of contact each (defaults:
    2.2 Hz, 0.25 s contact, 0.2 s flight; Farley et al. 1991, Hobara et al. 2009).

    * Stance: landing on the forefoot (pitch -15 deg, heel down over 30 % of the contact), flat,
      heel rise over the last 45 % to -30 deg at take-off; the footprint is placed so that the
      COM is over :data:`HOP_FOOT_UNDER_COM` of the foot at mid-contact and laterally over the
      foot's centre line.
    * COM: vertical a half-sine force per contact (spring-mass; peak ``pi / 2 / duty`` BW,
      2.8 BW by default), horizontal (forward hopping) braking then propulsion
      (:data:`RUN_BRAKING`), none laterally; ballistic in flight; mean height the highest that
      keeps the stance knee at least as flexed as :data:`HOP_KNEE_FLEXION_DEG`.
    * Reference curves: :data:`HOP_HIP_FLEXION_DEG` etc. for the hopping leg, the free leg
      held at :data:`HOP_FREE_LEG_DEG`, arms abducted :data:`HOP_ARM_ABDUCTION_DEG` with a small
      swing, trunk bent towards the stance leg; in flight the pelvis tilt keeps the sagittal
      angular momentum constant (:func:`_flight_tilt_correction`).
    """
    fn = "hop"
    n = _frames(fn, duration_s, fps, 0.5)
    _positive(fn, hop_hz=hop_hz, contact_s=contact_s)
    _finite(fn, speed=speed, phase0=phase0)
    if not 0.0 <= speed <= 3.0:
        raise InputError(f"{fn}: speed = {speed} m/s is outside 0-3 m/s")
    T = 1.0 / hop_hz
    if not 0.3 * T <= contact_s <= 0.8 * T:
        raise InputError(f"{fn}: contact_s = {contact_s} s must be 30-80 % of the hop period {T:.3f} s")
    if not 1.2 <= hop_hz <= 4.0:
        raise InputError(f"{fn}: hop_hz = {hop_hz} is outside 1.2-4 Hz")
    body = _Body(model, fn)
    ix = body.ix
    tc = contact_s
    pad = int(math.ceil((T - tc + 0.05) * fps))
    t = (np.arange(n + 2 * pad) - pad) / fps
    t_r = -phase0 * T
    peak = G * T * math.pi / (2.0 * tc)
    Y = _periodic_integral(lambda tau: peak * _stance_bump(tau, t_r, tc, T, "half_sine") - G, T)
    X = _periodic_integral(lambda tau: RUN_BRAKING * peak * _stance_bump(tau, t_r, tc, T, "brake_push"), T)

    def com_osc(tt):
        tt = np.asarray(tt, float)
        return np.stack([speed * tt + X(tt), Y(tt), np.full(tt.size, HOP_FOOT_LATERAL_M)], axis=1)

    hip, knee, ankle = (_periodic_curve(p, HOP_HARMONICS) for p in
                        (HOP_HIP_FLEXION_DEG, HOP_KNEE_FLEXION_DEG, HOP_ANKLE_DORSIFLEXION_DEG))
    q0 = model.default_q()
    rad = np.deg2rad

    def angles(tt):
        ph = phase0 + np.asarray(tt, float) / T
        q = np.tile(q0, (ph.size, 1))
        c = np.cos(2 * np.pi * ph)
        vals = {
            "hip_flexion_r": rad(hip(ph)), "knee_angle_r": rad(knee(ph)), "ankle_angle_r": rad(ankle(ph)),
            "hip_flexion_l": rad(HOP_FREE_LEG_DEG[0]) + rad(3.0) * c,
            "knee_angle_l": rad(HOP_FREE_LEG_DEG[1]) + rad(4.0) * c,
            "ankle_angle_l": np.full(ph.size, rad(HOP_FREE_LEG_DEG[2])),
            "pelvis_tilt": np.full(ph.size, rad(-5.0)),
            "lumbar_bending": np.full(ph.size, rad(HOP_TRUNK_LEAN_DEG)),
            "lumbar_extension": rad(-3.0) + rad(2.0) * c,
        }
        for sd in "rl":
            vals[f"arm_add_{sd}"] = np.full(ph.size, -rad(HOP_ARM_ABDUCTION_DEG))
            vals[f"arm_flex_{sd}"] = rad(10.0) + rad(10.0) * c
            vals[f"elbow_flex_{sd}"] = rad(30.0) + rad(5.0) * c
        for nm, v in vals.items():
            if nm in ix:
                q[:, ix[nm]] = v
        return q

    rad1 = math.radians
    L = body.foot_length
    stances = []
    for j in range(math.floor(t[0] / T + phase0) - 2, math.ceil(t[-1] / T + phase0) + 2):
        t_on = (j - phase0) * T
        if t_on + tc < t[0] or t_on > t[-1]:
            continue
        mid = t_on + 0.5 * tc
        cx = com_osc(np.array([mid]))[0, 0]
        stances.append(_Stance(0, t_on, t_on + tc, rad1(-15.0), rad1(-30.0), 0.3 * tc, 0.45 * tc,
                               np.array([cx - HOP_FOOT_UNDER_COM * L, HOP_FOOT_LATERAL_M]), 0.0,
                               rate_on=4.0, rate_off=-5.0))
    kr = body.ix["knee_angle_r"]

    def knee_ref(tt):
        k = angles(tt)[:, [kr, kr]]
        return k

    q = _com_driven(body, angles, com_osc, stances, t, knee_ref, fn)
    clip = slice(pad, pad + n)
    return Motion(name or (f"hop_{speed:g}ms" if speed else "hop"), "hop", t[clip] - t[pad], q[clip],
                  _contact(t, stances)[clip], float(fps))


# ------------------------------------------------------------------------------------------------
# Checks on a motion (host MuJoCo C)
# ------------------------------------------------------------------------------------------------
def contact_points(model: BodyModel, q: np.ndarray) -> Float[np.ndarray, "T 2 P 3"]:
    """World positions of every foot's contact points, ``(T, 2, P, 3)`` (feet right, left)."""
    return _Body(model, "contact_points").feet(np.asarray(q, float))[0]


def com_trajectory(model: BodyModel, q: np.ndarray) -> Float[np.ndarray, "T 3"]:
    """Whole-body centre of mass per frame, ``(T, 3)`` (MuJoCo C on the host)."""
    return _Body(model, "com_trajectory").com(np.asarray(q, float))


# ------------------------------------------------------------------------------------------------
# The standard set
# ------------------------------------------------------------------------------------------------
MOTION_LIBRARY: dict[str, tuple[Callable[..., Motion], dict]] = {
    "walk_1.0ms": (walk, dict(speed=1.0, duration_s=2.5)),
    "walk_1.4ms": (walk, dict(speed=1.4, duration_s=2.0, phase0=0.3)),
    "turn_90deg": (turn, dict(speed=1.1, turn_deg=90.0, duration_s=2.5)),
    "run_3.0ms": (run, dict(speed=3.0, duration_s=2.0)),
    "jump": (jump, dict(duration_s=2.5)),
    "hop": (hop, dict(duration_s=2.0)),
}
"""Default motions: name -> (generator, keyword arguments); each clip 2-2.5 s at 100 fps."""


def standard_motions(model: BodyModel, names: Sequence[str] | None = None, fps: float = 100.0) -> list[Motion]:
    """The motions of :data:`MOTION_LIBRARY` (or the ``names`` among them) for ``model``."""
    names = list(MOTION_LIBRARY) if names is None else list(names)
    unknown = [n for n in names if n not in MOTION_LIBRARY]
    if unknown:
        raise InputError(f"standard_motions: unknown motion(s) {unknown}; known: {sorted(MOTION_LIBRARY)}")
    out = []
    for nm in names:
        fn, kw = MOTION_LIBRARY[nm]
        out.append(fn(model, fps=fps, name=nm, **kw))
    return out


__all__ = [
    "CATEGORIES",
    "com_trajectory",
    "contact_points",
    "MOTION_LIBRARY",
    "standard_motions",
    "hop",
    "jump",
    "run",
    "run_cadence",
    "turn",
    "walk",
    "G",
    "Motion",
    "hermite_path",
    "smootherstep",
]
