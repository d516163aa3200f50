"""Feature vectors of the prior: z = (q, qd, qdd, tau, chi), heading-invariant and body-scaled.

Section 5.2 of the paper: the root translation in the ground plane and the rotation about the
vertical are taken relative to the previous frame's root frame; torques, forces, free moments
and centres of pressure are scaled by Eq. 14-17 so that the prior is character independent;
the components are standardised before PCA. Choices the paper leaves open, made here:

* **Shared coordinates.** Models differ (with or without arms, subtalar, extra joints), so the
  joint part of z uses the non-root coordinates that the test model and every database model
  share (:func:`shared_layout`); at least pelvis, hips, knees and ankles must be among them.
  The physical term always uses the test model's full coordinates.
* **Root, model independent.** The root is described by the pelvis body's pose from forward
  kinematics, not by its coordinates (whose Euler order differs between models): pelvis height;
  the vertical components of its forward and lateral axes (sine of pitch and roll) in the
  heading frame; the heading change and the horizontal displacement since the previous frame,
  in the previous heading frame (the paper's representation); linear and angular velocity and
  acceleration of the pelvis in the heading frame (central differences of the pose at the clip's
  frame rate: these are query features, not dynamics). The heading is the pelvis's forward (x)
  axis projected on the floor.
* **Contact features in the heading frame**: ``F / (g m)`` (forward, up, lateral),
  ``(cop - hip) / len`` (forward, lateral) with ``hip`` that side's hip joint centre and
  ``len`` the standing hip height, ``tau_z / (g h m)``; a foot without contact has zeros.
* **Height** ``h``: the subject's stated height, else standing hip height / 0.530 (Winter 2009,
  greater-trochanter height 0.530 H).
* The query metric (Eq. 13) uses the raw kinematic features (rad, m, s) with alpha, beta,
  gamma = 1, 0.1, 0.01 and ``w_i = 1``; PCA uses the standardised features.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax.numpy as jnp
import mujoco
import numpy as np
from jaxtyping import Array, Float

from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel
from ddid_jax.prior.knn import ALPHA, BETA, GAMMA

#: Coordinates every feature layout must contain (pelvis is always described via FK).
REQUIRED_JOINTS = (
    "hip_flexion_r", "hip_flexion_l", "knee_angle_r", "knee_angle_l", "ankle_angle_r", "ankle_angle_l",
)
#: Greater-trochanter height over stature (Winter 2009), for a height estimate when none is given.
HIP_HEIGHT_RATIO = 0.530
UP = 1
N_ROOT = 6  # root features per derivative order
N_CONTACT = 6  # per foot: F forward, up, lateral; cop forward, lateral; tau_z


class FeatureLayout(NamedTuple):
    """Joint coordinates the features use (non-root, shared by every model involved)."""

    joints: tuple[str, ...]

    @property
    def n_kin(self) -> int:
        return 3 * (N_ROOT + len(self.joints))

    @property
    def n_dyn(self) -> int:
        return len(self.joints) + 2 * N_CONTACT

    def kin_weights(self, alpha: float = ALPHA, beta: float = BETA, gamma: float = GAMMA) -> np.ndarray:
        """Eq. 13's per-feature weights (``w_i`` = 1) in the order of the kinematic features."""
        n = N_ROOT + len(self.joints)
        return np.concatenate([np.full(n, alpha), np.full(n, beta), np.full(n, gamma)])


#: The smallest scale (standard deviation) a feature may have in the prior's standardisation, by
#: physical kind, in the feature's own units. A database that varies a feature less than this
#: does not teach the prior about it: the feature is left out (standardised to 0 for the database
#: and the query alike) instead of being amplified, so that a query that moves a coordinate the
#: database holds still (the arms of a synthetic walk) cannot reach |z| of 1e5. The values are
#: about a tenth of what walking varies each kind by, well below what any real database does.
FEATURE_FLOORS: dict[str, float] = {
    "height_m": 0.005,  # pelvis height
    "sine": 0.005,  # sine of pelvis pitch / roll in the heading frame
    "heading_step_rad": 5e-4,  # heading change per frame
    "step_m": 5e-4,  # pelvis displacement per frame
    "angle_rad": 0.01,  # a rotational coordinate (0.6 degree)
    "length_m": 0.001,  # a translational coordinate
    "velocity_m_s": 0.02,
    "angular_velocity_rad_s": 0.05,
    "acceleration_m_s2": 0.2,
    "angular_acceleration_rad_s2": 0.5,
    "torque_per_bw_h": 5e-4,  # tau / (g h m): 0.6 N m for 70 kg, 1.75 m
    "force_per_bw": 0.002,  # F / (g m)
    "cop_per_leg": 0.002,  # (cop - hip) / leg length
    "free_moment_per_bw_h": 1e-4,
}
"""Scale floors of the prior's features by kind (see :func:`feature_kinds`)."""

