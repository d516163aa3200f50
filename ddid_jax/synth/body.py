"""What the motion generators need of a body model: coordinate indices, foot geometry, forward
kinematics, the whole-body centre of mass and the legs' inverse kinematics, on MuJoCo's C
engine on the host (no XLA compile beyond :func:`ddid_jax.dynamics.host.lift`'s small map).

The generators work on the 44-DOF skeleton (:func:`ddid_jax.model.skeleton.skeleton44`) or any
model with the same coordinate names, signs and ground frame (+Y up, +X the direction of travel,
+Z to the subject's right, gravity along -Y). A stance foot is a rigid body that only rolls on
the floor: its pose is a *footprint* (heel position and yaw, fixed for the stance) and a pitch
angle; pitched up (heel strike) it rotates about its rearmost contact points, pitched down (heel
rise, push off) about its foremost one, flat in between (:meth:`Body.pose_points`). The leg
coordinates are solved for that pose by Gauss-Newton inverse kinematics on all contact points,
regularised towards the reference curves, which picks the one redundant direction, the knee's
swivel (:meth:`Body.solve_legs`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np
from jaxtyping import Bool, Float
from scipy.spatial.transform import Rotation

from ddid_jax.dynamics import host
from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel

PELVIS = ("pelvis_tilt", "pelvis_list", "pelvis_rotation", "pelvis_tx", "pelvis_ty", "pelvis_tz")
LEG_COORDINATES = (
    "hip_flexion", "hip_adduction", "hip_rotation", "knee_angle", "ankle_angle", "subtalar_angle", "foot_rotation",
)
"""Coordinates (with suffix ``_r`` / ``_l``) the leg inverse kinematics may move."""
REQUIRED_LEG = ("hip_flexion", "knee_angle", "ankle_angle")

IK_KNEE_MIN = 0.0
"""The IK keeps knees at or above this flexion [rad] (straight): beyond it Gauss-Newton would
flip between the two sides of the singularity instead of converging."""
IK_REGULARISATION = 3e-3
"""Weight [m/rad] of ``q_leg - q_ref_leg`` in the IK least squares (picks the knee swivel)."""

class Motion(NamedTuple):
    """A generated motion: ``q`` (T, nc) in ``model.coordinate_names`` order, radians and metres;
    ``contact`` (T, 2) bool, feet (right, left)."""

    name: str
    category: str
    time: Float[np.ndarray, " T"]
    q: Float[np.ndarray, "T nc"]
    contact: Bool[np.ndarray, "T 2"]
    fps: float



def model_height(model: BodyModel) -> float:
    """The model's stated height, else its standing hip height / 0.53, m."""
    if model.spec.height_m:
        return float(model.spec.height_m)
    try:  # hip height is about 0.53 of stature
        return float(model.spec.coordinate("pelvis_ty").default) / 0.53
    except KeyError:
        return 1.75


# ------------------------------------------------------------------------------------------------
# Arguments of the generators
# ------------------------------------------------------------------------------------------------
def check_positive(fn: str, **values) -> None:
    """Raise an :class:`InputError` naming ``fn`` unless each value is a positive finite number."""
    for k, v in values.items():
        if not (isinstance(v, (int, float, np.floating, np.integer)) and np.isfinite(v) and v > 0):
            raise InputError(f"{fn}: {k} must be a positive number, got {v!r}")


def check_finite(fn: str, **values) -> None:
    """Raise an :class:`InputError` naming ``fn`` unless each value is a finite number."""
    for k, v in values.items():
        if not (isinstance(v, (int, float, np.floating, np.integer)) and np.isfinite(v)):
            raise InputError(f"{fn}: {k} must be a finite number, got {v!r}")


def frame_count(fn: str, duration_s: float, fps: float, min_s: float) -> int:
    """Frames of a ``duration_s`` s clip at ``fps`` Hz (at least ``min_s`` s and 10 frames, else
    an :class:`InputError` naming ``fn``)."""
    check_positive(fn, duration_s=duration_s, fps=fps)
    if duration_s < min_s:
        raise InputError(f"{fn}: duration_s = {duration_s} s is too short; need at least {min_s} s")
    n = int(round(duration_s * fps))
    if n < 10:
        raise InputError(f"{fn}: {duration_s} s at {fps} fps gives {n} frames; need at least 10")
    return n



def rot_y(a: float) -> np.ndarray:
    """Rotation by ``a`` [rad] about +Y (a yaw)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


# ------------------------------------------------------------------------------------------------
# Host kinematics of the model
# ------------------------------------------------------------------------------------------------
class Body:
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
        Ry = rot_y(yaw)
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


def contact_points(model: BodyModel, q: np.ndarray) -> Float[np.ndarray, "T 2 P 3"]:
    """World positions of every foot's contact points, ``(T, 2, P, 3)`` (feet right, left)."""
    return Body(model, "contact_points").feet(np.asarray(q, float))[0]


def com_trajectory(model: BodyModel, q: np.ndarray) -> Float[np.ndarray, "T 3"]:
    """Whole-body centre of mass per frame, ``(T, 3)`` (MuJoCo C on the host)."""
    return Body(model, "com_trajectory").com(np.asarray(q, float))



__all__ = [
    "IK_KNEE_MIN",
    "IK_REGULARISATION",
    "LEG_COORDINATES",
    "PELVIS",
    "REQUIRED_LEG",
    "Body",
    "Motion",
    "check_finite",
    "check_positive",
    "com_trajectory",
    "contact_points",
    "frame_count",
    "model_height",
    "rot_y",
]
