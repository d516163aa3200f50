"""Contact reconciliation: the paper's Eq. 5 ("Full-body inverse dynamics optimization").

Lv, Chai & Xia (2016, Sec. 4) make measured contact consistent with the kinematics, per frame:

    min_{F, cop, tau_z}  w1 || (M qdd + C + G - J_F^T F - J_tz^T tau_z)_root ||^2
                       + w2 || F_z - F_z,init ||^2 + w3 || cop - cop_init ||^2,

with (w1, w2, w3) = (1, 1, 100), solved by Levenberg-Marquardt. The reconciled contact fills the
database that the prior learns from, and inverse dynamics with it gives the "ground-truth" joint
torques. Scores of contact estimates are always against the *measured* values, never these.

Variables and frames
--------------------
Per frame and LOADED foot (``trial.contact``): the ground force ``F`` (3, N, OpenSim ground frame,
+Y up), the centre of pressure ``cop`` (2: x and z, m, on the floor plane ``y = cop_height``) and
the free moment ``tau_z`` about the vertical (our ``tau_y``, N m). The paper's ``F_z`` is our
``fy``. An unloaded foot's wrench stays exactly zero (masked). Two initialisations:
``"plates"`` (measured F, cop, tau) and ``"insole"`` (the paper's: ``F_x = F_y(horizontal) =
tau_z = 0``, vertical force and COP measured). The priors of Eq. 5 always pull toward the measured
vertical force and COP; the initialisation only decides the starting point (and, for
``w_other > 0``, what the horizontal force and free moment are pulled toward).

Units and the reading of the weights
------------------------------------
``units="si"`` applies the weights to N, N m and m literally. ``units="normalized"`` applies them
to forces / (m g), moments / (m g L) and COP / L (``L`` = leg length of the model, the paper's
Eq. 14-17 scales), so that the weights are relative. Either way the paper's w1 = w2 on the same
quantity (vertical force) means the vertical root residual ``r`` is only halved: the minimiser of
``(r - d)^2 + d^2`` is ``d = r / 2``. The residual can reach ~0 only if the root *force* rows are
(nearly) a hard constraint, the weights then acting on the adjustments alone; ``w_root_force``
sets the weight of the 3 translational root rows separately (``CONSISTENT`` uses 1e6 in
normalized units, i.e. the constraint by penalty). The root *moment* rows keep w1: enforcing
them too would move the COP by ``M / F_y``, which leaves the foot at touch-down and lift-off.

Per frame, the dynamics are evaluated once (RNE for ``M qdd + C + G``, kinematics for the foot
point Jacobians at the initial COP); the generalized force of a wrench is exactly bilinear in the
COP offset and the force (:class:`FrameProblem`), so the LM residual is exact and cheap, and the
generalized forces with the reconciled contact (``tau``) come from the same model. Two builders
of the same problems: :func:`frame_problem` (MJX, pure JAX, traceable; :func:`solve_clip`) and
:func:`host_problems` (MuJoCo C on the host; :func:`solve_host`, what :func:`reconcile_trial`
uses: no per-model or per-clip-length compile, the LM on the 6 root rows compiles once). The
tests check both against :func:`ddid_jax.dynamics.inverse_dynamics` and against each other.

Frames without data
-------------------
A foot that carries load off the plates (a box, an off-plate step) has no measured force: the
frame has nothing to reconcile. A frame is *unmeasured support* when the kinematics require a
vertical support force more than ``missing_support_bw`` body weights above the measured total
(or the importer already marked a loaded foot unmeasured). Such frames are left out: their chi is
the measured one unchanged, they are excluded from every statistic and reported.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from ddid_jax.preprocess._common import require_trial_for_model
from ddid_jax.dynamics import host
from ddid_jax import dynamics
from ddid_jax.errors import InputError
from ddid_jax.io.database import MotionDatabase, update_database
from ddid_jax.io.records import CHI_FIELDS, TrialRecord
from ddid_jax.model.build import BodyModel

UP = 1  # OpenSim ground frame: chi is (fx, fy, fz, cop_x, cop_z, tau_y), +Y up
FLOOR_AXES = (0, 2)  # the COP's coordinates on the floor plane


# ------------------------------------------------------------------------------------------------
# Configuration
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ReconcileConfig:
    """Weights and options of Eq. 5.

    Attributes:
        w_root: w1, on the 6 root rows (overridden on the translational rows by ``w_root_force``).
        w_vertical: w2, on ``F_vertical - F_vertical,init`` of each loaded foot.
        w_cop: w3, on ``cop - cop_init`` of each loaded foot.
        w_root_force: weight of the 3 translational (force) root rows; None = ``w_root``.
        w_other: weight on the horizontal force and the free moment toward their initial values
            (not in the paper: 0 there; a small value picks the least change among the
            equally consistent splits of horizontal force between two feet).
        units: ``"si"`` (N, N m, m) or ``"normalized"`` (m g, m g L, L).
        init: ``"plates"`` or ``"insole"`` (F_horizontal = tau_z = 0).
        max_steps, rtol, atol: Levenberg-Marquardt (optimistix) settings; tighter than 1e-8
            stalls on round-off in a few frames when a root row is weighted 1e6.
        support_half_width_m: half-width of the foot's support area around the heel-toe segment.
        missing_support_bw: frames needing more vertical support than measured by this many body
            weights are unmeasured support (left out).
    """

    w_root: float = 1.0
    w_vertical: float = 1.0
    w_cop: float = 100.0
    w_root_force: float | None = None
    w_other: float = 0.0
    units: Literal["si", "normalized"] = "si"
    init: Literal["plates", "insole"] = "plates"
    max_steps: int = 64
    rtol: float = 1e-7  # on the scaled variables (BW, leg lengths): 1e-7 BW ~ 1e-4 N
    atol: float = 1e-7
    support_half_width_m: float = 0.05
    missing_support_bw: float = 0.3

    def __post_init__(self):
        if self.units not in ("si", "normalized"):
            raise InputError(f"ReconcileConfig.units must be 'si' or 'normalized', got {self.units!r}")
        if self.init not in ("plates", "insole"):
            raise InputError(f"ReconcileConfig.init must be 'plates' or 'insole', got {self.init!r}")
        for k in ("w_root", "w_vertical", "w_cop", "w_other"):
            if not getattr(self, k) >= 0:
                raise InputError(f"ReconcileConfig.{k} must be >= 0, got {getattr(self, k)!r}")


#: The paper's Eq. 5 literally: weights (1, 1, 100) on N, N m and m.
PAPER_SI = ReconcileConfig()
#: The paper's weights as relative weights on normalized quantities (F/(m g), M/(m g L), cop/L).
PAPER_NORMALIZED = ReconcileConfig(units="normalized")
#: Root force rows as a (penalty) hard constraint, the paper's weights on the adjustments, in
#: normalized units; a little weight on horizontal force / free moment change (least change).
CONSISTENT = ReconcileConfig(units="normalized", w_root_force=1e6, w_other=1e-3)
#: The paper's own setting: insole initialisation (horizontal force and free moment start at 0).
INSOLE_CONSISTENT = dataclasses.replace(CONSISTENT, init="insole")


# ------------------------------------------------------------------------------------------------
# Per-frame problem (pure JAX)
# ------------------------------------------------------------------------------------------------
class Weights(NamedTuple):
    """Square roots of the weights, and the scales of the residual units (traced)."""

    root: Float[Array, " 6"]  # sqrt(weight) per root row
    vertical: Float[Array, ""]
    cop: Float[Array, ""]
    other: Float[Array, ""]
    force_scale: Float[Array, ""]  # N per residual unit of force
    moment_scale: Float[Array, ""]  # N m per residual unit of moment
    length_scale: Float[Array, ""]  # m per residual unit of COP


class FrameProblem(NamedTuple):
    """Data of one frame: the exact (bilinear) contact model and the priors.

    For a force ``F`` at the world point ``p0 + delta`` on the foot body plus a vertical free
    moment ``tau``, the generalized force is ``jac_force^T F + jac_rot^T (delta x F + tau up)``
    (MuJoCo's point Jacobian is affine in the point: ``jacp(p) = jacp(p0) - [delta]x jacr``).
    """

    base: Float[Array, " nc"]  # M qdd + C + G on the model's coordinates
    jac_force: Float[Array, "2 nc 3"]  # translational Jacobian at the initial COP, per foot
    jac_rot: Float[Array, "2 nc 3"]  # rotational Jacobian of the foot body, per foot
    force0: Float[Array, "2 3"]  # initial force
    cop0: Float[Array, "2 2"]  # initial COP (x, z)
    tau0: Float[Array, " 2"]  # initial free moment
    force_prior: Float[Array, "2 3"]  # the measured force (prior of the vertical; w_other on the rest)
    cop_prior: Float[Array, "2 2"]
    tau_prior: Float[Array, " 2"]
    loaded: Float[Array, " 2"]  # 1.0 loaded, 0.0 unloaded
    feet: Float[Array, "2 2 3"]  # heel and toe points of each foot, world frame


def _scales(w: Weights) -> Float[Array, " 6"]:
    return jnp.stack([w.force_scale] * 3 + [w.length_scale] * 2 + [w.moment_scale])


def unpack(y: Float[Array, "2 6"], p: FrameProblem, w: Weights):
    """(force, cop, tau) of both feet from the scaled offsets ``y`` (masked by ``loaded``)."""
    x = y * _scales(w)
    m = p.loaded[:, None]
    force = m * (p.force0 + x[:, :3])
    cop = p.cop0 + x[:, 3:5]
    tau = p.loaded * (p.tau0 + x[:, 5])
    return force, cop, tau


def contact_force_model(
    force: Float[Array, "2 3"], cop: Float[Array, "2 2"], tau: Float[Array, " 2"], p: FrameProblem
) -> Float[Array, "2 nc"]:
    """Generalized force of each foot's wrench, ``J_F^T F + J_tz^T tau_z``, all coordinates."""
    dcop = cop - p.cop0
    delta = jnp.stack([dcop[:, 0], jnp.zeros_like(dcop[:, 0]), dcop[:, 1]], axis=-1)
    moment = jnp.cross(delta, force) + tau[:, None] * jnp.zeros(3).at[UP].set(1.0)
    return jnp.einsum("fci,fi->fc", p.jac_force, force) + jnp.einsum("fci,fi->fc", p.jac_rot, moment)


def generalized_model(y: Float[Array, "2 6"], p: FrameProblem, w: Weights) -> Float[Array, " nc"]:
    """``M qdd + C + G - J_F^T F - J_tz^T tau_z`` on every coordinate for the variables ``y``."""
    force, cop, tau = unpack(y, p, w)
    return p.base - contact_force_model(force, cop, tau, p).sum(0)


def root_rows(p: FrameProblem, root: tuple[int, ...]) -> FrameProblem:
    """The same problem restricted to the root rows (``model.root_index``: rotations, translations)."""
    idx = jnp.asarray(root, dtype=int)
    return p._replace(base=p.base[idx], jac_force=p.jac_force[:, idx], jac_rot=p.jac_rot[:, idx])


def residuals(y: Float[Array, "2 6"], args: tuple[FrameProblem, Weights]):
    """Eq. 5 as residuals ``fn(y, args)`` (sum of squares = the objective).

    ``args = (root_problem, weights)``: the problem restricted to the 6 root rows (3 rotational,
    then 3 translational, see :func:`root_rows`).
    """
    p, w = args
    force, cop, tau = unpack(y, p, w)
    root = generalized_model(y, p, w)
    root_units = jnp.concatenate([root[:3] / w.moment_scale, root[3:] / w.force_scale])
    m = p.loaded
    horiz = jnp.asarray(FLOOR_AXES)
    return {
        "root": w.root * root_units,
        "vertical_force": w.vertical * m * (force[:, UP] - p.force_prior[:, UP]) / w.force_scale,
        "cop": w.cop * m[:, None] * (cop - p.cop_prior) / w.length_scale,
        "horizontal_force": w.other * m[:, None] * (force[:, horiz] - p.force_prior[:, horiz]) / w.force_scale,
        "free_moment": w.other * m * (tau - p.tau_prior) / w.moment_scale,
        # keeps an unloaded foot's (unused, masked) variables at 0
        "unloaded": (1.0 - m)[:, None] * y,
    }


class FrameSolution(NamedTuple):
    """Per-frame output of :func:`solve_frames` (frame axis first when vmapped)."""

    force: Float[Array, "2 3"]
    cop: Float[Array, "2 2"]
    tau: Float[Array, " 2"]
    failed: Bool[Array, ""]
    result: Int[Array, ""]  # optimistix RESULTS index (0 = successful)
    steps: Int[Array, ""]


def solve_frame(p: FrameProblem, w: Weights, solver: optx.AbstractLeastSquaresSolver, max_steps: int) -> FrameSolution:
    """Eq. 5 for one frame; ``p`` restricted to the root rows. Failures are data, never NaN."""
    y0 = jnp.zeros((2, 6))
    sol = optx.least_squares(residuals, solver, y0, args=(p, w), max_steps=max_steps, throw=False)
    y = sol.value
    finite = jnp.all(jnp.isfinite(y))
    force, cop, tau = unpack(jnp.where(finite, y, y0), p, w)
    ok = finite & jnp.all(jnp.isfinite(force)) & jnp.all(jnp.isfinite(cop)) & jnp.all(jnp.isfinite(tau))
    force = jnp.where(ok, force, jnp.nan_to_num(p.force0 * p.loaded[:, None]))
    cop = jnp.where(ok, cop, jnp.nan_to_num(p.cop0))
    tau = jnp.where(ok, tau, jnp.nan_to_num(p.tau0 * p.loaded))
    code = jnp.asarray(sol.result._value, dtype=jnp.int32)
    failed = ~(ok & (sol.result == optx.RESULTS.successful))
    return FrameSolution(force, cop, tau, failed, code, jnp.asarray(sol.stats["num_steps"], dtype=jnp.int32))


# ------------------------------------------------------------------------------------------------
# Building the per-frame problems (pure JAX, vmapped) and the jitted clip entry point
# ------------------------------------------------------------------------------------------------
class ClipInput(NamedTuple):
    """One clip, frame-major, in the OpenSim ground frame (+Y up)."""

    q: Float[Array, "T nc"]
    qd: Float[Array, "T nc"]
    qdd: Float[Array, "T nc"]
    force_init: Float[Array, "T 2 3"]
    cop_init: Float[Array, "T 2 2"]
    tau_init: Float[Array, "T 2"]
    force_meas: Float[Array, "T 2 3"]
    cop_meas: Float[Array, "T 2 2"]
    tau_meas: Float[Array, "T 2"]
    cop_height: Float[Array, " 2"]
    loaded: Float[Array, "T 2"]


def frame_problem(
    model: BodyModel, q, qd, qdd, force0, cop0, tau0, force_prior, cop_prior, tau_prior, cop_height, loaded
) -> FrameProblem:
    """The :class:`FrameProblem` of one frame: one MJX pass (kinematics + RNE), one ``J^T``."""
    m = model.mjx_model
    qpos, qvel, qacc = model.cmap.lift(q, qd, qdd)
    d = dynamics.inverse_stage(m, qpos, qvel, qacc)  # qfrc_bias = M qacc + C + G
    cols, feet = [d.qfrc_bias[:, None]], []
    for k, foot in enumerate(model.feet):
        p0 = jnp.stack([cop0[k, 0], cop_height[k], cop0[k, 1]])
        jacp, jacr = dynamics.point_jacobian_mj(m, d, p0, foot.body_id)
        cols += [jacp, jacr]
        feet.append(jnp.stack([d.xpos[b] + d.xmat[b] @ jnp.asarray(pt) for b, pt in (foot.heel, foot.toe)]))
    _, vjp = jax.vjp(model.cmap.qpos, q)  # generalized forces on MuJoCo dofs -> coordinates
    proj = jax.vmap(lambda c: vjp(c)[0], in_axes=1, out_axes=1)(jnp.concatenate(cols, axis=1))
    base = proj[:, 0]
    jf = jnp.stack([proj[:, 1:4], proj[:, 7:10]])
    jr = jnp.stack([proj[:, 4:7], proj[:, 10:13]])
    return FrameProblem(
        base=base,
        jac_force=jf,
        jac_rot=jr,
        force0=force0,
        cop0=cop0,
        tau0=tau0,
        force_prior=force_prior,
        cop_prior=cop_prior,
        tau_prior=tau_prior,
        loaded=loaded,
        feet=jnp.stack(feet),
    )


class ClipOutput(NamedTuple):
    solution: FrameSolution  # (T, ...)
    before: Float[Array, "T nc"]  # generalized forces with the measured contact
    after: Float[Array, "T nc"]  # ... with the reconciled contact
    feet: Float[Array, "T 2 2 3"]  # heel, toe points
    problem: FrameProblem  # (T, ...) the per-frame problems, all coordinates


def solve_frames(
    model: BodyModel, clip: ClipInput, weights: Weights, max_steps: int = 64, rtol: float = 1e-10, atol: float = 1e-10
) -> ClipOutput:
    """Eq. 5 for every frame of a clip: vmapped Levenberg-Marquardt (optimistix), ``throw=False``."""
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)

    def one(q, qd, qdd, f0, c0, t0, fm, cm, tm, ld):
        p = frame_problem(model, q, qd, qdd, f0, c0, t0, fm, cm, tm, clip.cop_height, ld)
        sol = solve_frame(root_rows(p, model.root_index), weights, solver, max_steps)
        after = p.base - contact_force_model(sol.force, sol.cop, sol.tau, p).sum(0)
        # the measured wrench (its COP is the initial one in both initialisations)
        before = p.base - contact_force_model(fm * ld[:, None], c0, tm * ld, p).sum(0)
        return sol, before, after, p.feet, p

    out = jax.vmap(one)(
        clip.q, clip.qd, clip.qdd, clip.force_init, clip.cop_init, clip.tau_init,
        clip.force_meas, clip.cop_meas, clip.tau_meas, clip.loaded,
    )
    return ClipOutput(*out)