_KIND_BY_ORDER = {
    ("rotational", 0): "angle_rad", ("rotational", 1): "angular_velocity_rad_s",
    ("rotational", 2): "angular_acceleration_rad_s2", ("translational", 0): "length_m",
    ("translational", 1): "velocity_m_s", ("translational", 2): "acceleration_m_s2",
}
_ROOT_POSE = (("pelvis_height", "height_m"), ("pelvis_pitch_sine", "sine"), ("pelvis_roll_sine", "sine"),
              ("heading_step", "heading_step_rad"), ("step_forward", "step_m"), ("step_lateral", "step_m"))
_ROOT_RATE = ("forward", "up", "lateral")
_CONTACT = (("force_forward", "force_per_bw"), ("force_up", "force_per_bw"), ("force_lateral", "force_per_bw"),
            ("cop_forward", "cop_per_leg"), ("cop_lateral", "cop_per_leg"), ("free_moment", "free_moment_per_bw_h"))


def feature_kinds(layout: FeatureLayout, joint_kinds: Sequence[str]) -> tuple[tuple[str, str], ...]:
    """``(name, kind)`` of every feature of ``z`` in order; ``joint_kinds`` ("rotational" or
    "translational") per joint of ``layout``."""
    if len(joint_kinds) != len(layout.joints):
        raise ValueError("one kind per layout joint")
    out: list[tuple[str, str]] = []
    for order, suffix in enumerate(("", "_vel", "_acc")):
        if order == 0:
            out += list(_ROOT_POSE)
        else:
            lin = "velocity_m_s" if order == 1 else "acceleration_m_s2"
            ang = "angular_velocity_rad_s" if order == 1 else "angular_acceleration_rad_s2"
            out += [(f"pelvis_{a}{suffix}", lin) for a in _ROOT_RATE]
            out += [(f"pelvis_{a}_rotation{suffix}", ang) for a in _ROOT_RATE]
        out += [(f"{j}{suffix}", _KIND_BY_ORDER[(k, order)]) for j, k in zip(layout.joints, joint_kinds)]
    out += [(f"{j}_moment", "torque_per_bw_h") for j in layout.joints]  # Eq. 14 scales every row by g h m
    for side in ("r", "l"):
        out += [(f"{name}_{side}", kind) for name, kind in _CONTACT]
    return tuple(out)


def feature_floors(layout: FeatureLayout, joint_kinds: Sequence[str]) -> np.ndarray:
    """Per-feature scale floors (:data:`FEATURE_FLOORS`) in the order of ``z``."""
    return np.array([FEATURE_FLOORS[k] for _, k in feature_kinds(layout, joint_kinds)], float)


def shared_layout(models: Sequence[BodyModel]) -> FeatureLayout:
    """The non-root coordinates (order of the first model) that every model has."""
    first = models[0]
    names = [first.coordinate_names[i] for i in first.actuated_index]
    for m in models[1:]:
        have = set(m.coordinate_names[i] for i in m.actuated_index)
        names = [n for n in names if n in have]
    missing = [n for n in REQUIRED_JOINTS if n not in names]
    if missing:
        raise InputError(
            f"models {[m.name for m in models]} share too few coordinates for the prior: "
            f"missing {missing} (need pelvis, hips, knees and ankles in every model)"
        )
    return FeatureLayout(joints=tuple(names))


