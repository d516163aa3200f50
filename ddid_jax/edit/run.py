"""Editing and filtering a database trial: what ``ddid edit`` and ``ddid filter`` run.

:func:`edit_trial` loads a trial of a preprocessed database with its subject's model, takes the
prior from the *other* subjects (leave-subject-out: the edited trial's own forces never reach the
prior), the contact schedule from the plates (or, for a trial without them, from the
kinematics), the floor from the plates' surface, and runs :func:`ddid_jax.edit.editor.edit_motion`.
:func:`filter_trial` does the same with no physical change, optionally after corrupting the trial
with seeded foot skate (:func:`ddid_jax.edit.foot_lock.add_foot_skate`), and scores the
kinematic foot-lock baseline beside it. The contact schedule is the plates' labels where a plate
measured the foot and the kinematic labels (:func:`ddid_jax.contact.labels_from_kinematics`)
elsewhere. :func:`edit_summary` is the JSON of either: the
:data:`ddid_jax.edit.validity.VALIDITY_KEYS` of the input and the output, measured on the host
(MuJoCo C) outside the editor, plus the edit and the timings.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ddid_jax.edit.editor import DEFAULT_CONSTRAINTS, Constraints, Edit, EditConfig, EditResult, edit_motion
from ddid_jax.contact import support_surface_velocity
from ddid_jax.kinematics import finite_differences
from ddid_jax.edit.validity import motion_validity
from ddid_jax.errors import InputError

__all__ = ["com_sequence", "edit_contact", "edit_estimate", "edit_loaded", "edit_summary", "edit_trial", "filter_trial", "gait_numbers", "momentum_balance",
           "write_edit_opensim", "write_edit_result"]

PathLike = str | os.PathLike


def _load(db: PathLike, trial: str, exclude: str):
    from ddid_jax.api import Database, build_prior

    with Database(db) as d:
        if trial not in d.trial_names():
            raise InputError(f"no trial {trial!r} in the database (see `ddid list --db {db}`)")
        tr = d.load_trial(trial)
    key = tr.subject if exclude == "subject" else tr.name
    prior = build_prior(db, exclude=key)
    return tr, prior, edit_contact(tr)


def edit_contact(tr) -> np.ndarray:
    """(T, 2) bool: the contact schedule an edit of trial ``tr`` keeps: the plates' labels where a
    plate measured the foot, the kinematics' elsewhere (a long walk leaves the plates: its other
    steps would otherwise look like frames without support); the kinematics' alone without plates."""
    from ddid_jax.contact import labels_from_kinematics

    kinematic = np.asarray(labels_from_kinematics(tr.model, tr.q, tr.qd, tr.fps), bool)
    plates = tr.contact
    if plates is None:
        return kinematic
    measured = np.asarray(tr.record.measured, bool)
    return np.where(measured, np.asarray(plates, bool), kinematic)


def resting_floor(tr, contact: np.ndarray) -> float:
    """The floor of an edit: where the input's planted feet rest (the median height of the lowest
    contact point over the contact frames, :func:`ddid_jax.contact.floor_height_from_kinematics`).
    A model's contact points can sit above the plates' surface (4.1 cm on the Gait2354 walk: the
    foot geometry and the IK); holding planted feet at the plates' level would push them through
    the sole, so the edit keeps them where the input has them, and the contact acts there."""
    from ddid_jax.contact import floor_height_from_kinematics

    est = floor_height_from_kinematics(tr.model, tr.q, tr.qd, tr.fps, contact)
    return float(est.feet_height_m) if np.isfinite(est.feet_height_m) else float(np.mean(tr.cop_height))


