"""The two-stage MAP solve of Section 5: data-driven inverse dynamics of one clip.

Stage 1 (per frame, no smoothness): the objective of Eq. 8 without ``E_smooth``, one
optimistix Levenberg–Marquardt solve per frame, vmapped, started from the closest database
example (its contact mapped into this body's heading frame and scale, its joint torques replaced
by the inverse dynamics of the motion with that contact). Stage 2 (whole sequence): all terms,
one optimistix LM over every frame at once whose linear solve is the block-banded Cholesky of
:mod:`ddid_jax.solver.banded` (no dense Jacobian over all frames).

Everything the iterations need from the dynamics is computed once per clip: the generalized
force of the motion ``M qdd + C + G`` and each foot's wrench Jacobian at its body origin, so the
contact's generalized force is bilinear in (COP, force) and the solver never calls the physics
engine inside an iteration. The kinematics are fixed, so these constants come from MuJoCo's C
engine on the host (:func:`ddid_jax.dynamics.host.foot_frames`, equal to the jitted MJX
:func:`clip_dynamics` to rounding): no MJX program to compile (or, in a new process, to load).
Clips are padded to a multiple of :data:`FRAME_BUCKET` frames (masked out) so that a batch of
trials shares a few compilations.

Clips longer than :data:`WINDOW_FRAMES` are solved in overlapping windows (one compilation
for all of them), each frame taken from the window where it lies farthest from an edge. What is
per frame (the local priors, the dynamics of the motion, stage 1) is computed once per frame in
blocks of one window's length; only stage 2 runs per window. The jitted pieces
(:func:`stage_one`, :func:`stage_two`, the priors) are
:func:`ddid_jax.aot.cached_jit` functions: a new process reuses their traced programs from disk.

Failures come back as data: per-frame stage-1 results, the stage-2 result, and frames whose
output is not finite (never silently NaN: they are reported and the stage-1 value is kept).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import lineax as lx
import optimistix as optx
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Float

from ddid_jax import dynamics
from ddid_jax.dynamics import host
from ddid_jax.aot import cached_jit
from ddid_jax.config import release_compiled, require_x64
from ddid_jax.contact import friction_basis, primitive_codes
from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel
from ddid_jax.prior import features as ft
from ddid_jax.prior import pca as pca_mod
from ddid_jax.prior.database import PriorData
from ddid_jax.prior.local import PriorConfig, PriorModels, check_primitives, global_models, local_models, varying_columns
from ddid_jax.solver import terms, uncertainty
from ddid_jax.solver.banded import BandedLeastSquares
from ddid_jax.solver.terms import Clip, Frame, FrameUnknowns, SolverConfig

OUT_OF_REACH = 5.0
"""Frames whose query lies farther than this from its nearest database example, in the largest
standardised kinematic feature (``|z_query - z_nearest|``, units of the database's standard
deviation), are beyond the database's reach: they are reported, and their prior and data terms
are weighted by ``(OUT_OF_REACH / distance)^REACH_POWER`` so that physics decides there."""

REACH_POWER = 4.0
"""How steeply the prior's weight falls beyond :data:`OUT_OF_REACH` (see there)."""

CLIP_REACH = 3.0
"""A clip (window) whose *median* query distance exceeds this is, as a whole, motion the database
has not seen (another lab's marker set, another body, another style): its prior and data terms are
weighted by a further ``max(CLIP_WEIGHT_MIN, (CLIP_REACH / median)^CLIP_POWER)`` on every frame.
Measured: the dev data's leave-subject-out walks and runs have medians of 1.7 to 3.5; real walks
against the package's synthetic library have 5 to 9, where the full prior weight pulled the forces
towards the library's bodies (GRF 0.45-0.69 N/kg, root residual up to 5 % BW)."""

CLIP_POWER = 6.0
"""How steeply the clip's prior weight falls beyond :data:`CLIP_REACH` (see there)."""

CLIP_WEIGHT_MIN = 0.05
"""The least weight a clip's prior keeps, however far the clip lies from the database. The prior
never falls silent: with weights of 0.001-0.005 the four real walks against the synthetic library
came out worse than at 0.01-0.05 (Arnold 2013 walk3 GRF 0.605 against 0.563 N/kg, tau_hka 0.329
against 0.292 N m/kg): physics alone leaves the split of double support between the feet open."""

FRAME_BUCKET = 100
"""Clips are padded to a multiple of this many frames (1 s at the paper's 100 Hz), so that
trials of similar length share a compilation."""
Method = Literal["ddid", "physics-only", "prior-only", "global-pca"]
METHODS: tuple[str, ...] = ("ddid", "physics-only", "prior-only", "global-pca")


