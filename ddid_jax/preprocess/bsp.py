"""Body segment parameter (BSP) optimisation: Lv, Chai & Xia (2016), Sec. 4, Eq. 3-4.

The measured ground reaction (force plates) and the kinematics over-determine the six root
(unactuated) rows of the equation of motion (Eq. 3). Eq. 4 uses that redundancy to adjust the
mass, centre of mass and inertia of every segment,

    min  w1 sum_{i=1..K} || (M qdd + C + G - J_F^T F - J_tz^T tau_z)_{1:6} ||^2
       + w2 sum_j ||I_j - I_j,init||^2 + w3 sum_j (m_j - m_j,init)^2 + w4 sum_j ||com_j - com_j,init||^2
    s.t. sum_j m_j = m_total,

over K equally spaced frames of a trial, solved with Levenberg-Marquardt; the parameters of a
subject are the average over its trials. The paper's weights are w1..w4 = 0.1, 10, 5, 10
(:class:`BSPConfig`).

Parametrisation (every body with mass, ``SegmentInit.body_ids``)
----------------------------------------------------------------
* masses: body ``j``'s mass fraction is ``lo_j + (hi_j - lo_j) sigmoid(theta_j + t)``, with
  the scalar ``t`` that makes the fractions sum to 1 (the sum is increasing in ``t``; found by
  bisection, differentiated by the implicit function theorem). The total is held *exactly*
  (the equality constraint of Eq. 4 holds by construction, no penalty) and every body stays
  within its anatomically plausible range by the parametrisation, not by clipping: ``[lo, hi]``
  is its share of its segment group's range in :func:`plausibility` (de Leva 1996 and
  Dempster 1955, +-35 %), widened to include the model's own value (:func:`mass_ranges`).
  ``theta`` has one gauge direction (adding a constant), which the damping handles.
  ``theta`` starts where the model's masses are. Without the bound a real-data fit can move
  mass between the segments near the root far outside both tables: the root rows alone barely
  separate them, and the Eq. 4 mass prior is too weak to stop it. A weak pull
  ``MASS_BOUND_PRIOR (theta - theta_init)^2`` keeps the optimum finite when the data push a
  mass against its bound (else Levenberg-Marquardt creeps toward an infinite ``theta``).
* centre of mass ``com = com_init + delta`` in the MuJoCo body frame (``mjx_model.body_ipos``).
* inertia in the body's *initial* principal frame (``mjx_model.body_iquat``, kept fixed):
  second moments ``Sigma = exp(s)`` (``Sigma_x = int x^2 dm`` ...) and principal moments
  ``(Sigma_y + Sigma_z, Sigma_x + Sigma_z, Sigma_x + Sigma_y)`` (``mjx_model.body_inertia``).
  Every ``Sigma_i > 0``, so the inertia is positive definite and satisfies the triangle
  inequality by construction, never by clipping. Since the frame is fixed,
  ``||I_j - I_j,init||_F`` equals the norm of the difference of the principal moments, the
  vector the inertia prior uses.

The fitted values are written with ``eqx.tree_at`` into ``mjx_model.body_mass``, ``body_ipos``,
``body_inertia`` and ``body_subtreemass`` (MJX ``com_pos`` and ``rne`` read the first three;
``body_subtreemass`` is read by ``subtree_vel`` only, kept consistent anyway); the host engine's C
model (``BodyModel.mj_model``) carries them from there.

Units of the terms (``BSPConfig.units``)
----------------------------------------
``"normalised"`` (default): every term is dimensionless, so the paper's weights compare like
with like across subjects and segments:

* root residual: force rows in % of body weight (100 F / (m g)), moment rows in % of body weight
  times :data:`MOMENT_LENGTH_M` = 1 m (100 M / (m g 1 m));
* mass: (m_j - m_j,init) / m_j,init; centre of mass: (com_j - com_j,init) / r_j with r_j the
  segment's initial radius of gyration sqrt(sum Sigma / m) (a few cm for a foot, ~20 cm for the
  torso); inertia: (I_j - I_j,init) / mean initial principal moment of the segment.

A 1 % BW residual on each of 30 frames then costs about as much (0.1 x 30 x 1 = 3) as a 10 %
change of every mass of a 12-body model (5 x 12 x 0.01 = 0.6) or COM shifts of 20 % of the
radii of gyration (10 x 12 x 3 x 0.04 = 14).

``"si"``: the paper's literal units (N, N m, kg, m, kg m^2). With the paper's weights they leave
the COMs practically free (10 x (0.1 m)^2 = 0.1 against residuals of ~10^4), so a real-data fit
moves COMs by decimetres and shrinks inertias, anatomically absurd, and converges poorly.
Identifiability (``tests/test_bsp.py``; contact made consistent with the model, masses perturbed
by up to +-20 %, K = 30) needs a weaker mass prior, w3 = 0.5 (with the paper's w1, w2, w4): the
paper's w3 = 5 pulls toward the perturbed start.

Rotational root rows are the generalised forces of the root's rotational coordinates (N m about
the root joint's axes), as in Eq. 4 ("the first six elements").

Frames
------
Only frames where the trial's ``measured`` is True for both feet are used (a foot loaded off the
plates, or a frame outside the GRF record, leaves the frame out), ``BSPConfig.edge_frames`` are
dropped at each end (finite-difference end effects), and K = ``BSPConfig.n_frames`` equally
spaced frames are taken from the rest. Residuals before/after are reported on the K fit frames
and on every valid frame.

Speed: for fixed kinematics the root rows are exactly linear in the bodies' inertial parameters
``(m, m c, J_origin)`` (:func:`ddid_jax.dynamics.host.inertial_regressor`), so the regressor of
the K frames is computed once on the host (MuJoCo C) and the Levenberg-Marquardt residual is a
small tensor contraction of it with the parametrised segments (:class:`RootRegressor`). The
solve compiles once per (number of bodies, K), in seconds, instead of differentiating MJX's
inverse dynamics (minutes of compile per model); residuals over whole trials are evaluated
on the host too (:func:`root_residuals`).
"""

from __future__ import annotations

import dataclasses
import re
from typing import Literal, NamedTuple, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float, Int

from ddid_jax.preprocess._common import require_trial_for_model
from ddid_jax.dynamics import host
from ddid_jax import dynamics
from ddid_jax.errors import InputError
from ddid_jax.dynamics.wrench import chi_to_wrench
from ddid_jax.io.records import TrialRecord
from ddid_jax.model.build import BodyModel
from ddid_jax.constants import STANDARD_GRAVITY