def edit_trial(
    db: PathLike,
    trial: str,
    edit: Edit,
    *,
    constraints: Constraints | None = None,
    config: EditConfig = EditConfig(),
    exclude: str = "subject",
    surface_velocity: Any = None,
    on_stage: Callable[[str], None] | None = None,
) -> EditResult:
    """:func:`~ddid_jax.edit.editor.edit_motion` of database trial ``trial`` under ``edit``, with
    the prior of the database less the trial's subject (``exclude="subject"``) or the trial.
    ``surface_velocity`` (3,) m/s: a treadmill belt's; None: estimated from the trial
    (:func:`ddid_jax.contact.support_surface_velocity`, 0 overground)."""
    tr, prior, contact = _load(db, trial, exclude)
    return edit_loaded(tr, prior, edit, contact, constraints=constraints, config=config,
                       surface_velocity=surface_velocity, on_stage=on_stage)


def edit_loaded(
    tr,
    prior,
    edit: Edit,
    contact: np.ndarray,
    *,
    constraints: Constraints | None = None,
    config: EditConfig = EditConfig(),
    surface_velocity: Any = None,
    on_stage: Callable[[str], None] | None = None,
) -> EditResult:
    """:func:`~ddid_jax.edit.editor.edit_motion` of a loaded :class:`~ddid_jax.api.Trial` ``tr``
    with the :class:`~ddid_jax.api.Prior` ``prior`` and the contact schedule ``contact``
    (:func:`edit_contact`): the floor where its planted feet rest (:func:`resting_floor`), the
    belt's velocity estimated from the trial when ``surface_velocity`` is None. What
    :func:`edit_trial` and :func:`ddid_jax.edit_motion` run."""
    if surface_velocity is None:
        surface_velocity = support_surface_velocity(tr.model, tr.q, tr.qd, tr.fps)
    return edit_motion(
        tr.model, tr.time, tr.q, contact, prior.data(tr.model), edit, constraints=constraints, config=config,
        floor_height=resting_floor(tr, contact), surface_velocity=surface_velocity, height_m=tr.height_m, on_stage=on_stage,
    )


def filter_trial(
    db: PathLike,
    trial: str,
    *,
    skate_seed: int | None = None,
    skate_options: dict[str, Any] | None = None,
    config: EditConfig | None = None,
    constraints: Constraints | None = None,
    exclude: str = "subject",
    surface_velocity: Any = None,
    on_stage: Callable[[str], None] | None = None,
) -> tuple[EditResult, dict[str, Any]]:
    """The foot-skate filter (Section 6.2) of database trial ``trial``: the editor with no
    physical change and (default) the ``"none"`` constraints of
    :data:`~ddid_jax.edit.editor.DEFAULT_CONSTRAINTS` (planted feet stay and sit on the floor,
    the root keeps its path, the ends are kept), on the trial itself or, with ``skate_seed``, on
    the trial corrupted by :func:`~ddid_jax.edit.foot_lock.add_foot_skate` (that seed; its other
    keyword arguments from ``skate_options``, e.g. ``{"pose_noise_deg": 0.0}``). Returns the
    result and the extras of the summary: the clean motion (when corrupted) and the foot-lock
    baseline. ``config`` default: the editor's with :data:`~ddid_jax.edit.editor.FILTER_SETTINGS`."""
    from ddid_jax.edit.editor import FILTER_SETTINGS
    from ddid_jax.edit.foot_lock import add_foot_skate, foot_lock

    config = EditConfig(**FILTER_SETTINGS) if config is None else config
    tr, prior, contact = _load(db, trial, exclude)
    clean = tr.q
    noisy = clean if skate_seed is None else add_foot_skate(
        tr.model, clean, contact, seed=int(skate_seed), fps=tr.fps, **(skate_options or {}))
    # the belt (if any) as the input shows it: a user filtering a recording has only that
    belt = (support_surface_velocity(tr.model, noisy, finite_differences(noisy, 1.0 / tr.fps)[0], tr.fps)
            if surface_velocity is None else surface_velocity)
    if on_stage:
        on_stage("foot-lock baseline")
    locked = foot_lock(tr.model, noisy, contact, fps=tr.fps, surface_velocity=belt)
    res = edit_motion(
        tr.model, tr.time, noisy, contact, prior.data(tr.model), Edit(),
        constraints=DEFAULT_CONSTRAINTS["none"] if constraints is None else constraints,
        config=config, floor_height=resting_floor(tr, contact), surface_velocity=belt, height_m=tr.height_m,
        on_stage=on_stage,
    )
    return res, {"clean_q": None if skate_seed is None else clean, "foot_lock_q": locked}