#: The jitted clip entry point (jit once per model: static fields of the model decide the trace).
solve_clip = eqx.filter_jit(solve_frames)


# ------------------------------------------------------------------------------------------------
# The same problems built on the host (MuJoCo C), solved by one model-independent compiled LM
# ------------------------------------------------------------------------------------------------
def host_problems(model: BodyModel, clip: ClipInput) -> FrameProblem:
    """Every frame's :class:`FrameProblem` (numpy, frame axis first) from MuJoCo's C engine.

    Equals :func:`frame_problem` vmapped over the clip (``tests/test_reconcile.py``) without any
    MJX compile: RNE and the foot Jacobians at the initial COP per frame, ``J^T`` of the
    coordinate map (:func:`ddid_jax.dynamics.host.frame_dynamics`).
    """
    a = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
    cop0 = a(clip.cop_init)
    h = a(clip.cop_height)
    p0 = np.stack([cop0[..., 0], np.broadcast_to(h, cop0.shape[:2]), cop0[..., 1]], axis=-1)
    fd = host.frame_dynamics(model, a(clip.q), a(clip.qd), a(clip.qdd), points=p0)
    return FrameProblem(
        base=fd.bias, jac_force=fd.jac_force, jac_rot=fd.jac_rot, force0=a(clip.force_init), cop0=cop0,
        tau0=a(clip.tau_init), force_prior=a(clip.force_meas), cop_prior=a(clip.cop_meas), tau_prior=a(clip.tau_meas),
        loaded=a(clip.loaded), feet=fd.feet,
    )


