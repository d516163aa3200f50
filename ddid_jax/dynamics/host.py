"""Per-frame rigid-body quantities of a trial on the host: MuJoCo's C engine, no XLA compile.

The preprocessing stages evaluate the same few quantities on every frame of every trial, for
fixed kinematics: ``M qdd + C + G`` (RNE), the point Jacobians of the feet, heel and toe points,
and, for Eq. 4, the *inertial-parameter regressor* of the root rows. MJX computes them too, but
a jitted MJX pass costs 1-2 minutes of XLA compilation per model on CPU, and Eq. 4 /
Eq. 5 solved through MJX recompile per model, per clip length and per solver; here MuJoCo's C
functions (``mj_kinematics``, ``mj_comPos``, ``mj_comVel``, ``mj_rne``, ``mj_jac``) run frame by
frame, and the coordinate map ``qpos = f(q)`` (OpenSim coordinates to MuJoCo dofs, exact
polynomials) is evaluated in numpy (:meth:`~ddid_jax.model.build.CoordinateMap.host_lift`):
nothing here compiles or loads an XLA program.

The physical parameters (gravity, segment masses, centres of mass, inertias) are the model
pytree's: :attr:`~ddid_jax.model.build.BodyModel.mj_model` is a C model carrying them, so an
edited model (:meth:`~ddid_jax.model.build.BodyModel.with_added_mass`, ``with_gravity``,
:func:`ddid_jax.preprocess.bsp.with_segments`) is the same model here as in MJX.

Inertial regressor
------------------
For fixed ``(q, qd, qdd)`` the generalized forces ``M qdd + C + G`` are linear in each body's
ten inertial parameters ``pi_j = (m, m c, J_o)``: mass, first moment ``m c`` (body frame) and the
inertia about the body origin in body axes ``(xx, yy, zz, xy, xz, yz)``. MuJoCo's ``mj_rne``
is linear in ``d.cinert`` (the body inertias about the tree's centre of mass, world axes, as
``mju_inertCom`` writes them), so its columns are ``mj_rne`` with one unit ``cinert`` entry,
and ``cinert_j`` is linear in ``pi_j`` (rotation by ``xmat`` and the parallel-axis shift to the
reference point, :func:`_cinert_of_pi`). :func:`inertial_regressor` returns
``Y[t, row, j, e] = d generalized[row] / d pi_j[e]``; then
``generalized(pi) = generalized(pi0) + Y (pi - pi0)`` exactly, for any ``pi``.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np
from jaxtyping import Float

from ddid_jax.model.build import BodyModel

# ------------------------------------------------------------------------------------------------
# Coordinates -> MuJoCo state
# ------------------------------------------------------------------------------------------------


class Lifted(NamedTuple):
    """MuJoCo state per frame and the coordinate map's Jacobian ``J = d qpos / d q``."""

    qpos: Float[np.ndarray, "T nv"]
    qvel: Float[np.ndarray, "T nv"]
    qacc: Float[np.ndarray, "T nv"]
    jac: Float[np.ndarray, "T nv nc"]


def lift(model: BodyModel, q, qd, qdd) -> Lifted:
    """``(qpos, qvel, qacc)`` and ``J`` for every frame (numpy: :meth:`CoordinateMap.host_lift`)."""
    return Lifted(*model.cmap.host_lift(q, qd, qdd))


# ------------------------------------------------------------------------------------------------
# The C model carrying the MJX-side segment parameters
# ------------------------------------------------------------------------------------------------
def c_model(model: BodyModel) -> mujoco.MjModel:
    """MuJoCo's C model of ``model`` carrying its runtime parameters (:attr:`BodyModel.mj_model`)."""
    return model.mj_model


def _set_state(m, d, qpos, qvel, qacc):
    d.qpos[:] = qpos
    d.qvel[:] = qvel
    d.qacc[:] = qacc
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_comVel(m, d)


# ------------------------------------------------------------------------------------------------
# Per-frame quantities
# ------------------------------------------------------------------------------------------------
def _host_state(model: BodyModel, q, qd, qdd, lifted: Lifted | None):
    """The lifted states, a C model carrying the segment parameters and its data."""
    lifted = lift(model, q, qd, qdd) if lifted is None else lifted
    m = c_model(model)
    if m.nq != lifted.jac.shape[1] or m.nv != lifted.jac.shape[1]:
        raise ValueError(f"model {model.name!r}: host dynamics need nq == nv (no ball/free joints)")
    return lifted, m, mujoco.MjData(m)