@dataclasses.dataclass(frozen=True)
class SolveResult:
    """Estimated contact and torques of a clip, plus what the solver reports about itself."""

    chi: np.ndarray  # (T, 2, 6) per foot (fx, fy, fz, cop_x, cop_z, tau_y), ground frame
    tau: np.ndarray  # (T, na) joint torques on the model's actuated coordinates
    root_residual: np.ndarray  # (T, 6) root rows of Eq. 3 with the estimate, N and N m
    contact: np.ndarray  # (T, 2) the contact labels used
    stage1_failed: np.ndarray  # (T,) bool: stage-1 LM diverged / went non-finite (restarted from its start)
    stage1_converged: np.ndarray  # (T,) bool: stage 1 met its tolerance before stage1_steps
    stage2_result: str
    stage1_steps: np.ndarray  # (T,)
    stage2_steps: int
    nonfinite_frames: np.ndarray  # (T,) bool: replaced by the stage-1 value
    subspace_dim: np.ndarray  # (T,) kept PCA dimensions
    gmm_components: np.ndarray  # (T,) GMM components chosen
    seconds: dict[str, float]
    method: str
    query_distance: np.ndarray | None = None  # (T,) largest standardised distance from the nearest example
    out_of_reach: np.ndarray | None = None  # (T,) bool: query_distance > OUT_OF_REACH (prior weight lowered)
    left_out_features: tuple[str, ...] = ()  # features the database does not vary (unused by the prior)
    clip_prior_weight: np.ndarray | None = None  # (T,) the window's weight from its median distance (CLIP_REACH)
    unknowns_v: np.ndarray | None = None  # (T, 2, M, 4) the solution's FrameUnknowns.v (pyramid weights, softplus^-1)
    unknowns_u: np.ndarray | None = None  # (T, d) the solution's FrameUnknowns.u (local subspace coefficients)
    chi_std: np.ndarray | None = None  # (T, 2, 6) posterior standard deviations of chi (uncertainty.clip_bands; 0 on unloaded feet)
    tau_std: np.ndarray | None = None  # (T, na) posterior standard deviations of tau (uncertainty.clip_bands)
    band_calibration: dict | None = None  # the factors chi_std and tau_std were multiplied by (uncertainty.BAND_KINDS)
    frame_energy: np.ndarray | None = None  # (T,) the MAP objective's energy per frame at the solution (with bands)


# ------------------------------------------------------------------------------------------------
# Per-clip precomputation
# ------------------------------------------------------------------------------------------------
@cached_jit
def clip_dynamics(model: BodyModel, q, qd, qdd):
    """``M qdd + C + G`` (no contact), foot origins and wrench Jacobians, contact points; vmapped."""

    def one(a, b, c):
        f = dynamics.frame_dynamics(model, a, b, c)
        return f.generalized, f.origin, f.jac, f.points

    return jax.vmap(one)(q, qd, qdd)


def row_scales(model: BodyModel, scales: ft.BodyScales) -> Array:
    """(nc,) the physics rows' units: body weight ``m g`` (N) for the translational coordinates,
    ``m g h`` (N m) for the others. Traceable in ``scales`` (the editor's sensitivities
    differentiate it)."""
    fs = scales.gravity * scales.mass
    rotational = np.asarray([k != "translational" for k in model.coordinate_kinds])
    return jnp.where(jnp.asarray(rotational), fs * scales.height, fs)


@cached_jit
def data_terms(pca: pca_mod.PCAModel, kin: Array) -> terms.DataTerm:
    """Every frame's data term in its short form (:class:`ddid_jax.solver.terms.DataTerm`)."""
    return jax.vmap(terms.data_term)(pca, kin)


def pad_frames(x: np.ndarray, n: int) -> np.ndarray:
    """``x`` extended to ``n`` frames by repeating its last frame (the padding is masked out)."""
    if x.shape[0] == n:
        return x
    return np.concatenate([x, np.repeat(x[-1:], n - x.shape[0], axis=0)], 0)


def _init_unknowns(frame: Frame, clip: Clip, nearest_dyn: Array, d: int, m_pts: int) -> FrameUnknowns:
    """Stage-1 start: the nearest example's foot forces, shared over the contact points so that
    their centre of pressure is near the example's COP; ``u`` the projection of the result."""
    s = clip.scales
    dyn = nearest_dyn  # the example's (tau, chi) features, Eq. 14-17 units (not standardised)
    nt = clip.tau_features.shape[0]
    c = dyn[nt:].reshape(2, ft.N_CONTACT)
    rot = ft.heading_rotation(frame.heading)
    force = (c[:, 0:3] @ rot.T) * (s.gravity * s.mass) * frame.contact[:, None]
    rel = jnp.stack([c[:, 3], jnp.zeros(2), c[:, 4]], -1) @ rot.T * s.leg_length
    cop = (frame.hip + rel)[:, [0, 2]]
    # shares of the points: a kernel around the example's COP, at least 5 % each
    pts = frame.points[..., [0, 2]]  # (2, M, 2)
    span = jnp.maximum(jnp.linalg.norm(pts - pts.mean(1, keepdims=True), axis=-1).max(1), 0.02)
    d2 = ((pts - cop[:, None, :]) ** 2).sum(-1) / (0.5 * span[:, None]) ** 2
    share = jax.nn.softmax(-0.5 * d2, axis=1)
    share = (share + 0.05) / (1.0 + 0.05 * m_pts)
    f = force[:, None, :] * share[..., None]  # (2, M, 3)
    mu = clip.basis[0, 0] / clip.basis[0, 1]
    cb = clip.basis[0, 1]
    sy = jnp.maximum(f[..., 1], 0.02 * s.gravity * s.mass / m_pts) / (4 * cb)
    hx = f[..., 0] / (2 * cb * mu)
    hz = f[..., 2] / (2 * cb * mu)
    w = jnp.stack([sy + hx, sy + hz, sy - hx, sy - hz], -1)  # (2, M, 4)
    w = jnp.maximum(w, 0.05 * sy[..., None]) / clip.weight_scale
    v = jnp.log(jnp.expm1(w))  # softplus^-1
    y = FrameUnknowns(v=v, u=jnp.zeros(d))
    z = jnp.concatenate([frame.kin, terms.dynamic_features(y, frame, clip)])
    return y._replace(u=pca_mod.project(frame.pca, z))


