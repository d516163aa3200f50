"""A database trial tracked by SAMCON with a feed-forward variant: what ``ddid control`` runs.

:func:`control_trial` loads a trial of a preprocessed database, builds its simulatable body
(:func:`ddid_jax.control.sim.simulation_body`) over the floor where the trial's planted feet rest
(:func:`ddid_jax.edit.run.resting_floor`), computes the feed-forward torques of the chosen
variant, runs :func:`ddid_jax.control.samcon.samcon` and scores the replayed motion against the
reference (:func:`control_summary`, the JSON of ``ddid control``).

The feed-forward variants (:data:`FEEDFORWARD`), all on the same body, PD gains and windows:

* ``none``: PD alone.
* ``offset``: Liu et al.'s offset technique: torques of single-frame inverse dynamics (the
  package's Ko & Badler baseline, :func:`ddid_jax.baselines.ko_badler.solve_ko_badler`) enter as
  offsets ``tau / kp`` of the PD targets. Under our linear PD that is the same actuator force as
  feeding the torques forward, so the variant differs from ``ddid`` only in where its torques
  come from.
* ``ddid``: the torques of data-driven inverse dynamics (:func:`ddid_jax.api.solve`), with the
  prior of the database less the trial's subject (its own forces never reach the prior).
* ``physics-only``: the same solve without the prior (the ablation).

Scores (per window under ``"windows"`` and over the tracked motion under ``"overall"``), at the
reference's frames: ``joint_error_deg_rms`` (actuated rotational coordinates), ``root_error_cm_rms``
(the pelvis origin's distance), ``root_orientation_error_deg_rms`` (the pelvis's rotation angle),
``fell`` (the pelvis below half its reference height, or more than 0.5 m from it, in every sample
of a window), ``seconds``, ``steps_per_second`` (simulated steps of the sampling per second of its
wall time). With force plates, ``grf_err_n_per_kg`` of the simulated floor forces against the
plates beside ``ddid``'s own estimate (DESIGN.md's metric, over the plates' scored foot-frames).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time as _time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ddid_jax.control.samcon import Reference, SamconConfig, check_finite_frames, SamconResult, _features, _rotation_angle, replay, samcon
from ddid_jax.control.sim import SimBody, SimConfig, resting_point_heights, simulation_body
from ddid_jax.errors import InputError

__all__ = ["FEEDFORWARD", "ControlResult", "control_summary", "control_trial", "feedforward_torques", "write_control_result"]

PathLike = str | os.PathLike
FEEDFORWARD = ("ddid", "offset", "physics-only", "none")


@dataclasses.dataclass
class ControlResult:
    """A tracked trial: the simulation, its reference and its scores' inputs."""

    trial: str
    feedforward: str
    sim: SimBody
    reference: Reference
    result: SamconResult
    config: SamconConfig
    frame_q: np.ndarray  # (K, nc) the simulation at the reference's first K frames
    frame_forces: np.ndarray  # (K, 2, 3) simulated floor force on each foot [N]
    plates: np.ndarray | None  # (T, 2, 6) measured contact, or None
    plate_mask: np.ndarray | None  # (T, 2) scored foot-frames
    estimate_chi: np.ndarray | None  # (T, 2, 6) ddid's own contact estimate (ddid / physics-only)
    mass_kg: float
    seconds: dict[str, float]


def _check_feedforward(name: str) -> str:
    if name not in FEEDFORWARD:
        raise InputError(f"unknown feed-forward {name!r}: choose one of {', '.join(FEEDFORWARD)}")
    return name


def feedforward_torques(trial, variant: str, db: PathLike | None = None, contact: np.ndarray | None = None,
                        prior=None) -> tuple[np.ndarray, np.ndarray | None]:
    """(T, na) feed-forward torques of ``variant`` for ``trial`` and, for a solve, its contact
    estimate (T, 2, 6); ``prior`` defaults to the database ``db`` less the trial's subject."""
    from ddid_jax.api import build_prior, solve

    _check_feedforward(variant)
    na = len(trial.model.actuated_index)
    if variant == "none":
        return np.zeros((trial.n_frames, na)), None
    if contact is None:
        contact = trial.contact
    if variant == "offset":
        est = solve(trial, None, "ko-badler", contact=contact)
        return np.asarray(est.torques, float), np.asarray(est.chi, float)
    if prior is None:
        if db is None:
            raise InputError(f"feed-forward {variant!r} needs a prior: pass the database it comes from")
        prior = build_prior(db, exclude=trial.subject)
    est = solve(trial, prior, variant, contact=contact)
    return np.asarray(est.torques, float), np.asarray(est.chi, float)