class FrameDynamics(NamedTuple):
    """Per frame, on the model's coordinates (``J^T`` applied): see :func:`frame_dynamics`."""

    bias: Float[np.ndarray, "T nc"]  # M qdd + C + G
    jac_force: Float[np.ndarray, "T 2 nc 3"]  # translational Jacobian at the given foot points
    jac_rot: Float[np.ndarray, "T 2 nc 3"]  # rotational Jacobian of the foot bodies
    feet: Float[np.ndarray, "T 2 2 3"]  # heel and toe points, world frame


def frame_dynamics(
    model: BodyModel, q, qd, qdd, points: Float[np.ndarray, "T 2 3"] | None = None, lifted: Lifted | None = None
) -> FrameDynamics:
    """RNE, foot Jacobians at ``points`` (world, per foot; default the feet's body origins), feet.

    The generalized force of a force ``F`` at ``points[t, k]`` on foot ``k`` plus a moment ``M``
    is ``jac_force[t, k] @ F + jac_rot[t, k] @ M`` (as :class:`~ddid_jax.preprocess.reconcile.FrameProblem`).
    """
    lifted, m, d = _host_state(model, q, qd, qdd, lifted)
    T, nv, nc = lifted.jac.shape
    bias = np.empty((T, nv))
    jf = np.empty((T, 2, 3, nv))
    jr = np.empty((T, 2, 3, nv))
    feet = np.empty((T, 2, 2, 3))
    res = np.empty(nv)
    for t in range(T):
        _set_state(m, d, lifted.qpos[t], lifted.qvel[t], lifted.qacc[t])
        mujoco.mj_rne(m, d, 1, res)
        bias[t] = res
        for k, foot in enumerate(model.feet):
            pt = d.xpos[foot.body_id] if points is None else points[t, k]
            mujoco.mj_jac(m, d, jf[t, k], jr[t, k], np.asarray(pt, np.float64), foot.body_id)
            for i, (b, p) in enumerate((foot.heel, foot.toe)):
                feet[t, k, i] = d.xpos[b] + d.xmat[b].reshape(3, 3) @ np.asarray(p)
    J = lifted.jac
    return FrameDynamics(
        bias=np.einsum("tvc,tv->tc", J, bias),
        jac_force=np.einsum("tvc,tkiv->tkci", J, jf),
        jac_rot=np.einsum("tvc,tkiv->tkci", J, jr),
        feet=feet,
    )


class FootFrames(NamedTuple):
    """Per frame, on the model's coordinates: the host twin of
    :func:`ddid_jax.solver.solve.clip_dynamics` (see :func:`foot_frames`)."""

    bias: Float[np.ndarray, "T nc"]  # M qdd + C + G
    origin: Float[np.ndarray, "T 2 3"]  # foot body origins
    jac: Float[np.ndarray, "T 2 nc 6"]  # generalized force of a wrench (F, M) at the origin
    points: Float[np.ndarray, "T 2 M 3"]  # contact points, world frame


def foot_frames(model: BodyModel, q, qd, qdd, *, lifted: Lifted | None = None, bias_only: bool = False) -> FootFrames:
    """``M qdd + C + G``, foot origins, their wrench Jacobians and the contact points per frame.

    The same quantities as the jitted MJX :func:`ddid_jax.solver.solve.clip_dynamics`, frame by
    frame on MuJoCo's C engine (no XLA compile; used by the spacetime baseline's linearisation,
    which evaluates them at thousands of perturbed states). ``bias_only`` skips everything but
    the RNE (the other fields are then empty).
    """
    lifted, m, d = _host_state(model, q, qd, qdd, lifted)
    T, nv, nc = lifted.jac.shape
    n_pts = len(model.feet[0].contact_points)
    bias = np.empty((T, nv))
    origin = np.empty((T, 2, 3)) if not bias_only else np.empty((T, 0, 3))
    jac = np.empty((T, 2, 6, nv)) if not bias_only else np.empty((T, 0, 6, nv))
    points = np.empty((T, 2, n_pts, 3)) if not bias_only else np.empty((T, 0, n_pts, 3))
    res = np.empty(nv)
    local = [np.asarray([p for _, p in f.contact_points], np.float64) for f in model.feet]
    bodies = [np.asarray([b for b, _ in f.contact_points]) for f in model.feet]
    for t in range(T):
        _set_state(m, d, lifted.qpos[t], lifted.qvel[t], lifted.qacc[t])
        mujoco.mj_rne(m, d, 1, res)
        bias[t] = res
        if bias_only:
            continue
        for k, foot in enumerate(model.feet):
            o = d.xpos[foot.body_id]
            origin[t, k] = o
            mujoco.mj_jac(m, d, jac[t, k, :3], jac[t, k, 3:], o, foot.body_id)
            b = bodies[k]
            points[t, k] = d.xpos[b] + np.einsum("pij,pj->pi", d.xmat[b].reshape(-1, 3, 3), local[k])
    J = lifted.jac
    return FootFrames(
        bias=np.einsum("tvc,tv->tc", J, bias),
        origin=origin,
        jac=np.einsum("tvc,tkiv->tkci", J, jac),
        points=points,
    )


