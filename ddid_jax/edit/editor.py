"""Physics-based motion editing (the paper's Eq. 23, Section 6.1): the motion itself is unknown.

Given a motion, its contact schedule and a physical edit (friction coefficient, gravity, added
segment masses), find the motion closest to the input that is physically valid under the edit.
Per frame ``t`` the unknowns are

* ``q_t``: every coordinate of the model, the root's included;
* ``v_t`` (2, M, 4): each foot's contact-point forces as friction-pyramid weights of the edit's
  ``mu`` (:func:`ddid_jax.contact.friction_basis`), exactly as the data-driven solver has them
  (:mod:`ddid_jax.solver.terms`), so every point force is inside the edited pyramid by
  construction and the COP and free moment follow from the point forces (the friction term of
  weight 100 holds exactly and carries no energy);
* ``u_t``: the coefficients of the frame's local PCA subspace (Eq. 18).

The velocities and accelerations are the paper's differences of the unknown ``q``
(:func:`ddid_jax.kinematics.finite_differences`: central accelerations, and central velocities,
which a spline of the samples has, by default; the paper's backward velocities with
``EditConfig.velocity="backward"``), so the physics of frame ``t`` couples ``q_{t-1}, q_t, q_{t+1}``. The joint torques are the inverse
dynamics of the unknown motion with its contact (the actuated rows of Eq. 3 under the edited
model and gravity; not unknowns), so the physical term (Eq. 9-11) acts on the root rows, where
the contact must supply what the motion needs.

Terms (``0.5 |r|^2`` each, the paper's weights ``lambda`` = 2, 2, 1000, 100, 1 for physical,
prior, constraints, friction, smooth):

* **physical**: root rows of ``M qdd + C + G - J_F^T F - J_tz^T tau_z`` over ``sigma`` (the
  solver's ``sigma_physics``), in edited body weights, at the interior frames 1..T-2 (the end
  frames have no central difference);
* **prior**: the GMM of ``u`` plus the probabilistic-PCA distance of the unknowns' features from
  the local subspace, on the dynamic features ``(tau, chi)`` (Eq. 14-17, scaled by the *edited*
  body weight ``m |g|``, body weight times height, leg length: a prior learned under Earth's
  gravity in ordinary shoes says how forces and torques are shaped *relative to body weight*,
  which is what transfers to the moon or a heavy shoe) and on the joints' ``q, qd, qdd``. The
  joints' term is taken relative to the input: its distance from the subspace less the input's
  own (at the start coefficients), so the input's style, however far the database's other
  subjects are from it, is kept, and an edit is charged for changes of the joints that leave
  the directions the local subspace spans (an unedited input is then not pulled towards the
  other subjects' joint angles: that pull changed the Gait2354 walk by 3-5 deg). The
  local models are those of the *input* frames (the k nearest examples are a discrete choice,
  made once). The root's pose and rate features (pelvis height, heading steps, root velocity in
  the heading frame) are left out of the editor's prior: they describe the path, which the user
  constraints govern, and in the database they come from a host-side differencing of the
  pelvis frame that is not part of the editor's differentiable motion;
* **constraints** ``E_c`` (:class:`Constraints`, named and composable; weight 1000): the contact
  schedule (a foot carries force only in its contact frames: structural, always on), planted
  points that neither slide (relative to the support surface, a treadmill belt's velocity where
  the walk is on one) nor leave the floor, the root's horizontal path (exact, its two ends,
  its start, or free), pinned body points, closeness to the input motion (all coordinates
  weakly, chosen joints or frames strongly);
* **friction**: exact by construction (above);
* **smooth** (Eq. 22): second differences of each foot's force, COP and free moment; and
  (``smooth_motion``, weight ``lambda_smooth``) the change of the coordinates' accelerations
  from the input (:func:`change_smoothness_residual`: without it the optimiser meets the physics
  by frame-to-frame zig-zags of the motion, to which central differences are blind).

Derivatives are exact, by JAX through the MJX dynamics (the Jacobian-vector products that
:class:`~ddid_jax.solver.banded.BandedLeastSquares` colours); the damped Gauss-Newton step of
optimistix's Levenberg-Marquardt is the block-banded Cholesky of that module (bandwidth 2: the
difference stencil). Long clips go in overlapping windows of
:data:`~ddid_jax.solver.solve.WINDOW_FRAMES` frames, each window held to the previous window's
result on the frames the previous one owns. The start is the input motion with its data-driven
solution under the edited physics (:func:`ddid_jax.solver.solve.solve_clip`).
"""

from __future__ import annotations

import dataclasses
import math
import time as time_mod
from collections.abc import Callable
from typing import Any, Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float

from ddid_jax import dynamics
from ddid_jax.dynamics import mjx_engine
from ddid_jax.aot import cached_jit
from ddid_jax.config import require_x64
from ddid_jax.contact import DEFAULT_MU, checked_surface_velocity, friction_basis
from ddid_jax.dynamics.wrench import wrench_to_chi
from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel
from ddid_jax.prior import features as ft
from ddid_jax.prior import gmm as gmm_mod
from ddid_jax.prior import pca as pca_mod
from ddid_jax.prior.database import PriorData
from ddid_jax.prior.local import PriorConfig
from ddid_jax.solver import terms
from ddid_jax.solver.banded import BandedLeastSquares, normal_blocks
from ddid_jax.solver.solve import (
    FRAME_BUCKET,
    WINDOW_FRAMES,
    clip_priors,
    pad_frames,
    reach_weights,
    result_name,
    result_code,
    row_scales,
    solve_clip,
    window_owners,
    window_starts,
)
from ddid_jax.dynamics.mjx_engine import FootWrench

__all__ = [
    "AddedMass",
    "Constraints",
    "Edit",
    "EditConfig",
    "EditResult",
    "FILTER_SETTINGS",
    "PLANTED_BAND_M",
    "Pin",
    "ROOT_PATH_MODES",
    "WindowProblem",
    "dead_zone",
    "edit_motion",
    "edit_residuals",
    "planted_frames",
    "standing_points",
]

UP = 1
STANDING_BAND_M = 0.01
"""A contact point of a planted foot is *standing* in a frame when it is within this height of
the foot's lowest point in the input (as :data:`ddid_jax.edit.validity.PLANTED_POINT_BAND_MM`):
the points that must not slide. A rolling foot's lifted heel or toe is free to move."""

ROOT_PATH_MODES = ("path", "ends", "start", "free")
"""How :class:`Constraints` holds the root's horizontal position: every frame (``path``), the
first and last frame (``ends``: the start, end and travelled distance), the first frame only
(``start``), or not at all (``free``)."""


# ------------------------------------------------------------------------------------------------
# The edit and the constraints (host side, checked)
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class AddedMass:
    """A rigid load fixed to a body (:meth:`BodyModel.with_added_mass`): ``kg`` at ``offset`` (m,
    the body's frame) with ``inertia`` ``(xx, yy, zz, xy, xz, yz)`` kg m^2 about its own centre
    (None: a point mass)."""

    body: str
    kg: float
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia: tuple[float, float, float, float, float, float] | None = None


@dataclasses.dataclass(frozen=True)
class Edit:
    """A physical edit: friction coefficient, gravity vector (m/s^2, world frame; None keeps the
    model's) and rigid loads added to segments. Any combination; the default changes nothing."""

    mu: float = DEFAULT_MU
    gravity: tuple[float, float, float] | None = None
    added_mass: tuple[AddedMass, ...] = ()

    def check(self, model: BodyModel) -> None:
        """Raises an :class:`InputError` (one sentence) for a value no edit can have."""
        mu = _number(self.mu, "friction coefficient mu")
        if not mu > 0:
            raise InputError(f"friction coefficient mu must be positive, got {self.mu}")
        if self.gravity is not None:
            g = np.asarray(self.gravity, dtype=float) if _is_numeric(self.gravity) else None
            if g is None or g.shape != (3,) or not np.isfinite(g).all():
                raise InputError(f"gravity must be three finite numbers (gx gy gz, m/s^2), got {self.gravity!r}")
            if not np.linalg.norm(g) > 0:
                raise InputError("gravity must not be zero (the motion's weight defines every %BW number)")
        bodies = {b.name for b in model.spec.bodies}
        for a in self.added_mass:
            if not isinstance(a, AddedMass):
                raise InputError(f"added_mass entries must be AddedMass, got {a!r}")
            if a.body not in bodies:
                raise InputError(f"unknown body {a.body!r} for an added mass; the model's bodies: {', '.join(sorted(bodies))}")
            kg = _number(a.kg, f"added mass at {a.body}")
            if not kg >= 0:
                raise InputError(f"added mass at {a.body} must be a non-negative number of kg, got {a.kg}")
            off = np.asarray(a.offset, float) if _is_numeric(a.offset) else None
            if off is None or off.shape != (3,) or not np.isfinite(off).all():
                raise InputError(f"added mass offset at {a.body} must be three finite numbers (m), got {a.offset!r}")
            if a.inertia is not None:
                ii = np.asarray(a.inertia, float) if _is_numeric(a.inertia) else None
                if ii is None or ii.shape != (6,) or not np.isfinite(ii).all() or (ii[:3] < 0).any():
                    raise InputError(f"added inertia at {a.body} must be six finite numbers (xx yy zz xy xz yz, kg m^2), got {a.inertia!r}")

    def apply(self, model: BodyModel) -> BodyModel:
        """``model`` under the edit (gravity and masses; ``mu`` belongs to the contact)."""
        self.check(model)
        out = model
        if self.gravity is not None:
            out = out.with_gravity(np.asarray(self.gravity, float))
        for a in self.added_mass:
            out = out.with_added_mass(a.body, float(a.kg), a.offset, a.inertia)
        return out

    def as_dict(self, model: BodyModel) -> dict[str, Any]:
        """The JSON form: ``mu``, ``gravity`` (the edited vector), ``added_mass`` [{body, kg}]."""
        g = self.gravity if self.gravity is not None else tuple(float(x) for x in model.gravity)
        return {"mu": float(self.mu), "gravity": [float(x) for x in g],
                "added_mass": [{"body": a.body, "kg": float(a.kg), "offset": list(a.offset)} for a in self.added_mass]}


