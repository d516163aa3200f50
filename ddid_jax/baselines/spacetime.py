"""Spacetime optimisation baseline (Lv, Chai & Xia 2016, Sec. 7.2.3; Witkin & Kass 1988, Cohen 1992).

The paper: "we minimize the deviation from prerecorded kinematic motion data as well as the sum
of the squared torques. This optimization is subject to foot-ground contact constraints, friction
limit constraints, and the discretization of physics constraints determined by a finite
difference scheme. We use backward difference to compute joint velocities and use central
difference to compute joint accelerations. We follow a standard approach of representing q^t
using cubic B-splines. We solve the optimization problem using sequential quadratic programming
(SQP), where each iteration solves a quadratic programming subproblem."

What is optimised here, per clip of ``T`` frames at time step ``h``:

* **Motion.** ``q_t = q_in,t + dq_t``, the deviation ``dq(t)`` the uniform cubic B-spline with a
  knot at every frame that interpolates its knot values ``dq_{-1} .. dq_T`` (one ghost knot beyond
  each end, so that every frame's differences are defined). Physics is discretised by finite
  differences of the knot values, as in the paper: velocities add the backward difference
  ``(dq_t - dq_{t-1}) / h`` and accelerations the central difference ``(dq_{t+1} - 2 dq_t +
  dq_{t-1}) / h^2`` of the deviation to the input's own (choice: the paper differences the
  whole ``q``; differencing only the deviation keeps the input's derivatives, which every other
  method and the ground truth use, so that the comparison measures the method and not the
  difference scheme). Because the objective sees the spline only at its knots, the unknowns are
  the knot values themselves (the B-spline's control points are a fixed invertible linear map of
  them, the tridiagonal ``(1, 4, 1) / 6`` system), which keeps the problem banded three frames
  wide.
* **Contact.** The same point-force contact as the data-driven solver
  (:mod:`ddid_jax.solver.terms`): per foot and contact point four friction-pyramid weights
  ``w = scale * softplus(v) >= 0``, so every force lies in the friction cone (mu = 0.8) and every
  centre of pressure on the foot's support polygon by construction; a foot not labelled in
  contact carries nothing.
* **Objective** (least squares): the deviation from the input, ``|dq / sigma_q|^2`` (``sigma_q`` =
  1 degree for rotations, 5 mm for translations) plus ``|ddq / sigma_a|^2`` on the change of
  acceleration (``sigma_a`` = 1 rad/s^2, 0.1 m/s^2: without it, the cheapest way to lower the
  torques is a frame-to-frame ripple of a tenth of a degree, which changes the accelerations,
  and so the forces, by tens of per cent); the torques ``lambda_torque |tau / (m g h)|^2`` (joint
  torques by inverse dynamics of the modified motion with the contact); the **physics
  constraints** (the 6 root rows of Eq. 3 of the modified motion, ``|root / (m g)| / sigma_root``
  with ``sigma_root = 1e-4``: a quadratic penalty stiff enough that they hold to about 0.01 % of
  body weight); and the **foot-ground contact constraints** (a foot's contact points stay where
  the input puts them while it is in contact, ``sigma_foot`` = 5 mm).

**Solver (SQP).** Each outer iteration linearises the dynamics at the current motion and contact
and solves the resulting subproblem: least squares that are quadratic in the deviation, with
the contact's positivity by the softplus parametrisation (a quadratic program in all but that
parametrisation), by optimistix Levenberg–Marquardt whose linear solve is the block-banded
Cholesky of :mod:`ddid_jax.solver.banded`. The contact's part of the subproblem is exact (bilinear
in the point forces); only the motion's effect is linearised: ``d(M qdd + C + G - J^T F) / dq``
at the current point forces by forward differences, ``dC / dqd`` by central differences (exact:
``C`` is quadratic in ``qd``), ``M`` itself, and the contact points' Jacobian, all on MuJoCo's C
engine (:func:`ddid_jax.dynamics.host.foot_frames`; a ``jax.jacfwd`` through MJX gives the same
numbers but takes a long XLA compilation per model). The next iteration relinearises at the
result (:data:`SpacetimeConfig.outer_iterations`); the reported quantities are evaluated with
the exact nonlinear dynamics.

Reported: the contact and the torques of the optimised motion (what the method estimates), the
optimised motion itself, and two root residuals: that of the *input* kinematics with the
estimated contact (the DESIGN.md metric, as for every other method) and that of the optimised
motion (exact nonlinear dynamics; ~0 once the SQP has converged).

Long clips are solved in overlapping windows (:func:`ddid_jax.solver.solve.window_starts`), as
the data-driven solver does; ``window=0`` solves a clip whole.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from ddid_jax.config import require_x64
from ddid_jax.contact import friction_basis
from ddid_jax.errors import InputError
from ddid_jax.evaluation.metrics import root_force_rows
from ddid_jax.model.build import BodyModel
from ddid_jax.dynamics import host
from ddid_jax.prior import features as ft
from ddid_jax.solver import terms
from ddid_jax.solver.banded import BandedLeastSquares
from ddid_jax.solver.terms import Clip, Frame, FrameUnknowns

__all__ = ["ContactTargets", "SpacetimeConfig", "SpacetimeResult", "knot_differences", "solve_spacetime"]

GHOSTS = 1
"""Ghost knots beyond each end of a clip (the differences at the first and last frame)."""
FD_STEP = 1e-6
"""Finite-difference step of the linearisation (rad or m; the velocity step is scaled by 1/h)."""


class SpacetimeConfig(eqx.Module):
    """Weights and solver settings of the spacetime baseline (module docstring).

    Weights are array leaves (changing them does not recompile); the iteration counts are static.
    """

    sigma_rot_deg: float = 1.0
    sigma_trans_m: float = 0.005
    sigma_acc_rot: float = 1.0
    sigma_acc_trans: float = 0.1
    lambda_torque: float = 1.0
    sigma_root: float = 1e-4
    sigma_foot_m: float = 0.005
    mu: float = 0.8
    sigma_target_cop_m: float = 0.01
    sigma_target_share: float = 0.02
    sigma_target_free_n_m_per_kg: float = 0.01
    outer_iterations: int = eqx.field(static=True, default=3)
    inner_steps: int = eqx.field(static=True, default=8)
    rtol: float = eqx.field(static=True, default=1e-6)
    atol: float = eqx.field(static=True, default=1e-8)

    def as_arrays(self) -> "SpacetimeConfig":
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), self)


class ContactTargets(NamedTuple):
    """Optional per-frame targets for the contact (the synthetic library's measured patterns,
    :func:`ddid_jax.synth.patterns.pattern_targets`), each a least-squares term beside the
    torques:

    * ``cop`` (T, 2, 2): each foot's COP target on the floor (x, z) [m]; the term is the
      vertical-force-weighted moment ``sum_i f_y,i (p_i - cop) / (m g sigma_target_cop_m)``, so a
      nearly unloaded foot's COP costs nothing;
    * ``share`` (T, 2): each foot's target share of the two feet's vertical force, the term
      ``(f_y,foot - share (f_y,r + f_y,l)) / (m g sigma_target_share)``;
    * ``free_moment`` (T, 2): the free moment target [N m], ``(tau_y - target) / (m
      sigma_target_free_n_m_per_kg)``;
    * ``weight`` (T, 2, 3): per foot and frame, 0/1 for the three terms (COP, share, free moment).
    """

    cop: np.ndarray
    share: np.ndarray
    free_moment: np.ndarray
    weight: np.ndarray


@dataclasses.dataclass(frozen=True)
class SpacetimeResult:
    """The spacetime solution of a clip."""

    chi: np.ndarray  # (T, 2, 6) per foot (fx, fy, fz, cop_x, cop_z, tau_y)
    tau: np.ndarray  # (T, na) joint torques of the optimised motion
    root_residual: np.ndarray  # (T, 6) root rows of Eq. 3: input kinematics with this contact
    own_root_residual: np.ndarray  # (T, 6) root rows of the optimised motion (exact dynamics)
    q: np.ndarray  # (T, nc) optimised motion
    qd: np.ndarray
    qdd: np.ndarray
    contact: np.ndarray  # (T, 2)
    point_forces: np.ndarray  # (T, 2, M, 3) the contact points' forces
    outer_iterations: int
    inner_results: tuple[str, ...]  # optimistix result of every (window, outer iteration)
    own_root_history: tuple[float, ...]  # RMS own root force residual (N) after each outer iteration
    seconds: dict[str, float]


# ------------------------------------------------------------------------------------------------
# Knot values and their differences
# ------------------------------------------------------------------------------------------------
def knot_differences(dq_all, h: float):
    """``dq``, backward difference and central second difference at frames ``0 .. T-1`` from the
    knot values ``dq_all`` at frames ``-1 .. T`` (``T + 2`` rows)."""
    dq = dq_all[1:-1]
    dqd = (dq_all[1:-1] - dq_all[:-2]) / h
    dqdd = (dq_all[2:] - 2.0 * dq_all[1:-1] + dq_all[:-2]) / (h * h)
    return dq, dqd, dqdd


# ------------------------------------------------------------------------------------------------
# Linearisation of the dynamics on the host
# ------------------------------------------------------------------------------------------------
class _Lin(NamedTuple):
    frame: Frame  # bias, origin, jac, points at the linearisation point
    gain_q: Array  # (T, nc, nc) d gen / dq at the linearisation point's contact
    gain_qd: Array  # (T, nc, nc)
    gain_qdd: Array  # (T, nc, nc) the mass matrix
    dpts: Array  # (T, 2, M, 3, nc)
    dq: Array  # (T, nc) the deviation at the linearisation point
    dqd: Array
    dqdd: Array


def _frames(ff: host.FootFrames, contact) -> Frame:
    return Frame(
        bias=jnp.asarray(ff.bias), origin=jnp.asarray(ff.origin), jac=jnp.asarray(ff.jac),
        points=jnp.asarray(ff.points), contact=jnp.asarray(contact),
        heading=None, hip=None, kin=None, pca=None, gmm=None,
    )


@jax.jit
def _contact_gen(v, frame: Frame, clip: Clip):
    """``M qdd + C + G - J^T F - J_tz^T tau_z`` per row (batched over the leading axis)."""
    ys = FrameUnknowns(v=v, u=jnp.zeros((v.shape[0], 0)))
    return jax.vmap(lambda y, f: terms.contact_generalized_force(y, f, clip))(ys, frame)


def _linearize(model: BodyModel, clip: Clip, q, qd, qdd, v, contact, dq, dqd, dqdd, h: float) -> _Lin:
    """The subproblem's model of the dynamics at ``(q, qd, qdd)`` and point weights ``v``."""
    n, nc = q.shape
    eye = np.eye(nc)
    eps = FD_STEP
    # rows: the point itself, then q + eps e_i (i = 0..nc-1), frame-major
    qq = np.concatenate([q[:, None, :], q[:, None, :] + eps * eye[None]], 1).reshape(-1, nc)
    rep = lambda a: np.repeat(a, nc + 1, axis=0)  # noqa: E731
    ff = host.foot_frames(model, qq, rep(qd), rep(qdd))
    gen = np.asarray(_contact_gen(jnp.asarray(rep(v)), _frames(ff, rep(contact)), clip)).reshape(n, nc + 1, nc)
    gain_q = np.swapaxes((gen[:, 1:] - gen[:, :1]) / eps, 1, 2)
    pts = ff.points.reshape((n, nc + 1) + ff.points.shape[1:])
    dpts = np.moveaxis((pts[:, 1:] - pts[:, :1]) / eps, 1, -1)
    base = host.FootFrames(*(a.reshape((n, nc + 1) + a.shape[1:])[:, 0] for a in ff))
    # C(q, qd) is quadratic in qd: central differences are exact
    eps_v = eps / h
    vv = np.concatenate([qd[:, None, :] + eps_v * eye[None], qd[:, None, :] - eps_v * eye[None]], 1).reshape(-1, nc)
    rep2 = lambda a: np.repeat(a, 2 * nc, axis=0)  # noqa: E731
    bias = host.foot_frames(model, rep2(q), vv, rep2(qdd), bias_only=True).bias.reshape(n, 2, nc, nc)
    gain_qd = np.swapaxes((bias[:, 0] - bias[:, 1]) / (2 * eps_v), 1, 2)
    mass = host.mass_matrices(model, q)
    J = jnp.asarray
    return _Lin(
        frame=_frames(base, contact), gain_q=J(gain_q), gain_qd=J(gain_qd), gain_qdd=J(mass), dpts=J(dpts),
        dq=J(dq), dqd=J(dqd), dqdd=J(dqdd),
    )