@cached_jit
def _initial_unknowns(frames: Frame, clip: Clip, nearest_dyn: Array, d: int, m_pts: int) -> FrameUnknowns:
    return jax.vmap(lambda f, nd: _init_unknowns(f, clip, nd, d, m_pts))(frames, nearest_dyn)


def _frame_fn(y, args):
    frame, clip, cfg = args
    return terms.frame_residuals(y, frame, clip, cfg)


class _StageTwoArgs(eqx.Module):
    frames: Frame
    clip: Clip
    cfg: SolverConfig
    valid: Array
    anchor: Array
    unravel: object = eqx.field(static=True)


def _stage2_fn(yflat, args: _StageTwoArgs):
    ys = jax.vmap(args.unravel)(yflat)
    per = jax.vmap(lambda y, f: terms.frame_residuals(y, f, args.clip, args.cfg))(ys, args.frames)
    per = jax.tree_util.tree_map(lambda r: r * args.valid[:, None], per)
    chi = jax.vmap(lambda y, f: terms.chi_of(y, f, args.clip))(ys, args.frames)
    contact = args.frames.contact * args.valid[:, None]
    # second differences whose window reaches a padded frame are not part of the clip
    smooth = terms.smooth_residual(chi, contact, args.clip, args.cfg) * args.valid[2:, None]
    anchor = 1e-4 * (yflat - args.anchor)
    return per, smooth, anchor


STAGE1_LINEAR_SOLVER = lx.Normal(lx.Cholesky())
"""Stage 1's damped Gauss-Newton steps by Cholesky of the normal equations ``J^T J + lambda I``
(positive definite for every ``lambda > 0``): 0.2 s less than QR on a 200-frame clip, the same
steps to rounding in float64."""


@cached_jit
def stage_one(frames: Frame, clip: Clip, y0: FrameUnknowns, cfg: SolverConfig):
    """Stage 1: one LM per frame (vmapped), no smoothness; a frame that goes non-finite keeps
    its start. Returns the unknowns, ``ok`` (not diverged and finite), ``converged`` and steps."""
    lm1 = optx.LevenbergMarquardt(rtol=cfg.rtol, atol=cfg.atol, linear_solver=STAGE1_LINEAR_SOLVER)

    def one(y, frame):
        sol = optx.least_squares(
            _frame_fn, lm1, y, args=(frame, clip, cfg), max_steps=cfg.stage1_steps, throw=False
        )
        # hitting max_steps is not a failure here: stage 1 only initialises stage 2
        ok = (sol.result == optx.RESULTS.successful) | (sol.result == optx.RESULTS.nonlinear_max_steps_reached)
        return sol.value, jnp.stack([ok, sol.result == optx.RESULTS.successful]), sol.stats["num_steps"]

    y1, ok1, steps1 = jax.vmap(one)(y0, frames)
    finite1 = jax.vmap(lambda y: jnp.all(jnp.isfinite(ravel_pytree(y)[0])))(y1)
    y1 = jax.tree_util.tree_map(
        lambda a, b: jnp.where(finite1.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), y1, y0
    )
    return y1, ok1[:, 0] & finite1, ok1[:, 1], steps1


@cached_jit
def stage_two(frames: Frame, clip: Clip, y1: FrameUnknowns, valid: Array, cfg: SolverConfig):
    """Stage 2: every term, one LM over all frames of a window whose linear solve is the
    block-banded Cholesky, started from (and weakly anchored to) stage 1. Returns the unknowns,
    the contact ``chi``, the contact's generalized force, the result code, the steps and the
    frames whose output was not finite (given their stage-1 value)."""
    n_frames = valid.shape[0]
    _, unravel = ravel_pytree(jax.tree_util.tree_map(lambda x: x[0], y1))
    flat1 = jax.vmap(lambda y: ravel_pytree(y)[0])(y1)
    args = _StageTwoArgs(frames=frames, clip=clip, cfg=cfg, valid=valid.astype(flat1.dtype), anchor=flat1, unravel=unravel)
    # only the contact unknowns (v, raveled first) reach the multi-frame smoothness residual
    n_banded = int(np.prod(y1.v.shape[1:]))
    lm2 = optx.LevenbergMarquardt(
        rtol=cfg.rtol, atol=cfg.atol,
        # diagonal rows: the weak anchor (the residual's last leaf) and LM's damping (appended)
        linear_solver=BandedLeastSquares(n_frames=n_frames, bandwidth=2, banded_columns=n_banded, diagonal_leaves=(-2, -1)),
    )
    sol2 = optx.least_squares(_stage2_fn, lm2, flat1, args=args, max_steps=cfg.stage2_steps, throw=False)
    flat2 = sol2.value
    finite2 = jnp.all(jnp.isfinite(flat2), axis=1)
    flat2 = jnp.where(finite2[:, None], flat2, flat1)
    y2 = jax.vmap(unravel)(flat2)
    chi = jax.vmap(lambda y, f: terms.chi_of(y, f, clip))(y2, frames)
    gen = jax.vmap(lambda y, f: terms.contact_generalized_force(y, f, clip))(y2, frames)
    return y2, chi, gen, result_code(sol2.result), sol2.stats["num_steps"], ~finite2


