"""Single-frame inverse dynamics with the Ko & Badler (1996) double-support split.

The paper's first baseline (Lv, Chai & Xia 2016, Sec. 7.2.2): "Inverse dynamics allows us
compute torques for the character with a single point of contact with the environment. For the
closed loop formed during multiple support phase, however, the problem is undetermined. We use
the approximation method proposed by [Ko and Badler 1996]. This method distributes contact force
F according to the relative distances of the projection of the center of mass from the ankles."

Per frame, from the kinematics and the contact labels only:

1. **Required external wrench.** Inverse dynamics without contact gives, in its root rows, the
   generalized force that the motion needs from outside. Root coordinates move the whole body
   rigidly, so these rows are ``B(q) w`` for any world wrench ``w = (f, n)`` (force ``f``, moment
   ``n`` about the whole-body centre of mass ``c``) applied to the body; ``B`` (6 x 6) is built
   from MJX point/rotation Jacobians projected on the coordinates, and ``w_req = B^-1 r_root``
   is the total wrench the ground must supply. (The COM as reference point keeps the moment
   small whatever the position on the floor; any point would give the same contact.)
2. **Force split.** Each foot ``k`` carries ``F_k = s_k f``: single support ``s = (1, 0)`` or
   ``(0, 1)``; double support ``s_r = d_l / (d_r + d_l)``, ``s_l = 1 - s_r``, with ``d_k`` the
   horizontal distance from the COM's ground projection to foot ``k``'s ankle (the closer foot
   carries more; ``1/2`` each when both distances vanish); flight ``s = (0, 0)``: no contact.
   The ankle is the origin (joint centre) of the highest body of the foot's chain that carries a
   coordinate named ``*ankle*`` (OpenSim: ``talus``; the 44-DOF skeleton: ``calcn``), else
   the foot body itself.
3. **COP and free moment.** The COP of foot ``k`` lies on the floor plane ``y = cop_height[k]``;
   with ``u_k = cop_k - c`` the moment balance ``n = sum_k u_k x F_k + tau_k e_y`` reads
   ``sum_k F_y,k u_z,k = sum_k u_y,k F_z,k - n_x`` (x row),
   ``sum_k F_y,k u_x,k = n_z + sum_k u_y,k F_x,k`` (z row) and
   ``sum_k tau_k = n_y - sum_k (u_z,k F_x,k - u_x,k F_z,k)`` (y row).
   The COP coordinates are the minimum-norm deviation from each foot's nominal point (the
   heel-toe midpoint projected on its floor plane) that satisfies the x and z rows: the
   deviation of foot ``k`` is proportional to its vertical force; the free moment of the y row
   is split like the force (``tau_k = s_k * rest``). In single support this is the unique exact
   solution (6 equations, 6 unknowns: ``F = f``, ``cop_x = c_x + (n_z + u_y f_x) / f_y``,
   ``cop_z = c_z + (u_y f_z - n_x) / f_y``, ``tau = n_y - u_z f_x + u_x f_z``), and in double
   support the total wrench is reproduced exactly too.
   **The COP stays on the foot** (issue 14, "a fair Ko & Badler"): a COP that this balance puts
   outside its foot's support polygon (the convex hull of the foot's contact points on the floor,
   :func:`ddid_jax.contact.project_onto_polygon`) is moved to the polygon's nearest point, as a
   careful implementer would: a foot cannot press outside itself. The free moment then balances
   the y row with the moved COPs, and the part of the horizontal moment the moved COPs cannot
   carry is left in the root residual of Eq. 3. Unbounded, the COP ran up to 145 cm off the foot
   where the required vertical force is small (Hamner 2010 running), and the root residual
   vanished in every contact frame; bounded, it vanishes where the balance's COP lies on the
   foot. ``bound_cop=False`` gives the unbounded original. (A required vertical force of ~0 leaves
   the COPs at their nominal points.)
4. **Joint torques** by inverse dynamics with that contact (the actuated rows of Eq. 3).

A foot without load gets zero force and free moment and its nominal point as COP (not the
database's 0, which would be meaningless as a position). Entry point: :func:`solve_ko_badler`
(jitted once, vmapped over frames); :func:`ko_badler_frame` is the pure per-frame function.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ddid_jax import dynamics
from ddid_jax.contact import contact_points_world, project_onto_polygon
from ddid_jax.dynamics.wrench import wrench_to_chi
from ddid_jax.config import require_x64
from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel

__all__ = [
    "KoBadlerResult",
    "ankle_body_ids",
    "ko_badler_frame",
    "solve_ko_badler",
]

#: Below this vertical force (fraction of body weight) no COP is solved for (see module doc).
MIN_VERTICAL_BW = 1e-6


class KoBadlerResult(NamedTuple):
    """Contact and torques of the Ko & Badler baseline (per frame, or stacked over frames).

    Attributes:
        chi: (T, 2, 6) per foot (r, l): (fx, fy, fz, cop_x, cop_z, tau_y), ground frame.
        tau: (T, na) joint torques on ``model.actuated_index``.
        root_residual: (T, nr) root rows of Eq. 3 with this contact (``model.root_index`` order).
        share: (T, 2) fraction of the required force carried by each foot.
        required_wrench: (T, 6) external wrench the motion requires: force (3, N), moment
            about the COM (3, N m), world frame.
    """

    chi: Float[Array, "*T 2 6"]
    tau: Float[Array, "*T na"]
    root_residual: Float[Array, "*T nr"]
    share: Float[Array, "*T 2"]
    required_wrench: Float[Array, "*T 6"]


def ankle_body_ids(model: BodyModel) -> tuple[int, int]:
    """MuJoCo body ids of the right and left ankle joints (see module docstring, step 2)."""
    parent = model.body_parent
    coords = {
        b.name: [ax.coordinate or "" for ax in (*b.translations, *b.rotations)] for b in model.spec.bodies
    }
    out = []
    for foot in model.feet:
        chain = []
        b = int(foot.body_id)
        while b > 0:
            chain.append(b)
            b = int(parent[b])
        ankle = int(foot.body_id)
        for bid in chain:  # from the foot upward: keep the highest body with an ankle coordinate
            if any("ankle" in c for c in coords.get(model.body_names[bid], [])):
                ankle = bid
        out.append(ankle)
    return out[0], out[1]


def _project_columns(model: BodyModel, q, cols):
    """Columns of MuJoCo-level generalized forces (nv, k) -> coordinate level (nc, k)."""
    return jax.vmap(lambda c: model.cmap.project(q, c), in_axes=1, out_axes=1)(cols)


def ko_badler_frame(
    model: BodyModel,
    q: Float[Array, " nc"],
    qd: Float[Array, " nc"],
    qdd: Float[Array, " nc"],
    contact: Bool[Array, " 2"],
    cop_height: Float[Array, " 2"],
    bound_cop: bool = True,
) -> KoBadlerResult:
    """The Ko & Badler solution of one frame (pure JAX; vmap over frames); ``bound_cop=False``
    leaves the COP where the moment balance puts it (the unbounded original, module doc step 3)."""
    m = model.mjx_model
    # M qdd + C + G without contact, as dynamics.inverse_dynamics computes it; the position
    # stage is kept for the Jacobians below instead of being run twice.
    qpos, qvel, qacc = model.cmap.lift(q, qd, qdd)
    d = dynamics.inverse_stage(m, qpos, qvel, qacc)
    free = model.cmap.project(q, d.qfrc_bias)
    mass = m.body_mass
    com = (mass[:, None] * d.xipos).sum(0) / mass.sum()

    # 1. required external wrench (force, moment about the COM). Per foot, the point Jacobian at
    #    the COM (as a point of the foot body) and the rotation Jacobian; foot 0's give B.
    jac = [dynamics.point_jacobian_mj(m, d, com, ft.body_id) for ft in model.feet]
    root = jnp.asarray(model.root_index, dtype=int)
    B = _project_columns(model, q, jnp.concatenate(jac[0], axis=1))[root]  # (nr, 6)
    w_req = jnp.linalg.solve(B, free[root])
    f, n = w_req[:3], w_req[3:]

    # 2. force split
    def point(bp):
        bid, p = bp
        return d.xpos[bid] + d.xmat[bid] @ jnp.asarray(p)

    heel = jnp.stack([point(ft.heel) for ft in model.feet])
    toe = jnp.stack([point(ft.toe) for ft in model.feet])
    ankles = d.xpos[jnp.asarray(ankle_body_ids(model))]
    dist = jnp.linalg.norm((ankles - com[None, :])[:, jnp.asarray([0, 2])], axis=-1)
    total = dist[0] + dist[1]
    s_r_double = jnp.where(total > 0, dist[1] / jnp.where(total > 0, total, 1.0), 0.5)
    cr, cl = contact[0], contact[1]
    s_r = jnp.where(cr & cl, s_r_double, jnp.where(cr, 1.0, 0.0))
    s_l = jnp.where(cr & cl, 1.0 - s_r_double, jnp.where(cl, 1.0, 0.0))
    share = jnp.stack([s_r, s_l])
    force = share[:, None] * f[None, :]  # (2, 3)

    # 3. COPs (minimum-norm deviation from the nominal points) and free moments
    nominal = 0.5 * (heel + toe)
    uy = cop_height - com[1]
    u0x = nominal[:, 0] - com[0]
    u0z = nominal[:, 2] - com[2]
    a = force[:, 1]
    bx = n[2] + jnp.sum(uy * force[:, 0])
    bz = jnp.sum(uy * force[:, 2]) - n[0]
    denom = jnp.sum(a * a)
    bw = mass.sum() * jnp.linalg.norm(m.opt.gravity)
    ok = denom > (MIN_VERTICAL_BW * bw) ** 2
    safe = jnp.where(ok, denom, 1.0)
    ux = u0x + jnp.where(ok, a * (bx - a @ u0x) / safe, 0.0)
    uz = u0z + jnp.where(ok, a * (bz - a @ u0z) / safe, 0.0)
    if bound_cop:  # each COP onto its foot's support polygon; what it cannot carry stays at the root
        pts = contact_points_world(model, q)[..., jnp.asarray([0, 2])]  # (2, M, 2)
        free_cop = jnp.stack([com[0] + ux, com[2] + uz], axis=-1)  # (2, 2)
        on = jax.vmap(project_onto_polygon)(free_cop, pts)
        ux, uz = on[:, 0] - com[0], on[:, 1] - com[2]
    rest = n[1] - jnp.sum(uz * force[:, 0] - ux * force[:, 2])
    free_moment = share * rest
    cop = jnp.stack([com[0] + ux, cop_height, com[2] + uz], axis=-1)  # (2, 3)

    # 4. inverse dynamics with that contact: J_F^T F + J_tz^T tau_z of each foot, written with
    #    the Jacobians at the COM (v_cop = v_com + w x (cop - com)), which is exactly
    #    dynamics.contact_qfrc_mj (tested against it) without two more Jacobian evaluations.
    up = jnp.zeros(3).at[1].set(1.0)
    qfrc = jnp.zeros(m.nv)
    for k, (jacp, jacr) in enumerate(jac):
        moment = jnp.cross(cop[k] - com, force[k]) + free_moment[k] * up
        qfrc = qfrc + jacp @ force[k] + jacr @ moment
    gen = free - model.cmap.project(q, qfrc)
    chi = wrench_to_chi(dynamics.FootWrench(force, cop, free_moment))
    return KoBadlerResult(
        chi=chi,
        tau=gen[jnp.asarray(model.actuated_index, dtype=int)],
        root_residual=gen[jnp.asarray(model.root_index, dtype=int)],
        share=share,
        required_wrench=w_req,
    )


@eqx.filter_jit
def _solve(model, q, qd, qdd, contact, cop_height, bound_cop):
    return jax.vmap(lambda a, b, c, k: ko_badler_frame(model, a, b, c, k, cop_height, bound_cop))(q, qd, qdd, contact)


def solve_ko_badler(
    model: BodyModel,
    q: Float[Array, "T nc"],
    qd: Float[Array, "T nc"],
    qdd: Float[Array, "T nc"],
    contact: Bool[Array, "T 2"],
    cop_height: Float[Array, " 2"],
    *,
    bound_cop: bool = True,
) -> KoBadlerResult:
    """Ko & Badler single-frame inverse dynamics of a clip (jitted once, vmapped over frames).

    Args:
        model: the body model (Y up, two feet, 6 root coordinates).
        q: (T, nc) coordinates.
        qd: (T, nc) their first time derivatives.
        qdd: (T, nc) their second time derivatives.
        contact: (T, 2) contact labels per foot (r, l), e.g. from
            :func:`ddid_jax.contact.labels_from_kinematics`.
        cop_height: (2,) floor height under each foot (``TrialRecord.cop_height``), m.
        bound_cop: keep each COP on its foot's support polygon (default; the remainder of the
            moment is the root residual); False: the unbounded original (module doc, step 3).

    Inputs are checked on the host (shapes, finiteness) before tracing.
    """
    require_x64("solve_ko_badler")
    if model.up_axis != 1:
        raise InputError(f"model {model.name!r}: the Ko & Badler baseline assumes +Y up (chi fields)")
    if len(model.root_index) != 6:
        raise InputError(f"model {model.name!r} has {len(model.root_index)} root coordinates, need 6")
    arrs = [np.asarray(x, dtype=np.float64) for x in (q, qd, qdd)]
    if any(a.ndim != 2 or a.shape != arrs[0].shape or a.shape[1] != model.nc for a in arrs):
        raise InputError(
            f"q, qd, qdd must all be (T, {model.nc}) for model {model.name!r}; got {[a.shape for a in arrs]}"
        )
    c = np.asarray(contact)
    if c.shape != (arrs[0].shape[0], 2) or c.dtype != bool:
        raise InputError(f"contact must be a (T, 2) bool array with T = {arrs[0].shape[0]}, got {c.dtype} {c.shape}")
    h = np.asarray(cop_height, dtype=np.float64).reshape(-1)
    if h.shape != (2,):
        raise InputError(f"cop_height must have 2 entries (r, l), got shape {np.shape(cop_height)}")
    for name, a in zip(("q", "qd", "qdd", "cop_height"), (*arrs, h)):
        if not np.isfinite(a).all():
            raise InputError(f"{name} has non-finite values")
    return _solve(model, *(jnp.asarray(a) for a in arrs), jnp.asarray(c), jnp.asarray(h), bool(bound_cop))