# ------------------------------------------------------------------------------------------------
# The SQP subproblem
# ------------------------------------------------------------------------------------------------
class _Args(eqx.Module):
    lin: _Lin
    clip: Clip
    cfg: SpacetimeConfig
    valid: Array  # (T,)
    points_in: Array  # (T, 2, M, 3) the input's contact points
    sigma_q: Array  # (nc,)
    sigma_a: Array  # (nc,)
    targets: ContactTargets | None  # jnp arrays, padded to the window
    h: float = eqx.field(static=True)
    nv: int = eqx.field(static=True)


def _unpack(x, nv: int, m_pts: int):
    n_frames = x.shape[0] - 2 * GHOSTS
    v = x[GHOSTS:-GHOSTS, :nv].reshape(n_frames, 2, m_pts, 4)
    return v, x[:, nv:]


def _residuals(x, args: _Args):
    cfg, clip, lin = args.cfg, args.clip, args.lin
    v, dq_all = _unpack(x, args.nv, lin.frame.points.shape[2])
    dq, dqd, dqdd = knot_differences(dq_all, args.h)
    ys = FrameUnknowns(v=v, u=jnp.zeros((v.shape[0], 0)))
    exact = jax.vmap(lambda y, f: terms.contact_generalized_force(y, f, clip))(ys, lin.frame)
    gen = (
        exact
        + jnp.einsum("tij,tj->ti", lin.gain_q, dq - lin.dq)
        + jnp.einsum("tij,tj->ti", lin.gain_qd, dqd - lin.dqd)
        + jnp.einsum("tij,tj->ti", lin.gain_qdd, dqdd - lin.dqdd)
    )
    valid = args.valid[:, None]
    root = gen[:, clip.unactuated] / clip.row_scale[clip.unactuated] / cfg.sigma_root * valid
    torque = jnp.sqrt(cfg.lambda_torque) * gen[:, clip.actuated] / clip.row_scale[clip.actuated] * valid
    accel = dqdd / args.sigma_a
    # frames 0..T-1 touch knots t-1..t+1: window 3
    physics = jnp.concatenate([root, torque, accel], 1)
    pts = lin.frame.points + jnp.einsum("tfmxj,tj->tfmx", lin.dpts, dq - lin.dq)
    on = lin.frame.contact[:, :, None, None] * args.valid[:, None, None, None]
    foot = ((pts - args.points_in) / cfg.sigma_foot_m * on).reshape(pts.shape[0], -1)
    zero = jnp.zeros((GHOSTS, foot.shape[1]), foot.dtype)
    foot = jnp.concatenate([zero, foot, zero], 0)  # window 1, on the knot's own row
    deviation = dq_all / args.sigma_q
    if args.targets is None:
        return deviation, foot, physics
    return deviation, foot, physics, _target_rows(v, pts, lin.frame.contact * args.valid[:, None], args)