@cached_jit
def stage_two_bands(frames: Frame, clip: Clip, y2: FrameUnknowns, valid: Array, cfg: SolverConfig):
    """Posterior standard deviations at stage 2's solution (:mod:`ddid_jax.solver.uncertainty`):
    the Laplace covariance of the window's objective (its banded Gauss-Newton matrix, the weak
    anchor included, LM's damping not), its diagonal blocks by selected inversion, pushed through
    each frame's contact ``chi`` and joint torques. Returns ``(chi_std (T, 2, 6), tau_std (T, na),
    energy (T,))``: the standard deviations uncalibrated (a foot the labels leave unloaded has 0)
    and the objective's energy per frame at the solution (each smoothness row counted at its centre
    frame), which :func:`ddid_jax.solver.uncertainty.clip_bands` scales them by."""
    _, unravel = ravel_pytree(jax.tree_util.tree_map(lambda x: x[0], y2))
    flat2 = jax.vmap(lambda y: ravel_pytree(y)[0])(y2)
    args = _StageTwoArgs(frames=frames, clip=clip, cfg=cfg, valid=valid.astype(flat2.dtype), anchor=flat2, unravel=unravel)
    n_banded = int(np.prod(y2.v.shape[1:]))
    cov, (per, smooth, _) = uncertainty.laplace_blocks(_stage2_fn, flat2, args, bandwidth=2, banded_columns=n_banded,
                                                       diagonal_leaves=(-1,))

    def out(yf, frame):
        y = unravel(yf)
        return jnp.concatenate([terms.chi_of(y, frame, clip).ravel(), terms.joint_torques(y, frame, clip)])

    std = uncertainty.output_std(out, flat2, frames, cov)
    chi_std = std[:, :12].reshape(-1, 2, 6) * (frames.contact > 0)[:, :, None]
    energy = sum(jnp.sum(r.reshape(r.shape[0], -1) ** 2, axis=1) for r in jax.tree_util.tree_leaves(per))
    energy = energy + jnp.pad(jnp.sum(smooth ** 2, axis=1), (1, 1))
    return chi_std, std[:, 12:], 0.5 * energy


def check_kinematics(model: BodyModel, q, qd, qdd, contact) -> None:
    """Raises an :class:`InputError` unless ``q``, ``qd``, ``qdd`` are finite ``(T, nc)`` arrays of
    ``model`` and ``contact`` is ``(T, 2)``: one sentence naming the array and the frames, before
    anything is traced."""
    for name, x in (("q", q), ("qd", qd), ("qdd", qdd)):
        x = np.asarray(x)
        if x.ndim != 2 or x.shape[1] != model.nc:
            raise InputError(f"{name} must be (T, {model.nc}) for model {model.name!r}, got {x.shape}")
        bad = ~np.isfinite(x).all(1)
        if bad.any():
            frames = np.flatnonzero(bad)
            raise InputError(
                f"kinematics {name} are not finite at {frames.size} frame(s) (first {frames[:5].tolist()}); "
                "fill or trim them before solving"
            )
    if np.asarray(contact).shape != (np.asarray(q).shape[0], 2):
        raise InputError(f"contact labels must be (T, 2), got {np.asarray(contact).shape}")


WINDOW_FRAMES = 200
"""Clips longer than this are solved in overlapping windows of this many frames (2 s at
100 Hz): memory and the cost per LM step stay bounded, every window shares one compilation,
and it is a second guard against the XLA CPU hang that whole-trial solves of 500+ frames ran
into before the scheduler flag in ``ddid_jax/__init__.py`` (the stage-2 executable waited
forever with every worker idle, reproducibly on a 566-frame walk)."""
WINDOW_OVERLAP = 40
"""Frames shared by consecutive windows; each frame is taken from the window in which it lies
farthest from an edge (the cut is in the middle of the overlap), so that no frame is near an
edge of the window it comes from (the smoothness term and the second differences of the
features are one-sided at a window's ends)."""


def window_starts(n: int, window: int = WINDOW_FRAMES, overlap: int = WINDOW_OVERLAP) -> list[int]:
    """First frames of the windows that cover ``n`` frames (one window when ``n <= window``)."""
    if n <= window:
        return [0]
    step = window - overlap
    starts = list(range(0, n - window, step))
    starts.append(n - window)
    return starts


def window_owners(lengths: list[int], starts: list[int], n: int) -> tuple[np.ndarray, np.ndarray]:
    """For each of ``n`` frames, the window it is taken from and its index there: the window in
    which it lies farthest from an edge (:data:`WINDOW_OVERLAP`)."""
    owner = np.zeros(n, int)
    local = np.zeros(n, int)
    best = np.full(n, -1)
    for k, (m, s) in enumerate(zip(lengths, starts)):
        idx = np.arange(m)
        margin = np.minimum(idx, m - 1 - idx)
        take = margin > best[s : s + m]
        owner[s : s + m][take] = k
        local[s : s + m][take] = idx[take]
        best[s : s + m] = np.maximum(best[s : s + m], margin)
    return owner, local


