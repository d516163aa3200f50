"""Rigid-body dynamics of a :class:`~ddid_jax.model.build.BodyModel`: pure JAX, MJX underneath.

Everything here is a function of one frame; ``jax.vmap`` it over frames. The model-level
functions (:func:`inverse_dynamics`, :func:`mass_matrix`, :func:`bias_force`, ...) are
``equinox.filter_jit``-ed (:func:`inverse_dynamics` by :func:`ddid_jax.aot.cached_jit`, whose
traced program a new process loads from disk), so a notebook call on arrays runs one compiled
program (the model's topology is its static part: every subject of one base model shares it),
not op by op; inside a caller's own ``jit`` or ``vmap`` they inline. The MuJoCo-level functions are plain (jit at the outermost
call, as :func:`inverse_dynamics_sequence` does). Two levels are exposed:

* the **MuJoCo level** (``qpos``, ``qvel``, ``qacc``, ``qfrc_*``) — what MJX computes, tested
  against MuJoCo's C functions (``mj_fullM``, ``qfrc_bias``, ``mj_jac``, ``mj_inverse``);
* the **coordinate level** (``q``, ``qd``, ``qdd`` of the model's independent coordinates,
  OpenSim's generalized coordinates), obtained through the model's coordinate map
  (``qpos = f(q)``): ``M_q = J^T M J``, ``bias_q = J^T (M Jdot qd + bias)``, and generalized forces
  projected with ``J^T``.

The equation of motion is the paper's Eq. 3,

    M(q) qdd + C(q, qd) + G(q) = tau + J_F^T F + J_tz^T tau_z,

where the contact wrench of each foot is the ground reaction force ``F`` applied at the centre
of pressure ``cop`` (a point on the floor, world frame) on the foot body, plus the free moment
``tau_z`` about the vertical axis. The first rows (the root coordinates, unactuated) give the
6 residuals that a dynamically consistent motion makes zero.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float
from mujoco import mjx


from ddid_jax.aot import cached_jit
from ddid_jax.model.build import BodyModel


class FootWrench(NamedTuple):
    """Contact wrench of both feet, in the world (ground) frame; feet ordered ("r", "l").

    force: (2, 3) force the ground applies on the foot [N]; cop: (2, 3) centre of pressure on
    the floor [m]; free_moment: (2,) moment about the vertical axis at the COP [N m].
    """

    force: Float[Array, "2 3"]
    cop: Float[Array, "2 3"]
    free_moment: Float[Array, " 2"]


class InverseDynamicsResult(NamedTuple):
    """Generalized forces of one frame on the model's coordinates.

    ``generalized`` holds every coordinate (root rows = residuals of Eq. 3);
    ``root_residual`` = the 6 root rows; ``joint_torques`` = the actuated rows, in the order of
    ``BodyModel.actuated_index``.
    """

    generalized: Float[Array, " nc"]
    root_residual: Float[Array, " nr"]
    joint_torques: Float[Array, " na"]


# ------------------------------------------------------------------------------------------------
# MuJoCo level
# ------------------------------------------------------------------------------------------------
def position_stage(m: mjx.Model, qpos: Float[Array, " nq"]) -> mjx.Data:
    """Kinematics + composite-body quantities for ``qpos`` (MJX ``kinematics``, ``com_pos``)."""
    d = mjx.make_data(m).replace(qpos=qpos)
    d = mjx.kinematics(m, d)
    d = mjx.com_pos(m, d)
    return d


def mass_matrix_mj(m: mjx.Model, qpos: Float[Array, " nq"]) -> Float[Array, "nv nv"]:
    """Joint-space inertia matrix ``M`` (MuJoCo's ``mj_fullM``)."""
    d = position_stage(m, qpos)
    d = mjx.crb(m, d)
    return mjx.full_m(m, d)


def bias_force_mj(
    m: mjx.Model, qpos: Float[Array, " nq"], qvel: Float[Array, " nv"]
) -> Float[Array, " nv"]:
    """Coriolis, centrifugal and gravitational forces ``C + G`` (MuJoCo's ``qfrc_bias``)."""
    d = position_stage(m, qpos).replace(qvel=qvel)
    d = mjx.com_vel(m, d)
    d = mjx.rne(m, d, flg_acc=False)
    return d.qfrc_bias


def inverse_stage(
    m: mjx.Model,
    qpos: Float[Array, " nq"],
    qvel: Float[Array, " nv"],
    qacc: Float[Array, " nv"],
) -> mjx.Data:
    """:func:`position_stage`, then velocities and RNE with accelerations: ``d.qfrc_bias`` is
    ``M qacc + C + G``, and ``d`` still serves the point Jacobians of that frame."""
    d = position_stage(m, qpos).replace(qvel=qvel, qacc=qacc)
    d = mjx.com_vel(m, d)
    return mjx.rne(m, d, flg_acc=True)


def inverse_mj(
    m: mjx.Model,
    qpos: Float[Array, " nq"],
    qvel: Float[Array, " nv"],
    qacc: Float[Array, " nv"],
) -> Float[Array, " nv"]:
    """``M qacc + C + G`` by recursive Newton-Euler (MuJoCo's ``mj_inverse`` without contacts)."""
    return inverse_stage(m, qpos, qvel, qacc).qfrc_bias


def point_jacobian_mj(
    m: mjx.Model, d: mjx.Data, point: Float[Array, " 3"], body_id: int
) -> tuple[Float[Array, "nv 3"], Float[Array, "nv 3"]]:
    """Translational and rotational Jacobians of a world point attached to a body (``mj_jac``).

    ``d`` must have been through :func:`position_stage`. Returned as (nv, 3), MJX's layout.
    """
    return mjx.jac(m, d, point, body_id)


def dof_masks(m: mjx.Model, bodies) -> np.ndarray:
    """(P, nv) bool: which dofs move each of ``bodies`` (the body's own and its ancestors'),
    from the model's topology on the host (what ``mjx.jac`` builds per call with a tree scan)."""
    parent = np.asarray(m.body_parentid)
    dof_body = np.asarray(m.dof_bodyid)
    out = np.zeros((len(bodies), int(m.nv)), bool)
    for k, b in enumerate(bodies):
        chain = set()
        b = int(b)
        while True:
            chain.add(b)
            if b == 0:
                break
            b = int(parent[b])
        out[k] = np.isin(dof_body, sorted(chain))
    return out


def point_jacobians(
    m: mjx.Model, d: mjx.Data, points: Float[Array, "P 3"], bodies
) -> tuple[Float[Array, "P nv 3"], Float[Array, "P nv 3"]]:
    """Translational and rotational Jacobians (``mjx.jac``, MJX's (nv, 3) layout) of world points
    fixed to ``bodies`` ((P,) int body ids, possibly traced), all at once; ``d`` has been through
    :func:`position_stage`."""
    bodies = jnp.asarray(bodies, int)
    mask = jnp.asarray(dof_masks(m, range(int(m.nbody))), d.cdof.dtype)[bodies][..., None]  # (P, nv, 1)
    offset = points - d.subtree_com[jnp.asarray(np.asarray(m.body_rootid))[bodies]]  # (P, 3)
    ang, lin = d.cdof[None, :, :3], d.cdof[None, :, 3:]
    jacp = (lin + jnp.cross(ang, offset[:, None, :])) * mask
    return jacp, jnp.broadcast_to(ang, jacp.shape) * mask


def contact_qfrc_mj(model: BodyModel, d: mjx.Data, wrench: FootWrench) -> Float[Array, " nv"]:
    """Generalized force on MuJoCo dofs of both feet's wrenches: ``sum J_F^T F + J_tz^T tau_z``."""
    up = jnp.zeros(3).at[model.up_axis].set(1.0)
    total = jnp.zeros(model.nv)
    for k, foot in enumerate(model.feet):
        jacp, jacr = mjx.jac(model.mjx_model, d, wrench.cop[k], foot.body_id)
        total = total + jacp @ wrench.force[k] + jacr @ (up * wrench.free_moment[k])
    return total


# ------------------------------------------------------------------------------------------------
# Coordinate level
# ------------------------------------------------------------------------------------------------
@eqx.filter_jit
def mass_matrix(model: BodyModel, q: Float[Array, " nc"]) -> Float[Array, "nc nc"]:
    """Inertia matrix on the model's coordinates, ``J^T M J`` (the ``M`` of Eq. 3).

    Args:
        model: the body (its runtime masses, inertias and gravity).
        q: (nc,) coordinates in ``model.coordinate_names`` order, rad or m.

    Returns:
        (nc, nc) kg m^2 / kg m / kg, by the coordinates' kinds.
    """
    qpos = model.cmap.qpos(q)
    jac = model.cmap.jacobian(q)
    return jac.T @ mass_matrix_mj(model.mjx_model, qpos) @ jac


@eqx.filter_jit
def bias_force(
    model: BodyModel, q: Float[Array, " nc"], qd: Float[Array, " nc"]
) -> Float[Array, " nc"]:
    """``C(q, qd) + G(q)`` on the model's coordinates (includes the ``M Jdot qd`` term), Eq. 3.

    Args:
        model: the body (its runtime masses, inertias and gravity).
        q: (nc,) coordinates in ``model.coordinate_names`` order, rad or m.
        qd: (nc,) their rates, rad/s or m/s.

    Returns:
        (nc,) N m (rotational coordinates) or N (translational ones).
    """
    return generalized_force(model, q, qd, jnp.zeros_like(q))


@eqx.filter_jit
def generalized_force(
    model: BodyModel,
    q: Float[Array, " nc"],
    qd: Float[Array, " nc"],
    qdd: Float[Array, " nc"],
) -> Float[Array, " nc"]:
    """``M(q) qdd + C(q, qd) + G(q)`` on the model's coordinates, no external force."""
    qpos, qvel, qacc = model.cmap.lift(q, qd, qdd)
    return model.cmap.project(q, inverse_mj(model.mjx_model, qpos, qvel, qacc))


@eqx.filter_jit
def wrench_jacobian(
    model: BodyModel, q: Float[Array, " nc"], foot: int, cop: Float[Array, " 3"]
) -> Float[Array, "nc 4"]:
    """Generalized-force Jacobian of one foot's wrench, columns (F_x, F_y, F_z, tau_vertical).

    ``tau_q = wrench_jacobian(...) @ [F, tau_z]`` for a force applied at the world point ``cop``
    on the foot body plus a free moment about the vertical axis (the ``J_F^T``, ``J_tz^T`` of
    Eq. 3).

    Args:
        model: the body (its runtime masses, inertias and gravity).
        q: (nc,) coordinates in ``model.coordinate_names`` order, rad or m.
        foot: 0 (right) or 1 (left), the index into ``model.feet``.
        cop: (3,) the world point the force acts at (the centre of pressure), m.

    Returns:
        (nc, 4): generalized force per N of force (m or 1) and per N m of free moment (1 or 0).
    """
    qpos = model.cmap.qpos(q)
    d = position_stage(model.mjx_model, qpos)
    jacp, jacr = mjx.jac(model.mjx_model, d, cop, model.feet[foot].body_id)
    up = jnp.zeros(3).at[model.up_axis].set(1.0)
    cols = jnp.concatenate([jacp, (jacr @ up)[:, None]], axis=1)  # (nv, 4)
    return jax.vmap(lambda c: model.cmap.project(q, c), in_axes=1, out_axes=1)(cols)


@eqx.filter_jit
def foot_jacobians(
    model: BodyModel, q: Float[Array, " nc"]
) -> tuple[Float[Array, "2 3"], Float[Array, "2 nc 6"]]:
    """Each foot body's origin and the generalized-force map of a wrench applied there.

    ``tau_q = J[k] @ concat(F, M)`` for a force ``F`` at the origin ``o[k]`` of foot ``k``'s body
    plus a moment ``M`` (world frame). A force at a point ``p`` is ``(F, (p - o) x F)``; the
    solver uses this to make the contact's generalized force bilinear in (COP, force) with no
    dynamics call inside its iterations.
    """
    return _foot_maps(model, q, position_stage(model.mjx_model, model.cmap.qpos(q)))


def _foot_maps(model: BodyModel, q: Float[Array, " nc"], d: mjx.Data) -> tuple[Array, Array]:
    """Each foot body's origin (2, 3) and the coordinate-level map of a wrench applied there
    (2, nc, 6), from data ``d`` that has been through :func:`position_stage`."""
    origins, jacs = [], []
    for foot in model.feet:
        o = d.xpos[foot.body_id]
        jacp, jacr = mjx.jac(model.mjx_model, d, o, foot.body_id)
        cols = jnp.concatenate([jacp, jacr], axis=1)  # (nv, 6)
        jacs.append(jax.vmap(lambda c: model.cmap.project(q, c), in_axes=1, out_axes=1)(cols))
        origins.append(o)
    return jnp.stack(origins), jnp.stack(jacs)


class FrameDynamics(NamedTuple):
    """What a solver needs of one frame's dynamics, from one kinematics pass (:func:`frame_dynamics`).

    ``generalized`` (nc,) ``M qdd + C + G`` with no contact; ``origin`` (2, 3) each foot body's
    origin and ``jac`` (2, nc, 6) the generalized force of a wrench (force, moment) applied there
    (as :func:`foot_jacobians`); ``points`` (2, M, 3) each foot's contact points in the world
    (``BodyModel.feet[k].contact_points``); ``xpos`` (nbody, 3) and ``xmat`` (nbody, 3, 3) every
    body's world position and orientation.
    """

    generalized: Float[Array, " nc"]
    origin: Float[Array, "2 3"]
    jac: Float[Array, "2 nc 6"]
    points: Float[Array, "2 M 3"]
    xpos: Float[Array, "nbody 3"]
    xmat: Float[Array, "nbody 3 3"]


@eqx.filter_jit
def frame_dynamics(
    model: BodyModel, q: Float[Array, " nc"], qd: Float[Array, " nc"], qdd: Float[Array, " nc"]
) -> FrameDynamics:
    """:func:`generalized_force`, :func:`foot_jacobians` and the feet's contact points of one
    frame from a single kinematics pass (what the data-driven solver precomputes per frame and
    the motion editor evaluates inside its residual). Both feet need the same number of points."""
    qpos, qvel, qacc = model.cmap.lift(q, qd, qdd)
    d = inverse_stage(model.mjx_model, qpos, qvel, qacc)
    gen = model.cmap.project(q, d.qfrc_bias)
    origin, jac = _foot_maps(model, q, d)
    points = [jnp.stack([d.xpos[b] + d.xmat[b] @ jnp.asarray(p) for b, p in foot.contact_points]) for foot in model.feet]
    return FrameDynamics(generalized=gen, origin=origin, jac=jac, points=jnp.stack(points), xpos=d.xpos, xmat=d.xmat)


@eqx.filter_jit
def contact_generalized_force(
    model: BodyModel, q: Float[Array, " nc"], wrench: FootWrench
) -> Float[Array, " nc"]:
    """``J_F^T F + J_tz^T tau_z`` of both feet on the model's coordinates (Eq. 3's contact term).

    Args:
        model: the body (its runtime masses, inertias and gravity).
        q: (nc,) coordinates in ``model.coordinate_names`` order, rad or m.
        wrench: both feet's force (2, 3) N, centre of pressure (2, 3) m and free moment (2,)
            N m, world frame (:class:`FootWrench`).

    Returns:
        (nc,) N m or N.
    """
    qpos = model.cmap.qpos(q)
    d = position_stage(model.mjx_model, qpos)
    return model.cmap.project(q, contact_qfrc_mj(model, d, wrench))


@cached_jit
def inverse_dynamics(
    model: BodyModel,
    q: Float[Array, " nc"],
    qd: Float[Array, " nc"],
    qdd: Float[Array, " nc"],
    wrench: FootWrench | None = None,
) -> InverseDynamicsResult:
    """Inverse dynamics of one frame (Eq. 3 solved for the generalized forces).

    ``M qdd + C + G - J_F^T F - J_tz^T tau_z`` on every coordinate: the actuated rows are the
    joint torques ``tau``, the root rows the residual forces/moments that a consistent motion
    would make zero.

    Args:
        model: the body (its runtime masses, inertias and gravity).
        q: (nc,) coordinates in ``model.coordinate_names`` order, rad or m.
        qd: (nc,) their rates, rad/s or m/s.
        qdd: (nc,) their accelerations, rad/s^2 or m/s^2.
        wrench: both feet's contact (:class:`FootWrench`: force (2, 3) N, centre of pressure
            (2, 3) m, free moment (2,) N m, world frame), or None (no contact).

    Returns:
        :class:`InverseDynamicsResult`: ``generalized`` (nc,), ``root_residual`` (6,) and
        ``joint_torques`` (na,), N m (rotational coordinates) or N (translational ones).

    Example:
        ``dynamics.inverse_dynamics(model, q, jnp.zeros_like(q), jnp.zeros_like(q))`` gives the
        wrench that holds the body still in pose ``q`` at its root rows.
    """
    qpos, qvel, qacc = model.cmap.lift(q, qd, qdd)
    d = inverse_stage(model.mjx_model, qpos, qvel, qacc)
    qfrc = d.qfrc_bias
    if wrench is not None:
        qfrc = qfrc - contact_qfrc_mj(model, d, wrench)
    tau = model.cmap.project(q, qfrc)
    return InverseDynamicsResult(
        generalized=tau,
        root_residual=tau[jnp.asarray(model.root_index, dtype=int)],
        joint_torques=tau[jnp.asarray(model.actuated_index, dtype=int)],
    )


@eqx.filter_jit
def inverse_dynamics_sequence(
    model: BodyModel,
    q: Float[Array, "T nc"],
    qd: Float[Array, "T nc"],
    qdd: Float[Array, "T nc"],
    wrench: FootWrench | None = None,
) -> InverseDynamicsResult:
    """:func:`inverse_dynamics` vmapped over frames and jitted (the entry point for a clip).

    Args:
        model: the body (its runtime masses, inertias and gravity).
        q: (T, nc) coordinates per frame, rad or m.
        qd: (T, nc) their rates, rad/s or m/s.
        qdd: (T, nc) their accelerations, rad/s^2 or m/s^2.
        wrench: the contact per frame (a :class:`FootWrench` with a leading T axis: force
            (T, 2, 3) N, COP (T, 2, 3) m, free moment (T, 2) N m), or None (no contact).

    Returns:
        :class:`InverseDynamicsResult` with a leading T axis.
    """
    if wrench is None:
        return jax.vmap(lambda a, b, c: inverse_dynamics(model, a, b, c))(q, qd, qdd)
    return jax.vmap(lambda a, b, c, w: inverse_dynamics(model, a, b, c, w))(q, qd, qdd, wrench)


@eqx.filter_jit
def body_points(
    model: BodyModel, q: Float[Array, " nc"], points: tuple[tuple[int, tuple[float, float, float]], ...]
) -> Float[Array, "n 3"]:
    """World positions of points given as (MuJoCo body id, position in that body's frame)."""
    d = position_stage(model.mjx_model, model.cmap.qpos(q))
    out = []
    for bid, p in points:
        out.append(d.xpos[bid] + d.xmat[bid] @ jnp.asarray(p))
    return jnp.stack(out)


@eqx.filter_jit
def foot_segments(model: BodyModel, q: Float[Array, " nc"]) -> Float[Array, "2 2 3"]:
    """Heel and toe points of each foot in the world frame: [foot (r, l), (heel, toe), xyz].

    Args:
        model: the body (its runtime masses, inertias and gravity).
        q: (nc,) coordinates in ``model.coordinate_names`` order, rad or m.

    Returns:
        (2, 2, 3) m.
    """
    pts = []
    for f in model.feet:
        pts.extend([f.heel, f.toe])
    return body_points(model, q, tuple(pts)).reshape(2, 2, 3)


@eqx.filter_jit
def center_of_mass(model: BodyModel, q: Float[Array, " nc"]) -> Float[Array, " 3"]:
    """Whole-body centre of mass in the world frame."""
    d = position_stage(model.mjx_model, model.cmap.qpos(q))
    return _com(model, d)


def _com(model: BodyModel, d: mjx.Data) -> Float[Array, " 3"]:
    mass = model.mjx_model.body_mass
    return (mass[:, None] * d.xipos).sum(0) / mass.sum()


__all__ = [
    "FootWrench",
    "FrameDynamics",
    "InverseDynamicsResult",
    "bias_force",
    "bias_force_mj",
    "body_points",
    "center_of_mass",
    "contact_generalized_force",
    "contact_qfrc_mj",
    "dof_masks",
    "foot_jacobians",
    "foot_segments",
    "frame_dynamics",
    "generalized_force",
    "inverse_dynamics",
    "inverse_dynamics_sequence",
    "inverse_mj",
    "inverse_stage",
    "mass_matrix",
    "mass_matrix_mj",
    "point_jacobian_mj",
    "point_jacobians",
    "position_stage",
    "wrench_jacobian",
]
