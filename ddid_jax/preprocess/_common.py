"""Checks shared by the preprocessing stages."""

from __future__ import annotations

import numpy as np

from ddid_jax.errors import InputError
from ddid_jax.io.records import TrialRecord
from ddid_jax.model.build import BodyModel


def require_trial_for_model(model: BodyModel, trial: TrialRecord) -> None:
    """One clear error when ``trial`` cannot be used with ``model``.

    The trial's coordinates must be the model's, in order; chi is in the +Y-up OpenSim ground
    frame, so the model must be +Y up; kinematics and contact must be finite.
    """
    if tuple(trial.coordinate_names) != tuple(model.coordinate_names):
        raise InputError(
            f"trial {trial.name}: its coordinates do not match model {model.name!r} "
            f"({len(trial.coordinate_names)} vs {model.nc}); use the subject's own model"
        )
    if model.up_axis != 1:
        raise InputError(f"model {model.name!r}: chi is in the +Y-up OpenSim ground frame; model up axis is {model.up_axis}")
    for k in ("q", "qd", "qdd", "chi"):
        if not np.all(np.isfinite(getattr(trial, k))):
            raise InputError(f"trial {trial.name}: field '{k}' is not finite")
