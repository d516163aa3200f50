"""The physical-validity numbers by which motion editing and foot-skate filtering are judged.

:func:`motion_validity` takes a motion (coordinates over time) with its contact (per-foot force,
centre of pressure, free moment and planted labels) and measures, on the host and independent of
whatever editor made them, how physically valid the pair is (issue 13, item 6 and "Must show"):
the root rows of the MuJoCo C inverse dynamics under the model's own (edited) gravity and
masses, the friction ratio and friction pyramid of the loaded feet, the centre of pressure on the
support polygon, slip, penetration and float of planted feet, the change from an input motion
and the gait numbers of the contact schedule. Everything is numpy on MuJoCo's C engine
(:mod:`ddid_jax.dynamics.host`); the only jitted piece is the host module's small coordinate map.

Conventions are the package's: feet ordered ``(right, left)``, ground frame +Y up
(``model.up_axis``), the floor the plane ``y = floor_height``, velocities and accelerations the
paper's finite differences of ``q`` (:func:`ddid_jax.kinematics.derivatives`, ``"paper"``). The
COP is either a world point per foot ``(T, 2, 3)`` or, as in ``chi``
(:data:`ddid_jax.io.records.CHI_FIELDS`), its two floor-plane coordinates ``(cop_x, cop_z)``
``(T, 2, 2)``, its height then being the floor (:func:`ddid_jax.dynamics.wrench.chi_to_wrench`).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
from jaxtyping import Bool, Float

from ddid_jax.contact import FORCE_THRESHOLD_N, checked_surface_velocity, distance_outside_polygon, friction_basis
from ddid_jax.dynamics import host
from ddid_jax.dynamics.wrench import chi_to_wrench
from ddid_jax.errors import InputError
from ddid_jax.evaluation.metrics import root_force_rows
from ddid_jax.kinematics import check_velocity_scheme, derivatives, true_runs
from ddid_jax.model.build import BodyModel
from ddid_jax.synth.body import model_height

__all__ = [
    "COP_TOLERANCE_MM",
    "CONE_TOLERANCE",
    "LOAD_THRESHOLD_N",
    "PLANTED_POINT_BAND_MM",
    "POINT_LOAD_N",
    "VALIDITY_KEYS",
    "distance_outside_polygon",
    "format_validity",
    "joint_change_deg",
    "motion_validity",
]

LOAD_THRESHOLD_N = FORCE_THRESHOLD_N
"""A foot is *loaded* in a frame when its vertical force exceeds this (N; the package's contact
threshold, :data:`ddid_jax.contact.FORCE_THRESHOLD_N`): the friction ratio, cone and COP numbers
are taken over loaded feet only (an unloaded foot has neither a meaningful ratio nor a COP)."""

POINT_LOAD_N = 1e-6
"""A contact point of a loaded foot is checked against the pyramid when its force exceeds this
(N); a point carrying nothing is inside any pyramid."""

CONE_TOLERANCE = 1e-6
"""Slack of the pyramid / cone test, relative to the force's magnitude: a force on the pyramid's
boundary (as an optimiser leaves it) counts as inside."""

COP_TOLERANCE_MM = 1.0
"""A COP counts as outside its support polygon when it lies farther than this (mm) outside it
(the synthetic library's validity threshold, :data:`ddid_jax.synth.validity.VALID_COP_OUTSIDE_M`)."""

PLANTED_POINT_BAND_MM = 10.0
"""Slip is measured on the contact points of a planted foot that are within this height (mm) of
the foot's lowest point in both frames of a pair: the points the foot stands on. A foot rolling
over its heel or toe lifts its other points; their horizontal motion is rolling, not slip."""

VALIDITY_KEYS = (
    "peak_friction_ratio",
    "root_residual_force_pct_bw_mean",
    "root_residual_force_pct_bw_max",
    "root_residual_moment_pct_bw_h_mean",
    "root_residual_moment_pct_bw_h_max",
    "cone_violation_frac",
    "cone_check",
    "cop_outside_frac",
    "slip_mm_per_frame",
    "slip_mm_per_frame_max",
    "penetration_mm",
    "float_mm",
    "joint_change_deg_rms",
    "root_change_cm_rms",
    "mean_vertical_grf_n",
    "step_length_m",
    "cadence_steps_per_min",
)
"""The keys of :func:`motion_validity`'s result, in order."""

_NAN = float("nan")


# ------------------------------------------------------------------------------------------------
# Input checks (one sentence each)
# ------------------------------------------------------------------------------------------------
def _array(x: Any, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a numeric array") from None
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise InputError(f"{name} must have shape {want}, got {a.shape}")
    if not np.isfinite(a).all():
        i = int(np.argwhere(~np.isfinite(a))[0][0])
        raise InputError(f"{name} is not finite at frame {i}")
    return a


def _labels(x: Any, name: str, T: int) -> np.ndarray:
    a = np.asarray(x)
    if a.shape != (T, 2):
        raise InputError(f"{name} must be (T, 2) = ({T}, 2) booleans (right, left), got shape {a.shape}")
    if a.dtype != bool:
        if not np.issubdtype(a.dtype, np.number) or not np.isin(a, (0, 1)).all():
            raise InputError(f"{name} must hold booleans (or 0 / 1), got dtype {a.dtype}")
        a = a.astype(bool)
    return a


def _scalar(x: Any, name: str, positive: bool) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {x!r}") from None
    if not math.isfinite(v) or (positive and v <= 0.0):
        raise InputError(f"{name} must be {'positive and ' if positive else ''}finite, got {x!r}")
    return v


# ------------------------------------------------------------------------------------------------
# Geometry
# ------------------------------------------------------------------------------------------------
def _pyramid_normals(mu: float) -> np.ndarray:
    """Inward facet normals (4, 3) of the cone spanned by :func:`ddid_jax.contact.friction_basis`:
    a force ``f`` is in the pyramid iff ``normals @ f >= 0``."""
    edges = np.asarray(friction_basis(mu), np.float64)  # +X, +Z, -X, -Z: consecutive edges are adjacent
    normals = np.cross(edges, np.roll(edges, -1, axis=0))
    inside = edges.sum(axis=0)  # the pyramid's axis
    return normals * np.sign(normals @ inside)[:, None]


def _floor_axes(up: int) -> list[int]:
    return [i for i in range(3) if i != up]


# ------------------------------------------------------------------------------------------------
# Gait events
# ------------------------------------------------------------------------------------------------
def _touch_downs(contact: np.ndarray) -> list[tuple[int, int]]:
    """``(frame, foot)`` of every touch-down (first frame of a contact run that does not start the
    clip), in time order."""
    events = [(s, k) for k in range(2) for s, _ in true_runs(contact[:, k]) if s > 0]
    return sorted(events)


def _gait(contact, heel, root_xyz, time, floor_axes) -> tuple[float, float]:
    events = _touch_downs(contact)
    cadence = _NAN
    if len(events) >= 2:
        span = time[events[-1][0]] - time[events[0][0]]
        cadence = 60.0 * (len(events) - 1) / span if span > 0 else _NAN
    steps = []
    for (t0, k0), (t1, k1) in zip(events, events[1:]):
        if k0 == k1:
            continue
        d = (heel[t1, k1] - heel[t0, k0])[floor_axes]
        travel = (root_xyz[t1] - root_xyz[t0])[floor_axes] if root_xyz is not None else np.zeros(2)
        n = np.linalg.norm(travel)
        steps.append(abs(float(d @ travel / n)) if n > 0.01 else float(np.linalg.norm(d)))
    return (float(np.mean(steps)) if steps else _NAN), float(cadence)


# ------------------------------------------------------------------------------------------------
# The validity numbers
# ------------------------------------------------------------------------------------------------
def joint_change_deg(model: BodyModel, q: Float[np.ndarray, "T nc"], q_ref: Float[np.ndarray, "T nc"]) -> float:
    """RMS (deg) over the frames and the non-root rotational coordinates of ``q - q_ref`` (NaN
    for a model with none): the ``joint_change_deg_rms`` of :func:`motion_validity`."""
    kinds = np.asarray(model.coordinate_kinds)
    joints = np.flatnonzero((kinds == "rotational") & ~np.isin(np.arange(model.nc), model.root_index))
    if not joints.size:
        return _NAN
    dq = np.asarray(q, float)[:, joints] - np.asarray(q_ref, float)[:, joints]
    return float(np.degrees(np.sqrt(np.mean(np.square(dq)))))


def motion_validity(
    model: BodyModel,
    time: Float[np.ndarray, " T"],
    q: Float[np.ndarray, "T nc"],
    force: Float[np.ndarray, "T 2 3"],
    cop: Float[np.ndarray, "T 2 3"] | Float[np.ndarray, "T 2 2"],
    free_moment: Float[np.ndarray, "T 2"],
    contact: Bool[np.ndarray, "T 2"],
    *,
    mu: float,
    floor_height: float = 0.0,
    input_q: Float[np.ndarray, "T nc"] | None = None,
    point_forces: Float[np.ndarray, "T 2 M 3"] | None = None,
    planted: Bool[np.ndarray, "T 2"] | None = None,
    load_threshold_n: float = LOAD_THRESHOLD_N,
    surface_velocity: Float[np.ndarray, " 3"] | None = None,
    velocity: str = "backward",
) -> dict[str, Any]:
    """Physical validity of motion ``q`` with its contact, under ``model``'s physics.

    Args:
        model: the body, with its runtime gravity and masses (an edited model is judged under its
            edit: body weight ``BW = model.body_weight`` = mass x |gravity|).
        time: (T,) s, uniform (T >= 3).
        q: (T, nc) coordinates in ``model.coordinate_names`` order (rad, m).
        force: (T, 2, 3) N per foot (right, left), ground frame.
        cop: (T, 2, 3) world points, or (T, 2, 2) floor-plane ``(cop_x, cop_z)`` at ``floor_height``.
        free_moment: (T, 2) N m about the up axis.
        contact: (T, 2) contact schedule (which foot is down when): the gait events and, unless
            ``planted`` is given, the planted feet.
        mu: friction coefficient the contact must respect.
        floor_height: height of the floor plane (m).
        input_q: (T, nc) the motion before the edit; without it the change keys are NaN.
        point_forces: (T, 2, M, 3) N at each foot's ``M`` contact points
            (``model.feet[k].contact_points``), as the solvers have them; taken as given (not
            checked against ``force``).
        planted: (T, 2) feet that must stand still on the floor (default ``contact``).
        load_threshold_n: vertical force above which a foot is loaded (N).
        surface_velocity: (3,) m/s of the support surface (a treadmill belt,
            :func:`ddid_jax.contact.support_surface_velocity`; default 0, overground): slip is
            the planted points' motion relative to it.
        velocity: the velocity differences of the host inverse dynamics: ``"backward"`` (the
            paper's) or ``"central"`` (:func:`ddid_jax.kinematics.finite_differences`); the
            editor's own (``EditResult.velocity``) for an edit.

    Returns:
        A dict with :data:`VALIDITY_KEYS` (floats unless said; NaN where undefined), each below.

    Raises:
        InputError: wrong shapes, non-finite numbers, ``mu <= 0``, non-uniform time.

    The keys:

    * ``peak_friction_ratio``: ``[right, left]``, max over loaded frames of
      ``|F_horizontal| / F_vertical`` of the foot's net force (NaN for a foot never loaded).
    * ``root_residual_force_pct_bw_mean`` / ``_max``: per frame ``||r_F||`` of the
      translational root rows of ``host.generalized_forces`` (M qdd + C + G - J^T contact), in
      % of BW, mean / max over frames 1..T-2. The first and last frame have no central
      difference (the paper's differences copy their neighbours' there), so the residual of
      those two frames measures the differentiation, not the motion.
    * ``root_residual_moment_pct_bw_h_mean`` / ``_max``: the rotational root rows, in % of
      BW x height (``ddid_jax.synth.body.model_height``), same frames.
    * ``cone_violation_frac``: with ``point_forces``, the fraction of loaded points (points
      of loaded feet carrying more than :data:`POINT_LOAD_N`) outside the pyramid of
      :func:`ddid_jax.contact.friction_basis` (``mu``); else the fraction of loaded
      foot-frames whose net force is outside the Coulomb cone ``|F_h| <= mu F_v``.
      ``cone_check`` (str) says which: ``"point_pyramid"`` or ``"foot_cone"``.
    * ``cop_outside_frac``: fraction of loaded foot-frames whose COP, projected on the floor,
      lies more than :data:`COP_TOLERANCE_MM` outside the convex hull of that foot's contact
      points projected on the floor.
    * ``slip_mm_per_frame`` / ``_max``: mean / max horizontal displacement (mm) between
      consecutive frames, both planted, of the foot's standing points (those within
      :data:`PLANTED_POINT_BAND_MM` of the foot's lowest point in both frames), relative to
      the support surface (``surface_velocity``).
    * ``penetration_mm``: max depth below the floor of any contact point of a planted foot
      (0 when none is below).
    * ``float_mm``: max over planted foot-frames of the height above the floor of the foot's
      LOWEST contact point (a planted foot rests on its lowest point; 0 when it touches or
      penetrates).
    * ``joint_change_deg_rms``: RMS over frames and the rotational coordinates outside the
      root of ``q - input_q``, degrees.
    * ``root_change_cm_rms``: RMS over frames of the displacement norm of the root's
      translational coordinates, ``q - input_q``, cm.
    * ``mean_vertical_grf_n``: mean over all frames of both feet's vertical force, N.
    * ``step_length_m``: mean over consecutive touch-downs of opposite feet (touch-down = the
      first frame of a contact run that does not start the clip) of the distance between the
      two heel points (``model.feet[k].heel``) on the floor, projected on the root's
      horizontal travel between the two events (the plain horizontal distance when the root
      travels less than 1 cm); NaN without such a pair.
    * ``cadence_steps_per_min``: touch-downs of either foot per minute, ``60 (n - 1) /
      (t_last - t_first)`` over the ``n`` touch-downs (NaN with fewer than 2).
    """
    q = _array(q, "q", (None, model.nc))
    T = q.shape[0]
    if T < 3:
        raise InputError(f"motion_validity needs at least 3 frames, got {T}")
    time = _array(time, "time", (T,))
    force = _array(force, "force", (T, 2, 3))
    cop = np.asarray(cop)
    if cop.ndim == 3 and cop.shape[-1] == 2:
        cop2 = _array(cop, "cop", (T, 2, 2))
    else:
        cop2 = None
        cop = _array(cop, "cop", (T, 2, 3))
    free_moment = _array(free_moment, "free_moment", (T, 2))
    contact = _labels(contact, "contact", T)
    planted = contact if planted is None else _labels(planted, "planted", T)
    mu = _scalar(mu, "mu", positive=True)
    floor_height = _scalar(floor_height, "floor_height", positive=False)
    load_threshold_n = _scalar(load_threshold_n, "load_threshold_n", positive=False)
    n_points = len(model.feet[0].contact_points)
    if input_q is not None:
        input_q = _array(input_q, "input_q", (T, model.nc))
    if point_forces is not None:
        point_forces = _array(point_forces, "point_forces", (T, 2, n_points, 3))
    up = model.up_axis
    floor_axes = _floor_axes(up)
    if cop2 is not None:  # chi's convention: the COP's height is the floor
        chi = np.concatenate([force, cop2, free_moment[..., None]], axis=-1)
        cop = chi_to_wrench(chi, np.full(2, floor_height), xp=np).cop
    check_velocity_scheme(velocity)
    qd, qdd = derivatives(time, q, "paper" if velocity == "backward" else "central")

    # -- root residual of the host inverse dynamics, under the model's gravity and masses ------
    lifted = host.lift(model, q, qd, qdd)
    gen = host.generalized_forces(model, q, qd, qdd, force, cop, free_moment, lifted=lifted)
    root = gen[1:-1][:, list(model.root_index)]
    is_force = np.isin(np.arange(root.shape[1]), root_force_rows(model))
    bw = model.body_weight
    res_f = 100.0 * np.linalg.norm(root[:, is_force], axis=1) / bw
    res_m = 100.0 * np.linalg.norm(root[:, ~is_force], axis=1) / (bw * model_height(model))

    # -- friction and COP of the loaded feet ----------------------------------------------------
    fv = force[..., up]
    fh = np.linalg.norm(force[..., floor_axes], axis=-1)
    loaded = fv > load_threshold_n
    ratio = np.where(loaded, fh / np.where(loaded, fv, 1.0), -np.inf)
    peak = [float(ratio[:, k].max()) if loaded[:, k].any() else _NAN for k in range(2)]
    if point_forces is not None:
        cone_check = "point_pyramid"
        pf = point_forces[loaded]  # (n, M, 3)
        mag = np.linalg.norm(pf, axis=-1)
        considered = mag > POINT_LOAD_N
        outside = (pf @ _pyramid_normals(mu).T < -CONE_TOLERANCE * mag[..., None]).any(-1)
        cone_frac = float(outside[considered].mean()) if considered.any() else _NAN
    else:
        cone_check = "foot_cone"
        bad = fh > mu * fv * (1.0 + CONE_TOLERANCE)
        cone_frac = float(bad[loaded].mean()) if loaded.any() else _NAN

    frames = host.foot_frames(model, q, qd, qdd, lifted=lifted)
    points = frames.points  # (T, 2, M, 3) world
    plane = points[..., floor_axes]
    outside_cop = [
        distance_outside_polygon(cop[t, k, floor_axes], plane[t, k]) > COP_TOLERANCE_MM * 1e-3
        for t, k in zip(*np.nonzero(loaded))
    ]
    cop_frac = float(np.mean(outside_cop)) if outside_cop else _NAN

    # -- planted feet: slip, penetration, float -------------------------------------------------
    height = points[..., up] - floor_height  # (T, 2, M)
    standing = height - height.min(axis=-1, keepdims=True) <= PLANTED_POINT_BAND_MM * 1e-3
    pair = planted[1:] & planted[:-1]  # (T-1, 2)
    belt = checked_surface_velocity(surface_velocity, model)
    belt_step = belt[floor_axes] * float(np.mean(np.diff(time)))  # the surface's motion per frame
    step = np.linalg.norm(np.diff(plane, axis=0) - belt_step, axis=-1)  # (T-1, 2, M)
    sel = pair[..., None] & standing[1:] & standing[:-1]
    slip = 1e3 * step[sel]
    depth = np.clip(-height[planted], 0.0, None)  # (n, M)
    lift_mm = np.clip(height[planted].min(axis=-1), 0.0, None) if planted.any() else np.zeros(0)

    # -- change from the input motion -----------------------------------------------------------
    kinds = np.asarray(model.coordinate_kinds)
    is_root = np.isin(np.arange(model.nc), model.root_index)
    root_t = np.flatnonzero((kinds == "translational") & is_root)
    joint_change = root_change = _NAN
    if input_q is not None:
        dq = q - input_q
        joint_change = joint_change_deg(model, q, input_q)
        if root_t.size:
            root_change = float(100.0 * np.sqrt(np.mean(np.sum(np.square(dq[:, root_t]), axis=1))))

    # -- gait -----------------------------------------------------------------------------------
    heel = host.frame_dynamics(model, q, qd, qdd, lifted=lifted).feet[:, :, 0]  # (T, 2, 3)
    root_xyz = q[:, root_t] if root_t.size == 3 else None  # OpenSim order: tx, ty, tz
    step_length, cadence = _gait(contact, heel, root_xyz, time, floor_axes)

    return {
        "peak_friction_ratio": peak,
        "root_residual_force_pct_bw_mean": float(res_f.mean()),
        "root_residual_force_pct_bw_max": float(res_f.max()),
        "root_residual_moment_pct_bw_h_mean": float(res_m.mean()),
        "root_residual_moment_pct_bw_h_max": float(res_m.max()),
        "cone_violation_frac": cone_frac,
        "cone_check": cone_check,
        "cop_outside_frac": cop_frac,
        "slip_mm_per_frame": float(slip.mean()) if slip.size else _NAN,
        "slip_mm_per_frame_max": float(slip.max()) if slip.size else _NAN,
        "penetration_mm": float(1e3 * depth.max()) if depth.size else _NAN,
        "float_mm": float(1e3 * lift_mm.max()) if lift_mm.size else _NAN,
        "joint_change_deg_rms": joint_change,
        "root_change_cm_rms": root_change,
        "mean_vertical_grf_n": float(fv.sum(axis=1).mean()),
        "step_length_m": step_length,
        "cadence_steps_per_min": cadence,
    }


def format_validity(d: Mapping[str, Any]) -> str:
    """One line of :func:`motion_validity`'s numbers (for logs and progress lines)."""
    r, lf = d["peak_friction_ratio"]
    return (
        f"root F {d['root_residual_force_pct_bw_mean']:.2f}/{d['root_residual_force_pct_bw_max']:.2f} %BW, "
        f"M {d['root_residual_moment_pct_bw_h_mean']:.3f}/{d['root_residual_moment_pct_bw_h_max']:.3f} %BWh; "
        f"friction r {r:.3f} l {lf:.3f}, cone out {d['cone_violation_frac']:.3f} ({d['cone_check']}), "
        f"COP out {d['cop_outside_frac']:.3f}; slip {d['slip_mm_per_frame']:.2f}/{d['slip_mm_per_frame_max']:.2f} "
        f"mm/frame, penetration {d['penetration_mm']:.2f} mm, float {d['float_mm']:.2f} mm; "
        f"change {d['joint_change_deg_rms']:.2f} deg, root {d['root_change_cm_rms']:.2f} cm; "
        f"vGRF {d['mean_vertical_grf_n']:.1f} N, step {d['step_length_m']:.3f} m, "
        f"cadence {d['cadence_steps_per_min']:.1f} /min"
    )