def point_kinematics(
    model: BodyModel, q, qd, points: tuple[tuple[int, tuple[float, float, float]], ...], *, lifted: Lifted | None = None
) -> tuple[Float[np.ndarray, "T P 3"], Float[np.ndarray, "T P 3"]]:
    """World positions and velocities of body-fixed points, every frame (numpy in and out).

    ``points``: (MuJoCo body id, position in that body's frame). Per frame ``mj_kinematics``,
    ``mj_comPos`` and each body's ``mj_jacBody`` (its origin's velocity ``v`` and angular
    velocity ``w``); a point moves with ``v + w x (p - x_body)``. The same numbers as the JAX
    :func:`ddid_jax.contact.contact_point_kinematics` (``jax.jvp`` of MJX kinematics) to
    rounding, with no XLA program: the contact labeler and the floor estimate run here, so a
    new process does not load (or, the first time, compile) an MJX program to find the feet.
    """
    q, qd = np.asarray(q, np.float64), np.asarray(qd, np.float64)
    lifted, m, d = _host_state(model, q, qd, np.zeros_like(q), lifted)
    bodies = sorted({int(b) for b, _ in points})
    n = q.shape[0]
    xpos = np.empty((n, len(bodies), 3))
    xmat = np.empty((n, len(bodies), 3, 3))
    vel = np.empty((n, len(bodies), 6))
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for t in range(n):
        d.qpos[:] = lifted.qpos[t]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        for i, b in enumerate(bodies):
            mujoco.mj_jacBody(m, d, jacp, jacr, b)
            vel[t, i, :3] = jacr @ lifted.qvel[t]
            vel[t, i, 3:] = jacp @ lifted.qvel[t]
        xpos[t] = d.xpos[bodies]
        xmat[t] = d.xmat[bodies].reshape(-1, 3, 3)
    idx = [bodies.index(int(b)) for b, _ in points]
    arm = np.einsum("tpij,pj->tpi", xmat[:, idx], np.asarray([p for _, p in points], float).reshape(-1, 3))
    pos = xpos[:, idx] + arm
    return pos, vel[:, idx, 3:] + np.cross(vel[:, idx, :3], arm)


def mass_matrices(model: BodyModel, q, lifted: Lifted | None = None) -> Float[np.ndarray, "T nc nc"]:
    """The inertia matrix on the model's coordinates, ``J^T M J``, per frame (``mj_fullM``)."""
    q = np.asarray(q, np.float64)
    lifted = lift(model, q, np.zeros_like(q), np.zeros_like(q)) if lifted is None else lifted
    m = c_model(model)
    d = mujoco.MjData(m)
    T, nv, nc = lifted.jac.shape
    full = np.empty((nv, nv))
    out = np.empty((T, nc, nc))
    for t in range(T):
        d.qpos[:] = lifted.qpos[t]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_crb(m, d)
        mujoco.mj_fullM(m, d, full)
        out[t] = lifted.jac[t].T @ full @ lifted.jac[t]
    return out


def generalized_forces(model: BodyModel, q, qd, qdd, force, cop3, free_moment, lifted: Lifted | None = None):
    """``M qdd + C + G - J_F^T F - J_tz^T tau_z`` per frame, (T, nc): the host twin of
    :func:`ddid_jax.dynamics.inverse_dynamics` (force ``(T, 2, 3)`` at ``cop3`` (T, 2, 3), free
    moment ``(T, 2)`` about the model's up axis)."""
    fd = frame_dynamics(model, q, qd, qdd, points=np.asarray(cop3, np.float64), lifted=lifted)
    up = np.zeros(3)
    up[model.up_axis] = 1.0
    moment = np.asarray(free_moment, np.float64)[..., None] * up
    contact = np.einsum("tkci,tki->tc", fd.jac_force, np.asarray(force, np.float64))
    contact += np.einsum("tkci,tki->tc", fd.jac_rot, moment)
    return fd.bias - contact


