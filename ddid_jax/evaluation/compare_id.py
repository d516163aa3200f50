"""Our inverse dynamics with the measured GRF against OpenSim's own ID output.

For every trial that ships an OpenSim ID output (``reference_id`` in the database), the raw
coordinates stored at the kinematics' own rate are processed the way OpenSim's ID tool did for
that output (low-pass cutoff from the trial's ID setup file, see :func:`reference_cutoff`;
interpolating quintic spline for velocities and accelerations), the measured
foot loads at the same times are applied at the centre of pressure of each foot, and the
generalized forces are compared coordinate by coordinate with the reference, after trimming
``trim_s`` seconds at each end (OpenSim's outputs have end transients, e.g. JA1 near t = 0).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ddid_jax import dynamics
from ddid_jax.dynamics.wrench import chi_to_wrench
from ddid_jax.io.database import MotionDatabase
from ddid_jax.io.records import TrialRecord
from ddid_jax.io.importer import RawKinematics, process_kinematics
from ddid_jax.model.build import BodyModel

#: Seconds trimmed at each end before scoring (OpenSim ID end transients, spline end effects).
DEFAULT_TRIM_S = 0.1


@dataclasses.dataclass(frozen=True)
class CoordinateError:
    rmse_n_m: float
    rmse_pct_peak: float
    peak_abs_ref: float


def reference_cutoff(trial: TrialRecord) -> float | None:
    """Low-pass cutoff to reproduce the trial's reference ID output (None: no filter).

    The trial's OpenSim ID setup decides when one is shipped (its
    ``lowpass_cutoff_frequency_for_coordinates``; negative or missing means no filter). When no
    setup is shipped, the database's own per-category cutoff is used (6 Hz for walking), the
    standard choice of the labs whose data we read.
    """
    v = float(trial.attrs.get("id_setup_cutoff_hz", -2.0))
    if v == -2.0:  # no setup file shipped
        v = float(trial.attrs.get("lowpass_cutoff_hz", -1.0))
    return v if v > 0 else None


def coordinate_of_column(column: str) -> str:
    for suffix in ("_moment", "_force"):
        if column.endswith(suffix):
            return column[: -len(suffix)]
    return column


def compare_trial(
    model: BodyModel, trial: TrialRecord, *, trim_s: float = DEFAULT_TRIM_S
) -> dict[str, CoordinateError]:
    """Per-coordinate RMSE of our generalized forces against ``trial.reference_id``."""
    if trial.reference_id is None:
        raise ValueError(f"trial {trial.name} has no reference ID output")
    d = trial.derived
    raw = RawKinematics(d["time_raw"], d["q_raw"], trial.coordinate_names, (), ())
    t, q, qd, qdd = process_kinematics(raw, reference_cutoff(trial), None, "spline")
    wrench = chi_to_wrench(d["chi_raw"], trial.cop_height)
    res = dynamics.inverse_dynamics_sequence(model, jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd), wrench)
    ours = np.asarray(res.generalized)
    ref = trial.reference_id
    keep = (ref.time >= t[0] + trim_s - 1e-9) & (ref.time <= t[-1] - trim_s + 1e-9)
    tr = ref.time[keep]
    out: dict[str, CoordinateError] = {}
    index = {n: i for i, n in enumerate(model.coordinate_names)}
    for k, col in enumerate(ref.names):
        coord = coordinate_of_column(col)
        if coord not in index:
            continue
        mine = np.interp(tr, t, ours[:, index[coord]])
        theirs = ref.values[keep, k]
        rmse = float(np.sqrt(np.mean((mine - theirs) ** 2)))
        peak = float(np.max(np.abs(theirs))) if theirs.size else 0.0
        out[coord] = CoordinateError(rmse, 100.0 * rmse / peak if peak > 0 else float("nan"), peak)
    return out


def compare_database(db: MotionDatabase, *, trim_s: float = DEFAULT_TRIM_S, on_trial=None) -> dict:
    """``{"trials": {name: {coordinate: {"rmse_n_m", "rmse_pct_peak"}}}}`` for every trial with a reference."""
    models: dict[str, BodyModel] = {}
    result: dict = {"trials": {}, "trim_s": trim_s}
    for name in db.trial_names():
        trial = db.trial(name)
        if trial.reference_id is None:
            continue
        if trial.subject not in models:
            models[trial.subject] = db.subject(trial.subject).body_model()
        errs = compare_trial(models[trial.subject], trial, trim_s=trim_s)
        result["trials"][name] = {
            c: {"rmse_n_m": e.rmse_n_m, "rmse_pct_peak": e.rmse_pct_peak, "peak_abs_n_m": e.peak_abs_ref}
            for c, e in errs.items()
        }
        if on_trial:
            on_trial(name, errs)
    return result


__all__ = ["CoordinateError", "compare_database", "compare_trial", "reference_cutoff"]