def gait_numbers(result: EditResult, q: np.ndarray, chi: np.ndarray) -> dict[str, float]:
    """Froude number ``v^2 / (g L)`` (mean horizontal root speed, edited |g|, leg length) and the
    fractions of frames in double support and in flight of the contact schedule."""
    from ddid_jax.prior.features import body_scales

    s = body_scales(result.model)
    kinds = np.asarray(result.model.coordinate_kinds)
    root_t = [i for i in result.model.root_index if kinds[i] == "translational"]
    horiz = [c for k, c in enumerate(root_t) if k != result.model.up_axis] if len(root_t) == 3 else []
    dur = float(result.time[-1] - result.time[0])
    speed = float(np.linalg.norm(q[-1, horiz] - q[0, horiz]) / dur) if horiz and dur > 0 else math.nan
    c = result.contact
    return {
        "froude": speed**2 / (s.gravity * s.leg_length) if math.isfinite(speed) else math.nan,
        "speed_m_s": speed,
        "double_support_frac": float(c.all(axis=1).mean()),
        "flight_frac": float((~c.any(axis=1)).mean()),
    }


def com_sequence(model, q: np.ndarray) -> np.ndarray:
    """The whole-body centre of mass (T, 3) of ``model`` (its runtime masses) on the host."""
    import jax
    import jax.numpy as jnp
    import mujoco

    xipos = np.empty((q.shape[0], model.mj_model.nbody, 3))
    qpos = np.asarray(jax.vmap(model.cmap.qpos)(jnp.asarray(q)))
    c_model = model.mj_model
    mass = np.asarray(model.body_masses)
    data = mujoco.MjData(c_model)
    for t in range(q.shape[0]):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(c_model, data)
        xipos[t] = data.xipos
    return np.einsum("b,tbx->tx", mass, xipos) / mass.sum()


def momentum_balance(model, time: np.ndarray, q: np.ndarray, vertical_grf: np.ndarray) -> dict[str, float]:
    """Newton's law for the whole body over frames 1..T-2: the mean vertical GRF there against
    ``m |g|`` plus the change of vertical momentum over that time (COM velocity by central
    differences of the host COM; ``vertical_grf`` (T,) N, both feet)."""
    com = com_sequence(model, q)
    up = model.up_axis
    dt = float(time[1] - time[0])
    v = (com[2:, up] - com[:-2, up]) / (2 * dt)  # frames 1..T-2
    m, g = float(model.mass), float(np.linalg.norm(model.gravity))
    duration = float(time[-2] - time[1])
    expected = m * g + m * (v[-1] - v[0]) / duration
    # the trapezoid mean of the force over [t1, t_{T-2}] is what the momentum change integrates
    f = np.asarray(vertical_grf)[1:-1]
    mean = float((f[1:] + f[:-1]).sum() * dt / 2 / duration)
    return {"weight_n": m * g, "momentum_change_n": m * (v[-1] - v[0]) / duration, "vertical_grf_n": mean,
            "expected_vertical_grf_n": expected, "balance_error_pct": 100.0 * (mean - expected) / expected}


def _validity(result: EditResult, q, chi, pf) -> dict[str, Any]:
    return motion_validity(
        result.model, result.time, q, chi[..., :3], chi[..., 3:5], chi[..., 5], result.contact,
        mu=float(result.edit.mu), floor_height=result.floor_height, input_q=result.input_q, point_forces=pf,
        planted=result.planted, surface_velocity=result.surface_velocity, velocity=result.velocity,
    )