@eqx.filter_jit
def _solve_root_problems(p: FrameProblem, w: Weights, max_steps: int, rtol: float, atol: float) -> FrameSolution:
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    return jax.vmap(lambda pp: solve_frame(pp, w, solver, max_steps))(p)


def _contact_force_np(force, cop, tau, p: FrameProblem) -> np.ndarray:
    """numpy :func:`contact_force_model` over frames: (T, 2, nc)."""
    dcop = cop - p.cop0
    delta = np.stack([dcop[..., 0], np.zeros_like(dcop[..., 0]), dcop[..., 1]], axis=-1)
    moment = np.cross(delta, force)
    moment[..., UP] += tau
    return np.einsum("tfci,tfi->tfc", p.jac_force, force) + np.einsum("tfci,tfi->tfc", p.jac_rot, moment)


def solve_host(
    model: BodyModel, clip: ClipInput, weights: Weights, max_steps: int = 64, rtol: float = 1e-10,
    atol: float = 1e-10, chunk: int = 256,
) -> ClipOutput:
    """:func:`solve_frames` with the problems from :func:`host_problems`.

    The LM only sees the 6 root rows, so its compile does not depend on the model: frames go
    through one jitted, vmapped solve in chunks of ``chunk`` (the last padded), compiled once
    per process (and per ``max_steps, rtol, atol``).
    """
    p = host_problems(model, clip)
    root = np.asarray(model.root_index)
    pr = p._replace(base=p.base[:, root], jac_force=p.jac_force[:, :, root], jac_rot=p.jac_rot[:, :, root])
    T = p.base.shape[0]
    parts = []
    for s in range(0, T, chunk):
        idx = np.minimum(np.arange(s, s + chunk), T - 1)
        sub = jax.tree_util.tree_map(lambda x: jnp.asarray(x[idx]), pr)
        out = _solve_root_problems(sub, weights, int(max_steps), float(rtol), float(atol))
        parts.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[: min(chunk, T - s)], out))
    sol = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=0), *parts)
    ld = p.loaded
    after = p.base - _contact_force_np(sol.force, sol.cop, sol.tau, p).sum(1)
    before = p.base - _contact_force_np(p.force_prior * ld[..., None], p.cop0, p.tau_prior * ld, p).sum(1)
    return ClipOutput(sol, before, after, p.feet, p)