class BodyScales(NamedTuple):
    """Eq. 14-17 scales of one subject: mass [kg], height [m], leg length [m], gravity [m/s^2]."""

    mass: float
    height: float
    leg_length: float
    gravity: float


def _root_body(model: BodyModel) -> int:
    b = int(model.feet[0].body_id)
    while model.body_parent[b] != 0:
        b = int(model.body_parent[b])
    return b


def _hip_bodies(model: BodyModel) -> tuple[int, int]:
    root = _root_body(model)
    out = []
    for f in model.feet:
        b = int(f.body_id)
        while model.body_parent[b] != root:
            b = int(model.body_parent[b])
        out.append(b)
    return tuple(out)


def body_scales(model: BodyModel, height_m: float | None = None) -> BodyScales:
    """Mass, height (stated or from the standing hip height), hip height above the floor."""
    data = mujoco.MjData(model.mj_model)
    data.qpos[:] = model.default_qpos()
    mujoco.mj_kinematics(model.mj_model, data)
    low = min(
        float((data.xpos[b] + data.xmat[b].reshape(3, 3) @ np.asarray(pt))[UP])
        for f in model.feet
        for b, pt in (f.heel, f.toe, *f.contact_points)
    )
    hips = _hip_bodies(model)
    leg = float(np.mean([data.xpos[b][UP] for b in hips])) - low
    if leg <= 0.2:
        raise InputError(f"model {model.name!r}: standing hip height {leg:.3f} m is implausible")
    h = float(height_m) if height_m is not None and np.isfinite(height_m) and height_m > 0 else leg / HIP_HEIGHT_RATIO
    return BodyScales(mass=float(model.mass), height=h, leg_length=leg, gravity=float(np.linalg.norm(model.gravity)))


class FrameGeometry(NamedTuple):
    """Per-frame quantities the feature map and the solver need (leading axis = frames)."""

    heading: Float[Array, "T 2"]  # (cos psi, sin psi)
    hip: Float[Array, "T 2 3"]  # hip joint centres, feet (r, l)


def heading_rotation(heading: Float[Array, "... 2"]) -> Float[Array, "... 3 3"]:
    """``R_y(psi)``: heading frame -> ground frame (columns forward, up, lateral)."""
    c, s = heading[..., 0], heading[..., 1]
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack(
        [jnp.stack([c, z, s], -1), jnp.stack([z, o, z], -1), jnp.stack([-s, z, c], -1)], -2
    )


def _heading_rotation_host(heading: np.ndarray) -> np.ndarray:
    """:func:`heading_rotation` in numpy (host code: no program per clip length)."""
    c, s = heading[..., 0], heading[..., 1]
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rotation_rate(r: np.ndarray, dt: float) -> np.ndarray:
    """World angular velocity from a rotation-matrix sequence, central differences (T, 3)."""
    nxt = np.concatenate([r[1:], r[-1:]])
    prv = np.concatenate([r[:1], r[:-1]])
    span = np.full(r.shape[0], 2 * dt)
    span[0] = span[-1] = dt
    rel = np.einsum("tij,tkj->tik", nxt, prv)  # R_next R_prev^T
    ang = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))
    axis = np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], -1)
    s = np.sin(ang)
    factor = np.where(s > 1e-9, ang / (2 * np.where(s > 1e-9, s, 1.0)), 0.5)
    return axis * factor[:, None] / span[:, None]


def root_and_hips(model: BodyModel, q: np.ndarray):
    """Root body position and orientation and both hip centres per frame (MuJoCo C on the host)."""
    qpos = model.cmap.host_qpos(q)
    root = _root_body(model)
    hips = _hip_bodies(model)
    data = mujoco.MjData(model.mj_model)
    p = np.empty((len(q), 3))
    r = np.empty((len(q), 3, 3))
    hip = np.empty((len(q), 2, 3))
    for t in range(len(q)):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model.mj_model, data)
        p[t] = data.xpos[root]
        r[t] = data.xmat[root].reshape(3, 3)
        hip[t] = data.xpos[list(hips)]
    return p, r, hip


class TrialFeatures(NamedTuple):
    """Features of one trial: ``root (T, 3, 6)`` root features per derivative order,
    ``geometry`` (heading, hips), and the model's coordinate names for the joint columns."""

    root: np.ndarray
    geometry: FrameGeometry
    coordinate_names: tuple[str, ...]
    scales: BodyScales