def _stitch(parts: list[SolveResult], starts: list[int], n: int) -> SolveResult:
    if len(parts) == 1:
        return parts[0]
    owner, local = window_owners([p.chi.shape[0] for p in parts], starts, n)

    def pick(field):
        if getattr(parts[0], field) is None:
            return None
        return np.stack([getattr(parts[o], field)[i] for o, i in zip(owner, local)])

    results = [p.stage2_result for p in parts]
    worst = next((r for r in results if r != "successful"), "successful")
    seconds = {k: float(sum(p.seconds.get(k, 0.0) for p in parts)) for k in parts[0].seconds}
    return SolveResult(
        chi=pick("chi"), tau=pick("tau"), root_residual=pick("root_residual"), contact=pick("contact"),
        stage1_failed=pick("stage1_failed"), stage1_converged=pick("stage1_converged"),
        stage2_result=worst, stage1_steps=pick("stage1_steps"),
        stage2_steps=max(p.stage2_steps for p in parts), nonfinite_frames=pick("nonfinite_frames"),
        subspace_dim=pick("subspace_dim"), gmm_components=pick("gmm_components"),
        seconds=seconds, method=parts[0].method,
        query_distance=pick("query_distance"), out_of_reach=pick("out_of_reach"),
        left_out_features=parts[0].left_out_features, clip_prior_weight=pick("clip_prior_weight"),
        unknowns_v=pick("unknowns_v"), unknowns_u=pick("unknowns_u"),
        chi_std=pick("chi_std"), tau_std=pick("tau_std"), band_calibration=parts[0].band_calibration,
        frame_energy=pick("frame_energy"),
    )


def block_frames(n: int) -> int:
    """The padded length of the frame blocks a clip of ``n`` frames is computed in: one window
    (:data:`WINDOW_FRAMES`) or the whole clip when shorter, rounded up to :data:`FRAME_BUCKET`."""
    return int(np.ceil(min(n, WINDOW_FRAMES) / FRAME_BUCKET) * FRAME_BUCKET)


def in_blocks(fn, n: int, block: int, *arrays):
    """``fn`` over ``block``-frame pieces of per-frame arrays (pytrees, frames first; the last
    piece padded by repeating its last frame), the outputs' first ``n`` frames joined, as numpy.
    One compilation for every piece."""
    outs = []
    for a in range(0, n, block):
        m = min(block, n - a)
        outs.append(jax.tree_util.tree_map(
            lambda x: np.asarray(x)[:m], fn(*(jax.tree_util.tree_map(lambda x: _pad_to(x[a:a + m], block), arr) for arr in arrays))
        ))
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, 0), *outs)


@dataclasses.dataclass(frozen=True)
class ClipPriors:
    """The local priors of a clip's frames and how far each frame lies from the database.

    ``priors``: per-frame PCA and GMM models (numpy leaves, frames first) with the nearest
    example; ``kin_std`` (T, n_kin) the frames' kinematic features in the prior's standardised
    units; ``distance`` (T,) the largest standardised distance of each from its nearest
    example; ``frame_weight`` (T,) the per-frame reach weights (:func:`reach_weights`);
    ``scales`` the body's Eq. 14-17 scales (its runtime mass and gravity); ``features`` the
    clip's root features and geometry (heading, hips).
    """

    priors: PriorModels
    kin_std: np.ndarray
    distance: np.ndarray
    frame_weight: np.ndarray
    scales: ft.BodyScales
    features: ft.TrialFeatures


def clip_priors(
    model: BodyModel,
    q: Float[np.ndarray, "T nc"],
    qd: Float[np.ndarray, "T nc"],
    qdd: Float[np.ndarray, "T nc"],
    fps: float,
    contact: np.ndarray,
    prior: PriorData,
    *,
    height_m: float | None = None,
    method: Method = "ddid",
    prior_config: PriorConfig = PriorConfig(),
) -> ClipPriors:
    """The local (or, for ``global-pca``, global) prior of every frame of a clip (Section 5.2),
    computed in blocks of :func:`block_frames` frames: what :func:`solve_clip` and the motion
    editor (:mod:`ddid_jax.edit.editor`) learn from the database about each frame."""
    contact = np.asarray(contact, bool)
    prim = np.asarray(primitive_codes(contact))
    check_primitives(prior, prim)
    scales = ft.body_scales(model, height_m)
    tf = ft.trial_features(model, q, qd, qdd, fps, scales)
    kin = ft.kinematic_features(tf, prior.layout, q, qd, qdd)
    kin_std = prior.standardize_kinematics(kin)
    z_db = prior.standardized()
    n = q.shape[0]
    builder = global_models if method == "global-pca" else local_models
    # numpy arguments: the cached_jit builder puts them on the device
    db = (np.asarray(prior.kin), np.asarray(z_db), np.asarray(prior.primitive),
          np.asarray(prior.layout.kin_weights(prior_config.alpha, prior_config.beta, prior_config.gamma)))
    columns = np.asarray(varying_columns(z_db))
    def build(cfg: PriorConfig) -> PriorModels:
        return in_blocks(lambda k, p: builder(k, p, *db, cfg, columns), n, block_frames(n), kin, prim)

    priors = build(prior_config)
    if priors.knn_exact is not None and not bool(np.all(priors.knn_exact)):
        # rows the fast neighbour search could not answer exactly (ties across its cut): all again
        priors = build(dataclasses.replace(prior_config, fast_knn=False))
    z_near = np.asarray(z_db[:, :prior.layout.n_kin])[priors.nearest]
    distance = np.max(np.abs(kin_std - z_near), axis=1)
    return ClipPriors(priors=priors, kin_std=kin_std, distance=distance, frame_weight=reach_weights(distance)[0],
                      scales=scales, features=tf)