def _target_rows(v, pts, on, args: _Args):
    """The :class:`ContactTargets` terms per frame (window 1, zero ghost rows)."""
    cfg, clip, tg = args.cfg, args.clip, args.targets
    f_pts, _, _, tz = jax.vmap(lambda vv, pp, cc: terms.point_contact(vv, pp, cc, clip))(v, pts, on)
    fy = f_pts[..., terms.UP]  # (T, 2, M)
    weight = clip.scales.gravity * clip.scales.mass
    xz = pts[..., jnp.asarray([0, 2])]
    cop = jnp.einsum("tfm,tfmx->tfx", fy, xz - tg.cop[:, :, None, :]) / (weight * cfg.sigma_target_cop_m)
    fy_foot = fy.sum(-1)
    share = (fy_foot - tg.share * fy_foot.sum(-1, keepdims=True)) / (weight * cfg.sigma_target_share)
    free = (tz - tg.free_moment) / (clip.scales.mass * cfg.sigma_target_free_n_m_per_kg)
    w = tg.weight * on[..., None]
    rows = jnp.concatenate([cop * w[..., :1], (share * w[..., 1])[..., None], (free * w[..., 2])[..., None]], -1)
    rows = rows.reshape(rows.shape[0], -1)
    zero = jnp.zeros((GHOSTS, rows.shape[1]), rows.dtype)
    return jnp.concatenate([zero, rows, zero], 0)