# ------------------------------------------------------------------------------------------------
# Trial level (host side)
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ReconcileStats:
    """Per-trial numbers over the reconciled frames: a loaded foot and measured support.

    Left out: unmeasured-support frames (no data) and flight frames (no loaded foot: nothing to
    reconcile; their root residual is the kinematics' own, ``root_force_rms_pct_bw_flight``).

    Root residual force = the translational root rows (N, Euclidean norm per frame, RMS over
    frames); moment = the rotational root rows (N m, same). ``force_change_rms_pct_bw``: Euclidean
    norm per frame of the change over both feet (at least the root force residual before when the
    residual is removed); ``force_change_per_foot_rms_pct_bw``: per loaded foot-frame. ``cop_inside_*`` = fraction of loaded foot-frames
    whose COP lies within ``support_half_width_m`` of the foot's heel-toe segment on the floor.
    """

    body_weight_n: float
    frames: int
    frames_reconciled: int
    frames_unmeasured_support: int
    frames_flight: int
    solver_failures: int
    root_force_rms_n_before: float
    root_force_rms_n_after: float
    root_force_rms_pct_bw_before: float
    root_force_rms_pct_bw_after: float
    root_vertical_rms_pct_bw_before: float
    root_vertical_rms_pct_bw_after: float
    root_moment_rms_n_m_before: float
    root_moment_rms_n_m_after: float
    force_change_rms_pct_bw: float
    vertical_force_change_rms_pct_bw: float
    force_change_per_foot_rms_pct_bw: float
    root_force_rms_pct_bw_flight: float
    cop_change_rms_cm: float
    cop_inside_measured: float
    cop_inside_reconciled: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True, eq=False)