def solve_clip(
    model: BodyModel,
    q: Float[np.ndarray, "T nc"],
    qd: Float[np.ndarray, "T nc"],
    qdd: Float[np.ndarray, "T nc"],
    fps: float,
    contact: np.ndarray,
    cop_height: np.ndarray,
    prior: PriorData,
    *,
    height_m: float | None = None,
    method: Method = "ddid",
    config: SolverConfig = SolverConfig(),
    prior_config: PriorConfig = PriorConfig(),
    priors: ClipPriors | None = None,
    bands: bool = True,
) -> SolveResult:
    """Contact and joint torques of one clip from its kinematics (the paper's Section 5).

    ``contact`` (T, 2) are the contact labels (the paper's protocol takes them from the
    ground truth; :func:`ddid_jax.contact.labels_from_kinematics` infers them). ``prior`` is the
    database the prior learns from (built with a layout the model has). ``method`` picks the
    full method or one of its ablations.

    Everything per frame (the local priors, the dynamics of the motion, stage 1) is computed once
    per frame, in blocks of one window's padded length (one compilation each); only stage 2 runs
    per window (:data:`WINDOW_FRAMES`). A frame's prior weight in stage 1 is that of the window
    it is taken from (:func:`window_owners`); in stage 2 each window weights its own frames.
    ``priors``: the clip's :func:`clip_priors` when the caller has them already (computed here
    otherwise). ``bands``: also the posterior standard deviations of the contact and torques
    (``chi_std``, ``tau_std``: :func:`stage_two_bands`, scaled and calibrated by
    :func:`ddid_jax.solver.uncertainty.clip_bands`; their time is ``seconds["bands_s"]``).
    """
    require_x64("solve_clip")
    release_compiled()  # a long batch of clips must not run into the kernel's memory-map limit
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; choose from {METHODS}")
    check_kinematics(model, q, qd, qdd, contact)
    missing = [n for n in prior.layout.joints if n not in model.coordinate_names]
    if missing:
        raise InputError(f"model {model.name!r} lacks the prior's coordinates {missing}")
    timings = {"prior_s": 0.0, "setup_s": 0.0, "solve_s": 0.0, "bands_s": 0.0}
    q, qd, qdd = (np.asarray(x, float) for x in (q, qd, qdd))
    contact = np.asarray(contact, bool)
    n = q.shape[0]
    starts = window_starts(n)
    kw = dict(height_m=height_m, method=method, prior_config=prior_config)
    if priors is not None or n <= SEGMENT_FRAMES:
        t0 = time.perf_counter()
        cp = priors if priors is not None else clip_priors(model, q, qd, qdd, fps, contact, prior, **kw)
        timings["prior_s"] += time.perf_counter() - t0
        parts = _solve_windows(model, q, qd, qdd, contact, cop_height, prior, cp, starts, method, config, timings, bands)
    else:
        parts = []
        for a, b, seg in segments(starts, n):
            t0 = time.perf_counter()
            lo, hi = max(0, a - FEATURE_MARGIN), min(n, b + FEATURE_MARGIN)
            cp = crop_priors(clip_priors(model, q[lo:hi], qd[lo:hi], qdd[lo:hi], fps, contact[lo:hi], prior, **kw),
                             slice(a - lo, b - lo))
            timings["prior_s"] += time.perf_counter() - t0
            parts += _solve_windows(model, q[a:b], qd[a:b], qdd[a:b], contact[a:b], cop_height, prior, cp,
                                    [s_ - a for s_ in seg], method, config, timings, bands)
    res = _stitch(parts, starts, n)
    if res.chi_std is not None:
        factors = uncertainty.band_calibration()
        chi_std, tau_std = uncertainty.clip_bands(res.chi_std, res.tau_std, res.frame_energy, fps, factors)
        # a frame whose posterior could not be computed (a singular normal matrix) has NaN bands,
        # never a number that looks like one
        bad = ~(np.isfinite(chi_std).all(axis=(1, 2)) & np.isfinite(tau_std).all(axis=1))
        chi_std[bad], tau_std[bad] = np.nan, np.nan
        res = dataclasses.replace(res, chi_std=chi_std, tau_std=tau_std, band_calibration=factors)
    return dataclasses.replace(res, seconds=timings)


SEGMENT_FRAMES = 2000
"""Clips longer than this are solved segment by segment (:func:`segments`: runs of whole
windows of about this many frames), so that what is kept per frame (the local priors, the
dynamics' constants) is held for one segment at a time and memory does not grow with the clip:
a 10-minute recording at 100 Hz is solved in 31 segments (``experiments/bench_long.py``)."""
FEATURE_MARGIN = 4
"""Frames beyond a segment's ends whose kinematics its features see (the features' time
derivatives reach two frames out): a segment's priors are those of the whole clip."""