@eqx.filter_jit
def _subproblem(x0, args: _Args):
    cfg = args.cfg
    lm = optx.LevenbergMarquardt(
        rtol=cfg.rtol, atol=cfg.atol, linear_solver=BandedLeastSquares(n_frames=x0.shape[0], bandwidth=2)
    )
    sol = optx.least_squares(_residuals, lm, x0, args=args, max_steps=cfg.inner_steps, throw=False)
    x = jnp.where(jnp.all(jnp.isfinite(sol.value)), sol.value, x0)
    return x, sol.result, sol.stats["num_steps"]


@jax.jit
def _outputs(v, frame: Frame, frame_in: Frame, clip: Clip):
    """chi, generalized force (own motion), generalized force (input motion), point forces."""

    def one(vv, fr, fin):
        y = FrameUnknowns(v=vv, u=jnp.zeros(0))
        f_pts, force, cop3, tz = terms.contact_state(y, fr, clip)
        # the same contact (force at this COP, free moment) applied to the input's body
        up = jnp.zeros(3).at[terms.UP].set(1.0)
        wrench = jnp.concatenate([force, jnp.cross(cop3 - fin.origin, force) + tz[:, None] * up], -1)
        gen_in = fin.bias - jnp.einsum("fcw,fw->c", fin.jac, wrench)
        return terms.chi_of(y, fr, clip), terms.contact_generalized_force(y, fr, clip), gen_in, f_pts

    return jax.vmap(one)(v, frame, frame_in)