# ------------------------------------------------------------------------------------------------
# Inertial-parameter regressor
# ------------------------------------------------------------------------------------------------
def _sym(v):
    """(..., 6) (xx, yy, zz, xy, xz, yz) -> (..., 3, 3)."""
    xx, yy, zz, xy, xz, yz = np.moveaxis(v, -1, 0)
    return np.stack([np.stack([xx, xy, xz], -1), np.stack([xy, yy, yz], -1), np.stack([xz, yz, zz], -1)], -2)


def _unsym(a):
    return np.stack([a[..., 0, 0], a[..., 1, 1], a[..., 2, 2], a[..., 0, 1], a[..., 0, 2], a[..., 1, 2]], -1)


def _cinert_of_pi(pi, rot, p):
    """MuJoCo ``cinert`` (10,) of a body with parameters ``pi`` (body frame; module docstring).

    ``rot``: body orientation (3, 3); ``p``: body origin minus the reference point (world). With
    ``h = R (m c)`` and ``J`` about the body origin: inertia about the reference point
    ``R J R^T + m (|p|^2 I - p p^T) + 2 (p . h) I - p h^T - h p^T``, first moment ``m p + h``.
    """
    m, hb, J = pi[0], pi[1:4], _sym(pi[4:10])
    h = rot @ hb
    eye = np.eye(3)
    I_ref = rot @ J @ rot.T + m * (p @ p * eye - np.outer(p, p)) + 2.0 * (p @ h) * eye - np.outer(p, h) - np.outer(h, p)
    return np.concatenate([_unsym(I_ref), m * p + h, [m]])


def body_pi(mass, com, principal, iquat) -> Float[np.ndarray, "n 10"]:
    """Body-frame inertial parameters of bodies given as MuJoCo stores them (numpy)."""
    out = []
    for m, c, ip, qt in zip(mass, com, principal, iquat):
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, np.asarray(qt, np.float64))
        R = R.reshape(3, 3)
        J = R @ np.diag(ip) @ R.T + m * (c @ c * np.eye(3) - np.outer(c, c))
        out.append(np.concatenate([[m], m * np.asarray(c), _unsym(J)]))
    return np.asarray(out)


def inertial_regressor(
    model: BodyModel, q, qd, qdd, body_ids, rows=None, lifted: Lifted | None = None
) -> Float[np.ndarray, "T r n 10"]:
    """``Y[t, r, j, e]``: derivative of generalized force ``rows[r]`` w.r.t. ``pi_{body_ids[j]}[e]``.

    ``rows`` defaults to every coordinate. Contact does not enter (it does not depend on the
    segment parameters).
    """
    lifted = lift(model, q, qd, qdd) if lifted is None else lifted
    m = c_model(model)
    d = mujoco.MjData(m)
    T, nv, nc = lifted.jac.shape
    rows = np.arange(nc) if rows is None else np.asarray(rows)
    ids = np.asarray(body_ids, int)
    basis = np.eye(10)
    out = np.empty((T, rows.size, ids.size, 10))
    col = np.empty(nv)
    ycin = np.empty((10, nv))
    for t in range(T):
        _set_state(m, d, lifted.qpos[t], lifted.qvel[t], lifted.qacc[t])
        cin0 = d.cinert.copy()
        Jr = lifted.jac[t][:, rows]  # (nv, r)
        for j, b in enumerate(ids):
            ref = d.subtree_com[m.body_rootid[b]]
            rot = d.xmat[b].reshape(3, 3)
            p = d.xpos[b] - ref
            d.cinert[:] = 0.0
            for e in range(10):
                d.cinert[b, :] = basis[e]
                mujoco.mj_rne(m, d, 1, col)
                ycin[e] = col
            d.cinert[b, :] = 0.0
            # columns for pi: cinert_b = T pi (linear), so Y_pi = Y_cinert T
            tmat = np.stack([_cinert_of_pi(basis[e], rot, p) for e in range(10)], axis=1)  # (10 cin, 10 pi)
            out[t, :, j, :] = Jr.T @ (ycin.T @ tmat)
        d.cinert[:] = cin0
    return out


__all__ = [
    "FootFrames",
    "FrameDynamics",
    "Lifted",
    "body_pi",
    "c_model",
    "point_kinematics",
    "foot_frames",
    "frame_dynamics",
    "generalized_forces",
    "inertial_regressor",
    "lift",
    "mass_matrices",
]