def segments(starts: list[int], n: int, frames: int | None = None) -> list[tuple[int, int, list[int]]]:
    """The windows of a clip (``starts``, :func:`window_starts`) in runs of about ``frames``
    frames: ``[(first frame, end frame, the run's window starts)]``. Each window belongs to one
    run, so every window is solved exactly as in one pass; only a frame in the overlap of two
    runs' windows gets its stage-1 prior weight from its own run's window (the same unless one
    of the two windows is, as a whole, beyond the database's reach). ``frames`` defaults to
    :data:`SEGMENT_FRAMES`."""
    frames = SEGMENT_FRAMES if frames is None else frames
    step = WINDOW_FRAMES - WINDOW_OVERLAP
    per = max(1, (frames - WINDOW_FRAMES) // step + 1)
    out = []
    for i in range(0, len(starts), per):
        seg = starts[i:i + per]
        out.append((seg[0], min(n, seg[-1] + WINDOW_FRAMES), seg))
    return out


def crop_priors(cp: ClipPriors, sl: slice) -> ClipPriors:
    """The frames ``sl`` of a clip's priors."""
    tf = cp.features
    return ClipPriors(
        priors=jax.tree_util.tree_map(lambda x: np.asarray(x)[sl], cp.priors),
        kin_std=cp.kin_std[sl], distance=cp.distance[sl], frame_weight=cp.frame_weight[sl], scales=cp.scales,
        features=tf._replace(root=tf.root[sl], geometry=jax.tree_util.tree_map(lambda x: np.asarray(x)[sl], tf.geometry)),
    )


def _solve_windows(model, q, qd, qdd, contact, cop_height, prior, cp: ClipPriors, starts: list[int], method, config,
                   timings: dict, bands: bool = True) -> list[SolveResult]:
    """Stage 1 of every frame and stage 2 of every window of a clip (or a segment of one) whose
    priors are ``cp``; the windows' results, to be stitched (:func:`_stitch`). Adds its times
    to ``timings``."""
    n = q.shape[0]
    block = block_frames(n)
    priors, kin_std, distance, scales, tf = cp.priors, cp.kin_std, cp.distance, cp.scales, cp.features
    n_kin = prior.layout.n_kin

    def blocks(fn, *arrays):
        return in_blocks(fn, n, block, *arrays)

    lengths = [min(n, WINDOW_FRAMES)] * len(starts)
    owner, _ = window_owners(lengths, starts, n)
    frame_weight = cp.frame_weight
    clip_weights = [reach_weights(distance[s:s + m])[1] for s, m in zip(starts, lengths)]
    clip_weight = np.asarray(clip_weights)[owner]

    # -- the dynamics of the motion, and the solver's per-clip constants
    t1 = time.perf_counter()
    # fixed kinematics: MuJoCo C on the host computes these constants (host.foot_frames, tested
    # equal to the MJX clip_dynamics), so a new process loads no MJX program for them
    bias, origin, jac, points = host.foot_frames(model, q, qd, qdd)
    act_names = [model.coordinate_names[i] for i in model.actuated_index]
    clip = Clip(
        row_scale=row_scales(model, scales),
        actuated=np.asarray(model.actuated_index, dtype=int),
        unactuated=np.asarray(model.root_index, dtype=int),
        tau_features=np.asarray([act_names.index(j) for j in prior.layout.joints], dtype=int),
        cop_height=np.asarray(cop_height, float),
        scales=ft.BodyScales(*[np.asarray(float(x)) for x in scales]),
        basis=friction_basis(config.mu),
        dyn_mean=np.asarray(prior.mean[n_kin:]),
        dyn_std=np.asarray(prior.std[n_kin:]),
        weight_scale=np.asarray(scales.gravity * scales.mass / (4.0 * points.shape[2])),
    )
    cfg = config.as_arrays()
    if method == "physics-only":
        cfg = eqx.tree_at(lambda c: c.lambda_prior, cfg, np.asarray(0.0))
    elif method == "prior-only":
        cfg = eqx.tree_at(lambda c: c.lambda_physical, cfg, np.asarray(0.0))
    per_frame = dict(
        bias=bias, origin=origin, jac=jac, points=points, contact=contact.astype(float),
        heading=np.asarray(tf.geometry.heading), hip=np.asarray(tf.geometry.hip), kin=kin_std,
        pca=priors.pca, gmm=priors.gmm, data=blocks(data_terms, priors.pca, kin_std),
    )
    nearest_dyn = np.asarray(prior.dyn)[priors.nearest]
    d = priors.pca.mask.shape[1]
    m_pts = points.shape[2]
    timings["setup_s"] += time.perf_counter() - t1

    def frames_of(sl: slice, weight: np.ndarray) -> tuple[Frame, np.ndarray]:
        m = sl.stop - sl.start
        valid = np.arange(block) < m
        # numpy leaves: cached_jit puts them on the device (jnp.asarray would compile a tiny
        # program per new shape first)
        fields = {k: jax.tree_util.tree_map(lambda x: _pad_to(x[sl], block), v) for k, v in per_frame.items() if k != "contact"}
        fields["contact"] = _pad_to(per_frame["contact"][sl], block) * valid[:, None]
        return Frame(**fields, prior_weight=_pad_to(weight, block)), valid

    # -- stage 1, once per frame
    t2 = time.perf_counter()
    bands_before = timings["bands_s"]
    s1 = []
    for a in range(0, n, block):
        sl = slice(a, min(n, a + block))
        frames, _ = frames_of(sl, (frame_weight * clip_weight)[sl])
        y0 = _initial_unknowns(frames, clip, _pad_to(nearest_dyn[sl], block), d, m_pts)
        s1.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[: sl.stop - sl.start], stage_one(frames, clip, y0, cfg)))
    y1, ok1, conv1, steps1 = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, 0), *s1)

    # -- stage 2, per window
    parts = []
    for k, start in enumerate(starts):
        sl = slice(start, start + lengths[k])
        frames, valid = frames_of(sl, frame_weight[sl] * clip_weights[k])
        y1w = jax.tree_util.tree_map(lambda x: _pad_to(x[sl], block), y1)
        y2, chi, gen, res2, steps2, nonfinite = stage_two(frames, clip, y1w, valid, cfg)
        m = lengths[k]
        gen = np.asarray(gen)[:m]
        chi_std = tau_std = energy = None
        if bands:  # uncalibrated here; solve_clip scales the stitched clip's (uncertainty.clip_bands)
            t3 = time.perf_counter()
            chi_std, tau_std, energy = (np.asarray(x)[:m] for x in stage_two_bands(frames, clip, y2, valid, cfg))
            timings["bands_s"] += time.perf_counter() - t3
        parts.append(SolveResult(
            chi=np.asarray(chi)[:m],
            tau=gen[:, list(model.actuated_index)],
            root_residual=gen[:, list(model.root_index)],
            contact=contact[sl],
            stage1_failed=~ok1[sl],
            stage1_converged=conv1[sl],
            stage2_result=result_name(res2),
            stage1_steps=steps1[sl],
            stage2_steps=int(steps2),
            nonfinite_frames=np.asarray(nonfinite)[:m],
            subspace_dim=priors.pca.mask[sl].sum(1),
            gmm_components=np.isfinite(priors.gmm.log_weight[sl]).sum(1),
            seconds={},
            method=method,
            query_distance=distance[sl],
            out_of_reach=distance[sl] > OUT_OF_REACH,
            left_out_features=prior.left_out,
            clip_prior_weight=np.full(m, clip_weights[k]),
            unknowns_v=np.asarray(y2.v)[:m],
            unknowns_u=np.asarray(y2.u)[:m],
            chi_std=chi_std, tau_std=tau_std, frame_energy=energy,
        ))
    timings["solve_s"] += time.perf_counter() - t2 - timings["bands_s"] + bands_before
    return parts