# ------------------------------------------------------------------------------------------------
# Entry point
# ------------------------------------------------------------------------------------------------
def _clip_constants(model: BodyModel, scales: ft.BodyScales, cop_height, mu: float, m_pts: int) -> Clip:
    from ddid_jax.solver.solve import row_scales

    return Clip(
        row_scale=jnp.asarray(row_scales(model, scales)),
        actuated=jnp.asarray(model.actuated_index, dtype=int),
        unactuated=jnp.asarray(model.root_index, dtype=int),
        tau_features=jnp.zeros(0, dtype=int),
        cop_height=jnp.asarray(cop_height, float),
        scales=ft.BodyScales(*[jnp.asarray(float(x)) for x in scales]),
        basis=friction_basis(mu),
        dyn_mean=jnp.zeros(0),
        dyn_std=jnp.ones(0),
        weight_scale=jnp.asarray(scales.gravity * scales.mass / (4.0 * m_pts)),
    )


def _initial_v(contact: np.ndarray, m_pts: int, mu: float) -> np.ndarray:
    """Pyramid weights (softplus^-1, in units of ``weight_scale``) of an even split of body weight
    over the loaded feet's points."""
    cb = 1.0 / math.sqrt(1.0 + mu * mu)
    n_on = np.maximum(contact.sum(1, keepdims=True), 1)
    w = np.where(contact, 1.0 / (n_on * cb), 0.05 / cb)  # (T, 2)
    w = np.broadcast_to(w[:, :, None, None], contact.shape + (m_pts, 4))
    return np.log(np.expm1(w))