class Reconciliation:
    """Result of :func:`reconcile_trial`; arrays are numpy, frames of the trial.

    Attributes:
        chi_reconciled: (T, 2, 6) in ``CHI_FIELDS`` order; unloaded feet 0 (COP = 0 too);
            unmeasured-support frames keep the measured chi.
        tau: (T, nc) generalized forces with the reconciled contact (root rows = residual,
            the rest = "ground-truth" joint torques), N m or N.
        joint_torques: (T, na) the actuated rows of ``tau`` (``model.actuated_index``).
        root_before, root_after: (T, 6) root rows with measured / reconciled contact.
        reconciled: (T,) frames scored (a loaded foot, measured support); unmeasured_support:
            (T,) frames left out for lack of data (chi = measured there).
        failed: (T,) solver did not report success (the frame keeps its last finite iterate, or
            the initial value); result: (T,) optimistix ``RESULTS`` index; steps: (T,).
        cop_inside: (T, 2) reconciled COP inside the support area (False where unloaded).
    """

    name: str
    config: ReconcileConfig
    chi_reconciled: Float[np.ndarray, "T 2 6"]
    tau: Float[np.ndarray, "T nc"]
    joint_torques: Float[np.ndarray, "T na"]
    root_before: Float[np.ndarray, "T 6"]
    root_after: Float[np.ndarray, "T 6"]
    reconciled: Bool[np.ndarray, " T"]
    unmeasured_support: Bool[np.ndarray, " T"]
    failed: Bool[np.ndarray, " T"]
    result: Int[np.ndarray, " T"]
    steps: Int[np.ndarray, " T"]
    cop_inside: Bool[np.ndarray, "T 2"]
    stats: ReconcileStats

    def derived_arrays(self) -> dict[str, np.ndarray]:
        """Arrays for ``update_database(derived=...)``."""
        return {
            "chi_reconciled": self.chi_reconciled,
            "tau": self.tau,
            "reconciled": self.reconciled,
            "unmeasured_support": self.unmeasured_support,
        }