def control_trial(
    db: PathLike,
    trial: str,
    feedforward: str = "ddid",
    config: SamconConfig = SamconConfig(),
    *,
    sim_config: SimConfig = SimConfig(),
    mu: float = 0.8,
    torques: np.ndarray | None = None,
    on_stage: Callable[[str], None] | None = None,
) -> ControlResult:
    """SAMCON tracking of database trial ``trial`` with a feed-forward variant (module text).

    ``torques`` (T, na): feed-forward torques computed already (for example by a sweep that
    tracks one trial at several sample counts); default: :func:`feedforward_torques`.
    """
    from ddid_jax.api import Database
    from ddid_jax.contact import labels_from_kinematics
    from ddid_jax.edit.run import resting_floor

    _check_feedforward(feedforward)
    config = config.checked()
    say = on_stage or (lambda s: None)
    t0 = _time.perf_counter()
    with Database(db) as d:
        if trial not in d.trial_names():
            raise InputError(f"no trial {trial!r} in the database (see `ddid list --db {db}`)")
        tr = d.load_trial(trial)
    contact = tr.contact
    if contact is None:
        contact = np.asarray(labels_from_kinematics(tr.model, tr.q, tr.qd, tr.fps), bool)
    for name, a in (("q", tr.q), ("qd", tr.qd)):  # before the solve of the feed-forward torques
        check_finite_frames(name, a, f"{trial}: the reference's")
    floor = resting_floor(tr, contact)
    heights = resting_point_heights(tr.model, tr.q, contact, floor)
    q = np.asarray(tr.q, float)
    span = np.stack([q.min(0) - 0.1, q.max(0) + 0.1], 1)  # the coupled joints' quartics fit the motion's range
    sim = simulation_body(tr.model, floor_height=floor, mu=mu, point_heights=heights, fit_range=span, config=sim_config)
    estimate_chi = None
    if torques is None:
        say(f"feed-forward torques ({feedforward})")
        torques, estimate_chi = feedforward_torques(tr, feedforward, db=db, contact=contact)
    ff_s = _time.perf_counter() - t0
    ref = Reference(np.asarray(tr.time, float), np.asarray(tr.q, float), np.asarray(tr.qd, float), np.asarray(torques, float))
    res = samcon(sim, ref, config, on_window=lambda k, n, c, a: say(f"window {k + 1}/{n}: best cost {c:.3g}, {a} saved"))
    say("replaying the tracked motion")
    t1 = _time.perf_counter()
    times, forces = replay(sim, res)
    K = int(np.sum(ref.time <= res.time[-1] + 1e-9))
    idx = np.clip(np.rint((ref.time[:K] - res.time[0]) / sim.mj.opt.timestep).astype(int), 0, len(res.time) - 1)
    plates = tr.chi if tr.has_measured_contact else None
    mask = None
    if plates is not None:
        mask = np.asarray(tr.record.measured, bool) & np.asarray(contact, bool)
    return ControlResult(
        trial=trial, feedforward=feedforward, sim=sim, reference=ref, result=res, config=config,
        frame_q=sim.coordinates(res.qpos[idx]), frame_forces=forces[idx], plates=plates, plate_mask=mask,
        estimate_chi=estimate_chi, mass_kg=float(tr.mass_kg),
        seconds={"feedforward": ff_s, "sampling": res.seconds["sampling"], "replay": res.seconds["replay"] + _time.perf_counter() - t1},
    )


def _scores(c: ControlResult, frames: np.ndarray) -> dict[str, float]:
    sim, ref = c.sim, c.reference
    act = np.asarray([i for i in sim.actuated if sim.model.coordinate_kinds[i] != "translation"], int)
    q, qr = c.frame_q[frames], ref.q[frames]
    fs = _features(sim, *sim.model.cmap.host_lift(q)[:2])
    fr = _features(sim, *sim.model.cmap.host_lift(qr)[:2])
    dist = np.linalg.norm(fs.root_pos - fr.root_pos, axis=1)
    ang = _rotation_angle(fs.root_mat, fr.root_mat)
    return {
        "joint_error_deg_rms": float(np.degrees(np.sqrt(np.mean((q[:, act] - qr[:, act]) ** 2)))),
        "root_error_cm_rms": float(100 * np.sqrt(np.mean(dist ** 2))),
        "root_orientation_error_deg_rms": float(np.degrees(np.sqrt(np.mean(ang ** 2)))),
        "root_error_cm_max": float(100 * np.max(dist)),
    }