def solve_spacetime(
    model: BodyModel,
    q: Float[np.ndarray, "T nc"],
    qd: Float[np.ndarray, "T nc"],
    qdd: Float[np.ndarray, "T nc"],
    fps: float,
    contact: np.ndarray,
    cop_height: np.ndarray,
    *,
    height_m: float | None = None,
    config: SpacetimeConfig = SpacetimeConfig(),
    window: int | None = None,
    progress: Callable[[str], None] | None = None,
    targets: ContactTargets | None = None,
) -> SpacetimeResult:
    """Spacetime optimisation of a clip (module docstring): contact, torques and the modified motion.

    ``contact`` (T, 2) are the contact labels the solution must respect (a foot carries force only
    while labelled in contact); ``cop_height`` (2,) the floor height under each foot. ``window``
    (default :data:`ddid_jax.solver.solve.WINDOW_FRAMES`) splits long clips into overlapping
    windows; ``window=0`` solves the clip whole. ``progress`` receives a line per outer iteration.
    ``targets`` (:class:`ContactTargets`, frame by frame like ``q``) adds terms that pull the
    contact towards given COPs, vertical-force shares and free moments (the synthetic library's
    measured patterns); the baseline itself never uses them.
    """
    require_x64("solve_spacetime")
    from ddid_jax.solver.solve import FRAME_BUCKET, WINDOW_FRAMES, check_kinematics, pad_frames, result_name
    from ddid_jax.solver.solve import window_owners, window_starts

    check_kinematics(model, q, qd, qdd, contact)
    if targets is not None:
        want = dict(cop=(2, 2), share=(2,), free_moment=(2,), weight=(2, 3))
        for name, tail in want.items():
            a = np.asarray(getattr(targets, name), float)
            if a.shape != (np.shape(q)[0],) + tail or not np.isfinite(a).all():
                raise InputError(f"spacetime: targets.{name} must be finite with shape {(np.shape(q)[0],) + tail}, "
                                 f"got {a.shape}")
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"spacetime: fps must be a positive number, got {fps}")
    q, qd, qdd = (np.asarray(x, float) for x in (q, qd, qdd))
    contact = np.asarray(contact, bool)
    n = q.shape[0]
    if n < 3:
        raise InputError(f"spacetime: a clip needs at least 3 frames, got {n}")
    win = WINDOW_FRAMES if window is None else (n if window == 0 else int(window))
    starts = window_starts(n, win) if n > win else [0]
    length = min(n, win)
    scales = ft.body_scales(model, height_m)
    m_pts = len(model.feet[0].contact_points)
    clip = _clip_constants(model, scales, cop_height, float(config.mu), m_pts)
    cfg = config.as_arrays()
    rot = [k != "translational" for k in model.coordinate_kinds]
    sigma_q = jnp.asarray([math.radians(config.sigma_rot_deg) if r else config.sigma_trans_m for r in rot])
    sigma_a = jnp.asarray([config.sigma_acc_rot if r else config.sigma_acc_trans for r in rot])
    h = 1.0 / float(fps)
    nv = 2 * m_pts * 4
    say = progress or (lambda s: None)
    seconds = {"linearize_s": 0.0, "subproblem_s": 0.0, "evaluate_s": 0.0}
    parts, results, history = [], [], []
    for w_i, s in enumerate(starts):
        sl = slice(s, s + length)
        n_w = q[sl].shape[0]
        n_pad = int(math.ceil(n_w / FRAME_BUCKET) * FRAME_BUCKET)
        valid_np = np.arange(n_pad) < n_w
        valid = jnp.asarray(valid_np, float)
        qw, qdw, qddw = (pad_frames(a[sl], n_pad) for a in (q, qd, qdd))
        cw = pad_frames(contact[sl].astype(float), n_pad) * valid_np[:, None]
        tw = None
        if targets is not None:
            tw = ContactTargets(*(jnp.asarray(pad_frames(np.asarray(a, float)[sl], n_pad)) for a in targets))
            tw = tw._replace(weight=tw.weight * jnp.asarray(valid_np, float)[:, None, None])
        x = np.zeros((n_pad + 2 * GHOSTS, nv + model.nc))
        x[GHOSTS:-GHOSTS, :nv] = _initial_v(cw > 0.5, m_pts, float(config.mu)).reshape(n_pad, nv)
        x = jnp.asarray(x)
        frame_in = points_in = None
        for k in range(config.outer_iterations + 1):
            t0 = time.perf_counter()
            v, dq_all = _unpack(x, nv, m_pts)
            v, dq_all = np.asarray(v), np.asarray(dq_all)
            dq, dqd, dqdd = knot_differences(dq_all, h)
            if k == config.outer_iterations:
                break
            lin = _linearize(model, clip, qw + dq, qdw + dqd, qddw + dqdd, v, cw, dq, dqd, dqdd, h)
            if frame_in is None:
                frame_in, points_in = lin.frame, lin.frame.points
            if k > 0:
                history.append(_rms_force(lin, v, clip, valid_np, model))
            t1 = time.perf_counter()
            args = _Args(lin=lin, clip=clip, cfg=cfg, valid=valid, points_in=points_in, sigma_q=sigma_q,
                         sigma_a=sigma_a, targets=tw, h=h, nv=nv)
            x, res, steps = jax.block_until_ready(_subproblem(x, args))
            results.append(result_name(res))
            seconds["linearize_s"] += t1 - t0
            seconds["subproblem_s"] += time.perf_counter() - t1
            say(f"spacetime window {w_i + 1}/{len(starts)}, SQP iteration {k + 1}/{config.outer_iterations}: "
                f"{int(steps)} LM steps ({results[-1]})")
        t2 = time.perf_counter()
        qf, qdf, qddf = qw + dq, qdw + dqd, qddw + dqdd
        frame = _frames(host.foot_frames(model, qf, qdf, qddf), cw)
        chi, gen, gen_in, f_pts = (np.asarray(a)[:n_w] for a in _outputs(jnp.asarray(v), frame, frame_in, clip))
        history.append(float(np.sqrt(np.mean(gen[:, list(model.root_index)][:, root_force_rows(model)] ** 2))))
        seconds["evaluate_s"] += time.perf_counter() - t2
        parts.append(dict(
            chi=chi, tau=gen[:, list(model.actuated_index)], root_residual=gen_in[:, list(model.root_index)],
            own_root_residual=gen[:, list(model.root_index)], q=qf[:n_w], qd=qdf[:n_w], qdd=qddf[:n_w],
            point_forces=f_pts,
        ))
    owner, local = window_owners([p["chi"].shape[0] for p in parts], starts, n)
    out = {k: np.stack([parts[o][k][i] for o, i in zip(owner, local)]) for k in parts[0]}
    return SpacetimeResult(
        contact=contact, outer_iterations=int(config.outer_iterations), inner_results=tuple(results),
        own_root_history=tuple(history), seconds=seconds, **out,
    )


def _rms_force(lin: _Lin, v, clip: Clip, valid: np.ndarray, model: BodyModel) -> float:
    """RMS root force residual (N) of the linearisation point with its contact (exact dynamics)."""
    gen = np.asarray(_contact_gen(jnp.asarray(v), lin.frame, clip))[valid]
    return float(np.sqrt(np.mean(gen[:, list(model.root_index)][:, root_force_rows(model)] ** 2)))