def trial_features(
    model: BodyModel, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, fps: float, scales: BodyScales
) -> TrialFeatures:
    """Heading-invariant root features and frame geometry of a clip (host arrays)."""
    p, r, hip = root_and_hips(model, np.asarray(q))
    dt = 1.0 / fps
    pd = np.gradient(p, dt, axis=0)
    pdd = np.gradient(pd, dt, axis=0)
    w = _rotation_rate(r, dt)
    wd = np.gradient(w, dt, axis=0)
    fwd = r[:, :, 0]
    psi = np.arctan2(-fwd[:, 2], fwd[:, 0])
    heading = np.stack([np.cos(psi), np.sin(psi)], -1)
    rot = _heading_rotation_host(heading)  # (T, 3, 3) heading -> ground
    local = np.einsum("tji,tjk->tik", rot, r)  # R_h^T R
    dpsi = np.diff(psi, prepend=psi[0] - (w[0, UP] * dt))
    dpsi = (dpsi + np.pi) % (2 * np.pi) - np.pi
    prev_rot = np.concatenate([rot[:1], rot[:-1]])
    disp = np.diff(p, axis=0, prepend=(p[0] - pd[0] * dt)[None])
    disp_h = np.einsum("tji,tj->ti", prev_rot, disp)
    pose = np.stack([p[:, UP], local[:, UP, 0], local[:, UP, 2], dpsi, disp_h[:, 0], disp_h[:, 2]], -1)
    to_h = lambda x: np.einsum("tji,tj->ti", rot, x)  # noqa: E731
    vel = np.concatenate([to_h(pd), to_h(w)], -1)
    acc = np.concatenate([to_h(pdd), to_h(wd)], -1)
    root = np.stack([pose, vel, acc], 1)
    return TrialFeatures(
        root=root,
        geometry=FrameGeometry(heading=heading, hip=hip),
        coordinate_names=tuple(model.coordinate_names),
        scales=scales,
    )


def kinematic_features(
    tf: TrialFeatures, layout: FeatureLayout, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
) -> np.ndarray:
    """``(T, n_kin)``: [root pose, joint q | root vel, joint qd | root acc, joint qdd]."""
    idx = [tf.coordinate_names.index(n) for n in layout.joints]
    parts = []
    for order, x in enumerate((q, qd, qdd)):
        parts += [tf.root[:, order], np.asarray(x)[:, idx]]
    return np.concatenate(parts, -1)


def contact_features(
    chi: Float[Array, "2 6"],
    heading: Float[Array, " 2"],
    hip: Float[Array, "2 3"],
    scales: BodyScales,
) -> Float[Array, " 12"]:
    """Eq. 15-17 features of both feet in the heading frame (pure JAX, one frame)."""
    rot = heading_rotation(heading)
    force = chi[:, 0:3] @ rot / (scales.gravity * scales.mass)  # (2, 3) heading components
    cop3 = jnp.stack([chi[:, 3], hip[:, UP], chi[:, 4]], -1)
    rel = (cop3 - hip) @ rot / scales.leg_length
    loaded = (jnp.abs(chi[:, 1]) > 0).astype(chi.dtype)
    tz = chi[:, 5] / (scales.gravity * scales.height * scales.mass)
    feats = jnp.concatenate([force, rel[:, [0, 2]] * loaded[:, None], tz[:, None]], -1)
    return feats.reshape(-1)


def torque_features(tau: Float[Array, " k"], scales: BodyScales) -> Float[Array, " k"]:
    """Eq. 14: ``tau / (g h m)``."""
    return tau / (scales.gravity * scales.height * scales.mass)


__all__ = [
    "BodyScales", "FEATURE_FLOORS", "FeatureLayout", "feature_floors", "feature_kinds", "FrameGeometry", "HIP_HEIGHT_RATIO", "REQUIRED_JOINTS",
    "TrialFeatures", "body_scales", "contact_features", "heading_rotation", "kinematic_features",
    "shared_layout", "torque_features", "trial_features",
]