# ------------------------------------------------------------------------------------------------
# Configuration
# ------------------------------------------------------------------------------------------------
PAPER_WEIGHTS = (0.1, 10.0, 5.0, 10.0)
"""Eq. 4 weights (w1 root residual, w2 inertia, w3 mass, w4 centre of mass) of the paper."""


@dataclasses.dataclass(frozen=True)
class BSPConfig:
    """Settings of the Eq. 4 fit. The weights multiply squared norms (residuals carry sqrt(w)).

    Attributes:
        w_residual, w_inertia, w_mass, w_com: w1..w4 of Eq. 4 (paper: 0.1, 10, 5, 10).
        n_frames: K, equally spaced frames per trial (the paper gives no number). Default 100:
            with the regressor more frames cost nothing, and they lower the Eq. 5 force change a
            little against K = 30 (the tests use K = 30).
        edge_frames: frames dropped at each end of a trial before choosing the K frames.
        units: ``"normalised"`` (default) or ``"si"`` (the paper's literal units); module docstring.
        rtol, atol, max_steps: Levenberg-Marquardt stopping criteria.
        mass_ratio_tol: a subject is flagged when mean measured vertical force / (m g) differs from
            1 by more than this.
        spread_tol: a subject is flagged when a segment mass of a per-trial fit differs from the
            subject average by more than this fraction of it (segments of >= 2 % body mass).
        plausibility_band: relative band around the anatomical tables' mass fractions
            (:func:`plausibility`).
    """

    w_residual: float = PAPER_WEIGHTS[0]
    w_inertia: float = PAPER_WEIGHTS[1]
    w_mass: float = PAPER_WEIGHTS[2]
    w_com: float = PAPER_WEIGHTS[3]
    n_frames: int = 100
    edge_frames: int = 5
    units: Literal["normalised", "si"] = "normalised"
    rtol: float = 1e-6
    atol: float = 1e-6
    max_steps: int = 500  # cheap with the regressor; slow trials need a few hundred
    mass_ratio_tol: float = 0.05
    spread_tol: float = 0.25
    plausibility_band: float = 0.35

    def weights(self) -> jax.Array:
        return jnp.asarray([self.w_residual, self.w_inertia, self.w_mass, self.w_com], dtype=float)


# ------------------------------------------------------------------------------------------------
# Segment parameters and their parametrisation
# ------------------------------------------------------------------------------------------------
class SegmentInit(eqx.Module):
    """Initial segment parameters of the bodies with mass, and what is needed to write them back.

    ``inertia`` holds principal moments in the body's ``body_iquat`` frame, ``sigma`` the
    corresponding second moments (``Sigma_x = int x^2 dm``, floored at a tiny positive value).
    """

    body_ids: Int[Array, " n"]
    m_total: Float[Array, ""]
    mass: Float[Array, " n"]
    com: Float[Array, "n 3"]
    inertia: Float[Array, "n 3"]
    sigma: Float[Array, "n 3"]
    ancestors: Float[Array, "nbody nbody"]  # ancestors[a, b] = 1 if a is b or an ancestor of b
    radius: Float[Array, " n"]  # radius of gyration sqrt(sum Sigma / m) [m], the COM length scale
    inertia_mean: Float[Array, " n"]  # mean initial principal moment [kg m^2]
    frac_lo: Float[Array, " n"]  # plausible mass fraction range of each body (mass_ranges)
    frac_hi: Float[Array, " n"]


MASS_RANGE_MARGIN = 1.001
"""A body's mass range always includes the model's own value times / divided by this (a model
already outside the anatomical range may stay where it is, not move farther out)."""
MASS_BOUND_PRIOR = 1e-6
"""Weight of the pull of ``theta`` toward its start (module docstring)."""


class BSPParams(eqx.Module):
    """Unconstrained optimisation variables (module docstring)."""

    theta: Float[Array, " n"]  # m = m_total (lo + (hi - lo) sigmoid(theta + t)), sum(m) = m_total
    u_com: Float[Array, "n 3"]  # com = com_init + radius * u_com (radius of gyration units)
    log_sigma: Float[Array, "n 3"]  # second moments Sigma = exp(log_sigma)


def segment_init(model: BodyModel, reference_mass: np.ndarray | None = None) -> SegmentInit:
    """The model's current segment parameters (every body with mass > 0).

    The mass ranges (:func:`mass_ranges`) are built around the model's masses, and around
    ``reference_mass`` (same bodies) too when given: the identifiability check starts from
    perturbed masses of a subject whose own (unperturbed) masses must stay admissible.
    """
    mj = model.mj_model
    ids = np.array([i for i in range(1, mj.nbody) if mj.body_mass[i] > 0.0], dtype=np.int32)
    mx = model.mjx_model
    mass = np.asarray(mx.body_mass)[ids]
    inertia = np.asarray(mx.body_inertia)[ids]
    sx = 0.5 * (inertia[:, 1] + inertia[:, 2] - inertia[:, 0])
    sy = 0.5 * (inertia[:, 0] + inertia[:, 2] - inertia[:, 1])
    sz = 0.5 * (inertia[:, 0] + inertia[:, 1] - inertia[:, 2])
    sigma = np.stack([sx, sy, sz], axis=1)
    floor = 1e-9 * np.maximum(inertia.max(axis=1, keepdims=True), 1e-12)
    sigma = np.maximum(sigma, floor)
    anc = np.zeros((mj.nbody, mj.nbody))
    for b in range(mj.nbody):
        a = b
        while True:
            anc[a, b] = 1.0
            if a == 0:
                break
            a = int(mj.body_parentid[a])
    return SegmentInit(
        body_ids=jnp.asarray(ids),
        m_total=jnp.asarray(float(mass.sum())),
        mass=jnp.asarray(mass),
        com=jnp.asarray(np.asarray(mx.body_ipos)[ids]),
        inertia=jnp.asarray(_principal(sigma)),
        sigma=jnp.asarray(sigma),
        ancestors=jnp.asarray(anc),
        radius=jnp.asarray(np.sqrt(sigma.sum(axis=1) / mass)),
        inertia_mean=jnp.asarray(_principal(sigma).mean(axis=1)),
        **dict(zip(("frac_lo", "frac_hi"), map(jnp.asarray, _ranges([model.body_names[i] for i in ids], mass, reference_mass)))),
    )


def _ranges(names, mass, reference_mass):
    lo, hi = mass_ranges(names, mass)
    if reference_mass is not None:
        lo2, hi2 = mass_ranges(names, np.asarray(reference_mass, float))
        lo, hi = np.minimum(lo, lo2), np.maximum(hi, hi2)
    return lo, hi