def edit_summary(result: EditResult, trial: str, extras: dict[str, Any] | None = None) -> dict[str, Any]:
    """The JSON of an edit or a filter: ``input`` and ``output`` each with the validity keys
    (host inverse dynamics under the edited physics), the gait numbers, ``seconds``; the edit;
    the optimiser's stats. With ``extras`` of :func:`filter_trial`: ``joint_error_to_clean_deg_rms``
    (input and output) and the foot-lock baseline's keys under ``foot_lock``."""
    model = result.model
    out: dict[str, Any] = {"trial": trial, **result.edit.as_dict(model),
                           "body_weight_n": float(model.body_weight), "mass_kg": float(model.mass),
                           "surface_velocity": [float(x) for x in result.surface_velocity],
                           "velocity_differences": result.velocity}
    vin = _validity(result, result.input_q, result.input_chi, result.input_point_forces)
    vout = _validity(result, result.q, result.chi, result.point_forces)
    vin.update(gait_numbers(result, result.input_q, result.input_chi))
    vout.update(gait_numbers(result, result.q, result.chi))
    vin["momentum_balance"] = momentum_balance(model, result.time, result.input_q, result.input_chi[..., 1].sum(1))
    vout["momentum_balance"] = momentum_balance(model, result.time, result.q, result.chi[..., 1].sum(1))
    vout["seconds"] = float(result.seconds.get("total_s", math.nan))
    vin["seconds"] = float(result.seconds.get("start_s", math.nan))
    out["input"], out["output"] = vin, vout
    out["result"] = result.result
    out["windows"] = list(result.stats)
    out["constraints"] = {"planted": result.constraints.planted, "root_path": result.constraints.root_path,
                          "closeness": float(result.constraints.closeness), "pins": len(result.constraints.pins),
                          "keep_ends": int(result.constraints.keep_ends),
                          "keep_joints": list(result.constraints.keep_joints), "keep_frames": list(result.constraints.keep_frames)}
    if extras:
        clean = extras.get("clean_q")
        if clean is not None:
            out["input"]["joint_error_to_clean_deg_rms"] = _joint_rms(model, result.input_q, clean)
            out["output"]["joint_error_to_clean_deg_rms"] = _joint_rms(model, result.q, clean)
        locked = extras.get("foot_lock_q")
        if locked is not None:
            # the baseline moves only the legs; its contact is the input's data-driven one
            v = motion_validity(model, result.time, locked, result.input_chi[..., :3], result.input_chi[..., 3:5],
                                result.input_chi[..., 5], result.contact, mu=float(result.edit.mu),
                                floor_height=result.floor_height, input_q=result.input_q,
                                point_forces=result.input_point_forces, planted=result.planted,
                                surface_velocity=result.surface_velocity, velocity=result.velocity)
            if clean is not None:
                v["joint_error_to_clean_deg_rms"] = _joint_rms(model, locked, clean)
            out["foot_lock"] = v
    return out


def _joint_rms(model, q, ref) -> float:
    kinds = np.asarray(model.coordinate_kinds)
    cols = [i for i in range(model.nc) if kinds[i] == "rotational" and i not in set(model.root_index)]
    return float(np.degrees(np.sqrt(np.mean(np.square(np.asarray(q)[:, cols] - np.asarray(ref)[:, cols])))))