def leg_length(model: BodyModel) -> float:
    """Height of the pelvis origin above the lowest heel/toe point in the default pose, m.

    Computed on the host with MuJoCo's C kinematics (no tracing).
    """
    data = mujoco.MjData(model.mj_model)
    data.qpos[:] = model.default_qpos()
    mujoco.mj_kinematics(model.mj_model, data)
    low = min(
        float((data.xpos[b] + data.xmat[b].reshape(3, 3) @ np.asarray(pt))[UP])
        for f in model.feet
        for b, pt in (f.heel, f.toe)
    )
    pelvis = int(model.feet[0].body_id)
    while model.body_parent[pelvis] != 0:
        pelvis = int(model.body_parent[pelvis])
    return max(float(data.xpos[pelvis][UP]) - low, 0.3)


def make_weights(model: BodyModel, config: ReconcileConfig) -> Weights:
    """The weights of the reconciliation objective (Eq. 5) for ``model``: in ``"normalized"``
    units forces are scaled by body weight (N), moments by body weight x leg length (N m) and
    lengths by leg length (m); in ``"si"`` units every scale is 1 (N, N m, m).

    Raises:
        InputError: a model whose root is not 3 rotations then 3 translations.
    """
    g = float(np.linalg.norm(model.gravity))
    if config.units == "normalized":
        fs, ls = model.mass * g, leg_length(model)
        ms = fs * ls
    else:
        fs = ms = ls = 1.0
    w_force = config.w_root if config.w_root_force is None else config.w_root_force
    kinds = [model.coordinate_kinds[i] for i in model.root_index]
    if sorted(kinds) != ["rotational"] * 3 + ["translational"] * 3 or kinds[:3] != ["rotational"] * 3:
        raise InputError(
            f"model {model.name!r}: reconciliation expects 6 root coordinates, 3 rotations then 3 "
            f"translations; got {[model.coordinate_names[i] for i in model.root_index]}"
        )
    root = np.sqrt(np.array([config.w_root] * 3 + [w_force] * 3))
    def f(x):
        return jnp.asarray(x, dtype=jnp.float64)  # strong float64: one trace for every config

    return Weights(
        root=f(root), vertical=f(np.sqrt(config.w_vertical)), cop=f(np.sqrt(config.w_cop)),
        other=f(np.sqrt(config.w_other)), force_scale=f(fs), moment_scale=f(ms), length_scale=f(ls),
    )



