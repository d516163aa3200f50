"""Physical validity of a motion with its contact, from the host dynamics alone.

Independent of how the motion was made: inverse dynamics on MuJoCo's C engine with the contact
applied at its centres of pressure gives the root rows of Eq. 3 (zero for a physically valid
motion); each loaded foot's net force must lie in its friction cone and its COP on the convex
hull of the foot's contact points; forces only on feet of the stance schedule
(:func:`physical_validity`, :func:`is_valid`). :func:`required_wrench` is what a motion asks of
the ground: the total external force and moment that the root rows need.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np
from jaxtyping import Float

from ddid_jax.contact import distance_outside_polygon
from ddid_jax.dynamics import host
from ddid_jax.dynamics.wrench import chi_to_wrench
from ddid_jax.evaluation.metrics import root_force_rows
from ddid_jax.model.build import BodyModel
from ddid_jax.synth.body import model_height

VALID_ROOT_FORCE_PCT_BW = 0.1
"""A motion is physically valid when its root force residual stays below this (% body weight) in
every frame, its root moment below :data:`VALID_ROOT_MOMENT_PCT_BWH` (% weight x height), every
loaded foot's force inside the friction cone and every COP within :data:`VALID_COP_OUTSIDE_M` of
the support polygon (:func:`is_valid`)."""
VALID_ROOT_MOMENT_PCT_BWH = 0.05
VALID_COP_OUTSIDE_M = 1e-3
VALID_MU = 0.8


class Validity(NamedTuple):
    """How physically valid a motion with its contact is (:func:`physical_validity`)."""

    root_force_max_pct_bw: float  # largest root force residual of Eq. 3 over the frames, % BW
    root_moment_max_pct_bwh: float  # largest root moment residual, % of body weight x height
    friction_ratio_max: float  # largest |F_horizontal| / F_vertical of a loaded foot
    cop_outside_max_m: float  # farthest a loaded foot's COP lies outside its support polygon
    unscheduled_force_max_n: float  # largest force on a foot outside its stance schedule


def is_valid(v: Validity) -> bool:
    """Whether :func:`physical_validity`'s numbers meet the thresholds above."""
    return (
        v.root_force_max_pct_bw < VALID_ROOT_FORCE_PCT_BW and v.root_moment_max_pct_bwh < VALID_ROOT_MOMENT_PCT_BWH
        and v.friction_ratio_max <= VALID_MU + 1e-6 and v.cop_outside_max_m < VALID_COP_OUTSIDE_M
        and v.unscheduled_force_max_n == 0.0
    )


def physical_validity(
    model: BodyModel, q, qd, qdd, chi, schedule, cop_height=(0.0, 0.0), load_n: float = 20.0
) -> Validity:
    """Physical validity of ``(q, qd, qdd)`` with contact ``chi``, from the host dynamics alone.

    Independent of how the motion was made: inverse dynamics on MuJoCo's C engine with the
    contact applied at its COPs (root rows of Eq. 3), the friction-cone ratio of each loaded
    foot's net force (the net of forces inside a cone is inside it), and the COP's distance
    outside the convex hull of the foot's contact points projected on the floor.
    """
    q, qd, qdd, chi = (np.asarray(a, float) for a in (q, qd, qdd, chi))
    schedule = np.asarray(schedule, bool)
    w = chi_to_wrench(chi, np.asarray(cop_height, float), xp=np)
    gen = host.generalized_forces(model, q, qd, qdd, w.force, w.cop, w.free_moment)
    root = gen[:, list(model.root_index)]
    force = np.isin(np.arange(root.shape[1]), root_force_rows(model))
    bw = model.mass * float(np.linalg.norm(model.gravity))
    height = model_height(model)
    loaded = chi[..., 1] > load_n
    tangential = np.hypot(chi[..., 0], chi[..., 2])
    ratio = float((tangential[loaded] / chi[..., 1][loaded]).max()) if loaded.any() else 0.0
    pts = host.foot_frames(model, q, qd, qdd).points[..., [0, 2]]  # (T, 2, M, 2)
    outside = max((distance_outside_polygon(chi[t, k, [3, 4]], pts[t, k]) for t, k in zip(*np.nonzero(loaded))), default=0.0)
    off = np.abs(chi[..., [0, 1, 2, 5]])[~schedule]
    return Validity(
        root_force_max_pct_bw=float(100 * np.linalg.norm(root[:, force], axis=1).max() / bw),
        root_moment_max_pct_bwh=float(100 * np.linalg.norm(root[:, ~force], axis=1).max() / (bw * height)),
        friction_ratio_max=ratio,
        cop_outside_max_m=float(outside),
        unscheduled_force_max_n=float(off.max()) if off.size else 0.0,
    )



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



__all__ = [
    "VALID_COP_OUTSIDE_M",
    "VALID_MU",
    "VALID_ROOT_FORCE_PCT_BW",
    "VALID_ROOT_MOMENT_PCT_BWH",
    "RequiredWrench",
    "Validity",
    "is_valid",
    "physical_validity",
    "required_wrench",
]