def _is_numeric(x) -> bool:
    try:
        np.asarray(x, dtype=float)
        return True
    except (TypeError, ValueError):
        return False


def _number(x, what: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number, got {x!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{what} must be finite, got {x!r}")
    return v


@dataclasses.dataclass(frozen=True)
class Pin:
    """Hold a point fixed to ``body`` (``point`` in the body's frame, m) at ``target`` (world, m;
    None: where the input motion has it) in the given ``frames``."""

    body: str
    frames: tuple[int, ...]
    point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target: tuple[float, float, float] | None = None


@dataclasses.dataclass(frozen=True)
class Constraints:
    """The user constraints ``E_c`` of Eq. 23, each a named residual term (weight
    ``EditConfig.lambda_constraint``).

    Attributes:
        planted: planted contact points (the standing points, :data:`STANDING_BAND_M`, of feet
            labelled planted) do not slide between consecutive planted frames (relative to the
            support surface: a treadmill belt moves them, ``edit_motion(surface_velocity=)``) and keep their
            input height above the floor relative to the foot's lowest point (which sits on the
            floor); no contact point of any foot goes below the floor.
        root_path: one of :data:`ROOT_PATH_MODES`.
        pins: :class:`Pin` s.
        keep_joints: coordinate names held close to the input at every frame (strongly: units of
            ``EditConfig.keep_scale_rad``).
        keep_frames: frames at which every coordinate is held close to the input (strongly).
        closeness: weight of the weak pull of every coordinate towards the input (units of
            ``EditConfig.close_scale_rad`` / ``_m``): picks the solution nearest the input where
            the other terms leave freedom.
        keep_ends: the first and last ``keep_ends`` frames are held at the input (strongly), so
            that the clip starts and ends in the input's state (its velocities included: the
            clip's change of momentum is the input's).

    The contact schedule is always kept: a foot carries force only in its contact frames.
    """

    planted: bool = True
    root_path: Literal["path", "ends", "start", "free"] = "start"
    pins: tuple[Pin, ...] = ()
    keep_joints: tuple[str, ...] = ()
    keep_frames: tuple[int, ...] = ()
    closeness: float = 1.0
    keep_ends: int = 0

    def check(self, model: BodyModel, n_frames: int) -> None:
        if self.root_path not in ROOT_PATH_MODES:
            raise InputError(f"root_path must be one of {ROOT_PATH_MODES}, got {self.root_path!r}")
        unknown = [c for c in self.keep_joints if c not in model.coordinate_names]
        if unknown:
            raise InputError(f"keep_joints names coordinates the model lacks: {unknown}")
        for f in self.keep_frames:
            if not (isinstance(f, (int, np.integer)) and 0 <= f < n_frames):
                raise InputError(f"keep_frames must be frame indices in 0..{n_frames - 1}, got {f!r}")
        bodies = {b.name for b in model.spec.bodies}
        for p in self.pins:
            if p.body not in bodies:
                raise InputError(f"pin on unknown body {p.body!r}")
            if not p.frames or any(not (isinstance(f, (int, np.integer)) and 0 <= f < n_frames) for f in p.frames):
                raise InputError(f"pin on {p.body}: frames must be indices in 0..{n_frames - 1}, got {p.frames!r}")
        if not (isinstance(self.keep_ends, (int, np.integer)) and 0 <= self.keep_ends <= n_frames // 2):
            raise InputError(f"keep_ends must be a number of frames in 0..{n_frames // 2}, got {self.keep_ends!r}")
        c = _number(self.closeness, "closeness")
        if c < 0:
            raise InputError(f"closeness must be non-negative, got {self.closeness}")


DEFAULT_CONSTRAINTS: dict[str, Constraints] = {
    "friction": Constraints(planted=True, root_path="start"),
    "gravity": Constraints(planted=True, root_path="start"),
    "mass": Constraints(planted=True, root_path="path", keep_ends=2),
    "none": Constraints(planted=True, root_path="path", keep_ends=2),
}
"""The constraints each kind of edit uses by default, and why:

* ``friction``: planted feet stay put and on the floor, the root keeps only its start. On less
  friction the horizontal forces must fall, so the body's horizontal accelerations must: the
  steps and the speed must be free to change (a friction edit that kept every footstep and the
  root's exact path would leave the optimiser no freedom to lower them).
* ``gravity``: as friction (the vertical and horizontal momentum budget changes with gravity).
* ``mass`` (an added load): the motion can stay as it is (the torques and contact adjust), so
  the root keeps its whole horizontal path, the clip's two first and last frames are held (it
  starts and ends as the input does), and the feet stay planted.
* ``none``: no physical change (the foot-skate filter): as ``mass``.

The most restrictive kind of a combined edit wins in this order: friction, gravity, mass.
"""


def default_constraints(edit: Edit, model: BodyModel) -> Constraints:
    """:data:`DEFAULT_CONSTRAINTS` of the edit's kind."""
    if edit.mu < DEFAULT_MU - 1e-12:
        return DEFAULT_CONSTRAINTS["friction"]
    if edit.gravity is not None and not np.allclose(np.asarray(edit.gravity, float), model.gravity):
        return DEFAULT_CONSTRAINTS["gravity"]
    if edit.added_mass:
        return DEFAULT_CONSTRAINTS["mass"]
    return DEFAULT_CONSTRAINTS["none"]


class EditConfig(eqx.Module):
    """Weights and settings of the editor (the paper's weights where it gives them).

    ``sigma_physics`` is the solver's (:class:`~ddid_jax.solver.terms.SolverConfig`). The
    constraint residuals are in units of ``constraint_scale_m`` (slip, floor, pins) and
    ``root_scale_m`` (root path); closeness in ``close_scale_rad`` / ``close_scale_m`` and, for
    the kept joints and frames, ``keep_scale_rad``; the smoothness of the edit's change
    (:func:`change_smoothness_residual`, weight ``lambda_smooth``) in ``change_accel_scale``
    (rad/s^2 or m/s^2). ``trust_rad`` / ``trust_m``: the initial
    trust region of each outer iteration's coordinate change (:func:`solve_window`); ``steps``
    inner Levenberg-Marquardt steps per outer iteration, at most ``outer_steps`` of those (5 x 10:
    the inner model is only as good as its linearization, so solving it to the end wastes steps;
    on the 2 s library walk under mu 0.2, 5 x 10 reached a lower exact energy, 16.5k, than 3 x 15,
    17.0k, in 50 steps against 150 for the earlier 15 x 10, each step ~1.6 s). The
    weights are array leaves (no recompilation when they change).

    ``velocity``: the difference of the unknown motion its velocities are (:func:`differences`).
    ``"central"`` (default) makes the edit physically valid for the motion as a smooth curve
    through its samples, which is what OpenSim's ID tool (and any tool that splines the
    samples) checks; ``"backward"`` is the paper's (Section 5: backward velocities, central
    accelerations). A backward velocity is half a frame late, which moves the
    velocity-dependent torques: on the Gait2354 walk with a 10 kg shoe, OpenSim's ID tool on the
    ``--opensim`` files disagrees with the edit's hip rotation torque by 7.19 % of its peak with
    backward velocities and by 0.46 % with central ones; and Arnold walk3 under moon gravity
    ends with a 8.61 % BW worst root residual with backward velocities, 3.10 % with central
    ones (``ddid edit`` on dev.h5, 2026-12-18). The paper's differences were made for the inverse
    dynamics of captured motion, whose samples other tools read as they are; an edit's motion is
    an output, and the central scheme is the one under which it is valid for them.

    ``floor_tolerance_m``, ``slip_tolerance_m``: how far a standing point may sit from its
    target height and slide per frame before the planted-feet terms cost anything (a smooth dead
    zone, :func:`dead_zone`), and ``planted_band_m`` the input height below which a foot in
    contact is planted (:func:`planted_frames`). The validity an edit is held to allows 5 mm from
    the floor and 2 mm of slip per frame; captured motion has its feet a few millimetres off and
    sliding by about half a millimetre per frame (the Gait2354 walk: 0.55 mm/frame mean), and
    holding them exactly still and on the floor moved its joints by 2.54 deg RMS in an edit that
    changes no physics (mu 0.8); with 3 mm, 1 mm/frame and the 8 mm band (the frames with a foot
    8 to 15 mm up are the contact labels' lift-off and touch-down) 0.89 deg, on the Rajagopal
    walk 2.33 -> 0.86 deg, with the feet within 3.1 mm of the floor. The foot-skate filter, held
    to 2.5 mm and 0.5 mm/frame, uses :data:`FILTER_SETTINGS`.

    ``keep_style``: 1 measures the dynamic prior from the start's own distance to the local
    subspace (:func:`prior_dyn_offset`: the edit keeps the input's style), 0 from the subspace
    itself (the prior pulls the dynamics towards the database's: what a filter wants).
    """

    lambda_physical: float = 2.0
    lambda_prior: float = 2.0
    lambda_constraint: float = 1000.0
    lambda_smooth: float = 1.0
    sigma_physics: float = 0.002
    smooth_alpha: float = 5.0
    smooth_beta: float = 100.0
    smooth_scale: float = 0.01
    constraint_scale_m: float = 0.001
    floor_tolerance_m: float = 0.003
    slip_tolerance_m: float = 0.001
    planted_band_m: float = 0.008
    keep_style: float = 1.0
    root_scale_m: float = 0.01
    close_scale_rad: float = 0.1
    close_scale_m: float = 0.05
    keep_scale_rad: float = 0.005
    change_accel_scale: float = 3.0
    anchor: float = 1e-4
    trust_rad: float = 0.02
    trust_m: float = 0.01
    steps: int = eqx.field(static=True, default=5)
    outer_steps: int = eqx.field(static=True, default=10)
    rtol: float = eqx.field(static=True, default=1e-5)
    atol: float = eqx.field(static=True, default=1e-7)
    velocity: str = eqx.field(static=True, default="central")

    def solver_config(self) -> terms.SolverConfig:
        """The solver terms' config with these weights (the editor's physical, prior and
        smoothness terms are the solver's)."""
        return terms.SolverConfig(
            lambda_physical=self.lambda_physical, lambda_prior=self.lambda_prior, lambda_smooth=self.lambda_smooth,
            sigma_physics=self.sigma_physics, smooth_alpha=self.smooth_alpha, smooth_beta=self.smooth_beta,
            smooth_scale=self.smooth_scale,
        ).as_arrays()

    def as_arrays(self) -> "EditConfig":
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), self)


# ------------------------------------------------------------------------------------------------
# The residual of Eq. 23 (pure JAX, one window)
# ------------------------------------------------------------------------------------------------
class EditData(eqx.Module):
    """Per-window constants of the editing objective (frames first, padded to ``T``)."""

    model: BodyModel
    clip: terms.Clip
    cfg: terms.SolverConfig
    ecfg: EditConfig
    dt: Array
    valid: Array  # (T,) real frames
    interior: Array  # (T-2,) frames 1..T-2 with a physics residual (real, not an end)
    contact: Array  # (T, 2) contact schedule (float)
    standing: Array  # (T, 2, M) planted standing points (float)
    target_height: Array  # (T, 2, M) their height above the floor
    floor: Array  # ()
    surface_step: Array  # (3,) the support surface's motion per frame (a treadmill belt; 0 overground)
    q_ref: Array  # (T, nc) the input motion
    held: Array  # (T,) 1 where an earlier window owns the frame: its q is q_hold exactly (pinned_unknowns)
    q_hold: Array  # (T, nc) the earlier window's result at the held frames (q_ref elsewhere)
    close_weight: Array  # (T, nc) residual scale of q - q_ref (1 / units)
    root_weight: Array  # (T, nh) residual scale of the root's horizontal position
    root_cols: Array  # (nh,) int columns of the root's horizontal translations
    pin_body: Array  # (P,) int MuJoCo body ids
    pin_point: Array  # (P, 3)
    pin_target: Array  # (T, P, 3)
    pin_weight: Array  # (T, P)
    pca: pca_mod.PCAModel  # (T, ...) local models of the input frames
    gmm: gmm_mod.GMM
    prior_weight: Array  # (T,)
    kin: Array  # (T, n_kin) the input's standardised kinematic features (for the layout)
    joint_cols: Array  # (nj,) int coordinate indices of the prior's joints
    kin_rows: Array  # (3, nj) int rows of their q, qd, qdd in the kinematic features
    kin_mean: Array  # (3, nj)
    kin_std: Array  # (3, nj)
    kin_offset: Array  # (T, 3, nj) the input's own distance from its local subspace (kept: its style)
    dyn_offset: Array  # (T, Dd) the start's own prior_dyn residual (kept: its style; :func:`solve_window`)
    root_body: int = eqx.field(static=True)
    hip_bodies: tuple[int, int] = eqx.field(static=True)
    n_points: int = eqx.field(static=True)
    d: int = eqx.field(static=True)


def split_unknowns(y: Float[Array, "T n"], nc: int, m: int) -> tuple[Array, Array, Array]:
    """``(q (T, nc), v (T, 2, M, 4), u (T, d))`` of the raveled unknowns ``[q | v | u]``."""
    T = y.shape[0]
    return y[:, :nc], y[:, nc:nc + 8 * m].reshape(T, 2, m, 4), y[:, nc + 8 * m:]


def pinned_unknowns(y: Float[Array, "T n"], data: "EditData") -> Float[Array, "T n"]:
    """``y`` with the coordinates of the frames an earlier window owns (``data.held``) replaced
    by that window's result (``data.q_hold``): they are not free, so the windows meet without a
    seam (a held frame that drifted by a millimetre would put metres per second squared into
    the stitched motion's central differences). Their unknowns then reach no residual but the
    trust region's, which keeps them where they start. (``q_ref`` stays the input there: the
    change from the input is then continuous across the seam, which the smoothness of the
    change, :func:`change_smoothness_residual`, needs; with ``q_ref`` the earlier result, its
    jump from zero to the earlier window's change at the first free frame pulled that frame back
    towards the input: a one-frame 5 mm dip of a planted toe on Arnold walk3.)"""
    nc = data.model.nc
    q = jnp.where(data.held[:, None] > 0, data.q_hold, y[:, :nc])
    return jnp.concatenate([q, y[:, nc:]], axis=1)


def differences(q: Float[Array, "T nc"], dt, velocity: str = "backward", valid: Array | None = None) -> tuple[Array, Array]:
    """The paper's differences of ``q`` (:func:`ddid_jax.kinematics.finite_differences`, with its
    ``velocity`` scheme: ``"backward"``, the paper's, or ``"central"``) in JAX. With ``valid``
    (T,) (a window padded by repeating its last frame), the last real frame takes the clip's end
    convention, as if its padded neighbours were not there: the one-sided velocity and the
    previous frame's acceleration."""
    back = q[1:] - q[:-1]
    acc = (q[2:] - 2.0 * q[1:-1] + q[:-2]) / dt**2  # frames 1 .. T-2
    inner = 0.5 * (q[2:] - q[:-2]) if velocity == "central" else back[:-1]  # frames 1 .. T-2
    if valid is not None:
        end = (valid[2:] <= 0)[:, None]  # the frame's next one is padding
        inner = jnp.where(end, back[:-1], inner)
        acc = jnp.where(end, jnp.concatenate([acc[:1], acc[:-1]], 0), acc)
    qd = jnp.concatenate([back[:1], inner, back[-1:]], 0) / dt
    qdd = jnp.concatenate([acc[:1], acc, acc[-1:]], 0)
    return qd, qdd


class Linearization(NamedTuple):
    """The MJX quantities of a window's frames and their exact derivatives at the unknowns ``y``
    (frames first): the first-order model the inner Levenberg-Marquardt works on.

    ``gen`` (nc,) is ``M qdd + C + G``; ``gen_q``, ``gen_qd``, ``gen_qdd`` (nc, nc) are the
    derivatives (``jax.jacfwd`` through MJX) of ``M qdd + C + G - J(q)^T w0``, with ``w0`` the
    contact wrench of ``y`` (:func:`ddid_jax.solver.terms.point_wrench`): the wrench maps'
    change with the motion enters there, so the model's contact term is ``jac^T w`` with the maps
    ``jac`` (2, nc, 6) of ``y``'s motion held, first-order exact in the motion and the contact
    together, and no (T, 2, nc, 6, nc) derivative of the maps is formed. ``origin`` (2, 3) each
    foot body's origin, ``points`` (2, M, 3) the contact points, ``hip`` (2, 3) the hip centres,
    ``fwd`` (3,) the root body's forward axis, ``pins`` (P, 3) the pinned points; each ``*_q``
    is its derivative by ``q`` (a trailing ``nc`` axis) from the point Jacobians of MJX's
    kinematics (:func:`ddid_jax.dynamics.mjx_engine.point_jacobians`; no differentiation of the
    kinematics).
    """

    q: Array
    gen: Array
    gen_q: Array
    gen_qd: Array
    gen_qdd: Array
    origin: Array
    origin_q: Array
    jac: Array
    points: Array
    points_q: Array
    hip: Array
    hip_q: Array
    fwd: Array
    fwd_q: Array
    pins: Array
    pins_q: Array


def _positions(model: BodyModel, q, data: "EditData"):
    """Everything of one frame that depends on ``q`` alone (one kinematics pass): each foot's
    origin and wrench map, the contact points, the hip centres, the root's forward axis and the
    pinned points."""
    d = mjx_engine.position_stage(model.mjx_model, model.cmap.qpos(q))
    origin, jac = mjx_engine._foot_maps(model, q, d)
    points = jnp.stack([jnp.stack([d.xpos[b] + d.xmat[b] @ jnp.asarray(p) for b, p in foot.contact_points])
                        for foot in model.feet])
    pins = d.xpos[data.pin_body] + jnp.einsum("pij,pj->pi", d.xmat[data.pin_body], data.pin_point)
    return origin, jac, points, d.xpos[jnp.asarray(data.hip_bodies)], d.xmat[data.root_body][:, 0], pins, d


def _position_model(model: BodyModel, q, data: "EditData"):
    """:func:`_positions` of one frame with the derivative of each point (and of the forward
    axis) by ``q``: MJX's point Jacobians times the coordinate map's Jacobian."""
    origin, jac, points, hip, fwd, pins, d = _positions(model, q, data)
    jc = jax.jacfwd(model.cmap.qpos)(q)  # (nv, nc)
    m = model.mjx_model
    point_bodies = [b for foot in model.feet for b, _ in foot.contact_points]
    bodies = jnp.concatenate([jnp.asarray(point_bodies + [f.body_id for f in model.feet] + list(data.hip_bodies)
                                          + [data.root_body], int), jnp.asarray(data.pin_body, int)])
    world = jnp.concatenate([points.reshape(-1, 3), origin, hip, d.xpos[data.root_body][None], pins])
    jacp, jacr = mjx_engine.point_jacobians(m, d, world, bodies)  # (P, nv, 3)
    dp = jnp.einsum("pvx,vc->pxc", jacp, jc)
    n_pts = len(point_bodies)
    k = n_pts + 2 + 2
    dfwd = jnp.einsum("vx,vc->xc", jnp.cross(jacr[k], fwd), jc)
    return (origin, dp[n_pts:n_pts + 2], jac, points, dp[:n_pts].reshape(points.shape + (-1,)), hip,
            dp[n_pts + 2:k], fwd, dfwd, pins, dp[k + 1:])


@cached_jit
def linearize_window(y: Float[Array, "T n"], data: "EditData") -> Linearization:
    """:class:`Linearization` of the window's unknowns ``y`` (exact derivatives: ``jax.jacfwd``
    of the MJX inverse dynamics, vmapped over frames, and MJX's point Jacobians; velocities and
    accelerations the paper's differences)."""
    model = data.model
    y = pinned_unknowns(y, data)
    q, v, _ = split_unknowns(y, model.nc, data.n_points)
    qd, qdd = differences(q, data.dt, data.ecfg.velocity, data.valid)
    (origin, origin_q, jac, points, points_q, hip, hip_q, fwd, fwd_q, pins, pins_q) = jax.vmap(
        lambda a: _position_model(model, a, data))(q)
    w0 = jax.vmap(lambda vv, p, o, c: terms.point_wrench(vv, p, o, c, data.clip))(v, points, origin, data.contact)

    def net(a, b, c, w):
        qpos, qvel, qacc = model.cmap.lift(a, b, c)
        dd = mjx_engine.inverse_stage(model.mjx_model, qpos, qvel, qacc)
        gen = model.cmap.project(a, dd.qfrc_bias)
        _, maps = mjx_engine._foot_maps(model, a, dd)
        return gen - jnp.einsum("fcw,fw->c", maps, w), gen

    def one(a, b, c, w):
        (gq, gqd, gqdd), gen = jax.jacfwd(net, argnums=(0, 1, 2), has_aux=True)(a, b, c, w)
        return gen, gq, gqd, gqdd

    gen, gen_q, gen_qd, gen_qdd = jax.vmap(one)(q, qd, qdd, w0)
    return Linearization(q=q, gen=gen, gen_q=gen_q, gen_qd=gen_qd, gen_qdd=gen_qdd, origin=origin, origin_q=origin_q,
                         jac=jac, points=points, points_q=points_q, hip=hip, hip_q=hip_q, fwd=fwd, fwd_q=fwd_q,
                         pins=pins, pins_q=pins_q)


class _Dyn(NamedTuple):
    generalized: Array
    origin: Array
    jac: Array
    points: Array
    hip: Array
    fwd: Array
    pins: Array


def _dynamics_model(q, qd, qdd, lin: Linearization, dt, velocity: str = "backward", valid=None) -> _Dyn:
    """The first-order model of the MJX quantities about ``lin`` at the motion ``q`` (frames
    first); the wrench maps are held at ``lin.jac`` (their change is in ``lin.gen_q``)."""
    dq = q - lin.q
    qd0, qdd0 = differences(lin.q, dt, velocity, valid)
    mv = lambda m, x: jnp.einsum("t...c,tc->t...", m, x)  # noqa: E731
    return _Dyn(
        generalized=lin.gen + mv(lin.gen_q, dq) + mv(lin.gen_qd, qd - qd0) + mv(lin.gen_qdd, qdd - qdd0),
        origin=lin.origin + mv(lin.origin_q, dq), jac=lin.jac,
        points=lin.points + mv(lin.points_q, dq), hip=lin.hip + mv(lin.hip_q, dq), fwd=lin.fwd + mv(lin.fwd_q, dq),
        pins=lin.pins + mv(lin.pins_q, dq),
    )


def exact_dynamics(q, qd, qdd, data: "EditData") -> _Dyn:
    """The MJX quantities of the motion ``q`` themselves (what :func:`_dynamics_model` models)."""
    model = data.model
    gen = jax.vmap(lambda a, b, c: dynamics.generalized_force(model, a, b, c))(q, qd, qdd)
    origin, jac, points, hip, fwd, pins, _ = jax.vmap(lambda a: _positions(model, a, data))(q)
    return _Dyn(generalized=gen, origin=origin, jac=jac, points=points, hip=hip, fwd=fwd, pins=pins)


def edit_residuals(y: Float[Array, "T n"], data: EditData, lin: Linearization | None = None) -> dict[str, Array]:
    """Every term of Eq. 23 for a window's unknowns ``y`` (T, n), the MJX quantities from their
    first-order model ``lin`` (exact at ``y``'s motion when ``lin`` was taken there), or, with
    ``lin=None``, the exact objective (MJX evaluated at ``y``'s motion: what ``jax.grad`` of the
    editing objective differentiates). Each leaf has the frame axis first (a leaf of length
    ``T - w + 1`` couples ``w`` consecutive frames: what the banded solve needs)."""
    model, clip, cfg, ecfg = data.model, data.clip, data.cfg, data.ecfg
    nc = model.nc
    y = pinned_unknowns(y, data)
    q, v, u = split_unknowns(y, nc, data.n_points)
    qd, qdd = differences(q, data.dt, data.ecfg.velocity, data.valid)
    fd = exact_dynamics(q, qd, qdd, data) if lin is None else _dynamics_model(q, qd, qdd, lin, data.dt, data.ecfg.velocity, data.valid)
    psi = jnp.arctan2(-fd.fwd[:, 2], fd.fwd[:, 0])
    heading = jnp.stack([jnp.cos(psi), jnp.sin(psi)], -1)
    frames = terms.Frame(
        bias=fd.generalized, origin=fd.origin, jac=fd.jac, points=fd.points, contact=data.contact,
        heading=heading, hip=fd.hip, kin=data.kin, pca=data.pca, gmm=data.gmm, prior_weight=data.prior_weight,
    )
    inner = jax.tree_util.tree_map(lambda x: x[1:-1], frames)
    yk = terms.FrameUnknowns(v=v[1:-1], u=u[1:-1])
    w_int = data.interior[:, None]
    physical = jax.vmap(lambda a, f: terms.physical_residual(a, f, clip, cfg))(yk, inner) * w_int
    # the GMM of u is the prior_gmm term below (every frame); here the subspace distance alone
    prior_dyn = (jax.vmap(lambda a, f: terms.prior_subspace_residual(a, f, clip, cfg))(yk, inner)
                 - ecfg.keep_style * data.dyn_offset[1:-1]) * w_int
    prior_kin = joint_prior_residual(y, data)
    smooth_motion = change_smoothness_residual(y, data)
    # contact of every frame (smoothness) from the unknown motion's contact points
    contact_valid = data.contact * data.valid[:, None]
    _, force, cop3, tz = jax.vmap(lambda vv, p, c: terms.point_contact(vv, p, c, clip))(v, fd.points, contact_valid)
    chi = wrench_to_chi(FootWrench(force, cop3, tz))
    smooth = terms.smooth_residual(chi, contact_valid, clip, cfg) * (data.valid[2:] * data.valid[1:-1] * data.valid[:-2])[:, None]
    # constraints
    c_scale = jnp.sqrt(2.0 * ecfg.lambda_constraint)
    pts = fd.points  # (T, 2, M, 3)
    floor_axes = jnp.asarray([0, 2])
    both = data.standing[1:] * data.standing[:-1]  # (T-1, 2, M)
    step = pts[1:][..., floor_axes] - pts[:-1][..., floor_axes] - data.surface_step[floor_axes]
    slip = dead_zone(step, ecfg.slip_tolerance_m) * both[..., None] / ecfg.constraint_scale_m
    height = pts[..., UP] - data.floor
    on_floor = dead_zone(height - data.target_height, ecfg.floor_tolerance_m) * data.standing / ecfg.constraint_scale_m
    below = jnp.minimum(height, 0.0) * data.valid[:, None, None] / ecfg.constraint_scale_m
    root = (q[:, data.root_cols] - data.q_ref[:, data.root_cols]) * data.root_weight / ecfg.root_scale_m
    pins = (fd.pins - data.pin_target) * data.pin_weight[..., None] / ecfg.constraint_scale_m
    close = (q - data.q_ref) * data.close_weight
    gmm_w = jnp.sqrt(cfg.lambda_prior) * jnp.sqrt(data.prior_weight) * data.valid
    return {
        "physical": physical,
        "prior_gmm": jax.vmap(gmm_mod.majorizer_residual)(data.gmm, u) * gmm_w[:, None],
        "prior_dyn": prior_dyn,
        "prior_kin": prior_kin,
        "smooth": smooth,
        "slip": c_scale * slip.reshape(slip.shape[0], -1),
        "floor": c_scale * jnp.concatenate([on_floor.reshape(on_floor.shape[0], -1), below.reshape(below.shape[0], -1)], 1),
        "root": c_scale * root,
        "pins": c_scale * pins.reshape(pins.shape[0], -1),
        "close": close,
        "smooth_motion": smooth_motion,
    }


def dead_zone(e: Array, tol) -> Array:
    """``e - tol tanh(e / tol)``: a smooth dead zone. Within ``tol`` of 0 it is about
    ``e^3 / (3 tol^2)`` (next to free), beyond it ``e - tol sign(e)`` (the excess, at full
    weight); ``tol = 0`` gives ``e``."""
    t = jnp.maximum(tol, 1e-12)
    return e - tol * jnp.tanh(e / t)


def joint_prior_residual(y: Float[Array, "T n"], data: EditData) -> Float[Array, "T-2 r"]:
    """The ``prior_kin`` term of :func:`edit_residuals`: the joints' kinematic features ``(q, qd,
    qdd)`` of the unknown motion against the local subspace at the coefficients ``u``, less the
    input's own distance (``EditData.kin_offset``), at the interior frames. Linear in ``y`` with
    coefficients fixed for the whole edit (the input frames' local models), so its banded
    ``J^T J`` is formed once per window (:func:`fixed_blocks`)."""
    q, _, u = split_unknowns(pinned_unknowns(y, data), data.model.nc, data.n_points)
    qd, qdd = differences(q, data.dt, data.ecfg.velocity, data.valid)
    pca = jax.tree_util.tree_map(lambda x: x[1:-1], data.pca)
    kin_joint = jnp.stack([q[1:-1], qd[1:-1], qdd[1:-1]], 1)[:, :, data.joint_cols]  # (T-2, 3, nj)
    z_kin = (kin_joint - data.kin_mean) / data.kin_std
    recon = jax.vmap(pca_mod.reconstruct)(pca, u[1:-1])  # (T-2, D)
    scale = jnp.sqrt(data.cfg.lambda_prior) * jnp.sqrt(data.prior_weight[1:-1]) / jnp.sqrt(pca.residual_variance)
    off_subspace = z_kin - recon[:, data.kin_rows] - data.kin_offset[1:-1]
    return off_subspace.reshape(z_kin.shape[0], -1) * (scale * data.interior)[:, None]


def change_smoothness_residual(y: Float[Array, "T n"], data: EditData) -> Float[Array, "T-2 nc"]:
    """The ``smooth_motion`` term of :func:`edit_residuals`: the change of every coordinate's
    acceleration from the input (the second differences of ``q - q_ref`` over ``dt^2``), in
    ``EditConfig.change_accel_scale``, at the interior frames.

    Why: accelerations are central differences of the unknown ``q``, so a change that alternates
    from frame to frame (0.1 mm, say) moves them by metres per second squared for almost no
    closeness cost, and without this term the optimiser meets the physics that way: on the
    Gait2354 walk with a 10 kg shoe the edited motion's RMS jerk was 120 times the input's, and
    OpenSim's inverse dynamics (which differentiates a quintic spline of the motion, not the
    paper's differences) then disagreed with the edit's own torques by 28 % of a coordinate's
    peak at heel strike. The scale, measured on that edit (``ddid edit --opensim``, then
    ``../shared/tools/osim_check.py``, for each ``change_accel_scale``): 10 rad/s^2 left 5x the
    input's jerk (OpenSim's worst torque difference 12.9 %), 3 (the default) 1.9x (8.2 %), 1
    1.1x (7.1 %) and 0.3 0.9x (7.5 %, with the planted feet floating 3.6 mm and the root
    residual up from 0.22 to 0.46 % BW): what remains at the smooth end is the two
    differentiation schemes themselves (5.2 % on the unedited input with its data-driven
    contact). Linear in ``y`` with constant coefficients (a :data:`FIXED_TERMS` member)."""
    q = pinned_unknowns(y, data)[:, :data.model.nc]
    change = q - data.q_ref
    acc = (change[2:] - 2.0 * change[1:-1] + change[:-2]) / data.dt**2
    w = jnp.sqrt(2.0 * data.ecfg.lambda_smooth) / data.ecfg.change_accel_scale * data.interior
    return acc * w[:, None]


FIXED_TERMS = ("prior_kin", "smooth_motion")
"""The terms of :func:`edit_residuals` whose Jacobian is constant for the whole edit."""


@cached_jit
def fixed_blocks(y: Float[Array, "T n"], data: EditData) -> Float[Array, "T 3 n n"]:
    """The banded ``J^T J`` (:func:`ddid_jax.solver.banded.normal_blocks`) of the
    :data:`FIXED_TERMS`, which every inner solve of the window adds instead of probing them."""
    f = lambda x: (joint_prior_residual(x, data), change_smoothness_residual(x, data))  # noqa: E731
    _, lin_fn = jax.linearize(f, y)
    op = lx.FunctionLinearOperator(lin_fn, jax.ShapeDtypeStruct(y.shape, y.dtype))
    return normal_blocks(op, f(y), y.shape[0], 2)[0]


class _Args(eqx.Module):
    data: EditData
    lin: Linearization
    y0: Array
    prox: Array  # (n,) residual scale of y - y0 (the trust region about the linearization)


def _objective(y, args: _Args):
    r = edit_residuals(y, args.data, args.lin)
    r["anchor"] = args.data.ecfg.anchor * (y - args.y0) + (y - args.y0) * args.prox
    return r


def energies(y: Float[Array, "T n"], data: EditData, lin: Linearization | None = None) -> dict[str, Array]:
    """``0.5 |r|^2`` of each term of :func:`edit_residuals`."""
    return {k: 0.5 * jnp.sum(r**2) for k, r in edit_residuals(y, data, lin).items()}


@cached_jit
def _energies(y: Float[Array, "T n"], data: EditData, lin: Linearization) -> dict[str, Array]:
    return energies(y, data, lin)


@cached_jit
def inner_solve(y0: Float[Array, "T n"], data: EditData, lin: Linearization, prox: Array, fixed: Array):
    """One inner solve: optimistix Levenberg-Marquardt on the first-order model ``lin`` from
    ``y0``, held near it by the trust-region term ``prox`` (per unknown), whose damped
    Gauss-Newton steps are the block-banded Cholesky of
    :class:`~ddid_jax.solver.banded.BandedLeastSquares` (bandwidth 2: the difference stencil;
    the trust-region rows and optimistix's damping are diagonal, and ``fixed`` are the
    :data:`FIXED_TERMS`' blocks, :func:`fixed_blocks`).
    Returns the unknowns (``y0`` if not finite), the result code, the steps and the model's
    energies at the new unknowns."""
    T = y0.shape[0]
    ecfg = data.ecfg
    args = _Args(data=data, lin=lin, y0=y0, prox=prox)
    keys = sorted(jax.eval_shape(_objective, y0, args))  # the order of the residual's leaves
    solver = BandedLeastSquares(n_frames=T, bandwidth=2, diagonal_leaves=(keys.index("anchor"), -1),
                                fixed_leaves=tuple(keys.index(k) for k in FIXED_TERMS), fixed_blocks=fixed)
    lm = optx.LevenbergMarquardt(rtol=ecfg.rtol, atol=ecfg.atol, linear_solver=solver)
    sol = optx.least_squares(_objective, lm, y0, args=args, max_steps=ecfg.steps, throw=False)
    finite = jnp.all(jnp.isfinite(sol.value))
    y = jnp.where(finite, sol.value, y0)
    code = jnp.where(finite, result_code(sol.result), 2)
    return y, code, sol.stats["num_steps"], energies(y, data, lin)


class WindowOutput(NamedTuple):
    """A window's solution (frames first)."""

    q: Array  # (T, nc)
    point_forces: Array  # (T, 2, M, 3)
    chi: Array  # (T, 2, 6)
    generalized: Array  # (T, nc): M qdd + C + G - contact (actuated rows: torques; root rows: residual)
    energy: dict  # term -> () energy 0.5 |r|^2


def window_quantities(y: Float[Array, "T n"], data: EditData, lin: Linearization | None = None) -> tuple[Array, Array, Array, Array]:
    """``(q (T, nc), point forces (T, 2, M, 3), chi (T, 2, 6), generalized forces (T, nc))`` of a
    window's unknowns: the MJX quantities from the first-order model ``lin`` (exact at its own
    point) or, with ``lin=None``, MJX evaluated at ``y``'s motion (differentiable)."""
    model, clip = data.model, data.clip
    y = pinned_unknowns(y, data)
    q, v, u = split_unknowns(y, model.nc, data.n_points)
    qd, qdd = differences(q, data.dt, data.ecfg.velocity, data.valid)
    fd = exact_dynamics(q, qd, qdd, data) if lin is None else _dynamics_model(q, qd, qdd, lin, data.dt, data.ecfg.velocity, data.valid)
    frames = terms.Frame(
        bias=fd.generalized, origin=fd.origin, jac=fd.jac, points=fd.points, contact=data.contact * data.valid[:, None],
        heading=jnp.zeros((q.shape[0], 2)), hip=fd.hip, kin=data.kin, pca=data.pca, gmm=data.gmm,
    )
    ys = terms.FrameUnknowns(v=v, u=u)
    f_pts, force, cop3, tz = jax.vmap(lambda a, f: terms.contact_state(a, f, clip))(ys, frames)
    gen = jax.vmap(lambda a, f: terms.contact_generalized_force(a, f, clip))(ys, frames)
    return q, f_pts, wrench_to_chi(FootWrench(force, cop3, tz)), gen


@cached_jit
def window_outputs(y: Float[Array, "T n"], data: EditData, lin: Linearization) -> WindowOutput:
    """``q``, point forces, ``chi``, generalized forces and the energies of a window's unknowns
    (``lin`` taken at ``y``'s motion: then every number is the exact dynamics')."""
    q, f_pts, chi, gen = window_quantities(y, data, lin)
    return WindowOutput(q=q, point_forces=f_pts, chi=chi, generalized=gen, energy=energies(y, data, lin))


def solve_window(y0: np.ndarray, data: EditData, *, outer: int, prox_scale: np.ndarray,
                 say: Callable[[str], None] = lambda s: None) -> tuple[np.ndarray, WindowOutput, dict[str, Any]]:
    """Eq. 23 on one window by a trust-region sequence of inner solves.

    Each outer iteration linearizes the MJX dynamics at the current motion
    (:func:`linearize_window`: exact Jacobians by ``jax.jacfwd``), solves the objective with that
    first-order model by :func:`inner_solve` within a trust region (``prox``: ``y - y_current``
    over ``prox_scale``, scaled by a factor that halves after a successful step and grows four
    times after a rejected one), and accepts the new motion when the *exact* objective (the
    model re-taken at the new motion, where it is exact) went down. At a fixed point the
    linearization is taken at the solution, so the stationarity is that of the exact objective.
    Returns the unknowns, the outputs at them and the iteration log.
    """
    y = jnp.asarray(y0)
    fixed = fixed_blocks(y, data)
    lin = linearize_window(y, data)
    if float(data.ecfg.keep_style) != 0.0:  # the filter (keep_style 0) needs no offset
        data = eqx.tree_at(lambda d: d.dyn_offset, data, prior_dyn_offset(y, data, lin))
    e = {k: float(v) for k, v in _energies(y, data, lin).items()}
    start = dict(e)
    factor = 1.0
    log = []
    steps_total = 0
    code = 0
    for it in range(outer):
        prox = jnp.asarray(np.sqrt(factor) / prox_scale)
        y_new, code, steps, _ = inner_solve(y, data, lin, prox, fixed)
        steps_total += int(steps)
        lin_new = linearize_window(y_new, data)
        e_new = {k: float(v) for k, v in _energies(y_new, data, lin_new).items()}
        total, total_new = sum(e.values()), sum(e_new.values())
        accepted = bool(np.isfinite(total_new) and total_new < total)
        log.append({"iteration": it, "energy": total_new, "accepted": accepted, "inner_steps": int(steps),
                    "inner_result": result_name(int(code)), "trust_factor": factor})
        say(f"outer iteration {it + 1}/{outer}: energy {total:.4g} -> {total_new:.4g} ({'accepted' if accepted else 'rejected'})")
        if accepted:
            change = (total - total_new) / max(total, 1e-12)
            y, lin, e = y_new, lin_new, e_new
            factor = max(factor / 2.0, 1e-3)
            if change < 1e-4:
                break
        else:
            factor *= 4.0
    out = jax.tree_util.tree_map(np.asarray, window_outputs(y, data, lin))
    stats = {"result": result_name(int(code)), "steps": steps_total, "outer": log,
             "energy": {k: float(v) for k, v in out.energy.items()}, "energy_start": start}
    return np.asarray(pinned_unknowns(y, data)), out, stats, data


@cached_jit
def prior_dyn_offset(y: Float[Array, "T n"], data: EditData, lin: Linearization) -> Float[Array, "T Dd"]:
    """(T, Dd) the ``prior_dyn`` residual of the window's start ``y`` (``lin`` taken there: exact),
    before any offset, at the interior frames (0 at the ends): :func:`solve_window` stores it as
    ``EditData.dyn_offset``, so the term measures the change of the dynamic features' distance
    from the local subspace, not the distance itself (as ``kin_offset`` does for the joints).

    Why: the prior is learned from other subjects, and at the start (the input's own data-driven
    solution) the distance is that subject's style, not something the edit should remove. Without
    the offset, an edit that changes no physics (mu 0.8, the acquisition's) moved the Gait2354
    walk's joints by 1.24 deg RMS even with no planted-feet constraints at all, pulling its
    torques towards the other subjects' (``ddid edit`` on dev.h5)."""
    zero = eqx.tree_at(lambda d: d.dyn_offset, data, jnp.zeros_like(data.dyn_offset))
    r = edit_residuals(y, zero, lin)["prior_dyn"]
    return jnp.pad(r, ((1, 1), (0, 0)))


class WindowProblem(NamedTuple):
    """One window of an edit as the solver saw it: its objective's constants ``data``, the
    unknowns ``y`` (T, n) it ended at (padded frames included) and ``frames`` (the clip's frame
    indices of its first ``len(frames)`` rows)."""

    data: EditData
    y: np.ndarray
    frames: np.ndarray


# ------------------------------------------------------------------------------------------------
# The editor on a clip (host side)
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class EditResult:
    """An edited motion with its contact and torques, under the edited physics.

    ``q`` (T, nc) the edited motion on ``model.coordinate_names``; ``chi`` (T, 2, 6) per foot
    (fx, fy, fz, cop_x, cop_z, tau_y); ``point_forces`` (T, 2, M, 3) N at each foot's contact
    points; ``tau`` (T, na) joint torques (``model.actuated_index``); ``root_residual`` (T, nr);
    ``model`` the edited model (gravity and masses); ``edit`` and ``constraints`` as used;
    ``input_q`` the motion before the edit and ``input_chi`` / ``input_point_forces`` its
    data-driven solution under the edited physics (the start); ``stats`` per window (result,
    steps, energies per term); ``seconds`` per step; ``velocity`` the difference scheme of the
    velocities the physics was solved with (:class:`EditConfig`).
    """

    time: np.ndarray
    q: np.ndarray
    chi: np.ndarray
    point_forces: np.ndarray
    tau: np.ndarray
    root_residual: np.ndarray
    contact: np.ndarray
    planted: np.ndarray
    floor_height: float
    surface_velocity: np.ndarray
    model: BodyModel
    edit: Edit
    constraints: Constraints
    input_q: np.ndarray
    input_chi: np.ndarray
    input_point_forces: np.ndarray
    input_tau: np.ndarray
    stats: tuple[dict[str, Any], ...]
    seconds: dict[str, float]
    problems: tuple["WindowProblem", ...] = ()
    velocity: str = "central"

    @property
    def result(self) -> str:
        """The worst optimiser result over the windows (``"successful"`` when all are)."""
        return next((s["result"] for s in self.stats if s["result"] != "successful"), "successful")

    def cop_height(self) -> np.ndarray:
        return np.full(2, self.floor_height)


def standing_points(points: Float[np.ndarray, "T 2 M 3"], planted: Bool[np.ndarray, "T 2"], floor: float,
                    band_m: float = STANDING_BAND_M) -> tuple[np.ndarray, np.ndarray]:
    """``(standing (T, 2, M) bool, target height (T, 2, M))`` of planted feet from the input's
    contact points: a planted foot's points within ``band_m`` of its lowest point are standing,
    and keep their height above that lowest point (which goes on the floor at ``floor``)."""
    h = points[..., UP] - floor
    rel = h - h.min(axis=-1, keepdims=True)
    standing = planted[..., None] & (rel <= band_m)
    return standing, np.where(standing, rel, 0.0)


PLANTED_BAND_M = 0.015
"""A foot in contact counts as planted (its standing points held still and on the floor) in the
frames where its lowest contact point is within this height of the floor in the input: the
contact labels of measured motion begin before touch-down and end after lift-off by a frame or
two, and holding a foot that is still 2-3 cm up on the floor would bend the leg to put it
there."""


FILTER_SETTINGS: dict[str, float] = {"floor_tolerance_m": 0.0, "slip_tolerance_m": 0.0,
                                        "planted_band_m": PLANTED_BAND_M, "keep_style": 0.0}
"""The :class:`EditConfig` settings of the foot-skate filter (``ddid filter``,
:func:`ddid_jax.edit.run.filter_trial`): the filter's job is the feet, held to 0.5 mm/frame of
slip and 2.5 mm of float, so its planted feet get no tolerance, the wide band (a corrupted foot a
centimetre up is still planted, and put back), and the prior's full pull (``keep_style`` 0: the
noise is not a style to keep). Measured (``python experiments/filtering.py --db dev.h5``,
2026-12-18): with the editor's tolerances and ``keep_style`` 1 the joint error to the clean motion
fell (Gait2354 2.21 -> 1.58 deg, Rajagopal 3.40 -> 2.85, still above the noisy inputs' 1.17 and
1.09) but Arnold walk3's worst root residual rose from 1.01 to 4.16 % BW, past the 3 % bar."""


def planted_frames(points: Float[np.ndarray, "T 2 M 3"], contact: Bool[np.ndarray, "T 2"], floor: float,
                   band_m: float = PLANTED_BAND_M) -> np.ndarray:
    """``contact`` where the input's lowest contact point of the foot is within ``band_m`` of the
    floor (the default ``planted`` of :func:`edit_motion`)."""
    low = points[..., UP].min(axis=-1) - floor  # (T, 2)
    return np.asarray(contact, bool) & (low <= band_m)


def _check_inputs(model: BodyModel, time, q, contact, planted) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    from ddid_jax.kinematics import check_uniform

    q = np.asarray(q, float)
    if q.ndim != 2 or q.shape[1] != model.nc:
        raise InputError(f"q must be (T, {model.nc}) for model {model.name!r}, got {q.shape}")
    if q.shape[0] < 5:
        raise InputError(f"editing needs at least 5 frames, got {q.shape[0]}")
    if not np.isfinite(q).all():
        raise InputError("the motion to edit has non-finite coordinates")
    time = np.asarray(time, float)
    if time.shape != (q.shape[0],):
        raise InputError(f"time must have {q.shape[0]} samples, got {time.shape}")
    dt = check_uniform(time)
    contact = np.asarray(contact)
    if contact.shape != (q.shape[0], 2) or contact.dtype != bool:
        raise InputError(f"the contact schedule must be a ({q.shape[0]}, 2) bool array, got {contact.dtype} {contact.shape}")
    if planted is None:
        return time, q, contact, None, float(dt)
    planted = np.asarray(planted)
    if planted.shape != contact.shape or planted.dtype != bool:
        raise InputError(f"planted must be a ({q.shape[0]}, 2) bool array, got {planted.dtype} {planted.shape}")
    return time, q, contact, planted, float(dt)


def check_support(model: BodyModel, q, qd, qdd, contact, floor: float, threshold_bw: float = 0.3) -> None:
    """Raises an :class:`InputError` when a frame without any foot in contact is not ballistic:
    its motion needs more than ``threshold_bw`` body weights of external force (the root rows of
    the host inverse dynamics with no contact), so no contact schedule-respecting edit exists."""
    from ddid_jax.dynamics import host
    from ddid_jax.evaluation.metrics import root_force_rows

    none = ~contact.any(axis=1)
    none[[0, -1]] = False
    if not none.any():
        return
    idx = np.flatnonzero(none)
    z = np.zeros((idx.size, 2, 3))
    gen = host.generalized_forces(model, q[idx], qd[idx], qdd[idx], z, z + floor, np.zeros((idx.size, 2)))
    rows = [model.root_index[i] for i in root_force_rows(model)]
    need = np.linalg.norm(gen[:, rows], axis=1) / model.body_weight
    bad = idx[need > threshold_bw]
    if bad.size:
        raise InputError(
            f"the contact schedule has no support at {bad.size} frame(s) that are not ballistic "
            f"(first {bad[:5].tolist()}: the motion there needs {need[need > threshold_bw].max():.2f} body weights of "
            "external force); label the supporting foot in contact"
        )


CHANGE_FADE_FRAMES = 20
"""Frames over which a window's last change of the joints fades into the input where the next
window starts (:func:`edit_motion`)."""


def edit_motion(
    model: BodyModel,
    time: Float[np.ndarray, " T"],
    q: Float[np.ndarray, "T nc"],
    contact: Bool[np.ndarray, "T 2"],
    prior: PriorData,
    edit: Edit = Edit(),
    *,
    constraints: Constraints | None = None,
    config: EditConfig = EditConfig(),
    planted: Bool[np.ndarray, "T 2"] | None = None,
    floor_height: float = 0.0,
    surface_velocity: Float[np.ndarray, " 3"] | None = None,
    height_m: float | None = None,
    prior_config: PriorConfig = PriorConfig(),
    on_stage: Callable[[str], None] | None = None,
    keep_problems: bool = False,
) -> EditResult:
    """The motion closest to ``q`` that is physically valid under ``edit`` (Eq. 23).

    Args:
        model: the body (unedited); ``edit`` is applied to it (:meth:`Edit.apply`).
        time: (T,) s, uniform.
        q: (T, nc) the input motion on ``model.coordinate_names``.
        contact: (T, 2) bool contact schedule (feet right, left): kept by the edit.
        prior: the database the prior learns from (``Prior.data(model)``).
        edit: friction, gravity, added masses.
        constraints: default :func:`default_constraints` of the edit's kind.
        config: weights and iterations.
        planted: (T, 2) feet whose standing points must not slide and rest on the floor
            (default :func:`planted_frames`: ``contact`` where the input's foot is within
            ``config.planted_band_m`` of the floor).
        floor_height: the floor's height (m).
        surface_velocity: (3,) m/s of the support surface: a treadmill belt's
            (:func:`ddid_jax.contact.support_surface_velocity`), default 0 (overground). Planted
            points move with it; the physics are those of overground walking in its frame.
        height_m: standing height for the prior's scales (None: from the model).
        on_stage: called with a short text as each step starts (progress).
        keep_problems: keep each window's :class:`WindowProblem` in the result (for
            :mod:`ddid_jax.edit.sensitivity`; off by default: the windows' constants are large).

    Raises:
        InputError: a malformed input or edit, or a contact schedule with no support in a frame
            that is not ballistic.
    """
    from ddid_jax.dynamics import host
    from ddid_jax.kinematics import check_velocity_scheme, finite_differences
    from ddid_jax.solver.terms import SolverConfig

    require_x64("edit_motion")
    say = on_stage or (lambda s: None)
    timings: dict[str, float] = {}
    t0 = time_mod.perf_counter()
    time, q, contact, planted, dt = _check_inputs(model, time, q, contact, planted)
    edit.check(model)
    floor = _number(floor_height, "floor_height")
    belt = checked_surface_velocity(surface_velocity, model)
    constraints = default_constraints(edit, model) if constraints is None else constraints
    constraints.check(model, q.shape[0])
    edited = edit.apply(model)
    fps = 1.0 / dt
    check_velocity_scheme(config.velocity)
    qd, qdd = finite_differences(q, dt, velocity=config.velocity)
    check_support(edited, q, qd, qdd, contact, floor)
    n = q.shape[0]

    # -- the start: the input motion's data-driven solution under the edited physics
    say("prior and start (data-driven solution of the input under the edit)")
    cp = clip_priors(edited, q, qd, qdd, fps, contact, prior, height_m=height_m, prior_config=prior_config)
    start = solve_clip(edited, q, qd, qdd, fps, contact, np.full(2, floor), prior, height_m=height_m,
                       config=SolverConfig(mu=float(edit.mu)), prior_config=prior_config, priors=cp, bands=False)
    timings["start_s"] = time_mod.perf_counter() - t0

    # -- per-frame constants
    t1 = time_mod.perf_counter()
    scales = cp.scales
    layout = prior.layout
    nj = len(layout.joints)
    joint_cols = np.asarray([model.coordinate_names.index(j) for j in layout.joints], int)
    base = ft.N_ROOT + nj
    kin_rows = np.stack([o * base + ft.N_ROOT + np.arange(nj) for o in range(3)])
    pts_in = host.foot_frames(edited, q, qd, qdd).points
    if planted is None:
        planted = planted_frames(pts_in, contact, floor, band_m=float(config.planted_band_m))
    standing, target_h = standing_points(pts_in, planted, floor)
    if not constraints.planted:
        standing = np.zeros_like(standing)
    kinds = np.asarray(model.coordinate_kinds)
    root_t = [i for i in model.root_index if kinds[i] == "translational"]
    root_cols = np.asarray([c for k, c in enumerate(root_t) if k != model.up_axis] if len(root_t) == 3 else [], int)
    close_scale = np.where(kinds == "translational", config.close_scale_m, config.close_scale_rad)
    close_w = np.broadcast_to(np.sqrt(2.0 * float(constraints.closeness)) / close_scale, (n, model.nc)).copy()
    if constraints.root_path != "path":
        close_w[:, root_cols] = 0.0
    keep = np.sqrt(2.0 * config.lambda_constraint) / config.keep_scale_rad
    for c in constraints.keep_joints:
        close_w[:, model.coordinate_names.index(c)] = keep
    for f in constraints.keep_frames:
        close_w[f] = keep
    if constraints.keep_ends:
        close_w[:constraints.keep_ends] = keep
        close_w[n - constraints.keep_ends:] = keep
    root_w = np.zeros((n, root_cols.size))
    if constraints.root_path == "path":
        root_w[:] = 1.0
    elif constraints.root_path == "ends":
        root_w[[0, -1]] = 1.0
    elif constraints.root_path == "start":
        root_w[0] = 1.0
    pin_body = np.asarray([edited.body_id(p.body) for p in constraints.pins], int)
    pin_point = np.asarray([p.point for p in constraints.pins], float).reshape(-1, 3)
    pin_target = np.zeros((n, len(constraints.pins), 3))
    pin_weight = np.zeros((n, len(constraints.pins)))
    if constraints.pins:
        xpos, xmat = _body_frames(edited, q)
        for k, p in enumerate(constraints.pins):
            fr = np.asarray(p.frames, int)
            pin_weight[fr, k] = 1.0
            pin_target[:, k] = (xpos[:, pin_body[k]] + np.einsum("tij,j->ti", xmat[:, pin_body[k]], pin_point[k])
                                if p.target is None else np.asarray(p.target, float))
    m_pts = pts_in.shape[2]
    act_names = [model.coordinate_names[i] for i in model.actuated_index]
    n_kin = layout.n_kin
    clip = terms.Clip(
        row_scale=jnp.asarray(row_scales(edited, scales)),
        actuated=jnp.asarray(model.actuated_index, dtype=int),
        unactuated=jnp.asarray(model.root_index, dtype=int),
        tau_features=jnp.asarray([act_names.index(j) for j in layout.joints], dtype=int),
        cop_height=jnp.full(2, floor),
        scales=ft.BodyScales(*[jnp.asarray(float(x)) for x in scales]),
        basis=friction_basis(float(edit.mu)),
        dyn_mean=jnp.asarray(prior.mean[n_kin:]),
        dyn_std=jnp.asarray(prior.std[n_kin:]),
        weight_scale=jnp.asarray(scales.gravity * scales.mass / (4.0 * m_pts)),
    )
    cfg = config.solver_config()
    ecfg = config.as_arrays()
    d = cp.priors.pca.mask.shape[1]
    y_start = np.concatenate([q, start.unknowns_v.reshape(n, -1), start.unknowns_u], 1)
    prox_scale = np.concatenate([np.where(kinds == "translational", config.trust_m, config.trust_rad),
                                 np.full(y_start.shape[1] - model.nc, np.inf)])
    per_frame = dict(
        contact=contact.astype(float), standing=standing.astype(float), target_height=target_h, q_ref=q.copy(),
        close_weight=close_w, root_weight=root_w, pin_target=pin_target, pin_weight=pin_weight,
        pca=cp.priors.pca, gmm=cp.priors.gmm, kin=cp.kin_std,
        # the input's own joint features (clip_priors standardised them) less their reconstruction
        kin_offset=cp.kin_std[:, kin_rows] - np.asarray(
            jax.vmap(pca_mod.reconstruct)(cp.priors.pca, jnp.asarray(start.unknowns_u)))[:, kin_rows],
        dyn_offset=np.zeros((n, len(prior.mean) - n_kin)),
    )
    timings["setup_s"] = time_mod.perf_counter() - t1

    # -- the windows, in order; each holds the frames the previous windows own
    t2 = time_mod.perf_counter()
    starts = window_starts(n)
    lengths = [min(n, WINDOW_FRAMES)] * len(starts)
    owner, local = window_owners(lengths, starts, n)
    block = int(np.ceil(min(n, WINDOW_FRAMES) / FRAME_BUCKET) * FRAME_BUCKET)
    y_cur = y_start.copy()
    done = np.zeros(n, bool)
    stats = []
    problems = []
    q_out, chi_out, pf_out, gen_out = (np.zeros((n,) + s) for s in ((model.nc,), (2, 6), (2, m_pts, 3), (model.nc,)))
    for k, (s0, m) in enumerate(zip(starts, lengths)):
        say(f"editing window {k + 1}/{len(starts)} (frames {s0}-{s0 + m - 1})")
        sl = slice(s0, s0 + m)
        fields = {key: jax.tree_util.tree_map(lambda x: np.asarray(x)[sl], val) for key, val in per_frame.items()}
        held = done[sl]
        fields["held"] = held.astype(float)
        # frames an earlier window owns: held at its result (exactly: pinned_unknowns)
        fields["q_hold"] = np.where(held[:, None], y_cur[sl, :model.nc], fields["q_ref"])
        weight = cp.frame_weight[sl] * reach_weights(cp.distance[sl])[1]
        valid = np.arange(block) < m
        interior = valid[1:-1] & (np.arange(1, block - 1) < m - 1)
        padded = {key: jax.tree_util.tree_map(lambda x: jnp.asarray(pad_frames(np.asarray(x), block)), val) for key, val in fields.items()}
        for key in ("contact", "standing", "pin_weight", "root_weight", "held"):
            padded[key] = padded[key] * jnp.asarray(valid, float).reshape((-1,) + (1,) * (padded[key].ndim - 1))
        data = EditData(
            model=edited, clip=clip, cfg=cfg, ecfg=ecfg, dt=jnp.asarray(dt), valid=jnp.asarray(valid, float),
            interior=jnp.asarray(interior, float), floor=jnp.asarray(floor), surface_step=jnp.asarray(belt * dt),
            root_cols=jnp.asarray(root_cols, int), pin_body=jnp.asarray(pin_body, int), pin_point=jnp.asarray(pin_point),
            prior_weight=jnp.asarray(pad_frames(weight, block)),
            joint_cols=jnp.asarray(joint_cols), kin_rows=jnp.asarray(kin_rows),
            kin_mean=jnp.asarray(prior.mean[kin_rows]), kin_std=jnp.asarray(prior.std[kin_rows]),
            root_body=int(_root_body(edited)), hip_bodies=tuple(int(b) for b in _hip_bodies(edited)),
            n_points=int(m_pts), d=int(d), **padded,
        )
        y_win, out, st, data = solve_window(pad_frames(y_cur[sl], block), data, outer=config.outer_steps,
                                      prox_scale=prox_scale, say=lambda t: say(f"window {k + 1}/{len(starts)}: {t}"))
        if keep_problems:
            problems.append(WindowProblem(data=data, y=y_win, frames=np.arange(s0, s0 + m)))
        y_cur[sl] = y_win[:m]
        if s0 + m < n:
            # the frames no window has reached yet start with the root's horizontal position
            # moved by its change at this window's last frame: starting them from the input put
            # a jump of the edit's whole change of path into the next window's start (Arnold
            # walk3 under moon gravity: the root had moved by decimetres, the next window started
            # at an energy of 1e13 and ended with a 47 % BW root residual). The other
            # coordinates' change depends on the gait's phase: it fades out over
            # CHANGE_FADE_FRAMES frames.
            rest = np.arange(s0 + m, n)
            change = y_cur[s0 + m - 1, :model.nc] - q[s0 + m - 1]
            fade = np.clip(1.0 - (rest - (s0 + m - 1)) / CHANGE_FADE_FRAMES, 0.0, 1.0)[:, None] * np.ones(model.nc)
            fade[:, root_cols] = 1.0
            y_cur[rest, :model.nc] = q[rest] + fade * change
        # a frame's contact and forces come from the last window in which it is interior: its
        # physics there is solved with its neighbours' final coordinates (the window's own or
        # held), while a window's last owned frames had their next neighbour moved by the next
        # window (Arnold walk3 under mu 0.8: 26.7 % BW root residual at such a seam frame)
        local_idx = np.arange(m)
        write = ((local_idx >= 1) & (local_idx <= m - 2)) | ((local_idx == 0) & (s0 == 0)) | (
            (local_idx == m - 1) & (s0 + m == n))
        idx = np.arange(s0, s0 + m)[write]
        q_out[idx], chi_out[idx], pf_out[idx], gen_out[idx] = (
            out.q[:m][write], out.chi[:m][write], out.point_forces[:m][write], out.generalized[:m][write])
        done[sl] |= owner[sl] == k
        stats.append({"window": [int(s0), int(s0 + m)], **st})
    timings["solve_s"] = time_mod.perf_counter() - t2
    timings["total_s"] = time_mod.perf_counter() - t0
    w_in = start
    pf_in = _point_forces_of(start.unknowns_v, float(edit.mu), scales, contact, m_pts)
    return EditResult(
        time=time, q=q_out, chi=chi_out, point_forces=pf_out, tau=gen_out[:, list(model.actuated_index)],
        root_residual=gen_out[:, list(model.root_index)], contact=contact, planted=planted, floor_height=floor,
        surface_velocity=belt,
        model=edited, edit=edit, constraints=constraints, input_q=q, input_chi=np.asarray(w_in.chi),
        input_point_forces=pf_in, input_tau=np.asarray(w_in.tau), stats=tuple(stats), seconds=timings,
        problems=tuple(problems), velocity=config.velocity,
    )


def _point_forces_of(v: np.ndarray, mu: float, scales, contact: np.ndarray, m_pts: int) -> np.ndarray:
    """Point forces (T, 2, M, 3) of pyramid unknowns ``v`` (:func:`ddid_jax.solver.terms.point_contact`)."""
    w = scales.gravity * scales.mass / (4.0 * m_pts) * np.logaddexp(0.0, v)
    f = np.einsum("tfmk,kx->tfmx", w, np.asarray(friction_basis(mu)))
    return f * contact[:, :, None, None]


def _root_body(model: BodyModel) -> int:
    return ft._root_body(model)


def _hip_bodies(model: BodyModel) -> tuple[int, int]:
    return ft._hip_bodies(model)


def _body_frames(model: BodyModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every body's world position (T, nbody, 3) and orientation (T, nbody, 3, 3) on the host."""
    import mujoco

    qpos = np.asarray(jax.vmap(model.cmap.qpos)(jnp.asarray(q)))
    data = mujoco.MjData(model.mj_model)
    xpos = np.empty((q.shape[0], model.mj_model.nbody, 3))
    xmat = np.empty((q.shape[0], model.mj_model.nbody, 3, 3))
    for t in range(q.shape[0]):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model.mj_model, data)
        xpos[t], xmat[t] = data.xpos, data.xmat.reshape(-1, 3, 3)
    return xpos, xmat