def mass_ranges(names: Sequence[str], mass: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per body, the plausible range ``(lo, hi)`` of its mass fraction.

    A body's range is its share (by the given masses) of its segment group's range in
    :func:`plausibility`, widened to include the given value with the margin
    :data:`MASS_RANGE_MARGIN`; a body in no group gets ``[1/1.5, 1.5]`` times its value.
    """
    names = list(names)
    mass = np.asarray(mass, float)
    frac = mass / mass.sum()
    lo, hi = frac / 1.5, frac * 1.5
    for row in _group_rows(names, frac, frac):
        idx = [names.index(b) for b in row.bodies]
        g = frac[idx].sum()
        share = frac[idx] / g
        lo[idx] = min(row.low, g / MASS_RANGE_MARGIN) * share
        hi[idx] = max(row.high, g * MASS_RANGE_MARGIN) * share
    return lo, hi


def _principal(sigma):
    sx, sy, sz = sigma[..., 0], sigma[..., 1], sigma[..., 2]
    stack = jnp.stack if isinstance(sigma, jax.Array) else np.stack
    return stack([sy + sz, sx + sz, sx + sy], axis=-1)


def initial_params(init: SegmentInit) -> BSPParams:
    """The parameters that reproduce ``init`` exactly."""
    return BSPParams(
        theta=_theta_of(init, init.mass / init.m_total),
        u_com=jnp.zeros_like(init.com),
        log_sigma=jnp.log(init.sigma),
    )


def params_from_segments(init: SegmentInit, mass, com, inertia) -> BSPParams:
    """Parameters for given segment masses (summing to ``m_total``), COMs and principal moments.

    The masses must lie inside their ranges (``init.frac_lo``, ``frac_hi``).
    """
    mass = jnp.asarray(mass)
    inertia = jnp.asarray(inertia)
    sigma = 0.5 * (jnp.sum(inertia, axis=-1, keepdims=True) - 2.0 * inertia)
    frac = mass / jnp.sum(mass)
    out = (frac <= init.frac_lo) | (frac >= init.frac_hi)
    if bool(jnp.any(out)):
        raise InputError(
            f"segment masses out of the fit's plausible ranges at body indices {np.flatnonzero(np.asarray(out)).tolist()}"
        )
    return BSPParams(
        theta=_theta_of(init, frac),
        u_com=(jnp.asarray(com) - init.com) / init.radius[:, None],
        log_sigma=jnp.log(jnp.maximum(sigma, 1e-300)),
    )


class Segments(NamedTuple):
    """Segment parameters of the bodies ``SegmentInit.body_ids``."""

    mass: Float[Array, " n"]
    com: Float[Array, "n 3"]
    inertia: Float[Array, "n 3"]  # principal moments, body_iquat frame


def _theta_of(init: SegmentInit, frac):
    """``theta`` (with ``t = 0``) for mass fractions inside the ranges."""
    r = (frac - init.frac_lo) / (init.frac_hi - init.frac_lo)
    return jnp.log(r) - jnp.log1p(-r)


def _fractions(init: SegmentInit, theta):
    """Mass fractions in their ranges, summing to 1 (module docstring)."""
    lo, span = init.frac_lo, init.frac_hi - init.frac_lo

    def excess(t, th):
        return jnp.sum(lo + span * jax.nn.sigmoid(th + t)) - 1.0

    th = jax.lax.stop_gradient(theta)

    def bisect(_, ab):
        a, b = ab
        mid = 0.5 * (a + b)
        up = excess(mid, th) > 0
        return jnp.where(up, a, mid), jnp.where(up, mid, b)

    a, b = jax.lax.fori_loop(0, 80, bisect, (jnp.asarray(-60.0), jnp.asarray(60.0)))
    t0 = 0.5 * (a + b)
    slope = jnp.sum(span * jax.nn.sigmoid(th + t0) * (1.0 - jax.nn.sigmoid(th + t0)))
    # value t0; derivative -(d excess / d theta) / (d excess / d t) (implicit function theorem)
    t = t0 - (excess(t0, theta) - excess(t0, th)) / slope
    return lo + span * jax.nn.sigmoid(theta + t)


def segments(y: BSPParams, init: SegmentInit) -> Segments:
    """Masses (kg, summing to ``m_total``), COMs (m, body frame), principal moments (kg m^2)."""
    mass = init.m_total * _fractions(init, y.theta)
    com = init.com + init.radius[:, None] * y.u_com
    return Segments(mass, com, _principal(jnp.exp(y.log_sigma)))


def with_segments(model: BodyModel, init: SegmentInit, seg: Segments) -> BodyModel:
    """``model`` with the segment parameters ``seg`` in its MJX model (differentiable)."""
    mx = model.mjx_model
    ids = init.body_ids
    mass = mx.body_mass.at[ids].set(seg.mass)
    new = mx.replace(
        body_mass=mass,
        body_ipos=mx.body_ipos.at[ids].set(seg.com),
        body_inertia=mx.body_inertia.at[ids].set(seg.inertia),
        body_subtreemass=init.ancestors @ mass,
    )
    return eqx.tree_at(lambda b: b.mjx_model, model, new)


# ------------------------------------------------------------------------------------------------
# Frames
# ------------------------------------------------------------------------------------------------
class Frames(NamedTuple):
    """Kinematics and contact wrench of a set of frames (leading axis = frame)."""

    q: Float[Array, "K nc"]
    qd: Float[Array, "K nc"]
    qdd: Float[Array, "K nc"]
    wrench: dynamics.FootWrench


def valid_frames(trial: TrialRecord, edge_frames: int = 5) -> np.ndarray:
    """Indices of frames measured for both feet, ``edge_frames`` dropped at each end."""
    ok = np.asarray(trial.measured).all(axis=1)
    ok[: max(edge_frames, 0)] = False
    if edge_frames > 0:
        ok[-edge_frames:] = False
    return np.flatnonzero(ok)


def select_frames(trial: TrialRecord, n_frames: int, edge_frames: int = 5) -> np.ndarray:
    """K equally spaced frames among :func:`valid_frames` (fewer only if fewer exist)."""
    idx = valid_frames(trial, edge_frames)
    if idx.size == 0:
        raise InputError(f"trial {trial.name}: no frame is measured for both feet")
    if idx.size <= n_frames:
        return idx
    pick = np.round(np.linspace(0, idx.size - 1, n_frames)).astype(int)
    return idx[pick]


def trial_frames(trial: TrialRecord, index: np.ndarray, wrench: dynamics.FootWrench | None = None) -> Frames:
    """:class:`Frames` of ``trial`` at ``index`` (measured contact unless ``wrench`` is given)."""
    if wrench is None:
        wrench = chi_to_wrench(trial.chi[index], trial.cop_height)
    return Frames(jnp.asarray(trial.q[index]), jnp.asarray(trial.qd[index]), jnp.asarray(trial.qdd[index]), wrench)



# ------------------------------------------------------------------------------------------------
# Eq. 4 residual terms, fn(y, args)
# ------------------------------------------------------------------------------------------------
class RootRegressor(eqx.Module):
    """The root rows of Eq. 3 at K frames as an exact linear function of the segment parameters.

    ``rows(pi) = r0 + Y (pi - pi0)`` (:mod:`ddid_jax.dynamics.host`): ``pi`` are the bodies'
    ten inertial parameters ``(m, m c, J_origin)`` in body frame; ``r0`` the root rows (contact
    included) with the initial parameters ``pi0``; ``iquat_rot`` the fixed principal frames.
    """

    Y: Float[Array, "K nr n 10"]
    r0: Float[Array, "K nr"]
    pi0: Float[Array, "n 10"]
    iquat_rot: Float[Array, "n 3 3"]


def root_regressor(model: BodyModel, init: SegmentInit, frames: Frames) -> RootRegressor:
    """:class:`RootRegressor` of ``model`` at ``frames`` (host, MuJoCo C; no compile)."""
    q, qd, qdd = (np.asarray(a, np.float64) for a in (frames.q, frames.qd, frames.qdd))
    lifted = host.lift(model, q, qd, qdd)
    ids = np.asarray(init.body_ids)
    Y = host.inertial_regressor(model, q, qd, qdd, ids, rows=np.asarray(model.root_index), lifted=lifted)
    r0 = root_residuals(model, frames, lifted=lifted)
    iquat = np.asarray(model.mjx_model.body_iquat, np.float64)[ids]
    pi0 = host.body_pi(np.asarray(init.mass), np.asarray(init.com), np.asarray(init.inertia), iquat)
    rot = np.stack([_quat_mat(qt) for qt in iquat])
    return RootRegressor(jnp.asarray(Y), jnp.asarray(r0), jnp.asarray(pi0), jnp.asarray(rot))


def _quat_mat(qt):
    import mujoco

    r = np.empty(9)
    mujoco.mju_quat2Mat(r, np.asarray(qt, np.float64))
    return r.reshape(3, 3)


def segment_pi(seg: Segments, iquat_rot: Float[Array, "n 3 3"]) -> Float[Array, "n 10"]:
    """Body-frame inertial parameters ``(m, m c, J_origin (xx, yy, zz, xy, xz, yz))`` (JAX)."""
    m, c = seg.mass, seg.com
    Jc = jnp.einsum("nij,nj,nkj->nik", iquat_rot, seg.inertia, iquat_rot)
    cc = jnp.sum(c * c, axis=-1)
    J = Jc + m[:, None, None] * (cc[:, None, None] * jnp.eye(3) - c[:, :, None] * c[:, None, :])
    six = jnp.stack([J[:, 0, 0], J[:, 1, 1], J[:, 2, 2], J[:, 0, 1], J[:, 0, 2], J[:, 1, 2]], axis=-1)
    return jnp.concatenate([m[:, None], m[:, None] * c, six], axis=-1)


class BSPArgs(eqx.Module):
    """Data of the Eq. 4 objective: initial segments, the frames' root regressor, the weights."""

    init: SegmentInit
    regressor: RootRegressor
    weights: Float[Array, " 4"]  # w1..w4
    scales: "TermScales"


def root_rows(model: BodyModel, frames: Frames) -> Float[Array, "K nr"]:
    """Root rows of ``M qdd + C + G - J_F^T F - J_tz^T tau_z`` per frame (MJX, vmapped; traceable)."""
    return jax.vmap(lambda q, qd, qdd, w: dynamics.inverse_dynamics(model, q, qd, qdd, w).root_residual)(
        frames.q, frames.qd, frames.qdd, frames.wrench
    )


def root_residual_term(y: BSPParams, args: BSPArgs) -> Float[Array, "K nr"]:
    """sqrt(w1) x root residual of Eq. 3 at the K frames, with the segments of ``y`` (exact)."""
    reg = args.regressor
    pi = segment_pi(segments(y, args.init), reg.iquat_rot)
    rows = reg.r0 + jnp.einsum("krne,ne->kr", reg.Y, pi - reg.pi0)
    return jnp.sqrt(args.weights[0]) * rows * args.scales.root


def inertia_prior_term(y: BSPParams, args: BSPArgs) -> Float[Array, "n 3"]:
    """sqrt(w2) (I_j - I_j,init), principal moments in the fixed initial principal frame."""
    d = segments(y, args.init).inertia - args.init.inertia
    return jnp.sqrt(args.weights[1]) * d * args.scales.inertia[:, None]


def mass_prior_term(y: BSPParams, args: BSPArgs) -> Float[Array, " n"]:
    """sqrt(w3) (m_j - m_j,init)."""
    d = segments(y, args.init).mass - args.init.mass
    return jnp.sqrt(args.weights[2]) * d * args.scales.mass


def bound_prior_term(y: BSPParams, args: BSPArgs) -> Float[Array, " n"]:
    """sqrt(MASS_BOUND_PRIOR) (theta - theta_init): keeps a mass pushed against its bound finite."""
    d = y.theta - _theta_of(args.init, args.init.mass / args.init.m_total)
    return jnp.sqrt(MASS_BOUND_PRIOR) * (d - jnp.mean(d))  # the gauge direction costs nothing


def com_prior_term(y: BSPParams, args: BSPArgs) -> Float[Array, "n 3"]:
    """sqrt(w4) (com_j - com_j,init)."""
    d = args.init.radius[:, None] * y.u_com
    return jnp.sqrt(args.weights[3]) * d * args.scales.com[:, None]


def bsp_residuals(y: BSPParams, args: BSPArgs) -> dict[str, jax.Array]:
    """All Eq. 4 terms; ``sum of squares`` of the leaves is the objective."""
    return {
        "root": root_residual_term(y, args),
        "inertia": inertia_prior_term(y, args),
        "mass": mass_prior_term(y, args),
        "com": com_prior_term(y, args),
        "mass_bound": bound_prior_term(y, args),
    }


class TermScales(eqx.Module):
    """Factors that make each Eq. 4 term dimensionless (all ones for ``"si"``)."""

    root: Float[Array, " nr"]
    mass: Float[Array, " n"]
    com: Float[Array, " n"]
    inertia: Float[Array, " n"]


MOMENT_LENGTH_M = 1.0
"""Length that turns a root moment into a force for the ``"normalised"`` units (1 m)."""


def term_scales(model: BodyModel, init: SegmentInit, units: str) -> TermScales:
    """Per-term factors for ``BSPConfig.units`` (module docstring)."""
    nr = len(model.root_index)
    n = int(init.mass.shape[0])
    if units == "si":
        return TermScales(jnp.ones(nr), jnp.ones(n), jnp.ones(n), jnp.ones(n))
    if units == "normalised":
        bw = model.mass * float(np.linalg.norm(model.gravity))
        kinds = [model.coordinate_kinds[i] for i in model.root_index]
        root = np.array([100.0 / (bw if k == "translational" else bw * MOMENT_LENGTH_M) for k in kinds])
        return TermScales(jnp.asarray(root), 1.0 / init.mass, 1.0 / init.radius, 1.0 / init.inertia_mean)
    raise ValueError(f"units must be 'normalised' or 'si', got {units!r}")


@eqx.filter_jit
def solve_bsp(y0: BSPParams, args: BSPArgs, solver: optx.AbstractLeastSquaresSolver, max_steps: int):
    """Levenberg-Marquardt on :func:`bsp_residuals` (jitted; ``throw=False``, result as data)."""
    sol = optx.least_squares(bsp_residuals, solver, y0, args, max_steps=max_steps, throw=False)
    return sol.value, sol.result, sol.stats["num_steps"]


def root_residuals(model: BodyModel, frames: Frames, *, lifted: host.Lifted | None = None) -> np.ndarray:
    """Root rows at every frame of ``frames`` (host array; MuJoCo C, :mod:`~ddid_jax.dynamics.host`)."""
    q, qd, qdd = (np.asarray(a, np.float64) for a in (frames.q, frames.qd, frames.qdd))
    lifted = host.lift(model, q, qd, qdd) if lifted is None else lifted
    w = frames.wrench
    gen = host.generalized_forces(
        model, q, qd, qdd, np.asarray(w.force), np.asarray(w.cop), np.asarray(w.free_moment), lifted=lifted
    )
    return gen[:, np.asarray(model.root_index)]


# ------------------------------------------------------------------------------------------------
# Fits
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ResidualStats:
    """RMS of the root residual over frames: force rows (N, % BW) and moment rows (N m)."""

    force_rms_n: float
    moment_rms_n_m: float
    force_rms_pct_bw: float
    frames: int


def residual_stats(model: BodyModel, rows: np.ndarray) -> ResidualStats:
    """RMS of the root rows ``rows`` (T, nr) of Eq. 3: force (N) and moment (N m) parts, the
    force as % of body weight, and the number of frames."""
    kinds = [model.coordinate_kinds[i] for i in model.root_index]
    f = rows[:, [k == "translational" for k in kinds]]
    m = rows[:, [k == "rotational" for k in kinds]]
    bw = model.mass * float(np.linalg.norm(model.gravity))
    frms = float(np.sqrt(np.mean(np.sum(f**2, axis=1))))
    mrms = float(np.sqrt(np.mean(np.sum(m**2, axis=1))))
    return ResidualStats(frms, mrms, 100.0 * frms / bw, int(rows.shape[0]))


@dataclasses.dataclass(frozen=True)
class TrialFit:
    """Eq. 4 fit of one trial (or of pooled trials: ``name`` joins them with '+')."""

    name: str
    mass: np.ndarray  # (n,) kg
    com: np.ndarray  # (n, 3) m, body frame
    inertia: np.ndarray  # (n, 3) kg m^2, principal moments in the body_iquat frame
    fit_frames: np.ndarray  # indices into the trial
    before_fit: ResidualStats  # on the K fit frames, original parameters
    after_fit: ResidualStats
    before_all: ResidualStats | None  # every valid frame (None for synthetic wrenches)
    after_all: ResidualStats | None
    result: str  # optimistix RESULTS message ("" when successful)
    success: bool
    num_steps: int
    plate_weight_ratio: float  # mean measured vertical force over whole cycles / (m g)


@dataclasses.dataclass(frozen=True)
class BSPFit:
    """Subject fit: averaged segment parameters, per-trial fits, consistency flags."""

    subject: str
    body_names: tuple[str, ...]
    mass_init: np.ndarray
    com_init: np.ndarray
    inertia_init: np.ndarray
    mass: np.ndarray
    com: np.ndarray
    inertia: np.ndarray
    trials: tuple[TrialFit, ...]
    mass_spread: np.ndarray  # (n,) max |per-trial - average| / average
    flags: tuple[str, ...]
    model: BodyModel  # the subject's model with the averaged parameters (MJX side)

    @property
    def flagged(self) -> bool:
        return bool(self.flags)

    def segment_masses(self) -> dict[str, float]:
        return {n: float(m) for n, m in zip(self.body_names, self.mass)}


class StoredFit(NamedTuple):
    """The part of a :class:`BSPFit` that the database keeps (``bsp_fit_json``), enough for
    :func:`plausibility`."""

    body_names: tuple[str, ...]
    mass: np.ndarray
    mass_init: np.ndarray


def make_solver(config: BSPConfig) -> optx.LevenbergMarquardt:
    return optx.LevenbergMarquardt(rtol=config.rtol, atol=config.atol)


def plate_weight_ratio(trial: TrialRecord, mass_kg: float, g: float = STANDARD_GRAVITY) -> float:
    """Mean measured vertical force (both feet) / (m g) over whole gait cycles.

    Cycles run from the first to the last touch-down of the foot with the most touch-downs (>= 2)
    inside the frames measured for both feet; otherwise every such frame is used. Over whole
    cycles the mean vertical acceleration of the centre of mass is ~0, so the ratio is ~1 when
    the stated mass and the plates agree.
    """
    ok = np.asarray(trial.measured).all(axis=1)
    fy = np.asarray(trial.chi)[:, :, 1].sum(axis=1)
    contact = np.asarray(trial.contact) & ok[:, None]
    best = None
    for k in range(2):
        c = contact[:, k].astype(int)
        strikes = np.flatnonzero(np.diff(c) == 1) + 1
        if strikes.size >= 2 and (best is None or strikes.size > best.size):
            best = strikes
    if best is not None:
        sel = np.arange(best[0], best[-1])
        sel = sel[ok[sel]]
    else:
        sel = np.flatnonzero(ok)
    return float(np.mean(fy[sel]) / (mass_kg * g)) if sel.size else float("nan")


def fit_frames(
    model: BodyModel,
    frames: Frames,
    config: BSPConfig = BSPConfig(),
    init: SegmentInit | None = None,
    y0: BSPParams | None = None,
) -> tuple[Segments, str, bool, int]:
    """Solve Eq. 4 on ``frames``; returns (segments, result message, success, steps)."""
    init = segment_init(model) if init is None else init
    args = BSPArgs(init, root_regressor(model, init, frames), config.weights(), term_scales(model, init, config.units))
    y0 = initial_params(init) if y0 is None else y0
    y, result, steps = solve_bsp(y0, args, make_solver(config), config.max_steps)
    ok = bool(result == optx.RESULTS.successful)
    msg = "" if ok else str(optx.RESULTS[result])
    return jax.tree.map(np.asarray, segments(y, init)), msg, ok, int(steps)


def fit_trial(
    model: BodyModel,
    trial: TrialRecord,
    config: BSPConfig = BSPConfig(),
    *,
    wrench: dynamics.FootWrench | None = None,
    init: SegmentInit | None = None,
    stated_mass_kg: float | None = None,
) -> TrialFit:
    """Eq. 4 on K equally spaced frames of one trial.

    ``wrench`` (all T frames) replaces the measured contact (synthetic tests); residuals over all
    valid frames are only reported for the measured contact. ``stated_mass_kg`` (default: the
    model's mass) is what the plates are compared with (``plate_weight_ratio``).
    """
    require_trial_for_model(model, trial)
    init = segment_init(model) if init is None else init
    idx = select_frames(trial, config.n_frames, config.edge_frames)
    w_fit = None if wrench is None else jax.tree.map(lambda a: jnp.asarray(a)[idx], wrench)
    frames = trial_frames(trial, idx, w_fit)
    seg, msg, ok, steps = fit_frames(model, frames, config, init)
    fitted = with_segments(model, init, Segments(*map(jnp.asarray, seg)))
    before_fit = residual_stats(model, root_residuals(model, frames))
    after_fit = residual_stats(model, root_residuals(fitted, frames))
    before_all = after_all = None
    if wrench is None:
        every = trial_frames(trial, valid_frames(trial, config.edge_frames))
        before_all = residual_stats(model, root_residuals(model, every))
        after_all = residual_stats(model, root_residuals(fitted, every))
    return TrialFit(
        name=trial.name,
        mass=seg.mass,
        com=seg.com,
        inertia=seg.inertia,
        fit_frames=idx,
        before_fit=before_fit,
        after_fit=after_fit,
        before_all=before_all,
        after_all=after_all,
        result=msg,
        success=ok,
        num_steps=steps,
        plate_weight_ratio=plate_weight_ratio(
            trial, model.mass if stated_mass_kg is None else stated_mass_kg, float(np.linalg.norm(model.gravity))
        ),
    )


def fit_subject(
    model: BodyModel,
    trials: Sequence[TrialRecord],
    config: BSPConfig = BSPConfig(),
    *,
    subject: str = "",
    stated_mass_kg: float | None = None,
) -> BSPFit:
    """The paper's procedure: fit every trial separately (K frames each), average the parameters.

    The average of per-trial masses keeps the total (each sums to m_total) and the average of
    principal moments keeps the triangle inequality (it is linear). Flags: a trial whose plates
    disagree with the stated mass (``plate_weight_ratio`` off by more than
    ``config.mass_ratio_tol``), a solve that did not succeed, and segment masses (>= 2 % of body
    mass) whose per-trial fits differ from the average by more than ``config.spread_tol``.
    """
    if not trials:
        raise InputError(f"subject {subject or model.name}: no trials to fit")
    init = segment_init(model)
    fits = tuple(fit_trial(model, t, config, init=init, stated_mass_kg=stated_mass_kg) for t in trials)
    return _combine(model, init, fits, config, subject or trials[0].subject)


def fit_subject_pooled(
    model: BodyModel,
    trials: Sequence[TrialRecord],
    config: BSPConfig = BSPConfig(),
    *,
    subject: str = "",
) -> BSPFit:
    """Variant: one Eq. 4 solve on the K frames of every trial together."""
    if not trials:
        raise InputError(f"subject {subject or model.name}: no trials to fit")
    for t in trials:
        require_trial_for_model(model, t)
    init = segment_init(model)
    idx = [select_frames(t, config.n_frames, config.edge_frames) for t in trials]
    parts = [trial_frames(t, i) for t, i in zip(trials, idx)]
    frames = jax.tree.map(lambda *a: jnp.concatenate(a, axis=0), *parts)
    seg, msg, ok, steps = fit_frames(model, frames, config, init)
    fitted = with_segments(model, init, Segments(*map(jnp.asarray, seg)))
    every = [trial_frames(t, valid_frames(t, config.edge_frames)) for t in trials]
    every = jax.tree.map(lambda *a: jnp.concatenate(a, axis=0), *every)
    fit = TrialFit(
        name="+".join(t.name for t in trials),
        mass=seg.mass,
        com=seg.com,
        inertia=seg.inertia,
        fit_frames=np.concatenate(idx),
        before_fit=residual_stats(model, root_residuals(model, frames)),
        after_fit=residual_stats(model, root_residuals(fitted, frames)),
        before_all=residual_stats(model, root_residuals(model, every)),
        after_all=residual_stats(model, root_residuals(fitted, every)),
        result=msg,
        success=ok,
        num_steps=steps,
        plate_weight_ratio=float(
            np.mean([plate_weight_ratio(t, model.mass, float(np.linalg.norm(model.gravity))) for t in trials])
        ),
    )
    return _combine(model, init, (fit,), config, subject or trials[0].subject)


def _combine(model, init, fits, config, subject) -> BSPFit:
    mass = np.mean([f.mass for f in fits], axis=0)
    com = np.mean([f.com for f in fits], axis=0)
    inertia = np.mean([f.inertia for f in fits], axis=0)
    spread = np.max([np.abs(f.mass - mass) / mass for f in fits], axis=0)
    names = tuple(model.body_names[int(i)] for i in np.asarray(init.body_ids))
    flags = []
    for f in fits:
        r = f.plate_weight_ratio
        if np.isfinite(r) and abs(r - 1.0) > config.mass_ratio_tol:
            flags.append(f"{f.name}: mean measured vertical force is {r:.3f} x m g (stated mass inconsistent with the plates)")
        if not f.success:
            flags.append(f"{f.name}: solver did not succeed ({f.result})")
    big = np.asarray(init.mass) >= 0.02 * float(init.m_total)
    if len(fits) > 1:
        for j in np.flatnonzero(big & (spread > config.spread_tol)):
            flags.append(f"{names[j]}: per-trial masses differ from their mean by up to {100 * spread[j]:.0f} %")
    fitted = with_segments(model, init, Segments(jnp.asarray(mass), jnp.asarray(com), jnp.asarray(inertia)))
    return BSPFit(
        subject=subject,
        body_names=names,
        mass_init=np.asarray(init.mass),
        com_init=np.asarray(init.com),
        inertia_init=np.asarray(init.inertia),
        mass=mass,
        com=com,
        inertia=inertia,
        trials=tuple(fits),
        mass_spread=spread,
        flags=tuple(flags),
        model=fitted,
    )


# ------------------------------------------------------------------------------------------------
# Model-consistent contact (identifiability tests)
# ------------------------------------------------------------------------------------------------
def required_wrench(model: BodyModel, frames: Frames) -> tuple[np.ndarray, np.ndarray]:
    """Total external wrench per frame (force, moment about the world origin) zeroing the root rows.

    The root coordinates move the whole body rigidly, so the root rows of any external wrench
    depend only on its total force F and moment M_O and linearly: root(w) = r0 - B [F; M_O].
    ``B`` is read off :func:`root_residuals` (one lift of the motion for all of them) with unit
    wrenches on the right foot: unit forces at the origin, force couples for the horizontal
    moments and the free moment for the vertical one. Then [F; M_O] = B^-1 r0 frame by frame.
    """
    up = model.up_axis
    t = int(frames.q.shape[0])
    lifted = host.lift(model, *(np.asarray(a, np.float64) for a in (frames.q, frames.qd, frames.qdd)))
    zeros = dynamics.FootWrench(jnp.zeros((t, 2, 3)), jnp.zeros((t, 2, 3)), jnp.zeros((t, 2)))

    def rows(force=None, point=None, tau=0.0):
        f = np.zeros((t, 2, 3))
        c = np.zeros((t, 2, 3))
        tz = np.zeros((t, 2))
        if force is not None:
            f[:, 0] = force
        if point is not None:
            c[:, 0] = point
        tz[:, 0] = tau
        w = dynamics.FootWrench(jnp.asarray(f), jnp.asarray(c), jnp.asarray(tz))
        return root_residuals(model, frames._replace(wrench=w), lifted=lifted)

    r0 = root_residuals(model, frames._replace(wrench=zeros), lifted=lifted)
    eye = np.eye(3)
    cols = [r0 - rows(force=eye[b]) for b in range(3)]  # B columns of F_x, F_y, F_z
    for a in range(3):
        if a == up:
            cols.append(r0 - rows(tau=1.0))
        else:  # unit force along e_b at e_c minus the same at the origin: moment e_c x e_b = +e_a
            b, c = (a + 2) % 3, (a + 1) % 3
            cols.append((r0 - rows(force=eye[b], point=eye[c])) - cols[b])
    basis = np.stack(cols, axis=-1)  # (T, nr, 6)
    w = np.linalg.solve(basis, r0[..., None])[..., 0]
    return w[:, :3], w[:, 3:]


def consistent_wrench(
    model: BodyModel,
    trial: TrialRecord,
    *,
    right_share: float = 0.5,
) -> dynamics.FootWrench:
    """Contact for every frame of ``trial`` that makes the model's root rows exactly zero.

    From the required total force F and moment M (:func:`required_wrench`), with +Y up and the
    floor at height h = ``cop_height``: a foot carrying (F, M) alone has its COP at
    ``cop_x = (M_z + h F_x) / F_y``, ``cop_z = (h F_z - M_x) / F_y`` and the free moment
    ``tau = M_y - (cop x F)_y`` (then cop x F + tau e_y = M exactly).

    Single support (``trial.contact``): the whole wrench on the stance foot. Double support:
    ``right_share`` of the force on the right foot; the left foot's COP is its measured COP (under
    the foot), with no free moment; the right foot takes the rest of the moment as above. Flight:
    the whole wrench on the right foot (kinematics are rarely exactly ballistic).
    """
    require_trial_for_model(model, trial)
    frames = trial_frames(trial, np.arange(trial.n_frames))
    force, moment = required_wrench(model, frames)
    t = force.shape[0]
    h = np.asarray(trial.cop_height, float)
    measured_cop = np.asarray(frames.wrench.cop)
    f_out = np.zeros((t, 2, 3))
    c_out = measured_cop.copy()
    tz = np.zeros((t, 2))
    contact = np.asarray(trial.contact)

    def place(F, M, hh):
        c = np.array([(M[2] + hh * F[0]) / F[1], hh, (hh * F[2] - M[0]) / F[1]])
        return c, M[1] - np.cross(c, F)[1]

    for i in range(t):
        F, M = force[i], moment[i]
        if contact[i].all():
            fl = (1.0 - right_share) * F
            cl = measured_cop[i, 1]
            f_out[i, 1] = fl
            f_out[i, 0] = F - fl
            c_out[i, 0], tz[i, 0] = place(F - fl, M - np.cross(cl, fl), h[0])
        else:
            k = 1 if (contact[i, 1] and not contact[i, 0]) else 0
            f_out[i, k] = F
            c_out[i, k], tz[i, k] = place(F, M, h[k])
    return dynamics.FootWrench(jnp.asarray(f_out), jnp.asarray(c_out), jnp.asarray(tz))


def perturbed_masses(init: SegmentInit, fraction: float, seed: int) -> np.ndarray:
    """Segment masses scaled by seeded factors in [1 - fraction, 1 + fraction], total kept.

    The factors are drawn uniformly, then the masses are renormalised to ``m_total`` (so the
    realised change of a segment is within about +-fraction of its mass).
    """
    rng = np.random.default_rng(seed)
    m = np.asarray(init.mass) * (1.0 + rng.uniform(-fraction, fraction, np.asarray(init.mass).shape))
    return m * float(init.m_total) / m.sum()


# ------------------------------------------------------------------------------------------------
# Anatomical plausibility (de Leva 1996 and Dempster 1955)
# ------------------------------------------------------------------------------------------------
DEMPSTER_WINTER: dict[str, float] = {
    "pelvis": 0.142, "trunk+head": 0.081 + 0.216 + 0.139, "thigh": 0.100, "shank": 0.0465,
    "foot": 0.0145, "upper_arm": 0.028, "forearm": 0.016, "hand": 0.006,
}
"""Dempster's (1955) segment mass fractions as tabulated by Winter (2009, *Biomechanics and Motor
Control of Human Movement*, Table 4.1): pelvis (L4-L5 to the greater trochanter), head and neck +
thorax + abdomen as the trunk, leg as the shank. They sum to 1."""


def _de_leva_groups() -> dict[str, tuple[float, tuple[str, ...]]]:
    """Segment group -> (de Leva mass fraction, regexes of body names); limbs per side."""
    from ddid_jax.model.skeleton import DE_LEVA_MALE as t

    trunk = t["head"].mass_fraction + t["upper_trunk"].mass_fraction + t["middle_trunk"].mass_fraction
    return {
        "pelvis": (t["lower_trunk"].mass_fraction, (r"^pelvis$",)),
        "trunk+head": (trunk, (r"^torso$", r"^thorax$", r"^head$", r"^clavicle_[rl]$", r"^scapula_[rl]$")),
        "thigh": (t["thigh"].mass_fraction, (r"^femur_{s}$",)),
        "shank": (t["shank"].mass_fraction, (r"^tibia_{s}$", r"^patella_{s}$")),
        "foot": (t["foot"].mass_fraction, (r"^talus_{s}$", r"^calcn_{s}$", r"^toes_{s}$")),
        "upper_arm": (t["upper_arm"].mass_fraction, (r"^humerus_{s}$",)),
        "forearm": (t["forearm"].mass_fraction, (r"^ulna_{s}$", r"^radius_{s}$")),
        "hand": (t["hand"].mass_fraction, (r"^hand_{s}$",)),
    }


@dataclasses.dataclass(frozen=True)
class PlausibilityRow:
    """One segment group's mass fraction against two anthropometric tables.

    The plausible range is ``[(1 - band) min(tables), (1 + band) max(tables)]``: the tables
    define the trunk and pelvis differently (de Leva's pelvis is his lower trunk, 11.2 %;
    Dempster's reaches L4-L5, 14.2 %), as do the OpenSim models, so the range spans both.
    """

    segment: str  # e.g. "thigh_r", "pelvis"
    bodies: tuple[str, ...]
    table_fraction: float  # de Leva 1996, male; trunk absorbs the missing arms (HAT models)
    init_fraction: float
    fitted_fraction: float
    band: float  # relative tolerance
    dempster_fraction: float = float("nan")  # Dempster 1955 (Winter 2009); same grouping

    @property
    def low(self) -> float:
        return (1.0 - self.band) * float(np.nanmin([self.table_fraction, self.dempster_fraction]))

    @property
    def high(self) -> float:
        return (1.0 + self.band) * float(np.nanmax([self.table_fraction, self.dempster_fraction]))

    def _outside(self, x: float) -> float:
        return max(self.low - x, x - self.high, 0.0)

    @property
    def within(self) -> bool:
        return self._outside(self.fitted_fraction) == 0.0

    @property
    def init_within(self) -> bool:
        return self._outside(self.init_fraction) == 0.0

    @property
    def stays(self) -> bool:
        """Within the range after the fit, or (a model already outside it) no farther out."""
        tol = (MASS_RANGE_MARGIN - 1.0) * self.init_fraction + 1e-12
        return self.within or self._outside(self.fitted_fraction) <= self._outside(self.init_fraction) + tol


def _group_rows(names: Sequence[str], init_frac: np.ndarray, frac: np.ndarray, band: float | None = None) -> list[PlausibilityRow]:
    band = BSPConfig.plausibility_band if band is None else band
    names = list(names)
    rows: list[tuple[str, float, float, list[int]]] = []
    missing = np.zeros(2)
    for group, (table, patterns) in _de_leva_groups().items():
        sides = ("r", "l") if any("{s}" in p for p in patterns) else ("",)
        for s in sides:
            pats = [re.compile(p.format(s=s)) for p in patterns]
            hit = [j for j, n in enumerate(names) if any(p.match(n) for p in pats)]
            label = f"{group}_{s}" if s else group
            if hit:
                rows.append((label, table, DEMPSTER_WINTER[group], hit))
            else:
                missing += (table, DEMPSTER_WINTER[group])
    # skeleton44 naming: forearm "radius_<s>" alone and hands match already; HAT: arms missing.
    out = []
    for label, table, dem, hit in rows:
        if label == "trunk+head":
            table, dem = table + missing[0], dem + missing[1]
        out.append(
            PlausibilityRow(
                segment=label,
                bodies=tuple(names[j] for j in hit),
                table_fraction=float(table),
                init_fraction=float(np.sum(init_frac[hit])),
                fitted_fraction=float(np.sum(frac[hit])),
                band=band,
                dempster_fraction=float(dem),
            )
        )
    return out


def plausibility(fit: BSPFit, band: float | None = None) -> list[PlausibilityRow]:
    """Fitted segment mass fractions against de Leva (1996) Table 4 (male) and Dempster (1955,
    via Winter 2009 Table 4.1), relative ``band`` (:class:`PlausibilityRow`).

    Bodies are grouped by name (OpenSim conventions and the 44-DOF skeleton); segment groups a
    model lacks (a HAT model has no arm bodies) add their table fractions to the trunk. The
    default band is ``BSPConfig.plausibility_band`` (+-35 %).
    """
    total = float(np.sum(fit.mass))
    return _group_rows(fit.body_names, np.asarray(fit.mass_init) / total, np.asarray(fit.mass) / total, band)


__all__ = [
    "DEMPSTER_WINTER",
    "MASS_BOUND_PRIOR",
    "MASS_RANGE_MARGIN",
    "PAPER_WEIGHTS",
    "BSPArgs",
    "BSPConfig",
    "BSPFit",
    "BSPParams",
    "Frames",
    "PlausibilityRow",
    "ResidualStats",
    "SegmentInit",
    "Segments",
    "TrialFit",
    "bsp_residuals",
    "com_prior_term",
    "consistent_wrench",
    "fit_frames",
    "fit_subject",
    "fit_subject_pooled",
    "fit_trial",
    "inertia_prior_term",
    "initial_params",
    "mass_prior_term",
    "mass_ranges",
    "bound_prior_term",
    "params_from_segments",
    "perturbed_masses",
    "plate_weight_ratio",
    "plausibility",
    "required_wrench",
    "residual_stats",
    "root_residual_term",
    "root_residuals",
    "root_regressor",
    "root_rows",
    "RootRegressor",
    "segment_pi",
    "StoredFit",
    "term_scales",
    "TermScales",
    "segment_init",
    "segments",
    "select_frames",
    "solve_bsp",
    "trial_frames",
    "valid_frames",
    "with_segments",
]
