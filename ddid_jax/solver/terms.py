"""The objective of Eq. 8 as named residual functions ``term(y, frame, clip, config)``.

Unknowns of one frame (:class:`FrameUnknowns`): per foot and contact point the 4 non-negative
friction-pyramid weights (``w = scale * softplus(v)``), the COP on the floor, the free moment,
the joint torques, and the local subspace coefficients ``u`` of Eq. 18. The foot force is
``F = sum_m B_m w_m`` (Eq. 20), so the first part of Eq. 21 holds exactly and every estimated
force lies inside the friction pyramid (hence the cone) by construction; the friction term keeps
the free moment and the COP consistent with the point forces.

Energies (``0.5 |r|^2`` of the residual vectors below equals ``lambda_i E_i``):

* physical (Eq. 9-11): ``E = |M qdd + C + G - J_F^T F - J_tz^T tau_z - S^T tau|^2 / (2 sigma^2)``
  on every coordinate of the test model, rows divided by ``m g`` (translations) or ``m g h``
  (rotations), ``sigma`` in those units (``SolverConfig.sigma_physics``).
* prior (Eq. 12, 18): ``E = -ln GMM(u) + |Q(p + B u) - z_dyn|^2 / (2 s^2)``, the second part the
  probabilistic-PCA distance of the unknowns' features ``z_dyn`` from the local subspace, ``s^2``
  the mean discarded eigenvalue. The paper keeps ``z`` exactly in the subspace; this is its soft
  version, which lets the physical term act inside the prior's uncertainty.
* data (Eq. 19): ``E = |P(p + B u) - z_kin|^2`` in standardised units.
* friction (Eq. 21): ``E = alpha |tau_z - (sum (pos_m - cop) x f_m)_up|^2 + |(sum (pos_m - cop) x f_m)_horizontal|^2``
  in units of ``m g h`` and ``m g len``, the contact points projected on the floor.
* smooth (Eq. 22): ``|F''|^2 + alpha |tau_z''|^2 + beta |cop''|^2`` (second differences over
  frames) in units of ``m g``, ``m g h``, ``len`` divided by ``SolverConfig.smooth_scale``; the
  COP and free moment terms only where the foot is in contact at all three frames, the force
  term where it is in contact at the centre frame (so forces ramp up from zero at touch-down).

A foot without contact carries no force; its COP and free moment get a tiny pull to the hip
projection and zero so the damped normal equations stay well conditioned.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ddid_jax.prior import features as ft
from ddid_jax.prior import gmm as gmm_mod
from ddid_jax.prior import pca as pca_mod

UP = 1


class SolverConfig(eqx.Module):
    """Weights and solver settings (defaults: the paper's numbers where it gives them)."""

    lambda_physical: float = 2.0
    lambda_prior: float = 2.0
    lambda_data: float = 100.0
    lambda_friction: float = 100.0
    lambda_smooth: float = 1.0
    sigma_physics: float = 0.005
    friction_alpha: float = 100.0
    smooth_alpha: float = 5.0
    smooth_beta: float = 100.0
    smooth_scale: float = 0.01
    mu: float = 0.8
    stage1_steps: int = eqx.field(static=True, default=30)
    stage2_steps: int = eqx.field(static=True, default=20)
    rtol: float = eqx.field(static=True, default=1e-4)
    atol: float = eqx.field(static=True, default=1e-6)
    free_regulariser: float = 1e-2


class FrameUnknowns(NamedTuple):
    v: Float[Array, "2 M 4"]
    cop: Float[Array, "2 2"]
    tz: Float[Array, " 2"]
    tau: Float[Array, " na"]
    u: Float[Array, " d"]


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


class Clip(NamedTuple):
    """Per-clip constants."""

    row_scale: Float[Array, " nc"]
    actuated: jax.Array  # (na,) int
    tau_features: jax.Array  # (nt,) int positions within the actuated vector
    cop_height: Float[Array, " 2"]
    scales: ft.BodyScales
    basis: Float[Array, "4 3"]
    dyn_mean: Float[Array, " Dd"]
    dyn_std: Float[Array, " Dd"]
    weight_scale: Float[Array, ""]


def point_weights(y: FrameUnknowns, clip: Clip) -> Float[Array, "2 M 4"]:
    return clip.weight_scale * jax.nn.softplus(y.v)


def contact_state(y: FrameUnknowns, frame: Frame, clip: Clip):
    """Per-foot point forces (2, M, 3), force (2, 3), COP (2, 3), free moment (2,)."""
    f_pts = jnp.einsum("fmk,kx->fmx", point_weights(y, clip), clip.basis) * frame.contact[:, None, None]
    force = f_pts.sum(1)
    cop3 = jnp.stack([y.cop[:, 0], clip.cop_height, y.cop[:, 1]], -1)
    return f_pts, force, cop3, y.tz * frame.contact


def chi_of(y: FrameUnknowns, frame: Frame, clip: Clip) -> Float[Array, "2 6"]:
    """The per-foot contact ``(fx, fy, fz, cop_x, cop_z, tau_y)`` of the unknowns."""
    _, force, cop3, tz = contact_state(y, frame, clip)
    return jnp.concatenate([force, cop3[:, [0, 2]], tz[:, None]], -1)


def generalized_residual(y: FrameUnknowns, frame: Frame, clip: Clip) -> Float[Array, " nc"]:
    """``M qdd + C + G - J_F^T F - J_tz^T tau_z - S^T tau`` in N / N m (Eq. 3 / 11)."""
    _, force, cop3, tz = contact_state(y, frame, clip)
    up = jnp.zeros(3).at[UP].set(1.0)
    moment = jnp.cross(cop3 - frame.origin, force) + tz[:, None] * up
    wrench = jnp.concatenate([force, moment], -1)  # (2, 6)
    q_contact = jnp.einsum("fcw,fw->c", frame.jac, wrench)
    return (frame.bias - q_contact).at[clip.actuated].add(-y.tau)


def physical_residual(y, frame: Frame, clip: Clip, cfg: SolverConfig):
    r = generalized_residual(y, frame, clip) / clip.row_scale
    return jnp.sqrt(cfg.lambda_physical) / cfg.sigma_physics * r


def dynamic_features(y: FrameUnknowns, frame: Frame, clip: Clip) -> Float[Array, " Dd"]:
    """Standardised (tau, chi) features of the unknowns (Eq. 14-17)."""
    tau = ft.torque_features(y.tau[clip.tau_features], clip.scales)
    chi = ft.contact_features(chi_of(y, frame, clip), frame.heading, frame.hip, clip.scales)
    return (jnp.concatenate([tau, chi]) - clip.dyn_mean) / clip.dyn_std


def prior_residual(y, frame: Frame, clip: Clip, cfg: SolverConfig):
    z = pca_mod.reconstruct(frame.pca, y.u)
    n_kin = frame.kin.shape[0]
    off = (dynamic_features(y, frame, clip) - z[n_kin:]) / jnp.sqrt(frame.pca.residual_variance)
    return jnp.sqrt(cfg.lambda_prior) * jnp.concatenate([gmm_mod.majorizer_residual(frame.gmm, y.u), off])


def data_residual(y, frame: Frame, clip: Clip, cfg: SolverConfig):
    z = pca_mod.reconstruct(frame.pca, y.u)
    n_kin = frame.kin.shape[0]
    return jnp.sqrt(2.0 * cfg.lambda_data) * (z[:n_kin] - frame.kin)


def friction_residual(y, frame: Frame, clip: Clip, cfg: SolverConfig):
    f_pts, _, cop3, tz = contact_state(y, frame, clip)
    pts = frame.points.at[..., UP].set(clip.cop_height[:, None])
    moment = jnp.cross(pts - cop3[:, None, :], f_pts).sum(1)  # (2, 3)
    s = clip.scales
    fs, ms = s.gravity * s.mass, s.gravity * s.mass * s.height
    free = jnp.sqrt(cfg.friction_alpha) * (tz - moment[:, UP]) / ms
    centre = moment[:, [0, 2]] / (fs * s.leg_length)
    c = frame.contact
    r = jnp.concatenate([free * c, (centre * c[:, None]).reshape(-1)])
    # feet without contact: keep COP and free moment defined
    rel = (y.cop - frame.hip[:, [0, 2]]) / s.leg_length
    idle = cfg.free_regulariser * (1.0 - c)
    reg = jnp.concatenate([(rel * idle[:, None]).reshape(-1), y.tz / ms * idle])
    return jnp.concatenate([jnp.sqrt(2.0 * cfg.lambda_friction) * r, reg])


def frame_residuals(y: FrameUnknowns, frame: Frame, clip: Clip, cfg: SolverConfig) -> dict[str, Array]:
    """Every per-frame term of Eq. 8 (the smoothness term couples frames; see below)."""
    return {
        "physical": physical_residual(y, frame, clip, cfg),
        "prior": prior_residual(y, frame, clip, cfg),
        "data": data_residual(y, frame, clip, cfg),
        "friction": friction_residual(y, frame, clip, cfg),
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
    "Clip", "Frame", "FrameUnknowns", "SolverConfig", "chi_of", "contact_state", "data_residual",
    "dynamic_features", "frame_residuals", "friction_residual", "generalized_residual",
    "physical_residual", "point_weights", "prior_residual", "smooth_residual",
]