def _pad_to(x, n: int) -> np.ndarray:
    """``x`` (numpy or JAX) padded to ``n`` frames by repeating its last frame."""
    return pad_frames(np.asarray(x), n)


def reach_weights(distance: np.ndarray) -> tuple[np.ndarray, float]:
    """Per-frame and whole-window prior weights from the query distances of a window's frames.

    A frame beyond :data:`OUT_OF_REACH` gets ``(OUT_OF_REACH / d)^REACH_POWER``; a window whose
    median distance exceeds :data:`CLIP_REACH` gets ``max(CLIP_WEIGHT_MIN, (CLIP_REACH /
    median)^CLIP_POWER)`` on every frame; both are 1 within reach. The solve multiplies them.
    """
    d = np.maximum(np.asarray(distance, float), 1e-12)
    frame = np.minimum(1.0, (OUT_OF_REACH / d) ** REACH_POWER)
    clip = float(min(1.0, max(CLIP_WEIGHT_MIN, (CLIP_REACH / float(np.median(d))) ** CLIP_POWER))) if d.size else 1.0
    return frame, clip


RESULT_NAMES: tuple[str, ...] = ("successful", "nonlinear_max_steps_reached", "nonlinear_divergence", "singular")
"""The optimistix results the reports name; :func:`result_code` numbers them in this order."""


def result_code(result) -> Array:
    """An optimistix ``RESULTS`` value as an integer array (its index in :data:`RESULT_NAMES`,
    ``len(RESULT_NAMES)`` for any other), so that jitted solvers return plain arrays."""
    code = jnp.asarray(len(RESULT_NAMES))
    for i in reversed(range(len(RESULT_NAMES))):
        if hasattr(optx.RESULTS, RESULT_NAMES[i]):
            code = jnp.where(result == getattr(optx.RESULTS, RESULT_NAMES[i]), i, code)
    return code


def result_name(result) -> str:
    """The name of an optimistix ``RESULTS`` value (``"successful"``, ...) or of its
    :func:`result_code`, for reports."""
    if isinstance(result, (int, np.integer, np.ndarray, jax.Array)):
        code = int(np.asarray(result))
        return RESULT_NAMES[code] if 0 <= code < len(RESULT_NAMES) else f"other ({code})"
    for name in RESULT_NAMES:
        if hasattr(optx.RESULTS, name) and bool(result == getattr(optx.RESULTS, name)):
            return name
    return str(result)


__all__ = [
    "ClipPriors", "FRAME_BUCKET", "METHODS", "block_frames", "clip_priors", "in_blocks", "RESULT_NAMES", "pad_frames", "result_code", "SolveResult", "check_kinematics", "clip_dynamics", "result_name",
    "solve_clip", "stage_one", "stage_two", "stage_two_bands", "window_owners", "window_starts", "reach_weights", "CLIP_REACH", "CLIP_POWER", "CLIP_WEIGHT_MIN",
    "OUT_OF_REACH", "REACH_POWER",
]