def control_summary(c: ControlResult) -> dict[str, Any]:
    """The JSON of ``ddid control`` (module text)."""
    from ddid_jax.evaluation.metrics import grf_err_n_per_kg

    res, ref, sim = c.result, c.reference, c.sim
    K = c.frame_q.shape[0]
    steps_per_s = res.simulated_steps / max(res.seconds["sampling"], 1e-9)
    overall = _scores(c, np.arange(K))
    overall.update({
        "fell": bool(res.fell or K < ref.time.size),
        "tracked_s": float(res.time[-1] - res.time[0]), "reference_s": float(ref.time[-1] - ref.time[0]),
        "seconds": float(sum(c.seconds.values())), "sampling_seconds": float(res.seconds["sampling"]),
        "steps_per_second": float(steps_per_s), "simulated_steps": int(res.simulated_steps),
        "wall_seconds_per_tracked_second": float(res.seconds["sampling"] / max(res.time[-1] - res.time[0], 1e-9)),
        "replay_error": float(res.replay_error),
    })
    if c.plates is not None and c.plate_mask is not None:
        chi = np.zeros((K, 2, 6))
        chi[..., :3] = c.frame_forces
        m = c.plate_mask[:K]
        if m.any():
            overall["grf_err_n_per_kg"] = float(grf_err_n_per_kg(chi, c.plates[:K], m, c.mass_kg))
            if c.estimate_chi is not None:
                overall["estimate_grf_err_n_per_kg"] = float(grf_err_n_per_kg(c.estimate_chi[:K], c.plates[:K], m, c.mass_kg))
    windows = []
    dt = float(sim.mj.opt.timestep)
    for k in range(len(res.window_steps) - 1):
        t_a, t_b = res.time[0] + dt * res.window_steps[k], res.time[0] + dt * res.window_steps[k + 1]
        fr = np.flatnonzero((ref.time[:K] > t_a - 1e-9) & (ref.time[:K] <= t_b + 1e-9))
        w = {"start_s": float(t_a - res.time[0]), "end_s": float(t_b - res.time[0]), "cost": float(res.window_cost[k]), "fell": False}
        if fr.size:
            w.update(_scores(c, fr))
        windows.append(w)
    if res.fell:
        windows.append({"start_s": float(res.time[-1] - res.time[0]), "fell": True})
    cfg = c.config
    return {
        "trial": c.trial, "feedforward": c.feedforward, "samples": cfg.samples, "save": cfg.save, "window_s": cfg.window_s,
        "sigma_rad": cfg.sigma_rad, "seed": cfg.seed, "engine": cfg.engine, "mu": sim.mu, "floor_height_m": sim.floor_height,
        "timestep_s": dt, "overall": overall, "windows": windows, "notes": list(sim.notes),
    }


def write_control_result(path: PathLike, c: ControlResult, summary: dict[str, Any]) -> Path:
    """The tracked motion as HDF5, atomically: ``time`` / ``qpos`` / ``qvel`` (simulation steps),
    ``controls`` (the open-loop actuator controls), ``offsets`` (per window), ``frame_time`` /
    ``q`` / ``reference_q`` (the simulation and the reference at the reference's frames, on
    ``coordinate_names``), ``forces`` (K, 2, 3) simulated floor force per foot, the simulation's
    MJCF and the summary as attributes."""
    import h5py

    from ddid_jax.estimate import check_output_path
    from ddid_jax.io.database import atomic_write

    p = check_output_path(path, "result")
    K = c.frame_q.shape[0]

    def fill(f: h5py.File) -> None:
        f.attrs.update({"format": "ddid_jax.control", "version": 1, "summary": json.dumps(summary, default=float),
                        "mjcf": c.sim.mjcf, "feet": ["r", "l"]})
        f["time"] = c.result.time
        f["qpos"] = c.result.qpos
        f["qvel"] = c.result.qvel
        f["controls"] = c.result.controls
        f["offsets"] = c.result.offsets
        f["frame_time"] = c.reference.time[:K]
        f["q"] = c.frame_q
        f["reference_q"] = c.reference.q[:K]
        f["forces"] = c.frame_forces
        f["feedforward"] = c.reference.feedforward
        f["coordinate_names"] = np.array(list(c.sim.model.coordinate_names), dtype=h5py.string_dtype())

    atomic_write(p, fill)
    return p