def write_edit_result(path: PathLike, result: EditResult, summary: dict[str, Any]) -> Path:
    """The edited motion and its contact as HDF5, atomically: ``time``, ``q``, ``input_q``,
    ``chi`` / ``input_chi`` (T, 2, 6), ``point_forces`` (T, 2, M, 3), ``tau`` / ``input_tau`` on
    ``actuated_names``, ``root_residual``, ``contact``, ``planted``, ``qdd`` (the central
    accelerations of ``q``), ``cop_height`` and the edited body (``body/``,
    :func:`ddid_jax.io.results.write_body`: ``ddid export`` reads it back); the summary as a
    JSON attribute."""
    import json

    import h5py

    from ddid_jax.estimate import check_output_path
    from ddid_jax.io.database import atomic_write
    from ddid_jax.io.records import CHI_FIELDS

    p = check_output_path(path, "result")
    model = result.model

    from ddid_jax.io.results import write_body

    qdd = edit_accelerations(result)

    def fill(f: h5py.File) -> None:
        f.attrs.update({"format": "ddid_jax.edit", "version": 2, "chi_fields": list(CHI_FIELDS), "feet": ["r", "l"],
                        "summary": json.dumps(summary, default=float), "floor_height_m": result.floor_height,
                        "velocity_differences": result.velocity})
        f["time"] = result.time
        f["q"] = result.q
        f["input_q"] = result.input_q
        f["coordinate_names"] = np.array(list(model.coordinate_names), dtype=h5py.string_dtype())
        f["chi"] = result.chi
        f["input_chi"] = result.input_chi
        f["point_forces"] = result.point_forces
        f["tau"] = result.tau
        f["input_tau"] = result.input_tau
        f["actuated_names"] = np.array([model.coordinate_names[i] for i in model.actuated_index], dtype=h5py.string_dtype())
        f["root_residual"] = result.root_residual
        f["contact"] = result.contact
        f["planted"] = result.planted
        f["qdd"] = qdd
        f["cop_height"] = result.cop_height()
        write_body(f, model)

    atomic_write(p, fill)
    return p


def edit_estimate(result: EditResult):
    """The edited motion's contact, torques and root residual as an
    :class:`~ddid_jax.evaluation.protocols.Estimate` (the package's one result type: what the
    OpenSim export and the reports take)."""
    from ddid_jax.evaluation.protocols import Estimate

    model = result.model
    return Estimate(chi=np.asarray(result.chi), tau=np.asarray(result.tau), root_residual=np.asarray(result.root_residual),
                    method="edit", coordinate_names=tuple(model.coordinate_names[i] for i in model.actuated_index),
                    cop_height=result.cop_height(), stats={"result": result.result})


def write_edit_opensim(folder: PathLike, result: EditResult) -> dict[str, Path]:
    """An edit or a filtered motion as OpenSim files (:func:`ddid_jax.io.opensim_export.write_opensim`):
    ``model.osim`` is the model's file with the edit's gravity and segment masses written in,
    the edited motion, its per-foot GRF, COP and free moment with their ExternalLoads, and its
    torques and root residual under OpenSim's ID column names, so that OpenSim's own
    InverseDynamicsTool checks the edit (``../shared/tools/osim_check.py DIR``).

    The editor's torques come from differences of the edited motion (central accelerations),
    OpenSim differentiates a quintic spline of the samples it reads: ``motion.mot`` holds the
    samples moved by the least amount that gives the spline the editor's accelerations
    (``write_opensim(..., accelerations=)``), so OpenSim's inverse dynamics reproduces the edit's
    torques and root residual instead of those of another differentiation scheme. The spline's
    velocities are the central differences', the editor's default (``EditConfig.velocity``); an
    edit solved with the paper's backward velocities keeps their half-frame lag in its
    velocity-dependent torques, which OpenSim does not see."""
    from ddid_jax.io.opensim_export import write_opensim

    return write_opensim(folder, None, result.model, result.time, result.q, edit_estimate(result),
                         accelerations=edit_accelerations(result))


def edit_accelerations(result: EditResult) -> np.ndarray:
    """The accelerations the edit's torques are of: the central differences of the edited motion
    (either velocity scheme), what the OpenSim export and the result file carry."""
    from ddid_jax.kinematics import finite_differences

    return finite_differences(np.asarray(result.q, float), float(np.mean(np.diff(result.time))))[1]