def _capsule_inside(cop: np.ndarray, seg: np.ndarray, half_width: float) -> np.ndarray:
    """cop (..., 2) within ``half_width`` of segment seg (..., 2 (heel, toe), 2) on the floor."""
    a, b = seg[..., 0, :], seg[..., 1, :]
    ab = b - a
    s = np.clip(np.sum((cop - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-12), 0.0, 1.0)
    d = np.linalg.norm(cop - (a + s[..., None] * ab), axis=-1)
    return d <= half_width


def _rms(x: np.ndarray) -> float:
    """RMS over frames of the Euclidean norm along the last axes (NaN when no frames)."""
    if x.shape[0] == 0:
        return float("nan")
    return float(np.sqrt(np.mean(np.sum(x.reshape(x.shape[0], -1) ** 2, axis=1))))


def reconcile_trial(model: BodyModel, trial: TrialRecord, config: ReconcileConfig = CONSISTENT) -> Reconciliation:
    """Eq. 5 on every frame of ``trial``; statistics over the frames that have measured support."""
    require_trial_for_model(model, trial)
    chi = np.asarray(trial.chi, dtype=float)
    loaded = np.asarray(trial.contact, dtype=bool)
    t = chi.shape[0]
    f_meas = chi[..., :3] * loaded[..., None]
    c_meas = np.where(loaded[..., None], chi[..., 3:5], 0.0)
    t_meas = chi[..., 5] * loaded
    if config.init == "insole":
        f0 = np.zeros_like(f_meas)
        f0[..., UP] = f_meas[..., UP]
        t0 = np.zeros_like(t_meas)
    else:
        f0, t0 = f_meas, t_meas
    clip = ClipInput(
        q=jnp.asarray(trial.q), qd=jnp.asarray(trial.qd), qdd=jnp.asarray(trial.qdd),
        force_init=jnp.asarray(f0), cop_init=jnp.asarray(c_meas), tau_init=jnp.asarray(t0),
        force_meas=jnp.asarray(f_meas), cop_meas=jnp.asarray(c_meas), tau_meas=jnp.asarray(t_meas),
        cop_height=jnp.asarray(trial.cop_height, dtype=float), loaded=jnp.asarray(loaded, dtype=float),
    )
    weights = make_weights(model, config)
    sol, before, after, feet, _ = solve_host(model, clip, weights, config.max_steps, config.rtol, config.atol)
    sol = jax.tree_util.tree_map(np.asarray, sol)
    before, after, feet = np.asarray(before), np.asarray(after), np.asarray(feet)
    root = np.asarray(model.root_index)
    rb, ra = before[:, root], after[:, root]

    bw = model.mass * float(np.linalg.norm(model.gravity))
    # unmeasured support: kinematics need much more vertical support than the plates measure
    # (the vertical root row with the measured contact = required minus measured support)
    missing = rb[:, 3 + UP] > config.missing_support_bw * bw
    unmeasured = missing | np.any(loaded & ~np.asarray(trial.measured, dtype=bool), axis=1)
    flight = ~loaded.any(axis=1) & ~unmeasured
    rec = ~unmeasured & ~flight

    chi_rec = np.zeros_like(chi)
    chi_rec[..., :3] = sol.force
    chi_rec[..., 3:5] = np.where(loaded[..., None], sol.cop, 0.0)
    chi_rec[..., 5] = sol.tau
    chi_rec[unmeasured] = chi[unmeasured]
    tau = np.where(unmeasured[:, None], before, after)
    ra = tau[:, root]

    inside_rec = _capsule_inside(chi_rec[..., 3:5], feet[..., list(FLOOR_AXES)], config.support_half_width_m) & loaded
    inside_meas = _capsule_inside(chi[..., 3:5], feet[..., list(FLOOR_AXES)], config.support_half_width_m) & loaded
    lf = loaded & rec[:, None]
    n_lf = max(int(lf.sum()), 1)
    stats = ReconcileStats(
        body_weight_n=bw,
        frames=t,
        frames_reconciled=int(rec.sum()),
        frames_unmeasured_support=int(unmeasured.sum()),
        frames_flight=int(flight.sum()),
        solver_failures=int((sol.failed & rec).sum()),
        root_force_rms_n_before=_rms(rb[rec, 3:]),
        root_force_rms_n_after=_rms(ra[rec, 3:]),
        root_force_rms_pct_bw_before=100 * _rms(rb[rec, 3:]) / bw,
        root_force_rms_pct_bw_after=100 * _rms(ra[rec, 3:]) / bw,
        root_vertical_rms_pct_bw_before=100 * _rms(rb[rec, 3 + UP]) / bw,
        root_vertical_rms_pct_bw_after=100 * _rms(ra[rec, 3 + UP]) / bw,
        root_moment_rms_n_m_before=_rms(rb[rec, :3]),
        root_moment_rms_n_m_after=_rms(ra[rec, :3]),
        force_change_rms_pct_bw=100 * _rms((chi_rec[..., :3] - f_meas)[rec]) / bw,
        vertical_force_change_rms_pct_bw=100 * _rms((chi_rec[..., UP] - f_meas[..., UP])[rec]) / bw,
        force_change_per_foot_rms_pct_bw=100 * _rms((chi_rec[..., :3] - f_meas)[lf]) / bw,
        root_force_rms_pct_bw_flight=100 * _rms(rb[flight, 3:]) / bw,
        cop_change_rms_cm=100 * float(np.sqrt(np.sum(((chi_rec[..., 3:5] - c_meas)[lf]) ** 2) / n_lf)),
        cop_inside_measured=float(inside_meas[lf].sum() / n_lf),
        cop_inside_reconciled=float(inside_rec[lf].sum() / n_lf),
    )
    return Reconciliation(
        name=trial.name,
        config=config,
        chi_reconciled=chi_rec,
        tau=tau,
        joint_torques=tau[:, np.asarray(model.actuated_index, dtype=int)],
        root_before=rb,
        root_after=ra,
        reconciled=rec,
        unmeasured_support=unmeasured,
        failed=np.asarray(sol.failed, dtype=bool),
        result=np.asarray(sol.result),
        steps=np.asarray(sol.steps),
        cop_inside=inside_rec,
        stats=stats,
    )


def reconcile_database(path, config: ReconcileConfig = CONSISTENT, *, write: bool = False, on_trial=None) -> dict:
    """Reconcile every trial of a database; ``{"trials": {name: stats dict}}``.

    With ``write=True`` the arrays of :meth:`Reconciliation.derived_arrays` are stored under each
    trial's ``derived/`` (atomically, :func:`~ddid_jax.io.database.update_database`).
    """
    out: dict = {"config": dataclasses.asdict(config), "trials": {}}
    derived: dict[str, dict[str, np.ndarray]] = {}
    with MotionDatabase(path) as db:
        models: dict[str, BodyModel] = {}
        for name in db.trial_names():
            trial = db.trial(name)
            if trial.subject not in models:
                models[trial.subject] = db.subject(trial.subject).body_model()
            r = reconcile_trial(models[trial.subject], trial, config)
            out["trials"][name] = r.stats.as_dict()
            derived[name] = r.derived_arrays()
            if on_trial:
                on_trial(name, r)
    if write:
        update_database(path, derived=derived)
    return out


if CHI_FIELDS != ("fx", "fy", "fz", "cop_x", "cop_z", "tau_y"):  # the layout this module reads
    raise ImportError("ddid_jax.io.records.CHI_FIELDS changed; update preprocess.reconcile")

__all__ = [
    "CONSISTENT",
    "ClipInput",
    "ClipOutput",
    "FrameProblem",
    "FrameSolution",
    "INSOLE_CONSISTENT",
    "PAPER_NORMALIZED",
    "PAPER_SI",
    "ReconcileConfig",
    "ReconcileStats",
    "Reconciliation",
    "Weights",
    "contact_force_model",
    "frame_problem",
    "generalized_model",
    "host_problems",
    "solve_host",
    "leg_length",
    "make_weights",
    "reconcile_database",
    "reconcile_trial",
    "residuals",
    "root_rows",
    "solve_clip",
    "solve_frame",
    "solve_frames",
    "unpack",
]
