"""The objective of Eq. 8 as named residual functions ``term(y, frame, clip, config)``.

Unknowns of one frame (:class:`FrameUnknowns`): per foot and contact point the 4 non-negative
friction-pyramid weights (``w = scale * softplus(v)``) and the local subspace coefficients ``u``
of Eq. 18. Everything else the paper lists as an unknown is a function of these:

* **Foot force** ``F = sum_m B_m w_m`` (Eq. 20): inside the friction pyramid (hence the cone,
  ``mu = 0.8``) by construction.
* **Centre of pressure and free moment** from the point forces (Eq. 21): the COP is where the
  horizontal moment of the point forces (on the floor plane) vanishes, ``c = sum fy_m p_m /
  sum fy_m``, and ``tau_z = (sum (p_m - c) x f_m)_up``. The paper's friction term (weight 100)
  penalises the violation of exactly these two relations; here they hold exactly, so that term's
  energy is identically zero and the COP stays on the foot's support polygon. The paper's
  wording allows either; the hard version has fewer unknowns and no weight to tune.
* **Joint torques** by inverse dynamics of the motion with that contact:
  ``tau = S (M qdd + C + G - J_F^T F - J_tz^T tau_z)``. The paper's physical term (Eq. 9-11) on
  the actuated rows is then zero, and it acts on the root (unactuated) rows only, where the
  contact must supply what the motion needs. (The soft actuated rows of the paper pull the
  torques to the same values at its small ``sigma``; eliminating them halves the unknowns.)

Energies (``0.5 |r|^2`` of the residual vectors below equals ``lambda_i E_i``):

* physical (Eq. 9-11): ``E = |(M qdd + C + G - J_F^T F - J_tz^T tau_z)_root|^2 / (2 sigma^2)``,
  rows divided by ``m g`` (translations) or ``m g h`` (rotations), ``sigma`` in those units
  (``SolverConfig.sigma_physics``).
* prior (Eq. 12, 18): ``E = -ln GMM(u) + |Q(p + B u) - z_dyn|^2 / (2 s^2)``, the second part the
  probabilistic-PCA distance of the unknowns' features ``z_dyn`` from the local subspace, ``s^2``
  the mean discarded eigenvalue. The paper keeps ``z`` exactly in the subspace; this is its soft
  version, which lets the physical term act inside the prior's uncertainty.
* data (Eq. 19): ``E = |P(p + B u) - z_kin|^2`` in standardised units.
* friction (Eq. 20-21): exact by construction (above); :func:`friction_residual` evaluates the
  relations on any point forces, COP and free moment, and is zero on the unknowns' own.
* smooth (Eq. 22): ``|F''|^2 + alpha |tau_z''|^2 + beta |cop''|^2`` (second differences over
  frames) in units of ``m g``, ``m g h``, ``len`` divided by ``SolverConfig.smooth_scale``; the
  COP and free moment terms only where the foot is in contact at all three frames, the force
  term where it is in contact at the centre frame (so forces ramp up from zero at touch-down).

A foot without contact carries no force; its pyramid weights then touch no residual, and the
damping of Levenberg–Marquardt holds them where they are.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ddid_jax.dynamics.mjx_engine import FootWrench
from ddid_jax.dynamics.wrench import wrench_to_chi
from ddid_jax.prior import features as ft
from ddid_jax.prior import gmm as gmm_mod
from ddid_jax.prior import pca as pca_mod

UP = 1


class SolverConfig(eqx.Module):
    """Weights and solver settings (defaults: the paper's numbers where it gives them).

    The weights are array leaves (not static), so changing them, as the ablations do, does not
    recompile the solver.

    ``sigma_physics`` (the paper's sigma of Eq. 9, in units of ``m g``; it gives no number for
    its units) is 0.002, chosen on leave-subject-out runs (``experiments/sweep_solver.py``): a
    tighter physics term lowers the walking force, COP and root-residual errors at some cost in
    running, and a still tighter one raises the COP error.
    """

    lambda_physical: float = 2.0
    lambda_prior: float = 2.0
    lambda_data: float = 100.0
    lambda_smooth: float = 1.0
    sigma_physics: float = 0.002
    smooth_alpha: float = 5.0
    smooth_beta: float = 100.0
    smooth_scale: float = 0.01
    mu: float = 0.8
    stage1_steps: int = eqx.field(static=True, default=15)
    stage2_steps: int = eqx.field(static=True, default=10)
    rtol: float = eqx.field(static=True, default=1e-4)
    atol: float = eqx.field(static=True, default=1e-6)

    def as_arrays(self) -> "SolverConfig":
        """The same config with every weight a float64 array (one compilation for all values)."""
        # numpy for concrete values (a jitted consumer puts them on the device; jnp.asarray
        # would compile a conversion per process), JAX for traced ones
        return jax.tree_util.tree_map(
            lambda x: jnp.asarray(x, jnp.float64) if isinstance(x, jax.core.Tracer) else np.asarray(x, np.float64), self
        )


class FrameUnknowns(NamedTuple):
    """The unknowns of one frame: ``v`` (2, M, 4), the inverse softplus of each contact point's
    friction-pyramid weights over ``weight_scale`` (so every weight is positive: the force stays
    in the pyramid by construction), and ``u`` (d,), the local subspace coefficients (Eq. 9)."""

    v: Float[Array, "2 M 4"]  # softplus^-1 of the friction-pyramid weights / weight_scale
    u: Float[Array, " d"]  # local subspace coefficients


class Frame(NamedTuple):
    """Per-frame data (a leading frame axis when batched)."""

    bias: Float[Array, " nc"]  # M qdd + C + G with no contact
    origin: Float[Array, "2 3"]
    jac: Float[Array, "2 nc 6"]
    points: Float[Array, "2 M 3"]
    contact: Float[Array, " 2"]
    heading: Float[Array, " 2"]
    hip: Float[Array, "2 3"]
    kin: Float[Array, " Dk"]  # standardised kinematic features
    pca: pca_mod.PCAModel
    gmm: gmm_mod.GMM
    prior_weight: Float[Array, ""] | None = None  # scales the prior and data terms (None: 1)
    data: "DataTerm | None" = None  # the data term in compressed form (None: from pca and kin)


class DataTerm(NamedTuple):
    """Eq. 19's data term of one frame in an equivalent short form (:func:`data_term`).

    With ``P B = Q R`` (the kinematic rows of the local basis on its kept columns; reduced QR,
    ``Q`` orthonormal) and ``c = z_kin - P p``,
    ``|P (p + B u) - z_kin|^2 = |R u - Q^T c|^2 + |c - Q Q^T c|^2`` for every ``u``. So the
    ``d + 1`` residuals ``(R u - Q^T c, |c - Q Q^T c|)`` carry the same energy, gradient and
    Gauss-Newton matrix as the ``Dk`` (132 on the 44-DOF body) of the direct form, and the
    solver's steps are the same to rounding; its Jacobian is ``Dk / (d + 1)`` times shorter,
    which is what each Levenberg-Marquardt step pays for (measured in ``bench_solve.py``).
    """

    r: Float[Array, "d d"]
    target: Float[Array, " d"]
    rest: Float[Array, ""]


def data_term(pca: pca_mod.PCAModel, kin: Float[Array, " Dk"]) -> DataTerm:
    """The :class:`DataTerm` of a frame's local PCA and standardised kinematic features."""
    n_kin = kin.shape[0]
    b = jnp.where(pca.mask[None, :], pca.basis[:n_kin], 0.0)
    q, r = jnp.linalg.qr(b)
    c = kin - pca.mean[:n_kin]
    target = q.T @ c
    return DataTerm(r=r, target=target, rest=jnp.linalg.norm(c - q @ target))


def _prior_scale(frame: Frame):
    return 1.0 if frame.prior_weight is None else jnp.sqrt(frame.prior_weight)


class Clip(NamedTuple):
    """Per-clip constants of the solve: row scales of Eq. 3's rows (N, N m), the actuated and root
    (unactuated) coordinate indices, the torque-feature positions, the floor height under each
    foot (m), the body scales of the features, the friction-pyramid basis, the standardisation of
    the dynamic features and the scale of the pyramid weights (N)."""

    row_scale: Float[Array, " nc"]
    actuated: jax.Array  # (na,) int
    unactuated: jax.Array  # (nu,) int, the root rows
    tau_features: jax.Array  # (nt,) int positions within the actuated vector
    cop_height: Float[Array, " 2"]
    scales: ft.BodyScales
    basis: Float[Array, "4 3"]
    dyn_mean: Float[Array, " Dd"]
    dyn_std: Float[Array, " Dd"]
    weight_scale: Float[Array, ""]


def point_weights(y: FrameUnknowns, clip: Clip) -> Float[Array, "2 M 4"]:
    """(2, M, 4) the non-negative friction-pyramid weights of each contact point, N."""
    return clip.weight_scale * jax.nn.softplus(y.v)


def _on_floor(points: Float[Array, "2 M 3"], clip: Clip) -> Float[Array, "2 M 3"]:
    return points.at[..., UP].set(jnp.broadcast_to(clip.cop_height[:, None], points.shape[:2]))


def floor_points(frame: Frame, clip: Clip) -> Float[Array, "2 M 3"]:
    """The contact points projected on each foot's floor plane."""
    return _on_floor(frame.points, clip)


def point_contact(
    v: Float[Array, "2 M 4"], points: Float[Array, "2 M 3"], contact: Float[Array, " 2"], clip: Clip
):
    """:func:`contact_state` of pyramid unknowns ``v`` at contact points ``points`` (world) with
    the contact labels ``contact``: the one place the point forces become a foot's wrench (the
    solver's points are the input motion's, the motion editor's those of the unknown motion)."""
    f_raw = jnp.einsum("fmk,kx->fmx", clip.weight_scale * jax.nn.softplus(v), clip.basis)
    pts = _on_floor(points, clip)
    fy = f_raw[..., UP]
    cop3 = jnp.einsum("fm,fmx->fx", fy, pts) / fy.sum(1)[:, None]
    f_pts = f_raw * contact[:, None, None]
    force = f_pts.sum(1)
    tz = jnp.cross(pts - cop3[:, None, :], f_pts)[..., UP].sum(1)
    return f_pts, force, cop3, tz


def contact_state(y: FrameUnknowns, frame: Frame, clip: Clip):
    """Per-foot point forces (2, M, 3), force (2, 3), COP (2, 3), free moment (2,).

    The COP is the vertical-force-weighted mean of the floor points (where the horizontal moment
    of the point forces vanishes); it is computed from the unmasked weights, so a foot without
    contact still has a defined (unused) COP.
    """
    return point_contact(y.v, frame.points, frame.contact, clip)


def chi_of(y: FrameUnknowns, frame: Frame, clip: Clip) -> Float[Array, "2 6"]:
    """The per-foot contact ``(fx, fy, fz, cop_x, cop_z, tau_y)`` of the unknowns."""
    _, force, cop3, tz = contact_state(y, frame, clip)
    return wrench_to_chi(FootWrench(force, cop3, tz))


def point_wrench(
    v: Float[Array, "2 M 4"], points: Float[Array, "2 M 3"], origin: Float[Array, "2 3"], contact: Float[Array, " 2"],
    clip: Clip,
) -> Float[Array, "2 6"]:
    """Each foot's contact (:func:`point_contact`) as a wrench ``(F, M)`` at its body origin
    (world frame): the force and ``(COP - origin) x F`` plus the free moment about the vertical,
    what a frame's ``jac`` maps to generalized forces."""
    _, force, cop3, tz = point_contact(v, points, contact, clip)
    up = jnp.zeros(3).at[UP].set(1.0)
    moment = jnp.cross(cop3 - origin, force) + tz[:, None] * up
    return jnp.concatenate([force, moment], -1)


def contact_wrench(y: FrameUnknowns, frame: Frame, clip: Clip) -> Float[Array, "2 6"]:
    """:func:`point_wrench` of the unknowns at the frame's contact points."""
    return point_wrench(y.v, frame.points, frame.origin, frame.contact, clip)


def contact_generalized_force(y: FrameUnknowns, frame: Frame, clip: Clip) -> Float[Array, " nc"]:
    """``M qdd + C + G - J_F^T F - J_tz^T tau_z`` in N / N m (Eq. 3 / 11 without the torques)."""
    return frame.bias - jnp.einsum("fcw,fw->c", frame.jac, contact_wrench(y, frame, clip))


def joint_torques(y: FrameUnknowns, frame: Frame, clip: Clip) -> Float[Array, " na"]:
    """The actuated coordinates' torques: inverse dynamics of the motion with this contact."""
    return contact_generalized_force(y, frame, clip)[clip.actuated]


def generalized_residual(y: FrameUnknowns, frame: Frame, clip: Clip) -> Float[Array, " nc"]:
    """Eq. 3's residual with the torques of :func:`joint_torques`: zero on the actuated rows,
    what the contact fails to supply on the root rows (N, N m)."""
    return contact_generalized_force(y, frame, clip).at[clip.actuated].set(0.0)


def physical_residual(y, frame: Frame, clip: Clip, cfg: SolverConfig):
    """The physics term of Eq. 10: the root rows of Eq. 3 (the generalized force no contact
    explains, N and N m) over their row scales, weighted by ``sqrt(lambda_physical) / sigma``."""
    root = contact_generalized_force(y, frame, clip)[clip.unactuated]
    r = root / clip.row_scale[clip.unactuated]
    return jnp.sqrt(cfg.lambda_physical) / cfg.sigma_physics * r


def dynamic_features(y: FrameUnknowns, frame: Frame, clip: Clip) -> Float[Array, " Dd"]:
    """Standardised (tau, chi) features of the unknowns (Eq. 14-17)."""
    gen = contact_generalized_force(y, frame, clip)
    tau = ft.torque_features(gen[clip.actuated][clip.tau_features], clip.scales)
    chi = ft.contact_features(chi_of(y, frame, clip), frame.heading, frame.hip, clip.scales)
    return (jnp.concatenate([tau, chi]) - clip.dyn_mean) / clip.dyn_std


def prior_residual(y, frame: Frame, clip: Clip, cfg: SolverConfig):
    """Eq. 18-20's prior of one frame: the GMM of the subspace coefficients (its EM majoriser)
    followed by :func:`prior_subspace_residual`."""
    r = jnp.concatenate([gmm_mod.majorizer_residual(frame.gmm, y.u), _subspace_distance(y, frame, clip)])
    return jnp.sqrt(cfg.lambda_prior) * _prior_scale(frame) * r


def _subspace_distance(y, frame: Frame, clip: Clip):
    n_kin = frame.kin.shape[0]
    # the dynamic rows of reconstruct(pca, u) alone
    z_dyn = frame.pca.mean[n_kin:] + frame.pca.basis[n_kin:] @ jnp.where(frame.pca.mask, y.u, 0.0)
    return (dynamic_features(y, frame, clip) - z_dyn) / jnp.sqrt(frame.pca.residual_variance)


def prior_subspace_residual(y, frame: Frame, clip: Clip, cfg: SolverConfig):
    """The probabilistic-PCA distance of the frame's dynamic features ``(tau, chi)`` from the
    local subspace at coefficients ``u`` (the rows of :func:`prior_residual` after the GMM's)."""
    return jnp.sqrt(cfg.lambda_prior) * _prior_scale(frame) * _subspace_distance(y, frame, clip)


def data_residual(y, frame: Frame, clip: Clip, cfg: SolverConfig):
    """Eq. 19: the kinematic rows of the reconstruction minus the frame's features; in the
    short form of :class:`DataTerm` (same energy) when the frame carries one."""
    if frame.data is not None:
        u = jnp.where(frame.pca.mask, y.u, 0.0)
        r = jnp.concatenate([frame.data.r @ u - frame.data.target, frame.data.rest[None]])
    else:
        n_kin = frame.kin.shape[0]
        r = pca_mod.reconstruct(frame.pca, y.u)[:n_kin] - frame.kin
    return jnp.sqrt(2.0 * cfg.lambda_data) * _prior_scale(frame) * r


def friction_residual(
    f_pts: Float[Array, "2 M 3"],
    cop3: Float[Array, "2 3"],
    tz: Float[Array, " 2"],
    frame: Frame,
    clip: Clip,
    mu: float = 0.8,
) -> Float[Array, " R"]:
    """Eq. 20-21 on given point forces, COP and free moment (dimensionless; zero when they hold).

    Per foot: the free moment minus the vertical moment of the point forces about the COP, the
    horizontal moment about the COP (zero at the centre of pressure), and per point how far the
    force leaves the friction cone (``max(0, |f_t| - mu f_n)``, and ``max(0, -f_n)``). The
    unknowns' own contact (:func:`contact_state`) satisfies all of it exactly, which is why the
    objective does not carry this term; it checks any other contact (tests, diagnostics).
    """
    s = clip.scales
    fs, ms = s.gravity * s.mass, s.gravity * s.mass * s.height
    pts = floor_points(frame, clip)
    moment = jnp.cross(pts - cop3[:, None, :], f_pts).sum(1)  # (2, 3)
    free = (tz - moment[:, UP]) / ms
    centre = moment[:, [0, 2]] / (fs * s.leg_length)
    fn = f_pts[..., UP]
    ft_ = jnp.sqrt(f_pts[..., 0] ** 2 + f_pts[..., 2] ** 2 + 1e-30)
    cone = jnp.concatenate([jnp.maximum(ft_ - mu * fn, 0.0), jnp.maximum(-fn, 0.0)], -1) / fs
    c = frame.contact
    return jnp.concatenate([free * c, (centre * c[:, None]).reshape(-1), (cone * c[:, None]).reshape(-1)])


def frame_residuals(y: FrameUnknowns, frame: Frame, clip: Clip, cfg: SolverConfig) -> dict[str, Array]:
    """Every per-frame term of Eq. 8 (the smoothness term couples frames; see below)."""
    return {
        "physical": physical_residual(y, frame, clip, cfg),
        "prior": prior_residual(y, frame, clip, cfg),
        "data": data_residual(y, frame, clip, cfg),
    }


def smooth_residual(
    chi: Float[Array, "T 2 6"], contact: Float[Array, "T 2"], clip: Clip, cfg: SolverConfig
) -> Float[Array, "T2 R"]:
    """Eq. 22 on a sequence: second differences at frames 1..T-2 (leading axis T - 2)."""
    s = clip.scales
    fs, ms = s.gravity * s.mass, s.gravity * s.mass * s.height
    dd = chi[2:] - 2.0 * chi[1:-1] + chi[:-2]  # (T-2, 2, 6)
    centre = contact[1:-1]
    all3 = contact[2:] * contact[1:-1] * contact[:-2]
    f = dd[..., 0:3] / fs * centre[..., None]
    cop = dd[..., 3:5] / s.leg_length * jnp.sqrt(cfg.smooth_beta) * all3[..., None]
    tz = dd[..., 5:6] / ms * jnp.sqrt(cfg.smooth_alpha) * all3[..., None]
    r = jnp.concatenate([f, cop, tz], -1).reshape(dd.shape[0], -1)
    return jnp.sqrt(2.0 * cfg.lambda_smooth) / cfg.smooth_scale * r


__all__ = [
    "Clip", "DataTerm", "Frame", "FrameUnknowns", "SolverConfig", "chi_of", "contact_generalized_force",
    "contact_state", "contact_wrench", "data_residual", "data_term", "dynamic_features", "floor_points", "frame_residuals",
    "friction_residual", "generalized_residual", "joint_torques", "physical_residual",
    "point_contact", "point_weights", "point_wrench", "prior_residual", "prior_subspace_residual", "smooth_residual",
]
